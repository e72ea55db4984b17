"""The ``glpipe`` command line, called in-process (``glpipe.tools.cli.main``) and once as
``python -m glpipe``. Small image sizes keep the file fast."""
from __future__ import annotations

import html
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402
from glpipe.gl.shaders import packaged_shader_dir  # noqa: E402

EX = ROOT / "examples"
RED_IN_GREEN = EX / "red_in_green.toml"
BARN = EX / "barn.toml"


def png(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im)


def save(path: Path, rgb: np.ndarray) -> Path:
    Image.fromarray(rgb.astype(np.uint8)).save(path, format="PNG")
    return path


def only_error_line(err: str) -> str:
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("glpipe: error: "), err
    return lines[0]


# ---------------------------------------------------------------------------- render
def test_render_gl_writes_png_of_size(gl_context, tmp_path, capsys):
    out = tmp_path / "x.png"
    assert main(["render", str(RED_IN_GREEN), "-o", str(out), "--size", "96x64"]) == 0
    img = png(out)
    assert img.shape == (64, 96, 3)
    assert img.any()
    stdout = capsys.readouterr().out
    assert "96x64" in stdout and gl_context.renderer in stdout


def test_render_reference_backend(tmp_path, capsys):
    out = tmp_path / "sub" / "r.png"                 # missing folders are created
    assert main(["render", str(RED_IN_GREEN), "-o", str(out), "--size", "96x64",
                 "--backend", "reference"]) == 0
    img = png(out)
    assert img.shape == (64, 96, 3)
    scene = glpipe.load_scene(RED_IN_GREEN)
    expected = glpipe.render(scene, 96, 64, backend="reference").color[..., :3]
    assert np.array_equal(img, expected)
    assert "reference" in capsys.readouterr().out
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("size", ["96", "96x", "0x64", "-3x4", "axb", "96x64x2"])
def test_render_bad_size_errors_clearly(tmp_path, capsys, size):
    out = tmp_path / "x.png"
    with pytest.raises(SystemExit) as e:
        main(["render", str(RED_IN_GREEN), "-o", str(out), f"--size={size}"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if size == "0x64":
        assert f"width and height must be positive, got {size!r}" in err
    else:
        assert f"size must look like 512x512, got {size!r}" in err
    assert not out.exists()


# ----------------------------------------------------------------------------- check
def test_check_agrees_and_writes_diff(gl_context, tmp_path, capsys):
    d = tmp_path / "D.png"
    assert main(["check", str(RED_IN_GREEN), "--size", "64x64", "--diff", str(d)]) == 0
    out = capsys.readouterr().out
    assert "AGREE" in out and "DIFFER" not in out
    assert str(d) in out
    assert png(d).shape == (64, 64, 3)


# --------------------------------------------------------------------------- compare
@pytest.fixture
def two_images(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.integers(0, 250, (12, 16, 3)).astype(np.uint8)
    b = a.copy()
    b[7, 5, 1] += 3                     # x=5, y=7
    return save(tmp_path / "a.png", a), save(tmp_path / "b.png", b), a


def test_compare_identical(tmp_path, capsys, two_images):
    a, _b, arr = two_images
    a2 = save(tmp_path / "a2.png", arr)
    d = tmp_path / "D.png"
    assert main(["compare", str(a), str(a2), "--diff", str(d)]) == 0
    out = capsys.readouterr().out
    assert "AGREE" in out and "exact 100.000%" in out
    assert png(d).shape == (12, 16, 3)


def test_compare_one_pixel_off_by_three(tmp_path, capsys, two_images):
    a, b, _ = two_images
    d = tmp_path / "D.png"
    assert main(["compare", str(a), str(b), "--diff", str(d)]) == 1
    out = capsys.readouterr().out
    assert "DIFFER" in out
    assert "max difference 3/255 at x=5, y=7" in out
    assert "1 pixels over 1/255" in out
    diff = png(d)
    assert diff[7, 5].tolist() != diff[0, 0].tolist()
    # a looser tolerance accepts it
    assert main(["compare", str(a), str(b), "--tolerance", "3"]) == 0


def test_compare_different_sizes_is_a_clear_error(tmp_path, capsys, two_images):
    a, _b, _ = two_images
    small = save(tmp_path / "small.png", np.zeros((4, 4, 3), np.uint8))
    assert main(["compare", str(a), str(small)]) == 1
    line = only_error_line(capsys.readouterr().err)
    assert "differ in size" in line and "16x12" in line and "4x4" in line


def test_compare_missing_image_is_a_clear_error(tmp_path, capsys, two_images):
    a, _b, _ = two_images
    missing = tmp_path / "nope.png"
    assert main(["compare", str(a), str(missing)]) == 1
    assert str(missing) in only_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------------------ info
def test_info_prints_renderer_and_version(gl_context, capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^renderer: +\S", out, re.M)
    assert re.search(r"^version: +\S", out, re.M)
    assert gl_context.renderer in out and gl_context.version in out


# --------------------------------------------------------------------------- gallery
def test_gallery_writes_images_index_and_results(gl_context, tmp_path, capsys):
    out = tmp_path / "gal"
    rc = main(["gallery", str(RED_IN_GREEN), str(BARN), "-o", str(out), "--size", "64x64"])
    stdout = capsys.readouterr().out
    assert rc == 0, stdout
    for stem in ("red_in_green", "barn"):
        for kind in ("gl", "reference", "diff"):
            assert png(out / f"{stem}.{kind}.png").shape == (64, 64, 3)
    rows = json.loads((out / "results.json").read_text())
    assert [r["scene"] for r in rows] == ["red_in_green", "barn"]
    page = (out / "index.html").read_text(encoding="utf-8")
    sections = re.findall(r'<section class="[^"]*" data-scene="([^"]+)">(.*?)</section>', page, re.S)
    assert [s for s, _ in sections] == ["red_in_green", "barn"]
    for (stem, body), row, path in zip(sections, rows, (RED_IN_GREEN, BARN)):
        desc = glpipe.load_scene(path).description
        assert desc and row["description"] == desc
        assert desc in html.unescape(page)
        exact = re.search(r'<td class="exact">([0-9.]+)%</td>', body).group(1)
        assert exact == f"{100 * row['exact_fraction']:.3f}"
        assert row["ok"] is True and row["width"] == row["height"] == 64
        for kind in ("gl", "reference", "diff"):
            assert f'src="{stem}.{kind}.png"' in body
    assert "wrote 2 scenes" in stdout


# ------------------------------------------------------------------- shaders export
def test_shaders_export_copies_and_does_not_overwrite(tmp_path, capsys):
    d = tmp_path / "sh"
    assert main(["shaders", "export", str(d)]) == 0
    shipped = sorted(p.name for p in packaged_shader_dir().iterdir()
                     if p.suffix in (".glsl", ".vert", ".frag"))
    assert shipped and sorted(p.name for p in d.iterdir()) == shipped
    for name in shipped:
        assert (d / name).read_bytes() == (packaged_shader_dir() / name).read_bytes()
    assert f"copied {len(shipped)} shader files" in capsys.readouterr().out

    edited = d / "lighting.glsl"
    edited.write_text("// my edit\n", encoding="utf-8")
    assert main(["shaders", "export", str(d)]) == 0
    out = capsys.readouterr().out
    assert edited.read_text(encoding="utf-8") == "// my edit\n"
    assert f"skip {edited}" in out and "--force" in out
    assert "copied 0 shader files" in out

    assert main(["shaders", "export", str(d), "--force"]) == 0
    assert edited.read_bytes() == (packaged_shader_dir() / "lighting.glsl").read_bytes()


# ------------------------------------------------------------------------- errors
@pytest.mark.parametrize("cmd", [["render", "{f}", "-o", "{o}"], ["check", "{f}"],
                                 ["gallery", "{f}", "-o", "{o}"]])
def test_missing_scene_file_exit_1_one_line(tmp_path, capsys, cmd):
    missing = tmp_path / "no_such_scene.toml"
    argv = [a.format(f=missing, o=tmp_path / "o.png") for a in cmd]
    assert main(argv) == 1      # a failure; 2 is for usage errors
    line = only_error_line(capsys.readouterr().err)
    assert str(missing) in line


# ------------------------------------------------------------------- entry point
def test_python_dash_m_glpipe(tmp_path):
    out = tmp_path / "s.png"
    env = {k: v for k, v in os.environ.items() if k != "GLPIPE_SHADERS"}
    r = subprocess.run([sys.executable, "-m", "glpipe", "render", str(RED_IN_GREEN), "-o", str(out),
                        "--size", "40x24", "--backend", "reference"],
                       capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert png(out).shape == (24, 40, 3)
    r = subprocess.run([sys.executable, "-m", "glpipe", "render", str(tmp_path / "missing.toml"),
                        "-o", str(out)], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 1
    assert only_error_line(r.stderr)
    r = subprocess.run([sys.executable, "-m", "glpipe", "--help"], capture_output=True, text=True,
                       timeout=60, env=env)
    assert r.returncode == 0
    for sub in ("render", "check", "compare", "gallery", "info", "shaders"):
        assert sub in r.stdout


def test_check_writes_nothing_unasked(tmp_path, monkeypatch, gl_context, capsys):
    """`glpipe check` and `compare` in a working directory of their own: without --diff nothing is
    left behind there (a default SCENE.diff.png once landed in the repository's root); with it,
    exactly the file asked for."""
    monkeypatch.chdir(tmp_path)
    assert main(["check", str(RED_IN_GREEN), "--size", "48x32"]) == 0
    a = save(tmp_path / "a.png", np.zeros((4, 4, 3)))
    b = save(tmp_path / "b.png", np.zeros((4, 4, 3)))
    assert main(["compare", str(a), str(b)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]
    assert main(["check", str(RED_IN_GREEN), "--size", "48x32", "--diff", "d.png"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png", "d.png"]


# ------------------------------------------------------ --OPTION=-- (issue 22.11)
def _commands(parser, path=()):
    """(command path, parser) for every command and sub-command of the CLI."""
    import argparse
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sp in action.choices.items():
                yield from _commands(sp, path + (name,))
    if path:
        yield path, parser


def test_every_option_given_dash_dash_is_a_usage_error(tmp_path, monkeypatch, capsys):
    """Python 3.11's argparse drops a ``--`` value: ``render --output=--`` was "a bug in glpipe",
    ``probe --pixel=--`` probed pixel (W, H), ``--size=--`` was accepted. Every option of every
    command, as ``--OPTION=--``, ``-o=--`` and ``-o--``: exit 2, one line naming the option,
    and nothing written."""
    from glpipe.tools.cli import build_parser
    monkeypatch.chdir(tmp_path)
    tried = 0
    for path, parser in _commands(build_parser()):
        # the command's positionals given (names of files that do not exist), so that only the
        # option's value can be what is refused
        positionals = [f"no-such-{a.dest}" for a in parser._actions
                       if not a.option_strings and a.nargs in (None, "+")]
        for action in parser._actions:
            if action.dest in ("help", "version") or not action.option_strings:
                continue
            for opt in action.option_strings:
                forms = [f"{opt}=--"] + ([f"{opt}--"] if not opt.startswith("--") else [])
                for form in forms:
                    with pytest.raises(SystemExit) as e:
                        main([*path, *positionals, form])
                    err = capsys.readouterr().err
                    assert e.value.code == 2, (path, form, err)
                    assert len(err.strip().splitlines()) == 1, (path, form, err)
                    assert f"glpipe {' '.join(path)}: error: argument {opt}: " in err, (path, form, err)
                    tried += 1
    assert tried >= 61                  # every option string of every command, and short forms
    assert os.listdir(tmp_path) == []


def test_dash_dash_still_ends_the_options(tmp_path, capsys):
    """A bare ``--`` still ends the options (what follows is a file name, even ``--x=--``)."""
    assert main(["render", "-o", str(tmp_path / "o.png"), "--", "--x=--"]) == 1
    assert "--x=--: no such scene file" in capsys.readouterr().err


# -------------------------------------------------- render's camera options (issue 22.10)
CAMERA_SCENE = """
width = 64
height = 48
{camera}
[[lights]]
position = [3.0, 4.0, 5.0]
[[objects]]
mesh = "sphere"
mesh_params = {{ slices = 12, stacks = 6 }}
material = "red_plastic"
[[objects]]
mesh = "cube"
translate = [1.2, -0.4, -0.6]
scale = 0.5
material = "shiny"
"""
BASE_CAMERA = """[camera]
eye = [0.5, 1.0, 4.0]
target = [0.2, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
fov_y = 50.0
near = 0.5
far = 20.0
"""
# an OpenCV world -> camera pose: 5 units in front of the origin, looking back at it, rotated 20
# degrees about the view axis (rows: R | t)
_C, _S = np.cos(np.radians(20)), np.sin(np.radians(20))
POSE_CV = np.array([[_C, -_S, 0, 0.3], [_S, _C, 0, -0.2], [0, 0, 1, 5.0], [0, 0, 0, 1]])
FLIP = np.diag([1.0, -1.0, -1.0, 1.0])        # OpenCV <-> OpenGL camera axes


def _toml_matrix(m) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in m) + "]"


def _look_at_view():
    from glpipe.scene.transforms import look_at
    return look_at((0.5, 1.0, 4.0), (0.2, 0.0, 0.0), (0.0, 1.0, 0.0))


# (options, the [camera] table a scene file says the same with, the image size)
CAMERA_CASES = {
    "eye": (["--eye=-1,1.5,3.5"], BASE_CAMERA.replace("[0.5, 1.0, 4.0]", "[-1.0, 1.5, 3.5]"), None),
    "target+up": (["--target", "0,0.5,0", "--up", "0.3,1,0"],
                  BASE_CAMERA.replace("[0.2, 0.0, 0.0]", "[0.0, 0.5, 0.0]").replace(
                      "up = [0.0, 1.0, 0.0]", "up = [0.3, 1.0, 0.0]"), None),
    "fov": (["--fov", "30"], BASE_CAMERA.replace("50.0", "30.0"), None),
    "near+far": (["--near", "3.6", "--far", "4.6"],
                 BASE_CAMERA.replace("0.5\n", "3.6\n").replace("20.0", "4.6"), None),
    # a lens alone keeps the camera where it was: its view matrix, in OpenGL axes
    "intrinsics": (["--intrinsics", "60,50,28,20", "--size", "64x48"],
                   f"[camera]\nworld_to_camera = {_toml_matrix(_look_at_view())}\naxes = \"opengl\"\n"
                   "intrinsics = [60.0, 50.0, 28.0, 20.0]\nnear = 0.5\nfar = 20.0\n", (64, 48)),
    "world-to-camera npy": (["--world-to-camera", "{npy}"],
                            f"[camera]\nworld_to_camera = {_toml_matrix(POSE_CV)}\naxes = \"opencv\"\n"
                            "fov_y = 50.0\nnear = 0.5\nfar = 20.0\n", None),
    "world-to-camera text, opengl axes": (["--world-to-camera", "{gl_txt}", "--axes", "opengl"],
                                          f"[camera]\nworld_to_camera = {_toml_matrix(FLIP @ POSE_CV)}\n"
                                          "axes = \"opengl\"\nfov_y = 50.0\nnear = 0.5\nfar = 20.0\n", None),
    "world-to-camera + intrinsics": (["--world-to-camera", "{txt}", "--intrinsics", "70,70,31.5,23.5",
                                      "--size", "64x48"],
                                     f"[camera]\nworld_to_camera = {_toml_matrix(POSE_CV)}\n"
                                     "intrinsics = [70.0, 70.0, 31.5, 23.5]\nnear = 0.5\nfar = 20.0\n",
                                     (64, 48)),
}


def _matrix_files(tmp_path) -> dict:
    np.save(tmp_path / "pose.npy", POSE_CV)
    # text: spaces and commas, a comment; repr keeps every bit of the doubles
    (tmp_path / "pose.txt").write_text("# world -> camera, OpenCV axes\n" + "\n".join(
        ", ".join(repr(float(v)) for v in row) for row in POSE_CV) + "\n")
    (tmp_path / "pose_gl.txt").write_text("\n".join(
        " ".join(repr(float(v)) for v in row) for row in FLIP @ POSE_CV) + "\n")
    return {"npy": tmp_path / "pose.npy", "txt": tmp_path / "pose.txt", "gl_txt": tmp_path / "pose_gl.txt"}


@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_camera_options_render_as_the_scene_files_camera(backend, tmp_path, capsys, case):
    """Each camera option of `glpipe render` changes the image exactly as the same [camera]
    fields in the scene file do (and does change it)."""
    opts, camera, size = CAMERA_CASES[case]
    files = _matrix_files(tmp_path)
    opts = [o.format(**files) for o in opts]
    base = tmp_path / "base.toml"
    base.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    same = tmp_path / "same.toml"
    same.write_text(CAMERA_SCENE.format(camera=camera))
    run = ["--backend", backend]
    assert main(["render", str(base), "-o", str(tmp_path / "plain.png"), *run]) == 0
    assert main(["render", str(base), "-o", str(tmp_path / "opts.png"), *run, *opts]) == 0
    assert main(["render", str(same), "-o", str(tmp_path / "file.png"), *run]) == 0
    capsys.readouterr()
    opts_img, file_img = png(tmp_path / "opts.png"), png(tmp_path / "file.png")
    assert opts_img.shape[:2] == (48, 64)
    assert np.array_equal(opts_img, file_img), int((opts_img != file_img).any(axis=2).sum())
    assert not np.array_equal(opts_img, png(tmp_path / "plain.png"))


@pytest.mark.parametrize("case", ["eye", "world-to-camera npy"])
def test_check_and_probe_take_the_camera_options(tmp_path, capsys, case):
    """`glpipe check` and `glpipe probe` take render's camera options, with the same meaning:
    the check's report and the probe's values through the options are those through the same
    [camera] in the scene file (they were "unrecognized arguments")."""
    opts, camera, size = CAMERA_CASES[case]
    opts = [o.format(**_matrix_files(tmp_path)) for o in opts]
    base = tmp_path / "base.toml"
    base.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    same = tmp_path / "same.toml"
    same.write_text(CAMERA_SCENE.format(camera=camera))
    reports = []
    for scene, extra in ((base, opts), (same, []), (base, [])):
        assert main(["check", str(scene), *extra]) == 0
        reports.append(capsys.readouterr().out.replace(str(scene), "SCENE"))
    assert reports[0] == reports[1] and reports[0] != reports[2]
    values = []
    for k, (scene, extra) in enumerate(((base, opts), (same, []), (base, []))):
        out = tmp_path / f"v{k}.npy"
        assert main(["probe", str(scene), "--var", "v_w", "-o", str(out), "--npy", *extra]) == 0
        values.append(np.load(out))
    capsys.readouterr()
    assert np.array_equal(values[0], values[1], equal_nan=True)
    assert not np.array_equal(values[0], values[2], equal_nan=True)


def test_camera_options_on_a_mesh_file(tmp_path, capsys):
    """A mesh file on its own: the options change its framing camera, keeping what they do not
    name (here the target, up, near and far of the framing)."""
    import dataclasses
    from glpipe.formats.scenefile import scene_from_mesh_file
    obj = tmp_path / "tet.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    out = tmp_path / "m.png"
    assert main(["render", str(obj), "-o", str(out), "--size", "48x40", "--backend", "reference",
                 "--eye", "0.5,2.5,3", "--fov", "60"]) == 0
    framed = scene_from_mesh_file(obj, 48, 40)
    cam = dataclasses.replace(framed.camera, eye=(0.5, 2.5, 3.0), fov_y=60.0)
    expected = glpipe.render(dataclasses.replace(framed, camera=cam), 48, 40, backend="reference")
    assert np.array_equal(png(out), expected.color[..., :3])
    plain = glpipe.render(framed, 48, 40, backend="reference")
    assert not np.array_equal(png(out), plain.color[..., :3])


@pytest.mark.parametrize("opts, says", [
    (["--eye", "1,2,3", "--world-to-camera", "{npy}"], "--eye is not with --world-to-camera"),
    (["--up", "0,1,0", "--world-to-camera", "{npy}"], "--up is not with --world-to-camera"),
    (["--intrinsics", "50,50,32,24", "--size", "64x48", "--fov", "40"], "--fov is not with --intrinsics"),
    (["--intrinsics", "50,50,32,24"], "--intrinsics needs --size WxH"),
    (["--axes", "opengl"], "--axes says the axes of --world-to-camera"),
    (["--eye", "1,2"], "argument --eye: needs 3 comma-separated numbers"),
    (["--target", "1,inf,0"], "argument --target: 'inf' is not a finite number"),
    (["--intrinsics", "0,50,32,24", "--size", "64x48"], "argument --intrinsics: fx and fy"),
    (["--intrinsics", "50,50,32", "--size", "64x48"], "argument --intrinsics: needs 4"),
    (["--fov", "wide"], "argument --fov: 'wide' is not a finite number"),
    (["--fov", "180"], "camera.fov_y must be in (0, 180)"),
    (["--near", "5", "--far", "2"], "camera.far must be > camera.near"),
    (["--eye", "0.2,0,0"], "camera.target must differ from camera.eye"),
    (["--up", "0.3,1,4"], "must not be parallel to the view direction"),
    (["--world-to-camera", "{missing}"], "no.npy: no such --world-to-camera matrix file"),
    (["--world-to-camera", "{three_by_four}"], "3x4.npy: a matrix of shape (3, 4), not 4x4"),
    (["--world-to-camera", "{three_rows}"], "3rows.txt: a matrix of shape (3, 4), not 4x4"),
    (["--world-to-camera", "{ragged}"], "ragged.txt: rows of [3, 4] numbers"),
    (["--world-to-camera", "{nan}"], "nan.txt: entry [1][2] is nan"),
    (["--world-to-camera", "{inf}"], "inf.npy: entry [0][3] is inf"),
    (["--world-to-camera", "{words}"], "words.txt, line 2: 'a b c d' is not a row of numbers"),
    (["--world-to-camera", "{scaled}"], "must have a rotation as its upper 3x3"),
    (["--world-to-camera", "{strings}"], "strings.npy: holds <U1 values"),
])
def test_camera_option_errors_are_usage_errors(tmp_path, capsys, opts, says):
    """Bad values, conflicting options and bad matrix files: exit 2, one line that says which
    option (or which file) and what is wrong, nothing rendered."""
    scene = tmp_path / "s.toml"
    scene.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    np.save(tmp_path / "pose.npy", POSE_CV)
    np.save(tmp_path / "3x4.npy", POSE_CV[:3])
    (tmp_path / "3rows.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    (tmp_path / "ragged.txt").write_text("1 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (tmp_path / "nan.txt").write_text("1 0 0 0\n0 1 nan 0\n0 0 1 0\n0 0 0 1\n")
    bad = np.eye(4)
    bad[0, 3] = np.inf
    np.save(tmp_path / "inf.npy", bad)
    (tmp_path / "words.txt").write_text("1 0 0 0\na b c d\n")
    np.save(tmp_path / "scaled.npy", np.diag([2.0, 2.0, 2.0, 1.0]))
    np.save(tmp_path / "strings.npy", np.array([["a"] * 4] * 4))
    names = {"npy": "pose.npy", "missing": "no.npy", "three_by_four": "3x4.npy", "three_rows": "3rows.txt",
             "ragged": "ragged.txt", "nan": "nan.txt", "inf": "inf.npy", "words": "words.txt",
             "scaled": "scaled.npy", "strings": "strings.npy"}
    opts = [o.format(**{k: tmp_path / v for k, v in names.items()}) for o in opts]
    out = tmp_path / "o.png"
    try:
        rc = main(["render", str(scene), "-o", str(out), "--backend", "reference", *opts])
    except SystemExit as e:
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert says in err, err
    assert not out.exists()


def test_fov_on_an_orthographic_scene_is_an_error_not_ignored(tmp_path, capsys):
    """`glpipe render examples/barn_orthographic.toml --fov 10` wrote the same image as
    without --fov: a parallel projection has no field of view, and the option was dropped."""
    scene = tmp_path / "o.toml"
    scene.write_text('[camera]\nprojection = "orthographic"\northo_height = 3.0\n'
                     '[[objects]]\nmesh = "sphere"\n')
    out = tmp_path / "o.png"
    try:
        rc = main(["render", str(scene), "-o", str(out), "--backend", "reference", "--size", "16x16",
                   "--fov", "10"])
    except SystemExit as e:
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "--fov" in err and "orthographic" in err and "ortho_height" in err, err
    assert not out.exists()


# ------------------------------------------- camera options of watch and batch (issue 22.10)
def _exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


@pytest.mark.parametrize("case", ["eye", "intrinsics", "world-to-camera + intrinsics"])
def test_watch_and_batch_camera_options_render_as_the_scene_files_camera(backend, tmp_path, capsys, case):
    """`glpipe watch` and `glpipe batch` take render's camera options with render's meaning: their
    image through the options is the one through the same [camera] in the scene file (they were
    "unrecognized arguments")."""
    opts, camera, size = CAMERA_CASES[case]
    opts = [o.format(**_matrix_files(tmp_path)) for o in opts]
    base = tmp_path / "base.toml"
    base.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    same = tmp_path / "same.toml"
    same.write_text(CAMERA_SCENE.format(camera=camera))
    run = ["--backend", backend]
    assert main(["render", str(same), "-o", str(tmp_path / "file.png"), *run]) == 0
    assert main(["render", str(base), "-o", str(tmp_path / "plain.png"), *run]) == 0
    assert main(["watch", str(base), "-o", str(tmp_path / "watch.png"), "--once", *run, *opts]) == 0
    assert main(["batch", str(base), "-o", str(tmp_path / "batch"), "-j", "1", *run, *opts]) == 0
    capsys.readouterr()
    file_img = png(tmp_path / "file.png")
    assert not np.array_equal(file_img, png(tmp_path / "plain.png"))
    for got in (tmp_path / "watch.png", tmp_path / "batch" / "base.png"):
        img = png(got)
        assert np.array_equal(img, file_img), (got.name, int((img != file_img).any(axis=2).sum()))


def test_batch_camera_options_apply_to_every_scene(tmp_path, capsys):
    """Every scene of a batch takes the options alike, what they leave out staying its own: each
    image is `glpipe render`'s of that scene with the same options, in worker processes too (the
    options and the matrix read from the file travel to them)."""
    files = _matrix_files(tmp_path)
    scenes = [tmp_path / "base.toml", tmp_path / "other.toml"]
    scenes[0].write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    scenes[1].write_text(CAMERA_SCENE.format(camera=BASE_CAMERA.replace("50.0", "35.0")).replace(
        "red_plastic", "shiny"))
    for opts in (["--eye=-1,1.5,3.5"], ["--world-to-camera", str(files["npy"]), "--intrinsics", "70,70,31.5,23.5",
                                         "--size", "64x48"]):
        out = tmp_path / ("batch" + str(len(opts)))
        assert main(["batch", *map(str, scenes), "-o", str(out), "-j", "2", "--backend", "reference", *opts]) == 0
        images = []
        for s in scenes:
            one = tmp_path / f"{s.stem}.{len(opts)}.png"
            assert main(["render", str(s), "-o", str(one), "--backend", "reference", *opts]) == 0
            images.append(png(one))
            assert np.array_equal(png(out / f"{s.stem}.png"), images[-1]), (opts, s.name)
        # the part the options leave out is each scene's own (here the field of view, the material)
        assert not np.array_equal(*images)
    capsys.readouterr()


@pytest.mark.parametrize("command", ["watch", "batch"])
@pytest.mark.parametrize("opts, says", [
    (["--eye", "1,2,3", "--world-to-camera", "{npy}"], "--eye is not with --world-to-camera"),
    (["--intrinsics", "50,50,32,24", "--size", "64x48", "--fov", "40"], "--fov is not with --intrinsics"),
    (["--intrinsics", "50,50,32,24"], "--intrinsics needs --size WxH"),
    (["--axes", "opengl"], "--axes says the axes of --world-to-camera"),
    (["--eye", "1,2"], "argument --eye: needs 3 comma-separated numbers"),
    (["--world-to-camera", "{missing}"], "no.npy: no such --world-to-camera matrix file"),
    (["--world-to-camera", "{nan}"], "nan.txt: entry [1][2] is nan"),
])
def test_watch_and_batch_camera_option_errors_are_usage_errors(tmp_path, capsys, command, opts, says):
    """What is wrong with the options themselves (a conflict, a bad value, a bad matrix file) is a
    usage error before anything renders: exit 2, one line naming the option or the file, nothing
    written (not a watch waiting for a change that cannot mend it, nor a batch of failed scenes)."""
    scene = tmp_path / "s.toml"
    scene.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    np.save(tmp_path / "pose.npy", POSE_CV)
    (tmp_path / "nan.txt").write_text("1 0 0 0\n0 1 nan 0\n0 0 1 0\n0 0 0 1\n")
    names = {"npy": tmp_path / "pose.npy", "missing": tmp_path / "no.npy", "nan": tmp_path / "nan.txt"}
    opts = [o.format(**names) for o in opts]
    out = tmp_path / ("o.png" if command == "watch" else "out")
    extra = ["--once"] if command == "watch" else ["-j", "1"]
    assert _exit_code([command, str(scene), "-o", str(out), "--backend", "reference", *extra, *opts]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert says in err, err
    assert not out.exists()


def test_batch_camera_options_are_not_with_cluster(tmp_path, capsys):
    """--cluster jobs carry their own cameras (the job file's "cameras"): camera options there
    are a usage error naming the option, not dropped."""
    scene = tmp_path / "s.toml"
    scene.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    out = tmp_path / "out"
    assert _exit_code(["batch", str(scene), "-o", str(out), "--cluster", "local:1", "--fov", "30"]) == 2
    err = capsys.readouterr().err
    assert "--fov is not with --cluster" in err and "--job-file" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_camera_wrong_for_one_scene_fails_that_scene_and_watch_waits(tmp_path, capsys):
    """What depends on the scene (--fov on an orthographic camera) fails that scene: batch
    reports it as an ERROR that names the option and renders the others (exit 1); watch prints
    it and waits for a change, as for a broken scene (--once: exit 1)."""
    ortho = tmp_path / "ortho.toml"
    ortho.write_text('[camera]\nprojection = "orthographic"\northo_height = 3.0\n[[objects]]\nmesh = "sphere"\n')
    persp = tmp_path / "persp.toml"
    persp.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    out = tmp_path / "out"
    assert main(["batch", str(ortho), str(persp), "-o", str(out), "-j", "1", "--backend", "reference",
                 "--size", "32x24", "--fov", "30"]) == 1
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.startswith("ERROR"))
    assert "ortho" in line and "--fov 30" in line and "orthographic" in line, text
    assert (out / "persp.png").exists() and not (out / "ortho.png").exists()
    assert main(["watch", str(ortho), "-o", str(tmp_path / "w.png"), "--once", "--backend", "reference",
                 "--fov", "30"]) == 1
    err = capsys.readouterr().err
    assert "--fov 30" in err and "waiting for the next change" in err, err
    assert not (tmp_path / "w.png").exists()


def test_outputs_never_overwrite_the_pose_file(tmp_path, capsys):
    """The --world-to-camera file is an input: watch's -o on it and a batch whose output would
    replace it are refused, the file kept."""
    scene = tmp_path / "s.toml"
    scene.write_text(CAMERA_SCENE.format(camera=BASE_CAMERA))
    pose = tmp_path / "s.png"           # a text pose that batch's s.png would replace
    pose.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in POSE_CV) + "\n")
    before = pose.read_bytes()
    assert _exit_code(["watch", str(scene), "-o", str(pose), "--once", "--backend", "reference",
                       "--world-to-camera", str(pose)]) == 2
    assert _exit_code(["batch", str(scene), "-o", str(tmp_path), "-j", "1", "--backend", "reference",
                       "--world-to-camera", str(pose)]) == 2
    err = capsys.readouterr().err
    assert err.count(f"the output would overwrite {pose}, an input of this run") == 2, err
    assert pose.read_bytes() == before


def test_a_negative_camera_value_without_equals_says_how(tmp_path, capsys):
    """argparse takes `-1,2,3` in `--eye -1,2,3` for an option: the error says to write --eye=-1,2,3."""
    with pytest.raises(SystemExit) as e:
        main(["render", str(RED_IN_GREEN), "-o", str(tmp_path / "o.png"), "--eye", "-1,2,3"])
    assert e.value.code == 2
    line = capsys.readouterr().err.strip()
    assert "argument --eye: expected one argument; a negative number needs the = form, like --eye=-1,2,3" in line
    assert main(["render", str(RED_IN_GREEN), "-o", str(tmp_path / "o.png"), "--eye=-1,2,3", "--size", "16x16",
                 "--backend", "reference"]) == 0
