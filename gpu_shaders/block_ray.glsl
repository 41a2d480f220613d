/* The pixel's camera ray and where it meets a block's camera impostor (shared by the PAPER
 * gather and the VOLUME injection). */

/* The ray of fragment `frag` from the near plane (t = 0) to the far plane (t = ray_length). */
void camera_ray(mat4 inverse_view_projection, vec2 viewport, vec2 frag, out vec3 origin, out vec3 ray,
                out float ray_length)
{
  vec2 ndc = 2.0 * frag / viewport - 1.0;
  vec4 near4 = inverse_view_projection * vec4(ndc, -1.0, 1.0);
  vec4 far4 = inverse_view_projection * vec4(ndc, 1.0, 1.0);
  origin = near4.xyz / near4.w;
  ray = far4.xyz / far4.w - origin;
  ray_length = length(ray);
  ray /= ray_length;
}

/* The impostor seen along d (the block's camera impostor direction, u x v of its frame) stands
 * in for the block seen along the ray: the ray's closest approach to the centre, turned by the
 * rotation taking the ray onto d, gives the texel, and depths count along the ray from there
 * (exact for a sphere under any projection). Returns the texel's local coordinate (outside
 * [-1, 1]^2: the ray misses the impostor) and the ray distance of the closest approach. */
vec2 ray_impostor_local(vec3 origin, vec3 ray, vec3 centre, float scale, vec4 frame_u, vec4 frame_v,
                        out float t_centre)
{
  vec3 d = cross(frame_u.xyz, frame_v.xyz);
  float along = dot(ray, d);
  t_centre = dot(centre - origin, ray);
  if (along < -0.99) {
    return vec2(2.0);
  }
  vec3 offset = origin + t_centre * ray - centre;
  vec3 axis = cross(ray, d);
  vec3 turned = offset + cross(axis, offset) + cross(axis, cross(axis, offset)) / (1.0 + along);
  return vec2(dot(turned, frame_u.xyz), dot(turned, frame_v.xyz)) / (scale * frame_u.w);
}
