"""Numerical edge cases: both renderers agree, or both refuse with a glpipe error."""
from __future__ import annotations

import numpy as np
import pytest

import glpipe
from conftest import render_pair
from glpipe import MATERIAL_PRESETS, Camera, Light, Mesh, Object, Scene
from glpipe.scene import primitives


def agree(scene, w=64, h=48):
    gl, ref = render_pair(scene, w, h)
    result = glpipe.compare(gl, ref)
    assert result, result.summary()
    return gl, ref


def test_non_finite_vertex_is_refused_naming_it():
    m = primitives.cube()
    pos = m.positions.copy()
    pos[5, 1] = np.nan
    with pytest.raises(glpipe.MeshError, match=r"positions\[5\]"):
        Mesh(pos, m.normals, m.face_positions, m.face_normals)


def test_camera_on_top_of_a_vertex(gl_context):
    m = primitives.sphere(12, 6)
    eye = tuple(float(v) for v in m.positions[20])
    scene = Scene(objects=[Object(m, MATERIAL_PRESETS["plastic"], cull="none", two_sided=True, shading=s)
                           for s in ("gouraud",)],
                  lights=[Light(position=(0.2, 0.3, 0.1))], camera=Camera(eye=eye, target=(0, 0, 0), near=0.05))
    agree(scene)


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_light_at_a_surface_point(shading, gl_context):
    m = primitives.plane(2)
    scene = Scene(objects=[Object(m, MATERIAL_PRESETS["shiny"], shading=shading)],
                  lights=[Light(position=(0.0, 0.0, 0.0), attenuation=(1, 0, 0))],   # on a vertex
                  camera=Camera(eye=(0, 2, 2)))
    agree(scene)


@pytest.mark.parametrize("scale", [1e-5, 1e5])
def test_tiny_and_huge_coordinates(scale, gl_context):
    scene = Scene(objects=[Object(primitives.torus(16, 8), MATERIAL_PRESETS["plastic"], scale=scale)],
                  lights=[Light(direction=(-1, -1, -1))],
                  camera=Camera(eye=(0, 1.5 * scale, 3 * scale), near=0.1 * scale, far=100 * scale))
    gl, _ = agree(scene)
    assert (gl.color[..., 3] > 0).sum() > 100


def test_degenerate_and_zero_area_faces(gl_context):
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 0], [0.5, 0.5, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 0, 0], [0, 1, 3], [0, 4, 5]])      # collinear, a point, real, repeated
    m = Mesh(pos, [[0, 0, 1]], faces, np.zeros_like(faces), closed=False)
    scene = Scene(objects=[Object(m, MATERIAL_PRESETS["plastic"])], lights=[Light(direction=(0, 0, -1))],
                  camera=Camera(eye=(0.3, 0.3, 3), target=(0.3, 0.3, 0)))
    agree(scene)
