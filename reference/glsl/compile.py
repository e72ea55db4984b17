"""GLSL -> SPIR-V with the Khronos reference front end, then simplified for the CPU model.

The resolved source glpipe hands the driver (``glpipe.gl.shaders.load_shader``: includes
inlined, defines after ``#version``, ``#line N S`` around every include) goes to

    glslangValidator -G --aml -g --stdin -S <stage>     # OpenGL SPIR-V, locations auto-assigned
    spirv-opt --skip-validation <PASSES>                 # inline, mem2reg (SSA with OpPhi), fold

Two changes to the text first, neither a parse of GLSL: every ``#line`` directive becomes an
empty line, so glslang's line numbers (in its messages and in OpLine) are physical lines of
the resolved text, which ``LineMap`` maps back to (file, line) through those same directives
(glslang's OpLine keeps no source-string number); and backslash line continuations are joined,
with empty lines after the joined line to keep the numbering: GLSL 4.20 added them and Mesa
accepts them in every version, glslang only from 420.

Where the two front ends disagree on what a shader is (docs/glsl-front-end.md): a text
glslang refuses and Mesa accepts is handed to glslang again as Mesa reads it
(``mesa_accepts``: GL_ARB_gpu_shader5 and a few constructs glslang has only at a later
version, deprecated texture lookups, long names, unnamed array declarations); layout(shared)
and layout(packed) are given as std140; and a text glslang accepts is checked for the compile
errors Mesa raises and glslang does not (``reference/glsl/mesa_rules.py``).

The passes are spirv-opt's -O list without ``simplify-instructions`` and ``if-conversion``:
``simplify-instructions`` (spirv-opt 2023.1) rewrites ``a * b + c`` into ``Fma``, a fused
operation llvmpipe does not make (see glpipe/scene/procedural.py), so the CPU model would
round differently from the driver.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from glpipe.errors import BackendError, ShaderError

from . import mesa_rules, spirv

_LINE = re.compile(r"^\s*#\s*line\s+(\d+)(?:\s+(\d+))?\s*$")
# glslang: "ERROR: stdin:91: 'x' : undeclared identifier" (the name is "stdin" or a string number)
_MSG = re.compile(r"^(ERROR|WARNING):\s*(?:([^:\s]+):(\d+):)?\s*(.*)$")
STAGES = {"vertex": "vert", "fragment": "frag"}

PASSES = ("--wrap-opkill --eliminate-dead-branches --merge-return --inline-entry-points-exhaustive "
          "--eliminate-dead-functions --eliminate-dead-code-aggressive --private-to-local "
          "--eliminate-local-single-block --eliminate-local-single-store --eliminate-dead-code-aggressive "
          "--scalar-replacement=100 --convert-local-access-chains --eliminate-local-single-block "
          "--eliminate-local-single-store --eliminate-dead-code-aggressive --ssa-rewrite "
          "--eliminate-dead-code-aggressive --ccp --eliminate-dead-code-aggressive --eliminate-dead-branches "
          "--redundancy-elimination --combine-access-chains --scalar-replacement=100 "
          "--convert-local-access-chains --eliminate-local-single-block --eliminate-local-single-store "
          "--eliminate-dead-code-aggressive --ssa-rewrite --eliminate-dead-code-aggressive --vector-dce "
          "--eliminate-dead-inserts --eliminate-dead-branches --copy-propagate-arrays "
          "--eliminate-dead-code-aggressive --merge-blocks --redundancy-elimination "
          "--eliminate-dead-branches --merge-blocks").split()


class LineMap:
    """Physical line of the resolved text -> (file, line) by its ``#line N S`` directives."""

    def __init__(self, source):
        self.files = source.files
        self.rows = source.text.split("\n")      # physical lines, for what SPIR-V does not say
        self.map: dict[int, tuple] = {}
        string, nxt = None, None
        for k, text in enumerate(source.text.split("\n"), start=1):
            m = _LINE.match(text)
            if m:
                nxt = int(m.group(1))
                string = int(m.group(2)) if m.group(2) else string
                continue
            if nxt is not None:
                self.map[k] = (string, nxt)
                nxt += 1

    def where(self, physical: int | None) -> str:
        """"file:line" for a physical line ("the defines glpipe adds" before the first file)."""
        if physical is None:
            return "(unknown line)"
        s_line = self.map.get(physical)
        if s_line is None:
            return f"<glpipe's #version and #define lines>:{physical}"
        s, line = s_line
        if s is not None and 0 <= s < len(self.files):
            return f"{self.files[s]}:{line}"
        return f"<string {s}>:{line}"


_PREDEFINED = re.compile(r"\b__(LINE|FILE)__\b")
_DEFINE = re.compile(r"^\s*#\s*define\b")


_COND = re.compile(r"^\s*#\s*(if|elif)\b")
_OPEN = re.compile(r"^\s*#\s*(if|ifdef|ifndef)\b")
_CLOSE = re.compile(r"^\s*#\s*endif\b")
_DEFINED_MACRO = re.compile(r"^\s*#\s*define\s+([A-Za-z_]\w*)\s+(.*\bdefined\b.*)$")
_UNDEF = re.compile(r"^\s*#\s*undef\s+([A-Za-z_]\w*)")


def _defined_macros(rows) -> dict:
    """Object-like macros whose body uses ``defined``, defined outside every #if block and never
    #undef'd: name -> body. GLSL leaves ``defined`` produced by a macro's expansion undefined;
    Mesa's glcpp evaluates it (as C compilers do) and glslang refuses it, so ``_expand_defined``
    puts the body in place on the #if lines that name such a macro before glslang reads them."""
    depth, found, undone = 0, {}, set()
    for row in rows:
        if _OPEN.match(row):
            depth += 1
        elif _CLOSE.match(row):
            depth = max(0, depth - 1)
        elif (m := _UNDEF.match(row)):
            undone.add(m.group(1))
        elif depth == 0 and (m := _DEFINED_MACRO.match(row)):
            found[m.group(1)] = m.group(2).split("//")[0].strip()
    return {k: v for k, v in found.items() if k not in undone}


def _expand_defined(row: str, macros: dict) -> str:
    for _ in range(8):          # macros naming macros, a few levels deep
        new = row
        for name, body in macros.items():
            new = re.sub(rf"\b{name}\b", f"({body})", new)
        if new == row:
            break
        row = new
    return row


_VERSION = re.compile(r"^\s*#\s*version\s+(\d+)\b")
_GPU_SHADER5 = re.compile(r"^\s*#\s*extension\s+GL_ARB_gpu_shader5\s*:\s*(enable|require|warn)\b")


def _gpu_shader5_version(rows: list) -> None:
    """GL_ARB_gpu_shader5 enabled under ``#version`` < 400: glslang 12 accepts the directive but
    knows only part of the extension (\"extension is only partially supported\"), without its
    built-ins (fma, bitCount, findMSB, ldexp, frexp, bitfieldExtract, textureGather ...), which
    Mesa gives such a shader (its builtin_functions.cpp: gpu_shader5 or GLSL 4.00). The
    extension is the GLSL 4.00 feature set below 4.00, so glslang reads the shader as
    ``#version 400 core``, in place (the line numbers stay). Without a GL context, the model
    then also accepts the rest of 4.00 (double, subroutines ...), which the driver refuses at
    a lower version; with one, glpipe.gl.validate has the driver's verdict first."""
    if not any(_GPU_SHADER5.match(r) for r in rows):
        return
    for k, r in enumerate(rows):
        m = _VERSION.match(r)
        if m:
            if int(m.group(1)) < 400:
                rows[k] = "#version 400 core"
            return


_LAYOUT = re.compile(r"\blayout\s*\(([^()]*)\)")
_SHARED_PACKED = re.compile(r"\b(shared|packed)\b")


def _block_layouts(row: str) -> str:
    """``layout(shared)`` and ``layout(packed)`` (a block's, or ``layout(shared) uniform;``)
    as ``std140``: glslang refuses both for SPIR-V ("not allowed when generating SPIR-V"), and
    std430 on a uniform block below GLSL 4.30. The driver lays such a block out as std430
    (Mesa 22.3: glGetActiveUniformsiv's offsets, tests/test_shader_test.py), but the CPU model
    reads a block's members by name and never by offset, so any layout glslang takes gives it
    the same values."""
    if "layout" not in row:
        return row
    return _LAYOUT.sub(lambda m: "layout(" + _SHARED_PACKED.sub("std140", m.group(1)) + ")", row)


def glslang_text(text: str, lines: "LineMap | None" = None) -> str:
    """The resolved text as glslang reads it: #line directives blanked, continuations joined,
    and (given the text's LineMap) ``__LINE__`` and ``__FILE__`` replaced by the numbers GLSL
    gives them there: the line and source-string number that the ``#line`` directives make of
    that line, glpipe's around its includes and the shader's own alike, as the driver reads
    them (glslang, fed blanked directives, would give the physical line, and refuses
    ``__FILE__`` without an extension). A macro whose body names either is expanded where it
    is used, which this replacement cannot follow: that is refused by name."""
    rows = text.split("\n")
    _gpu_shader5_version(rows)
    macros = _defined_macros(rows)
    out = []
    i = 0
    while i < len(rows):
        first = i + 1
        cur = rows[i]
        joined = 0
        while cur.endswith("\\") and i + 1 < len(rows):
            i += 1
            joined += 1
            cur = cur[:-1] + rows[i]
        if _LINE.match(cur):
            cur = ""
        elif macros and _COND.match(cur):
            cur = _expand_defined(cur, macros)
        elif lines is not None and _PREDEFINED.search(cur):
            if _DEFINE.match(cur):
                raise ShaderError(f"{lines.where(first)}: a macro that expands to __LINE__ or __FILE__ is not "
                                  "supported by the reference's CPU model (it would take the line of the "
                                  "#define, not of each use); write __LINE__ / __FILE__ where it is used")
            string, line = lines.map.get(first, (0, first))
            cur = _PREDEFINED.sub(lambda m: str(line if m.group(1) == "LINE" else (string or 0)), cur)
        out.append(_block_layouts(cur))
        out.extend([""] * joined)
        i += 1
    return "\n".join(out)


def _tool(name: str, package: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise BackendError(f"{name} not found: the reference's CPU model of the shaders needs it; install "
                           f"Debian's {package} (scripts/setup.sh does) or put {name} on PATH")
    return path


_cache: dict = {}


def compile_stage(source, stage: str, optimise: bool = True) -> tuple[spirv.Module, LineMap]:
    """``source``: a glpipe.gl.shaders.ShaderSource; stage "vertex" | "fragment".

    optimise=False: glslang's module as it is, for the probe (glpipe.tools.probe): spirv-opt's
    inlining drops the OpName of every inlined function's locals and mem2reg those of the entry
    point's, so only the unoptimised module still names them; its arithmetic is the same
    instructions in the same order (the passes above fold constants exactly and move values,
    they change no float operation), run with ``Machine(calls=True)``."""
    key = (stage, source.text, source.files, optimise)
    hit = _cache.get(key)
    if hit is not None:
        return hit
    lines = LineMap(source)
    glslang = _tool("glslangValidator", "glslang-tools")
    opt = _tool("spirv-opt", "spirv-tools")
    with tempfile.TemporaryDirectory(prefix="glpipe-glsl-") as tmp:
        raw, simple = Path(tmp) / "raw.spv", Path(tmp) / "opt.spv"
        text, renamed = glslang_text(source.text, lines), {}
        for _ in range(8):
            p = subprocess.run([glslang, "-G", "--aml", "--amb", "-g", "-i", "--stdin", "-S", STAGES[stage],
                                "-o", str(raw)], input=text, capture_output=True, text=True)
            if p.returncode == 0 and raw.is_file():
                break
            retried = mesa_accepts(text, p.stdout + p.stderr, renamed)
            if retried is None:
                raise ShaderError(_format_errors(stage, p.stdout + p.stderr, lines))
            text = retried
        else:
            raise ShaderError(_format_errors(stage, p.stdout + p.stderr, lines))
        _mesa_rules(glslang, stage, text, p.stdout, lines)
        q = subprocess.run([opt, "--skip-validation", *PASSES, str(raw), "-o", str(simple)],
                           capture_output=True, text=True) if optimise else None
        if q is None:
            simple = raw
        elif q.returncode != 0:
            raise ShaderError(f"{stage} shader {source.files[0]}: spirv-opt failed on glslang's output "
                              f"({(q.stderr or q.stdout).strip()[:300]}); report this with the shader")
        module = spirv.parse(simple.read_bytes())
    for table in (module.names, module.member_names):
        for k, v in table.items():
            if v in renamed:
                table[k] = renamed[v]       # the user's own long name, as GL names it
    if len(_cache) > 64:
        _cache.clear()
    _cache[key] = (module, lines)
    return module, lines


# Shaders Mesa's front end accepts and glslang 12 refuses, each found by glslang's message and
# handed to glslang again with the one change that makes glslang read what Mesa reads. Only
# a refused text is changed: a shader glslang takes is compiled as it is.
_GLSLANG_ERROR = re.compile(r"^ERROR:\s*(?:[^:\s]+:(\d+):)?\s*(.*)$", re.M)
# the texture functions GLSL 1.30 deprecated: Mesa keeps them in a core profile below GLSL
# 4.20 (builtin_functions.cpp, deprecated_texture: "moved to compat profile in GLSL 4.20"),
# texture2DLod and textureCubeLod in the fragment stage too (lod_exists_in_stage: GLSL 1.30
# on); glslang keeps them only in a compatibility profile. Each is the GLSL 1.30 function.
_DEPRECATED_TEXTURE = {f"texture{d}{suffix}": f"texture{suffix}" for d in ("1D", "2D", "3D", "Cube")
                       for suffix in ("", "Lod", "Proj", "ProjLod") if not (d == "Cube" and "Proj" in suffix)}
_LONG_NAME = re.compile(r"\b[A-Za-z_]\w{1023,}")


def mesa_accepts(text: str, log: str, renamed: dict) -> "str | None":
    """``text`` (what glslang read) changed so that glslang accepts what Mesa accepts, given
    glslang's error ``log``; None if no error in it is one of those. ``renamed`` collects
    short name -> the shader's name for the identifiers renamed here."""
    rows = text.split("\n")
    changed = False
    for m in _GLSLANG_ERROR.finditer(log):
        line, msg = (int(m.group(1)) if m.group(1) else None), m.group(2)
        if "name too long" in msg:
            # glslang's limit is 1024 characters (MaxTokenLength); Mesa's lexer has none. The
            # long names become short unique ones, and the module's names the user's again.
            def short(n):
                key = next((k for k, v in renamed.items() if v == n.group(0)), None)
                if key is None:
                    key = f"glpipe_long_name_{len(renamed)}_"
                    renamed[key] = n.group(0)
                return key
            new = [_LONG_NAME.sub(short, r) for r in rows]
            changed |= new != rows
            rows = new
        elif "expect an array name" in msg and line and 0 < line <= len(rows):
            # an unnamed declaration of an array type, `float[2];` (Mesa: "empty declaration",
            # a warning; ast_to_hir.cpp): glslang takes `float;`, the same nothing
            new = _UNNAMED_ARRAY.sub(r"\1\2;", rows[line - 1])
            changed |= new != rows[line - 1]
            rows[line - 1] = new
        elif "TextureOffset does not support sampler2DArrayShadow" in msg:
            # Mesa has textureOffset(sampler2DArrayShadow, ...) from GLSL 1.30
            # (builtin_functions.cpp: v130 for the TEX_OFFSET sampler2DArrayShadow variant);
            # glslang from 4.30 only
            changed |= _set_version(rows, 430)
        elif "'built-in block redeclaration' : not supported" in msg:
            # `out gl_PerVertex { vec4 gl_Position; };`: Mesa from GLSL 1.50 (the built-in
            # blocks came with geometry shaders; ast_to_hir.cpp, the gl_PerVertex
            # redeclaration), glslang from 4.10 or with GL_ARB_separate_shader_objects
            changed |= _set_version(rows, 410)
        elif "no matching overloaded function found" in msg:
            name = re.match(r"'(\w+)'", msg)
            name = name.group(1) if name else ""
            if name in _DEPRECATED_TEXTURE and _version(rows) < 420 and not _declares(rows, name):
                new = [re.sub(rf"\b{name}(?=\s*\()", _DEPRECATED_TEXTURE[name], r) for r in rows]
                changed |= new != rows
                rows = new
    return "\n".join(rows) if changed else None


# `float[2];`, `const S[3];` as a statement of their own: a type, an array size, nothing else
_UNNAMED_ARRAY = re.compile(r"(^|[;{}])(\s*(?:[A-Za-z_]\w*\s+)*[A-Za-z_]\w*)\s*\[[^\[\];]*\]\s*;")


def _version(rows) -> int:
    for r in rows:
        m = _VERSION.match(r)
        if m:
            return int(m.group(1))
    return 110


def _set_version(rows, version: int) -> bool:
    for k, r in enumerate(rows):
        m = _VERSION.match(r)
        if m:
            if int(m.group(1)) >= version:
                return False
            rows[k] = f"#version {version} core"
            return True
    return False


def _declares(rows, name: str) -> bool:
    """The shader declares a function ``name`` of its own (then it is not the built-in)."""
    pattern = re.compile(rf"(?<![\w.])(?!return\b)[A-Za-z_]\w*\s+{name}\s*\(")
    return any(pattern.search(r) for r in rows)


def _mesa_rules(glslang: str, stage: str, text: str, ast: str, lines: LineMap) -> None:
    """Mesa's compile errors that glslang lets through (reference/glsl/mesa_rules.py), on
    glslang's preprocessed ``text``, as a ShaderError at each file:line."""
    if not mesa_rules.may_apply(text):
        return
    pre = subprocess.run([glslang, "-E", "--stdin", "-S", STAGES[stage]], input=text, capture_output=True, text=True)
    if pre.returncode != 0:
        return              # glslang compiled this text: -E cannot fail on it but by a tool fault
    errors = mesa_rules.check(_physical_rows(pre.stdout), ast, stage)
    if errors:
        raise ShaderError(f"{stage} shader does not compile (a rule of Mesa's GLSL compiler that glslang does not "
                          "check; the GL driver refuses it): "
                          + "; ".join(f"{lines.where(k)}: error: {msg}" for k, msg in errors[:8]))


def _physical_rows(preprocessed: str) -> str:
    """glslang -E's output with one row per physical line of its input (it writes ``#line N``
    where it skips lines, as after a multi-line macro call)."""
    out: list[str] = []
    for row in preprocessed.split("\n"):
        m = _LINE.match(row)
        if m:
            want = int(m.group(1)) - 1
            out.extend([""] * max(0, want - len(out)))
            continue
        out.append(row)
    return "\n".join(out)


def _format_errors(stage: str, log: str, lines: LineMap) -> str:
    msgs = []
    for raw in log.splitlines():
        m = _MSG.match(raw.strip())
        if not m or m.group(1) != "ERROR":
            continue
        text = m.group(4).strip()
        if m.group(3) is None:
            if "compilation errors" in text or "compilation terminated" in text:
                continue
            msgs.append(text)
        elif "compilation terminated" not in text:
            msgs.append(f"{lines.where(int(m.group(3)))}: {text}")
    located = [m for m in msgs if not m.startswith("Linking")]
    msgs = located or msgs
    if not msgs:
        msgs = [log.strip().splitlines()[-1] if log.strip() else "glslang failed with no message"]
    return (f"{stage} shader does not compile for the CPU model (glslang): " + "; ".join(msgs)
            + "; fix the shader (the GL driver would refuse it too) or report a glslang/Mesa difference")
