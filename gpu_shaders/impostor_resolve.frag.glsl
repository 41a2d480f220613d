/* The impostor atlas's main tiles from the additive draw's first target (impostor_pass.py,
 * copied by TexelCopy): (od, sum exp(-S front / E), sum exp(S back / E), fragments) to (od, front,
 * back, coverage), S = `sharpness` (DEPTH_SHARPNESS), E the tile's extent (record 0 of `extents`, tile
 * `tile_texels` texels wide, `columns` to a row). -ln(sum exp(-S z / E)) E / S is a smooth
 * minimum of the fragments' z: at most ln(n) E / S in front of the least of n (n fragments at
 * one depth), exact for one; the back's maximum likewise. Uncovered texels: (od, 0, 0, 0), as the
 * depth-tested draws that this replaces left them. Fetches: 2 (the texel, the tile's extent). */
void main()
{
  ivec2 texel = ivec2(gl_FragCoord.xy) + shift;
  vec4 sums = texelFetch(source, texel, 0);
  ivec2 tile = texel / tile_texels;
  float to_depth = instance_texel(extents, per_row, 1, tile.y * columns + tile.x, 0).x / sharpness;
  color = (sums.a > 0.0) ? vec4(sums.r, -log(sums.g) * to_depth, log(sums.b) * to_depth, 1.0)
                         : vec4(sums.r, 0.0, 0.0, 0.0);
}
