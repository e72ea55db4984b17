"""Rendering from 4 threads: glpipe's design (one context per backend, shared, a render holds
its lock and binds it to its thread for the render) against one context per thread.

    .venv/bin/python benchmarks/threads.py              # egl and osmesa, 64² and 512²
    .venv/bin/python benchmarks/threads.py --repeat 9

Two scenes drawn alternately, per row (one process per backend and size; the designs run
interleaved, round after round, so load from other processes hits them alike):
  1 thread, held   the main thread holds the context (make_current): no bind per render
  1 thread         glpipe.render: each render binds and releases the shared context
  4 threads, lock  glpipe.render from a pool of 4 threads (the shared context)
  4 thr., own ctx  the same pool, each thread drawing on a context of its own (create_context)
Each cell: renders per second (median of the rounds) and the process's CPU time per render
(median). ``own ctx MB`` is what the 4 contexts of their own added to the resident memory
(their llvmpipe contexts, programs, buffers). Every image is checked bit-identical to the
single-threaded one.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DESIGNS = (("held", "1 thread, held"), ("bind", "1 thread"), ("lock", "4 threads, lock"),
           ("own", "4 thr., own ctx"))


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _child(backend: str, size: int, n: int, repeat: int) -> dict:
    import numpy as np
    import glpipe
    from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene
    from glpipe.gl import context as C
    from glpipe.gl.renderer import render
    from glpipe.scene import primitives

    def scene(i):
        return Scene(objects=[Object(primitives.torus(48, 32), MATERIAL_PRESETS["shiny"], shading="phong"),
                              Object(primitives.sphere(32, 16), MATERIAL_PRESETS["plastic"], shading="gouraud")],
                     lights=[Light(position=(2, 3, 4))], camera=Camera(eye=(0, 1 + i, 3)))
    scenes = [scene(0), scene(1)]
    expected = [glpipe.render(s, size, size, backend=backend).color for s in scenes]
    gl = C.get_context(backend)
    local = threading.local()

    def shared(k):
        return np.array_equal(glpipe.render(scenes[k % 2], size, size, backend=backend).color, expected[k % 2])

    def own(k):
        if not hasattr(local, "gl"):
            local.gl = C.create_context(backend)
        return np.array_equal(render(scenes[k % 2], size, size, context=local.gl).color, expected[k % 2])

    pool_lock, pool_own = ThreadPoolExecutor(4), ThreadPoolExecutor(4)
    list(pool_lock.map(shared, range(16)))
    rss = _rss_mb()
    list(pool_own.map(own, range(16)))               # every thread's context made and warm
    own_mb = _rss_mb() - rss

    def run(design):
        if design == "held":
            gl.make_current()
            try:
                return all(shared(k) for k in range(n))
            finally:
                gl.release_current()
        if design == "bind":
            return all(shared(k) for k in range(n))
        return all((pool_lock if design == "lock" else pool_own).map(shared if design == "lock" else own,
                                                                      range(n)))

    rates = {d: [] for d, _ in DESIGNS}
    cpu_ms = {d: [] for d, _ in DESIGNS}
    ok = True
    for _ in range(repeat):
        for d, _label in DESIGNS:
            t, c = time.perf_counter(), _cpu()
            ok &= run(d)
            rates[d].append(n / (time.perf_counter() - t))
            cpu_ms[d].append((_cpu() - c) / n * 1e3)
    return {"rate": {d: statistics.median(v) for d, v in rates.items()},
            "cpu_ms": {d: statistics.median(v) for d, v in cpu_ms.items()},
            "own_ctx_mb": own_mb, "identical": bool(ok)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        backend, size, n, repeat = a.child
        print(json.dumps(_child(backend, int(size), int(n), int(repeat))))
        return
    print("renders/s and CPU ms per render (medians of the rounds)")
    print(f"{'backend':8} {'size':>5} " + " ".join(f"{label:>17}" for _, label in DESIGNS)
          + "  own ctx MB  identical")
    for backend in ("egl", "osmesa"):
        for size, n in ((64, 200), (512, 40)):
            out = subprocess.run([sys.executable, __file__, "--child", backend, str(size), str(n), str(a.repeat)],
                                 cwd=ROOT, capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            cells = [f"{r['rate'][d]:5.0f}/s {r['cpu_ms'][d]:5.2f}ms" for d, _ in DESIGNS]
            print(f"{backend:8} {size:>4}² " + " ".join(f"{c:>17}" for c in cells)
                  + f"  {r['own_ctx_mb']:+9.0f}  {r['identical']}", flush=True)


if __name__ == "__main__":
    main()
