void main()
{
  depth_out = view_depth;
}
