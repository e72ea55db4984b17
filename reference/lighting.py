"""Lighting stage: the lecture's Phong model, vectorised over vertices or fragments.

Mirrors ``shaders/lighting.glsl`` term by term, in float32:

    I = emission + global_ambient*rho_a
        + sum_i atten_i * spot_i * (Ia*rho_a + Id*rho_d*lambert + Is*rho_s*phong^f)

lambert = max(s.m / (|s||m|), 0); h = s_hat + v_hat (the eye at the eye-space origin);
phong = max(h.m / (|h||m|), 0); the specular term is 0 where lambert is 0. Clamped to [0, 1].
"""
from __future__ import annotations

import numpy as np

from glpipe.prepare import Lights
from glpipe.scene import Material

F32 = np.float32


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("ij,ij->i", v, v)).astype(F32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (v / n[:, None]).astype(F32)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b).astype(F32)


def phong_lighting(pos_eye: np.ndarray, normal_eye: np.ndarray, material: Material,
                   lights: Lights, global_ambient: np.ndarray) -> np.ndarray:
    """(n, 3) eye-space positions and normals -> (n, 3) float32 RGB in [0, 1]."""
    pos_eye = pos_eye.astype(F32, copy=False)
    m = _normalize(normal_eye.astype(F32, copy=False))
    v = _normalize(-pos_eye)
    rho_a = np.asarray(material.ambient, F32)
    rho_d = np.asarray(material.diffuse, F32)
    rho_s = np.asarray(material.specular, F32)
    f = F32(material.shininess)
    color = np.broadcast_to(np.asarray(material.emission, F32) + global_ambient * rho_a,
                            pos_eye.shape).astype(F32)
    for i in range(len(lights)):
        lp = lights.position[i]
        if lp[3] == 0.0:
            s = np.broadcast_to(lp[:3], pos_eye.shape)
            factor = np.ones(len(pos_eye), F32)
        else:
            s = (lp[:3] - pos_eye).astype(F32)
            d = np.sqrt(_dot(s, s)).astype(F32)
            k = lights.attenuation[i]
            factor = (F32(1.0) / (k[0] + k[1] * d + k[2] * d * d)).astype(F32)
        s_hat = _normalize(np.ascontiguousarray(s))
        cos_cut = lights.spot_cos_cutoff[i]
        if cos_cut > -1.0:
            c = _dot(-s_hat, np.broadcast_to(lights.spot_direction[i], s_hat.shape))
            e = lights.spot_exponent[i]
            spot = np.ones_like(c) if e == 0 else np.power(np.maximum(c, F32(0)), e).astype(F32)
            factor = np.where(c < cos_cut, F32(0), factor * spot).astype(F32)
        lambert = np.maximum(_dot(s_hat, m), F32(0))
        h = (s_hat + v).astype(F32)
        h_len = np.sqrt(_dot(h, h)).astype(F32)
        with np.errstate(invalid="ignore", divide="ignore"):
            phong = np.where(h_len > 0, np.maximum(_dot(h, m) / h_len, F32(0)), F32(0)).astype(F32)
        spec = np.where(lambert > 0, F32(1) if f == 0 else np.power(phong, f), F32(0)).astype(F32)
        color = color + factor[:, None] * (lights.ambient[i] * rho_a
                                           + lights.diffuse[i] * rho_d * lambert[:, None]
                                           + lights.specular[i] * rho_s * spec[:, None])
    return np.clip(color, 0.0, 1.0).astype(F32)
