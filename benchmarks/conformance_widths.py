"""Tightness of conformance mode, and violations on this process's GL driver.

    PYTHONPATH=. python benchmarks/conformance_widths.py [SIZE|native] [SUBPIXEL_BITS] [examples/x.toml ...]

Per example: covered pixels, the share whose colour interval is at most 2/255 wide (the
target is 99 %), the 99th-percentile and largest widths, the "may be either" pixels, and the
GL frame's violations (set GALLIUM_DRIVER, LP_NATIVE_VECTOR_WIDTH, GALLIUM_OVERRIDE_CPU_CAPS or
GLPIPE_BACKEND=osmesa to try another rasterizer)."""
import sys
from pathlib import Path

import glpipe
from glpipe.reference import conformance as model
from glpipe.testing import conformance

size = sys.argv[1] if len(sys.argv) > 1 else "64"
bits = int(sys.argv[2]) if len(sys.argv) > 2 else model.SUBPIXEL_BITS
paths = sys.argv[3:] or sorted(str(p) for p in Path("examples").glob("*.toml"))
print(f"size {size}, {bits} sub-pixel bits")
print(f"{'example':22s} {'covered':>8s} {'<=2/255':>8s} {'p99':>4s} {'max':>4s} {'either':>6s} {'violations':>10s}")
for path in paths:
    scene = glpipe.load_scene(path)
    w = h = None if size == "native" else int(size)
    frame = glpipe.render(scene, w, h)
    allowed = conformance.allowed_for(scene, frame, subpixel_bits=bits)
    result = conformance.check(frame, allowed)
    s = allowed.widths()
    print(f"{Path(path).stem:22s} {s['covered']:8d} {s['within_2'] * 100:7.2f}% {s['p99_width']:4d} "
          f"{s['max_width']:4d} {s['either']:6d} {result.violations:10d}")
print("renderer:", frame.renderer)
