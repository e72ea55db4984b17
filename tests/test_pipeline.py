"""Shading models, interpolation, clipping, culling, depth functions and light types:
every feature rendered by both backends and compared pixel by pixel."""
from __future__ import annotations

import numpy as np
import pytest

import glpipe
from conftest import render_pair
from glpipe import MATERIAL_PRESETS, Camera, Light, Material, Mesh, Object, Scene
from glpipe.scene import primitives

LIGHTS = [Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1)),
          Light(direction=(-1, -0.5, -1), diffuse=(0.2, 0.3, 0.6), specular=(0.2, 0.3, 0.6))]


def assert_match(scene, w=160, h=120):
    gl, ref = render_pair(scene, w, h)
    result = glpipe.compare(gl, ref)
    assert result.coverage_mismatch == 0, result.summary()
    assert result, result.summary()
    return gl, ref, result


def sphere_scene(shading, slices=10, stacks=6, **obj):
    return Scene(objects=[Object(primitives.sphere(slices, stacks), MATERIAL_PRESETS["red_plastic"],
                                 shading=shading, **obj)],
                 lights=LIGHTS, camera=Camera(eye=(0, 0.4, 3.2)))


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_shading_models_match(shading, gl_context):
    assert_match(sphere_scene(shading))


def test_flat_shading_is_constant_per_face(gl_context):
    """Every pixel of a triangle has the colour lit at the triangle's first vertex."""
    from glpipe.reference import rasterize, transform
    from glpipe.scene.prepare import prepare
    scene = sphere_scene("flat")
    gl, ref, _ = assert_match(scene)
    draw = prepare(scene, 160, 120).draws[0]
    pos, nrm, _ = draw.obj.mesh.corners()
    v = transform.vertex_stage(pos, nrm, draw.modelview, draw.projection, draw.normal_matrix)
    win = transform.viewport_transform(v.pos_clip.reshape(-1, 3, 4), 160, 120)
    tris = rasterize.setup(win, 160, 120, "back")
    f = rasterize.coverage(tris)
    img = gl.color[::-1].reshape(-1, 4)        # row 0 = bottom, as the fragments
    colours = img[f.y * 160 + f.x, :3]
    for t in np.unique(f.tri):
        c = colours[f.tri == t]
        assert (c == c[0]).all()


def test_shading_models_differ_where_they_should(gl_context):
    flat, gouraud, phong = (glpipe.render(sphere_scene(s), 160, 120, backend="reference")
                            for s in ("flat", "gouraud", "phong"))
    n_flat = len(np.unique(flat.color.reshape(-1, 4), axis=0))
    n_gouraud = len(np.unique(gouraud.color.reshape(-1, 4), axis=0))
    assert n_flat < 80 < n_gouraud           # ~60 visible faces vs a smooth ramp
    # the coarse sphere's Gouraud highlight is smeared over whole triangles; Phong keeps
    # a small, bright, round one
    def highlight(frame):
        g = frame.color[..., 1].astype(int)
        return g.max(), (g > 0.8 * g.max()).sum()
    peak_g, area_g = highlight(gouraud)
    peak_p, area_p = highlight(phong)
    assert peak_p >= peak_g and area_p < area_g


@pytest.mark.parametrize("shading", ["gouraud", "phong"])
def test_screen_linear_interpolation_matches_and_differs(shading, gl_context):
    def scene(interp):
        return Scene(objects=[Object(primitives.plane(1), Material(diffuse=(0.9, 0.9, 0.9)),
                                     scale=(2, 1, 40), translate=(0, -0.5, -20), shading=shading,
                                     interpolation=interp)],
                     lights=[Light(position=(0, 1, 18), attenuation=(0.2, 0.0, 0.01))],
                     camera=Camera(eye=(0, 0, 0.5), target=(0, -0.3, -5), near=0.1, far=100))
    _, persp, _ = assert_match(scene("perspective"))
    _, linear, _ = assert_match(scene("linear"))
    # Gouraud interpolates the colour itself, so screen-linear weights show strongly;
    # Phong interpolates position and normal, which lighting then flattens out
    assert np.abs(persp.color.astype(int) - linear.color.astype(int)).max() > {"gouraud": 20, "phong": 3}[shading]


@pytest.mark.parametrize("shading", ["gouraud", "phong"])
def test_screen_linear_plane_clipped_on_every_side_keeps_its_emission(shading, gl_context):
    """Issue 12.1: a 100-unit plane cut by the side planes and the near plane, with
    ``interpolation = "linear"``. The driver's noperspective clipper makes NaN on edges lying
    on an earlier plane (Mesa draw_pipe_clip.c, interp()): both backends drew those pixels
    black (Gouraud), or GL emission + ambient and the reference black (Phong). The
    emission makes any pixel darker than it impossible."""
    emission = (0.2, 0.1, 0.3)
    scene = Scene(objects=[Object(primitives.plane(1), Material(emission=emission), scale=100,
                                  shading=shading, interpolation="linear")],
                  lights=[Light(direction=(0, -1, -0.5))], camera=Camera(eye=(0, 1, 3)))
    gl, ref, result = assert_match(scene, 64, 48)
    covered = ref.color[..., 3] > 0
    assert covered.sum() > 0.5 * 64 * 48
    floor = np.rint(np.array(emission) * 255) - 1
    for frame in (gl, ref):
        assert (frame.color[covered][:, :3] >= floor).all()


def test_screen_linear_phong_checker_on_a_near_clipped_plane(gl_context):
    """Issue 12.1: Phong, ``interpolation = "linear"``, a checker used as colour, on a plane
    through the near plane (84 % exact, 651 pixels over before)."""
    scene = Scene(objects=[Object(primitives.plane(1), Material(), scale=10, shading="phong",
                                  interpolation="linear", textures=(glpipe.Texture("checker", use="color"),))],
                  lights=[Light(position=(0, 3, 0))], camera=Camera(eye=(0, 0.5, 2), target=(0, 0, -3)))
    _, ref, result = assert_match(scene, 64, 64)
    assert result.exact_fraction == 1.0      # bit-identical interpolation: see reference/shade.py
    assert result.coverage_a > 0.4 * 64 * 64


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("shading", ["gouraud", "phong"])
def test_screen_linear_soup_around_the_eye(shading, seed, gl_context):
    """Random lit triangles around the eye, ``interpolation = "linear"`` and an affine
    texture: cut by every plane, with corners behind the eye; edges made on one plane
    are cut by the next."""
    mesh = _soup_mesh(300, 100 + seed, spread=4.0)
    tc = np.random.default_rng(seed).uniform(0, 1, (len(mesh.positions), 2))
    mesh = Mesh(mesh.positions, mesh.normals, mesh.face_positions, mesh.face_normals, texcoords=tc,
                face_texcoords=mesh.face_positions, closed=False, name="soup")
    tex = (glpipe.Texture("checker", use="diffuse", interpolation="affine", scale=(4, 4)),) if seed % 2 else ()
    scene = Scene(objects=[Object(mesh, MATERIAL_PRESETS["shiny"], shading=shading, interpolation="linear",
                                  cull="none", two_sided=True, textures=tex)],
                  lights=LIGHTS, camera=Camera(eye=(0, 0, 0), target=(0.3, -0.2, -1), near=0.3, far=6))
    _, ref, _ = assert_match(scene)
    assert ref.color[..., 3].astype(bool).mean() > 0.3


def test_floor_through_the_near_plane_to_the_horizon(gl_context):
    scene = Scene(objects=[Object(primitives.plane(4), MATERIAL_PRESETS["plastic"], scale=200,
                                  shading="phong")],
                  lights=[Light(position=(0, 3, -2), attenuation=(1, 0, 0.01))],
                  camera=Camera(eye=(0, 1, 0), target=(0, 0.6, -5), near=0.5, far=150))
    gl, _, result = assert_match(scene, 200, 150)
    assert result.coverage_a > 0.3 * 200 * 150


@pytest.mark.parametrize("cull", ["none", "front"])
def test_camera_inside_a_sphere(cull, gl_context):
    scene = Scene(objects=[Object(primitives.sphere(24, 12), MATERIAL_PRESETS["plastic"], scale=3,
                                  cull=cull, two_sided=True, shading="gouraud")],
                  lights=[Light(position=(0.5, 0.5, 0.5), ambient=(0.1, 0.1, 0.1))],
                  camera=Camera(eye=(0, 0, 0.5), target=(0, 0, -1)))
    gl, _, result = assert_match(scene)
    assert result.coverage_a == 160 * 120


def test_back_culling_hides_the_inside_and_none_shows_it(gl_context):
    base = dict(mesh=primitives.sphere(16, 8), material=MATERIAL_PRESETS["plastic"], scale=3)
    cam = Camera(eye=(0, 0, 0.5), target=(0, 0, -1))
    back = Scene(objects=[Object(**base, cull="back")], lights=LIGHTS, camera=cam)
    none = Scene(objects=[Object(**base, cull="none")], lights=LIGHTS, camera=cam)
    assert assert_match(back)[2].coverage_a == 0
    assert assert_match(none)[2].coverage_a == 160 * 120


def _sliver_scene(faces, positions, cull="back"):
    """An open mesh of ``faces`` (F, 3) on ``positions`` (object space, z = 0), unlit,
    in front of the default camera."""
    mesh = Mesh(np.asarray(positions, np.float32), np.array([[0, 0, 1]], np.float32),
                np.asarray(faces), np.zeros_like(np.asarray(faces)), closed=False, name="slivers")
    white = Material(ambient=(0, 0, 0), diffuse=(0, 0, 0), specular=(0, 0, 0), emission=(1, 1, 1))
    return Scene(objects=[Object(mesh, white, cull=cull)], lights=[], camera=Camera(eye=(0, 0, 3)))


def _scene_sliver(W, H, cull):
    """(3, 3) object-space sliver at z = 0 that covers pixels by its snapped area and is
    culled by its non-zero float area in the draw pipeline: test_rasterize.slivers mapped
    back through the scene's transform, checked on the window positions the reference
    computes for it."""
    from test_rasterize import slivers
    from glpipe.scene.prepare import prepare
    from glpipe.reference import rasterize, transform
    draw = prepare(_sliver_scene([[0, 0, 0]], [[0, 0, 0]]), W, H).draws[0]

    def window(pos):
        v = transform.vertex_stage(pos.reshape(-1, 3), np.zeros((pos.size // 3, 3), np.float32),
                                   draw.modelview, draw.projection, draw.normal_matrix)
        return transform.viewport_transform(v.pos_clip, W, H).reshape(*pos.shape[:-1], 4)

    origin, x_axis, y_axis = window(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32))[:, :2].astype(np.float64)
    S = slivers(np.random.default_rng(7), 4000, W, H)
    xy_window = (S[..., :2].astype(np.float64) + 1) / 2 * [W, H]
    pos = np.zeros((len(S), 3, 3), np.float32)
    pos[..., :2] = np.linalg.solve(np.stack([x_axis - origin, y_axis - origin], axis=1),
                                   (xy_window - origin).reshape(-1, 2).T).T.reshape(-1, 3, 2)
    win = window(pos)
    snapped = rasterize.setup(win, W, H, cull)
    covering = np.unique(snapped.source[rasterize.coverage(snapped).tri])
    decisive = np.setdiff1d(covering, rasterize.setup(win, W, H, cull, float_cull=np.ones(len(S), bool)).source)
    # a zero float area makes the depth plane NaN, which fails the depth test (reference/depth.py)
    decisive = decisive[rasterize.float_area(win[decisive, :, 0].T, win[decisive, :, 1].T) != 0]
    assert len(decisive)
    return pos[decisive[0]]


# A face with two equal corners, one corner far right of the view: it needs clipping and covers nothing.
CLIPPED_DEGENERATE_OBJECT = np.array([[0.2, 0.2, 0], [0.2, 0.2, 0], [30, 0.5, 0]], np.float32)


@pytest.mark.parametrize("cull", ["back", "front"])
def test_sliver_after_a_clipped_face_is_culled_as_the_driver_does(cull, gl_context):
    """Issue 12, through both renderers: a face that needs clipping sends its batch of the
    draw through the driver's draw pipeline, whose cull stage culls a sliver by its float
    area although its snapped area says it faces the other way. Alone, the sliver is drawn."""
    W, H = 64, 48
    sliver = _scene_sliver(W, H, cull)
    alone = _sliver_scene([[0, 1, 2]], sliver, cull)
    after_clipped = _sliver_scene([[0, 1, 2], [3, 4, 5]], np.concatenate([CLIPPED_DEGENERATE_OBJECT, sliver]), cull)
    gl_alone, _, _ = assert_match(alone, W, H)
    gl_after, _, _ = assert_match(after_clipped, W, H)
    assert (gl_alone.color[..., 3] > 0).sum() > 0 and (gl_after.color[..., 3] > 0).sum() == 0


@pytest.mark.parametrize("at", [339, 340, 341], ids=["same-batch", "last-of-batch", "next-batch"])
def test_float_culling_reaches_one_batch_of_an_indexed_draw(at, gl_context):
    """The GL path draws a mesh with 32-bit indices: the driver's draw module takes it in
    batches of 1023 indices (341 faces); only the batch of the clipped face is culled by
    float area. Zero-area faces inside the view fill the gap."""
    W, H = 64, 48
    sliver = _scene_sliver(W, H, "back")
    positions = np.concatenate([CLIPPED_DEGENERATE_OBJECT, sliver, [[0, 0, 0]]])
    faces = np.concatenate([[[0, 1, 2]], np.full((at - 1, 3), 6), [[3, 4, 5]]])
    gl, _, _ = assert_match(_sliver_scene(faces, positions), W, H)
    assert ((gl.color[..., 3] > 0).sum() > 0) == (at >= 341)


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_two_sided_lighting_lights_the_back_of_an_open_surface(shading, gl_context):
    """A plane seen from below, lit from below: its normal points up, away from the light;
    two-sided lighting reverses it on the back face."""
    def scene(two_sided):
        return Scene(objects=[Object(primitives.plane(4), Material(ambient=(0, 0, 0), diffuse=(0.2, 0.8, 0.3)),
                                     shading=shading, two_sided=two_sided)],
                     lights=[Light(position=(0.3, -2, 0.5))],
                     camera=Camera(eye=(0, -2, 2.5), target=(0, 0, 0)))
    _, dark, _ = assert_match(scene(False))
    _, lit, _ = assert_match(scene(True))
    assert dark.color[..., 1].max() == 0 and lit.color[..., 1].max() > 150


def _soup_mesh(n, seed, spread=3.0):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-spread, spread, (n, 1, 3))
    pos = centres + rng.normal(scale=0.6, size=(n, 3, 3))
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(n * 3).reshape(-1, 3)
    return Mesh(pos.reshape(-1, 3), nrm, idx, idx, closed=False, name="soup")


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_lit_soup_crossing_near_and_far_planes(shading, gl_context):
    """Random lit triangles around the eye: through the near plane, the far plane and
    behind the eye. Clipped vertices carry interpolated colours (or normals)."""
    scene = Scene(objects=[Object(_soup_mesh(400, 5), MATERIAL_PRESETS["shiny"], shading=shading,
                                  cull="none", two_sided=True)],
                  lights=LIGHTS, camera=Camera(eye=(0, 0, 0), target=(0, 0, -1), near=0.6, far=2.5))
    assert_match(scene)


def test_faces_in_any_order_give_the_same_image(gl_context):
    """The lecture: with a depth buffer faces can be scanned in any order."""
    mesh = primitives.sphere(100, 51)               # 10,000 faces
    assert mesh.n_faces == 10000
    perm = np.random.default_rng(1).permutation(mesh.n_faces)
    shuffled = Mesh(mesh.positions, mesh.normals, mesh.face_positions[perm], mesh.face_normals[perm],
                    closed=True, name="shuffled")
    def scene(m):
        return Scene(objects=[Object(m, MATERIAL_PRESETS["plastic"], cull="none")], lights=LIGHTS,
                     camera=Camera(eye=(0, 0, 3)))
    gl_a, ref_a, _ = assert_match(scene(mesh))
    gl_b, ref_b, _ = assert_match(scene(shuffled))
    assert np.array_equal(gl_a.color, gl_b.color) and np.array_equal(ref_a.color, ref_b.color)
    assert np.array_equal(gl_a.depth, gl_b.depth) and np.array_equal(ref_a.depth, ref_b.depth)


@pytest.mark.parametrize("depth_func,winner", [("less", 0), ("lequal", 1)])
def test_coincident_quads_resolve_the_same_way(depth_func, winner, gl_context):
    quad = primitives.plane(3)
    colours = [Material(ambient=(0, 0, 0), diffuse=(0, 0, 0), emission=(1, 0, 0)),
               Material(ambient=(0, 0, 0), diffuse=(0, 0, 0), emission=(0, 0, 1))]
    scene = Scene(objects=[Object(quad, colours[i], rotate=(60, 10, 0), depth_func=depth_func)
                           for i in range(2)], camera=Camera(eye=(0, 0, 3)))
    gl, ref, result = assert_match(scene)
    assert np.array_equal(gl.color, ref.color)
    covered = gl.color[..., 3] > 0
    channel = 0 if winner == 0 else 2
    assert (gl.color[covered][:, channel] == 255).all()


def test_eight_lights_of_every_type(gl_context):
    lights = [Light(position=(np.cos(a) * 3, 1.5, np.sin(a) * 3), diffuse=(0.3, 0.2 + 0.1 * (i % 3), 0.1 * i),
                    specular=(0.2, 0.2, 0.2), attenuation=(1, 0.1, 0.02),
                    **({"spot_direction": (-np.cos(a), -0.5, -np.sin(a)), "spot_cutoff": 35, "spot_exponent": 4}
                       if i % 2 else {}))
              for i, a in enumerate(np.linspace(0, 2 * np.pi, 7, endpoint=False))]
    lights.append(Light(direction=(0, -1, 0), diffuse=(0.1, 0.1, 0.1)))
    scene = Scene(objects=[Object(primitives.torus(40, 20), MATERIAL_PRESETS["shiny"], shading="phong"),
                           Object(primitives.plane(6), MATERIAL_PRESETS["matte"], translate=(0, -0.5, 0),
                                  scale=4, shading="gouraud")],
                  lights=lights, camera=Camera(eye=(0, 2.5, 3.5)))
    assert_match(scene)


def test_depth_only_mode_and_linear_depth(backend):
    scene = sphere_scene("gouraud", 32, 16)
    frame = glpipe.render(scene, 96, 64, backend=backend, depth_only=True)
    assert (frame.color[..., 3] == 0).all()
    assert frame.depth.min() < 1.0
    dist = frame.linear_depth()
    drawn = frame.depth < 1
    # the sphere of radius 1 centred 3.22 units away: visible distances within [2.2, 3.3]
    assert 2.1 < dist[drawn].min() < 2.4 and dist[drawn].max() < 3.4
    assert np.allclose(dist[~drawn], scene.camera.far)


LIGHT_KINDS = {
    "directional": [Light(direction=(-1, -0.5, -1))],
    "point": [Light(position=(3, 4, 5))],
    "attenuated": [Light(position=(1, 2, 2), attenuation=(0.5, 0.2, 0.05))],
    "spot": [Light(position=(0, 0, 3), spot_direction=(0, 0, -1), spot_cutoff=12, spot_exponent=4)],
    "mixed": [Light(position=(3, 4, 5)), Light(direction=(1, 0, 1), diffuse=(0.2, 0.2, 0.6)),
              Light(position=(-2, 1, 2), spot_direction=(1, -0.3, -1), spot_cutoff=40)],
}


@pytest.mark.parametrize("shading", ["gouraud", "phong"])
@pytest.mark.parametrize("kind", list(LIGHT_KINDS))
def test_lighting_compiled_for_the_scenes_light_kinds_changes_no_bit(gl_context, monkeypatch, kind, shading):
    """Leaving out the light paths no light takes (glpipe.gl.renderer.light_defines) gives the
    image the shader with every path gives, bit for bit."""
    from glpipe.gl import renderer
    scene = Scene(objects=[Object(primitives.sphere(24, 12), MATERIAL_PRESETS["red_plastic"], shading=shading)],
                  lights=LIGHT_KINDS[kind], camera=Camera(eye=(0, 0.4, 3.2)))
    defines = renderer.light_defines(glpipe.scene.prepare.prepare(scene, 96, 96).lights)
    if kind != "mixed":
        assert sum(defines[k] == "1" for k in ("LIGHTS_DIRECTIONAL", "LIGHTS_SPOT", "LIGHTS_ATTENUATED")) <= 1
    specialised = glpipe.render(scene, 96, 96, backend="gl")
    monkeypatch.setattr(renderer, "light_defines", lambda lights: {"NUM_LIGHTS": str(len(lights))})
    every_path = glpipe.render(scene, 96, 96, backend="gl")
    assert (specialised.color == every_path.color).all()
    assert (specialised.color[..., 3] > 0).mean() > 0.2


def test_gouraud_specular_at_the_terminator(gl_context):
    """Under Gouraud shading one vertex whose light lies exactly along its tangent plane
    (lambert within 1e-7 of 0) lights its triangles with or without the highlight: the
    reference's lambert there is the driver's (its dot and normalize are llvmpipe's,
    reference/glsl/builtins.py; it was +3e-8 against the driver's 0 with v / sqrt(dot) and
    the dot summed in order)."""
    scene = Scene(objects=[Object(primitives.sphere(24, 12), MATERIAL_PRESETS["red_plastic"], shading="gouraud")],
                  lights=[Light(direction=(1, 0, 1), diffuse=(0.2, 0.2, 0.6))], camera=Camera(eye=(0, 0.4, 3.2)))
    assert_match(scene, 96, 96)
