"""One frame on every core: per-fragment work run over slices in a private thread pool.

NumPy releases the GIL inside its loops, so threads running the same whole-array code on
disjoint slices of the fragments use several cores. Only work whose result per element
does not depend on the other elements is split (interpolation, shading, texturing: each
visible fragment writes its own pixel), so the image is bit for bit the single-threaded
one; the depth resolve, whose ties go by draw order, stays on the calling thread.

GLPIPE_REFERENCE_THREADS sets the number of slices (default ``os.cpu_count()``; 1 runs
everything on the calling thread, as before). The pool is this module's own, created on
first use, and its workers never wait on it: the calling thread runs the first slice
itself and then waits for the others, which are plain NumPy work, so renders from many
threads at once (or from another pool's workers) share it without deadlock; a slice
that itself asks for slices (a render from inside a worker) runs them inline.
"""
from __future__ import annotations

import contextvars
import os
import threading
from concurrent.futures import ThreadPoolExecutor

from glpipe.errors import UsageError

THREADS_ENV = "GLPIPE_REFERENCE_THREADS"
# Below this many elements per slice, handing a slice to another thread costs more than
# it saves (a few tens of microseconds against ~1 ns per element and pass).
MIN_PER_SLICE = 1 << 15
# Slice bounds are multiples of this, so every slice of a float32/int64 array starts on the
# same alignment as the whole array's (NumPy's SIMD loops then take the same path).
ALIGN = 1024

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_local = threading.local()


def threads() -> int:
    """How many slices per-fragment work is cut into (GLPIPE_REFERENCE_THREADS)."""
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


def bounds(n: int, parts: int | None = None) -> list[tuple[int, int]]:
    """0..n cut into at most ``parts`` (default ``threads()``) slices of at least
    MIN_PER_SLICE elements, their bounds multiples of ALIGN."""
    parts = threads() if parts is None else parts
    parts = max(1, min(parts, n // MIN_PER_SLICE))
    if parts == 1 or getattr(_local, "worker", False):
        return [(0, n)]
    step = -(-n // parts)
    step = -(-step // ALIGN) * ALIGN
    return [(a, min(a + step, n)) for a in range(0, n, step)]


def run_slices(fn, cuts: list[tuple[int, int]]) -> list:
    """fn(a, b) for each slice in ``cuts``, the first on the calling thread, the others in
    the pool (with the caller's context: NumPy's errstate); results in slice order. Every
    slice has finished when it returns; the first exception raised is re-raised."""
    if len(cuts) <= 1 or getattr(_local, "worker", False):
        return [fn(a, b) for a, b in cuts]
    pool = _get_pool()
    futures = [pool.submit(contextvars.copy_context().run, _in_worker, fn, a, b) for a, b in cuts[1:]]
    results, error = [], None
    try:
        results.append(fn(*cuts[0]))
    except BaseException as exc:       # the others still finish before this returns
        error = exc
    for fut in futures:
        try:
            results.append(fut.result())
        except BaseException as exc:
            error = error or exc
    if error is not None:
        raise error
    return results


def map_slices(fn, n: int) -> list:
    """fn(a, b) over 0..n cut by ``bounds``; results in slice order."""
    return run_slices(fn, bounds(n))


def run_blocks(fn, blocks: list) -> None:
    """fn(*block) for every block, the blocks dealt in contiguous groups to the threads
    (blocks small enough that their temporaries stay in cache: each must write only what
    no other block writes)."""
    k = 1 if getattr(_local, "worker", False) else min(threads(), len(blocks))
    if k <= 1:
        for block in blocks:
            fn(*block)
        return
    cuts = [(len(blocks) * j // k, len(blocks) * (j + 1) // k) for j in range(k)]

    def group(g0, g1):
        for block in blocks[g0:g1]:
            fn(*block)

    run_slices(group, [c for c in cuts if c[1] > c[0]])


def fragment_blocks(n: int, size: int) -> list[tuple[int, int]]:
    """0..n in blocks of ``size``."""
    return [(a, min(a + size, n)) for a in range(0, n, size)]
