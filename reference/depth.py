"""Depth-buffer hidden-surface removal: the z-buffer algorithm, vectorised.

Window depth is quantised like a 24-bit depth buffer (round(z * (2^24 - 1)), computed in
float32 and rounded half to even, as the driver converts it) and compared as integers.
Within one draw, the fragments of a pixel are resolved without a per-fragment loop: the
pixel keeps the smallest (depth, draw order) key for ``less`` — the first of equally
near fragments wins, as when they arrive in order — and the smallest depth with the
largest order for ``lequal``. Against the buffer a fragment passes with < or <=.
"""
from __future__ import annotations

import numpy as np

F32 = np.float32
DEPTH_BITS = 24
DEPTH_MAX = (1 << DEPTH_BITS) - 1
_ORDER_BITS = 39


def quantize(z_window: np.ndarray) -> np.ndarray:
    """Window depth in [0, 1] (float32) -> unsigned 24-bit depth-buffer value (int64).

    Clamped min first, then max, as llvmpipe does (lp_state_fs.c, lp_build_depth_clamp;
    gallivm's lp_build_clamp is max(min(z, 1), 0), and SSE's min returns its second
    operand when one is NaN), so a NaN depth — a triangle whose float area is 0 while its
    snapped area is not, the plane equations then divide by zero — reads as 1.0.
    """
    z = np.fmin(z_window.astype(F32, copy=False), F32(1))
    np.fmax(z, F32(0), out=z)       # in place: one float32 temporary per fragment, not four
    z *= F32(DEPTH_MAX)
    return np.rint(z, out=z).astype(np.int64)


def to_window_depth(zq: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """24-bit depth values -> float32 window depth, as glReadPixels returns them: the
    correctly rounded zq / (2^24 - 1) (into ``out``, a float32 array, if given). One float32
    division gives it (zq < 2^24 converts exactly), the very bits of rounding the float64
    quotient to float32 (a double rounding through 53 >= 2*24 + 2 bits is innocuous for
    division; tests/test_reference_fixed_costs.py checks all 2^24 values), in one pass with
    no temporary."""
    return np.divide(zq, F32(DEPTH_MAX), out=out, dtype=F32, casting="unsafe")


KEY_NONE = np.iinfo(np.int64).max


def resolve(pixel: np.ndarray, zq: np.ndarray, order: np.ndarray, zbuf: np.ndarray,
            func: str = "less", scratch: np.ndarray | None = None) -> np.ndarray:
    """Indices of the fragments that are visible after this draw.

    pixel: (n,) flat pixel index; zq: (n,) quantised depth; order: (n,) draw order of
    each fragment's triangle (< 2^39); zbuf: (H*W,) int64 depth buffer, updated in place.
    scratch: an (H*W,) int64 array filled with KEY_NONE to use for the per-pixel keys
    (it is left so again), instead of a new one per call.
    Returns one fragment index per pixel whose depth test passed.

    Fragments may come in pieces of a draw, one call each, provided every piece's
    triangles precede the next piece's in draw order: the first of equally near
    fragments still wins for ``less`` (a later piece needs a strictly nearer one), the
    last for ``lequal``.
    """
    if len(pixel) == 0:
        return np.zeros(0, np.int64)
    rank = order if func == "less" else ((1 << _ORDER_BITS) - 1 - order)
    key = (zq << _ORDER_BITS) | rank
    del rank
    best = np.full(zbuf.shape, KEY_NONE, np.int64) if scratch is None else scratch
    np.minimum.at(best, pixel, key)
    # the same triangle covers a pixel once, so (pixel, key) identifies one fragment
    idx = np.flatnonzero(np.take(best, pixel) == key)
    del key
    if scratch is not None:
        scratch[pixel] = KEY_NONE
    z, p = np.take(zq, idx), np.take(pixel, idx)
    passed = np.flatnonzero(z < np.take(zbuf, p) if func == "less" else z <= np.take(zbuf, p))
    zbuf[np.take(p, passed)] = np.take(z, passed)
    return np.take(idx, passed)


# The single-sample frame buffer keeps its depth as one int64 key per pixel, the buffer's
# depth above _ORDER_BITS bits of rank: (zq << _ORDER_BITS) | rank. A fragment's key is made
# the same way from its draw order, so keeping each pixel's smallest key (``resolve_keys``,
# as ``np.minimum.at`` of the fragments' keys into the buffer would) is the depth test and the
# resolve of equally near fragments at once, whatever the order of the fragments within the
# call (the keys of one pixel are all distinct), and a fragment is visible after it when the
# buffer holds its own key. Which of equally near fragments wins goes by the rank: under
# "less" rank = order + 1, so the first one drawn wins and one as near as the buffer
# (whose rank is at most an earlier fragment's, or 0) fails; under "lequal"
# rank = 2^39 - 2 - order, so the last one wins and one as near as the buffer (rank at
# least a later order's, or 2^39 - 1) passes. Before a draw whose function differs from the one the keys
# were made for, every pixel's rank is set to that function's neutral value
# (``KeyDepthBuffer.use``): the depth stays, the draw order of earlier draws no longer
# matters, as in the driver's buffer.
_RANK_MASK = (1 << _ORDER_BITS) - 1
MAX_ORDER = (1 << _ORDER_BITS) - 3          # orders 0..MAX_ORDER keep ranks off the neutral ones
_NEUTRAL_RANK = {"less": 0, "lequal": _RANK_MASK}


def key_ranks(order: np.ndarray, func: str) -> np.ndarray:
    """(n,) draw orders (<= MAX_ORDER) -> (n,) int64 ranks of ``func``'s keys."""
    order = np.asarray(order, np.int64)
    return order + 1 if func == "less" else (_RANK_MASK - 1) - order


def fragment_keys(zq: np.ndarray, rank: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(n,) quantised depth and rank -> (n,) int64 keys (in ``out`` if given; zq may be it)."""
    key = np.left_shift(zq, _ORDER_BITS, out=out)
    key |= rank
    return key


class KeyDepthBuffer:
    """The 24-bit depth buffer as keys (H*W,) int64, cleared to 1.0."""

    def __init__(self, n: int, clear: tuple[int, int] | None = None):
        """clear: (a, b), only keys a..b are cleared, the others left unset (see
        ``render.FrameBuffer``); None: all of them."""
        self.func = "less"
        cleared = (DEPTH_MAX << _ORDER_BITS) | _NEUTRAL_RANK["less"]
        if clear is None:
            self.keys = np.full(n, cleared, np.int64)
        else:
            self.keys = np.empty(n, np.int64)
            self.keys[clear[0]:clear[1]] = cleared

    def use(self, func: str) -> None:
        """Make the keys ``func``'s, before a draw with that depth function."""
        if func != self.func:
            self.keys &= ~_RANK_MASK
            self.keys |= _NEUTRAL_RANK[func]
            self.func = func

    def depth(self, a: int = 0, b: int | None = None) -> np.ndarray:
        """The quantised depth of pixels a..b (int64)."""
        return self.keys[a:b] >> _ORDER_BITS

    def write_depth(self, pixel: np.ndarray, zq: np.ndarray) -> None:
        """Set the depth of ``pixel`` (distinct) to ``zq``, with the neutral rank of the keys'
        function: a later fragment as near passes or fails as against the driver's buffer
        (``reference.blend``, which depth-tests fragments one layer at a time)."""
        self.keys[pixel] = (zq << _ORDER_BITS) | _NEUTRAL_RANK[self.func]


# Rounds of ``resolve_keys``' scatter (on threads) before the pixels still contested go to
# ``np.minimum.at``: each round settles at least the pixels whose fragments in the call are
# one more than the rounds so far, so scenes without deep stacks of overlapping fragments in
# one block (closed meshes, back faces culled or behind) take one or two.
SCATTER_ROUNDS = 4


def resolve_keys(pixel: np.ndarray, key: np.ndarray, keys: np.ndarray,
                 shared: bool = False) -> np.ndarray:
    """Depth-test fragments (pixel, key) against the buffer ``keys`` (updated in place) ->
    indices, ascending, of the fragments that hold their pixel after the call.

    A draw's fragments may come in any pieces, in any order: the buffer ends the same.
    The visible ones of a piece are those that hold their pixel so far (a later piece may
    take it), so writing their colour after each piece leaves the final holder's colour.

    shared: other threads run meanwhile (``parallel.shared``). ``np.minimum.at`` holds the
    GIL throughout (a quarter of the fragments' GIL-held time at 2048²), so the buffer is
    then brought to what it leaves with calls that release it, for some 30 % more work:
    each fragment writes the smaller of its key and its pixel's, one write per pixel lands
    (whichever: any order of the writes will do), and the fragments nearer still than the
    key that landed are written again until none is (a pixel's keys are distinct: a
    triangle covers a pixel once and its rank is in the key), a strictly decreasing key per
    pixel each round; after SCATTER_ROUNDS rounds the pixels still contested (stacks of
    overlapping fragments in one block) go to ``np.minimum.at``.
    """
    if not shared:
        np.minimum.at(keys, pixel, key)
        return np.flatnonzero(np.take(keys, pixel) == key)
    write = np.take(keys, pixel)
    np.minimum(key, write, out=write)
    keys[pixel] = write
    held = np.take(keys, pixel, out=write, mode="clip")   # the indices were checked by the first take
    again = key < held
    if not again.any():
        return np.flatnonzero(held == key)          # one round: what landed is final
    again = np.flatnonzero(again)
    p, k = np.take(pixel, again), np.take(key, again)
    for _ in range(SCATTER_ROUNDS - 1):
        keys[p] = k
        again = np.flatnonzero(k < np.take(keys, p))
        if len(again) == 0:
            break
        p, k = np.take(p, again), np.take(k, again)
    else:
        np.minimum.at(keys, p, k)
    return np.flatnonzero(np.take(keys, pixel) == key)
