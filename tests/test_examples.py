"""Every example scene, GL against the reference, pixel by pixel.

Policy (glpipe.testing.comparison): coverage identical, colour within 1/255 per channel, depth
within 8 units of the 24-bit buffer. The exact-match fraction is printed with -s.
"""
from __future__ import annotations

import pytest

import glpipe
from conftest import EXAMPLES
from glpipe.testing.comparison import policy_for


@pytest.mark.parametrize("gl_backend", ["egl", "osmesa"])
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_matches_reference(path, gl_backend, gl_context):
    scene = glpipe.load_scene(path)
    assert scene.description, f"{path.name} must say what a correct image shows"
    gl = glpipe.render(scene, backend=gl_backend)
    ref = glpipe.render(scene, backend="reference")
    result = glpipe.compare(gl, ref, **policy_for(scene))
    print(f"\n{path.stem} [{gl_backend}] {result.summary()}")
    assert result.coverage_a > 0.02 * result.width * result.height, "the scene draws almost nothing"
    assert result.coverage_mismatch == 0
    assert result.max_color_diff <= 1
    assert result, result.summary()


def test_examples_exist():
    names = {p.stem for p in EXAMPLES}
    for required in ("sphere_30_45_25", "red_in_green", "yellow_highlight", "plastic_vs_shiny",
                     "interpenetrating"):
        assert required in names
