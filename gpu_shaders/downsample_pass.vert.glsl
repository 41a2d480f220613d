/* Clip-space corners: the quad covers the low-resolution target. */
void main()
{
  gl_Position = vec4(corner, 0.0, 1.0);
}
