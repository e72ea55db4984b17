"""Multisample anti-aliasing: GL against the reference sample by sample.

Each sample's coverage, depth and colour is read from the driver's multisample buffer
(``glpipe.gl.renderer.render_samples``, ``texelFetch`` of every sample) and compared with the
reference's sample buffers; the resolved frames are compared under the usual policy.
"""
from __future__ import annotations

import moderngl
import numpy as np
from PIL import Image
import pytest

import glpipe
from glpipe import Camera, Light, Material, Mesh, Object, Scene, primitives
from glpipe.reference import clip, depth, msaa, rasterize, transform
from glpipe.reference.render import render_samples as reference_samples

from conftest import EXAMPLES


def _gl_samples(scene, w, h, samples=4):
    from glpipe.gl.renderer import render_samples
    return render_samples(scene, w, h, samples=samples)


def assert_samples_match(scene, w, h, samples=4, color_tolerance=1):
    """Per-sample coverage and depth identical, colour within ``color_tolerance``/255;
    returns the largest colour difference and how many samples show it."""
    gc, gd = _gl_samples(scene, w, h, samples)
    rc, rd = reference_samples(scene, w, h, samples=samples)
    covered = gc[..., 3] > 0
    bad = np.argwhere(covered != (rc[..., 3] > 0))
    assert len(bad) == 0, f"{len(bad)} samples covered differently, first (sample, row, col): {bad[:5].tolist()}"
    assert np.array_equal(gd, rd), f"{(gd != rd).sum()} samples with a different depth"
    diff = np.abs(gc.astype(int) - rc.astype(int))[covered].max(axis=-1, initial=0)
    assert diff.max(initial=0) <= color_tolerance
    return int(diff.max(initial=0)), int((diff > 0).sum())


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_examples_agree_sample_for_sample(path, gl_context):
    """Every example at 4 samples: each sample's coverage and depth identical, its colour
    within 1/255 (the single-sample policy; measured: exact except the checker floor's
    texture, 1/255 at about a third of its samples, as without MSAA), and the resolved
    frames agree under the policy with identical alpha (coverage counts)."""
    scene = glpipe.load_scene(path)
    assert_samples_match(scene, 40, 32)
    gl = glpipe.render(scene, 40, 32, samples=4)
    ref = glpipe.render(scene, 40, 32, backend="reference", samples=4)
    assert np.array_equal(gl.color[..., 3], ref.color[..., 3])
    assert np.array_equal(gl.depth, ref.depth)
    result = glpipe.compare(gl, ref)
    assert result, result.summary()


def _grid_soup(rng, n, width, height, margin=3):
    """(n*3, 4) float32 clip-space triangles with corners on the 1/8-pixel grid, where
    edges run exactly through sample positions (the fill rule decides them), half sharing
    an edge with their predecessor, a fifth tiny, some corners outside the viewport."""
    gx = rng.integers(-8 * margin, 8 * (width + margin), size=(n, 3))
    gy = rng.integers(-8 * margin, 8 * (height + margin), size=(n, 3))
    tiny = rng.random(n) < 0.2
    gx[tiny] = gx[tiny, :1] + rng.integers(-12, 13, (tiny.sum(), 3))
    gy[tiny] = gy[tiny, :1] + rng.integers(-12, 13, (tiny.sum(), 3))
    P = np.zeros((n, 3, 4))
    P[..., 0] = gx / 8.0 / width * 2 - 1
    P[..., 1] = gy / 8.0 / height * 2 - 1
    P[..., 2] = rng.uniform(-0.9, 0.9, (n, 3))
    P[..., 3] = 1.0
    P[1::2, 0], P[1::2, 1] = P[0::2, 1], P[0::2, 0]
    return P.reshape(-1, 4).astype(np.float32)


ID_VS = "#version 330\nin vec4 a_pos; void main() { gl_Position = a_pos; }\n"
ID_FS = """#version 330
out vec4 f;
void main() {
    int id = gl_PrimitiveID + 1;
    f = vec4(float(id & 255), float((id >> 8) & 255), float((id >> 16) & 255), 255.0) / 255.0;
}
"""


def _gl_sample_ids(gl_context, pos_clip, width, height, cull, depth_test):
    from glpipe.gl.renderer import read_samples
    ctx = gl_context.ctx
    with gl_context.bound():
        prog = ctx.program(vertex_shader=ID_VS, fragment_shader=ID_FS)
        made = [ctx.texture((width, height), 4, samples=4), ctx.depth_texture((width, height), samples=4)]
        fbo = ctx.framebuffer([made[0]], made[1])
        vbo = ctx.buffer(pos_clip.tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "4f", "a_pos")])
        try:
            fbo.use()
            ctx.viewport = (0, 0, width, height)
            ctx.front_face = "ccw"
            if cull == "none":
                ctx.disable(moderngl.CULL_FACE)
            else:
                ctx.enable(moderngl.CULL_FACE)
                ctx.cull_face = cull
            (ctx.enable if depth_test else ctx.disable)(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
            ctx.depth_mask = True
            ctx.clear(0, 0, 0, 0, depth=1.0)
            vao.render(moderngl.TRIANGLES)
            color, z = read_samples(gl_context, fbo)
        finally:
            ctx.disable(moderngl.CULL_FACE)
            for obj in (vao, vbo, fbo, *made, prog):
                obj.release()
    img = color[:, ::-1].astype(np.int64)                     # row 0 = bottom
    return img[..., 0] + (img[..., 1] << 8) + (img[..., 2] << 16) - 1, z[:, ::-1]


def _reference_sample_ids(pos_clip, width, height, cull, depth_test):
    tris = pos_clip.reshape(-1, 3, 4)
    c = clip.clip_triangles(tris, np.zeros((len(tris), 3, 1), np.float32))
    win = transform.viewport_transform(c.pos_clip, width, height, c.made)
    outside = rasterize.driver_outside(tris).any(axis=1)
    pipeline = rasterize.draw_pipeline_faces(outside, rasterize.BATCH_TRIANGLES_ARRAYS)
    t, f = msaa.sample_coverage(win, width, height, 4, cull, float_cull=pipeline[c.source])
    src = c.source[t.source[f.tri]]
    n = width * height
    where = f.sample * n + f.y * width + f.x
    ids = np.full(4 * n, -1, np.int64)
    zbuf = np.full(4 * n, depth.DEPTH_MAX, np.int64)
    if depth_test:
        vis = depth.resolve(where, depth.quantize(msaa.sample_depth(t, f, 4)), src, zbuf)
        ids[where[vis]] = src[vis]
    else:
        np.maximum.at(ids, where, src)
    return ids.reshape(4, height, width), msaa.fetched_depth(zbuf).reshape(4, height, width)


@pytest.mark.parametrize("cull", ["none", "back"])
@pytest.mark.parametrize("seed", range(3))
def test_random_soup_sample_coverage_is_identical(seed, cull, gl_context):
    """600 triangles with corners on the 1/8-pixel grid (edges through samples), some
    clipped: which triangle covers each sample last is the driver's, sample by sample."""
    rng = np.random.default_rng(300 + seed)
    W, H = 48, 40
    P = _grid_soup(rng, 600, W, H)
    gl_ids, _ = _gl_sample_ids(gl_context, P, W, H, cull, depth_test=False)
    ref_ids, _ = _reference_sample_ids(P, W, H, cull, depth_test=False)
    bad = np.argwhere(gl_ids != ref_ids)
    assert len(bad) == 0, f"{len(bad)} samples differ, first (sample, row from bottom, col): {bad[:5].tolist()}"


@pytest.mark.parametrize("seed", range(2))
def test_random_soup_sample_depth_is_identical(seed, gl_context):
    """With the depth test on: the visible triangle and the stored depth of every sample."""
    rng = np.random.default_rng(400 + seed)
    W, H = 48, 40
    P = _grid_soup(rng, 800, W, H)
    gl_ids, gl_z = _gl_sample_ids(gl_context, P, W, H, "none", depth_test=True)
    ref_ids, ref_z = _reference_sample_ids(P, W, H, "none", depth_test=True)
    assert (gl_ids == ref_ids).all()
    assert np.array_equal(gl_z, ref_z)


def _lit_soup(n, seed, spread=3.0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-spread, spread, (n, 1, 3)) + rng.normal(scale=0.6, size=(n, 3, 3))
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(n * 3).reshape(-1, 3)
    return Mesh(pos.reshape(-1, 3), nrm, idx, idx, closed=False, name="soup")


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_lit_soup_through_near_and_far_planes(shading, gl_context):
    """Lit random triangles around the eye, clipped by the near and far planes: shaded once
    per pixel at its centre (also where the centre is outside the triangle), per-sample
    coverage and depth identical, colour within 1/255."""
    scene = Scene(objects=[Object(_lit_soup(300, 7), glpipe.MATERIAL_PRESETS["shiny"], shading=shading,
                                  cull="none", two_sided=True)],
                  lights=[Light(position=(2, 3, 1)), Light(direction=(-1, -1, -2), diffuse=(0.3, 0.2, 0.6))],
                  camera=Camera(eye=(0, 0, 0), target=(0, 0, -1), near=0.6, far=2.5))
    assert_samples_match(scene, 48, 40)


def _edge_scene(samples):
    white = Material(ambient=(0, 0, 0), diffuse=(0, 0, 0), specular=(0, 0, 0), emission=(1, 1, 1))
    return Scene(objects=[Object(primitives.plane(2), white, rotate=(90, 0, 7), cull="none")],
                 camera=Camera(eye=(0.5, 0, 2), target=(0.5, 0, 0)), samples=samples)


def test_edge_gets_intermediate_values(backend):
    """A white square's nearly vertical edge on black: one sample per pixel gives 0 or 255;
    4 samples give the coverage steps 1/4, 2/4, 3/4 along the edge (alpha 64, 128, 191 and
    the same grey: the resolve's rint of 63.75, 127.5, 191.25)."""
    hard = glpipe.render(_edge_scene(1), 48, 48, backend=backend)
    soft = glpipe.render(_edge_scene(4), 48, 48, backend=backend)
    assert set(np.unique(hard.color[..., 0])) == {0, 255}
    steps = set(np.unique(soft.color[..., 3]))
    assert steps == {0, 64, 128, 191, 255}
    edge = (soft.color[..., 3] > 0) & (soft.color[..., 3] < 255)
    assert (soft.color[..., 0][edge] == soft.color[..., 3][edge]).all()
    # the edge crosses all 48 rows; where it passes between a row's samples' columns
    # (an eighth of a pixel per row at 7 degrees) that row has no partial pixel
    assert edge.sum() >= 24


def test_scene_samples_is_the_default(backend):
    """``samples = None`` renders with the scene's count; 1 is the single-sample path."""
    scene = _edge_scene(4)
    by_scene = glpipe.render(scene, 32, 32, backend=backend)
    by_call = glpipe.render(_edge_scene(1), 32, 32, backend=backend, samples=4)
    assert np.array_equal(by_scene.color, by_call.color) and np.array_equal(by_scene.depth, by_call.depth)
    one = glpipe.render(scene, 32, 32, backend=backend, samples=1)
    plain = glpipe.render(_edge_scene(1), 32, 32, backend=backend)
    assert np.array_equal(one.color, plain.color) and np.array_equal(one.depth, plain.depth)


@pytest.mark.parametrize("bad", [0, 3, 8, 2.0, True, "4"])
def test_other_sample_counts_are_refused(bad):
    with pytest.raises(glpipe.SceneError, match="1, 2 or 4"):
        Scene(samples=bad)
    with pytest.raises(glpipe.SceneError, match="render: samples must be 1, 2 or 4"):
        glpipe.render(Scene(), 8, 8, backend="reference", samples=bad)


def test_scene_file_samples(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("samples = 4\n[[objects]]\nmesh = \"sphere\"\n")
    assert glpipe.load_scene(path).samples == 4
    path.write_text("samples = 3\n")
    with pytest.raises(glpipe.SceneError, match=r"s\.toml: samples: must be 1, 2 or 4"):
        glpipe.load_scene(path)


def test_two_samples_where_the_driver_gives_four(gl_context):
    """Mesa's state tracker gives the smallest count the driver has at or above the one
    asked; llvmpipe has 4 only, so 2 would silently be 4: refused, saying what to use."""
    from glpipe.gl.renderer import driver_samples
    with gl_context.bound():
        given = driver_samples(gl_context, 2)
    if given == 2:
        assert_samples_match(_edge_scene(2), 32, 32, samples=2)
        return
    with pytest.raises(glpipe.BackendError, match=f"gives {given} samples .* use samples = {given}"):
        glpipe.render(_edge_scene(2), 16, 16)


def test_depth_only_multisampled(gl_context):
    """depth_only with 4 samples: no colour (the background, alpha 0), sample 0's depth, on
    both backends alike; the depth equals a colour render's."""
    scene = glpipe.load_scene(EXAMPLES[0])
    glpipe.render(scene, 32, 24, samples=4)                 # colour left in the resolve target
    gl = glpipe.render(scene, 32, 24, samples=4, depth_only=True)
    ref = glpipe.render(scene, 32, 24, samples=4, depth_only=True, backend="reference")
    assert np.array_equal(gl.depth, ref.depth)
    assert np.array_equal(gl.depth, glpipe.render(scene, 32, 24, samples=4).depth)
    assert (gl.color[..., 3] == 0).all() and np.array_equal(gl.color, ref.color)


def test_reference_two_samples():
    """2 samples on the reference (standard positions (0.75, 0.75), (0.25, 0.25); llvmpipe
    has no 2-sample mode to check them against): coverage halves along the edge."""
    soft = glpipe.render(_edge_scene(2), 48, 48, backend="reference")
    assert set(np.unique(soft.color[..., 3])) == {0, 128, 255}


def test_cli_samples_option(tmp_path, gl_context):
    """`glpipe render/check --samples 4` anti-alias; the check compares the MSAA images."""
    from glpipe.tools.cli import main
    scene = str(next(p for p in EXAMPLES if p.stem == "red_in_green"))
    assert main(["render", scene, "-o", str(tmp_path / "a.png"), "--size", "40x32", "--samples", "4"]) == 0
    assert main(["render", scene, "-o", str(tmp_path / "b.png"), "--size", "40x32"]) == 0
    a, b = (np.asarray(Image.open(tmp_path / n)) for n in ("a.png", "b.png"))
    assert not np.array_equal(a, b)
    expected = glpipe.render(glpipe.load_scene(scene), 40, 32, samples=4).color[..., :3]
    assert np.array_equal(a, expected)
    assert main(["check", scene, "--size", "40x32", "--samples", "4", "--diff", str(tmp_path / "d.png")]) == 0
