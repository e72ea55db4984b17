"""Output: the framebuffer quantised to 8-bit colour and read back top row first.

The driver converts a float colour to 8 bits as rint(clamp(c, 0, 1) * 255) in float32
(rounding half to even); alpha is 255 where a fragment was written, 0 elsewhere.
"""
from __future__ import annotations

import numpy as np

from .depth import to_window_depth

F32 = np.float32


def quantize_color(c: np.ndarray) -> np.ndarray:
    # A NaN colour (only from vertices exactly on the eye plane, w = 0, which clipping
    # then cuts away) is written as 0, like the driver's min/max clamp does.
    c = np.nan_to_num(c.astype(F32), nan=0.0)
    c = np.clip(c, F32(0), F32(1))
    return np.rint(c * F32(255)).astype(np.uint8)


def resolve(fb):
    h, w = fb.height, fb.width
    rgba = np.empty((h * w, 4), np.uint8)
    rgba[:, :3] = quantize_color(fb.color)
    rgba[:, 3] = np.where(fb.drawn, 255, 0)
    color = rgba.reshape(h, w, 4)[::-1]
    depth_img = to_window_depth(fb.zbuf).reshape(h, w)[::-1]
    return color, depth_img
