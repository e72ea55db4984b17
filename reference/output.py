"""Output: the framebuffer quantised to 8-bit colour and read back top row first.

The driver converts a float colour to 8 bits as rint(clamp(c, 0, 1) * 255) in float32
(rounding half to even); alpha is 255 where a fragment was written, 0 elsewhere.
"""
from __future__ import annotations

import sys

import numpy as np

from . import parallel
from .depth import to_window_depth

F32 = np.float32


def quantize_color(c: np.ndarray) -> np.ndarray:
    """(n, 3) (or any shape) float colours -> uint8 of that shape."""
    # fmax/fmin drop a NaN colour (only from vertices exactly on the eye plane, w = 0,
    # which clipping then cuts away) to 0, like the driver's min/max clamp does.
    c = np.fmin(np.fmax(c.astype(F32, copy=False), F32(0)), F32(1))
    return np.rint(c * F32(255)).astype(np.uint8)


def pack_rgba(c: np.ndarray, alpha: int) -> np.ndarray:
    """(n, 3) float colours -> (n,) uint32 holding the RGBA8 bytes in memory order."""
    if sys.byteorder != "little":
        rgba = np.empty((len(c), 4), np.uint8)
        rgba[:, :3] = quantize_color(c)
        rgba[:, 3] = alpha
        return rgba.view(np.uint32)[:, 0]
    # all three channels in each call (a column-major colour is read in memory order), in
    # place where it can be: 10 NumPy calls of 3n values, not 27 of n, whose fixed cost held
    # the GIL for a third of the time on a 2^16-fragment block (quantize_color's arithmetic)
    q = np.fmax(c.astype(F32, copy=False), F32(0))
    np.fmin(q, F32(1), out=q)
    q *= F32(255)
    np.rint(q, out=q)
    q = q.astype(np.uint32)          # whole numbers 0..255 (fmax/fmin dropped a NaN to 0)
    q[:, 1] <<= 8
    q[:, 2] <<= 16
    packed = np.bitwise_or(q[:, 0], q[:, 1])
    packed |= q[:, 2]
    packed |= np.uint32(alpha << 24)
    return packed


def pack_pixel(rgb, alpha: int) -> np.uint32:
    """One colour (3,) -> its RGBA8 uint32, as ``pack_rgba`` packs each of many: the
    background of every frame, in 4 us where pack_rgba's channel loop of a dozen NumPy calls
    takes 15 (50-80 in a render, its code out of the caches)."""
    q = quantize_color(np.asarray(rgb, F32).reshape(3))
    return np.array([q[0], q[1], q[2], alpha], np.uint8).view(np.uint32)[0]


def resolve(fb):
    """The framebuffer -> (H, W, 4) uint8 colour and (H, W) float32 depth, top row first."""
    h, w = fb.height, fb.width
    color = fb.rgba.view(np.uint8).reshape(h, w, 4)[::-1]
    depth_img = np.empty(h * w, F32)

    def block(a, b):        # blocks over the threads (one up to 512²): a 2 MB int64 temporary at most
        to_window_depth(fb.depth.depth(a, b), out=depth_img[a:b])

    parallel.run_blocks(block, parallel.fragment_blocks(h * w, 4 * parallel.BLOCK_FRAGMENTS))
    return color, depth_img.reshape(h, w)[::-1]
