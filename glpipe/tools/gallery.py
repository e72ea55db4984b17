"""``glpipe gallery``: every example on both backends, their diffs, results.json and index.html."""
from __future__ import annotations

import html
import json
import os
import shutil
from pathlib import Path
from urllib.parse import quote

from glpipe.errors import GlpipeError


def example_dir() -> Path:
    pkg = Path(__file__).resolve().parent.parent   # glpipe/
    for cand in (pkg / "examples", pkg.parent / "examples"):
        if cand.is_dir():
            return cand
    raise GlpipeError("the example scenes are missing; pass scene files explicitly")


# A gallery folder's mark: glpipe writes into a folder only if it is new, empty or has
# this file (as the pytest plugin's results folder has its .glpipe-results), so an
# index.html, results.json or SCENE.gl.png of someone else's is never overwritten.
MARKER = ".glpipe-gallery"
MARKER_TEXT = ("# glpipe gallery folder: `glpipe gallery -o` writes index.html, results.json and "
               "SCENE.{gl,reference,diff}.png here\n")
# the first bytes of every index.html glpipe wrote: a gallery made before the mark existed
_PAGE_HEAD = '<!doctype html><html><head><meta charset="utf-8"><title>glpipe gallery</title>'


def gallery_state(out: Path) -> str:
    """"absent", "empty", "ours" (the mark, or a page of an older glpipe) or "foreign"."""
    if not out.exists():
        return "absent"
    others = [n for n in os.listdir(out) if n != MARKER and not n.startswith(".glpipe-gallery.")]
    mark = out / MARKER
    if mark.is_file() and not mark.is_symlink():
        try:
            with open(mark, encoding="utf-8") as f:
                if f.readline() == MARKER_TEXT:
                    return "ours"
        except (OSError, UnicodeDecodeError):
            pass
        return "foreign"
    if not others:
        return "empty"
    page = out / "index.html"
    try:
        if page.is_file() and not page.is_symlink():
            with open(page, "rb") as f:
                if f.read(len(_PAGE_HEAD)) == _PAGE_HEAD.encode():
                    return "ours"
    except OSError:
        pass
    return "foreign"


def claim_gallery(out: Path) -> None:
    """Make ``out`` a gallery folder (new or empty) or check that it is one; an
    OutputPathError (a usage error: exit 2) for a folder of someone else's."""
    from glpipe.formats.files import OutputPathError, write_text
    state = gallery_state(out)
    if state == "foreign":
        found = sorted(n for n in os.listdir(out) if not n.startswith(".glpipe-gallery."))
        shown = ", ".join(found[:3]) + (f" and {len(found) - 3} more" if len(found) > 3 else "")
        raise OutputPathError(f"{out}: is not empty ({shown}) and is not a glpipe gallery; glpipe "
                              "will not overwrite files it did not make: pass -o with a new or "
                              "empty folder (or one an earlier `glpipe gallery` wrote)")
    out.mkdir(parents=True, exist_ok=True)
    if not (out / MARKER).is_file():
        write_text(out / MARKER, MARKER_TEXT)


def cmd_gallery(args) -> int:
    from glpipe.formats.files import OutputPathError, make_staging_dir, refuse_inputs
    from glpipe.tools.batch import output_names, render_batch
    from glpipe.tools.progress import Progress, state
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"{out}: is a file; the gallery's output must be a folder")
    scenes = [Path(p) for p in args.scenes] or sorted(example_dir().glob("*.toml"))
    pages = [out / "index.html", out / "results.json"]
    refuse_inputs([out / n for p in scenes for n in output_names(p.stem, "both")] + pages, scenes)
    claim_gallery(out)
    # Render into a private folder beside the old gallery; only when every new file is
    # complete are they renamed into place (a failure before leaves the old gallery whole)
    stage = make_staging_dir(out, "glpipe-gallery")
    try:
        # GL, reference and the comparison per scene in the worker pool; the page here
        results = render_batch(scenes, stage, size=args.size, backend="both", jobs=args.jobs,
                               shaders=args.shaders, gl_backend=args.gl_backend,
                               on_result=Progress(label="glpipe gallery", plain=False))
        rows, errors, failed, moves, inputs = [], [], 0, [], []
        for r in results:
            inputs += r.get("inputs") or [r["path"]]
            if state(r) == "ERROR":
                errors.append(r["error"])
                continue
            failed += not r["ok"]
            moves += [(Path(p), out / Path(p).name) for p in r["paths"]]
            m = r["meta"]
            rows.append({"scene": r["scene"], "description": m["description"], "renderer": m["renderer"],
                         "backend": m["backend"], **r["figures"],
                         "gl_ms": m["gl_ms"], "reference_ms": m["reference_ms"]})
        # a failed run (a scene that does not load, an image that could not be written)
        # puts no new gallery in place: the previous one stays whole, not a page that
        # lost the failed scenes or a results.json of [] over a good one
        if errors:
            more = f" ({len(errors)} of {len(results)} scenes failed)" if len(results) > 1 else ""
            raise GlpipeError("\n".join(errors) + more + f"; the previous gallery in {out} is unchanged")
        # the textures and meshes the scenes read are known now, before anything moves
        refuse_inputs([dst for _, dst in moves] + pages, inputs)
        write_gallery(out, rows, moves)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    for r in rows:
        print(f"{'ok  ' if r['ok'] else 'FAIL'} {r['scene']:<24} exact {100 * r['exact_fraction']:.3f}%  "
              f"max diff {r['max_color_diff']}/255  coverage {r['coverage_a']} vs {r['coverage_b']}")
    print(f"wrote {len(rows)} scenes to {out}/ (open {out / 'index.html'})")
    return 1 if failed else 0


def write_gallery(out: Path, rows, moves=()) -> None:
    """Put a new gallery in place: ``moves`` (staged image, final path) pairs, then
    index.html, then results.json, as one AtomicSet.

    Every new file is complete before the first rename, so a failure while writing (a
    full disk) leaves the previous images, index.html and results.json untouched and
    consistent. The renames then go images, index.html, results.json: results.json is the
    record scripts read, renamed last, so a results.json never describes a page or images
    that are not in place yet (a process killed between two renames leaves at worst a new
    page over an old results.json, which is rewritten by the next run)."""
    from glpipe.formats.files import AtomicSet
    with AtomicSet() as s:
        for src, dst in moves:
            s.add_file(src, dst)
        s.add_bytes(out / "index.html", index_html(rows).encode("utf-8"))
        s.add_bytes(out / "results.json", json.dumps(rows, indent=2, default=str).encode("utf-8"))


def write_index(out: Path, rows) -> None:
    """Write ``out/index.html`` alone, atomically."""
    from glpipe.formats.files import write_text
    write_text(Path(out) / "index.html", index_html(rows))


def _src(name: str) -> str:
    """A file name as an attribute value: URL-quoted (``#``, ``%``, ``?`` are URL syntax),
    then HTML-escaped."""
    return html.escape(quote(name, safe=""))


def index_html(rows) -> str:
    """The gallery page for ``rows`` (the rows of results.json)."""
    cards = []
    for r in rows:
        s = html.escape(r["scene"])
        status = "agree" if r["ok"] else "DIFFER"
        cards.append(f"""<section class="{'ok' if r['ok'] else 'bad'}" data-scene="{s}">
<h2>{s} <small>{status}</small></h2>
<p class="desc">{html.escape(r['description'] or '')}</p>
<div class="imgs">
<figure><img src="{_src(r['scene'] + '.gl.png')}" alt="{s} GL"><figcaption>GL: {html.escape(r['renderer'])}</figcaption></figure>
<figure><img src="{_src(r['scene'] + '.reference.png')}" alt="{s} reference"><figcaption>reference (NumPy)</figcaption></figure>
<figure><img src="{_src(r['scene'] + '.diff.png')}" alt="{s} diff"><figcaption>difference (amplified)</figcaption></figure>
</div>
<table class="figures" data-ok="{'true' if r['ok'] else 'false'}" data-exact-fraction="{r['exact_fraction']!r}" \
data-max-color-diff="{r['max_color_diff']}" data-coverage-a="{r['coverage_a']}" data-coverage-b="{r['coverage_b']}" \
data-coverage-mismatch="{r['coverage_mismatch']}"><tr><th>exact pixels</th><td class="exact">{100 * r['exact_fraction']:.3f}%</td>
<th>max colour diff</th><td class="maxdiff">{r['max_color_diff']}/255</td>
<th>coverage GL / ref</th><td class="coverage">{r['coverage_a']} / {r['coverage_b']}</td>
<th title="the first render of the scene in its worker: the GL time includes compiling the shaders">GL / ref time (first render)</th><td>{r['gl_ms']:.1f} ms / {r['reference_ms']:.1f} ms</td></tr></table>
</section>""")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>glpipe gallery</title>
<style>body{{font-family:sans-serif;margin:2em;background:#fafafa}} section{{background:#fff;padding:1em;margin:1em 0;border-left:6px solid #2a2}}
section.bad{{border-color:#c22}} .imgs{{display:flex;gap:1em}} figure{{margin:0}} img{{max-width:320px;image-rendering:pixelated}}
td,th{{padding:0 .6em;text-align:left}} small{{color:#666}}</style></head><body>
<h1>glpipe gallery</h1><p>Each scene rendered by the GLSL shaders and by the NumPy reference, compared pixel by pixel.</p>
{''.join(cards)}
</body></html>"""
    return page
