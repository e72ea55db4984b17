// vertex_lit.vert — provides flat and Gouraud shading: lights every vertex in eye space and passes the
// colour on with the INTERP qualifier (flat | smooth | noperspective, defined by glpipe); expects
// a_position and a_normal in object space.
#include "transform.glsl"
#include "lighting.glsl"

uniform bool u_two_sided;

in vec3 a_position;
in vec3 a_normal;

INTERP out vec3 v_color;
INTERP out vec3 v_color_back;

void main()
{
    vec4 pos_eye = u_modelview * vec4(a_position, 1.0);
    gl_Position = u_projection * pos_eye;
    vec3 normal_eye = u_normal_matrix * a_normal;
    v_color = phong_lighting(pos_eye.xyz, normal_eye);
    v_color_back = u_two_sided ? phong_lighting(pos_eye.xyz, -normal_eye) : v_color;
}
