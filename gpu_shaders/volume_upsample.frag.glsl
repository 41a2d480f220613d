/* The reduced slice grid's image brought to full resolution (volume_integrate_pass.py): alpha
 * from the full-resolution optical depth; colour the grid's alpha-weighted bilinear mean of its
 * unpremultiplied colour, times that alpha. Fetches per pixel: 1 optical depth, 1 bilinear grid
 * texel. */
void main()
{
  float alpha = opacity(texelFetch(optical_depth, ivec2(gl_FragCoord.xy), 0).r);
  vec4 low = textureLod(grid_image, gl_FragCoord.xy / (grid_scale * grid_size), 0.0);
  vec3 colour = (low.a > 1e-6) ? low.rgb / low.a : vec3(0.0);
  upsampled = vec4(colour * alpha, alpha);
}
