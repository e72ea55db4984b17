"""Constant expressions as Mesa folds them, not as glslang does.

glslang folds a constant expression in double and rounds it to float32 once, at the end, and
keeps a float literal in double until then: ``float(743) * 1.3`` is 965.900024. Mesa's GLSL
front end reads the literal with strtof (``_mesa_strtof``, glsl_lexer.ll), so 1.3 is float32
1.29999995 from the start, and folds every operation in float32 (ir_constant_expression.cpp,
the C expressions of ir_expression_operation.py; NIR's nir_opt_constant_folding afterwards,
nir_opcodes.py), each rounded once: 965.899963. The built-ins are folded with the C library's
float functions (cosf, expf, powf, ... of glibc), not with gallivm's polynomials that compute
the same built-in at run time.

So the CPU model hides the literals from glslang: ``opaque_literals`` rewrites every float
literal of the preprocessed text into a specialization constant (``layout(constant_id = k)
const float _glp_ck = <the float32 value, exactly>;``), which glslang and spirv-opt cannot
fold: the module keeps each operation, and the executor (``execute.Machine``) computes it in
float32, the way Mesa folds it where all its operands are constants (``FOLDS``: the built-ins
with glibc's float functions through ctypes; NumPy's float32 kernels are not glibc's) and the
way gallivm computes it elsewhere. A ``const`` declaration whose initializer then holds such
a constant loses its ``const`` (glslang would refuse the non-constant initializer); the value
is the same. Literals are left as they are where GLSL wants a constant expression glslang
must see: a uniform's initializer and inside ``[...]`` (array sizes; a constant index).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import re
import subprocess

import numpy as np

F32 = np.float32

# tokens of the preprocessed text (glslang -E: no comments, macros expanded, #if resolved)
_TOKEN = re.compile(r"""
    (?P<float>(?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?[fF]?(?![\w.])|\d+[eE][+-]?\d+[fF]?(?![\w.]))
  | (?P<number>\d[\w.]*)
  | (?P<name>[A-Za-z_]\w*)
  | (?P<punct>[^\s\w])
""", re.VERBOSE)

PREFIX = "_glp_c"
MAX_CONSTANTS = 2048        # glslang's constant_id range (TQualifier::layoutSpecConstantIdEnd)

_libc = ctypes.CDLL(ctypes.util.find_library("c"))
_libc.strtof.restype = ctypes.c_float
_libc.strtof.argtypes = (ctypes.c_char_p, ctypes.POINTER(ctypes.c_char_p))


def strtof(text: str) -> np.float32:
    """A GLSL float literal as Mesa reads it: glibc's strtof (one rounding from the decimal;
    float(text) then float32 rounds twice)."""
    return F32(_libc.strtof(text.rstrip("fF").encode(), None))


def _preprocess(text: str, stage: str, glslang: str) -> str | None:
    p = subprocess.run([glslang, "-E", "--stdin", "-S", stage], input=text, capture_output=True, text=True)
    if p.returncode != 0:
        return None
    return p.stdout


def opaque_literals(text: str, stage: str, glslang: str) -> str | None:
    """``text`` (glslang's input, ``compile.glslang_text``) preprocessed, its float literals
    made specialization constants and the ``const`` dropped where that requires; None when
    there is nothing to rewrite or the preprocessor refuses the text (glslang's own message
    then comes from the compile of ``text``). The physical lines stay where they were."""
    pre = _preprocess(text, stage, glslang)
    if pre is None:
        return None
    rows = pre.split("\n")
    values: dict = {}           # float32 bits -> constant index
    tainted: set = set()        # names whose initializer holds a rewritten literal
    toks = []                   # (row, start, end, kind, text)
    for r, row in enumerate(rows):
        if row.lstrip().startswith("#"):
            continue
        for m in _TOKEN.finditer(row):
            toks.append([r, m.start(), m.end(), m.lastgroup, m.group()])
    # which float tokens to rewrite: not in a uniform declaration, not inside [...]
    square = 0
    stmt_uniform = False
    replace = {}                # token index -> name
    for i, (r, s, e, kind, t) in enumerate(toks):
        if t == "[":
            square += 1
        elif t == "]":
            square = max(0, square - 1)
        elif t in (";", "{", "}"):
            stmt_uniform = False
        elif kind == "name" and t == "uniform":
            stmt_uniform = True
        elif kind == "float" and not square and not stmt_uniform:
            if t[-2:].lower() == "lf":
                continue
            v = strtof(t)
            if not np.isfinite(v) or (v != 0 and abs(v) < np.finfo(F32).tiny):
                continue        # inf and subnormal literals: left to glslang
            bits = int(np.array([v], F32).view(np.uint32)[0])
            k = values.setdefault(bits, len(values))
            replace[i] = f"{PREFIX}{k}"
    if not replace or len(values) > MAX_CONSTANTS:
        return None
    # `const` declarations whose initializer holds a rewritten literal or a tainted name
    drop = set()
    for i, tok in enumerate(toks):
        if tok[4] != "const" or tok[3] != "name":
            continue
        depth, eq, names, last, hit, j = 0, False, [], None, False, i + 1
        while j < len(toks):
            t = toks[j][4]
            if t in "([{":
                depth += 1
            elif t in ")]}":
                if depth == 0:
                    break               # a parameter: `(const float x)`
                depth -= 1
            elif depth == 0 and t == ";":
                break
            elif depth == 0 and t == "=":
                if not eq and last is not None:
                    names.append(last)
                eq = True
            elif depth == 0 and t == ",":
                if not eq:
                    break               # a parameter list
                eq, last = False, None
            elif toks[j][3] == "name" and depth == 0 and not eq:
                last = t
            if eq and (j in replace or (toks[j][3] == "name" and t in tainted)):
                hit = True
            j += 1
        if j < len(toks) and toks[j][4] == ";" and hit:
            drop.add(i)
            tainted.update(names)
    out_rows = list(rows)
    by_row: dict = {}
    for i, name in replace.items():
        by_row.setdefault(toks[i][0], []).append((toks[i][1], toks[i][2], name))
    for i in drop:
        by_row.setdefault(toks[i][0], []).append((toks[i][1], toks[i][2], ""))
    for r, edits in by_row.items():
        row = out_rows[r]
        for s, e, new in sorted(edits, reverse=True):
            row = row[:s] + new + row[e:]
        out_rows[r] = row
    decls = " ".join(
        f"layout(constant_id = {k}) const float {PREFIX}{k} = "
        f"{float(np.array([bits], np.uint32).view(F32)[0])!r};" for bits, k in values.items())
    # the declarations go before the first line of code, on that line (the numbering stays)
    first = min(by_row)
    for r, row in enumerate(out_rows):
        if row.strip() and not row.lstrip().startswith("#"):
            first = r
            break
    out_rows[first] = decls + " " + out_rows[first]
    return "\n".join(out_rows)


# ---------------------------------------------------------------------- Mesa's folding
_libm = ctypes.CDLL(ctypes.util.find_library("m"))


def _cfloat(name: str, nargs: int = 1):
    """glibc's float function ``name`` (sinf, powf, ...) on float32 arrays, element by element:
    what ir_constant_expression.cpp's C expressions call."""
    f = getattr(_libm, name)
    f.restype = ctypes.c_float
    f.argtypes = (ctypes.c_float,) * nargs

    def apply(*args):
        args = np.broadcast_arrays(*[np.asarray(a, F32) for a in args])
        out = np.empty(args[0].shape, F32)
        for idx in np.ndindex(out.shape):
            out[idx] = f(*[float(a[idx]) for a in args])
        return out
    apply.__name__ = name
    return apply


sinf, cosf, expf, logf, exp2f = (_cfloat(n) for n in ("sinf", "cosf", "expf", "logf", "exp2f"))
log2f, sqrtf, atanf = (_cfloat(n) for n in ("log2f", "sqrtf", "atanf"))
powf, atan2f = _cfloat("powf", 2), _cfloat("atan2f", 2)


def _f(x):
    return np.asarray(x, F32)


def dot_f(a, b):
    """ir_constant_expression.cpp dot_f: products summed from the first component up."""
    if a.ndim == 1:
        return _f(a * b)
    s = _f(a[0] * b[0])
    for k in range(1, a.shape[0]):
        s = _f(s + _f(a[k] * b[k]))
    return s


def rsq_f(x):
    return _f(F32(1) / sqrtf(x))


def length_f(v):
    return np.abs(v) if v.ndim == 1 else sqrtf(dot_f(v, v))


def sign_f(x):
    return np.where(x > 0, F32(1), np.where(x < 0, F32(-1), F32(0))).astype(F32)


def _exp_pair(x, plus: bool):
    a, b = expf(x), expf(-x)
    return _f(F32(0.5) * _f(a + b if plus else a - b))


def tanh_f(x):
    t = np.where(x > F32(-10), x, F32(-10)).astype(F32)
    t = np.where(t < F32(10), t, F32(10)).astype(F32)
    a, b = expf(t), expf(-t)
    return _f(_f(a - b) / _f(a + b))


FOLDS = {
    # GLSL.std.450 name -> Mesa's fold of the built-in with constant operands
    "Sin": sinf, "Cos": cosf, "Tan": lambda x: _f(sinf(x) / cosf(x)),
    "Atan": atanf, "Atan2": atan2f,
    "Exp": expf, "Log": logf, "Exp2": exp2f, "Log2": log2f, "Pow": powf, "Sqrt": sqrtf,
    "InverseSqrt": rsq_f,
    "Sinh": lambda x: _exp_pair(x, False), "Cosh": lambda x: _exp_pair(x, True), "Tanh": tanh_f,
    "Asinh": lambda x: _f(sign_f(x) * logf(_f(np.abs(x) + sqrtf(_f(_f(x * x) + F32(1)))))),
    "Acosh": lambda x: logf(_f(x + sqrtf(_f(_f(x * x) - F32(1))))),
    "Atanh": lambda x: _f(F32(0.5) * logf(_f(_f(F32(1) + x) / _f(F32(1) - x)))),
    "Length": length_f, "Distance": lambda a, b: length_f(_f(a - b)),
    "Normalize": lambda v: sign_f(v) if v.ndim == 1 else _f(v * rsq_f(dot_f(v, v))),
    "FMix": lambda x, y, a: _f(_f(x * _f(F32(1) - a)) + _f(y * a)),
}


def _vec_mat_f(v, m):
    return np.stack(np.broadcast_arrays(*[dot_f(v, m[c]) for c in range(m.shape[0])]))


def _refract_f(i, n, eta):
    d = dot_f(n, i)
    k = _f(F32(1) - _f(eta * _f(eta * _f(F32(1) - _f(d * d)))))
    r = _f(_f(eta * i) - _f(_f(_f(eta * d) + sqrtf(np.maximum(k, F32(0)))) * n))
    return np.where(k < 0, F32(0), r).astype(F32)


def _builtin_folds():
    from . import builtins as bi
    FOLDS.update({
        "Determinant": lambda m: bi.determinant(m, dot4=dot_f),
        "MatrixInverse": lambda m: bi.inverse(m, dot4=dot_f),
        "Reflect": lambda i, n: _f(i - _f(F32(2) * _f(dot_f(n, i) * n))),
        "Refract": _refract_f,
        "FaceForward": lambda n, i, nref: np.where(dot_f(nref, i) < 0, n, -n).astype(F32),
    })


_builtin_folds()
# SPIR-V operations (not GLSL.std.450) whose fold differs from the run-time arithmetic
OP_FOLDS = {"Dot": dot_f, "VectorTimesMatrix": _vec_mat_f}
