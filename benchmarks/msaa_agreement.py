"""MSAA agreement of GL and the reference, sample by sample, on every example and on
lit random soups: prints per scene the covered samples, per-sample coverage and depth
mismatches, the largest per-sample colour difference and how many samples show it, and
the same for the resolved frame.

    python benchmarks/msaa_agreement.py [--size 96x96] [--samples 4]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe import Camera, Light, Mesh, Object, Scene  # noqa: E402
from glpipe.gl.renderer import render_samples as gl_samples  # noqa: E402
from glpipe.reference.render import render_samples as ref_samples  # noqa: E402


def lit_soup(n, seed, shading):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-3, 3, (n, 1, 3)) + rng.normal(scale=0.6, size=(n, 3, 3))
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(n * 3).reshape(-1, 3)
    mesh = Mesh(pos.reshape(-1, 3), nrm, idx, idx, closed=False, name="soup")
    return Scene(objects=[Object(mesh, glpipe.MATERIAL_PRESETS["shiny"], shading=shading, cull="none",
                                 two_sided=True)],
                 lights=[Light(position=(2, 3, 1)), Light(direction=(-1, -1, -2), diffuse=(0.3, 0.2, 0.6))],
                 camera=Camera(eye=(0, 0, 0), target=(0, 0, -1), near=0.6, far=2.5),
                 name=f"soup {shading} seed {seed}")


def row(scene, w, h, samples):
    gc, gd = gl_samples(scene, w, h, samples=samples)
    rc, rd = ref_samples(scene, w, h, samples=samples)
    cov = gc[..., 3] > 0
    d = np.abs(gc.astype(int) - rc.astype(int))[cov].max(axis=-1, initial=0)
    fg = glpipe.render(scene, w, h, samples=samples)
    fr = glpipe.render(scene, w, h, backend="reference", samples=samples)
    dr = np.abs(fg.color.astype(int) - fr.color.astype(int)).max(axis=-1)
    return (f"| {scene.name} | {cov.sum()} | {(cov != (rc[..., 3] > 0)).sum()} | {(gd != rd).sum()} | "
            f"{d.max(initial=0)} ({(d > 0).sum()}) | {dr.max()} ({(dr > 0).sum()}) | "
            f"{(fg.depth != fr.depth).sum()} | {'yes' if glpipe.compare(fg, fr) else 'NO'} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="96x96")
    ap.add_argument("--samples", type=int, default=4)
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    print(f"{a.samples} samples at {w}x{h}")
    print("| scene | covered samples | coverage mismatches | depth mismatches | max sample colour diff (samples) "
          "| max resolved diff (pixels) | resolved depth mismatches | policy |")
    print("|---|---|---|---|---|---|---|---|")
    for path in sorted((ROOT / "examples").glob("*.toml")):
        print(row(glpipe.load_scene(path), w, h, a.samples), flush=True)
    for seed in range(3):
        for shading in ("flat", "gouraud", "phong"):
            print(row(lit_soup(400, seed, shading), w, h, a.samples), flush=True)


if __name__ == "__main__":
    main()
