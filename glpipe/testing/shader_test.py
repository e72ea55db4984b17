"""piglit's ``.shader_test`` files (shader_runner's format) run on the GL driver and on the
reference's CPU model of the test's shaders.

``parse(path)`` -> a frozen ``ShaderTest``; ``run(test, backend)`` -> a ``Result`` per
backend ("gl": moderngl through glpipe's context, as piglit's shader_runner would;
"reference": the CPU model of the shaders, ``reference.glsl``, between the reference's own
fixed-function stages: clipping (``reference.clip``), the viewport transform, the driver's
rasterization rules (``reference.rasterize``) and interpolation); ``run_both`` adds whether
the model's pixels equal the driver's at every probe, and the first probe where they do not.

What is supported (docs/explanation/piglit.md): ``[require]`` (GLSL/GL versions, profile,
extensions, SIZE), ``[vertex shader]``, ``[vertex shader passthrough]``, ``[fragment shader]``,
``[vertex data]``; in ``[test]``: clear color, clear, uniform (scalars, vectors, matrices,
``name[i]``, struct members), draw rect (NDC and ortho), draw arrays (triangles, strips,
fans), probe rgba|rgb, probe all rgba|rgb, probe rect rgba, relative probe rgba|rgb,
tolerance, ortho, texture rgbw|checkerboard with texparameter, link success|error.
Anything else is SKIP naming what it is: a test needing what the backend lacks is never a
failure.

The compatibility built-ins (``gl_Vertex``, ``gl_FragColor``, ...) are mapped onto core GLSL
in one place, ``compat_to_core``: glpipe's context is a core profile and glslang wants core
GLSL, so a ``#version 110``-``150`` shader becomes ``#version 330 core`` with a small prelude
of declarations, and ``#line`` keeps every message on the test file's own lines.
"""
from __future__ import annotations

import ctypes
import re
import struct
from dataclasses import dataclass, field, replace as _replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from glpipe.errors import GlpipeError, ShaderError

F32 = np.float32
TOLERANCE = 0.01            # piglit's per-channel tolerance unless the test sets one
WINDOW = (250, 250)         # shader_runner's DEFAULT_WINDOW_WIDTH/HEIGHT

PASS, FAIL, SKIP = "PASS", "FAIL", "SKIP"


class Skip(Exception):
    """The test needs what this backend (or the runner) lacks; the message says what."""


# ---------------------------------------------------------------------------- the file
@dataclass(frozen=True)
class Line:
    no: int                 # line number in the .shader_test file (1-based)
    text: str


@dataclass(frozen=True)
class ShaderTest:
    path: Path
    glsl: tuple | None = None           # (op, (major, minor)) of "GLSL >= 1.30"
    gl: tuple | None = None             # (op, (major, minor)) of "GL >= 3.0"
    es: bool = False                    # a GLSL ES / GL ES test
    profile: str | None = None          # "core" | "compat" (GL CORE / GL COMPAT >= ...)
    extensions: tuple = ()              # required extensions (names); "!" first: must be absent
    size: tuple = WINDOW
    vertex: Line | None = None          # first line of the vertex shader and its text
    vertex_text: str = ""
    passthrough: bool = False
    fragment: Line | None = None
    fragment_text: str = ""
    vertex_data: tuple = ()             # Lines of [vertex data]
    commands: tuple = ()                # Lines of [test]
    unsupported: tuple = ()             # sections or requirements this runner does not run


_SECTION = re.compile(r"^\s*\[([^\]]+)\]\s*$")
_VERSION_REQ = re.compile(r"^(GLSL ES|GLSL|GL ES|GL CORE|GL COMPAT|GL)\s*(>=|>|<=|<|=)\s*(\d+)\.(\d+)")
_OTHER_STAGES = {"geometry shader": "geometry shaders", "tessellation control shader": "tessellation shaders",
                 "tessellation evaluation shader": "tessellation shaders", "compute shader": "compute shaders"}


def parse(path) -> ShaderTest:
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    sections: list[tuple[str, int, list]] = []
    for no, raw in enumerate(text.split("\n"), start=1):
        m = _SECTION.match(raw)
        if m:
            sections.append((m.group(1).strip().lower(), no, []))
        elif sections:
            sections[-1][2].append(Line(no, raw))
    kw: dict = {"unsupported": []}
    for name, no, lines in sections:
        if name == "require":
            _requirements(lines, kw)
        elif name in ("vertex shader", "fragment shader") and (name.split()[0]) in kw:
            kw["unsupported"].append(f"several [{name}] sections (shader objects linked together)")
        elif name == "vertex shader":
            kw["vertex"], kw["vertex_text"] = Line(no + 1, ""), "\n".join(ln.text for ln in lines)
        elif name == "vertex shader passthrough":
            kw["passthrough"] = True
        elif name == "fragment shader":
            kw["fragment"], kw["fragment_text"] = Line(no + 1, ""), "\n".join(ln.text for ln in lines)
        elif name == "vertex data":
            kw["vertex_data"] = tuple(ln for ln in lines if ln.text.split("#")[0].strip())
        elif name == "test":
            kw["commands"] = tuple(Line(ln.no, ln.text.split("#")[0].strip()) for ln in lines
                                   if ln.text.split("#")[0].strip())
        elif name in _OTHER_STAGES or name.removesuffix(" passthrough") in _OTHER_STAGES:
            kw["unsupported"].append(_OTHER_STAGES.get(name, name))
        else:
            kw["unsupported"].append(f"the [{name}] section")
    kw["unsupported"] = tuple(dict.fromkeys(kw["unsupported"]))
    return ShaderTest(path, **kw)


def _requirements(lines, kw):
    exts = []
    in_comment = False
    for ln in lines:
        t = ln.text.split("#")[0].strip()
        if in_comment or t.startswith("/*"):
            in_comment = "*/" not in t
            continue
        if not t or t.startswith("//"):
            continue
        m = _VERSION_REQ.match(t)
        if m:
            what, op, ver = m.group(1), m.group(2), (int(m.group(3)), int(m.group(4)))
            if what in ("GLSL ES", "GL ES"):
                kw["es"] = True
            elif what == "GLSL":
                kw["glsl"] = (op, ver)
            else:
                kw["gl"] = (op, ver)
                if what == "GL CORE":
                    kw["profile"] = "core"
                elif what == "GL COMPAT":
                    kw["profile"] = "compat"
            continue
        if t.startswith("SIZE"):
            w, h = t.split()[1:3]
            kw["size"] = (int(w), int(h))
        elif re.match(r"^!?\s*GL_\w+$", t) or re.match(r"^!?\s*GL_\w+\s*$", t):
            exts.append(t.replace(" ", ""))
        elif t.startswith(("GL_MAX", "GL_")):
            pass            # an implementation limit (GL_MAX_... >= n): llvmpipe's are large
        elif t.startswith("rlimit"):
            # piglit caps the process's memory so an exploding compile fails cleanly
            kw["unsupported"].append(f"`{t}` (a memory limit on the compiler's process)")
        elif t.startswith(("fbsize", "fast_color_clear")):
            pass
        else:
            kw["unsupported"].append(f"the requirement `{t}`")
    kw["extensions"] = tuple(exts)


def _compare(op, have, want) -> bool:
    return {">=": have >= want, ">": have > want, "<=": have <= want, "<": have < want, "=": have == want}[op]


# ---------------------------------------------------------------------------- compat -> core
# The one place where piglit's compatibility-profile built-ins become core GLSL (docs/explanation/piglit.md): a name here is replaced as a whole word and declared in a prelude
# after the shader's #version/#extension lines. Per-vertex attributes are inputs when
# [vertex data] names them (gl_Vertex always is: draw rect feeds it), otherwise the current
# value GL would give them, as a uniform the runner sets on both backends.
VERTEX_ATTRIBUTES = {          # compat name -> (core name, type, GL's current value)
    "gl_Vertex": ("piglit_vertex", "vec4", None),
    "gl_Color": ("piglit_Color", "vec4", (1.0, 1.0, 1.0, 1.0)),
    "gl_SecondaryColor": ("piglit_SecondaryColor", "vec4", (0.0, 0.0, 0.0, 1.0)),
    "gl_Normal": ("piglit_Normal", "vec3", (0.0, 0.0, 1.0)),
    **{f"gl_MultiTexCoord{i}": (f"piglit_MultiTexCoord{i}", "vec4", (0.0, 0.0, 0.0, 1.0)) for i in range(8)},
}
MATRICES = {                   # compat uniform -> (core name, type): the runner sets them (ortho)
    "gl_ModelViewProjectionMatrix": ("piglit_ModelViewProjectionMatrix", "mat4"),
    "gl_ModelViewMatrix": ("piglit_ModelViewMatrix", "mat4"),
    "gl_ProjectionMatrix": ("piglit_ProjectionMatrix", "mat4"),
    "gl_NormalMatrix": ("piglit_NormalMatrix", "mat3"),
}
VERTEX_OUTPUTS = {"gl_FrontColor": "piglit_FrontColor", "gl_FrontSecondaryColor": "piglit_FrontSecondaryColor",
                  "gl_BackColor": "piglit_BackColor", "gl_BackSecondaryColor": "piglit_BackSecondaryColor"}
FRAGMENT_INPUTS = {"gl_Color": "piglit_FrontColor", "gl_SecondaryColor": "piglit_FrontSecondaryColor"}
TEXTURE_FUNCTIONS = {"texture1D": "texture", "texture2D": "texture", "texture3D": "texture",
                     "textureCube": "texture", "texture2DRect": "texture", "texture1DProj": "textureProj",
                     "texture2DProj": "textureProj", "texture3DProj": "textureProj",
                     "texture1DLod": "textureLod", "texture2DLod": "textureLod", "texture3DLod": "textureLod",
                     "textureCubeLod": "textureLod", "texture2DProjLod": "textureProjLod"}
# compatibility state no core equivalent stands for here: such a test is SKIP naming it
COMPAT_UNSUPPORTED = ("gl_MaxLights", "gl_MaxClipPlanes", "gl_MaxTextureUnits",
                      "gl_MaxTextureCoords", "gl_LightSource", "gl_LightModel", "gl_FrontMaterial", "gl_BackMaterial",
                      "gl_Fog", "gl_FogCoord", "gl_FogFragCoord", "gl_TextureMatrix", "gl_EyePlane",
                      "gl_ObjectPlane", "gl_ClipPlane", "gl_Point", "gl_DepthRange", "gl_FrontLightProduct",
                      "gl_BackLightProduct", "gl_TextureEnvColor", "gl_ModelViewMatrixInverse",
                      "gl_ProjectionMatrixInverse", "gl_ModelViewProjectionMatrixInverse",
                      "gl_ModelViewMatrixTranspose", "gl_ProjectionMatrixTranspose",
                      "gl_ModelViewProjectionMatrixTranspose", "gl_NormalScale", "shadow2DRect",
                      "shadow2DRectProj", "gl_FragData", "gl_SecondaryColor")
# shadow1D*/shadow2D* return a vec4 by the texture's depth mode (GL_DEPTH_TEXTURE_MODE, gone from
# core): helpers that take texture()'s float and spread it as the mode says (piglit_DepthMode,
# set by `texparameter ... depth_mode`; luminance, GL's default, is 0). A 1D shadow texture is a
# 2D one of height 1 (moderngl makes no 1D textures; nearest or linear, clamped, reads the same).
SHADOW_HELPERS = {
    "shadow1D": "vec4 piglit_shadow1D(sampler2DShadow s, vec3 c) { return piglit_depth(texture(s, vec3(c.x, 0.5, c.z))); }",
    "shadow1DProj": "vec4 piglit_shadow1DProj(sampler2DShadow s, vec4 c) "
                    "{ return piglit_depth(texture(s, vec3(c.x / c.w, 0.5, c.z / c.w))); }",
    "shadow2D": "vec4 piglit_shadow2D(sampler2DShadow s, vec3 c) { return piglit_depth(texture(s, c)); }",
    "shadow2DProj": "vec4 piglit_shadow2DProj(sampler2DShadow s, vec4 c) { return piglit_depth(textureProj(s, c)); }",
}
SHADOW_BIAS_HELPERS = {     # the fragment shader's forms with a bias
    "shadow1D": "vec4 piglit_shadow1D(sampler2DShadow s, vec3 c, float b) "
                "{ return piglit_depth(texture(s, vec3(c.x, 0.5, c.z), b)); }",
    "shadow1DProj": "vec4 piglit_shadow1DProj(sampler2DShadow s, vec4 c, float b) "
                    "{ return piglit_depth(texture(s, vec3(c.x / c.w, 0.5, c.z / c.w), b)); }",
    "shadow2D": "vec4 piglit_shadow2D(sampler2DShadow s, vec3 c, float b) { return piglit_depth(texture(s, c, b)); }",
    "shadow2DProj": "vec4 piglit_shadow2DProj(sampler2DShadow s, vec4 c, float b) "
                    "{ return piglit_depth(textureProj(s, c, b)); }",
}
DEPTH_MODES = {"luminance": 0, "intensity": 1, "alpha": 2, "red": 3}
DEPTH_HELPER = ("uniform int piglit_DepthMode;\nvec4 piglit_depth(float r) { return piglit_DepthMode == 1 ? vec4(r) : "
                "piglit_DepthMode == 2 ? vec4(0.0, 0.0, 0.0, r) : piglit_DepthMode == 3 ? vec4(r, 0.0, 0.0, 1.0) "
                ": vec4(r, r, r, 1.0); }")
CORE_VERSION = 330
CLIP_PLANES = 8             # GL_MAX_CLIP_PLANES of llvmpipe

_VERSION = re.compile(r"^\s*#\s*version\s+(\d+)\s*(\w+)?\s*$")
_DIRECTIVE = re.compile(r"^\s*(#|//|$)")


def _word(name):
    return re.compile(r"(?<![\w.])" + re.escape(name) + r"(?!\w)")


@dataclass(frozen=True)
class Program:
    """The test's two shaders as both backends get them (core GLSL, #line to the file)."""
    vertex: str
    fragment: str
    attributes: dict          # core attribute name -> (type, current value or None)
    matrices: tuple           # core names of the matrices the runner sets
    current: dict             # core uniform name -> value (the current attributes GL would give)
    rewritten: bool = False   # a stage's GLSL (< 3.30) was rewritten to 3.30 core


PASSTHROUGH = "#version 330 core\nin vec4 piglit_vertex;\nvoid main() { gl_Position = piglit_vertex; }\n"


def compat_to_core(text: str, first_line: int, stage: str, data_names=frozenset(), user_clip=False):
    """One stage's source -> (core text, attributes, matrices, current values). ``first_line``:
    the test-file line of the source's first line; ``data_names``: attributes [vertex data] has;
    user_clip: the test clips by user planes (``clip plane``): the vertex shader then writes
    gl_ClipDistance[i] = dot(gl_ClipVertex, plane i), gl_Position standing in for a clip vertex
    it does not write, as Mesa lowers them (nir_lower_clip_vs)."""
    lines = text.split("\n")
    version, profile, at = 110, None, None
    for k, ln in enumerate(lines):
        m = _VERSION.match(ln)
        if m:           # (after comments, which may span lines)
            version, profile, at = int(m.group(1)), m.group(2), k
            break
    if version >= 300 and profile == "es" or version == 100:
        raise Skip("a GLSL ES shader (glpipe's context is desktop GL)")
    if version > CORE_VERSION and profile != "compatibility":
        return text_with_lines(lines, first_line), {}, (), {}
    if profile == "compatibility" and version > CORE_VERSION:
        raise Skip(f"#version {version} compatibility")
    # lines before #version (comments) stay, as empty lines, so the numbering holds
    body = "\n".join(([""] * (at + 1) + lines[at + 1:]) if at is not None else lines)
    at = None
    for name in COMPAT_UNSUPPORTED:
        if name == "gl_FragData" and stage == "fragment":
            continue
        if name == "gl_SecondaryColor":
            continue
        if _word(name).search(body):
            raise Skip(f"the compatibility built-in {name}")
    decls, attributes, current, matrices = [], {}, {}, []
    clamp_colors, epilogue = [], []
    if stage == "vertex" and (user_clip or _word("gl_ClipVertex").search(body)) \
            and not _word("gl_ClipDistance").search(body):
        clip_vertex = "gl_Position"
        if _word("gl_ClipVertex").search(body):
            body = _word("gl_ClipVertex").sub("piglit_ClipVertex", body)
            decls.append("vec4 piglit_ClipVertex;")
            clip_vertex = "piglit_ClipVertex"
        decls.append(f"uniform vec4 piglit_ClipPlane[{CLIP_PLANES}];")
        epilogue += [f"gl_ClipDistance[{i}] = dot({clip_vertex}, piglit_ClipPlane[{i}]);"
                     for i in range(CLIP_PLANES)]
    if stage == "vertex":
        body = _word("attribute").sub("in", body)
        body = _word("varying").sub("out", body)
        if _word("ftransform").search(body):
            body = re.sub(r"\bftransform\s*\(\s*\)", "(gl_ModelViewProjectionMatrix * gl_Vertex)", body)
        for compat, (core, typ, cur) in VERTEX_ATTRIBUTES.items():
            if _word(compat).search(body):
                body = _word(compat).sub(core, body)
                if compat == "gl_Vertex" or compat in data_names or cur is None:
                    decls.append(f"in {typ} {core};")
                    attributes[core] = (typ, cur)
                else:
                    decls.append(f"uniform {typ} {core};")
                    current[core] = cur
        for compat, core in VERTEX_OUTPUTS.items():
            if _word(compat).search(body):
                body = _word(compat).sub(core, body)
                decls.append(f"out vec4 {core};")
                clamp_colors.append(core)
    else:
        body = _word("varying").sub("in", body)
        for compat, core in FRAGMENT_INPUTS.items():
            if _word(compat).search(body):
                body = _word(compat).sub(core, body)
                decls.append(f"in vec4 {core};")
        frag = re.compile(r"\bgl_FragData\s*\[\s*(\w+)\s*\]")
        idx = set(frag.findall(body))
        if idx - {"0"}:
            raise Skip("gl_FragData with an index other than 0 (several colour outputs)")
        body = frag.sub("gl_FragColor", body)
        if _word("gl_FragColor").search(body):
            body = _word("gl_FragColor").sub("piglit_FragColor", body)
            decls.append("out vec4 piglit_FragColor;")
    tex = re.compile(r"\bgl_TexCoord\s*\[\s*(\w+)\s*\]")
    used = set(tex.findall(body))
    if used and not all(u.isdigit() for u in used) or _word("gl_TexCoord").search(tex.sub("", body)):
        raise Skip("gl_TexCoord indexed by a non-constant")
    for u in sorted(used):
        decls.append(f"{'out' if stage == 'vertex' else 'in'} vec4 piglit_TexCoord{u};")
    body = tex.sub(lambda m: f"piglit_TexCoord{m.group(1)}", body)
    for compat, (core, typ) in MATRICES.items():
        if _word(compat).search(body):
            body = _word(compat).sub(core, body)
            decls.append(f"uniform {typ} {core};")
            matrices.append(core)
    helpers = []
    for name, helper in SHADOW_HELPERS.items():
        if re.search(r"\b" + name + r"\s*\(", body):
            body = re.sub(r"\b" + name + r"\s*\(", f"piglit_{name}(", body)
            helpers.append(helper)
            if stage == "fragment":
                helpers.append(SHADOW_BIAS_HELPERS[name])
    if helpers:
        body = _word("sampler1DShadow").sub("sampler2DShadow", body)
        decls += [DEPTH_HELPER] + helpers
    for old, new in TEXTURE_FUNCTIONS.items():
        body = re.sub(r"\b" + old + r"\s*\(", new + "(", body)
    # GL_CLAMP_VERTEX_COLOR is TRUE by default: the compatibility colour outputs reach the
    # fragment shader clamped to [0, 1]; main() runs first, then the clamp (and the clip distances)
    epilogue = [f"{c} = clamp({c}, 0.0, 1.0);" for c in clamp_colors] + epilogue
    if epilogue:
        body = re.sub(r"\bvoid\s+main\s*\(", "void piglit_main(", body, count=1)
        body += "\nvoid main() { piglit_main(); " + " ".join(epilogue) + " }\n"
    out_lines = body.split("\n")
    start = (at + 1) if at is not None else 0
    # the prelude goes after the leading preprocessor lines (#extension must come first)
    k = 0
    while k < len(out_lines) and (_DIRECTIVE.match(out_lines[k]) and not out_lines[k].strip().startswith("#if")
                                  and not out_lines[k].strip().startswith("#def")):
        k += 1
    ext = [i for i, ln in enumerate(out_lines) if re.match(r"^\s*#\s*extension\b", ln)]
    if ext:
        k = max(k, ext[-1] + 1)
    head, tail = out_lines[:k], out_lines[k:]
    parts = [f"#version {CORE_VERSION} core", f"#line {first_line + start} 0"] + head
    if decls:
        parts += decls
    parts += [f"#line {first_line + start + k} 0"] + tail
    return "\n".join(parts), attributes, tuple(matrices), current


def text_with_lines(lines, first_line):
    """A shader kept as it is, with a #line after its #version so lines are the file's."""
    for k, ln in enumerate(lines):
        if _VERSION.match(ln):
            return "\n".join(lines[:k + 1] + [f"#line {first_line + k + 1} 0"] + lines[k + 1:])
    return "\n".join([f"#line {first_line} 0"] + lines)


def program_of(test: ShaderTest) -> Program:
    if test.fragment is None:
        if test.vertex is None or not re.search(r"\bgl_FrontColor\b", test.vertex_text):
            raise Skip("no fragment shader (fixed-function fragment processing, other than the colour)")
        # fixed-function fragment processing without textures or fog: the interpolated colour
        test = _replace(test, fragment=Line(test.vertex.no, ""),
                        fragment_text="void main() { gl_FragColor = gl_Color; }")
    data_names = set()
    if test.vertex_data:
        for col in test.vertex_data[0].text.split():
            data_names.add(col.split("/")[0])
    if test.passthrough:
        vs, attrs, mats, cur = PASSTHROUGH, {"piglit_vertex": ("vec4", None)}, (), {}
    elif test.vertex is None:
        # fixed-function vertex processing, as a compatibility shader: what it feeds the
        # fragment shader (gl_Color, gl_TexCoord[i]) from the current values
        ff = ["void main()", "{", "\tgl_Position = gl_ModelViewProjectionMatrix * gl_Vertex;"]
        if re.search(r"\bgl_Color\b", test.fragment_text):
            ff.append("\tgl_FrontColor = gl_Color;")
        for i in sorted(set(re.findall(r"\bgl_TexCoord\s*\[\s*(\d+)\s*\]", test.fragment_text))):
            ff.append(f"\tgl_TexCoord[{i}] = gl_MultiTexCoord{i};")
        ff.append("}")
        vs, attrs, mats, cur = compat_to_core("\n".join(ff), test.fragment.no - 1, "vertex", data_names,
                                              user_clip=uses_clip_planes(test))
    else:
        vs, attrs, mats, cur = compat_to_core(test.vertex_text, test.vertex.no, "vertex", data_names,
                                              user_clip=uses_clip_planes(test))
    fs, _, fmats, fcur = compat_to_core(test.fragment_text, test.fragment.no, "fragment")
    rewritten = any(source_version(t) < CORE_VERSION for t in (test.vertex_text if test.vertex else "",
                                                                 test.fragment_text))
    return Program(vs, fs, attrs, tuple(dict.fromkeys(mats + fmats)), {**cur, **fcur}, rewritten)


def uses_clip_planes(test) -> bool:
    """The test sets compatibility clip planes (``clip plane``)."""
    return any(c.text.startswith("clip plane") for c in test.commands)


def source_version(text: str) -> int:
    for ln in text.split("\n"):
        m = _VERSION.match(ln)
        if m:
            return int(m.group(1))
    return 110 if text.strip() else CORE_VERSION


# ---------------------------------------------------------------------------- values
def _float(tok: str) -> np.float32:
    """strtof_hex: 0x... is the float's bit pattern."""
    t = tok.strip().rstrip(",;")
    if t.lower().startswith(("0x", "-0x")):
        neg = t.startswith("-")
        bits = int(t.lstrip("-"), 16)
        v = np.array([bits], np.uint32).view(F32)[0]
        return F32(-v) if neg else v
    return F32(float(t))


def _int(tok: str) -> int:
    return int(tok.strip().rstrip(",;"), 0)


def uniform_value(type_: str, toks: list):
    """A uniform's value as shader_runner passes it to glUniform* -> (kind, NumPy array)."""
    t = type_
    # shader_runner reads up to the type's count into a buffer whose rest is left as it was: a
    # short list (`uniform vec4 v 0.1 0.9 0.9`) gets zeros here
    toks = list(toks) + ["0"] * 16
    if t.startswith(("double", "dvec", "dmat")):
        raise Skip("fp64 uniforms (GL_ARB_gpu_shader_fp64)")
    if t.startswith(("int64", "uint64", "i64vec", "u64vec")):
        raise Skip("64-bit integer uniforms")
    if t == "float" or t.startswith("vec"):
        n = 1 if t == "float" else int(t[3])
        return "float", np.array([_float(x) for x in toks[:n]], F32)
    if t in ("int", "bool") or t.startswith(("ivec", "bvec")):
        n = 1 if t in ("int", "bool") else int(t[4])
        return "int", np.array([_int(x) for x in toks[:n]], np.int64).astype(np.uint32).view(np.int32)
    if t == "uint" or t.startswith("uvec"):
        n = 1 if t == "uint" else int(t[4])
        return "uint", np.array([_int(x) for x in toks[:n]], np.int64).astype(np.uint32)
    if t.startswith("mat") and len(t) > 3:
        c = int(t[3])
        r = int(t[5]) if len(t) > 4 and t[4] == "x" else c
        return f"mat{c}x{r}", np.array([_float(x) for x in toks[:c * r]], F32).reshape(c, r)
    raise Skip(f"uniform of type {t}")


def _floats(text: str) -> list:
    return [float(x) for x in re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", text)]


def ortho(l, r, b, t, n=-1.0, f=1.0) -> np.ndarray:
    """glOrtho's matrix, column-major (4 columns of 4), in double as Mesa computes it then float."""
    m = np.identity(4)
    m[0, 0], m[1, 1], m[2, 2] = 2 / (r - l), 2 / (t - b), -2 / (f - n)
    m[0, 3], m[1, 3], m[2, 3] = -(r + l) / (r - l), -(t + b) / (t - b), -(f + n) / (f - n)
    return m.T.astype(F32)          # columns


def frustum(l, r, b, t, n, f) -> np.ndarray:
    """glFrustum's matrix, column-major."""
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = 2 * n / (r - l), 2 * n / (t - b)
    m[0, 2], m[1, 2], m[2, 2], m[3, 2] = (r + l) / (r - l), (t + b) / (t - b), -(f + n) / (f - n), -1
    m[2, 3] = -2 * f * n / (f - n)
    return m.T.astype(F32)


def rgbw_image(w, h) -> np.ndarray:
    """piglit_rgbw_image (alpha 1): red, green / blue, white quadrants, row 0 = t 0."""
    img = np.empty((h, w, 4), F32)
    y, x = np.mgrid[0:h, 0:w]
    low, left = y < h // 2, x < w // 2
    img[:] = (1, 1, 1, 1)
    img[low & left] = (1, 0, 0, 1)
    img[low & ~left] = (0, 1, 0, 1)
    img[~low & left] = (0, 0, 1, 1)
    return img


def checkerboard_image(w, h, black, white) -> np.ndarray:
    """piglit_checkerboard_texture: squares of w/2 x h/2, black where the square parities agree."""
    y, x = np.mgrid[0:h, 0:w]
    a, b = (x // max(w // 2, 1)) & 1, (y // max(h // 2, 1)) & 1
    img = np.where(((a ^ b) == 0)[..., None], np.asarray(black, F32), np.asarray(white, F32))
    return img.astype(F32)


def unorm8(img: np.ndarray) -> np.ndarray:
    """Float texels as the driver stores them in an RGBA8 texture."""
    return np.floor(np.clip(img, 0, 1) * F32(255) + F32(0.5)).astype(np.uint8)


@dataclass
class Texture:
    image: np.ndarray               # (H, W, 4) uint8, row 0 = t 0; a depth texture: (H, W) float32
    min: str = "nearest"
    mag: str = "nearest"
    wrap: tuple = ("clamp_to_edge", "clamp_to_edge")
    compare: str | None = None      # a depth texture's compare function (GL_COMPARE_REF_TO_TEXTURE)


DEPTH_BITS = 24                     # moderngl's depth textures are GL_DEPTH_COMPONENT24


def depth_image(w, h) -> np.ndarray:
    """piglit_depth_texture: depth x / (w - 1) in every row, stored as 24-bit unorm."""
    v = np.broadcast_to((np.arange(w) / max(w - 1, 1)).astype(F32), (h, w))
    scale = float(2 ** DEPTH_BITS - 1)
    return (np.rint(v.astype(np.float64) * scale) / scale).astype(F32)


_COMPARE = {"greater": ">", "gequal": ">=", "less": "<", "lequal": "<=", "equal": "==", "notequal": "!=",
            "never": "0", "always": "1"}


# ---------------------------------------------------------------------------- results
@dataclass
class Result:
    backend: str
    status: str                     # PASS | FAIL | SKIP
    reason: str = ""                # why SKIP or FAIL (the first failing probe)
    probes: list = field(default_factory=list)   # (Line, region (x, y, w, h), uint8 pixels)


@dataclass
class Comparison:
    path: Path
    gl: Result | None
    reference: Result | None
    equal: bool | None = None       # model's probed pixels == driver's (both ran)
    first_difference: str = ""

    @property
    def results(self):
        return [r for r in (self.gl, self.reference) if r is not None]


# ---------------------------------------------------------------------------- the interpreter
_CMD = re.compile(r"\s+")


def interpret(test: ShaderTest, prog: Program, backend) -> Result:
    """Run the [test] commands on ``backend`` (``GLBackend`` | ``ModelBackend``)."""
    res = Result(backend.name, PASS)
    tol = [TOLERANCE] * 4
    clear_color = (0.0, 0.0, 0.0, 0.0)
    w, h = test.size
    projection = np.identity(4, F32)
    fails = []
    clip_planes: dict = {}      # compatibility clip planes (eye space, identity modelview)
    clip_enabled: set = set()
    user_clip = any(f"piglit_ClipPlane" in t for t in (prog.vertex,))

    def set_clip_planes():
        for i in range(CLIP_PLANES):
            plane = clip_planes.get(i, np.zeros(4, F32)) if i in clip_enabled else np.array([0, 0, 0, 1], F32)
            backend.uniform(f"piglit_ClipPlane[{i}]", "float", plane)
    for ln in test.commands:
        c = ln.text
        words = c.split()
        try:
            if c.startswith("clear color"):
                clear_color = tuple(_floats(c[len("clear color"):])[:4])
            elif c == "clear":
                backend.clear(clear_color)
            elif c.startswith("clear depth"):
                pass
            elif c.startswith("clip plane"):
                i, *plane = words[2:7]
                clip_planes[int(i)] = np.array([float(v) for v in plane], F32)
            elif c.startswith("provoking vertex"):
                if words[2] not in ("first", "last"):
                    raise Skip(f"`{c}`")
                backend.provoking(words[2])
            elif c.startswith("frustum"):
                projection = frustum(*_floats(c[len("frustum"):])[:6])
            elif words[0] == "color":
                if "piglit_Color" not in prog.current:
                    continue            # the current colour is not read (or comes from [vertex data])
                backend.uniform("piglit_Color", "float", np.array([_float(x) for x in words[1:5]], F32))
            elif words[0] == "uniform":
                kind, val = uniform_value(words[1], words[3:])
                backend.uniform(words[2], kind, val)
            elif c.startswith("draw rect"):
                rest = c[len("draw rect"):].split()
                if rest and rest[0] in ("tex", "patch", "instanced"):
                    raise Skip(f"`draw rect {rest[0]}`")
                is_ortho = bool(rest) and rest[0] == "ortho"
                if is_ortho:
                    rest = rest[1:]
                    if rest and rest[0] == "patch":
                        raise Skip("`draw rect ortho patch` (tessellation)")
                x, y, rw, rh = (float(v) for v in rest[:4])
                if is_ortho:
                    x, y, rw, rh = -1 + 2 * x / w, -1 + 2 * y / h, 2 * rw / w, 2 * rh / h
                x, y, rw, rh = F32(x), F32(y), F32(rw), F32(rh)
                verts = np.array([[x, y, 0, 1], [x + rw, y, 0, 1], [x, y + rh, 0, 1], [x + rw, y + rh, 0, 1]], F32)
                if user_clip:
                    set_clip_planes()
                backend.draw({"piglit_vertex": verts}, "GL_TRIANGLE_STRIP", projection, 4)
            elif c.startswith("draw arrays"):
                rest = words[2:]
                if rest[0] == "instanced":
                    raise Skip("`draw arrays instanced`")
                mode, first, count = rest[0], int(rest[1]), int(rest[2])
                data = vertex_data(test) if test.vertex_data else {}      # none: gl_VertexID only
                data = {k: v[first:first + count] for k, v in data.items()}
                if first and not data:
                    raise Skip("`draw arrays` with a first vertex but no [vertex data]")
                if user_clip:
                    set_clip_planes()
                backend.draw(data, mode, projection, count if not data else len(next(iter(data.values()))))
            elif c.startswith("ortho"):
                vals = _floats(c[len("ortho"):])
                projection = ortho(*vals[:4]) if len(vals) >= 4 else ortho(0, w, 0, h)
            elif c.startswith("tolerance"):
                tol = _floats(c[len("tolerance"):])[:4]
            elif c.startswith(("probe", "relative probe")):
                ok, msg = _probe(c, backend, w, h, tol, res, ln)
                if not ok:
                    fails.append(f"{test.path.name}:{ln.no}: `{c}`: {msg}")
            elif c.startswith("texture rgbw "):
                m = re.match(r"texture rgbw (\d+) \( (\d+) , (\d+) \)\s*(\S+)?$", _spaced(c))
                if not m:
                    raise Skip(f"`{c}`")
                if m.group(4) and m.group(4) != "GL_RGBA8" and m.group(4) != "GL_RGBA":
                    raise Skip(f"texture format {m.group(4)}")
                tw, th = int(m.group(2)), int(m.group(3))
                backend.texture(int(m.group(1)), Texture(unorm8(rgbw_image(tw, th))))
            elif c.startswith("texture checkerboard "):
                m = re.match(r"texture checkerboard (\d+) (\d+) \( (\d+) , (\d+) \) \((.*)\) \((.*)\)$", _spaced(c))
                if not m or int(m.group(2)) != 0:
                    raise Skip(f"`{c}` (mipmap levels)")
                tw, th = int(m.group(3)), int(m.group(4))
                black, white = _floats(m.group(5)), _floats(m.group(6))
                backend.texture(int(m.group(1)), Texture(unorm8(checkerboard_image(tw, th, black, white))))
            elif c.startswith(("texture shadow2D ", "texture shadow1D ")):
                m = re.match(r"texture shadow([12])D (\d+) \( (\d+)(?: , (\d+))? \)$", _spaced(c))
                if not m:
                    raise Skip(f"`{c}`")
                tw, th = int(m.group(3)), int(m.group(4) or 1)
                backend.texture(int(m.group(2)), Texture(depth_image(tw, th), compare="greater"))
            elif c.startswith("texparameter "):
                _, target, param, value = words[:4]
                if target not in ("2D", "1D"):
                    raise Skip(f"texparameter on a {target} texture")
                if param == "depth_mode":
                    if value not in DEPTH_MODES:
                        raise Skip(f"depth_mode {value}")
                    if "piglit_DepthMode" in prog.fragment or "piglit_DepthMode" in prog.vertex:
                        backend.uniform("piglit_DepthMode", "int", np.array([DEPTH_MODES[value]], np.int32))
                    continue
                backend.texparameter(param, value)
            elif c.startswith("link "):
                pass            # handled when the program is built
            elif words[0] == "hint":
                pass            # llvmpipe ignores hints (the derivative hint: its derivatives are one kind)
            elif words[0] in ("enable", "disable") and re.match(r"^GL_CLIP_(PLANE|DISTANCE)\d$", words[1]):
                backend.clip_plane(int(words[1][-1]), words[0] == "enable")
                i = int(words[1][-1])
                clip_enabled = (clip_enabled | {i}) if words[0] == "enable" else (clip_enabled - {i})
            elif words[0] in ("enable", "disable"):
                raise Skip(f"`{c}` (pipeline state the runner does not set)")
            else:
                raise Skip(f"the command `{c}`")
        except Skip as e:
            return Result(backend.name, SKIP, f"{e} ({test.path.name}:{ln.no})")
    if fails:
        res.status, res.reason = FAIL, fails[0] + (f" (and {len(fails) - 1} more)" if len(fails) > 1 else "")
    return res


def _spaced(c):
    return re.sub(r"\s*([(),])\s*", r" \1 ", c).replace("  ", " ").strip()


def _probe(c, backend, w, h, tol, res, ln):
    nums = _floats(c[c.index("probe") + 5:])
    words = c.split()
    rel = words[0] == "relative"
    if rel:
        words = words[1:]
    kind = words[1]
    if kind == "all":
        chans = 4 if words[2] == "rgba" else 3
        region, want = (0, 0, w, h), nums[:chans]
    elif kind == "rect":
        chans = 4 if words[2].startswith("rgba") else 3
        if len(words) > 3 and words[3] == "int":
            raise Skip("integer probes")
        if rel:
            x, y, rw, rh = int(nums[0] * w), int(nums[1] * h), int(nums[2] * w), int(nums[3] * h)
        else:
            x, y, rw, rh = (int(v) for v in nums[:4])
        region, want = (x, y, rw, rh), nums[4:4 + chans]
    elif kind in ("rgba", "rgb"):
        chans = 4 if kind == "rgba" else 3
        if rel:
            x, y = min(int(nums[0] * w), w - 1), min(int(nums[1] * h), h - 1)
        else:
            x, y = int(nums[0]), int(nums[1])
        region, want = (x, y, 1, 1), nums[2:2 + chans]
    elif kind == "warn":
        return True, ""
    else:
        raise Skip(f"the probe `{c}`")
    img = backend.read()
    x, y, rw, rh = region
    px = img[y:y + rh, x:x + rw]
    res.probes.append((ln, region, px.copy()))
    got = px[..., :chans].astype(np.float64) / 255.0
    bad = np.abs(got - np.asarray(want, np.float64)) > np.asarray(tol[:chans], np.float64)
    if bad.any():
        yy, xx = np.argwhere(bad.any(axis=-1))[0]
        g = tuple(round(float(v), 4) for v in got[yy, xx])
        return False, f"pixel ({x + xx}, {y + yy}): expected {tuple(want)}, observed {g}"
    return True, ""


def vertex_data(test: ShaderTest) -> dict:
    """[vertex data] -> core attribute name -> (n, components) array (float32/int32/uint32)."""
    if not test.vertex_data:
        raise Skip("`draw arrays` without [vertex data]")
    header = test.vertex_data[0].text.split("#")[0].split()
    cols = []
    for h in header:
        parts = h.split("/")
        name = parts[0]
        if "[" in name:
            raise Skip(f"array vertex attribute {name}")
        name = VERTEX_ATTRIBUTES.get(name, (name,))[0]
        gltype = parts[1] if len(parts) > 1 else "float"
        glsl = parts[2] if len(parts) > 2 else "1"
        if len(parts) > 3 or glsl.startswith(("mat", "dmat")):
            raise Skip(f"matrix vertex attribute {name}")
        if gltype in ("double", "half") or glsl.startswith("d"):
            raise Skip(f"{gltype} vertex attribute {name}")
        n = int(glsl) if glsl.isdigit() else (1 if glsl in ("float", "int", "uint") else int(glsl[-1]))
        dt = {"float": F32, "int": np.int32, "uint": np.uint32, "byte": np.int32, "ubyte": np.uint32,
              "short": np.int32, "ushort": np.uint32}.get(gltype)
        if dt is None:
            raise Skip(f"vertex attribute type {gltype}")
        if gltype in ("byte", "ubyte", "short", "ushort") and glsl.startswith(("vec", "float")) or \
                gltype in ("byte", "ubyte", "short", "ushort") and glsl.isdigit():
            raise Skip(f"{gltype} vertex attribute {name} converted to float")
        cols.append((name, dt, n))
    rows = [ln.text.split("#")[0].split() for ln in test.vertex_data[1:]]
    out, k = {}, 0
    for name, dt, n in cols:
        if dt is F32:
            vals = [[_float(r[k + j]) for j in range(n)] for r in rows]
        else:
            vals = [[_int(r[k + j]) for j in range(n)] for r in rows]
            vals = np.array(vals, np.int64).astype(np.uint32).view(np.int32 if dt is np.int32 else np.uint32)
        out[name] = np.asarray(vals).astype(dt).reshape(len(rows), n)
        k += n
    return out


def primitives(mode: str, n: int) -> np.ndarray:
    """(T, 3) vertex indices of the triangles of ``mode``, in GL's order (last vertex provoking)."""
    i = np.arange(max(n - 2, 0))
    if mode == "GL_TRIANGLES":
        return np.arange(n // 3 * 3).reshape(-1, 3)
    if mode == "GL_TRIANGLE_STRIP":
        odd = (i & 1).astype(bool)
        return np.stack([np.where(odd, i + 1, i), np.where(odd, i, i + 1), i + 2], axis=1)
    if mode == "GL_TRIANGLE_FAN":
        return np.stack([np.zeros_like(i), i + 1, i + 2], axis=1)
    raise Skip(f"primitive {mode}")


def provoking_corners(mode: str, t: int, first: bool) -> np.ndarray:
    """(T,) the corner of each ``primitives`` triangle whose vertex provokes (GL 4.5 table 10.2:
    first-vertex convention: vertex i of strip triangle i, i + 1 of fan triangle i; last: i + 2)."""
    if not first:
        return np.full(t, 2)
    if mode == "GL_TRIANGLE_FAN":
        return np.ones(t, int)
    if mode == "GL_TRIANGLE_STRIP":
        return (np.arange(t) & 1).astype(int)      # odd triangles are (i + 1, i, i + 2)
    return np.zeros(t, int)


# ---------------------------------------------------------------------------- requirements
def check_requirements(test: ShaderTest, glsl_max=(4, 50), gl_max=(4, 5), extensions=frozenset()):
    if test.unsupported:
        raise Skip(test.unsupported[0])
    if test.es:
        raise Skip("a GL ES / GLSL ES test (glpipe's context is desktop GL)")
    if test.glsl and not _compare(test.glsl[0], glsl_max, test.glsl[1]) and test.glsl[0] in (">=", ">"):
        raise Skip(f"GLSL {test.glsl[1][0]}.{test.glsl[1][1]:02d} (the context has {glsl_max[0]}.{glsl_max[1]:02d})")
    if test.gl and test.gl[0] in (">=", ">") and not _compare(test.gl[0], gl_max, test.gl[1]):
        raise Skip(f"GL {test.gl[1][0]}.{test.gl[1][1]} (the context has {gl_max[0]}.{gl_max[1]})")
    for e in test.extensions:
        if e.startswith("!"):
            if e[1:] in extensions:
                raise Skip(f"the test needs {e[1:]} absent")
        elif e not in extensions:
            raise Skip(f"the extension {e}")
    text = test.vertex_text + "\n" + test.fragment_text
    for word, what in (("double", "fp64 (double)"), ("dvec", "fp64 (double)"), ("dmat", "fp64 (double)"),
                       ("buffer", "shader storage buffers"), ("atomic_uint", "atomic counters"),
                       ("image1D", "images"), ("image2D", "images"), ("image3D", "images"), ("imageBuffer", "images"),
                       ("uimage2D", "images"), ("iimage2D", "images"), ("int64_t", "64-bit integers"),
                       ("uint64_t", "64-bit integers"), ("i64vec2", "64-bit integers")):
        if re.search(r"\b" + word + r"\b", text):
            raise Skip(what)


# ---------------------------------------------------------------------------- GL backend
_GL_INVALID_INDEX = 0xFFFFFFFF


def gl_functions(glc) -> dict:
    """The GL entry points moderngl does not wrap, through the context's EGL."""
    if getattr(glc, "backend", "egl") != "egl":
        raise Skip("filling a uniform block (the runner takes glGetUniformIndices through EGL)")
    from glpipe.gl.context import egl_library
    egl = egl_library()
    sig = {"glGetUniformIndices": (ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_char_p),
                                   ctypes.POINTER(ctypes.c_uint)),
           "glGetActiveUniformsiv": (ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_uint), ctypes.c_uint,
                                     ctypes.POINTER(ctypes.c_int)),
           "glGetActiveUniformBlockiv": (ctypes.c_uint, ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_int)),
           "glUniformBlockBinding": (ctypes.c_uint, ctypes.c_uint, ctypes.c_uint)}
    return {k: ctypes.CFUNCTYPE(None, *a)(egl.eglGetProcAddress(k.encode())) for k, a in sig.items()}


def block_member_layout(gl, program: int, name: str):
    """The driver's layout of uniform block member ``name`` (GL's name: ``member``, ``Block.member``,
    ``a[2]``) in GL program ``program``: (block index, offset, array stride, matrix stride,
    row major), or None when it is no active block member; ``a[k]`` is ``a[0]`` plus k array strides."""
    m = re.match(r"^(.*)\[(\d+)\]$", name)
    if m and int(m.group(2)) > 0:
        first = block_member_layout(gl, program, f"{m.group(1)}[0]")
        if first is None:
            return None
        b, off, a_stride, m_stride, row_major = first
        return b, off + int(m.group(2)) * a_stride, a_stride, m_stride, row_major
    names = (ctypes.c_char_p * 1)(name.encode())
    idx = (ctypes.c_uint * 1)()
    gl["glGetUniformIndices"](program, 1, names, idx)
    if idx[0] == _GL_INVALID_INDEX:
        return None
    out = []
    for pname in (0x8A3A, 0x8A3B, 0x8A3C, 0x8A3D, 0x8A3E):   # BLOCK_INDEX, OFFSET, ARRAY/MATRIX_STRIDE, ROW_MAJOR
        v = (ctypes.c_int * 1)()
        gl["glGetActiveUniformsiv"](program, 1, idx, pname, v)
        out.append(v[0])
    if out[0] < 0:
        return None             # a default-block uniform
    return out[0], out[1], out[2], out[3], bool(out[4])


class GLBackend:
    """shader_runner on glpipe's GL context (moderngl): an RGBA8 framebuffer of the test's size."""

    name = "gl"

    def __init__(self, test: ShaderTest, prog: Program):
        from glpipe.gl.context import get_context
        self.glc = get_context()
        self.ctx = self.glc.ctx
        self.test, self.prog = test, prog
        self.w, self.h = test.size
        self._textures: dict = {}
        self._arrays: dict = {}
        self._last_unit = 0
        self._objs = []
        self._blocks: dict = {}         # uniform block index -> its buffer

    def __enter__(self):
        self._bound = self.glc.bound()
        self._bound.__enter__()
        ctx = self.ctx
        self.rb = ctx.renderbuffer((self.w, self.h), 4)
        self.fbo = ctx.framebuffer(color_attachments=[self.rb])
        self.fbo.use()
        self.fbo.viewport = (0, 0, self.w, self.h)
        ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
        import moderngl
        # GL's default, as in piglit (glpipe's renderer sets the first-vertex one for each render)
        ctx.provoking_vertex = moderngl.LAST_VERTEX_CONVENTION
        try:
            self.program = ctx.program(vertex_shader=self.prog.vertex, fragment_shader=self.prog.fragment)
        except Exception as e:
            self.error = str(e).strip()
            self.program = None
        else:
            self.error = None
            self.fbo.clear(0, 0, 0, 0)
            for name, value in self.prog.current.items():
                self.uniform(name, "float", np.asarray(value, F32))
            for name in self.prog.matrices:
                self._matrix(name, np.identity(4, F32))
        return self

    def __exit__(self, *exc):
        for i in getattr(self, "_clip_on", ()):
            self.ctx.disable_direct(0x3000 + i)
        try:
            # unbound first: moderngl rebinds the framebuffer it thinks is current when it makes
            # the next one, and a deleted one is GL_INVALID_OPERATION (as glpipe's renderer does)
            self.ctx.detect_framebuffer(0).use()
            for o in self._objs + list(self._textures.values()) + [self.fbo, self.rb]:
                o.release()
            if self.program is not None:
                self.program.release()
        finally:
            self._bound.__exit__(*exc)

    def _matrix(self, name, m):
        u = self.program.get(name, None)
        if u is None:
            return
        m = np.asarray(m, F32)
        if name.endswith("NormalMatrix"):
            m = m[:3, :3]
        u.write(m.tobytes())

    def clear(self, color):
        self.fbo.clear(*color)

    def provoking(self, which):
        import moderngl
        self.ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION if which == "first" \
            else moderngl.LAST_VERTEX_CONVENTION

    def clip_plane(self, i, on):
        GL_CLIP_DISTANCE0 = 0x3000
        (self.ctx.enable_direct if on else self.ctx.disable_direct)(GL_CLIP_DISTANCE0 + i)
        self._clip_on = getattr(self, "_clip_on", set()) | {i} if on else getattr(self, "_clip_on", set()) - {i}

    def uniform(self, name, kind, val):
        p = self.program
        base, idx = name, None
        m = re.match(r"^(.*)\[(\d+)\]$", name)
        u = p.get(name, None)
        if u is None and m:
            base, idx = m.group(1), int(m.group(2))
            u = p.get(base, None)
        if u is None or not hasattr(u, "location"):
            self._block_uniform(name, kind, val)
            return          # else not an active uniform (shader_runner would fail; the model ignores it too)
        dt = {"float": F32, "int": np.int32, "uint": np.uint32}.get(kind, F32)
        data = np.asarray(val).astype(dt, copy=False)
        if kind.startswith("mat"):
            data = np.asarray(val, F32)
        if getattr(u, "gl_type", None) in (0x8B56, 0x8B57, 0x8B58, 0x8B59):    # bool types: as ints
            data = (data != 0).astype(np.int32)
        if data.size != getattr(u, "dimension", data.size):
            return          # glUniform* of another size: GL_INVALID_OPERATION, nothing is set (so in the model)
        raw = data.tobytes()
        if idx is None and u.array_length > 1:
            cur = bytearray(u.read())
            cur[:len(raw)] = raw
            u.write(bytes(cur))
        elif idx is not None:
            cur = bytearray(u.read())
            size = len(cur) // u.array_length
            cur[idx * size: idx * size + len(raw)] = raw
            u.write(bytes(cur))
        else:
            cur = bytearray(u.read())
            cur[:len(raw)] = raw
            u.write(bytes(cur))

    def _block_uniform(self, name, kind, val):
        """A member of a uniform block, as shader_runner sets one: a buffer per block of the
        driver's GL_UNIFORM_BLOCK_DATA_SIZE, bound at the block's own index, the value written
        at the member's GL_UNIFORM_OFFSET with its array and matrix strides (the driver's
        layout: Mesa lays ``shared`` and ``packed`` blocks out as std430, not as std140)."""
        gl = gl_functions(self.glc)
        index = block_member_layout(gl, self.program.glo, name)
        if index is None:
            return
        block, offset, a_stride, m_stride, row_major = index
        buf = self._blocks.get(block)
        if buf is None:
            size = ctypes.c_int()
            gl["glGetActiveUniformBlockiv"](self.program.glo, block, 0x8A40, ctypes.byref(size))  # DATA_SIZE
            buf = self._blocks[block] = self.ctx.buffer(bytes(max(size.value, 16)))     # zeros, as piglit's
            self._objs.append(buf)
            gl["glUniformBlockBinding"](self.program.glo, block, block)
            buf.bind_to_uniform_block(block)
        dt = {"int": np.int32, "uint": np.uint32}.get(kind, F32)
        data = np.asarray(val).astype(dt, copy=False).reshape(-1)
        if kind == "bool" or kind.startswith("bvec"):
            data = (data != 0).astype(np.int32)
        if kind.startswith(("mat", "dmat")):
            cols, rows = (int(kind[3]), int(kind[-1])) if "x" in kind else (int(kind[3]),) * 2
            per = data.reshape(cols, rows)
            for c in range(cols):
                for r in range(rows):
                    at = offset + (r * m_stride + c * 4 if row_major else c * m_stride + r * 4)
                    buf.write(per[c, r].tobytes(), offset=at)
        else:
            buf.write(data.tobytes(), offset=offset)

    def texture(self, unit, tex: Texture):
        h, w = tex.image.shape[:2]
        if tex.compare is not None:
            t = self.ctx.depth_texture((w, h), np.ascontiguousarray(tex.image, F32).tobytes())
            t.compare_func = _COMPARE[tex.compare]
        else:
            t = self.ctx.texture((w, h), 4, np.ascontiguousarray(tex.image).tobytes())
        t.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        t.repeat_x = t.repeat_y = False
        t.use(unit)
        old = self._textures.pop(unit, None)
        if old is not None:
            old.release()
        self._textures[unit] = t
        self._last_unit = unit

    def texparameter(self, param, value):
        import moderngl
        t = self._textures.get(self._last_unit)
        if t is None:
            return
        f = {"nearest": moderngl.NEAREST, "linear": moderngl.LINEAR}
        if param in ("min", "mag"):
            if value not in f:
                raise Skip(f"texparameter {param} {value} (mipmaps)")
            mn, mg = t.filter
            t.filter = (f[value], mg) if param == "min" else (mn, f[value])
        elif param in ("wrap_s", "wrap_t"):
            if value not in ("repeat", "clamp_to_edge"):
                raise Skip(f"texparameter {param} {value}")
            setattr(t, "repeat_x" if param == "wrap_s" else "repeat_y", value == "repeat")
        elif param == "compare_func" and value in _COMPARE:
            t.compare_func = _COMPARE[value]
        else:
            raise Skip(f"texparameter {param}")

    def draw(self, data, mode, projection, n):
        if self.program is None:
            raise Skip("no program")
        import moderngl
        for name in self.prog.matrices:
            self._matrix(name, projection if "Projection" in name else np.identity(4, F32))
        content = []
        for name, arr in data.items():
            a = self.program.get(name, None)
            if a is None or not isinstance(a, moderngl.Attribute):
                continue
            arr = np.ascontiguousarray(arr)
            code = {"f": "f", "i": "i", "u": "u"}[arr.dtype.kind]
            buf = self.ctx.buffer(arr.tobytes())
            self._objs.append(buf)
            content.append((buf, f"{arr.shape[1]}{code}", name))
        vao = self.ctx.vertex_array(self.program, content) if content else self.ctx.vertex_array(self.program, [])
        self._objs.append(vao)
        modes = {"GL_TRIANGLES": moderngl.TRIANGLES, "GL_TRIANGLE_STRIP": moderngl.TRIANGLE_STRIP,
                 "GL_TRIANGLE_FAN": moderngl.TRIANGLE_FAN, "GL_POINTS": moderngl.POINTS,
                 "GL_LINES": moderngl.LINES, "GL_LINE_STRIP": moderngl.LINE_STRIP,
                 "GL_LINE_LOOP": moderngl.LINE_LOOP}
        if mode not in modes:
            raise Skip(f"primitive {mode}")
        self.fbo.use()
        vao.render(modes[mode], vertices=n)

    def read(self):
        raw = self.fbo.read(components=4, alignment=1)
        return np.frombuffer(raw, np.uint8).reshape(self.h, self.w, 4)


def run_gl(test: ShaderTest) -> Result:
    try:
        from glpipe.gl.context import get_context
        ctx = get_context().ctx
        ver = tuple(int(x) for x in re.findall(r"\d+", ctx.info["GL_VERSION"])[:2])
        exts = frozenset(ctx.extensions)
        check_requirements(test, (ver[0], ver[1] * 10) if ver >= (3, 3) else (1, 30), ver, exts)
        prog = program_of(test)
    except Skip as e:
        return Result("gl", SKIP, str(e))
    link_error = any(c.text.startswith("link error") for c in test.commands)
    with GLBackend(test, prog) as be:
        if be.program is None:
            if link_error:
                return Result("gl", PASS, "the link failed, as the test expects")
            if prog.rewritten:
                # the test's own GLSL is fine for a compatibility context; rewritten to core
                # (CORE_VERSION) it is not (a later keyword as a name, a removed feature)
                return Result("gl", SKIP, f"rewritten to GLSL {CORE_VERSION} core, the program does not "
                                          f"compile: {_first_line(be.error)}")
            return Result("gl", FAIL, f"the driver refused the program: {_first_line(be.error)}")
        if link_error:
            return Result("gl", FAIL, "the program linked; the test expects a link error")
        return interpret(test, prog, be)


def _first_line(msg):
    lines = [ln.strip() for ln in (msg or "").splitlines()
             if ln.strip() and not re.match(r"^(GLSL (Compiler|Linker) failed|=+|Program|\w+_shader)$", ln.strip())]
    return " ".join(lines[:3])[:400]


# ---------------------------------------------------------------------------- reference backend
# extensions the CPU model takes (glslang knows them and the model runs what they add)
MODEL_EXTENSIONS = frozenset({"GL_ARB_shading_language_420pack", "GL_ARB_explicit_attrib_location",
                              "GL_ARB_separate_shader_objects", "GL_ARB_uniform_buffer_object",
                              "GL_ARB_explicit_uniform_location", "GL_ARB_arrays_of_arrays",
                              "GL_ARB_fragment_coord_conventions", "GL_ARB_texture_rectangle",
                              "GL_ARB_shader_bit_encoding", "GL_ARB_gpu_shader5", "GL_ARB_enhanced_layouts",
                              "GL_ARB_shading_language_packing", "GL_ARB_conservative_depth",
                              "GL_ARB_derivative_control", "GL_ARB_shader_texture_lod",
                              "GL_EXT_texture_array", "GL_ARB_texture_query_lod", "GL_EXT_gpu_shader4",
                              "GL_ARB_sample_shading", "GL_ARB_draw_instanced", "GL_ARB_vertex_array_object",
                              "GL_ARB_vertex_buffer_object", "GL_ARB_fragment_shader", "GL_ARB_vertex_shader",
                              "GL_ARB_shader_objects", "GL_ARB_texture_non_power_of_two",
                              "GL_ARB_framebuffer_object", "GL_EXT_framebuffer_object",
                              "GL_ARB_shading_language_100", "GL_ARB_fragment_layer_viewport",
                              "GL_ARB_cull_distance", "GL_ARB_shader_precision", "GL_ARB_compatibility",
                              "GL_ARB_texture_float", "GL_ARB_texture_rg",
                              "GL_EXT_provoking_vertex", "GL_ARB_provoking_vertex"})


class ModelBackend:
    """The reference: the CPU model of the test's shaders between the reference's clipping,
    viewport transform, rasterization (the driver's rules) and interpolation."""

    name = "reference"

    def __init__(self, test: ShaderTest, prog: Program):
        from glpipe.gl.shaders import ShaderSource
        from glpipe.reference.glsl.program import ProgramModel
        self.test, self.prog = test, prog
        self.w, self.h = test.size
        files = (test.path,)
        self.model = ProgramModel(ShaderSource(prog.vertex, files), ShaderSource(prog.fragment, files),
                                  allow_no_output=True, depth_used=False, clip_distances=True)
        self.clip_on: set = set()
        self.provoking_corner = 2           # GL's default: the last vertex
        self.rgba = np.zeros((self.h, self.w, 4), np.uint8)
        self.values: dict = {}          # uniform name (as set) -> (kind, value)
        for name, value in prog.current.items():
            self.values[name] = ("float", np.asarray(value, F32))
        self.textures: dict = {}
        self._last_unit = 0
        self._inits = None

    def clip_plane(self, i, on):
        self.clip_on = (self.clip_on | {i}) if on else (self.clip_on - {i})

    def provoking(self, which):
        self.provoking_corner = 0 if which == "first" else 2

    def clear(self, color):
        c = np.clip(np.asarray(color, F32), 0, 1)
        self.rgba[:] = np.rint(c * F32(255)).astype(np.uint8)

    def uniform(self, name, kind, val):
        self.values[name] = (kind, val)

    def texture(self, unit, tex):
        self.textures[unit] = tex
        self._last_unit = unit

    def texparameter(self, param, value):
        t = self.textures.get(self._last_unit)
        if t is None:
            return
        if param in ("min", "mag"):
            if value not in ("nearest", "linear"):
                raise Skip(f"texparameter {param} {value} (mipmaps)")
            setattr(t, param, value)
        elif param in ("wrap_s", "wrap_t"):
            if value not in ("repeat", "clamp_to_edge"):
                raise Skip(f"texparameter {param} {value}")
            t.wrap = (value, t.wrap[1]) if param == "wrap_s" else (t.wrap[0], value)
        elif param == "compare_func" and value in _COMPARE:
            t.compare = value
        else:
            raise Skip(f"texparameter {param}")

    def read(self):
        return self.rgba

    # -- stages
    def _uniforms(self, stage, projection):
        from glpipe.reference.glsl.model_values import linked_initializers, uniform_inputs
        if self._inits is None:
            # from glslang's unoptimised modules: a stage that does not use the uniform has it
            # removed by the optimiser, initializer and all, but it is still the program's
            from glpipe.reference.glsl.compile import compile_stage
            raw = [SimpleNamespace(module=compile_stage(src, st, optimise=False)[0], file=src.files[0])
                   for src, st in zip(self.model.sources, ("vertex", "fragment"))]
            self._inits = linked_initializers(raw)
        vals = {**self._inits, **self.values}
        for name in self.prog.matrices:
            m = projection if "Projection" in name else np.identity(4, F32)
            if name.endswith("NormalMatrix"):
                m = np.asarray(m)[:3, :3]
            vals[name] = (f"mat{m.shape[0]}x{m.shape[0]}", np.asarray(m, F32))
        self._stage = stage
        return uniform_inputs(stage, vals, self._sampler_for)

    def _sampler_for(self, unit, tid, name):
        from glpipe.reference.glsl.program import Sampler
        m = self._stage.module
        t = m.types[tid]
        img_t = m.types[t.of[0]] if t.kind == "sampled_image" else t
        if img_t.dim != 1:
            raise Skip(f"the model's samplers are 2D: {name} is not")
        tex = self.textures.get(unit)
        if tex is None:
            return None
        if tex.min != tex.mag:
            raise Skip("different minification and magnification filters (the model has one)")
        if tex.wrap[0] != tex.wrap[1]:
            raise Skip("different wrap modes in s and t (the model has one)")
        if tex.compare is not None:
            if tex.min != "nearest":
                raise Skip("a linearly filtered depth texture (percentage-closer filtering)")
            img = np.repeat(tex.image[..., None], 4, axis=2)
        else:
            img = tex.image.astype(F32) / F32(255)
        # one level sampled with one filter (the Sampler of a glpipe Texture without mipmaps)
        ns = SimpleNamespace(image=img, filter=tex.min, single_filter=tex.min, mipmapped=False,
                             wrap="repeat" if tex.wrap[0] == "repeat" else "clamp")
        sampler = Sampler(ns)
        sampler.compare = tex.compare
        return sampler

    def _samplers(self, stage):
        from glpipe.reference.glsl.model_values import sampler_inputs
        self._stage = stage
        return sampler_inputs(stage, self.values, self._sampler_for)

    def draw(self, data, mode, projection, n):
        from glpipe.reference import clip, rasterize, transform
        from glpipe.reference.glsl.program import W_CLIP, attribute_inputs, quad_lanes
        from glpipe.reference.output import quantize_color
        model = self.model
        tris_v = primitives(mode, n)
        if not len(tris_v):
            return
        vs = model.vs
        fs = model.fs
        vin = SimpleNamespace(positions=np.zeros((n, 4), F32), corner_vertex=tris_v.reshape(-1))
        vu, fu = self._uniforms(vs, projection), self._uniforms(fs, projection)
        vsamp, fsamp = self._samplers(vs), self._samplers(fs)
        # arrays of samplers are loaded as uniforms are (an access chain into a list)
        vu.update({k: v for k, v in vsamp.items() if isinstance(v, list)})
        fu.update({k: v for k, v in fsamp.items() if isinstance(v, list)})

        def vertex_inputs(draw, prep, slots, vin_, mesh):
            return attribute_inputs(vs, data, n), vu, vsamp, n
        model.vertex_inputs = vertex_inputs
        planes = sorted(self.clip_on)
        if not planes:
            # llvmpipe clips by every gl_ClipDistance the shader writes when no plane is enabled
            # (Mesa draw_llvm.c generate_clipmask: num_written_clipdistance && !clip_user ->
            # ucp_enable = (1 << num_written_clipdistance) - 1); GL says a disabled one is ignored
            planes = list(range(model.clip_distance_count()))
        try:
            pos, outs = model.vertex(None, None, None, vin, None, clip_distances=planes)
        finally:
            del model.vertex_inputs
        K = outs.unique.shape[1]
        user = [outs.columns[(" clip", i)].start for i in planes]
        values = outs.unique[tris_v]                      # (T, 3, K)
        pv = provoking_corners(mode, len(tris_v), self.provoking_corner == 0)
        rows = np.arange(len(tris_v))
        if outs.flat.any():
            # the provoking vertex's flat values on every corner (GL's default: the last)
            values[:, :, outs.flat] = values[rows, pv][:, None][:, :, outs.flat]
        w_clip = outs.columns.get(W_CLIP)
        clipped = clip.clip_triangles(pos[tris_v], values, None if w_clip is None else (outs.linear, w_clip.start),
                                      user=user)
        if outs.flat.any():
            clipped.values[:, :, outs.flat] = values[clipped.source][:, :1, outs.flat]
        window = transform.viewport_transform(clipped.pos_clip, self.w, self.h, clipped.made)
        tris = rasterize.setup(window, self.w, self.h, "none")
        if not len(tris):
            return
        frags = rasterize.coverage(tris)
        if not len(frags):
            return
        flat_values = clipped.values.reshape(clipped.values.shape[0] * 3, K)
        vals = np.take(flat_values, tris.corner_vertex, axis=0)        # (T, 3, K)
        tri, x, y = frags.tri, frags.x, frags.y
        if fs.derivatives:
            tri4, x4, y4, pick = quad_lanes(tri, x, y)
        else:
            tri4, x4, y4, pick = tri, x, y, None
        # gl_PrimitiveID: the triangle's index in the draw (a strip's or fan's i-th triangle)
        inputs = model.fragment_inputs(outs, tris.window, vals, tris.front, tri4, x4, y4,
                                       primitive=clipped.source[tris.source])
        res, killed = fs.run(inputs, fu, fsamp, len(tri4))
        if model.frag_out is None:
            if not np.all(killed):
                raise ShaderError(model._no_output + ": the colour the driver writes is undefined")
            return
        c = res[model.frag_out]
        comps = c.shape[0] if c.ndim == 2 else 1
        c = np.broadcast_to(c.reshape(comps, -1), (comps, len(tri4)))
        killed = np.broadcast_to(killed, (len(tri4),))
        if pick is not None:
            c, killed = c[:, pick], killed[pick]
        rgba = np.zeros((len(tri), 4), F32)
        rgba[:, 3] = 1
        rgba[:, :min(comps, 4)] = c[:4].T
        keep = ~killed
        pixel = (y * self.w + x)[keep]
        order = tri[keep]
        colors = quantize_color(rgba[keep])
        # a later triangle of the draw wins a pixel (GL's order; no depth test)
        idx = np.lexsort((order, pixel))
        last = np.ones(len(idx), bool)
        last[:-1] = pixel[idx][1:] != pixel[idx][:-1]
        sel = idx[last]
        flat_img = self.rgba.reshape(-1, 4)
        flat_img[pixel[sel]] = colors[sel]


def run_reference(test: ShaderTest) -> Result:
    try:
        check_requirements(test, (4, 50), (4, 5), MODEL_EXTENSIONS)
        prog = program_of(test)
    except Skip as e:
        return Result("reference", SKIP, str(e))
    link_error = any(c.text.startswith("link error") for c in test.commands)
    try:
        be = ModelBackend(test, prog)
    except ShaderError as e:
        msg = str(e)
        if link_error and "does not compile" in msg:
            return Result("reference", PASS, "the program does not compile, as the test expects")
        if "does not compile" in msg:
            return Result("reference", FAIL, f"the model refused the program: {msg}")
        return Result("reference", SKIP, f"the CPU model: {msg}")
    if link_error:
        return Result("reference", FAIL, "the program compiled; the test expects a link error")
    try:
        return interpret(test, prog, be)
    except ShaderError as e:
        return Result("reference", SKIP, f"the CPU model: {e}")


def run(test, backend: str = "both") -> Comparison:
    """``test``: a path or a ShaderTest; backend "gl" | "reference" | "both"."""
    if not isinstance(test, ShaderTest):
        try:
            test = parse(test)
        except (OSError, ValueError) as e:
            r = Result(backend, FAIL, f"cannot read the test: {e}")
            return Comparison(Path(test), r if backend != "reference" else None, r if backend != "gl" else None)
    gl = run_gl(test) if backend in ("gl", "both") else None
    ref = None
    if backend in ("reference", "both"):
        try:
            ref = run_reference(test)
        except Skip as e:
            ref = Result("reference", SKIP, str(e))
        except (GlpipeError, KeyboardInterrupt, MemoryError):
            raise
        except Exception as e:      # a bug in the model: this test FAILs saying so, the run goes on
            ref = Result("reference", FAIL, f"the CPU model crashed ({type(e).__name__}: {str(e)[:200]}); "
                                            "this is a bug in glpipe: report it with the test")
    if gl is not None and ref is not None and gl.status == SKIP and gl.reason.startswith("rewritten") \
            and ref.status == FAIL and "refused" in ref.reason:
        ref = Result("reference", SKIP, gl.reason)
    cmp = Comparison(test.path, gl, ref)
    if gl is not None and ref is not None and gl.probes and ref.probes and SKIP not in (gl.status, ref.status):
        cmp.equal = True
        for (ln, region, a), (_, _, b) in zip(gl.probes, ref.probes):
            if not np.array_equal(a, b):
                d = np.argwhere((a != b).any(axis=-1))[0]
                x, y = region[0] + int(d[1]), region[1] + int(d[0])
                cmp.equal = False
                cmp.first_difference = (f"{test.path.name}:{ln.no}: `{ln.text}`: pixel ({x}, {y}) driver "
                                        f"{tuple(int(v) for v in a[d[0], d[1]])}, model "
                                        f"{tuple(int(v) for v in b[d[0], d[1]])}")
                break
        if len(gl.probes) != len(ref.probes):
            cmp.equal = False
            cmp.first_difference = cmp.first_difference or "the backends probed a different number of times"
    return cmp


def collect(paths) -> list[Path]:
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out.extend(sorted(p.rglob("*.shader_test")))
        else:
            out.append(p)
    return out


def junit(comparisons, path) -> None:
    """A JUnit XML file: one testcase per test and backend."""
    from xml.sax.saxutils import quoteattr, escape
    cases, fails, skips = [], 0, 0
    for c in comparisons:
        for r in c.results:
            name = quoteattr(f"{c.path.name}[{r.backend}]")
            body = ""
            if r.status == FAIL:
                fails += 1
                body = f"<failure message={quoteattr(r.reason[:500])}/>"
            elif r.status == SKIP:
                skips += 1
                body = f"<skipped message={quoteattr(r.reason[:500])}/>"
            cases.append(f'  <testcase classname={quoteattr(str(c.path.parent))} name={name}>{body}</testcase>')
        if c.equal is False:
            fails += 1
            cases.append(f'  <testcase classname={quoteattr(str(c.path.parent))} '
                         f'name={quoteattr(c.path.name + "[model==driver]")}>'
                         f'<failure message={quoteattr(c.first_difference[:500])}/></testcase>')
    xml = (f'<?xml version="1.0" encoding="UTF-8"?>\n<testsuite name="glpipe shader-test" tests="{len(cases)}" '
           f'failures="{fails}" skipped="{skips}">\n' + "\n".join(cases) + "\n</testsuite>\n")
    from glpipe.formats.files import write_text
    write_text(Path(path), xml)


__all__ = ["ShaderTest", "Result", "Comparison", "parse", "run", "run_gl", "run_reference", "collect", "junit",
           "compat_to_core", "PASS", "FAIL", "SKIP"]
