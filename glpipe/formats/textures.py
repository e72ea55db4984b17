"""Image textures: files read with Pillow into float32 texels, nothing from OpenGL.

Texel values are the file's values divided by the format's maximum (the lecture's
``tex = col / max``): 255 for 8-bit images, 65535 for 16-bit greyscale. Rows are stored
bottom row first, so s = x / x_max and t = y / y_max with (0, 0) at the image's
bottom-left corner, as in OpenGL. Greyscale images repeat their value in R, G and B;
images without alpha get alpha 1. (Pillow reads 16-bit *colour* PNGs as 8-bit RGB, so
those lose their low byte; 16-bit greyscale keeps all 16 bits.)
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from glpipe.errors import SceneError
from glpipe.formats.inputs import check_regular, open_input

# Refuse before decoding: a 16k x 16k texture is 4 GiB as float32 RGBA.
MAX_TEXTURE_PIXELS = 64 * 1024 * 1024

_cache: dict = {}


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file -> (H, W, 4) float32 texels in [0, 1], row 0 = bottom.

    Cached per path and modification time.
    """
    from PIL import Image

    p = Path(path)
    shown = _printable(str(p))
    # a FIFO or device would block Pillow's open forever: only regular files, by absolute path
    check_regular(p, "texture image", SceneError)
    try:
        st = p.stat()
    except (OSError, ValueError):               # ValueError: a NUL in the name
        raise SceneError(f"texture image {shown} not found") from None
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    hit = _cache.get(key)
    if hit is not None:
        return hit
    try:
        with open_input(p, "texture image", "rb", SceneError) as f, Image.open(f) as im:
            w, h = im.size
            if w * h > MAX_TEXTURE_PIXELS:
                raise SceneError(f"texture image {shown} is {w}x{h} pixels, more than the "
                                 f"{MAX_TEXTURE_PIXELS} glpipe accepts; scale it down")
            texels = _to_float(im)
    except SceneError:
        raise
    except Exception as e:  # Pillow raises many types for corrupt or unsupported files
        raise SceneError(f"texture image {shown} cannot be read: {e}") from None
    texels = np.ascontiguousarray(texels[::-1])
    texels.setflags(write=False)
    if len(_cache) > 64:
        _cache.clear()
    _cache[key] = texels
    return texels


def texels_from_pil(im) -> np.ndarray:
    """A Pillow image already in memory (a glTF's texture) as ``load_image`` makes texels:
    (H, W, 4) float32 in [0, 1], row 0 = bottom, read-only."""
    w, h = im.size
    if w * h > MAX_TEXTURE_PIXELS:
        raise SceneError(f"texture image of {w}x{h} pixels, more than the {MAX_TEXTURE_PIXELS} "
                         "glpipe accepts; scale it down")
    texels = np.ascontiguousarray(_to_float(im)[::-1])
    texels.setflags(write=False)
    return texels


def _printable(name: str) -> str:
    """A path as a message can show it (names read with surrogateescape included)."""
    try:
        return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:
        return name.encode("utf-8", "backslashreplace").decode("utf-8")


def _to_float(im) -> np.ndarray:
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        a = np.asarray(im, dtype=np.uint16).astype(np.float32) / np.float32(65535)
        return _grey(a)
    if mode == "I":
        a = np.asarray(im, dtype=np.int32).astype(np.float32) / np.float32(65535)
        return _grey(np.clip(a, 0, 1))
    if mode == "F":
        return _grey(np.clip(np.asarray(im, dtype=np.float32), 0, 1))
    if mode in ("1", "L", "LA"):
        im = im.convert("LA")
        a = np.asarray(im, dtype=np.float32) / np.float32(255)
        out = np.empty(a.shape[:2] + (4,), np.float32)
        out[..., :3] = a[..., :1]
        out[..., 3] = a[..., 1]
        return out
    return np.asarray(im.convert("RGBA"), dtype=np.float32) / np.float32(255)


def _grey(a: np.ndarray) -> np.ndarray:
    out = np.ones(a.shape + (4,), np.float32)
    out[..., :3] = a[..., None]
    return out
