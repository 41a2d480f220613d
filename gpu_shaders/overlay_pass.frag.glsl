/* The cloud image drawn over the viewport (overlay_pass.py). Fetches per pixel: 1. */
void main()
{
  color = texture(image, uv);
}
