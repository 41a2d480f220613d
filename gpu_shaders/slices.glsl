/* Light slices (architecture.md): slice k = 1..S at depth z0 + k (z1 - z0) / S holds the optical
 * depth from the light down to it; a block adds the part of its [front, back] interval before it. */
float slice_depth(float k, float z0, float z1, float slices)
{
  return z0 + k * (z1 - z0) / slices;
}

float fraction_before(float depth, float front, float back)
{
  return (back > front) ? clamp((depth - front) / (back - front), 0.0, 1.0) : float(depth >= front);
}
