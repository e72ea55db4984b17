"""Scene files that read meshes from OBJ files."""
from __future__ import annotations

import pytest

import glpipe
from conftest import ROOT, render_pair
from glpipe.testing.comparison import policy_for


def test_vase_example_uses_the_mtl(gl_context):
    scene = glpipe.load_scene(ROOT / "examples" / "vase_obj.toml")
    vase = [o for o in scene.objects if o.mesh.source and o.mesh.source.endswith("vase.obj")]
    assert len(vase) == 2                                   # glaze and rim
    by_spec = sorted(vase, key=lambda o: o.material.shininess)
    glaze, rim = by_spec
    assert glaze.material.diffuse == (0.9, 0.9, 0.9) and [t.use for t in glaze.textures] == ["diffuse"]
    assert rim.material.diffuse == (0.1, 0.2, 0.5) and not rim.textures
    gl, ref = render_pair(scene, 96, 96)
    assert glpipe.compare(gl, ref, **policy_for(scene))


def test_obj_errors_name_the_scene_key_and_the_obj_line(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "bad.obj"\n')
    with pytest.raises(glpipe.SceneError) as e:
        glpipe.load_scene(tmp_path / "s.toml")
    msg = str(e.value)
    assert "s.toml: objects[0].mesh:" in msg and "bad.obj:4" in msg
    (tmp_path / "t.toml").write_text('[[objects]]\nmesh = "nope.obj"\n')
    with pytest.raises(glpipe.SceneError, match="no such file"):
        glpipe.load_scene(tmp_path / "t.toml")
    (tmp_path / "u.toml").write_text('[[objects]]\nmesh = "bad.obj"\nmesh_params = { smoth = true }\n')
    with pytest.raises(glpipe.SceneError, match="did you mean 'smooth'"):
        glpipe.load_scene(tmp_path / "u.toml")


def test_obj_mesh_params(tmp_path):
    (tmp_path / "q.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "q.obj"\nmesh_params = { smooth = true, closed = false }\n')
    scene = glpipe.load_scene(tmp_path / "s.toml")
    assert scene.objects[0].mesh.n_faces == 2 and scene.objects[0].cull == "none"
