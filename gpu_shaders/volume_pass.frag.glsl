/* Froxel injection of one block at one pixel (volume_pass.py): the camera impostor texel where the
 * pixel's ray passes the block gives its depth profile; the ray interval [lo, hi] is clipped by the
 * near and far planes and the scene depth; output j holds the block's optical depth in slices
 * 4 (first + j) + 0..3 (target index first + j < K/4) or, for target K/4, (od albedo, od g), or
 * for target K/4 + 1 (the full-resolution draw of a reduced grid) the total optical depth.
 *
 * Texture fetches per fragment: block record 3 (texelFetch), camera frame 2, impostor texel and
 * its depth slice layers 1 + DEPTH_SLICES / 4 = 3, scene depth 1 when occlusion is on: 9, for
 * every draw (ceil((K/4 + 1) / 6) draws: 2 at K = 32). */

/* View depth of slice boundary k (0..K): exponential over [near, far]. */
float froxel_depth(float k)
{
  return P.froxels.x * pow(P.froxels.y / P.froxels.x, k / P.viewport.z);
}

struct Ray {
  vec3 origin;
  vec3 direction;
  float origin_depth;
  float depth_per_t;
  float t_centre;
  float lo;
  float hi;
};

/* The profile's optical depth in front of ray distance t, for t clamped to [lo, hi]. */
float before_on_ray(Profile profile, Ray r, float scale, float t)
{
  return profile_before(profile, (clamp(t, r.lo, r.hi) - r.t_centre) / scale);
}

/* Output target `target`: slices 4 target + 0..3 (target < K/4), each the profile's optical depth
 * between its boundaries (one profile evaluation per boundary, none for a group outside
 * [lo, hi]); or (od albedo, od g) of the visible interval (target K/4). */
vec4 target_value(int target, Profile profile, Ray r, float scale, float od_scale, vec4 material)
{
  int groups = int(P.viewport.z) / 4;
  if (target > groups + 1) {
    return vec4(0.0);
  }
  if (target == groups + 1) {
    return vec4(od_scale * (before_on_ray(profile, r, scale, r.hi) - before_on_ray(profile, r, scale, r.lo)));
  }
  if (target == groups) {
    return od_scale * (before_on_ray(profile, r, scale, r.hi) - before_on_ray(profile, r, scale, r.lo)) * material;
  }
  float t_first = (froxel_depth(float(4 * target)) - r.origin_depth) / r.depth_per_t;
  float t_last = (froxel_depth(float(4 * target + 4)) - r.origin_depth) / r.depth_per_t;
  if (t_last <= r.lo || t_first >= r.hi) {
    return vec4(0.0);
  }
  vec4 result;
  float before_a = before_on_ray(profile, r, scale, t_first);
  for (int c = 0; c < 4; c++) {
    float t_b = (c == 3) ? t_last : (froxel_depth(float(4 * target + c + 1)) - r.origin_depth) / r.depth_per_t;
    float before_b = before_on_ray(profile, r, scale, t_b);
    result[c] = od_scale * (before_b - before_a);
    before_a = before_b;
  }
  return result;
}

void main()
{
  vec4 r0 = instance_texel(blocks, P.counts.x, BLOCK_TEXELS, block_index, 0);
  vec4 r1 = instance_texel(blocks, P.counts.x, BLOCK_TEXELS, block_index, 1);
  vec4 r2 = instance_texel(blocks, P.counts.x, BLOCK_TEXELS, block_index, 2);
  int camera_tile = int(r1.w);
  Ray r;
  float ray_length;
  camera_ray(P.inverse_view_projection, P.viewport.xy, gl_FragCoord.xy, r.origin, r.direction, ray_length);
  vec4 frame_u = instance_texel(camera_frames, P.counts.y, 2, camera_tile, 0);
  vec4 frame_v = instance_texel(camera_frames, P.counts.y, 2, camera_tile, 1);
  vec2 local = ray_impostor_local(r.origin, r.direction, r0.xyz, r0.w, frame_u, frame_v, r.t_centre);
  if (any(greaterThan(abs(local), vec2(1.0)))) {
    discard;
  }
  Profile profile = impostor_profile(camera_impostors, P.camera_atlas, camera_tile, P.layers.x,
                                     0.5 * local + 0.5, frame_u.w);
  if (profile.od <= 0.0) {
    discard;
  }
  r.origin_depth = dot(P.depth_row, vec4(r.origin, 1.0));
  r.depth_per_t = dot(P.depth_row.xyz, r.direction);
  /* Within the froxels' [near, far] too, so that the material and total optical depth targets
   * hold the same medium as the slices' sum: a ray from inside the cloud otherwise weights the
   * albedo by medium in front of near that no slice holds (the mean albedo came out 8 % above
   * the cloud's in tests/test_fuzz.py). */
  r.lo = max(max(r.t_centre + r0.w * profile.front, 0.0), (P.froxels.x - r.origin_depth) / r.depth_per_t);
  r.hi = min(min(r.t_centre + r0.w * profile.back, ray_length), (P.froxels.y - r.origin_depth) / r.depth_per_t);
  if (P.froxels.w > 0.5) {
    /* The image pixel under this grid texel's centre (P.froxels.z image pixels per texel). */
    float scene = texelFetch(scene_depth, ivec2(gl_FragCoord.xy * P.froxels.z), 0).r;
    r.hi = min(r.hi, (scene - r.origin_depth) / r.depth_per_t);
  }
  if (r.hi <= r.lo) {
    discard;
  }
  int first = int(P.viewport.w);
  vec4 material = vec4(r2.xyz, r2.w);
  froxels0 = target_value(first + 0, profile, r, r0.w, r1.x, material);
  froxels1 = target_value(first + 1, profile, r, r0.w, r1.x, material);
  froxels2 = target_value(first + 2, profile, r, r0.w, r1.x, material);
  froxels3 = target_value(first + 3, profile, r, r0.w, r1.x, material);
  froxels4 = target_value(first + 4, profile, r, r0.w, r1.x, material);
  froxels5 = target_value(first + 5, profile, r, r0.w, r1.x, material);
}
