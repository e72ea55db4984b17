"""Vertex stage: modelview, normal transform, projection; then perspective division and
the viewport transform. Float32 throughout, in the order the driver evaluates it.

A GLSL ``mat4 * vec4`` compiles on llvmpipe to ``col0*x + col1*y + col2*z + col3*w``,
each product and each sum rounded to float32 with no fused multiply-add; checked
bit-for-bit against transform feedback (tests/test_reference_stages.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

F32 = np.float32


def mat_vec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (n, k) transformed by float32 matrix ``m`` (r, k) the way GLSL does it."""
    m = m.astype(F32, copy=False)
    v = v.astype(F32, copy=False)
    # component-major: each product is a whole column, the rows stay in memory order
    out = m[:, 0, None] * v[:, 0]
    for k in range(1, m.shape[1]):
        out = out + m[:, k, None] * v[:, k]
    return out.T


@dataclass(frozen=True)
class Vertices:
    """Vertex-stage outputs for one object, one row per distinct vertex
    (glpipe.scene.geometry.vertex_input).

    pos_eye:    (n, 3) float32 eye-space position
    normal_eye: (n, 3) float32 eye-space normal, not normalised (the lighting does it)
    pos_clip:   (n, 4) float32 clip-space position
    """

    pos_eye: np.ndarray
    normal_eye: np.ndarray
    pos_clip: np.ndarray


def vertex_stage(pos_object: np.ndarray, normal_object: np.ndarray, modelview: np.ndarray,
                 projection: np.ndarray, normal_matrix: np.ndarray) -> Vertices:
    """Object-space vertices -> eye space (positions, M^-T normals) and clip space."""
    ones = np.ones((len(pos_object), 1), F32)
    pos_eye4 = mat_vec(modelview, np.hstack([pos_object.astype(F32), ones]))
    pos_clip = mat_vec(projection, pos_eye4)
    normal_eye = mat_vec(normal_matrix, normal_object)
    return Vertices(pos_eye4[:, :3], normal_eye, pos_clip)


def viewport_transform(pos_clip: np.ndarray, width: int, height: int, made=None) -> np.ndarray:
    """Clip -> window: perspective division then the viewport transform.

    Returns (..., 4) float32 [x_window, y_window, z_window, 1/w_clip], y up, pixel
    centres at +0.5, depth range [0, 1]. The driver computes 1/w once and multiplies;
    a vertex from the vertex shader is then scaled and offset with one fused
    multiply-add, a vertex made by clipping (``made`` True) with a multiply and an add.
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        oow = (F32(1.0) / pos_clip[..., 3]).astype(F32)
        scale = np.array([width / 2.0, height / 2.0, 0.5], F32)
        offset = np.array([width / 2.0, height / 2.0, 0.5], F32)
        ndc = (pos_clip[..., :3] * oow[..., None]).astype(F32)
        fused = (ndc.astype(np.float64) * scale + offset).astype(F32)
        if made is not None and np.any(made):
            separate = (ndc * scale + offset).astype(F32)
            fused = np.where(np.asarray(made)[..., None], separate, fused)
    return np.concatenate([fused, oow[..., None]], axis=-1).astype(F32)
