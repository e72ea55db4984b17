"""``glpipe gallery``: every example on both backends, their diffs, results.json and index.html."""
from __future__ import annotations

import html
import json
import os
from pathlib import Path

from glpipe.errors import GlpipeError


def example_dir() -> Path:
    pkg = Path(__file__).resolve().parent.parent   # glpipe/
    for cand in (pkg / "examples", pkg.parent / "examples"):
        if cand.is_dir():
            return cand
    raise GlpipeError("the example scenes are missing; pass scene files explicitly")


def cmd_gallery(args) -> int:
    from glpipe.tools.batch import render_batch
    from glpipe.tools.progress import Progress, state
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    scenes = [Path(p) for p in args.scenes] or sorted(example_dir().glob("*.toml"))
    # GL, reference and the comparison per scene in the worker pool; the page here
    results = render_batch(scenes, out, size=args.size, backend="both", jobs=args.jobs,
                           shaders=args.shaders, gl_backend=args.gl_backend,
                           on_result=Progress(label="glpipe gallery", plain=False))
    rows, errors, failed = [], [], 0
    for r in results:
        if state(r) == "ERROR":
            errors.append(r["error"])
            continue
        failed += not r["ok"]
        m = r["meta"]
        rows.append({"scene": r["scene"], "description": m["description"], "renderer": m["renderer"],
                     "backend": m["backend"], **r["figures"],
                     "gl_ms": m["gl_ms"], "reference_ms": m["reference_ms"]})
    (out / "results.json").write_text(json.dumps(rows, indent=2, default=str))
    write_index(out, rows)
    for r in rows:
        print(f"{'ok  ' if r['ok'] else 'FAIL'} {r['scene']:<24} exact {100 * r['exact_fraction']:.3f}%  "
              f"max diff {r['max_color_diff']}/255  coverage {r['coverage_a']} vs {r['coverage_b']}")
    if rows:        # with none, the error below is the whole story
        print(f"wrote {len(rows)} scenes to {out}/ (open {out / 'index.html'})")
    if errors:
        more = f" ({len(errors)} of {len(results)} scenes failed)" if len(results) > 1 else ""
        raise GlpipeError("\n".join(errors) + more)
    return 1 if failed else 0


def write_index(out: Path, rows) -> None:
    cards = []
    for r in rows:
        s = html.escape(r["scene"])
        status = "agree" if r["ok"] else "DIFFER"
        cards.append(f"""<section class="{'ok' if r['ok'] else 'bad'}" data-scene="{s}">
<h2>{s} <small>{status}</small></h2>
<p class="desc">{html.escape(r['description'] or '')}</p>
<div class="imgs">
<figure><img src="{s}.gl.png" alt="{s} GL"><figcaption>GL: {html.escape(r['renderer'])}</figcaption></figure>
<figure><img src="{s}.reference.png" alt="{s} reference"><figcaption>reference (NumPy)</figcaption></figure>
<figure><img src="{s}.diff.png" alt="{s} diff"><figcaption>difference (amplified)</figcaption></figure>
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
    tmp = out / ".index.html.tmp"
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out / "index.html")
