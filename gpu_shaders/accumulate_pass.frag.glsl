/* Running mean of jittered frames: previous + (frame - previous) / k for the k-th frame.
 * Texture fetches per pixel: 2. */
void main()
{
  ivec2 texel = ivec2(gl_FragCoord.xy);
  color_out = mix(texelFetch(previous, texel, 0), texelFetch(frame, texel, 0), weight);
}
