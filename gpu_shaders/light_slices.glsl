/* Looking up the light slices (light_pass.py) and the phase function, shared by the PAPER gather,
 * the VOLUME integration and the shadow pass. Expects samplers bank0..bank5
 * (the slice banks) and a uniform block P with `lights` (5 vec4 per light; record 4's y: the
 * light's first bank tile), `bank_atlas`. */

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

/* Where world `point` lies in light `light`'s slices (S of them): its light-map coordinate, and
 * its fractional slice position kf in [0, S] with the lower enclosing slice k_lo (k_lo + 1 the
 * upper); the point's depth clamped to the slices' range. */
struct LightPoint {
  vec2 uv;
  float kf;
  int k_lo;
};

LightPoint light_point(int light, vec3 point, float slices)
{
  vec4 light_u = P.lights[5 * light + 0];
  vec4 light_v = P.lights[5 * light + 1];
  vec4 light_d = P.lights[5 * light + 2];
  float z0 = light_d.w, z1 = P.lights[5 * light + 3].w, size = P.lights[5 * light + 4].x;
  LightPoint p;
  p.uv = (vec2(dot(point, light_u.xyz), dot(point, light_v.xyz)) - vec2(light_u.w, light_v.w)) / size;
  p.kf = clamp((dot(point, light_d.xyz) - z0) / (z1 - z0) * slices, 0.0, slices);
  p.k_lo = min(int(floor(p.kf)), int(slices) - 1);
  return p;
}
