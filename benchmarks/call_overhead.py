"""glpipe.render's cost on the calling thread: main-thread CPU time (time.thread_time, which
leaves out llvmpipe's rasterizer threads and the time spent waiting for them, so a shared
machine's load moves it far less than wall time) per render of an unchanged 840-triangle
Gouraud sphere at 16x16 and 256x256, ROUNDS rounds of FRAMES renders; min and median over the
rounds. Run it with two checkouts' glpipe to compare them (issue 22 item 15: the RenderRequest
built per call):

    PYTHONPATH=/tmp/base .venv/bin/python benchmarks/call_overhead.py; PYTHONPATH=. .venv/bin/python benchmarks/call_overhead.py
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import glpipe
from glpipe import Light, Object, Scene, primitives


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    print(f"glpipe from {os.path.dirname(glpipe.__file__)}")
    for size in (16, 256):
        scene = Scene(objects=(Object(primitives.sphere(24, 21), shading="gouraud"),),
                      lights=(Light(position=(2, 3, 4)),), width=size, height=size)
        for _ in range(100):
            glpipe.render(scene, size, size)
        res = []
        for _ in range(args.rounds):
            t = time.thread_time()
            for _ in range(args.frames):
                glpipe.render(scene, size, size)
            res.append((time.thread_time() - t) / args.frames * 1e6)
        print(f"{size}x{size}: main-thread CPU per render: min {min(res):.1f} us, median {statistics.median(res):.1f} us")


if __name__ == "__main__":
    main()
