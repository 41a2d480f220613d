/* The multiple-scattering octaves of both gathers (after light_slices.glsl, whose phase_hg they
 * use). Expects the uniform block P with `octaves` (OctaveParams, gather_pass.py). */

/* Multiple scattering as octaves (core/octaves.py): P.octaves.model = (count n, a, b, c); octave
 * i has energy (b albedo)^i, extinction a^i and anisotropy c^i; octave 0 is single scattering.
 * A vec4 holds one value per octave (MAX_OCTAVES is 4), 0 beyond n. */

/* exp(-a^i od) per octave: the light's transmittance each octave sees through optical depth od. */
vec4 octave_transmittance(float optical_depth)
{
  vec4 transmittance = vec4(0.0);
  float extinction = 1.0;
  for (int i = 0; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.model.x) {
      break;
    }
    transmittance[i] = exp(-extinction * optical_depth);
    extinction *= P.octaves.model.y;
  }
  return transmittance;
}

/* radiance x sum_i (b albedo)^i HG(cos_theta, g c^i) light[i]: the octaves' phase-weighted light
 * per channel (core/octaves.py octave_scattering); octave 0 in single scattering's own order of
 * products, so that one octave is its image bit for bit. */
vec3 octave_phase(vec3 radiance, float cos_theta, float g, vec3 albedo, vec4 light)
{
  vec3 total = radiance * phase_hg(cos_theta, g) * light.x;
  vec3 energy = vec3(1.0);
  float anisotropy = 1.0;
  for (int i = 1; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.model.x) {
      break;
    }
    energy *= P.octaves.model.z * albedo;
    anisotropy *= P.octaves.model.w;
    total += radiance * energy * phase_hg(cos_theta, g * anisotropy) * light[i];
  }
  return total;
}
