/* Clip-space corners: the quad covers the bound viewport whatever matrices are loaded. */
void main()
{
  uv = corner * 0.5 + 0.5;
  gl_Position = vec4(corner, 0.0, 1.0);
}
