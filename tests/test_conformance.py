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


PASSES = ("object_id", "face_id")


def blends(scene) -> bool:
    """Whether the scene has blended or cut-out objects: no passes there (refused), and
    conformance mode models cut-outs single-sample only (tests/test_blending.py)."""
    from glpipe.scene.blending import per_fragment
    return any(per_fragment(o) for o in scene.objects)


def violations_per_case() -> dict:
    """{case: [violations, renderer, summary]} for this process's GL driver (run in a
    subprocess), each frame with the id passes; "<case>@4x" with 4 samples where the driver
    multisamples (softpipe does not: GL_MAX_SAMPLES 1)."""
    from glpipe.gl.context import get_context
    report = {}
    for name, scene in cases():
        for key, options in ((name + "+ids", {"passes": PASSES}), (name + "@4x", {"samples": 4, "passes": PASSES}),
                             (name, {})):
            if options.get("samples", 1) > get_context().ctx.max_samples:
                continue
            if options and blends(scene):
                continue
            if not options and name + "+ids" in report and not report[name + "+ids"][3]:
                report[name] = report[name + "+ids"]     # the colour was checked with the ids
                continue
            frame = glpipe.render(scene, SIZE, SIZE, **options)
            result = glpipe.compare(frame, scene, mode="conformance")
            report[key] = [result.violations, frame.renderer, result.summary(), result.defects]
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
    frame = glpipe.render(scene, SIZE, SIZE, passes=() if blends(scene) else PASSES)
    result = glpipe.compare(frame, scene)          # b a Scene: conformance mode
    assert result, result.summary()
    assert result.subpixel_bits == frame.subpixel_bits == gl_context.ctx.info["GL_SUBPIXEL_BITS"]


@pytest.mark.parametrize("name, scene", cases(), ids=[c[0] for c in cases()])
def test_llvmpipe_msaa_conforms(name, scene, gl_context):
    """4x MSAA: per-sample coverage and depth at the standard positions, the resolved colour
    and alpha (the covered fraction), and the single-sample passes beside them; blended
    layers per sample, then resolved (no passes there); a scene with opaque cut-out objects is
    refused, saying why."""
    from glpipe.scene.blending import per_fragment
    if any(per_fragment(o) and not o.blended for o in scene.objects):
        with pytest.raises(glpipe.errors.UsageError, match="does not model blending with multisampled cut-out"):
            glpipe.compare(glpipe.render(scene, SIZE, SIZE, samples=4), scene)
        return
    frame = glpipe.render(scene, SIZE, SIZE, samples=4, passes=() if blends(scene) else PASSES)
    result = glpipe.compare(frame, scene)
    assert frame.samples == result.samples == 4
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
    defective = {k: v[3] for k, v in report.items() if v[3] and not k.endswith("+ids")}
    # softpipe's facing defect: only vase_obj has a two-sided Phong object (its id-pass frames,
    # empty on softpipe, are the other defect, checked below)
    assert defective.keys() == ({"vase_obj"} if driver == "softpipe" else set()), defective
    renderers = {v[1] for v in report.values()}
    multisampled = [k for k in report if k.endswith("@4x")]
    plain = sum(not blends(scene) for _, scene in cases())      # blending: single-sample, no passes
    assert len(multisampled) == (0 if driver == "softpipe" else plain)
    # softpipe draws nothing with the id passes (gl_PrimitiveID): reported as its defect
    ids = [v for k, v in report.items() if k.endswith("+ids")]
    assert len(ids) == plain
    assert all(v[3] > 0 for v in ids) if driver == "softpipe" else not any(v[3] for v in ids)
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


@pytest.mark.parametrize("bits", [4, 8])
def test_either_pixels_only_along_edges(bits):
    """A "may be either" pixel has its centre within the snapping band of an edge: within
    1 px of a projected edge and never two pixels wide across it (``Allowed.widths``), at
    the minimum 4 sub-pixel bits as at 8."""
    for path in EXAMPLES:
        allowed = model.allowed(glpipe.load_scene(path), SIZE, SIZE, subpixel_bits=bits)
        either = allowed.coverage == model.EITHER
        assert ((allowed.reason[either] & model.EDGE) > 0).all()
        w = allowed.widths()
        assert w["edges_ok"] and w["either_off_edge"] == 0 and w["either_runs"] == 0, (path.stem, w)
        if bits == 8:
            # no 2x2 block of "either" pixels at all; at 4 bits two distinct edges a pixel
            # apart (interpolation: two at x = 31.52 and 32.52) make two 1-px bands side by
            # side, which the per-edge run count above tells apart from one 2-px band
            blocks = either[1:, 1:] & either[:-1, 1:] & either[1:, :-1] & either[:-1, :-1]
            assert not blocks.any(), path.stem


def test_either_run_and_off_edge_pixels_are_counted():
    """The edge checks of ``widths`` can fail: a second "may be either" pixel beside one,
    across its edge, is a run; one in the middle of a face is off every edge."""
    allowed = model.allowed(glpipe.load_scene(ROOT / "examples" / "red_in_green.toml"), SIZE, SIZE, 8)
    ys, xs = np.nonzero(allowed.coverage == model.EITHER)
    y, x = ys[0], xs[0]
    dx, dy = (1, 0) if allowed.edge_crossing[y, x] == 1 else (0, 1)
    cov = allowed.coverage.copy()
    cov[y + dy, x + dx] = model.EITHER
    near = allowed.edge_nearest.copy()
    near[y + dy, x + dx] = near[y, x]
    crossing = allowed.edge_crossing.copy()
    crossing[y + dy, x + dx] = crossing[y, x]
    w = dataclasses.replace(allowed, coverage=cov, edge_nearest=near, edge_crossing=crossing).widths()
    assert w["either_runs"] >= 1 and not w["edges_ok"]
    allowed = model.allowed(glpipe.load_scene(ROOT / "examples" / "barn.toml"), SIZE, SIZE, 8)   # large faces
    inner = np.argwhere((allowed.coverage == model.COVERED) & (allowed.edge_distance > 1.5))[0]
    cov = allowed.coverage.copy()
    cov[tuple(inner)] = model.EITHER
    w = dataclasses.replace(allowed, coverage=cov).widths()
    assert w["either_off_edge"] == 1 and not w["edges_ok"]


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


# --- sub-pixel precision: the driver's own, the GL minimum where it is unknown -----------

def test_reference_frame_says_its_subpixel_bits():
    frame = _ref(light_at_vertex_cube())
    assert frame.subpixel_bits == 8 and frame.samples == 1


def test_unknown_driver_gets_the_minimum_and_a_4_bit_frame_passes():
    """A frame whose driver is unknown (a saved image) is checked at 4 sub-pixel bits, the
    GL minimum: a coverage a 4-bit rasterizer may give but an 8-bit one may not passes then,
    and fails at 8 (given, or the frame's own)."""
    scene = glpipe.load_scene(ROOT / "examples" / "sphere_30_45_25.toml")
    frame = _ref(scene)
    a4 = conformance.allowed_for(scene, frame, subpixel_bits=4)
    a8 = conformance.allowed_for(scene, frame, subpixel_bits=8)
    # pixels surely covered at 8 bits that the 4-bit band lets a driver leave empty
    only4 = (a4.coverage == model.EITHER) & (a8.coverage == model.COVERED)
    assert only4.sum() >= 3
    background = frame.color[a8.coverage == model.NOT_COVERED][0]
    color, depth = frame.color.copy(), frame.depth.copy()
    color[only4] = background
    depth[only4] = 1.0
    flipped = dataclasses.replace(frame, color=color, depth=depth, subpixel_bits=None)
    assert (color != frame.color).any()
    result = glpipe.compare(flipped, scene, mode="conformance")
    assert result and result.subpixel_bits == 4, result.summary()
    strict = glpipe.compare(flipped, scene, mode="conformance", subpixel_bits=8)
    assert not strict and strict.coverage_violations > 0
    assert not glpipe.compare(dataclasses.replace(flipped, subpixel_bits=8), scene)


def test_cli_check_subpixel_bits(tmp_path, gl_context, capsys):
    from glpipe.tools.cli import main
    rc = main(["check", str(ROOT / "examples" / "red_in_green.toml"), "--size", "32x32", "--mode",
               "conformance", "--subpixel-bits", "5", "--diff", str(tmp_path / "d.png")])
    assert rc == 0 and "5 sub-pixel bits" in capsys.readouterr().out
    rc = main(["check", str(ROOT / "examples" / "red_in_green.toml"), "--size", "32x32", "--mode",
               "conformance", "--diff", str(tmp_path / "d.png")])
    assert rc == 0 and f"{gl_context.ctx.info['GL_SUBPIXEL_BITS']} sub-pixel bits" in capsys.readouterr().out


def test_plugin_subpixel_bits_setting_is_checked():
    from glpipe.testing import regression
    assert regression.validate_policy({"subpixel_bits": 6}, "t") == {"subpixel_bits": 6}
    with pytest.raises(glpipe.GlpipeError, match="at least 4"):
        regression.validate_policy({"subpixel_bits": 3}, "t")


# --- multisampling -----------------------------------------------------------------------

def _ref4(scene):
    return glpipe.render(scene, SIZE, SIZE, samples=4, backend="reference")


def test_msaa_one_pixel_shift_fails():
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    frame = _ref4(scene)
    assert glpipe.compare(frame, scene)
    shifted = dataclasses.replace(frame, color=np.roll(frame.color, 1, axis=1), depth=np.roll(frame.depth, 1, axis=1))
    result = glpipe.compare(shifted, scene)
    assert not result and result.coverage_violations > 0


def test_msaa_two_steps_on_a_flat_region_fail():
    scene = glpipe.load_scene(ROOT / "examples" / "barn.toml")
    frame = _ref4(scene)
    allowed = conformance.allowed_for(scene, frame)
    full = (allowed.sample_coverage == model.COVERED).all(axis=0)
    narrow = ((allowed.color_hi.astype(int) - allowed.color_lo).max(axis=2) <= 1) & full
    ys, xs = np.nonzero(narrow)
    y, x = ys[len(ys) // 2], xs[len(xs) // 2]
    color = frame.color.copy()
    color[y, x, :3] = np.minimum(color[y, x, :3].astype(int) + 2, 255)
    result = conformance.check(_with_color(frame, color), allowed)
    assert not result and result.color_violations == 1 and "by 2" in result.summary()


def test_msaa_alpha_is_the_covered_fraction():
    """An edge pixel's alpha says how many samples are covered: a fully covered one there
    (or one sample too few inside) is a coverage violation, reported with the interval."""
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    frame = _ref4(scene)
    allowed = conformance.allowed_for(scene, frame)
    assert allowed.alpha_lo is not None
    partial = np.argwhere((allowed.alpha_hi < 191) & (allowed.alpha_lo > 0))
    assert len(partial)
    y, x = partial[0]
    color = frame.color.copy()
    color[y, x, 3] = 255
    result = conformance.check(_with_color(frame, color), allowed)
    assert not result and result.coverage_violations == 1
    assert "covered fraction of 4 samples" in result.summary()


def test_msaa_sample_positions_are_modelled():
    """The standard positions are what llvmpipe uses: with the pattern mirrored, its frame's
    edge pixels have the wrong covered fractions."""
    scene = glpipe.load_scene(ROOT / "examples" / "sphere_30_45_25.toml")
    frame = glpipe.render(scene, SIZE, SIZE, samples=4, backend="reference")
    mirrored = [(x, 1 - y) for x, y in model.STANDARD_SAMPLE_POSITIONS[4]]
    assert glpipe.compare(frame, scene)
    assert not glpipe.compare(frame, scene, sample_positions=mirrored)
    assert glpipe.compare(frame, scene, resolve="hull")        # the looser resolve contains it


def test_gl_frame_carries_the_driver_sample_positions(gl_context):
    """llvmpipe's gl_SamplePosition reads the standard pattern the model assumes, and a
    frame's own positions are what its check uses."""
    scene = glpipe.load_scene(ROOT / "examples" / "sphere_30_45_25.toml")
    frame = glpipe.render(scene, SIZE, SIZE, samples=4)
    assert frame.sample_positions == model.STANDARD_SAMPLE_POSITIONS[4]
    assert glpipe.compare(frame, scene)
    mirrored = tuple((x, 1 - y) for x, y in frame.sample_positions)
    assert not glpipe.compare(dataclasses.replace(frame, sample_positions=mirrored), scene)


def test_msaa_frame_checked_against_its_own_sample_count():
    scene = glpipe.load_scene(ROOT / "examples" / "barn.toml")
    single = conformance.allowed_for(scene, width=SIZE, height=SIZE, samples=1)
    with pytest.raises(glpipe.UsageError, match="4 samples per pixel"):
        conformance.check(_ref4(scene), single)


# --- passes ------------------------------------------------------------------------------

def _ids_frame(scene):
    return glpipe.render(scene, SIZE, SIZE, backend="reference", passes=PASSES)


def test_wrong_face_id_fails():
    scene = glpipe.load_scene(ROOT / "examples" / "sphere_30_45_25.toml")
    frame = _ids_frame(scene)
    allowed = conformance.allowed_for(scene, frame)
    assert allowed.ids is not None and conformance.check(frame, allowed)
    face = frame.face_id.copy()
    y, x = SIZE // 2, SIZE // 2
    face[y, x] = (face[y, x] + 40) % scene.objects[0].mesh.n_faces
    result = conformance.check(dataclasses.replace(frame, face_id=face), allowed)
    assert not result and result.id_violations == 1 and result.mismatch[y, x]
    assert tuple(result.diff_image[y, x]) == (255, 0, 0)
    assert f"({x}, {y}) row 0 = top: object 0, face {face[y, x]} is not among" in result.summary()


def test_wrong_object_id_and_missing_id_fail():
    scene = glpipe.load_scene(ROOT / "examples" / "interpenetrating.toml")
    frame = _ids_frame(scene)
    allowed = conformance.allowed_for(scene, frame)
    assert conformance.check(frame, allowed)
    sure = np.argwhere((allowed.coverage == model.COVERED) & (allowed.reason == 0))
    y, x = sure[len(sure) // 2]
    obj = frame.object_id.copy()
    obj[y, x] = 1 - obj[y, x]                           # the other object
    assert not conformance.check(dataclasses.replace(frame, object_id=obj, face_id=None), allowed)
    obj[y, x] = -1                                      # empty where it is surely covered
    result = conformance.check(dataclasses.replace(frame, object_id=obj, face_id=None), allowed)
    assert not result and result.id_violations == 1


def test_depth_tie_lets_either_id_win():
    """Where two fragments' depths are within each other's intervals, both ids are allowed."""
    scene = soup_scene(1)
    frame = _ids_frame(scene)
    allowed = conformance.allowed_for(scene, frame)
    ids = allowed.ids
    per_pixel = np.bincount(ids.pixel, minlength=SIZE * SIZE).reshape(SIZE, SIZE)
    tie = (per_pixel > 1) & (allowed.coverage == model.COVERED) & ((allowed.reason & model.DEPTH_TIE) > 0)
    assert tie.any()
    assert conformance.check(frame, allowed)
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


def test_zero_area_clipped_slivers_warn_nothing(tmp_path):
    """A cube face filling the window (the eye just in front of it) is clipped into a polygon
    whose fan has zero-area slivers: their barycentrics were ±inf, 1 - b1 - b2 inf - inf, and
    NumPy's "invalid value encountered in subtract" leaked before the verdict. Now none does,
    and a sliver's rows are "any value" as before (the verdict and the allowed set unchanged)."""
    import warnings
    for shading in ("flat", "phong"):
        scene = Scene(objects=(Object(primitives.cube(), Material(), shading=shading),),
                      lights=(Light(position=(3.0, 4.0, 5.0)),),
                      camera=Camera(eye=(0.0, 0.0, 1.2), target=(0.0, 0.0, 0.0), near=0.1))
        frame = glpipe.render(scene, 24, 24, backend="reference")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            result = glpipe.compare(frame, scene, mode="conformance")
        assert result, result.summary()
    path = tmp_path / "cube.toml"
    path.write_text('[camera]\neye = [0.0, 0.0, 1.2]\nnear = 0.1\n[[lights]]\nposition = [3.0, 4.0, 5.0]\n'
                    '[[objects]]\nmesh = "cube"\nshading = "flat"\n')
    run = subprocess.run([sys.executable, "-W", "error", "-m", "glpipe", "check", str(path), "--mode", "conformance",
                          "--size", "24x24",
                          "--diff", str(tmp_path / "d.png")], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stderr == "", run.stderr
