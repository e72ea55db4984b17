"""The examples, GL against the reference, on each of llvmpipe's x86-64 code paths.

    PYTHONPATH=. .venv/bin/python benchmarks/cpu_paths.py [--paths default,avx,sse4.1,w128,softpipe] [--size WxH]

Each path runs in a process of its own (Mesa reads GALLIUM_OVERRIDE_CPU_CAPS and
LP_NATIVE_VECTOR_WIDTH once, when the driver loads) with a shader cache directory of its own:
Mesa 22.3's cache does not key its entries on these settings, so a shared one hands a path the
code compiled for another. Per example: the verdict in exact mode, the share of pixels whose
RGBA is identical, the pixels over one step, the depths that differ in any bit; per path the
arithmetic the reference followed (glpipe.reference.driver: measured at the first GL render).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PATHS = {
    "default": {},
    "avx": {"GALLIUM_OVERRIDE_CPU_CAPS": "avx"},          # AVX-512 off: an AVX2 CPU such as Zen 3
    "sse4.1": {"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1"},    # AVX, AVX2 and FMA3 off: 128-bit vectors
    "w128": {"LP_NATIVE_VECTOR_WIDTH": "128"},            # AVX2 code on 128-bit vectors
    "softpipe": {"GALLIUM_DRIVER": "softpipe"},           # not reproduced: conformance mode's driver
}


def child(size):
    import numpy as np
    import glpipe
    from glpipe.reference import driver
    from glpipe.testing.comparison import policy_for
    rows = []
    for path in sorted((ROOT / "examples").glob("*.toml")):
        scene = glpipe.load_scene(path)
        w, h = size or (scene.width, scene.height)
        gl = glpipe.render(scene, w, h, backend="gl")
        ref = glpipe.render(scene, w, h, backend="reference")
        r = glpipe.compare(gl, ref, **policy_for(scene))
        rows.append({"example": path.stem, "ok": bool(r), "exact": r.exact_fraction, "over": r.over_tolerance,
                     "max": r.max_color_diff,
                     "depth_bits": int((gl.depth.view(np.uint32) != ref.depth.view(np.uint32)).sum()),
                     "renderer": gl.renderer})
    print(json.dumps({"rows": rows, "arithmetic": driver.current().source}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paths", default="default,avx,sse4.1,w128")
    ap.add_argument("--size", default=None, help="WxH for every example (default: each one's own)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    size = tuple(int(v) for v in a.size.split("x")) if a.size else None
    if a.child:
        return child(size)
    results = {}
    for name in a.paths.split(","):
        env = {k: v for k, v in os.environ.items()
               if k not in ("GALLIUM_OVERRIDE_CPU_CAPS", "LP_NATIVE_VECTOR_WIDTH", "GALLIUM_DRIVER")}
        env.update(PATHS[name])
        with tempfile.TemporaryDirectory() as cache:
            env["MESA_SHADER_CACHE_DIR"] = cache
            cmd = [sys.executable, __file__, "--child"] + (["--size", a.size] if a.size else [])
            out = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if out.returncode:
            print(f"{name}: failed\n{out.stderr[-2000:]}")
            continue
        results[name] = json.loads(out.stdout.strip().splitlines()[-1])
    names = list(results)
    print("| example | " + " | ".join(f"{n}: exact % (over 1/255, depth bits)" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    examples = [r["example"] for r in results[names[0]]["rows"]] if names else []
    for i, ex in enumerate(examples):
        cells = []
        for n in names:
            r = results[n]["rows"][i]
            cells.append(f"{'' if r['ok'] else 'DIFFER '}{100 * r['exact']:.3f} ({r['over']}, {r['depth_bits']})")
        print(f"| {ex} | " + " | ".join(cells) + " |")
    for n in names:
        rows = results[n]["rows"]
        print(f"{n}: {rows[0]['renderer']}; {sum(r['ok'] for r in rows)}/{len(rows)} AGREE; reference arithmetic: "
              f"{results[n]['arithmetic']}")


if __name__ == "__main__":
    main()
