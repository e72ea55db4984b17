"""``glpipe watch``: re-renders on every change to the scene, its textures or a shader,
keeps the last good image on errors and survives files that vanish for a moment.

The command runs as a real subprocess (so Ctrl-C is a real SIGINT); every wait is
bounded."""
from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402
from glpipe.tools.watch import scene_dependencies, watch  # noqa: E402

EX = ROOT / "examples"
WAIT = 20.0          # seconds for any one expected line

SCENE = """\
description = "a sphere to watch"
width = 48
height = 48

[camera]
eye = [0.0, 0.0, 4.0]
target = [0.0, 0.0, 0.0]

[[lights]]
position = [3.0, 4.0, 5.0]
diffuse = [1.0, 1.0, 1.0]

[[objects]]
mesh = "sphere"
material = {{ ambient = [0.1, 0.1, 0.1], diffuse = {colour}, specular = [0.0, 0.0, 0.0] }}
"""


def png_bytes(path: Path) -> bytes:
    return path.read_bytes()


def png(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


class Proc:
    """A running ``glpipe watch`` whose merged stdout/stderr lines arrive on a queue."""

    def __init__(self, argv, cwd):
        env = {k: v for k, v in os.environ.items() if k != "GLPIPE_SHADERS"}
        env["PYTHONUNBUFFERED"] = "1"
        self.p = subprocess.Popen([sys.executable, "-m", "glpipe", "watch", *argv], cwd=cwd, env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.log: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.p.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def expect(self, pattern: str, timeout: float = WAIT) -> re.Match:
        """The next line matching ``pattern`` (earlier lines are kept in ``log``)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                line = self.lines.get(timeout=max(left, 0.01))
            except queue.Empty:
                line = ""
            if line is None:
                pytest.fail(f"glpipe watch exited ({self.p.poll()}) waiting for {pattern!r}:\n"
                            + "\n".join(self.log))
            if line:
                self.log.append(line)
                m = re.search(pattern, line)
                if m:
                    return m
            if time.monotonic() > deadline:
                pytest.fail(f"no line matching {pattern!r} within {timeout} s:\n" + "\n".join(self.log))

    def stop(self) -> int:
        """Ctrl-C: SIGINT, then the exit status (and the rest of the output in ``log``)."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        try:
            rc = self.p.wait(timeout=WAIT)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
            pytest.fail("glpipe watch did not stop on SIGINT:\n" + "\n".join(self.log))
        finally:
            self.reader.join(timeout=5)
            self.p.stdout.close()
        while not self.lines.empty():
            line = self.lines.get()
            if line:
                self.log.append(line)
        return rc


GOOD = r"^\[(\d+)\] out\.png: 48x48 \w+ AGREE"


def test_watch_rerenders_keeps_last_good_and_survives(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(colour="[0.8, 0.1, 0.1]"), encoding="utf-8")
    shaders = tmp_path / "sh"
    assert main(["shaders", "export", str(shaders)]) == 0
    out = tmp_path / "out.png"
    w = Proc([str(scene), "-o", str(out), "--shaders", str(shaders)], cwd=tmp_path)
    try:
        w.expect(GOOD)
        w.expect(r"^watching \d+ files")
        red = png(out)
        assert red.shape == (48, 48, 3) and red[24, 24, 0] > red[24, 24, 1]

        # 1. edit the colour: a new image
        scene.write_text(SCENE.format(colour="[0.1, 0.1, 0.8]"), encoding="utf-8")
        w.expect(GOOD)
        blue = png(out)
        assert blue[24, 24, 2] > blue[24, 24, 0], "the edit did not show"
        good_bytes = png_bytes(out)

        # 2. break a shader: the error (naming the file) is printed, the image stays
        lighting = shaders / "lighting.glsl"
        original = lighting.read_text(encoding="utf-8")
        lighting.write_text(original + "\nthis is not GLSL;\n", encoding="utf-8")
        m = w.expect(r"^\[\d+\] error: ")
        assert "shader" in m.string
        w.expect(r"keeping the last good image out\.png")
        assert any("lighting.glsl" in ln for ln in w.log), "\n".join(w.log)
        time.sleep(0.3)
        assert png_bytes(out) == good_bytes
        assert w.p.poll() is None

        # 3. fix it: renders again, the same image as before the break
        lighting.write_text(original, encoding="utf-8")
        w.expect(GOOD)
        assert np.array_equal(png(out), blue)

        # 4. delete the scene file (an editor saving by rename) and write it back
        scene.unlink()
        w.expect(r"^\[\d+\] error: .*no such scene file")
        assert w.p.poll() is None and png_bytes(out) == good_bytes
        tmp = tmp_path / ".scene.toml.swp"
        tmp.write_text(SCENE.format(colour="[0.1, 0.8, 0.1]"), encoding="utf-8")
        os.replace(tmp, scene)
        w.expect(GOOD)
        green = png(out)
        assert green[24, 24, 1] > green[24, 24, 0]

        # 5. a half-written (invalid) scene: an error, then the finished file renders
        scene.write_text("[camera\n", encoding="utf-8")
        w.expect(r"^\[\d+\] error: .*invalid TOML")
        assert np.array_equal(png(out), green)
        scene.write_text(SCENE.format(colour="[0.8, 0.8, 0.1]"), encoding="utf-8")
        w.expect(GOOD)
        assert not np.array_equal(png(out), green)
    finally:
        rc = w.stop()
    assert rc == 0, "\n".join(w.log)
    assert "Traceback" not in "\n".join(w.log)
    assert w.log[-1] == "glpipe watch: stopped"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_watch_once_and_missing_shader_dir(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(colour="[0.8, 0.1, 0.1]"), encoding="utf-8")
    out = tmp_path / "o.png"
    assert main(["watch", str(scene), "-o", str(out), "--once", "--backend", "reference"]) == 0
    assert png(out).shape == (48, 48, 3)
    assert "[1] o.png: 48x48 reference" in capsys.readouterr().out
    assert main(["watch", str(tmp_path / "nope.toml"), "-o", str(out), "--once"]) == 1
    assert "no such scene file" in capsys.readouterr().err
    assert main(["watch", str(scene), "-o", str(out), "--shaders", str(tmp_path / "none")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_dependencies_include_image_textures(tmp_path):
    shutil.copy(EX / "barn_textured.toml", tmp_path / "barn.toml")
    (tmp_path / "textures").mkdir()
    shutil.copy(EX / "textures" / "barn_wall.png", tmp_path / "textures" / "barn_wall.png")
    deps = scene_dependencies(tmp_path / "barn.toml", glpipe.load_scene(tmp_path / "barn.toml"))
    assert deps == {(tmp_path / "barn.toml").absolute(),
                    (tmp_path / "textures" / "barn_wall.png").absolute()}


@pytest.mark.parametrize("notify", [True, False], ids=["watchfiles", "polling"])
def test_watch_api_rerenders_when_a_texture_changes(gl_context, tmp_path, notify):
    """In process: watch() in this thread (it owns the GL context), edits from another."""
    shutil.copy(EX / "barn_textured.toml", tmp_path / "barn.toml")
    (tmp_path / "textures").mkdir()
    tex = tmp_path / "textures" / "barn_wall.png"
    shutil.copy(EX / "textures" / "barn_wall.png", tex)
    out = tmp_path / "barn.png"
    stop = threading.Event()
    first = {}

    def edit():
        deadline = time.monotonic() + WAIT
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        first["img"] = png(out)
        with Image.open(tex) as im:
            inverted = 255 - np.asarray(im.convert("RGB"))
        Image.fromarray(inverted.astype(np.uint8)).save(tmp_path / "textures" / "new.png")
        os.replace(tmp_path / "textures" / "new.png", tex)

    editor = threading.Thread(target=edit)
    editor.start()
    timer = threading.Timer(WAIT, stop.set)      # a bound, should the change go unseen
    timer.start()
    lines = []

    class Sink:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass
    try:
        w = watch(tmp_path / "barn.toml", out, size=(64, 48), stop_event=stop, max_renders=2,
                  poll=0.2, notify=notify, out=Sink(), err=Sink())
    finally:
        timer.cancel()
        editor.join()
    assert not stop.is_set(), "the texture change was not picked up:\n" + "".join(lines)
    assert (w.renders, w.good, w.last_ok) == (2, 2, True), "".join(lines)
    assert not np.array_equal(png(out), first["img"])
    assert ("polling every" in "".join(lines)) is not notify


def test_dependencies_include_obj_and_mtl(tmp_path):
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n")
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 0.8 0.1 0.1\n")
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(colour="[0.8, 0.1, 0.1]").replace('mesh = "sphere"', 'mesh = "m.obj"'))
    try:
        loaded = glpipe.load_scene(scene)
    except glpipe.SceneError as e:
        pytest.skip(f"this scene loader reads no .obj meshes: {e}")
    assert scene_dependencies(scene, loaded) == {scene.absolute(), tmp_path / "m.obj", tmp_path / "m.mtl"}


# --------------------------------------------- issue 12, item 11: what a watch depends on
def _sink(lines):
    class Sink:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass
    return Sink()


def test_broken_scene_watches_only_what_its_load_read(tmp_path):
    """A scene that fails to load depends on the files it looked for (here the scene and
    a texture it names that is missing), not on every file beside it."""
    from glpipe.tools.watch import Watcher
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(colour="[0.8, 0.1, 0.1]")
                     + 'textures = [{ source = "later.png" }]\n', encoding="utf-8")
    (tmp_path / "notes.txt").write_text("a bystander")
    (tmp_path / "other.toml").write_text("")
    lines: list[str] = []
    w = Watcher(scene, tmp_path / "o.png", backend="reference", out=_sink(lines), err=_sink(lines))
    assert w.render() is False, "".join(lines)
    assert set(w.files()) == {scene.absolute(), (tmp_path / "later.png").absolute()}
    # the texture it waits for appears: that is a change, and the scene then loads
    before = w.stamps()
    Image.fromarray(np.full((4, 4, 3), 200, np.uint8)).save(tmp_path / "later.png")
    assert w.stamps() != before
    assert w.render() is True, "".join(lines)


def test_own_outputs_are_never_dependencies(tmp_path):
    """The output image and a log the reports are written into (by inode: a hard link to
    it too) never count as changes. (A scene reading its own output back as a texture is
    refused before anything is written: output over input.)"""
    from glpipe.tools.watch import Watcher
    out = tmp_path / "o.png"
    Image.fromarray(np.full((4, 4, 3), 90, np.uint8)).save(out)
    Image.fromarray(np.full((4, 4, 3), 90, np.uint8)).save(tmp_path / "t.png")
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(colour="[0.8, 0.1, 0.1]")
                     + 'textures = [{ source = "t.png" }]\n', encoding="utf-8")
    log = tmp_path / "watch.log"
    with open(log, "w") as f:
        w = Watcher(scene, out, backend="reference", out=f, err=f)
        assert w.render() is True, log.read_text()
        assert set(w.files()) == {scene.absolute(), (tmp_path / "t.png").absolute()}
        os.link(log, tmp_path / "same.log")
        assert w.is_own(log) and w.is_own(tmp_path / "same.log") and w.is_own(out)
        assert not w.is_own(scene)


def test_watch_does_not_rerender_on_its_own_log(tmp_path):
    """The issue's loop: `glpipe watch s.toml -o w.png > watch.log` with s.toml broken
    reported the same error again and again (128 times in 8 s), each report a change to
    the folder it watched. One report, then nothing until a real change."""
    scene = tmp_path / "s.toml"
    scene.write_text("[camera\n", encoding="utf-8")
    log = tmp_path / "watch.log"
    env = {k: v for k, v in os.environ.items() if k != "GLPIPE_SHADERS"}
    env["PYTHONUNBUFFERED"] = "1"
    with open(log, "w") as f:
        p = subprocess.Popen([sys.executable, "-m", "glpipe", "watch", "s.toml", "-o", "w.png"],
                             cwd=tmp_path, env=env, stdout=f, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + WAIT
        while "watching" not in log.read_text() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "watching" in log.read_text(), log.read_text()
        # long enough for several loops (the watcher debounces for 0.2 s) had it looped
        time.sleep(2.0)
        reports = re.findall(r"^\[\d+\] error:", log.read_text(), re.M)
        assert len(reports) == 1, log.read_text()
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=WAIT)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_watch_rerenders_when_the_pose_file_changes(tmp_path):
    """`watch --world-to-camera FILE`: the pose file is watched with the scene and read again for
    each render, so an edited pose is the next image (each image the one `glpipe render` makes
    with that pose)."""
    import argparse
    from glpipe.tools.camera_options import CameraOptions
    shutil.copy(EX / "red_in_green.toml", tmp_path / "s.toml")
    pose = tmp_path / "pose.txt"

    def write_pose(z):
        # OpenCV axes: the camera at (0, 0, z) in the world, looking at the origin
        pose.write_text(f"1 0 0 0\n0 -1 0 0\n0 0 -1 {z}\n0 0 0 1\n")
    write_pose(4.0)
    camera = CameraOptions.from_args(argparse.Namespace(world_to_camera=str(pose), size=(48, 40)))
    out = tmp_path / "w.png"
    stop = threading.Event()
    first = {}

    def edit():
        deadline = time.monotonic() + WAIT
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        first["img"] = png(out)
        write_pose(6.0)

    editor = threading.Thread(target=edit)
    editor.start()
    timer = threading.Timer(WAIT, stop.set)      # a bound, should the change go unseen
    timer.start()
    lines = []

    class Sink:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass
    try:
        w = watch(tmp_path / "s.toml", out, size=(48, 40), backend="reference", stop_event=stop, max_renders=2,
                  poll=0.2, notify=False, out=Sink(), err=Sink(), camera=camera)
    finally:
        timer.cancel()
        editor.join()
    assert not stop.is_set(), "the pose file's change was not picked up:\n" + "".join(lines)
    assert (w.renders, w.good, w.last_ok) == (2, 2, True), "".join(lines)
    for z, img in ((4.0, first["img"]), (6.0, png(out))):
        write_pose(z)
        assert main(["render", str(tmp_path / "s.toml"), "-o", str(tmp_path / "r.png"), "--size", "48x40",
                     "--backend", "reference", "--world-to-camera", str(pose)]) == 0
        assert np.array_equal(img, png(tmp_path / "r.png")), z
    assert not np.array_equal(first["img"], png(out))
