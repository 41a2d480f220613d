/* The block's optical depth at this light-map texel, split over the slices of this pass:
 * output j holds slices 4 (group_base + j) + 1 .. + 4, each the fraction of the block's
 * [front, back] interval before the slice (uniform density in the block). */
vec4 slice_group(int group, float optical_depth, float front, float back)
{
  vec4 result;
  for (int c = 0; c < 4; c++) {
    float k = float(4 * group + c + 1);
    result[c] = (k <= depth_range.z) ?
                    optical_depth * fraction_before(slice_depth(k, light_d.w, depth_range.x, depth_range.z),
                                                    front, back) :
                    0.0;
  }
  return result;
}

void main()
{
  /* Bilinear: empty texels are all zero, so front and back divided by coverage are
   * coverage-weighted averages of the covered neighbours. */
  vec4 texel = texture(impostors, atlas_coord(impostor_atlas, impostor_tile, impostor_uv));
  if (texel.a <= 0.0) {
    discard;
  }
  float front = block_depth + block_scale * texel.g / texel.a;
  float back = block_depth + block_scale * texel.b / texel.a;
  float optical_depth = optical_depth_scale * texel.r;
  slices0 = slice_group(group_base + 0, optical_depth, front, back);
  slices1 = slice_group(group_base + 1, optical_depth, front, back);
  slices2 = slice_group(group_base + 2, optical_depth, front, back);
  slices3 = slice_group(group_base + 3, optical_depth, front, back);
  slices4 = slice_group(group_base + 4, optical_depth, front, back);
  slices5 = slice_group(group_base + 5, optical_depth, front, back);
}
