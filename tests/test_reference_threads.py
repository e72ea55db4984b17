"""The reference's per-fragment work over several threads (reference/parallel.py) gives
the single-threaded image bit for bit, and renders from other threads' pools still finish."""
from __future__ import annotations

import importlib
import multiprocessing
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import glpipe
from conftest import EXAMPLES
from glpipe import MATERIAL_PRESETS, Camera, Light, Mesh, Object, Scene, Texture
from glpipe.errors import UsageError

parallel = importlib.import_module("glpipe.reference.parallel")


@pytest.fixture
def small_slices(monkeypatch):
    """Blocks of a few hundred fragments, so the small test images split too."""
    monkeypatch.setattr(parallel, "BLOCK_FRAGMENTS", 300)


def render_with(monkeypatch, threads, scene, w=None, h=None, **kw):
    monkeypatch.setenv(parallel.THREADS_ENV, str(threads))
    return glpipe.render(scene, w, h, backend="reference", **kw)


def assert_same(a, b):
    assert np.array_equal(a.color, b.color)
    assert np.array_equal(a.depth, b.depth)
    for name in ("object_id", "face_id", "normal", "texcoord"):
        va, vb = getattr(a, name, None), getattr(b, name, None)
        assert (va is None) == (vb is None), name
        if va is not None:
            assert np.array_equal(va, vb, equal_nan=True), name


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_is_the_same_on_several_threads(path, monkeypatch, small_slices):
    scene = glpipe.load_scene(path)
    one = render_with(monkeypatch, 1, scene)
    assert_same(one, render_with(monkeypatch, 3, scene))


def _soup(n, seed, spread=3.0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-spread, spread, (n, 1, 3)) + rng.normal(scale=0.6, size=(n, 3, 3))
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(n * 3).reshape(-1, 3)
    st = rng.uniform(-2, 2, (n * 3, 2))
    return Mesh(pos.reshape(-1, 3), nrm, idx, idx, texcoords=st, face_texcoords=idx, closed=False,
                name="soup")


@pytest.mark.parametrize("shading,textured", [("flat", False), ("gouraud", False), ("gouraud", True),
                                              ("phong", False), ("phong", True)])
@pytest.mark.parametrize("seed", [1, 2])
def test_random_soup_is_the_same_on_several_threads(shading, textured, seed, monkeypatch, small_slices):
    tex = (Texture("checker", use="diffuse", scale=(4, 4)),) if textured else ()
    scene = Scene(objects=[Object(_soup(300, seed), MATERIAL_PRESETS["shiny"], shading=shading,
                                  cull="none", two_sided=True, textures=tex)],
                  lights=[Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1))],
                  camera=Camera(eye=(0, 0, 0), target=(0, 0, -1), near=0.6, far=2.5))
    one = render_with(monkeypatch, 1, scene, 200, 150)
    for n in (2, 5):
        assert_same(one, render_with(monkeypatch, n, scene, 200, 150))
    passes = ("object_id", "face_id", "normal", "texcoord")
    assert_same(render_with(monkeypatch, 1, scene, 200, 150, passes=passes),
                render_with(monkeypatch, 4, scene, 200, 150, passes=passes))


def test_renders_from_a_callers_pool_finish_and_agree(monkeypatch, small_slices):
    """Renders on more threads than the private pool has workers, from another pool's workers:
    each waits only on slices nobody else waits on, so all finish."""
    scene = glpipe.load_scene(EXAMPLES[0])
    expected = render_with(monkeypatch, 1, scene)
    monkeypatch.setenv(parallel.THREADS_ENV, "4")
    with ThreadPoolExecutor(max_workers=6) as caller_pool:
        frames = list(caller_pool.map(lambda _: glpipe.render(scene, backend="reference"), range(6)))
    for frame in frames:
        assert_same(expected, frame)


def test_blocks_run_inline_inside_a_worker(monkeypatch):
    """A block that asks for blocks itself (a render from inside a worker) runs them on its own
    thread: a worker never waits on the pool."""
    monkeypatch.setenv(parallel.THREADS_ENV, "2")
    seen = {}

    def outer(i):
        inner = []
        parallel.run_blocks(lambda j: inner.append(threading.current_thread().name), [(j,) for j in range(4)])
        seen[i] = (threading.current_thread().name, inner)

    parallel.run_blocks(outer, [(i,) for i in range(8)])
    assert sorted(seen) == list(range(8))
    for name, inner in seen.values():
        if name.startswith("glpipe-reference"):
            assert inner == [name] * 4


def test_an_error_in_a_block_is_raised_after_the_others_stop(monkeypatch):
    monkeypatch.setenv(parallel.THREADS_ENV, "3")

    def block(i):
        if i == 5:
            raise MemoryError("block 5")

    with pytest.raises(MemoryError, match="block 5"):
        parallel.run_blocks(block, [(i,) for i in range(40)])


def _render_in_child(path, queue):
    frame = glpipe.render(glpipe.load_scene(path), backend="reference")
    queue.put(frame.color.tobytes())


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_a_forked_child_renders_on_threads_of_its_own(monkeypatch, small_slices):
    """The pool's threads do not survive fork(): a child that used the parent's pool object
    would wait forever for its slices."""
    monkeypatch.setenv(parallel.THREADS_ENV, "3")
    scene_path = EXAMPLES[0]
    parent = glpipe.render(glpipe.load_scene(scene_path), backend="reference")   # the pool is started
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_render_in_child, args=(scene_path, queue))
    child.start()
    try:
        color = queue.get(timeout=60)
    finally:
        child.join(10)
        if child.is_alive():
            child.kill()
    assert color == parent.color.tobytes()


@pytest.mark.parametrize("value", ["0", "two", "-1"])
def test_a_bad_thread_count_is_refused(value, monkeypatch):
    monkeypatch.setenv(parallel.THREADS_ENV, value)
    with pytest.raises(UsageError, match=parallel.THREADS_ENV):
        parallel.threads()


def test_blocks_run_on_pool_threads_and_small_pieces_stay_on_the_caller(monkeypatch):
    """Enough blocks are shared with the pool (a worker takes some when the caller is slow);
    fewer than MIN_BLOCKS_FOR_THREADS run on the calling thread alone."""
    import time
    monkeypatch.setenv(parallel.THREADS_ENV, "2")
    names = []

    def block(j):
        time.sleep(0.01)            # long enough that the pool's worker starts and takes a block
        names.append(threading.current_thread().name)
    parallel.run_blocks(block, [(j,) for j in range(12)])
    assert len(names) == 12 and any(n.startswith("glpipe-reference") for n in names), names
    names.clear()
    parallel.run_blocks(block, [(j,) for j in range(parallel.MIN_BLOCKS_FOR_THREADS - 1)])
    assert names and all(n == threading.current_thread().name for n in names), names
