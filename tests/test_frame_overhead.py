"""Per-frame work of the GL path for an unchanged scene (issue 16, target 1): readback arrays
reused only once no frame holds them, and the draws' programs and vertex arrays looked up once
per prepared scene, while shader edits and GLPIPE_SHADERS still take effect on the next render.
Counted, never timed (benchmarks/run.py has the figures)."""
from __future__ import annotations

import dataclasses
import gc
import os
import shutil

import numpy as np

import glpipe
import glpipe.scene.prepare
from glpipe import Camera, Light, Material, Object, Scene, Texture, primitives
from glpipe.gl import renderer
from glpipe.gl.shaders import packaged_shader_dir


def _scene(shading="gouraud", textures=()) -> Scene:
    return Scene(objects=[Object(primitives.sphere(16, 8), Material(), shading=shading, textures=textures)],
                 lights=[Light(position=(3.0, 4.0, 5.0))], camera=Camera(eye=(0.0, 0.0, 4.0)),
                 width=48, height=40, name="overhead")


def test_frames_never_share_memory(gl_context):
    scene = _scene()
    a = glpipe.render(scene, backend="gl")
    b = glpipe.render(scene, backend="gl")
    view = b.color[5:9]                       # a view alone keeps its array from reuse
    depth_view = memoryview(b.depth)
    del b
    gc.collect()
    c = glpipe.render(scene, backend="gl")
    for x, y in ((a, c),):
        assert not np.shares_memory(x.color, y.color) and not np.shares_memory(x.depth, y.depth)
    assert not np.shares_memory(view, c.color)
    assert not np.shares_memory(np.asarray(depth_view), c.depth)
    assert np.array_equal(a.color, c.color) and np.array_equal(a.depth, c.depth)
    assert np.array_equal(view, a.color[5:9])


def test_readback_arrays_reused_once_released(gl_context):
    scene = _scene()
    first = glpipe.render(scene, backend="gl")
    # addresses, not the arrays: holding them would keep them from reuse
    where = first.color.base.ctypes.data, first.depth.base.ctypes.data
    expected = first.color.copy(), first.depth.copy()
    del first
    gc.collect()
    again = glpipe.render(scene, backend="gl")
    # no new allocation for a frame of the same size once the last one is gone
    assert (again.color.base.ctypes.data, again.depth.base.ctypes.data) == where
    assert np.array_equal(again.color, expected[0]) and np.array_equal(again.depth, expected[1])
    # frames kept alive take new arrays; the pool keeps a bounded number
    kept = [glpipe.render(scene, backend="gl") for _ in range(2 * renderer.READBACK_POOL)]
    assert len({f.color.base.ctypes.data for f in kept + [again]}) == len(kept) + 1
    assert [len(v) for v in gl_context.readback.values()] == [renderer.READBACK_POOL]
    # frames larger than READBACK_POOL_PIXELS are not pooled
    c, _ = renderer.readback_arrays(gl_context, renderer.READBACK_POOL_PIXELS + 1, 1)
    assert c.shape == (1, renderer.READBACK_POOL_PIXELS + 1, 4)
    assert (renderer.READBACK_POOL_PIXELS + 1, 1) not in gl_context.readback


def test_unchanged_scene_is_not_looked_up_again(gl_context, monkeypatch):
    scene = _scene("phong", (Texture("checker", use="diffuse", scale=(4, 4)),))
    first = glpipe.render(scene, backend="gl")
    calls = []
    real_slots, real_sources = renderer.texture_slots, renderer._program_sources
    monkeypatch.setattr(renderer, "texture_slots", lambda *a, **k: calls.append("slots") or real_slots(*a, **k))
    monkeypatch.setattr(renderer, "_program_sources",
                        lambda *a, **k: calls.append("sources") or real_sources(*a, **k))
    for _ in range(3):
        f = glpipe.render(scene, backend="gl")
        assert np.array_equal(f.color, first.color) and np.array_equal(f.depth, first.depth)
    assert calls == []
    # a camera change is a new prepared scene: looked up once, then reused
    moved = glpipe.render(scene, camera=Camera(eye=(0.5, 0.0, 4.0)), backend="gl")
    assert calls and not np.array_equal(moved.color, first.color)


def test_edited_shader_file_is_used_by_the_next_render_of_the_same_scene(gl_context, tmp_path):
    d = tmp_path / "sh"
    shutil.copytree(packaged_shader_dir(), d)
    scene = _scene("phong")
    before = glpipe.render(scene, backend="gl", shaders=d)
    assert glpipe.render(scene, backend="gl", shaders=d).color.tobytes() == before.color.tobytes()
    light = d / "lighting.glsl"
    text = light.read_text(encoding="utf-8")
    old = "    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);"
    assert old in text
    light.write_text(text.replace(old, "    return vec3(1.0, 0.0, 0.0);"), encoding="utf-8")
    st = light.stat()                         # a new stamp even on a coarse-mtime filesystem
    os.utime(light, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    after = glpipe.render(scene, backend="gl", shaders=d)
    covered = after.color[..., 3] > 0
    assert covered.sum() > 100 and np.all(after.color[covered][:, :3] == (255, 0, 0))
    # the shipped shaders again for the same scene: today's image
    assert np.array_equal(glpipe.render(scene, backend="gl").color, before.color)


def test_plans_are_dropped_with_their_scenes(gl_context):
    gc.collect()
    start = len(gl_context.draw_plans)
    for i in range(20):
        glpipe.render(_scene(("flat", "gouraud", "phong")[i % 3]), backend="gl")
    gc.collect()
    assert len(gl_context.draw_plans) <= start + 1


def test_one_sided_objects_compile_without_the_back_colour(gl_context):
    def defines_of(scene):
        glpipe.render(scene, backend="gl")
        plan = gl_context.draw_plans[id(glpipe.scene.prepare.prepare(scene))]
        vs, fs = plan.items[0][3]
        return vs.text, fs.text
    for shading in ("flat", "gouraud"):
        one = _scene(shading)
        vs, fs = defines_of(one)
        assert "#define SINGLE_SIDED 1" in vs and "#define SINGLE_SIDED 1" in fs
        two = Scene(objects=[dataclasses.replace(one.objects[0], two_sided=True)], lights=one.lights,
                    camera=one.camera, width=48, height=40)
        assert "#define SINGLE_SIDED" not in defines_of(two)[0]
        # the same image either way for front faces (a closed sphere shows no back face)
        a, b = glpipe.render(one, backend="gl"), glpipe.render(two, backend="gl")
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)


def test_plan_survives_its_program_being_evicted(gl_context, monkeypatch):
    from glpipe.gl import context as C
    scene = _scene("phong")
    first = glpipe.render(scene, backend="gl")
    monkeypatch.setattr(C, "MAX_PROGRAMS", 1)
    # other programs push this scene's out of the (now one-entry) cache, releasing it
    others = [_scene("gouraud"), _scene("flat", (Texture("checker", use="diffuse"),))]
    for other in others:
        glpipe.render(other, backend="gl")
    again = glpipe.render(scene, backend="gl")
    assert np.array_equal(again.color, first.color) and np.array_equal(again.depth, first.depth)
    plan = gl_context.draw_plans[id(glpipe.scene.prepare.prepare(scene))]
    assert plan.short[0][3] is next(reversed(gl_context.programs.values()))


def test_relative_shader_directory_follows_the_working_directory(gl_context, tmp_path, monkeypatch):
    scene = _scene("phong")
    for name, red in (("a", True), ("b", False)):
        d = tmp_path / name / "sh"
        shutil.copytree(packaged_shader_dir(), d)
        if red:
            light = d / "lighting.glsl"
            old = "    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);"
            light.write_text(light.read_text(encoding="utf-8").replace(old, "    return vec3(1.0, 0.0, 0.0);"),
                             encoding="utf-8")
    monkeypatch.chdir(tmp_path / "a")
    red = glpipe.render(scene, backend="gl", shaders="sh")
    monkeypatch.chdir(tmp_path / "b")
    plain = glpipe.render(scene, backend="gl", shaders="sh")
    assert np.array_equal(plain.color, glpipe.render(scene, backend="gl").color)
    assert not np.array_equal(plain.color, red.color)
