"""Issue 16 target 1 on the small frames only: glpipe's GL frame against the independently
written moderngl program (benchmarks/run.py, class Independent) at 1k and 10k triangles,
256² and 512², Gouraud / Phong / Phong + checker, with more frames per row than the quick
table so a shared machine's load averages out.

Per row: ROUNDS rounds of FRAMES frames, glpipe and the independent program alternating frame
by frame (A B A B ...), each round giving median(glpipe) / median(independent); the row's
figure is the median over the rounds, beside the lowest and highest round. The independent
program's image is checked against glpipe's under the comparison policy, as in run.py. The
load average is printed before and after.

    PYTHONPATH=. .venv/bin/python benchmarks/small_frames.py [--rounds 7] [--frames 60]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import run as bench  # noqa: E402

ROWS = [(m, s, sh) for m in ("sphere-1k", "sphere-10k") for s in (256, 512)
        for sh in ("gouraud", "phong", "textured")]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    import glpipe
    from glpipe.gl.context import get_context
    from glpipe.scene import primitives
    gl = get_context()
    gl.make_current()          # as run.py: the floor's moderngl calls need the context current
    ind = bench.Independent(gl.ctx)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {gl.renderer}")
    print(f"| mesh | size | shading | GL ms | independent ms | GL/indep (median of {args.rounds} rounds) "
          "| lowest | highest | same image |")
    print("|---|---|---|---|---|---|---|---|---|")
    meshes = {}
    for label, size, shading in ROWS:
        mesh = meshes.setdefault(label, primitives.sphere(*bench.SPHERES[label]))
        sh, tex = bench.texture_of(shading)
        scene = bench.build_scene(mesh, "sphere", sh, tex)
        frame = glpipe.render(scene, size, size, backend="gl")
        ind.setup(scene, size, size)
        ind.frame()
        ratios, g_all, i_all = [], [], []
        for _ in range(args.rounds):
            g, i = [], []
            for _ in range(args.frames):
                t = time.perf_counter()
                frame = glpipe.render(scene, size, size, backend="gl")
                g.append(time.perf_counter() - t)
                t = time.perf_counter()
                ind.frame()
                i.append(time.perf_counter() - t)
            ratios.append(statistics.median(g) / statistics.median(i))
            g_all += g
            i_all += i
        same, _ = ind.matches(scene, frame)
        ind.teardown()
        print(f"| {label} | {size}² | {shading} | {statistics.median(g_all) * 1e3:.2f} | "
              f"{statistics.median(i_all) * 1e3:.2f} | {statistics.median(ratios):.3f} "
              f"{'PASS' if statistics.median(ratios) <= bench.T_GL_MIN else 'MISS'} | {min(ratios):.3f} | "
              f"{max(ratios):.3f} | {'yes' if same else 'NO'} |", flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
