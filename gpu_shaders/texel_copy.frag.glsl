/* A copy of texels (textures.py TexelCopy: the light pass's bank tiles into its packed atlas,
 * the impostor pass's accumulated layers into its atlas): the bound viewport is the target
 * rectangle, `shift` the source rectangle's origin less the target's. One fetch. */
void main()
{
  color = texelFetch(source, ivec2(gl_FragCoord.xy) + shift, 0);
}
