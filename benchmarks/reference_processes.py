"""The reference renderer in one process against row bands over N processes
(GLPIPE_REFERENCE_PROCESSES, reference/processes.py), beside GL.

For each row (benchmark scene of run.py: mesh, size, shading) it renders with the reference
in 1 process (its threads as GLPIPE_REFERENCE_THREADS says, default the CPU count: today's
renderer) and over N processes, frames interleaved (1 N 1 N ...) in one run so load from
other processes hits both alike, and GL in the same process: median wall ms per frame, the
speed-up, the CPU they spend (every process's: the workers' from /proc) and its ratio (the
work a band repeats: the vertex stage, the set-up near it, the hand-offs), ref/GL, whether the N-process image equals the 1-process one bit for bit, whether
the frame took the banded path (a frame under processes.MIN_PIXELS does not: its two columns
time the same code), and the share of the machine's cores other processes used meanwhile
(/proc/stat; a speed-up needs a free core, so rows where it is high are not a measure).
Beside them, what load does not blur: the CPU of a 1-process, 1-thread frame over that of
the frame's longest band (the band's CPU in its own process, process_time; reference.processes
.last_bands), the speed-up on free cores less the hand-offs (the wall includes those).

    python benchmarks/reference_processes.py                          # default rows, N = CPU count
    python benchmarks/reference_processes.py --min-pixels 0 sphere-1k:256:gouraud   # where it pays
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_threads import busy_seconds  # noqa: E402
from run import SPHERES, build_scene, texture_of  # noqa: E402

ROWS = ["sphere-1k:128:gouraud", "sphere-1k:256:gouraud", "sphere-1k:512:gouraud", "sphere-100k:512:gouraud",
        "sphere-100k:512:textured", "sphere-1k:1024:gouraud", "sphere-100k:1024:textured",
        "sphere-1k:2048:gouraud", "sphere-1k:2048:phong", "sphere-1k:2048:textured"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rows", nargs="*", help="mesh:size:shading (meshes: %s)" % ", ".join(SPHERES))
    ap.add_argument("--processes", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--frames", type=int, default=5, help="reference frames per process count")
    ap.add_argument("--min-pixels", type=int, default=None, help="processes.MIN_PIXELS for this run")
    args = ap.parse_args()
    import glpipe
    from glpipe.reference import parallel, processes
    from glpipe.scene.primitives import sphere
    if args.min_pixels is not None:
        processes.MIN_PIXELS = args.min_pixels
    processes.start(args.processes, wait=True)
    threads = os.environ.get(parallel.THREADS_ENV, str(os.cpu_count() or 1))

    def ref(scene, size, k):
        os.environ[processes.PROCESSES_ENV] = str(k)
        b, c, t = busy_seconds(), time.process_time() + processes.worker_cpu_seconds(), time.perf_counter()
        frame = glpipe.render(scene, size, size, backend="reference")
        w = time.perf_counter() - t
        c = time.process_time() + processes.worker_cpu_seconds() - c
        return w, c, max(busy_seconds() - b - c, 0.0), frame

    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; {os.cpu_count()} CPUs; "
          f"N = {args.processes}; threads per process {os.environ.get('GLPIPE_REFERENCE_THREADS', '(CPU count)')} "
          f"(1 per band); MIN_PIXELS {processes.MIN_PIXELS}")
    print("| row | GL ms | ref 1 process: wall / CPU ms | ref N processes: wall / CPU ms | speed-up | CPU N/1 | "
          "1 thread CPU / longest band CPU | "
          "ref/GL (1) | ref/GL (N) | banded | same bits | other processes |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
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
        ref(scene, size, 1)
        ref(scene, size, args.processes)
        one, many, cpu1, cpun, same, banded, other = [], [], [], [], True, True, 0.0
        single, longest = [], []
        for _ in range(args.frames):
            os.environ[parallel.THREADS_ENV] = "1"
            single.append(ref(scene, size, 1)[1])
            os.environ[parallel.THREADS_ENV] = threads
            processes.last_bands.clear()
            w1, c1, o1, f1 = ref(scene, size, 1)
            wn, cn, on, fn = ref(scene, size, args.processes)
            one.append(w1)
            many.append(wn)
            cpu1.append(c1)
            cpun.append(cn)
            other += o1 + on
            banded &= "bands" in fn.timings
            longest.append(max((c for _, _, c in processes.last_bands), default=float("nan")))
            same &= np.array_equal(f1.color, fn.color) and np.array_equal(f1.depth, fn.depth)
        g = statistics.median(gl) * 1e3
        w1, wn = statistics.median(one) * 1e3, statistics.median(many) * 1e3
        c1, cn = statistics.median(cpu1) * 1e3, statistics.median(cpun) * 1e3
        projected = statistics.median(single) / statistics.median(longest)
        print(f"| {label} {size}² {shading} | {g:.1f} | {w1:.0f} / {c1:.0f} | {wn:.0f} / {cn:.0f} | {w1 / wn:.2f}x | "
              f"{cn / c1:.2f} | {projected:.2f}x | {w1 / g:.1f} | "
              f"{wn / g:.1f} | {'yes' if banded else 'no'} | {'yes' if same else 'NO'} | "
              f"{other / (sum(one) + sum(many)) / (os.cpu_count() or 1):.0%} of the cores |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    processes.stop()


if __name__ == "__main__":
    main()
