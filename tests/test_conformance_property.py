"""Conformance mode never rejects a conformant image (issue 21, part 3): the reference's and
llvmpipe's frames of random scenes lie inside their own allowed sets, the depth interval
contains every float32 evaluation order a driver may use, and what the specification leaves
undefined (normalize of a zero vector, a NaN, an index out of bounds) is any value.

The scenes come from ``benchmarks/conformance_property.py`` (dense soups with near-ties in
depth, a light exactly at a vertex, the near plane clipping, every texture mode and use, MSAA
2 and 4, the id passes), which runs them at scale on every driver path; here a quick size."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe import Camera, Light, Mesh, Object, Scene, MATERIAL_PRESETS
from glpipe.reference import conformance as model
from glpipe.reference import transform
from glpipe.testing import conformance

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from conformance_property import check_scene, random_scene  # noqa: E402

F32 = np.float32
QUICK_SEEDS = range(24)
QUICK_SIZE = (40, 30)


# --- the property: a frame lies inside its own allowed set ---------------------------------

@pytest.mark.parametrize("seed", QUICK_SEEDS)
def test_reference_frame_lies_in_its_allowed_set(seed):
    r = check_scene(seed, "reference", QUICK_SIZE)
    assert r["violations"] == 0, r.get("summary")


@pytest.mark.parametrize("seed", QUICK_SEEDS)
def test_llvmpipe_frame_lies_in_its_allowed_set(seed, gl_context):
    r = check_scene(seed, "gl", QUICK_SIZE)
    assert r["violations"] == 0, r.get("summary")


def test_generator_covers_what_the_property_needs():
    """The quick seeds meet every feature the property is about."""
    seen = set()
    for seed in QUICK_SEEDS:
        scene, w, h, options = random_scene(seed, QUICK_SIZE)
        obj = scene.objects[0]
        seen.add(obj.shading)
        seen.update(f"use:{t.use}" for t in obj.textures)
        seen.update("image" if getattr(t, "image", None) is not None else "procedural" for t in obj.textures)
        seen.add(f"samples:{options.get('samples', 1)}")
        seen.update("passes" for _ in options.get("passes", ())[:1])
        seen.add("clipped" if scene.camera.eye == (0, 0, 0) else "outside")
        pos = np.asarray(obj.mesh.positions, np.float64)
        light = np.asarray(scene.lights[0].position[:3], np.float64)
        assert (np.abs(pos - light).max(axis=1) == 0).any(), "the first light sits on a vertex"
    need = {"flat", "gouraud", "phong", "samples:1", "samples:2", "samples:4", "passes", "clipped", "outside",
            "image", "procedural"} | {f"use:{u}" for u in ("diffuse", "color", "ambient", "specular", "bump")}
    assert need <= seen, need - seen


# --- depth: every float32 order of evaluation ------------------------------------------------

def _f(x):
    return np.asarray(x, np.float64).astype(F32)


def _window_z(pos_clip, order):
    zc, wc = _f(pos_clip[..., 2]), _f(pos_clip[..., 3])
    ndc = _f(zc / wc) if order == "div" else _f(zc * _f(F32(1) / wc))
    if order == "fma":
        return _f(ndc.astype(np.float64) * 0.5 + 0.5)
    return _f(_f(ndc * F32(0.5)) + F32(0.5))


def _window_xy(pos_clip, W, H):
    oow = _f(F32(1) / _f(pos_clip[..., 3]))
    x = _f(_f(_f(pos_clip[..., 0]) * oow).astype(np.float64) * (W / 2) + W / 2)
    y = _f(_f(_f(pos_clip[..., 1]) * oow).astype(np.float64) * (H / 2) + H / 2)
    return x, y


def _plane(x, y, z, px, py, order):
    """The depth plane through corners (x, y, z) (n, 3) float32 at points (px, py), in one of
    the float32 orders a driver may use."""
    x0, y0, z0 = x[:, 0], y[:, 0], z[:, 0]
    with np.errstate(all="ignore"):
        if order in ("llvmpipe", "llvmpipe-unfused"):       # reference.interpolate's set-up
            dx01, dy01 = _f(x0 - x[:, 1]), _f(y0 - y[:, 1])
            dx20, dy20 = _f(x[:, 2] - x0), _f(y[:, 2] - y0)
            ooa = _f(F32(1) / _f(_f(dx01 * dy20) - _f(dy01 * dx20)))
            dx01, dy01, dx20, dy20 = _f(dx01 * ooa), _f(dy01 * ooa), _f(dx20 * ooa), _f(dy20 * ooa)
            d01, d20 = _f(z0 - z[:, 1]), _f(z[:, 2] - z0)
            dadx = _f(_f(d01 * dy20) - _f(d20 * dy01))
            dady = _f(_f(d20 * dx01) - _f(d01 * dx20))
            origin = _f(z0 - _f(_f(dadx * _f(x0 - F32(0.5))) + _f(dady * _f(y0 - F32(0.5)))))
            X, Y = _f(px - 0.5), _f(py - 0.5)
            if order == "llvmpipe":
                return _f(dady.astype(np.float64) * Y + _f(dadx.astype(np.float64) * X + origin))
            return _f(_f(origin + _f(dadx * X)) + _f(dady * Y))
        if order == "corner":                               # z0 + dzdx (x - x0) + dzdy (y - y0)
            e1x, e1y, e2x, e2y = _f(x[:, 1] - x0), _f(y[:, 1] - y0), _f(x[:, 2] - x0), _f(y[:, 2] - y0)
            det = _f(_f(e1x * e2y) - _f(e2x * e1y))
            dz1, dz2 = _f(z[:, 1] - z0), _f(z[:, 2] - z0)
            dzdx = _f(_f(_f(dz1 * e2y) - _f(dz2 * e1y)) / det)
            dzdy = _f(_f(_f(dz2 * e1x) - _f(dz1 * e2x)) / det)
            return _f(_f(z0 + _f(dzdx * _f(_f(px) - x0))) + _f(dzdy * _f(_f(py) - y0)))
        X, Y = _f(px), _f(py)                               # barycentric, normalised edge functions

        def edge(a, b):
            return _f(_f(_f(x[:, a] - X) * _f(y[:, b] - Y)) - _f(_f(x[:, b] - X) * _f(y[:, a] - Y)))
        e0, e1, e2 = edge(1, 2), edge(2, 0), edge(0, 1)
        tot = _f(_f(e0 + e1) + e2)
        return _f(_f(z0 + _f(_f(e1 / tot) * _f(z[:, 1] - z0))) + _f(_f(e2 / tot) * _f(z[:, 2] - z0)))


PLANE_ORDERS = ("llvmpipe", "llvmpipe-unfused", "corner", "barycentric")


def _clip_triangles(rng, T, W, H):
    """Random float32 clip-space triangles inside the view: small, medium and large, a third
    of them slivers, depth from 0.5 to 20 eye units (near 0.1, far 100)."""
    near, far = 0.1, 100.0
    fy = 1 / np.tan(np.radians(25))
    P = np.array([[fy * H / W, 0, 0, 0], [0, fy, 0, 0],
                  [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]])
    c = np.stack([rng.uniform(-1, 1, T), rng.uniform(-1, 1, T), -rng.uniform(0.5, 20, T)], axis=1)
    c[:, :2] *= -c[:, 2:3] * 0.4
    scale = np.choose(rng.integers(0, 3, T), [0.001, 0.03, 0.3])[:, None, None] * np.abs(c[:, None, 2:3])
    eye = c[:, None, :] + rng.normal(size=(T, 3, 3)) * scale
    sl = rng.random(T) < 0.3
    t = rng.uniform(0, 1, (sl.sum(), 1))
    eye[sl, 2] = eye[sl, 0] + (eye[sl, 1] - eye[sl, 0]) * t + rng.normal(scale=1e-4, size=(sl.sum(), 3))
    clip = _f(np.einsum("ij,tkj->tki", P, np.concatenate([eye, np.ones((T, 3, 1))], axis=2)))
    ok = (clip[..., 3] > near).all(axis=1) & (np.abs(clip[..., :3]) < clip[..., 3:]).all(axis=(1, 2))
    return clip[ok]


def depth_orders_outside(seed, W, H, T):
    """Fragments whose depth, in some float32 order (window z by z/w or z·(1/w), fused or
    not; the plane from the snapped or the unsnapped corners, in each PLANE_ORDERS form; at 4
    and 8 sub-pixel bits), quantised to 24 bits as a driver stores it, lies outside
    ``_depth_interval`` -> (outside, fragments checked, worst excess in units of 2^-24)."""
    rng = np.random.default_rng(seed)
    clip = _clip_triangles(rng, T, W, H)
    n = len(clip)
    window = transform.viewport_transform(clip, W, H)
    werr = np.concatenate([model.window_error(clip, np.zeros(clip.shape), None, W, H),
                           model.exact_window_z(clip)[..., None]], axis=2)
    outside = total = 0
    worst = 0.0
    for bits in (8, 4):
        snap = model.vertex_snap(bits)
        xw, yw = _window_xy(clip, W, H)
        xs = _f(np.round(xw.astype(np.float64) * (1 << bits)) / (1 << bits))
        ys = _f(np.round(yw.astype(np.float64) * (1 << bits)) / (1 << bits))
        cx = np.floor(rng.uniform(xs.min(1), xs.max(1) + 1e-9, (8, n))).T.reshape(-1)
        cy = np.floor(rng.uniform(ys.min(1), ys.max(1) + 1e-9, (8, n))).T.reshape(-1)
        tri = np.repeat(np.arange(n), 8)
        px, py = cx + 0.5, cy + 0.5
        X, Y = xs[tri].astype(np.float64), ys[tri].astype(np.float64)
        e = np.stack([(X[:, a] - px) * (Y[:, b] - py) - (X[:, b] - px) * (Y[:, a] - py)
                      for a, b in ((1, 2), (2, 0), (0, 1))], axis=1)
        # pixel centres the snapped triangle covers (a driver draws no others)
        inside = ((e >= 0).all(1) | (e <= 0).all(1)) & (np.abs(e).sum(1) > 0)
        inside &= (cx >= 0) & (cx < W) & (cy >= 0) & (cy < H)
        tri, cx, cy, px, py = tri[inside], cx[inside], cy[inside], px[inside], py[inside]
        lo, hi = model._depth_interval(window, tri, cx, cy, snap, werr=werr, size=max(W, H))
        tol = 0.5 / 16777215                    # reading the 24-bit value back (``outside``)
        for zorder in ("mul", "div", "fma"):
            zw = _window_z(clip, zorder)
            for order in PLANE_ORDERS:
                for xx, yy in ((xw, yw), (xs, ys)):
                    z = _plane(xx[tri], yy[tri], zw[tri], px, py, order).astype(np.float64)
                    zq = np.rint(_f(np.clip(z, 0, 1) * F32(16777215))).astype(np.float64) / 16777215
                    fin = np.isfinite(z)
                    out = fin & ((zq < lo - tol) | (zq > hi + tol))
                    total += int(fin.sum())
                    if out.any():
                        outside += int(out.sum())
                        worst = max(worst, float(np.maximum(lo - tol - zq, zq - hi - tol)[out].max() * 2 ** 24))
    return outside, total, worst


def test_depth_interval_contains_every_float32_order():
    # at 640x480 the interval before (the float64 plane, the snapping's reach, 4 units of
    # 2^-24) missed fragments by up to 19 units; the float32 window origin terms grow with
    # the viewport
    outside, total, worst = depth_orders_outside(0, 640, 480, 20000)
    assert total > 500000
    assert outside == 0, f"{outside} of {total} fragments outside, by up to {worst:.1f} units of 2^-24"


def test_depth_interval_small_frame_and_slivers():
    outside, total, worst = depth_orders_outside(1, 200, 150, 8000)
    assert outside == 0, f"{outside} of {total} fragments outside, by up to {worst:.1f} units of 2^-24"


# --- undefined by the specification: any value ---------------------------------------------

def _light_at_vertex_scene(seed, shading):
    rng = np.random.default_rng(seed)
    n = 80
    pos = (rng.uniform(-1, 1, (n, 1, 3)) + rng.normal(scale=0.5, size=(n, 3, 3))).astype(np.float32)
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(n * 3).reshape(-1, 3)
    mesh = Mesh(pos.reshape(-1, 3), nrm.astype(np.float32), idx, idx, closed=False, name="soup")
    light = tuple(float(v) for v in pos[rng.integers(n), rng.integers(3)])
    return Scene(objects=(Object(mesh, MATERIAL_PRESETS["shiny"], shading=shading),),
                 lights=(Light(position=light, ambient=(0.1, 0.1, 0.1)),), camera=Camera(eye=(0, 0.3, 4.0)),
                 name=f"light-at-vertex-{seed}")


@pytest.mark.parametrize("seed", [0, 3])
def test_light_at_a_vertex_is_undefined_there_not_a_violation(seed):
    """normalize(L - P) with L - P = 0 at a Gouraud vertex: the reference's frame is black
    there (its NaN), which the allowed set excluded; the specification leaves it undefined."""
    scene = _light_at_vertex_scene(seed, "gouraud")
    frame = glpipe.render(scene, 96, 72, backend="reference")
    allowed = model.allowed(scene, 96, 72, subpixel_bits=8)
    result = conformance.check(frame, allowed)
    assert result, result.summary()
    black = (frame.color[..., :3] == 0).all(axis=2) & (frame.color[..., 3] > 0)
    assert black.any()
    words = {model.reason_text(int(r)) for r in allowed.reason[black]}
    assert any("normalize of a zero vector" in w for w in words), words
    assert (allowed.color_lo[black] == 0).all() and (allowed.color_hi[black] == 255).all()


def test_light_at_a_vertex_multisampled_keeps_the_triangle():
    """The multisampled (hull) model dropped a triangle whose vertex values were NaN (a light
    at a vertex, flat shading): its pixels were 'not covered', and both renderers cover them."""
    scene, w, h, options = random_scene(10, (64, 48))
    assert options == {"samples": 2}
    frame = glpipe.render(scene, w, h, backend="reference", **options)
    result = glpipe.compare(frame, scene, mode="conformance")
    assert result, result.summary()


@pytest.mark.parametrize("values, expect", [
    # normalize of the zero vector, and of one whose dot(x, x) may flush to 0 in float32
    ([0.0, 0.0, 0.0], "normalize"), ([1e-30, 0.0, 0.0], "normalize"), ([0.3, 0.4, 0.0], None)])
def test_normalize_undefined_where_the_length_may_be_zero(values, expect):
    from glpipe.reference.glsl import intervals as ivm
    v = ivm.iv(np.array(values)[:, None])
    sink = []
    ivm._SINKS.append(sink)
    try:
        out = ivm._normalize(v)
    finally:
        ivm._SINKS.pop()
    lo, hi = ivm.lo_hi(out)
    if expect is None:
        assert not sink and np.isfinite(lo).all() and np.isfinite(hi).all()
    else:
        assert any(kind == ivm.ZERO_NORMALIZE for kind, _ in sink)
        assert (lo == -np.inf).all() and (hi == np.inf).all()


@pytest.mark.parametrize("op, args", [
    ("pow", ([-0.5, -0.1], [2.0, 2.0])), ("log2", ([-1.0, 0.0],)), ("sqrt", ([-1.0, -0.5],)),
    ("div", ([1.0, 1.0], [-1.0, 1.0])), ("inversesqrt", ([0.0, 1.0],))])
def test_nan_producing_operations_are_recorded_undefined(op, args):
    """Every operation the specification leaves undefined is recorded for its lane (the
    fragment's colour then any value), not only bounded as (-inf, inf) for the next step."""
    from glpipe.reference.glsl import intervals as ivm
    fn = {"pow": ivm._pow, "log2": lambda x: ivm._log_like(np.log2, x), "sqrt": ivm._sqrt,
          "div": ivm._div, "inversesqrt": ivm._inversesqrt}[op]
    ivs = [ivm.iv(np.array([a[0]]), np.array([a[1]])) for a in args]
    sink = []
    ivm._SINKS.append(sink)
    try:
        fn(*ivs)
    finally:
        ivm._SINKS.pop()
    assert sink, f"{op} of {args} was not recorded as undefined"


def test_exact_mode_reports_undefined_pixels_apart(gl_context):
    """Exact mode on the light-at-a-vertex Gouraud soup (seed 3): GL's frame and the reference's
    differ on the triangles around that vertex, where the specification leaves the colour
    undefined (normalize of a zero vector), so with the scene known the comparison reports them
    as such, apart from mismatches, and agrees; a wrong pixel where the colour is defined still
    makes it DIFFER."""
    import dataclasses
    scene = _light_at_vertex_scene(3, "gouraud")
    gl = glpipe.render(scene, 64, 48, backend="gl")
    ref = glpipe.render(scene, 64, 48, backend="reference")
    assert not glpipe.compare(gl, ref)                       # without the scene: every difference counts
    result = glpipe.compare(gl, ref, mode="exact", scene=scene)
    assert result, result.summary()
    assert result.undefined > 20 and "normalize of a zero vector" in result.summary()
    assert (result.diff_image[~result.mismatch & (np.abs(gl.color.astype(int) - ref.color.astype(int)).max(-1) > 1)]
            == (0, 200, 255)).all()
    allowed = model.allowed(scene, 64, 48, subpixel_bits=8)
    defined = (gl.color[..., 3] > 0) & ((allowed.reason & conformance.undefined_bits()) == 0)
    y, x = np.argwhere(defined)[0]
    color = gl.color.copy()
    color[y, x, 0] ^= 0x40
    worse = glpipe.compare(dataclasses.replace(gl, color=color), ref, mode="exact", scene=scene)
    assert not worse and worse.mismatch[y, x] and worse.undefined == result.undefined
