/* Lights read plain and reversed (light_pass.light_slots, core/sky.py shared_slice_sets), for
 * the PAPER gather and the VOLUME integration. The plain lights take the record slots 0, 1, ...,
 * the reversed ones (travelling along -d of a set another light reads plain) MAX_LIGHTS - 1,
 * MAX_LIGHTS - 2, ...: each pass loops over the two kinds apart, so that no per-light branch is
 * left (llvmpipe runs both sides of a branch: one costs a reversed lookup for every light).
 * Expects a uniform block P with gather_pass.LIGHT_UNIFORMS (`lights`, `light_sides`,
 * `plain_lights`, `reversed_lights`) and light_slices.glsl's sampler and atlas. */

/* The record slot of reversed light r (0 ..). */
int reversed_slot(int r)
{
  return MAX_LIGHTS - 1 - r;
}

/* The light's slice set: the index of its light impostors' direction. */
int light_set(int light)
{
  return int(P.light_sides[light].slice_set);
}

/* The slot of the light that reads reversed light `light`'s set plain. */
int light_partner(int light)
{
  return int(P.light_sides[light].partner);
}

/* The direction light `light` travels along: its slice set's, turned for a reversed light. */
vec3 light_travel(int light, bool reversed)
{
  return reversed ? -P.lights[light].d : P.lights[light].d;
}

/* A reversed light's optical depth from the set's `od` at a point: the column's `total` (the last
 * slice at the same texel; both clamp beyond the slices' range) less it. */
float reversed_optical_depth(float total, float od)
{
  return max(total - od, 0.0);
}

/* The column's total optical depth (slice S of `slices`) of light `light`'s set at light-map
 * coordinate `uv`. One fetch. */
float column_total(int light, float slices, vec2 uv)
{
  int last = int(slices) - 1;
  return group_texel(int(P.lights[light].first_tile), last / 4, uv)[last % 4];
}
