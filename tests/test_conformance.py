"""Conformance mode: every pixel within what the GL specification allows, on other
rasterizers standing in for other drivers, and mutations of a correct frame caught."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe import Camera, Light, Material, Mesh, Object, Scene, MATERIAL_PRESETS, primitives
from glpipe.reference import conformance as model
from glpipe.testing import conformance

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
SIZE = 64


def soup_scene(seed: int, two_sided: bool = False, shading: str = "phong") -> Scene:
    """Random lit triangles around the eye: crossing the near plane, slivers, and pairs at
    nearly equal depth (each triangle's copy nudged by 1e-6 along z)."""
    rng = np.random.default_rng(seed)
    n = 60
    centres = rng.uniform(-2.0, 2.0, (n, 1, 3)) + np.array([0, 0, -2.5])
    pos = centres + rng.normal(scale=0.7, size=(n, 3, 3))
    pos[:6, 2] = pos[:6, 0] + rng.normal(scale=1e-3, size=(6, 3))        # slivers
    ties = pos[n - 10:].copy()
    ties[:, :, 2] += 1e-6
    pos = np.concatenate([pos, ties])
    nrm = rng.normal(size=(len(pos) * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(len(pos) * 3).reshape(-1, 3)
    mesh = Mesh(pos.reshape(-1, 3), nrm, idx, idx, closed=False, name="soup")
    return Scene(objects=(Object(mesh, MATERIAL_PRESETS["shiny"], shading=shading, cull="none",
                                 two_sided=two_sided),),
                 lights=(Light(position=(1.0, 2.0, 1.0), diffuse=(1, 1, 1), specular=(1, 1, 1),
                               ambient=(0.1, 0.1, 0.1)),),
                 camera=Camera(eye=(0, 0, 0), target=(0, 0, -1), near=0.6, far=8.0), name=f"soup{seed}")


def light_at_vertex_cube() -> Scene:
    """A Phong cube with a light exactly on one of its corners: the light lies in the planes
    of the three faces around it, lambert is ~0 there and the specular gate a knife edge."""
    # a broad highlight (shininess 2), so the gated specular term is large where it flips
    material = Material(ambient=(0.2, 0.2, 0.2), diffuse=(0.6, 0.3, 0.2), specular=(1, 1, 1), shininess=2.0)
    return Scene(objects=(Object(primitives.cube(), material, shading="phong"),),
                 lights=(Light(position=(1.0, 1.0, 1.0), diffuse=(1, 1, 1), specular=(1, 1, 1),
                               ambient=(0.1, 0.1, 0.1)),),
                 camera=Camera(eye=(3.0, 2.5, 4.0), target=(0, 0, 0)), name="light_at_vertex_cube")


def cases():
    """(name, scene) of every check: the examples, soups and the knife-edge cube."""
    out = [(p.stem, glpipe.load_scene(p)) for p in EXAMPLES]
    out += [(f"soup{s}", soup_scene(s)) for s in (1, 2, 3)]
    out += [("soup_gouraud", soup_scene(4, shading="gouraud")), ("light_at_vertex_cube", light_at_vertex_cube())]
    return out


def violations_per_case() -> dict:
    """{case: [violations, renderer, summary, driver-defect pixels]} for this process's GL
    driver (run in a subprocess)."""
    report = {}
    for name, scene in cases():
        frame = glpipe.render(scene, SIZE, SIZE)
        result = glpipe.compare(frame, scene, mode="conformance")
        report[name] = [result.violations, frame.renderer, result.summary(), result.defects]
    return report


def softpipe_vase(out_dir) -> dict:
    """Run in the softpipe process: the vase frame saved (out_dir/vase.npz) for the tests
    in this one, and `glpipe check` on it in both modes: {mode: [exit status, output]}."""
    import contextlib
    import io
    from glpipe.tools.cli import main
    frame = glpipe.render(glpipe.load_scene(ROOT / "examples" / "vase_obj.toml"), SIZE, SIZE)
    np.savez(Path(out_dir) / "vase.npz", color=frame.color, depth=frame.depth, renderer=frame.renderer)
    out = {}
    for mode in ("conformance", "exact"):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = main(["check", str(ROOT / "examples" / "vase_obj.toml"), "--size", f"{SIZE}x{SIZE}",
                       "--mode", mode, "--diff", str(Path(out_dir) / f"vase-{mode}.diff.png")])
        out[mode] = [rc, buf.getvalue()]
    return out


# --- llvmpipe in this process (the default driver) --------------------------------------

@pytest.mark.parametrize("name, scene", cases(), ids=[c[0] for c in cases()])
def test_llvmpipe_conforms(name, scene, gl_context):
    frame = glpipe.render(scene, SIZE, SIZE)
    result = glpipe.compare(frame, scene)          # b a Scene: conformance mode
    assert result, result.summary()


# --- other rasterizers: one process each (the GL context is per process) -----------------

DRIVERS = {"llvmpipe-128": {"LP_NATIVE_VECTOR_WIDTH": "128"},
           "llvmpipe-sse4.1": {"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1"},
           "softpipe": {"GALLIUM_DRIVER": "softpipe"},
           "osmesa": {"GLPIPE_BACKEND": "osmesa"}}
# softpipe lights front faces of two-sided Phong objects as back faces (vase_obj): a driver
# defect registered in glpipe.reference.conformance.DRIVER_DEFECTS, so its pixels are reported
# as the driver's and every case must still show 0 violations.


@pytest.fixture(scope="module")
def softpipe_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("softpipe")


@pytest.fixture(scope="module")
def driver_reports(gl_context, softpipe_dir):
    out = {}
    for driver, env in DRIVERS.items():
        extra = (" print('VASE' + json.dumps(t.softpipe_vase(%r)));" % str(softpipe_dir)
                 if driver == "softpipe" else "")
        code = ("import json, sys; sys.path.insert(0, %r); import test_conformance as t; "
                "print('REPORT' + json.dumps(t.violations_per_case()));" % str(ROOT / "tests")) + extra
        proc = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env, "PYTHONPATH": str(ROOT)},
                              capture_output=True, text=True, timeout=600, cwd=ROOT)
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("REPORT")]
        if proc.returncode or not line:
            pytest.fail(f"{driver}: {proc.stderr[-2000:]}")
        out[driver] = json.loads(line[0][len("REPORT"):])
        vase = [ln for ln in proc.stdout.splitlines() if ln.startswith("VASE")]
        if vase:
            out["softpipe vase cli"] = json.loads(vase[0][len("VASE"):])
    return out


@pytest.mark.parametrize("driver", list(DRIVERS))
def test_other_drivers_conform(driver, driver_reports):
    report = driver_reports[driver]
    failing = {k: v for k, v in report.items() if v[0]}
    assert not failing, "\n".join(v[2] for v in failing.values())
    defective = {k: v[3] for k, v in report.items() if v[3]}
    # only softpipe's facing defect is registered, and only vase_obj has a two-sided Phong object
    assert defective.keys() == ({"vase_obj"} if driver == "softpipe" else set()), defective
    renderers = {v[1] for v in report.values()}
    if driver == "softpipe":
        assert renderers == {"softpipe"}
    if driver == "llvmpipe-128":
        assert all("128 bits" in r for r in renderers)


def test_softpipe_two_sided_defect_is_reported(driver_reports):
    """vase_obj on softpipe: 0 violations, its two-sided front faces reported as the driver's
    defect with the reason naming Mesa's function (and gone when Mesa fixes it: then the
    registration can go too)."""
    violations, renderer, summary, defects = driver_reports["softpipe"]["vase_obj"]
    assert violations == 0 and defects > 500, summary
    assert "driver defect: softpipe reads gl_FrontFacing" in summary
    assert "nir_to_tgsi.c, ntt_setup_inputs()" in summary and "specification requires" in summary


@pytest.mark.parametrize("mode", ["conformance", "exact"])
def test_cli_check_reports_the_softpipe_defect(mode, driver_reports):
    """`glpipe check` in both modes on softpipe: passes, and says which pixels are the driver's."""
    rc, text = driver_reports["softpipe vase cli"][mode]
    assert rc == 0, text
    assert "pixels show a known driver defect" in text and "ntt_setup_inputs()" in text, text


def _softpipe_vase(softpipe_dir):
    data = np.load(softpipe_dir / "vase.npz")
    assert str(data["renderer"]) == "softpipe"
    return glpipe.Frame(color=data["color"], depth=data["depth"], backend="egl", renderer="softpipe")


def test_softpipe_defect_hides_no_other_error(driver_reports, softpipe_dir):
    """+3/255 on a pixel the defect does not explain (the Gouraud floor), and on a defect
    pixel (beyond what the defect makes there): each a violation, in both modes."""
    scene = glpipe.load_scene(ROOT / "examples" / "vase_obj.toml")
    frame = _softpipe_vase(softpipe_dir)
    allowed = conformance.allowed_for(scene, frame)
    clean = conformance.check(frame, allowed)
    assert clean and clean.defects > 500
    ref = _ref(scene)
    assert glpipe.compare(frame, ref, mode="exact", scene=scene)
    assert not glpipe.compare(frame, ref, mode="exact")        # without the scene no defect is known
    floor = _ref(dataclasses.replace(scene, objects=scene.objects[1:])).color[..., 3] > 0
    ids = glpipe.render(scene, SIZE, SIZE, backend="reference", passes=("object_id",)).object_id
    ys, xs = np.nonzero(floor & (ids == 1) & ~clean.mismatch)
    dy, dx = np.nonzero(conformance.driver_defects(frame, allowed)[0])
    for y, x in ((ys[len(ys) // 2], xs[len(xs) // 2]), (dy[len(dy) // 2], dx[len(dx) // 2])):
        color = frame.color.copy()
        color[y, x, :3] = np.where(color[y, x, :3] > 127, color[y, x, :3] - 3, color[y, x, :3] + 3)
        bad = _with_color(frame, color)
        result = conformance.check(bad, allowed)
        assert not result and result.mismatch[y, x] and result.violations == 1, result.summary()
        exact = glpipe.compare(bad, ref, mode="exact", scene=scene)
        assert not exact and exact.mismatch[y, x], exact.summary()


def test_correct_frame_shows_no_softpipe_defect(gl_context):
    """llvmpipe's vase, labelled softpipe: the defect's predicate finds nothing to explain (it
    marks only pixels outside what the specification allows)."""
    scene = glpipe.load_scene(ROOT / "examples" / "vase_obj.toml")
    frame = glpipe.render(scene, SIZE, SIZE)
    result = conformance.check(dataclasses.replace(frame, renderer="softpipe"), scene)
    assert result and result.defects == 0
    spec = conformance.allowed_for(scene, frame)
    assert not model.DRIVER_DEFECTS[0].predicate(dataclasses.replace(frame, renderer="softpipe"), spec).any()
    # the defect's own set does differ from the specification's on the vase's front faces
    back = model.allowed(scene, SIZE, SIZE, lit_as_back=True)
    assert model.outside(frame, back)["color"].sum() > 500


# --- mutations of a correct frame must fail ------------------------------------------------

def _ref(scene):
    return glpipe.render(scene, SIZE, SIZE, backend="reference")


def _with_color(frame, color):
    return dataclasses.replace(frame, color=color)


def test_reference_frames_conform():
    """The reference's own render is one a conformant driver may make."""
    for name in ("barn", "checker_floor", "interpenetrating", "barn_textured"):
        scene = glpipe.load_scene(ROOT / "examples" / f"{name}.toml")
        assert glpipe.compare(_ref(scene), scene), name


def test_one_pixel_shift_fails():
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    frame = _ref(scene)
    shifted = dataclasses.replace(frame, color=np.roll(frame.color, 1, axis=1), depth=np.roll(frame.depth, 1, axis=1))
    result = glpipe.compare(shifted, scene)
    assert not result and result.coverage_violations > 0


def test_two_steps_on_a_flat_region_fail():
    scene = glpipe.load_scene(ROOT / "examples" / "barn.toml")
    allowed = conformance.allowed_for(scene, width=SIZE, height=SIZE)
    frame = _ref(scene)
    narrow = ((allowed.color_hi.astype(int) - allowed.color_lo).max(axis=2) <= 1) & (allowed.coverage == model.COVERED)
    ys, xs = np.nonzero(narrow)
    y, x = ys[len(ys) // 2], xs[len(xs) // 2]
    color = frame.color.copy()
    block = (slice(y - 1, y + 2), slice(x - 1, x + 2), slice(0, 3))
    assert narrow[block[:2]].all()
    color[block] = np.minimum(color[block].astype(int) + 2, 255)
    result = conformance.check(_with_color(frame, color), allowed)
    assert not result and result.color_violations == 9
    assert "outside [" in result.summary() and "by 2" in result.summary()


def test_missing_triangle_fails():
    scene = glpipe.load_scene(ROOT / "examples" / "sphere_30_45_25.toml")
    obj = scene.objects[0]
    allowed = conformance.allowed_for(scene, width=SIZE, height=SIZE)
    m = obj.mesh
    # the face nearest the view's centre, dropped
    frame = _ref(scene)
    keep = np.ones(m.n_faces, bool)
    centre = glpipe.render(scene, SIZE, SIZE, backend="reference", passes=("face_id",)).face_id[SIZE // 2, SIZE // 2]
    keep[centre] = False
    mesh = Mesh(m.positions, m.normals, m.face_positions[keep], m.face_normals[keep], closed=False, name="holed")
    holed = dataclasses.replace(scene, objects=(dataclasses.replace(obj, mesh=mesh),) + tuple(scene.objects[1:]))
    result = conformance.check(_ref(holed), allowed)
    assert conformance.check(frame, allowed)
    assert not result


def test_depth_winner_swapped_fails():
    """Where two objects overlap, the farther one's fragment shown (and its depth), at the
    pixels whose depths are not within each other's intervals."""
    scene = glpipe.load_scene(ROOT / "examples" / "interpenetrating.toml")
    assert len(scene.objects) >= 2
    allowed = conformance.allowed_for(scene, width=SIZE, height=SIZE)
    a, b = (_ref(dataclasses.replace(scene, objects=(o,))) for o in scene.objects[:2])
    both = (a.depth < 1) & (b.depth < 1)
    far_is_b = b.depth > a.depth
    color = np.where((both & far_is_b)[..., None], b.color, np.where(both[..., None], a.color, _ref(scene).color))
    depth = np.where(both, np.maximum(a.depth, b.depth), _ref(scene).depth)
    separated = both & (np.maximum(a.depth, b.depth) > allowed.depth_hi + 1e-6)
    assert separated.sum() > 20
    result = conformance.check(dataclasses.replace(a, color=color, depth=depth), allowed)
    assert not result and result.mismatch[separated].all()


def test_wrong_texel_fails():
    scene = glpipe.load_scene(ROOT / "examples" / "barn_textured.toml")
    allowed = conformance.allowed_for(scene, width=SIZE, height=SIZE)
    objs = []
    for o in scene.objects:
        texs = tuple(dataclasses.replace(t, image=np.roll(t.image, 1, axis=1)) if t.image is not None else t
                     for t in o.textures)
        objs.append(dataclasses.replace(o, textures=texs))
    wrong = dataclasses.replace(scene, objects=tuple(objs))
    assert any(o.textures for o in scene.objects)
    result = conformance.check(_ref(wrong), allowed)
    assert not result and result.color_violations > 10


def test_wrong_light_colour_fails():
    scene = glpipe.load_scene(ROOT / "examples" / "torus_spot.toml")
    allowed = conformance.allowed_for(scene, width=SIZE, height=SIZE)
    lights = tuple(dataclasses.replace(L, diffuse=tuple(np.array(L.diffuse) * 0.97)) for L in scene.lights)
    result = conformance.check(_ref(dataclasses.replace(scene, lights=lights)), allowed)
    assert not result and result.color_violations > 10


# --- the model's tightness and its knife edges ---------------------------------------------

def test_light_at_vertex_gate_is_free():
    """Both outcomes of the specular gate are allowed where the light lies in a face's plane."""
    allowed = model.allowed(light_at_vertex_cube(), SIZE, SIZE)
    gate = (allowed.reason & model.LIGHT_GATE) > 0
    assert gate.sum() > 20
    assert (allowed.color_hi.astype(int) - allowed.color_lo)[gate].max() > 20


def test_either_pixels_only_along_edges():
    """A "may be either" pixel has its centre within the snapping band of an edge: at 8
    sub-pixel bits, never more than one pixel wide across an edge."""
    for name in ("sphere_30_45_25", "interpenetrating", "red_in_green"):
        allowed = model.allowed(glpipe.load_scene(ROOT / "examples" / f"{name}.toml"), SIZE, SIZE)
        either = allowed.coverage == model.EITHER
        assert ((allowed.reason[either] & model.EDGE) > 0).all()
        # no 2x2 block of "either" pixels: the band is narrower than a pixel
        blocks = either[1:, 1:] & either[:-1, 1:] & either[1:, :-1] & either[:-1, :-1]
        assert not blocks.any(), name


def test_rounding_tie_allows_both_neighbours():
    lo, hi = model.to_8bit_interval(np.array([76.5 / 255, 0.3]), np.array([76.5 / 255, 0.3]))
    assert list(lo) == [76, 76] and list(hi) == [77, 77]


def test_subpixel_bits_below_the_minimum_are_refused():
    with pytest.raises(glpipe.UsageError, match="GL minimum of 4"):
        model.allowed(light_at_vertex_cube(), 8, 8, subpixel_bits=3)


# --- the interface ---------------------------------------------------------------------

def test_default_mode_follows_the_renderer():
    frame = _ref(light_at_vertex_cube())
    assert conformance.default_mode(frame) == "exact"
    assert conformance.default_mode(dataclasses.replace(frame, renderer="NVIDIA GeForce RTX 4090")) == "conformance"
    assert glpipe.compare(frame, frame)                 # exact for the reference
    other = dataclasses.replace(frame, renderer="AMD Radeon")
    with pytest.raises(glpipe.UsageError, match="pass the scene"):
        glpipe.compare(other, frame)
    with pytest.raises(glpipe.UsageError, match="unknown comparison mode"):
        glpipe.compare(frame, frame, mode="fuzzy")


def test_cli_check_mode_conformance(tmp_path, gl_context):
    from glpipe.tools.cli import main
    diff = tmp_path / "d.png"
    rc = main(["check", str(ROOT / "examples" / "checker_floor.toml"), "--size", "64x64", "--mode",
               "conformance", "--diff", str(diff)])
    assert rc == 0 and diff.exists()


@pytest.mark.parametrize("name", ["barn_textured", "vase_obj"])
def test_full_size_shared_edges_conform(name, gl_context):
    """At the examples' own sizes: a pixel in the band of a crease (barn_textured: the two
    faces' depths differ) may show the farther face of the pair, and an edge both of whose
    triangles lie on one side (vase_obj) covers nothing beyond it for sure."""
    scene = glpipe.load_scene(ROOT / "examples" / f"{name}.toml")
    result = glpipe.compare(glpipe.render(scene), scene)
    assert result, result.summary()


def test_watch_and_batch_compare_on_softpipe(tmp_path):
    """`glpipe watch` and `glpipe batch --backend both` compare in exact mode on any driver
    (they refused every render on softpipe: compare() defaulted to conformance mode, which
    needs the scene), the vase's defect pixels reported, not counted."""
    code = ("import sys; from glpipe.tools.cli import main; "
            "sys.exit(main(sys.argv[1:3] + ['-o', sys.argv[3], '--size', '32x32'] + sys.argv[4:]))")
    vase = str(ROOT / "examples" / "vase_obj.toml")
    env = {**os.environ, "GALLIUM_DRIVER": "softpipe", "PYTHONPATH": str(ROOT)}
    expect = {"watch": "pixels a known driver defect, not counted", "batch": "ok     vase_obj"}
    for argv in (["watch", vase, str(tmp_path / "w.png"), "--once"],
                 ["batch", vase, str(tmp_path / "b"), "--backend", "both", "--jobs", "1"]):
        proc = subprocess.run([sys.executable, "-c", code, *argv], env=env, capture_output=True, text=True,
                              timeout=300, cwd=tmp_path)
        assert proc.returncode == 0 and expect[argv[0]] in proc.stdout, proc.stdout + proc.stderr
