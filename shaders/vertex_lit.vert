// vertex_lit.vert — provides flat and Gouraud shading: lights every vertex in eye space and passes the
// colour on with the INTERP qualifier (flat | smooth | noperspective, defined by glpipe); with TEXTURED
// defined it passes the light terms and texture coordinates instead, for the fragment shader to
// combine with the textured material; expects a_position, a_normal (and a_texcoord) in object space.
#include "transform.glsl"
#include "lighting.glsl"

uniform bool u_two_sided;

in vec3 a_position;
in vec3 a_normal;

#ifdef TEXTURED
in vec2 a_texcoord;
smooth out vec2 v_st;
noperspective out vec2 v_st_affine;
INTERP out vec3 v_A;
INTERP out vec3 v_D;
INTERP out vec3 v_S;
INTERP out vec3 v_A_back;
INTERP out vec3 v_D_back;
INTERP out vec3 v_S_back;
#else
INTERP out vec3 v_color;
INTERP out vec3 v_color_back;
#endif

void main()
{
    vec4 pos_eye = u_modelview * vec4(a_position, 1.0);
    gl_Position = u_projection * pos_eye;
    vec3 normal_eye = u_normal_matrix * a_normal;
#ifdef TEXTURED
    v_st = a_texcoord;
    v_st_affine = a_texcoord;
    light_terms(pos_eye.xyz, normal_eye, v_A, v_D, v_S);
    if (u_two_sided) {
        light_terms(pos_eye.xyz, -normal_eye, v_A_back, v_D_back, v_S_back);
    } else {
        v_A_back = v_A;
        v_D_back = v_D;
        v_S_back = v_S;
    }
#else
    v_color = phong_lighting(pos_eye.xyz, normal_eye);
    v_color_back = u_two_sided ? phong_lighting(pos_eye.xyz, -normal_eye) : v_color;
#endif
}
