// vertex_lit.frag — provides the fragment colour for flat and Gouraud shading; expects v_color and
// v_color_back from vertex_lit.vert (the back colour is used on back faces when two-sided lighting is on).

INTERP in vec3 v_color;
INTERP in vec3 v_color_back;

out vec4 f_color;

void main()
{
    f_color = vec4(gl_FrontFacing ? v_color : v_color_back, 1.0);
}
