"""Peak memory of the reference renderer and the texture cache (issue 12, item 14).

    PYTHONPATH=. .venv/bin/python benchmarks/memory.py                 # every case
    PYTHONPATH=. .venv/bin/python benchmarks/memory.py soup tex8192    # some of them
    ... --limit-gib 6     # run each case under RLIMIT_AS = 6 GiB (a render that needs more
                          # fails there instead of taking the machine's memory)

Each case runs in a fresh subprocess and prints its peak resident set (VmHWM from
/proc/self/status, which counts NumPy's buffers and Pillow's alike), its wall time and,
for the texture, what stays resident once the scene and frame are deleted.

  soup      200,000 random triangles (corners within +-0.12 of a centre, seed 12),
            1920x1080, cull = "none", Gouraud, one light: about 0.2 billion fragments
  soupbig   the same with corners within +-0.4: about 2.4 billion fragments, the size of
            the issue's soup (11.8 GiB in one array before chunking)
  big4096   a Phong, textured (linear filter) plane filling a 4096² image: 16.7 M fragments
            in two triangles
  barn4096  examples/barn_textured.toml at 4096²
  sphere4m  a 4,000,000-triangle Phong sphere (the most a built-in mesh may have) at 4096²
  tex8192   a Phong quad textured with an 8192² PNG (a greyscale gradient, a 66 KiB file), reference
            render at 256²; resident memory before and after deleting the scene and frame
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = ("soup", "soupbig", "big4096", "barn4096", "sphere4m", "tex8192")


def _status(key: str) -> int:
    """A /proc/self/status figure in bytes (VmHWM, VmRSS)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    return -1


def _soup_scene(half_extent: float):
    import numpy as np
    import glpipe
    rng = np.random.default_rng(12)
    n = 200_000
    centre = rng.uniform([-1.6, -0.9, -1.0], [1.6, 0.9, 1.0], (n, 1, 3))
    pos = (centre + rng.uniform(-half_extent, half_extent, (n, 3, 3))).reshape(-1, 3).astype(np.float32)
    nrm = rng.normal(size=(3 * n, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    faces = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    mesh = glpipe.Mesh(pos, nrm, faces, faces, closed=False, name="soup")
    obj = glpipe.Object(mesh, glpipe.Material(diffuse=(0.8, 0.5, 0.3), specular=(0.3, 0.3, 0.3)),
                        shading="gouraud", cull="none")
    return glpipe.Scene(objects=(obj,), lights=(glpipe.Light(position=(3.0, 4.0, 5.0)),),
                        camera=glpipe.Camera(eye=(0.0, 0.0, 3.2), fov_y=40.0), width=1920, height=1080)


def _plane_toml(folder: Path, image: str | None, size: int) -> Path:
    tex = (f'[[objects.textures]]\nsource = "{image}"\nuse = "diffuse"\nfilter = "linear"\n'
           if image else '[[objects.textures]]\nsource = "checker"\nuse = "diffuse"\nscale = [8.0, 8.0]\n')
    p = folder / "plane.toml"
    p.write_text(f"""width = {size}
height = {size}
[camera]
eye = [0.0, 3.0, 0.0]
target = [0.0, 0.0, 0.0]
up = [0.0, 0.0, -1.0]
fov_y = 30.0
[[lights]]
position = [0.5, 2.0, 0.5]
[[objects]]
mesh = "plane"
shading = "phong"
scale = 3.0
material = {{ ambient = [0.2, 0.2, 0.2], diffuse = [0.9, 0.9, 0.9], specular = [0.5, 0.5, 0.5] }}
{tex}""", encoding="utf-8")
    return p


def run_case(name: str) -> dict:
    """In this (fresh) process: one case's figures."""
    import gc
    import numpy as np
    import glpipe
    out: dict = {"case": name}
    base = _status("VmRSS")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if name in ("soup", "soupbig"):
            scene = _soup_scene(0.12 if name == "soup" else 0.4)
            size = (1920, 1080)
        elif name == "big4096":
            scene, size = glpipe.load_scene(_plane_toml(tmp, None, 4096)), (4096, 4096)
        elif name == "barn4096":
            scene, size = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml"), (4096, 4096)
        elif name == "sphere4m":
            mesh = glpipe.scene.primitives.sphere(slices=2000, stacks=1001)
            obj = glpipe.Object(mesh, glpipe.Material(specular=(0.5, 0.5, 0.5)), shading="phong")
            scene = glpipe.Scene(objects=(obj,), lights=(glpipe.Light(position=(3.0, 4.0, 5.0)),),
                                 camera=glpipe.Camera(eye=(0.0, 0.0, 2.6)))
            size = (4096, 4096)
        elif name == "tex8192":
            from PIL import Image
            ramp = np.linspace(0, 255, 8192).astype(np.uint8)
            img = np.broadcast_to(ramp[None, :], (8192, 8192))        # greyscale, one row repeated
            png = tmp / "big.png"
            Image.fromarray(np.ascontiguousarray(img), "L").save(png, optimize=True)
            del img
            out["png_kib"] = round(png.stat().st_size / 1024, 1)
            scene, size = glpipe.load_scene(_plane_toml(tmp, "big.png", 256)), (256, 256)
        else:
            raise SystemExit(f"unknown case {name!r}; use one of {', '.join(CASES)}")
        gc.collect()
        out["scene_rss_gib"] = round((_status("VmRSS") - base) / 2**30, 3)
        t = time.perf_counter()
        try:
            frame = glpipe.render(scene, *size, backend="reference")
        except (glpipe.GlpipeError, MemoryError) as e:
            out["error"] = f"{type(e).__name__}: {e}"
            frame = None
        out["seconds"] = round(time.perf_counter() - t, 2)
        out["peak_gib"] = round(_status("VmHWM") / 2**30, 3)
        if frame is not None:
            out["covered"] = int((frame.color[..., 3] > 0).sum())
        del scene, frame
        gc.collect()
        out["resident_after_gib"] = round(_status("VmRSS") / 2**30, 3)
        out["baseline_gib"] = round(base / 2**30, 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=list(CASES), metavar="CASE", help=", ".join(CASES))
    ap.add_argument("--limit-gib", type=float, help="RLIMIT_AS for each case's process")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        if args.limit_gib:
            import resource
            lim = int(args.limit_gib * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
        print(json.dumps(run_case(args.one)))
        return
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for case in args.cases:
        cmd = [sys.executable, __file__, "--one", case]
        if args.limit_gib:
            cmd += ["--limit-gib", str(args.limit_gib)]
        r = subprocess.run(cmd, env=env, capture_output=True, text=True)
        line = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""
        if r.returncode or not line.startswith("{"):
            print(f"{case}: exit {r.returncode}: {r.stderr.strip().splitlines()[-1:] or ''}")
            continue
        print(json.dumps(json.loads(line)))


if __name__ == "__main__":
    main()
