"""The reference's per-fragment shading, rearranged for fewer NumPy passes (per-span plane
terms, in-place lighting, the checker as a pick of two values, texels by flat index, packing
in one scratch array), gives the same floats bit for bit as the operations written plainly:
each plain version below is the formula as the reference wrote it before (the operations of
the GLSL in their order), run on awkward inputs (NaN, infinities, -0, subnormals, integer
overflow, zero vectors, partly lit points, short and long spans). Images are compared with
the previous code by benchmarks/reference_ab.py."""
from __future__ import annotations

import numpy as np
import pytest

from glpipe.scene.prepare import Lights, TextureSlot
from glpipe.scene.procedural import KINDS, pack_params, procedural_texture
from glpipe.reference import interpolate, lighting, output, texture
from glpipe.reference.interpolate import Planes, Runs

F32 = np.float32


def same_bits(a, b) -> bool:
    """Equal as floats bit for bit (the sign of a zero counts; any NaN matches any NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind != "f":
        return np.array_equal(a, b)
    nan = np.isnan(a)
    if not np.array_equal(nan, np.isnan(b)):
        return False
    ints = {2: np.uint16, 4: np.uint32, 8: np.uint64}[a.dtype.itemsize]
    return np.array_equal(a[~nan].view(ints), b[~nan].view(ints))


# ------------------------------------------------------------- interpolation
def _plain_evaluate(planes, tri, x, y):
    """The plane evaluation written out: fused multiply-adds in float64 where the driver fuses
    on this CPU path (glpipe.reference.driver), each float32 product rounded first where not."""
    from glpipe.reference import driver
    fused = driver.current().fused
    fx, fy = x.astype(np.float64), y.astype(np.float64)
    out = np.empty((planes.origin.shape[1], len(tri)), F32)
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(planes.origin.shape[1]):
            inner = np.take(planes.dadx[:, k], tri) * fx
            if not fused:
                inner = inner.astype(F32).astype(np.float64)
            inner += np.take(planes.origin[:, k], tri)
            outer = np.take(planes.dady[:, k], tri) * fy
            if not fused:
                outer = outer.astype(F32).astype(np.float64)
            outer += inner.astype(F32)
            out[k] = outer
    return out.T


def _random_planes(rng, T, K):
    def col(scale):
        a = (rng.standard_normal((T, K)) * scale).astype(F32)
        a[rng.random((T, K)) < 0.03] = np.nan
        a[rng.random((T, K)) < 0.03] = np.inf
        a[rng.random((T, K)) < 0.05] = 0.0
        a[rng.random((T, K)) < 0.02] = -0.0
        a[rng.random((T, K)) < 0.02] = F32(1e-42)         # subnormal
        return np.asfortranarray(a)
    return Planes(col(50.0), col(1e-2), col(3e-3))


@pytest.fixture(params=[True, False], ids=["fused", "unfused"])
def arithmetic(request):
    """Both of llvmpipe's plane evaluations, whatever this CPU's (glpipe.reference.driver)."""
    from glpipe.reference import driver
    with driver.using(driver.Arithmetic(request.param)):
        yield request.param


@pytest.mark.parametrize("mean_run", [2, 5, 40, 300])
@pytest.mark.parametrize("short_runs", [0, 10 ** 9])       # np.repeat or np.take expansion
def test_runs_give_the_per_fragment_planes(mean_run, short_runs, monkeypatch, arithmetic):
    monkeypatch.setattr(interpolate, "SHORT_RUNS", short_runs)
    rng = np.random.default_rng(mean_run)
    T, K, R = 60, 5, 400
    planes = _random_planes(rng, T, K)
    run_tri = rng.integers(0, T, R)
    run_y = rng.integers(0, 4096, R).astype(np.float64)
    length = rng.integers(0, 2 * mean_run, R)                # some runs empty
    first_x = rng.integers(0, 4096, R)
    tri = np.repeat(run_tri, length)
    start = np.cumsum(length) - length
    x = (np.repeat(first_x - start, length) + np.arange(len(tri))).astype(np.float64)
    y = np.repeat(run_y, length)
    runs = Runs(run_tri, run_y, length)
    expect = _plain_evaluate(planes, tri, x, y)
    assert same_bits(interpolate.evaluate_runs(planes, runs, x), expect)
    assert same_bits(interpolate.evaluate(planes, tri, x, y), expect)
    # a visible subset: the runs' lengths recounted, as render._draw_band does
    keep = np.flatnonzero(rng.random(len(tri)) < 0.6)
    sub = Runs(run_tri, run_y, np.diff(np.searchsorted(keep, np.cumsum(length)), prepend=0))
    assert same_bits(interpolate.evaluate_runs(planes, sub, x[keep]), expect[keep])
    # perspective: every channel over the last (1/w)
    with np.errstate(all="ignore"):
        recip = F32(1.0) / expect[:, -1]
        persp = expect[:, :-1] * recip[:, None]
    assert same_bits(interpolate.evaluate_perspective(planes, tri, x, y), persp)
    assert same_bits(interpolate.evaluate_perspective(planes, None, x, None, runs=runs), persp)
    out = np.empty((len(keep), K - 1), F32, order="F")
    interpolate.evaluate_perspective(planes, None, x[keep], None, out=out, runs=sub)
    assert same_bits(out, persp[keep])
    # the runs' fragments given by their run index (render._draw_band's short spans and
    # its bands beside other threads), the terms gathered into reused scratch arrays
    index = np.repeat(np.arange(R), length)
    by_index = Runs(run_tri, run_y, length, index)
    assert same_bits(interpolate.evaluate_runs(planes, by_index, x), expect)
    assert same_bits(interpolate.evaluate_perspective(planes, None, x, None, runs=by_index), persp)
    sub_index = Runs(run_tri, run_y, sub.length, np.take(index, keep))
    assert same_bits(interpolate.evaluate_runs(planes, sub_index, x[keep]), expect[keep])


# ------------------------------------------------------------------ lighting
def _plain_dot(a, b):
    # the driver's dot: the products summed from the last component down
    return (a[0] * b[0] + (a[1] * b[1] + a[2] * b[2])).astype(F32, copy=False)


def _plain_pow(x, y):
    # the driver's pow: gallivm's exp2(y * log2(x)), the CPU model's own function
    from glpipe.reference.glsl.builtins import pow as driver_pow
    return driver_pow(x, y)


def _plain_normalize(v):
    # the driver's normalize: v * inversesqrt(dot(v, v)), inversesqrt = 1 / sqrt
    n = np.sqrt(_plain_dot(v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (v * (F32(1.0) / n)).astype(F32, copy=False)


def _plain_light_terms(pos_eye, normal_eye, shininess, lights):
    p = pos_eye.astype(F32, copy=False).T
    m = _plain_normalize(normal_eye.astype(F32, copy=False).T)
    v = _plain_normalize(-p)
    f = F32(shininess)
    n = p.shape[1]
    A, D, S = (np.zeros((3, n), F32) for _ in range(3))
    with np.errstate(all="ignore"):
        for i in range(len(lights)):
            lp = lights.position[i]
            if lp[3] == 0.0:
                s = np.broadcast_to(lp[:3, None], p.shape)
                factor = np.ones(n, F32)
            else:
                s = (lp[:3, None] - p).astype(F32, copy=False)
                d = np.sqrt(_plain_dot(s, s))
                k = lights.attenuation[i]
                factor = (F32(1.0) / (k[0] + k[1] * d + k[2] * d * d)).astype(F32, copy=False)
            s_hat = _plain_normalize(s)
            cos_cut = lights.spot_cos_cutoff[i]
            if cos_cut > -1.0:
                c = _plain_dot(-s_hat, np.broadcast_to(lights.spot_direction[i][:, None], s_hat.shape))
                e = lights.spot_exponent[i]
                spot = np.ones_like(c) if e == 0 else _plain_pow(np.maximum(c, F32(0)), F32(e))
                factor = np.where(c < cos_cut, F32(0), factor * spot).astype(F32)
            lambert = np.maximum(_plain_dot(s_hat, m), F32(0))
            h = (s_hat + v).astype(F32, copy=False)
            h_len = np.sqrt(_plain_dot(h, h))
            phong = np.where(h_len > 0, np.maximum(_plain_dot(h, m) / h_len, F32(0)), F32(0)).astype(F32)
            spec = np.where(lambert > 0, F32(1) if f == 0 else _plain_pow(phong, F32(f)), F32(0)).astype(F32)
            A += factor * lights.ambient[i][:, None]
            D += (factor * lambert) * lights.diffuse[i][:, None]
            S += (factor * spec) * lights.specular[i][:, None]
    return A.T, D.T, S.T


def _lights(rows):
    """Lights from (position4, ambient, diffuse, specular, spot_dir, cos_cut, exponent, attenuation)."""
    cols = list(zip(*rows))
    return Lights(*(np.array(c, F32) for c in cols))


_WHITE = (1.0, 1.0, 1.0)
LIGHT_SETS = {
    "point": [((3, 4, 5, 1), (0.1, 0.1, 0.1), _WHITE, _WHITE, (0, 0, -1), -1, 0, (1, 0, 0))],
    "point-k2": [((3, 4, 5, 1), (0.1, 0.2, 0.3), (0.5, 1, 0), _WHITE, (0, 0, -1), -1, 0, (2, 0, 0))],
    "attenuated": [((-2, 1, 0, 1), (0.1, 0.1, 0.1), _WHITE, (0.3, 0.3, 0.3), (0, 0, -1), -1, 0, (1, 0.2, 0.05))],
    "directional": [((0.6, 0, 0.8, 0), (0.2, 0.1, 0), (0.9, 0.8, 0.7), _WHITE, (0, 0, -1), -1, 0, (1, 0, 0))],
    "spot": [((0, 0, 2, 1), (0, 0, 0), _WHITE, _WHITE, (0, 0, -1), 0.9, 2, (1, 0, 0)),
             ((0, 3, 0, 1), (0.1, 0, 0), (0, 1, 0), _WHITE, (0, -1, 0), 0.5, 0, (1, 0.1, 0))],
    "negative-zero": [((1, 1, 3, 1), (-0.0, 0.1, -0.0), (-0.0, 0.5, 0.5), (0.5, -0.0, 0.5), (0, 0, -1), -1, 0,
                       (1, -0.0, 0))],
    "three": [((3, 4, 5, 1), (0.1, 0.1, 0.1), _WHITE, _WHITE, (0, 0, -1), -1, 0, (1, 0, 0)),
              ((0, -1, 0, 0), (0, 0, 0), (0.2, 0.2, 0.9), (0.1, 0.1, 0.1), (0, 0, -1), -1, 0, (1, 0, 0)),
              ((-3, 0, 1, 1), (0.05, 0, 0), (0.7, 0, 0), _WHITE, (1, 0, 0), 0.2, 7.5, (0.5, 0, 0.01))],
}


def _surface(rng, n, all_lit=False):
    pos = rng.uniform(-2, 2, (n, 3)).astype(F32)
    pos[:, 2] -= 3.0
    nrm = rng.normal(size=(n, 3)).astype(F32)
    if all_lit:
        nrm[:, 2] = np.abs(nrm[:, 2]) + 3.0                 # towards the lights above
    else:
        nrm[5] = 0.0                                         # zero normal: NaN, as GLSL's normalize
        pos[7] = 0.0                                         # the eye itself
        nrm[9] = np.nan
        pos[11, 0] = np.inf
        nrm[13] = (0.0, 0.0, F32(1e-30))                     # underflowing length
    return np.asfortranarray(pos), np.asfortranarray(nrm)


@pytest.mark.parametrize("lights", list(LIGHT_SETS), ids=list(LIGHT_SETS))
@pytest.mark.parametrize("shininess", [0.0, 1.0, 32.0, 7.5])
@pytest.mark.parametrize("all_lit", [False, True])
def test_light_terms_are_the_formula(lights, shininess, all_lit):
    rng = np.random.default_rng(len(lights) + int(shininess))
    pos, nrm = _surface(rng, 3000, all_lit)
    L = _lights(LIGHT_SETS[lights])
    got = lighting.light_terms(pos, nrm, shininess, L)
    want = _plain_light_terms(pos, nrm, shininess, L)
    for g, w, name in zip(got, want, "ADS"):
        assert g.shape == w.shape, name
        assert same_bits(np.ascontiguousarray(g), np.ascontiguousarray(w)), name


_POW_SPECIALS = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 1e-45, 1e-39, -1e-39,
                          1.17549435e-38, 3e38, 0.5, 2.0, 0.065, 1.0 - 2 ** -24], F32)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("y", [32.0, 1.0, 0.5, 2.0, 7.5, 128.0, 1e-3, 100.5, 1e-30, 0.0, -2.0])
def test_driver_pow_is_the_models_pow(y, fused):
    """lighting.driver_pow, the model's pow with its float64 operands widened once and its
    halfway cases gathered by index, against reference.glsl.builtins.pow: on values in [0, 1]
    (the specular and spot powers'), small ones (whose powers underflow), signed ones, every
    bit pattern and the special values; and on the unfused driver."""
    from glpipe.reference import driver
    from glpipe.reference.glsl.builtins import pow as model_pow
    rng = np.random.default_rng(int(y * 10) % 1000 + 7)
    n = 1 << 15
    xs = [rng.random(n, dtype=F32), (rng.random(n) ** 8).astype(F32), rng.standard_normal(n).astype(F32) * 10,
          rng.integers(0, 2 ** 32, n, dtype=np.uint64).astype(np.uint32).view(F32), _POW_SPECIALS,
          # short mantissas: their products' float64 sums are often exactly halfway (ties)
          (rng.integers(0, 4096, n) / 4096).astype(F32)]
    with driver.using(driver.Arithmetic(fused)), np.errstate(all="ignore"):
        for x in xs:
            assert same_bits(lighting.driver_pow(x, F32(y)), model_pow(x, F32(y)))


def test_driver_pow_multiply_add_is_the_models():
    """DriverPow.fma against builtins.fused_multiply_add (unflushed): random operands, exact
    ties, and sums whose float64 rounding lands exactly halfway between two float32 values
    without being exact (a*b = 2^-24 - 2^-54 added to 1 + 2^-23: the float64 sum rounds up to
    the halfway point, the exact one is below it), which only the halfway fix-up gets right."""
    from glpipe.reference.glsl.builtins import fused_multiply_add
    rng = np.random.default_rng(11)
    n = 4096
    a = rng.standard_normal(n).astype(F32)
    b = rng.standard_normal(n).astype(F32)
    c = rng.standard_normal(n).astype(F32)
    a[:100] = F32((1 + 2 ** -15) * 2 ** -12)
    b[:100] = F32((1 - 2 ** -15) * 2 ** -12)
    c[:50] = F32(1 + 2 ** -23)
    c[50:100] = -F32(1 + 2 ** -23)
    a[100:200] = (rng.integers(0, 64, 100) / 64).astype(F32)     # ties
    b[100:200] = (rng.integers(0, 64, 100) / 64).astype(F32)
    p = lighting.DriverPow(n)
    got = p.fma(a.astype(np.float64), a, b, c, np.empty(n, F32))
    want = fused_multiply_add(a, b, c, flush=False)
    assert same_bits(got, want)
    # the fix-up decides: the float64 sum rounded once more is another float32 there
    naive = (a.astype(np.float64) * b + c).astype(F32)
    assert not same_bits(naive[:100], want[:100])
    got_scalar = p.fma(a.astype(np.float64), a, F32(0.75), c, np.empty(n, F32))
    assert same_bits(got_scalar, fused_multiply_add(a, F32(0.75), c, flush=False))


def test_combine_lighting_is_the_formula():
    rng = np.random.default_rng(3)
    n = 2000
    A, D, S = (rng.uniform(-0.2, 1.5, (n, 3)).astype(F32) for _ in range(3))
    D[::17] = np.nan
    S[::19] = -0.0
    const_A = np.broadcast_to(np.array([0.1, -0.0, 0.3], F32), (n, 3))
    rho = rng.uniform(0, 1, (n, 3)).astype(F32)
    ga, em = np.array([0.05, 0.0, -0.0], F32), np.array([0.0, 0.2, -0.0], F32)
    mat = np.array([0.8, 0.25, 0.15], F32)
    for a, ra, rd, rs in [(A, mat, mat, mat), (A.T.copy().T, rho, rho, mat), (const_A, mat, rho, rho),
                          (const_A, mat, mat, mat)]:
        got = lighting.combine_lighting(a, D, S, ra, rd, rs, em, ga)
        want = np.clip(np.asarray(em + ga * ra + a * ra + D * rd + S * rs, F32), 0.0, 1.0).astype(F32)
        assert same_bits(np.ascontiguousarray(got), want)


# ------------------------------------------------------------------- texturing
def _checker_slot(use, scale=(8.0, 8.0), affine=False, colors=((1, 1, 1), (0, 0, 0))):
    p0, p1, ca, cb = pack_params("checker", {"color_a": list(colors[0]), "color_b": list(colors[1])})

    class Tex:
        pass
    tex = Tex()
    tex.use = use
    return TextureSlot(0, tex, KINDS["checker"], p0, p1, ca, cb, np.array(scale, F32), affine)


def _awkward_st(rng, n):
    st = rng.uniform(-5, 5, (n, 2)).astype(F32)
    st[::13] = np.round(st[::13])                               # on the cell edges
    st[1::17, 0] = F32(-1e-45)                                  # subnormals: flushed, floor 0
    st[2::17, 1] = F32(3e-39)
    st[3::19] = np.nan
    st[4::23, 0] = F32(3e9)                                     # beyond int32
    st[5::29, 1] = -np.inf
    st[6::31] = -0.0
    return np.asfortranarray(st)


class _Material:
    ambient, diffuse, specular, emission = (0.2, 0.3, 0.4), (0.8, 0.25, 0.15), (0.5, 0.6, 0.7), (0.0, 0.1, 0.0)


@pytest.mark.parametrize("use", ["diffuse", "ambient", "specular", "color"])
@pytest.mark.parametrize("affine", [False, True])
def test_checker_material_is_the_procedural_lookup(use, affine):
    rng = np.random.default_rng(7)
    st, st_aff = _awkward_st(rng, 5000), _awkward_st(rng, 5000)
    slot = _checker_slot(use, (8.0, 3.5), affine, colors=((0.9, 0.5, 0.1), (0.2, 0.7, 1.0)))
    got = texture.textured_material([slot], _Material, st, st_aff)
    with np.errstate(all="ignore"):
        value = procedural_texture(slot.kind, texture.lookup_coords(slot, st, st_aff), slot.p0, slot.p1,
                                   slot.color_a, slot.color_b)[:, :3]
    want = {k: np.asarray(getattr(_Material, k), F32) for k in ("ambient", "diffuse", "specular", "emission")}
    key = "emission" if use == "color" else use
    want[key] = ((want[key] + value) if use == "color" else (want[key] * value)).astype(F32)
    for g, k in zip(got, ("ambient", "diffuse", "specular", "emission")):
        assert same_bits(np.ascontiguousarray(np.broadcast_to(g, want[k].shape)), want[k]), k
    # per-vertex colours standing for the coefficient: the per-fragment product
    colors = rng.uniform(0, 1, (5000, 3)).astype(F32)
    if use in ("ambient", "diffuse"):
        with np.errstate(all="ignore"):      # procedural_texture's flush of NaN and inf
            got = texture.textured_material([slot], _Material, st, st_aff, colors)
        assert same_bits(np.ascontiguousarray(got[1 if use == "diffuse" else 0]), (colors * value).astype(F32))


def _plain_sample_image(texels, u, filt, wrap):
    u = u.astype(F32, copy=False)
    if wrap == "mirror":
        u = texture.mirror_fold(u)
        wrap = "clamp"
    h, w = texels.shape[:2]
    lerp = lambda a, b, t: (a + t[:, None] * (b - a)).astype(F32)     # noqa: E731

    def ifloor(x):
        with np.errstate(invalid="ignore"):
            f = np.floor(x)
            bad = ~np.isfinite(f) | (np.abs(f) >= 2.0 ** 31)
            return np.where(bad, -(2 ** 31), np.where(bad, 0, f).astype(np.int64))
    real = texture._ifloor
    texture._ifloor = ifloor
    try:
        if filt == "nearest":
            ix, _, _ = texture._axis(u[:, 0], w, filt, wrap)
            iy, _, _ = texture._axis(u[:, 1], h, filt, wrap)
            return texels[iy, ix].astype(F32)
        x0, x1, wx = texture._axis(u[:, 0], w, filt, wrap)
        y0, y1, wy = texture._axis(u[:, 1], h, filt, wrap)
    finally:
        texture._ifloor = real
    return lerp(lerp(texels[y0, x0], texels[y0, x1], wx), lerp(texels[y1, x0], texels[y1, x1], wx), wy)


@pytest.mark.parametrize("size", [(8, 8), (5, 12), (1, 1)])
@pytest.mark.parametrize("filt", ["nearest", "linear"])
@pytest.mark.parametrize("wrap", ["repeat", "clamp", "mirror"])
def test_image_lookup_is_the_plain_bilinear_blend(size, filt, wrap):
    rng = np.random.default_rng(size[0] * 31 + size[1])
    texels = rng.uniform(0, 1, (*size, 4)).astype(F32)
    texels[0, 0, 1] = -0.0
    u = rng.uniform(-3, 3, (4000, 2)).astype(F32)
    u[::11] = np.nan
    u[1::13, 0] = F32(5e9)
    u[2::17, 1] = -np.inf
    u[3::19] = np.round(u[3::19] * size[0]) / size[0]          # on texel edges
    with np.errstate(all="ignore"):
        want = _plain_sample_image(texels, u, filt, wrap)
        assert same_bits(texture.sample_image(texels, u, filt, wrap), want)
    # a non-contiguous image (a view) takes the two-array indexing, to the same values
    wide = np.zeros((size[0], 2 * size[1], 4), F32)
    wide[:, ::2] = texels
    with np.errstate(all="ignore"):
        assert same_bits(texture.sample_image(wide[:, ::2], u, filt, wrap), want)


# ----------------------------------------------------------------------- output
@pytest.mark.parametrize("order", ["C", "F"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pack_rgba_is_quantize_color_per_channel(order, dtype):
    rng = np.random.default_rng(1)
    c = rng.uniform(-0.5, 1.5, (20000, 3)).astype(dtype)
    c[::7, 1], c[::11, 2], c[::13, 0], c[::17] = np.nan, np.inf, -np.inf, -0.0
    c[:2000] = (np.arange(2000)[:, None] / 1999 * np.ones(3)).astype(dtype)
    c[2000:2256] = ((np.arange(256)[:, None] + 0.5) / 255 * np.ones(3)).astype(dtype)   # halfway: to even
    c = np.asarray(c, order=order)
    for alpha in (255, 0):
        rgba = np.empty((len(c), 4), np.uint8)
        rgba[:, :3] = output.quantize_color(c)
        rgba[:, 3] = alpha
        assert np.array_equal(output.pack_rgba(c, alpha), rgba.view(np.uint32)[:, 0])


# -------------------------------------------------------------- plane set-up
def _plain_plane_setup(window, values, pixel_offset=0.5):
    """interpolate.plane_setup as it was written: the driver's formula, one whole-array
    float32 operation after another."""
    w = window.astype(F32).transpose(1, 2, 0)
    v = values.astype(F32).transpose(1, 2, 0)
    x0, y0 = w[0, 0], w[0, 1]
    dx01, dy01 = x0 - w[1, 0], y0 - w[1, 1]
    dx20, dy20 = w[2, 0] - x0, w[2, 1] - y0
    with np.errstate(all="ignore"):
        ooa = F32(1.0) / (dx01 * dy20 - dy01 * dx20)
        da01, da20 = v[0] - v[1], v[2] - v[0]
        dadx = da01 * (dy20 * ooa) - da20 * (dy01 * ooa)
        dady = da20 * (dx01 * ooa) - da01 * (dx20 * ooa)
        off = F32(pixel_offset)
        origin = v[0] - (dadx * (x0 - off) + dady * (y0 - off))
    return origin.T, dadx.T, dady.T


def _awkward_triangles(rng, T, K):
    """Window corners (T, 3, 4) and values (T, 3, K), as a (K, 3, T) block's transpose like
    render._corner_values makes them: slivers of float area 0, repeated corners,
    NaN/inf/-0/subnormal values and 1/w."""
    win = np.empty((T, 3, 4), F32)
    win[:, :, :2] = rng.uniform(-10, 2100, (T, 3, 2))
    win[:, :, 2] = rng.uniform(0, 1, (T, 3))
    win[:, :, 3] = rng.uniform(0.01, 10, (T, 3))
    win[::7, 2, :2] = win[::7, 0, :2]                           # zero area: 1/0
    win[1::11, 1, :2] = win[1::11, 0, :2] + F32(1e-3)            # slivers
    win[2::13, :, 3] = np.nan
    win[3::17, 1, 3] = np.inf
    win[4::19, 0, 3] = -0.0
    win[5::23, 2, 3] = F32(1e-40)
    win[6::29, 0, 2] = np.nan
    vals = rng.standard_normal((K, 3, T)).astype(F32)
    vals[:, :, ::5] *= F32(1e30)                                 # overflowing products
    vals[vals > 2.5] = np.nan
    vals[vals < -2.5] = -np.inf
    vals[np.abs(vals) < 0.02] = -0.0
    vals[:, 1, 8::31] = F32(-3e-42)
    vals[:, :, 9::10] = vals[:, :1, 9::10]                      # one value at every corner: zero slopes
    return win, vals.transpose(2, 1, 0)


@pytest.mark.parametrize("T", [0, 1, 7, 3000, 20000])          # one step and several of SETUP_CHUNK
@pytest.mark.parametrize("pixel_offset", [0.5, 0.0])
def test_plane_setup_is_the_drivers_formula(T, pixel_offset, monkeypatch):
    monkeypatch.setattr(interpolate, "SETUP_CHUNK", 4096)
    rng = np.random.default_rng(T + int(2 * pixel_offset))
    win, vals = _awkward_triangles(rng, T, 4)
    planes = interpolate.plane_setup(win, vals, pixel_offset)
    for got, want in zip((planes.origin, planes.dadx, planes.dady), _plain_plane_setup(win, vals, pixel_offset)):
        assert same_bits(np.ascontiguousarray(got), np.ascontiguousarray(want))
    # the depth plane and the perspective ones set up together: z, each a/w, then 1/w
    with np.errstate(all="ignore"):
        persp = np.concatenate([vals * win[:, :, 3:4], win[:, :, 3:4]], axis=2)
    want_z = _plain_plane_setup(win, win[:, :, 2:3], pixel_offset)
    want_p = _plain_plane_setup(win, persp, pixel_offset)
    for depth, values, wants in [(True, vals, (want_z, want_p)), (True, None, (want_z, None)),
                                 (False, vals, (None, want_p))]:
        got = interpolate.depth_and_perspective_planes(win, values, pixel_offset, depth=depth)
        for g, w in zip(got, wants):
            if w is None:
                assert g is None
                continue
            for a, b in zip((g.origin, g.dadx, g.dady), w):
                assert same_bits(np.ascontiguousarray(a), np.ascontiguousarray(b))
    if T:
        assert same_bits(np.ascontiguousarray(interpolate.perspective_planes(win, vals, pixel_offset).dadx),
                         np.ascontiguousarray(want_p[1]))


# ------------------------------------------------------- per-vertex lighting
_GREY = (0.5, 0.5, 0.5)
VERTEX_LIGHT_SETS = {
    # a white point light (benchmarks/run.py's): diffuse and specular terms one row each
    "white": [((3, 4, 5, 1), (0.1, 0.1, 0.1), _WHITE, _WHITE, (0, 0, -1), -1, 0, (1, 0, 0))],
    "grey": [((3, 4, 5, 1), (0.1, 0.1, 0.1), _GREY, _GREY, (0, 0, -1), -1, 0, (1, 0, 0))],
    "grey-then-white": [((3, 4, 5, 1), (0.1, 0.1, 0.1), _GREY, (-0.0, -0.0, -0.0), (0, 0, -1), -1, 0, (1, 0, 0)),
                        ((0, -1, 0, 0), (0, 0, 0), _WHITE, _WHITE, (0, 0, -1), -1, 0, (1, 0, 0))],
    "white-attenuated": [((-2, 1, 0, 1), (0.1, 0.1, 0.1), _WHITE, _WHITE, (0, 0, -1), -1, 0, (1, 0.2, 0.05))],
    # equal as numbers, not as bits: three products, not one row
    "signed-zeros": [((3, 4, 5, 1), (0.1, 0.1, 0.1), (0.0, -0.0, 0.0), (-0.0, 0.0, 0.0), (0, 0, -1), -1, 0,
                      (1, 0, 0))],
}


class _VertexMaterial:
    ambient, diffuse, specular, emission, shininess = (0.8, 0.25, 0.15), (0.8, 0.25, 0.15), _GREY, (0, 0, 0), 32.0


@pytest.mark.parametrize("lights", list(VERTEX_LIGHT_SETS), ids=list(VERTEX_LIGHT_SETS))
@pytest.mark.parametrize("all_lit", [False, True])
@pytest.mark.parametrize("colors", [False, True])
def test_vertex_lighting_is_the_formula(lights, all_lit, colors):
    """phong_lighting (flat and Gouraud shading's per-vertex colour) under white and grey
    lights, whose terms are one row for three channels, against the plain formula."""
    rng = np.random.default_rng(len(lights) + 2 * all_lit + colors)
    pos, nrm = _surface(rng, 3000, all_lit)
    L = _lights(VERTEX_LIGHT_SETS[lights])
    ga = np.array([0.05, 0.05, -0.0], F32)
    rgb = rng.uniform(0, 1, (3000, 3)).astype(F32) if colors else None
    got = lighting.phong_lighting(pos, nrm, _VertexMaterial, L, ga, rgb)
    A, D, S = _plain_light_terms(pos, nrm, _VertexMaterial.shininess, L)
    ra, rd, rs, em = (np.asarray(getattr(_VertexMaterial, k), F32) for k in ("ambient", "diffuse", "specular",
                                                                            "emission"))
    if colors:
        ra = rd = rgb
    with np.errstate(all="ignore"):
        want = np.clip(np.asarray(em + ga * ra + A * ra + D * rd + S * rs, F32), 0.0, 1.0).astype(F32)
    assert same_bits(np.ascontiguousarray(got), want)
    for g, w in zip(lighting.light_terms(pos, nrm, _VertexMaterial.shininess, L), (A, D, S)):
        assert same_bits(np.ascontiguousarray(g), np.ascontiguousarray(w))


# ------------------------------------------- vertex outputs made on demand
@pytest.mark.parametrize("shading,textured,two_sided", [("gouraud", False, False), ("flat", False, True),
                                                        ("gouraud", True, True)])
def test_vertices_lit_on_demand_give_the_eager_image(shading, textured, two_sided, monkeypatch):
    """A sphere of sub-pixel triangles, partly clipped by the near plane: its vertices lit
    only where a set-up triangle uses them (render.LAZY_VERTEX_OUTPUTS, in small blocks over
    threads) give the image of every vertex lit up front, and most of them are never lit."""
    import importlib
    import glpipe
    from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
    from glpipe.scene import primitives
    R = importlib.import_module("glpipe.reference.render")
    parallel = importlib.import_module("glpipe.reference.parallel")
    tex = (Texture("checker", use="diffuse", scale=(4, 4)),) if textured else ()
    obj = lambda mesh, **kw: Object(mesh, MATERIAL_PRESETS["shiny"], shading=shading, two_sided=two_sided,  # noqa: E731
                                    cull="none" if two_sided else "back", textures=tex, **kw)
    # and a square in front, cut by the near plane: its corners reach the image only clipped
    scene = Scene(objects=[obj(primitives.sphere(300, 150)),
                           obj(primitives.plane(2, size=1.2), rotate=(60.0, 0.0, 0.0), translate=(0.6, -0.3, 0.85))],
                  lights=[Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1))],
                  camera=Camera(eye=(0, 0, 3.0), target=(0, 0, 0), near=2.15, far=5.0))
    monkeypatch.setenv(parallel.THREADS_ENV, "3")
    monkeypatch.setattr(R, "VERTICES_PER_BLOCK", 997)
    monkeypatch.setattr(R, "LAZY_FACES_PER_PIXEL", 0.0)          # the square's 8 faces too
    lit = []
    real = R._LazyOutputs._outputs
    monkeypatch.setattr(R._LazyOutputs, "_outputs", lambda self, ids: lit.append(len(ids)) or real(self, ids))
    lazy = glpipe.render(scene, 40, 30, backend="reference")
    monkeypatch.setattr(R, "LAZY_VERTEX_OUTPUTS", False)
    eager = glpipe.render(scene, 40, 30, backend="reference")
    assert (lazy.color[..., 3] > 0).sum() > 200
    assert np.array_equal(lazy.color, eager.color) and np.array_equal(lazy.depth, eager.depth)
    assert 0 < sum(lit) < 301 * 151 // 2


# --------------------------------------------- a band's fragments, one thread
@pytest.mark.parametrize("short_runs", [0, 10 ** 9])     # spans expanded by np.repeat, or by one index
def test_band_fragments_give_the_per_fragment_image(short_runs, monkeypatch):
    """render._draw_band on one thread, its spans expanded by np.repeat or through one span
    index (short spans: the index made once serves the pixels, x, the ranks, the depth
    plane and every shading channel), each fragment's triangle expanded only where read
    (flat columns, two-sided facing, the passes): the image, depth and passes of blocks of
    one span each expanded by np.repeat. Two coplanar quads make depth ties that only the
    ranks resolve; flat and two-sided shading read the fragments' triangles. (The images
    against the code before: benchmarks/reference_ab.py check.)"""
    import importlib
    import glpipe
    from glpipe import MATERIAL_PRESETS, Camera, Light, Object, Scene, Texture
    from glpipe.scene import primitives
    R = importlib.import_module("glpipe.reference.render")
    parallel = importlib.import_module("glpipe.reference.parallel")
    monkeypatch.setenv(parallel.THREADS_ENV, "1")
    tex = (Texture("checker", use="diffuse", scale=(4, 4)),)
    scene = Scene(objects=[
        Object(primitives.sphere(24, 12), MATERIAL_PRESETS["shiny"], shading="gouraud"),
        Object(primitives.plane(3, size=1.4), MATERIAL_PRESETS["shiny"], shading="flat", two_sided=True,
               cull="none", rotate=(20.0, 0.0, 0.0)),
        Object(primitives.plane(3, size=1.4), MATERIAL_PRESETS["shiny"], shading="phong", two_sided=True,
               cull="none", rotate=(20.0, 0.0, 0.0), textures=tex)],
        lights=[Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1))],
        camera=Camera(eye=(0, 0, 3.0), target=(0, 0, 0)))
    passes = ("object_id", "face_id", "normal", "texcoord")

    def frame():
        return glpipe.render(scene, 64, 48, backend="reference", passes=passes)
    monkeypatch.setattr(R, "SHORT_RUNS", short_runs)
    got = frame()
    # the fragments one block of one span each: every array of a block a single span's
    monkeypatch.setattr(parallel, "BLOCK_FRAGMENTS", 1)
    monkeypatch.setattr(R, "SHORT_RUNS", 0)
    one = frame()
    assert (got.color[..., 3] > 0).sum() > 1000
    for name in ("color", "depth", *passes):
        assert same_bits(getattr(got, name), getattr(one, name)), name
