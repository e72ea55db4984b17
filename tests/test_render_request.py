"""glpipe.RenderRequest, the one description of a render (issue 22 item 15); render_views with
passes and samples (item 8); what a multisampled frame's depth describes (item 1)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe import Camera, RenderRequest
from glpipe.frame import PASSES
from glpipe.reference import depth as ref_depth

ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("color", "depth", *PASSES)


def _same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        else:
            assert np.array_equal(x, y), name
    assert (a.samples, a.msaa_depth, a.sample_positions) == (b.samples, b.msaa_depth, b.sample_positions)


def _scene():
    return glpipe.load_scene(ROOT / "examples" / "interpenetrating.toml")


def _orbit(n):
    return [Camera(eye=(4 * math.cos(2 * math.pi * i / n), 0.8 + 0.3 * i, 4 * math.sin(2 * math.pi * i / n)),
                   target=(0.0, 0.0, 0.0), fov_y=40.0 + 5.0 * i, near=0.5, far=20.0) for i in range(n)]


# ---------------------------------------------------------------- the request itself
def test_request_is_checked_and_resolved_once():
    scene = _scene()
    cam = _orbit(1)[0]
    r = RenderRequest(scene, camera=cam, passes="object_id, normal,object_id", width=33)
    assert r.scene.camera is cam and r.camera is cam and scene.camera is not cam
    assert r.passes == ("object_id", "normal")
    assert r.size == (33, scene.height) and r.samples == scene.samples and r.msaa_depth == "center"
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.samples = 4
    # derived requests are checked again, and the camera is applied to the drawn scene once
    r2 = dataclasses.replace(r, samples=4)
    assert r2.samples == 4 and r2.scene is r.scene
    other = _orbit(2)[1]
    r3 = r.with_camera(other)
    assert r3.scene.camera is other and r3.camera is other and r3.passes == r.passes and r3.width == 33


@pytest.mark.parametrize("options,error,match", [
    ({"samples": 3}, glpipe.SceneError, "render: samples must be 1, 2 or 4"),
    ({"backend": "nonsense"}, glpipe.BackendError, "unknown backend 'nonsense'"),
    ({"backend": "reference", "device": 0}, glpipe.BackendError, "selects an EGL device"),
    ({"passes": ("depth_map",)}, glpipe.UsageError, "unknown pass 'depth_map'"),
    ({"passes": ("object_id",), "depth_only": True}, glpipe.UsageError, "depth_only"),
    ({"camera": "front"}, glpipe.SceneError, "camera must be a glpipe.Camera"),
    ({"msaa_depth": "centre"}, glpipe.UsageError, "msaa_depth must be one of 'center', 'nearest', 'sample0'"),
    ({"width": 0}, glpipe.SceneError, "image width must be a positive integer"),
])
def test_request_errors_are_renders_errors(options, error, match):
    """The request raises what glpipe.render raises for the same arguments: it is the check."""
    with pytest.raises(error, match=match):
        RenderRequest(_scene(), **options)
    with pytest.raises(error, match=match):
        glpipe.render(_scene(), **options)


def test_request_needs_a_scene():
    with pytest.raises(glpipe.SceneError, match="render: scene must be a glpipe.Scene, got str"):
        RenderRequest("examples/cube.toml")
    with pytest.raises(glpipe.UsageError, match="request must be a glpipe.RenderRequest"):
        glpipe.render_request({"scene": _scene()})


def test_render_request_is_render(backend):
    scene = _scene()
    options = dict(width=40, height=32, passes=PASSES, camera=_orbit(1)[0])
    _same(glpipe.render(scene, backend=backend, **options),
          glpipe.render_request(RenderRequest(scene, backend=backend, **options)))


# ---------------------------------------------------------------- item 8: render_views takes every option
@pytest.mark.parametrize("samples", [1, 4])
def test_render_views_with_passes_and_samples_is_separate_renders(backend, samples):
    """Each view identical to its own render with the same options: before, render_views had
    neither passes nor samples (TypeError)."""
    scene, cameras = _scene(), _orbit(3)
    views = glpipe.render_views(scene, cameras, 40, 32, backend=backend, passes=PASSES, samples=samples)
    assert len(views) == 3
    for cam, view in zip(reversed(cameras), reversed(views)):
        _same(view, glpipe.render(scene, 40, 32, backend=backend, camera=cam, passes=PASSES, samples=samples))
    assert views[0].samples == samples and views[0].object_id is not None


def test_render_views_msaa_depth_modes(backend):
    scene, cameras = _scene(), _orbit(2)
    for mode in ("nearest", "sample0"):
        views = glpipe.render_views(scene, cameras, 40, 32, backend=backend, samples=4, msaa_depth=mode)
        for cam, view in zip(cameras, views):
            _same(view, glpipe.render(scene, 40, 32, backend=backend, camera=cam, samples=4, msaa_depth=mode))


# ---------------------------------------------------------------- item 1: MSAA depth at the pixel the ids describe
def _far_with_an_id(frame):
    return int(((frame.object_id >= 0) & (frame.depth == 1.0)).sum())


def test_msaa_depth_is_at_the_pixel_centre_by_default(backend):
    """The issue's symptom: with samples=4, depth was sample 0's (about (-0.125, +0.375) px
    from the centre) while object_id is the centre's, so pixels had an object id and the far
    depth. By default the depth is the centre's: exactly the single-sample render's."""
    scene = _scene()
    aa = glpipe.render(scene, 96, 80, backend=backend, samples=4, passes=("object_id",))
    one = glpipe.render(scene, 96, 80, backend=backend, samples=1, passes=("object_id",))
    assert aa.msaa_depth == "center"
    assert _far_with_an_id(aa) == 0
    assert np.array_equal(aa.depth, one.depth) and np.array_equal(aa.object_id, one.object_id)
    assert not np.array_equal(aa.color, one.color)          # the colour is still anti-aliased
    # sample 0's depth, only when asked: the symptom is there (the test above can fail)
    s0 = glpipe.render(scene, 96, 80, backend=backend, samples=4, passes=("object_id",), msaa_depth="sample0")
    assert s0.msaa_depth == "sample0" and _far_with_an_id(s0) > 0
    assert np.array_equal(s0.color, aa.color) and np.array_equal(s0.object_id, aa.object_id)


def test_msaa_nearest_depth_is_the_smallest_sample(backend):
    """"nearest": per pixel the smallest of the samples' depths, stored as the depth blit
    stores sample 0's (the fetched value written as a fragment depth)."""
    from glpipe.gl.renderer import render_samples as gl_samples
    from glpipe.reference.render import render_samples as ref_samples
    scene = _scene()
    frame = glpipe.render(scene, 64, 48, backend=backend, samples=4, msaa_depth="nearest")
    _, sample_depths = (gl_samples if backend == "gl" else ref_samples)(scene, 64, 48, samples=4)
    expect = ref_depth.to_window_depth(ref_depth.quantize(sample_depths.min(axis=0)))
    assert np.array_equal(frame.depth, expect)
    assert (frame.depth <= glpipe.render(scene, 64, 48, backend=backend, samples=4, msaa_depth="sample0").depth).all()


@pytest.mark.parametrize("mode", ["center", "nearest", "sample0"])
def test_msaa_depth_modes_agree_between_backends(mode, gl_context):
    for name in ("interpenetrating", "red_in_green"):
        scene = glpipe.load_scene(ROOT / "examples" / f"{name}.toml")
        gl = glpipe.render(scene, 40, 32, samples=4, msaa_depth=mode, passes=("object_id", "face_id"))
        ref = glpipe.render(scene, 40, 32, backend="reference", samples=4, msaa_depth=mode,
                            passes=("object_id", "face_id"))
        assert np.array_equal(gl.depth, ref.depth), (name, int((gl.depth != ref.depth).sum()))
        assert np.array_equal(gl.object_id, ref.object_id) and np.array_equal(gl.face_id, ref.face_id)
        depth_only = glpipe.render(scene, 40, 32, samples=4, msaa_depth=mode, depth_only=True)
        assert np.array_equal(depth_only.depth, gl.depth), name


def test_msaa_depth_conforms(backend):
    """Conformance mode knows what each frame's depth is (Frame.msaa_depth)."""
    scene = _scene()
    for mode in ("center", "nearest", "sample0"):
        frame = glpipe.render(scene, 32, 24, backend=backend, samples=4, msaa_depth=mode)
        assert glpipe.compare(frame, scene, mode="conformance"), mode


def test_cli_msaa_depth_option(tmp_path, gl_context):
    """`glpipe render --samples 4 --passes depth,object_id [--msaa-depth M]`: the depth written
    is the request's (the centre's by default)."""
    from glpipe.tools.cli import main
    path = ROOT / "examples" / "interpenetrating.toml"
    scene = glpipe.load_scene(path)
    for mode in (None, "sample0", "nearest"):
        out = tmp_path / f"{mode}.png"
        extra = [] if mode is None else ["--msaa-depth", mode]
        assert main(["render", str(path), "-o", str(out), "--size", "96x80", "--samples", "4",
                     "--passes", "depth,object_id", *extra]) == 0
        expect = glpipe.render(scene, 96, 80, samples=4, msaa_depth=mode or "center")
        assert np.array_equal(np.load(tmp_path / f"{mode}.depth.npy"), expect.depth), mode
        ids = np.load(tmp_path / f"{mode}.object_id.npy")
        far_with_id = _far_with_an_id(dataclasses.replace(expect, object_id=ids))
        if mode is None:
            assert far_with_id == 0
        elif mode == "sample0":
            assert far_with_id > 0          # the symptom, asked for


def test_only_the_asked_passes_are_drawn_and_old_shader_copies_still_work(tmp_path, gl_context):
    """GL draws and attaches only the passes asked (each output under its PASS_<NAME>); a shader
    copy written before those defines (every output under PASSES) still gives the same passes:
    its outputs past the attachments are discarded."""
    import shutil
    from glpipe.gl.shaders import packaged_shader_dir
    old = tmp_path / "old-shaders"
    shutil.copytree(packaged_shader_dir(), old)
    for f in old.iterdir():
        text = f.read_text()
        for name in PASSES:
            text = text.replace(f"#ifdef PASS_{name.upper()}", "#ifdef PASSES")
        f.write_text(text)
    scene = _scene()
    full = glpipe.render(scene, 48, 40, passes=PASSES)
    for asked in (("object_id",), ("face_id",), ("normal",), ("texcoord",), ("face_id", "texcoord"), PASSES):
        for shaders in (None, old):
            f = glpipe.render(scene, 48, 40, passes=asked, shaders=shaders)
            assert np.array_equal(f.color, full.color) and np.array_equal(f.depth, full.depth), (asked, shaders)
            for name in PASSES:
                got = getattr(f, name)
                assert (got is None) == (name not in asked), (asked, name)
                if got is not None:
                    assert np.array_equal(got, getattr(full, name)), (asked, name, shaders)


def test_unit_normals_is_the_plain_formula_bit_for_bit():
    """frame.unit_normals (covered pixels only, optionally row-flipped) against the formula it
    stands for, v * (1 / sqrt(x*x + y*y + z*z)) in float32, 0 where not covered."""
    from glpipe.frame import unit_normals
    rng = np.random.default_rng(7)
    v = rng.standard_normal((37, 53, 4)).astype(np.float32)
    v[3, 4] = 0                                     # a covered zero normal: nan, as the formula gives
    v[5, :5, :3] = np.float32(1e-30)                # tiny: the dot underflows
    covered = rng.random((37, 53)) < 0.4
    covered[3, 4] = covered[5, :5] = True
    f32 = np.float32
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    with np.errstate(all="ignore"):
        d = (x * x + y * y) + z * z
        expect = np.where(covered[..., None], v[..., :3] * (f32(1) / np.sqrt(d))[..., None], f32(0))
    for got in (unit_normals(v, covered), unit_normals(v[::-1], covered[::-1], flip_rows=True),
                unit_normals(v[..., :3], covered)):
        assert got.dtype == np.float32 and got.shape == (37, 53, 3)
        assert np.array_equal(got.view(np.uint32), expect.astype(np.float32).view(np.uint32))
