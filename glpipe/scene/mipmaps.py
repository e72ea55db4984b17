"""Mip chains: glpipe's own, built in NumPy, so that both backends sample the same levels.

glpipe never asks the driver to generate mipmaps: Mesa's glGenerateMipmap is a blit through
the driver (st_gen_mipmap.c -> util_gen_mipmap) whose filter the GL specification does not
fix. The chain is built here (or given by the user) and uploaded level by level; the
reference samples these very arrays.

Level sizes are GL's: level k+1 is max(1, floor(w_k / 2)) x max(1, floor(h_k / 2)), down to
1 x 1 (GL 4.6 §8.14.3, texture completeness).

``box_chain`` builds level k+1 from level k with a 2x2 box on the float32 texels (glpipe
uploads textures as RGBA32F, so the levels are float32 too, not unorm8):

    L[k+1][j, i] = ((L[k][2j, 2i] + L[k][2j, 2i+1]) + (L[k][2j+1, 2i] + L[k][2j+1, 2i+1])) * 0.25

each sum and the product rounded to float32 in that order (a sum of four values in [0, 1]
is at most 4, so the product by 0.25 is exact: one rounding per sum). Odd sizes: the floor
halving drops the last column (row) of an odd-width (odd-height) level, the 2x2 box of the
others is unchanged; a dimension that is already 1 stays 1, and its two taps are the same
texel (the box is then 2x1 or 1x2, still weighted 1/4 per tap: each texel counted twice).
"""
from __future__ import annotations

import numpy as np

from glpipe.errors import SceneError

F32 = np.float32


def level_sizes(width: int, height: int) -> list[tuple[int, int]]:
    """[(w, h)] of every level of a complete chain, level 0 first, down to (1, 1)."""
    sizes = [(int(width), int(height))]
    while sizes[-1] != (1, 1):
        w, h = sizes[-1]
        sizes.append((max(1, w // 2), max(1, h // 2)))
    return sizes


def box_level(texels: np.ndarray) -> np.ndarray:
    """The next level of (H, W, C) float32 texels by the 2x2 box of the module docstring."""
    a = np.asarray(texels, F32)
    h, w = a.shape[:2]
    h2, w2 = max(1, h // 2), max(1, w // 2)
    # the two taps along each axis: 2i and 2i+1, or the one texel twice for a size of 1
    ys = (np.arange(h2) * 2, np.arange(h2) * 2 + (1 if h > 1 else 0))
    xs = (np.arange(w2) * 2, np.arange(w2) * 2 + (1 if w > 1 else 0))
    top = (a[ys[0]][:, xs[0]] + a[ys[0]][:, xs[1]]).astype(F32)
    bottom = (a[ys[1]][:, xs[0]] + a[ys[1]][:, xs[1]]).astype(F32)
    return np.ascontiguousarray(((top + bottom).astype(F32) * F32(0.25)).astype(F32))


def box_chain(image: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every level of ``image`` (H, W, C) float32, level 0 (the image itself) first."""
    levels = [np.ascontiguousarray(image, F32)]
    while levels[-1].shape[:2] != (1, 1):
        levels.append(box_level(levels[-1]))
    return tuple(levels)


def given_chain(source: str, image: np.ndarray, mipmaps) -> tuple[np.ndarray, ...]:
    """Level 0 ``image`` and the user's levels 1..n (``mipmaps``: (H, W, 4) arrays), checked:
    each must be half the last (GL's floor halving, at least 1), and the chain must reach
    1 x 1 (a complete texture; glpipe does not fill in the rest)."""
    from glpipe.scene.model import check_texel_range, texel_array
    levels = [image]
    want = level_sizes(image.shape[1], image.shape[0])
    for k, m in enumerate(mipmaps, start=1):
        a = texel_array(m, f"texture.mipmaps: level {k} of {source!r}")
        if k >= len(want):
            raise SceneError(f"texture.mipmaps: {source!r} has {len(mipmaps)} levels after level 0, but "
                             f"its chain ends at 1x1 after {len(want) - 1}; drop the extra levels")
        w, h = want[k]
        if a.ndim != 3 or a.shape[2] != 4 or a.shape[:2] != (h, w):
            raise SceneError(f"texture.mipmaps: level {k} of {source!r} must be {w}x{h} (half of level "
                             f"{k - 1}, {want[k - 1][0]}x{want[k - 1][1]}, rounded down), got "
                             f"{'x'.join(map(str, a.shape[1::-1][:2])) if a.ndim >= 2 else a.shape}"
                             + ("" if a.ndim == 3 and a.shape[2] == 4 else f" (shape {a.shape}, want (H, W, 4))"))
        check_texel_range(a, f"texture.mipmaps: level {k} of {source!r}")
        levels.append(a)
    if len(levels) != len(want):
        raise SceneError(f"texture.mipmaps: {source!r} gives levels 1..{len(levels) - 1} but a complete "
                         f"chain has {len(want) - 1} (down to 1x1: "
                         f"{', '.join(f'{w}x{h}' for w, h in want[len(levels):])} missing); give them all, "
                         "or leave mipmaps out for glpipe's 2x2 box chain")
    return tuple(levels)
