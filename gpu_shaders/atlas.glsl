/* Texture coordinate of `uv` (0..1 across tile `tile`) in an Atlas (textures.py), clamped to the
 * tile's edge texel centres so bilinear filtering never reads a neighbouring tile.
 * atlas: (columns, tile texels, width, height). */
vec2 atlas_coord(vec4 atlas, int tile, vec2 uv)
{
  vec2 texel = clamp(uv * atlas.y, vec2(0.5), vec2(atlas.y - 0.5));
  int columns = int(atlas.x);
  return (vec2(float(tile % columns), float(tile / columns)) * atlas.y + texel) / atlas.zw;
}
