"""One frame on every core: row bands of a single-sample frame drawn in worker processes.

Threads over row bands (``reference.parallel``) give 1.1-1.3x on two cores: much of a band's
NumPy work holds the GIL. Here a frame big enough to pay (``MIN_PIXELS``) is cut into bands
of whole rows, one per process; the calling process draws the first band and each worker
process one other, each on one thread, with ``rasterize.ROW_BAND`` set so that the set-up
keeps only that band's rows (``render.draw_frame``: the same code draws a band and a whole
frame). A worker copies its band's packed colour and depth keys into a shared buffer (an
mmap of a file in /dev/shm), the calling process copies them into its frame buffer and
resolves it as it resolves a frame drawn by one process.

Why the bits are those of one process: every value of a vertex and of a set-up triangle is
its own (not of its neighbours), the spans of a row come from the triangle's integer edge
functions at that row, a pixel's fragments are all in one band, and a pixel's depth test
(keys: depth and primitive order) and blending (``reference.blend``: in primitive order per
pixel) read that pixel's fragments only. Bands start at even rows, so a texture's 2x2 quad
(its level of detail) is never split. Not banded (drawn by one process, as before): MSAA
(``reference.msaa`` has its own sample buffers), renders with passes, and the CPU model of
edited GLSL.

Each band repeats the vertex stage and the set-up of the triangles near it; that is the
cost the threshold pays for.

Workers are ``python -c WORKER_COMMAND`` children started with ``subprocess``
(fork + exec: nothing of this process's threads, a GL driver's included, is inherited, and
the main script is not imported again as ``multiprocessing``'s spawn and forkserver do),
kept for the process's lifetime and started on the first frame that wants them: that frame
and the next ones, until they are up, are drawn by one process. The draw state (the scene,
its textures' arrays) is pickled once per frame and sent to every worker.

GLPIPE_REFERENCE_PROCESSES: how many processes draw one frame; unset or 1 (the default), one
process, as before. Opt-in because on the 2-core machine measured, shared with other work
(75 % of its cores busy), banded frames were slower (0.49-0.89x, benchmarks/
reference_processes.py): a band waits for the slowest process, and at 512² a band repeats
most of the frame's per-vertex and set-up work (its CPU 0.8-0.97 of the whole frame's on one
thread). On the same machine nearly idle, banded 2048² frames measured 1.08-1.32x of one
process's (its threads), a 1920x1080 triangle soup 1.95x, a textured 4096² plane 1.71x: turn
it on where cores are free (docs/reference-processes.md).
"""
from __future__ import annotations

import atexit
import os
import pickle
import select
import subprocess
import sys
import tempfile
import threading
import time
import mmap
from pathlib import Path

import numpy as np

from glpipe.errors import BackendError, UsageError

PROCESSES_ENV = "GLPIPE_REFERENCE_PROCESSES"
# Frames with fewer pixels than this (about 1920x1080) are drawn by one process: below it the
# repeated vertex stage and set-up leave a band most of the frame's work, and with two free
# cores a banded 1024² frame measured 0.90-0.95x of one process's (its threads), a 2048² one
# 1.08-1.32x, a 1920x1080 triangle soup 1.95x (benchmarks/reference_processes.py,
# docs/reference-processes.md).
MIN_PIXELS = 2_000_000

# What a worker process runs (not ``-m``: the package imports this module before runpy would
# run it a second time as __main__).
WORKER_COMMAND = "from glpipe.reference.processes import worker_main; worker_main()"

# (y0, y1, CPU seconds) of each band of the last frame drawn over processes, this process's
# first: for benchmarks (the critical path of a frame on free cores is the longest band)
last_bands: list = []
_lock = threading.Lock()
_workers: list | None = None
_shared = None          # (path, mmap, n_pixels) of the buffer the workers write their bands into


def processes() -> int:
    """How many processes draw one frame (GLPIPE_REFERENCE_PROCESSES; default 1: opt-in, see
    the module's note)."""
    text = os.environ.get(PROCESSES_ENV, "").strip()
    if not text:
        return 1
    if not text.isdigit() or int(text) < 1:
        raise UsageError(f"{PROCESSES_ENV}={text!r}: give a whole number of processes >= 1 "
                         "(1 draws every frame in the calling process)")
    return int(text)


def wanted(width: int, height: int) -> bool:
    """Whether a width x height single-sample frame is drawn in bands over processes: big
    enough (MIN_PIXELS), more than one process asked for, at least two rows per band."""
    k = processes()
    return k > 1 and width * height >= MIN_PIXELS and height >= 2 * k


def bands(height: int, k: int) -> list[tuple[int, int]]:
    """Rows 0..height in k bands (y0, y1) about equal, each starting at an even row (a 2x2
    quad of pixels is in one band)."""
    cuts = [0] + [2 * ((height * i // k) // 2) for i in range(1, k)] + [height]
    return [(a, b) for a, b in zip(cuts, cuts[1:]) if b > a]


def draw_band(fb, prep, scene, depth_only: bool, y0: int, y1: int, timings: dict) -> None:
    """Draw rows y0..y1 of a frame into ``fb`` (a ``render.FrameBuffer`` of the whole frame)
    on this thread: ``render.draw_frame`` with the set-up keeping those rows only."""
    from . import parallel, rasterize
    from .render import draw_frame
    band = rasterize.ROW_BAND.set((y0, y1))
    one = parallel.THREADS_OVERRIDE.set(1)
    try:
        draw_frame(fb, prep, scene, depth_only, None, timings)
    finally:
        parallel.THREADS_OVERRIDE.reset(one)
        rasterize.ROW_BAND.reset(band)


class _Worker:
    def __init__(self):
        root = Path(__file__).resolve().parents[1]      # the folder that holds glpipe/
        env = dict(os.environ, **{PROCESSES_ENV: "1", "GLPIPE_REFERENCE_THREADS": "1"})
        env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER_COMMAND], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True)
        self.ready = False

    def poll_ready(self, wait: bool) -> bool:
        """Whether the worker has started (it writes one b'R' when its imports are done)."""
        if not self.ready and (wait or select.select([self.proc.stdout], [], [], 0)[0]):
            if self.proc.stdout.read(1) != b"R":
                raise BackendError(f"a reference worker process (pid {self.proc.pid}) exited while starting "
                                   f"(code {self.proc.poll()}); set {PROCESSES_ENV}=1 to draw in one process")
            self.ready = True
        return self.ready

    def send(self, message) -> None:
        try:
            pickle.dump(message, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()
        except OSError:
            raise BackendError(f"a reference worker process (pid {self.proc.pid}) has exited (code "
                               f"{self.proc.wait()}); the next frame starts a new one ({PROCESSES_ENV}=1: "
                               "draw in one process)") from None

    def receive(self):
        try:
            return pickle.load(self.proc.stdout)
        except EOFError:
            raise BackendError(f"a reference worker process (pid {self.proc.pid}) exited mid-frame "
                               f"(code {self.proc.wait()}); the next frame starts a new one ({PROCESSES_ENV}=1: draw in one "
                               "process)") from None

    def close(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()


def start(k: int | None = None, wait: bool = False) -> bool:
    """Start the worker processes for frames over k processes (default ``processes()``), if
    not running; with ``wait``, until they are up. Returns whether they are up."""
    global _workers
    k = processes() if k is None else k
    with _lock:
        return _start(k, wait)


def _start(k: int, wait: bool) -> bool:
    global _workers
    if _workers is not None and len(_workers) != k - 1:
        _stop()
    if _workers is None:
        _workers = [_Worker() for _ in range(k - 1)]
    try:
        return all([w.poll_ready(wait) for w in _workers])
    except BackendError:
        _stop()
        raise


def _stop() -> None:
    global _workers
    for w in _workers or ():
        w.close()
    _workers = None


def _shared_buffer(n: int):
    """The shared buffer for frames of n pixels: int64 depth keys (n), then uint32 colour (n)."""
    global _shared
    if _shared is None or _shared[2] < n:
        _drop_shared()
        fd, path = tempfile.mkstemp(prefix="glpipe-frame-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        try:
            os.ftruncate(fd, 12 * n)
            _shared = (path, mmap.mmap(fd, 12 * n), n)
        finally:
            os.close(fd)
    return _shared


def _drop_shared() -> None:
    global _shared
    if _shared is not None:
        path, buf, _ = _shared
        buf.close()
        try:
            os.unlink(path)
        except OSError:
            pass
        _shared = None


def _views(buf, n_buffer: int, n: int):
    keys = np.frombuffer(buf, np.int64, n)
    rgba = np.frombuffer(buf, np.uint32, n, offset=8 * n_buffer)
    return keys, rgba


def draw_frame_in_bands(scene, prep, depth_only: bool, timings: dict):
    """The frame buffer (``render.FrameBuffer``) of ``prep``'s frame, drawn in row bands over
    the processes; by this process alone while the workers are starting, or while another
    thread of this process has them."""
    from .render import FrameBuffer, draw_frame
    k = processes()
    if not _lock.acquire(blocking=False):
        fb = FrameBuffer(prep)
        draw_frame(fb, prep, scene, depth_only, None, timings)
        return fb
    try:
        if not _start(k, wait=False):
            fb = FrameBuffer(prep)
            draw_frame(fb, prep, scene, depth_only, None, timings)
            return fb
        rows = bands(prep.height, k)
        w, n = prep.width, prep.width * prep.height
        # this process clears its own band only: the others' pixels are copied in
        fb = FrameBuffer(prep, clear=(rows[0][0] * w, rows[0][1] * w))
        path, buf, n_buffer = _shared_buffer(n)
        payload = pickle.dumps((scene, prep.width, prep.height, depth_only), protocol=pickle.HIGHEST_PROTOCOL)
        busy = []
        try:
            for worker, (y0, y1) in zip(_workers, rows[1:]):
                worker.send((payload, y0, y1, path, n_buffer))
                busy.append((worker, y0, y1))
        except BackendError:
            _stop()
            raise
        error = None
        c = time.process_time()
        try:
            draw_band(fb, prep, scene, depth_only, *rows[0], timings)
        except BaseException as exc:       # the workers' answers are read all the same
            error = exc
        cpu = [(*rows[0], time.process_time() - c)]
        t = time.perf_counter()
        keys, rgba = _views(buf, n_buffer, n)
        try:
            answers = [worker.receive() for worker, _, _ in busy]
        except BaseException:
            # interrupted, or a worker gone: answers left unread would be taken for the next
            # frame's, so the workers are ended (the next frame starts new ones)
            del keys, rgba
            _stop()
            raise
        for (worker, y0, y1), (status, value) in zip(busy, answers):
            if status != "ok":
                error = error or value
                continue
            cpu.append((y0, y1, value))
            a, b = y0 * w, y1 * w
            fb.depth.keys[a:b] = keys[a:b]
            fb.rgba[a:b] = rgba[a:b]
        del keys, rgba
        # the wait for the other bands and their copy, beside the stages of this one's
        timings["bands"] = timings.get("bands", 0.0) + time.perf_counter() - t
        if error is not None:
            raise error
        last_bands[:] = cpu
        return fb
    finally:
        _lock.release()


def worker_pids() -> list[int]:
    """The process ids of the running workers."""
    return [w.proc.pid for w in _workers or ()]


def worker_cpu_seconds() -> float:
    """CPU seconds the running worker processes have used (/proc/PID/stat; 0 without /proc):
    for benchmarks, which count a frame's CPU in every process."""
    total = 0.0
    for w in _workers or ():
        try:
            with open(f"/proc/{w.proc.pid}/stat", encoding="ascii") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            pass
    return total


def stop() -> None:
    """End the worker processes and drop the shared buffer (at exit, or to start afresh)."""
    with _lock:
        _stop()
        _drop_shared()


def _forget_in_child() -> None:
    """A forked child must not talk to its parent's workers nor unlink its buffer."""
    global _workers, _shared, _lock
    _workers, _shared, _lock = None, None, threading.Lock()


atexit.register(stop)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)


def worker_main() -> None:
    """A worker's loop: (payload, y0, y1, path, n_buffer) in on stdin, the band drawn and
    copied into the shared buffer, ("ok", the band's CPU seconds) or ("error", exception) out on stdout."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)            # a print anywhere must not corrupt the answers
    inp = sys.stdin.buffer
    from glpipe.scene.prepare import prepare
    from .memory import tune_allocator
    from .render import FrameBuffer
    tune_allocator()
    out.write(b"R")
    out.flush()
    mapped = {}
    last = (None, None)
    while True:
        try:
            payload, y0, y1, path, n_buffer = pickle.load(inp)
        except EOFError:
            return
        try:
            if payload != last[0]:
                # the scene of the last frame again (an animation's frames, a benchmark's):
                # the same objects, so the caches keyed by them (the vertex input, the
                # prepared draws, textures) serve it as they serve the calling process
                last = (payload, pickle.loads(payload))
            del payload
            scene, width, height, depth_only = last[1]
            prep = prepare(scene, width, height, depth_only)
            fb = FrameBuffer(prep, clear=(y0 * width, y1 * width))
            c = time.process_time()
            draw_band(fb, prep, scene, depth_only, y0, y1, {})
            if path not in mapped:
                for old in mapped.values():
                    old.close()
                with open(path, "r+b") as f:
                    mapped = {path: mmap.mmap(f.fileno(), 12 * n_buffer)}
            keys, rgba = _views(mapped[path], n_buffer, width * height)
            a, b = y0 * width, y1 * width
            keys[a:b] = fb.depth.keys[a:b]
            rgba[a:b] = fb.rgba[a:b]
            del keys, rgba, fb
            answer = ("ok", time.process_time() - c)
        except BaseException as exc:   # sent to the calling process, which raises it
            try:
                pickle.dumps(exc)
                answer = ("error", exc)
            except Exception:
                answer = ("error", BackendError(f"a reference worker process failed: {exc!r}"))
        pickle.dump(answer, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()
