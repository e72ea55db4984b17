"""Faults: a GL backend that cannot start says what to do; an interrupted gallery run
leaves every earlier file intact."""
from __future__ import annotations

import pytest

import glpipe
from conftest import ROOT
from glpipe.tools import cli
from glpipe.errors import BackendError


def test_backend_that_cannot_start_gives_one_message_with_the_fix(monkeypatch):
    from glpipe.gl import context
    monkeypatch.setattr(context, "_contexts", {})

    def broken(*a, **k):
        raise RuntimeError("eglInitialize failed")
    monkeypatch.setattr(context.moderngl, "create_context", broken)
    monkeypatch.setattr(context.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(BackendError) as e:
        context.get_context("egl")
    msg = str(e.value)
    assert "eglInitialize failed" in msg
    assert "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6" in msg
    assert "libEGL" in msg and "GLPIPE_BACKEND=osmesa" in msg and "reference" in msg
    with pytest.raises(BackendError, match="unknown GL backend 'vulkan'"):
        context.get_context("vulkan")


def test_interrupted_gallery_keeps_the_previous_files(tmp_path, monkeypatch, gl_context):
    scenes = [str(ROOT / "examples" / n) for n in ("red_in_green.toml", "barn.toml")]
    out = tmp_path / "gallery"
    assert cli.main(["gallery", *scenes, "-o", str(out), "--size", "48x48", "--jobs", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    calls = {"n": 0}
    from PIL import Image

    original = Image.Image.save

    def dying_save(self, fp, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:                 # part-way through the second run
            if hasattr(fp, "write"):        # glpipe encodes in memory, then writes the file
                fp.write(b"\x89PNG half")
            else:
                with open(fp, "wb") as f:
                    f.write(b"\x89PNG half")
            raise KeyboardInterrupt
        return original(self, fp, *a, **k)
    monkeypatch.setattr(Image.Image, "save", dying_save)
    # Ctrl-C: exit status 130, one line (tests/test_messages.py)
    assert cli.main(["gallery", *scenes, "-o", str(out), "--size", "64x64", "--jobs", "1"]) == 130
    after = {p.name: p for p in out.iterdir()}
    assert not [n for n in after if n.endswith(".tmp")], "a temporary file was left behind"
    for name, data in before.items():
        current = after[name].read_bytes()
        # every file is either the old one or a complete new one, never a truncated one
        assert current == data or current.startswith(b"\x89PNG\r\n") and len(current) > 100, name


def test_osmesa_with_a_gallium_driver_it_lacks_is_an_error_not_a_segfault(tmp_path):
    """GALLIUM_DRIVER=zink (or a typo) made Mesa 22's OSMesa return a context with no screen,
    and the process died of SIGSEGV (exit 139, no message); with GLPIPE_BACKEND unset, egl
    failing under it fell back to osmesa and crashed the same way."""
    import os
    import subprocess
    import sys
    code = ("import glpipe; from glpipe.scene import primitives as p; "
            "glpipe.render(glpipe.Scene(objects=(glpipe.Object(p.sphere(8, 4)),)), 8, 8, backend='osmesa')")
    env = dict(os.environ, GALLIUM_DRIVER="nonexistent", PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "GALLIUM_DRIVER='nonexistent'" in r.stderr and "llvmpipe" in r.stderr, r.stderr[-2000:]


def test_no_backend_message_names_the_mesa_variables_that_are_set(monkeypatch):
    """A context that fails under LIBGL_DRIVERS_PATH, GALLIUM_DRIVER or an EGL vendor file
    variable is the variable's doing: "install Mesa's headless GL" alone sent the user to
    reinstall packages that are there."""
    from glpipe.gl import context
    monkeypatch.setenv("LIBGL_DRIVERS_PATH", "/nonexistent")
    monkeypatch.setenv("__EGL_VENDOR_LIBRARY_FILENAMES", "/nonexistent.json")
    msg = context.no_backend_message("egl", "eglInitialize failed (0x3001)")
    assert "LIBGL_DRIVERS_PATH='/nonexistent'" in msg, msg
    assert "__EGL_VENDOR_LIBRARY_FILENAMES='/nonexistent.json'" in msg and "unset" in msg, msg
    monkeypatch.delenv("LIBGL_DRIVERS_PATH")
    monkeypatch.delenv("__EGL_VENDOR_LIBRARY_FILENAMES")
    for var in context.MESA_ENV_VARS:
        monkeypatch.delenv(var, raising=False)
    assert "unset" not in context.no_backend_message("egl", "x")
