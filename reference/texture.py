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

import contextlib
import contextvars

import numpy as np

from glpipe.errors import BackendError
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


def _axis(u: np.ndarray, size: int, filt: str, wrap: str, pot: bool | None = None):
    """Texel indices (and weights for linear) along one axis.

    NaN coordinates happen: the driver's clipper computes a screen-linear attribute's
    parameter as 0/0 when both ends of an edge it clips lie on an earlier clip plane.
    They are looked up as the driver does: the float min() returns its second operand
    for NaN, and NaN converts to the integer -2^31.
    """
    n = F32(size)
    if pot is None:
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


def sample_image(texels: np.ndarray, u: np.ndarray, filt: str, wrap: str, pot=None,
                 nearest_mask=None) -> np.ndarray:
    """texels (H, W, 4) float32, row 0 = t 0; u (n, 2) float32 lookup coordinates -> (n, 4).

    pot: (width, height) power-of-two flags of the texture's level 0, which choose the
    driver's repeat arithmetic at every level (lp_static_texture_state.pot_width/height);
    None: this image's own. nearest_mask: (n,) bool, lookups of a linear filter that stand for
    nearest ones (lp_build_sample_image_linear's linear_mask: each weight made 1 where it is
    over 0.5, else 0, then the same blends)."""
    u = u.astype(F32, copy=False)
    if wrap == "mirror":
        u = mirror_fold(u)
        wrap = "clamp"
    h, w = texels.shape[:2]
    pot_w, pot_h = (None, None) if pot is None else pot
    fetch = _texel_rows(texels)
    if filt == "nearest":
        ix, _, _ = _axis(u[:, 0], w, filt, wrap, pot_w)
        iy, _, _ = _axis(u[:, 1], h, filt, wrap, pot_h)
        return fetch(iy, ix).astype(F32, copy=False)
    x0, x1, wx = _axis(u[:, 0], w, filt, wrap, pot_w)
    y0, y1, wy = _axis(u[:, 1], h, filt, wrap, pot_h)
    if nearest_mask is not None:
        wx = np.where(nearest_mask, (wx > F32(0.5)).astype(F32), wx).astype(F32)
        wy = np.where(nearest_mask, (wy > F32(0.5)).astype(F32), wy).astype(F32)
    bottom = _lerp(fetch(y0, x0), fetch(y0, x1), wx)
    top = _lerp(fetch(y1, x0), fetch(y1, x1), wx)
    return _lerp(bottom, top, wy)


def lookup(slot, u: np.ndarray, quad=None) -> np.ndarray:
    """One texture slot (glpipe.scene.prepare.TextureSlot) at lookup coordinates u (n, 2) -> (n, 4).

    quad: for a texture whose level of detail matters (``needs_quads``), the same lookup's
    coordinates at the top-left, top-right and bottom-left lanes of each fragment's 2x2 quad
    (three (n, 2) arrays), from which the driver derives the level of detail."""
    from glpipe.scene.procedural import procedural_texture
    if slot.kind:
        return procedural_texture(slot.kind, u, slot.p0, slot.p1, slot.color_a, slot.color_b)
    tex = slot.texture
    if tex.single_filter is not None and not tex.mipmapped:
        return sample_image(tex.image, u, tex.single_filter, tex.wrap)
    if quad is None:
        raise BackendError(f"texture {tex.source!r}: min_filter {tex.min_filter!r} needs the level of detail, "
                           "which this caller of reference.texture.lookup does not give (no 2x2 quad)")
    return sample_mipmapped(tex, u, quad)


def needs_quads(slots) -> bool:
    """Whether a slot's lookups depend on the level of detail (its 2x2 quad's coordinates)."""
    return any(not s.kind and (s.texture.mipmapped or s.texture.single_filter is None) for s in slots)


def needs_partner_quads(slots) -> bool:
    """Whether a slot's minification and magnification image filters differ: on 256-bit
    llvmpipe its lookups depend on the other quad of their SIMD vector (``sample_min_mag``)."""
    from . import driver
    return driver.current().vector_bits > 128 and any(
        not s.kind and s.texture.min_filter.split("_")[0] != s.texture.mag_filter for s in slots)


def _fmax(a, b):
    """maxps: a > b ? a : b (the second operand where either is NaN), gallivm's lp_build_max."""
    return np.where(a > b, a, b)


def extract_exponent(x: np.ndarray, bias: int = 0) -> np.ndarray:
    """lp_build_extract_exponent(x, bias): the float32's biased exponent minus 127, plus bias."""
    bits = np.ascontiguousarray(x, F32).view(np.uint32)
    return ((bits >> np.uint32(23)) & np.uint32(0xFF)).astype(np.int64) - 127 + bias


def extract_mantissa(x: np.ndarray) -> np.ndarray:
    """lp_build_extract_mantissa: the float32's mantissa bits with the exponent of 1.0, in [1, 2)."""
    bits = np.ascontiguousarray(x, F32).view(np.uint32)
    return ((bits & np.uint32(0x007FFFFF)) | np.uint32(0x3F800000)).view(F32)


def fast_log2(x: np.ndarray) -> np.ndarray:
    """lp_build_fast_log2: (exponent - 1) + mantissa in float32, log2 made piecewise linear
    (exact at powers of two, up to 0.086 too low between them)."""
    return (extract_exponent(x, -1).astype(F32) + extract_mantissa(x)).astype(F32)


def level_of_detail(tex, quad):
    """llvmpipe's per-quad level of detail (gallivm lp_bld_sample.c, lp_bld_sample_soa.c; Mesa
    22.3 with GALLIVM_PERF unset, so rho is not approximated (no "rho_approx"), trilinear is
    not brilinear (no "brilinear") and the level of detail is one per 2x2 quad (no
    "no_quad_lod"); GL's default bias 0, min_lod 0 (> 0 is what applies it) and max_lod 1000
    (>= 15: not applied), so lp_build_lod_selector takes its path without post-log2 steps):

    * rho squared (lp_build_rho, implicit derivatives, no_rho_opt): per quad from the lookup
      coordinates of its top-left (TL), top-right (TR) and bottom-left (BL) lanes
      (lp_build_packed_ddx_ddy_twocoord: d/dx = TR - TL, d/dy = BL - TL),
      rho2 = max((ds/dx*W)^2 + (dt/dx*H)^2, (ds/dy*W)^2 + (dt/dy*H)^2), W x H level 0's size,
      each product, square and sum a float32 operation;
    * no mip filter or the nearest mip filter: lod_ipart = (exponent(rho2) + 1) >> 1
      (lp_build_ilog2_sqrt: round(log2(rho)) from the exponent alone), minified where rho2 > 1;
    * the linear mip filter: lod = fast_log2(rho2) * 0.5 (``fast_log2``), lod_ipart = floor(lod),
      lod_fpart = lod - lod_ipart (lp_build_ifloor_fract), minified where lod > 0.

    quad: the folded lookup coordinates (TL, TR, BL), each (n, 2) float32. Returns (lod_ipart
    (n,) int64, lod_fpart (n,) float32 or None, minified (n,) bool).
    """
    rho2 = quad_rho2(tex, quad)
    with np.errstate(invalid="ignore", over="ignore"):
        if "mipmap_linear" in tex.min_filter:
            lod = (fast_log2(rho2) * F32(0.5)).astype(F32)
            ipart = np.floor(lod)
            return _ifloor(lod), (lod - ipart).astype(F32), lod > F32(0)
        return extract_exponent(rho2, 1) >> 1, None, rho2 > F32(1.0)


def quad_rho2(tex, quad) -> np.ndarray:
    """rho squared per lookup from its quad's lanes (TL, TR, BL), as ``level_of_detail``."""
    tl, tr, bl = quad
    h, w = tex.image.shape[:2]
    size = np.array([w, h], F32)
    with np.errstate(invalid="ignore", over="ignore"):
        # the fragment shader runs with denormals flushed (as the CPU model's dFdx, execute._ddx)
        dx = (flush_subnormals((tr - tl).astype(F32)) * size).astype(F32)
        dy = (flush_subnormals((bl - tl).astype(F32)) * size).astype(F32)
        dx = (dx * dx).astype(F32)
        dy = (dy * dy).astype(F32)
        return _fmax((dx[:, 0] + dx[:, 1]).astype(F32), (dy[:, 0] + dy[:, 1]).astype(F32))


def sample_mipmapped(tex, u: np.ndarray, quad, wrap: str | None = None, lod=None, bias=None,
                     grad=None) -> np.ndarray:
    """A lookup with llvmpipe's level of detail (``level_of_detail``) and mip filtering
    (lp_bld_sample_soa.c: RGBA32F textures take the SoA float path): nearest mip filter,
    level clamp(lod_ipart, 0, last) (lp_build_nearest_mip_level); linear, levels lod_ipart
    and lod_ipart + 1 clamped to [0, last] with the weight zeroed where either end clamps
    (lp_build_linear_mip_levels), each level filtered as level 0 is (reference's
    sample_image, at that level's size, with level 0's power-of-two flags), and the two
    blended c0 + w * (c1 - c0) with w = max(lod_fpart, 0) (lp_build_lerp, two roundings).

    wrap: the wrap of the coordinates as given (None: the texture's; "clamp" for a mirrored
    texture's coordinates already folded, as the shader passes them). lod (textureLod),
    bias (texture's bias) or grad ((d/dx, d/dy), textureGrad): (n,) or (n, 2) float32 per
    lookup, see ``explicit_level_of_detail``."""
    mixed = tex.min_filter.split("_")[0] != tex.mag_filter
    if mixed and (lod is not None or bias is not None or grad is not None):
        raise BackendError(f"texture {tex.source!r}: min_filter {tex.min_filter!r} with mag_filter "
                           f"{tex.mag_filter!r} and a given level of detail, bias or gradients is not "
                           "modelled; give both filters the same image filter")
    u = u.astype(F32, copy=False)
    lanes = None if quad is None else [np.asarray(q, F32) for q in quad]
    wrap = tex.wrap if wrap is None else wrap
    if wrap == "mirror":
        u = mirror_fold(u)
        lanes = None if lanes is None else [mirror_fold(q) for q in lanes]
        wrap = "clamp"
    if mixed:
        return sample_min_mag(tex, u, lanes, wrap)
    if lod is None and bias is None and grad is None:
        ipart, fpart, _ = level_of_detail(tex, lanes)
    else:
        ipart, fpart = explicit_level_of_detail(tex, lanes, lod, bias, grad)
    out = mip_levels_lookup(tex, u, wrap, ipart, fpart)
    forced = _FORCED_LEVEL.get()
    if forced is not None and lanes is not None and lod is None and bias is None and grad is None:
        lo, hi = allowed_levels(tex, lanes)
        sel = np.flatnonzero((lo <= forced) & (forced <= hi))
        if len(sel):
            out[sel] = mip_levels_lookup(tex, u[sel], wrap, np.full(len(sel), forced, np.int64), None, mip="nearest")
    return out


# conformance mode: the level a lookup reads where the specification allows it (``forcing_level``)
_FORCED_LEVEL: contextvars.ContextVar = contextvars.ContextVar("glpipe_forced_mip_level", default=None)

# how far below or above log2 of the scale factor bounds lambda is taken: the log2 and the
# derivative estimates are approximations the specification does not bound (llvmpipe's
# fast_log2 alone is up to 0.086 below log2)
LAMBDA_MARGIN = 0.25


@contextlib.contextmanager
def forcing_level(level: int):
    """Within: a mipmapped lookup (implicit level of detail, same min and mag image filter) reads
    level ``level`` alone, filtered with its image filter, wherever the specification allows that
    level for it (``allowed_levels``), and the driver's model elsewhere: conformance mode's
    variants, whose hull holds every blend of the allowed levels."""
    token = _FORCED_LEVEL.set(int(level))
    try:
        yield
    finally:
        _FORCED_LEVEL.reset(token)


def allowed_levels(tex, quad):
    """(lo, hi) (n,) int64: the levels GL 4.6 §8.14 lets a lookup read, from its quad's lanes
    (TL, TR, BL, folded): the scale factor between max(m_u, m_v) and m_u + m_v (§8.14.1, eq.
    8.7-8.8: m_u = W max(|ds/dx|, |ds/dy|), m_v = H max(|dt/dx|, |dt/dy|), the derivatives the
    quad's differences), lambda = log2 of it widened by LAMBDA_MARGIN, and the levels floor(lo)
    .. ceil(hi) clamped to the chain (nearest: the level nearest lambda; linear: the two around
    it; magnified: level 0)."""
    tl, tr, bl = quad[:3]
    h, w = tex.image.shape[:2]
    size = np.array([w, h], np.float64)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        dx = np.abs(tr.astype(np.float64) - tl) * size
        dy = np.abs(bl.astype(np.float64) - tl) * size
        m = np.maximum(dx, dy)                       # (n, 2): m_u, m_v
        lam_lo = np.log2(m.max(axis=1)) - LAMBDA_MARGIN
        lam_hi = np.log2(m.sum(axis=1)) + LAMBDA_MARGIN
    last = len(tex.levels) - 1
    bad = ~np.isfinite(lam_hi)
    lo = np.where(bad, 0, np.clip(np.floor(np.nan_to_num(lam_lo, nan=0, neginf=-1e9)), 0, last)).astype(np.int64)
    hi = np.where(bad, last, np.clip(np.ceil(np.nan_to_num(lam_hi, nan=0, neginf=-1e9)), 0, last)).astype(np.int64)
    return lo, hi


def explicit_level_of_detail(tex, quad, lod=None, bias=None, grad=None):
    """(lod_ipart, lod_fpart or None) of a lookup with an explicit level of detail (textureLod),
    a bias, or explicit gradients (textureGrad), as lp_build_lod_selector takes them (Mesa 22.3
    defaults, as ``level_of_detail``):

    * lod: the level of detail as given; bias: fast_log2(rho2) * 0.5 + bias (rho2 from the quad,
      as ``level_of_detail``); then no shortcut: linear mip filter lod_ipart = floor(lod),
      lod_fpart = lod - floor(lod) (lp_build_ifloor_fract), nearest mip filter lod_ipart =
      round-half-even(lod) (lp_build_iround);
    * grad: rho2 = max((dsdx*W)^2 + (dtdx*H)^2, (dsdy*W)^2 + (dtdy*H)^2) from the given
      d/dx, d/dy ((n, 2) each; an infinite or NaN rho2 becomes 0), then the shortcut path of
      ``level_of_detail``.

    lod, bias and grad are per lookup: with them the level of detail is per pixel (measured
    against llvmpipe: taking each quad's top-left lane's value instead differs), while a bias
    adds to the quad's rho2 (``quad``, the lanes as for ``level_of_detail``)."""
    size = np.array(tex.image.shape[1::-1][:2], F32)
    linear = "mipmap_linear" in tex.min_filter
    with np.errstate(invalid="ignore", over="ignore"):
        if grad is not None:
            dx = (np.asarray(grad[0], F32) * size).astype(F32)
            dy = (np.asarray(grad[1], F32) * size).astype(F32)
            dx, dy = (dx * dx).astype(F32), (dy * dy).astype(F32)
            rho2 = _fmax((dx[:, 0] + dx[:, 1]).astype(F32), (dy[:, 0] + dy[:, 1]).astype(F32))
            rho2 = np.where(np.isfinite(rho2), rho2, F32(0)).astype(F32)
            if linear:
                value = (fast_log2(rho2) * F32(0.5)).astype(F32)
            else:
                return extract_exponent(rho2, 1) >> 1, None
        elif lod is not None:
            value = np.asarray(lod, F32)
        else:
            rho2 = quad_rho2(tex, quad)
            value = ((fast_log2(rho2) * F32(0.5)).astype(F32) + np.asarray(bias, F32)).astype(F32)
        if linear:
            whole = np.floor(value)
            return _ifloor(value), (value - whole).astype(F32)
        return _ifloor(np.rint(value)), None


def sample_min_mag(tex, u, lanes, wrap) -> np.ndarray:
    """A lookup whose minification and magnification image filters differ, as llvmpipe samples
    it (lp_bld_sample_soa.c, lp_build_sample_soa_code; level of detail as ``level_of_detail``,
    minified where rho > 1, for the mip filter none too):

    * one quad per SIMD vector (128-bit llvmpipe): a minified quad takes the minification
      filter (and its mip filter), a magnified one the magnification filter at level 0;
    * two quads per vector (256-bit: the quads at x and x ^ 2 of a 4x4-aligned block, rows
      y..y+1): "linear" quads (minified ones if the minification filter is linear, else
      magnified ones); if either quad of the vector is linear, both are filtered linearly, the
      other's weights made 0 or 1 (``sample_image``'s nearest_mask; lp_build_sample_mipmap_both),
      else both nearest (with the mip filter where the minification filter is the nearest one).

    lanes: the quad's TL, TR, BL lookup coordinates and, on the 256-bit path, the partner
    quad's three after them (folded)."""
    from . import driver
    mip = "linear" if tex.min_filter.endswith("mipmap_linear") else (
        "nearest" if tex.min_filter.endswith("mipmap_nearest") else None)
    ipart, fpart, minified = level_of_detail(tex, lanes[:3])
    min_linear = tex.min_filter.startswith("linear")
    n = len(u)
    out = np.empty((n, 4), F32)
    if driver.current().vector_bits <= 128:
        sel = np.flatnonzero(minified)
        if len(sel):
            out[sel] = mip_levels_lookup(tex, u[sel], wrap, ipart[sel], None if fpart is None else fpart[sel],
                                         tex.min_filter.split("_")[0], mip=mip)
        sel = np.flatnonzero(~minified)
        if len(sel):
            out[sel] = mip_levels_lookup(tex, u[sel], wrap, np.zeros(len(sel), np.int64), None, tex.mag_filter,
                                         mip=None)
        return out
    if len(lanes) < 6:
        raise BackendError(f"texture {tex.source!r}: min_filter {tex.min_filter!r} with mag_filter "
                           f"{tex.mag_filter!r} on 256-bit llvmpipe depends on the neighbouring quad, which "
                           "this lookup was not given (the CPU model of edited shaders does not model it); "
                           "give both filters the same image filter")
    _, _, partner_minified = level_of_detail(tex, lanes[3:6])
    own_linear = minified if min_linear else ~minified
    partner_linear = partner_minified if min_linear else ~partner_minified
    both = own_linear | partner_linear
    sel = np.flatnonzero(both)
    if len(sel):
        out[sel] = mip_levels_lookup(tex, u[sel], wrap, ipart[sel], None if fpart is None else fpart[sel], "linear",
                                     mip=mip, nearest_mask=~own_linear[sel])
    sel = np.flatnonzero(~both)
    if len(sel):
        nearest_mip = None if min_linear else mip
        out[sel] = mip_levels_lookup(tex, u[sel], wrap, ipart[sel] if nearest_mip else np.zeros(len(sel), np.int64),
                                     None if fpart is None or nearest_mip != "linear" else fpart[sel], "nearest",
                                     mip=nearest_mip)
    return out


def mip_levels_lookup(tex, u, wrap, ipart, fpart, filt=None, mip="same", nearest_mask=None) -> np.ndarray:
    """The lookups u (n, 2) (folded, wrap as given) at their levels: lod_ipart (n,) and, for
    the linear mip filter, lod_fpart (n,) (see ``sample_mipmapped``). filt: the image filter
    (None: the texture's, min and mag alike); mip: "linear", "nearest" or None (level 0 only),
    "same": the texture's; nearest_mask: see ``sample_image``."""
    filt = tex.mag_filter if filt is None else filt
    h, w = tex.image.shape[:2]
    pot = (w & (w - 1) == 0, h & (h - 1) == 0)
    levels = tex.levels or (tex.image,)
    last = len(levels) - 1
    if mip is None:
        return at_levels(levels, u, np.zeros(len(u), np.int64), filt, wrap, pot, nearest_mask)
    if fpart is None:
        return at_levels(levels, u, np.clip(ipart, 0, last), filt, wrap, pot, nearest_mask)
    level0 = ipart
    low, high = level0 < 0, level0 >= last
    weight = np.where(low | high, F32(0), fpart).astype(F32)
    level0 = np.clip(level0, 0, last)
    level1 = np.minimum(level0 + 1, last)
    c0 = at_levels(levels, u, level0, filt, wrap, pot, nearest_mask)
    blend = np.flatnonzero(weight > 0)
    if len(blend):
        c1 = at_levels(levels, u[blend], level1[blend], filt, wrap, pot,
                       None if nearest_mask is None else nearest_mask[blend])
        wb = weight[blend][:, None]
        c0[blend] = (c0[blend] + (wb * (c1 - c0[blend]).astype(F32)).astype(F32)).astype(F32)
    return c0


def at_levels(levels, u, level, filt, wrap, pot, nearest_mask=None) -> np.ndarray:
    """sample_image of each lookup u (n, 2) at its level (n,)."""
    res = np.empty((len(u), 4), F32)
    for k in np.unique(level):
        sel = np.flatnonzero(level == k)
        res[sel] = sample_image(levels[k], u[sel], filt, wrap, pot,
                                None if nearest_mask is None else nearest_mask[sel])
    return res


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


def quad_coords(slot, quad, offset=None):
    """A slot's lookup coordinates at the quad lanes (TL, TR, BL) of ``quad``, a list of
    three (st_persp, st_affine) pairs, moved by ``offset`` (the bump map's steps) if given."""
    if quad is None:
        return None
    lanes = [lookup_coords(slot, sp, sa) for sp, sa in quad]
    return lanes if offset is None else [(q + offset).astype(F32) for q in lanes]


def textured_material(slots, material, st_persp, st_affine, colors=None, quad=None):
    """The material with its textures applied, per fragment: rho_a, rho_d, rho_s, emission
    (each (n, 3) float32 or broadcastable). colors: (n, 3) vertex colours standing for the
    material's ambient and diffuse, or None.

    A checker texture on a uniform coefficient takes one of two values per channel, the
    coefficient times (or, for the colour use, plus) color_a or color_b, made once and
    picked per fragment: the same floats as the product per fragment.

    quad: the texture coordinates at each fragment's quad lanes (``quad_coords``), needed
    where a slot's level of detail matters (``needs_quads``)."""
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
            value = lookup(slot, lookup_coords(slot, st_persp, st_affine), quad_coords(slot, quad))[:, :3]
            result = apply(base, value).astype(F32, copy=False)
        if use == "color":
            emission = result
        else:
            rho[use] = result
    return rho["ambient"], rho["diffuse"], rho["specular"], emission


def _a_colour(rgb) -> np.ndarray:
    """A procedural colour as procedural_texture returns it (float32, passed through)."""
    return np.asarray(rgb, dtype=np.float32).reshape(3)


def bump_normal(slots, normal, tangent_s, tangent_t, st_persp, st_affine, quad=None) -> np.ndarray:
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
    h_px = lookup(slot, (u + dx).astype(F32), quad_coords(slot, quad, dx))[:, 0]
    h_mx = lookup(slot, (u - dx).astype(F32), quad_coords(slot, quad, -dx))[:, 0]
    h_py = lookup(slot, (u + dy).astype(F32), quad_coords(slot, quad, dy))[:, 0]
    h_my = lookup(slot, (u - dy).astype(F32), quad_coords(slot, quad, -dy))[:, 0]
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
