"""Lighting stage: the lecture's Phong model, vectorised over vertices or fragments.

Mirrors ``shaders/lighting.glsl`` term by term, in float32. ``light_terms`` sums the light
arriving at each point,

    A = sum_i atten_i*spot_i*Ia,   D = sum_i atten_i*spot_i*Id*lambert,   S = sum_i atten_i*spot_i*Is*phong^f

with lambert = max(s.m / (|s||m|), 0), h = s_hat + v_hat (the eye at the eye-space origin),
phong = max(h.m / (|h||m|), 0), and the specular term 0 where lambert is 0;
``combine_lighting`` applies the material:

    I = emission + global_ambient*rho_a + A*rho_a + D*rho_d + S*rho_s,  clamped to [0, 1].
"""
from __future__ import annotations

import numpy as np

from glpipe.scene.prepare import Lights
from glpipe.scene.model import Material

F32 = np.float32


# Vectors are handled component-major, (3, n): each arithmetic step then runs over whole
# columns of n values rather than n rows of 3, several times faster in NumPy.

def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, n) x (3, n) -> (n,) float32, summed x, y, z in order like the driver's dot."""
    return (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).astype(F32, copy=False)


def _normalize(v: np.ndarray) -> np.ndarray:
    """(3, n) -> (3, n) unit vectors (NaN for a zero vector, as GLSL's normalize)."""
    n = np.sqrt(_dot(v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (v / n).astype(F32, copy=False)


def light_terms(pos_eye: np.ndarray, normal_eye: np.ndarray, shininess: float, lights: Lights):
    """(n, 3) eye-space positions and normals -> A, D, S: (n, 3) float32 each."""
    p = pos_eye.astype(F32, copy=False).T
    m = _normalize(normal_eye.astype(F32, copy=False).T)
    v = _normalize(-p)
    f = F32(shininess)
    n = p.shape[1]
    A = np.zeros((3, n), F32)
    D = np.zeros((3, n), F32)
    S = np.zeros((3, n), F32)
    for i in range(len(lights)):
        lp = lights.position[i]
        if lp[3] == 0.0:
            s = np.broadcast_to(lp[:3, None], p.shape)
            factor = np.ones(n, F32)
        else:
            s = (lp[:3, None] - p).astype(F32, copy=False)
            d = np.sqrt(_dot(s, s))
            k = lights.attenuation[i]
            factor = (F32(1.0) / (k[0] + k[1] * d + k[2] * d * d)).astype(F32, copy=False)
        s_hat = _normalize(s)
        cos_cut = lights.spot_cos_cutoff[i]
        if cos_cut > -1.0:
            c = _dot(-s_hat, np.broadcast_to(lights.spot_direction[i][:, None], s_hat.shape))
            e = lights.spot_exponent[i]
            spot = np.ones_like(c) if e == 0 else np.power(np.maximum(c, F32(0)), e).astype(F32)
            factor = np.where(c < cos_cut, F32(0), factor * spot).astype(F32)
        lambert = np.maximum(_dot(s_hat, m), F32(0))
        h = (s_hat + v).astype(F32, copy=False)
        h_len = np.sqrt(_dot(h, h))
        with np.errstate(invalid="ignore", divide="ignore"):
            phong = np.where(h_len > 0, np.maximum(_dot(h, m) / h_len, F32(0)), F32(0)).astype(F32)
            spec = np.where(lambert > 0, F32(1) if f == 0 else np.power(phong, f), F32(0)).astype(F32)
        A += factor * lights.ambient[i][:, None]
        D += (factor * lambert) * lights.diffuse[i][:, None]
        S += (factor * spec) * lights.specular[i][:, None]
    return A.T, D.T, S.T


def combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission, global_ambient) -> np.ndarray:
    """The material applied to the light terms; every argument broadcasts to (n, 3)."""
    c = emission + global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s
    return np.clip(np.asarray(c, F32), 0.0, 1.0).astype(F32)


def material_arrays(material: Material):
    return (np.asarray(material.ambient, F32), np.asarray(material.diffuse, F32),
            np.asarray(material.specular, F32), np.asarray(material.emission, F32))


def phong_lighting(pos_eye: np.ndarray, normal_eye: np.ndarray, material: Material,
                   lights: Lights, global_ambient: np.ndarray, colors=None) -> np.ndarray:
    """(n, 3) eye-space positions and normals -> (n, 3) float32 RGB in [0, 1].

    colors: (n, 3) per-vertex colours standing for rho_a and rho_d (lighting.glsl's
    phong_lighting_rgb), or None for the material's."""
    A, D, S = light_terms(pos_eye, normal_eye, material.shininess, lights)
    rho_a, rho_d, rho_s, emission = material_arrays(material)
    if colors is not None:
        rho_a = rho_d = np.asarray(colors, F32)
    return combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission, global_ambient)
