"""The ``glpipe`` command line: render, check, compare, gallery, batch, watch, info, shaders export."""
from __future__ import annotations

import argparse
import html
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .comparison import policy_for
from .errors import GlpipeError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        w, h = int(w), int(h)
        if w < 1 or h < 1:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 512x512, got {text!r}") from None


def _save_png(path: Path, rgb: np.ndarray) -> None:
    """Write atomically: a temporary file then a rename, so no truncated PNG is left."""
    from PIL import Image
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        Image.fromarray(np.ascontiguousarray(rgb)).save(tmp, format="PNG")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _render(scene, size, backend, shaders):
    import glpipe
    w, h = size or (scene.width, scene.height)
    return glpipe.render(scene, w, h, backend=backend, shaders=shaders)


def cmd_render(args) -> int:
    import glpipe
    scene = glpipe.load_scene(args.scene)
    t = time.perf_counter()
    frame = _render(scene, args.size, args.backend, args.shaders)
    out = Path(args.output)
    _save_png(out, frame.color[..., :3])
    print(f"{out}: {frame.width}x{frame.height}, {frame.backend} ({frame.renderer}), "
          f"{time.perf_counter() - t:.3f} s")
    return 0


def cmd_check(args) -> int:
    import glpipe
    scene = glpipe.load_scene(args.scene)
    gl = _render(scene, args.size, args.gl_backend, args.shaders)
    ref = _render(scene, args.size, "reference", None)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    print(f"{args.scene}: {gl.backend} ({gl.renderer}) vs reference")
    print(result.summary())
    diff_path = Path(args.diff or Path(args.scene).with_suffix(".diff.png").name)
    _save_png(diff_path, result.diff_image)
    print(f"diff image: {diff_path}")
    if not result:
        print("The GL image and the reference disagree. If you are experimenting with your own "
              "shaders, the reference does not know about your edit: use `glpipe render "
              "--backend gl` to look at it.", file=sys.stderr)
        return 1
    return 0


def cmd_compare(args) -> int:
    from PIL import Image

    from .comparison import compare_arrays
    def load(path):
        try:
            with Image.open(path) as im:
                return np.asarray(im.convert("RGBA"))
        except FileNotFoundError:
            raise GlpipeError(f"{path}: no such image file") from None
        except OSError as e:  # PIL.UnidentifiedImageError is an OSError
            raise GlpipeError(f"{path}: cannot read the image ({e})") from None

    a, b = load(args.a), load(args.b)
    try:
        result = compare_arrays(a, b, color_tolerance=args.tolerance)
    except ValueError as e:  # different sizes
        raise GlpipeError(f"{args.a} vs {args.b}: {e}") from None
    print(result.summary())
    if args.diff:
        _save_png(Path(args.diff), result.diff_image)
        print(f"diff image: {args.diff}")
    return 0 if result else 1


def cmd_info(args) -> int:
    from .gl.context import get_context
    gl = get_context(args.backend if args.backend != "gl" else None)
    print(f"backend:  {gl.backend}")
    print(f"renderer: {gl.renderer}")
    print(f"version:  {gl.version}")
    print(f"vendor:   {gl.ctx.info['GL_VENDOR']}")
    print(f"max framebuffer size: {gl.max_size}")
    return 0


def cmd_shaders_export(args) -> int:
    from .shaders import packaged_shader_dir
    src = packaged_shader_dir()
    dst = Path(args.directory)
    dst.mkdir(parents=True, exist_ok=True)
    copied = []
    for f in sorted(src.iterdir()):
        if f.suffix in (".glsl", ".vert", ".frag"):
            target = dst / f.name
            if target.exists() and not args.force:
                print(f"skip {target} (exists; --force overwrites)")
                continue
            shutil.copy2(f, target)
            copied.append(target.name)
    print(f"copied {len(copied)} shader files to {dst}; use them with --shaders {dst} "
          f"or GLPIPE_SHADERS={dst}")
    return 0


def example_dir() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here / "examples", here.parent / "examples"):
        if cand.is_dir():
            return cand
    raise GlpipeError("the example scenes are missing; pass scene files explicitly")


_progress_open = False   # a progress bar is on stderr without its newline yet


def _progress(i: int, n: int, label: str) -> None:
    global _progress_open
    if not sys.stderr.isatty():     # no \r-redrawn bar in logs and captured output
        return
    width = 30
    done = int(width * i / max(n, 1))
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{n} {label[:40]:<40}")
    _progress_open = i < n
    if i == n:
        sys.stderr.write("\n")
    sys.stderr.flush()


def cmd_gallery(args) -> int:
    from .batch import Progress, render_batch, state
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
    _write_index(out, rows)
    for r in rows:
        print(f"{'ok  ' if r['ok'] else 'FAIL'} {r['scene']:<24} exact {100 * r['exact_fraction']:.3f}%  "
              f"max diff {r['max_color_diff']}/255  coverage {r['coverage_a']} vs {r['coverage_b']}")
    print(f"wrote {len(rows)} scenes to {out}/ (open {out / 'index.html'})")
    if errors:
        more = f" ({len(errors)} of {len(results)} scenes failed)" if len(results) > 1 else ""
        raise GlpipeError("\n".join(errors) + more)
    return 1 if failed else 0


def _write_index(out: Path, rows) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="glpipe", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def shaders_opt(sp):
        sp.add_argument("--shaders", metavar="DIR", help="use the GLSL files in DIR (default: "
                        "$GLPIPE_SHADERS or the shipped ones)")

    r = sub.add_parser("render", help="render a scene file to a PNG")
    r.add_argument("scene")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--backend", default="gl", choices=["gl", "egl", "osmesa", "reference"])
    r.add_argument("--size", type=_size, metavar="WxH")
    shaders_opt(r)
    r.set_defaults(func=cmd_render)

    c = sub.add_parser("check", help="render with GL and the reference and compare pixel by pixel")
    c.add_argument("scene")
    c.add_argument("--size", type=_size, metavar="WxH")
    c.add_argument("--diff", metavar="PNG", help="where to write the diff image")
    c.add_argument("--gl-backend", default="gl", choices=["gl", "egl", "osmesa"])
    shaders_opt(c)
    c.set_defaults(func=cmd_check)

    m = sub.add_parser("compare", help="compare two PNG images pixel by pixel")
    m.add_argument("a")
    m.add_argument("b")
    m.add_argument("--diff", metavar="PNG")
    m.add_argument("--tolerance", type=int, default=1, help="per-channel tolerance in 8-bit steps")
    m.set_defaults(func=cmd_compare)

    g = sub.add_parser("gallery", help="render every example with both backends, diffs and index.html")
    g.add_argument("scenes", nargs="*", help="scene files (default: the shipped examples)")
    g.add_argument("-o", "--output", default="out/gallery")
    g.add_argument("--size", type=_size, metavar="WxH")
    g.add_argument("--gl-backend", default="gl", choices=["gl", "egl", "osmesa"])
    g.add_argument("-j", "--jobs", type=int, metavar="N",
                   help="worker processes, one GL context each (default: one per core)")
    shaders_opt(g)
    g.set_defaults(func=cmd_gallery)

    from . import batch, watch
    batch.add_parser(sub, _size, shaders_opt)
    watch.add_parser(sub, _size, shaders_opt)

    i = sub.add_parser("info", help="print the GL backend, renderer and version")
    i.add_argument("--backend", default="gl", choices=["gl", "egl", "osmesa"])
    i.set_defaults(func=cmd_info)

    s = sub.add_parser("shaders", help="shader files")
    ssub = s.add_subparsers(dest="shaders_command", required=True)
    e = ssub.add_parser("export", help="copy the shipped shaders to DIR to edit them")
    e.add_argument("directory")
    e.add_argument("--force", action="store_true")
    e.set_defaults(func=cmd_shaders_export)
    return p


def main(argv=None) -> int:
    global _progress_open
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except GlpipeError as e:
        if _progress_open:           # end the bar's line so the error starts its own
            sys.stderr.write("\n")
            _progress_open = False
        print(f"glpipe: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
