"""``compare`` looks at everything it claims to check (issue 21, part 4): alpha, colour where
nothing is drawn, 16-bit depth PNGs at 16 bits, and no mixing of kinds; in both modes. Each
test is one reported case, failing before the fix."""
from __future__ import annotations

import dataclasses
import struct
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
from glpipe import Camera, Light, Material, Object, Scene, primitives  # noqa: E402
from glpipe.reference import conformance as model  # noqa: E402
from glpipe.testing import conformance  # noqa: E402
from glpipe.testing import comparison  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402

EX = ROOT / "examples"
SIZE = 48


def save(path: Path, arr: np.ndarray) -> Path:
    Image.fromarray(arr).save(path)
    return path


def only_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


def png16(path: Path, arr: np.ndarray, colour_type: int) -> Path:
    """A 16-bit PNG written by hand (Pillow writes no 16-bit colour PNG): colour_type 0
    greyscale, 2 RGB, 4 grey + alpha, 6 RGBA; filter 0 on every row."""
    h, w = arr.shape[:2]
    raw = b"".join(b"\x00" + arr[y].astype(">u2").tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", w, h, 16, colour_type, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
                     + chunk(b"IEND", b""))
    return path


def scene_of(mesh, shading="phong", background=(0.0, 0.0, 0.0)) -> Scene:
    return Scene(objects=(Object(mesh, Material(), shading=shading),), lights=(Light(position=(3.0, 4.0, 5.0)),),
                 camera=Camera(eye=(0.0, 1.0, 4.0)), background=background, name="channels")


# ----------------------------------------------------------------- glpipe compare, images
def test_cli_alpha_difference_is_a_difference(tmp_path, capsys):
    """Two PNGs differing only in alpha (255 vs 128) said AGREE, exact 100%, exit 0."""
    a = np.zeros((8, 8, 4), np.uint8)
    a[..., :3], a[..., 3] = 100, 255
    b = a.copy()
    b[..., 3] = 128
    assert main(["compare", str(save(tmp_path / "a.png", a)), str(save(tmp_path / "b.png", b))]) == 1
    out = capsys.readouterr().out
    assert "DIFFER" in out and "exact 0.000%" in out
    assert "alpha: max difference 127/255 at x=0, y=0" in out and "64 pixels over 1/255" in out
    # alpha is a channel under --tolerance like the others
    assert main(["compare", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--tolerance", "127"]) == 0


def test_cli_colour_where_alpha_is_0_is_compared(tmp_path, capsys):
    """RGB differences where alpha is 0 passed: a frame shows its clear colour there."""
    a = np.zeros((8, 8, 4), np.uint8)
    a[..., :3] = 100
    b = a.copy()
    b[2, 3, 0] = 200
    assert main(["compare", str(save(tmp_path / "a.png", a)), str(save(tmp_path / "b.png", b))]) == 1
    out = capsys.readouterr().out
    assert "DIFFER" in out and "max difference 100/255 at x=3, y=2" in out and "1 pixels over 1/255" in out
    # the same image without alpha against it: alpha 255 everywhere vs 0, a coverage difference
    assert main(["compare", str(tmp_path / "a.png"), str(save(tmp_path / "rgb.png", a[..., :3].copy()))]) == 1
    assert "64 covered by only one" in capsys.readouterr().out


def _depth_pngs(tmp_path, capsys):
    paths = {}
    for name in ("sphere", "cube"):
        toml = tmp_path / f"{name}.toml"
        toml.write_text(f'[camera]\neye = [0.0, 1.0, 4.0]\n[[lights]]\nposition = [3.0, 4.0, 5.0]\n'
                        f'[[objects]]\nmesh = "{name}"\n')
        assert main(["render", str(toml), "-o", str(tmp_path / f"{name}.png"), "--size", "32x32",
                     "--backend", "reference", "--passes", "depth"]) == 0
        paths[name] = tmp_path / f"{name}.depth.png"
    capsys.readouterr()
    return paths


def test_cli_depth_pngs_are_compared_at_16_bits(tmp_path, capsys):
    """Two different depth PNGs (a sphere's and a cube's) said AGREE 100%: read as RGBA, every
    value over 255 became 255."""
    p = _depth_pngs(tmp_path, capsys)
    assert main(["compare", str(p["sphere"]), str(p["cube"])]) == 1
    out = capsys.readouterr().out
    assert "DIFFER" in out and "steps of 1/65535" in out and "colour" not in out
    assert main(["compare", str(p["sphere"]), str(p["sphere"]), "--diff", str(tmp_path / "d.png")]) == 0
    out = capsys.readouterr().out
    assert "AGREE" in out and "exact 100.000%" in out and "max difference 0 steps" in out
    assert np.asarray(Image.open(tmp_path / "d.png")).shape == (32, 32, 3)


def test_depth_policy_at_the_files_precision(tmp_path):
    """One step of 1/65535 (the policy's one unit of 2^-24 rounded to 16 bits) is allowed, two
    are not, and 65535 (far, nothing drawn) against a drawn value is a coverage difference."""
    frame = glpipe.render(scene_of(primitives.sphere()), 32, 32, backend="reference")
    frame.save(tmp_path / "d.png", "depth")
    q = np.asarray(Image.open(tmp_path / "d.png")).astype(np.int32)
    drawn = np.argwhere(q < 65535)
    y, x = drawn[len(drawn) // 2]
    for step, ok in ((1, True), (2, False)):
        r = q.copy()
        r[y, x] += step
        result = comparison.compare_depth(q, r)
        assert bool(result) is ok and result.over_tolerance == (0 if ok else 1)
    r = q.copy()
    r[y, x] = 65535
    result = comparison.compare_depth(q, r)
    assert not result and result.coverage_mismatch == 1
    # the file holds what load_depth_png reads back
    assert np.allclose(glpipe.formats.files.load_depth_png(tmp_path / "d.png"), q / 65535)


def test_cli_refuses_a_colour_image_against_a_depth_png(tmp_path, capsys):
    """A 16-bit grey PNG of the same picture as an 8-bit RGB one DIFFERed by 155/255: two
    kinds of image, refused in one line naming each file's kind and what to compare."""
    grey = save(tmp_path / "g16.png", np.full((8, 8), 40000, np.uint16))
    rgb = save(tmp_path / "rgb.png", np.full((8, 8, 3), 155, np.uint8))
    assert main(["compare", str(grey), str(rgb)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    line = only_error_line(captured.err)
    assert str(grey) in line and str(rgb) in line
    assert "16-bit greyscale (depth)" in line and "8-bit colour" in line and "of one kind" in line


@pytest.mark.parametrize("colour_type, words", [(2, "16-bit RGB PNG"), (6, "16-bit RGBA PNG"),
                                                (4, "16-bit greyscale with alpha PNG")])
def test_cli_refuses_16_bit_colour_pngs(tmp_path, capsys, colour_type, words):
    """Pillow reads a 16-bit colour PNG as 8-bit RGB without a word: refused, not cut."""
    channels = {2: 3, 4: 2, 6: 4}[colour_type]
    p = png16(tmp_path / "c16.png", np.full((4, 4, channels), 40000, np.uint16), colour_type)
    assert main(["compare", str(p), str(p)]) == 1
    line = only_error_line(capsys.readouterr().err)
    assert str(p) in line and words in line and "8 bits" in line


def test_cli_grey_and_rgb_8_bit_still_compare(tmp_path, capsys):
    """8-bit greyscale against the same picture in RGB: both colour, they agree."""
    grey = save(tmp_path / "g.png", np.full((8, 8), 155, np.uint8))
    rgb = save(tmp_path / "rgb.png", np.full((8, 8, 3), 155, np.uint8))
    assert main(["compare", str(grey), str(rgb)]) == 0
    assert "AGREE" in capsys.readouterr().out


# ----------------------------------------------------------------------- frames, exact mode
def _frames(scene, gl=True, samples=1):
    ref = glpipe.render(scene, SIZE, SIZE, backend="reference", samples=samples)
    return (glpipe.render(scene, SIZE, SIZE, samples=samples) if gl else ref), ref


def test_one_pixel_alpha_200_fails_both_modes():
    """A frame with alpha 200 on one drawn pixel passed both modes."""
    scene = scene_of(primitives.sphere())
    frame, ref = _frames(scene, gl=False)
    ys, xs = np.nonzero(frame.color[..., 3] == 255)
    y, x = ys[len(ys) // 2], xs[len(xs) // 2]
    color = frame.color.copy()
    color[y, x, 3] = 200
    bad = dataclasses.replace(frame, color=color)
    exact = glpipe.compare(bad, ref, mode="exact")
    assert not exact and exact.alpha_over_tolerance == 1 and exact.max_alpha_diff == 55
    assert f"alpha: max difference 55/255 at x={x}, y={y}" in exact.summary()
    assert exact.mismatch[y, x] and exact.mismatch.sum() == 1
    conf = glpipe.compare(bad, scene, mode="conformance")
    assert not conf and conf.coverage_violations == 1 and conf.alpha_violations == 1
    assert "of which alpha 1" in conf.summary()
    assert f"({x}, {y}) row 0 = top: alpha 200, must be 255 (covered)" in conf.summary()
    # and the frame as it was passes both
    assert glpipe.compare(frame, ref, mode="exact") and glpipe.compare(frame, scene, mode="conformance")


def test_alpha_on_an_empty_or_either_pixel():
    """Single-sample conformance: 0 where surely not covered, 255 or 0 where it may be either,
    never a value between."""
    scene = scene_of(primitives.sphere())
    frame = glpipe.render(scene, SIZE, SIZE, backend="reference")
    allowed = conformance.allowed_for(scene, frame, subpixel_bits=4)
    empty = np.argwhere(allowed.coverage == model.NOT_COVERED)[0]
    either = np.argwhere(allowed.coverage == model.EITHER)
    assert len(either)
    # empty: any alpha but 0 says drawn, a coverage violation
    for (y, x), value, ok, alpha_bad in ((empty, 128, False, 0), (empty, 0, True, 0), (either[0], 128, False, 1)):
        color = frame.color.copy()
        color[y, x, 3] = value
        result = conformance.check(dataclasses.replace(frame, color=color), allowed)
        assert bool(result) is ok, result.summary()
        assert result.coverage_violations == (not ok) and result.alpha_violations == alpha_bad
    assert "alpha 128, must be 255 or 0 (may be covered or not)" in result.summary()
    # an "either" pixel drawn (255 with its colour) or empty (0 with the clear colour) passes
    y, x = either[0]
    for a in (0, 255):
        color = frame.color.copy()
        color[y, x, 3] = a
        color[y, x, :3] = frame.color[y, x, :3] if a == frame.color[y, x, 3] else allowed.color_lo[y, x]
        assert conformance.check(dataclasses.replace(frame, color=color), allowed).alpha_violations == 0


def test_background_colour_where_nothing_is_drawn_is_compared():
    """Two frames whose clear colours differ: exact mode compared colour only where both drew."""
    a = glpipe.render(scene_of(primitives.sphere()), SIZE, SIZE, backend="reference")
    b = glpipe.render(scene_of(primitives.sphere(), background=(0.5, 0.0, 0.0)), SIZE, SIZE, backend="reference")
    result = glpipe.compare(a, b, mode="exact")
    assert not result and result.coverage_mismatch == 0 and result.max_color_diff == 128
    assert result.over_tolerance == int((a.color[..., 3] == 0).sum())


def test_depth_only_frames_compare_their_depth():
    """A depth-only frame draws no alpha: its coverage is depth < 1 (Frame.mask), so two
    depth-only frames of different scenes differ."""
    a = glpipe.render(scene_of(primitives.sphere()), SIZE, SIZE, backend="reference", depth_only=True)
    b = glpipe.render(scene_of(primitives.cube()), SIZE, SIZE, backend="reference", depth_only=True)
    result = glpipe.compare(a, b, mode="exact")
    assert not result and result.coverage_a == int(a.mask.sum()) and result.coverage_mismatch > 0
    assert result.max_depth_diff > 0
    assert glpipe.compare(a, a, mode="exact")


def test_gl_frames_agree_with_the_reference_alpha_included(gl_context):
    """GL and the reference both write 255 where drawn and 0 elsewhere (and, multisampled, the
    covered fraction): their frames still agree, single- and multisampled."""
    scene = glpipe.load_scene(EX / "interpenetrating.toml")
    for samples in (1, 4):
        gl, ref = _frames(scene, samples=samples)
        result = glpipe.compare(gl, ref, mode="exact")
        assert result and result.max_alpha_diff == 0, result.summary()
        assert glpipe.compare(gl, scene, mode="conformance")
    # a multisampled edge pixel one sample short differs by 63 or 64 in alpha
    partial = np.argwhere((gl.color[..., 3] > 0) & (gl.color[..., 3] < 255))
    assert len(partial)
    y, x = partial[0]
    color = gl.color.copy()
    color[y, x, 3] = 255 if color[y, x, 3] >= 191 else color[y, x, 3] + 64
    result = glpipe.compare(dataclasses.replace(gl, color=color), ref, mode="exact")
    assert not result and result.alpha_over_tolerance == 1 and "alpha: max difference" in result.summary()


def test_shader_writing_alpha_half_differs_in_both_modes(tmp_path, gl_context):
    """A fragment shader writing alpha 0.5: GL stores 128 where the stock shaders' reference
    (and allowed set) has 255, which both modes passed. Against the CPU model of the same
    shaders, which writes the shader's alpha as GL does, and their allowed set, it passes."""
    from tests.test_glsl_model import phong_with_line
    p, _ = phong_with_line(tmp_path / "half-alpha", "    f_color.a = 0.5;")
    edited = p.parent
    scene = scene_of(primitives.sphere())
    gl = glpipe.render(scene, SIZE, SIZE, shaders=edited)
    drawn = gl.color[..., 3] > 0
    assert drawn.any() and set(np.unique(gl.color[..., 3][drawn])) <= {127, 128}
    stock = glpipe.render(scene, SIZE, SIZE, backend="reference")
    exact = glpipe.compare(gl, stock, mode="exact")
    assert not exact and exact.coverage_mismatch == 0 and exact.alpha_over_tolerance == int(drawn.sum())
    assert exact.max_color_diff <= 1 and "alpha: max difference 12" in exact.summary()
    conf = glpipe.compare(gl, scene, mode="conformance")
    assert not conf and conf.alpha_violations == int(drawn.sum()) and conf.color_violations == 0
    assert "alpha 128, must be 255 (covered)" in conf.summary()
    # the same shaders' reference and allowed set: GL conforms
    model_ref = glpipe.render(scene, SIZE, SIZE, backend="reference", shaders=edited)
    assert glpipe.compare(gl, model_ref, mode="exact", scene=scene, shaders=edited)
    same = glpipe.compare(gl, scene, mode="conformance", shaders=edited)
    assert same, same.summary()
    allowed = conformance.allowed_for(scene, gl, shaders=edited)
    assert allowed.drawn_alpha_lo[drawn].min() == 127 and allowed.drawn_alpha_hi[drawn].max() == 128
    # ... and there alpha 255 is the violation
    color = gl.color.copy()
    y, x = np.argwhere(drawn)[0]
    color[y, x, 3] = 255
    bad = conformance.check(dataclasses.replace(gl, color=color), allowed)
    assert not bad and bad.alpha_violations == 1 and "must be in [127, 128] (covered)" in bad.summary()


def test_compare_arrays_without_alpha_is_alpha_255():
    """An RGB image has alpha 255 everywhere: against an RGBA one of the same picture drawn
    everywhere, no difference; against alpha 254, one step (within the tolerance)."""
    rgb = np.full((4, 4, 3), 9, np.uint8)
    rgba = np.concatenate([rgb, np.full((4, 4, 1), 255, np.uint8)], axis=2)
    assert comparison.compare_arrays(rgb, rgba).exact_fraction == 1.0
    rgba[0, 0, 3] = 254
    r = comparison.compare_arrays(rgb, rgba)
    assert r and r.max_alpha_diff == 1 and not comparison.compare_arrays(rgb, rgba, color_tolerance=0)
