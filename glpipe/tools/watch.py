"""``glpipe watch``: re-render a scene whenever it, its textures/meshes or a shader changes.

    glpipe watch scene.toml -o out.png [--size WxH] [--backend gl] [--shaders DIR]

Each render is GL, compared with the reference (one line of figures), written
atomically to the output PNG. A broken scene or shader prints its error and keeps the
last good image; a file that is missing or half-written (an editor saving by rename)
is retried on the next change. Ctrl-C stops it (exit status 0).

How changes are noticed: ``watchfiles`` (inotify and friends) wakes the loop on any
change in the folders of the files the scene depends on; the loop then compares each
dependency's stamp (inode, size, modification time, and for small files a checksum)
with the stamps at the last render, so events for unrelated files (the output PNG
itself) are ignored, and a change that happened while rendering or between two
watchers is not missed. The loop also wakes every ``poll`` seconds without an event,
so filesystems without change notification work too, only more slowly.

What counts as a dependency: every file the last load looked for (found or not,
recorded by ``glpipe.formats.inputs``), plus the shader files. A scene that failed to
load depends only on what that load read (a missing texture it names, the scene file),
never on its neighbours. watch's own outputs never count: the output image and its
temporary files, and a log it writes into (stdout or stderr redirected to a file in the
watched folder, recognised by inode), else each report would trigger the next.
"""
from __future__ import annotations

import os
import stat
import sys
import time
import zlib
from pathlib import Path

from glpipe.errors import GlpipeError
from glpipe.formats.inputs import open_input, read_bytes, recording

SHADER_SUFFIXES = (".glsl", ".vert", ".frag")
_HASH_LIMIT = 1 << 20        # checksum files up to 1 MiB (scene files, shaders)


# ---------------------------------------------------------------- what a scene reads
def _as_path(value) -> Path | None:
    if isinstance(value, (str, os.PathLike)) and str(value):
        return Path(value)
    return None


def scene_dependencies(scene_path, scene=None) -> set[Path]:
    """The files a loaded scene was made from: the scene file, image textures, and the
    mesh files of meshes that record where they came from."""
    deps = {Path(scene_path).absolute()}
    if scene is None:
        return deps
    base = Path(scene_path).absolute().parent
    for extra in ("files", "sources", "dependencies"):   # if the scene model ever lists them
        for v in getattr(scene, extra, None) or ():
            p = _as_path(v)
            if p is not None:
                deps.add(base / p)
    for obj in getattr(scene, "objects", ()):
        for tex in getattr(obj, "textures", ()):
            if getattr(tex, "image", None) is not None:
                p = _as_path(getattr(tex, "source", None))
                if p is not None:
                    deps.add(base / p)                     # absolute already: base is ignored
        mesh = getattr(obj, "mesh", None)
        for attr in ("source_path", "path", "source", "file", "mtl_path"):
            p = _as_path(getattr(mesh, attr, None))
            if p is not None and p.suffix:
                deps.add(base / p)
                if p.suffix.lower() == ".obj":
                    deps |= _mtllibs(base / p)
    return deps


def _mtllibs(obj_path: Path) -> set[Path]:
    """The material libraries an OBJ file names (``mtllib a.mtl b.mtl``)."""
    found = set()
    try:
        with open_input(obj_path, "OBJ file", "r", errors="replace") as f:   # never a FIFO
            for line in f:
                if line.startswith("mtllib"):
                    found.update(obj_path.parent / n.replace("\\", "/") for n in line.split()[1:])
    except (GlpipeError, OSError):
        pass
    return found


def shader_dependencies(shaders=None) -> tuple[set[Path], set[Path]]:
    """(files, folders) for the shaders in use: every shader file in the shader folder,
    plus any file a compiled program read elsewhere (an ``#include "../x.glsl"``)."""
    from glpipe.gl import shaders as S
    files: set[Path] = set()
    dirs: set[Path] = set()
    try:
        d = S.shader_dir(shaders)
    except GlpipeError:
        d = Path(shaders).absolute() if shaders else None
    if d is not None:
        dirs.add(d)
        try:
            files.update(p for p in d.iterdir() if p.suffix in SHADER_SUFFIXES)
        except OSError:
            pass
    files.update(S.loaded_files())     # what the compiled programs read, includes too
    return files, dirs


def _reads_shaders(backend, shaders) -> bool:
    """GL reads the shaders; the reference does when it runs their CPU model."""
    from glpipe.reference.render import uses_glsl
    return backend != "reference" or uses_glsl(shaders)


def run_inputs(scene_path, scene=None, shaders=None, backend: str = "gl") -> set[Path]:
    """Every file a render of the scene reads (the scene's files and, for GL, the shaders):
    what an output must not overwrite."""
    files = scene_dependencies(scene_path, scene)
    if _reads_shaders(backend, shaders):
        files |= shader_dependencies(shaders)[0]
    return files


def _stamp(p: Path, checksum: bool = True):
    try:
        st = p.stat()
    except (OSError, ValueError):
        return None
    crc = None
    # only a regular file is read: a dependency replaced by a FIFO must not block the loop
    if checksum and stat.S_ISREG(st.st_mode) and st.st_size <= _HASH_LIMIT:
        try:
            crc = zlib.crc32(read_bytes(p, "watched file"))
        except GlpipeError:
            return None
    return (st.st_ino, st.st_size, st.st_mtime_ns, st.st_mode, crc)


def _regular_ids(streams) -> set[tuple[int, int]]:
    """(device, inode) of each stream (or fd) that writes into a regular file: a log."""
    ids = set()
    for s in streams:
        try:
            fd = s if isinstance(s, int) else s.fileno()
            st = os.fstat(fd)
        except (AttributeError, OSError, ValueError):     # no fd (a StringIO, pytest's capture)
            continue
        if stat.S_ISREG(st.st_mode):
            ids.add((st.st_dev, st.st_ino))
    return ids


def where_differ(r, scene_path="SCENE") -> str:
    """Where a comparison breaks the policy, for watch's line: the box of those pixels, the
    largest difference and the probe command that shows what the CPU model computed there."""
    import numpy as np
    ys, xs = np.nonzero(r.mismatch)
    if not len(xs):
        return ""
    x, y = r.max_diff_at
    return (f"; {len(xs)} pixels differ in x {xs.min()}..{xs.max()}, y {ys.min()}..{ys.max()} (row 0 = top), "
            f"the most at x={x}, y={y}: `glpipe probe {scene_path} --pixel {x},{y}` shows what the model "
            "computed there")


# ------------------------------------------------------------------------- watcher
class Watcher:
    """The render loop's state: what the scene depends on and what was last rendered."""

    def __init__(self, scene_path, output, size=None, backend="gl", shaders=None, out=None, err=None,
                 camera=None):
        self.scene_path = Path(scene_path).absolute()
        # glpipe.tools.camera_options.CameraOptions: each render's scene camera changed by them,
        # their --world-to-camera file read again and watched
        self.camera = camera
        self.pose_file = (None if camera is None or camera.world_to_camera is None
                          else Path(camera.world_to_camera).absolute())
        self.output = Path(output).absolute()
        self.size = size
        self.backend = backend
        self.shaders = shaders
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.scene_deps: set[Path] = {self.scene_path}
        # the files our own reports go to (fd 1 and 2 too: `watch ... > watch.log 2>&1`)
        self.log_ids = _regular_ids((self.out, self.err, 1, 2))
        self.loaded = False          # the last attempt loaded the scene
        self.loaded_stamps: dict = {}  # stamps of the files the last load read
        self.renders = 0             # attempts
        self.good = 0                # attempts that wrote the image
        self.last_ok: bool | None = None

    # what to watch
    def files(self) -> dict[Path, bool]:
        """Every file to watch -> whether to checksum it: what the last load looked for
        (all it read when it failed) and the shaders, less watch's own outputs."""
        files = dict.fromkeys(self.scene_deps, True)
        if self.pose_file is not None:
            files[self.pose_file] = True
        if _reads_shaders(self.backend, self.shaders):
            files.update(dict.fromkeys(shader_dependencies(self.shaders)[0], True))
        return {p: check for p, check in files.items() if not self.is_own(p)}

    def is_own(self, p: Path) -> bool:
        """Whether ``p`` is something watch writes: the output image, its temporary files,
        or the log its reports are redirected to (by inode, whatever the name)."""
        p = Path(p).absolute()
        if p == self.output or (p.parent == self.output.parent
                                and p.name.startswith(f".{self.output.name}.")):
            return True
        if self.log_ids:
            try:
                st = p.stat()
            except (OSError, ValueError):
                return False
            return (st.st_dev, st.st_ino) in self.log_ids
        return False

    def folders(self) -> set[Path]:
        dirs = {p.parent for p in self.files()} | {self.scene_path.parent}
        if _reads_shaders(self.backend, self.shaders):
            dirs |= shader_dependencies(self.shaders)[1]
        return {d for d in dirs if d.is_dir()}

    def stamps(self) -> dict:
        return {p: _stamp(p, check) for p, check in sorted(self.files().items())}

    def render_and_restamp(self, before: dict) -> dict:
        """Render; return the stamps to compare the next wake-up with: ``before`` (taken
        before rendering, so a change made during the render is not lost) for the files
        still watched, fresh stamps for files the render added (a scene that now loads
        watches its textures instead of its whole folder)."""
        self.loaded_stamps = {}
        self.render()
        after = self.stamps()
        return {p: before.get(p, self.loaded_stamps.get(p, st)) for p, st in after.items()}

    def say(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def error(self, text: str) -> None:
        self.err.write(text + "\n")
        self.err.flush()

    # one render
    def render(self) -> bool:
        """Load, render, compare, write. Any error is printed; returns whether the
        image was written."""
        import glpipe
        from glpipe.formats.files import refuse_inputs, save_image
        from glpipe.formats.scenefile import load_scene_or_mesh
        from glpipe.testing.comparison import policy_for
        self.renders += 1
        n = self.renders
        t0 = time.perf_counter()
        with recording() as read:      # every file the load looks for, found or not
            try:
                scene = load_scene_or_mesh(self.scene_path, self.size)
            except Exception as e:     # GlpipeError, or a surprise: never end the watch
                scene, failure = None, e
        if scene is None:
            # what it read is all it can depend on: a change elsewhere cannot mend it
            self.loaded = False
            self.scene_deps = {self.scene_path} | read
            return self._failed(n, failure)
        self.loaded = True
        self.scene_deps = scene_dependencies(self.scene_path, scene) | read
        # stamp what was just read, before rendering: an edit made while this render runs
        # (or right after it writes the image) then shows up as a change
        self.loaded_stamps = self.stamps()
        try:
            if self.camera is not None:
                # the pose file as it is now (an edit is a change like the scene's)
                scene = self.camera.reread().apply(scene)
            w, h = self.size or (scene.width, scene.height)
            if self.backend == "reference":
                frame = glpipe.render(scene, w, h, backend="reference", shaders=self.shaders)
                figures = ""
            else:
                self._clear_gl_error()
                frame = glpipe.render(scene, w, h, backend=self.backend, shaders=self.shaders)
                ref = glpipe.render(scene, w, h, backend="reference", shaders=self.shaders)
                # exact mode on every driver (the figures are its figures; conformance mode would
                # need no reference frame), known driver defects reported as such
                r = glpipe.compare(frame, ref, mode="exact", scene=scene, shaders=self.shaders,
                                   **policy_for(scene))
                figures = (f" {'AGREE' if r else 'DIFFER'} exact {100 * r.exact_fraction:.3f}%  "
                           f"max diff {r.max_color_diff}/255  coverage {r.coverage_a} vs {r.coverage_b}")
                if r.defects:
                    figures += f"  ({r.defects} pixels a known driver defect, not counted)"
                from glpipe.reference.render import uses_glsl
                if uses_glsl(self.shaders):
                    figures += "  (reference: the CPU model of the shaders in use)"
                figures += where_differ(r, self.scene_path)
            # the scene may have come to name the output as a texture since the start
            refuse_inputs([self.output], run_inputs(self.scene_path, scene, self.shaders, self.backend)
                          | ({self.pose_file} if self.pose_file is not None else set()))
            save_image(self.output, frame.color[..., :3])
        except Exception as e:
            return self._failed(n, e)
        self.good += 1
        self.last_ok = True
        self.say(f"[{n}] {self.output.name}: {frame.width}x{frame.height} {frame.backend}{figures} "
                 f"({time.perf_counter() - t0:.2f} s)")
        return True

    def _clear_gl_error(self) -> None:
        # a failed compile can leave a GL error behind, which the renderer would then
        # refuse to start over; this process owns the context, so clear it
        from glpipe.gl.context import clear_error
        clear_error(None if self.backend == "gl" else self.backend)

    def _failed(self, n: int, e: BaseException) -> bool:
        self.last_ok = False
        kind = "" if isinstance(e, GlpipeError) else f"{type(e).__name__}: "
        keep = (f"; keeping the last good image {self.output.name}" if self.good
                else "; no image written yet")
        self.error(f"[{n}] error: {kind}{e}")
        self.error(f"[{n}] waiting for the next change{keep}")
        return False


def watch(scene_path, output, size=None, backend: str = "gl", shaders=None, *,
          stop_event=None, max_renders: int | None = None, poll: float = 0.5,
          notify: bool = True, out=None, err=None, camera=None) -> Watcher:
    """Render ``scene_path`` to ``output`` now and after every change, until
    ``stop_event`` (anything with ``is_set()``) is set, ``max_renders`` attempts were
    made, or Ctrl-C (KeyboardInterrupt propagates to the caller). ``notify=False``
    polls every ``poll`` seconds instead of using watchfiles' change notification
    (also what happens when watchfiles is not installed). ``camera``: the command line's
    ``glpipe.tools.camera_options.CameraOptions`` (render's), applied to every render, its
    --world-to-camera file watched with the scene. Returns the Watcher (``renders``, ``good``,
    ``last_ok``)."""
    watchfiles = None
    if notify:
        try:
            import watchfiles
        except ImportError:     # stamps alone, polled
            pass
    if shaders is not None:
        from glpipe.gl.shaders import shader_dir
        shaders = str(shader_dir(shaders))     # a missing folder is an error up front
    from glpipe.formats.files import check_output, image_format, refuse_inputs
    pose = [] if camera is None or camera.world_to_camera is None else [camera.world_to_camera]
    refuse_inputs([check_output(output)], [scene_path, *pose])   # a folder or the scene: refused now
    image_format(output)                                  # so is an unknown extension
    w = Watcher(scene_path, output, size, backend, shaders, out, err, camera=camera)

    def stopped() -> bool:
        return bool((stop_event is not None and stop_event.is_set())
                    or (max_renders is not None and w.renders >= max_renders))

    last = w.render_and_restamp(w.stamps())
    if not stopped():
        how = ("" if watchfiles is not None else
               f", polling every {poll:g} s" + ("" if not notify else
                                                " (pip install 'glpipe[watch]' to react at once)"))
        w.say(f"watching {len(w.files())} files{how}; Ctrl-C stops")
    while not stopped():
        folders = w.folders()
        if watchfiles is None or not folders:
            wakeups = _sleeps(poll, stop_event)
        else:
            # any event in these folders (or a poll timeout) wakes us; stamps decide
            wakeups = watchfiles.watch(*sorted(folders), stop_event=stop_event, recursive=False,
                                       debounce=200, step=30, rust_timeout=int(poll * 1000),
                                       yield_on_timeout=True, raise_interrupt=True)
        restart = False
        try:
            for _changes in wakeups:
                if stopped():
                    break
                now = w.stamps()
                if now != last:
                    last = w.render_and_restamp(now)
                if w.folders() != folders:
                    restart = True      # new folders to watch: a new watcher
                    break
        finally:
            wakeups.close()
        if not restart:
            break                       # stopped, or the watcher ended on stop_event
    return w


def _sleeps(poll: float, stop_event):
    while True:
        if stop_event is not None and stop_event.wait(poll):
            return
        if stop_event is None:
            time.sleep(poll)
        yield set()


def cmd_watch(args) -> int:
    from glpipe.tools.camera_options import CameraOptions
    # conflicting options and a bad matrix file: usage errors now; what depends on the scene
    # (--fov on an orthographic camera) is a render's error, reported as the scene's are
    camera = CameraOptions.from_args(args)
    try:
        w = watch(args.scene, args.output, size=args.size, backend=args.backend, shaders=args.shaders,
                  max_renders=1 if args.once else None, camera=camera)
    except KeyboardInterrupt:
        print("\nglpipe watch: stopped", file=sys.stderr)
        return 0
    if args.once:
        return 0 if w.last_ok else 1
    return 0


def add_parser(sub, size_type, shaders_opt, parents=(), output_file=str) -> None:
    p = sub.add_parser("watch", parents=list(parents),
                       help="re-render a scene whenever it, its textures or a shader "
                       "changes (compared with the reference each time)",
                       description="Re-render a scene whenever it, its meshes, its textures or a "
                                   "shader changes, and compare it with the reference each time.")
    p.add_argument("scene", help="a TOML scene file, or a mesh file (as render takes it: .obj, .ply, "
                   ".stl, .off, .glb, .gltf), re-rendered when it or its materials and textures change")
    p.add_argument("-o", "--output", required=True, type=output_file, metavar="PNG",
                   help="the PNG to write after each render")
    p.add_argument("--size", type=size_type, metavar="WxH",
                   help="image size in pixels, width x height (default: the scene's)")
    p.add_argument("--backend", default="gl", choices=["gl", "egl", "osmesa", "reference"],
                   help="gl (EGL, or $GLPIPE_BACKEND), egl or osmesa: the GL library; "
                        "reference: the NumPy renderer")
    p.add_argument("--once", action="store_true", help="render once and exit (1 if it failed)")
    shaders_opt(p)
    from glpipe.tools import camera_options
    camera_options.add_options(p, "Applied to every render; the --world-to-camera file is watched "
                                  "with the scene and read again when it changes")
    p.set_defaults(func=cmd_watch)
