"""Bit identity of the reference renderer across two versions of the code: render the
examples and 60 seeded random scenes with the glpipe on PYTHONPATH, save every
array (colour, depth, and the id / normal / texcoord passes where asked), and compare with
the arrays an earlier run saved, ``np.array_equal`` on the raw bits.

    # the old code (a worktree of main), then the new
    PYTHONPATH=/tmp/base  .venv/bin/python benchmarks/reference_identity.py --save /tmp/old.npz
    PYTHONPATH=.          .venv/bin/python benchmarks/reference_identity.py --compare /tmp/old.npz

The random scenes cover sizes from 1x1 to 700x400, flat / Gouraud / Phong shading,
perspective and screen-linear interpolation, procedural and image textures in every use
(bump included) with every filter and wrap, vertex colours, two-sided lighting, back,
front and no culling, less and lequal, objects through the near plane and off screen,
several lights (spot, directional, attenuated), MSAA 2 and 4, depth-only renders, passes,
and 1 and 2 reference threads. Prints one line per differing render and a summary; exits 1
when any render differs or is missing.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PASSES = ("object_id", "face_id", "normal", "texcoord")


def _image_texture(rng, size):
    h, w = size
    return rng.random((h, w, 4)).astype(np.float32)


def random_scene(seed: int):
    """One seeded random scene and its render options (width, height, kwargs, threads)."""
    import glpipe
    from glpipe.scene import primitives
    rng = np.random.default_rng(seed)
    pick = lambda seq: seq[int(rng.integers(len(seq)))]       # noqa: E731
    objects = []
    for _ in range(int(rng.integers(1, 4))):
        kind = pick(["sphere", "torus", "cube", "plane", "barn", "sphere_small"])
        if kind == "sphere":
            mesh = primitives.sphere(int(rng.integers(6, 40)), int(rng.integers(4, 24)))
        elif kind == "sphere_small":
            mesh = primitives.sphere(int(rng.integers(60, 120)), int(rng.integers(30, 60)))
        elif kind == "torus":
            mesh = primitives.torus(int(rng.integers(8, 40)), int(rng.integers(6, 20)))
        elif kind == "cube":
            mesh = primitives.cube(int(rng.integers(1, 5)))
        elif kind == "plane":
            mesh = primitives.plane(int(rng.integers(1, 8)), size=float(rng.uniform(1, 6)))
        else:
            mesh = primitives.barn(int(rng.integers(1, 4)))
        if rng.random() < 0.2:
            import dataclasses
            colors = rng.random((len(mesh.positions), 3)).astype(np.float32)
            mesh = dataclasses.replace(mesh, colors=colors)
        shading = pick(["flat", "gouraud", "phong", "phong"])
        textures = []
        if rng.random() < 0.55:
            for use in rng.permutation(["diffuse", "color", "ambient", "specular", "bump"])[:int(rng.integers(1, 3))]:
                scale = (float(rng.uniform(0.5, 8)), float(rng.uniform(0.5, 8)))
                interp = pick(["perspective", "perspective", "affine"])
                if rng.random() < 0.5:
                    textures.append(glpipe.Texture(pick(["checker", "radial", "bricks", "wood"]), use=str(use),
                                                   scale=scale, interpolation=interp))
                else:
                    size = pick([(16, 16), (64, 32), (30, 50), (1, 1), (128, 128)])
                    textures.append(glpipe.Texture(source=f"random-{seed}-{use}.png",
                                                   image=_image_texture(rng, size), use=str(use),
                                                   filter=pick(["nearest", "linear"]),
                                                   wrap=pick(["repeat", "clamp", "mirror"]), scale=scale,
                                                   interpolation=interp,
                                                   bump_height=float(rng.uniform(0.1, 3))))
        mat = glpipe.Material(tuple(rng.random(3).round(3)), tuple(rng.random(3).round(3)),
                              tuple(rng.random(3).round(3)), float(pick([0.0, 1.0, 8.0, 32.0, 100.0])),
                              tuple((rng.random(3) * pick([0, 0, 0.3])).round(3)))
        near_plane = rng.random() < 0.2          # some objects cross the near plane or leave the view
        translate = tuple(rng.uniform(-1.5, 1.5, 3).round(3)) if not near_plane else \
            (float(rng.uniform(-3, 3)), float(rng.uniform(-2, 2)), float(rng.uniform(2.5, 4.5)))
        objects.append(glpipe.Object(
            mesh, mat, translate=translate, rotate=tuple(rng.uniform(0, 360, 3).round(2)),
            scale=float(rng.uniform(0.3, 1.5)), shading=shading,
            interpolation=pick(["perspective", "perspective", "linear"]),
            cull=pick([None, None, "back", "front", "none"]), two_sided=bool(rng.random() < 0.3),
            depth_func=pick(["less", "less", "lequal"]), textures=tuple(textures)))
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        if rng.random() < 0.3:
            lights.append(glpipe.Light(direction=tuple(rng.uniform(-1, 1, 3).round(3)),
                                       diffuse=tuple(rng.random(3).round(3))))
        else:
            spot = rng.random() < 0.3
            lights.append(glpipe.Light(position=tuple(rng.uniform(-5, 5, 3).round(3)),
                                       ambient=tuple((rng.random(3) * 0.3).round(3)),
                                       diffuse=tuple(rng.random(3).round(3)),
                                       specular=tuple(rng.random(3).round(3)),
                                       spot_direction=(0.0, 0.0, -1.0), spot_cutoff=45.0 if spot else 180.0,
                                       spot_exponent=float(pick([0.0, 2.0, 10.0])) if spot else 0.0,
                                       attenuation=pick([(1.0, 0.0, 0.0), (1.0, 0.1, 0.02)])))
    cam = glpipe.Camera(eye=(float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(3, 6))),
                        fov_y=float(rng.uniform(25, 70)), near=float(pick([0.1, 0.5, 2.0])),
                        far=float(pick([10.0, 100.0])),
                        projection=pick(["perspective", "perspective", "perspective", "orthographic"]),
                        ortho_height=float(rng.uniform(2, 5)))
    scene = glpipe.Scene(objects=tuple(objects), lights=tuple(lights), camera=cam,
                         background=tuple(rng.random(3).round(3)),
                         global_ambient=tuple((rng.random(3) * 0.2).round(3)), name=f"random-{seed}")
    width, height = pick([(1, 1), (7, 5), (64, 64), (128, 96), (256, 256), (300, 200), (512, 512), (700, 400)])
    mode = pick(["plain", "plain", "plain", "passes", "msaa", "depth_only"])
    kwargs = {}
    if mode == "passes":
        kwargs["passes"] = tuple(p for p in PASSES if rng.random() < 0.7) or ("object_id",)
    elif mode == "msaa":
        kwargs["samples"] = pick([2, 4])
    elif mode == "depth_only":
        kwargs["depth_only"] = True
    threads = pick(["1", "2"])
    return scene, width, height, kwargs, threads


def renders(n_random: int, seed0: int):
    """(name, thunk) for every render: the examples at their own size and at 97x61, then the
    random scenes."""
    import glpipe
    for path in sorted((ROOT / "examples").glob("*.toml")):
        for size in (None, (97, 61)):
            def thunk(path=path, size=size):
                os.chdir(ROOT)
                scene = glpipe.load_scene(str(path.relative_to(ROOT)))
                w, h = size or (None, None)
                return glpipe.render(scene, w, h, backend="reference")
            yield f"{path.stem}@{'own' if size is None else '97x61'}", thunk
    for i in range(n_random):
        def thunk(seed=seed0 + i):
            scene, w, h, kwargs, threads = random_scene(seed)
            os.environ["GLPIPE_REFERENCE_THREADS"] = threads
            try:
                return glpipe.render(scene, w, h, backend="reference", **kwargs)
            finally:
                os.environ.pop("GLPIPE_REFERENCE_THREADS", None)
        yield f"random-{seed0 + i}", thunk


def arrays_of(frame) -> dict:
    out = {"color": frame.color, "depth": frame.depth}
    for p in PASSES:
        v = getattr(frame, p, None)
        if v is not None:
            out[p] = v
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", help="write the arrays here (.npz)")
    g.add_argument("--compare", help="compare with the arrays saved here (.npz)")
    ap.add_argument("--random", type=int, default=60, help="how many random scenes (default 60)")
    ap.add_argument("--seed", type=int, default=1600, help="the first random scene's seed")
    args = ap.parse_args()
    import glpipe
    print(f"glpipe from {Path(glpipe.__file__).parent}", flush=True)
    got = {}
    for name, thunk in renders(args.random, args.seed):
        for k, v in arrays_of(thunk()).items():
            got[f"{name}/{k}"] = np.ascontiguousarray(v)
    if args.save:
        np.savez_compressed(args.save, **got)
        print(f"saved {len(got)} arrays of {len({k.split('/')[0] for k in got})} renders to {args.save}")
        return 0
    with np.load(args.compare) as old:
        want = {k: old[k] for k in old.files}
    bad = sorted(k for k in set(want) | set(got)
                 if k not in want or k not in got or want[k].dtype != got[k].dtype
                 or want[k].shape != got[k].shape or not np.array_equal(want[k].view(np.uint8), got[k].view(np.uint8)))
    for k in bad:
        why = "missing in the new run" if k not in got else "missing in the saved run" if k not in want else \
            f"{int((want[k] != got[k]).reshape(want[k].shape[0], -1).any(axis=1).sum())} rows differ"
        print(f"DIFFERS {k}: {why}")
    renders_n = len({k.split('/')[0] for k in got})
    print(f"{len(got) - len(bad)} of {len(got)} arrays ({renders_n} renders) bit-identical; "
          f"{len(bad)} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
