"""``glpipe doctor``: why a headless GL context can or cannot be made here, and the fix.

It checks, in the order a context needs them: libEGL (glvnd's dispatcher) and the EGL vendor
files glvnd reads (each names a vendor library, which must load), the EGL devices and their
/dev/dri render nodes (present, readable and writable by this user), libOSMesa, and then makes
a context on every path (each EGL device, EGL surfaceless, OSMesa), each in a child process so
that a driver that crashes or hangs cannot take the doctor with it, and reads its GL version
(glpipe needs 3.3 core) and EGL vendor. A library that loads is also checked for the functions
glpipe calls (a file copied in under the library's name loads and is not the library), and named
by the file the loader took. Then the variables glpipe reads ($GLPIPE_BACKEND, $GLPIPE_EGL_DEVICE,
$GLPIPE_SHADERS) are checked against what is installed, and a small scene is rendered as
``glpipe.render(scene)`` renders it here, with the user's environment, and compared with the
reference. Every problem comes with the exact fix: the Debian package to install, the group to
join, the variable to set. Exit 0 when nothing is wrong, 1 when something is (a render that
works through the fallback chain with a problem on the way is still a problem).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import glob
import grp
import json
import os
import stat
import subprocess
import sys

# glvnd's defaults (libglvnd src/EGL/libeglvendor.c: DEFAULT_EGL_VENDOR_CONFIG_DIRS, the
# sysconfdir and datadir egl_vendor.d folders), overridden by its two variables
VENDOR_DIRS = ("/etc/glvnd/egl_vendor.d", "/usr/share/glvnd/egl_vendor.d")
PROBE_TIMEOUT_S = 60

# what glpipe.gl.context calls in each library: a file that loads without them is another library
EGL_SYMBOLS = ("eglGetProcAddress", "eglQueryString", "eglInitialize", "eglChooseConfig", "eglBindAPI",
               "eglCreateContext", "eglMakeCurrent", "eglGetCurrentDisplay", "eglGetCurrentContext")
OSMESA_SYMBOLS = ("OSMesaCreateContextAttribs", "OSMesaCreateContextExt", "OSMesaMakeCurrent",
                  "OSMesaGetProcAddress", "OSMesaGetCurrentContext", "OSMesaDestroyContext")
# a glvnd EGL vendor library's one entry point (libglvnd include/glvnd/libeglabi.h)
VENDOR_SYMBOLS = ("__egl_Main",)
GL_BACKENDS = ("egl", "egl-surfaceless", "osmesa")
BACKEND_VALUES = ("gl", *GL_BACKENDS, "reference")


class Report:
    """The doctor's lines: ok / warn / FAIL, each problem with its fix."""

    def __init__(self, out=None):
        self.out = out or sys.stdout
        self.problems = 0
        self.egl_devices = None       # EGL's devices once listed (check_contexts)
        self.causes: list[str] = []   # the variables and files found wrong, for the render's line

    def ok(self, text):
        print(f"ok    {text}", file=self.out)

    def info(self, text):
        print(f"      {text}", file=self.out)

    def warn(self, text, fix=None):
        print(f"warn  {text}", file=self.out)
        if fix:
            print(f"      fix: {fix}", file=self.out)

    def fail(self, text, fix, cause=None):
        self.problems += 1
        if cause:
            self.causes.append(cause)
        print(f"FAIL  {text}", file=self.out)
        print(f"      fix: {fix}", file=self.out)


class _LinkMap(ctypes.Structure):
    # glibc's struct link_map, its public head (<link.h>)
    _fields_ = [("l_addr", ctypes.c_void_p), ("l_name", ctypes.c_char_p)]


def loaded_file(lib) -> str | None:
    """The file the dynamic loader took for ``lib`` (a ctypes.CDLL), by dlinfo(RTLD_DI_LINKMAP):
    the name asked for says nothing of which copy $LD_LIBRARY_PATH put first."""
    for libname in (None, "libdl.so.2"):
        try:
            dlinfo = ctypes.CDLL(libname).dlinfo
        except (OSError, AttributeError):
            continue
        dlinfo.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p]
        lm = ctypes.POINTER(_LinkMap)()
        if dlinfo(ctypes.c_void_p(lib._handle), 2, ctypes.byref(lm)) == 0 and lm and lm.contents.l_name:
            return os.path.realpath(lm.contents.l_name.decode(errors="replace"))
    return None


def check_library(r: Report, label: str, path: str, package: str, symbols) -> bool:
    """Whether the library ``path`` loads and is what its name says (has ``symbols``)."""
    try:
        lib = ctypes.CDLL(path)
    except OSError as e:
        why = str(e)
        r.fail(f"{label} does not load ({why})", _install(why, package))
        return False
    where = loaded_file(lib) or path
    missing = [name for name in symbols if not hasattr(lib, name)]
    if missing:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        r.fail(f"{path} loads as {where}, which is not {label}: it has no {shown}",
               _replace(where, path, package), cause=f"{where} (not {label})")
        return False
    r.ok(f"{label} loads ({where}, has {', '.join(symbols[:2])}, ...)")
    return True


def _replace(where: str, name: str, package: str) -> str:
    """The fix for a file that loads under a library's name and is another library."""
    for d in filter(None, os.environ.get("LD_LIBRARY_PATH", "").split(":")):
        if os.path.realpath(where).startswith(os.path.join(os.path.realpath(d), "")) or \
                os.path.exists(os.path.join(d, os.path.basename(name))):
            return (f"remove {d} from LD_LIBRARY_PATH (its {os.path.basename(name)} is another library "
                    f"and hides the system's), or replace that file")
    return (f"sudo apt-get install --reinstall -y {package} (dpkg -S {where} says which package put that "
            "file there)")


def _loads(path: str) -> str | None:
    """None if the library loads, else why not."""
    try:
        ctypes.CDLL(path)
        return None
    except OSError as e:
        return str(e)


def _install(why: str, package: str) -> str:
    """The fix for a library that does not load: install its package, unless a copy on
    $LD_LIBRARY_PATH shadows the system's."""
    for d in filter(None, os.environ.get("LD_LIBRARY_PATH", "").split(":")):
        if why.startswith(os.path.join(d, "")):
            return (f"remove {d} from LD_LIBRARY_PATH (its {why.split(':')[0][len(d) + 1:]} hides the "
                    f"system's), or sudo apt-get install --reinstall -y {package}")
    return f"sudo apt-get install -y {package}"


def vendor_files() -> tuple[list[str], str]:
    """The EGL vendor json files glvnd would read, and where that list came from."""
    names = os.environ.get("__EGL_VENDOR_LIBRARY_FILENAMES")
    if names:
        return [n for n in names.split(":") if n], "$__EGL_VENDOR_LIBRARY_FILENAMES"
    dirs = os.environ.get("__EGL_VENDOR_LIBRARY_DIRS")
    where = dirs.split(":") if dirs else list(VENDOR_DIRS)
    files = sorted(f for d in where for f in glob.glob(os.path.join(d, "*.json")))
    return files, ("$__EGL_VENDOR_LIBRARY_DIRS" if dirs else " and ".join(VENDOR_DIRS))


def check_egl(r: Report) -> bool:
    """libEGL and the vendor files; True if EGL can have a vendor."""
    path = ctypes.util.find_library("EGL") or "libEGL.so.1"
    if not check_library(r, "libEGL", path, "libegl1", EGL_SYMBOLS):
        return False
    files, source = vendor_files()
    usable = 0
    if not files:
        r.fail(f"no EGL vendor files in {source}: glvnd's libEGL has no driver to dispatch to",
               "sudo apt-get install -y libegl-mesa0 (Mesa's 50_mesa.json)"
               + (f", or unset {source[1:]}" if source.startswith("$") else ""))
    for f in files:
        try:
            with open(f, encoding="utf-8") as fh:
                lib = json.load(fh)["ICD"]["library_path"]
        except FileNotFoundError:
            r.fail(f"EGL vendor file {f} (named by {source}) does not exist",
                   f"unset {source[1:]}" if source.startswith("$") else "sudo apt-get install -y libegl-mesa0")
            continue
        except (OSError, ValueError, KeyError, TypeError) as e:
            r.fail(f"EGL vendor file {f} is unreadable or not a vendor file ({type(e).__name__}: {e})",
                   f"remove {f}, or reinstall the package that owns it (dpkg -S {f})")
            continue
        why = _loads(lib)
        mesa = "mesa" in os.path.basename(f).lower() or "mesa" in lib.lower()
        if why:
            r.fail(f"EGL vendor file {f} names {lib}, which does not load ({why})",
                   "sudo apt-get install --reinstall -y libegl-mesa0" if mesa
                   else f"reinstall the driver that owns it (dpkg -S {f}), or remove {f}")
            continue
        vendor = ctypes.CDLL(lib)
        where = loaded_file(vendor) or lib
        if not all(hasattr(vendor, name) for name in VENDOR_SYMBOLS):
            r.fail(f"EGL vendor file {f} names {lib}, which loads as {where} and is no EGL vendor "
                   f"library (it has no {VENDOR_SYMBOLS[0]}, glvnd's entry point)",
                   _replace(where, lib, "libegl-mesa0") if mesa
                   else f"reinstall the driver that owns it (dpkg -S {f}), or remove {f}")
            continue
        usable += 1
        r.ok(f"EGL vendor file {f} -> {lib} (loads: {where})")
    return usable > 0


def check_dri(r: Report) -> None:
    """/dev/dri: the GPU nodes EGL devices open; absent is fine for the software device."""
    if not os.path.isdir("/dev/dri"):
        r.warn("no /dev/dri: no GPU is visible, EGL uses Mesa's software device (llvmpipe, works)",
               "for a GPU in a container, pass it in: docker run --device /dev/dri (Intel/AMD) "
               "or --gpus all with the NVIDIA Container Toolkit")
        return
    nodes = sorted(glob.glob("/dev/dri/renderD*"))
    if not nodes:
        r.warn("/dev/dri has no render nodes (renderD*): EGL can only use the software device",
               "load the GPU's kernel driver, or pass /dev/dri/renderD* into the container")
    for node in nodes:
        st = os.stat(node)
        try:
            group = grp.getgrgid(st.st_gid).gr_name
        except KeyError:
            group = str(st.st_gid)
        if os.access(node, os.R_OK | os.W_OK):
            r.ok(f"{node} is readable and writable (group {group}, mode {stat.filemode(st.st_mode)})")
        else:
            user = os.environ.get("USER") or str(os.getuid())
            r.fail(f"{node} is not readable and writable by this user (group {group}, "
                   f"mode {stat.filemode(st.st_mode)}): EGL cannot use that GPU",
                   f"sudo usermod -aG {group} {user}, then log in again")


def check_osmesa(r: Report) -> bool:
    path = ctypes.util.find_library("OSMesa") or "libOSMesa.so.8"
    return check_library(r, "libOSMesa", path, "libosmesa6", OSMESA_SYMBOLS)


_PROBE = """\
import json, sys
from glpipe.gl import context as C
try:
    g = C.create_context({backend!r}, device={device!r})
    out = {{'renderer': g.renderer, 'version': g.version, 'vendor': g.ctx.info['GL_VENDOR']}}
    if {backend!r} != 'osmesa':
        g.make_current()
        egl = C.egl_library()
        dpy = egl.eglGetCurrentDisplay()
        out['egl_vendor'] = (egl.eglQueryString(dpy, 0x3053) or b'?').decode()   # EGL_VENDOR
        out['egl_version'] = (egl.eglQueryString(dpy, 0x3054) or b'?').decode()  # EGL_VERSION
        g.release_current()
    print(json.dumps(out))
except Exception as e:
    print(json.dumps({{'error': (str(e).splitlines() or [type(e).__name__])[0]}}))
"""

# glpipe.render as a user's program calls it: backend and device from the environment
_RENDER = """\
import json, os, sys, tempfile
try:
    import numpy as np
    import glpipe
    from glpipe.gl.context import get_context
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, 'doctor.toml')
        with open(p, 'w') as f:
            f.write('[camera]\\neye = [0.0, 1.0, 4.0]\\n[[lights]]\\nposition = [3.0, 4.0, 5.0]\\n'
                    '[[objects]]\\nmesh = \"sphere\"\\nmaterial = \"red_plastic\"\\n')
        scene = glpipe.load_scene(p)
    frame = glpipe.render(scene, 48, 32)
    ref = glpipe.render(scene, 48, 32, backend='reference')
    out = {'backend': frame.backend, 'renderer': frame.renderer,
           'differ': int((frame.color != ref.color).any(axis=-1).sum()),
           'lit': int((frame.color[..., :3] > 0).any(axis=-1).sum())}
    if frame.backend != 'reference':
        out['vendor'] = get_context().ctx.info['GL_VENDOR']
    print(json.dumps(out))
except Exception as e:
    print(json.dumps({'error': type(e).__name__ + ': ' + (str(e).splitlines() or [''])[0]}))
"""


def _child(code: str) -> dict:
    """Run ``code`` in a child process with this environment (a driver that crashes or hangs
    cannot take the doctor with it); the JSON line it printed, or why there is none."""
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                           timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"error": f"it hung for {PROBE_TIMEOUT_S} s"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        tail = (p.stderr.strip().splitlines() or [f"exit status {p.returncode}"])[-1]
        return {"error": f"the process died ({tail})"}
    return json.loads(lines[-1])


def probe(backend: str, device: int | None = None) -> dict:
    """Make a context on one path in a child process; its renderer, GL version and vendor
    (and for EGL, EGL's vendor and version), or why not."""
    return _child(_PROBE.format(backend=backend, device=device))


def gl_version(text: str) -> tuple[int, int]:
    """(major, minor) of a GL_VERSION string ("4.5 (Core Profile) Mesa 22.3.6")."""
    try:
        major, minor = text.split()[0].split(".")[:2]
        return int(major), int(minor)
    except (ValueError, IndexError):
        return (0, 0)


def check_contexts(r: Report, egl_ok: bool, osmesa_ok: bool) -> list[str]:
    """Make a context on every path; the names of those that work with GL >= 3.3."""
    paths = []
    if egl_ok:
        try:
            from glpipe.gl.context import egl_devices
            devices = egl_devices()
        except Exception as e:
            r.fail(f"EGL devices cannot be listed ({str(e).splitlines()[0]})",
                   "sudo apt-get install -y libegl1 libegl-mesa0")
            devices = []
        r.egl_devices = devices
        if egl_ok and not devices:
            r.fail("EGL lists no devices (EGL_EXT_device_enumeration found none)",
                   "sudo apt-get install -y libegl-mesa0 libgl1-mesa-dri (Mesa's software device)")
        for d in devices:
            r.info(f"EGL {d.describe()}")
            paths.append((f"egl device {d.index}", "egl", d.index, f"GLPIPE_EGL_DEVICE={d.index}"))
        paths.append(("egl-surfaceless", "egl-surfaceless", None, "GLPIPE_BACKEND=egl-surfaceless"))
    else:
        r.info("EGL contexts not tried: libEGL or its vendor library is not usable (see above)")
    if osmesa_ok:
        paths.append(("osmesa", "osmesa", None, "GLPIPE_BACKEND=osmesa"))
    else:
        r.info("OSMesa context not tried: libOSMesa is not usable (see above)")
    working = []
    for label, backend, device, select in paths:
        res = probe(backend, device)
        if "error" in res:
            r.fail(f"{label}: no GL context ({res['error']})",
                   "sudo apt-get install -y libgl1-mesa-dri (Mesa's drivers, llvmpipe included)"
                   if backend != "egl" or device == 0 else
                   f"check the driver of that GPU, or use another device ({select.split('=')[0]}=N)")
            continue
        v = gl_version(res["version"])
        if v < (3, 3):
            r.fail(f"{label}: OpenGL {res['version']} ({res['renderer']}), glpipe needs 3.3 core",
                   "sudo apt-get install -y libgl1-mesa-dri (Mesa's llvmpipe has 4.5), and do not set "
                   "MESA_GL_VERSION_OVERRIDE below 3.3")
            continue
        egl = f", EGL {res['egl_version']} by {res['egl_vendor']}" if "egl_vendor" in res else ""
        r.ok(f"{label}: OpenGL {res['version']}, {res['renderer']} by {res.get('vendor', '?')}{egl} "
             f"(select it: {select})")
        working.append(label)
    return working


def check_backend_variable(r: Report) -> str | None:
    """$GLPIPE_BACKEND: a backend glpipe knows; the one it names (None: the fallback chain)."""
    raw = os.environ.get("GLPIPE_BACKEND")
    if raw is None or not raw.strip():
        return None
    value = raw.strip().lower()
    if value not in BACKEND_VALUES:
        r.fail(f"GLPIPE_BACKEND={raw!r} is no backend: every glpipe.render() without backend=, and "
               "glpipe render, fails here (unknown GL backend)",
               f"export GLPIPE_BACKEND=egl (or one of {', '.join(BACKEND_VALUES[2:])}), or unset GLPIPE_BACKEND",
               cause=f"GLPIPE_BACKEND={raw!r}")
        return None
    if value == "reference":
        r.info("GLPIPE_BACKEND=reference: glpipe render, watch and batch use the NumPy reference; "
               "glpipe.render(backend='gl') still takes the fallback chain")
        return None
    if value != "gl":
        r.info(f"GLPIPE_BACKEND={value}: glpipe.render(backend='gl') uses {value} only (no fallback)")
        return value
    return None


def check_device_variable(r: Report, backend: str | None) -> None:
    """$GLPIPE_EGL_DEVICE: an index EGL lists, and a backend that takes one."""
    raw = os.environ.get("GLPIPE_EGL_DEVICE")
    if raw is None or not raw.strip():
        return
    text = raw.strip()
    try:
        index = int(text)
    except ValueError:
        index = None
    if index is None or index < 0:
        r.fail(f"GLPIPE_EGL_DEVICE={raw!r} is not a device index (0, 1, ...): every render with the "
               "gl backend fails here", "export GLPIPE_EGL_DEVICE=0 (EGL's devices are listed above), "
               "or unset GLPIPE_EGL_DEVICE", cause=f"GLPIPE_EGL_DEVICE={raw!r}")
        return
    if backend not in (None, "egl"):
        r.fail(f"GLPIPE_EGL_DEVICE={text} selects an EGL device, and GLPIPE_BACKEND={backend} uses none: "
               "every render with the gl backend fails here",
               f"unset GLPIPE_EGL_DEVICE (to render with {backend}), or export GLPIPE_BACKEND=egl",
               cause=f"GLPIPE_EGL_DEVICE={text} with GLPIPE_BACKEND={backend}")
        return
    devices = r.egl_devices
    if devices is None:
        r.fail(f"GLPIPE_EGL_DEVICE={text} selects an EGL device, and EGL does not work here (see above)",
               "fix EGL as said above, or unset GLPIPE_EGL_DEVICE", cause=f"GLPIPE_EGL_DEVICE={text}")
    elif index >= len(devices):
        listed = "; ".join(d.describe() for d in devices) or "none"
        r.fail(f"GLPIPE_EGL_DEVICE={text} names no EGL device: EGL lists {len(devices)} ({listed}); "
               "every render with the gl backend fails here",
               (f"export GLPIPE_EGL_DEVICE={len(devices) - 1 if devices else 0} (0 to {len(devices) - 1}), "
                "or unset GLPIPE_EGL_DEVICE") if devices else "unset GLPIPE_EGL_DEVICE",
               cause=f"GLPIPE_EGL_DEVICE={text}")
    else:
        r.info(f"GLPIPE_EGL_DEVICE={text}: glpipe.render(backend='gl') uses EGL device {index}")


def check_shaders_variable(r: Report) -> None:
    """$GLPIPE_SHADERS: a folder of shaders (``glpipe shaders export DIR``)."""
    raw = os.environ.get("GLPIPE_SHADERS")
    if not raw:
        return
    if not os.path.isdir(raw):
        r.fail(f"GLPIPE_SHADERS={raw!r} is not a folder ({'a file' if os.path.exists(raw) else 'it does not exist'}): "
               "every GL render fails here", f"glpipe shaders export {raw if not os.path.exists(raw) else 'DIR'} "
               "and point GLPIPE_SHADERS at that folder, or unset GLPIPE_SHADERS",
               cause=f"GLPIPE_SHADERS={raw!r}")
    else:
        r.info(f"GLPIPE_SHADERS={raw}: GL renders use the shaders in that folder")


def check_render(r: Report) -> dict:
    """Render a small scene as glpipe.render(scene) does here (this environment, backend
    and device from its variables) and compare it with the reference."""
    res = _child(_RENDER)
    if "error" in res:
        r.fail(f"glpipe.render(scene) fails here: {res['error']}",
               f"caused by {'; '.join(r.causes)}: see its fix above" if r.causes else
               "fix the problems above" if r.problems else
               "rerun with --debug, or render with backend='reference' (the NumPy renderer needs no GL)")
        return res
    if not res["lit"]:
        r.fail(f"glpipe.render(scene) with {res['backend']} ({res['renderer']}) draws nothing: a lit sphere "
               "came back black", "report it with `glpipe info` and this output")
        return res
    same = ("the same image as the reference" if res["differ"] == 0 else
            f"{res['differ']} pixels differ from the reference (the reference reproduces Mesa 22.3.6's "
            "llvmpipe; glpipe check compares other renderers in conformance mode)")
    r.ok(f"glpipe.render(scene) renders with {res['backend']}, {res['renderer']}"
         + (f" by {res['vendor']}" if "vendor" in res else "") + f": {same}")
    return res


def run(out=None) -> int:
    r = Report(out)
    backend = check_backend_variable(r)
    egl_ok = check_egl(r)
    check_dri(r)
    osmesa_ok = check_osmesa(r)
    working = check_contexts(r, egl_ok, osmesa_ok)
    check_device_variable(r, backend)
    check_shaders_variable(r)
    rendered = check_render(r)
    if working:
        print(f"usable GL backends: {', '.join(working)}", file=r.out)
    if "error" not in rendered and rendered.get("lit"):
        taken = f"glpipe.render(scene) takes {rendered['backend']}"
        if r.problems:
            print(f"{taken}, but {r.problems} problem(s) above", file=r.out)
            return 1
        print(f"{taken}; all is well", file=r.out)
        return 0
    if working:
        print(f"{r.problems} problem(s) above: glpipe.render(scene) fails here although a GL backend works",
              file=r.out)
    else:
        print("no usable GL backend: fix the problems above (backend='reference', the NumPy renderer, "
              "needs none)", file=r.out)
    return 1


def cmd_doctor(args) -> int:
    return run()


def add_parser(sub, parents=()):
    d = sub.add_parser("doctor", parents=list(parents),
                       help="check the headless GL set-up (EGL vendors, /dev/dri, OSMesa, GL version) "
                            "and print the fix for each problem",
                       description="Check libEGL and glvnd's EGL vendor files, the EGL devices and "
                                   "their /dev/dri render nodes, libOSMesa, and make a context on each "
                                   "path (EGL device, EGL surfaceless, OSMesa) with its GL version; "
                                   "check $GLPIPE_BACKEND, $GLPIPE_EGL_DEVICE and $GLPIPE_SHADERS, render a small scene "
                                   "as glpipe.render does here; print the exact fix for each problem. Exit 0 "
                                   "when nothing is wrong, 1 when something is.")
    d.set_defaults(func=cmd_doctor)
    return d
