"""Every file glpipe reads must be a regular file, checked before it is opened (issue 12,
item 8): a FIFO named as a scene, mesh, material library, texture, shader, include,
golden or compare input is a quick one-line error, never a hang.

Each test runs under ``signal.alarm``: opening a FIFO for reading blocks in the open()
system call until a writer appears, and the alarm's handler raising interrupts it, so
a regression fails the test in a few seconds instead of hanging the suite."""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe.errors import GlpipeError, MeshError, SceneError, ShaderError  # noqa: E402
from glpipe.formats import inputs  # noqa: E402

pytestmark = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs (POSIX)")

LIMIT_S = 5


class Hung(BaseException):
    """Not an Exception: glpipe's `except Exception` around Pillow must not turn it into a message."""


@pytest.fixture(autouse=True)
def no_hang():
    """Fail (not hang) if anything blocks for LIMIT_S seconds."""
    def ring(signum, frame):
        raise Hung(f"blocked for {LIMIT_S} s")
    old = signal.signal(signal.SIGALRM, ring)
    signal.alarm(LIMIT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


SCENE = """\
width = 8
height = 8
[camera]
eye = [0.0, 0.0, 3.0]
target = [0.0, 0.0, 0.0]
[[lights]]
position = [2.0, 2.0, 2.0]
[[objects]]
mesh = "{mesh}"
{extra}
"""

OBJ = """\
{mtllib}
v -1 -1 0
v 1 -1 0
v 0 1 0
vt 0 0
vt 1 0
vt 0.5 1
vn 0 0 1
{usemtl}
f 1/1/1 2/2/1 3/3/1
"""


def fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def refused_as_fifo(excinfo, path: Path) -> str:
    msg = str(excinfo.value)
    assert "FIFO" in msg and str(path.absolute()) in msg and "\n" not in msg, msg
    return msg


def scene_with(tmp_path: Path, mesh="sphere", extra="") -> Path:
    s = tmp_path / "s.toml"
    s.write_text(SCENE.format(mesh=mesh, extra=extra), encoding="utf-8")
    return s


def test_scene_file_fifo(tmp_path):
    f = fifo(tmp_path / "s.toml")
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(f)
    refused_as_fifo(e, f)


def test_symlink_to_fifo_is_a_fifo(tmp_path):
    f = fifo(tmp_path / "real.toml")
    link = tmp_path / "link.toml"
    link.symlink_to(f)
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(link)
    assert "FIFO" in str(e.value) and "link.toml" in str(e.value)


def test_obj_fifo(tmp_path):
    f = fifo(tmp_path / "m.obj")
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(scene_with(tmp_path, mesh="m.obj"))
    refused_as_fifo(e, f)
    from glpipe.formats.objfile import load_obj
    with pytest.raises(MeshError) as e:
        load_obj(f)
    refused_as_fifo(e, f)


def test_mtl_fifo(tmp_path):
    (tmp_path / "m.obj").write_text(OBJ.format(mtllib="mtllib m.mtl", usemtl="usemtl red"))
    f = fifo(tmp_path / "m.mtl")
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(scene_with(tmp_path, mesh="m.obj"))
    msg = refused_as_fifo(e, f)
    assert "m.obj:1: mtllib:" in msg, msg    # the statement that named it


def test_mtl_map_kd_fifo(tmp_path):
    """The issue's case: the MTL path did not check, and the load hung forever."""
    (tmp_path / "m.obj").write_text(OBJ.format(mtllib="mtllib m.mtl", usemtl="usemtl red"))
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 0.8 0.1 0.1\nmap_Kd tex.png\n")
    f = fifo(tmp_path / "tex.png")
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(scene_with(tmp_path, mesh="m.obj"))
    msg = refused_as_fifo(e, f)
    assert "m.mtl:1" in msg, msg          # the material that named it


def test_toml_texture_fifo(tmp_path):
    f = fifo(tmp_path / "tex.png")
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(scene_with(tmp_path, extra='textures = [{ source = "tex.png" }]'))
    refused_as_fifo(e, f)
    from glpipe.formats.textures import load_image
    with pytest.raises(SceneError) as e:
        load_image(f)
    refused_as_fifo(e, f)


def test_shader_and_include_fifo(tmp_path):
    from glpipe.gl.shaders import load_shader
    f = fifo(tmp_path / "x.frag")
    with pytest.raises(ShaderError) as e:
        load_shader("x.frag", tmp_path)
    refused_as_fifo(e, f)
    (tmp_path / "y.frag").write_text('#include "inc.glsl"\nvoid main() {}\n')
    inc = fifo(tmp_path / "inc.glsl")
    with pytest.raises(ShaderError) as e:
        load_shader("y.frag", tmp_path)
    msg = refused_as_fifo(e, inc)
    assert 'y.frag:1: #include "inc.glsl":' in msg, msg


def test_golden_fifo(tmp_path):
    from glpipe.testing import regression as R
    png = fifo(tmp_path / "g.png")
    with pytest.raises(GlpipeError) as e:
        R.load_png(png)
    refused_as_fifo(e, png)
    npy = fifo(tmp_path / "g.npy")
    with pytest.raises(GlpipeError) as e:
        R.load_npy(npy)
    refused_as_fifo(e, npy)
    cfg = fifo(tmp_path / "pyproject.toml")
    with pytest.raises(GlpipeError) as e:
        R.load_config(tmp_path)
    refused_as_fifo(e, cfg)


def test_golden_fifo_in_a_check_is_refused_not_replaced(tmp_path):
    """A FIFO where the golden belongs is not "missing": --glpipe-update must not replace it."""
    from glpipe.testing import regression as R
    golden_dir = tmp_path / "goldens"
    golden_dir.mkdir()
    png, _ = R.golden_paths(golden_dir, "t")
    fifo(png)
    ctx = R.CheckContext(nodeid="test_x.py::t", test_dir=tmp_path, golden_dir=golden_dir,
                         results_dir=tmp_path / "results", worker="main", rootdir=tmp_path,
                         invocation_dir=tmp_path, update=True)
    with pytest.raises(GlpipeError) as e:
        R.run_check(ctx, scene_with(tmp_path), name="t", backend="reference")
    refused_as_fifo(e, png)
    assert png.is_fifo()


def test_compare_input_fifo(tmp_path, capsys):
    from glpipe.tools.cli import main
    good = tmp_path / "b.png"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(good)
    f = fifo(tmp_path / "a.png")
    assert main(["compare", str(f), str(good)]) != 0
    err = capsys.readouterr().err
    assert "FIFO" in err and str(f) in err and "Traceback" not in err


def test_directory_and_missing_are_named_absolutely(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d.obj").mkdir()
    with pytest.raises(SceneError, match=r"is a directory, not a regular OBJ file"):
        glpipe.load_scene(scene_with(tmp_path, mesh="d.obj"))
    # a missing OBJ, scene loaded by a relative name: the absolute path, as for a scene
    (tmp_path / "t.toml").write_text(SCENE.format(mesh="nope.obj", extra=""))
    with pytest.raises(SceneError) as e:
        glpipe.load_scene("t.toml")
    assert str(tmp_path / "nope.obj") in str(e.value), str(e.value)
    from glpipe.formats.objfile import load_obj
    with pytest.raises(MeshError) as e:
        load_obj("gone.obj")
    assert str(tmp_path / "gone.obj") in str(e.value), str(e.value)


def test_swapped_for_a_fifo_after_the_check_does_not_block(tmp_path, monkeypatch):
    """The race: a file that passed the stat check and is a FIFO by the time it is opened.
    O_NONBLOCK makes the open return at once, fstat refuses it."""
    f = fifo(tmp_path / "late.png")
    monkeypatch.setattr(inputs, "check_regular", lambda path, what, error=GlpipeError: Path(path))
    with pytest.raises(SceneError) as e:
        inputs.open_input(f, "texture image", error=SceneError)
    refused_as_fifo(e, f)


def test_recording_lists_what_a_load_looked_for(tmp_path):
    s = scene_with(tmp_path, extra='textures = [{ source = "missing.png" }]')
    (tmp_path / "bystander.txt").write_text("x")
    with inputs.recording() as read:
        with pytest.raises(SceneError):
            glpipe.load_scene(s)
    assert read == {s.absolute(), (tmp_path / "missing.png").absolute()}


def test_watch_stamp_of_a_fifo_does_not_block(tmp_path):
    from glpipe.tools.watch import Watcher
    s = scene_with(tmp_path)
    w = Watcher(s, tmp_path / "o.png", backend="reference")
    s.unlink()
    fifo(s)        # the scene became a FIFO: the watch loop checksums its dependencies
    assert s in w.stamps()
    assert w.render() is False
