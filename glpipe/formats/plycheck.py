"""A PLY file's structure checked before trimesh reads it (issue 22.4).

trimesh's PLY reader is lenient where glpipe must not be: a face index -1 wraps to the
last vertex and renders, a header claiming more rows than the file holds reads the rows
there are, and non-finite positions are dropped with their faces (the file then "has no
triangles"). ``check_ply(data, path)`` walks the header and every element's rows as the
PLY format lays them out (ASCII or binary, either byte order) and raises a MeshError
naming the file, the element and the row for:

* a file shorter than its header says (an element with fewer rows, or rows cut short);
* a ``vertex`` whose x, y or z is NaN or infinite;
* a ``face`` index (``vertex_indices`` / ``vertex_index``) that is negative or not below
  the number of vertices.

Files whose header it cannot follow (no ``end_header``, an unknown type or format) are
left to trimesh, which reports them.
"""
from __future__ import annotations

import numpy as np

from glpipe.errors import MeshError

__all__ = ["check_ply"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FACE_LISTS = ("vertex_indices", "vertex_index")
_FIX = "re-export the file, or repair it"


class _Unknown(Exception):
    """The header is not one this check follows; trimesh gets the file as it is."""


def _header(data: bytes):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise _Unknown
    nl = data.find(b"\n", end)
    body = len(data) if nl < 0 else nl + 1
    fmt, elements = None, []
    for raw in data[:end].decode("ascii", "replace").splitlines()[1:]:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            try:
                count = int(words[2])
            except ValueError:
                raise _Unknown from None
            if count < 0:
                raise _Unknown
            elements.append((words[1], count, []))
        elif words[0] == "property" and elements:
            if len(words) == 5 and words[1] == "list" and words[2] in _TYPES and words[3] in _TYPES:
                elements[-1][2].append((words[4], _TYPES[words[2]], _TYPES[words[3]]))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append((words[2], _TYPES[words[1]], None))
            else:
                raise _Unknown
        else:
            raise _Unknown
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _Unknown
    return fmt, elements, body


def _short(path, name, count, row, unit="rows"):
    unit = unit if count != 1 else unit[:-1]
    return MeshError(f"{path}: truncated PLY file: the header says element {name!r} has {count} "
                     f"{unit}, the file ends after {row}; {_FIX}")


def _ascii_rows(tokens, start, name, count, props, path):
    """The element's columns (name -> array per row, lists as 2-D arrays or lists of rows)
    and the index of the first token after it."""
    pos = start
    if all(kind is None for _, _, kind in props):
        n = len(props)
        need = count * n
        if len(tokens) - pos < need:
            raise _short(path, name, count, (len(tokens) - pos) // max(n, 1))
        block = np.asarray(tokens[pos:pos + need]).reshape(count, n) if n else np.zeros((count, 0))
        return {p[0]: block[:, j] for j, p in enumerate(props)}, pos + need
    if len(props) == 1 and count and pos < len(tokens):
        # one list per row, all of one length (a triangle or quad mesh): in one piece
        pname = props[0][0]
        try:
            k = int(tokens[pos])
        except ValueError:
            k = -1
        need = count * (k + 1)
        if k >= 0 and len(tokens) - pos >= need:
            try:
                block = np.asarray(tokens[pos:pos + need]).reshape(count, k + 1).astype(np.int64)
            except ValueError:
                block = None
            if block is not None and (block[:, 0] == k).all():
                return {pname: block[:, 1:]}, pos + need
    cols = {p[0]: [] for p in props}
    for row in range(count):
        for pname, ctype, item in props:
            if pos >= len(tokens):
                raise _short(path, name, count, row)
            if item is None:
                cols[pname].append(tokens[pos])
                pos += 1
                continue
            try:
                k = int(tokens[pos])
            except ValueError:
                raise MeshError(f"{path}: PLY element {name!r} row {row}: list length "
                                f"{tokens[pos].decode('ascii', 'replace')!r} is not an integer; "
                                f"{_FIX}") from None
            if k < 0 or len(tokens) - pos - 1 < k:
                raise _short(path, name, count, row)
            cols[pname].append(tokens[pos + 1:pos + 1 + k])
            pos += 1 + k
    return cols, pos


def _binary_rows(data, start, name, count, props, path, order):
    pos = start
    if all(kind is None for _, _, kind in props):
        dt = np.dtype([(f"p{j}", order + t) for j, (_, t, _) in enumerate(props)])
        need = count * dt.itemsize
        if len(data) - pos < need:
            raise _short(path, name, count, (len(data) - pos) // max(dt.itemsize, 1))
        rows = np.frombuffer(data, dt, count, pos)
        return {p[0]: rows[f"p{j}"] for j, p in enumerate(props)}, pos + need
    if len(props) == 1 and count:
        # one list per row, all of one length: in one piece
        pname, ctype, item = props[0]
        ct, it = np.dtype(order + ctype), np.dtype(order + item)
        if len(data) - pos >= ct.itemsize:
            k = int(np.frombuffer(data, ct, 1, pos)[0])
            dt = np.dtype([("n", ct), ("i", it, (max(k, 0),))])
            if k >= 0 and len(data) - pos >= count * dt.itemsize:
                rows = np.frombuffer(data, dt, count, pos)
                if (rows["n"] == k).all():
                    return {pname: rows["i"].reshape(count, k)}, pos + count * dt.itemsize
    cols = {p[0]: [] for p in props}
    for row in range(count):
        for pname, ctype, item in props:
            t = np.dtype(order + ctype)
            if len(data) - pos < t.itemsize:
                raise _short(path, name, count, row)
            v = np.frombuffer(data, t, 1, pos)[0]
            pos += t.itemsize
            if item is None:
                cols[pname].append(v)
                continue
            it = np.dtype(order + item)
            k = int(v)
            if k < 0 or len(data) - pos < k * it.itemsize:
                raise _short(path, name, count, row)
            cols[pname].append(np.frombuffer(data, it, k, pos))
            pos += k * it.itemsize
    return cols, pos


def _floats(values) -> np.ndarray:
    try:
        return np.asarray(values, dtype=np.float64)
    except ValueError:
        return np.array([float(v) if _is_number(v) else np.nan for v in values])


def _is_number(v) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def check_ply(data: bytes, path) -> None:
    """Raise a MeshError for a truncated file, a non-finite vertex position or a face index
    outside the vertex list (see the module docstring); return None for a sound file."""
    try:
        fmt, elements, body = _header(data)
    except _Unknown:
        return
    order = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}[fmt]
    tokens = data[body:].split() if order is None else None
    pos = 0 if order is None else body
    n_vertices = None
    for name, count, props in elements:
        if order is None:
            cols, pos = _ascii_rows(tokens, pos, name, count, props, path)
        else:
            cols, pos = _binary_rows(data, pos, name, count, props, path, order)
        if name == "vertex":
            n_vertices = count
            for axis in ("x", "y", "z"):
                if axis not in cols:
                    continue
                v = _floats(cols[axis])
                bad = ~np.isfinite(v)
                if bad.any():
                    i = int(np.argmax(bad))
                    raw = cols[axis][i]
                    shown = raw.decode("ascii", "replace") if isinstance(raw, bytes) else repr(float(raw))
                    raise MeshError(f"{path}: PLY vertex {i} has {axis} = {shown}, not a finite "
                                    f"number; every position must be finite ({_FIX})")
        elif name == "face" and n_vertices is not None:
            for pname in _FACE_LISTS:
                if pname not in cols:
                    continue
                rows = cols[pname]
                if isinstance(rows, np.ndarray):
                    rows = [rows.astype(np.int64)]      # all rows in one piece
                    offset = None
                else:
                    offset = 0
                for i, idx in enumerate(rows):
                    if not isinstance(idx, np.ndarray) or idx.dtype.kind not in "iu":
                        try:
                            idx = np.array([int(t) for t in idx], np.int64)
                        except ValueError:
                            raise MeshError(f"{path}: PLY face {i} has an index that is not an "
                                            f"integer ({b' '.join(idx).decode('ascii', 'replace')}); "
                                            f"{_FIX}") from None
                    idx = idx.astype(np.int64)
                    out = (idx < 0) | (idx >= n_vertices)
                    if out.any():
                        row = i if offset is not None else int(np.argmax(out.reshape(len(idx), -1).any(axis=1)))
                        bad = int(idx[out][0])
                        raise MeshError(f"{path}: PLY face {row} refers to vertex {bad}, but the file "
                                        f"has vertices 0 to {n_vertices - 1}; {_FIX}")
