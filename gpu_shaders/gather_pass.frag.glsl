/* Final gathering of one block at one pixel: the camera impostor texel where the pixel's ray
 * passes the block centre gives (od, front, back) and the block's depth profile; the ray interval
 * is clipped by the near and far planes and the scene depth; sample points in the block (see
 * main) are lit through the light slices; equation 1 comes out premultiplied for ALPHA_PREMULT
 * blending. Multiple scattering (the octaves, octaves.glsl) costs one exp per octave of each
 * sample's looked-up optical depth, and with the build-up behind the point (OCTAVES_BEHIND, the
 * fitted octaves) one more bank fetch per sample and light: the column total. The octaves'
 * similarity scaling (octaves.glsl octave_similarity, from the block's g and albedo) fetches
 * nothing: one factor per block and light. */

#define OCCLUSION_DEPTH_IMPOSTOR 1
#define OCCLUSION_BILLBOARD 2

struct Block {
  vec3 centre;
  float scale;
  float optical_depth_scale;
  int prototype;
  float self_shadow;
  int camera_tile;
  vec3 albedo;
  float anisotropy;
  float view_depth;
  bool single_particle;
};

/* The block's depth profile along light `light` on the light line through `point` (od 0 off the
 * block's light impostor). */
Profile light_profile(Block block, int light, vec3 point)
{
  int tile = light_set(light) * P.prototype_count + block.prototype;
  vec4 frame_u = instance_texel(light_frames, P.light_frames_per_row, 2, tile, 0);
  vec4 frame_v = instance_texel(light_frames, P.light_frames_per_row, 2, tile, 1);
  vec3 offset = point - block.centre;
  vec2 local = vec2(dot(offset, frame_u.xyz), dot(offset, frame_v.xyz)) / (block.scale * frame_u.w);
  Profile profile = impostor_profile(light_impostors, P.light_atlas, tile, P.light_layer_stride,
                                     clamp(0.5 * local + 0.5, 0.0, 1.0), frame_u.w);
  if (any(greaterThan(abs(local), vec2(1.0)))) {
    profile.od = 0.0;
  }
  return profile;
}

/* Where `point` lies in light `light`'s slices (light_slices.glsl light_point), and what the
 * slices wrongly hold of the block's own shadow there: they hold the block's profile at the
 * slice boundaries around the point (`own`, one per knot of slice_knots), while its profile at
 * the point's own depth (`shading`) is what shades the point. A block of one particle is the
 * particle the discrete model leaves out of its own shadow: all of its share goes.
 * `profile`: the block's light profile (taken once per fragment, at the median sample: the
 * samples' lines are a few texels apart and the profile varies slowly across them). */
struct SlicePoint {
  LightPoint at;
  vec4 own;
  float shading;
};

SlicePoint slice_point(Block block, int light, vec3 point, Profile profile)
{
  LightRecord record = P.lights[light];
  float slices = P.light_slices;
  SlicePoint s;
  s.at = light_point(light, point, slices);
  float centre_depth = dot(block.centre, record.d);
  for (int i = 0; i < 4; i++) {
    float k = clamp(float(s.at.k_lo - 1 + i), 0.0, slices);
    s.own[i] = block.optical_depth_scale *
               profile_before(profile, (slice_depth(k, record.z0, record.z1, slices) - centre_depth) / block.scale);
  }
  s.shading = block.single_particle ? 0.0 :
              block.optical_depth_scale * profile_before(profile, (dot(point, record.d) - centre_depth)
                                                                  / block.scale);
  return s;
}

/* Optical depth from the light: the slices' lookup (light_slices.glsl slice_curve) of the other
 * blocks' share (the knots less the block's own) plus the block's own profile at the point,
 * times the light's optical depth scale (its record's optical_depth_scale: 1 for a sun, k for a sky light,
 * core/sky.py). Texture fetches: one slice_knots, 1 or 2 (1.75 on average; 2 before). */
float direct_optical_depth(int light, SlicePoint s)
{
  float others = slice_curve(slice_knots(light, s.at, P.light_slices) - s.own, s.at.kf - float(s.at.k_lo));
  return P.lights[light].optical_depth_scale * max(others + s.shading, 0.0);
}

/* direct_optical_depth toward the light's own side (light_sides.glsl; `reversed` a constant at
 * each call). A reversed light reads its set's slices from the other end: the column total less
 * the other blocks' share in front of the point from the set's side, less the block's own profile
 * at the point from that side; the block's own share from the far side is its whole od less that
 * profile, so the optical depth is the total less direct_optical_depth, and for a block of one
 * particle (left out of its own shadow) less its whole od too. One more bank fetch per sample:
 * the total. */
float sided_direct_optical_depth(Block block, int light, bool reversed, SlicePoint s, Profile own)
{
#ifdef REVERSED_LIGHTS
  if (reversed) {
    float scale = P.lights[light].optical_depth_scale;
    float own_whole = block.single_particle ? block.optical_depth_scale * own.od : 0.0;
    float total = column_total(light, P.light_slices, s.at.uv);
    return reversed_optical_depth(scale * total, direct_optical_depth(light, s) + scale * own_whole);
  }
#endif
  return direct_optical_depth(light, s);
}

Block fetch_block(int index)
{
  vec4 r0 = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, index, 0);
  vec4 r1 = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, index, 1);
  vec4 r2 = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, index, 2);
  vec4 r3 = instance_texel(blocks, P.blocks_per_row, BLOCK_TEXELS, index, 3);
  return Block(r0.xyz, r0.w, r1.x, int(r1.y), r1.z, int(r1.w), r2.xyz, r2.w, r3.x, r3.w > 0.5);
}

/* 1 - exp(-od) without float32 cancellation for a faint block: exp(-od) rounds to within 6e-8 of
 * 1, so below 1e-3 the series (relative error under 5e-11) takes over. */
float opacity(float od)
{
  return (od < 1e-3) ? od * (1.0 - 0.5 * od * (1.0 - od / 3.0)) : 1.0 - exp(-od);
}

/* What light `light` scatters toward the eye at the block's samples (before albedo and the
 * self-shadowing factor). */
vec3 light_colour(Block block, int light, bool reversed, vec3 ray, vec3 points[GATHER_SAMPLES], int samples,
                  vec3 median_point)
{
  vec3 radiance = P.lights[light].radiance;
  float cos_theta = dot(light_travel(light, reversed), -ray);
  Profile own = light_profile(block, light, median_point);
  /* Record 4's w scales g: 1 for a sun, the sky's anisotropy scale for a sky light. */
  float g = block.anisotropy * P.lights[light].anisotropy_scale;
  float similarity = octave_similarity(g, block.albedo);
  /* Per octave (octaves.glsl), the mean over the samples of the light's transmittance. */
  vec4 transmittance = vec4(0.0);
  for (int i = 0; i < samples; i++) {
    float od = sided_direct_optical_depth(block, light, reversed, slice_point(block, light, points[i], own), own);
#ifdef OCTAVES_BEHIND
    transmittance += octave_transmittance(od, octave_behind(light, points[i], P.light_slices, od), similarity);
#else
    transmittance += octave_transmittance(od, 0.0, similarity);
#endif
  }
  transmittance /= float(samples);
  return octave_phase(radiance, cos_theta, g, block.albedo, transmittance);
}

void main()
{
  Block block = fetch_block(block_index);
  vec3 origin, ray;
  float ray_length, t_centre;
  camera_ray(P.inverse_view_projection, P.image_size, gl_FragCoord.xy, origin, ray, ray_length);
  vec4 frame_u = instance_texel(camera_frames, P.camera_frames_per_row, 2, block.camera_tile, 0);
  vec4 frame_v = instance_texel(camera_frames, P.camera_frames_per_row, 2, block.camera_tile, 1);
  vec2 local = ray_impostor_local(origin, ray, block.centre, block.scale, frame_u, frame_v, t_centre);
  if (any(greaterThan(abs(local), vec2(1.0)))) {
    discard;
  }
  Profile profile = impostor_profile(camera_impostors, P.camera_atlas, block.camera_tile, P.camera_layer_stride,
                                     0.5 * local + 0.5, frame_u.w);
  if (profile.od <= 0.0) {
    discard;
  }
  float t_front = t_centre + block.scale * profile.front;
  float t_back = t_centre + block.scale * profile.back;
  float lo = max(t_front, 0.0);
  float hi = min(t_back, ray_length);
  int occlusion = int(P.occlusion);
  if (occlusion != 0) {
    float scene = texelFetch(scene_depth, ivec2(gl_FragCoord.xy), 0).r;
    if (occlusion == OCCLUSION_BILLBOARD) {
      if (scene <= block.view_depth) {
        discard;
      }
    }
    else {
      float origin_depth = dot(P.depth_row, vec4(origin, 1.0));
      hi = min(hi, (scene - origin_depth) / dot(P.depth_row.xyz, ray));
    }
  }
  /* Uniform density in the block: the optical depth scales with the visible part of [front, back]. */
  float visible = (t_back > t_front) ? clamp((hi - lo) / (t_back - t_front), 0.0, 1.0) : float(hi >= lo);
  float optical_depth = block.optical_depth_scale * profile.od * visible;
  if (optical_depth <= 0.0) {
    discard;
  }
  float alpha = opacity(optical_depth);
  /* A block of one particle is lit at its centre, as the discrete model lights a particle.
   * A block of many: what reaches the eye from the visible interval [lo, hi] comes from depth t
   * with weight sigma(t) exp(-int_lo^t sigma), sigma by the block's depth profile; samples at
   * equal quantiles of that weight (where the block's particles really are, not spread
   * uniformly over [front, back]). Local depths z count from the ray's closest approach. */
  float z_lo = (lo - t_centre) / block.scale, z_hi = (hi - t_centre) / block.scale;
  float before_lo = profile_before(profile, z_lo);
  float seen = block.optical_depth_scale * (profile_before(profile, z_hi) - before_lo);
  int samples = block.single_particle ? 1 : GATHER_SAMPLES;
  vec3 points[GATHER_SAMPLES];
  for (int i = 0; i < samples; i++) {
    float quantile = (float(i) + 0.5) / float(samples);
    float z = (seen > 1e-4) ? profile_depth(profile, before_lo - log(1.0 - quantile * (1.0 - exp(-seen)))
                                                                    / block.optical_depth_scale) :
                              mix(z_lo, z_hi, quantile);
    points[i] = block.single_particle ? block.centre : origin + (t_centre + block.scale * z) * ray;
  }
  vec3 median_point = points[samples / 2];
  vec3 colour = vec3(0.0);
  /* The lights read plain, then the reversed ones (light_sides.glsl): no per-light branch. */
  for (int light = 0; light < int(P.plain_lights); light++) {
    colour += light_colour(block, light, false, ray, points, samples, median_point);
  }
#ifdef REVERSED_LIGHTS
  for (int r = 0; r < int(P.reversed_lights); r++) {
    colour += light_colour(block, reversed_slot(r), true, ray, points, samples, median_point);
  }
#endif
  colour *= block.albedo * block.self_shadow;
  gather_out = vec4(alpha * colour, alpha);
}
