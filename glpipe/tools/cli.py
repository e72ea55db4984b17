"""The glpipe command line: render, check, compare, gallery, batch, watch, info, doctor, shader-test,
shaders export.

Exit status: 0 success, 1 a failure (a bad scene, images that disagree, a file that
cannot be written), 2 a usage error (a wrong option or argument), 130 Ctrl-C. Every
error is one line on stderr; ``--debug`` adds the traceback.
"""
from __future__ import annotations

import argparse
import errno
import html
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

from glpipe.testing.comparison import policy_for
from glpipe.errors import GlpipeError, UsageError
from glpipe.formats.files import (beside_paths, check_output, copy_file, image_format, refuse_inputs,
                                  save_frame_set, save_image)
from glpipe.formats.inputs import image_read_problem, open_input
from glpipe.tools import batch, camera_options, doctor, gallery, probe, progress, watch

DESCRIPTION = ("Render scene files with GLSL on headless OpenGL and with the NumPy reference, "
               "and compare them pixel by pixel.")
EPILOG = ("exit status: 0 success, 1 failure, 2 usage error, 130 interrupted. "
          "Errors are one line; --debug adds the traceback.")


def abbreviate(text, keep: int = 40) -> str:
    """``text`` cut to about ``keep`` characters for a message (a 5000-digit --size stays
    readable): its start, its end and how much was left out."""
    text = str(text)
    if len(text) <= keep:
        return text
    return f"{text[:keep // 2]}...({len(text) - keep} characters)...{text[-(keep // 4):]}"


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isascii() and p.strip().isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"size must look like 512x512, got {abbreviate(text)!r} "
                                         "(width x height in pixels)")
    if any(len(p.strip()) > 6 for p in parts):     # int() of 5000 digits would raise
        raise argparse.ArgumentTypeError(f"size {abbreviate(text)!r} is too large; width and height "
                                         "are pixels, like 512x512")
    w, h = int(parts[0]), int(parts[1])
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}; "
                                         "for example 512x512")
    return w, h


def _tolerance(text: str) -> int:
    try:
        v = int(text) if len(text) <= 6 else None
    except ValueError:
        v = None
    if v is None or not 0 <= v <= 255:
        raise argparse.ArgumentTypeError(f"must be a whole number of 8-bit steps from 0 to 255, "
                                         f"got {abbreviate(text)!r}")
    return v


def _jobs(text: str) -> int:
    try:
        v = int(text) if len(text) <= 6 else None
    except ValueError:
        v = None
    if v is None or v < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number of processes, at least 1, "
                                         f"got {abbreviate(text)!r}")
    return v


def _blocking_file(path: Path) -> Path | None:
    """The first existing ancestor of ``path`` that is not a folder (so ``path`` cannot be made)."""
    for parent in path.absolute().parents:
        try:
            if parent.exists():
                return None if parent.is_dir() else parent
        except OSError:
            return None
    return None


def output_file(text: str) -> str:
    """argparse type of an output file option: a name that can be a file."""
    if not text.strip():
        raise argparse.ArgumentTypeError("needs a file name, like out.png (got an empty name)")
    p = Path(text)
    if text.endswith(("/", os.sep)) or p.is_dir():
        raise argparse.ArgumentTypeError(f"{p.absolute()} is a folder; name a file in it, like "
                                         f"{p / 'out.png'}")
    blocker = _blocking_file(p)
    if blocker is not None:
        raise argparse.ArgumentTypeError(f"{blocker} is a file, so {p.absolute()} cannot be created "
                                         "in it; choose another path")
    return text


def output_dir(text: str) -> str:
    """argparse type of an output folder option: a name that can be a folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("needs a folder name (got an empty name)")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p.absolute()} is a file, not a folder; choose a folder")
    blocker = _blocking_file(p)
    if blocker is not None:
        raise argparse.ArgumentTypeError(f"{blocker} is a file, so {p.absolute()} cannot be created "
                                         "in it; choose another folder")
    return text


SAMPLES_HELP = "multisample anti-aliasing: 1, 2 or 4 samples per pixel (default: the scene's samples, 1 unless it says)"


def _render(scene, size, backend, shaders, **options):
    """The command's render: one glpipe.RenderRequest, ``options`` its fields as the command's
    options give them (passes, samples, msaa_depth, ...), so an option of the request needs no
    change here."""
    import glpipe
    w, h = size or (scene.width, scene.height)
    return glpipe.render_request(glpipe.RenderRequest(scene, w, h, backend=backend, shaders=shaders, **options))


# `glpipe render --passes`: the render passes, and "depth" and "linear_depth" (the window depth
# every render has, and the planar distances made from it)
BESIDE_NAMES = ("object_id", "face_id", "normal", "texcoord", "depth", "linear_depth")
_FROM_DEPTH = ("depth", "linear_depth")


def _passes(text: str) -> tuple:
    names = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in names if p not in BESIDE_NAMES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown pass {abbreviate(bad[0]) if bad else text!r}; give a "
                                         f"comma-separated list of {', '.join(BESIDE_NAMES)}")
    return tuple(dict.fromkeys(names))


def cmd_render(args) -> int:
    import glpipe
    from glpipe.formats.scenefile import load_scene_or_mesh
    out = check_output(args.output)
    # a model file on its own: framed by a default camera and light, with its own materials
    scene = load_scene_or_mesh(args.scene, args.size)
    # --eye, --intrinsics, --world-to-camera...: the scene's camera, changed where asked
    scene = camera_options.with_camera(args, scene)
    beside = args.passes or ()
    extra = [p for paths in beside_paths(out, beside).values() for p in paths]
    inputs = watch.run_inputs(args.scene, scene, args.shaders, args.backend)
    if args.world_to_camera is not None:
        inputs = [*inputs, Path(args.world_to_camera)]
    refuse_inputs([out, *extra], inputs)
    image_format(out)
    t = time.perf_counter()
    frame = _render(scene, args.size, args.backend, args.shaders,
                    passes=tuple(p for p in beside if p not in _FROM_DEPTH), samples=args.samples,
                    msaa_depth=args.msaa_depth)
    written = save_frame_set(out, frame, beside)[1:] if beside else []
    if not beside:
        save_image(out, frame.color[..., :3])
    print(f"{out}: {frame.width}x{frame.height}, {frame.backend} ({frame.renderer}), "
          f"{time.perf_counter() - t:.3f} s" + (f"; also {', '.join(p.name for p in written)}" if written else ""))
    return 0


def _reference_runs_glsl(shaders) -> bool:
    from glpipe.reference.render import uses_glsl
    return uses_glsl(shaders)


def cmd_check(args) -> int:
    import glpipe
    from glpipe.formats.scenefile import load_scene_or_mesh
    # a diff image only where asked: check writes nothing into the working directory by itself
    diff_path = check_output(args.diff) if args.diff is not None else None
    scene = camera_options.with_camera(args, load_scene_or_mesh(args.scene, args.size))
    if diff_path is not None:
        inputs = watch.run_inputs(args.scene, scene, args.shaders, args.gl_backend)
        if args.world_to_camera is not None:
            inputs = [*inputs, Path(args.world_to_camera)]
        refuse_inputs([diff_path], inputs, what="diff image")
        image_format(diff_path)
    gl = _render(scene, args.size, args.gl_backend, args.shaders, samples=args.samples)
    from glpipe.testing.conformance import default_mode
    mode = args.mode or default_mode(gl)
    if args.subpixel_bits is not None and mode != "conformance":
        raise UsageError("check --subpixel-bits is a conformance-mode setting; add --mode conformance")
    if mode == "conformance":
        # the colour intervals come from the interval execution of the shaders in use
        # (multisampled renders: the stock shading's, edited shaders refused there)
        result = glpipe.compare(gl, scene, mode="conformance", subpixel_bits=args.subpixel_bits,
                                shaders=args.shaders)
        print(f"{args.scene}: {gl.backend} ({gl.renderer}) vs what the GL specification allows")
    else:
        # the reference runs the CPU model of the same shaders (glpipe.reference.glsl)
        ref = _render(scene, args.size, "reference", args.shaders, samples=args.samples)
        # a known driver defect is reported as such (DRIVER_DEFECTS), not counted
        result = glpipe.compare(gl, ref, mode="exact", scene=scene, shaders=args.shaders, **policy_for(scene))
        model = " (CPU model of the shaders in use)" if _reference_runs_glsl(args.shaders) else ""
        print(f"{args.scene}: {gl.backend} ({gl.renderer}) vs reference{model}")
    print(result.summary())
    if diff_path is not None:
        save_image(diff_path, result.diff_image)
        print(f"diff image: {diff_path}")
    if not result:
        where = ("the diff image shows where" if diff_path is not None
                 else "rerun with --diff PNG for an image of where")
        print(f"The GL image and the reference disagree: {where}.", file=sys.stderr)
        return 1
    return 0


_PNG_COLOUR_TYPES = {0: "greyscale", 2: "RGB", 3: "palette", 4: "greyscale with alpha", 6: "RGBA"}


def _png_header(f) -> tuple | None:
    """(bit depth, colour type) from a PNG's IHDR, or None for another format. Pillow reads a
    16-bit colour PNG as 8-bit RGB(A) without saying so; the header does."""
    head = f.read(26)
    f.seek(0)
    if len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return head[24], head[25]
    return None


def load_compare_image(path) -> tuple:
    """``glpipe compare``'s reading of one image: (kind, array, what), kind "colour" with an
    (H, W, 4) uint8 RGBA array (an image without alpha has 255), or "depth" with the (H, W)
    integer values of a 16-bit greyscale image (``Frame.save(path, "depth")``, ``render
    --passes depth``), kept at 16 bits; what says which in words, for messages. An image of
    more than 8 bits a channel that is not greyscale (a 16-bit RGB PNG) is refused: Pillow
    would cut it to 8 bits."""
    from PIL import Image
    try:
        # a FIFO (`compare <(cmd) b.png`) would block Pillow forever: refused unopened
        with open_input(path, "image file") as f:
            header = _png_header(f)
            if header is not None and header[0] == 16 and header[1] != 0:
                raise GlpipeError(f"{path}: a 16-bit {_PNG_COLOUR_TYPES.get(header[1], 'colour')} PNG, which "
                                  "glpipe compare cannot read at 16 bits (Pillow cuts it to 8); convert both "
                                  "images to 8 bits, or compare 16-bit greyscale (depth) PNGs")
            with Image.open(f) as im:
                mode = im.mode
                if mode.startswith("I;16") or mode == "I":
                    q = np.asarray(im).astype(np.int32)
                    if q.size and (q.min() < 0 or q.max() > 65535):
                        raise GlpipeError(f"{path}: a {mode} image with values outside 0..65535, neither "
                                          "colour nor a 16-bit depth PNG; compare 8-bit colour images or "
                                          "16-bit depth PNGs")
                    return "depth", q, "a 16-bit greyscale (depth) image"
                if mode == "F":
                    raise GlpipeError(f"{path}: a floating-point image (mode F), which glpipe compare does "
                                      "not read; compare 8-bit colour images or 16-bit depth PNGs "
                                      "(Frame.save(path, 'depth'))")
                alpha = "A" in mode or "transparency" in im.info
                return "colour", np.asarray(im.convert("RGBA")), \
                    f"an 8-bit colour image ({mode}{'' if alpha else ', no alpha'})"
    except Image.DecompressionBombError as e:   # the header claims a size no one can decode
        raise GlpipeError(f"{path}: refusing to decode it: {e}; compare smaller images "
                          "(or crops)") from None
    except OSError as e:  # PIL.UnidentifiedImageError is an OSError
        raise GlpipeError(f"{path}: cannot read the image ({image_read_problem(path, e)})") from None


def cmd_compare(args) -> int:
    from glpipe.testing.comparison import SizeMismatch, compare_arrays, compare_depth

    if args.diff is not None:
        refuse_inputs([check_output(args.diff)], [args.a, args.b], what="diff image")
        image_format(args.diff)
    (kind_a, a, what_a), (kind_b, b, what_b) = load_compare_image(args.a), load_compare_image(args.b)
    if kind_a != kind_b:
        raise GlpipeError(f"{args.a} is {what_a} and {args.b} {what_b}: compare images of one kind, two "
                          "colour images (render -o OUT.png) or two 16-bit depth PNGs (render --passes "
                          "depth writes OUT.depth.png)")
    try:
        if kind_a == "depth":
            result = compare_depth(a, b)
        else:
            result = compare_arrays(a, b, color_tolerance=args.tolerance)
    except SizeMismatch as e:
        raise GlpipeError(f"{args.a} vs {args.b}: images differ in size: {e.sizes}; "
                          "render both at the same --size") from None
    print(result.summary())
    if args.diff:
        save_image(Path(args.diff), result.diff_image)
        print(f"diff image: {args.diff}")
    return 0 if result else 1


def cmd_info(args) -> int:
    import glpipe
    from glpipe.gl.context import get_context
    gl = get_context(args.backend if args.backend != "gl" else None)
    print(f"glpipe:   {glpipe.__version__}")
    print(f"backend:  {gl.backend}" + (f" (EGL device {gl.device})" if gl.device is not None else ""))
    for name, why in gl.fallback:      # the fallback chain's skipped steps: never silent
        print(f"fallback: {name} failed: {why}")
    print(f"renderer: {gl.renderer}")
    print(f"version:  {gl.version}")
    print(f"vendor:   {gl.ctx.info['GL_VENDOR']}")
    print(f"max framebuffer size: {gl.max_size}")
    return 0


def cmd_shaders_export(args) -> int:
    from glpipe.gl.shaders import packaged_shader_dir
    src = packaged_shader_dir()
    dst = Path(args.directory)
    if dst.exists() and dst.resolve() == src.resolve():
        raise UsageError(f"{dst.resolve()} is the shipped shader folder itself; export into "
                         "another folder and edit the copies there")
    dst.mkdir(parents=True, exist_ok=True)
    copied = []
    for f in sorted(src.iterdir()):
        if f.suffix in (".glsl", ".vert", ".frag"):
            target = dst / f.name
            if target.exists() and not args.force:
                print(f"skip {target} (exists; --force overwrites)")
                continue
            copy_file(f, target)
            copied.append(target.name)
    print(f"copied {len(copied)} shader files to {dst}; use them with --shaders {dst} "
          f"or GLPIPE_SHADERS={dst}")
    return 0


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # one line, like glpipe's other errors (argparse would print the usage first)
        m = re.match(r"argument (--[-\w]+): expected one argument$", message)
        if m and m.group(1) in camera_options.NUMBER_OPTIONS:
            # `--eye -1,2,3`: argparse takes a value starting with "-" for an option
            message += f"; a negative number needs the = form, like {m.group(1)}=-1,2,3"
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help lists the options)\n")

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        # a parser with commands leaves the check to the command's parser, whose error
        # names it ("glpipe render: error: ..."); glpipe's own options are flags
        commands = any(isinstance(a, argparse._SubParsersAction) for a in self._actions)
        for token in () if commands else args:
            if token == "--":          # what follows is positional
                break
            option = _dash_dash_value(token)
            if option:
                # Python 3.11's argparse drops a "--" value (the option then gets [] or
                # nothing, which crashed or was taken as a value): a usage error, for
                # every option of every command
                action = self._option_string_actions.get(option)
                if action is not None and action.nargs == 0:
                    self.error(f"argument {option}: takes no value, got '--'; write {option} alone")
                self.error(f"argument {option}: '--' is not a value glpipe can take here "
                           f"(argparse drops it); give {option} a real value")
        return super().parse_known_args(args, namespace)


def _dash_dash_value(token) -> str | None:
    """The option of ``--OPTION=--``, ``-o=--`` or ``-o--``; else None."""
    if not isinstance(token, str) or not token.startswith("-") or token in ("-", "--"):
        return None
    if "=" in token:
        option, _, value = token.partition("=")
        return option if value == "--" and option not in ("", "-") else None
    if not token.startswith("--") and len(token) == 4 and token.endswith("--"):
        return token[:2]                           # -o-- : -o with the value "--"
    return None


GL_CHOICES = ["gl", "egl", "egl-surfaceless", "osmesa"]
GL_HELP = ("the GL library: gl ($GLPIPE_BACKEND, else the first that works of an EGL device, EGL "
           "surfaceless and OSMesa), egl, egl-surfaceless or osmesa; all run Mesa's llvmpipe where "
           "there is no GPU")
SCENE_HELP = "a TOML scene file (docs/scene-format.md lists every key)"
SIZE_HELP = "image size in pixels, width x height (default: the scene's width and height)"


def cmd_shader_test(args) -> int:
    from glpipe.testing import shader_test as st
    paths = st.collect(args.paths)
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UsageError(f"shader-test: no such file: {missing[0]}")
    if not paths:
        raise UsageError(f"shader-test: no .shader_test files under {' '.join(args.paths)}")
    results, bad = [], 0
    for path in paths:
        c = st.run(path, args.backend)
        results.append(c)
        for r in c.results:
            print(f"{r.status} [{r.backend}] {path}" + (f": {r.reason}" if r.reason and r.status != st.PASS else ""))
            bad += r.status == st.FAIL
        if c.equal is not None:
            print(f"{'SAME' if c.equal else 'DIFFER'} [model == driver] {path}"
                  + (f": first difference at {c.first_difference}" if not c.equal else ""))
            bad += not c.equal
    if args.junit:
        st.junit(results, args.junit)
    counts = {}
    for c in results:
        for r in c.results:
            counts[(r.backend, r.status)] = counts.get((r.backend, r.status), 0) + 1
    summary = "; ".join(f"{b}: " + ", ".join(f"{counts.get((b, s), 0)} {s.lower()}" for s in (st.PASS, st.FAIL, st.SKIP))
                        for b in (("gl", "reference") if args.backend == "both" else (args.backend,)))
    print(f"{len(results)} tests; {summary}")
    return 1 if bad else 0


def build_parser() -> argparse.ArgumentParser:
    import glpipe
    p = _Parser(prog="glpipe", description=DESCRIPTION, epilog=EPILOG)
    p.add_argument("--version", action="version", version=f"glpipe {glpipe.__version__}",
                   help="print glpipe's version and exit")
    debug_help = "on an error, print the Python traceback too (for bug reports)"
    # default SUPPRESS: a subcommand's default must not reset `glpipe --debug render ...`
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    debug = _Parser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, **kw):
        return sub.add_parser(name, parents=[debug], **kw)

    def shaders_opt(sp):
        sp.add_argument("--shaders", metavar="DIR", help="use the GLSL files in DIR (default: "
                        "$GLPIPE_SHADERS or the shipped ones); the reference then runs their CPU model")

    r = add("render", help="render a scene file (or a mesh file) to a PNG",
            description="Render a scene file to a PNG; or a mesh file (.obj, .ply, .stl, .off, .glb, "
                        ".gltf) on its own, framed by a default camera and light, with its materials.")
    r.add_argument("scene", help=SCENE_HELP + ", or a mesh file: .obj, or .ply/.stl/.off/.glb/.gltf "
                   "(those need pip install 'glpipe[formats]')")
    r.add_argument("-o", "--output", required=True, type=output_file, metavar="PNG",
                   help="the PNG to write")
    r.add_argument("--backend", default="gl", choices=GL_CHOICES + ["reference"],
                   help=GL_HELP + "; or reference, the NumPy renderer")
    r.add_argument("--size", type=_size, metavar="WxH", help=SIZE_HELP)
    r.add_argument("--samples", type=int, choices=[1, 2, 4], help=SAMPLES_HELP)
    r.add_argument("--msaa-depth", choices=["center", "nearest", "sample0"], default="center",
                   help="with --samples 2 or 4, what the depth holds: center (default) the pixel centre's, "
                        "where the passes are; nearest the nearest of the pixel's samples; sample0 sample 0's "
                        "(a depth blit's, pyrender's)")
    r.add_argument("--passes", type=_passes, metavar="LIST",
                   help="also write these, comma-separated, beside the image (out.png -> out.<name>.npy): "
                        "object_id, face_id, normal, texcoord; depth writes the window depth (pseudodepth "
                        "in [0, 1], 1 where empty; not distances) as out.depth.png (16-bit) and "
                        "out.depth.npy; linear_depth writes out.linear_depth.npy, float32 planar depth "
                        "(distance along the optical axis) in scene units, the far plane where empty")
    shaders_opt(r)
    camera_options.add_options(r)
    r.set_defaults(func=cmd_render)

    c = add("check", help="render with GL and the reference and compare pixel by pixel",
            description="Render a scene (or a mesh file on its own, framed as render frames it) with "
                        "GL and with the reference and compare them; exit 1 when they disagree.")
    c.add_argument("scene", help=SCENE_HELP + ", or a mesh file (as render takes it)")
    c.add_argument("--size", type=_size, metavar="WxH", help=SIZE_HELP)
    c.add_argument("--samples", type=int, choices=[1, 2, 4], help=SAMPLES_HELP)
    c.add_argument("--diff", metavar="PNG", type=output_file,
                   help="write the diff image there (none is written without it)")
    c.add_argument("--backend", "--gl-backend", dest="gl_backend", default="gl", choices=GL_CHOICES,
                   help=GL_HELP + " (--gl-backend is the old name)")
    c.add_argument("--mode", choices=["exact", "conformance"], default=None,
                   help="exact: pixel for pixel against the reference (the default on the llvmpipe it "
                        "reproduces); conformance: every pixel within what the GL specification allows "
                        "(the default on any other renderer; multisampled and single-sample)")
    c.add_argument("--subpixel-bits", type=int, metavar="N", default=None,
                   help="conformance mode: the GL_SUBPIXEL_BITS to allow for (default: the driver's own; "
                        "at least 4, the GL minimum)")
    shaders_opt(c)
    camera_options.add_options(c)
    c.set_defaults(func=cmd_check)

    m = add("compare", help="compare two images pixel by pixel",
            description="Compare two images pixel by pixel, alpha included; exit 1 when they differ. "
                        "16-bit greyscale PNGs (render --passes depth) are compared as depth, at 16 bits.")
    m.add_argument("a", metavar="A", help="the first image (PNG or any format Pillow reads)")
    m.add_argument("b", metavar="B", help="the second image, the same size as A")
    m.add_argument("--diff", metavar="PNG", type=output_file, help="where to write the diff image")
    m.add_argument("--tolerance", type=_tolerance, default=1, metavar="N",
                   help="per-channel tolerance (R, G, B and alpha) in 8-bit steps, 0 to 255 (default: 1); "
                        "depth PNGs: one step of 1/65535")
    m.set_defaults(func=cmd_compare)

    g = add("gallery", help="render every example with both backends, diffs and index.html",
            description="Render scenes with GL and the reference, write their diffs, "
                        "results.json and index.html.")
    g.add_argument("scenes", nargs="*", metavar="SCENE", help="scene files (default: the shipped examples)")
    g.add_argument("-o", "--output", default="out/gallery", type=output_dir, metavar="DIR",
                   help="the folder to write into (default: out/gallery)")
    g.add_argument("--size", type=_size, metavar="WxH", help=SIZE_HELP)
    g.add_argument("--backend", "--gl-backend", dest="gl_backend", default="gl", choices=GL_CHOICES,
                   help=GL_HELP + " (--gl-backend is the old name)")
    g.add_argument("-j", "--jobs", type=_jobs, metavar="N",
                   help="worker processes, one GL context each (default: one per core)")
    shaders_opt(g)
    g.set_defaults(func=gallery.cmd_gallery)

    batch.add_parser(sub, _size, shaders_opt, parents=[debug], output_dir=output_dir, jobs_type=_jobs)
    watch.add_parser(sub, _size, shaders_opt, parents=[debug], output_file=output_file)
    probe.add_parser(sub, _size, parents=[debug], output_file=output_file)

    i = add("info", help="print glpipe's version and the GL backend, renderer and version",
            description="Print glpipe's version and the GL backend, renderer and version in use.")
    i.add_argument("--backend", default="gl", choices=GL_CHOICES, help=GL_HELP)
    i.set_defaults(func=cmd_info)

    doctor.add_parser(sub, parents=[debug])

    t = add("shader-test", help="run piglit .shader_test files on GL and on the reference's CPU model",
            description="Run piglit's shader_runner tests (.shader_test files, or folders of them) on the "
                        "GL driver and through the reference (the CPU model of the test's shaders); print "
                        "PASS/FAIL/SKIP per test and backend and, with both, whether the model's pixels "
                        "equal the driver's. Exit 1 when a test fails or the two differ.")
    t.add_argument("paths", nargs="+", metavar="FILE|DIR", help=".shader_test files or folders of them")
    t.add_argument("--backend", default="both", choices=["gl", "reference", "both"],
                   help="gl: the driver; reference: the CPU model; both (default): both, compared")
    t.add_argument("--junit", metavar="XML", type=output_file, help="also write a JUnit XML report here")
    t.set_defaults(func=cmd_shader_test)

    s = add("shaders", help="shader files", description="Shader files.")
    ssub = s.add_subparsers(dest="shaders_command", required=True, metavar="ACTION")
    e = ssub.add_parser("export", parents=[debug], help="copy the shipped shaders to DIR to edit them",
                        description="Copy the shipped shaders into DIR to edit them; use them "
                                    "with --shaders DIR.")
    e.add_argument("directory", metavar="DIR", type=output_dir, help="the folder to copy them into")
    e.add_argument("--force", action="store_true", help="overwrite files already in DIR")
    e.set_defaults(func=cmd_shaders_export)
    return p


def _backends_from_environment(args) -> None:
    """$GLPIPE_BACKEND=reference: what `gl` means for render, watch and batch (the
    reference); a usage error where a GL library is needed (check, gallery, info)."""
    env = os.environ.get("GLPIPE_BACKEND", "").strip().lower()
    if env != "reference":
        return
    cmd = args.command
    if cmd in ("render", "watch") and args.backend == "gl":
        args.backend = "reference"
        return
    if cmd == "batch" and args.backend == "gl" and args.gl_backend == "gl":
        args.backend = "reference"
        return
    needs_gl = {"check": lambda: args.gl_backend, "gallery": lambda: args.gl_backend,
                "info": lambda: args.backend,
                "batch": lambda: args.gl_backend if args.backend == "both" else None}
    if cmd in needs_gl and needs_gl[cmd]() == "gl":
        raise UsageError(f"GLPIPE_BACKEND=reference names no GL library, and glpipe {cmd} needs one "
                         "(it compares GL with the reference); set GLPIPE_BACKEND to egl or osmesa, "
                         "or unset it")


def _os_error_message(e: OSError) -> str:
    """One line for an OSError that escaped: the path, what the system said, what to do."""
    name = e.filename or ""
    what = e.strerror or str(e)
    folder = Path(name).parent if name else None
    if isinstance(e, PermissionError) or e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        # named by its folder: the file may be a temporary name the write started with
        return (f"cannot create files in {folder} ({what}); choose an output folder you can "
                "write to" if name else f"{what}; choose an output folder you can write to")
    if isinstance(e, (FileExistsError, NotADirectoryError)) and name:
        return f"{name} is a file where a folder is needed ({what}); choose another output path"
    if e.errno == errno.ENOSPC:
        return f"no space left on the device holding {folder or name}; free some space or write elsewhere"
    return f"{name}: {what}" if name else what


def _error(message: str, debug: bool) -> None:
    progress.end_line()
    if debug:
        import traceback
        traceback.print_exc()
    print(f"glpipe: error: {message}", file=sys.stderr)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    debug = getattr(args, "debug", False)
    try:
        _backends_from_environment(args)
        rc = args.func(args)
        sys.stdout.flush()      # a closed pipe shows here, inside the handlers below
        return rc
    except UsageError as e:
        _error(str(e), debug)
        return 2
    except GlpipeError as e:
        _error(str(e), debug)
        return 1
    except KeyboardInterrupt:
        _error("interrupted", debug)
        return 130
    except BrokenPipeError:
        # the reader went away (`glpipe info | head -1`): as the Python docs advise, send the
        # rest of stdout to devnull so the interpreter's own flush at exit cannot fail
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):    # stdout is no real file (tests)
            pass
        return 1
    except MemoryError as e:
        size = getattr(args, "size", None)
        asked = f" at {size[0]}x{size[1]}" if size else ""
        _error(f"out of memory{asked}; render at a smaller --size, use smaller textures or "
               f"meshes, or give the process more memory ({type(e).__name__})", debug)
        return 1
    except OSError as e:
        _error(_os_error_message(e), debug)
        return 1
    except Exception as e:      # a bug in glpipe: still one line, the traceback with --debug
        _error(f"unexpected {type(e).__name__}: {abbreviate(e, 200)}; this is a bug in "
               "glpipe: rerun with --debug and report the traceback", debug)
        return 1


if __name__ == "__main__":
    sys.exit(main())
