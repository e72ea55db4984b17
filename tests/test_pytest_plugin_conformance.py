"""The plugin's conformance mode: one set of goldens (the reference's images) for every
driver; the GL frame is checked against what the GL specification allows.

Inner runs render examples/red_in_green.toml at 48x48 as tests/test_pytest_plugin.py does;
the softpipe run is a subprocess (GALLIUM_DRIVER is read when the GL context is made).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import glpipe
from glpipe.testing import regression as rg

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "red_in_green.toml"
SIZE = (48, 48)

# a conftest that raises one pixel of the GL frame by 3 in red, inside the lit square
MUTATE = """
import dataclasses
import glpipe

_render = glpipe.render

def render(scene, *a, backend="gl", **k):
    frame = _render(scene, *a, backend=backend, **k)
    if backend == "gl":
        color = frame.color.copy()
        color[24, 24, 0] += 3
        frame = dataclasses.replace(frame, color=color)
    return frame

glpipe.render = render
"""


@pytest.fixture(scope="module")
def ref():
    scene = glpipe.load_scene(SCENE)
    glpipe.render(scene, *SIZE, backend="gl")          # the GL path imported in this process
    return glpipe.render(scene, *SIZE, backend="reference")


@pytest.fixture
def proj(pytester, monkeypatch):
    monkeypatch.setenv("PYTEST_ADDOPTS", "-p no:hypothesispytest -p no:anyio")
    shutil.copy(SCENE, pytester.path / "scene.toml")
    (pytester.path / "pyproject.toml").write_text("")
    return pytester


def write_test(pytester, args=", mode='conformance'"):
    pytester.makepyfile(test_scene=f"""
def test_red(render_regression):
    render_regression.check('scene.toml', size=(48, 48){args})
""")


def golden(pytester) -> Path:
    return pytester.path / "golden" / "test_red.png"


def read_png(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def test_one_golden_passes_on_llvmpipe_and_softpipe(proj, ref, monkeypatch):
    """--glpipe-update writes the reference's image; the same golden then passes in
    conformance mode on llvmpipe and, in a subprocess, on softpipe (whose default mode is
    conformance: the call names no mode there)."""
    write_test(proj)
    proj.runpytest("-q", "--glpipe-update").assert_outcomes(passed=1)
    np.testing.assert_array_equal(read_png(golden(proj)), ref.color[..., :3])
    proj.runpytest_subprocess("-q").assert_outcomes(passed=1)
    write_test(proj, args="")
    monkeypatch.setenv("GALLIUM_DRIVER", "softpipe")
    proj.makeconftest("""
import glpipe, glpipe.testing.conformance as c
def pytest_sessionstart(session):
    f = glpipe.render(glpipe.load_scene('scene.toml'), 8, 8, backend='gl')
    assert 'softpipe' in f.renderer and c.default_mode(f) == 'conformance', f.renderer
""")
    proj.runpytest_subprocess("-q").assert_outcomes(passed=1)


def test_mutated_gl_frame_fails_naming_pixel_value_interval_and_reason(proj, ref):
    # a golden the reference matches: the failure can only be the conformance check
    golden(proj).parent.mkdir()
    Image.fromarray(np.ascontiguousarray(ref.color[..., :3])).save(golden(proj))
    proj.makeconftest(MUTATE)
    # the minimum sub-pixel precision rather than the driver's 8 bits (which leave no
    # "may be either" pixel on this sphere at 48x48): [tool.glpipe] reaches the check
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\nsubpixel_bits = 4\n")
    write_test(proj)
    r = proj.runpytest_subprocess("-q")
    r.assert_outcomes(failed=1)
    text = r.stdout.str()
    assert "GL is outside what the GL specification allows" in text and "; 4 sub-pixel bits" in text
    from glpipe.reference.conformance import allowed
    a = allowed(glpipe.load_scene(SCENE), *SIZE, subpixel_bits=4)
    lo, hi = int(a.color_lo[24, 24, 0]), int(a.color_hi[24, 24, 0])
    gl = int(ref.color[24, 24, 0]) + 3
    line = f"R {gl} outside [{lo}, {hi}] by {gl - hi}; shading value"
    assert f"(24, 24) row 0 = top: {line}" in text, text
    assert "the golden is the reference's image" in text
    # 2. the report: the pixel's row with its interval and why, and the conformance diff image
    page = (proj.path / "glpipe-results" / rg.REPORT_NAME).read_text()
    assert '<table class="pixels">' in page
    assert f"<td>24</td><td>24</td><td>{line}</td>" in page
    assert "conformance-diff.png" in page and "may be either" in page
    diff = next((proj.path / "glpipe-results").rglob("conformance-diff.png"))
    assert tuple(read_png(diff)[24, 24]) == (255, 0, 0)
    either = np.argwhere(a.coverage == 2)                 # "may be either": coloured apart, blue
    assert len(either) and all(tuple(read_png(diff)[y, x]) == (0, 64, 255) for y, x in either)
    # exact mode (the default on llvmpipe) fails the same frame through the reference comparison
    (proj.path / "pyproject.toml").write_text("")
    write_test(proj, args="")
    r = proj.runpytest_subprocess("-q")
    r.assert_outcomes(failed=1)
    assert "GL disagrees with the reference renderer" in r.stdout.str()


def test_tool_glpipe_mode_and_call_wins(proj, ref):
    golden(proj).parent.mkdir()
    Image.fromarray(np.ascontiguousarray(ref.color[..., :3])).save(golden(proj))
    proj.makeconftest(MUTATE)
    (proj.path / "pyproject.toml").write_text('[tool.glpipe]\nmode = "conformance"\n')
    write_test(proj, args="")
    r = proj.runpytest_subprocess("-q")
    r.assert_outcomes(failed=1)
    assert "GL is outside what the GL specification allows" in r.stdout.str()
    write_test(proj, args=", mode='exact'")
    r = proj.runpytest_subprocess("-q")
    r.assert_outcomes(failed=1)
    assert "GL disagrees with the reference renderer" in r.stdout.str()
    (proj.path / "pyproject.toml").write_text('[tool.glpipe]\nmode = "conform"\n')
    r = proj.runpytest_subprocess("-q")       # the conftest patches glpipe.render: never in-process
    assert r.ret == pytest.ExitCode.USAGE_ERROR
    assert "mode must be one of 'exact', 'conformance', got 'conform'" in r.stderr.str()


def test_the_golden_guards_the_reference_in_conformance_mode(proj, ref):
    """A golden that differs from the reference's image fails (and is what --glpipe-update
    rewrites, with the reference's image); reference=False is refused in conformance mode."""
    wrong = ref.color[..., :3].copy()
    wrong[5, 5] = 255 - wrong[5, 5]
    golden(proj).parent.mkdir()
    Image.fromarray(wrong).save(golden(proj))
    write_test(proj)
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    assert "the reference render differs from the golden golden/test_red.png: 1 pixels differ" in r.stdout.str()
    proj.runpytest("-q", "--glpipe-update").assert_outcomes(passed=1)
    np.testing.assert_array_equal(read_png(golden(proj)), ref.color[..., :3])
    write_test(proj, args=", mode='conformance', reference=False")
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    assert "reference=False works only with mode='exact'" in r.stdout.str()


def test_multisampled_scene_in_conformance_mode(proj):
    """A 4x MSAA scene: the reference's resolved image is the golden, the GL frame passes
    against the multisampled allowed set; a raised pixel fails with its row in the report
    and red in the conformance diff image, the partially covered edge pixels blue."""
    text = (proj.path / "scene.toml").read_text()
    (proj.path / "scene.toml").write_text("samples = 4\n" + text)
    scene = glpipe.load_scene(proj.path / "scene.toml")
    assert scene.samples == 4
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\nsubpixel_bits = 4\n")
    write_test(proj)
    proj.runpytest("-q", "--glpipe-update").assert_outcomes(passed=1)
    ref4 = glpipe.render(scene, *SIZE, backend="reference")
    np.testing.assert_array_equal(read_png(golden(proj)), ref4.color[..., :3])
    proj.runpytest_subprocess("-q").assert_outcomes(passed=1)
    proj.makeconftest(MUTATE)
    r = proj.runpytest_subprocess("-q")
    r.assert_outcomes(failed=1)
    assert "GL is outside what the GL specification allows" in r.stdout.str()
    assert "4 samples" in r.stdout.str() and "(24, 24) row 0 = top: R " in r.stdout.str()
    page = (proj.path / "glpipe-results" / rg.REPORT_NAME).read_text()
    assert "<td>24</td><td>24</td><td>R " in page and "conformance-diff.png" in page
    diff = read_png(next((proj.path / "glpipe-results").rglob("conformance-diff.png")))
    assert tuple(diff[24, 24]) == (255, 0, 0)
    from glpipe.testing.conformance import allowed_for
    a = allowed_for(scene, ref4, subpixel_bits=4)
    either = np.argwhere((a.coverage == 2) | (a.alpha_lo != a.alpha_hi))
    assert len(either) and all(tuple(diff[y, x]) == (0, 64, 255) for y, x in either)
