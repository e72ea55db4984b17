"""The reference of this checkout on 1, 2 and 3 threads, and on 3 threads with every threaded
stage cut small, against a base checkout's on one thread: the same images bit for bit?

At sizes where the threaded paths run (row bands of at least 2^16 fragments, per-triangle
blocks of 2^15): the examples at 1024x768 and random scenes (``reference_ab.random_scene``:
every shading, texture use, cull mode, depth function, near-plane clipping, MSAA, the passes)
at 333x777 to 1024x768. Colour, depth and the passes compared with ``np.array_equal``.

    git worktree add --detach /tmp/base main
    python benchmarks/reference_threads_same.py --base /tmp/base [--random 24]
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

SIZES = [(640, 480), (1024, 768), (800, 600), (333, 777)]


def cut_small(new, parallel, rasterize, depth):
    """Every threaded stage in tiny pieces (as tests/test_reference_threads.py cuts them);
    returns what to restore."""
    saved = (parallel.BLOCK_FRAGMENTS, new.BAND_MIN_FRAGMENTS, new.BANDS_PER_THREAD, new.VERTICES_PER_BLOCK,
             new.TRIANGLES_PER_BLOCK, rasterize.SPAN_TRIANGLES_PER_BLOCK, depth.SCATTER_ROUNDS)
    parallel.BLOCK_FRAGMENTS, new.BAND_MIN_FRAGMENTS, new.BANDS_PER_THREAD = 700, 300, 8
    new.VERTICES_PER_BLOCK, new.TRIANGLES_PER_BLOCK, rasterize.SPAN_TRIANGLES_PER_BLOCK = 50, 40, 40
    depth.SCATTER_ROUNDS = 2
    return saved


def restore(saved, new, parallel, rasterize, depth):
    (parallel.BLOCK_FRAGMENTS, new.BAND_MIN_FRAGMENTS, new.BANDS_PER_THREAD, new.VERTICES_PER_BLOCK,
     new.TRIANGLES_PER_BLOCK, rasterize.SPAN_TRIANGLES_PER_BLOCK, depth.SCATTER_ROUNDS) = saved


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="a checkout of glpipe (its reference/ is the base)")
    ap.add_argument("--random", type=int, default=24, help="generated scenes (besides the examples)")
    ap.add_argument("--seed", type=int, default=9)
    args = ap.parse_args()
    try:
        from reference_ab import _same, load_base, random_scene
    except ImportError:
        raise SystemExit("benchmarks/reference_threads_same.py needs benchmarks/reference_ab.py (its scene "
                         "generator and base loader) beside it") from None
    import glpipe
    base = load_base(Path(args.base))
    new = importlib.import_module("glpipe.reference.render")
    parallel = importlib.import_module("glpipe.reference.parallel")
    rasterize = importlib.import_module("glpipe.reference.rasterize")
    depth = importlib.import_module("glpipe.reference.depth")
    cases = [(p.stem, glpipe.load_scene(p), 1024, 768, None, ())
             for p in sorted((HERE.parent / "examples").glob("*.toml"))]
    for i in range(args.random):
        seed = args.seed * 100000 + i
        scene, _, _, samples, passes = random_scene(seed)
        cases.append((f"random-{seed}", scene, *SIZES[i % len(SIZES)], samples, passes))
    env = os.environ.get(parallel.THREADS_ENV)
    bad = 0
    try:
        for label, scene, w, h, samples, passes in cases:
            os.environ[parallel.THREADS_ENV] = "1"
            want = base.render(scene, w, h, passes=passes, samples=samples)
            diffs = []
            for threads in (1, 2, 3):
                os.environ[parallel.THREADS_ENV] = str(threads)
                diffs.append(_same(want, new.render(scene, w, h, passes=passes, samples=samples)))
            saved = cut_small(new, parallel, rasterize, depth)
            try:
                diffs.append(_same(want, new.render(scene, w, h, passes=passes, samples=samples)))
            finally:
                restore(saved, new, parallel, rasterize, depth)
            ok = not any(diffs)
            bad += not ok
            print(f"{label:22s} {w}x{h} samples {samples} passes {len(passes)}: "
                  f"{'same bits' if ok else 'DIFFERENT (1, 2, 3 threads, cut small): ' + str(diffs)}", flush=True)
    finally:
        if env is None:
            os.environ.pop(parallel.THREADS_ENV, None)
        else:
            os.environ[parallel.THREADS_ENV] = env
    print(f"{len(cases) - bad}/{len(cases)} the same bit for bit (1, 2, 3 threads; 3 threads cut small)")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
