"""Agreement of the passes between the GL path and the reference over the shipped examples:
ID pixels that differ (expected 0), the largest normal and texcoord differences, and whether
the colour and depth of a render with passes equal those of one without.

    PYTHONPATH=. python benchmarks/passes_agreement.py [--size 256]
"""
from __future__ import annotations

import argparse
import glob

import numpy as np

import glpipe
from glpipe.frame import PASSES
from glpipe.scene.blending import per_fragment


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args()
    n = args.size
    worst = {"normal": 0.0, "texcoord": 0.0}
    print(f"{'example':24s} {'objects':>7s} {'id px differ':>12s} {'normal max':>11s} {'texcoord max':>12s} "
          f"{'colour same':>11s}")
    for path in sorted(glob.glob("examples/*.toml")):
        scene = glpipe.load_scene(path)
        if any(per_fragment(o) for o in scene.objects):
            # passes are refused with blended and cut-out objects (glpipe.scene.blending.check_samples)
            print(f"{path.split('/')[-1]:24s} {len(scene.objects):7d} {'(blended or cut-out objects: no passes)':>40s}")
            continue
        g = glpipe.render(scene, n, n, passes=PASSES)
        r = glpipe.render(scene, n, n, backend="reference", passes=PASSES)
        plain = glpipe.render(scene, n, n)
        ids = int((g.object_id != r.object_id).sum() + (g.face_id != r.face_id).sum())
        both = g.mask & r.mask
        dn = float(np.abs(g.normal - r.normal)[both].max(initial=0))
        dt = float(np.abs(g.texcoord - r.texcoord)[both].max(initial=0))
        worst["normal"], worst["texcoord"] = max(worst["normal"], dn), max(worst["texcoord"], dt)
        same = np.array_equal(g.color, plain.color) and np.array_equal(g.depth, plain.depth)
        print(f"{path.split('/')[-1]:24s} {len(scene.objects):7d} {ids:12d} {dn:11.3g} {dt:12.3g} {str(same):>11s}")
    print(f"worst: normal {worst['normal']:.3g} ({worst['normal'] / 2**-24:.1f} x 2^-24), "
          f"texcoord {worst['texcoord']:.3g}")


if __name__ == "__main__":
    main()
