"""The vertex stream both renderers draw: each distinct (position, normal, texture
coordinate) corner of a mesh once, and the faces as indices into it. Nothing from OpenGL.

The GL path draws it indexed (glDrawElements), so the vertex shader runs once per
distinct vertex; the reference transforms and lights the same distinct vertices.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

F32 = np.float32
_cache: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_tangents: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class VertexInput:
    """The distinct vertices of a mesh.

    corner_vertex: (3F,) int64, the distinct vertex of each face corner (the index buffer)
    positions (V', 3), normals (V', 3), texcoords (V', 2): float32, object space
    colors (V', 3) float32, or None for a mesh without per-vertex colours
    alphas (V',) float32, the vertex colours' alpha, or None for RGB colours (or none)
    """

    corner_vertex: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    texcoords: np.ndarray
    colors: np.ndarray | None = None
    alphas: np.ndarray | None = None


def vertex_input(mesh) -> VertexInput:
    """Per-mesh distinct vertices, cached while the mesh lives (meshes are read-only)."""
    hit = _cache.get(mesh)
    if hit is not None:
        return hit
    fp = mesh.face_positions.reshape(-1).astype(np.int64)
    fn = mesh.face_normals.reshape(-1).astype(np.int64)
    has_tex = mesh.face_texcoords is not None and len(mesh.texcoords)
    ft = mesh.face_texcoords.reshape(-1).astype(np.int64) if has_tex else np.zeros_like(fp)
    n_n, n_t = max(len(mesh.normals), 1), max(len(mesh.texcoords), 1)
    key = (fp * n_n + fn) * n_t + ft
    uniq, corner_vertex = np.unique(key, return_inverse=True)
    first = np.zeros(len(uniq), np.int64)
    first[corner_vertex[::-1]] = np.arange(len(key))[::-1]   # a corner of each distinct vertex
    tex = (mesh.texcoords[ft[first]] if has_tex else np.zeros((len(uniq), 2), F32))
    # colours belong to positions, so the (position, normal, texcoord) key already tells them apart
    colors = getattr(mesh, "colors", None)
    rgba = None if colors is None else colors[fp[first]]
    out = VertexInput(corner_vertex.reshape(-1).astype(np.int64), mesh.positions[fp[first]],
                      mesh.normals[fn[first]], np.ascontiguousarray(tex, F32),
                      None if rgba is None else np.ascontiguousarray(rgba[:, :3], F32),
                      None if rgba is None or rgba.shape[1] == 3 else np.ascontiguousarray(rgba[:, 3], F32))
    for a in (out.corner_vertex, out.positions, out.normals, out.texcoords, out.colors, out.alphas):
        if a is not None:
            a.setflags(write=False)
    _cache[mesh] = out
    return out


def vertex_tangents(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Surface tangents along s and t per distinct vertex, object space: (V', 3) float32 each.

    Each face's P_s = dP/ds and P_t = dP/dt (from its positions and texture coordinates;
    zero where those are degenerate) averaged over the faces sharing the vertex, so a
    bump map shades smoothly across the faces of a curved surface.
    """
    hit = _tangents.get(mesh)
    if hit is not None:
        return hit
    vin = vertex_input(mesh)
    p, _n, t = mesh.corners()
    p = p.reshape(-1, 3, 3).astype(np.float64)
    t = t.reshape(-1, 3, 2).astype(np.float64)
    dp1, dp2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    dt1, dt2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = dt1[:, 0] * dt2[:, 1] - dt2[:, 0] * dt1[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(det != 0, 1.0 / det, 0.0)[:, None]
    ts = (dp1 * dt2[:, 1:2] - dp2 * dt1[:, 1:2]) * r
    tt = (dp2 * dt1[:, 0:1] - dp1 * dt2[:, 0:1]) * r
    n = len(vin.positions)
    count = np.bincount(vin.corner_vertex, minlength=n)[:, None]
    out = []
    for face_t in (ts, tt):
        acc = np.zeros((n, 3))
        np.add.at(acc, vin.corner_vertex, np.repeat(face_t, 3, axis=0))
        out.append((acc / np.maximum(count, 1)).astype(F32))
    _tangents[mesh] = tuple(out)
    return _tangents[mesh]
