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


def normal_matrix(modelview: np.ndarray) -> np.ndarray:
    """M^-T of the modelview's upper 3x3: keeps normals perpendicular under non-uniform scale."""
    return np.linalg.inv(modelview[:3, :3]).T


def linear_depth(depth_window, near: float, far: float):
    """Invert the pseudodepth: window depth in [0, 1] -> positive eye-space distance -z_eye.

    ``depth_window`` = 1 (nothing drawn) maps to ``far``.
    """
    d = np.asarray(depth_window, dtype=np.float64)
    z_ndc = 2.0 * d - 1.0
    return (2.0 * far * near) / ((far + near) - z_ndc * (far - near))
