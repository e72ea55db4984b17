"""Bounded caches: a scene rendered at thousands of sizes, and hundreds of scenes created,
rendered and deleted on one GL context, leave a bounded cache behind (counted exactly here;
the RSS figures are benchmarks/caches.py's)."""
from __future__ import annotations

import gc
import weakref

import numpy as np

import glpipe
from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
from glpipe.scene import prepare as P
from glpipe.scene import primitives


def _scene(i: int, tex_size: int = 8) -> Scene:
    """A scene of its own (mesh, image texture), one of 12 programs."""
    image = np.full((tex_size, tex_size, 4), 1.0, np.float32)
    image[..., 0] = (i % 7) / 7
    lights = [Light(position=(2 - k, 3, 4)) for k in range(1 + (i // 3) % 2)]
    return Scene(objects=[Object(primitives.sphere(8 + i % 3, 6), MATERIAL_PRESETS["plastic"],
                                 shading=("flat", "gouraud", "phong")[i % 3],
                                 textures=[Texture(f"img{i}", image=image, use=("diffuse", "color")[(i // 6) % 2])])],
                 lights=lights, camera=Camera(eye=(0, 0.5, 3)))


def test_one_scene_at_thousands_of_sizes_keeps_a_few(gl_context):
    scene = _scene(0)
    for k in range(3000):
        P.prepare(scene, 1 + k % 100, 1 + k // 100)
    assert P.cached_sizes(scene) == P.SIZES_PER_SCENE
    for k in range(60):                      # through both renderers
        for backend in ("gl", "reference"):
            glpipe.render(scene, 4 + k, 4 + k % 5, backend=backend)
    assert P.cached_sizes(scene) == P.SIZES_PER_SCENE
    assert gl_context.cache_stats()["framebuffers"] == 1
    # the sizes drawn last are kept: an unchanged scene drawn again reuses its Prepared
    assert P.prepare(scene, 63, 3) is P.prepare(scene, 63, 3)
    gc.collect()        # earlier tests' dead scenes leave the count first, not in the middle
    n = P.cached_scenes()
    alive = weakref.ref(scene)
    del scene
    gc.collect()
    assert alive() is None and P.cached_scenes() == n - 1


def test_hundreds_of_deleted_scenes_leave_nothing_on_the_context(gl_context):
    def run(first, n):
        for i in range(first, first + n):
            s = _scene(i)
            glpipe.render(s, 24, 24, backend="gl")
            last[:] = [weakref.ref(s.objects[0].mesh), weakref.ref(s.objects[0].textures[0])]
            del s
    last = []
    keep = _scene(0)
    run(0, 12)                                   # every program once
    gc.collect()
    glpipe.render(keep, 8, 8, backend="gl")      # a render releases the GPU objects of what died
    before = gl_context.cache_stats()
    scenes_before = P.cached_scenes()
    run(100, 300)
    gc.collect()
    # the last scene's mesh and texture died with it (the uniform cache held them)
    assert all(r() is None for r in last)
    assert gl_context.cache_stats()["queued_releases"] > 0
    glpipe.render(keep, 8, 8, backend="gl")
    after = gl_context.cache_stats()
    assert after["objects"] == before["objects"] and after["bytes"] == before["bytes"]
    assert after["programs"] == before["programs"] and after["queued_releases"] == 0
    assert P.cached_scenes() == scenes_before


def test_the_program_cache_is_bounded_and_evicted_programs_render_the_same(gl_context, monkeypatch):
    from glpipe.gl import context
    monkeypatch.setattr(context, "MAX_PROGRAMS", 3)
    scenes = [_scene(i) for i in range(12)]          # 12 programs
    first = [glpipe.render(s, 24, 24, backend="gl").color for s in scenes]
    assert gl_context.cache_stats()["programs"] == 3
    vaos = [k for k in gl_context.meshes if isinstance(k, tuple) and isinstance(k[0], tuple) and k[0][0] == "vao"]
    assert len(vaos) == 3                           # vertex arrays went with their programs
    again = [glpipe.render(s, 24, 24, backend="gl").color for s in scenes]
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert len(gl_context.uniforms_from) <= 3


def test_evicting_programs_hands_the_freed_heap_back(gl_context, monkeypatch):
    """A compile frees the driver's working memory onto the malloc heap, which glibc keeps:
    each eviction hands it back (benchmarks/scenes_rss.py measured the resident set flat with
    it, 10-15 MB higher after a thousand scenes without), and a cache hit does not pay for it."""
    import platform
    from glpipe.gl import context
    if platform.libc_ver()[0] == "glibc":
        assert context._malloc_trim is not None
    context.return_freed_heap()                 # the real call, once
    monkeypatch.setattr(context, "MAX_PROGRAMS", 3)
    calls = []
    monkeypatch.setattr(context, "return_freed_heap", lambda: calls.append(len(gl_context.programs)))
    scenes = [_scene(i) for i in range(12)]     # 12 programs
    for s in scenes:
        glpipe.render(s, 16, 16, backend="gl")
    assert len(calls) >= 9 and all(n == 3 for n in calls)   # after the evictions, not before
    n = len(calls)
    glpipe.render(scenes[-1], 16, 16, backend="gl")          # cached: nothing evicted
    assert len(calls) == n
