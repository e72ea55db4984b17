"""The reference's fixed per-frame costs (issue 16, small frames): the malloc thresholds that
stop a frame's temporaries faulting freed pages in again, the memory check's reuse of a
recent reading, and the float32 depth readback that gives the float64 quotient's bits."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from glpipe.errors import UsageError

ROOT = Path(__file__).resolve().parent.parent
R = importlib.import_module("glpipe.reference.render")
M = importlib.import_module("glpipe.reference.memory")
depth = importlib.import_module("glpipe.reference.depth")


def test_depth_readback_is_the_float64_quotient_rounded_for_every_24_bit_value():
    zq = np.arange(1 << depth.DEPTH_BITS, dtype=np.int64)
    want = (zq.astype(np.float64) / depth.DEPTH_MAX).astype(np.float32)
    got = depth.to_window_depth(zq)
    assert got.dtype == np.float32
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))


_FAULTS = r"""
import resource, sys
import glpipe
from glpipe.scene import primitives
import importlib
R = importlib.import_module("glpipe.reference.render")
M = importlib.import_module("glpipe.reference.memory")
scene = glpipe.Scene(objects=(glpipe.Object(primitives.sphere(32, 16), shading="phong"),),
                     lights=(glpipe.Light(position=(1, 2, 3)),))
for _ in range(2):
    glpipe.render(scene, 256, 256, backend="reference")
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
glpipe.render(scene, 256, 256, backend="reference")
print(M.tune_allocator(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(env_extra: dict) -> tuple[str, int]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    env.update(PYTHONPATH=str(ROOT), GLPIPE_REFERENCE_THREADS="1", **env_extra)
    r = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    tuned, faults = r.stdout.split()
    return tuned, int(faults)


def _glibc() -> bool:
    try:
        return (os.confstr("CS_GNU_LIBC_VERSION") or "").startswith("glibc")
    except (ValueError, OSError, AttributeError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux") or not _glibc(), reason="glibc's malloc thresholds")
def test_a_repeated_frame_faults_no_freed_pages_in_again():
    """Before: the third 256² Phong frame took ~1,500 minor faults (glibc trimmed its heap
    after each burst of temporaries); with the thresholds raised, a handful at most."""
    tuned, faults = _faults({})
    assert tuned == "True"
    assert faults < 200, faults
    left, _ = _faults({M.MALLOC_ENV: "0"})
    assert left == "False"


def test_the_malloc_setting_is_checked(monkeypatch):
    monkeypatch.setattr(M, "_allocator", {})
    monkeypatch.setenv(M.MALLOC_ENV, "yes")
    with pytest.raises(UsageError, match="GLPIPE_REFERENCE_MALLOC='yes': give 1 .* or 0"):
        M.tune_allocator()


def test_the_users_own_malloc_tunables_are_left_alone(monkeypatch):
    monkeypatch.setattr(M, "_allocator", {})
    monkeypatch.delenv(M.MALLOC_ENV, raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert M.tune_allocator() is False


def test_a_dask_nannys_trim_threshold_is_not_taken_for_the_users(monkeypatch):
    # the nanny's MALLOC_TRIM_THRESHOLD_=65536 fixed glibc's mmap threshold at 128 KiB in every
    # worker: zlib's deflate state of each PNG a fresh mmap, 350 page faults a job
    monkeypatch.setattr(M, "_allocator", {})
    monkeypatch.delenv(M.MALLOC_ENV, raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    assert M.tune_allocator() is False
    assert M.tune_allocator(not_the_users={"MALLOC_TRIM_THRESHOLD_": 65536}) is True
    assert M.tune_allocator() is True          # raised for the process
    monkeypatch.setattr(M, "_allocator", {})
    assert M.tune_allocator(not_the_users={"MALLOC_TRIM_THRESHOLD_": 4096}) is False   # the user's value


def test_a_worker_job_faults_no_pages_in_after_the_first(tmp_path):
    """A job on a Dask worker (its nanny's MALLOC_TRIM_THRESHOLD_ set) faults pages in no more
    than the same job here: glpipe.distributed raises the worker's malloc thresholds."""
    pytest.importorskip("distributed")
    from glpipe.distributed import local_cluster
    with local_cluster(1) as client:
        faults = client.submit(_job_faults, str(tmp_path), pure=False).result()
    assert faults < 60, f"{faults} minor page faults a job on the worker (about 350 before)"


def _job_faults(out: str) -> float:
    import resource
    from glpipe.distributed import Job, render_job
    scene = str(Path(__file__).resolve().parent.parent / "examples" / "sphere_30_45_25.toml")
    jobs = [Job(scene=scene, output=f"j{i}", cameras=10, size=(64, 64)) for i in range(12)]
    for j in jobs[:4]:
        render_job(j, out)
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for j in jobs[4:]:
        render_job(j, out)
    return (resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before) / len(jobs[4:])


def test_the_memory_check_reuses_a_recent_reading_only_for_a_small_need(monkeypatch):
    reads = []
    monkeypatch.setattr(M, "_free_physical", lambda: reads.append(1) or 1000)
    monkeypatch.setattr(M, "_cgroup_headroom", lambda: None)
    monkeypatch.setattr(M, "_address_space_headroom", lambda: None)
    monkeypatch.setattr(M, "_last_reading", {})
    assert M.room_for(10) == (1000, "free memory") and len(reads) == 1
    assert M.room_for(250) == (1000, "free memory") and len(reads) == 1     # within the margin
    M.room_for(251)                                                          # past it: read again
    assert len(reads) == 2
    monkeypatch.setattr(M, "CGROUP_ROOT", "/elsewhere")                    # other files: read again
    M.room_for(10)
    assert len(reads) == 3
    monkeypatch.setattr(M, "MEMORY_RECHECK_S", 0.0)                         # too old: read again
    M.room_for(10)
    assert len(reads) == 4


def test_the_address_space_limit_is_read_every_time(monkeypatch):
    room = iter([10**9, 100])
    monkeypatch.setattr(M, "_free_physical", lambda: 10**12)
    monkeypatch.setattr(M, "_cgroup_headroom", lambda: None)
    monkeypatch.setattr(M, "_address_space_headroom", lambda: next(room))
    monkeypatch.setattr(M, "_last_reading", {})
    assert M.room_for(10)[0] == 10**9
    assert M.room_for(10) == (100, M._AS_ROOM)


def test_the_background_packs_as_a_fragment_colour_does():
    out = importlib.import_module("glpipe.reference.output")
    rng = np.random.default_rng(16)
    colours = rng.uniform(-0.5, 1.5, (300, 3)).astype(np.float32)
    colours[::7, 1] = np.nan
    for alpha in (0, 255):
        want = out.pack_rgba(colours, alpha=alpha)
        assert [out.pack_pixel(c, alpha) for c in colours] == want.tolist()
