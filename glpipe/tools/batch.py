"""Rendering many scene files at once: a pool of worker processes, one GL context each.

    from glpipe.tools.batch import render_batch
    results = render_batch(["a.toml", "b.toml"], "out/", size=(256, 256), backend="both")

Each worker is a fresh process (the "forkserver" start method where the platform has
it, else "spawn"), so no GL state is inherited from the parent; it creates its GL
context on its first scene and reuses it (and its compiled programs) for every scene
after. ``jobs=1`` renders in the calling process. With a ``distributed.Client`` the same
tasks run on a Dask cluster; the workers must see the scene files and the output
directory at the same paths (one machine, or a shared filesystem), and should run one
thread each (``--nthreads 1``; several threads in one worker are serialised).

As with any multiprocessing pool, a script that calls ``render_batch`` with jobs > 1
must guard its top level with ``if __name__ == "__main__":`` (each worker imports the
main module). The workers get the caller's environment as it is when the batch starts
($GLPIPE_SHADERS, $GLPIPE_BACKEND, Mesa's variables) and, unless $LP_NUM_THREADS is
set, llvmpipe threads = cores / workers.

Results come back in the order of ``paths``, whatever order the scenes finished in.
A scene that fails (a bad file, a shader that does not compile) is reported in its
result with its error; the others still render.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable, Iterable

from glpipe.errors import GlpipeError, UsageError
from glpipe.tools.progress import Progress, state

BACKENDS = ("gl", "reference", "both")
GL_BACKENDS = ("gl", "egl", "osmesa")
# modules the fork server imports once, so each worker forked from it starts warm
_PRELOAD = ["numpy", "PIL.Image", "moderngl", "glpipe", "glpipe.tools.batch", "glpipe.formats.files",
            "glpipe.formats.scenefile", "glpipe.testing.comparison", "glpipe.gl.renderer", "glpipe.reference"]


def default_jobs() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def start_method() -> str:
    """"forkserver" where available (workers fork from a clean server that never touched
    GL, and start in milliseconds once it runs), else "spawn". Never "fork": a forked
    child would inherit the parent's GL context and driver threads."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


# ------------------------------------------------------------------------ one scene
def output_names(stem: str, backend: str) -> list[str]:
    """The PNG files one scene writes: ``stem.png`` for one backend, and
    ``stem.gl.png``, ``stem.reference.png``, ``stem.diff.png`` for both (the gallery's)."""
    if backend == "both":
        return [f"{stem}.gl.png", f"{stem}.reference.png", f"{stem}.diff.png"]
    return [f"{stem}.png"]


def render_one(path, out_dir, size=None, backend="gl", shaders=None, gl_backend="gl", camera=None) -> dict:
    """Render one scene file and write its PNGs into ``out_dir``; never raises. ``camera``:
    the command line's ``glpipe.tools.camera_options.CameraOptions``, applied to the scene's
    camera (a camera they make wrong for this scene fails it, as a bad scene does).

    Returns {"scene": stem, "path", "ok", "error", "paths", "figures", "meta", "inputs"}:
    ``ok`` is False when the scene failed (``error`` says why) or, for
    ``backend="both"``, when GL and the reference disagree; ``figures`` is the
    comparison's ``as_dict()`` for "both", else None; ``meta`` holds the description,
    GL renderer, backend and per-backend milliseconds; ``inputs`` the files the scene
    read. An output that would overwrite one of those inputs fails the scene unwritten.
    """
    import glpipe
    from glpipe.formats.files import refuse_inputs, save_image
    from glpipe.testing.comparison import policy_for
    from glpipe.formats.scenefile import load_scene_or_mesh
    from glpipe.tools.watch import run_inputs
    path = Path(path)
    out_dir = Path(out_dir)
    res = {"scene": path.stem, "path": str(path), "ok": False, "error": None, "paths": [],
           "figures": None, "meta": {}, "inputs": [str(path)]}
    t0 = time.perf_counter()
    try:
        # a mesh file on its own, framed as `glpipe render` frames it
        scene = load_scene_or_mesh(path, size)
        if camera is not None:
            scene = camera.apply(scene)
        w, h = size or (scene.width, scene.height)
        meta = {"description": scene.description}
        names = output_names(path.stem, backend)
        inputs = run_inputs(path, scene, shaders, "reference" if backend == "reference" else "gl")
        if camera is not None and camera.world_to_camera is not None:
            inputs.add(Path(camera.world_to_camera).absolute())
        res["inputs"] = sorted(str(p) for p in inputs)
        # before rendering: a texture or mesh beside the scene may carry an output's name
        refuse_inputs([out_dir / n for n in names], inputs)
        if backend == "both":
            gl = glpipe.render(scene, w, h, backend=gl_backend, shaders=shaders)
            ref = glpipe.render(scene, w, h, backend="reference")
            # exact mode on every driver (the gallery shows its figures), known driver defects
            # reported as such
            # (``ref`` is of the shipped shaders: shaders=None says so)
            result = glpipe.compare(gl, ref, mode="exact", scene=scene, shaders=None, **policy_for(scene))
            images = [gl.color[..., :3], ref.color[..., :3], result.diff_image]
            figures = result.as_dict()
            meta.update(renderer=gl.renderer, backend=gl.backend,
                        gl_ms=1000 * sum(gl.timings.values()),
                        reference_ms=1000 * sum(ref.timings.values()))
            agree = bool(result)
        else:
            frame = glpipe.render(scene, w, h, shaders=shaders if backend != "reference" else None,
                                  backend=gl_backend if backend == "gl" else "reference")
            images = [frame.color[..., :3]]
            meta.update(renderer=frame.renderer, backend=frame.backend,
                        ms=1000 * sum(frame.timings.values()))
            agree, figures = True, None
        for name, img in zip(names, images):
            # not fsynced: a batch's images can be rendered again, and an fsync costs ~9 ms
            # per 200 KB write on a disk (benchmarks/concurrent_writes.py); the gallery
            # syncs its staged images once, before it moves them into place
            save_image(out_dir / name, img, fsync=False)
            res["paths"].append(str(out_dir / name))
        # only once every image is written: a write that failed half-way (a full disk) is
        # an ERROR, not a DIFFER with figures and no images
        res["meta"], res["figures"] = meta, figures
        res["ok"] = agree
        if not agree:
            res["error"] = "GL and the reference disagree"
    except GlpipeError as e:
        res["error"] = str(e)
    except Exception as e:  # a bug, not a bad scene: keep the traceback
        res["error"] = (f"unexpected {type(e).__name__}: {e}\n"
                        + "".join(traceback.format_exception(e)).rstrip())
    res["seconds"] = time.perf_counter() - t0
    res["pid"] = os.getpid()
    return res


def _exit_with_parent() -> None:
    """Exit this worker when the process that started the pool dies (``kill -9`` included).

    A pool worker blocks on its task queue, whose write end it holds itself, so it never
    sees its parent go; while it lives, it also keeps the fork server (which stops when
    the last holder of its "alive" pipe is gone) and the resource tracker (which stops at
    EOF on its pipe) alive. multiprocessing gives every spawned or forkserver child a
    sentinel: a pipe whose only write end stays in the parent, so it reads EOF exactly when
    the parent is gone. A worker forked from the fork server has the fork server as its
    parent process, so neither os.getppid() nor PR_SET_PDEATHSIG would watch the right
    process. A thread waits on the sentinel; once the workers are gone, the fork server and
    the resource tracker read EOF and stop by themselves. (The thread gets the interpreter
    at the next bytecode, so a worker exits after the NumPy or GL call it is in.)
    """
    parent = multiprocessing.parent_process()
    if parent is None:
        return
    sentinel = parent.sentinel

    def watch():
        from multiprocessing.connection import wait as wait_ready
        wait_ready([sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="glpipe-exit-with-parent", daemon=True).start()


def _start_fork_server_ignoring_sigint() -> None:
    """Ctrl-C signals the whole process group. The fork server spends its first second
    importing _PRELOAD with Python's default SIGINT handler (it ignores SIGINT only after
    that), so a Ctrl-C then printed its KeyboardInterrupt traceback after glpipe's one-line
    "interrupted". SIG_IGN survives fork and exec, so a server started while this process
    ignores SIGINT ignores it from its first instruction (and _worker_init gives each
    worker Python's handler back). signal.signal works only in the main thread; from
    another the server starts as before."""
    from multiprocessing import forkserver
    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def sigint_deferred():
    """Hold a Ctrl-C back until the block ends, then act on it (KeyboardInterrupt).

    Around the pool's first submits, which start the workers: each start waits for the fork
    server to fork the worker, and the worker then reads its arguments (the pool's
    semaphores among them) from this process. Interrupted there, this process left, its
    semaphores were unlinked, and the worker the server forked next died printing a
    FileNotFoundError traceback. Held back, the Ctrl-C waits at most for the server's
    preload (about a second). Only in the main thread (signal handlers live there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):
        previous(signal.SIGINT, None)


def _worker_init(lp_threads: int | None, environ: dict | None = None) -> None:
    _exit_with_parent()
    # forked from a fork server that ignores SIGINT: take Ctrl-C as KeyboardInterrupt again
    signal.signal(signal.SIGINT, signal.default_int_handler)
    # A fork server was started with the environment of its first use; give each
    # worker the caller's environment of now ($GLPIPE_SHADERS, $GLPIPE_BACKEND, Mesa's).
    if environ is not None:
        os.environ.clear()
        os.environ.update(environ)
    # llvmpipe starts one rasterizer thread per core in every context; with one
    # process per core that oversubscribes the CPUs. Set before the (lazy) context.
    if lp_threads and "LP_NUM_THREADS" not in os.environ:
        os.environ["LP_NUM_THREADS"] = str(lp_threads)


# ----------------------------------------------------------- Dask: worker threads
def _render_one_dask(*args, **kw) -> dict:
    """``render_one`` on a Dask worker thread: glpipe.render is thread-safe (the threads
    of a worker process share its GL context, one render at a time)."""
    return render_one(*args, **kw)


# ------------------------------------------------------------------------- the batch
def _check_paths(paths) -> list[Path]:
    paths = [Path(p).absolute() for p in paths]
    seen: dict[str, Path] = {}
    for p in paths:
        if p.stem in seen:
            raise UsageError(f"{seen[p.stem]} and {p} would write the same files ({p.stem}.*); "
                              "render them into different output directories")
        seen[p.stem] = p
    return paths


def _refuse_cross_scene(paths, out_dir: Path, backend: str, shaders, size=None) -> None:
    """One scene's output over another scene's texture, mesh or material file in ``out_dir``:
    refused before anything is written, naming both scenes. (A scene's output over its own
    inputs fails that scene alone, in ``render_one``.) Workers render in any order, so the
    other scene could otherwise read the overwritten file, or have read it already. Only an
    output that exists already can be an input, so a new or empty folder costs nothing; else
    every scene is loaded here once (~15 ms per example scene)."""
    from glpipe.formats.files import OutputPathError, path_key
    from glpipe.formats.scenefile import load_scene_or_mesh
    from glpipe.tools.watch import run_inputs
    existing = {}
    for p in paths:
        for n in output_names(p.stem, backend):
            out = out_dir / n
            if os.path.lexists(out):
                existing[path_key(out)] = (out, p)
    if not existing:
        return
    for p in paths:
        try:
            scene = load_scene_or_mesh(p, size)
        except GlpipeError:
            continue                    # its own render reports why
        for inp in run_inputs(p, scene, shaders, "reference" if backend == "reference" else "gl"):
            hit = existing.get(path_key(inp))
            if hit is not None and hit[1] != p:
                raise OutputPathError(f"{hit[0]}: the output of {hit[1]} would overwrite {inp}, an input of "
                                      f"{p}; nothing was written. Render into another folder (-o) or "
                                      "rename one of the two")


def render_batch(paths: Iterable, out_dir, size=None, backend: str = "gl", jobs: int | None = None,
                 client=None, shaders=None, gl_backend: str = "gl",
                 on_result: Callable[[int, int, int, dict], None] | None = None,
                 camera=None) -> list[dict]:
    """Render every scene file in ``paths`` into ``out_dir``; one result dict per scene,
    in the order of ``paths`` (see ``render_one`` for the keys).

    backend: "gl", "reference" or "both" (GL, reference and the comparison: the
    gallery's files). jobs: worker processes (default: one per core; 1 renders here,
    in this process). client: a ``distributed.Client``; the scenes then run on its
    cluster instead of a local pool. on_result(done, total, index, result) is called in
    this process as each scene finishes (in finishing order; ``index`` into ``paths``),
    for progress displays. camera: ``glpipe.tools.camera_options.CameraOptions`` (the command
    line's camera options), applied to every scene's camera alike; what they do not give stays
    each scene's own. Their matrix file is read once, here, and handed to the workers.
    """
    if backend not in BACKENDS:
        raise UsageError(f"unknown batch backend {backend!r}; use one of {', '.join(BACKENDS)}")
    if gl_backend not in GL_BACKENDS:
        raise UsageError(f"unknown GL backend {gl_backend!r}; use one of {', '.join(GL_BACKENDS)}")
    paths = _check_paths(paths)
    out_dir = Path(out_dir).absolute()
    from glpipe.formats.files import OutputPathError, refuse_inputs
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputPathError(f"{out_dir}: is a file; the output must be a folder (new or existing)")
    # one scene's PNG over another scene file (each scene's own textures: in render_one)
    pose = [] if camera is None or camera.world_to_camera is None else [Path(camera.world_to_camera)]
    refuse_inputs([out_dir / n for p in paths for n in output_names(p.stem, backend)], [*paths, *pose])
    if shaders is not None:
        from glpipe.gl.shaders import shader_dir
        shaders = str(shader_dir(shaders))   # absolute, checked once here
    _refuse_cross_scene(paths, out_dir, backend, shaders, size)
    out_dir.mkdir(parents=True, exist_ok=True)
    kw = dict(size=tuple(size) if size else None, backend=backend, shaders=shaders,
              gl_backend=gl_backend, camera=camera)
    n = len(paths)
    results: list = [None] * n
    done = 0

    def finished(i, res):
        nonlocal done
        results[i] = res
        done += 1
        if on_result is not None:
            on_result(done, n, i, res)

    if not paths:
        return []
    if client is not None:
        _run_dask(client, paths, out_dir, kw, finished)
        return results
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise UsageError(f"jobs must be at least 1, got {jobs}")
    jobs = min(jobs, n)
    if jobs == 1:
        for i, p in enumerate(paths):
            finished(i, render_one(p, out_dir, **kw))
        return results
    _run_pool(jobs, paths, out_dir, kw, finished)
    return results


def worker_pool(jobs: int) -> ProcessPoolExecutor:
    """The batch's pool of ``jobs`` worker processes (see the module docstring); with the
    forkserver method its fork server is started here, deaf to Ctrl-C."""
    method = start_method()
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(_PRELOAD)   # only takes effect before the server starts
        _start_fork_server_ignoring_sigint()
    lp = max(1, default_jobs() // jobs)
    return ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init,
                               initargs=(lp, dict(os.environ)))


def _run_pool(jobs, paths, out_dir, kw, finished) -> None:
    pending = set(range(len(paths)))
    ex = worker_pool(jobs)
    crashed = False
    try:
        with sigint_deferred():
            futs = {ex.submit(render_one, paths[i], out_dir, **kw): i for i in sorted(pending)}
        left = set(futs)
        while left:
            ready, left = wait(left, return_when=FIRST_COMPLETED)
            for f in ready:
                try:
                    res = f.result()
                except BrokenProcessPool:
                    crashed = True
                    continue
                finished(futs[f], res)
                pending.discard(futs[f])
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
    if not crashed:
        return
    # A worker died (the driver crashed, the OOM killer): that breaks the whole pool and
    # does not say which scene did it. Render what is left one scene per process, so
    # only the culprit fails.
    from concurrent.futures import ThreadPoolExecutor

    def alone(i):
        one = worker_pool(1)
        try:
            return one.submit(render_one, paths[i], out_dir, **kw).result()
        except BrokenProcessPool:
            return {"scene": paths[i].stem, "path": str(paths[i]), "ok": False, "paths": [],
                    "error": "the worker process rendering it died; render it alone with "
                             "`glpipe render` to see why", "figures": None, "meta": {}}
        finally:
            one.shutdown(wait=True)

    with ThreadPoolExecutor(jobs) as threads:
        retry = {threads.submit(alone, i): i for i in sorted(pending)}
        for f in retry:
            finished(retry[f], f.result())


def _run_dask(client, paths, out_dir, kw, finished) -> None:
    from distributed import as_completed
    futs = client.map(_render_one_dask, [str(p) for p in paths], out_dir=str(out_dir), pure=False,
                      key=[f"glpipe-render-{p.stem}-{os.urandom(4).hex()}" for p in paths], **kw)
    index = {f.key: i for i, f in enumerate(futs)}
    try:
        for f in as_completed(futs):
            i = index[f.key]
            try:
                res = f.result()
            except Exception as e:   # the task itself died (worker lost, unpicklable, ...)
                res = {"scene": paths[i].stem, "path": str(paths[i]), "ok": False, "paths": [],
                       "error": f"dask task failed: {type(e).__name__}: {e}", "figures": None,
                       "meta": {}}
            finished(i, res)
    finally:
        client.cancel([f for f in futs if not f.done()])


# ----------------------------------------------------------------------- the command
def _client_for(args):
    """(client, cleanup) for --dask ADDRESS / --dask-local N, or (None, None)."""
    if not (args.dask or args.dask_local):
        return None, None
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise GlpipeError("--dask needs Dask distributed: pip install 'glpipe[dask]' "
                          "(or pip install 'dask[distributed]')") from None
    if args.dask_local:
        if args.dask_local < 1:
            raise UsageError(f"--dask-local needs at least 1 worker, got {args.dask_local}")
        cluster = LocalCluster(n_workers=args.dask_local, threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        client = Client(cluster)

        def cleanup():
            client.close()
            cluster.close()
        return client, cleanup
    try:
        client = Client(args.dask, timeout=30)
    except Exception as e:
        raise GlpipeError(f"cannot connect to the Dask scheduler at {args.dask}: {e}") from None
    return client, client.close


def cmd_batch(args) -> int:
    from glpipe.tools.camera_options import CameraOptions, given
    if args.cluster:
        if args.dask or args.dask_local:
            raise UsageError("--cluster replaces --dask and --dask-local: give one of them")
        if given(args):
            raise UsageError(f"{given(args)[0]} is not with --cluster: there each job has its own "
                             "cameras; give them in the --job-file (\"cameras\")")
        from glpipe.distributed import cmd_cluster
        return cmd_cluster(args)
    for opt, given in (("--job-file", args.job_file), ("--verify", args.verify is not None),
                       ("--resources", args.resources), ("--redo", args.redo)):
        if given:
            raise UsageError(f"{opt} needs --cluster ADDRESS or --cluster local:N")
    if not args.scenes:
        raise UsageError("glpipe batch: give the scene files to render")
    t0 = time.perf_counter()
    # the same camera options for every scene: their conflicts and the matrix file are usage
    # errors now, before any scene is rendered
    camera = CameraOptions.from_args(args)
    paths = [Path(p) for p in args.scenes]
    out = Path(args.output)
    progress = Progress(label="glpipe batch")
    client, cleanup = _client_for(args)
    try:
        results = render_batch(paths, out, size=args.size, backend=args.backend, jobs=args.jobs,
                               client=client, shaders=args.shaders, gl_backend=args.gl_backend,
                               on_result=progress, camera=camera)
    except KeyboardInterrupt:
        print("\nglpipe batch: interrupted", file=sys.stderr)
        return 130
    finally:
        if cleanup:
            cleanup()
    failed = [r for r in results if not r["ok"]]
    for r in results:
        f = r["figures"]
        if state(r) != "ERROR":
            figs = (f"  exact {100 * f['exact_fraction']:.3f}%  max diff {f['max_color_diff']}/255  "
                    f"coverage {f['coverage_a']} vs {f['coverage_b']}") if f else ""
            files = "" if f else " " + ", ".join(Path(p).name for p in r["paths"])
            print(f"{state(r):<6} {r['scene']:<24}{files}{figs}")
        else:
            first, *rest = r["error"].splitlines() or [""]
            print(f"ERROR  {r['scene']}: {first}")
            for line in rest:
                print(f"       {line}")
    where = (f"Dask ({args.dask or f'local cluster, {args.dask_local} workers'})" if client is not None
             else f"{min(args.jobs or default_jobs(), max(len(paths), 1))} process(es)")
    print(f"rendered {len(results) - len(failed)} of {len(results)} scenes into {out}/ "
          f"in {time.perf_counter() - t0:.2f} s with {where}"
          + (f"; {len(failed)} failed" if failed else ""))
    return 1 if failed else 0


def add_parser(sub, size_type, shaders_opt, parents=(), output_dir=str, jobs_type=int) -> None:
    import argparse

    class BackendAction(argparse.Action):
        """--backend (and --gl-backend, its old name): gl, egl or osmesa choose the GL
        library, reference the NumPy renderer, both adds the reference and the comparison
        to the GL render, so `--backend both --backend osmesa` compares OSMesa with the
        reference. Sets args.backend (gl, reference, both) and args.gl_backend."""

        def __call__(self, parser, ns, value, option_string=None):
            if value in GL_BACKENDS:
                ns.gl_backend = value
                if ns.backend != "both":
                    ns.backend = "gl"
            else:
                ns.backend = value

    b = sub.add_parser("batch", parents=list(parents),
                       help="render many scene files in parallel (one GL context per core)",
                       description="Render many scene files in parallel, one process and GL "
                                   "context per core.")
    b.add_argument("scenes", nargs="*", metavar="SCENE",
                   help="scene files (.toml), or mesh files on their own (.obj, .ply, .stl, .off, .glb, "
                        ".gltf), framed as glpipe render frames them; with --cluster, each is one job "
                        "of its own camera (beside --job-file's)")
    b.add_argument("-o", "--output", required=True, metavar="DIR", type=output_dir,
                   help="where the PNGs go")
    b.add_argument("--size", type=size_type, metavar="WxH",
                   help="image size in pixels, width x height (default: each scene's own)")
    b.add_argument("--backend", "--gl-backend", action=BackendAction,
                   choices=GL_BACKENDS + ("reference", "both"),
                   help="gl (EGL, or $GLPIPE_BACKEND), egl, osmesa: SCENE.png from that GL "
                        "library; reference: SCENE.png from the NumPy renderer; both: "
                        "SCENE.gl.png, SCENE.reference.png, SCENE.diff.png and the comparison "
                        "(with a GL library named too, as in --backend both --backend osmesa). "
                        "--gl-backend is the old name")
    b.set_defaults(backend="gl", gl_backend="gl")
    b.add_argument("-j", "--jobs", type=jobs_type, metavar="N",
                   help=f"worker processes (default: one per core, here {default_jobs()})")
    d = b.add_mutually_exclusive_group()
    d.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS "
                   "(workers must see the scene files and DIR at the same paths)")
    d.add_argument("--dask-local", type=jobs_type, metavar="N", help="run on a local Dask cluster of N "
                   "worker processes")
    c = b.add_argument_group("jobs on a Dask cluster (docs/distributed.md)")
    c.add_argument("--cluster", metavar="ADDRESS", help="submit jobs to the Dask scheduler at ADDRESS, "
                   "or to a local cluster of N worker processes (local:N); writes DIR/manifest.jsonl "
                   "and skips the jobs it records as done")
    c.add_argument("--job-file", metavar="FILE", help="JSON lines, one job each: scene, output, cameras, "
                   "size, backend, passes, samples, shaders, id (with --cluster)")
    c.add_argument("--verify", nargs="?", const="all", metavar="N|all", help="after the run, re-render N "
                   "finished jobs (or all) with the reference on the cluster and report disagreements")
    c.add_argument("--resources", metavar="NAME=N", help="worker resources each job needs, as GPU=1 "
                   "(workers started with --resources GPU=1)")
    c.add_argument("--redo", action="store_true", help="render every job again, even those the "
                   "manifest records as done")
    shaders_opt(b)
    from glpipe.tools import camera_options
    camera_options.add_options(b, "Applied to every scene of the batch alike (what they do not give stays "
                                  "each scene's own); a camera they make wrong for one scene fails that "
                                  "scene; not with --cluster")
    b.set_defaults(func=cmd_batch)
