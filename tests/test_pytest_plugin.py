"""glpipe's pytest plugin (the render_regression fixture), driven through pytester.

Every inner run renders examples/red_in_green.toml at 48x48, so the file stays fast.
In-process runs share this process's GL context; the atomic-write kill and the xdist
run need real subprocesses.
"""
from __future__ import annotations

import json
import re
import shutil
import sys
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


@pytest.fixture(scope="module", autouse=True)
def frame():
    """The render the inner runs make. Rendering here with both backends also imports the
    GL path and the reference in this process: pytester's in-process runs drop modules
    first imported inside them, which would cost a new GL context per run."""
    scene = glpipe.load_scene(SCENE)
    glpipe.render(scene, *SIZE, backend="reference")
    return glpipe.render(scene, *SIZE, backend="gl")


@pytest.fixture
def proj(pytester, monkeypatch):
    """A project with the scene and a pyproject.toml that pins the rootdir.

    The inner runs leave out unrelated plugins installed beside glpipe (hypothesis's
    imports hundreds of modules at each in-process run's terminal summary, which
    pytester then drops again); naming a plugin that is not installed is harmless.
    """
    monkeypatch.setenv("PYTEST_ADDOPTS", "-p no:hypothesispytest -p no:anyio")
    shutil.copy(SCENE, pytester.path / "scene.toml")
    (pytester.path / "pyproject.toml").write_text("")
    return pytester


def write_test(pytester, body="render_regression.check('scene.toml', size=(48, 48))", name="test_scene",
               extra=""):
    pytester.makepyfile(**{name: f"""
import pytest
{extra}
def test_red(render_regression):
    {body}
"""})


def golden(pytester, name="test_red", sub="golden") -> Path:
    return pytester.path / sub / f"{name}.png"


def put_golden(path: Path, rgb: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(rgb[..., :3])).save(path)
    return path


def read_png(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def covered(frame):
    return np.argwhere(frame.color[..., 3] > 0)


def out(result) -> str:
    return result.stdout.str()


# ---------------------------------------------------------------------------------------
# the plugin is there

def test_plugin_is_registered_through_the_entry_point(proj):
    write_test(proj, body="assert render_regression.check")
    r = proj.runpytest_subprocess("-q")
    r.assert_outcomes(passed=1)
    r = proj.runpytest("--help")
    assert "--glpipe-update" in out(r) and "--glpipe-results" in out(r) and "glpipe_golden_dir" in out(r)


# ---------------------------------------------------------------------------------------
# pass, missing, update

def test_matching_golden_passes(proj, frame):
    put_golden(golden(proj), frame.color)
    write_test(proj)
    r = proj.runpytest("-q")
    r.assert_outcomes(passed=1)
    assert not (proj.path / "glpipe-results" / rg.REPORT_NAME).exists()


def test_missing_golden_fails_with_the_command(proj):
    write_test(proj)
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    text = out(r)
    assert "golden image golden/test_red.png does not exist; create it with:" in text
    assert "pytest test_scene.py::test_red --glpipe-update" in text
    assert not golden(proj).exists()


def test_update_creates_the_golden_and_a_second_run_passes(proj, frame):
    write_test(proj)
    r = proj.runpytest("-q", "--glpipe-update")
    r.assert_outcomes(passed=1)
    assert "created golden/test_red.png" in out(r)
    np.testing.assert_array_equal(read_png(golden(proj)), frame.color[..., :3])
    assert not list(golden(proj).parent.glob("*.tmp"))
    r = proj.runpytest("-q")
    r.assert_outcomes(passed=1)
    assert "glpipe render regression" not in out(r)


def test_update_rewrites_a_changed_golden_and_reports_it(proj, frame):
    wrong = frame.color[..., :3].copy()
    wrong[covered(frame)[:, 0], covered(frame)[:, 1]] //= 2
    put_golden(golden(proj), wrong)
    put_golden(golden(proj, "test_same"), frame.color)
    proj.makepyfile(test_scene="""
def test_red(render_regression):
    render_regression.check('scene.toml', size=(48, 48))

def test_same(render_regression):
    render_regression.check('scene.toml', size=(48, 48))
""")
    same_before = golden(proj, "test_same").stat().st_mtime_ns
    r = proj.runpytest("-q", "--glpipe-update")
    r.assert_outcomes(passed=2)
    text = out(r)
    assert re.search(r"updated golden/test_red\.png .*max difference \d+/255 at \(x=\d+, y=\d+\)", text)
    assert "test_same.png" not in text               # within tolerance: left alone
    assert "1 golden file written" in text
    np.testing.assert_array_equal(read_png(golden(proj)), frame.color[..., :3])
    assert golden(proj, "test_same").stat().st_mtime_ns == same_before
    proj.runpytest("-q").assert_outcomes(passed=2)


# ---------------------------------------------------------------------------------------
# failure: message, files, report

def test_failure_writes_images_figures_and_the_report(proj, frame):
    wrong = frame.color[..., :3].copy()
    wrong[20:23, 30:32] = (255, 255, 255)
    put_golden(golden(proj), wrong)
    write_test(proj)
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    text = out(r)
    results = proj.path / "glpipe-results"
    report = results / rg.REPORT_NAME
    assert "the render differs from the golden golden/test_red.png: 6 pixels differ by more than 1/255" in text
    m = re.search(r"max difference (\d+)/255 at \(x=(\d+), y=(\d+)\)", text)
    assert m and int(m.group(1)) > 200 and 30 <= int(m.group(2)) <= 31 and 20 <= int(m.group(3)) <= 22
    assert f"report: {report}" in text
    assert "GL disagrees" not in text                  # GL itself agrees with the reference
    assert report.is_file()
    page = report.read_text()
    assert "test_scene.py::test_red" in page
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert len(srcs) == 3 and all((results / s).is_file() for s in srcs)
    names = sorted(Path(s).name for s in srcs)
    assert names == ["actual.png", "diff.png", "golden.png"]
    rec_dir = (results / srcs[0]).parent
    np.testing.assert_array_equal(read_png(rec_dir / "actual.png"), frame.color[..., :3])
    np.testing.assert_array_equal(read_png(rec_dir / "golden.png"), wrong)
    figures = json.loads((rec_dir / rg.FIGURES).read_text())
    f = figures["failures"][0]
    assert f["kind"] == "golden" and f["figures"]["failing_pixels"] == 6
    assert f["figures"]["max_diff"] == int(m.group(1))
    assert f["figures"]["max_diff_at"] == [int(m.group(2)), int(m.group(3))]
    # the diff heatmap is Comparison.diff_image: hot where the golden was painted
    diff = read_png(rec_dir / "diff.png")
    assert (diff[20:23, 30:32, 0] > 90).all() and (diff[20:23, 30:32, 1] == 0).all()
    assert "1 failing check" in text and str(report) in text

    # the next run starts with a clean results directory
    put_golden(golden(proj), frame.color)
    proj.runpytest("-q").assert_outcomes(passed=1)
    assert not report.exists() and not (results / "main").exists()


def test_results_option_and_golden_dir_ini_and_relative_scene_paths(proj, frame):
    (proj.path / "pyproject.toml").write_text('[tool.pytest.ini_options]\nglpipe_golden_dir = "refs"\n')
    sub = proj.path / "sub"
    (sub / "scenes").mkdir(parents=True)
    shutil.move(proj.path / "scene.toml", sub / "scenes" / "red.toml")
    (sub / "test_sub.py").write_text("""
import pytest

@pytest.mark.parametrize("k", ["a b/c", "plain"])
def test_p(render_regression, k):
    render_regression.check("scenes/red.toml", size=(48, 48))

def test_named(render_regression):
    render_regression.check("scenes/red.toml", size=(48, 48), name="custom/one")
    render_regression.check("scenes/red.toml", size=(48, 48), name="custom/one")
""")
    r = proj.runpytest("-q", "--glpipe-update", "--glpipe-results", "out/res")
    r.assert_outcomes(passed=2, failed=1)
    assert "called twice with the golden name 'custom/one'" in out(r)
    made = sorted(p.relative_to(sub / "refs").as_posix() for p in (sub / "refs").rglob("*.png"))
    assert made == ["custom/one.png", "test_p-a_b_c-" + rg._short_hash("a b/c", 6) + ".png", "test_p-plain.png"]
    proj.path.joinpath("sub", "refs", "test_p-plain.png").unlink()
    r = proj.runpytest("-q", "--glpipe-results", "out/res", "-k", "test_p")
    r.assert_outcomes(passed=1, failed=1)
    assert (proj.path / "out" / "res" / rg.REPORT_NAME).is_file()
    assert not (proj.path / "glpipe-results").exists()


# ---------------------------------------------------------------------------------------
# the results folder: glpipe deletes only what its manifest lists

def test_a_project_folder_as_results_is_refused_and_kept(proj, frame):
    """issue 12 #4: --glpipe-results . then --glpipe-update used to delete the project's main/."""
    keep = proj.path / "main" / "keep" / "data.txt"
    keep.parent.mkdir(parents=True)
    keep.write_text("mine")
    write_test(proj)
    for extra in ([], ["--glpipe-update"], ["--glpipe-update"]):
        r = proj.runpytest("-q", "--glpipe-results", ".", *extra)
        assert r.ret == pytest.ExitCode.USAGE_ERROR
        assert "is not empty and is not a glpipe results folder" in r.stderr.str()
    assert keep.read_text() == "mine"
    assert not (proj.path / rg.MARKER).exists() and not golden(proj).exists()
    (proj.path / rg.MARKER).write_text("written by glpipe's pytest plugin; cleared at the start of each run\n")
    r = proj.runpytest("-q", "--glpipe-results", ".", "--glpipe-update")     # an older glpipe's marker
    assert r.ret == pytest.ExitCode.USAGE_ERROR and "older glpipe" in r.stderr.str()
    assert keep.read_text() == "mine"


def test_only_files_in_the_manifest_are_deleted(proj, frame):
    put_golden(golden(proj), frame.color[..., :3] // 2)
    write_test(proj)
    proj.runpytest("-q").assert_outcomes(failed=1)
    results = proj.path / "glpipe-results"
    [rec] = [p for p in (results / "main").iterdir() if p.is_dir()]
    glpipes = sorted(p.name for p in rec.iterdir())
    assert "figures.json" in glpipes and "actual.png" in glpipes
    mine = [results / "notes.txt", results / "main" / "keep" / "data.txt", rec / "mine.txt"]
    for m in mine:
        m.parent.mkdir(parents=True, exist_ok=True)
        m.write_text("mine")
    put_golden(golden(proj), frame.color)
    proj.runpytest("-q").assert_outcomes(passed=1)
    assert all(m.read_text() == "mine" for m in mine)
    assert sorted(p.name for p in rec.iterdir()) == ["mine.txt"]      # glpipe's files gone
    assert not (results / rg.REPORT_NAME).exists()
    # a failure again: the report lists glpipe's record only, not the user's files
    put_golden(golden(proj), frame.color[..., :3] // 2)
    proj.runpytest("-q").assert_outcomes(failed=1)
    records, _ = rg.collect(results)
    assert [r["nodeid"] for r in records] == ["test_scene.py::test_red"]
    assert all(m.read_text() == "mine" for m in mine)


def test_manifest_entries_never_lead_outside(tmp_path):
    outside = tmp_path / "outside"
    (outside / "rec").mkdir(parents=True)
    (outside / "rec" / "a.png").write_text("mine")
    (tmp_path / "victim.txt").write_text("mine")
    rd = rg.ResultsDir(tmp_path / "res")
    rd.claim()
    rd.mkdir("main/rec")
    rd.write("main/rec/a.png", b"glpipe's")
    shutil.rmtree(tmp_path / "res" / "main")
    (tmp_path / "res" / "main").symlink_to(outside)          # a link put where main/ was
    with open(rd.manifest, "a") as f:                          # and hostile entries
        f.write('{"f": "../victim.txt"}\n{"f": "/etc/hostname"}\n{"d": ".."}\n')
    rg.clear_results(tmp_path / "res")
    assert (outside / "rec" / "a.png").read_text() == "mine"
    assert (tmp_path / "victim.txt").read_text() == "mine"
    assert (tmp_path / "res" / "main").is_symlink()


# ---------------------------------------------------------------------------------------
# atomic updates

def test_a_writer_failing_midway_leaves_the_golden_and_no_temp_file(tmp_path):
    path = tmp_path / "g.png"
    path.write_bytes(b"old golden")

    def half_then_fail(f, data):
        f.write(data[:len(data) // 2])
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        rg.write_atomic(path, b"x" * 1000, writer=half_then_fail)
    assert path.read_bytes() == b"old golden"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.png"]


def test_a_run_killed_while_writing_leaves_the_golden_intact(proj, frame, monkeypatch):
    old = frame.color[..., :3] // 2
    put_golden(golden(proj), old)
    before = golden(proj).read_bytes()
    proj.makeconftest("""
import os
import glpipe.testing.regression as rg

if os.environ.get("KILL_DURING_WRITE"):
    def half_then_die(f, data):
        f.write(data[:len(data) // 2])
        f.flush()
        os._exit(17)           # as if killed: no cleanup, no exception handling
    rg._write_all = half_then_die
""")
    write_test(proj)
    monkeypatch.setenv("KILL_DURING_WRITE", "1")
    r = proj.runpytest_subprocess("-q", "--glpipe-update")
    assert r.ret == 17
    assert golden(proj).read_bytes() == before            # the previous golden, whole
    np.testing.assert_array_equal(read_png(golden(proj)), old)
    stale = list(golden(proj).parent.glob(".test_red.png.*.tmp"))
    assert len(stale) == 1                                # the dead run's half file ...
    monkeypatch.delenv("KILL_DURING_WRITE")
    proj.runpytest("-q", "--glpipe-update").assert_outcomes(passed=1)
    np.testing.assert_array_equal(read_png(golden(proj)), frame.color[..., :3])
    assert not list(golden(proj).parent.glob("*.tmp"))    # ... removed by the next write


# ---------------------------------------------------------------------------------------
# tolerances

def _plus5(frame, n):
    """The render with n covered pixels' red channel raised by 5."""
    g = frame.color[..., :3].copy()
    ys, xs = covered(frame)[:n].T
    g[ys, xs, 0] = np.minimum(g[ys, xs, 0].astype(int) + 5, 255)
    return g


def test_color_tolerance_and_pixels(proj, frame):
    put_golden(golden(proj, "plus5"), _plus5(frame, 3))
    proj.makepyfile(test_tol="""
import pytest

@pytest.mark.parametrize("kw", [{}, {"color_tolerance": 4}, {"pixels": 2}], ids=["default", "tol4", "px2"])
def test_fails(render_regression, kw):
    render_regression.check("scene.toml", size=(48, 48), name="plus5", **kw)

@pytest.mark.parametrize("kw", [{"color_tolerance": 5}, {"pixels": 3}], ids=["tol5", "px3"])
def test_passes(render_regression, kw):
    render_regression.check("scene.toml", size=(48, 48), name="plus5", **kw)
""")
    r = proj.runpytest("-q")
    r.assert_outcomes(passed=2, failed=3)
    text = out(r)
    assert "3 pixels differ by more than 1/255 (allowed 0); max difference 5/255" in text
    assert "3 pixels differ by more than 4/255 (allowed 0)" in text
    assert "3 pixels differ by more than 1/255 (allowed 2)" in text
    page = (proj.path / "glpipe-results" / rg.REPORT_NAME).read_text()
    assert page.count('<section class="failure"') == 3     # one record per test, none overwritten


def test_position_tolerance_shifted_by_one_pixel(proj, frame):
    put_golden(golden(proj, "shifted"), np.roll(frame.color[..., :3], 1, axis=1))   # 1 px to the right
    dotted = frame.color[..., :3].copy()
    dotted[2, 2] = (255, 255, 255)                     # a feature only the golden has
    put_golden(golden(proj, "dotted"), dotted)
    proj.makepyfile(test_pos="""
def test_n0(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="shifted", position_tolerance=0)

def test_n1(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="shifted", position_tolerance=1)

def test_dot_n1(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="dotted", position_tolerance=1)
""")
    r = proj.runpytest("-q")
    r.assert_outcomes(passed=1, failed=2)
    text = out(r)
    assert "FAILED test_pos.py::test_n0" in text and "FAILED test_pos.py::test_dot_n1" in text
    assert "pixels differ by more than 1/255 (allowed 0)" in text          # N=0: the edges differ
    assert "1 pixels differ by more than 1/255 within +-1 px (allowed 0); max difference 255/255 " \
           "at (x=2, y=2)" in text


def test_position_tolerance_is_checked_both_ways():
    a = np.zeros((9, 9, 3), np.uint8)
    b = a.copy()
    b[4, 4] = 200                                    # b has a dot a lacks
    # one way alone would pass: every pixel of a finds a black pixel in b within +-1
    assert rg._residual(a, b, 1).max() == 0
    assert rg._residual(b, a, 1).max() == 200
    for x, y in ((a, b), (b, a)):
        c = rg.compare_images(x, y, color_tolerance=1, position_tolerance=1)
        assert not c and c.failing == 1 and c.max_diff_at == (4, 4) and c.max_diff == 200
    # a thin line moved by one pixel passes with N=1 both ways, fails with N=0
    a[:, 3] = 255
    b = np.roll(a, 1, axis=1)
    assert rg.compare_images(a, b, position_tolerance=1) and rg.compare_images(b, a, position_tolerance=1)
    c = rg.compare_images(a, b, position_tolerance=0)
    assert not c and c.failing == 18
    # a line moved by two pixels fails with N=1
    assert not rg.compare_images(a, np.roll(a, 2, axis=1), position_tolerance=1)
    assert rg.compare_images(a, np.roll(a, 2, axis=1), position_tolerance=2)


def test_tool_glpipe_in_pyproject(proj, frame):
    put_golden(golden(proj, "plus5"), _plus5(frame, 3))
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\ncolor_tolerance = 5\n")
    proj.makepyfile(test_cfg="""
def test_from_file(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="plus5")

def test_call_wins(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="plus5", color_tolerance=0)
""")
    r = proj.runpytest("-q")
    r.assert_outcomes(passed=1, failed=1)
    assert "3 pixels differ by more than 0/255" in out(r)
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\npixels = 3\n")
    proj.runpytest("-q", "-k", "from_file").assert_outcomes(passed=1)
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\ncolour_tolerance = 5\n")
    r = proj.runpytest("-q")
    assert r.ret == pytest.ExitCode.USAGE_ERROR
    assert "unknown key 'colour_tolerance'; did you mean 'color_tolerance'?" in r.stderr.str()
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\npixels = -1\n")
    r = proj.runpytest("-q")
    assert r.ret == pytest.ExitCode.USAGE_ERROR and "pixels must be >= 0" in r.stderr.str()


# ---------------------------------------------------------------------------------------
# GL against the reference

def test_reference_check_catches_a_shader_edit_the_golden_absorbed(proj, monkeypatch):
    """Edited shaders (GLPIPE_SHADERS): the reference runs their CPU model, so GL and the reference
    agree and a golden of the edited image passes. A GL image that really differs (here the GL
    program is given a wrong diffuse colour, as a driver bug would) is caught by the reference
    check even when the golden absorbed it."""
    shaders = proj.path / "my-shaders"
    from glpipe.tools.cli import main as glpipe_main
    assert glpipe_main(["shaders", "export", str(shaders)]) == 0
    lighting = shaders / "lighting.glsl"
    text = lighting.read_text()
    assert text.count("S * rho_s, 0.0, 1.0);") == 1
    lighting.write_text(text.replace("S * rho_s, 0.0, 1.0);", "S * rho_s, 0.0, 1.0) * 0.5;"))
    monkeypatch.setenv("GLPIPE_SHADERS", str(shaders))
    edited = glpipe.render(glpipe.load_scene(SCENE), *SIZE, backend="gl")
    put_golden(golden(proj), edited.color)
    write_test(proj)
    proj.runpytest("-q").assert_outcomes(passed=1)

    from glpipe.gl import renderer
    real = renderer.uniform_values

    def wrong(prep, draw, slots):
        values = real(prep, draw, slots)
        values["u_mat_diffuse"] = values["u_mat_diffuse"] * np.float32(0.5)
        return values
    monkeypatch.setattr(renderer, "uniform_values", wrong)
    broken = glpipe.render(glpipe.load_scene(SCENE), *SIZE, backend="gl")
    assert not np.array_equal(broken.color, edited.color)
    put_golden(golden(proj), broken.color)       # a deliberately wrong golden: matches the broken GL
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    text = out(r)
    assert "GL disagrees with the reference renderer: max difference" in text
    assert "differs from the golden" not in text           # the golden alone would have passed
    page = (proj.path / "glpipe-results" / rg.REPORT_NAME).read_text()
    assert "GL disagrees with the reference" in page and "reference-diff.png" in page
    # --glpipe-update refuses to bake the disagreement into a golden
    golden(proj).unlink()
    r = proj.runpytest("-q", "--glpipe-update")
    r.assert_outcomes(failed=1)
    assert "--glpipe-update: not writing golden/test_red.png" in out(r)
    assert not golden(proj).exists()
    # with the reference check off, the GL render is compared with the golden only
    put_golden(golden(proj), broken.color)
    write_test(proj, body="render_regression.check('scene.toml', size=(48, 48), reference=False)")
    proj.runpytest("-q").assert_outcomes(passed=1)


# ---------------------------------------------------------------------------------------
# depth

def test_depth_golden(proj, frame):
    write_test(proj, body="render_regression.check('scene.toml', size=(48, 48), depth=True)")
    r = proj.runpytest("-q", "--glpipe-update")
    r.assert_outcomes(passed=1)
    npy = proj.path / "golden" / "test_red.depth.npy"
    assert "created golden/test_red.depth.npy" in out(r)
    d = np.load(npy)
    assert d.dtype == np.float32 and d.shape == (48, 48)
    np.testing.assert_array_equal(d, frame.depth)
    proj.runpytest("-q").assert_outcomes(passed=1)
    y, x = covered(frame)[len(covered(frame)) // 2]
    d[y, x] += 1e-4
    np.save(npy, d)
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    assert "1 pixels differ in depth by more than 5.96e-08 (allowed 0); max difference 0.0001" in out(r)
    assert f"at (x={x}, y={y})" in out(r)
    page = (proj.path / "glpipe-results" / rg.REPORT_NAME).read_text()
    assert "depth-diff.png" in page
    write_test(proj, body="render_regression.check('scene.toml', size=(48, 48), depth=True, "
                          "depth_tolerance=2e-4)")
    proj.runpytest("-q").assert_outcomes(passed=1)


# ---------------------------------------------------------------------------------------
# FLIP

def test_flip_metric(proj, frame):
    pytest.importorskip("flip_evaluator")
    put_golden(golden(proj, "plus5"), _plus5(frame, 3))
    proj.makepyfile(test_flip="""
def test_loose(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="plus5", flip=0.05)

def test_strict(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name="plus5", flip=1e-9)
""")
    r = proj.runpytest("-q")
    r.assert_outcomes(passed=1, failed=1)
    assert re.search(r"mean FLIP error [0-9.e-]+ \(allowed 1e-09\)", out(r))
    page = (proj.path / "glpipe-results" / rg.REPORT_NAME).read_text()
    assert "flip.png" in page


def test_flip_not_installed_says_how_to_install(proj, frame, monkeypatch):
    monkeypatch.setitem(sys.modules, "flip_evaluator", None)      # import fails as if not installed
    put_golden(golden(proj), frame.color)
    (proj.path / "pyproject.toml").write_text("[tool.glpipe]\nflip = 0.05\n")
    write_test(proj)
    r = proj.runpytest("-q")
    r.assert_outcomes(failed=1)
    assert "needs NVIDIA FLIP, which is not installed: pip install flip-evaluator " \
           "(or pip install 'glpipe[flip]')" in out(r)


# ---------------------------------------------------------------------------------------
# xdist

def test_xdist_two_workers_one_merged_report(proj, frame):
    pytest.importorskip("xdist")
    wrong = frame.color[..., :3].copy()
    wrong[10:12, 10:12] = 255
    for name in ("test_one", "test_two"):
        proj.makepyfile(**{name: """
def test_bad(render_regression):
    render_regression.check("scene.toml", size=(48, 48))

def test_new(render_regression):
    render_regression.check("scene.toml", size=(48, 48), name=__name__ + "_new")
"""})
    put_golden(golden(proj, "test_bad"), wrong)     # both files' test_bad share this wrong golden
    r = proj.runpytest_subprocess("-n", "2", "--dist", "loadfile", "-q")
    r.assert_outcomes(failed=4)
    results = proj.path / "glpipe-results"
    assert sorted(p.name for p in results.iterdir() if p.is_dir()) == ["gw0", "gw1"]
    assert [p.name for p in results.glob("*.html")] == [rg.REPORT_NAME]
    page = (results / rg.REPORT_NAME).read_text()
    for nodeid in ("test_one.py::test_bad", "test_one.py::test_new", "test_two.py::test_bad",
                   "test_two.py::test_new"):
        assert f'data-nodeid="{nodeid}"' in page
    assert "(gw0)" in page and "(gw1)" in page
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert len(srcs) == 2 * 3 + 2 * 1 and all((results / s).is_file() for s in srcs)
    assert "4 failing checks" in out(r)
    assert not list(results.glob("*/*.tmp")) and not list(results.glob("*/*/*.tmp"))
    # updating under xdist: the controller lists the goldens every worker wrote
    r = proj.runpytest_subprocess("-n", "2", "--dist", "loadfile", "-q", "--glpipe-update")
    r.assert_outcomes(passed=4)
    text = out(r)
    assert "created golden/test_one_new.png" in text and "created golden/test_two_new.png" in text
    assert "updated golden/test_bad.png" in text


# ---------------------------------------------------------------------------------------
# names

@pytest.mark.parametrize("nodeid, name", [
    ("t.py::test_a", "test_a"),
    ("t.py::TestK::test_a", "TestK.test_a"),
    ("t.py::test_a[x-1]", "test_a-x-1"),
    ("t/u.py::test_a[../../etc]", "test_a-etc-" + rg._short_hash("../../etc", 6)),
    ("t.py::test_a[a b]", "test_a-a_b-" + rg._short_hash("a b", 6)),
])
def test_default_names_are_safe_file_names(nodeid, name):
    assert rg.default_name(nodeid) == name
    assert "/" not in name and not name.startswith(".")


def test_golden_names_cannot_escape_the_golden_dir(tmp_path):
    for bad in ("../x", "/abs/x", ""):
        with pytest.raises(glpipe.GlpipeError, match="relative path"):
            rg.golden_paths(tmp_path, bad)
    assert rg.golden_paths(tmp_path, "a/b.png") == (tmp_path / "a" / "b.png", tmp_path / "a" / "b.depth.npy")


def test_workers_claiming_one_results_folder_at_once_keep_its_manifest_whole(tmp_path):
    """xdist workers claim the results folder together: the manifest must appear with its
    header or not at all (created empty and written after, one worker's first entry could
    land before the header, and another then refused the folder as foreign)."""
    import threading
    for round_ in range(150):
        root = tmp_path / f"r{round_}"
        errors, start = [], threading.Barrier(6)

        def worker(i):
            try:
                d = rg.ResultsDir(root)
                start.wait()
                d.claim()
                d.write(f"w{i}.txt", b"x")
            except Exception as e:          # noqa: BLE001 - the test reports any
                errors.append(e)
        threads = [threading.Thread(target=worker, args=(i,)) for i in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        d = rg.ResultsDir(root)
        assert d.state() == "ours" and sorted(r for _, r in d.entries()) == [f"w{i}.txt" for i in range(6)]
