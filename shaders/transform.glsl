// transform.glsl — provides the object->eye->clip matrices as uniforms; expects float32 matrices set by
// glpipe (the reference uses the same values, so both renderers start from identical numbers).

uniform mat4 u_modelview;      // object -> eye
uniform mat4 u_projection;     // eye -> clip
uniform mat3 u_normal_matrix;  // (modelview 3x3)^-T times a power of two: object normals -> eye normals (normalise them)
