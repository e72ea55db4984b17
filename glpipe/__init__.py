"""glpipe: the classic lighting/shading/depth/texture pipeline in GLSL on a headless
OpenGL context, beside a pure-NumPy reference that matches it pixel for pixel.

    scene = glpipe.load_scene("examples/red_in_green.toml")
    frame = glpipe.render(scene, width=512, height=512, backend="gl")   # or "reference"

Importing glpipe does not import OpenGL; the GL path is loaded on the first GL render.
"""
from __future__ import annotations

from glpipe.errors import (BackendError, GlpipeError, MeshError, OutOfMemoryError, SceneError, ShaderError,
                           UsageError)
from glpipe.frame import PASSES, Frame
from glpipe.request import BACKEND_NAMES, MSAA_DEPTH, RenderRequest
from glpipe.scene.model import Camera, Light, Material, MATERIAL_PRESETS, Mesh, Object, Scene, Texture
from glpipe.scene import primitives

__version__ = "0.1.0"


def render(scene: Scene, width: int | None = None, height: int | None = None,
           backend: str = "gl", shaders=None, depth_only: bool = False,
           camera: Camera | None = None, passes=(), samples: int | None = None,
           device: int | None = None, msaa_depth: str = "center") -> Frame:
    """Render ``scene`` at width x height (default: the scene's size).

    backend: "gl" (EGL unless $GLPIPE_BACKEND says "osmesa"), "egl", "osmesa", or
    "reference" (the NumPy renderer). ``shaders`` is a directory of GLSL files to use
    instead of the shipped ones (with "reference", its vertex and fragment stages are the CPU
    model of those shaders, glpipe.reference.glsl). ``depth_only`` writes no colour.
    ``camera`` renders the scene through that camera instead of its own (scenes are
    immutable: this is ``dataclasses.replace(scene, camera=camera)``, so meshes and
    textures the renderer holds for the scene's objects are reused); a camera with
    intrinsics brings its image size (``Camera.from_intrinsics``).
    ``passes``: any of "object_id", "face_id", "normal", "texcoord" (``glpipe.frame.PASSES``),
    drawn in the same render and returned as the frame's fields of those names.
    ``samples``: multisample anti-aliasing, 1, 2 or 4 samples per pixel (None: the scene's ``samples``, 1 by default);
    the colour is resolved; passes are never anti-aliased: with ``samples`` > 1 they come from a
    single-sample render of the same scene, at the pixel centres. ``msaa_depth`` says what
    ``frame.depth`` holds with ``samples`` > 1: "center" (default) the depth at the pixel centre,
    the point the passes describe; "nearest" the nearest of the pixel's samples; "sample0" sample 0's
    (a depth blit's, as pyrender gives it). ``device`` renders on
    that EGL device (``glpipe doctor`` lists them; default $GLPIPE_EGL_DEVICE, else the
    first device that works), GL backends only.

    The options become one checked ``glpipe.RenderRequest``, which ``render_request`` draws.
    """
    request = RenderRequest(scene, width, height, camera=camera, backend=backend, passes=passes, samples=samples,
                            shaders=shaders, depth_only=depth_only, device=device, msaa_depth=msaa_depth)
    try:
        return _draw(request)
    except MemoryError as e:
        _out_of_memory(e, request)


def render_request(request: RenderRequest) -> Frame:
    """Render a ``glpipe.RenderRequest`` (what ``render`` builds from its arguments) on its backend."""
    if not isinstance(request, RenderRequest):
        raise UsageError(f"render_request: request must be a glpipe.RenderRequest, got {type(request).__name__}")
    try:
        return _draw(request)
    except MemoryError as e:
        _out_of_memory(e, request)


def render_views(scene: Scene, cameras, width: int | None = None, height: int | None = None,
                 backend: str = "gl", shaders=None, depth_only: bool = False,
                 device: int | None = None, passes=(), samples: int | None = None,
                 msaa_depth: str = "center") -> list[Frame]:
    """Render ``scene`` once per camera of ``cameras`` (an iterable of ``glpipe.Camera``):
    a list of Frames, the i-th identical to ``render(scene, camera=cameras[i], ...)`` with the
    same options (``passes``, ``samples``, ``msaa_depth`` included).

    On GL the meshes, textures and compiled programs are uploaded once and only the
    view-dependent uniforms change between views; the context is held for the whole list
    (thread-safe: renders from other threads wait for it). The reference renders each view.
    Stack them yourself where one array is wanted: ``np.stack([f.color for f in frames])``.
    """
    if not isinstance(scene, Scene):
        raise SceneError(f"render_views: scene must be a glpipe.Scene, got {type(scene).__name__}")
    cameras = list(cameras)
    for i, cam in enumerate(cameras):
        if not isinstance(cam, Camera):
            raise SceneError(f"render_views: cameras[{i}] must be a glpipe.Camera, got {type(cam).__name__}")
    request = RenderRequest(scene, width, height, backend=backend, passes=passes, samples=samples, shaders=shaders,
                            depth_only=depth_only, device=device, msaa_depth=msaa_depth, caller="render_views")
    try:
        if request.backend == "reference":
            from glpipe.reference.render import render_request as reference_render
            return [reference_render(request.with_camera(cam)) for cam in cameras]
        from glpipe.gl.renderer import render_views_request
        return render_views_request(request, cameras)
    except MemoryError as e:
        _out_of_memory(e, request)


def _out_of_memory(e: MemoryError, request: RenderRequest):
    """Called in the except clause of a MemoryError: re-raise it as one line saying what to do."""
    if isinstance(e, GlpipeError):
        raise e
    # NumPy's _ArrayMemoryError or the GL upload's MemoryError under a memory limit
    # (ulimit -v, a container): say which render and what to do, not where it broke
    raise OutOfMemoryError(f"{request.scene.name or 'scene'}: out of memory rendering "
                           f"{request.width}x{request.height} with backend {request.backend!r}; render at a "
                           "smaller size or give the process more memory") from e


def _draw(request: RenderRequest) -> Frame:
    if request.backend == "reference":
        from glpipe.reference.render import render_request as reference_render
        return reference_render(request)
    gl_render = _gl_render[0]
    if gl_render is None:       # the GL path is imported on the first GL render
        from glpipe.gl.renderer import render_request as gl_render
        _gl_render[0] = gl_render
    return gl_render(request)


_gl_render: list = [None]


def probe(scene: Scene, x: int, y: int, width: int | None = None, height: int | None = None, shaders=None):
    """What the shaders computed at pixel (x, y) (row 0 = top): the fragment that won the depth
    test there, run through the reference's CPU model of the shaders in use (``shaders``: a
    directory; None: $GLPIPE_SHADERS, else the shipped ones). Returns a
    ``glpipe.tools.probe.ProbeResult``: its inputs, every named local and intermediate with its
    source line (``.rows``, ``.value(name)``), its colour, and the vertex shader's outputs at the
    triangle's corners (``.corners``); ``print(result.format())`` lists them. SceneError where
    nothing is drawn. ``glpipe.tools.probe.probe_variable`` gives one variable over the image."""
    from glpipe.tools.probe import probe as _probe
    return _probe(scene, x, y, width, height, shaders)


def load_scene(path) -> Scene:
    """Load a TOML scene file (docs/scene-format.md lists every key)."""
    from glpipe.formats.scenefile import load_scene as _load
    return _load(path)


def compare(a: Frame, b, mode: str | None = None, scene=None, shaders=None, **policy):
    """Compare a frame with what it should be, pixel by pixel.

    mode "exact": ``b`` is a Frame (the reference's render), compared under the policy of
    ``glpipe.testing.comparison.compare_frames``; "conformance": ``b`` is the allowed set
    (``glpipe.testing.conformance.allowed_for(scene, a)``) or the Scene itself, and every
    pixel of ``a`` must lie in it (``glpipe.testing.conformance.check``). None: conformance
    when ``b`` is an allowed set or a Scene, else exact for llvmpipe (``a.renderer``) and
    conformance, which then needs the scene, for any other renderer. Conformance mode's
    options (``policy``): ``subpixel_bits`` (default: the frame's driver's GL_SUBPIXEL_BITS,
    ``a.subpixel_bits``, or the GL minimum 4 where it is unknown), and for multisampled
    frames ``sample_positions``, ``resolve`` and ``shading_position``
    (``glpipe.reference.conformance.allowed``); ``shaders``: the shader directory ``a`` was
    rendered with, whose interval execution gives the colour intervals.

    Driver defects (``glpipe.reference.conformance.DRIVER_DEFECTS``): pixels a known defect of
    ``a.renderer`` explains are reported as the driver's, with the reason, and not counted, in
    conformance mode always and in exact mode when ``scene`` (the scene both render; ``shaders``
    the directory ``b`` was rendered with, None for $GLPIPE_SHADERS or the shipped ones) is given."""
    from glpipe.testing import conformance
    if not isinstance(a, Frame):
        raise UsageError(f"compare: the first argument is the frame to check (a glpipe.Frame from "
                         f"glpipe.render), got {type(a).__name__}")
    if not isinstance(b, (Frame, conformance.Allowed, Scene)):
        raise UsageError(f"compare: the second argument is what the frame should be: a glpipe.Frame "
                         f"(mode='exact'), or the Scene or its allowed set (mode='conformance'), got "
                         f"{type(b).__name__}; to compare image files use `glpipe compare A.png B.png`")
    if mode is None:
        mode = ("conformance" if isinstance(b, (conformance.Allowed, Scene))
                else conformance.default_mode(a))
    conformance.check_mode(mode, "compare")
    if mode == "conformance":
        if isinstance(b, Frame):
            raise UsageError(f"compare: conformance mode (the default for {a.renderer or 'this renderer'}) "
                             "checks against what the specification allows, not a frame: pass the scene "
                             "(glpipe.compare(frame, scene)) or mode='exact'")
        return conformance.check(a, b, shaders=shaders, **policy)
    from glpipe.testing.comparison import compare_frames
    return compare_frames(a, b, scene=scene, shaders=shaders, **policy)


__all__ = ["render", "render_request", "RenderRequest", "render_views", "probe", "load_scene", "compare", "Frame", "Scene", "Object", "Mesh", "Material", "Texture",
           "Light", "Camera", "MATERIAL_PRESETS", "primitives", "GlpipeError", "SceneError",
           "MeshError", "ShaderError", "BackendError", "UsageError", "OutOfMemoryError"]
