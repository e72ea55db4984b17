"""glpipe benchmark: the GL path against a hand-written moderngl floor, pyrender and the
NumPy reference, over mesh size x image size x shading.

    .venv/bin/python benchmarks/run.py            # full table (about 10-15 minutes on 2 cores)
    .venv/bin/python benchmarks/run.py --quick    # 1k/10k/100k x 256²/512² x gouraud/phong (~2 min)
    .venv/bin/python benchmarks/run.py --rows 1k-256-gouraud,'1M-4096-*'   # some rows only

Prints one table (headed by CPU, cores, GL renderer and date), the targets with PASS/MISS,
and the scaling figures; writes results.md, results.json and scaling.png to benchmarks/out/
(benchmarks/out/quick/ for --quick). See benchmarks/README.md for what each column means.

Per row:
  GL       glpipe.render(scene, w, h, backend="gl") end to end (prepare, uniforms, draw, colour
           and depth readback): median of N frames after a warm-up frame
  minimal  the same shaders (glpipe.gl.shaders.load_shader), uniforms set once, the same per-corner
           VBO uploaded once, one fbo, colour (RGBA8) + depth (f4) read_into preallocated
           arrays: the floor for the GL path. Frames are interleaved with GL's (ABAB...), so
           load from other processes hits both alike; its image is checked equal to glpipe's.
  pyrender OffscreenRenderer.render (colour + depth) of a trimesh mesh of the same triangles,
           in a separate process (PYOPENGL_PLATFORM=egl)
  ref      the reference renderer: a fresh subprocess per row renders once (warm-up), then a
           few timed runs; the stage split is the median frame.timings; its ru_maxrss at the
           end is the ref peak-memory column
  GL RSS   a fresh subprocess per row: the row's GL render twice, then ru_maxrss
  and below the table, GL RSS over 1,000 distinct scenes through one context
  (benchmarks/scenes_rss.py, in a fresh process)
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CACHE = HERE / ".cache"
REF_STAGES = ("vertex", "clip", "rasterize", "depth", "shade", "output")
GL_STAGES = ("setup", "draw", "readback")

# label -> (slices, stacks): sphere(slices, stacks) has 2*slices*(stacks-1) triangles
SPHERES = {
    "sphere-1k": (32, 16),        # 960
    "sphere-10k": (100, 51),      # 10,000
    "sphere-100k": (320, 160),    # 101,760
    "sphere-1M": (1000, 501),     # 1,000,000
}
TERRAIN_CELLS = 500               # bumpy-terrain OBJ: 2 * 500^2 = 500,000 triangles
TERRAIN_LABEL = f"terrain-obj-{2 * TERRAIN_CELLS ** 2 // 1000}k"   # as make_meshes names it
SHADINGS = ("gouraud", "phong", "textured")   # textured = Phong + procedural checker diffuse
IMAGE_SIZE = 1024                 # the image texture's texels per side

# targets
T_GL_MIN = 1.15
T_PYR_GL = 6.0
T_REF_GOURAUD = 5.0
T_REF_TEXTURED = 8.0
T_REF_EVERY = 5.0                 # issue 16 target 2: every row up to 2048²
T_REF_100K = 2.5                  # and the 100k 512² gouraud row
T_SCALE = 10.0                    # issue 16 target 3: 10x triangles or pixels costs <= 10x
T_MEM_BYTES = 1.5e9
T_REF_MEM_BYTES = 2e9             # issue 16 target 6: the reference's peak at any row up to 4096²
MEM_SIZE = 4096                   # the rows at this size are there for target 6's reference memory


# ----------------------------------------------------------------------------- scenes
def mesh_kind(label: str) -> str:
    return "terrain" if label.startswith("terrain") else "sphere"


def build_scene(mesh, kind: str, shading: str, texture: str | None, image_path: str | None = None):
    """The benchmark scene: one object, one white point light, a red plastic material."""
    from glpipe import Camera, Light, Material, Object, Scene, Texture
    tex = ()
    if texture == "checker":
        tex = (Texture("checker", use="diffuse", scale=(8, 8)),)
    elif texture == "image":
        from glpipe.formats.textures import load_image
        tex = (Texture(source=image_path, image=load_image(image_path), use="diffuse", scale=(4, 4)),)
    mat = Material((0.8, 0.25, 0.15), (0.8, 0.25, 0.15), (0.5, 0.5, 0.5), 32.0)
    if kind == "terrain":
        cam = Camera(eye=(0.0, 1.5, 2.1), target=(0.0, -0.1, 0.0), fov_y=45.0, near=0.1, far=100.0)
        rot = (0.0, 0.0, 0.0)
    else:
        cam = Camera(eye=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), fov_y=45.0, near=0.1, far=100.0)
        rot = (20.0, 30.0, 0.0)
    obj = Object(mesh, mat, rotate=rot, shading=shading, textures=tex)
    light = Light(position=(3.0, 4.0, 5.0), ambient=(0.1, 0.1, 0.1), diffuse=(1.0, 1.0, 1.0),
                  specular=(1.0, 1.0, 1.0))
    return Scene(objects=(obj,), lights=(light,), camera=cam, background=(0.05, 0.05, 0.08),
                 global_ambient=(0.05, 0.05, 0.05), name=f"bench-{kind}-{shading}")


def row_label(mesh: str, size: int, shading: str) -> str:
    """The row's name for --rows: sphere-1k 256² gouraud -> 1k-256-gouraud,
    terrain-obj-500k 512² phong -> terrain-obj-500k-512-phong."""
    return f"{mesh.removeprefix('sphere-')}-{size}-{shading}"


def select_rows(plan, patterns: str, quick: bool = False):
    """The plan's rows whose label matches one of the comma-separated names or shell
    patterns (fnmatch: 1M-4096-*, *-256-gouraud); an unmatched name is an error listing them all."""
    import fnmatch
    wanted = [p.strip() for p in patterns.split(",") if p.strip()]
    labels = [row_label(*p) for p in plan]
    missing = [w for w in wanted if not fnmatch.filter(labels, w)]
    if missing or not wanted:
        raise SystemExit(f"benchmarks/run.py --rows: no row named {', '.join(missing) or repr(patterns)}; "
                         f"the rows{' of --quick' if quick else ''} are: {', '.join(labels)}")
    return [p for p, lab in zip(plan, labels) if any(fnmatch.fnmatchcase(lab, w) for w in wanted)]


def texture_of(shading: str) -> tuple[str, str | None]:
    """row shading name -> (glpipe shading, texture kind)"""
    return {"gouraud": ("gouraud", None), "phong": ("phong", None),
            "textured": ("phong", "checker"), "image": ("phong", "image")}[shading]


# ----------------------------------------------------------------------------- meshes
def save_mesh(mesh, path: Path) -> None:
    ft = mesh.face_texcoords if mesh.face_texcoords is not None else np.zeros((0, 3), np.int32)
    np.savez(path, positions=mesh.positions, normals=mesh.normals, face_positions=mesh.face_positions,
             face_normals=mesh.face_normals, texcoords=mesh.texcoords, face_texcoords=ft,
             closed=np.array(mesh.closed), name=np.array(mesh.name))


def load_mesh(path):
    from glpipe import Mesh
    d = np.load(path)
    ft = d["face_texcoords"]
    return Mesh(d["positions"], d["normals"], d["face_positions"], d["face_normals"], d["texcoords"],
                ft if len(ft) else None, closed=bool(d["closed"]), name=str(d["name"]))


def write_terrain_obj(path: Path, n: int) -> None:
    """A (n+1) x (n+1) vertex height field over [-1, 1]^2 (y up) with v/vt/vn corners."""
    m = n + 1
    z, x = np.meshgrid(np.linspace(-1, 1, m), np.linspace(-1, 1, m), indexing="ij")
    rng = np.random.default_rng(1)
    waves = [(rng.uniform(2, 14), rng.uniform(2, 14), rng.uniform(0, 6.3), 0.12 / (k + 1.5))
             for k in range(6)]
    y = np.zeros_like(x)
    gx = np.zeros_like(x)
    gz = np.zeros_like(x)
    for fx, fz, ph, amp in waves:
        arg = fx * x + fz * z + ph
        y += amp * np.sin(arg)
        gx += amp * fx * np.cos(arg)
        gz += amp * fz * np.cos(arg)
    nrm = np.stack([-gx, np.ones_like(x), -gz], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    pos = np.stack([x, y, z], -1).reshape(-1, 3)
    st = np.stack([(x + 1) / 2, 1 - (z + 1) / 2], -1).reshape(-1, 2)
    r, c = np.mgrid[0:n, 0:n]
    a = (r * m + c).ravel() + 1
    # counter-clockwise seen from +y (z grows towards the viewer)
    tris = np.stack([np.stack([a, a + m, a + m + 1], -1), np.stack([a, a + m + 1, a + 1], -1)], 1)
    tris = tris.reshape(-1, 3)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w") as f:
        f.write(f"# bumpy terrain, {n}x{n} cells, {len(tris)} triangles (glpipe benchmarks)\no terrain\n")
        f.write(("v %.6f %.6f %.6f\n" * len(pos)) % tuple(pos.ravel().tolist()))
        f.write(("vt %.6f %.6f\n" * len(st)) % tuple(st.ravel().tolist()))
        f.write(("vn %.6f %.6f %.6f\n" * len(pos)) % tuple(nrm.reshape(-1, 3).ravel().tolist()))
        f.write(("f %d/%d/%d %d/%d/%d %d/%d/%d\n" * len(tris)) % tuple(np.repeat(tris, 3, axis=1).ravel().tolist()))
    tmp.replace(path)


def write_image(path: Path, size: int) -> None:
    from PIL import Image
    v, u = np.mgrid[0:size, 0:size] / size
    r = 0.5 + 0.5 * np.sin(2 * np.pi * (3 * u + 0.5 * np.sin(2 * np.pi * v)))
    g = 0.5 + 0.5 * np.cos(2 * np.pi * (4 * v + 0.3 * u))
    b = ((np.floor(u * 16) + np.floor(v * 16)) % 2) * 0.6 + 0.2
    img = (np.stack([r, g, b], -1) * 255).round().astype(np.uint8)
    Image.fromarray(img).save(path)


def make_meshes(labels, with_obj: bool, log) -> dict:
    """label -> (Mesh, npz path, extra info). Spheres are built fresh each run; the OBJ is
    generated once into benchmarks/.cache/ and loaded with glpipe.formats.objfile.load_obj."""
    from glpipe.scene import primitives
    CACHE.mkdir(parents=True, exist_ok=True)
    out = {}
    for label in labels:
        sl, stk = SPHERES[label]
        t = time.perf_counter()
        mesh = primitives.sphere(sl, stk)
        info = {"build_s": time.perf_counter() - t, "source": f"primitives.sphere({sl}, {stk})"}
        p = CACHE / f"mesh-{label}.npz"
        save_mesh(mesh, p)
        out[label] = (mesh, p, info)
    if with_obj:
        try:
            from glpipe.formats.objfile import load_obj
        except ImportError as e:
            log(f"note: glpipe.formats.objfile.load_obj is not available ({e}); OBJ rows skipped")
            return out
        n = TERRAIN_CELLS
        obj_path = CACHE / f"terrain-{n}.obj"
        if not obj_path.exists():
            t = time.perf_counter()
            write_terrain_obj(obj_path, n)
            log(f"wrote {obj_path.relative_to(ROOT)} ({obj_path.stat().st_size / 1e6:.0f} MB) "
                f"in {time.perf_counter() - t:.1f} s")
        try:
            t = time.perf_counter()
            mesh = load_obj(obj_path).mesh
            load_s = time.perf_counter() - t
        except Exception as e:   # the loader may be in progress
            log(f"note: load_obj({obj_path.name}) failed: {type(e).__name__}: {e}; OBJ rows skipped")
            return out
        label = f"terrain-obj-{mesh.n_faces // 1000}k"
        p = CACHE / f"mesh-{label}.npz"
        save_mesh(mesh, p)
        out[label] = (mesh, p, {"load_obj_s": load_s, "source": str(obj_path.relative_to(ROOT)),
                                "file_mb": obj_path.stat().st_size / 1e6})
    return out


# ----------------------------------------------------------------------------- minimal moderngl
def _uset(prog, name, value):
    """Set a uniform if the compiler kept it (it drops unused ones and trims arrays)."""
    if name not in prog:
        return
    u = prog[name]
    n = max(1, getattr(u, "array_length", 1))
    if isinstance(value, (bool, int, float)):
        u.value = value
    elif isinstance(value, list):
        u.value = value[:n] if n > 1 else value[0]
    else:
        a = np.ascontiguousarray(value, np.float32).reshape(-1)
        u.write(a[: n * u.dimension].tobytes())


class _Floor:
    """What both hand-made floors share: one frame drawn and read back into preallocated
    arrays (``self.texture``, if not None, bound first), and the release of what setup made."""

    texture = None

    def frame(self):
        ctx = self.ctx
        self.fbo.use()
        ctx.viewport = (0, 0, *self.size)
        ctx.clear(*self.bg, 0.0, depth=1.0)
        ctx.enable_only(self.flags)
        ctx.depth_func = "<"
        if self.texture is not None:
            self.texture.use(location=self.tex_unit)
        self.vao.render()
        self.fbo.read_into(self.color, components=4, alignment=1)
        self.fbo.read_into(self.depth, components=1, attachment=-1, alignment=1, dtype="f4")
        return self.color, self.depth

    def teardown(self):
        self.vao.release()
        for a in self.fbo.color_attachments:
            a.release()
        self.fbo.depth_attachment.release()
        self.fbo.release()
        if self.texture is not None:
            self.texture.release()
        self.texture = None


class Minimal(_Floor):
    """The floor: a hand-written moderngl program with glpipe's resolved shader text, the
    uniforms set once, the same indexed vertex buffers uploaded once, one fbo, read_into preallocated
    arrays. Shares glpipe's context (same driver; a second EGL context on this thread
    would break glpipe's make_current, see docs/how-to/backends-and-devices.md)."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.programs = {}
        self.vbos = {}

    def program(self, base: str, slots, lights, two_sided: bool = False):
        import moderngl  # noqa: F401
        from glpipe.gl.renderer import light_defines, texture_defines
        from glpipe.gl.shaders import load_shader
        # the same defines glpipe compiles with: texture slots, the light count and kinds, sides
        defines = {"INTERP": "smooth", **light_defines(lights), **texture_defines(slots)}
        if base == "vertex_lit" and not two_sided:
            defines["SINGLE_SIDED"] = "1"
        key = (base, tuple(sorted(defines.items())))
        if key not in self.programs:
            vs = load_shader(f"{base}.vert", None, defines).text
            fs = load_shader(f"{base}.frag", None, defines).text
            self.programs[key] = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
        return self.programs[key]

    def buffers(self, mesh, textured: bool):
        key = (id(mesh), textured)
        if key not in self.vbos:
            from glpipe.scene.geometry import vertex_input, vertex_tangents
            v = vertex_input(mesh)     # the distinct vertices, drawn indexed like glpipe does
            bufs = [self.ctx.buffer(np.ascontiguousarray(np.hstack([v.positions, v.normals]), np.float32)),
                    self.ctx.buffer(v.corner_vertex.astype(np.uint32))]
            if textured:
                ts, tt = vertex_tangents(mesh)
                bufs.append(self.ctx.buffer(np.ascontiguousarray(np.hstack([v.texcoords, ts, tt]), np.float32)))
            self.vbos[key] = bufs
        return self.vbos[key]

    def release_mesh(self, mesh):
        for key in [k for k in self.vbos if k[0] == id(mesh)]:
            for b in self.vbos.pop(key):
                b.release()

    def setup(self, scene, w: int, h: int):
        """Everything once: program, uniforms, VBO, VAO, fbo, output arrays."""
        import moderngl
        from glpipe.scene.prepare import prepare, texture_slots
        from glpipe.scene.model import MAX_LIGHTS
        ctx = self.ctx
        prep = prepare(scene, w, h)
        draw = prep.draws[0]
        obj = draw.obj
        slots = texture_slots(obj)
        textured = bool(slots)
        base = "phong" if obj.shading == "phong" else "vertex_lit"
        prog = self.program(base, slots, prep.lights, obj.two_sided)
        _uset(prog, "u_modelview", draw.modelview.T)
        _uset(prog, "u_projection", draw.projection.T)
        _uset(prog, "u_normal_matrix", draw.normal_matrix.T)
        _uset(prog, "u_two_sided", False)
        L = prep.lights
        for name, arr in (("position", L.position), ("ambient", L.ambient), ("diffuse", L.diffuse),
                          ("specular", L.specular), ("spot_direction", L.spot_direction),
                          ("spot_cos_cutoff", L.spot_cos_cutoff), ("spot_exponent", L.spot_exponent),
                          ("attenuation", L.attenuation)):
            pad = np.zeros((MAX_LIGHTS,) + arr.shape[1:], np.float32)
            pad[: len(arr)] = arr
            _uset(prog, f"u_light_{name}", pad)
        _uset(prog, "u_num_lights", len(L))
        _uset(prog, "u_global_ambient", prep.global_ambient)
        m = obj.material
        for k in ("ambient", "diffuse", "specular", "emission"):
            _uset(prog, f"u_mat_{k}", np.asarray(getattr(m, k), np.float32))
        _uset(prog, "u_mat_shininess", float(np.float32(m.shininess)))
        self.texture = None
        if textured:
            s = slots[0]
            scale = np.ones((5, 2), np.float32)
            p0, p1 = np.zeros((5, 4), np.float32), np.zeros((5, 4), np.float32)
            ca, cb = np.zeros((5, 3), np.float32), np.zeros((5, 3), np.float32)
            scale[s.slot], p0[s.slot], p1[s.slot], ca[s.slot], cb[s.slot] = s.scale, s.p0, s.p1, s.color_a, s.color_b
            for name, arr in (("u_tex_scale", scale), ("u_tex_p0", p0), ("u_tex_p1", p1),
                              ("u_tex_color_a", ca), ("u_tex_color_b", cb)):
                _uset(prog, name, arr)
            _uset(prog, "u_bump_height", 0.0)
            if s.kind == 0:
                img = s.texture.image
                self.texture = ctx.texture((img.shape[1], img.shape[0]), 4, np.ascontiguousarray(img).tobytes(), dtype="f4")
                self.texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
                self.texture.repeat_x = self.texture.repeat_y = True
                self.tex_unit = s.slot
                _uset(prog, "u_tex_diffuse", s.slot)
        bufs = self.buffers(obj.mesh, textured)

        from glpipe.gl.renderer import BASE_LAYOUT, TEXTURE_LAYOUT, buffer_format
        content = [(bufs[0], *buffer_format(prog, BASE_LAYOUT))]
        if textured:
            content.append((bufs[2], *buffer_format(prog, TEXTURE_LAYOUT)))
        self.vao = ctx.vertex_array(prog, content, index_buffer=bufs[1], index_element_size=4)
        self.fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((w, h), components=4)],
                                   depth_attachment=ctx.depth_renderbuffer((w, h)))
        self.color = np.empty((h, w, 4), np.uint8)
        self.depth = np.empty((h, w), np.float32)
        self.flags = moderngl.DEPTH_TEST | (moderngl.CULL_FACE if obj.cull != "none" else 0)
        self.bg = tuple(float(c) for c in prep.background)
        self.size = (w, h)



# ----------------------------------------------------------------------------- independent minimal
# Written by hand from the lecture's formulas, not from glpipe's shader files: one point light
# (no attenuation, no spot), Blinn-Phong per vertex (gouraud) or per fragment (phong), with the
# procedural checker multiplying the diffuse coefficient in the textured rows.
_IND_HEAD = """#version 330
uniform mat4 mv;
uniform mat4 proj;
uniform mat3 nmat;
uniform vec3 light_eye;
uniform vec3 ka, kd, ks, ke, ga, la, ld, ls;
uniform float shininess;
uniform vec2 tex_scale;
vec3 shade(vec3 p, vec3 nrm, vec3 rho_d) {
    vec3 n = normalize(nrm);
    vec3 e = normalize(-p);
    vec3 l = normalize(light_eye - p);
    float diff = max(dot(l, n), 0.0);
    vec3 h = l + e;
    float hl = length(h);
    float spec = diff > 0.0 ? pow(hl > 0.0 ? max(dot(h, n) / hl, 0.0) : 0.0, shininess) : 0.0;
    return clamp(ke + ga * ka + la * ka + diff * ld * rho_d + spec * ls * ks, 0.0, 1.0);
}
"""
IND_GOURAUD_VS = _IND_HEAD + """
in vec3 pos;
in vec3 nrm;
smooth out vec3 color;
void main() {
    vec4 p = mv * vec4(pos, 1.0);
    gl_Position = proj * p;
    color = shade(p.xyz, nmat * nrm, kd);
}
"""
IND_GOURAUD_FS = """#version 330
smooth in vec3 color;
out vec4 frag;
void main() { frag = vec4(color, 1.0); }
"""
IND_PHONG_VS = """#version 330
uniform mat4 mv;
uniform mat4 proj;
uniform mat3 nmat;
in vec3 pos;
in vec3 nrm;
#ifdef CHECKER
in vec2 st;
smooth out vec2 v_st;
#endif
smooth out vec3 v_pos;
smooth out vec3 v_nrm;
void main() {
    vec4 p = mv * vec4(pos, 1.0);
    gl_Position = proj * p;
    v_pos = p.xyz;
    v_nrm = nmat * nrm;
#ifdef CHECKER
    v_st = st;
#endif
}
"""
IND_PHONG_FS = _IND_HEAD + """
smooth in vec3 v_pos;
smooth in vec3 v_nrm;
#ifdef CHECKER
smooth in vec2 v_st;
#endif
out vec4 frag;
void main() {
    vec3 rho_d = kd;
#ifdef CHECKER
    ivec2 cell = ivec2(floor(v_st * tex_scale));
    rho_d *= ((cell.x + cell.y) & 1) == 0 ? vec3(1.0) : vec3(0.0);
#endif
    frag = vec4(shade(v_pos, v_nrm, rho_d), 1.0);
}
"""


def _with_define(src: str, name: str | None) -> str:
    return src if name is None else src.replace("#version 330\n", f"#version 330\n#define {name} 1\n", 1)


class Independent(_Floor):
    """The floor for target 1: a single-purpose moderngl program for the benchmark scene with
    its own GLSL (above), its uniforms set once, its indexed vertex buffers uploaded once, one
    fbo, colour + depth read_into preallocated arrays. Only the benchmark's scenes: one object,
    one point light without attenuation, no texture or the checker on the diffuse coefficient.
    Shares glpipe's context, as Minimal does."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.programs = {}
        self.bufs = {}

    def _program(self, shading: str, checker: bool):
        key = (shading, checker)
        if key not in self.programs:
            d = "CHECKER" if checker else None
            vs, fs = ((IND_GOURAUD_VS, IND_GOURAUD_FS) if shading == "gouraud" else (IND_PHONG_VS, IND_PHONG_FS))
            self.programs[key] = self.ctx.program(vertex_shader=_with_define(vs, d),
                                                  fragment_shader=_with_define(fs, d))
        return self.programs[key]

    def _buffers(self, mesh, checker: bool):
        key = (id(mesh), checker)
        if key not in self.bufs:
            from glpipe.scene.geometry import vertex_input
            v = vertex_input(mesh)
            cols = [v.positions, v.normals] + ([v.texcoords] if checker else [])
            self.bufs[key] = (self.ctx.buffer(np.ascontiguousarray(np.hstack(cols), np.float32)),
                              self.ctx.buffer(v.corner_vertex.astype(np.uint32)))
        return self.bufs[key]

    def release_mesh(self, mesh):
        for key in [k for k in self.bufs if k[0] == id(mesh)]:
            for b in self.bufs.pop(key):
                b.release()

    def setup(self, scene, w: int, h: int):
        import moderngl
        obj, light, cam = scene.objects[0], scene.lights[0], scene.camera
        tex = obj.textures
        checker = bool(tex)
        if tex and (len(tex) > 1 or tex[0].image is not None or tex[0].use != "diffuse"):
            raise ValueError("Independent draws no texture but the procedural checker on the diffuse")
        prog = self._program(obj.shading, checker)
        f32 = lambda a: np.asarray(a, np.float64).astype(np.float32)   # noqa: E731
        view = cam.view_matrix()
        mv = view @ obj.model_matrix()
        # the normal matrix: inverse transpose of the modelview's upper 3x3
        nmat = np.linalg.inv(mv[:3, :3]).T
        prog["mv"].write(f32(mv).T.tobytes())
        prog["proj"].write(f32(cam.projection_matrix(w, h)).T.tobytes())
        prog["nmat"].write(f32(nmat).T.tobytes())
        m = obj.material
        vals = {"light_eye": (view @ [*light.position, 1.0])[:3], "ka": m.ambient, "kd": m.diffuse,
                "ks": m.specular, "ke": m.emission, "ga": scene.global_ambient, "la": light.ambient,
                "ld": light.diffuse, "ls": light.specular}
        for name, value in vals.items():
            if name in prog:
                prog[name].value = tuple(float(x) for x in f32(value))
        prog["shininess"].value = float(np.float32(m.shininess))
        if checker:
            prog["tex_scale"].value = tuple(float(x) for x in f32(tex[0].scale))
        vbo, ibo = self._buffers(obj.mesh, checker)
        fmt = ("3f 3f 2f", "pos", "nrm", "st") if checker else ("3f 3f", "pos", "nrm")
        self.vao = self.ctx.vertex_array(prog, [(vbo, *fmt)], index_buffer=ibo, index_element_size=4)
        self.fbo = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer((w, h), components=4)],
                                        depth_attachment=self.ctx.depth_renderbuffer((w, h)))
        self.color = np.empty((h, w, 4), np.uint8)
        self.depth = np.empty((h, w), np.float32)
        self.flags = moderngl.DEPTH_TEST | (moderngl.CULL_FACE if obj.cull != "none" else 0)
        # llvmpipe's triangle setup orders the vertices by the provoking-vertex convention
        # and the depth plane rounds accordingly (see benchmarks/views.py); glpipe draws with
        # the first-vertex convention
        self.ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION
        self.bg = tuple(float(c) for c in f32(scene.background))
        self.size = (w, h)

    def matches(self, scene, frame) -> tuple[bool, str]:
        """This program's image against glpipe's frame under the comparison policy."""
        import glpipe
        from glpipe.testing.comparison import policy_for
        c, d = self.frame()
        mine = glpipe.Frame(c[::-1].copy(), d[::-1].copy(), "independent", "", scene.camera.near, scene.camera.far)
        res = glpipe.compare(frame, mine, **policy_for(scene))
        return bool(res), str(res)



# ----------------------------------------------------------------------------- workers
def _vm_hwm() -> int | None:
    """VmHWM of /proc/self/status in bytes (the mm's own peak, a cross-check of ru_maxrss)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def worker_reference(job: dict) -> dict:
    """A fresh process: render the row once (peak RSS), then time a few more renders."""
    import glpipe
    mesh = load_mesh(job["mesh_npz"])
    shading, texture = texture_of(job["shading"])
    scene = build_scene(mesh, job["kind"], shading, texture, job.get("image"))
    w = job["size"]
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t = time.perf_counter()
    f = glpipe.render(scene, w, w, backend="reference")
    warm = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    hwm = _vm_hwm()
    if job.get("save"):
        np.savez(job["save"], color=f.color, depth=f.depth)
    warm_timings = f.timings
    del f
    # a fast row gets more runs: its median then steadies against the load of a shared machine
    reps = job["repeats"] if warm < job["slow_s"] else max(1, job["repeats"] - 1)
    if warm < job["slow_s"] / 3:
        reps = 2 * job["repeats"] + 1
    if warm > job["very_slow_s"]:
        reps = 1
    times, stages = [], []
    if job.get("one_run"):      # the memory rows: the first render is the figure (and the time)
        reps, times, stages = 0, [warm], [warm_timings]
    for _ in range(reps):
        t = time.perf_counter()
        f = glpipe.render(scene, w, w, backend="reference")
        times.append(time.perf_counter() - t)
        stages.append(f.timings)
        del f
    i = int(np.argsort(times)[len(times) // 2])
    # the peak over every render of the row (the first one, with the mesh's cached vertex
    # data built, is usually the highest: peak_rss_first)
    return {"median": statistics.median(times), "min": min(times), "max": max(times), "n": len(times),
            "one_run": bool(job.get("one_run")), "warm": warm, "stages": {k: stages[i].get(k, 0.0) for k in REF_STAGES},
            "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "peak_rss_first": peak,
            "base_rss": base, "vm_hwm": _vm_hwm(), "vm_hwm_first": hwm}


def worker_gl_memory(job: dict) -> dict:
    """A fresh process: the row's GL renders (the first, then ``renders`` more, as the timed
    loop draws them) and the process's peak resident set afterwards."""
    import glpipe
    from glpipe.gl.context import get_context
    mesh = load_mesh(job["mesh_npz"])
    shading, texture = texture_of(job["shading"])
    scene = build_scene(mesh, job["kind"], shading, texture, job.get("image"))
    w = job["size"]
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    get_context()
    ctx_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    for _ in range(1 + job["renders"]):
        f = glpipe.render(scene, w, w, backend="gl")
        del f
    return {"peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "base_rss": base,
            "context_rss": ctx_rss, "vm_hwm": _vm_hwm(), "renders": 1 + job["renders"]}


def worker_pyrender(jobs: list) -> list:
    os.environ["PYOPENGL_PLATFORM"] = "egl"
    import pyrender
    import trimesh
    from PIL import Image
    results = []
    renderers = {}
    meshes = {}
    for job in jobs:
        try:
            if job["mesh_npz"] not in meshes:
                meshes.clear()
                meshes[job["mesh_npz"]] = load_mesh(job["mesh_npz"])
            mesh = meshes[job["mesh_npz"]]
            gscene = build_scene(mesh, job["kind"], "phong", None)
            obj = gscene.objects[0]
            p, n, t = mesh.corners()
            F = mesh.n_faces
            tm = trimesh.Trimesh(vertices=p, faces=np.arange(3 * F, dtype=np.int64).reshape(F, 3),
                                 vertex_normals=n, process=False)
            tex = None
            uv = None
            if job["texture"] == "checker":       # glpipe's checker, scale 8x8, baked into an image
                s = 512
                v, u = np.mgrid[0:s, 0:s] * 8 // s
                img = np.where(((u + v) % 2 == 0)[..., None], 255, 0).astype(np.uint8).repeat(3, -1)
                tex = pyrender.Texture(source=img, source_channels="RGB")
                uv = t
            elif job["texture"] == "image":
                img = np.asarray(Image.open(job["image"]).convert("RGB"))[::-1].copy()
                tex = pyrender.Texture(source=img, source_channels="RGB")
                uv = t * 4.0
            if uv is not None:
                tm.visual = trimesh.visual.TextureVisuals(uv=uv)
            mat = pyrender.MetallicRoughnessMaterial(
                baseColorFactor=[*obj.material.diffuse, 1.0], metallicFactor=0.0, roughnessFactor=0.5,
                alphaMode="OPAQUE", doubleSided=(obj.cull == "none"), baseColorTexture=tex)
            t0 = time.perf_counter()
            pm = pyrender.Mesh.from_trimesh(tm, material=mat, smooth=True)
            build = time.perf_counter() - t0
            sc = pyrender.Scene(ambient_light=[0.1, 0.1, 0.1], bg_color=[0.05, 0.05, 0.08, 0.0])
            sc.add(pm, pose=obj.model_matrix())
            cam = gscene.camera
            sc.add(pyrender.PerspectiveCamera(yfov=math.radians(cam.fov_y), znear=cam.near, zfar=cam.far,
                                              aspectRatio=1.0), pose=np.linalg.inv(cam.view_matrix()))
            lp = np.eye(4)
            lp[:3, 3] = gscene.lights[0].position
            sc.add(pyrender.PointLight(color=[1.0, 1.0, 1.0], intensity=40.0), pose=lp)
            w = job["size"]
            if w not in renderers:
                for r in renderers.values():
                    r.delete()
                renderers.clear()
                renderers[w] = pyrender.OffscreenRenderer(w, w)
            r = renderers[w]
            t0 = time.perf_counter()
            color, depth = r.render(sc)
            warm = time.perf_counter() - t0
            t0 = time.perf_counter()
            r.render(sc)
            est = time.perf_counter() - t0
            n_frames = int(min(job["n_max"], max(job["n_min"], job["budget_s"] // max(est, 1e-4))))
            times = [est]
            for _ in range(n_frames - 1):
                t0 = time.perf_counter()
                color, depth = r.render(sc)
                times.append(time.perf_counter() - t0)
            results.append({"median": statistics.median(times), "min": min(times), "max": max(times),
                            "n": len(times), "warm": warm, "mesh_build": build,
                            "covered": int((depth > 0).sum())})
            del sc, pm, tm
        except Exception as e:
            results.append({"error": f"{type(e).__name__}: {e}"})
    for r in renderers.values():
        r.delete()
    return results


def run_worker(kind: str, job, timeout: float):
    # Through /bin/sh, which forks the worker: a process exec'd straight from this one
    # inherits this process's RSS high-water mark as its own ru_maxrss (Linux copies the
    # exec'ing mm's hiwater into signal->maxrss), which would put the parent's few hundred
    # MB (meshes, GL driver) under every row's peak.
    cmd = ["/bin/sh", "-c", '"$0" "$@"; exit $?', sys.executable, str(Path(__file__).resolve()),
           "--worker", kind, json.dumps(job)]
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return _json_of(cmd, env, timeout, "skipped")


def _json_of(cmd, env, timeout: float, on_timeout: str) -> dict:
    """The JSON object a benchmark subprocess prints last; {on_timeout: ...} when it runs out
    of time, {"error": its last stderr line} when it fails."""
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)
    except subprocess.TimeoutExpired:
        return {on_timeout: f"timeout after {timeout:.0f} s"}
    if out.returncode:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_scenes_rss(n: int, every: int, warmup: int, timeout: float = 900) -> dict:
    """benchmarks/scenes_rss.py in a fresh process, with Mesa's on-disk shader cache off:
    every program is compiled (the most allocation, and the same every run whatever the
    cache holds)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", MESA_SHADER_CACHE_DISABLE="true",
               PYTHONPATH=os.pathsep.join([str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
    cmd = [sys.executable, str(HERE / "scenes_rss.py"), "--scenes", str(n), "--every", str(every),
           "--warmup", str(warmup), "--json"]
    return _json_of(cmd, env, timeout, "error")


# ----------------------------------------------------------------------------- GL timing
def time_gl(scene, w: int, minimal: Minimal | None, n_min: int, n_max: int, budget: float,
            independent: Independent | None = None):
    """glpipe GL end to end, interleaved with the minimal program's and the independent
    program's frames (A B C A B C ...), so load from other processes hits all alike."""
    import glpipe
    frame = glpipe.render(scene, w, w, backend="gl")          # warm-up: VBO upload, fbo, program
    if minimal is not None:
        minimal.setup(scene, w, w)
        minimal.frame()
    if independent is not None:
        independent.setup(scene, w, w)
        independent.frame()
    t0 = time.perf_counter()
    frame = glpipe.render(scene, w, w, backend="gl")
    est = time.perf_counter() - t0
    n = int(min(n_max, max(n_min, budget // max(est, 1e-4))))
    gl_t, min_t, ind_t, stages = [], [], [], []
    for _ in range(n):
        t0 = time.perf_counter()
        frame = glpipe.render(scene, w, w, backend="gl")
        gl_t.append(time.perf_counter() - t0)
        stages.append(frame.timings)
        if minimal is not None:
            t0 = time.perf_counter()
            minimal.frame()
            min_t.append(time.perf_counter() - t0)
        if independent is not None:
            t0 = time.perf_counter()
            independent.frame()
            ind_t.append(time.perf_counter() - t0)
    res = {"gl": {"median": statistics.median(gl_t), "min": min(gl_t), "max": max(gl_t), "n": n,
                  "stages": {k: statistics.median(s[k] for s in stages) for k in GL_STAGES}}}
    if minimal is not None:
        c, d = minimal.frame()
        res["minimal"] = {"median": statistics.median(min_t), "min": min(min_t), "max": max(min_t), "n": n,
                          "same_image": bool(np.array_equal(c[::-1], frame.color) and
                                             np.array_equal(d[::-1], frame.depth))}
        minimal.teardown()
    if independent is not None:
        ok, why = independent.matches(scene, frame)
        res["independent"] = {"median": statistics.median(ind_t), "min": min(ind_t), "max": max(ind_t),
                              "n": n, "same_image": ok, "compare": why}
        independent.teardown()
    return res, frame


# ----------------------------------------------------------------------------- report
def header_info(args) -> dict:
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from glpipe.gl.context import get_context
    gl = get_context()
    vers = {}
    for mod in ("numpy", "moderngl", "pyrender", "trimesh", "matplotlib"):
        try:
            vers[mod] = __import__(mod).__version__ if mod != "pyrender" else _pyrender_version()
        except Exception:
            vers[mod] = None
    return {
        "cpu": cpu, "cores": os.cpu_count(), "cores_usable": len(os.sched_getaffinity(0)),
        "gl_renderer": gl.renderer, "gl_version": gl.version, "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "python": platform.python_version(), "versions": vers, "mode": "quick" if args.quick else "full",
        "loadavg_start": os.getloadavg(),
        "env": {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "LP_NUM_THREADS",
                                               "GALLIUM_DRIVER", "GLPIPE_BACKEND", "OMP_NUM_THREADS")},
    }


def _pyrender_version():
    from importlib.metadata import version
    return version("pyrender")


def pf(ok: bool | None) -> str:
    return "-" if ok is None else ("PASS" if ok else "MISS")


def ms(x) -> str:
    if x is None:
        return "-"
    return f"{x * 1e3:.2f}" if x < 3e-3 else f"{x * 1e3:.1f}" if x < 10 else f"{x * 1e3:.0f}"


def fmt_table(rows) -> list[str]:
    head = ("| mesh | tris | size | shading | GL ms | minimal ms | GL/min (<=1.15) | independent ms | "
            "GL/indep (<=1.15) | pyrender ms | "
            "pyr/GL (>=6) | ref ms | ref vertex/clip/raster/depth/shade/output ms | ref/GL | GL peak RSS MiB | "
            "ref peak RSS MiB |")
    lines = [head, "|" + "---|" * 16]
    for r in rows:
        g = r["gl"]["median"]
        mn = r.get("minimal")
        pyr = r.get("pyrender") or {}
        ref = r.get("reference") or {}
        gm = f"{g / mn['median']:.2f} {pf(g / mn['median'] <= T_GL_MIN)}" if mn else "-"
        if mn and not mn["same_image"]:
            gm += " (image differs!)"
        ind = r.get("independent")
        gi = f"{g / ind['median']:.2f} {pf(g / ind['median'] <= T_GL_MIN)}" if ind else "-"
        if ind and not ind["same_image"]:
            gi += " (image differs!)"
        if "median" in pyr:
            pyr_ms, pg = ms(pyr["median"]), f"{pyr['median'] / g:.1f} {pf(pyr['median'] / g >= T_PYR_GL)}"
        else:
            pyr_ms, pg = (pyr.get("skipped") or pyr.get("error") or "-")[:40], "-"
        if "median" in ref:
            st = "/".join(ms(ref["stages"][k]) for k in REF_STAGES)
            rg = f"{ref['median'] / g:.1f}"
            if r.get("ref_matches_gl") is False:
                rg += " (differs!)"
            ref_ms, rss = ms(ref["median"]) + (" (1 run)" if ref.get("one_run") else ""), f"{ref['peak_rss'] / 2**20:.0f}"
        else:
            ref_ms = (ref.get("skipped") and "skipped") or (ref.get("error") and "error") or "-"
            st, rg, rss = (ref.get("skipped") or ref.get("error") or "-")[:60], "-", "-"
        glm = r.get("gl_memory") or {}
        gl_rss = f"{glm['peak_rss'] / 2**20:.0f}" if "peak_rss" in glm else ("error" if "error" in glm else "-")
        lines.append(f"| {r['mesh']} | {r['tris']:,} | {r['size']}² | {r['shading']} | {ms(g)} | "
                     f"{ms(mn['median']) if mn else '-'} | {gm} | {ms(ind['median']) if ind else '-'} | {gi} | {pyr_ms} | {pg} | {ref_ms} | {st} | {rg} | {gl_rss} | {rss} |")
    return lines


def find(rows, mesh, size, shading):
    for r in rows:
        if r["mesh"] == mesh and r["size"] == size and r["shading"] == shading:
            return r
    return None


def backend_time(r, backend):
    if r is None:
        return None
    if backend == "gl":
        return r["gl"]["median"]
    d = r.get(backend) or {}
    return d.get("median")


BACKENDS = ("gl", "minimal", "independent", "pyrender", "reference")
BACKEND_LABEL = {"gl": "glpipe GL", "minimal": "minimal moderngl", "independent": "independent moderngl",
                 "pyrender": "pyrender", "reference": "reference"}


def scaling(rows, sphere_labels, sizes, shadings):
    """Per backend and shading: time ratios along triangles (at 512²) and pixels (at 100k)."""
    out = []
    tri_meshes = [m for m in sphere_labels if m != "sphere-1k"] if "sphere-1M" in sphere_labels else sphere_labels

    def curve(backend, sh, axis, pts):
        """pts: (size measure, time, label) along one axis -> one row, or None."""
        pts = [p for p in pts if p[1]]
        if len(pts) < 2:
            return None
        steps = [f"{pts[i + 1][1] / pts[i][1]:.2f}x" for i in range(len(pts) - 1)]
        (p1, t1, m1), (p2, t2, m2) = pts[0], pts[-1]
        per10 = (t2 / t1) ** (1 / math.log10(p2 / p1))
        return {"backend": backend, "shading": sh, "axis": axis, "range": f"{m1} -> {m2}",
                "steps": " -> ".join(steps), "per10x": per10, "pass": per10 <= T_SCALE}

    for backend in BACKENDS:
        for sh in shadings:
            tri = [(find(rows, m, 512, sh), m) for m in tri_meshes]
            pix = [(find(rows, "sphere-100k", s, sh), s) for s in sizes]
            for row in (curve(backend, sh, "triangles @512²",
                              [(r["tris"], backend_time(r, backend), m) for r, m in tri if r is not None]),
                        curve(backend, sh, "pixels @100k",
                              [(s * s, backend_time(r, backend), f"{s}²") for r, s in pix if r is not None])):
                if row is not None:
                    out.append(row)
    return out


def targets(rows, scal, scenes_rss=None):
    t = []
    ratios = [(r["gl"]["median"] / r["minimal"]["median"], r) for r in rows if r.get("minimal")]
    if ratios:
        n_ok = sum(x <= T_GL_MIN for x, _ in ratios)
        n_ok_min = sum(r["gl"]["min"] / r["minimal"]["min"] <= T_GL_MIN for _, r in ratios)
        worst = max(ratios, key=lambda x: x[0])
        t.append({"target": f"glpipe GL / minimal <= {T_GL_MIN}",
                  "value": f"{n_ok}/{len(ratios)} rows pass; median {statistics.median(x for x, _ in ratios):.2f}, "
                           f"worst {worst[0]:.2f} ({worst[1]['mesh']} {worst[1]['size']}² {worst[1]['shading']}); "
                           f"on best-of-N frames instead of medians {n_ok_min}/{len(ratios)} pass",
                  "pass": n_ok == len(ratios)})
    ind = [(r["gl"]["median"] / r["independent"]["median"], r) for r in rows if r.get("independent")]
    if ind:
        n_ok = sum(x <= T_GL_MIN for x, _ in ind)
        n_ok_min = sum(r["gl"]["min"] / r["independent"]["min"] <= T_GL_MIN for _, r in ind)
        worst = max(ind, key=lambda x: x[0])
        miss = [f"{r['mesh']} {r['size']}² {r['shading']} {x:.2f}" for x, r in ind if x > T_GL_MIN]
        t.append({"target": f"1. glpipe GL / independent minimal program <= {T_GL_MIN} at every row",
                  "value": f"{n_ok}/{len(ind)} rows pass; median {statistics.median(x for x, _ in ind):.2f}, "
                           f"worst {worst[0]:.2f} ({worst[1]['mesh']} {worst[1]['size']}² {worst[1]['shading']}); "
                           f"on best-of-N frames {n_ok_min}/{len(ind)} pass"
                           + (f"; misses: {', '.join(miss)}" if miss else ""),
                  "pass": n_ok == len(ind)})
    pr = [(r["pyrender"]["median"] / r["gl"]["median"], r) for r in rows if (r.get("pyrender") or {}).get("median")]
    if pr:
        n_ok = sum(x >= T_PYR_GL for x, _ in pr)
        worst = min(pr, key=lambda x: x[0])
        t.append({"target": f"pyrender / glpipe GL >= {T_PYR_GL:g}",
                  "value": f"{n_ok}/{len(pr)} rows pass; median {statistics.median(x for x, _ in pr):.1f}, "
                           f"worst {worst[0]:.1f} ({worst[1]['mesh']} {worst[1]['size']}² {worst[1]['shading']})",
                  "pass": n_ok == len(pr)})
    for sh, lim in (("gouraud", T_REF_GOURAUD), ("textured", T_REF_TEXTURED)):
        r = find(rows, "sphere-100k", 512, sh)
        v = backend_time(r, "reference")
        if v:
            x = v / r["gl"]["median"]
            t.append({"target": f"reference / GL <= {lim:g} (sphere-100k 512² {sh}{' = Phong + checker' if sh == 'textured' else ''})",
                      "value": f"{x:.2f} (ref {ms(v)} ms, GL {ms(r['gl']['median'])} ms)", "pass": x <= lim})
    # issue 16 target 2: the reference within 5x of GL at every row up to 2048², 2.5x at 100k 512² gouraud
    ref_rows = [(backend_time(r, "reference") / r["gl"]["median"], r) for r in rows
                if r["size"] <= 2048 and r["shading"] in SHADINGS and backend_time(r, "reference")]
    if ref_rows:
        miss = [(x, r) for x, r in ref_rows if x > T_REF_EVERY]
        worst, wr = max(ref_rows, key=lambda p: p[0])
        t.append({"target": f"2. reference / GL <= {T_REF_EVERY:g} at every row up to 2048²",
                  "value": f"{len(ref_rows) - len(miss)}/{len(ref_rows)} rows pass; worst {worst:.2f} "
                           f"({wr['mesh']} {wr['size']}² {wr['shading']})"
                           + ("; misses: " + ", ".join(f"{r['mesh']} {r['size']}² {r['shading']} {x:.1f}"
                                                       for x, r in miss) if miss else ""),
                  "pass": not miss})
    r = find(rows, "sphere-100k", 512, "gouraud")
    v = backend_time(r, "reference")
    if v:
        x = v / r["gl"]["median"]
        t.append({"target": f"2. reference / GL <= {T_REF_100K:g} (sphere-100k 512² gouraud)",
                  "value": f"{x:.2f} (ref {ms(v)} ms, GL {ms(r['gl']['median'])} ms)", "pass": x <= T_REF_100K})
    both = [s for s in scal if s["backend"] in ("gl", "reference")]    # the target's two backends
    if both:
        n_ok = sum(s["pass"] for s in both)
        worst = max(both, key=lambda s: s["per10x"])
        miss = [f"{BACKEND_LABEL[s['backend']]} {s['shading']} {s['axis']} {s['per10x']:.2f}x" for s in both if not s["pass"]]
        t.append({"target": f"3. scaling: 10x triangles or pixels costs <= {T_SCALE:g}x (glpipe GL and reference)",
                  "value": f"{n_ok}/{len(both)} curves pass; worst {worst['per10x']:.2f}x per 10x "
                           f"({BACKEND_LABEL[worst['backend']]} {worst['shading']} {worst['axis']} {worst['range']})"
                           + (f"; misses: {', '.join(miss)}" if miss else "")
                           + "; the floors' and pyrender's curves are in the scaling table",
                  "pass": n_ok == len(both)})
    mem = [r for r in rows if r["mesh"] == "sphere-1M" and r["size"] == 1024 and (r.get("reference") or {}).get("peak_rss")]
    if mem:
        worst = max(mem, key=lambda r: r["reference"]["peak_rss"])
        p = worst["reference"]["peak_rss"]
        t.append({"target": "reference peak RSS <= 1.5 GB (1M triangles, 1024²)",
                  "value": f"max {p / 1e9:.2f} GB = {p / 2**20:.0f} MiB ({worst['shading']}); "
                           + ", ".join(f"{r['shading']} {r['reference']['peak_rss'] / 2**20:.0f} MiB" for r in mem),
                  "pass": p <= T_MEM_BYTES})
    ref = [r for r in rows if (r.get("reference") or {}).get("peak_rss") and r["size"] <= MEM_SIZE]
    if ref:
        worst = max(ref, key=lambda r: r["reference"]["peak_rss"])
        p = worst["reference"]["peak_rss"]
        top = max(r["size"] for r in ref)
        at_top = [r for r in ref if r["size"] == top]
        n_ok = sum(r["reference"]["peak_rss"] <= T_REF_MEM_BYTES for r in ref)
        unmeasured = [r for r in rows if r["size"] <= MEM_SIZE and not (r.get("reference") or {}).get("peak_rss")]
        t.append({"target": f"6. reference peak RSS <= {T_REF_MEM_BYTES / 1e9:g} GB at every row up to {MEM_SIZE}²",
                  "value": f"{n_ok}/{len(ref)} rows pass; max {p / 1e9:.2f} GB = {p / 2**20:.0f} MiB "
                           f"({worst['mesh']} {worst['size']}² {worst['shading']}); at {top}²: "
                           + ", ".join(f"{r['mesh'].removeprefix('sphere-')} {r['shading']} "
                                       f"{r['reference']['peak_rss'] / 2**20:.0f}" for r in at_top) + " MiB"
                           + (f" (rows only up to {top}²: not the target's {MEM_SIZE}²)" if top < MEM_SIZE else "")
                           + (f"; {len(unmeasured)} rows without a figure (skipped or failed)" if unmeasured else ""),
                  "pass": n_ok == len(ref) and top == MEM_SIZE and not unmeasured})
    if scenes_rss is not None:
        if "error" in scenes_rss or scenes_rss.get("growth_after_warmup") is None:
            scenes_rss.setdefault("error", f"too few samples after the warm-up of {scenes_rss.get('warmup')} scenes")
            t.append({"target": "6. GL RSS flat over 1,000 distinct scenes", "value": scenes_rss["error"], "pass": False})
        else:
            r = scenes_rss
            g, n = r["growth_after_warmup"], r["scenes"]
            t.append({"target": f"6. GL RSS flat over 1,000 distinct scenes (growth after the first {r['warmup']} "
                                f"< {r['limit_mb']:g} MB)",
                      "value": f"{n} scenes ({r['combos']} programs at random, {r['size']}²): "
                               f"{r['samples'][1][1] / 2**20:.1f} MiB after {r['samples'][1][0]}, "
                               f"{r['samples'][-1][1] / 2**20:.1f} after {n}; after the first {r['warmup']}: "
                               f"{g / 1e6:+.2f} MB, slope {r['slope_bytes_per_scene'] * 100 / 1e3:+.0f} kB per 100 scenes; "
                               f"the context holds {r['cache']['programs']} programs, {r['cache']['objects']} buffers"
                               + (" (fewer scenes than the target's 1,000)" if n < 1000 else ""),
                      "pass": bool(r["pass"]) and n >= 1000})
    return t


def plot(rows, sphere_labels, sizes, shadings, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    colors = {"gl": "tab:blue", "minimal": "tab:green", "independent": "tab:olive", "pyrender": "tab:orange",
              "reference": "tab:red"}
    styles = {"gouraud": "-", "phong": "--", "textured": ":"}
    marks = {"gouraud": "o", "phong": "s", "textured": "^"}
    for backend in BACKENDS:
        for sh in shadings:
            pts = [(r["tris"], backend_time(r, backend)) for r in (find(rows, m, 512, sh) for m in sphere_labels) if r]
            pts = [p for p in pts if p[1]]
            if pts:
                axes[0].plot(*zip(*pts), styles[sh], marker=marks[sh], color=colors[backend],
                             label=f"{BACKEND_LABEL[backend]} {sh}")
            pts = [(s * s, backend_time(r, backend)) for r, s in ((find(rows, "sphere-100k", s, sh), s) for s in sizes) if r]
            pts = [p for p in pts if p[1]]
            if pts:
                axes[1].plot(*zip(*pts), styles[sh], marker=marks[sh], color=colors[backend],
                             label=f"{BACKEND_LABEL[backend]} {sh}")
    for ax, xl, title in ((axes[0], "triangles", "time vs triangles (sphere, 512²)"),
                          (axes[1], "pixels", "time vs pixels (sphere-100k)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("seconds per frame")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- main
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1k/10k/100k x 256²/512² x gouraud/phong, fewer repeats")
    ap.add_argument("--out", type=Path, help="output folder (default benchmarks/out, or benchmarks/out/quick)")
    ap.add_argument("--no-pyrender", action="store_true", help="skip pyrender even if it is installed")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference renderer (and memory)")
    ap.add_argument("--no-obj", action="store_true", help="skip the OBJ terrain rows")
    ap.add_argument("--ref-timeout", type=float, default=None, help="seconds per reference row (then 'skipped')")
    ap.add_argument("--skip-heavy-ref", action="store_true",
                    help="skip the reference for sphere-1M x 2048² phong/textured rows (reported as skipped)")
    ap.add_argument("--rows", metavar="LABELS",
                    help="only these rows: comma-separated labels mesh-size-shading, e.g. "
                         "1k-256-gouraud,100k-512-textured,terrain-obj-500k-512-phong (shell patterns too: "
                         "'1M-4096-*'); with --quick, of the quick rows")
    ap.add_argument("--no-memory", action="store_true",
                    help="skip the GL peak-RSS processes per row and the distinct-scenes RSS loop")
    ap.add_argument("--scenes", type=int, default=None,
                    help="distinct scenes in the GL RSS loop (default 1000; 200 with --quick)")
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:
        kind, job = args.worker[0], json.loads(args.worker[1])
        res = {"ref": worker_reference, "glmem": worker_gl_memory, "pyrender": worker_pyrender}[kind](job)
        print(json.dumps(res))
        return

    t_start = time.perf_counter()
    quick = args.quick
    out_dir = args.out or (HERE / "out" / "quick" if quick else HERE / "out")
    out_dir.mkdir(parents=True, exist_ok=True)
    if quick:
        sphere_labels = ["sphere-1k", "sphere-10k", "sphere-100k"]
        sizes = [256, 512]
        shadings = ["gouraud", "phong"]
        # target 1's rows: Phong + texture at the small sizes too
        extra = [(m, sz, "textured") for m in ("sphere-1k", "sphere-10k") for sz in (256, 512)]
        extra += [("sphere-100k", 512, "textured"), ("sphere-100k", 512, "image")]
        gl_n = (15, 40, 0.25)
        ref_rep = dict(repeats=2, slow_s=0.3, very_slow_s=1.0)
        pyr_n = dict(n_min=2, n_max=5, budget_s=0.25)
        ref_timeout = args.ref_timeout or 30
        with_obj = False
    else:
        sphere_labels = list(SPHERES)
        sizes = [256, 512, 1024, 2048]
        shadings = list(SHADINGS)
        extra = [("sphere-100k", 512, "image"), ("sphere-1M", 1024, "image")]
        # target 6: the reference's memory up to 4096² (the most fragments: the terrain
        # fills most of the image; the most triangles: the 1M sphere)
        extra += [(m, MEM_SIZE, sh) for m in ("sphere-100k", "sphere-1M", TERRAIN_LABEL) for sh in SHADINGS]
        gl_n = (5, 25, 0.6)
        ref_rep = dict(repeats=3, slow_s=1.0, very_slow_s=3.0)
        pyr_n = dict(n_min=2, n_max=12, budget_s=0.8)
        ref_timeout = args.ref_timeout or 120
        with_obj = not args.no_obj
    lines_log = []

    def log(msg):
        print(msg, file=sys.stderr, flush=True)
        lines_log.append(msg)

    info = header_info(args)
    import glpipe  # noqa: F401
    from glpipe.gl.context import get_context
    gl = get_context()
    # the floors' moderngl calls need glpipe's context current in this thread; glpipe's renders
    # keep a binding made so (glpipe.gl.context.GLContext.bound), which spares them ~3 us of
    # eglMakeCurrent per frame (benchmarks/README.md)
    gl.make_current()
    minimal = Minimal(gl.ctx)
    independent = Independent(gl.ctx)
    plan = [(label, s, sh) for label in sphere_labels + ([TERRAIN_LABEL] if with_obj else [])
            for sh in shadings for s in sizes]
    plan += [e for e in extra if e not in plan and (e[0] != TERRAIN_LABEL or with_obj)]
    if args.rows:
        plan = select_rows(plan, args.rows, quick)
    order = sphere_labels + [TERRAIN_LABEL]
    plan.sort(key=lambda p: order.index(p[0]))      # stable: a mesh's rows together, as listed
    used = {p[0] for p in plan}
    meshes = make_meshes([m for m in sphere_labels if m in used], with_obj and TERRAIN_LABEL in used, log)
    if with_obj and TERRAIN_LABEL in used and TERRAIN_LABEL not in meshes:
        log(f"note: the terrain mesh is not {TERRAIN_LABEL} or was not loaded; its rows are skipped")
    plan = [p for p in plan if p[0] in meshes]
    image_path = CACHE / f"image-{IMAGE_SIZE}.png"
    if not image_path.exists():
        write_image(image_path, IMAGE_SIZE)
    have_pyrender = False
    if not args.no_pyrender:
        try:
            import importlib.util
            have_pyrender = importlib.util.find_spec("pyrender") is not None
        except Exception:
            have_pyrender = False
        if not have_pyrender:
            log("note: pyrender is not installed (pip install -r benchmarks/requirements.txt); its columns are empty")

    rows = []
    pyr_jobs = []
    for label, size, sh in plan:
        mesh, npz, minfo = meshes[label]
        kind = mesh_kind(label)
        shading, texture = texture_of(sh)
        scene = build_scene(mesh, kind, shading, texture, str(image_path))
        t0 = time.perf_counter()
        if size == MEM_SIZE:
            # the memory rows: 1-1.5 s a GL frame here, and as much for each floor; two GL
            # frames, no floors (target 1 is about the per-frame overhead of small frames)
            res, frame = time_gl(scene, size, None, 2, 2, 0.0)
        else:
            res, frame = time_gl(scene, size, minimal, *gl_n,
                                 independent=independent if texture != "image" else None)
        row = {"mesh": label, "tris": mesh.n_faces, "size": size, "shading": sh, **res}
        if not args.no_reference:
            heavy = label == "sphere-1M" and size == 2048 and sh != "gouraud"
            if args.skip_heavy_ref and heavy:
                row["reference"] = {"skipped": "--skip-heavy-ref"}
            else:
                save = str(CACHE / "ref-frame.npz") if size <= 512 else None
                job = {"mesh_npz": str(npz), "kind": kind, "shading": sh, "size": size,
                       "image": str(image_path), "save": save, **ref_rep, "one_run": size == MEM_SIZE}
                row["reference"] = run_worker("ref", job, ref_timeout)
                if save and "median" in row["reference"]:
                    d = np.load(save)
                    ref_frame = glpipe.Frame(d["color"], d["depth"], "reference", "", scene.camera.near,
                                             scene.camera.far)
                    row["ref_matches_gl"] = bool(glpipe.compare(frame, ref_frame))
        if have_pyrender and size != MEM_SIZE:     # the memory rows: not pyrender's (seconds a frame)
            pyr_key = (label, size, texture)
            row["_pyr_key"] = pyr_key
            if pyr_key not in [j[0] for j in pyr_jobs]:
                pyr_jobs.append((pyr_key, {"mesh_npz": str(npz), "kind": kind, "size": size,
                                           "texture": texture, "image": str(image_path), **pyr_n}))
        rows.append(row)
        ref = row.get("reference", {})
        log(f"{label:>16} {size:>4}² {sh:<8} GL {ms(row['gl']['median']):>6} ms  min {ms((row.get('minimal') or {}).get('median')):>6} ms"
            f"  ref {ms(ref.get('median')) if 'median' in ref else ref.get('skipped') or ref.get('error') or '-':>6} ms"
            f"  [{time.perf_counter() - t0:.1f} s, total {time.perf_counter() - t_start:.0f} s]")
        del frame
        if plan.index((label, size, sh)) == len(plan) - 1 or plan[plan.index((label, size, sh)) + 1][0] != label:
            minimal.release_mesh(mesh)
            independent.release_mesh(mesh)

    if pyr_jobs:
        log(f"pyrender: {len(pyr_jobs)} renders in a subprocess ...")
        t0 = time.perf_counter()
        res = run_worker("pyrender", [j for _, j in pyr_jobs], timeout=900 if not quick else 120)
        if isinstance(res, dict):            # the whole worker failed or timed out
            res = [res] * len(pyr_jobs)
        by_key = {k: r for (k, _), r in zip(pyr_jobs, res)}
        for row in rows:
            row["pyrender"] = by_key.get(row.pop("_pyr_key", None))
        log(f"pyrender done in {time.perf_counter() - t0:.0f} s")
    for row in rows:
        row.pop("_pyr_key", None)

    scenes_rss = None
    if not args.no_memory:
        # GL's peak: a fresh process per row, as the reference's (the benchmark's own process
        # holds every mesh, the floors' buffers and its high-water mark of earlier rows)
        log(f"GL memory: {len(rows)} rows, a fresh process each ...")
        t0 = time.perf_counter()
        for row in rows:
            npz = meshes[row["mesh"]][1]
            row["gl_memory"] = run_worker("glmem", {"mesh_npz": str(npz), "kind": mesh_kind(row["mesh"]),
                                                    "shading": row["shading"], "size": row["size"],
                                                    "image": str(image_path), "renders": 1}, 120)
        log(f"GL memory done in {time.perf_counter() - t0:.0f} s")
        n_scenes = args.scenes or (200 if quick else 1000)
        log(f"GL RSS over {n_scenes} distinct scenes (benchmarks/scenes_rss.py, a fresh process) ...")
        t0 = time.perf_counter()
        every = max(1, n_scenes // 10)
        warmup = 200 if n_scenes >= 1000 else every * 5      # the program cache fills in ~100
        scenes_rss = run_scenes_rss(n_scenes, every=every, warmup=warmup)
        log(f"GL RSS loop done in {time.perf_counter() - t0:.0f} s")

    scal = scaling(rows, [m for m in sphere_labels if m in meshes], sizes, shadings)
    tg = targets(rows, scal, scenes_rss)
    info["loadavg_end"] = os.getloadavg()
    info["elapsed_s"] = time.perf_counter() - t_start
    info["meshes"] = {k: {"tris": v[0].n_faces, **v[2]} for k, v in meshes.items()}

    env_set = {k: v for k, v in info["env"].items() if v is not None}
    out = []
    out.append(f"# glpipe benchmark ({info['mode']})")
    out.append("")
    out.append(f"- CPU: {info['cpu']}, {info['cores']} cores ({info['cores_usable']} usable)")
    out.append(f"- GL: {info['gl_renderer']} / {info['gl_version']}")
    out.append(f"- date: {info['date']}; Python {info['python']}, " +
               ", ".join(f"{k} {v}" for k, v in info["versions"].items() if v))
    out.append(f"- load average at start {info['loadavg_start'][0]:.2f}, at end {info['loadavg_end'][0]:.2f} "
               f"(other processes share this machine: timings are noisy); run took {info['elapsed_s']:.0f} s")
    out.append("- OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE: " +
               ", ".join(f"{k}={'set (' + str(info['env'][k]) + ')' if info['env'][k] is not None else 'not set'}"
                         for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")) +
               (f"; also set: {', '.join(f'{k}={v}' for k, v in env_set.items() if not k.startswith('OPENBLAS'))}"
                if any(not k.startswith("OPENBLAS") for k in env_set) else ""))
    for k, v in info["meshes"].items():
        extra_s = f", load_obj {v['load_obj_s']:.2f} s for {v['file_mb']:.0f} MB" if "load_obj_s" in v else ""
        out.append(f"- {k}: {v['tris']:,} triangles from {v['source']}{extra_s}")
    out.append("- times are medians in ms; shading 'textured' = Phong + procedural checker diffuse (8x8), "
               "'image' = Phong + 1024² image diffuse texture; pyrender draws its own PBR shader "
               "(the same for the gouraud and phong rows)")
    out.append("")
    out += fmt_table(rows)
    out.append("")
    out.append("## Targets")
    out.append("")
    out.append("| target | measured | |")
    out.append("|---|---|---|")
    for t in tg:
        out.append(f"| {t['target']} | {t['value']} | {pf(t['pass'])} |")
    out.append("")
    out.append("## Scaling (time ratio per step; per 10x = (t2/t1)^(1/log10(n2/n1)), target <= 10x)")
    out.append("")
    out.append("| backend | shading | axis | range | steps | per 10x | |")
    out.append("|---|---|---|---|---|---|---|")
    for s in scal:
        out.append(f"| {BACKEND_LABEL[s['backend']]} | {s['shading']} | {s['axis']} | {s['range']} | {s['steps']} | "
                   f"{s['per10x']:.2f}x | {pf(s['pass'])} |")
    bad = [r for r in rows if r.get("minimal") and not r["minimal"]["same_image"]]
    diff = [r for r in rows if r.get("ref_matches_gl") is False]
    checked = [r for r in rows if "ref_matches_gl" in r]
    out.append("")
    out.append(f"Checks: the minimal program's colour+depth equal glpipe's bit for bit in "
               f"{sum(1 for r in rows if r.get('minimal') and r['minimal']['same_image'])}/"
               f"{sum(1 for r in rows if r.get('minimal'))} rows"
               + (f" (differs: {', '.join(r['mesh'] + ' ' + str(r['size']) + ' ' + r['shading'] for r in bad)})" if bad else "")
               + f"; the independent program's equal glpipe's under glpipe.testing.comparison.policy_for in "
               + f"{sum(1 for r in rows if r.get('independent') and r['independent']['same_image'])}/"
               + f"{sum(1 for r in rows if r.get('independent'))} rows"
               + (f"; glpipe.compare(GL, reference) passes in {len(checked) - len(diff)}/{len(checked)} rows <= 512²"
                  if checked else "") + ".")
    if scenes_rss is not None and "samples" in scenes_rss:
        r = scenes_rss
        out.append("")
        out.append(f"## GL RSS over {r['scenes']} distinct scenes (benchmarks/scenes_rss.py)")
        out.append("")
        out.append(f"Each scene its own mesh, material, lights and texture, one of {r['combos']} programs at random "
                   f"(the context keeps 64), rendered once at {r['size']}² through the one GL context and dropped; "
                   f"Mesa's shader disk cache {'on' if r['shader_disk_cache'] else 'off'}; {r['seconds']:.0f} s. "
                   "VmRSS after gc.collect(), MiB:")
        out.append("")
        out.append("| scenes | " + " | ".join(str(k) for k, _ in r["samples"]) + " |")
        out.append("|---|" + "---|" * len(r["samples"]))
        out.append("| RSS MiB | " + " | ".join(f"{v / 2**20:.1f}" for _, v in r["samples"]) + " |")
    text = "\n".join(out)
    print(text)
    (out_dir / "results.md").write_text(text + "\n")
    (out_dir / "results.json").write_text(json.dumps({"info": info, "rows": rows, "targets": tg, "scaling": scal,
                                                      "scenes_rss": scenes_rss, "log": lines_log}, indent=1, default=float))
    try:
        plot(rows, [m for m in sphere_labels if m in meshes], sizes, shadings, out_dir / "scaling.png")
        print(f"\nwrote {out_dir}/results.md, results.json, scaling.png")
    except ImportError:
        print(f"\nwrote {out_dir}/results.md, results.json (no matplotlib: no plot)")


if __name__ == "__main__":
    main()
