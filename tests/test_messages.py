"""Messages (issue 12, section 5 and item 18): every error is one line naming the file or
option and what to do, never a traceback (unless --debug); exit 2 for usage errors, 1 for
failures, 130 for Ctrl-C; every option has help text."""
from __future__ import annotations

import argparse
import builtins
import os
import re
import resource
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe.errors import MeshError, SceneError  # noqa: E402
from glpipe.formats.objfile import load_obj  # noqa: E402
from glpipe.gl.shaders import ShaderSource, format_compile_error  # noqa: E402
from glpipe.tools import cli  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402

RED_IN_GREEN = ROOT / "examples" / "red_in_green.toml"


def one_line(err: str, *must: str) -> str:
    """The single non-empty stderr line; no traceback; contains every string in ``must``."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for m in must:
        assert m in lines[0], lines[0]
    return lines[0]


def run_cli(*args, env=None, preexec_fn=None, timeout=120, **kw):
    e = {k: v for k, v in os.environ.items() if k != "GLPIPE_SHADERS"}
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "glpipe", *map(str, args)], capture_output=True,
                          text=True, env=e, preexec_fn=preexec_fn, timeout=timeout, **kw)


# ------------------------------------------------------------------------ scene files
def test_toml_nested_1000_deep(tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text("background = " + "[" * 1000 + "]" * 1000 + "\n")
    assert main(["render", str(f), "-o", str(tmp_path / "x.png")]) == 1
    one_line(capsys.readouterr().err, str(f), "nested too deeply")


def test_toml_5000_digit_integer(tmp_path, capsys):
    f = tmp_path / "big.toml"
    f.write_text('description = "x"\nwidth = ' + "9" * 5000 + "\n")
    assert main(["render", str(f), "-o", str(tmp_path / "x.png")]) == 1
    one_line(capsys.readouterr().err, str(f), "line 2", "5000 digits")


def test_4300_digit_numbers_are_abbreviated(tmp_path, capsys):
    for text in ("width = " + "9" * 4300, "background = [" + "9" * 4300 + ", 0, 0]"):
        f = tmp_path / "long.toml"
        f.write_text(text + "\n")
        assert main(["render", str(f), "-o", str(tmp_path / "x.png")]) == 1
        line = one_line(capsys.readouterr().err, str(f), "4300 digits")
        assert len(line) < 300, line


def test_size_with_5000_digits_is_abbreviated(capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", "s.toml", "-o", "x.png", "--size", "9" * 5000 + "x2"])
    assert e.value.code == 2
    assert len(one_line(capsys.readouterr().err, "--size")) < 300


def test_size_0x0_must_be_positive(capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", "s.toml", "-o", "x.png", "--size", "0x0"])
    assert e.value.code == 2
    one_line(capsys.readouterr().err, "--size", "must be positive")


# ---------------------------------------------------------------------------- compare
def _png_claiming(path: Path, width: int, height: int) -> Path:
    """A valid 1x1 PNG whose IHDR then says ``width`` x ``height``."""
    Image.new("RGB", (1, 1)).save(path, format="PNG")
    data = bytearray(path.read_bytes())
    ihdr = data[12:29]                              # b"IHDR" + 13 bytes
    ihdr[4:12] = struct.pack(">II", width, height)
    data[12:29] = ihdr
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(ihdr)))
    path.write_bytes(bytes(data))
    return path


def test_compare_decompression_bomb(tmp_path, capsys):
    bomb = _png_claiming(tmp_path / "bomb.png", 100000, 100000)
    ok = tmp_path / "ok.png"
    Image.new("RGB", (4, 4)).save(ok)
    assert main(["compare", str(ok), str(bomb)]) == 1
    one_line(capsys.readouterr().err, str(bomb), "compare smaller images")


def test_compare_and_golden_of_an_empty_or_non_image_file_say_so(tmp_path, capsys):
    """A 0-byte or text file given to `glpipe compare`, or as a golden, said "cannot identify
    image file <_io.BufferedReader name=3>": Pillow's name for the open file, not a reason."""
    from glpipe.errors import GlpipeError
    from glpipe.testing.regression import load_png
    ok = tmp_path / "ok.png"
    Image.new("RGB", (4, 4)).save(ok)
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    text = tmp_path / "text.png"
    text.write_text("not a png\n")
    for bad, why in ((empty, "empty (0 bytes)"), (text, "not an image file")):
        assert main(["compare", str(ok), str(bad)]) == 1
        line = one_line(capsys.readouterr().err, str(bad), why)
        assert "BufferedReader" not in line, line
        with pytest.raises(GlpipeError) as e:
            load_png(bad)
        assert why in str(e.value) and "BufferedReader" not in str(e.value), str(e.value)


def test_compare_negative_tolerance_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["compare", "a.png", "b.png", "--tolerance", "-3"])
    assert e.value.code == 2
    one_line(capsys.readouterr().err, "--tolerance", "0 to 255")


# ---------------------------------------------------------------------------- memory
def _limit_memory(mib):
    def pre():
        resource.setrlimit(resource.RLIMIT_AS, (mib << 20, mib << 20))
    return pre


def test_reference_render_out_of_memory(tmp_path):
    r = run_cli("render", RED_IN_GREEN, "-o", tmp_path / "m.png", "--size", "16000x16000",
                "--backend", "reference", env={"OPENBLAS_NUM_THREADS": "1"},
                preexec_fn=_limit_memory(1024))
    assert r.returncode == 1, r.stderr
    # refused before allocating, naming the limit it measured (reference/render.py memory check)
    one_line(r.stderr, "16000x16000", "RLIMIT_AS", "smaller")


def test_gl_render_out_of_memory(gl_context, tmp_path):
    if gl_context.max_size < 16000:
        pytest.skip(f"the driver's largest framebuffer ({gl_context.max_size}) fits in the limit")
    size = 16000
    r = run_cli("render", RED_IN_GREEN, "-o", tmp_path / "m.png", "--size", f"{size}x{size}",
                env={"OPENBLAS_NUM_THREADS": "1"}, preexec_fn=_limit_memory(2048))
    assert r.returncode == 1, r.stderr
    one_line(r.stderr, f"{size}x{size}", "smaller")


def test_memory_error_at_the_boundary_is_one_line(monkeypatch, capsys):
    def boom(args):
        raise MemoryError()
    monkeypatch.setattr(cli, "cmd_render", boom)
    monkeypatch.setattr(cli.argparse.ArgumentParser, "parse_args",
                        lambda self, argv=None, ns=None: argparse.Namespace(
                            func=boom, command="render", size=(640, 480)))
    assert main([]) == 1
    one_line(capsys.readouterr().err, "out of memory", "640x480", "--size")


# ---------------------------------------------------------------------------- outputs
def test_output_into_read_only_folder(tmp_path, monkeypatch, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:
        # root writes anywhere: refuse creating files in ro/ as the kernel would for a user
        real_open, real_os_open = builtins.open, os.open

        def refuse(path):
            if Path(os.fsdecode(path)).parent == ro:
                raise PermissionError(13, "Permission denied", os.fsdecode(path))

        def fake_open(file, mode="r", *a, **kw):
            if isinstance(file, (str, bytes, os.PathLike)) and any(c in mode for c in "wxa+"):
                refuse(file)
            return real_open(file, mode, *a, **kw)

        def fake_os_open(path, flags, *a, **kw):
            if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
                refuse(path)
            return real_os_open(path, flags, *a, **kw)
        monkeypatch.setattr(builtins, "open", fake_open)
        monkeypatch.setattr(os, "open", fake_os_open)
    try:
        rc = main(["render", str(RED_IN_GREEN), "-o", str(ro / "x.png"), "--size", "16x16",
                   "--backend", "reference"])
    finally:
        ro.chmod(0o755)
    assert rc == 1
    one_line(capsys.readouterr().err, str(ro), "Permission denied", "folder you can write to")


def test_output_whose_parent_is_a_file(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["render", str(RED_IN_GREEN), "-o", str(f / "x.png"), "--backend", "reference"])
    assert e.value.code == 2
    one_line(capsys.readouterr().err, "-o", str(f), "is a file")


def test_output_empty_name(capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", str(RED_IN_GREEN), "-o", "", "--backend", "reference"])
    assert e.value.code == 2
    one_line(capsys.readouterr().err, "-o", "empty name")


def test_os_error_escaping_a_command_is_one_line(monkeypatch, capsys):
    def boom(args):
        raise FileExistsError(17, "File exists", "/tmp/some/file")
    monkeypatch.setattr(cli.argparse.ArgumentParser, "parse_args",
                        lambda self, argv=None, ns=None: argparse.Namespace(func=boom, command="x"))
    assert main([]) == 1
    one_line(capsys.readouterr().err, "/tmp/some/file", "is a file where a folder is needed")


# --------------------------------------------------------------------------- gallery
def test_gallery_ctrl_c_exits_130_in_one_line(tmp_path, monkeypatch, capsys):
    from glpipe.tools import batch

    def interrupted(*a, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(batch, "render_batch", interrupted)
    assert main(["gallery", str(RED_IN_GREEN), "-o", str(tmp_path / "g")]) == 130
    one_line(capsys.readouterr().err, "interrupted")


def test_gallery_missing_scene_does_not_say_wrote_0(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main(["gallery", str(missing), "-o", str(tmp_path / "g"), "--jobs", "1"]) == 1
    out, err = capsys.readouterr()
    assert "wrote 0" not in out
    one_line(err, str(missing))


# ------------------------------------------------------------------- shaders export
def test_shaders_export_onto_the_shipped_folder(capsys):
    from glpipe.gl.shaders import packaged_shader_dir
    shipped = packaged_shader_dir()
    before = {p.name: p.stat().st_mtime_ns for p in shipped.iterdir()}
    assert main(["shaders", "export", str(shipped)]) == 2
    one_line(capsys.readouterr().err, str(shipped.resolve()), "another folder")
    assert {p.name: p.stat().st_mtime_ns for p in shipped.iterdir()} == before


def test_shaders_export_onto_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["shaders", "export", str(f)])
    assert e.value.code == 2
    one_line(capsys.readouterr().err, str(f), "not a folder")


# ---------------------------------------------------------------------- broken pipes
@pytest.mark.parametrize("cmd", [["info"], ["check", str(RED_IN_GREEN), "--size", "16x16"]])
def test_closed_stdout_is_no_traceback(gl_context, tmp_path, cmd):
    """`glpipe info | head -1`: the reader closes the pipe before glpipe writes."""
    env = {k: v for k, v in os.environ.items() if k != "GLPIPE_SHADERS"}
    env["PYTHONPATH"] = str(ROOT)
    p = subprocess.Popen([sys.executable, "-m", "glpipe", *cmd], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    p.stdout.close()
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err and "Exception ignored" not in err, err
    assert p.returncode == 1


# ------------------------------------------------------------------------- backends
def test_glpipe_backend_reference_renders_with_the_reference(tmp_path):
    out = tmp_path / "r.png"
    r = run_cli("render", RED_IN_GREEN, "-o", out, "--size", "24x16",
                env={"GLPIPE_BACKEND": "reference"})
    assert r.returncode == 0, r.stderr
    assert "reference" in r.stdout and out.is_file()


def test_glpipe_backend_reference_for_check_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setenv("GLPIPE_BACKEND", "reference")
    assert main(["check", str(RED_IN_GREEN), "--size", "16x16"]) == 2
    one_line(capsys.readouterr().err, "GLPIPE_BACKEND", "egl or osmesa")


def test_reference_with_shaders_runs_them(tmp_path, capsys):
    """--backend reference --shaders DIR runs the CPU model of DIR (glpipe.reference.glsl): an edit
    shows in the image, and nothing is said about DIR being unused."""
    assert main(["shaders", "export", str(tmp_path / "sh")]) == 0
    capsys.readouterr()
    args = ["--size", "16x16", "--backend", "reference", "--shaders", str(tmp_path / "sh")]
    assert main(["render", str(RED_IN_GREEN), "-o", str(tmp_path / "x.png"), *args]) == 0
    assert "not used" not in capsys.readouterr().err
    frag = tmp_path / "sh" / "vertex_lit.frag"
    # both the two-sided and the one-sided (SINGLE_SIDED) colour lines
    frag.write_text(frag.read_text()
                    .replace("f_color = vec4(SCREEN(gl_FrontFacing ? v_color : v_color_back), 1.0);",
                             "f_color = vec4(1.0, 0.0, 1.0, 1.0);")
                    .replace("f_color = vec4(SCREEN(v_color), 1.0);", "f_color = vec4(1.0, 0.0, 1.0, 1.0);"))
    assert main(["render", str(RED_IN_GREEN), "-o", str(tmp_path / "y.png"), *args]) == 0
    from PIL import Image
    a, b = (np.asarray(Image.open(tmp_path / f)) for f in ("x.png", "y.png"))
    assert (b.reshape(-1, b.shape[-1])[:, :3] == (255, 0, 255)).all(axis=1).any()
    assert not np.array_equal(a, b)


# ------------------------------------------------------------------------------ OBJ
def test_obj_number_with_underscore_is_refused(tmp_path):
    f = tmp_path / "u.obj"
    f.write_text("v 1_0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r'u\.obj:1: v: "1_0" is not a number'):
        load_obj(f)
    f.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\ns 1_0\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r"u\.obj:4: s needs a smoothing group number"):
        load_obj(f)
    (tmp_path / "u.mtl").write_text("newmtl a\nKd 1_0 0 0\n")
    f.write_text("mtllib u.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r"u\.mtl:2: Kd needs 3 numbers"):
        load_obj(f)
    # what OBJ does allow still reads
    f.write_text("v 1e1 -.5 5.\nv +1 0 0\nv 0 1E+0 0\nf 1 2 3\n")
    assert load_obj(f).mesh.positions[0].tolist() == [10.0, -0.5, 5.0]


def test_obj_face_index_of_5000_digits(tmp_path):
    f = tmp_path / "big.obj"
    f.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 " + "3" * 5000 + "\n")
    with pytest.raises(MeshError, match=r"big\.obj:4: vertex index of 5000 digits out of range") as e:
        load_obj(f)
    assert len(str(e.value)) < 300


def test_missing_obj_is_named_by_absolute_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "models/nope.obj"\n')
    assert main(["render", "s.toml", "-o", "x.png", "--backend", "reference"]) == 1
    one_line(capsys.readouterr().err, str(tmp_path / "models" / "nope.obj"))
    with pytest.raises(MeshError, match=re.escape(str(tmp_path / "models" / "nope.obj"))):
        load_obj("models/nope.obj")


# -------------------------------------------------------------------------- shaders
def test_shader_candidate_list_is_grouped_and_no_file_said_once(tmp_path):
    """A Mesa log for one mistyped identifier: the error, its 24 candidates, all in source
    string 0 on a line that three files have."""
    files = []
    for name in ("main.vert", "lighting.glsl", "texturing.glsl"):
        p = tmp_path / name
        p.write_text("".join(f"// {name} line {k}\n" for k in range(1, 11)))
        files.append(p)
    src = ShaderSource("", tuple(files))
    protos = [f"{t} clamp({t}, {t}, {t})" for t in
              ("float vec2 vec3 vec4 int ivec2 ivec3 ivec4 uint uvec2 uvec3 uvec4".split())] * 2
    log = ("0:5(9): error: no matching function for call to `clamp(error, float, float)'; "
           "candidates are:\n" + "".join(f"0:5(9): error:    {p}\n" for p in protos)
           + "0:5(2): error: `return' with wrong type error\n")
    out = format_compile_error("vertex", src, log)
    lines = out.splitlines()
    assert len(lines) < 25, out
    assert out.count("names no file") == 1
    assert out.count("candidates are:") == 1 and all(p in out for p in set(protos))
    assert out.count("float clamp(float, float, float)") == 2       # listed twice in the log
    assert out.count(f"(or {files[1]}:5") == 1 and out.count(f"(or {files[2]}:5") == 1


# ------------------------------------------------------------------- boundary, --debug
def test_debug_shows_the_traceback(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    for argv in (["--debug", "render", str(missing), "-o", "x.png"],
                 ["render", str(missing), "-o", "x.png", "--debug"]):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "Traceback" in err and "SceneError" in err
        assert err.rstrip().splitlines()[-1].startswith("glpipe: error: ")
    assert main(["render", str(missing), "-o", "x.png"]) == 1
    one_line(capsys.readouterr().err, str(missing))


def test_unexpected_exception_is_one_line_asking_for_debug(monkeypatch, capsys):
    def bug(args):
        raise RuntimeError("x" * 5000)
    monkeypatch.setattr(cli.argparse.ArgumentParser, "parse_args",
                        lambda self, argv=None, ns=None: argparse.Namespace(func=bug, command="x"))
    assert main([]) == 1
    assert len(one_line(capsys.readouterr().err, "RuntimeError", "--debug")) < 400


# ---------------------------------------------------------------------------- CLI 18
def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"glpipe {glpipe.__version__}"


def test_info_prints_glpipe_version(gl_context, capsys):
    assert main(["info"]) == 0
    assert re.search(rf"^glpipe: +{re.escape(glpipe.__version__)}$", capsys.readouterr().out, re.M)


def _parsers(parser=None, path=("glpipe",)):
    parser = parser or cli.build_parser()
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sp in action.choices.items():
                yield from _parsers(sp, path + (name,))


def test_every_option_of_every_subcommand_has_help():
    missing = []
    seen = 0
    for path, parser in _parsers():
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            seen += 1
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert seen > 40 and not missing, missing


def test_no_restructuredtext_literals_in_help():
    for path, parser in _parsers():
        text = parser.format_help()
        assert "``" not in text, (path, text)


def test_gl_backend_is_an_alias_of_backend():
    p = cli.build_parser()
    for cmd in (["check", "s.toml"], ["gallery"]):
        a = p.parse_args(cmd + ["--gl-backend", "osmesa"])
        b = p.parse_args(cmd + ["--backend", "osmesa"])
        assert a.gl_backend == b.gl_backend == "osmesa"
    batch = ["batch", "s.toml", "-o", "out"]
    a = p.parse_args(batch + ["--backend", "both", "--gl-backend", "osmesa"])
    b = p.parse_args(batch + ["--backend", "both", "--backend", "osmesa"])
    assert (a.backend, a.gl_backend) == (b.backend, b.gl_backend) == ("both", "osmesa")
    a = p.parse_args(batch + ["--backend", "egl"])
    assert (a.backend, a.gl_backend) == ("gl", "egl")
    a = p.parse_args(batch + ["--backend", "reference"])
    assert (a.backend, a.gl_backend) == ("reference", "gl")
    assert p.parse_args(batch).backend == "gl"


# ------------------------------------------------------------ issue 22.13: messages
def _stl(count: int, triangles: int = 1, header: bytes = b"glpipe test") -> bytes:
    tri = np.array([0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0], "<f4").tobytes() + b"\0\0"
    return header.ljust(80, b" ") + struct.pack("<I", count) + tri * triangles


@pytest.mark.parametrize("count", [0, 2, 10 ** 8, 0xFFFFFFFF])
@pytest.mark.parametrize("header", [b"glpipe test", b"solid exported"])
def test_binary_stl_with_a_wrong_triangle_count_says_so(tmp_path, capsys, count, header):
    """A binary STL whose header's triangle count is wrong went to trimesh's ASCII reader
    ("ModuleNotFoundError: No module named 'charset_normalizer'", or "no triangles"); the
    count, the size it needs and the size there is are said instead. A header starting with
    "solid" (many exporters write one) is still binary: its triangles hold NUL bytes."""
    pytest.importorskip("trimesh")
    stl = tmp_path / "part.stl"
    stl.write_bytes(_stl(count, header=header))
    assert main(["render", str(stl), "-o", str(tmp_path / "o.png"), "--backend", "reference",
                 "--size", "16x16"]) == 1
    line = one_line(capsys.readouterr().err, str(stl), f"a binary STL whose header says {count} triangles",
                    f"({84 + 50 * count} bytes with the 84-byte header), but the file has 134 bytes, room "
                    "for 1 triangle", "triangle count (bytes 80-83) is wrong")
    assert "trimesh" not in line and "charset" not in line
    assert not (tmp_path / "o.png").exists()


def test_stl_files_that_are_right_still_render_and_a_short_one_is_named(tmp_path, capsys):
    pytest.importorskip("trimesh")
    good = tmp_path / "good.stl"
    good.write_bytes(_stl(1, header=b"solid but binary"))
    ascii_stl = tmp_path / "text.stl"
    ascii_stl.write_text("solid t\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n"
                         "   vertex 0 1 0\n  endloop\n endfacet\nendsolid t\n")
    for f in (good, ascii_stl):
        assert main(["render", str(f), "-o", str(tmp_path / f"{f.stem}.png"), "--backend", "reference",
                     "--size", "16x16"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert np.array_equal(np.asarray(Image.open(tmp_path / "good.png")),
                          np.asarray(Image.open(tmp_path / "text.png")))
    short = tmp_path / "short.stl"
    short.write_bytes(b"\x00" * 40)
    assert main(["render", str(short), "-o", str(tmp_path / "s.png"), "--backend", "reference"]) == 1
    one_line(capsys.readouterr().err, "40 bytes, too short for a binary STL", "not ASCII STL")


def _tetrahedron(tmp_path) -> Path:
    obj = tmp_path / "tet.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    return obj


def test_probe_takes_a_mesh_file_as_render_does(tmp_path, capsys):
    """`probe model.glb` said "not valid UTF-8 (TOML files must be UTF-8)": a mesh file is now
    framed as `render` frames it, and the pixel probed is the one `render` draws."""
    from glpipe.formats.scenefile import scene_from_mesh_file
    obj = _tetrahedron(tmp_path)
    meshes = [obj]
    trimesh = pytest.importorskip("trimesh")
    glb = tmp_path / "box.glb"
    glb.write_bytes(trimesh.creation.box().export(file_type="glb"))
    meshes.append(glb)
    for mesh in meshes:
        assert main(["probe", str(mesh), "--pixel", "16,12", "--size", "32x24"]) == 0
        out = capsys.readouterr().out
        assert "pixel (16, 12) (row 0 = top): object 0" in out and "inputs:" in out, out
        frame = glpipe.render(scene_from_mesh_file(mesh, 32, 24), 32, 24, backend="reference")
        colour = re.search(r"output colour \(RGBA\): \(([^)]*)\)", out).group(1)
        rgb = [float(c) for c in colour.split(",")][:3]
        assert np.allclose(np.round(np.array(rgb) * 255), frame.color[12, 16, :3], atol=1)


def test_batch_takes_a_mesh_file_as_render_does(tmp_path, capsys):
    """`batch model.obj` said "invalid TOML": mesh files render as `glpipe render` renders them."""
    obj = _tetrahedron(tmp_path)
    assert main(["batch", str(obj), "-o", str(tmp_path / "out"), "--size", "32x24", "--backend",
                 "reference", "-j", "1"]) == 0, capsys.readouterr().err
    assert main(["render", str(obj), "-o", str(tmp_path / "one.png"), "--size", "32x24", "--backend",
                 "reference"]) == 0
    capsys.readouterr()
    assert np.array_equal(np.asarray(Image.open(tmp_path / "out" / "tet.png")),
                          np.asarray(Image.open(tmp_path / "one.png")))


@pytest.mark.parametrize("value", ["-1", " -7"])
def test_negative_glpipe_egl_device_names_the_variable(monkeypatch, tmp_path, capsys, value):
    """GLPIPE_EGL_DEVICE=-1 was reported as `device=-1`, an argument nobody gave."""
    monkeypatch.setenv("GLPIPE_EGL_DEVICE", value)
    assert main(["render", str(RED_IN_GREEN), "-o", str(tmp_path / "o.png"), "--size", "16x16"]) == 1
    line = one_line(capsys.readouterr().err, f"GLPIPE_EGL_DEVICE={value.strip()!r} is not a device index",
                    "or unset it")
    assert "device=" not in line


def test_glpipe_egl_device_with_another_backend_names_the_variable(monkeypatch, tmp_path, capsys):
    """GLPIPE_EGL_DEVICE=99 with --backend osmesa refused the render as "device 99 selects an
    EGL device", not saying where the device came from."""
    monkeypatch.setenv("GLPIPE_EGL_DEVICE", "99")
    assert main(["render", str(RED_IN_GREEN), "-o", str(tmp_path / "o.png"), "--size", "16x16",
                 "--backend", "osmesa"]) == 1
    one_line(capsys.readouterr().err, "GLPIPE_EGL_DEVICE=99 selects an EGL device, and backend 'osmesa' uses none",
             "unset GLPIPE_EGL_DEVICE to render with osmesa")


@pytest.mark.parametrize("where", ["option", "variable"])
def test_shaders_naming_a_file_says_it_is_a_file(gl_context, monkeypatch, tmp_path, capsys, where):
    """--shaders (or $GLPIPE_SHADERS) naming a file said the directory "does not exist" and
    suggested `glpipe shaders export` into that file, which cannot work."""
    f = tmp_path / "lighting.glsl"
    f.write_text("// not a folder\n")
    argv = ["render", str(RED_IN_GREEN), "-o", str(tmp_path / "o.png"), "--size", "16x16"]
    if where == "option":
        argv += ["--shaders", str(f)]
    else:
        monkeypatch.setenv("GLPIPE_SHADERS", str(f))
    assert main(argv) == 1
    line = one_line(capsys.readouterr().err, f"shader directory {f}", "is a file, not a folder",
                    "`glpipe shaders export DIR` copies the shipped ones into a new folder DIR",
                    "--shaders" if where == "option" else "GLPIPE_SHADERS")
    assert "does not exist" not in line and f"export {f}" not in line
    if where == "option":
        assert "unset GLPIPE_SHADERS" not in line


FRONT_AND_BACK = """
width = 48
height = 32
[[lights]]
position = [3.0, 4.0, 5.0]
[[objects]]
mesh = "sphere"
mesh_params = { slices = 12, stacks = 6 }
translate = [-1.1, 0.0, 0.0]
shading = "phong"
two_sided = true
[[objects]]
mesh = "plane"
translate = [1.1, 0.0, 0.0]
rotate = [-60.0, 0.0, 0.0]
shading = "phong"
two_sided = true
"""


def test_probe_var_takes_the_built_in_inputs_pixel_lists(tmp_path, capsys):
    """`probe --pixel` lists gl_FrontFacing among the inputs, and `--var gl_FrontFacing` was
    refused ("no fragment shader variable or input of that name"). It is now the value the
    pixel probe shows, at every pixel: 1 on the sphere's front, 0 on the plane's back."""
    from glpipe.tools.probe import probe
    scene_file = tmp_path / "s.toml"
    scene_file.write_text(FRONT_AND_BACK)
    out = tmp_path / "ff.npy"
    assert main(["probe", str(scene_file), "--var", "gl_FrontFacing", "-o", str(out), "--npy"]) == 0
    capsys.readouterr()
    v = np.load(out)
    assert v.shape == (32, 48) and set(np.unique(v[np.isfinite(v)])) == {0.0, 1.0}
    scene = glpipe.load_scene(scene_file)
    for want in (0.0, 1.0):
        y, x = map(int, np.argwhere(v == want)[0])
        p = probe(scene, x, y)
        assert p.value("gl_FrontFacing") == bool(want) and p.front_facing == bool(want)
    # a declared input was taken before; a name that is no input still is not
    assert main(["probe", str(scene_file), "--var", "v_normal_eye", "-o", str(out), "--npy"]) == 0
    assert main(["probe", str(scene_file), "--var", "gl_NoSuchInput", "-o", str(out), "--npy"]) == 2
    one_line(capsys.readouterr().err, "--var gl_NoSuchInput: no fragment shader variable or input")
