/* Front-to-back integration of one pixel's froxels (volume_integrate_pass.py).
 *
 * Texture fetches per fragment: material 1, scene depth 1 (occlusion on), one slice texel per 4
 * froxels (K/4: 8 at K = 32, 10 at the FINE depth detail's 40); none more where the ray holds no
 * medium. Per light: one light-slice lookup at each froxel boundary of the span of froxels that hold medium on the ray, in front of
 * the scene depth and of transmittance 1e-4 (at most K + 1; a froxel's near end is the one in
 * front's far end; the loop over that span: docs/architecture.md "Integration"); a lookup
 * (light_slices.glsl slice_lookup) is 1 fetch from the packed slice atlas where the four
 * light-slice boundaries around the point share an RGBA texel (1 case in 4), else 2. At K = 32
 * and one sun, with medium in every froxel: 10 + about 1.75 x 33 = 68, at most 10 + 2 x 33. A
 * reversed sky light (light_sides.glsl) fetches 1 per lookup, the column total: it takes its
 * partner's looked-up optical depth.
 * Multiple scattering (n octaves) fetches nothing more: n slice_light integrals of the same
 * looked-up optical depths per froxel and light (2n - 1 with the build-up), and with the build-up
 * behind the point (OCTAVES_BEHIND, the fitted octaves) 1 more fetch per froxel boundary and
 * light, the column total there (about 2.75 per boundary at one sun). The octaves' similarity
 * scaling (octaves.glsl octave_similarity, from the pixel's od-weighted g and albedo) fetches
 * nothing: the material texel is read before the froxel loop instead of after it (2 factors
 * per light slot per pixel); its view similarity (octave_view_gain) adds one exp per froxel and
 * light where the gain is not 0 (viewed_transmittance), no fetch. The sky's delta-Eddington split (core/sky.py)
 * fetches nothing: its forward delta is a function of the ray's total optical depth, and the
 * scene depth it needs (is the world behind?) is the occlusion's fetch. */

#define OCCLUSION_ON 0.5
#define MIN_TRANSMITTANCE 1e-4

/* Slice texel `group` (0 .. VOLUME_SLICES / 4 - 1) at `pixel`: FROXEL_CASES, one case a slice
 * target (volume_integrate_pass.py). */
vec4 froxel_texel(int group, ivec2 pixel)
{
  switch (group) {
    FROXEL_CASES
  }
  return vec4(0.0);
}

/* View depth of slice boundary k (0..K): exponential over [near, far], as volume_pass.frag.glsl. */
float froxel_depth(float k)
{
  return P.froxel_near * pow(P.froxel_far / P.froxel_near, k / P.froxel_slices);
}

/* Optical depth from light `light` down to `point` (light_slices.glsl slice_lookup) times the
 * light's optical depth scale (its record's optical_depth_scale: 1 for a sun, k for a sky light, core/sky.py). */
float light_optical_depth(int light, vec3 point)
{
  return P.lights[light].optical_depth_scale * slice_lookup(light, point, P.light_slices);
}

#ifdef REVERSED_LIGHTS
/* The optical depth of reversed light `light` at `point` (light_sides.glsl): the column's total
 * less `partner_od`, what its partner (the light reading the same set plain, of the same optical
 * depth scale: core/sky.py shared_slice_sets) took there with light_optical_depth. One fetch. */
float reversed_light_optical_depth(int light, vec3 point, float partner_od)
{
  float total = column_total(light, P.light_slices, light_point(light, point, P.light_slices).uv);
  return reversed_optical_depth(P.lights[light].optical_depth_scale * total, partner_od);
}
#endif

/* int_0^1 od e^(-view s) e^-(a + (b - a) s) ds: a uniform slice of view optical depth od whose
 * light optical depth runs linearly from a to b (core/volume_emulation.py), written as
 * od (e^-a - e^-(view + b)) / (view + b - a) so that neither exponential overflows. `view` is the
 * view's optical depth through the slice the light attenuates by: od for single scattering,
 * od (1 - view gain) for octaves i >= 1 with the view similarity (octaves.glsl octave_view_gain). */
float slice_light(float od, float view, float a, float b)
{
  float rate = view + b - a;
  return (abs(rate) < 1e-4) ? od * exp(-a) * (1.0 - 0.5 * rate) : od * (exp(-a) - exp(-(view + b))) / rate;
}

/* The octaves of slice_light: octave i sees the light's optical depth scaled by a^i, from
 * octave 1 times `similarity` (octaves.glsl octave_transmittance, octave_similarity), 0 beyond
 * the octave count; from octave 1 times the build-up
 * 1 - p exp(-(k_l od + k_b (total - od))) = a difference of two slice_light integrals, `total` the
 * light column's optical depth at the slice's far end (0 without OCTAVES_BEHIND, k_b then 0). */
vec4 octave_slice_light(float od, float a, float b, float total, float similarity, float view)
{
  vec4 lit = vec4(0.0);
  float extinction = 1.0;
  float k_b = OCTAVE_BEHIND_RATE;
  float built = P.octaves.build_up * exp(-k_b * total);
  float rate = P.octaves.build_up_light - k_b;
  for (int i = 0; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.count) {
      break;
    }
    float e = (i == 0) ? extinction : extinction * similarity;
    float v = (i == 0) ? od : view;
    lit[i] = slice_light(od, v, e * a, e * b);
    if (i > 0 && built > 0.0) {
      lit[i] -= built * slice_light(od, v, (e + rate) * a, (e + rate) * b);
    }
    extinction *= P.octaves.extinction;
  }
  return lit;
}

/* int_0^tau e^-s e^-(a (tau - s)) ds: the world's light the split's forward delta carries along
 * a ray of total optical depth tau, light extinction scaled by a (core/sky.py forward_transport). */
float forward_transport(float tau, float a)
{
  return (abs(1.0 - a) < 1e-6) ? tau * exp(-tau) : exp(-a * tau) * (1.0 - exp(-(1.0 - a) * tau)) / (1.0 - a);
}

/* The forward delta per unit W f albedo, summed over the octaves (core/sky.py forward_scattering):
 * octave i with energy (b albedo)^i and extinction a^i, as octave_phase and octave_slice_light. */
vec3 octave_forward(float tau, vec3 albedo)
{
  vec3 total = vec3(forward_transport(tau, 1.0));
  vec3 energy = vec3(1.0);
  float extinction = 1.0;
  for (int i = 1; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.count) {
      break;
    }
    energy *= P.octaves.energy * albedo;
    extinction *= P.octaves.extinction;
    total += energy * forward_transport(tau, extinction);
  }
  return total;
}

/* The light column's optical depth through `point` for the octaves' build-up (octaves.glsl): one
 * bank fetch with OCTAVES_BEHIND, else none (0). */
float octave_column(int light, vec3 point)
{
#ifdef OCTAVES_BEHIND
  return octave_behind(light, point, P.light_slices, 0.0);
#else
  return 0.0;
#endif
}

/* The view transmittance per octave in front of a froxel: the running product for octave 0 (and
 * for all at view gain 0, bit for bit); exp(-(1 - gain) view_od) for octaves i >= 1. */
vec4 viewed_transmittance(float transmittance, float view_od, float gain)
{
  return (gain > 0.0) ? vec4(transmittance, vec3(exp(-(1.0 - gain) * view_od))) : vec4(transmittance);
}

/* The g light slot `light` sees: a split sky light's g', times its record's anisotropy_scale, 1 for a sun and
 * the sky's anisotropy scale for a sky light (core/sky.py). */
float light_g(int light, float g, float split_g)
{
  return ((P.light_sides[light].split > 0.5) ? split_g : g) * P.lights[light].anisotropy_scale;
}

void main()
{
  ivec2 pixel = ivec2(gl_FragCoord.xy);
  vec3 origin, ray;
  float ray_length;
  camera_ray(P.inverse_view_projection, P.grid_size, gl_FragCoord.xy, origin, ray, ray_length);
  float origin_depth = dot(P.depth_row, vec4(origin, 1.0));
  float depth_per_t = dot(P.depth_row.xyz, ray);
  float t_end = ray_length;
  bool world_behind = true;   /* no scene surface behind the cloud: the split's forward delta sees the world */
  if (P.occlusion > OCCLUSION_ON) {
    /* The image pixel under this grid texel's centre. */
    float surface = texelFetch(scene_depth, ivec2(gl_FragCoord.xy * P.grid_scale), 0).r;
    world_behind = surface >= OPEN_SCENE_DEPTH;
    t_end = min(t_end, (surface - origin_depth) / depth_per_t);
  }
  /* Constant loop bounds (unrolled: the slice texture and component are known at compile time). */
  vec4 texels[VOLUME_SLICES / 4];
  float total = 0.0;
  for (int group = 0; group < VOLUME_SLICES / 4; group++) {
    texels[group] = froxel_texel(group, pixel);
    total += dot(texels[group], vec4(1.0));
  }
  /* No medium on this ray (the target is cleared): llvmpipe skips the rest only where a whole
   * block of pixels is discarded, as it is outside the cloud's silhouette. */
  if (total <= 0.0) {
    discard;
  }
  int plain = int(P.plain_lights), reversed = int(P.reversed_lights);
  vec4 material = texelFetch(material, pixel, 0);
  float weight = (total > 0.0) ? 1.0 / total : 0.0;
  vec3 albedo = material.rgb * weight;
  float g = clamp(material.a * weight, -0.999, 0.999);
  /* The sky's delta-Eddington split (core/sky.py): a split light (light_sides z 1) takes 1 - f of
   * its light with g' = g / (1 + g); f = g^2 goes to the forward delta below (0 for g <= 0). */
  float forward_f = (g > 0.0) ? g * g : 0.0;
  float split_g = (g > 0.0) ? g / (1.0 + g) : g;
  float similar[MAX_LIGHTS];    /* per light slot, the octaves' similarity factor (octaves.glsl) */
  float view_gain[MAX_LIGHTS];  /* per light slot, the octaves' view gain (octaves.glsl) */
  for (int light = 0; light < MAX_LIGHTS; light++) {
    similar[light] = octave_similarity(light_g(light, g, split_g), albedo);
    view_gain[light] = octave_view_gain(light_g(light, g, split_g), albedo);
  }
  /* The froxels that hold medium on this ray: k_first .. k_last. The loop below runs over that
   * span only, and stops where the transmittance falls below MIN_TRANSMITTANCE or the scene
   * surface is passed: a loop whose trip count varies runs until every pixel of a block of pixels
   * is done (llvmpipe checks the mask at each iteration), where an if inside an unrolled loop ran
   * its light lookups on every pixel. */
  int k_first = VOLUME_SLICES, k_last = -1;
  for (int group = 0; group < VOLUME_SLICES / 4; group++) {
    for (int c = 0; c < 4; c++) {
      bool filled = texels[group][c] > 0.0;
      k_first = filled ? min(k_first, 4 * group + c) : k_first;
      k_last = filled ? 4 * group + c : k_last;
    }
  }
  float view_od = 0.0;          /* the view's optical depth in front of the froxel */
  vec4 lit[MAX_LIGHTS];      /* per light slot, one value per octave */
  float at_end[MAX_LIGHTS];     /* the light's optical depth at the last boundary looked up */
  /* Boundary depths by a running product (one pow per pixel, not one per slice). */
  float depth_b = froxel_depth(float(k_first)), step_ratio = pow(P.froxel_far / P.froxel_near, 1.0 / P.froxel_slices);
  float t_a = max((depth_b - origin_depth) / depth_per_t, 0.0);
  for (int light = 0; light < MAX_LIGHTS; light++) {
    lit[light] = vec4(0.0);
    at_end[light] = (light < plain) ? light_optical_depth(light, origin + t_a * ray) : 0.0;
  }
#ifdef REVERSED_LIGHTS
  for (int r = 0; r < MAX_LIGHTS / 2; r++) {
    int light = reversed_slot(r);
    at_end[light] = (r < reversed) ? reversed_light_optical_depth(light, origin + t_a * ray,
                                                                  at_end[light_partner(light)]) : 0.0;
  }
#endif
  float transmittance = 1.0;
  for (int k = k_first; k <= k_last; k++) {
    /* Behind an optical depth of 9 (transmittance 1e-4) or past the scene depth nothing more is
     * seen (the transmittance only falls, the cut only nears). */
    if (transmittance <= MIN_TRANSMITTANCE || t_a >= t_end) {
      break;
    }
    float od = texels[k / 4][k % 4];
    depth_b *= step_ratio;
    float t_b = max((depth_b - origin_depth) / depth_per_t, 0.0);
    float t_lit = min(t_b, t_end);
    if (t_lit > t_a) {
      /* One light lookup a boundary: each froxel's near end is the one in front's far end. The
       * lights read plain, then the reversed ones (light_sides.glsl): no per-light branch. */
      for (int light = 0; light < MAX_LIGHTS; light++) {
        if (light >= plain) {
          break;
        }
        float a = at_end[light];
        at_end[light] = light_optical_depth(light, origin + t_lit * ray);
        lit[light] += viewed_transmittance(transmittance, view_od, view_gain[light])
                      * octave_slice_light(od, a, at_end[light], octave_column(light, origin + t_lit * ray),
                                           similar[light], od * (1.0 - view_gain[light]));
      }
#ifdef REVERSED_LIGHTS
      for (int r = 0; r < MAX_LIGHTS / 2; r++) {
        if (r >= reversed) {
          break;
        }
        int light = reversed_slot(r);
        float a = at_end[light];
        at_end[light] = reversed_light_optical_depth(light, origin + t_lit * ray, at_end[light_partner(light)]);
        lit[light] += viewed_transmittance(transmittance, view_od, view_gain[light])
                      * octave_slice_light(od, a, at_end[light], octave_column(light, origin + t_lit * ray),
                                           similar[light], od * (1.0 - view_gain[light]));
      }
#endif
    }
    transmittance *= exp(-od);
    view_od += od;
    t_a = t_b;
  }
  vec3 colour = vec3(0.0);
  for (int light = 0; light < plain; light++) {
    bool split = P.light_sides[light].split > 0.5;
    colour += (split ? 1.0 - forward_f : 1.0)
            * octave_phase(P.lights[light].radiance, dot(light_travel(light, false), -ray),
                           light_g(light, g, split_g), albedo, lit[light]);
  }
#ifdef REVERSED_LIGHTS
  for (int r = 0; r < reversed; r++) {
    int light = reversed_slot(r);
    bool split = P.light_sides[light].split > 0.5;
    colour += (split ? 1.0 - forward_f : 1.0)
            * octave_phase(P.lights[light].radiance, dot(light_travel(light, true), -ray),
                           light_g(light, g, split_g), albedo, lit[light]);
  }
#endif
  /* The forward delta: W f albedo x the ray's transport (albedo: the factor below). Where a
   * surface ends the ray the world behind is hidden (0, as the continuous reference). */
  if (world_behind) {
    colour += P.forward_radiance * forward_f * octave_forward(total, albedo);
  }
  volume_out = vec4(colour * material.rgb * weight, opacity(total));
}
