/* The sphere's chord at the texel centre. mode 0: optical depth (added up by blending);
 * 1: front depth, 2: back depth (kept by the depth test: LESS for front, GREATER for back);
 * 3: depth slices 4 slice_group + 1 .. + 4, the optical depth in front of each slice depth
 * (added up by blending). */
void main()
{
  float squared_half_chord = particle_radius * particle_radius - dot(disc_offset, disc_offset);
  if (squared_half_chord <= 0.0) {
    discard;
  }
  float half_chord = sqrt(squared_half_chord);
  float front = particle_depth - half_chord;
  float back = particle_depth + half_chord;
  if (mode == 0) {
    impostor_out = vec4(2.0 * particle_density * half_chord, 0.0, 0.0, 0.0);
    gl_FragDepth = 0.5;
  }
  else if (mode == 3) {
    vec4 depths = depth_slice_depths(slice_group, axis_d.w);
    impostor_out = particle_density * clamp(depths - front, 0.0, 2.0 * half_chord);
    gl_FragDepth = 0.5;
  }
  else {
    /* The colour keeps the exact float depth; the depth buffer only orders the fragments. */
    impostor_out = vec4(0.0, front, back, 1.0);
    float depth = (mode == 1) ? front : back;
    gl_FragDepth = clamp(0.5 + 0.5 * depth / axis_d.w, 0.0, 1.0);
  }
}
