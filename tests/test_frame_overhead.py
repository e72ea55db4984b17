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
    # a camera change is a new prepared scene of the same objects and light kinds: its matrices
    # are new, its programs, texture slots and vertex arrays those of the last plan (a _Shape)
    moved = glpipe.render(scene, camera=Camera(eye=(0.5, 0.0, 4.0)), backend="gl")
    assert calls == [] and not np.array_equal(moved.color, first.color)
    gl_context.plan_shapes.clear()
    renderer._repeat[0] = renderer._last_full[0] = None
    looked_up = glpipe.render(scene, camera=Camera(eye=(0.5, 0.0, 4.0)), backend="gl")
    assert calls and _same(looked_up, moved)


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


# ------------------------------------------------------------------ the same render again
# glpipe.gl.renderer._Repeat: the last plain render replayed when the same scene is rendered
# again with the same arguments. Each test below changes one thing the replay depends on and
# checks the image is the one a full render gives (the replay dropped first), not the replayed one.

def _replays(monkeypatch) -> list:
    """Counts the renders that replayed the last one."""
    calls = []
    real = renderer._draw_again
    monkeypatch.setattr(renderer, "_draw_again", lambda *a: calls.append(1) or real(*a))
    return calls


def _full(scene, **kw):
    """A render with no replay to take (the next render of the same scene keeps this one)."""
    renderer._repeat[0] = None
    renderer._last_full[0] = None
    frame = glpipe.render(scene, backend="gl", **kw)
    assert renderer._repeat[0] is None
    return frame


def _same(a, b) -> bool:
    return np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)


def test_unchanged_scene_replays_the_last_render_with_the_same_frame(gl_context, monkeypatch):
    scene = _scene("phong", (Texture("checker", use="diffuse", scale=(4, 4)),))
    first = _full(scene)
    replays = _replays(monkeypatch)
    # the first render of a scene is not kept (a loop over cameras would never replay it), the second is
    assert _same(glpipe.render(scene, backend="gl"), first) and replays == []
    assert renderer._repeat[0] is not None and renderer._repeat[0].scene() is scene
    plans = []
    real_plan = renderer._draw_plan
    monkeypatch.setattr(renderer, "_draw_plan", lambda *a: plans.append(1) or real_plan(*a))
    again = glpipe.render(scene, backend="gl")
    assert replays == [1] and plans == []
    # the same Frame a full render makes, field by field (the replay builds it without __init__)
    assert type(again) is glpipe.Frame
    for f in dataclasses.fields(glpipe.Frame):
        x, y = getattr(again, f.name), getattr(first, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), f.name
        elif f.name == "timings":
            assert set(x) == set(y) and all(v >= 0 for v in x.values())
        else:
            assert x == y, f.name
    try:
        again.color = None
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("a replayed Frame must be frozen like any other")
    # bound with make_current(): the binding is kept, the replay taken all the same
    gl_context.make_current()
    try:
        kept = glpipe.render(scene, backend="gl")
    finally:
        gl_context.release_current()
    assert replays == [1, 1] and _same(kept, first)


def test_replay_follows_a_changed_scene(gl_context, monkeypatch):
    scene = _scene()
    glpipe.render(scene, backend="gl")
    first = glpipe.render(scene, backend="gl")
    obj = dataclasses.replace(scene.objects[0], material=Material(diffuse=(0.1, 0.9, 0.2)))
    other = dataclasses.replace(scene, objects=(obj,))
    replays = _replays(monkeypatch)
    got = glpipe.render(other, backend="gl")
    assert replays == [] and not _same(got, first) and _same(got, _full(other))
    # another mesh with the same program: its own vertex arrays, not the last plan's
    glpipe.render(scene, backend="gl")
    boxed = dataclasses.replace(scene, objects=(dataclasses.replace(scene.objects[0], mesh=primitives.cube()),))
    got = glpipe.render(boxed, backend="gl")
    gl_context.plan_shapes.clear()
    assert replays == [] and not _same(got, first) and _same(got, _full(boxed))


def test_replay_follows_a_changed_camera(gl_context, monkeypatch):
    scene = _scene()
    first = glpipe.render(scene, backend="gl")
    glpipe.render(scene, backend="gl")
    replays = _replays(monkeypatch)
    cam = Camera(eye=(0.6, 0.2, 4.0))
    got = glpipe.render(scene, camera=cam, backend="gl")
    assert replays == [] and not _same(got, first) and _same(got, _full(scene, camera=cam))
    # and back: the first scene again is drawn with its own matrices, not the moved camera's
    assert _same(glpipe.render(scene, backend="gl"), first)


def test_replay_follows_changed_lights(gl_context, monkeypatch):
    scene = _scene("phong")
    first = glpipe.render(scene, backend="gl")
    glpipe.render(scene, backend="gl")
    replays = _replays(monkeypatch)
    lit = dataclasses.replace(scene, lights=(Light(position=(-3.0, 1.0, 5.0), diffuse=(0.2, 0.4, 1.0)),))
    got = glpipe.render(lit, backend="gl")
    assert replays == [] and not _same(got, first) and _same(got, _full(lit))


def test_replay_follows_a_changed_size(gl_context, monkeypatch):
    scene = _scene()
    glpipe.render(scene, backend="gl")
    first = glpipe.render(scene, backend="gl")
    replays = _replays(monkeypatch)
    got = glpipe.render(scene, 64, 40, backend="gl")
    assert replays == [] and got.color.shape == (40, 64, 4) and _same(got, _full(scene, width=64, height=40))
    again = glpipe.render(scene, backend="gl")       # the scene's own size: drawn again in full
    assert replays == [] and _same(again, first)


def test_replay_follows_an_edited_shader_file(gl_context, tmp_path, monkeypatch):
    d = tmp_path / "sh"
    shutil.copytree(packaged_shader_dir(), d)
    scene = _scene("phong")
    glpipe.render(scene, backend="gl", shaders=d)
    glpipe.render(scene, backend="gl", shaders=d)        # the second is kept
    replays = _replays(monkeypatch)
    before = glpipe.render(scene, backend="gl", shaders=d)
    assert replays == [1]
    light = d / "lighting.glsl"
    text = light.read_text(encoding="utf-8")
    old = "    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);"
    light.write_text(text.replace(old, "    return vec3(1.0, 0.0, 0.0);"), encoding="utf-8")
    st = light.stat()                         # a new stamp even on a coarse-mtime filesystem
    os.utime(light, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    after = glpipe.render(scene, backend="gl", shaders=d)
    covered = after.color[..., 3] > 0
    assert replays == [1] and not _same(after, before)
    assert covered.sum() > 100 and np.all(after.color[covered][:, :3] == (255, 0, 0))
    light.unlink()                            # a file gone: drawn in full, which says so
    try:
        glpipe.render(scene, backend="gl", shaders=d)
    except glpipe.ShaderError as e:
        assert "lighting.glsl" in str(e)
    else:
        raise AssertionError("a render with an include deleted must fail")
    assert replays == [1]


def test_replay_follows_the_shader_directory_variable(gl_context, tmp_path, monkeypatch):
    d = tmp_path / "sh"
    shutil.copytree(packaged_shader_dir(), d)
    light = d / "lighting.glsl"
    old = "    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);"
    light.write_text(light.read_text(encoding="utf-8").replace(old, "    return vec3(1.0, 0.0, 0.0);"),
                     encoding="utf-8")
    scene = _scene("phong")
    monkeypatch.delenv("GLPIPE_SHADERS", raising=False)
    glpipe.render(scene, backend="gl")
    plain = glpipe.render(scene, backend="gl")
    replays = _replays(monkeypatch)
    monkeypatch.setenv("GLPIPE_SHADERS", str(d))
    red = glpipe.render(scene, backend="gl")
    assert replays == [] and not _same(red, plain) and _same(red, _full(scene))
    monkeypatch.delenv("GLPIPE_SHADERS")
    assert _same(glpipe.render(scene, backend="gl"), plain)


def test_no_replay_after_another_draw_on_the_context(gl_context, monkeypatch):
    # render_views draws through the same programs without becoming the last render: their
    # matrices are then the last view's, and a replay would draw the scene from there
    scene = _scene("phong")
    glpipe.render(scene, backend="gl")
    first = glpipe.render(scene, backend="gl")
    replays = _replays(monkeypatch)
    moved = glpipe.render_views(scene, [Camera(eye=(1.0, 0.5, 4.0))], backend="gl")[0]
    got = glpipe.render(scene, backend="gl")
    assert replays == [] and not _same(moved, first) and _same(got, first)


def test_replay_sets_the_gl_state_other_code_changed(gl_context, monkeypatch):
    import moderngl
    scene = _scene("phong")
    glpipe.render(scene, backend="gl")
    first = glpipe.render(scene, backend="gl")
    replays = _replays(monkeypatch)
    gl_context.make_current()
    try:
        ctx = gl_context.ctx
        other = ctx.simple_framebuffer((8, 8))
        other.use()
        ctx.viewport = (0, 0, 3, 3)
        ctx.enable_only(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        ctx.cull_face = "front"
        ctx.front_face = "cw"
        ctx.depth_func = ">"
        ctx.provoking_vertex = moderngl.LAST_VERTEX_CONVENTION
        got = glpipe.render(scene, backend="gl")
        ctx.blend_func = moderngl.DEFAULT_BLENDING
        other.release()
    finally:
        gl_context.release_current()
    assert replays == [1] and _same(got, first)


def _redden(light):
    old = "    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);"
    text = light.read_text(encoding="utf-8")
    assert old in text
    return text.replace(old, "    return vec3(1.0, 0.0, 0.0);")


def _all_red(frame) -> bool:
    covered = frame.color[..., 3] > 0
    return covered.sum() > 100 and bool(np.all(frame.color[covered][:, :3] == (255, 0, 0)))


def test_replay_stats_the_shader_files_where_they_are_not_watched(gl_context, tmp_path, monkeypatch):
    # a network or FUSE filesystem (no inotify events for changes made elsewhere): a stat per file
    from glpipe.gl import shaders
    monkeypatch.setattr(shaders.WATCH, "watch", lambda files: False)
    d = tmp_path / "sh"
    shutil.copytree(packaged_shader_dir(), d)
    scene = _scene("phong")
    glpipe.render(scene, backend="gl", shaders=d)
    glpipe.render(scene, backend="gl", shaders=d)
    assert renderer._repeat[0].watched is False
    replays = _replays(monkeypatch)
    before = glpipe.render(scene, backend="gl", shaders=d)
    light = d / "lighting.glsl"
    light.write_text(_redden(light), encoding="utf-8")
    st = light.stat()
    os.utime(light, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    after = glpipe.render(scene, backend="gl", shaders=d)
    assert replays == [1] and _all_red(after) and not _same(after, before)


def test_replay_watches_a_shader_file_replaced_at_the_same_path(gl_context, tmp_path, monkeypatch):
    # an editor that writes a new file and renames it over the old one, with the old time and
    # size (cp -p): its status-change time differs, so that render reloads the shaders (the same
    # text: the same image), the next one replays again, and it must watch the new file from then on
    d = tmp_path / "sh"
    shutil.copytree(packaged_shader_dir(), d)
    scene = _scene("phong")
    glpipe.render(scene, backend="gl", shaders=d)
    glpipe.render(scene, backend="gl", shaders=d)
    if not renderer._repeat[0].watched:
        import pytest
        pytest.skip(f"no inotify for {tmp_path}: the stat path is tested above")
    replays = _replays(monkeypatch)
    before = glpipe.render(scene, backend="gl", shaders=d)
    light = d / "lighting.glsl"
    st = light.stat()
    fresh = d / "lighting.glsl.new"
    fresh.write_bytes(light.read_bytes())
    os.utime(fresh, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(fresh, light)
    same = glpipe.render(scene, backend="gl", shaders=d)
    assert replays == [1] and _same(same, before)
    again = glpipe.render(scene, backend="gl", shaders=d)
    assert replays == [1, 1] and _same(again, before)
    text = _redden(light)
    with open(light, "r+", encoding="utf-8") as f:        # in place: the new file's inode
        f.write(text)
        f.truncate()
    st = light.stat()
    os.utime(light, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    after = glpipe.render(scene, backend="gl", shaders=d)
    assert replays == [1, 1] and _all_red(after)


def _plan_lookups(monkeypatch) -> list:
    calls = []
    real = renderer._program_sources
    monkeypatch.setattr(renderer, "_program_sources", lambda *a, **k: calls.append(1) or real(*a, **k))
    return calls


def test_camera_change_keeps_the_programs_until_the_light_kinds_change(gl_context, monkeypatch):
    scene = _scene("phong")
    glpipe.render(scene, backend="gl")
    calls = _plan_lookups(monkeypatch)
    moved = glpipe.render(scene, camera=Camera(eye=(0.0, 1.0, 4.0)), backend="gl")
    assert calls == []
    # the same lights, moved (new eye-space positions, the same kinds): the same programs
    lights = (Light(position=(-2.0, 1.0, 4.0)),)
    glpipe.render(dataclasses.replace(scene, lights=lights), backend="gl")
    assert calls == []
    # a spot light is another program (LIGHTS_SPOT): looked up, and its image a full render's
    spot = dataclasses.replace(scene, lights=(Light(position=(0.0, 0.0, 5.0), spot_direction=(0.0, 0.0, -1.0),
                                                    spot_cutoff=8.0),))
    got = glpipe.render(spot, backend="gl")
    assert calls
    gl_context.plan_shapes.clear()
    assert _same(got, _full(spot)) and not _same(got, glpipe.render(scene, backend="gl"))
    assert not _same(moved, glpipe.render(scene, backend="gl"))


def test_camera_change_after_a_shader_edit_compiles_the_edited_file(gl_context, tmp_path, monkeypatch):
    d = tmp_path / "sh"
    shutil.copytree(packaged_shader_dir(), d)
    scene = _scene("phong")
    glpipe.render(scene, backend="gl", shaders=d)
    light = d / "lighting.glsl"
    light.write_text(_redden(light), encoding="utf-8")
    st = light.stat()
    os.utime(light, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    moved = glpipe.render(scene, camera=Camera(eye=(0.0, 1.0, 4.0)), backend="gl", shaders=d)
    assert _all_red(moved)


def test_shapes_are_dropped_with_their_objects(gl_context):
    gc.collect()
    for i in range(10):
        glpipe.render(_scene(("flat", "gouraud", "phong")[i % 3]), backend="gl")
    gc.collect()
    assert len(gl_context.plan_shapes) <= 1
