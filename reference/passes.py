"""The per-pixel passes of ``render(..., passes=...)``: object index, face index, eye-space
normal and texture coordinates of the fragment that wins the depth test, written beside the
colour from the same visible fragments, as the GL path writes them to extra colour
attachments of the same draw (shaders/*.frag under PASSES).

* object_id: the object's index in ``scene.objects`` (the GL path's ``u_object_id``).
* face_id: the mesh face each fragment came from, through clipping (``clip.Clipped.source``)
  — what ``gl_PrimitiveID`` counts in an indexed draw of the faces in order.
* normal: the eye-space normal interpolated as the colour is (flat: the provoking vertex's;
  smooth or screen-linear with the object's interpolation), bit for bit the value the
  shaders interpolate, then normalised by ``glpipe.frame.unit_normals``, the arithmetic the
  shaders' pass_unit_normal does per fragment; not flipped for back faces.
* texcoord: the mesh's (s, t), always perspective-correct (GLSL ``smooth``).
"""
from __future__ import annotations

import numpy as np

from glpipe.frame import unit_normals

from .interpolate import interpolate

F32 = np.float32


class PassBuffers:
    """The passes asked, one value per pixel (H*W rows, row 0 = bottom), cleared to
    -1 (ids) and 0 (normal, texcoord)."""

    def __init__(self, n: int, passes):
        self.passes = tuple(passes)
        self.object_id = np.full(n, -1, np.int32)
        self.face_id = np.full(n, -1, np.int32)
        self.normal = np.zeros((n, 3), F32)
        self.texcoord = np.zeros((n, 2), F32)

    def resolve(self, width: int, height: int) -> dict:
        """The asked passes as ``Frame`` fields, top row first."""
        shapes = {"object_id": (), "face_id": (), "normal": (3,), "texcoord": (2,)}
        out = {p: np.ascontiguousarray(getattr(self, p).reshape(height, width, *shapes[p])[::-1])
               for p in self.passes}
        if "normal" in out:
            out["normal"] = unit_normals(out["normal"], self.object_id.reshape(height, width)[::-1] >= 0)
        return out


def pass_columns(normal_eye: np.ndarray, texcoords: np.ndarray) -> list:
    """The vertex outputs the passes add (``shade.vertex_outputs``): (name, array, mode)
    with "object" = interpolated like the object's colour."""
    return [("pass_normal", normal_eye, "object"), ("pass_st", texcoords, "smooth")]


def write_fragments(buf: PassBuffers, outs, window, values, tri, pixel, x, y, object_id: int,
                    face_id) -> None:
    """Write the passes of visible fragments (tri, x, y at flat ``pixel``) of set-up
    triangles: window (T, 3, 4), values (T, 3, K) in set-up corner order (``outs``: the
    draw's ``shade.VertexOutputs``); face_id (n,) the mesh face of each fragment."""
    buf.object_id[pixel] = object_id
    buf.face_id[pixel] = face_id
    if "normal" not in buf.passes and "texcoord" not in buf.passes:
        return
    cols = outs.columns
    n_sl, st_sl = cols["pass_normal"], cols["pass_st"]
    if outs.flat[n_sl.start]:
        normal = values[tri, 0][:, n_sl]             # corner 0 is the provoking vertex
    else:
        picked = np.r_[n_sl, cols["w"]] if outs.linear[n_sl.start] else np.r_[n_sl]
        v = interpolate(window, values[:, :, picked], tri, x, y)
        normal = v[:, :3] / v[:, 3:4] if outs.linear[n_sl.start] else v
    buf.normal[pixel] = normal
    buf.texcoord[pixel] = interpolate(window, values[:, :, st_sl], tri, x, y)
