/* One instanced quad per particle and impostor tile (all of a call's tiles in one draw, the
 * particles already in each tile's (u, v, d) axes: impostor_pass.py _tile_particles), covering
 * its disc in the tile's (u, v) window [-E, E]^2 of the main tiles (the additive draw's targets
 * have their layout; the atlas's layers are copies of it). Fetches per vertex: 2 (the record). */
void main()
{
  vec4 sphere = instance_texel(particles, per_row, 2, gl_InstanceID, 0);     /* u, v, d, radius */
  vec4 material = instance_texel(particles, per_row, 2, gl_InstanceID, 1);   /* density, smooth, tile, E */
  particle_density = material.x;
  particle_smooth = material.y;
  particle_radius = sphere.w;
  particle_depth = sphere.z;
  extent = material.w;
  int tile = int(material.z);
  int columns = int(atlas_columns);
  vec2 origin = vec2(float(tile % columns), float(tile / columns)) * atlas_tile_texels;
  tile_rect = vec4(origin, origin + atlas_tile_texels);
  disc_offset = corner * sphere.w;
  vec2 pixel = origin + (0.5 + 0.5 * (sphere.xy + disc_offset) / extent) * atlas_tile_texels;
  gl_Position = vec4(2.0 * pixel / atlas_size - 1.0, 0.0, 1.0);
}
