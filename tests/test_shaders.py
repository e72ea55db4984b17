"""The GLSL loader (glpipe.gl.shaders): #include with #line directives, errors, caching, and
compile errors mapped back to file:line with the real driver."""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe import Camera, Light, Material, Object, Scene, ShaderError, primitives  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402
from glpipe.gl.shaders import (GLSL_VERSION, format_compile_error, load_shader,  # noqa: E402
                            packaged_shader_dir)

RED_IN_GREEN = ROOT / "examples" / "red_in_green.toml"


def write(d: Path, name: str, text: str) -> Path:
    p = d / name
    p.write_text(text, encoding="utf-8")
    return p


def scene(shading="phong") -> Scene:
    return Scene(objects=[Object(primitives.sphere(16, 8), Material(), shading=shading)],
                 lights=[Light(position=(3.0, 4.0, 5.0))],
                 camera=Camera(eye=(0.0, 0.0, 4.0)), width=64, height=64, name="test")


def export(d: Path, capsys=None) -> Path:
    assert main(["shaders", "export", str(d)]) == 0
    if capsys is not None:
        capsys.readouterr()
    return d


def insert_line(path: Path, lineno: int, text: str) -> None:
    """Make ``text`` line ``lineno`` (1-based) of ``path``."""
    lines = path.read_text(encoding="utf-8").splitlines()
    lines.insert(lineno - 1, text)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# --------------------------------------------------------------------- include resolution
def test_includes_resolved_with_line_directives(tmp_path):
    main_ = write(tmp_path, "main.frag",
                  '// main\n#include "a.glsl"\nfloat x;\n#include "b.glsl"\nvoid main() {}\n')
    a = write(tmp_path, "a.glsl", '// a\n#include "c.glsl"\nfloat a;\n')
    b = write(tmp_path, "b.glsl", '// b\n#include "c.glsl"\n')
    c = write(tmp_path, "c.glsl", "float c;\n")
    src = load_shader("main.frag", tmp_path, {"B_DEF": "2", "A_DEF": "smooth"})
    assert src.files == tuple(p.resolve() for p in (main_, a, c, b))
    expected = "\n".join([
        GLSL_VERSION,
        "#define A_DEF smooth",
        "#define B_DEF 2",
        "#line 1 0", "// main",
        "#line 1 1", "// a",
        "#line 1 2", "float c;",           # nested include
        "#line 3 1", "float a;",           # back in a.glsl at the line after the #include
        "#line 3 0", "float x;",
        "#line 1 3", "// b",
        "#line 1 2", "float c;",           # c.glsl again: once per include, same string number
        "#line 3 3",
        "#line 5 0", "void main() {}",
    ]) + "\n"
    assert src.text == expected
    assert src.text.count("float c;") == 2
    assert src.locate(2, 1) == (c.resolve(), 1)
    assert src.locate(7, 1) == (None, 1)


def test_defines_follow_version_in_shipped_shader():
    src = load_shader("phong.frag", None, {"INTERP": "flat"})
    lines = src.text.splitlines()
    assert lines[0] == GLSL_VERSION
    assert lines[1] == "#define INTERP flat"
    assert lines[2] == "#line 1 0"
    assert "#include" not in src.text
    names = [p.name for p in src.files]
    assert names == ["phong.frag", "lighting.glsl", "texturing.glsl", "procedural.glsl", "alpha.glsl"]
    body = (packaged_shader_dir() / "lighting.glsl").read_text(encoding="utf-8")
    assert body.splitlines()[27] in src.text   # included text is there verbatim
    frag = (packaged_shader_dir() / "phong.frag").read_text(encoding="utf-8").splitlines()
    k = next(i for i, line in enumerate(frag, 1) if line.strip() == '#include "lighting.glsl"')
    assert f"#line {k + 1} 0" in lines         # phong.frag resumes after its first #include


def test_no_defines(tmp_path):
    write(tmp_path, "x.vert", "void main() {}\n")
    src = load_shader("x.vert", tmp_path)
    assert src.text == f"{GLSL_VERSION}\n#line 1 0\nvoid main() {{}}\n"


# ------------------------------------------------------------------------------ errors
def test_include_cycle_names_the_chain(tmp_path):
    write(tmp_path, "a.glsl", '#include "b.glsl"\n')
    write(tmp_path, "b.glsl", '// b\n#include "a.glsl"\n')
    with pytest.raises(ShaderError, match=r"include cycle: a\.glsl -> b\.glsl -> a\.glsl"):
        load_shader("a.glsl", tmp_path)


def test_self_include_is_a_cycle(tmp_path):
    write(tmp_path, "s.frag", '#include "s.frag"\n')
    with pytest.raises(ShaderError, match=r"include cycle: s\.frag -> s\.frag"):
        load_shader("s.frag", tmp_path)


def test_missing_include_names_file_line_and_name(tmp_path):
    main_ = write(tmp_path, "main.frag", '// one\n// two\n#include "nope.glsl"\nvoid main() {}\n')
    with pytest.raises(ShaderError) as e:
        load_shader("main.frag", tmp_path)
    msg = str(e.value)
    assert f"{main_.resolve()}:3:" in msg
    assert '"nope.glsl"' in msg and "not found" in msg


def test_missing_nested_include_names_the_including_file(tmp_path):
    write(tmp_path, "main.frag", '#include "a.glsl"\nvoid main() {}\n')
    a = write(tmp_path, "a.glsl", '// a\n\n#include "gone.glsl"\n')
    with pytest.raises(ShaderError) as e:
        load_shader("main.frag", tmp_path)
    msg = str(e.value)
    assert f"{a.resolve()}:3:" in msg and "gone.glsl" in msg
    assert "main.frag" in msg   # the chain it was included from


@pytest.mark.parametrize("bad", ["#include foo", "#include <foo.glsl>", '  #  include "x.glsl" extra'])
def test_malformed_include_is_an_error_with_file_line(tmp_path, bad):
    main_ = write(tmp_path, "main.frag", f"// one\n{bad}\nvoid main() {{}}\n")
    with pytest.raises(ShaderError, match="malformed #include") as e:
        load_shader("main.frag", tmp_path)
    assert f"{main_.resolve()}:2:" in str(e.value)


def test_missing_shader_names_directory(tmp_path):
    with pytest.raises(ShaderError, match=r"'nothing\.frag' not found in .*shaders export"):
        load_shader("nothing.frag", tmp_path)


# ----------------------------------------------------------------------------- caching
def test_loader_cached_but_notices_edits(tmp_path):
    p = write(tmp_path, "x.frag", '#include "inc.glsl"\nfloat one;\n')
    inc = write(tmp_path, "inc.glsl", "float i1;\n")
    first = load_shader("x.frag", tmp_path)
    assert load_shader("x.frag", tmp_path) is first      # cached
    st = p.stat()
    p.write_text('#include "inc.glsl"\nfloat two;\n', encoding="utf-8")   # same size
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    second = load_shader("x.frag", tmp_path)
    assert "float two;" in second.text and "float one;" not in second.text
    # an edit to an included file is noticed too
    st = inc.stat()
    inc.write_text("float i2;\n", encoding="utf-8")
    os.utime(inc, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    third = load_shader("x.frag", tmp_path)
    assert "float i2;" in third.text and "float i1;" not in third.text
    # defines are part of the key
    assert load_shader("x.frag", tmp_path, {"K": "1"}).text != third.text



def test_loader_notices_a_rewrite_that_keeps_size_and_mtime(tmp_path):
    """cp -p / rsync -t onto a shader keep its size and modification time; the status-change
    time still moves, and the cache (load_shader's and files_stamp's, which decide whether
    GL's programs are current) must see the edit. Before, the old source was served."""
    import time
    from glpipe.gl.shaders import files_stamp
    p = write(tmp_path, "y.frag", "float one;\n")
    first = load_shader("y.frag", tmp_path)
    stamp = files_stamp([str(p)])
    st = p.stat()
    time.sleep(0.05)
    p.write_text("float two;\n", encoding="utf-8")                  # same size
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))                 # same mtime
    assert (p.stat().st_size, p.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    assert files_stamp([str(p)]) != stamp
    second = load_shader("y.frag", tmp_path)
    assert "float two;" in second.text and "float one;" in first.text

# ---------------------------------------------------------- format_compile_error (no GL)
def test_format_compile_error_maps_string_and_line(tmp_path):
    write(tmp_path, "m.frag", '// m1\n#include "inc.glsl"\nvoid main() {}\n')
    inc = write(tmp_path, "inc.glsl", "// i1\n// i2\nfloat y = 1.0 +;\n// i4\n")
    src = load_shader("m.frag", tmp_path)
    out = format_compile_error("fragment", src, "1:3(17): error: syntax error, unexpected ';'\n")
    assert out.splitlines()[0] == "fragment shader failed to compile or link:"
    assert f"{inc.resolve()}:3:17: error: syntax error, unexpected ';'" in out
    assert re.search(r">\s+3 \| float y = 1\.0 \+;", out)
    # NVIDIA-style log, no column
    out = format_compile_error("fragment", src, "ERROR: 1:3: error C0000: syntax error\n")
    assert f"{inc.resolve()}:3: error C0000: syntax error" in out
    # unparseable lines are kept
    assert "  something else" in format_compile_error("vertex", src, "something else")


def test_format_compile_error_mesa_string_zero(tmp_path):
    """Mesa reports e.g. "`x' undeclared" as string 0 even inside an included file."""
    m = write(tmp_path, "m.frag", '// m1\n#include "inc.glsl"\nvoid main() {}\n')
    inc = write(tmp_path, "inc.glsl", "// i1\nfloat y = bogus_name;\n")
    src = load_shader("m.frag", tmp_path)
    out = format_compile_error("fragment", src, "0:2(11): error: `bogus_name' undeclared\n")
    assert f"{inc.resolve()}:2:11: error: `bogus_name' undeclared" in out
    assert f"{m.resolve()}:2" not in out
    # no identifier to go by: string 0 first, the other candidate listed
    out = format_compile_error("fragment", src, "0:2(1): error: type mismatch\n")
    assert f"{m.resolve()}:2:1: error: type mismatch" in out
    assert f"(or {inc.resolve()}:2:" in out and "float y = bogus_name;" in out


# ------------------------------------------------------------------- with the real driver
def _compile_error(shaders: Path, shading: str) -> str:
    with pytest.raises(ShaderError) as e:
        glpipe.render(scene(shading), 64, 64, backend="gl", shaders=shaders)
    return str(e.value)


@pytest.mark.parametrize("shading,stage", [("phong", "fragment"), ("gouraud", "vertex")])
def test_syntax_error_in_included_file_maps_to_its_line(gl_context, tmp_path, capsys, shading, stage):
    d = export(tmp_path / "sh", capsys)
    line = 45
    bad = "        float broken_here = 1.0 +;"
    insert_line(d / "lighting.glsl", line, bad)
    msg = _compile_error(d, shading)
    path = (d / "lighting.glsl").resolve()
    assert msg.startswith(f"{stage} shader failed to compile")
    assert re.search(rf"^{re.escape(str(path))}:{line}(:\d+)?: .*syntax error", msg, re.M | re.I), msg
    assert re.search(rf"^  >\s*{line} \| {re.escape(bad)}$", msg, re.M), msg


def test_undeclared_identifier_in_included_file_maps_to_its_line(gl_context, tmp_path, capsys):
    """Mesa gives this kind of error string 0; the loader still names lighting.glsl."""
    d = export(tmp_path / "sh", capsys)
    lines = (d / "lighting.glsl").read_text(encoding="utf-8").splitlines()
    line = lines.index("    vec3 m = normalize(normal_eye);") + 2     # inside light_terms()
    insert_line(d / "lighting.glsl", line, "    vec3 q = normalise_typo(normal_eye);")
    msg = _compile_error(d, "phong")
    path = (d / "lighting.glsl").resolve()
    assert re.search(rf"^{re.escape(str(path))}:{line}(:\d+)?: .*normalise_typo", msg, re.M), msg
    assert re.search(rf"^  >\s*{line} \| .*normalise_typo", msg, re.M), msg


def test_error_in_top_level_vert_maps_to_it(gl_context, tmp_path, capsys):
    d = export(tmp_path / "sh", capsys)
    vert = d / "phong.vert"
    lines = vert.read_text(encoding="utf-8").splitlines()
    line = lines.index("{") + 2             # first line of main's body, after the #include
    bad = "    vec4 broken_here = vec4(1.0) +;"
    insert_line(vert, line, bad)
    msg = _compile_error(d, "phong")
    assert msg.startswith("vertex shader failed to compile")
    assert re.search(rf"^{re.escape(str(vert.resolve()))}:{line}(:\d+)?: .*syntax error", msg,
                     re.M | re.I), msg
    assert re.search(rf"^  >\s*{line} \| {re.escape(bad)}$", msg, re.M), msg
    assert "lighting.glsl:" not in msg and "transform.glsl:" not in msg


def test_context_works_after_failed_compile(gl_context, tmp_path, capsys):
    d = export(tmp_path / "sh", capsys)
    main_line = next(i for i, t in enumerate((d / "phong.frag").read_text().splitlines(), 1)
                     if t.startswith("void main()"))
    insert_line(d / "phong.frag", main_line + 2, "    this is not glsl;")
    with pytest.raises(ShaderError):
        glpipe.render(scene("phong"), 64, 64, backend="gl", shaders=d)
    gl = glpipe.render(scene("phong"), 64, 64, backend="gl")
    ref = glpipe.render(scene("phong"), 64, 64, backend="reference")
    assert (gl.color[..., 3] > 0).sum() > 100
    result = glpipe.compare(gl, ref)
    assert result, result.summary()


# ---------------------------------------------------------------------- GLPIPE_SHADERS
def test_glpipe_shaders_missing_dir(gl_context, tmp_path, monkeypatch):
    missing = tmp_path / "no_such_dir"
    monkeypatch.setenv("GLPIPE_SHADERS", str(missing))
    with pytest.raises(ShaderError) as e:
        glpipe.render(scene(), 64, 64, backend="gl")
    msg = str(e.value)
    assert str(missing) in msg and "does not exist" in msg
    assert f"glpipe shaders export {missing}" in msg and "unset GLPIPE_SHADERS" in msg


def test_glpipe_shaders_edited_copy_changes_gl_render(gl_context, tmp_path, monkeypatch, capsys):
    d = export(tmp_path / "sh", capsys)
    light = d / "lighting.glsl"
    text = light.read_text(encoding="utf-8")
    old = "    return clamp(emission + u_global_ambient * rho_a + A * rho_a + D * rho_d + S * rho_s, 0.0, 1.0);"
    assert old in text
    light.write_text(text.replace(old, "    return vec3(1.0, 0.0, 0.0);"), encoding="utf-8")
    before = glpipe.render(scene("phong"), 64, 64, backend="gl")
    monkeypatch.setenv("GLPIPE_SHADERS", str(d))
    for shading in ("phong", "gouraud", "flat"):
        f = glpipe.render(scene(shading), 64, 64, backend="gl")
        covered = f.color[..., 3] > 0
        assert covered.sum() > 100
        assert np.all(f.color[covered][:, :3] == (255, 0, 0)), shading
        assert np.all(f.color[~covered][:, :3] == 0)
    assert not np.all(before.color[before.color[..., 3] > 0][:, :3] == (255, 0, 0))

    # check runs the reference on the CPU model of the same (edited) shaders: they agree
    diff = tmp_path / "d.png"
    rc = main(["check", str(RED_IN_GREEN), "--size", "64x64", "--diff", str(diff)])
    out, err = capsys.readouterr()
    assert rc == 0, out + err
    assert "AGREE" in out and "CPU model" in out
    assert diff.is_file()

    monkeypatch.delenv("GLPIPE_SHADERS")
    after = glpipe.render(scene("phong"), 64, 64, backend="gl")
    assert np.array_equal(after.color, before.color)
