"""Time glpipe.formats.objfile.load_obj on a generated 1,000,000-triangle OBJ.

    python benchmarks/obj_load.py [--n 708] [--keep DIR]

Writes a (n+1) x (n+1) vertex grid (2 n^2 triangles; n = 708 gives 1,002,528) in a few
variants and loads each in a fresh subprocess, printing the load time and the process's
peak resident memory (resource.getrusage ru_maxrss, which includes the interpreter and
NumPy, about 40 MB):

    v/vt/vn      every corner has its normal and texcoord (the common exported file)
    v/vt flat    no normals: one Newell normal per triangle is computed
    v s 1        no normals, one smoothing group: area-weighted vertex normals
    v crease 30  no normals, crease_angle=30: per-corner normals split at creases
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = r"""
import resource, sys, time
from glpipe.formats.objfile import load_obj
kw = eval(sys.argv[2])
t = time.perf_counter()
m = load_obj(sys.argv[1], **kw).mesh
dt = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"{dt:.2f} {peak:.0f} {m.n_faces} {len(m.positions)} {len(m.normals)}")
"""


def write_grid(path: Path, n: int, corner: str, smooth: bool) -> None:
    m = n + 1
    y, x = np.mgrid[0:m, 0:m]
    pos = np.stack([x / n, y / n, 0.05 * np.sin(x / 20.0)], -1).reshape(-1, 3)
    r, c = np.mgrid[0:n, 0:n]
    a = (r * m + c).ravel() + 1
    tris = np.stack([np.stack([a, a + 1, a + m + 1], -1), np.stack([a, a + m + 1, a + m], -1)], 1)
    tris = tris.reshape(-1, 3)
    fmt = {"v": "%d", "v/vt": "%d/%d", "v/vt/vn": "%d/%d/%d"}[corner]
    k = fmt.count("%d")
    line = "f " + " ".join([fmt] * 3) + "\n"
    with open(path, "w") as f:
        f.write("# grid\no grid\n")
        f.write("".join("v %.6f %.6f %.6f\n" % tuple(p) for p in pos.tolist()))
        if "vt" in corner:
            f.write("".join("vt %.6f %.6f\n" % (p[0], p[1]) for p in pos.tolist()))
        if "vn" in corner:
            f.write("vn 0 0 1\n" * len(pos))
        if smooth:
            f.write("s 1\n")
        f.write("".join(line % tuple(np.repeat(t, k)) for t in tris.tolist()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=708, help="grid cells per side (2 n^2 triangles)")
    ap.add_argument("--keep", type=Path, help="write the files here and keep them")
    args = ap.parse_args()
    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as tmp:
        d = args.keep or Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        cases = [("v/vt/vn", "v/vt/vn", False, {}), ("v/vt flat", "v/vt", False, {}),
                 ("v s 1", "v", True, {}), ("v crease 30", "v", False, {"crease_angle": 30.0})]
        files = {}
        for label, corner, smooth, kw in cases:
            key = (corner, smooth)
            if key not in files:
                p = d / f"grid_{corner.replace('/', '_')}{'_s1' if smooth else ''}.obj"
                t = time.perf_counter()
                write_grid(p, args.n, corner, smooth)
                files[key] = p
                print(f"wrote {p.name}: {p.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t:.1f} s")
        print(f"{'variant':<14}{'load s':>8}{'peak MB':>9}{'faces':>10}{'vertices':>10}{'normals':>10}")
        for label, corner, smooth, kw in cases:
            out = subprocess.run([sys.executable, "-c", CHILD, str(files[(corner, smooth)]), repr(kw)],
                                 capture_output=True, text=True, cwd=root)
            if out.returncode:
                sys.exit(out.stderr)
            dt, peak, nf, nv, nn = out.stdout.split()
            print(f"{label:<14}{dt:>8}{peak:>9}{nf:>10}{nv:>10}{nn:>10}")


if __name__ == "__main__":
    main()
