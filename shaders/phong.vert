// phong.vert — provides Phong shading's inputs: the eye-space position and normal, interpolated with the
// INTERP qualifier; expects a_position and a_normal in object space.
#include "transform.glsl"

in vec3 a_position;
in vec3 a_normal;

INTERP out vec3 v_pos_eye;
INTERP out vec3 v_normal_eye;

void main()
{
    vec4 pos_eye = u_modelview * vec4(a_position, 1.0);
    gl_Position = u_projection * pos_eye;
    v_pos_eye = pos_eye.xyz;
    v_normal_eye = u_normal_matrix * a_normal;
}
