"""Clipping in homogeneous coordinates, after the projection and before the division.

Done the way Mesa's draw module does it for llvmpipe, so the new vertices are the same
bit for bit:
* six planes, in this order: x <= w, x >= -w, y <= w, y >= -w, z >= -w (near),
  z <= w (far); a triangle is clipped only against the planes at least one of its
  original corners is outside of (distance < 0), and dropped when all corners are
  outside one plane;
* Sutherland-Hodgman per plane: each vertex is kept if its distance is >= 0, and an
  edge with one end inside and one outside gets a new vertex, interpolated from the
  end nearer the plane, ``new = A + t·(B - A)`` with ``t = d_A / (d_A - d_B)``;
* every attribute of the new vertex uses the same t — the lecture's example: a vertex
  40% of the way from V0 to V1 gets 60% of V0's colour and 40% of V1's;
* screen-linear (``noperspective``) attributes arrive here as a·w beside w (see
  ``reference.shade``), so they are clipped like every other: the GL specification's
  "t adjusted to vary linearly in screen space" without a t measured on the screen.
  Mesa's clipper measures that t as a difference of NDC x (or y) of the edge's ends
  (draw_pipe_clip.c, interp(), ``t_nopersp``): 0/0 = NaN for an edge lying on a plane
  clipped earlier, where both ends have NDC x = ±1 but different clip x, and the new
  vertex and its triangles get NaN. The GL path never declares noperspective for that
  reason (shaders/vertex_lit.vert);
* the clipped polygon is emitted as a fan (v0, v[i-1], v[i]), so its first vertex
  stays first (flat shading copies the provoking vertex's values to all corners first).
"""
from __future__ import annotations

import contextlib
import contextvars
from dataclasses import dataclass

import numpy as np

F32 = np.float32
# (sign of x, y, z) per plane; distance = sign·coord + w
PLANES = ((0, -1), (0, +1), (1, -1), (1, +1), (2, +1), (2, -1))
PLANE_NAMES = ("right", "left", "top", "bottom", "near", "far")


@dataclass(frozen=True)
class Clipped:
    """Triangles after clipping (T' rows).

    pos_clip: (T', 3, 4) float32 clip-space corners
    values:   (T', 3, K) float32 per-corner attributes
    source:   (T',) int64 index of the input triangle each one came from
    made:     (T', 3) bool, corners created by clipping (the driver computes their window
              position with a separate multiply and add; original corners use a fused one)
    unchanged: True when no triangle needed clipping (the output is the input)
    """

    pos_clip: np.ndarray
    values: np.ndarray
    source: np.ndarray
    made: np.ndarray
    unchanged: bool = False


def lerp_vertex(out: np.ndarray, inside: np.ndarray, t) -> np.ndarray:
    """``out + t·(inside - out)`` in float32: the point a fraction t from ``out`` to ``inside``."""
    t = np.asarray(t, F32)
    with np.errstate(invalid="ignore", over="ignore"):   # NaN stays NaN, as in the driver
        return (out + t[..., None] * (inside - out)).astype(F32)


def plane_distance(pos: np.ndarray, plane: int) -> np.ndarray:
    axis, sign = PLANES[plane]
    return (F32(sign) * pos[..., axis] + pos[..., 3]).astype(F32)


def _clip_plane(poly: np.ndarray, count: np.ndarray, plane: int, mesa=None, user=()):
    """One Sutherland-Hodgman pass over padded polygons (P, V, D) with ``count`` corners.

    For the edge from ``prev`` to ``cur``: ``prev`` is kept when its distance is >= 0; a
    new vertex is made when exactly one of the two is inside. It is interpolated from
    whichever end is nearer the plane (A) towards the other (B), t = d_A / (d_A - d_B),
    which keeps t small and the new vertex accurate. Planes 6.. are user clip planes: their
    distance is the value column ``user[plane - 6]`` (gl_ClipDistance[i], interpolated at
    new vertices like every value, as Mesa's draw_pipe_clip.c does).
    """
    P, V, D = poly.shape
    idx = np.arange(V)
    valid = idx[None, :] < count[:, None]
    nxt = np.where(idx[None, :] + 1 < count[:, None], idx[None, :] + 1, 0)
    dist = plane_distance(poly[..., :4], plane) if plane < 6 else poly[..., 5 + user[plane - 6]]
    d0 = np.where(valid, dist, 0).astype(F32)   # prev
    d1 = np.take_along_axis(d0, nxt, axis=1)                                   # cur
    v1 = np.take_along_axis(poly, nxt[..., None], axis=1)
    prev_in = d0 >= 0
    crosses = valid & np.where(prev_in, d1 < 0, ~(d1 < 0))
    going_out = d1 < 0
    a_is_cur = np.where(going_out, -d1 < d0, ~(-d0 < d1))
    A = np.where(a_is_cur[..., None], v1, poly)
    B = np.where(a_is_cur[..., None], poly, v1)
    dA = np.where(a_is_cur, d1, d0)
    dB = np.where(a_is_cur, d0, d1)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(crosses, dA / (dA - dB), 0).astype(F32)
    inter = lerp_vertex(A, B, t)
    if mesa is not None:
        inter = _mesa_noperspective(A, B, inter, t, *mesa)
    inter[..., 4] = 1.0                                  # column 4 marks corners made here
    slots = np.stack([valid & prev_in, crosses], axis=2).reshape(P, 2 * V)
    verts = np.stack([poly, inter], axis=2).reshape(P, 2 * V, D)
    new_count = slots.sum(axis=1)
    order = np.argsort(~slots, axis=1, kind="stable")[:, :V + 1]
    return np.take_along_axis(verts, order[..., None], axis=1), new_count


def clip_codes(pos_clip: np.ndarray) -> np.ndarray:
    """The driver's clip mask per vertex: (..., 4) clip coordinates -> (...) uint8 with
    bit p set where the distance to plane p is < 0 (w - x < 0 is exactly x > w in floats).
    NaN compares false everywhere, so a non-finite vertex needs ``np.isfinite`` too."""
    x, y, z, w = pos_clip[..., 0], pos_clip[..., 1], pos_clip[..., 2], pos_clip[..., 3]
    with np.errstate(invalid="ignore"):
        return ((x > w).view(np.uint8) | ((-x > w).view(np.uint8) << 1) | ((y > w).view(np.uint8) << 2)
                | ((-y > w).view(np.uint8) << 3) | ((-z > w).view(np.uint8) << 4)
                | ((z > w).view(np.uint8) << 5))


# Set (``driver_noperspective()``) only to compute what a driver defect makes: noperspective
# values of the clipper's new vertices as Mesa's draw module computes them, not as the
# specification says (``DRIVER_DEFECTS`` in reference/conformance.py).
_MESA_NOPERSPECTIVE = contextvars.ContextVar("glpipe_mesa_noperspective", default=False)


@contextlib.contextmanager
def driver_noperspective():
    """Within it, ``clip_triangles(..., noperspective=...)`` gives the new vertices'
    noperspective values Mesa's weight: draw_pipe_clip.c interp()'s ``t_nopersp``, the
    fraction of the edge in NDC x (or y when the ends' clip x are equal), which is 0/0 = NaN
    on an edge lying along a plane clipped earlier (both ends at NDC x = ±1, clip x unequal)."""
    token = _MESA_NOPERSPECTIVE.set(True)
    try:
        yield
    finally:
        _MESA_NOPERSPECTIVE.reset(token)


def _mesa_noperspective(A, B, inter, t, linear, w_col):
    """Mesa's noperspective values at new vertices ``inter`` (from A towards B, weight t):
    a = a_A + t_nopersp·(a_B - a_A) for the value a·w columns ``linear`` beside w in w_col."""
    pA, pB, pD = A[..., :4], B[..., :4], inter[..., :4]
    k = np.where(pA[..., 0] != pB[..., 0], 0, np.where(pA[..., 1] != pB[..., 1], 1, -1))
    kk = np.maximum(k, 0)[..., None]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        def ndc(p):
            return (np.take_along_axis(p, kk, axis=-1)[..., 0] / p[..., 3]).astype(F32)
        cA, cB, cD = ndc(pA), ndc(pB), ndc(pD)
        t_np = np.where(k >= 0, ((cD - cA) / (cB - cA)).astype(F32), t).astype(F32)
        cols = 5 + np.flatnonzero(linear)
        w = 5 + w_col
        aA = (A[..., cols] / A[..., w:w + 1]).astype(F32)
        aB = (B[..., cols] / B[..., w:w + 1]).astype(F32)
        a = (aA + t_np[..., None] * (aB - aA)).astype(F32)
        inter[..., cols] = (a * inter[..., w:w + 1]).astype(F32)
    return inter


def clip_triangles(pos_clip: np.ndarray, values: np.ndarray, noperspective=None, user=()) -> Clipped:
    """(T, 3, 4) clip-space corners and (T, 3, K) attributes -> clipped triangles.

    noperspective: (linear (K,) bool, w column): the columns a GLSL ``noperspective`` varying
    sends as a·w beside its clip w; used only within ``driver_noperspective()``.
    user: value columns holding enabled user clip distances (gl_ClipDistance[i]), clipped
    against after the six view-volume planes, in order; a negative distance is outside."""
    pos_clip = pos_clip.astype(F32, copy=False)
    mesa = noperspective if noperspective is not None and _MESA_NOPERSPECTIVE.get() else None
    K = values.shape[2]
    code = clip_codes(pos_clip)
    user = tuple(user)
    if user:
        code = code.astype(np.uint32)
        for i, col in enumerate(user):
            with np.errstate(invalid="ignore"):
                code |= (values[..., col] < 0).astype(np.uint32) << np.uint32(6 + i)
    any_out = code[:, 0] | code[:, 1] | code[:, 2]      # planes the triangle must be clipped against
    rejected = (code[:, 0] & code[:, 1] & code[:, 2]) != 0
    n_planes = 6 + len(user)
    mask = ((any_out[:, None] >> np.arange(n_planes, dtype=any_out.dtype)) & 1).astype(bool)
    finite = np.isfinite(pos_clip).all(axis=(1, 2))   # the driver discards NaN/inf distances
    needs = any_out != 0
    if not needs.any() and finite.all():
        return Clipped(pos_clip, values.astype(F32, copy=False), np.arange(len(pos_clip)),
                       np.zeros(pos_clip.shape[:2], bool), unchanged=True)
    simple = ~needs & finite
    hard = np.nonzero(needs & ~rejected & finite)[0]
    pos_out, val_out, src_out = [pos_clip[simple]], [values[simple]], [np.nonzero(simple)[0]]
    made_out = [np.zeros((int(simple.sum()), 3), bool)]
    if len(hard):
        flag = np.zeros((len(hard), 3, 1), F32)
        poly = np.concatenate([pos_clip[hard], flag, values[hard]], axis=2).astype(F32)
        count = np.full(len(hard), 3)
        for plane in range(n_planes):
            sel = np.nonzero(mask[hard, plane] & (count >= 3))[0]
            grown = np.concatenate([poly, np.zeros_like(poly[:, :1])], axis=1)
            if len(sel):
                p, c = _clip_plane(poly[sel], count[sel], plane, mesa, user)
                grown[sel] = p
                count[sel] = c
            poly = grown
        for k in range(1, poly.shape[1] - 1):   # fan (v0, v[k], v[k+1])
            ok = count >= k + 2
            if not ok.any():
                continue
            tri = np.stack([poly[ok, 0], poly[ok, k], poly[ok, k + 1]], axis=1)
            pos_out.append(tri[..., :4])
            made_out.append(tri[..., 4] != 0)
            val_out.append(tri[..., 5:])
            src_out.append(hard[ok])
    source = np.concatenate(src_out).astype(np.int64)
    # keep the driver's emission order: triangles of one input triangle stay together, in order
    order = np.argsort(source, kind="stable") if len(hard) else slice(None)
    return Clipped(np.concatenate(pos_out).astype(F32).reshape(-1, 3, 4)[order],
                   np.concatenate(val_out).astype(F32).reshape(len(source), 3, K)[order], source[order],
                   np.concatenate(made_out).reshape(-1, 3)[order])
