/* Front-to-back integration of one pixel's froxels (volume_integrate_pass.py).
 *
 * Texture fetches per fragment: material 1, scene depth 1 (occlusion on), one slice texel per 4
 * froxels (K/4: 8 at K = 32). Per non-empty froxel and light: one light-slice lookup at the
 * froxel's far end (its near end is the previous froxel's far end, kept) plus one at its near
 * end when the froxel in front was empty; a lookup (light_slices.glsl slice_lookup) is 1 bank
 * fetch where the four light-slice boundaries around the point share an RGBA texel (1 case in 4),
 * else 2. At K = 32 and one sun: 10 + about 1.75 per non-empty froxel in a contiguous medium (66
 * when all 32 hold medium; 50 with the linear lookup before), at most 10 + 4 x 32. A reversed sky
 * light (light_sides.glsl) fetches 1 per lookup, the column total: it takes its partner's
 * looked-up optical depth.
 * Multiple scattering (n octaves): n slice_light integrals of the same looked-up optical depths
 * per froxel and light (2n - 1 with the build-up), and with the build-up behind the point
 * (OCTAVES_BEHIND, the fitted octaves) 1 more fetch per non-empty froxel and light, the column
 * total at its far end (about 2.75 per non-empty froxel at one sun). */

#define OCCLUSION_ON 0.5
#define MIN_TRANSMITTANCE 1e-4

vec4 froxel_texel(int group, ivec2 pixel)
{
  switch (group) {
    case 0: return texelFetch(froxels0, pixel, 0);
    case 1: return texelFetch(froxels1, pixel, 0);
    case 2: return texelFetch(froxels2, pixel, 0);
    case 3: return texelFetch(froxels3, pixel, 0);
    case 4: return texelFetch(froxels4, pixel, 0);
    case 5: return texelFetch(froxels5, pixel, 0);
    case 6: return texelFetch(froxels6, pixel, 0);
    default: return texelFetch(froxels7, pixel, 0);
  }
}

/* View depth of slice boundary k (0..K): exponential over [near, far], as volume_pass.frag.glsl. */
float froxel_depth(float k)
{
  return P.froxels.x * pow(P.froxels.y / P.froxels.x, k / P.viewport.z);
}

/* Optical depth from light `light` down to `point` (light_slices.glsl slice_lookup) times the
 * light's optical depth scale (record 4's z: 1 for a sun, k for a sky light, core/sky.py). */
float light_optical_depth(int light, vec3 point)
{
  return P.lights[5 * light + 4].z * slice_lookup(light, point, P.froxels.z);
}

#ifdef REVERSED_LIGHTS
/* The optical depth of reversed light `light` at `point` (light_sides.glsl): the column's total
 * less `partner_od`, what its partner (the light reading the same set plain, of the same optical
 * depth scale: core/sky.py shared_slice_sets) took there with light_optical_depth. One fetch. */
float reversed_light_optical_depth(int light, vec3 point, float partner_od)
{
  float total = column_total(light, P.froxels.z, light_point(light, point, P.froxels.z).uv);
  return reversed_optical_depth(P.lights[5 * light + 4].z * total, partner_od);
}
#endif

/* int_0^1 od e^(-od s) e^-(a + (b - a) s) ds: a uniform slice of view optical depth od whose
 * light optical depth runs linearly from a to b (core/volume_emulation.py), written as
 * od (e^-a - e^-(od + b)) / (od + b - a) so that neither exponential overflows. */
float slice_light(float od, float a, float b)
{
  float rate = od + b - a;
  return (abs(rate) < 1e-4) ? od * exp(-a) * (1.0 - 0.5 * rate) : od * (exp(-a) - exp(-(od + b))) / rate;
}

/* The octaves of slice_light: octave i sees the light's optical depth scaled by a^i
 * (octaves.glsl octave_transmittance), 0 beyond the octave count; from octave 1 times the build-up
 * 1 - p exp(-(k_l od + k_b (total - od))) = a difference of two slice_light integrals, `total` the
 * light column's optical depth at the slice's far end (0 without OCTAVES_BEHIND, k_b then 0). */
vec4 octave_slice_light(float od, float a, float b, float total)
{
  vec4 lit = vec4(0.0);
  float extinction = 1.0;
  float k_b = OCTAVE_BEHIND_RATE;
  float built = P.octaves.build_up.x * exp(-k_b * total);
  float rate = P.octaves.build_up.y - k_b;
  for (int i = 0; i < MAX_OCTAVES; i++) {
    if (float(i) >= P.octaves.model.x) {
      break;
    }
    lit[i] = slice_light(od, extinction * a, extinction * b);
    if (i > 0 && built > 0.0) {
      lit[i] -= built * slice_light(od, (extinction + rate) * a, (extinction + rate) * b);
    }
    extinction *= P.octaves.model.y;
  }
  return lit;
}

/* The light column's optical depth through `point` for the octaves' build-up (octaves.glsl): one
 * bank fetch with OCTAVES_BEHIND, else none (0). */
float octave_column(int light, vec3 point)
{
#ifdef OCTAVES_BEHIND
  return octave_behind(light, point, P.froxels.z, 0.0);
#else
  return 0.0;
#endif
}

void main()
{
  ivec2 pixel = ivec2(gl_FragCoord.xy);
  vec3 origin, ray;
  float ray_length;
  camera_ray(P.inverse_view_projection, P.viewport.xy, gl_FragCoord.xy, origin, ray, ray_length);
  float origin_depth = dot(P.depth_row, vec4(origin, 1.0));
  float depth_per_t = dot(P.depth_row.xyz, ray);
  float t_end = ray_length;
  if (P.froxels.w > OCCLUSION_ON) {
    /* The image pixel under this grid texel's centre. */
    t_end = min(t_end, (texelFetch(scene_depth, ivec2(gl_FragCoord.xy * P.grid.x), 0).r - origin_depth)
                           / depth_per_t);
  }
  int slices = int(P.viewport.z);
  int plain = int(P.light_order.x), reversed = int(P.light_order.y);
  vec4 lit[MAX_LIGHTS];      /* per light slot, one value per octave */
  float at_end[MAX_LIGHTS];
  float at_start[MAX_LIGHTS];   /* this froxel's, for the reversed lights' partners */
  for (int light = 0; light < MAX_LIGHTS; light++) {
    lit[light] = vec4(0.0);
    at_end[light] = at_start[light] = 0.0;
  }
  float transmittance = 1.0, total = 0.0, t_kept = -1.0;
  /* Boundary depths by a running product (one pow per pixel, not one per slice). */
  float depth_b = froxel_depth(0.0), step_ratio = pow(P.froxels.y / P.froxels.x, 1.0 / P.viewport.z);
  float t_a = max((depth_b - origin_depth) / depth_per_t, 0.0);
  /* Constant loop bounds (unrolled: the slice texture and component are known at compile time). */
  for (int group = 0; group < MAX_VOLUME_SLICES / 4; group++) {
    if (group >= slices / 4) {
      break;
    }
    vec4 texel = froxel_texel(group, pixel);
    if (all(equal(texel, vec4(0.0)))) {
      depth_b *= step_ratio * step_ratio * step_ratio * step_ratio;
      t_a = max((depth_b - origin_depth) / depth_per_t, 0.0);
      continue;
    }
    for (int c = 0; c < 4; c++) {
      float od = texel[c];
      depth_b *= step_ratio;
      float t_b = max((depth_b - origin_depth) / depth_per_t, 0.0);
      float t_lit = min(t_b, t_end);
      /* Behind an optical depth of 9 (transmittance 1e-4) the light is not worth looking up; the
       * optical depth is still summed, for alpha and the material's weights. */
      if (od > 0.0 && t_lit > t_a && transmittance > MIN_TRANSMITTANCE) {
        /* The lights read plain, then the reversed ones (light_sides.glsl): no per-light branch. */
        for (int light = 0; light < MAX_LIGHTS; light++) {
          if (light >= plain) {
            break;
          }
          float a = (t_kept == t_a) ? at_end[light] : light_optical_depth(light, origin + t_a * ray);
          at_start[light] = a;
          at_end[light] = light_optical_depth(light, origin + t_lit * ray);
          lit[light] += transmittance * octave_slice_light(od, a, at_end[light],
                                                           octave_column(light, origin + t_lit * ray));
        }
#ifdef REVERSED_LIGHTS
        for (int r = 0; r < MAX_LIGHTS / 2; r++) {
          if (r >= reversed) {
            break;
          }
          int light = reversed_slot(r), partner = light_partner(light);
          float a = (t_kept == t_a) ? at_end[light]
                                    : reversed_light_optical_depth(light, origin + t_a * ray, at_start[partner]);
          at_end[light] = reversed_light_optical_depth(light, origin + t_lit * ray, at_end[partner]);
          lit[light] += transmittance * octave_slice_light(od, a, at_end[light],
                                                           octave_column(light, origin + t_lit * ray));
        }
#endif
        t_kept = t_lit;
      }
      transmittance *= exp(-od);
      total += od;
      t_a = t_b;
    }
  }
  vec4 material = texelFetch(material, pixel, 0);
  float weight = (total > 0.0) ? 1.0 / total : 0.0;
  vec3 colour = vec3(0.0);
  vec3 albedo = material.rgb * weight;
  float g = clamp(material.a * weight, -0.999, 0.999);
  for (int light = 0; light < plain; light++) {
    /* Record 4's w scales g: 1 for a sun, the sky's anisotropy scale for a sky light (core/sky.py). */
    colour += octave_phase(P.lights[5 * light + 3].xyz, dot(light_travel(light, false), -ray),
                           g * P.lights[5 * light + 4].w, albedo, lit[light]);
  }
#ifdef REVERSED_LIGHTS
  for (int r = 0; r < reversed; r++) {
    int light = reversed_slot(r);
    colour += octave_phase(P.lights[5 * light + 3].xyz, dot(light_travel(light, true), -ray),
                           g * P.lights[5 * light + 4].w, albedo, lit[light]);
  }
#endif
  volume_out = vec4(colour * material.rgb * weight, opacity(total));
}
