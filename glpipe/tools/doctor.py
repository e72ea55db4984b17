"""``glpipe doctor``: why a headless GL context can or cannot be made here, and the fix.

It checks, in the order a context needs them: libEGL (glvnd's dispatcher) and the EGL vendor
files glvnd reads (each names a vendor library, which must load), the EGL devices and their
/dev/dri render nodes (present, readable and writable by this user), libOSMesa, and then makes
a context on every path (each EGL device, EGL surfaceless, OSMesa), each in a child process so
that a driver that crashes or hangs cannot take the doctor with it, and reads its GL version
(glpipe needs 3.3 core). Every problem comes with the exact fix: the Debian package to install,
the group to join, the variable to set. Exit 0 when at least one GL backend works.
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


class Report:
    """The doctor's lines: ok / warn / FAIL, each problem with its fix."""

    def __init__(self, out=None):
        self.out = out or sys.stdout
        self.problems = 0

    def ok(self, text):
        print(f"ok    {text}", file=self.out)

    def info(self, text):
        print(f"      {text}", file=self.out)

    def warn(self, text, fix=None):
        print(f"warn  {text}", file=self.out)
        if fix:
            print(f"      fix: {fix}", file=self.out)

    def fail(self, text, fix):
        self.problems += 1
        print(f"FAIL  {text}", file=self.out)
        print(f"      fix: {fix}", file=self.out)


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
    why = _loads(path)
    if why:
        r.fail(f"libEGL does not load ({why})", _install(why, "libegl1"))
        return False
    r.ok(f"libEGL loads ({path})")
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
        if why:
            mesa = "mesa" in os.path.basename(f).lower() or "mesa" in lib.lower()
            r.fail(f"EGL vendor file {f} names {lib}, which does not load ({why})",
                   "sudo apt-get install --reinstall -y libegl-mesa0" if mesa
                   else f"reinstall the driver that owns it (dpkg -S {f}), or remove {f}")
            continue
        usable += 1
        r.ok(f"EGL vendor file {f} -> {lib} (loads)")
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
    why = _loads(path)
    if why:
        r.fail(f"libOSMesa does not load ({why})", _install(why, "libosmesa6"))
        return False
    r.ok(f"libOSMesa loads ({path})")
    return True


def probe(backend: str, device: int | None = None) -> dict:
    """Make a context on one path in a child process; its renderer and GL version, or why not."""
    code = ("import json, sys\n"
            "from glpipe.gl import context as C\n"
            "try:\n"
            f"    g = C.create_context({backend!r}, device={device!r})\n"
            "    print(json.dumps({'renderer': g.renderer, 'version': g.version}))\n"
            "except Exception as e:\n"
            "    print(json.dumps({'error': str(e).splitlines()[0]}))\n")
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                           timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"error": f"making the context hung for {PROBE_TIMEOUT_S} s"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        tail = (p.stderr.strip().splitlines() or [f"exit status {p.returncode}"])[-1]
        return {"error": f"the process died ({tail})"}
    return json.loads(lines[-1])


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
        if egl_ok and not devices:
            r.fail("EGL lists no devices (EGL_EXT_device_enumeration found none)",
                   "sudo apt-get install -y libegl-mesa0 libgl1-mesa-dri (Mesa's software device)")
        for d in devices:
            r.info(f"EGL {d.describe()}")
            paths.append((f"egl device {d.index}", "egl", d.index, f"GLPIPE_EGL_DEVICE={d.index}"))
        paths.append(("egl-surfaceless", "egl-surfaceless", None, "GLPIPE_BACKEND=egl-surfaceless"))
    else:
        r.info("EGL contexts not tried: no EGL vendor library loads (see above)")
    if osmesa_ok:
        paths.append(("osmesa", "osmesa", None, "GLPIPE_BACKEND=osmesa"))
    else:
        r.info("OSMesa context not tried: libOSMesa does not load (see above)")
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
        r.ok(f"{label}: OpenGL {res['version']}, {res['renderer']} (select it: {select})")
        working.append(label)
    return working


def run(out=None) -> int:
    r = Report(out)
    egl_ok = check_egl(r)
    check_dri(r)
    osmesa_ok = check_osmesa(r)
    working = check_contexts(r, egl_ok, osmesa_ok)
    if working:
        # the fallback chain's order (glpipe.gl.context.FALLBACK_CHAIN): device 0 first
        chain = [p for p in ("egl device 0", "egl-surfaceless", "osmesa") if p in working]
        taken = f"takes {chain[0]}" if chain else "needs device= or GLPIPE_EGL_DEVICE"
        print(f"usable GL backends: {', '.join(working)}; glpipe.render(backend='gl') {taken}"
              + (f"; {r.problems} problem(s) above" if r.problems else ""), file=r.out)
        return 0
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
                                   "print the exact fix for each problem. Exit 0 when a GL backend works.")
    d.set_defaults(func=cmd_doctor)
    return d
