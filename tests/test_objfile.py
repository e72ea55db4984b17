"""Wavefront OBJ / MTL loading: glpipe.formats.objfile."""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from glpipe.formats import objfile
from glpipe.errors import MeshError
from glpipe.formats.objfile import MtlMaterial, ObjModel, load_mtl, load_obj
from glpipe.scene.model import Material, Mesh, newell_normal

DATA = Path(__file__).resolve().parent / "data" / "obj"

CUBE_V = """\
v -1 -1 -1
v 1 -1 -1
v 1 1 -1
v -1 1 -1
v -1 -1 1
v 1 -1 1
v 1 1 1
v -1 1 1
"""
# six quads, counter-clockwise seen from outside: +z, -z, -x, +x, +y, -y
CUBE_F = """\
f 5 6 7 8
f 2 1 4 3
f 1 5 8 4
f 6 2 3 7
f 8 7 3 4
f 1 2 6 5
"""


def write(tmp_path, text, name="model.obj", newline="\n"):
    p = tmp_path / name
    p.write_bytes(text.replace("\n", newline).encode())
    return p


def load(tmp_path, text, **kw) -> ObjModel:
    return load_obj(write(tmp_path, text), **kw)


def corner_normals(mesh: Mesh) -> np.ndarray:
    return mesh.normals[mesh.face_normals]          # (F, 3, 3)


# ------------------------------------------------------------------ corner forms
def test_corner_form_v(tmp_path):
    m = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").mesh
    assert m.face_positions.tolist() == [[0, 1, 2]]
    assert m.face_texcoords is None
    assert m.positions.dtype == np.float32 and m.positions.shape == (3, 3)
    np.testing.assert_allclose(m.normals[m.face_normals[0]], [[0, 0, 1]] * 3)


def test_corner_form_v_vt(tmp_path):
    m = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt .5 .5\n"
                       "f 1/4 2/2 3/3\n").mesh
    assert m.face_texcoords.tolist() == [[3, 1, 2]]
    np.testing.assert_allclose(m.texcoords[3], [0.5, 0.5])


def test_corner_form_v_vn(tmp_path):
    m = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 2\nvn 1 0 0\nf 1//2 2//1 3//1\n").mesh
    assert m.face_normals.tolist() == [[1, 0, 0]]
    np.testing.assert_allclose(m.normals[:2], [[0, 0, 1], [1, 0, 0]])     # normalised
    assert m.face_texcoords is None


def test_corner_form_v_vt_vn(tmp_path):
    m = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
                       "f 3/1/1 1/2/1 2/3/1\n").mesh
    assert m.face_positions.tolist() == [[2, 0, 1]]
    assert m.face_texcoords.tolist() == [[0, 1, 2]]
    assert m.face_normals.tolist() == [[0, 0, 0]]
    assert len(m.normals) == 1                       # nothing computed


def test_vertex_w_colours_and_texcoord_forms(tmp_path):
    with pytest.warns(UserWarning, match="vertex colours ignored"):   # rgb on one v line only
        m = load(tmp_path, "v 0 0 0 1\nv 1 0 0 0.5\nv 0 1 0 1 0 0\nvt 0.25\nvt 0.5 0.75 1\nvt 1 1\n"
                           "f 1/1 2/2 3/3\n").mesh
    np.testing.assert_allclose(m.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])   # w, rgb ignored
    assert m.colors is None
    np.testing.assert_allclose(m.texcoords, [[0.25, 0], [0.5, 0.75], [1, 1]])


def test_negative_indices_are_relative_to_the_line(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
            "f -3/-3/-1 -2/-2/-1 -1/-1/-1\n"
            "v 5 5 5\nv 6 5 5\nv 5 6 5\n"
            "f -3 -2 -1\n"
            "f 1 -5 -4\n")          # mixed: -5 and -4 count back from 6 vertices
    m = load(tmp_path, text).mesh
    assert m.face_positions.tolist() == [[0, 1, 2], [3, 4, 5], [0, 1, 2]]
    assert m.face_texcoords.tolist()[0] == [0, 1, 2]


def test_positive_indices_may_refer_forward(tmp_path):
    m = load(tmp_path, "f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n").mesh
    assert m.face_positions.tolist() == [[0, 1, 2]]


# -------------------------------------------------------------------- polygons
def test_quad_fans_from_the_first_corner_with_one_newell_normal(tmp_path):
    # a quad in the plane x + y + z = 1-ish, listed starting at its 3rd corner
    text = "v 0 0 0\nv 2 0 0\nv 2 2 0.5\nv 0 2 0.5\nf 3 4 1 2\n"
    m = load(tmp_path, text).mesh
    assert m.face_positions.tolist() == [[2, 3, 0], [2, 0, 1]]
    assert m.face_normals.tolist() == [[0, 0, 0], [0, 0, 0]]      # one normal, both triangles
    quad = m.positions[[2, 3, 0, 1]]
    n = newell_normal(quad)
    np.testing.assert_allclose(m.normals[0], n / np.linalg.norm(n), atol=1e-6)
    assert m.closed is False


def test_pentagon_and_mixed_polygon_sizes(tmp_path):
    text = ("v 0 0 0\nv 2 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nv 5 0 0\nv 6 0 0\nv 5 1 0\n"
            "f 1 2 3 4 5\nf 6 7 8\nf 5 4 3 2\n")
    m = load(tmp_path, text).mesh
    assert m.face_positions.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [5, 6, 7],
                                         [4, 3, 2], [4, 2, 1]]
    assert m.face_normals[:3].tolist() == [[0, 0, 0]] * 3
    np.testing.assert_allclose(corner_normals(m)[:4].reshape(-1, 3), [[0, 0, 1]] * 12, atol=1e-7)
    np.testing.assert_allclose(corner_normals(m)[4:].reshape(-1, 3), [[0, 0, -1]] * 6, atol=1e-7)


# ----------------------------------------------------------- file syntax details
def test_crlf_comments_blank_lines_indentation_continuation(tmp_path):
    text = ("# header comment\n\n   \n"
            "v 0 0 0   # trailing comment\n"
            "  v 1 0 0\n"
            "\tv 0 \\\n1 0\n"
            "# a comment line\n"
            "vt 0 0\nvt 1 0\nvt 0 1\n"
            "f 1/1 2/2 \\\n 3/3\n"
            "l 1 2\np 1\nvp 0.5 0.5\ncstype bspline\ndeg 3\n"
            "\n")
    for newline in ("\n", "\r\n", "\r"):
        m = load_obj(write(tmp_path, text, newline=newline)).mesh
        np.testing.assert_allclose(m.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
        assert m.face_positions.tolist() == [[0, 1, 2]]
        assert m.face_texcoords.tolist() == [[0, 1, 2]]


def test_utf8_bom_and_names(tmp_path):
    p = tmp_path / "m.obj"
    p.write_bytes("\ufeffo Caf\u00e9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3".encode())
    model = load_obj(p)
    assert model.groups[0].name == "Caf\u00e9" and model.mesh.n_faces == 1


def test_error_line_numbers_count_physical_lines_after_a_continuation(tmp_path):
    text = "v 0 0 \\\n 0\nv 1 0 0\nv 0 1 0\nf 1 2\n"
    with pytest.raises(MeshError, match=r"model\.obj:5: f needs at least 3 corners"):
        load(tmp_path, text)


# ---------------------------------------------------------------------- groups
GROUPED = ("mtllib two.mtl\n" + CUBE_V +
           "o Box\nusemtl red\nf 5 6 7 8\nf 2 1 4 3\n"
           "g left right\nusemtl blue\nf 1 5 8 4\nf 6 2 3 7\n"
           "usemtl red\nf 8 7 3 4\n"
           "o Lid\nusemtl red\nf 1 2 6 5\n")


def test_o_g_usemtl_groups_and_split(tmp_path):
    write(tmp_path, "newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\n", "two.mtl")
    model = load(tmp_path, GROUPED)
    g = [(x.name, x.object, x.material, x.start, x.stop) for x in model.groups]
    assert g == [("Box", "Box", "red", 0, 4),
                 ("left right", "Box", "blue", 4, 8),
                 ("left right", "Box", "red", 8, 10),
                 ("Lid", "Lid", "red", 10, 12)]
    assert model.groups[1].faces.tolist() == [4, 5, 6, 7] and model.groups[1].n_faces == 4
    assert model.material_names == ["red", "blue"]
    parts = model.split()
    assert [name for _, name in parts] == ["red", "blue"]
    red, blue = parts[0][0], parts[1][0]
    assert red.n_faces == 8 and blue.n_faces == 4
    assert red.closed == model.mesh.closed is True
    # the parts are the same triangles, compacted
    whole = model.mesh
    np.testing.assert_array_equal(blue.positions[blue.face_positions],
                                  whole.positions[whole.face_positions[4:8]])
    np.testing.assert_array_equal(blue.normals[blue.face_normals],
                                  whole.normals[whole.face_normals[4:8]])
    assert len(blue.positions) == 8 and blue.name == "model[blue]"
    assert model.materials["blue"].material.diffuse == (0.0, 0.0, 1.0)


def test_faces_before_any_group_and_without_usemtl(tmp_path):
    model = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\ng part\nf 1 3 2\n")
    assert [(x.name, x.material) for x in model.groups] == [("default", None), ("part", None)]
    ((mesh, name),) = model.split()
    assert name is None and mesh.n_faces == 2
    assert model.materials == {}


def test_usemtl_without_mtllib_keeps_the_names(tmp_path):
    model = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl steel\nf 1 2 3\n")
    assert model.groups[0].material == "steel" and model.materials == {}


def test_data_model_with_two_materials():
    model = load_obj(DATA / "two_materials.obj")
    m = model.mesh
    assert m.n_faces == 12 and m.closed
    assert [(g.name, g.material, g.n_faces) for g in model.groups] == [("sides", "painted", 10),
                                                                     ("top", "wood", 2)]
    # the sides have no vt: they get the extra (0, 0) texcoord
    assert len(m.texcoords) == 5 and m.texcoords[4].tolist() == [0, 0]
    assert (m.face_texcoords[:10] == 4).all()
    assert m.face_texcoords[10:].tolist() == [[0, 1, 2], [0, 2, 3]]
    assert len(m.normals) == 6                       # every corner had a vn
    wood = model.materials["wood"]
    assert wood.material == Material(ambient=(0.3, 0.3, 0.3), diffuse=(0.6, 0.4, 0.2),
                                     specular=(0.9, 0.9, 0.9), shininess=100.0,
                                     emission=(0.1, 0.0, 0.0))
    assert wood.maps == {"diffuse": str(DATA / "textures" / "wood.png"),
                         "specular": str(DATA / "textures" / "wood_spec.png"),
                         "bump": str(DATA / "textures" / "wood_bump.png"),
                         "color": str(DATA / "glow.png")}
    assert wood.bump_height == 0.25 and wood.scales == {"specular": (2.0, 2.0)}
    assert wood.where.endswith("two_materials.mtl:10")
    painted = model.materials["painted"]
    assert painted.material == Material((0.1,) * 3, (0.2, 0.4, 0.6), (0.5,) * 3, 20.0)
    assert painted.maps == {} and painted.bump_height == 1.0


# ---------------------------------------------------------------------- normals
def test_smoothing_group_gives_area_weighted_vertex_normals(tmp_path):
    m = load(tmp_path, CUBE_V + "s 1\n" + CUBE_F).mesh
    assert len(m.normals) == 8                      # one per vertex
    n = corner_normals(m).reshape(-1, 3)
    p = m.positions[m.face_positions].reshape(-1, 3)
    # every corner normal is the normalised sum of its three quads' normals: p / |p|
    np.testing.assert_allclose(n, p / np.sqrt(3), atol=1e-6)


def test_smooth_is_area_weighted(tmp_path):
    # a roof: a wide quad tilted one way and a narrow one tilted the other way
    text = ("v 0 0 0\nv 0 0 1\nv 4 1 1\nv 4 1 0\nv -1 1 0\nv -1 1 1\n"
            "s 1\nf 1 2 3 4\nf 1 5 6 2\n")
    m = load(tmp_path, text).mesh
    pos = m.positions.astype(float)
    a = newell_normal(pos[[0, 1, 2, 3]])
    b = newell_normal(pos[[0, 4, 5, 1]])
    want = (a + b) / np.linalg.norm(a + b)
    np.testing.assert_allclose(m.normals[m.face_normals[0, 0]], want, atol=1e-6)


def test_crease_angle_splits_the_cube_back_into_flat_faces(tmp_path):
    p = write(tmp_path, CUBE_V + "s 1\n" + CUBE_F)
    flat = load_obj(p, smooth=False).mesh
    for mesh in (load_obj(p, crease_angle=30).mesh, load_obj(p, crease_angle=89.9).mesh, flat):
        assert len(mesh.normals) == 6
        n = corner_normals(mesh)
        for tri in n:                                     # each triangle: its face normal
            np.testing.assert_allclose(tri, [tri[0]] * 3)
        np.testing.assert_allclose(np.abs(n).max(axis=2), 1.0)
    smooth = load_obj(p, crease_angle=91).mesh            # wider than the cube's 90 degrees
    np.testing.assert_allclose(corner_normals(smooth), corner_normals(load_obj(p).mesh), atol=1e-6)


def test_crease_angle_keeps_gentle_edges_smooth(tmp_path):
    # two quads folded by 20 degrees: smooth at 30 degrees, split at 10
    s = math.sin(math.radians(20))
    c = math.cos(math.radians(20))
    text = f"v 0 0 0\nv 0 1 0\nv 1 1 0\nv 1 0 0\nv -{c} 0 {s}\nv -{c} 1 {s}\nf 1 4 3 2\nf 1 2 6 5\n"
    p = write(tmp_path, text)
    wide = load_obj(p, crease_angle=30).mesh
    assert np.allclose(wide.normals[wide.face_normals[0, 0]], wide.normals[wide.face_normals[2, 0]])
    narrow = load_obj(p, crease_angle=10).mesh
    assert not np.allclose(narrow.normals[narrow.face_normals[0, 0]],
                           narrow.normals[narrow.face_normals[2, 0]])


def test_default_is_flat_without_smoothing_statements(tmp_path):
    m = load(tmp_path, CUBE_V + CUBE_F).mesh
    assert len(m.normals) == 6
    m = load(tmp_path, CUBE_V + "s off\n" + CUBE_F).mesh
    assert len(m.normals) == 6
    m = load(tmp_path, CUBE_V + CUBE_F, smooth=True).mesh
    assert len(m.normals) == 8


def test_smoothing_groups_do_not_share_normals(tmp_path):
    faces = CUBE_F.splitlines()
    # the +z and -z faces flat; the four sides around z in group 1 ("s on" is group 1):
    # each side corner is the sum of one x face and one y face, horizontal
    text = CUBE_V + "\n".join(["s 0", faces[0], faces[1], "s 1", *faces[2:4], "s on", *faces[4:6]])
    m = load(tmp_path, text + "\n").mesh
    n = corner_normals(m)
    np.testing.assert_allclose(n[0], [[0, 0, 1]] * 3, atol=1e-7)        # flat
    side = n[4:].reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(side, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(side[:, :2]), 1 / np.sqrt(2), atol=1e-6)
    np.testing.assert_allclose(side[:, 2], 0, atol=1e-7)
    two = load(tmp_path, text.replace("s on", "s 2") + "\n").mesh         # +-y in another group
    np.testing.assert_allclose(np.abs(corner_normals(two)[4:]).max(axis=2), 1.0, atol=1e-7)


def test_file_normals_are_kept_and_missing_ones_computed(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvn 0 0 0\nvn 0 1 0\n"
            "f 1//2 2//2 3//2\nf 2//1 4//1 3//1\nf 2 4 3\n")
    m = load(tmp_path, text).mesh
    np.testing.assert_allclose(corner_normals(m)[0], [[0, 1, 0]] * 3)
    np.testing.assert_allclose(corner_normals(m)[1], [[0, 0, 1]] * 3)   # zero vn: computed
    np.testing.assert_allclose(corner_normals(m)[2], [[0, 0, 1]] * 3)


def test_degenerate_polygon_gets_a_finite_normal(tmp_path):
    m = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n").mesh
    np.testing.assert_allclose(m.normals, [[0, 0, 1]])


def test_load_obj_argument_checks(tmp_path):
    p = write(tmp_path, CUBE_V + CUBE_F)
    with pytest.raises(MeshError, match="crease_angle"):
        load_obj(p, crease_angle=200)
    with pytest.raises(MeshError, match="smooth=False"):
        load_obj(p, crease_angle=30, smooth=False)
    with pytest.raises(MeshError, match="smooth must be"):
        load_obj(p, smooth="yes")


def test_closed_detection_and_override(tmp_path):
    assert load(tmp_path, CUBE_V + CUBE_F).mesh.closed is True
    assert load(tmp_path, CUBE_V + CUBE_F.split("\n", 1)[1]).mesh.closed is False   # a hole
    flipped = CUBE_F.replace("f 5 6 7 8", "f 8 7 6 5")                            # bad winding
    assert load(tmp_path, CUBE_V + flipped).mesh.closed is False
    assert load(tmp_path, CUBE_V + CUBE_F, closed=False).mesh.closed is False


def test_texcoords_none_when_no_face_has_them(tmp_path):
    m = load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1 2 3\n").mesh
    assert m.face_texcoords is None


# ----------------------------------------------------------------------- errors
ERRORS = [
    # (file text, line, message pattern)
    ("v 0 0 0\nv 1 x 0\n", 2, r'v: "x" is not a number in "v 1 x 0"'),
    ("v 0 0 0\nv 1 0\n", 2, r'v needs 3 coordinates like "v 1.0 2.0 3.0".*got "v 1 0"'),
    ("vn 0 0\n", 1, r'vn needs 3 numbers'),
    ("vt\n", 1, r'vt needs 1 to 3 numbers'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2\n", 5,
     r'f needs at least 3 corners like "f 1/1/1 2/2/2 3/3/3", got "f 1 2"'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3/x\n", 4, r'bad face corner "3/x" in "f 1 2 3/x"; expected v, '
                                                  r'v/vt, v//vn or v/vt/vn'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1/1/1 2 3\n", 4, r'bad face corner "1/1/1/1"'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1.0 2 3\n", 4, r'bad face corner "1.0"'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2 3\n", 5,
     r'face corners mix forms \("1//1" is v//vn, "2" is v\)'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", 4, r'vertex index 0 in "f 0 1 2": OBJ indices start at 1'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/0 2/1 3/1\n", 5, r'texture coordinate index 0'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 17\nv 1 1 1\n", 5,
     r'vertex index 17 out of range \(the file defines 4 vertices\) in "f 1 2 17"'),
    ("v 0 0 0\nv 1 0 0\nf 1 2 -3\nv 0 1 0\n", 3,
     r'vertex index -3 out of range \(2 vertices defined before this line\)'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//2\n", 5,
     r'normal index 2 out of range \(the file defines 1 normals \(vn\)\)'),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/1 3/1\n", 4, r'texture coordinate index 1 out of range'),
    ("v 0 0 0\nfoo 1 2\n", 2, r'unknown statement "foo" in "foo 1 2"; expected an OBJ statement'),
    ("v 0 0 0\nv nan 0 0\n", 2, r'v \(vertex 2\) has a non-finite value in "v nan 0 0"'),
    ("v 0 0 0\nv 1e999 0 0\n", 2, r'v \(vertex 2\) has a non-finite value'),
    ("vn 0 0 1\nvn 0 inf 0\n", 2, r'vn \(normal 2\) has a non-finite value'),
    ("\nmtllib missing.mtl\n", 2, r'mtllib: material library "missing.mtl" not found \(looked for .*missing\.mtl\)'),
    ("s x\n", 1, r's needs a smoothing group number, "on" or "off"'),
    ("usemtl\n", 1, r"usemtl needs a material name"),
]


@pytest.mark.parametrize("text, line, pattern", ERRORS, ids=[e[2][:30] for e in ERRORS])
def test_malformed_line_names_file_and_line(tmp_path, text, line, pattern):
    p = write(tmp_path, text)
    with pytest.raises(MeshError) as info:
        load_obj(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}:{line}: "), msg
    assert re.search(pattern, msg), msg


def test_the_first_bad_line_in_the_file_is_reported(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\nv 1 x 1\nf 1 2 99\n"
    with pytest.raises(MeshError, match=r"model\.obj:4: f needs at least 3 corners"):
        load(tmp_path, text)


def test_the_first_bad_line_wins_over_a_later_bad_statement(tmp_path):
    with pytest.raises(MeshError, match=r"model\.obj:2: v: "):
        load(tmp_path, "v 0 0 0\nv 0 y 0\nfoo\n")
    with pytest.raises(MeshError, match=r"model\.obj:2: unknown statement"):
        load(tmp_path, "v 0 0 0\nfoo\nv 0 y 0\n")


def test_huge_index(tmp_path):
    with pytest.raises(MeshError, match=r"model\.obj:4: vertex index 99999999999999999999 out of range"):
        load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999\n")
    with pytest.raises(MeshError, match=r"model\.obj:4: vertex index 3000000000 out of range"):
        load(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3000000000\n")


def test_backslash_at_the_end_of_the_file(tmp_path):
    p = tmp_path / "m.obj"
    p.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\\")
    assert load_obj(p).mesh.face_positions.tolist() == [[0, 1, 2]]


def test_no_faces_is_an_error(tmp_path):
    with pytest.raises(MeshError, match=r"model\.obj: no faces"):
        load(tmp_path, "v 0 0 0\nv 1 0 0\nl 1 2\n")


def test_missing_obj_file(tmp_path):
    with pytest.raises(MeshError, match=r"nope\.obj: no such OBJ file"):
        load_obj(tmp_path / "nope.obj")


def test_usemtl_not_in_the_library(tmp_path):
    write(tmp_path, "newmtl red\nKd 1 0 0\n", "lib.mtl")
    with pytest.raises(MeshError, match=r'model\.obj:3: usemtl "green" is not defined .*define: red'):
        load(tmp_path, "mtllib lib.mtl\nv 0 0 0\nusemtl green\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")


# -------------------------------------------------------------------------- MTL
def test_mtl_mapping_and_map_options(tmp_path):
    write(tmp_path, "# lib\nnewmtl m\nKa 0.1 0.2 0.3\nKd 0.4\nKs 1 1 1\nNs 64\nKe 0 0.5 0\n"
                    "d 0.5\nTr 0.5\nillum 2\nNi 1.45\n"
                    "map_Kd -blendu on -o 0.5 0.5 -s 4 2 1 maps\\diffuse map.png\n"
                    "map_Ka amb.png\nmap_Ks spec.png\nbump -bm 0.5 -clamp on b.png\nmap_Ke /abs/glow.png\n"
                    "map_d alpha.png\n"
                    "newmtl plain\n", "lib.mtl")
    lib = load_mtl(tmp_path / "lib.mtl")
    assert list(lib) == ["m", "plain"]
    m = lib["m"]
    assert isinstance(m, MtlMaterial)
    # d 0.5 (and Tr 0.5 = 1 - d) is the opacity (docs/blending.md)
    assert m.material == Material((0.1, 0.2, 0.3), (0.4, 0.4, 0.4), (1.0, 1.0, 1.0), 64.0, (0.0, 0.5, 0.0),
                                  opacity=0.5)
    assert m.blend == "alpha" and lib["plain"].blend == "opaque"
    assert m.maps == {"diffuse": os.path.join(str(tmp_path), "maps", "diffuse map.png"),
                      "ambient": str(tmp_path / "amb.png"), "specular": str(tmp_path / "spec.png"),
                      "bump": str(tmp_path / "b.png"), "color": "/abs/glow.png"}
    assert m.bump_height == 0.5 and m.scales == {"diffuse": (4.0, 2.0)}
    assert lib["plain"].material == Material() and lib["plain"].maps == {}


MTL_ERRORS = [
    ("newmtl m\nKd 1 0\n", 2, r'Kd needs 3 numbers like "Kd 0.8 0.8 0.8" \(or 1 for grey\), got "Kd 1 0"'),
    ("newmtl m\nKd 1 x 0\n", 2, r"Kd needs 3 numbers"),
    ("newmtl m\nKs -1 0 0\n", 2, r"Ks must not be negative"),
    ("newmtl m\nNs many\n", 2, r"Ns needs 1 number"),
    ("newmtl m\nNs -3\n", 2, r"Ns \(the Phong exponent\) must be >= 0"),
    ("newmtl m\nKa nan 0 0\n", 2, r"Ka has a non-finite value"),
    ("Kd 1 1 1\n", 1, r"Kd before any newmtl"),
    ("newmtl m\n\nfoo 1\n", 3, r'unknown statement "foo"'),
    ("newmtl m\nmap_Kd\n", 2, r"map_Kd needs an image file name"),
    ("newmtl m\nmap_Kd -zz 1 a.png\n", 2, r'unknown option "-zz"'),
    ("newmtl m\nbump -bm x b.png\n", 2, r"option -bm needs 1 value"),
    ("newmtl\n", 1, r"newmtl needs a material name"),
    ("newmtl m\nnewmtl m\n", 2, r"material 'm' is defined twice \(first at .*lib\.mtl:1\)"),
]


@pytest.mark.parametrize("text, line, pattern", MTL_ERRORS, ids=[e[2][:30] for e in MTL_ERRORS])
def test_malformed_mtl_line_names_file_and_line(tmp_path, text, line, pattern):
    p = write(tmp_path, text, "lib.mtl")
    with pytest.raises(MeshError) as info:
        load_mtl(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}:{line}: "), msg
    assert re.search(pattern, msg), msg


def test_mtl_error_through_load_obj(tmp_path):
    write(tmp_path, "newmtl m\nKd 1 0\n", "lib.mtl")
    with pytest.raises(MeshError, match=r"lib\.mtl:2: Kd needs 3 numbers"):
        load(tmp_path, "mtllib lib.mtl\nv 0 0 0\n")


def test_several_mtllibs_on_one_line_and_repeated(tmp_path):
    write(tmp_path, "newmtl a\nKd 1 0 0\n", "a.mtl")
    write(tmp_path, "newmtl b\nKd 0 1 0\n", "b.mtl")
    model = load(tmp_path, "mtllib a.mtl b.mtl\nmtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\n"
                           "usemtl b\nf 1 2 3\n")
    assert sorted(model.materials) == ["a", "b"]


# ----------------------------------------------------------------- fast vs slow
def grid_obj(n: int, corner: str = "v/vt/vn", extra: str = "") -> str:
    """An n x n grid of quads split into 2 n^2 triangles, as OBJ text."""
    m = n + 1
    y, x = np.mgrid[0:m, 0:m]
    pos = np.stack([x / n, y / n, 0.1 * np.sin(x / 7.0)], -1).reshape(-1, 3)
    r, c = np.mgrid[0:n, 0:n]
    a = (r * m + c).ravel() + 1
    tris = np.stack([np.stack([a, a + 1, a + m + 1], -1), np.stack([a, a + m + 1, a + m], -1)], 1)
    tris = tris.reshape(-1, 3)
    fmt = {"v": "%d", "v/vt": "%d/%d", "v//vn": "%d//%d", "v/vt/vn": "%d/%d/%d"}[corner]
    k = fmt.count("%d")
    out = ["# grid", "o grid"]
    out += ["v %.6f %.6f %.6f" % tuple(p) for p in pos.tolist()]
    out += ["vt %.6f %.6f" % (p[0], p[1]) for p in pos.tolist()]
    out += ["vn 0 0 1"] * len(pos)
    line = "f " + " ".join([fmt] * 3)
    out += [line % tuple(np.repeat(t, k)) for t in tris.tolist()]
    return "\n".join(out) + "\n" + extra


def test_a_200k_face_obj_loads(tmp_path):
    n = 317                                          # 2 * 317^2 = 200,978 triangles
    p = write(tmp_path, grid_obj(n), "big.obj")
    model = load_obj(p)
    m = model.mesh
    assert m.n_faces == 2 * n * n
    assert len(m.positions) == (n + 1) ** 2 and len(m.normals) == (n + 1) ** 2
    assert m.face_positions[1].tolist() == [0, n + 2, n + 1]
    assert m.face_positions[-1].tolist() == [(n + 1) ** 2 - n - 3, (n + 1) ** 2 - 1, (n + 1) ** 2 - 2]
    np.testing.assert_array_equal(m.face_positions, m.face_texcoords)
    assert not m.closed and model.groups[0].n_faces == m.n_faces


@pytest.mark.parametrize("corner", ["v", "v/vt", "v//vn", "v/vt/vn"])
def test_chunked_fast_path_matches_the_line_by_line_path(tmp_path, monkeypatch, corner):
    monkeypatch.setattr(objfile, "_CHUNK", 50)
    text = grid_obj(12, corner)
    fast = load_obj(write(tmp_path, text, "fast.obj")).mesh
    # inline comments, '+' signs and extra blanks: the fast path must hand these to the
    # line-by-line path and get the same mesh
    odd = text.replace("\nv ", "\nv  +").replace("\nf ", "\nf   ") \
        .replace("\nvt ", "\nvt +").replace("\n", " # c\n")
    odd = load_obj(write(tmp_path, odd, "odd.obj")).mesh
    monkeypatch.setattr(objfile._ObjParser, "_fast_faces", lambda self, idx: None)
    monkeypatch.setattr(objfile._ObjParser, "_fast_numbers", lambda self, *a: None)
    slow = load_obj(write(tmp_path, text, "slow.obj")).mesh
    for other in (odd, slow):
        compare_meshes(fast, other)


def compare_meshes(fast, slow):
    for attr in ("positions", "normals", "texcoords", "face_positions", "face_normals"):
        np.testing.assert_array_equal(getattr(fast, attr), getattr(slow, attr), err_msg=attr)
    if fast.face_texcoords is None:
        assert slow.face_texcoords is None
    else:
        np.testing.assert_array_equal(fast.face_texcoords, slow.face_texcoords)


def test_a_bad_line_deep_in_a_chunk_is_found(tmp_path, monkeypatch):
    monkeypatch.setattr(objfile, "_CHUNK", 64)
    lines = grid_obj(10).splitlines()
    for k, bad in ((200, "v 1 2 3x"), (len(lines) - 40, "f 1/1/1 2/2/2 3/3")):
        broken = lines.copy()
        broken[k] = bad
        with pytest.raises(MeshError) as info:
            load_obj(write(tmp_path, "\n".join(broken) + "\n"))
        assert f"model.obj:{k + 1}: " in str(info.value)


def test_negative_indices_in_the_fast_path(tmp_path):
    text = "".join(f"v {i} 0 0\nv {i} 1 0\nv {i + 1} 0 0\nf -3 -1 -2\n" for i in range(300))
    m = load(tmp_path, text).mesh
    assert m.face_positions.tolist() == [[3 * i, 3 * i + 2, 3 * i + 1] for i in range(300)]
