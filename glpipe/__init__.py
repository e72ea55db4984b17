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
from glpipe.frame import Frame
from glpipe.scene.model import Camera, Light, Material, MATERIAL_PRESETS, Mesh, Object, Scene, Texture
from glpipe.scene import primitives

__version__ = "0.1.0"

BACKEND_NAMES = ("gl", "egl", "osmesa", "reference")


def render(scene: Scene, width: int | None = None, height: int | None = None,
           backend: str = "gl", shaders=None, depth_only: bool = False,
           camera: Camera | None = None) -> Frame:
    """Render ``scene`` at width x height (default: the scene's size).

    backend: "gl" (EGL unless $GLPIPE_BACKEND says "osmesa"), "egl", "osmesa", or
    "reference" (the NumPy renderer). ``shaders`` is a directory of GLSL files to use
    instead of the shipped ones (with "reference", its vertex and fragment stages are the CPU
    model of those shaders, glpipe.reference.glsl). ``depth_only`` writes no colour.
    ``camera`` renders the scene through that camera instead of its own (scenes are
    immutable: this is ``dataclasses.replace(scene, camera=camera)``, so meshes and
    textures the renderer holds for the scene's objects are reused).
    """
    if camera is not None:
        if not isinstance(camera, Camera):
            raise SceneError(f"render: camera must be a glpipe.Camera, got {type(camera).__name__}")
        if not isinstance(scene, Scene):
            raise SceneError(f"render: scene must be a glpipe.Scene, got {type(scene).__name__}")
        scene = dataclasses.replace(scene, camera=camera)
    if backend not in BACKEND_NAMES:
        raise BackendError(f"unknown backend {backend!r}; use one of {', '.join(BACKEND_NAMES)}")
    try:
        if backend == "reference":
            from glpipe import reference
            return reference.render(scene, width, height, depth_only=depth_only, shaders=shaders)
        from glpipe.gl.renderer import render as gl_render
        return gl_render(scene, width, height, backend=None if backend == "gl" else backend,
                         shaders=shaders, depth_only=depth_only)
    except MemoryError as e:
        if isinstance(e, GlpipeError):
            raise
        # NumPy's _ArrayMemoryError or the GL upload's MemoryError under a memory limit
        # (ulimit -v, a container): say which render and what to do, not where it broke
        w, h = width or getattr(scene, "width", "?"), height or getattr(scene, "height", "?")
        raise OutOfMemoryError(f"{getattr(scene, 'name', None) or 'scene'}: out of memory rendering "
                               f"{w}x{h} with backend {backend!r}; render at a smaller size or "
                               "give the process more memory") from e


def load_scene(path) -> Scene:
    """Load a TOML scene file (see the README for the schema)."""
    from glpipe.formats.scenefile import load_scene as _load
    return _load(path)


def compare(a: Frame, b: Frame, **policy):
    """Compare two frames pixel by pixel; see ``glpipe.testing.comparison.compare_frames``."""
    from glpipe.testing.comparison import compare_frames
    return compare_frames(a, b, **policy)


__all__ = ["render", "load_scene", "compare", "Frame", "Scene", "Object", "Mesh", "Material", "Texture",
           "Light", "Camera", "MATERIAL_PRESETS", "primitives", "GlpipeError", "SceneError",
           "MeshError", "ShaderError", "BackendError", "UsageError", "OutOfMemoryError"]
