"""Lighting stage: the lecture's Phong model, vectorised over vertices or fragments.

Mirrors ``shaders/lighting.glsl`` term by term, in float32. ``light_terms`` sums the light
arriving at each point,

    A = sum_i atten_i*spot_i*Ia,   D = sum_i atten_i*spot_i*Id*lambert,   S = sum_i atten_i*spot_i*Is*phong^f

with lambert = max(s.m / (|s||m|), 0), h = s_hat + v_hat (the eye at the eye-space origin),
phong = max(h.m / (|h||m|), 0), and the specular term 0 where lambert is 0;
``combine_lighting`` applies the material:

    I = emission + global_ambient*rho_a + A*rho_a + D*rho_d + S*rho_s,  clamped to [0, 1].
"""
from __future__ import annotations

import numpy as np

from glpipe.scene.prepare import Lights
from glpipe.scene.procedural import flush_subnormals
from glpipe.scene.model import Material

F32 = np.float32


# Vectors are handled component-major, (3, n): each arithmetic step then runs over whole
# columns of n values rather than n rows of 3, several times faster in NumPy.

def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, n) x (3, n) -> (n,) float32 as the driver's dot: x*x' + (y*y' + z*z'), the sum
    from the last component down (Mesa lowers fdot so: reference/glsl/builtins.py dot)."""
    return (a[0] * b[0] + (a[1] * b[1] + a[2] * b[2])).astype(F32, copy=False)


def _normalize(v: np.ndarray) -> np.ndarray:
    """(3, n) -> (3, n) unit vectors as the driver's normalize, v * (1 / sqrt(dot(v, v)))
    (Mesa's builtin normalize is x * inversesqrt(dot(x, x)); NaN for a zero vector)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        if v.dtype != F32:
            return (v * (1.0 / np.sqrt(_dot(v, v)))).astype(F32, copy=False)
        n = np.sqrt(_dot_into(v, v, np.empty(v.shape[1:], F32), np.empty(v.shape[1:], F32)))
        return np.multiply(v, np.divide(F32(1.0), n, out=n))


def _pow(x: np.ndarray, y) -> np.ndarray:
    """GLSL pow as llvmpipe computes it, exp2(y * log2(x)) by gallivm's polynomials
    (reference/glsl/builtins.py pow), not powf."""
    return driver_pow(x, F32(y))


def driver_pow(x: np.ndarray, y: np.float32) -> np.ndarray:
    """``reference.glsl.builtins.pow(x, y)`` of a 1-D float32 array and a float32 scalar, bit
    for bit (tests/test_reference_shading_exact.py), in about half its time: the same float32
    steps in the same order, each multiply-add fused as that ``fused_multiply_add`` fuses it,
    with the float64 operands widened once and the scratch arrays reused (the specular power
    was ~40 % of a Phong fragment's shading, its ten multiply-adds most of that). Where the
    driver does not fuse, or the model's flushing is off, it is that function itself."""
    from .glsl import builtins, execute
    from . import driver
    x = np.ascontiguousarray(x, F32)
    if x.ndim != 1 or not driver.current().fused or not execute.FLUSH_SUBNORMALS:
        return builtins.pow(x, y)
    return DriverPow(len(x)).pow(x, F32(y))


# gallivm's EXP_POLY_DEGREE 5 and LOG_POLY_DEGREE 4 polynomials (lp_bld_arit.c), as
# reference/glsl/builtins.py has them (the test above compares the two pows)
_EXP2_POLY = tuple(F32(c) for c in (
    1.0, 0.693153073200168932794, 0.240153617044375388211, 0.0558263180532956664775,
    0.00898934009049466391101, 0.00187757667519147912699))
_LOG2_POLY = tuple(F32(c) for c in (
    2.88539009343309178325, 0.961791550404184197881, 0.577440339438736392009,
    0.403343858251329912514, 0.406718052498846252698))
_LOW29 = np.uint64(0x1FFFFFFF)
_HALF29 = np.uint64(0x10000000)


class DriverPow:
    """``driver_pow`` of n values, with its scratch arrays."""

    def __init__(self, n: int):
        self.s = np.empty(n)                    # a multiply-add's float64 sum
        self.low = np.empty(n, np.uint64)       # its low 29 bits (the halfway test)
        self.mid = np.empty(n, bool)
        self.x64 = np.empty(n)                  # a polynomial's argument, widened once
        self.x2_64 = np.empty(n)

    def fma(self, a64, a, b, c, out):
        """out = fused_multiply_add(a, b, c, flush=False): a float32 (n,) array and a64 the
        same values in float64; b, c float32 (n,) arrays or scalars; out a float32 (n,)
        array that is neither b nor c (the halfway case reads them after it is written)."""
        s = self.s
        if np.ndim(b):
            np.copyto(s, b)                     # widened apart: a mixed multiply costs 2.5x
            s *= a64                            # exact: two float32 factors
        else:
            np.multiply(a64, b, out=s)
        s += c
        np.copyto(out, s, casting="same_kind")
        np.bitwise_and(s.view(np.uint64), _LOW29, out=self.low)
        mid = np.equal(self.low, _HALF29, out=self.mid)
        if mid.any():
            # the float64 sum exactly halfway between two float32 values: where it is not
            # exact, the exact error decides (builtins.fused_multiply_add's TwoSum). Exact
            # ties are common (a product of short mantissas), so the few are gathered by index
            at = np.flatnonzero(mid)
            pm = np.multiply(np.take(a, at), np.take(np.broadcast_to(b, a.shape), at), dtype=np.float64)
            cm = np.take(np.broadcast_to(np.asarray(c, np.float64), a.shape), at)
            sm = np.take(s, at)
            bb = sm - pm
            err = (pm - (sm - bb)) + (cm - bb)
            nudged = np.where(err == 0, sm, np.nextafter(sm, np.where(err > 0, np.inf, -np.inf)))
            out[at] = nudged.astype(F32)
        return out

    def polynomial(self, x, coeffs, x2):
        """builtins._polynomial(x, coeffs, fused=True), x2 its flushed x * x: Horner in x^2 for
        the even and the odd coefficients, then odd * x + even, the steps unflushed. Its
        result is flushed there; here it is >= the first coefficient (every coefficient is
        positive and x2 >= 0) or NaN, never subnormal, and not flushed."""
        n = len(x)
        x64 = self.x64
        np.copyto(x64, x)
        x2_64 = self.x2_64
        np.copyto(x2_64, x2)
        even = odd = None
        for i in range(len(coeffs) - 1, -1, -1):
            c = coeffs[i]
            if i % 2 == 0:
                even = c if even is None else self.fma(x2_64, x2, even, c, np.empty(n, F32))
            else:
                odd = c if odd is None else self.fma(x2_64, x2, odd, c, np.empty(n, F32))
        # odd * x + even: odd is the array operand here, x the widened one (a product commutes)
        return self.fma(x64, x, odd, even, np.empty(n, F32))

    def log2(self, x, plain: bool):
        """builtins.log2 (lp_build_log2_safe). Its flushes of m - 1, m + 1, their quotient y,
        y * y, y^4 and the result are left out: the mantissa m is in [1, 2) whatever x is, so
        m - 1 is 0 or >= 2^-23, m + 1 in [2, 3), y 0 or >= 2^-25, y^4 0 or >= 2^-100, and
        the result y * P(y^2) + e (P >= 2.8, e an integer) 0 or a multiple of 2^-70 (y's and
        P's last bits): none is subnormal. plain: every x is finite and >= 0 (the caller checked),
        so no special value is set but the -inf at 0, which ``pow`` overwrites."""
        i = x.view(np.uint32)
        logexp = (((i & np.uint32(0x7F800000)) >> np.uint32(23)).astype(np.int32) - 127).astype(F32)
        mant = ((i & np.uint32(0x007FFFFF)) | np.uint32(0x3F800000)).view(F32)
        y = np.subtract(mant, F32(1))
        y /= np.add(mant, F32(1), out=mant)
        y2 = np.multiply(y, y)
        p = self.polynomial(y2, _LOG2_POLY, np.multiply(y2, y2))
        y64 = self.x2_64
        np.copyto(y64, y)
        res = self.fma(y64, y, p, logexp, y2)
        if not plain:
            # the special values as builtins.log2's np.where's set them, in the same order
            np.copyto(res, F32(np.inf), where=x >= np.inf)
            np.copyto(res, F32(-np.inf), where=x == 0)
            np.copyto(res, F32(np.nan), where=(x < 0) | (x != x))
        return res

    def exp2(self, x):
        """builtins.exp2 (lp_build_exp2) of a flushed x. Its flushes of the fraction and the
        result are left out: x is 0, NaN or normal, so x - floor(x) is x, 1 - |x| (>= 2^-24)
        or a multiple of x's ulp >= 2^-23 (|x| >= 1), and the result 2^floor(x) (0 below
        2^-126, else normal) times the polynomial in [1, 2), or NaN."""
        x = np.minimum(np.maximum(x, F32(-126.99999)), F32(128.0))      # NaN stays NaN
        ipart = np.floor(x)
        fpart = np.subtract(x, ipart, out=x)
        e = ((ipart.astype(np.int32) + np.int32(127)) << np.int32(23)).view(F32)
        r = self.polynomial(fpart, _EXP2_POLY, flush_subnormals(np.multiply(fpart, fpart)))
        r *= e
        return r

    def pow(self, x, y):
        """builtins.pow: exp2(log2(x) * y), 0 where x == 0 or x is NaN."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore"):
            # one reduction each (NaN fails both): the specular power's x in [0, 1] is plain
            plain = len(x) > 0 and bool(x.min() >= 0) and bool(x.max() < np.inf)
            r = self.exp2(flush_subnormals(self.log2(x, plain) * y))
            np.copyto(r, F32(0), where=(x == 0) if plain else (x == 0) | (x != x))
            return r


def _dot_into(a: np.ndarray, b: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """``_dot`` of float32 (3, n) vectors into ``out`` (n,), ``tmp`` (n,) a scratch array."""
    np.multiply(a[2], b[2], out=out)
    out += np.multiply(a[1], b[1], out=tmp)
    out += np.multiply(a[0], b[0], out=tmp)
    return out


def light_terms(pos_eye: np.ndarray, normal_eye: np.ndarray, shininess: float, lights: Lights):
    """(n, 3) eye-space positions and normals -> A, D, S: (n, 3) float32 each.

    Every value is lighting.glsl's float32 operation, in its order; the work is arranged
    for few passes over the points, which leaves every result the same: a point light's
    distance is the length that normalises its direction, a directional light's direction
    (and the attenuation of a light that has none) is one value for all points, and the
    specular power is taken where the point is lit only."""
    p = pos_eye.astype(F32, copy=False).T
    n = p.shape[1]
    tmp = np.empty(n, F32)
    m = _normalize(normal_eye.astype(F32, copy=False).T)
    # the unit vector towards the eye (at the origin) is -p_hat; s_hat + (-p_hat) is
    # s_hat - p_hat, bit for bit, so the negation is never made
    p_hat = _normalize(p)
    f = F32(shininess)
    A = D = S = None
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for i in range(len(lights)):
            lp = lights.position[i]
            k = lights.attenuation[i]
            factor = None                                   # None: 1 at every point
            if lp[3] == 0.0:
                s_hat = _normalize(lp[:3, None])            # (3, 1)
            else:
                s_hat = np.subtract(lp[:3, None], p)
                d = np.sqrt(_dot_into(s_hat, s_hat, np.empty(n, F32), tmp))
                if k[1] == 0 and k[2] == 0 and k[0] != 0 and _finite(d):
                    # k0 + 0*d + 0*d*d is k0 for a finite d; a factor of 1 changes nothing
                    factor = F32(1.0) / k[0]
                    factor = None if factor == 1 else factor
                else:
                    att = np.multiply(k[1], d)
                    att += k[0]
                    att += np.multiply(np.multiply(k[2], d, out=tmp), d, out=tmp)
                    factor = np.divide(F32(1.0), att, out=att)
                s_hat *= F32(1.0) / d                       # _normalize(s): d is its length
            cos_cut = lights.spot_cos_cutoff[i]
            if cos_cut > -1.0:
                c = _dot(-s_hat, np.broadcast_to(lights.spot_direction[i][:, None], s_hat.shape))
                e = lights.spot_exponent[i]
                spot = np.ones_like(c) if e == 0 else _pow(np.maximum(c, F32(0)), F32(e))
                factor = np.where(c < cos_cut, F32(0), spot if factor is None else factor * spot).astype(F32)
                factor = np.broadcast_to(factor, (n,))
            lambert = _dot_into(np.broadcast_to(s_hat, m.shape), m, np.empty(n, F32), tmp)
            np.maximum(lambert, F32(0), out=lambert)
            h = np.subtract(s_hat, p_hat, out=s_hat if s_hat.shape == p_hat.shape else None)
            h_len = np.sqrt(_dot_into(h, h, np.empty(n, F32), tmp))
            phong = _dot_into(h, m, np.empty(n, F32), tmp)
            if _positive(h_len):
                phong /= h_len
                np.maximum(phong, F32(0), out=phong)
            else:
                phong = np.where(h_len > 0, np.maximum(phong / h_len, F32(0)), F32(0)).astype(F32)
            all_lit = _positive(lambert)
            if f == 0:
                spec = np.ones(n, F32) if all_lit else (lambert > 0).astype(F32)
            elif all_lit:
                spec = _pow(phong, f)
            else:
                # 0 where unlit; and a power whose result underflows costs ~100 times more
                lit = lambert > 0
                spec = np.zeros(n, F32)
                spec[lit] = _pow(phong[lit], f)
            if factor is not None:
                lambert = np.multiply(factor, lambert, out=lambert)
                spec = np.multiply(factor, spec, out=spec)
            # lambert and spec are >= +0 or NaN (maximum(x, +0), a power of one, 0 or 1)
            signless = factor is None or (np.ndim(factor) == 0 and not np.signbit(factor))
            A = _accumulate(A, factor, lights.ambient[i], n, signless)
            D = _accumulate(D, lambert, lights.diffuse[i], n, signless)
            S = _accumulate(S, spec, lights.specular[i], n, signless)
    if A is None:
        A, D, S = (np.zeros((3, n), F32) for _ in range(3))
    return A.T, D.T, S.T


def _finite(d: np.ndarray) -> bool:
    """Every value of d (>= 0 or NaN, such as a length) finite: one reduction, NaN its max."""
    return len(d) == 0 or bool(d.max() < np.inf)


def _positive(a: np.ndarray) -> bool:
    """Every value of a > 0 (a NaN is not): one reduction, NaN its min."""
    return len(a) == 0 or bool(a.min() > 0)


def _accumulate(total, weight, rgb: np.ndarray, n: int, signless: bool) -> np.ndarray:
    """total + weight * rgb as (3, n): weight (n,), a scalar or None (1); total None: 0, as
    light_terms' sums start. 0 + x is x but for x = -0, which needs a weight or an rgb
    component with a sign bit: signless says the weight has none (it is >= +0 or NaN).
    An rgb of three equal components (a white light) makes one row of products, the same
    row for all three channels (a (3, n) view of it); a component of 1 none (x * 1 is x)."""
    if weight is None:
        term = rgb[:, None]
    elif np.ndim(weight) == 0:
        term = (weight * rgb)[:, None]
    elif (rgb.view(np.uint32) == rgb[:1].view(np.uint32)).all():
        term = weight[None] if rgb[0] == 1 else np.multiply(weight, rgb[0])[None]
    else:
        term = weight * rgb[:, None]
    if total is None:
        if signless and not np.signbit(rgb).any():
            return np.broadcast_to(term, (3, n))   # a (3, 1) term stays one value per channel
        return np.add(np.broadcast_to(term, (3, n)), F32(0.0))
    return np.add(total, term, out=total if total.flags.writeable else None)


def combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission, global_ambient) -> np.ndarray:
    """The material applied to the light terms; every argument broadcasts to (n, 3).

    Computed component-major ((3, n): (n, 3) arguments transposed, (3,) ones as columns),
    the sums in lighting.glsl's order (its first sum, emission + global ambient, added to the
    second term rather than the second to it: the same float)."""
    args = (A, D, S, rho_a, rho_d, rho_s, emission, global_ambient)
    if any(np.asarray(a).dtype != F32 or np.ndim(a) not in (1, 2) for a in args):
        c = emission + global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s
        return np.clip(np.asarray(c, F32), 0.0, 1.0).astype(F32)
    A, D, S, rho_a, rho_d, rho_s, emission, global_ambient = (
        _column_major(np.asarray(a)) for a in args)
    base = emission + global_ambient * rho_a
    c = _add_into(np.multiply(A, rho_a), base)
    tmp = np.multiply(D, rho_d)
    c = _add_into(c, tmp)
    c = _add_into(c, np.multiply(S, rho_s, out=tmp if tmp.shape == np.broadcast_shapes(S.shape, rho_s.shape)
                                 else None))
    full = np.broadcast_shapes(*(a.shape for a in (A, D, S, rho_a, rho_d, rho_s, emission)))
    if c.shape != full:
        c = np.array(np.broadcast_to(c, full))
    return np.clip(c, F32(0.0), F32(1.0), out=c).T


def _column_major(a: np.ndarray) -> np.ndarray:
    """(n, 3) -> (3, n), (3,) -> (3, 1); and a broadcast (one value per channel) -> (3, 1)."""
    if a.ndim == 1:
        return a[:, None]
    a = a.T
    return a[:, :1] if a.strides[1] == 0 and a.shape[1] else a


def _add_into(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a + b, in a when it has the sum's shape."""
    return np.add(a, b, out=a if a.shape == np.broadcast_shapes(a.shape, b.shape) else None)


def material_arrays(material: Material):
    return (np.asarray(material.ambient, F32), np.asarray(material.diffuse, F32),
            np.asarray(material.specular, F32), np.asarray(material.emission, F32))


def phong_lighting(pos_eye: np.ndarray, normal_eye: np.ndarray, material: Material,
                   lights: Lights, global_ambient: np.ndarray, colors=None) -> np.ndarray:
    """(n, 3) eye-space positions and normals -> (n, 3) float32 RGB in [0, 1].

    colors: (n, 3) per-vertex colours standing for rho_a and rho_d (lighting.glsl's
    phong_lighting_rgb), or None for the material's."""
    A, D, S = light_terms(pos_eye, normal_eye, material.shininess, lights)
    rho_a, rho_d, rho_s, emission = material_arrays(material)
    if colors is not None:
        rho_a = rho_d = np.asarray(colors, F32)
    return combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission, global_ambient)
