"""Procedural textures in NumPy, mirroring shaders/procedural.glsl bit for bit on llvmpipe.

The lecture's ``tex(s, t)`` for the four procedural sources (radial, checker, bricks, wood).
Each is written twice: in GLSL (``procedural_texture`` in shaders/procedural.glsl) and here,
vectorised in float32 with the same operations in the same order, so the reference renderer
and the driver agree to the last bit. That works because the GLSL uses only operations
llvmpipe rounds exactly like IEEE float32 NumPy (+, -, *, /, sqrt, floor, fract = x - floor(x),
min, comparisons, integer ops) and because llvmpipe (Mesa 22.3, LLVM 15) keeps ``a*b + c`` as a
rounded multiply followed by a rounded add: it does not contract it into a fused multiply-add.
It also flushes subnormal operands and results to zero, which the NumPy code mirrors
(tests/test_procedural.py checks these facts against the driver).

``pack_params(kind, params)`` turns a scene file's parameter table into the shader's uniforms
(p0, p1, color_a, color_b); ``procedural_texture(kind, st, ...)`` evaluates a texture at
(already scaled) texture coordinates. Nothing here imports OpenGL.
"""
from __future__ import annotations

import difflib
import math
from numbers import Real

import numpy as np

from glpipe.errors import SceneError

__all__ = ["KINDS", "DEFAULTS", "pack_params", "procedural_texture"]

KINDS = {"radial": 1, "checker": 2, "bricks": 3, "wood": 4}

_WHITE = [1.0, 1.0, 1.0]
_BLACK = [0.0, 0.0, 0.0]

# kind -> {parameter: (default, one-line doc)}; the names are the scene file's keys.
DEFAULTS: dict[str, dict[str, tuple]] = {
    "radial": {
        "radius": (0.3, "radius of the bright disc in each unit cell (> 0); value 1 - r/radius inside"),
        "outside": (0.2, "value outside the disc, in [0, 1]"),
        "color_a": (_WHITE, "RGB colour at value 1 (the disc's centre)"),
        "color_b": (_BLACK, "RGB colour at value 0; a value v gives color_b + (color_a - color_b)*v"),
    },
    "checker": {
        "color_a": (_WHITE, "RGB colour of the cells where floor(s) + floor(t) is even"),
        "color_b": (_BLACK, "RGB colour of the cells where floor(s) + floor(t) is odd"),
    },
    "bricks": {
        "brick_width": (1.0, "width of a brick plus its mortar joint, in scaled st units (> 0)"),
        "brick_height": (0.5, "height of a brick row plus its mortar joint, in scaled st units (> 0)"),
        "mortar": (0.05, "width of the mortar joint along each brick's left and bottom edge (>= 0)"),
        "color_a": ([0.70, 0.25, 0.15], "RGB colour of the bricks"),
        "color_b": ([0.85, 0.85, 0.80], "RGB colour of the mortar"),
    },
    "wood": {
        "center": ([0.5, 0.5], "[s, t] centre of the rings within each unit cell"),
        "rings": (8.0, "rings per unit of distance from the centre (> 0)"),
        "wobble": (0.1, "how far a polynomial wobble bends the rings, in st units (about the largest shift)"),
        "color_a": ([0.85, 0.60, 0.35], "RGB light wood colour (the middle of each ring)"),
        "color_b": ([0.50, 0.30, 0.12], "RGB dark wood colour (the ring boundaries)"),
    },
}

# kind -> {parameter: (check, slot)}; slot is the p0 component(s) or "a"/"b" for the colours.
_POSITIVE, _NONNEG, _UNIT, _NUMBER, _VEC2, _COLOR = "pos", "nonneg", "unit", "num", "vec2", "color"
_LAYOUT = {
    "radial": {"radius": (_POSITIVE, 0), "outside": (_UNIT, 1)},
    "checker": {},
    "bricks": {"brick_width": (_POSITIVE, 0), "brick_height": (_POSITIVE, 1), "mortar": (_NONNEG, 2)},
    "wood": {"center": (_VEC2, (0, 1)), "rings": (_POSITIVE, 2), "wobble": (_NUMBER, 3)},
}
for _k in _LAYOUT:
    _LAYOUT[_k].update({"color_a": (_COLOR, "a"), "color_b": (_COLOR, "b")})
assert all(set(_LAYOUT[k]) == set(DEFAULTS[k]) for k in KINDS)


def _suggest(word, candidates) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _number(where: str, value) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (Real, np.integer, np.floating)):
        raise SceneError(f"{where} must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:                       # an integer beyond any float
        v = math.inf
    if not math.isfinite(v):
        raise SceneError(f"{where} must be finite, got {value!r}")
    if abs(v) > _FLOAT32_MAX:                   # the shader's uniforms are float32
        raise SceneError(f"{where} must be within +-{_FLOAT32_MAX:.4g} (float32), got {value!r}")
    return v


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _numbers(where: str, value, count: int, what: str) -> list[float]:
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or (
            isinstance(value, np.ndarray) and value.ndim != 1):
        raise SceneError(f"{where} must be {what} ({count} numbers), got {value!r}")
    if len(value) != count:
        raise SceneError(f"{where} must be {what}: {count} numbers, got {len(value)} ({list(value)!r})")
    return [_number(f"{where}[{i}]", v) for i, v in enumerate(value)]


def _check(where: str, check: str, value):
    if check == _COLOR:
        rgb = _numbers(where, value, 3, "an RGB colour [r, g, b]")
        if any(not 0.0 <= c <= 1.0 for c in rgb):
            raise SceneError(f"{where} must have components in [0, 1], got {value!r}")
        return rgb
    if check == _VEC2:
        return _numbers(where, value, 2, "a point [s, t]")
    v = _number(where, value)
    if check == _POSITIVE and not v > 0.0:
        raise SceneError(f"{where} must be > 0, got {value!r}")
    if check == _NONNEG and not v >= 0.0:
        raise SceneError(f"{where} must be >= 0, got {value!r}")
    if check == _UNIT and not 0.0 <= v <= 1.0:
        raise SceneError(f"{where} must be in [0, 1], got {value!r}")
    return v


def _kind_name(kind) -> str:
    if isinstance(kind, str) and kind in KINDS:
        return kind
    raise SceneError(f"unknown procedural texture {kind!r}{_suggest(kind, KINDS)}; "
                     f"the procedural textures are {', '.join(KINDS)}")


def pack_params(kind: str, params: dict | None = None):
    """Validate a procedural texture's parameters, fill the defaults, pack them for the shader.

    ``kind`` is a name in ``KINDS``; ``params`` maps names from ``DEFAULTS[kind]`` to values
    (numbers, or lists for colours and the wood's centre). Returns float32 arrays
    ``(p0 (4,), p1 (4,), color_a (3,), color_b (3,))`` in the layout procedural.glsl reads
    (p1 is reserved and zero). An unknown parameter, a wrong type, a wrong number of
    components or a value out of range raises ``SceneError`` naming it.
    """
    name = _kind_name(kind)
    if params is None:
        params = {}
    if not isinstance(params, dict):
        raise SceneError(f"texture {name!r}: params must be a table of parameters, got {params!r}")
    layout = _LAYOUT[name]
    for key in params:
        if key not in layout:
            known = ", ".join(layout)
            raise SceneError(f"texture {name!r}: unknown parameter {key!r}{_suggest(key, layout)}; "
                             f"{name} takes {known}")
    p0 = np.zeros(4, np.float32)
    p1 = np.zeros(4, np.float32)
    colors = {}
    for key, (check, slot) in layout.items():
        value = _check(f"texture {name!r} parameter {key!r}", check,
                       params[key] if key in params else DEFAULTS[name][key][0])
        if slot in ("a", "b"):
            colors[slot] = np.array(value, np.float32)
        elif isinstance(slot, tuple):
            p0[list(slot)] = value
        else:
            p0[slot] = value
    return p0, p1, colors["a"], colors["b"]


# ------------------------------------------------------------------------ evaluation
# Every constant is a float32 so that no operation is carried out in float64, and every
# arithmetic operation of procedural.glsl is one call below, in the same order (a*b + c stays
# two roundings, as llvmpipe computes it). llvmpipe runs shaders with denormals flushed
# (x86 MXCSR DAZ + FTZ): a subnormal operand of an arithmetic operation or comparison counts
# as zero and a subnormal result becomes zero, so floor(-1e-45) is 0 there, not -1. The
# operations below do the same; a plain selection (the checker's or the bricks' colour) passes
# the uniform through untouched, as the driver does.
_F = np.float32
_HALF, _ONE, _TWO, _THREE = _F(0.5), _F(1.0), _F(2.0), _F(3.0)
_WOBBLE_GAIN = _F(5.1875)      # 83/16, exact; ~3*sqrt(3) so the cubic wobble peaks near ±1
_TINY = np.finfo(np.float32).tiny


def flush_subnormals(x: np.ndarray) -> np.ndarray:
    """Subnormal float32 values flushed to (signed) zero, as llvmpipe's DAZ/FTZ does (Mesa
    util_fpstate_set_denorms_to_zero, set for its vertex and fragment stages); the dtype is
    kept, so integer values pass unchanged."""
    if isinstance(x, np.ndarray) and x.dtype == _F and x.ndim:
        if not has_subnormal(x):
            return x
    sub = np.abs(x) < _TINY
    if sub.any():
        sub &= x != 0
        if sub.any():
            # copysign, not x * 0: the same signed zero, without 0 * inf's warning where x is infinite
            x = np.where(sub, np.copysign(np.zeros_like(x), x), x)
    return x


def has_subnormal(x: np.ndarray) -> bool:
    """Whether a float32 array holds a subnormal value: its magnitude's bits minus one are
    below 0x7FFFFF exactly for the subnormals (0 wraps to the largest uint32), so one
    reduction answers, where ``0 < |x| < FLT_MIN`` took two comparisons, a mask and two
    reductions wherever x held a zero (most arrays of a shader: max(x, 0.0), clamps)."""
    if x.size == 0:
        return False
    bits = np.abs(x).view(np.uint32)
    bits -= np.uint32(1)
    return bool(bits.min() < np.uint32(0x007FFFFF))


def _z(x):
    return flush_subnormals(np.asarray(x, np.float32))


def _add(a, b):
    return _z(a + b)


def _sub(a, b):
    return _z(a - b)


def _mul(a, b):
    return _z(a * b)


def _div(a, b):
    return _z(a / b)


def _fract(x):
    return _sub(x, np.floor(x))   # GLSL fract on llvmpipe: exactly x - floor(x) (1.0 for tiny x < 0)


def _blend(a, b, v):
    """mix(a, b, v) per pixel as gallivm's lerp computes it, a + (b - a) * v: a, b (3,), v (n,)
    -> (n, 3)."""
    return _add(_z(a)[None, :], _mul(_sub(_z(b), _z(a))[None, :], v[:, None]))


def _radial(s, t, p0, ca, cb):
    ds = _sub(_fract(s), _HALF)
    dt = _sub(_fract(t), _HALF)
    r = np.sqrt(_add(_mul(ds, ds), _mul(dt, dt)))
    inside = _sub(_ONE, _div(r, p0[0]))
    value = np.where(r < p0[0], inside, p0[1]).astype(np.float32)
    return _blend(cb, ca, value)


def _checker(s, t, ca, cb):
    cs = np.floor(s).astype(np.int32)          # |s| >= 2**31: INT_MIN, as the shader's int()
    ct = np.floor(t).astype(np.int32)
    even = ((cs + ct) & 1) == 0
    return np.where(even[:, None], ca[None, :], cb[None, :])


def _bricks(s, t, p0, ca, cb):
    y = _div(t, p0[1])
    row = np.floor(y)
    x = _div(s, p0[0])
    odd = (row.astype(np.int32) & 1) == 1
    x = np.where(odd, _add(x, _HALF), x)
    bx = _mul(_sub(x, np.floor(x)), p0[0])
    by = _mul(_sub(y, row), p0[1])
    mortar = (bx < p0[2]) | (by < p0[2])
    return np.where(mortar[:, None], cb[None, :], ca[None, :])


def _wood(s, t, p0, ca, cb):
    fs = _fract(s)
    ft = _fract(t)
    dx = _sub(fs, p0[0])
    dy = _sub(ft, p0[1])
    r = np.sqrt(_add(_mul(dx, dx), _mul(dy, dy)))
    ws = _mul(_mul(fs, _sub(_ONE, fs)), _sub(_mul(_TWO, fs), _ONE))
    wt = _mul(_mul(ft, _sub(_ONE, ft)), _sub(_mul(_TWO, ft), _ONE))
    rb = _add(r, _mul(_mul(p0[3], _WOBBLE_GAIN), _add(ws, wt)))
    ring = _mul(rb, p0[2])
    x = _sub(ring, np.floor(ring))
    tri = _mul(_TWO, np.minimum(x, _sub(_ONE, x)))
    # smoothstep(0.0, 1.0, tri) as Mesa lowers it: t * (t * (3 - 2 t)); t = clamp((tri - 0.0) /
    # (1.0 - 0.0), 0, 1) is tri itself (x - 0.0 and x / 1.0 are x on llvmpipe, tri is in [0, 1])
    value = _mul(tri, _mul(tri, _sub(_THREE, _mul(_TWO, tri))))
    return _blend(cb, ca, value)


def procedural_texture(kind, st, p0, p1, color_a, color_b) -> np.ndarray:
    """Evaluate procedural texture ``kind`` (an int from ``KINDS``, or its name) at ``st``.

    ``st``: (n, 2) texture coordinates, already multiplied by the texture's scale (converted
    to float32). ``p0``, ``p1``, ``color_a``, ``color_b``: as ``pack_params`` returns them.
    Returns (n, 4) float32 RGBA with alpha 1, equal to what procedural.glsl computes on llvmpipe.
    """
    k = KINDS[_kind_name(kind)] if isinstance(kind, str) else kind
    st = np.asarray(st, dtype=np.float32)
    if st.ndim != 2 or st.shape[1] != 2:
        raise ValueError(f"st must be (n, 2), got shape {st.shape}")
    p0 = _z(np.asarray(p0, dtype=np.float32).reshape(4))   # only ever an arithmetic operand
    np.asarray(p1, dtype=np.float32).reshape(4)            # reserved; checked for shape only
    ca = np.asarray(color_a, dtype=np.float32).reshape(3)
    cb = np.asarray(color_b, dtype=np.float32).reshape(3)
    s = _z(st[:, 0])                                       # only ever arithmetic operands
    t = _z(st[:, 1])
    funcs = {1: lambda: _radial(s, t, p0, ca, cb), 2: lambda: _checker(s, t, ca, cb),
             3: lambda: _bricks(s, t, p0, ca, cb), 4: lambda: _wood(s, t, p0, ca, cb)}
    if k in funcs:
        with np.errstate(all="ignore"):        # inf/nan/int overflow behave as on the GPU, silently
            rgb = funcs[k]()
    else:
        raise ValueError(f"unknown procedural texture kind {kind!r}; expected one of "
                         f"{sorted(KINDS.values())} ({', '.join(KINDS)})")
    out = np.ones((st.shape[0], 4), np.float32)
    out[:, :3] = rgb
    return out
