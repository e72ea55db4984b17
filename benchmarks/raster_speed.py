"""The reference before and after a change, side by side in one process: frames interleaved
(base, new, base, new, ...), so load from other processes hits both alike.

Per row (run.py's benchmark scenes: mesh, size, shading) it prints the median wall and CPU
ms of a frame for the base checkout (``--base``, loaded as raster_identity.py does) and this
one, new/base, and the median per-stage split (``frame.timings``) of each, and checks the
two images are the same bits. GLPIPE_REFERENCE_THREADS applies to both (1: CPU time is the
work).

    GLPIPE_REFERENCE_THREADS=1 python benchmarks/raster_speed.py --base /tmp/base
    python benchmarks/raster_speed.py --base /tmp/base sphere-1M:256:gouraud terrain-obj-500k:2048:gouraud
"""
from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import run as B  # noqa: E402
from raster_identity import load_base, same  # noqa: E402

ROWS = ["sphere-100k:512:gouraud", "sphere-100k:256:gouraud", "sphere-1M:256:gouraud",
        "terrain-obj-500k:256:gouraud", "sphere-1M:2048:gouraud", "terrain-obj-500k:2048:gouraud"]
STAGES = B.REF_STAGES


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rows", nargs="*", help="mesh:size:shading (default: %s)" % " ".join(ROWS))
    ap.add_argument("--base", required=True, type=Path, help="a checkout of the code to compare with")
    ap.add_argument("--frames", type=int, default=5, help="frames of each per row")
    args = ap.parse_args()
    base = load_base(args.base.resolve())
    new = importlib.import_module("glpipe.reference.render")
    la = os.getloadavg()
    print(f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}; {os.cpu_count()} CPUs; "
          f"GLPIPE_REFERENCE_THREADS={os.environ.get('GLPIPE_REFERENCE_THREADS', '(all)')}")
    print("| row | base wall / CPU ms | new wall / CPU ms | new/base (CPU) | base stages "
          f"({'/'.join(STAGES)}) | new stages | same bits |")
    print("|---|---|---|---|---|---|---|")
    for row in args.rows or ROWS:
        label, size, shading = row.split(":")
        size = int(size)
        path = B.CACHE / f"mesh-{label}.npz"
        if not path.exists():
            print(f"| {row} | (no {path.name}: run benchmarks/run.py once) |")
            continue
        mesh = B.load_mesh(path)
        kind, tex = B.texture_of(shading)
        scene = B.build_scene(mesh, B.mesh_kind(label), kind, tex)
        res = {"base": [], "new": []}
        frames = {}
        for name, mod in (("base", base), ("new", new)):
            frames[name] = mod.render(scene, size, size)      # warm-up
        for _ in range(args.frames):
            for name, mod in (("base", base), ("new", new)):
                c, t = time.process_time(), time.perf_counter()
                f = mod.render(scene, size, size)
                res[name].append((time.perf_counter() - t, time.process_time() - c, f.timings))
        ok = same(frames["base"].color, frames["new"].color) and same(frames["base"].depth, frames["new"].depth)
        med = {k: (statistics.median(r[0] for r in v) * 1e3, statistics.median(r[1] for r in v) * 1e3,
                   [statistics.median(r[2].get(s, 0.0) for r in v) * 1e3 for s in STAGES]) for k, v in res.items()}
        split = lambda st: "/".join(f"{x:.1f}" for x in st)   # noqa: E731
        print(f"| {label} {size}² {shading} | {med['base'][0]:.1f} / {med['base'][1]:.1f} | "
              f"{med['new'][0]:.1f} / {med['new'][1]:.1f} | {med['new'][1] / med['base'][1]:.2f} | "
              f"{split(med['base'][2])} | {split(med['new'][2])} | {'yes' if ok else 'NO'} |", flush=True)


if __name__ == "__main__":
    main()
