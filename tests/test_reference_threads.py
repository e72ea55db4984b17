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


# ------------------------------------------------- bands, vertex and triangle blocks
R = importlib.import_module("glpipe.reference.render")
rasterize = importlib.import_module("glpipe.reference.rasterize")


def cut_small(monkeypatch):
    """Every newly threaded stage cut small: row bands of a few rows, blocks of a few spans
    in a band, vertex blocks of 5 vertices, set-up and span blocks of 3 triangles."""
    monkeypatch.setattr(parallel, "BLOCK_FRAGMENTS", 40)
    monkeypatch.setattr(R, "BAND_MIN_FRAGMENTS", 20)
    monkeypatch.setattr(R, "BANDS_PER_THREAD", 8)
    monkeypatch.setattr(R, "VERTICES_PER_BLOCK", 5)
    monkeypatch.setattr(R, "TRIANGLES_PER_BLOCK", 3)
    monkeypatch.setattr(rasterize, "SPAN_TRIANGLES_PER_BLOCK", 3)


def _ties_scene(depth_funcs=("less", "lequal", "less")):
    """Stacks of the same tall triangles at one depth, each copy its own colour, drawn by
    objects of alternating depth functions: which copy holds a pixel goes by draw order only
    (the first under less, the last under lequal), in every row band the triangles cross;
    and a fan crossing the near plane (clipped) with back faces culled."""
    rng = np.random.default_rng(4)
    objs = []
    for k, func in enumerate(depth_funcs):
        # inside the view volume: set up straight from the vertices, in set-up blocks
        base = np.array([[-0.9 + 0.3 * k, -0.7, -1.5], [0.2 + 0.3 * k, -0.65, -1.5], [-0.2 + 0.3 * k, 0.7, -1.5]],
                        np.float32)
        copies = 7
        pos = np.tile(base, (copies, 1))
        colors = np.repeat(rng.uniform(0.1, 1.0, (copies, 3)), 3, axis=0).astype(np.float32)
        idx = np.arange(3 * copies, dtype=np.int32).reshape(-1, 3)
        nrm = np.tile(np.array([[0, 0, 1]], np.float32), (3 * copies, 1))
        mesh = Mesh(pos, nrm, idx, idx, closed=False, name=f"stack{k}", colors=colors)
        objs.append(Object(mesh, MATERIAL_PRESETS["matte"], shading="gouraud", cull="none", depth_func=func))
    # through the near plane, some faces turned away: clipped, and culled by the float area
    t = np.linspace(0, 2 * np.pi, 25)[:-1]
    rim = np.stack([0.8 * np.cos(t), 0.8 * np.sin(t), -0.2 + 1.2 * np.sin(3 * t)], 1)
    pos = np.vstack([[[0, 0, -1.5]], rim]).astype(np.float32)
    idx = np.array([[0, i + 1, (i + 1) % 24 + 1] if i % 3 else [0, (i + 1) % 24 + 1, i + 1]
                    for i in range(24)], np.int32)
    nrm = np.tile(np.array([[0, 0, 1]], np.float32), (len(pos), 1))
    objs.append(Object(Mesh(pos, nrm, idx, idx, closed=False, name="fan"), MATERIAL_PRESETS["shiny"],
                       shading="phong", cull="back"))
    return Scene(objects=objs, lights=[Light(position=(1, 2, 3))],
                 camera=Camera(eye=(0, 0, 0.5), target=(0, 0, -1), near=0.6, far=5.0))


@pytest.mark.parametrize("scene_of", [_ties_scene, lambda: _ties_scene(("lequal", "lequal", "less"))],
                         ids=["less-lequal-less", "lequal-lequal-less"])
def test_bands_and_blocks_give_the_one_block_image(scene_of, monkeypatch):
    """The frame on one thread in whole stages (one band, one block of each) = the frame
    with every threaded stage cut in tiny blocks and bands, on 1 and on 3 threads."""
    scene = scene_of()
    whole = render_with(monkeypatch, 1, scene, 160, 120)
    drawn = whole.color[..., 3] > 0
    assert drawn.sum() > 3000
    # the stacks' ties are visible: several copies' colours, not one per stack
    assert len(np.unique(whole.color[drawn].reshape(-1, 4), axis=0)) >= 4
    with monkeypatch.context() as m:
        cut_small(m)
        bands = []
        real = R.row_bands

        def counting(spans, height):
            out = real(spans, height)
            bands.append(len(out[1]))
            return out
        m.setattr(R, "row_bands", counting)
        for threads in (1, 3):
            assert_same(whole, render_with(m, threads, scene, 160, 120))
        assert max(bands) >= 8, bands


def test_vertex_and_setup_blocks_are_merged_in_draw_order(monkeypatch):
    """A deliberately wrong merge (the blocks' results in reverse order) is seen: the test
    above would catch a merge that is not in draw order."""
    scene = _ties_scene()
    whole = render_with(monkeypatch, 1, scene, 160, 120)
    real_map = parallel.map_blocks
    with monkeypatch.context() as m:
        cut_small(m)
        m.setattr(parallel, "map_blocks", lambda fn, n, size: real_map(fn, n, size)[::-1])
        wrong = render_with(m, 3, scene, 160, 120)
    assert not np.array_equal(whole.color, wrong.color)


# ------------------------------------------------- the depth resolve without np.minimum.at
depth = importlib.import_module("glpipe.reference.depth")


def _resolve_by_minimum_at(pixel, key, keys, shared=False):
    """The resolve on one thread (np.minimum.at, which holds the GIL): the oracle."""
    np.minimum.at(keys, pixel, key)
    return np.flatnonzero(np.take(keys, pixel) == key)


def _stacks(rng, n_pix, depth_of_stack, func, order_base=0, ascending=True):
    """Fragments of stacks: each pixel of 0..n_pix covered by ``depth_of_stack`` triangles,
    most at one depth (ties: the rank decides), some nearer or farther; keys made as the
    renderer makes them, fragments in draw order (ascending) or reversed."""
    pixel = np.repeat(np.arange(n_pix), depth_of_stack)
    order = order_base + np.tile(np.arange(depth_of_stack), n_pix)
    zq = np.where(rng.random(len(pixel)) < 0.7, 1000, rng.integers(990, 1010, len(pixel)))
    key = depth.fragment_keys(zq.astype(np.int64), depth.key_ranks(order, func))
    if not ascending:
        pixel, key = pixel[::-1].copy(), key[::-1].copy()
    return pixel, key


@pytest.mark.parametrize("func", ["less", "lequal"])
@pytest.mark.parametrize("stack", [1, 2, 3, depth.SCATTER_ROUNDS + 3])
@pytest.mark.parametrize("ascending", [True, False])
def test_resolve_keys_is_minimum_at(func, stack, ascending):
    """The resolve beside other threads (plain scatters): stacks of equally near fragments
    (the first wins under less, the last under lequal), deeper than the scatter's rounds too
    (the rest go to np.minimum.at), in pieces, against a buffer that already holds nearer and
    farther keys: the buffer and the visible fragments are np.minimum.at's."""
    rng = np.random.default_rng(stack * 7 + ascending)
    n_pix = 500
    buf = depth.KeyDepthBuffer(n_pix + 100)
    buf.use(func)
    buf.keys[:n_pix:3] = depth.fragment_keys(np.full(len(buf.keys[:n_pix:3]), 1000, np.int64),
                                             depth.key_ranks(np.full(len(buf.keys[:n_pix:3]), 5), func))
    expected = buf.keys.copy()
    order_base = 10
    for piece in range(3):
        pixel, key = _stacks(rng, n_pix, stack, func, order_base, ascending)
        order_base += stack
        perm = rng.permutation(len(pixel)) if piece == 2 else np.arange(len(pixel))
        pixel, key = pixel[perm], key[perm]
        want = _resolve_by_minimum_at(pixel, key, expected)
        got = depth.resolve_keys(pixel, key, buf.keys, shared=True)
        assert np.array_equal(buf.keys, expected)
        assert np.array_equal(got, want)


@pytest.mark.parametrize("cut", ["bands", "bands-and-blocks"])
def test_ties_scene_resolves_as_minimum_at_on_threads(cut, monkeypatch):
    """The frame of stacked equal-depth triangles under less and lequal, cut in row bands
    (whole stacks in one block: the scatter needs several rounds) or in bands and tiny
    blocks, over 3 threads, with the scatter resolve = with np.minimum.at on one thread."""
    scene = _ties_scene()
    with monkeypatch.context() as m:
        if cut == "bands":
            m.setattr(R, "BAND_MIN_FRAGMENTS", 20)
            m.setattr(R, "BANDS_PER_THREAD", 8)
        else:
            cut_small(m)
        got = render_with(m, 3, scene, 160, 120)
        m.setattr(depth, "resolve_keys", _resolve_by_minimum_at)
        want = render_with(m, 1, scene, 160, 120)
    assert_same(want, got)


@pytest.mark.parametrize("name", ["brick_bump", "barn_textured"])
def test_examples_cut_small_on_threads(name, monkeypatch):
    """Examples with textures and a bump map (whose tangents need the whole mesh in one vertex
    block), every stage cut small, on 3 threads = on one thread in whole stages."""
    scene = glpipe.load_scene(next(p for p in EXAMPLES if p.stem == name))
    whole = render_with(monkeypatch, 1, scene, 160, 120)
    with monkeypatch.context() as m:
        cut_small(m)
        assert_same(whole, render_with(m, 3, scene, 160, 120))
