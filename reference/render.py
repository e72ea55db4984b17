"""The reference renderer: the pipeline stage by stage, in NumPy.

Same signature and output as the GL path (``glpipe.gl.renderer.render``):
``render(scene, width=None, height=None) -> Frame``.
"""
from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from glpipe.errors import BackendError, UsageError
from glpipe.frame import Frame
from glpipe.request import RenderRequest, draw_with_centres
from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import DrawCall, Prepared, prepare, texture_slots
from glpipe.scene import blending
from glpipe.scene.model import Scene, check_samples

from . import blend, clip, depth, msaa, output, parallel, passes as passes_mod, processes, rasterize, shade, transform
from .memory import available_memory, room_for, tune_allocator
from .interpolate import SHORT_RUNS, Runs, evaluate, evaluate_runs, plane_setup

F32 = np.float32
RENDERER = "glpipe reference (NumPy)"


# Bytes per pixel the reference holds at once: packed RGBA8 colour, the int64 depth keys
# (depth.KeyDepthBuffer), the float32 depth image and the colour image read back.
BYTES_PER_PIXEL = 4 + 8 + 4 + 4
# Bytes per sample of a multisample render (msaa): colour, int64 depth, the resolve's
# int64 keys, the depth and colour images read back.
BYTES_PER_SAMPLE = 4 + 8 + 8 + 4 + 4
# Fragments rasterized, depth-tested and shaded at a time (and scanlines spanned at a
# time): every per-fragment array of a draw is cut to this many, so a face chunk whose
# triangles cover billions of pixels costs what this many do (BYTES_PER_FRAGMENT each).
FRAGMENTS_PER_CHUNK = 1 << 21
# Visible fragments shaded at a time: bounds the shading temporaries (tens of floats each).
FRAGMENTS_PER_BATCH = 1 << 20
# A piece's fragments are depth-tested and shaded in row bands (``row_bands``), up to this
# many per thread (more bands than threads even out the work of busy and idle cores; 4 made
# more, shorter blocks, each NumPy call of which may wait for the GIL), each of at least
# this many fragments, a full block (a band costs a few dozen NumPy calls; with bands of
# 2^15, 2 threads took 0.83-0.99x one thread's time at 1k and 100k triangles at 512²,
# now under MIN_BLOCKS_FOR_THREADS bands, on one thread).
BANDS_PER_THREAD = 2
BAND_MIN_FRAGMENTS = 1 << 16


# Bytes per fragment of a chunk at its peak (coverage's spans and pixels, the depth
# plane's float64 terms, keys, the shading batch's share), measured with VmHWM on
# benchmarks/memory.py's scenes (about 100) and rounded up.
BYTES_PER_FRAGMENT = 160
def memory_needed(width: int, height: int) -> int:
    """About what a width x height reference render holds at its peak: the pixel buffers,
    and one chunk of fragments (at most FRAGMENTS_PER_CHUNK; an image of n pixels is
    counted with 16 n of them, the overdraw above which a chunk is rarely full)."""
    n = width * height
    return n * BYTES_PER_PIXEL + min(FRAGMENTS_PER_CHUNK, 16 * n) * BYTES_PER_FRAGMENT


class FrameBuffer:
    """The colour buffer, RGBA8 packed in one uint32 per pixel (alpha 0 until a fragment
    is written), and the 24-bit depth buffer as keys (``depth.KeyDepthBuffer``); row 0 = bottom."""

    def __init__(self, prep: Prepared, clear: tuple[int, int] | None = None):
        """clear: (a, b), only pixels a..b are cleared (a process drawing one band of the
        frame, ``reference.processes``, reads and writes no others: their pages are never
        touched); None: all of them."""
        n = prep.width * prep.height
        need = memory_needed(prep.width, prep.height)
        avail = room_for(need)
        if avail is not None and need > avail[0]:
            raise BackendError(f"a {prep.width}x{prep.height} reference render needs about "
                               f"{_gib(need)} GiB, more than the {_gib(avail[0])} GiB of {avail[1]}; "
                               "render a smaller image or free memory")
        self.width, self.height = prep.width, prep.height
        # on the calling thread: the first touch of the new pages is most of the work, and
        # touching them from two threads took 3x as long (2048²: 9.6 -> 30 ms)
        if clear is None:
            self.rgba = np.full(n, output.pack_pixel(prep.background, alpha=0), np.uint32)
        else:
            self.rgba = np.empty(n, np.uint32)
            self.rgba[clear[0]:clear[1]] = output.pack_pixel(prep.background, alpha=0)
        self.depth = depth.KeyDepthBuffer(n, clear)
        # the fragments of the draw of a blended or cut-out object, shaded and kept until the
        # draw's end (reference.blend then tests and blends them in primitive order); else None
        self.collect = None

    @property
    def zbuf(self) -> np.ndarray:
        """(H*W,) int64 the quantised depth per pixel (a new array)."""
        return self.depth.depth()


# Faces per chunk: an object is clipped, rasterized, depth-tested and shaded this many
# faces at a time, in draw order, which bounds memory whatever the mesh size. A chunk
# costs roughly 3 corners x (4 + K) floats x a handful of temporaries per face plus
# its fragments; 2^17 faces stays near 200 MB for the widest (textured Phong) layout.
FACES_PER_CHUNK = 1 << 17


def draw_object(fb: FrameBuffer, draw: DrawCall, prep: Prepared, order_base: int, timings: dict,
                pass_buffers=None, object_id: int = -1, program=None) -> int:
    """Run one object through the pipeline into ``fb``; returns how many triangles it had.
    pass_buffers: a ``reference.passes.PassBuffers`` to write too, as object ``object_id``.
    program: the CPU model of the object's shaders (``glsl.ProgramModel``) as the programmable
    stages, or None for the hand-written model of the stock shaders (``transform``, ``shade``)."""
    mesh = draw.obj.mesh
    t = time.perf_counter()
    if isinstance(fb, FrameBuffer):
        fb.depth.use(draw.obj.depth_func)
    slots = texture_slots(draw.obj)
    vin = vertex_input(mesh)
    need = None
    if program is None:
        # flat and Gouraud shading's outputs of a vertex (its lighting) are made when a
        # triangle that may cover a pixel centre first uses it (_draw_faces): of a mesh of
        # sub-pixel triangles most are never lit. Phong's (copies of the eye-space position
        # and normal) are made here, and so are all under multisampling (msaa.draw_faces
        # reads them all) and with a bump map (whose tangents come from the whole mesh).
        lazy = (LAZY_VERTEX_OUTPUTS and isinstance(fb, FrameBuffer) and draw.obj.shading != "phong"
                and mesh.n_faces > LAZY_FACES_PER_PIXEL * fb.width * fb.height
                and not any(s.texture.use == "bump" for s in slots))
        verts, outs, need = _vertex_stage(draw, prep, vin, mesh, slots, pass_buffers is not None, lazy)
    else:
        pos_clip, outs = program.vertex(draw, prep, slots, vin, mesh)
        verts = transform.Vertices(None, None, pos_clip)
    # per distinct vertex: clip codes, window position, snapped position — a triangle
    # none of whose corners is outside the view volume uses them as they are
    codes = clip.clip_codes(verts.pos_clip)
    float_cull = None
    if draw.obj.cull != "none":
        # faces in a batch of this draw that the driver runs through its draw pipeline,
        # whose cull stage goes by the float area before the set-up's snapped one
        outside = rasterize.driver_outside(verts.pos_clip, codes)
        if outside.any():
            face_outside = np.take(outside, outs.corner_vertex).reshape(-1, 3).any(axis=1)
            float_cull = rasterize.draw_pipeline_faces(face_outside)
    codes[~np.isfinite(verts.pos_clip).all(axis=1)] = 0xFF
    window_vertex = transform.viewport_transform(verts.pos_clip, fb.width, fb.height)
    fixed_vertex = rasterize.snap_vertices(window_vertex, fb.width, fb.height)
    per_vertex = (codes, window_vertex, fixed_vertex)
    t = _lap(timings, "vertex", t)
    T = mesh.n_faces
    collect = isinstance(fb, FrameBuffer) and not prep.depth_only and blending.per_fragment(draw.obj)
    for a in range(0, T, FACES_PER_CHUNK):
        b = min(T, a + FACES_PER_CHUNK)
        fb.collect = [] if collect else None
        _draw_faces(fb, draw, prep, outs, slots, verts, per_vertex, a, b, order_base, timings,
                    None if float_cull is None else float_cull[a:b], pass_buffers, object_id, program, need)
        if collect:
            # a chunk's faces all precede the next chunk's: its fragments are tested and blended
            # before the next chunk's are made (memory: one chunk's fragments at a time)
            t = time.perf_counter()
            parts, fb.collect = fb.collect, None
            if parts:
                blend.draw_fragments(fb, draw.obj, *(np.concatenate([q[i] for q in parts]) for i in range(4)))
            _lap(timings, "blend", t)
    fb.collect = None
    return T


# Distinct vertices per block of the vertex stage, and set-up triangles per block of the
# set-up and the spans: blocks of one object's vertices or triangles run over the threads
# (``parallel.map_blocks``), their results concatenated in order; every value is computed
# per vertex or per triangle, so the arrays are the single-threaded ones.
VERTICES_PER_BLOCK = 1 << 15
TRIANGLES_PER_BLOCK = 1 << 15
# flat and Gouraud shading light a vertex when a set-up triangle first uses it (draw_object)
# for a mesh of more faces than this a pixel: with larger triangles most vertices are used,
# and making their outputs apart cost more than it saved (a 500k-triangle terrain at 2048²:
# 24 -> 41 ms; a 1M-triangle sphere at 256²: 45 -> 42 ms)
LAZY_VERTEX_OUTPUTS = True
LAZY_FACES_PER_PIXEL = 1.0


def _vertex_stage(draw, prep, vin, mesh, slots, passes: bool, lazy: bool = False):
    """The stock vertex stage (``transform.vertex_stage``, ``shade.vertex_outputs``) of the
    distinct vertices, in blocks over the threads -> (Vertices, VertexOutputs, need). Of the
    ``Vertices``, only pos_clip is whole when there were several blocks (pos_eye and
    normal_eye are None). need is None, or with ``lazy`` the function that makes the
    outputs of the vertices it is given (``_LazyOutputs.need``): until then their rows of
    ``unique`` hold nothing."""
    if lazy:
        return _lazy_vertex_stage(draw, prep, vin, mesh, slots, passes)

    def block(a, b):
        part = vin if (a, b) == (0, n) else dataclasses.replace(
            vin, positions=vin.positions[a:b], normals=vin.normals[a:b], texcoords=vin.texcoords[a:b],
            colors=None if vin.colors is None else vin.colors[a:b],
            alphas=None if vin.alphas is None else vin.alphas[a:b])
        verts = transform.vertex_stage(part.positions, part.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        return verts, shade.vertex_outputs(draw, prep, verts, part, mesh, slots, passes=passes)

    n = len(vin.positions)
    # a bump map's tangents are made from the whole mesh: one block, on this thread
    whole = not n or any(s.texture.use == "bump" for s in slots)
    parts = [block(0, n)] if whole else parallel.map_blocks(block, n, VERTICES_PER_BLOCK)
    if len(parts) == 1:
        return (*parts[0], None)
    # the stages after this one read only the clip positions (the eye-space values went into
    # the outputs): the blocks' eye-space arrays are not joined
    verts = transform.Vertices(None, None, np.concatenate([v.pos_clip for v, _ in parts], axis=0))
    first = parts[0][1]
    # column-major (V', K), as vertex_outputs makes it
    unique = np.concatenate([o.unique.T for _, o in parts], axis=1).T
    return verts, dataclasses.replace(first, unique=unique), None


def _lazy_vertex_stage(draw, prep, vin, mesh, slots, passes: bool):
    """``_vertex_stage`` with the shading outputs made on demand: the positions and
    normals of every vertex transformed (in blocks over the threads), the outputs' layout
    taken from no vertex at all."""
    n = len(vin.positions)

    def block(a, b):
        return transform.vertex_stage(vin.positions[a:b], vin.normals[a:b], draw.modelview, draw.projection,
                                      draw.normal_matrix)

    parts = parallel.map_blocks(block, n, VERTICES_PER_BLOCK) if n else [block(0, 0)]
    if len(parts) == 1:
        verts = parts[0]
    else:
        # eye space component-major (3, V), as the lighting reads it
        join = lambda name: np.concatenate([getattr(v, name).T for v in parts], axis=1).T  # noqa: E731
        verts = transform.Vertices(join("pos_eye"), join("normal_eye"),
                                   np.concatenate([v.pos_clip for v in parts], axis=0))
    lazy = _LazyOutputs(draw, prep, vin, mesh, slots, passes, verts)
    return verts, lazy.outs, lazy.need


class _LazyOutputs:
    """The shading outputs (``shade.vertex_outputs``) of an object's distinct vertices, each
    made the first time ``need`` is given it, into the rows of ``outs.unique``. Every value
    is a vertex's own (lit, scaled by its w), so the rows are those the whole mesh's call
    gives."""

    def __init__(self, draw, prep, vin, mesh, slots, passes, verts):
        self.args = (draw, prep, mesh, slots, passes)
        self.vin, self.verts = vin, verts
        n = len(vin.positions)
        layout = self._outputs(np.zeros(0, np.int64))
        # column-major (V', K), as vertex_outputs makes it
        unique = np.zeros((layout.unique.shape[1], n), np.float32).T
        self.outs = dataclasses.replace(layout, unique=unique)
        self.made = np.zeros(n, bool)

    def _outputs(self, ids):
        draw, prep, mesh, slots, passes = self.args
        v, vin = self.verts, self.vin
        verts = transform.Vertices(_rows(v.pos_eye, ids), _rows(v.normal_eye, ids), _rows(v.pos_clip, ids))
        part = dataclasses.replace(vin, positions=None, normals=None, texcoords=_rows(vin.texcoords, ids),
                                   colors=None if vin.colors is None else _rows(vin.colors, ids),
                                   alphas=None if vin.alphas is None else _rows(vin.alphas, ids))
        return shade.vertex_outputs(draw, prep, verts, part, mesh, slots, passes=passes)

    def need(self, vertex_ids: np.ndarray) -> None:
        """Make the outputs of the vertices vertex_ids (any shape, repeats allowed) not made yet."""
        todo = np.zeros(len(self.made), bool)
        todo[vertex_ids.ravel()] = True
        todo &= ~self.made
        ids = np.flatnonzero(todo)
        if len(ids) == 0:
            return
        self.made[ids] = True
        parts = parallel.map_blocks(lambda a, b: (ids[a:b], self._outputs(ids[a:b]).unique), len(ids),
                                    VERTICES_PER_BLOCK)
        unique_t = self.outs.unique.T               # (K, V) rows
        for block_ids, values in parts:
            unique_t[:, block_ids] = values.T


def _rows(a: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Rows ids of a (V, c) array, in its layout: a column-major one (the vertex stage's
    component-major arrays) is gathered column by column, not a row of far-apart values at
    a time."""
    if a.flags.f_contiguous and not a.flags.c_contiguous:
        return np.take(a.T, ids, axis=1).T
    return np.take(a, ids, axis=0)


def _draw_faces(fb, draw, prep, outs, slots, verts, per_vertex, a, b, order_base, timings, float_cull=None,
                pass_buffers=None, object_id=-1, program=None, need=None):
    """Faces a..b of one object: clip, rasterize, depth test, shade. float_cull: (b - a,)
    bool, the faces the driver also culls by their float area (``rasterize.setup``).
    need: None, or what makes the outputs of the vertices given (``_vertex_stage``), called
    for the corners of the faces that are set up or clipped before their values are read."""
    if isinstance(fb, msaa.SampleFrameBuffer):
        msaa.draw_faces(fb, draw, prep, outs, slots, verts, per_vertex, a, b, order_base,
                        lambda stage, t0: _lap(timings, stage, t0), float_cull)
        return
    t = time.perf_counter()
    codes, window_vertex, fixed_vertex = per_vertex
    cv = outs.corner_vertex[3 * a:3 * b].reshape(b - a, 3)
    needs = None
    if codes.any():
        needs = np.take(codes, cv)
        needs = (needs[:, 0] | needs[:, 1] | needs[:, 2]) != 0
        if not needs.any():
            needs = None
    # The faces with no corner outside the view volume (codes 0, finite) take their corners
    # straight from the distinct vertices, the others go through the clipper: the clipper
    # passes such a face on unchanged and its window position is computed the same way
    # (transform.viewport_transform), so the split changes no bit, and the depth test of
    # keys makes the image independent of the order the two groups are drawn in.
    parts = []
    direct = None if needs is None else np.flatnonzero(~needs)
    if direct is None or len(direct):
        cv_d = cv if direct is None else np.take(cv, direct, axis=0)
        fc = float_cull if float_cull is None or direct is None else np.take(float_cull, direct)
        t = _lap(timings, "clip", t)
        # the blocks' set-ups (and their spans) drawn one after another (joined, each would be copied)
        for tris, spans in rasterize.setup_parts(window_vertex, fb.width, fb.height, draw.obj.cull, cv_d,
                                                 fixed_vertex, fc, TRIANGLES_PER_BLOCK, covering=True,
                                                 max_fragments=FRAGMENTS_PER_CHUNK):
            parts.append((tris, tris.source if direct is None else np.take(direct, tris.source), outs.unique,
                          spans))
        t = _lap(timings, "rasterize", t)
        if need is not None and not prep.depth_only and parts:
            need(np.concatenate([tris.corner_vertex.ravel() for tris, *_ in parts]))
            t = _lap(timings, "vertex", t)
    if needs is not None:
        faces = np.flatnonzero(needs)
        if need is not None:
            # not a face with every corner outside one plane, nor one with a corner not finite
            # (0xFF): the clipper drops those (clip_triangles: rejected, finite), and no value
            # of theirs reaches its output (their rows hold what they were made with, or 0)
            corner_codes = np.take(codes, cv[faces])
            inside = (corner_codes[:, 0] & corner_codes[:, 1] & corner_codes[:, 2]) == 0
            need(cv[faces][inside])
            t = _lap(timings, "vertex", t)
        values = outs.unique[cv[faces]]
        if outs.flat.any():
            # the provoking (first) vertex's flat values on every corner survive clipping unchanged
            values[:, :, outs.flat] = values[:, :1, outs.flat]
        w_clip = outs.columns.get(" w_clip")        # beside a GLSL program's noperspective varyings
        clipped = clip.clip_triangles(verts.pos_clip[cv[faces]], values,
                                      None if w_clip is None else (outs.linear, w_clip.start))
        if outs.flat.any():
            # and bit for bit: a flat int varying's bits may read as a NaN, which the clipper's
            # arithmetic would not keep
            clipped.values[:, :, outs.flat] = values[clipped.source][:, :1, outs.flat]
        window = transform.viewport_transform(clipped.pos_clip, fb.width, fb.height, clipped.made)
        t = _lap(timings, "clip", t)
        source = faces[clipped.source]
        tris = rasterize.setup(window, fb.width, fb.height, draw.obj.cull,
                               float_cull=None if float_cull is None else float_cull[source],
                               covering=True)
        parts.append((tris, source[tris.source], clipped.values.reshape(-1, clipped.values.shape[2]), None))
        t = _lap(timings, "rasterize", t)
    shading = None if program is None else _ProgramShading(fb, draw, prep, outs, slots, program)
    for tris, source, vertex_values, spans in parts:
        _draw_setup(fb, draw, prep, outs, slots, tris, source, vertex_values, a, order_base, timings,
                    pass_buffers, object_id, program, spans, shading)
    if shading is not None:
        shading.flush(timings)


def _draw_setup(fb, draw, prep, outs, slots, tris, source, vertex_values, a, order_base, timings,
                pass_buffers, object_id, program, spans=None, shading=None):
    """Set-up triangles of faces a.. (``source``: each one's face, from a) with their
    values per vertex (``tris.corner_vertex`` rows): coverage, depth test, shading.
    spans: all of their spans, if made already (``rasterize.setup_parts``). shading: the
    ``_ProgramShading`` the CPU model's visible fragments wait in."""
    t = time.perf_counter()
    win = tris.window
    order_tri = order_base + a + source
    vals = None
    if program is not None:
        # Pieces in set-up order, each piece's triangles before the next's: depth-testing
        # them one after another resolves every pixel as one resolve of the whole draw would.
        for lo, hi, piece_spans in rasterize.pieces(tris, spans, FRAGMENTS_PER_CHUNK):
            frags = rasterize.fragments_of(piece_spans)
            t = _lap(timings, "rasterize", t)
            win_p = win[lo:hi]
            zq, pixel, order = depth_inputs(win_p, frags, order_tri[lo:hi], fb.width)
            if vals is None:
                vals = _corner_values(vertex_values, tris.corner_vertex)
            t = _program_fragments(fb, draw, prep, outs, slots, win_p, vals[lo:hi], tris.front[lo:hi],
                                   frags, zq, pixel, order, program, timings, t, shading)
        return
    shading = not prep.depth_only
    if shading:
        # (K, V) so a piece gathers its triangles' corners channel by channel
        values_t = np.ascontiguousarray(vertex_values.T)
    for lo, hi, spans in rasterize.pieces(tris, spans, FRAGMENTS_PER_CHUNK):
        t = _lap(timings, "rasterize", t)
        if len(spans) == 0:
            continue
        # the piece's triangles that cover a pixel, renumbered 0..: only they are set up
        used = np.zeros(hi - lo, bool)
        used[spans.row_tri] = True
        ids = np.flatnonzero(used)
        if len(ids) < hi - lo:
            renumber = np.cumsum(used) - 1
            spans = rasterize.Spans(np.take(renumber, spans.row_tri), spans.py, spans.first_x, spans.run)
            ids += lo
        else:
            ids = slice(lo, hi)       # every one (the set-up dropped those holding no centre)
        take = lambda v: v[ids] if isinstance(ids, slice) else np.take(v, ids, axis=0)   # noqa: E731
        win_u = take(win)
        vals_u = _corner_values(values_t, take(tris.corner_vertex), transposed=True) if shading else None
        # the depth plane and the shading's set up together: each triangle's terms once
        depth_planes, planes = shade.depth_and_fragment_planes(outs, win_u, vals_u)
        piece = _Piece(depth_planes=depth_planes, rank=depth.key_ranks(take(order_tri), draw.obj.depth_func))
        if shading:
            piece.window, piece.values, piece.front, piece.planes = win_u, vals_u, take(tris.front), planes
            if pass_buffers is not None:
                piece.face = a + take(source)
        t = _lap(timings, "depth", t)
        order, bands = row_bands(spans, fb.height)
        laps = []

        def band(s0, s1):
            part = spans.take(order[s0:s1])
            laps.append(_draw_band(fb, draw, prep, outs, slots, piece, part, pass_buffers, object_id))

        parallel.run_blocks(band, bands)
        # stage times summed over the threads (their wall time with one thread)
        for lap in laps:
            for stage, secs in lap.items():
                timings[stage] = timings.get(stage, 0.0) + secs
        t = time.perf_counter()


class _Piece:
    """What every band of a piece reads: its covering triangles' depth planes and ranks,
    and (when shading) their corners, values, facing, shading planes and faces."""

    def __init__(self, depth_planes, rank):
        self.depth_planes, self.rank = depth_planes, rank
        self.window = self.values = self.front = self.planes = self.face = None


def row_bands(spans, height: int) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The spans in row order, grouped in bands of whole image rows, about equal in
    fragments, as many as the threads can use (one with one thread): (order, ranges), the
    span indices in row order and each band's s0..s1 in them. A pixel is in one band, so the
    bands are depth-tested and shaded apart, in any order, on any thread, to the same image;
    in row order a block's fragments read and write a few rows of the frame buffer, which
    stay in the cache, not rows all over its band."""
    n = spans.fragments()
    k = min(parallel.threads() * BANDS_PER_THREAD, n // BAND_MIN_FRAGMENTS, 255)
    # stable: within a row the spans keep their order (any order gives the same image)
    order = np.argsort(spans.py.astype(np.uint16) if height <= 1 << 16 else spans.py, kind="stable")
    if k <= 1:
        return order, [(0, len(spans))]
    per_row = np.bincount(spans.py, weights=spans.run, minlength=height)
    cuts = np.searchsorted(np.cumsum(per_row), np.arange(1, k) * (n / k), side="left")
    # band b: rows cuts[b - 1] <= py < cuts[b]
    starts = np.searchsorted(np.take(spans.py, order), cuts, side="left").tolist()
    return order, [(s0, s1) for s0, s1 in zip([0, *starts], [*starts, len(spans)]) if s1 > s0]


def _draw_band(fb, draw, prep, outs, slots, piece, spans, pass_buffers, object_id) -> dict:
    """Depth test and shade the fragments of ``spans`` (one band of a piece), in blocks of
    about parallel.BLOCK_FRAGMENTS fragments (whole spans): each block's arrays stay in the
    cache. Returns the seconds spent per stage."""
    laps: dict = {}
    t = time.perf_counter()
    shared = parallel.shared()
    cum = np.cumsum(spans.run)
    n = int(cum[-1])
    # blocks about equal in fragments (no small remainder), of at most BLOCK_FRAGMENTS, or
    # SHARED_BLOCK_FACTOR times that beside other threads: each NumPy call of a block that
    # waits for the GIL costs a sleep and a wake-up, so fewer, longer calls pay for the
    # cache misses
    per = parallel.BLOCK_FRAGMENTS * (parallel.SHARED_BLOCK_FACTOR if shared else 1)
    k = -(-n // per)
    cuts = np.searchsorted(cum, np.arange(1, k) * (n / k), side="left") + 1
    rows = [0, *cuts.tolist(), len(spans)]
    # per span, what fragment f of the band (counted over the band's spans) adds to its x and
    # to its pixel: the span's first pixel minus its first fragment
    x_off = spans.first_x - (cum - spans.run)
    pixel_off = spans.py * fb.width + x_off
    x_off_f, py_f = x_off.astype(np.float64), spans.py.astype(np.float64)
    # the fragments' triangles and rows only where a stage reads them per fragment (the
    # passes; ``fragment_colors`` expands its triangles itself when it needs them)
    per_fragment = pass_buffers is not None
    for r0, r1 in zip(rows, rows[1:]):
        if r1 <= r0:
            continue
        f0 = int(cum[r0 - 1]) if r0 else 0
        m = int(cum[r1 - 1]) - f0
        run = spans.run[r0:r1]
        if shared or m < SHORT_RUNS * (r1 - r0):
            # np.repeat holds the GIL throughout: one repeat, of the span index, then gathers
            # (and the shading's per-span values through the same index: Runs.index). Short
            # spans take this way on one thread too (a repeat costs a few ns a span): the
            # index made once serves the depth plane and every shading channel
            span = np.repeat(np.arange(r1 - r0), run)
            # in range by construction: "wrap" changes nothing and costs less than the check
            expand = lambda v: np.take(v, span, mode="wrap")      # noqa: E731
        else:
            span = None
            expand = lambda v: np.repeat(v, run)     # noqa: E731
        # the block's fragment numbers made per block, in the cache (a band's, sliced, are
        # read back from memory at 1024²-2048²: +2 ms rasterizing at 2048²)
        pixel = expand(pixel_off[r0:r1])
        pixel += np.arange(f0, f0 + m, dtype=np.int64)
        fx = expand(x_off_f[r0:r1])
        fx += np.arange(f0, f0 + m, dtype=np.float64)
        tri, fy = (expand(spans.row_tri[r0:r1]), expand(py_f[r0:r1])) if per_fragment else (None, None)
        t = _lap(laps, "rasterize", t)
        runs = Runs(spans.row_tri[r0:r1], py_f[r0:r1], run, span)
        zq = depth.quantize(evaluate_runs(piece.depth_planes, runs, fx)[:, 0])
        if fb.collect is not None:
            # blended or cut out: every fragment shaded, depth-tested and blended after the draw
            cols: dict = {}
            rgb = shade.fragment_colors(draw, prep, outs, slots, piece.window, piece.values, piece.front,
                                        tri, fx, fy, planes=piece.planes, runs=runs, columns=cols)
            alpha = blend.fragment_alpha(draw.obj, slots, cols, m)
            fb.collect.append((pixel, expand(np.take(piece.rank, runs.tri)), zq,
                               np.concatenate([np.broadcast_to(rgb, (m, 3)), alpha[:, None]], axis=1)))
            t = _lap(laps, "shade", t)
            continue
        # each span's rank, expanded: the same keys as the fragments' triangles' ranks
        key = depth.fragment_keys(zq, expand(np.take(piece.rank, runs.tri)), out=zq)
        visible = depth.resolve_keys(pixel, key, fb.depth.keys, shared)
        del zq, key
        t = _lap(laps, "depth", t)
        if piece.window is None or len(visible) == 0:
            continue
        if len(visible) < m:
            fx, pixel = np.take(fx, visible), np.take(pixel, visible)
            if per_fragment:
                tri, fy = np.take(tri, visible), np.take(fy, visible)
            # the visible fragments of each span (visible is ascending)
            runs = Runs(runs.tri, runs.y, np.diff(np.searchsorted(visible, np.cumsum(run)), prepend=0),
                        None if span is None else np.take(span, visible))
        colors = shade.fragment_colors(draw, prep, outs, slots, piece.window, piece.values, piece.front,
                                       tri, fx, fy, planes=piece.planes, runs=runs)
        write_colors(fb, pixel, colors)
        if pass_buffers is not None:
            passes_mod.write_fragments(pass_buffers, outs, piece.window, piece.values, tri, pixel, fx, fy,
                                       object_id, np.take(piece.face, tri))
        t = _lap(laps, "shade", t)
    return laps


def _program_fragments(fb, draw, prep, outs, slots, win, vals, front, frags, zq, pixel, order, program,
                       timings, t, shading=None) -> float:
    """Depth test and fragment shader of the CPU model on one piece of a draw (its triangles'
    ``win``, ``vals``, ``front``). A shader that can discard runs before the depth test (a
    discarded fragment writes no depth, so a farther one may win the pixel); one that cannot
    runs on the visible fragments only, as the hand-written path does, later, with the other
    pieces' (``shading``, a ``_ProgramShading``; None: now)."""
    rank = depth.key_ranks(order, draw.obj.depth_func)

    def shade_batch(f):
        return program.fragment(draw, prep, outs, slots, win, vals, front, frags.tri[f], frags.x[f],
                                frags.y[f])
    if fb.collect is not None:
        # blended or cut out: every fragment shaded, depth-tested and blended after the draw
        for i in range(0, len(pixel), FRAGMENTS_PER_BATCH):
            f = np.arange(i, min(len(pixel), i + FRAGMENTS_PER_BATCH))
            rgba, killed = shade_batch(f)
            f, rgba = f[~killed], rgba[~killed]
            fb.collect.append((pixel[f], rank[f], zq[f], rgba.astype(F32, copy=False)))
        return _lap(timings, "shade", t)
    key = depth.fragment_keys(zq, rank)
    if program.discards:
        n = len(pixel)
        rgba = np.empty((n, 4), F32)
        kept = np.empty(n, bool)
        for i in range(0, n, FRAGMENTS_PER_BATCH):
            f = np.arange(i, min(n, i + FRAGMENTS_PER_BATCH))
            rgba[f], killed = shade_batch(f)
            kept[f] = ~killed
        sel = np.flatnonzero(kept)
        visible = sel[depth.resolve_keys(pixel[sel], key[sel], fb.depth.keys)]
        if not prep.depth_only and len(visible):
            write_colors(fb, pixel[visible], rgba[visible])
        return _lap(timings, "shade", t)
    visible = depth.resolve_keys(pixel, key, fb.depth.keys)
    t = _lap(timings, "depth", t)
    if not prep.depth_only and len(visible):
        for f in (visible[i:i + FRAGMENTS_PER_BATCH] for i in range(0, len(visible), FRAGMENTS_PER_BATCH)):
            if shading is not None:
                shading.add(win, vals, front, frags.tri[f], frags.x[f], frags.y[f], pixel[f], timings)
                continue
            rgba, _ = shade_batch(f)
            write_colors(fb, pixel[f], rgba)
    return _lap(timings, "shade", t)


class _ProgramShading:
    """The visible fragments of a draw's pieces, depth-tested, waiting to be shaded by the CPU
    model in one run of the fragment shader (``ProgramModel.fragments``) of up to
    FRAGMENTS_PER_BATCH fragments: a run's fixed cost (~5 ms of Python for the stock Phong
    shader) was paid per piece, three pieces a frame for 100k triangles at 512². Their colours
    are written piece after piece, in the order they were depth-tested, so a pixel a later
    piece won takes its colour; a colour is read by nothing before (a blended draw and a
    shader that discards do not come here)."""

    def __init__(self, fb, draw, prep, outs, slots, program):
        self.fb, self.draw, self.prep, self.outs, self.slots, self.program = fb, draw, prep, outs, slots, program
        self.batches, self.pixels, self.n = [], [], 0

    def add(self, win, vals, front, tri, x, y, pixel, timings):
        if self.n + len(tri) > FRAGMENTS_PER_BATCH:
            self.flush(timings)
        self.batches.append((win, vals, front, tri, x, y))
        self.pixels.append(pixel)
        self.n += len(tri)

    def flush(self, timings):
        if not self.batches:
            return
        t = time.perf_counter()
        rgba, _ = self.program.fragments(self.draw, self.prep, self.outs, self.slots, self.batches)
        a = 0
        for pixel in self.pixels:
            write_colors(self.fb, pixel, rgba[a:a + len(pixel)])
            a += len(pixel)
        self.batches, self.pixels, self.n = [], [], 0
        _lap(timings, "shade", t)


def write_colors(fb, pixel: np.ndarray, colors: np.ndarray) -> None:
    """The float colours of fragments into their pixels: (n, 3) RGB with alpha 255 (the
    hand-written shading), or (n, 4) RGBA as the CPU model's shader wrote it."""
    if colors.shape[1] == 3:
        fb.rgba[pixel] = output.pack_rgba(colors, alpha=255)
    else:
        fb.rgba[pixel] = output.quantize_color(colors).view(np.uint32)[:, 0]


def depth_inputs(win_p: np.ndarray, frags, order_tri: np.ndarray, width: int):
    """(zq, pixel, order) per fragment of a piece: the quantised window depth (screen-linear
    plane of z), the flat pixel index and the draw order, in blocks over the threads."""
    planes = plane_setup(win_p, win_p[:, :, 2:3])
    n = len(frags)
    zq, pixel, order = (np.empty(n, np.int64) for _ in range(3))

    def block(a, b):
        tri = frags.tri[a:b]
        zq[a:b] = depth.quantize(evaluate(planes, tri, frags.x[a:b], frags.y[a:b])[:, 0])
        np.multiply(frags.y[a:b], width, out=pixel[a:b])
        pixel[a:b] += frags.x[a:b]
        np.take(order_tri, tri, out=order[a:b])

    parallel.run_blocks(block, parallel.fragment_blocks(n, parallel.BLOCK_FRAGMENTS))
    return zq, pixel, order


def _corner_values(vertex_values: np.ndarray, corner_vertex: np.ndarray, transposed: bool = False) -> np.ndarray:
    """(V, K) values per vertex (or (K, V) when ``transposed``), (T, 3) vertex per corner ->
    (T, 3, K), a view of a (K, 3, T) block so the plane set-up reads each channel contiguously."""
    values_t = vertex_values if transposed else np.ascontiguousarray(vertex_values.T)
    return np.take(values_t, corner_vertex.T, axis=1).transpose(2, 1, 0)


def _gib(nbytes: int) -> str:
    return f"{nbytes / 2**30:.2f}"


def _lap(timings: dict, stage: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings[stage] = timings.get(stage, 0.0) + t1 - t0
    return t1


# Whether the shipped shaders run as their CPU model too (True) or as the hand-written model
# (False); both give the same bits (tests/test_glsl_model.py), the hand-written one in less
# time (benchmarks/glsl_model.py).
STOCK_RUNS_GLSL = False


def uses_glsl(shaders) -> bool:
    """Whether a render with ``shaders`` (a directory, or None) runs the CPU model of the GLSL:
    a shader directory given or in $GLPIPE_SHADERS, else ``STOCK_RUNS_GLSL``."""
    return bool(shaders or os.environ.get("GLPIPE_SHADERS")) or STOCK_RUNS_GLSL


def render(scene: Scene, width: int | None = None, height: int | None = None,
           depth_only: bool = False, passes=(), samples: int | None = None, shaders=None,
           msaa_depth: str = "center") -> Frame:
    """Render ``scene`` with the NumPy pipeline. Returns a ``Frame`` like the GL path's
    (``passes``: see ``reference.passes``); the options are ``glpipe.request.RenderRequest``'s
    (``render_request`` draws one).

    shaders: a directory of GLSL files (None: $GLPIPE_SHADERS, else the shipped ones); with
    one given, the vertex and fragment stages are the CPU model of those shaders
    (``reference.glsl``).

    samples: multisample anti-aliasing, 1, 2 or 4 samples per pixel (None: the scene's);
    the colour is resolved, the depth as ``msaa_depth`` says (see ``msaa``); passes come from
    a single-sample render."""
    return render_request(RenderRequest(scene, width, height, backend="reference", depth_only=depth_only,
                                        passes=passes, samples=samples, shaders=shaders, msaa_depth=msaa_depth))


def render_request(request: RenderRequest) -> Frame:
    """Render ``request`` (a checked ``glpipe.request.RenderRequest``) with the NumPy pipeline."""
    tune_allocator()
    scene, width, height = request.scene, request.width, request.height
    depth_only, passes, samples, shaders = request.depth_only, request.passes, request.samples, request.shaders
    glsl = uses_glsl(shaders)
    if glsl and (samples > 1 or passes):
        raise UsageError("the reference's CPU model of edited shaders draws single-sample colour and "
                         "depth only: render it with samples=1 and no passes (the GL backends do both)")
    if samples > 1:
        if passes or request.msaa_depth == "center":
            return draw_with_centres(request, render_request)
        read = msaa.resolve_nearest if request.msaa_depth == "nearest" else msaa.resolve
        color, depth_img, timings = _render_samples(scene, width, height, depth_only, samples, read)
        return Frame(color, depth_img, "reference", RENDERER, scene.camera.near, scene.camera.far, timings,
                     projection=scene.camera.projection, subpixel_bits=rasterize.SUBPIXEL_BITS,
                     samples=samples, sample_positions=msaa.SAMPLE_POSITIONS[samples],
                     msaa_depth=request.msaa_depth)
    timings: dict = {}
    prep = prepare(scene, width, height, depth_only)
    try:
        pass_buffers = passes_mod.PassBuffers(prep.width * prep.height, passes) if passes else None
        if pass_buffers is None and not glsl and processes.wanted(prep.width, prep.height):
            fb = processes.draw_frame_in_bands(scene, prep, depth_only, timings)
        else:
            fb = FrameBuffer(prep)
            draw_frame(fb, prep, scene, depth_only, shaders, timings, pass_buffers)
        t = time.perf_counter()
        color, depth_img = output.resolve(fb)
    except MemoryError:
        # the estimate passed, yet an allocation failed (another process took the memory,
        # a huge mesh): a message, not a traceback
        avail = available_memory()
        left = f"; {_gib(avail[0])} GiB of {avail[1]} left" if avail else ""
        raise BackendError(f"the {prep.width}x{prep.height} reference render ran out of memory{left}; "
                           "render a smaller image or free memory") from None
    _lap(timings, "output", t)
    fields = pass_buffers.resolve(prep.width, prep.height) if pass_buffers is not None else {}
    return Frame(color, depth_img, "reference", RENDERER, scene.camera.near, scene.camera.far, timings,
                 projection=scene.camera.projection, subpixel_bits=rasterize.SUBPIXEL_BITS, samples=1,
                 **fields)


def draw_frame(fb: FrameBuffer, prep: Prepared, scene: Scene, depth_only: bool, shaders, timings: dict,
               pass_buffers=None) -> None:
    """Every object of a single-sample render into ``fb``, in draw order: the whole frame, or
    in a process drawing one band of it (``reference.processes``, rasterize.ROW_BAND set),
    that band's rows, the same code either way."""
    glsl = uses_glsl(shaders)
    order_base = 0
    for object_id in blending.draw_order(scene, prep):
        draw = prep.draws[object_id]
        if depth_only and not _depth_only_draws(draw, glsl):
            continue
        program = None
        if glsl and draw.obj.mesh.n_faces:
            from .glsl import program_model
            program = program_model(draw, prep, texture_slots(draw.obj), shaders)
        order_base += draw_object(fb, draw, prep, order_base, timings, pass_buffers, object_id, program)


def _depth_only_draws(draw, glsl: bool) -> bool:
    """Whether a depth-only render draws the object (its fragments write depth): not when it
    writes none, nor when its alpha, the same for every fragment, is below its cutoff."""
    obj = draw.obj
    if not obj.depth_write:
        return False
    if obj.alpha_cutoff == 0:
        return True
    slots = texture_slots(obj)
    if glsl or not blend.alpha_is_uniform(obj, slots):
        raise UsageError("a depth-only reference render of a cut-out object whose alpha comes from a "
                         "texture (or from edited shaders) is not modelled: render the colour too "
                         "(depth_only=False), whose depth is the same")
    return not np.float32(obj.material.opacity) < np.float32(obj.alpha_cutoff)


def _render_samples(scene, width, height, depth_only, samples, read):
    tune_allocator()
    timings: dict = {}
    prep = prepare(scene, width, height, depth_only)
    need = prep.width * prep.height * samples * BYTES_PER_SAMPLE
    fb = msaa.SampleFrameBuffer(prep, samples, BYTES_PER_SAMPLE, room_for(need))
    order_base = 0
    for object_id in blending.draw_order(scene, prep):
        draw = prep.draws[object_id]
        if depth_only and not _depth_only_draws(draw, False):
            continue
        order_base += draw_object(fb, draw, prep, order_base, timings)
    t = time.perf_counter()
    color, depth_img = read(fb)
    _lap(timings, "output", t)
    return color, depth_img, timings


def render_samples(scene: Scene, width: int | None = None, height: int | None = None,
                   samples: int | None = None, depth_only: bool = False):
    """The unresolved sample buffers of a multisample render: (S, H, W, 4) uint8 colour and
    (S, H, W) float32 depth, top row first (``glpipe.gl.renderer.render_samples`` reads
    the same from the driver)."""
    samples = check_samples(scene.samples if samples is None else samples)
    blending.check_samples(scene, samples)
    if samples == 1:
        frame = render(scene, width, height, depth_only, samples=1)
        return frame.color[None], frame.depth[None]
    color, depth_img, _ = _render_samples(scene, width, height, depth_only, samples, msaa.sample_images)
    return color, depth_img
