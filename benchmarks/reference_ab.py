"""The reference renderer of this checkout against another checkout's (a base, e.g. main), in
one process: the same images bit for bit, and the time of each, frames interleaved.

The base's ``reference/`` folder is loaded as a second package (``glpipe_base_reference``,
its ``__init__`` skipped, so its guard against a second import does not fire); everything
outside ``reference/`` (glpipe.scene, glpipe.frame) is this checkout's, shared by both.

    git worktree add --detach /tmp/base main
    python benchmarks/reference_ab.py --base /tmp/base check            # examples + random scenes
    python benchmarks/reference_ab.py --base /tmp/base check --random 60 --seed 3
    python benchmarks/reference_ab.py --base /tmp/base check --size 1280x960 --block 300   # big; many blocks
    python benchmarks/reference_ab.py --base /tmp/base time sphere-1k:2048:textured sphere-1k:1024:gouraud
    python benchmarks/reference_ab.py --base /tmp/base time terrain-obj-500k:2048:gouraud   # the OBJ terrain

check: renders every example (its own size, its samples) and ``--random`` generated scenes
(sizes 1x1 to 300x220; flat, Gouraud, Phong; perspective and screen-linear interpolation;
procedural and image textures of every use, bump maps, affine coordinates; one- and
two-sided; cull modes; depth functions; near-plane clipping; several lights, spot and
directional; vertex colours; MSAA 2 and 4; the id/normal/texcoord passes) with both and
compares colour, depth and the passes with ``np.array_equal`` (NaN equal to NaN).
time: per row (mesh:size:shading as benchmarks/run.py builds it), ``--frames`` frames of
each, interleaved (base, new, base, new, ...), CPU time (``time.process_time``) and the
per-stage ``frame.timings``, medians; best run with GLPIPE_REFERENCE_THREADS=1. With
``--gl`` glpipe's GL frames are interleaved too (GL twice, the second timed, base, new, ...)
and the wall-time medians and each reference's ratio to GL are printed beside (issue 24's
ref/GL target, side by side).
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import statistics
import sys
import time
import types
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from run import SPHERES, build_scene, texture_of  # noqa: E402

STAGES = ("vertex", "clip", "rasterize", "depth", "shade", "output")
PASSES = ("object_id", "face_id", "normal", "texcoord")


def load_base(root: Path):
    """The ``render`` module of the reference in checkout ``root``, as a package of its own."""
    folder = Path(root).resolve() / "reference"
    if not (folder / "render.py").is_file():
        raise SystemExit(f"--base {root}: no reference/render.py there; give a checkout of glpipe "
                         "(git worktree add --detach /tmp/base main)")
    name = "glpipe_base_reference"
    pkg = types.ModuleType(name)
    pkg.__path__ = [str(folder)]
    pkg.__package__ = name
    sys.modules[name] = pkg
    return importlib.import_module(f"{name}.render")


def new_render():
    return importlib.import_module("glpipe.reference.render")


# ------------------------------------------------------------------ scenes
def _image(rng, h, w):
    img = np.ones((h, w, 4), np.float32)
    img[..., :3] = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)
    return img


def random_scene(seed: int):
    """One generated scene and its render arguments (width, height, samples, passes)."""
    from glpipe import MATERIAL_PRESETS, Camera, Light, Material, Mesh, Object, Scene, Texture
    from glpipe.scene import primitives
    rng = np.random.default_rng(seed)
    pick = lambda seq: seq[int(rng.integers(len(seq)))]    # noqa: E731
    objs = []
    for k in range(int(rng.integers(1, 4))):
        kind = pick(["sphere", "torus", "cube", "soup", "plane"])
        if kind == "soup":
            n = int(rng.integers(20, 300))
            pos = rng.uniform(-1.5, 1.5, (n, 1, 3)) + rng.normal(scale=0.5, size=(n, 3, 3))
            nrm = rng.normal(size=(n * 3, 3))
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            idx = np.arange(n * 3).reshape(-1, 3)
            st = rng.uniform(-2, 2, (n * 3, 2))
            colors = rng.uniform(0, 1, (n * 3, 3)) if rng.random() < 0.3 else None
            mesh = Mesh(pos.reshape(-1, 3), nrm, idx, idx, texcoords=st, face_texcoords=idx, closed=False,
                        name=f"soup{k}", colors=colors)
        elif kind == "sphere":
            mesh = primitives.sphere(int(rng.integers(6, 40)), int(rng.integers(4, 24)))
        elif kind == "torus":
            mesh = primitives.torus(int(rng.integers(8, 40)), int(rng.integers(6, 20)))
        elif kind == "cube":
            mesh = primitives.cube(int(rng.integers(1, 4)))
        else:
            mesh = primitives.plane(int(rng.integers(1, 6)))
        shading = pick(["flat", "gouraud", "phong", "phong"])
        textures = []
        if rng.random() < 0.6 and mesh.face_texcoords is not None:
            uses = list(rng.permutation(["color", "ambient", "diffuse", "specular", "bump"]))
            for use in uses[:int(rng.integers(1, 4))]:
                interp = pick(["perspective", "perspective", "affine"])
                scale = tuple(float(v) for v in rng.uniform(0.5, 6, 2))
                if rng.random() < 0.5:
                    src = pick(["checker", "radial", "bricks", "wood"])
                    textures.append(Texture(src, use=use, scale=scale, interpolation=interp,
                                            bump_height=float(rng.uniform(0.05, 2))))
                else:
                    h, w = pick([(8, 8), (16, 32), (5, 7), (64, 64), (3, 12)])
                    textures.append(Texture("img.png", image=_image(rng, h, w), use=use, scale=scale,
                                            filter=pick(["nearest", "linear"]),
                                            wrap=pick(["repeat", "clamp", "mirror"]), interpolation=interp,
                                            bump_height=float(rng.uniform(0.05, 2))))
        mat = pick(list(MATERIAL_PRESETS.values())) if rng.random() < 0.6 else Material(
            tuple(rng.uniform(0, 1, 3)), tuple(rng.uniform(0, 1, 3)), tuple(rng.uniform(0, 1, 3)),
            float(pick([0.0, 1.0, 7.5, 32.0, 128.0])), emission=tuple(rng.uniform(0, 0.3, 3)))
        objs.append(Object(mesh, mat, translate=tuple(rng.uniform(-1, 1, 3)),
                           rotate=tuple(rng.uniform(0, 360, 3)), scale=float(rng.uniform(0.4, 1.5)),
                           shading=shading, interpolation=pick(["perspective", "perspective", "linear"]),
                           cull=pick([None, "none", "back", "front"]), two_sided=bool(rng.random() < 0.4),
                           depth_func=pick(["less", "less", "lequal"]),
                           textures=tuple(textures)))
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        if rng.random() < 0.3:
            lights.append(Light(direction=tuple(rng.normal(size=3)), ambient=tuple(rng.uniform(0, 0.2, 3)),
                                diffuse=tuple(rng.uniform(0, 1, 3)), specular=tuple(rng.uniform(0, 1, 3))))
        else:
            spot = rng.random() < 0.3
            lights.append(Light(position=tuple(rng.uniform(-5, 5, 3)), ambient=tuple(rng.uniform(0, 0.2, 3)),
                                diffuse=tuple(rng.uniform(0, 1, 3)), specular=tuple(rng.uniform(0, 1, 3)),
                                spot_direction=tuple(rng.normal(size=3)) if spot else (0.0, 0.0, -1.0),
                                spot_cutoff=float(rng.uniform(10, 80)) if spot else 180.0,
                                spot_exponent=float(pick([0.0, 2.0, 10.0])) if spot else 0.0,
                                attenuation=pick([(1.0, 0.0, 0.0), (1.0, 0.2, 0.05)])))
    # the eye close enough that the near plane cuts some objects (clipping)
    eye = tuple(rng.uniform(-1, 1, 3) + np.array([0, 0, pick([1.2, 2.5, 4.0])]))
    cam = Camera(eye=eye, target=(0.0, 0.0, 0.0), fov_y=float(rng.uniform(30, 70)),
                 near=float(pick([0.05, 0.5, 1.0])), far=float(pick([6.0, 20.0])),
                 projection="orthographic" if rng.random() < 0.15 else "perspective")
    scene = Scene(objects=tuple(objs), lights=tuple(lights), camera=cam,
                  background=tuple(rng.uniform(0, 0.3, 3)), global_ambient=tuple(rng.uniform(0, 0.1, 3)),
                  name=f"random-{seed}")
    w, h = pick([(1, 1), (17, 9), (64, 48), (160, 120), (300, 220), (128, 128)])
    samples = pick([1, 1, 1, 2, 4])
    passes = PASSES if samples == 1 and rng.random() < 0.3 else ()
    return scene, w, h, samples, passes


def _same(a, b) -> list[str]:
    bad = []
    for name in ("color", "depth", *PASSES):
        va, vb = getattr(a, name, None), getattr(b, name, None)
        if (va is None) != (vb is None):
            bad.append(name)
        elif va is not None and not np.array_equal(va, vb, equal_nan=va.dtype.kind == "f"):
            bad.append(name)
    return bad


def check(base, new, args) -> int:
    import glpipe
    cases = []
    for path in sorted((HERE.parent / "examples").glob("*.toml")):
        w, h = (int(v) for v in args.size.split("x")) if args.size else (None, None)
        cases.append((path.stem, lambda path=path, w=w, h=h: (glpipe.load_scene(path), w, h, None, ())))
    for i in range(args.random):
        seed = args.seed * 100000 + i
        cases.append((f"random-{seed}", lambda seed=seed: random_scene(seed)))
    failed = 0
    for label, make in cases:
        scene, w, h, samples, passes = make()
        frames = [r.render(scene, w, h, passes=passes, samples=samples) for r in (base, new)]
        bad = _same(*frames)
        failed += bool(bad)
        shape = frames[0].color.shape
        covered = float((frames[1].color[..., 3] > 0).mean())
        print(f"{label:24s} {shape[1]}x{shape[0]} samples {frames[0].samples} passes {len(passes)} "
              f"covered {covered:4.0%}: "
              f"{'DIFFERENT ' + ', '.join(bad) if bad else 'same bits'}", flush=True)
    print(f"{len(cases) - failed}/{len(cases)} the same bit for bit")
    return 1 if failed else 0


def _terrain(label: str):
    """The benchmark's OBJ terrain (benchmarks/run.py make_meshes: written once to
    benchmarks/.cache/, then loaded)."""
    from run import make_meshes
    meshes = make_meshes([], True, lambda msg: print(msg, file=sys.stderr))
    if label not in meshes:
        raise SystemExit(f"no mesh {label!r}: the OBJ rows are {sorted(meshes) or 'unavailable'}")
    return meshes[label][0]


def time_rows(base, new, args) -> int:
    from glpipe.scene.primitives import sphere
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {os.cpu_count()} CPUs; "
          f"GLPIPE_REFERENCE_THREADS={os.environ.get('GLPIPE_REFERENCE_THREADS', '(all)')}")
    gl_cols = "GL ms | base wall ms | new wall ms | base/GL | new/GL | " if args.gl else ""
    print(f"| row | fragments | {gl_cols}base CPU ms | new CPU ms | new/base | stage: base -> new ms (ns/fragment) |")
    print("|---|---|" + "---|" * (5 if args.gl else 0) + "---|---|---|---|")
    for row in args.rows:
        label, size, shading = row.split(":")
        size = int(size)
        mesh_label = label if label.startswith("sphere-") else f"sphere-{label}"
        glshading, tex = texture_of(shading)
        image = None
        if tex == "image":
            from run import IMAGE_SIZE, write_image
            image = str(HERE / ".cache" / f"image-{IMAGE_SIZE}.png")
            if not Path(image).exists():
                Path(image).parent.mkdir(parents=True, exist_ok=True)
                write_image(Path(image), IMAGE_SIZE)
        if label.startswith("terrain"):
            scene = build_scene(_terrain(label), "terrain", glshading, tex, image)
        else:
            scene = build_scene(sphere(*SPHERES[mesh_label]), "sphere", glshading, tex, image)
        results = {"base": [], "new": []}
        walls = {"gl": [], "base": [], "new": []}
        renderers = [("base", base.render), ("new", new.render)]
        if args.gl:
            import glpipe
            renderers.insert(0, ("gl", lambda scene, w, h: glpipe.render(scene, w, h, backend="gl")))
        frames = {}
        for who, r in renderers:        # warm-up
            frames[who] = r(scene, size, size)
        same = not _same(frames["base"], frames["new"])
        n_frag = int((frames["new"].color[..., 3] > 0).sum())
        for _ in range(args.frames):
            # interleaved (GL, base, new, GL, ...): load from other processes hits all alike
            for who, r in renderers:
                if who == "gl":
                    # an untimed GL frame first: after the references' frames llvmpipe's threads
                    # are asleep and its state out of the caches, which made the next GL frame
                    # 2-5x slower than in a loop of its own (benchmarks/run.py times GL so)
                    r(scene, size, size)
                w, c = time.perf_counter(), time.process_time()
                f = r(scene, size, size)
                walls[who].append(time.perf_counter() - w)
                if who != "gl":
                    results[who].append((time.process_time() - c, f.timings))
        med = {who: statistics.median(t for t, _ in v) for who, v in results.items()}
        gl_cells = ""
        if args.gl:
            wm = {who: statistics.median(v) for who, v in walls.items()}
            gl_cells = (f"{1e3 * wm['gl']:.2f} | {1e3 * wm['base']:.1f} | {1e3 * wm['new']:.1f} | "
                        f"{wm['base'] / wm['gl']:.1f} | {wm['new'] / wm['gl']:.1f} | ")
        stages = []
        for s in STAGES:
            b = statistics.median(tm.get(s, 0.0) for _, tm in results["base"])
            n = statistics.median(tm.get(s, 0.0) for _, tm in results["new"])
            if max(b, n) > 0.002:
                stages.append(f"{s} {1e3 * b:.0f} -> {1e3 * n:.0f} ({1e9 * b / n_frag:.0f} -> "
                              f"{1e9 * n / n_frag:.0f})")
        print(f"| {row} | {n_frag} | {gl_cells}{1e3 * med['base']:.0f} | {1e3 * med['new']:.0f} | "
              f"{med['new'] / med['base']:.2f} | {'; '.join(stages)}{'' if same else ' | IMAGES DIFFER'} |",
              flush=True)
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="a checkout of glpipe (its reference/ is the base)")
    sub = ap.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("check")
    c.add_argument("--random", type=int, default=40, help="generated scenes (besides the examples)")
    c.add_argument("--seed", type=int, default=1)
    c.add_argument("--size", default=None, help="WxH for the examples (default: their own)")
    c.add_argument("--block", type=int, default=None,
                   help="fragments per block (parallel.BLOCK_FRAGMENTS) in both, e.g. 300 to split "
                        "the small images into many blocks and bands")
    t = sub.add_parser("time")
    t.add_argument("rows", nargs="+", help="mesh:size:shading, e.g. sphere-1k:2048:textured, terrain-obj-500k:2048:gouraud "
                                            "(shadings: gouraud, phong, textured, image)")
    t.add_argument("--frames", type=int, default=5)
    t.add_argument("--gl", action="store_true",
                   help="GL frames too, interleaved with both references' (GL twice, the second timed, base, "
                        "new, ...): their "
                        "median wall ms and each reference's ratio to GL, side by side in one process")
    args = ap.parse_args()
    base, new = load_base(Path(args.base)), new_render()
    if getattr(args, "block", None):
        for r in (base, new):
            parallel = importlib.import_module(r.__name__.rpartition(".")[0] + ".parallel")
            parallel.BLOCK_FRAGMENTS = args.block
            r.BAND_MIN_FRAGMENTS = min(r.BAND_MIN_FRAGMENTS, args.block)
    sys.exit(check(base, new, args) if args.mode == "check" else time_rows(base, new, args))


if __name__ == "__main__":
    main()
