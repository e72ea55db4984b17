"""Mipmapped texture filtering (docs/mipmaps.md): the scene format, glpipe's mip chain, and the
reference's level of detail and mip filtering against llvmpipe's, pixel for pixel (exact: no
tolerance), on receding planes and on seeded random scenes at every minification; mutations of
the model (a wrong level, a wrong level weight, the brilinear or rho-approximating driver
options) must fail."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import glpipe
from glpipe import Camera, Light, Material, Object, Scene, Texture
from glpipe.errors import SceneError, UsageError
from glpipe.scene import mipmaps, primitives

WHITE = Material(ambient=(1, 1, 1), diffuse=(1, 1, 1), specular=(0, 0, 0), shininess=1)
MIN_FILTERS = ("nearest_mipmap_nearest", "linear_mipmap_nearest", "nearest_mipmap_linear", "linear_mipmap_linear")
WRAPS = ("repeat", "clamp", "mirror")
needs_glslang = pytest.mark.skipif(shutil.which("glslangValidator") is None or shutil.which("spirv-opt") is None,
                                   reason="the CPU model needs glslang-tools and spirv-tools (scripts/setup.sh)")


def noise(w, h, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random((h, w, 4)) * 255).round().astype(np.float32) / 255


def floor_scene(tex, eye=(0.3, 0.6, 0.0), target=(0.5, 0.3, -4.0), shading="gouraud"):
    """A textured floor receding to the horizon: every minification from about 1 (near) to the
    last level (far)."""
    return Scene(objects=[Object(primitives.plane(4), WHITE, shading=shading, scale=(20, 1, 20), textures=[tex],
                                 cull="none")],
                 lights=[Light(direction=(0, -1, 0), ambient=(0.3,) * 3, diffuse=(0.7,) * 3, specular=(0, 0, 0))],
                 camera=Camera(eye=eye, target=target, near=0.1, far=100))


def differing(scene, w=160, h=120):
    gl = glpipe.render(scene, w, h, backend="gl")
    ref = glpipe.render(scene, w, h, backend="reference")
    assert np.array_equal(gl.color[..., 3], ref.color[..., 3])
    return int((gl.color != ref.color).any(axis=-1).sum()), gl, ref


# ------------------------------------------------------------------ model and scene files
def test_min_filter_names_and_shorthand():
    img = noise(8, 8)
    t = Texture("x", image=img, min_filter="trilinear")
    assert (t.min_filter, t.mag_filter, t.mipmapped) == ("linear_mipmap_linear", "linear", True)
    t = Texture("x", image=img, filter="nearest")
    assert (t.min_filter, t.mag_filter, t.mipmapped, t.levels) == ("nearest", "nearest", False, ())
    t = Texture("x", image=img, filter="nearest", min_filter="linear_mipmap_nearest")
    assert (t.min_filter, t.mag_filter) == ("linear_mipmap_nearest", "nearest")
    assert [lv.shape[:2] for lv in t.levels] == [(8, 8), (4, 4), (2, 2), (1, 1)]


@pytest.mark.parametrize("kw, words", [
    (dict(min_filter="linear_mipmap"), "texture.min_filter must be one of"),
    (dict(mag_filter="linear_mipmap_linear"), "texture.mag_filter must be one of"),
    (dict(min_filter="trilinear", max_anisotropy=4), "texture.max_anisotropy must be 1"),
    (dict(mipmaps=[np.zeros((4, 4, 4))]), "samples level 0 only"),
    (dict(min_filter="trilinear", mipmaps=[np.zeros((4, 3, 4))]), "must be 4x4"),
    (dict(min_filter="trilinear", mipmaps=[np.zeros((4, 4, 4))]), "2x2, 1x1 missing"),
    (dict(min_filter="trilinear", mipmaps=[np.zeros((4, 4, 4)), np.zeros((2, 2, 4)), np.zeros((1, 1, 4)),
                                           np.zeros((1, 1, 4))]), "drop the extra levels"),
    (dict(min_filter="trilinear", mipmaps=[np.full((4, 4, 4), np.nan), np.zeros((2, 2, 4)),
                                           np.zeros((1, 1, 4))]), "non-finite"),
])
def test_texture_refusals(kw, words):
    with pytest.raises(SceneError, match=words):
        Texture("x", image=noise(8, 8), **kw)


def test_max_anisotropy_one_as_a_numpy_number_is_accepted():
    """1 read from an array (np.float32(1), np.int64(1)) is 1: it was refused as not 1."""
    for one in (np.float32(1), np.int64(1), 1, 1.0):
        assert Texture("x", image=noise(8, 8), min_filter="trilinear", max_anisotropy=one).mipmapped
    with pytest.raises(SceneError, match="texture.max_anisotropy must be 1"):
        Texture("x", image=noise(8, 8), max_anisotropy=np.float32(2))


def test_procedural_texture_refuses_mipmaps():
    with pytest.raises(SceneError, match="procedural textures"):
        Texture("checker", min_filter="trilinear")


SCENE = """description = "a floor"
[[objects]]
mesh = "plane"
[[objects.textures]]
source = "tex.png"
"""


def _scene_file(tmp_path, extra, levels=()):
    from PIL import Image
    Image.fromarray((noise(8, 8)[..., :3] * 255).astype(np.uint8)).save(tmp_path / "tex.png")
    for name, (w, h) in levels:
        Image.fromarray(np.zeros((h, w, 3), np.uint8)).save(tmp_path / name)
    p = tmp_path / "scene.toml"
    p.write_text(SCENE + extra)
    return p


def test_scene_file_keys(tmp_path):
    p = _scene_file(tmp_path, 'min_filter = "trilinear"\nmag_filter = "nearest"\n'
                    'mipmaps = ["l1.png", "l2.png", "l3.png"]\n',
                    [("l1.png", (4, 4)), ("l2.png", (2, 2)), ("l3.png", (1, 1))])
    tex = glpipe.load_scene(p).objects[0].textures[0]
    assert (tex.min_filter, tex.mag_filter, len(tex.levels)) == ("linear_mipmap_linear", "nearest", 4)
    assert not tex.levels[1][..., :3].any()          # the user's (black) level, not glpipe's box


@pytest.mark.parametrize("extra, levels, words", [
    ('min_filter = "bilinear"\n', [], "objects[0].textures[0].min_filter"),
    ('min_filter = "trilinear"\nmax_anisotropy = 16\n', [], "textures[0].max_anisotropy: must be 1"),
    ('min_filter = "trilinear"\nmipmaps = ["l1.png"]\n', [("l1.png", (3, 4))], "level 1"),
    ('min_filter = "trilinear"\nmipmaps = ["nope.png"]\n', [], "mipmaps[0]"),
    ('min_filter = "trilinear"\nmipmaps = "l1.png"\n', [], "must be a list of image paths"),
])
def test_scene_file_errors_name_file_and_field(tmp_path, extra, levels, words):
    p = _scene_file(tmp_path, extra, levels)
    with pytest.raises(SceneError) as info:
        glpipe.load_scene(p)
    msg = str(info.value)
    assert "scene.toml" in msg and words in msg, msg


# ------------------------------------------------------------------ the chain
def test_box_chain_rule_with_odd_sizes():
    img = noise(5, 3, seed=3)
    chain = mipmaps.box_chain(img)
    assert [lv.shape[:2] for lv in chain] == [(3, 5), (1, 2), (1, 1)]
    a = img
    # level 1 (2 x 1): rows 0, 1 of the 3 (row 2 dropped), columns 0..3 (column 4 dropped)
    for i in range(2):
        want = ((a[0, 2 * i] + a[0, 2 * i + 1]) + (a[1, 2 * i] + a[1, 2 * i + 1])) * np.float32(0.25)
        assert np.array_equal(chain[1][0, i], want.astype(np.float32))
    # level 2 from a 2 x 1 level: the one row counted twice
    b = chain[1]
    want = ((b[0, 0] + b[0, 1]) + (b[0, 0] + b[0, 1])) * np.float32(0.25)
    assert np.array_equal(chain[2][0, 0], want.astype(np.float32))
    assert mipmaps.level_sizes(12, 5) == [(12, 5), (6, 2), (3, 1), (1, 1)]


def test_gl_levels_are_glpipes(gl_context):
    """Every level the driver holds is glpipe's chain (glGenerateMipmap only allocates them)."""
    from glpipe.gl import renderer
    gl_context.make_current()
    try:
        for w, h in ((64, 64), (53, 37)):
            tex = Texture("x", image=noise(w, h), min_filter="trilinear")
            obj = gl_context.ctx.texture((w, h), 4, tex.image.tobytes(), dtype="f4")
            try:
                renderer.upload_levels(obj, tex.levels)
                for k, lv in enumerate(tex.levels):
                    back = np.frombuffer(obj.read(level=k), np.float32).reshape(lv.shape)
                    assert np.array_equal(back, lv), (w, h, k)
            finally:
                obj.release()
    finally:
        gl_context.release_current()


# ------------------------------------------------------------------ GL against the reference
@pytest.mark.parametrize("wrap", WRAPS)
@pytest.mark.parametrize("min_filter", MIN_FILTERS)
def test_floor_exact(min_filter, wrap, gl_context):
    mag = min_filter.split("_")[0]
    for w, h in ((64, 64), (53, 37)):
        tex = Texture("noise", image=noise(w, h), min_filter=min_filter, mag_filter=mag, wrap=wrap,
                      scale=(6.0, 6.0))
        n, _, _ = differing(floor_scene(tex))
        assert n == 0, (min_filter, wrap, w, h, n)


def test_user_chain_exact(gl_context):
    """Levels of their own colour each: a wrong level or weight shows as another grey."""
    sizes = mipmaps.level_sizes(64, 64)
    levels = [np.full((h, w, 4), k / 8, np.float32) for k, (w, h) in enumerate(sizes)]
    for mf in MIN_FILTERS:
        tex = Texture("levels", image=levels[0], mipmaps=levels[1:], min_filter=mf,
                      mag_filter=mf.split("_")[0], scale=(6.0, 6.0))
        n, gl, _ = differing(floor_scene(tex))
        assert n == 0, mf
        assert len(np.unique(gl.color[..., 0])) >= 5, "the floor should show several levels"


def random_scene(seed):
    """A seeded random textured quad: any size (power of two or not), filter, wrap, scale,
    orientation and distance, so the minification runs from magnified to the last level."""
    rng = np.random.default_rng(seed)
    w, h = (int(rng.choice([1, 2, 3, 8, 16, 37, 64, 100])) for _ in range(2))
    mf = str(rng.choice(MIN_FILTERS))
    tex = Texture("noise", image=noise(w, h, seed), min_filter=mf, mag_filter=mf.split("_")[0],
                  wrap=str(rng.choice(WRAPS)), scale=tuple(rng.uniform(0.5, 30.0, 2)),
                  interpolation=str(rng.choice(["perspective", "affine"])))
    obj = Object(primitives.plane(int(rng.integers(1, 4))), WHITE, shading=str(rng.choice(["gouraud", "phong"])),
                 interpolation=str(rng.choice(["perspective", "perspective", "linear"])),
                 scale=(float(rng.uniform(1, 30)), 1, float(rng.uniform(1, 30))), rotate=tuple(rng.uniform(-80, 80, 3)),
                 translate=(0, 0, float(-rng.uniform(0, 20))), textures=[tex], cull="none")
    return Scene(objects=[obj], lights=[Light(position=(2, 3, 3), ambient=(0.3,) * 3)],
                 camera=Camera(eye=(0, 1.0, 3.0), target=(0, 0, -5), near=0.1, far=200))


@pytest.mark.parametrize("seed", range(16))
def test_random_scenes_exact(seed, gl_context):
    n, gl, _ = differing(random_scene(seed), 96, 72)
    assert n == 0, seed


@pytest.mark.parametrize("seed", range(3))
def test_random_scenes_exact_multisampled(seed, gl_context):
    """With 4 samples: the same per-quad level of detail, exact."""
    scene = random_scene(100 + seed)
    gl = glpipe.render(scene, 64, 48, backend="gl", samples=4)
    ref = glpipe.render(scene, 64, 48, backend="reference", samples=4)
    assert np.array_equal(gl.color, ref.color)


# ------------------------------------------------------------------ mutations must fail
def _mutated(monkeypatch, change):
    from glpipe.reference import texture
    real = texture.level_of_detail

    def wrong(tex, quad):
        return change(*real(tex, quad))
    monkeypatch.setattr(texture, "level_of_detail", wrong)


@pytest.mark.parametrize("mutation", ["level+1", "weight/2", "weight=0"])
def test_mutations_fail(mutation, monkeypatch, gl_context):
    changes = {"level+1": lambda i, f, p: (i + 1, f, p),
               "weight/2": lambda i, f, p: (i, None if f is None else (f * np.float32(0.5)).astype(np.float32), p),
               "weight=0": lambda i, f, p: (i, None if f is None else np.zeros_like(f), p)}
    _mutated(monkeypatch, changes[mutation])
    mf = "nearest_mipmap_nearest" if mutation == "level+1" else "linear_mipmap_linear"
    tex = Texture("noise", image=noise(64, 64), min_filter=mf, mag_filter=mf.split("_")[0], scale=(6.0, 6.0))
    n, _, _ = differing(floor_scene(tex))
    assert n > 100, (mutation, n)


def test_brilinear_or_rho_approximation_would_fail(monkeypatch, gl_context):
    """The driver's defaults are not brilinear and not rho_approx: a model of those options
    (lp_build_brilinear_rho on max(|d|) * size) disagrees with the driver."""
    from glpipe.reference import texture
    F32 = np.float32

    def brilinear(tex, quad):
        tl, tr, bl = quad
        h, w = tex.image.shape[:2]
        d = np.maximum(np.abs(tr - tl), np.abs(bl - tl)) * np.array([w, h], F32)
        rho = np.maximum(d[:, 0], d[:, 1]).astype(F32)
        r = (rho * F32(3.5 / (np.sqrt(2) * 2))).astype(F32)
        return texture.extract_exponent(r), (texture.extract_mantissa(r) * F32(2) - F32(3)).astype(F32), rho > 1
    monkeypatch.setattr(texture, "level_of_detail", brilinear)
    tex = Texture("noise", image=noise(64, 64), min_filter="trilinear", scale=(6.0, 6.0))
    n, _, _ = differing(floor_scene(tex))
    assert n > 100, n


# ------------------------------------------------------------------ refusals
@pytest.mark.parametrize("case", ["floor", "random0", "random1", "random2", "random3", "msaa"])
def test_conformance_mode_holds_on_mipmaps(case, gl_context):
    """The driver's frame lies in conformance mode's set: the hull of the levels GL 4.6 §8.14
    allows per lookup (reference.texture.allowed_levels)."""
    if case == "floor" or case == "msaa":
        scene = floor_scene(Texture("noise", image=noise(64, 64), min_filter="trilinear", scale=(6.0, 6.0)))
    else:
        scene = random_scene(int(case[-1]))
    frame = glpipe.render(scene, 48, 36, samples=4 if case == "msaa" else 1)
    result = glpipe.compare(frame, scene, mode="conformance")
    assert result.violations == 0, result.summary()


def test_conformance_mode_catches_a_wrong_level(gl_context):
    """GL given a chain whose levels 2.. are inverted, checked against the scene with glpipe's:
    the far floor must fall outside the allowed set."""
    tex = Texture("noise", image=noise(64, 64), min_filter="trilinear", scale=(6.0, 6.0))
    wrong = Texture("noise", image=tex.image, min_filter="trilinear", scale=(6.0, 6.0),
                    mipmaps=[lv if k < 1 else 1 - lv for k, lv in enumerate(tex.levels[1:])])
    frame = glpipe.render(floor_scene(wrong), 64, 48)
    result = glpipe.compare(frame, floor_scene(tex), mode="conformance")
    assert result.violations > 100, result.summary()


def test_conformance_mode_refusals():
    from glpipe.reference import conformance
    tex = Texture("noise", image=noise(16, 16), min_filter="trilinear")
    with pytest.raises(UsageError, match="not with colour=\"glsl\""):
        conformance.allowed(floor_scene(tex), 32, 24, colour="glsl")
    mixed = Texture("noise", image=noise(16, 16), min_filter="trilinear", mag_filter="nearest")
    with pytest.raises(UsageError, match="same image filter"):
        conformance.allowed(floor_scene(mixed), 32, 24)


MIXED = [("linear_mipmap_linear", "nearest"), ("nearest_mipmap_nearest", "linear"), ("nearest_mipmap_linear", "linear"),
         ("linear_mipmap_nearest", "nearest"), ("nearest", "linear"), ("linear", "nearest")]


@pytest.mark.parametrize("wrap", WRAPS)
@pytest.mark.parametrize("min_filter, mag_filter", MIXED)
def test_min_and_mag_image_filters_differ_exact(min_filter, mag_filter, wrap, gl_context):
    """Minified quads with the min filter, magnified ones with the mag filter, the floor running
    through the switch (on 256-bit llvmpipe with the other quad of the SIMD vector taken into
    account: reference.texture.sample_min_mag)."""
    for w, h in ((64, 64), (53, 37)):
        tex = Texture("noise", image=noise(w, h), min_filter=min_filter, mag_filter=mag_filter, wrap=wrap,
                      scale=(6.0, 6.0))
        n, _, _ = differing(floor_scene(tex, eye=(0.3, 0.3, 0.0)))
        assert n == 0, (min_filter, mag_filter, wrap, w, h, n)


@needs_glslang
def test_cpu_model_refuses_mixed_filters_on_256_bits():
    from glpipe.errors import GlpipeError
    from glpipe.gl.shaders import packaged_shader_dir
    from glpipe.reference import driver
    if driver.current().vector_bits <= 128:
        pytest.skip("128-bit llvmpipe: one quad per vector, modelled")
    tex = Texture("noise", image=noise(16, 16), min_filter="linear_mipmap_linear", mag_filter="nearest")
    with pytest.raises(GlpipeError, match="neighbouring quad"):
        glpipe.render(floor_scene(tex), 32, 24, backend="reference", shaders=packaged_shader_dir())


def test_random_scenes_cover_every_minification(monkeypatch, gl_context):
    """The seeded scenes above reach magnification and deep minification (the levels of detail
    the reference computed for them, recorded)."""
    from glpipe.reference import texture
    real = texture.level_of_detail
    seen = []

    def record(tex, quad):
        out = real(tex, quad)
        seen.append((out[0].min(), out[0].max()))
        return out
    monkeypatch.setattr(texture, "level_of_detail", record)
    for seed in range(16):
        glpipe.render(random_scene(seed), 96, 72, backend="reference")
    lo, hi = min(s[0] for s in seen), max(s[1] for s in seen)
    assert lo < 0 and hi >= 6, (lo, hi)


# ------------------------------------------------------------------ the CPU model of the shaders


@needs_glslang
@pytest.mark.parametrize("min_filter, shading", [("linear_mipmap_linear", "phong"), ("nearest_mipmap_nearest", "gouraud"),
                                                 ("linear_mipmap_nearest", "gouraud")])
def test_cpu_model_implicit_lod_exact(min_filter, shading, gl_context):
    """The stock shaders through the CPU model (texture() with its implicit level of detail,
    the fragment stage then run in whole quads) give GL's pixels."""
    from glpipe.gl.shaders import packaged_shader_dir
    tex = Texture("noise", image=noise(53, 37), min_filter=min_filter, mag_filter=min_filter.split("_")[0],
                  wrap="mirror", scale=(6.0, 6.0))
    scene = floor_scene(tex, shading=shading)
    gl = glpipe.render(scene, 96, 72, backend="gl")
    model = glpipe.render(scene, 96, 72, backend="reference", shaders=packaged_shader_dir())
    assert np.array_equal(gl.color, model.color)


# GLSL lookups with their level of detail as given, edited into texturing.glsl: constant and varying
# per pixel (llvmpipe's level of detail is then per pixel, not per quad), a tie of round-half-even
# (2.5: level 2 for the nearest mip filter), bias, gradients from dFdx/dFdy and made up per pixel
LOD_EDITS = {"lod2.5": "textureLod(image, u, 2.5)", "lod_var": "textureLod(image, u, u.x * 0.37 - 0.4)",
             "bias_var": "texture(image, u, u.y * 0.3 - 1.0)",
             "grad": "textureGrad(image, u, dFdx(u) * 2.0, dFdy(u) * 0.5)",
             "grad_var": "textureGrad(image, u, vec2(u.x * 0.01, 0.003), vec2(0.0, u.y * 0.02))"}


@needs_glslang
@pytest.mark.parametrize("edit", sorted(LOD_EDITS))
def test_cpu_model_explicit_lod_bias_grad_exact(edit, tmp_path, gl_context):
    from glpipe.gl.shaders import packaged_shader_dir
    d = tmp_path / "shaders"
    shutil.copytree(packaged_shader_dir(), d)
    p = d / "texturing.glsl"
    text = p.read_text()
    assert text.count("return texture(image, u);") == 1, "the stock texturing.glsl changed: update the edit"
    p.write_text(text.replace("return texture(image, u);", f"return {LOD_EDITS[edit]};"))
    for mf in ("nearest_mipmap_nearest", "linear_mipmap_linear"):
        tex = Texture("noise", image=noise(53, 37), min_filter=mf, mag_filter=mf.split("_")[0], scale=(6.0, 6.0))
        scene = floor_scene(tex)
        gl = glpipe.render(scene, 96, 72, backend="gl", shaders=d)
        model = glpipe.render(scene, 96, 72, backend="reference", shaders=d)
        assert np.array_equal(gl.color, model.color), (edit, mf)


@pytest.mark.parametrize("use", ["bump", "color", "specular", "ambient"])
def test_every_texture_use_exact(use, gl_context):
    """A mipmapped texture in each use (the bump map's four lookups each with its own level of
    detail, from its quad's coordinates moved by the same step)."""
    tex = Texture("noise", image=noise(37, 53, seed=5), use=use, min_filter="trilinear", scale=(4.0, 4.0),
                  bump_height=0.05)
    import dataclasses
    base = floor_scene(tex, shading="phong")
    shiny = Material(ambient=(0.6, 0.6, 0.6), diffuse=(0.8, 0.8, 0.8), specular=(0.9, 0.9, 0.9), shininess=8)
    scene = Scene(objects=[dataclasses.replace(base.objects[0], material=shiny)], camera=base.camera,
                  lights=[Light(position=(1, 2, -2), ambient=(0.2,) * 3, specular=(1, 1, 1))])
    n, gl, _ = differing(scene)
    assert n == 0, use
    plain = glpipe.render(Scene(objects=[dataclasses.replace(scene.objects[0], textures=())], camera=scene.camera,
                                lights=scene.lights), 160, 120, backend="reference")
    assert (plain.color != gl.color).any(axis=-1).mean() > 0.1, "the texture should show"


def test_replacing_the_filter_shorthand_filters_again():
    """dataclasses.replace(texture, filter="nearest") changes both filters it stands for (it kept
    the linear ones derived at construction: a glTF test's nearest texture rendered bilinear),
    and leaves a filter given on its own as given."""
    import dataclasses
    from glpipe.scene.model import Texture
    t = Texture("checker")
    n = dataclasses.replace(t, filter="nearest")
    assert (n.min_filter, n.mag_filter) == ("nearest", "nearest")
    assert dataclasses.replace(n, filter="linear").min_filter == "linear"
    own = dataclasses.replace(Texture("t", image=np.zeros((4, 4, 4), np.float32), min_filter="trilinear"),
                              filter="nearest")
    assert (own.min_filter, own.mag_filter) == ("linear_mipmap_linear", "nearest")
