"""Writes terrain.obj (run once; the file is committed): python make_terrain.py

Rolling hills, 40 x 40 units on a 48 x 48 grid of quads (4608 triangles), heights a sum of
a few sines, texture coordinates 0..1 across the whole patch (the scene repeats the texture
with its scale), normals left for the loader to compute smooth (`s 1`).
"""
import math
from pathlib import Path

here = Path(__file__).parent
n, size = 48, 40.0
lines = ["# rolling terrain: glpipe example", "o terrain"]
for j in range(n + 1):
    for i in range(n + 1):
        x, z = -size / 2 + size * i / n, size / 2 - size * j / n
        y = 0.9 * math.sin(0.31 * x) * math.cos(0.23 * z) + 0.5 * math.sin(0.11 * x + 0.37 * z) + 0.25 * math.cos(0.7 * x)
        lines.append(f"v {x:.5f} {y:.5f} {z:.5f}")
for j in range(n + 1):
    for i in range(n + 1):
        lines.append(f"vt {i / n:.6f} {j / n:.6f}")
lines += ["s 1"]
for j in range(n):
    for i in range(n):
        a, b, c, d = j * (n + 1) + i + 1, j * (n + 1) + i + 2, (j + 1) * (n + 1) + i + 2, (j + 1) * (n + 1) + i + 1
        lines.append(f"f {a}/{a} {b}/{b} {c}/{c} {d}/{d}")
(here / "terrain.obj").write_text("\n".join(lines) + "\n")
