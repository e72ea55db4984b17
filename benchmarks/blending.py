"""Blending's cost on both backends: 4-layer blended scenes, GL and the reference, frames
interleaved (GL, reference, GL, ...) in one process, median wall ms, the ratio ref/GL, beside
the same scene with every layer opaque; and whether the blended frames are equal bit for bit.

    PYTHONPATH=. .venv/bin/python benchmarks/blending.py [--sizes 256,512] [--frames 5] [--rows quads-4,spheres-4]

Rows: quads-4, four overlapping quads filling the frame over an opaque checker floor, every
pixel 4 alpha layers (2 triangles a layer); spheres-4, four overlapping 10k-triangle Phong
spheres, alpha-blended, back faces culled, over the same floor.
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import glpipe  # noqa: E402
from glpipe import Camera, Light, Material, Object, Scene, Texture  # noqa: E402
from glpipe.scene import primitives  # noqa: E402


def floor() -> Object:
    return Object(primitives.make("plane", tessellation=4), scale=4.0, translate=(0, -1.2, 0),
                  material=Material(ambient=(1, 1, 1), diffuse=(1, 1, 1)),
                  textures=(Texture("checker", use="diffuse", scale=(8.0, 8.0)),))


def scene(row: str, size: int) -> Scene:
    colours = [(0.9, 0.2, 0.1), (0.1, 0.8, 0.2), (0.2, 0.3, 0.9), (0.9, 0.8, 0.1)]
    if row == "quads-4":
        quad = primitives.make("plane")
        layers = [Object(quad, rotate=(90, 0, 15 * k), translate=(0.05 * k, 0, 0.3 * k), scale=3.0,
                         blend="alpha", material=Material(diffuse=c, ambient=c, opacity=0.4))
                  for k, c in enumerate(colours)]
        cam = Camera(eye=(0, 0, 3), fov_y=40.0)
    elif row == "spheres-4":
        sphere = primitives.make("sphere", slices=100, stacks=50)
        layers = [Object(sphere, shading="phong", translate=(0.35 * np.cos(k * 1.6), 0.3 * np.sin(k * 1.6), 0.2 * k),
                         scale=0.9, blend="alpha",
                         material=Material(diffuse=c, ambient=c, specular=(0.6, 0.6, 0.6), opacity=0.45))
                  for k, c in enumerate(colours)]
        cam = Camera(eye=(0, 0.5, 4), fov_y=45.0)
    else:
        raise SystemExit(f"unknown row {row!r}: quads-4, spheres-4")
    return Scene(objects=[floor(), *layers], lights=(Light(direction=(-0.3, -1, -0.6)),), camera=cam,
                 width=size, height=size, transparency="sorted", background=(0.7, 0.8, 0.95), name=row)


def opaque_twin(s: Scene) -> Scene:
    return dataclasses.replace(s, objects=[dataclasses.replace(o, blend="opaque", depth_write=True)
                                           for o in s.objects])


def timed(render, frames: int) -> list[float]:
    out = []
    for _ in range(frames):
        t = time.perf_counter()
        render()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="256,512")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--rows", default="quads-4,spheres-4")
    a = ap.parse_args()
    print("| scene | size | GL blended ms | ref blended ms | ref/GL | GL opaque ms | ref opaque ms | "
          "ref/GL opaque | blended frames equal |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in a.rows.split(","):
        for size in (int(v) for v in a.sizes.split(",")):
            s = scene(row, size)
            o = opaque_twin(s)
            gl = glpipe.render(s)
            ref = glpipe.render(s, backend="reference")
            equal = bool((gl.color == ref.color).all() and (gl.depth == ref.depth).all())
            glpipe.render(o), glpipe.render(o, backend="reference")      # warm: programs compiled
            times = {k: [] for k in ("gb", "rb", "go", "ro")}
            for _ in range(a.frames):        # interleaved: each backend sees the same machine load
                times["gb"] += timed(lambda: glpipe.render(s), 1)
                times["rb"] += timed(lambda: glpipe.render(s, backend="reference"), 1)
                times["go"] += timed(lambda: glpipe.render(o), 1)
                times["ro"] += timed(lambda: glpipe.render(o, backend="reference"), 1)
            m = {k: statistics.median(v) for k, v in times.items()}
            print(f"| {row} | {size}² | {m['gb']:.2f} | {m['rb']:.1f} | {m['rb'] / m['gb']:.1f} | {m['go']:.2f} | "
                  f"{m['ro']:.1f} | {m['ro'] / m['go']:.1f} | {'yes' if equal else 'NO'} |")


if __name__ == "__main__":
    main()
