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

    violations: pixels outside (coverage, colour or depth); defects: pixels a registered
    driver defect explains (reported, not counted as violations); either: "may be either"
    pixels. mismatch: (H, W) bool, the violating pixels. diff_image: (H, W, 3) uint8:
    violations red, defects orange, "may be either" pixels blue, the rest the frame dimmed.
    reports: one line per violating pixel (the first ``REPORTED_PIXELS``, nearest first).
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

    def __bool__(self) -> bool:
        return self.ok

    def summary(self) -> str:
        w = self.widths
        lines = [f"{'CONFORMS' if self.ok else 'VIOLATES'}: {self.width}x{self.height} ({self.renderer or 'frame'}), "
                 f"{self.violations} pixels outside what the GL specification allows "
                 f"(coverage {self.coverage_violations}, colour {self.color_violations}, "
                 f"depth {self.depth_violations})",
                 f"  allowed set: {w.get('within_2', 1.0) * 100:.2f}% of {w.get('covered', 0)} covered pixels "
                 f"at most 2/255 wide; {self.either} pixels may be covered or not"]
        if self.defects:
            lines.append(f"  {self.defects} pixels show a known driver defect (reported, not copied)")
        lines += [f"  {r}" for r in self.reports]
        if self.violations > len(self.reports):
            lines.append(f"  ... and {self.violations - len(self.reports)} more")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("ok", "width", "height", "violations", "coverage_violations",
                                              "color_violations", "depth_violations", "defects", "either",
                                              "widths")}


def allowed_for(scene, frame=None, width=None, height=None, subpixel_bits: int = model.SUBPIXEL_BITS,
                shaders=None) -> Allowed:
    """The allowed set of ``scene`` at the frame's size (or width x height). shaders: the shader
    directory the frame was rendered with (None: $GLPIPE_SHADERS, else the shipped shaders); the
    colour intervals come from the interval execution of those shaders."""
    if frame is not None:
        height, width = frame.color.shape[:2]
    if getattr(scene, "samples", 1) > 1:
        raise UsageError("conformance mode models single-sample renders; check a multisampled scene "
                         "with mode='exact' or render it with samples=1")
    return model.allowed(scene, width, height, subpixel_bits, shaders=shaders)


def check(frame, expected, subpixel_bits: int = model.SUBPIXEL_BITS, shaders=None) -> Conformance:
    """Check ``frame`` (a ``Frame``) against ``expected``: an ``Allowed`` or the scene itself
    (then ``shaders``: the shader directory the frame was rendered with, see ``allowed_for``)."""
    allowed = expected if isinstance(expected, Allowed) else allowed_for(expected, frame,
                                                                        subpixel_bits=subpixel_bits,
                                                                        shaders=shaders)
    color = np.asarray(frame.color)
    if color.shape[:2] != allowed.coverage.shape:
        from glpipe.testing.comparison import SizeMismatch
        sizes = f"{color.shape[1]}x{color.shape[0]} vs {allowed.width}x{allowed.height}"
        raise SizeMismatch(f"the frame and the allowed set differ in size: {sizes} (width x height); "
                           "compute the allowed set at the frame's size (check(frame, scene))", sizes)
    rgb = color[..., :3].astype(np.int16)
    cov = color[..., 3] > 0
    lo, hi = allowed.color_lo.astype(np.int16), allowed.color_hi.astype(np.int16)
    bad_cov = (((allowed.coverage == model.COVERED) & ~cov)
               | ((allowed.coverage == model.NOT_COVERED) & cov))
    outside = np.maximum(lo - rgb, rgb - hi)                     # (H, W, 3) > 0 where outside
    bad_col = (outside > 0).any(axis=2) & ~bad_cov
    depth = np.asarray(frame.depth, np.float64)
    # the frame's depth is float32 of a 24-bit value: half a unit of reading back
    tol = 0.5 / ((1 << 24) - 1)
    bad_z = cov & ~bad_cov & ((depth < allowed.depth_lo - tol) | (depth > allowed.depth_hi + tol))
    bad = bad_cov | bad_col | bad_z
    defect = np.zeros_like(bad)
    defect_text = np.full(bad.shape, "", object)
    renderer = getattr(frame, "renderer", "") or ""
    for name, predicate, text in model.DRIVER_DEFECTS:
        if name in renderer:
            hit = predicate(frame, allowed) & bad
            defect |= hit
            defect_text[hit] = text
    violating = bad & ~defect
    reports = _reports(violating, rgb, cov, lo, hi, outside, depth, allowed, bad_cov, bad_z)
    reports += tuple(f"({x}, {y}) driver defect: {defect_text[y, x]}"
                     for y, x in zip(*np.nonzero(defect)))[:REPORTED_PIXELS]
    img = (color[..., :3].astype(np.float32) * 0.25).astype(np.uint8)
    img[allowed.coverage == model.EITHER] = (0, 64, 255)
    img[defect] = (255, 160, 0)
    img[violating] = (255, 0, 0)
    return Conformance(not violating.any(), allowed.width, allowed.height, int(violating.sum()),
                       int((bad_cov & ~defect).sum()), int((bad_col & ~defect).sum()),
                       int((bad_z & ~defect).sum()), int(defect.sum()),
                       int((allowed.coverage == model.EITHER).sum()), violating, img, reports,
                       allowed.widths(), renderer)


def _reports(violating, rgb, cov, lo, hi, outside, depth, allowed, bad_cov, bad_z) -> tuple:
    """One line per violating pixel, worst first: the GL value, the allowed set and why."""
    ys, xs = np.nonzero(violating)
    if not len(ys):
        return ()
    worst = np.argsort(-outside[ys, xs].max(axis=1), kind="stable")[:REPORTED_PIXELS]
    lines = []
    for y, x in zip(ys[worst], xs[worst]):
        why = reason_text(int(allowed.reason[y, x]))
        where = f"({x}, {y}) row 0 = top"
        if bad_cov[y, x]:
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
