"""The GL path: the scene drawn by the GLSL shaders in ``shaders/`` into an offscreen
framebuffer, colour and depth read back into NumPy.

Same signature and output as ``reference.render``: ``render(scene, width, height) -> Frame``.
"""
from __future__ import annotations

import ctypes
import dataclasses
import os
import re
import sys
import threading
import time
import weakref

import moderngl
import numpy as np

from . import calibrate
from glpipe.errors import BackendError, OutOfMemoryError, ShaderError, UsageError
from glpipe.frame import Frame
from glpipe.scene.geometry import vertex_input, vertex_tangents
from glpipe.scene.prepare import Prepared, prepare, texture_slots
from glpipe.scene import blending
from glpipe.scene.model import MAX_LIGHTS, Scene
from glpipe.request import RenderRequest, draw_with_centres
from glpipe.gl.shaders import WATCH, files_stamp, format_compile_error, load_shader, source_files
from glpipe.gl.context import GLContext, get_context
from glpipe.gl.programs import (PROGRAMS, QUALIFIER, alpha_defines, light_defines, program_defines, texture_defines,
                                uniform_values)

# the program definitions (files, defines, uniform values) are shared with the reference's CPU
# model of the shaders: glpipe.gl.programs
_QUALIFIER, _PROGRAMS = QUALIFIER, PROGRAMS


# the shaders' function that makes the normal pass unit length, bit for bit as
# glpipe.frame.unit_normals does on the reference
NORMAL_PASS_FUNCTION = "pass_unit_normal"
_COMMENT = re.compile(r"//[^\n]*|/\*.*?\*/", re.S)


def _program(gl: GLContext, shading: str, interpolation: str, shader_dir,
             slots=(), lights=None, passes=(), colored: bool = False,
             two_sided: bool = True) -> moderngl.Program:
    return gl.program(*_program_sources(gl, shading, interpolation, shader_dir, slots, lights, passes, colored,
                                        two_sided))


def _program_sources(gl: GLContext, shading: str, interpolation: str, shader_dir,
                     slots=(), lights=None, passes=(), colored: bool = False,
                     two_sided: bool = True, alpha_defs: dict | None = None):
    """The program's cache key (its resolved vertex and fragment ShaderSources) and a function
    that compiles it."""
    base = _PROGRAMS[shading]
    defines = program_defines(shading, interpolation, slots,
                              None if lights is None else light_defines(lights), passes=passes, colored=colored,
                              two_sided=two_sided, alpha_defs=alpha_defs)
    vs = load_shader(f"{base}.vert", shader_dir, defines)
    fs = load_shader(f"{base}.frag", shader_dir, defines)
    if (passes is True or "normal" in passes) and \
            f"{NORMAL_PASS_FUNCTION}(" not in _COMMENT.sub("", fs.text):
        # a copy from before the shaders made the normal unit length: its pass would come
        # back unnormalised, and unlike the reference's
        raise ShaderError(f"{fs.files[0]}: the normal pass (PASS_NORMAL) must be written unit length by "
                          f"{NORMAL_PASS_FUNCTION}(), as the shipped {base}.frag does, and this shader "
                          f"has no {NORMAL_PASS_FUNCTION}: copy the function and its f_normal_x/y/z lines "
                          "from the shipped shaders (glpipe shaders export DIR), or render without the "
                          "normal pass")

    def build():
        try:
            return gl.ctx.program(vertex_shader=vs.text, fragment_shader=fs.text)
        except moderngl.Error as e:
            msg = str(e)
            stage, src = ("fragment", fs) if "fragment" in msg.lower() else ("vertex", vs)
            if "link" in msg.lower() and "compile" not in msg.lower():
                stage = "program (link)"
            raise ShaderError(format_compile_error(stage, src, msg)) from None
    return (vs, fs), build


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


def _color_vbo(gl: GLContext, mesh):
    """Per-vertex colours of the distinct vertices (V' rows of 3 float32)."""
    def build(m):
        return gl.ctx.buffer(np.ascontiguousarray(vertex_input(m).colors, dtype=np.float32))
    return gl.mesh_buffer(("color", mesh), build, key_object=mesh)


def _alpha_vbo(gl: GLContext, mesh):
    """The alpha of RGBA vertex colours of the distinct vertices (V' float32)."""
    def build(m):
        return gl.ctx.buffer(np.ascontiguousarray(vertex_input(m).alphas, dtype=np.float32))
    return gl.mesh_buffer(("alpha", mesh), build, key_object=mesh)


_FILTERS = {"nearest": moderngl.NEAREST, "linear": moderngl.LINEAR,
            "nearest_mipmap_nearest": moderngl.NEAREST_MIPMAP_NEAREST,
            "linear_mipmap_nearest": moderngl.LINEAR_MIPMAP_NEAREST,
            "nearest_mipmap_linear": moderngl.NEAREST_MIPMAP_LINEAR,
            "linear_mipmap_linear": moderngl.LINEAR_MIPMAP_LINEAR}


def _gl_texture(gl: GLContext, tex) -> moderngl.Texture:
    """The float32 RGBA texture of an image texture, cached on the context."""
    def build(t):
        h, w = t.image.shape[:2]
        if w > gl.max_texture_size or h > gl.max_texture_size:
            raise BackendError(f"texture {t.source!r} is {w}x{h}, larger than the driver's maximum "
                               f"texture size {gl.max_texture_size}; scale the image down")
        obj = gl.ctx.texture((w, h), 4, np.ascontiguousarray(t.image, np.float32).tobytes(), dtype="f4")
        if t.levels:
            upload_levels(obj, t.levels)
        return obj
    gtex = gl.mesh_buffer(("image", tex), build, key_object=tex)
    gtex.filter = (_FILTERS[tex.min_filter], _FILTERS[tex.mag_filter])
    # mirror is folded into [0, 1] by the shader, then looked up clamped
    gtex.repeat_x = gtex.repeat_y = tex.wrap == "repeat"
    return gtex


def upload_levels(obj: moderngl.Texture, levels) -> None:
    """glpipe's mip chain (glpipe.scene.mipmaps) into texture ``obj`` level by level.

    moderngl 5.13 allocates only level 0 and has no call that allocates the others but
    build_mipmaps (glGenerateMipmap): it is used for the storage only, and every level it
    wrote is overwritten here, so the driver samples glpipe's texels
    (tests/test_mipmaps.py reads each level back)."""
    obj.build_mipmaps(0, len(levels) - 1)
    for k, level in enumerate(levels):
        obj.write(np.ascontiguousarray(level, np.float32).tobytes(), level=k)


# The passes' fragment outputs (shaders/*.frag under PASSES), one attachment each, in location
# order: (pass, output location, components, dtype, clear value). The normal is three R32F
# outputs, x, y and z: llvmpipe clears a tile of a 1-, 2-, 4- or 8-byte format a row at a time
# but any other pixel by pixel (Mesa's util_fill_rect), which cost 1.0-1.3 ms a frame at 640x480
# for an RGBA32F normal, and the frame's (H, W, 3) normal is a view of the three planes read
# back. A render attaches only the passes it draws (drawn_passes) and routes each location to its
# attachment with glDrawBuffers, GL_NONE for the locations not drawn: a shader copy that writes
# every output (written before each pass had its PASS_<NAME> define) then loses the writes not
# asked for, as GL discards an output with no draw buffer, and an attachment not asked is
# neither cleared, written nor read (llvmpipe clears, stores and reads back every byte of every
# attachment). moderngl clears with glClear, whose result on an integer buffer is undefined, and
# re-applies its own draw buffers on every clear and use(): so a passes framebuffer is cleared
# with glClearBuffer{i,f}v (_clear_passes). texcoord is RG: (s, t).
PASS_ATTACHMENTS = (("object_id", 1, 1, "i4", -1), ("face_id", 2, 1, "i4", -1), ("normal", 3, 1, "f4", 0.0),
                    ("texcoord", 4, 2, "f4", 0.0), ("normal", 5, 1, "f4", 0.0), ("normal", 6, 1, "f4", 0.0))
_PASS_ORDER = {name: i for i, name in enumerate(("object_id", "face_id", "normal", "texcoord"))}


# glpipe.scene.blending's factor names
_GL_FACTORS = {"zero": moderngl.ZERO, "one": moderngl.ONE, "src_alpha": moderngl.SRC_ALPHA,
               "one_minus_src_alpha": moderngl.ONE_MINUS_SRC_ALPHA, "dst_color": moderngl.DST_COLOR}


def drawn_passes(passes) -> tuple:
    """The passes a render with ``passes`` asked draws, in a fixed order (the cache key of
    their framebuffer)."""
    want = set(passes)
    return tuple(name for name in _PASS_ORDER if name in want)


def pass_attachments(drawn) -> tuple:
    """The entries of PASS_ATTACHMENTS a render drawing ``drawn`` attaches, in location order:
    colour attachment k + 1 is the k-th."""
    return tuple(a for a in PASS_ATTACHMENTS if a[0] in drawn)


_GL_NONE, _GL_COLOR_ATTACHMENT0 = 0, 0x8CE0


def pass_draw_buffers(drawn) -> tuple:
    """glDrawBuffers' list for a render drawing the passes ``drawn`` (drawn_passes): draw
    buffer i takes fragment output location i; the colour at 0, each drawn output routed to its
    attachment, GL_NONE for a location not drawn (up to the last one drawn)."""
    attached = {a[1]: k for k, a in enumerate(pass_attachments(drawn), start=1)}
    return (_GL_COLOR_ATTACHMENT0,) + tuple(
        _GL_COLOR_ATTACHMENT0 + attached[loc] if loc in attached else _GL_NONE
        for loc in range(1, max(attached) + 1))


def _framebuffer(gl: GLContext, width: int, height: int, samples: int = 1, passes: tuple = (),
                 keep=()) -> moderngl.Framebuffer:
    """The framebuffer for renders at width x height (with ``samples`` > 1: multisample
    textures, which the resolve blits from and ``render_samples`` reads sample by sample;
    with ``passes`` (drawn_passes' names): their pass_attachments too, single-sample only).
    keep: keys of cached framebuffers that must outlive this one's creation."""
    key = (width, height) if samples == 1 else (width, height, samples)
    if passes:
        key = key + ("passes", passes)
    fbo = gl.framebuffers.get(key)
    if fbo is None:
        if width > gl.max_size or height > gl.max_size:
            raise BackendError(f"image size {width}x{height} exceeds the driver's maximum "
                               f"framebuffer size {gl.max_size}x{gl.max_size} ({gl.renderer}); "
                               "render a smaller image")
        # a framebuffer left bound and then deleted by other moderngl code would make
        # moderngl's re-bind after creation fail: start from the default binding
        gl.ctx.detect_framebuffer(0).use()
        color = depth = None
        extra = []
        try:
            if samples == 1:
                color = gl.ctx.renderbuffer((width, height), components=4)
                depth = gl.ctx.depth_renderbuffer((width, height))
            else:
                color = gl.ctx.texture((width, height), 4, samples=samples)
                depth = gl.ctx.depth_texture((width, height), samples=samples)
            for _, _, comps, dtype, _ in pass_attachments(passes):
                extra.append(gl.ctx.texture((width, height), comps, dtype=dtype))
                extra[-1].filter = (moderngl.NEAREST, moderngl.NEAREST)
            fbo = gl.ctx.framebuffer(color_attachments=[color, *extra], depth_attachment=depth)
        except moderngl.Error as e:
            # Mesa could not allocate the storage (a memory limit: ulimit -v, a container),
            # so the attachments are incomplete; reading the error clears it for the next render
            gl_error = gl.ctx.error
            for buf in (color, depth, *extra):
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
        # One size at a time bounds memory over renders of many sizes; at that size the plain,
        # the multisample ones and one passes framebuffer stay, so renders that alternate plain
        # and passes (a colour, then a mask of the same view) allocate nothing each time (a new
        # one is fresh memory the driver faults in as it clears it).
        for old_key in [k for k in gl.framebuffers if k not in keep
                        and (k[:2] != (width, height) or ("passes" in k and passes))]:
            old = gl.framebuffers.pop(old_key)
            for a in old.color_attachments:
                a.release()
            old.depth_attachment.release()
            old.release()
        gl.framebuffers[key] = fbo
    return fbo


_GL_COLOR, _GL_DEPTH = 0x1800, 0x1801
# glClearBuffer*v's values per pass (4 components each, the spec reads all four)
_PASS_CLEAR_VALUES = {name: ((ctypes.c_int32 if dtype == "i4" else ctypes.c_float) * 4)(*(value,) * 4)
                      for name, _, _, dtype, value in PASS_ATTACHMENTS}
_DEPTH_CLEAR = (ctypes.c_float * 1)(1.0)


def _use_passes(gl: GLContext, fbo: moderngl.Framebuffer, draw_buffers) -> None:
    """Bind the passes framebuffer with its locations routed by ``draw_buffers``
    (pass_draw_buffers): moderngl's use() sets one draw buffer per attachment, in order."""
    fbo.use()
    bufs = (ctypes.c_uint * len(draw_buffers))(*draw_buffers)
    gl.gl_function("glDrawBuffers", None, ctypes.c_int, ctypes.c_void_p)(len(draw_buffers), ctypes.addressof(bufs))


def _clear_passes(gl: GLContext, drawn, background) -> None:
    """Clear the bound passes framebuffer (drawing the passes ``drawn``, routed as
    pass_draw_buffers says, _use_passes): the colour to ``background`` with alpha 0, the depth to
    1 and each pass to its clear value, with glClearBuffer{f,i}v, which obey the colour and depth
    masks and the scissor as glClear does (all on; off). Not with moderngl's clear: it re-routes
    every attachment and glClear's result on an integer buffer is undefined (clearing them all
    twice cost a full frame's write per pass). Uploading a full-frame array built each frame for
    every attachment cost 0.55 s of 0.72 s for 30 frames at 640x480; uploading a kept one cost
    more than the clear in a frame, as the upload waits for the queued clears on the calling
    thread."""
    clear_i = gl.gl_function("glClearBufferiv", None, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p)
    clear_f = gl.gl_function("glClearBufferfv", None, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p)
    colour = (ctypes.c_float * 4)(float(background[0]), float(background[1]), float(background[2]), 0.0)
    clear_f(_GL_COLOR, 0, ctypes.addressof(colour))
    clear_f(_GL_DEPTH, 0, ctypes.addressof(_DEPTH_CLEAR))
    for name, location, _, dtype, _ in pass_attachments(drawn):
        # the draw buffer of the output's location is the one routed to its attachment
        (clear_i if dtype == "i4" else clear_f)(_GL_COLOR, location, ctypes.addressof(_PASS_CLEAR_VALUES[name]))


def _read_passes(fbo: moderngl.Framebuffer, width: int, height: int, drawn) -> dict:
    """The passes ``drawn`` (pass_attachments' order), row 0 = top, as Frame fields (normal (H,
    W, 3), texcoord (H, W, 2)): each attachment read with its own format and type (Mesa's
    glReadPixels then copies rows; any other pair converts pixel by pixel) into an array of its
    layout, returned as a row-flipped view, as the colour is. The normal (unit length already:
    the shaders' pass_unit_normal) is read plane by plane into one (3, H, W) array and returned
    as its (H, W, 3) view: no copy."""
    out = {}
    planes = np.empty((3, height, width), np.float32) if "normal" in drawn else None
    axis = 0                    # x, y, z: the normal's attachments come in that order
    for k, (name, _, comps, dtype, _) in enumerate(pass_attachments(drawn), start=1):
        if name == "normal":
            fbo.read_into(planes[axis], components=1, attachment=k, alignment=1, dtype=dtype)
            axis += 1
            continue
        shape = (height, width) if comps == 1 else (height, width, comps)
        arr = np.empty(shape, np.int32 if dtype == "i4" else np.float32)
        fbo.read_into(arr, components=comps, attachment=k, alignment=1, dtype=dtype)
        out[name] = arr[::-1]
    if planes is not None:
        out["normal"] = planes.transpose(1, 2, 0)[::-1]
    return out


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
        value = np.ascontiguousarray(value).tobytes()
    elif isinstance(value, list):
        value = value[:n] if n > 1 else value[0]
    # What this program's uniforms hold (moderngl's per-object ``extra``): a camera change
    # (render_views) then writes only the view-dependent uniforms, not the lights' colours,
    # the material and the texture parameters again.
    held = prog.extra if isinstance(prog.extra, dict) else None
    if held is None:
        held = prog.extra = {}
    if name in held and type(held[name]) is type(value) and held[name] == value:
        return
    _write_uniform(u, name, value)
    held[name] = value


def _write_uniform(u, name: str, value) -> None:
    """The one place a uniform is written (tests count the writes)."""
    if isinstance(value, bytes):
        u.write(value)
    else:
        u.value = value


# The per-vertex buffers: (attribute, float32 count) in buffer order.
BASE_LAYOUT = (("a_position", 3), ("a_normal", 3))
TEXTURE_LAYOUT = (("a_texcoord", 2), ("a_tangent_s", 3), ("a_tangent_t", 3))
COLOR_LAYOUT = (("a_color", 3),)
ALPHA_LAYOUT = (("a_alpha", 1),)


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
    if mesh.colors is not None:
        extra = buffer_format(prog, COLOR_LAYOUT)
        if extra:
            out.append((_color_vbo(gl, mesh), *extra))
        extra = buffer_format(prog, ALPHA_LAYOUT) if mesh.colors.shape[1] == 4 else None
        if extra:
            out.append((_alpha_vbo(gl, mesh), *extra))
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


def _vertex_array(gl: GLContext, prog, obj, slots, passes=()) -> moderngl.VertexArray:
    """The program bound to the object's mesh buffers, cached while the mesh lives."""
    if prog.get("a_position", None) is None:
        raise ShaderError(f"the {obj.shading} program must declare `in vec3 a_position`; "
                          "check your shader copy")
    textured = bool(slots) or "texcoord" in passes     # the texcoord pass reads a_texcoord

    def build(mesh):
        return gl.ctx.vertex_array(prog, _vertex_buffers(gl, prog, mesh, textured),
                                   index_buffer=_index_buffer(gl, mesh), index_element_size=4)
    return gl.mesh_buffer((("vao", id(prog), textured), obj.mesh), build, key_object=obj.mesh)


@dataclasses.dataclass
class _Plan:
    """What the draws of one Prepared use, looked up once: per drawn object (its index, the
    DrawCall, texture slots, program key and builder, program, vertex array)."""
    prep: weakref.ref
    where: tuple          # the shader directory, $GLPIPE_SHADERS, the working directory, passes
    files: list           # the distinct shader files the programs were read from
    stamp: tuple          # their files_stamp when they were loaded
    dropped: int          # gl.programs_dropped then: unchanged, every program in items is live
    items: list
    short: list           # (object_id, draw, slots, program, vertex array) per item


@dataclasses.dataclass(eq=False)
class _Shape:
    """A draw plan without its draws: what serves every Prepared of the same objects and light
    kinds (another camera), while the objects live (weak references) and the files are unchanged."""
    objects: list         # weak references to the drawn objects, in scene order
    files: list
    stamp: tuple
    dropped: int          # gl.programs_dropped then
    items: list           # (object_id, slots, program key, builder, program, vertex array)


MAX_SHAPES = 64


def _keep_shape(gl: GLContext, key, objects, files, stamp, full) -> None:
    def forget(ref, key=key, shapes=gl.plan_shapes):
        hit = shapes.get(key)
        if hit is not None and any(r is ref for r in hit.objects):
            shapes.pop(key, None)
    gl.plan_shapes.pop(key, None)
    gl.plan_shapes[key] = _Shape([weakref.ref(o, forget) for o in objects], files, stamp, gl.programs_dropped,
                                 [(o, sl, k, b, p, v) for o, _, sl, k, b, p, v in full])
    while len(gl.plan_shapes) > MAX_SHAPES:
        gl.plan_shapes.pop(next(iter(gl.plan_shapes)))


def _draw_plan(gl: GLContext, prep: Prepared, shaders, passes=()) -> list:
    """Per drawn object of ``prep``: (object_id, draw, slots, program, vertex array). Kept per
    Prepared (which a scene keeps per size), so an unchanged scene drawn again does not derive
    its texture slots and defines, resolve its shaders or look up its vertex arrays: it stats
    the shader files (an edited file is compiled on the next render, as ``load_shader``
    promises) and, if any program was released since (``GLContext.programs_dropped``), that
    each is still the one cached. The caller holds ``gl.lock``."""
    named = None if shaders is None else os.fspath(shaders)
    env = os.environ.get("GLPIPE_SHADERS")
    # the working directory matters to a relative shader directory only (a lookup after a
    # frame costs microseconds here, as each environment variable read does)
    d = named or env                     # as shader_dir picks it
    where = (named, env, os.getcwd() if d and not os.path.isabs(d) else None, passes)
    plan = gl.draw_plans.get(id(prep))
    if plan is not None and plan.prep() is prep and plan.where == where \
            and files_stamp(plan.files) == plan.stamp:
        if plan.dropped == gl.programs_dropped:
            for it in plan.items:
                gl.programs.move_to_end(it[3])       # still the most recently used (LRU)
            return plan.short
        items = []
        for object_id, draw, slots, key, build, prog, vao in plan.items:
            if gl.program(key, build) is not prog:   # evicted (MAX_PROGRAMS) and compiled again
                break
            items.append((object_id, draw, slots, prog, vao))
        else:
            plan.dropped = gl.programs_dropped
            return items
    # The same objects and light kinds under another camera (render_views, render(camera=...)):
    # the programs, texture slots and vertex arrays of the last such plan, with this one's draws
    objects = tuple(d.obj for d in prep.draws)
    shape_key = (where, tuple(map(id, objects)), tuple(sorted(light_defines(prep.lights).items())))
    shape = gl.plan_shapes.get(shape_key)
    full = None
    if shape is not None and shape.dropped == gl.programs_dropped and files_stamp(shape.files) == shape.stamp \
            and all(r() is o for r, o in zip(shape.objects, objects)):
        files, stamp = shape.files, shape.stamp
        full = []
        for object_id, slots, key, build, prog, vao in shape.items:
            gl.programs.move_to_end(key)                 # still the most recently used (LRU)
            full.append((object_id, prep.draws[object_id], slots, key, build, prog, vao))
    if full is None:
        while True:
            items = []
            for object_id, draw in enumerate(prep.draws):
                obj = draw.obj
                if obj.mesh.n_faces == 0:
                    continue
                slots = texture_slots(obj)
                key, build = _program_sources(gl, obj.shading, obj.interpolation, shaders, slots, prep.lights,
                                              passes, obj.mesh.colors is not None, obj.two_sided,
                                              alpha_defines(obj))
                items.append((object_id, draw, slots, key, build))
            # stamped before the programs are looked up again: an edit after this stamp is seen by
            # the next render, one before it by load_shader now (then the keys differ: once more)
            files = source_files([s for it in items for s in it[3]])
            stamp = files_stamp(files)
            again = [_program_sources(gl, d.obj.shading, d.obj.interpolation, shaders, sl, prep.lights, passes,
                                      d.obj.mesh.colors is not None, d.obj.two_sided,
                                      alpha_defines(d.obj))[0] for _, d, sl, _, _ in items]
            if again == [it[3] for it in items]:
                break
        full = []
        for object_id, draw, slots, key, build in items:
            prog = gl.program(key, build)
            vao = _vertex_array(gl, prog, draw.obj, slots, passes)
            full.append((object_id, draw, slots, key, build, prog, vao))
        _keep_shape(gl, shape_key, objects, files, stamp, full)
    # a weak reference, dropped with the Prepared: a strong one would keep the scene's
    # meshes alive in the context after the scene is gone
    key = id(prep)

    def forget(ref, key=key, plans=gl.draw_plans):
        hit = plans.get(key)
        if hit is not None and hit.prep is ref:
            plans.pop(key, None)
    short = [(o, d, sl, p, v) for o, d, sl, _, _, p, v in full]
    gl.draw_plans[key] = _Plan(weakref.ref(prep, forget), where, files, stamp, gl.programs_dropped, full, short)
    return short


def render(scene: Scene, width: int | None = None, height: int | None = None,
           backend: str | None = None, shaders=None, depth_only: bool = False,
           context: GLContext | None = None, passes=(), samples: int | None = None,
           device: int | None = None, msaa_depth: str = "center") -> Frame:
    """Draw ``scene`` with OpenGL. Returns a ``Frame`` (colour row 0 = top, window depth).
    The options are ``glpipe.request.RenderRequest``'s (``render_request`` draws one);
    ``passes``: names from ``glpipe.frame.PASSES``, drawn in the same draws as the colour.

    samples: multisample anti-aliasing, 1, 2 or 4 (None: the scene's): drawn into a
    multisample framebuffer, the colour resolved by a blit, the depth as ``msaa_depth`` says.
    Thread-safe: renders share the process's context for ``backend``, one at a time
    (``context`` draws on one of your own from ``glpipe.gl.context.create_context``).
    ``device``: the EGL device to render on (see ``glpipe.gl.context.egl_devices``)."""
    return render_request(RenderRequest(scene, width, height, backend=backend or "gl", shaders=shaders,
                                        depth_only=depth_only, passes=passes, samples=samples, device=device,
                                        msaa_depth=msaa_depth), context)


def render_request(request: RenderRequest, context: GLContext | None = None) -> Frame:
    """Draw ``request`` (a checked ``glpipe.request.RenderRequest``) with OpenGL, on
    ``context`` (one of your own) or the process's context for its backend and device."""
    t0 = time.perf_counter()
    if request.samples > 1 and (request.passes or request.msaa_depth == "center"):
        return draw_with_centres(request, lambda r: render_request(r, context))
    scene = request.scene
    backend = None if request.backend == "gl" else request.backend
    if backend == "reference":
        raise UsageError("glpipe.gl.renderer draws with OpenGL: a request for backend 'reference' goes to "
                         "glpipe.reference.render.render_request (glpipe.render picks it)")
    plain = not request.passes and not request.depth_only
    if plain:
        args = (request.width, request.height, backend, request.shaders, context, request.samples, request.device)
        again = _repeat[0]
        if again is not None and again.scene() is scene and again.args == args:
            frame = _render_again(again, scene, t0)
            if frame is not None:
                return frame
    remember = None
    # the replay (_draw_again) sets no blend state, depth mask or draw order: scenes with blended,
    # cut-out or depth-mask-off objects are drawn in full every time
    if plain and request.samples == 1 and not any(blending.per_fragment(o) for o in scene.objects):
        # kept from the second full render of a scene on: a loop over cameras or scenes, each
        # drawn once, does not pay for keeping what it never replays
        last = _last_full[0]
        if last is not None and last[0]() is scene and last[1] == args:
            remember = (args, _inputs(backend, request.shaders, context, request.device))
        else:
            _last_full[0] = (weakref.ref(scene), args)
    gl = context if context is not None else get_context(backend, device=request.device)
    calibrate.ensure(gl)
    prep = prepare(scene, request.width, request.height, request.depth_only)
    with gl.bound():
        return _draw(gl, request, prep, t0, remember)


# ---------------------------------------------------------------- the same render again
# Rendering an unchanged scene again (a loop of frames, a regression suite's goldens) looks
# nothing up: the last plain render (colour, single-sample, no passes) is kept here with what its
# draws used, and the next render of the same scene object with the same arguments replays it.
# What could make a lookup come out otherwise is checked each time, cheapest first: the
# arguments; the environment variables and working directory the context and shader files are
# chosen by (_inputs); the shader files' stamps (an edit is compiled on the next render, as
# load_shader promises); and GLContext.generation, bumped by every other render and every release
# of a cached object, so no program, vertex array, texture or framebuffer in it was dropped or
# replaced and each program's uniforms are still this scene's. The GL state is set in full each
# time: other moderngl code may change it between renders. Weak references only: a strong one
# would keep the last scene's meshes (and their GPU buffers) alive after the scene is gone.
@dataclasses.dataclass(eq=False)
class _Repeat:
    scene: weakref.ref
    args: tuple           # render's arguments (width, height, backend, shaders, context, samples, device)
    inputs: tuple         # _inputs(...) then
    gl: weakref.ref       # the GLContext
    generation: int       # gl.generation after the render
    files: list           # the shader files and their stamp (the draw plan's)
    stamp: tuple
    watched: bool         # the files are under glpipe.gl.shaders.WATCH (inotify): no stat while
    seen: int             # WATCH.seen is still this (no event since they were last stat'ed)
    prep: weakref.ref
    plan: weakref.ref
    fbo: moderngl.Framebuffer
    size: tuple           # (width, height)
    viewport: tuple       # (0, 0, width, height)
    pool: list            # gl.readback's pairs of arrays for this size (readback_arrays)
    clear: tuple          # the background, alpha 0
    draws: tuple          # per draw: (program, vertex array, enable_only flags, cull face or None,
    #                        depth func, ((texture, unit), ...), index into plan.short if its
    #                        program also draws another object (its uniforms then change per draw))
    shared: bool          # a program draws several objects: prep and plan must still be live
    frame_fields: dict    # Frame's fields but the arrays and timings


_repeat: list = [None]
_last_full: list = [None]       # (weakref to the scene, args) of the last full plain render
os.register_at_fork(after_in_child=lambda: (_repeat.__setitem__(0, None), _last_full.__setitem__(0, None)))


# os.environ's own mapping (bytes -> bytes on POSIX), which os.environ.get reads through three
# Python calls: a render checks three variables, and right after a frame (its caches cold) that
# was 11 us of a 0.5 ms frame here. Only compared with what the same lookup gave before.
_ENV = os.environ._data if os.name == "posix" and isinstance(getattr(os.environ, "_data", None), dict) else None


def _getenv(name: str):
    return _ENV.get(name.encode()) if _ENV is not None else os.environ.get(name)


def _inputs(backend, shaders, context, device) -> tuple:
    """What besides render's arguments chooses the context and the shader files: the names of
    the environment variables get_context and the shader loader read for these arguments, with
    their values (_getenv), and the working directory where the shader directory is a relative
    path (None where it is not)."""
    names = []
    if context is None and (backend is None or backend == "gl"):
        names.append("GLPIPE_BACKEND")
    if context is None and device is None:
        names.append("GLPIPE_EGL_DEVICE")
    if shaders is None:
        names.append("GLPIPE_SHADERS")
    where = shaders if shaders is not None else os.environ.get("GLPIPE_SHADERS")
    relative = bool(where) and not os.path.isabs(where)
    return (tuple(n.encode() if _ENV is not None else n for n in names),
            tuple(_getenv(n) for n in names), os.getcwd() if relative else None)


def _remember(gl: GLContext, scene: Scene, prep: Prepared, fbo, remember: tuple) -> None:
    plan = gl.draw_plans.get(id(prep))
    if plan is None:
        return
    progs = [it[3] for it in plan.short]
    draws = []
    for k, (_, draw, slots, prog, vao) in enumerate(plan.short):
        obj = draw.obj
        culled = obj.cull != "none"
        draws.append((prog, vao, moderngl.DEPTH_TEST | (moderngl.CULL_FACE if culled else 0),
                      obj.cull if culled else None, "<" if obj.depth_func == "less" else "<=",
                      tuple((_gl_texture(gl, s.texture), s.slot) for s in slots if s.kind == 0),
                      k if progs.count(prog) > 1 else None))
    bg = prep.background
    cam = scene.camera
    with WATCH.lock:
        # watched first, stat'ed after: an edit before the watch shows in the stamp, one after in an event
        watched = WATCH.watch(plan.files)
        WATCH.poll()
        watched = watched and files_stamp(plan.files) == plan.stamp
        seen = WATCH.seen
    _repeat[0] = _Repeat(weakref.ref(scene), remember[0], remember[1], weakref.ref(gl), gl.generation,
                         plan.files, plan.stamp, watched, seen, weakref.ref(prep), weakref.ref(plan), fbo,
                         (prep.width, prep.height), (0, 0, prep.width, prep.height),
                         gl.readback.get((prep.width, prep.height), []),
                         (float(bg[0]), float(bg[1]), float(bg[2]), 0.0),
                         tuple(draws), any(d[6] is not None for d in draws),
                         {f.name: None for f in dataclasses.fields(Frame)}
                         | {"backend": gl.backend, "renderer": gl.renderer, "near": cam.near, "far": cam.far,
                            "projection": cam.projection, "subpixel_bits": gl.subpixel_bits, "samples": 1})


def _render_again(again: _Repeat, scene: Scene, t0: float) -> Frame | None:
    """The render ``again`` describes, done again; None where anything it used may have
    changed (the caller then renders in full). One function, its checks inline: right after a
    frame every Python call costs several times what it does in a loop of its own."""
    env_names, env_values, cwd = again.inputs
    if tuple(map(_ENV.get if _ENV is not None else os.environ.get, env_names)) != env_values:
        return None
    if cwd is not None and os.getcwd() != cwd:
        return None
    if again.watched:
        # one poll of the inotify queue instead of a stat per file (6 for a program: 17 us of a
        # 0.5 ms frame right after the last one)
        watch = WATCH
        with watch.lock:
            watch.poll()
            if again.seen != watch.seen:
                # some watched file changed: watch these anew (one may be a new file at the same
                # path) and stat them, as without a watch
                again.watched = watch.watch(again.files)
                watch.poll()
                if files_stamp(again.files) != again.stamp:
                    return None
                again.seen = watch.seen
    elif files_stamp(again.files) != again.stamp:
        return None
    gl = again.gl()
    if gl is None or (again.shared and (again.prep() is None or again.plan() is None)):
        return None
    with gl.lock:
        if gl.generation != again.generation:
            return None
        if gl.bound_thread is threading.current_thread() and gl._native_current():
            # bound by make_current(): kept, as gl.bound() keeps it
            if gl._doomed:
                gl._release_doomed()
                if gl.generation != again.generation:
                    return None
            return _draw_again(gl, again, scene, t0)
        if gl.bound_thread is not None:
            return None                  # current in another thread: the full render says so
        with gl.bound():
            if gl.generation != again.generation:     # bound() released something
                return None
            return _draw_again(gl, again, scene, t0)


def _draw_again(gl: GLContext, again: _Repeat, scene: Scene, t0: float) -> Frame:
    """_draw's calls for a plain render, with what it looked up taken from ``again``."""
    ctx = gl.ctx
    stale = ctx.error
    if stale != "GL_NO_ERROR":
        raise BackendError(_STALE.format(stale))
    fbo = again.fbo
    fbo.use()
    ctx.viewport = again.viewport
    ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION
    ctx.front_face = "ccw"
    ctx.depth_mask = True
    ctx.clear(*again.clear, depth=1.0)
    t1 = time.perf_counter()
    for prog, vao, flags, cull, func, textures, shared in again.draws:
        if shared is not None:
            _, draw, slots, _, _ = again.plan().short[shared]
            _upload_uniforms(gl, prog, again.prep(), draw, slots)
        ctx.enable_only(flags)
        if cull is not None:
            ctx.cull_face = cull
        ctx.depth_func = func
        for tex, unit in textures:
            tex.use(location=unit)
        vao.render(moderngl.TRIANGLES)
    t2 = time.perf_counter()
    for pair in again.pool:          # readback_arrays, inline: the first pair nothing holds
        if sys.getrefcount(pair[0]) == _POOL_FREE and sys.getrefcount(pair[1]) == _POOL_FREE:
            color, depth = pair
            break
    else:
        color, depth = readback_arrays(gl, *again.size)
    # the Frame before the readback, which waits for the driver's threads: after that wait
    # every Python step costs several times more (its caches are cold)
    frame = _new(Frame)
    # Frame's fields set as its (frozen) __init__ sets them, without its object.__setattr__ per
    # field (tests/test_frame_overhead.py compares the two field by field)
    timings = {"setup": t1 - t0, "draw": t2 - t1}
    frame.__dict__.update(again.frame_fields, color=color[::-1], depth=depth[::-1], timings=timings)
    fbo.read_into(color, components=4, alignment=1)
    fbo.read_into(depth, components=1, attachment=-1, alignment=1, dtype="f4")
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise BackendError(f"OpenGL reported {err} while rendering {scene.name!r}")
    timings["readback"] = time.perf_counter() - t2
    return frame


_new = object.__new__


def render_samples(scene: Scene, width: int | None = None, height: int | None = None,
                   samples: int | None = None, backend: str | None = None, shaders=None,
                   depth_only: bool = False, context: GLContext | None = None):
    """The unresolved sample buffers of a multisample render, read sample by sample with
    ``texelFetch``: (S, H, W, 4) uint8 colour and (S, H, W) float32 depth, top row first
    (``glpipe.reference.render.render_samples`` computes the same)."""
    request = RenderRequest(scene, width, height, backend=backend or "gl", shaders=shaders, depth_only=depth_only,
                            samples=samples, msaa_depth="sample0")
    gl = context if context is not None else get_context(backend)
    prep = prepare(scene, request.width, request.height, depth_only)
    with gl.bound():
        frame = _draw(gl, request, prep, time.perf_counter())
        if request.samples == 1:
            return frame.color[None], frame.depth[None]
        return read_samples(gl, gl.framebuffers[(prep.width, prep.height, request.samples)])


_FULLSCREEN_VS = """#version 330
void main() { gl_Position = vec4(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0, 0.0, 1.0); }
"""
_FETCH_COLOR_FS = """#version 330
uniform sampler2DMS u_samples; uniform int u_sample; out vec4 o_color;
void main() { o_color = texelFetch(u_samples, ivec2(gl_FragCoord.xy), u_sample); }
"""
_FETCH_DEPTH_FS = """#version 330
uniform sampler2DMS u_samples; uniform int u_sample; out vec4 o_depth;
void main() { o_depth = vec4(texelFetch(u_samples, ivec2(gl_FragCoord.xy), u_sample).r); }
"""
_COUNT_FS = """#version 400
out vec4 o_color;
void main() { o_color = vec4(float(gl_NumSamples) / 255.0); }
"""


_NEAREST_DEPTH_FS = """#version 330
uniform sampler2DMS u_samples; uniform int u_count;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    float z = texelFetch(u_samples, p, 0).r;
    for (int s = 1; s < u_count; ++s) z = min(z, texelFetch(u_samples, p, s).r);
    gl_FragDepth = z;
}
"""


def _nearest_depth(gl: GLContext, fbo: moderngl.Framebuffer, resolved: moderngl.Framebuffer) -> None:
    """msaa_depth "nearest": ``resolved``'s depth made, per pixel, the smallest of ``fbo``'s
    sample depths, written as a fragment depth as the depth blit writes sample 0's (each
    sample fetched as float, ``reference.msaa.fetched_depth``, then stored as 24-bit depth);
    the colour, resolved already, is masked off."""
    ctx = gl.ctx
    tex = fbo.depth_attachment
    (width, height), samples = tex.size, tex.samples
    prog = _helper_program(gl, _NEAREST_DEPTH_FS)
    resolved.color_mask = (False,) * 4
    resolved.use()                    # moderngl applies a framebuffer's mask when it is bound
    ctx.viewport = (0, 0, width, height)
    tex.use(location=0)
    prog["u_samples"].value = 0
    prog["u_count"].value = samples
    ctx.enable_only(moderngl.DEPTH_TEST)   # the test on (GL_ALWAYS): with it off no depth is written
    ctx.depth_func = "1"
    ctx.depth_mask = True
    vao = ctx.vertex_array(prog, [])
    try:
        vao.render(moderngl.TRIANGLES, vertices=3)
    finally:
        vao.release()
    resolved.color_mask = (True,) * 4


def _helper_program(gl: GLContext, fs: str) -> moderngl.Program:
    return gl.program(("glpipe-msaa", fs), lambda: gl.ctx.program(vertex_shader=_FULLSCREEN_VS,
                                                                   fragment_shader=fs))


def _fullscreen(gl: GLContext, prog) -> None:
    ctx = gl.ctx
    ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
    vao = gl.ctx.vertex_array(prog, [])
    try:
        vao.render(moderngl.TRIANGLES, vertices=3)
    finally:
        vao.release()


def read_samples(gl: GLContext, fbo: moderngl.Framebuffer):
    """Every sample of a multisample framebuffer whose attachments are multisample textures
    (as ``render`` makes them), fetched by full-screen passes into single-sample targets
    (colour: unorm8 -> float -> unorm8 gives back the same bytes; depth: into float32, as the
    sampler converts it). Returns (S, H, W, 4) uint8 and (S, H, W) float32, top row first."""
    ctx = gl.ctx
    tex = fbo.color_attachments[0]
    (width, height), samples = tex.size, tex.samples
    color = np.empty((samples, height, width, 4), np.uint8)
    depth = np.empty((samples, height, width), np.float32)
    fetch_c = _helper_program(gl, _FETCH_COLOR_FS)
    fetch_d = _helper_program(gl, _FETCH_DEPTH_FS)
    made = [ctx.texture((width, height), 4), ctx.texture((width, height), 1, dtype="f4")]
    made += [ctx.framebuffer(color_attachments=[made[0]]), ctx.framebuffer(color_attachments=[made[1]])]
    color_fbo, depth_fbo = made[2], made[3]
    try:
        for s in range(samples):
            for target, prog, source, out in ((color_fbo, fetch_c, tex, color),
                                              (depth_fbo, fetch_d, fbo.depth_attachment, depth)):
                target.use()
                ctx.viewport = (0, 0, width, height)
                source.use(location=0)
                prog["u_samples"].value = 0
                prog["u_sample"].value = s
                _fullscreen(gl, prog)
                if out is color:
                    target.read_into(out[s], components=4, alignment=1)
                else:
                    target.read_into(out[s], components=1, alignment=1, dtype="f4")
    finally:
        ctx.detect_framebuffer(0).use()
        for obj in reversed(made):
            obj.release()
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise BackendError(f"OpenGL reported {err} while reading the samples of a {samples}x framebuffer")
    return color[:, ::-1], depth[:, ::-1]


_driver_samples: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def driver_samples(gl: GLContext, samples: int) -> int:
    """How many samples the driver gives a framebuffer asked for ``samples`` (Mesa's state
    tracker takes the smallest count the driver has that is at least the one asked:
    llvmpipe gives 4 for 2), seen by a fragment shader's ``gl_NumSamples``; the count asked
    where the driver has no GLSL 4.00."""
    known = _driver_samples.setdefault(gl, {})
    if samples not in known:
        ctx = gl.ctx
        try:
            prog = _helper_program(gl, _COUNT_FS)
        except moderngl.Error:
            known[samples] = samples
            return samples
        tex = ctx.texture((1, 1), 4, samples=samples)
        fbo = ctx.framebuffer(color_attachments=[tex])
        out = ctx.texture((1, 1), 4)
        out_fbo = ctx.framebuffer(color_attachments=[out])
        try:
            fbo.use()
            ctx.viewport = (0, 0, 1, 1)
            _fullscreen(gl, prog)
            ctx.copy_framebuffer(out_fbo, fbo)
            known[samples] = int(np.frombuffer(out_fbo.read(components=4), np.uint8)[0])
        finally:
            for obj in (fbo, tex, out_fbo, out):
                obj.release()
            ctx.detect_framebuffer(0).use()
    return known[samples]


_POSITION_FS = """#version 400
out vec4 o_color;
void main() { o_color = vec4(gl_SamplePosition, 0.0, 1.0); }
"""
_FETCH_POSITION_FS = """#version 400
uniform sampler2DMS u_tex;
out vec4 o_color;
void main() { o_color = texelFetch(u_tex, ivec2(0, 0), int(gl_FragCoord.x)); }
"""
_driver_positions: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def driver_sample_positions(gl: GLContext, samples: int):
    """The driver's sample positions for ``samples`` (a tuple of (x, y) in pixels from the
    pixel's lower-left corner, y up), as a per-sample-shaded pass sees them in
    ``gl_SamplePosition`` (GL 4.6 §14.3.1 leaves them to the implementation; conformance mode
    models the frame's, ``Frame.sample_positions``); None where the driver has no GLSL 4.00."""
    known = _driver_positions.setdefault(gl, {})
    if samples not in known:
        ctx = gl.ctx
        try:
            write = _helper_program(gl, _POSITION_FS)
            fetch = _helper_program(gl, _FETCH_POSITION_FS)
        except moderngl.Error:
            known[samples] = None
            return None
        made = [ctx.texture((1, 1), 4, samples=samples, dtype="f4"), ctx.texture((samples, 1), 4, dtype="f4")]
        made += [ctx.framebuffer(color_attachments=[made[0]]), ctx.framebuffer(color_attachments=[made[1]])]
        try:
            made[2].use()
            ctx.viewport = (0, 0, 1, 1)
            _fullscreen(gl, write)
            made[3].use()
            ctx.viewport = (0, 0, samples, 1)
            made[0].use(location=0)
            fetch["u_tex"].value = 0
            _fullscreen(gl, fetch)
            got = np.frombuffer(made[3].read(components=4, dtype="f4"), np.float32).reshape(samples, 4)
            known[samples] = tuple((float(x), float(y)) for x, y in got[:, :2])
        finally:
            ctx.detect_framebuffer(0).use()
            for obj in reversed(made):
                obj.release()
    return known[samples]


def render_views(scene: Scene, cameras, width: int | None = None, height: int | None = None,
                 backend: str | None = None, shaders=None, depth_only: bool = False,
                 context: GLContext | None = None, device: int | None = None, passes=(),
                 samples: int | None = None, msaa_depth: str = "center") -> list:
    """``render`` of ``scene`` through each camera of ``cameras``, one Frame per camera
    (``render_views_request`` with the options as a ``RenderRequest``)."""
    request = RenderRequest(scene, width, height, backend=backend or "gl", shaders=shaders, depth_only=depth_only,
                            passes=passes, samples=samples, device=device, msaa_depth=msaa_depth,
                            caller="render_views")
    return render_views_request(request, cameras, context)


def render_views_request(request: RenderRequest, cameras, context: GLContext | None = None) -> list:
    """``render_request`` of ``request`` through each camera of ``cameras`` (each view is
    ``request.with_camera(camera)``), one Frame per camera.

    The context is bound once for the whole list (other threads' renders wait until it
    ends), and the meshes, textures and programs uploaded for the first view serve every
    view: between views only the uniforms whose values change are written (modelview,
    normal matrix and the eye-space light positions and spot directions)."""
    t0 = time.perf_counter()
    views = [request.with_camera(c) for c in cameras]
    backend = None if request.backend == "gl" else request.backend
    gl = context if context is not None else get_context(backend, device=request.device)
    calibrate.ensure(gl)
    frames = []

    def draw(view):
        return _draw(gl, view, prepare(view.scene, view.width, view.height, view.depth_only), t0)
    with gl.bound():
        for view in views:
            frames.append(draw_with_centres(view, draw))
            t0 = time.perf_counter()
    return frames


# Readback arrays are reused once no frame holds them: a fresh 2 MB pair per 512² frame cost
# ~0.5 ms here, a third of a small frame, in page faults (240 minor faults a frame, getrusage):
# glibc's malloc gives a freed pair back to the kernel (its trim and mmap thresholds; raising
# both with mallopt removed the faults too) and the next pair is faulted in again. At most READBACK_POOL pairs of the last size
# are kept, only up to READBACK_POOL_PIXELS (larger frames pay the faults, small beside their
# drawing), so the pool holds at most ~24 MB.
READBACK_POOL = 3
READBACK_POOL_PIXELS = 1024 * 1024


def _refs_when_free() -> int:
    """sys.getrefcount of an array held by a tuple alone, as readback_arrays asks it (2 on
    CPython 3.11: the tuple and the call's argument), measured, not assumed: an interpreter
    that counts the argument differently must not see a held array as free."""
    pair = (np.empty(1), np.empty(1))
    return sys.getrefcount(pair[0])


_POOL_FREE = _refs_when_free()


def readback_arrays(gl: GLContext, width: int, height: int):
    """(H, W, 4) uint8 and (H, W) float32 arrays for one frame's colour and depth. A returned
    pair is never handed out again while anything refers to either array (a Frame, a view of
    it, a memoryview): frames never share memory. The caller holds ``gl.lock``."""
    if width * height > READBACK_POOL_PIXELS:
        return np.empty((height, width, 4), np.uint8), np.empty((height, width), np.float32)
    pool = gl.readback.get((width, height))
    if pool is None:
        gl.readback.clear()          # one size at a time, as the framebuffer
        pool = gl.readback[(width, height)] = []
    for pair in pool:
        # numpy views (frame.color is color[::-1]) hold the array they view as their base
        if sys.getrefcount(pair[0]) == _POOL_FREE and sys.getrefcount(pair[1]) == _POOL_FREE:
            return pair
    pair = (np.empty((height, width, 4), np.uint8), np.empty((height, width), np.float32))
    if len(pool) < READBACK_POOL:
        pool.append(pair)
    return pair


_STALE = ("a GL error ({}) was pending before glpipe started rendering; "
          "check the moderngl calls made on this context before render()")


def _draw(gl: GLContext, request: RenderRequest, prep: Prepared, t0: float, remember: tuple | None = None) -> Frame:
    """One framebuffer's render of ``request`` (``prep``: its scene prepared at its size): a
    single-sample one, or a multisample one without passes and with ``msaa_depth``
    "sample0" or "nearest" (``glpipe.request.draw_with_centres`` splits the others).
    remember: (render's arguments, their _inputs) to keep this render for _render_again."""
    scene, shaders, depth_only = request.scene, request.shaders, request.depth_only
    samples, passes = request.samples, request.passes
    if samples > 1 and (passes or request.msaa_depth == "center"):
        raise UsageError("a multisample draw has no passes and no centre depth: they come from a "
                         "single-sample render (glpipe.request.draw_with_centres)")
    ctx = gl.ctx
    gl.generation += 1         # what it looks up may replace what an earlier render used
    stale = ctx.error          # reading it clears a GL error someone else left behind
    if stale != "GL_NO_ERROR":
        raise BackendError(_STALE.format(stale))
    resolved = positions = None
    if samples > 1:
        if samples > ctx.max_samples:
            raise BackendError(f"samples = {samples}: the driver ({gl.renderer}) offers at most "
                               f"{ctx.max_samples} samples per pixel; use a smaller count")
        given = driver_samples(gl, samples)
        if given != samples:
            raise BackendError(f"samples = {samples}: the driver ({gl.renderer}) gives {given} samples "
                               f"per pixel when {samples} are asked, which the reference would not "
                               f"reproduce; use samples = {given}")
        positions = driver_sample_positions(gl, samples)
        resolved = _framebuffer(gl, prep.width, prep.height)
        fbo = _framebuffer(gl, prep.width, prep.height, samples, keep=((prep.width, prep.height),))
    else:
        drawn = drawn_passes(passes)
        fbo = _framebuffer(gl, prep.width, prep.height, passes=drawn)
    if passes:
        draw_buffers = pass_draw_buffers(drawn)
        fbo.color_mask = ((True,) * 4,) * len(fbo.color_attachments)   # moderngl: one per attachment
        _use_passes(gl, fbo, draw_buffers)
    else:
        fbo.color_mask = (True,) * 4     # glClear obeys the colour mask
        fbo.use()
    ctx.viewport = (0, 0, prep.width, prep.height)
    ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION
    ctx.front_face = "ccw"
    ctx.depth_mask = True
    bg = prep.background
    if passes:
        _clear_passes(gl, drawn, bg)
    else:
        ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 0.0, depth=1.0)
    if depth_only:
        fbo.color_mask = (False,) * 4
        fbo.use()                    # moderngl applies a framebuffer's mask when it is bound
    t1 = time.perf_counter()
    plan = _draw_plan(gl, prep, shaders, drawn if passes else ())
    if scene.transparency != "ordered":
        rank = {k: i for i, k in enumerate(blending.draw_order(scene, prep))}
        plan = sorted(plan, key=lambda item: rank[item[0]])
    for object_id, draw, slots, prog, vao in plan:
        obj = draw.obj
        _upload_uniforms(gl, prog, prep, draw, slots)
        if passes:
            _set(prog, "u_object_id", object_id)     # the object's index in scene.objects
        # enable_only: blending or rasterizer discard left on by other moderngl code would change the image
        flags = moderngl.DEPTH_TEST | (moderngl.BLEND if obj.blended else 0)
        if obj.cull == "none":
            ctx.enable_only(flags)
        else:
            ctx.enable_only(flags | moderngl.CULL_FACE)
            ctx.cull_face = obj.cull
        ctx.depth_func = "<" if obj.depth_func == "less" else "<="
        if obj.blended:
            ctx.blend_equation = moderngl.FUNC_ADD
            ctx.blend_func = tuple(_GL_FACTORS[f] for f in blending.BLEND_FACTORS[obj.blend])
        if fbo.depth_mask != obj.depth_write:
            # moderngl keeps the depth mask per framebuffer and sets glDepthMask from it (the
            # Context has none); glClear obeys it, so it is back to True after the draws
            fbo.depth_mask = obj.depth_write
            if passes:
                _use_passes(gl, fbo, draw_buffers)
            else:
                fbo.use()
        _bind_textures(gl, slots)
        vao.render(moderngl.TRIANGLES)
    if not fbo.depth_mask:
        fbo.depth_mask = True
        fbo.use()
    t2 = time.perf_counter()
    color, depth = readback_arrays(gl, prep.width, prep.height)
    if resolved is not None:
        # glBlitFramebuffer: the colour averaged over the samples, the depth of sample 0
        # (Mesa's blitter: util_make_fs_msaa_resolve; the depth blit fetches sample 0)
        resolved.color_mask = (True,) * 4
        ctx.copy_framebuffer(resolved, fbo)
        if request.msaa_depth == "nearest":
            _nearest_depth(gl, fbo, resolved)
        fbo = resolved
        fbo.use()
    fbo.read_into(color, components=4, alignment=1)
    fbo.read_into(depth, components=1, attachment=-1, alignment=1, dtype="f4")
    fields = _read_passes(fbo, prep.width, prep.height, drawn) if passes else {}
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise BackendError(f"OpenGL reported {err} while rendering {scene.name!r}")
    t3 = time.perf_counter()
    if remember is not None and resolved is None and not passes and not depth_only:
        _remember(gl, scene, prep, fbo, remember)
    return Frame(color[::-1], depth[::-1], gl.backend, gl.renderer, scene.camera.near,
                 scene.camera.far, {"setup": t1 - t0, "draw": t2 - t1, "readback": t3 - t2},
                 projection=scene.camera.projection, subpixel_bits=gl.subpixel_bits, samples=samples,
                 sample_positions=positions, msaa_depth=request.msaa_depth if samples > 1 else None, **fields)
