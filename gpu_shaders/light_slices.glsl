/* Looking up the light slices (light_pass.py), the phase function and the multiple-scattering
 * octaves, shared by the PAPER gather and the VOLUME integration. Expects samplers bank0..bank5
 * (the slice banks) and a uniform block P with `lights` (5 vec4 per light; record 4's y: the
 * light's first bank tile), `bank_atlas` and `octaves` (OctaveParams, gather_pass.py). */

#define PI 3.14159265358979

float phase_hg(float cos_theta, float g)
{
  /* Same normalisation as core.optics.henyey_greenstein. */
  float denominator = max(1.0 + g * g - 2.0 * g * cos_theta, 1e-30);
  return (1.0 - g * g) / (4.0 * PI * pow(denominator, 1.5));
}

vec4 bank_texel(int bank, vec2 coord)
{
  /* Explicit LOD: the bank is chosen per fragment, outside uniform control flow. */
  switch (bank) {
    case 0: return textureLod(bank0, coord, 0.0);
    case 1: return textureLod(bank1, coord, 0.0);
    case 2: return textureLod(bank2, coord, 0.0);
    case 3: return textureLod(bank3, coord, 0.0);
    case 4: return textureLod(bank4, coord, 0.0);
    default: return textureLod(bank5, coord, 0.0);
  }
}

/* Optical depth from light `light` down to its slice k (0 is the light-side bound, OD 0). */
float slice_optical_depth(int light, int k, vec2 uv)
{
  if (k <= 0) {
    return 0.0;
  }
  int group = (k - 1) / 4;
  int tile = int(P.lights[5 * light + 4].y) + group / MAX_COLOR_SLOTS;
  return bank_texel(group % MAX_COLOR_SLOTS, atlas_coord(P.bank_atlas, tile, uv))[(k - 1) % 4];
}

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
