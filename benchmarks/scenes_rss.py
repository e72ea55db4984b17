"""GL resident memory over 1,000 distinct scenes through one renderer (issue 16, target 6).

    PYTHONPATH=. .venv/bin/python benchmarks/scenes_rss.py               # 1000 scenes, 64², RSS every 100
    PYTHONPATH=. .venv/bin/python benchmarks/scenes_rss.py --scenes 3000 --every 250
    ... --json     # one JSON line (what benchmarks/run.py reads)

Each scene is new: its own mesh (a sphere, torus or cube of its own tessellation), material,
lights (1-4; point, directional, spot or attenuated), an image texture of its own texels
(16²-128², its own filter and wrap) or a procedural one, shading and interpolation. The
program each needs (its shader defines: shading, interpolation, light count and kinds, the
texture's use and kind) is one of 80 combinations, drawn at random, more than the 64 programs
a context keeps (glpipe.gl.context.MAX_PROGRAMS), so the loop also compiles, evicts and
compiles again. Every scene is rendered once at 64² on the process's one GL context and
dropped; after every ``--every`` scenes the garbage is collected and VmRSS
(/proc/self/status) sampled.

Printed: the samples, the growth after the warm-up (the first ``--warmup`` scenes, default
200: the program cache fills to 64 and the driver's pools reach their working size), the
least-squares slope over the samples after it, and what the context's caches hold at the end
(glpipe.gl.context.GLContext.cache_stats). PASS when the growth after warm-up is under 5 MB.

``--keep-freed-heap`` turns off the malloc_trim glpipe does when it evicts a program
(glpipe.gl.context.return_freed_heap), to see the difference: without it the driver's freed
compile memory stays on glibc's heap and the resident set climbs 10-15 MB over the first
~1,500 scenes before it levels off. ``MESA_SHADER_CACHE_DISABLE=true`` compiles every
program (benchmarks/run.py runs this script so); with Mesa's disk cache warm, compiles
are loads and the figures differ.
"""
from __future__ import annotations

import argparse
import gc
import itertools
import json
import time

import numpy as np

T_FLAT_MB = 5.0      # growth after warm-up within noise: a leak of even 5 KiB per scene shows as 4 MB


def rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


# (shading, interpolation, light kind, lights, texture) -> one program each; 80 of them
_SHADINGS = ("flat", "gouraud", "phong")
_INTERP = ("perspective", "linear")
_LIGHT_KINDS = ("point", "directional", "spot", "attenuated")
_TEXTURES = ("none", "image-diffuse", "image-color", "image-specular", "checker-diffuse", "wood-ambient",
             "bricks-bump")


def combos(n: int = 80) -> list:
    every = list(itertools.product(_SHADINGS, _INTERP, _LIGHT_KINDS, (1, 2, 3, 4), _TEXTURES))
    rng = np.random.default_rng(16)
    return [every[i] for i in rng.choice(len(every), n, replace=False)]


def scene(i: int, combo, rng):
    """Scene number ``i`` for one program combination: every other part its own."""
    from glpipe import Camera, Light, Material, Object, Scene, Texture
    from glpipe.scene import primitives
    shading, interp, kind, n_lights, tex = combo
    form = i % 3
    a, b = 8 + i % 29, 6 + (i // 29) % 17
    mesh = (primitives.sphere(a, b) if form == 0 else primitives.torus(a, b) if form == 1 else primitives.cube())
    lights = []
    for k in range(n_lights):
        p = tuple(float(x) for x in rng.uniform(-4, 4, 3) + (0, 0, 5))
        col = tuple(float(x) for x in rng.uniform(0.3, 1.0, 3))
        if kind == "directional":
            lights.append(Light(direction=p, diffuse=col))
        elif kind == "spot":
            lights.append(Light(position=p, diffuse=col, spot_direction=tuple(-x for x in p),
                                spot_cutoff=float(rng.uniform(20, 60)), spot_exponent=float(rng.uniform(0, 8))))
        elif kind == "attenuated":
            lights.append(Light(position=p, diffuse=col, attenuation=(1.0, float(rng.uniform(0, 0.2)), 0.0)))
        else:
            lights.append(Light(position=p, diffuse=col))
    textures = ()
    if tex != "none":
        source, use = tex.split("-")
        if source == "image":
            s = int(rng.integers(16, 129))
            image = np.ones((s, s, 4), np.float32)
            image[..., :3] = rng.random((s, s, 3), np.float32)
            textures = (Texture(f"scene{i}", image=image, use=use, filter=("nearest", "linear")[i % 2],
                                wrap=("repeat", "clamp", "mirror")[i % 3]),)
        else:
            textures = (Texture(source, use=use, scale=(float(rng.integers(1, 9)),) * 2),)
    m = rng.uniform(0, 1, (3, 3))
    material = Material(tuple(m[0] * 0.3), tuple(m[1]), tuple(m[2]), float(rng.uniform(4, 100)))
    obj = Object(mesh, material, shading=shading, interpolation=interp, textures=textures,
                 rotate=tuple(float(x) for x in rng.uniform(0, 360, 3)))
    return Scene(objects=(obj,), lights=tuple(lights), camera=Camera(eye=(0.0, 0.5, 3.0)), name=f"rss-{i}")


def run(n_scenes: int = 1000, every: int = 100, warmup: int = 200, size: int = 64, backend: str = "gl",
        keep_freed_heap: bool = False) -> dict:
    import os
    import glpipe
    from glpipe.gl import context
    from glpipe.gl.context import get_context
    if keep_freed_heap:      # as before glpipe handed the heap back on eviction, for comparison
        context.return_freed_heap = lambda: None
    gl = get_context(None if backend == "gl" else backend)
    table = combos()
    rng = np.random.default_rng(1000)
    samples = [(0, rss_bytes())]
    t0 = time.perf_counter()
    for i in range(n_scenes):
        sc = scene(i, table[int(rng.integers(len(table)))], rng)
        glpipe.render(sc, size, size, backend=backend)
        del sc
        if (i + 1) % every == 0:
            gc.collect()
            samples.append((i + 1, rss_bytes()))
    elapsed = time.perf_counter() - t0
    after = [(k, r) for k, r in samples if k >= warmup]
    growth = after[-1][1] - after[0][1] if len(after) >= 2 else None
    slope = None
    if len(after) >= 2:
        x = np.array([k for k, _ in after], float)
        y = np.array([r for _, r in after], float)
        slope = float(np.polyfit(x, y, 1)[0])          # bytes per scene
    return {"scenes": n_scenes, "every": every, "warmup": warmup, "size": size, "combos": len(table),
            "samples": samples, "growth_after_warmup": growth, "slope_bytes_per_scene": slope,
            "pass": None if growth is None else growth < T_FLAT_MB * 1e6, "limit_mb": T_FLAT_MB, "seconds": elapsed,
            "cache": gl.cache_stats(), "peak_rss": _vm_hwm(), "keep_freed_heap": keep_freed_heap,
            "shader_disk_cache": os.environ.get("MESA_SHADER_CACHE_DISABLE", "") not in ("true", "1")}


def _vm_hwm() -> int | None:
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    return None


def summary(r: dict) -> str:
    s = ", ".join(f"{k}: {v / 2**20:.1f}" for k, v in r["samples"])
    c = r["cache"]
    return (f"GL RSS over {r['scenes']} distinct scenes ({r['combos']} programs drawn at random, "
            f"{r['size']}², {r['seconds']:.0f} s; Mesa's shader disk cache "
            f"{'on' if r['shader_disk_cache'] else 'off'}{'; freed heap kept' if r['keep_freed_heap'] else ''}), "
            f"MiB after N scenes: {s}\n"
            f"growth after the first {r['warmup']}: {r['growth_after_warmup'] / 1e6:+.2f} MB, slope "
            f"{r['slope_bytes_per_scene'] * 100 / 1e3:+.1f} kB per 100 scenes (target: growth < {T_FLAT_MB:g} MB): "
            f"{'PASS' if r['pass'] else 'MISS'}\n"
            f"the context holds at the end: {c['programs']} programs, {c['objects']} buffers/textures/vertex "
            f"arrays ({c['bytes'] / 2**20:.2f} MiB), {c['framebuffers']} framebuffer(s), {c['uniform_sets']} "
            f"uniform sets")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=1000)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--backend", default="gl")
    ap.add_argument("--keep-freed-heap", action="store_true",
                    help="no malloc_trim on program eviction (glpipe.gl.context.return_freed_heap), as before")
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    a = ap.parse_args()
    r = run(a.scenes, a.every, a.warmup, a.size, a.backend, a.keep_freed_heap)
    print(json.dumps(r) if a.json else summary(r))


if __name__ == "__main__":
    main()
