"""Procedural textures: shaders/procedural.glsl on llvmpipe against glpipe.scene.procedural in NumPy,
bit for bit, plus parameter packing and what the textures look like.

The driver is llvmpipe (LLVM, float32 SIMD). The GLSL uses only operations that llvmpipe rounds
exactly like IEEE float32 (+, -, *, /, sqrt, floor, fract, min, comparisons, integer ops), and
llvmpipe computes a*b + c as two roundings (no fused multiply-add: checked below); it also runs
with subnormals flushed to zero (DAZ/FTZ), which glpipe.scene.procedural mirrors. So the two
implementations agree exactly — on every pixel, for every kind, including the pixels that sit on
checker edges, mortar lines and ring boundaries. Nothing here is compared with a tolerance.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from glpipe.errors import SceneError  # noqa: E402
from glpipe.scene.procedural import DEFAULTS, KINDS, pack_params, procedural_texture  # noqa: E402
from glpipe.gl.shaders import load_shader  # noqa: E402

GLSL = ROOT / "shaders" / "procedural.glsl"
W = H = 256
F32 = np.float32

VERTEX = """#version 330 core
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 0.0, 1.0); }
"""
# Two triangles covering NDC [-1, 1]^2.
QUAD = np.array([-1, -1, 1, -1, -1, 1, -1, 1, 1, -1, 1, 1], dtype="f4")

# st from the pixel position: gl_FragCoord.xy * u_mul + u_add, every term exact in float32.
FRAG_GRID = """
#include "procedural.glsl"
uniform int u_kind;
uniform vec4 u_p0;
uniform vec4 u_p1;
uniform vec3 u_color_a;
uniform vec3 u_color_b;
uniform vec2 u_mul;
uniform vec2 u_add;
out vec4 frag;
void main()
{
    vec2 st = gl_FragCoord.xy * u_mul + u_add;
    frag = procedural_texture(u_kind, st, u_p0, u_p1, u_color_a, u_color_b);
}
"""
# st read from an RGBA32F texture, one texel per pixel: any float32 values at all.
FRAG_FETCH = """
#include "procedural.glsl"
uniform int u_kind;
uniform vec4 u_p0;
uniform vec4 u_p1;
uniform vec3 u_color_a;
uniform vec3 u_color_b;
uniform sampler2D u_st;
out vec4 frag;
void main()
{
    vec2 st = texelFetch(u_st, ivec2(gl_FragCoord.xy), 0).xy;
    frag = procedural_texture(u_kind, st, u_p0, u_p1, u_color_a, u_color_b);
}
"""
# Probes of the driver's arithmetic: operands a texel, results a pixel.
FRAG_PROBE = """#version 330 core
uniform sampler2D u_st;
out vec4 frag;
void main()
{
    vec4 a = texelFetch(u_st, ivec2(gl_FragCoord.xy), 0);
    frag = vec4(a.x * a.y + a.z, fract(a.w), a.x * a.y, floor(a.z));
}
"""
FRAG_COORD = """#version 330 core
out vec4 frag;
void main() { frag = vec4(gl_FragCoord.xy, 0.0, 1.0); }
"""

PARAM_SETS = {
    "radial": [{}, {"radius": 0.37, "outside": 0.05, "color_a": [0.9, 0.3, 0.1],
                    "color_b": [0.1, 0.2, 0.7]}],
    "checker": [{}, {"color_a": [0.3, 0.6, 0.9], "color_b": [0.7, 0.1, 0.2]}],
    "bricks": [{}, {"brick_width": 0.37, "brick_height": 0.21, "mortar": 0.031},
               {"brick_width": 0.5, "brick_height": 0.25, "mortar": 0.0625,
                "color_a": [0.6, 0.2, 0.1], "color_b": [0.5, 0.5, 0.5]},
               # bricks larger than 1: a tiny normal st gives a subnormal st / size, flushed to 0
               {"brick_width": 2.5, "brick_height": 1.5, "mortar": 0.2}],
    "wood": [{}, {"center": [0.13, 0.71], "rings": 11.3, "wobble": 0.23,
                  "color_a": [0.9, 0.7, 0.4], "color_b": [0.3, 0.2, 0.1]},
             {"center": [0.0, 0.0], "rings": 3.0, "wobble": -0.4}],
}
CASES = [pytest.param(kind, params, id=f"{kind}-{i}")
         for kind, sets in PARAM_SETS.items() for i, params in enumerate(sets)]
# (mul, add): st = (pixel + 0.5) * mul + add; 3/128 spans [-2.49, 3.49] over 256 pixels.
GRIDS = [pytest.param((3 / 128, 3 / 128), (-2.5, -2.5), id="3/128"),
         pytest.param((1 / 64, 1 / 32), (-1.75, -3.0), id="1/64x1/32")]


# ------------------------------------------------------------------------ helpers
@pytest.fixture
def ctx(gl_context):
    gl_context.make_current()
    return gl_context.ctx


@pytest.fixture(scope="module")
def shader_dir(tmp_path_factory) -> Path:
    """A shader directory holding a copy of procedural.glsl and the two test wrappers."""
    d = tmp_path_factory.mktemp("procedural_shaders")
    shutil.copy(GLSL, d / "procedural.glsl")
    (d / "grid.frag").write_text(FRAG_GRID, encoding="utf-8")
    (d / "fetch.frag").write_text(FRAG_FETCH, encoding="utf-8")
    return d


def draw(ctx, fragment: str, uniforms: dict, st_texels: np.ndarray | None = None) -> np.ndarray:
    """Draw the full-screen quad into a W x H RGBA32F framebuffer; (H, W, 4) float32, row 0 = bottom."""
    objs = []
    try:
        prog = ctx.program(vertex_shader=VERTEX, fragment_shader=fragment)
        objs.append(prog)
        for name, value in uniforms.items():
            if name in prog:
                prog[name].value = value
        vbo = ctx.buffer(QUAD.tobytes())
        objs.append(vbo)
        vao = ctx.vertex_array(prog, [(vbo, "2f", "in_pos")])
        objs.append(vao)
        if st_texels is not None:
            tin = ctx.texture((W, H), 4, np.ascontiguousarray(st_texels, "f4").tobytes(), dtype="f4")
            objs.append(tin)
            tin.filter = (ctx.NEAREST, ctx.NEAREST)
            tin.use(0)
            if "u_st" in prog:
                prog["u_st"].value = 0
        tex = ctx.texture((W, H), 4, dtype="f4")
        objs.append(tex)
        fbo = ctx.framebuffer([tex])
        objs.append(fbo)
        fbo.use()
        ctx.viewport = (0, 0, W, H)
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render()
        out = np.frombuffer(fbo.read(components=4, dtype="f4"), dtype="f4").reshape(H, W, 4).copy()
    finally:
        ctx.detect_framebuffer(0).use()             # never leave a deleted framebuffer bound
        for o in reversed(objs):
            o.release()
    return out


def texture_uniforms(kind: str, params: dict) -> dict:
    p0, p1, ca, cb = pack_params(kind, params)
    return {"u_kind": KINDS[kind], "u_p0": tuple(p0.tolist()), "u_p1": tuple(p1.tolist()),
            "u_color_a": tuple(ca.tolist()), "u_color_b": tuple(cb.tolist())}


def reference(kind: str, params: dict, st: np.ndarray) -> np.ndarray:
    return procedural_texture(KINDS[kind], st, *pack_params(kind, params))


def grid_st(mul, add) -> np.ndarray:
    """(H*W, 2) st of each pixel centre in row-major order (row 0 = bottom), as the shader computes it."""
    x = (np.arange(W, dtype=F32) + F32(0.5)) * F32(mul[0]) + F32(add[0])
    y = (np.arange(H, dtype=F32) + F32(0.5)) * F32(mul[1]) + F32(add[1])
    s, t = np.meshgrid(x, y)
    return np.stack([s, t], axis=-1).reshape(-1, 2)


def assert_bit_exact(gl: np.ndarray, ref: np.ndarray, what: str):
    gl = gl.reshape(-1, 4)
    bad = np.any(gl != ref, axis=1)
    assert not bad.any(), (f"{what}: {int(bad.sum())} of {bad.size} pixels differ, max |diff| "
                           f"{np.abs(gl - ref).max():.3g}; first at pixel {int(np.argmax(bad))}: "
                           f"gl {gl[bad][0]} vs numpy {ref[bad][0]}")


def fma(a, b, c):
    """A fused multiply-add in float32: one rounding of the exact a*b + c."""
    return (np.asarray(a, np.float64) * np.asarray(b, np.float64) + np.asarray(c, np.float64)).astype(F32)


# ---------------------------------------------------------- what the driver computes
def test_fragcoord_is_the_pixel_centre(ctx):
    out = draw(ctx, FRAG_COORD, {})
    ys, xs = np.mgrid[0:H, 0:W].astype(F32)
    assert np.array_equal(out[..., 0], xs + F32(0.5))
    assert np.array_equal(out[..., 1], ys + F32(0.5))


def test_llvmpipe_arithmetic_no_fma_exact_fract_denormals_flushed(ctx):
    """The premises of the bit-exact mirror: llvmpipe does not contract a*b + c into an fma
    (the emulated fma differs on a good share of random operands, the two-rounding result on
    none); fract(x) is exactly x - floor(x), 1.0 for a tiny negative x; and subnormal operands
    count as zero (DAZ/FTZ): floor(-1e-45) is 0 on llvmpipe, which glpipe.scene.procedural mirrors."""
    rng = np.random.default_rng(11)
    a = rng.standard_normal((H, W, 4)).astype(F32)
    a[: H // 2, :, 3] = -rng.uniform(0.0, 1e-7, (H // 2, W)).astype(F32)   # fract(-tiny) rounds to 1
    a[: H // 4, :, 2] = -F32(1e-45)                                        # subnormal
    a[H // 4: H // 2, :, :2] = (F32(1.5e-38), F32(0.5))                    # subnormal product
    out = draw(ctx, FRAG_PROBE, {}, st_texels=a)
    x, y, z, w = (a[..., i] for i in range(4))
    ftz = lambda v: np.where(np.abs(v) < np.finfo(F32).tiny, F32(0), v)  # noqa: E731
    zf = ftz(z)                                                            # z as llvmpipe reads it
    assert np.array_equal(out[..., 0], ftz(x * y) + zf)
    assert np.array_equal(out[..., 3], np.floor(zf))
    assert np.all(out[: H // 4, :, 3] == 0.0)                             # NumPy's floor says -1
    assert np.mean(out[..., 0] != fma(x, y, z)) > 0.1
    assert np.array_equal(out[..., 1], w - np.floor(w))
    assert np.array_equal(out[..., 2], ftz(x * y))
    assert np.all(out[H // 4: H // 2, :, 2] == 0.0)                       # NumPy's says 7.5e-39
    assert (out[: H // 2, :, 1] == 1.0).any()


# -------------------------------------------------------------- GL == NumPy, exactly
@pytest.mark.parametrize("mul,add", GRIDS)
@pytest.mark.parametrize("kind,params", CASES)
def test_gl_matches_numpy_on_a_pixel_grid(ctx, shader_dir, kind, params, mul, add):
    src = load_shader("grid.frag", directory=shader_dir).text
    gl = draw(ctx, src, {**texture_uniforms(kind, params), "u_mul": mul, "u_add": add})
    st = grid_st(mul, add)
    assert st.min() < -1.5 and st.max() > 3.0       # several repetitions, negative ones included
    assert_bit_exact(gl, reference(kind, params, st), f"{kind} {params} grid {mul}")


def _awkward_st(seed: int) -> np.ndarray:
    """Random float32 st in about [-2.5, 3.5], exact multiples of 1/16 and 1/64 (on edges, joints and
    cell centres), the float32 neighbours of integers and of mortar-sized offsets, and tiny values
    (subnormal, or normal with a subnormal quotient) that llvmpipe flushes to zero."""
    rng = np.random.default_rng(seed)
    n = W * H
    q = n // 5
    parts = [rng.uniform(-2.5, 3.5, (q, 2)),
             rng.integers(-40, 56, (q, 2)) / 16.0,
             rng.integers(-160, 224, (q, 2)) / 64.0]
    ints = rng.integers(-3, 4, (q, 2)).astype(F32)
    near = np.where(rng.random(ints.shape) < 0.5, np.nextafter(ints, F32(-9)), np.nextafter(ints, F32(9)))
    parts.append(near + np.where(rng.random(ints.shape) < 0.25, F32(0.05), F32(0.0)))
    tiny = (rng.choice([-1.0, 1.0], (n - 4 * q, 2)) * 10.0 ** rng.uniform(-45, -36, (n - 4 * q, 2)))
    parts.append(np.where(rng.random(tiny.shape) < 0.5, tiny, rng.uniform(-2.5, 3.5, tiny.shape)))
    st = np.concatenate([p.astype(F32) for p in parts])
    return st[rng.permutation(n)]


@pytest.mark.parametrize("kind,params", CASES)
def test_gl_matches_numpy_on_arbitrary_float32_st(ctx, shader_dir, kind, params):
    st = _awkward_st(sum(map(ord, kind)))
    texels = np.zeros((H, W, 4), F32)
    texels[..., :2] = st.reshape(H, W, 2)
    src = load_shader("fetch.frag", directory=shader_dir).text
    gl = draw(ctx, src, texture_uniforms(kind, params), st_texels=texels)
    assert_bit_exact(gl, reference(kind, params, st), f"{kind} {params} arbitrary st")


def test_the_comparison_would_see_a_fused_multiply_add(ctx, shader_dir):
    """Guard against a vacuous pass: had llvmpipe fused radial's ds*ds + dt*dt and the colour
    blend, random st would have told the implementations apart."""
    params = {"radius": 0.37, "color_a": [0.9, 0.3, 0.1], "color_b": [0.1, 0.2, 0.7]}
    st = np.random.default_rng(3).uniform(-2.5, 3.5, (W * H, 2)).astype(F32)
    texels = np.zeros((H, W, 4), F32)
    texels[..., :2] = st.reshape(H, W, 2)
    gl = draw(ctx, load_shader("fetch.frag", directory=shader_dir).text,
              texture_uniforms("radial", params), st_texels=texels).reshape(-1, 4)
    p0, _, ca, cb = pack_params("radial", params)
    f = st - np.floor(st)
    ds, dt = f[:, 0] - F32(0.5), f[:, 1] - F32(0.5)
    r = np.sqrt(fma(ds, ds, dt * dt))
    v = np.where(r < p0[0], F32(1) - r / p0[0], p0[1]).astype(F32)
    fused = fma(v[:, None], (ca - cb)[None, :], cb[None, :])
    assert np.mean(np.any(gl[:, :3] != fused, axis=1)) > 0.05


# ------------------------------------------------------------------- pack_params
def test_defaults_table_is_complete():
    assert set(DEFAULTS) == set(KINDS) == {"radial", "checker", "bricks", "wood"}
    assert KINDS == {"radial": 1, "checker": 2, "bricks": 3, "wood": 4}
    for kind, table in DEFAULTS.items():
        assert {"color_a", "color_b"} <= set(table)
        for name, (default, doc) in table.items():
            assert isinstance(doc, str) and doc, (kind, name)
    assert set(DEFAULTS["radial"]) == {"radius", "outside", "color_a", "color_b"}
    assert set(DEFAULTS["checker"]) == {"color_a", "color_b"}
    assert set(DEFAULTS["bricks"]) == {"brick_width", "brick_height", "mortar", "color_a", "color_b"}
    assert set(DEFAULTS["wood"]) == {"center", "rings", "wobble", "color_a", "color_b"}


@pytest.mark.parametrize("kind,p0", [("radial", [0.3, 0.2, 0, 0]), ("checker", [0, 0, 0, 0]),
                                     ("bricks", [1.0, 0.5, 0.05, 0]), ("wood", [0.5, 0.5, 8, 0.1])])
def test_pack_params_defaults(kind, p0):
    out = pack_params(kind, {})
    assert [a.shape for a in out] == [(4,), (4,), (3,), (3,)]
    assert all(a.dtype == np.float32 for a in out)
    assert np.array_equal(out[0], np.array(p0, F32))
    assert np.array_equal(out[1], np.zeros(4, F32))
    assert np.array_equal(out[2], np.array(DEFAULTS[kind]["color_a"][0], F32))
    assert np.array_equal(out[3], np.array(DEFAULTS[kind]["color_b"][0], F32))
    assert all(np.array_equal(a, b) for a, b in zip(out, pack_params(kind)))


def test_pack_params_overrides():
    p0, p1, ca, cb = pack_params("wood", {"center": [0.25, 0.75], "rings": 4, "wobble": -0.5,
                                          "color_b": (0.0, 0.5, 1.0)})
    assert np.array_equal(p0, np.array([0.25, 0.75, 4.0, -0.5], F32))
    assert np.array_equal(ca, np.array(DEFAULTS["wood"]["color_a"][0], F32))
    assert np.array_equal(cb, np.array([0.0, 0.5, 1.0], F32))
    p0, *_ = pack_params("bricks", {"mortar": 0, "brick_height": np.float64(0.25)})
    assert np.array_equal(p0, np.array([1.0, 0.25, 0.0, 0.0], F32))
    p0, _, ca, _ = pack_params("radial", {"radius": 0.5, "color_a": np.array([0.5, 0.5, 0.5])})
    assert p0[0] == F32(0.5) and np.array_equal(ca, np.full(3, 0.5, F32))


def test_pack_params_unknown_parameter_suggests_the_name():
    with pytest.raises(SceneError, match=r"'mortr'.*did you mean 'mortar'"):
        pack_params("bricks", {"mortr": 0.1})
    with pytest.raises(SceneError, match=r"'colour_a'.*did you mean 'color_a'"):
        pack_params("checker", {"colour_a": [1, 0, 0]})
    with pytest.raises(SceneError, match=r"'radius'") as e:          # not a bricks parameter
        pack_params("bricks", {"radius": 0.1})
    assert "brick_width" in str(e.value)                             # lists what bricks takes
    with pytest.raises(SceneError, match=r"'brick'.*did you mean 'bricks'"):
        pack_params("brick", {})


@pytest.mark.parametrize("kind,params,match", [
    ("radial", {"color_a": [1, 0]}, r"color_a.*3 numbers, got 2"),
    ("radial", {"color_b": [1, 0, 0, 1]}, r"color_b.*3 numbers, got 4"),
    ("wood", {"center": [0.5]}, r"center.*2 numbers, got 1"),
    ("wood", {"center": 0.5}, r"center"),
    ("checker", {"color_a": "red"}, r"color_a"),
    ("radial", {"radius": "big"}, r"radius.*must be a number"),
    ("radial", {"radius": True}, r"radius.*must be a number"),
    ("radial", {"radius": [0.3]}, r"radius.*must be a number"),
    ("radial", {"radius": 0.0}, r"radius.*> 0"),
    ("radial", {"outside": 1.5}, r"outside.*\[0, 1\]"),
    ("bricks", {"mortar": -0.1}, r"mortar.*>= 0"),
    ("bricks", {"brick_width": float("nan")}, r"brick_width.*finite"),
    ("wood", {"rings": -2}, r"rings.*> 0"),
    ("checker", {"color_b": [0, 0, 2]}, r"color_b.*\[0, 1\]"),
])
def test_pack_params_rejects_bad_values(kind, params, match):
    with pytest.raises(SceneError, match=match):
        pack_params(kind, params)


def test_procedural_texture_interface():
    st = np.array([[0.5, 0.5], [1.5, 0.5]], np.float64)             # converted to float32
    a = procedural_texture(2, st, *pack_params("checker", {}))
    b = procedural_texture("checker", st.astype(F32), *pack_params("checker", {}))
    assert a.dtype == np.float32 and a.shape == (2, 4) and np.array_equal(a, b)
    assert procedural_texture(1, np.zeros((0, 2), F32), *pack_params("radial", {})).shape == (0, 4)
    with pytest.raises(ValueError, match="kind"):
        procedural_texture(7, st, *pack_params("checker", {}))
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        procedural_texture(2, np.zeros((4, 3), F32), *pack_params("checker", {}))


# --------------------------------------------------------------- how they look
def _tex(kind, params, st):
    return reference(kind, params, np.asarray(st, F32))


def test_every_texture_is_opaque_and_within_its_colours():
    st = grid_st((3 / 128, 3 / 128), (-2.5, -2.5))
    for kind, sets in PARAM_SETS.items():
        for params in sets:
            out = _tex(kind, params, st)
            _, _, ca, cb = pack_params(kind, params)
            assert np.all(out[:, 3] == 1.0)
            lo, hi = np.minimum(ca, cb), np.maximum(ca, cb)
            assert np.all(out[:, :3] >= lo - 1e-6) and np.all(out[:, :3] <= hi + 1e-6), (kind, params)


def test_radial_is_the_lectures_tex():
    # centre of each repetition: value 1 (white); beyond r = 0.3: 0.2; in between 1 - r/0.3
    out = _tex("radial", {}, [[0.5, 0.5], [2.5, -1.5], [0.0, 0.0], [0.95, 0.5], [0.65, 0.5], [0.5, 0.35]])
    assert np.array_equal(out[:2, :3], np.ones((2, 3), F32))
    assert np.array_equal(out[2:4, :3], np.full((2, 3), F32(0.2)))
    np.testing.assert_allclose(out[4:, :3], 0.5, atol=1e-6)
    assert np.all(out[..., 0] == out[..., 1]) and np.all(out[..., 1] == out[..., 2])   # grey
    # values fall off monotonically from the centre
    s = np.linspace(0.5, 0.79, 30, dtype=F32)
    v = _tex("radial", {}, np.stack([s, np.full_like(s, 0.5)], 1))[:, 0]
    assert np.all(np.diff(v[s < 0.8]) <= 0)


def test_checker_has_two_colours_in_a_checkerboard():
    ca, cb = [0.3, 0.6, 0.9], [0.7, 0.1, 0.2]
    st = grid_st((3 / 128, 3 / 128), (-2.5, -2.5))
    out = _tex("checker", {"color_a": ca, "color_b": cb}, st)
    colours = np.unique(out[:, :3], axis=0)
    assert colours.shape == (2, 3)
    even = (np.floor(st[:, 0]) + np.floor(st[:, 1])) % 2 == 0
    assert np.array_equal(out[even, :3], np.broadcast_to(np.array(ca, F32), (even.sum(), 3)))
    assert np.array_equal(out[~even, :3], np.broadcast_to(np.array(cb, F32), ((~even).sum(), 3)))
    # neighbours across an edge differ, including across s = 0 and t = 0
    pts = _tex("checker", {}, [[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.001, 2.001]])
    assert pts[:, 0].tolist() == [1.0, 0.0, 0.0, 1.0, 0.0]


def test_bricks_rows_are_offset_by_half_a_brick():
    m = pack_params("bricks", {})[3]
    is_mortar = lambda st: np.all(_tex("bricks", {}, st)[:, :3] == m, axis=1).tolist()  # noqa: E731
    # row 0 (t in [0, 0.5)): vertical joints at s = 0, 1, 2 ...; row 1 and row -1: at s = 0.5, 1.5 ...
    assert is_mortar([[0.02, 0.25], [1.02, 0.25], [0.52, 0.25]]) == [True, True, False]
    assert is_mortar([[0.02, 0.75], [0.52, 0.75], [1.52, 0.75]]) == [False, True, True]
    assert is_mortar([[0.52, -0.25], [0.02, -0.25], [0.52, -0.75]]) == [True, False, False]
    # horizontal joints along the bottom of every row
    assert is_mortar([[0.3, 0.52], [0.3, 0.02], [0.3, -0.48], [0.3, 0.45]]) == [True, True, True, False]
    # mortar covers 1 - (1 - 0.05/1)(1 - 0.05/0.5) = 14.5 % of the wall
    st = grid_st((1 / 64, 1 / 64), (-2.0, -2.0))
    frac = np.mean(is_mortar(st))
    assert abs(frac - 0.145) < 0.01


def test_wood_rings_are_concentric_smooth_and_bent_by_the_wobble():
    light, dark = (np.array(DEFAULTS["wood"][c][0], F32) for c in ("color_a", "color_b"))
    flat = {"wobble": 0.0}
    # without wobble: dark at the centre and at every ring boundary r = k/8, light mid-ring
    out = _tex("wood", flat, [[0.5, 0.5], [0.75, 0.5], [0.5, 0.25], [0.5 + 1 / 16, 0.5], [0.5, 0.5 - 3 / 16]])
    assert np.array_equal(out[:3, :3], np.broadcast_to(dark, (3, 3)))
    np.testing.assert_allclose(out[3:, :3], np.broadcast_to(light, (2, 3)), atol=1e-6)
    # a smooth blend: small steps change the colour by small amounts
    s = np.linspace(0.5, 1.0, 2001, dtype=F32)
    v = _tex("wood", flat, np.stack([s, np.full_like(s, 0.5)], 1))[:, 0]
    assert np.abs(np.diff(v)).max() < 0.02
    assert v.max() - v.min() > 0.3
    # rotational symmetry without wobble; the wobble bends the rings
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.stack([0.5 + 0.3 * np.cos(ang), 0.5 + 0.3 * np.sin(ang)], 1)
    c = _tex("wood", flat, ring)[:, 0]
    np.testing.assert_allclose(c, c[0], atol=1e-4)
    bent = _tex("wood", {}, ring)[:, 0]
    assert bent.max() - bent.min() > 0.1


def test_zero_one_colours_are_compiled_in_and_draw_what_the_uniforms_draw(gl_context, monkeypatch):
    # TEX_<USE>_COLOR_A/B: vec3 literals where every component is 0 or 1, else the uniforms;
    # either form must give the same bits (the driver folds x*1 and x*0, which are exact)
    import glpipe
    from glpipe import Camera, Light, Material, Object, Scene, Texture, primitives
    from glpipe.gl import programs, renderer
    from glpipe.scene.prepare import texture_slots

    def scene(kind, a, b, use="diffuse"):
        tex = Texture(kind, use=use, scale=(3, 2), params={"color_a": a, "color_b": b})
        return Scene(objects=[Object(primitives.sphere(24, 12), Material(), shading="phong", textures=(tex,))],
                     lights=[Light(position=(3.0, 4.0, 5.0))], camera=Camera(eye=(0.0, 0.0, 3.0)),
                     width=48, height=40)

    def defines(s):
        return programs.texture_defines(texture_slots(s.objects[0]))
    d = defines(scene("checker", [1, 1, 1], [0, 0, 0]))
    assert d["TEX_DIFFUSE_COLOR_A"] == "vec3(1.0, 1.0, 1.0)" and d["TEX_DIFFUSE_COLOR_B"] == "vec3(0.0, 0.0, 0.0)"
    d = defines(scene("checker", [1, 0.5, 1], [0, 0, 0]))
    assert d["TEX_DIFFUSE_COLOR_A"] == "u_tex_color_a[2]" and d["TEX_DIFFUSE_COLOR_B"] == "u_tex_color_b[2]"
    real = programs._binary
    for kind, use in (("checker", "diffuse"), ("radial", "ambient"), ("bricks", "specular"), ("wood", "color"),
                      ("checker", "bump")):
        s = scene(kind, [1, 0, 1], [0, 1, 0], use)
        assert defines(s)[f"TEX_{use.upper()}_COLOR_A"] == "vec3(1.0, 0.0, 1.0)"
        baked = glpipe.render(s, backend="gl")
        monkeypatch.setattr(programs, "_binary", lambda c: False)
        renderer._repeat[0] = None
        uniform = glpipe.render(s, backend="gl")
        monkeypatch.setattr(programs, "_binary", real)
        assert (baked.color[..., 3] > 0).sum() > 100
        assert np.array_equal(baked.color, uniform.color) and np.array_equal(baked.depth, uniform.depth), (kind, use)
