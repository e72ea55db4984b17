"""Cameras: OpenCV intrinsics, poses in OpenGL or OpenCV axes, orthographic projection and
an object's model matrix, on both backends under the policy
(glpipe.testing.comparison.policy_for)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import glpipe
from conftest import render_pair
from glpipe import MATERIAL_PRESETS, Camera, Light, Mesh, Object, Scene, SceneError
from glpipe.formats.scenefile import load_scene
from glpipe.scene import primitives, transforms
from glpipe.testing.comparison import policy_for

W, H = 160, 120
LIGHTS = (Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1)),
          Light(direction=(-1, -0.5, -1), diffuse=(0.2, 0.3, 0.6), specular=(0.2, 0.3, 0.6)))
CV = np.diag([1.0, -1.0, -1.0, 1.0])      # OpenCV camera axes <-> OpenGL eye axes


def assert_agree(scene, width=None, height=None):
    gl, ref = render_pair(scene, width, height)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result.coverage_mismatch == 0, result.summary()
    assert result, result.summary()
    assert (ref.color[..., 3] > 0).any(), "nothing drawn"
    return gl, ref


def rigid(seed) -> np.ndarray:
    """A random rotation and translation (camera-to-world)."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = q, rng.normal(size=3) * 2
    return m


def two_objects():
    return (Object(primitives.sphere(16, 10), MATERIAL_PRESETS["red_plastic"], shading="phong",
                   translate=(-0.6, 0.1, 0.0), scale=0.5),
            Object(primitives.cube(), MATERIAL_PRESETS["plastic"], translate=(0.7, -0.2, -0.5),
                   rotate=(20, 35, 0), scale=0.6))


# ------------------------------------------------------------------ intrinsics
K = dict(fx=130.0, fy=118.0, cx=70.3, cy=48.6)     # principal point off centre (79.5, 59.5)


def snapped_window(scene) -> tuple[np.ndarray, np.ndarray]:
    """The reference's snapped window x, y (1/256 px, centre offset removed, y up) of each
    distinct vertex of the scene's first object, and those vertices (object space)."""
    from glpipe.reference import rasterize, transform
    from glpipe.scene.geometry import vertex_input
    from glpipe.scene.prepare import prepare
    prep = prepare(scene)
    draw = prep.draws[0]
    vin = vertex_input(draw.obj.mesh)
    v = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                               draw.normal_matrix)
    window = transform.viewport_transform(v.pos_clip, prep.width, prep.height)
    xy, ok = rasterize.vertex_fixed(window)
    assert ok.all()
    return xy, vin.positions.astype(np.float64)


def point_mesh(points) -> Mesh:
    n = len(points)
    faces = np.stack([np.arange(n), np.roll(np.arange(n), 1), np.roll(np.arange(n), 2)], axis=1)
    return Mesh(points, [[0.0, 0.0, 1.0]], faces, np.zeros_like(faces), closed=False)


@pytest.mark.parametrize("posed", [False, True])
def test_intrinsics_project_points_like_opencv(posed):
    """u = fx X/Z + cx, v = fy Y/Z + cy (OpenCV's projectPoints without distortion) for the
    camera-space (X, Y, Z) of each vertex, against the reference's snapped window position:
    pixel (u, v) (row v from the top) is window (u + 0.5, H - v - 0.5), snapped to 256 u and
    256 (H - 1 - v)."""
    rng = np.random.default_rng(7)
    pts_cam = np.column_stack([rng.uniform(-2, 2, 200), rng.uniform(-1.5, 1.5, 200),
                               rng.uniform(2, 9, 200)])           # OpenCV camera space, Z forward
    c2w = rigid(3) if posed else np.eye(4)
    pts_world = (c2w[:3, :3] @ pts_cam.T).T + c2w[:3, 3]
    cam = Camera.from_intrinsics(**K, width=W, height=H, near=0.5, far=20.0,
                                 pose=c2w if posed else None)
    scene = Scene(objects=[Object(point_mesh(pts_world.astype(np.float32)))], camera=cam)
    assert (scene.width, scene.height) == (W, H)          # the size K is for
    xy, pos_world = snapped_window(scene)
    # the vertices as the renderers read them (float32), taken back to camera space by hand
    X, Y, Z = (c2w[:3, :3].T @ (pos_world - c2w[:3, 3]).T)
    u = K["fx"] * X / Z + K["cx"]
    v = K["fy"] * Y / Z + K["cy"]
    assert np.abs(xy[:, 0] - 256 * u).max() <= 1
    assert np.abs(xy[:, 1] - 256 * (H - 1 - v)).max() <= 1


def test_intrinsics_pixel_centre_is_k_coordinate(backend):
    """A small triangle around the camera-space point that K projects to (u, v) = (37, 22)
    covers the pixel in column 37, row 22 from the top, and no other, on both backends."""
    cam = Camera.from_intrinsics(**K, width=W, height=H, near=0.5, far=20.0)
    u, v, Z, r = 37.0, 22.0, 4.0, 0.3           # r: pixels from the point to each corner
    angles = np.radians([90.0, 210.0, 330.0])
    us, vs = u + r * np.cos(angles), v - r * np.sin(angles)
    pts = np.column_stack([(us - K["cx"]) * Z / K["fx"], (vs - K["cy"]) * Z / K["fy"],
                           np.full(3, Z)])
    mesh = Mesh(pts, [[0.0, 0.0, -1.0]], [[0, 1, 2]], [[0, 0, 0]], closed=False)
    scene = Scene(objects=[Object(mesh, MATERIAL_PRESETS["white"])], camera=cam,
                  global_ambient=(1, 1, 1))
    frame = glpipe.render(scene, backend=backend)
    covered = np.argwhere(frame.color[..., 3] > 0)
    assert covered.tolist() == [[22, 37]]


def test_off_centre_principal_point_both_backends_agree():
    """An asymmetric frustum: objects straight ahead land on the principal point."""
    cam = Camera.from_intrinsics(np.array([[K["fx"], 0, K["cx"]], [0, K["fy"], K["cy"]], [0, 0, 1]]),
                                 width=W, height=H, near=0.5, far=20.0,
                                 world_to_camera=CV @ transforms.look_at((0, 0.3, 4), (0, 0, 0), (0, 1, 0)))
    assert cam.intrinsics == (K["fx"], K["fy"], K["cx"], K["cy"])
    gl, ref = assert_agree(Scene(objects=two_objects(), lights=LIGHTS, camera=cam))
    # a sphere on the optical axis is drawn centred on (cx, cy)
    ahead = Camera.from_intrinsics(**K, width=W, height=H, near=0.5, far=20.0)
    sphere = Scene(objects=[Object(primitives.sphere(32, 16), translate=(0, 0, 5), cull="none")],
                   camera=ahead, global_ambient=(1, 1, 1))
    for frame in render_pair(sphere):
        rows, cols = np.nonzero(frame.color[..., 3])
        assert abs(cols.mean() - K["cx"]) < 0.05 and abs(rows.mean() - K["cy"]) < 0.05


def test_intrinsics_size_is_the_default_and_another_size_rescales_k(backend):
    """K is for W x H: the scene takes that size; at another size K is rescaled about the
    pixel edges (fx' = fx s, cx' = (cx + 0.5) s - 0.5), the same as that K given by hand."""
    w2c = CV @ transforms.look_at((0, 0.3, 4), (0, 0, 0), (0, 1, 0))
    cam = Camera.from_intrinsics(**K, width=W, height=H, near=0.5, far=20.0, world_to_camera=w2c)
    scene = Scene(objects=two_objects(), lights=LIGHTS, camera=cam)
    assert (scene.width, scene.height) == (W, H)
    s = 0.5
    halved = Camera.from_intrinsics(K["fx"] * s, K["fy"] * s, (K["cx"] + 0.5) * s - 0.5,
                                    (K["cy"] + 0.5) * s - 0.5, W // 2, H // 2, near=0.5, far=20.0,
                                    world_to_camera=w2c)
    np.testing.assert_array_equal(cam.projection_matrix(W // 2, H // 2).astype(np.float32),
                                  halved.projection_matrix(W // 2, H // 2).astype(np.float32))
    a = glpipe.render(scene, W // 2, H // 2, backend=backend)
    b = glpipe.render(dataclasses.replace(scene, camera=halved, width=None, height=None), backend=backend)
    assert (b.width, b.height) == (W // 2, H // 2)
    assert np.array_equal(a.color, b.color) and (a.color[..., 3] > 0).any()
    # a camera override brings its size along
    frame = glpipe.render(Scene(objects=two_objects()), camera=cam, backend=backend)
    assert (frame.width, frame.height) == (W, H)


def test_rescaled_k_projects_points_like_opencv():
    """At twice the size, a point K puts at (u, v) lands at ((u + 0.5) 2 - 0.5, ...)."""
    rng = np.random.default_rng(8)
    pts = np.column_stack([rng.uniform(-2, 2, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(2, 9, 100)])
    cam = Camera.from_intrinsics(**K, width=W, height=H, near=0.5, far=20.0)
    scene = Scene(objects=[Object(point_mesh(pts.astype(np.float32)))], camera=cam,
                  width=2 * W, height=2 * H)
    xy, (X, Y, Z) = snapped_window(scene)[0], snapped_window(scene)[1].T
    u = (K["fx"] * X / Z + K["cx"] + 0.5) * 2 - 0.5
    v = (K["fy"] * Y / Z + K["cy"] + 0.5) * 2 - 0.5
    assert np.abs(xy[:, 0] - 256 * u).max() <= 1
    assert np.abs(xy[:, 1] - 256 * (2 * H - 1 - v)).max() <= 1


def test_intrinsics_errors():
    with pytest.raises(SceneError, match="fx and fy must be > 0"):
        Camera.from_intrinsics(-1.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(SceneError, match="no skew"):
        Camera.from_intrinsics([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], width=10, height=10)
    with pytest.raises(SceneError, match=r"camera.intrinsics .* give 2 fx / width = 6.25e-32, beyond"):
        Camera.from_intrinsics(1e-30, 1.0, 0.0, 0.0, 32, 32)
    with pytest.raises(SceneError, match=r"camera.intrinsics .* give 2 \(cy \+ 0.5\) / height = 2e\+38"):
        Camera.from_intrinsics(1.0, 1.0, 0.0, 1e38, 1, 1)
    with pytest.raises(SceneError, match="projection must be perspective"):
        Camera(intrinsics=(1, 1, 0, 0), intrinsics_size=(10, 10), projection="orthographic")


# ------------------------------------------------------------------------ poses
EYE, TARGET, UP = (1.5, 1.0, 3.5), (0.1, -0.1, 0.0), (0.0, 1.0, 0.2)


def pose_cameras():
    view = transforms.look_at(EYE, TARGET, UP)
    c2w = np.linalg.inv(view)
    return {
        "c2w-opengl": Camera.from_pose(camera_to_world=c2w, axes="opengl"),
        "w2c-opengl": Camera.from_pose(world_to_camera=view, axes="opengl"),
        "c2w-opencv": Camera.from_pose(camera_to_world=c2w @ CV, axes="opencv"),
        "w2c-opencv": Camera.from_pose(world_to_camera=CV @ view, axes="opencv"),
    }


@pytest.mark.parametrize("name", ["c2w-opengl", "w2c-opengl", "c2w-opencv", "w2c-opencv"])
def test_pose_gives_the_look_at_image(name, backend):
    cam = pose_cameras()[name]
    look = Scene(objects=two_objects(), lights=LIGHTS, camera=Camera(EYE, TARGET, UP))
    posed = dataclasses.replace(look, camera=cam)
    np.testing.assert_allclose(cam.eye, EYE, atol=1e-12)
    np.testing.assert_allclose(np.subtract(cam.target, cam.eye),
                               transforms.look_at(EYE, TARGET, UP)[2, :3] * -1, atol=1e-12)
    # the pose's float32 view matrix is look_at's here, so the images are identical
    np.testing.assert_array_equal(cam.view_matrix().astype(np.float32),
                                  transforms.look_at(EYE, TARGET, UP).astype(np.float32))
    a = glpipe.render(look, W, H, backend=backend)
    b = glpipe.render(posed, W, H, backend=backend)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)


def test_pose_both_backends_agree():
    c2w = np.linalg.inv(transforms.look_at((0.5, 2.0, 3.0), (0, 0, 0), (0.3, 1, 0))) @ CV
    assert_agree(Scene(objects=two_objects(), lights=LIGHTS,
                       camera=Camera.from_pose(camera_to_world=c2w, axes="opencv", fov_y=50.0)), W, H)


def test_pose_errors_name_the_key():
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(SceneError, match=r"camera.camera_to_world must have a rotation"):
        Camera.from_pose(camera_to_world=bad)
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(SceneError, match=r"camera.world_to_camera must have a rotation.*determinant -1"):
        Camera.from_pose(world_to_camera=mirror)
    proj = np.eye(4)
    proj[3, 2] = -1
    with pytest.raises(SceneError, match=r"camera.camera_to_world must have the last row \[0, 0, 0, 1\]"):
        Camera.from_pose(camera_to_world=proj)
    # a rotation written with 4 decimals is 7.5e-5 off: the message gives the limit and the repair
    a = np.radians(37)
    rounded = np.eye(4)
    rounded[:3, :3] = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]).round(4)
    with pytest.raises(SceneError, match=r"7\.48e-05 from orthonormal \(max \|R\^T R - I\|, at most 1e-05 "
                                         r"allowed\) with determinant 1; it is close to a rotation: write "
                                         r"its entries with more digits .*numpy\.linalg\.svd"):
        Camera.from_pose(world_to_camera=rounded)
    with pytest.raises(SceneError, match="exactly one of camera_to_world or world_to_camera"):
        Camera.from_pose()
    with pytest.raises(SceneError, match=r"camera.axes must be one of opengl, opencv"):
        Camera.from_pose(np.eye(4), axes="vulkan")
    with pytest.raises(SceneError, match=r"camera.camera_to_world must be a 4x4 matrix"):
        Camera.from_pose(np.eye(3))
    far = np.eye(4)
    far[2, 3] = 2.0 ** 62
    with pytest.raises(SceneError, match=r"camera.world_to_camera places the camera at \[0.0, 0.0, -4.61e\+18\]"):
        Camera.from_pose(world_to_camera=far)


# ----------------------------------------------------------------- orthographic
def ortho_scene(**camera):
    return Scene(objects=two_objects(), lights=LIGHTS,
                 camera=Camera(eye=(0.4, 0.8, 4.0), projection="orthographic", ortho_height=3.0,
                               near=1.0, far=9.0, **camera))


def test_orthographic_both_backends_agree():
    assert_agree(ortho_scene(), W, H)


def test_clipped_by_an_asymmetric_frustum_and_an_orthographic_box_both_agree():
    """Objects cut by the near plane and the frustum's sides (the clipping path, and float
    culling in the clipped batches) under an off-centre K and an orthographic volume."""
    objects = (Object(primitives.sphere(24, 12), MATERIAL_PRESETS["red_plastic"], shading="phong",
                      scale=1.2),
               Object(primitives.plane(), MATERIAL_PRESETS["plastic"], translate=(0, -1, 0), scale=6))
    view = transforms.look_at((0.3, 0.4, 1.6), (0, 0, 0), (0, 1, 0))
    cam = Camera.from_intrinsics(**K, width=W, height=H, near=0.6, far=8.0, world_to_camera=CV @ view)
    assert_agree(Scene(objects=objects, lights=LIGHTS, camera=cam))
    ortho = Camera(eye=(0.3, 0.4, 1.6), projection="orthographic", ortho_height=1.5, near=1.0, far=3.0)
    assert_agree(Scene(objects=objects, lights=LIGHTS, camera=ortho), W, H)


def test_orthographic_and_perspective_of_one_scene_differ_and_both_agree():
    ortho = ortho_scene()
    persp = dataclasses.replace(ortho, camera=dataclasses.replace(ortho.camera, projection="perspective"))
    o, _ = assert_agree(ortho, W, H)
    p, _ = assert_agree(persp, W, H)
    assert (o.color != p.color).any()


def cube_face_width(projection, z, backend):
    """Pixel width of a cube's front face, seen face-on (flat white, no lighting)."""
    cam = Camera(eye=(0, 0, 4), projection=projection, ortho_height=4.0, near=0.5, far=20.0)
    scene = Scene(objects=[Object(primitives.cube(), MATERIAL_PRESETS["white"], translate=(0, 0, z))],
                  camera=cam, global_ambient=(1, 1, 1))
    frame = glpipe.render(scene, W, H, backend=backend)
    row = frame.color[H // 2, :, 3] > 0
    return int(row.sum()), frame


def test_orthographic_edges_are_parallel(backend):
    """Face-on, an orthographic cube's face is as wide at any depth (its edges are parallel);
    a perspective one shrinks with distance."""
    widths = [cube_face_width("orthographic", z, backend)[0] for z in (0.0, -3.0, -8.0)]
    assert widths[0] == widths[1] == widths[2] == 60    # 2 world units, 30 px each (120 px / 4)
    persp = [cube_face_width("perspective", z, backend)[0] for z in (0.0, -3.0)]
    assert persp[0] > persp[1]


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
def test_linear_depth_is_the_eye_distance(projection, backend):
    """Frame.linear_depth at the cube's front face (z_face + 1) is eye z - that, to a few
    steps of the 24-bit depth buffer (in distance: d(distance)/d(depth) times 2^-24) and
    the float32 result's rounding."""
    near, far = 0.5, 20.0
    for z in (0.0, -6.0):
        _, frame = cube_face_width(projection, z, backend)
        assert frame.projection == projection
        want = 4.0 - (z + 1.0)
        slope = far - near if projection == "orthographic" else want ** 2 * (far - near) / (far * near)
        got = frame.linear_depth()[H // 2, W // 2]
        assert abs(got - want) <= 4 * slope * 2.0 ** -24 + 2 * np.spacing(np.float32(want))


def test_linear_depth_inverts_each_projection():
    near, far = 0.5, 20.0
    z_eye = -np.linspace(near, far, 50)
    for ortho, proj in ((True, transforms.orthographic(2.0, 1.0, near, far)),
                        (False, transforms.perspective(45.0, 1.0, near, far))):
        clip = proj @ np.vstack([np.zeros((2, 50)), z_eye, np.ones(50)])
        depth = (clip[2] / clip[3] + 1) / 2
        np.testing.assert_allclose(transforms.linear_depth(depth, near, far, ortho), -z_eye, rtol=1e-9)


def test_orthographic_errors():
    with pytest.raises(SceneError, match="camera.projection must be one of perspective, orthographic"):
        Camera(projection="ortho")
    with pytest.raises(SceneError, match="camera.ortho_height must be > 0"):
        Camera(projection="orthographic", ortho_height=0)
    with pytest.raises(SceneError, match="camera.ortho_height must be within 2\\^-100 to 2\\^100"):
        Camera(projection="orthographic", ortho_height=5e-324)
    # (found by tests/test_fuzz.py: the projection divided by tan(fov_y/2) = 0)
    with pytest.raises(SceneError, match="camera.fov_y 5e-324 degrees is too narrow"):
        Camera(fov_y=5e-324)


# ------------------------------------------------------------------ model matrix
TRS = dict(translate=(0.3, -0.2, -0.4), rotate=(25.0, -40.0, 10.0), scale=(0.7, 1.2, 0.5))


def test_model_matrix_equals_translate_rotate_scale(backend):
    mesh = primitives.torus()
    cam = Camera(eye=(0, 1, 3.5))
    a = Scene(objects=[Object(mesh, MATERIAL_PRESETS["plastic"], shading="phong", **TRS)],
              lights=LIGHTS, camera=cam)
    m = transforms.model_matrix(TRS["translate"], TRS["rotate"], TRS["scale"])
    b = Scene(objects=[Object(mesh, MATERIAL_PRESETS["plastic"], shading="phong", model=m)],
              lights=LIGHTS, camera=cam)
    fa, fb = (glpipe.render(s, W, H, backend=backend) for s in (a, b))
    assert np.array_equal(fa.color, fb.color) and np.array_equal(fa.depth, fb.depth)
    assert (fa.color[..., 3] > 0).any()


def test_sheared_model_matrix_both_backends_agree():
    """A matrix translate/rotate/scale cannot make (a shear): its normals through
    transforms.normal_matrix on both backends."""
    m = np.array([[1.0, 0.6, 0.0, 0.2], [0.0, 1.0, 0.0, 0.0], [0.3, 0.0, 0.8, -0.3], [0, 0, 0, 1.0]])
    scene = Scene(objects=[Object(primitives.sphere(16, 10), MATERIAL_PRESETS["red_plastic"],
                                  shading="phong", model=m)], lights=LIGHTS, camera=Camera(eye=(0, 0.5, 3.5)))
    assert_agree(scene, W, H)


def test_model_matrix_errors_name_the_key():
    mesh = primitives.cube()
    with pytest.raises(SceneError, match=r"object.model 3x3 part, with singular values .* has magnitudes "
                                         r"from 0 to"):
        Object(mesh, model=np.diag([1.0, 1.0, 0.0, 1.0]))
    with pytest.raises(SceneError, match=r"object.model 3x3 part, .* stretches one axis"):
        Object(mesh, model=np.diag([1.0, 1.0, 1e-7, 1.0]))
    with pytest.raises(SceneError, match=r"object.model must have the last row"):
        Object(mesh, model=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])
    far = np.eye(4)
    far[0, 3] = 2.0 ** 62
    with pytest.raises(SceneError, match=r"object.model puts mesh 'cube'"):
        Object(mesh, model=far)
    with pytest.raises(SceneError, match=r"object.model\[1\]\[2\] must be finite"):
        Object(mesh, model=[[1, 0, 0, 0], [0, 1, float("nan"), 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    with pytest.raises(SceneError, match=r"object.model\[0\]\[0\] must be within"):
        Object(mesh, model=[[1e39, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    with pytest.raises(SceneError, match=r"object.model must not be given with translate"):
        Object(mesh, model=np.eye(4), translate=(1, 0, 0))


# ------------------------------------------------------------------------- TOML
def write(tmp_path, text):
    p = tmp_path / "cam.toml"
    p.write_text(text)
    return p


def test_toml_cameras_and_model(tmp_path):
    c2w = rigid(11)
    rows = ", ".join(str(r) for r in c2w.tolist())
    m = transforms.model_matrix(TRS["translate"], TRS["rotate"], TRS["scale"])
    mrows = ", ".join(str(r) for r in m.tolist())
    scene = load_scene(write(tmp_path, f"""
width = 160
height = 120
[camera]
intrinsics = [{K['fx']}, {K['fy']}, {K['cx']}, {K['cy']}]
camera_to_world = [{rows}]
near = 0.5
[[objects]]
mesh = "cube"
model = [{mrows}]
"""))
    want = Camera.from_intrinsics(**K, width=W, height=H, near=0.5, pose=c2w)
    # axes left out: opencv, the default with intrinsics
    assert scene.camera.axes is None and dataclasses.replace(scene.camera, axes="opencv") == want
    assert (scene.width, scene.height) == (W, H)
    np.testing.assert_array_equal(scene.camera.view_matrix(), want.view_matrix())
    np.testing.assert_array_equal(scene.objects[0].model_matrix(), m)
    ortho = load_scene(write(tmp_path, '[camera]\nprojection = "orthographic"\northo_height = 3\n'
                                       'world_to_camera = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 5], '
                                       '[0, 0, 0, 1]]\naxes = "opencv"\n'))
    assert ortho.camera.projection == "orthographic" and ortho.camera.ortho_height == 3.0
    np.testing.assert_allclose(ortho.camera.eye, (0, 0, 5))


@pytest.mark.parametrize("text, message", [
    ('[camera]\nintrinsics = [100, 100, 50, 50]\n',
     r"cam.toml: camera.intrinsics: give the image's width and height at the top level"),
    ('width = 100\nheight = 100\n[camera]\nintrinsics = [100, 100, 50]\n',
     r"cam.toml: camera.intrinsics: must be \[fx, fy, cx, cy\] or a 3x3 K"),
    ('width = 100\nheight = 100\n[camera]\nintrinsics = [100, 100, 50, 50]\nfov_y = 30\n',
     r"cam.toml: camera.fov_y: not with camera.intrinsics"),
    ('[camera]\ncamera_to_world = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n',
     r"cam.toml: camera.camera_to_world: must have a rotation as its upper 3x3"),
    ('[camera]\neye = [0, 0, 3]\nworld_to_camera = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n',
     r"cam.toml: camera.eye: not with camera.world_to_camera"),
    ('[camera]\nworld_to_camera = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n',
     r"cam.toml: camera.world_to_camera: must be a 4x4 matrix"),
    ('[camera]\nprojection = "ortographic"\n', r"cam.toml: camera.projection: must be one of .*did you mean"),
    ('[[objects]]\nmesh = "cube"\nmodel = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]\n',
     r"cam.toml: objects\[0\].model: 3x3 part, with singular values"),
    ('[[objects]]\nmesh = "cube"\nscale = 2\nmodel = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n',
     r"cam.toml: objects\[0\].scale: not with model"),
    ('[[objects]]\nmesh = "cube"\nmodel = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]\n',
     r"cam.toml: objects\[0\].model: must have the last row"),
])
def test_toml_errors_name_the_key(tmp_path, text, message):
    with pytest.raises(SceneError, match=message):
        load_scene(write(tmp_path, text))


# ------------------------------------------- depth conventions (issue 22.9)
def _wall_scene(**camera):
    """A wall filling the view at OpenCV Z = 5 (world z = -5), seen by an intrinsics camera
    with an off-centre principal point."""
    wall = Mesh.from_arrays([[-20, -20, -5], [20, -20, -5], [20, 20, -5], [-20, 20, -5]],
                            [[0, 1, 2, 3]])
    cam = Camera.from_intrinsics(40.0, 44.0, 20.0, 13.0, 48, 32, near=0.5, far=50.0,
                                 pose=np.diag([1.0, -1.0, -1.0, 1.0]), **camera)   # looking down world -z
    return Scene(objects=(Object(wall), Object(Mesh.from_arrays([[0, 0, -60], [1, 0, -60], [0, 1, -60]],
                                                                 [[0, 1, 2]]))),
                 lights=(Light(direction=(0, 0, -1)),), camera=cam)


def test_linear_depth_is_planar_and_range_depth_euclidean(backend):
    """``linear_depth()`` is planar Z (along the optical axis), not the eye-space distance the
    README once called it; ``range_depth(camera)`` is the Euclidean distance along each pixel's
    ray, here checked against OpenCV's pinhole (u - cx)/fx, (v - cy)/fy."""
    scene = _wall_scene()
    frame = glpipe.render(scene, backend=backend)
    z = frame.linear_depth()
    assert z.dtype == np.float32 and z.shape == (32, 48)
    np.testing.assert_allclose(z, 5.0, rtol=2e-6)
    v, u = np.mgrid[0:32, 0:48]
    want = 5.0 * np.sqrt(1 + ((u - 20.0) / 40.0) ** 2 + ((v - 13.0) / 44.0) ** 2)
    r = frame.range_depth(scene.camera)
    assert r.dtype == np.float32
    np.testing.assert_allclose(r, want, rtol=4e-6)
    assert r[13, 20] == pytest.approx(5.0, rel=2e-6) and r[0, 0] > 5.5
    # at another size the same view (K rescaled), and its rays
    half = glpipe.render(scene, 24, 16, backend=backend)
    v2, u2 = np.mgrid[0:16, 0:24]
    want2 = 5.0 * np.sqrt(1 + (((u2 + 0.5) * 2 - 0.5 - 20.0) / 40.0) ** 2
                          + (((v2 + 0.5) * 2 - 0.5 - 13.0) / 44.0) ** 2)
    np.testing.assert_allclose(half.range_depth(scene.camera), want2, rtol=4e-6)


def test_depth_empty_value_far_or_zero(backend):
    """Empty pixels are ``far`` by default, or any number asked for (0, as OpenCV and pyrender
    pipelines use), for linear_depth and range_depth alike."""
    wall = Mesh.from_arrays([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2, 3]])
    scene = Scene(objects=(Object(wall),), lights=(Light(direction=(0, 0, -1)),),
                  camera=Camera(eye=(0, 0, 4), far=30.0), width=40, height=40)
    frame = glpipe.render(scene, backend=backend)
    empty = ~frame.mask
    assert empty.any() and (~empty).any()
    for name, depth in (("linear", frame.linear_depth),
                        ("range", lambda **kw: frame.range_depth(scene.camera, **kw))):
        far = depth()
        if name == "linear":
            np.testing.assert_allclose(far[empty], 30.0, rtol=1e-6)
        else:                           # the far plane along the slanted rays: beyond 30
            assert (far[empty] >= np.float32(30.0) * (1 - 1e-6)).all() and far[0, 0] > 30.5
        zero = depth(empty=0)
        assert (zero[empty] == 0).all() and np.array_equal(zero[~empty], far[~empty])
        assert np.isnan(depth(empty=float("nan"))[empty]).all()
    with pytest.raises(glpipe.UsageError, match='empty must be "far" or a number'):
        frame.linear_depth(empty="zero")
    with pytest.raises(glpipe.UsageError, match="needs the scene's Camera"):
        frame.range_depth(scene)


def test_frame_saves_linear_depth_as_npy(tmp_path):
    """``frame.save("x.npy", "linear_depth")`` said "unknown image 'linear_depth'"."""
    scene = _wall_scene()
    frame = glpipe.render(scene, backend="reference")
    frame.save(tmp_path / "z.npy", "linear_depth")
    np.testing.assert_array_equal(np.load(tmp_path / "z.npy"), frame.linear_depth())
    with pytest.raises(glpipe.UsageError, match=r"z.png: linear_depth is written as .npy"):
        frame.save(tmp_path / "z.png", "linear_depth")


def test_cli_writes_linear_depth_and_says_depth_is_window_depth(tmp_path, capsys):
    """``render --passes linear_depth`` writes the metric (planar) depth as out.linear_depth.npy;
    ``--help`` says the depth files are window depth."""
    from glpipe.tools.cli import main
    toml = tmp_path / "s.toml"
    toml.write_text("width = 48\nheight = 32\n[camera]\neye = [0.0, 0.0, 3.0]\n"
                    "[[lights]]\ndirection = [0.0, 0.0, -1.0]\n[[objects]]\nmesh = \"sphere\"\n")
    out = tmp_path / "out.png"
    assert main(["render", str(toml), "-o", str(out), "--backend", "reference",
                 "--passes", "depth,linear_depth"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["out.depth.npy", "out.depth.png", "out.linear_depth.npy", "out.png", "s.toml"]
    frame = glpipe.render(load_scene(toml), backend="reference")
    z = np.load(tmp_path / "out.linear_depth.npy")
    assert z.dtype == np.float32 and np.array_equal(z, frame.linear_depth())
    assert 1.9 < z[16, 24] < 2.1 and z[0, 0] == np.float32(frame.far)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "window depth" in text and "linear_depth writes out.linear_depth.npy" in text


def test_normal_pass_axes_are_named_and_opencv_on_request(backend):
    """The normal pass is in OpenGL eye axes even with an OpenCV camera (the field says so);
    ``normal_in("opencv")`` gives it in the camera's OpenCV axes: a wall facing the camera has
    normal (0, 0, 1) in OpenGL eye axes and (0, 0, -1) in OpenCV's (z forward, into the scene)."""
    scene = _wall_scene()
    assert scene.camera.intrinsics is not None
    frame = glpipe.render(scene, backend=backend, passes=("normal",))
    np.testing.assert_allclose(frame.normal[16, 24], [0, 0, 1], atol=1e-6)
    assert frame.normal_in("opengl") is frame.normal
    cv = frame.normal_in("opencv")
    assert cv.dtype == np.float32
    np.testing.assert_allclose(cv[16, 24], [0, 0, -1], atol=1e-6)
    np.testing.assert_array_equal(cv[..., 0], frame.normal[..., 0])
    with pytest.raises(glpipe.UsageError, match='axes must be "opengl" or "opencv"'):
        frame.normal_in("OpenCV")
    with pytest.raises(glpipe.UsageError, match="no normal pass"):
        glpipe.render(scene, backend=backend).normal_in("opencv")
