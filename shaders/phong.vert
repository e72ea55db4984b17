// phong.vert — provides Phong shading's inputs: the eye-space position and normal (and, with TEXTURED,
// texture coordinates and the surface tangents along s and t), interpolated with the INTERP qualifier
// (flat | smooth) and, with SCREEN_LINEAR defined, sent as value·w for a screen-linear result (see
// vertex_lit.vert); expects a_position and a_normal (a_texcoord, a_tangent_s, a_tangent_t; a_color
// with VERTEX_COLOR) in object space.
#include "transform.glsl"

in vec3 a_position;
in vec3 a_normal;

INTERP out vec3 v_pos_eye;
INTERP out vec3 v_normal_eye;
smooth out float v_w;               // clip w: the fragment shader divides the value·w varyings by it

#ifdef VERTEX_COLOR
in vec3 a_color;
INTERP out vec3 v_rgb;              // the vertex colour: rho_a and rho_d per fragment
#endif

#ifdef TEXTURED
in vec2 a_texcoord;
in vec3 a_tangent_s;
in vec3 a_tangent_t;
smooth out vec2 v_st;
smooth out vec2 v_st_affine;      // st·w: screen-linear st
INTERP out vec3 v_tangent_s;
INTERP out vec3 v_tangent_t;
#endif

#ifdef PASS_TEXCOORD
// the texcoord pass (glpipe's render(passes=...)): st always perspective-correct
#ifndef TEXTURED
in vec2 a_texcoord;
#endif
smooth out vec2 v_pass_st;
#endif

#ifdef VERTEX_ALPHA
in float a_alpha;                   // the vertex colour's alpha (RGBA colours; alpha.glsl's ALPHA_OUT/CUTOFF)
INTERP out float v_alpha;
#endif

void main()
{
    vec4 pos_eye = u_modelview * vec4(a_position, 1.0);
    gl_Position = u_projection * pos_eye;
    v_pos_eye = pos_eye.xyz;
    v_normal_eye = u_normal_matrix * a_normal;
#ifdef TEXTURED
    v_st = a_texcoord;
    v_st_affine = a_texcoord * gl_Position.w;
    // tangents are directions in the surface: they transform with the modelview itself
    v_tangent_s = mat3(u_modelview) * a_tangent_s;
    v_tangent_t = mat3(u_modelview) * a_tangent_t;
#endif
    v_w = gl_Position.w;
#ifdef PASS_TEXCOORD
    v_pass_st = a_texcoord;
#endif
#ifdef VERTEX_ALPHA
    v_alpha = a_alpha;
#ifdef SCREEN_LINEAR
    v_alpha *= gl_Position.w;
#endif
#endif
#ifdef VERTEX_COLOR
    v_rgb = a_color;
#ifdef SCREEN_LINEAR
    v_rgb *= gl_Position.w;
#endif
#endif
#ifdef SCREEN_LINEAR
    v_pos_eye *= gl_Position.w;
    v_normal_eye *= gl_Position.w;
#ifdef TEXTURED
    v_tangent_s *= gl_Position.w;
    v_tangent_t *= gl_Position.w;
#endif
#endif
}
