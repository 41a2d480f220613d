/* The sphere's chord at the texel centre. ACCUMULATE (the additive draw, order independent):
 * the optical depth into impostor_out.r and, into layer l's target, the optical depth in front
 * of depth slices 4 l + 1 .. 4 l + 4 (WRITE_LAYERS). Else mode 1: front depth, 2: back depth
 * (kept by the depth test: LESS for front, GREATER for back). particle_smooth 1: the SMOOTH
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
#ifdef ACCUMULATE
  impostor_out = vec4(partial_optical_depth(vec4(2.0 * half_chord), half_chord).x, 0.0, 0.0, 0.0);
  WRITE_LAYERS
#else
  float back = particle_depth + half_chord;
  /* The colour keeps the exact float depth; the depth buffer only orders the fragments. */
  impostor_out = vec4(0.0, front, back, 1.0);
  float depth = (mode == 1) ? front : back;
  gl_FragDepth = clamp(0.5 + 0.5 * depth / extent, 0.0, 1.0);
#endif
}
