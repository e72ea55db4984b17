"""A frame drawn in row bands over worker processes (reference.processes) is the frame one
process draws, bit for bit: examples (textured, mipmapped, blended, cut out, bump mapped, OBJ)
and random scenes (blended stacks, mipmapped quads), at band counts whose cuts fall at odd
places. The threshold is lowered so that small frames take the banded path; each render is
checked to have taken it (its timings hold the wait for the bands)."""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import glpipe  # noqa: E402
from glpipe.errors import UsageError  # noqa: E402
from glpipe.reference import processes, rasterize  # noqa: E402

EXAMPLES = ["barn_textured", "checker_floor_trilinear", "glass_over_checker", "leaves_cutout", "brick_bump",
            "vase_obj", "interpenetrating", "terrain_trilinear", "shading_models"]


@pytest.fixture(scope="module")
def workers():
    yield
    processes.stop()


def both(monkeypatch, scene, width, height, k=2, **kw):
    monkeypatch.setattr(processes, "MIN_PIXELS", 0)
    monkeypatch.setenv(processes.PROCESSES_ENV, "1")
    one = glpipe.render(scene, width, height, backend="reference", **kw)
    assert "bands" not in one.timings
    monkeypatch.setenv(processes.PROCESSES_ENV, str(k))
    assert processes.start(k, wait=True)
    many = glpipe.render(scene, width, height, backend="reference", **kw)
    assert "bands" in many.timings, "the frame was not drawn over processes"
    return one, many


def same(one, many):
    differ = int((one.color != many.color).any(-1).sum())
    assert differ == 0, f"{differ} pixels differ"
    assert np.array_equal(one.depth.view(np.uint32), many.depth.view(np.uint32))


@pytest.mark.parametrize("name", EXAMPLES)
def test_examples_same_bits(name, workers, monkeypatch):
    scene = glpipe.load_scene(ROOT / "examples" / f"{name}.toml")
    one, many = both(monkeypatch, scene, 160, 122, k=3)
    same(one, many)
    assert len(np.unique(one.color.reshape(-1, 4), axis=0)) > 3, "the scene draws almost nothing"


@pytest.mark.parametrize("seed", range(6))
def test_random_blended_stacks_same_bits(seed, workers, monkeypatch):
    from test_blending import random_stack
    one, many = both(monkeypatch, random_stack(seed, size=75), None, None, k=2 + seed % 3)
    same(one, many)


@pytest.mark.parametrize("seed", range(6))
def test_random_mipmapped_quads_same_bits(seed, workers, monkeypatch):
    from test_mipmaps import random_scene
    one, many = both(monkeypatch, random_scene(seed), 96, 73, k=2 + seed % 2)
    same(one, many)


def test_depth_only_same_bits(workers, monkeypatch):
    scene = glpipe.load_scene(ROOT / "examples" / "interpenetrating.toml")
    one, many = both(monkeypatch, scene, 128, 90, depth_only=True)
    same(one, many)


def test_a_broken_band_split_is_caught(workers, monkeypatch):
    """The check above can fail: bands that drop the last row of each band differ."""
    real = processes.bands
    monkeypatch.setattr(processes, "bands", lambda h, k: [(a, b - 1 if b < h else b) for a, b in real(h, k)])
    scene = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml")
    one, many = both(monkeypatch, scene, 160, 122)
    with pytest.raises(AssertionError, match="pixels differ"):
        same(one, many)


def test_bands_start_at_even_rows():
    for h in (2, 7, 73, 512, 2049):
        for k in (1, 2, 3, 5):
            rows = processes.bands(h, k)
            assert rows[0][0] == 0 and rows[-1][1] == h
            assert all(b0 == a1 for (_, a1), (b0, _) in zip(rows, rows[1:]))
            assert all(y0 % 2 == 0 for y0, _ in rows)


def test_small_frames_and_one_process_are_not_banded(monkeypatch):
    monkeypatch.delenv(processes.PROCESSES_ENV, raising=False)
    assert not processes.wanted(2048, 2048), "opt-in: one process unless asked"
    monkeypatch.setenv(processes.PROCESSES_ENV, "2")
    assert not processes.wanted(1024, 1024) and processes.wanted(1920, 1080) and processes.wanted(2048, 2048)
    monkeypatch.setenv(processes.PROCESSES_ENV, "1")
    assert not processes.wanted(2048, 2048)
    monkeypatch.setenv(processes.PROCESSES_ENV, "two")
    with pytest.raises(UsageError, match="GLPIPE_REFERENCE_PROCESSES"):
        processes.wanted(2048, 2048)
    assert rasterize.ROW_BAND.get() is None


def test_an_error_in_a_worker_is_raised_here(workers, monkeypatch):
    """A band that fails in a worker (here: a row band the set-up cannot take) raises in the
    calling process, and the workers serve the next frame."""
    real = processes.bands
    monkeypatch.setattr(processes, "bands", lambda h, k: [(a, "x") if a else (a, b) for a, b in real(h, k)])
    scene = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml")
    with pytest.raises(Exception):
        both(monkeypatch, scene, 64, 48)
    monkeypatch.setattr(processes, "bands", real)
    same(*both(monkeypatch, scene, 64, 48))


def test_msaa_and_passes_are_drawn_by_one_process(workers, monkeypatch):
    """Not banded: multisampling (its own sample buffers) and passes (their buffers are not
    shared); their frames are today's."""
    monkeypatch.setattr(processes, "MIN_PIXELS", 0)
    monkeypatch.setenv(processes.PROCESSES_ENV, "2")
    assert processes.start(2, wait=True)
    scene = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml")
    for kw in ({"samples": 4, "msaa_depth": "sample0"}, {"passes": ("object_id",)}):
        frame = glpipe.render(scene, 64, 48, backend="reference", **kw)
        assert "bands" not in frame.timings, kw


def test_a_killed_worker_is_a_clear_error_and_replaced(workers, monkeypatch):
    scene = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml")
    same(*both(monkeypatch, scene, 64, 48))
    pid = processes.worker_pids()[0]
    os.kill(pid, signal.SIGKILL)
    for _ in range(200):                 # until it is gone (a zombie until the next frame reaps it)
        if open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] == "Z":
            break
        time.sleep(0.01)
    with pytest.raises(glpipe.BackendError, match="worker process .* exited"):
        glpipe.render(scene, 64, 48, backend="reference")
    same(*both(monkeypatch, scene, 64, 48))


def test_a_forked_child_starts_its_own_workers(workers, monkeypatch):
    """A child forked after the workers started must not write into its parent's pipes (the
    answers would go astray): it forgets them, and its first banded frame starts its own
    (drawn by the child alone until they are up)."""
    scene = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml")
    one, _ = both(monkeypatch, scene, 64, 48)
    parent_workers = processes.worker_pids()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            ok = processes.worker_pids() == []
            frame = glpipe.render(scene, 64, 48, backend="reference")
            ok &= np.array_equal(frame.color, one.color) and processes.worker_pids() != parent_workers
            processes.stop()
            code = 0 if ok else 3
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert processes.worker_pids() == parent_workers
    same(*both(monkeypatch, scene, 64, 48))
