"""Vertex stage: modelview, normal transform, projection; then perspective division and
the viewport transform. Float32 throughout, in the order the driver evaluates it.

A GLSL ``mat4 * vec4`` compiles on llvmpipe to ``col0*x + col1*y + col2*z + col3*w``,
each product and each sum rounded to float32 with no fused multiply-add; checked
bit-for-bit against transform feedback (tests/test_reference_stages.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import driver

F32 = np.float32


def mat_vec(m: np.ndarray, v: np.ndarray, w_one: bool = False) -> np.ndarray:
    """Rows of ``v`` (n, k) transformed by float32 matrix ``m`` (r, k) the way GLSL does it.
    w_one: ``v`` is (n, k - 1), points with a last component of 1 (whose product with the
    last column is that column, exactly)."""
    m = m.astype(F32, copy=False)
    v = v.astype(F32, copy=False)
    # component-major: each product is a whole column, the rows stay in memory order
    out = m[:, 0, None] * v[:, 0]
    tmp = np.empty_like(out)
    for k in range(1, m.shape[1]):
        if w_one and k == m.shape[1] - 1:
            out += m[:, k, None]
        else:
            out += np.multiply(m[:, k, None], v[:, k], out=tmp)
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
    pos_eye4 = mat_vec(modelview, pos_object, w_one=True)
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
    pos_clip = np.asarray(pos_clip)
    # written component by component into one C-ordered array: the set-up gathers whole
    # rows of it
    out = np.empty(pos_clip.shape[:-1] + (4,), F32)
    separate = made is not None and np.any(made)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        oow = (F32(1.0) / pos_clip[..., 3]).astype(F32, copy=False)
        for j, half in enumerate((width / 2.0, height / 2.0, 0.5)):
            s = F32(half)               # the scale and the offset
            ndc = (pos_clip[..., j] * oow).astype(F32, copy=False)
            if not driver.current().fused:
                # llvm.fmuladd as a multiply and an add, where the CPU has no FMA3 (reference/driver.py)
                out[..., j] = ndc * s + s
                continue
            fused = np.multiply(ndc, float(s), dtype=np.float64)
            fused += float(s)           # exact product, one rounding of the sum, to float32 below
            if separate:
                fused = np.where(np.asarray(made), (ndc * s + s).astype(F32), fused)
            out[..., j] = fused
        out[..., 3] = oow
    return out
