// lighting.glsl — provides light_terms() (the summed ambient, diffuse and specular light reaching a
// surface point) and phong_lighting() (the lecture's Phong model with the 9 reflection coefficients);
// expects eye-space inputs and the u_mat_* / u_light_* uniforms declared here (glpipe sets them).

#define MAX_LIGHTS 8

uniform vec3 u_mat_ambient;
uniform vec3 u_mat_diffuse;
uniform vec3 u_mat_specular;
uniform vec3 u_mat_emission;
uniform float u_mat_shininess;
uniform vec3 u_global_ambient;

uniform int u_num_lights;
// glpipe defines NUM_LIGHTS, the scene's light count, so the driver can unroll the loop, and
// LIGHTS_POINT / LIGHTS_DIRECTIONAL / LIGHTS_SPOT / LIGHTS_ATTENUATED as 0 or 1 (whether any light
// is of that kind) so only the paths the scene uses are compiled; each one left undefined means 1.
#ifndef NUM_LIGHTS
#define NUM_LIGHTS u_num_lights
#endif
#ifndef LIGHTS_POINT
#define LIGHTS_POINT 1
#endif
#ifndef LIGHTS_DIRECTIONAL
#define LIGHTS_DIRECTIONAL 1
#endif
#ifndef LIGHTS_SPOT
#define LIGHTS_SPOT 1
#endif
#ifndef LIGHTS_ATTENUATED
#define LIGHTS_ATTENUATED 1
#endif
// Eye space. w = 0: directional, xyz = unit vector towards the light; w = 1: point light position.
uniform vec4 u_light_position[MAX_LIGHTS];
uniform vec3 u_light_ambient[MAX_LIGHTS];
uniform vec3 u_light_diffuse[MAX_LIGHTS];
uniform vec3 u_light_specular[MAX_LIGHTS];
uniform vec3 u_light_spot_direction[MAX_LIGHTS];   // eye space, unit length
uniform float u_light_spot_cos_cutoff[MAX_LIGHTS]; // -1: not a spotlight
uniform float u_light_spot_exponent[MAX_LIGHTS];
uniform vec3 u_light_attenuation[MAX_LIGHTS];      // constant, linear, quadratic

// The light arriving at a point, before the material's coefficients multiply it:
//   A = sum_i atten_i*spot_i*Ia,  D = sum_i atten_i*spot_i*Id*lambert,  S = sum_i atten_i*spot_i*Is*phong^f
// lambert = max(s.m/(|s||m|), 0); phong = max(h.m/(|h||m|), 0) with h = s_hat + v_hat; the
// specular term is 0 where lambert is 0 (a light behind the surface makes no highlight).
void light_terms(vec3 pos_eye, vec3 normal_eye, out vec3 A, out vec3 D, out vec3 S)
{
    vec3 m = normalize(normal_eye);
    vec3 v = normalize(-pos_eye);             // the eye sits at the origin of eye space
    A = vec3(0.0);
    D = vec3(0.0);
    S = vec3(0.0);
    for (int i = 0; i < NUM_LIGHTS; ++i) {
        vec3 s = u_light_position[i].xyz;
        float factor = 1.0;
#if LIGHTS_POINT
#if LIGHTS_DIRECTIONAL
        if (u_light_position[i].w != 0.0)
#endif
        {
            s -= pos_eye;
#if LIGHTS_ATTENUATED
            // without attenuation k = (1, 0, 0) and the factor is exactly 1
            float d = length(s);
            vec3 k = u_light_attenuation[i];
            factor = 1.0 / (k.x + k.y * d + k.z * d * d);
#endif
        }
#endif
        vec3 s_hat = normalize(s);
#if LIGHTS_SPOT
        if (u_light_spot_cos_cutoff[i] > -1.0) {
            float c = dot(-s_hat, u_light_spot_direction[i]);
            factor *= (c < u_light_spot_cos_cutoff[i]) ? 0.0
                    : ((u_light_spot_exponent[i] == 0.0) ? 1.0 : pow(max(c, 0.0), u_light_spot_exponent[i]));
        }
#endif
        float lambert = max(dot(s_hat, m), 0.0);
        vec3 h = s_hat + v;                   // half-way vector of the unit vectors
        float h_len = length(h);
        float phong = (h_len > 0.0) ? max(dot(h, m) / h_len, 0.0) : 0.0;
        float spec = 0.0;
        if (lambert > 0.0)
            spec = (u_mat_shininess == 0.0) ? 1.0 : pow(phong, u_mat_shininess);
        A += factor * u_light_ambient[i];
        D += factor * lambert * u_light_diffuse[i];
        S += factor * spec * u_light_specular[i];
    }
}

// I = emission + global_ambient*rho_a + A*rho_a + D*rho_d + S*rho_s, clamped to [0, 1].
vec3 combine_lighting(vec3 A, vec3 D, vec3 S, vec3 rho_a, vec3 rho_d, vec3 rho_s, vec3 emission)
{
    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);
}

vec3 phong_lighting(vec3 pos_eye, vec3 normal_eye)
{
    vec3 A, D, S;
    light_terms(pos_eye, normal_eye, A, D, S);
    return combine_lighting(A, D, S, u_mat_ambient, u_mat_diffuse, u_mat_specular, u_mat_emission);
}

#ifdef VERTEX_COLOR
// A mesh with per-vertex colours (glpipe defines VERTEX_COLOR for it alone): the colour is both
// rho_a and rho_d, as GL's colour material with GL_AMBIENT_AND_DIFFUSE.
vec3 phong_lighting_rgb(vec3 pos_eye, vec3 normal_eye, vec3 rgb)
{
    vec3 A, D, S;
    light_terms(pos_eye, normal_eye, A, D, S);
    return combine_lighting(A, D, S, rgb, rgb, u_mat_specular, u_mat_emission);
}
#endif
