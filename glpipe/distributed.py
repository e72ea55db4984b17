"""Rendering many jobs on a Dask distributed cluster, with a manifest to resume and verify by.

    from glpipe.distributed import Job, local_cluster, run_jobs
    jobs = [Job(scene="examples/barn.toml", output="barn", cameras=24, size=(128, 128))]
    with local_cluster(2) as client:
        report = run_jobs(jobs, "out/", client)

A job (``Job``) is one task on the cluster: a scene (a scene file, or a ``glpipe.Scene``,
which pickles), its cameras (the scene's own, a list of ``glpipe.Camera``, or N views on
an orbit around the scene camera's target), the image size, the backend, passes, samples,
shaders and an output prefix. View i of job ``output="a/b"`` is written to
``OUT/a/b.0000.png`` (``i`` with four digits), and each pass to ``OUT/a/b.0000.<pass>.npy``.

Workers keep their state between jobs: glpipe holds one GL context per process, and this
module keeps the scenes it loaded (``SceneCache``, per worker process, keyed by the scene
file and the stamps of every file it read), so the GL meshes, textures and programs a
scene uploaded serve every later job of that scene on the worker.

Every output file is written atomically (a temporary name in the same folder, then
``os.replace``), and the client appends one line per finished job to ``OUT/manifest.jsonl``:
the job id, the hashes of its inputs, its output files with their hashes, the GL renderer
string and the seconds it took. ``run_jobs`` skips every job whose latest manifest line is
complete (same job definition, same input files, every output present with its hash), so
submitting a run again redoes only the rest. ``verify_jobs`` re-renders finished jobs with
the reference renderer on the cluster and compares (``glpipe.compare``).

The workers must see the scene files, shaders and the output folder at the same paths as
the client (one machine, or a shared filesystem). docs/distributed.md has the job file's
fields, the manifest's, and how to run this on many machines.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import pickle
import random
import socket
import sys
import threading
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Callable, Iterable

from glpipe.errors import GlpipeError, UsageError
from glpipe.frame import PASSES, check_passes
from glpipe.scene.model import Camera, Scene

MANIFEST = "manifest.jsonl"
JOB_BACKENDS = ("gl", "egl", "egl-surfaceless", "osmesa", "reference")
# a file name's bytes on Linux's and macOS's filesystems (NAME_MAX); longer ones fail with ENAMETOOLONG
NAME_MAX = 255
JOB_FIELDS = ("id", "scene", "output", "cameras", "size", "backend", "passes", "samples", "shaders")


# ----------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class Job:
    """One unit of work: render ``scene`` through ``cameras`` and write the views under ``output``.

    scene:   a scene file's path (the workers must see it there), a mesh file on its own
             (framed as `glpipe render` frames it), or a ``glpipe.Scene``
    output:  the output prefix, a relative path inside the run's folder ("a/b" writes
             a/b.0000.png, ...); no "..", not absolute
    cameras: None (the scene's own camera, one view), a sequence of ``glpipe.Camera``, or an
             int N: N views on a circle around the scene camera's target (``orbit_cameras``)
    size:    (width, height) or None for the scene's size
    backend: "gl", "egl", "egl-surfaceless", "osmesa" or "reference"
    passes:  any of ``glpipe.frame.PASSES``; each is written as <view>.<pass>.npy
    samples: MSAA samples (1, 2, 4) or None for the scene's
    shaders: a shader folder (as ``glpipe.render(shaders=)``) or None
    id:      the job's name in the manifest and reports (default: ``output``)
    """

    scene: str | Scene
    output: str
    cameras: tuple | int | None = None
    size: tuple | None = None
    backend: str = "gl"
    passes: tuple = ()
    samples: int | None = None
    shaders: str | None = None
    id: str | None = None

    def __post_init__(self):
        where = f"job {self.id or self.output!r}"
        if isinstance(self.scene, os.PathLike):
            object.__setattr__(self, "scene", os.fspath(self.scene))
        if not isinstance(self.scene, (str, Scene)):
            raise UsageError(f"{where}: scene must be a scene file's path or a glpipe.Scene, "
                             f"got {type(self.scene).__name__}")
        if not isinstance(self.output, str) or not self.output:
            raise UsageError(f"{where}: output must be a non-empty relative path (the prefix of its files)")
        out = PurePosixPath(self.output.replace(os.sep, "/"))
        if out.is_absolute() or ".." in out.parts or Path(self.output).is_absolute():
            raise UsageError(f"{where}: output {self.output!r} must stay inside the run's folder "
                             "(a relative path without '..')")
        bad = sorted({repr(c) for c in self.output if ord(c) < 32 or ord(c) == 127})
        if bad:
            # a NUL failed deep in the worker as a raw ValueError; a newline makes names no
            # shell or listing shows as one
            raise UsageError(f"{where}: output {self.output!r} holds control characters ({', '.join(bad)}); "
                             "use printable names")
        if out.name in ("", "."):
            raise UsageError(f"{where}: output {self.output!r} names a folder, not a file prefix (its views "
                             "would be hidden files '..0000.png'); end it with a name, as 'barn/view'")
        longest = len(out.name.encode("utf-8", "surrogateescape")) + len(".00000.texcoord.npy")
        if longest > NAME_MAX or any(len(part.encode("utf-8", "surrogateescape")) > NAME_MAX for part in out.parts):
            raise UsageError(f"{where}: output {self.output[:40]!r}... is too long: a file name is at most "
                             f"{NAME_MAX} bytes, and the last part gets '.0000.texcoord.npy' after it; shorten it")
        object.__setattr__(self, "output", str(out))
        if self.id is None:
            object.__setattr__(self, "id", str(out))
        elif not isinstance(self.id, str) or not self.id:
            raise UsageError(f"{where}: id must be a non-empty string")
        cams = self.cameras
        if isinstance(cams, bool) or (cams is not None and not isinstance(cams, int)
                                      and not hasattr(cams, "__iter__")):
            raise UsageError(f"{where}: cameras must be None, a list of glpipe.Camera or an int "
                             f"(views on an orbit), got {type(cams).__name__}")
        if isinstance(cams, int):
            if cams < 1:
                raise UsageError(f"{where}: cameras={cams}: an orbit needs at least 1 view")
        elif cams is not None:
            cams = tuple(cams)
            for i, c in enumerate(cams):
                if not isinstance(c, Camera):
                    raise UsageError(f"{where}: cameras[{i}] must be a glpipe.Camera, got {type(c).__name__}")
            if not cams:
                raise UsageError(f"{where}: cameras is empty; give at least one, or None for the scene's")
            object.__setattr__(self, "cameras", cams)
        if self.size is not None:
            size = tuple(self.size)
            if (len(size) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0
                                          for v in size)):
                raise UsageError(f"{where}: size must be (width, height), two positive ints, got {self.size!r}")
            object.__setattr__(self, "size", size)
        if self.backend not in JOB_BACKENDS:
            raise UsageError(f"{where}: unknown backend {self.backend!r}; use one of {', '.join(JOB_BACKENDS)}")
        object.__setattr__(self, "passes", check_passes(self.passes))
        if self.samples is not None:
            from glpipe.scene.model import check_samples
            object.__setattr__(self, "samples", check_samples(self.samples, f"{where}: samples"))
        if self.shaders is not None:
            object.__setattr__(self, "shaders", os.fspath(self.shaders))

    @property
    def views(self) -> int:
        if self.cameras is None:
            return 1
        return self.cameras if isinstance(self.cameras, int) else len(self.cameras)

    def output_names(self) -> list[str]:
        """The files this job writes, relative to the run's folder."""
        names = []
        for i in range(self.views):
            names.append(f"{self.output}.{i:04d}.png")
            names.extend(f"{self.output}.{i:04d}.{p}.npy" for p in self.passes)
        return names

    def spec(self) -> dict:
        """What defines the job's outputs, as JSON (the scene as its path, or its pickle's hash)."""
        if isinstance(self.cameras, int):
            cams = {"orbit": self.cameras}
        elif self.cameras is None:
            cams = None
        else:
            cams = [_jsonable(dataclasses.asdict(c)) for c in self.cameras]
        scene = self.scene if isinstance(self.scene, str) else {"pickle_sha256": scene_hash(self.scene)}
        return {"scene": scene, "cameras": cams, "size": list(self.size) if self.size else None,
                "backend": self.backend, "passes": list(self.passes), "samples": self.samples,
                "shaders": self.shaders, "output": self.output}


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


def spec_hash(job: Job) -> str:
    return hashlib.sha256(json.dumps(job.spec(), sort_keys=True).encode()).hexdigest()


_SCENE_HASHES: dict[int, tuple] = {}


def scene_hash(scene: Scene) -> str:
    """sha256 of the scene's pickle (remembered per object while it lives)."""
    got = _SCENE_HASHES.get(id(scene))
    if got is not None and got[0] is scene:
        return got[1]
    h = hashlib.sha256(pickle.dumps(scene, protocol=4)).hexdigest()
    if len(_SCENE_HASHES) > 256:
        _SCENE_HASHES.clear()
    _SCENE_HASHES[id(scene)] = (scene, h)
    return h


def orbit_cameras(camera: Camera, n: int) -> list[Camera]:
    """``n`` cameras on the circle through ``camera.eye`` around the vertical (``camera.up``)
    axis through ``camera.target``, the first one ``camera`` itself, evenly spaced."""
    import numpy as np
    eye, target = np.asarray(camera.eye, float), np.asarray(camera.target, float)
    up = np.asarray(camera.up, float)
    up = up / np.linalg.norm(up)
    rel = eye - target
    along = up * (rel @ up)
    radial = rel - along
    side = np.cross(up, radial)
    cams = []
    for i in range(n):
        a = 2 * math.pi * i / n
        e = target + along + radial * math.cos(a) + side * math.sin(a)
        view = dataclasses.replace(camera, eye=tuple(float(x) for x in e))
        if i and np.allclose(view.view_matrix(), camera.view_matrix()):
            # a pose (camera_to_world / world_to_camera) or intrinsics without one fix where the
            # camera is, whatever eye says: the orbit's views were all the first, silently
            raise UsageError(f"cameras={n}: an orbit moves the camera's eye around its target, but this "
                             "camera is placed by camera_to_world, world_to_camera or intrinsics (which "
                             "fix where it is), so every view would be the same image; give a list of "
                             "cameras instead, or a look-at camera (eye, target, up)")
        cams.append(view)
    return cams


def camera_from_json(value, where: str) -> Camera:
    """A ``glpipe.Camera`` from a job file's camera object (the [camera] table's keys)."""
    if not isinstance(value, dict):
        raise UsageError(f"{where}: a camera is an object of Camera fields, got {type(value).__name__}")
    names = {f.name for f in dataclasses.fields(Camera)}
    unknown = sorted(set(value) - names)
    if unknown:
        raise UsageError(f"{where}: unknown camera field(s) {', '.join(unknown)}; use {', '.join(sorted(names))}")

    def tup(v):
        return tuple(tup(x) for x in v) if isinstance(v, list) else v
    try:
        return Camera(**{k: tup(v) for k, v in value.items()})
    except GlpipeError as e:
        raise UsageError(f"{where}: {e}") from None
    except (TypeError, ValueError) as e:
        raise UsageError(f"{where}: not a valid camera ({e})") from None


def load_job_file(path) -> list[Job]:
    """The jobs of a job file: JSON lines, one object per job with the fields of ``Job``
    (``JOB_FIELDS``; "cameras" a list of camera objects or an int, "size" [w, h] or "WxH").
    Relative scene and shader paths are relative to the job file's folder. Blank lines and
    lines starting with "#" are skipped."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise UsageError(f"{path}: cannot read the job file ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        raise UsageError(f"{path}: the job file is not UTF-8 text ({e.reason} at byte {e.start})") from None
    base = path.absolute().parent
    jobs = []
    ids: dict[str, int] = {}          # id / output -> the line that has it
    outputs: dict[str, int] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{path}:{n}"
        try:
            d = json.loads(line)
        except json.JSONDecodeError as e:
            raise UsageError(f"{where}: not JSON ({e.msg} at column {e.colno}); one job object per line") from None
        if not isinstance(d, dict):
            raise UsageError(f"{where}: a job is a JSON object, got {type(d).__name__}")
        unknown = sorted(set(d) - set(JOB_FIELDS))
        if unknown:
            raise UsageError(f"{where}: unknown field(s) {', '.join(unknown)}; a job has {', '.join(JOB_FIELDS)}")
        for key in ("scene", "output"):
            if key not in d:
                raise UsageError(f"{where}: the job has no {key!r}")
        if not isinstance(d["scene"], str):
            raise UsageError(f"{where}: scene must be a scene file's path (a string)")
        kw = dict(d)
        kw["scene"] = str(base / d["scene"])
        if isinstance(d.get("shaders"), str):
            kw["shaders"] = str(base / d["shaders"])
        cams = d.get("cameras")
        if isinstance(cams, list):
            kw["cameras"] = [camera_from_json(c, f"{where}: cameras[{i}]") for i, c in enumerate(cams)]
        size = d.get("size")
        if isinstance(size, str):
            try:
                w, h = size.lower().split("x")
                kw["size"] = (int(w), int(h))
            except ValueError:
                raise UsageError(f"{where}: size {size!r} is not WxH (as 256x256)") from None
        elif isinstance(size, list):
            kw["size"] = tuple(size)
        try:
            job = Job(**kw)
        except GlpipeError as e:        # a SceneError too (samples are checked by the scene model's rule)
            raise UsageError(f"{where}: {e}") from None
        for what, key, seen in (("id", job.id, ids), ("output", job.output, outputs)):
            if key in seen:
                raise UsageError(f"{where}: the job's {what} {key!r} is also line {seen[key]}'s; "
                                 f"give each job its own {what}")
            seen[key] = n
        jobs.append(job)
    return jobs


def check_jobs(jobs: Iterable[Job]) -> list[Job]:
    """The jobs as a list, their scene and shader paths made absolute (a worker's working
    folder need not be this one); a UsageError where two share an id or an output prefix."""
    jobs = list(jobs)
    ids: dict[str, Job] = {}
    outs: dict[str, Job] = {}
    for i, j in enumerate(jobs):
        if not isinstance(j, Job):
            raise UsageError(f"run_jobs: expected glpipe.distributed.Job, got {type(j).__name__}")
        absolute = {k: os.path.abspath(getattr(j, k)) for k in ("scene", "shaders")
                    if isinstance(getattr(j, k), str) and not os.path.isabs(getattr(j, k))}
        if absolute:
            j = jobs[i] = dataclasses.replace(j, **absolute)
        if j.id in ids:
            raise UsageError(f"two jobs have the id {j.id!r}; give each its own")
        if j.output in outs:
            raise UsageError(f"jobs {outs[j.output].id!r} and {j.id!r} both write {j.output}.*; "
                             "give each its own output")
        ids[j.id] = outs[j.output] = j
    return jobs


# ----------------------------------------------------------------------- hashing files
def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _stamp(path: str):
    try:
        st = os.stat(path)
    except OSError:
        return None
    # the status-change time too, as load_image's cache keys: a file rewritten in place with
    # the same size and modification time (cp -p, tar x, rsync -t onto it) keeps its inode,
    # size and mtime, and a worker would render the scene it loaded before, recording the
    # old file's hash for the new one
    return (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


class FileHashes:
    """sha256 of files, kept while each file's (inode, size, mtime, ctime) stays the same."""

    def __init__(self):
        self._known: dict[str, tuple] = {}

    def get(self, path: str) -> str | None:
        """The file's hash, None where it cannot be read."""
        stamp = _stamp(path)
        if stamp is None:
            return None
        got = self._known.get(path)
        if got is not None and got[0] == stamp:
            return got[1]
        try:
            h = file_sha256(path)
        except OSError:
            return None
        self._known[path] = (stamp, h)
        return h


# ----------------------------------------------------------------- the worker's state
class SceneCache:
    """The scenes a worker process loaded, so a scene rendered by many jobs is loaded (and
    its meshes, textures and programs uploaded to the process's GL context) once.

    A scene file's entry is kept while the scene file and every file it read keep their
    (inode, size, mtime, ctime): an edited mesh reloads the scene. An in-memory Scene is keyed by
    its pickle's hash (each job carries a fresh unpickled copy; the first one is kept, so
    GL keeps its uploads). At most ``limit`` scenes are held, the least recently used
    dropped first."""

    def __init__(self, limit: int = 32):
        self.limit = limit
        self.loads = 0
        self.hits = 0
        self._scenes: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self.hashes = FileHashes()

    def get(self, job: Job, scene_sha: str | None = None) -> tuple[Scene, dict]:
        """(scene, {input file: sha256}) for the job."""
        shaders_files = self._shader_files(job)
        with self._lock:
            if isinstance(job.scene, Scene):
                key = ("object", scene_sha or scene_hash(job.scene))
                got = self._scenes.get(key)
                if got is None:
                    self.loads += 1
                    got = self._scenes[key] = (job.scene, ())
                else:
                    self.hits += 1
                self._scenes.move_to_end(key)
                self._trim()
                return got[0], self._hash_all(shaders_files)
            from glpipe.formats.scenefile import is_mesh_path, load_scene_or_mesh
            path = os.path.abspath(job.scene)
            # a mesh file on its own is framed for the job's size, as `glpipe render` frames it
            key = ("mesh", path, job.size) if is_mesh_path(path) else ("file", path)
            got = self._scenes.get(key)
            if got is not None and all(_stamp(p) == s for p, s in got[1]):
                self.hits += 1
                self._scenes.move_to_end(key)
                scene, stamps = got
            else:
                from glpipe.tools.watch import scene_dependencies
                stamps_before = _stamp(path)
                scene = load_scene_or_mesh(path, job.size)
                self.loads += 1
                deps = sorted(str(p) for p in scene_dependencies(path, scene))
                stamps = tuple((p, stamps_before if p == path else _stamp(p)) for p in deps)
                self._scenes[key] = (scene, stamps)
                self._scenes.move_to_end(key)
                self._trim()
            files = [p for p, _ in stamps] + shaders_files
            return scene, self._hash_all(files)

    def _hash_all(self, files) -> dict:
        out = {}
        for p in files:
            h = self.hashes.get(p)
            if h is None:
                raise GlpipeError(f"{p}: cannot read this input of the job (does the worker see it?)")
            out[p] = h
        return out

    def _shader_files(self, job: Job) -> list[str]:
        from glpipe.reference.render import uses_glsl
        from glpipe.tools.watch import shader_dependencies
        # GL reads the shaders; the reference does when it runs their CPU model
        if job.backend == "reference" and not uses_glsl(job.shaders):
            return []
        return sorted(str(p) for p in shader_dependencies(job.shaders)[0])

    def _trim(self):
        while len(self._scenes) > self.limit:
            self._scenes.popitem(last=False)


_CACHE = SceneCache()


def worker_stats() -> dict:
    """This process's scene cache: {"pid", "loads", "hits"} (``client.run(worker_stats)``)."""
    return {"pid": os.getpid(), "loads": _CACHE.loads, "hits": _CACHE.hits}


# ------------------------------------------------------------------ rendering one job
def _render_views(scene: Scene, cameras, job: Job) -> list:
    """The job's frames through the public API. render_views takes passes and samples once
    glpipe's API has them; until then the same frames come from render(camera=...) per view
    (render_views' i-th frame is that render's, by its contract)."""
    import glpipe
    w, h = job.size or (None, None)
    if not job.passes and job.samples is None:
        return glpipe.render_views(scene, cameras, w, h, backend=job.backend, shaders=job.shaders)
    if _VIEWS_TAKE_PASSES[0] is None:
        import inspect
        params = inspect.signature(glpipe.render_views).parameters
        _VIEWS_TAKE_PASSES[0] = "passes" in params and "samples" in params
    if _VIEWS_TAKE_PASSES[0]:
        return glpipe.render_views(scene, cameras, w, h, backend=job.backend, shaders=job.shaders,
                                   passes=job.passes, samples=job.samples)
    return [glpipe.render(scene, w, h, backend=job.backend, shaders=job.shaders, camera=c,
                          passes=job.passes, samples=job.samples) for c in cameras]


_VIEWS_TAKE_PASSES: list = [None]


def job_cameras(job: Job, scene: Scene) -> list[Camera]:
    if job.cameras is None:
        return [scene.camera]
    if isinstance(job.cameras, int):
        return orbit_cameras(scene.camera, job.cameras)
    return list(job.cameras)


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary name beside ``path`` and rename it into place (a reader
    sees the old file or the new one, never part of one): ``files.write_bytes`` without its
    fsyncs (an fsync costs ~9 ms per file on a disk, benchmarks/concurrent_writes.py: the
    manifest's hashes find a file a crash emptied, and resuming renders it again)."""
    from glpipe.formats.files import write_bytes
    write_bytes(path, data, fsync=False)


def tune_worker_allocator() -> bool:
    """glibc's malloc thresholds raised in a Dask worker as the reference raises them
    (``reference.memory.tune_allocator``), the nanny's own MALLOC_TRIM_THRESHOLD_ not taken
    for the user's. The nanny's 64 KiB trim threshold fixes glibc's mmap threshold at 128 KiB,
    so zlib's deflate state of every PNG came from a fresh mmap, faulted in and zeroed: 350
    minor faults and ~3.5 ms of the job thread's CPU per job of 10 views at 64x64 (18.1 against
    21.6 ms, getrusage; test_a_worker_job_faults_no_pages_in_after_the_first), the job's time
    over a local loop's. Once per process; False where the user's own tunables stand."""
    nanny_env = {}
    try:
        import dask
        nanny_env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    except Exception:        # no Dask here (the local loop): nothing set by a nanny
        pass
    from glpipe.reference.memory import tune_allocator
    return tune_allocator(not_the_users=nanny_env)


def render_job(job: Job, out_dir, spec_sha: str | None = None, scene_sha: str | None = None) -> dict:
    """Render ``job`` and write its files into ``out_dir``; never raises. Returns its manifest
    entry: {"job", "inputs": {"spec", "files"}, "outputs": {name: sha256}, "renderer",
    "backend", "views", "seconds", "worker"}, or {"job", "error", ...} where it failed.

    Runs on a worker (or here: the benchmark's local loop). Each file is written to a
    temporary name in its folder and renamed into place, so no reader ever sees half a file."""
    from glpipe.formats.files import encode_frame_image, refuse_inputs
    tune_worker_allocator()
    t0, cpu0 = time.perf_counter(), time.thread_time()
    out_dir = Path(out_dir)
    entry = {"job": job.id, "inputs": {"spec": spec_sha or spec_hash(job)}, "worker": _worker_name()}
    try:
        scene, files = _CACHE.get(job, scene_sha)
        entry["inputs"]["files"] = files
        # before rendering: a texture or mesh in the output folder may carry an output's name
        refuse_inputs([out_dir / n for n in job.output_names()], files)
        frames = _render_views(scene, job_cameras(job, scene), job)
        outputs = {}
        names = iter(job.output_names())
        for frame in frames:
            for what in ("color",) + job.passes:
                name = next(names)
                data = encode_frame_image(out_dir / name, frame, what)
                outputs[name] = hashlib.sha256(data).hexdigest()
                write_atomic(out_dir / name, data)
        entry.update(outputs=outputs, renderer=frames[0].renderer, backend=frames[0].backend,
                     views=len(frames))
    except GlpipeError as e:
        entry["error"] = f"{type(e).__name__}: {e}"
    except Exception as e:   # a bug, not a bad scene: keep the traceback
        entry["error"] = (f"unexpected {type(e).__name__}: {e}\n"
                          + "".join(traceback.format_exception(e)).rstrip())
    entry["seconds"] = round(time.perf_counter() - t0, 6)
    # this thread's CPU seconds (llvmpipe's rasterizer threads not counted): beside "seconds",
    # how much of the job's time it ran rather than waited for a core
    entry["cpu_seconds"] = round(time.thread_time() - cpu0, 6)
    return entry


# --------------------------------------------------------------------------- manifest
def read_manifest(out_dir) -> dict[str, dict]:
    """The latest manifest entry of each job id in ``out_dir/manifest.jsonl`` (none: {}).
    A line that is not a JSON object (the last line of a client killed while writing it)
    is skipped: its job counts as not done."""
    path = Path(out_dir) / MANIFEST
    latest: dict[str, dict] = {}
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return latest
    for line in text.splitlines():
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(e, dict) and isinstance(e.get("job"), str):
            latest[e["job"]] = e
    return latest


def entry_complete(job: Job, entry: dict | None, out_dir, hashes: FileHashes,
                   spec_sha: str | None = None) -> bool:
    """Whether ``entry`` records ``job`` as done: no error, the same job definition, every
    input file unchanged, and exactly the job's outputs, each on disk with its hash."""
    if not entry or "error" in entry or not isinstance(entry.get("outputs"), dict):
        return False
    inputs = entry.get("inputs") or {}
    if inputs.get("spec") != (spec_sha or spec_hash(job)):
        return False
    for p, h in (inputs.get("files") or {}).items():
        if hashes.get(p) != h:
            return False
    if set(entry["outputs"]) != set(job.output_names()):
        return False
    out_dir = Path(out_dir)
    for name, h in entry["outputs"].items():
        try:
            if file_sha256(out_dir / name) != h:
                return False
        except OSError:
            return False
    return True


class _Manifest:
    """The client's appender: one JSON line per finished job, flushed at once."""

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "a", encoding="utf-8")
        # a line cut short by a killed client: start on a fresh line
        if self._f.tell() > 0:
            with open(path, "rb") as r:
                r.seek(-1, os.SEEK_END)
                if r.read(1) != b"\n":
                    self._f.write("\n")

    def append(self, entry: dict) -> None:
        self._f.write(json.dumps(entry, sort_keys=True) + "\n")
        self._f.flush()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._f.flush()
            os.fsync(self._f.fileno())
        self._f.close()


# ----------------------------------------------------------------------------- a run
@dataclass
class RunReport:
    """What ``run_jobs`` did: ``rendered`` and ``failed`` are manifest entries (failed ones
    carry "error"), ``skipped`` the ids already complete in the manifest."""

    rendered: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    seconds: float = 0.0
    cancelled: bool = False

    @property
    def ok(self) -> bool:
        return not self.failed and not self.cancelled


def local_cluster(workers: int, threads: int = 1, processes: bool = True, **kw):
    """A context manager: a ``distributed.Client`` on a LocalCluster of ``workers`` worker
    processes with ``threads`` threads each (llvmpipe threads = cores / workers unless
    $LP_NUM_THREADS is set). Closes both on exit. ``processes=False`` runs the workers as
    threads of this process (sharing its GL context: for trying things out; a script that
    starts worker processes must guard its top level with ``if __name__ == "__main__":``,
    as every multiprocessing program). Other keywords go to ``LocalCluster``."""
    Client, LocalCluster = _distributed()
    if workers < 1:
        raise UsageError(f"a local cluster needs at least 1 worker, got {workers}")
    from glpipe.tools.batch import default_jobs
    env = {}
    if "LP_NUM_THREADS" not in os.environ:
        env["LP_NUM_THREADS"] = str(max(1, default_jobs() // workers))
    # a free port: with None the scheduler's HTTP server still tries 8787, and warns when
    # another cluster holds it
    kw.setdefault("dashboard_address", ":0")
    kw.setdefault("silence_logs", 40)   # logging.ERROR: a restarted worker is reported by run_jobs

    @contextlib.contextmanager
    def cm():
        if processes:
            kw["env"] = {**env, **kw.get("env", {})}
        cluster = LocalCluster(n_workers=workers, threads_per_worker=threads, processes=processes, **kw)
        try:
            client = Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()
    return cm()


def _distributed():
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise GlpipeError("glpipe.distributed needs Dask distributed: pip install 'glpipe[dask]' "
                          "(or pip install 'dask[distributed]')") from None
    return Client, LocalCluster


def sweep_temps(out_dir: Path, jobs, everything: bool) -> list[Path]:
    """Remove the temporary files beside the jobs' outputs: every one (``everything``: no task
    of the run is running any more), else those of dead processes of this machine."""
    from glpipe.formats.files import remove_stale_temps
    removed = []
    folders: dict[Path, set] = {}
    for j in jobs:
        for n in j.output_names():
            p = out_dir / n
            folders.setdefault(p.parent, set()).add(p.name)
    for folder, names in folders.items():
        if not everything:
            for n in names:
                removed += remove_stale_temps(folder / n)
            continue
        try:
            entries = os.listdir(folder)
        except OSError:
            continue
        for e in entries:
            # .<name>.<host>-<pid>-<random>.tmp, as glpipe.formats.files names them
            if e.startswith(".") and e.endswith(".tmp"):
                name = e[1:].rsplit(".", 2)[0]
                if name in names:
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(folder / e)
                        removed.append(folder / e)
    return removed


def pending_jobs(jobs, out_dir, specs: dict | None = None) -> tuple[list, list]:
    """(the jobs to render, the ids of those complete in ``out_dir``'s manifest)."""
    done = read_manifest(out_dir)
    hashes = FileHashes()
    todo, skipped = [], []
    for j in jobs:
        if entry_complete(j, done.get(j.id), out_dir, hashes, (specs or {}).get(j.id)):
            skipped.append(j.id)
        else:
            todo.append(j)
    return todo, skipped


def check_resources(client, resources: dict | None) -> None:
    """Refuse ``resources`` no worker of ``client``'s cluster holds: Dask would hold every job
    until such a worker joins, without a word. A cluster with no workers yet (still starting,
    or adaptive) is let wait."""
    if not resources:
        return
    workers = client.scheduler_info().get("workers", {})
    if not workers:
        return
    held = {w.get("name", addr): dict(w.get("resources") or {}) for addr, w in workers.items()}
    if not any(all(r.get(k, 0) >= v for k, v in resources.items()) for r in held.values()):
        asked = ",".join(f"{k}={v:g}" for k, v in resources.items())
        have = "; ".join(f"{n}: {r or 'none'}" for n, r in list(held.items())[:5])
        raise UsageError(f"resources {asked}: no worker of the cluster holds them ({have}), so no job "
                         f"could start; start workers with `dask worker SCHEDULER --resources {asked}`, "
                         "or drop the resources")


def run_jobs(jobs: Iterable[Job], out_dir, client, resources: dict | None = None, redo: bool = False,
             on_result: Callable[[int, int, dict], None] | None = None) -> RunReport:
    """Render ``jobs`` on the cluster of ``client`` (a ``distributed.Client``) into ``out_dir``.

    Jobs complete in ``out_dir/manifest.jsonl`` are skipped (``redo=True`` renders them
    again). Each finished job's entry is appended to the manifest as it comes back; a job
    that fails is reported in ``failed`` with its message and the others go on. A worker that
    dies mid-job has its jobs rescheduled by Dask (up to its ``allowed-failures``, 3 by
    default; then the job fails with the reason). ``resources`` (as {"GPU": 1}) is asked of
    the workers for every job (``dask worker --resources GPU=1``). on_result(done, total,
    entry) is called here as each job ends. Ctrl-C cancels the jobs not done, removes the
    temporary files of dead workers, and raises KeyboardInterrupt; every file at its final
    name is whole.
    """
    t0 = time.perf_counter()
    jobs = check_jobs(jobs)
    out_dir = Path(out_dir).absolute()
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{out_dir}: is a file; the output must be a folder (new or existing)")
    report = RunReport()
    specs = {j.id: spec_hash(j) for j in jobs}
    scene_shas = {j.id: scene_hash(j.scene) for j in jobs if isinstance(j.scene, Scene)}
    todo = jobs
    if not redo:
        todo, report.skipped = pending_jobs(jobs, out_dir, specs)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not todo:
        report.seconds = time.perf_counter() - t0
        return report
    from distributed import as_completed
    check_resources(client, resources)
    manifest = _Manifest(out_dir / MANIFEST)
    run = os.urandom(4).hex()
    futs = []
    try:
        # one map, not a submit per job: one message to the scheduler for the whole run
        futs = client.map(render_job, todo, [str(out_dir)] * len(todo), [specs[j.id] for j in todo],
                          [scene_shas.get(j.id) for j in todo], key=[f"glpipe-job-{j.id}-{run}" for j in todo],
                          pure=False, resources=resources)
        by_key = {f.key: j for f, j in zip(futs, todo)}
        n = len(futs)
        for count, f in enumerate(as_completed(futs), 1):
            j = by_key[f.key]
            try:
                entry = f.result()
            except Exception as e:   # the task itself failed: its workers died, or it did not unpickle
                entry = {"job": j.id, "inputs": {"spec": specs[j.id]},
                         "error": f"the task failed on the cluster: {type(e).__name__}: {e}"}
            manifest.append(entry)
            (report.failed if "error" in entry else report.rendered).append(entry)
            if on_result is not None:
                on_result(count, n, entry)
    except BaseException:
        report.cancelled = True
        with contextlib.suppress(Exception):
            client.cancel([f for f in futs if not f.done()], force=True)
        # running tasks finish their current file (each rename is whole); only dead
        # processes' temporary files can be removed now
        sweep_temps(out_dir, todo, everything=False)
        manifest.close()
        raise
    manifest.close()
    # every task of the run has ended: a temporary file beside an output is a killed worker's
    sweep_temps(out_dir, todo, everything=True)
    report.seconds = time.perf_counter() - t0
    return report


# ------------------------------------------------------------------------------- verify
def verify_job(job: Job, out_dir, scene_sha: str | None = None) -> dict:
    """Re-render a finished job: the stored colour images must be the pixels the job's backend
    renders now, and (for a GL job) that render must agree with the reference renderer by
    ``glpipe.compare`` in exact mode (known driver defects reported as such). Never raises.
    Returns {"job", "ok", "views": [{"view", "stored_matches", "ok", "exact_fraction",
    "max_color_diff", "defects"}], "error"}."""
    import numpy as np
    from PIL import Image
    import glpipe
    from glpipe.testing.comparison import policy_for
    out = {"job": job.id, "ok": False, "views": [], "error": None, "worker": _worker_name()}
    tune_worker_allocator()
    try:
        scene, _ = _CACHE.get(job, scene_sha)
        cams = job_cameras(job, scene)
        frames = _render_views(scene, cams, job)
        if job.backend == "reference":
            refs = frames
        else:
            refs = _render_views(scene, cams, dataclasses.replace(job, backend="reference"))
        names = [n for n in job.output_names() if n.endswith(".png")]
        ok = True
        for i, (frame, ref, name, cam) in enumerate(zip(frames, refs, names, cams)):
            with Image.open(Path(out_dir) / name) as im:
                stored = np.asarray(im)
            fresh = frame.color[..., :stored.shape[-1]] if stored.ndim == 3 else frame.color[..., 0]
            same = stored.shape == fresh.shape and bool(np.array_equal(stored, fresh))
            view = {"view": i, "stored_matches": same}
            if ref is not frame:
                view_scene = dataclasses.replace(scene, camera=cam)
                r = glpipe.compare(frame, ref, mode="exact", scene=view_scene, shaders=job.shaders,
                                   **policy_for(view_scene))
                view.update(ok=bool(r), exact_fraction=float(r.exact_fraction),
                            max_color_diff=int(r.max_color_diff), defects=int(r.defects))
            else:
                view["ok"] = True
            view["ok"] = view["ok"] and same
            ok = ok and view["ok"]
            out["views"].append(view)
        out["ok"] = ok
    except GlpipeError as e:
        out["error"] = f"{type(e).__name__}: {e}"
    except Exception as e:
        out["error"] = (f"unexpected {type(e).__name__}: {e}\n"
                        + "".join(traceback.format_exception(e)).rstrip())
    return out


def verify_jobs(jobs: Iterable[Job], out_dir, client, sample: int | None = None, seed: int = 0,
                resources: dict | None = None) -> list[dict]:
    """``verify_job`` on the cluster for ``sample`` of the jobs complete in the manifest
    (chosen at random with ``seed``; None: all of them), in the jobs' order. A job not
    complete is not verified (run it first)."""
    jobs = check_jobs(jobs)
    check_resources(client, resources)
    out_dir = Path(out_dir).absolute()
    done = read_manifest(out_dir)
    hashes = FileHashes()
    finished = [j for j in jobs if entry_complete(j, done.get(j.id), out_dir, hashes)]
    if sample is not None:
        if sample < 1:
            raise UsageError(f"verify: the sample must be at least 1 job, got {sample}")
        pick = set(random.Random(seed).sample(range(len(finished)), min(sample, len(finished))))
        finished = [j for i, j in enumerate(finished) if i in pick]
    if not finished:
        return []
    run = os.urandom(4).hex()
    futs = [client.submit(verify_job, j, str(out_dir), scene_hash(j.scene) if isinstance(j.scene, Scene) else None,
                          key=f"glpipe-verify-{j.id}-{run}", pure=False, resources=resources)
            for j in finished]
    try:
        results = []
        for j, f in zip(finished, futs):
            try:
                results.append(f.result())
            except Exception as e:
                results.append({"job": j.id, "ok": False, "views": [],
                                "error": f"the task failed on the cluster: {type(e).__name__}: {e}"})
        return results
    finally:
        client.cancel([f for f in futs if not f.done()], force=True)


# --------------------------------------------------------------------- the command line
def parse_cluster(value: str):
    """("local", N) for "local:N", else ("address", value)."""
    if value.startswith("local:"):
        try:
            n = int(value[len("local:"):])
        except ValueError:
            raise UsageError(f"--cluster {value!r}: local:N needs a number of workers, as local:2") from None
        if n < 1:
            raise UsageError(f"--cluster {value!r}: a local cluster needs at least 1 worker")
        return "local", n
    if value.lower() in ("local", "localhost") or value.lower().startswith("local:"):
        # Dask would say "missing port number in address 'local'", naming neither form
        raise UsageError(f"--cluster {value!r}: write local:N for a local cluster of N worker processes "
                         "(as local:2), or a scheduler's address (tcp://HOST:8786)")
    return "address", value


@contextlib.contextmanager
def connect(value: str):
    """A ``distributed.Client`` for --cluster ADDRESS or local:N, closed on exit."""
    kind, arg = parse_cluster(value)
    if kind == "local":
        with local_cluster(arg) as client:
            yield client
        return
    Client, _ = _distributed()
    try:
        client = Client(arg, timeout=30)
    except Exception as e:
        raise GlpipeError(f"cannot connect to the Dask scheduler at {arg}: {e}") from None
    try:
        yield client
    finally:
        client.close()


def parse_resources(text: str | None) -> dict | None:
    """"GPU=1,MEM=2" -> {"GPU": 1.0, "MEM": 2.0}."""
    if not text:
        return None
    out = {}
    for part in text.split(","):
        name, eq, val = part.partition("=")
        try:
            if not eq or not name.strip():
                raise ValueError
            out[name.strip()] = float(val)
        except ValueError:
            raise UsageError(f"--resources {text!r}: give NAME=AMOUNT pairs, as GPU=1") from None
    return out


def cmd_cluster(args) -> int:
    """``glpipe batch --cluster``: the scene files (one job each) and --job-file's jobs."""
    t0 = time.perf_counter()
    if args.backend == "both":
        raise UsageError("--cluster renders one backend per job; check them against the reference "
                         "with --verify")
    jobs = []
    if args.job_file:
        jobs += load_job_file(args.job_file)
    backend = args.gl_backend if args.backend == "gl" else args.backend
    stems: dict[str, Path] = {}
    for p in args.scenes:
        # a scene file's job is named by its stem: two of one stem were refused as "two jobs
        # have the id 'barn'; give each its own", an id the command line cannot give
        other = stems.setdefault(Path(p).stem, Path(p).absolute())
        if other != Path(p).absolute() or args.scenes.count(p) > 1:
            raise UsageError(f"{other} and {Path(p).absolute()} would write the same files ({Path(p).stem}.*): "
                             "a scene file's views are named by its stem; render them into different "
                             "output folders, or list them in a --job-file with outputs of their own")
    for p in args.scenes:
        jobs.append(Job(scene=str(Path(p).absolute()), output=Path(p).stem,
                        size=tuple(args.size) if args.size else None, backend=backend,
                        shaders=args.shaders))
    if not jobs:
        raise UsageError("glpipe batch --cluster: give scene files or --job-file FILE")
    jobs = check_jobs(jobs)
    verify = None
    if args.verify is not None:
        verify = None if args.verify == "all" else _verify_count(args.verify)
    resources = parse_resources(args.resources)
    if resources and parse_cluster(args.cluster)[0] == "local":
        # the workers local:N starts have no resources: Dask would hold every job, forever, silently
        raise UsageError(f"--resources {args.resources}: the workers of --cluster {args.cluster} have no "
                         "resources, so no job could ever start; drop --resources, or start workers with "
                         f"`dask worker SCHEDULER --resources {args.resources}` and give --cluster that "
                         "scheduler's address")
    out = Path(args.output)
    progress_every = max(1, len(jobs) // 20)

    def on_result(done, total, entry):
        if "error" in entry:
            first = entry["error"].splitlines()[0]
            print(f"FAILED {entry['job']}: {first}", flush=True)
        elif done % progress_every == 0 or done == total:
            print(f"  {done}/{total} jobs", flush=True)

    if args.verify is None and not args.redo and not pending_jobs(jobs, out.absolute())[0]:
        print(f"all {len(jobs)} job(s) are done in {out}/ (its manifest says so and every output's "
              "hash matches); nothing to render (--redo renders them again)")
        return 0
    try:
        with connect(args.cluster) as client:
            report = run_jobs(jobs, out, client, resources=resources, redo=args.redo, on_result=on_result)
            print(f"rendered {len(report.rendered)} job(s), {len(report.skipped)} already done, "
                  f"{len(report.failed)} failed, into {out}/ in {report.seconds:.2f} s on {args.cluster}")
            for e in report.failed:
                first, *rest = e["error"].splitlines() or [""]
                print(f"ERROR  {e['job']}: {first}")
                for line in rest:
                    print(f"       {line}")
            bad = []
            if args.verify is not None:
                results = verify_jobs(jobs, out, client, sample=verify, resources=resources)
                bad = [r for r in results if not r["ok"]]
                for r in bad:
                    if r["error"]:
                        print(f"VERIFY {r['job']}: {r['error'].splitlines()[0]}")
                        continue
                    for v in r["views"]:
                        if not v["ok"]:
                            what = ("the stored image is not what the job renders now"
                                    if not v["stored_matches"] else
                                    f"GL and the reference disagree: exact {100 * v['exact_fraction']:.3f}%, "
                                    f"max diff {v['max_color_diff']}/255")
                            print(f"VERIFY {r['job']} view {v['view']}: {what}")
                print(f"verified {len(results)} job(s) against the reference: {len(results) - len(bad)} agree"
                      + (f", {len(bad)} disagree" if bad else ""))
    except KeyboardInterrupt:
        # closing a local cluster ends its workers, a task maybe in the middle of a file:
        # the temporary files of processes that are gone (the final names are whole)
        sweep_temps(out.absolute(), jobs, everything=False)
        print(f"\nglpipe batch: interrupted after {time.perf_counter() - t0:.1f} s; the jobs not done "
              "were cancelled (run the same command again to resume)", file=sys.stderr, flush=True)
        return 130
    return 1 if report.failed or bad else 0


def _verify_count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise UsageError(f"--verify {text!r}: give a number of jobs or 'all'") from None
    if n < 1:
        raise UsageError(f"--verify {text!r}: verify at least 1 job (or 'all')")
    return n


__all__ = ["Job", "RunReport", "SceneCache", "run_jobs", "verify_jobs", "render_job", "verify_job",
           "load_job_file", "read_manifest", "pending_jobs", "sweep_temps", "entry_complete", "local_cluster", "orbit_cameras",
           "worker_stats", "MANIFEST", "JOB_FIELDS", "PASSES"]
