/* Which side of its slice set a light is on (light_pass.light_sides, core/sky.py
 * shared_slice_sets), for the PAPER gather and the VOLUME integration. Expects a uniform block P
 * with `lights` (5 vec4 per light) and `light_sides` (per light: x 1 for a reversed light, y its
 * slice set). */

bool light_reversed(int light)
{
  return P.light_sides[light].x > 0.5;
}

/* The light's slice set: the index of its light impostors' direction. */
int light_set(int light)
{
  return int(P.light_sides[light].y);
}

/* The direction light `light` travels along: its slice set's, turned for a reversed light. */
vec3 light_travel(int light)
{
  return light_reversed(light) ? -P.lights[5 * light + 2].xyz : P.lights[5 * light + 2].xyz;
}

/* A reversed light's optical depth from the set's `od` at a point: the column's `total` (the last
 * slice at the same texel; both clamp beyond the slices' range) less it. */
float reversed_optical_depth(float total, float od)
{
  return max(total - od, 0.0);
}
