"""Golden-image regression checks: the logic behind glpipe's pytest plugin, without pytest.

A check renders a scene with a GL backend and compares it with a golden PNG (and, with
``depth=True``, a golden ``.depth.npy``); by default it also renders the scene with the
NumPy reference and checks GL against it with the project's policy
(``glpipe.testing.comparison.policy_for``), so a golden can never silently absorb a driver bug.

The golden comparison's policy, per call or from ``[tool.glpipe]`` in the rootdir's
pyproject.toml (a call's argument wins, then the file, then the default):

* ``color_tolerance``: per channel, in 8-bit steps (default: the scene's
  ``policy_for`` tolerance, 1, or 2 for a linearly filtered image texture);
* ``pixels``: how many pixels may break the policy (default 0);
* ``position_tolerance`` N: a pixel passes when a pixel within +-N (x and y) in the other
  image matches it within the colour tolerance; checked both ways, golden -> actual and
  actual -> golden, so a feature present in only one image fails (default 0);
* ``depth_tolerance``: absolute, on the window depth (default one unit of 2^-24);
* ``flip``: a threshold on NVIDIA FLIP's mean error (the ``flip-evaluator`` package,
  ``pip install 'glpipe[flip]'``); when set, it replaces the colour/pixels/position test;
* ``mode``: ``"exact"`` or ``"conformance"`` (default: ``glpipe.testing.conformance.default_mode``
  of the GL frame: exact on the llvmpipe the reference reproduces, conformance elsewhere);
* ``subpixel_bits``: conformance mode's GL_SUBPIXEL_BITS (default: the GL driver's own,
  ``Frame.subpixel_bits``; at least 4).

Modes. ``exact``: the GL frame is compared with the reference (``policy_for``) and with the
golden. ``conformance`` (one golden for every driver): the GL frame must lie, pixel by pixel,
within the set the GL specification allows for the scene (``glpipe.reference.conformance``),
and the golden is the reference's image: the reference's render is compared with the golden
under the same policy (it guards the scene and the reference), and ``--glpipe-update``
writes the reference's image, never a driver's. The reference's image is what exact mode's
GL frame matches on llvmpipe, so one set of goldens serves both modes and every driver.

Everything written is written atomically (``glpipe.formats.files``: a unique temporary
file in the same directory, then ``os.replace``), so an interrupted run never leaves a
truncated golden. In the results folder glpipe keeps a manifest of the files it made and
deletes only those; it refuses a folder that is neither empty nor its own.
"""
from __future__ import annotations

import contextlib
import difflib
import hashlib
import html
import io
import json
import os
import re
import shlex
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from glpipe.testing.comparison import DEPTH_TOLERANCE, compare_arrays, compare_frames, policy_for
from glpipe.errors import GlpipeError
from glpipe.formats import files
from glpipe.formats.inputs import exists, image_read_problem, open_input, read_text

REPORT_NAME = "glpipe-report.html"
MARKER = ".glpipe-results"          # the manifest: the files glpipe made in a results folder
FIGURES = "figures.json"
UPDATES = "_updates"
UPDATE_OPTION = "--glpipe-update"

# [tool.glpipe] keys and their types
CONFIG_KEYS = {"color_tolerance": int, "pixels": int, "position_tolerance": int,
               "depth_tolerance": float, "flip": float, "mode": str, "subpixel_bits": int}


# ---------------------------------------------------------------------------------------
# configuration

def validate_policy(values: dict, where: str) -> dict:
    """Check a policy table (``[tool.glpipe]`` or a call's arguments); None means unset."""
    out = {}
    for key, value in values.items():
        if key not in CONFIG_KEYS:
            close = difflib.get_close_matches(key, CONFIG_KEYS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(CONFIG_KEYS)}"
            raise GlpipeError(f"{where}: unknown key {key!r}{hint}")
        if value is None:
            continue
        kind = CONFIG_KEYS[key]
        if kind is str:
            from glpipe.testing.conformance import MODES
            if not isinstance(value, str) or value not in MODES:
                raise GlpipeError(f"{where}: {key} must be one of {', '.join(repr(m) for m in MODES)}, "
                                  f"got {value!r}")
            out[key] = value
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                kind is int and not float(value).is_integer()):
            raise GlpipeError(f"{where}: {key} must be {'an integer' if kind is int else 'a number'}, "
                              f"got {value!r}")
        if not np.isfinite(value) or value < 0:
            raise GlpipeError(f"{where}: {key} must be >= 0, got {value!r}")
        if key == "subpixel_bits" and value < 4:
            raise GlpipeError(f"{where}: subpixel_bits is a GL_SUBPIXEL_BITS, at least 4 (the GL minimum); "
                              f"got {value!r}")
        if key == "flip" and not 0 < value <= 1:
            raise GlpipeError(f"{where}: flip is a threshold on the mean FLIP error, in (0, 1]; got {value!r}")
        out[key] = kind(value)
    return out


def load_config(rootdir) -> dict:
    """The ``[tool.glpipe]`` table of ``rootdir/pyproject.toml``, validated ({} if none)."""
    path = Path(rootdir) / "pyproject.toml"
    if not exists(path):
        return {}
    try:
        with open_input(path, "project file (pyproject.toml)") as f:    # not a FIFO
            doc = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise GlpipeError(f"{path}: invalid TOML: {e}") from None
    table = doc.get("tool", {}).get("glpipe", {})
    if not isinstance(table, dict):
        raise GlpipeError(f"{path}: [tool.glpipe] must be a table")
    return validate_policy(table, f"{path}: [tool.glpipe]")


# ---------------------------------------------------------------------------------------
# names

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _short_hash(text: str, n: int = 8) -> str:
    return hashlib.sha1(text.encode("utf-8", "surrogateescape")).hexdigest()[:n]


def sanitize(text: str, limit: int = 120) -> str:
    """A file-name-safe version of ``text``; a short hash is appended when anything was lost."""
    clean = _UNSAFE.sub("_", text).strip("._") or "_"
    if len(clean) > limit:
        clean = clean[:limit]
    if clean != text:
        clean = f"{clean}-{_short_hash(text, 6)}"
    return clean


def default_name(nodeid: str) -> str:
    """The golden's name for a test: ``test_x``, ``TestA.test_x``, ``test_x-param`` ..."""
    parts = nodeid.split("::")[1:] or [nodeid]
    base = ".".join(parts)
    m = re.fullmatch(r"(.*?)\[(.*)\]", base, re.S)
    if not m:
        return sanitize(base)
    func, param = m.groups()
    return f"{sanitize(func)}-{sanitize(param)}"


def golden_paths(golden_dir: Path, name: str) -> tuple[Path, Path]:
    """(<golden_dir>/<name>.png, <golden_dir>/<name>.depth.npy); ``name`` may hold sub-folders."""
    if name.endswith(".png"):
        name = name[:-4]
    rel = Path(name)
    if not name or rel.is_absolute() or ".." in rel.parts:
        raise GlpipeError(f"golden name {name!r} must be a relative path without '..'")
    parent = golden_dir / rel.parent
    return parent / f"{rel.name}.png", parent / f"{rel.name}.depth.npy"


def update_command(nodeid: str, rootdir: Path, invocation_dir: Path) -> str:
    cmd = f"pytest {shlex.quote(nodeid)} {UPDATE_OPTION}"
    if Path(invocation_dir).resolve() != Path(rootdir).resolve():
        cmd = f"cd {shlex.quote(str(rootdir))} && {cmd}"
    return cmd


# ---------------------------------------------------------------------------------------
# atomic files

def _write_all(f, data: bytes) -> None:
    f.write(data)


remove_stale_temps = files.remove_stale_temps


def write_atomic(path, data: bytes, writer=None) -> Path:
    """Write ``data`` to ``path`` through ``glpipe.formats.files.write_bytes`` (a unique
    temporary file in the same folder, fsync, one rename).

    ``writer(file, data)`` does the writing (a test seam). If it raises, the temporary file
    is removed and ``path`` is left as it was; if the process is killed, the old ``path``
    is intact and the next write removes the dead process's temporary file.
    """
    return files.write_bytes(path, data, writer=writer or _write_all)


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an (H, W, 3|4) uint8 image as PNG in memory (so a crash while encoding writes nothing)."""
    return files.encode_image(image, "PNG")


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def save_png(path, image, writer=None) -> Path:
    return write_atomic(path, png_bytes(image), writer)


def save_npy(path, array, writer=None) -> Path:
    return write_atomic(path, npy_bytes(array), writer)


def load_png(path) -> np.ndarray:
    """A golden PNG as (H, W, 3) uint8."""
    from PIL import Image
    try:
        with open_input(path, "golden image") as f, Image.open(f) as im:   # not a FIFO
            return np.asarray(im.convert("RGB"))
    except OSError as e:
        raise GlpipeError(f"{path}: cannot read the golden image ({image_read_problem(path, e)}); "
                          f"delete it and run with {UPDATE_OPTION}") from None


def load_npy(path) -> np.ndarray:
    try:
        with open_input(path, "golden depth") as f:                    # not a FIFO
            return np.load(f, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise GlpipeError(f"{path}: cannot read the golden depth ({e}); delete it and run with "
                          f"{UPDATE_OPTION}") from None


# ---------------------------------------------------------------------------------------
# comparisons

def _residual(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """Per pixel of ``a``: the smallest largest-channel difference to a pixel of ``b``
    within +-n in x and y. One whole-image operation per offset, no loop over pixels."""
    h, w = a.shape[:2]
    ai = a.astype(np.int16)
    if n == 0:
        return np.abs(ai - b.astype(np.int16)).max(axis=2)
    pad = np.pad(b.astype(np.int16), ((n, n), (n, n), (0, 0)), constant_values=-1024)  # never matches
    best = np.full((h, w), np.iinfo(np.int16).max, np.int16)
    for dy in range(-n, n + 1):
        for dx in range(-n, n + 1):
            shifted = pad[n + dy:n + dy + h, n + dx:n + dx + w]
            np.minimum(best, np.abs(ai - shifted).max(axis=2), out=best)
    return best


def _flip_module():
    try:
        import flip_evaluator
    except ImportError:
        raise GlpipeError("flip: the perceptual metric needs NVIDIA FLIP, which is not installed: "
                          "pip install flip-evaluator (or pip install 'glpipe[flip]')") from None
    return flip_evaluator


def flip_error(actual: np.ndarray, golden: np.ndarray) -> tuple[float, np.ndarray]:
    """(mean LDR-FLIP error, (H, W, 3) uint8 magma error map), the golden as reference."""
    flip = _flip_module()
    ref = np.ascontiguousarray(golden[..., :3], dtype=np.float32) / 255.0
    test = np.ascontiguousarray(actual[..., :3], dtype=np.float32) / 255.0
    emap, mean, _params = flip.evaluate(ref, test, "LDR")
    emap = np.clip(np.asarray(emap, dtype=np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if emap.ndim == 2 or emap.shape[2] == 1:
        emap = np.repeat(emap.reshape(emap.shape[0], emap.shape[1], 1), 3, axis=2)
    return float(mean), emap


@dataclass
class ImageComparison:
    """A rendered image against its golden. ``failing``: pixels that break the policy;
    ``max_diff`` (8-bit steps) at ``max_diff_at`` (x, y, row 0 = top) is the largest
    difference left after the position tolerance (the plain difference when N = 0)."""

    ok: bool
    width: int
    height: int
    failing: int
    max_diff: int
    max_diff_at: tuple
    exact_fraction: float
    policy: dict
    diff_image: np.ndarray = field(repr=False)
    mismatch: np.ndarray = field(repr=False)
    flip_mean: float | None = None
    flip_image: np.ndarray | None = field(default=None, repr=False)

    def __bool__(self) -> bool:
        return self.ok

    def summary(self) -> str:
        p = self.policy
        where = f"at (x={self.max_diff_at[0]}, y={self.max_diff_at[1]})"
        if p.get("flip") is not None:
            return (f"mean FLIP error {self.flip_mean:.4g} (allowed {p['flip']:.4g}); "
                    f"max difference {self.max_diff}/255 {where}")
        shift = f" within +-{p['position_tolerance']} px" if p["position_tolerance"] else ""
        return (f"{self.failing} pixels differ by more than {p['color_tolerance']}/255{shift} "
                f"(allowed {p['pixels']}); max difference {self.max_diff}/255 {where}")

    def figures(self) -> dict:
        return {"ok": self.ok, "width": self.width, "height": self.height, "failing_pixels": self.failing,
                "max_diff": self.max_diff, "max_diff_at": list(self.max_diff_at),
                "exact_fraction": self.exact_fraction, "flip_mean": self.flip_mean, **self.policy}


def compare_images(actual: np.ndarray, golden: np.ndarray, color_tolerance: int = 1, pixels: int = 0,
                   position_tolerance: int = 0, flip: float | None = None) -> ImageComparison:
    """Compare a rendered (H, W, 3|4) uint8 image with its golden (RGB only)."""
    a = np.asarray(actual)[..., :3]
    g = np.asarray(golden)[..., :3]
    if a.shape != g.shape:
        raise ValueError(f"the golden is {g.shape[1]}x{g.shape[0]}, the render {a.shape[1]}x{a.shape[0]}")
    h, w = a.shape[:2]
    n = int(position_tolerance)
    # both ways: every pixel of the render must find a match in the golden, and vice versa
    residual = np.maximum(_residual(a, g, n), _residual(g, a, n))
    mismatch = residual > color_tolerance
    failing = int(mismatch.sum())
    y, x = np.unravel_index(int(np.argmax(residual)), (h, w))
    policy = {"color_tolerance": int(color_tolerance), "pixels": int(pixels), "position_tolerance": n,
              "flip": flip}
    flip_mean = flip_image = None
    if flip is not None:
        flip_mean, flip_image = flip_error(a, g)
        ok = flip_mean <= flip
    else:
        ok = failing <= pixels
    heat = compare_arrays(a, g, color_tolerance=color_tolerance).diff_image
    return ImageComparison(ok, w, h, failing, int(residual.max()), (int(x), int(y)),
                           float(np.mean(np.all(a == g, axis=2))), policy, heat, mismatch,
                           flip_mean, flip_image)


@dataclass
class DepthComparison:
    ok: bool
    failing: int
    max_diff: float
    max_diff_at: tuple
    tolerance: float
    pixels: int
    diff_image: np.ndarray = field(repr=False)

    def summary(self) -> str:
        unit = (1 << 24) - 1
        return (f"{self.failing} pixels differ in depth by more than {self.tolerance:.3g} "
                f"(allowed {self.pixels}); max difference {self.max_diff:.3g} "
                f"({self.max_diff * unit:.1f} units of 2^-24) at (x={self.max_diff_at[0]}, "
                f"y={self.max_diff_at[1]})")

    def figures(self) -> dict:
        return {"ok": self.ok, "failing_pixels": self.failing, "max_depth_diff": self.max_diff,
                "max_diff_at": list(self.max_diff_at), "depth_tolerance": self.tolerance,
                "pixels": self.pixels}


def depth_view(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """A depth buffer as a grey image: near bright, far dark, empty (1.0) black."""
    d = np.asarray(depth, np.float64)
    t = np.clip((hi - d) / max(hi - lo, 1e-12), 0, 1)
    grey = (40 + 215 * t).astype(np.uint8)
    grey[d >= 1.0] = 0
    return np.repeat(grey[..., None], 3, axis=2)


def compare_depth(actual: np.ndarray, golden: np.ndarray, tolerance: float = DEPTH_TOLERANCE,
                  pixels: int = 0) -> DepthComparison:
    a = np.asarray(actual, np.float64)
    g = np.asarray(golden, np.float64)
    if a.shape != g.shape:
        raise ValueError(f"the golden depth is {g.shape[1]}x{g.shape[0]}, the render {a.shape[1]}x{a.shape[0]}")
    dd = np.abs(a - g)
    dd[np.isnan(dd)] = np.inf
    over = dd > tolerance
    y, x = np.unravel_index(int(np.argmax(dd)), dd.shape)
    # heatmap: the actual depth dimmed, red where over the tolerance (brighter = further over)
    covered = a[a < 1.0]
    lo, hi = (float(covered.min()), float(covered.max())) if covered.size else (0.0, 1.0)
    img = (depth_view(a, lo, hi) // 4).astype(np.uint8)
    ratio = np.log2(np.maximum(dd[over] / max(tolerance, 1e-12), 1.0))
    img[over] = np.stack([np.clip(96 + ratio * 16, 96, 255).astype(np.uint8),
                          np.zeros(ratio.shape, np.uint8), np.zeros(ratio.shape, np.uint8)], axis=1)
    failing = int(over.sum())
    return DepthComparison(failing <= pixels, failing, float(dd.max()) if dd.size else 0.0,
                           (int(x), int(y)), float(tolerance), int(pixels), img)


# ---------------------------------------------------------------------------------------
# one check

@dataclass
class CheckContext:
    """Where a check runs: supplied by the pytest plugin (or anything else)."""

    nodeid: str
    test_dir: Path              # scene paths and the default golden folder are relative to it
    golden_dir: Path
    results_dir: Path           # the run's results directory (the report lives here)
    worker: str                 # "main", or the xdist worker id: its own subdirectory
    rootdir: Path
    invocation_dir: Path
    update: bool = False
    config: dict = field(default_factory=dict)   # [tool.glpipe]

    @property
    def report_path(self) -> Path:
        return self.results_dir / REPORT_NAME


@dataclass
class CheckResult:
    ok: bool
    message: str = ""
    updated: list = field(default_factory=list)       # [{"path", "action", "summary"}]
    record_dir: Path | None = None


def _rel(path: Path, base: Path) -> str:
    try:
        return str(Path(path).relative_to(base))
    except ValueError:
        return str(path)


def run_check(ctx: CheckContext, scene_or_path, size=None, name=None, backend="gl",
              color_tolerance=None, pixels=None, position_tolerance=None, depth=False,
              depth_tolerance=None, reference=True, flip=None, mode=None,
              subpixel_bits=None) -> CheckResult:
    """Render, compare with the golden(s) and the reference, update or record failures
    (``mode``: see the module's docstring)."""
    import glpipe
    from glpipe.scene.model import Scene

    if isinstance(scene_or_path, Scene):
        scene = scene_or_path
    else:
        p = Path(scene_or_path)
        scene = glpipe.load_scene(p if p.is_absolute() else ctx.test_dir / p)
    if size is None:
        w, h = scene.width, scene.height
    else:
        try:
            if isinstance(size, (str, bytes)):
                raise TypeError
            w, h = (int(v) for v in size)
        except (TypeError, ValueError):
            raise GlpipeError(f"size must be (width, height), got {size!r}") from None

    call = validate_policy({"color_tolerance": color_tolerance, "pixels": pixels,
                            "position_tolerance": position_tolerance, "depth_tolerance": depth_tolerance,
                            "flip": flip, "mode": mode, "subpixel_bits": subpixel_bits},
                           "render_regression.check()")
    policy = {"color_tolerance": policy_for(scene)["color_tolerance"], "pixels": 0,
              "position_tolerance": 0, "depth_tolerance": DEPTH_TOLERANCE, "flip": None}
    policy.update(ctx.config)
    policy.update(call)

    name = name if name is not None else default_name(ctx.nodeid)
    png_path, npy_path = golden_paths(ctx.golden_dir, name)
    frame = glpipe.render(scene, w, h, backend=backend)
    mode = _resolve_mode(policy.get("mode"), frame, backend, reference)
    ref = glpipe.render(scene, w, h, backend="reference") if mode == "conformance" else None
    # conformance mode: the goldens hold the reference's render, whatever driver runs
    golden_frame = ref if ref is not None else frame
    actual = golden_frame.color[..., :3]
    shown = lambda p: _rel(p, ctx.rootdir)   # noqa: E731
    fix = update_command(ctx.nodeid, ctx.rootdir, ctx.invocation_dir)

    failures = []       # [{"kind", "title", "summary", "images": [(label, filename, array)], "figures"}]
    pending = []        # goldens to write in update mode: (path, bytes, action, summary)

    def missing(what, path, data, images, **extra):
        """A golden that does not exist: written in update mode, else a failure."""
        if ctx.update:
            pending.append((path, data, "created", f"{w}x{h}" + (" float32" if what == "depth" else "")))
        else:
            failures.append({
                "kind": "missing", "title": f"no golden {what} {shown(path)}",
                "summary": f"create it with: {fix}",
                "message": f"golden {what} {shown(path)} does not exist; create it with:\n    {fix}",
                "images": images, "figures": {"width": w, "height": h}, **extra,
            })

    # 1. GL against the reference: the golden cannot absorb a driver bug
    if mode == "conformance":
        conf = _conformance_failure(scene, frame, ref, policy.get("subpixel_bits"))
        if conf is not None:
            failures.append(conf)
    elif reference and backend != "reference":
        ref = glpipe.render(scene, w, h, backend="reference")
        # a known driver defect is reported as such (DRIVER_DEFECTS), not counted
        rc = compare_frames(frame, ref, scene=scene, **policy_for(scene))
        if not rc:
            failures.append({
                "kind": "reference",
                "title": f"GL disagrees with the reference renderer ({frame.renderer})",
                "summary": rc.summary(),
                "message": (f"GL disagrees with the reference renderer: max difference "
                            f"{rc.max_color_diff}/255 at (x={rc.max_diff_at[0]}, y={rc.max_diff_at[1]}), "
                            f"{rc.coverage_mismatch} pixels covered by only one, {rc.over_tolerance} "
                            f"over {rc.policy['color_tolerance']}/255\n" + rc.summary() +
                            "\n  (the reference ran the CPU model of the shaders in use when they are "
                            "edited: the difference is the driver's or the model's; reference=False "
                            "compares with the golden only)"),
                "images": [("GL", "gl.png", frame.color[..., :3]),
                           ("reference (NumPy)", "reference.png", ref.color[..., :3]),
                           ("difference (amplified)", "reference-diff.png", rc.diff_image)],
                "figures": {**rc.as_dict(), **rc.policy},
            })
    ref_failed = bool(failures)

    # 2. the golden image
    if not exists(png_path):        # anything there (a FIFO) is refused by load_png, not replaced
        missing("image", png_path, png_bytes(actual), [("actual", "actual.png", actual)])
    else:
        golden = load_png(png_path)
        try:
            ic = compare_images(actual, golden, policy["color_tolerance"], policy["pixels"],
                                policy["position_tolerance"], policy["flip"])
        except ValueError as e:    # a different size
            ic = None
            summary, figures, images = str(e), {"width": w, "height": h}, [
                ("actual", "actual.png", actual), ("golden", "golden.png", golden)]
        else:
            summary, figures = ic.summary(), ic.figures()
            images = [("actual", "actual.png", actual), ("golden", "golden.png", golden),
                      ("difference (amplified)", "diff.png", ic.diff_image)]
            if ic.flip_image is not None:
                images.append(("FLIP error", "flip.png", ic.flip_image))
        if ic is None or not ic:
            if ctx.update:
                pending.append((png_path, png_bytes(actual), "updated", summary))
            else:
                failures.append({
                    "kind": "golden", "title": f"differs from {shown(png_path)}", "summary": summary,
                    "message": (f"the {'reference ' if mode == 'conformance' else ''}render differs "
                                f"from the golden {shown(png_path)}: {summary}\n"
                                f"  if the change is intended, update it: {fix}"),
                    "images": images, "figures": figures,
                })

    # 3. the golden depth
    if depth:
        dactual = np.asarray(golden_frame.depth, np.float32)
        if not exists(npy_path):
            missing("depth", npy_path, npy_bytes(dactual),
                    [("actual depth", "depth-actual.png", _depth_views(dactual, dactual)[0])],
                    arrays=[("depth-actual.npy", dactual)])
        else:
            dgolden = load_npy(npy_path)
            try:
                dc = compare_depth(dactual, dgolden, policy["depth_tolerance"], policy["pixels"])
                summary, figures, ok = dc.summary(), dc.figures(), dc.ok
            except ValueError as e:
                dc, summary, figures, ok = None, str(e), {"width": w, "height": h}, False
            if not ok:
                if ctx.update:
                    pending.append((npy_path, npy_bytes(dactual), "updated", summary))
                else:
                    va, vg = _depth_views(dactual, dgolden)
                    images = [("actual depth", "depth-actual.png", va), ("golden depth", "depth-golden.png", vg)]
                    if dc is not None:
                        images.append(("depth difference", "depth-diff.png", dc.diff_image))
                    failures.append({
                        "kind": "depth", "title": f"depth differs from {shown(npy_path)}", "summary": summary,
                        "message": (f"the depth differs from the golden {shown(npy_path)}: {summary}\n"
                                    f"  if the change is intended, update it: {fix}"),
                        "images": images, "figures": figures, "arrays": [("depth-actual.npy", dactual)],
                    })

    result = CheckResult(True)
    if ctx.update and pending:
        if ref_failed:
            # never write a golden from a render the reference disagrees with
            failures[0]["message"] += (f"\n  {UPDATE_OPTION}: not writing "
                                       f"{', '.join(shown(p) for p, *_ in pending)}")
        else:
            for path, data, action, summary in pending:
                write_atomic(path, data)
                result.updated.append({"path": str(path), "shown": shown(path), "action": action,
                                       "summary": summary, "nodeid": ctx.nodeid})
            _write_updates(ctx, name, png_path, result.updated)
    if failures:
        result.ok = False
        result.record_dir = _write_record(ctx, name, png_path, failures)
        body = "\n".join(f["message"] for f in failures)
        if mode == "conformance":
            body += "\n  (conformance mode: the golden is the reference's image, the GL frame is checked " \
                    "against what the GL specification allows)"
        result.message = (f"render regression {ctx.nodeid} (golden {shown(png_path)}):\n{body}\n"
                          f"report: {ctx.report_path} (images in {result.record_dir})")
    return result


def _resolve_mode(asked, frame, backend, reference) -> str:
    """The check's mode: the call's or [tool.glpipe]'s, else the GL frame's default."""
    from glpipe.testing.conformance import default_mode
    if backend == "reference":
        return "exact"               # the reference against its own goldens
    if not reference:
        if asked == "conformance":
            raise GlpipeError("render_regression.check(): mode='conformance' checks GL against the "
                              "reference's allowed set; reference=False works only with mode='exact'")
        return "exact"
    return asked or default_mode(frame)


def _conformance_failure(scene, frame, ref, subpixel_bits=None):
    """None when the GL frame lies within what the specification allows; else the failure,
    naming each violating pixel (the first ``REPORTED_PIXELS``): value, interval and why.
    subpixel_bits: None, the GL driver's (``Frame.subpixel_bits``)."""
    from glpipe.testing import conformance
    res = conformance.check(frame, scene, subpixel_bits=subpixel_bits)
    if res:
        return None
    text = res.summary()
    return {
        "kind": "conformance",
        "title": f"GL is outside what the GL specification allows ({frame.renderer})",
        "summary": text,
        "message": f"GL is outside what the GL specification allows for the scene:\n{text}",
        "pixels": list(res.reports),
        "images": [("GL", "gl.png", frame.color[..., :3]),
                   ("reference (NumPy)", "reference.png", ref.color[..., :3]),
                   ("violations red, \"may be either\" blue, driver defects orange",
                    "conformance-diff.png", res.diff_image)],
        "figures": res.as_dict(),
    }


def _depth_views(a, g):
    both = np.concatenate([np.ravel(a), np.ravel(g)]).astype(np.float64)
    covered = both[both < 1.0]
    lo, hi = (float(covered.min()), float(covered.max())) if covered.size else (0.0, 1.0)
    return depth_view(a, lo, hi), depth_view(g, lo, hi)


def _record_dirname(nodeid: str, name: str, golden: Path) -> str:
    return f"{sanitize(name.replace('/', '_'), 80)}-{_short_hash(nodeid + chr(0) + str(golden))}"


def _ensure_results_dir(ctx: CheckContext) -> tuple[ResultsDir, str]:
    """The results folder, claimed, and this worker's subfolder in it (relative)."""
    rd = ResultsDir(ctx.results_dir)
    rd.claim()
    wdir = sanitize(ctx.worker)
    rd.mkdir(wdir)
    return rd, wdir


def _write_record(ctx: CheckContext, name: str, golden: Path, failures: list) -> Path:
    rd, wdir = _ensure_results_dir(ctx)
    rel = f"{wdir}/{_record_dirname(ctx.nodeid, name, golden)}"
    rd.remove_under(rel)           # an earlier record of this check: only glpipe's files in it
    d = rd.mkdir(rel)
    out = []
    for f in failures:
        imgs = []
        for label, fname, arr in f["images"]:
            rd.write(f"{rel}/{fname}", png_bytes(arr))
            imgs.append({"label": label, "file": _rel(d / fname, ctx.results_dir)})
        for fname, arr in f.get("arrays", []):
            rd.write(f"{rel}/{fname}", npy_bytes(arr))
        out.append({"kind": f["kind"], "title": f["title"], "summary": f["summary"],
                    "message": f["message"], "images": imgs, "figures": _jsonable(f["figures"]),
                    "pixels": list(f.get("pixels", []))})
    record = {"nodeid": ctx.nodeid, "name": name, "golden": str(golden), "worker": ctx.worker,
              "failures": out}
    rd.write(f"{rel}/{FIGURES}", json.dumps(record, indent=2).encode())
    return d


def _write_updates(ctx: CheckContext, name: str, golden: Path, updated: list) -> None:
    rd, wdir = _ensure_results_dir(ctx)
    rd.mkdir(f"{wdir}/{UPDATES}")
    rd.write(f"{wdir}/{UPDATES}/{_record_dirname(ctx.nodeid, name, golden)}.json",
             json.dumps(updated, indent=2).encode())


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


# ---------------------------------------------------------------------------------------
# the run's results directory and report

class ResultsDir:
    """A results folder and its manifest (``MARKER``): every file and folder glpipe made
    in it, one JSON line each, recorded before it is made. glpipe writes only into a
    folder that is new, empty or has a manifest, and deletes only what the manifest lists
    (so a folder of the user's, or a user's file put inside glpipe's folder, survives).

    xdist workers share one manifest: each entry is one ``O_APPEND`` write of one short
    line, which a local filesystem does not interleave."""

    HEADER = "# glpipe results folder: the paths below are glpipe's; it deletes only those\n"

    def __init__(self, root):
        self.root = Path(root)
        self.manifest = self.root / MARKER

    # ownership
    def state(self) -> str:
        """"absent", "empty", "ours" or "foreign"."""
        if not self.root.exists():
            return "absent"
        if not self.root.is_dir():
            return "foreign"
        # Listed before the manifest is looked at: glpipe's own files appear only after its
        # manifest, so files seen here with no manifest after are someone else's (looked at
        # the other way round, another worker's manifest and first file could both appear
        # in between). A manifest being made shows as its temporary file (.MARKER.*.tmp).
        others = [n for n in os.listdir(self.root) if not n.startswith((MARKER + ".", "." + MARKER + "."))]
        if self.manifest.is_file() and not self.manifest.is_symlink():
            try:
                with open(self.manifest, encoding="utf-8") as f:
                    head = f.readline()
            except (OSError, UnicodeDecodeError):
                return "foreign"
            return "ours" if head == self.HEADER else "foreign"
        return "foreign" if others else "empty"

    def refusal(self) -> str:
        if self.root.exists() and not self.root.is_dir():
            return f"{self.root} is a file; pass --glpipe-results with a new or empty folder"
        legacy = self.manifest.is_file()
        why = ("has a .glpipe-results marker of an older glpipe, without the list of its own "
               "files" if legacy else "is not empty and is not a glpipe results folder")
        return (f"{self.root} {why}; glpipe will not write or delete anything in it: pass "
                f"--glpipe-results with a new or empty folder (or delete this one yourself)")

    def claim(self) -> None:
        """Make the folder glpipe's (new or empty) or check that it is; GlpipeError if not."""
        st = self.state()
        if st == "ours":
            return
        if st == "foreign":
            raise GlpipeError(self.refusal())
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise GlpipeError(f"{self.root}: cannot create the results folder ({e.strerror})") from None
        # The manifest appears whole, its header in it, or not at all (a link of a complete
        # temporary file): created empty and written after, another xdist worker could
        # append its first entry before the header, which then overwrote it, and a third
        # read the entry as the folder's first line and refused the folder as foreign.
        tmp = files.write_temp(self.manifest, self.HEADER.encode("utf-8"), fsync=False)
        try:
            os.link(tmp, self.manifest)
        except FileExistsError:      # another worker claimed it first
            if self.state() != "ours":
                raise GlpipeError(self.refusal()) from None
        except OSError as e:
            raise GlpipeError(f"{self.root}: cannot create the results folder ({e.strerror})") from None
        finally:
            with contextlib.suppress(OSError):
                os.unlink(tmp)

    # entries
    def _record(self, kind: str, rel: str) -> None:
        line = json.dumps({kind: rel}) + "\n"
        fd = os.open(self.manifest, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, line.encode("utf-8"))
        finally:
            os.close(fd)

    def entries(self) -> list[tuple[str, str]]:
        """[(kind "f" or "d", relative path)] as listed, unsafe entries left out."""
        out = []
        try:
            text = self.manifest.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            return out
        for line in text.splitlines()[1:]:
            with contextlib.suppress(ValueError, AttributeError):
                (kind, rel), = json.loads(line).items()
                if kind in ("f", "d") and self._safe(rel):
                    out.append((kind, rel))
        return out

    def _safe(self, rel: str) -> bool:
        """A relative path inside the folder whose parents are real folders, not links
        (a link put in place of one of glpipe's folders must not lead a delete outside)."""
        parts = rel.split("/")
        if not rel or rel.startswith("/") or any(p in ("", ".", "..") for p in parts):
            return False
        p = self.root
        for part in parts[:-1]:
            p = p / part
            if p.is_symlink():
                return False
        return True

    def mkdir(self, rel: str) -> Path:
        p = self.root
        done = []
        for part in rel.split("/"):
            done.append(part)
            p = p / part
            if not p.is_dir():
                self._record("d", "/".join(done))
                p.mkdir(exist_ok=True)
        return p

    def write(self, rel: str, data: bytes) -> Path:
        self._record("f", rel)
        return write_atomic(self.root / rel, data)

    def remove_under(self, prefix: str = "") -> None:
        """Delete the listed files under ``prefix`` (everything: ""), then the listed
        folders that are left empty; whatever else is there stays."""
        entries = self.entries()
        inside = (lambda rel: True) if not prefix else (
            lambda rel: rel == prefix or rel.startswith(prefix + "/"))
        for kind, rel in entries:
            if kind == "f" and inside(rel):
                p = self.root / rel
                if p.is_symlink() or p.is_file():
                    with contextlib.suppress(OSError):
                        p.unlink()
        for rel in sorted({r for k, r in entries if k == "d" and inside(r)},
                          key=lambda r: r.count("/"), reverse=True):
            with contextlib.suppress(OSError):
                (self.root / rel).rmdir()      # only when empty

    def reset(self) -> None:
        """Start a run: delete what the last run listed; the manifest keeps only folders
        that are still there (a user's file inside them kept them)."""
        self.remove_under("")
        keep = [(k, r) for k, r in self.entries() if (self.root / r).exists() or (self.root / r).is_symlink()]
        files.write_text(self.manifest, self.HEADER + "".join(json.dumps({k: r}) + "\n" for k, r in keep))

    def listed(self, kind: str = "f") -> list[Path]:
        return [self.root / r for k, r in self.entries() if k == kind]


def clear_results(results_dir: Path) -> None:
    """Remove a previous run's records and report: only the files glpipe's manifest lists.
    A folder that exists, is not empty and is not glpipe's is refused (GlpipeError)."""
    rd = ResultsDir(results_dir)
    st = rd.state()
    if st == "foreign":
        raise GlpipeError(rd.refusal())
    if st == "ours":
        rd.reset()


def collect(results_dir: Path) -> tuple[list, list]:
    """(failure records, updates) written by every worker of this run, sorted by test id:
    only files the manifest lists, so nothing of the user's is read as a record."""
    rd = ResultsDir(results_dir)
    records, updates = [], []
    if rd.state() != "ours":
        return records, updates
    for f in sorted(set(rd.listed("f"))):
        rel = f.relative_to(rd.root).parts
        if len(rel) == 3 and rel[2] == FIGURES:
            with contextlib.suppress(GlpipeError, ValueError):
                records.append(json.loads(read_text(f, "results record")))
        elif len(rel) == 3 and rel[1] == UPDATES and f.suffix == ".json":
            with contextlib.suppress(GlpipeError, ValueError):
                updates.extend(json.loads(read_text(f, "results record")))
    records.sort(key=lambda r: (r["nodeid"], r["name"]))
    updates.sort(key=lambda u: (u["nodeid"], u["path"]))
    return records, updates


_CSS = """body{font-family:sans-serif;margin:2em;background:#fafafa}
section{background:#fff;padding:1em;margin:1em 0;border-left:6px solid #c22}
.cmp{margin:.6em 0}.imgs{display:flex;gap:1em;flex-wrap:wrap}figure{margin:0}
img{width:256px;image-rendering:pixelated;border:1px solid #ccc;background:#222}
pre{white-space:pre-wrap;background:#f4f4f4;padding:.5em}small{color:#666}
table.pixels{border-collapse:collapse;margin:.5em 0}table.pixels td,table.pixels th{border:1px solid #ccc;
padding:.1em .4em;font-family:monospace;text-align:left}"""


_PIXEL_LINE = re.compile(r"\((\d+), (\d+)\)(?: row 0 = top)?:? (.*)", re.S)


def _pixel_table(lines: list) -> str:
    """A conformance failure's violating pixels, one row each: where, the GL value, the
    allowed interval and why (the lines ``glpipe.testing.conformance.check`` writes)."""
    if not lines:
        return ""
    esc = html.escape
    rows = []
    for line in lines:
        m = _PIXEL_LINE.match(line)
        x, y, what = m.groups() if m else ("", "", line)
        rows.append(f"<tr><td>{esc(x)}</td><td>{esc(y)}</td><td>{esc(what)}</td></tr>")
    return ('<table class="pixels"><caption>failing pixels (first '
            f'{len(lines)}; row 0 = top): GL value, allowed interval, why</caption>'
            '<tr><th>x</th><th>y</th><th>GL value, allowed interval and why</th></tr>'
            f'{"".join(rows)}</table>')


def write_report(results_dir: Path, records: list, updates: list) -> Path:
    """One HTML page for the run: every failure with its images, then the goldens written."""
    results_dir = Path(results_dir)
    esc = html.escape
    parts = []
    for r in records:
        cmps = []
        for f in r["failures"]:
            figs = "".join(f'<figure><img src="{esc(i["file"])}" alt="{esc(i["label"])}">'
                           f'<figcaption>{esc(i["label"])}</figcaption></figure>' for i in f["images"])
            cmps.append(f'<div class="cmp {esc(f["kind"])}"><h3>{esc(f["title"])}</h3>'
                        f'<pre>{esc(f["summary"])}</pre>{_pixel_table(f.get("pixels", []))}'
                        f'<div class="imgs">{figs}</div></div>')
        parts.append(f'<section class="failure" data-nodeid="{esc(r["nodeid"])}">'
                     f'<h2>{esc(r["nodeid"])} <small>{esc(r["name"])} ({esc(r["worker"])})</small></h2>'
                     f'<p>golden: <code>{esc(r["golden"])}</code></p>{"".join(cmps)}</section>')
    if updates:
        items = "".join(f'<li>{esc(u["action"])} <code>{esc(u["shown"])}</code> <small>{esc(u["summary"])}'
                        f'</small></li>' for u in updates)
        parts.append(f'<h2>Goldens written ({len(updates)})</h2><ul class="updates">{items}</ul>')
    page = (f'<!doctype html><html><head><meta charset="utf-8"><title>glpipe render regressions</title>'
            f'<style>{_CSS}</style></head><body><h1>glpipe render regressions</h1>'
            f'<p>{len(records)} failing checks, {len(updates)} goldens written.</p>{"".join(parts)}</body></html>')
    rd = ResultsDir(results_dir)
    rd.claim()
    return rd.write(REPORT_NAME, page.encode("utf-8"))
