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
# Candidate pixels tested per batch: bounds memory (~100 bytes per candidate).
CANDIDATES_PER_BATCH = 1 << 22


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


def setup(window: np.ndarray, width: int, height: int, cull: str = "none") -> TriangleSetup:
    """(T, 3, 4) window-space corners -> oriented, culled triangles with edge functions."""
    window = window.astype(F32, copy=False)
    T = len(window)
    finite = np.isfinite(window[..., :3]).all(axis=(1, 2))
    # Coordinates beyond what the 32-bit fixed-point set-up can hold are dropped, as
    # the driver's guard band would clip them; clip.py keeps real scenes inside it.
    with np.errstate(invalid="ignore"):
        finite &= (np.abs(window[..., :2]) < 2 ** 22).all(axis=(1, 2))
    xy = np.zeros((T, 3, 2), np.int64)
    xy[finite] = snap(window[finite, :, :2])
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
    corners = np.tile(np.arange(3), (len(idx), 1))
    # Clockwise in the driver's sense (front-facing here): swap corners 1 and 2, as the
    # driver does under the first-vertex provoking convention, so corner 0 stays first.
    swap = front[idx]
    corners[swap] = [0, 2, 1]
    rows = idx[:, None]
    xs, ys = x[rows, corners], y[rows, corners]
    win = window[rows, corners]
    nxt = [1, 2, 0]
    dcdx = ys - ys[:, nxt]
    dcdy = xs - xs[:, nxt]
    c = dcdx * xs - dcdy * ys
    rule_dir = (dcdy < 0) if BOTTOM_EDGE_RULE else (dcdy > 0)
    c = c + ((dcdx < 0) | ((dcdx == 0) & rule_dir))
    adj = 1 if BOTTOM_EDGE_RULE else 0
    bbox = np.stack([xs.min(1) >> SUBPIXEL_BITS, (ys.min(1) + adj) >> SUBPIXEL_BITS,
                     (xs.max(1) - 1) >> SUBPIXEL_BITS, (ys.max(1) - 1 + adj) >> SUBPIXEL_BITS], axis=1)
    bbox[:, 0] = np.maximum(bbox[:, 0], 0)
    bbox[:, 1] = np.maximum(bbox[:, 1], 0)
    bbox[:, 2] = np.minimum(bbox[:, 2], width - 1)
    bbox[:, 3] = np.minimum(bbox[:, 3], height - 1)
    return TriangleSetup(idx, corners, win, front[idx], c, dcdx << SUBPIXEL_BITS,
                         dcdy << SUBPIXEL_BITS, bbox)


def _batches(counts: np.ndarray, limit: int):
    """Split triangle indices into consecutive runs whose candidate counts sum to ~limit."""
    ends = np.cumsum(counts)
    start = 0
    n = len(counts)
    while start < n:
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + limit, side="right"))
        stop = max(stop, start + 1)
        yield start, min(stop, n)
        start = stop


def coverage(tris: TriangleSetup) -> Fragments:
    """Every pixel centre strictly inside (or on an inclusive edge of) each triangle."""
    bw = tris.bbox[:, 2] - tris.bbox[:, 0] + 1
    bh = tris.bbox[:, 3] - tris.bbox[:, 1] + 1
    counts = np.where((bw > 0) & (bh > 0), bw * bh, 0)
    out_t, out_x, out_y = [], [], []
    for a, b in _batches(counts, CANDIDATES_PER_BATCH):
        cnt = counts[a:b]
        total = int(cnt.sum())
        if total == 0:
            continue
        t = np.repeat(np.arange(a, b), cnt)
        local = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = bw[t]
        px = tris.bbox[t, 0] + local % w
        py = tris.bbox[t, 1] + local // w
        inside = np.ones(total, bool)
        for e in range(3):
            inside &= (tris.c[t, e] - tris.dcdx[t, e] * px + tris.dcdy[t, e] * py) > 0
        out_t.append(t[inside])
        out_x.append(px[inside])
        out_y.append(py[inside])
    if not out_t:
        z = np.zeros(0, np.int64)
        return Fragments(z, z, z)
    return Fragments(np.concatenate(out_t), np.concatenate(out_x), np.concatenate(out_y))
