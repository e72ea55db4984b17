"""The reference renderer on one thread against several (GLPIPE_REFERENCE_THREADS), beside GL.

For each row (benchmark scene of run.py: mesh, size, shading) it renders with the reference
on 1 and on N threads, frames interleaved (1 N 1 N ...) in one process so load from other
processes hits both alike, and GL in the same process: median wall and CPU ms per frame,
the speed-up, ref/GL, and whether the N-thread image equals the 1-thread one bit for bit.

    python benchmarks/reference_threads.py                       # default rows, N = CPU count
    python benchmarks/reference_threads.py --threads 4 sphere-1k:2048:textured sphere-100k:512:gouraud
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
from run import SPHERES, build_scene, texture_of  # noqa: E402

ROWS = ["sphere-1k:512:gouraud", "sphere-100k:512:gouraud", "sphere-100k:512:textured",
        "sphere-1k:2048:gouraud", "sphere-1k:2048:phong", "sphere-1k:2048:textured"]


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
        c, t = time.process_time(), time.perf_counter()
        frame = glpipe.render(scene, size, size, backend="reference")
        return time.perf_counter() - t, time.process_time() - c, frame

    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; {os.cpu_count()} CPUs; "
          f"N = {args.threads}")
    print("| row | GL ms | ref 1 thread: wall / CPU ms | ref N threads: wall / CPU ms | speed-up | "
          "ref/GL (N) | same bits |")
    print("|---|---|---|---|---|---|---|")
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
        for _ in range(args.frames):
            w1, c1, f1 = ref(scene, size, 1)
            wn, cn, fn = ref(scene, size, args.threads)
            one.append((w1, c1))
            many.append((wn, cn))
            same &= np.array_equal(f1.color, fn.color) and np.array_equal(f1.depth, fn.depth)
        g = statistics.median(gl) * 1e3
        w1, c1 = (statistics.median(v) * 1e3 for v in zip(*one))
        wn, cn = (statistics.median(v) * 1e3 for v in zip(*many))
        print(f"| {label} {size}² {shading} | {g:.1f} | {w1:.0f} / {c1:.0f} | {wn:.0f} / {cn:.0f} | "
              f"{w1 / wn:.2f}x | {wn / g:.1f} | {'yes' if same else 'NO'} |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
