// phong.frag — provides Phong shading: lights every fragment from the interpolated eye-space position and
// normal (bump-mapped and with textured coefficients when TEXTURED is defined); expects the outputs of
// phong.vert (value·w varyings divided by v_w here).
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
INTERP in vec3 v_tangent_s;
INTERP in vec3 v_tangent_t;
#endif

uniform bool u_two_sided;

INTERP in vec3 v_pos_eye;
INTERP in vec3 v_normal_eye;
smooth in float v_w;
#ifdef VERTEX_COLOR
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
    vec3 pos_eye = SCREEN(v_pos_eye);
    vec3 normal_eye = SCREEN(v_normal_eye);
    vec3 n = (u_two_sided && !gl_FrontFacing) ? -normal_eye : normal_eye;
#ifdef TEXTURED
    vec2 st_affine = v_st_affine / v_w;
    n = bump_normal(n, SCREEN(v_tangent_s), SCREEN(v_tangent_t), v_st, st_affine);
    vec3 rho_a, rho_d, rho_s, emission, A, D, S;
#ifdef VERTEX_COLOR
    textured_material(v_st, st_affine, SCREEN(v_rgb), rho_a, rho_d, rho_s, emission);
#else
    textured_material(v_st, st_affine, rho_a, rho_d, rho_s, emission);
#endif
    light_terms(pos_eye, n, A, D, S);
    f_color = vec4(combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission), 1.0);
#elif defined(VERTEX_COLOR)
    f_color = vec4(phong_lighting_rgb(pos_eye, n, SCREEN(v_rgb)), 1.0);
#else
    f_color = vec4(phong_lighting(pos_eye, n), 1.0);
#endif
#if defined(ALPHA_OUT) || defined(ALPHA_CUTOFF)
    // blending and cut-outs (alpha.glsl; glpipe/scene/blending.py)
#ifdef TEXTURED
    float alpha = fragment_alpha(v_st, st_affine);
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
    vec3 unit_normal = pass_unit_normal(normal_eye);
    f_normal_x = unit_normal.x;
    f_normal_y = unit_normal.y;
    f_normal_z = unit_normal.z;
#endif
#ifdef PASS_TEXCOORD
    f_texcoord = vec4(v_pass_st, 0.0, 0.0);
#endif
}
