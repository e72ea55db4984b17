"""One frame on every core: per-fragment work run in blocks over a private thread pool.

NumPy releases the GIL inside its loops, so threads running the same whole-array code on
disjoint blocks use several cores. Only work whose result per element does not depend on
the other elements is split, so the image is bit for bit the single-threaded one: the
vertex stage by blocks of vertices and the set-up and spans by blocks of triangles
(``map_blocks``, results concatenated in draw order), and the fragments by row bands of
the image (``render.row_bands``): a pixel's fragments are all in one band, and the depth
test of keys (``depth.resolve_keys``) gives the same winner whatever the order of them.

GLPIPE_REFERENCE_THREADS sets the number of threads (default ``os.cpu_count()``; 1 runs
everything on the calling thread). The pool is this module's own, created on first use,
and its workers never wait on it: the calling thread works through the blocks itself
beside them and then waits only for blocks already running, which are plain NumPy work,
so renders from many threads at once (or from another pool's workers) share it without
deadlock; a block that itself asks for blocks runs them inline.
"""
from __future__ import annotations

import contextvars
import os
import threading
from concurrent.futures import ThreadPoolExecutor

from glpipe.errors import UsageError

THREADS_ENV = "GLPIPE_REFERENCE_THREADS"
# Fragments per block of ``run_blocks``: small enough that a block's temporaries (tens of
# arrays of this many values) stay in the cache, so the whole-array passes cost a third
# less than over a million fragments (measured at 2048², Phong + texture, one thread),
# large enough that the per-call work (Python, a block's triangles' planes) stays small.
BLOCK_FRAGMENTS = 1 << 16
# Blocks of a row band run beside other threads (``shared``) are this many times
# BLOCK_FRAGMENTS: a NumPy call that finds the GIL taken sleeps until it is handed over,
# and a sleep and a wake-up cost ~60 µs of CPU on the 2-vCPU VM measured (perf: the
# scheduler's wake-up and context switch), so half as many calls, each twice as long, pay
# for the temporaries that no longer stay in the cache: voluntary switches per frame
# 870 -> 250 at 1k 2048² Gouraud, 2 threads 1.06x -> 1.29x at 1k 1024² Gouraud
# (benchmarks/reference_threads.py); 3x lost more to cache misses than it saved (100k
# triangles at 2048²: 1.37x -> 1.07x).
SHARED_BLOCK_FACTOR = 2
# Fewer blocks than this run on the calling thread alone: waking the pool for a small piece
# cost more than it gave (1k triangles at 512², ~2 blocks: 26 -> 36 ms with 2 threads on a
# loaded 2-core machine, benchmarks/reference_threads.py); the order of the work, and so
# the image, is the same either way.
MIN_BLOCKS_FOR_THREADS = 4

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_local = threading.local()


# Set by ``reference.processes`` while the calling process draws its band of a frame beside
# worker processes: each process on its own core, with one thread.
THREADS_OVERRIDE: contextvars.ContextVar = contextvars.ContextVar("glpipe_reference_threads", default=None)


def threads() -> int:
    """How many threads work on one frame's blocks (GLPIPE_REFERENCE_THREADS)."""
    override = THREADS_OVERRIDE.get()
    if override is not None:
        return override
    text = os.environ.get(THREADS_ENV, "").strip()
    if not text:
        return max(os.cpu_count() or 1, 1)
    if not text.isdigit() or int(text) < 1:
        raise UsageError(f"{THREADS_ENV}={text!r}: give a whole number of threads >= 1 "
                         "(1 renders on the calling thread only)")
    return int(text)


def _get_pool() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=max(os.cpu_count() or 1, 2),
                                       thread_name_prefix="glpipe-reference")
        return _pool


def _forget_pool_in_child():
    """A forked child has the pool object but none of its threads: work handed to it would
    never run. The child makes its own on first use."""
    global _pool, _pool_lock
    _pool, _pool_lock = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def _in_worker(fn, a, b):
    _local.worker = True
    try:
        return fn(a, b)
    finally:
        _local.worker = False


def shared() -> bool:
    """Whether the calling thread is running a block of ``run_blocks`` beside other threads:
    a NumPy call that holds the GIL throughout (np.repeat, ufunc.at, a cumsum that casts)
    then stalls them, and a variant that releases it is worth some more work."""
    return getattr(_local, "worker", False)


def run_blocks(fn, blocks: list) -> None:
    """fn(*block) for every block, each block run once by whichever thread takes it next:
    the calling thread and up to threads() - 1 pool workers take blocks from a shared count
    until none is left (blocks small enough that their temporaries stay in the cache; each
    must write only what no other block writes). A worker the system has not scheduled yet
    leaves its blocks to the others, and one that never started is cancelled, so a loaded
    machine costs waiting for at most one block per worker."""
    small = len(blocks) < MIN_BLOCKS_FOR_THREADS
    k = 1 if small or getattr(_local, "worker", False) else min(threads(), len(blocks))
    if k <= 1:
        for block in blocks:
            fn(*block)
        return
    lock = threading.Lock()
    state = {"next": 0}
    n = len(blocks)

    def take() -> int:
        with lock:
            i = state["next"]
            state["next"] = i + 1 if i < n else n
            return i

    def loop(_a=None, _b=None):
        try:
            while (i := take()) < n:
                fn(*blocks[i])
        except BaseException:
            with lock:
                state["next"] = n          # the others stop after their current block
            raise

    pool = _get_pool()
    futures = [pool.submit(contextvars.copy_context().run, _in_worker, loop, None, None)
               for _ in range(k - 1)]
    error = None
    try:
        _in_worker(loop, None, None)      # blocks that ask for blocks run them inline here too
    except BaseException as exc:
        error = exc
    for fut in futures:
        if fut.cancel():
            continue
        try:
            fut.result()
        except BaseException as exc:
            error = error or exc
    if error is not None:
        raise error


def fragment_blocks(n: int, size: int) -> list[tuple[int, int]]:
    """0..n in blocks of ``size``."""
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def map_blocks(fn, n: int, size: int) -> list:
    """[fn(a, b) for each block a..b of 0..n of ``size``], in block order, the blocks run
    over the threads as ``run_blocks`` runs them: for per-element work (a vertex, a triangle)
    the blocks' results concatenated in this order are the single-threaded arrays."""
    blocks = fragment_blocks(n, size)
    if n < MIN_BLOCKS_FOR_THREADS * size:
        # fewer than that many full blocks, on this thread: the 100k-triangle sphere's set-up
        # (3.1 blocks of 2^15) took 0.96x one thread's time on two (its calls wait for the GIL)
        return [fn(a, b) for a, b in blocks]
    results = [None] * len(blocks)

    def one(i, _unused):
        a, b = blocks[i]
        results[i] = fn(a, b)

    run_blocks(one, [(i, None) for i in range(len(blocks))])
    return results
