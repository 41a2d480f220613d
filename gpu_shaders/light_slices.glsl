/* Looking up the light slices (light_pass.py) and the phase function, shared by the PAPER gather,
 * the VOLUME integration and the shadow pass. Expects the sampler `light_banks` (the packed
 * atlas of slice groups, light_pass.py) and a uniform block P with `lights` (LightRecord,
 * light_pass.LIGHT_TYPEDEF) and `bank_atlas` (the packed atlas's AtlasLayout).
 *
 * The lookup (slice_lookup; docs/accuracy.md "Light slices and brightness"): the optical depth
 * at a point is a monotone cubic through the four slice boundaries around it, not linear between
 * the two enclosing ones. Linear overestimates the optical depth where the medium starts inside
 * a slice (the lit side: the cumulative optical depth is convex there), so fewer slices made a
 * cloud darker (mean RGB -40 % at 4 slices, +10 % at 64 against 16). Texture fetches per lookup:
 * the four boundaries lie in one RGBA texel 1 time in 4, else in two: 1.75 on average, at most 2
 * (the linear lookup it replaces: 1.25 in the VOLUME integration, 2 in the PAPER gather and the
 * shadow pass, which fetched each boundary alone). */

#define PI 3.14159265358979

float phase_hg(float cos_theta, float g)
{
  /* Same normalisation as core.optics.henyey_greenstein. */
  float denominator = max(1.0 + g * g - 2.0 * g * cos_theta, 1e-30);
  return (1.0 - g * g) / (4.0 * PI * pow(denominator, 1.5));
}

/* Slice group `group` of the light whose group 0 is packed tile `tile`, at `uv`. Explicit LOD:
 * the tile is chosen per fragment, outside uniform control flow. One fetch. */
vec4 group_texel(int tile, int group, vec2 uv)
{
  return textureLod(light_banks, atlas_coord(P.bank_atlas, tile + group, uv), 0.0);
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
  LightRecord record = P.lights[light];
  LightPoint p;
  p.uv = (vec2(dot(point, record.u), dot(point, record.v)) - vec2(record.u0, record.v0)) / record.window_size;
  p.kf = clamp((dot(point, record.d) - record.z0) / (record.z1 - record.z0) * slices, 0.0, slices);
  p.k_lo = min(int(floor(p.kf)), int(slices) - 1);
  return p;
}

/* Optical depths at the boundaries k_lo - 1, k_lo, k_lo + 1, k_lo + 2 (clamped to 0..S; boundary 0
 * holds 0, boundary k >= 1 is component (k - 1) % 4 of group (k - 1) / 4) of light `light` at
 * `p.uv`: the two texels the four lie in, each fetched once (one where they share it). */
vec4 slice_knots(int light, LightPoint p, float slices)
{
  int count = int(slices);
  int first = max(p.k_lo - 1, 1), last = min(p.k_lo + 2, count);
  int group_a = (first - 1) / 4, group_b = (last - 1) / 4;
  int tile = int(P.lights[light].first_tile);
  vec4 texel_a = group_texel(tile, group_a, p.uv);
  vec4 texel_b = (group_b != group_a) ? group_texel(tile, group_b, p.uv) : texel_a;
  vec4 knots;
  for (int i = 0; i < 4; i++) {
    int k = clamp(p.k_lo - 1 + i, 0, count);
    knots[i] = (k == 0) ? 0.0 : (((k - 1) / 4 == group_a) ? texel_a[(k - 1) % 4] : texel_b[(k - 1) % 4]);
  }
  return knots;
}

/* Fritsch-Carlson slope at a boundary between the secants `left` and `right` (per slice): their
 * harmonic mean where both have one sign, else 0, so the curve never overshoots. */
float monotone_slope(float left, float right)
{
  float product = left * right;
  return (product > 0.0) ? 2.0 * product / (left + right) : 0.0;
}

/* The monotone cubic Hermite through knots.y (fraction 0) and knots.z (1), its slopes from the
 * neighbours knots.x and knots.w: core/volume_emulation.monotone_cubic. */
float slice_curve(vec4 knots, float fraction)
{
  float secant = knots.z - knots.y;
  float m0 = monotone_slope(knots.y - knots.x, secant), m1 = monotone_slope(secant, knots.w - knots.z);
  float f = fraction, f2 = fraction * fraction, f3 = f2 * fraction;
  return knots.y + secant * (3.0 * f2 - 2.0 * f3) + m0 * (f3 - 2.0 * f2 + f) + m1 * (f3 - f2);
}

/* The optical depth from light `light` down to world `point` (the slices' own units: the callers
 * scale it by the light's optical depth scale): 0 before the first slice, the full column past
 * the last. */
float slice_lookup(int light, vec3 point, float slices)
{
  LightPoint p = light_point(light, point, slices);
  return slice_curve(slice_knots(light, p, slices), p.kf - float(p.k_lo));
}
