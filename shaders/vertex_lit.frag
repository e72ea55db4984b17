// vertex_lit.frag — provides the fragment colour for flat and Gouraud shading; expects v_color and
// v_color_back from vertex_lit.vert (the back colour is used on back faces when two-sided lighting is
// on), or with TEXTURED the light terms v_A/v_D/v_S, combined here with the textured material; value·w
// varyings (see vertex_lit.vert) are divided by v_w here.
// A bump map needs a normal per fragment, so under flat and Gouraud shading it has no effect.
#ifdef PASS_NORMAL
// precise (GLSL 4.00, here from ARB_gpu_shader5): the normal pass's arithmetic as written; a
// driver without the extension computes it as it compiles it (llvmpipe has it)
#extension GL_ARB_gpu_shader5 : enable
#ifdef GL_ARB_gpu_shader5
#define PASS_PRECISE precise
#else
#define PASS_PRECISE
#endif
#endif
#include "lighting.glsl"
#include "texturing.glsl"
#include "alpha.glsl"

#ifdef TEXTURED
smooth in vec2 v_st;
smooth in vec2 v_st_affine;       // st·w
INTERP in vec3 v_A;
INTERP in vec3 v_D;
INTERP in vec3 v_S;
#ifndef SINGLE_SIDED
INTERP in vec3 v_A_back;
INTERP in vec3 v_D_back;
INTERP in vec3 v_S_back;
#endif
#else
INTERP in vec3 v_color;
#ifndef SINGLE_SIDED
INTERP in vec3 v_color_back;
#endif
#endif
smooth in float v_w;
#if defined(VERTEX_COLOR) && defined(TEXTURED)
INTERP in vec3 v_rgb;
#endif
#ifdef VERTEX_ALPHA
INTERP in float v_alpha;          // the vertex colour's alpha (value·w under SCREEN_LINEAR)
#endif
#ifdef SCREEN_LINEAR
#define SCREEN(v) ((v) / v_w)
#else
#define SCREEN(v) (v)
#endif

#ifdef PASSES
// render(passes=...): extra colour attachments of the same draw, so the depth test picks one
// fragment for the colour and every pass alike (see glpipe/gl/renderer.py, PASS_ATTACHMENTS)
layout(location = 0) out vec4 f_color;
// each pass compiled in only where asked (glpipe defines PASS_<NAME> with PASSES): one left
// out costs no output, no varying and, for face_id, no gl_PrimitiveID
#ifdef PASS_OBJECT_ID
layout(location = 1) out int f_object_id;
uniform int u_object_id;
#endif
#ifdef PASS_FACE_ID
layout(location = 2) out int f_face_id;       // gl_PrimitiveID: the face's index in the draw
#endif
#ifdef PASS_NORMAL
// eye space, as interpolated, unit length (pass_unit_normal): x, y and z one float attachment
// each, a 4-byte texel llvmpipe clears a row at a time (an RGBA32F one pixel by pixel); texcoord
// keeps location 4
layout(location = 3) out float f_normal_x;
layout(location = 5) out float f_normal_y;
layout(location = 6) out float f_normal_z;
INTERP in vec3 v_pass_normal;
#endif
#ifdef PASS_TEXCOORD
layout(location = 4) out vec4 f_texcoord;
smooth in vec2 v_pass_st;
#endif
#else
out vec4 f_color;
#endif

#ifdef PASS_NORMAL
// unit length as glpipe.frame.unit_normals computes it in float32 on the reference, so both
// agree bit for bit: v * (1 / sqrt(x*x + y*y + z*z)), summed in that order. precise forbids
// the compiler to fuse the sum into fma's or to approximate 1/sqrt (without it the examples
// agreed too, but nothing promised it); GLSL's normalize() in llvmpipe differed from this by
// up to 3 x 2^-24 (benchmarks/passes_agreement.py)
vec3 pass_unit_normal(vec3 v)
{
    PASS_PRECISE float len2 = v.x * v.x + v.y * v.y + v.z * v.z;
    PASS_PRECISE float inv_len = 1.0 / sqrt(len2);
    PASS_PRECISE vec3 unit = v * inv_len;
    return unit;
}
#endif

void main()
{
#ifdef TEXTURED
    vec3 rho_a, rho_d, rho_s, emission;
#ifdef VERTEX_COLOR
    textured_material(v_st, v_st_affine / v_w, SCREEN(v_rgb), rho_a, rho_d, rho_s, emission);
#else
    textured_material(v_st, v_st_affine / v_w, rho_a, rho_d, rho_s, emission);
#endif
#ifdef SINGLE_SIDED
    f_color = vec4(combine_lighting(SCREEN(v_A), SCREEN(v_D), SCREEN(v_S), rho_a, rho_d, rho_s, emission), 1.0);
#else
    f_color = gl_FrontFacing
        ? vec4(combine_lighting(SCREEN(v_A), SCREEN(v_D), SCREEN(v_S), rho_a, rho_d, rho_s, emission), 1.0)
        : vec4(combine_lighting(SCREEN(v_A_back), SCREEN(v_D_back), SCREEN(v_S_back), rho_a, rho_d, rho_s,
                                emission), 1.0);
#endif
#else
#ifdef SINGLE_SIDED
    f_color = vec4(SCREEN(v_color), 1.0);
#else
    f_color = vec4(SCREEN(gl_FrontFacing ? v_color : v_color_back), 1.0);
#endif
#endif
#if defined(ALPHA_OUT) || defined(ALPHA_CUTOFF)
    // blending and cut-outs (alpha.glsl; glpipe/scene/blending.py)
#ifdef TEXTURED
    float alpha = fragment_alpha(v_st, v_st_affine / v_w);
#else
    float alpha = fragment_alpha();
#endif
#ifdef VERTEX_ALPHA
    alpha *= SCREEN(v_alpha);       // after the opacity and the textures' alpha (reference/blend.py)
#endif
#ifdef ALPHA_CUTOFF
    if (alpha < u_alpha_cutoff)
        discard;
#endif
#ifdef ALPHA_OUT
    f_color.a = alpha;
#endif
#endif
#ifdef PASS_OBJECT_ID
    f_object_id = u_object_id;
#endif
#ifdef PASS_FACE_ID
    f_face_id = gl_PrimitiveID;
#endif
#ifdef PASS_NORMAL
    vec3 unit_normal = pass_unit_normal(SCREEN(v_pass_normal));
    f_normal_x = unit_normal.x;
    f_normal_y = unit_normal.y;
    f_normal_z = unit_normal.z;
#endif
#ifdef PASS_TEXCOORD
    f_texcoord = vec4(v_pass_st, 0.0, 0.0);
#endif
}
