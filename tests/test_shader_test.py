"""glpipe's own .shader_test files (tests/data/shader_tests/, one per construct the piglit
runner found the CPU model getting wrong) on both backends: each passes on the driver and on
the model, and the model's probed pixels equal the driver's. Plus the runner itself: the
parser, the compatibility mapping, SKIP for what a backend lacks, a test that must fail."""
from __future__ import annotations

from pathlib import Path

import pytest

from glpipe.testing import shader_test as st

DATA = Path(__file__).parent / "data" / "shader_tests"
FILES = sorted(DATA.glob("*.shader_test"))


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_project_shader_tests_pass_on_both_backends(path):
    c = st.run(path, "both")
    assert c.gl.status == st.PASS, c.gl.reason
    assert c.reference.status == st.PASS, c.reference.reason
    assert c.equal is True, c.first_difference


def _write(tmp_path, text, name="t.shader_test"):
    p = tmp_path / name
    p.write_text(text)
    return p


SIMPLE = """[require]
GLSL >= 1.10

[vertex shader]
void main() { gl_Position = gl_Vertex; }

[fragment shader]
uniform vec4 c;
void main() { gl_FragColor = c; }

[test]
uniform vec4 c 0.0 1.0 0.0 1.0
draw rect -1 -1 2 2
probe all rgba %s
"""


def test_a_wrong_expectation_fails_on_both_backends(tmp_path):
    c = st.run(_write(tmp_path, SIMPLE % "1.0 0.0 0.0 1.0"), "both")
    assert c.gl.status == c.reference.status == st.FAIL
    assert "pixel (0, 0)" in c.gl.reason and "expected (1.0, 0.0, 0.0, 1.0)" in c.gl.reason
    assert c.equal is True          # both drew green: the same pixels


def test_a_right_expectation_passes(tmp_path):
    c = st.run(_write(tmp_path, SIMPLE % "0.0 1.0 0.0 1.0"), "both")
    assert (c.gl.status, c.reference.status, c.equal) == (st.PASS, st.PASS, True)


def test_geometry_shader_and_missing_extension_are_skip(tmp_path):
    g = SIMPLE.replace("[fragment shader]", "[geometry shader]\n#version 150\nvoid main() {}\n\n[fragment shader]")
    c = st.run(_write(tmp_path, g % "0 1 0 1"), "both")
    assert c.gl.status == c.reference.status == st.SKIP
    assert "geometry" in c.gl.reason
    e = SIMPLE.replace("GLSL >= 1.10", "GLSL >= 1.10\nGL_NV_no_such_extension")
    c = st.run(_write(tmp_path, e % "0 1 0 1"), "both")
    assert c.gl.status == st.SKIP and "GL_NV_no_such_extension" in c.gl.reason


def test_compat_builtins_map_to_core_with_file_lines():
    text, attrs, mats, cur = st.compat_to_core(
        "#version 120\nvarying vec4 v;\nvoid main() {\n\tgl_Position = gl_ModelViewProjectionMatrix * gl_Vertex;\n"
        "\tv = gl_Color;\n\tgl_TexCoord[0] = gl_MultiTexCoord0;\n}\n", 10, "vertex")
    assert text.startswith("#version 330 core\n")
    assert "in vec4 piglit_vertex;" in text and "uniform mat4 piglit_ModelViewProjectionMatrix;" in text
    assert "out vec4 v;" in text and "out vec4 piglit_TexCoord0;" in text
    assert cur["piglit_Color"] == (1.0, 1.0, 1.0, 1.0)         # GL's current colour
    assert "#line 11 0\nout vec4 v;" in text                    # the shader's line 2 is the file's 11


def test_model_error_names_the_construct_and_file_line(tmp_path):
    t = SIMPLE.replace("void main() { gl_FragColor = c; }",
                       "void main() { gl_FragColor = c * gl_PointCoord.x; }").replace("GLSL >= 1.10", "GLSL >= 1.50")
    t = t.replace("uniform vec4 c;", "#version 150\nuniform vec4 c;\nout vec4 o;").replace("gl_FragColor", "o")
    t = t.replace("void main() { gl_Position = gl_Vertex; }", "#version 150\nin vec4 piglit_vertex;\n"
                  "void main() { gl_Position = piglit_vertex; }")
    r = st.run(_write(tmp_path, t % "0 0 0 1"), "reference").reference
    assert r.status == st.SKIP
    assert "gl_PointCoord" in r.reason and "t.shader_test:" in r.reason, r.reason


def test_cli_shader_test_exit_status_and_junit(tmp_path):
    from glpipe.tools.cli import main
    good = _write(tmp_path, SIMPLE % "0 1 0 1", "good.shader_test")
    bad = _write(tmp_path, SIMPLE % "1 0 0 1", "bad.shader_test")
    xml = tmp_path / "out.xml"
    assert main(["shader-test", str(good), "--backend", "reference"]) == 0
    assert main(["shader-test", str(tmp_path), "--junit", str(xml)]) == 1
    assert "<failure" in xml.read_text() and "good.shader_test[gl]" in xml.read_text()


def test_corpus_script_prints_the_table(tmp_path):
    """benchmarks/piglit.py on the project's own tests (GLPIPE_PIGLIT pointing at the checkout)."""
    import json
    import os
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "r.json"
    env = {**os.environ, "GLPIPE_PIGLIT": str(root), "PYTHONPATH": str(root)}
    p = subprocess.run([sys.executable, str(root / "benchmarks" / "piglit.py"), "tests/data/shader_tests",
                        "--json", str(out)], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr
    n = len(FILES)
    assert f"| {n} | {n} | 0 | {n} | {n} | {n} / {n} |" in p.stdout, p.stdout
    recs = json.loads(out.read_text())
    assert len(recs) == n and all(r["equal"] is True for r in recs)


_BLOCK_FS = """#version 330 core
struct S { float x; };
layout(%s) uniform B { S s; float y; vec2 v2[2]; float z; mat2 m2; float w; vec3 t; float u; };
out vec4 f;
void main() { f = vec4(s.x, y, v2[1]) + vec4(z, m2[1].x, w, t.x + u); }
"""
_BLOCK_NAMES = ["s.x", "y", "v2[0]", "z", "m2", "w", "t", "u"]
_STD140 = [0, 16, 32, 64, 80, 112, 128, 140]
_STD430 = [0, 4, 8, 24, 32, 48, 64, 76]


@pytest.mark.parametrize("layout", ["std140", "shared", "packed"])
def test_driver_lays_out_shared_and_packed_blocks_as_std430(gl_context, layout):
    """The layout the runner fills uniform buffers by and compile.py's note states, from the
    driver itself: Mesa 22.3 gives shared and packed blocks std430's offsets and strides."""
    ctx = gl_context.ctx
    gl_context.make_current()
    prog = ctx.program(vertex_shader="#version 330 core\nvoid main() { gl_Position = vec4(0.0); }",
                       fragment_shader=_BLOCK_FS % layout)
    try:
        gl = st.gl_functions(gl_context)
        got = [st.block_member_layout(gl, prog.glo, n) for n in _BLOCK_NAMES]
    finally:
        prog.release()
    assert [g[1] for g in got] == (_STD140 if layout == "std140" else _STD430)
    assert (got[2][2], got[4][3]) == ((16, 16) if layout == "std140" else (8, 8))      # vec2[] and mat2 strides
