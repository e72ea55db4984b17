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
  exactly on a right or top vertex (the draw path first drops the triangles whose
  corners' extent holds no pixel centre and tightens the box's low sides to the first
  centres within it: the same pixels, ``setup(covering=True)``);
* with culling on, a triangle in a batch of the draw that needed clipping is culled
  twice: first by the float sign of its window-space area (``float_area``), then by the
  snapped one above (``draw_pipeline_faces`` says which triangles).
"""
from __future__ import annotations

import contextvars
import dataclasses
from dataclasses import dataclass

import numpy as np

from . import parallel
from .clip import clip_codes

F32 = np.float32
SUBPIXEL_BITS = 8
FIXED_ONE = 1 << SUBPIXEL_BITS
# The driver's fill convention for a framebuffer object: its "top-left" rule applied in
# window coordinates with y up (a horizontal edge is inclusive when it is the triangle's
# bottom edge on screen). Measured: tests/test_rasterize.py draws thousands of triangles
# with shared edges and vertices on pixel centres; the other convention misses ~100 pixels.
BOTTOM_EDGE_RULE = False

# The driver's draw module cuts a draw into batches and sends a batch through its
# pipeline stages (clip, then cull) when any vertex of the batch is outside the view
# volume, and straight to the rasterizer's set-up otherwise (Mesa,
# draw_pt_fetch_shade_pipeline_llvm.c, llvm_pipeline_generic: ``if (clipped) opt |=
# PT_PIPELINE``). A batch is a vsplit segment (draw_pt_vsplit.c, draw_split_tmp.h):
# 1024 indices for an indexed draw (the GL path's meshes), 4096 vertices for an array
# draw, trimmed to whole triangles. Measured: the boundary falls exactly there
# (tests/test_pipeline.py::test_float_culling_reaches_one_batch_of_an_indexed_draw,
# tests/test_rasterize.py::test_float_cull_reaches_exactly_one_batch).
BATCH_TRIANGLES_INDEXED = 1023 // 3
BATCH_TRIANGLES_ARRAYS = 4095 // 3


@dataclass(frozen=True)
class TriangleSetup:
    """Triangles ready to rasterize (T rows, after dropping zero-area and culled ones).

    source:     (T,) int64 index of each triangle in the input array
    corners:    (T, 3) int64 input corner (0, 1, 2) found at each set-up position; the
                driver swaps two corners of clockwise triangles
    corner_vertex: (T, 3) int64 row of the window-position array (``setup``'s input,
                flattened to (V, 4)) of each set-up corner
    window:     (T, 3, 4) float32 [x, y, z, 1/w] per corner, in set-up order
    front:      (T,) bool, counter-clockwise in the window (y up): gl_FrontFacing
    c, dcdx, dcdy: (T, 3) int64 edge-function constants and per-pixel steps
    bbox:       (T, 4) int64 inclusive pixel bounds x0, y0, x1, y1, clipped to the image
    The (T, 3) and (T, 4) arrays are column-major (each column contiguous).
    """

    source: np.ndarray
    corners: np.ndarray
    corner_vertex: np.ndarray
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


def draw_pipeline_faces(face_outside: np.ndarray, batch: int = BATCH_TRIANGLES_INDEXED) -> np.ndarray:
    """(T,) bool per face of one draw, in draw order: a corner is outside the view volume
    (``driver_outside``) -> (T,) bool: the face is in a batch the draw module runs
    through its pipeline, where culling also goes by the float area."""
    face_outside = np.asarray(face_outside, bool)
    T = len(face_outside)
    if T == 0 or not face_outside.any():
        return np.zeros(T, bool)
    per_batch = np.logical_or.reduceat(face_outside, np.arange(0, T, batch))
    return np.repeat(per_batch, batch)[:T]


def driver_outside(pos_clip: np.ndarray, codes: np.ndarray | None = None) -> np.ndarray:
    """(..., 4) clip-space positions -> (...) bool, the driver's clip mask is non-zero:
    outside a plane, or NaN in any component. Measured: a NaN x, y, z or w sends the
    batch through the pipeline, an infinite w with finite x, y, z does not (unlike
    ``clip.clip_codes`` plus a finiteness test, which decide what clipping does).
    codes: ``clip.clip_codes(pos_clip)`` when the caller already has it."""
    codes = clip_codes(pos_clip) if codes is None else codes
    return (codes != 0) | np.isnan(pos_clip).any(axis=-1)


def float_area(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(3, T) float32 window x, y per corner, in the order the triangle was drawn ->
    (T,) float32 the draw module's determinant (Mesa, draw_pipe_cull.c, cull_tri):
    e = v0 - v2, f = v1 - v2, det = e.x·f.y - e.y·f.x, each operation rounded to
    float32 (no fused multiply-add: the function is compiled C for baseline x86-64).
    It is the snapped area's negative up to rounding: a front-facing triangle has det > 0;
    zero counts as back-facing (cull_tri's zero-area branch)."""
    x = x.astype(F32, copy=False)
    y = y.astype(F32, copy=False)
    ex, ey = x[0] - x[2], y[0] - y[2]
    fx, fy = x[1] - x[2], y[1] - y[2]
    with np.errstate(invalid="ignore", over="ignore"):
        return (ex * fy - ey * fx).astype(F32)


@dataclass(frozen=True)
class SnappedVertices:
    """Snapped window positions of distinct vertices, as ``setup`` reads them.

    x, y:   (V,) int64 fixed point (``snap``), contiguous; 0 where unusable
    ok:     (V,) bool, usable (``vertex_fixed``); all_ok: ok.all()
    cells:  (V,) int32 or int64, or None: the column and the row of the last pixel centre
            strictly left of and below the vertex, ``(x - 1) >> SUBPIXEL_BITS`` clamped to
            -1..width-1 (rows likewise), packed as (column + 1) | (row + 1) << cell_bits.
            The pixel centres within a triangle's corners' extent are the columns min + 1 ..
            max of its corners' columns (rows likewise), so it holds one only when its
            corners' columns and rows are not all equal (``covering_rows``).
    """

    x: np.ndarray
    y: np.ndarray
    ok: np.ndarray
    all_ok: bool
    cells: np.ndarray | None = None
    cell_bits: int = 0


def snap_vertices(window: np.ndarray, width: int | None = None, height: int | None = None,
                  fixed=None) -> SnappedVertices:
    """``vertex_fixed`` of (V, 4) window positions as ``SnappedVertices``; with the image size,
    their pixel cells too. fixed: ``vertex_fixed(window)`` when the caller has it."""
    if fixed is not None:
        xy, ok = fixed
        x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
        snapped = [x.astype(F32), y.astype(F32)]
    else:
        # vertex_fixed and snap, a column at a time
        with np.errstate(invalid="ignore", over="ignore"):
            ok = np.isfinite(window[:, 2])
            ok &= np.abs(window[:, 0]) < 2 ** 22
            ok &= np.abs(window[:, 1]) < 2 ** 22
            snapped = []
            for k in range(2):
                v = window[:, k].astype(F32)
                v -= F32(0.5)
                v *= F32(FIXED_ONE)
                snapped.append(np.rint(v, out=v))
            x, y = (v.astype(np.int64) for v in snapped)
    all_ok = bool(ok.all())
    if not all_ok:
        x[~ok] = 0
        y[~ok] = 0
    if width is None:
        return SnappedVertices(x, y, ok, all_ok)
    bits = 16 if max(width, height) < (1 << 15) - 1 else 32
    cells = [_cells(v, size, bits) for v, size in zip(snapped, (width, height))]
    packed = cells[0]
    packed |= cells[1] << bits
    if not all_ok:
        packed[~ok] = 0
    return SnappedVertices(x, y, ok, all_ok, packed, bits)


def _cells(v: np.ndarray, size: int, bits: int) -> np.ndarray:
    """Snapped coordinates (float32, integral) -> ``(v - 1) >> SUBPIXEL_BITS`` clamped to
    -1..size-1, plus 1, as int32 (bits 16) or int64 (bits 32)."""
    with np.errstate(invalid="ignore"):         # NaN of unusable vertices: set to 0 after
        if bits == 32:
            c = ((v.astype(np.int64) - 1) >> SUBPIXEL_BITS).astype(np.float64)
        else:
            # in float32: exact while |v| < 2^24; beyond, the cell is clamped whatever the
            # rounding (the image is under 2^15 pixels)
            c = v - F32(1)
            c *= F32(1.0 / FIXED_ONE)
            np.floor(c, out=c)
        np.clip(c, -1, size - 1, out=c)
        c += 1
        return c.astype(np.int32 if bits == 16 else np.int64)


def _snapped(window, fixed) -> SnappedVertices:
    """``fixed`` as ``SnappedVertices``: one already, ``vertex_fixed``'s (xy, ok), the old
    4-tuple (x, y, ok, all_ok), or None (made from ``window``)."""
    if isinstance(fixed, SnappedVertices):
        return fixed
    if fixed is not None and len(fixed) == 4:
        return SnappedVertices(*fixed)
    return snap_vertices(window, fixed=fixed)


def covering_rows(snapped: SnappedVertices, corner_vertex: np.ndarray) -> np.ndarray:
    """(T,) int64 the triangles of ``corner_vertex`` (T, 3) whose corners' extent holds a
    pixel centre in the image, in order: the others cover no pixel (a covered centre lies
    in the closed triangle, so within its corners' x and y ranges, and inside the box).
    With ``BOTTOM_EDGE_RULE`` only the columns are tested (its box reaches a row of
    centres on its top corner)."""
    cells = snapped.cells
    a = np.take(cells, corner_vertex[:, 0])
    d = np.take(cells, corner_vertex[:, 1])
    d ^= a
    a ^= np.take(cells, corner_vertex[:, 2])
    d |= a                                        # bits where a corner's cell differs from the first's
    mask = (1 << snapped.cell_bits) - 1
    keep = (d & mask) != 0
    if not BOTTOM_EDGE_RULE:
        keep &= d > mask
    return np.flatnonzero(keep)


# ``setup(covering=True)`` tests the first COVERING_SAMPLE triangles, and drops the ones
# holding no pixel centre only when fewer than COVERING_KEEP of those hold one.
COVERING_SAMPLE = 1024
COVERING_KEEP = 0.8


# (y0, y1): the window rows y0 <= y < y1 that ``setup`` keeps, in the process drawing one
# band of a frame (``reference.processes``); None (the default) keeps every row.
ROW_BAND: contextvars.ContextVar = contextvars.ContextVar("glpipe_reference_row_band", default=None)


def setup(window: np.ndarray, width: int, height: int, cull: str = "none",
          corner_vertex: np.ndarray | None = None, fixed=None,
          float_cull: np.ndarray | None = None, covering: bool = False) -> TriangleSetup:
    """Window-space triangles -> oriented, culled triangles with edge functions.

    window: (T, 3, 4) float32 [x, y, z, 1/w] per corner; or, with ``corner_vertex``
    (T, 3) int64, (V, 4) per distinct vertex, each corner naming its row — shared
    vertices are then snapped once and culled triangles never gathered.
    fixed: ``snap_vertices(window, ...)`` (or ``vertex_fixed(window)``) when the caller has it.
    float_cull: (T,) bool, the triangles the draw module culls first, by the sign of
    ``float_area``, when ``cull`` is not "none": those of batches that needed clipping
    (``draw_pipeline_faces``).
    covering: drop first the triangles whose corners' extent holds no pixel centre of the
    image (``covering_rows``; most of a mesh of sub-pixel triangles), and give as ``bbox``
    the box of the centres within that extent: the same pixels are covered, fewer
    triangles and rows are set up and spanned.
    """
    if corner_vertex is None:
        window = np.asarray(window, F32).reshape(-1, 4)
        corner_vertex = np.arange(len(window), dtype=np.int64).reshape(-1, 3)
    snapped = _snapped(window if fixed is None else None, fixed)
    x_v, y_v, ok = snapped.x, snapped.y, snapped.ok
    rows = None
    band = ROW_BAND.get()
    if band is not None and len(corner_vertex):
        # a band's process: the triangles whose corners all lie below or all above its rows
        # (by two sub-pixels more than any box rule reaches) are not set up at all
        # per vertex 1 below the band, 2 above: a triangle whose corners share a bit is out
        side = (y_v < (band[0] << SUBPIXEL_BITS) - 2).view(np.uint8) | (
            (y_v > (band[1] << SUBPIXEL_BITS) + 2).view(np.uint8) << 1)
        near = (np.take(side, corner_vertex[:, 0]) & np.take(side, corner_vertex[:, 1])
                & np.take(side, corner_vertex[:, 2])) == 0
        if not near.all():
            rows = np.flatnonzero(near)
            corner_vertex = np.take(corner_vertex, rows, axis=0)
            if float_cull is not None:
                float_cull = np.take(float_cull, rows)
    if covering:
        if snapped.cells is None:
            snapped = snap_vertices(None, width, height, fixed=(np.stack([x_v, y_v], axis=1), ok))
        # a sample first: where nearly every triangle holds a centre (triangles of several
        # pixels) the test would only cost time
        sample = corner_vertex[:COVERING_SAMPLE]
        if len(covering_rows(snapped, sample)) < COVERING_KEEP * len(sample):
            kept = covering_rows(snapped, corner_vertex)
            corner_vertex = np.take(corner_vertex, kept, axis=0)
            if float_cull is not None:
                float_cull = np.take(float_cull, kept)
            rows = kept if rows is None else np.take(rows, kept)
    # component-major (3, T): every step below is a whole row of T values
    cv = np.ascontiguousarray(corner_vertex.T)
    x, y = np.take(x_v, cv), np.take(y_v, cv)
    dx01, dy01 = x[0] - x[1], y[0] - y[1]
    dx20, dy20 = x[2] - x[0], y[2] - y[0]
    area = dx01 * dy20 - dx20 * dy01
    # With y up, a counter-clockwise (front-facing) triangle has negative driver area.
    front = area < 0
    keep = area != 0
    if not snapped.all_ok:
        keep &= np.take(ok, cv).all(axis=0)
    if cull == "back":
        keep &= front
    elif cull == "front":
        keep &= ~front
    if cull != "none" and float_cull is not None and float_cull.any():
        # the draw module's cull stage sees the corners in draw order, before any swap;
        # only triangles the snapped area keeps can change
        rows_f = np.flatnonzero(keep & float_cull)
        cv_rows = cv[:, rows_f]
        det = float_area(np.take(window[:, 0], cv_rows), np.take(window[:, 1], cv_rows))
        # cull_tri: a zero determinant is back-facing, not dropped (measured: such a
        # sliver is drawn under front culling); NaN comes only from unusable corners
        float_front = det > 0
        keep[rows_f] = float_front if cull == "back" else ~float_front
    idx = np.flatnonzero(keep)
    # Clockwise in the driver's sense (front-facing here): swap corners 1 and 2, as the
    # driver does under the first-vertex provoking convention, so corner 0 stays first.
    if len(idx) < len(keep):
        swap = front[idx]
        cv = cv[:, idx]
    else:
        swap = front
    cv_setup = np.stack([cv[0], np.where(swap, cv[2], cv[1]), np.where(swap, cv[1], cv[2])])
    s64 = swap.astype(np.int64)
    corners = np.stack([np.zeros(len(idx), np.int64), 1 + s64, 2 - s64])
    xs, ys = np.take(x_v, cv_setup), np.take(y_v, cv_setup)
    nxt = [1, 2, 0]
    dcdx = ys - ys[nxt]
    dcdy = xs - xs[nxt]
    c = dcdx * xs - dcdy * ys
    rule_dir = (dcdy < 0) if BOTTOM_EDGE_RULE else (dcdy > 0)
    c += (dcdx < 0) | ((dcdx == 0) & rule_dir)
    adj = 1 if BOTTOM_EDGE_RULE else 0
    if covering:
        # the first centre at or right of (above) the leftmost (lowest) corner
        x0 = ((xs.min(axis=0) - 1) >> SUBPIXEL_BITS) + 1
        y0 = ((ys.min(axis=0) - 1) >> SUBPIXEL_BITS) + 1
    else:
        x0 = xs.min(axis=0) >> SUBPIXEL_BITS
        y0 = (ys.min(axis=0) + adj) >> SUBPIXEL_BITS
    bbox = np.stack([np.maximum(x0, 0), np.maximum(y0, 0),
                     np.minimum((xs.max(axis=0) - 1) >> SUBPIXEL_BITS, width - 1),
                     np.minimum((ys.max(axis=0) - 1 + adj) >> SUBPIXEL_BITS, height - 1)])
    if band is not None:
        # a band of a frame drawn over processes (reference.processes): only its rows are
        # spanned, and a triangle with none of them is dropped; each kept row's spans are
        # the whole frame's (the edge functions are evaluated per row, in integers)
        np.maximum(bbox[1], band[0], out=bbox[1])
        np.minimum(bbox[3], band[1] - 1, out=bbox[3])
        in_band = bbox[1] <= bbox[3]
        if not in_band.all():
            k = np.flatnonzero(in_band)
            idx, cv_setup, corners, swap = idx[k], cv_setup[:, k], corners[:, k], swap[k]
            c, dcdx, dcdy, bbox = c[:, k], dcdx[:, k], dcdy[:, k], bbox[:, k]
    source = idx if rows is None else np.take(rows, idx)
    return TriangleSetup(source, corners.T, cv_setup.T, np.take(window, cv_setup.T, axis=0), swap,
                         c.T, (dcdx << SUBPIXEL_BITS).T, (dcdy << SUBPIXEL_BITS).T, bbox.T)


def setup_parts(window: np.ndarray, width: int, height: int, cull: str, corner_vertex: np.ndarray,
                fixed, float_cull: np.ndarray | None, size: int, covering: bool = False,
                max_fragments: int | None = None) -> list:
    """``setup`` of the triangles ``corner_vertex`` (T, 3) names (rows of the per-vertex
    ``window``), in blocks of ``size`` triangles over the threads: a list of set-ups, one
    per block in draw order, their ``source`` counting from the first triangle. Each
    triangle is set up on its own, so together they are the whole set-up.
    max_fragments: a list of (set-up, spans) instead, the spans made in the same block
    (on its thread, from arrays still in the cache) where the set-up's boxes have at most
    that many rows, else None (``pieces`` makes them)."""
    fixed = _snapped(window if fixed is None else None, fixed)    # once for every block
    if covering and fixed.cells is None:
        fixed = snap_vertices(None, width, height, fixed=(np.stack([fixed.x, fixed.y], axis=1), fixed.ok))
    window = np.ascontiguousarray(window)   # rows gathered by every block: copied once, not per block

    def block(a, b):
        tris = setup(window, width, height, cull, corner_vertex=corner_vertex[a:b], fixed=fixed,
                     float_cull=None if float_cull is None else float_cull[a:b], covering=covering)
        if a:
            tris = dataclasses.replace(tris, source=tris.source + a)
        if max_fragments is None:
            return tris
        return tris, (_all_spans(tris) if _box_rows(tris).sum() <= max_fragments else None)

    parts = parallel.map_blocks(block, len(corner_vertex), max(size, 1))
    return parts if parts else [block(0, 0)]


def setup_in_blocks(window: np.ndarray, width: int, height: int, cull: str, corner_vertex: np.ndarray,
                    fixed, float_cull: np.ndarray | None, size: int, covering: bool = False) -> TriangleSetup:
    """``setup_parts`` joined into one set-up."""
    return join(setup_parts(window, width, height, cull, corner_vertex, fixed, float_cull, size, covering))


def join(parts: list) -> TriangleSetup:
    """Set-ups one after another as one (their ``source`` as they are)."""
    if len(parts) == 1:
        return parts[0]
    cols = lambda name: np.concatenate([getattr(p, name).T for p in parts], axis=1).T   # noqa: E731
    return TriangleSetup(np.concatenate([p.source for p in parts]),
                         cols("corners"), cols("corner_vertex"),
                         np.concatenate([p.window for p in parts], axis=0),
                         np.concatenate([p.front for p in parts]),
                         cols("c"), cols("dcdx"), cols("dcdy"), cols("bbox"))


# Below this, integers and their sums are exact in float64 and a correctly rounded quotient
# never reaches the next integer, so floor(a / d) in float64 is the integer floor division
# (several times faster in NumPy). Clipped scenes stay far below it: |A| < 2^48 for any
# triangle inside a 32768² viewport; beyond it the integer division is used.
_FLOAT_EXACT = 2.0 ** 51


def coverage(tris: TriangleSetup) -> Fragments:
    """Every pixel centre strictly inside (or on an inclusive edge of) each triangle.

    As scanline spans, made two ways (``_all_spans``). A box of at most BOX_COLUMNS x
    BOX_ROWS pixels (most triangles of a large mesh) has each centre tested against the
    three edges (``_box_spans``: a few byte-wide operations per centre). A larger one goes
    by scanline bounds (``_spans``): on row py, edge e is E(px) = A - dcdx·px with
    A = c + dcdy·py, and E > 0 is one exact integer bound with q = floor((A - 1) / |dcdx|):
    px <= q where dcdx > 0 (a right edge), px >= -q where dcdx < 0 (a left edge); a
    horizontal edge (dcdx = 0) bounds the rows instead, the same way in py. Every
    triangle has a right and a left edge; its third edge is right, left or horizontal,
    so triangles are grouped by that and each row takes the tightest bounds of its
    edges and the box: one division per edge and row plus one write per fragment, no
    per-pixel tests.
    """
    s = _all_spans(tris)
    return _fragments(s.row_tri, s.py, s.first_x + s.run - 1, -s.first_x)


@dataclass(frozen=True)
class Spans:
    """Scanline spans of set-up triangles: span r covers pixels first_x[r] .. first_x[r] +
    run[r] - 1 of row py[r] (window coordinates, row 0 = bottom) for triangle row_tri[r];
    every run > 0. All (n,) int64."""

    row_tri: np.ndarray
    py: np.ndarray
    first_x: np.ndarray
    run: np.ndarray

    def __len__(self):
        return len(self.row_tri)

    def fragments(self) -> int:
        return int(self.run.sum())

    def take(self, rows) -> "Spans":
        return Spans(*(np.take(v, rows) for v in (self.row_tri, self.py, self.first_x, self.run)))


def _nonempty(row_tri, py, hi, neg_lo) -> Spans:
    run = hi + neg_lo + 1
    keep = np.flatnonzero(run > 0)
    return Spans(np.take(row_tri, keep), np.take(py, keep), -np.take(neg_lo, keep), np.take(run, keep))


def coverage_chunks(tris: TriangleSetup, max_fragments: int):
    """``coverage`` in pieces of at most ``max_fragments`` fragments (or one scanline of
    one triangle, if that is longer): yields (lo, hi, fragments) where every fragment's
    triangle is in lo..hi-1 and ``fragments.tri`` counts from lo (``span_chunks``' pieces)."""
    for lo, hi, spans in span_chunks(tris, max_fragments):
        yield lo, hi, fragments_of(spans)


def fragments_of(spans: Spans) -> Fragments:
    """The fragments (pixels) of spans, row after row."""
    return _fragments(spans.row_tri, spans.py, spans.first_x + spans.run - 1, -spans.first_x)


def _box_rows(tris: TriangleSetup) -> np.ndarray:
    """(T,) rows of each triangle's box: an upper bound of its spans, known before making them."""
    return np.maximum(tris.bbox[:, 3] - tris.bbox[:, 1] + 1, 0) * (tris.bbox[:, 2] >= tris.bbox[:, 0])


def pieces(tris: TriangleSetup, spans: Spans | None, max_fragments: int):
    """``span_chunks``, or the one piece of all of ``spans`` (``setup_parts``' spans of
    ``tris``, None when there were none) if it has at most ``max_fragments`` fragments."""
    if spans is not None and spans.fragments() <= max(int(max_fragments), 1):
        if len(tris):
            yield 0, len(tris), spans
        return
    yield from span_chunks(tris, max_fragments)


def span_chunks(tris: TriangleSetup, max_fragments: int):
    """The spans of ``coverage`` in pieces of at most ``max_fragments`` fragments (or one
    scanline of one triangle, if that is longer): yields (lo, hi, spans) where every span's
    triangle is in lo..hi-1 and ``spans.row_tri`` counts from lo.

    Pieces come in set-up order (a piece's triangles all precede the next piece's, a
    triangle split between pieces by whole rows). Memory: spans are made for at most
    ``max_fragments`` rows at once (a triangle's rows, if it has more).
    """
    max_fragments = max(int(max_fragments), 1)
    n_tri = len(tris)
    ends = np.cumsum(_box_rows(tris))
    lo = 0
    while lo < n_tri:
        before = ends[lo - 1] if lo else 0
        hi = max(int(np.searchsorted(ends, before + max_fragments, side="right")), lo + 1)
        spans = _spans_in_blocks(tris, lo, hi)
        if spans.fragments() <= max_fragments:
            yield lo, hi, spans
        else:
            # rows in triangle order (each triangle's rows consecutive), cut at whole rows
            spans = spans.take(np.argsort(spans.row_tri, kind="stable"))
            cum = np.cumsum(spans.run)
            a = 0
            while a < len(spans):
                done = cum[a - 1] if a else 0
                b = max(int(np.searchsorted(cum, done + max_fragments, side="right")), a + 1)
                part = spans.take(np.arange(a, b))
                t0, t1 = int(part.row_tri[0]), int(part.row_tri[-1]) + 1
                yield lo + t0, lo + t1, Spans(part.row_tri - t0, part.py, part.first_x, part.run)
                a = b
        lo = hi


# Triangles per block of ``_spans_in_blocks``.
SPAN_TRIANGLES_PER_BLOCK = 1 << 15


def _spans_in_blocks(tris: TriangleSetup, lo: int, hi: int) -> Spans:
    """The non-empty spans of triangles lo..hi-1 (row_tri counting from lo), made in blocks
    of triangles over the threads and concatenated in block order: a triangle's spans are
    its own, so only the order of the spans (never read for the image) depends on the blocks."""
    def block(a, b):
        s = _all_spans(_take(tris, lo + a, lo + b))
        return Spans(s.row_tri + a, s.py, s.first_x, s.run) if a else s

    parts = parallel.map_blocks(block, hi - lo, SPAN_TRIANGLES_PER_BLOCK)
    if len(parts) <= 1:
        return parts[0] if parts else block(0, 0)
    return Spans(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("row_tri", "py", "first_x", "run")))


def _take(tris: TriangleSetup, lo: int, hi: int) -> TriangleSetup:
    """Rows lo..hi-1 of a set-up (its (T, k) arrays stay column-major)."""
    if lo == 0 and hi == len(tris):
        return tris
    cols = lambda v: np.asfortranarray(v[lo:hi])   # noqa: E731
    return TriangleSetup(tris.source[lo:hi], cols(tris.corners), cols(tris.corner_vertex),
                         tris.window[lo:hi], tris.front[lo:hi], cols(tris.c), cols(tris.dcdx),
                         cols(tris.dcdy), cols(tris.bbox))


def _fragments(row_tri, py, hi, neg_lo) -> Fragments:
    """Fragments of spans: row r covers pixels -neg_lo[r]..hi[r] of row py[r]; made in
    blocks of whole rows over the threads of ``reference.parallel``."""
    run = np.maximum(hi + neg_lo + 1, 0)
    ends = np.cumsum(run)
    n = int(ends[-1]) if len(ends) else 0
    first_x = ends - run + neg_lo          # fragment index minus x along each row
    tri, x, y = (np.empty(n, np.int64) for _ in range(3))
    cuts = range(parallel.BLOCK_FRAGMENTS, n, parallel.BLOCK_FRAGMENTS)
    rows = [0, *np.searchsorted(ends, cuts, side="left").tolist(), len(run)]

    def part(r0, r1):
        f0 = int(ends[r0 - 1]) if r0 else 0
        f1 = int(ends[r1 - 1]) if r1 else 0
        frag_row = np.repeat(np.arange(r0, r1), run[r0:r1])
        np.subtract(np.arange(f0, f1, dtype=np.int64), np.take(first_x, frag_row), out=x[f0:f1])
        np.take(row_tri, frag_row, out=tri[f0:f1])
        np.take(py, frag_row, out=y[f0:f1])

    parallel.run_blocks(part, [(r0, r1) for r0, r1 in zip(rows, rows[1:]) if r1 > r0])
    return Fragments(tri, x, y)


def _spans(tris: TriangleSetup):
    """(row_tri, py, hi, neg_lo): one row per (triangle, scanline) it may cover, its pixels
    -neg_lo..hi (none where hi < -neg_lo); rows grouped by the third edge's kind."""
    n_tri = len(tris)
    x0, y0, x1, y1 = (tris.bbox[:, i] for i in range(4))
    tri = np.arange(n_tri)

    def pick(v, slot):
        """v[t, slot[t]] for (T, 3) column-major v."""
        return np.take(v.T.ravel(), slot * n_tri + tri)

    dcdx = [tris.dcdx[:, e] for e in range(3)]
    first_right = np.where(dcdx[0] > 0, 0, np.where(dcdx[1] > 0, 1, 2))
    first_left = np.where(dcdx[0] < 0, 0, np.where(dcdx[1] < 0, 1, 2))
    slots = (first_right, first_left, 3 - first_right - first_left)
    third_dcdx = pick(tris.dcdx, slots[2])
    third_kind = np.where(third_dcdx > 0, 0, np.where(third_dcdx < 0, 1, 2))   # right/left/horizontal

    # a horizontal third edge: c + dcdy·py > 0 limits the rows
    cm1, dy = pick(tris.c, slots[2]) - 1, pick(tris.dcdy, slots[2])
    horizontal = third_kind == 2
    q = cm1 // np.maximum(np.abs(dy), 1)
    y0 = np.where(horizontal & (dy > 0), np.maximum(y0, -q), y0)
    y1 = np.where(horizontal & (dy < 0), np.minimum(y1, q), y1)
    rows_per_tri = np.maximum(y1 - y0 + 1, 0) * (x1 >= x0)

    # triangles sorted by their third edge's kind; one row per (triangle, scanline)
    order = np.argsort(third_kind, kind="stable")
    rows_sorted = rows_per_tri[order]
    row_tri = np.repeat(order, rows_sorted)
    row_first = np.cumsum(rows_sorted) - rows_sorted
    py = np.arange(len(row_tri), dtype=np.int64) - np.repeat(row_first - y0[order], rows_sorted)
    kinds_end = np.cumsum(np.bincount(third_kind, weights=rows_per_tri, minlength=3)).astype(np.int64)

    # |A - 1| <= |c - 1| + |dcdy|·py with py inside the image
    a_max = (np.abs(tris.c).max(initial=0) + 1
             + np.abs(tris.dcdy).max(initial=0) * max(int(tris.bbox[:, 3].max(initial=0)), 0))
    exact_in_float = a_max + np.abs(tris.dcdx).max(initial=0) < _FLOAT_EXACT
    numeric = np.float64 if exact_in_float else np.int64
    py_n = py.astype(numeric)
    per_edge = (tris.c - 1, tris.dcdy, np.maximum(np.abs(tris.dcdx), 1))   # A - 1 at py = 0, dcdy, |dcdx|

    def bound(slot, rows=slice(None)):
        """q = floor((A - 1) / |dcdx|) on ``rows`` for each triangle's edge number ``slot``."""
        rt = row_tri[rows]
        cm1, dy, d = (np.take(pick(v, slot).astype(numeric), rt) for v in per_edge)
        a = cm1 + dy * py_n[rows]
        return np.floor(a / d, out=a) if exact_in_float else a // d

    hi = np.minimum(np.take(x1, row_tri), bound(slots[0]))
    neg_lo = np.minimum(-np.take(x0, row_tri), bound(slots[1]))
    right_rows, left_rows = slice(0, kinds_end[0]), slice(kinds_end[0], kinds_end[1])
    hi[right_rows] = np.minimum(hi[right_rows], bound(slots[2], right_rows))
    neg_lo[left_rows] = np.minimum(neg_lo[left_rows], bound(slots[2], left_rows))
    return row_tri, py, hi.astype(np.int64), neg_lo.astype(np.int64)


# Boxes up to this many columns and rows are covered by testing their pixel centres
# (``_box_spans``); wider or taller ones by scanline bounds (``_scanline_spans``).
BOX_COLUMNS = 8
BOX_ROWS = 16
_BOX_WIDTHS = (1, 2, 4, 8)
_BOX_HEIGHTS = (1, 2, 4, 8, 16)
# Small boxes are tested centre by centre only when a set-up has at least this many: each
# group of boxes of one size costs some 25 NumPy calls whatever its count, and with fewer
# (a few large triangles, or a few thousand small ones) the scanline bounds of all of them
# took a third to a half of the time (1k triangles at 256²: 560 -> 230 us, 10k at 256²:
# 1.9 -> 0.6 ms, 10k at 512²: 2.4 -> 0.9 ms; 100k at 256², 26k small boxes: 2.5 and 2.7 ms;
# 1M at 256², 108k: 4.5 against 13 ms). Either way a triangle's row is one span of the same
# pixels; only the order of the spans differs, which no image depends on.
BOX_MIN_TRIANGLES = 8192
# Box groups wider than this many columns test all their columns in one set of NumPy calls
# (``_box_spans``); narrower ones column by column, cheaper for the many 1- and 2-column
# boxes of sub-pixel triangles (100k triangles at 512²: 17 -> 19 ms rasterizing all at once)
WIDE_BOX = 2


def _all_spans(tris: TriangleSetup) -> Spans:
    """The non-empty spans of set-up triangles: small boxes by ``_box_spans`` (when there
    are BOX_MIN_TRIANGLES of them), the others by ``_spans`` (scanline bounds), concatenated
    (spans come in no particular order)."""
    x0, y0, x1, y1 = (tris.bbox[:, i] for i in range(4))
    w, h = x1 - x0 + 1, y1 - y0 + 1
    nonempty = (w > 0) & (h > 0)
    small = (w <= BOX_COLUMNS) & (h <= BOX_ROWS)
    small &= nonempty
    if np.count_nonzero(small) < BOX_MIN_TRIANGLES:
        small[:] = False
    big = np.flatnonzero(nonempty & ~small)
    parts = []
    if small.any():
        parts.append(_box_spans(tris, w, h, small))
    if len(big):
        s = _nonempty(*_spans(_subset(tris, big)))
        parts.append(Spans(np.take(big, s.row_tri), s.py, s.first_x, s.run))
    if not parts:
        z = np.zeros(0, np.int64)
        return Spans(z, z, z, z)
    if len(parts) == 1:
        return parts[0]
    return Spans(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("row_tri", "py", "first_x", "run")))


def _box_spans(tris: TriangleSetup, w: np.ndarray, h: np.ndarray, small: np.ndarray) -> Spans:
    """Spans of the triangles ``small`` (T,) bool marks, whose boxes (w, h) are at most
    BOX_COLUMNS (<= 8) by BOX_ROWS: every pixel centre of the box tested against the three
    edges, exactly (int64, or int32 when every value fits). Boxes are grouped by the powers of two at or above their width
    and height (wb, hb); a group is tested as (hb, G) arrays, one column of the boxes at a
    time, a row's covered columns kept as the bits of a byte (they are consecutive: a
    triangle is convex), whose count is the run and trailing zeros the first column."""
    n = len(_BOX_HEIGHTS)
    bucket = np.where(small, 0, -1).astype(np.int8)     # the index of the first size >= w (h)
    for size in _BOX_WIDTHS[:-1]:
        bucket += (w > size).view(np.int8) * np.int8(n)
    for size in _BOX_HEIGHTS[:-1]:
        bucket += (h > size).view(np.int8)
    bucket[~small] = -1
    order = np.argsort(bucket, kind="stable")
    n_buckets = len(_BOX_WIDTHS) * n
    ends = np.cumsum(np.bincount(bucket + 1, minlength=n_buckets + 1))
    order = order[ends[0]:]                       # the small ones, group after group
    ends = ends - ends[0]
    x0, y0 = np.take(tris.bbox[:, 0], order), np.take(tris.bbox[:, 1], order)
    w, h = np.take(w, order), np.take(h, order)
    # per edge: E(x0 + j, y0 + k) = c - dcdx·(x0 + j) + dcdy·(y0 + k) > 0  <=>  base + dcdy·k > dcdx·j
    edges = []
    for e in range(3):
        dx, dy = np.take(tris.dcdx[:, e], order), np.take(tris.dcdy[:, e], order)
        base = np.take(tris.c[:, e], order)
        base += dy * y0
        base -= dx * x0
        edges.append((base, dx, dy))
    # boxes of 8 centres or more in int32 where every row and column value fits (small
    # triangles): half the bytes per test
    bound = max((np.abs(b).max(initial=0) + np.abs(dy).max(initial=0) * BOX_ROWS
                 + np.abs(dx).max(initial=0) * BOX_COLUMNS) for b, dx, dy in edges)
    narrow = bound < 2 ** 31
    found = []
    for b in range(n_buckets):
        lo, hi = int(ends[b]), int(ends[b + 1])
        if hi <= lo:
            continue
        wb, hb = _BOX_WIDTHS[b // n], _BOX_HEIGHTS[b % n]
        itype = np.int32 if narrow and wb * hb >= 8 else np.int64
        group = [tuple(v[lo:hi].astype(itype, copy=False) for v in edge) for edge in edges]
        lowest, highest = np.iinfo(itype).min, np.iinfo(itype).max
        k = np.arange(hb, dtype=itype)[:, None]
        rows = [base + dy * k for base, dx, dy in group]        # (hb, G)
        if hb > 1:
            rows[0][k >= h[lo:hi]] = lowest        # rows past the box: no centre passes
        if wb <= WIDE_BOX:
            bits = np.zeros(rows[0].shape, np.uint8)
            m, t = np.empty(rows[0].shape, bool), np.empty(rows[0].shape, bool)
            for j in range(wb):
                cols = [dx * j for _, dx, _ in group]
                if j:
                    cols[0][j >= w[lo:hi]] = highest    # columns past the box
                np.greater(rows[0], cols[0], out=m)
                m &= np.greater(rows[1], cols[1], out=t)
                m &= np.greater(rows[2], cols[2], out=t)
                bits |= m.view(np.uint8) << j
        else:
            # every column at once, (hb, wb, G): a dozen NumPy calls a group, not eight a
            # column (their fixed cost was most of the test at 10k triangles, 512²); a row's
            # bits are its columns' tests packed, column j in bit j
            j = np.arange(wb, dtype=itype)[:, None]
            cols = [dx * j for _, dx, _ in group]                   # (wb, G)
            cols[0][j >= w[lo:hi]] = highest        # columns past the box: no centre passes
            shape = (hb, wb, hi - lo)
            m, t = np.empty(shape, bool), np.empty(shape, bool)
            np.greater(rows[0][:, None], cols[0], out=m)
            m &= np.greater(rows[1][:, None], cols[1], out=t)
            m &= np.greater(rows[2][:, None], cols[2], out=t)
            bits = np.packbits(m, axis=1, bitorder="little")[:, 0]  # (hb, G) uint8
        nz = np.flatnonzero(bits)
        row = nz // (hi - lo)
        found.append((nz - row * (hi - lo) + lo, row, np.take(bits.reshape(-1), nz)))
    g, row, bits = (np.concatenate([f[i] for f in found]) for i in range(3))
    first = np.bitwise_count((bits & -bits) - 1).astype(np.int64)    # trailing zeros
    return Spans(np.take(order, g), np.take(y0, g) + row, np.take(x0, g) + first,
                 np.bitwise_count(bits).astype(np.int64))


def _subset(tris: TriangleSetup, idx: np.ndarray) -> TriangleSetup:
    """Rows ``idx`` of a set-up (its (T, k) arrays stay column-major)."""
    cols = lambda v: np.asfortranarray(np.take(v, idx, axis=0))   # noqa: E731
    return TriangleSetup(np.take(tris.source, idx), cols(tris.corners), cols(tris.corner_vertex),
                         np.take(tris.window, idx, axis=0), np.take(tris.front, idx), cols(tris.c),
                         cols(tris.dcdx), cols(tris.dcdy), cols(tris.bbox))
