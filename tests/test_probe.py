"""glpipe probe: what the CPU model of the shaders computed at one pixel (glpipe.tools.probe).

* Hand-worked numbers: in the red-in-green example (drawn with Phong shading, so the lighting
  runs per fragment) lambert = max(s.m/(|s||m|), 0) from the probed fragment's own eye-space
  position and normal, worked here in float64 from the camera and the light of the scene
  file, and the diffuse term D * rho_d = (0.12, 0.14, 0.015) * lambert.
* The vertex shader's outputs at the triangle's corners are the mesh's vertices transformed.
* --var writes an image and --npy the values, equal to the model's render.
* A pixel where nothing is drawn: exit 1, one line.
* The commands of docs/how-to/shader-experiments.md ("Experimenting with shaders"), on a toon
  edit in a temporary folder.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import prepare
from glpipe.tools import cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

pytestmark = pytest.mark.skipif(shutil.which("glslangValidator") is None or shutil.which("spirv-opt") is None,
                                reason="the CPU model needs glslang-tools and spirv-tools (scripts/setup.sh)")

ROOT = Path(__file__).resolve().parents[1]
SIZE = 128
PIXEL = (70, 50)            # on the sphere, upper right of its centre (row 0 = top)


def _phong_red_in_green():
    scene = glpipe.load_scene(EXAMPLES / "red_in_green.toml")
    return dataclasses.replace(scene, objects=[dataclasses.replace(o, shading="phong") for o in scene.objects])


def _phong_scene_file(tmp_path) -> Path:
    text = (EXAMPLES / "red_in_green.toml").read_text().replace('shading = "gouraud"', 'shading = "phong"')
    assert 'shading = "phong"' in text
    path = tmp_path / "red_in_green_phong.toml"
    path.write_text(text)
    return path


def _look_at64(eye, target, up):
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    f = (target - eye) / np.linalg.norm(target - eye)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = s, u, -f
    view[:3, 3] = -view[:3, :3] @ eye
    return view


@pytest.fixture(scope="module")
def probed():
    scene = _phong_red_in_green()
    return scene, glpipe.probe(scene, *PIXEL, SIZE, SIZE)


def test_lambert_and_diffuse_term_by_hand(probed):
    scene, r = probed
    pos_eye = np.asarray(r.value("v_pos_eye"), np.float64)      # the fragment's own inputs
    normal_eye = np.asarray(r.value("v_normal_eye"), np.float64)
    light = scene.lights[0]
    assert tuple(light.position[:3]) == (3.0, 4.0, 5.0)
    cam = scene.camera
    light_eye = (_look_at64(cam.eye, cam.target, cam.up) @ np.r_[np.asarray(light.position[:3], np.float64), 1])[:3]
    s = light_eye - pos_eye
    m = normal_eye
    lambert = max(s @ m / (np.linalg.norm(s) * np.linalg.norm(m)), 0.0)
    assert 0.3 < lambert < 1, lambert       # a lit pixel, not a clamped one
    # float32 arithmetic (normalize, dot) against float64: a few ulps of 1
    assert abs(float(r.value("lambert")) - lambert) < 4e-7 * 8
    diffuse = np.array([0.12, 0.14, 0.015]) * lambert
    np.testing.assert_allclose(np.asarray(r.value("D * rho_d"), np.float64), diffuse, rtol=1e-5, atol=1e-7)
    # the unoptimised module the probe runs computes the render's colour to the bit
    assert np.array_equal(r.color.view(np.uint32), r.model_color.view(np.uint32))
    text = r.format()
    assert re.search(r"lighting\.glsl:\d+ += lambert +float +0\.\d+", text), text


def test_vertex_outputs_at_the_three_corners(probed):
    scene, r = probed
    prep = prepare(scene, SIZE, SIZE)
    draw = prep.draws[r.object_index]
    vin = vertex_input(draw.obj.mesh)
    mv = np.asarray(draw.modelview, np.float64)
    proj = np.asarray(draw.projection, np.float64)
    assert r.face is not None and len(r.corners) == 3
    face_vertices = set(vin.corner_vertex[3 * r.face:3 * r.face + 3].tolist())
    corners_xy = []
    for c in r.corners:
        assert c.vertex is not None
        p = np.r_[np.asarray(vin.positions[c.vertex], np.float64), 1]
        eye = mv @ p
        np.testing.assert_allclose(np.asarray(c.outputs["v_pos_eye"], np.float64), eye[:3], rtol=0, atol=2e-6)
        np.testing.assert_allclose(np.asarray(c.pos_clip, np.float64), proj @ eye, rtol=0, atol=1e-5)
        corners_xy.append(np.asarray(c.xy_window[:2], np.float64))
        assert c.vertex in face_vertices        # the corners are the probed face's
    # the probed pixel's centre lies inside its triangle (window y: row 0 = bottom)
    px, py = PIXEL[0] + 0.5, SIZE - 1 - PIXEL[1] + 0.5
    a, b, c = corners_xy
    def side(p, q):
        return (q[0] - p[0]) * (py - p[1]) - (q[1] - p[1]) * (px - p[0])
    sides = np.array([side(a, b), side(b, c), side(c, a)])
    assert (sides >= 0).all() or (sides <= 0).all()
    assert "vertex shader outputs at the triangle's corners" in r.format()


def test_var_writes_an_image_and_npy_equal_to_the_model(tmp_path, capsys):
    scene_file = _phong_scene_file(tmp_path)
    npy = tmp_path / "f_color.npy"
    size = ["--size", f"{SIZE}x{SIZE}"]
    assert cli.main(["probe", str(scene_file), "--var", "f_color", "-o", str(npy), "--npy", *size]) == 0
    values = np.load(npy)
    assert values.dtype == np.float32 and values.shape == (SIZE, SIZE, 4)
    ref = glpipe.render(glpipe.load_scene(scene_file), SIZE, SIZE, backend="reference")
    drawn = ref.color[..., 3] > 0
    assert np.array_equal(np.isfinite(values[..., 0]), drawn)
    rgb = np.rint(np.clip(values[drawn][:, :3], 0, 1) * np.float32(255)).astype(np.uint8)
    assert np.array_equal(rgb, ref.color[drawn][:, :3])
    png = tmp_path / "lambert.png"
    lam = tmp_path / "lambert.npy"
    assert cli.main(["probe", str(scene_file), "--var", "lambert", "-o", str(png), *size]) == 0
    assert cli.main(["probe", str(scene_file), "--var", "lambert", "-o", str(lam), "--npy", *size]) == 0
    from PIL import Image
    with Image.open(png) as im:
        assert im.size[0] >= SIZE and im.size[1] > SIZE       # the image and its legend below
    lam_v = np.load(lam)
    probed = glpipe.probe(glpipe.load_scene(scene_file), *PIXEL, SIZE, SIZE)
    assert lam_v[PIXEL[1], PIXEL[0]] == np.float32(probed.value("lambert"))
    out = capsys.readouterr().out
    assert "lambert over 128x128" in out


def test_nothing_drawn_is_one_line_exit_1(tmp_path):
    p = subprocess.run([sys.executable, "-m", "glpipe", "probe", str(EXAMPLES / "red_in_green.toml"),
                        "--pixel", "1,1", "--size", "64x64"], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 1, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "nothing is drawn at pixel (1, 1)" in lines[0], p.stderr
    assert "nearest drawn pixel is --pixel" in lines[0]


def test_a_blended_pixel_is_said_to_be_a_blend(tmp_path):
    """Under a glass sphere the pixel's colour is the floor's fragment blended with the
    sphere's: probe said "nothing is drawn ... the nearest drawn pixel is --pixel" the same
    pixel. It says what the pixel is, and an opaque pixel beside it still probes."""
    scene = glpipe.load_scene(EXAMPLES / "glass_over_checker.toml")
    ref = glpipe.render(scene, 48, 36, backend="reference")
    assert ref.color[18, 24, 3] > 0                        # drawn
    with pytest.raises(glpipe.SceneError, match=r"pixel \(24, 18\) \(row 0 = top\) is a blend of the "
                                                r"fragments of objects \[0, 1\] \(objects \[1\] have blend = alpha\)"):
        glpipe.probe(scene, 24, 18, 48, 36)
    r = glpipe.probe(scene, 2, 34, 48, 36)                 # the floor alone, near the bottom left
    assert r.object_index == 0
    assert np.array_equal(r.color.view(np.uint32), r.model_color.view(np.uint32))


def test_var_assigned_only_in_blended_fragments_is_refused():
    """glass_over_checker's floor is Gouraud (no lambert per fragment) and its spheres blend:
    --var lambert wrote an image of NaN alone and said "0 pixels drawn", exit 0."""
    from glpipe.tools.probe import probe_variable
    scene = glpipe.load_scene(EXAMPLES / "glass_over_checker.toml")
    with pytest.raises(glpipe.SceneError, match=r"--var lambert: assigned only in fragments that are "
                                                r"blended \(objects \[1, 2\]"):
        probe_variable(scene, "lambert", 48, 36)


def test_gouraud_probe_lists_the_interpolated_colour():
    scene = glpipe.load_scene(EXAMPLES / "red_in_green.toml")
    r = glpipe.probe(scene, *PIXEL, SIZE, SIZE)
    v = np.asarray(r.value("v_color"), np.float32)
    assert np.array_equal(r.color[:3].view(np.uint32), v[:3].view(np.uint32))
    assert all("v_color" in c.outputs for c in r.corners)


SHADER_PAGE = ROOT / "docs" / "how-to" / "shader-experiments.md"


def _documented_workflow():
    """The sh block, the edit and the test file of docs/how-to/shader-experiments.md's
    "Experimenting with shaders" section."""
    page = SHADER_PAGE.read_text()
    section = page.split("## Experimenting with shaders", 1)[1].split("\n## ", 1)[0]
    sh = section.split("```sh\n", 1)[1].split("```", 1)[0]
    commands = [ln for ln in sh.splitlines() if ln.strip() and not ln.startswith("#")]
    edit = [ln[1:].strip() for ln in sh.splitlines() if ln.startswith("#     ")]
    test_file = section.split("```python\n", 1)[1].split("```", 1)[0]
    return commands, edit, test_file


def test_documented_workflow_runs_on_a_toon_edit(tmp_path, gl_context):
    import shlex
    commands, (before, after), test_file = _documented_workflow()
    (tmp_path / "examples").symlink_to(ROOT / "examples")        # as in a clone's root
    (tmp_path / "test_toon.py").write_text(test_file)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "PYTEST_ADDOPTS": "-p no:cacheprovider -p no:hypothesispytest -p no:anyio"}
    env.pop("GLPIPE_SHADERS", None)
    outputs = []
    for line in commands:
        words = shlex.split(line)
        run_env = dict(env)
        while "=" in words[0]:
            k, v = words.pop(0).split("=", 1)
            run_env[k] = v
        if words[0] == "glpipe":
            argv = [sys.executable, "-m", "glpipe", *words[1:]]
            if words[1] == "watch":
                argv.append("--once")           # the page's watch runs until Ctrl-C
        else:
            assert words[0] == "pytest", line
            argv = [sys.executable, "-m", "pytest", *words[1:]]
        p = subprocess.run(argv, cwd=tmp_path, env=run_env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, f"{line}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
        outputs.append((words, p.stdout))
        if words[1:3] == ["shaders", "export"]:
            lighting = tmp_path / words[3] / "lighting.glsl"
            text = lighting.read_text()
            assert text.count(before) == 1
            lighting.write_text(text.replace(before, after))
    by = {" ".join(w[:2]) + (" --var" if "--var" in w else ""): out for w, out in outputs}
    assert "AGREE" in by["glpipe watch"] and "CPU model of the shaders in use" in by["glpipe watch"]
    lam = re.findall(r"= lambert +float +([0-9.e-]+)", by["glpipe probe"])
    assert lam and all(float(v) * 4 == int(float(v) * 4) for v in lam), by["glpipe probe"]   # the bands
    assert (tmp_path / "lambert.png").is_file()
    assert "AGREE" in by["glpipe check"]
    assert (tmp_path / "golden" / "test_toon.png").is_file()


def test_watch_says_where_gl_and_the_model_differ():
    from glpipe.testing.comparison import compare_arrays
    from glpipe.tools.watch import where_differ
    a = np.zeros((20, 30, 4), np.uint8)
    a[..., 3] = 255
    b = a.copy()
    b[5:8, 10:14, 0] = 9
    b[6, 12, 0] = 40
    msg = where_differ(compare_arrays(a, b), "s.toml")
    assert "12 pixels differ in x 10..13, y 5..7 (row 0 = top), the most at x=12, y=6" in msg
    assert "glpipe probe s.toml --pixel 12,6" in msg
    assert where_differ(compare_arrays(a, a)) == ""


def test_discarding_shader_probes_the_fragment_behind_the_cut(tmp_path):
    # a cut-out: the sphere's nearer fragments are discarded in stripes, so the depth test's
    # winner there is the cube behind it, or the sphere's own inside (a closed mesh: culled)
    from glpipe.gl.shaders import packaged_shader_dir
    d = tmp_path / "cut"
    shutil.copytree(packaged_shader_dir(), d)
    frag = d / "phong.frag"
    end = "#ifdef PASS_OBJECT_ID\n    f_object_id"
    text = frag.read_text()
    assert text.count(end) == 1
    frag.write_text(text.replace(end, "    if (fract(pos_eye.x * 3.0) < 0.3)\n        discard;\n" + end))
    scene = glpipe.load_scene(EXAMPLES / "interpenetrating.toml")
    from glpipe.tools.probe import probe_variable
    size = 96
    values = probe_variable(scene, "f_color", size, size, shaders=d)
    ref = glpipe.render(scene, size, size, backend="reference", shaders=d)
    drawn = ref.color[..., 3] > 0
    assert np.array_equal(np.isfinite(values[..., 0]), drawn)
    rgb = np.rint(np.clip(values[drawn][:, :3], 0, 1) * np.float32(255)).astype(np.uint8)
    assert np.array_equal(rgb, ref.color[drawn][:, :3])
    pos = probe_variable(scene, "pos_eye", size, size, shaders=d)
    kept = pos[drawn][:, 0]
    kept = kept[np.isfinite(kept)]      # the cube's pixels: Gouraud, no pos_eye
    assert len(kept) > 100
    frac = kept * np.float32(3) - np.floor(kept * np.float32(3))
    assert (frac >= np.float32(0.3)).all()          # no winner is a discarded fragment
    ys, xs = np.nonzero(drawn)
    r = glpipe.probe(scene, int(xs[len(xs) // 2]), int(ys[len(ys) // 2]), size, size, shaders=d)
    assert np.array_equal(r.color.view(np.uint32), r.model_color.view(np.uint32))


def test_probe_usage_errors(tmp_path, capsys):
    scene = str(EXAMPLES / "red_in_green.toml")
    assert cli.main(["probe", scene]) == 2                                   # neither --pixel nor --var
    assert cli.main(["probe", scene, "--var", "lambert"]) == 2               # --var without -o
    assert cli.main(["probe", scene, "--var", "lambert", "-o", str(tmp_path / "v.png"), "--npy"]) == 2
    assert cli.main(["probe", scene, "--pixel", "500,3"]) == 2               # outside the image
    err = capsys.readouterr().err
    assert "name the output v.npy" in err and "outside the 384x384 image" in err
    assert not (tmp_path / "v.png").exists()


def test_watch_line_says_where_gl_differs_from_the_model(tmp_path, monkeypatch, gl_context):
    import io
    from glpipe.gl.shaders import packaged_shader_dir
    from glpipe.tools.watch import Watcher
    real = glpipe.render

    def gl_off_by_ten(scene, *a, backend="gl", **kw):
        frame = real(scene, *a, backend=backend, **kw)
        if backend != "reference":          # a GL image really different from the model's
            color = frame.color.copy()
            color[10:12, 20:23, 1] = np.minimum(color[10:12, 20:23, 1].astype(int) + 10, 255).astype(np.uint8)
            frame = dataclasses.replace(frame, color=color)
        return frame
    monkeypatch.setattr(glpipe, "render", gl_off_by_ten)
    out = io.StringIO()
    w = Watcher(EXAMPLES / "red_in_green.toml", tmp_path / "w.png", size=(48, 32),
                shaders=packaged_shader_dir(), out=out, err=io.StringIO())
    assert w.render()
    line = out.getvalue()
    assert "DIFFER" in line and "(reference: the CPU model of the shaders in use)" in line, line
    assert "in x 20..22, y 10..11 (row 0 = top)" in line and "--pixel 20,10" in line, line


@pytest.mark.parametrize("example", ["brick_bump", "checker_floor", "radial_sphere", "barn_textured",
                                     "terrain_trilinear"])
def test_textured_examples_probe_and_var_equal_the_reference(tmp_path, example):
    """The stock textured scenes: the probe's module passes a sampler to a function by its
    global variable (texturing.glsl), which the model refused (OpFunctionCall, KeyError)."""
    scene_file = EXAMPLES / f"{example}.toml"
    size = 48
    npy = tmp_path / "f_color.npy"
    assert cli.main(["probe", str(scene_file), "--var", "f_color", "-o", str(npy), "--npy",
                     "--size", f"{size}x{size}"]) == 0
    values = np.load(npy)
    ref = glpipe.render(glpipe.load_scene(scene_file), size, size, backend="reference")
    drawn = ref.color[..., 3] > 0
    assert drawn.any()
    assert np.array_equal(np.isfinite(values[..., 0]), drawn)
    rgb = np.rint(np.clip(values[drawn][:, :3], 0, 1) * np.float32(255)).astype(np.uint8)
    assert np.array_equal(rgb, ref.color[drawn][:, :3])
    ys, xs = np.nonzero(drawn)
    assert cli.main(["probe", str(scene_file), "--pixel", f"{xs[0]},{ys[0]}", "--size", f"{size}x{size}"]) == 0
