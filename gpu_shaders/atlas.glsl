/* Tile `tile`'s lower-left corner in texels. In float arithmetic: llvmpipe divides integers lane
 * by lane, and a light lookup or an impostor profile finds a tile per fetch. Exact: (tile + 0.5)
 * / columns lies at least 0.5 / columns from a whole number. */
vec2 atlas_tile_origin(vec4 atlas, int tile)
{
  float row = floor((float(tile) + 0.5) / atlas.x);
  return vec2(float(tile) - row * atlas.x, row) * atlas.y;
}

/* The texel position of `uv` inside any tile, clamped to the edge texel centres. */
vec2 atlas_tile_texel(vec4 atlas, vec2 uv)
{
  return clamp(uv * atlas.y, vec2(0.5), vec2(atlas.y - 0.5));
}

/* Texture coordinate of `uv` (0..1 across tile `tile`) in an Atlas (textures.py), clamped to the
 * tile's edge texel centres so bilinear filtering never reads a neighbouring tile.
 * atlas: (columns, tile texels, width, height). */
vec2 atlas_coord(vec4 atlas, int tile, vec2 uv)
{
  return (atlas_tile_origin(atlas, tile) + atlas_tile_texel(atlas, uv)) / atlas.zw;
}
