"""Agreement figures for the cameras (issue 15): GL against the reference, and K's
projection against OpenCV's projectPoints formula through the reference's snapped positions.

    PYTHONPATH=. .venv/bin/python benchmarks/cameras.py

Prints, per scene: size, exact-match fraction, max colour difference, pixels over 1/255,
coverage mismatch, max depth difference (units of 2^-24); then the projectPoints error.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import glpipe  # noqa: E402
from glpipe import Camera, Light, MATERIAL_PRESETS, Object, Scene  # noqa: E402
from glpipe.scene import primitives, transforms  # noqa: E402
from glpipe.testing.comparison import policy_for  # noqa: E402

CV = np.diag([1.0, -1.0, -1.0, 1.0])
LIGHTS = (Light(position=(3, 4, 5), ambient=(0.1, 0.1, 0.1)),
          Light(direction=(-1, -0.5, -1), diffuse=(0.2, 0.3, 0.6), specular=(0.2, 0.3, 0.6)))


def objects():
    return (Object(primitives.sphere(32, 16), MATERIAL_PRESETS["red_plastic"], shading="phong",
                   translate=(-0.6, 0.1, 0.0), scale=0.5),
            Object(primitives.cube(), MATERIAL_PRESETS["plastic"], translate=(0.7, -0.2, -0.5),
                   rotate=(20, 35, 0), scale=0.6),
            Object(primitives.torus(), MATERIAL_PRESETS["plastic"], shading="gouraud",
                   model=[[0.5, 0.3, 0.0, 0.0], [0.0, 0.5, 0.0, -0.6], [0.0, 0.2, 0.5, 0.6], [0, 0, 0, 1]]))


def scenes():
    view = transforms.look_at((0.4, 1.2, 3.2), (0, 0, 0), (0, 1, 0))
    yield "intrinsics 640x480, K off centre", Scene(objects=objects(), lights=LIGHTS, camera=(
        Camera.from_intrinsics(560.0, 540.0, 250.3, 190.8, 640, 480, 0.5, 20.0, world_to_camera=CV @ view)))
    yield "pose camera_to_world (opencv) 512x512", Scene(objects=objects(), lights=LIGHTS, camera=(
        Camera.from_pose(camera_to_world=np.linalg.inv(view) @ CV, axes="opencv")), width=512, height=512)
    yield "orthographic 512x384", Scene(objects=objects(), lights=LIGHTS, camera=Camera(
        eye=(0.4, 1.2, 3.2), projection="orthographic", ortho_height=3.0, near=1.0, far=9.0),
        width=512, height=384)
    for path in ("examples/opencv_camera.toml", "examples/barn_orthographic.toml"):
        yield path, glpipe.load_scene(ROOT / path)


def main():
    for name, scene in scenes():
        gl = glpipe.render(scene, backend="gl")
        ref = glpipe.render(scene, backend="reference")
        r = glpipe.compare(gl, ref, **policy_for(scene))
        diff = np.abs(gl.color.astype(int) - ref.color.astype(int))
        ddepth = np.abs(gl.depth.astype(np.float64) - ref.depth) * 2 ** 24
        print(f"{name}: {gl.width}x{gl.height}, {'AGREE' if r else 'DIFFER'}, exact "
              f"{100 * (diff.max(axis=2) == 0).mean():.3f}%, max colour {diff.max()}/255, "
              f"{int((diff.max(axis=2) > 1).sum())} px over 1/255, coverage mismatch "
              f"{r.coverage_mismatch}, max depth {ddepth.max():.1f} units of 2^-24")
    # projectPoints: 10,000 points through a posed, off-centre K
    from test_cameras import point_mesh, rigid, snapped_window
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-3, 3, 10000), rng.uniform(-2, 2, 10000), rng.uniform(1, 30, 10000)])
    c2w = rigid(9)
    fx, fy, cx, cy, W, H = 560.0, 540.0, 250.3, 190.8, 640, 480
    world = (c2w[:3, :3] @ pts.T).T + c2w[:3, 3]
    scene = Scene(objects=[Object(point_mesh(world.astype(np.float32)))],
                  camera=Camera.from_intrinsics(fx, fy, cx, cy, W, H, 0.5, 50.0, pose=c2w))
    xy, pos = snapped_window(scene)
    X, Y, Z = c2w[:3, :3].T @ (pos - c2w[:3, 3]).T
    u, v = fx * X / Z + cx, fy * Y / Z + cy
    ex, ey = np.abs(xy[:, 0] - 256 * u), np.abs(xy[:, 1] - 256 * (H - 1 - v))
    print(f"projectPoints vs the reference's snapped positions, {len(xy)} vertices: max error "
          f"{max(ex.max(), ey.max()):.3f}/256 px (x {ex.max():.3f}, y {ey.max():.3f}); "
          f"{100 * ((ex <= 0.5) & (ey <= 0.5)).mean():.2f}% within the snap's own rounding (0.5/256)")


if __name__ == "__main__":
    main()
