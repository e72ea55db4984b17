"""EGL devices, the fallback chain, and `glpipe doctor` (libraries and vendor files hidden in
child processes)."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import glpipe
from glpipe.errors import BackendError

ROOT = Path(__file__).resolve().parent.parent
MISSING_VENDOR = "/nonexistent/glpipe-test/50_mesa.json"


def _env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("GLPIPE_BACKEND", "GLPIPE_EGL_DEVICE", "__EGL_VENDOR_LIBRARY_FILENAMES",
                        "__EGL_VENDOR_LIBRARY_DIRS")}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


def _run(args, **extra):
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=_env(**extra), capture_output=True,
                          text=True, timeout=180)


def _doctor(**extra):
    return _run(["-m", "glpipe", "doctor"], **extra)


@pytest.fixture
def hidden_osmesa(tmp_path):
    """A directory for LD_LIBRARY_PATH whose libOSMesa.so.8 is not a library: dlopen finds
    it before the system's and fails, as if OSMesa were not installed."""
    (tmp_path / "libOSMesa.so.8").write_bytes(b"")
    return str(tmp_path)


# ------------------------------------------------------------------ devices
def test_egl_devices_are_listed_and_selected_by_index(gl_context):
    from glpipe.gl.context import egl_devices
    devices = egl_devices()
    assert devices and [d.index for d in devices] == list(range(len(devices)))
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    frame = glpipe.render(scene, 32, 24, device=0)
    assert frame.backend == "egl"
    n = len(devices)
    with pytest.raises(BackendError, match=rf"EGL device {n} does not exist: found {n} \(device 0: "):
        glpipe.render(scene, 32, 24, device=n)
    with pytest.raises(BackendError, match="backend 'osmesa' uses none"):
        glpipe.render(scene, 32, 24, backend="osmesa", device=0)
    with pytest.raises(BackendError, match="an EGL device is a number"):
        glpipe.render(scene, 32, 24, device=-1)


def test_glpipe_egl_device_variable_selects_and_is_checked(gl_context, monkeypatch):
    from glpipe.gl.context import egl_devices
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    monkeypatch.setenv("GLPIPE_EGL_DEVICE", str(len(egl_devices())))
    with pytest.raises(BackendError, match="does not exist: found"):
        glpipe.render(scene, 32, 24)
    monkeypatch.setenv("GLPIPE_EGL_DEVICE", "gpu1")
    with pytest.raises(BackendError, match=r"GLPIPE_EGL_DEVICE='gpu1' is not a device index"):
        glpipe.render(scene, 32, 24)
    monkeypatch.setenv("GLPIPE_EGL_DEVICE", "0")
    assert glpipe.render(scene, 32, 24).backend == "egl"


# ------------------------------------------------------------------ the fallback chain
RENDER = ("import glpipe, sys\n"
          "s = glpipe.load_scene('examples/red_in_green.toml')\n"
          "f = glpipe.render(s, 32, 24, backend=sys.argv[1])\n"
          "print('backend', f.backend, int(f.color.sum()))\n")


def test_without_an_egl_vendor_the_chain_takes_osmesa_and_says_so():
    res = _run(["-c", RENDER, "gl"], __EGL_VENDOR_LIBRARY_FILENAMES=MISSING_VENDOR)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("backend osmesa ")
    notice = res.stderr.strip()
    assert notice.startswith("glpipe: notice: rendering with osmesa") and "\n" not in notice
    assert "egl failed" in notice and "egl-surfaceless failed" in notice
    same = _run(["-c", RENDER, "gl"])        # the same image as EGL makes, without a notice
    assert same.stdout.split()[-1] == res.stdout.split()[-1] and same.stderr == ""
    info = _run(["-m", "glpipe", "info"], __EGL_VENDOR_LIBRARY_FILENAMES=MISSING_VENDOR)
    assert "backend:  osmesa" in info.stdout and "fallback: egl failed" in info.stdout


def test_a_named_backend_never_falls_back():
    for named in (["egl"], ["gl"]):
        extra = {"GLPIPE_BACKEND": "egl"} if named == ["gl"] else {}
        res = _run(["-c", RENDER, *named], __EGL_VENDOR_LIBRARY_FILENAMES=MISSING_VENDOR, **extra)
        assert res.returncode != 0 and "backend osmesa" not in res.stdout
        assert "BackendError" in res.stderr and "GLPIPE_BACKEND=osmesa" in res.stderr


def test_the_chain_goes_from_the_device_platform_to_surfaceless(monkeypatch, capsys):
    from glpipe.gl import context
    monkeypatch.setattr(context, "_contexts", {})
    monkeypatch.setattr(context, "_chosen", [None])

    def no_device(device=None):
        raise BackendError("EGL: eglQueryDevicesEXT found no devices")
    monkeypatch.setattr(context, "_egl", no_device)
    gl = context.get_context()
    try:
        assert gl.backend == "egl-surfaceless" and gl.fallback == [
            ("egl", "EGL: eglQueryDevicesEXT found no devices")]
        assert "rendering with egl-surfaceless" in capsys.readouterr().err
        assert context.get_context() is gl            # chosen once per process
        scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
        from glpipe.gl.renderer import render
        assert render(scene, 32, 24, context=gl).backend == "egl-surfaceless"
    finally:
        gl.release()


def test_surfaceless_renders_the_egl_image(gl_context):
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    a = glpipe.render(scene, 64, 48, backend="egl-surfaceless")
    b = glpipe.render(scene, 64, 48, backend="egl")
    assert a.backend == "egl-surfaceless" and (a.color == b.color).all() and (a.depth == b.depth).all()


# ------------------------------------------------------------------ glpipe doctor
def test_doctor_passes_here_and_tries_every_path():
    res = _doctor()
    assert res.returncode == 0, res.stdout
    out = res.stdout
    assert "ok    libEGL loads" in out and "EGL vendor file" in out
    for path in ("egl device 0: OpenGL", "egl-surfaceless: OpenGL", "osmesa: OpenGL"):
        assert f"ok    {path}" in out, out
    assert "usable GL backends: egl device 0, egl-surfaceless, osmesa" in out
    assert "ok    glpipe.render(scene) renders with egl" in out and "the same image as the reference" in out
    assert "glpipe.render(scene) takes egl; all is well" in out and "FAIL" not in out


def test_doctor_with_the_vendor_file_hidden_names_the_fix_and_still_finds_osmesa():
    res = _doctor(__EGL_VENDOR_LIBRARY_FILENAMES=MISSING_VENDOR)
    assert res.returncode == 1, res.stdout          # the render works, and something is wrong
    assert f"FAIL  EGL vendor file {MISSING_VENDOR} (named by $__EGL_VENDOR_LIBRARY_FILENAMES) does not exist" \
        in res.stdout
    assert "fix: unset __EGL_VENDOR_LIBRARY_FILENAMES" in res.stdout
    assert "ok    osmesa: OpenGL" in res.stdout
    assert "glpipe.render(scene) takes osmesa, but 1 problem(s) above" in res.stdout


def test_doctor_names_a_vendor_library_that_does_not_load_and_an_empty_vendor_folder(tmp_path):
    broken = tmp_path / "10_broken.json"
    broken.write_text(json.dumps({"file_format_version": "1.0.0",
                                  "ICD": {"library_path": "libEGL_glpipe_missing.so.0"}}))
    res = _doctor(__EGL_VENDOR_LIBRARY_FILENAMES=str(broken))
    assert f"FAIL  EGL vendor file {broken} names libEGL_glpipe_missing.so.0, which does not load" in res.stdout
    assert f"fix: reinstall the driver that owns it (dpkg -S {broken}), or remove {broken}" in res.stdout
    empty = tmp_path / "vendors"
    empty.mkdir()
    res = _doctor(__EGL_VENDOR_LIBRARY_DIRS=str(empty))
    assert "FAIL  no EGL vendor files in $__EGL_VENDOR_LIBRARY_DIRS" in res.stdout
    assert "fix: sudo apt-get install -y libegl-mesa0" in res.stdout


def test_doctor_with_no_backend_at_all_exits_1_with_each_fix(hidden_osmesa):
    res = _doctor(__EGL_VENDOR_LIBRARY_FILENAMES=MISSING_VENDOR, LD_LIBRARY_PATH=hidden_osmesa)
    assert res.returncode == 1, res.stdout
    assert "FAIL  libOSMesa does not load" in res.stdout
    assert (f"fix: remove {hidden_osmesa} from LD_LIBRARY_PATH (its libOSMesa.so.8 hides the system's), "
            "or sudo apt-get install --reinstall -y libosmesa6") in res.stdout
    assert "no usable GL backend" in res.stdout


def test_doctor_render_node_without_access_says_which_group_to_join(monkeypatch):
    from glpipe.tools import doctor
    monkeypatch.setattr(doctor.os.path, "isdir", lambda p: p == "/dev/dri")
    monkeypatch.setattr(doctor.glob, "glob", lambda pattern: ["/dev/dri/renderD128"])
    st = os.stat_result((0o20660, 0, 0, 1, 0, 4242, 0, 0, 0, 0))
    monkeypatch.setattr(doctor.os, "stat", lambda p: st)
    monkeypatch.setattr(doctor.os, "access", lambda p, mode: False)
    monkeypatch.setattr(doctor.grp, "getgrgid", lambda gid: type("G", (), {"gr_name": "render"})())
    monkeypatch.setenv("USER", "alice")
    out = io.StringIO()
    r = doctor.Report(out)
    doctor.check_dri(r)
    assert r.problems == 1
    assert "FAIL  /dev/dri/renderD128 is not readable and writable by this user (group render" in out.getvalue()
    assert "fix: sudo usermod -aG render alice, then log in again" in out.getvalue()


def test_doctor_refuses_a_gl_version_below_3_3(monkeypatch):
    from glpipe.tools import doctor
    monkeypatch.setattr(doctor, "probe", lambda backend, device=None: {
        "renderer": "softpipe", "version": "3.1 Mesa 22.3.6"})
    out = io.StringIO()
    r = doctor.Report(out)
    assert doctor.check_contexts(r, egl_ok=False, osmesa_ok=True) == []
    assert "FAIL  osmesa: OpenGL 3.1 Mesa 22.3.6 (softpipe), glpipe needs 3.3 core" in out.getvalue()
    assert doctor.gl_version("4.5 (Core Profile) Mesa 22.3.6") == (4, 5)


def test_doctor_has_help():
    from glpipe.tools.cli import build_parser
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["doctor", "--help"])
    assert e.value.code == 0


# ------------------------------------------------- doctor tells the truth (issue 22.12)
@pytest.mark.parametrize("env, says, fix", [
    ({"GLPIPE_BACKEND": "nonsense"}, "FAIL  GLPIPE_BACKEND='nonsense' is no backend",
     "or unset GLPIPE_BACKEND"),
    ({"GLPIPE_EGL_DEVICE": "99"}, "FAIL  GLPIPE_EGL_DEVICE=99 names no EGL device: EGL lists 1 (device 0: ",
     "fix: export GLPIPE_EGL_DEVICE=0 (0 to 0), or unset GLPIPE_EGL_DEVICE"),
    ({"GLPIPE_EGL_DEVICE": "-1"}, "FAIL  GLPIPE_EGL_DEVICE='-1' is not a device index",
     "or unset GLPIPE_EGL_DEVICE"),
    ({"GLPIPE_EGL_DEVICE": "0", "GLPIPE_BACKEND": "osmesa"},
     "FAIL  GLPIPE_EGL_DEVICE=0 selects an EGL device, and GLPIPE_BACKEND=osmesa uses none",
     "fix: unset GLPIPE_EGL_DEVICE (to render with osmesa), or export GLPIPE_BACKEND=egl"),
    ({"GLPIPE_SHADERS": "/nonexistent/glpipe-shaders"},
     "FAIL  GLPIPE_SHADERS='/nonexistent/glpipe-shaders' is not a folder (it does not exist)",
     "fix: glpipe shaders export /nonexistent/glpipe-shaders"),
])
def test_doctor_names_a_variable_that_makes_every_render_fail(env, says, fix):
    """Each of these made every render fail while the doctor exited 0 saying which backend
    glpipe.render takes: now the variable is named with its fix, the doctor's own render
    fails with it, and the exit status is 1."""
    res = _doctor(**env)
    assert res.returncode == 1, res.stdout
    assert says in res.stdout and fix in res.stdout, res.stdout
    assert "FAIL  glpipe.render(scene) fails here: BackendError" in res.stdout \
        or "FAIL  glpipe.render(scene) fails here: ShaderError" in res.stdout, res.stdout
    var = next(iter(env)) if len(env) == 1 else "GLPIPE_EGL_DEVICE"
    assert f"fix: caused by {var}=" in res.stdout, res.stdout       # the render's failure, traced to it
    assert "all is well" not in res.stdout and "takes egl" not in res.stdout


def _libz() -> str:
    import ctypes
    from glpipe.tools.doctor import loaded_file
    path = loaded_file(ctypes.CDLL("libz.so.1"))
    assert path and os.path.isfile(path)
    return path


@pytest.mark.parametrize("name, label, symbol, package", [
    ("libOSMesa.so.8", "libOSMesa", "OSMesaCreateContextAttribs", "libosmesa6"),
    ("libEGL.so.1", "libEGL", "eglGetProcAddress", "libegl1"),
])
def test_doctor_refuses_another_library_under_the_name(tmp_path, name, label, symbol, package):
    """zlib copied in as libOSMesa.so.8 (or libEGL.so.1) on LD_LIBRARY_PATH loads: the doctor said
    "ok libOSMesa loads" and then blamed the package. It now says which file loaded, that it is
    not the library (a function glpipe calls is missing), and that LD_LIBRARY_PATH is the cause."""
    import shutil
    shutil.copyfile(_libz(), tmp_path / name)
    res = _doctor(LD_LIBRARY_PATH=str(tmp_path))
    out = res.stdout
    assert res.returncode == 1, out
    assert f"ok    {label} loads" not in out
    assert f"FAIL  {name} loads as {tmp_path / name}, which is not {label}: it has no {symbol}" in out, out
    assert (f"fix: remove {tmp_path} from LD_LIBRARY_PATH (its {name} is another library and hides the "
            "system's)") in out
    assert f"apt-get install -y {package}" not in out
    if label == "libOSMesa":        # EGL is untouched: glpipe still renders, with a problem on the way
        assert "glpipe.render(scene) takes egl, but 1 problem(s) above" in out
    else:
        assert "EGL contexts not tried: libEGL or its vendor library is not usable" in out


def test_doctor_refuses_a_vendor_library_that_is_not_one(tmp_path):
    """An EGL vendor file naming a library that loads and has no __egl_Main (glvnd's entry
    point) is no EGL vendor."""
    vendor = tmp_path / "10_z.json"
    vendor.write_text(json.dumps({"file_format_version": "1.0.0", "ICD": {"library_path": _libz()}}))
    res = _doctor(__EGL_VENDOR_LIBRARY_FILENAMES=str(vendor))
    assert res.returncode == 1, res.stdout
    assert f"FAIL  EGL vendor file {vendor} names {_libz()}, which loads as {_libz()} and is no EGL vendor " \
           "library (it has no __egl_Main" in res.stdout, res.stdout
