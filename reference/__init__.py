"""The glpipe reference renderer: the classic pipeline in vectorised NumPy, one module
per stage, reproducing the GL driver's rules so its images can be compared pixel by
pixel with the GLSL path. Imports nothing from OpenGL.

Stages, in order: transform (modelview, M^-T normals, projection), lighting, clip,
transform.viewport_transform (perspective division, viewport), rasterize (set-up and
coverage), interpolate, depth, shade, output.

``render(scene, width=None, height=None) -> glpipe.Frame`` has the GL path's signature.

It is imported as ``glpipe.reference``: the folder sits at the top of the repository and is
shipped inside glpipe (``glpipe/reference`` links to it), so a user's own ``reference``
module can never shadow it.
"""
if __name__ != "glpipe.reference":
    # Imported a second time under another name, its module-level state (caches) would be a
    # second copy; say where it lives instead.
    raise ImportError(f"import the reference renderer as glpipe.reference, not {__name__!r}")

from .render import render, RENDERER

__all__ = ["render", "RENDERER"]
