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
    z = np.fmax(np.fmin(z_window.astype(F32), F32(1)), F32(0))
    return np.rint(z * F32(DEPTH_MAX)).astype(np.int64)


def to_window_depth(zq: np.ndarray) -> np.ndarray:
    """24-bit depth values -> float32 window depth, as glReadPixels returns them."""
    return (zq.astype(np.float64) / DEPTH_MAX).astype(F32)


def resolve(pixel: np.ndarray, zq: np.ndarray, order: np.ndarray, zbuf: np.ndarray,
            func: str = "less") -> np.ndarray:
    """Indices of the fragments that are visible after this draw.

    pixel: (n,) flat pixel index; zq: (n,) quantised depth; order: (n,) draw order of
    each fragment's triangle (< 2^39); zbuf: (H*W,) int64 depth buffer, updated in place.
    Returns one fragment index per pixel whose depth test passed.
    """
    if len(pixel) == 0:
        return np.zeros(0, np.int64)
    rank = order if func == "less" else ((1 << _ORDER_BITS) - 1 - order)
    key = (zq << _ORDER_BITS) | rank
    best = np.full(zbuf.shape, np.iinfo(np.int64).max, np.int64)
    np.minimum.at(best, pixel, key)
    # the same triangle covers a pixel once, so (pixel, key) identifies one fragment
    idx = np.flatnonzero(np.take(best, pixel) == key)
    z, p = np.take(zq, idx), np.take(pixel, idx)
    passed = np.flatnonzero(z < np.take(zbuf, p) if func == "less" else z <= np.take(zbuf, p))
    zbuf[np.take(p, passed)] = np.take(z, passed)
    return np.take(idx, passed)
