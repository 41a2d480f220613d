/* The cloud's transmittance toward each sun at the scene's visible surface points
 * (shadow_pass.py): per pixel the surface's view depth gives its world position on the pixel's
 * camera ray, and the light slices the optical depth from the sun down to it.
 *
 * Texture fetches per fragment: scene depth 1; per sun of this draw (up to 4) one light-slice
 * lookup (light_slices.glsl slice_lookup: 1 bank fetch where the four boundaries around the
 * point share a texel, else 2; 0 outside the light map's window or without a surface): at most
 * 1 + 4 x 2 = 9. */

#define EMPTY_HALF 5e29

/* Optical depth from light `light` down to world `point`: 0 outside the light map's window, else
 * the slices' lookup (the full column where the point lies beyond the last slice). */
float surface_optical_depth(int light, vec3 point)
{
  LightPoint p = light_point(light, point, P.light_slices);
  if (any(lessThan(p.uv, vec2(0.0))) || any(greaterThan(p.uv, vec2(1.0)))) {
    return 0.0;
  }
  return slice_curve(slice_knots(light, p, P.light_slices), p.kf - float(p.k_lo));
}

void main()
{
  ivec2 pixel = ivec2(gl_FragCoord.xy);
  float depth = texelFetch(scene_depth, pixel, 0).r;
  vec4 transmittance = vec4(1.0);
  if (depth < EMPTY_HALF) {
    vec3 origin, ray;
    float ray_length;
    camera_ray(P.inverse_view_projection, P.image_size, gl_FragCoord.xy, origin, ray, ray_length);
    float origin_depth = dot(P.depth_row, vec4(origin, 1.0));
    vec3 point = origin + (depth - origin_depth) / dot(P.depth_row.xyz, ray) * ray;
    int first = int(P.first_light);
    int count = int(P.light_count);
    for (int c = 0; c < 4; c++) {
      if (first + c < count) {
        transmittance[c] = exp(-surface_optical_depth(first + c, point));
      }
    }
  }
  shadow_out = transmittance;
}
