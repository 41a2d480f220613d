/* World triangles through the camera; the linear view depth rides along to the fragment. */
void main()
{
  vec4 world = vec4(position, 1.0);
  gl_Position = view_projection * world;
  /* -(V p).z: exact under perspective-correct interpolation, since it is affine in world space. */
  view_depth = dot(depth_row, world);
}
