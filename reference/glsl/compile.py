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

from . import constfold, glslang_fixups, spirv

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


def glslang_text(text: str, lines: "LineMap | None" = None) -> str:
    """The resolved text as glslang reads it: #line directives blanked, continuations joined,
    and (given the text's LineMap) ``__LINE__`` and ``__FILE__`` replaced by the numbers GLSL
    gives them there: the line and source-string number that the ``#line`` directives make of
    that line, glpipe's around its includes and the shader's own alike, as the driver reads
    them (glslang, fed blanked directives, would give the physical line, and refuses
    ``__FILE__`` without an extension). A macro whose body names either is expanded where it
    is used, which this replacement cannot follow: that is refused by name."""
    rows = text.split("\n")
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
        out.append(cur)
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
        text = glslang_text(source.text, lines)
        # float literals hidden from glslang's double folding (constfold); the text as it is
        # when that cannot compile, for glslang's messages on the user's own lines
        opaque = constfold.opaque_literals(text, STAGES[stage], glslang)
        def run(attempt):
            raw.unlink(missing_ok=True)
            q = subprocess.run([glslang, "-G", "--aml", "--amb", "-g", "--stdin", "-S", STAGES[stage], "-o",
                                str(raw)], input=attempt, capture_output=True, text=True)
            return q, q.returncode == 0 and raw.is_file()

        no_body: set = set()
        for attempt in ((opaque, text) if opaque is not None else (text,)):
            p, ok = run(attempt)
            stubbed = None if ok else glslang_fixups.stub_bodies(attempt, p.stdout + p.stderr)
            if stubbed is not None:
                q, ok = run(stubbed[0])
                if ok:
                    p, no_body = q, stubbed[1]
            if ok:
                break
        if not ok:
            raise ShaderError(_format_errors(stage, p.stdout + p.stderr, lines))
        binary = glslang_fixups.out_argument_order(raw.read_bytes())
        stubs: dict = {}
        if no_body:
            binary, stubs = glslang_fixups.dont_inline(binary, no_body)
        raw.write_bytes(binary)
        q = subprocess.run([opt, "--skip-validation", *PASSES, str(raw), "-o", str(simple)],
                           capture_output=True, text=True) if optimise else None
        if q is None:
            simple = raw
        elif q.returncode != 0:
            raise ShaderError(f"{stage} shader {source.files[0]}: spirv-opt failed on glslang's output "
                              f"({(q.stderr or q.stdout).strip()[:300]}); report this with the shader")
        module = spirv.parse(simple.read_bytes())
        module.no_body = stubs
    if len(_cache) > 64:
        _cache.clear()
    _cache[key] = (module, lines)
    return module, lines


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
