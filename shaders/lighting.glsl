// lighting.glsl — provides phong_lighting(pos_eye, normal_eye): the lecture's Phong model with coloured
// lights, the 9 reflection coefficients and OpenGL spot/attenuation; expects eye-space inputs and the
// u_mat_* / u_light_* uniforms declared here (glpipe sets them from the scene).

#define MAX_LIGHTS 8

uniform vec3 u_mat_ambient;
uniform vec3 u_mat_diffuse;
uniform vec3 u_mat_specular;
uniform vec3 u_mat_emission;
uniform float u_mat_shininess;
uniform vec3 u_global_ambient;

uniform int u_num_lights;
// Eye space. w = 0: directional, xyz = unit vector towards the light; w = 1: point light position.
uniform vec4 u_light_position[MAX_LIGHTS];
uniform vec3 u_light_ambient[MAX_LIGHTS];
uniform vec3 u_light_diffuse[MAX_LIGHTS];
uniform vec3 u_light_specular[MAX_LIGHTS];
uniform vec3 u_light_spot_direction[MAX_LIGHTS];   // eye space, unit length
uniform float u_light_spot_cos_cutoff[MAX_LIGHTS]; // -1: not a spotlight
uniform float u_light_spot_exponent[MAX_LIGHTS];
uniform vec3 u_light_attenuation[MAX_LIGHTS];      // constant, linear, quadratic

// I = emission + global_ambient*rho_a
//     + sum_i atten_i*spot_i*(Ia*rho_a + Id*rho_d*lambert + Is*rho_s*phong^f), clamped to [0, 1].
// The specular term is 0 where lambert is 0: a light behind the surface makes no highlight.
vec3 phong_lighting(vec3 pos_eye, vec3 normal_eye)
{
    vec3 m = normalize(normal_eye);
    vec3 v = normalize(-pos_eye);             // the eye sits at the origin of eye space
    vec3 color = u_mat_emission + u_global_ambient * u_mat_ambient;
    for (int i = 0; i < u_num_lights; ++i) {
        vec3 s;
        float factor = 1.0;
        if (u_light_position[i].w == 0.0) {
            s = u_light_position[i].xyz;
        } else {
            s = u_light_position[i].xyz - pos_eye;
            float d = length(s);
            vec3 k = u_light_attenuation[i];
            factor = 1.0 / (k.x + k.y * d + k.z * d * d);
        }
        vec3 s_hat = normalize(s);
        if (u_light_spot_cos_cutoff[i] > -1.0) {
            float c = dot(-s_hat, u_light_spot_direction[i]);
            factor *= (c < u_light_spot_cos_cutoff[i]) ? 0.0
                    : ((u_light_spot_exponent[i] == 0.0) ? 1.0 : pow(max(c, 0.0), u_light_spot_exponent[i]));
        }
        float lambert = max(dot(s_hat, m), 0.0);
        vec3 h = s_hat + v;                   // half-way vector of the unit vectors
        float h_len = length(h);
        float phong = (h_len > 0.0) ? max(dot(h, m) / h_len, 0.0) : 0.0;
        float spec = 0.0;
        if (lambert > 0.0)
            spec = (u_mat_shininess == 0.0) ? 1.0 : pow(phong, u_mat_shininess);
        color += factor * (u_light_ambient[i] * u_mat_ambient
                           + u_light_diffuse[i] * u_mat_diffuse * lambert
                           + u_light_specular[i] * u_mat_specular * spec);
    }
    return clamp(color, 0.0, 1.0);
}
