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
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from glpipe.errors import SceneError
from glpipe.formats.inputs import check_regular, image_read_problem, open_input

# Refuse before decoding: a 16k x 16k texture is 4 GiB as float32 RGBA.
MAX_TEXTURE_PIXELS = 64 * 1024 * 1024

# Decoded images are kept, most recently used first, up to this many bytes of texels
# (float32 RGBA: 16 bytes a pixel, so 512 MiB holds one 5792² image or 32 of 1024²). An
# image bigger than the budget is not kept. $GLPIPE_TEXTURE_CACHE_MB or
# ``set_cache_budget`` changes it; 0 turns the cache off.
DEFAULT_CACHE_BYTES = 512 * 2**20
CACHE_ENV = "GLPIPE_TEXTURE_CACHE_MB"

_cache: "OrderedDict[tuple, np.ndarray]" = OrderedDict()
_cache_lock = threading.Lock()
_budget: int | None = None          # set_cache_budget's value; None: the environment's


def set_cache_budget(nbytes: int | None) -> None:
    """Keep at most ``nbytes`` of decoded texels (None: $GLPIPE_TEXTURE_CACHE_MB, else
    512 MiB). Evicts at once what no longer fits."""
    global _budget
    if nbytes is not None and (isinstance(nbytes, bool) or not isinstance(nbytes, int) or nbytes < 0):
        raise SceneError(f"the texture cache budget must be a whole number of bytes >= 0, got {nbytes!r}")
    _budget = nbytes
    with _cache_lock:
        _evict(cache_budget())


def cache_budget() -> int:
    """The texture cache's byte budget now."""
    if _budget is not None:
        return _budget
    raw = os.environ.get(CACHE_ENV)
    if raw is None or raw.strip() == "":
        return DEFAULT_CACHE_BYTES
    try:
        mb = float(raw)
    except ValueError:
        mb = -1.0
    if not (0 <= mb < 2**40):
        raise SceneError(f"${CACHE_ENV} = {raw[:40]!r} is not a size in MiB; set it to a number "
                         "such as 512 (0 turns the texture cache off)")
    return int(mb * 2**20)


def cache_bytes() -> int:
    """Bytes of texels the cache holds now."""
    with _cache_lock:
        return sum(a.nbytes for a in _cache.values())


def clear_cache() -> None:
    with _cache_lock:
        _cache.clear()


def _evict(budget: int) -> None:
    total = sum(a.nbytes for a in _cache.values())
    while _cache and total > budget:
        _, old = _cache.popitem(last=False)
        total -= old.nbytes


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file -> (H, W, 4) float32 texels in [0, 1], row 0 = bottom.

    Cached (see ``DEFAULT_CACHE_BYTES``) per file: its path, device, inode, size,
    modification and status-change times, so a file replaced by another of the same size
    and modification time (``cp -p``, ``tar x``, ``rsync -t``) is read again.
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
    key = (str(p.resolve()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    budget = cache_budget()
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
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
        raise SceneError(f"texture image {shown} cannot be read: {image_read_problem(p, e)}; "
                         "save a PNG, JPEG or other image Pillow reads there, or name another "
                         "file") from None
    texels.setflags(write=False)
    if texels.nbytes <= budget:
        with _cache_lock:
            _cache[key] = texels
            _cache.move_to_end(key)
            _evict(budget)
    return texels


def texels_from_pil(im) -> np.ndarray:
    """A Pillow image already in memory (a glTF's texture) as ``load_image`` makes texels:
    (H, W, 4) float32 in [0, 1], row 0 = bottom, read-only."""
    w, h = im.size
    if w * h > MAX_TEXTURE_PIXELS:
        raise SceneError(f"texture image of {w}x{h} pixels, more than the {MAX_TEXTURE_PIXELS} "
                         "glpipe accepts; scale it down")
    texels = _to_float(im)            # already bottom row first
    texels.setflags(write=False)
    return texels


def _printable(name: str) -> str:
    """A path as a message can show it (names read with surrogateescape included)."""
    try:
        return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:
        return name.encode("utf-8", "backslashreplace").decode("utf-8")


def _to_float(im) -> np.ndarray:
    """Texels (H, W, 4) float32, bottom row first. The rows are flipped on the integer
    array and divided straight into the result, so decoding holds one float32 image."""
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        return _grey(np.asarray(im, dtype=np.uint16)[::-1], np.float32(65535))
    if mode == "I":
        a = np.asarray(im, dtype=np.int32)[::-1].astype(np.float32)
        a /= np.float32(65535)
        return _grey(np.clip(a, 0, 1, out=a), None)
    if mode == "F":
        a = np.asarray(im, dtype=np.float32)[::-1]
        return _grey(np.clip(a, 0, 1), None)
    out = np.empty((im.size[1], im.size[0], 4), np.float32)
    if mode in ("1", "L", "LA"):
        a = np.asarray(im if mode == "LA" else im.convert("L"))[::-1]
        grey = a[..., 0] if mode == "LA" else a
        # R, G and B each divided again: copying R into G and B would make NumPy take a
        # temporary copy of the interleaved source (half the float image)
        for c in range(3):
            np.divide(grey, np.float32(255), out=out[..., c], dtype=np.float32)
        if mode == "LA":
            np.divide(a[..., 1], np.float32(255), out=out[..., 3], dtype=np.float32)
        else:
            out[..., 3] = 1
        return out
    a = np.asarray(im.convert("RGBA"))[::-1]
    np.divide(a, np.float32(255), out=out, dtype=np.float32)
    return out


def _grey(a: np.ndarray, scale) -> np.ndarray:
    out = np.ones(a.shape + (4,), np.float32)
    for c in range(3):
        if scale is None:
            out[..., c] = a
        else:
            np.divide(a, scale, out=out[..., c], dtype=np.float32)
    return out
