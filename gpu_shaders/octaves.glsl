/* The multiple-scattering octaves of both gathers (after light_slices.glsl, whose phase_hg they
 * use). Expects the uniform block P with `octaves` (OctaveParams, gather_pass.py). */

/* Multiple scattering as octaves (core/octaves.py): P.octaves has the count n, a, b and c; octave
 * i has energy (b albedo)^i, extinction a^i and anisotropy c^i; octave 0 is single scattering.
 * A vec4 holds one value per octave (MAX_OCTAVES is 4), 0 beyond n. */

/* Octaves i >= 1 take the build-up factor 1 - p exp(-(k_l od + k_b od_behind)) (core/octaves.py
 * build_up_factor) with P.octaves.build_up p, build_up_light k_l, build_up_behind k_b; od_behind, the optical depth from the
 * point on along the light to the cloud's far side, is the light column's total less od: one more
 * fetch per lookup (light_sides.glsl column_total), only in the variant with OCTAVES_BEHIND
 * (gather_pass.define_lights); without it k_b reads 0 (the octaves' constants then have none). */
#ifdef OCTAVES_BEHIND
#define OCTAVE_BEHIND_RATE P.octaves.build_up_behind
/* The light's optical depth behind `point` (od: its optical depth in front), of `slices` slices. */
float octave_behind(int light, vec3 point, float slices, float optical_depth)
{
  float total = P.lights[light].optical_depth_scale * column_total(light, slices, light_point(light, point, slices).uv);
  return max(total - optical_depth, 0.0);
}
#else
#define OCTAVE_BEHIND_RATE 0.0
#endif

/* |g|^m, m = P.octaves.similarity_power (1 or 2). */
float octave_g_power(float g)
{
  float magnitude = abs(g);
  return (P.octaves.similarity_power > 1.5) ? magnitude * magnitude : magnitude;
}

/* The similarity (delta-Eddington) factor of octaves i >= 1 (core/octaves.py octave_optics):
 * their extinction a^i (1 - s mean(albedo) |g|^m), P.octaves.similarity s, similarity_power m;
 * exactly 1 at s = 0 or g = 0 (today's octaves bit for bit). No fetch. */
float octave_similarity(float g, vec3 albedo)
{
  return 1.0 - P.octaves.similarity * dot(albedo, vec3(1.0 / 3.0)) * octave_g_power(g);
}

/* s_v mean(albedo) |g|^m (core/octaves.py view_gain): octaves i >= 1 see the view's optical
 * depth scaled by 1 minus this; exactly 0 at s_v = 0 or g = 0. Only the VOLUME integration has
 * each octave's view transmittance (the PAPER gather's blocks blend in hardware: it reads none). */
float octave_view_gain(float g, vec3 albedo)
{
  return P.octaves.view_similarity * dot(albedo, vec3(1.0 / 3.0)) * octave_g_power(g);
}

/* exp(-e_i od) per octave, e_0 = 1 and e_i = a^i `similarity` (octave_similarity), times the
 * build-up factor from octave 1: the light's transmittance each octave sees through optical depth
 * od with `behind` beyond the point. */
vec4 octave_transmittance(float optical_depth, float behind, float similarity)
{
  vec4 transmittance = vec4(0.0);
  float extinction = 1.0;
  float build_up = 1.0 - P.octaves.build_up * exp(-(P.octaves.build_up_light * optical_depth
                                                        + OCTAVE_BEHIND_RATE * behind));
  for (int i = 0; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.count) {
      break;
    }
    transmittance[i] = (i == 0) ? exp(-optical_depth) : exp(-extinction * similarity * optical_depth) * build_up;
    extinction *= P.octaves.extinction;
  }
  return transmittance;
}

/* radiance x sum_i (b albedo)^i HG(cos_theta, g_i) light[i]: the octaves' phase-weighted light
 * per channel (core/octaves.py octave_scattering), g_i = g c^i, or with the g' phase
 * (P.octaves.similar_phase) g / (1 + |g|) c^(i-1) from octave 1; octave 0 in single scattering's
 * own order of products, so that one octave is its image bit for bit. */
vec3 octave_phase(vec3 radiance, float cos_theta, float g, vec3 albedo, vec4 light)
{
  vec3 total = radiance * phase_hg(cos_theta, g) * light.x;
  vec3 energy = vec3(1.0);
  float anisotropy = 1.0;
  bool similar_phase = P.octaves.similar_phase > 0.5;
  float reduced = g / (1.0 + abs(g));
  for (int i = 1; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.count) {
      break;
    }
    energy *= P.octaves.energy * albedo;
    float octave_g = reduced * anisotropy;
    anisotropy *= P.octaves.anisotropy;
    total += radiance * energy * phase_hg(cos_theta, similar_phase ? octave_g : g * anisotropy) * light[i];
  }
  return total;
}
