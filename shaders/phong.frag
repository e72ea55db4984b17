// phong.frag — provides Phong shading: lights every fragment from the interpolated eye-space position and
// normal; expects v_pos_eye and v_normal_eye from phong.vert.
#include "lighting.glsl"

uniform bool u_two_sided;

INTERP in vec3 v_pos_eye;
INTERP in vec3 v_normal_eye;

out vec4 f_color;

void main()
{
    vec3 n = (u_two_sided && !gl_FrontFacing) ? -v_normal_eye : v_normal_eye;
    f_color = vec4(phong_lighting(v_pos_eye, n), 1.0);
}
