"""render(..., passes=...): object and face ids, eye-space normals and texture coordinates of
the fragment that wins the depth test, on both backends; the mask; Frame.save of depth and
passes; to_pil and _repr_png_ for notebooks.

Tolerance: the ids, and also the normals and texcoords, are identical between the backends
(measured 0 over every example at 256x256 by benchmarks/passes_agreement.py): the reference
reproduces the driver's interpolation bit for bit, and the normal is made unit length by the
same float32 arithmetic on both (glpipe.frame.unit_normals; the shaders' pass_unit_normal), not
by GLSL's normalize(), which in llvmpipe differed from it by up to 2^-23.
"""
from __future__ import annotations

import dataclasses
import glob
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import glpipe
from glpipe import Camera, Light, Material, Object, Scene, UsageError
from glpipe.formats.files import DEPTH_PNG_MAX, load_depth_png
from glpipe.frame import PASSES
from glpipe.scene import primitives

ROOT = Path(__file__).resolve().parent.parent


def both(scene, w, h, passes=PASSES):
    return (glpipe.render(scene, w, h, passes=passes),
            glpipe.render(scene, w, h, backend="reference", passes=passes))


def assert_passes_equal(g, r):
    for p in ("object_id", "face_id", "normal", "texcoord"):
        a, b = getattr(g, p), getattr(r, p)
        assert a is not None and a.dtype == b.dtype and a.shape == b.shape, p
        # exact: see the module's docstring for why no tolerance is needed
        assert np.array_equal(a, b), f"{p}: {int((a != b).any(axis=-1).sum() if a.ndim == 3 else (a != b).sum())} px differ"


def overlapping_scene():
    """Three objects overlapping on screen and in depth: a sphere through a cube, a plane behind."""
    objs = (Object(primitives.sphere(24, 12), Material(diffuse=(0.8, 0.2, 0.2)), translate=(0.3, 0.0, 0.4),
                   shading="phong"),
            Object(primitives.cube(2), Material(diffuse=(0.2, 0.8, 0.2)), rotate=(20, 30, 0), scale=0.8),
            Object(primitives.plane(3), Material(diffuse=(0.2, 0.2, 0.8)), translate=(0, 0, -1), scale=2.5,
                   shading="flat"))
    return Scene(objects=objs, lights=(Light(position=(2, 3, 4)),), camera=Camera(eye=(0.5, 0.8, 4.0)),
                 width=96, height=80)


def test_overlapping_objects_ids_identical_on_both_backends():
    scene = overlapping_scene()
    g, r = both(scene, 96, 80)
    assert_passes_equal(g, r)
    assert g.object_id.dtype == np.int32 and g.face_id.dtype == np.int32
    assert set(np.unique(g.object_id)) == {-1, 0, 1, 2}
    # the depth test decides for every pass alike: where the cube alone is drawn over the
    # plane, the plane's id is hidden; every id matches the object whose faces it indexes
    for k, obj in enumerate(scene.objects):
        assert (g.face_id[g.object_id == k] < obj.mesh.n_faces).all()
    assert ((g.object_id >= 0) == (g.face_id >= 0)).all()
    # each object's pixels are exactly those it wins when the others are drawn the same way
    alone = glpipe.render(dataclasses.replace(scene, objects=scene.objects[2:]), 96, 80, passes=("object_id",))
    hidden = (alone.object_id == 0) & (g.object_id != 2)
    assert hidden.sum() > 100 and (g.object_id[hidden] >= 0).all()


def shuffled(mesh, seed=1):
    perm = np.random.default_rng(seed).permutation(mesh.n_faces)
    ft = None if mesh.face_texcoords is None else mesh.face_texcoords[perm]
    return dataclasses.replace(mesh, face_positions=mesh.face_positions[perm],
                               face_normals=mesh.face_normals[perm], face_texcoords=ft), perm


@pytest.mark.parametrize("example", ["sphere_30_45_25.toml", "checker_floor.toml"])
def test_shuffled_mesh_face_ids_map_back_on_both_backends(example):
    # checker_floor runs through the near plane: face ids through clipping
    scene = glpipe.load_scene(ROOT / "examples" / example)
    obj = scene.objects[0]
    if example == "checker_floor.toml":         # finer, so that many faces are clipped and seen
        obj = dataclasses.replace(obj, mesh=primitives.plane(24))
        scene = dataclasses.replace(scene, objects=(obj,))
    mesh, perm = shuffled(obj.mesh)
    moved = dataclasses.replace(scene, objects=(dataclasses.replace(obj, mesh=mesh),) + scene.objects[1:])
    w, h = 96, 64
    g0, r0 = both(scene, w, h)
    g1, r1 = both(moved, w, h)
    assert_passes_equal(g0, r0)
    assert_passes_equal(g1, r1)
    drawn = g0.object_id == 0
    assert drawn.sum() > 500 and len(np.unique(g0.face_id[drawn])) > 20
    # face i of the shuffled mesh is face perm[i] of the original
    assert np.array_equal(perm[g1.face_id[drawn]], g0.face_id[drawn])
    assert np.array_equal(g1.normal, g0.normal) and np.array_equal(g1.texcoord, g0.texcoord)


def test_face_ids_of_a_mesh_larger_than_the_drivers_draw_chunks():
    # 32768 faces, shuffled: gl_PrimitiveID counts across the whole draw
    mesh, perm = shuffled(primitives.sphere(256, 64), seed=3)
    scene = Scene(objects=(Object(mesh),), lights=(Light(position=(2, 3, 4)),), width=128, height=128)
    g, r = both(scene, 128, 128, passes=("object_id", "face_id"))
    assert np.array_equal(g.face_id, r.face_id)
    drawn = g.face_id >= 0
    assert perm[g.face_id[drawn]].max() > mesh.n_faces // 2 and g.face_id[drawn].max() > 30000


@pytest.mark.parametrize("example", ["shading_models.toml", "interpolation.toml", "barn_textured.toml",
                                     "brick_bump.toml"])
def test_normals_and_texcoords_identical_and_unit(example):
    # flat, Gouraud, Phong, screen-linear interpolation, textured objects
    scene = glpipe.load_scene(ROOT / "examples" / example)
    g, r = both(scene, 80, 64)
    assert_passes_equal(g, r)
    assert g.normal.dtype == np.float32 and g.normal.shape == (64, 80, 3)
    length = np.linalg.norm(g.normal[g.mask].astype(np.float64), axis=1)
    assert np.abs(length - 1).max() < 1e-6
    assert (g.normal[~g.mask] == 0).all() and (g.texcoord[~g.mask] == 0).all()


def test_normal_is_eye_space():
    # a plane facing +z seen from +z: its eye-space normal points at the eye (0, 0, 1)
    scene = Scene(objects=(Object(primitives.plane(1), rotate=(90, 0, 0)),), lights=(Light(position=(0, 0, 5)),),
                  camera=Camera(eye=(0, 0, 3)), width=16, height=16)
    for f in both(scene, 16, 16, passes=("normal", "texcoord")):
        n = f.normal[f.mask]
        assert f.mask.sum() > 50 and np.allclose(n, [0, 0, 1], atol=1e-6)
        assert f.object_id is None and f.face_id is None


def test_passes_change_no_colour_and_compile_only_when_asked():
    from glpipe.gl.renderer import _program  # noqa: F401  (the GL path is importable)
    from glpipe.gl.shaders import load_shader
    from glpipe.scene.blending import per_fragment
    scenes = [glpipe.load_scene(p) for p in sorted(glob.glob(str(ROOT / "examples" / "*.toml")))]
    # passes are refused for blended and cut-out objects (tests/test_blending.py::test_refusals)
    for scene in [s for s in scenes if not any(per_fragment(o) for o in s.objects)][:6]:
        plain, with_passes = glpipe.render(scene, 64, 48), glpipe.render(scene, 64, 48, passes=PASSES)
        assert np.array_equal(plain.color, with_passes.color) and np.array_equal(plain.depth, with_passes.depth)
        assert plain.object_id is None and plain.normal is None
    assert "PASSES 1" not in load_shader("phong.frag", defines={"INTERP": "smooth"}).text


def test_mask():
    scene = overlapping_scene()
    g = glpipe.render(scene, 96, 80, passes=("object_id",))
    plain = glpipe.render(scene, 96, 80)
    assert plain.mask.dtype == bool
    assert np.array_equal(plain.mask, plain.color[..., 3] > 0)
    assert np.array_equal(g.mask, g.object_id >= 0) and np.array_equal(g.mask, plain.mask)
    for backend in ("gl", "reference"):        # depth-only frames have no colour: depth < 1
        d = glpipe.render(scene, 96, 80, backend=backend, depth_only=True)
        assert not (d.color[..., 3] > 0).any() and np.array_equal(d.mask, plain.mask)


def test_bad_passes_are_refused():
    scene = overlapping_scene()
    with pytest.raises(UsageError, match="unknown pass 'colour'.*object_id, face_id, normal, texcoord"):
        glpipe.render(scene, 8, 8, passes=("colour",))
    for backend in ("gl", "reference"):
        with pytest.raises(UsageError, match="depth_only"):
            glpipe.render(scene, 8, 8, backend=backend, depth_only=True, passes=("face_id",))


def test_depth_save_round_trip(tmp_path):
    f = glpipe.render(overlapping_scene(), 96, 80, passes=("object_id", "normal"))
    f.save(tmp_path / "d.npy", "depth")
    back = np.load(tmp_path / "d.npy")
    assert back.dtype == np.float32 and np.array_equal(back, f.depth)
    f.save(tmp_path / "d.png", "depth")
    with Image.open(tmp_path / "d.png") as im:
        assert im.format == "PNG" and im.mode == "I;16" and im.size == (96, 80)
        raw = np.asarray(im)
    assert np.array_equal(raw, np.rint(f.depth.astype(np.float64) * DEPTH_PNG_MAX))
    assert raw[~f.mask].min() == DEPTH_PNG_MAX and raw[f.mask].max() < DEPTH_PNG_MAX
    assert np.abs(load_depth_png(tmp_path / "d.png") - f.depth).max() <= 0.5 / DEPTH_PNG_MAX + 1e-9
    for p in ("object_id", "normal"):
        f.save(tmp_path / f"{p}.npy", p)
        assert np.array_equal(np.load(tmp_path / f"{p}.npy"), getattr(f, p))
    with pytest.raises(glpipe.GlpipeError, match=r"no face_id pass; render it with passes=\('face_id',\)"):
        f.save(tmp_path / "face.npy", "face_id")
    with pytest.raises(glpipe.GlpipeError, match=r"object_id pass is written as \.npy"):
        f.save(tmp_path / "ids.png", "object_id")
    with pytest.raises(glpipe.GlpipeError, match=r"depth is written as \.png \(16-bit\) or \.npy"):
        f.save(tmp_path / "d.jpg", "depth")
    f.save(tmp_path / "c.png")                       # the colour, as before
    assert np.array_equal(np.asarray(Image.open(tmp_path / "c.png")), f.color)


def test_to_pil_and_repr_png():
    f = glpipe.render(overlapping_scene(), 40, 30, backend="reference")
    im = f.to_pil()
    assert im.mode == "RGBA" and im.size == (40, 30) and np.array_equal(np.asarray(im), f.color)
    png = f._repr_png_()
    assert isinstance(png, bytes) and png.startswith(b"\x89PNG\r\n\x1a\n")
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(png))), f.color)


def test_cli_passes_write_files_beside_the_image(tmp_path):
    out = tmp_path / "out.png"
    cmd = [sys.executable, "-m", "glpipe", "render", str(ROOT / "examples" / "shading_models.toml"), "-o",
           str(out), "--size", "48x32", "--backend", "reference", "--passes", "object_id,face_id,normal,depth"]
    run = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["out.depth.npy", "out.depth.png", "out.face_id.npy", "out.normal.npy", "out.object_id.npy",
                     "out.png"]
    f = glpipe.render(glpipe.load_scene(ROOT / "examples" / "shading_models.toml"), 48, 32, backend="reference",
                      passes=("object_id", "face_id", "normal"))
    assert np.array_equal(np.load(tmp_path / "out.object_id.npy"), f.object_id)
    assert np.array_equal(np.load(tmp_path / "out.normal.npy"), f.normal)
    assert np.array_equal(np.load(tmp_path / "out.depth.npy"), f.depth)
    bad = subprocess.run(cmd[:-1] + ["normals"], capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode == 2 and "unknown pass 'normals'" in bad.stderr


@pytest.mark.parametrize("backend", ["gl", "reference"])
def test_passes_of_an_antialiased_render_are_the_single_sample_ones(backend, request):
    """Passes are never anti-aliased: with samples=4 the colour is the resolved MSAA image and
    the passes are those of the single-sample render; the backends' own renderers take the same
    RenderRequest and give the same frame."""
    if backend == "gl":
        request.getfixturevalue("gl_context")
    scene = glpipe.load_scene(ROOT / "examples" / "interpenetrating.toml")
    aa = glpipe.render(scene, 48, 40, backend=backend, samples=4, passes=("object_id", "normal"))
    msaa = glpipe.render(scene, 48, 40, backend=backend, samples=4)
    single = glpipe.render(scene, 48, 40, backend=backend, passes=("object_id", "normal"))
    assert np.array_equal(aa.color, msaa.color) and not np.array_equal(aa.color, single.color)
    assert np.array_equal(aa.object_id, single.object_id)
    assert np.array_equal(aa.normal, single.normal)
    if backend == "gl":
        from glpipe.gl.renderer import render as own
    else:
        from glpipe.reference.render import render as own
    direct = own(scene, 48, 40, samples=4, passes=("object_id", "normal"))
    for name in ("color", "depth", "object_id", "normal"):
        assert np.array_equal(getattr(direct, name), getattr(aa, name)), name


def test_passes_of_a_vertex_coloured_mesh(gl_context):
    """The pass columns and the colour columns travel side by side (both compiled in):
    the colour is the one without passes, and the passes agree between the backends."""
    base = primitives.sphere(24, 12)
    mesh = dataclasses.replace(base, colors=((base.positions + 1) / 2).astype(np.float32))
    for shading in ("flat", "gouraud", "phong"):
        scene = Scene(objects=(Object(mesh, shading=shading),), lights=(Light(position=(2, 3, 4)),),
                      camera=Camera(eye=(0, 0.5, 3)))
        gl, ref = both(scene, 48, 40, passes=("object_id", "face_id", "normal"))
        plain = glpipe.render(scene, 48, 40)
        assert np.array_equal(gl.color, plain.color), shading
        assert glpipe.compare(gl, ref), shading
        for name in ("object_id", "face_id", "normal"):
            assert np.array_equal(getattr(gl, name), getattr(ref, name)), (shading, name)


def test_only_the_asked_passes_are_attached_cleared_and_read(gl_context):
    """A render attaches, clears and reads back only the passes asked: texcoord alone is one
    extra attachment (not the four up to it), the normal no object id beside it; the values are
    those of the render with all four, and the normal is unit length with no id to mask it."""
    scene = overlapping_scene()
    full = glpipe.render(scene, 96, 80, passes=PASSES)
    # each pass's attachments' bytes per pixel: the normal as three R32F planes (no 16-byte
    # texel, which llvmpipe clears pixel by pixel)
    sizes = {"object_id": [4], "face_id": [4], "normal": [4, 4, 4], "texcoord": [8]}
    for asked in (("texcoord",), ("normal",), ("face_id", "texcoord"), ("object_id",), PASSES):
        f = glpipe.render(scene, 96, 80, passes=asked)
        (fbo,) = [f for k, f in gl_context.framebuffers.items() if "passes" in k]
        # the colour, then the asked passes' attachments and no others
        got = sorted(a.components * 4 for a in fbo.color_attachments[1:])
        assert got == sorted(n for p in asked for n in sizes[p]), asked
        for name in PASSES:
            got = getattr(f, name)
            assert (got is None) == (name not in asked), (asked, name)
            if got is not None:
                assert np.array_equal(got, getattr(full, name)), (asked, name)
        assert np.array_equal(f.color, full.color) and np.array_equal(f.depth, full.depth), asked


def test_a_shader_copy_writing_the_normal_unnormalised_is_refused(tmp_path, gl_context):
    """The shaders write the normal pass unit length (pass_unit_normal, the arithmetic of
    glpipe.frame.unit_normals); a copy exported before that writes it as interpolated, which
    would come back unnormalised, unlike the reference's: a ShaderError names the file and what
    to copy, and the copy's other passes still draw."""
    import shutil
    from glpipe.errors import ShaderError
    from glpipe.gl.shaders import packaged_shader_dir
    old = tmp_path / "old-shaders"
    shutil.copytree(packaged_shader_dir(), old)
    for f in old.glob("*.frag"):
        text = f.read_text()
        assert "pass_unit_normal(" in text
        f.write_text(text.replace("unit_normal = pass_unit_normal(", "unit_normal = (")
                     .replace("vec3 pass_unit_normal(vec3 v)", "vec3 unused_unit_normal(vec3 v)"))
    scene = overlapping_scene()
    with pytest.raises(ShaderError, match=r"phong\.frag: the normal pass .* pass_unit_normal") as e:
        glpipe.render(scene, 48, 40, passes=("normal",), shaders=old)
    assert "glpipe shaders export" in str(e.value)
    f = glpipe.render(scene, 48, 40, passes=("object_id", "texcoord"), shaders=old)
    g = glpipe.render(scene, 48, 40, passes=("object_id", "texcoord"))
    assert np.array_equal(f.object_id, g.object_id) and np.array_equal(f.texcoord, g.texcoord)


def test_renders_alternating_plain_and_passes_keep_their_framebuffers(gl_context):
    """At one size the plain framebuffer, the multisample one and one passes framebuffer stay
    (a colour, then a mask of the same view; samples=4 with passes draws both each frame): no
    framebuffer is made again while they alternate. Another size, or other passes, replace them."""
    scene = overlapping_scene()

    def held():
        return {k: id(f) for k, f in gl_context.framebuffers.items()}
    glpipe.render(scene, 96, 80, passes=("object_id",), samples=4)
    glpipe.render(scene, 96, 80)
    kept = held()
    assert len(kept) >= 3 and any("passes" in k for k in kept), kept
    for _ in range(2):
        glpipe.render(scene, 96, 80, passes=("object_id",), samples=4)
        glpipe.render(scene, 96, 80, passes=("object_id",))
        glpipe.render(scene, 96, 80)
        assert held() == kept
    glpipe.render(scene, 96, 80, passes=("normal",))
    assert sum("passes" in k for k in held()) == 1             # one passes framebuffer at a time
    glpipe.render(scene, 48, 40)
    assert list(held()) == [(48, 40)]                           # one size at a time
