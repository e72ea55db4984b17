"""Matrices shared by both renderers: model, view (look-at) and projection.

Everything is computed in float64 and handed to the renderers as float32, so the
GL path and the reference start from bit-identical matrices. Conventions are
OpenGL's: right-handed eye space looking down -z, clip space with w = -z_eye,
NDC depth in [-1, 1] mapped to window depth [0, 1].
"""
from __future__ import annotations

import math

import numpy as np


def translation(t) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


def scaling(s) -> np.ndarray:
    return np.diag([s[0], s[1], s[2], 1.0])


def rotation_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rotation_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def rotation_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def model_matrix(translate, rotate, scale) -> np.ndarray:
    """Object -> world: scale first, then rotate about x, then y, then z, then translate."""
    r = rotation_z(rotate[2]) @ rotation_y(rotate[1]) @ rotation_x(rotate[0])
    return translation(translate) @ r @ scaling(scale)


def look_at(eye, target, up) -> np.ndarray:
    """World -> eye (gluLookAt): the eye at the origin looking down -z, ``up`` towards +y."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """Eye -> clip (gluPerspective). Pseudodepth d(Pz) = (a*Pz + b)/(-Pz) in NDC."""
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    a = -(far + near) / (far - near)
    b = -2.0 * far * near / (far - near)
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0], [0, 0, a, b], [0, 0, -1.0, 0]])


def intrinsics_projection(fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                          near: float, far: float) -> np.ndarray:
    """Eye -> clip for OpenCV intrinsics (pixels) of a width x height image: an asymmetric
    frustum (glFrustum's third column) when the principal point is off centre.

    OpenCV's pixel (u, v), v counted from the top, has its centre at (u, v); GL's window
    pixel centres sit at +0.5 with y up, so K's (u, v) is window (u + 0.5, height - v - 0.5):
    x_ndc = 2 (u + 0.5) / width - 1 and y_ndc = 1 - 2 (v + 0.5) / height, with
    u = fx X/Z + cx, v = fy Y/Z + cy, and OpenCV's camera (X, Y, Z) = (x, -y, -z) of eye
    space. Depth as ``perspective``.
    """
    a = -(far + near) / (far - near)
    b = -2.0 * far * near / (far - near)
    return np.array([[2.0 * fx / width, 0, 1.0 - 2.0 * (cx + 0.5) / width, 0],
                     [0, 2.0 * fy / height, 2.0 * (cy + 0.5) / height - 1.0, 0],
                     [0, 0, a, b], [0, 0, -1.0, 0]])


def orthographic(height: float, aspect: float, near: float, far: float) -> np.ndarray:
    """Eye -> clip (glOrtho) of a view volume ``height`` high and height x aspect wide,
    centred on the view axis, from ``near`` to ``far`` along -z. Clip w is 1: depth is
    linear in z_eye, z_ndc = (-2 z_eye - (far + near)) / (far - near)."""
    return np.array([[2.0 / (height * aspect), 0, 0, 0], [0, 2.0 / height, 0, 0],
                     [0, 0, -2.0 / (far - near), -(far + near) / (far - near)], [0, 0, 0, 1.0]])


def normal_matrix(modelview: np.ndarray) -> np.ndarray:
    """M^-T of the modelview's upper 3x3, which keeps normals perpendicular under non-uniform
    scale, times the power of two that brings its largest entry into [0.5, 1).

    Only a normal's direction counts (the lighting normalises it), but its length, 1/scale,
    is interpolated per fragment with 1/w: for an object scaled by 5e17 that is ~1e-36 and
    the driver flushes the products below 2^-126 to zero where NumPy keeps them (they
    differed by 5/255). A power of two changes no bit of the normalised normal.
    """
    m = np.linalg.inv(np.asarray(modelview, np.float64)[:3, :3]).T
    _, exponent = np.frexp(np.abs(m).max())
    return np.ldexp(m, -int(exponent))


def linear_depth(depth_window, near: float, far: float, orthographic: bool = False):
    """Invert the pseudodepth: window depth in [0, 1] -> positive eye-space distance -z_eye.

    ``depth_window`` = 1 (nothing drawn) maps to ``far``. ``orthographic``: the depth of
    ``orthographic()``, linear in z_eye, so the distance is near + d (far - near).
    """
    d = np.asarray(depth_window, dtype=np.float64)
    if orthographic:
        return near + d * (far - near)
    z_ndc = 2.0 * d - 1.0
    return (2.0 * far * near) / ((far + near) - z_ndc * (far - near))


# ------------------------------------------------------------ float32 limits
# Both renderers light in float32, and the lighting squares eye-space lengths (normalize,
# length: dot(v, v)): a length above ~2^64 overflows float32 (max ~2^128) when squared, and
# one below ~2^-63 squares into the subnormals the driver flushes to zero while NumPy keeps
# them. Normals are M^-T n, of length between 1/sigma_max and 1/sigma_min of the model's
# 3x3 (its singular values), so sigma must stay within SCALE_LIMIT..1/SCALE_LIMIT; world
# positions (objects' reach, the eye, point lights) within WORLD_LIMIT keep every
# eye-space difference below 2^63 (a light to a vertex: four such terms), whose square fits.
SCALE_LIMIT = 2.0 ** 60
WORLD_LIMIT = 2.0 ** 61
# A 3x3 matrix whose condition number (sigma_max / sigma_min) exceeds ~2^24 / 3 is singular
# at float32 precision: rounding each entry (relative error 2^-24) can move its smallest
# singular value to zero. 2^20 keeps that rounding within 3 * 2^-4 of sigma_min, and keeps
# the float64 inverse behind the normal matrix (error ~cond * 2^-53) far below float32's.
MAX_CONDITION = 2.0 ** 20


def stretch_problem(sigma) -> str | None:
    """Why a model matrix whose 3x3 part has singular values ``sigma`` cannot be used by the
    float32 renderers, in words, or None when it can.

    For model_matrix() the singular values are exactly |scale| (a rotation keeps lengths):
    taken from the scale, not from an SVD, whose float64 result for a condition number
    beyond 2^53 would itself be rounding noise.
    """
    hi, lo = max(abs(float(v)) for v in sigma), min(abs(float(v)) for v in sigma)
    if hi > SCALE_LIMIT or lo < 1.0 / SCALE_LIMIT:
        return (f"has magnitudes from {lo:.3g} to {hi:.3g}; keep them within {1 / SCALE_LIMIT:.3g} to "
                f"{SCALE_LIMIT:.3g} (2^-60 to 2^60): the renderers light in float32, where the "
                "normals (of length 1/scale) or the positions would overflow or vanish when squared")
    if hi / lo > MAX_CONDITION:
        return (f"stretches one axis {hi / lo:.3g} times more than another; keep the ratio within "
                f"{MAX_CONDITION:.3g} (2^20): beyond it the float32 matrices the renderers use are "
                "singular at float32 precision (24 bits); flatten the mesh itself instead")
    return None
