"""Figures for glpipe probe and the CPU model's derivatives (printed, not asserted).

    PYTHONPATH=. python benchmarks/probe.py

* the time of one probe (a reference render with the CPU model watching the pixel, then one
  fragment through the unoptimised module) and of one --var image, beside a reference render
  of the same scene with the CPU model of the same shaders;
* GL against the CPU model for the derivative edits of tests/test_glsl_derivatives.py:
  exact pixels and the largest difference.
"""
from __future__ import annotations

import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import glpipe
from glpipe.gl.shaders import packaged_shader_dir
from glpipe.tools.probe import probe, probe_variable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def best(f, n=3):
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def main():
    stock = packaged_shader_dir()
    scene = glpipe.load_scene(ROOT / "examples" / "red_in_green.toml")
    scene = dataclasses.replace(scene, objects=[dataclasses.replace(o, shading="phong") for o in scene.objects])
    render = best(lambda: glpipe.render(scene, backend="reference", shaders=stock))
    one = best(lambda: probe(scene, 200, 150, shaders=stock))
    var = best(lambda: probe_variable(scene, "lambert", shaders=stock))
    print(f"red_in_green (Phong) 384x384: reference render with the CPU model {render:.3f} s, "
          f"probe of one pixel {one:.3f} s, --var lambert {var:.3f} s (best of 3)")
    from test_glsl_derivatives import EDITS, _PHONG_END, _scene
    from glpipe.testing.comparison import policy_for
    with tempfile.TemporaryDirectory() as tmp:
        for edit, text in sorted(EDITS.items()):
            d = Path(tmp) / edit
            shutil.copytree(stock, d)
            p = d / "phong.frag"
            p.write_text(p.read_text().replace(_PHONG_END, text))
            s = _scene()
            gl = glpipe.render(s, 256, 256, backend="gl", shaders=d)
            ref = glpipe.render(s, 256, 256, backend="reference", shaders=d)
            r = glpipe.compare(gl, ref, **policy_for(s))
            print(f"derivatives {edit:9s} 256x256: {'AGREE' if r else 'DIFFER'} exact {100 * r.exact_fraction:.3f}% "
                  f"max diff {r.max_color_diff}/255 coverage {r.coverage_a} vs {r.coverage_b}")


if __name__ == "__main__":
    main()
