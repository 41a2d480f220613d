/* One instanced quad per block, its light-direction impostor laid over the light map's window.
 * Fetches per vertex: 4 (the block's 2 record texels, its light impostor frame's 2). */
void main()
{
  vec4 block = instance_texel(blocks, P.blocks_per_row, 2, gl_InstanceID, 0);
  vec4 block_extra = instance_texel(blocks, P.blocks_per_row, 2, gl_InstanceID, 1);
  int tile = P.light_index * P.prototype_count + int(block_extra.y);
  vec4 frame_u = instance_texel(frames, P.frames_per_row, 2, tile, 0);
  vec4 frame_v = instance_texel(frames, P.frames_per_row, 2, tile, 1);
  vec3 world = block.xyz + block.w * frame_u.w * (corner.x * frame_u.xyz + corner.y * frame_v.xyz);
  vec2 window_coord = (vec2(dot(world, P.light.u), dot(world, P.light.v)) - vec2(P.light.u0, P.light.v0))
                      / P.light.window_size;
  gl_Position = vec4(2.0 * window_coord - 1.0, 0.0, 1.0);
  impostor_uv = 0.5 * corner + 0.5;
  impostor_tile = tile;
  block_depth = dot(block.xyz, P.light.d);
  block_scale = block.w;
  block_extent = frame_u.w;
  optical_depth_scale = block_extra.x;
}
