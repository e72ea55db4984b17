"""Views per second: 100 cameras around a 100k-triangle sphere at 512x512, colour and depth
read back for every view, measured side by side in one run:

  glpipe render_views   glpipe.render_views(scene, cameras)
  glpipe render loop    glpipe.render(scene, camera=c) for each camera
  minimal moderngl      a hand-written loop: its own Gouraud GLSL (one point light, the same
                        lighting formulas), the same vertex buffers and float32 matrices, only
                        the matrices and the eye-space light position set per view; its images
                        are checked against glpipe's under the comparison policy
  pyrender              OffscreenRenderer.render (colour + depth) with the camera node's pose
                        changed per view, in a child process (PYOPENGL_PLATFORM=egl); its own
                        PBR shading, so its images are not compared

    PYTHONPATH=. .venv/bin/python benchmarks/views.py [--views 100] [--size 512] [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe import Camera, Light, Material, Object, Scene, primitives  # noqa: E402

VS = """
#version 330
uniform mat4 mv;
uniform mat4 proj;
uniform mat3 nmat;
uniform vec3 light_eye;
uniform vec3 ka, kd, ks, global_ambient, la, ld, ls;
uniform float shininess;
in vec3 pos;
in vec3 nrm;
smooth out vec3 color;
void main() {
    vec4 p = mv * vec4(pos, 1.0);
    gl_Position = proj * p;
    vec3 n = normalize(nmat * nrm);
    vec3 l = normalize(light_eye - p.xyz);
    vec3 e = normalize(-p.xyz);
    float diff = max(dot(l, n), 0.0);
    vec3 h = l + e;
    float hl = length(h);
    float spec = diff > 0.0 ? pow(hl > 0.0 ? max(dot(h, n) / hl, 0.0) : 0.0, shininess) : 0.0;
    color = clamp(global_ambient * ka + la * ka + diff * ld * kd + spec * ls * ks, 0.0, 1.0);
}
"""
FS = """
#version 330
smooth in vec3 color;
out vec4 frag;
void main() { frag = vec4(color, 1.0); }
"""


def make_scene(size: int) -> Scene:
    mesh = primitives.sphere(250, 201)        # 2 * 250 * 200 = 100,000 triangles
    mat = Material(ambient=(0.2, 0.1, 0.1), diffuse=(0.8, 0.2, 0.2), specular=(0.5, 0.5, 0.5), shininess=30.0)
    return Scene(objects=(Object(mesh, mat, shading="gouraud"),),
                 lights=(Light(position=(4.0, 5.0, 6.0), ambient=(0.1, 0.1, 0.1)),),
                 global_ambient=(0.2, 0.2, 0.2), background=(0.0, 0.0, 0.0), width=size, height=size)


def make_cameras(n: int) -> list:
    return [Camera(eye=(3.5 * math.cos(2 * math.pi * i / n), 1.0 + math.sin(5.0 * i / n),
                        3.5 * math.sin(2 * math.pi * i / n)), target=(0, 0, 0), fov_y=45.0, near=0.5, far=20.0)
            for i in range(n)]


class Minimal:
    """The floor: what a hand-written moderngl program does for the same images."""

    def __init__(self, scene: Scene, size: int):
        import moderngl
        from glpipe.scene.geometry import vertex_input
        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        v = vertex_input(scene.objects[0].mesh)
        self.prog = self.ctx.program(vertex_shader=VS, fragment_shader=FS)
        vbo = self.ctx.buffer(np.hstack([v.positions, v.normals]).astype(np.float32))
        ibo = self.ctx.buffer(v.corner_vertex.astype(np.uint32))
        self.vao = self.ctx.vertex_array(self.prog, [(vbo, "3f 3f", "pos", "nrm")], index_buffer=ibo,
                                         index_element_size=4)
        self.fbo = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer((size, size), 4)],
                                        depth_attachment=self.ctx.depth_renderbuffer((size, size)))
        obj, light = scene.objects[0], scene.lights[0]
        m = obj.material
        for name, value in (("ka", m.ambient), ("kd", m.diffuse), ("ks", m.specular),
                            ("global_ambient", scene.global_ambient), ("la", light.ambient),
                            ("ld", light.diffuse), ("ls", light.specular)):
            self.prog[name].value = tuple(float(np.float32(x)) for x in value)
        self.prog["shininess"].value = float(np.float32(m.shininess))
        self.model = obj.model_matrix()
        self.light = np.array([*light.position, 1.0])
        self.size = size
        self.ctx.enable(self.ctx.DEPTH_TEST | self.ctx.CULL_FACE)
        # as glpipe does: llvmpipe orders a triangle's vertices for setup by the provoking-vertex
        # convention (Mesa src/gallium/drivers/llvmpipe/lp_setup_tri.c, triangle_cw/triangle_both
        # on setup->flatshade_first), and the depth plane then rounds differently (up to 17 steps
        # of the 24-bit depth here without it; colours were identical)
        self.ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION
        self.color = np.empty((size, size, 4), np.uint8)
        self.depth = np.empty((size, size), np.float32)

    def render(self, camera: Camera):
        from glpipe.scene.transforms import normal_matrix
        view = camera.view_matrix()
        mv = view @ self.model
        self.prog["mv"].write(mv.astype(np.float32).T.tobytes())
        self.prog["proj"].write(camera.projection_matrix(self.size, self.size).astype(np.float32).T.tobytes())
        self.prog["nmat"].write(normal_matrix(mv).astype(np.float32).T.tobytes())
        self.prog["light_eye"].value = tuple(float(x) for x in (view @ self.light)[:3].astype(np.float32))
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.vao.render()
        self.fbo.read_into(self.color, components=4, alignment=1)
        self.fbo.read_into(self.depth, components=1, attachment=-1, alignment=1, dtype="f4")
        return self.color[::-1].copy(), self.depth[::-1].copy()


PYRENDER = textwrap.dedent("""
    import json, math, os, sys, time
    os.environ["PYOPENGL_PLATFORM"] = "egl"
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[2])))
    import pyrender, trimesh
    from views import make_cameras, make_scene
    from glpipe.scene.geometry import vertex_input
    n, size, repeat = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    scene, cams = make_scene(size), make_cameras(n)
    v = vertex_input(scene.objects[0].mesh)
    tm = trimesh.Trimesh(vertices=v.positions, faces=v.corner_vertex.reshape(-1, 3),
                         vertex_normals=v.normals, process=False)
    mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=[0.8, 0.2, 0.2, 1.0], metallicFactor=0.0,
                                             roughnessFactor=0.5)
    sc = pyrender.Scene(ambient_light=[0.2, 0.2, 0.2], bg_color=[0, 0, 0, 0])
    sc.add(pyrender.Mesh.from_trimesh(tm, material=mat, smooth=True))
    lp = np.eye(4); lp[:3, 3] = scene.lights[0].position
    sc.add(pyrender.PointLight(color=[1, 1, 1], intensity=60.0), pose=lp)
    cam = sc.add(pyrender.PerspectiveCamera(yfov=math.radians(45.0), znear=0.5, zfar=20.0, aspectRatio=1.0))
    r = pyrender.OffscreenRenderer(size, size)
    poses = [np.linalg.inv(c.view_matrix()) for c in cams]
    sc.set_pose(cam, poses[0]); r.render(sc)            # warm-up: uploads, shader compiles
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for p in poses:
            sc.set_pose(cam, p)
            color, depth = r.render(sc)
        times.append(time.perf_counter() - t0)
    r.delete()
    print(json.dumps({"times": times, "covered": int((depth > 0).sum())}))
""")


def run_pyrender(n: int, size: int, repeat: int) -> dict:
    try:
        import pyrender  # noqa: F401
    except Exception as e:
        return {"error": f"pyrender is not installed ({type(e).__name__}: {e}); "
                         ".venv/bin/pip install -r benchmarks/requirements.txt"}
    p = subprocess.run([sys.executable, "-c", PYRENDER, str(ROOT), __file__, str(n), str(size), str(repeat)],
                       capture_output=True, text=True, timeout=900)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return {"error": (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]}
    return json.loads(lines[-1])


def timed(fn, repeat: int) -> list:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=100, help="cameras per run (default 100)")
    ap.add_argument("--size", type=int, default=512, help="image width and height (default 512)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of all the views per renderer, interleaved; the best "
                    "and the median are reported (default 3)")
    ap.add_argument("--no-pyrender", action="store_true", help="skip pyrender even if it is installed")
    a = ap.parse_args()
    n, size = a.views, a.size
    scene, cams = make_scene(size), make_cameras(n)
    print(f"{n} views of a {scene.objects[0].mesh.n_faces:,}-triangle sphere at {size}x{size}, "
          f"colour + depth read back; {a.repeat} interleaved runs each")

    views = glpipe.render_views(scene, cams)          # warm-up: uploads, compiles
    print(f"renderer: {views[0].renderer} ({views[0].backend})")
    minimal = Minimal(scene, size)
    worst = None
    for i, c in enumerate(cams):              # same images, within the policy, as glpipe's
        color, depth = minimal.render(c)
        res = glpipe.compare(glpipe.Frame(color, depth, "minimal"), views[i], mode="exact")
        if not res:
            worst = f"view {i}: {res}"
            break
    runs = {"glpipe render_views": lambda: glpipe.render_views(scene, cams),
            "glpipe render loop": lambda: [glpipe.render(scene, camera=c) for c in cams],
            "minimal moderngl": lambda: [minimal.render(c) for c in cams]}
    rows = {name: [] for name in runs}
    split = {"setup": [], "draw": [], "readback": []}
    for _ in range(a.repeat):                 # interleaved: a busy machine slows them alike
        for name, fn in runs.items():
            t0 = time.perf_counter()
            out = fn()
            rows[name].append(time.perf_counter() - t0)
            if name == "glpipe render_views":
                for k in split:
                    split[k] += [f.timings[k] for f in out[1:]]
    pyr = {"error": "skipped (--no-pyrender)"} if a.no_pyrender else run_pyrender(n, size, a.repeat)
    if "times" in pyr:
        rows["pyrender"] = pyr["times"]

    base = min(rows["glpipe render_views"])
    print("| renderer | views/s (best run) | views/s (median run) | ms/view (best) | best time / glpipe render_views |")
    print("|---|---|---|---|---|")
    for name, times in rows.items():
        t, med = min(times), statistics.median(times)
        print(f"| {name} | {n / t:.1f} | {n / med:.1f} | {1000 * t / n:.2f} | {t / base:.2f} |")
    print("glpipe render_views per view (median ms): "
          + ", ".join(f"{k} {1000 * statistics.median(v):.2f}" for k, v in split.items()))
    if "error" in pyr:
        print(f"pyrender: not measured: {pyr['error']}")
    print("minimal moderngl images: " + ("identical to glpipe's within the policy for all "
                                         f"{n} views" if worst is None else f"DIFFER from glpipe's ({worst})"))
    return 0 if worst is None else 1


if __name__ == "__main__":
    sys.exit(main())
