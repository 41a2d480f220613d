/* Light slices (architecture.md): slice k = 1..S at depth z0 + k (z1 - z0) / S holds the optical
 * depth from the light down to it. */
float slice_depth(float k, float z0, float z1, float slices)
{
  return z0 + k * (z1 - z0) / slices;
}

float fraction_before(float depth, float front, float back)
{
  return (back > front) ? clamp((depth - front) / (back - front), 0.0, 1.0) : float(depth >= front);
}

/* Depth slices of an impostor (impostor_pass.py): slice k = 1..DEPTH_SLICES at local depth
 * E (-1 + 2k / DEPTH_SLICES) holds the optical depth in front of it, four slices to a layer. */
vec4 depth_slice_depths(int group, float extent)
{
  vec4 k = vec4(float(4 * group + 1), float(4 * group + 2), float(4 * group + 3), float(4 * group + 4));
  return extent * (-1.0 + 2.0 * k / float(DEPTH_SLICES));
}

/* A block's optical depth along one impostor texel's line as a function of local depth:
 * total od, [front, back] and the depth slices (all local units, bilinear like the texel). */
struct Profile {
  float od;
  float front;
  float back;
  float extent;
  float before[DEPTH_SLICES];
};

/* Where an impostor tile and its depth slice layers lie in the atlas (atlas_tile_origin), for a
 * shader that reads one tile at many texels. */
struct ImpostorTile {
  vec2 origin;
  vec2 layer_origin[DEPTH_SLICES / 4];
};

ImpostorTile locate_impostor_tile(AtlasLayout atlas, int tile, int layer_stride)
{
  ImpostorTile t;
  t.origin = atlas_tile_origin(atlas, tile);
  for (int layer = 0; layer < DEPTH_SLICES / 4; layer++) {
    t.layer_origin[layer] = atlas_tile_origin(atlas, tile + (layer + 1) * layer_stride);
  }
  return t;
}

/* The Profile at `uv` (0..1 across the tile) of impostor tile `t`. od is 0 where no particle
 * covers the texel. Only the layers holding depth slices first..last are read (the others left
 * 0): 1 + their layer count fetches. */
Profile impostor_profile_at(sampler2D impostors, AtlasLayout atlas, ImpostorTile t, vec2 uv, float extent, int first,
                            int last)
{
  Profile p;
  vec2 texel_at = atlas_tile_texel(atlas, uv);
  vec4 texel = textureLod(impostors, (t.origin + texel_at) / atlas.size, 0.0);
  p.extent = extent;
  p.od = (texel.a > 0.0) ? texel.r : 0.0;
  /* Bilinear: empty texels are all zero, so depth / coverage averages the covered neighbours. */
  p.front = (texel.a > 0.0) ? texel.g / texel.a : 0.0;
  p.back = (texel.a > 0.0) ? texel.b / texel.a : 0.0;
  for (int layer = 0; layer < DEPTH_SLICES / 4; layer++) {
    /* Constant bounds, so the loops unroll and before[] stays in registers. */
    vec4 group = (layer >= first / 4 && layer <= last / 4)
                 ? textureLod(impostors, (t.layer_origin[layer] + texel_at) / atlas.size, 0.0)
                 : vec4(0.0);
    for (int c = 0; c < 4; c++) {
      p.before[4 * layer + c] = group[c];
    }
  }
  return p;
}

/* The whole Profile: 1 + DEPTH_SLICES / 4 fetches. */
Profile impostor_profile(sampler2D impostors, AtlasLayout atlas, int tile, int layer_stride, vec2 uv, float extent)
{
  return impostor_profile_at(impostors, atlas, locate_impostor_tile(atlas, tile, layer_stride), uv, extent, 0,
                             DEPTH_SLICES - 1);
}

/* Optical depth in front of local depth z, for z in depth slice interval k ([-E + k step,
 * -E + (k + 1) step]): linear there, through the slices' values clipped to [front, back]. */
float slice_before(Profile p, int k, float z)
{
  if (p.od <= 0.0 || z <= p.front) {
    return 0.0;
  }
  if (z >= p.back) {
    return p.od;
  }
  float step = 2.0 * p.extent / float(DEPTH_SLICES);
  float z_lo = -p.extent + float(k) * step;
  float z_hi = z_lo + step;
  float f_lo = (k > 0 && z_lo > p.front) ? p.before[k - 1] : 0.0;
  float f_hi = (z_hi < p.back) ? max(p.before[k], f_lo) : p.od;
  z_lo = max(z_lo, p.front);
  z_hi = min(z_hi, p.back);
  return clamp(mix(f_lo, f_hi, (z - z_lo) / max(z_hi - z_lo, 1e-30)), 0.0, p.od);
}

/* Optical depth in front of local depth z: piecewise linear through (front, 0), the depth
 * slices inside [front, back] and (back, od); with one slice it is the uniform-density ramp. */
float profile_before(Profile p, float z)
{
  float step = 2.0 * p.extent / float(DEPTH_SLICES);
  return slice_before(p, clamp(int(floor((z + p.extent) / step)), 0, DEPTH_SLICES - 1), z);
}

/* The local depth where the optical depth in front reaches `target` (the inverse of
 * profile_before on [front, back]). */
float profile_depth(Profile p, float target)
{
  float step = 2.0 * p.extent / float(DEPTH_SLICES);
  float z_prev = p.front, f_prev = 0.0;
  for (int k = 0; k < DEPTH_SLICES; k++) {
    float z_k = -p.extent + float(k + 1) * step;
    if (z_k <= p.front) {
      continue;
    }
    float z_next = min(z_k, p.back);
    float f_next = (z_k < p.back) ? clamp(p.before[k], f_prev, p.od) : p.od;
    if (f_next >= target) {
      return mix(z_prev, z_next, clamp((target - f_prev) / max(f_next - f_prev, 1e-30), 0.0, 1.0));
    }
    if (z_k >= p.back) {
      break;
    }
    z_prev = z_next;
    f_prev = f_next;
  }
  return p.back;
}
