"""The scene model both renderers read: plain Python and NumPy, nothing from OpenGL.

Coordinate spaces: a ``Mesh`` lives in object space; ``Object.model_matrix()`` maps
object -> world; ``Camera.view_matrix()`` maps world -> eye; lights are given in world
space and lit in eye space by both renderers.
"""
from __future__ import annotations

import functools
import math
import warnings
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from glpipe.scene import transforms
from glpipe.errors import MeshError, SceneError

SHADING_MODES = ("flat", "gouraud", "phong")
INTERPOLATIONS = ("perspective", "linear")
CULL_MODES = ("back", "front", "none")
DEPTH_FUNCS = ("less", "lequal")
MAX_LIGHTS = 8
TEXTURE_USES = ("color", "ambient", "diffuse", "specular", "bump")
TEXTURE_FILTERS = ("nearest", "linear")
# GL's minification filters; "trilinear" is another name for linear_mipmap_linear
TEXTURE_MIN_FILTERS = ("nearest", "linear", "nearest_mipmap_nearest", "linear_mipmap_nearest",
                       "nearest_mipmap_linear", "linear_mipmap_linear", "trilinear")
TEXTURE_WRAPS = ("repeat", "clamp", "mirror")
TEXTURE_INTERPOLATIONS = ("perspective", "affine")
PROCEDURAL_TEXTURES = ("radial", "checker", "bricks", "wood")
# How an object's fragments combine with the frame (glpipe.scene.blending says what each does)
BLEND_MODES = ("opaque", "alpha", "premultiplied", "additive", "multiply")
TRANSPARENCY_ORDERS = ("ordered", "sorted")


# Both renderers compute in float32: a number beyond its range would be inf there.
MAX_FLOAT = float(np.finfo(np.float32).max)


def _finite(name: str, value) -> float:
    # float("0.5") would take a string: scene files refuse one, so does Python
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise SceneError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise SceneError(f"{name} must be finite, got {value!r}")
    if abs(v) > MAX_FLOAT:
        raise SceneError(f"{name} must be within +-{MAX_FLOAT:.4g} (float32, what the renderers "
                         f"compute in), got {value!r}")
    return v


def _vec(name: str, value, n: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or (
            isinstance(value, np.ndarray) and value.ndim != 1):
        raise SceneError(f"{name} must be a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise SceneError(f"{name} must have {n} components, got {len(value)}: {list(value)!r}")
    return tuple(_finite(f"{name}[{i}]", v) for i, v in enumerate(value))


def _within_world(name: str, point) -> None:
    d = math.sqrt(sum(c * c for c in point))
    if d > transforms.WORLD_LIMIT:
        raise SceneError(f"{name} {list(point)} is {d:.3g} from the origin, beyond "
                         f"{transforms.WORLD_LIMIT:.3g} (2^61): the renderers light in float32, where "
                         "eye-space distances that large overflow when squared")


def _color(name: str, value) -> tuple[float, ...]:
    c = _vec(name, value, 3)
    if any(v < 0 for v in c):
        raise SceneError(f"{name} must not be negative, got {list(c)}")
    return c


def _items(name: str, value) -> tuple:
    """A list/tuple (any iterable but a string or a mapping) as a tuple."""
    if isinstance(value, (str, bytes, dict)) or isinstance(value, np.ndarray) and value.ndim != 1:
        raise SceneError(f"{name} must be a list, got {value!r}")
    try:
        return tuple(value)
    except TypeError:
        raise SceneError(f"{name} must be a list, got {value!r}") from None


def _choice(name: str, value, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:     # (`in` on an array is ambiguous)
        raise SceneError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return value


# --------------------------------------------------------------------------- mesh
@dataclass(frozen=True, eq=False)
class Mesh:
    """The lecture's mesh: separate lists, and faces whose corners index into them.

    positions:      (V, 3) float32, object space
    normals:        (N, 3) float32, unit length, object space
    texcoords:      (T, 2) float32 (s, t); may have 0 rows
    face_positions: (F, 3) int32, per corner an index into ``positions``
    face_normals:   (F, 3) int32, per corner an index into ``normals``
    face_texcoords: (F, 3) int32 into ``texcoords``, or None when the mesh has none
    closed:         whether the mesh bounds a volume: its back faces are culled unless the
                    object says otherwise. None (the default) detects it (``is_closed``);
                    True or False says so, e.g. False for a closed mesh seen from inside
    colors:         (V, 3) float32 per position, or None: per-vertex colours, used as the
                    ambient and diffuse coefficients in place of the material's (GL's colour
                    material, GL_AMBIENT_AND_DIFFUSE); linear, >= 0. (V, 4) RGBA: the
                    fourth column, in [0, 1], multiplies the fragments' alpha (the
                    material's opacity) of a blended or cut-out object, interpolated as the
                    colour is (docs/blending.md); an alpha of 1 at every vertex changes
                    nothing and is stored as (V, 3)
    material:       the Material the mesh came with (``from_trimesh``: the file's), or None;
                    an Object given no material draws with it
    textures:       the Textures it came with (a glTF base-colour texture), drawn by an
                    Object given no textures

    Faces are triangles, wound counter-clockwise seen from outside. Polygons are
    triangulated as a fan from their first corner, so a flat-shaded polygon keeps its
    first vertex as every triangle's first (provoking) vertex.
    """

    positions: np.ndarray
    normals: np.ndarray
    face_positions: np.ndarray
    face_normals: np.ndarray
    texcoords: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    face_texcoords: np.ndarray | None = None
    closed: bool | None = None
    name: str = "mesh"
    source: str | None = None      # the file it was read from, if any
    colors: np.ndarray | None = None
    material: "Material | None" = None
    textures: tuple = ()

    def __post_init__(self):
        if self.material is not None and not isinstance(self.material, Material):
            raise MeshError(f"mesh.material must be a Material or None, got {type(self.material).__name__}")
        object.__setattr__(self, "textures", tuple(_items("mesh.textures", self.textures)))
        if not all(isinstance(t, Texture) for t in self.textures):
            raise MeshError("mesh.textures must be Texture objects")
        if not isinstance(self.name, str):
            raise MeshError(f"mesh.name must be a string, got {self.name!r}")
        if self.closed is not None and not isinstance(self.closed, (bool, np.bool_)):
            raise MeshError(f"mesh {self.name!r}: closed must be True, False or None (detect it), "
                            f"got {self.closed!r}")

        def arr(attr, dtype, cols):
            value = getattr(self, attr)
            allowed = cols if isinstance(cols, tuple) else (cols,)
            cols = " or ".join(map(str, allowed))
            what = "integer indices" if dtype is np.int32 else "numbers"
            try:
                a = np.asarray(value)
                if dtype is np.int32 and a.size:
                    # checked before the cast, which would wrap 2**32 + 1 to 1 or truncate 1.5
                    if a.dtype.kind == "O":
                        a = a.astype(np.int64)
                    if a.dtype.kind == "f" and np.isfinite(a).all() and (a == np.round(a)).all():
                        a = a.astype(np.int64)
                    if a.dtype.kind not in "iu":
                        raise MeshError(f"mesh {self.name!r}: {attr} must be {what}, got an array of "
                                        f"{a.dtype}")
                    lo, hi = a.min(), a.max()
                    if lo < -2 ** 31 or hi >= 2 ** 31:
                        bad = int(lo if lo < -2 ** 31 else hi)
                        raise MeshError(f"mesh {self.name!r}: {attr} has index {bad}, beyond any "
                                        "array this mesh can have")
                if a.size and a.dtype.kind not in "fiuO":      # not complex, strings, bools
                    raise MeshError(f"mesh {self.name!r}: {attr} must be {what}, got an array of "
                                    f"{a.dtype}")
                with np.errstate(over="ignore", invalid="ignore"):    # inf is reported below
                    a = np.ascontiguousarray(a, dtype=dtype)
            except (TypeError, ValueError, OverflowError) as e:
                if isinstance(e, MeshError):
                    raise
                raise MeshError(f"mesh {self.name!r}: {attr} must be an (n, {cols}) array of {what}, "
                                f"got {value!r:.80}") from None
            if a.ndim != 2 or a.shape[1] not in allowed:
                raise MeshError(f"mesh {self.name!r}: {attr} must have shape (n, {cols}), got {a.shape}")
            object.__setattr__(self, attr, a)
            return a

        pos = arr("positions", np.float32, 3)
        nrm = arr("normals", np.float32, 3)
        tex = arr("texcoords", np.float32, 2)
        for attr, target, length in (
            ("face_positions", "positions", len(pos)),
            ("face_normals", "normals", len(nrm)),
        ):
            f = arr(attr, np.int32, 3)
            _check_indices(self.name, attr, f, target, length)
        if self.face_texcoords is not None:
            f = arr("face_texcoords", np.int32, 3)
            _check_indices(self.name, "face_texcoords", f, "texcoords", len(tex))
        if self.colors is not None:
            col = arr("colors", np.float32, (3, 4))
            if len(col) != len(pos):
                raise MeshError(f"mesh {self.name!r}: colors has {len(col)} rows but positions has "
                                f"{len(pos)}; give one colour per position")
            if col.shape[1] == 4 and col.size and ((col[:, 3] > 1) | (col[:, 3] < 0)).any():
                i = int(np.argmax((col[:, 3] > 1) | (col[:, 3] < 0)))
                raise MeshError(f"mesh {self.name!r}: colors[{i}] has alpha {float(col[i, 3])}, outside [0, 1]; "
                                "a vertex colour's alpha (its fourth column) is in [0, 1]")
            if col.size and not (col >= 0).all():      # NaN fails too; said as non-finite below
                i = int(np.argmax(~(col >= 0).all(axis=1)))
                if np.isfinite(col[i]).all():
                    raise MeshError(f"mesh {self.name!r}: colors[{i}] = {col[i].tolist()} is negative; "
                                    "colours are reflection coefficients, >= 0")
            if col.shape[1] == 4 and (col[:, 3] == 1).all():
                # opaque everywhere: the RGB mesh it is, drawn by the same programs, bit for bit
                object.__setattr__(self, "colors", np.ascontiguousarray(col[:, :3]))
        if len(self.face_normals) != len(self.face_positions):
            raise MeshError(f"mesh {self.name!r}: face_normals has {len(self.face_normals)} faces, "
                            f"face_positions {len(self.face_positions)}")
        # read-only: renderers cache GPU buffers per mesh, so a mesh never changes under them
        for attr in ("positions", "normals", "texcoords", "face_positions", "face_normals",
                     "face_texcoords", "colors"):
            a = getattr(self, attr)
            if a is not None:
                if a.base is not None or a.flags.writeable:
                    a = a.copy() if a.base is not None and not a.flags.owndata else a
                    a.setflags(write=False)
                    object.__setattr__(self, attr, a)
        for attr, a in (("positions", pos), ("normals", nrm), ("texcoords", tex),
                        ("colors", self.colors if self.colors is not None else tex)):
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                raise MeshError(f"mesh {self.name!r}: {attr}[{i}] = {a[i].tolist()} is not finite; "
                                "every coordinate must be a finite number")
        closed = is_closed(self.face_positions, self.positions) if self.closed is None else self.closed
        object.__setattr__(self, "closed", bool(closed))

    @property
    def n_faces(self) -> int:
        return len(self.face_positions)

    @classmethod
    def from_arrays(cls, positions, faces, normals=None, texcoords=None, colors=None,
                    smooth: bool = True, crease_angle: float | None = None,
                    closed: bool | None = None, name: str = "mesh") -> "Mesh":
        """A mesh from per-vertex arrays, as trimesh, Open3D or pyrender hold them.

        positions: (V, 3); faces: (F, k) indices into them, k >= 3, counter-clockwise seen
        from outside (polygons triangulated as a fan from their first corner);
        normals: (V, 3) per vertex, or None to compute them as the OBJ loader does
        (``smooth=False``: one Newell normal per face; ``smooth=True``: per vertex, the
        normalised sum of the area-weighted face normals around it; ``crease_angle``
        degrees: smooth except across sharper edges); texcoords: (V, 2) or None;
        colors: (V, 3) or (V, 4) per vertex (RGBA: the alpha kept, see ``Mesh.colors``),
        floats in [0, 1] or integers 0..255 (divided by 255), or None; closed: None detects it.
        """
        from glpipe.formats.objfile import compute_normals
        what = f"Mesh.from_arrays ({name!r})"
        try:
            pos = np.asarray(positions, dtype=np.float64)
            f = np.asarray(faces)
        except (TypeError, ValueError):
            raise MeshError(f"{what}: positions and faces must be arrays of numbers") from None
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise MeshError(f"{what}: positions must have shape (V, 3), got {pos.shape}")
        if f.ndim != 2 or f.shape[1] < 3 or (f.size and f.dtype.kind not in "iu"):
            raise MeshError(f"{what}: faces must be an (F, k) integer array with k >= 3 corners, "
                            f"got shape {f.shape} of {f.dtype}")
        f = f.astype(np.int64)
        if f.size and (f.min() < 0 or f.max() >= len(pos)):
            bad = int(f[(f < 0) | (f >= len(pos))][0])
            raise MeshError(f"{what}: faces refer to vertex {bad} but positions has {len(pos)} rows")
        k = f.shape[1]
        tri = np.concatenate([f[:, [0, j, j + 1]] for j in range(1, k - 1)], axis=1).reshape(-1, 3) \
            if k > 3 else f
        if normals is None:
            nrm, face_normals = compute_normals(pos, f, smooth=smooth, crease_angle=crease_angle)
        else:
            nrm = np.asarray(normals, dtype=np.float64)
            if nrm.shape != pos.shape:
                raise MeshError(f"{what}: normals must have the shape of positions {pos.shape}, "
                                f"got {nrm.shape}")
            length = np.linalg.norm(nrm, axis=1, keepdims=True)
            nrm = nrm / np.where(length > 0, length, 1.0)
            face_normals = tri
        tex, face_tex = np.zeros((0, 2), np.float32), None
        if texcoords is not None:
            tex = np.asarray(texcoords, dtype=np.float64)
            if tex.shape != (len(pos), 2):
                raise MeshError(f"{what}: texcoords must have shape ({len(pos)}, 2), got {tex.shape}")
            face_tex = tri
        return cls(pos, nrm, tri, face_normals, tex, face_tex, closed=closed, name=name,
                   colors=None if colors is None else vertex_colors(colors, len(pos), what))

    @classmethod
    def from_trimesh(cls, mesh, smooth: bool | None = None, crease_angle: float | None = None,
                     closed: bool | None = None, name: str | None = None) -> "Mesh":
        """A ``trimesh.Trimesh`` as a Mesh: positions, faces, the normals the file gave it
        (computed as ``from_arrays`` does when it has none, or when ``smooth`` or
        ``crease_angle`` is given), UVs, vertex colours, face colours (flat per face), and
        the material and base-colour texture as ``material`` / ``textures`` (an Object given
        none draws with them). See glpipe.formats.meshes, which also reads whole files
        (``load_mesh_file``)."""
        from glpipe.formats.meshes import mesh_from_trimesh
        return mesh_from_trimesh(mesh, smooth=smooth, crease_angle=crease_angle, closed=closed, name=name)

    @functools.cached_property
    def radius(self) -> float:
        """The largest distance of a vertex from the object-space origin (0 for no vertices)."""
        if not len(self.positions):
            return 0.0
        return float(np.sqrt(np.square(self.positions, dtype=np.float64).sum(axis=1).max()))

    def corners(self):
        """Per-corner arrays (3F rows): positions (3F,3), normals (3F,3), texcoords (3F,2)."""
        p = self.positions[self.face_positions.reshape(-1)]
        n = self.normals[self.face_normals.reshape(-1)]
        if self.face_texcoords is not None and len(self.texcoords):
            t = self.texcoords[self.face_texcoords.reshape(-1)]
        else:
            t = np.zeros((len(p), 2), np.float32)
        return p, n, t


def vertex_colors(colors, n: int, what: str = "mesh") -> np.ndarray:
    """(n, 3) or (n, 4) float32 colours from (n, 3) or (n, 4) floats in [0, 1] or integers
    0..255: RGBA keeps its alpha unless it is 1 everywhere (trimesh gives every coloured mesh
    an alpha channel, 255 where the file has none), which changes nothing."""
    try:
        c = np.asarray(colors)
    except (TypeError, ValueError):
        raise MeshError(f"{what}: colors must be an (n, 3) or (n, 4) array of numbers") from None
    if c.ndim != 2 or c.shape[1] not in (3, 4) or c.shape[0] != n or (c.size and c.dtype.kind not in "fiu"):
        raise MeshError(f"{what}: colors must have shape ({n}, 3) or ({n}, 4) (one per position), "
                        f"got {c.shape} of {c.dtype}")
    keep = 4 if c.shape[1] == 4 and c.size and not (c[:, 3] == (255 if c.dtype.kind in "iu" else 1)).all() else 3
    if c.dtype.kind in "iu":
        # 8-bit colours, as PLY files and trimesh store them
        return (c[:, :keep].astype(np.float64) / 255.0).astype(np.float32)
    return c[:, :keep].astype(np.float32)


def is_closed(face_positions: np.ndarray, positions: np.ndarray) -> bool:
    """Whether the triangles bound a volume: every edge is shared by exactly two faces that
    run along it in opposite directions (a consistently wound, watertight surface).

    Corners are compared by position, not by index, so vertices duplicated along a seam
    (for texture coordinates, or a sphere's poles) still join: positions are rounded to
    2^-19 of the mesh's extent, about 32 float32 steps, far above the rounding that makes
    two copies of one point differ and far below any edge a renderer shows. Triangles
    with two corners at one position cover no pixels and are left out. A mesh without
    other triangles is not closed. (Two copies that straddle a rounding boundary make the
    mesh count as open: drawn without culling, the safe side.)
    """
    faces = np.asarray(face_positions, np.int64).reshape(-1, 3)
    if not len(faces):
        return False
    pos = np.asarray(positions, np.float64)
    radius = float(np.abs(pos).max()) if len(pos) else 0.0
    cell = radius * 2.0 ** -19 if radius > 0 else 1.0
    grid = np.rint(pos / cell).astype(np.int64) + (1 << 19)     # each in 0..2^20: 21 bits
    _, weld = np.unique((grid[:, 0] << 42) | (grid[:, 1] << 21) | grid[:, 2], return_inverse=True)
    corner = weld.reshape(-1)[faces]
    corner = corner[(corner[:, 0] != corner[:, 1]) & (corner[:, 1] != corner[:, 2])
                    & (corner[:, 2] != corner[:, 0])]
    if not len(corner):
        return False
    a, b = corner.ravel(), np.roll(corner, -1, axis=1).ravel()
    n = int(weld.max()) + 1
    forward = np.sort(a * n + b)
    if (forward[1:] == forward[:-1]).any():    # an edge run twice the same way: not a 2-manifold
        return False
    return bool(np.array_equal(forward, np.sort(b * n + a)))


def _check_indices(name, attr, faces, target, length):
    if faces.size and (faces.min() < 0 or faces.max() >= length):
        bad = faces[(faces < 0) | (faces >= length)][0]
        raise MeshError(f"mesh {name!r}: {attr} refers to {target}[{int(bad)}] but {target} has "
                        f"{length} entries")


def newell_normal(polygon: np.ndarray) -> np.ndarray:
    """Newell's method: the (unnormalised) normal of a planar or near-planar polygon.

    ``polygon`` is (k, 3), corners in counter-clockwise order; the result points to the
    side from which the corners appear counter-clockwise, with length twice the area.
    """
    p = np.asarray(polygon, dtype=np.float64)
    q = np.roll(p, -1, axis=0)
    return np.array([
        np.sum((p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2])),
        np.sum((p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0])),
        np.sum((p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1])),
    ])


# ----------------------------------------------------------------------- material
@dataclass(frozen=True)
class Material:
    """The lecture's 9 reflection coefficients (RGB ambient, diffuse, specular),
    the Phong exponent f and an emitted colour, all in linear [0, 1] units; ``opacity``
    in [0, 1] is the fragments' alpha (times a colour or diffuse texture's alpha), which
    only an object with a ``blend`` other than "opaque" or an ``alpha_cutoff`` uses."""

    ambient: tuple = (0.2, 0.2, 0.2)
    diffuse: tuple = (0.8, 0.8, 0.8)
    specular: tuple = (0.0, 0.0, 0.0)
    shininess: float = 32.0
    emission: tuple = (0.0, 0.0, 0.0)
    opacity: float = 1.0

    def __post_init__(self):
        for k in ("ambient", "diffuse", "specular", "emission"):
            object.__setattr__(self, k, _color(f"material.{k}", getattr(self, k)))
        f = _finite("material.shininess", self.shininess)
        if f < 0:
            raise SceneError(f"material.shininess must be >= 0 (the Phong exponent), got {f}")
        object.__setattr__(self, "shininess", f)
        a = _finite("material.opacity", self.opacity)
        if not 0.0 <= a <= 1.0:
            raise SceneError(f"material.opacity must be in [0, 1] (0: invisible, 1: opaque), got {a}")
        object.__setattr__(self, "opacity", a)


MATERIAL_PRESETS: dict[str, Material] = {
    # ρs = 0.5: the lecture's slightly shiny plastic; ρs = 0.9: its highly shiny surface.
    "plastic": Material((0.6, 0.6, 0.6), (0.6, 0.6, 0.6), (0.5, 0.5, 0.5), 32.0),
    "shiny": Material((0.6, 0.6, 0.6), (0.6, 0.6, 0.6), (0.9, 0.9, 0.9), 100.0),
    "matte": Material((0.8, 0.8, 0.8), (0.8, 0.8, 0.8), (0.0, 0.0, 0.0), 1.0),
    "white": Material((1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), 1.0),
    # The lecture's sphere that is 30% red, 45% green, 25% blue in white light (K = 1).
    "rgb_30_45_25": Material((0.3, 0.45, 0.25), (0.3, 0.45, 0.25), (0.0, 0.0, 0.0), 1.0),
    "red_plastic": Material((0.8, 0.2, 0.1), (0.8, 0.2, 0.1), (0.5, 0.5, 0.5), 32.0),
}


# ------------------------------------------------------------------------ texture
@dataclass(frozen=True, eq=False)
class Texture:
    """A texture and what it does to the surface (the lecture's three uses).

    source: a procedural texture's name (radial, checker, bricks, wood) or an image path
    image:  (H, W, 4) float32 texels in [0, 1] (tex = col / max; uint8 and uint16 arrays
            are divided by 255 and 65535, as an image file is read), row 0 = the image's
            bottom, so s = x / x_max and t = y / y_max with (0, 0) at the bottom-left, as
            in OpenGL; None for procedural textures
    use:    color     added to the surface colour as emission (the face glows);
            ambient | diffuse | specular: multiplies those reflection coefficients;
            bump      the red channel is a height field tilting the normal (Blinn)
    filter: nearest | linear: shorthand for both min_filter and mag_filter
    min_filter: GL's minification filter (nearest, linear, nearest_mipmap_nearest,
            linear_mipmap_nearest, nearest_mipmap_linear, linear_mipmap_linear, also
            spelled trilinear); None: ``filter``. The mipmap ones sample glpipe's mip chain
            (glpipe.scene.mipmaps), kept as ``levels``
    mag_filter: nearest | linear; None: ``filter``
    mipmaps: the levels 1..n of the chain, each half the last down to 1x1 ((H, W, 4)
            arrays); empty: glpipe's 2x2 box chain (glpipe.scene.mipmaps.box_chain)
    max_anisotropy: 1 only (anisotropic filtering is refused: see docs/mipmaps.md)
    wrap: repeat | clamp | mirror
    interpolation: perspective (hyperbolic) or affine (screen-linear) texture coordinates
    scale:  repetitions along s and t (the coordinates are multiplied by it)
    params: the procedural texture's parameters (see glpipe.scene.procedural)
    bump_height: how far the heights tilt the normal (bump use only)
    """

    source: str | os.PathLike
    image: np.ndarray | None = None
    use: str = "diffuse"
    filter: str = "linear"
    wrap: str = "repeat"
    interpolation: str = "perspective"
    scale: tuple = (1.0, 1.0)
    params: dict = field(default_factory=dict)
    bump_height: float = 1.0
    min_filter: str | None = None
    mag_filter: str | None = None
    mipmaps: tuple = ()
    max_anisotropy: float = 1.0
    # which of min_filter / mag_filter came from ``filter`` (and their value then), so that
    # dataclasses.replace(texture, filter="nearest") derives them again rather than keeping them
    _from_filter: tuple = field(default=(), repr=False, compare=False)

    def __post_init__(self):
        if isinstance(self.source, os.PathLike):
            object.__setattr__(self, "source", os.fspath(self.source))
        if not isinstance(self.source, str) or not self.source:
            raise SceneError(f"texture.source must be a string or a path (a procedural texture's "
                             f"name or an image file), got {self.source!r}")
        _choice("texture.use", self.use, TEXTURE_USES)
        _choice("texture.filter", self.filter, TEXTURE_FILTERS)
        derived = [name for name in ("min_filter", "mag_filter")
                   if getattr(self, name) is None or (name, getattr(self, name)) in self._from_filter]
        for name in derived:
            object.__setattr__(self, name, self.filter)
        object.__setattr__(self, "_from_filter", tuple((name, self.filter) for name in derived))
        object.__setattr__(self, "min_filter", "linear_mipmap_linear" if self.min_filter == "trilinear" else
                           _choice("texture.min_filter", self.min_filter, TEXTURE_MIN_FILTERS))
        object.__setattr__(self, "mag_filter", _choice("texture.mag_filter", self.mag_filter, TEXTURE_FILTERS))
        if isinstance(self.max_anisotropy, (bool, np.bool_)) \
                or not isinstance(self.max_anisotropy, (int, float, np.integer, np.floating)) \
                or self.max_anisotropy != 1:
            # llvmpipe's anisotropic filter (lp_build_pmin and its sample loop) is not modelled
            # by the reference, so the two backends would disagree: refused, not approximated
            raise SceneError(f"texture.max_anisotropy must be 1 (anisotropic filtering is not supported: the "
                             f"reference does not reproduce llvmpipe's anisotropic filter, so the backends "
                             f"would disagree); got {self.max_anisotropy!r}. Use min_filter = "
                             f"\"linear_mipmap_linear\" for filtered minification")
        object.__setattr__(self, "mipmaps", tuple(_items("texture.mipmaps", self.mipmaps)))
        _choice("texture.wrap", self.wrap, TEXTURE_WRAPS)
        _choice("texture.interpolation", self.interpolation, TEXTURE_INTERPOLATIONS)
        object.__setattr__(self, "scale", _vec("texture.scale", self.scale, 2))
        object.__setattr__(self, "bump_height", _finite("texture.bump_height", self.bump_height))
        if self.image is None and self.source not in PROCEDURAL_TEXTURES:
            # an image file, read as the scene file reads one (a path relative to the working
            # directory here, to the scene file there)
            if self.params:
                raise SceneError(f"texture.params: only procedural textures take params; "
                                 f"{self.source!r} is an image")
            from glpipe.formats.textures import load_image
            path = Path(self.source)
            try:
                is_file = path.is_file()
            except (OSError, ValueError):          # a name too long, or with a NUL
                is_file = False
            if not is_file:
                raise SceneError(f"texture.source {self.source!r} is neither a procedural texture "
                                 f"({', '.join(PROCEDURAL_TEXTURES)}) nor an image file (looked for "
                                 f"{path.absolute()}); or pass the texels as image=")
            object.__setattr__(self, "image", load_image(path))
        if self.image is None:
            from glpipe.scene.procedural import pack_params
            pack_params(self.source, self.params)      # bad parameters fail here, not at render
        else:
            img = texel_array(self.image, f"texture {self.source!r}: image")
            if img.ndim != 3 or img.shape[2] != 4 or img.shape[0] < 1 or img.shape[1] < 1:
                raise SceneError(f"texture {self.source!r}: image must be (H, W, 4), got {img.shape}")
            check_texel_range(img, f"texture {self.source!r}: image")
            object.__setattr__(self, "image", img)
        if self.image is None and self.mipmapped:
            raise SceneError(f"texture.min_filter {self.min_filter!r} needs an image: procedural textures "
                             f"({self.source!r}) are computed in the shader, with no texels to mipmap")
        if self.mipmaps and not self.mipmapped:
            raise SceneError(f"texture.mipmaps: given, but min_filter {self.min_filter!r} samples level 0 "
                             "only; use a *_mipmap_* min_filter or leave mipmaps out")
        levels = ()
        if self.mipmapped:
            from glpipe.scene import mipmaps
            levels = (mipmaps.given_chain(self.source, self.image, self.mipmaps) if self.mipmaps
                      else mipmaps.box_chain(self.image))
        object.__setattr__(self, "levels", levels)

    @property
    def mipmapped(self) -> bool:
        """Whether the minification filter reads the mip chain."""
        return "mipmap" in self.min_filter

    @property
    def single_filter(self) -> str | None:
        """The one filter of a texture minified and magnified alike from level 0 (the
        bilinear/nearest lookups of reference.texture.sample_image), else None."""
        return self.min_filter if self.min_filter == self.mag_filter else None

    @property
    def is_procedural(self) -> bool:
        return self.image is None


def texel_array(value, what: str) -> np.ndarray:
    """float32 texels from an array a user gives: floats as they are; 8- and 16-bit integers
    (what Pillow and imageio hand back) divided by 255 and 65535 in float32, as
    glpipe.formats.textures.load_image reads the same image from a file, so ``image=`` of a
    decoded PNG draws as the PNG does. Other integer types and non-numbers are refused."""
    try:
        img = np.asarray(value)
        if img.dtype.kind not in "fiu":
            raise TypeError(img.dtype)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{what} must be an (H, W, 4) array of numbers, got {value!r:.80}") from None
    if img.dtype.kind in "iu":
        full = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(img.dtype)
        if full is None:
            raise SceneError(f"{what}: integer texels must be uint8 (0..255) or uint16 (0..65535), "
                             f"got {img.dtype}; give floats in [0, 1] (texel = value / max)")
        return np.ascontiguousarray(np.divide(img, np.float32(full), dtype=np.float32))
    with np.errstate(over="ignore", invalid="ignore"):     # inf is reported by check_texel_range
        return np.ascontiguousarray(img, dtype=np.float32)


def check_texel_range(img: np.ndarray, what: str) -> None:
    """Texels are in [0, 1] (the lecture's tex = col / max): an 8-bit image passed as floats
    0..255 would otherwise draw saturated, a silently wrong image."""
    if not img.size:
        return
    # two passes, not three: min and max propagate a NaN, and an inf is an extreme
    lo, hi = float(img.min()), float(img.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SceneError(f"{what} has non-finite texels")
    if lo < 0 or hi > 1:
        hint = ("divide an 8-bit image's values by 255 (or pass it as uint8)" if hi > 1
                else "texels are fractions of full intensity, 0 to 1")
        raise SceneError(f"{what}: texels must be in [0, 1], got {lo:.6g}..{hi:.6g}; {hint}")


# -------------------------------------------------------------------------- light
@dataclass(frozen=True)
class Light:
    """A point light (``position``) or a directional light (``direction``, the way the
    light travels), in world space, with RGB ambient, diffuse and specular intensities.

    Spotlights and attenuation follow OpenGL's fixed-function semantics: the three
    terms of a light are multiplied by 1/(kc + kl·d + kq·d²) and by the spot factor
    max(-ŝ·d̂_spot, 0)^spot_exponent, 0 outside ``spot_cutoff`` degrees; a cutoff of 180
    means no spot. Directional lights are never attenuated.
    """

    position: tuple | None = None
    direction: tuple | None = None
    ambient: tuple = (0.0, 0.0, 0.0)
    diffuse: tuple = (1.0, 1.0, 1.0)
    specular: tuple = (1.0, 1.0, 1.0)
    spot_direction: tuple = (0.0, 0.0, -1.0)
    spot_cutoff: float = 180.0
    spot_exponent: float = 0.0
    attenuation: tuple = (1.0, 0.0, 0.0)

    def __post_init__(self):
        if (self.position is None) == (self.direction is None):
            raise SceneError("a light needs exactly one of position (point light) or "
                             "direction (directional light)")
        if self.position is not None:
            object.__setattr__(self, "position", _vec("light.position", self.position, 3))
            _within_world("light.position", self.position)
        if self.direction is not None:
            d = _vec("light.direction", self.direction, 3)
            if not any(d):
                raise SceneError(f"light.direction must not be the zero vector, got {list(d)}")
            object.__setattr__(self, "direction", d)
        for k in ("ambient", "diffuse", "specular"):
            object.__setattr__(self, k, _color(f"light.{k}", getattr(self, k)))
        for k in ("spot_direction", "attenuation"):
            object.__setattr__(self, k, _vec(f"light.{k}", getattr(self, k), 3))
        cut = _finite("light.spot_cutoff", self.spot_cutoff)
        if not (0.0 <= cut <= 90.0 or cut == 180.0):
            raise SceneError(f"light.spot_cutoff must be in [0, 90] degrees or 180 (no spot), got {cut}")
        object.__setattr__(self, "spot_cutoff", cut)
        e = _finite("light.spot_exponent", self.spot_exponent)
        if e < 0:
            raise SceneError(f"light.spot_exponent must be >= 0, got {e}")
        object.__setattr__(self, "spot_exponent", e)
        if any(a < 0 for a in self.attenuation) or not any(self.attenuation):
            raise SceneError(f"light.attenuation (constant, linear, quadratic) must be >= 0 and "
                             f"not all zero, got {list(self.attenuation)}")
        if cut != 180.0 and not any(self.spot_direction):
            raise SceneError("light.spot_direction must not be the zero vector")

    @property
    def is_directional(self) -> bool:
        return self.direction is not None


# ------------------------------------------------------------------------- camera
PROJECTIONS = ("perspective", "orthographic")
AXES = ("opengl", "opencv")
# OpenCV camera axes (x right, y down, z forward) -> OpenGL eye axes (x right, y up, z
# backward): a sign flip of y and z, exact in any precision.
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
# How far a pose's 3x3 may be from a rotation (max |R^T R - I|): poses stored in float32
# (calibration files, NeRF-style transforms) are off by a few 2^-24; a pose with scale or
# shear would change the eye-space distances the lighting uses, so it is refused.
POSE_TOLERANCE = 1e-5
# Projection matrix entries (1/tan(fov_y/2), 2/ortho_height, 2 fx/width, ...) must stay far
# inside float32, beyond any aspect ratio (at most 2^15): within 2^-100..2^100 they do.
PROJECTION_LIMIT = 2.0 ** 100


def _matrix(name: str, value, rows: int, cols: int) -> tuple:
    """A rows x cols matrix (nested lists, tuples or an array) as a tuple of row tuples."""
    if isinstance(value, (str, bytes, dict)):
        raise SceneError(f"{name} must be a {rows}x{cols} matrix (a list of {rows} rows of {cols} "
                         f"numbers), got {value!r:.80}")
    try:
        a = np.asarray(value, dtype=object)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (rows, cols):
        shape = "" if a is None else f" of shape {a.shape}"
        raise SceneError(f"{name} must be a {rows}x{cols} matrix (a list of {rows} rows of {cols} "
                         f"numbers), got {value!r:.80}{shape}")
    return tuple(tuple(_finite(f"{name}[{i}][{j}]", a[i, j]) for j in range(cols))
                 for i in range(rows))


def _affine_row(name: str, m: np.ndarray) -> None:
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise SceneError(f"{name} must have the last row [0, 0, 0, 1] (an affine transform), got "
                         f"{m[3].tolist()}")


def _rigid_view(name: str, m: np.ndarray, world_to_camera: bool) -> np.ndarray:
    """Check that ``m`` is a rigid pose and return world -> camera (its own axes)."""
    _affine_row(name, m)
    r = m[:3, :3]
    off = float(np.abs(r.T @ r - np.eye(3)).max())
    if off > POSE_TOLERANCE or np.linalg.det(r) < 0:
        det = np.linalg.det(r)
        # a rotation written with few digits (0.7986 for cos 37°) is a few 1e-5 off: say how far
        # the limit is and how to repair it, rather than only that it is not a rotation
        fix = ("; it is close to a rotation: write its entries with more digits (at least 6), or "
               "make it orthonormal (U @ Vt of numpy.linalg.svd of the 3x3)"
               if off < 0.01 and det > 0 else "")
        raise SceneError(f"{name} must have a rotation as its upper 3x3 (orthonormal, determinant "
                         f"+1: a camera pose has no scale, shear or mirroring), got one {off:.3g} "
                         f"from orthonormal (max |R^T R - I|, at most {POSE_TOLERANCE:g} allowed) with "
                         f"determinant {det:.3g}{fix}")
    if world_to_camera:
        return m.copy()
    view = np.eye(4)
    view[:3, :3] = r.T                       # the exact inverse of a rotation
    view[:3, 3] = -(r.T @ m[:3, 3])
    return view


@dataclass(frozen=True)
class Camera:
    """Look-at camera: eye, target, up in world space; vertical field of view in
    degrees; near and far clip distances (> 0) along the view direction.

    projection:      "perspective", or "orthographic": parallel projection of a view
                     volume ``ortho_height`` world units high (and ortho_height x aspect wide),
                     centred on the view axis
    camera_to_world / world_to_camera: a 4x4 pose (give at most one) instead of eye,
                     target and up, which are then derived from it; ``axes`` says the
                     camera's own axes in it: "opengl" (x right, y up, looking down -z) or
                     "opencv" (x right, y down, looking down +z)
    intrinsics:      (fx, fy, cx, cy) in pixels, OpenCV's pinhole K for an image of
                     ``intrinsics_size`` (width, height): pixel (u, v) (column u, row v from
                     the top) has its centre at (u, v); fov_y is derived from fy. Without a
                     pose the camera sits at the world origin in OpenCV axes. Use
                     ``Camera.from_intrinsics`` and ``Camera.from_pose``.
    """

    eye: tuple = (0.0, 0.0, 4.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov_y: float = 45.0
    near: float = 0.1
    far: float = 100.0
    projection: str = "perspective"
    ortho_height: float = 2.0
    camera_to_world: tuple | None = None
    world_to_camera: tuple | None = None
    axes: str | None = None              # None: "opencv" with intrinsics, else "opengl"
    intrinsics: tuple | None = None
    intrinsics_size: tuple | None = None

    def __post_init__(self):
        _choice("camera.projection", self.projection, PROJECTIONS)
        oh = _finite("camera.ortho_height", self.ortho_height)
        if oh <= 0:
            raise SceneError(f"camera.ortho_height must be > 0 (the orthographic view volume's "
                             f"height in world units), got {oh}")
        if not 1 / PROJECTION_LIMIT <= oh <= PROJECTION_LIMIT:
            raise SceneError(f"camera.ortho_height must be within 2^-100 to 2^100 (its projection "
                             f"matrix is float32), got {oh}")
        object.__setattr__(self, "ortho_height", oh)
        if self.intrinsics is not None:
            self._check_intrinsics()
        elif self.intrinsics_size is not None:
            raise SceneError("camera.intrinsics_size is the image size of camera.intrinsics; give "
                             "both or neither")
        if self.axes is not None:
            _choice("camera.axes", self.axes, AXES)
        if self.camera_to_world is not None and self.world_to_camera is not None:
            raise SceneError("camera: give camera_to_world or world_to_camera, not both (one is "
                             "the other's inverse)")
        view = None
        axes = self.axes or ("opencv" if self.intrinsics is not None else "opengl")
        for key, w2c in (("camera_to_world", False), ("world_to_camera", True)):
            if getattr(self, key) is not None:
                m = _matrix(f"camera.{key}", getattr(self, key), 4, 4)
                object.__setattr__(self, key, m)
                view = _rigid_view(f"camera.{key}", np.array(m), w2c)
                position = -(view[:3, :3].T @ view[:3, 3])
                d = float(np.linalg.norm(position))
                if d > transforms.WORLD_LIMIT:
                    raise SceneError(f"camera.{key} places the camera at "
                                     f"{[float(f'{c:.3g}') + 0.0 for c in position]}, {d:.3g} from the "
                                     f"origin, beyond {transforms.WORLD_LIMIT:.3g} (2^61): the renderers "
                                     "light in float32, where eye-space distances that large overflow "
                                     "when squared")
        if view is None and self.intrinsics is not None:
            view = np.eye(4)                     # identity extrinsics, OpenCV axes
        if view is not None:
            if axes == "opencv":
                view = OPENCV_TO_OPENGL @ view
            pose = np.linalg.inv(view)
            eye = pose[:3, 3]
            # (+ 0.0: no -0.0 in the derived vectors)
            object.__setattr__(self, "eye", tuple(float(c) + 0.0 for c in eye))
            object.__setattr__(self, "target", tuple(float(c) + 0.0 for c in eye - pose[:3, 2]))
            object.__setattr__(self, "up", tuple(float(c) + 0.0 for c in pose[:3, 1]))
        # the world -> eye matrix the renderers use (None: look_at of eye, target, up)
        object.__setattr__(self, "_view", view)
        for k in ("eye", "target", "up"):
            object.__setattr__(self, k, _vec(f"camera.{k}", getattr(self, k), 3))
        _within_world("camera.eye", self.eye)
        fov = _finite("camera.fov_y", self.fov_y)
        if not 0.0 < fov < 180.0:
            raise SceneError(f"camera.fov_y must be in (0, 180) degrees, got {fov}")
        if math.tan(math.radians(fov) / 2.0) < 1 / PROJECTION_LIMIT:
            raise SceneError(f"camera.fov_y {fov} degrees is too narrow: its projection (1/tan(fov_y/2) "
                             f"> 2^100) overflows the float32 renderers; use at least "
                             f"{math.degrees(2 * math.atan(1 / PROJECTION_LIMIT)):.3g} degrees")
        near = _finite("camera.near", self.near)
        far = _finite("camera.far", self.far)
        if near <= 0:
            raise SceneError(f"camera.near must be > 0, got {near}")
        if far <= near:
            raise SceneError(f"camera.far must be > camera.near ({near}), got {far}")
        object.__setattr__(self, "fov_y", fov)
        object.__setattr__(self, "near", near)
        object.__setattr__(self, "far", far)
        if view is not None:
            return
        view_dir = np.subtract(self.target, self.eye)
        if not np.any(view_dir):
            raise SceneError(f"camera.target must differ from camera.eye, both are {list(self.eye)}")
        if not np.any(self.up):
            raise SceneError("camera.up must not be the zero vector")
        if np.linalg.norm(np.cross(view_dir, self.up)) == 0:
            raise SceneError(f"camera.up {list(self.up)} must not be parallel to the view direction "
                             f"(target - eye = {view_dir.tolist()})")

    def _check_intrinsics(self):
        k = self.intrinsics
        if isinstance(k, np.ndarray) and k.shape == (3, 3) or (
                not isinstance(k, (str, bytes, dict)) and hasattr(k, "__len__") and len(k) == 3):
            m = _matrix("camera.intrinsics", k, 3, 3)
            if m[0][1] != 0 or m[1][0] != 0 or m[2] != (0.0, 0.0, 1.0):
                raise SceneError(f"camera.intrinsics K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] "
                                 f"(no skew), got {[list(r) for r in m]}")
            k = (m[0][0], m[1][1], m[0][2], m[1][2])
        fx, fy, cx, cy = _vec("camera.intrinsics", k, 4)
        if fx <= 0 or fy <= 0:
            raise SceneError(f"camera.intrinsics: fx and fy must be > 0 (focal lengths in pixels), "
                             f"got fx={fx}, fy={fy}")
        object.__setattr__(self, "intrinsics", (fx, fy, cx, cy))
        if self.intrinsics_size is None:
            raise SceneError("camera.intrinsics_size: K is for one image size; give its (width, "
                             "height) in pixels")
        size = _items("camera.intrinsics_size", self.intrinsics_size)
        if len(size) != 2:
            raise SceneError(f"camera.intrinsics_size must be (width, height), got {list(size)}")
        object.__setattr__(self, "intrinsics_size", check_size(*size))
        w, h = self.intrinsics_size
        # the focal terms may be neither huge nor tiny; the principal point's, not huge
        for what, v, lo in (("2 fx / width", 2 * fx / w, 1 / PROJECTION_LIMIT),
                            ("2 fy / height", 2 * fy / h, 1 / PROJECTION_LIMIT),
                            ("2 (cx + 0.5) / width", 2 * (cx + 0.5) / w, 0.0),
                            ("2 (cy + 0.5) / height", 2 * (cy + 0.5) / h, 0.0)):
            if abs(v) > PROJECTION_LIMIT or abs(v) < lo:
                raise SceneError(f"camera.intrinsics {[fx, fy, cx, cy]} for a {w}x{h} image give "
                                 f"{what} = {v:.3g}, beyond 2^-100..2^100: the float32 projection "
                                 "matrix cannot hold it; check the units (pixels)")
        if self.projection != "perspective":
            raise SceneError("camera.projection must be perspective with camera.intrinsics (K is a "
                             "pinhole camera's); drop the intrinsics for an orthographic camera")
        object.__setattr__(self, "fov_y", math.degrees(2.0 * math.atan2(size[1] / 2.0, fy)))

    @classmethod
    def from_intrinsics(cls, fx, fy=None, cx=None, cy=None, width=None, height=None,
                        near: float = 0.1, far: float = 100.0, pose=None, *,
                        world_to_camera=None, axes: str = "opencv") -> "Camera":
        """A pinhole camera from OpenCV intrinsics: ``fx, fy, cx, cy`` in pixels, or a 3x3 K
        as ``fx`` (then leave fy, cx, cy out), for an image ``width`` x ``height``.

        OpenCV's conventions: camera axes x right, y down, z forward; pixel (u, v) (column
        u, row v counted from the top) has its centre at (u, v), so a camera-space point
        (X, Y, Z) lands at u = fx X/Z + cx, v = fy Y/Z + cy. ``pose`` is the camera-to-world
        4x4 (where the camera is), or give ``world_to_camera`` (the extrinsics [R | t]);
        ``axes`` says the camera axes those use. With neither, the camera sits at the world
        origin in OpenCV axes (identity extrinsics). A scene with this camera renders at
        width x height by default; at another size K is rescaled to it (the same view; see
        ``projection_matrix``).
        """
        if fy is None and cx is None and cy is None:
            k = fx
        else:
            if None in (fy, cx, cy):
                raise SceneError("Camera.from_intrinsics: give fx, fy, cx and cy, or a 3x3 K alone")
            k = (fx, fy, cx, cy)
        if width is None or height is None:
            raise SceneError("Camera.from_intrinsics: give the image width and height K is for")
        return cls(near=near, far=far, camera_to_world=pose, world_to_camera=world_to_camera,
                   axes=axes, intrinsics=k, intrinsics_size=(width, height))

    @classmethod
    def from_pose(cls, camera_to_world=None, world_to_camera=None, axes: str = "opengl",
                  **kw) -> "Camera":
        """A camera placed by a 4x4 pose: ``camera_to_world`` (the camera's position and
        orientation in the world) or ``world_to_camera`` (the view matrix, its inverse),
        exactly one. ``axes``: "opengl" (the camera looks down its -z, y up) or "opencv" (it
        looks down +z, y down). Other keywords (fov_y, near, far, projection, ...) as for
        ``Camera``."""
        if (camera_to_world is None) == (world_to_camera is None):
            raise SceneError("Camera.from_pose: give exactly one of camera_to_world or "
                             "world_to_camera")
        return cls(camera_to_world=camera_to_world, world_to_camera=world_to_camera,
                   axes=axes, **kw)

    def view_matrix(self) -> np.ndarray:
        view = self.__dict__.get("_view")
        if view is not None:
            return view.copy()
        return transforms.look_at(self.eye, self.target, self.up)

    def projection_matrix(self, width: int, height: int) -> np.ndarray:
        if self.intrinsics is not None:
            # At another size K is rescaled about the pixel edges (fx' = fx W'/W,
            # cx' = (cx + 0.5) W'/W - 0.5, and so for y), which leaves every entry of the
            # projection as it is at the size K is for: the same view, stretched if the
            # aspect ratio changes.
            return transforms.intrinsics_projection(*self.intrinsics, *self.intrinsics_size,
                                                    self.near, self.far)
        if self.projection == "orthographic":
            return transforms.orthographic(self.ortho_height, width / height, self.near, self.far)
        return transforms.perspective(self.fov_y, width / height, self.near, self.far)


# ------------------------------------------------------------------------- object
@dataclass(frozen=True, eq=False)
class Object:
    """A mesh drawn with a material, a model transform and per-object pipeline options.

    ``material`` and ``textures`` left out (None) are the mesh's own (``Mesh.material`` /
    ``Mesh.textures``: a file's, from ``Mesh.from_trimesh``), else ``Material()`` and none.

    The model transform scales (a number or [sx, sy, sz]), then rotates by ``rotate``
    degrees about x, then y, then z, then translates. Or ``model``: the object -> world
    4x4 matrix itself (rows of the matrix that multiplies column vectors, translation in
    the last column, last row [0, 0, 0, 1]), instead of translate, rotate and scale.
    """

    mesh: Mesh
    material: Material | None = None     # None: the mesh's own (Mesh.material), else Material()
    translate: tuple = (0.0, 0.0, 0.0)
    rotate: tuple = (0.0, 0.0, 0.0)
    scale: tuple | float = 1.0
    shading: str = "gouraud"
    interpolation: str = "perspective"
    cull: str | None = None          # None: "back" for closed meshes, "none" for open ones
    two_sided: bool = False
    depth_func: str = "less"
    textures: tuple | None = None          # None: the mesh's own (Mesh.textures), else ()
    model: tuple | None = None
    blend: str = "opaque"
    alpha_cutoff: float = 0.0        # fragments whose alpha is below it are discarded
    depth_write: bool | None = None  # None: True for opaque objects, False for blended ones

    def __post_init__(self):
        if not isinstance(self.mesh, Mesh):
            raise SceneError(f"object.mesh must be a Mesh, got {type(self.mesh).__name__}")
        if self.material is None:
            object.__setattr__(self, "material", self.mesh.material or Material())
        if self.textures is None:
            object.__setattr__(self, "textures", self.mesh.textures)
        if not isinstance(self.material, Material):
            raise SceneError(f"object.material must be a Material, got {type(self.material).__name__}")
        object.__setattr__(self, "textures", _items("object.textures", self.textures))
        uses = [t.use for t in self.textures if isinstance(t, Texture)]
        if len(uses) != len(self.textures):
            raise SceneError("object.textures must be Texture objects")
        dup = {u for u in uses if uses.count(u) > 1}
        if dup:
            raise SceneError(f"object.textures: at most one texture per use; {sorted(dup)} appear twice")
        if self.textures and (self.mesh.face_texcoords is None or not len(self.mesh.texcoords)):
            raise SceneError(f"object has textures but mesh {self.mesh.name!r} has no texture "
                             "coordinates")
        object.__setattr__(self, "translate", _vec("object.translate", self.translate, 3))
        object.__setattr__(self, "rotate", _vec("object.rotate", self.rotate, 3))
        s = self.scale
        if isinstance(s, (int, float)) and not isinstance(s, bool):
            s = (s, s, s)
        s = _vec("object.scale", s, 3)
        if any(c == 0 for c in s):
            raise SceneError(f"object.scale must not have a zero component, got {list(s)}")
        object.__setattr__(self, "scale", s)
        if self.model is not None:
            self._check_model()
        else:
            self._check_transform()
        _choice("object.shading", self.shading, SHADING_MODES)
        _choice("object.interpolation", self.interpolation, INTERPOLATIONS)
        if self.cull is None:
            object.__setattr__(self, "cull", "back" if self.mesh.closed else "none")
        _choice("object.cull", self.cull, CULL_MODES)
        if not isinstance(self.two_sided, bool):
            raise SceneError(f"object.two_sided must be true or false, got {self.two_sided!r}")
        _choice("object.depth_func", self.depth_func, DEPTH_FUNCS)
        _choice("object.blend", self.blend, BLEND_MODES)
        cut = _finite("object.alpha_cutoff", self.alpha_cutoff)
        if not 0.0 <= cut <= 1.0:
            raise SceneError(f"object.alpha_cutoff must be in [0, 1] (fragments of lower alpha are "
                             f"discarded; 0 keeps all), got {cut}")
        object.__setattr__(self, "alpha_cutoff", cut)
        if self.blend == "opaque" and cut == 0.0 and self.material.opacity < 1.0:
            # an opaque object ignores its alpha, as GL does without blending: say so once here
            # rather than draw a "transparent" material solid without a word
            warnings.warn(f"object (mesh {self.mesh.name!r}): material.opacity {self.material.opacity:g} "
                          "has no effect on an opaque object; give the object blend = \"alpha\" "
                          "(or alpha_cutoff) to use it", stacklevel=3)
        if self.depth_write is None:
            object.__setattr__(self, "depth_write", self.blend == "opaque")
        if not isinstance(self.depth_write, (bool, np.bool_)):
            raise SceneError(f"object.depth_write must be true or false, got {self.depth_write!r}")
        object.__setattr__(self, "depth_write", bool(self.depth_write))

    @property
    def blended(self) -> bool:
        """Whether the object's fragments are blended into the frame (blend != "opaque")."""
        return self.blend != "opaque"

    def model_matrix(self) -> np.ndarray:
        if self.model is not None:
            return np.array(self.model, dtype=np.float64)
        return transforms.model_matrix(self.translate, self.rotate, self.scale)

    def _check_model(self):
        """The checks of ``_check_transform`` for a matrix given whole: its 3x3's singular
        values (from an SVD; for translate/rotate/scale they are |scale|) and its reach."""
        if (self.translate, self.rotate, self.scale) != ((0.0,) * 3, (0.0,) * 3, (1.0,) * 3):
            raise SceneError("object.model must not be given with translate, rotate or scale (the "
                             "matrix is the whole object -> world transform): give one or the other")
        m = _matrix("object.model", self.model, 4, 4)
        object.__setattr__(self, "model", m)
        a = np.array(m)
        _affine_row("object.model", a)
        sigma = np.linalg.svd(a[:3, :3], compute_uv=False)
        problem = transforms.stretch_problem(sigma)
        if problem:
            raise SceneError(f"object.model 3x3 part, with singular values "
                             f"{[float(f'{v:.3g}') for v in sigma]}, {problem}")
        spread = float(sigma.max()) * self.mesh.radius
        shift = float(np.linalg.norm(a[:3, 3]))
        if shift + spread > transforms.WORLD_LIMIT:
            raise SceneError(f"object.model puts mesh {self.mesh.name!r} (radius {self.mesh.radius:.3g}) "
                             f"up to {shift + spread:.3g} from the origin, beyond "
                             f"{transforms.WORLD_LIMIT:.3g} (2^61): the renderers light in float32, "
                             "where eye-space distances that large overflow when squared")

    def _check_transform(self):
        """Refuse a transform the float32 renderers cannot carry out (see
        glpipe.scene.transforms: SCALE_LIMIT, WORLD_LIMIT, MAX_CONDITION)."""
        problem = transforms.stretch_problem(self.scale)
        if problem:
            raise SceneError(f"object.scale {list(self.scale)} {problem}")
        # the rotation keeps lengths, so sigma_max is the largest |scale|
        spread = max(abs(c) for c in self.scale) * self.mesh.radius
        shift = math.sqrt(sum(c * c for c in self.translate))
        if shift + spread > transforms.WORLD_LIMIT:
            key = "translate" if shift >= spread else "scale"
            raise SceneError(f"object.{key} {list(getattr(self, key))} puts mesh {self.mesh.name!r} "
                             f"(radius {self.mesh.radius:.3g}) up to {shift + spread:.3g} from the origin, "
                             f"beyond {transforms.WORLD_LIMIT:.3g} (2^61): the renderers light in "
                             "float32, where eye-space distances that large overflow when squared")


# -------------------------------------------------------------------------- scene
@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a render needs. ``width``/``height`` are the default image size: by
    default the camera's intrinsics_size when it has intrinsics, else 512."""

    objects: tuple = ()
    lights: tuple = ()
    camera: Camera = Camera()
    background: tuple = (0.0, 0.0, 0.0)
    global_ambient: tuple = (0.0, 0.0, 0.0)
    width: int | None = None
    height: int | None = None
    name: str = "scene"
    description: str = ""
    samples: int = 1
    transparency: str = "ordered"    # or "sorted": blended objects last, back to front

    def __post_init__(self):
        object.__setattr__(self, "samples", check_samples(self.samples, "scene.samples"))
        _choice("scene.transparency", self.transparency, TRANSPARENCY_ORDERS)
        object.__setattr__(self, "objects", _items("objects", self.objects))
        object.__setattr__(self, "lights", _items("lights", self.lights))
        if not isinstance(self.camera, Camera):
            raise SceneError(f"camera must be a Camera, got {type(self.camera).__name__}")
        for k in ("name", "description"):
            if not isinstance(getattr(self, k), str):
                raise SceneError(f"scene.{k} must be a string, got {getattr(self, k)!r}")
        object.__setattr__(self, "background", _color("background", self.background))
        object.__setattr__(self, "global_ambient", _color("global_ambient", self.global_ambient))
        if len(self.lights) > MAX_LIGHTS:
            raise SceneError(f"a scene may have at most {MAX_LIGHTS} lights, got {len(self.lights)}")
        for i, o in enumerate(self.objects):
            if not isinstance(o, Object):
                raise SceneError(f"objects[{i}] must be an Object, got {type(o).__name__}")
        for i, li in enumerate(self.lights):
            if not isinstance(li, Light):
                raise SceneError(f"lights[{i}] must be a Light, got {type(li).__name__}")
        size = self.camera.intrinsics_size or (DEFAULT_SIZE, DEFAULT_SIZE)
        w, h = check_size(size[0] if self.width is None else self.width,
                          size[1] if self.height is None else self.height)
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "height", h)


DEFAULT_SIZE = 512

# No driver renders larger than this per side (GL_MAX_VIEWPORT_DIMS of current ones is
# 16384 or 32768); the GL path also checks its own driver's limit.
MAX_IMAGE_SIDE = 32768


# Multisample counts a render may ask for: the standard patterns (Direct3D / Vulkan),
# which the reference reproduces; llvmpipe has 4 only (lp_rast.c, lp_sample_pos_4x).
SAMPLE_COUNTS = (1, 2, 4)


def check_samples(value, where: str = "samples") -> int:
    """A multisample count: 1 (no anti-aliasing), 2 or 4 -> int; anything else is refused."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) not in SAMPLE_COUNTS:
        raise SceneError(f"{where} must be 1, 2 or 4 (samples per pixel; 1 = no anti-aliasing), "
                         f"got {value!r}")
    return int(value)


def check_size(width, height) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise SceneError(f"image {name} must be a positive integer, got {v!r}")
        if v > MAX_IMAGE_SIDE:
            raise SceneError(f"image {name} {v} is larger than {MAX_IMAGE_SIDE} pixels, more than any "
                             "GL driver renders; render a smaller image")
    return int(width), int(height)
