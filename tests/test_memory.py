"""Memory is bounded by design: the reference works in chunks of fragments, refuses a
render that does not fit (free memory, RLIMIT_AS, a cgroup's memory.max) with a
BackendError, and the texture cache keeps decoded images within a byte budget, keyed so
that a replaced file is read again."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from glpipe.formats import textures  # noqa: E402


# ------------------------------------------------------------------ the texture cache
@pytest.fixture
def fresh_cache(monkeypatch):
    monkeypatch.delenv(textures.CACHE_ENV, raising=False)
    textures.clear_cache()
    yield
    monkeypatch.delenv(textures.CACHE_ENV, raising=False)
    textures.set_cache_budget(None)
    textures.clear_cache()


def _bmp(path, value, size=(8, 4)):
    Image.fromarray(np.full(size[::-1] + (3,), value, np.uint8)).save(path, format="BMP")


def test_a_same_size_same_mtime_replacement_is_read_again(fresh_cache, tmp_path):
    """Before: the key was (path, mtime, size), and both replacements kept the old texels."""
    p = tmp_path / "t.bmp"
    _bmp(p, 10)
    st = p.stat()
    assert textures.load_image(p)[0, 0, 0] == np.float32(10 / 255)
    # tar x / rsync -t: a new file renamed over the old one, its mtime set back
    new = tmp_path / "new.bmp"
    _bmp(new, 200)
    os.utime(new, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(new, p)
    assert (p.stat().st_size, p.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    assert textures.load_image(p)[0, 0, 0] == np.float32(200 / 255)
    # cp -p: the same inode rewritten in place, its mtime set back; the status-change time
    # moves on, at the file system's timestamp granularity (a clock tick, a few ms)
    time.sleep(0.05)
    _bmp(p, 77)
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (p.stat().st_size, p.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    assert textures.load_image(p)[0, 0, 0] == np.float32(77 / 255)


def test_the_texture_cache_keeps_to_its_byte_budget(fresh_cache, tmp_path):
    one = 8 * 4 * 16                          # an 8x4 image as float32 RGBA
    textures.set_cache_budget(3 * one)
    paths = [tmp_path / f"{i}.bmp" for i in range(6)]
    for i, p in enumerate(paths):
        _bmp(p, i)
    first = textures.load_image(paths[0])
    for p in paths[1:3]:
        textures.load_image(p)
    assert textures.load_image(paths[0]) is first       # a hit, now the most recent
    for p in paths[3:]:
        textures.load_image(p)
        assert textures.cache_bytes() <= 3 * one
    assert textures.cache_bytes() == 3 * one
    # least recently used first out: paths[0] went when paths[4] came
    assert textures.load_image(paths[5]) is textures.load_image(paths[5])
    assert textures.load_image(paths[0]) is not first
    # an image over the whole budget is returned, not kept
    big = tmp_path / "big.bmp"
    _bmp(big, 9, size=(16, 16))
    textures.load_image(big)
    assert textures.load_image(big) is not textures.load_image(big)
    assert textures.cache_bytes() <= 3 * one
    textures.set_cache_budget(0)
    assert textures.cache_bytes() == 0


def test_the_texture_cache_budget_comes_from_the_environment(fresh_cache, tmp_path, monkeypatch):
    assert textures.cache_budget() == textures.DEFAULT_CACHE_BYTES == 512 * 2**20
    monkeypatch.setenv(textures.CACHE_ENV, "0")
    p = tmp_path / "a.bmp"
    _bmp(p, 1)
    assert textures.load_image(p) is not textures.load_image(p)
    monkeypatch.setenv(textures.CACHE_ENV, "1.5")
    assert textures.cache_budget() == 3 * 2**19
    monkeypatch.setenv(textures.CACHE_ENV, "lots")
    with pytest.raises(textures.SceneError, match=textures.CACHE_ENV):
        textures.cache_budget()


# ------------------------------------------------------------- the reference in chunks
def _soup(n: int, seed: int, depth_func: str, shading: str, textured: bool):
    """n random overlapping triangles, some crossing the near plane, each drawn twice in
    one object (the copy with other normals, so another colour: equal depths, the draw
    order decides) and once more in a second object of another material."""
    import glpipe
    rng = np.random.default_rng(seed)
    centre = rng.uniform([-1.5, -1.2, -2.5], [1.5, 1.2, 2.9], (n, 1, 3))
    pos = centre + rng.uniform(-0.9, 0.9, (n, 3, 3))
    pos = np.stack([pos, pos], axis=1).reshape(-1, 3).astype(np.float32)    # each one twice in a row
    nrm = rng.normal(size=pos.shape)
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    st = rng.uniform(0, 3, (len(pos), 2)).astype(np.float32)
    tex = (glpipe.Texture("checker", use="diffuse", scale=(4.0, 4.0)),) if textured else ()
    objs = []
    for faces, diffuse in ((np.arange(6 * n), (0.9, 0.3, 0.2)), (np.arange(3 * n), (0.2, 0.4, 0.9))):
        f = faces.astype(np.int32).reshape(-1, 3)
        mesh = glpipe.Mesh(pos, nrm, f, f, texcoords=st, face_texcoords=f if textured else None,
                           closed=False)
        objs.append(glpipe.Object(mesh, glpipe.Material(diffuse=diffuse, specular=(0.4, 0.4, 0.4),
                                                        shininess=12.0),
                                  shading=shading, cull="none", depth_func=depth_func, textures=tex))
    return glpipe.Scene(objects=tuple(objs), lights=(glpipe.Light(position=(2.0, 3.0, 4.0)),),
                        camera=glpipe.Camera(eye=(0.0, 0.0, 3.0), near=0.5), width=96, height=80)


@pytest.mark.parametrize("depth_func,shading,textured", [("less", "gouraud", False),
                                                         ("lequal", "phong", True),
                                                         ("less", "flat", True)])
def test_a_render_in_small_chunks_is_bit_identical(monkeypatch, depth_func, shading, textured):
    """Pieces far smaller than a triangle (split between scanlines), far smaller than the
    face chunk, and a face chunk of a few faces: the same bits as one piece per draw."""
    import importlib
    import glpipe
    R = importlib.import_module("glpipe.reference.render")
    scene = _soup(60, 3 + len(shading), depth_func, shading, textured)
    passes = ("object_id", "face_id", "normal", "texcoord")
    whole = glpipe.render(scene, backend="reference", passes=passes)
    assert (whole.color[..., 3] > 0).sum() > 3000
    pieces = []
    real = R.rasterize.span_chunks

    def counting(tris, max_fragments):
        for piece in real(tris, max_fragments):
            pieces.append(piece[2].fragments())
            yield piece
    monkeypatch.setattr(R.rasterize, "span_chunks", counting)
    monkeypatch.setattr(R, "FRAGMENTS_PER_CHUNK", 61)
    monkeypatch.setattr(R, "FACES_PER_CHUNK", 7)
    monkeypatch.setattr(R.parallel, "BLOCK_FRAGMENTS", 13)     # a band's blocks: a few spans each
    small = glpipe.render(scene, backend="reference", passes=passes)
    assert len(pieces) > 500 and max(pieces) <= 96     # a row of one triangle may exceed 61
    assert np.array_equal(small.color, whole.color)
    assert np.array_equal(small.depth, whole.depth)
    for name in passes:             # the passes follow the pieces' triangles too
        assert np.array_equal(getattr(small, name), getattr(whole, name)), name


# ------------------------------------------------------------ the memory check's limits
_UNDER_RLIMIT = r"""
import resource, sys
import glpipe
from glpipe.scene import primitives
scene = glpipe.Scene(objects=(glpipe.Object(primitives.sphere()),), lights=(glpipe.Light(position=(1, 2, 3)),))
glpipe.render(scene, 32, 32, backend="reference")               # everything imported, warm
vm = [int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize:")][0]
limit = vm + 200 * 2**20
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
glpipe.render(scene, 48, 48, backend="reference")               # small renders still fit
try:
    glpipe.render(scene, 4096, 4096, backend="reference")        # about 0.62 GiB
except glpipe.BackendError as e:
    print("BackendError:", e)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_render_too_big_for_rlimit_as_is_a_backend_error():
    """Before: only free physical memory was checked, and the render died with a
    MemoryError traceback from NumPy."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", _UNDER_RLIMIT], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("BackendError: a 4096x4096 reference render needs")
    assert "RLIMIT_AS" in lines[0] and "render a smaller image" in lines[0]


def _fake_proc(tmp_path, cgroup_line):
    proc = tmp_path / "proc"
    proc.mkdir()
    (proc / "cgroup").write_text(cgroup_line + "\n")
    (proc / "status").write_text("VmSize:\t  1000 kB\n")
    return proc


@pytest.mark.parametrize("version", [1, 2])
def test_the_memory_check_reads_the_cgroup_limit(tmp_path, monkeypatch, version):
    import importlib
    import glpipe
    R = importlib.import_module("glpipe.reference.memory")
    root = tmp_path / "cgroup"
    mib = 2**20
    if version == 2:
        proc = _fake_proc(tmp_path, "0::/box/job")
        outer, inner = root / "box", root / "box" / "job"
        inner.mkdir(parents=True)
        (outer / "memory.max").write_text(f"{300 * mib}\n")      # the tighter one is the parent's
        (outer / "memory.current").write_text(f"{100 * mib}\n")
        (inner / "memory.max").write_text("max\n")
        (inner / "memory.current").write_text(f"{90 * mib}\n")
        (inner / "memory.stat").write_text(f"anon 1\ninactive_file {10 * mib}\n")
        (outer / "memory.stat").write_text(f"inactive_file {20 * mib}\n")
        expected = 220 * mib
    else:
        proc = _fake_proc(tmp_path, "4:memory:/box\n3:cpu:/")
        d = root / "memory" / "box"
        d.mkdir(parents=True)
        (d / "memory.limit_in_bytes").write_text("9223372036854771712\n")
        (d / "memory.stat").write_text(f"hierarchical_memory_limit {256 * mib}\n"
                                       f"total_inactive_file {4 * mib}\n")
        (d / "memory.usage_in_bytes").write_text(f"{60 * mib}\n")
        expected = 200 * mib
    monkeypatch.setattr(R, "CGROUP_ROOT", str(root))
    monkeypatch.setattr(R, "PROC_SELF", str(proc))
    assert R._cgroup_headroom() == expected
    assert R.available_memory() == (expected, "room under the cgroup's memory limit "
                                              "(memory.max or memory.limit_in_bytes)")
    from glpipe.scene import primitives
    scene = glpipe.Scene(objects=(glpipe.Object(primitives.sphere()),))
    with pytest.raises(glpipe.BackendError, match=r"4096x4096 .* needs about 0\.62 GiB, more than the "
                                                  r"0\.\d+ GiB of room under the cgroup's memory limit"):
        glpipe.render(scene, 4096, 4096, backend="reference")
    assert glpipe.render(scene, 16, 16, backend="reference").color[..., 3].any()
