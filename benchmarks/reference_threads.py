"""The reference renderer on one thread against several (GLPIPE_REFERENCE_THREADS), beside GL.

For each row (benchmark scene of run.py: mesh, size, shading) it renders with the reference
on 1 and on N threads, frames interleaved (1 N 1 N ...) in one process so load from other
processes hits both alike, and GL in the same process: median wall and CPU ms per frame,
the speed-up, the CPU the N threads spend over one thread's (GIL hand-offs cost CPU: a thread
waiting for the interpreter sleeps and is woken), their voluntary context switches per frame
(getrusage ru_nvcsw, mostly those hand-offs), ref/GL, whether the N-thread image equals the
1-thread one bit for bit, and the share of a core other processes used meanwhile
(/proc/stat; a speed-up needs a free core, so rows where it is high are not a measure).

    python benchmarks/reference_threads.py                       # default rows, N = CPU count
    python benchmarks/reference_threads.py --threads 4 sphere-1k:2048:textured sphere-100k:512:gouraud
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import SPHERES, build_scene, texture_of  # noqa: E402

ROWS = ["sphere-1k:512:gouraud", "sphere-100k:512:gouraud", "sphere-100k:512:textured",
        "sphere-1k:2048:gouraud", "sphere-1k:2048:phong", "sphere-1k:2048:textured"]


def busy_seconds() -> float:
    """CPU seconds every process has used so far (all cores, /proc/stat: not idle, not iowait);
    0 where there is no /proc/stat."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            ticks = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0.0
    return (sum(ticks[:8]) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rows", nargs="*", help="mesh:size:shading (meshes: %s)" % ", ".join(SPHERES))
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--frames", type=int, default=5, help="reference frames per thread count")
    args = ap.parse_args()
    import glpipe
    from glpipe.reference import parallel
    from glpipe.scene.primitives import sphere

    def ref(scene, size, threads):
        os.environ[parallel.THREADS_ENV] = str(threads)
        b, v = busy_seconds(), resource.getrusage(resource.RUSAGE_SELF).ru_nvcsw
        c, t = time.process_time(), time.perf_counter()
        frame = glpipe.render(scene, size, size, backend="reference")
        w, c = time.perf_counter() - t, time.process_time() - c
        other = max(busy_seconds() - b - c, 0.0)
        return w, c, resource.getrusage(resource.RUSAGE_SELF).ru_nvcsw - v, other, frame

    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; {os.cpu_count()} CPUs; "
          f"N = {args.threads}")
    print("| row | GL ms | ref 1 thread: wall / CPU ms | ref N threads: wall / CPU ms | speed-up | "
          "CPU N/1 | switches/frame (N) | ref/GL (N) | same bits | other processes |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in args.rows or ROWS:
        label, size, shading = row.split(":")
        size = int(size)
        base, tex = texture_of(shading)
        scene = build_scene(sphere(*SPHERES[label]), "sphere", base, tex)
        glpipe.render(scene, size, size, backend="gl")
        gl = []
        for _ in range(7):
            t = time.perf_counter()
            glpipe.render(scene, size, size, backend="gl")
            gl.append(time.perf_counter() - t)
        one, many, same = [], [], True
        ref(scene, size, 1)
        ref(scene, size, args.threads)
        other = wall = 0.0
        for _ in range(args.frames):
            w1, c1, _, o1, f1 = ref(scene, size, 1)
            wn, cn, sn, on, fn = ref(scene, size, args.threads)
            one.append((w1, c1))
            many.append((wn, cn, sn))
            other, wall = other + o1 + on, wall + w1 + wn
            same &= np.array_equal(f1.color, fn.color) and np.array_equal(f1.depth, fn.depth)
        g = statistics.median(gl) * 1e3
        w1, c1 = (statistics.median(v) * 1e3 for v in zip(*one))
        wn, cn = (statistics.median(v) * 1e3 for v in list(zip(*many))[:2])
        sn = statistics.median(v[2] for v in many)
        print(f"| {label} {size}² {shading} | {g:.1f} | {w1:.0f} / {c1:.0f} | {wn:.0f} / {cn:.0f} | "
              f"{w1 / wn:.2f}x | {cn / c1:.2f} | {sn:.0f} | {wn / g:.1f} | {'yes' if same else 'NO'} | "
              f"{other / wall:.0%} of a core |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
