/* Copy of one bank tile into the packed atlas (light_pass.py _pack_tiles): the bound viewport is
 * the target tile, `shift` the source tile's origin less the target's. One fetch. */
void main()
{
  color = texelFetch(bank, ivec2(gl_FragCoord.xy) + shift, 0);
}
