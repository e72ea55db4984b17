"""glpipe: the classic lighting/shading/depth/texture pipeline in GLSL on a headless
OpenGL context, beside a pure-NumPy reference that matches it pixel for pixel.

    scene = glpipe.load_scene("examples/red_in_green.toml")
    frame = glpipe.render(scene, width=512, height=512, backend="gl")   # or "reference"

Importing glpipe does not import OpenGL; the GL path is loaded on the first GL render.
"""
from __future__ import annotations

import dataclasses

from glpipe.errors import (BackendError, GlpipeError, MeshError, OutOfMemoryError, SceneError, ShaderError,
                           UsageError)
from glpipe.frame import PASSES, Frame
from glpipe.scene.model import Camera, Light, Material, MATERIAL_PRESETS, Mesh, Object, Scene, Texture
from glpipe.scene import primitives

__version__ = "0.1.0"

BACKEND_NAMES = ("gl", "egl", "egl-surfaceless", "osmesa", "reference")


def render(scene: Scene, width: int | None = None, height: int | None = None,
           backend: str = "gl", shaders=None, depth_only: bool = False,
           camera: Camera | None = None, passes=(), samples: int | None = None,
           device: int | None = None) -> Frame:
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
    the colour is resolved, ``frame.depth`` is sample 0's; passes are never
    anti-aliased: with ``samples`` > 1 they come from a single-sample render of the same scene.
    ``device`` renders on
    that EGL device (``glpipe doctor`` lists them; default $GLPIPE_EGL_DEVICE, else the
    first device that works), GL backends only.
    """
    gl_render = _gl_render[0]
    if gl_render is not None and backend == "gl" and camera is None and samples is None and not passes:
        # the common call, once the GL path is loaded: what the lines below would do, in one call
        try:
            return gl_render(scene, width, height, None, shaders, depth_only, None, (), None, device)
        except MemoryError as e:
            _out_of_memory(e, scene, width, height, backend)
    if camera is not None:
        if not isinstance(camera, Camera):
            raise SceneError(f"render: camera must be a glpipe.Camera, got {type(camera).__name__}")
        if not isinstance(scene, Scene):
            raise SceneError(f"render: scene must be a glpipe.Scene, got {type(scene).__name__}")
        # a camera with intrinsics brings its image size (K is in that image's pixels)
        size = {"width": None, "height": None} if camera.intrinsics_size else {}
        scene = dataclasses.replace(scene, camera=camera, **size)
    if samples is not None:
        from glpipe.scene.model import check_samples
        samples = check_samples(samples, "render: samples")
    _check_backend(backend, device)
    try:
        if passes and (samples if samples is not None else scene.samples) > 1:
            # passes are never anti-aliased: they come from a single-sample render
            frame = _draw(scene, width, height, backend, shaders, depth_only, (), samples, device)
            ids = _draw(scene, width, height, backend, shaders, False, passes, 1, device)
            return dataclasses.replace(frame, **{p: getattr(ids, p) for p in PASSES})
        return _draw(scene, width, height, backend, shaders, depth_only, passes, samples, device)
    except MemoryError as e:
        _out_of_memory(e, scene, width, height, backend)


def render_views(scene: Scene, cameras, width: int | None = None, height: int | None = None,
                 backend: str = "gl", shaders=None, depth_only: bool = False,
                 device: int | None = None) -> list[Frame]:
    """Render ``scene`` once per camera of ``cameras`` (an iterable of ``glpipe.Camera``):
    a list of Frames, the i-th identical to ``render(scene, camera=cameras[i], ...)``.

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
    _check_backend(backend, device)
    try:
        if backend == "reference":
            from glpipe import reference
            return [reference.render(dataclasses.replace(scene, camera=cam), width, height,
                                     depth_only=depth_only, shaders=shaders) for cam in cameras]
        from glpipe.gl.renderer import render_views as gl_views
        return gl_views(scene, cameras, width, height, backend=None if backend == "gl" else backend,
                        shaders=shaders, depth_only=depth_only, device=device)
    except MemoryError as e:
        _out_of_memory(e, scene, width, height, backend)


def _check_backend(backend, device) -> None:
    if backend not in BACKEND_NAMES:
        raise BackendError(f"unknown backend {backend!r}; use one of {', '.join(BACKEND_NAMES)}")
    if device is not None and backend == "reference":
        raise BackendError(f"device={device!r} selects an EGL device, and backend 'reference' uses none; "
                           "drop device= or use backend='gl'")


def _out_of_memory(e: MemoryError, scene, width, height, backend):
    """Called in the except clause of a MemoryError: re-raise it as one line saying what to do."""
    if isinstance(e, GlpipeError):
        raise e
    # NumPy's _ArrayMemoryError or the GL upload's MemoryError under a memory limit
    # (ulimit -v, a container): say which render and what to do, not where it broke
    w, h = width or getattr(scene, "width", "?"), height or getattr(scene, "height", "?")
    raise OutOfMemoryError(f"{getattr(scene, 'name', None) or 'scene'}: out of memory rendering "
                           f"{w}x{h} with backend {backend!r}; render at a smaller size or "
                           "give the process more memory") from e


def _draw(scene, width, height, backend, shaders, depth_only, passes, samples, device=None) -> Frame:
    if backend == "reference":
        from glpipe import reference
        return reference.render(scene, width, height, depth_only=depth_only, passes=passes, samples=samples,
                                shaders=shaders)
    gl_render = _gl_render[0]
    if gl_render is None:       # the GL path is imported on the first GL render
        from glpipe.gl.renderer import render as gl_render
        _gl_render[0] = gl_render
    # positional: render(scene, width, height, backend, shaders, depth_only, context, passes, samples, device)
    return gl_render(scene, width, height, None if backend == "gl" else backend, shaders, depth_only, None,
                     passes, samples, device)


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


__all__ = ["render", "render_views", "probe", "load_scene", "compare", "Frame", "Scene", "Object", "Mesh", "Material", "Texture",
           "Light", "Camera", "MATERIAL_PRESETS", "primitives", "GlpipeError", "SceneError",
           "MeshError", "ShaderError", "BackendError", "UsageError", "OutOfMemoryError"]
