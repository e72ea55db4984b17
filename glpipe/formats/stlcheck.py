"""An STL file's layout checked before trimesh reads it (issue 22.13).

A binary STL is an 80-byte header, a little-endian uint32 triangle count and 50 bytes a
triangle (normal, three corners as float32, a uint16 attribute). When the count and the file's
size disagree trimesh takes the file for ASCII STL and fails somewhere in text decoding (with
trimesh's minimal install: "ModuleNotFoundError: No module named 'charset_normalizer'"), or
reads no triangles. ``check_stl(data, path)`` says what is wrong instead: the count the header
gives, the size that count needs, the size the file has and how many triangles that holds.

ASCII STL (text starting with ``solid``, no NUL bytes) is left to trimesh, and so is a binary
file whose count matches its size.
"""
from __future__ import annotations

import struct

from glpipe.errors import MeshError

__all__ = ["check_stl"]

HEADER_BYTES = 84            # 80 bytes of header, then the uint32 triangle count
TRIANGLE_BYTES = 50          # normal and 3 corners (12 float32) and a uint16 attribute


def _is_ascii(data: bytes) -> bool:
    # a binary STL may start with "solid" too (many exporters write it into the header); its
    # triangles' float32s and attribute bytes hold NULs, text never does
    return data.lstrip()[:5].lower() == b"solid" and b"\0" not in data[:4096]


def check_stl(data: bytes, path) -> None:
    """Raise MeshError naming ``path`` when ``data`` is neither ASCII STL nor a binary STL whose
    triangle count matches its size."""
    if _is_ascii(data):
        return
    size = len(data)
    if size < HEADER_BYTES:
        raise MeshError(f"{path}: {size} bytes, too short for a binary STL (its header and triangle count "
                        f"alone are {HEADER_BYTES} bytes) and not ASCII STL (text starting with 'solid'); "
                        "the file is truncated or not an STL file")
    count = struct.unpack_from("<I", data, 80)[0]
    needed = HEADER_BYTES + TRIANGLE_BYTES * count
    if needed == size:
        if count == 0:
            raise MeshError(f"{path}: a binary STL of 0 triangles (its header says 0 and the file ends "
                            "there): nothing to draw")
        return
    held, rest = divmod(size - HEADER_BYTES, TRIANGLE_BYTES)
    holds = f"{held} triangle{'s' if held != 1 else ''}" + (f" and {rest} bytes more" if rest else "")
    raise MeshError(f"{path}: a binary STL whose header says {count} triangles ({needed} bytes with the "
                    f"{HEADER_BYTES}-byte header), but the file has {size} bytes, room for {holds}; "
                    "the file is truncated or its triangle count (bytes 80-83) is wrong: re-export it")
