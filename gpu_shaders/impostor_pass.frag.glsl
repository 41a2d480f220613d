/* The sphere's chord at the texel centre, added (one additive draw, order independent): into
 * impostor_out the optical depth, exp(-DEPTH_SHARPNESS front / E) and exp(DEPTH_SHARPNESS back / E)
 * (E the tile's extent; the sums' logarithms are a smooth minimum and maximum of the fragments'
 * front and back depths, within ln(n) E / DEPTH_SHARPNESS of the nearest and farthest of n:
 * impostor_resolve.frag.glsl) and the fragment count; into layer l's target the optical
 * depth in front of depth slices 4 l + 1 .. 4 l + 4 (WRITE_LAYERS). particle_smooth 1: the SMOOTH
 * profile, density SMOOTH_PEAK tau (1 - d^2/r^2): k (h^2 - x^2) along the chord, k =
 * SMOOTH_PEAK tau / r^2, x from the chord's middle (core/optics.py). Fragments outside the
 * particle's own tile (tile_rect, atlas texels) are dropped: one draw covers every tile. No
 * texture fetch. */

/* Optical depth from the chord's entry to depth s along it (s already clipped to [0, 2h]). */
vec4 partial_optical_depth(vec4 s, float half_chord)
{
  if (particle_smooth < 0.5) {
    return particle_density * s;
  }
  /* k (h^2 x - x^3/3 + 2/3 h^3) with x = s - h, as k s^2 (h - s/3): no cancellation at the entry. */
  float k = SMOOTH_PEAK * particle_density / (particle_radius * particle_radius);
  return k * s * s * (half_chord - s / 3.0);
}

/* The optical depth in front of depth slices 4 group + 1 .. + 4 of a chord entering at `front`. */
vec4 slice_group_depth(int group, float front, float half_chord)
{
  return partial_optical_depth(clamp(depth_slice_depths(group, extent) - front, 0.0, 2.0 * half_chord),
                               half_chord);
}

void main()
{
  if (any(lessThan(gl_FragCoord.xy, tile_rect.xy)) || any(greaterThanEqual(gl_FragCoord.xy, tile_rect.zw))) {
    discard;
  }
  float squared_half_chord = particle_radius * particle_radius - dot(disc_offset, disc_offset);
  if (squared_half_chord <= 0.0) {
    discard;
  }
  float half_chord = sqrt(squared_half_chord);
  float front = particle_depth - half_chord;
  float back = particle_depth + half_chord;
  /* Every particle lies within the extent, so |depth| / E <= 1 and the exponentials stay within
   * exp(+-DEPTH_SHARPNESS), inside float range summed over 1e10 fragments. */
  impostor_out = vec4(partial_optical_depth(vec4(2.0 * half_chord), half_chord).x,
                      exp(-DEPTH_SHARPNESS * front / extent), exp(DEPTH_SHARPNESS * back / extent), 1.0);
  WRITE_LAYERS
}
