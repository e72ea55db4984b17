"""Resource lifetime and determinism: many renders leak nothing, contexts come and go,
forked workers get their own context, and the same scene gives the same bits."""
from __future__ import annotations

import dataclasses
import gc
import hashlib
import subprocess
import sys

import numpy as np
import pytest

import glpipe
from conftest import ROOT
from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
from glpipe.scene import primitives

N_RENDERS = 10_000


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def _scene(i: int) -> Scene:
    """A new scene (new mesh objects) each time: caches must drop what is gone."""
    kinds = [lambda: primitives.sphere(6, 4), lambda: primitives.cube(),
             lambda: primitives.plane(2), lambda: primitives.torus(6, 4)]
    tex = [Texture("checker", scale=(2, 2))] if i % 3 == 0 else []
    mesh = kinds[i % 4]()
    if tex and mesh.face_texcoords is None:
        tex = []
    return Scene(objects=[Object(mesh, MATERIAL_PRESETS["plastic"], shading=("flat", "gouraud", "phong")[i % 3],
                                 textures=tex)],
                 lights=[Light(position=(2, 3, 4))], camera=Camera(eye=(0, 0.5, 4)))


def _gl_objects(gl) -> int:
    return len(gl.meshes) + len(gl.programs) + len(gl.framebuffers)


def test_ten_thousand_renders_leak_nothing(gl_context):
    sizes = [(16, 16), (24, 16), (16, 32)]
    for i in range(60):                          # warm up: every program and size once
        glpipe.render(_scene(i), *sizes[i % 3], backend="gl" if i % 2 else "reference")
    gc.collect()
    objects_before = _gl_objects(gl_context)
    rss_before = _rss_mb()
    for i in range(N_RENDERS):
        glpipe.render(_scene(i), *sizes[i % 3], backend="gl" if i % 2 else "reference")
    gc.collect()
    growth = _rss_mb() - rss_before
    print(f"\n{N_RENDERS} renders: RSS growth {growth:.1f} MB, GL objects {objects_before} -> "
          f"{_gl_objects(gl_context)}")
    assert growth <= 20, f"resident memory grew {growth:.1f} MB over {N_RENDERS} renders"
    assert _gl_objects(gl_context) == objects_before


def test_contexts_can_be_created_and_released_repeatedly(gl_context):
    from glpipe.gl import context
    scene = _scene(1)
    first = glpipe.render(scene, 32, 32, backend="egl").color
    for _ in range(5):
        context.release_all()
        assert np.array_equal(glpipe.render(scene, 32, 32, backend="egl").color, first)
    # the session fixture's context object was released: hand the tests a live one again
    gl_context.__dict__.update(context.get_context().__dict__)


FORK_SCRIPT = """
import hashlib, multiprocessing as mp, sys
import glpipe
from glpipe import *

def scene():
    return Scene(objects=[Object(primitives.torus(12, 8), MATERIAL_PRESETS["shiny"], shading="phong")],
                 lights=[Light(position=(2, 3, 4))], camera=Camera(eye=(0, 1, 3)))

def work(q):
    try:
        q.put(hashlib.sha256(glpipe.render(scene(), 48, 48, backend="gl").color.tobytes()).hexdigest())
    except glpipe.BackendError as e:
        q.put("BackendError: " + str(e))

if __name__ == "__main__":
    ctx = mp.get_context(sys.argv[1])
    if sys.argv[2] == "after":
        glpipe.render(scene(), 16, 16, backend="gl")      # the parent starts GL first
    q = ctx.Queue()
    ps = [ctx.Process(target=work, args=(q,)) for _ in range(2)]
    [p.start() for p in ps]
    out = [q.get(timeout=60) for _ in ps]
    [p.join(timeout=60) for p in ps]
    print("\\n".join(out))
"""


@pytest.mark.parametrize("method,when", [("fork", "before"), ("spawn", "after"), ("forkserver", "after"),
                                         ("fork", "after")])
def test_worker_processes_get_their_own_context(method, when, tmp_path, gl_context):
    """Workers render with their own context. A child forked after its parent started GL
    would hang inside Mesa: it gets a BackendError that says what to do instead."""
    script = tmp_path / "fork_test.py"
    script.write_text(FORK_SCRIPT)
    out = subprocess.run([sys.executable, str(script), method, when], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True).stdout.split("\n")
    out = [line for line in out if line]
    assert len(out) == 2
    if method == "fork" and when == "after":
        assert all(line.startswith("BackendError:") and "spawn" in line for line in out)
    else:
        assert out[0] == out[1] and len(out[0]) == 64


@pytest.mark.parametrize("backend", ["egl", "osmesa", "reference"])
def test_same_scene_same_bits_100_times(backend, gl_context):
    scene = glpipe.load_scene(ROOT / "examples" / "torus_spot.toml")
    first = glpipe.render(scene, 64, 64, backend=backend)
    for _ in range(99):
        f = glpipe.render(scene, 64, 64, backend=backend)
        assert np.array_equal(f.color, first.color) and np.array_equal(f.depth, first.depth)


def test_same_bits_across_processes(gl_context):
    code = ("import hashlib, glpipe; s = glpipe.load_scene('examples/brick_bump.toml'); "
            "print(*[hashlib.sha256(glpipe.render(s, 64, 64, backend=b).color.tobytes()).hexdigest() "
            "for b in ('egl', 'reference')])")
    runs = {subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout for _ in range(2)}
    scene = glpipe.load_scene(ROOT / "examples" / "brick_bump.toml")
    here = " ".join(hashlib.sha256(glpipe.render(scene, 64, 64, backend=b).color.tobytes()).hexdigest()
                    for b in ("egl", "reference"))
    assert runs == {here + "\n"}


def test_an_unchanged_scene_drawn_again_uploads_nothing(gl_context, monkeypatch):
    """Buffers, vertex arrays, textures, programs and uniforms all come from the caches."""
    from glpipe.gl import renderer
    scene = _scene(3)
    first = glpipe.render(scene, 32, 32, backend="gl")
    made = []
    for name in ("buffer", "vertex_array", "texture", "program", "framebuffer"):
        real = getattr(gl_context.ctx, name)
        monkeypatch.setattr(gl_context.ctx, name, lambda *a, _n=name, _r=real, **k: made.append(_n) or _r(*a, **k))
    monkeypatch.setattr(renderer, "_set", lambda prog, name, value: made.append(name))
    again = glpipe.render(scene, 32, 32, backend="gl")
    assert made == []
    assert (again.color == first.color).all()


def test_scenes_sharing_a_program_each_get_their_own_uniforms(gl_context):
    """The uniform cache is keyed by the draw: alternating scenes that compile to the same
    program still render their own images."""
    def scene(colour, eye):
        return Scene(objects=[Object(primitives.sphere(12, 8), dataclasses.replace(MATERIAL_PRESETS["plastic"], diffuse=colour))],
                     lights=[Light(position=(2, 3, 4))], camera=Camera(eye=eye))
    a, b = scene((0.8, 0.1, 0.1), (0, 0.5, 4)), scene((0.1, 0.1, 0.8), (0.5, 0, 3))
    images = [glpipe.render(s, 48, 48, backend="gl").color for s in (a, b, a, b)]
    assert not (images[0] == images[1]).all()
    assert (images[0] == images[2]).all() and (images[1] == images[3]).all()
    assert (images[0] == glpipe.render(a, 48, 48, backend="reference").color).mean() > 0.99
