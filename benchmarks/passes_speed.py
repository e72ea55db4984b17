"""What the passes cost on GL (issue 22 item 7): views per second of a plain render (colour and
depth) against one with object_id alone and one with all four passes (object_id, face_id, normal,
texcoord), 640x480, a ~1.6k-triangle and a ~100k-triangle sphere, a ring of cameras. Per row:
ROUNDS rounds, each rendering every camera plain, with object_id and with the four, alternating
view by view (A B C A B C ...) so a shared machine's load falls on all; the row's views/s are the
medians over the rounds, the ratios median(time / plain time) over the rounds (target: all four
<= 1.3x). The last column is the same ratio of CPU time (time.process_time: every thread of the
process, llvmpipe's rasterizer threads included), which other processes' load on a shared
machine changes less than the wall-clock time.

The loop is ``glpipe.render(scene, camera=c, passes=...)``, which every glpipe version has, so
the same script measures another checkout's glpipe (PYTHONPATH=/tmp/base) for a before/after.

    PYTHONPATH=. .venv/bin/python benchmarks/passes_speed.py [--views 30] [--rounds 5] [--size 640x480]
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import glpipe
from glpipe import Camera, Light, Material, Object, Scene, primitives
from glpipe.frame import PASSES

MESHES = {"sphere-1.6k": (40, 21), "sphere-100k": (250, 201)}    # 2 * slices * (stacks - 1) triangles
TARGET = 1.3
CASES = ((), ("object_id",), PASSES)      # plain, the id mask alone, all four (the target's)


def make_scene(slices: int, stacks: int, width: int, height: int) -> Scene:
    mesh = primitives.sphere(slices, stacks)
    mat = Material(ambient=(0.2, 0.1, 0.1), diffuse=(0.8, 0.2, 0.2), specular=(0.5, 0.5, 0.5), shininess=30.0)
    return Scene(objects=(Object(mesh, mat, shading="gouraud"),),
                 lights=(Light(position=(4.0, 5.0, 6.0), ambient=(0.1, 0.1, 0.1)),),
                 global_ambient=(0.2, 0.2, 0.2), background=(0.0, 0.0, 0.0), width=width, height=height)


def make_cameras(n: int) -> list:
    return [Camera(eye=(3.5 * math.cos(2 * math.pi * i / n), 1.0 + math.sin(5.0 * i / n),
                        3.5 * math.sin(2 * math.pi * i / n)), target=(0, 0, 0), fov_y=45.0, near=0.5, far=20.0)
            for i in range(n)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    cameras = make_cameras(args.views)
    print(f"glpipe from {os.path.dirname(glpipe.__file__)}; load average before: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"| mesh | triangles | size | plain views/s | object_id views/s | 4 passes views/s | object_id/plain | "
          f"4 passes/plain (median of {args.rounds} rounds) | lowest | highest | 4 passes/plain, CPU time |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for label, (slices, stacks) in MESHES.items():
        scene = make_scene(slices, stacks, w, h)
        for c in cameras[:2]:               # programs compiled, buffers uploaded
            for passes in CASES:
                glpipe.render(scene, camera=c, passes=passes)
        vps = {passes: [] for passes in CASES}
        ratios = {passes: [] for passes in CASES}
        cpu_ratios = []
        for _ in range(args.rounds):
            spent = dict.fromkeys(CASES, 0.0)
            cpu = dict.fromkeys(CASES, 0.0)
            for c in cameras:
                for passes in CASES:
                    t, t_cpu = time.perf_counter(), time.process_time()
                    glpipe.render(scene, camera=c, passes=passes)
                    spent[passes] += time.perf_counter() - t
                    cpu[passes] += time.process_time() - t_cpu
            for passes in CASES:
                vps[passes].append(len(cameras) / spent[passes])
                ratios[passes].append(spent[passes] / spent[()])
            cpu_ratios.append(cpu[PASSES] / cpu[()])
        med = {p: statistics.median(v) for p, v in vps.items()}
        r1, r4 = statistics.median(ratios[CASES[1]]), statistics.median(ratios[PASSES])
        print(f"| {label} | {scene.objects[0].mesh.n_faces:,} | {w}x{h} | {med[()]:.1f} | {med[CASES[1]]:.1f} | "
              f"{med[PASSES]:.1f} | {r1:.2f}x | {r4:.2f}x {'PASS' if r4 <= TARGET else 'MISS'} | "
              f"{min(ratios[PASSES]):.2f}x | {max(ratios[PASSES]):.2f}x | {statistics.median(cpu_ratios):.2f}x |", flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
