/* Box filter of the supersampled gather: each output pixel is the mean of its n x n
 * block. Texture fetches per pixel: n^2 of image, and as many of scene_depth with a
 * scene depth (2 x 4 = 8 at the default antialias of 2).
 *
 * transmittance_out: the mean cloud transmittance over the sub-pixels where an opaque surface lies
 * (scene_depth below EMPTY_DEPTH), what a surface that covers only part of the pixel is seen
 * through; 1 - mean alpha where no sub-pixel has one. */
void main()
{
  int block_side = int(subpixels + 0.5);
  bool has_depth = has_scene_depth > 0.5;
  ivec2 base = ivec2(gl_FragCoord.xy) * block_side;
  vec4 sum = vec4(0.0);
  float surface_clear = 0.0;
  float surfaces = 0.0;
  for (int j = 0; j < block_side; j++) {
    for (int i = 0; i < block_side; i++) {
      ivec2 texel = base + ivec2(i, j);
      vec4 sample_rgba = texelFetch(image, texel, 0);
      sum += sample_rgba;
      if (has_depth && texelFetch(scene_depth, texel, 0).r < 0.5 * EMPTY_DEPTH) {
        surfaces += 1.0;
        surface_clear += 1.0 - sample_rgba.a;
      }
    }
  }
  color_out = sum / float(block_side * block_side);
  transmittance_out = surfaces > 0.0 ? surface_clear / surfaces : 1.0 - color_out.a;
}
