// alpha.glsl — provides fragment_alpha(): the fragment's alpha, the material's opacity times the alpha of
// the diffuse and color image textures (procedural textures are opaque); expects texturing.glsl before it.
// glpipe defines ALPHA_OUT for a blended object (main() writes the alpha to f_color.a) and ALPHA_CUTOFF for
// a cut-out one (main() discards fragments whose alpha is below u_alpha_cutoff); with neither, nothing here
// is compiled in and an opaque object's program is what it was. With VERTEX_ALPHA (RGBA vertex colours) main()
// multiplies fragment_alpha()'s result by the interpolated vertex alpha.
#if defined(ALPHA_OUT) || defined(ALPHA_CUTOFF)
uniform float u_opacity;
uniform float u_alpha_cutoff;

#ifdef TEXTURED
float fragment_alpha(vec2 st_persp, vec2 st_affine)
{
    float a = u_opacity;
#ifdef TEX_DIFFUSE
#if TEX_DIFFUSE_KIND == 0
    a *= TEX_SAMPLE(DIFFUSE, SLOT_DIFFUSE, u_tex_diffuse).a;
#endif
#endif
#ifdef TEX_COLOR
#if TEX_COLOR_KIND == 0
    a *= TEX_SAMPLE(COLOR, SLOT_COLOR, u_tex_color).a;
#endif
#endif
    return a;
}
#else
float fragment_alpha()
{
    return u_opacity;
}
#endif
#endif
