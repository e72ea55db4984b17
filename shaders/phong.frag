// phong.frag — provides Phong shading: lights every fragment from the interpolated eye-space position and
// normal (bump-mapped and with textured coefficients when TEXTURED is defined); expects the outputs of
// phong.vert.
#include "lighting.glsl"
#include "texturing.glsl"

#ifdef TEXTURED
smooth in vec2 v_st;
noperspective in vec2 v_st_affine;
INTERP in vec3 v_tangent_s;
INTERP in vec3 v_tangent_t;
#endif

uniform bool u_two_sided;

INTERP in vec3 v_pos_eye;
INTERP in vec3 v_normal_eye;

out vec4 f_color;

void main()
{
    vec3 n = (u_two_sided && !gl_FrontFacing) ? -v_normal_eye : v_normal_eye;
#ifdef TEXTURED
    n = bump_normal(n, v_tangent_s, v_tangent_t, v_st, v_st_affine);
    vec3 rho_a, rho_d, rho_s, emission, A, D, S;
    textured_material(v_st, v_st_affine, rho_a, rho_d, rho_s, emission);
    light_terms(v_pos_eye, n, A, D, S);
    f_color = vec4(combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission), 1.0);
#else
    f_color = vec4(phong_lighting(v_pos_eye, n), 1.0);
#endif
}
