/* Texel k of an instance's record in an InstanceData texture (textures.py):
 * records of `texels` texels, `per_row` records to a texture row. */
vec4 instance_texel(sampler2D data, int per_row, int texels, int instance, int k)
{
  return texelFetch(data, ivec2((instance % per_row) * texels + k, instance / per_row), 0);
}
