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
