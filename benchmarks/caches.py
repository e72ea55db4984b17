"""What glpipe's caches hold after many sizes and many scenes (issue 12, item 12).

    .venv/bin/python benchmarks/caches.py                 # 20000 sizes, 300 scenes, 256² textures
    .venv/bin/python benchmarks/caches.py --sizes 3000 --scenes 100

1. one scene rendered (GL) at N different sizes: RSS growth, sizes held by prepare's cache;
2. S distinct scenes (own mesh, own 256² image texture, 48 shading/light/texture
   combinations, so 48 programs) rendered one after another on one GL context, each
   deleted after its render: RSS growth, the context's cached objects and bytes afterwards.
Runs against whatever glpipe is on the path (so the same script measures an older checkout).
"""
from __future__ import annotations

import argparse
import gc

import numpy as np

import glpipe
from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
from glpipe.scene import prepare as P
from glpipe.scene import primitives


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def held(gl) -> str:
    if hasattr(gl, "cache_stats"):
        s = gl.cache_stats()
        return (f"{s['objects']} cached GPU objects ({s['bytes'] / 2**20:.1f} MiB), "
                f"{s['programs']} programs, {s['uniform_sets']} uniform sets")
    return f"{len(gl.meshes)} cached GPU objects, {len(gl.programs)} programs"


def scene(i: int, tex_size: int) -> Scene:
    rng = np.random.default_rng(i)
    image = np.ones((tex_size, tex_size, 4), np.float32)
    image[..., :3] = rng.random((tex_size, tex_size, 3), np.float32)
    shading = ("flat", "gouraud", "phong")[i % 3]
    n_lights = 1 + (i // 3) % 8
    use = ("diffuse", "color")[(i // 24) % 2]
    lights = [Light(position=(2 - k, 3, 4)) for k in range(n_lights)]
    return Scene(objects=[Object(primitives.sphere(48, 32), MATERIAL_PRESETS["plastic"], shading=shading,
                                 textures=[Texture(f"img{i}", image=image, use=use)])],
                 lights=lights, camera=Camera(eye=(0, 0.5, 3)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, default=20000)
    ap.add_argument("--scenes", type=int, default=300)
    ap.add_argument("--texture", type=int, default=256)
    ap.add_argument("--backend", default="egl")
    a = ap.parse_args()
    from glpipe.gl.context import get_context
    gl = get_context(a.backend)

    one = scene(0, 16)
    glpipe.render(one, 8, 8, backend=a.backend)
    gc.collect()
    r0 = rss_mb()
    for k in range(a.sizes):
        glpipe.render(one, 8 + k % 200, 8 + k // 200 % 100, backend=a.backend)
    gc.collect()
    n = len(P._prepared.get(one, ()))
    print(f"1 scene at {a.sizes} sizes: RSS {r0:.0f} -> {rss_mb():.0f} MB (+{rss_mb() - r0:.0f}), "
          f"prepare's cache holds {n} sizes of it")
    del one
    gc.collect()

    for i in range(48):                     # warm up: every program once, then drop the scenes
        glpipe.render(scene(1000 + i, 4), 32, 32, backend=a.backend)
    gc.collect()
    r0 = rss_mb()
    peak = r0
    for i in range(a.scenes):
        s = scene(i, a.texture)
        glpipe.render(s, 64, 64, backend=a.backend)
        del s
        gc.collect()
        peak = max(peak, rss_mb())
    glpipe.render(scene(99999, 4), 8, 8, backend=a.backend)   # one more render releases what died
    gc.collect()
    print(f"{a.scenes} distinct scenes ({a.texture}² textures), each deleted: RSS {r0:.0f} -> "
          f"{rss_mb():.0f} MB (+{rss_mb() - r0:.0f}, peak +{peak - r0:.0f}); the context holds {held(gl)}")


if __name__ == "__main__":
    main()
