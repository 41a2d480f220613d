/* One instanced quad per block (back to front), perpendicular to its camera impostor direction
 * through the block centre, widened by block_place.z so it holds every pixel whose ray meets
 * the block's sphere. A block near or across the near plane covers the whole screen
 * instead: its fragments find their own ray hits, so only the part behind the near plane is lost. */
void main()
{
  block_index = gl_InstanceID;
  vec4 block = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, gl_InstanceID, 0);
  vec4 block_extra = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, gl_InstanceID, 1);
  vec4 block_place = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, gl_InstanceID, 3);
  int camera_tile = int(block_extra.w);
  vec4 frame_u = instance_texel(camera_frames, P.camera_frames_per_row, 2, camera_tile, 0);
  vec4 frame_v = instance_texel(camera_frames, P.camera_frames_per_row, 2, camera_tile, 1);
#ifdef BLOCK_RECORD_OUT
  /* The VOLUME injection's fragments take the record from here (volume_pass.py): the same for
   * every fragment of the block, fetched once a vertex, not once a fragment. */
  block_centre = block;
  block_extra_out = block_extra;
  block_material = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, gl_InstanceID, 2);
  camera_frame_u = frame_u;
  camera_frame_v = frame_v;
#endif
  if (block_place.y > 0.5) {
    gl_Position = vec4(corner, 0.0, 1.0);
    return;
  }
  vec3 world = block.xyz + block_place.z * block.w * frame_u.w * (corner.x * frame_u.xyz + corner.y * frame_v.xyz);
  gl_Position = P.view_projection * vec4(world, 1.0);
}
