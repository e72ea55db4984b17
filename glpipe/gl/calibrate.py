"""Measure the GL driver's CPU-dependent arithmetic once, so the reference follows it.

llvmpipe fuses ``a*b + c`` (LLVM's ``llvm.fmuladd``) where the CPU has FMA3 and llvmpipe may use
it, and multiplies and adds otherwise (``glpipe.reference.driver``). A depth-only frame of random
triangles tells which: its window depths are interpolated with two such multiply-adds per
fragment, after a viewport transform with one per vertex, and match the reference's bit for bit
under one of the two choices only (a few hundred of the frame's depths move by a unit of the
24-bit buffer between them). ``ensure`` runs it at a context's first render and hands the
result to ``glpipe.reference.driver.use_measured``; without a match (another driver) the
reference keeps its prediction and the measurement says so.
"""
from __future__ import annotations

import threading

import numpy as np

from glpipe.reference import driver

_lock = threading.Lock()
_done: dict = {}          # renderer -> Arithmetic (or the prediction, where neither matched)
SIZE = (64, 48)


def _scene():
    from glpipe.scene.model import Camera, Light, Material, Mesh, Object, Scene
    rng = np.random.default_rng(20261225)
    n = 60
    centres = rng.uniform(-1.2, 1.2, (n, 1, 3)) * np.array([1, 0.8, 1.5])
    corners = (centres + rng.normal(0, 0.45, (n, 3, 3))).reshape(-1, 3).astype(np.float32)
    mesh = Mesh.from_arrays(corners, np.arange(3 * n).reshape(n, 3), closed=False)
    return Scene(objects=[Object(mesh, Material(), shading="flat")], lights=[Light(direction=(0, 0, 1))],
                 camera=Camera(eye=(0.3, 0.4, 4.0), target=(0, 0, 0), near=1.0, far=9.0),
                 name="glpipe-calibration")


def measure(render_gl) -> tuple[driver.Arithmetic | None, dict]:
    """render_gl(scene, width, height) -> a depth-only GL Frame. Returns (the choice whose
    reference depths equal the driver's bit for bit, or None; {fused: differing depths})."""
    from glpipe.reference.render import render as reference_render
    scene = _scene()
    gl = render_gl(scene, *SIZE)
    counts = {}
    for fused in (True, False):
        with driver.using(driver.Arithmetic(fused, "calibration")):
            ref = reference_render(scene, *SIZE, depth_only=True)
        counts[fused] = int((gl.depth.view(np.uint32) != ref.depth.view(np.uint32)).sum())
    hits = [f for f, c in counts.items() if c == 0]
    bits = driver.vector_bits_of(gl.renderer) or driver.predicted().vector_bits
    return (driver.Arithmetic(hits[0], f"measured on {gl.renderer}", bits) if len(hits) == 1 else None), counts


def ensure(context) -> driver.Arithmetic:
    """The arithmetic of ``context``'s driver, measured at its first call for a renderer string
    (other threads wait for it), and made the reference's (``driver.use_measured``)."""
    renderer = context.renderer
    got = _done.get(renderer)
    if got is not None:
        return got
    with _lock:
        got = _done.get(renderer)
        if got is not None:
            return got
        from . import renderer as gl_renderer
        _done[renderer] = driver.predicted()      # the measuring render itself must not recurse
        found, counts = measure(lambda s, w, h: gl_renderer.render(s, w, h, context=context, depth_only=True))
        if found is None:
            got = driver.Arithmetic(driver.predicted().fused,
                                    f"{driver.predicted().source}; measured on {renderer}: neither "
                                    f"choice matches (differing depths {counts})",
                                    driver.vector_bits_of(renderer) or driver.predicted().vector_bits)
        else:
            got = found
        driver.use_measured(renderer, got)
        _done[renderer] = got
        return got
