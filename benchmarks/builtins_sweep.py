"""GLSL built-ins and operators: llvmpipe's float32 results against the CPU model's, bit for bit.

    PYTHONPATH=. .venv/bin/python benchmarks/builtins_sweep.py [--n 1000000] [--seed 0] [NAME ...]

Each case is a vertex shader body over eight vec4 inputs ``x0``..``x7`` (32 floats a vertex)
writing ``r0``..``r3``. The driver runs it by transform feedback (its raw float32 vertex
outputs, nothing quantised); the CPU model (glpipe.reference.glsl) runs the same text on the
same inputs. Per case the table gives the results compared, the share bit-identical (two NaNs
count as identical, whatever their payloads), the largest distance in ulps (ordered float32
bit patterns; a NaN against a number counts as 2^32) and one worst input.

Inputs: half uniform in ulps over the case's domain, half uniform in value over it, with about
2% special values (+-0, subnormals, +-inf, NaN) where the case allows them. The driver's
arithmetic reads a subnormal as 0 (DAZ) while its moves and bit operations keep it, and so
does the model.

tests/test_glsl_builtins.py runs every case at a few thousand inputs against the driver.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

F32 = np.float32
NIN = 8                    # vec4 inputs x0..x7: 32 floats a vertex
_HEAD = "#version 400 core\n" + "".join(f"in vec4 x{k};\n" for k in range(NIN)) + \
        "out vec4 r0;\nout vec4 r1;\nout vec4 r2;\nout vec4 r3;\n"
_FS = "#version 330 core\nout vec4 f_color;\nvoid main() { f_color = vec4(1.0); }\n"
OUTPUTS = ("r0", "r1", "r2", "r3")


@dataclass(frozen=True)
class Case:
    """name; body: GLSL statements of main() that set r0..r3 (preset to 0) from x0..x7;
    domain: (lo, hi) of each input float (one pair for all, or a list: x0.x, x0.y, ...; the
    floats past its end take the domain of the one 16 before);
    outputs: how many of r0..r3 (x 4 components) the case's results fill; special: mix in
    +-0, subnormals, +-inf and NaN."""
    name: str
    body: str
    domain: tuple = (-1e3, 1e3)
    outputs: int = 4
    special: bool = True
    width: int = 16            # result components per vertex actually compared


def _c(name, body, domain=(-1e3, 1e3), outputs=4, special=True, width=None):
    return Case(name, body, domain, outputs, special, width if width is not None else 4 * outputs)


def _unary(name, fn, domain, special=True):
    return _c(name, "".join(f"r{k} = {fn}(x{k});\n" for k in range(4)), domain, special=special)


def _binary(name, expr, domain, special=True):
    # x0, x1 -> r0; x2, x3 -> r1
    return _c(name, f"r0 = {expr.format(a='x0', b='x1')};\nr1 = {expr.format(a='x2', b='x3')};\n",
              domain, outputs=2, special=special)


def _ternary(name, expr, domain, special=True):
    return _c(name, f"r0 = {expr.format(a='x0', b='x1', c='x2')};\n", domain, outputs=1, special=special)


# two matrices of distinct inputs: a product that shares an input between two terms of a sum
# would meet nir_opt_algebraic's factoring (a*b + a*c -> a*(b + c)), which the model does not do
_MAT = {2: "mat2(x0.xy, x0.zw)", 3: "mat3(x0.xyz, vec3(x0.w, x1.xy), vec3(x1.zw, x2.x))",
        4: "mat4(x0, x1, x2, x3)"}
_MATB = {2: "mat2(x4.xy, x4.zw)", 3: "mat3(x4.xyz, vec3(x4.w, x5.xy), vec3(x5.zw, x6.x))",
         4: "mat4(x4, x5, x6, x7)"}


def _mat_out(n, expr):
    """A matN expression's columns into r0..r{n-1} (each padded to vec4)."""
    pad = {2: ", 0.0, 0.0", 3: ", 0.0", 4: ""}[n]
    return f"{{ mat{n} m_ = {expr};\n" + "".join(f"r{k} = vec4(m_[{k}]{pad});\n" for k in range(n)) + "}\n"


def _cases():
    c = []
    for fn, dom in (("sin", (-100, 100)), ("cos", (-100, 100)), ("tan", (-10, 10)), ("asin", (-1, 1)),
                    ("acos", (-1, 1)), ("atan", (-1e4, 1e4)), ("sinh", (-20, 20)), ("cosh", (-20, 20)),
                    ("tanh", (-20, 20)), ("asinh", (-1e4, 1e4)), ("acosh", (1, 1e4)), ("atanh", (-1, 1)),
                    ("exp", (-87, 88)), ("log", (0, 1e30)), ("exp2", (-126, 127)), ("log2", (0, 1e30)),
                    ("sqrt", (0, 1e30)), ("inversesqrt", (0, 1e30)), ("abs", (-1e3, 1e3)),
                    ("sign", (-1e3, 1e3)), ("floor", (-1e3, 1e3)), ("trunc", (-1e3, 1e3)),
                    ("round", (-1e3, 1e3)), ("roundEven", (-1e3, 1e3)), ("ceil", (-1e3, 1e3)),
                    ("fract", (-1e3, 1e3)), ("radians", (-1e4, 1e4)), ("degrees", (-1e2, 1e2))):
        c.append(_unary(fn, fn, dom))
    c.append(_binary("atan2", "atan({a}, {b})", (-1e3, 1e3)))
    c.append(_binary("pow", "pow({a}, {b})", [(0, 100)] * 4 + [(-10, 10)] * 4 + [(0, 100)] * 4 + [(-10, 10)] * 4))
    c.append(_binary("mod", "mod({a}, {b})", (-1e3, 1e3)))
    c.append(_binary("min", "min({a}, {b})", (-1e3, 1e3)))
    c.append(_binary("max", "max({a}, {b})", (-1e3, 1e3)))
    c.append(_binary("step", "step({a}, {b})", (-10, 10)))
    c.append(_binary("add", "{a} + {b}", (-1e3, 1e3)))
    c.append(_binary("sub", "{a} - {b}", (-1e3, 1e3)))
    c.append(_binary("mul", "{a} * {b}", (-1e3, 1e3)))
    c.append(_binary("div", "{a} / {b}", (-1e3, 1e3)))
    c.append(_binary("vec/float", "{a} / {b}.x", (-1e3, 1e3)))
    c.append(_binary("float/vec", "{a}.x / {b}", (-1e3, 1e3)))
    c.append(_binary("mod(vec,float)", "mod({a}, {b}.x)", (-1e3, 1e3)))
    c.append(_binary("vec*float", "{a} * {b}.x", (-1e3, 1e3)))
    c.append(_ternary("mix", "mix({a}, {b}, {c})", [(-1e3, 1e3)] * 8 + [(0, 1)] * 4 + [(0, 1)] * 4))
    c.append(_ternary("clamp", "clamp({a}, min({b}, {c}), max({b}, {c}))", (-1e3, 1e3)))
    c.append(_ternary("smoothstep", "smoothstep({a}, {b}, {c})",
                      [(-10, 0)] * 4 + [(0, 10)] * 4 + [(-12, 12)] * 4 + [(0, 1)] * 4))
    c.append(_ternary("fma", "fma({a}, {b}, {c})", (-1e3, 1e3)))
    for n in (2, 3, 4):
        v = {2: "xy", 3: "xyz", 4: "xyzw"}[n]
        c.append(_c(f"length(vec{n})", f"r0 = vec4(length(x0.{v}), length(x1.{v}), length(x2.{v}), length(x3.{v}));\n",
                    (-1e3, 1e3), outputs=1))
        c.append(_c(f"distance(vec{n})", f"r0 = vec4(distance(x0.{v}, x1.{v}), distance(x2.{v}, x3.{v}), 0.0, 0.0);\n",
                    (-1e3, 1e3), outputs=1, width=2))
        c.append(_c(f"dot(vec{n})", f"r0 = vec4(dot(x0.{v}, x1.{v}), dot(x2.{v}, x3.{v}), 0.0, 0.0);\n",
                    (-1e3, 1e3), outputs=1, width=2))
        c.append(_c(f"normalize(vec{n})", "".join(f"r{k}.{v} = normalize(x{k}.{v});\n" for k in range(4)),
                    (-1e3, 1e3), width=4 * n))
    c.append(_c("cross", "r0.xyz = cross(x0.xyz, x1.xyz);\nr1.xyz = cross(x2.xyz, x3.xyz);\n", outputs=2))
    c.append(_c("negate", "r0 = -x0;\nr1 = x1 * -1.0;\n", outputs=2))
    c.append(_c("clamp(vec,float)", "r0 = clamp(x0, x1.x, x1.y);\n", outputs=1))
    c.append(_c("mix(vec,vec,float)", "r0 = mix(x0, x1, x2.x);\n", [(-1e3, 1e3)] * 8 + [(0, 1)] * 8, outputs=1))
    c.append(_c("mix(bvec)", "r0 = mix(x0, x1, lessThan(x2, x3));\n", outputs=1))
    c.append(_c("smoothstep(float,float,vec)", "r0 = smoothstep(x1.x, x1.y, x0);\n", (-10, 10), outputs=1))
    c.append(_c("isnan/isinf", "r0 = vec4(isnan(x0)) + 2.0 * vec4(isinf(x0));\n", outputs=1))
    c.append(_c("outerProduct", "{ mat4 m_ = outerProduct(x0, x1);\n"
                "r0 = m_[0]; r1 = m_[1]; r2 = m_[2]; r3 = m_[3]; }\n"))
    c.append(_c("matrixCompMult", "{ mat4 m_ = matrixCompMult(mat4(x0, x1, x2, x3), mat4(x4, x5, x6, x7));\n"
                "r0 = m_[0]; r1 = m_[1]; r2 = m_[2]; r3 = m_[3]; }\n"))
    c.append(_c("transpose", "{ mat4 m_ = transpose(mat4(x0, x1, x2, x3));\n"
                "r0 = m_[0]; r1 = m_[1]; r2 = m_[2]; r3 = m_[3]; }\n"))
    c.append(_c("faceforward", "r0 = faceforward(x0, x1, x2);\n", outputs=1))
    c.append(_c("reflect", "r0 = reflect(x0, normalize(x1));\nr1 = reflect(x2, x3);\n", outputs=2))
    c.append(_c("refract", "r0 = refract(normalize(x0), normalize(x1), x2.x);\n",
                [(-1, 1)] * 8 + [(0, 2)] * 8, outputs=1))
    for n in (2, 3, 4):
        m, mb = _MAT[n], _MATB[n]
        c.append(_c(f"mat{n}/float", _mat_out(n, f"{m} / x7.w"), outputs=n))
        c.append(_c(f"mat{n}*float", _mat_out(n, f"{m} * x7.w"), outputs=n))
        if n == 3:
            # a constant divisor: glslang folds 1 / 3.0 into m * 0.33333334; Mesa divides
            c.append(_c("mat3/3.0, mat2*0.3", _mat_out(3, f"{m} / 3.0") +
                        "{ mat2 q_ = mat2(x5.xy, x5.zw) * 0.3;\nr3 = vec4(q_[0], q_[1]); }\n", outputs=4))
        c.append(_c(f"mat{n}*mat{n}", _mat_out(n, f"{m} * {mb}"), (-100, 100), outputs=n))
        vec = {2: "x7.xy", 3: "x7.xyz", 4: "x7"}[n]
        pad = {2: ", 0.0, 0.0", 3: ", 0.0", 4: ""}[n]
        c.append(_c(f"mat{n}*vec{n}", f"r0 = vec4({m} * {vec}{pad});\nr1 = vec4({vec} * {m}{pad});\n",
                    (-100, 100), outputs=2, width=2 * n))
        c.append(_c(f"determinant(mat{n})", f"r0.x = determinant({m});\n", (-10, 10), outputs=1, width=1))
        c.append(_c(f"inverse(mat{n})", _mat_out(n, f"inverse({m})"), (-10, 10), outputs=n))
    # a two-term sum used once by an addition: Mesa's late NIR reassociates the addition into
    # it (reference/glsl/execute.py, _last_additions); three terms, g - x and a sum used twice
    # are left alone
    c.append(_c("dot(vec2)+g", "r0.x = dot(x0.xy, x1.xy) + x2.x;\nr0.y = x2.y - dot(x0.zw, x1.zw);\n"
                "r0.z = dot(x3.xy, x4.xy) + dot(x3.zw, x4.zw);\nr0.w = dot(x5.xyz, x6.xyz) - x2.z;\n"
                "{ float d_ = dot(x7.xy, x6.zw); r1.x = d_ + x2.w; r1.y = d_; }\n", (-10, 10), outputs=2))
    c.append(_c("distance(dot(vec2),g)", "r0.x = distance(dot(x0.xy, x1.xy), x2.x);\n"
                "r0.y = distance(x2.y, dot(x0.zw, x1.zw));\n"
                "r0.z = distance(x3.xy * mat2(x4.xy, x4.zw), x5.xy);\n", (-10, 10), outputs=1, width=3))
    c.append(_c("mat2*vec2-g", "r0.xy = mat2(x0.xy, x0.zw) * x1.xy - x2.xy;\n"
                "r0.zw = x1.zw * mat2(x3.xy, x3.zw) + x2.zw;\n"
                "r1 = mat2x4(x4, x5) * x6.xy + x7;\n", (-10, 10), outputs=2))
    c.append(_c("mat2*mat2-mat2", "{ mat2 m_ = mat2(x0.xy, x0.zw) * mat2(x1.xy, x1.zw) - mat2(x2.xy, x2.zw);\n"
                "r0 = vec4(m_[0], m_[1]); }\n", (-10, 10), outputs=1))
    # sums of products (reference/glsl/algebraic.py, products_outermost): NIR's (a*b + c*d) + g
    # -> (a*b + g) + c*d, with subtractions, negated, vector and swizzled products; a third
    # product, g - (a*b + c*d), dot(vec2) + a*b and a sum used twice are left as written. No
    # product twice: spirv-opt would merge them, and a merged product read as a variable makes
    # GLSL IR's rebalancing (algebraic.rebalance_trees) take a sum of products for a reduction
    c.append(_c("a*b+c*d+g", "r0.x = x0.x * x0.y + x0.z * x0.w + x1.x;\nr0.y = x1.y * x1.z - x2.x * x2.y + x1.w;\n"
                "r0.z = -(x2.z * x2.w) + x3.x * x3.y - x3.z;\nr0.w = x3.w - (x4.x * x4.y + x4.z * x4.w);\n"
                "r1 = x5 * x6 + x7 * x0.x + x1;\n"
                "r2.x = x2.x * x2.z + x2.y * x2.w + x3.x * x3.w + x3.z;\n"
                "r2.y = (x4 * x5).y + (x6 * x7).z + x0.w;\nr2.z = dot(x1.xy, x2.xy) + x3.z * x3.w;\n"
                "{ float s_ = x6.x * x6.y + x6.z * x6.w; r2.w = s_ + x7.x; r3.x = s_; }\n"
                "r3.y = x0.y * x0.z + x0.y * x0.w + x0.x;\nr3.z = x4.x * x4.z + x4.y * x4.w + (x5.x + x5.y);\n",
                (-10, 10), outputs=4, width=15))
    # a constant 0.0 or 1.0 operand (algebraic.identities, execute.constant_channels): x + 0.0,
    # x - 0.0 and x * 1.0 keep x's bits (-0.0, subnormals), 0.0 - x is -x, x * 0.0 is +0.0 for
    # inf and NaN too, per channel of a vector constant; x - x is +0.0 (inexact)
    c.append(_c("x+0.0, x*0.0", "r0 = x0 + 0.0;\nr1 = x1 * vec4(0.0, 1.0, -0.0, -1.0);\n"
                "r2 = vec4(0.0, -0.0, 1.0, 0.0) - x2;\nr3.x = x3.x * 0.0 + x3.y;\nr3.y = x3.z / 1.0;\n"
                "r3.z = x3.w - x3.w;\nr3.w = x4.x + (1.0 - 1.0);\n"))
    # a subnormal input under DAZ: bits kept by moves, bit operations and x * +-1.0 (which NIR
    # turns into a move or a negation), read as 0 by arithmetic
    c.append(_c("subnormal bits", "r0 = intBitsToFloat(floatBitsToInt(x0) + 1);\nr1 = x1 * -1.0;\n"
                "r2 = x2 * 1.0;\nr3 = x2 * 2.0 + x3;\n", [(-1e-37, 1e-37)] * 16))
    # min/max: minps reads a subnormal as a signed zero and returns it; the NaN select keeps bits
    c.append(_c("min/max(subnormal)", "r0 = min(x0, x1);\nr1 = max(x2, x3);\nr2 = clamp(x4, x5, x6);\n",
                [(-1e-37, 1e-37)] * 16, outputs=3))
    return {k.name: k for k in c}


CASES = _cases()


# ---------------------------------------------------------------------- inputs
def _ordered(x):
    """float32 -> int64 monotone in value (-0 and +0 adjacent)."""
    b = np.ascontiguousarray(x, F32).view(np.int32).astype(np.int64)
    return np.where(b < 0, -(b & 0x7FFFFFFF) - 1, b)


def _from_ordered(o):
    o = np.asarray(o, np.int64)
    b = np.where(o < 0, -(o + 1) | np.int64(-0x80000000), o)
    return (b & 0xFFFFFFFF).astype(np.uint32).view(F32)


def inputs(case: Case, n: int, seed: int = 0) -> np.ndarray:
    """(n, 4 * NIN) float32 inputs for ``case``: per row (vertex) either uniform in ulps or
    uniform in value, so a row's products and sums see both kinds."""
    rng = np.random.default_rng(seed)
    dom = case.domain if isinstance(case.domain, list) else [case.domain] * 16
    dom = [dom[k] if k < len(dom) else dom[k % 16] for k in range(4 * NIN)]
    by_ulp = rng.random(n) < 0.5
    cols = []
    for k, (lo, hi) in enumerate(dom):
        lo32, hi32 = F32(lo), F32(hi)
        a, b = _ordered(lo32), _ordered(hi32)
        ulps = _from_ordered(rng.integers(a, b + 1, n))
        vals = rng.uniform(float(lo32), float(hi32), n).astype(F32)
        col = np.where(by_ulp, ulps, vals)
        if case.special:
            sp = np.array([0.0, -0.0, 1e-40, -1e-40, np.inf, -np.inf, np.nan, lo, hi, 1.0, -1.0, 0.5],
                          F32)
            pick = rng.random(n) < 0.02
            col = np.where(pick, sp[rng.integers(0, len(sp), n)], col)
        cols.append(col)
    return np.ascontiguousarray(np.stack(cols, axis=1), F32)


# ---------------------------------------------------------------------- the two sides
def shader_text(case: Case) -> str:
    return (_HEAD + "void main() {\n" + "".join(f"r{k} = vec4(0.0);\n" for k in range(4)) + case.body
            + "gl_Position = vec4(0.0, 0.0, 0.0, 1.0);\n}\n")


class Driver:
    """Transform feedback on one moderngl context (a standalone EGL one unless given)."""

    def __init__(self, ctx=None, make_current=None):
        """make_current: called before each run (a context shared with other users, such as
        the test suite's, which its fixtures release between tests)."""
        import moderngl
        self.moderngl = moderngl
        self.ctx = ctx if ctx is not None else moderngl.create_context(standalone=True, backend="egl")
        self.make_current = make_current
        self._progs = {}

    def run(self, text: str, x: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
        """(n, 16) results of the shader ``text`` for inputs x (n, 4 * NIN)."""
        ctx = self.ctx
        if self.make_current is not None:
            self.make_current()
        prog = self._progs.get(text)
        if prog is None:
            prog = self._progs[text] = ctx.program(vertex_shader=text, fragment_shader=_FS,
                                                   varyings=list(OUTPUTS))
        used = [f"x{k}" for k in range(NIN) if prog.get(f"x{k}", None) is not None]
        fbo = ctx.simple_framebuffer((4, 4))
        fbo.use()
        outs = []
        for s in range(0, len(x), chunk):
            part = x[s:s + chunk]
            data = np.ascontiguousarray(np.hstack([part[:, 4 * int(u[1:]):4 * int(u[1:]) + 4] for u in used]))
            vbo = ctx.buffer(data.tobytes())
            out = ctx.buffer(reserve=len(part) * 64)
            vao = ctx.vertex_array(prog, [(vbo, " ".join(["4f"] * len(used)), *used)])
            vao.transform(out, self.moderngl.POINTS, vertices=len(part))
            outs.append(np.frombuffer(out.read(), F32).reshape(len(part), 16).copy())
            for o in (vao, vbo, out):
                o.release()
        fbo.release()
        ctx.detect_framebuffer(0).use()
        return np.concatenate(outs) if outs else np.zeros((0, 16), F32)


_FS_WIDTH = 512             # pixels a row of the fragment sweep's render target


def fragment_shader_text(case: Case) -> str:
    """The case's body in a fragment shader: pixel (x, y) reads its inputs x0..x7 from texels
    (8x + k, y) of an RGBA32F texture (texelFetch: a load, every bit kept) and writes r0..r3
    to four RGBA32F colour attachments."""
    head = ("#version 400 core\nuniform sampler2D u_inputs;\n"
            + "".join(f"layout(location = {k}) out vec4 o{k};\n" for k in range(4)))
    fetch = "ivec2 p_ = ivec2(gl_FragCoord.xy);\n" + "".join(
        f"vec4 x{k} = texelFetch(u_inputs, ivec2({NIN} * p_.x + {k}, p_.y), 0);\n" for k in range(NIN))
    return (head + "void main() {\n" + fetch + "".join(f"vec4 r{k} = vec4(0.0);\n" for k in range(4))
            + case.body + "".join(f"o{k} = r{k};\n" for k in range(4)) + "}\n")


_FS_VS = ("#version 330 core\nin vec2 in_pos;\nvoid main() { gl_Position = vec4(in_pos, 0.0, 1.0); }\n")


class FragmentDriver(Driver):
    """The fragment stage: one pixel per input row on a full-window rectangle, its results
    read from RGBA32F attachments (the fragment path: 2x2 quads, the pixel shader's own
    NIR and LLVM, the colour stores)."""

    def run(self, text: str, x: np.ndarray, chunk: int = 1 << 16) -> np.ndarray:
        ctx = self.ctx
        if self.make_current is not None:
            self.make_current()
        prog = self._progs.get(text)
        if prog is None:
            prog = self._progs[text] = ctx.program(vertex_shader=_FS_VS, fragment_shader=text)
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], F32)
        vbo = ctx.buffer(quad.tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "2f", "in_pos")])
        outs = []
        for s in range(0, len(x), chunk):
            part = x[s:s + chunk]
            n = len(part)
            w = _FS_WIDTH
            h = -(-n // w)
            pad = np.zeros((w * h, 4 * NIN), F32)
            pad[:n] = part
            tex = ctx.texture((NIN * w, h), 4, pad.reshape(h, w * NIN, 4).tobytes(), dtype="f4")
            tex.filter = (self.moderngl.NEAREST, self.moderngl.NEAREST)
            rts = [ctx.texture((w, h), 4, dtype="f4") for _ in range(4)]
            fbo = ctx.framebuffer(color_attachments=rts)
            fbo.use()
            fbo.viewport = (0, 0, w, h)
            tex.use(0)
            if "u_inputs" in prog:
                prog["u_inputs"].value = 0
            vao.render(self.moderngl.TRIANGLE_STRIP)
            cols = [np.frombuffer(fbo.read(components=4, attachment=k, dtype="f4"), F32).reshape(w * h, 4)
                    for k in range(4)]
            outs.append(np.hstack(cols)[:n].copy())
            for o in (fbo, tex, *rts):
                o.release()
        for o in (vao, vbo):
            o.release()
        ctx.detect_framebuffer(0).use()
        return np.concatenate(outs) if outs else np.zeros((0, 16), F32)


def model_stage(text: str):
    from glpipe.gl.shaders import ShaderSource
    from glpipe.reference.glsl.program import Stage
    return Stage(ShaderSource(text, (Path("builtins_sweep.vert"),)), "vertex")


def model_run(text: str, x: np.ndarray, chunk: int = 1 << 17) -> np.ndarray:
    """(n, 16) results of the CPU model of ``text`` for inputs x (n, 4 * NIN)."""
    st = model_stage(text)
    outs = []
    for s in range(0, len(x), chunk):
        part = x[s:s + chunk]
        n = len(part)
        ins = {st.vars[("Input", f"x{k}")]: np.ascontiguousarray(part[:, 4 * k:4 * k + 4].T)
               for k in range(NIN) if ("Input", f"x{k}") in st.vars}
        res, _ = st.run(ins, {}, {}, n)
        cols = [np.broadcast_to(res[st.vars[("Output", r)]], (4, n)) for r in OUTPUTS]
        outs.append(np.ascontiguousarray(np.concatenate(cols).T, F32))
    return np.concatenate(outs) if outs else np.zeros((0, 16), F32)


# ---------------------------------------------------------------------- comparison
def ulps(a, b) -> np.ndarray:
    """Distance in float32 ulps; 0 for two NaNs, 2^32 for a NaN against a number."""
    a, b = np.asarray(a, F32), np.asarray(b, F32)
    na, nb = np.isnan(a), np.isnan(b)
    d = np.abs(_ordered(np.where(na, 0, a)) - _ordered(np.where(nb, 0, b)))
    return np.where(na & nb, 0, np.where(na | nb, np.int64(1) << 32, d))


@dataclass
class Result:
    case: Case
    n: int                 # results compared
    same: int              # bit-identical (NaN = NaN)
    max_ulp: int
    worst: tuple = field(default=())      # (inputs row, driver, model) of the largest ulp

    @property
    def percent(self) -> float:
        return 100.0 * self.same / self.n if self.n else 100.0


def compare(case: Case, x: np.ndarray, got: np.ndarray, model: np.ndarray) -> Result:
    w = case.width
    g, m = got[:, :16], model[:, :16]
    # the components the case fills: r0.. in order, only the first `width` of each vertex that
    # its body writes (the rest are the preset zeros, compared too: they must stay 0)
    u = ulps(g, m)
    both_nan = np.isnan(g) & np.isnan(m)
    same_bits = (np.ascontiguousarray(g).view(np.uint32) == np.ascontiguousarray(m).view(np.uint32)) | both_nan
    k = int(u.argmax()) if u.size else 0
    row, col = divmod(k, 16)
    worst = (np.trim_zeros(x[row], "b").tolist(), col, float(g[row, col]), float(m[row, col])) if u.size else ()
    # count only the components the case computes (the zero padding is compared above)
    filled = np.zeros(16, bool)
    filled[_filled_columns(case)] = True
    return Result(case, int(len(x) * filled.sum()), int(same_bits[:, filled].sum()),
                  int(u.max()) if u.size else 0, worst)


def _filled_columns(case: Case):
    import re
    cols = set()
    for k in range(4):
        for m in re.finditer(rf"\br{k}(\.([xyzw]+))?\s*=", case.body):
            sw = m.group(2)
            cols.update(4 * k + "xyzw".index(s) for s in sw) if sw else cols.update(range(4 * k, 4 * k + 4))
    return sorted(cols)


def sweep(case: Case, n: int, seed: int = 0, driver: Driver | None = None) -> Result:
    """The driver's results (by transform feedback, or from the fragment stage for a
    ``FragmentDriver``) against the CPU model's of the same body. The model runs the vertex
    text for both: its arithmetic does not depend on the stage (no case takes derivatives)."""
    x = inputs(case, n, seed)
    text = shader_text(case)
    driver = driver or Driver()
    gl_text = fragment_shader_text(case) if isinstance(driver, FragmentDriver) else text
    with np.errstate(all="ignore"):
        return compare(case, x, driver.run(gl_text, x), model_run(text, x))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="input vertices per case (32 floats each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument("--stage", choices=("vertex", "fragment"), default="vertex",
                    help="read the driver's floats by transform feedback (vertex) or from RGBA32F "
                         "render targets (fragment)")
    ap.add_argument("names", nargs="*", help="cases (default: all)")
    args = ap.parse_args(argv)
    driver = FragmentDriver() if args.stage == "fragment" else Driver()
    print(f"{driver.ctx.info['GL_RENDERER']}; {args.n} input vectors per case, seed {args.seed}, "
          f"{args.stage} stage")
    from glpipe.reference import driver as arith
    print(f"fused multiply-add: {arith.current().fused} ({arith.current().source})")
    names = args.names or list(CASES)
    if args.markdown:
        print("| function | results | bit-identical % | max ulp |\n|---|---:|---:|---:|")
    else:
        print(f"{'function':22} {'results':>10} {'bit-identical':>14} {'max ulp':>11}  worst (input row, col, driver, model)")
    bad = 0
    for name in names:
        t = time.perf_counter()
        r = sweep(CASES[name], args.n, args.seed, driver)
        bad += r.same != r.n
        if args.markdown:
            print(f"| `{name}` | {r.n:,} | {r.percent:.4f} | {r.max_ulp} |")
        else:
            w = "" if r.same == r.n else f"  col {r.worst[1]}: {r.worst[2]!r} vs {r.worst[3]!r} at {r.worst[0]}"
            print(f"{name:22} {r.n:10d} {r.percent:13.4f}% {r.max_ulp:11d}  ({time.perf_counter() - t:.1f}s){w}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
