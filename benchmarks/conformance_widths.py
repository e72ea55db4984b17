"""Tightness of conformance mode, and violations on this process's GL driver.

    PYTHONPATH=. python benchmarks/conformance_widths.py [SIZE|native] [SUBPIXEL_BITS] [examples/x.toml ...]

Per example and colour model ("hull": the perturbed stock shading; "glsl": the interval
execution of the shaders, the default): covered pixels, the share whose colour interval is at
most 2/255 wide (the target is 99 %), the 99th-percentile and largest widths, the "may be
either" pixels, the GL frame's violations and the seconds the allowed set took (set
GALLIUM_DRIVER, LP_NATIVE_VECTOR_WIDTH, GALLIUM_OVERRIDE_CPU_CAPS or GLPIPE_BACKEND=osmesa to
try another rasterizer)."""
import sys
import time
from pathlib import Path

import glpipe
from glpipe.reference import conformance as model
from glpipe.testing import conformance

size = sys.argv[1] if len(sys.argv) > 1 else "64"
bits = int(sys.argv[2]) if len(sys.argv) > 2 else model.SUBPIXEL_BITS
paths = sys.argv[3:] or sorted(str(p) for p in Path("examples").glob("*.toml"))
print(f"size {size}, {bits} sub-pixel bits")
print(f"{'example':22s} {'model':5s} {'covered':>8s} {'<=2/255':>8s} {'p99':>4s} {'max':>4s} {'either':>6s} "
      f"{'violations':>10s} {'seconds':>8s}")
for path in paths:
    scene = glpipe.load_scene(path)
    w = h = None if size == "native" else int(size)
    frame = glpipe.render(scene, w, h)
    height, width = frame.color.shape[:2]
    for colour in ("hull", "glsl"):
        t = time.perf_counter()
        allowed = model.allowed(scene, width, height, bits, colour=colour)
        seconds = time.perf_counter() - t
        result = conformance.check(frame, allowed)
        s = allowed.widths()
        print(f"{Path(path).stem:22s} {colour:5s} {s['covered']:8d} {s['within_2'] * 100:7.2f}% {s['p99_width']:4d} "
              f"{s['max_width']:4d} {s['either']:6d} {result.violations:10d} {seconds:8.1f}", flush=True)
print("renderer:", frame.renderer)
