// vertex_lit.frag — provides the fragment colour for flat and Gouraud shading; expects v_color and
// v_color_back from vertex_lit.vert (the back colour is used on back faces when two-sided lighting is
// on), or with TEXTURED the light terms v_A/v_D/v_S, combined here with the textured material; value·w
// varyings (see vertex_lit.vert) are divided by v_w here.
// A bump map needs a normal per fragment, so under flat and Gouraud shading it has no effect.
#include "lighting.glsl"
#include "texturing.glsl"

#ifdef TEXTURED
smooth in vec2 v_st;
smooth in vec2 v_st_affine;       // st·w
INTERP in vec3 v_A;
INTERP in vec3 v_D;
INTERP in vec3 v_S;
INTERP in vec3 v_A_back;
INTERP in vec3 v_D_back;
INTERP in vec3 v_S_back;
#else
INTERP in vec3 v_color;
INTERP in vec3 v_color_back;
#endif
smooth in float v_w;
#if defined(VERTEX_COLOR) && defined(TEXTURED)
INTERP in vec3 v_rgb;
#endif
#ifdef SCREEN_LINEAR
#define SCREEN(v) ((v) / v_w)
#else
#define SCREEN(v) (v)
#endif

out vec4 f_color;

void main()
{
#ifdef TEXTURED
    vec3 rho_a, rho_d, rho_s, emission;
#ifdef VERTEX_COLOR
    textured_material(v_st, v_st_affine / v_w, SCREEN(v_rgb), rho_a, rho_d, rho_s, emission);
#else
    textured_material(v_st, v_st_affine / v_w, rho_a, rho_d, rho_s, emission);
#endif
    f_color = gl_FrontFacing
        ? vec4(combine_lighting(SCREEN(v_A), SCREEN(v_D), SCREEN(v_S), rho_a, rho_d, rho_s, emission), 1.0)
        : vec4(combine_lighting(SCREEN(v_A_back), SCREEN(v_D_back), SCREEN(v_S_back), rho_a, rho_d, rho_s,
                                emission), 1.0);
#else
    f_color = vec4(SCREEN(gl_FrontFacing ? v_color : v_color_back), 1.0);
#endif
}
