"""Texturing stage: image lookups with the driver's filtering and wrapping, procedural
textures (glpipe.scene.procedural, the NumPy twin of shaders/procedural.glsl), and the
texture uses: colour (added as emission), reflection coefficients, bump map.

Image textures are float32 texels on both sides (glpipe uploads them as RGBA32F), so the
driver filters them in float32 arithmetic, which this module reproduces:

* lookup coordinate u = st * scale (per texture), in texture space [0, 1] per repeat;
* mirror: u folded into [0, 1] as 1 - |fract(u/2)*2 - 1| (shaders/texturing.glsl), then
  looked up clamped;
* nearest: texel floor(u * size), wrapped (repeat: the low bits for a power-of-two
  size, else trunc(min(fract(u), 1 - 2^-24) * size)) or clamped to the edge;
* linear: c = u * size - 0.5 (repeat with other sizes: fract(u) * size - 0.5; clamp:
  min(u * size, size) - 0.5, then max(c, 0)), i0 = floor(c), weight = c - i0, texels
  i0 and i0 + 1 wrapped or clamped, blended a + w * (b - a) along s, then along t.
"""
from __future__ import annotations

import numpy as np

from glpipe.scene.procedural import KINDS, flush_subnormals

F32 = np.float32


def mirror_fold(u: np.ndarray) -> np.ndarray:
    h = (u * F32(0.5)).astype(F32)
    f = (h - np.floor(h)).astype(F32)
    return (F32(1.0) - np.abs(f * F32(2.0) - F32(1.0))).astype(F32)


_BELOW_ONE = F32(1.0 - 2.0 ** -24)


def _ifloor(x: np.ndarray) -> np.ndarray:
    """floor to int32 as the CPU converts it: NaN (and out-of-range values) become
    -2^31, the "integer indefinite" of cvtps2dq."""
    with np.errstate(invalid="ignore"):
        f = np.floor(x)
        if (np.abs(f) < 2.0 ** 31).all():      # the usual case: no NaN, nothing out of range
            return f.astype(np.int64)
        bad = ~np.isfinite(f) | (np.abs(f) >= 2.0 ** 31)
        return np.where(bad, -(2 ** 31), np.where(bad, 0, f).astype(np.int64))


def _axis(u: np.ndarray, size: int, filt: str, wrap: str):
    """Texel indices (and weights for linear) along one axis.

    NaN coordinates happen: the driver's clipper computes a screen-linear attribute's
    parameter as 0/0 when both ends of an edge it clips lie on an earlier clip plane.
    They are looked up as the driver does: the float min() returns its second operand
    for NaN, and NaN converts to the integer -2^31.
    """
    n = F32(size)
    pot = size & (size - 1) == 0
    if filt == "nearest":
        if wrap == "repeat" and not pot:
            # fract, clamped below 1 (NaN gives the bound), times the size, truncated
            with np.errstate(invalid="ignore"):
                f = (u - np.floor(u)).astype(F32)
            f = np.where(np.isnan(f), _BELOW_ONE, np.minimum(f, _BELOW_ONE))
            return _ifloor((f * n).astype(F32)), None, None
        c = _ifloor((u * n).astype(F32))
        i = np.bitwise_and(c, size - 1) if wrap == "repeat" else np.clip(c, 0, size - 1)
        return i, None, None
    if wrap == "repeat" and not pot:
        with np.errstate(invalid="ignore"):
            f = (u - np.floor(u)).astype(F32)
        c = ((f * n).astype(F32) - F32(0.5)).astype(F32)
    elif wrap == "repeat":
        c = ((u * n).astype(F32) - F32(0.5)).astype(F32)
    else:
        un = (u * n).astype(F32)
        c = (np.where(np.isnan(un), n, np.minimum(un, n)) - F32(0.5)).astype(F32)
        c = np.maximum(c, F32(0))
    with np.errstate(invalid="ignore"):
        w = (c - np.floor(c)).astype(F32)
    i0 = _ifloor(c)
    i1 = i0 + 1
    if wrap == "repeat" and not pot:
        i0 = np.where(i0 < 0, size - 1, i0)
        i1 = np.where(i1 == size, 0, i1)
        i0, i1 = np.mod(i0, size), np.mod(i1, size)     # NaN's -2^31 stays in range
    elif wrap == "repeat":
        i0, i1 = np.bitwise_and(i0, size - 1), np.bitwise_and(i1, size - 1)
    else:
        i0, i1 = np.clip(i0, 0, size - 1), np.clip(i1, 0, size - 1)
    return i0, i1, w


def _lerp(a, b, w):
    if a.dtype == b.dtype == w.dtype == F32 and a.flags.c_contiguous and b.flags.c_contiguous:
        # a + w*(b - a), in place in the difference (the sum's operands swapped: the same
        # float), over the texels' channels flattened (each weight repeated per channel)
        d = np.subtract(b, a)
        d.reshape(-1)[...] *= np.repeat(w, d.shape[1])
        d += a
        return d
    return (a + w[:, None] * (b - a)).astype(F32)


def _texel_rows(texels: np.ndarray):
    """A function (iy, ix) -> texels[iy, ix] (n, C): by flat index (np.take of whole texels,
    which costs less than NumPy's two-array indexing) for a C-contiguous image; the indices
    are in range (``_axis`` wraps or clamps them)."""
    h, w = texels.shape[:2]
    if not texels.flags.c_contiguous:
        return lambda iy, ix: texels[iy, ix]
    flat = texels.reshape(h * w, -1)

    def rows(iy, ix):
        index = np.multiply(iy, w, dtype=np.int64)
        index += ix
        return np.take(flat, index, axis=0)
    return rows


def sample_image(texels: np.ndarray, u: np.ndarray, filt: str, wrap: str) -> np.ndarray:
    """texels (H, W, 4) float32, row 0 = t 0; u (n, 2) float32 lookup coordinates -> (n, 4)."""
    u = u.astype(F32, copy=False)
    if wrap == "mirror":
        u = mirror_fold(u)
        wrap = "clamp"
    h, w = texels.shape[:2]
    fetch = _texel_rows(texels)
    if filt == "nearest":
        ix, _, _ = _axis(u[:, 0], w, filt, wrap)
        iy, _, _ = _axis(u[:, 1], h, filt, wrap)
        return fetch(iy, ix).astype(F32, copy=False)
    x0, x1, wx = _axis(u[:, 0], w, filt, wrap)
    y0, y1, wy = _axis(u[:, 1], h, filt, wrap)
    bottom = _lerp(fetch(y0, x0), fetch(y0, x1), wx)
    top = _lerp(fetch(y1, x0), fetch(y1, x1), wx)
    return _lerp(bottom, top, wy)


def lookup(slot, u: np.ndarray) -> np.ndarray:
    """One texture slot (glpipe.scene.prepare.TextureSlot) at lookup coordinates u (n, 2) -> (n, 4)."""
    from glpipe.scene.procedural import procedural_texture
    if slot.kind:
        return procedural_texture(slot.kind, u, slot.p0, slot.p1, slot.color_a, slot.color_b)
    tex = slot.texture
    return sample_image(tex.image, u, tex.filter, tex.wrap)


def lookup_coords(slot, st_persp: np.ndarray, st_affine: np.ndarray) -> np.ndarray:
    return ((st_affine if slot.affine else st_persp) * slot.scale).astype(F32)


def _checker_cells(slot, st_persp: np.ndarray, st_affine: np.ndarray) -> np.ndarray:
    """(n,) int32 0 where the procedural checker (glpipe.scene.procedural) shows color_a,
    1 where color_b: the parity of floor(s) + floor(t) of its lookup coordinates, with the
    same operations as procedural_texture (subnormals flushed, the float-to-int conversion),
    one coordinate at a time."""
    st = st_affine if slot.affine else st_persp
    cell = None
    with np.errstate(all="ignore"):
        for j in range(2):
            u = flush_subnormals(np.asarray(st[:, j] * slot.scale[j], F32))   # as lookup_coords
            c = np.floor(u, out=u).astype(np.int32)
            cell = c if cell is None else np.add(cell, c, out=cell)
    return np.bitwise_and(cell, 1, out=cell)


def textured_material(slots, material, st_persp, st_affine, colors=None):
    """The material with its textures applied, per fragment: rho_a, rho_d, rho_s, emission
    (each (n, 3) float32 or broadcastable). colors: (n, 3) vertex colours standing for the
    material's ambient and diffuse, or None.

    A checker texture on a uniform coefficient takes one of two values per channel, the
    coefficient times (or, for the colour use, plus) color_a or color_b, made once and
    picked per fragment: the same floats as the product per fragment."""
    rho = {"ambient": np.asarray(material.ambient, F32), "diffuse": np.asarray(material.diffuse, F32),
           "specular": np.asarray(material.specular, F32)}
    if colors is not None:
        rho["ambient"] = rho["diffuse"] = np.asarray(colors, F32)
    emission = np.asarray(material.emission, F32)
    for slot in slots:
        use = slot.texture.use
        if use == "bump":
            continue
        apply = np.add if use == "color" else np.multiply
        base = emission if use == "color" else rho[use]
        if slot.kind == KINDS["checker"] and base.ndim == 1:
            odd = _checker_cells(slot, st_persp, st_affine).astype(bool)
            pair = apply(base, np.stack([_a_colour(slot.color_a), _a_colour(slot.color_b)]), dtype=F32)
            result = np.empty((3, len(odd)), F32)
            for c in range(3):
                result[c].fill(pair[0, c])
                np.copyto(result[c], pair[1, c], where=odd)
            result = result.T
        else:
            value = lookup(slot, lookup_coords(slot, st_persp, st_affine))[:, :3]
            result = apply(base, value).astype(F32, copy=False)
        if use == "color":
            emission = result
        else:
            rho[use] = result
    return rho["ambient"], rho["diffuse"], rho["specular"], emission


def _a_colour(rgb) -> np.ndarray:
    """A procedural colour as procedural_texture returns it (float32, passed through)."""
    return np.asarray(rgb, dtype=np.float32).reshape(3)


def bump_normal(slots, normal, tangent_s, tangent_t, st_persp, st_affine) -> np.ndarray:
    """Blinn's perturbed normal n' = n + k*(h_s (n x P_t) - h_t (n x P_s)), heights from the
    bump slot's red channel, central differences one texel (1/256 for procedural) apart."""
    bump = [s for s in slots if s.texture.use == "bump"]
    if not bump:
        return normal
    slot = bump[0]
    u = lookup_coords(slot, st_persp, st_affine)
    if slot.kind:
        step = np.array([1.0 / 256.0, 1.0 / 256.0], F32)
    else:
        h, w = slot.texture.image.shape[:2]
        step = (F32(1.0) / np.array([w, h], F32)).astype(F32)
    dx = np.array([step[0], 0], F32)
    dy = np.array([0, step[1]], F32)
    h_px = lookup(slot, (u + dx).astype(F32))[:, 0]
    h_mx = lookup(slot, (u - dx).astype(F32))[:, 0]
    h_py = lookup(slot, (u + dy).astype(F32))[:, 0]
    h_my = lookup(slot, (u - dy).astype(F32))[:, 0]
    h_s = ((h_px - h_mx) / (F32(2.0) * step[0]) * slot.scale[0]).astype(F32)
    h_t = ((h_py - h_my) / (F32(2.0) * step[1]) * slot.scale[1]).astype(F32)
    # normalize as the driver: n * (1 / sqrt(dot(n, n))), the dot summed z, y, then x
    # (reference/glsl/builtins.py normalize)
    sq = normal * normal
    length = np.sqrt(sq[:, 0] + (sq[:, 1] + sq[:, 2])).astype(F32)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = (normal * (F32(1.0) / length)[:, None]).astype(F32)
    k = F32(slot.texture.bump_height)
    tilt = h_s[:, None] * np.cross(n, tangent_t) - h_t[:, None] * np.cross(n, tangent_s)
    return (n + k * tilt.astype(F32)).astype(F32)
