"""What a draw's program is, in terms both renderers use: which shader files, the
preprocessor defines glpipe compiles them with, and the uniform values it sets (float32, as
the GL program receives them). Nothing here imports OpenGL: the GL path
(glpipe.gl.renderer) and the reference's CPU model of the shaders (glpipe.reference.glsl)
read the same definitions, so both run the same program on the same numbers.
"""
from __future__ import annotations

import numpy as np

from glpipe.frame import PASSES as PASS_NAMES
from glpipe.scene.model import MAX_LIGHTS

# "linear" is not GLSL noperspective: the shaders send value·w and w, perspective-correct, and
# divide per fragment (SCREEN_LINEAR), since the driver's noperspective clipping makes NaN for an
# edge lying on an earlier clip plane (see shaders/vertex_lit.vert)
QUALIFIER = {"flat": "flat", "perspective": "smooth", "linear": "smooth"}
PROGRAMS = {"flat": "vertex_lit", "gouraud": "vertex_lit", "phong": "phong"}
SAMPLER_NAMES = ("u_tex_color", "u_tex_ambient", "u_tex_diffuse", "u_tex_specular", "u_tex_bump")


def glsl_float(x) -> str:
    """A GLSL literal of the float32 value of ``x``: the shortest decimal that reads back as that
    float64 (a float32 is one exactly), so the compiler's rounding to float32 gives it exactly."""
    return repr(float(np.float32(x)))


def glsl_vec3(v) -> str:
    return "vec3(" + ", ".join(glsl_float(c) for c in v) + ")"


def _binary(color) -> bool:
    return all(c == 0.0 or c == 1.0 for c in np.asarray(color, np.float32))


def texture_defines(slots) -> dict:
    """The preprocessor defines that compile an object's texture slots into the shaders.

    A procedural texture's two colours are constants of the program (TEX_<USE>_COLOR_A/B,
    vec3 literals) where every component of both is 0 or 1 (the checker's white and black, the
    primaries): the driver then folds the products with them away (read from uniforms they
    cost 7-9 % of a Phong + checker frame, benchmarks/run.py). Other colours stay uniforms
    (the macros name them), so scenes that differ only in colour share one program: a new
    program compiles in 0.2-0.7 s here against a frame's milliseconds, and at most 8 x 8 pairs
    of 0/1 colours exist per slot."""
    defines = {}
    if slots:
        defines["TEXTURED"] = "1"
        for s in slots:
            use = s.texture.use.upper()
            defines[f"TEX_{use}"] = "1"
            defines[f"TEX_{use}_KIND"] = str(s.kind)
            defines[f"TEX_{use}_AFFINE"] = "1" if s.affine else "0"
            defines[f"TEX_{use}_MIRROR"] = "1" if s.texture.wrap == "mirror" else "0"
            if s.kind != 0 and _binary(s.color_a) and _binary(s.color_b):
                defines[f"TEX_{use}_COLOR_A"] = glsl_vec3(s.color_a)
                defines[f"TEX_{use}_COLOR_B"] = glsl_vec3(s.color_b)
            else:
                defines[f"TEX_{use}_COLOR_A"] = f"u_tex_color_a[{s.slot}]"
                defines[f"TEX_{use}_COLOR_B"] = f"u_tex_color_b[{s.slot}]"
    return defines


def light_defines(lights) -> dict:
    """The defines that compile the scene's light count and kinds into lighting.glsl
    (``lights``: glpipe.scene.prepare.Lights): a path no light takes is left out, which spares
    the driver evaluating it for every fragment."""
    point = lights.position[:, 3] != 0
    attenuated = point & (lights.attenuation != np.array([1, 0, 0], np.float32)).any(axis=1)
    flag = {True: "1", False: "0"}
    return {"NUM_LIGHTS": str(len(lights)), "LIGHTS_POINT": flag[bool(point.any())],
            "LIGHTS_DIRECTIONAL": flag[bool((~point).any())],
            "LIGHTS_SPOT": flag[bool((lights.spot_cos_cutoff > -1).any())],
            "LIGHTS_ATTENUATED": flag[bool(attenuated.any())]}


def alpha_defines(obj) -> dict:
    """The defines of alpha.glsl an object needs: ALPHA_OUT for a blended one, ALPHA_CUTOFF for
    a cut-out one (glpipe.scene.blending), VERTEX_ALPHA with either where the mesh's colours are
    RGBA; none for others, whose programs keep their text."""
    defines = {}
    if obj.blended:
        defines["ALPHA_OUT"] = "1"
    if obj.alpha_cutoff > 0:
        defines["ALPHA_CUTOFF"] = "1"
    colors = obj.mesh.colors
    if defines and colors is not None and colors.shape[1] == 4:
        # RGBA vertex colours: their alpha, interpolated as a_alpha -> v_alpha, multiplies the
        # fragment's (an opaque object's program, and an RGB mesh's, keep their text)
        defines["VERTEX_ALPHA"] = "1"
    return defines


def program_defines(shading: str, interpolation: str, slots=(), light_defs: dict | None = None,
                    passes=(), colored: bool = False, two_sided: bool = True,
                    alpha_defs: dict | None = None) -> dict:
    """All the defines of an object's program (``light_defs``: ``light_defines(lights)``;
    ``passes``: the ID/normal/texcoord outputs drawn, names from ``glpipe.frame.PASSES`` (True:
    all four), each compiled in by its PASS_<NAME>; ``colored``: the mesh has per-vertex colours).
    Each is compiled in only where it is used, so every other program keeps its exact text."""
    qualifier = "flat" if shading == "flat" else QUALIFIER[interpolation]
    defines = {"INTERP": qualifier, **texture_defines(slots)}
    if passes:
        defines["PASSES"] = "1"
        for name in (PASS_NAMES if passes is True else passes):
            defines[f"PASS_{name.upper()}"] = "1"
    if colored:
        defines["VERTEX_COLOR"] = "1"
    if shading != "flat" and interpolation == "linear":
        defines["SCREEN_LINEAR"] = "1"
    if PROGRAMS[shading] == "vertex_lit" and not two_sided:
        # the back colour would be lit per vertex (a select evaluates both sides) and
        # interpolated for nothing: a sixth of the 10k-triangle Gouraud frame (benchmarks/run.py)
        defines["SINGLE_SIDED"] = "1"
    if light_defs is not None:
        defines.update(light_defs)
    if alpha_defs:
        defines.update(alpha_defs)
    return defines


def program_files(shading: str) -> tuple[str, str]:
    base = PROGRAMS[shading]
    return f"{base}.vert", f"{base}.frag"


def uniform_values(prep, draw, slots) -> dict:
    """name -> value of every uniform glpipe sets for ``draw``: float32 arrays (matrices
    column-major, as GLSL stores them: row i is column i), Python ints and bools."""
    out = {"u_modelview": draw.modelview.T, "u_projection": draw.projection.T,
           "u_normal_matrix": draw.normal_matrix.T, "u_two_sided": bool(draw.obj.two_sided)}
    material = draw.obj.material
    L = prep.lights
    n = len(L)

    def pad(a, cols):
        full = np.zeros((MAX_LIGHTS, cols) if cols else (MAX_LIGHTS,), np.float32)
        full[:n] = a
        return full
    out.update({
        "u_num_lights": n,
        "u_light_position": pad(L.position, 4), "u_light_ambient": pad(L.ambient, 3),
        "u_light_diffuse": pad(L.diffuse, 3), "u_light_specular": pad(L.specular, 3),
        "u_light_spot_direction": pad(L.spot_direction, 3),
        "u_light_spot_cos_cutoff": pad(L.spot_cos_cutoff, 0),
        "u_light_spot_exponent": pad(L.spot_exponent, 0), "u_light_attenuation": pad(L.attenuation, 3),
        "u_global_ambient": prep.global_ambient,
        "u_mat_ambient": np.asarray(material.ambient, np.float32),
        "u_mat_diffuse": np.asarray(material.diffuse, np.float32),
        "u_mat_specular": np.asarray(material.specular, np.float32),
        "u_mat_emission": np.asarray(material.emission, np.float32),
        "u_mat_shininess": float(np.float32(material.shininess)),
    })
    if draw.obj.blended or draw.obj.alpha_cutoff > 0:
        out.update({"u_opacity": float(np.float32(material.opacity)),
                    "u_alpha_cutoff": float(np.float32(draw.obj.alpha_cutoff))})
    if slots:
        scale = np.ones((5, 2), np.float32)
        p0 = np.zeros((5, 4), np.float32)
        p1 = np.zeros((5, 4), np.float32)
        ca = np.zeros((5, 3), np.float32)
        cb = np.zeros((5, 3), np.float32)
        bump_height = 0.0
        for s in slots:
            i = s.slot
            scale[i], p0[i], p1[i], ca[i], cb[i] = s.scale, s.p0, s.p1, s.color_a, s.color_b
            if s.slot == 4:
                bump_height = float(np.float32(s.texture.bump_height))
            out[SAMPLER_NAMES[i]] = i
        out.update({"u_tex_scale": scale, "u_tex_p0": p0, "u_tex_p1": p1, "u_tex_color_a": ca,
                    "u_tex_color_b": cb, "u_bump_height": bump_height})
    return out
