"""One description of a render: ``RenderRequest``, built and checked once where a call enters
(``glpipe.render``, ``glpipe.render_views``, the backends' own ``render``) and taken as it is
by every layer below and by both backends (``glpipe.gl.renderer.render_request``,
``glpipe.reference.render.render_request``). An option added later touches this dataclass,
its check and the backends that draw it.

Imports nothing from OpenGL: the reference and the scene model use it too.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

from glpipe.errors import BackendError, SceneError, UsageError
from glpipe.frame import PASSES, Frame, check_passes
from glpipe.scene import blending
from glpipe.scene.model import MAX_IMAGE_SIDE, Camera, Scene, check_samples, check_size

BACKEND_NAMES = ("gl", "egl", "egl-surfaceless", "osmesa", "reference")
# What frame.depth holds when samples > 1 (RenderRequest.msaa_depth).
MSAA_DEPTH = ("center", "nearest", "sample0")


@dataclass(frozen=True, eq=False, init=False)
class RenderRequest:
    """Everything one render draws, checked: build it with keyword arguments, as
    ``glpipe.render`` takes them (``RenderRequest(scene, width=64, passes=("object_id",))``);
    a bad value raises the glpipe error ``glpipe.render`` raises for it. Frozen: derive
    another with ``dataclasses.replace(request, camera=...)``, which checks it again.
    Compared by identity (``eq=False``): its scene holds NumPy arrays."""

    scene: Scene
    """The scene drawn (``glpipe.Scene``). Where ``camera`` is given, the request holds
    ``dataclasses.replace(scene, camera=camera)`` here (and, for a camera with intrinsics,
    the scene's size cleared so the camera's image size is used)."""
    width: int | None = None
    """Image width in pixels; None: the scene's (``Scene.width``, or its camera's intrinsics
    size). After the check: the resolved int."""
    height: int | None = None
    """Image height in pixels; None: the scene's. After the check: the resolved int."""
    camera: Camera | None = None
    """A ``glpipe.Camera`` to render through instead of the scene's own; None: the scene's.
    Already applied to ``scene``; kept to say what was asked."""
    backend: str = "gl"
    """"gl" (EGL unless $GLPIPE_BACKEND says otherwise), "egl", "egl-surfaceless", "osmesa",
    or "reference" (the NumPy renderer); one of ``BACKEND_NAMES``."""
    passes: tuple = ()
    """Per-pixel outputs drawn with the colour: any of ``glpipe.frame.PASSES`` ("object_id",
    "face_id", "normal", "texcoord"), or a comma-separated string; after the check a tuple,
    each name once, in the order given. Never anti-aliased: with ``samples`` > 1 they come from
    a single-sample render of the same scene (the pixel centres)."""
    samples: int | None = None
    """Multisample anti-aliasing: 1, 2 or 4 samples per pixel; None: the scene's ``samples``
    (1 unless it says). After the check: the resolved int."""
    shaders: str | os.PathLike | None = None
    """A directory of GLSL files to draw with instead of the shipped ones; None: $GLPIPE_SHADERS,
    else the shipped ones. With "reference", its vertex and fragment stages are the CPU model
    of those shaders (single-sample colour and depth only)."""
    depth_only: bool = False
    """Draw depth only: the colour is the background with alpha 0; no passes."""
    device: int | None = None
    """The EGL device index to render on (``glpipe doctor`` lists them); None:
    $GLPIPE_EGL_DEVICE, else the first that works. GL backends only."""
    msaa_depth: str = "center"
    """What ``frame.depth`` holds when ``samples`` > 1 (one of ``MSAA_DEPTH``; ignored at 1 sample):
    "center" (the default): the depth at the pixel centre, from the single-sample render the
    passes come from, so depth, object ids and the other passes describe the same point;
    "nearest": per pixel the nearest (smallest) depth over the pixel's samples;
    "sample0": sample 0's depth, as a depth blit of the multisample buffer leaves it (what
    pyrender returns), about (-0.125, +0.375) px from the centre on llvmpipe."""
    caller: str = dataclasses.field(default="render", repr=False)
    """The call that built it ("render", "render_views"), named in its error messages."""

    # The check, as __init__ (dataclass(init=False)): a render builds one per call, so it
    # costs what a frame's Python does; the generated frozen __init__ and a __post_init__
    # setting the resolved values took 6.8 us a request here, a 256² frame's 2 %.
    def __init__(self, scene: Scene, width: int | None = None, height: int | None = None,
                 camera: Camera | None = None, backend: str = "gl", passes=(), samples: int | None = None,
                 shaders=None, depth_only: bool = False, device: int | None = None,
                 msaa_depth: str = "center", caller: str = "render"):
        if camera is not None:
            if not isinstance(camera, Camera):
                raise SceneError(f"{caller}: camera must be a glpipe.Camera, got {type(camera).__name__}")
            if not isinstance(scene, Scene):
                raise SceneError(f"{caller}: scene must be a glpipe.Scene, got {type(scene).__name__}")
            if scene.camera is not camera:
                # a camera with intrinsics brings its image size (K is in that image's pixels)
                size = {"width": None, "height": None} if camera.intrinsics_size else {}
                scene = dataclasses.replace(scene, camera=camera, **size)
        elif not isinstance(scene, Scene):
            raise SceneError(f"{caller}: scene must be a glpipe.Scene, got {type(scene).__name__}")
        if samples is not None:
            samples = check_samples(samples, f"{caller}: samples")
        if backend not in BACKEND_NAMES:
            raise BackendError(f"unknown backend {backend!r}; use one of {', '.join(BACKEND_NAMES)}")
        if device is not None and backend == "reference":
            raise BackendError(f"device={device!r} selects an EGL device, and backend 'reference' uses none; "
                               "drop device= or use backend='gl'")
        if msaa_depth != "center" and msaa_depth not in MSAA_DEPTH:
            raise UsageError(f"{caller}: msaa_depth must be one of {', '.join(map(repr, MSAA_DEPTH))} "
                             f"(what frame.depth holds under multisampling), got {msaa_depth!r}")
        passes = check_passes(passes, depth_only) if passes else ()
        if samples is None:
            samples = scene.samples
            if samples != 1:
                samples = check_samples(samples)
        # passes are not defined under a blend (which fragment would an id show): refused here, once
        blending.check_samples(scene, samples, passes)
        w = scene.width if width is None else width
        h = scene.height if height is None else height
        if not (type(w) is int and type(h) is int and 0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE):
            w, h = check_size(w, h)
        # frozen: the fields are set through __dict__, as the generated __init__'s
        # object.__setattr__ would set them
        self.__dict__.update(scene=scene, width=w, height=h, camera=camera, backend=backend, passes=passes,
                             samples=samples, shaders=shaders, depth_only=depth_only is True or bool(depth_only),
                             device=device, msaa_depth=msaa_depth, caller=caller)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    def with_camera(self, camera: Camera) -> "RenderRequest":
        """The same render through ``camera`` (checked as the constructor checks it)."""
        return dataclasses.replace(self, camera=camera)


def draw_with_centres(request: RenderRequest, draw) -> Frame:
    """``request`` drawn by ``draw`` (a backend's one-framebuffer render: ``draw(request)``
    for a single-sample request, or a multisample one with no passes and ``msaa_depth``
    "nearest" or "sample0"). A multisample request with passes, or with ``msaa_depth``
    "center", is two draws: the multisample one gives the colour (and the depth, for
    "nearest" and "sample0"), a single-sample one the passes (and the depth, for "center"),
    both of the same scene at the same size, so the passes and the centre depth describe
    the pixel centres the single-sample rasterizer samples."""
    if request.samples == 1 or (not request.passes and request.msaa_depth != "center"):
        return draw(request)
    centre = request.msaa_depth == "center"
    replace = dataclasses.replace
    frame = draw(replace(request, passes=(), msaa_depth="sample0" if centre else request.msaa_depth))
    # without passes only its depth is used: drawn depth-only, which spares the shading (the
    # depth is the same, tests/test_render_request.py), unless a cut-out's depth depends on
    # the alpha it shades
    cut_out = any(o.alpha_cutoff > 0 for o in request.scene.objects)
    one = draw(replace(request, samples=1,
                       depth_only=request.depth_only or not (request.passes or cut_out)))
    fields = {p: getattr(one, p) for p in PASSES}
    if centre:
        fields["depth"] = one.depth
    timings = dict(frame.timings)
    for stage, t in one.timings.items():
        timings[stage] = timings.get(stage, 0.0) + t
    return replace(frame, timings=timings, msaa_depth=request.msaa_depth, **fields)
