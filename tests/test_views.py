"""glpipe.render_views: many cameras over one scene, on both backends."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

import glpipe
from glpipe import Camera, Light, Material, Object, Scene, primitives


def _scene(red=0.8):
    # a point light, a spot and a directional light: every eye-space light uniform changes
    # with the camera; two objects with different materials share one program
    sphere = primitives.sphere(24, 12)
    return Scene(objects=(Object(sphere, Material(diffuse=(red, 0.1, 0.1)), shading="gouraud"),
                          Object(primitives.cube(), Material(diffuse=(0.1, 0.7, 0.2), specular=(0.5, 0.5, 0.5),
                                                             shininess=20.0),
                                 shading="phong", translate=(1.6, 0.0, -0.5), scale=0.6)),
                 lights=(Light(position=(3.0, 4.0, 5.0)),
                         Light(position=(-2.0, 3.0, 2.0), spot_direction=(0.5, -0.8, -0.5), spot_cutoff=40.0,
                               diffuse=(0.4, 0.4, 0.6)),
                         Light(direction=(-1.0, -0.5, -1.0), diffuse=(0.2, 0.2, 0.2))),
                 width=40, height=30)


def _orbit(n):
    return [Camera(eye=(5 * math.cos(2 * math.pi * i / n), 1.5 * math.sin(3.0 * i / n),
                        5 * math.sin(2 * math.pi * i / n)),
                   target=(0.3, 0.0, 0.0), fov_y=35.0 + 20.0 * (i % 3), near=0.5, far=20.0)
            for i in range(n)]


def test_render_views_with_100_cameras_is_identical_to_100_separate_renders(backend):
    scene, cameras = _scene(), _orbit(100)
    views = glpipe.render_views(scene, cameras, backend=backend)
    assert len(views) == 100
    # separately, in the reverse order: no view may depend on the one drawn before it
    for i in reversed(range(100)):
        one = glpipe.render(scene, backend=backend, camera=cameras[i])
        assert np.array_equal(views[i].color, one.color), f"view {i}: colour differs"
        assert np.array_equal(views[i].depth, one.depth), f"view {i}: depth differs"
        assert views[i].backend == one.backend
    assert len({v.color.tobytes() for v in views}) > 90     # the cameras do see different images


def test_render_views_gl_agrees_with_the_reference(gl_context):
    scene, cameras = _scene(), _orbit(6)
    gl = glpipe.render_views(scene, cameras, 64, 48)
    ref = glpipe.render_views(scene, cameras, 64, 48, backend="reference")
    for i, (a, b) in enumerate(zip(gl, ref)):
        result = glpipe.compare(a, b)
        assert result, f"view {i}: {result}"


def test_a_camera_change_writes_only_the_view_dependent_uniforms(gl_context, monkeypatch):
    from glpipe.gl import renderer
    written = []
    real = renderer._write_uniform
    monkeypatch.setattr(renderer, "_write_uniform", lambda u, name, value: (written.append(name),
                                                                               real(u, name, value)))
    scene = _scene(red=0.77)      # a material no earlier test drew: its first upload is written
    a, b = _orbit(2)
    glpipe.render_views(scene, [a])
    assert "u_mat_diffuse" in written     # the first upload
    written.clear()
    glpipe.render_views(scene, [b])
    view_dependent = {"u_modelview", "u_normal_matrix", "u_projection", "u_light_position",
                      "u_light_spot_direction"}
    assert "u_modelview" in written and set(written) <= view_dependent, sorted(set(written))
    written.clear()
    glpipe.render_views(scene, [b])        # the same camera again: nothing to write
    assert written == []


def test_render_views_from_several_threads_gives_the_serial_images(gl_context):
    scene, cameras = _scene(), _orbit(12)
    serial = [f.color for f in glpipe.render_views(scene, cameras)]
    out: dict = {}

    def work(k):
        mine = cameras[k::3]
        out[k] = [f.color for f in glpipe.render_views(scene, mine)]
    threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(3):
        for got, want in zip(out[k], serial[k::3]):
            assert np.array_equal(got, want)


def test_render_views_refuses_what_is_not_a_camera_in_one_line():
    scene = _scene()
    with pytest.raises(glpipe.SceneError, match=r"cameras\[1\] must be a glpipe.Camera, got tuple"):
        glpipe.render_views(scene, [Camera(), (0, 0, 4)], backend="reference")
    with pytest.raises(glpipe.BackendError, match="device=0 selects an EGL device"):
        glpipe.render_views(scene, [Camera()], backend="reference", device=0)
    assert glpipe.render_views(scene, [], backend="reference") == []
