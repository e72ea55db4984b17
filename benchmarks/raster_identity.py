"""The reference's images before and after a change, compared bit for bit.

Loads the ``reference/`` package of another checkout (``--base``, e.g. a ``git worktree add
--detach /tmp/base main``) beside this one's, renders the same scenes with both in one
process and compares colour, depth and the passes (object and face id, normal, texcoord)
as bytes: every example, random scenes (sizes, shadings, textures, two-sided, clipped
soups through the near and far planes and behind the eye, cull modes, slivers, depth
functions, MSAA, a few through the CPU model of the shaders) and the benchmark's 1M-sphere
and terrain meshes at small sizes. Exits 1 on any difference.

    python benchmarks/raster_identity.py --base /tmp/base            # everything (a few minutes)
    python benchmarks/raster_identity.py --base /tmp/base --quick    # fewer random scenes, no big meshes
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
import types
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

PASSES = ("object_id", "face_id", "normal", "texcoord")


def load_base(base: Path):
    """The render module of ``base``/reference, imported as package ``glpipe_base_reference``
    (its own modules, this checkout's glpipe for the rest)."""
    pkg = base / "reference"
    if not (pkg / "__init__.py").exists():
        raise SystemExit(f"--base {base}: no reference/__init__.py there; give a checkout of the code to compare with")
    name = "glpipe_base_reference"
    # the package without its __init__ (which refuses a second name): its modules only
    mod = types.ModuleType(name)
    mod.__path__ = [str(pkg)]
    sys.modules[name] = mod
    return importlib.import_module(name + ".render")


def soup_mesh(rng, n, spread, scale, closed=False):
    from glpipe import Mesh
    centres = rng.uniform(-spread, spread, (n, 1, 3))
    pos = centres + rng.normal(scale=scale, size=(n, 3, 3))
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(n * 3).reshape(-1, 3)
    tc = rng.uniform(0, 1, (n * 3, 2))
    return Mesh(pos.reshape(-1, 3).astype(np.float32), nrm.astype(np.float32), idx, idx, texcoords=tc,
                face_texcoords=idx, closed=closed, name="soup")


def sliver_mesh(rng, n):
    """Thin triangles: two corners a few units apart, the third a hair off the segment."""
    from glpipe import Mesh
    a = rng.uniform(-1.2, 1.2, (n, 3))
    b = a + rng.normal(scale=0.3, size=(n, 3))
    t = rng.uniform(0.05, 0.95, (n, 1))
    c = a + t * (b - a) + rng.normal(scale=rng.choice([1e-6, 1e-4, 1e-3], (n, 1)), size=(n, 3))
    pos = np.stack([a, b, c], axis=1).reshape(-1, 3).astype(np.float32)
    idx = np.arange(3 * n).reshape(-1, 3)
    nrm = np.tile(np.array([[0, 0, 1]], np.float32), (3 * n, 1))
    return Mesh(pos, nrm, idx, idx, closed=False, name="slivers")


def random_scenes(rng, count):
    """(name, scene, width, height, options) of random scenes."""
    import glpipe
    from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
    from glpipe.scene import primitives
    lights = [Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1)),
              Light(direction=(-1, -0.5, -1), diffuse=(0.2, 0.3, 0.6), specular=(0.2, 0.3, 0.6))]
    sizes = [(32, 24), (64, 48), (97, 61), (160, 120), (256, 256), (301, 203)]
    out = []
    for i in range(count):
        kind = ["sphere", "torus", "soup", "soup-eye", "slivers", "plane-near", "cube"][i % 7]
        shading = ["flat", "gouraud", "phong"][rng.integers(3)]
        cull = ["none", "back", "front"][rng.integers(3)]
        two_sided = bool(rng.integers(2))
        interp = "linear" if rng.random() < 0.25 else "perspective"
        tex = ()
        r = rng.random()
        if r < 0.25:
            tex = (Texture("checker", use="diffuse", scale=(4, 4),
                           interpolation="affine" if rng.random() < 0.3 else "perspective"),)
        elif r < 0.35:
            tex = (Texture("checker", use="bump", scale=(6, 6)),)
        depth_func = "lequal" if rng.random() < 0.3 else "less"
        mat = MATERIAL_PRESETS[["red_plastic", "shiny", "plastic", "matte"][rng.integers(4)]]
        cam = Camera(eye=(0, 0.4, 3.2))
        objs = []
        if kind == "sphere":
            n = int(rng.integers(6, 120))
            objs = [Object(primitives.sphere(n, max(n // 2, 3)), mat, shading=shading, cull=cull,
                           two_sided=two_sided, interpolation=interp, textures=tex, depth_func=depth_func,
                           rotate=tuple(rng.uniform(0, 90, 3)))]
            if rng.random() < 0.5:      # partly outside the view: clipped by the side planes
                cam = Camera(eye=(0.9, 0.3, 1.6))
        elif kind == "torus":
            objs = [Object(primitives.torus(int(rng.integers(8, 60)), int(rng.integers(6, 30))), mat,
                           shading=shading, cull=cull, two_sided=two_sided, textures=tex, depth_func=depth_func),
                    Object(primitives.plane(4), MATERIAL_PRESETS["matte"], translate=(0, -0.6, 0), scale=3,
                           shading=shading, depth_func=depth_func)]
            cam = Camera(eye=(0, 1.5, 2.5))
        elif kind in ("soup", "soup-eye"):
            eye = kind == "soup-eye"
            objs = [Object(soup_mesh(rng, int(rng.integers(50, 600)), 4.0 if eye else 1.5, 0.6), mat,
                           shading=shading, cull=cull, two_sided=two_sided, interpolation=interp, textures=tex,
                           depth_func=depth_func)]
            if eye:   # around the eye: through the near and far planes, corners behind it
                cam = Camera(eye=(0, 0, 0), target=(0.3, -0.2, -1), near=0.3, far=6)
        elif kind == "slivers":
            objs = [Object(sliver_mesh(rng, int(rng.integers(100, 2000))), mat, shading=shading, cull=cull,
                           two_sided=two_sided, depth_func=depth_func)]
            if rng.random() < 0.5:
                cam = Camera(eye=(0.8, 0, 1.4))
        elif kind == "plane-near":
            objs = [Object(primitives.plane(int(rng.integers(1, 20))), mat, scale=float(rng.uniform(5, 100)),
                           shading=shading, interpolation=interp, textures=tex, cull=cull)]
            cam = Camera(eye=(0, float(rng.uniform(0.2, 2)), 2), target=(0, 0, -3), near=0.1)
        else:
            objs = [Object(primitives.cube(), mat, shading=shading, cull=cull, textures=tex,
                           rotate=tuple(rng.uniform(0, 90, 3)), scale=float(rng.uniform(0.5, 3)))]
            cam = Camera(eye=(0, 0.3, float(rng.uniform(1.2, 4))))
        w, h = sizes[rng.integers(len(sizes))]
        scene = Scene(objects=tuple(objs), lights=tuple(lights[:1 + rng.integers(2)]), camera=cam,
                      name=f"random-{i}")
        r = rng.random()
        opts = {}
        if r < 0.15:
            opts = {"samples": int(rng.choice([2, 4]))}
        elif r < 0.45:
            opts = {"passes": PASSES}
        elif r < 0.5:
            opts = {"depth_only": True}
        elif r < 0.55 and not (w * h > 160 * 120):
            opts = {"shaders": str(ROOT / "shaders")}
        out.append((f"random-{i} {kind} {shading} cull={cull} {w}x{h} {opts.get('samples', '')}"
                    f"{'passes' if 'passes' in opts else ''}{'glsl' if 'shaders' in opts else ''}", scene, w, h, opts))
    return out


def example_scenes():
    import glpipe
    from glpipe.scene.blending import per_fragment
    out = []
    for path in sorted((ROOT / "examples").glob("*.toml")):
        scene = glpipe.load_scene(path)
        out.append((f"example {path.name}", scene, 160, 120, {}))
        # passes are refused beside blended, cut-out or depth-less objects (not defined there)
        if not any(per_fragment(o) for o in scene.objects):
            out.append((f"example {path.name} passes", scene, 97, 61, {"passes": PASSES}))
    return out


def big_scenes():
    import run as B
    out = []
    for label, sizes in (("sphere-1M", (64, 128)), ("terrain-obj-500k", (64, 128)), ("sphere-100k", (512,))):
        path = B.CACHE / f"mesh-{label}.npz"
        if not path.exists():
            print(f"note: {path} is missing (benchmarks/run.py makes it); {label} skipped")
            continue
        mesh = B.load_mesh(path)
        for shading in ("gouraud", "textured"):
            base, tex = B.texture_of(shading)
            scene = B.build_scene(mesh, B.mesh_kind(label), base, tex)
            for s in sizes:
                out.append((f"{label} {s} {shading}", scene, s, s, {}))
        out.append((f"{label} 96 passes", B.build_scene(mesh, B.mesh_kind(label), "gouraud", None), 96, 96,
                    {"passes": PASSES}))
    return out


def same(a, b) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, type=Path, help="a checkout of the code to compare with")
    ap.add_argument("--quick", action="store_true", help="40 random scenes and the examples, no big meshes")
    ap.add_argument("--random", type=int, default=None, help="random scenes (default 120, 40 with --quick)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    base_render = load_base(args.base.resolve())
    new_render = importlib.import_module("glpipe.reference.render")
    rng = np.random.default_rng(args.seed)
    scenes = example_scenes() + random_scenes(rng, args.random if args.random is not None else (40 if args.quick else 120))
    if not args.quick:
        scenes += big_scenes()
    bad = 0
    t0 = time.perf_counter()
    for name, scene, w, h, opts in scenes:
        a = base_render.render(scene, w, h, **opts)
        b = new_render.render(scene, w, h, **opts)
        fields = ["color", "depth"] + list(opts.get("passes", ()))
        diff = [f for f in fields if not same(getattr(a, f), getattr(b, f))]
        drawn = int((a.color[..., 3] > 0).sum()) if not opts.get("depth_only") else int((a.depth < 1).sum())
        if diff:
            bad += 1
            print(f"DIFFERENT {name}: {', '.join(diff)} ({drawn} pixels drawn)", flush=True)
        elif drawn == 0:
            print(f"same (empty) {name}")
    print(f"{len(scenes) - bad} of {len(scenes)} scenes bit-identical ({time.perf_counter() - t0:.0f} s)")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
