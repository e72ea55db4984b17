"""The docs say what the code does."""
from __future__ import annotations

import re

from conftest import ROOT
from glpipe.formats.schema_doc import schema_markdown


def test_scene_reference_page_is_generated_from_the_loader():
    page = (ROOT / "docs" / "scene-format.md").read_text()
    assert page == schema_markdown(), "run: python -m glpipe.formats.schema_doc > docs/scene-format.md"


def test_readme_commands_exist():
    readme = (ROOT / "README.md").read_text()
    for script in re.findall(r"\./(scripts/[\w-]+\.sh)", readme):
        assert (ROOT / script).is_file(), script
    assert "./scripts/render-examples.sh" in readme and "./scripts/test.sh" in readme


def test_documented_example_scene_loads(tmp_path):
    """The minimal scene of docs/reference/scene-files.md is a valid scene file."""
    import glpipe
    page = (ROOT / "docs" / "reference" / "scene-files.md").read_text()
    toml = re.search(r"```toml\n(.*?)```", page, re.S).group(1)
    p = tmp_path / "scene-files.toml"
    p.write_text(toml)
    scene = glpipe.load_scene(p)
    assert len(scene.objects) >= 1


def test_every_shader_says_what_it_provides_and_expects():
    for f in sorted((ROOT / "shaders").iterdir()):
        if f.suffix in (".glsl", ".vert", ".frag"):
            head = " ".join(f.read_text().splitlines()[:4])
            assert head.startswith(f"// {f.name}") and "provides" in head and "expects" in head, f.name


def test_glpipe_side_of_the_pyrender_comparison_runs(gl_context):
    """docs/tutorial/from-pyrender.md, the side-by-side for pyrender users: the glpipe block
    runs as written and says what it claims (the camera lands the sphere's centre at the
    image centre)."""
    page = (ROOT / "docs" / "tutorial" / "from-pyrender.md").read_text()
    block = re.search(r"```python\n# glpipe\n(.*?)```", page, re.S).group(1)
    ns: dict = {}
    exec(compile(block, "docs/tutorial/from-pyrender.md (glpipe side of the pyrender comparison)", "exec"), ns)
    assert ns["color"].shape == (480, 640, 3)
    assert ns["seg"][240, 320] == 0 and ns["seg"][0, 0] == -1
    assert abs(float(ns["depth"][240, 320]) - 2.0) < 0.01       # the unit sphere's front, 3 away
