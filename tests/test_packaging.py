"""What a user gets from ``pip install``: the wheel built from this checkout, installed
into a fresh virtual environment, used from a project folder that has its own module
named ``reference`` (and the same for an editable install).

The fresh environments take numpy, moderngl and Pillow from the environment running the
tests (a .pth line naming its site-packages, so none of them is downloaded, and its own
.pth files, such as an editable glpipe's, are not read); glpipe itself comes only from
what was installed. Building needs hatchling, which pip fetches into its isolated build
environment: offline, this test skips on a developer's machine and fails in CI, where a
skip would hide a packaging regression.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

USER_REFERENCE = "def compare(a, b):\n    return 'the user own reference module'\n"

RENDER = textwrap.dedent("""
    import json, sys
    import numpy as np
    import reference                                   # the user's own module
    import glpipe
    scene = glpipe.load_scene(sys.argv[1])
    frame = glpipe.render(scene, 24, 16, backend="reference")
    print(json.dumps({"glpipe": glpipe.__file__, "reference": reference.compare(1, 2),
                      "renderer": frame.renderer, "shape": list(frame.color.shape),
                      "covered": int((frame.color[..., 3] > 0).sum()),
                      "pixels": frame.color.tobytes().hex()}))
""")


def _run(cmd, cwd=None, timeout=180, env=None):
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def _pip(*args, python=None):
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    if python is not None:
        cmd += ["--python", str(python)]
    return _run(cmd + list(args))


def _offline(result) -> bool:
    text = result.stdout + result.stderr
    return any(s in text for s in ("No matching distribution found for hatchling",
                                   "Failed to establish a new connection", "Temporary failure in name resolution"))


def _require(result, what):
    if result.returncode == 0:
        return
    if _offline(result) and not os.environ.get("CI"):
        pytest.skip(f"{what} needs hatchling from the package index, which is unreachable")
    pytest.fail(f"{what} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")


def _fresh_venv(path: Path) -> Path:
    """A venv without pip whose site-packages also sees this environment's packages."""
    r = _run([sys.executable, "-m", "venv", "--without-pip", str(path)])
    assert r.returncode == 0, r.stderr
    python = path / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
                .stdout.strip())
    ours = sysconfig.get_paths()["purelib"]
    (site / "zz_test_deps.pth").write_text(ours + "\n")
    return python


def _project(tmp: Path) -> Path:
    """A user's project folder: its own reference.py and a scene file."""
    proj = tmp / "project"
    proj.mkdir()
    (proj / "reference.py").write_text(USER_REFERENCE)
    (proj / "scene.toml").write_text('[camera]\neye = [0, 0, 4]\n[[lights]]\nposition = [2, 3, 4]\n'
                                     '[[objects]]\nmesh = "sphere"\nshading = "phong"\n')
    return proj


def _render_in(python: Path, proj: Path) -> dict:
    r = _run([str(python), "-c", RENDER, "scene.toml"], cwd=proj,
             env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_wheel_and_editable_installs_beside_a_user_module_named_reference(tmp_path):
    wheels = tmp_path / "wheels"
    _require(_pip("wheel", "--no-deps", "-w", str(wheels), str(ROOT)), "building the wheel")
    wheel = next(wheels.glob("glpipe-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"glpipe", f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.dist-info"}, tops
    assert "glpipe/reference/render.py" in names and "glpipe/shaders/lighting.glsl" in names
    examples = {n for n in names if n.startswith("glpipe/examples/")}
    assert {f"glpipe/examples/{p.relative_to(ROOT / 'examples')}" for p in (ROOT / "examples").rglob("*")
            if p.is_file() and "__pycache__" not in p.parts} <= examples

    proj = _project(tmp_path)

    installed = _fresh_venv(tmp_path / "wheel-venv")
    _require(_pip("install", "--no-deps", str(wheel), python=installed), "installing the wheel")
    got = _render_in(installed, proj)
    assert got["reference"] == "the user own reference module"
    assert Path(got["glpipe"]).is_relative_to(tmp_path / "wheel-venv"), got["glpipe"]
    assert got["renderer"].startswith("glpipe reference") and got["shape"] == [16, 24, 4]
    assert got["covered"] > 50

    # `glpipe gallery` from the installed package renders the shipped examples
    out = tmp_path / "gallery"
    r = _run([str(installed.parent / "glpipe"), "gallery", "--size", "32x32", "-o", str(out)], cwd=proj,
             timeout=300, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert r.returncode in (0, 1), r.stderr                   # 1: some scene disagrees, still rendered
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == len(list((ROOT / "examples").glob("*.toml"))), r.stdout + r.stderr
    assert (out / "index.html").is_file()

    editable = _fresh_venv(tmp_path / "editable-venv")
    _require(_pip("install", "--no-deps", "-e", str(ROOT), python=editable), "the editable install")
    got_e = _render_in(editable, proj)
    assert got_e["reference"] == "the user own reference module"
    assert Path(got_e["glpipe"]).resolve() == (ROOT / "glpipe" / "__init__.py").resolve()
    assert got_e["pixels"] == got["pixels"]                # one renderer, whichever the install
