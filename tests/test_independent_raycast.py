"""Coverage, ids and depth of random triangle soups, checked against a ray caster that
shares no code with glpipe (neither its transforms nor its rasterizer): a look-at camera
and a pinhole ray through every pixel centre, written here from the textbook formulas,
and a Möller-Trumbore intersection of every ray with every triangle.

The soups are random triangles around the origin, seen from a random eye close enough
that some triangles cross the near plane (and some pass behind the eye), in several
objects, so the object_id and face_id passes, near-plane clipping, the depth test between
interpenetrating triangles, a non-square image and the field of view are all exercised.

Only one kind of pixel is left out, for a documented reason: a pixel whose centre lies
within ``EDGE_EPS_PX`` of a boundary of the ray-cast image, that is, where a ray moved
by EDGE_EPS_PX in any of 8 directions hits another triangle (or none). The driver snaps
vertices to 1/256 pixel (llvmpipe's 8 subpixel bits) before rasterizing, which moves an
edge by up to ~0.003 pixel, and its top-left rule decides a centre exactly on an edge;
EDGE_EPS_PX is 1/64 pixel, five times that. Where two triangles cross, the boundary is
their intersection line; a pixel there is also left out when the nearest two hits differ
in window depth by less than twice the depth tolerance, since the driver's depth values
are quantised to 24 bits and either triangle may then win.
"""
from __future__ import annotations

import numpy as np
import pytest

import glpipe

W, H = 64, 48
EDGE_EPS_PX = 1.0 / 64
SNAP_PX = 1.0 / 256          # llvmpipe's vertex snapping: 8 subpixel bits
DEPTH_UNIT = 2.0 ** -24      # one step of the 24-bit depth buffer
# Window depth may differ from the exact value by 2 steps (the 24-bit rounding and float32
# z) plus its slope across the pixel times DEPTH_SLOPE_PX: float32 positions and plane
# equations put the driver's depth where the exact plane has it ~1e-5 pixel away. Measured
# on these seeds (llvmpipe, 64x48): at most 7e-5 pixel; allowed 2^-12 = 2.4e-4. llvmpipe
# takes depth from the float positions, not the snapped ones (snapping would be 1/512 px).
DEPTH_SLOPE_PX = 2.0 ** -12
SEEDS = range(8)


def _normalize(v):
    return v / np.linalg.norm(v)


def look_at_rotation(eye, target, up):
    """World -> eye rotation of gluLookAt: rows s, u, -f."""
    f = _normalize(np.asarray(target, float) - eye)
    s = _normalize(np.cross(f, up))
    u = np.cross(s, f)
    return np.stack([s, u, -f])


def ray_cast(tris_eye, near, far, fov_y, offsets_px):
    """For each pixel and each offset of its centre: (the nearest hit's triangle index or -1,
    its planar depth -z_eye, the second-nearest hit's planar depth or inf).

    tris_eye: (T, 3, 3) triangle corners in eye space. Rays leave the eye (the origin) with
    direction (x, y, -1), so the ray parameter t is the planar depth itself."""
    tan = np.tan(np.radians(fov_y) / 2)
    xs = np.arange(W) + 0.5
    ys = np.arange(H) + 0.5                     # row 0 = top
    out_id, out_t, out_t2 = [], [], []
    for dx, dy in offsets_px:
        x_ndc = 2 * (xs[None, :] + dx) / W - 1
        y_ndc = 1 - 2 * (ys[:, None] + dy) / H
        d = np.stack(np.broadcast_arrays(x_ndc * tan * W / H, y_ndc * tan, -np.ones((H, W))), -1)
        d = d.reshape(-1, 1, 3)                 # (P, 1, 3) against (T, 3)
        a, b, c = tris_eye[:, 0], tris_eye[:, 1], tris_eye[:, 2]
        e1, e2 = b - a, c - a
        p = np.cross(d, e2)
        det = np.einsum("ptk,tk->pt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = -a                              # origin - a
            u = np.einsum("ptk,tk->pt", p, s) * inv
            q = np.cross(s, e1)                 # (T, 3)
            v = np.einsum("ptk,tk->pt", d, q) * inv
            t = np.einsum("tk,tk->t", e2, q)[None, :] * inv
        hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= near) & (t <= far)
        t = np.where(hit, t, np.inf)
        order = np.argsort(t, axis=1)
        first = order[:, 0]
        t1 = np.take_along_axis(t, order[:, :1], 1)[:, 0]
        t2 = np.take_along_axis(t, order[:, 1:2], 1)[:, 0] if t.shape[1] > 1 else np.full_like(t1, np.inf)
        out_id.append(np.where(np.isfinite(t1), first, -1).reshape(H, W))
        out_t.append(t1.reshape(H, W))
        out_t2.append(t2.reshape(H, W))
    return np.stack(out_id), np.stack(out_t), np.stack(out_t2)


def window_depth(planar, near, far):
    """Window depth in [0, 1] of a planar depth under the OpenGL perspective projection."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z_ndc = (far + near) / (far - near) - 2 * far * near / ((far - near) * planar)
    return np.where(np.isfinite(planar), (z_ndc + 1) / 2, 1.0)


def random_soup(rng):
    n_objects = int(rng.integers(2, 5))
    per_object = [int(rng.integers(3, 9)) for _ in range(n_objects)]
    objects, tris_world, owner = [], [], []
    for k, n in enumerate(per_object):
        centres = rng.uniform(-1.0, 1.0, (n, 1, 3))
        corners = centres + rng.normal(0, 0.6, (n, 3, 3))
        mesh = glpipe.Mesh.from_arrays(corners.reshape(-1, 3), np.arange(3 * n).reshape(n, 3),
                                       smooth=False, closed=False, name=f"soup{k}")
        objects.append(glpipe.Object(mesh))
        tris_world.append(corners)
        owner += [(k, i) for i in range(n)]
    direction = _normalize(rng.normal(size=3))
    eye = direction * rng.uniform(1.0, 2.2)        # close: some triangles cross the near plane
    target = rng.uniform(-0.3, 0.3, 3)
    camera = glpipe.Camera(eye=tuple(eye), target=tuple(target), up=(0.0, 1.0, 0.0),
                           fov_y=float(rng.uniform(35, 80)), near=float(rng.uniform(0.3, 1.0)),
                           far=float(rng.uniform(4.0, 8.0)))
    scene = glpipe.Scene(objects=tuple(objects), camera=camera, width=W, height=H)
    return scene, np.concatenate(tris_world), np.array(owner)


def expected_passes(scene, tris_world, owner):
    cam = scene.camera
    eye = np.asarray(cam.eye, float)
    R = look_at_rotation(eye, cam.target, np.asarray(cam.up, float))
    tris_eye = (tris_world - eye) @ R.T
    e = EDGE_EPS_PX
    offsets = [(0, 0), (e, 0), (-e, 0), (0, e), (0, -e), (e, e), (e, -e), (-e, e), (-e, -e)]
    ids, t1, t2 = ray_cast(tris_eye, cam.near, cam.far, cam.fov_y, offsets)
    zw = window_depth(t1, cam.near, cam.far)
    zw2 = window_depth(t2, cam.near, cam.far)
    # per pixel, how fast window depth changes across it (the ray caster's own slope)
    grad = np.hypot(zw[1] - zw[2], zw[3] - zw[4]) / (2 * e)
    depth_tol = 2 * DEPTH_UNIT + np.where(np.isfinite(grad), grad, 0) * DEPTH_SLOPE_PX
    no_tie = ~np.isfinite(t2[0]) | (zw2[0] - zw[0] > 2 * depth_tol)
    stable = (ids == ids[0]).all(axis=0) & no_tie
    centre = ids[0]
    obj = np.where(centre >= 0, owner[np.maximum(centre, 0), 0], -1)
    face = np.where(centre >= 0, owner[np.maximum(centre, 0), 1], -1)
    crosses_near = (-tris_eye[..., 2] < cam.near).any(axis=1) & (-tris_eye[..., 2] > cam.near).any(axis=1)
    on_clipped = stable & (centre >= 0) & crosses_near[np.maximum(centre, 0)]
    return obj, face, zw[0], depth_tol, stable, on_clipped


@pytest.mark.parametrize("backend", ["gl", "reference"])
def test_random_triangle_soups_match_an_independent_ray_caster(backend, request):
    if backend == "gl":
        request.getfixturevalue("gl_context")
    checked = excluded = drawn = clipped = 0
    for seed in SEEDS:
        rng = np.random.default_rng(1000 + seed)
        scene, tris_world, owner = random_soup(rng)
        obj, face, zw, depth_tol, stable, on_clipped = expected_passes(scene, tris_world, owner)
        frame = glpipe.render(scene, backend=backend, passes=("object_id", "face_id"))
        where = f"seed {1000 + seed}, {backend}"
        bad_obj = stable & (frame.object_id != obj)
        bad_face = stable & (obj >= 0) & (frame.face_id != face)
        assert not bad_obj.any(), (
            f"{where}: object_id differs from the ray caster at {bad_obj.sum()} pixels, first "
            f"(x, y) = {tuple(int(i) for i in np.argwhere(bad_obj)[0][::-1])}: got "
            f"{frame.object_id[bad_obj][0]}, ray cast {obj[bad_obj][0]}")
        assert not bad_face.any(), (
            f"{where}: face_id differs at {bad_face.sum()} pixels, first (x, y) = "
            f"{tuple(int(i) for i in np.argwhere(bad_face)[0][::-1])}")
        covered = stable & (obj >= 0)
        err = np.abs(frame.depth.astype(np.float64) - zw)
        bad_depth = covered & (err > depth_tol)
        assert not bad_depth.any(), (
            f"{where}: window depth differs at {bad_depth.sum()} pixels by up to "
            f"{err[bad_depth].max() / DEPTH_UNIT:.1f} units of 2^-24 (allowed there: "
            f"{depth_tol[bad_depth].max() / DEPTH_UNIT:.1f})")
        assert (frame.depth[stable & (obj < 0)] == 1.0).all(), f"{where}: depth not 1 where empty"
        checked += int(stable.sum())
        excluded += int((~stable).sum())
        drawn += int(covered.sum())
        clipped += int(on_clipped.sum())
    # the exclusion must leave a real test: most pixels checked, many of them covered
    assert excluded < 0.1 * (checked + excluded), (checked, excluded)
    assert drawn > 0.2 * checked, (drawn, checked)
    assert clipped > 100, f"only {clipped} checked pixels show triangles cut by the near plane"


def test_the_ray_caster_itself_on_a_known_triangle():
    """The oracle checked by hand: a triangle facing the eye at planar depth 2 covering the
    image's centre, and nothing outside it; a ray cast whose id or depth is wrong here
    would make the comparison above meaningless."""
    tri = np.array([[[-1.0, -1.0, -2.0], [1.0, -1.0, -2.0], [0.0, 1.0, -2.0]]])
    ids, t1, _ = ray_cast(tri, 0.5, 10.0, 90.0, [(0, 0)])
    assert ids[0, H // 2, W // 2] == 0 and t1[0, H // 2, W // 2] == pytest.approx(2.0)
    assert ids[0, 0, 0] == -1 and ids[0, H - 1, 0] == -1
    # fov 90: the image's half height is tan(45 deg) * 2 = 2 at depth 2, so the bottom edge
    # y = -1 of the triangle is a quarter of the height below the centre
    column = ids[0, :, W // 2]
    assert column[H // 2 + H // 4 - 1] == 0 and column[H // 2 + H // 4 + 1] == -1
    # beyond far or nearer than near: no hit
    assert (ray_cast(tri, 0.5, 1.5, 90.0, [(0, 0)])[0] == -1).all()
    assert (ray_cast(tri, 2.5, 10.0, 90.0, [(0, 0)])[0] == -1).all()
    assert window_depth(np.array([0.5, 10.0]), 0.5, 10.0) == pytest.approx([0.0, 1.0])
