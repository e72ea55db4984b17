"""Meshes from arrays and files: Mesh.from_arrays, per-vertex colours (arrays, OBJ, PLY),
PLY/STL/OFF/glTF/GLB through trimesh, and `glpipe render MODEL` without a scene file."""
from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
import pytest

import glpipe
from conftest import ROOT, render_pair
from glpipe.formats.objfile import load_obj
from glpipe.scene.model import Light, Material, Mesh, Object, Scene, Texture
from glpipe.testing.comparison import policy_for

LECTURE_RGB = (0.3, 0.45, 0.25)


def _write_obj(path, positions, faces, colors=None, normals=False):
    """An OBJ with float32 positions written exactly (repr of the float32 value)."""
    lines = []
    for i, p in enumerate(np.asarray(positions, np.float32)):
        xyz = " ".join(repr(float(c)) for c in p)
        rgb = "" if colors is None else " " + " ".join(repr(float(c)) for c in colors[i])
        lines.append(f"v {xyz}{rgb}")
    for f in np.asarray(faces) + 1:
        lines.append("f " + " ".join(str(int(k)) for k in f))
    path.write_text("\n".join(lines) + "\n")
    return path


def _cube():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                      [1, 5, 7, 3]])
    return v, quads


def _corner_normals(m: Mesh) -> np.ndarray:
    return m.normals[m.face_normals.reshape(-1)]


# ---------------------------------------------------------------- from_arrays
@pytest.mark.parametrize("kw", [dict(smooth=True), dict(smooth=False), dict(crease_angle=30.0),
                                dict(crease_angle=100.0)])
def test_from_arrays_normals_are_the_obj_loaders(tmp_path, kw):
    import trimesh
    ico = trimesh.creation.icosphere(subdivisions=1)
    for name, (v, f) in {"cube": _cube(), "ico": (ico.vertices, ico.faces)}.items():
        obj = load_obj(_write_obj(tmp_path / f"{name}.obj", v, f), **kw).mesh
        arr = Mesh.from_arrays(np.asarray(v, np.float32), f, **kw)
        np.testing.assert_array_equal(arr.face_positions, obj.face_positions)
        np.testing.assert_array_equal(_corner_normals(arr), _corner_normals(obj))
        assert arr.closed and obj.closed


def test_from_arrays_cube_flat_and_creased_normals_are_the_face_normals():
    v, quads = _cube()
    for kw in (dict(smooth=False), dict(crease_angle=30.0)):
        m = Mesh.from_arrays(v, quads, **kw)
        tri = m.positions[m.face_positions]
        want = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        want /= np.linalg.norm(want, axis=1, keepdims=True)
        got = m.normals[m.face_normals]
        assert np.allclose(got, want[:, None, :])
    smooth = Mesh.from_arrays(v, quads)             # area-weighted: (±1, ±1, ±1)/sqrt 3 at each corner
    assert np.allclose(np.abs(smooth.normals), 1 / np.sqrt(3))


def test_from_arrays_closedness_and_given_attributes():
    v, quads = _cube()
    assert Mesh.from_arrays(v, quads).closed
    assert not Mesh.from_arrays(v, quads[:5]).closed           # a face missing: open
    assert not Mesh.from_arrays(v, quads, closed=False).closed
    n = v / np.linalg.norm(v, axis=1, keepdims=True) * 3     # normalised on the way in
    st = v[:, :2] * 0.5 + 0.5
    rgba = np.tile([255, 0, 51, 7], (8, 1)).astype(np.uint8)
    m = Mesh.from_arrays(v, quads, normals=n, texcoords=st, colors=rgba)
    np.testing.assert_allclose(m.normals, v / np.sqrt(3), rtol=1e-6)
    np.testing.assert_array_equal(m.face_normals, m.face_positions)
    np.testing.assert_allclose(m.texcoords[m.face_texcoords], st[m.face_positions])
    # 8-bit / 255, the alpha kept (RGBA vertex colours: docs/blending.md)
    np.testing.assert_allclose(m.colors, np.tile([1.0, 0.0, 0.2, 7 / 255], (8, 1)), rtol=1e-6)
    assert not m.colors.flags.writeable


@pytest.mark.parametrize("kw, match", [
    (dict(positions=np.zeros((3, 2)), faces=[[0, 1, 2]]), r"positions must have shape \(V, 3\)"),
    (dict(positions=np.zeros((3, 3)), faces=[[0, 1]]), "faces must be an"),
    (dict(positions=np.zeros((3, 3)), faces=[[0, 1, 3]]), "refer to vertex 3"),
    (dict(positions=np.zeros((3, 3)), faces=[[0, 1, 2]], colors=np.zeros((2, 3))),
     r"colors must have shape \(3, 3\)"),
    (dict(positions=np.zeros((3, 3)), faces=[[0, 1, 2]], colors=-np.ones((3, 3))), "is negative"),
    (dict(positions=np.zeros((3, 3)), faces=[[0, 1, 2]], normals=np.zeros((2, 3))), "normals must"),
    (dict(positions=np.zeros((3, 3)), faces=[[0, 1, 2]], smooth=False, crease_angle=10), "crease_angle"),
])
def test_from_arrays_errors(kw, match):
    with pytest.raises(glpipe.MeshError, match=match):
        Mesh.from_arrays(**kw)


# ------------------------------------------------------------- vertex colours
def _lecture_scene():
    return glpipe.load_scene(ROOT / "examples" / "sphere_30_45_25.toml")


def _with_colors(mesh: Mesh, colors) -> Mesh:
    return Mesh(mesh.positions, mesh.normals, mesh.face_positions, mesh.face_normals, mesh.texcoords,
                mesh.face_texcoords, colors=colors)


@pytest.mark.parametrize("shading", ["gouraud", "flat", "phong"])
def test_lecture_sphere_as_vertex_colours_is_the_material(backend, shading):
    """The 30/45/25 sphere: vertex colours (0.3, 0.45, 0.25) under a material whose ambient and
    diffuse are something else give the image of the material (0.3, 0.45, 0.25)."""
    scene = _lecture_scene()
    obj = dataclasses.replace(scene.objects[0], shading=shading)
    colored = dataclasses.replace(obj, mesh=_with_colors(obj.mesh, np.tile(LECTURE_RGB, (len(obj.mesh.positions), 1))),
                                  material=Material(ambient=(1, 0, 1), diffuse=(0, 1, 0), specular=(0, 0, 0),
                                                    shininess=1.0))
    a = glpipe.render(dataclasses.replace(scene, objects=(obj,)), 128, 128, backend=backend)
    b = glpipe.render(dataclasses.replace(scene, objects=(colored,)), 128, 128, backend=backend)
    diff = np.abs(a.color.astype(int) - b.color.astype(int))
    if backend == "gl" and shading == "phong":
        # per fragment the driver interpolates the (constant) colour with barycentric weights
        # whose sum is not exactly 1 in float32, so a product near a rounding boundary may move
        # one step; measured: 1 pixel of 384x384 at 1/255
        assert diff.max() <= 1 and (diff > 0).any(axis=2).mean() < 1e-3
    else:
        assert diff.max() == 0
    np.testing.assert_array_equal(a.depth, b.depth)


def test_vertex_colours_against_hand_computed_values(backend):
    """Two flat triangles facing the camera, one colour per vertex, a directional light at
    lambert 0.8 with ambient 0.25: each triangle is (0.25 + 0.8) * its first vertex's colour
    (the material's ambient and diffuse ignored, its emission added)."""
    v = np.array([[-1, -1, 0], [0, -1, 0], [-1, 1, 0], [0, 1, 0], [1, -1, 0], [1, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [4, 5, 3]])          # first corners 0 and 4
    colors = np.array([[0.3, 0.45, 0.25], [1, 1, 1], [1, 1, 1], [1, 1, 1],
                       [0.6, 0.2, 0.4], [1, 1, 1]], np.float32)
    mesh = Mesh.from_arrays(v, faces, colors=colors, smooth=False)
    mat = Material(ambient=(1, 0, 0), diffuse=(0, 0, 1), specular=(0, 0, 0), shininess=1.0,
                   emission=(0.02, 0.0, 0.0))
    light = Light(direction=(0.0, -0.6, -0.8), ambient=(0.25, 0.25, 0.25), diffuse=(1, 1, 1), specular=(0, 0, 0))
    scene = Scene(objects=(Object(mesh, mat, shading="flat"),), lights=(light,),
                  camera=glpipe.Camera(eye=(0, 0, 3)), width=64, height=64)
    frame = glpipe.render(scene, backend=backend)
    for corner, (x, y) in ((0, (18, 32)), (4, (46, 32))):
        want = np.array([0.02, 0, 0]) + (0.25 + 0.8) * colors[corner].astype(np.float64)
        np.testing.assert_array_equal(frame.color[y, x, :3], np.round(np.clip(want, 0, 1) * 255))


@pytest.mark.parametrize("shading, interpolation, textured, two_sided", [
    ("gouraud", "perspective", False, False), ("gouraud", "linear", True, False),
    ("flat", "perspective", True, True), ("phong", "perspective", False, True),
    ("phong", "linear", True, False), ("phong", "perspective", True, False),
])
def test_vertex_colours_agree_between_backends(gl_context, shading, interpolation, textured, two_sided):
    scene = _lecture_scene()
    obj = scene.objects[0]
    rgb = np.clip(obj.mesh.positions * 0.5 + 0.5, 0, 1)             # a colour that varies everywhere
    textures = (Texture("checker", use="diffuse"), Texture("bricks", use="bump")) if textured else ()
    colored = dataclasses.replace(obj, mesh=_with_colors(obj.mesh, rgb), shading=shading,
                                  interpolation=interpolation, textures=textures, two_sided=two_sided,
                                  material=Material(specular=(0.5, 0.5, 0.5), shininess=20.0))
    s = dataclasses.replace(scene, objects=(colored,))
    gl, ref = render_pair(s, 96, 96)
    result = glpipe.compare(gl, ref, **policy_for(s))
    assert result, result.summary()
    assert gl.color[..., :3].std() > 10                  # the colours show


def test_only_meshes_with_colours_get_the_colour_attribute(gl_context):
    """The colour path is compiled in only with VERTEX_COLOR: the programs of every other mesh
    have no colour attribute (their sources reach the driver with the #ifdef blocks dropped)."""
    from glpipe.gl.renderer import _program
    from glpipe.scene.prepare import prepare
    lights = prepare(_lecture_scene(), 8, 8).lights
    with gl_context.bound():            # the renderer's internals draw on a bound context
        for shading in ("flat", "gouraud", "phong"):
            plain = _program(gl_context, shading, "perspective", None, (), lights)
            colored = _program(gl_context, shading, "perspective", None, (), lights, colored=True)
            assert plain.get("a_color", None) is None and colored.get("a_color", None) is not None
            assert plain is not colored


def test_obj_vertex_colours(tmp_path, backend):
    v, quads = _cube()
    rgb = (v + 1) / 2 * 0.8
    path = _write_obj(tmp_path / "c.obj", v, quads, colors=rgb)
    m = load_obj(path).mesh
    np.testing.assert_allclose(m.colors, rgb.astype(np.float32))
    (tmp_path / "s.toml").write_text('[[lights]]\nposition = [3.0, 4.0, 5.0]\n[[objects]]\nmesh = "c.obj"\n'
                                     'rotate = [30.0, 40.0, 0.0]\n')
    scene = glpipe.load_scene(tmp_path / "s.toml")
    assert scene.objects[0].mesh.colors is not None
    plain = glpipe.load_scene(tmp_path / "s.toml")
    plain = dataclasses.replace(plain, objects=(dataclasses.replace(
        plain.objects[0], mesh=dataclasses.replace(plain.objects[0].mesh, colors=None)),))
    a, b = glpipe.render(scene, 48, 48, backend=backend), glpipe.render(plain, 48, 48, backend=backend)
    assert not np.array_equal(a.color, b.color)
    (tmp_path / "bad.obj").write_text("v 0 0 0 1 0 0\nv 1 0 0 0 -1 0\nv 0 1 0 0 0 1\nf 1 2 3\n")
    with pytest.raises(glpipe.MeshError, match=r"bad.obj:2: vertex colour .* must not be negative"):
        load_obj(tmp_path / "bad.obj")


# ------------------------------------------------------------------- formats
def _ico(colors=False):
    import trimesh
    ico = trimesh.creation.icosphere(subdivisions=2)
    v = ico.vertices.astype(np.float32)
    rgb = np.clip(v * 0.4 + 0.5, 0, 1) if colors else None
    return v, ico.faces, rgb


def _fresh_trimesh(v, f, rgb=None):
    import trimesh
    # a Trimesh whose normals were never asked for: trimesh then writes none into the file
    t = trimesh.Trimesh(v.astype(np.float64), f, process=False)
    if rgb is not None:
        t.visual.vertex_colors = np.round(rgb * 255).astype(np.uint8)
    return t


def _one_mesh_scene(tmp_path, name, obj_params=""):
    (tmp_path / f"{name}.toml").write_text(
        '[camera]\neye = [1.0, 1.5, 3.5]\n[[lights]]\nposition = [3.0, 4.0, 5.0]\nambient = [0.2, 0.2, 0.2]\n'
        f'[[objects]]\nmesh = "{name}"\nshading = "phong"\n{obj_params}'
        'material = { ambient = [0.3, 0.45, 0.25], diffuse = [0.3, 0.45, 0.25], specular = [0.5, 0.5, 0.5], '
        'shininess = 20.0 }\n')
    return glpipe.load_scene(tmp_path / f"{name}.toml")


@pytest.mark.parametrize("colors", [False, True])
def test_formats_round_trip_render_like_the_obj(tmp_path, gl_context, colors):
    """A mesh saved by trimesh as PLY, STL and GLB renders like the same OBJ (normals computed
    from the positions in each, smooth; STL has no colours)."""
    v, f, rgb = _ico(colors)
    if colors:
        rgb = np.round(rgb * 255) / 255        # what the 8-bit PLY/GLB colours hold
    _write_obj(tmp_path / "m.obj", v, f, colors=rgb)
    ref_scene = _one_mesh_scene(tmp_path, "m.obj", "mesh_params = { smooth = true }\n")
    want = render_pair(ref_scene, 96, 96)
    assert glpipe.compare(*want, **policy_for(ref_scene))
    for ext in ("ply", "stl", "glb"):
        if colors and ext == "stl":
            continue
        _fresh_trimesh(v, f, rgb).export(tmp_path / f"m.{ext}")
        scene = _one_mesh_scene(tmp_path, f"m.{ext}")
        mesh = scene.objects[0].mesh
        assert mesh.closed and (mesh.colors is not None) == colors
        got = render_pair(scene, 96, 96)
        for backend, a, b in (("gl", want[0], got[0]), ("reference", want[1], got[1])):
            result = glpipe.compare(a, b, **policy_for(scene))
            assert result, f"{ext} on {backend}: {result.summary()}"
        assert glpipe.compare(*got, **policy_for(scene))


def test_ply_file_normals_are_kept_unless_smooth_is_given(tmp_path):
    v, f, _ = _ico()
    t = _fresh_trimesh(v, f)
    n = np.asarray(t.vertex_normals)            # asked for: the PLY now carries nx ny nz
    t.export(tmp_path / "n.ply")
    from glpipe.formats.meshes import load_mesh_file
    (part,) = load_mesh_file(tmp_path / "n.ply")
    np.testing.assert_allclose(part.mesh.normals[part.mesh.face_normals], n[f], atol=1e-6)
    (flat,) = load_mesh_file(tmp_path / "n.ply", smooth=False)
    assert len(flat.mesh.normals) == len(f)


def test_off_file_and_mesh_from_trimesh(tmp_path):
    import trimesh
    v, f, _ = _ico()
    _fresh_trimesh(v, f).export(tmp_path / "m.off")
    from glpipe.formats.meshes import load_mesh_file
    (part,) = load_mesh_file(tmp_path / "m.off")
    assert part.mesh.n_faces == len(f) and part.mesh.closed and part.material is None
    m = Mesh.from_trimesh(trimesh.creation.box(), smooth=False)
    assert m.n_faces == 12 and m.closed and len(m.normals) == 12
    with pytest.raises(glpipe.MeshError, match="needs a trimesh.Trimesh"):
        Mesh.from_trimesh(trimesh.Scene())


def test_gltf_material_and_texture_mapping(tmp_path, gl_context):
    import trimesh
    from PIL import Image
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    img = Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8))
    mat = trimesh.visual.material.PBRMaterial(baseColorFactor=[0.5, 1.0, 1.0, 1.0], metallicFactor=0.25,
                                              roughnessFactor=0.5, emissiveFactor=[0.1, 0.0, 0.0],
                                              baseColorTexture=img)
    t = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=(v[:, :2] + 1) / 2, material=mat),
                        process=False)
    t.export(tmp_path / "q.glb")
    from glpipe.formats.meshes import load_mesh_file
    (part,) = load_mesh_file(tmp_path / "q.glb")
    base = np.array([128 / 255, 1.0, 1.0])                 # trimesh keeps the factor as 8 bits
    np.testing.assert_allclose(part.material.diffuse, base * 0.75)
    np.testing.assert_allclose(part.material.ambient, base * 0.75)
    np.testing.assert_allclose(part.material.specular, 0.04 * 0.75 + base * 0.25)
    assert part.material.shininess == pytest.approx(2 / 0.25 ** 2 - 2)      # alpha = 0.5^2
    np.testing.assert_allclose(part.material.emission, [0.1, 0, 0])
    assert sorted(x.use for x in part.textures) == ["ambient", "diffuse"]
    texels = part.textures[0].image
    np.testing.assert_array_equal(texels[0, 0], [0, 0, 1, 1])       # row 0 = the image's bottom
    np.testing.assert_array_equal(texels[1, 1], [0, 1, 0, 1])
    # uv (0, 0) is the image's bottom-left (blue) texel, as for OBJ: the scene's bottom-left corner
    scene = Scene(objects=(Object(part.mesh, Material(ambient=(0, 0, 0), diffuse=(1, 1, 1)),
                                  textures=tuple(dataclasses.replace(x, filter="nearest")
                                                 for x in part.textures if x.use == "diffuse")),),
                  lights=(Light(direction=(0, 0, -1), specular=(0, 0, 0)),),
                  camera=glpipe.Camera(eye=(0, 0, 2.5)), width=64, height=64)
    gl, ref = render_pair(scene)
    assert glpipe.compare(gl, ref, **policy_for(scene))
    assert tuple(gl.color[50, 14, :3]) == (0, 0, 255) and tuple(gl.color[14, 14, :3]) == (255, 0, 0)


def test_gltf_resources_are_read_through_the_input_checks(tmp_path):
    import trimesh
    v, f, _ = _ico()
    d = tmp_path / "g"
    d.mkdir()
    _fresh_trimesh(v, f).export(d / "m.gltf")
    bins = sorted(p.name for p in d.iterdir() if p.suffix == ".bin")
    assert bins
    from glpipe.formats.meshes import load_mesh_file
    assert load_mesh_file(d / "m.gltf")[0].mesh.n_faces == len(f)
    first = d / bins[0]
    first.unlink()
    os.mkfifo(first)                 # would block a plain open() forever
    with pytest.raises(glpipe.MeshError, match="FIFO"):
        load_mesh_file(d / "m.gltf")


def test_scene_file_mesh_errors(tmp_path):
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "nope.ply"\n')
    with pytest.raises(glpipe.SceneError, match=r"objects\[0\].mesh: 'nope.ply' is not a built-in mesh and no such"):
        glpipe.load_scene(tmp_path / "s.toml")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    (tmp_path / "t.toml").write_text('[[objects]]\nmesh = "bad.ply"\n')
    with pytest.raises(glpipe.SceneError, match=r"objects\[0\].mesh: .*bad.ply: trimesh cannot read"):
        glpipe.load_scene(tmp_path / "t.toml")
    (tmp_path / "u.toml").write_text('[[objects]]\nmesh = "bad.ply"\nmesh_params = { smoth = true }\n')
    with pytest.raises(glpipe.SceneError, match=r"mesh_params.smoth"):
        glpipe.load_scene(tmp_path / "u.toml")


def test_without_trimesh_the_error_says_how_to_install_it(tmp_path, monkeypatch):
    v, f, _ = _ico()
    _fresh_trimesh(v, f).export(tmp_path / "m.ply")
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "m.ply"\n')
    monkeypatch.setitem(sys.modules, "trimesh", None)       # import trimesh raises ImportError
    with pytest.raises(glpipe.SceneError, match=r"objects\[0\].mesh: .*pip install 'glpipe\[formats\]'"):
        glpipe.load_scene(tmp_path / "s.toml")
    from glpipe.formats.meshes import load_mesh_file
    with pytest.raises(glpipe.MeshError, match=r"needs trimesh, which is not installed"):
        load_mesh_file(tmp_path / "m.ply")
    from glpipe.tools.cli import main
    assert main(["render", str(tmp_path / "m.ply"), "-o", str(tmp_path / "o.png")]) == 1


# ----------------------------------------------------------------------- CLI
@pytest.mark.parametrize("ext", ["obj", "glb"])
def test_cli_renders_a_mesh_file_framed(tmp_path, gl_context, ext, capsys):
    from PIL import Image
    from glpipe.tools.cli import main
    v, f, rgb = _ico(colors=True)
    v = v * np.float32(7.0) + np.float32(20.0)              # far from the origin: the camera must follow
    if ext == "obj":
        _write_obj(tmp_path / "m.obj", v, f)
    else:
        _fresh_trimesh(v, f, rgb).export(tmp_path / "m.glb")
    out = tmp_path / "out.png"
    assert main(["render", str(tmp_path / f"m.{ext}"), "-o", str(out), "--size", "80x64"]) == 0
    img = np.asarray(Image.open(out))
    assert img.shape == (64, 80, 3)
    lit = img.max(axis=2) > 0
    rows, cols = np.flatnonzero(lit.any(axis=1)), np.flatnonzero(lit.any(axis=0))
    # framed: the whole sphere inside the image, filling most of its height
    assert rows[0] > 0 and rows[-1] < 63 and cols[0] > 0 and cols[-1] < 79
    assert rows[-1] - rows[0] > 0.6 * 64
    if ext == "glb":
        assert img[lit].std(axis=0).max() > 10         # the vertex colours show
    scene = glpipe.formats.scenefile.scene_from_mesh_file(tmp_path / f"m.{ext}", 80, 64)
    gl, ref = render_pair(scene)
    assert glpipe.compare(gl, ref, **policy_for(scene))


def test_gltf_vertex_colours_are_multiplied_by_the_base_colour(tmp_path):
    """glTF multiplies COLOR_0 by the base colour: the colours standing for rho_a and rho_d are
    COLOR_0 * b * (1 - m)."""
    import trimesh
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    mat = trimesh.visual.material.PBRMaterial(baseColorFactor=[0.5, 1.0, 1.0, 1.0], metallicFactor=0.5)
    visual = trimesh.visual.TextureVisuals(uv=v[:, :2], material=mat)
    visual.vertex_attributes["color"] = np.tile([255, 51, 0, 255], (4, 1)).astype(np.uint8)
    trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], visual=visual, process=False).export(tmp_path / "c.glb")
    from glpipe.formats.meshes import load_mesh_file
    (part,) = load_mesh_file(tmp_path / "c.glb")
    np.testing.assert_allclose(part.mesh.colors, np.tile([128 / 255 * 0.5, 0.2 * 0.5, 0], (4, 1)), rtol=1e-6)


def test_cli_mesh_file_errors(tmp_path, capsys):
    from glpipe.tools.cli import main
    assert main(["render", str(tmp_path / "nope.stl"), "-o", str(tmp_path / "o.png")]) == 1
    assert "nope.stl: no such mesh file" in capsys.readouterr().err
    os.mkfifo(tmp_path / "f.ply")
    assert main(["render", str(tmp_path / "f.ply"), "-o", str(tmp_path / "o.png")]) == 1
    assert "FIFO" in capsys.readouterr().err


def test_check_and_watch_take_a_mesh_file_as_render_does(tmp_path, capsys, gl_context):
    """`glpipe check` and `glpipe watch` take the mesh file `glpipe render` takes, framed the
    same way (they used to read it as TOML: "invalid TOML" at its first line)."""
    from PIL import Image
    from glpipe.tools.cli import main
    obj = tmp_path / "tet.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    size = ["--size", "40x32"]
    assert main(["render", str(obj), "-o", str(tmp_path / "r.png"), *size]) == 0
    assert main(["check", str(obj), "--diff", str(tmp_path / "d.png"), *size]) == 0
    out = capsys.readouterr().out
    assert "AGREE" in out and "TOML" not in out
    assert main(["watch", str(obj), "-o", str(tmp_path / "w.png"), "--once", *size]) == 0
    assert "[1] w.png: 40x32" in capsys.readouterr().out
    with Image.open(tmp_path / "r.png") as a, Image.open(tmp_path / "w.png") as b:
        assert np.array_equal(np.asarray(a), np.asarray(b))


# ------------------------------------------------- bad input refused (issue 22.3, 22.4)
def _textured_gltf(d):
    """A textured quad as a .gltf whose image is the external file tex.png."""
    import json
    import trimesh
    from PIL import Image
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    img = Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8))
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img)
    visual = trimesh.visual.TextureVisuals(uv=v[:, :2], material=mat)
    d.mkdir()
    trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], visual=visual, process=False).export(d / "m.gltf")
    doc = json.loads((d / "m.gltf").read_text())
    doc["images"] = [{"uri": "tex.png"}]
    (d / "m.gltf").write_text(json.dumps(doc))
    img.save(d / "tex.png")
    return d / "m.gltf", doc


@pytest.mark.parametrize("case", ["missing", "outside", "fifo", "not an image", "glb not an image"])
def test_gltf_image_that_cannot_be_read_is_an_error(tmp_path, case):
    """glTF images trimesh cannot read used to be dropped (the model rendered untextured):
    now a MeshError naming the model, the image and what to do, as for a buffer."""
    import json
    from glpipe.formats.meshes import load_mesh_file
    path, doc = _textured_gltf(tmp_path / "g")
    (part,) = load_mesh_file(path)
    assert len(part.textures) == 2                      # the sound file keeps its texture
    want = {"missing": r"m.gltf: glTF image 0 \(nope.png\): .*nope.png: no such glTF image",
            "outside": r"m.gltf: glTF image 0 \(\.\./\.\./\.\./\.\./etc/passwd\): .*only to files in its own folder",
            "fifo": r"m.gltf: glTF image 0 \(tex.png\): .*tex.png: is a FIFO",
            "not an image": r"m.gltf: glTF image 0 \(tex.png\) is not an image glpipe can read .*; give",
            "glb not an image": r"m.glb: glTF image 0 \(buffer view \d+\) is not an image glpipe can read"}[case]
    if case in ("missing", "outside"):
        doc["images"] = [{"uri": "nope.png" if case == "missing" else "../../../../etc/passwd"}]
        path.write_text(json.dumps(doc))
    elif case == "fifo":
        (path.parent / "tex.png").unlink()
        os.mkfifo(path.parent / "tex.png")             # would block a plain open() forever
    elif case == "not an image":
        (path.parent / "tex.png").write_text("hello")
    else:
        import trimesh
        glb = tmp_path / "m.glb"
        trimesh.load(path, force="mesh").export(glb)
        data = bytearray(glb.read_bytes())
        at = data.find(b"\x89PNG")
        assert at > 0
        data[at:at + 8] = b"NOTAPNG!"                  # the embedded image's signature broken
        glb.write_bytes(bytes(data))
        path = glb
    with pytest.raises(glpipe.MeshError, match=want):
        load_mesh_file(path)


_PLY_HEAD = ("ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n"
             "property float z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n")


def _ply(fmt, v, f, nv=None, nf=None, cut=0):
    import struct
    head = _PLY_HEAD.format(fmt=fmt, nv=len(v) if nv is None else nv, nf=len(f) if nf is None else nf)
    if fmt == "ascii":
        body = "".join(" ".join(str(c) for c in p) + "\n" for p in v)
        body += "".join(f"{len(x)} " + " ".join(map(str, x)) + "\n" for x in f)
        data = (head + body).encode()
    else:
        o = "<" if fmt == "binary_little_endian" else ">"
        body = np.asarray(v, o + "f4").tobytes()
        for x in f:
            body += struct.pack(o + "B", len(x)) + np.asarray(x, o + "i4").tobytes()
        data = head.encode() + body
    return data[:len(data) - cut]


_TRI = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("case, kw, want", [
    ("negative index", dict(f=[[0, 1, -1]]), r"PLY face 0 refers to vertex -1, but the file has vertices 0 to 2"),
    ("index too large", dict(f=[[0, 1, 2], [0, 1, 3]]), r"PLY face 1 refers to vertex 3, but the file has vertices 0 to 2"),
    ("faces claimed", dict(nf=10_000_000), r"truncated PLY file: the header says element 'face' has 10000000 rows, "
                                           r"the file ends after 1"),
    ("vertices claimed", dict(nv=5, f=[]), r"truncated PLY file: the header says element 'vertex' has 5 rows"),
    ("cut short", dict(cut=2), r"truncated PLY file: the header says element 'face' has 1 row, the file ends after 0"),
    ("nan", dict(v=[[0, 0, 0], [1, 0, float("nan")], [0, 1, 0]]), r"PLY vertex 1 has z = nan, not a finite number"),
    ("inf", dict(v=[[0, 0, 0], [float("-inf"), 0, 0], [0, 1, 0]]), r"PLY vertex 1 has x = -inf, not a finite number"),
])
def test_ply_bad_input_is_refused_saying_which(tmp_path, fmt, case, kw, want):
    """trimesh's PLY reader let these through (a face index -1 wrapped to the last vertex and
    rendered, a header claiming 10^7 faces with 1 present rendered) or reported them as
    "no triangles": each is now a MeshError naming the file, the element and the row."""
    from glpipe.formats.meshes import load_mesh_file
    ok = tmp_path / "ok.ply"
    ok.write_bytes(_ply(fmt, _TRI, [[0, 1, 2]]))
    assert load_mesh_file(ok)[0].mesh.n_faces == 1
    args = dict(v=_TRI, f=[[0, 1, 2]])
    args.update(kw)
    bad = tmp_path / "bad.ply"
    bad.write_bytes(_ply(fmt, **args))
    with pytest.raises(glpipe.MeshError, match=r"bad.ply: " + want):
        load_mesh_file(bad)


def test_ply_check_keeps_real_files_and_their_colours(tmp_path):
    """Files trimesh writes (vertex colours, normals, both encodings) pass the check unchanged."""
    from glpipe.formats.meshes import load_mesh_file
    v, f, rgb = _ico(colors=True)
    for enc in ("ascii", "binary"):
        _fresh_trimesh(v, f, rgb).export(tmp_path / f"{enc}.ply", encoding=enc)
        (part,) = load_mesh_file(tmp_path / f"{enc}.ply")
        assert part.mesh.n_faces == len(f) and part.mesh.colors is not None


# -------------------------------------- face colours and materials kept (issue 22.2)
def _half_red_half_blue():
    """An icosphere whose faces are red where x > 0 and blue elsewhere (``visual.face_colors``)."""
    import trimesh
    tm = trimesh.creation.icosphere(subdivisions=2)
    fc = np.zeros((len(tm.faces), 4), np.uint8)
    fc[:, 3] = 255
    right = tm.triangles_center[:, 0] > 0
    fc[right, 0] = 255
    fc[~right, 2] = 255
    tm.visual.face_colors = fc
    assert tm.visual.kind == "face"
    return tm, right


def _lit_scene(obj, size=64):
    return Scene(objects=(obj,), lights=(Light(direction=(0, 0, -1), specular=(0, 0, 0)),),
                 camera=glpipe.Camera(eye=(0, 0, 4)), width=size, height=size)


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_face_colours_are_kept_flat_per_face_on_both_backends(tmp_path, gl_context, shading):
    """trimesh's ``visual.face_colors`` used to draw grey: now each face has its colour (its
    triangle gets corners of its own), from Mesh.from_trimesh and from a PLY file alike."""
    tm, right = _half_red_half_blue()
    tm.export(tmp_path / "fc.ply")
    from glpipe.formats.meshes import load_mesh_file
    (part,) = load_mesh_file(tmp_path / "fc.ply")
    for m in (Mesh.from_trimesh(tm), part.mesh):
        corner = m.colors[m.face_positions]                         # (F, 3 corners, rgb)
        assert (corner == corner[:, :1]).all()                      # one colour per face
        np.testing.assert_array_equal(corner[:, 0], np.where(right[:, None], [1, 0, 0], [0, 0, 1]))
        assert m.closed                                             # split corners still join
        scene = _lit_scene(Object(m, shading=shading))
        gl, ref = render_pair(scene)
        assert glpipe.compare(gl, ref, **policy_for(scene))
        left_px, right_px = gl.color[32, 16, :3], gl.color[32, 48, :3]
        assert left_px[2] > 150 and left_px[0] == 0 and right_px[0] > 150 and right_px[2] == 0


def test_cli_renders_face_colours_of_a_ply(tmp_path, gl_context):
    from PIL import Image
    from glpipe.tools.cli import main
    tm, _ = _half_red_half_blue()
    tm.export(tmp_path / "fc.ply")
    assert main(["render", str(tmp_path / "fc.ply"), "-o", str(tmp_path / "o.png"), "--size", "64x64"]) == 0
    img = np.asarray(Image.open(tmp_path / "o.png")).reshape(-1, 3).astype(int)
    assert (img[:, 0] - img[:, 2] > 100).any() and (img[:, 2] - img[:, 0] > 100).any()


def test_mesh_from_trimesh_keeps_the_files_material_and_texture(tmp_path, gl_context):
    """``Mesh.from_trimesh(trimesh.load("red.glb", force="mesh"))`` drew grey (202): the material
    is now the mesh's, which an Object given no material draws with, as load_mesh_file does."""
    import trimesh
    from glpipe.formats.meshes import load_mesh_file
    tm = trimesh.creation.icosphere(subdivisions=2)
    red = trimesh.visual.material.PBRMaterial(baseColorFactor=[253, 9, 9, 255], metallicFactor=0.0)
    tm.visual = trimesh.visual.TextureVisuals(material=red)
    tm.export(tmp_path / "red.glb")
    mesh = Mesh.from_trimesh(trimesh.load(tmp_path / "red.glb", force="mesh"))
    (part,) = load_mesh_file(tmp_path / "red.glb")
    assert mesh.material == part.material and mesh.material.diffuse[0] == pytest.approx(253 / 255)
    obj = Object(mesh)
    assert obj.material == mesh.material
    scene = _lit_scene(obj)
    gl, ref = render_pair(scene)
    assert glpipe.compare(gl, ref, **policy_for(scene))
    r, g, b = gl.color[32, 32, :3]
    assert r > 240 and g < 30 and b < 30
    grey = Material()
    assert Object(mesh, material=grey).material == grey           # the object's own wins
    assert Object(Mesh.from_trimesh(trimesh.creation.box())).material == Material()
    # a base-colour texture comes along too, and draws as load_mesh_file's does
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    from PIL import Image
    img = Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8))
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img, metallicFactor=0.0)
    trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False,
                    visual=trimesh.visual.TextureVisuals(uv=(v[:, :2] + 1) / 2, material=mat)).export(tmp_path / "q.glb")
    quad = Mesh.from_trimesh(trimesh.load(tmp_path / "q.glb", force="mesh"))
    assert sorted(t.use for t in quad.textures) == ["ambient", "diffuse"]
    (qpart,) = load_mesh_file(tmp_path / "q.glb")
    a = glpipe.render(_lit_scene(Object(quad)))
    b = glpipe.render(_lit_scene(Object(qpart.mesh, qpart.material, textures=qpart.textures)))
    np.testing.assert_array_equal(a.color, b.color)
    assert len({tuple(px) for px in a.color[8:56, 8:56, :3].reshape(-1, 3)}) >= 4


def test_gltf_image_no_texture_uses_is_not_read(tmp_path):
    """Only images a texture uses (its "source") are read: one reached only through an
    extension (a KTX2 image beside a PNG fallback) or used by nothing does not refuse the model."""
    import json
    from glpipe.formats.meshes import load_mesh_file
    path, doc = _textured_gltf(tmp_path / "g")
    doc["images"].append({"uri": "basis.ktx2"})        # missing, and used by no texture's source
    path.write_text(json.dumps(doc))
    (part,) = load_mesh_file(path)
    assert len(part.textures) == 2
