"""Per-fragment operations of blended and cut-out objects: the alpha test, the depth test in
primitive order, and llvmpipe's 8-bit blending, bit for bit.

What the driver does (Mesa 22.3 llvmpipe, RGBA8 colour buffer; lp_state_fs.c
generate_unswizzled_blend, lp_bld_blend_aos.c, lp_bld_blend.c, gallivm lp_bld_arit.c):

* the shader's float colour is converted to unorm8 before blending, as for an opaque draw:
  rint(c * 255) in float32 (half to even), clamped to 0..255 by the saturating packs (a NaN
  to 0) -- ``output.quantize_color``;
* every product of two 8-bit values is ``lp_build_mul_norm``'s: t = a b; t += t >> 8;
  (t + 128) >> 8 (Jim Blinn's approximation of round(a b / 255): 1 lower in 24 of the 65536
  pairs, e.g. 229 x 152 -> 136, not 137; tests/test_blending.py checks all of them, and that
  the driver gives these values);
* the factor 1 - a is 255 - a (``lp_build_comp``), the terms are added with unsigned
  saturation (paddusb);
* the four channels use the same arithmetic, with each channel's own factors
  (``glpipe.scene.blending.BLEND_FACTORS``).

This was measured against the driver (every pair of 8-bit source and destination values, and
random float colours around the rounding boundaries and outside [0, 1]): no difference, in
every mode. No step depends on the CPU's vector extensions: gallivm's lerp (whose rounding
does, pmulhrsw on SSSE3/AVX2) is not used for these factor pairs.

Fragments of one draw are depth-tested and blended in primitive order per pixel. They are
sorted by (pixel, primitive); the depth test of each against the buffer as the earlier
fragments of the draw left it is a segmented running minimum (a fragment that fails leaves
the depth as it was, so the running minimum over every earlier fragment is the buffer's
value); the survivors are blended one layer at a time, every pixel with a k-th surviving
fragment in one vectorised step (a pixel appears once per layer).
"""
from __future__ import annotations

import numpy as np

from glpipe.scene.blending import BLEND_FACTORS
from glpipe.scene.model import Object

from . import texture
from .output import quantize_color

F32 = np.float32
_Z_BITS = 25          # a 24-bit depth and one spare bit, below the pixel index in a sort key


def mul_norm(a: np.ndarray, b) -> np.ndarray:
    """gallivm's ``lp_build_mul_norm`` of 8-bit values (integer arrays, 0..255): a b / 255
    as t = a b; t += t >> 8; (t + 128) >> 8 (the rounded quotient but for 24 pairs, 1 lower).
    In uint16, as the driver's 16-bit lanes: 255 * 255 + 254 + 128 = 65407 fits."""
    t = np.multiply(a, b, dtype=np.uint16, casting="unsafe")
    t += t >> 8
    t += 128
    t >>= 8
    return t


def _term(x: np.ndarray, name: str, src: np.ndarray, dst: np.ndarray, channels: slice):
    """mul_norm(x, factor) of one channel group, or 0: a factor 1 leaves x as it is and 0 makes
    0 (mul_norm(x, 255) == x and mul_norm(x, 0) == 0 for every x: tests/test_blending.py)."""
    if name == "zero":
        return 0
    if name == "one":
        return x
    if name == "src_alpha":
        return mul_norm(x, src[:, 3:4])
    if name == "one_minus_src_alpha":
        return mul_norm(x, 255 - src[:, 3:4])
    if name == "dst_color":
        return mul_norm(x, dst[:, channels])
    raise AssertionError(name)


def blend_rgba8(mode: str, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(n, 4) uint8 source (the fragments, converted) and destination (the frame) -> (n, 4)
    uint8, blended as llvmpipe blends ``mode`` into an RGBA8 buffer: each channel
    mul_norm(s, its source factor) + mul_norm(d, its destination factor), saturated."""
    rgb_s, rgb_d, a_s, a_d = BLEND_FACTORS[mode]
    src16, dst16 = src.astype(np.uint16), dst.astype(np.uint16)
    out = np.empty(src.shape, np.uint16)
    for channels, fs, fd in ((slice(0, 3), rgb_s, rgb_d), (slice(3, 4), a_s, a_d)):
        total = np.add(_term(src16[:, channels], fs, src16, dst16, channels),
                       _term(dst16[:, channels], fd, src16, dst16, channels), dtype=np.uint16)
        np.minimum(total, 255, out=out[:, channels])          # the saturating add (paddusb)
    return out.astype(np.uint8)


def fragment_alpha(obj: Object, slots, columns: dict | None, n: int) -> np.ndarray:
    """(n,) float32 alpha of an object's fragments, as alpha.glsl computes it: the material's
    opacity times the alpha of the diffuse, then the color image texture (procedural ones
    are opaque), then (RGBA vertex colours) the interpolated vertex alpha, in that order of
    float32 products as the shaders. columns: the fragments' interpolated values
    (``shade.fragment_colors``' ``columns``), read for the texture coordinates and "alpha"."""
    a = np.full(n, F32(obj.material.opacity), F32)
    for use in ("diffuse", "color"):
        for slot in slots:
            if slot.texture.use == use and slot.kind == 0:
                st = columns.get("st", columns.get("st_affine"))
                st_affine = columns.get("st_affine", st)
                a *= texture.lookup(slot, texture.lookup_coords(slot, st, st_affine),
                                    texture.quad_coords(slot, columns.get("quad")))[:, 3]
    if columns is not None and "alpha" in columns:
        a *= columns["alpha"][:, 0]
    return a


def alpha_is_uniform(obj: Object, slots) -> bool:
    """Whether every fragment of the object has the material's opacity as its alpha."""
    colors = obj.mesh.colors
    if colors is not None and colors.shape[1] == 4:
        return False
    return not any(s.texture.use in ("diffuse", "color") and s.kind == 0 for s in slots)


def draw_fragments(fb, obj: Object, pixel: np.ndarray, rank: np.ndarray, zq: np.ndarray,
                   rgba: np.ndarray) -> None:
    """Every fragment of one draw of ``obj`` into ``fb`` (``reference.render.FrameBuffer``):
    pixel (n,) flat index, rank (n,) its triangle's depth-key rank (``depth.key_ranks``: in
    primitive order ascending under "less", descending under "lequal"), zq (n,) quantised
    depth, rgba (n, 4) float32 the shader's colour and alpha. See ``blend_into``."""
    blend_into(fb.rgba, fb.depth.depth(), fb.depth.write_depth,
               fb.depth.func, obj, pixel, rank, zq, rgba)


def draw_sample_fragments(fb, obj: Object, index: np.ndarray, rank: np.ndarray, zq: np.ndarray,
                          rgba: np.ndarray) -> None:
    """``draw_fragments`` into a multisample buffer (``msaa.SampleFrameBuffer``): index (n,) is
    sample * H*W + pixel, each covered sample a fragment of its own (the driver blends per
    sample, the colour shaded once per pixel)."""
    zbuf = fb.zbuf.reshape(-1)

    def write(index, z):
        zbuf[index] = z
    blend_into(fb.rgba.reshape(-1), zbuf, write, obj.depth_func, obj, index,
               rank, zq, rgba)


def blend_into(frame: np.ndarray, depth_now: np.ndarray, write_depth, func: str, obj: Object,
               pixel: np.ndarray, rank: np.ndarray, zq: np.ndarray, rgba: np.ndarray) -> None:
    """The per-fragment operations of one draw: frame (N,) uint32 the RGBA8 colour buffer, one
    pixel's bytes per element (written in place), depth_now (N,) int64 its quantised depth, write_depth(pixel, zq) the depth
    buffer's writer, func the depth function. The alpha test first (a discarded fragment
    neither blends nor writes depth), then per pixel in primitive order the depth test against
    the buffer, the depth write (``obj.depth_write``) and the blend."""
    if obj.alpha_cutoff > 0:
        # GLSL: `if (alpha < cutoff) discard;` (a NaN alpha is kept)
        kept = np.flatnonzero(~(rgba[:, 3] < F32(obj.alpha_cutoff)))
        pixel, rank, zq, rgba = pixel[kept], rank[kept], zq[kept], rgba[kept]
    if len(pixel) == 0:
        return
    less = func == "less"
    counts = np.bincount(pixel, minlength=len(depth_now))
    if counts.max() == 1:
        # one fragment a pixel (a quad, a sphere with its back faces culled): no order to keep
        _one_layer(frame, depth_now, write_depth, less, obj, pixel, zq, rgba)
        return
    # one int64 key, pixel above the primitive order (a rank is < 2^39; depth.key_ranks)
    order = np.argsort((pixel << 40) | (rank if less else (1 << 39) - rank))
    p, z = pixel[order], zq[order]
    d0 = np.take(depth_now, p)
    if obj.depth_write:
        # the running minimum of the draw's earlier fragments at the same pixel (exclusive):
        # the pixel above the depth, so a new pixel starts afresh; max of the complement
        # makes the minimum a maximum, which a later (larger) pixel never inherits
        top = (1 << _Z_BITS) - 1
        run = np.maximum.accumulate((p << _Z_BITS) | (top - z))
        incl = top - (run & top)
        excl = np.empty_like(incl)
        excl[0] = d0[0]
        excl[1:] = incl[:-1]
        start = np.ones(len(p), bool)
        start[1:] = p[1:] != p[:-1]
        excl[start] = d0[start]
        limit = np.minimum(excl, d0)
    else:
        limit = d0
    passed = np.flatnonzero(z < limit if less else z <= limit)
    if len(passed) == 0:
        return
    take = order[passed]
    p, z = p[passed], z[passed]
    src = _source(obj, rgba[take])
    # each surviving fragment's layer: its place among its pixel's survivors
    n = len(p)
    start = np.ones(n, bool)
    start[1:] = p[1:] != p[:-1]
    first = np.maximum.accumulate(np.where(start, np.arange(n), 0))
    layer = np.arange(n) - first
    by_layer = np.argsort(layer, kind="stable")
    bounds = np.searchsorted(layer[by_layer], np.arange(int(layer.max()) + 2))
    for k in range(len(bounds) - 1):
        sel = by_layer[bounds[k]:bounds[k + 1]]
        pk = p[sel]
        frame[pk] = _write(obj, src[sel], frame, pk)
    if obj.depth_write:
        # each pixel's last survivor is its nearest (each one passed against the earlier ones)
        last = np.flatnonzero(np.append(p[1:] != p[:-1], True))
        write_depth(p[last], z[last])


def _source(obj: Object, rgba: np.ndarray) -> np.ndarray:
    """The fragments' colours as the blend reads them: unorm8, an opaque object's alpha 1 (its
    shader writes 1: alpha.glsl leaves ALPHA_OUT unset)."""
    src = quantize_color(rgba)
    if not obj.blended:
        src[:, 3] = 255
    return src


def _write(obj: Object, src: np.ndarray, frame: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """(n,) uint32 what the fragments src (n, 4) uint8 leave in their (distinct) pixels: packed
    whole pixels, read and written as one uint32 each (a row of 4 bytes per fancy index is
    several times slower)."""
    if not obj.blended:
        return np.ascontiguousarray(src).view(np.uint32)[:, 0]
    dst = np.take(frame, pixel).view(np.uint8).reshape(-1, 4)
    return np.ascontiguousarray(blend_rgba8(obj.blend, src, dst)).view(np.uint32)[:, 0]


def _one_layer(frame, depth_now, write_depth, less: bool, obj: Object, pixel, zq, rgba) -> None:
    """``blend_into`` where no two fragments share a pixel: each tested against the buffer."""
    d0 = np.take(depth_now, pixel)
    ok = zq < d0 if less else zq <= d0
    if ok.all():                     # in front of everything drawn (a layer over the floor)
        p, z, src = pixel, zq, _source(obj, rgba)
    else:
        passed = np.flatnonzero(ok)
        p, z, src = pixel[passed], zq[passed], _source(obj, np.take(rgba, passed, axis=0))
    frame[p] = _write(obj, src, frame, p)
    if obj.depth_write:
        write_depth(p, z)
