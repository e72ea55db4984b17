"""The reference's CPU model of the stock shaders (glpipe.reference.glsl) against its hand-written
model of them, on the benchmark's 100k-triangle sphere (benchmarks/run.py build_scene).

    PYTHONPATH=. .venv/bin/python benchmarks/glsl_model.py [--size 512] [--runs 5] [--rows ...]

Per shading: the median of N reference renders after a warm-up render (which compiles the
program: glslang + spirv-opt, cached afterwards), each path's vertex and shade stage times
(median frame.timings), the ratio CPU model / hand-written, and whether the images are equal.
Runs alternate (hand-written, model, hand-written, ...) so load from other processes hits both.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

from run import CACHE, IMAGE_SIZE, SPHERES, build_scene, texture_of, write_image  # noqa: E402

ROWS = ("gouraud", "phong", "textured", "image")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--mesh", default="sphere-100k", choices=list(SPHERES))
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS,
                    help="image = Phong + a 1024² image texture, as benchmarks/run.py's image rows")
    args = ap.parse_args(argv)
    from glpipe.scene import primitives
    from glpipe.gl.shaders import packaged_shader_dir
    from glpipe.reference import render
    stock = packaged_shader_dir()
    mesh = primitives.sphere(*SPHERES[args.mesh])
    print(f"{args.mesh} ({mesh.n_faces} triangles), {args.size}x{args.size}, median of {args.runs} "
          "runs after a warm-up")
    print(f"{'shading':10} {'hand-written':>12} {'CPU model':>10} {'ratio':>6}   "
          f"{'vertex h/m':>13} {'shade h/m':>13}  images")
    image_path = CACHE / f"image-{IMAGE_SIZE}.png"
    if "image" in args.rows and not image_path.exists():
        CACHE.mkdir(exist_ok=True)
        write_image(image_path, IMAGE_SIZE)
    for row in args.rows:
        shading, tex = texture_of(row)
        scene = build_scene(mesh, "sphere", shading, tex, str(image_path))
        times = {"hand": [], "model": []}
        stages = {"hand": [], "model": []}
        frames = {}
        for key, shaders in (("hand", None), ("model", stock)):
            frames[key] = render(scene, args.size, args.size, shaders=shaders)      # warm-up
        for _ in range(args.runs):
            for key, shaders in (("hand", None), ("model", stock)):
                t = time.perf_counter()
                f = render(scene, args.size, args.size, shaders=shaders)
                times[key].append(time.perf_counter() - t)
                stages[key].append(f.timings)
        med = {k: statistics.median(v) for k, v in times.items()}
        st = {k: {s: statistics.median(t.get(s, 0.0) for t in stages[k]) for s in ("vertex", "shade")}
              for k in stages}
        same = np.array_equal(frames["hand"].color, frames["model"].color)
        print(f"{row:10} {med['hand']:11.3f}s {med['model']:9.3f}s {med['model'] / med['hand']:6.2f}   "
              f"{st['hand']['vertex']:5.3f}/{st['model']['vertex']:5.3f}s "
              f"{st['hand']['shade']:5.3f}/{st['model']['shade']:5.3f}s  {'equal' if same else 'DIFFER'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
