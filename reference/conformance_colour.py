"""Conformance mode's colour intervals from the GLSL the scene uses (the stock shaders or the
user's edited ones): the vertex shader run over intervals (``glsl.intervals``) per vertex, its
outputs clipped and interpolated over the attribute sampling freedom, the fragment shader run
over intervals per candidate fragment. ``reference.conformance`` calls ``vertex_intervals`` and
``fragment_intervals`` from its ``_draw_fragments``.

Interpolation bound. A fragment's input interval is the hull, over the four corners of the
pixel centre moved by ±snap in x and y (the sampling freedom ``conformance.allowed`` models),
of sum_i b_i [lo_i, hi_i] (b_i: the perspective-correct barycentrics at that point, screen-space
ones for ``noperspective``; each corner's value interval from the vertex stage): a
perspective-correct attribute is a linear-fractional function of the sample position, whose
extremes over a box are at its corners. The driver's float32 set-up and evaluation of the plane
equations add an error the GL specification does not bound. The bound used counts the float32
roundings of a plane evaluated from the window origin, as llvmpipe's set-up does
(``reference.interpolate``): for corner values c_i, the gradients' two products and difference
(about 4 ulp of |grad c| each) times the window coordinate, and about 4 more roundings of terms
that size in the origin and the evaluation: 8 * 2^-24 |grad c| (W + H) with |grad c|_1 <= G/2
(max c_i - min c_i) (G: the sum of the three barycentrics' screen gradients), plus 4 roundings
of terms the size of the largest |c_i| (the corner's a/w, the origin, the two evaluation steps):
    e(c) = 2^-22 (max_i |c_i| + G (W + H) (max_i c_i - min_i c_i)).
A screen-linear attribute a is off by e(a); a perspective-correct one, the quotient of the planes
of a/w and 1/w, by (e(a/w) + |a| e(1/w)) / (1/w at the fragment) plus 3 ulp. (llvmpipe's own
float32 results stay within a quarter of it on the examples: benchmarks/interpolation_error.py.) Clipping's new corners (float32 lerps) add 2^-21 of the triangle's largest value.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glpipe.errors import ShaderError
from glpipe.gl.programs import uniform_values

from .glsl import intervals as ivm
from .glsl.program import W_CLIP

F32 = np.float32
LANES = 1 << 14                 # fragments per interval run (each SSA value holds LANES complex128)
INTERP_VALUE = 2.0 ** -22       # the plane's value terms: 4 roundings of the largest corner value
INTERP_GRADIENT = 2.0 ** -22    # its gradient terms: 8 roundings of |grad a| (W + H), |grad a| <= G/2 spread
CLIP_REL = 2.0 ** -21
U32 = 2.0 ** -23
REFINE_WIDTH = 1.0 / 255        # fragments wider than this run again over sub-boxes of the sampling box
REFINE_SPLITS = (2, 4)          # 2x2, then 4x4 sub-boxes
# the per-fragment flags of a run: a comparison either way, a lookup over several texels, and
# a result the specification leaves undefined (any: NaN and the rest; normalize of a vector
# whose length may be 0; an index out of bounds), the colour then any value
FLAGS = ("compared", "texel", "undefined", "undef_normalize", "undef_index")


@dataclass(frozen=True)
class IntervalOutputs:
    """The vertex stage's outputs per distinct vertex as intervals: lo, hi (V', K) float64;
    columns: varying name -> slice; flat, linear (noperspective, holding value·w beside the
    W_CLIP column), ints (flat int varyings, exact) (K,) bool."""

    lo: np.ndarray
    hi: np.ndarray
    corner_vertex: np.ndarray
    columns: dict
    flat: np.ndarray
    linear: np.ndarray
    ints: np.ndarray
    # gl_Position's bounds (V', 4) float64 over every evaluation the GLSL precision allows
    pos_lo: np.ndarray | None = None
    pos_hi: np.ndarray | None = None
    # per kind (intervals.NAN, ZERO_NORMALIZE, BAD_INDEX), (V',) bool: the vertex stage's
    # result was undefined there (its outputs are then any value)
    undefined: dict | None = None

    @property
    def K(self) -> int:
        return self.lo.shape[1]

    def corners(self) -> np.ndarray:
        """(T, 3, 2K) per face corner: lo columns then hi columns, flat ones the provoking vertex's."""
        cv = self.corner_vertex.reshape(-1, 3)
        v = np.concatenate([self.lo[cv], self.hi[cv]], axis=2)
        flat = np.concatenate([self.flat, self.flat])
        if flat.any():
            v[:, :, flat] = v[:, :1, flat]
        return v


def vertex_intervals(program, draw, prep, slots, vin, mesh):
    """-> (pos_clip (V', 4) float32 of the exact CPU model, IntervalOutputs)."""
    pos, _ = program.vertex(draw, prep, slots, vin, mesh)
    inputs, uniforms, samplers, n = program.vertex_inputs(draw, prep, slots, vin, mesh)
    outs, vm = ivm.run_stage(program.vs, inputs, uniforms, samplers, n)
    p_lo, p_hi = ivm.lo_hi(program._position(outs, n, raw=True))
    # a vertex on which a result is undefined (normalize(L - P) with the light at the vertex,
    # a NaN, an index out of bounds): its outputs any value, which the fragments reading them
    # take as undefined (``FragmentStage``)
    undef = np.zeros(n, bool)
    for m in vm.undefined.values():
        undef |= m
    w = ivm.iv(pos[:, 3].astype(np.float64))
    los, his, columns, flat, linear, ints, k = [], [], {}, [], [], [], 0
    for name, _, vs_vid, comps, is_flat in program.varyings:
        v = outs[vs_vid]
        v = np.broadcast_to(v, ((comps,) if comps else ()) + (n,)).reshape(-1, n)
        is_int = name in program.int_varyings
        if is_int:
            lo, hi = ivm.lo_hi(v)
            if not np.array_equal(lo, hi) or (np.abs(lo) >= 2 ** 24).any():
                raise ShaderError(f"{program.vs.file}: the flat int varying {name} depends on a float "
                                  "interval or passes 2^24; the conformance model carries exact small "
                                  "integers only")
        elif name in program.noperspective:
            v = ivm._mul(ivm.iv(*ivm.lo_hi(v)), w)
        lo, hi = ivm.lo_hi(v)
        los.append(lo)
        his.append(hi)
        c = lo.shape[0]
        columns[name] = slice(k, k + c)
        flat += [is_flat] * c
        linear += [name in program.noperspective] * c
        ints += [is_int] * c
        k += c
    if program.noperspective:
        los.append(pos[:, 3][None].astype(np.float64))
        his.append(pos[:, 3][None].astype(np.float64))
        columns[W_CLIP] = slice(k, k + 1)
        flat.append(False)
        linear.append(False)
        ints.append(False)
        k += 1
    lo = np.concatenate(los, axis=0).T if los else np.zeros((n, 0))
    hi = np.concatenate(his, axis=0).T if his else np.zeros((n, 0))
    if undef.any():
        fl = ~np.array(ints, bool)
        lo, hi = lo.copy(), hi.copy()
        lo[np.ix_(undef, fl)], hi[np.ix_(undef, fl)] = -np.inf, np.inf
    return pos, IntervalOutputs(np.ascontiguousarray(lo), np.ascontiguousarray(hi), vin.corner_vertex,
                                columns, np.array(flat, bool), np.array(linear, bool), np.array(ints, bool),
                                np.ascontiguousarray(p_lo.T), np.ascontiguousarray(p_hi.T),
                                {k: v.copy() for k, v in vm.undefined.items()})


def widen_clipped(values, made, outs: IntervalOutputs):
    """Clipped corner values (T', 3, 2K) float32 -> float64 bounds again outward: the float32
    store of a float64 bound (2^-23 of it), and on triangles with corners made by clipping the
    float32 lerp (CLIP_REL of the triangle's largest value)."""
    K = outs.K
    v = values.astype(np.float64)
    lo, hi = v[:, :, :K], v[:, :, K:]
    keep = outs.ints
    mag = np.maximum(np.abs(lo), np.abs(hi))
    err = mag * 2.0 ** -23 + 2.0 ** -149
    tri_made = made.any(axis=1)
    if tri_made.any():
        err = err + np.where(tri_made[:, None, None], CLIP_REL * mag.max(axis=1, keepdims=True), 0.0)
    err[:, :, keep] = 0.0
    return np.concatenate([lo - err, hi + err], axis=2)


def _barycentrics(w, px, py):
    """Screen-space barycentrics (n, 3) of points (px, py) in triangles w (n, 3, >=2), float64,
    and their screen gradients' magnitude sum (n,).

    A triangle of zero area in window space (det 0: two corners on one point, or three on a
    line, as the slivers clipping a polygon fanned across the window leaves) has none: its rows
    are NaN (g inf), which the callers take as "any value". (Dividing by its det gave ±inf or
    NaN weights, and 1 - b1 - b2 then inf - inf: NumPy's "invalid value" warning.)"""
    x0, y0 = w[:, 0, 0], w[:, 0, 1]
    e1x, e1y = w[:, 1, 0] - x0, w[:, 1, 1] - y0
    e2x, e2y = w[:, 2, 0] - x0, w[:, 2, 1] - y0
    det = e1x * e2y - e2x * e1y
    rx, ry = px - x0, py - y0
    area = det != 0
    b1 = np.divide(rx * e2y - e2x * ry, det, out=np.full(det.shape, np.nan), where=area)
    b2 = np.divide(e1x * ry - rx * e1y, det, out=np.full(det.shape, np.nan), where=area)
    g = np.divide(np.abs(e2y) + np.abs(e2x) + np.abs(e1y) + np.abs(e1x) + np.abs(e2y - e1y)
                  + np.abs(e2x - e1x), np.abs(det), out=np.full(det.shape, np.inf), where=area)
    return np.stack([1 - b1 - b2, b1, b2], axis=1), g


def _weighted(b, lo, hi):
    """sum_i b_i [lo_i, hi_i] for b (n, 3), lo/hi (n, 3, K) -> (n, K) bounds."""
    bb = b[:, :, None]
    with np.errstate(invalid="ignore"):
        a, c = bb * lo, bb * hi
    return np.minimum(a, c).sum(axis=1), np.maximum(a, c).sum(axis=1)


def _interpolate(outs: IntervalOutputs, w, vals, x, y, box, size):
    """Fragment input bounds (n, K) over the sampling freedom, as the module says."""
    K = outs.K
    lo_c, hi_c = vals[:, :, :K], vals[:, :, K:]
    oow = w[:, :, 3]
    smooth = ~outs.flat & ~outs.linear
    lin = outs.linear
    if lin.any():
        # noperspective: (value·w) / w per corner, then screen-linear
        wc = outs.columns[W_CLIP]
        dl, dh = ivm.lo_hi(ivm._div(ivm.iv(lo_c[:, :, lin], hi_c[:, :, lin]),
                                    ivm.iv(lo_c[:, :, wc], hi_c[:, :, wc])))
    lo = np.full((len(x), K), np.inf)
    hi = np.full((len(x), K), -np.inf)
    g = None
    for sx in box[:2]:
        for sy in box[2:]:
            lam, g = _barycentrics(w, x + 0.5 + sx, y + 0.5 + sy)
            with np.errstate(divide="ignore", invalid="ignore"):
                q = lam * oow
                b = q / q.sum(axis=1, keepdims=True)
            if smooth.any():
                a, c = _weighted(b, lo_c[:, :, smooth], hi_c[:, :, smooth])
                lo[:, smooth] = np.fmin(lo[:, smooth], a)
                hi[:, smooth] = np.fmax(hi[:, smooth], c)
            if lin.any():
                a, c = _weighted(lam, dl, dh)
                lo[:, lin] = np.fmin(lo[:, lin], a)
                hi[:, lin] = np.fmax(hi[:, lin], c)
    # the plane of a (or of a/w) from its corner values c_i in float32 (the module's count)
    mag = np.maximum(np.abs(lo), np.abs(hi))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        gs = (g * size)[:, None]
        o = np.abs(oow)[:, :, None]
        p_lo, p_hi = lo_c * o, hi_c * o
        e_p = (INTERP_VALUE * np.maximum(np.abs(p_lo), np.abs(p_hi)).max(axis=1)
               + INTERP_GRADIENT * gs * (p_hi.max(axis=1) - p_lo.min(axis=1)))
        e_q = (INTERP_VALUE * np.abs(oow).max(axis=1) + INTERP_GRADIENT * g * size
               * (oow.max(axis=1) - oow.min(axis=1)))[:, None]
        q = (lam * oow).sum(axis=1)[:, None]
        persp = (e_p + mag * e_q) / q + 3 * U32 * mag
        screen = (INTERP_VALUE * np.maximum(np.abs(lo_c), np.abs(hi_c)).max(axis=1)
                  + INTERP_GRADIENT * gs * (hi_c.max(axis=1) - lo_c.min(axis=1)))
    err = np.where(lin[None, :], screen, persp)
    with np.errstate(invalid="ignore"):
        lo, hi = lo - err, hi + err
    flat = outs.flat
    if flat.any():
        lo[:, flat], hi[:, flat] = lo_c[:, 0, flat], hi_c[:, 0, flat]
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    lo[bad], hi[bad] = -np.inf, np.inf
    return lo, hi


def _screen(w, col, x, y, box, size):
    """A screen-linear window quantity (z, 1/w) over the sampling freedom: (n,) bounds."""
    v = w[:, :, col]
    lo = np.full(len(x), np.inf)
    hi = np.full(len(x), -np.inf)
    for sx in box[:2]:
        for sy in box[2:]:
            lam, g = _barycentrics(w, x + 0.5 + sx, y + 0.5 + sy)
            s = (lam * v).sum(axis=1)
            lo, hi = np.fmin(lo, s), np.fmax(hi, s)
    # a zero-area triangle (g inf, ``_barycentrics``) has no plane: any value
    area = np.isfinite(g)
    err = np.zeros(len(x))
    err[area] = (INTERP_VALUE * np.abs(v[area]).max(axis=1)
                 + INTERP_GRADIENT * g[area] * size * (v[area].max(axis=1) - v[area].min(axis=1)))
    return np.where(area, lo - err, -np.inf), np.where(area, hi + err, np.inf)


class FragmentStage:
    """The fragment shader of one draw over intervals, with its uniforms and samplers set."""

    def __init__(self, program, draw, prep, slots):
        self.program = program
        st = program.fs
        values = uniform_values(prep, draw, slots)
        self.uniforms = st.uniforms(values)
        self.samplers = st.samplers(values, slots)

    def run(self, outs: IntervalOutputs, window, vals, front, ambiguous, tri, x, y, snap, size):
        """-> colour lo, hi (n, 4) RGBA in [0, 1] (float64; alpha the shader's, 1 where it writes
        none), flags dict of (n,) bool (compared, texel, undefined), killed may, must (n,) bool,
        value (n, 4) the intervals' midpoints."""
        n = len(tri)
        c_lo, c_hi = np.zeros((n, 4)), np.zeros((n, 4))
        flags = {k: np.zeros(n, bool) for k in FLAGS}
        k_may, k_must = np.zeros(n, bool), np.zeros(n, bool)
        for a in range(0, n, LANES):
            s = slice(a, min(n, a + LANES))
            r = self._refined(outs, window, vals, front, ambiguous[s], tri[s], x[s], y[s], snap, size)
            c_lo[s], c_hi[s], f, k_may[s], k_must[s] = r
            for key in flags:
                flags[key][s] = f[key]
        value = ((c_lo + c_hi) / 2).astype(F32)
        return c_lo, c_hi, flags, k_may, k_must, value

    def _refined(self, outs, window, vals, front, ambiguous, tri, x, y, snap, size):
        """The fragments over the whole sampling box, then the wide ones again over 2x2 and 4x4
        sub-boxes: a box's interval run suffers the dependency problem (a highlight's
        pow(dot(h, m) / |h|, shininess) of independent boxes h and m) in proportion to its size,
        and the sub-boxes cover the box, so the hull of their results bounds it too."""
        clo, chi, flags, k_may, k_must = self._chunk(outs, window, vals, front, ambiguous, tri, x, y,
                                                     (-snap, snap, -snap, snap), size)
        for k in REFINE_SPLITS:
            idx = np.flatnonzero((chi - clo).max(axis=1) > REFINE_WIDTH)
            if not len(idx):
                break
            edges = np.linspace(-snap, snap, k + 1)
            lo = np.full((len(idx), 4), np.inf)
            hi = np.full((len(idx), 4), -np.inf)
            f_any = {key: np.zeros(len(idx), bool) for key in flags}
            may, must = np.zeros(len(idx), bool), np.ones(len(idx), bool)
            for i in range(k):
                for j in range(k):
                    box = (edges[i], edges[i + 1], edges[j], edges[j + 1])
                    a, b, f, m1, m2 = self._chunk(outs, window, vals, front, ambiguous[idx], tri[idx], x[idx],
                                                  y[idx], box, size)
                    lo, hi = np.minimum(lo, a), np.maximum(hi, b)
                    for key in f_any:
                        f_any[key] |= f[key]
                    may |= m1
                    must &= m2
            # both are bounds: keep their intersection
            clo[idx] = np.maximum(clo[idx], lo)
            chi[idx] = np.minimum(chi[idx], hi)
            for key in flags:
                flags[key][idx] &= f_any[key]
            k_may[idx] &= may
            k_must[idx] |= must
        return clo, chi, flags, k_may, k_must

    def _chunk(self, outs, window, vals, front, ambiguous, tri, x, y, box, size):
        program, st = self.program, self.program.fs
        n = len(tri)
        w = window[tri].astype(np.float64)
        fx, fy = x.astype(np.float64), y.astype(np.float64)
        lo, hi = _interpolate(outs, w, vals[tri], fx, fy, box, size)
        inputs = {}
        for name, vid, _, comps, _ in program.varyings:
            cols = outs.columns[name]
            if name in program.int_varyings:
                v = lo[:, cols].T.astype(np.int64).astype(program.int_varyings[name])
            else:
                v = ivm.iv(lo[:, cols].T, hi[:, cols].T)
            inputs[vid] = v if comps else np.ascontiguousarray(v[0])
        for vid, (ptype, storage) in st.module.variables.items():
            if storage != "Input":
                continue
            b = st.module.builtin(vid)
            if b is None and vid not in inputs:
                t = st.module.types[st.type_of(vid)]
                inputs[vid] = np.zeros((t.n, 1) if t.kind == "vector" else 1, F32)
            elif b == "FrontFacing":
                inputs[vid] = np.where(ambiguous, ivm.MAYBE, ivm.code(front[tri])).astype(np.uint8)
            elif b == "FragCoord":
                zl, zh = _screen(w, 2, fx, fy, box, size)
                wl, wh = _screen(w, 3, fx, fy, box, size)
                inputs[vid] = np.stack([ivm.iv(fx + 0.5), ivm.iv(fy + 0.5), ivm.iv(zl, zh), ivm.iv(wl, wh)])
            elif b is not None:
                raise ShaderError(f"{st.lines.where(st.module.line_of.get(vid))}: the built-in input "
                                  f"gl_{b} is not supported by the conformance model of the shaders")
        res, m = ivm.run_stage(st, inputs, self.uniforms, self.samplers, n)
        c = res[program.frag_out]
        comps = c.shape[0] if c.ndim == 2 else 1
        c = np.broadcast_to(c.reshape(comps, -1), (comps, n))
        clo, chi = ivm.lo_hi(c[:4])
        if comps < 4:
            # a missing colour component is 0 and a missing alpha 1 (what the GL path writes:
            # ``ProgramModel.fragment`` pads the same way)
            pad = np.zeros((4 - comps, n))
            pad[-1] = 1.0
            clo, chi = np.concatenate([clo, pad]), np.concatenate([chi, pad])
        # an input the vertex stage left unbounded (an undefined result there, a NaN that
        # interpolates as NaN) is undefined here too
        unbounded_in = ~(np.isfinite(lo) & np.isfinite(hi)).all(axis=1)
        u = m.undefined
        undef_normalize = u[ivm.ZERO_NORMALIZE]
        undef_index = u[ivm.BAD_INDEX]
        # an undefined result (NaN may go on as NaN past any clamp or comparison) leaves the
        # fragment's colour undefined: any value
        undefined = (~(np.isfinite(clo) & np.isfinite(chi)).all(axis=0) | u[ivm.NAN] | undef_normalize
                     | undef_index | unbounded_in)
        # the fixed-point conversion clamps to [0, 1] (NaN: undefined, any value). The undefined
        # flags are per fragment, not per channel; an alpha that is one exact value (the stock
        # shaders' literal 1.0) depends on nothing undefined, since any undefined operand would
        # have widened it, so it keeps that value (otherwise every "may be either" edge pixel
        # whose extrapolated normal may be 0 would allow any alpha)
        wide = np.broadcast_to(undefined[None], clo.shape).copy()
        wide[3] &= ~((clo[3] == chi[3]) & np.isfinite(clo[3]))
        clo = np.where(wide, 0.0, np.clip(clo, 0, 1))
        chi = np.where(wide, 1.0, np.clip(chi, 0, 1))
        flags = {"compared": m.compared, "texel": m.texel, "undefined": undefined,
                 "undef_normalize": undef_normalize, "undef_index": undef_index}
        killed = ivm.Lanes.of(m.killed)
        return clo.T, chi.T, flags, killed.may.copy(), killed.must.copy()
