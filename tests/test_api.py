"""The Python API as a user meets it: textures from a path, open and closed meshes,
a camera per render, comparisons of different sizes, and transforms float32 cannot carry."""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from PIL import Image

import glpipe
from conftest import render_pair
from glpipe import Camera, Light, Material, Mesh, Object, Scene, SceneError, Texture, UsageError
from glpipe.formats.textures import load_image
from glpipe.scene import primitives, transforms


# ------------------------------------------------------------- textures from a path
@pytest.fixture
def image_file(tmp_path):
    rgb = np.zeros((4, 8, 3), np.uint8)
    rgb[..., 0] = np.arange(8) * 30
    rgb[..., 1] = np.arange(4)[:, None] * 60
    path = tmp_path / "earth.png"
    Image.fromarray(rgb).save(path)
    return path


def test_texture_accepts_an_image_path_like_the_scene_file(image_file, monkeypatch):
    expected = load_image(image_file)
    for source in (str(image_file), image_file):
        tex = Texture(source=source)
        assert not tex.is_procedural and tex.source == str(image_file)
        assert np.array_equal(tex.image, expected)
    monkeypatch.chdir(image_file.parent)            # relative to the working directory
    assert np.array_equal(Texture(source="earth.png", use="color").image, expected)


def test_texture_path_renders_like_the_scene_file_texture(image_file):
    scene_file = image_file.parent / "s.toml"
    scene_file.write_text('[[objects]]\nmesh = "plane"\nrotate = [90, 0, 0]\n'
                          '[[objects.textures]]\nsource = "earth.png"\nuse = "color"\nfilter = "nearest"\n')
    loaded = glpipe.load_scene(scene_file)
    obj = loaded.objects[0]
    by_path = dataclasses.replace(obj, textures=(Texture(source=image_file, use="color", filter="nearest"),))
    a = glpipe.render(loaded, 32, 32, backend="reference")
    b = glpipe.render(dataclasses.replace(loaded, objects=(by_path,)), 32, 32, backend="reference")
    assert np.array_equal(a.color, b.color) and a.color[..., 0].max() > 100


def test_unreadable_texture_says_what_is_wrong_not_pillows_file_object(tmp_path):
    """A 0-byte or non-image texture file: the message said "cannot identify image file
    <_io.BufferedReader name=3>" (Pillow's repr of the open file), which tells the user
    neither that the file is empty nor what to put there."""
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(SceneError) as e:
        load_image(empty)
    msg = str(e.value)
    assert "BufferedReader" not in msg and "empty (0 bytes)" in msg and "empty.png" in msg, msg
    junk = tmp_path / "junk.png"
    junk.write_text("not an image\n")
    with pytest.raises(SceneError) as e:
        load_image(junk)
    msg = str(e.value)
    assert "BufferedReader" not in msg and "not an image file" in msg and "PNG" in msg, msg


def test_texture_path_that_is_no_file_says_where_it_looked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SceneError, match=r"'nope\.jpg' is neither a procedural texture .* nor an "
                                         r"image file \(looked for .*nope\.jpg\)"):
        Texture(source="nope.jpg")
    (tmp_path / "folder.png").mkdir()
    with pytest.raises(SceneError, match="neither a procedural texture"):
        Texture(source="folder.png")


# ------------------------------------------------------------------- closedness
QUAD = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
CCW = np.array([[0, 1, 2], [0, 2, 3]])            # facing +z, towards the camera


def _quad(faces, **kw):
    return Mesh(QUAD, [[0, 0, 1]], faces, np.zeros_like(faces), **kw)


@pytest.mark.parametrize("faces", [CCW, CCW[:, ::-1]], ids=["facing", "wound-away"])
def test_an_open_quad_is_detected_open_and_drawn_either_way(faces):
    mesh = _quad(faces)
    assert mesh.closed is False
    obj = Object(mesh, Material(emission=(1, 1, 1)))
    assert obj.cull == "none"
    frame = glpipe.render(Scene(objects=[obj]), 16, 16, backend="reference")
    assert (frame.color[..., 3] > 0).sum() > 50


def test_closed_meshes_are_detected_closed():
    for make in (primitives.cube, primitives.sphere, primitives.torus, primitives.barn):
        m = make()
        assert Mesh(m.positions, m.normals, m.face_positions, m.face_normals).closed is True, make.__name__
    # a tetrahedron given by index, and one whose corners are copies (split per face)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert Mesh(tet, [[0, 0, 1]], faces, np.zeros_like(faces)).closed is True
    split = np.arange(12).reshape(4, 3)
    assert Mesh(tet[faces.ravel()], [[0, 0, 1]], split, np.zeros_like(split)).closed is True
    # both windings of one quad share its diagonal among four faces: not a closed surface
    assert _quad(np.vstack([CCW, CCW[:, ::-1]])).closed is False


def test_broken_closed_meshes_are_detected_open():
    cube = primitives.cube()
    kw = dict(positions=cube.positions, normals=cube.normals)
    faces, normals = cube.face_positions, cube.face_normals
    assert Mesh(face_positions=faces[2:], face_normals=normals[2:], **kw).closed is False       # a hole
    flipped = faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert Mesh(face_positions=flipped, face_normals=normals, **kw).closed is False            # one face reversed
    doubled = np.vstack([faces, faces[:1]])                                                    # a face twice
    assert Mesh(face_positions=doubled, face_normals=np.vstack([normals, normals[:1]]), **kw).closed is False
    assert _quad(CCW[:0]).closed is False                                                      # no faces


def test_closed_can_still_be_told():
    assert _quad(CCW, closed=True).closed is True
    assert primitives.cube().closed is True
    cube = primitives.cube()
    assert Mesh(cube.positions, cube.normals, cube.face_positions, cube.face_normals,
                closed=False).closed is False
    with pytest.raises(glpipe.MeshError, match="closed must be True, False or None"):
        _quad(CCW, closed="yes")


# ---------------------------------------------------------------- camera override
def _lit_sphere_scene():
    return Scene(objects=[Object(primitives.sphere(16, 8), glpipe.MATERIAL_PRESETS["plastic"],
                                 shading="phong")],
                 lights=[Light(position=(2, 3, 4))], camera=Camera(eye=(0, 0, 4)), width=32, height=24)


def test_render_camera_override_equals_a_replaced_scene(backend):
    scene = _lit_sphere_scene()
    own = glpipe.render(scene, backend=backend)
    for eye in ((3, 1, 2), (-2, 2, 3)):
        cam = Camera(eye=eye, fov_y=50)
        override = glpipe.render(scene, backend=backend, camera=cam)
        replaced = glpipe.render(dataclasses.replace(scene, camera=cam), backend=backend)
        assert np.array_equal(override.color, replaced.color)
        assert np.array_equal(override.depth, replaced.depth)
        assert not np.array_equal(override.color, own.color)
    assert scene.camera == Camera(eye=(0, 0, 4))           # the scene itself is untouched
    assert np.array_equal(glpipe.render(scene, backend=backend).color, own.color)


def test_render_camera_override_agrees_across_backends(gl_context):
    cam = Camera(eye=(3, 1, 2), near=0.5, far=20)
    gl, ref = (glpipe.render(_lit_sphere_scene(), backend=b, camera=cam) for b in ("gl", "reference"))
    assert glpipe.compare(gl, ref)
    assert (gl.near, gl.far) == (0.5, 20)


def test_render_camera_override_must_be_a_camera():
    with pytest.raises(SceneError, match="camera must be a glpipe.Camera"):
        glpipe.render(_lit_sphere_scene(), backend="reference", camera=(0, 0, 4))


# ---------------------------------------------------------------------- compare
def test_compare_of_what_is_not_a_frame_says_what_it_takes():
    """glpipe.compare(frame, "golden.png") raised AttributeError ('str' object has no attribute
    'color'); either argument of the wrong kind is a UsageError naming what is expected."""
    a = glpipe.render(_lit_sphere_scene(), 8, 8, backend="reference")
    with pytest.raises(UsageError, match="second argument .* got str.*glpipe compare"):
        glpipe.compare(a, "golden.png")
    with pytest.raises(UsageError, match="first argument is the frame .* got ndarray"):
        glpipe.compare(a.color, a)


def test_compare_of_two_sizes_answers_in_api_terms():
    scene = _lit_sphere_scene()
    a = glpipe.render(scene, 16, 12, backend="reference")
    b = glpipe.render(scene, 8, 8, backend="reference")
    with pytest.raises(glpipe.GlpipeError) as e:
        glpipe.compare(a, b)
    msg = str(e.value)
    assert isinstance(e.value, ValueError)
    assert "16x12 vs 8x8" in msg and "width and height" in msg and "--size" not in msg


# ------------------------------------------------------------ extreme transforms
def _scene_file(tmp_path, object_keys):
    p = tmp_path / "extreme.toml"
    p.write_text(f'[camera]\neye = [0, 0, 4]\n[[lights]]\nposition = [2, 3, 4]\n'
                 f'[[objects]]\nmesh = "sphere"\n{object_keys}\n')
    return p


@pytest.mark.parametrize("keys, key, words", [
    ("scale = [1e30, 1e-30, 1.0]\nrotate = [30, 40, 50]", "objects[0].scale", "magnitudes from 1e-30"),
    ("scale = 5e-324\nrotate = [30, 40, 50]", "objects[0].scale", "magnitudes from 4.94e-324"),
    ("scale = [1e-160, 1, 1]", "objects[0].scale", "magnitudes from 1e-160"),
    ("scale = [1e19, 1e19, 1e19]", "objects[0].scale", "keep them within"),
    ("scale = [1000, 1e-4, 1]\nrotate = [30, 40, 50]", "objects[0].scale", "1e+07 times more"),
    ("translate = [3e18, 0, 0]", "objects[0].translate", "beyond 2.31e+18"),
])
def test_transforms_float32_cannot_carry_are_refused_at_load(tmp_path, keys, key, words):
    path = _scene_file(tmp_path, keys)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # no NumPy RuntimeWarning leaks out
        with pytest.raises(SceneError) as e:
            glpipe.load_scene(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: {key}: ") and words in msg and "\n" not in msg, msg


def test_camera_and_lights_beyond_float32_lighting_are_refused(tmp_path):
    (tmp_path / "x.toml").write_text('[camera]\neye = [0, 0, 1e19]\n')
    with pytest.raises(SceneError, match=r"camera\.eye: .* beyond 2\.31e\+18"):
        glpipe.load_scene(tmp_path / "x.toml")
    (tmp_path / "y.toml").write_text('[[lights]]\nposition = [0, -4e18, 0]\n')
    with pytest.raises(SceneError, match=r"lights\[0\]\.position: .* beyond 2\.31e\+18"):
        glpipe.load_scene(tmp_path / "y.toml")
    with pytest.raises(SceneError, match=r"object\.scale .* 1e\+07 times more"):
        Object(primitives.cube(), scale=(1, 1e-7, 1))


def _near_extreme(label):
    sph = primitives.sphere(16, 8)
    mat = Material(specular=(0.5, 0.5, 0.5))
    if label.startswith("uniform"):
        k = float(label.split()[1])
        return Scene(objects=[Object(sph, mat, scale=k, rotate=(30, 40, 50), shading=label.split()[2])],
                     lights=[Light(position=(k, 1.5 * k, k)),
                             Light(position=(-k, 0, 2 * k), attenuation=(1, 0.5 / k, 0.25 / k / k)),
                             Light(direction=(-1, -1, -1))],
                     camera=Camera(eye=(0, 0, 2 * k), near=0.5 * k, far=5 * k))
    shading = label.split()[1]
    if label.startswith("flattened"):
        return Scene(objects=[Object(sph, mat, scale=(1e3, 1e-3, 1), rotate=(30, 40, 50), shading=shading)],
                     lights=[Light(position=(2, 3, 4)), Light(position=(-2, 0, 2), attenuation=(1, 0.5, 0.25))],
                     camera=Camera(eye=(0, 0, 1500), far=5000))
    # an object near the edge of the world, seen from the opposite edge
    return Scene(objects=[Object(sph, mat, scale=1e17, translate=(2.0 ** 61 - 1.1e17, 0, 0), shading=shading)],
                 lights=[Light(position=(0, 1e18, 0)), Light(position=(0, 0, 0), attenuation=(1, 0, 1e-36))],
                 camera=Camera(eye=(-2.0 ** 61, 0, 0), target=(1, 0, 0), far=1e19, near=1e16, fov_y=1))


@pytest.mark.parametrize("label", [
    # 5e17 and 2^59 Phong differed by 5/255 and 11/255 before the normal matrix was scaled
    "uniform 5e17 phong", "uniform 5.764607523034235e17 phong", "uniform 1e-18 phong",
    "uniform 8.673617379884035e-19 flat", "flattened phong", "flattened gouraud", "far phong",
])
def test_near_extreme_transforms_agree_on_both_backends(label, gl_context):
    scene = _near_extreme(label)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gl, ref = render_pair(scene, 48, 48)
    result = glpipe.compare(gl, ref)
    assert result, result.summary()
    assert result.coverage_a > 0


def test_normal_matrix_is_scaled_by_a_power_of_two_only():
    mv = transforms.model_matrix((0, 0, 0), (30, 40, 50), (1e17, 3e17, 2e17))
    exact = np.linalg.inv(mv[:3, :3]).T
    scaled = transforms.normal_matrix(mv)
    ratio = scaled / exact
    assert np.allclose(ratio, ratio.flat[0], rtol=0) and np.log2(ratio.flat[0]).is_integer()
    assert 0.5 <= np.abs(scaled).max() < 1


def test_camera_fov_too_narrow_for_float32_is_refused():
    # 1/tan(fov/2) would divide by zero (5e-324) or overflow float32 (1e-37) in the projection
    for fov in (5e-324, 1e-37, 1e-36):
        with pytest.raises(glpipe.SceneError, match="camera.fov_y .* too narrow"):
            glpipe.Camera(fov_y=fov)
    glpipe.render(glpipe.Scene(camera=glpipe.Camera(fov_y=1e-27)), 8, 8, backend="reference")


@pytest.mark.parametrize("make", [
    lambda: glpipe.Material(opacity="0.5"),
    lambda: glpipe.Material(shininess="32"),
    lambda: glpipe.Material(shininess=b"32"),
    lambda: glpipe.Object(glpipe.primitives.sphere(8, 5), alpha_cutoff="0.5"),
    lambda: glpipe.Light(position=(1.0, 2.0, 3.0), attenuation=("1", 0.0, 0.0)),
], ids=["opacity", "shininess", "bytes", "alpha_cutoff", "attenuation"])
def test_numbers_given_as_strings_are_refused_as_scene_files_refuse_them(make):
    with pytest.raises(glpipe.SceneError, match="must be a number"):
        make()


def test_opacity_on_an_opaque_object_is_said_to_have_no_effect():
    glass = glpipe.Material(opacity=0.2)
    with pytest.warns(UserWarning, match="opacity 0.2 has no effect on an opaque object"):
        glpipe.Object(glpipe.primitives.sphere(8, 5), glass)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        glpipe.Object(glpipe.primitives.sphere(8, 5), glass, blend="alpha")
        glpipe.Object(glpipe.primitives.sphere(8, 5), glass, alpha_cutoff=0.5)
        glpipe.Object(glpipe.primitives.sphere(8, 5), glpipe.Material())
