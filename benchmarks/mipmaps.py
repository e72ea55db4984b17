"""Trilinear (mipmapped) texture filtering: GL and the reference side by side, with the ratio.

    python benchmarks/mipmaps.py [--size 512] [--tessellation 224] [--frames 5]

The scene: a floor of 2 x tessellation^2 triangles (224: 100,352) receding to the horizon under
a 256 x 256 noise image texture repeated 40 times, Phong shaded, so the minification runs from
magnified near the camera to the last level at the horizon. Each row renders the same scene with
min_filter linear (level 0 only) and linear_mipmap_linear (trilinear), on GL and on the reference,
one warm-up frame then the median of --frames frames (glpipe.render end to end, same process,
rows interleaved); "differ" counts the pixels where the two backends' frames are not equal
(0: exact).
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import glpipe
from glpipe import Camera, Light, Material, Object, Scene, Texture
from glpipe.scene import primitives


def scene_for(min_filter: str, tessellation: int) -> Scene:
    rng = np.random.default_rng(0)
    image = (rng.random((256, 256, 4)) * 255).round().astype(np.float32) / 255
    tex = Texture("noise256", image=image, min_filter=min_filter, mag_filter="linear", scale=(40.0, 40.0))
    floor = Object(primitives.plane(tessellation), Material(ambient=(1, 1, 1), diffuse=(1, 1, 1),
                                                          specular=(0.2, 0.2, 0.2), shininess=16),
                   shading="phong", scale=(30, 1, 30), textures=[tex], cull="none")
    return Scene(objects=[floor], lights=[Light(position=(3, 4, 2), ambient=(0.3,) * 3)],
                 camera=Camera(eye=(0.0, 1.2, 6.0), target=(0.0, 0.4, -10.0), near=0.1, far=200))


def median_ms(scene, size: int, backend: str, frames: int):
    frame = glpipe.render(scene, size, size, backend=backend)          # warm-up
    times = []
    for _ in range(frames):
        t = time.perf_counter()
        frame = glpipe.render(scene, size, size, backend=backend)
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3, frame


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--tessellation", type=int, default=224)
    ap.add_argument("--frames", type=int, default=5)
    args = ap.parse_args()
    n_tris = 2 * args.tessellation ** 2
    print(f"floor of {n_tris:,} triangles at {args.size}², noise 256² x40, Phong; median of {args.frames} frames")
    print("| min_filter | GL ms | reference ms | reference / GL | differ |")
    print("|---|---:|---:|---:|---:|")
    renderer = None
    for mf in ("linear", "linear_mipmap_linear"):
        scene = scene_for(mf, args.tessellation)
        gl_ms, gl = median_ms(scene, args.size, "gl", args.frames)
        ref_ms, ref = median_ms(scene, args.size, "reference", args.frames)
        renderer = gl.renderer
        differ = int((gl.color != ref.color).any(axis=-1).sum())
        print(f"| {mf} | {gl_ms:.1f} | {ref_ms:.1f} | {ref_ms / gl_ms:.1f}x | {differ} |")
    print(f"GL: {renderer}")


if __name__ == "__main__":
    main()
