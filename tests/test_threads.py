"""Rendering from several threads at once (thread pools in web servers, data loaders): every
backend gives the single-threaded images, bit for bit, and a failure says what the threads did."""
from __future__ import annotations

import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import glpipe
from conftest import ROOT
from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
from glpipe.scene import primitives

THREADS, RENDERS, SIZE = 4, 25, 48


def _scenes():
    """Three scenes drawn with different programs, meshes and textures."""
    return [
        Scene(objects=[Object(primitives.torus(12, 8), MATERIAL_PRESETS["shiny"], shading="phong"),
                       Object(primitives.cube(), MATERIAL_PRESETS["plastic"], shading="gouraud")],
              lights=[Light(position=(2, 3, 4))], camera=Camera(eye=(0, 1, 3))),
        Scene(objects=[Object(primitives.plane(2), MATERIAL_PRESETS["matte"], shading="phong",
                              textures=[Texture("checker", scale=(4, 4))])],
              lights=[Light(direction=(-1, -2, -1)), Light(position=(0, 2, 1), spot_direction=(0, -1, 0),
                                                            spot_cutoff=40.0)],
              camera=Camera(eye=(0, 1.5, 2))),
        Scene(objects=[Object(primitives.sphere(10, 6), MATERIAL_PRESETS["plastic"], shading="flat")],
              lights=[Light(position=(-2, 1, 3))], camera=Camera(eye=(0.5, 0, 3))),
    ]


@pytest.mark.parametrize("backend", ["egl", "osmesa", "reference"])
def test_four_threads_render_the_single_threaded_images(backend, gl_context):
    scenes = _scenes()
    # rendered first in this (the main) thread: a worker's render after the main thread's
    # is the case that failed on EGL
    expected = [glpipe.render(s, SIZE, SIZE, backend=backend) for s in scenes]
    start = threading.Barrier(THREADS)

    def worker(t):
        start.wait()
        out = []
        for i in range(RENDERS):
            k = (t + i) % len(scenes)           # the threads draw different scenes at once
            f = glpipe.render(scenes[k], SIZE, SIZE, backend=backend)
            out.append((k, f.color, f.depth))
        return out

    with ThreadPoolExecutor(THREADS) as pool:
        results = [r for rs in pool.map(worker, range(THREADS)) for r in rs]
    assert len(results) == THREADS * RENDERS
    wrong = sum(not (np.array_equal(c, expected[k].color) and np.array_equal(d, expected[k].depth))
                for k, c, d in results)
    assert wrong == 0, f"{wrong} of {len(results)} renders from {THREADS} threads differ"
    # and the main thread still renders after the workers
    assert np.array_equal(glpipe.render(scenes[0], SIZE, SIZE, backend=backend).color, expected[0].color)


@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_a_context_held_by_another_thread_is_reported_in_terms_of_threads(backend, gl_context):
    from glpipe.gl.context import get_context
    gl = get_context(backend)
    scene = _scenes()[2]
    gl.make_current()                    # moderngl calls of one's own, in the main thread
    try:
        with ThreadPoolExecutor(1, thread_name_prefix="loader") as pool:
            with pytest.raises(glpipe.BackendError) as e:
                pool.submit(glpipe.render, scene, 16, 16, backend=backend).result()
        msg = str(e.value)
        assert "current in thread 'MainThread'" in msg and "release_current()" in msg
        assert "from thread 'loader" in msg
        # a render in the thread that holds it keeps it bound there
        glpipe.render(scene, 16, 16, backend=backend)
        assert gl.bound_thread is threading.main_thread()
    finally:
        gl.release_current()
    with ThreadPoolExecutor(1) as pool:
        assert pool.submit(glpipe.render, scene, 16, 16, backend=backend).result().width == 16


def test_a_thread_that_ended_holding_the_context_does_not_block_the_others(monkeypatch, gl_context):
    """EGL keeps a context bound to a thread that ended without releasing it; the process's
    context is then replaced instead of every later render failing."""
    from glpipe.gl import context
    monkeypatch.setattr(context, "_contexts", {})
    scene = _scenes()[2]
    first = glpipe.render(scene, 16, 16, backend="egl")
    t = threading.Thread(target=lambda: context.get_context("egl").make_current())
    t.start()
    t.join()
    stuck = context._contexts["egl"]
    assert stuck.bound_thread is t
    again = glpipe.render(scene, 16, 16, backend="egl")
    assert np.array_equal(again.color, first.color)
    assert context.get_context("egl") is not stuck
    context.release_all()


FORK_THREAD_SCRIPT = """
import os, threading, glpipe
from glpipe import *
s = Scene(objects=[Object(primitives.cube(), MATERIAL_PRESETS["plastic"])], lights=[Light(position=(2, 3, 4))])
glpipe.render(s, 16, 16, backend="gl")
pid = os.fork()
if pid == 0:
    out = []
    def work():
        try:
            glpipe.render(s, 16, 16, backend="gl")
            out.append("rendered")
        except glpipe.BackendError as e:
            out.append("BackendError: " + str(e))
    t = threading.Thread(target=work); t.start(); t.join()
    print(out[0], flush=True)
    os._exit(0)
os.waitpid(pid, 0)
"""


def test_a_thread_of_a_forked_child_is_refused_too(gl_context):
    out = subprocess.run([sys.executable, "-c", FORK_THREAD_SCRIPT], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert out.startswith("BackendError:") and "fork" in out and "spawn" in out


def test_a_render_leaves_another_librarys_egl_context_current(gl_context):
    """A render binds glpipe's context only for its length: a context of the caller's own,
    current in the thread before, is current again after (and still draws)."""
    import moderngl
    from glpipe.gl.context import get_context
    mine = moderngl.create_context(standalone=True, backend="egl", require=330)
    try:
        egl = get_context("egl")._keepalive[0]
        theirs = egl.eglGetCurrentContext()
        scene = _scenes()[0]
        expected = glpipe.render(scene, SIZE, SIZE, backend="reference").color
        f = glpipe.render(scene, SIZE, SIZE, backend="egl")
        assert (f.color == expected).mean() > 0.99
        assert egl.eglGetCurrentContext() == theirs
        buf = mine.buffer(np.arange(4, dtype=np.float32).tobytes())
        assert np.array_equal(np.frombuffer(buf.read(), np.float32), np.arange(4, dtype=np.float32))
        buf.release()
        assert mine.error == "GL_NO_ERROR"
    finally:
        mine.release()
