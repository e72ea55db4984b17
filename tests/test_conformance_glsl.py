"""Conformance mode's colour intervals from the interval execution of the GLSL in use
(reference/glsl/intervals.py, reference/conformance_colour.py): user-edited shaders pass on
llvmpipe and softpipe where the old hull of the stock shading fails them; every interval
operation contains the float64 and the float32 results; unsupported constructs name file:line.
(The examples, the knife-edge cube, the other drivers and the mutations run in
tests/test_conformance.py, with the interval model as the default colour model.)"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe.errors import ShaderError
from glpipe.reference import conformance as model
from glpipe.reference.glsl import execute
from glpipe.reference.glsl import intervals as ivm
from glpipe.testing import conformance

from test_glsl_model import EDITS, _PHONG_END, _edit_scene, edited_shaders, phong_with_line

ROOT = Path(__file__).resolve().parent.parent
SIZE = 48

# edits whose colours the stock shading does not make: a gate on a lit quantity, a toon
# quantisation, a discard, a loop with data-dependent break/continue, and a pow with a large
# exponent
USER_EDITS = dict(EDITS)
USER_EDITS["step_gate"] = [("lighting.glsl", "float lambert = max(dot(s_hat, m), 0.0);",
                            "float lambert = max(dot(s_hat, m), 0.0);\n"
                            "        lambert = lambert * (0.5 + 0.5 * step(0.6, lambert));")]
USER_EDITS["if_bands"] = [("phong.frag", _PHONG_END, _PHONG_END +
                           "    float l = dot(normalize(n), normalize(-pos_eye));\n"
                           "    if (l > 0.8)\n        f_color.rgb = vec3(0.9, 0.8, 0.2);\n"
                           "    else if (l > 0.4)\n        f_color.rgb *= 0.5;\n")]
USER_EDITS["pow_sharp"] = [("phong.frag", _PHONG_END, _PHONG_END +
                            "    f_color.rgb += vec3(0.8) * pow(max(dot(normalize(n), normalize(-pos_eye)), 0.0),"
                            " 200.0);\n")]
CASES = ("toon", "rim", "cutout", "loop_break", "fog", "step_gate", "if_bands", "pow_sharp")


def user_shaders(tmp, edit) -> Path:
    return edited_shaders(tmp, edit, USER_EDITS)


def user_edit_report(tmp) -> dict:
    """{edit: [violations against the edit's allowed set, violations against the stock hull,
    renderer]} for this process's GL driver (run in a subprocess for other drivers)."""
    out = {}
    for edit in CASES:
        d = user_shaders(tmp, edit)
        scene = _edit_scene("phong")
        frame = glpipe.render(scene, SIZE, SIZE, shaders=d)
        new = conformance.check(frame, model.allowed(scene, SIZE, SIZE, shaders=d))
        old = conformance.check(frame, model.allowed(scene, SIZE, SIZE, colour="hull"))
        out[edit] = [new.violations, old.violations, frame.renderer, new.summary()]
    return out


def _assert_report(report):
    for edit, (new, old, renderer, summary) in report.items():
        assert new == 0, f"{edit} on {renderer}:\n{summary}"
        # the old model (the perturbed stock shading) does not know the edit: it fails it
        assert old > 0, f"{edit}: the stock hull passes the edited frame; the edit shows nothing"


def test_user_edits_conform_on_llvmpipe(tmp_path, gl_context):
    _assert_report(user_edit_report(tmp_path))


def test_user_edits_conform_on_softpipe(tmp_path, gl_context):
    code = ("import json, sys; sys.path.insert(0, %r); import test_conformance_glsl as t; "
            "print('REPORT' + json.dumps(t.user_edit_report(%r)))" % (str(ROOT / "tests"), str(tmp_path)))
    env = {**os.environ, "GALLIUM_DRIVER": "softpipe", "PYTHONPATH": str(ROOT)}
    env.pop("GLPIPE_SHADERS", None)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=600, cwd=ROOT)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("REPORT")]
    assert proc.returncode == 0 and line, proc.stderr[-2000:]
    report = json.loads(line[0][len("REPORT"):])
    assert {v[2] for v in report.values()} == {"softpipe"}
    _assert_report(report)


def test_stock_frame_fails_the_edited_allowed_set(tmp_path, gl_context):
    """The mutation the other way round: a frame of the stock shaders is not one the edited
    shaders allow."""
    d = user_shaders(tmp_path, "if_bands")
    scene = _edit_scene("phong")
    result = conformance.check(glpipe.render(scene, SIZE, SIZE), model.allowed(scene, SIZE, SIZE, shaders=d))
    assert not result and result.color_violations > 20


def test_cli_check_conformance_with_edited_shaders(tmp_path, capsys, gl_context):
    from glpipe.tools.cli import main
    d = user_shaders(tmp_path, "toon")
    rc = main(["check", str(ROOT / "examples" / "sphere_30_45_25.toml"), "--shaders", str(d), "--size", "48x48",
               "--mode", "conformance", "--diff", str(tmp_path / "d.png")])
    assert rc == 0, capsys.readouterr()


def test_maybe_gate_and_discard_are_free(tmp_path):
    """Where the step's operand straddles its edge both outcomes are allowed (LIGHT_GATE); a
    fragment the shader may discard leaves its pixel "may be either" or the background allowed."""
    scene = _edit_scene("phong")
    a = model.allowed(scene, SIZE, SIZE, shaders=user_shaders(tmp_path, "step_gate"))
    gate = (a.reason & model.LIGHT_GATE) > 0
    assert gate.any()
    assert (a.color_hi.astype(int) - a.color_lo)[gate].max() > 10
    cut = model.allowed(scene, SIZE, SIZE, shaders=user_shaders(tmp_path, "cutout"))
    plain = model.allowed(scene, SIZE, SIZE)
    assert ((cut.coverage == model.NOT_COVERED) & (plain.coverage == model.COVERED)).sum() > 50


def test_default_colour_model_is_the_interval_execution():
    assert model.COLOUR_MODEL == "glsl"
    with pytest.raises(glpipe.UsageError, match="colour="):
        model.allowed(_edit_scene("phong"), 8, 8, colour="fuzzy")


# --- soundness of every operation ------------------------------------------------------------

def _boxes(rng, n, lo=-4.0, hi=4.0, width=1e-3, positive=False):
    c = rng.uniform(lo, hi, n)
    if positive:
        c = np.abs(c) + 1e-3
    w = rng.uniform(0, width, n) * np.abs(c)
    w[: n // 4] = 0                          # degenerate intervals: the exact model's inputs
    a, b = c - w, c + w
    return ivm.iv(a.astype(np.float32), b.astype(np.float32))


def _points(rng, box, k=6):
    """k float32 points inside each interval, its ends included."""
    lo, hi = ivm.lo_hi(box)
    t = np.concatenate([[0.0, 1.0], rng.uniform(0, 1, k - 2)])
    return [np.clip((lo + tt * (hi - lo)).astype(np.float32), lo.astype(np.float32), hi.astype(np.float32))
            for tt in t]


def _contains(box, exact64, f32):
    lo, hi = ivm.lo_hi(box)
    ok = np.isnan(exact64) | ((lo <= exact64) & (exact64 <= hi))
    ok32 = np.isnan(f32) | ((lo <= f32) & (f32 <= hi))
    return ok.all() and ok32.all()


UNARY = {
    "Sqrt": (ivm._sqrt, np.sqrt, execute._EXT["Sqrt"], True),
    "InverseSqrt": (ivm._inversesqrt, lambda x: 1 / np.sqrt(x), execute._EXT["InverseSqrt"], True),
    "Exp2": (ivm._EXT["Exp2"], np.exp2, execute._EXT["Exp2"], False),
    "Exp": (ivm._EXT["Exp"], np.exp, execute._EXT["Exp"], False),
    "Log2": (ivm._EXT["Log2"], np.log2, execute._EXT["Log2"], True),
    "Log": (ivm._EXT["Log"], np.log, execute._EXT["Log"], True),
    "Floor": (ivm._floor, np.floor, execute._EXT["Floor"], False),
    "Fract": (ivm._fract, lambda x: x - np.floor(x), execute._EXT["Fract"], False),
    "FAbs": (ivm._abs, np.abs, execute._EXT["FAbs"], False),
    "FNegate": (ivm._neg, np.negative, np.negative, False),
}
BINARY = {
    "FAdd": (ivm._add, np.add, execute._fadd, False),
    "FSub": (ivm._sub, np.subtract, execute._fsub, False),
    "FMul": (ivm._mul, np.multiply, execute._fmul, False),
    "FDiv": (ivm._div, np.divide, execute._fdiv, False),
    "Pow": (ivm._pow, np.power, execute._EXT["Pow"], True),
    "FMin": (ivm._min, np.minimum, np.fmin, False),
    "FMax": (ivm._max, np.maximum, np.fmax, False),
}


@pytest.mark.parametrize("name", list(UNARY))
def test_unary_interval_contains_every_result(name):
    rng = np.random.default_rng(len(name))
    f_iv, f64, f32, positive = UNARY[name]
    box = _boxes(rng, 4000, -30 if name.startswith("Exp") else -4, 30 if name.startswith("Exp") else 4,
                 positive=positive)
    out = f_iv(box)
    for x in _points(rng, box):
        with np.errstate(all="ignore"):
            assert _contains(out, f64(x.astype(np.float64)), f32(x).astype(np.float64)), name


@pytest.mark.parametrize("name", list(BINARY))
def test_binary_interval_contains_every_result(name):
    rng = np.random.default_rng(len(name) + 7)
    f_iv, f64, f32, positive = BINARY[name]
    a = _boxes(rng, 4000, positive=positive)
    b = _boxes(rng, 4000, -60 if name == "Pow" else -4, 60 if name == "Pow" else 4)
    out = f_iv(a, b)
    for x, y in zip(_points(rng, a), _points(rng, b)):
        with np.errstate(all="ignore"):
            assert _contains(out, f64(x.astype(np.float64), y.astype(np.float64)),
                             f32(x, y).astype(np.float64)), name


@pytest.mark.parametrize("name", ["Dot", "Normalize", "Length", "Cross", "FMix", "SmoothStep", "Reflect"])
def test_vector_interval_contains_every_result(name):
    rng = np.random.default_rng(len(name) + 11)
    n = 3000
    a = np.stack([_boxes(rng, n) for _ in range(3)])
    b = np.stack([_boxes(rng, n) for _ in range(3)])
    t = _boxes(rng, n, 0.0, 1.0)
    if name == "Dot":
        out, exact, f32 = ivm._dot(a, b), lambda x, y, _: (x * y).sum(0), lambda x, y, _: execute._OPS["Dot"](x, y)
    elif name == "Normalize":
        out, exact, f32 = ivm._normalize(a), lambda x, y, _: x / np.sqrt((x * x).sum(0)), \
            lambda x, y, _: execute._EXT["Normalize"](x)
    elif name == "Length":
        out, exact, f32 = ivm._length(a), lambda x, y, _: np.sqrt((x * x).sum(0)), lambda x, y, _: execute._EXT["Length"](x)
    elif name == "Cross":
        out, exact, f32 = ivm._cross(a, b), lambda x, y, _: np.cross(x.T, y.T).T, lambda x, y, _: execute._cross(x, y)
    elif name == "FMix":
        out, exact, f32 = ivm._mix(a, b, t), lambda x, y, s: x * (1 - s) + y * s, lambda x, y, s: execute._mix(x, y, s)
    elif name == "SmoothStep":
        e0, e1 = ivm.iv(np.full(n, -1.0)), ivm.iv(np.full(n, 2.0))
        out = ivm._smoothstep(e0, e1, a)

        def exact(x, y, _):
            u = np.clip((x + 1) / 3, 0, 1)
            return u * u * (3 - 2 * u)
        f32 = lambda x, y, _: execute._EXT["SmoothStep"](np.float32(-1), np.float32(2), x)      # noqa: E731
    else:
        out = ivm._reflect(a, b)
        exact = lambda x, y, _: x - 2 * (y * x).sum(0) * y                                # noqa: E731
        f32 = lambda x, y, _: execute._EXT["Reflect"](x, y)                              # noqa: E731
    for k in range(5):
        pa = np.stack([_points(rng, a[c])[k] for c in range(3)])
        pb = np.stack([_points(rng, b[c])[k] for c in range(3)])
        pt = _points(rng, t)[k]
        with np.errstate(all="ignore"):
            e = exact(pa.astype(np.float64), pb.astype(np.float64), pt.astype(np.float64))
            g = np.asarray(f32(pa, pb, pt), np.float64)
        assert _contains(out, e, g), name


def test_comparisons_allow_both_outcomes_only_where_operands_overlap():
    a = ivm.iv(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.5, 2.0]))
    b = ivm.iv(np.array([0.5, 0.6, 0.0]), np.array([0.5, 0.7, 0.5]))
    assert list(ivm._lt(a, b)) == [ivm.MAYBE, ivm.TRUE, ivm.FALSE]


def test_stock_fragment_shader_interval_contains_the_exact_model():
    """The interval run of the stock Phong fragment shader on the exact model's own inputs
    contains the exact model's float32 colour on every fragment."""
    from glpipe.reference import clip, transform
    from glpipe.reference.glsl import program_model
    from glpipe.scene.geometry import vertex_input
    from glpipe.scene.prepare import prepare, texture_slots
    scene = glpipe.load_scene(ROOT / "examples" / "torus_spot.toml")
    prep = prepare(scene, 64, 64)
    for draw in prep.draws:
        slots = texture_slots(draw.obj)
        prog = program_model(draw, prep, slots, None)
        vin = vertex_input(draw.obj.mesh)
        pos, outs = prog.vertex(draw, prep, slots, vin, draw.obj.mesh)
        T = draw.obj.mesh.n_faces
        c = clip.clip_triangles(pos[outs.corner_vertex.reshape(T, 3)], outs.corners(0, T))
        window = transform.viewport_transform(c.pos_clip, 64, 64, c.made)
        rng = np.random.default_rng(3)
        tri = rng.integers(0, len(window), 3000)
        b = rng.dirichlet((1, 1, 1), len(tri))
        xy = (b[:, :, None] * window[tri][:, :, :2]).sum(1)
        x, y = np.clip(xy[:, 0].astype(np.int64), 0, 63), np.clip(xy[:, 1].astype(np.int64), 0, 63)
        front = np.ones(len(window), bool)
        inputs = prog.fragment_inputs(outs, window, c.values, front, tri, x, y)
        from glpipe.gl.programs import uniform_values
        u = uniform_values(prep, draw, slots)
        st = prog.fs
        exact, _ = st.run(inputs, st.uniforms(u), st.samplers(u, slots), len(tri))
        got, _ = ivm.run_stage(st, inputs, st.uniforms(u), st.samplers(u, slots), len(tri))
        e = np.broadcast_to(exact[prog.frag_out], (4, len(tri))).astype(np.float64)
        assert _contains(got[prog.frag_out], e, e)


# --- unsupported constructs -------------------------------------------------------------------

def test_unsupported_builtin_names_file_and_line(tmp_path):
    p, line = phong_with_line(tmp_path / "trig", "    f_color.rgb *= 0.5 + 0.5 * sin(pos_eye.x * 7.0);")
    with pytest.raises(ShaderError) as e:
        model.allowed(_edit_scene("phong"), 16, 16, shaders=p.parent)
    msg = str(e.value)
    assert f"{p}:{line}:" in msg and "Sin" in msg and "conformance model" in msg and "\n" not in msg


def test_int_index_from_a_float_interval_is_refused_with_its_line(tmp_path):
    # a derivative is any value in the model, so the index is every one of 0, 1, 2
    p, line = phong_with_line(tmp_path / "index", "    f_color.rgb *= vec3(0.5, 0.7, 0.9)"
                                                  "[int(clamp(dFdx(pos_eye.x) * 100.0, 0.0, 2.0))];")
    with pytest.raises(ShaderError) as e:
        model.allowed(_edit_scene("phong"), 32, 32, shaders=p.parent)
    assert f"{p}:{line}:" in str(e.value) and "index" in str(e.value)


# --- integer arithmetic and undefined accesses (issue 21 part 3) -----------------------------

INT_EDITS = {
    # uint wraps modulo 2^32 (GLSL 4.60 §4.1.3): k - 250u for k < 250 is huge, so > 100u
    "uint_wrap": "    uint k = uint(pos_eye.x*100.0+200.0); uint m = k - 250u; "
                 "f_color = vec4(0.0, m > 100u ? 1.0 : 0.0, 0.0, 1.0);",
    # signed overflow wraps too (the low-order 32 bits)
    "int_overflow": "    int k = int(pos_eye.x*100.0) * 1000000000; f_color = vec4(0.0, k > 0 ? 1.0 : 0.0, 0.0, 1.0);",
    # uint of a negative float is undefined: any uint
    "negative_to_uint": "    uint k = uint(pos_eye.x*100.0); f_color = vec4(0.0, k > 5u ? 1.0 : 0.0, 0.0, 1.0);",
    # int(uint) reads the same 32 bits
    "uint_to_int": "    uint u = uint(pos_eye.x*100.0+200.0) - 250u; int k = int(u); "
                   "f_color = vec4(0.0, k < 0 ? 1.0 : 0.0, 0.0, 1.0);",
}
# arr[k] with k = 3 past the array (x >= 36 of 48): undefined (GLSL 4.60 §5.9), any value
OOB_EDIT = ("    float arr[3] = float[3](0.15, 0.5, 0.9); int k = int(gl_FragCoord.x) / 12; "
            "f_color = vec4(arr[k], 0.0, 0.0, 1.0);")


@pytest.mark.parametrize("backend", ["gl", "reference"])
@pytest.mark.parametrize("edit", list(INT_EDITS))
def test_integer_arithmetic_wraps_as_glsl_defines(edit, backend, tmp_path, request):
    """Before: the model's integers were signed and unbounded (uint_wrap: 686 pixels 'G 255
    outside [0, 0]'), overflow and float->int out of range were refused."""
    if backend == "gl":
        request.getfixturevalue("gl_context")
    p, _ = phong_with_line(tmp_path / edit, INT_EDITS[edit])
    scene = _edit_scene("phong")
    frame = glpipe.render(scene, SIZE, SIZE, shaders=p.parent, backend=backend)
    result = conformance.check(frame, model.allowed(scene, SIZE, SIZE, shaders=p.parent))
    assert result, result.summary()
    green = frame.color[..., 1][frame.color[..., 3] > 0]
    if edit in ("uint_wrap", "int_overflow", "uint_to_int"):
        assert (green == 255).any() and (green == 0).any()      # both outcomes shown, both allowed


@pytest.mark.parametrize("backend", ["gl", "reference"])
def test_index_out_of_bounds_is_any_value(backend, tmp_path, request):
    """Before: the model read arr[0] (or clamped) at k = 3 and llvmpipe's frame violated it."""
    if backend == "gl":
        request.getfixturevalue("gl_context")
    p, _ = phong_with_line(tmp_path / "oob", OOB_EDIT)
    scene = _edit_scene("phong")
    frame = glpipe.render(scene, SIZE, SIZE, shaders=p.parent, backend=backend)
    allowed = model.allowed(scene, SIZE, SIZE, shaders=p.parent)
    result = conformance.check(frame, allowed)
    assert result, result.summary()
    cov = allowed.coverage == model.COVERED
    right = np.zeros_like(cov)
    right[:, 37:] = True
    assert (allowed.color_lo[cov & right] == 0).all() and (allowed.color_hi[cov & right] == 255).all()
    assert "index out of bounds" in model.reason_text(int(allowed.reason[cov & right][0]))
    left = np.zeros_like(cov)
    left[:, :35] = True
    assert ((allowed.color_hi - allowed.color_lo)[cov & left] <= 2).all()   # in bounds: narrow


@pytest.mark.parametrize("lo, hi, signed, want", [
    (-50, -10, False, (2 ** 32 - 50, 2 ** 32 - 10)),      # moved by 2^32
    (-50, 10, False, (0, 2 ** 32 - 1)),                   # wraps round: the two pieces' hull
    (2 ** 31 - 5, 2 ** 31 + 5, True, (-2 ** 31, 2 ** 31 - 1)),
    (2 ** 32 + 3, 2 ** 32 + 9, True, (3, 9)),
    (0, 2 ** 33, False, (0, 2 ** 32 - 1)),
    (-2.0 ** 60, 5, True, (-2 ** 31, 2 ** 31 - 1)),       # past 2^53: not exact, the whole range
])
def test_int_result_wraps_modulo_2_32(lo, hi, signed, want):
    from glpipe.reference.glsl.spirv import Type
    m = ivm.IntervalMachine.__new__(ivm.IntervalMachine)
    m.m = type("M", (), {"types": {1: Type("int", signed=signed)}})()
    got = ivm.lo_hi(m._int_result(ivm.iv(np.array([float(lo)]), np.array([float(hi)])), 1))
    assert (float(got[0][0]), float(got[1][0])) == (float(want[0]), float(want[1]))
