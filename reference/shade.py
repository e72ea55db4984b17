"""Shading models: which values reach the fragment and how the colour is made.

* flat:    lit per vertex; every fragment takes the colour of the triangle's first
           (provoking) vertex — GLSL ``flat`` with the first-vertex convention.
* gouraud: lit per vertex; the colours are interpolated (perspective-correct, or
           screen-linear with ``interpolation = "linear"``).
* phong:   eye-space position and normal interpolated; lit per fragment.
Two-sided lighting lights back faces with the normal reversed.
"""
from __future__ import annotations

import numpy as np

from glpipe.prepare import DrawCall, Prepared

from . import lighting
from .interpolate import interpolate  # noqa: F401  (re-used by render)

F32 = np.float32


def vertex_values(draw: DrawCall, prep: Prepared, pos_eye, normal_eye) -> np.ndarray:
    """Per-corner values (n, K) the vertex shader hands on for this object's shading."""
    obj = draw.obj
    if obj.shading == "phong":
        return np.hstack([pos_eye, normal_eye]).astype(F32)
    front = lighting.phong_lighting(pos_eye, normal_eye, obj.material, prep.lights, prep.global_ambient)
    if obj.two_sided:
        back = lighting.phong_lighting(pos_eye, -normal_eye, obj.material, prep.lights, prep.global_ambient)
    else:
        back = front
    return np.hstack([front, back]).astype(F32)


def fragment_colors(draw: DrawCall, prep: Prepared, window, values, front, tri, x, y) -> np.ndarray:
    """Colours (n, 3) of visible fragments (tri, x, y) of set-up triangles.

    window (T, 3, 4) and values (T, 3, K) are in set-up corner order; front (T,) bool.
    """
    obj = draw.obj
    facing = front[tri]
    if obj.shading == "flat":
        v = values[tri, 0]                      # corner 0 is the provoking vertex
    else:
        v = interpolate(window, values, tri, x, y, perspective=obj.interpolation == "perspective")
    if obj.shading == "phong":
        normal = v[:, 3:6]
        if obj.two_sided:
            normal = np.where(facing[:, None], normal, -normal)
        return lighting.phong_lighting(v[:, 0:3], normal, obj.material, prep.lights, prep.global_ambient)
    return np.where(facing[:, None], v[:, 0:3], v[:, 3:6])
