"""Conformance mode's blending stage: what the GL specification allows a blended layer to make
of the colour below it.

GL 4.6 §17.3.6: for a fixed-point colour buffer the source, destination and factors are
clamped to [0, 1], the destination is the stored value (k / 255 for RGBA8), and "blending
computations are treated as if carried out in floating-point, and will be performed with a
precision and dynamic range no lower than that used to represent destination components";
the result is converted back to 8 bits (§2.3.5.2). Two readings, ``PRECISIONS``:

* "destination" (the default, what the sentence allows): every quantity of the blend -- the
  source colour, the alpha and the factor made of it, each product, the sum -- may be held
  at the destination's precision, 8 bits: each may be either 8-bit value nearest its exact
  value, the sum saturated;
* "float": the blend exact on the source and destination sets, only the result converted
  to 8 bits (either nearest value) per layer. llvmpipe is outside this set by one step where
  its 8-bit source and alpha shift the result (glass_over_checker at 96x72: 12 pixels; e.g.
  a source green 0.0914 and alpha 0.45 over 221 give 132.04 exactly, the driver's 23 x 115
  and 221 x 140 give 131), which the first reading allows.

Per pixel, the candidate fragments of the blended objects (each with its colour and alpha
intervals from the interval execution of the shaders, and its depth interval) are applied in
draw order (object, then primitive) to the interval the opaque objects leave
(``conformance._resolve``): a fragment that surely covers the pixel and surely passes the depth
test replaces the set by the set of its blends; one that may be missing (an edge, a possible
discard, a depth test either way) widens the set by them (the hull of blended and not). The
sets are per channel intervals: every blend mode is monotone in the source and destination
colours and linear in the alpha, so the extremes are at the intervals' ends.

Multisampled frames (``resolve_blended_samples``): each sample's set as a pixel's above, the
layers that cover the sample applied to the sample's opaque set, each with the pixel's colour
interval (the driver shades once per pixel and blends every covered sample), then the samples
resolved as an opaque multisampled pixel is (``conformance.combine_samples``).

What this models (else ``allowed`` refuses): blended objects that write no depth (their depth
test is against the opaque objects' depth only), none drawn before an opaque object;
single-sample, cut-outs of opaque objects go through the opaque resolve (a possible discard
makes a fragment "may be missing"); multisampled, opaque cut-outs are refused (the
multisampled opaque colour model, the hull one, has no alpha test).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from glpipe.scene.blending import BLEND_FACTORS

# tolerance of the float64 blend of float64 interval ends, in units of 1/255 (far below a step)
_TOL = 1e-9


def _ends(names, s_lo, s_hi, a_lo, a_hi, d_lo, d_hi):
    """The lowest and highest value of src * F_src + dst * F_dst over the sets, for the factor
    pair ``names`` (glpipe.scene.blending's factor names): monotone in src and dst, linear in
    alpha, so the extremes are at the ends (each alpha end tried)."""
    def factor(name, a, d):
        return {"zero": 0.0, "one": 1.0, "src_alpha": a, "one_minus_src_alpha": 1.0 - a,
                "dst_color": d}[name]
    fs, fd = names
    values = []
    for a in (a_lo, a_hi):
        for s, d in ((s_lo, d_lo), (s_hi, d_hi)):
            values.append(s * factor(fs, a, d) + d * factor(fd, a, d))
    stack = np.stack(values)
    return np.clip(stack.min(axis=0), 0, 1), np.clip(stack.max(axis=0), 0, 1)


PRECISIONS = ("destination", "float")
PRECISION = "destination"


def _either8(lo, hi):
    """Bounds in [0, 255] units of real values (floats) -> the 8-bit interval of either
    neighbour of any value between them, widened by _TOL against the bounds' own rounding."""
    return np.clip(np.floor(lo - _TOL), 0, 255), np.clip(np.ceil(hi + _TOL), 0, 255)


def blend_interval(mode: str, c_lo, c_hi, a_lo, a_hi, d_lo8, d_hi8, precision: str | None = None):
    """(n, 4) 8-bit destination sets [d_lo8, d_hi8] (RGBA) and source colour (n, 3) and alpha
    (n,) float sets in [0, 1] -> the (n, 4) 8-bit sets of the blend's results (``PRECISIONS``)."""
    precision = PRECISION if precision is None else precision
    rgb_s, rgb_d, a_s, a_d = BLEND_FACTORS[mode]
    al, ah = a_lo[:, None], a_hi[:, None]
    if precision == "float":
        d_lo, d_hi = d_lo8 / 255.0, d_hi8 / 255.0
        lo = np.empty(d_lo.shape)
        hi = np.empty(d_lo.shape)
        lo[:, :3], hi[:, :3] = _ends((rgb_s, rgb_d), c_lo, c_hi, al, ah, d_lo[:, :3], d_hi[:, :3])
        lo[:, 3:], hi[:, 3:] = _ends((a_s, a_d), al, ah, al, ah, d_lo[:, 3:], d_hi[:, 3:])
        lo8, hi8 = _either8(lo * 255.0, hi * 255.0)
        return lo8.astype(np.uint8), hi8.astype(np.uint8)
    # every operand and product at 8-bit precision: either neighbour of its exact value
    s_lo8, s_hi8 = _either8(np.clip(c_lo, 0, 1) * 255.0, np.clip(c_hi, 0, 1) * 255.0)
    a_lo8, a_hi8 = _either8(np.clip(al, 0, 1) * 255.0, np.clip(ah, 0, 1) * 255.0)

    def factor(name, d_lo, d_hi):
        return {"zero": (0.0, 0.0), "one": (255.0, 255.0), "src_alpha": (a_lo8, a_hi8),
                "one_minus_src_alpha": (255.0 - a_hi8, 255.0 - a_lo8), "dst_color": (d_lo, d_hi)}[name]

    def term(x_lo, x_hi, f):
        # 8-bit operands: the product / 255 floored and ceiled in integers (an exact quotient,
        # e.g. x * 255 / 255, is its own either neighbour)
        lo = np.asarray(x_lo * f[0], np.float64).astype(np.int64)
        hi = np.asarray(x_hi * f[1], np.float64).astype(np.int64)
        return lo // 255, -((-hi) // 255)

    out_lo = np.empty(d_lo8.shape)
    out_hi = np.empty(d_lo8.shape)
    for ch, (fs, fd), (x_lo, x_hi) in ((slice(0, 3), (rgb_s, rgb_d), (s_lo8, s_hi8)),
                                       (slice(3, 4), (a_s, a_d), (a_lo8, a_hi8))):
        d_lo, d_hi = d_lo8[:, ch], d_hi8[:, ch]
        ts = term(x_lo, x_hi, factor(fs, d_lo, d_hi))
        td = term(d_lo, d_hi, factor(fd, d_lo, d_hi))
        out_lo[:, ch] = np.minimum(ts[0] + td[0], 255)
        out_hi[:, ch] = np.minimum(ts[1] + td[1], 255)
    return out_lo.astype(np.uint8), out_hi.astype(np.uint8)


def apply_layers(allowed, frags: dict, modes: list, W: int, H: int):
    """``allowed`` (the opaque objects' ``Allowed``) with the blended candidate fragments
    ``frags`` applied (arrays: pixel (bottom row first), order (draw order), mode (index into
    ``modes``), sure (covers the pixel for certain), z_lo, z_hi, c_lo, c_hi (n, 3), a_lo, a_hi)."""
    def unflip(a):
        return a[::-1].reshape((H * W,) + a.shape[2:])
    n = H * W
    lo = np.concatenate([unflip(allowed.color_lo), np.zeros((n, 1), np.uint8)], axis=1)
    hi = np.concatenate([unflip(allowed.color_hi), np.zeros((n, 1), np.uint8)], axis=1)
    cov = unflip(allowed.coverage)
    from .conformance import BLEND, COVERED, EDGE, EITHER, NOT_COVERED
    a_lo0 = allowed.drawn_alpha_lo if allowed.drawn_alpha_lo is not None else np.full((H, W), 255, np.uint8)
    a_hi0 = allowed.drawn_alpha_hi if allowed.drawn_alpha_hi is not None else np.full((H, W), 255, np.uint8)
    a_lo0, a_hi0 = unflip(a_lo0), unflip(a_hi0)
    lo[:, 3] = np.where(cov == COVERED, a_lo0, 0)
    hi[:, 3] = np.where(cov == NOT_COVERED, 0, a_hi0)
    z_lo, z_hi = unflip(allowed.depth_lo), unflip(allowed.depth_hi)
    reason = unflip(allowed.reason).copy()
    p = frags["pixel"]
    # the depth test (less; ties free) against what the opaque objects leave, never written
    # by a blended object: surely passed below the lowest depth there, possibly below the highest
    may = frags["z_lo"] <= np.take(z_hi, p)
    keep = np.flatnonzero(may)
    f = {k: v[keep] for k, v in frags.items()}
    p = f["pixel"]
    sure = f["sure"] & (f["z_hi"] < np.take(z_lo, p))
    order = np.argsort((p << 40) | f["order"], kind="stable")
    p, sure = p[order], sure[order]
    start = np.ones(len(p), bool)
    start[1:] = p[1:] != p[:-1]
    layer = np.arange(len(p)) - np.maximum.accumulate(np.where(start, np.arange(len(p)), 0)) \
        if len(p) else np.zeros(0, np.int64)
    for k in range(int(layer.max(initial=-1)) + 1):
        sel = np.flatnonzero(layer == k)
        idx = order[sel]
        pk = p[sel]
        for m, mode in enumerate(modes):
            mm = f["mode"][idx] == m
            if not mm.any():
                continue
            i, q = idx[mm], pk[mm]
            b_lo, b_hi = blend_interval(mode, f["c_lo"][i], f["c_hi"][i], f["a_lo"][i], f["a_hi"][i],
                                        lo[q].astype(np.float64), hi[q].astype(np.float64))
            s = sure[sel][mm]
            lo[q] = np.where(s[:, None], b_lo, np.minimum(lo[q], b_lo))
            hi[q] = np.where(s[:, None], b_hi, np.maximum(hi[q], b_hi))
    reason[np.unique(p)] |= np.uint16(BLEND)
    # the frame shows coverage by its alpha: surely > 0, surely 0, or either
    new_cov = np.where(lo[:, 3] > 0, COVERED, np.where(hi[:, 3] == 0, NOT_COVERED, EITHER)).astype(np.uint8)
    reason[(new_cov == EITHER) & (cov != EITHER)] |= EDGE
    flip = lambda a: a.reshape((H, W) + a.shape[1:])[::-1].copy()   # noqa: E731  row 0 = top
    return dataclasses.replace(allowed, coverage=flip(new_cov), color_lo=flip(lo[:, :3]), color_hi=flip(hi[:, :3]),
                               drawn_alpha_lo=flip(lo[:, 3]), drawn_alpha_hi=flip(hi[:, 3]),
                               reason=flip(reason), depth_lo=flip(z_lo), depth_hi=flip(z_hi))


def resolve_blended_samples(per, frags: dict, modes: list, W: int, H: int, samples: int, resolve: str):
    """Multisampled: each sample's set ``per[s]`` (the opaque objects', ``conformance._resolve``
    of that sample's candidates) with the blended candidates of that sample (``frags["sample"]``)
    applied as ``apply_layers`` applies them to a single-sample pixel -- the driver blends every
    covered sample on its own, the fragment's colour shaded once for the pixel, so each
    sample's candidate carries the pixel's colour interval -- then the pixel resolved from its
    samples' colour and alpha sets as an opaque multisampled pixel is
    (``conformance.combine_samples``: the mean of the samples' 8-bit values, either neighbour
    of it, or their hull: GL 4.6 §18.3.1 leaves the resolve to the implementation)."""
    from .conformance import combine_samples
    layered, a_lo, a_hi = [], [], []
    for s, allowed in enumerate(per):
        keep = np.flatnonzero(frags["sample"] == s)
        a = apply_layers(allowed, {k: v[keep] for k, v in frags.items() if k != "sample"}, modes, W, H)
        layered.append(a)
        a_lo.append(a.drawn_alpha_lo)
        a_hi.append(a.drawn_alpha_hi)
    return combine_samples(layered, samples, resolve, (np.stack(a_lo), np.stack(a_hi)))
