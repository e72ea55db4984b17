"""The reference renderer: the pipeline stage by stage, in NumPy.

Same signature and output as the GL path (``glpipe.gl.renderer.render``):
``render(scene, width=None, height=None) -> Frame``.
"""
from __future__ import annotations

import os
import time

import numpy as np

from glpipe.errors import BackendError
from glpipe.frame import Frame
from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import DrawCall, Prepared, prepare, texture_slots
from glpipe.scene.model import Scene

from . import clip, depth, output, rasterize, shade, transform
from .interpolate import interpolate

F32 = np.float32
RENDERER = "glpipe reference (NumPy)"


# Bytes per pixel the reference holds at once: packed RGBA8 colour, int64 depth, the
# per-draw depth-resolve keys, the float32 depth image, plus slack for a chunk's fragments.
BYTES_PER_PIXEL = 4 + 8 + 8 + 4 + 24


def _available_memory() -> int | None:
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


class FrameBuffer:
    """The colour buffer, RGBA8 packed in one uint32 per pixel (alpha 0 until a fragment
    is written), and the 24-bit depth buffer (H*W,) int64; row 0 = bottom."""

    def __init__(self, prep: Prepared):
        n = prep.width * prep.height
        need = n * BYTES_PER_PIXEL
        avail = _available_memory()
        if avail is not None and need > avail:
            raise BackendError(f"a {prep.width}x{prep.height} reference render needs about "
                               f"{need / 2**30:.1f} GiB, more than the {avail / 2**30:.1f} GiB of free "
                               "memory; render a smaller image")
        self.width, self.height = prep.width, prep.height
        background = output.pack_rgba(np.asarray(prep.background, F32)[None], alpha=0)
        self.rgba = np.full(n, background[0], np.uint32)
        self.zbuf = np.full(n, depth.DEPTH_MAX, np.int64)   # cleared to 1.0


# Faces per chunk: an object is clipped, rasterized, depth-tested and shaded this many
# faces at a time, in draw order, which bounds memory whatever the mesh size. A chunk
# costs roughly 3 corners x (4 + K) floats x a handful of temporaries per face plus
# its fragments; 2^17 faces stays near 200 MB for the widest (textured Phong) layout.
FACES_PER_CHUNK = 1 << 17


def draw_object(fb: FrameBuffer, draw: DrawCall, prep: Prepared, order_base: int, timings: dict,
                program=None) -> int:
    """Run one object through the pipeline into ``fb``; returns how many triangles it had.

    program: the CPU model of the object's shaders (``glsl.ProgramModel``) as the programmable
    stages, or None for the hand-written model of the stock shaders (``transform``, ``shade``)."""
    mesh = draw.obj.mesh
    t = time.perf_counter()
    slots = texture_slots(draw.obj)
    vin = vertex_input(mesh)
    if program is None:
        verts = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        outs = shade.vertex_outputs(draw, prep, verts, vin, mesh, slots)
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
    fixed_vertex = rasterize.vertex_fixed(window_vertex)
    per_vertex = (codes, window_vertex, fixed_vertex)
    t = _lap(timings, "vertex", t)
    T = mesh.n_faces
    for a in range(0, T, FACES_PER_CHUNK):
        b = min(T, a + FACES_PER_CHUNK)
        _draw_faces(fb, draw, prep, outs, slots, verts, per_vertex, a, b, order_base, timings,
                    None if float_cull is None else float_cull[a:b], program)
    return T


# Visible fragments shaded at a time: bounds memory when a few triangles cover a big image.
FRAGMENTS_PER_BATCH = 1 << 20


def _draw_faces(fb, draw, prep, outs, slots, verts, per_vertex, a, b, order_base, timings, float_cull=None,
                program=None):
    """Faces a..b of one object: clip, rasterize, depth test, shade. float_cull: (b - a,)
    bool, the faces the driver also culls by their float area (``rasterize.setup``)."""
    t = time.perf_counter()
    codes, window_vertex, fixed_vertex = per_vertex
    cv = outs.corner_vertex[3 * a:3 * b].reshape(b - a, 3)
    if not codes.any() or not np.take(codes, cv).any():
        # nothing to clip: corners straight from the distinct vertices
        t = _lap(timings, "clip", t)
        tris = rasterize.setup(window_vertex, fb.width, fb.height, draw.obj.cull, corner_vertex=cv,
                               fixed=fixed_vertex, float_cull=float_cull)
        source = tris.source
        vertex_values = outs.unique
    else:
        values = outs.corners(a, b)
        if outs.flat.any():
            # the provoking (first) vertex's flat values on every corner survive clipping unchanged
            values[:, :, outs.flat] = values[:, :1, outs.flat]
        clipped = clip.clip_triangles(verts.pos_clip[cv], values)
        window = transform.viewport_transform(clipped.pos_clip, fb.width, fb.height, clipped.made)
        t = _lap(timings, "clip", t)
        tris = rasterize.setup(window, fb.width, fb.height, draw.obj.cull,
                               float_cull=None if float_cull is None else float_cull[clipped.source])
        source = clipped.source[tris.source]
        vertex_values = clipped.values.reshape(-1, clipped.values.shape[2])
    frags = rasterize.coverage(tris)
    t = _lap(timings, "rasterize", t)
    win = tris.window
    z = interpolate(win, win[:, :, 2:3], frags.tri, frags.x, frags.y, perspective=False)[:, 0]
    pixel = frags.y * fb.width + frags.x
    order = np.take(order_base + a + source, frags.tri)
    if program is not None:
        _program_fragments(fb, draw, prep, outs, slots, tris, vertex_values, frags, z, pixel, order,
                           program, timings, t)
        return
    visible = depth.resolve(pixel, depth.quantize(z), order, fb.zbuf, draw.obj.depth_func)
    t = _lap(timings, "depth", t)
    if not prep.depth_only and len(visible):
        vals = _corner_values(vertex_values, tris.corner_vertex)
        for f in (visible[i:i + FRAGMENTS_PER_BATCH] for i in range(0, len(visible), FRAGMENTS_PER_BATCH)):
            colors = shade.fragment_colors(draw, prep, outs, slots, win, vals, tris.front,
                                           frags.tri[f], frags.x[f], frags.y[f])
            fb.rgba[pixel[f]] = output.pack_rgba(colors, alpha=255)
    _lap(timings, "shade", t)


def _program_fragments(fb, draw, prep, outs, slots, tris, vertex_values, frags, z, pixel, order, program,
                       timings, t):
    """Depth test and fragment shader of the CPU model. A shader that can discard runs before
    the depth test (a discarded fragment writes no depth, so a farther one may win the pixel);
    one that cannot runs on the visible fragments only, as the hand-written path does."""
    win = tris.window
    vals = _corner_values(vertex_values, tris.corner_vertex)
    zq = depth.quantize(z)

    def shade_batch(f):
        return program.fragment(draw, prep, outs, slots, win, vals, tris.front, frags.tri[f], frags.x[f],
                                frags.y[f])
    if program.discards:
        n = len(pixel)
        rgba = np.empty((n, 4), F32)
        kept = np.empty(n, bool)
        for i in range(0, n, FRAGMENTS_PER_BATCH):
            f = np.arange(i, min(n, i + FRAGMENTS_PER_BATCH))
            rgba[f], killed = shade_batch(f)
            kept[f] = ~killed
        sel = np.flatnonzero(kept)
        visible = sel[depth.resolve(pixel[sel], zq[sel], order[sel], fb.zbuf, draw.obj.depth_func)]
        if not prep.depth_only and len(visible):
            fb.rgba[pixel[visible]] = output.quantize_color(rgba[visible]).view(np.uint32)[:, 0]
        _lap(timings, "shade", t)
        return
    visible = depth.resolve(pixel, zq, order, fb.zbuf, draw.obj.depth_func)
    t = _lap(timings, "depth", t)
    if not prep.depth_only and len(visible):
        for f in (visible[i:i + FRAGMENTS_PER_BATCH] for i in range(0, len(visible), FRAGMENTS_PER_BATCH)):
            rgba, _ = shade_batch(f)
            fb.rgba[pixel[f]] = output.quantize_color(rgba).view(np.uint32)[:, 0]
    _lap(timings, "shade", t)


def _corner_values(vertex_values: np.ndarray, corner_vertex: np.ndarray) -> np.ndarray:
    """(V, K) values per vertex, (T, 3) vertex per corner -> (T, 3, K), a view of a
    (K, 3, T) block so the plane set-up reads each channel contiguously."""
    return np.take(np.ascontiguousarray(vertex_values.T), corner_vertex.T, axis=1).transpose(2, 1, 0)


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
           depth_only: bool = False, shaders=None) -> Frame:
    """Render ``scene`` with the NumPy pipeline. Returns a ``Frame`` like the GL path's.

    shaders: a directory of GLSL files (None: $GLPIPE_SHADERS, else the shipped ones); with
    one given, the vertex and fragment stages are the CPU model of those shaders
    (``reference.glsl``)."""
    timings: dict = {}
    prep = prepare(scene, width, height, depth_only)
    fb = FrameBuffer(prep)
    order_base = 0
    glsl = uses_glsl(shaders)
    for draw in prep.draws:
        program = None
        if glsl and draw.obj.mesh.n_faces:
            from .glsl import program_model
            program = program_model(draw, prep, texture_slots(draw.obj), shaders)
        order_base += draw_object(fb, draw, prep, order_base, timings, program)
    t = time.perf_counter()
    color, depth_img = output.resolve(fb)
    _lap(timings, "output", t)
    return Frame(color, depth_img, "reference", RENDERER, scene.camera.near, scene.camera.far, timings)
