"""Rasterization: triangle set-up and coverage, with the driver's integer rules.

What makes it match llvmpipe pixel for pixel:
* window x, y are shifted by the half-pixel centre offset and snapped to 1/256 pixel
  (8 sub-pixel bits), rounding half to even, in float32: ``rint((x - 0.5) * 256)``;
* the signed area is computed from the snapped coordinates; zero-area triangles are
  dropped, culling uses its sign, and clockwise (in the driver's sense) triangles have
  two corners swapped so every triangle is rasterized with the same orientation;
* edge functions are exact int64; a pixel is inside when all three are > 0, with one
  added to the constant of edges the fill rule makes inclusive, so a pixel on an edge
  shared by two triangles belongs to exactly one of them;
* the bounding box is computed the same way, which also excludes pixels that lie
  exactly on a right or top vertex.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

F32 = np.float32
SUBPIXEL_BITS = 8
FIXED_ONE = 1 << SUBPIXEL_BITS
# The driver's fill convention for a framebuffer object: its "top-left" rule applied in
# window coordinates with y up (a horizontal edge is inclusive when it is the triangle's
# bottom edge on screen). Measured: tests/test_rasterize.py draws thousands of triangles
# with shared edges and vertices on pixel centres; the other convention misses ~100 pixels.
BOTTOM_EDGE_RULE = False
# Candidate pixels tested per block: bounds memory (about 40 bytes per candidate).
CANDIDATES_PER_BATCH = 1 << 21


@dataclass(frozen=True)
class TriangleSetup:
    """Triangles ready to rasterize (T rows, after dropping zero-area and culled ones).

    source:     (T,) int64 index of each triangle in the input array
    corners:    (T, 3) int64 input corner (0, 1, 2) found at each set-up position; the
                driver swaps two corners of clockwise triangles
    window:     (T, 3, 4) float32 [x, y, z, 1/w] per corner, in set-up order
    front:      (T,) bool, counter-clockwise in the window (y up): gl_FrontFacing
    c, dcdx, dcdy: (T, 3) int64 edge-function constants and per-pixel steps
    bbox:       (T, 4) int64 inclusive pixel bounds x0, y0, x1, y1, clipped to the image
    """

    source: np.ndarray
    corners: np.ndarray
    window: np.ndarray
    front: np.ndarray
    c: np.ndarray
    dcdx: np.ndarray
    dcdy: np.ndarray
    bbox: np.ndarray

    def __len__(self):
        return len(self.source)


@dataclass(frozen=True)
class Fragments:
    """Covered pixels, one row per (triangle, pixel) pair.

    tri: (n,) int64 index into the ``TriangleSetup`` rows
    x, y: (n,) int64 pixel column and row in window coordinates (row 0 = bottom)
    """

    tri: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def __len__(self):
        return len(self.tri)


def snap(xy_window: np.ndarray) -> np.ndarray:
    """Window x, y (float32) -> fixed point with 8 sub-pixel bits, centre offset removed."""
    v = (xy_window.astype(F32) - F32(0.5)) * F32(FIXED_ONE)
    return np.rint(v).astype(np.int64)


def vertex_fixed(window: np.ndarray):
    """Snapped x, y (..., 2) int64 and a usable flag (...) for window positions (..., 4):
    finite, and within what the 32-bit fixed-point set-up holds (clipping keeps real
    scenes far inside it)."""
    with np.errstate(invalid="ignore", over="ignore"):
        ok = (np.isfinite(window[..., 2]) & (np.abs(window[..., 0]) < 2 ** 22)
              & (np.abs(window[..., 1]) < 2 ** 22))
        xy = snap(window[..., :2])
    xy[~ok] = 0
    return xy, ok


def setup(window: np.ndarray, width: int, height: int, cull: str = "none", fixed=None) -> TriangleSetup:
    """(T, 3, 4) window-space corners -> oriented, culled triangles with edge functions.

    fixed: optional (xy (T, 3, 2) int64, ok (T, 3) bool) from ``vertex_fixed``, when the
    caller snapped shared vertices once; ``window`` may then be a function of the kept
    triangles' indices, so culled triangles are never gathered.
    """
    if fixed is None:
        window = window.astype(F32, copy=False)
        fixed = vertex_fixed(window)
    xy, ok = fixed
    finite = ok[:, 0] & ok[:, 1] & ok[:, 2]
    return _setup(window, xy, finite, width, height, cull)


def _setup(window, xy, finite, width, height, cull) -> TriangleSetup:
    x, y = xy[..., 0], xy[..., 1]
    dx01, dy01 = x[:, 0] - x[:, 1], y[:, 0] - y[:, 1]
    dx20, dy20 = x[:, 2] - x[:, 0], y[:, 2] - y[:, 0]
    area = dx01 * dy20 - dx20 * dy01
    # With y up, a counter-clockwise (front-facing) triangle has negative driver area.
    front = area < 0
    keep = finite & (area != 0)
    if cull == "back":
        keep &= front
    elif cull == "front":
        keep &= ~front
    idx = np.nonzero(keep)[0]
    # Clockwise in the driver's sense (front-facing here): swap corners 1 and 2, as the
    # driver does under the first-vertex provoking convention, so corner 0 stays first.
    swap = front[idx]
    corners = np.empty((len(idx), 3), np.int64)
    corners[:, 0] = 0
    corners[:, 1] = np.where(swap, 2, 1)
    corners[:, 2] = np.where(swap, 1, 2)
    sw = swap[:, None]
    xk, yk = x[idx], y[idx]
    wk = window(idx) if callable(window) else window[idx]
    xs = np.where(sw, xk[:, [0, 2, 1]], xk)
    ys = np.where(sw, yk[:, [0, 2, 1]], yk)
    win = np.where(sw[:, :, None], wk[:, [0, 2, 1]], wk)
    nxt = [1, 2, 0]
    dcdx = ys - ys[:, nxt]
    dcdy = xs - xs[:, nxt]
    c = dcdx * xs - dcdy * ys
    rule_dir = (dcdy < 0) if BOTTOM_EDGE_RULE else (dcdy > 0)
    c = c + ((dcdx < 0) | ((dcdx == 0) & rule_dir))
    adj = 1 if BOTTOM_EDGE_RULE else 0
    def lo(a):
        return np.minimum(np.minimum(a[:, 0], a[:, 1]), a[:, 2])

    def hi(a):
        return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])
    bbox = np.stack([lo(xs) >> SUBPIXEL_BITS, (lo(ys) + adj) >> SUBPIXEL_BITS,
                     (hi(xs) - 1) >> SUBPIXEL_BITS, (hi(ys) - 1 + adj) >> SUBPIXEL_BITS], axis=1)
    bbox[:, 0] = np.maximum(bbox[:, 0], 0)
    bbox[:, 1] = np.maximum(bbox[:, 1], 0)
    bbox[:, 2] = np.minimum(bbox[:, 2], width - 1)
    bbox[:, 3] = np.minimum(bbox[:, 3], height - 1)
    return TriangleSetup(idx, corners, win, front[idx], c, dcdx << SUBPIXEL_BITS,
                         dcdy << SUBPIXEL_BITS, bbox)


def _bucket(n: np.ndarray) -> np.ndarray:
    """ceil(log2(n)) for n >= 1: the power-of-two bucket a bounding-box side falls in."""
    return np.ceil(np.log2(np.maximum(n, 1))).astype(np.int64)


def coverage(tris: TriangleSetup) -> Fragments:
    """Every pixel centre strictly inside (or on an inclusive edge of) each triangle.

    Triangles are grouped by the power-of-two size of their bounding box; a group is
    tested as a dense (triangles, rows, columns) block by broadcasting the edge
    functions, E = E0 - dcdx·x + dcdy·y, with no per-candidate gathers. Padding a box
    to the bucket size costs at most 4x the candidates; ``CANDIDATES_PER_BATCH`` bounds
    the memory of one block.
    """
    x0, y0 = tris.bbox[:, 0], tris.bbox[:, 1]
    bw = tris.bbox[:, 2] - x0 + 1
    bh = tris.bbox[:, 3] - y0 + 1
    live = np.nonzero((bw > 0) & (bh > 0))[0]
    if len(live) == 0:
        z = np.zeros(0, np.int64)
        return Fragments(z, z, z)
    # edge functions at each box's lower-left pixel
    e0 = tris.c - tris.dcdx * x0[:, None] + tris.dcdy * y0[:, None]
    key = _bucket(bw[live]) * 64 + _bucket(bh[live])
    order = live[np.argsort(key, kind="stable")]
    key = np.sort(key, kind="stable")
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    out_t, out_x, out_y = [], [], []
    for a, b in zip(starts, ends):
        kw, kh = divmod(int(key[a]), 64)
        cw, ch = 1 << kw, 1 << kh
        step = max(1, CANDIDATES_PER_BATCH // (cw * ch))
        lx = np.arange(cw, dtype=np.int64)[None, None, :]
        ly = np.arange(ch, dtype=np.int64)[None, :, None]
        for c0 in range(a, b, step):
            g = order[c0:min(b, c0 + step)]
            e0g, dxg, dyg = e0[g], tris.dcdx[g], tris.dcdy[g]
            inside = (lx < bw[g][:, None, None]) & (ly < bh[g][:, None, None])
            for e in range(3):
                # E0 - dcdx*x + dcdy*y: a row term and a column term, one full-size sum
                inside &= (e0g[:, e, None, None] - dxg[:, e, None, None] * lx) + dyg[:, e, None, None] * ly > 0
            ti, yy, xx = np.nonzero(inside)
            out_t.append(g[ti])
            out_x.append(x0[g][ti] + xx)
            out_y.append(y0[g][ti] + yy)
    return Fragments(np.concatenate(out_t), np.concatenate(out_x), np.concatenate(out_y))
