/* 1 - exp(-od) without float32 cancellation for a faint pixel: exp(-od) rounds to within 6e-8 of
 * 1, so below 1e-3 the series (relative error under 5e-11) takes over (as gather_pass.frag.glsl). */
float opacity(float od)
{
  return (od < 1e-3) ? od * (1.0 - 0.5 * od * (1.0 - od / 3.0)) : 1.0 - exp(-od);
}
