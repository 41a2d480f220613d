/* Froxel injection of one block at one pixel (volume_pass.py): the block's camera impostor read
 * along the pixel's own ray (RayProfile: RAY_PARTS depth profiles, each at the texel where the ray
 * passes its depth) gives the optical depth along the ray; the ray interval [lo, hi] is clipped by
 * the near and far planes and the scene depth. One shader a draw: output j writes target
 * FIRST_TARGET + j, of DRAW_TARGETS: slices 4 (FIRST_TARGET + j) + 0..3 (a target below K/4),
 * (od albedo, od g) (target K/4), or the total optical depth (target K/4 + 1: the grid's, in the
 * material's draw, and the full-resolution draw of a reduced grid, whose depth test skips the
 * pixels that volume_opaque.frag.glsl found opaque).
 *
 * Texture fetches per fragment: per ray part its impostor texel 1 and the depth slice layers its
 * depth range reads (1, or 2 for the parts that straddle the two layers: 10 layers for 8 parts),
 * scene depth 1 when occlusion is on: 19 at RAY_PARTS = 8 (4 at 1; 36 at the FINE depth detail's
 * 16 parts of 16 depth slices, parts 4, 8 and 12 straddling two layers), for every draw
 * (ceil((K/4 + 1) / 6) draws: 2 at K = 32 and 40, and one more at full resolution for a reduced grid).
 * The block record (3 texels) and its camera frame (2) are fetched per vertex and come as flat
 * inputs (gather_pass.vert.glsl BLOCK_RECORD_OUT); the atlas tiles' origins once per fragment,
 * not per fetch (ImpostorTile). Ray profile evaluations (RayProfile: RAY_RAMPS
 * multiply-adds each, no texture fetch): 2 (the block's ray interval's ends: the material and the
 * total take their difference), and in a draw with slice targets one for each of its froxel
 * boundaries strictly inside that interval (boundary_values; it was 4 a slice target + 1 for every
 * fragment: docs/architecture.md "Injection"). */

/* View depth of slice boundary k (0..K): exponential over [near, far]. */
float froxel_depth(float k)
{
  return P.froxel_near * pow(P.froxel_far / P.froxel_near, k / P.froxel_slices);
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

#if RAY_PARTS > DEPTH_SLICES
#  define RAY_RAMPS RAY_PARTS
#else
#  define RAY_RAMPS DEPTH_SLICES
#endif

/* The block along one ray: RAY_PARTS impostor profiles, part j covering the block's local
 * depths (along the impostor's direction d) [-E + 2E j / RAY_PARTS, -E + 2E (j + 1) / RAY_PARTS]
 * (E its extent), each read at the texel where the ray passes that part's middle depth. The
 * impostor is taken along d and the ray crosses the block at an angle to it: read at one texel
 * (RAY_PARTS 1, the ray turned onto d), every depth sees the block turned by that angle (the
 * parallax, docs/accuracy.md). Here the ray keeps its own line: at local ray distance z from its
 * closest approach it lies at depth offset_d + z along and at texel local + z drift.
 *
 * Within one part and one depth slice interval a profile is linear in depth, so the optical
 * depth in front of ray distance z is a sum of RAY_RAMPS = max(RAY_PARTS, DEPTH_SLICES) clamped
 * ramps, ramp r rising by od[r] from z = start[r] over 1 / rate[r]: an evaluation is RAY_RAMPS
 * multiply-adds, with no array read at a computed index (llvmpipe makes those ladders of
 * branches and runs every branch: 25 evaluations took about twice the rest of the fragment). */
struct RayProfile {
  float start[RAY_RAMPS];
  float rate[RAY_RAMPS];
  float od[RAY_RAMPS];
};

/* Optical depth along the ray in front of local ray distance z (already over `along`: a
 * column's optical depth per depth, seen slanted). */
float ray_profile_before(RayProfile rp, float z)
{
  float sum = 0.0;
  for (int r = 0; r < RAY_RAMPS; r++) {
    sum += rp.od[r] * clamp((z - rp.start[r]) * rp.rate[r], 0.0, 1.0);
  }
  return sum;
}

/* The RayProfile of the ray with closest approach `offset` (world, from the block's centre) to a
 * block of `scale` in impostor tile `tile` (frame u, v, E = frame_u.w; d = u x v), or with
 * RAY_PARTS 1 of the ray turned onto d through texel `local` (offset 0, ray d); false when
 * every part is empty. front, back: the medium's extent in local ray distance.
 * Texture fetches: per part 1 + the depth slice layers its range reads (1 or 2). */
bool ray_profile(vec3 offset, vec3 ray, float scale, vec4 frame_u, vec4 frame_v, int tile, vec2 turned,
                 out RayProfile rp, out float front, out float back)
{
  vec3 d = cross(frame_u.xyz, frame_v.xyz);
  float extent = frame_u.w;
#if RAY_PARTS == 1
  float along = 1.0, offset_d = 0.0;
  vec2 local = turned, drift = vec2(0.0);
#else
  float along = max(dot(ray, d), 0.1);
  float offset_d = dot(offset, d) / scale;
  vec2 local = vec2(dot(offset, frame_u.xyz), dot(offset, frame_v.xyz)) / (scale * extent);
  vec2 drift = vec2(dot(ray, frame_u.xyz), dot(ray, frame_v.xyz)) / extent;
#endif
  front = 1e30;
  back = -1e30;
  ImpostorTile impostor = locate_impostor_tile(P.camera_atlas, tile, P.camera_layer_stride);
  for (int j = 0; j < RAY_PARTS; j++) {
    float middle = extent * (-1.0 + (2.0 * float(j) + 1.0) / float(RAY_PARTS));
    vec2 at = local + ((middle - offset_d) / along) * drift;
    /* The depth slices (knots at -E + 2E (k + 1) / DEPTH_SLICES) this part's range reads. */
    int first = max(j * DEPTH_SLICES / RAY_PARTS - 1, 0);
    int last = min((j + 1) * DEPTH_SLICES / RAY_PARTS, DEPTH_SLICES - 1);
    Profile q = impostor_profile_at(camera_impostors, P.camera_atlas, impostor, 0.5 * at + 0.5, extent, first, last);
    if (any(greaterThan(abs(at), vec2(1.0)))) {
      q.od = 0.0;
    }
    /* A constant trip count, so that both loops unroll and the ramps stay in registers. */
    for (int i = 0; i < RAY_RAMPS / RAY_PARTS; i++) {
      int r = j * (RAY_RAMPS / RAY_PARTS) + i;
      int k = r * DEPTH_SLICES / RAY_RAMPS;
      float lo = max(extent * (-1.0 + 2.0 * float(r) / float(RAY_RAMPS)), q.front);
      float hi = min(extent * (-1.0 + 2.0 * float(r + 1) / float(RAY_RAMPS)), q.back);
      bool filled = q.od > 0.0 && hi > lo;
#if RAY_RAMPS == DEPTH_SLICES
      /* Ramp r is depth slice interval k itself, so slice_before at its ends is a slice value (or
       * 0 in front of the medium, od behind it): slice_before's values without its
       * interpolation's arithmetic (the image within 1e-5). */
      float z_lo = extent * (-1.0 + 2.0 * float(r) / float(RAY_RAMPS));
      float slice_lo = (k > 0) ? q.before[max(k - 1, 0)] : 0.0;
      float at_lo = (z_lo <= q.front) ? 0.0 : ((z_lo >= q.back) ? q.od : clamp(slice_lo, 0.0, q.od));
      float at_hi = (hi >= q.back) ? q.od : clamp(max(q.before[k], (z_lo > q.front) ? slice_lo : 0.0), 0.0, q.od);
      rp.od[r] = filled ? (at_hi - at_lo) / along : 0.0;
#else
      rp.od[r] = filled ? (slice_before(q, k, hi) - slice_before(q, k, lo)) / along : 0.0;
#endif
      rp.start[r] = (lo - offset_d) / along;
      rp.rate[r] = along / max(hi - lo, 1e-30);
      front = filled ? min(front, rp.start[r]) : front;
      back = filled ? max(back, (hi - offset_d) / along) : back;
    }
  }
  return back > front;
}

/* The ray profile's optical depth in front of ray distance t, for t clamped to [lo, hi]. */
float before_on_ray(RayProfile profile, Ray r, float scale, float t)
{
  return ray_profile_before(profile, (clamp(t, r.lo, r.hi) - r.t_centre) / scale);
}

/* Ray distance of froxel boundary k. */
float froxel_t(Ray r, float k)
{
  return (froxel_depth(k) - r.origin_depth) / r.depth_per_t;
}

/* Fractional froxel boundary index of ray distance t: boundary k sits at froxel_t(r, k). */
float froxel_index(Ray r, float t)
{
  float depth = max(r.origin_depth + t * r.depth_per_t, 1e-30);
  return P.froxel_slices * log(depth / P.froxel_near) / log(P.froxel_far / P.froxel_near);
}

#if FIRST_TARGET < FROXEL_GROUPS && DRAW_SLICE_TARGETS > 0
/* The profile's optical depth in front of this draw's froxel boundaries 4 FIRST_TARGET + i (i =
 * 0 .. 4 DRAW_SLICE_TARGETS). Only the boundaries inside the block's ray interval [lo, hi] are
 * evaluated, by a loop whose trip count varies (llvmpipe runs it until every pixel of a block of
 * pixels is done); in front of lo the value is the one at lo, behind hi the one at hi. */
void boundary_values(RayProfile profile, Ray r, float scale, float at_lo, float at_hi,
                     out float before[DRAW_BOUNDARIES])
{
  int base = 4 * FIRST_TARGET;
  float k_lo = froxel_index(r, r.lo), k_hi = froxel_index(r, r.hi);
  for (int i = 0; i < DRAW_BOUNDARIES; i++) {
    before[i] = (float(base + i) <= k_lo) ? at_lo : at_hi;
  }
  int first = max(int(ceil(k_lo)), base), last = min(int(floor(k_hi)), base + DRAW_BOUNDARIES - 1);
  for (int k = first; k <= last; k++) {
    before[k - base] = before_on_ray(profile, r, scale, froxel_t(r, float(k)));
  }
}
#endif

void main()
{
  vec4 r0 = block_centre, r1 = block_extra_out, r2 = block_material;
  vec4 frame_u = camera_frame_u, frame_v = camera_frame_v;
  int camera_tile = int(r1.w);
  Ray r;
  float ray_length;
  camera_ray(P.inverse_view_projection, P.target_size, gl_FragCoord.xy, r.origin, r.direction, ray_length);
  r.t_centre = dot(r0.xyz - r.origin, r.direction);
  vec2 turned = vec2(0.0);
#if RAY_PARTS == 1
  turned = ray_impostor_local(r.origin, r.direction, r0.xyz, r0.w, frame_u, frame_v, r.t_centre);
  if (any(greaterThan(abs(turned), vec2(1.0)))) {
    discard;
  }
#endif
  RayProfile profile;
  float front, back;
  if (!ray_profile(r.origin + r.t_centre * r.direction - r0.xyz, r.direction, r0.w, frame_u, frame_v, camera_tile,
                   turned, profile, front, back)) {
    discard;
  }
  r.origin_depth = dot(P.depth_row, vec4(r.origin, 1.0));
  r.depth_per_t = dot(P.depth_row.xyz, r.direction);
  /* Within the froxels' [near, far] too, so that the material and total optical depth targets
   * hold the same medium as the slices' sum: a ray from inside the cloud otherwise weights the
   * albedo by medium in front of near that no slice holds (the mean albedo came out 8 % above
   * the cloud's in tests/test_fuzz.py). */
  r.lo = max(max(r.t_centre + r0.w * front, 0.0), (P.froxel_near - r.origin_depth) / r.depth_per_t);
  r.hi = min(min(r.t_centre + r0.w * back, ray_length), (P.froxel_far - r.origin_depth) / r.depth_per_t);
  if (P.occlusion > 0.5) {
    /* The image pixel under this grid texel's centre (P.grid_scale image pixels per texel). */
    float scene = texelFetch(scene_depth, ivec2(gl_FragCoord.xy * P.grid_scale), 0).r;
    r.hi = min(r.hi, (scene - r.origin_depth) / r.depth_per_t);
  }
  if (r.hi <= r.lo) {
    discard;
  }
  /* FIRST_TARGET and DRAW_TARGETS are compile-time (one shader a draw, volume_pass.py): llvmpipe
   * runs both sides of every branch, so the outputs a draw does not write must not be computed. */
  float at_lo = before_on_ray(profile, r, r0.w, r.lo), at_hi = before_on_ray(profile, r, r0.w, r.hi);
  float visible = r1.x * (at_hi - at_lo);
#if FIRST_TARGET > FROXEL_GROUPS
  froxels0 = vec4(visible);
#else
  float before[DRAW_BOUNDARIES];
#  if DRAW_SLICE_TARGETS > 0
  boundary_values(profile, r, r0.w, at_lo, at_hi, before);
#  endif
  vec4 material = vec4(r2.xyz, r2.w);
  /* Output slot j: slices 4 (FIRST_TARGET + j) + c, c = 0..3 (below DRAW_SLICE_TARGETS), then the
   * material (target K/4) or the total optical depth. The conditions are compile-time; the index
   * is clamped so that the branch not taken stays inside before[] (DRAW_BOUNDARIES >= 5). */
#  define SLICES_AT(i) (r1.x * (vec4(before[i + 1], before[i + 2], before[i + 3], before[i + 4]) \
                                - vec4(before[i], before[i + 1], before[i + 2], before[i + 3])))
#  define FROXEL_OUT(slot, out) \
    out = (slot < DRAW_SLICE_TARGETS) ? SLICES_AT(4 * min(slot, max(DRAW_SLICE_TARGETS - 1, 0))) : \
          visible * ((FIRST_TARGET + slot == FROXEL_GROUPS) ? material : vec4(1.0));
  FROXEL_OUT(0, froxels0)
#  if DRAW_TARGETS > 1
  FROXEL_OUT(1, froxels1)
#  endif
#  if DRAW_TARGETS > 2
  FROXEL_OUT(2, froxels2)
#  endif
#  if DRAW_TARGETS > 3
  FROXEL_OUT(3, froxels3)
#  endif
#  if DRAW_TARGETS > 4
  FROXEL_OUT(4, froxels4)
#  endif
#  if DRAW_TARGETS > 5
  FROXEL_OUT(5, froxels5)
#  endif
#endif
}
