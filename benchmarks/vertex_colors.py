"""Agreement figures for per-vertex colours (Mesh.colors), GL against the reference.

    python benchmarks/vertex_colors.py [--size 384]

1. The lecture's 30/45/25 sphere (examples/sphere_30_45_25.toml) drawn with vertex colours
   (0.3, 0.45, 0.25) under a material whose ambient and diffuse are something else, against
   the material itself, per backend and shading: pixels that differ and the largest step.
2. A sphere whose vertex colour varies everywhere, every shading x interpolation, plain and
   textured (checker + bump), GL vs reference: coverage mismatches, the largest colour step,
   the fraction of identical pixels.
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

import glpipe
from glpipe.scene.model import Material, Mesh, Texture
from glpipe.testing.comparison import policy_for


def with_colors(m: Mesh, rgb) -> Mesh:
    return Mesh(m.positions, m.normals, m.face_positions, m.face_normals, m.texcoords, m.face_texcoords,
                colors=rgb)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=384)
    n = ap.parse_args().size
    scene = glpipe.load_scene("examples/sphere_30_45_25.toml")
    obj = scene.objects[0]
    other = Material(ambient=(1, 0, 1), diffuse=(0, 1, 0), specular=(0, 0, 0), shininess=1.0)
    print(f"1. lecture sphere as vertex colours vs the material, {n}x{n}")
    for shading in ("flat", "gouraud", "phong"):
        o = dataclasses.replace(obj, shading=shading)
        c = dataclasses.replace(o, material=other, mesh=with_colors(o.mesh, np.tile((0.3, 0.45, 0.25),
                                                                                     (len(o.mesh.positions), 1))))
        for backend in ("gl", "reference"):
            a = glpipe.render(dataclasses.replace(scene, objects=(o,)), n, n, backend=backend)
            b = glpipe.render(dataclasses.replace(scene, objects=(c,)), n, n, backend=backend)
            d = np.abs(a.color.astype(int) - b.color.astype(int))
            print(f"   {shading:8s} {backend:9s} differing pixels {(d > 0).any(axis=2).sum():5d}, "
                  f"max step {d.max()}")
    print(f"2. varying vertex colours, GL vs reference, {n}x{n}")
    rgb = np.clip(obj.mesh.positions * 0.5 + 0.5, 0, 1)
    for shading in ("flat", "gouraud", "phong"):
        for interp in ("perspective", "linear"):
            for textured in (False, True):
                tex = (Texture("checker", use="diffuse"), Texture("bricks", use="bump")) if textured else ()
                o = dataclasses.replace(obj, mesh=with_colors(obj.mesh, rgb), shading=shading,
                                        interpolation=interp, textures=tex,
                                        material=Material(specular=(0.5, 0.5, 0.5), shininess=20.0))
                s = dataclasses.replace(scene, objects=(o,))
                r = glpipe.compare(glpipe.render(s, n, n, backend="gl"),
                                   glpipe.render(s, n, n, backend="reference"), **policy_for(s))
                print(f"   {shading:8s} {interp:11s} {'textured' if textured else 'plain':8s} "
                      f"ok={bool(r)} coverage mismatch {r.coverage_mismatch}, max step {r.max_color_diff}, "
                      f"identical {r.exact_fraction:.5f}")


if __name__ == "__main__":
    main()
