"""Where the passes' time goes on GL (issue 22 item 7; docs/explanation/performance.md, "Passes"):

1. Per pass through ``glpipe.render`` (the scenes and cameras of passes_speed.py): the least
   wall-clock and the median CPU time (time.process_time: every thread, llvmpipe's rasterizer
   threads included) per view, plain and with each pass alone and all four, interleaved view by
   view, and each over plain.
2. The driver's floor at the size, with a minimal program of glpipe's context drawing the
   1.6k-triangle sphere: what each pass's attachments (and the RGBA32F normal glpipe had before)
   cost to clear and to clear and store (least over the repeats, above the plain draw's), and
   what reading one back costs (glReadPixels with the attachment's own format and type, and an
   RGBA32F read as RGB, which Mesa converts pixel by pixel), beside NumPy's memcpy rate.

    PYTHONPATH=. .venv/bin/python benchmarks/passes_cost.py [--views 20] [--rounds 3] [--size 640x480]
"""
from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import sys
import time

import moderngl
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import glpipe  # noqa: E402
from glpipe.frame import PASSES  # noqa: E402
from glpipe.gl.context import get_context  # noqa: E402
from glpipe.scene import primitives  # noqa: E402
from passes_speed import MESHES, make_cameras, make_scene  # noqa: E402

CASES = ((),) + tuple((p,) for p in PASSES) + (PASSES,)


def per_pass(w: int, h: int, views: int, rounds: int) -> None:
    cameras = make_cameras(views)
    print("| mesh | passes | least wall ms/view | over plain | median CPU ms/view | over plain |")
    print("|---|---|---|---|---|---|")
    for label, (slices, stacks) in MESHES.items():
        scene = make_scene(slices, stacks, w, h)
        for c in cameras[:2]:
            for passes in CASES:
                glpipe.render(scene, camera=c, passes=passes)
        wall = {p: [] for p in CASES}
        cpu = {p: [] for p in CASES}
        for _ in range(rounds):
            for c in cameras:
                for passes in CASES:
                    t, t_cpu = time.perf_counter(), time.process_time()
                    glpipe.render(scene, camera=c, passes=passes)
                    wall[passes].append(time.perf_counter() - t)
                    cpu[passes].append(time.process_time() - t_cpu)
        w0, c0 = min(wall[()]), statistics.median(cpu[()])
        for passes in CASES:
            wm, cm = min(wall[passes]), statistics.median(cpu[passes])
            name = "plain" if not passes else ("all four" if passes == PASSES else passes[0])
            print(f"| {label} | {name} | {wm * 1e3:.2f} | {wm / w0:.2f}x | {cm * 1e3:.2f} | {cm / c0:.2f}x |")


_VS = """#version 330
in vec3 p;
out vec3 v_n;
void main() { v_n = p; gl_Position = vec4(0.6 * p.x * 0.75, 0.6 * p.y, 0.3 * p.z, 1.0); }"""


def _fs(out_types) -> str:
    extra = "".join(f"layout(location = {i + 1}) out {t} o{i};\n" for i, t in enumerate(out_types))
    value = "".join(f"    o{i} = {t}({'1' if t.startswith('i') else 'v_n.x'});\n" for i, t in enumerate(out_types))
    return (f"#version 330\nin vec3 v_n;\nlayout(location = 0) out vec4 c;\n{extra}"
            f"void main() {{\n    c = vec4(v_n, 1.0);\n{value}}}")


# attachments beside the colour: (output type, components, dtype) each; glpipe's
# (glpipe.gl.renderer.PASS_ATTACHMENTS) and the RGBA32F normal it had before
FORMATS = {"R32I (object_id, face_id)": [("int", 1, "i4")], "RG32F (texcoord)": [("vec2", 2, "f4")],
           "3 x R32F (normal)": [("float", 1, "f4")] * 3,
           "RGBA32F (the normal before)": [("vec4", 4, "f4")],
           "all four: 2 x R32I, 3 x R32F, RG32F": [("int", 1, "i4")] * 2 + [("float", 1, "f4")] * 3
           + [("vec2", 2, "f4")],
           "all four before: 2 x R32I, RGBA32F, RG32F": [("int", 1, "i4")] * 2 + [("vec4", 4, "f4"), ("vec2", 2, "f4")]}


def driver_floor(w: int, h: int, repeats: int = 40) -> None:
    gl = get_context(None)
    clear_i = gl.gl_function("glClearBufferiv", None, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p)
    clear_f = gl.gl_function("glClearBufferfv", None, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p)
    minus_one, zero, one = (ctypes.c_int32 * 4)(-1, -1, -1, -1), (ctypes.c_float * 4)(), (ctypes.c_float * 1)(1.0)
    pos = np.ascontiguousarray(primitives.sphere(*MESHES["sphere-1.6k"]).face_positions.reshape(-1, 3), np.float32)
    with gl.bound():
        ctx = gl.ctx
        made = []
        try:
            vbo = ctx.buffer(pos.tobytes())
            made.append(vbo)
            setups = {}
            for label, spec in {"plain": [], **FORMATS}.items():
                prog = ctx.program(vertex_shader=_VS, fragment_shader=_fs([t for t, _, _ in spec]))
                vao = ctx.vertex_array(prog, [(vbo, "3f", "p")])
                atts = [ctx.renderbuffer((w, h), 4)]
                atts += [ctx.texture((w, h), comps, dtype=dtype) for _, comps, dtype in spec]
                fbo = ctx.framebuffer(color_attachments=atts, depth_attachment=ctx.depth_renderbuffer((w, h)))
                made += [prog, vao, *atts, fbo.depth_attachment, fbo]
                setups[label] = (spec, vao, fbo)
            times = {(label, mode): [] for label in setups for mode in ("clear", "clear and store")}
            for _ in range(repeats):
                for label, (spec, vao, fbo) in setups.items():
                    for mode in ("clear", "clear and store"):
                        fbo.use()
                        ctx.finish()
                        t = time.perf_counter()
                        clear_f(0x1800, 0, ctypes.addressof(zero))          # GL_COLOR
                        clear_f(0x1801, 0, ctypes.addressof(one))           # GL_DEPTH
                        for i, (_, _, dtype) in enumerate(spec, start=1):
                            if dtype == "i4":
                                clear_i(0x1800, i, ctypes.addressof(minus_one))
                            else:
                                clear_f(0x1800, i, ctypes.addressof(zero))
                        if mode == "clear and store":
                            ctx.enable_only(moderngl.DEPTH_TEST)
                            vao.render(moderngl.TRIANGLES)
                        ctx.finish()
                        times[label, mode].append(time.perf_counter() - t)
            print(f"\n{w}x{h}, attachments beside the colour and depth (least of {repeats}), "
                  "over the plain draw's:")
            print("| attachment | bytes/pixel | clear ms | clear and store ms |")
            print("|---|---|---|---|")
            base = {m: min(times["plain", m]) for m in ("clear", "clear and store")}
            print(f"| (plain: colour RGBA8 + depth) | 8 | {base['clear'] * 1e3:.2f} | {base['clear and store'] * 1e3:.2f} |")
            for label, (spec, _, _) in setups.items():
                if spec:
                    print(f"| {label} | {sum(c * 4 for _, c, _ in spec)} | "
                          f"+{(min(times[label, 'clear']) - base['clear']) * 1e3:.2f} | "
                          f"+{(min(times[label, 'clear and store']) - base['clear and store']) * 1e3:.2f} |")
            print(f"\nreadback at {w}x{h} (least of {repeats}, after the draw):")
            print("| read | MB | ms | GB/s |")
            print("|---|---|---|---|")
            reads = [("colour RGBA8", setups["plain"][2], np.empty((h, w, 4), np.uint8), {"components": 4}),
                     ("depth as float", setups["plain"][2], np.empty((h, w), np.float32),
                      {"components": 1, "attachment": -1, "dtype": "f4"})]
            for label, (spec, _, fbo) in setups.items():
                if len(spec) == 1:
                    _, comps, dtype = spec[0]
                    shape = (h, w) if comps == 1 else (h, w, comps)
                    reads.append((label, fbo, np.empty(shape, np.int32 if dtype == "i4" else np.float32),
                                  {"components": comps, "attachment": 1, "dtype": dtype}))
            normal_fbo = setups["RGBA32F (the normal before)"][2]
            reads.append(("RGBA32F read as RGB (converted)", normal_fbo, np.empty((h, w, 3), np.float32),
                          {"components": 3, "attachment": 1, "dtype": "f4"}))
            for label, fbo, arr, kw in reads:
                ts = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    fbo.read_into(arr, alignment=1, **kw)
                    ts.append(time.perf_counter() - t)
                best = min(ts)
                print(f"| {label} | {arr.nbytes / 1e6:.2f} | {best * 1e3:.2f} | {arr.nbytes / best / 1e9:.1f} |")
            a = np.ones((h, w, 4), np.float32)
            b = np.empty_like(a)
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                np.copyto(b, a)
                ts.append(time.perf_counter() - t)
            print(f"| NumPy copy (memcpy) | {a.nbytes / 1e6:.2f} | {min(ts) * 1e3:.2f} | {a.nbytes / min(ts) / 1e9:.1f} |")
        finally:
            ctx.detect_framebuffer(0).use()      # never leave a framebuffer bound that is released here
            for obj in reversed(made):
                obj.release()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    print(f"glpipe from {os.path.dirname(glpipe.__file__)}; load average before: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {os.cpu_count()} CPUs")
    per_pass(w, h, args.views, args.rounds)
    driver_floor(w, h)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
