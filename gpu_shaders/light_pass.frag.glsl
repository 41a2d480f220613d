/* The block's optical depth at this light-map texel, split over the slices of this pass:
 * output j holds slices 4 (group_base + j) + 1 .. + 4, each the optical depth of the block in
 * front of the slice, read from the block's depth profile (its impostor's depth slices).
 * Texture fetches per fragment: 1 + DEPTH_SLICES / 4 (the profile, impostor_profile: 3 at the
 * STANDARD depth detail, 5 at FINE), none in the slices' loop. */
vec4 slice_group(int group, Profile profile)
{
  vec4 result = vec4(0.0);
  float slices = float(P.slice_count);
  for (int c = 0; c < 4 && float(4 * group + c + 1) <= slices; c++) {
    float k = float(4 * group + c + 1);
    result[c] = optical_depth_scale *
                profile_before(profile, (slice_depth(k, P.light.z0, P.light.z1, slices) - block_depth)
                                            / block_scale);
  }
  return result;
}

void main()
{
  Profile profile = impostor_profile(impostors, P.impostor_atlas, impostor_tile, P.layer_stride, impostor_uv,
                                     block_extent);
  if (profile.od <= 0.0) {
    discard;
  }
  slices0 = slice_group(group_base + 0, profile);
  slices1 = slice_group(group_base + 1, profile);
  slices2 = slice_group(group_base + 2, profile);
  slices3 = slice_group(group_base + 3, profile);
  slices4 = slice_group(group_base + 4, profile);
  slices5 = slice_group(group_base + 5, profile);
}
