/* One instanced quad per particle, covering its disc in the impostor's (u, v) window [-E, E]^2. */
void main()
{
  vec4 sphere = instance_texel(particles, per_row, 2, gl_InstanceID, 0);
  vec4 material = instance_texel(particles, per_row, 2, gl_InstanceID, 1);
  particle_density = material.x;
  particle_smooth = material.y;
  particle_radius = sphere.w;
  particle_depth = dot(sphere.xyz, axis_d.xyz);
  vec2 centre = vec2(dot(sphere.xyz, axis_u.xyz), dot(sphere.xyz, axis_v.xyz));
  disc_offset = corner * sphere.w;
  gl_Position = vec4((centre + disc_offset) / axis_d.w, 0.0, 1.0);
}
