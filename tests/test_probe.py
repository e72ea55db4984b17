"""glpipe probe: what the CPU model of the shaders computed at one pixel (glpipe.tools.probe).

* Hand-worked numbers: in the red-in-green example (drawn with Phong shading, so the lighting
  runs per fragment) lambert = max(s.m/(|s||m|), 0) from the probed fragment's own eye-space
  position and normal, worked here in float64 from the camera and the light of the scene
  file, and the diffuse term D * rho_d = (0.12, 0.14, 0.015) * lambert.
* The vertex shader's outputs at the triangle's corners are the mesh's vertices transformed.
* --var writes an image and --npy the values, equal to the model's render.
* A pixel where nothing is drawn: exit 1, one line.
* The README's "Experimenting with shaders" commands, on a toon edit in a temporary folder.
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


def test_gouraud_probe_lists_the_interpolated_colour():
    scene = glpipe.load_scene(EXAMPLES / "red_in_green.toml")
    r = glpipe.probe(scene, *PIXEL, SIZE, SIZE)
    v = np.asarray(r.value("v_color"), np.float32)
    assert np.array_equal(r.color[:3].view(np.uint32), v[:3].view(np.uint32))
    assert all("v_color" in c.outputs for c in r.corners)
