// vertex_lit.vert — provides flat and Gouraud shading: lights every vertex in eye space and passes the
// colour on with the INTERP qualifier (flat | smooth, defined by glpipe); with TEXTURED defined it passes
// the light terms and texture coordinates instead, for the fragment shader to combine with the textured
// material; expects a_position, a_normal (and a_texcoord; a_color, the vertex's rho_a and rho_d, with
// VERTEX_COLOR) in object space.
// SINGLE_SIDED (glpipe defines it for an object that is not two-sided) leaves out the back faces' colour:
// without it the back colour is computed per vertex and interpolated beside the front one.
// Screen-linear values (SCREEN_LINEAR defined, and v_st_affine always) are not declared noperspective: they
// are sent as value·w, perspective-correct, beside w itself, and the fragment shader divides. The
// quotient is the screen-linear value (perspective weights are the screen weights times w / w_fragment),
// and clipping then interpolates them in clip space, as every smooth value. The driver's own
// noperspective clipping measures its parameter in NDC, which is 0/0 for an edge lying on a plane
// clipped earlier (Mesa, draw_pipe_clip.c, interp()): the new vertex, and every pixel of its
// triangles, would get NaN.
#include "transform.glsl"
#include "lighting.glsl"

uniform bool u_two_sided;

in vec3 a_position;
in vec3 a_normal;

#ifdef TEXTURED
in vec2 a_texcoord;
smooth out vec2 v_st;
smooth out vec2 v_st_affine;      // st·w
INTERP out vec3 v_A;
INTERP out vec3 v_D;
INTERP out vec3 v_S;
#ifndef SINGLE_SIDED
INTERP out vec3 v_A_back;
INTERP out vec3 v_D_back;
INTERP out vec3 v_S_back;
#endif
#else
INTERP out vec3 v_color;
#ifndef SINGLE_SIDED
INTERP out vec3 v_color_back;
#endif
#endif
smooth out float v_w;               // clip w
#ifdef VERTEX_COLOR
in vec3 a_color;                    // rho_a and rho_d of this vertex
#ifdef TEXTURED
INTERP out vec3 v_rgb;              // applied per fragment with the textured material
#endif
#endif

// the normal and texcoord passes (glpipe's render(passes=...)): the normal interpolated like the
// colour (INTERP, value·w under SCREEN_LINEAR), st always perspective-correct
#ifdef PASS_NORMAL
INTERP out vec3 v_pass_normal;
#endif
#ifdef PASS_TEXCOORD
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
    vec3 normal_eye = u_normal_matrix * a_normal;
#ifdef TEXTURED
    v_st = a_texcoord;
    v_st_affine = a_texcoord * gl_Position.w;
    light_terms(pos_eye.xyz, normal_eye, v_A, v_D, v_S);
#ifndef SINGLE_SIDED
    if (u_two_sided) {
        light_terms(pos_eye.xyz, -normal_eye, v_A_back, v_D_back, v_S_back);
    } else {
        v_A_back = v_A;
        v_D_back = v_D;
        v_S_back = v_S;
    }
#endif
#elif defined(VERTEX_COLOR)
    v_color = phong_lighting_rgb(pos_eye.xyz, normal_eye, a_color);
#ifndef SINGLE_SIDED
    v_color_back = u_two_sided ? phong_lighting_rgb(pos_eye.xyz, -normal_eye, a_color) : v_color;
#endif
#else
    v_color = phong_lighting(pos_eye.xyz, normal_eye);
#ifndef SINGLE_SIDED
    v_color_back = u_two_sided ? phong_lighting(pos_eye.xyz, -normal_eye) : v_color;
#endif
#endif
    v_w = gl_Position.w;
#ifdef PASS_NORMAL
    v_pass_normal = normal_eye;
#endif
#ifdef PASS_TEXCOORD
    v_pass_st = a_texcoord;
#endif
#ifdef VERTEX_ALPHA
    v_alpha = a_alpha;
#ifdef SCREEN_LINEAR
    v_alpha *= gl_Position.w;
#endif
#endif
#if defined(VERTEX_COLOR) && defined(TEXTURED)
    v_rgb = a_color;
#ifdef SCREEN_LINEAR
    v_rgb *= gl_Position.w;
#endif
#endif
#ifdef SCREEN_LINEAR
#ifdef PASS_NORMAL
    v_pass_normal *= gl_Position.w;
#endif
#ifdef TEXTURED
    v_A *= gl_Position.w;
    v_D *= gl_Position.w;
    v_S *= gl_Position.w;
#ifndef SINGLE_SIDED
    v_A_back *= gl_Position.w;
    v_D_back *= gl_Position.w;
    v_S_back *= gl_Position.w;
#endif
#else
    v_color *= gl_Position.w;
#ifndef SINGLE_SIDED
    v_color_back *= gl_Position.w;
#endif
#endif
#endif
}
