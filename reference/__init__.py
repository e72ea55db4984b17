"""The glpipe reference renderer: the classic pipeline in vectorised NumPy, one module
per stage, reproducing the GL driver's rules so its images can be compared pixel by
pixel with the GLSL path. Imports nothing from OpenGL.

Stages, in order: transform (modelview, M^-T normals, projection), lighting, clip,
transform.viewport_transform (perspective division, viewport), rasterize (set-up and
coverage), interpolate, depth, shade, output.

``render(scene, width=None, height=None) -> glpipe.Frame`` has the GL path's signature.
"""
from .render import render, RENDERER

__all__ = ["render", "RENDERER"]
