"""The reference renderer: the pipeline stage by stage, in NumPy.

Same signature and output as the GL path (``glpipe.gl.renderer.render``):
``render(scene, width=None, height=None) -> Frame``.
"""
from __future__ import annotations

import time

import numpy as np

from glpipe.frame import Frame
from glpipe.prepare import DrawCall, Prepared, prepare, texture_slots
from glpipe.scene import Scene

from . import clip, depth, output, rasterize, shade, transform
from .interpolate import interpolate

F32 = np.float32
RENDERER = "glpipe reference (NumPy)"


class FrameBuffer:
    """Colour (H*W, 3) float32, coverage mask and the 24-bit depth buffer, row 0 = bottom."""

    def __init__(self, prep: Prepared):
        n = prep.width * prep.height
        self.width, self.height = prep.width, prep.height
        self.color = np.broadcast_to(prep.background, (n, 3)).astype(F32)
        self.drawn = np.zeros(n, bool)
        self.zbuf = np.full(n, depth.DEPTH_MAX, np.int64)   # cleared to 1.0


def draw_object(fb: FrameBuffer, draw: DrawCall, prep: Prepared, order_base: int, timings: dict) -> int:
    """Run one object through the pipeline into ``fb``; returns how many triangles it had."""
    mesh = draw.obj.mesh
    t = time.perf_counter()
    slots = texture_slots(draw.obj)
    pos, nrm, _tex = mesh.corners()
    verts = transform.vertex_stage(pos, nrm, draw.modelview, draw.projection, draw.normal_matrix)
    T = mesh.n_faces
    outs = shade.vertex_outputs(draw, prep, verts, mesh, slots)
    values = outs.values.reshape(T, 3, -1)
    if outs.flat.any():
        # the provoking (first) vertex's flat values on every corner survive clipping unchanged
        values = values.copy()
        values[:, :, outs.flat] = values[:, :1, outs.flat]
    t = _lap(timings, "vertex", t)
    clipped = clip.clip_triangles(verts.pos_clip.reshape(T, 3, 4), values, linear=outs.linear)
    window = transform.viewport_transform(clipped.pos_clip, fb.width, fb.height, clipped.made)
    t = _lap(timings, "clip", t)
    tris = rasterize.setup(window, fb.width, fb.height, draw.obj.cull)
    frags = rasterize.coverage(tris)
    t = _lap(timings, "rasterize", t)
    win = tris.window
    z = interpolate(win, win[:, :, 2:3], frags.tri, frags.x, frags.y, perspective=False)[:, 0]
    pixel = frags.y * fb.width + frags.x
    order = order_base + clipped.source[tris.source[frags.tri]]
    visible = depth.resolve(pixel, depth.quantize(z), order, fb.zbuf, draw.obj.depth_func)
    t = _lap(timings, "depth", t)
    if not prep.depth_only and len(visible):
        vals = clipped.values[tris.source[:, None], tris.corners]
        f = visible
        fb.color[pixel[f]] = shade.fragment_colors(draw, prep, outs, slots, win, vals, tris.front,
                                                   frags.tri[f], frags.x[f], frags.y[f])
    if not prep.depth_only:
        fb.drawn[pixel[visible]] = True
    _lap(timings, "shade", t)
    return T


def _lap(timings: dict, stage: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings[stage] = timings.get(stage, 0.0) + t1 - t0
    return t1


def render(scene: Scene, width: int | None = None, height: int | None = None,
           depth_only: bool = False) -> Frame:
    """Render ``scene`` with the NumPy pipeline. Returns a ``Frame`` like the GL path's."""
    timings: dict = {}
    prep = prepare(scene, width, height, depth_only)
    fb = FrameBuffer(prep)
    order_base = 0
    for draw in prep.draws:
        order_base += draw_object(fb, draw, prep, order_base, timings) * 4
    t = time.perf_counter()
    color, depth_img = output.resolve(fb)
    _lap(timings, "output", t)
    return Frame(color, depth_img, "reference", RENDERER, scene.camera.near, scene.camera.far, timings)
