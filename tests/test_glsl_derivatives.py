"""dFdx, dFdy and fwidth in the CPU model: computed over 2x2 quads with helper invocations, per
row and per column of the quad as llvmpipe's lp_build_ddx / lp_build_ddy do
(reference/glsl/execute.py _ddx). GL against the CPU model of the edited shader."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe import MATERIAL_PRESETS, Object, Scene, primitives
from glpipe.gl.shaders import packaged_shader_dir
from glpipe.testing.comparison import policy_for

pytestmark = pytest.mark.skipif(shutil.which("glslangValidator") is None or shutil.which("spirv-opt") is None,
                                reason="the CPU model needs glslang-tools and spirv-tools (scripts/setup.sh)")

_PHONG_END = "    f_color = vec4(phong_lighting(pos_eye, n), 1.0);\n"
EDITS = {
    # signed derivatives, offset to mid-grey so a wrong sign or a wrong row shows
    "signed": _PHONG_END + "    f_color.rgb = vec3(0.5) + vec3(dFdx(pos_eye.x), dFdy(pos_eye.y), dFdx(pos_eye.y)"
                           " + dFdy(pos_eye.x)) * 40.0;\n",
    # a derivative of a non-linear value (helper lanes' lighting too): edge detection on the shading
    "edges": _PHONG_END + "    f_color.rgb = vec3(fwidth(f_color.g) * 8.0, abs(dFdy(f_color.r)) * 8.0,"
                          " fwidth(length(pos_eye)) * 30.0);\n",
    # screen position: dFdx(gl_FragCoord.x) = dFdy(gl_FragCoord.y) = 1 on every pixel
    "fragcoord": _PHONG_END + "    f_color.rgb = vec3(dFdx(gl_FragCoord.x), dFdy(gl_FragCoord.y), 1.0) * 0.5"
                              " + vec3(dFdy(gl_FragCoord.x), dFdx(gl_FragCoord.y), 0.0);\n",
}


def _edited(tmp_path, edit) -> Path:
    d = tmp_path / f"shaders-{edit}"
    shutil.copytree(packaged_shader_dir(), d)
    p = d / "phong.frag"
    text = p.read_text()
    assert text.count(_PHONG_END) == 1, "the stock phong.frag changed: update the edit"
    p.write_text(text.replace(_PHONG_END, EDITS[edit]))
    return d


def _scene():
    return Scene(objects=[Object(primitives.sphere(40, 20), MATERIAL_PRESETS["plastic"], shading="phong"),
                          Object(primitives.torus(24, 12, 0.9, 0.3), MATERIAL_PRESETS["shiny"], shading="phong",
                                 translate=(0.6, -0.4, 1.2), rotate=(60, 0, 20), scale=0.6)],
                 lights=[glpipe.Light(position=(2.0, 3.0, 4.0))])


@pytest.mark.parametrize("edit", sorted(EDITS))
def test_derivatives_gl_matches_cpu_model(edit, tmp_path, gl_context):
    d = _edited(tmp_path, edit)
    scene = _scene()
    gl = glpipe.render(scene, 97, 75, backend="gl", shaders=d)        # odd sizes: quads cut by the edge
    ref = glpipe.render(scene, 97, 75, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result, f"{edit}:\n{result.summary()}"
    if edit == "fragcoord":
        drawn = ref.color[..., 3] > 0
        assert (ref.color[drawn][:, :3] == (128, 128, 128)).all()


def test_derivatives_in_the_probe(tmp_path):
    d = _edited(tmp_path, "signed")
    r = glpipe.probe(_scene(), 48, 40, 97, 75, shaders=d)
    assert np.array_equal(r.color.view(np.uint32), r.model_color.view(np.uint32))
