"""Conformance mode's soundness, measured: N seeded random scenes, each frame checked against
its own allowed set on chosen backends; a conformant renderer must show 0 violations.

    PYTHONPATH=. python benchmarks/conformance_property.py [--scenes 300] [--seed 0]
        [--backends reference,default,lp128,sse41,avx,softpipe,osmesa] [--size 64x48]

Backends: ``reference`` (the NumPy renderer) and GL paths, each in its own process (the
environment must be set before the GL context exists; the script re-invokes itself per path):
``default`` (llvmpipe as it starts), ``lp128`` (LP_NATIVE_VECTOR_WIDTH=128), ``sse41``
(GALLIUM_OVERRIDE_CPU_CAPS=sse4.1), ``avx`` (GALLIUM_OVERRIDE_CPU_CAPS=avx: AVX-512 off),
``softpipe`` (GALLIUM_DRIVER=softpipe), ``osmesa`` (GLPIPE_BACKEND=osmesa). Each GL path gets a
Mesa shader cache folder of its own (MESA_SHADER_CACHE_DIR: the cache does not key on
GALLIUM_OVERRIDE_CPU_CAPS). Prints per backend: scenes, frames, pixels, violating pixels
(coverage / colour / depth / ids), driver-defect pixels, and the first violations' summaries.

The scenes (``random_scene``): dense soups (``raster_identity.soup_mesh``) with near-ties in
depth (a share of the triangles copied and nudged by 1e-7..1e-5 along z), slivers, a point
light exactly at a vertex, the camera inside the soup so the near plane clips, every texture
mode (procedural kinds, image textures nearest / linear with repeat / clamp / mirror,
perspective and affine) and use (diffuse, color, ambient, specular, bump), flat / Gouraud /
Phong, two-sided, culling, depth functions, MSAA 2 and 4, and the object_id / face_id passes.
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

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

PATHS = {
    "reference": None,
    "default": {},
    "lp128": {"LP_NATIVE_VECTOR_WIDTH": "128"},
    "sse41": {"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1"},
    "avx": {"GALLIUM_OVERRIDE_CPU_CAPS": "avx"},
    "softpipe": {"GALLIUM_DRIVER": "softpipe"},
    "osmesa": {"GLPIPE_BACKEND": "osmesa"},
}
PASSES = ("object_id", "face_id")
TEXTURE_USES = ("diffuse", "color", "ambient", "specular", "bump")
KINDS = ("checker", "radial", "bricks", "wood")


def _texture(rng, use, seed):
    import glpipe
    pick = lambda seq: seq[int(rng.integers(len(seq)))]       # noqa: E731
    scale = (float(rng.uniform(0.5, 6)), float(rng.uniform(0.5, 6)))
    interp = pick(["perspective", "perspective", "affine"])
    if rng.random() < 0.5:
        return glpipe.Texture(pick(KINDS), use=use, scale=scale, interpolation=interp)
    h, w = pick([(1, 1), (8, 8), (16, 8), (5, 7), (32, 32)])
    return glpipe.Texture(source=f"prop-{seed}-{use}.png", image=rng.random((h, w, 4)).astype(np.float32),
                          use=use, filter=pick(["nearest", "linear"]), wrap=pick(["repeat", "clamp", "mirror"]),
                          scale=scale, interpolation=interp, bump_height=float(rng.uniform(0.1, 2)))


def _tie_soup(rng, n, around_eye):
    """A soup (``raster_identity.soup_mesh``) with slivers and a share of near-tie copies."""
    from glpipe import Mesh
    from raster_identity import soup_mesh
    base = soup_mesh(rng, n, 2.5 if around_eye else 1.2, 0.5)
    pos = np.asarray(base.positions, np.float64).reshape(-1, 3, 3)
    if around_eye:
        pos[:, :, 2] -= 2.0
    k = max(1, n // 6)
    pos[:k, :, 2] = pos[:k, :1, 2] + (pos[:k, :, 0] - pos[:k, :1, 0]) * 1e-3     # slivers edge-on
    ties = pos[-k:].copy()
    ties[:, :, 2] += rng.choice([1e-7, 1e-6, 1e-5, -1e-6], (k, 1)) * np.ones((1, 3))
    pos = np.concatenate([pos, ties])
    m = len(pos)
    nrm = rng.normal(size=(m * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(m * 3).reshape(-1, 3)
    tc = rng.uniform(-0.5, 1.5, (m * 3, 2))
    return Mesh(pos.reshape(-1, 3).astype(np.float32), nrm.astype(np.float32), idx, idx, texcoords=tc,
                face_texcoords=idx, closed=False, name="tie-soup")


def random_scene(seed: int, size=(64, 48)):
    """One seeded random scene -> (scene, width, height, render options)."""
    import glpipe
    rng = np.random.default_rng(seed)
    pick = lambda seq: seq[int(rng.integers(len(seq)))]       # noqa: E731
    around_eye = rng.random() < 0.4             # the near plane clips, corners behind the eye
    mesh = _tie_soup(rng, int(rng.integers(40, 160)), around_eye)
    shading = pick(["flat", "gouraud", "phong", "phong"])
    textures = ()
    if rng.random() < 0.6:
        uses = rng.permutation(TEXTURE_USES)[:int(rng.integers(1, 3))]
        textures = tuple(_texture(rng, str(u), seed) for u in uses)
    mat = glpipe.Material(tuple(rng.random(3).round(3)), tuple(rng.random(3).round(3)),
                          tuple(rng.random(3).round(3)), float(pick([1.0, 8.0, 32.0, 100.0])),
                          tuple((rng.random(3) * pick([0, 0, 0.3])).round(3)))
    obj = glpipe.Object(mesh, mat, shading=shading, cull=pick([None, "none", "back", "front"]),
                        two_sided=bool(rng.random() < 0.3), depth_func=pick(["less", "less", "lequal"]),
                        interpolation=pick(["perspective", "perspective", "linear"]), textures=textures)
    lights = []
    # a point light exactly at a vertex (L - P = 0 there), and sometimes another light
    vert = np.asarray(mesh.positions)[int(rng.integers(len(mesh.positions)))]
    lights.append(glpipe.Light(position=tuple(float(v) for v in vert), ambient=(0.1, 0.1, 0.1),
                               diffuse=tuple(rng.random(3).round(3)), specular=tuple(rng.random(3).round(3))))
    if rng.random() < 0.5:
        spot = rng.random() < 0.4
        lights.append(glpipe.Light(position=tuple(rng.uniform(-4, 4, 3).round(3)),
                                   diffuse=tuple(rng.random(3).round(3)), specular=tuple(rng.random(3).round(3)),
                                   spot_direction=(0.0, 0.0, -1.0), spot_cutoff=40.0 if spot else 180.0,
                                   spot_exponent=2.0 if spot else 0.0,
                                   attenuation=pick([(1.0, 0.0, 0.0), (1.0, 0.1, 0.02)])))
    if around_eye:
        cam = glpipe.Camera(eye=(0, 0, 0), target=(0.2, -0.1, -1), near=float(pick([0.3, 0.8])), far=8.0)
    else:
        cam = glpipe.Camera(eye=(float(rng.uniform(-0.5, 0.5)), 0.3, float(rng.uniform(3, 5))),
                            fov_y=float(rng.uniform(30, 60)))
    scene = glpipe.Scene(objects=(obj,), lights=tuple(lights), camera=cam,
                         background=tuple(rng.random(3).round(3)), name=f"prop-{seed}")
    options = {}
    r = rng.random()
    if r < 0.25:
        options["samples"] = pick([2, 4])
    elif r < 0.6:
        options["passes"] = PASSES
    return scene, size[0], size[1], options


def check_scene(seed: int, backend: str, size=(64, 48)) -> dict:
    """Render scene ``seed`` on ``backend`` ("reference" or "gl", this process's driver) and
    check it against its own allowed set -> counts and a summary of the violations."""
    import glpipe
    from glpipe.errors import BackendError
    scene, w, h, options = random_scene(seed, size)
    try:
        frame = glpipe.render(scene, w, h, backend=backend, **options)
    except BackendError:
        if options.get("samples", 1) == 1:
            raise
        # a driver without that sample count (llvmpipe has 4 only, softpipe none): the
        # nearest it has
        options = dict(options, samples=4)
        try:
            frame = glpipe.render(scene, w, h, backend=backend, **options)
        except BackendError:
            options.pop("samples")
            frame = glpipe.render(scene, w, h, backend=backend, **options)
    result = glpipe.compare(frame, scene, mode="conformance")
    out = {"seed": seed, "pixels": w * h, "violations": int(result.violations),
           "defects": int(getattr(result, "defects", 0) or 0), "renderer": frame.renderer,
           "samples": int(frame.samples)}
    if result.violations:
        out["summary"] = result.summary()[:1500]
    return out


def run_path(name: str, seeds, size) -> dict:
    """Every seed on one path (this process: its environment is already set)."""
    backend = "reference" if name == "reference" else "gl"
    rows = []
    for seed in seeds:
        try:
            rows.append(check_scene(seed, backend, size))
        except Exception as e:          # a scene the driver cannot render (MSAA on softpipe)
            rows.append({"seed": seed, "error": f"{type(e).__name__}: {str(e)[:300]}"})
    return {"path": name, "rows": rows}


def _child(name, seeds, size) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.update(PATHS[name] or {})
    if PATHS[name] is not None:
        env["MESA_SHADER_CACHE_DIR"] = str(Path(tempfile.gettempdir()) / f"glpipe-mesa-cache-{name}")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name, "--seeds",
           ",".join(map(str, seeds)), "--size", f"{size[0]}x{size[1]}"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    if proc.returncode or not line:
        return {"path": name, "rows": [], "error": proc.stderr[-1500:]}
    return json.loads(line[-1][len("RESULT"):])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backends", default="reference,default,lp128,sse41,avx,softpipe,osmesa")
    ap.add_argument("--size", default="64x48")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--seeds", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    if args.child:
        seeds = [int(s) for s in args.seeds.split(",")]
        print("RESULT" + json.dumps(run_path(args.child, seeds, size)), flush=True)
        return 0
    seeds = list(range(args.seed, args.seed + args.scenes))
    names = [b.strip() for b in args.backends.split(",") if b.strip()]
    unknown = [b for b in names if b not in PATHS]
    if unknown:
        ap.error(f"unknown backends {unknown}; choose from {', '.join(PATHS)}")
    print(f"{len(seeds)} scenes (seeds {seeds[0]}..{seeds[-1]}), {size[0]}x{size[1]}")
    print(f"{'backend':10s} {'renderer':38s} {'scenes':>6s} {'errors':>6s} {'pixels':>9s} {'violating':>9s} "
          f"{'scenes bad':>10s} {'defects':>7s} {'s':>6s}")
    bad_total = 0
    notes = []
    for name in names:
        t = time.perf_counter()
        res = run_path(name, seeds, size) if name == "reference" else _child(name, seeds, size)
        took = time.perf_counter() - t
        rows = [r for r in res["rows"] if "error" not in r]
        errors = [r for r in res["rows"] if "error" in r]
        renderer = rows[0]["renderer"] if rows else res.get("error", "-")[-38:]
        viol = sum(r["violations"] for r in rows)
        bad = [r for r in rows if r["violations"]]
        bad_total += viol
        print(f"{name:10s} {renderer[:38]:38s} {len(rows):6d} {len(errors):6d} {sum(r['pixels'] for r in rows):9d} "
              f"{viol:9d} {len(bad):10d} {sum(r['defects'] for r in rows):7d} {took:6.0f}", flush=True)
        for r in bad[:3]:
            notes.append(f"{name} seed {r['seed']}: {r['summary']}")
        for r in errors[:2]:
            notes.append(f"{name} seed {r['seed']} not rendered: {r['error']}")
        if res.get("error"):
            notes.append(f"{name}: {res['error']}")
    for n in notes:
        print(n)
    return 1 if bad_total else 0


if __name__ == "__main__":
    sys.exit(main())
