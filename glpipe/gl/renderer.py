"""The GL path: the scene drawn by the GLSL shaders in ``shaders/`` into an offscreen
framebuffer, colour and depth read back into NumPy.

Same signature and output as ``reference.render``: ``render(scene, width, height) -> Frame``.
"""
from __future__ import annotations

import time
import weakref

import moderngl
import numpy as np

from glpipe.errors import BackendError, OutOfMemoryError, ShaderError
from glpipe.frame import Frame
from glpipe.scene.geometry import vertex_input, vertex_tangents
from glpipe.scene.prepare import Prepared, prepare, texture_slots
from glpipe.scene.model import MAX_LIGHTS, Scene
from glpipe.gl.shaders import format_compile_error, load_shader
from glpipe.gl.context import GLContext, get_context
from glpipe.gl.programs import (PROGRAMS, QUALIFIER, light_defines, program_defines, texture_defines,
                                uniform_values)

# the program definitions (files, defines, uniform values) are shared with the reference's CPU
# model of the shaders: glpipe.gl.programs
_QUALIFIER, _PROGRAMS = QUALIFIER, PROGRAMS


def _program(gl: GLContext, shading: str, interpolation: str, shader_dir,
             slots=(), lights=None) -> moderngl.Program:
    base = _PROGRAMS[shading]
    defines = program_defines(shading, interpolation, slots,
                              None if lights is None else light_defines(lights))
    vs = load_shader(f"{base}.vert", shader_dir, defines)
    fs = load_shader(f"{base}.frag", shader_dir, defines)

    def build():
        try:
            return gl.ctx.program(vertex_shader=vs.text, fragment_shader=fs.text)
        except moderngl.Error as e:
            msg = str(e)
            stage, src = ("fragment", fs) if "fragment" in msg.lower() else ("vertex", vs)
            if "link" in msg.lower() and "compile" not in msg.lower():
                stage = "program (link)"
            raise ShaderError(format_compile_error(stage, src, msg)) from None
    return gl.program((vs, fs), build)


def _mesh_vbo(gl: GLContext, mesh):
    """Positions and normals of the mesh's distinct vertices (V' rows of 6 float32)."""
    def build(m):
        v = vertex_input(m)
        return gl.ctx.buffer(np.ascontiguousarray(np.hstack([v.positions, v.normals]), dtype=np.float32))
    return gl.mesh_buffer(mesh, build)


def _index_buffer(gl: GLContext, mesh):
    """The faces as uint32 indices into the distinct vertices (3F)."""
    def build(m):
        return gl.ctx.buffer(vertex_input(m).corner_vertex.astype(np.uint32))
    return gl.mesh_buffer(("index", mesh), build, key_object=mesh)


def _texture_vbo(gl: GLContext, mesh):
    """Texture coordinates and s/t tangents of the distinct vertices (V' rows of 8 float32)."""
    def build(m):
        ts, tt = vertex_tangents(m)
        return gl.ctx.buffer(np.ascontiguousarray(np.hstack([vertex_input(m).texcoords, ts, tt]),
                                                  dtype=np.float32))
    return gl.mesh_buffer(("tex", mesh), build, key_object=mesh)


_FILTERS = {"nearest": moderngl.NEAREST, "linear": moderngl.LINEAR}


def _gl_texture(gl: GLContext, tex) -> moderngl.Texture:
    """The float32 RGBA texture of an image texture, cached on the context."""
    def build(t):
        h, w = t.image.shape[:2]
        if w > gl.max_texture_size or h > gl.max_texture_size:
            raise BackendError(f"texture {t.source!r} is {w}x{h}, larger than the driver's maximum "
                               f"texture size {gl.max_texture_size}; scale the image down")
        obj = gl.ctx.texture((w, h), 4, np.ascontiguousarray(t.image, np.float32).tobytes(), dtype="f4")
        return obj
    gtex = gl.mesh_buffer(("image", tex), build, key_object=tex)
    gtex.filter = (_FILTERS[tex.filter], _FILTERS[tex.filter])
    # mirror is folded into [0, 1] by the shader, then looked up clamped
    gtex.repeat_x = gtex.repeat_y = tex.wrap == "repeat"
    return gtex


def _framebuffer(gl: GLContext, width: int, height: int) -> moderngl.Framebuffer:
    fbo = gl.framebuffers.get((width, height))
    if fbo is None:
        if width > gl.max_size or height > gl.max_size:
            raise BackendError(f"image size {width}x{height} exceeds the driver's maximum "
                               f"framebuffer size {gl.max_size}x{gl.max_size} ({gl.renderer}); "
                               "render a smaller image")
        # a framebuffer left bound and then deleted by other moderngl code would make
        # moderngl's re-bind after creation fail: start from the default binding
        gl.ctx.detect_framebuffer(0).use()
        color = depth = None
        try:
            color = gl.ctx.renderbuffer((width, height), components=4)
            depth = gl.ctx.depth_renderbuffer((width, height))
            fbo = gl.ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        except moderngl.Error as e:
            # Mesa could not allocate the storage (a memory limit: ulimit -v, a container),
            # so the attachments are incomplete; reading the error clears it for the next render
            gl_error = gl.ctx.error
            for buf in (color, depth):
                if buf is not None:
                    buf.release()
            gl.ctx.detect_framebuffer(0).use()
            why = f"{e}" + ("" if gl_error == "GL_NO_ERROR" else f", {gl_error}")
            # within the maximum size, an incomplete renderbuffer attachment is storage Mesa
            # failed to allocate
            memory = gl_error == "GL_OUT_OF_MEMORY" or "INCOMPLETE_ATTACHMENT" in why
            cls = OutOfMemoryError if memory else BackendError
            raise cls(f"the driver could not allocate a {width}x{height} framebuffer ({why})"
                      + ("; out of memory: render at a smaller size or give the process more memory"
                         if memory else "")) from None
        # Bind the new one before freeing the old: moderngl re-binds the previously bound
        # framebuffer after creating one, which must not be a deleted name.
        fbo.use()
        # One framebuffer at a time bounds memory over renders of many sizes.
        for old in gl.framebuffers.values():
            for a in old.color_attachments:
                a.release()
            old.depth_attachment.release()
            old.release()
        gl.framebuffers.clear()
        gl.framebuffers[(width, height)] = fbo
    return fbo


def _bind_textures(gl: GLContext, slots) -> None:
    for s in slots:
        if s.kind == 0:
            _gl_texture(gl, s.texture).use(location=s.slot)


def _set(prog: moderngl.Program, name: str, value) -> None:
    """Set a uniform the program uses (the compiler drops unused ones, and trims arrays
    to the highest element used)."""
    u = prog.get(name, None)     # not ``name in prog``: moderngl would iterate its members
    if u is None:
        return
    n = getattr(u, "array_length", 1)
    if isinstance(value, np.ndarray):
        value = np.ascontiguousarray(value, dtype=np.float32)
        if value.size != n * u.dimension:           # an array the compiler trimmed
            value = value.reshape(-1, u.dimension)[:n]
        u.write(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, list):
        u.value = value[:n] if n > 1 else value[0]
    else:
        u.value = value


# The per-vertex buffers: (attribute, float32 count) in buffer order.
BASE_LAYOUT = (("a_position", 3), ("a_normal", 3))
TEXTURE_LAYOUT = (("a_texcoord", 2), ("a_tangent_s", 3), ("a_tangent_t", 3))


def buffer_format(prog, layout):
    """A moderngl (format, *names) binding only the attributes ``prog`` uses (the compiler
    drops unused ones, and binding a missing name is an error); None if it uses none."""
    parts, names = [], []
    for name, size in layout:
        if prog.get(name, None) is not None:
            parts.append(f"{size}f")
            names.append(name)
        else:
            parts.append(f"{4 * size}x")
    return (" ".join(parts), *names) if names else None


def _vertex_buffers(gl: GLContext, prog, mesh, textured: bool):
    out = [(_mesh_vbo(gl, mesh), *buffer_format(prog, BASE_LAYOUT))]
    if textured:
        extra = buffer_format(prog, TEXTURE_LAYOUT)
        if extra:
            out.append((_texture_vbo(gl, mesh), *extra))
    return out


def _upload_uniforms(gl: GLContext, prog, prep: Prepared, draw, slots) -> None:
    """The draw's matrices, lights, material and texture parameters; skipped when this
    program's uniforms already hold exactly this draw's (an unchanged scene drawn again)."""
    last = gl.uniforms_from.get(id(prog))
    if last is not None and last[0]() is prep and last[1]() is draw:
        return
    for name, value in uniform_values(prep, draw, slots).items():
        _set(prog, name, value)
    # weak references: a strong one would keep the last scene drawn with each program
    # alive, with its meshes and textures (and their GPU objects)
    gl.uniforms_from[id(prog)] = (weakref.ref(prep), weakref.ref(draw))


def _vertex_array(gl: GLContext, prog, obj, slots) -> moderngl.VertexArray:
    """The program bound to the object's mesh buffers, cached while the mesh lives."""
    if prog.get("a_position", None) is None:
        raise ShaderError(f"the {obj.shading} program must declare `in vec3 a_position`; "
                          "check your shader copy")
    textured = bool(slots)

    def build(mesh):
        return gl.ctx.vertex_array(prog, _vertex_buffers(gl, prog, mesh, textured),
                                   index_buffer=_index_buffer(gl, mesh), index_element_size=4)
    return gl.mesh_buffer((("vao", id(prog), textured), obj.mesh), build, key_object=obj.mesh)


def render(scene: Scene, width: int | None = None, height: int | None = None,
           backend: str | None = None, shaders=None, depth_only: bool = False,
           context: GLContext | None = None) -> Frame:
    """Draw ``scene`` with OpenGL. Returns a ``Frame`` (colour row 0 = top, window depth).

    Thread-safe: renders share the process's context for ``backend``, one at a time
    (``context`` draws on one of your own from ``glpipe.gl.context.create_context``)."""
    t0 = time.perf_counter()
    gl = context if context is not None else get_context(backend)
    prep = prepare(scene, width, height, depth_only)
    with gl.bound():
        return _draw(gl, scene, prep, shaders, depth_only, t0)


def _draw(gl: GLContext, scene: Scene, prep: Prepared, shaders, depth_only: bool, t0: float) -> Frame:
    ctx = gl.ctx
    stale = ctx.error          # reading it clears a GL error someone else left behind
    if stale != "GL_NO_ERROR":
        raise BackendError(f"a GL error ({stale}) was pending before glpipe started rendering; "
                           "check the moderngl calls made on this context before render()")
    fbo = _framebuffer(gl, prep.width, prep.height)
    fbo.color_mask = (True,) * 4     # glClear obeys the colour mask
    fbo.use()
    ctx.viewport = (0, 0, prep.width, prep.height)
    ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION
    ctx.front_face = "ccw"
    ctx.depth_mask = True
    bg = prep.background
    ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 0.0, depth=1.0)
    ctx.enable(moderngl.DEPTH_TEST)
    if depth_only:
        fbo.color_mask = (False,) * 4
        fbo.use()                    # moderngl applies a framebuffer's mask when it is bound
    t1 = time.perf_counter()
    for draw in prep.draws:
        obj = draw.obj
        if obj.mesh.n_faces == 0:
            continue
        slots = texture_slots(obj)
        prog = _program(gl, obj.shading, obj.interpolation, shaders, slots, prep.lights)
        _upload_uniforms(gl, prog, prep, draw, slots)
        if obj.cull == "none":
            ctx.disable(moderngl.CULL_FACE)
        else:
            ctx.enable(moderngl.CULL_FACE)
            ctx.cull_face = obj.cull
        ctx.depth_func = "<" if obj.depth_func == "less" else "<="
        _bind_textures(gl, slots)
        _vertex_array(gl, prog, obj, slots).render(moderngl.TRIANGLES)
    t2 = time.perf_counter()
    color = np.empty((prep.height, prep.width, 4), np.uint8)
    depth = np.empty((prep.height, prep.width), np.float32)
    fbo.read_into(color, components=4, alignment=1)
    fbo.read_into(depth, components=1, attachment=-1, alignment=1, dtype="f4")
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise BackendError(f"OpenGL reported {err} while rendering {scene.name!r}")
    t3 = time.perf_counter()
    return Frame(color[::-1], depth[::-1], gl.backend, gl.renderer, scene.camera.near,
                 scene.camera.far, {"setup": t1 - t0, "draw": t2 - t1, "readback": t3 - t2})
