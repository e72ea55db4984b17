"""Writes vase.obj + vase.mtl (run once; the files are committed): python make_vase.py

A surface of revolution with smooth normals left for the loader to compute (`s 1`), two
materials (a glazed body with a texture map, a plain rim), quads and a fan-triangulated
polygon for the base, texture coordinates and negative (relative) indices.
"""
import math
from pathlib import Path

here = Path(__file__).parent
profile = [(0.0, 0.0), (0.45, 0.0), (0.6, 0.25), (0.62, 0.6), (0.45, 1.0), (0.3, 1.3), (0.32, 1.5), (0.4, 1.62)]
n = 40
lines = ["# a vase: glpipe example", "mtllib vase.mtl", "o vase"]
for r, y in profile:
    for i in range(n):
        a = 2 * math.pi * i / n
        lines.append(f"v {r * math.cos(a):.6f} {y:.6f} {-r * math.sin(a):.6f}")
for j in range(len(profile)):
    for i in range(n + 1):
        lines.append(f"vt {i / n:.6f} {j / (len(profile) - 1):.6f}")
def vid(j, i):
    return j * n + (i % n) + 1
def tid(j, i):
    return j * (n + 1) + i + 1
lines += ["g body", "usemtl glaze", "s 1"]
for j in range(1, len(profile) - 2):
    for i in range(n):
        c = [(j, i), (j, i + 1), (j + 1, i + 1), (j + 1, i)]
        lines.append("f " + " ".join(f"{vid(a, b)}/{tid(a, b)}" for a, b in c))
lines += ["g rim", "usemtl rim"]
j = len(profile) - 2
for i in range(n):
    c = [(j, i), (j, i + 1), (j + 1, i + 1), (j + 1, i)]
    lines.append("f " + " ".join(f"{vid(a, b)}/{tid(a, b)}" for a, b in c))
lines += ["g base", "s off"]
lines.append("f " + " ".join(str(vid(1, i)) for i in reversed(range(n))))   # the base, one polygon
(here / "vase.obj").write_text("\n".join(lines) + "\n")
(here / "vase.mtl").write_text("""# materials of vase.obj
newmtl glaze
Ka 0.9 0.9 0.9
Kd 0.9 0.9 0.9
Ks 0.6 0.6 0.6
Ns 60
map_Kd ../textures/barn_wall.png

newmtl rim
Ka 0.1 0.2 0.5
Kd 0.1 0.2 0.5
Ks 0.8 0.8 0.8
Ns 90
""")
