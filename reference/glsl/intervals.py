"""Interval execution of SPIR-V: per lane, a set of values that contains every result a
conformant GL driver may compute for the shader, from the precision GLSL 4.50 section 4.7.1
requires of each operation (conformance mode, ``reference.conformance``).

Values. A float is a pair (lo, hi) of float64 bounds stored as one complex128 array (real = lo,
imag = hi) of the shape the exact model (``execute``) gives the float32 value, so every
structural operation of ``execute.Machine`` (access chains, shuffles, composites, stores by
path, per-lane indices) works unchanged and only arithmetic is replaced. float64 rather than
float32 with outward rounding: every float32 operand and product is exact in float64 and each
float64 rounding (2^-53) is covered by a relative margin of 2^-50 added to every bound, which
is simpler and as sound. A bool is a uint8 code, bit 0 "may be true", bit 1 "may be false"
(1 true, 2 false, 3 maybe). An int is exact (int32/uint32, as in ``execute``) while its inputs
are; one derived from a float interval (a conversion, a hull of two outcomes) is an integer
interval in the complex form, supported by + - * negate, & with a non-negative constant, min,
max, comparisons, conversions and select; any other use (an index, a switch, shifts, division)
is refused with the shader's file:line. + - * wrap modulo 2^32 for int and uint (GLSL 4.60
§4.1.3; ``_int_result``: a range that wraps round is the type's whole range); a float out of
the type's range converted to it, or a negative one to uint, is any value of the type.

Undefined results. Per lane the machine records (``undefined``, per kind) where an operation's
result is undefined by the specification: a NaN (``_fix``), normalize of a vector whose length
may be 0 (``_normalize``), an index out of bounds (GLSL 4.60 §5.9; ``_bad_index``). A NaN may go
on as NaN past any later clamp or comparison, so the fragment's colour there is any value
(``reference.conformance_colour``), not the interval the rest of the run would give.

Precision (ulp: of the float32 result, bounded by 2^-23 times its magnitude): + - * and
conversions correctly rounded (0.5 ulp); / 2.5 ulp (the divisor's magnitude outside
[2^-126, 2^126] leaves it undefined: any value); inversesqrt 2 ulp; sqrt from 1/inversesqrt
(2 + 2.5 ulp); exp, exp2 (3 + 2|x|) ulp; log, log2 3 ulp outside [0.5, 2], absolute 2^-21
inside; pow from exp2(y * log2(x)); dot, length, distance, normalize, cross, reflect, mix,
smoothstep, fract, mod, fma from their definitions (a sum of n products: n * 2^-24 of the
sum of the magnitudes, whatever order or fusing the driver uses; normalize and length from the
exact range of x/|x| over the operand box, so a narrow vector does not widen by the dependency
problem); abs, sign, floor, ceil, trunc, round, min, max, clamp, step exact. Subnormal
results may be flushed to zero (2^-149 absolute, zero allowed below 2^-126). Results the
specification leaves undefined (NaN, x/0, log of a non-positive, pow of a negative) are
(-inf, inf): any value. Trigonometric, hyperbolic and matrix built-ins (precision undefined in
GLSL 4.50) are refused; dFdx/dFdy/fwidth are (-inf, inf) (any value), so a shader that
takes derivatives gets full-width colours where they matter.

Control flow. A lane set is ``Lanes`` (may, must). A branch on a maybe condition sends the
lane down both sides as "may"; a store on a may-not-must lane hulls the new value with the old,
OpPhi hulls the values of every edge the lane may have come by, OpSelect on a maybe condition
hulls both operands, a loop runs while any lane may be in it, and a lane is "must" again at a
construct's merge unless it may have left it (break, continue, return, discard) on the way. A
discard on a may lane makes the fragment "may be killed" (``killed.may``), on a must lane
"surely killed" (``killed.must``). Uniform conditions (the stock shaders' light loops) stay
definite.

Textures. Nearest: every texel the coordinate interval (widened by 2^-9 texel, the sub-texel
precision of 8 bits) reaches. Bilinear: the filter at the corners of the box of weights each
cell's part of the coordinate interval allows (the bilinear form's extremes over a box are at
its corners), hulled over the cells reached; the texels are exact.

Per lane the machine also records ``compared``: a comparison on that lane had overlapping
operand intervals (both outcomes allowed), and ``texel``: a lookup reached more than one texel
or filter cell.
"""
from __future__ import annotations

import numpy as np

from glpipe.errors import ShaderError

from . import execute
from .execute import F32, Machine, Unsupported
from .optable import GLSL_STD_450

C = np.complex128
U = 2.0 ** -23                    # ulp of a float32 value, relative to its magnitude (upper bound)
MARGIN = 2.0 ** -50               # float64 rounding of the bounds themselves
SUBNORMAL = 2.0 ** -149           # absolute error of a (possibly flushed) subnormal result
FLUSH = 2.0 ** -126               # below this a driver may flush a result to zero
F32_MAX = float(np.finfo(F32).max)
SUB_TEXEL = 2.0 ** -9             # texels: half a step of 8 sub-texel bits
INT_LIMIT = 2.0 ** 31
# dot(x, x) below this may lose its products below 2^-126 to flushing (up to 4·2^-126, more
# than the rounding bound's 2^-21 of it), down to 0: normalize is then undefined, length may be 0
UNDERFLOW = 2.0 ** -90
EXACT = 2.0 ** 53                 # integers above this are not exact in the float64 bounds

TRUE, FALSE, MAYBE = np.uint8(1), np.uint8(2), np.uint8(3)


# ---------------------------------------------------------------------- representation
def iv(lo, hi=None):
    """A float interval from bounds (or from exact values)."""
    lo = np.asarray(lo, np.float64)
    hi = lo if hi is None else np.asarray(hi, np.float64)
    lo, hi = np.broadcast_arrays(lo, hi)
    out = np.empty(lo.shape, C)          # lo + 1j * hi would make inf * 0j NaN
    out.real, out.imag = lo, hi
    return out


def lo_hi(v):
    v = np.asarray(v)
    if v.dtype == C:
        return v.real, v.imag
    v = v.astype(np.float64)
    return v, v


# The running machines' records of undefined results (``IntervalMachine._exec`` opens one per
# instruction): (kind, mask of the value's elements) appended by the operations below.
_SINKS: list = []
NAN, ZERO_NORMALIZE, BAD_INDEX = "nan", "normalize", "index"


def _undefined(mask, kind=NAN):
    """Record that the elements ``mask`` of an operation's result are undefined by the
    specification (``kind``: what made them so), for the machine running it."""
    if _SINKS:
        _SINKS[-1].append((kind, np.asarray(mask, bool)))


def _fix(lo, hi):
    """NaN anywhere: undefined, any value (and recorded: a NaN may go on as NaN, which no
    later clamp or comparison bounds, so the lane's results are then any value)."""
    bad = np.isnan(lo) | np.isnan(hi)
    if bad.any():
        _undefined(bad)
        lo = np.where(bad, -np.inf, lo)
        hi = np.where(bad, np.inf, hi)
    return iv(lo, hi)


def rounded(lo, hi, rel):
    """[lo, hi] (the exact results' range) widened to every float32 result within ``rel``
    (relative) of one of them, a flushed or rounded subnormal included. Relative errors keep
    the sign, so a bound that is >= 0 stays >= 0."""
    e = rel + MARGIN
    with np.errstate(invalid="ignore", over="ignore"):
        l2 = lo - np.maximum(np.abs(lo) * e, SUBNORMAL)
        h2 = hi + np.maximum(np.abs(hi) * e, SUBNORMAL)
        l2 = np.where(lo >= 0, np.maximum(l2, 0.0), l2)
        h2 = np.where(hi <= 0, np.minimum(h2, 0.0), h2)
        l2 = np.where((lo > 0) & (lo < FLUSH), 0.0, l2)
        h2 = np.where((hi < 0) & (hi > -FLUSH), 0.0, h2)
        # past the largest float32: infinity, or the largest float32
        h2 = np.where(h2 > F32_MAX, np.inf, h2)
        l2 = np.where(l2 < -F32_MAX, -np.inf, l2)
        l2 = np.where(l2 > F32_MAX, F32_MAX, l2)
        h2 = np.where(h2 < -F32_MAX, -F32_MAX, h2)
    return _fix(l2, h2)


def widen_abs(lo, hi, err):
    return _fix(lo - err, hi + err)


def code(b):
    """bool array -> code."""
    return np.where(np.asarray(b, bool), TRUE, FALSE).astype(np.uint8)


def _code_of(may_true, may_false):
    return (np.asarray(may_true, np.uint8) | (np.asarray(may_false, np.uint8) << 1)).astype(np.uint8)


def may_true(c):
    return (np.asarray(c) & 1) > 0


def may_false(c):
    return (np.asarray(c) & 2) > 0


def _is_iv(v):
    return isinstance(v, np.ndarray) and v.dtype == C


def _is_code(v):
    return isinstance(v, np.ndarray) and v.dtype == np.uint8


def to_model(v):
    """An exact value of ``execute``'s layout -> this model's (float32 -> interval, bool -> code)."""
    if isinstance(v, list):
        return [to_model(x) for x in v]
    if isinstance(v, np.ndarray):
        if v.dtype == F32 or v.dtype == np.float64:
            return iv(v)
        if v.dtype == bool:
            return code(v)
    return v


def _hull_iv(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return iv(np.minimum(al, bl), np.maximum(ah, bh))


def blend(both, a_only, a, b):
    """Per lane: the hull of a and b where ``both``, a where ``a_only``, b elsewhere."""
    if isinstance(a, list):
        return [blend(both, a_only, x, y) for x, y in zip(a, b)]
    if a is None or b is None or not isinstance(a, np.ndarray):
        return a if b is None else b if a is None else a
    if _is_iv(a) or _is_iv(b):
        return np.where(both, _hull_iv(a, b), np.where(a_only, iv(*lo_hi(a)), iv(*lo_hi(b))))
    if _is_code(a):
        return np.where(both, a | b, np.where(a_only, a, b)).astype(np.uint8)
    differ = np.broadcast_to(both, np.broadcast_shapes(np.shape(both), a.shape, b.shape)) & (a != b)
    if differ.any():
        return np.where(both, _hull_iv(a, b), np.where(a_only, iv(a), iv(b)))
    return np.where(both | a_only, a, b)


class Lanes:
    """A lane set of the interval model: ``may`` (the lane possibly runs here) and ``must``
    (surely), must within may. Combines with bool arrays (exact lane sets) and other Lanes."""

    __array_ufunc__ = None          # NumPy defers its operators to ours

    def __init__(self, may, must):
        self.may = np.asarray(may, bool)
        self.must = np.asarray(must, bool) & self.may

    @staticmethod
    def of(x):
        return x if isinstance(x, Lanes) else Lanes(x, x)

    def __or__(self, other):
        o = Lanes.of(other)
        return Lanes(self.may | o.may, self.must | o.must)

    __ror__ = __or__

    def __and__(self, other):
        o = Lanes.of(other)
        return Lanes(self.may & o.may, self.must & o.must)

    __rand__ = __and__

    def __invert__(self):
        return Lanes(~self.must, ~self.may)

    def any(self):
        return bool(self.may.any())

    def all(self):
        return bool(self.must.all())

    def copy(self):
        return Lanes(self.may.copy(), self.must.copy())

    def where(self, new, old):
        return blend(self.may & ~self.must, self.must, new, old)


# ---------------------------------------------------------------------- float arithmetic
def _add(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return rounded(al + bl, ah + bh, 0.5 * U)


def _sub(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return rounded(al - bh, ah - bl, 0.5 * U)


def _products(al, ah, bl, bh):
    with np.errstate(invalid="ignore"):
        p = np.stack(np.broadcast_arrays(al * bl, al * bh, ah * bl, ah * bh))
    bad = np.isnan(p).any(axis=0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)


def _square(al, ah):
    """x*x over [al, ah] (one operand: no dependency widening)."""
    a2, b2 = al * al, ah * ah
    straddle = (al < 0) & (ah > 0)
    lo = np.where(straddle, 0.0, np.minimum(a2, b2))
    return lo, np.maximum(a2, b2)


def _mul(a, b, same=False):
    al, ah = lo_hi(a)
    if same:
        return rounded(*_square(al, ah), 0.5 * U)
    bl, bh = lo_hi(b)
    return rounded(*_products(al, ah, bl, bh), 0.5 * U)


def _recip_range(bl, bh):
    """1/b over [bl, bh]; NaN where b may be 0 or its magnitude leaves / undefined."""
    with np.errstate(divide="ignore", invalid="ignore"):
        mag_lo = np.where((bl <= 0) & (bh >= 0), 0.0, np.minimum(np.abs(bl), np.abs(bh)))
        mag_hi = np.maximum(np.abs(bl), np.abs(bh))
        ok = (mag_lo >= 2.0 ** -126) & (mag_hi <= 2.0 ** 126)
        rl, rh = 1.0 / bh, 1.0 / bl
    return np.where(ok, rl, np.nan), np.where(ok, rh, np.nan)


def _div(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    rl, rh = _recip_range(bl, bh)
    lo, hi = _products(al, ah, rl, rh)
    return rounded(lo, hi, 2.5 * U)


def _neg(a):
    al, ah = lo_hi(a)
    return iv(-ah, -al)


def _sum_of_products(terms):
    """terms: [(lo, hi)] exact product ranges -> the sum's float32 results under any order or
    fusing: n * 2^-24 of the sum of the magnitudes (a backward-error bound of the n - 1 additions
    and n products), plus a flushed subnormal per operation."""
    lo = sum(t[0] for t in terms)
    hi = sum(t[1] for t in terms)
    mag = sum(np.maximum(np.abs(t[0]), np.abs(t[1])) for t in terms)
    n = len(terms)
    err = n * 0.5 * U * mag * (1 + n * U) + 2 * n * FLUSH
    with np.errstate(invalid="ignore"):
        out = _fix(lo - err - np.abs(lo) * MARGIN, hi + err + np.abs(hi) * MARGIN)
    return out


def _dot(a, b, same=False):
    terms = []
    for k in range(a.shape[0]):
        al, ah = lo_hi(a[k])
        if same:
            terms.append(_square(al, ah))
        else:
            terms.append(_products(al, ah, *lo_hi(b[k])))
    return _sum_of_products(terms)


def _mat_vec(m, v):
    rows = m.shape[1]
    out = []
    for r in range(rows):
        terms = [_products(*lo_hi(m[c][r]), *lo_hi(v[c])) for c in range(m.shape[0])]
        out.append(_sum_of_products(terms))
    return np.stack(np.broadcast_arrays(*out))


def _vec_mat(v, m):
    return np.stack(np.broadcast_arrays(*[_dot(v, m[c]) for c in range(m.shape[0])]))


def _mat_mat(a, b):
    return np.stack(np.broadcast_arrays(*[_mat_vec(a, b[c]) for c in range(b.shape[0])]))


def _outer(a, b):
    return np.stack(np.broadcast_arrays(*[_mul(a, b[c]) for c in range(b.shape[0])]))


def _floor(x):
    lo, hi = lo_hi(x)
    return _fix(np.floor(lo), np.floor(hi))


def _fract(x):
    lo, hi = lo_hi(x)
    fl, fh = np.floor(lo), np.floor(hi)
    one = fl == fh
    inside = rounded(lo - fl, hi - fh, 0.5 * U)
    # across an integer every value of [0, 1] is reached (fract of a tiny negative is 1.0)
    return np.where(one, inside, iv(np.zeros_like(lo), np.ones_like(hi)))


def _fmod(x, y):
    return _sub(x, _mul(y, _floor(_div(x, y))))


def _abs(x):
    lo, hi = lo_hi(x)
    a, b = np.abs(lo), np.abs(hi)
    straddle = (lo < 0) & (hi > 0)
    return iv(np.where(straddle, 0.0, np.minimum(a, b)), np.maximum(a, b))


def _min(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return iv(np.minimum(al, bl), np.minimum(ah, bh))


def _max(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return iv(np.maximum(al, bl), np.maximum(ah, bh))


def _clamp(x, a, b):
    return _min(_max(x, a), b)


def _monotone(f, x, rel=0.0, increasing=True):
    lo, hi = lo_hi(x)
    with np.errstate(all="ignore"):
        a, b = f(lo), f(hi)
    if not increasing:
        a, b = b, a
    return rounded(a, b, rel) if rel else _fix(a, b)


def _sqrt(x):
    lo, hi = lo_hi(x)
    with np.errstate(invalid="ignore"):
        out = rounded(np.sqrt(lo), np.sqrt(hi), 4.5 * U + 5 * U * U)
    return out                      # sqrt of a negative bound is NaN: any value


def _inversesqrt(x):
    lo, hi = lo_hi(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        a, b = 1.0 / np.sqrt(hi), 1.0 / np.sqrt(lo)
    b = np.where(lo <= 0, np.nan, b)
    return rounded(a, b, 2 * U)


def _exp_like(base_fn, x):
    lo, hi = lo_hi(x)
    with np.errstate(over="ignore", invalid="ignore"):
        a, b = base_fn(lo), base_fn(hi)
    mag = np.maximum(np.abs(lo), np.abs(hi))
    return rounded(a, b, (3 + 2 * np.minimum(mag, 1e30)) * U)


def _log_like(fn, x):
    lo, hi = lo_hi(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = fn(lo), fn(hi)
    a = np.where(lo <= 0, np.nan, a)
    scale = np.log2(np.e) if fn is np.log else 1.0
    # 3 ulp outside [0.5, 2]; absolute 2^-21 (in log2 units) inside
    with np.errstate(invalid="ignore"):
        err = np.maximum(2.0 ** -21 / scale, 3 * U * np.maximum(np.abs(a), np.abs(b)))
    return widen_abs(a, b, err + MARGIN * np.maximum(np.abs(a), np.abs(b)))


def _pow(x, y):
    xl, _ = lo_hi(x)
    z = _mul(y, _log_like(np.log2, x))
    out = _exp_like(np.exp2, z)
    lo, hi = lo_hi(out)
    bad = xl < 0                    # pow of a negative: undefined (GLSL 4.60 §8.2)
    if np.any(bad):
        _undefined(np.broadcast_to(bad, lo.shape))
    return np.where(bad, iv(np.full_like(lo, -np.inf), np.full_like(hi, np.inf)), out)


def _lengths_sq(v):
    """Exact range of sum x_k^2 over the box, and per component the range of sum over the others."""
    sq = [_square(*lo_hi(v[k])) for k in range(v.shape[0])]
    s_lo = sum(s[0] for s in sq)
    s_hi = sum(s[1] for s in sq)
    return sq, s_lo, s_hi


def _length(v):
    if v.ndim == 1:
        return _abs(v)
    n = v.shape[0]
    _, s_lo, s_hi = _lengths_sq(v)
    # dot (n products, n - 1 sums) then sqrt: relative (n/2 + 4.5) ulp and a margin; where the
    # dot may underflow (products below 2^-126 flushed, or the sum), the length may be 0
    lo = np.where(s_lo < UNDERFLOW, 0.0, np.sqrt(s_lo))
    return rounded(lo, np.sqrt(s_hi), (n + 5) * U)


def _normalize(v):
    if v.ndim == 1:
        return _div(v, _abs(v))
    n = v.shape[0]
    sq, s_lo, s_hi = _lengths_sq(v)
    out = []
    for k in range(n):
        xl, xh = lo_hi(v[k])
        o_lo, o_hi = s_lo - sq[k][0], s_hi - sq[k][1]       # the other components' squares
        with np.errstate(divide="ignore", invalid="ignore"):
            # x/sqrt(x^2 + S) rises with x, falls with S where x > 0, rises where x < 0
            hi = xh / np.sqrt(xh * xh + np.where(xh >= 0, o_lo, o_hi))
            lo = xl / np.sqrt(xl * xl + np.where(xl >= 0, o_hi, o_lo))
        # normalize(x) = x / length(x) is undefined where the length may be 0: the box holds
        # the zero vector, or dot(x, x) may underflow to 0 in float32 (products below 2^-126
        # flushed, GLSL 4.60 §4.7.1 allows flushing denormals: ``UNDERFLOW``), or overflow to
        # inf (x·inversesqrt(inf) = 0, off the exact range): any value
        zero = ~(s_lo >= UNDERFLOW) | ~(s_hi < F32_MAX)
        if zero.any():
            _undefined(np.broadcast_to(zero, np.broadcast(lo, zero).shape), ZERO_NORMALIZE)
        lo = np.where(zero, np.nan, lo)
        # dot, sqrt (from inversesqrt and a division) and the division: (n/2 + 7) ulp
        out.append(rounded(lo, hi, (n + 8) * U))
    return np.stack(np.broadcast_arrays(*out))


def _cross(a, b):
    return np.stack(np.broadcast_arrays(_sub(_mul(a[1], b[2]), _mul(a[2], b[1])),
                                        _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
                                        _sub(_mul(a[0], b[1]), _mul(a[1], b[0]))))


def _mix(x, y, a):
    """x*(1 - a) + y*a (the definition): the intersection of two enclosures of that real value,
    widened by the roundings of either form (x + (y - x)*a, as drivers lerp, included)."""
    one = iv(np.ones(1))
    xl, xh = lo_hi(x)
    yl, yh = lo_hi(y)
    r1 = _exact_sum(_products(xl, xh, *lo_hi(_exact_sub(one, a))), _products(yl, yh, *lo_hi(a)))
    r2 = _exact_sum((xl, xh), _products(*lo_hi(_exact_sub(y, x)), *lo_hi(a)))
    lo = np.maximum(r1[0], r2[0])
    hi = np.minimum(r1[1], r2[1])
    al, ah = lo_hi(a)
    amag = np.maximum(1.0, np.maximum(np.maximum(np.abs(al), np.abs(ah)), np.abs(1 - al)))
    amag = np.maximum(amag, np.abs(1 - ah))
    mag = (np.maximum(np.abs(xl), np.abs(xh)) + np.maximum(np.abs(yl), np.abs(yh))) * amag
    return widen_abs(lo, hi, 4 * U * mag + 4 * FLUSH + MARGIN * np.maximum(np.abs(lo), np.abs(hi)))


def _exact_sub(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return iv(al - bh, ah - bl)


def _exact_sum(p, q):
    return p[0] + q[0], p[1] + q[1]


def _smoothstep(e0, e1, x):
    t = _clamp(_div(_sub(x, e0), _sub(e1, e0)), iv(np.zeros(1)), iv(np.ones(1)))
    tl, th = lo_hi(t)
    # t*t*(3 - 2t) rises on [0, 1]: its range is that of the ends, then four roundings
    f = lambda u: u * u * (3 - 2 * u)       # noqa: E731
    return rounded(f(tl), f(th), 3 * U)


def _fma(a, b, c):
    return _add(_mul(a, b), c)


def _reflect(i, n):
    d = _dot(n, i)
    two_d = _mul(iv(np.full(1, 2.0)), d)
    return _sub(i, np.stack(np.broadcast_arrays(*[_mul(two_d, n[k]) for k in range(n.shape[0])])))


# ---------------------------------------------------------------------- comparisons
def _lt(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return _code_of(~(al >= bh), ~(ah < bl))


def _le(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    return _code_of(~(al > bh), ~(ah <= bl))


def _eq(a, b):
    al, ah = lo_hi(a)
    bl, bh = lo_hi(b)
    surely = (al == ah) & (bl == bh) & (al == bl)
    overlap = ~((ah < bl) | (bh < al))
    return _code_of(overlap, ~surely)


def _not(c):
    c = np.asarray(c, np.uint8)
    return (((c & 1) << 1) | ((c & 2) >> 1)).astype(np.uint8)


def _and(a, b):
    return _code_of(may_true(a) & may_true(b), may_false(a) | may_false(b))


def _or(a, b):
    return _code_of(may_true(a) | may_true(b), may_false(a) & may_false(b))


def _lequal(a, b):
    ta, fa, tb, fb = may_true(a), may_false(a), may_true(b), may_false(b)
    return _code_of((ta & tb) | (fa & fb), (ta & fb) | (fa & tb))


def _any(v):
    return _code_of(may_true(v).any(axis=0), may_false(v).all(axis=0))


def _all(v):
    return _code_of(may_true(v).all(axis=0), may_false(v).any(axis=0))


def _select(c, a, b):
    """OpSelect: a where c is true, b where false, their hull where it may be either."""
    c = np.asarray(c)
    return blend(c == MAYBE, c == TRUE, a, b)


def _isnan(x):
    lo, hi = lo_hi(x)
    wide = np.isneginf(lo) & np.isposinf(hi)
    return _code_of(wide, np.ones_like(wide))


def _isinf(x):
    lo, hi = lo_hi(x)
    may = np.isinf(lo) | np.isinf(hi)
    sure = may & (lo == hi)
    return _code_of(may, ~sure)


_COMPARE = {
    "FOrdLessThan": lambda a, b: _lt(a, b), "FUnordLessThan": lambda a, b: _lt(a, b),
    "FOrdGreaterThan": lambda a, b: _lt(b, a), "FUnordGreaterThan": lambda a, b: _lt(b, a),
    "FOrdLessThanEqual": lambda a, b: _le(a, b), "FUnordLessThanEqual": lambda a, b: _le(a, b),
    "FOrdGreaterThanEqual": lambda a, b: _le(b, a), "FUnordGreaterThanEqual": lambda a, b: _le(b, a),
    "FOrdEqual": _eq, "FUnordEqual": _eq,
    "FOrdNotEqual": lambda a, b: _not(_eq(a, b)), "FUnordNotEqual": lambda a, b: _not(_eq(a, b)),
}
_INT_COMPARE = {
    "SLessThan": "FOrdLessThan", "ULessThan": "FOrdLessThan", "SGreaterThan": "FOrdGreaterThan",
    "UGreaterThan": "FOrdGreaterThan", "SLessThanEqual": "FOrdLessThanEqual",
    "ULessThanEqual": "FOrdLessThanEqual", "SGreaterThanEqual": "FOrdGreaterThanEqual",
    "UGreaterThanEqual": "FOrdGreaterThanEqual", "IEqual": "FOrdEqual", "INotEqual": "FOrdNotEqual",
}

_FLOAT_OPS = {
    "FAdd": _add, "FSub": _sub, "FDiv": _div, "FNegate": _neg, "FMod": _fmod,
    "VectorTimesScalar": _mul, "MatrixTimesScalar": _mul, "MatrixTimesVector": _mat_vec,
    "VectorTimesMatrix": _vec_mat, "MatrixTimesMatrix": _mat_mat, "OuterProduct": _outer,
    "IsNan": _isnan, "IsInf": _isinf,
}
_BOOL_OPS = {"LogicalEqual": _lequal, "LogicalNotEqual": lambda a, b: _not(_lequal(a, b)),
             "LogicalOr": _or, "LogicalAnd": _and, "LogicalNot": _not, "Any": _any, "All": _all}

def _wide_like(x):
    lo, _ = lo_hi(x)
    return iv(np.full_like(lo, -np.inf), np.full_like(lo, np.inf))


_EXT = {
    "FAbs": _abs, "FSign": lambda x: _monotone(np.sign, x), "Floor": _floor,
    "Ceil": lambda x: _monotone(np.ceil, x), "Trunc": lambda x: _monotone(np.trunc, x),
    # halfway cases are the driver's choice: either neighbour
    "Round": lambda x: _fix(np.ceil(lo_hi(x)[0] - 0.5), np.floor(lo_hi(x)[1] + 0.5)),
    "RoundEven": lambda x: _fix(np.ceil(lo_hi(x)[0] - 0.5), np.floor(lo_hi(x)[1] + 0.5)),
    "Fract": _fract,
    "Radians": lambda x: _mul(x, iv(np.full(1, float(F32(np.pi / 180))))),
    "Degrees": lambda x: _mul(x, iv(np.full(1, float(F32(180 / np.pi))))),
    "Pow": _pow, "Exp": lambda x: _exp_like(np.exp, x), "Exp2": lambda x: _exp_like(np.exp2, x),
    "Log": lambda x: _log_like(np.log, x), "Log2": lambda x: _log_like(np.log2, x),
    "Sqrt": _sqrt, "InverseSqrt": _inversesqrt,
    "FMin": _min, "NMin": _min, "FMax": _max, "NMax": _max, "FClamp": _clamp, "NClamp": _clamp,
    "FMix": _mix, "SmoothStep": _smoothstep, "Fma": _fma,
    "Length": _length, "Distance": lambda a, b: _length(_sub(a, b)), "Cross": _cross,
    "Normalize": _normalize, "Reflect": _reflect,
}
_EXT_INT = {"SAbs", "SSign", "UMin", "SMin", "UMax", "SMax", "UClamp", "SClamp"}


# ---------------------------------------------------------------------- textures
def sample(sampler, coords):
    """texture(unit, coords) over the coordinate intervals -> ((4, L) interval, (L,) bool: the
    lookup reached more than one texel or filter cell)."""
    if sampler is None:
        n = coords.shape[-1]
        return to_model(np.stack([np.zeros(n, F32)] * 3 + [np.ones(n, F32)])), np.zeros(n, bool)
    tex = sampler.tex
    img = np.asarray(tex.image, np.float64)
    h, w = img.shape[:2]
    ul, uh = lo_hi(coords[0])
    vl, vh = lo_hi(coords[1])
    ul, uh, vl, vh = np.broadcast_arrays(ul, uh, vl, vh)
    finite = np.isfinite(ul) & np.isfinite(uh) & np.isfinite(vl) & np.isfinite(vh)
    safe = lambda a: np.where(finite, a, 0.0)     # noqa: E731
    ul, uh, vl, vh = safe(ul), safe(uh), safe(vl), safe(vh)
    wrap = sampler.wrap
    nearest = tex.single_filter == "nearest"        # (glsl.program.Sampler refuses the others)
    off = 0.0 if nearest else 0.5
    # texel-space ranges, widened by the sub-texel precision and the float32 scaling u*size
    xs = (ul * w - off - SUB_TEXEL - np.abs(ul * w) * U, uh * w - off + SUB_TEXEL + np.abs(uh * w) * U)
    ys = (vl * h - off - SUB_TEXEL - np.abs(vl * h) * U, vh * h - off + SUB_TEXEL + np.abs(vh * h) * U)
    x0, x1 = np.floor(xs[0]), np.floor(xs[1])
    y0, y1 = np.floor(ys[0]), np.floor(ys[1])
    spanx = (x1 - x0).astype(np.int64)
    spany = (y1 - y0).astype(np.int64)
    many = ~finite | (spanx > 3) | (spany > 3)
    kx, ky = int(min(spanx.max(initial=0), 3)) + 1, int(min(spany.max(initial=0), 3)) + 1

    def index(i, n):
        i = i.astype(np.int64)
        return np.mod(i, n) if wrap == "repeat" else np.clip(i, 0, n - 1)

    lo = np.full((len(ul), 4), np.inf)
    hi = np.full((len(ul), 4), -np.inf)
    for dy in range(ky):
        for dx in range(kx):
            cx, cy = x0 + dx, y0 + dy
            valid = (cx <= x1) & (cy <= y1)
            if not valid.any():
                continue
            if nearest:
                t = img[index(cy, h), index(cx, w)]
                lo = np.where(valid[:, None], np.minimum(lo, t), lo)
                hi = np.where(valid[:, None], np.maximum(hi, t), hi)
                continue
            a0, b0 = index(cx, w), index(cx + 1, w)
            c0, d0 = index(cy, h), index(cy + 1, h)
            t00, t10, t01, t11 = img[c0, a0], img[c0, b0], img[d0, a0], img[d0, b0]
            ax = (np.clip(xs[0] - cx, 0, 1), np.clip(xs[1] - cx, 0, 1))
            ay = (np.clip(ys[0] - cy, 0, 1), np.clip(ys[1] - cy, 0, 1))
            for wx in ax:
                for wy in ay:
                    f = ((t00 * (1 - wx)[:, None] + t10 * wx[:, None]) * (1 - wy)[:, None]
                         + (t01 * (1 - wx)[:, None] + t11 * wx[:, None]) * wy[:, None])
                    lo = np.where(valid[:, None], np.minimum(lo, f), lo)
                    hi = np.where(valid[:, None], np.maximum(hi, f), hi)
    if many.any():
        lo[many] = img.reshape(-1, img.shape[2]).min(axis=0)
        hi[many] = img.reshape(-1, img.shape[2]).max(axis=0)
    # the filter's arithmetic: a few float32 roundings of values in [0, 1]
    out = widen_abs(lo, hi, 4 * U)
    multi = (spanx > 0) | (spany > 0) | many
    return np.ascontiguousarray(out.T), multi


# ---------------------------------------------------------------------- the machine
class IntervalMachine(Machine):
    """``execute.Machine`` over intervals (see the module): the same CFG walk, its lane sets
    ``Lanes``, its arithmetic the precision GLSL requires. After ``run``: ``outputs``,
    ``killed`` (Lanes: may / must have discarded), ``compared`` and ``texel`` ((N,) bool)."""

    def __init__(self, module, lines, stage_file: str, calls: bool = False, trace=None):
        super().__init__(module, lines, stage_file, calls=False, trace=None)
        self._log: list = []          # (target label, None: a return, "kill"; may mask) of lanes leaving constructs
        self._open: list = []         # the loops being run, innermost last
        # result id -> type id (the pointers an access chain starts from, a bit cast's operand)
        self._rtype = {vid: ptype for vid, (ptype, _) in module.variables.items()}
        self._rtype.update(module.param_types)
        for f in module.functions.values():
            for b in f.blocks.values():
                for ins in b.body:
                    if ins.result is not None and ins.type_id is not None:
                        self._rtype[ins.result] = ins.type_id

    # ---------------------------------------------------------- lane sets
    def _all_lanes(self, n):
        return Lanes(np.ones(n, bool), np.ones(n, bool))

    def _no_lanes(self):
        return Lanes(np.zeros(self.n, bool), np.zeros(self.n, bool))

    def _split(self, mask, c):
        mask = Lanes.of(mask)
        c = np.asarray(c)
        if c.dtype != np.uint8:
            c = code(c)
        self.compared |= mask.may & (c == MAYBE)
        yes = Lanes(mask.may & may_true(c), mask.must & (c == TRUE))
        no = Lanes(mask.may & may_false(c), mask.must & (c == FALSE))
        return yes, no

    def _edge(self, frm, to, mask):
        if any(to == m or to == c for m, c in self.loops):
            self._log.append((to, Lanes.of(mask).may))
        top = self._open[-1] if self._open else None
        if top is not None and to == top["merge"]:
            self._exit_snapshot(top, Lanes.of(mask))
        super()._edge(frm, to, mask)

    # A lane that may leave a loop at this iteration goes on into the next as a lane that surely
    # runs it (its continuing copy), so the loop's own state (counters, accumulators) stays
    # narrow; the copy that left keeps the state of its exit: the hull of the state at every
    # exit such a lane may take is put back after the loop.
    def _exit_snapshot(self, top, lanes):
        uncertain = lanes.may & ~lanes.must
        if top["snap"] is None:
            if not uncertain.any():
                return
            top["snap"] = (dict(self.vals), dict(self.mem))
            top["snap_lanes"] = np.zeros(self.n, bool)
        have = top["snap_lanes"]
        e = lanes.may
        for cur, snap in ((self.vals, top["snap"][0]), (self.mem, top["snap"][1])):
            for k, v in cur.items():
                old = snap.get(k)
                if old is v or isinstance(v, tuple) or not isinstance(v, (np.ndarray, list)):
                    continue
                snap[k] = v if old is None or isinstance(old, tuple) else blend(e & have, e & ~have, v, old)
        top["snap_lanes"] = have | e

    def _beyond(self, top, start):
        """Lanes that may have left beyond loop ``top`` (a return, an enclosing loop's break or
        continue) since log entry ``start``."""
        esc = np.zeros(self.n, bool)
        for target, may in self._log[start:]:
            if target not in (top["merge"], top["cont"], "kill"):
                esc |= may
        return esc

    def _arrival(self, b):
        mask, got = super()._arrival(b)
        top = self._open[-1] if self._open else None
        if top is None:
            return mask, got
        if b == top["header"]:
            if top["trips"]:
                # promote the continuing copies, unless the lane may have left beyond the loop
                mask = Lanes.of(mask)
                mask = Lanes(mask.may, mask.must | (mask.may & top["entry"] & ~self._beyond(top, top["start"])))
            top["trips"] += 1
            top["iter"] = Lanes.of(mask).must
            top["iter_start"] = len(self._log)
        elif b == top["cont"] and top.get("iter") is not None:
            # a lane surely in this iteration surely reaches its continue block (after a maybe
            # break, its continuing copy), unless it may have left beyond the loop
            mask = Lanes.of(mask)
            mask = Lanes(mask.may, mask.must | (mask.may & top["iter"] & ~self._beyond(top, top["iter_start"])))
        return mask, got

    def _join(self, start, entry, merge, inside=()):
        """Lanes that surely entered a construct and may not have left it on the way arrive at
        its merge surely (a maybe branch inside made them "may" on each side)."""
        esc = np.zeros(self.n, bool)
        top = self._open[-1] if self._open else None
        for target, may in self._log[start:]:
            # a discarded lane's state no longer matters, and a lane that may break out of the
            # loop left its state in the exit snapshot: their copies that go on surely arrive
            if target in inside or target == "kill" or (top is not None and target == top["merge"]):
                continue
            esc |= may
        arrive = np.zeros(self.n, bool)
        for _, m in self.edges.get(merge, []) if merge is not None else []:
            arrive |= Lanes.of(m).may
        must = Lanes.of(entry).must & ~esc & arrive      # a lane that surely left never arrives
        if must.any() and merge is not None:
            self.edges.setdefault(merge, []).append((None, Lanes(must, must)))

    def _terminate(self, block, mask, stop, in_header=False):
        t = block.terminator
        if t.op in ("Kill", "TerminateInvocation", "Return", "ReturnValue"):
            self._log.append(("kill" if t.op in ("Kill", "TerminateInvocation") else None, Lanes.of(mask).may))
            if t.op == "ReturnValue":
                self._fail(t, "a function's return value")
        if t.op == "Switch":
            sel = self.vals[t.operands[0]]
            if _is_iv(sel):
                try:
                    self.vals[t.operands[0]] = self._exact_int(sel, t, "a switch selector")
                except Unsupported as e:
                    self._fail(t, str(e))
        selection = (t.op in ("BranchConditional", "Switch") and block.merge is not None
                     and block.merge[0] == "selection")
        start = len(self._log)
        nxt = super()._terminate(block, mask, stop, in_header)
        if selection:
            self._join(start, mask, nxt, inside=(nxt,))
        return nxt

    def _loop(self, header):
        entry = self._no_lanes()
        for _, m in self.edges.get(header.label, []):
            entry = entry | m
        start = len(self._log)
        top = {"header": header.label, "merge": header.merge[1], "cont": header.merge[2], "trips": 0,
               "entry": Lanes.of(entry).must, "start": start, "snap": None, "snap_lanes": None}
        self._open.append(top)
        try:
            merge = super()._loop(header)
        finally:
            self._open.pop()
        if top["snap"] is not None:
            have = top["snap_lanes"]
            for cur, snap in ((self.vals, top["snap"][0]), (self.mem, top["snap"][1])):
                for k, old in snap.items():
                    v = cur.get(k)
                    if old is v or isinstance(old, tuple) or v is None or isinstance(v, tuple):
                        continue
                    cur[k] = blend(np.zeros(self.n, bool), have, old, v)
        self._join(start, entry, merge, inside=(header.merge[1], header.merge[2]))
        return merge

    def _phi(self, ins, got):
        pairs = dict(zip(ins.operands[1::2], ins.operands[0::2]))
        out, cover = None, None
        for parent, m in got:
            if parent not in pairs:
                continue
            may = Lanes.of(m).may
            if not may.any():
                continue
            v = self.vals.get(pairs[parent])
            if v is None:
                continue
            if out is None:
                out, cover = v, may
            else:
                out = blend(cover & may, may & ~cover, v, out)
                cover = cover | may
        return self.zero(ins.type_id, 1) if out is None else out

    # ---------------------------------------------------------- values
    def _constant(self, cid):
        return to_model(super()._constant(cid))

    def _folded(self, v):
        # a value Mesa folds at compile time (execute.fold) is that float32 value, exactly
        return to_model(v)

    def zero(self, type_id, n):
        return to_model(super().zero(type_id, n))

    DAZ_PER_OPERATION = False       # intervals read inputs through DAZ at load (bounds, not bits)

    def run(self, inputs, uniforms, samplers, n):
        self.compared = np.zeros(n, bool)
        self.texel = np.zeros(n, bool)
        # lanes on which an operation's result is undefined by the specification, per kind
        # (NAN, ZERO_NORMALIZE, BAD_INDEX): their outputs are any value
        self.undefined = {k: np.zeros(n, bool) for k in (NAN, ZERO_NORMALIZE, BAD_INDEX)}
        self._log = []
        self._open = []
        out = super().run({k: to_model(v) for k, v in inputs.items()},
                          {k: to_model(v) for k, v in uniforms.items()}, samplers, n)
        return out

    def _exact_int(self, v, ins, what):
        lo, hi = lo_hi(v)
        if not np.array_equal(lo, hi):
            raise Unsupported(f"{what} that depends on a float interval (the conformance model "
                              "bounds integers only through + - * & min max and comparisons)")
        return lo.astype(np.int64).astype(np.int32)

    def _type(self, type_id):
        t = self.m.types[type_id]
        return self.m.types[t.of[0]] if t.kind in ("vector", "matrix") else t

    def _int_result(self, v, type_id):
        """The integer interval of an exact result range [lo, hi] reduced to the type's values:
        GLSL 4.60 §4.1.3, + - * wrap modulo 2^32 (the low-order 32 bits) for int and uint alike,
        so the range is moved by a multiple of 2^32 into [0, 2^32) (uint) or [-2^31, 2^31)
        (int); a range that then crosses the top wraps round into two pieces, whose hull (one
        interval is all the model holds) is the type's whole range, as is any range 2^32 wide
        or past 2^53 (no longer exact in the float64 bounds). An exact int array again where
        it is one value."""
        lo, hi = (np.asarray(a, np.float64) for a in lo_hi(v))
        e = self._type(type_id)
        base = -INT_LIMIT if e.signed else 0.0
        top = base + 2.0 ** 32 - 1
        with np.errstate(invalid="ignore"):
            full = ~(np.isfinite(lo) & np.isfinite(hi)) | (np.abs(lo) >= EXACT) | (np.abs(hi) >= EXACT)
            full |= hi - lo >= 2.0 ** 32 - 1
            k = np.floor((np.where(full, base, lo) - base) / 2.0 ** 32)
            lo = np.where(full, base, lo - k * 2.0 ** 32)
            hi = np.where(full, top, hi - k * 2.0 ** 32)
            wraps = hi > top
        lo, hi = np.where(wraps, base, lo), np.where(wraps, top, hi)
        if np.array_equal(lo, hi):
            return lo.astype(np.int64).astype(np.int32 if e.signed else np.uint32)
        return iv(lo, hi)

    def _float_to_int(self, x, type_id):
        """int(f) / uint(f) over an interval: the fraction dropped (trunc, exact); undefined
        (GLSL 4.60 §4.1.10, §5.4.1: a value out of the type's range, a negative value to uint,
        NaN or inf) wherever the interval reaches it: the type's whole range there."""
        lo, hi = lo_hi(x)
        e = self._type(type_id)
        with np.errstate(invalid="ignore"):
            tl, th = np.trunc(lo), np.trunc(hi)
            if e.signed:
                ok = (tl >= -INT_LIMIT) & (th < INT_LIMIT)
                base, top = -INT_LIMIT, INT_LIMIT - 1
            else:
                ok = (lo >= 0) & (th < 2.0 ** 32)
                base, top = 0.0, 2.0 ** 32 - 1
        ok &= np.isfinite(lo) & np.isfinite(hi)
        return self._int_result(iv(np.where(ok, tl, base), np.where(ok, th, top)), type_id)

    def _bad_index(self, ins, mask, idx_ids, sizes):
        """Lanes where an index ``idx_ids[j]`` (exact ints) lies outside [0, sizes[j]) (None:
        a struct member, constant): GLSL 4.60 §5.9 leaves such an access undefined (a read gives
        any value, a write may land anywhere; robust access is not required), so the lane's
        outputs are any value (BAD_INDEX). The machine then runs with those indices at 0, which
        stand for whatever the driver reads."""
        V = self.vals
        saved = {}
        for i, size in zip(idx_ids, sizes):
            if size is None:
                continue
            k = np.asarray(V[i])
            if k.dtype == C:
                continue
            bad = (k.astype(np.int64) < 0) | (k.astype(np.int64) >= size)
            if bad.any():
                lanes = np.broadcast_to(bad, (self.n,)) if bad.shape[-1] in (1, self.n) else np.ones(self.n, bool)
                self.undefined[BAD_INDEX] |= Lanes.of(mask).may & lanes
                saved.setdefault(i, V[i])
                V[i] = np.where(bad, 0, k).astype(k.dtype)
        return saved

    def _chain_sizes(self, base_id, idx_ids):
        """The bound of each index of an access chain from ``base_id``: the array length,
        vector size or column count (None for a struct member, a constant)."""
        tid = self._rtype.get(base_id)
        out = []
        cur = None
        if tid is not None:
            t = self.m.types[tid]
            cur = t.of[0] if t.kind == "pointer" else tid
        for i in idx_ids:
            t = self.m.types.get(cur) if cur is not None else None
            if t is not None and t.kind in ("array", "vector", "matrix"):
                out.append(int(t.n))
                cur = t.of[0]
            elif t is not None and t.kind == "struct":
                out.append(None)
                k = np.asarray(self.vals[i]).reshape(-1)
                cur = t.of[int(k[0])] if k.size and k.dtype != C and 0 <= int(k[0]) < len(t.of) else None
            else:
                out.append(None)
                cur = None
        return out

    def _note(self, may, c):
        """Record the lanes on which comparison result ``c`` (a code) may go either way."""
        if c.shape[-1] == self.n:
            self.compared |= may & (c == MAYBE).reshape(-1, self.n).any(axis=0)
        return c

    # ---------------------------------------------------------- instructions
    def _exec(self, ins, mask):
        """One instruction (``_exec_op``), and the lanes on which its result is undefined
        (``_undefined`` records, per kind) added to ``undefined`` where the lane may run it."""
        sink = []
        _SINKS.append(sink)
        try:
            out = self._exec_op(ins, mask)
        finally:
            _SINKS.pop()
        if sink:
            may = Lanes.of(mask).may
            for kind, m in sink:
                self.undefined[kind] |= may & self._lanes_of(m)
        return out

    def _lanes_of(self, m):
        """(n,) bool: the lanes an element mask of a value touches (lanes last, or first for
        a texture's (L, 4); a broadcast value's mask touches every lane)."""
        m = np.asarray(m, bool)
        n = self.n
        if m.ndim and m.shape[-1] == n:
            return m.reshape(-1, n).any(axis=0)
        if m.ndim and m.shape[0] == n:
            return m.reshape(n, -1).any(axis=1)
        return np.full(n, bool(m.any()))

    def _exec_op(self, ins, mask):
        op = ins.op
        o = ins.operands
        V = self.vals
        may = Lanes.of(mask).may
        if op in _COMPARE:
            return self._note(may, _COMPARE[op](V[o[0]], V[o[1]]))
        if op == "FMul":
            return _mul(V[o[0]], V[o[1]], same=o[0] == o[1])
        if op == "Dot":
            return _dot(V[o[0]], V[o[1]], same=o[0] == o[1])
        f = _FLOAT_OPS.get(op)
        if f is not None:
            return f(*[V[i] for i in o])
        f = _BOOL_OPS.get(op)
        if f is not None:
            return f(*[V[i] for i in o])
        if op == "Select":
            c = V[o[0]]
            if c.dtype != np.uint8:
                c = code(c)
            self._note(may, c)
            return _select(c, V[o[1]], V[o[2]])
        if op in ("AccessChain", "InBoundsAccessChain", "VectorExtractDynamic", "VectorInsertDynamic"):
            idx = o[1:] if op.endswith("AccessChain") else (o[1:] if op == "VectorExtractDynamic" else o[2:])
            for i in idx:
                if _is_iv(V[i]):
                    V[i] = self._exact_int(V[i], ins, "an index")
            if op.endswith("AccessChain"):
                sizes = self._chain_sizes(o[0], idx)
            else:
                v = np.asarray(V[o[0]])
                sizes = [v.shape[0] if v.ndim > 1 else 1]
            saved = self._bad_index(ins, mask, idx, sizes)
            try:
                return super()._exec(ins, mask)
            finally:
                V.update(saved)
        if op in _INT_COMPARE or op in ("IAdd", "ISub", "IMul", "SNegate", "BitwiseAnd"):
            args = [V[i] for i in o]
            if not any(_is_iv(a) for a in args):
                r = super()._exec(ins, mask)
                return code(r) if r.dtype == bool else r
            if op in _INT_COMPARE:
                return self._note(may, _COMPARE[_INT_COMPARE[op]](*args))
            if op == "IAdd":
                a, b = (lo_hi(x) for x in args)
                return self._int_result(iv(a[0] + b[0], a[1] + b[1]), ins.type_id)
            if op == "ISub":
                a, b = (lo_hi(x) for x in args)
                return self._int_result(iv(a[0] - b[1], a[1] - b[0]), ins.type_id)
            if op == "IMul":
                a, b = (lo_hi(x) for x in args)
                return self._int_result(iv(*_products(*a, *b)), ins.type_id)
            if op == "SNegate":
                a = lo_hi(args[0])
                return self._int_result(iv(-a[1], -a[0]), ins.type_id)
            # x & m with an exact m >= 0: in [0, m]
            exact = [a for a in args if not _is_iv(a)]
            if not exact or (np.asarray(exact[0]).astype(np.int64) < 0).any():
                raise Unsupported("a bitwise and of an integer that depends on a float interval with "
                                  "anything but a non-negative constant")
            m = np.asarray(exact[0]).astype(np.int64)
            ol, oh = lo_hi([a for a in args if _is_iv(a)][0])
            one = ol == oh                    # lanes where the operand is one value: exact
            sure = (np.where(one, ol, 0).astype(np.int64) & m).astype(np.float64)
            return self._int_result(iv(np.where(one, sure, 0.0), np.where(one, sure, m.astype(np.float64))),
                                    ins.type_id)
        if op in ("ConvertFToS", "ConvertFToU"):
            return self._float_to_int(V[o[0]], ins.type_id)
        if op in ("ConvertSToF", "ConvertUToF"):
            lo, hi = lo_hi(V[o[0]])
            return rounded(lo, hi, 0.5 * U)
        if op == "FConvert":
            return V[o[0]]
        if op in ("Bitcast", "SConvert", "UConvert"):
            x = V[o[0]]
            src = self.m.types.get(self._rtype.get(o[0]))
            src = self.m.types[src.of[0]] if src is not None and src.kind == "vector" else src
            if _is_iv(x) and src is not None and src.kind == "int" and self._type(ins.type_id).kind == "int":
                # int(uint) / uint(int): the same 32 bits read as the other type (mod 2^32)
                return self._int_result(x, ins.type_id)
            if _is_iv(x):
                lo, hi = lo_hi(x)
                if not np.array_equal(lo, hi):
                    raise Unsupported("a bit cast of a value that depends on a float interval")
                src = lo.astype(F32) if op == "Bitcast" else lo.astype(np.int64).astype(np.int32)
                return to_model(self._convert(op, ins.type_id, src))
            return to_model(self._convert(op, ins.type_id, x))
        if op == "ExtInst":
            if o[0] != self.m.ext_glsl:
                raise Unsupported(f"extended instruction set {self.m.ext_sets.get(o[0])}")
            name = GLSL_STD_450.get(o[1], str(o[1]))
            args = [V[i] for i in o[2:]]
            if name in _EXT_INT:
                if any(_is_iv(a) for a in args):
                    if name in ("UMin", "SMin"):
                        return self._int_result(_min(*args), ins.type_id)
                    if name in ("UMax", "SMax"):
                        return self._int_result(_max(*args), ins.type_id)
                    if name in ("UClamp", "SClamp"):
                        return self._int_result(_clamp(*args), ins.type_id)
                    raise Unsupported(f"the built-in {name} of an integer that depends on a float interval")
                return execute._EXT[name](*args)
            if name == "Step":
                c = self._note(may, _lt(args[1], args[0]))          # x < edge: 0
                zero, one = iv(np.zeros(1)), iv(np.ones(1))
                return _select(c, zero, one)
            if name == "FaceForward":
                c = self._note(may, _lt(_dot(args[2], args[1]), iv(np.zeros(1))))
                return _select(c, args[0], _neg(args[0]))
            g = _EXT.get(name)
            if g is None:
                raise Unsupported(f"the built-in {name} (GLSL 4.50 section 4.7.1 leaves its precision "
                                  "undefined, or the conformance model does not bound it)")
            return g(*args)
        if op in ("ImageSampleImplicitLod", "ImageSampleExplicitLod"):
            sampler, coords = V[o[0]], V[o[1]]
            if len(o) > 2 and o[2] & ~0x3:
                raise Unsupported("texture() with offsets or gradients")
            out, multi = sample(sampler, coords)
            if multi.shape[-1] == self.n:
                self.texel |= may & multi
            return out
        if op == "ImageFetch":
            coords = V[o[1]]
            if _is_iv(coords):
                V[o[1]] = self._exact_int(coords, ins, "a texelFetch coordinate")
            return to_model(super()._exec(ins, mask))
        if op in execute._DERIVATIVES:
            # any value: derivatives depend on the neighbouring invocations' intervals
            return _wide_like(V[o[0]])
        if op in ("Load", "Variable", "CompositeExtract", "CompositeInsert", "CompositeConstruct",
                  "VectorShuffle", "CopyObject", "SampledImage", "Image", "ImageQuerySizeLod",
                  "ImageQuerySize", "Undef", "Transpose"):
            return to_model(super()._exec(ins, mask))
        if op in execute._OPS:
            args = [V[i] for i in o]
            if any(_is_iv(a) for a in args):
                raise Unsupported(f"Op{op} on a value that depends on a float interval")
            r = super()._exec(ins, mask)
            return code(r) if isinstance(r, np.ndarray) and r.dtype == bool else r
        raise Unsupported("")


def run_stage(stage, inputs, uniforms, samplers, n):
    """Run a ``program.Stage`` over intervals -> (outputs, machine)."""
    m = IntervalMachine(stage.module, stage.lines, str(stage.file))
    try:
        outs = m.run(inputs, uniforms, samplers, n)
    except ShaderError as e:
        raise ShaderError(str(e).replace("reference's CPU model of the shaders",
                                         "conformance model (interval execution) of the shaders")) from None
    return outs, m
