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
* alpha within the same 1/255: alpha is coverage (255 where a fragment was written, 0 where
  none was; multisampled, the covered fraction, which identical coverage makes identical), and
  a shader's own alpha is a colour channel like the others.
Colour is compared wherever both images agree on coverage, where neither draws too: there a
frame shows the clear colour, so a wrong background is a difference (where only one draws, the
pixel is a coverage mismatch). Frames mark coverage with ``Frame.mask`` (alpha > 0, or depth < 1
for a depth-only frame, whose colour is only the clear colour).
Depth images (16-bit PNGs, ``compare_depth``): coverage (65535 = nothing drawn) identical and
the depth within one step of the file (1/65535): the one unit of 2^-24 the policy allows can
round to either neighbouring step.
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
DEPTH_PNG_STEPS = 1          # steps of 1/65535 between two 16-bit depth PNGs (``compare_depth``)


@dataclass(frozen=True, eq=False)
class Comparison:
    """What ``compare`` found. Truthy when the two agree within the policy.

    coverage_a/b: pixels each image covers; coverage_mismatch: pixels covered by one only.
    max_color_diff: largest R, G or B difference (8-bit steps) over the pixels whose coverage
    agrees (both drawn, or both empty: the clear colour), at ``max_diff_at`` = (x, y), row 0 =
    top. exact_fraction: fraction of all pixels whose RGBA is identical. over_tolerance: pixels
    with an R, G or B difference beyond the tolerance. max_alpha_diff, max_alpha_at,
    alpha_over_tolerance: the same for alpha (8-bit steps; an image without alpha has 255).
    max_depth_diff: largest |depth_a - depth_b| where both cover (None for images).
    kind: "colour", or "depth" for two depth images (``compare_depth``: no colour figures).
    mismatch: (H, W) bool, pixels that break the policy. diff_image: (H, W, 3) uint8
    heatmap (amplified so a 1/255 difference is visible; coverage mismatches magenta).
    defects: pixels a registered driver defect explains (``compare_frames(..., scene=)``): left
    out of the verdict and of ``mismatch``, drawn orange; defect_reports: their reasons.
    undefined: differing pixels whose value the specification leaves undefined (a NaN on the
    way, normalize of a zero vector, an index out of bounds: ``compare_frames(..., scene=)``
    asks conformance mode's interval execution), so no renderer's value there is wrong: left
    out of the verdict and of ``mismatch``, drawn cyan; undefined_reports: their reasons.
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
    max_alpha_diff: int = 0
    max_alpha_at: tuple = (0, 0)
    alpha_over_tolerance: int = 0
    kind: str = "colour"
    undefined: int = 0
    undefined_reports: tuple = ()

    def __bool__(self) -> bool:
        return self.ok

    def summary(self) -> str:
        lines = [
            f"{'AGREE' if self.ok else 'DIFFER'}: {self.width}x{self.height}, "
            f"exact {self.exact_fraction * 100:.3f}% of pixels",
            f"  coverage: {self.coverage_a} vs {self.coverage_b} pixels, {self.coverage_mismatch} "
            f"covered by only one (allowed {self.policy.get('coverage_tolerance', 0)})",
        ]
        if self.kind == "depth":
            steps = self.policy.get("depth_steps", DEPTH_PNG_STEPS)
            lines.append(f"  depth: max difference {self.max_depth_diff * 65535:.0f} steps of 1/65535 at "
                         f"x={self.max_diff_at[0]}, y={self.max_diff_at[1]} (row 0 = top); "
                         f"{self.over_tolerance} pixels over {steps}")
            return "\n".join(lines)
        lines.append(f"  colour: max difference {self.max_color_diff}/255 at x={self.max_diff_at[0]}, "
                     f"y={self.max_diff_at[1]} (row 0 = top); {self.over_tolerance} pixels over "
                     f"{self.policy.get('color_tolerance')}/255")
        if self.max_alpha_diff:
            lines.append(f"  alpha: max difference {self.max_alpha_diff}/255 at x={self.max_alpha_at[0]}, "
                         f"y={self.max_alpha_at[1]} (row 0 = top); {self.alpha_over_tolerance} pixels over "
                         f"{self.policy.get('color_tolerance')}/255")
        if self.max_depth_diff is not None:
            lines.append(f"  depth: max difference {self.max_depth_diff:.3g} "
                         f"({self.max_depth_diff * ((1 << 24) - 1):.1f} units of 2^-24; allowed "
                         f"{self.policy.get('depth_tolerance', 0) * ((1 << 24) - 1):.0f})")
        if self.defects:
            lines.append(f"  {self.defects} pixels show a known driver defect (reported, left out of the "
                         "figures above; the reference renders what the specification requires):")
            lines += [f"    {r}" for r in self.defect_reports]
        if self.undefined:
            lines.append(f"  {self.undefined} pixels differ where the specification leaves the value undefined "
                         "(reported, left out of the figures above):")
            lines += [f"    {r}" for r in self.undefined_reports]
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("ok", "width", "height", "coverage_a", "coverage_b",
                                              "coverage_mismatch", "max_color_diff", "max_diff_at",
                                              "exact_fraction", "over_tolerance", "max_depth_diff",
                                              "defects", "max_alpha_diff", "alpha_over_tolerance",
                                              "undefined")}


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
                   coverage_tolerance: int = COVERAGE_TOLERANCE, exclude=None,
                   coverage_a=None, coverage_b=None) -> Comparison:
    """Compare two (H, W, 3|4) uint8 images: coverage (alpha > 0 where there is alpha, else
    every pixel; or ``coverage_a``/``coverage_b``, (H, W) bool, as a frame's ``mask``), R, G, B
    and alpha (255 in an image without it) within ``color_tolerance`` wherever the coverage
    agrees (both empty included), depth where both cover.
    exclude: (H, W) bool, pixels left out of every figure and of the verdict (a driver
    defect's, counted in ``defects``)."""
    a = np.asarray(a)
    b = np.asarray(b)
    _same_size("images", a.shape, b.shape)
    h, w = a.shape[:2]
    alpha_a = a[..., 3] if a.shape[2] == 4 else np.full((h, w), 255, np.uint8)
    alpha_b = b[..., 3] if b.shape[2] == 4 else np.full((h, w), 255, np.uint8)
    cov_a = alpha_a > 0 if coverage_a is None else np.asarray(coverage_a, bool)
    cov_b = alpha_b > 0 if coverage_b is None else np.asarray(coverage_b, bool)
    keep = np.ones((h, w), bool) if exclude is None else ~np.asarray(exclude, bool)
    both = cov_a & cov_b & keep
    # colour is defined everywhere: where neither image draws it is the clear colour
    agree = (cov_a == cov_b) & keep
    diff = np.abs(a[..., :3].astype(np.int16) - b[..., :3].astype(np.int16)).astype(np.uint8)
    dmax = np.where(agree, diff.max(axis=2), 0)
    max_diff = int(dmax.max())
    y, x = np.unravel_index(int(np.argmax(dmax)), (h, w))
    over = agree & (dmax > color_tolerance)
    da = np.where(agree, np.abs(alpha_a.astype(np.int16) - alpha_b.astype(np.int16)), 0).astype(np.uint8)
    max_da = int(da.max())
    ay, ax = np.unravel_index(int(np.argmax(da)), (h, w))
    alpha_over = agree & (da > color_tolerance)
    mismatch = over | alpha_over | ((cov_a != cov_b) & keep)
    depth_diff = None
    if depth_a is not None and depth_b is not None:
        dd = np.abs(depth_a.astype(np.float64) - depth_b.astype(np.float64))
        depth_diff = float(dd[both].max()) if both.any() else 0.0
        mismatch |= both & (dd > depth_tolerance)
    exact = float(np.mean(np.all(a[..., :3] == b[..., :3], axis=2) & (alpha_a == alpha_b) & (cov_a == cov_b)))
    cov_mis = int(((cov_a != cov_b) & keep).sum())
    ok = (cov_mis <= coverage_tolerance and not over.any() and not alpha_over.any()
          and (depth_diff is None or depth_diff <= depth_tolerance))
    heat = np.concatenate([diff, da[..., None]], axis=2)
    return Comparison(ok, w, h, int(cov_a.sum()), int(cov_b.sum()), cov_mis, max_diff, (int(x), int(y)),
                      exact, int(over.sum()), depth_diff, mismatch, _heatmap(a[..., :3], heat, cov_a, cov_b, ~keep),
                      {"color_tolerance": color_tolerance, "depth_tolerance": depth_tolerance,
                       "coverage_tolerance": coverage_tolerance}, int((~keep).sum()),
                      max_alpha_diff=max_da, max_alpha_at=(int(ax), int(ay)),
                      alpha_over_tolerance=int(alpha_over.sum()))


def compare_depth(a: np.ndarray, b: np.ndarray, steps: int = DEPTH_PNG_STEPS) -> Comparison:
    """Compare two (H, W) 16-bit depth images (``Frame.save(path, "depth")``: round(depth *
    65535), 65535 where nothing was drawn), as integers: coverage (< 65535) identical and the
    depth within ``steps`` of 1/65535 where both draw (the policy's one unit of 2^-24 may round
    to either neighbouring step); where neither draws both are 65535. ``max_depth_diff`` is in
    window depth (steps / 65535)."""
    a = np.asarray(a).astype(np.int32)
    b = np.asarray(b).astype(np.int32)
    _same_size("depth images", a.shape, b.shape)
    h, w = a.shape[:2]
    far = 65535
    cov_a, cov_b = a < far, b < far
    both = cov_a & cov_b
    d = np.where(both, np.abs(a - b), 0)
    y, x = np.unravel_index(int(np.argmax(d)), (h, w))
    over = both & (d > steps)
    only = cov_a != cov_b
    cov_mis = int(only.sum())
    grey = np.repeat((255 - np.clip(a, 0, far) * 255 // far).astype(np.uint8)[..., None], 3, axis=2)
    heat = np.minimum(d, 255).astype(np.uint8)[..., None]
    return Comparison(cov_mis == 0 and not over.any(), w, h, int(cov_a.sum()), int(cov_b.sum()), cov_mis, 0,
                      (int(x), int(y)), float(np.mean(a == b)), int(over.sum()), float(d.max()) / far,
                      over | only, _heatmap(grey, heat, cov_a, cov_b),
                      {"depth_steps": steps, "coverage_tolerance": 0}, kind="depth")


def policy_for(scene) -> dict:
    """The default policy for ``scene``: 2/255 when it has a linearly filtered image texture."""
    linear = any(t.image is not None and (t.mag_filter == "linear" or t.min_filter.startswith("linear")
                                          or t.min_filter.endswith("mipmap_linear"))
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
    # coverage is the frame's mask: a depth-only frame draws no alpha, only depth < 1
    masks = {"coverage_a": _mask(a), "coverage_b": _mask(b)}
    result = compare_arrays(a.color, b.color, a.depth, b.depth, **masks, **policy)
    if result or scene is None:
        return result
    from glpipe.testing import conformance
    defect = np.zeros(result.mismatch.shape, bool)
    reports = ()
    if any(d.exact is not None and d.applies_to(a.renderer) for d in conformance.model.DRIVER_DEFECTS):
        defect, text = conformance.exact_driver_defects(a, b, scene, shaders, {**result.policy, **policy},
                                                        result.mismatch)
        reports = conformance.defect_reports(defect, text)
    undefined, why = conformance.exact_undefined(a, b, scene, shaders, result.mismatch & ~defect)
    if not defect.any() and not undefined.any():
        return result
    out = compare_arrays(a.color, b.color, a.depth, b.depth, exclude=defect | undefined, **masks, **policy)
    diff = out.diff_image.copy()
    diff[undefined] = (0, 200, 255)
    return dataclasses.replace(out, defects=int(defect.sum()), defect_reports=reports, diff_image=diff,
                               undefined=int(undefined.sum()),
                               undefined_reports=conformance.undefined_reports(undefined, why))


def _mask(frame) -> np.ndarray:
    """Where ``frame`` drew: alpha > 0 or depth < 1 (``Frame.mask`` without the id pass, so a
    frame whose object_id disagreed with its colour could not hide it)."""
    return (np.asarray(frame.color)[..., 3] > 0) | (np.asarray(frame.depth) < 1)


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
