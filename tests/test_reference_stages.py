"""Each reference stage against numbers worked by hand, and against the driver where the
stage must be bit-exact (the vertex transform)."""
from __future__ import annotations

import math

import moderngl
import numpy as np
import pytest

import glpipe
from glpipe import Camera, Light, Material, Object, Scene
from glpipe.scene import primitives
from glpipe.scene import transforms
from glpipe.scene.prepare import prepare
from glpipe.reference import clip, depth, interpolate, lighting, output, rasterize, transform

F32 = np.float32


def _lights(scene):
    return prepare(scene, 8, 8).lights


def _one_light_scene(**light):
    return Scene(lights=[Light(**light)], camera=Camera(eye=(0, 0, 5)))


# ----------------------------------------------------------------- lighting
def test_red_object_in_green_light_lecture_numbers():
    """ρa = ρd = (0.8, 0.2, 0.1), Id = Is = (0.15, 0.7, 0.15), lambert = 1:
    diffuse = (0.12, 0.14, 0.015), i.e. (31, 36, 4) in 8 bits."""
    mat = Material(ambient=(0.8, 0.2, 0.1), diffuse=(0.8, 0.2, 0.1), specular=(0, 0, 0))
    scene = _one_light_scene(direction=(0, 0, -1), ambient=(0, 0, 0), diffuse=(0.15, 0.7, 0.15),
                             specular=(0.15, 0.7, 0.15))
    # eye space: the surface faces the eye and the (directional) light shines straight at it
    c = lighting.phong_lighting(np.array([[0, 0, -5.0]], F32), np.array([[0, 0, 1.0]], F32), mat,
                                _lights(scene), np.zeros(3, F32))
    np.testing.assert_allclose(c[0], [0.12, 0.14, 0.015], rtol=1e-6)
    assert output.quantize_color(c)[0].tolist() == [31, 36, 4]


def test_sphere_30_45_25_in_white_light():
    mat = Material(ambient=(0, 0, 0), diffuse=(0.3, 0.45, 0.25), specular=(0, 0, 0))
    scene = _one_light_scene(direction=(0, 0, -1), diffuse=(1, 1, 1), specular=(1, 1, 1))
    c = lighting.phong_lighting(np.array([[0, 0, -5.0]], F32), np.array([[0, 0, 1.0]], F32), mat,
                                _lights(scene), np.zeros(3, F32))
    np.testing.assert_allclose(c[0], [0.3, 0.45, 0.25], rtol=1e-6)


def test_lambert_and_specular_terms():
    """Light at 60° from the normal: lambert = cos 60° = 0.5. The half-way vector of the
    unit vectors to the light and the eye gives phong = cos 30°; specular is yellow
    (the light's colour) even on a red surface."""
    mat = Material(ambient=(0, 0, 0), diffuse=(1, 0, 0), specular=(1, 1, 1), shininess=2)
    s = (math.sin(math.radians(60)), 0, math.cos(math.radians(60)))
    scene = Scene(lights=[Light(direction=tuple(-v for v in s), diffuse=(1, 1, 0), specular=(1, 1, 0))],
                  camera=Camera(eye=(0, 0, 5)))
    c = lighting.phong_lighting(np.array([[0, 0, -5.0]], F32), np.array([[0, 0, 1.0]], F32), mat,
                                _lights(scene), np.zeros(3, F32))[0]
    lambert = 0.5
    phong = math.cos(math.radians(30)) ** 2
    np.testing.assert_allclose(c, [min(1, lambert + phong), phong, 0], rtol=1e-5)


def test_no_highlight_when_light_is_behind_the_surface():
    mat = Material(ambient=(0, 0, 0), diffuse=(1, 1, 1), specular=(1, 1, 1), shininess=1)
    scene = _one_light_scene(direction=(0, 0, 1))   # travels away from the eye: lights the back
    c = lighting.phong_lighting(np.array([[0, 0, -5.0]], F32), np.array([[0, 0, 1.0]], F32), mat,
                                _lights(scene), np.zeros(3, F32))
    assert c.tolist() == [[0.0, 0.0, 0.0]]


def test_spot_and_attenuation_follow_fixed_function_gl():
    mat = Material(ambient=(0, 0, 0), diffuse=(1, 1, 1), specular=(0, 0, 0))
    # eye at (0,0,5) looking at the origin; a point light 2 units above the point (0,0,0)
    scene = _one_light_scene(position=(0, 2, 0), spot_direction=(0, -1, 0), spot_cutoff=30,
                             spot_exponent=2, attenuation=(1, 0.5, 0.25))
    L = _lights(scene)
    pts = np.array([[0, 0, -5.0], [1.0, 0, -5.0], [3.0, 0, -5.0]], F32)   # eye space
    nrm = np.tile(np.array([[0, 1.0, 0]], F32), (3, 1))
    c = lighting.phong_lighting(pts, nrm, mat, L, np.zeros(3, F32))[:, 0]
    d0 = 2.0
    assert c[0] == pytest.approx(1 / (1 + 0.5 * d0 + 0.25 * d0 ** 2), rel=1e-5)
    d1 = math.hypot(1, 2)
    cos1 = 2 / d1                                     # 26.6° from the spot axis: inside
    assert c[1] == pytest.approx(cos1 ** 2 * cos1 / (1 + 0.5 * d1 + 0.25 * d1 ** 2), rel=1e-5)
    assert c[2] == 0.0                                # 56° from the axis: outside the cone


# ---------------------------------------------------------------- transform
def test_vertex_stage_is_bit_exact_with_the_driver(gl_context):
    """Transform feedback of the same GLSL mat4 products: identical float32 bits."""
    ctx = gl_context.ctx
    gl_context.make_current()
    prog = ctx.program(vertex_shader="""#version 330 core
uniform mat4 u_modelview; uniform mat4 u_projection; uniform mat3 u_normal_matrix;
in vec3 a_position; in vec3 a_normal;
out vec4 v_clip; out vec3 v_eye; out vec3 v_normal;
void main() { vec4 e = u_modelview * vec4(a_position, 1.0); v_eye = e.xyz;
  v_clip = u_projection * e; v_normal = u_normal_matrix * a_normal; gl_Position = v_clip; }""",
                       varyings=["v_clip", "v_eye", "v_normal"])
    rng = np.random.default_rng(7)
    pos = rng.normal(size=(5000, 3)).astype(F32)
    nrm = rng.normal(size=(5000, 3)).astype(F32)
    obj = Object(primitives.cube(), translate=(0.3, -1, 2), rotate=(10, 20, 30), scale=(2, 0.5, 1))
    scene = Scene(objects=[obj], camera=Camera(eye=(1, 2, 6), fov_y=50))
    draw = prepare(scene, 320, 200).draws[0]
    prog["u_modelview"].write(draw.modelview.T.tobytes())
    prog["u_projection"].write(draw.projection.T.tobytes())
    prog["u_normal_matrix"].write(draw.normal_matrix.T.tobytes())
    vbo = ctx.buffer(np.hstack([pos, nrm]).tobytes())
    out = ctx.buffer(reserve=len(pos) * 10 * 4)
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "a_position", "a_normal")])
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    vao.transform(out, moderngl.POINTS, vertices=len(pos))
    got = np.frombuffer(out.read(), F32).reshape(-1, 10)
    ctx.detect_framebuffer(0).use()           # never leave a deleted framebuffer bound
    for o in (vao, vbo, out, prog, fbo):
        o.release()
    v = transform.vertex_stage(pos, nrm, draw.modelview, draw.projection, draw.normal_matrix)
    assert np.array_equal(got[:, 0:4], v.pos_clip)
    assert np.array_equal(got[:, 4:7], v.pos_eye)
    assert np.array_equal(got[:, 7:10], v.normal_eye)


def test_normals_use_inverse_transpose_under_non_uniform_scale():
    """A sphere scaled (3, 1, 1) is an ellipsoid: the eye-space normal must stay
    perpendicular to the surface, which M itself would not give."""
    mesh = primitives.sphere(16, 8)
    obj = Object(mesh, scale=(3, 1, 1), rotate=(0, 25, 0))
    scene = Scene(objects=[obj], camera=Camera(eye=(0, 0, 10)))
    draw = prepare(scene, 64, 64).draws[0]
    pos, nrm, _ = mesh.corners()
    v = transform.vertex_stage(pos, nrm, draw.modelview, draw.projection, draw.normal_matrix)
    tris = v.pos_eye.reshape(-1, 3, 3)
    edges = tris[:, 1] - tris[:, 0]             # lies in the surface, near vertex 0
    n0 = v.normal_eye.reshape(-1, 3, 3)[:, 0]
    # the exact normal of the transformed surface at vertex 0 is M^-T n
    m3 = draw.modelview[:3, :3].astype(np.float64)
    exact = (np.linalg.inv(m3).T @ nrm.reshape(-1, 3, 3)[:, 0].T).T
    cos = np.einsum("ij,ij->i", n0, exact) / np.linalg.norm(n0, axis=1) / np.linalg.norm(exact, axis=1)
    assert cos.min() > 0.99999
    wrong = (m3 @ nrm.reshape(-1, 3, 3)[:, 0].T).T      # transforming by M tilts the normals
    cos_wrong = np.einsum("ij,ij->i", wrong, exact) / np.linalg.norm(wrong, axis=1) / np.linalg.norm(exact, axis=1)
    assert cos_wrong.min() < 0.9
    assert np.isfinite(edges).all()


def test_viewport_transform_maps_ndc_corners_to_pixel_edges():
    P = np.array([[-1, -1, -1, 1], [1, 1, 1, 1], [0, 0, 0, 2]], F32)
    win = transform.viewport_transform(P, 640, 480)
    assert win[0].tolist() == [0, 0, 0, 1]
    assert win[1].tolist() == [640, 480, 1, 1]
    assert win[2].tolist() == [320, 240, 0.5, 0.5]


def test_linear_depth_inverts_the_pseudodepth():
    near, far = 0.5, 40.0
    proj = transforms.perspective(60, 1.0, near, far)
    z_eye = -np.array([0.5, 1.0, 7.0, 40.0])
    clip_ = proj @ np.vstack([np.zeros((2, 4)), z_eye, np.ones(4)])
    d_window = (clip_[2] / clip_[3]) * 0.5 + 0.5
    a, b = proj[2, 2], proj[2, 3]
    np.testing.assert_allclose((a * z_eye + b) / (-z_eye), clip_[2] / clip_[3])  # the lecture's d(Pz)
    np.testing.assert_allclose(transforms.linear_depth(d_window, near, far), -z_eye, rtol=1e-12)


# --------------------------------------------------------------------- clip
def test_clip_vertex_40_percent_gets_60_40_colour():
    """The lecture's example: A is 40% of the way from V0 to V1, so its colour is
    60% of V0's and 40% of V1's."""
    v0 = np.array([1.0, 0.0, 0.0, 0.2, 0.4, 0.6], F32)
    v1 = np.array([0.0, 1.0, 1.0, 0.8, 0.1, 0.0], F32)
    a = clip.lerp_vertex(v0, v1, 0.4)
    np.testing.assert_allclose(a[3:], 0.6 * v0[3:] + 0.4 * v1[3:], rtol=1e-6)


def test_clip_against_near_plane_interpolates_every_attribute():
    """V0 is behind the near plane (z < -w); the plane cuts V0V1 and V0V2 40% of the way
    from V0; the new corners carry 60%/40% blends of the colours."""
    # near-plane distance d = z + w: V0 -0.4, V1 and V2 +0.6, so t = 0.4 / (0.4 + 0.6)
    pos = np.array([[[0, 0, -1.4, 1.0], [0, 0.5, -0.4, 1.0], [0.5, 0, -0.4, 1.0]]], F32)
    col = np.array([[[1, 0, 0], [0, 1, 0], [0, 0, 1]]], F32)
    c = clip.clip_triangles(pos, col)
    assert len(c.source) == 2                      # a quad: two fan triangles
    verts = c.values.reshape(-1, 3)
    for expected in ([0.6, 0.4, 0.0], [0.6, 0.0, 0.4]):
        assert np.isclose(verts, expected, atol=1e-6).all(axis=1).any()
    assert (c.pos_clip[..., 2] + c.pos_clip[..., 3] >= -1e-7).all()
    assert c.made.sum() == 3                        # each fan triangle has the new corners


def test_clip_drops_outside_and_keeps_inside():
    inside = [[0, 0, 0, 1], [0.5, 0, 0, 1], [0, 0.5, 0, 1]]
    outside = [[2, 0, 0, 1], [3, 0, 0, 1], [2, 1, 0, 1]]
    behind = [[0, 0, 0, -1], [0.5, 0, 0, -1], [0, 0.5, 0, -1]]
    c = clip.clip_triangles(np.array([inside, outside, behind], F32), np.zeros((3, 3, 1), F32))
    assert c.source.tolist() == [0]
    assert np.array_equal(c.pos_clip[0], np.array(inside, F32))


def _screen_linear_truth(tri_clip, tri_values, points_clip):
    """float64: the screen-linear value at clip-space points of a triangle, from the
    triangle's corners alone: P = Σ λ_i V_i (Σ λ_i = 1), screen weights λ_i·w_i / w_P."""
    V = tri_clip.astype(np.float64)
    M = np.vstack([V.T, np.ones(3)])                               # (5, 3)
    rhs = np.hstack([points_clip.astype(np.float64), np.ones((len(points_clip), 1))])
    lam = np.linalg.lstsq(M, rhs.T, rcond=None)[0].T                # (n, 3)
    mu = lam * V[:, 3]
    return (mu @ tri_values.astype(np.float64)) / mu.sum(axis=1, keepdims=True)


def _knife_edge_triangles(n, seed):
    """Triangles far bigger than the view volume, many with corners behind the eye and
    corners put exactly on a plane (x = ±w, y = ±w, z = -w): clipping against one plane
    makes edges that lie on it, and the next plane cuts those edges."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-4, 4, (n, 3, 4)).astype(F32)
    pos[..., 3] = rng.uniform(-1, 3, (n, 3))
    on = rng.integers(0, 4, (n, 3))                    # 0: free; 1: x = ±w; 2: y = ±w; 3: z = -w
    sign = rng.choice([-1, 1], (n, 3)).astype(F32)
    pos[..., 0] = np.where(on == 1, sign * pos[..., 3], pos[..., 0])
    pos[..., 1] = np.where(on == 2, sign * pos[..., 3], pos[..., 1])
    pos[..., 2] = np.where(on == 3, -pos[..., 3], pos[..., 2])
    return pos, rng.uniform(-1, 1, (n, 3, 2)).astype(F32)


def _clip_screen_linear(pos, vals):
    """Screen-linear values through the clipper the way the reference renders them: a·w
    and w as ordinary attributes, then a = (a·w)/w at every corner."""
    w = pos[..., 3:4]
    c = clip.clip_triangles(pos, np.concatenate([vals * w, w], axis=2).astype(F32))
    return c, c.values[..., :-1] / c.values[..., -1:]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_clip_screen_linear_attributes_are_the_screen_interpolation_of_the_corners(seed):
    """The GL specification: a clipped vertex's noperspective attribute is its edge's end
    values interpolated with t "adjusted to vary linearly in screen space" -- never a NaN.
    Mesa's clipper measures that t from the NDC x of the edge's ends, 0/0 for an edge lying
    on a plane clipped earlier (draw_pipe_clip.c, interp()); the reference copied it. The
    random triangles also make corners behind the eye (w <= 0) that a later plane cuts
    away, where no per-edge screen t exists."""
    pos, vals = _knife_edge_triangles(3000, seed)
    c, got = _clip_screen_linear(pos, vals)
    assert c.made.any() and len(c.source) > len(pos) // 2
    assert np.isfinite(got).all()
    truth = np.empty_like(got, dtype=np.float64)
    for t in range(len(c.source)):
        truth[t] = _screen_linear_truth(pos[c.source[t]], vals[c.source[t]], c.pos_clip[t])
    # float32: the clip lerps of a·w and the final division, each a few ulps of
    # max|a_i·w_i| / w_corner (|a| <= 1); surviving corners have w_corner >= 0
    w_corner = c.pos_clip[..., 3].astype(np.float64)
    w_max = np.abs(pos[c.source][..., 3]).max(axis=1)[:, None]
    bound = 1e-5 * (1 + w_max / np.maximum(w_corner, 1e-6))
    assert (np.abs(got - truth).max(axis=2) <= bound).all()


def test_clip_screen_linear_on_an_edge_lying_on_the_right_plane():
    """The knife edge by hand: the right plane makes corners on x = w; the near plane then
    cuts an edge between two of them, whose ends both have NDC x = 1 (the driver's t =
    0/0). The corner made there has the screen-linear value of the original triangle."""
    pos = np.array([[[3.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0], [0.5, 0.5, -3.0, 0.5]]], F32)
    vals = np.array([[[1.0], [0.0], [0.5]]], F32)
    c, got = _clip_screen_linear(pos, vals)
    x_ndc = c.pos_clip[..., 0] / c.pos_clip[..., 3]
    on_both = c.made & np.isclose(x_ndc, 1) & np.isclose(c.pos_clip[..., 2], -c.pos_clip[..., 3])
    assert on_both.any()
    truth = _screen_linear_truth(pos[0], vals[0], c.pos_clip[on_both])
    np.testing.assert_allclose(got[on_both], truth, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_screen_linear_gouraud_through_clip_planes_is_the_screen_interpolation(seed):
    """Every pixel of a Gouraud triangle with ``interpolation = "linear"`` that crosses
    the side planes and reaches behind the eye has the screen-linear blend of its three
    corner colours, worked in float64 from the corners alone (before: NaN, drawn black,
    on every triangle fanned from a corner made on an edge lying on an earlier plane)."""
    from glpipe import Mesh
    from glpipe.scene.geometry import vertex_input
    rng = np.random.default_rng(seed)
    w, h = 64, 48
    for _ in range(40):           # a triangle that clipping cuts on several planes and still shows
        pos = rng.uniform(-30, 30, (3, 3)) + (0, 0, -5)
        pos[rng.integers(3), 2] = rng.uniform(0.5, 10)          # one corner behind the eye
        nrm = rng.normal(size=(3, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        mesh = Mesh(pos, nrm, [[0, 1, 2]], [[0, 1, 2]], closed=False, name="tri")
        scene = Scene(objects=[Object(mesh, Material(diffuse=(0.9, 0.6, 0.3), ambient=(0.1, 0.1, 0.1)),
                                      shading="gouraud", interpolation="linear", cull="none")],
                      lights=[Light(position=(0, 2, -3), ambient=(0.2, 0.2, 0.2))],
                      camera=Camera(eye=(0, 0, 0), target=(0, 0, -1), near=0.5, far=80))
        draw = prepare(scene, w, h).draws[0]
        v = transform.vertex_stage(vertex_input(mesh).positions, vertex_input(mesh).normals,
                                   draw.modelview, draw.projection, draw.normal_matrix)
        codes = clip.clip_codes(v.pos_clip)
        frame = glpipe.render(scene, w, h, backend="reference")
        covered = frame.color[..., 3] > 0
        if bin(int(np.bitwise_or.reduce(codes))).count("1") >= 3 and covered.sum() > 200:
            break
    else:
        raise AssertionError(f"seed {seed}: no triangle cut by 3 planes that covers 200 pixels")
    corner_color = lighting.phong_lighting(v.pos_eye, v.normal_eye, draw.obj.material,
                                           prepare(scene, w, h).lights, prepare(scene, w, h).global_ambient)
    rows, cols = np.nonzero(covered)
    xy_ndc = np.stack([(cols + 0.5) / w * 2 - 1, ((h - 1 - rows) + 0.5) / h * 2 - 1], axis=1)
    V = v.pos_clip.astype(np.float64)
    # clip barycentrics of the point seen through each pixel centre: x - X·w = y - Y·w = 0
    M = np.stack([np.stack([V[:, 0] - X * V[:, 3], V[:, 1] - Y * V[:, 3], np.ones(3)])
                  for X, Y in xy_ndc])
    lam = np.linalg.solve(M, np.broadcast_to([[0.0], [0.0], [1.0]], (len(M), 3, 1)))[..., 0]
    mu = lam * V[:, 3]
    truth = (mu @ corner_color.astype(np.float64)) / mu.sum(axis=1, keepdims=True)
    expected = np.rint(np.clip(truth, 0, 1) * 255)
    got = frame.color[rows, cols, :3].astype(np.float64)
    # one step: float32 rounding next to a (k + 0.5)/255 boundary
    assert np.abs(got - expected).max() <= 1


# -------------------------------------------------------------- interpolate
def test_hyperbolic_interpolation_walks_the_lecture_derivation():
    """A scanline from projected a (of A, w_A) to projected b (of B, w_B): at screen
    fraction f the attribute is lerp(S_A/w_A, S_B/w_B, f) / lerp(1/w_A, 1/w_B, f), which
    is the value at the 3D point R(f) = A + (B - A)·g(f) that projects to it."""
    A = np.array([-1.0, 0.0, -2.0])     # eye space
    B = np.array([1.0, 0.0, -6.0])
    S_A, S_B = 0.0, 1.0
    proj = transforms.perspective(90, 1.0, 0.5, 10.0)
    alpha = proj @ np.append(A, 1)
    beta = proj @ np.append(B, 1)
    a_x, b_x = alpha[0] / alpha[3], beta[0] / beta[3]
    for f in (0.0, 0.25, 0.5, 0.9, 1.0):
        x = a_x + (b_x - a_x) * f                       # screen-space point at fraction f
        s = np.interp(f, [0, 1], [S_A / alpha[3], S_B / beta[3]]) / np.interp(f, [0, 1], [1 / alpha[3], 1 / beta[3]])
        # g: the 3D fraction whose projection is x
        g = f * alpha[3] / (f * alpha[3] + (1 - f) * beta[3])
        R = A + (B - A) * g
        r = proj @ np.append(R, 1)
        assert r[0] / r[3] == pytest.approx(x)
        assert s == pytest.approx(S_A + (S_B - S_A) * g)
    # and the reference's plane-equation interpolation agrees along a real triangle
    tri_clip = np.array([[alpha, beta, proj @ np.array([-1.0, 1.0, -2.0, 1.0])]], F32)
    win = transform.viewport_transform(tri_clip, 64, 64)
    vals = np.array([[[S_A], [S_B], [S_A]]], F32)
    px = np.array([20, 30, 40])
    py = np.full(3, int(win[0, 0, 1]))
    got = interpolate.interpolate(win, vals, np.zeros(3, int), px, py)[:, 0]
    # expected: project each pixel centre back onto the triangle's plane, read s there
    for k, x_pix in enumerate(px):
        x_ndc = (x_pix + 0.5) / 32 - 1
        y_ndc = (py[k] + 0.5) / 32 - 1
        # the plane z = -2 - 2(x + 1) * ... solve for the eye point on the triangle's plane
        P0, P1, P2 = A, B, np.array([-1.0, 1.0, -2.0])
        n = np.cross(P1 - P0, P2 - P0)
        d = np.array([x_ndc * 1.0, y_ndc * 1.0, -1.0])   # fov 90: ray through the pixel
        t = np.dot(n, P0) / np.dot(n, d)
        P = d * t
        bary = np.linalg.lstsq(np.stack([P1 - P0, P2 - P0], 1), P - P0, rcond=None)[0]
        s_true = S_A + bary[0] * (S_B - S_A)
        assert got[k] == pytest.approx(s_true, abs=2e-5)


# -------------------------------------------------------------- rasterize/depth
def test_snap_to_eight_subpixel_bits_rounds_half_to_even():
    xy = np.array([[0.5, 0.5], [1.5 + 1 / 512, 0.5], [1.5 + 3 / 512, 0.5]], F32)
    assert rasterize.snap(xy)[:, 0].tolist() == [0, 256, 258]


def test_zero_area_and_culled_triangles_are_dropped():
    ccw = [[10, 10, 0.5, 1], [20, 10, 0.5, 1], [10, 20, 0.5, 1]]
    cw = [ccw[0], ccw[2], ccw[1]]
    flat = [[10, 10, 0.5, 1], [20, 20, 0.5, 1], [30, 30, 0.5, 1]]
    win = np.array([ccw, cw, flat], F32)
    assert rasterize.setup(win, 64, 64, "none").source.tolist() == [0, 1]
    assert rasterize.setup(win, 64, 64, "back").source.tolist() == [0]
    assert rasterize.setup(win, 64, 64, "front").source.tolist() == [1]


def test_depth_quantization_and_ties():
    assert depth.quantize(np.array([0.0, 1.0, 0.5], F32)).tolist() == [0, 2 ** 24 - 1, 2 ** 23]
    zbuf = np.full(2, depth.DEPTH_MAX, np.int64)
    pixel = np.array([0, 0, 1, 1])
    zq = np.array([100, 100, 50, 40])
    order = np.array([0, 1, 2, 3])
    assert sorted(depth.resolve(pixel, zq, order, zbuf.copy(), "less").tolist()) == [0, 3]
    assert sorted(depth.resolve(pixel, zq, order, zbuf.copy(), "lequal").tolist()) == [1, 3]
    zbuf[:] = 100
    assert depth.resolve(pixel[:2], zq[:2], order[:2], zbuf.copy(), "less").tolist() == []
    assert depth.resolve(pixel[:2], zq[:2], order[:2], zbuf.copy(), "lequal").tolist() == [1]


def test_output_quantisation():
    c = np.array([[0.0, 0.5, 1.0], [-0.2, 1.7, 0.501 / 255]], F32)
    assert output.quantize_color(c).tolist() == [[0, 128, 255], [0, 255, 1]]


def test_reference_imports_nothing_from_opengl():
    import subprocess
    import sys
    code = ("import sys, glpipe, glpipe.reference, glpipe.formats.scenefile, glpipe.testing.comparison; "
            "s = glpipe.load_scene('examples/red_in_green.toml'); "
            "glpipe.render(s, 32, 32, backend='reference'); "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('moderngl', 'glcontext', '_moderngl') "
            "or m.startswith('glpipe.gl')]; print(bad); assert not bad, bad")
    from conftest import ROOT
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
