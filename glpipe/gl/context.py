"""Headless OpenGL contexts: EGL on a device (default), EGL surfaceless or OSMesa, each
Mesa's llvmpipe on a machine without a GPU, the vendor's driver where there is one. With
no backend named, ``get_context`` tries them in that order and says which it took.

One context per backend per process, created on first use and shared by every thread:
a render holds the context's lock and makes it current in its thread only for the length
of the render (EGL binds a context to one thread at a time, and OSMesa would let two
threads draw into one context at once). ``benchmarks/threads.py`` measured this against
one context per thread: as fast or faster (llvmpipe already rasterises on every core, and
moderngl holds the GIL while the driver works), with one set of programs and buffers.
A forked child notices the pid change and refuses (Mesa's threads do not survive fork()).
"""
from __future__ import annotations

import collections
import contextlib
import ctypes
import ctypes.util
import dataclasses
import os
import sys
import threading
import weakref

import moderngl

from glpipe.errors import BackendError

BACKENDS = ("egl", "egl-surfaceless", "osmesa")
# Tried in this order when the user names no backend (neither backend= nor $GLPIPE_BACKEND):
# an EGL device (a GPU, or Mesa's software device), EGL's surfaceless platform, OSMesa.
FALLBACK_CHAIN = ("egl", "egl-surfaceless", "osmesa")
APT_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
APT_HINT = f"sudo apt-get install -y {APT_PACKAGES}"
# Compiled programs kept per context (least recently used dropped first): llvmpipe's
# JIT code is a few hundred KiB to a few MiB per program, and edited shaders (``watch``)
# or scenes with ever new light/texture combinations would otherwise add programs forever.
MAX_PROGRAMS = 64


def _find_malloc_trim():
    try:
        fn = ctypes.CDLL(None).malloc_trim      # glibc; musl and macOS have none
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_size_t]
    fn.restype = ctypes.c_int
    return fn


_malloc_trim = _find_malloc_trim()


def return_freed_heap() -> None:
    """Hand the malloc heap's free pages back to the system (glibc's ``malloc_trim``; nothing
    where the C library has none). Called when programs are evicted: compiling a program
    allocates and frees several MB of the driver's (LLVM's) working memory, and glibc keeps
    those pages, so ever new programs grew the resident set by 10-15 MB over a thousand
    scenes before it levelled off, with no more memory in use (benchmarks/scenes_rss.py).
    About 0.7 ms, against ~100 ms for the compile that made the eviction."""
    if _malloc_trim is not None:
        _malloc_trim(0)

_contexts: dict[str, "GLContext"] = {}
_chosen = [None]            # the backend the fallback chain took in this process
_create_lock = [threading.RLock()]   # moderngl.init_context sets a process-wide default
_inherited_gl = [False]     # this process was forked from one that had started GL
_tls = threading.local()    # .current: the glpipe context whose GL calls this thread makes


def _after_fork_in_child():
    # Mesa's driver threads (llvmpipe's rasterizer pool) do not survive fork(): a child
    # that touches GL set up by its parent hangs. Forget the parent's contexts and refuse.
    if _contexts:
        _inherited_gl[0] = True
    _contexts.clear()
    _create_lock[0] = threading.RLock()   # a parent's thread may have held it at fork()
    _tls.current = None


os.register_at_fork(after_in_child=_after_fork_in_child)

_EGL_ERRORS = {0x3001: "EGL_NOT_INITIALIZED", 0x3002: "EGL_BAD_ACCESS", 0x3003: "EGL_BAD_ALLOC",
               0x3006: "EGL_BAD_CONTEXT", 0x3008: "EGL_BAD_DISPLAY", 0x3009: "EGL_BAD_MATCH",
               0x300D: "EGL_BAD_SURFACE"}


def _thread_name(t) -> str:
    return f"{t.name!r}" + ("" if t.is_alive() else " (finished)")


class GLContext:
    """A moderngl context plus the GPU objects glpipe caches on it (programs, mesh buffers).

    Thread-safe: ``glpipe.render`` takes ``lock`` and binds the context to the calling
    thread for the length of the render. ``make_current()`` binds it to the calling thread
    until ``release_current()``, for moderngl calls of your own on ``.ctx``; meanwhile a
    render from another thread is refused with a message that says so.
    """

    def __init__(self, ctx: moderngl.Context, backend: str, keepalive=None, device: int | None = None):
        self.ctx = ctx
        self.backend = backend
        self.device = device          # the EGL device index (backend "egl"), else None
        self.fallback: list = []      # (backend, why it failed) the fallback chain skipped first
        self.pid = os.getpid()
        self._keepalive = keepalive
        self.lock = threading.RLock()
        self.bound_thread = None      # the threading.Thread it is current in, if any
        self.programs: collections.OrderedDict = collections.OrderedDict()  # (vs, fs) -> program, LRU
        self.meshes: dict = {}        # id(mesh) -> (mesh weakref, vbo)
        self.framebuffers: dict = {}  # (w, h) -> fbo
        self.readback: dict = {}      # (w, h) -> [(colour, depth) arrays renders read into], see renderer
        self.draw_plans: dict = {}    # id(Prepared) -> what its draws looked up, see renderer
        self.plan_shapes: dict = {}   # (shaders, objects, light kinds) -> a plan less its draws, see renderer
        self.programs_dropped = 0     # programs released so far: a draw plan's programs are live while it is unchanged
        # bumped by every render that looks anything up and by every release of a cached object:
        # while it is unchanged, nothing glpipe holds on this context was made, dropped or rebound
        # (glpipe.gl.renderer's repeat of the last render relies on it)
        self.generation = 0
        self.uniforms_from: dict = {}  # id(program) -> weakrefs to the (Prepared, DrawCall) its uniforms hold
        self._doomed: list = []       # GPU objects of dead scene objects, released when next current
        self.renderer = ctx.info["GL_RENDERER"]
        self.version = ctx.info["GL_VERSION"]
        # conformance mode's snapping band (Frame.subpixel_bits); 4 is the GL minimum
        self.subpixel_bits = int(ctx.info.get("GL_SUBPIXEL_BITS") or 4)
        self.max_size = min(ctx.info["GL_MAX_RENDERBUFFER_SIZE"], *ctx.info["GL_MAX_VIEWPORT_DIMS"])
        self.max_texture_size = ctx.info["GL_MAX_TEXTURE_SIZE"]

    # ------------------------------------------------------------ binding to threads
    def _native_current(self) -> bool:
        """The library (EGL or OSMesa) says this context is current in the calling thread."""
        if self.backend == "osmesa":
            lib, handle, _buf = self._keepalive
            return lib.OSMesaGetCurrentContext() == handle
        egl, _dpy, _draw, _read, ectx = self._keepalive
        return egl.eglGetCurrentContext() == ectx

    def _bind(self) -> None:
        """Make the context current in the calling thread (the caller holds ``lock``)."""
        me = threading.current_thread()
        owner = self.bound_thread
        if owner is not None and owner is not me:
            if owner.is_alive() or self.backend != "osmesa":
                raise BackendError(
                    f"glpipe's {self.backend} context is current in thread {_thread_name(owner)} "
                    f"(made current there with make_current()), and an OpenGL context can be current "
                    f"in one thread at a time: call release_current() in that thread before rendering "
                    f"from thread {me.name!r}")
            self.bound_thread = None   # OSMesa: a finished thread's binding went with it
        here = getattr(_tls, "current", None)
        if here is self and self._native_current():
            self.bound_thread = me
            return
        if here is not None and here is not self:
            # EGL's and OSMesa's contexts share Mesa's dispatch table: one glpipe context
            # per thread at a time, the other released properly (or EGL would skip a switch)
            here._unbind()
        if self.backend == "osmesa":
            lib, handle, buf = self._keepalive
            if not lib.OSMesaMakeCurrent(handle, buf, 0x1401, 2, 2):
                raise BackendError(f"OSMesa: OSMesaMakeCurrent failed in thread {me.name!r}")
        else:
            egl, dpy, draw, read, ectx = self._keepalive
            if self._native_current():
                # EGL believes it is current but another library may have switched the
                # dispatch since: release and bind again, or EGL would skip the switch
                egl.eglMakeCurrent(dpy, None, None, None)
            if not egl.eglMakeCurrent(dpy, draw, read, ectx):
                code = egl.eglGetError()
                raise BackendError(f"EGL: eglMakeCurrent of glpipe's context failed in thread "
                                   f"{me.name!r} ({_EGL_ERRORS.get(code, hex(code))}); "
                                   "is it current in a thread of another library?")
        self.bound_thread = me
        _tls.current = self

    def _unbind(self) -> None:
        if self.backend == "osmesa":
            self._keepalive[0].OSMesaMakeCurrent(None, None, 0, 0, 0)
        else:
            egl, dpy = self._keepalive[:2]
            egl.eglMakeCurrent(dpy, None, None, None)
        self.bound_thread = None
        if getattr(_tls, "current", None) is self:
            _tls.current = None

    def gl_function(self, name: str, restype, *argtypes):
        """A GL entry point moderngl does not wrap (glClearBufferiv), as a ctypes function,
        looked up once through the library this context came from (OSMesaGetProcAddress or
        eglGetProcAddress: core functions too, EGL_KHR_client_get_all_proc_addresses). Call it
        with the context current."""
        fns = self.__dict__.setdefault("_gl_functions", {})
        fn = fns.get(name)
        if fn is None:
            if self.backend == "osmesa":
                addr = self._keepalive[0].OSMesaGetProcAddress(name.encode())
            else:
                addr = egl_library().eglGetProcAddress(name.encode())
            if not addr:
                raise BackendError(f"{self.backend}: the driver ({self.renderer}) has no {name}; "
                                   "glpipe needs OpenGL 3.3")
            fn = fns[name] = ctypes.CFUNCTYPE(restype, *argtypes)(addr)
        return fn

    def make_current(self):
        """Make this context current in the calling thread until ``release_current()``
        (for moderngl calls of your own on ``.ctx``; glpipe's renders need no call)."""
        with self.lock:
            self._bind()
            self._release_doomed()

    def release_current(self):
        """Undo ``make_current()`` in the calling thread, so other threads can render."""
        with self.lock:
            if self.bound_thread is threading.current_thread():
                self._unbind()

    @contextlib.contextmanager
    def bound(self):
        """Hold the lock and the binding for one render. A binding this thread made with
        ``make_current()`` is kept; another library's EGL context current in this thread
        before is current again after."""
        with self.lock:
            me = threading.current_thread()
            kept = self.bound_thread is me and self._native_current()
            before = None if kept else getattr(_tls, "current", None)
            foreign = None
            if not kept and before is None and self.backend != "osmesa":
                egl = self._keepalive[0]
                other = egl.eglGetCurrentContext()
                if other and other != self._keepalive[4]:
                    foreign = (egl.eglGetCurrentDisplay(), egl.eglGetCurrentSurface(0x3059),
                               egl.eglGetCurrentSurface(0x305A), other)
            self._bind()
            try:
                self._release_doomed()
                yield self
            finally:
                if not kept:
                    self._unbind()
                    if foreign is not None:
                        self._keepalive[0].eglMakeCurrent(*foreign)
                    elif before is not None and before.bound_thread is None:
                        with contextlib.suppress(BackendError):
                            before._bind()

    # ------------------------------------------------------------ cached GPU objects
    def program(self, key, build):
        """The compiled program for ``key`` (its shader sources), built once; at most
        ``MAX_PROGRAMS`` kept, the least recently used released with its vertex arrays."""
        prog = self.programs.get(key)
        if prog is not None:
            self.programs.move_to_end(key)
        else:
            prog = self.programs[key] = build()
        dropped = False
        while len(self.programs) > max(MAX_PROGRAMS, 1):
            self._drop_program(self.programs.popitem(last=False)[1])
            dropped = True
        if dropped:
            return_freed_heap()
        return prog

    def _drop_program(self, prog) -> None:
        self.programs_dropped += 1
        self.generation += 1
        pid = id(prog)
        self.uniforms_from.pop(pid, None)
        for k in [k for k in self.meshes if isinstance(k, tuple) and isinstance(k[0], tuple)
                  and k[0][:2] == ("vao", pid)]:
            self.meshes.pop(k)[1].release()
        prog.release()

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
            del self.meshes[cache_key]
            entry[1].release()
        gpu = build(obj)
        self.meshes[cache_key] = (weakref.ref(obj, lambda r, k=cache_key: self._drop_mesh(k, r)), gpu)
        return gpu

    def _drop_mesh(self, key, ref):
        # A weakref callback: it runs in whichever thread drops the last reference, maybe
        # while another thread renders or with no context current here, so the GPU object
        # is only queued; the next render (or make_current) releases it.
        entry = self.meshes.get(key)
        if entry is not None and entry[0] is ref:
            self.meshes.pop(key, None)
            self._doomed.append(entry[1])

    def _release_doomed(self) -> None:
        if self._doomed:
            self.generation += 1
        while self._doomed:
            gpu = self._doomed.pop()
            if self.pid == os.getpid():
                gpu.release()

    def cache_stats(self) -> dict:
        """What the context holds: counts of cached GPU objects (programs; buffers, textures
        and vertex arrays of live scene objects, and their bytes; framebuffers; queued releases)."""
        return {"programs": len(self.programs), "objects": len(self.meshes),
                "bytes": sum(_gpu_bytes(e[1]) for e in list(self.meshes.values())),
                "framebuffers": len(self.framebuffers), "uniform_sets": len(self.uniforms_from),
                "queued_releases": len(self._doomed)}

    def release(self):
        with self.lock:
            if self.bound_thread is not None and self.bound_thread is not threading.current_thread() \
                    and self.backend != "osmesa":
                raise BackendError(f"cannot release glpipe's egl context: it is current in thread "
                                   f"{_thread_name(self.bound_thread)}; call release_current() there first")
            self.bound_thread = None
            self._bind()
            self._release_doomed()
            for _ref, vbo in list(self.meshes.values()):
                vbo.release()
            self.meshes.clear()
            for p in self.programs.values():
                p.release()
            self.programs.clear()
            self.programs_dropped += 1
            self.generation += 1
            self.uniforms_from.clear()
            for fbo in self.framebuffers.values():
                for a in list(fbo.color_attachments) + ([fbo.depth_attachment] if fbo.depth_attachment else []):
                    a.release()
                fbo.release()
            self.framebuffers.clear()
            self.readback.clear()
            self.draw_plans.clear()
            self.plan_shapes.clear()
            if self.backend == "osmesa":
                self.ctx.release()
                self._unbind()
                self._keepalive[0].OSMesaDestroyContext(self._keepalive[1])
            elif self.backend == "egl-surfaceless":
                self.ctx.release()
                egl, dpy, _draw, _read, ectx = self._keepalive
                egl.eglMakeCurrent(dpy, None, None, None)
                egl.eglDestroyContext(dpy, ectx)    # not eglTerminate: the display is shared
                self.bound_thread = None
                if getattr(_tls, "current", None) is self:
                    _tls.current = None
            else:
                self.ctx.release()    # glcontext unbinds and destroys the EGL context
                self.bound_thread = None
                if getattr(_tls, "current", None) is self:
                    _tls.current = None


def _gpu_bytes(obj) -> int:
    """The bytes of a cached buffer or texture (vertex arrays hold none of their own)."""
    if isinstance(obj, moderngl.Buffer):
        return obj.size
    if isinstance(obj, moderngl.Texture):
        return obj.width * obj.height * obj.components * 4     # glpipe's textures are f4
    return 0


# EGL constants from EGL/egl.h and EGL/eglext.h
_EGL_EXTENSIONS, _EGL_NONE = 0x3055, 0x3038
_EGL_DRM_DEVICE_FILE_EXT, _EGL_DRM_RENDER_NODE_FILE_EXT = 0x3233, 0x3377
_EGL_PLATFORM_SURFACELESS_MESA = 0x31DD
_EGL_SURFACE_TYPE, _EGL_PBUFFER_BIT, _EGL_RENDERABLE_TYPE, _EGL_OPENGL_BIT = 0x3033, 0x1, 0x3040, 0x8
_EGL_OPENGL_API = 0x30A2
_EGL_CONTEXT_MAJOR_VERSION, _EGL_CONTEXT_MINOR_VERSION = 0x3098, 0x30FB
_EGL_CONTEXT_OPENGL_PROFILE_MASK, _EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT = 0x30FD, 0x1


def egl_library():
    """libEGL (glvnd's dispatcher) through ctypes, with the signatures glpipe calls."""
    path = ctypes.util.find_library("EGL") or "libEGL.so.1"
    try:
        egl = ctypes.CDLL(path)
    except OSError as e:
        raise BackendError(f"EGL: cannot load {path} ({e}); install it: sudo apt-get install -y libegl1") from None
    for fn in ("eglGetCurrentDisplay", "eglGetCurrentContext", "eglGetCurrentSurface", "eglGetProcAddress",
               "eglCreateContext"):
        getattr(egl, fn).restype = ctypes.c_void_p
    egl.eglGetCurrentSurface.argtypes = [ctypes.c_int]
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    egl.eglGetError.restype = ctypes.c_int
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    egl.eglQueryString.restype = ctypes.c_char_p
    egl.eglQueryString.argtypes = [ctypes.c_void_p, ctypes.c_int]
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int)]
    egl.eglChooseConfig.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_void_p),
                                    ctypes.c_int, ctypes.POINTER(ctypes.c_int)]
    egl.eglBindAPI.argtypes = [ctypes.c_uint]
    egl.eglCreateContext.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_int)]
    egl.eglDestroyContext.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    return egl


def _egl_error(egl) -> str:
    code = egl.eglGetError()
    return _EGL_ERRORS.get(code, hex(code))


def _egl_ext(egl, name: str, restype, *argtypes):
    addr = egl.eglGetProcAddress(name.encode())
    if not addr:
        raise BackendError(f"EGL: {name} is missing (libEGL too old, or no EGL vendor library); "
                           "install glvnd's EGL and Mesa's: sudo apt-get install -y libegl1 libegl-mesa0")
    return ctypes.CFUNCTYPE(restype, *argtypes)(addr)


@dataclasses.dataclass(frozen=True)
class EGLDevice:
    """One device EGL_EXT_device_enumeration reports: its index (``device=``,
    $GLPIPE_EGL_DEVICE), its extensions, and the DRM nodes it names (none for Mesa's
    software device, EGL_MESA_device_software)."""

    index: int
    extensions: tuple
    drm_device: str | None
    render_node: str | None

    @property
    def software(self) -> bool:
        return "EGL_MESA_device_software" in self.extensions

    def describe(self) -> str:
        what = "Mesa software renderer (llvmpipe)" if self.software else "GPU"
        nodes = ", ".join(n for n in (self.drm_device, self.render_node) if n)
        return f"device {self.index}: {what}" + (f" ({nodes})" if nodes else "")


def egl_devices() -> list[EGLDevice]:
    """The EGL devices (eglQueryDevicesEXT), in EGL's order: the indices ``device=`` takes."""
    egl = egl_library()
    exts = (egl.eglQueryString(None, _EGL_EXTENSIONS) or b"").decode().split()
    if "EGL_EXT_device_enumeration" not in exts and "EGL_EXT_device_base" not in exts:
        raise BackendError("EGL: the library offers no EGL_EXT_device_enumeration, so devices cannot be "
                           "listed; install glvnd's EGL and Mesa's: sudo apt-get install -y libegl1 libegl-mesa0")
    query = _egl_ext(egl, "eglQueryDevicesEXT", ctypes.c_uint, ctypes.c_int,
                     ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int))
    string = _egl_ext(egl, "eglQueryDeviceStringEXT", ctypes.c_char_p, ctypes.c_void_p, ctypes.c_int)
    n = ctypes.c_int(0)
    if not query(0, None, ctypes.byref(n)):
        raise BackendError(f"EGL: eglQueryDevicesEXT failed ({_egl_error(egl)})")
    handles = (ctypes.c_void_p * max(n.value, 1))()
    if n.value and not query(n.value, handles, ctypes.byref(n)):
        raise BackendError(f"EGL: eglQueryDevicesEXT failed ({_egl_error(egl)})")
    out = []
    for i in range(n.value):
        dev_exts = tuple((string(handles[i], _EGL_EXTENSIONS) or b"").decode().split())
        drm = string(handles[i], _EGL_DRM_DEVICE_FILE_EXT) if "EGL_EXT_device_drm" in dev_exts else None
        node = (string(handles[i], _EGL_DRM_RENDER_NODE_FILE_EXT)
                if "EGL_EXT_device_drm_render_node" in dev_exts else None)
        egl.eglGetError()        # a string the device does not have leaves EGL_BAD_PARAMETER
        out.append(EGLDevice(i, dev_exts, drm.decode() if drm else None, node.decode() if node else None))
    return out


def _device_list(devices) -> str:
    return "; ".join(d.describe() for d in devices) or "none"


def _egl(device: int | None = None) -> GLContext:
    # glcontext's EGL backend opens the display of EGL device ``device_index`` on the device
    # platform (eglQueryDevicesEXT, then eglGetPlatformDisplayEXT(EGL_PLATFORM_DEVICE_EXT))
    if device is not None:
        devices = egl_devices()
        if not 0 <= device < len(devices):
            raise BackendError(f"EGL device {device} does not exist: found {len(devices)} "
                               f"({_device_list(devices)}); set GLPIPE_EGL_DEVICE or device= to one of those")
    ctx = moderngl.create_context(standalone=True, backend="egl", require=330, device_index=device or 0)
    egl = egl_library()
    # moderngl leaves its standalone context current: remember it to switch back to it
    state = (egl, egl.eglGetCurrentDisplay(), egl.eglGetCurrentSurface(0x3059),
             egl.eglGetCurrentSurface(0x305A), egl.eglGetCurrentContext())
    return GLContext(ctx, "egl", keepalive=state, device=device or 0)


class _EGLLoader:
    """moderngl loader over eglGetProcAddress (EGL_KHR_client_get_all_proc_addresses: core
    GL functions too)."""

    def __init__(self, egl):
        self.egl = egl

    def load_opengl_function(self, name):
        return self.egl.eglGetProcAddress(name.encode()) or 0

    def release(self):
        pass


def _egl_surfaceless() -> GLContext:
    """A 3.3 core context on Mesa's surfaceless platform (EGL_MESA_platform_surfaceless):
    no device, no window system, rendering into glpipe's framebuffer objects."""
    egl = egl_library()
    exts = (egl.eglQueryString(None, _EGL_EXTENSIONS) or b"").decode().split()
    if "EGL_MESA_platform_surfaceless" not in exts:
        raise BackendError("EGL: no EGL_MESA_platform_surfaceless (Mesa's EGL vendor library is missing); "
                           "install it: sudo apt-get install -y libegl-mesa0")
    get_display = _egl_ext(egl, "eglGetPlatformDisplayEXT", ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p,
                           ctypes.POINTER(ctypes.c_int))
    dpy = get_display(_EGL_PLATFORM_SURFACELESS_MESA, None, None)
    major, minor = ctypes.c_int(), ctypes.c_int()
    if not dpy or not egl.eglInitialize(dpy, ctypes.byref(major), ctypes.byref(minor)):
        raise BackendError(f"EGL surfaceless: eglInitialize failed ({_egl_error(egl)})")
    attrs = (ctypes.c_int * 5)(_EGL_SURFACE_TYPE, _EGL_PBUFFER_BIT, _EGL_RENDERABLE_TYPE, _EGL_OPENGL_BIT, _EGL_NONE)
    config, n = ctypes.c_void_p(), ctypes.c_int()
    if not egl.eglChooseConfig(dpy, attrs, ctypes.byref(config), 1, ctypes.byref(n)) or n.value < 1:
        raise BackendError(f"EGL surfaceless: no desktop-GL config ({_egl_error(egl)})")
    if not egl.eglBindAPI(_EGL_OPENGL_API):
        raise BackendError(f"EGL surfaceless: eglBindAPI(EGL_OPENGL_API) failed ({_egl_error(egl)})")
    cattrs = (ctypes.c_int * 7)(_EGL_CONTEXT_MAJOR_VERSION, 3, _EGL_CONTEXT_MINOR_VERSION, 3,
                                _EGL_CONTEXT_OPENGL_PROFILE_MASK, _EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, _EGL_NONE)
    ectx = egl.eglCreateContext(dpy, config, None, cattrs)
    if not ectx:
        raise BackendError(f"EGL surfaceless: eglCreateContext for a 3.3 core profile failed ({_egl_error(egl)})")
    if not egl.eglMakeCurrent(dpy, None, None, ectx):      # EGL_KHR_surfaceless_context
        err = _egl_error(egl)
        egl.eglDestroyContext(dpy, ectx)
        raise BackendError(f"EGL surfaceless: eglMakeCurrent without a surface failed ({err})")
    moderngl.init_context(loader=_EGLLoader(egl))
    return GLContext(moderngl.get_context(), "egl-surfaceless", keepalive=(egl, dpy, None, None, ectx))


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


# The software rasterizers OSMesa's screen can be (Mesa's sw_screen_create): any other
# GALLIUM_DRIVER leaves Mesa 22's OSMesaCreateContextAttribs a context without a screen,
# and the first call into it dies of SIGSEGV, so it is refused before the library is called.
OSMESA_GALLIUM_DRIVERS = ("llvmpipe", "softpipe")

# Environment variables that steer Mesa's loaders: set to something wrong, they make a
# context fail where the packages are all installed, so a failure names them.
MESA_ENV_VARS = ("GALLIUM_DRIVER", "LIBGL_DRIVERS_PATH", "MESA_LOADER_DRIVER_OVERRIDE",
                 "__EGL_VENDOR_LIBRARY_FILENAMES", "__EGL_VENDOR_LIBRARY_DIRS", "EGL_PLATFORM",
                 "LIBGL_ALWAYS_SOFTWARE")


def _osmesa() -> GLContext:
    gallium = os.environ.get("GALLIUM_DRIVER", "")
    if gallium and gallium not in OSMESA_GALLIUM_DRIVERS:
        raise BackendError(f"OSMesa: GALLIUM_DRIVER={gallium!r} is not one of its software "
                           f"rasterizers ({', '.join(OSMESA_GALLIUM_DRIVERS)}); Mesa's OSMesa "
                           "crashes with it, so glpipe does not start it: unset GALLIUM_DRIVER "
                           "or set it to llvmpipe")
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
    return GLContext(ctx, "osmesa", keepalive=(lib, handle, buf))


def named_backend(backend: str | None) -> str | None:
    """The GL backend the user named (backend= other than 'gl', else $GLPIPE_BACKEND), or
    None when they named none: then the fallback chain picks one."""
    b = (backend or "gl").strip().lower()
    if b == "gl":
        b = os.environ.get("GLPIPE_BACKEND", "").strip().lower()
        if b in ("", "gl", "reference"):
            return None
    if b not in BACKENDS:
        raise BackendError(f"unknown GL backend {b!r}; use one of {', '.join(BACKENDS)} "
                           "(argument backend= or environment variable GLPIPE_BACKEND)")
    return b


def resolve_backend(backend: str | None) -> str:
    """The backend a render with ``backend`` uses: the one named, else the one the fallback
    chain took in this process (egl before it has run)."""
    return named_backend(backend) or _chosen[0] or FALLBACK_CHAIN[0]


def requested_device(device: int | None = None) -> int | None:
    """``device`` or $GLPIPE_EGL_DEVICE (None when neither names one)."""
    if device is None:
        text = os.environ.get("GLPIPE_EGL_DEVICE", "").strip()
        if not text:
            return None
        try:
            device = int(text)
        except ValueError:
            device = -1
        if device < 0:      # the variable named, not the number it became
            raise BackendError(f"GLPIPE_EGL_DEVICE={text!r} is not a device index; set it to 0, 1, ... "
                               "(`glpipe doctor` lists the EGL devices) or unset it") from None
    if isinstance(device, bool) or not isinstance(device, int) or device < 0:
        raise BackendError(f"device={device!r}: an EGL device is a number 0, 1, ...; "
                           "`glpipe doctor` lists the EGL devices")
    return device


def _missing_libraries() -> list[str]:
    wanted = {"EGL": "libegl1", "OSMesa": "libosmesa6", "GL": "libgl1"}
    return [f"lib{name} (Debian package {pkg})" for name, pkg in wanted.items()
            if ctypes.util.find_library(name) is None]


def _live(ctx) -> bool:
    return ctx is not None and ctx.pid == os.getpid() and _usable(ctx)


def _shared(key: str, make) -> GLContext:
    ctx = _contexts.get(key)
    if _live(ctx):
        return ctx
    with _create_lock[0]:
        ctx = _contexts.get(key)
        if not _live(ctx):
            ctx = _contexts[key] = make()
            _validate_with(ctx)
    return ctx


def _validate_with(ctx) -> None:
    """With a context at hand, the reference's CPU model asks its driver too (glpipe.gl.validate)."""
    from glpipe.gl import validate
    validate.register()


def get_context(backend: str | None = None, device: int | None = None) -> GLContext:
    """The process's context for ``backend`` ('egl', 'egl-surfaceless' or 'osmesa'; default
    $GLPIPE_BACKEND), shared by all threads (see ``GLContext``). ``device`` (default
    $GLPIPE_EGL_DEVICE) is an EGL device index (``egl_devices()``).

    Naming neither a backend nor a device runs the fallback chain once per process: an EGL
    device, then EGL's surfaceless platform, then OSMesa. A step it skips is said on stderr,
    kept in ``GLContext.fallback`` (``glpipe info``), and the Frame's ``backend`` names the
    one it took."""
    name = named_backend(backend)
    dev = requested_device(device)
    if dev is not None:
        if name not in (None, "egl"):
            if device is None:          # the device came from the environment: say so
                raise BackendError(f"GLPIPE_EGL_DEVICE={dev} selects an EGL device, and backend {name!r} "
                                   f"uses none; unset GLPIPE_EGL_DEVICE to render with {name}, or use "
                                   "backend 'egl' (or 'gl')")
            raise BackendError(f"device {dev} selects an EGL device, and backend {name!r} uses none; "
                               "use backend 'egl' (or 'gl') with a device, or drop the device")
        return _shared("egl" if dev == 0 else f"egl:{dev}", lambda: create_context("egl", device=dev))
    if name is not None:
        return _shared(name, lambda: create_context(name))
    ctx = _contexts.get(_chosen[0]) if _chosen[0] else None
    if _live(ctx):
        return ctx
    _refuse_after_fork()        # not a reason to try the next backend
    with _create_lock[0]:
        failed = []
        for step in FALLBACK_CHAIN:
            ctx = _contexts.get(step)
            if not _live(ctx):
                try:
                    ctx = _create(step)
                except Exception as e:      # BackendError, or glcontext's plain Exception
                    failed.append((step, (str(e) if isinstance(e, BackendError)
                                          else f"{type(e).__name__}: {e}").splitlines()[0]))
                    continue
                _contexts[step] = ctx
                _validate_with(ctx)
            ctx.fallback = failed
            _chosen[0] = step
            if failed:
                print(f"glpipe: notice: rendering with {step} ({ctx.renderer}): "
                      + "; ".join(f"{n} failed: {why}" for n, why in failed)
                      + "; set GLPIPE_BACKEND to choose a backend", file=sys.stderr)
            return ctx
        detail = "; ".join(f"{n}: {why}" for n, why in failed)
        raise BackendError(no_backend_message(FALLBACK_CHAIN[0], f"every backend failed ({detail})"))


def _usable(ctx: GLContext) -> bool:
    # An EGL context left current (make_current() without release_current()) by a thread
    # that has ended can never be made current again: EGL keeps it bound to that thread
    # (Mesa src/egl/main/eglcontext.c, _eglCheckMakeCurrent: EGL_BAD_ACCESS when
    # ctx->Binding is another thread). Abandon it for a new one; OSMesa has no such rule.
    t = ctx.bound_thread
    return t is None or t.is_alive() or ctx.backend == "osmesa"


def _refuse_after_fork() -> None:
    if _inherited_gl[0]:
        raise BackendError("this process was forked from one that had already started OpenGL; "
                           "Mesa's driver threads do not survive fork(), so a GL context here would "
                           "hang. Start workers with multiprocessing's 'spawn' or 'forkserver' method "
                           "(glpipe batch does), or fork before the first GL render")


def _create(name: str, device: int | None = None) -> GLContext:
    """A new context for the backend ``name``, unbound; raises what the library raised."""
    _refuse_after_fork()
    here = getattr(_tls, "current", None)
    if here is not None:
        here._unbind()      # creating a context makes it current: leave this thread's dispatch clean
    try:
        with _create_lock[0]:
            if name == "egl":
                ctx = _egl(device)
            else:
                ctx = {"egl-surfaceless": _egl_surfaceless, "osmesa": _osmesa}[name]()
        _tls.current = ctx
        ctx._unbind()           # bound only while a render (or make_current) uses it
    finally:
        if here is not None:
            with contextlib.suppress(BackendError):
                here._bind()
    return ctx


def create_context(backend: str | None = None, device: int | None = None) -> GLContext:
    """A new context of its own for ``backend``, not the process's shared one: pass it to
    ``glpipe.gl.renderer.render(..., context=)``; ``release()`` it when done."""
    name = resolve_backend(backend)
    if device is not None and name != "egl":
        raise BackendError(f"device {device} selects an EGL device, and backend {name!r} uses none")
    try:
        return _create(name, device)
    except BackendError as e:
        if _inherited_gl[0] or "does not exist: found" in str(e):
            raise
        raise BackendError(no_backend_message(name, str(e))) from None
    except Exception as e:  # moderngl/glcontext raise plain Exceptions
        raise BackendError(no_backend_message(name, f"{type(e).__name__}: {e}")) from None


def no_backend_message(name: str, detail: str) -> str:
    missing = _missing_libraries()
    other = "egl" if name == "osmesa" else "osmesa"
    lines = [f"cannot create a headless OpenGL 3.3 context with the {name} backend: {detail}"]
    if missing:
        lines.append("missing libraries: " + ", ".join(missing))
    steering = [f"{v}={os.environ[v]!r}" for v in MESA_ENV_VARS if v in os.environ]
    if steering:
        lines.append("these environment variables steer Mesa and may be the cause: "
                     + ", ".join(steering) + "; unset them and try again")
    lines.append(f"install Mesa's headless GL: {APT_HINT}")
    lines.append(f"or try the other backend: GLPIPE_BACKEND={other}, or backend='reference' for the "
                 "NumPy renderer")
    return "\n".join(lines)


def clear_error(backend: str | None = None) -> None:
    """Drop a GL error left on this process's context for ``backend`` (a failed compile
    leaves one, which the renderer would refuse to start over); nothing if there is none."""
    ctx = _contexts.get(resolve_backend(backend))
    if ctx is not None and ctx.pid == os.getpid():
        with ctx.bound():
            ctx.ctx.error


def release_all() -> None:
    """Release the process's contexts (a later render creates new ones)."""
    for name in list(_contexts):
        ctx = _contexts.pop(name)
        if ctx.pid == os.getpid() and _usable(ctx):
            ctx.release()
    _chosen[0] = None
