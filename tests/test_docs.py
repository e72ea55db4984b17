"""The docs say what the code does, and every code block in them runs."""
from __future__ import annotations

import dataclasses
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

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


def test_readme_is_short_and_its_links_resolve():
    """The README is a front page (issue 22: at most about 250 lines; the rest is the site in
    docs/), and every relative link and image in it names a file of the repository (the site's
    own links are checked by mkdocs build --strict)."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250, "the README is the front page; move the detail into docs/"
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    assert targets
    missing = [t for t in targets if "://" not in t and not (ROOT / t).is_file()]
    assert not missing, missing


def test_ci_builds_the_docs():
    """.ci/run builds the site with scripts/docs.sh (mkdocs build --strict), which installs the
    docs extra that pyproject.toml declares."""
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^bash scripts/docs\.sh\b", ci, re.M), ".ci/run must run scripts/docs.sh"
    assert "--strict" in (ROOT / "scripts" / "docs.sh").read_text()
    import tomllib
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert {re.split(r"[<>=\[]", d)[0] for d in extras["docs"]} >= {"mkdocs", "mkdocs-material", "mkdocstrings"}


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


# ------------------------------------------------------------------ every code block runs
# The convention is docs/reference/writing-docs.md's ("Every code block runs"): ```python runs
# (a page's blocks in order, one namespace, in a temporary folder with `examples` linked),
# ```sh / ```console lines run there through bash, ```text and ```toml do not, and an HTML
# comment `<!-- docs-test: skip|slow (reason) -->` on the line before a block changes that.

RUN = {"python", "sh", "bash", "console"}
NOT_RUN = {"text", "toml", "glsl", "json", "yaml", "ini", "html"}
MARKER = re.compile(r"<!--\s*docs-test:\s*(\w+)\s*(?:\((.*)\))?\s*-->")
FENCE = re.compile(r"^```(\S*)\s*$")


def doc_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


@dataclasses.dataclass
class Block:
    page: Path
    line: int                    # the page's line (1-based) of the block's first line of code
    lang: str
    text: str
    marker: str | None = None    # "skip" or "slow"
    reason: str | None = None

    @property
    def where(self) -> str:
        return f"{_name(self.page)}:{self.line}"


def _name(page: Path) -> str:
    return str(page.relative_to(ROOT)) if page.is_relative_to(ROOT) else str(page)


def code_blocks(page: Path) -> list[Block]:
    """The fenced blocks of a page, top-level fences only (a fence is ``` at a line's start)."""
    lines = page.read_text().splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start = i + 1
        end = start
        while end < len(lines) and lines[end].rstrip() != "```":
            end += 1
        assert end < len(lines), f"{_name(page)}:{i + 1}: a code block that is never closed"
        prev = next((lines[j] for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        mk = MARKER.search(prev)
        blocks.append(Block(page, start + 1, m.group(1), "\n".join(lines[start:end]) + "\n",
                            mk.group(1) if mk else None, mk.group(2) if mk else None))
        i = end + 1
    return blocks


def _runnable(page: Path) -> bool:
    return any((b.lang in RUN or b.text.startswith("# file:")) and b.marker != "skip" for b in code_blocks(page))


def test_every_code_block_says_whether_it_runs():
    """A fence names its language (```text for what is not run), and every marker is one the
    docs test knows, with its reason; a skip that names the test running the block names one
    that exists."""
    bad = []
    for page in doc_pages():
        for b in code_blocks(page):
            if b.lang not in RUN | NOT_RUN:
                bad.append(f"{b.where}: ```{b.lang or ''}: use ```python/```sh (run) or ```text (not run)")
            if b.marker is not None and (b.marker not in ("skip", "slow") or not (b.reason or "").strip()):
                bad.append(f"{b.where}: docs-test marker {b.marker!r} needs to be skip or slow, with (a reason)")
            for ref in re.findall(r"(tests/\w+\.py)::(\w+)", b.reason or ""):
                f = ROOT / ref[0]
                if not f.is_file() or f"def {ref[1]}(" not in f.read_text():
                    bad.append(f"{b.where}: the skip names {ref[0]}::{ref[1]}, which does not exist")
    assert not bad, "\n".join(bad)


def _commands(block: Block) -> list[str]:
    """The shell lines of a block: continuation lines joined, comments and, in a console
    block, output lines (those without a `$ ` prompt) dropped."""
    out, pending = [], ""
    for raw in block.text.splitlines():
        line = raw.rstrip()
        if block.lang == "console" and not pending:
            if not line.startswith("$ "):
                continue
            line = line[2:]
        if pending:
            line = pending + " " + line.strip()
            pending = ""
        if line.endswith("\\"):
            pending = line[:-1].rstrip()
            continue
        if line.strip() and not line.lstrip().startswith("#"):
            out.append(line.strip())
    return out


def _shims(bin_dir: Path) -> None:
    """glpipe, python and pytest on PATH as the test suite's own interpreter runs them."""
    bin_dir.mkdir()
    for name, args in (("glpipe", "-m glpipe"), ("pytest", "-m pytest"), ("python", ""), ("python3", "")):
        shim = bin_dir / name
        shim.write_text(f'#!/bin/sh\nexec {shlex.quote(sys.executable)} {args} "$@"\n')
        shim.chmod(0o755)


def _run_shell(block: Block, cwd: Path, env: dict) -> None:
    for line in _commands(block):
        words = shlex.split(line, comments=True)
        first = next((i for i, w in enumerate(words) if not re.match(r"^\w+=", w)), len(words))
        if first < len(words) and words[first].startswith("./scripts/"):
            # setup scripts (apt packages, the venv): CI runs them; here they must exist
            script = ROOT / words[first]
            assert script.is_file() and os.access(script, os.X_OK), f"{block.where}: {words[first]} is not an executable script"
            continue
        if words[first:first + 2] == ["glpipe", "watch"] and "--once" not in words:
            line = shlex.join(words) + " --once"            # watch would run until Ctrl-C
        p = subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True, text=True,
                           timeout=600)
        assert p.returncode == 0, (f"{block.where}: `{line}` exited {p.returncode}\n"
                                   f"{p.stdout[-3000:]}\n{p.stderr[-3000:]}")


def run_page(page: Path, tmp_path: Path, monkeypatch, slow: bool) -> list[Block]:
    """Run the page's blocks as the convention says; return those that ran."""
    work = tmp_path / "work"
    work.mkdir(parents=True)
    (work / "examples").symlink_to(ROOT / "examples")
    _shims(tmp_path / "bin")
    env = {**os.environ, "PATH": f"{tmp_path / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}",
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "PYTEST_ADDOPTS": "-p no:cacheprovider -p no:hypothesispytest -p no:anyio"}
    env.pop("GLPIPE_SHADERS", None)
    env.pop("GLPIPE_DOCS_SLOW", None)
    monkeypatch.delenv("GLPIPE_SHADERS", raising=False)
    monkeypatch.chdir(work)
    namespace: dict = {"__name__": "__docs__"}
    ran = []
    for b in code_blocks(page):
        if b.marker == "skip" or (b.marker == "slow" and not slow):
            continue
        m = re.match(r"#\s*file:\s*(\S+)\s*$", b.text.split("\n", 1)[0])
        if m:                          # any language: a file for the commands that follow
            (work / m.group(1)).write_text(b.text)
            ran.append(b)
            continue
        if b.lang not in RUN:
            continue
        ran.append(b)
        if b.lang == "python":
            # padded so a traceback's line number is the page's
            code = compile("\n" * (b.line - 1) + b.text, _name(page), "exec")
            exec(code, namespace)
        else:
            _run_shell(b, work, env)
    return ran


@pytest.mark.parametrize("page", [p for p in doc_pages() if _runnable(p)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_page_code_blocks_run(page, tmp_path, monkeypatch, gl_context):
    """Every ```python and ```sh block of the page, in order, as a reader would run them."""
    ran = run_page(page, tmp_path, monkeypatch, slow=os.environ.get("GLPIPE_DOCS_SLOW") == "1")
    assert ran, f"{_name(page)} has no block to run"


def test_the_block_convention(tmp_path, monkeypatch):
    """The runner on a page of its own: blocks share a namespace in order, `# file:` writes a
    file, a console block runs its `$ ` lines only, skip never runs, slow only when asked, and
    a failing block fails naming the page and line."""
    page = tmp_path / "page.md"
    page.write_text("""# A page

```python
x = 2
```

```python
# file: made.py
raise SystemExit("a file block must not run")
```

```console
$ python -c "import sys; sys.exit(0 if open('made.py').read().startswith('# file') else 3)"
this line is output, not a command
$ python -c "open('console-ran', 'w').write('yes')"
```

```text
exit 1
```

<!-- docs-test: skip (never) -->
```python
raise AssertionError("skipped block ran")
```

<!-- docs-test: slow (only with GLPIPE_DOCS_SLOW=1) -->
```sh
python -c "open('slow-ran', 'w').write('yes')"
```

```python
assert x == 2
y = x + 1
```
""")
    ran = run_page(page, tmp_path / "a", monkeypatch, slow=False)
    assert [b.lang for b in ran] == ["python", "python", "console", "python"]
    work = tmp_path / "a" / "work"
    assert (work / "made.py").is_file() and (work / "console-ran").is_file() and not (work / "slow-ran").exists()
    ran = run_page(page, tmp_path / "b", monkeypatch, slow=True)
    assert (tmp_path / "b" / "work" / "slow-ran").is_file() and len(ran) == 5
    page.write_text(page.read_text() + "\n```python\nassert y == 4\n```\n")
    with pytest.raises(AssertionError) as e:
        run_page(page, tmp_path / "c", monkeypatch, slow=False)
    line = page.read_text().splitlines().index("assert y == 4") + 1
    assert any(str(f.path) == str(page) and f.lineno + 1 == line for f in e.traceback), e.traceback
    page.write_text("```sh\nglpipe --no-such-option\n```\n")
    with pytest.raises(AssertionError, match=r"page.md:2: `glpipe --no-such-option` exited 2"):
        run_page(page, tmp_path / "d", monkeypatch, slow=False)


# ------------------------------------------------------------------ the generated references
def test_cli_reference_has_every_command_and_option():
    """The command-line reference is the parser's own help: every command, nested ones too,
    and every option string of each has its section, so a new option cannot be left out."""
    import argparse
    from glpipe.tools import cli_doc
    from glpipe.tools.cli import build_parser
    page = cli_doc.cli_markdown()
    assert "<!-- glpipe-cli-reference -->" in (ROOT / "docs" / "reference" / "cli.md").read_text()
    names = cli_doc.command_names()
    assert {"glpipe render", "glpipe check", "glpipe probe", "glpipe shaders export"} <= set(names)

    def walk(parser, prefix):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield f"{prefix} {name}", sub
                    yield from walk(sub, f"{prefix} {name}")

    commands = dict(walk(build_parser(), "glpipe"))
    assert sorted(commands) == sorted(names)
    for name, sub in commands.items():
        section = page.split(f"## `{name}` ", 1)[1].split("\n## ", 1)[0]
        for action in sub._actions:
            for opt in action.option_strings:
                assert opt in section, f"{name}: {opt} missing from its section of the CLI reference"


def test_strict_site_build_takes_a_page_not_in_the_nav(tmp_path):
    """mkdocs build --strict, as scripts/docs.sh runs it, on a copy of the docs with one page
    more that mkdocs.yml does not name: it builds, with that page under "More", and the CLI
    page holds the parser's help."""
    pytest.importorskip("mkdocs", reason="the docs extra: pip install -e '.[docs]' (scripts/docs.sh installs it)")
    import shutil
    src = tmp_path / "src"
    src.mkdir()
    shutil.copytree(ROOT / "docs", src / "docs")
    (src / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "mkdocs_hooks.py", src / "scripts")
    shutil.copy(ROOT / "mkdocs.yml", src)
    for name in ("glpipe", "reference", "shaders", "examples"):
        (src / name).symlink_to(ROOT / name)
    (src / "docs" / "not-in-nav.md").write_text("# A page not in the nav\n\nText.\n")
    env = {**os.environ, "PYTHONPATH": str(src), "NO_MKDOCS_2_WARNING": "1"}
    p = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                       cwd=src, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    home = (tmp_path / "site" / "index.html").read_text()
    assert "More" in home and "not-in-nav/" in home
    cli_page = (tmp_path / "site" / "reference" / "cli" / "index.html").read_text()
    assert "glpipe shaders export" in cli_page and "--subpixel-bits" in cli_page
