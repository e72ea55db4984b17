"""Reference frame times of two versions of the code side by side: fresh subprocesses
alternating A B, B A, A B, ... (so a shared machine's load hits both alike, and a setting
made once per process, such as the malloc thresholds, is measured as users get it), each
rendering every row once to warm up and then FRAMES timed frames (of that scene again, or with
--new-scenes of a newly made mesh and scene each, as a user rendering each scene once).

    .venv/bin/python benchmarks/reference_trees.py /tmp/base . '1k-256-*,10k-512-gouraud' [--rounds 5] [--frames 10]

A tree is a checkout's root (its glpipe and benchmarks/run.py are used). Rows are
benchmarks/run.py's labels (sphere rows: 1k, 10k, 100k, 1M x any size x gouraud, phong,
textured, image), shell patterns over the 256² and 512² ones included. Prints per row the best
and median wall ms of each tree, the median CPU ms (process_time: both threads' time), and
B/A, the ratio of the per-round medians' median; the load average before and after. The
environment passes through (GLPIPE_REFERENCE_THREADS=1 compares one thread).
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, statistics, sys, time
sys.path.insert(0, sys.argv[1] + "/benchmarks")
import run as bench
import glpipe
from glpipe.scene import primitives
out = {}
for row in sys.argv[2].split(","):
    mesh_label, size, shading = row.split("-")
    size = int(size)
    mesh = primitives.sphere(*bench.SPHERES["sphere-" + mesh_label])
    sh, tex = bench.texture_of(shading)
    image = None
    if tex == "image":
        import tempfile, pathlib
        image = str(pathlib.Path(tempfile.mkdtemp()) / "image.png")
        bench.write_image(pathlib.Path(image), bench.IMAGE_SIZE)
    scene = bench.build_scene(mesh, "sphere", sh, tex, image)
    glpipe.render(scene, size, size, backend="reference")
    wall, cpu = [], []
    for _ in range(int(sys.argv[3])):
        if sys.argv[4] == "1":      # a new mesh and scene: nothing the renderer keeps per mesh or scene helps
            mesh = primitives.sphere(*bench.SPHERES["sphere-" + mesh_label])
            scene = bench.build_scene(mesh, "sphere", sh, tex, image)
        t, c = time.perf_counter(), time.process_time()
        glpipe.render(scene, size, size, backend="reference")
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    out[row] = [min(wall), statistics.median(wall), statistics.median(cpu)]
print(json.dumps(out))
"""


def expand(patterns: str) -> list[str]:
    labels = [f"{m}-{s}-{sh}" for m in ("1k", "10k", "100k", "1M") for s in (256, 512)
              for sh in ("gouraud", "phong", "textured", "image")]
    rows = []
    for p in (p.strip() for p in patterns.split(",") if p.strip()):
        hits = fnmatch.filter(labels, p) if any(c in p for c in "*?[") else [p]
        if not hits:
            raise SystemExit(f"reference_ab.py: no row matches {p!r}; rows look like 1k-256-gouraud")
        rows += [h for h in hits if h not in rows]
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tree_a")
    ap.add_argument("tree_b")
    ap.add_argument("rows")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--new-scenes", action="store_true",
                    help="each timed frame renders a newly made mesh and scene (made outside the timing), "
                         "as a user rendering each scene once; default: the same scene again")
    args = ap.parse_args()
    trees = {"A": os.path.abspath(args.tree_a), "B": os.path.abspath(args.tree_b)}
    rows = expand(args.rows)
    res = {"A": [], "B": []}
    print(f"A = {trees['A']}\nB = {trees['B']}")
    print("load average before: " + " ".join(f"{x:.2f}" for x in os.getloadavg()), flush=True)
    for r in range(args.rounds):
        for k in ("A", "B") if r % 2 == 0 else ("B", "A"):
            env = dict(os.environ, PYTHONPATH=trees[k])
            p = subprocess.run([sys.executable, "-c", CHILD, trees[k], ",".join(rows), str(args.frames),
                                str(int(args.new_scenes))],
                               env=env, capture_output=True, text=True, cwd=trees[k])
            if p.returncode:
                raise SystemExit(f"reference_ab.py: tree {k} ({trees[k]}) failed:\n{p.stderr[-3000:]}")
            res[k].append(json.loads(p.stdout.strip().splitlines()[-1]))
    print("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    print(f"\n| row | A best ms | B best ms | A median ms | B median ms | A CPU ms | B CPU ms | B/A ({args.rounds} rounds) |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        a = [x[row] for x in res["A"]]
        b = [x[row] for x in res["B"]]
        best = lambda v: 1e3 * min(x[0] for x in v)                      # noqa: E731
        med = lambda v, i: 1e3 * statistics.median(x[i] for x in v)      # noqa: E731
        print(f"| {row} | {best(a):.2f} | {best(b):.2f} | {med(a, 1):.2f} | {med(b, 1):.2f} | "
              f"{med(a, 2):.2f} | {med(b, 2):.2f} | {med(b, 1) / med(a, 1):.2f} |")


if __name__ == "__main__":
    main()
