/* Before the full-resolution optical depth draw of a reduced grid (volume_pass.py): the pixels
 * that are opaque without their own optical depth get it from the grid, and depth 0, so that the
 * block draw's depth test (LESS, before shading: the block shader writes no depth) skips them.
 * A pixel is opaque when the four grid texels around it (its bilinear footprint) each hold at
 * least OPAQUE_OD (volume_pass.py) and, with occlusion on, no scene surface at the pixel lies
 * before the froxels' far depth (a thin object in front of a dense cloud keeps its own ray). Fetches per pixel: 4
 * grid totals, 1 scene depth. */

void main()
{
  ivec2 low = ivec2(floor(gl_FragCoord.xy / grid_scale - 0.5));
  ivec2 last = textureSize(grid_total, 0) - 1;
  float od = 1e30;
  for (int i = 0; i < 4; i++) {
    od = min(od, texelFetch(grid_total, clamp(low + ivec2(i & 1, i >> 1), ivec2(0), last), 0).r);
  }
  float scene = (cut_by_scene > 0.5) ? texelFetch(scene_depth, ivec2(gl_FragCoord.xy), 0).r : 1e30;
  if (od < OPAQUE_OD || scene < froxel_far) {
    discard;
  }
  opaque_od = vec4(od);
  gl_FragDepth = 0.0;
}
