"""Tightness of conformance mode, and violations on this process's GL driver.

    PYTHONPATH=. python benchmarks/conformance_widths.py [SIZE|native] [BITS,BITS,...] [SAMPLES] [examples/x.toml ...]

Per example and per GL_SUBPIXEL_BITS asked (default 4 and 8: the specification's minimum
and what llvmpipe and desktop GPUs report): covered pixels, the share whose colour interval
is at most 2/255 wide (the target is 99 %), the 99th-percentile and largest widths, the
"may be either" pixels and where they lie (``Allowed.widths``: off_edge, those farther than
1 px from every projected triangle edge; runs, pairs side by side across the edge nearest
both; the target is 0 and 0), and the GL frame's violations at those bits (set
GALLIUM_DRIVER, LP_NATIVE_VECTOR_WIDTH, GALLIUM_OVERRIDE_CPU_CAPS or GLPIPE_BACKEND=osmesa
to try another rasterizer), and the seconds the allowed set took, per colour model ("hull":
the perturbed stock shading; "glsl": the interval execution of the shaders, the single-sample
default; multisampled sets use "hull"). SAMPLES 4: the multisampled model (``covered``: pixels all of
whose samples surely are), each with the shading evaluated "anywhere" in the pixel (the
specification) and at the "centre" (``shading_position``)."""
import sys
import time
from pathlib import Path

import glpipe
from glpipe.testing import conformance

size = sys.argv[1] if len(sys.argv) > 1 else "64"
bits_list = [int(b) for b in sys.argv[2].split(",")] if len(sys.argv) > 2 else [4, 8]
samples = int(sys.argv[3]) if len(sys.argv) > 3 else 1
paths = sys.argv[4:] or sorted(str(p) for p in Path("examples").glob("*.toml"))
print(f"size {size}, {samples} sample(s) per pixel; target: <=2/255 >= 99 %, off_edge 0, runs 0")
print(f"{'example':20s} {'size':>9s} {'bits':>4s} {'model':5s} {'covered':>8s} {'<=2/255':>8s} {'p99':>4s} {'max':>4s} "
      f"{'either':>6s} {'off_edge':>8s} {'runs':>4s} {'target':>6s} {'violations':>10s} {'s':>5s}")
missed = []
for path in paths:
    scene = glpipe.load_scene(path)
    w = h = None if size == "native" else int(size)
    frame = glpipe.render(scene, w, h, samples=samples)
    models = ("hull",) if samples > 1 else ("hull", "glsl")
    for bits, where, colour in [(b, w, c) for b in bits_list for w in (("anywhere", "centre") if samples > 1 else ("",))
                                for c in models]:
        t = time.perf_counter()
        options = {"shading_position": where} if where else {}
        allowed = conformance.allowed_for(scene, frame, subpixel_bits=bits, colour=colour, **options)
        took = time.perf_counter() - t
        result = conformance.check(frame, allowed)
        s = allowed.widths()
        ok = s["within_2"] >= 0.99 and s.get("edges_ok", True)
        if not ok:
            missed.append(f"{Path(path).stem}@{bits}{' ' + where if where else ''} {colour}")
        print(f"{Path(path).stem + (' ' + where if where else ''):20s} {frame.width:4d}x{frame.height:<4d} {bits:4d} {colour:5s} {s['covered']:8d} "
              f"{s['within_2'] * 100:7.2f}% {s['p99_width']:4d} {s['max_width']:4d} {s['either']:6d} "
              f"{s.get('either_off_edge', '-'):>8} {s.get('either_runs', '-'):>4} {'ok' if ok else 'MISS':>6s} "
              f"{result.violations:10d} {took:5.1f}", flush=True)
print("renderer:", frame.renderer, "(GL_SUBPIXEL_BITS", frame.subpixel_bits, ")")
print("missed the target:", ", ".join(missed) or "none")
