"""Conformance mode of the comparison: a GL frame passes when every pixel lies within what
the GL specification allows for the scene (``glpipe.reference.conformance.allowed``),
whatever conformant driver made it; ``exact`` mode (``comparison``) stays the check
against the llvmpipe the reference reproduces.

    result = check(frame, scene)          # or check(frame, allowed(scene, w, h))
    assert result, result.summary()
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from glpipe.errors import UsageError
from glpipe.reference import conformance as model
from glpipe.reference.conformance import Allowed, reason_text

MODES = ("exact", "conformance")
# GL_RENDERER substrings of the drivers the reference reproduces bit for bit (exact mode)
EXACT_RENDERERS = ("llvmpipe", "glpipe reference")
REPORTED_PIXELS = 20          # failing pixels spelled out in a summary


def default_mode(frame) -> str:
    """"exact" for a frame of the llvmpipe the reference models (or of the reference),
    "conformance" for any other renderer (``frame.renderer``)."""
    renderer = (getattr(frame, "renderer", "") or "").lower()
    return "exact" if any(r in renderer for r in EXACT_RENDERERS) else "conformance"


def check_mode(mode: str, where: str = "mode") -> str:
    if mode not in MODES:
        raise UsageError(f"{where}: unknown comparison mode {mode!r}; use one of {', '.join(MODES)}")
    return mode


@dataclass(frozen=True, eq=False)
class Conformance:
    """What ``check`` found. Truthy when no pixel is outside its allowed set.

    violations: pixels outside (coverage, colour, depth or the passes' ids); alpha_violations: the
    coverage violations whose alpha is no value the pixel may have (single-sample: neither 0 nor
    the drawn alpha, 255 or an edited shader's; multisampled: outside the covered fractions);
    defects: pixels a registered
    driver defect explains (reported, not counted as violations); either: "may be either"
    pixels (multisampled: also those with a sample that may be either, whose alpha is free);
    id_violations: pixels whose object_id / face_id no fragment that may win there has.
    mismatch: (H, W) bool, the violating pixels. diff_image: (H, W, 3) uint8:
    violations red, defects orange, "may be either" pixels blue, the rest the frame dimmed.
    reports: one line per violating pixel (the first ``REPORTED_PIXELS``, nearest first).
    defect_reports: the driver defects' reasons (how many pixels each) and the first pixels.
    widths: ``Allowed.widths()``, the tightness of the allowed set.
    """

    ok: bool
    width: int
    height: int
    violations: int
    coverage_violations: int
    color_violations: int
    depth_violations: int
    defects: int
    either: int
    mismatch: np.ndarray = field(repr=False)
    diff_image: np.ndarray = field(repr=False)
    reports: tuple = ()
    widths: dict = field(default_factory=dict)
    renderer: str = ""
    id_violations: int = 0
    samples: int = 1
    subpixel_bits: int = model.SUBPIXEL_BITS_MIN
    defect_reports: tuple = ()
    alpha_violations: int = 0

    def __bool__(self) -> bool:
        return self.ok

    def summary(self) -> str:
        w = self.widths
        lines = [f"{'CONFORMS' if self.ok else 'VIOLATES'}: {self.width}x{self.height} ({self.renderer or 'frame'}), "
                 f"{self.violations} pixels outside what the GL specification allows "
                 f"(coverage {self.coverage_violations}"
                 + (f" of which alpha {self.alpha_violations}" if self.alpha_violations else "")
                 + f", colour {self.color_violations}, "
                 f"depth {self.depth_violations}, pass ids {self.id_violations}); "
                 f"{self.subpixel_bits} sub-pixel bits" + (f", {self.samples} samples" if self.samples > 1 else ""),
                 f"  allowed set: {w.get('within_2', 1.0) * 100:.2f}% of {w.get('covered', 0)} covered pixels "
                 f"at most 2/255 wide; {self.either} pixels may be covered or not"]
        if self.defects:
            lines.append(f"  {self.defects} pixels show a known driver defect (reported, not counted as "
                         "violations; the allowed set is what the specification requires):")
            lines += [f"    {r}" for r in self.defect_reports]
        lines += [f"  {r}" for r in self.reports]
        if self.violations > len(self.reports):
            lines.append(f"  ... and {self.violations - len(self.reports)} more")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("ok", "width", "height", "violations", "coverage_violations",
                                              "color_violations", "depth_violations", "defects", "either",
                                              "widths", "id_violations", "samples", "subpixel_bits",
                                              "alpha_violations")}


def frame_subpixel_bits(frame) -> int:
    """The GL_SUBPIXEL_BITS of the driver that made ``frame`` (``Frame.subpixel_bits``), or
    the specification's minimum, 4, where that is unknown (a frame from a saved image)."""
    bits = getattr(frame, "subpixel_bits", None)
    return int(bits) if bits else model.SUBPIXEL_BITS_MIN


def allowed_for(scene, frame=None, width=None, height=None, subpixel_bits: int | None = None,
                samples: int | None = None, sample_positions=None, resolve: str = "mean",
                ids: bool | None = None, shading_position: str = "anywhere", shaders=None,
                colour: str | None = None, msaa_depth: str | None = None) -> Allowed:
    """The allowed set of ``scene`` at the frame's size (or width x height).

    subpixel_bits: default the frame's driver's (``frame_subpixel_bits``), 4 without a frame;
    samples: default the frame's (``Frame.samples``), else the scene's; sample_positions:
    default the frame's driver's (``Frame.sample_positions``), else the standard ones; ids: the passes' sets
    too (default: when the frame has an object_id or face_id pass). sample_positions,
    resolve and shading_position: see ``glpipe.reference.conformance.allowed``. shaders: the
    shader directory the frame was rendered with (None: $GLPIPE_SHADERS, else the shipped
    shaders); the colour intervals come from the interval execution of those shaders
    (colour: "glsl" or "hull", see ``glpipe.reference.conformance.allowed``). msaa_depth:
    what a multisampled frame's depth holds, default the frame's (``Frame.msaa_depth``),
    else "sample0" (a depth blit's)."""
    if frame is not None:
        height, width = frame.color.shape[:2]
    if subpixel_bits is None:
        subpixel_bits = frame_subpixel_bits(frame)
    if samples is None:
        samples = getattr(frame, "samples", None) or getattr(scene, "samples", 1)
    if sample_positions is None and samples > 1:
        sample_positions = getattr(frame, "sample_positions", None)   # the driver's, where known
    if ids is None:
        ids = frame is not None and (getattr(frame, "object_id", None) is not None
                                     or getattr(frame, "face_id", None) is not None)
    return model.allowed(scene, width, height, subpixel_bits, samples=samples,
                         sample_positions=sample_positions, resolve=resolve, ids=ids,
                         shading_position=shading_position, shaders=shaders, colour=colour,
                         msaa_depth=msaa_depth or getattr(frame, "msaa_depth", None) or "sample0")


def check(frame, expected, subpixel_bits: int | None = None, **allowed_options) -> Conformance:
    """Check ``frame`` (a ``Frame``) against ``expected``: an ``Allowed`` or the scene itself
    (then ``allowed_for(scene, frame, subpixel_bits=..., **allowed_options)``)."""
    if isinstance(expected, Allowed):
        allowed = expected
    else:
        allowed = allowed_for(expected, frame, subpixel_bits=subpixel_bits, **allowed_options)
    color = np.asarray(frame.color)
    if color.shape[:2] != allowed.coverage.shape:
        from glpipe.testing.comparison import SizeMismatch
        sizes = f"{color.shape[1]}x{color.shape[0]} vs {allowed.width}x{allowed.height}"
        raise SizeMismatch(f"the frame and the allowed set differ in size: {sizes} (width x height); "
                           "compute the allowed set at the frame's size (check(frame, scene))", sizes)
    frame_samples = getattr(frame, "samples", None)
    if frame_samples and frame_samples != allowed.samples:
        raise UsageError(f"conformance: the frame has {frame_samples} samples per pixel, the allowed set "
                         f"models {allowed.samples}; compute it with samples={frame_samples} "
                         "(check(frame, scene) does)")
    rgb = color[..., :3].astype(np.int16)
    alpha = color[..., 3]
    cov = alpha > 0
    lo, hi = allowed.color_lo.astype(np.int16), allowed.color_hi.astype(np.int16)
    out = model.outside(frame, allowed)
    bad_cov, bad_z, outside = out["coverage"], out["depth"], out["by"]
    bad_col, bad_id, bad, bad_alpha = out["color"], out["ids"], out["any"], out["alpha"]
    object_id, face_id = getattr(frame, "object_id", None), getattr(frame, "face_id", None)
    defect, defect_text = driver_defects(frame, allowed, bad)
    violating = bad & ~defect
    depth = np.asarray(frame.depth, np.float64)
    reports = _reports(violating, rgb, cov, lo, hi, outside, depth, allowed, bad_cov, bad_z, alpha, bad_alpha)
    if len(reports) < REPORTED_PIXELS:
        reports += _id_reports(violating & bad_id & ~bad_cov & ~bad_col & ~bad_z, allowed.ids, object_id,
                               face_id)[:REPORTED_PIXELS - len(reports)]
    renderer = getattr(frame, "renderer", "") or ""
    img = (color[..., :3].astype(np.float32) * 0.25).astype(np.uint8)
    either = allowed.coverage == model.EITHER
    if allowed.alpha_lo is not None:
        either |= allowed.alpha_lo != allowed.alpha_hi      # a sample that may be either
    img[either] = (0, 64, 255)
    img[defect] = (255, 160, 0)
    img[violating] = (255, 0, 0)
    return Conformance(not violating.any(), allowed.width, allowed.height, int(violating.sum()),
                       int((bad_cov & ~defect).sum()), int((bad_col & ~defect).sum()),
                       int((bad_z & ~defect).sum()), int(defect.sum()),
                       int(either.sum()), violating, img, reports,
                       allowed.widths(), renderer, int((bad_id & ~defect).sum()), allowed.samples,
                       allowed.subpixel_bits, defect_reports(defect, defect_text),
                       int((bad_alpha & ~defect).sum()))


def driver_defects(frame, allowed: Allowed, among=None) -> tuple:
    """(H, W) bool: the pixels (of ``among``, default all) a registered defect of the frame's
    driver (``model.DRIVER_DEFECTS``, matched on ``frame.renderer``) explains, and (H, W)
    object, each one's reason. ``allowed`` is the specification's set of the frame's scene."""
    return _defects(frame, among, lambda d: d.predicate and (lambda: d.predicate(frame, allowed)))


def exact_driver_defects(frame, ref, scene, shaders=None, policy=None, among=None) -> tuple:
    """Exact mode's ``driver_defects``: ``ref`` is the reference's frame of ``scene`` (with
    ``shaders``, None for $GLPIPE_SHADERS or the shipped ones), ``policy`` the comparison's."""
    return _defects(frame, among, lambda d: d.exact and (lambda: d.exact(frame, ref, scene, shaders,
                                                                         dict(policy or {}))))


def _defects(frame, among, mode_predicate) -> tuple:
    """``driver_defects`` for either mode: ``mode_predicate(defect)`` gives a callable returning
    the (H, W) pixels that defect explains in this mode, or None where the mode has none."""
    defect = np.zeros(np.asarray(frame.color).shape[:2], bool)
    text = np.full(defect.shape, "", object)
    if among is not None and not np.any(among):
        return defect, text
    renderer = getattr(frame, "renderer", "") or ""
    for d in model.DRIVER_DEFECTS:
        pixels = mode_predicate(d)
        if pixels and d.applies_to(renderer):
            hit = pixels() & ~defect
            if among is not None:
                hit &= among
            defect |= hit
            text[hit] = d.text
    return defect, text


def undefined_bits() -> int:
    """The reason bits of ``glpipe.reference.conformance`` that say the specification leaves the
    pixel's value undefined (a NaN, normalize of a zero vector, an index out of bounds)."""
    return sum(v for k, v in vars(model).items() if k.startswith("UNDEFINED") and isinstance(v, int))


def exact_undefined(frame, ref, scene, shaders=None, among=None) -> tuple:
    """Exact mode's pixels whose value the specification leaves undefined: (H, W) bool and
    (H, W) object reason texts. Where a result is undefined (a point light exactly at a vertex:
    normalize(L - P) of a zero vector) the driver's value cannot be known, so the reference's
    differs from it by chance, not by a bug: of the pixels ``among`` (the comparison's
    mismatches), those whose allowed set (conformance mode's interval execution of the shaders
    in use) is undefined there. A scene the interval model cannot run (an edited shader it
    refuses, a multisampled frame of edited shaders) marks none."""
    from glpipe.errors import ShaderError
    shape = np.asarray(frame.color).shape[:2]
    none = np.zeros(shape, bool), np.full(shape, "", object)
    bits = undefined_bits()
    if not bits or (among is not None and not np.any(among)):
        return none
    try:
        allowed = allowed_for(scene, frame, shaders=shaders, ids=False)
    except (ShaderError, UsageError):
        return none
    hit = (allowed.reason & np.uint16(bits)) != 0
    if among is not None:
        hit &= np.asarray(among, bool)
    text = np.full(shape, "", object)
    flags = allowed.reason & np.uint16(bits)
    for value in np.unique(flags[hit]):
        text[hit & (flags == value)] = reason_text(int(value))
    return hit, text


def undefined_reports(hit, text) -> tuple:
    """Lines naming the undefined pixels: how many per reason and the first ``REPORTED_PIXELS``."""
    ys, xs = np.nonzero(hit)
    if not len(ys):
        return ()
    reasons = text[ys, xs]
    lines = [f"{int(np.sum(reasons == r))} pixels: {r}" for r in dict.fromkeys(reasons)]
    pixels = ", ".join(f"({x}, {y})" for y, x in list(zip(ys, xs))[:REPORTED_PIXELS])
    more = f" and {len(ys) - REPORTED_PIXELS} more" if len(ys) > REPORTED_PIXELS else ""
    lines.append(f"undefined pixels (row 0 = top): {pixels}{more}")
    return tuple(lines)


def defect_reports(defect, text) -> tuple:
    """Lines naming the defect pixels: the first one of each reason, how many share it, and
    the first ``REPORTED_PIXELS`` pixels."""
    ys, xs = np.nonzero(defect)
    if not len(ys):
        return ()
    lines = []
    reasons = text[ys, xs]
    for reason in dict.fromkeys(reasons):
        n = int(np.sum(reasons == reason))
        lines.append(f"{n} pixels: driver defect: {reason}")
    pixels = ", ".join(f"({x}, {y})" for y, x in list(zip(ys, xs))[:REPORTED_PIXELS])
    more = f" and {len(ys) - REPORTED_PIXELS} more" if len(ys) > REPORTED_PIXELS else ""
    lines.append(f"driver defect pixels (row 0 = top): {pixels}{more}")
    return tuple(lines)


def _id_reports(bad, ids, object_id, face_id) -> tuple:
    """One line per pixel whose pass ids no fragment that may win there has."""
    ys, xs = np.nonzero(bad)
    lines = []
    width = bad.shape[1]
    for y, x in list(zip(ys, xs))[:REPORTED_PIXELS]:
        got = ", ".join(f"{name} {int(a[y, x])}" for name, a in (("object", object_id), ("face", face_id))
                        if a is not None)
        at = slice(*np.searchsorted(ids.pixel, [y * width + x, y * width + x + 1]))
        may = [f"({int(o)}, {int(f)})" for o, f in zip(ids.object_id[at], ids.face_id[at])][:8]
        if ids.clear[y, x]:
            may.append("empty (-1)")
        lines.append(f"({x}, {y}) row 0 = top: {got} is not among the fragments that may win there "
                     f"(object, face): {', '.join(may) or 'none'}")
    return tuple(lines)


def _reports(violating, rgb, cov, lo, hi, outside, depth, allowed, bad_cov, bad_z, alpha, bad_alpha) -> tuple:
    """One line per violating pixel, worst first: the GL value, the allowed set and why."""
    ys, xs = np.nonzero(violating)
    if not len(ys):
        return ()
    worst = np.argsort(-outside[ys, xs].max(axis=1), kind="stable")[:REPORTED_PIXELS]
    lines = []
    for y, x in zip(ys[worst], xs[worst]):
        why = reason_text(int(allowed.reason[y, x]))
        where = f"({x}, {y}) row 0 = top"
        if bad_cov[y, x] and allowed.alpha_lo is not None:
            lines.append(f"{where}: alpha {int(alpha[y, x])} (covered fraction of {allowed.samples} samples) "
                         f"outside [{allowed.alpha_lo[y, x]}, {allowed.alpha_hi[y, x]}]")
        elif bad_alpha[y, x]:
            if allowed.drawn_alpha_lo is None:
                drawn, why_a = "255", "a single-sample frame has 255 where a fragment was written, 0 where none was"
            else:
                d_lo, d_hi = int(allowed.drawn_alpha_lo[y, x]), int(allowed.drawn_alpha_hi[y, x])
                drawn = f"{d_lo}" if d_lo == d_hi else f"in [{d_lo}, {d_hi}]"
                why_a = "the alpha the shaders write where a fragment is drawn, 0 where none is"
            must = (f"{drawn} (covered)" if allowed.coverage[y, x] == model.COVERED
                    else f"{drawn} or 0 (may be covered or not)")
            lines.append(f"{where}: alpha {int(alpha[y, x])}, must be {must}: {why_a}")
        elif bad_cov[y, x]:
            must = "covered" if allowed.coverage[y, x] == model.COVERED else "not covered"
            lines.append(f"{where}: {'covered' if cov[y, x] else 'not covered'}, must be {must}")
        elif bad_z[y, x]:
            lines.append(f"{where}: depth {depth[y, x]:.8f} outside [{allowed.depth_lo[y, x]:.8f}, "
                         f"{allowed.depth_hi[y, x]:.8f}]; {why}")
        else:
            parts = []
            for c, name in enumerate("RGB"):
                if outside[y, x, c] > 0:
                    parts.append(f"{name} {rgb[y, x, c]} outside [{lo[y, x, c]}, {hi[y, x, c]}] "
                                 f"by {outside[y, x, c]}")
            lines.append(f"{where}: {'; '.join(parts)}; {why}")
    return tuple(lines)
