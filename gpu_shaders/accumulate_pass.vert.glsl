/* Clip-space corners: the quad covers the accumulation target. */
void main()
{
  gl_Position = vec4(corner, 0.0, 1.0);
}
