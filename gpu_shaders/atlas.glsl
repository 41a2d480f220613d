/* Tile `tile`'s lower-left corner in texels. In float arithmetic: llvmpipe divides integers lane
 * by lane, and a light lookup or an impostor profile finds a tile per fetch. Exact: (tile + 0.5)
 * / columns lies at least 0.5 / columns from a whole number. */
vec2 atlas_tile_origin(AtlasLayout atlas, int tile)
{
  float row = floor((float(tile) + 0.5) / atlas.columns);
  return vec2(float(tile) - row * atlas.columns, row) * atlas.tile_texels;
}

/* The texel position of `uv` inside any tile, clamped to the edge texel centres. */
vec2 atlas_tile_texel(AtlasLayout atlas, vec2 uv)
{
  return clamp(uv * atlas.tile_texels, vec2(0.5), vec2(atlas.tile_texels - 0.5));
}

/* Texture coordinate of `uv` (0..1 across tile `tile`) in an Atlas (textures.py), clamped to the
 * tile's edge texel centres so bilinear filtering never reads a neighbouring tile. */
vec2 atlas_coord(AtlasLayout atlas, int tile, vec2 uv)
{
  return (atlas_tile_origin(atlas, tile) + atlas_tile_texel(atlas, uv)) / atlas.size;
}
