"""GLSL built-ins as Mesa 22.3 lowers them for llvmpipe, step by step in float32.

glslang turns a built-in into one GLSL.std.450 instruction (or an operator into one SPIR-V
op); the driver never sees that: Mesa's GLSL front end expands the built-in into GLSL IR
(src/compiler/glsl/builtin_functions.cpp), NIR lowers the rest with llvmpipe's compiler
options (src/gallium/drivers/llvmpipe/lp_screen.c ``gallivm_nir_options``) and gallivm
(src/gallium/auxiliary/gallivm/lp_bld_nir.c, lp_bld_arit.c) emits LLVM IR. Each function
here is the resulting sequence of float32 operations, in the driver's order, each rounded
once and flushed to zero as llvmpipe's DAZ/FTZ does. Measured bit for bit against llvmpipe
by benchmarks/builtins_sweep.py and tests/test_glsl_builtins.py.

Contraction. llvmpipe never fuses a shader's ``a * b + c``: ``lower_ffma32`` (lp_screen.c)
turns every inexact NIR ffma, GLSL's ``fma()`` included, back into fmul + fadd
(nir_opt_algebraic.py ``('~ffma@32', a, b, c) -> ('fadd', ('fmul', a, b), c)``), its options
set no ``fuse_ffma32``, and gallivm emits plain LLVM fmul/fadd with no fast-math flags, which
LLVM's default ``-fp-contract=on`` for a JIT (``AllowFPOpFusion = Standard``) leaves apart.
gallivm's own ``lp_build_fmuladd`` (llvm.fmuladd, fused on an FMA3 CPU:
``reference.driver.current().fused``) is used only outside the shader's arithmetic (plane
evaluation, viewport transform), so nothing here depends on it. What does depend on the
surrounding expression is the order of a sum: a used-once two-term dot or matrix product
added to g is a*b + (c*d + g) on the driver (nir_opt_algebraic_late's DPH reassociation, on
the ffma that lowering builds before lower_ffma32 splits it); execute.py's ``_last_additions``
applies it where glslang's SPIR-V has that addition.

The sources read: Mesa 22.3's lp_screen.c (gallivm_nir_options with lower_fdot, lower_ffma32,
lower_flrp32, lower_fsat, lower_fmod; no fuse_ffma); builtin_functions.cpp as of Mesa
2ce2017 (bminor/mesa-mesa; these built-ins have not changed since 22.3):
``_dot``/``_length``/``_distance``/``_normalize``/``_reflect``/``_refract``/``_faceforward``/
``_step``/``_smoothstep``/``asin_expr``/``_acos``/``_determinant_mat*``/``_inverse_mat*``.
"""
from __future__ import annotations

import numpy as np

from .. import driver

F32 = np.float32


def _ftz(x):
    from .execute import ftz
    return ftz(x)


def _mul(a, b):
    return _ftz(a * b)


def _add(a, b):
    return _ftz(a + b)


def _sub(a, b):
    return _ftz(a - b)


def _div(a, b):
    return _ftz(a / b)


# ---------------------------------------------------------------------- dot and its users
def dot(a, b):
    """fdot lowered (lower_fdot; nir_lower_alu_to_scalar's reduction): the products summed
    from the last component down, x*x' + (y*y' + (z*z' + w*w'))."""
    n = a.shape[0]
    s = _mul(a[n - 1], b[n - 1])
    for k in range(n - 2, -1, -1):
        s = _add(_mul(a[k], b[k]), s)
    return s


def vec_mat(v, m):
    """v * m: one dot per column (GLSL IR's do_mat_op_to_vec)."""
    return np.stack(np.broadcast_arrays(*[dot(v, m[c]) for c in range(m.shape[0])]))


def length(v):
    if v.ndim == 1:
        return np.abs(v)
    return np.sqrt(dot(v, v))


def distance(a, b):
    if a.ndim == 1:
        return np.abs(_sub(a, b))
    return length(_sub(a, b))


def inversesqrt(x):
    """frsq: gallivm lp_build_rsqrt is 1 / sqrt(x) (two correctly rounded steps)."""
    return _div(F32(1), np.sqrt(x))


def normalize(v):
    """builtin_functions.cpp ``_normalize``: x * rsq(dot(x, x)); sign(x) for a float."""
    if v.ndim == 1:
        return sign(v)
    return _mul(v, inversesqrt(dot(v, v)))


def faceforward(n, i, nref):
    """dot(Nref, I) < 0 ? N : -N, where the dot's last step x*x' + rest < 0 reaches the driver
    as x*x' < -rest (nir_opt_algebraic, inexact: ('~flt', ('fadd', a, b), 0.0) ->
    ('flt', a, ('fneg', b))): a sum that FTZ would flush to -0 still counts as negative."""
    if nref.ndim == 1:
        return np.where(_mul(nref, i) < 0, n, -n)
    rest = dot(nref[1:], i[1:])
    return np.where(_mul(nref[0], i[0]) < -rest, n, -n)


def reflect(i, n):
    """builtin_functions.cpp: I - 2 * (dot(N, I) * N), which reaches gallivm as
    I - (2 * dot(N, I)) * N (NIR reassociates the constant; it tells where 2 * (d * N) would
    flush a subnormal d * N to zero)."""
    return _sub(i, _mul(_mul(F32(2), dot(n, i)), n))


def refract(i, n, eta):
    """k = 1 - eta * (eta * (1 - d * d)); k < 0: 0, else eta * I - (eta * d + sqrt(k)) * N."""
    d = dot(n, i)
    k = _sub(F32(1), _mul(eta, _mul(eta, _sub(F32(1), _mul(d, d)))))
    r = _sub(_mul(eta, i), _mul(_add(_mul(eta, d), np.sqrt(k)), n))
    return np.where(k < 0, F32(0), r)


# ---------------------------------------------------------------------- scalar built-ins
def sign(x):
    """fsign: gallivm lp_build_sgn, 0 for NaN."""
    return np.where(x != x, F32(0), np.sign(x)).astype(F32)


def step(edge, x):
    """b2f(x >= edge): 0 where either is NaN."""
    return np.where(x >= edge, F32(1), F32(0))


def fma(a, b, c):
    """GLSL fma() on llvmpipe: an inexact ffma, which lower_ffma32 splits: a * b, then + c."""
    return _add(_mul(a, b), c)


def smoothstep(e0, e1, x):
    """t = clamp((x - e0) / (e1 - e0), 0, 1) (fsat lowered to fmin(fmax(t, 0), 1) with
    gallivm's NaN rule: NaN -> 0); t * (t * (3 - 2 * t))."""
    from .execute import _driver_max, _driver_min
    t = _driver_min(_driver_max(_div(_sub(x, e0), _sub(e1, e0)), F32(0)), F32(1))
    return _mul(t, _mul(t, _sub(F32(3), _mul(F32(2), t))))


_PI_2 = F32(np.pi / 2)
_PI_4_M1 = F32(np.pi / 4) - F32(1)      # (M_PI_4f - 1.0f), computed in float as the C source does


def _asin_expr(x, p0, p1):
    """builtin_functions.cpp asin_expr: sign(x) * (pi/2 - sqrt(1 - |x|) * (pi/2 + |x| *
    ((pi/4 - 1) + |x| * (p0 + |x| * p1))))."""
    a = np.abs(x)
    poly = _add(F32(p0), _mul(a, F32(p1)))
    poly = _add(_PI_4_M1, _mul(a, poly))
    poly = _add(_PI_2, _mul(a, poly))
    return _mul(sign(x), _sub(_PI_2, _mul(np.sqrt(_sub(F32(1), a)), poly)))


def asin(x):
    return _asin_expr(x, 0.086566724, -0.03102955)


def acos(x):
    return _sub(_PI_2, _asin_expr(x, 0.08132463, -0.02363318))


# ---------------------------------------------------------------------- matrices
def _d2(a, b, c, d):
    """a * b - c * d."""
    return _sub(_mul(a, b), _mul(c, d))


def determinant(m, dot4=None):
    """dot4: the dot of the 4x4 case (``constfold.dot_f`` where Mesa folds a constant)."""
    n = m.shape[0]
    if n == 2:
        return _d2(m[0][0], m[1][1], m[1][0], m[0][1])
    if n == 3:
        f1 = _d2(m[1][1], m[2][2], m[1][2], m[2][1])
        f2 = _d2(m[1][0], m[2][2], m[1][2], m[2][0])
        f3 = _d2(m[1][0], m[2][1], m[1][1], m[2][0])
        return _add(_sub(_mul(m[0][0], f1), _mul(m[0][1], f2)), _mul(m[0][2], f3))
    sf = _subfactors(m)
    adj0 = np.stack(np.broadcast_arrays(*_adj4(m, sf, rows=(0,))[0]))
    return (dot4 or dot)(m[0], adj0)


def _subfactors(m):
    e = lambda c, r: m[c][r]        # noqa: E731
    pairs = [((2, 2), (3, 3), (3, 2), (2, 3)), ((2, 1), (3, 3), (3, 1), (2, 3)),
             ((2, 1), (3, 2), (3, 1), (2, 2)), ((2, 0), (3, 3), (3, 0), (2, 3)),
             ((2, 0), (3, 2), (3, 0), (2, 2)), ((2, 0), (3, 1), (3, 0), (2, 1)),
             ((1, 2), (3, 3), (3, 2), (1, 3)), ((1, 1), (3, 3), (3, 1), (1, 3)),
             ((1, 1), (3, 2), (3, 1), (1, 2)), ((1, 0), (3, 3), (3, 0), (1, 3)),
             ((1, 0), (3, 2), (3, 0), (1, 2)), ((1, 1), (3, 3), (3, 1), (1, 3)),
             ((1, 0), (3, 1), (3, 0), (1, 1)), ((1, 2), (2, 3), (2, 2), (1, 3)),
             ((1, 1), (2, 3), (2, 1), (1, 3)), ((1, 1), (2, 2), (2, 1), (1, 2)),
             ((1, 0), (2, 3), (2, 0), (1, 3)), ((1, 0), (2, 2), (2, 0), (1, 2)),
             ((1, 0), (2, 1), (2, 0), (1, 1))]
    return [_d2(e(*a), e(*b), e(*c), e(*d)) for a, b, c, d in pairs]


# adjugate of a mat4, builtin_functions.cpp _inverse_mat4: (column, row) -> (negated, source
# column of m, ((row of m, subfactor) x 3)): adj[c][r] = ±(m[s][i]*SF_a - m[s][j]*SF_b + m[s][k]*SF_c)
_ADJ4 = {
    (0, 0): (False, 1, ((1, 0), (2, 1), (3, 2))), (1, 0): (True, 1, ((0, 0), (2, 3), (3, 4))),
    (2, 0): (False, 1, ((0, 1), (1, 3), (3, 5))), (3, 0): (True, 1, ((0, 2), (1, 4), (2, 5))),
    (0, 1): (True, 0, ((1, 0), (2, 1), (3, 2))), (1, 1): (False, 0, ((0, 0), (2, 3), (3, 4))),
    (2, 1): (True, 0, ((0, 1), (1, 3), (3, 5))), (3, 1): (False, 0, ((0, 2), (1, 4), (2, 5))),
    (0, 2): (False, 0, ((1, 6), (2, 7), (3, 8))), (1, 2): (True, 0, ((0, 6), (2, 9), (3, 10))),
    (2, 2): (False, 0, ((0, 11), (1, 9), (3, 12))), (3, 2): (True, 0, ((0, 8), (1, 10), (2, 12))),
    (0, 3): (True, 0, ((1, 13), (2, 14), (3, 15))), (1, 3): (False, 0, ((0, 13), (2, 16), (3, 17))),
    (2, 3): (True, 0, ((0, 14), (1, 16), (3, 18))), (3, 3): (False, 0, ((0, 15), (1, 17), (2, 18))),
}


def _adj4(m, sf, rows=(0, 1, 2, 3)):
    """adj[c][r] for r in rows, as lists per column."""
    cols = []
    for c in range(4):
        col = []
        for r in rows:
            neg, s, ((i, a), (j, b), (k, d)) = _ADJ4[(c, r)]
            v = _add(_sub(_mul(m[s][i], sf[a]), _mul(m[s][j], sf[b])), _mul(m[s][k], sf[d]))
            col.append(-v if neg else v)
        cols.append(col)
    if rows == (0,):
        # determinant_mat4's adj_0 is the vector (adj[0][0], adj[1][0], adj[2][0], adj[3][0])
        return [[cols[c][0] for c in range(4)]]
    return cols


def inverse(m, dot4=None):
    """dot4: as in ``determinant``, for the 4x4 determinant."""
    n = m.shape[0]
    if n == 2:
        adj = [[m[1][1], -m[0][1]], [-m[1][0], m[0][0]]]
        det = _d2(m[0][0], m[1][1], m[1][0], m[0][1])
    elif n == 3:
        f11 = _d2(m[1][1], m[2][2], m[2][1], m[1][2])
        f10_22 = _d2(m[1][0], m[2][2], m[2][0], m[1][2])
        f10_21 = _d2(m[1][0], m[2][1], m[2][0], m[1][1])
        adj = [[f11, -_d2(m[0][1], m[2][2], m[2][1], m[0][2]), _d2(m[0][1], m[1][2], m[1][1], m[0][2])],
               [-f10_22, _d2(m[0][0], m[2][2], m[2][0], m[0][2]), -_d2(m[0][0], m[1][2], m[1][0], m[0][2])],
               [f10_21, -_d2(m[0][0], m[2][1], m[2][0], m[0][1]), _d2(m[0][0], m[1][1], m[1][0], m[0][1])]]
        det = _add(_sub(_mul(m[0][0], f11), _mul(m[0][1], f10_22)), _mul(m[0][2], f10_21))
    else:
        sf = _subfactors(m)
        adj = _adj4(m, sf)
        # m00*adj00 + (m01*adj10 + (m02*adj20 + m03*adj30))
        det = _mul(m[0][3], adj[3][0])
        for k in (2, 1, 0):
            det = _add(_mul(m[0][k], adj[k][0]), det)
        if dot4 is not None:
            det = dot4(m[0], np.stack(np.broadcast_arrays(*[adj[k][0] for k in range(4)])))
    cols = [np.stack(np.broadcast_arrays(*[_div(v, det) for v in col])) for col in adj]
    return np.stack(np.broadcast_arrays(*cols))


def matrix_over_scalar(m, s):
    """m / s: Mesa divides each component (glslang's SPIR-V says m * (1 / s))."""
    return _div(m, s)


# ---------------------------------------------------------------------- gallivm's approximations
# lp_bld_arit.c builds exp2, log2, pow, sin and cos from polynomials whose multiply-adds are
# lp_build_mad / lp_build_fmuladd, that is llvm.fmuladd: one fused multiply-add (one rounding)
# on a CPU with FMA3, a multiply and an add where llvmpipe runs without it. Which one the
# current driver does is ``reference.driver.current().fused``; these follow it.
def _fused() -> bool:
    return driver.current().fused


def fused_multiply_add(a, b, c, flush=True):
    """a * b + c rounded once to float32 (x86 vfmadd), flushed as FTZ does. The product of
    two float32 values is exact in float64, and the float64 sum rounded to float32 is the
    correctly rounded result except where that sum is exactly halfway between two float32
    values without being exact (double rounding): there the exact error (TwoSum) decides."""
    s = np.multiply(a, b, dtype=np.float64)
    s += c
    r = s.astype(F32)
    mid = (s.view(np.uint64) & np.uint64(0x1FFFFFFF)) == np.uint64(0x10000000)
    if mid.any():
        shape = s.shape
        pm = np.multiply(np.broadcast_to(a, shape)[mid], np.broadcast_to(b, shape)[mid], dtype=np.float64)
        cm = np.broadcast_to(np.asarray(c, np.float64), shape)[mid]
        sm = s[mid]
        bb = sm - pm
        err = (pm - (sm - bb)) + (cm - bb)
        # nudge the halfway sum toward the exact value by one float64 ulp, then round
        nudged = np.where(err == 0, sm, np.nextafter(sm, np.where(err > 0, np.inf, -np.inf)))
        r = np.array(r, copy=True)
        r[mid] = nudged.astype(F32)
    return _ftz(r) if flush else r


def _mad(a, b, c, fused, flush=True):
    if fused:
        return fused_multiply_add(a, b, c, flush)
    return _add(_mul(a, b), c) if flush else (a * b) + c


def _polynomial(x, coeffs, fused):
    """lp_build_polynomial: even and odd coefficients by Horner in x^2, then odd * x + even.
    Used for exp2 (x in [0, 1)) and log2 (x in [0, 1/9)), whose coefficients are all positive
    and at least 0.0018: a subnormal product added to one cannot change the sum, so the
    steps inside skip the flush (only the result is flushed)."""
    x2 = _mul(x, x)
    even = odd = None
    for i in range(len(coeffs) - 1, -1, -1):
        c = F32(coeffs[i])
        if i % 2 == 0:
            even = c if even is None else _mad(x2, even, c, fused, False)
        else:
            odd = c if odd is None else _mad(x2, odd, c, fused, False)
    return _ftz(_mad(odd, x, even, fused, False))


# EXP_POLY_DEGREE 5 and LOG_POLY_DEGREE 4 (lp_bld_arit.c)
_EXP2_POLY = (1.0, 0.693153073200168932794, 0.240153617044375388211, 0.0558263180532956664775,
              0.00898934009049466391101, 0.00187757667519147912699)
_LOG2_POLY = (2.88539009343309178325, 0.961791550404184197881, 0.577440339438736392009,
              0.403343858251329912514, 0.406718052498846252698)


def _cvtt(x):
    """cvttps2dq: truncation to int32, 0x80000000 for NaN and out-of-range values."""
    t = np.trunc(x)
    bad = ~np.isfinite(t) | (t >= 2.0 ** 31) | (t < -(2.0 ** 31))
    return np.where(bad, np.int32(-2 ** 31), np.where(bad, 0, t).astype(np.int32))


def exp2(x):
    """lp_build_exp2: x clamped to [-126.99999, 128] (NaN kept), 2^floor(x) by the exponent
    bits times the degree-5 polynomial of x - floor(x)."""
    fused = _fused()
    x = np.minimum(np.maximum(x, F32(-126.99999)), F32(128.0))      # NaN stays NaN
    ipart = np.floor(x)
    fpart = _sub(x, ipart)
    # 2^ipart by its exponent bits (for a NaN x whatever they are: the product is NaN)
    e = ((ipart.astype(np.int32) + np.int32(127)) << np.int32(23)).view(F32)
    return _mul(e, _polynomial(fpart, _EXP2_POLY, fused))


def log2(x):
    """lp_build_log2_safe: exponent + y * P(y^2), y = (m - 1) / (m + 1) of the mantissa m in
    [1, 2); +inf at +inf, -inf at 0 (a subnormal too: DAZ), NaN below 0 and at NaN."""
    fused = _fused()
    i = np.ascontiguousarray(x, F32).view(np.uint32)
    logexp = (((i & np.uint32(0x7F800000)) >> np.uint32(23)).astype(np.int32) - 127).astype(F32)
    mant = ((i & np.uint32(0x007FFFFF)) | np.uint32(0x3F800000)).view(F32)
    y = _div(_sub(mant, F32(1)), _add(mant, F32(1)))
    res = _mad(y, _polynomial(_mul(y, y), _LOG2_POLY, fused), logexp, fused)
    res = np.where(x >= np.inf, F32(np.inf), res)
    res = np.where(x == 0, F32(-np.inf), res)
    return np.where((x < 0) | (x != x), F32(np.nan), res)


def pow(x, y):
    """lp_build_pow: exp2(log2(x) * y), 0 where x == 0 or x is NaN (22.3's lp_build_cmp
    is an unordered compare; later Mesa made it ordered, lp_build_cmp_ordered)."""
    return np.where((x == 0) | (x != x), F32(0), exp2(_mul(log2(x), y)))


_LOG2E = F32(1.4426950408889634)
_LN2 = F32(0.69314718055994529)


def exp(x):
    """exp(x) = exp2(x * log2(e)) (glsl_to_nir / lp_build_exp)."""
    return exp2(_mul(x, _LOG2E))


def log(x):
    """log(x) = log2(x) * ln(2)."""
    return _mul(log2(x), _LN2)


def _sin_or_cos(a, cos: bool):
    """lp_build_sin_or_cos: cephes' sinf/cosf, the range reduction by 4/pi and three parts of
    pi/4 in multiply-adds, both polynomials computed and one selected, the result clamped to
    [-1, 1], NaN for +-inf and NaN."""
    fused = _fused()
    bits = np.ascontiguousarray(a, F32).view(np.uint32)
    x_abs = (bits & np.uint32(0x7FFFFFFF)).view(F32)
    scale_y = _mul(x_abs, F32(1.27323954473516))
    emm2_add = _cvtt(scale_y).view(np.uint32) + np.uint32(1)
    emm2_and = emm2_add & np.uint32(0xFFFFFFFE)
    y_2 = emm2_and.view(np.int32).astype(F32)
    if cos:
        emm2_2 = emm2_and - np.uint32(2)
        sign_bit = (np.uint32(4) & ~emm2_2) << np.uint32(29)
    else:
        emm2_2 = emm2_and
        sign_bit = (bits ^ (emm2_add << np.uint32(29))) & np.uint32(0x80000000)
    sin_poly = (emm2_2 & np.uint32(2)) == 0
    x_3 = _mad(y_2, F32(-0.78515625), x_abs, fused)
    x_3 = _mad(y_2, F32(-2.4187564849853515625e-4), x_3, fused)
    x_3 = _mad(y_2, F32(-3.77489497744594108e-8), x_3, fused)
    z = _mul(x_3, x_3)
    y = _mad(z, F32(2.443315711809948e-5), F32(-1.388731625493765e-3), fused)
    y = _mad(y, z, F32(4.166664568298827e-2), fused)
    y = _mul(_mul(y, z), z)
    y = _add(_sub(y, _mul(z, F32(0.5))), F32(1))
    y2 = _mad(z, F32(-1.9515295891e-4), F32(8.3321608736e-3), fused)
    y2 = _mad(y2, z, F32(-1.6666654611e-1), fused)
    y2 = _mad(_mul(y2, z), x_3, x_3, fused)
    r = (np.ascontiguousarray(np.where(sin_poly, y2, y), F32).view(np.uint32) ^ sign_bit).view(F32)
    r = np.minimum(np.maximum(r, F32(-1)), F32(1))
    return np.where(np.isfinite(a), r, F32(np.nan))


def sin(x):
    return _sin_or_cos(x, False)


def cos(x):
    return _sin_or_cos(x, True)


def tan(x):
    """builtin_functions.cpp _tan: sin(x) / cos(x)."""
    return _div(sin(x), cos(x))


def sinh(x):
    """0.5 * (e^x - e^-x)."""
    return _mul(F32(0.5), _sub(exp(x), exp(-x)))


def cosh(x):
    return _mul(F32(0.5), _add(exp(x), exp(-x)))


def tanh(x):
    """x clamped to [-10, 10] (GLSL IR min/max: gallivm's NaN rule), then
    (e^t - e^-t) / (e^t + e^-t)."""
    from .execute import _driver_max, _driver_min
    t = _driver_min(_driver_max(x, F32(-10)), F32(10))
    return _div(_sub(exp(t), exp(-t)), _add(exp(t), exp(-t)))


def asinh(x):
    """sign(x) * log(|x| + sqrt(x * x + 1))."""
    return _mul(sign(x), log(_add(np.abs(x), np.sqrt(_add(_mul(x, x), F32(1))))))


def acosh(x):
    """log(x + sqrt(x * x - 1))."""
    return log(_add(x, np.sqrt(_sub(_mul(x, x), F32(1)))))


def atanh(x):
    """0.5 * log((1 + x) / (1 - x))."""
    return _mul(F32(0.5), log(_div(_add(F32(1), x), _sub(F32(1), x))))


# ---------------------------------------------------------------------- atan (NIR's builder)
_ATAN_POLY = (0.9999793128310355, -0.3326756418091246, 0.1938924977115610, -0.1173503194786851,
              0.0536813784310406, -0.0121323213173444)


def atan(y_over_x):
    """nir_builtin_builder.c nir_atan (Mesa 22.x): x = min(|a|, 1) / max(|a|, 1) (gallivm's
    min/max: NaN gives 1), the odd polynomial as six products summed in order, the range
    fixed up by b2f(1 < |a|) * (tmp * -2 + pi/2) + tmp (inexact ffmas, which lower_ffma32
    splits), times sign(a). No NaN pass-through: GL shaders are not ``exact``, so
    atan(NaN) = 0."""
    from .execute import _driver_max, _driver_min
    a = np.abs(y_over_x)
    one = F32(1)
    x = _div(_driver_min(a, one), _driver_max(a, one))
    x2 = _mul(x, x)
    powers = [x]
    for _ in range(4):
        powers.append(_mul(powers[-1], x2))          # x, x^3, x^5, x^7, x^9
    terms = [_mul(p, F32(c)) for p, c in zip(powers, _ATAN_POLY)]
    # x^11 * c5 with x^11 = x^9 * x^2 used once: nir_opt_algebraic's "propagate constants up
    # multiplication chains", ('~fmul', ('fmul(is_used_once)', a, b), '#c') -> (a * c) * b,
    # makes it (x^9 * c5) * x^2
    terms.append(_mul(_mul(powers[4], F32(_ATAN_POLY[5])), x2))
    tmp = terms[0]
    for t in terms[1:]:
        tmp = _add(tmp, t)
    fix = _add(_mul(tmp, F32(-2)), _PI_2)
    tmp = _add(_mul((one < a).astype(F32), fix), tmp)
    return _mul(tmp, sign(y_over_x))


def atan2(y, x):
    """nir_atan2 (Mesa 22.x): the left half-plane rotated by pi/2, |t| >= 1e18 scaled by 1/4,
    s / t as s * scale * (1 / (t * scale)), tan = 1 where |x| == |y|, then
    b2f(flip) * pi/2 + atan(tan), negated where min(y, 1 / (t * scale)) < 0."""
    from .execute import _driver_min
    ax = np.abs(x)
    flip = F32(0) >= x
    s = np.where(flip, ax, y)
    t = np.where(flip, y, ax)
    scale = np.where(np.abs(t) >= F32(1e18), F32(0.25), F32(1))
    rcp = _div(F32(1), _mul(t, scale))
    s_over_t = _mul(_mul(s, scale), rcp)
    tan = np.where(ax == np.abs(y), F32(1), np.abs(s_over_t))
    arc = _add(_mul(flip.astype(F32), _PI_2), atan(tan))
    return np.where(_driver_min(y, rcp) < 0, -arc, arc)
