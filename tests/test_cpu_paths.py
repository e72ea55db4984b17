"""The reference follows llvmpipe's CPU-dependent arithmetic (glpipe.reference.driver).

llvmpipe fuses a*b + c (llvm.fmuladd) in its plane evaluation and viewport transform where the
CPU has FMA3 and llvmpipe may use it; GALLIUM_OVERRIDE_CPU_CAPS=sse4.1 takes FMA3 away, as a CPU
without it would. The GL side measures which at its first render; the reference then matches
the driver's depths bit for bit on either path.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from glpipe.reference import driver

ROOT = Path(__file__).resolve().parent.parent


def test_prediction_follows_the_override(monkeypatch):
    for caps, fused in (("sse4.1", False), ("sse2", False), ("nosse", False)):
        monkeypatch.setenv("GALLIUM_OVERRIDE_CPU_CAPS", caps)
        assert driver.predicted().fused is fused, caps
    monkeypatch.setenv("GALLIUM_OVERRIDE_CPU_CAPS", "avx")
    with open("/proc/cpuinfo") as f:
        has_fma = any(line.startswith("flags") and " fma " in line + " " for line in f)
    assert driver.predicted().fused is has_fma


def test_calibration_tells_the_two_apart(gl_context):
    """The calibration frame's depths match the reference's under exactly one choice, the one
    ``ensure`` makes current; under the other, hundreds differ (so the choice does something)."""
    from glpipe.gl import calibrate, renderer
    found, counts = calibrate.measure(lambda s, w, h: renderer.render(s, w, h, context=gl_context, depth_only=True))
    assert found is not None, counts
    assert counts[found.fused] == 0 and counts[not found.fused] > 50, counts
    got = calibrate.ensure(gl_context)
    assert got.fused == found.fused and driver.current().fused == found.fused


def test_unfused_interpolation_rounds_each_product(gl_context):
    """Plane evaluation without fusion: fl(fl(dady*y) + fl(fl(dadx*x) + a0)), written out."""
    from glpipe.reference.interpolate import Planes, evaluate
    rng = np.random.default_rng(5)
    n = 2000
    p = Planes(*(rng.normal(size=(n, 1)).astype(np.float32) * s for s in (100.0, 1.0, 1.0)))
    x, y = rng.integers(0, 4096, n), rng.integers(0, 4096, n)
    f32 = np.float32
    want = (p.dady[:, 0] * y.astype(f32)) + ((p.dadx[:, 0] * x.astype(f32)) + p.origin[:, 0])
    with driver.using(driver.Arithmetic(False)):
        got = evaluate(p, np.arange(n), x, y)[:, 0]
    assert np.array_equal(got.view(np.uint32), want.astype(f32).view(np.uint32))
    with driver.using(driver.Arithmetic(True)):
        fused = evaluate(p, np.arange(n), x, y)[:, 0]
    assert (fused != got).sum() > 20


def _run_on_path(env_extra, tmp_path, code):
    env = {k: v for k, v in os.environ.items() if k not in ("GALLIUM_OVERRIDE_CPU_CAPS", "LP_NATIVE_VECTOR_WIDTH")}
    env.update(env_extra, MESA_SHADER_CACHE_DIR=str(tmp_path / "mesa-cache"), PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


_EXAMPLES_CODE = """
import json, numpy as np, glpipe
from glpipe.reference import driver
from glpipe.testing.comparison import policy_for
rows = {}
for name in ("checker_floor", "sphere_30_45_25", "barn_textured"):
    s = glpipe.load_scene("examples/%s.toml" % name)
    g = glpipe.render(s, 160, 100, backend="gl"); r = glpipe.render(s, 160, 100, backend="reference")
    c = glpipe.compare(g, r, **policy_for(s))
    rows[name] = [bool(c), int((g.depth.view(np.uint32) != r.depth.view(np.uint32)).sum()), g.renderer]
print(json.dumps({"rows": rows, "fused": driver.current().fused}))
"""


@pytest.mark.parametrize("path", [{"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1"}, {"LP_NATIVE_VECTOR_WIDTH": "128"}],
                         ids=["sse4.1", "w128"])
def test_examples_exact_on_another_path(path, tmp_path):
    """In a process on another llvmpipe path: three examples AGREE and every depth is the driver's
    to the bit (without the calibration, the sse4.1 path differed in thousands of depths and in
    4 checker_floor pixels by 179/255)."""
    got = _run_on_path(path, tmp_path, "import os; os.chdir(%r)\n" % str(ROOT) + _EXAMPLES_CODE)
    for name, (ok, depth_bits, renderer) in got["rows"].items():
        assert ok and depth_bits == 0, (name, ok, depth_bits, renderer)
    if "GALLIUM_OVERRIDE_CPU_CAPS" in path:
        assert got["fused"] is False
