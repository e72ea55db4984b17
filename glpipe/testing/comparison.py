"""Pixel-by-pixel comparison of two frames (or two images).

The default policy, and why:
* coverage identical: both renderers apply the same integer rasterization rules
  (8 sub-pixel bits, exact edge functions, the same fill convention and clipping), so
  which pixels a scene covers is exact, not approximate; any difference is a bug.
* colour within 1/255 per channel: lighting, interpolation and the float->8-bit
  conversion are float32 on both sides, but the driver's pow/normalize/rsqrt are
  polynomial approximations and its plane evaluation order differs from NumPy's, so a
  value lying within a few ulps of a rounding boundary (k + 0.5)/255 may land on the
  other side. Such a difference is at most one step.
* depth within 1/(2^24-1) where both cover a pixel: the reference evaluates depth with
  the driver's own float32 operations (fused multiply-adds where the driver fuses), so
  depth is bit-identical in every example; the one unit allowed covers the emulated
  fused multiply-add, which rounds twice (float64, then float32) and can differ from a
  true fused operation on an exact tie. (A depth difference would also change which of
  two nearly coincident surfaces wins; that shows up as a colour difference.)
Textured scenes (``policy_for``): nearest-filtered within 1/255 as above; a scene with a
linearly filtered image texture within 2/255, the one extra step allowing for the blend
weights, which the driver computes in its own order. (Texels are float32 on both sides:
the driver's 8-bit fixed-point filtering path is never used, so none of its rounding has
to be absorbed; measured differences stay at 1/255.)
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from glpipe.errors import GlpipeError

COLOR_TOLERANCE = 1          # 8-bit steps per channel
DEPTH_TOLERANCE = 1.0 / ((1 << 24) - 1)
COVERAGE_TOLERANCE = 0       # pixels


@dataclass(frozen=True, eq=False)
class Comparison:
    """What ``compare`` found. Truthy when the two agree within the policy.

    coverage_a/b: pixels each image covers; coverage_mismatch: pixels covered by one only.
    max_color_diff: largest per-channel difference (8-bit steps) over pixels both cover,
    at ``max_diff_at`` = (x, y), row 0 = top. exact_fraction: fraction of all pixels
    whose RGBA is identical. over_tolerance: pixels with a channel beyond the tolerance.
    max_depth_diff: largest |depth_a - depth_b| where both cover (None for images).
    mismatch: (H, W) bool, pixels that break the policy. diff_image: (H, W, 3) uint8
    heatmap (amplified so a 1/255 difference is visible; coverage mismatches magenta).
    defects: pixels a registered driver defect explains (``compare_frames(..., scene=)``): left
    out of the verdict and of ``mismatch``, drawn orange; defect_reports: their reasons.
    """

    ok: bool
    width: int
    height: int
    coverage_a: int
    coverage_b: int
    coverage_mismatch: int
    max_color_diff: int
    max_diff_at: tuple
    exact_fraction: float
    over_tolerance: int
    max_depth_diff: float | None
    mismatch: np.ndarray = field(repr=False)
    diff_image: np.ndarray = field(repr=False)
    policy: dict = field(default_factory=dict)
    defects: int = 0
    defect_reports: tuple = ()

    def __bool__(self) -> bool:
        return self.ok

    def summary(self) -> str:
        lines = [
            f"{'AGREE' if self.ok else 'DIFFER'}: {self.width}x{self.height}, "
            f"exact {self.exact_fraction * 100:.3f}% of pixels",
            f"  coverage: {self.coverage_a} vs {self.coverage_b} pixels, {self.coverage_mismatch} "
            f"covered by only one (allowed {self.policy.get('coverage_tolerance', 0)})",
            f"  colour: max difference {self.max_color_diff}/255 at x={self.max_diff_at[0]}, "
            f"y={self.max_diff_at[1]} (row 0 = top); {self.over_tolerance} pixels over "
            f"{self.policy.get('color_tolerance')}/255",
        ]
        if self.max_depth_diff is not None:
            lines.append(f"  depth: max difference {self.max_depth_diff:.3g} "
                         f"({self.max_depth_diff * ((1 << 24) - 1):.1f} units of 2^-24; allowed "
                         f"{self.policy.get('depth_tolerance', 0) * ((1 << 24) - 1):.0f})")
        if self.defects:
            lines.append(f"  {self.defects} pixels show a known driver defect (reported, left out of the "
                         "figures above; the reference renders what the specification requires):")
            lines += [f"    {r}" for r in self.defect_reports]
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("ok", "width", "height", "coverage_a", "coverage_b",
                                              "coverage_mismatch", "max_color_diff", "max_diff_at",
                                              "exact_fraction", "over_tolerance", "max_depth_diff",
                                              "defects")}


def _heatmap(a_rgb, diff, cov_a, cov_b, defect=None):
    grey = (a_rgb.astype(np.float32).mean(axis=2) * 0.25).astype(np.uint8)
    img = np.repeat(grey[..., None], 3, axis=2)
    d = diff.max(axis=2)
    hot = d > 0
    # 1/255 -> 96, 8/255 and above -> 255: a single-step difference is plainly visible
    level = np.clip(96 + (d.astype(np.int32) - 1) * 23, 96, 255).astype(np.uint8)
    img[hot] = np.stack([level[hot], np.zeros_like(level[hot]), np.zeros_like(level[hot])], axis=1)
    only = cov_a != cov_b
    img[only] = (255, 0, 255)
    if defect is not None:
        img[defect] = (255, 160, 0)          # a driver defect's pixels, as conformance mode draws them
    return img


def compare_arrays(a: np.ndarray, b: np.ndarray, depth_a=None, depth_b=None,
                   color_tolerance: int = COLOR_TOLERANCE, depth_tolerance: float = DEPTH_TOLERANCE,
                   coverage_tolerance: int = COVERAGE_TOLERANCE, exclude=None) -> Comparison:
    """Compare two (H, W, 3|4) uint8 images; alpha > 0 marks coverage when present.
    exclude: (H, W) bool, pixels left out of every figure and of the verdict (a driver
    defect's, counted in ``defects``)."""
    a = np.asarray(a)
    b = np.asarray(b)
    _same_size("images", a.shape, b.shape)
    h, w = a.shape[:2]
    cov_a = a[..., 3] > 0 if a.shape[2] == 4 else np.ones((h, w), bool)
    cov_b = b[..., 3] > 0 if b.shape[2] == 4 else np.ones((h, w), bool)
    keep = np.ones((h, w), bool) if exclude is None else ~np.asarray(exclude, bool)
    both = cov_a & cov_b & keep
    diff = np.abs(a[..., :3].astype(np.int16) - b[..., :3].astype(np.int16)).astype(np.uint8)
    dmax = diff.max(axis=2)
    dmax_both = np.where(both, dmax, 0)
    max_diff = int(dmax_both.max()) if both.any() else 0
    y, x = np.unravel_index(int(np.argmax(dmax_both)), (h, w))
    over = both & (dmax > color_tolerance)
    mismatch = over | ((cov_a != cov_b) & keep)
    depth_diff = None
    if depth_a is not None and depth_b is not None:
        dd = np.abs(depth_a.astype(np.float64) - depth_b.astype(np.float64))
        depth_diff = float(dd[both].max()) if both.any() else 0.0
        mismatch |= both & (dd > depth_tolerance)
    exact = float(np.mean(np.all(a[..., :3] == b[..., :3], axis=2) & (cov_a == cov_b)))
    cov_mis = int(((cov_a != cov_b) & keep).sum())
    ok = (cov_mis <= coverage_tolerance and not over.any()
          and (depth_diff is None or depth_diff <= depth_tolerance))
    return Comparison(ok, w, h, int(cov_a.sum()), int(cov_b.sum()), cov_mis, max_diff, (int(x), int(y)),
                      exact, int(over.sum()), depth_diff, mismatch, _heatmap(a[..., :3], diff, cov_a, cov_b, ~keep),
                      {"color_tolerance": color_tolerance, "depth_tolerance": depth_tolerance,
                       "coverage_tolerance": coverage_tolerance}, int((~keep).sum()))


def policy_for(scene) -> dict:
    """The default policy for ``scene``: 2/255 when it has a linearly filtered image texture."""
    linear = any(t.image is not None and t.filter == "linear"
                 for o in scene.objects for t in o.textures)
    return {"color_tolerance": 2 if linear else COLOR_TOLERANCE}


def compare_frames(a, b, scene=None, shaders=None, **policy) -> Comparison:
    """Compare two ``Frame``s: coverage, colour per channel, and depth.

    scene: the scene both render (``b`` the reference's frame of it, with ``shaders``: None
    for $GLPIPE_SHADERS or the shipped ones). With it, pixels of ``a`` that differ and that a
    registered defect of ``a``'s driver explains (``glpipe.reference.conformance.DRIVER_DEFECTS``:
    the defect makes them, the specification does not allow them) are reported as the driver's
    defect and left out of the verdict, as conformance mode does; without it every difference
    counts."""
    _same_size("frames", a.color.shape, b.color.shape)
    result = compare_arrays(a.color, b.color, a.depth, b.depth, **policy)
    if result or scene is None:
        return result
    from glpipe.testing import conformance
    if not any(d.exact is not None and d.applies_to(a.renderer) for d in conformance.model.DRIVER_DEFECTS):
        return result
    defect, text = conformance.exact_driver_defects(a, b, scene, shaders, {**result.policy, **policy},
                                                    result.mismatch)
    if not defect.any():
        return result
    out = compare_arrays(a.color, b.color, a.depth, b.depth, exclude=defect, **policy)
    return dataclasses.replace(out, defect_reports=conformance.defect_reports(defect, text))


class SizeMismatch(GlpipeError, ValueError):
    """Two images or frames of different sizes were compared. ``sizes`` says which, in
    words ("16x12 vs 4x4"), for callers (the CLI) that word the remedy their own way."""

    def __init__(self, message: str, sizes: str):
        super().__init__(message)
        self.sizes = sizes


def _same_size(what: str, shape_a, shape_b) -> None:
    if tuple(shape_a[:2]) != tuple(shape_b[:2]):
        sizes = f"{shape_a[1]}x{shape_a[0]} vs {shape_b[1]}x{shape_b[0]}"
        raise SizeMismatch(f"the {what} differ in size: {sizes} (width x height); compare {what} of "
                           "one size, e.g. render both with the same width and height "
                           "(glpipe.render(scene, width, height))", sizes)
