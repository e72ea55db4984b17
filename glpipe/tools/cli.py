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

from glpipe.testing.comparison import policy_for
from glpipe.errors import GlpipeError
from glpipe.formats.files import save_png
from glpipe.formats.inputs import open_input
from glpipe.tools import batch, gallery, progress, watch


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        w, h = int(w), int(h)
        if w < 1 or h < 1:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 512x512, got {text!r}") from None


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
    save_png(out, frame.color[..., :3])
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
    save_png(diff_path, result.diff_image)
    print(f"diff image: {diff_path}")
    if not result:
        print("The GL image and the reference disagree. If you are experimenting with your own "
              "shaders, the reference does not know about your edit: use `glpipe render "
              "--backend gl` to look at it.", file=sys.stderr)
        return 1
    return 0


def cmd_compare(args) -> int:
    from PIL import Image

    from glpipe.testing.comparison import compare_arrays
    def load(path):
        try:
            # a FIFO (`compare <(cmd) b.png`) would block Pillow forever: refused unopened
            with open_input(path, "image file") as f, Image.open(f) as im:
                return np.asarray(im.convert("RGBA"))
        except OSError as e:  # PIL.UnidentifiedImageError is an OSError
            raise GlpipeError(f"{path}: cannot read the image ({e})") from None

    a, b = load(args.a), load(args.b)
    try:
        result = compare_arrays(a, b, color_tolerance=args.tolerance)
    except ValueError as e:  # different sizes
        raise GlpipeError(f"{args.a} vs {args.b}: {e}") from None
    print(result.summary())
    if args.diff:
        save_png(Path(args.diff), result.diff_image)
        print(f"diff image: {args.diff}")
    return 0 if result else 1


def cmd_info(args) -> int:
    from glpipe.gl.context import get_context
    gl = get_context(args.backend if args.backend != "gl" else None)
    print(f"backend:  {gl.backend}")
    print(f"renderer: {gl.renderer}")
    print(f"version:  {gl.version}")
    print(f"vendor:   {gl.ctx.info['GL_VENDOR']}")
    print(f"max framebuffer size: {gl.max_size}")
    return 0


def cmd_shaders_export(args) -> int:
    from glpipe.gl.shaders import packaged_shader_dir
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
    g.set_defaults(func=gallery.cmd_gallery)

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
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except GlpipeError as e:
        progress.end_line()
        print(f"glpipe: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
