"""Headless OpenGL contexts: EGL (default) or OSMesa, each Mesa's llvmpipe on a machine
without a GPU, the vendor's driver where there is one.

One context per backend per process, created on first use and reused; a forked child
notices the pid change and creates its own.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import weakref

import moderngl

from glpipe.errors import BackendError

BACKENDS = ("egl", "osmesa")
APT_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
APT_HINT = f"sudo apt-get install -y {APT_PACKAGES}"

_contexts: dict[str, "GLContext"] = {}
_current: list = [None]     # the GLContext made current last in this process
_inherited_gl = [False]     # this process was forked from one that had started GL


def _after_fork_in_child():
    # Mesa's driver threads (llvmpipe's rasterizer pool) do not survive fork(): a child
    # that touches GL set up by its parent hangs. Forget the parent's contexts and refuse.
    if _contexts:
        _inherited_gl[0] = True
    _contexts.clear()
    _current[0] = None


os.register_at_fork(after_in_child=_after_fork_in_child)


class GLContext:
    """A moderngl context plus the GPU objects glpipe caches on it (programs, mesh buffers)."""

    def __init__(self, ctx: moderngl.Context, backend: str, keepalive=None):
        self.ctx = ctx
        self.backend = backend
        self.pid = os.getpid()
        self._keepalive = keepalive
        self.programs: dict = {}
        self.meshes: dict = {}        # id(mesh) -> (mesh weakref, vbo)
        self.framebuffers: dict = {}  # (w, h) -> fbo
        self.uniforms_from: dict = {}  # id(program) -> (Prepared, DrawCall) its uniforms hold
        self.renderer = ctx.info["GL_RENDERER"]
        self.version = ctx.info["GL_VERSION"]
        self.max_size = min(ctx.info["GL_MAX_RENDERBUFFER_SIZE"], *ctx.info["GL_MAX_VIEWPORT_DIMS"])
        self.max_texture_size = ctx.info["GL_MAX_TEXTURE_SIZE"]

    def make_current(self):
        """Make this context current on the calling thread (EGL and OSMesa may alternate).

        Both libraries dispatch through Mesa's shared GL API table. After OSMesa was made
        current, EGL still believes its context is current and would skip the switch, so
        the EGL context is released and made current again explicitly.
        """
        if self.backend == "osmesa":
            lib, handle, buf = self._keepalive
            if _current[0] is self and lib.OSMesaGetCurrentContext() == handle:
                return
            if not lib.OSMesaMakeCurrent(handle, buf, 0x1401, 2, 2):
                raise BackendError("OSMesa: OSMesaMakeCurrent failed")
        else:
            egl, dpy, draw, read, ectx = self._keepalive
            # another library (pyrender, a user's own moderngl context) may have made its
            # EGL context current since: ask EGL, not only our own bookkeeping
            if _current[0] is self and egl.eglGetCurrentContext() == ectx:
                return
            prev = _current[0]
            if prev is not None and prev.backend == "osmesa":
                # unbind OSMesa first, or EGL's release would flush into OSMesa's context
                prev._keepalive[0].OSMesaMakeCurrent(None, None, 0, 0, 0)
                egl.eglMakeCurrent(dpy, None, None, None)
            if not egl.eglMakeCurrent(dpy, draw, read, ectx):
                raise BackendError("EGL: eglMakeCurrent failed when switching back to glpipe's context")
        _current[0] = self

    def mesh_buffer(self, key, build, key_object=None):
        """A GPU object built once per scene object (a mesh, a texture) and kept while the
        object lives: ``key`` is the object or a (tag, object) pair; ``build(object)``
        makes the GPU object. It is released when the object is garbage-collected."""
        obj = key_object if key_object is not None else key
        cache_key = (key[0], id(obj)) if isinstance(key, tuple) else id(obj)
        entry = self.meshes.get(cache_key)
        if entry is not None and entry[0]() is obj:
            return entry[1]
        if entry is not None:       # id reused by a new object: drop the stale GPU object
            entry[1].release()
        gpu = build(obj)
        self.meshes[cache_key] = (weakref.ref(obj, lambda _r, k=cache_key: self._drop_mesh(k)), gpu)
        return gpu

    def _drop_mesh(self, key):
        entry = self.meshes.pop(key, None)
        if entry is not None and self.pid == os.getpid():
            try:
                entry[1].release()
            except Exception:  # context already gone at interpreter exit
                pass

    def release(self):
        for _ref, vbo in list(self.meshes.values()):
            vbo.release()
        self.meshes.clear()
        for p in self.programs.values():
            p.release()
        self.programs.clear()
        self.uniforms_from.clear()
        for fbo in self.framebuffers.values():
            for a in list(fbo.color_attachments) + ([fbo.depth_attachment] if fbo.depth_attachment else []):
                a.release()
            fbo.release()
        self.framebuffers.clear()
        self.ctx.release()


def _egl() -> GLContext:
    ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
    egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
    for fn in ("eglGetCurrentDisplay", "eglGetCurrentContext", "eglGetCurrentSurface"):
        getattr(egl, fn).restype = ctypes.c_void_p
    egl.eglGetCurrentSurface.argtypes = [ctypes.c_int]
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    # moderngl leaves its standalone context current: remember it to switch back to it
    state = (egl, egl.eglGetCurrentDisplay(), egl.eglGetCurrentSurface(0x3059),
             egl.eglGetCurrentSurface(0x305A), egl.eglGetCurrentContext())
    gl = GLContext(ctx, "egl", keepalive=state)
    _current[0] = gl
    return gl


# OSMesa constants from GL/osmesa.h
_OSMESA_FORMAT, _OSMESA_RGBA, _OSMESA_DEPTH_BITS = 0x22, 0x1908, 0x30
_OSMESA_PROFILE, _OSMESA_CORE_PROFILE = 0x33, 0x34
_OSMESA_MAJOR, _OSMESA_MINOR = 0x36, 0x37


class _OSMesaLoader:
    """moderngl loader over OSMesaGetProcAddress (moderngl attaches to a current context)."""

    def __init__(self, lib):
        self.lib = lib

    def load_opengl_function(self, name):
        return self.lib.OSMesaGetProcAddress(name.encode()) or 0

    def release(self):
        pass


def _osmesa() -> GLContext:
    path = ctypes.util.find_library("OSMesa") or "libOSMesa.so.8"
    try:
        lib = ctypes.CDLL(path)
    except OSError as e:
        raise BackendError(f"OSMesa: cannot load {path} ({e})") from None
    lib.OSMesaCreateContextAttribs.restype = ctypes.c_void_p
    lib.OSMesaCreateContextAttribs.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_void_p]
    lib.OSMesaMakeCurrent.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.OSMesaGetProcAddress.restype = ctypes.c_void_p
    lib.OSMesaGetProcAddress.argtypes = [ctypes.c_char_p]
    lib.OSMesaDestroyContext.argtypes = [ctypes.c_void_p]
    lib.OSMesaGetCurrentContext.restype = ctypes.c_void_p
    attrs = (ctypes.c_int * 11)(_OSMESA_FORMAT, _OSMESA_RGBA, _OSMESA_DEPTH_BITS, 24,
                                _OSMESA_PROFILE, _OSMESA_CORE_PROFILE, _OSMESA_MAJOR, 3, _OSMESA_MINOR, 3, 0)
    handle = lib.OSMesaCreateContextAttribs(attrs, None)
    if not handle:
        raise BackendError("OSMesa: OSMesaCreateContextAttribs failed for a 3.3 core profile")
    # glpipe renders into its own framebuffer objects; OSMesa only needs some buffer to be current.
    buf = (ctypes.c_ubyte * 16)()
    if not lib.OSMesaMakeCurrent(handle, buf, 0x1401, 2, 2):  # GL_UNSIGNED_BYTE
        raise BackendError("OSMesa: OSMesaMakeCurrent failed")
    moderngl.init_context(loader=_OSMesaLoader(lib))
    ctx = moderngl.get_context()
    gl = GLContext(ctx, "osmesa", keepalive=(lib, handle, buf))
    _current[0] = gl
    return gl


def resolve_backend(backend: str | None) -> str:
    b = (backend or os.environ.get("GLPIPE_BACKEND") or "egl").lower()
    if b == "gl":
        b = os.environ.get("GLPIPE_BACKEND", "egl").lower()
        if b in ("gl", "reference"):
            b = "egl"
    if b not in BACKENDS:
        raise BackendError(f"unknown GL backend {b!r}; use one of {', '.join(BACKENDS)} "
                           "(argument backend= or environment variable GLPIPE_BACKEND)")
    return b


def _missing_libraries() -> list[str]:
    wanted = {"EGL": "libegl1", "OSMesa": "libosmesa6", "GL": "libgl1"}
    return [f"lib{name} (Debian package {pkg})" for name, pkg in wanted.items()
            if ctypes.util.find_library(name) is None]


def get_context(backend: str | None = None) -> GLContext:
    """The process's context for ``backend`` ('egl' or 'osmesa'; default $GLPIPE_BACKEND or egl)."""
    name = resolve_backend(backend)
    ctx = _contexts.get(name)
    if ctx is not None and ctx.pid == os.getpid():
        return ctx
    if _inherited_gl[0]:
        raise BackendError("this process was forked from one that had already started OpenGL; "
                           "Mesa's driver threads do not survive fork(), so a GL context here would "
                           "hang. Start workers with multiprocessing's 'spawn' or 'forkserver' method "
                           "(glpipe batch does), or fork before the first GL render")
    try:
        ctx = {"egl": _egl, "osmesa": _osmesa}[name]()
    except BackendError as e:
        raise BackendError(_no_backend_message(name, str(e))) from None
    except Exception as e:  # moderngl/glcontext raise plain Exceptions
        raise BackendError(_no_backend_message(name, f"{type(e).__name__}: {e}")) from None
    _contexts[name] = ctx
    return ctx


def _no_backend_message(name: str, detail: str) -> str:
    missing = _missing_libraries()
    other = "osmesa" if name == "egl" else "egl"
    lines = [f"cannot create a headless OpenGL 3.3 context with the {name} backend: {detail}"]
    if missing:
        lines.append("missing libraries: " + ", ".join(missing))
    lines.append(f"install Mesa's headless GL: {APT_HINT}")
    lines.append(f"or try the other backend: GLPIPE_BACKEND={other}, or backend='reference' for the "
                 "NumPy renderer")
    return "\n".join(lines)


def release_all() -> None:
    for name in list(_contexts):
        ctx = _contexts.pop(name)
        if ctx.pid == os.getpid():
            ctx.make_current()
            ctx.release()
    _current[0] = None
