"""Wavefront OBJ meshes and their MTL material libraries.

``load_obj(path)`` reads an ``.obj`` file into one :class:`~glpipe.scene.model.Mesh` (every
group together), the usemtl groups as face ranges of that mesh (:class:`ObjGroup`,
``ObjModel.split()`` gives one Mesh per material) and the materials of its mtllib files
(:class:`MtlMaterial`). ``load_mtl(path)`` reads a material library on its own.

What is read
------------
``v x y z [w]`` (``w`` is a curve weight and ignored), ``v x y z r g b`` (vertex
colours: ``Mesh.colors``, the ambient and diffuse coefficients in place of the
material's; used when every v line has them), ``vt u [v [w]]`` (``v`` defaults to 0, ``w`` is ignored),
``vn x y z`` (normalised on load), ``f`` with corners ``v``, ``v/vt``, ``v//vn`` or
``v/vt/vn`` (every corner of one face in the same form), ``o``, ``g``, ``usemtl``,
``mtllib`` (names relative to the .obj's folder; several per line), ``s`` (smoothing
groups: a number, ``off``/``0`` or ``on``), ``#`` comments (whole lines, or after
whitespace at the end of a line), blank lines, CRLF/CR line ends, a UTF-8 BOM and
backslash line continuation. Free-form geometry and the other OBJ statements that draw
nothing here (``l``, ``p``, ``vp``, ``cstype``, ``curv``, ``surf``, ``lod``, ...) are
accepted and ignored; a statement that is not OBJ at all is an error.

Decisions
---------
* Polygons of any size are triangulated as a fan from their FIRST corner, in file order
  (corners 0,1,2 then 0,2,3, ...), so a flat-shaded polygon keeps its first vertex as
  every triangle's first (provoking) vertex. ``ObjGroup`` ranges count triangles.
* Indices: positive indices may refer forward: they are checked against the whole
  file's lists once it has been read; negative (relative) indices are resolved against
  the count defined before the face's line (``-1`` = the latest). Index 0 is an error.
* Normals a face does not give (no ``vn``, or a ``vn`` of length 0) are computed:

  - flat: one Newell normal per polygon, shared by all of its triangles;
  - smooth: per vertex, the normalised sum of the Newell (area-weighted) normals of the
    polygons around it, each polygon counted once;
  - with a crease angle: per corner, the normalised sum of the area-weighted normals of
    the polygons around its vertex whose normal is within ``crease_angle`` degrees of
    the corner's own polygon normal, so polygons meeting at a sharper edge do not share
    a normal (a cube at 30 degrees comes out flat, a fine sphere smooth).

  Default (``smooth=None``, no ``crease_angle``): polygons in a smoothing group (``s 1``,
  ``s on``, ``s 2``, ...) get smooth normals shared only within their group; polygons
  after ``s off``/``s 0`` or before any ``s`` are flat. ``smooth=True`` smooths every
  computed normal and ignores ``s``; ``smooth=False`` makes every computed normal flat;
  ``crease_angle`` implies ``smooth=True``. Normals the file gives are always kept.
  A polygon of zero area has no direction: it gets (0, 0, 1) (it covers no pixels).
* Texture coordinates: ``face_texcoords`` is None when no face has ``vt``. When some
  faces have them and others do not (a textured and an untextured part), the faces
  without get (0, 0) (one extra texcoord row). Within one face, mixing corner forms is
  an error.
* ``closed`` (back faces culled): ``None`` detects it -- True when every directed edge of
  the triangles is matched by the opposite edge of another (a consistently wound,
  watertight surface), else False.
* ``usemtl`` names must be defined by the file's mtllib libraries when it has any;
  without mtllib the names are kept as labels (``materials`` is then empty).
* MTL transparency: ``d`` (dissolve, 0..1) is the material's opacity, ``Tr`` 1 - opacity
  (``d`` wins where both are given and disagree, with a warning naming the lines);
  ``MtlMaterial.blend`` is "alpha" below 1. ``map_d`` (a dissolve map) and ``d -halo``
  are not modelled: the map is ignored, ``-halo`` is an error.
* Every malformed line is a MeshError ``file:line: what was wrong and what was
  expected``; of several bad lines the first in the file is reported.

Speed: the bulk (v/vt/vn/f lines) is parsed vectorised with NumPy, in chunks; a chunk
whose lines are unusual (inline comments, ``+1``, mixed statements' forms...) is re-read
line by line, which is also what finds the exact bad line for an error. A 1,000,000
triangle file loads in a few seconds.
"""
from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from glpipe.errors import MeshError, SceneError
from glpipe.formats.inputs import check_regular, exists, read_bytes
from glpipe.scene.model import Material, Mesh

__all__ = ["load_obj", "load_mtl", "ObjModel", "ObjGroup", "MtlMaterial", "submesh", "compute_normals"]

_SKIP, _OTHER, _V, _VT, _VN, _F = range(6)
_KIND_WORD = {_V: "v", _VT: "vt", _VN: "vn", _F: "f"}
_WORD_KIND = {v: k for k, v in _KIND_WORD.items()}
_FLOAT32_MAX = float(np.finfo(np.float32).max)   # Mesh arrays are float32
_CHUNK = 1 << 17                        # lines per vectorised chunk (bounds temporaries)

# Statements that are valid OBJ but draw nothing here (lines, points, free-form
# geometry, display/render attributes): accepted and ignored.
_IGNORED = frozenset(
    "l p vp cstype deg bmat step curv curv2 surf parm trim hole scrv sp end con mg bevel "
    "c_interp d_interp lod usemap maplib shadow_obj trace_obj ctech stech call csh".split())
_STATEMENTS = "v, vt, vn, f, o, g, s, usemtl, mtllib (l, p and free-form statements are ignored)"


def _lut(chars) -> np.ndarray:
    t = np.zeros(256, bool)
    t[list(chars)] = True
    return t


_SEP = b" \t\n\x0b\x0c"
_SEP_LUT = _lut(_SEP)
_FLOAT_LUT = _lut(b"0123456789.+-eE" + _SEP)
_INT_LUT = _lut(b"0123456789-/f" + _SEP)
_DIGIT_LUT = _lut(b"0123456789")
_SLASH_OK_BEFORE_MINUS = _lut(b"/" + _SEP)
_INT_RE = re.compile(rb"[+-]?[0-9]+")
# An OBJ number: ASCII digits, an optional point and exponent. Python's float() also takes
# "1_0" (10), surrounding whitespace and non-ASCII digits; OBJ readers do not. inf and nan
# pass here to be refused with their own message (every number must be finite).
_FLOAT_RE = re.compile(rb"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf|infinity|nan)",
                       re.IGNORECASE)


def obj_float(token: bytes) -> float:
    """``float(token)`` for an OBJ or MTL number; ValueError for what OBJ does not allow."""
    if not _FLOAT_RE.fullmatch(token):
        raise ValueError(f"not an OBJ number: {token!r}")
    return float(token)
_FORM_NAMES = ("v", "v/vt", "v/vt/vn", "v//vn")
_FORM_PARTS = np.array([1, 2, 3, 2])
_FACE_EXAMPLE = '"f 1/1/1 2/2/2 3/3/3"'
_NUMBER_SPECS = {
    # statement: (allowed counts, what is expected, columns kept)
    # v keeps x y z, the 3 numbers after them (w, or r g b) and, last, how many the line had
    "v": ((3, 4, 6), 'v needs 3 coordinates like "v 1.0 2.0 3.0" (optionally w, or r g b)', 7),
    "vt": ((1, 2, 3), 'vt needs 1 to 3 numbers like "vt 0.5 0.5"', 2),
    "vn": ((3,), 'vn needs 3 numbers like "vn 0.0 0.0 1.0"', 3),
}
_LIST_NAMES = {"v": ("vertex", "vertices"), "vt": ("texture coordinate", "texture coordinates (vt)"),
               "vn": ("normal", "normals (vn)")}


class _Bad(Exception):
    """A malformed line: (line index, message); turned into a MeshError with file:line."""

    def __init__(self, index: int, message: str):
        super().__init__(index, message)
        self.index = index
        self.message = message


# ------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class MtlMaterial:
    """One ``newmtl`` of an MTL library.

    material:    Ka -> ambient, Kd -> diffuse, Ks -> specular, Ns -> shininess,
                 Ke -> emission (missing ones take ``Material``'s defaults)
    maps:        texture use -> absolute image path: map_Kd -> "diffuse", map_Ka ->
                 "ambient", map_Ks -> "specular", map_bump/bump -> "bump", map_Ke ->
                 "color" (the paths are resolved against the .mtl's folder, not checked)
    bump_height: the bump map's ``-bm`` value (1.0 without it)
    scales:      texture use -> (s, t) repetitions from a map's ``-s`` option
    where:       "file.mtl:line" of the newmtl statement

    ``d`` (dissolve) is the material's opacity, ``Tr`` (transparency) 1 - opacity; with both,
    ``d`` is used (a warning says so where they disagree). ``blend`` is "alpha" for an opacity
    below 1, else "opaque": what an Object drawing the material takes (a scene file's
    ``mesh = "file.obj"`` does).
    """

    name: str
    material: Material
    maps: dict = field(default_factory=dict)
    bump_height: float = 1.0
    scales: dict = field(default_factory=dict)
    where: str = ""

    @property
    def blend(self) -> str:
        return "alpha" if self.material.opacity < 1 else "opaque"


@dataclass(frozen=True)
class ObjGroup:
    """A run of faces under one ``o``/``g`` name and one ``usemtl`` material.

    name:     the ``g`` names (space separated) after the latest ``o``, else the ``o``
              name, else "default"
    object:   the latest ``o`` name, or None
    material: the ``usemtl`` name in effect, or None
    start, stop: the run's triangles are ``mesh.face_*[start:stop]``
    """

    name: str
    object: str | None
    material: str | None
    start: int
    stop: int

    @property
    def faces(self) -> np.ndarray:
        return np.arange(self.start, self.stop)

    @property
    def n_faces(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True, eq=False)
class ObjModel:
    """A loaded OBJ: the whole mesh, its usemtl groups and its materials."""

    mesh: Mesh
    groups: tuple = ()
    materials: dict = field(default_factory=dict)
    path: str = ""

    @property
    def material_names(self) -> list:
        """The usemtl names in order of first use (None for faces without usemtl)."""
        seen = {}
        for g in self.groups:
            seen.setdefault(g.material, None)
        return list(seen)

    def faces_of(self, material: str | None) -> np.ndarray:
        """Indices of the mesh's triangles drawn with ``material`` (None: no usemtl)."""
        runs = [g.faces for g in self.groups if g.material == material]
        return np.concatenate(runs) if runs else np.zeros(0, np.int64)

    def split(self) -> list[tuple[Mesh, str | None]]:
        """One Mesh per material, in order of first use, each with only the vertices,
        normals and texcoords its faces use; with the material's name (None for faces
        without usemtl). Look the name up in ``materials`` for its MtlMaterial."""
        out = []
        for name in self.material_names:
            label = f"{self.mesh.name}[{name if name is not None else 'no material'}]"
            out.append((submesh(self.mesh, self.faces_of(name), label), name))
        return out


def submesh(mesh: Mesh, faces, name: str | None = None) -> Mesh:
    """The triangles ``faces`` of ``mesh`` as a Mesh of their own (unused rows dropped)."""
    faces = np.asarray(faces, dtype=np.int64)

    def compact(table, rows):
        used, inverse = np.unique(table[faces], return_inverse=True)
        return rows[used], inverse.reshape(-1, 3)

    pos, fp = compact(mesh.face_positions, mesh.positions)
    nrm, fn = compact(mesh.face_normals, mesh.normals)
    if mesh.face_texcoords is not None:
        tex, ft = compact(mesh.face_texcoords, mesh.texcoords)
    else:
        tex, ft = np.zeros((0, 2), np.float32), None
    colors = None
    if mesh.colors is not None:
        used = np.unique(mesh.face_positions[faces])
        colors = mesh.colors[used]
    return Mesh(pos, nrm, fp, fn, tex, ft, closed=mesh.closed, name=name or mesh.name, colors=colors)


# ------------------------------------------------------------------------- source
class _Source:
    """A text file as bytes with line boundaries; line indices count logical lines."""

    def __init__(self, path, what: str):
        self.path = Path(path)
        self.label = str(path)
        # a FIFO or device is refused before it is opened (it would block the read);
        # a missing file is named by its absolute path
        data = read_bytes(self.path, f"{what} file", MeshError)
        if data.startswith(b"\xef\xbb\xbf"):
            data = data[3:]
        if b"\r" in data:
            data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        if not data.endswith(b"\n"):
            data += b"\n"
        buf = np.frombuffer(data, np.uint8)
        nl = np.flatnonzero(buf == 10)
        self.physical = None
        if b"\\\n" in data:
            cont = buf[nl - 1] == 92
            cont &= nl > 0
            if cont.any():
                arr = buf.copy()
                arr[nl[cont] - 1] = 32
                cont[-1] = False                      # a backslash at the end continues nothing
                arr[nl[cont]] = 32
                data = arr.tobytes()
                buf = np.frombuffer(data, np.uint8)
                physical_nl = nl
                nl = nl[~cont]
                starts = np.concatenate(([0], nl[:-1] + 1))
                self.physical = np.searchsorted(physical_nl, starts) + 1
        self.data = data
        self.buf = buf
        self.ends = nl
        self.starts = np.concatenate(([0], nl[:-1] + 1)) if len(nl) else nl
        self.n = len(nl)

    def lineno(self, i: int) -> int:
        return int(self.physical[i]) if self.physical is not None else int(i) + 1

    def raw(self, i: int) -> bytes:
        return self.data[self.starts[i]:self.ends[i]]

    def text(self, i: int) -> str:
        s = self.raw(i).decode("utf-8", "replace").strip()
        return s if len(s) <= 80 else s[:77] + "..."

    def error(self, i: int, message: str) -> MeshError:
        return MeshError(f"{self.label}:{self.lineno(i)}: {message}")

    def block(self, idx: np.ndarray) -> bytes:
        """The lines ``idx`` (ascending), each with its newline, as one bytes object."""
        if len(idx) == 0:
            return b""
        breaks = np.flatnonzero(np.diff(idx) != 1)
        first = np.concatenate(([idx[0]], idx[breaks + 1]))
        last = np.concatenate((idx[breaks], [idx[-1]]))
        s, e = self.starts[first].tolist(), (self.ends[last] + 1).tolist()
        d = self.data
        return b"".join([d[a:b] for a, b in zip(s, e)])


def _printable(name: str) -> str:
    """A file name read with surrogateescape (bytes that are not UTF-8), as a message shows it."""
    try:
        return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:                   # a surrogate surrogateescape did not make
        return name.encode("utf-8", "backslashreplace").decode("utf-8")


def _strip_comment(line: bytes) -> bytes:
    """Drop a comment: a line starting with '#', or '#' after whitespace."""
    s = line.strip()
    if s.startswith(b"#"):
        return b""
    k = s.find(b"#")
    while k > 0:
        if s[k - 1:k] in (b" ", b"\t"):
            return s[:k].rstrip()
        k = s.find(b"#", k + 1)
    return s


def _classify(src: _Source) -> np.ndarray:
    """Per line: _V/_VT/_VN/_F for a clean bulk statement, _SKIP, or _OTHER."""
    buf, starts = src.buf, src.starts
    length = src.ends - starts
    last = len(buf) - 1

    def byte(k):
        return np.where(length > k, buf[np.minimum(starts + k, last)], 10)

    c0, c1, c2 = byte(0), byte(1), byte(2)
    ws1 = (c1 == 32) | (c1 == 9)
    ws2 = (c2 == 32) | (c2 == 9)
    kinds = np.full(src.n, _OTHER, np.uint8)
    kinds[(c0 == 10) | (c0 == 35)] = _SKIP
    is_v = c0 == 118
    kinds[is_v & ws1] = _V
    kinds[is_v & (c1 == 116) & ws2] = _VT
    kinds[is_v & (c1 == 110) & ws2] = _VN
    kinds[(c0 == 102) & ws1] = _F
    return kinds


def _parse_numbers(arr: np.ndarray, dtype):
    """All whitespace-separated numbers of ``arr`` (uint8), or None if any is not one."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return np.fromstring(arr, dtype=dtype, sep=" ")
    except (ValueError, DeprecationWarning):
        return None
    except (AttributeError, TypeError):          # a NumPy without text fromstring
        try:
            return np.array(arr.tobytes().split(), dtype=dtype)
        except ValueError:
            return None


def _tokens(block: bytes):
    """Whitespace tokens of a block of lines: (bytes array, token starts, token ends,
    index of each line's first token, number of tokens after the first, per line)."""
    b = np.frombuffer(block, np.uint8)
    sep = _SEP_LUT[b]
    word = ~sep
    begin = word.copy()
    begin[1:] &= sep[:-1]
    finish = word
    finish[:-1] &= sep[1:]
    starts = np.flatnonzero(begin)
    ends = np.flatnonzero(finish) + 1
    nl = np.flatnonzero(b == 10)
    line_start = np.zeros(len(b), bool)
    line_start[0] = True
    line_start[nl[:-1] + 1] = True
    first = np.flatnonzero(line_start[starts])        # lines whose keyword is in column 0
    if len(first) != len(nl):                         # some are indented
        first = np.searchsorted(np.searchsorted(nl, starts), np.arange(len(nl)))
    counts = np.diff(np.append(first, len(starts))) - 1
    return b, starts, ends, first, counts


# -------------------------------------------------------------------------- parser
class _ObjParser:
    def __init__(self, src: _Source):
        self.src = src
        self.kinds = _classify(src)
        self.state_events = []        # (line index, object, group, material)
        self.smooth_events = []       # (line index, smoothing group number, 0 = off)
        self.usemtl_lines = []        # (line index, name)
        self.materials: dict[str, MtlMaterial] = {}
        self.libraries: list[str] = []
        self._loaded: set = set()

    # ---- statements other than the bulk ones, in file order
    def statements(self):
        src, kinds = self.src, self.kinds
        obj = grp = mat = None
        for i in np.flatnonzero(kinds == _OTHER).tolist():
            line = _strip_comment(src.raw(i))
            if not line:
                kinds[i] = _SKIP
                continue
            parts = line.split(None, 1)
            word = parts[0]
            rest = parts[1].strip() if len(parts) > 1 else b""
            name = rest.decode("utf-8", "replace")
            w = word.decode("utf-8", "replace")
            if w in _WORD_KIND:
                kinds[i] = _WORD_KIND[w]           # indented or argument-less bulk line
            elif w == "o":
                obj, grp = (name or None), None
                self.state_events.append((i, obj, grp, mat))
            elif w == "g":
                grp = " ".join(name.split()) or None
                self.state_events.append((i, obj, grp, mat))
            elif w == "usemtl":
                if not name:
                    raise _Bad(i, f'usemtl needs a material name like "usemtl red", got "{src.text(i)}"')
                mat = name
                self.usemtl_lines.append((i, name))
                self.state_events.append((i, obj, grp, mat))
            elif w == "s":
                arg = name.lower()
                if arg in ("off", "0"):
                    s = 0
                elif arg == "on":
                    s = 1
                else:
                    try:
                        if not _INT_RE.fullmatch(arg.encode()):    # int() takes "1_0"
                            raise ValueError(arg)
                        s = int(arg)
                    except ValueError:
                        raise _Bad(i, f's needs a smoothing group number, "on" or "off" like "s 1", '
                                      f'got "{src.text(i)}"') from None
                    if s < 0:
                        raise _Bad(i, f"s needs a smoothing group number >= 0 (0 = off), got {s}")
                self.smooth_events.append((i, s))
            elif w == "mtllib":
                if not name:
                    raise _Bad(i, f'mtllib needs a file name like "mtllib model.mtl", got "{src.text(i)}"')
                self._mtllib(i, rest)
            elif w in _IGNORED:
                pass
            else:
                raise _Bad(i, f'unknown statement "{w}" in "{src.text(i)}"; expected an OBJ statement: '
                              f"{_STATEMENTS}, or a # comment")

    def _mtllib(self, i: int, rest: bytes):
        base = self.src.path.parent
        whole = rest.decode("utf-8", "surrogateescape").replace("\\", "/")
        names = [whole] if exists(base / whole) else whole.split()
        for n in names:
            p = base / n
            if not exists(p):
                raise _Bad(i, f'mtllib: material library "{_printable(n)}" not found (looked for '
                              f"{_printable(str(p.absolute()))})")
            try:            # a FIFO or a directory there: said at this line, before opening
                check_regular(p, "MTL file", MeshError)
            except MeshError as e:
                raise _Bad(i, f"mtllib: {e}") from None
            key = os.path.abspath(p)
            if key in self._loaded:
                continue
            self._loaded.add(key)
            self.libraries.append(str(p))
            for m in load_mtl(p).values():
                if m.name in self.materials:
                    raise MeshError(f"{m.where}: material {m.name!r} is defined twice (first at "
                                    f"{self.materials[m.name].where})")
                self.materials[m.name] = m

    # ---- v / vt / vn
    def numbers(self, kind: int) -> np.ndarray:
        word = _KIND_WORD[kind]
        allowed, _, cols = _NUMBER_SPECS[word]
        idx = np.flatnonzero(self.kinds == kind)
        out = np.zeros((len(idx), cols), np.float64)
        for a in range(0, len(idx), _CHUNK):
            sub = idx[a:a + _CHUNK]
            got = self._fast_numbers(sub, word, allowed, cols)
            if got is None:
                got = np.array([self._slow_numbers(i, word) for i in sub.tolist()], np.float64)
                got = got.reshape(len(sub), cols)
            bad = ~(np.abs(got) <= _FLOAT32_MAX).all(axis=1)       # NaN compares False
            if bad.any():
                k = int(np.argmax(bad))
                raise _Bad(int(sub[k]), self._nonfinite(word, a + k, int(sub[k]), got[k]))
            out[a:a + len(sub)] = got
        return out

    def _nonfinite(self, word, k, i, row):
        what = _LIST_NAMES[word][0]
        if np.isfinite(row).all():          # finite, but beyond what a float32 Mesh holds
            return (f'{word} ({what} {k + 1}) has a value beyond +-{_FLOAT32_MAX:.4g} in '
                    f'"{self.src.text(i)}"; meshes are float32, every number must fit one')
        return (f'{word} ({what} {k + 1}) has a non-finite value in "{self.src.text(i)}"; '
                "every number must be finite")

    def _fast_numbers(self, idx, word, allowed, cols):
        b, starts, ends, first, counts = _tokens(self.src.block(idx))
        if len(first) != len(idx) or not np.isin(counts, allowed).all():
            return None
        arr = b.copy()
        kw = starts[first]
        arr[kw] = 32
        if len(word) == 2:
            arr[kw + 1] = 32
        if not _FLOAT_LUT[arr].all():
            return None
        vals = _parse_numbers(arr, np.float64)
        if vals is None or vals.size != counts.sum():
            return None
        if (counts == counts[0]).all():
            rows = vals.reshape(len(idx), counts[0])
            got = np.zeros((len(idx), cols))
            k = min(cols, int(counts[0]))
            got[:, :k] = rows[:, :k]
        else:
            off = np.cumsum(counts) - counts
            got = np.zeros((len(idx), cols))
            for c in range(cols):
                has = counts > c
                got[has, c] = vals[off[has] + c]
        if word == "v":
            got[:, -1] = counts
        return got

    def _slow_numbers(self, i, word):
        allowed, expected, cols = _NUMBER_SPECS[word]
        toks = _strip_comment(self.src.raw(i)).split()[1:]
        if len(toks) not in allowed:
            raise _Bad(i, f'{expected}, got "{self.src.text(i)}"')
        vals = []
        for t in toks:
            try:
                vals.append(obj_float(t))
            except ValueError:
                raise _Bad(i, f'{word}: "{t.decode("utf-8", "replace")}" is not a number in '
                              f'"{self.src.text(i)}"; {expected}') from None
        n = len(vals)
        vals = vals[:cols] + [0.0] * (cols - min(cols, len(vals)))
        if word == "v":
            vals[-1] = float(n)
        return vals

    # ---- f
    def faces(self):
        """(line index per polygon, corners per polygon, raw v, vt, vn per corner); raw
        indices as written (1-based or negative), 0 where a corner has no vt/vn."""
        idx = np.flatnonzero(self.kinds == _F)
        res = []
        for a in range(0, len(idx), _CHUNK):
            sub = idx[a:a + _CHUNK]
            got = self._fast_faces(sub)
            if got is None:
                got = self._slow_faces(sub)
            res.append(got)
        if not res:
            z = np.zeros(0, np.int64)
            return z, z, z, z, z
        counts = np.concatenate([r[0] for r in res])
        return (idx, counts, *(np.concatenate([r[k] for r in res]) for k in (1, 2, 3)))

    def _fast_faces(self, idx):
        block = self.src.block(idx)
        b, starts, ends, first, counts = _tokens(block)
        n = len(idx)
        if len(first) != n or (counts < 3).any() or not _INT_LUT[b].all():
            return None
        if block.count(b"f") != n:                     # 'f' only as the keyword
            return None
        corner = np.ones(len(starts), bool)
        corner[first] = False
        cs, ce = starts[corner], ends[corner]
        sp = np.flatnonzero(b == 47)
        if sp.size:
            if (b[cs] == 47).any() or (b[ce - 1] == 47).any():
                return None
            nsl = np.searchsorted(sp, ce) - np.searchsorted(sp, cs)
            dbl = sp[:-1][np.diff(sp) == 1]
            nd = np.searchsorted(dbl, ce) - np.searchsorted(dbl, cs)
        else:
            nsl = nd = np.zeros(len(cs), np.int64)
        form = np.full(len(cs), -1, np.int64)
        form[nsl == 0] = 0
        form[nsl == 1] = 1
        form[(nsl == 2) & (nd == 0)] = 2
        form[(nsl == 2) & (nd == 1)] = 3
        if (form < 0).any():
            return None
        minus = np.flatnonzero(b == 45)
        if minus.size and not (_SLASH_OK_BEFORE_MINUS[b[minus - 1]].all()
                               and _DIGIT_LUT[b[minus + 1]].all()):
            return None
        line_form = form[first - np.arange(n)]
        if (form != np.repeat(line_form, counts)).any():
            return None
        parts = _FORM_PARTS[form]
        arr = b.copy()
        arr[starts[first]] = 32
        arr[sp] = 32
        vals = _parse_numbers(arr, np.int64)
        if vals is None or vals.size != parts.sum() or (np.abs(vals) >= 2 ** 31).any():
            return None
        po = np.cumsum(parts) - parts
        v = vals[po]
        t = np.zeros_like(v)
        nn = np.zeros_like(v)
        m = (form == 1) | (form == 2)
        t[m] = vals[po[m] + 1]
        if (t[m] == 0).any():
            return None
        m = form == 2
        nn[m] = vals[po[m] + 2]
        m3 = form == 3
        nn[m3] = vals[po[m3] + 1]
        if (v == 0).any() or (nn[m | m3] == 0).any():
            return None
        return counts, v, t, nn

    def _slow_faces(self, idx):
        counts, vs, ts, ns = [], [], [], []
        for i in idx.tolist():
            for c, (v, t, n) in enumerate(self._slow_face(i)):
                vs.append(v)
                ts.append(t)
                ns.append(n)
            counts.append(c + 1)
        a = lambda x: np.array(x, np.int64)
        return a(counts), a(vs), a(ts), a(ns)

    def _slow_face(self, i):
        src = self.src
        corners = _strip_comment(src.raw(i)).split()[1:]
        if len(corners) < 3:
            raise _Bad(i, f'f needs at least 3 corners like {_FACE_EXAMPLE}, got "{src.text(i)}"')
        out = []
        form0 = None
        for c in corners:
            parts = c.split(b"/")
            form = None
            if len(parts) == 1:
                form = 0
            elif len(parts) == 2:
                form = 1
            elif len(parts) == 3:
                form = 3 if parts[1] == b"" else 2
            ok = form is not None and all(_INT_RE.fullmatch(p) for k, p in enumerate(parts)
                                          if not (form == 3 and k == 1))
            cs = c.decode("utf-8", "replace")
            if not ok:
                raise _Bad(i, f'bad face corner "{cs}" in "{src.text(i)}"; expected v, v/vt, v//vn or '
                              f"v/vt/vn with integer indices, like {_FACE_EXAMPLE}")
            if form0 is None:
                form0, c0 = form, cs
            elif form != form0:
                raise _Bad(i, f'face corners mix forms ("{c0}" is {_FORM_NAMES[form0]}, "{cs}" is '
                              f'{_FORM_NAMES[form]}) in "{src.text(i)}"; every corner of a face must '
                              "have the same form")
            for p, word in zip(parts, ("v", "vt" if form != 3 else "vn", "vn")):
                digits = len(p.lstrip(b"+-").lstrip(b"0"))
                if digits > 40:      # printed whole below; and int() refuses 4300+ digits
                    raise _Bad(i, f'{_LIST_NAMES[word][0]} index of {digits} digits out of range in '
                                  f'"{src.text(i)}"')
            nums = [int(p) if p else 0 for p in parts]
            for value, word in zip(nums, ("v", "vt" if form != 3 else "vn", "vn")):
                if abs(value) >= 2 ** 31:
                    raise _Bad(i, f'{_LIST_NAMES[word][0]} index {value} out of range in "{src.text(i)}"')
            v = nums[0]
            t = nums[1] if form in (1, 2) else 0
            n = nums[2] if form in (2, 3) else 0
            for value, word, present in ((v, "v", True), (t, "vt", form in (1, 2)),
                                         (n, "vn", form in (2, 3))):
                if present and value == 0:
                    raise _Bad(i, f'{_LIST_NAMES[word][0]} index 0 in "{src.text(i)}": OBJ indices '
                                  "start at 1 (negative ones count back from the latest defined)")
            out.append((v, t, n))
        return out


def _resolve(p: _ObjParser, raw, corner_line, kind, total):
    """1-based / negative raw indices -> 0-based, checked; raw 0 (absent) -> -1."""
    word = _KIND_WORD[kind]
    what, plural = _LIST_NAMES[word]
    out = np.where(raw > 0, raw - 1, -1)
    bad_pos = raw > total
    neg = raw < 0
    first_bad = None
    if neg.any():
        before = np.cumsum(p.kinds == kind)[corner_line[neg]]   # face lines are not `kind`
        res = before + raw[neg]
        out[neg] = res
        bad = np.flatnonzero(neg)[res < 0]
        if bad.size:
            k = int(bad[0])
            first_bad = (k, f"{what} index {int(raw[k])} out of range "
                            f"({int(before[res < 0][0])} {plural} defined before this line)")
    if bad_pos.any():
        k = int(np.argmax(bad_pos))
        if first_bad is None or k < first_bad[0]:
            first_bad = (k, f"{what} index {int(raw[k])} out of range (the file defines {total} {plural})")
    if first_bad is not None:
        k, msg = first_bad
        raise _Bad(int(corner_line[k]), f'{msg} in "{p.src.text(int(corner_line[k]))}"')
    return out


def _run(fn, errors):
    try:
        return fn()
    except _Bad as e:
        errors.append(e)
        return None


# ------------------------------------------------------------------------ normals
def _unit(v: np.ndarray) -> np.ndarray:
    """Rows normalised; zero rows become (0, 0, 1)."""
    length = np.linalg.norm(v, axis=1)
    out = np.zeros_like(v)
    ok = length > 0
    out[ok] = v[ok] / length[ok, None]
    out[~ok] = (0.0, 0.0, 1.0)
    return out


def _crease_sums(gkey, cpoly, unit, area, cos_t):
    """Per corner: sum of ``area`` normals of the polygons at the same key (vertex)
    whose unit normal is within the crease of the corner's own."""
    order = np.argsort(gkey, kind="stable")
    sk = gkey[order]
    gstart = np.concatenate(([0], np.flatnonzero(np.diff(sk)) + 1))
    gsize = np.diff(np.append(gstart, len(sk)))
    out = np.zeros((len(gkey), 3))
    budget = 1 << 21
    for d in np.unique(gsize).tolist():
        gs = gstart[gsize == d]
        if d * d <= budget:
            step = max(1, budget // (d * d))
            for k in range(0, len(gs), step):
                m = order[gs[k:k + step, None] + np.arange(d)]      # (g, d) corners
                u, w = unit[cpoly[m]], area[cpoly[m]]
                mask = (np.einsum("gik,gjk->gij", u, u) >= cos_t).astype(np.float64)
                out[m] = mask @ w
        else:                                                     # a huge fan: rows in chunks
            rows = max(1, budget // d)
            for g in gs.tolist():
                m = order[g:g + d]
                u, w = unit[cpoly[m]], area[cpoly[m]]
                for r in range(0, d, rows):
                    mask = (u[r:r + rows] @ u.T >= cos_t).astype(np.float64)
                    out[m[r:r + rows]] = mask @ w
    return out


def _computed_normals(pos, counts, cv, c0, c1, c2, tri_poly, need, smooth_key, cos_t):
    """Normals for the corners in ``need``: (rows to append, index into them per needed
    corner). smooth_key per polygon: 0 = flat, >0 = smoothing group."""
    n_poly = len(counts)
    a = pos[cv[c0]]
    tri_n = np.cross(pos[cv[c1]] - a, pos[cv[c2]] - a)            # twice the area
    if len(tri_n) == n_poly:
        poly_n = tri_n
    else:
        poly_n = np.add.reduceat(tri_n, np.cumsum(counts - 2) - (counts - 2), axis=0) \
            if len(tri_n) else np.zeros((n_poly, 3))
    unit = _unit(poly_n)
    cpoly = np.repeat(np.arange(n_poly), counts)
    need_idx = np.flatnonzero(need)
    rows, index = [], np.empty(len(need_idx), np.int64)
    nflat = smooth_key[cpoly[need_idx]] == 0
    base = 0
    if nflat.any():                                               # one normal per polygon
        polys, inv = np.unique(cpoly[need_idx[nflat]], return_inverse=True)
        rows.append(unit[polys])
        index[nflat] = inv
        base = len(polys)
    if (~nflat).any():
        sm = np.flatnonzero(smooth_key[cpoly] > 0)                # every smooth corner counts
        gkey = smooth_key[cpoly[sm]].astype(np.int64) * (len(pos) + 1) + cv[sm]
        where = np.full(len(cv), -1, np.int64)
        where[sm] = np.arange(len(sm))
        wanted = where[need_idx[~nflat]]
        if cos_t is None:
            keys, first, inv = np.unique(gkey, return_index=True, return_inverse=True)
            sums = np.stack([np.bincount(inv, poly_n[cpoly[sm], k], len(keys)) for k in range(3)], 1)
            used, inv2 = np.unique(inv[wanted], return_inverse=True)
            vec = sums[used]
            zero = ~(np.linalg.norm(vec, axis=1) > 0)       # cancelling polygons: take one's own
            vec[zero] = unit[cpoly[sm[first[used[zero]]]]]
            rows.append(_unit(vec))
            index[~nflat] = base + inv2
        else:
            sums = _crease_sums(gkey, cpoly[sm], unit, poly_n, cos_t)[wanted]
            zero = ~(np.linalg.norm(sums, axis=1) > 0)
            sums[zero] = unit[cpoly[need_idx[~nflat]][zero]]
            vec = _unit(sums).astype(np.float32)
            keys = np.ascontiguousarray(vec).view(np.dtype((np.void, 12))).ravel()
            _, first, inv2 = np.unique(keys, return_index=True, return_inverse=True)
            rows.append(vec[first])
            index[~nflat] = base + inv2.ravel()
    return (np.concatenate(rows) if rows else np.zeros((0, 3))), index


def compute_normals(positions, polygons, smooth: bool = True, crease_angle: float | None = None):
    """Normals for a mesh of polygons as ``load_obj`` computes them for faces without ``vn``.

    positions (V, 3); polygons (P, k) vertex indices, k >= 3, counter-clockwise, fan
    triangulated from the first corner. ``smooth=False``: one Newell normal per polygon;
    ``smooth=True``: per vertex, the normalised sum of the polygons' area-weighted
    normals; ``crease_angle`` (degrees, implies smooth): per corner, only the polygons
    within that angle of the corner's own. Returns (normals (N, 3) unit, face_normals
    (T, 3) int: per triangle corner an index into normals, T = P*(k-2)).
    """
    pos = np.asarray(positions, np.float64)
    poly = np.asarray(polygons, np.int64)
    n_poly, k = poly.shape
    cos_t = None
    if crease_angle is not None:
        if isinstance(crease_angle, bool) or not isinstance(crease_angle, (int, float, np.number)) \
                or not math.isfinite(crease_angle) or not 0 <= crease_angle <= 180:
            raise MeshError(f"crease_angle must be a number of degrees in [0, 180], got {crease_angle!r}")
        if smooth is False:
            raise MeshError("crease_angle needs smooth normals; it cannot be combined with smooth=False")
        cos_t = math.cos(math.radians(crease_angle)) - 1e-6
        smooth = True
    counts = np.full(n_poly, k, np.int64)
    cv = poly.reshape(-1)
    tri_poly = np.repeat(np.arange(n_poly), k - 2)
    j = np.tile(np.arange(1, k - 1), n_poly)
    c0 = tri_poly * k
    c1 = c0 + j
    c2 = c1 + 1
    key = np.full(n_poly, 1 if smooth else 0, np.int64)
    rows, index = _computed_normals(pos, counts, cv, c0, c1, c2, tri_poly, np.ones(len(cv), bool),
                                    key, cos_t)
    return rows, np.stack([index[c0], index[c1], index[c2]], axis=1)


def _is_closed(fp: np.ndarray, nv: int) -> bool:
    if not len(fp):
        return False
    a, b = fp.astype(np.int64), np.roll(fp, -1, axis=1).astype(np.int64)
    fwd = np.sort((a * nv + b).ravel())
    rev = np.sort((b * nv + a).ravel())
    return bool(np.array_equal(fwd, rev))


# -------------------------------------------------------------------------- loader
def load_obj(path, crease_angle: float | None = None, smooth: bool | None = None,
             closed: bool | None = None) -> ObjModel:
    """Read a Wavefront OBJ file (and its mtllib libraries); see the module docstring.

    crease_angle: degrees in [0, 180]: computed normals are smooth except across edges
                  sharper than this (implies smooth=True)
    smooth:       None: use the file's ``s`` smoothing groups; True: smooth every
                  computed normal; False: flat (one Newell normal per polygon)
    closed:       the mesh's closed flag; None detects a watertight surface
    """
    if smooth is not None:
        if not isinstance(smooth, (bool, np.bool_)):
            raise MeshError(f"load_obj: smooth must be True, False or None, got {smooth!r}")
        smooth = bool(smooth)
    if closed is not None:
        if not isinstance(closed, (bool, np.bool_)):
            raise MeshError(f"load_obj: closed must be True, False or None, got {closed!r}")
        closed = bool(closed)
    cos_t = None
    if crease_angle is not None:
        if isinstance(crease_angle, bool) or not isinstance(crease_angle, (int, float, np.number)) \
                or not math.isfinite(crease_angle) or not 0 <= crease_angle <= 180:
            raise MeshError(f"load_obj: crease_angle must be a number of degrees in [0, 180], "
                            f"got {crease_angle!r}")
        if smooth is False:
            raise MeshError("load_obj: crease_angle needs smooth normals; it cannot be combined "
                            "with smooth=False")
        cos_t = math.cos(math.radians(crease_angle)) - 1e-6
    src = _Source(path, "OBJ")
    p = _ObjParser(src)
    try:
        return _build(p, src, cos_t, smooth, closed)
    except _Bad as e:
        raise src.error(e.index, e.message) from None


def _build(p: _ObjParser, src: _Source, cos_t, smooth, closed) -> ObjModel:
    errors: list[_Bad] = []
    # If a statement line is bad, the lines after it are not classified, but every
    # error the bulk parsers find before it is still genuine: report the first of all.
    _run(p.statements, errors)
    v = _run(lambda: p.numbers(_V), errors)
    vt = _run(lambda: p.numbers(_VT), errors)
    vn = _run(lambda: p.numbers(_VN), errors)
    faces = _run(p.faces, errors)
    if errors:
        raise min(errors, key=lambda e: e.index)
    v, colors = _vertex_colors(p, v)
    poly_line, counts, rv, rt, rn = faces
    if not len(counts):
        raise MeshError(f"{src.label}: no faces; a mesh needs f statements like {_FACE_EXAMPLE} "
                        "(l and p elements are not drawn)")
    corner_line = np.repeat(poly_line, counts)
    errors = []
    cv = _run(lambda: _resolve(p, rv, corner_line, _V, len(v)), errors)
    ct = _run(lambda: _resolve(p, rt, corner_line, _VT, len(vt)), errors)
    cn = _run(lambda: _resolve(p, rn, corner_line, _VN, len(vn)), errors)
    if errors:
        raise min(errors, key=lambda e: e.index)

    known = p.materials
    if p.libraries:
        for i, name in p.usemtl_lines:
            if name not in known:
                have = ", ".join(sorted(known)) or "none"
                raise _Bad(i, f'usemtl "{name}" is not defined in the material libraries '
                              f"({', '.join(p.libraries)} define: {have})")

    # fan triangulation from each polygon's first corner
    n_poly = len(counts)
    ntri = counts - 2
    off = np.cumsum(counts) - counts
    tri_poly = np.repeat(np.arange(n_poly), ntri)
    j = np.arange(len(tri_poly)) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
    c0 = off[tri_poly]
    c1 = c0 + j
    c2 = c1 + 1

    # normals: the file's, normalised; computed where a corner has none (or a zero one)
    nlen = np.linalg.norm(vn, axis=1)
    normals = vn / np.where(nlen > 0, nlen, 1.0)[:, None]
    need = cn < 0
    if len(vn):
        need |= ~(nlen > 0)[np.maximum(cn, 0)]
    cn = cn.copy()
    if need.any():
        if smooth is True or cos_t is not None:
            key = np.ones(n_poly, np.int64)
        elif smooth is False:
            key = np.zeros(n_poly, np.int64)
        else:
            key = np.zeros(n_poly, np.int64)
            if p.smooth_events:
                ev_line = np.array([e[0] for e in p.smooth_events])
                ev_val = np.array([e[1] for e in p.smooth_events], np.int64)
                _, dense = np.unique(ev_val, return_inverse=True)
                dense = np.where(ev_val > 0, dense + 1, 0)
                k = np.searchsorted(ev_line, poly_line) - 1
                key = np.where(k >= 0, dense[np.maximum(k, 0)], 0)
        rows, index = _computed_normals(v, counts, cv, c0, c1, c2, tri_poly, need, key, cos_t)
        cn[need] = len(normals) + index
        normals = np.concatenate([normals, rows])

    # texture coordinates: None without any vt; (0, 0) for faces without when mixed
    has_t = ct >= 0
    tex = vt
    ft = None
    if has_t.any():
        if not has_t.all():
            tex = np.concatenate([vt, np.zeros((1, 2))])
            ct = np.where(has_t, ct, len(vt))
        ft = np.stack([ct[c0], ct[c1], ct[c2]], axis=1)

    fp = np.stack([cv[c0], cv[c1], cv[c2]], axis=1)
    fn = np.stack([cn[c0], cn[c1], cn[c2]], axis=1)
    if closed is None:
        closed = _is_closed(fp, len(v))
    mesh = Mesh(v, normals, fp, fn, tex, ft, closed=bool(closed), name=src.path.stem, colors=colors)
    return ObjModel(mesh=mesh, groups=_groups(p, poly_line, tri_poly), materials=dict(known),
                    path=str(src.path))


def _vertex_colors(p: _ObjParser, v: np.ndarray):
    """Split the v rows into positions and ``v x y z r g b`` colours (None unless every
    v line has them: a file mixing coloured and plain vertices has no colour for the
    plain ones, and keeps its material, as before colours were read)."""
    has = v[:, -1] == 6
    if not has.any():
        return v[:, :3], None
    if not has.all():
        i = int(np.flatnonzero(p.kinds == _V)[int(np.argmin(has))])
        warnings.warn(f"{p.src.label}:{p.src.lineno(i)}: vertex colours ignored: some v lines have "
                      "r g b and others (like this one) do not; give them on every v line",
                      stacklevel=4)
        return v[:, :3], None
    rgb = v[:, 3:6]
    if (rgb < 0).any():
        k = int(np.argmax((rgb < 0).any(axis=1)))
        i = int(np.flatnonzero(p.kinds == _V)[k])
        raise _Bad(i, f'vertex colour (r g b) must not be negative, got "{p.src.text(i)}"')
    return v[:, :3], rgb


def _groups(p: _ObjParser, poly_line, tri_poly) -> tuple:
    states = [(None, None, None)] + [e[1:] for e in p.state_events]
    ids: dict = {}
    dense = np.array([ids.setdefault(s, len(ids)) for s in states], np.int64)
    ev_line = np.array([e[0] for e in p.state_events], np.int64)
    poly_state = dense[np.searchsorted(ev_line, poly_line)]      # 0 = before any event
    tri_state = poly_state[tri_poly]
    if not len(tri_state):
        return ()
    cut = np.flatnonzero(np.diff(tri_state)) + 1
    starts = np.concatenate(([0], cut))
    stops = np.append(cut, len(tri_state))
    by_id = {i: s for s, i in ids.items()}
    out = []
    for a, b in zip(starts.tolist(), stops.tolist()):
        obj, grp, mat = by_id[int(tri_state[a])]
        out.append(ObjGroup(name=grp or obj or "default", object=obj, material=mat, start=a, stop=b))
    return tuple(out)


# ----------------------------------------------------------------------------- MTL
_MAP_USES = {"map_kd": "diffuse", "map_ka": "ambient", "map_ks": "specular", "map_ke": "color",
             "map_bump": "bump", "bump": "bump"}
_COLORS = {"ka": "ambient", "kd": "diffuse", "ks": "specular", "ke": "emission"}
# Accepted and ignored: illumination model, optical density, transmission filter, other
# maps (map_d, the dissolve map, among them), PBR extensions.
_MTL_IGNORED = frozenset(
    "illum ni tf sharpness map_ns map_d map_tr map_opacity disp decal refl map_refl norm "
    "map_norm pr pm ps pc pcr aniso anisor map_pr map_pm map_ps map_rma map_orm".split())
# map options: name -> number of arguments (o/s/t take 1 to 3 numbers)
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
                "-imfchan": 1, "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}
_MTL_STATEMENTS = ("newmtl, Ka, Kd, Ks, Ke, Ns, d, Tr, illum, Ni, map_Ka, map_Kd, map_Ks, map_Ke, "
                   "map_bump/bump")


def load_mtl(path) -> dict[str, MtlMaterial]:
    """Read an MTL material library: {name: MtlMaterial}, in file order."""
    src = _Source(path, "MTL")
    base = src.path.parent
    out: dict[str, MtlMaterial] = {}
    cur = None

    def finish():
        if cur is None:
            return
        given = cur["opacity"]
        if "d" in given:
            cur["values"]["opacity"] = given["d"][0]
            if "tr" in given and abs((1.0 - given["tr"][0]) - given["d"][0]) > 1e-6:
                warnings.warn(f"{src.label}:{src.lineno(given['tr'][1])}: material {cur['name']!r}: Tr "
                              f"{given['tr'][0]:g} ignored: d {given['d'][0]:g} (line "
                              f"{src.lineno(given['d'][1])}) gives the opacity, and Tr should be 1 - d; "
                              "remove one of them", stacklevel=3)
        elif "tr" in given:
            cur["values"]["opacity"] = 1.0 - given["tr"][0]
        try:
            mat = Material(**cur["values"])
        except SceneError as e:
            raise src.error(cur["line"], f"material {cur['name']!r}: {e}") from None
        out[cur["name"]] = MtlMaterial(name=cur["name"], material=mat, maps=cur["maps"],
                                       bump_height=cur["bump"], scales=cur["scales"],
                                       where=f"{src.label}:{src.lineno(cur['line'])}")

    for i in range(src.n):
        line = _strip_comment(src.raw(i))
        if not line:
            continue
        toks = line.split()
        word = toks[0].decode("utf-8", "replace")
        w = word.lower()
        args = toks[1:]
        text = src.text(i)
        if w == "newmtl":
            finish()
            name = line.split(None, 1)[1].strip().decode("utf-8", "replace") if args else ""
            if not name:
                raise src.error(i, f'newmtl needs a material name like "newmtl red", got "{text}"')
            if name in out:
                raise src.error(i, f"material {name!r} is defined twice (first at {out[name].where})")
            cur = dict(name=name, line=i, values={}, maps={}, bump=1.0, scales={}, opacity={})
            continue
        if w not in _COLORS and w not in ("ns", "d", "tr") and w not in _MAP_USES and w not in _MTL_IGNORED:
            raise src.error(i, f'unknown statement "{word}" in "{text}"; expected an MTL statement: '
                               f"{_MTL_STATEMENTS}, or a # comment")
        if w in _MTL_IGNORED:
            continue
        if cur is None:
            raise src.error(i, f'{word} before any newmtl; a material starts with "newmtl NAME"')
        if w in _COLORS:
            if args and args[0].lower() in (b"spectral", b"xyz"):
                raise src.error(i, f"{word}: {args[0].decode()} colours are not supported; give r g b "
                                   f'like "{word} 0.8 0.8 0.8"')
            vals = _mtl_numbers(src, i, word, args, (1, 3), f'{word} needs 3 numbers like "{word} 0.8 0.8 '
                                f'0.8" (or 1 for grey)')
            if len(vals) == 1:
                vals = vals * 3
            if any(x < 0 for x in vals):
                raise src.error(i, f'{word} must not be negative, got "{text}"')
            cur["values"][_COLORS[w]] = tuple(vals)
        elif w in ("d", "tr"):
            what = "the dissolve: the opacity" if w == "d" else "the transparency: 1 - the opacity"
            if w == "d" and args and args[0].lower() == b"-halo":
                raise src.error(i, f'd -halo (a dissolve that depends on the view) is not supported; '
                                   f'give a constant like "d 0.5", got "{text}"')
            (f,) = _mtl_numbers(src, i, word, args, (1,), f'{word} needs 1 number ({what}, 0 to 1) '
                                f'like "{word} 0.5"')
            if not 0.0 <= f <= 1.0:
                raise src.error(i, f'{word} ({what}) must be between 0 and 1, got "{text}"')
            cur["opacity"][w] = (f, i)
        elif w == "ns":
            (f,) = _mtl_numbers(src, i, word, args, (1,), f'{word} needs 1 number (the Phong exponent) '
                                f'like "{word} 32"')
            if f < 0:
                raise src.error(i, f'{word} (the Phong exponent) must be >= 0, got "{text}"')
            cur["values"]["shininess"] = f
        else:
            use = _MAP_USES[w]
            file, opts = _map_args(src, i, word, line)
            cur["maps"][use] = os.path.abspath(base / file.replace("\\", "/"))
            if "-bm" in opts and use == "bump":
                cur["bump"] = opts["-bm"][0]
            if "-s" in opts:
                s = opts["-s"]
                cur["scales"][use] = (s[0], s[1] if len(s) > 1 else s[0])
    finish()
    return out


def _mtl_numbers(src, i, word, args, allowed, expected):
    if len(args) not in allowed:
        raise src.error(i, f'{expected}, got "{src.text(i)}"')
    try:
        vals = [obj_float(a) for a in args]
    except ValueError:
        raise src.error(i, f'{expected}, got "{src.text(i)}"') from None
    if not all(math.isfinite(x) for x in vals):
        raise src.error(i, f'{word} has a non-finite value in "{src.text(i)}"; every number must be finite')
    return vals


def _map_args(src, i, word, line: bytes):
    """A map statement's options {-opt: [values]} and its file name (may hold spaces)."""
    toks = line.split()[1:]
    opts = {}
    k = 0
    while k < len(toks) and toks[k].startswith(b"-") and k + 1 < len(toks):
        name = toks[k].decode("utf-8", "replace").lower()
        if name not in _MAP_OPTIONS:
            raise src.error(i, f'{word}: unknown option "{name}" in "{src.text(i)}"; options are '
                               f"{', '.join(_MAP_OPTIONS)}")
        n = _MAP_OPTIONS[name]
        vals = []
        k += 1
        while len(vals) < n and k < len(toks) - 1:
            t = toks[k]
            if name in ("-o", "-s", "-t", "-bm", "-boost", "-mm"):
                try:
                    vals.append(obj_float(t))
                except ValueError:
                    break
            else:
                vals.append(t.decode("utf-8", "replace"))
            k += 1
        if not vals or (name == "-mm" and len(vals) != 2) or (
                name in ("-o", "-s", "-t", "-bm", "-boost", "-mm")
                and not all(abs(x) <= _FLOAT32_MAX for x in vals)):        # NaN compares False
            finite = (", each finite (within +-3.4e38)"
                      if name in ("-o", "-s", "-t", "-bm", "-boost", "-mm") else "")
            raise src.error(i, f'{word}: option {name} needs {"1 to 3 numbers" if n == 3 else n} '
                               f'value(s) before the file name{finite}, got "{src.text(i)}"')
        opts[name] = vals
    if k >= len(toks):
        raise src.error(i, f'{word} needs an image file name like "{word} wood.png", got "{src.text(i)}"')
    # the file name is the rest of the line (it may contain spaces)
    rest = line.split(None, 1)[1]
    for _ in range(k):
        rest = rest.split(None, 1)[1]
    return rest.strip().decode("utf-8", "surrogateescape"), opts
