"""Blending, alpha cut-outs and draw order: the scene model and files, the driver's 8-bit blend
against reference/blend.py (every 8-bit pair, random floats), and whole renders GL against the
reference on random stacks of 1-8 blended layers, exact; mutations that must be seen."""
from __future__ import annotations

import dataclasses

import moderngl
import numpy as np
import pytest

import glpipe
from glpipe.errors import SceneError, UsageError
from glpipe.scene import blending, primitives
from glpipe.scene.model import Light, Material, Object, Scene, Camera
from glpipe.scene.prepare import prepare
from glpipe.reference import blend as ref_blend
from glpipe.reference.output import quantize_color

N = 256
_VS = "#version 330\nin vec2 p; void main() { gl_Position = vec4(p, 0.0, 1.0); }"
_FS = ("#version 330\nuniform sampler2D t; out vec4 c;\n"
       "void main() { c = texelFetch(t, ivec2(gl_FragCoord.xy), 0); }")
_GL = {"zero": moderngl.ZERO, "one": moderngl.ONE, "src_alpha": moderngl.SRC_ALPHA,
       "one_minus_src_alpha": moderngl.ONE_MINUS_SRC_ALPHA, "dst_color": moderngl.DST_COLOR}


def _driver_blend(gl_context, mode, src, dst):
    """The driver's blend of float images src over dst (N x N x 4): dst drawn unblended, src
    blended with glpipe's factors for ``mode``; the RGBA8 result."""
    gl = gl_context
    with gl.bound():
        ctx = gl.ctx
        prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
        vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], np.float32).tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "2f", "p")])
        rb = ctx.renderbuffer((N, N), components=4)
        fbo = ctx.framebuffer(color_attachments=[rb])
        fbo.use()
        ctx.viewport = (0, 0, N, N)
        made = [prog, vbo, vao, rb, fbo]
        try:
            for img, blended in ((dst, False), (src, True)):
                tex = ctx.texture((N, N), 4, np.ascontiguousarray(img, np.float32).tobytes(), dtype="f4")
                made.append(tex)
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
                tex.use(0)
                ctx.enable_only(moderngl.BLEND if blended else moderngl.NOTHING)
                if blended:
                    ctx.blend_equation = moderngl.FUNC_ADD
                    ctx.blend_func = tuple(_GL[f] for f in blending.BLEND_FACTORS[mode])
                vao.render(moderngl.TRIANGLES)
            return np.frombuffer(fbo.read(components=4), np.uint8).reshape(N, N, 4).copy()
        finally:
            ctx.enable_only(moderngl.NOTHING)
            ctx.detect_framebuffer(0).use()
            for o in reversed(made):
                o.release()


def test_mul_norm_is_the_rounded_quotient_but_for_24_pairs():
    """Blinn's t + (t >> 8) + 128 >> 8 is round(a b / 255) for all but 24 of the 65536 pairs,
    where it is 1 lower (229 * 152 = 34808: 136.502 -> 136): the driver's products are these
    (test_every_8bit_pair_as_the_driver_blends), not the correctly rounded ones."""
    a, b = np.meshgrid(np.arange(256), np.arange(256))
    got = ref_blend.mul_norm(a, b)
    rounded = (2 * a * b + 255) // 510
    assert int((got != rounded).sum()) == 24
    assert (rounded - got).min() == 0 and (rounded - got).max() == 1
    assert got[152, 229] == 136
    x = np.arange(256)
    assert (ref_blend.mul_norm(x, 255) == x).all() and (ref_blend.mul_norm(x, 0) == 0).all()


@pytest.mark.parametrize("mode", list(blending.BLEND_FACTORS))
def test_every_8bit_pair_as_the_driver_blends(gl_context, mode):
    """Source x destination over all 65536 8-bit pairs (x: the source, also its alpha; y: the
    destination), exact values in, so only the blend arithmetic is compared."""
    v = np.arange(256) / 255.0
    s, d = np.meshgrid(v, v)
    src = np.stack([s, 1 - s, np.full_like(s, 0.5), s], -1)
    dst = np.stack([d, d, 1 - d, d], -1)
    got = _driver_blend(gl_context, mode, src, dst)
    want = ref_blend.blend_rgba8(mode, quantize_color(src.reshape(-1, 4)), quantize_color(dst.reshape(-1, 4)))
    assert (got.reshape(-1, 4) == want).all()


@pytest.mark.parametrize("mode", list(blending.BLEND_FACTORS))
def test_float_colours_as_the_driver_converts_and_blends(gl_context, mode):
    """Random float colours next to the rounding boundaries (k +- 0.5)/255 and outside [0, 1]."""
    rng = np.random.default_rng(7)

    def values():
        k = rng.integers(0, 256, (N, N, 4))
        v = (k + rng.choice([0.5, 0.4999999, 0.5000001, 0.0, 0.3, -0.5], k.shape)) / 255.0
        return np.where(rng.random(k.shape) < 0.05, rng.uniform(-1, 3, k.shape), v).astype(np.float32)
    src, dst = values(), values()
    got = _driver_blend(gl_context, mode, src, dst).reshape(-1, 4)
    want = ref_blend.blend_rgba8(mode, quantize_color(src.reshape(-1, 4)), quantize_color(dst.reshape(-1, 4)))
    assert (got == want).all()
    plus2 = want.astype(int)
    plus2[::97, 0] = np.minimum(plus2[::97, 0] + 2, 255)
    plus2[::97, 0] = np.where(plus2[::97, 0] == want[::97, 0], plus2[::97, 0] - 2, plus2[::97, 0])
    assert (got != plus2).any()         # a +2/255 error is seen


# ---------------------------------------------------------------- scene model and files
def test_defaults_and_validation():
    mesh = primitives.make("cube")
    assert Object(mesh).blend == "opaque" and Object(mesh).depth_write is True
    assert Object(mesh, blend="alpha").depth_write is False
    assert Object(mesh, blend="alpha", depth_write=True).depth_write is True
    assert Material().opacity == 1.0 and Scene().transparency == "ordered"
    for kw, word in ((dict(blend="glass"), "object.blend"), (dict(alpha_cutoff=1.5), "object.alpha_cutoff"),
                     (dict(depth_write="yes"), "object.depth_write")):
        with pytest.raises(SceneError, match=word):
            Object(mesh, **kw)
    with pytest.raises(SceneError, match="material.opacity"):
        Material(opacity=1.2)
    with pytest.raises(SceneError, match="scene.transparency"):
        Scene(transparency="weighted")


@pytest.mark.parametrize("text, where", [
    ('transparency = "sortd"', "bad.toml: transparency: must be one of"),
    ('[[objects]]\nmesh = "cube"\nblend = "alpa"', "bad.toml: objects[0].blend: must be one of"),
    ('[[objects]]\nmesh = "cube"\nalpha_cutoff = 2', "bad.toml: objects[0].alpha_cutoff: must be in [0, 1]"),
    ('[[objects]]\nmesh = "cube"\nmaterial = { opacity = -1 }', "bad.toml: objects[0].material.opacity: must be"),
    ('[[objects]]\nmesh = "cube"\ndepth_write = 1', "bad.toml: objects[0].depth_write: must be true or false"),
])
def test_scene_file_errors_name_file_and_key(tmp_path, text, where):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(SceneError) as e:
        glpipe.load_scene(p)
    assert where in str(e.value)


def test_scene_file_keys(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('transparency = "sorted"\n[[objects]]\nmesh = "sphere"\nblend = "premultiplied"\n'
                 'alpha_cutoff = 0.25\nmaterial = { opacity = 0.5 }\n')
    s = glpipe.load_scene(p)
    o = s.objects[0]
    assert (s.transparency, o.blend, o.alpha_cutoff, o.depth_write, o.material.opacity) == \
        ("sorted", "premultiplied", 0.25, False, 0.5)


def test_sorted_order_back_to_front_stable():
    m = primitives.make("cube")
    objs = [Object(m, translate=(0, 0, 1), blend="alpha"), Object(m), Object(m, translate=(0, 0, -2), blend="alpha"),
            Object(m, translate=(1, 0, -2), blend="additive"), Object(m, translate=(0, 0, 0.5))]
    scene = Scene(objects=objs, camera=Camera(eye=(0, 0, 6)), transparency="sorted")
    prep = prepare(scene)
    # opaque 1, 4 as listed; then z_eye: objects 2 and 3 (-8, a tie kept in order), then 0 (-5)
    assert blending.draw_order(scene, prep) == [1, 4, 2, 3, 0]
    assert blending.draw_order(dataclasses.replace(scene, transparency="ordered"), prep) == [0, 1, 2, 3, 4]


def test_refusals():
    m = primitives.make("sphere")
    scene = Scene(objects=[Object(m, blend="alpha")], width=16, height=16)
    for backend in ("gl", "reference"):
        with pytest.raises(UsageError, match="passes"):
            glpipe.render(scene, backend=backend, passes=("object_id",))
    from glpipe.reference.conformance import allowed
    allowed(scene, samples=4)           # blended multisampled frames are modelled (below)
    with pytest.raises(UsageError, match="conformance mode does not model blending with multisampled cut-out"):
        allowed(Scene(objects=[Object(m, alpha_cutoff=0.5)], width=16, height=16), samples=4)
    with pytest.raises(UsageError, match="blended objects that write depth"):
        allowed(Scene(objects=[Object(m, blend="alpha", depth_write=True)], width=16, height=16))
    late = Scene(objects=[Object(m, blend="alpha"), Object(m, translate=(0, 0, -2))], width=16, height=16)
    with pytest.raises(UsageError, match="opaque objects drawn after blended ones"):
        allowed(late)
    allowed(dataclasses.replace(late, transparency="sorted"))       # sorted: the opaque one first


# ---------------------------------------------------------------- whole renders
MODES = ("alpha", "premultiplied", "additive", "multiply")


def random_stack(seed: int, size: int = 48) -> Scene:
    """1-8 blended quads and spheres stacked in front of an opaque backdrop, each with a random
    mode, opacity, colour, cull, depth write, cut-off, in random order; sometimes sorted."""
    rng = np.random.default_rng(seed)
    plane, sphere = primitives.make("plane"), primitives.make("sphere", slices=16, stacks=8)
    # three overlapping quads in one mesh, at heights in random order: layers of one draw,
    # blended in primitive order whatever their depth
    quad = np.array([[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], float)
    shift = [np.array([0.3 * k, h, 0.2 * k]) for k, h in enumerate(rng.permutation([-0.2, 0.0, 0.2]))]
    stack = glpipe.Mesh.from_arrays(np.concatenate([quad + d for d in shift]),
                                    np.array([[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]),
                                    texcoords=np.tile([[0, 0], [1, 0], [1, 1], [0, 1]], (3, 1)), name="stack")
    objs = [Object(primitives.make("cube"), rotate=tuple(rng.uniform(0, 90, 3)), translate=(0, 0, -1.5),
                   material=Material(diffuse=tuple(rng.uniform(0, 1, 3))))]
    from conftest import ROOT
    from glpipe.formats.textures import load_image
    leaf = load_image(ROOT / "examples" / "textures" / "leaf.png")
    for _ in range(int(rng.integers(1, 9))):
        mesh = [plane, sphere, stack][int(rng.integers(0, 3))]
        # a third of the layers take their alpha from the RGBA leaf too (diffuse or color use)
        textures = () if rng.random() < 0.67 else (
            glpipe.Texture("leaf.png", image=leaf, use=str(rng.choice(["diffuse", "color"])),
                           filter=str(rng.choice(["nearest", "linear"])), scale=(2.0, 2.0)),)
        objs.append(Object(
            mesh, textures=textures, rotate=(90 + rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(0, 90)),
            translate=tuple(rng.uniform(-0.4, 0.4, 2)) + (float(rng.uniform(-1, 1.5)),),
            scale=float(rng.uniform(0.4, 0.9)), blend=str(rng.choice(MODES)),
            shading=str(rng.choice(["flat", "gouraud", "phong"])),
            cull=str(rng.choice(["none", "back"])) if mesh is sphere else "none",
            depth_write=bool(rng.random() < 0.3), alpha_cutoff=float(rng.choice([0.0, 0.0, 0.3])),
            material=Material(diffuse=tuple(rng.uniform(0, 1, 3)), ambient=tuple(rng.uniform(0, 0.5, 3)),
                              emission=tuple(rng.uniform(0, 0.3, 3)), specular=(0.5, 0.5, 0.5),
                              opacity=float(rng.uniform(0.1, 1.0)))))
    return Scene(objects=objs, lights=(Light(direction=(-0.3, -0.5, -1), specular=(1, 1, 1)),),
                 camera=Camera(eye=(0, 0, 3)), width=size, height=size,
                 transparency=str(rng.choice(["ordered", "sorted"])), background=tuple(rng.uniform(0, 1, 3)))


@pytest.mark.parametrize("seed", range(12))
def test_random_stacks_exact(seed):
    scene = random_stack(seed)
    gl = glpipe.render(scene, backend="gl")
    ref = glpipe.render(scene, backend="reference")
    assert (gl.color == ref.color).all(), f"{int((gl.color != ref.color).any(-1).sum())} pixels differ"
    assert (gl.depth == ref.depth).all()
    assert len(np.unique(gl.color.reshape(-1, 4), axis=0)) > 3, "the scene draws almost nothing"


@pytest.mark.parametrize("seed", range(4))
def test_random_stacks_multisampled_exact(seed):
    """At 4 samples the driver blends each covered sample (the colour shaded once per pixel):
    every sample's colour and depth, and the resolved frame, exactly the reference's."""
    from glpipe.gl.renderer import render_samples as gl_samples
    from glpipe.reference.render import render_samples as ref_samples
    scene = random_stack(100 + seed, size=32)
    gl_c, gl_d = gl_samples(scene, samples=4)
    ref_c, ref_d = ref_samples(scene, samples=4)
    assert (gl_c == ref_c).all() and (gl_d == ref_d).all()
    gl, ref = glpipe.render(scene, samples=4), glpipe.render(scene, backend="reference", samples=4)
    assert (gl.color == ref.color).all() and (gl.depth == ref.depth).all()
    # partly covered edge pixels: the resolve mixes blended samples
    assert ((gl_c[0] != gl_c[1]).any(-1)).sum() > 10


def test_wrong_layer_order_is_seen():
    """Two overlapping alpha layers swapped: the reference of the swapped scene is not the GL
    image (so the order is what the exact agreement checks)."""
    quad = primitives.make("plane")
    a = Object(quad, rotate=(90, 0, 0), blend="alpha", material=Material(diffuse=(1, 0, 0), opacity=0.6))
    b = Object(quad, rotate=(90, 0, 0), translate=(0.2, 0, 0.1), blend="alpha",
               material=Material(diffuse=(0, 0, 1), opacity=0.6))
    base = dict(lights=(Light(direction=(0, 0, -1)),), camera=Camera(eye=(0, 0, 3)), width=32, height=32)
    gl = glpipe.render(Scene(objects=[a, b], **base), backend="gl")
    assert (gl.color == glpipe.render(Scene(objects=[a, b], **base), backend="reference").color).all()
    assert (gl.color != glpipe.render(Scene(objects=[b, a], **base), backend="reference").color).any()
    # sorted: the farther (a, z = 0) first whatever the listing
    s1 = glpipe.render(Scene(objects=[b, a], transparency="sorted", **base), backend="reference")
    assert (s1.color == gl.color).all()


def test_primitive_order_within_a_draw():
    """A sphere drawn without culling: its back and front faces blend in the mesh's primitive
    order; a reference that blended them in another order (reversed faces) differs."""
    sphere = primitives.make("sphere", slices=12, stacks=6)
    obj = Object(sphere, cull="none", blend="alpha", material=Material(diffuse=(0.9, 0.5, 0.1), opacity=0.5))
    base = dict(lights=(Light(direction=(0, -0.5, -1)),), camera=Camera(eye=(0, 0, 3)), width=40, height=40)
    gl = glpipe.render(Scene(objects=[obj], **base), backend="gl")
    assert (gl.color == glpipe.render(Scene(objects=[obj], **base), backend="reference").color).all()
    rev = dataclasses.replace(sphere, face_positions=sphere.face_positions[::-1].copy(),
                              face_normals=sphere.face_normals[::-1].copy(),
                              face_texcoords=None if sphere.face_texcoords is None else sphere.face_texcoords[::-1].copy())
    flipped = glpipe.render(Scene(objects=[dataclasses.replace(obj, mesh=rev)], **base), backend="reference")
    assert (flipped.color != gl.color).any()


def test_frame_alpha_channel():
    quad = primitives.make("plane")
    base = dict(lights=(Light(direction=(0, 0, -1)),), camera=Camera(eye=(0, 0, 3)), width=16, height=16)
    for mode, want in (("alpha", 102), ("premultiplied", 102), ("additive", 0), ("multiply", 0)):
        obj = Object(quad, rotate=(90, 0, 0), scale=3.0, blend=mode, material=Material(opacity=0.4))
        for backend in ("gl", "reference"):
            f = glpipe.render(Scene(objects=[obj], **base), backend=backend)
            assert (f.color[..., 3] == want).all(), (mode, backend)


def test_cpu_model_of_the_shaders_blends_the_same():
    """The reference running the CPU model of the shipped GLSL (alpha.glsl's discard and alpha
    included) in place of the hand-written shading: the same frames as the driver's."""
    from glpipe.gl.shaders import packaged_shader_dir
    from conftest import ROOT
    for scene in (random_stack(0), glpipe.load_scene(ROOT / "examples" / "leaves_cutout.toml")):
        gl = glpipe.render(scene, backend="gl")
        ref = glpipe.render(scene, backend="reference", shaders=str(packaged_shader_dir()))
        assert (gl.color == ref.color).all() and (gl.depth == ref.depth).all()


def _plus2_in_second_layer(real):
    def mutated(mode, src, dst):
        out = real(mode, src, dst)
        if mutated.calls == 1:
            out[:, 0] = np.where(out[:, 0] <= 253, out[:, 0] + 2, out[:, 0] - 2)
        mutated.calls += 1
        return out
    mutated.calls = 0
    return mutated


def _layers_reversed(real):
    def mutated(fb, obj, pixel, rank, zq, rgba):
        return real(fb, obj, pixel, -rank, zq, rgba)
    return mutated


@pytest.mark.parametrize("mutation", ["plus2", "reversed_layers", "reversed_objects"])
def test_mutations_are_seen(monkeypatch, mutation):
    """A reference that is wrong by +2/255 in one blend step, or blends a draw's layers in the
    opposite primitive order, or draws the objects in the opposite order, disagrees with the
    driver on the random stacks: the exact comparison above can fail."""
    seen = 0
    for seed in range(6):
        scene = random_stack(seed)
        gl = glpipe.render(scene, backend="gl")
        with monkeypatch.context() as m:
            if mutation == "plus2":
                m.setattr(ref_blend, "blend_rgba8", _plus2_in_second_layer(ref_blend.blend_rgba8))
            elif mutation == "reversed_layers":
                m.setattr(ref_blend, "draw_fragments", _layers_reversed(ref_blend.draw_fragments))
            else:
                real = blending.draw_order
                m.setattr(blending, "draw_order", lambda s, p: real(s, p)[::-1])
            ref = glpipe.render(scene, backend="reference")
        seen += bool((gl.color != ref.color).any())
    # reversed layers change only draws whose own fragments overlap (the three-quad stacks and
    # unculled spheres) under alpha or premultiplied blending: additive and multiply layers
    # commute but for saturation, so not every scene shows it
    need = 3 if mutation == "reversed_layers" else 5
    assert seen >= need, f"the mutation showed in {seen} of 6 scenes"


# ---------------------------------------------------------------- conformance mode
def _conformance_scene(scene, size=None):
    """The scene as conformance mode models it: blended objects write no depth."""
    objs = [dataclasses.replace(o, depth_write=False) if o.blended else o for o in scene.objects]
    kw = {} if size is None else {"width": size[0], "height": size[1]}
    return dataclasses.replace(scene, objects=objs, **kw)


@pytest.mark.parametrize("name", ["glass_over_checker", "leaves_cutout", "additive_glow"])
def test_conformance_examples_inside(name):
    from conftest import ROOT
    from glpipe.reference.conformance import allowed, outside
    scene = _conformance_scene(glpipe.load_scene(ROOT / "examples" / f"{name}.toml"), (96, 72))
    spec = allowed(scene)
    for backend in ("gl", "reference"):
        assert not outside(glpipe.render(scene, backend=backend), spec)["any"].any(), backend


@pytest.mark.parametrize("seed", range(4))
def test_conformance_random_stacks_sound_and_mutations_fail(seed, monkeypatch):
    """Both backends' frames of random stacks lie in their allowed sets; a frame with the
    blended objects drawn in the opposite order, or every green +2/255, does not."""
    from glpipe.reference.conformance import allowed, outside
    scene = _conformance_scene(random_stack(seed, size=40))
    spec = allowed(scene)
    gl, ref = glpipe.render(scene), glpipe.render(scene, backend="reference")
    assert not outside(gl, spec)["any"].any() and not outside(ref, spec)["any"].any()
    plus2 = ref.color.copy()
    plus2[..., 1] = np.where(plus2[..., 1] <= 253, plus2[..., 1] + 2, plus2[..., 1] - 2)
    assert outside(dataclasses.replace(ref, color=plus2), spec)["any"].sum() > 50
    real = blending.draw_order
    monkeypatch.setattr(blending, "draw_order", lambda s, p: [real(s, p)[0]] + real(s, p)[1:][::-1])
    swapped = glpipe.render(scene, backend="reference")
    if (swapped.color != ref.color).any():
        assert outside(swapped, spec)["any"].sum() > 50


def test_conformance_strict_float_reading_excludes_llvmpipe(monkeypatch):
    """Under the stricter reading (the blend exact, only each layer's result rounded either way)
    llvmpipe's 8-bit source and alpha put some pixels one step outside; the specification's
    "precision no lower than the destination's" (the default) allows them."""
    from conftest import ROOT
    from glpipe.reference import conformance_blend
    from glpipe.reference.conformance import allowed, outside
    scene = _conformance_scene(glpipe.load_scene(ROOT / "examples" / "glass_over_checker.toml"), (96, 72))
    gl = glpipe.render(scene)
    assert not outside(gl, allowed(scene))["any"].any()
    monkeypatch.setattr(conformance_blend, "PRECISION", "float")
    out = outside(gl, allowed(scene))
    assert 0 < out["color"].sum() < 100 and out["by"].max() == 1


# ---------------------------------------------------------------- llvmpipe's CPU paths
def path_report() -> dict:
    """Run in a process per llvmpipe path: pixels differing, GL against the reference, in the
    8-bit pairs of every mode, on random stacks and on the blended examples."""
    from conftest import ROOT
    from glpipe.gl.context import get_context
    out = {"renderer": get_context().renderer, "pairs": 0, "stacks": 0, "examples": 0}
    v = np.arange(256) / 255.0
    s, d = np.meshgrid(v, v)
    src, dst = np.stack([s, 1 - s, 1 - d, s], -1), np.stack([d, d, 1 - d, d], -1)
    for mode in blending.BLEND_FACTORS:
        got = _driver_blend(get_context(), mode, src, dst).reshape(-1, 4)
        want = ref_blend.blend_rgba8(mode, quantize_color(src.reshape(-1, 4)), quantize_color(dst.reshape(-1, 4)))
        out["pairs"] += int((got != want).any(-1).sum())
    scenes = [("stacks", random_stack(seed)) for seed in range(4)]
    scenes += [("examples", glpipe.load_scene(ROOT / "examples" / f"{n}.toml"))
               for n in ("glass_over_checker", "leaves_cutout", "additive_glow")]
    for key, scene in scenes:
        g, r = glpipe.render(scene), glpipe.render(scene, backend="reference")
        out[key] += int((g.color != r.color).any(-1).sum()) + int((g.depth != r.depth).sum())
    return out


@pytest.mark.parametrize("path, env", [("sse4.1", {"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1"}),
                                       ("w128", {"LP_NATIVE_VECTOR_WIDTH": "128"}),
                                       ("sse2", {"GALLIUM_OVERRIDE_CPU_CAPS": "sse2"})])
def test_other_cpu_paths_blend_the_same(path, env, tmp_path):
    """No step of the blend depends on the vector extensions: without FMA3 (sse4.1), on
    128-bit vectors, and without SSSE3 (sse2, where gallivm's lerp would round otherwise) the
    driver's frames are the reference's bit for bit. A process per path, each with its own
    shader cache (Mesa 22.3's cache does not key on these settings)."""
    import json
    import os
    import subprocess
    import sys
    from conftest import ROOT
    code = ("import json, sys; sys.path.insert(0, %r); import test_blending as t; "
            "print('REPORT' + json.dumps(t.path_report()))" % str(ROOT / "tests"))
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, **env, "PYTHONPATH": str(ROOT),
                               "MESA_SHADER_CACHE_DIR": str(tmp_path / "cache")})
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("REPORT")]
    assert proc.returncode == 0 and line, proc.stderr[-2000:]
    report = json.loads(line[0][len("REPORT"):])
    assert report["pairs"] == report["stacks"] == report["examples"] == 0, report
    assert "128 bits" in report["renderer"], report        # the path asked for was taken


def test_repeated_renders_keep_the_per_object_state():
    """The GL path replays an unchanged scene's draws from its third render on; a scene with
    an object that writes no depth (or blends) must keep its depth mask and blend state then."""
    m = primitives.make("sphere")
    for kw in (dict(depth_write=False), dict(blend="alpha", material=Material(opacity=0.5)),
               dict(alpha_cutoff=0.5, material=Material(opacity=0.4))):
        scene = Scene(objects=[Object(m, translate=(0, 0, 1), **kw), Object(primitives.make("cube"))],
                      lights=(Light(direction=(0, 0, -1)),), width=32, height=32)
        ref = glpipe.render(scene, backend="reference")
        for _ in range(4):
            gl = glpipe.render(scene)
            assert (gl.color == ref.color).all() and (gl.depth == ref.depth).all(), kw


def test_depth_only_frames():
    """Depth-only: blended objects write no depth, a cut-out object whose alpha is uniform is
    drawn whole or not at all, as the driver does; a textured cut-out is refused by the reference."""
    m = primitives.make("sphere")
    scene = Scene(objects=[Object(m, translate=(0.3, 0, 1), blend="alpha"),
                           Object(m, translate=(-0.3, 0, 0.5), alpha_cutoff=0.5, material=Material(opacity=0.4)),
                           Object(m, translate=(0, 0.3, 0.2), alpha_cutoff=0.3, material=Material(opacity=0.4)),
                           Object(primitives.make("cube"))], width=32, height=32)
    gl = glpipe.render(scene, depth_only=True)
    ref = glpipe.render(scene, backend="reference", depth_only=True)
    assert (gl.depth == ref.depth).all()
    assert (gl.depth != glpipe.render(dataclasses.replace(scene, objects=scene.objects[3:]), depth_only=True).depth).any()
    from conftest import ROOT
    leaves = glpipe.load_scene(ROOT / "examples" / "leaves_cutout.toml")
    with pytest.raises(UsageError, match="depth-only reference render of a cut-out"):
        glpipe.render(leaves, 32, 24, backend="reference", depth_only=True)


def test_blending_in_small_chunks_is_the_same(monkeypatch):
    """An object's faces in chunks (render.FACES_PER_CHUNK), each tested and blended before the
    next: the frames are those of one chunk per object, and the driver's."""
    import importlib
    ref_render = importlib.import_module("glpipe.reference.render")     # the module, not its render()
    scenes = [random_stack(seed) for seed in (2, 7)]
    whole = [glpipe.render(s, backend="reference") for s in scenes]
    monkeypatch.setattr(ref_render, "FACES_PER_CHUNK", 5)
    for s, w in zip(scenes, whole):
        small = glpipe.render(s, backend="reference")
        assert (small.color == w.color).all() and (small.depth == w.depth).all()
        assert (small.color == glpipe.render(s).color).all()


def _mipmapped(scene: Scene, seed: int) -> Scene:
    """``scene`` with each textured layer's leaf sampled through glpipe's mip chain (a filter
    of the same family for minification and magnification, so the CPU model runs it too)."""
    rng = np.random.default_rng(seed)
    objs = []
    for o in scene.objects:
        textures = tuple(dataclasses.replace(
            t, min_filter=str(rng.choice(["linear_mipmap_linear", "linear_mipmap_nearest"]
                                         if t.filter == "linear" else
                                         ["nearest_mipmap_nearest", "nearest_mipmap_linear"])))
            for t in o.textures)
        objs.append(dataclasses.replace(o, textures=textures))
    return dataclasses.replace(scene, objects=objs)


@pytest.mark.parametrize("seed", [2, 6, 7, 9])
def test_blended_layers_with_mipmapped_alpha_exact(seed):
    """A blended layer's alpha read from a minified, mipmapped RGBA texture: the level of detail
    from each fragment's 2x2 quad, as for its colour (the blend stage once sampled level 0's
    path without a quad and was refused), the same bits on both backends, 1 and 4 samples."""
    scene = _mipmapped(random_stack(seed), seed)
    assert any(t.min_filter and "mipmap" in t.min_filter for o in scene.objects for t in o.textures), \
        "the seed draws no textured layer"
    for samples in (1, 4):
        gl = glpipe.render(scene, backend="gl", samples=samples)
        ref = glpipe.render(scene, backend="reference", samples=samples)
        assert (gl.color == ref.color).all(), f"{int((gl.color != ref.color).any(-1).sum())} pixels differ"
        assert (gl.depth == ref.depth).all()


# ---------------------------------------------------------------- vertex-colour alpha
_QUAD = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
_QUAD_RGBA = np.array([[1, 0, 0, 0.2], [0, 1, 0, 0.5], [0, 0, 1, 0.9], [1, 1, 1, 0.0]])


def _rgba_quad_scene(**obj_kw) -> Scene:
    """A quad with RGBA vertex colours (alpha 0..0.9 across it) over a checker floor."""
    mesh = glpipe.Mesh.from_arrays(_QUAD, [[0, 1, 2, 3]], colors=_QUAD_RGBA,
                                   texcoords=[[0, 0], [1, 0], [1, 1], [0, 1]], name="rgba_quad")
    floor = Object(primitives.make("plane"), rotate=(90, 0, 0), translate=(0, 0, -0.5), scale=2.0,
                   textures=(glpipe.Texture("checker", use="diffuse", scale=(8.0, 8.0)),))
    obj = Object(mesh, rotate=(20, 30, 0), **{"material": Material(opacity=0.8), **obj_kw})
    return Scene(objects=[floor, obj], lights=(Light(direction=(0, 0, -1)),), camera=Camera(eye=(0, 0, 3)),
                 width=48, height=40)


def _as_rgb(scene: Scene) -> Scene:
    """The scene with the quad's vertex colours cut to RGB (what glpipe drew before alpha)."""
    floor, obj = scene.objects
    rgb = dataclasses.replace(obj.mesh, colors=np.asarray(obj.mesh.colors)[:, :3])
    return dataclasses.replace(scene, objects=[floor, dataclasses.replace(obj, mesh=rgb)])


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
@pytest.mark.parametrize("interpolation", ["perspective", "linear"])
@pytest.mark.parametrize("blend, cutoff", [("alpha", 0.0), ("premultiplied", 0.0), ("opaque", 0.4),
                                           ("alpha", 0.3)])
def test_vertex_colour_alpha_exact(shading, interpolation, blend, cutoff):
    """RGBA vertex colours: the alpha, interpolated as the colour, multiplies the opacity, the
    same bits on both backends; the frame is not the RGB quad's (the alpha is used)."""
    scene = _rgba_quad_scene(blend=blend, alpha_cutoff=cutoff, shading=shading, interpolation=interpolation)
    assert scene.objects[1].mesh.colors.shape == (4, 4)
    gl, ref = glpipe.render(scene), glpipe.render(scene, backend="reference")
    assert (gl.color == ref.color).all(), f"{int((gl.color != ref.color).any(-1).sum())} pixels differ"
    assert (gl.depth == ref.depth).all()
    assert (gl.color != glpipe.render(_as_rgb(scene)).color).any(-1).sum() > 100


def test_vertex_colour_alpha_with_textures_samples_and_cpu_model():
    """RGBA vertex colours times an RGBA texture's alpha, at 4 samples too, and through the CPU
    model of the shipped shaders (their a_alpha input): the driver's bits."""
    from conftest import ROOT
    from glpipe.formats.textures import load_image
    from glpipe.gl.shaders import packaged_shader_dir
    leaf = load_image(ROOT / "examples" / "textures" / "leaf.png")
    for shading in ("gouraud", "phong"):
        scene = _rgba_quad_scene(blend="alpha", shading=shading,
                                 textures=(glpipe.Texture("leaf.png", image=leaf, use="diffuse"),))
        gl = glpipe.render(scene)
        assert (gl.color == glpipe.render(scene, backend="reference").color).all()
        cpu = glpipe.render(scene, backend="reference", shaders=str(packaged_shader_dir()))
        assert (gl.color == cpu.color).all() and (gl.depth == cpu.depth).all()
        gl4, ref4 = glpipe.render(scene, samples=4), glpipe.render(scene, backend="reference", samples=4)
        assert (gl4.color == ref4.color).all() and (gl4.depth == ref4.depth).all()
        assert (gl.color != glpipe.render(_as_rgb(scene)).color).any()


# the opaque quad keeps _rgba_quad_scene's opacity 0.8 on purpose: it must not show
@pytest.mark.filterwarnings("ignore:object .mesh 'rgba_quad'.. material.opacity 0.8 has no effect")
def test_opaque_rgba_colours_are_rgb():
    """An alpha of 1 at every vertex is an RGB mesh (the same arrays, the same programs, the same
    frame); an opaque object ignores the alpha (as its opacity) and draws as the RGB mesh."""
    from glpipe.gl.programs import alpha_defines
    ones = np.concatenate([_QUAD_RGBA[:, :3], np.ones((4, 1))], axis=1)
    mesh = glpipe.Mesh.from_arrays(_QUAD, [[0, 1, 2, 3]], colors=ones)
    assert mesh.colors.shape == (4, 3)
    assert glpipe.Mesh.from_arrays(_QUAD, [[0, 1, 2, 3]], colors=(ones * 255).astype(np.uint8)).colors.shape == (4, 3)
    scene = _rgba_quad_scene(blend="alpha")
    assert "VERTEX_ALPHA" in alpha_defines(scene.objects[1])
    assert "VERTEX_ALPHA" not in alpha_defines(_as_rgb(scene).objects[1])
    opaque = _rgba_quad_scene()
    assert alpha_defines(opaque.objects[1]) == {}
    for backend in ("gl", "reference"):
        assert (glpipe.render(opaque, backend=backend).color == glpipe.render(_as_rgb(opaque), backend=backend).color).all()


def test_vertex_alpha_validation():
    from glpipe.errors import MeshError
    bad = _QUAD_RGBA.copy()
    bad[1, 3] = 1.5
    with pytest.raises(MeshError, match=r"colors\[1\] has alpha 1.5, outside \[0, 1\]"):
        glpipe.Mesh.from_arrays(_QUAD, [[0, 1, 2, 3]], colors=bad)
    bad[1, 3] = -0.25
    with pytest.raises(MeshError, match=r"colors\[1\] has alpha -0.25, outside \[0, 1\]"):
        glpipe.Mesh.from_arrays(_QUAD, [[0, 1, 2, 3]], colors=bad)
    bad[1, 3] = np.nan
    with pytest.raises(MeshError, match=r"colors\[1\] = .* is not finite"):
        glpipe.Mesh.from_arrays(_QUAD, [[0, 1, 2, 3]], colors=bad)
    with pytest.raises(MeshError, match=r"shape \(n, 3 or 4\)"):
        glpipe.Mesh(_QUAD, _QUAD, [[0, 1, 2]], [[0, 1, 2]], colors=np.ones((4, 5)))


def test_ply_and_trimesh_vertex_alpha(tmp_path):
    """A PLY file's vertex alpha property and trimesh's RGBA vertex_colors reach Mesh.colors; a
    PLY without alpha (trimesh gives it 255) stays RGB. Drawn blended, both backends exact."""
    pytest.importorskip("trimesh")
    import trimesh
    from glpipe.formats.meshes import load_mesh_file
    rows = [(-1, -1, 0, 255, 0, 0, 51), (1, -1, 0, 0, 255, 0, 128), (1, 1, 0, 0, 0, 255, 230),
            (-1, 1, 0, 255, 255, 255, 0)]
    head = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n{alpha}element face 2\n"
            "property list uchar int vertex_indices\nend_header\n")
    faces = "3 0 1 2\n3 0 2 3\n"
    (tmp_path / "rgba.ply").write_text(head.format(alpha="property uchar alpha\n")
                                       + "".join(" ".join(map(str, r)) + "\n" for r in rows) + faces)
    (tmp_path / "rgb.ply").write_text(head.format(alpha="")
                                      + "".join(" ".join(map(str, r[:6])) + "\n" for r in rows) + faces)
    mesh = load_mesh_file(tmp_path / "rgba.ply")[0].mesh
    assert mesh.colors.shape == (4, 4)
    assert np.array_equal(mesh.colors[:, 3], np.float32(np.array([51, 128, 230, 0]) / 255.0))
    assert load_mesh_file(tmp_path / "rgb.ply")[0].mesh.colors.shape == (4, 3)
    tm = trimesh.Trimesh(_QUAD, [[0, 1, 2], [0, 2, 3]], process=False,
                         vertex_colors=np.round(_QUAD_RGBA * 255).astype(np.uint8))
    assert np.array_equal(glpipe.Mesh.from_trimesh(tm).colors[:, 3],
                          np.float32(np.round(_QUAD_RGBA[:, 3] * 255) / 255.0))
    scene = _rgba_quad_scene(blend="alpha")
    scene = dataclasses.replace(scene, objects=[scene.objects[0], dataclasses.replace(scene.objects[1], mesh=mesh)])
    gl = glpipe.render(scene)
    assert (gl.color == glpipe.render(scene, backend="reference").color).all()
    assert (gl.color != glpipe.render(_as_rgb(scene)).color).any()


def test_conformance_vertex_alpha_inside_and_rgb_frame_outside():
    """Conformance mode bounds the vertex alpha too (the interval execution reads a_alpha): the
    frames are inside, the RGB quad's frame (alpha 0.8 everywhere) is not."""
    from glpipe.reference.conformance import allowed, outside
    scene = _rgba_quad_scene(blend="alpha")
    spec = allowed(scene)
    for backend in ("gl", "reference"):
        assert not outside(glpipe.render(scene, backend=backend), spec)["any"].any(), backend
    assert outside(glpipe.render(_as_rgb(scene)), spec)["any"].sum() > 100
    spec4 = allowed(scene, samples=4, msaa_depth="center")
    for backend in ("gl", "reference"):
        assert not outside(glpipe.render(scene, backend=backend, samples=4), spec4)["any"].any(), backend
    assert outside(glpipe.render(_as_rgb(scene), samples=4), spec4)["any"].sum() > 100


# ---------------------------------------------------------------- formats: glTF alphaMode, MTL d/Tr
def _gltf_quad(path, material: dict, texture_alpha=None):
    """A one-quad .gltf (positions, normals, uv; data-URI buffer) with ``material``; with
    texture_alpha (2x2 alphas, 8-bit) a base-colour RGBA PNG texture of those alphas."""
    import base64
    import io
    import json
    from PIL import Image
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
    nrm = np.tile(np.float32([0, 0, 1]), (4, 1))
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    blob = pos.tobytes() + nrm.tobytes() + uv.tobytes() + idx.tobytes()
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 48},
             {"buffer": 0, "byteOffset": 96, "byteLength": 32}, {"buffer": 0, "byteOffset": 128, "byteLength": 12}]
    accessors = [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                  "min": [-1, -1, 0], "max": [1, 1, 0]},
                 {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
                 {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
                 {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"}]
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                                       "indices": 3, "material": 0}]}],
           "materials": [material], "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": len(blob),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
    if texture_alpha is not None:
        rgba = np.full((2, 2, 4), 200, np.uint8)
        rgba[..., 3] = texture_alpha
        png = io.BytesIO()
        Image.fromarray(rgba, "RGBA").save(png, format="PNG")
        doc["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(png.getvalue()).decode()}]
        doc["textures"] = [{"source": 0, "sampler": 0}]
        doc["samplers"] = [{"magFilter": 9728, "minFilter": 9728}]
        material.setdefault("pbrMetallicRoughness", {})["baseColorTexture"] = {"index": 0}
    path.write_text(json.dumps(doc))
    return path


def _scene_with(tmp_path, mesh_name: str, extra: str = "") -> Scene:
    (tmp_path / "scene.toml").write_text(f'''
width = 48
height = 40
transparency = "sorted"
[camera]
eye = [0, 0, 3]
[[lights]]
direction = [0, 0, -1]
[[objects]]
mesh = "plane"
rotate = [90, 0, 0]
translate = [0, 0, -0.5]
scale = 2.0
textures = [{{ source = "checker", use = "diffuse", scale = [8.0, 8.0] }}]
[[objects]]
mesh = "{mesh_name}"
rotate = [20, 30, 0]
{extra}
''')
    return glpipe.load_scene(tmp_path / "scene.toml")


def _exact(scene: Scene):
    gl, ref = glpipe.render(scene), glpipe.render(scene, backend="reference")
    assert (gl.color == ref.color).all(), f"{int((gl.color != ref.color).any(-1).sum())} pixels differ"
    assert (gl.depth == ref.depth).all()
    return gl.color


def test_gltf_alpha_modes(tmp_path):
    """glTF alphaMode: OPAQUE draws opaque whatever the alpha, MASK cuts out below alphaCutoff
    (0.5 by default), BLEND blends "alpha"; baseColorFactor's alpha is the opacity, the base
    colour texture's alpha multiplies it. Both backends exact; each mode its own image."""
    pytest.importorskip("trimesh")
    from glpipe.formats.meshes import load_mesh_file
    pbr = {"baseColorFactor": [0.9, 0.6, 0.2, 0.6], "metallicFactor": 0.0}
    texture_alpha = [[255, 40], [128, 200]]
    frames = {}
    for mode, extra in (("OPAQUE", {}), ("MASK", {}), ("MASK", {"alphaCutoff": 0.3}), ("BLEND", {}), (None, {})):
        material = {"pbrMetallicRoughness": dict(pbr), **({"alphaMode": mode} if mode else {}), **extra}
        name = f"{mode}{extra.get('alphaCutoff', '')}.gltf"
        part, = load_mesh_file(_gltf_quad(tmp_path / name, material, texture_alpha))
        want = {"OPAQUE": ("opaque", 0.0), "MASK": ("opaque", extra.get("alphaCutoff", 0.5)),
                "BLEND": ("alpha", 0.0), None: ("opaque", 0.0)}[mode]
        assert (part.blend, part.alpha_cutoff) == want
        assert part.material.opacity == pytest.approx(0.6, abs=1 / 510)   # trimesh's 8-bit factor
        scene = _scene_with(tmp_path, name)
        obj = scene.objects[1]
        assert (obj.blend, obj.alpha_cutoff, obj.depth_write) == (want[0], want[1], want[0] == "opaque")
        frames[name] = _exact(scene)
    assert (frames["OPAQUE.gltf"] == frames["None.gltf"]).all()
    names = ["OPAQUE.gltf", "MASK.gltf", "MASK0.3.gltf", "BLEND.gltf"]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert (frames[a] != frames[b]).any(-1).sum() > 50, (a, b)
    # the scene's own keys win over the file's
    assert _scene_with(tmp_path, "BLEND.gltf", 'blend = "additive"').objects[1].blend == "additive"
    assert _scene_with(tmp_path, "MASK.gltf", "alpha_cutoff = 0.1").objects[1].alpha_cutoff == 0.1
    # a mesh file on its own (`glpipe render model.gltf`): its blended parts sorted after the opaque
    from glpipe.formats.scenefile import scene_from_mesh_file
    assert scene_from_mesh_file(tmp_path / "BLEND.gltf", 32, 32).transparency == "sorted"
    assert scene_from_mesh_file(tmp_path / "MASK.gltf", 32, 32).transparency == "ordered"
    bad = _gltf_quad(tmp_path / "bad.gltf", {"alphaMode": "MASK", "alphaCutoff": 1.5})
    with pytest.raises(glpipe.errors.MeshError, match=r"bad.gltf: glTF material .*alphaCutoff 1.5 is outside"):
        load_mesh_file(bad)


def test_gltf_blend_texture_alpha_is_used(tmp_path):
    """BLEND with the texture's alpha: not the frame of the same file with an opaque texture."""
    pytest.importorskip("trimesh")
    material = {"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1]}, "alphaMode": "BLEND"}
    _gltf_quad(tmp_path / "a.gltf", dict(material), [[255, 0], [60, 200]])
    _gltf_quad(tmp_path / "b.gltf", dict(material), [[255, 255], [255, 255]])
    a, b = _exact(_scene_with(tmp_path, "a.gltf")), _exact(_scene_with(tmp_path, "b.gltf"))
    assert (a != b).any(-1).sum() > 100


def _obj_quad(tmp_path, mtl: str, name="quad"):
    (tmp_path / f"{name}.mtl").write_text(mtl)
    (tmp_path / f"{name}.obj").write_text(f"mtllib {name}.mtl\nv -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
                                          "vn 0 0 1\nusemtl glass\nf 1//1 2//1 3//1 4//1\n")
    return f"{name}.obj"


def test_mtl_dissolve_and_transparency(tmp_path):
    """MTL d is the opacity, Tr 1 - d, blend "alpha" below 1 (the scene's blend key wins);
    both backends exact; d and Tr that disagree: d, with a warning; bad values refused."""
    import warnings
    from glpipe.formats.objfile import load_mtl
    d = _scene_with(tmp_path, _obj_quad(tmp_path, "newmtl glass\nKd 0.2 0.4 0.9\nd 0.4\n", "d"))
    assert d.objects[1].material.opacity == pytest.approx(0.4) and d.objects[1].blend == "alpha"
    assert not d.objects[1].depth_write
    tr = _scene_with(tmp_path, _obj_quad(tmp_path, "newmtl glass\nKd 0.2 0.4 0.9\nTr 0.6\n", "tr"))
    assert tr.objects[1].material.opacity == pytest.approx(0.4) and tr.objects[1].blend == "alpha"
    solid = _scene_with(tmp_path, _obj_quad(tmp_path, "newmtl glass\nKd 0.2 0.4 0.9\nd 1\n", "solid"))
    assert solid.objects[1].blend == "opaque"
    frame = _exact(d)
    assert (frame == _exact(tr)).all()
    assert (frame != _exact(solid)).any(-1).sum() > 100
    assert _scene_with(tmp_path, "d.obj", 'blend = "additive"').objects[1].blend == "additive"
    (tmp_path / "both.mtl").write_text("newmtl m\nd 0.3\nTr 0.3\n")
    with pytest.warns(UserWarning, match=r"both.mtl:3: material 'm': Tr 0.3 ignored: d 0.3 \(line 2\)"):
        assert load_mtl(tmp_path / "both.mtl")["m"].material.opacity == pytest.approx(0.3)
    (tmp_path / "same.mtl").write_text("newmtl m\nd 0.3\nTr 0.7\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mtl(tmp_path / "same.mtl")
    for text, match in (("d 1.5", r"bad.mtl:2: d \(the dissolve: the opacity\) must be between 0 and 1"),
                        ("Tr -0.1", r"bad.mtl:2: Tr \(the transparency: 1 - the opacity\) must be between"),
                        ("d -halo 0.5", r"bad.mtl:2: d -halo .* is not supported"),
                        ("d", r'bad.mtl:2: d needs 1 number')):
        (tmp_path / "bad.mtl").write_text(f"newmtl m\n{text}\n")
        with pytest.raises(glpipe.errors.MeshError, match=match):
            load_mtl(tmp_path / "bad.mtl")


# ---------------------------------------------------------------- conformance mode, multisampled
@pytest.mark.parametrize("seed", range(4))
def test_conformance_multisampled_stacks_sound_and_mutations_fail(seed, monkeypatch):
    """At 4 samples each sample's set is the blend of its layers (the pixel's colour interval,
    each covered sample blended on its own), the pixel the resolve of its samples' sets: both
    backends' frames inside; the blended objects drawn in the opposite order, every green +2/255,
    or a partly covered pixel's alpha +2/255, outside."""
    from glpipe.reference.conformance import allowed, outside
    scene = _conformance_scene(random_stack(seed, size=32))
    spec = allowed(scene, samples=4, msaa_depth="center")       # Frame.msaa_depth of both backends
    gl, ref = glpipe.render(scene, samples=4), glpipe.render(scene, backend="reference", samples=4)
    assert gl.msaa_depth == ref.msaa_depth == "center"
    assert not outside(gl, spec)["any"].any() and not outside(ref, spec)["any"].any()
    plus2 = ref.color.copy()
    plus2[..., 1] = np.where(plus2[..., 1] <= 253, plus2[..., 1] + 2, plus2[..., 1] - 2)
    assert outside(dataclasses.replace(ref, color=plus2), spec)["any"].sum() > 50
    alpha2 = ref.color.copy()
    part = (alpha2[..., 3] > 0) & (alpha2[..., 3] < 250)
    alpha2[..., 3][part] += 2
    assert outside(dataclasses.replace(ref, color=alpha2), spec)["alpha"].sum() > 50
    real = blending.draw_order
    monkeypatch.setattr(blending, "draw_order", lambda s, p: [real(s, p)[0]] + real(s, p)[1:][::-1])
    swapped = glpipe.render(scene, backend="reference", samples=4)
    assert (swapped.color != ref.color).any(-1).sum() > 100
    assert outside(swapped, spec)["any"].sum() > 100


@pytest.mark.parametrize("name", ["glass_over_checker", "additive_glow"])
def test_conformance_multisampled_examples_inside(name):
    from conftest import ROOT
    from glpipe.testing.conformance import allowed_for
    from glpipe.reference.conformance import outside
    scene = _conformance_scene(glpipe.load_scene(ROOT / "examples" / f"{name}.toml"), (96, 72))
    for backend in ("gl", "reference"):
        frame = glpipe.render(scene, backend=backend, samples=4)
        assert not outside(frame, allowed_for(scene, frame))["any"].any(), backend


def test_conformance_multisampled_resolve_is_the_samples_mean():
    """The pixel's set is the resolve of its samples' blended sets: a frame whose edge pixels
    show one sample's value (no resolve) leaves it; "hull" (anything between the samples)
    is wider than "mean" and still holds the frames."""
    from glpipe.gl.renderer import render_samples
    from glpipe.reference.conformance import allowed, outside
    scene = _conformance_scene(random_stack(0, size=32))
    mean = allowed(scene, samples=4, msaa_depth="center")
    hull = allowed(scene, samples=4, msaa_depth="center", resolve="hull")
    gl = glpipe.render(scene, samples=4)
    assert not outside(gl, hull)["any"].any()
    assert (hull.color_hi.astype(int) - hull.color_lo).sum() > (mean.color_hi.astype(int) - mean.color_lo).sum()
    colour, _ = render_samples(scene, samples=4)
    one = dataclasses.replace(gl, color=colour[0])
    assert outside(one, mean)["any"].sum() > 20


def test_vertex_alpha_of_a_large_mesh_in_blocks_and_lazily():
    """A mesh of more vertices than a vertex block (reference.render.VERTICES_PER_BLOCK), of more
    faces than pixels (Gouraud's outputs made lazily): each block's, each lazily lit vertex's,
    alpha is its own; the driver's bits."""
    import importlib
    ref_render = importlib.import_module("glpipe.reference.render")     # the module, not its render()
    sphere = primitives.make("sphere", slices=256, stacks=160)
    assert len(sphere.positions) > ref_render.VERTICES_PER_BLOCK
    rng = np.random.default_rng(5)
    rgba = np.concatenate([rng.uniform(0, 1, (len(sphere.positions), 3)),
                           rng.uniform(0.1, 0.9, (len(sphere.positions), 1))], axis=1)
    mesh = dataclasses.replace(sphere, colors=rgba)
    for shading in ("gouraud", "phong"):
        scene = _rgba_quad_scene(shading=shading, blend="alpha")
        scene = dataclasses.replace(scene, objects=[scene.objects[0], dataclasses.replace(scene.objects[1], mesh=mesh)])
        gl = glpipe.render(scene)
        assert (gl.color == glpipe.render(scene, backend="reference").color).all(), shading
