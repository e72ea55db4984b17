"""Scene files (glpipe.formats.scenefile): loading, schema and error messages. Pure Python, no GL."""
from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe import MATERIAL_PRESETS, SceneError  # noqa: E402
from glpipe.formats.scenefile import REQUIRED, SCHEMA, Kind, load_scene  # noqa: E402

EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))

ISSUE_EXAMPLE = """\
background = [0.0, 0.0, 0.0]
global_ambient = [0.0, 0.0, 0.0]

[camera]
eye = [0.0, 1.0, 4.0]
target = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
fov_y = 45.0
near = 0.1
far = 100.0

[[lights]]
position = [3.0, 4.0, 5.0]        # or: direction = [-1.0, -1.0, -1.0], the way the light travels
ambient = [0.1, 0.1, 0.1]
diffuse = [1.0, 1.0, 1.0]
specular = [1.0, 1.0, 1.0]

[materials.red_plastic]
ambient = [0.8, 0.2, 0.1]
diffuse = [0.8, 0.2, 0.1]
specular = [0.5, 0.5, 0.5]
shininess = 32.0

[[objects]]
mesh = "sphere"
material = "red_plastic"
shading = "gouraud"
translate = [0.0, 0.0, 0.0]
rotate = [0.0, 30.0, 0.0]
scale = 1.0
"""


def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def edit(old, new, text=ISSUE_EXAMPLE):
    assert old in text, old
    return text.replace(old, new, 1)


def error_of(tmp_path, text, name="scene.toml") -> str:
    p = write(tmp_path, text, name)
    with pytest.raises(SceneError) as info:
        load_scene(p)
    return str(info.value)


# ------------------------------------------------------------------ good scenes
def test_issue_example_loads(tmp_path):
    scene = load_scene(write(tmp_path, ISSUE_EXAMPLE))
    assert scene.name == "scene"
    assert scene.width == scene.height == 512
    assert scene.background == (0.0, 0.0, 0.0)
    cam = scene.camera
    assert cam.eye == (0.0, 1.0, 4.0) and cam.near == 0.1 and cam.far == 100.0
    (light,) = scene.lights
    assert light.position == (3.0, 4.0, 5.0) and not light.is_directional
    assert light.ambient == (0.1, 0.1, 0.1)
    (obj,) = scene.objects
    assert obj.mesh.name == "sphere"
    assert obj.material.diffuse == (0.8, 0.2, 0.1)
    assert obj.material.specular == (0.5, 0.5, 0.5)
    assert obj.material.shininess == 32.0
    assert obj.shading == "gouraud"
    assert obj.rotate == (0.0, 30.0, 0.0)
    assert obj.scale == (1.0, 1.0, 1.0)
    assert obj.cull == "back"


def test_load_scene_via_package_and_pathlike(tmp_path):
    p = write(tmp_path, ISSUE_EXAMPLE, "my_scene.toml")
    assert glpipe.load_scene(str(p)).name == "my_scene"
    assert glpipe.load_scene(p).name == "my_scene"


def test_minimal_scene_uses_defaults(tmp_path):
    scene = load_scene(write(tmp_path, 'description = "nothing"\n'))
    assert scene.objects == () and scene.lights == ()
    assert scene.camera == glpipe.Camera()
    assert scene.description == "nothing"
    assert (scene.width, scene.height) == (512, 512)


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_loads(path):
    scene = load_scene(path)
    assert scene.name == path.stem
    assert 256 <= scene.width <= 1024 and 256 <= scene.height <= 1024   # gallery-sized
    assert scene.objects and scene.lights
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first.startswith("# Shows: ")
    assert scene.description == first[len("# Shows: "):]


def test_all_examples_present():
    names = {p.stem for p in EXAMPLES}
    assert {"sphere_30_45_25", "red_in_green", "yellow_highlight", "plastic_vs_shiny",
            "interpenetrating", "shading_models", "barn", "torus_spot"} <= names


# Scenes that cross the view volume on purpose (they show clipping or a receding floor).
CLIPPING_EXAMPLES = {"interpolation", "checker_floor", "barn_textured", "vase_obj", "checker_floor_bilinear",
                     "checker_floor_trilinear", "terrain_bilinear", "terrain_trilinear",
                     "glass_over_checker", "leaves_cutout", "additive_glow"}


def test_examples_inside_frustum_and_camera_outside_objects():
    import numpy as np
    for path in EXAMPLES:
        if path.stem in CLIPPING_EXAMPLES:
            continue
        s = load_scene(path)
        vp = s.camera.projection_matrix(s.width, s.height) @ s.camera.view_matrix()
        for i, o in enumerate(s.objects):
            m = o.model_matrix()
            p = np.c_[o.mesh.positions, np.ones(len(o.mesh.positions))]
            clip = (vp @ m @ p.T).T
            w = clip[:, 3]
            assert (w > s.camera.near).all(), (path.name, i)
            assert (np.abs(clip[:, :3]) <= w[:, None]).all(), (path.name, i)
            eye = np.linalg.inv(m) @ np.r_[s.camera.eye, 1.0]
            lo, hi = o.mesh.positions.min(0), o.mesh.positions.max(0)
            assert not ((eye[:3] >= lo) & (eye[:3] <= hi)).all(), (path.name, i)


def test_examples_match_the_lecture():
    s = load_scene(ROOT / "examples" / "sphere_30_45_25.toml")
    m = s.objects[0].material
    assert m.ambient == m.diffuse == (0.3, 0.45, 0.25) and m.specular == (0.0, 0.0, 0.0)
    assert s.objects[0].shading == "gouraud"
    s = load_scene(ROOT / "examples" / "red_in_green.toml")
    assert s.objects[0].material.diffuse == s.objects[0].material.ambient == (0.8, 0.2, 0.1)
    assert s.lights[0].diffuse == s.lights[0].specular == (0.15, 0.7, 0.15)
    s = load_scene(ROOT / "examples" / "yellow_highlight.toml")
    assert s.lights[0].specular == (1.0, 1.0, 0.2)
    assert len(set(s.objects[0].material.specular)) == 1          # neutral
    s = load_scene(ROOT / "examples" / "plastic_vs_shiny.toml")
    left, right = sorted(s.objects, key=lambda o: o.translate[0])
    assert left.material.specular[0] == 0.5 and right.material.specular[0] == 0.9
    assert left.material.diffuse == right.material.diffuse
    s = load_scene(ROOT / "examples" / "shading_models.toml")
    assert [o.shading for o in sorted(s.objects, key=lambda o: o.translate[0])] == \
        ["flat", "gouraud", "phong"]
    s = load_scene(ROOT / "examples" / "barn.toml")
    assert s.objects[0].mesh.name == "barn"
    assert sorted(li.is_directional for li in s.lights) == [False, True]
    s = load_scene(ROOT / "examples" / "torus_spot.toml")
    spot = next(li for li in s.lights if li.spot_cutoff != 180.0)
    assert (spot.spot_cutoff, spot.spot_exponent, spot.attenuation) == (25.0, 8.0, (1.0, 0.05, 0.01))


def test_inline_material_table(tmp_path):
    text = edit('material = "red_plastic"',
                'material = { diffuse = [0.1, 0.2, 0.3], specular = [0.4, 0.4, 0.4], shininess = 7 }')
    m = load_scene(write(tmp_path, text)).objects[0].material
    assert m.diffuse == (0.1, 0.2, 0.3)
    assert m.specular == (0.4, 0.4, 0.4)
    assert m.shininess == 7.0
    assert m.ambient == glpipe.Material().ambient          # unspecified keys: model defaults


def test_preset_override(tmp_path):
    text = ISSUE_EXAMPLE + '\n[materials.blue_shiny]\npreset = "shiny"\ndiffuse = [0.1, 0.2, 0.9]\n'
    text = edit('material = "red_plastic"', 'material = "blue_shiny"', text)
    m = load_scene(write(tmp_path, text)).objects[0].material
    shiny = MATERIAL_PRESETS["shiny"]
    assert m.diffuse == (0.1, 0.2, 0.9)
    assert m.specular == shiny.specular and m.shininess == shiny.shininess
    assert m.ambient == shiny.ambient


def test_inline_preset_override(tmp_path):
    text = edit('material = "red_plastic"', 'material = { preset = "plastic", shininess = 5.0 }')
    m = load_scene(write(tmp_path, text)).objects[0].material
    assert m.shininess == 5.0 and m.specular == MATERIAL_PRESETS["plastic"].specular


def test_material_name_falls_back_to_presets(tmp_path):
    text = edit('material = "red_plastic"', 'material = "matte"')
    assert load_scene(write(tmp_path, text)).objects[0].material == MATERIAL_PRESETS["matte"]


def test_file_material_shadows_preset(tmp_path):
    # [materials.red_plastic] in the file differs from the preset of the same name.
    text = edit("shininess = 32.0", "shininess = 3.0")
    assert load_scene(write(tmp_path, text)).objects[0].material.shininess == 3.0


def test_scale_as_vector(tmp_path):
    text = edit("scale = 1.0", "scale = [1.0, 2.0, 0.5]")
    obj = load_scene(write(tmp_path, text)).objects[0]
    assert obj.scale == (1.0, 2.0, 0.5)
    assert obj.model_matrix()[1, 1] == pytest.approx(2.0)


def test_integer_numbers_accepted(tmp_path):
    text = edit("scale = 1.0", "scale = 2").replace("fov_y = 45.0", "fov_y = 50")
    s = load_scene(write(tmp_path, text))
    assert s.objects[0].scale == (2.0, 2.0, 2.0) and s.camera.fov_y == 50.0


def test_mesh_params_and_pipeline_options(tmp_path):
    text = edit('shading = "gouraud"',
                'shading = "phong"\ncull = "none"\ntwo_sided = true\ndepth_func = "lequal"\n'
                'interpolation = "linear"\nmesh_params = { slices = 8, stacks = 4 }')
    obj = load_scene(write(tmp_path, text)).objects[0]
    assert obj.mesh.n_faces == 2 * 8 * (4 - 1)
    assert (obj.shading, obj.cull, obj.two_sided, obj.depth_func, obj.interpolation) == \
        ("phong", "none", True, "lequal", "linear")


def test_mesh_params_table_syntax(tmp_path):
    text = ISSUE_EXAMPLE + "\n[objects.mesh_params]\nslices = 6\nstacks = 3\n"
    assert load_scene(write(tmp_path, text)).objects[0].mesh.n_faces == 2 * 6 * 2


def test_directional_and_spot_light(tmp_path):
    text = edit("position = [3.0, 4.0, 5.0]", "direction = [-1.0, -1.0, -1.0]")
    text += ("\n[[lights]]\nposition = [0.0, 5.0, 0.0]\nspot_direction = [0.0, -1.0, 0.0]\n"
             "spot_cutoff = 30.0\nspot_exponent = 4.0\nattenuation = [1.0, 0.1, 0.0]\n")
    d, spot = load_scene(write(tmp_path, text)).lights
    assert d.is_directional and d.direction == (-1.0, -1.0, -1.0)
    assert spot.spot_cutoff == 30.0 and spot.attenuation == (1.0, 0.1, 0.0)


def test_size_and_description(tmp_path):
    text = 'width = 320\nheight = 200\ndescription = "a test"\n' + ISSUE_EXAMPLE
    s = load_scene(write(tmp_path, text))
    assert (s.width, s.height, s.description) == (320, 200, "a test")


def test_default_material_when_omitted(tmp_path):
    text = edit('material = "red_plastic"\n', "")
    assert load_scene(write(tmp_path, text)).objects[0].material == glpipe.Material()


# ------------------------------------------------------------------- bad values
BAD = [
    # id, old, new, key path, offending value in the message
    ("nan", "fov_y = 45.0", "fov_y = nan", "camera.fov_y", "nan"),
    ("inf", "far = 100.0", "far = inf", "camera.far", "inf"),
    ("neg-inf-vec", "eye = [0.0, 1.0, 4.0]", "eye = [0.0, -inf, 4.0]", "camera.eye[1]", "-inf"),
    ("nan-material", "shininess = 32.0", "shininess = nan", "materials.red_plastic.shininess", "nan"),
    ("near-zero", "near = 0.1", "near = 0.0", "camera.near", "0.0"),
    ("near-negative", "near = 0.1", "near = -1.0", "camera.near", "-1.0"),
    ("far-le-near", "far = 100.0", "far = 0.05", "camera.far", "0.05"),
    ("far-eq-near", "far = 100.0", "far = 0.1", "camera.far", "0.1"),
    ("negative-shininess", "shininess = 32.0", "shininess = -4.0",
     "materials.red_plastic.shininess", "-4.0"),
    ("component-count", "diffuse = [0.8, 0.2, 0.1]", "diffuse = [0.8, 0.2]",
     "materials.red_plastic.diffuse", "[0.8, 0.2]"),
    ("component-count-light", "ambient = [0.1, 0.1, 0.1]", "ambient = [0.1, 0.1, 0.1, 1.0]",
     "lights[0].ambient", "[0.1, 0.1, 0.1, 1.0]"),
    ("unknown-material", 'material = "red_plastic"', 'material = "blue_plastic"',
     "objects[0].material", "'blue_plastic'"),
    ("unknown-mesh", 'mesh = "sphere"', 'mesh = "teapot"', "objects[0].mesh", "'teapot'"),
    ("string-for-number", "fov_y = 45.0", 'fov_y = "45"', "camera.fov_y", "'45'"),
    ("string-in-vector", "rotate = [0.0, 30.0, 0.0]", 'rotate = [0.0, "30", 0.0]',
     "objects[0].rotate[1]", "'30'"),
    ("table-for-list", "eye = [0.0, 1.0, 4.0]", "eye = { x = 0.0, y = 1.0, z = 4.0 }",
     "camera.eye", "table"),
    ("number-for-list", "target = [0.0, 0.0, 0.0]", "target = 0.0", "camera.target", "0.0"),
    ("bool-for-number", "near = 0.1", "near = true", "camera.near", "true"),
    ("string-for-scale", "scale = 1.0", 'scale = "big"', "objects[0].scale", "'big'"),
    ("zero-scale", "scale = 1.0", "scale = [1.0, 0.0, 1.0]", "objects[0].scale", "[1.0, 0.0, 1.0]"),
    ("bad-shading", 'shading = "gouraud"', 'shading = "smooth"', "objects[0].shading", "'smooth'"),
    ("number-for-mesh", 'mesh = "sphere"', "mesh = 3", "objects[0].mesh", "3"),
    ("negative-colour", "specular = [1.0, 1.0, 1.0]", "specular = [1.0, -1.0, 1.0]",
     "lights[0].specular[1]", "-1.0"),
    # Validation done by the scene model itself, re-raised with the key path:
    ("fov-range", "fov_y = 45.0", "fov_y = 180.0", "camera.fov_y", "180.0"),
    ("spot-cutoff-range", "specular = [1.0, 1.0, 1.0]", "specular = [1.0, 1.0, 1.0]\nspot_cutoff = 120.0",
     "lights[0].spot_cutoff", "120.0"),
    ("zero-attenuation", "specular = [1.0, 1.0, 1.0]",
     "specular = [1.0, 1.0, 1.0]\nattenuation = [0.0, 0.0, 0.0]", "lights[0].attenuation", "[0.0, 0.0, 0.0]"),
    ("zero-direction", "position = [3.0, 4.0, 5.0]", "direction = [0.0, 0.0, 0.0]",
     "lights[0].direction", "[0.0, 0.0, 0.0]"),
    ("up-parallel", "up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0, 4.0]", "camera.up", "[0.0, 1.0, 4.0]"),
    ("eye-is-target", "eye = [0.0, 1.0, 4.0]", "eye = [0.0, 0.0, 0.0]", "camera.target", "[0.0, 0.0, 0.0]"),
    ("width-zero", "background = ", "width = 0\nbackground = ", "width", "0"),
    ("width-float", "background = ", "width = 384.0\nbackground = ", "width", "384.0"),
    ("mesh-param-range", "scale = 1.0", "scale = 1.0\nmesh_params = { slices = 2 }",
     "objects[0].mesh_params.slices", "2"),
    ("mesh-param-type", "scale = 1.0", 'scale = 1.0\nmesh_params = { slices = "many" }',
     "objects[0].mesh_params.slices", "'many'"),
    ("mesh-param-float", "scale = 1.0", "scale = 1.0\nmesh_params = { radius = -1.0 }",
     "objects[0].mesh_params.radius", "-1.0"),
    ("description-type", "background = ", "description = 3\nbackground = ", "description", "3"),
]


@pytest.mark.parametrize("old,new,key,value", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_value(tmp_path, old, new, key, value):
    msg = error_of(tmp_path, edit(old, new), "bad_scene.toml")
    prefix = f"{tmp_path / 'bad_scene.toml'}: {key}: "
    assert msg.startswith(prefix), msg
    assert value in msg[len(prefix):], msg


def test_error_is_value_error(tmp_path):
    with pytest.raises(ValueError):
        load_scene(write(tmp_path, edit("near = 0.1", "near = 0.0")))


def test_error_message_format_from_issue(tmp_path):
    text = ISSUE_EXAMPLE + ('\n[[objects]]\nmesh = "cube"\n\n[[objects]]\nmesh = "torus"\n'
                            'material = { diffuse = [0.1, 0.2] }\n')
    msg = error_of(tmp_path, text)
    assert msg.endswith("scene.toml: objects[2].material.diffuse: must have 3 components, "
                        "got 2: [0.1, 0.2]"), msg


def test_unknown_material_lists_available_names(tmp_path):
    msg = error_of(tmp_path, edit('material = "red_plastic"', 'material = "red_plastik"'))
    assert "did you mean 'red_plastic'" in msg
    for name in MATERIAL_PRESETS:
        assert name in msg


def test_unknown_mesh_lists_meshes(tmp_path):
    msg = error_of(tmp_path, edit('mesh = "sphere"', 'mesh = "sphre"'))
    assert "objects[0].mesh: " in msg and "did you mean 'sphere'" in msg
    for name in ("sphere", "torus", "cube", "plane", "barn"):
        assert name in msg


@pytest.mark.parametrize("old,new,key,suggestion", [
    ('shading = "gouraud"', 'shadng = "gouraud"', "objects[0].shadng", "shading"),
    ("fov_y = 45.0", "fovy = 45.0", "camera.fovy", "fov_y"),
    ("ambient = [0.1, 0.1, 0.1]", "ambiant = [0.1, 0.1, 0.1]", "lights[0].ambiant", "ambient"),
    ("shininess = 32.0", "shinyness = 32.0", "materials.red_plastic.shinyness", "shininess"),
    ("background = ", "backgrund = [0.0, 0.0, 0.0]\nbackground = ", "backgrund", "background"),
    ("[[objects]]", "[[object]]", "object", "objects"),
    ("scale = 1.0", "scale = 1.0\nmesh_params = { slice = 8 }", "objects[0].mesh_params.slice", "slices"),
], ids=["object", "camera", "light", "material", "top-level", "section", "mesh_params"])
def test_unknown_key_suggests(tmp_path, old, new, key, suggestion):
    msg = error_of(tmp_path, edit(old, new))
    assert f"scene.toml: {key}: unknown key" in msg, msg
    assert f"did you mean {suggestion!r}" in msg, msg
    # and lists the valid keys
    assert "valid keys" in msg and suggestion in msg.split("valid keys", 1)[1]


def test_unknown_key_in_inline_material(tmp_path):
    msg = error_of(tmp_path, edit('material = "red_plastic"', 'material = { difuse = [1.0, 1.0, 1.0] }'))
    assert "objects[0].material.difuse: unknown key" in msg and "did you mean 'diffuse'" in msg


def test_unknown_key_without_close_match_lists_keys(tmp_path):
    msg = error_of(tmp_path, edit("fov_y = 45.0", "fov_y = 45.0\nzzzz = 1"))
    assert "camera.zzzz: unknown key" in msg and "did you mean" not in msg
    for k in SCHEMA["camera"]:
        assert k in msg


def test_unknown_preset(tmp_path):
    msg = error_of(tmp_path, edit('material = "red_plastic"', 'material = { preset = "plastik" }'))
    assert "objects[0].material.preset: " in msg and "'plastik'" in msg and "did you mean 'plastic'" in msg


def test_light_needs_position_or_direction(tmp_path):
    msg = error_of(tmp_path, edit("position = [3.0, 4.0, 5.0]", "position = [3.0, 4.0, 5.0]\n"
                                  "direction = [0.0, -1.0, 0.0]"))
    assert "scene.toml: lights[0]: " in msg and "not both" in msg
    msg = error_of(tmp_path, edit("position = [3.0, 4.0, 5.0]", "# no position"))
    assert "scene.toml: lights[0]: " in msg and "position" in msg and "direction" in msg


def test_too_many_lights(tmp_path):
    text = ISSUE_EXAMPLE + "\n[[lights]]\nposition = [0.0, 1.0, 0.0]\n" * 8
    assert "scene.toml: lights: " in error_of(tmp_path, text)


def test_object_needs_mesh(tmp_path):
    msg = error_of(tmp_path, edit('mesh = "sphere"\n', ""))
    assert "scene.toml: objects[0].mesh: " in msg and "sphere" in msg


@pytest.mark.parametrize("old,key", [("[[objects]]", "objects"), ("[[lights]]", "lights")])
def test_table_instead_of_array_of_tables(tmp_path, old, key):
    msg = error_of(tmp_path, edit(old, f"[{key}]"))
    assert f"scene.toml: {key}: must be an array of tables" in msg and f"[[{key}]]" in msg


def test_camera_must_be_a_table(tmp_path):
    msg = error_of(tmp_path, "camera = 3\n")
    assert "scene.toml: camera: must be a table" in msg and "got 3" in msg


def test_materials_must_be_tables(tmp_path):
    msg = error_of(tmp_path, "[materials]\nred = 3\n")
    assert "scene.toml: materials.red: must be a table" in msg


def test_toml_syntax_error_names_file_and_line(tmp_path):
    text = edit("near = 0.1", "near = ")            # line 9 of the issue example
    msg = error_of(tmp_path, text, "broken.toml")
    assert msg.startswith(f"{tmp_path / 'broken.toml'}: line 9: "), msg
    assert "invalid TOML" in msg
    assert "near =" in msg                           # quotes the offending line


def test_toml_duplicate_key_error(tmp_path):
    msg = error_of(tmp_path, "width = 1\nwidth = 2\n", "dup.toml")
    assert re.search(r"dup\.toml: line 2: ", msg), msg


def test_missing_file(tmp_path):
    p = tmp_path / "does_not_exist.toml"
    with pytest.raises(SceneError, match="does_not_exist.toml"):
        load_scene(p)


def test_directory_is_not_a_scene(tmp_path):
    with pytest.raises(SceneError, match=re.escape(str(tmp_path))):
        load_scene(tmp_path)


def test_invalid_utf8(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'description = "caf\xe9"\n')
    with pytest.raises(SceneError, match=r"latin1\.toml: line 1: .*UTF-8"):
        load_scene(p)


# ------------------------------------------------------------------------ schema
def test_schema_shape():
    assert {"scene", "camera", "lights", "materials", "objects"} <= set(SCHEMA)
    for name in ("sphere", "torus", "cube", "plane", "barn"):
        assert f"mesh_params.{name}" in SCHEMA
    for section, keys in SCHEMA.items():
        for key, entry in keys.items():
            kind, default, doc = entry
            assert isinstance(kind, Kind) and str(kind), (section, key)
            assert isinstance(doc, str) and doc and "\n" not in doc, (section, key)


def test_schema_keys():
    assert set(SCHEMA["scene"]) == {"background", "global_ambient", "width", "height", "description",
                                    "camera", "lights", "materials", "objects", "samples", "transparency"}
    assert set(SCHEMA["camera"]) == {"eye", "target", "up", "fov_y", "near", "far", "projection",
                                     "ortho_height", "camera_to_world", "world_to_camera", "axes",
                                     "intrinsics"}
    assert set(SCHEMA["lights"]) == {"position", "direction", "ambient", "diffuse", "specular",
                                     "spot_direction", "spot_cutoff", "spot_exponent", "attenuation"}
    assert set(SCHEMA["materials"]) == {"preset", "ambient", "diffuse", "specular", "shininess",
                                        "emission", "opacity"}
    assert set(SCHEMA["objects"]) == {"mesh", "mesh_params", "material", "shading", "interpolation",
                                      "cull", "two_sided", "depth_func", "translate", "rotate", "scale",
                                      "textures", "model", "blend", "alpha_cutoff", "depth_write"}
    assert set(SCHEMA["textures"]) == {"source", "use", "filter", "wrap", "interpolation", "scale",
                                       "params", "bump_height", "min_filter", "mag_filter", "mipmaps",
                                       "max_anisotropy"}
    assert SCHEMA["objects"]["mesh"][1] is REQUIRED


def test_schema_defaults_match_the_scene_model():
    cam = glpipe.Camera()
    for k, (_kind, default, _doc) in SCHEMA["camera"].items():
        assert getattr(cam, k) == default, k
    mat = glpipe.Material()
    for k, (_kind, default, _doc) in SCHEMA["materials"].items():
        if k != "preset":
            assert getattr(mat, k) == default, k
    light = glpipe.Light(position=(0, 0, 0))
    for k, (_kind, default, _doc) in SCHEMA["lights"].items():
        if k not in ("position", "direction"):
            assert getattr(light, k) == default, k
    assert SCHEMA["scene"]["width"][1] == 512 and SCHEMA["scene"]["height"][1] == 512
    assert SCHEMA["mesh_params.sphere"]["slices"][1] == 32


def test_loaded_values_are_finite(tmp_path):
    s = load_scene(write(tmp_path, ISSUE_EXAMPLE))
    assert all(math.isfinite(v) for v in s.camera.eye + s.lights[0].position)
