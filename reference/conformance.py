"""Conformance mode: per pixel, what the GL specification allows a conformant driver to
show for a scene, rather than the one image llvmpipe makes (``reference.render``).

Freedoms modelled, and why:

* Coverage (GL 4.6 §14.6.1): a rasterizer may snap window x, y to a grid of at least 4
  sub-pixel bits, and says how many it uses in GL_SUBPIXEL_BITS; each vertex coordinate
  may move by up to half a step, ``snap`` = 2^-(bits+1) pixel (1/32 at the minimum, 1/512
  at the 8 bits llvmpipe, softpipe and desktop GPUs report, the default ``SUBPIXEL_BITS``); an edge through two moved vertices moves at a point X by at most
  snap·(|n_x| + |n_y|)·(|1 - t| + |t|) (n: the edge's unit normal, t: where X
  projects on it). A pixel centre within that band of an edge (or exactly on it: any
  consistent fill rule is allowed) "may be either". Watertightness is required of every
  rule: where the band is that of an edge the triangle shares with a neighbour that also
  may cover the pixel, the pixel is covered by one of the two (not free to stay empty).
  A triangle whose area is within the snapping's reach of 0 may be culled or not, and
  under face culling may face either way: all its pixels "may be either".
* Depth: the plane evaluated at the pixel centre in float64, widened by what the snapped
  vertices change it by (|dz/dx| + |dz/dy|)·snap·Σ|b_i|, plus the float32
  evaluation and the 24-bit quantisation (``DEPTH_UNITS`` units of 2^-24). Any fragment
  whose interval reaches below the upper end of a fragment that surely covers the pixel
  may win its depth test (ties within the intervals are free).
* Colour (``COLOUR_MODEL`` "glsl", the default, and always with edited shaders): the GLSL
  the scene uses, the stock shaders or the user's, run over intervals
  (``reference.glsl.intervals``, ``reference.conformance_colour``), a proven bound under the
  precision GLSL 4.50 section 4.7.1 requires of each operation (+, -, * correctly rounded, /
  2.5 ulp, inversesqrt 2 ulp, exp2/log2 3 ulp, pow, sqrt and the rest inherited from their
  definitions). The vertex shader runs over intervals per vertex; its outputs are clipped and
  interpolated over the attribute sampling position (the pixel centre moved by ±snap in x
  and y: the change snapped vertices make to a plane is at most (|da/dx| + |da/dy|)·snap,
  and a perspective-correct attribute, linear-fractional in the position, takes its extremes
  at the box's corners), widened by a bound on the float32 plane set-up and evaluation; the
  fragment shader runs over those intervals. Where a comparison's operand intervals overlap
  (the specular gate, a spot cutoff, a user's ``step`` or ``if``) both outcomes are allowed
  (``LIGHT_GATE``): both sides of a branch run, stores and phis hull, a possible discard
  leaves the fragment "may be missing". Texture lookups take every texel (nearest) or the
  filter at the corners of the weight box (bilinear, 8 sub-texel bits) the coordinate
  interval reaches (``TEXEL``). Fragments whose interval is wider than 1/255 run again over
  2x2 and 4x4 sub-boxes of the sampling box, against the dependency problem of interval
  arithmetic. NaN or an undefined result (x/0, log of a non-positive) is any value
  (``UNDEFINED``). Unsupported constructs (trigonometric built-ins, an index or switch on an
  int derived from a float interval) raise a ``ShaderError`` naming file:line.
* Colour, ``colour="hull"`` (the model before; stock shaders only, not a proven bound): the
  stock shading (``reference.shade``, ``reference.lighting``) evaluated under a set of
  perturbations whose hull stands for the driver's freedoms:
  - the attribute sampling position: the four corners of the ±snap box;
  - the lighting's comparisons: every light position moved by ±LIGHT_NUDGE (relative) along
    each axis (six evaluations);
  - texture filtering: coordinates moved by ±TEXEL_NUDGE texels;
  - rounding: every value widened by ``ROUND_ABS`` absolute (1024·2^-24).
* Either colour model then converts to 8 bits with either neighbour at a tie.

Not modelled (out of scope here): multisampling, passes, and lines/points. Driver defects: a ``reason`` flag
``DRIVER_DEFECT`` is reserved for pixels where a known defect of the driver in use is
reported instead of copied; no defect is registered now (see ``DRIVER_DEFECTS``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import prepare, texture_slots

from . import clip, shade, transform

F32 = np.float32

SUBPIXEL_BITS_MIN = 4                               # GL 4.6 §14.6.1 (GL_SUBPIXEL_BITS >= 4)
SUBPIXEL_BITS = 8                                   # what llvmpipe, softpipe and desktop GPUs report
DEPTH_UNITS = 4.0                                   # units of 2^-24: 1 quantisation + float32 plane
ROUND_ABS = 1024.0 * 2.0 ** -24                     # colour, absolute, before the 8-bit conversion
LIGHT_NUDGE = 2.0 ** -16                            # relative move of each light position
TEXEL_NUDGE = 2.0 ** -9                             # texels: half a step of 8 sub-texel bits
MAX_FRAGMENTS = 1 << 20                             # candidate fragments handled at a time
# the colour model: "glsl", the interval execution of the shaders (reference.conformance_colour,
# a proven bound); "hull", the perturbed stock shading (stock shaders only)
COLOUR_MODEL = "glsl"

# coverage classes
NOT_COVERED, COVERED, EITHER = 0, 1, 2

# reason flags (Allowed.reason), why a pixel's set is wider than one value
EDGE = 1            # a pixel centre within the snapping band of an edge
DEPTH_TIE = 2       # more than one fragment may win the depth test
LIGHT_GATE = 4      # a comparison (specular gate, spot cutoff, a shader's step or if) may go either way
SAMPLE_POSITION = 8  # the attribute sampling position (steep gradient, texel or cutoff boundary)
TEXEL = 16          # texture filtering precision (texel boundary, bilinear weight)
ROUNDING = 32       # the 8-bit conversion of a value at (or within rounding of) a tie
UNDEFINED = 64      # the shading is NaN: the specification leaves the result undefined
DRIVER_DEFECT = 128  # a known defect of the driver (reported, not copied); none registered
REASONS = {EDGE: "triangle edge", DEPTH_TIE: "depth tie", LIGHT_GATE: "a comparison either way (specular gate, spot cutoff, step)",
           SAMPLE_POSITION: "sampling position", TEXEL: "texture filtering", ROUNDING: "rounding tie",
           UNDEFINED: "undefined (NaN)", DRIVER_DEFECT: "driver defect"}

# Known driver defects: (GL_RENDERER substring, predicate(frame, allowed) -> (H, W) bool, text).
# Empty: the noperspective NaN glpipe used to meet is avoided in the shaders (README).
DRIVER_DEFECTS: list = []


def reason_text(flags: int) -> str:
    """Words for a reason bit set; "shading value" when no freedom applies."""
    words = [text for bit, text in REASONS.items() if flags & bit]
    return ", ".join(words) if words else "shading value"


@dataclass(frozen=True, eq=False)
class Allowed:
    """What the specification allows per pixel, images top row first (as ``Frame``).

    coverage: (H, W) uint8, NOT_COVERED (0) / COVERED (1) / EITHER (2)
    depth_lo, depth_hi: (H, W) float64 window depth in [0, 1], the interval the winning
        fragment's depth may have (1.0, the clear value, where nothing may be drawn)
    color_lo, color_hi: (H, W, 3) uint8, per channel the inclusive interval of 8-bit values
    reason: (H, W) uint16, bit set of the flags above (``reason_text``)
    value: (H, W, 3) float32, the colour the unperturbed shading gives in [0, 1] (for reports)
    """

    coverage: np.ndarray
    depth_lo: np.ndarray
    depth_hi: np.ndarray
    color_lo: np.ndarray
    color_hi: np.ndarray
    reason: np.ndarray
    value: np.ndarray

    @property
    def width(self) -> int:
        return self.coverage.shape[1]

    @property
    def height(self) -> int:
        return self.coverage.shape[0]

    def widths(self) -> dict:
        """Tightness figures: over covered pixels, the fraction whose colour interval is at
        most 2/255 wide (all channels) and the 99th percentile width; "may be either" pixels."""
        cov = self.coverage == COVERED
        w = (self.color_hi.astype(np.int16) - self.color_lo.astype(np.int16)).max(axis=2)
        wc = w[cov]
        return {"covered": int(cov.sum()), "either": int((self.coverage == EITHER).sum()),
                "within_2": float(np.mean(wc <= 2)) if wc.size else 1.0,
                "p99_width": int(np.percentile(wc, 99, method="higher")) if wc.size else 0,
                "max_width": int(wc.max()) if wc.size else 0}


def vertex_snap(subpixel_bits: int) -> float:
    """Pixels a window coordinate may move by on a grid of ``subpixel_bits`` bits."""
    return 0.5 / (1 << int(subpixel_bits))


def allowed(scene, width: int | None = None, height: int | None = None,
            subpixel_bits: int = SUBPIXEL_BITS, shaders=None, colour: str | None = None) -> Allowed:
    """The allowed set of a single-sample colour render of ``scene`` (see the module).

    subpixel_bits: the driver's GL_SUBPIXEL_BITS (the specification's minimum is 4);
    the snapping band of edges and of the attribute sampling position follows it.
    shaders: the shader directory the GL render used (None: $GLPIPE_SHADERS, else the shipped
    shaders). colour: "glsl" (the interval execution of the shaders, a proven bound) or
    "hull" (the perturbed stock shading, stock shaders only); None: ``COLOUR_MODEL``, and
    always "glsl" with edited shaders."""
    if colour is None:
        colour = COLOUR_MODEL
    if colour not in ("glsl", "hull"):
        from glpipe.errors import UsageError
        raise UsageError(f"conformance: colour={colour!r}; use 'glsl' or 'hull'")
    from .render import uses_glsl
    if shaders or uses_glsl(shaders):
        colour = "glsl"
    if subpixel_bits < SUBPIXEL_BITS_MIN:
        from glpipe.errors import UsageError
        raise UsageError(f"conformance: subpixel_bits={subpixel_bits} is below the GL minimum of "
                         f"{SUBPIXEL_BITS_MIN}; pass the driver's GL_SUBPIXEL_BITS")
    snap = vertex_snap(subpixel_bits)
    prep = prepare(scene, width, height, False)
    W, H = prep.width, prep.height
    parts = []
    order = edge_base = 0
    for draw in prep.draws:
        top = edge_base
        for f in _draw_fragments(draw, prep, W, H, snap, colour, shaders):
            f["order"] = f["order"] + order
            top = max(top, edge_base + int(f["edge_id"].max(initial=-1)) + 1)
            f["edge_id"] = f["edge_id"] + edge_base      # edges are shared within one object
            parts.append(f)
        order += draw.obj.mesh.n_faces
        edge_base = top
    background = np.asarray(prep.background, np.float64)
    return _resolve(parts, W, H, background)


def _light_variants(prep):
    """Prepared copies with every light position nudged along ±x, ±y, ±z."""
    L = prep.lights
    if len(L) == 0:
        return []
    pos = np.asarray(L.position, np.float64)
    size = np.maximum(np.abs(pos[:, :3]).max(axis=1, keepdims=True), 1.0)
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            p = pos.copy()
            p[:, axis] += sign * LIGHT_NUDGE * size[:, 0]
            directional = p[:, 3] == 0
            p[directional, :3] /= np.linalg.norm(p[directional, :3], axis=1, keepdims=True)
            out.append(dataclasses.replace(prep, lights=dataclasses.replace(L, position=p.astype(F32))))
    return out


def _draw_fragments(draw, prep, W, H, snap, colour="hull", shaders=None):
    """Candidate fragments of one object: dicts of per-fragment arrays (see ``_resolve``)."""
    obj = draw.obj
    mesh = obj.mesh
    slots = texture_slots(obj)
    vin = vertex_input(mesh)
    T = mesh.n_faces
    stage = None
    if colour == "glsl":
        # the interval execution of the object's GLSL (reference.conformance_colour)
        from . import conformance_colour
        from .glsl import program_model
        program = program_model(draw, prep, slots, shaders)
        pos_clip, ivo = conformance_colour.vertex_intervals(program, draw, prep, slots, vin, mesh)
        stage = conformance_colour.FragmentStage(program, draw, prep, slots)
        values = ivo.corners()
        cv = vin.corner_vertex.reshape(T, 3)
    else:
        verts = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        pos_clip = verts.pos_clip
        preps = [prep] + _light_variants(prep)
        outs = [shade.vertex_outputs(draw, p, verts, vin, mesh, slots) for p in preps]
        K = outs[0].unique.shape[1]
        cv = outs[0].corner_vertex.reshape(T, 3)
        values = np.concatenate([o.corners(0, T) for o in outs], axis=2)
        flat = np.tile(outs[0].flat, len(outs))
        if flat.any():
            values[:, :, flat] = values[:, :1, flat]
    clipped = clip.clip_triangles(pos_clip[cv], values)
    window = transform.viewport_transform(clipped.pos_clip, W, H, clipped.made)
    cvals = clipped.values if stage is None else conformance_colour.widen_clipped(clipped.values, clipped.made, ivo)
    finite = np.isfinite(window).all(axis=(1, 2))
    if stage is None:
        finite &= np.isfinite(cvals).all(axis=(1, 2))
    window, vals, source = window[finite], cvals[finite], clipped.source[finite]
    if not len(window):
        return
    xy = window[:, :, :2].astype(np.float64)
    area2 = ((xy[:, 1, 0] - xy[:, 0, 0]) * (xy[:, 2, 1] - xy[:, 0, 1])
             - (xy[:, 2, 0] - xy[:, 0, 0]) * (xy[:, 1, 1] - xy[:, 0, 1]))
    edge_len = np.linalg.norm(xy[:, [1, 2, 0]] - xy, axis=2)
    # moving each corner by snap in x and y changes 2·area by at most 2·snap·Σ|edges|·√2
    area_reach = 2.0 * np.sqrt(2.0) * snap * edge_len.sum(axis=1) + 2.0 ** -20 * (W + H) ** 2
    ambiguous = np.abs(area2) <= area_reach
    front = area2 > 0
    keep = np.ones(len(window), bool)
    if obj.cull == "back":
        keep = front | ambiguous
    elif obj.cull == "front":
        keep = ~front | ambiguous
    idx = np.flatnonzero(keep)
    window, vals, source, xy = window[idx], vals[idx], source[idx], xy[idx]
    area2, ambiguous, front = area2[idx], ambiguous[idx], front[idx]
    edge_id, forward = _edge_ids(window)
    # which side of its edge (in the edge's canonical direction) each triangle lies on
    edge_side = np.where(forward == (area2 > 0)[:, None], 1, -1).astype(np.int8)
    # float32 window positions stand for the exact ones: their error (a few ulps of
    # coordinates below W + H) is far inside the band
    slack = 2.0 ** -18 * (W + H)
    x0 = np.clip(np.floor(xy[:, :, 0].min(axis=1) - 1), 0, W - 1).astype(np.int64)
    x1 = np.clip(np.ceil(xy[:, :, 0].max(axis=1) + 1), 0, W - 1).astype(np.int64)
    y0 = np.clip(np.floor(xy[:, :, 1].min(axis=1) - 1), 0, H - 1).astype(np.int64)
    y1 = np.clip(np.ceil(xy[:, :, 1].max(axis=1) + 1), 0, H - 1).astype(np.int64)
    nx, ny = x1 - x0 + 1, y1 - y0 + 1
    boxes = nx * ny
    ends = np.cumsum(boxes)
    lo = 0
    while lo < len(boxes):
        before = ends[lo - 1] if lo else 0
        hi = max(int(np.searchsorted(ends, before + MAX_FRAGMENTS, side="right")), lo + 1)
        sl = slice(lo, hi)
        tri = np.repeat(np.arange(lo, hi), boxes[sl])
        k = np.arange(len(tri)) - np.repeat(np.cumsum(boxes[sl]) - boxes[sl], boxes[sl])
        px = x0[tri] + k % nx[tri]
        py = y0[tri] + k // nx[tri]
        f = _classify(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap)
        if f is not None:
            t, fx, fy, definite, near, amb = f
            if stage is None:
                c_lo, c_hi, reason, value = _colour_interval(draw, preps, outs, slots, window, vals, front, K,
                                                             t, fx, fy, snap)
            else:
                c_lo, c_hi, reason, value, k_may, k_must = _colour_interval_glsl(
                    stage, ivo, window, vals, front, amb, t, fx, fy, snap, W + H)
                # a fragment the shader surely discards is no candidate; one it may discard may
                # be missing: never a sure cover, nor half of a watertight pair
                keep = ~k_must
                t, fx, fy, definite, near, amb = t[keep], fx[keep], fy[keep], definite[keep], near[keep], amb[keep]
                c_lo, c_hi, reason, value, k_may = c_lo[keep], c_hi[keep], reason[keep], value[keep], k_may[keep]
                definite = definite & ~k_may
                amb = amb | k_may
                if not len(t):
                    lo = hi
                    continue
            z_lo, z_hi = _depth_interval(window, t, fx, fy, snap)
            yield {"pixel": fy * W + fx, "tri": t, "order": source[t], "definite": definite,
                   "near_edge": near, "ambiguous": amb, "edge_id": edge_id[t], "edge_side": edge_side[t], "z_lo": z_lo, "z_hi": z_hi,
                   "c_lo": c_lo, "c_hi": c_hi, "reason": reason, "value": value}
        lo = hi


def _edge_ids(window):
    """(T, 3) int64: an id per edge (corner k to k+1) shared by triangles whose window
    positions of its ends are bit-identical (shared vertices transform identically), and
    (T, 3) bool: the edge runs in its canonical direction (lower end first)."""
    xy = np.ascontiguousarray(window[:, :, :2]).view(np.uint64)[..., 0]      # (T, 3) both floats' bits
    a, b = xy, xy[:, [1, 2, 0]]
    pairs = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=2).reshape(-1, 2)
    _, inv = np.unique(pairs, axis=0, return_inverse=True)
    return inv.reshape(-1, 3).astype(np.int64), a < b


def _classify(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap):
    """Which box pixels each triangle surely / maybe covers: (tri, x, y, definite, near)
    for the candidates, near: (n, 3) bool, the centre lies in edge k's band; ambiguous:
    (n,) bool, the triangle may be dropped or face either way."""
    cx, cy = px + 0.5, py + 0.5
    p = xy[tri]                                          # (n, 3, 2)
    q = p[:, [1, 2, 0]]
    d = q - p
    length = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        rx, ry = cx[:, None] - p[..., 0], cy[:, None] - p[..., 1]
        cross = d[..., 0] * ry - d[..., 1] * rx          # > 0 on the left of the edge
        dist = cross / length
        t = (rx * d[..., 0] + ry * d[..., 1]) / (length * length)
        n1 = (np.abs(d[..., 0]) + np.abs(d[..., 1])) / length
        band = snap * n1 * (np.abs(1 - t) + np.abs(t)) + slack
    zero = ~(length > 0)
    dist[zero] = 0.0
    band[zero] = 2 * snap + slack
    sign = np.where(area2[tri] >= 0, 1.0, -1.0)[:, None]
    inside = sign * dist
    maybe_ccw = (dist >= -band).all(axis=1)
    maybe_cw = (-dist >= -band).all(axis=1)
    amb = ambiguous[tri]
    candidate = np.where(amb, maybe_ccw | maybe_cw, (inside >= -band).all(axis=1))
    if not candidate.any():
        return None
    definite = (inside > band).all(axis=1) & ~amb
    near = np.abs(inside) <= band
    c = np.flatnonzero(candidate)
    return tri[c], px[c], py[c], definite[c], near[c] & ~amb[c][:, None], amb[c]


def _depth_interval(window, tri, x, y, snap):
    w = window[tri].astype(np.float64)                   # (n, 3, 4)
    x0, y0 = w[:, 0, 0], w[:, 0, 1]
    e1x, e1y = w[:, 1, 0] - x0, w[:, 1, 1] - y0
    e2x, e2y = w[:, 2, 0] - x0, w[:, 2, 1] - y0
    det = e1x * e2y - e2x * e1y
    rx, ry = x + 0.5 - x0, y + 0.5 - y0
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = (rx * e2y - e2x * ry) / det
        b2 = (e1x * ry - rx * e1y) / det
        b0 = 1 - b1 - b2
        z = w[:, :, 2]
        dz1, dz2 = z[:, 1] - z[:, 0], z[:, 2] - z[:, 0]
        dzdx = (dz1 * e2y - dz2 * e1y) / det
        dzdy = (dz2 * e1x - dz1 * e2x) / det
        zc = z[:, 0] + b1 * dz1 + b2 * dz2
        reach = (np.abs(dzdx) + np.abs(dzdy)) * snap * (np.abs(b0) + np.abs(b1) + np.abs(b2))
    unit = DEPTH_UNITS * 2.0 ** -24
    bad = ~np.isfinite(zc) | ~np.isfinite(reach)
    z_lo = np.where(bad, z.min(axis=1), zc - reach) - unit
    z_hi = np.where(bad, z.max(axis=1), zc + reach) + unit
    return z_lo, z_hi


def _colour_interval(draw, preps, outs, slots, window, vals, front, K, tri, x, y, snap):
    """Per fragment: colour lo, hi (n, 3) float64 in [0, 1], reason flags, base value."""
    base = outs[0]
    v0 = vals[:, :, :K]
    fx, fy = x.astype(np.float64), y.astype(np.float64)

    def colours(p, o, values, dx=0.0, dy=0.0):
        c = shade.fragment_colors(draw, p, o, slots, window, values, front, tri, fx + dx, fy + dy)
        return np.asarray(c, np.float64)

    value = colours(preps[0], base, v0)
    groups = {}
    if len(preps) > 1:
        groups[LIGHT_GATE] = [colours(p, o, vals[:, :, K * i:K * (i + 1)])
                              for i, (p, o) in enumerate(zip(preps, outs)) if i]
    s = snap
    groups[SAMPLE_POSITION] = [colours(preps[0], base, v0, dx, dy) for dx in (-s, s) for dy in (-s, s)]
    st_cols = [base.columns[n] for n in ("st", "st_affine") if n in base.columns]
    if st_cols and slots:
        eps = _st_nudge(slots)
        wcol = base.columns.get("w")
        variants = []
        for es, et in ((eps, eps), (-eps, -eps), (eps, -eps), (-eps, eps)):
            nv = v0.copy()
            for name in ("st", "st_affine"):
                if name not in base.columns:
                    continue
                cs = base.columns[name]
                scale = nv[:, :, wcol.start] if name == "st_affine" else 1.0
                nv[:, :, cs.start] += F32(es) * scale
                nv[:, :, cs.start + 1] += F32(et) * scale
            variants.append(colours(preps[0], base, nv))
        groups[TEXEL] = variants
    lo, hi = value.copy(), value.copy()
    reason = np.zeros(len(tri), np.uint16)
    nan = np.isnan(value).any(axis=1)
    for flag, cs in groups.items():
        stack = np.stack(cs)
        nan |= np.isnan(stack).any(axis=(0, 2))
        glo, ghi = np.nanmin(stack, axis=0), np.nanmax(stack, axis=0)
        spread = (np.maximum(ghi, value) - np.minimum(glo, value)).max(axis=1)
        reason[spread * 255 >= 0.5] |= flag
        lo, hi = np.fmin(lo, glo), np.fmax(hi, ghi)
    lo, hi = lo - ROUND_ABS, hi + ROUND_ABS
    lo[nan], hi[nan] = 0.0, 1.0
    reason[nan] |= UNDEFINED
    return np.clip(lo, 0, 1), np.clip(hi, 0, 1), reason, np.nan_to_num(value)


def _colour_interval_glsl(stage, ivo, window, vals, front, amb, tri, x, y, snap, size):
    """Per fragment, from the interval execution of the object's shaders: colour lo, hi (n, 3)
    in [0, 1], reason flags, a representative value, and whether the shader may / must discard."""
    c_lo, c_hi, flags, k_may, k_must, value = stage.run(ivo, window, vals, front, amb, tri, x, y, snap, size)
    wide = (c_hi - c_lo).max(axis=1) * 255 >= 0.5
    reason = np.zeros(len(tri), np.uint16)
    reason[wide & flags["compared"]] |= LIGHT_GATE
    reason[wide & flags["texel"]] |= TEXEL
    reason[wide & ~flags["compared"] & ~flags["texel"]] |= SAMPLE_POSITION
    reason[flags["undefined"]] |= UNDEFINED
    return c_lo, c_hi, reason, value, k_may, k_must


def _st_nudge(slots) -> float:
    eps = []
    for s in slots:
        scale = max(float(np.abs(s.scale).max()), 1e-6)
        if s.kind:
            eps.append(2.0 ** -18 / scale)            # procedural: float32 st and its scaling
        else:
            h, w = s.texture.image.shape[:2]
            eps.append(TEXEL_NUDGE / (max(h, w) * scale))
    return min(eps)


def to_8bit_interval(lo, hi):
    """[lo, hi] in [0, 1] -> the inclusive 8-bit values round-to-nearest of any value in it
    may give, either neighbour at a tie (GL 4.6 §2.3.5.2 leaves the tie to the driver),
    and either within the float32 rounding of the product c·255 of a tie."""
    # the driver's c·255 is a float32 product (±0.5 ulp of values below 256, 2^-16)
    tol = 2.0 ** -16
    lo8 = np.ceil(np.asarray(lo, np.float64) * 255.0 - 0.5 - tol)
    hi8 = np.floor(np.asarray(hi, np.float64) * 255.0 + 0.5 + tol)
    return np.clip(lo8, 0, 255).astype(np.uint8), np.clip(hi8, 0, 255).astype(np.uint8)


def _resolve(parts, W, H, background):
    n = W * H
    bg_lo, bg_hi = to_8bit_interval(background, background)
    if not parts:
        cov = np.zeros((H, W), np.uint8)
        one = np.ones((H, W))
        return Allowed(cov, one, one.copy(), np.broadcast_to(bg_lo, (H, W, 3)).copy(),
                       np.broadcast_to(bg_hi, (H, W, 3)).copy(), np.zeros((H, W), np.uint16),
                       np.broadcast_to(background.astype(F32), (H, W, 3)).copy())
    f = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    pixel = f["pixel"]
    # depth "less" against the cleared 1.0: a fragment at the far plane may fail it
    drawable = f["z_lo"] < 1.0
    definite = f["definite"] & (f["z_hi"] < 1.0)
    grouped, z_sure = _watertight(f, n)
    grouped &= (z_sure < 1.0) & ~definite
    sure = definite | grouped
    min_sure = np.full(n, np.inf)
    np.minimum.at(min_sure, pixel[sure], z_sure[sure])
    possible = drawable & (f["z_lo"] <= np.take(min_sure, pixel))
    p = np.flatnonzero(possible)
    pix = pixel[p]
    c_lo8, c_hi8 = to_8bit_interval(f["c_lo"][p], f["c_hi"][p])
    lo = np.full((n, 3), 255, np.uint8)
    hi = np.zeros((n, 3), np.uint8)
    np.minimum.at(lo, pix, c_lo8)
    np.maximum.at(hi, pix, c_hi8)
    z_lo = np.full(n, np.inf)
    z_hi = np.full(n, -np.inf)
    np.minimum.at(z_lo, pix, np.clip(f["z_lo"][p], 0, 1))
    np.maximum.at(z_hi, pix, np.clip(f["z_hi"][p], 0, 1))
    count = np.bincount(pix, minlength=n)
    reason = np.zeros(n, np.uint16)
    np.bitwise_or.at(reason, pix, f["reason"][p])
    covered = np.isfinite(min_sure)
    # a pixel a fragment may (but need not) cover, or that two fragments may win
    reason[(count > 1) & covered] |= DEPTH_TIE
    either = (count > 0) & ~covered
    reason[either] |= EDGE
    # the background where nothing surely covers
    lo[~covered] = np.minimum(lo[~covered], bg_lo)
    hi[~covered] = np.maximum(hi[~covered], bg_hi)
    z_lo[~covered] = np.minimum(z_lo[~covered], 1.0)
    z_hi[~covered] = 1.0
    cov = np.where(covered, COVERED, np.where(count > 0, EITHER, NOT_COVERED)).astype(np.uint8)
    rounding = (hi.astype(np.int16) - lo.astype(np.int16)).max(axis=1) > 0
    reason[rounding & (reason == 0)] |= ROUNDING
    value = np.broadcast_to(background.astype(F32), (n, 3)).copy()
    # the value shown in reports: the nearest possible fragment's unperturbed shading
    first = np.full(n, np.inf)
    np.minimum.at(first, pix, f["z_lo"][p])
    pick = p[f["z_lo"][p] == np.take(first, pix)]
    value[pixel[pick]] = f["value"][pick]
    flip = lambda a: a.reshape((H, W) + a.shape[1:])[::-1].copy()   # noqa: E731  row 0 = top
    return Allowed(flip(cov), flip(z_lo), flip(z_hi), flip(lo), flip(hi), flip(reason), flip(value))


def _watertight(f, n):
    """(m,) bool and (m,) float64: a candidate fragment whose centre is in the band of exactly one edge,
    an edge shared with a triangle on its other side that is a candidate at the pixel with
    that same edge its only band: one of the two covers the pixel (any consistent rule is
    watertight); the depth up to which the pair surely reaches (the farther z_hi).
    Near a vertex (two bands) nothing is assumed."""
    near = f["near_edge"]
    one = (near.sum(axis=1) == 1) & ~f["definite"] & ~f["ambiguous"]
    k = np.argmax(near, axis=1)
    rows = np.flatnonzero(one)
    edge = f["edge_id"][rows, k[rows]]
    side = f["edge_side"][rows, k[rows]]
    key = edge * n + f["pixel"][rows]
    # both sides of the (edge, pixel) present
    pos = np.unique(key[side > 0])
    neg = np.unique(key[side < 0])
    out = np.zeros(len(near), bool)
    out[rows] = np.isin(key, pos) & np.isin(key, neg)
    # either of the pair may be the one drawn: the pixel is surely reached only as near
    # as the farther of the two
    z_sure = np.array(f["z_hi"], np.float64, copy=True)
    g = np.flatnonzero(out)
    if len(g):
        gkey = f["edge_id"][g, k[g]] * n + f["pixel"][g]
        uniq, inv = np.unique(gkey, return_inverse=True)
        far = np.full(len(uniq), -np.inf)
        np.maximum.at(far, inv, f["z_hi"][g])
        z_sure[g] = far[inv]
    return out, z_sure
