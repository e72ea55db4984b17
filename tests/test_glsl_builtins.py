"""Every GLSL built-in and operator of benchmarks/builtins_sweep.py: the driver's raw float32
results by transform feedback against the CPU model's (reference/glsl/builtins.py), bit for
bit, on a few thousand input vertices per case (the script runs the large sweep)."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import builtins_sweep as sweep  # noqa: E402

from glpipe.reference import driver as arith  # noqa: E402
from glpipe.reference.glsl import builtins as bi  # noqa: E402

N = 2000

# Where the model is not yet the driver's to the bit, and why (docs/explanation/cpu-model.md,
# "Still not the driver's"). Each is expected to fail: a fix shows as an unexpected pass. None
# now: abs, negation, selects (mix(bvec), faceforward's N) and transpose keep a subnormal
# input's bits, as the driver's bitwise instructions and moves do under DAZ (execute.py,
# Machine._args).
KNOWN: dict = {}


@pytest.fixture(scope="module")
def driver(gl_context):
    d = sweep.Driver(gl_context.ctx, gl_context.make_current)
    yield d
    gl_context.make_current()
    for prog in d._progs.values():
        prog.release()


@pytest.mark.parametrize("name", [k for k in sweep.CASES if k not in KNOWN])
def test_builtin_bit_identical_to_the_driver(name, driver):
    r = sweep.sweep(sweep.CASES[name], N, seed=1, driver=driver)
    assert r.same == r.n, (f"{name}: {r.percent:.4f}% bit-identical, max {r.max_ulp} ulp; worst "
                           f"component {r.worst[1]}: driver {r.worst[2]!r}, model {r.worst[3]!r} "
                           f"for inputs {r.worst[0]}")


@pytest.mark.parametrize("name", list(KNOWN))
def test_builtin_known_differences_stay_small(name, driver):
    """The named exceptions still differ, as documented (a fix fails this: move the case out
    of KNOWN), and on at most 1% of the results."""
    r = sweep.sweep(sweep.CASES[name], N, seed=1, driver=driver)
    assert r.same < r.n, f"{name} is now bit-identical: take it out of KNOWN ({KNOWN[name]})"
    assert r.percent > 99.0, f"{name}: {r.percent:.4f}% bit-identical"


def test_harness_sees_a_one_ulp_difference(driver, monkeypatch):
    """The comparison can fail: dot(vec3) summed x, y, z in order (the model's old
    arithmetic) is not the driver's z + y first."""
    def in_order(a, b):
        s = bi._mul(a[0], b[0])
        for k in range(1, a.shape[0]):
            s = bi._add(s, bi._mul(a[k], b[k]))
        return s
    monkeypatch.setattr(bi, "dot", in_order)
    from glpipe.reference.glsl import execute
    monkeypatch.setitem(execute._OPS, "Dot", in_order)
    r = sweep.sweep(sweep.CASES["dot(vec3)"], N, seed=1, driver=driver)
    assert 0 < r.same < r.n and r.max_ulp >= 1


def test_matrix_division_and_written_reciprocal(driver):
    """m / s is Mesa's per-component division; m * (1.0 / s) written out stays a product of
    the rounded reciprocal, as on the driver (glslang's SPIR-V is the same for both)."""
    body = ("mat2 m = mat2(x1.xy, x1.zw);\nmat2 q = m / x0.y;\nr0 = vec4(q[0], q[1]);\n"
            "mat2 p = m * (1.0 / x0.x);\nr1 = vec4(p[0], p[1]);\n")
    case = sweep._c("mat/ and mat*(1/s)", body, (-10, 10), outputs=2)
    r = sweep.sweep(case, N, seed=2, driver=driver)
    assert r.same == r.n, r.worst
    # the two are different arithmetic (the test can tell them apart)
    both = sweep._c("mat/ twice", body.replace("m * (1.0 / x0.x)", "m / x0.x"), (-10, 10), outputs=2)
    x = sweep.inputs(case, N, 2)
    a, b = (sweep.model_run(sweep.shader_text(c), x) for c in (case, both))
    assert (sweep.ulps(a[:, 4:8], b[:, 4:8]) > 0).any()


@pytest.mark.parametrize("fused", [True, False])
def test_polynomials_follow_the_fused_multiply_add_setting(fused):
    """exp2/log2/sin use llvm.fmuladd: fused or not per ``driver.current().fused`` (the
    unfused path is llvmpipe's on a CPU without FMA3; checked here against a float64
    evaluation of the same steps, not against a driver)."""
    x = np.linspace(-3, 3, 20001, dtype=np.float32)
    with arith.using(arith.Arithmetic(fused, "test")), np.errstate(all="ignore"):
        got = bi.exp2(x)
        poly = bi._polynomial(bi._sub(x, np.floor(x)), bi._EXP2_POLY, fused)
    other = None
    with arith.using(arith.Arithmetic(not fused, "test")), np.errstate(all="ignore"):
        other = bi.exp2(x)
    assert np.array_equal(got, bi._mul((2.0 ** np.floor(x)).astype(np.float32), poly))
    assert not np.array_equal(got, other)


def _round_to_f32(ex):
    """A Fraction rounded to the nearest float32, ties to even (no double rounding)."""
    from fractions import Fraction
    r = np.float32(float(ex))
    cands = [np.nextafter(r, np.float32(-np.inf)), r, np.nextafter(r, np.float32(np.inf))]
    return min(cands, key=lambda v: (abs(Fraction(float(v)) - ex), int(np.array(v).view(np.uint32)) & 1))


def test_fused_multiply_add_rounds_once():
    """The model's fused multiply-add (FMA3's vfmadd, used by gallivm's polynomials) is the
    exact a * b + c rounded once, also where the float64 sum lands exactly halfway between two
    float32 values (a float64 evaluation alone would round twice there)."""
    from fractions import Fraction
    rng = np.random.default_rng(7)
    a, b, c = (rng.uniform(0, 1, 400000).astype(np.float32) for _ in range(3))
    b[:200000] = c[:200000] = a[:200000]          # x * x + x lands halfway now and then
    s = a.astype(np.float64) * b + c
    mid = np.flatnonzero((s.view(np.uint64) & np.uint64(0x1FFFFFFF)) == np.uint64(0x10000000))
    assert len(mid) > 5
    got = bi.fused_multiply_add(a, b, c)
    twice = s.astype(np.float32)
    for i in list(mid) + list(rng.integers(0, len(a), 200)):
        ex = Fraction(float(a[i])) * Fraction(float(b[i])) + Fraction(float(c[i]))
        assert got[i] == _round_to_f32(ex), (a[i], b[i], c[i])
    # a case that double rounding gets wrong: (1 + 2^-23) * (1 - 2^-23) 2^-24 + (1 + 2^-23) is
    # 1 + 2^-23 + 2^-24 - 2^-70, just below halfway; float64 rounds it to halfway, and then
    # float32's ties-to-even goes up
    a1, b1, c1 = (np.float32(1 + 2.0 ** -23), np.float32((1 - 2.0 ** -23) * 2.0 ** -24),
                  np.float32(1 + 2.0 ** -23))
    one = bi.fused_multiply_add(np.array([a1]), np.array([b1]), np.array([c1]))[0]
    assert one == np.float32(1 + 2.0 ** -23)
    assert np.float32(np.float64(a1) * np.float64(b1) + np.float64(c1)) == np.float32(1 + 2.0 ** -22)


def test_polynomials_on_the_cpu_path_without_fma(gl_context):
    """llvmpipe told to run without FMA3 (GALLIUM_OVERRIDE_CPU_CAPS=sse4.1: 128-bit vectors, no
    FMA) rounds gallivm's multiply-adds twice; the model, told so by reference/driver.py's
    prediction, does the same, bit for bit (a fresh process: the caps are read at start)."""
    import os
    import subprocess
    names = ["exp2", "log2", "pow", "sin", "cos", "exp"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), GALLIUM_OVERRIDE_CPU_CAPS="sse4.1")
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "builtins_sweep.py"), "--n", "1000",
                          "--markdown", *names], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "fused multiply-add: False" in run.stdout, run.stdout
    rows = [line for line in run.stdout.splitlines() if line.startswith("| `")]
    assert len(rows) == len(names) and all("| 100.0000 | 0 |" in r for r in rows), run.stdout


@pytest.mark.parametrize("name", ["dot(vec2)+g", "distance(dot(vec2),g)", "mat2*vec2-g", "mat2*mat2-mat2"])
def test_last_addition_reassociated_as_the_driver_does(name, driver, monkeypatch):
    """x + g with x a used-once two-term sum (dot(vec2), a matrix product of inner size 2) is
    llvmpipe's a*b + (c*d + g) (nir_opt_algebraic_late's DPH reassociation); the model's
    plain (a*b + c*d) + g differs from the driver (piglit's fs-dot-vec2-vec2 and
    fs-op-mult-vec2-mat2 at tolerance 0 told them apart)."""
    r = sweep.sweep(sweep.CASES[name], N, seed=3, driver=driver)
    assert r.same == r.n, (name, r.percent, r.worst)
    from glpipe.reference.glsl import execute
    monkeypatch.setattr(execute, "_last_additions", lambda module: {})
    plain = sweep.sweep(sweep.CASES[name], N, seed=3, driver=driver)
    assert plain.same < plain.n, f"{name}: the plain sum is the driver's too (the case tells nothing apart)"


def test_sum_of_products_reassociated_as_the_driver_does(driver, monkeypatch):
    """(a*b + c*d) + g is llvmpipe's (a*b + g) + c*d (nir_opt_algebraic's "reassociate add
    chains for more MAD/FMA-friendly code", algebraic.products_outermost); the model's
    written order differs from the driver on the same inputs."""
    case = sweep.CASES["a*b+c*d+g"]
    r = sweep.sweep(case, N, seed=3, driver=driver)
    assert r.same == r.n, (r.percent, r.worst)
    from glpipe.reference.glsl import algebraic, execute
    monkeypatch.setattr(algebraic, "products_outermost", lambda module: 0)
    monkeypatch.setattr(execute.algebraic, "is_product", lambda module, vid, defs: False)
    plain = sweep.sweep(case, N, seed=3, driver=driver)
    assert plain.same < plain.n, "the written order is the driver's too (the case tells nothing apart)"


def test_constant_zero_and_one_operands_as_the_driver_computes_them(driver, monkeypatch):
    """x + 0.0, x * 0.0, x * 1.0, 0.0 - x ... (whole vectors and single channels) are llvmpipe's
    moves, negations and +0.0 (algebraic.identities, execute.constant_channels); IEEE
    arithmetic under DAZ gives other bits for -0.0, subnormals, inf and NaN."""
    case = sweep.CASES["x+0.0, x*0.0"]
    r = sweep.sweep(case, N, seed=3, driver=driver)
    assert r.same == r.n, (r.percent, r.worst)
    from glpipe.reference.glsl import algebraic, execute
    monkeypatch.setattr(algebraic, "identities", lambda module, values: {})
    monkeypatch.setattr(execute, "constant_channels", lambda module, consts: {})
    plain = sweep.sweep(case, N, seed=3, driver=driver)
    assert plain.same < plain.n, "IEEE arithmetic is the driver's too (the case tells nothing apart)"


def test_sum_of_products_on_the_cpu_path_without_fma(gl_context):
    """NIR's reassociation does not depend on the CPU (llvmpipe lowers every ffma, fusing none:
    lower_ffma32, no fuse_ffma32), nor do the constant 0.0 / 1.0 operands: the same bits with
    GALLIUM_OVERRIDE_CPU_CAPS=sse4.1 (128-bit vectors, no FMA3)."""
    import os
    import subprocess
    env = dict(os.environ, PYTHONPATH=str(ROOT), GALLIUM_OVERRIDE_CPU_CAPS="sse4.1")
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "builtins_sweep.py"), "--n", "2000",
                          "--markdown", "a*b+c*d+g", "dot(vec2)+g", "x+0.0, x*0.0"], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "fused multiply-add: False" in run.stdout, run.stdout
    rows = [line for line in run.stdout.splitlines() if line.startswith("| `")]
    assert len(rows) == 3 and all("| 100.0000 | 0 |" in r for r in rows), run.stdout


@pytest.fixture(scope="module")
def fragment_driver(gl_context):
    d = sweep.FragmentDriver(gl_context.ctx, gl_context.make_current)
    yield d
    gl_context.make_current()
    for prog in d._progs.values():
        prog.release()


@pytest.mark.parametrize("name", list(sweep.CASES))
def test_builtin_bit_identical_in_the_fragment_stage(name, fragment_driver):
    """The same cases read from RGBA32F render targets: llvmpipe's fragment shader (its own
    NIR and LLVM, 2x2 quads, the colour stores) computes what the model does, bit for bit."""
    r = sweep.sweep(sweep.CASES[name], 1000, seed=4, driver=fragment_driver)
    assert r.same == r.n, (f"{name}: {r.percent:.4f}% bit-identical, max {r.max_ulp} ulp; worst "
                           f"component {r.worst[1]}: driver {r.worst[2]!r}, model {r.worst[3]!r} "
                           f"for inputs {r.worst[0]}")


def test_fragment_harness_sees_a_one_ulp_difference(fragment_driver, monkeypatch):
    """The fragment comparison can fail too (the old in-order dot(vec3))."""
    def in_order(a, b):
        s = bi._mul(a[0], b[0])
        for k in range(1, a.shape[0]):
            s = bi._add(s, bi._mul(a[k], b[k]))
        return s
    from glpipe.reference.glsl import execute
    monkeypatch.setitem(execute._OPS, "Dot", in_order)
    r = sweep.sweep(sweep.CASES["dot(vec3)"], N, seed=1, driver=fragment_driver)
    assert 0 < r.same < r.n and r.max_ulp >= 1
