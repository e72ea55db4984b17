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
