"""Shading models: which values the vertex stage hands on, how each is interpolated, and
how the fragment colour is made.

* flat:    lit per vertex; every fragment takes the values of the triangle's first
           (provoking) vertex — GLSL ``flat`` with the first-vertex convention.
* gouraud: lit per vertex; the colours are interpolated (perspective-correct, or
           screen-linear with ``interpolation = "linear"``).
* phong:   eye-space position and normal interpolated; lit per fragment.
Two-sided lighting lights back faces with the normal reversed. With textures, flat and
Gouraud hand on the light terms (A, D, S) instead of a colour, and the fragment applies
the textured material to them; Phong also hands on texture coordinates and tangents.
A bump map needs a per-fragment normal: under flat and Gouraud shading it has no effect.
A screen-linear value a is handed on as a·w (w: the vertex's clip w) beside w itself,
both clipped and interpolated perspective-correctly, and a = (a·w)/w per fragment, as
the shaders do: perspective weights are the screen weights scaled by w_i/w_fragment, so
the quotient is the screen-linear interpolation, and no clipped vertex needs the t
measured on the screen that Mesa's clipper gets wrong (see ``reference.clip``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glpipe.scene.blending import needs_alpha
from glpipe.scene.prepare import DrawCall, Prepared

from . import lighting, texture
from .interpolate import Planes, depth_and_perspective_planes, evaluate_perspective
from .transform import mat_vec

F32 = np.float32


@dataclass(frozen=True)
class VertexOutputs:
    """What the vertex stage hands on.

    unique: (V', K) float32 values per distinct vertex; corner_vertex: (3F,) its index
    per face corner
    columns: name -> slice into the K columns
    linear: (K,) bool, screen-linear (``noperspective``) columns, holding a·w; they are
            interpolated perspective-correctly and divided by the "w" column's value
    flat:   (K,) bool, constant (provoking-vertex) columns
    """

    unique: np.ndarray
    corner_vertex: np.ndarray
    columns: dict
    linear: np.ndarray
    flat: np.ndarray

    def corners(self, a: int, b: int) -> np.ndarray:
        """(b - a, 3, K) values of the corners of faces a..b."""
        return self.unique[self.corner_vertex[3 * a:3 * b]].reshape(b - a, 3, -1)


def vertex_outputs(draw: DrawCall, prep: Prepared, verts, vin, mesh, slots,
                   passes: bool = False) -> VertexOutputs:
    """verts: the vertex stage's outputs per distinct vertex (vin: glpipe.scene.geometry.VertexInput);
    passes: add the columns of ``reference.passes`` (after the colour's, which keep their values)."""
    obj = draw.obj
    parts = []          # (name, array (n, c), mode) with mode object | smooth | linear
    uses = {s.texture.use for s in slots}
    colors = vin.colors
    if colors is not None and (obj.shading == "phong" or slots):
        # applied per fragment (phong_lighting_rgb / textured_material), so handed on
        parts += [("rgb", colors, "object")]
    if obj.shading == "phong":
        parts += [("pos", verts.pos_eye, "object"), ("normal", verts.normal_eye, "object")]
        if "bump" in uses:
            from glpipe.scene.geometry import vertex_tangents
            ts, tt = vertex_tangents(mesh)
            m3 = draw.modelview[:3, :3]
            parts += [("tangent_s", mat_vec(m3, ts), "object"), ("tangent_t", mat_vec(m3, tt), "object")]
    elif slots:
        shin, L = obj.material.shininess, prep.lights
        A, D, S = lighting.light_terms(verts.pos_eye, verts.normal_eye, shin, L)
        parts += [(k, v, "object") for k, v in (("A", A), ("D", D), ("S", S))]
        if obj.two_sided:
            Ab, Db, Sb = lighting.light_terms(verts.pos_eye, -verts.normal_eye, shin, L)
            parts += [(k, v, "object") for k, v in (("A_back", Ab), ("D_back", Db), ("S_back", Sb))]
    else:
        front = lighting.phong_lighting(verts.pos_eye, verts.normal_eye, obj.material, prep.lights,
                                        prep.global_ambient, colors)
        parts += [("color", front, "object")]
        if obj.two_sided:      # one-sided objects use the front colour on both sides
            back = lighting.phong_lighting(verts.pos_eye, -verts.normal_eye, obj.material, prep.lights,
                                           prep.global_ambient, colors)
            parts += [("color_back", back, "object")]
    if vin.alphas is not None and needs_alpha(obj):
        # RGBA vertex colours: the alpha interpolated as the colour is (v_alpha, INTERP)
        parts += [("alpha", vin.alphas[:, None], "object")]
    if any(not s.affine for s in slots):
        parts += [("st", vin.texcoords, "smooth")]
    if any(s.affine for s in slots):
        parts += [("st_affine", vin.texcoords, "linear")]
    if passes:
        from .passes import pass_columns
        parts += pass_columns(verts.normal_eye, vin.texcoords)
    object_mode = {"flat": "flat"}.get(obj.shading, "linear" if obj.interpolation == "linear" else "smooth")
    copies = uniform_copies(obj, prep, slots) if object_mode == "smooth" else ()
    parts = [(n, a, "flat" if n in copies else object_mode if m == "object" else m) for n, a, m in parts]
    w_clip = verts.pos_clip[:, 3:4]
    if any(m == "linear" for _, _, m in parts):
        # one float32 product, as the shader's ``v *= gl_Position.w``
        parts = [(n, (a.astype(F32) * w_clip).astype(F32) if m == "linear" else a, m) for n, a, m in parts]
        parts.append(("w", w_clip, "smooth"))
    columns, linear, flat, k = {}, [], [], 0
    for name, width, mode in [(n, a.shape[1], m) for n, a, m in parts]:
        columns[name] = slice(k, k + width)
        k += width
        linear += [mode == "linear"] * width
        flat += [mode == "flat"] * width
    # column-major (V', K): each channel contiguous, as the plane set-up reads them
    unique = np.concatenate([a.astype(F32).T for _, a, _ in parts], axis=0).T
    return VertexOutputs(unique, vin.corner_vertex, columns, np.array(linear), np.array(flat))


def uniform_copies(obj, prep: Prepared, slots) -> tuple:
    """The vertex outputs of the stock vertex_lit.vert that the driver does not interpolate.

    Mesa's linker (``nir_link_opt_varyings``, src/compiler/nir/nir_linking_helpers.c, run for
    every vertex -> fragment pair since llvmpipe sets ``lower_varying_from_uniform``) replaces a
    fragment input by the uniform when the vertex shader's store of it is, after NIR's
    optimisations (loop unrolling, ``x * 1.0 -> x``, ``x + 0.0 -> x``, CSE, phi removal), a
    direct uniform load: the fragment shader then reads the uniform, exactly, where
    interpolating it would give a value a few ulps off (the a/w plane over the 1/w plane). In
    the textured Gouraud program that is ``v_A`` (and ``v_A_back``) with one light whose
    factor is the constant 1 (no spot, no attenuation compiled in): ``A = vec3(0.0) +
    1.0 * u_light_ambient[0]``. A flat column reads the provoking vertex's value, which is
    that uniform at every vertex. (The CPU model finds such outputs in any shader:
    ``glsl.program.ProgramModel``; tests check the two agree.)"""
    if obj.shading == "phong" or not slots:
        return ()
    L = prep.lights
    if len(L) != 1 or (L.spot_cos_cutoff > -1).any():
        return ()
    # glpipe.gl.programs.light_defines compiles the attenuation in for a point light whose
    # coefficients are not (1, 0, 0)
    if L.position[0, 3] != 0 and (L.attenuation[0] != np.array([1, 0, 0], np.float32)).any():
        return ()
    return ("A", "A_back")


def fragment_planes(outs: VertexOutputs, window, values, pixel_offset: float = 0.5):
    """The plane equations ``fragment_colors`` evaluates, for triangles window (T, 3, 4) and
    values (T, 3, K): set up once, they serve every fragment of those triangles."""
    return depth_and_fragment_planes(outs, window, values, pixel_offset, depth=False)[1]


def depth_and_fragment_planes(outs: VertexOutputs, window, values, pixel_offset: float = 0.5,
                              depth: bool = True):
    """(the depth plane, ``fragment_planes``) of the same triangles, set up together
    (``interpolate.depth_and_perspective_planes``); values None: the depth plane only."""
    smooth = None if values is None else ~outs.flat
    if smooth is not None and not smooth.all():
        # every column smooth (all but flat shading's) is set up from values as they are
        values = values[:, :, smooth] if smooth.any() else None
    return depth_and_perspective_planes(window, values, pixel_offset, depth)


def _fragment_y(runs, n: int) -> np.ndarray:
    return np.repeat(runs.y, runs.length) if runs.index is None else np.take(runs.y, runs.index)


def _quad_coords(outs: VertexOutputs, values, planes, tri, x, y, partner: bool = False) -> list:
    """(st_persp, st_affine) at the top-left, top-right and bottom-left lanes of each fragment's
    2x2 quad (llvmpipe shades whole quads; the lanes outside the triangle are helpers that read
    the same plane equations), from which the driver's level of detail is derived. Only the
    texture coordinates' planes (and w's, which divides the screen-linear ones) are evaluated."""
    px = np.floor(x)
    py = np.floor(y)
    x0 = (x - np.mod(px, 2)).astype(np.float64)
    y0 = (y - np.mod(py, 2)).astype(np.float64)
    smooth = np.flatnonzero(~outs.flat)
    index = np.arange(values.shape[2])
    names = [n for n in ("st", "st_affine") if n in outs.columns]
    st_cols = {n: [int(c) for c in index[outs.columns[n]]] for n in names}
    linear = any(outs.linear[c] for cols in st_cols.values() for c in cols)
    w_cols = [int(c) for c in index[outs.columns["w"]]] if linear else []
    need = sorted({c for cols in st_cols.values() for c in cols} | set(w_cols))
    channel = {int(c): k for k, c in enumerate(smooth)}
    pick = [channel[c] for c in need] + [planes.origin.shape[1] - 1]        # and 1/w, the last
    sub = Planes(planes.origin[:, pick], planes.dadx[:, pick], planes.dady[:, pick])
    where = {c: k for k, c in enumerate(need)}
    positions = [(x0, y0), (x0 + 1, y0), (x0, y0 + 1)]
    if partner:
        # the other quad of the 4x2 pixels one 256-bit SIMD vector shades (texture.sample_min_mag)
        xp = np.where(np.mod(np.floor(x0), 4) == 0, x0 + 2, x0 - 2)
        positions += [(xp, y0), (xp + 1, y0), (xp, y0 + 1)]
    lanes = []
    for lx, ly in positions:
        v = evaluate_perspective(sub, tri, lx, ly)
        col = {}
        for n in names:
            # a screen-linear column holds a*w: divided by w as fragment_colors divides it
            col[n] = np.stack([v[:, where[c]] / v[:, where[w_cols[0]]] if outs.linear[c] else v[:, where[c]]
                               for c in st_cols[n]], axis=1).astype(F32)
        st, sta = col.get("st"), col.get("st_affine")
        lanes.append((st if st is not None else sta, sta if sta is not None else st))
    return lanes


def fragment_colors(draw: DrawCall, prep: Prepared, outs: VertexOutputs, slots, window, values,
                    front, tri, x, y, pixel_offset: float = 0.5, planes=None, runs=None,
                    columns: dict | None = None) -> np.ndarray:
    """Colours (n, 3) of visible fragments (tri, x, y) of set-up triangles.

    window (T, 3, 4) and values (T, 3, K) are in set-up corner order; front (T,) bool.
    x, y and pixel_offset: plane coordinates, as ``interpolate.interpolate`` takes them
    (integers, or the same values as float64). planes: ``fragment_planes`` of these
    triangles, if the caller has them. runs: the same fragments as ``interpolate.Runs``
    (each run's triangle and row read once), or None; with runs, tri and y may be None:
    each fragment's triangle is then expanded from the runs only if a flat column or
    two-sided facing needs it. columns: a dict to fill with the interpolated values by name
    (``reference.blend`` reads the texture coordinates from it).
    """
    obj = draw.obj
    if tri is None:
        if outs.flat.any() or obj.two_sided:
            tri = runs.fragment_tri()
    v = np.empty((len(x), values.shape[2]), F32, order="F")
    smooth = ~outs.flat
    if smooth.any():
        if planes is None:
            planes = fragment_planes(outs, window, values, pixel_offset)
        if smooth.all():
            evaluate_perspective(planes, tri, x, y, out=v, runs=runs)
        else:
            v[:, smooth] = evaluate_perspective(planes, tri, x, y, runs=runs)
    if outs.linear.any():
        v[:, outs.linear] /= v[:, outs.columns["w"]]
    if outs.flat.any():
        # corner 0 is the provoking vertex
        v[:, outs.flat] = np.take(values[:, 0][:, outs.flat], tri, axis=0)
    col = {name: v[:, s] for name, s in outs.columns.items()}
    col.setdefault("st", col.get("st_affine"))
    col.setdefault("st_affine", col.get("st"))
    quad = None
    if slots and texture.needs_quads(slots):
        quad = _quad_coords(outs, values, planes, tri if tri is not None else runs.fragment_tri(), x,
                            y if y is not None else _fragment_y(runs, len(x)), texture.needs_partner_quads(slots))
    if columns is not None:
        columns.update(col)
        # the quad lanes too: a blended object's alpha looks up the same mipmapped textures
        columns["quad"] = quad
    facing = front[tri][:, None] if obj.two_sided else None
    L, ga = prep.lights, prep.global_ambient
    if obj.shading == "phong":
        normal = col["normal"]
        if obj.two_sided:
            normal = np.where(facing, normal, -normal)
        if not slots:
            return lighting.phong_lighting(col["pos"], normal, obj.material, L, ga, col.get("rgb"))
        if "tangent_s" in col:
            normal = texture.bump_normal(slots, normal, col["tangent_s"], col["tangent_t"], col["st"],
                                         col["st_affine"], quad)
        rho_a, rho_d, rho_s, emission = texture.textured_material(slots, obj.material, col["st"],
                                                                  col["st_affine"], col.get("rgb"), quad)
        A, D, S = lighting.light_terms(col["pos"], normal, obj.material.shininess, L)
        return lighting.combine_lighting(A, D, S, rho_a, rho_d, rho_s, emission, ga)
    if not slots:
        return np.where(facing, col["color"], col["color_back"]) if obj.two_sided else col["color"]
    rho_a, rho_d, rho_s, emission = texture.textured_material(slots, obj.material, col["st"],
                                                              col["st_affine"], col.get("rgb"), quad)
    front_c = lighting.combine_lighting(col["A"], col["D"], col["S"], rho_a, rho_d, rho_s, emission, ga)
    if not obj.two_sided:
        return front_c
    back_c = lighting.combine_lighting(col["A_back"], col["D_back"], col["S_back"], rho_a, rho_d, rho_s,
                                       emission, ga)
    return np.where(facing, front_c, back_c)
