"""Textures on both backends, pixel by pixel: every filter, wrap mode, interpolation and
use; image formats; minification and magnification.

Policy for textured scenes (glpipe.testing.comparison.policy_for): coverage identical, nearest
within 1/255, linear within 2/255. Image texels are float32 on both sides and filtered in
float32 arithmetic by the driver, so the measured differences are those of untextured
scenes (at most 1/255).
"""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import glpipe
from conftest import ROOT, render_pair
from glpipe import Camera, Light, Material, Object, Scene, Texture
from glpipe.scene import primitives
from glpipe.testing.comparison import policy_for
from glpipe.formats.textures import load_image

WHITE = Material(ambient=(1, 1, 1), diffuse=(1, 1, 1), specular=(0.6, 0.6, 0.6), shininess=20)
LIGHTS = [Light(position=(2, 3, 3), ambient=(0.2, 0.2, 0.2))]


@pytest.fixture(scope="module")
def noise_image():
    """A non-square, non-power-of-two RGB texture, 53 x 37."""
    rng = np.random.default_rng(0)
    return (rng.random((37, 53, 4)) * 255).round().astype(np.float32) / 255


def plane_scene(textures, shading="phong", w=1.0, eye=(0, 1.5, 3.0), cull="none"):
    return Scene(objects=[Object(primitives.plane(2), WHITE, shading=shading, scale=(2 * w, 1, 2),
                                 textures=textures, cull=cull)],
                 lights=LIGHTS, camera=Camera(eye=eye))


def assert_match(scene, w=128, h=96):
    gl, ref = render_pair(scene, w, h)
    policy = policy_for(scene)
    result = glpipe.compare(gl, ref, **policy)
    assert result.coverage_mismatch == 0, result.summary()
    assert result, result.summary()
    return gl, ref, result


@pytest.mark.parametrize("interpolation", ["perspective", "affine"])
@pytest.mark.parametrize("wrap", ["repeat", "clamp", "mirror"])
@pytest.mark.parametrize("filt", ["nearest", "linear"])
def test_image_filter_wrap_interpolation(filt, wrap, interpolation, noise_image, gl_context):
    tex = Texture("noise", image=noise_image, use="diffuse", filter=filt, wrap=wrap,
                  interpolation=interpolation, scale=(2.5, 1.5))
    # the plane reaches past the near plane and the sides: clipped texture coordinates too
    _, _, result = assert_match(plane_scene([tex], eye=(0, 0.6, 1.5)))
    assert result.max_color_diff <= 1


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
@pytest.mark.parametrize("use", ["color", "ambient", "diffuse", "specular", "bump"])
@pytest.mark.parametrize("source", ["checker", "radial", "bricks", "wood", "image"])
def test_every_use_source_and_shading(use, source, shading, noise_image, gl_context):
    if source == "image":
        tex = Texture("noise", image=noise_image, use=use, scale=(2, 2))
    else:
        tex = Texture(source, use=use, scale=(3, 3), bump_height=0.01)
    assert_match(plane_scene([tex], shading=shading))


def test_textures_change_the_image_as_their_use_says(gl_context):
    def plane_scene(textures, shading="phong"):
        # the light mirrored in the plane about its centre: the highlight is in view
        return Scene(objects=[Object(primitives.plane(2), WHITE, shading=shading, scale=2,
                                     textures=textures)],
                     lights=[Light(position=(0, 1.5, -3), ambient=(0.2, 0.2, 0.2))],
                     camera=Camera(eye=(0, 1.5, 3)))
    base = plane_scene([])
    plain = glpipe.render(base, 96, 96, backend="reference").color.astype(int)
    for use in ("color", "ambient", "diffuse", "specular", "bump"):
        scene = plane_scene([Texture("checker", use=use, scale=(4, 4), bump_height=0.05)])
        img = glpipe.render(scene, 96, 96, backend="reference").color.astype(int)
        assert np.abs(img - plain).max() > 10, use
    # bump under Gouraud shading has no effect (no per-fragment normal): the same image as
    # a texture that changes nothing (an all-white diffuse checker) on the textured path
    white = {"color_a": [1, 1, 1], "color_b": [1, 1, 1]}
    for backend in ("gl", "reference"):
        bumped = plane_scene([Texture("bricks", use="bump", scale=(4, 4))], shading="gouraud")
        neutral = plane_scene([Texture("checker", use="diffuse", params=white)], shading="gouraud")
        assert np.array_equal(glpipe.render(bumped, 64, 64, backend=backend).color,
                              glpipe.render(neutral, 64, 64, backend=backend).color)


def test_several_textures_on_one_object(noise_image, gl_context):
    texs = [Texture("bricks", use="diffuse", scale=(4, 8)), Texture("bricks", use="bump", scale=(4, 8), bump_height=0.004),
            Texture("noise", image=noise_image, use="specular", filter="nearest"),
            Texture("radial", use="color", params={"color_a": [0.3, 0.0, 0.0]})]
    assert_match(plane_scene(texs))


def test_affine_differs_from_perspective(gl_context):
    def scene(interp):
        return plane_scene([Texture("checker", use="diffuse", scale=(6, 6), interpolation=interp)],
                           eye=(0, 0.5, 2.2))
    _, persp, _ = assert_match(scene("perspective"))
    _, affine, _ = assert_match(scene("affine"))
    assert (np.abs(persp.color.astype(int) - affine.color.astype(int)).max(axis=2) > 100).mean() > 0.05


@pytest.mark.parametrize("size,quad", [((256, 256), 0.3), ((4, 4), 3.0)], ids=["minified", "magnified"])
@pytest.mark.parametrize("filt", ["nearest", "linear"])
def test_minification_and_magnification(size, quad, filt, gl_context):
    rng = np.random.default_rng(5)
    img = rng.random((size[1], size[0], 4)).astype(np.float32)
    tex = Texture("rand", image=img, filter=filt)
    assert_match(plane_scene([tex], w=quad, eye=(0, 2.5, 1.0)))


def test_image_formats_and_origin(tmp_path):
    """tex = col / max; row 0 of the texels is the image's bottom row (t = 0)."""
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)          # top-left pixel of the file
    rgb[2, 0] = (0, 51, 255)         # bottom-left
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    t = load_image(tmp_path / "rgb.png")
    assert t.shape == (3, 4, 4)
    assert t[0, 0].tolist() == pytest.approx([0, 0.2, 1, 1])      # s = 0, t = 0: bottom-left
    assert t[2, 0].tolist() == pytest.approx([1, 0, 0, 1])
    grey16 = np.array([[0, 65535], [32768, 1]], np.uint16)
    Image.fromarray(grey16).save(tmp_path / "g16.png")
    im = Image.open(tmp_path / "g16.png")
    assert im.mode.startswith("I")
    t = load_image(tmp_path / "g16.png")
    assert t[1, 1, 0] == np.float32(65535) / np.float32(65535)
    assert t[0, 0, 0] == np.float32(32768) / np.float32(65535)
    assert t[0, 1, :3].tolist() == [np.float32(1 / 65535)] * 3
    Image.fromarray(np.array([[10, 200]], np.uint8)).save(tmp_path / "g8.png")
    t = load_image(tmp_path / "g8.png")
    assert t[0, 1].tolist() == pytest.approx([200 / 255] * 3 + [1.0])
    rgba = np.zeros((1, 1, 4), np.uint8)
    rgba[0, 0] = (1, 2, 3, 128)
    Image.fromarray(rgba).save(tmp_path / "a.png")
    assert load_image(tmp_path / "a.png")[0, 0, 3] == pytest.approx(128 / 255)
    Image.fromarray(rgb).save(tmp_path / "rgb.jpg", quality=95)
    assert load_image(tmp_path / "rgb.jpg").shape == (3, 4, 4)


@pytest.mark.parametrize("name", ["bumps16.png", "grey_rings.png", "barn_wall.png"])
def test_shipped_texture_images_render_the_same(name, gl_context):
    tex = Texture(name, image=load_image(ROOT / "examples" / "textures" / name), use="bump" if "bump" in name else "diffuse",
                  bump_height=0.02, scale=(2, 2))
    assert_match(plane_scene([tex]))


def test_texture_errors(tmp_path):
    with pytest.raises(glpipe.SceneError, match="marble"):
        Texture("marble")
    with pytest.raises(glpipe.SceneError, match="texture.wrap"):
        Texture("checker", wrap="tile")
    with pytest.raises(glpipe.SceneError, match="no texture coordinates"):
        m = primitives.sphere(8, 4)
        Object(glpipe.Mesh(m.positions, m.normals, m.face_positions, m.face_normals), textures=[Texture("checker")])
    with pytest.raises(glpipe.SceneError, match="appear twice"):
        Object(primitives.plane(), textures=[Texture("checker"), Texture("wood")])
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(glpipe.SceneError, match="cannot be read"):
        load_image(tmp_path / "bad.png")
    with pytest.raises(glpipe.SceneError, match=f"{tmp_path / 'missing.png'}: no such texture image"):
        load_image(tmp_path / "missing.png")


def test_integer_image_arrays_are_texels_as_the_file_gives_them(tmp_path):
    """image= of a decoded 8- or 16-bit image (what Pillow's np.asarray gives) is value / 255 or
    / 65535, bit for bit what load_image reads from the same file: before, the integers went in
    as they were, 0..255, and a dark red texture drew saturated red on both backends."""
    rgba = np.random.default_rng(3).integers(0, 256, (5, 7, 4), dtype=np.uint8)
    Image.fromarray(rgba).save(tmp_path / "t.png")
    from_file = load_image(tmp_path / "t.png")
    given = Texture("t", image=rgba[::-1])           # image= rows are bottom first, as GL's t
    assert given.image.dtype == np.float32 and np.array_equal(given.image, from_file)
    g16 = np.array([[[0, 65535, 32768, 1]]], np.uint16)
    assert Texture("g", image=g16).image[0, 0].tolist() == [np.float32(v) / np.float32(65535)
                                                           for v in (0, 65535, 32768, 1)]
    with pytest.raises(glpipe.SceneError, match=r"integer texels must be uint8 .* got int64"):
        Texture("i", image=np.zeros((2, 2, 4), np.int64))


def test_texels_outside_0_1_are_refused():
    """Floats 0..255 (an 8-bit image not divided) would draw saturated: refused, saying how."""
    img = np.full((2, 2, 4), 200.0, np.float32)
    with pytest.raises(glpipe.SceneError, match=r"texture 'x': image: texels must be in \[0, 1\], "
                                                r"got 200\.\.200; divide .* by 255"):
        Texture("x", image=img)
    with pytest.raises(glpipe.SceneError, match=r"texels must be in \[0, 1\], got -0\.5\.\.1; texels are fractions"):
        Texture("x", image=np.array([[[-0.5, 0, 0.5, 1]]]))
    levels = [np.full((h, w, 4), 0.5, np.float32) for w, h in ((2, 2), (1, 1))]
    levels[0][0, 0, 0] = 255
    with pytest.raises(glpipe.SceneError, match=r"texture.mipmaps: level 1 of 'x': texels must be in \[0, 1\]"):
        Texture("x", image=np.full((4, 4, 4), 0.5), min_filter="trilinear", mipmaps=levels)
    # the edges are texels: 0 and 1 are fine, and so are 8-bit levels of a chain
    Texture("x", image=np.array([[[0.0, 1.0, 0.0, 1.0]]]))
    Texture("x", image=np.full((4, 4, 4), 128, np.uint8), min_filter="trilinear",
            mipmaps=[np.full((2, 2, 4), 128, np.uint8), np.full((1, 1, 4), 128, np.uint8)])
