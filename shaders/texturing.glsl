// texturing.glsl — provides the five texture slots (color, ambient, diffuse, specular, bump) and
// textured_material() / bump_normal(); expects texture coordinates in v_st (perspective-correct) and
// v_st_affine (screen-linear) from the vertex shader, and the u_tex_* uniforms glpipe sets.
#include "procedural.glsl"

#define SLOT_COLOR 0
#define SLOT_AMBIENT 1
#define SLOT_DIFFUSE 2
#define SLOT_SPECULAR 3
#define SLOT_BUMP 4

uniform sampler2D u_tex_color;
uniform sampler2D u_tex_ambient;
uniform sampler2D u_tex_diffuse;
uniform sampler2D u_tex_specular;
uniform sampler2D u_tex_bump;

// Which slots exist, and each one's kind, coordinates and wrap, are compile-time choices
// (glpipe defines TEX_<USE>, TEX_<USE>_KIND, TEX_<USE>_AFFINE, TEX_<USE>_MIRROR): the driver
// then runs only the lookups an object uses. TEX_<USE>_COLOR_A/B are a procedural slot's two
// colours: vec3 literals where each component of both is 0 or 1 (the products then fold away),
// else the u_tex_color_* uniforms (so other colours share one program). The other parameters
// are uniforms.
uniform vec2 u_tex_scale[5];       // repetitions along s and t
uniform vec4 u_tex_p0[5];
uniform vec4 u_tex_p1[5];
uniform vec3 u_tex_color_a[5];
uniform vec3 u_tex_color_b[5];
uniform float u_bump_height;

// the lookup coordinate of a slot: texture coordinates times the repetitions
vec2 tex_coord(int slot, bool affine, vec2 st_persp, vec2 st_affine)
{
    return (affine ? st_affine : st_persp) * u_tex_scale[slot];
}

// kind 0: the image, folded into [0, 1] first for mirrored repeat (then looked up clamped)
vec4 tex_lookup(int slot, int kind, bool mirror, sampler2D image, vec2 u, vec3 color_a, vec3 color_b)
{
    if (kind != 0)
        return procedural_texture(kind, u, u_tex_p0[slot], u_tex_p1[slot], color_a, color_b);
    if (mirror)
        u = 1.0 - abs(fract(u * 0.5) * 2.0 - 1.0);
    return texture(image, u);
}

#define TEX_SAMPLE(USE, SLOT, IMAGE) \
    tex_lookup(SLOT, TEX_##USE##_KIND, TEX_##USE##_MIRROR != 0, IMAGE, \
               tex_coord(SLOT, TEX_##USE##_AFFINE != 0, st_persp, st_affine), \
               TEX_##USE##_COLOR_A, TEX_##USE##_COLOR_B)

// The material with its textures applied: color adds to the emission (the face glows),
// ambient/diffuse/specular multiply those coefficients.
// With VERTEX_COLOR the vertex colour rgb stands for the material's ambient and diffuse.
#ifdef VERTEX_COLOR
void textured_material(vec2 st_persp, vec2 st_affine, vec3 rgb, out vec3 rho_a, out vec3 rho_d,
                       out vec3 rho_s, out vec3 emission)
#else
void textured_material(vec2 st_persp, vec2 st_affine, out vec3 rho_a, out vec3 rho_d, out vec3 rho_s,
                       out vec3 emission)
#endif
{
#ifdef VERTEX_COLOR
    rho_a = rgb;
    rho_d = rgb;
#else
    rho_a = u_mat_ambient;
    rho_d = u_mat_diffuse;
#endif
    rho_s = u_mat_specular;
    emission = u_mat_emission;
#ifdef TEX_COLOR
    emission += TEX_SAMPLE(COLOR, SLOT_COLOR, u_tex_color).rgb;
#endif
#ifdef TEX_AMBIENT
    rho_a *= TEX_SAMPLE(AMBIENT, SLOT_AMBIENT, u_tex_ambient).rgb;
#endif
#ifdef TEX_DIFFUSE
    rho_d *= TEX_SAMPLE(DIFFUSE, SLOT_DIFFUSE, u_tex_diffuse).rgb;
#endif
#ifdef TEX_SPECULAR
    rho_s *= TEX_SAMPLE(SPECULAR, SLOT_SPECULAR, u_tex_specular).rgb;
#endif
}

// Blinn's bump mapping: the height h (the bump texture's red channel) tilts the normal,
// n' = n + k*(h_s (n x P_t) - h_t (n x P_s)) with P_s, P_t the surface tangents along s and t
// and h_s, h_t central differences one texel (1/256 for procedural heights) apart.
vec3 bump_normal(vec3 normal_eye, vec3 tangent_s, vec3 tangent_t, vec2 st_persp, vec2 st_affine)
{
#ifdef TEX_BUMP
    vec2 u = tex_coord(SLOT_BUMP, TEX_BUMP_AFFINE != 0, st_persp, st_affine);
    vec2 step_u = (TEX_BUMP_KIND != 0) ? vec2(1.0 / 256.0) : 1.0 / vec2(textureSize(u_tex_bump, 0));
    bool mirror = TEX_BUMP_MIRROR != 0;
    float h_px = tex_lookup(SLOT_BUMP, TEX_BUMP_KIND, mirror, u_tex_bump, u + vec2(step_u.x, 0.0),
                              TEX_BUMP_COLOR_A, TEX_BUMP_COLOR_B).r;
    float h_mx = tex_lookup(SLOT_BUMP, TEX_BUMP_KIND, mirror, u_tex_bump, u - vec2(step_u.x, 0.0),
                              TEX_BUMP_COLOR_A, TEX_BUMP_COLOR_B).r;
    float h_py = tex_lookup(SLOT_BUMP, TEX_BUMP_KIND, mirror, u_tex_bump, u + vec2(0.0, step_u.y),
                              TEX_BUMP_COLOR_A, TEX_BUMP_COLOR_B).r;
    float h_my = tex_lookup(SLOT_BUMP, TEX_BUMP_KIND, mirror, u_tex_bump, u - vec2(0.0, step_u.y),
                              TEX_BUMP_COLOR_A, TEX_BUMP_COLOR_B).r;
    // d h / d s = d h / d u * scale
    float h_s = (h_px - h_mx) / (2.0 * step_u.x) * u_tex_scale[SLOT_BUMP].x;
    float h_t = (h_py - h_my) / (2.0 * step_u.y) * u_tex_scale[SLOT_BUMP].y;
    vec3 n = normalize(normal_eye);
    return n + u_bump_height * (h_s * cross(n, tangent_t) - h_t * cross(n, tangent_s));
#else
    return normal_eye;
#endif
}
