"""Attribute interpolation from plane equations, the way the driver sets them up.

For each triangle and attribute a, set-up computes (in float32, from the unsnapped
window positions of its corners in set-up order)

    ooa  = 1 / (dx01*dy20 - dy01*dx20)
    dadx = (a0 - a1)*dy20*ooa - (a2 - a0)*dy01*ooa
    dady = (a2 - a0)*dx01*ooa - (a0 - a1)*dx20*ooa
    a_origin = a0 - (dadx*(x0 - 0.5) + dady*(y0 - 0.5))

and a fragment at pixel (px, py) reads fma(dady, py, fma(dadx, px, a_origin)) — the
driver's fused multiply-adds, emulated exactly in float64. Depth and 1/w are
interpolated this way (linear in window space). A perspective-correct attribute is
set up as a/w and divided by the interpolated 1/w per fragment: the lecture's hyperbolic
interpolation lerp(a_A/w_A, a_B/w_B, f) / lerp(1/w_A, 1/w_B, f).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import driver

F32 = np.float32


@dataclass(frozen=True)
class Planes:
    """Per-triangle plane equations for K channels: origin, dadx, dady each (T, K)
    float32, column-major (each channel's T values contiguous)."""

    origin: np.ndarray
    dadx: np.ndarray
    dady: np.ndarray


def plane_setup(window: np.ndarray, values: np.ndarray, pixel_offset: float = 0.5) -> Planes:
    """window (T, 3, 4) float32 corners; values (T, 3, K) float32 per corner -> Planes.

    pixel_offset: what set-up subtracts from the first corner's x, y: 0.5 (pixel centres
    at integer plane coordinates); 0 under multisampling, where the driver evaluates at
    the pixel's corner plus the sample's or the centre's offset (lp_state_setup.c,
    init_args: ``(!key->multisample && key->pixel_center_half) ? 0.5 : 0.0``).

    Computed channel by channel over all triangles: (3, K, T) views, so a ``values``
    array that is a transposed (K, 3, T) block is read in memory order.
    """
    v = values.astype(F32, copy=False).transpose(1, 2, 0)     # (3 corners, K, T)
    return _setup(window, v.shape[1], pixel_offset, lambda a, b, scratch: v[:, :, a:b])


# Triangles per step of a set-up: its dozen scratch rows of this many floats per channel
# stay in the cache (a whole piece's do not, and every pass then goes to memory).
SETUP_CHUNK = 8192


def _setup(window: np.ndarray, C: int, pixel_offset: float, values_of) -> Planes:
    """``plane_setup`` of C channels: ``values_of(a, b, scratch)`` gives triangles a..b's
    (3 corners, C, b - a) float32 values (a view, or written into scratch, a (3, C, b - a)
    array, and returned). Each step is the formula's float32 operation in its order, in
    steps of SETUP_CHUNK triangles written into a few scratch arrays: the triangle's terms
    once for all C channels, then two (C, t) arrays besides the planes' own."""
    w = window.astype(F32, copy=False).transpose(1, 2, 0)     # (3 corners, 4, T)
    T = w.shape[2]
    planes = np.empty((3, C, T), F32)                         # origin, dadx, dady
    step = max(1, min(T, SETUP_CHUNK))
    tri = np.empty((6, step), F32)
    da01 = np.empty((C, step), F32)
    da20 = np.empty((C, step), F32)
    vals = np.empty((3, C, step), F32)
    off = F32(pixel_offset)
    # a sliver whose float area is 0 but whose snapped area is not gets infinite or NaN
    # planes, as in the driver (its depth then reads as 1.0: depth.quantize)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for a in range(0, T, step):
            b = min(T, a + step)
            t = b - a
            va = values_of(a, b, vals[:, :, :t])
            x0, y0 = w[0, 0, a:b], w[0, 1, a:b]
            dx01 = np.subtract(x0, w[1, 0, a:b], out=tri[0, :t])
            dy01 = np.subtract(y0, w[1, 1, a:b], out=tri[1, :t])
            dx20 = np.subtract(w[2, 0, a:b], x0, out=tri[2, :t])
            dy20 = np.subtract(w[2, 1, a:b], y0, out=tri[3, :t])
            ooa = np.multiply(dx01, dy20, out=tri[4, :t])
            ooa -= np.multiply(dy01, dx20, out=tri[5, :t])
            np.divide(F32(1.0), ooa, out=ooa)
            # dx01*ooa, dy01*ooa, dx20*ooa, dy20*ooa: each difference is read only through them
            dx01 *= ooa
            dy01 *= ooa
            dx20 *= ooa
            dy20 *= ooa
            xo = np.subtract(x0, off, out=tri[4, :t])
            yo = np.subtract(y0, off, out=tri[5, :t])
            origin, dadx, dady = planes[:, :, a:b]
            d01, d20 = da01[:, :t], da20[:, :t]
            np.subtract(va[0], va[1], out=d01)
            np.subtract(va[2], va[0], out=d20)
            np.multiply(d01, dy20, out=dadx)                  # dadx = da01*dy20_ooa - da20*dy01_ooa
            dadx -= np.multiply(d20, dy01, out=origin)
            np.multiply(d20, dx01, out=dady)                  # dady = da20*dx01_ooa - da01*dx20_ooa
            dady -= np.multiply(d01, dx20, out=origin)
            np.multiply(dadx, xo, out=origin)                 # a0 - (dadx*xo + dady*yo)
            origin += np.multiply(dady, yo, out=d01)
            np.subtract(va[0], origin, out=origin)
    origin, dadx, dady = planes
    return Planes(origin.T, dadx.T, dady.T)


@dataclass(frozen=True)
class Runs:
    """Fragments grouped in runs along rows: run r is ``length[r]`` fragments of triangle
    ``tri[r]`` in the row of plane coordinate ``y[r]`` (float64), one after another in the
    fragment arrays. A run's triangle and row are read once for all its fragments
    (``evaluate_runs``); a length may be 0."""

    tri: np.ndarray
    y: np.ndarray
    length: np.ndarray
    # (n,) int64 the run of each fragment, or None. Given, a run's values reach its fragments
    # through it by np.take, which releases the GIL; np.repeat holds it throughout, and beside
    # other threads (``parallel.shared``) that serialised the whole shading (2 threads at
    # 1024²-2048²: 0.86-1.02x one thread's speed for 1.3-1.6x its CPU, with the index 0.96-1.16x)
    index: np.ndarray | None = None

    def fragment_tri(self) -> np.ndarray:
        return np.repeat(self.tri, self.length) if self.index is None else np.take(self.tri, self.index)


def evaluate(planes: Planes, tri: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Plane values at pixels: tri, x, y (n,) -> (n, K) float32 (column-major).

    The two fused multiply-adds in float64: the float32 operands' products are exact
    there, so rounding each sum to float32 gives the fused result.
    """
    fx = x.astype(np.float64, copy=False)
    fy = y.astype(np.float64, copy=False)
    K = planes.origin.shape[1]
    out = np.empty((K, len(tri)), F32)
    with np.errstate(invalid="ignore", over="ignore"):     # the NaN planes of plane_setup
        for k in range(K):
            _fma_pair(np.take(planes.dadx[:, k], tri) * fx, np.take(planes.origin[:, k], tri),
                      np.take(planes.dady[:, k], tri) * fy, out[k])
    return out.T


def _fma_pair(dadx_x: np.ndarray, origin, dady_y: np.ndarray, out: np.ndarray) -> None:
    """out (float32) = fma(dady, y, fma(dadx, x, origin)) from the exact float64 products
    dadx*x and dady*y (both overwritten) and origin: each sum rounded to float32. Where the
    driver does not fuse (``driver.current()``), each product is rounded to float32 first."""
    if not driver.current().fused:
        _round_to_f32(dadx_x)
        _round_to_f32(dady_y)
    dadx_x += origin
    inner = dadx_x.astype(F32)                  # the inner fma, rounded to float32
    dady_y += inner
    np.copyto(out, dady_y, casting="same_kind")


def _round_to_f32(a: np.ndarray) -> None:
    """Round float64 values to float32 in place (products of two float32s, exact in float64:
    the float32 product; a float32 sum of two such values computed in float64 then rounds
    once more to the float32 sum, double rounding being harmless at 53 against 24 bits)."""
    np.copyto(a, a.astype(F32))


def _run_terms(planes: Planes, runs: Runs):
    """Per channel and run: dadx, origin and the exact dady*y, float64 (K, R) each."""
    K = planes.origin.shape[1]
    terms = np.empty((3, K, len(runs.tri)), np.float64)
    for i, plane in enumerate((planes.dadx, planes.origin, planes.dady)):
        # all K channels in one gather ((K, T) rows contiguous, as set up), not one call each
        terms[i] = np.take(plane.T, runs.tri, axis=1)
    dadx, origin, dady_y = terms
    dady_y *= runs.y.astype(np.float64, copy=False)
    return dadx, origin, dady_y


def evaluate_runs(planes: Planes, runs: Runs, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``evaluate`` at fragments given by runs (``Runs``) and their x (n,) -> (n, K) float32
    (column-major; into ``out``, an (n, K) float32 array with contiguous columns, if given).

    The same values bit for bit as ``evaluate(planes, runs.fragment_tri(), x, y)``: the
    per-triangle terms and dady*y (exact in float64) are gathered once per run and repeated
    over its fragments, instead of gathered per fragment.
    """
    fx = x.astype(np.float64, copy=False)
    K = planes.origin.shape[1]
    if out is None:
        out = np.empty((len(fx), K), F32, order="F")
    dadx, origin, dady_y = _run_terms(planes, runs)
    inner = np.empty(len(fx), F32)
    expand = _expander(runs, len(fx))
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(K):
            _run_channel(dadx[k], origin[k], dady_y[k], expand, fx, inner, out[:, k])
    return out


# Below this many fragments per run on average, a run's terms are taken per fragment through
# its run index (np.take, ~1 ns a value) rather than repeated (np.repeat costs a few ns per run).
SHORT_RUNS = 12


def _expander(runs: Runs, n: int):
    """A function (R,) per-run values, slot (0 or 1) -> (n,) the values of the runs' fragments.

    Gathered through a run index, they are written into one of two (n,) float64 arrays
    (slot), reused from call to call (np.take with out= and mode="wrap": the index is made
    here or by the caller from the runs, so in range, where wrapping changes nothing and
    costs less than clipping or checking, 25 against 40-50 us a 2^16 gather; a gather into
    an array it is given costs a fifth less than into a new one); np.repeat makes a new array."""
    if runs.index is not None:
        index = runs.index
    elif n < SHORT_RUNS * len(runs.length):
        index = np.repeat(np.arange(len(runs.length)), runs.length)
    else:
        return lambda values, slot: np.repeat(values, runs.length)
    scratch = (np.empty(n), np.empty(n))
    return lambda values, slot: np.take(values, index, out=scratch[slot], mode="wrap")


def _run_channel(dadx, origin, dady_y, expand, fx, inner, out) -> None:
    """``_fma_pair`` of one channel from its per-run terms (R,) float64, expanded to the
    runs' fragments by ``expand`` (``_expander``); inner (n,) float32 a scratch array, out
    (n,) float32."""
    fused = driver.current().fused
    a = expand(dadx, 0)
    a *= fx
    if not fused:
        _round_to_f32(a)
    a += expand(origin, 1)
    np.copyto(inner, a, casting="same_kind")         # the inner fma, rounded to float32
    b = expand(dady_y, 1)
    if not fused:
        _round_to_f32(b)
    b += inner
    np.copyto(out, b, casting="same_kind")


def perspective_planes(window: np.ndarray, values: np.ndarray, pixel_offset: float = 0.5) -> Planes:
    """The planes of a perspective-correct interpolation of ``values`` (T, 3, K): a/w for
    each channel and 1/w itself (K + 1 channels), for ``evaluate_perspective``."""
    return depth_and_perspective_planes(window, values, pixel_offset, depth=False)[1]


def depth_and_perspective_planes(window: np.ndarray, values: np.ndarray | None, pixel_offset: float = 0.5,
                                 depth: bool = True) -> tuple[Planes | None, Planes | None]:
    """(the screen-linear plane of window z, ``perspective_planes`` of ``values``) of the
    triangles window (T, 3, 4), set up together: the same floats as two set-ups, each
    triangle's terms computed once. values None: no perspective planes; depth False: no
    depth plane. A ``values`` array that is a transposed (K, 3, T) block is read in memory
    order."""
    K = 0 if values is None else values.shape[2]
    z = 1 if depth else 0
    C = z + (K + 1 if values is not None else 0)
    win_t = window.transpose(1, 2, 0)                         # (3 corners, 4, T)
    vals_t = None if values is None else values.transpose(1, 2, 0)   # (3 corners, K, T)

    def stack(a, b, out):
        """The set-up's channels of triangles a..b, into out (3, C, b - a)."""
        oow = win_t[:, 3, a:b]
        if depth:
            out[:, 0] = win_t[:, 2, a:b]
        if vals_t is not None:
            np.multiply(vals_t[:, :, a:b], oow[:, None], out=out[:, z:z + K])
            out[:, z + K] = oow
        return out
    planes = _setup(window, C, pixel_offset, stack)
    part = lambda a, b: Planes(planes.origin[:, a:b], planes.dadx[:, a:b], planes.dady[:, a:b])  # noqa: E731
    return (part(0, 1) if depth else None), (part(z, C) if values is not None else None)


def evaluate_perspective(planes: Planes, tri: np.ndarray, x: np.ndarray, y: np.ndarray,
                         out: np.ndarray | None = None, runs: Runs | None = None) -> np.ndarray:
    """``perspective_planes`` at fragments -> (n, K) float32: (a/w) / (1/w) (into ``out``,
    an (n, K) float32 array, if given: column-major, each column is written in place).

    runs: the fragments as ``Runs`` (then tri and y are not read), the same values from
    fewer gathers (``evaluate_runs``)."""
    K = planes.origin.shape[1] - 1
    n = len(x)
    if out is None:
        out = np.empty((n, K), F32, order="F")
    fx = x.astype(np.float64, copy=False)
    oow = np.empty(n, F32)
    if runs is None:
        fy = y.astype(np.float64, copy=False)

        def channel(k, o):
            _fma_pair(np.take(planes.dadx[:, k], tri) * fx, np.take(planes.origin[:, k], tri),
                      np.take(planes.dady[:, k], tri) * fy, o)
    else:
        dadx, origin, dady_y = _run_terms(planes, runs)
        inner = np.empty(n, F32)
        expand = _expander(runs, n)

        def channel(k, o):
            _run_channel(dadx[k], origin[k], dady_y[k], expand, fx, inner, o)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        channel(K, oow)
        recip = np.divide(F32(1.0), oow, out=oow)
        for k in range(K):
            column = out[:, k]
            channel(k, column)
            column *= recip
    return out


def interpolate(window: np.ndarray, values: np.ndarray, tri: np.ndarray, x: np.ndarray,
                y: np.ndarray, perspective: bool = True, pixel_offset: float = 0.5) -> np.ndarray:
    """Per-corner ``values`` (T, 3, K) interpolated at fragments (tri, x, y) -> (n, K).

    perspective=True: hyperbolic (GLSL ``smooth``); False: screen-linear (``noperspective``).
    x, y are plane coordinates: integer pixels with the default ``pixel_offset`` (see
    ``plane_setup``), pixel + 0.5 or pixel + sample position with ``pixel_offset=0``.
    """
    if not perspective:
        return evaluate(plane_setup(window, values, pixel_offset), tri, x, y)
    # a/w for each channel and 1/w itself, set up and evaluated together
    return evaluate_perspective(perspective_planes(window, values, pixel_offset), tri, x, y)
