"""Built-in meshes: sphere, torus, cube, plane and the lecture's barn.

Curved surfaces (sphere, torus) carry the true surface normal at every vertex; flat
faces (cube, barn, plane) share one Newell normal per face. Every face is wound
counter-clockwise seen from outside (from +y for the plane).
"""
from __future__ import annotations

import math

import numpy as np

from glpipe.errors import SceneError
from glpipe.scene.model import Mesh, newell_normal


def _grid_faces(rows: int, cols: int, wrap_cols: bool):
    """Two triangles per cell of a (rows+1) x (cols+1) vertex grid, as index triples."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    width = cols if wrap_cols else cols + 1
    a = r * width + c
    b = (r + 1) * width + c
    c2 = (c + 1) % cols if wrap_cols else c + 1
    d = r * width + c2
    e = (r + 1) * width + c2
    t1 = np.stack([a, b, e], axis=-1).reshape(-1, 3)
    t2 = np.stack([a, e, d], axis=-1).reshape(-1, 3)
    return np.stack([t1, t2], axis=1).reshape(-1, 3)


def _orient(faces: np.ndarray, positions: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """Flip triangles whose geometric normal points against ``outward`` (per face)."""
    p = positions[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", n, outward) < 0
    faces = faces.copy()
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def _drop_degenerate(faces: np.ndarray, positions: np.ndarray) -> np.ndarray:
    p = positions[faces]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return faces[area > 1e-12]


def _need_int(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise SceneError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _need_positive(name, value):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SceneError(f"{name} must be a number > 0, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise SceneError(f"{name} must be a finite number > 0, got {value!r}")
    return v


# Refused before any array is made: a built-in mesh this large is a typo (slices = 6400000)
# or hostile, and would take minutes and gigabytes to build.
MAX_TRIANGLES = 4_000_000


def _check_triangles(name, triangles, **params):
    if triangles > MAX_TRIANGLES:
        given = ", ".join(f"{k}={v}" for k, v in params.items())
        raise SceneError(f"{name} {given} would make {triangles} triangles, more than the "
                         f"{MAX_TRIANGLES} a built-in mesh may have; use smaller values")


def sphere(slices: int = 32, stacks: int = 16, radius: float = 1.0) -> Mesh:
    """Unit-radius latitude/longitude sphere about the origin; 2·slices·(stacks-1) triangles.

    Texture coordinates: s = longitude / 360°, t = latitude from the south pole (0) to
    the north pole (1). The seam column is duplicated so s runs 0..1 without wrapping.
    """
    slices = _need_int("sphere slices", slices, 3)
    stacks = _need_int("sphere stacks", stacks, 2)
    radius = _need_positive("sphere radius", radius)
    _check_triangles("sphere", 2 * slices * (stacks - 1), slices=slices, stacks=stacks)
    theta = np.linspace(0.0, math.pi, stacks + 1)          # from the north pole
    phi = np.linspace(0.0, 2.0 * math.pi, slices + 1)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], axis=-1).reshape(-1, 3)
    tex = np.stack([ph / (2 * math.pi), 1.0 - th / math.pi], axis=-1).reshape(-1, 2)
    pos = n * radius
    faces = _grid_faces(stacks, slices, wrap_cols=False)
    faces = _drop_degenerate(faces, pos)
    faces = _orient(faces, pos, pos[faces].mean(axis=1))
    return Mesh(pos, n, faces, faces, tex, faces, closed=True, name="sphere")


def torus(major_segments: int = 48, minor_segments: int = 24, major_radius: float = 1.0,
          minor_radius: float = 0.35) -> Mesh:
    """Torus about the y axis; 2·major·minor triangles; s along the ring, t around the tube."""
    mu = _need_int("torus major_segments", major_segments, 3)
    mv = _need_int("torus minor_segments", minor_segments, 3)
    major_radius = _need_positive("torus major_radius", major_radius)
    minor_radius = _need_positive("torus minor_radius", minor_radius)
    _check_triangles("torus", 2 * mu * mv, major_segments=mu, minor_segments=mv)
    u = np.linspace(0.0, 2 * math.pi, mu + 1)
    v = np.linspace(0.0, 2 * math.pi, mv + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    centre = np.stack([np.cos(uu), np.zeros_like(uu), -np.sin(uu)], axis=-1) * major_radius
    nrm = np.stack([np.cos(vv) * np.cos(uu), np.sin(vv), -np.cos(vv) * np.sin(uu)], axis=-1)
    pos = (centre + minor_radius * nrm).reshape(-1, 3)
    nrm = nrm.reshape(-1, 3)
    tex = np.stack([uu / (2 * math.pi), vv / (2 * math.pi)], axis=-1).reshape(-1, 2)
    faces = _grid_faces(mu, mv, wrap_cols=False)
    faces = _orient(faces, pos, nrm[faces].mean(axis=1))
    return Mesh(pos, nrm, faces, faces, tex, faces, closed=True, name="torus")


class _PolygonBuilder:
    """Collects flat polygons (one Newell normal each) and triangulates them as fans."""

    def __init__(self):
        self.pos, self.tex, self.nrm = [], [], []
        self.fp, self.fn, self.ft = [], [], []

    def add(self, corners, texcoords, outward_hint=None):
        corners = np.asarray(corners, dtype=np.float64)
        nrm = newell_normal(corners)
        if outward_hint is not None and np.dot(nrm, outward_hint) < 0:
            corners, texcoords = corners[::-1], list(texcoords)[::-1]
            corners = np.roll(corners, 1, axis=0)
            texcoords = texcoords[-1:] + texcoords[:-1]
            nrm = -nrm
        base = len(self.pos)
        self.pos.extend(corners)
        self.tex.extend(texcoords)
        ni = len(self.nrm)
        self.nrm.append(nrm / np.linalg.norm(nrm))
        for k in range(1, len(corners) - 1):
            tri = [base, base + k, base + k + 1]
            self.fp.append(tri)
            self.ft.append(tri)
            self.fn.append([ni, ni, ni])

    def add_grid(self, origin, du, dv, n, outward_hint=None):
        """A rectangle origin + a·du + b·dv, a, b in [0, 1], split into n x n quads."""
        origin, du, dv = (np.asarray(x, dtype=np.float64) for x in (origin, du, dv))
        for i in range(n):
            for j in range(n):
                a0, a1, b0, b1 = i / n, (i + 1) / n, j / n, (j + 1) / n
                quad = [origin + a0 * du + b0 * dv, origin + a1 * du + b0 * dv,
                        origin + a1 * du + b1 * dv, origin + a0 * du + b1 * dv]
                self.add(quad, [(a0, b0), (a1, b0), (a1, b1), (a0, b1)], outward_hint)

    def mesh(self, name, closed):
        return Mesh(np.array(self.pos), np.array(self.nrm), np.array(self.fp), np.array(self.fn),
                    np.array(self.tex), np.array(self.ft), closed=closed, name=name)


def cube(tessellation: int = 1, size: float = 2.0) -> Mesh:
    """Axis-aligned cube of edge ``size`` about the origin; each face its own (s, t) square."""
    n = _need_int("cube tessellation", tessellation, 1)
    size = _need_positive("cube size", size)
    _check_triangles("cube", 12 * n * n, tessellation=n)
    h = size / 2.0
    b = _PolygonBuilder()
    for axis in range(3):
        for sign in (-1.0, 1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            u_axis, v_axis = [a for a in range(3) if a != axis]
            du = np.zeros(3)
            dv = np.zeros(3)
            du[u_axis], dv[v_axis] = size, size
            if sign < 0:   # keep counter-clockwise seen from outside
                du, dv = dv, du
            origin = normal * h - du / 2 - dv / 2
            b.add_grid(origin, du, dv, n, outward_hint=normal)
    return b.mesh("cube", closed=True)


def plane(tessellation: int = 1, size: float = 2.0) -> Mesh:
    """Square in the xz plane (y = 0), edge ``size``, normal +y; open (not culled by default).

    s runs along +x, t along -z, so the texture reads upright seen from above with +z
    towards the viewer.
    """
    n = _need_int("plane tessellation", tessellation, 1)
    size = _need_positive("plane size", size)
    _check_triangles("plane", 2 * n * n, tessellation=n)
    h = size / 2.0
    b = _PolygonBuilder()
    b.add_grid((-h, 0.0, h), (size, 0.0, 0.0), (0.0, 0.0, -size), n, outward_hint=(0, 1, 0))
    return b.mesh("plane", closed=False)


def barn(tessellation: int = 1, width: float = 1.0, height: float = 1.0, roof: float = 0.5,
         depth: float = 2.0) -> Mesh:
    """The lecture's barn: a house-shaped prism along z, floor at y = 0, centred in x and z.

    The two pentagonal ends are single faces (fanned from their first corner); walls,
    roof planes and floor are rectangles split into ``tessellation``² quads.
    """
    n = _need_int("barn tessellation", tessellation, 1)
    width, height, depth = (_need_positive(f"barn {k}", v) for k, v in
                            (("width", width), ("height", height), ("depth", depth)))
    roof = _need_positive("barn roof", roof)
    _check_triangles("barn", 6 + 10 * n * n, tessellation=n)
    w, d = width / 2.0, depth / 2.0
    pent = np.array([(-w, 0, 0), (w, 0, 0), (w, height, 0), (0, height + roof, 0), (-w, height, 0)])
    tex = [((p[0] + w) / width, p[1] / (height + roof)) for p in pent]
    b = _PolygonBuilder()
    b.add(pent + (0, 0, d), tex, outward_hint=(0, 0, 1))
    b.add(pent[[1, 0, 4, 3, 2]] + (0, 0, -d), [tex[i] for i in [0, 1, 2, 3, 4]], outward_hint=(0, 0, -1))
    centre = np.array([0.0, (height + roof) / 2, 0.0])
    rects = [
        ((w, 0, d), (0, 0, -depth), (0, height, 0)),                 # right wall
        ((-w, 0, -d), (0, 0, depth), (0, height, 0)),                # left wall
        ((-w, 0, -d), (width, 0, 0), (0, 0, depth)),                 # floor
        ((w, height, d), (0, 0, -depth), (-w, roof, 0)),             # right roof
        ((-w, height, -d), (0, 0, depth), (w, roof, 0)),             # left roof
    ]
    for origin, du, dv in rects:
        o = np.asarray(origin, dtype=np.float64)
        mid = o + np.asarray(du) / 2 + np.asarray(dv) / 2
        b.add_grid(o, du, dv, n, outward_hint=mid - centre)
    return b.mesh("barn", closed=True)


PRIMITIVES = {"sphere": sphere, "torus": torus, "cube": cube, "plane": plane, "barn": barn}


def make(name: str, **params) -> Mesh:
    if name not in PRIMITIVES:
        raise SceneError(f"unknown mesh {name!r}; built-in meshes are {', '.join(PRIMITIVES)}")
    try:
        return PRIMITIVES[name](**params)
    except TypeError as e:
        raise SceneError(f"mesh {name!r}: {e}") from None
