"""The gallery's index.html in a real browser: headless Chromium (Debian's ``chromium``,
installed by scripts/setup.sh for the tests) loads the page; every image on it must
have loaded (natural width not 0) and the figures it shows must be the comparison's.

The shipped page is not changed for the test: a copy beside it (so the image paths
resolve the same way) gets a script appended that, once the page has loaded, writes
what the browser sees into the DOM, which ``--dump-dom`` prints.

Outside CI the test skips when Chromium is missing; in CI (CI=true) it fails instead.
"""
from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402
from glpipe.testing.comparison import policy_for  # noqa: E402

EX = ROOT / "examples"
# gouraud, flat + textured, phong + textured, and flat/gouraud/phong side by side
SCENES = [EX / "red_in_green.toml", EX / "barn_textured.toml", EX / "brick_bump.toml",
          EX / "shading_models.toml"]
SIZE = (64, 48)

PROBE = """
<img class="glpipe-probe" src="no-such-image.png" alt="">
<script>
window.addEventListener("load", () => {
  const img = i => ({src: i.getAttribute("src"), complete: i.complete,
                     naturalWidth: i.naturalWidth, naturalHeight: i.naturalHeight,
                     probe: i.classList.contains("glpipe-probe")});
  const text = (s, sel) => { const e = s.querySelector(sel); return e ? e.innerText.trim() : null; };
  const report = {
    images: Array.from(document.images, img),
    sections: Array.from(document.querySelectorAll("section[data-scene]"), s => ({
      scene: s.dataset.scene, cls: s.className, status: text(s, "h2 small"),
      exact: text(s, "td.exact"), maxdiff: text(s, "td.maxdiff"), coverage: text(s, "td.coverage"),
      data: Object.assign({}, (s.querySelector("table.figures") || {dataset: {}}).dataset),
      images: Array.from(s.querySelectorAll("img"), i => i.getAttribute("src")),
    })),
  };
  const pre = document.createElement("pre");
  pre.id = "glpipe-check";
  pre.textContent = JSON.stringify(report);
  document.body.appendChild(pre);
});
</script>
"""


def chromium() -> str:
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    if exe:
        return exe
    if os.environ.get("CI", "").lower() in ("true", "1", "yes"):
        pytest.fail("CI: /usr/bin/chromium is missing; scripts/setup.sh installs Debian's chromium "
                    "when it sets up for the tests (scripts/test.sh, or GLPIPE_SETUP_TEST=1)")
    pytest.skip("headless Chromium is not installed (/usr/bin/chromium): `sudo apt-get install -y "
                "chromium`, or run ./scripts/test.sh as root, which installs it")


def browse(exe: str, page: Path, profile: Path) -> dict:
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-extensions", "--disable-dev-shm-usage", "--mute-audio",
           f"--user-data-dir={profile}", "--virtual-time-budget=5000", "--dump-dom", page.as_uri()]
    env = {**os.environ, "HOME": str(profile)}       # no writes to the real home
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env,
                           stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        pytest.fail(f"chromium did not finish within 60 s: {' '.join(cmd)}")
    m = re.search(r'<pre id="glpipe-check">(.*?)</pre>', r.stdout, re.S)
    assert m, (f"chromium printed no check report (exit {r.returncode}); stderr tail:\n"
               + "\n".join(r.stderr.splitlines()[-15:]))
    return json.loads(html.unescape(m.group(1)))


def test_gallery_page_in_headless_chromium(gl_context, tmp_path, capsys):
    exe = chromium()
    # an edited Phong shader, so the page shows scenes that differ beside ones that agree
    shaders = tmp_path / "sh"
    assert main(["shaders", "export", str(shaders)]) == 0
    frag = shaders / "phong.frag"
    src = frag.read_text(encoding="utf-8")
    edited = src.replace("f_color = vec4(phong_lighting(pos_eye, n), 1.0);",
                         "f_color = vec4(phong_lighting(pos_eye, n) * 0.97, 1.0);")
    assert edited != src, "phong.frag changed: update the edit this test makes"
    frag.write_text(edited, encoding="utf-8")

    out = tmp_path / "gallery"
    rc = main(["gallery", *map(str, SCENES), "-o", str(out), "--size", f"{SIZE[0]}x{SIZE[1]}",
               "--shaders", str(shaders), "--jobs", "2"])
    capsys.readouterr()
    rows = json.loads((out / "results.json").read_text())
    assert [r["scene"] for r in rows] == [p.stem for p in SCENES]
    assert {r["ok"] for r in rows} == {True, False}, "expected agreeing and differing scenes"
    assert rc == 1

    page = (out / "index.html").read_text(encoding="utf-8")
    assert "glpipe-check" not in page and "<script" not in page
    check = out / ".browser-check.html"
    check.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    report = browse(exe, check, tmp_path / "chromium-profile")

    # the probe proves a missing image would be seen: its natural width is 0
    probes = [i for i in report["images"] if i["probe"]]
    assert len(probes) == 1 and probes[0]["naturalWidth"] == 0
    images = [i for i in report["images"] if not i["probe"]]
    assert len(images) == 3 * len(rows)
    for im in images:
        assert im["complete"] and (im["naturalWidth"], im["naturalHeight"]) == SIZE, im

    assert [s["scene"] for s in report["sections"]] == [r["scene"] for r in rows]
    for sec, row, path in zip(report["sections"], rows, SCENES):
        stem = row["scene"]
        assert sec["images"] == [f"{stem}.gl.png", f"{stem}.reference.png", f"{stem}.diff.png"]
        # the figures shown are results.json's ...
        assert sec["exact"] == f"{100 * row['exact_fraction']:.3f}%"
        assert sec["maxdiff"] == f"{row['max_color_diff']}/255"
        assert sec["coverage"] == f"{row['coverage_a']} / {row['coverage_b']}"
        assert sec["status"] == ("agree" if row["ok"] else "DIFFER")
        assert sec["cls"] == ("ok" if row["ok"] else "bad")
        d = sec["data"]
        assert d["ok"] == ("true" if row["ok"] else "false")
        assert float(d["exactFraction"]) == row["exact_fraction"]
        assert int(d["maxColorDiff"]) == row["max_color_diff"]
        assert (int(d["coverageA"]), int(d["coverageB"])) == (row["coverage_a"], row["coverage_b"])
        assert int(d["coverageMismatch"]) == row["coverage_mismatch"]
        # ... and results.json's are the comparison's, recomputed here
        scene = glpipe.load_scene(path)
        gl = glpipe.render(scene, *SIZE, backend="gl", shaders=str(shaders))
        ref = glpipe.render(scene, *SIZE, backend="reference")
        result = glpipe.compare(gl, ref, **policy_for(scene))
        expected = json.loads(json.dumps(result.as_dict(), default=str))
        assert {k: row[k] for k in expected} == expected, stem
