"""Conformance mode: per pixel, what the GL specification allows a conformant driver to
show for a scene, rather than the one image llvmpipe makes (``reference.render``).

Freedoms modelled, and why:

* Coverage (GL 4.6 §14.6.1): a rasterizer may snap window x, y to a grid of at least 4
  sub-pixel bits, and says how many it uses in GL_SUBPIXEL_BITS; each vertex coordinate
  may move by up to half a step, ``snap`` = 2^-(bits+1) pixel (1/32 at the minimum 4, the
  default ``SUBPIXEL_BITS`` where the driver is unknown; 1/512 at the 8 bits llvmpipe and
  desktop GPUs report; softpipe reports 4; ``glpipe.testing.conformance`` takes the frame's
  ``Frame.subpixel_bits``); an edge through two moved vertices moves at a point X by at most
  snap·(|n_x| + |n_y|)·(|1 - t| + |t|) (n: the edge's unit normal, t: where X
  projects on it). A pixel centre within that band of an edge (or exactly on it: any
  consistent fill rule is allowed) "may be either". Watertightness is required of every
  rule: where the band is that of an edge the triangle shares with a neighbour that also
  may cover the pixel, the pixel is covered by one of the two (not free to stay empty).
  A point farther than snap·√2 from the triangle is never covered (each corner moves by at
  most snap in x and y), which bounds the bands past the corners and along a degenerate
  triangle's line.
  A triangle whose area is within the snapping's reach of 0 may be culled or not, and
  under face culling may face either way: all its pixels "may be either".
* Depth (``_depth_interval``, whose docstring has the derivation and the bound per step):
  every float32 evaluation a conformant driver may make of the window depth: the corners'
  window z from clip z/w and the viewport transform (``window_error``, from gl_Position's
  own bounds), the plane through the snapped corners (or the unsnapped ones, or another
  grid's) at the sample point, its float32 set-up and evaluation in any order, fused or
  not, and the 24-bit quantisation. Any fragment
  whose interval reaches below the upper end of a fragment that surely covers the pixel
  may win its depth test (ties within the intervals are free).
* Colour (``COLOUR_MODEL`` "glsl", the default, and always with edited shaders): the GLSL
  the scene uses, the stock shaders or the user's, run over intervals
  (``reference.glsl.intervals``, ``reference.conformance_colour``), a proven bound under the
  precision GLSL 4.50 section 4.7.1 requires of each operation (+, -, * correctly rounded, /
  2.5 ulp, inversesqrt 2 ulp, exp2/log2 3 ulp, pow, sqrt and the rest inherited from their
  definitions). The vertex shader runs over intervals per vertex; its outputs are clipped and
  interpolated over the attribute sampling position (the pixel centre moved by ±snap in x
  and y: the change snapped vertices make to a plane is at most (|da/dx| + |da/dy|)·snap,
  and a perspective-correct attribute, linear-fractional in the position, takes its extremes
  at the box's corners), widened by a bound on the float32 plane set-up and evaluation; the
  fragment shader runs over those intervals. Where a comparison's operand intervals overlap
  (the specular gate, a spot cutoff, a user's ``step`` or ``if``) both outcomes are allowed
  (``LIGHT_GATE``): both sides of a branch run, stores and phis hull, a possible discard
  leaves the fragment "may be missing". Texture lookups take every texel (nearest) or the
  filter at the corners of the weight box (bilinear, 8 sub-texel bits) the coordinate
  interval reaches (``TEXEL``). Fragments whose interval is wider than 1/255 run again over
  2x2 and 4x4 sub-boxes of the sampling box, against the dependency problem of interval
  arithmetic. NaN or an undefined result (x/0, log of a non-positive) is any value
  (``UNDEFINED``), as is normalize of a vector whose length may be 0 (``UNDEFINED_NORMALIZE``:
  a light exactly at a vertex) and an index out of bounds (``UNDEFINED_INDEX``), for the
  whole fragment (a NaN may go on as NaN past a later clamp). Unsupported constructs (trigonometric built-ins, an index or switch on an
  int derived from a float interval) raise a ``ShaderError`` naming file:line.
* Colour, ``colour="hull"`` (the model before; stock shaders only, not a proven bound): the
  stock shading (``reference.shade``, ``reference.lighting``) evaluated under a set of
  perturbations whose hull stands for the driver's freedoms:
  - the attribute sampling position: the four corners of the ±snap box;
  - the lighting's comparisons: every light position moved by ±LIGHT_NUDGE (relative) along
    each axis (six evaluations);
  - texture filtering: coordinates moved by ±TEXEL_NUDGE texels;
  - rounding: every value widened by ``ROUND_ABS`` absolute (1024·2^-24).
* Either colour model then converts to 8 bits with either neighbour at a tie.

* Multisampling (``samples`` > 1): every sample is classified, depth-tested (its depth
  plane at the sample position) and watertight-paired as a pixel of its own, at
  ``STANDARD_SAMPLE_POSITIONS`` (an assumption: GL 4.6 §14.3.1 leaves the positions to the
  implementation; these are Direct3D's and Vulkan's standard ones, llvmpipe's, and the
  desktop GPUs' default; pass ``sample_positions`` for others). The shading, once per
  (triangle, pixel) or per sample, may be evaluated "anywhere within the pixel" (GL 4.6
  §14.6.6), so its sampling position moves by ±(0.5 + snap) px (the centre and the corners
  of three nested boxes, ±snap, half and all of that reach, with the other perturbations,
  are evaluated: exact for a linear value, not a bound for a peak or a texture aliased
  inside the pixel); ``shading_position="centre"`` assumes the pixel
  centre instead (Direct3D's rule and llvmpipe's; far narrower where the colour changes
  steeply). The resolve (glBlitFramebuffer, GL 4.6 §18.3.1: colour "resolved in an
  implementation-dependent manner", depth "between the minimum and maximum depth values in
  the pixel"): ``resolve="mean"`` assumes the samples' 8-bit values averaged and converted
  to 8 bits (either neighbour at a tie), what every implementation we know does;
  ``"hull"`` allows anything between the samples' extremes. Alpha, the covered fraction,
  lies between the surely and the possibly covered samples' counts; depth within the hull
  of the samples' intervals.
* Alpha, single-sample: every colour write sets the shader's alpha (1, so 255, in the stock
  shaders) and the clear leaves 0, so a surely covered pixel has 255, a surely empty one 0 and
  a "may be either" one either, never a value between; edited shaders that write another alpha
  have its interval from the interval run (``Allowed.drawn_alpha_lo``/``hi``, 8-bit, either
  neighbour at a tie). ``outside`` counts a wrong alpha as a coverage violation ("alpha").
* Passes (``ids=True``): per pixel, the (object, face) of every fragment that may win its
  depth test, and the clear value -1 where the pixel is not surely covered (single-sample,
  as the passes are). The depth pass is the frame's depth, checked against the depth
  interval; normals and texture coordinates are not modelled.

Multisampled frames take their colour intervals from the ``colour="hull"`` model (stock
shaders only; edited shaders with samples > 1 are refused): the interval execution's sampling
box is the single-sample ±snap one. Blended objects are the exception: their colour and alpha
come from the interval execution over the pixel's whole shading reach
(``_sample_fragments_glsl``), blended per sample (``conformance_blend``).

Not modelled (out of scope here): multisampled renders with edited shaders, the normal and
texcoord passes, and lines/points.

Driver defects (``DRIVER_DEFECTS``): where a known defect of the driver in use explains a
pixel, the allowed set stays what the specification requires and the check reports the pixel
as the driver's defect, with the reason, instead of counting it as a violation (or copying
it). Each defect computes the set its driver makes (``allowed(..., lit_as_back=True)`` for
softpipe's facing defect; an empty frame for softpipe's gl_PrimitiveID defect); a pixel is
the defect's when it lies in that set and outside the specification's, so a defect never
hides an error it does not explain.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import prepare, texture_slots

from . import clip, shade, texture, transform

F32 = np.float32

SUBPIXEL_BITS_MIN = 4                               # GL 4.6 §14.6.1 (GL_SUBPIXEL_BITS >= 4)
# the default where the driver is unknown (a saved image): the minimum, which holds for every
# conformant driver; a Frame from GL carries its driver's GL_SUBPIXEL_BITS (8 on llvmpipe,
# softpipe and desktop GPUs), which ``glpipe.testing.conformance`` passes here
SUBPIXEL_BITS = SUBPIXEL_BITS_MIN
# Multisampling: the standard sample positions (pixels from the lower-left corner, y up),
# those of Direct3D 10.1+ and Vulkan's standardSampleLocations, which llvmpipe
# (lp_sample_pos_4x) and the desktop GPUs' GL drivers use by default; GL leaves them to the
# implementation (GL 4.6 §14.3.1, GetMultisamplefv(SAMPLE_POSITION)): pass others as
# ``sample_positions``.
STANDARD_SAMPLE_POSITIONS = {
    2: ((0.75, 0.75), (0.25, 0.25)),
    4: ((0.375, 0.125), (0.875, 0.375), (0.125, 0.625), (0.625, 0.875)),
}
RESOLVES = ("mean", "hull")
# where a multisampled pixel's shader inputs may be evaluated: "anywhere" in the pixel (GL 4.6
# §14.6.6), or at its "centre" (Direct3D's rule for inputs without centroid/sample, and
# llvmpipe's: narrower, but an assumption beyond the GL specification)
SHADING_POSITIONS = ("anywhere", "centre")
EDGE_REACH = 1.0                                    # px: a "may be either" pixel's centre to an edge
ROUND_ABS = 1024.0 * 2.0 ** -24                     # colour, absolute, before the 8-bit conversion
LIGHT_NUDGE = 2.0 ** -16                            # relative move of each light position
TEXEL_NUDGE = 2.0 ** -9                             # texels: half a step of 8 sub-texel bits
MAX_FRAGMENTS = 1 << 20                             # candidate fragments handled at a time
# the colour model: "glsl", the interval execution of the shaders (reference.conformance_colour,
# a proven bound); "hull", the perturbed stock shading (stock shaders only)
COLOUR_MODEL = "glsl"

# coverage classes
NOT_COVERED, COVERED, EITHER = 0, 1, 2

# reason flags (Allowed.reason), why a pixel's set is wider than one value
EDGE = 1            # a pixel centre within the snapping band of an edge
DEPTH_TIE = 2       # more than one fragment may win the depth test
LIGHT_GATE = 4      # a comparison (specular gate, spot cutoff, a shader's step or if) may go either way
SAMPLE_POSITION = 8  # the attribute sampling position (steep gradient, texel or cutoff boundary)
TEXEL = 16          # texture filtering precision (texel boundary, bilinear weight)
ROUNDING = 32       # the 8-bit conversion of a value at (or within rounding of) a tie
UNDEFINED = 64      # the shading is NaN: the specification leaves the result undefined
DRIVER_DEFECT = 128  # a known defect of the driver (reported, not copied): DRIVER_DEFECTS
UNDEFINED_NORMALIZE = 256   # normalize of a vector whose length may be 0: any value
UNDEFINED_INDEX = 512       # an index out of bounds: any value
BLEND = 1024        # blended layers: each layer's result either 8-bit neighbour of the exact blend
DISCARD = 2048      # the shader may or may not discard the fragment (a cut-out's alpha near its cutoff)
REASONS = {EDGE: "triangle edge", DEPTH_TIE: "depth tie", LIGHT_GATE: "a comparison either way (specular gate, spot cutoff, step)",
           SAMPLE_POSITION: "sampling position", TEXEL: "texture filtering", ROUNDING: "rounding tie",
           UNDEFINED: "undefined by the specification (NaN: 0/0, inf - inf, x/0, log or sqrt of a negative; any value)",
           DRIVER_DEFECT: "driver defect",
           UNDEFINED_NORMALIZE: "undefined by the specification: normalize of a zero vector (its length may be 0 in "
                                "float32; GLSL 4.60 §8.5; any value)",
           UNDEFINED_INDEX: "undefined by the specification: an array or vector index out of bounds (GLSL 4.60 §5.9, "
                            "robust access not required; any value)",
           DISCARD: "the shader may or may not discard (alpha_cutoff, discard): the fragment may be missing",
           BLEND: "blended layers (GL 4.6 §17.3.6: the blend as if in floating point, each layer's result "
                  "either 8-bit value nearest it)"}

def _draws_nothing_with_primitive_id(frame, allowed) -> np.ndarray:
    """softpipe rasterizes nothing for a fragment shader that reads gl_PrimitiveID without
    a geometry shader (measured with a 3-line shader: the same draw without it fills the
    triangle; GL_NO_ERROR either way), which the face_id pass does: a frame with id passes
    that drew no pixel at all."""
    has_ids = getattr(frame, "object_id", None) is not None or getattr(frame, "face_id", None) is not None
    empty = not (np.asarray(frame.color)[..., 3] > 0).any() and (np.asarray(frame.depth) >= 1).all()
    return np.full(allowed.coverage.shape, has_ids and empty)



def reason_text(flags: int) -> str:
    """Words for a reason bit set; "shading value" when no freedom applies."""
    words = [text for bit, text in REASONS.items() if flags & bit]
    return ", ".join(words) if words else "shading value"


@dataclass(frozen=True, eq=False)
class AllowedIds:
    """The passes' allowed set (single-sample, as the passes are): per pixel the (object,
    face) of every fragment that may win its depth test, and the clear value -1 where the
    pixel may stay empty.

    pixel: (m,) int64 flat index, top row first (y * W + x), sorted; object_id, face_id:
    (m,) int64, the object's index in scene.objects and the face's in its mesh (through
    clipping); clear: (H, W) bool, -1 is allowed (the pixel is not surely covered)."""

    pixel: np.ndarray
    object_id: np.ndarray
    face_id: np.ndarray
    clear: np.ndarray

    def contains(self, object_id=None, face_id=None) -> np.ndarray:
        """(H, W) bool: the frame's ids (either or both (H, W) arrays) lie in the set."""
        shape = self.clear.shape
        n = shape[0] * shape[1]
        got = np.arange(n, dtype=np.int64)
        want = self.pixel
        for mine, theirs in ((object_id, self.object_id), (face_id, self.face_id)):
            if mine is None:
                continue
            mine = np.asarray(mine, np.int64).reshape(-1)
            top = int(max(theirs.max(initial=0), mine.max(initial=0))) + 2
            if (int(got.max(initial=0)) + 1) * top >= 2 ** 62:
                raise ValueError("conformance: too many ids to check at once")
            got = got * top + (mine + 1)
            want = want * top + (theirs + 1)
        drawn = np.isin(got, want)
        empty = np.ones(n, bool)
        for mine in (object_id, face_id):
            if mine is not None:
                empty &= np.asarray(mine).reshape(-1) == -1
        return (drawn | (empty & self.clear.reshape(-1))).reshape(shape)


@dataclass(frozen=True, eq=False)
class Allowed:
    """What the specification allows per pixel, images top row first (as ``Frame``).

    coverage: (H, W) uint8, NOT_COVERED (0) / COVERED (1) / EITHER (2); multisampled: COVERED
        where a sample surely is, NOT_COVERED where none may be
    depth_lo, depth_hi: (H, W) float64 window depth in [0, 1], the interval the winning
        fragment's depth may have (1.0, the clear value, where nothing may be drawn);
        multisampled: the hull of the pixel's samples' (the depth resolve's freedom), or
        with ``msaa_depth="center"`` the single-sample set's (the depth at the pixel centre)
    color_lo, color_hi: (H, W, 3) uint8, per channel the inclusive interval of 8-bit values
    reason: (H, W) uint16, bit set of the flags above (``reason_text``)
    value: (H, W, 3) float32, the colour the unperturbed shading gives in [0, 1] (for reports)
    edge_distance: (H, W) float32, px from the pixel centre to the nearest projected edge of
        a triangle that may cover it (inf where none); single-sample only
    edge_crossing: (H, W) int8, the axis across that nearest edge (1: x, the edge is mostly
        vertical; 0: y), -1 where none; edge_nearest: (H, W) int64 its edge id
    ids: ``AllowedIds`` of the passes, when asked (``allowed(..., ids=True)``)
    samples: samples per pixel modelled; alpha_lo, alpha_hi: (H, W) uint8, the resolved
        alpha's interval (the covered fraction) where samples > 1, else None;
    drawn_alpha_lo, drawn_alpha_hi: single-sample, (H, W) uint8, the alpha a fragment drawn
        there may have where a shader writes alpha other than 1 (edited shaders); None: 255,
        every fragment writes alpha 1 (the alpha is then 255 where drawn, 0 where not);
        sample_coverage: (S, H, W) uint8, each sample's class
    scene, subpixel_bits: what it was computed from (``allowed`` sets them), so a driver
        defect (``DRIVER_DEFECTS``) can compute the set its driver makes of the same scene
    """

    coverage: np.ndarray
    depth_lo: np.ndarray
    depth_hi: np.ndarray
    color_lo: np.ndarray
    color_hi: np.ndarray
    reason: np.ndarray
    value: np.ndarray
    edge_distance: np.ndarray | None = None
    edge_crossing: np.ndarray | None = None
    edge_nearest: np.ndarray | None = None
    ids: AllowedIds | None = None
    samples: int = 1
    alpha_lo: np.ndarray | None = None
    alpha_hi: np.ndarray | None = None
    sample_coverage: np.ndarray | None = None
    drawn_alpha_lo: np.ndarray | None = None
    drawn_alpha_hi: np.ndarray | None = None
    scene: object = dataclasses.field(default=None, repr=False)
    subpixel_bits: int = SUBPIXEL_BITS

    @property
    def width(self) -> int:
        return self.coverage.shape[1]

    @property
    def height(self) -> int:
        return self.coverage.shape[0]

    def widths(self) -> dict:
        """Tightness figures: over covered pixels, the fraction whose colour interval is at
        most 2/255 wide (all channels) and the 99th percentile width; "may be either" pixels,
        and where they lie: ``either_off_edge`` of them farther than ``EDGE_REACH`` from
        every projected edge, ``either_runs`` pairs of them side by side across the edge
        nearest both (a band two pixels wide); ``edges_ok`` when both are 0."""
        cov = self.coverage == COVERED
        if self.sample_coverage is not None:
            cov = (self.sample_coverage == COVERED).all(axis=0)     # every sample surely covered
        either = self.coverage == EITHER
        w = (self.color_hi.astype(np.int16) - self.color_lo.astype(np.int16)).max(axis=2)
        wc = w[cov]
        out = {"covered": int(cov.sum()), "either": int(either.sum()),
               "within_2": float(np.mean(wc <= 2)) if wc.size else 1.0,
               "p99_width": int(np.percentile(wc, 99, method="higher")) if wc.size else 0,
               "max_width": int(wc.max()) if wc.size else 0}
        if self.edge_distance is not None:
            # a fragment the shader may discard is "either" along the cut-out's outline, not an edge
            either = either & ((self.reason & DISCARD) == 0)
            off = int((either & ~(self.edge_distance <= EDGE_REACH)).sum())
            runs = 0
            for axis, (a, b) in ((1, (np.s_[:, :-1], np.s_[:, 1:])), (0, (np.s_[:-1, :], np.s_[1:, :]))):
                pair = (either[a] & either[b] & (self.edge_nearest[a] == self.edge_nearest[b])
                        & (self.edge_crossing[a] == axis) & (self.edge_crossing[b] == axis))
                runs += int(pair.sum())
            out.update(either_off_edge=off, either_runs=runs, edges_ok=off == 0 and runs == 0)
        return out


def vertex_snap(subpixel_bits: int) -> float:
    """Pixels a window coordinate may move by on a grid of ``subpixel_bits`` bits."""
    return 0.5 / (1 << int(subpixel_bits))


def sample_positions_for(samples: int, sample_positions=None) -> np.ndarray:
    """(S, 2) float64 sample positions from the pixel's lower-left corner (window y up):
    ``sample_positions`` as given, else the standard ones (``STANDARD_SAMPLE_POSITIONS``);
    the pixel centre alone for one sample."""
    from glpipe.errors import UsageError
    if sample_positions is not None:
        pos = np.asarray(sample_positions, np.float64)
        if pos.shape != (samples, 2) or not ((pos >= 0) & (pos < 1)).all():
            raise UsageError(f"conformance: sample_positions must be {samples} (x, y) pairs in [0, 1), "
                             f"got shape {pos.shape}")
        return pos
    if samples == 1:
        return np.array([[0.5, 0.5]])
    if samples not in STANDARD_SAMPLE_POSITIONS:
        raise UsageError(f"conformance: no standard sample positions for {samples} samples; "
                         f"pass sample_positions")
    return np.asarray(STANDARD_SAMPLE_POSITIONS[samples], np.float64)


def allowed(scene, width: int | None = None, height: int | None = None,
            subpixel_bits: int = SUBPIXEL_BITS, samples: int = 1, sample_positions=None,
            resolve: str = "mean", ids: bool = False, shading_position: str = "anywhere",
            lit_as_back: bool = False, shaders=None, colour: str | None = None,
            msaa_depth: str = "sample0") -> Allowed:
    """The allowed set of a colour render of ``scene`` (see the module).

    subpixel_bits: the driver's GL_SUBPIXEL_BITS (the specification's minimum, 4, the
    default, holds for every driver); the snapping band of edges and of the attribute
    sampling position follows it.
    samples > 1: multisampled, each sample classified at ``sample_positions`` (default the
    standard ones) and the pixel resolved by ``resolve``: "mean" (the samples averaged, as
    every implementation we know does) or "hull" (anything between the samples' extremes:
    what GL 4.6 §18.3.1 literally allows, "resolved in an implementation-dependent manner").
    shading_position (samples > 1): "anywhere" in the pixel (the specification), or the
    "centre" (``SHADING_POSITIONS``).
    ids: also the passes' sets (``Allowed.ids``; single-sample, as the passes are).
    msaa_depth (samples > 1): what the frame's depth holds (``Frame.msaa_depth``): "center",
    the single-sample render's, so its intervals are the single-sample set's; "nearest" or
    "sample0", a resolve of the samples, within the hull of their intervals.
    lit_as_back: not what the specification allows but what softpipe's defect makes
    (``DRIVER_DEFECTS``): every fragment of a two-sided Phong object lit as a back face
    (its normal negated), whichever way it faces; culling still follows the true facing.
    shaders: the shader directory the GL render used (None: $GLPIPE_SHADERS, else the shipped
    shaders). colour: "glsl" (the interval execution of the shaders, a proven bound) or
    "hull" (the perturbed stock shading, stock shaders only); None: ``COLOUR_MODEL`` for a
    single-sample render, "hull" for a multisampled one or a scene with a mipmapped texture
    (its levels allowed per lookup: ``_level_variants``), and always "glsl" with edited shaders."""
    from glpipe.errors import UsageError
    from glpipe.scene import blending
    from .render import uses_glsl
    edited = bool(shaders) or uses_glsl(shaders)
    if colour is None:
        colour = "hull" if int(samples) > 1 and not edited else COLOUR_MODEL
        if not edited and _has_mipmaps(scene):
            colour = "hull"         # the interval execution has no level of detail (docs/mipmaps.md)
    if colour not in ("glsl", "hull"):
        raise UsageError(f"conformance: colour={colour!r}; use 'glsl' or 'hull'")
    if edited:
        colour = "glsl"
    if colour == "glsl" and int(samples) > 1:
        raise UsageError("conformance: a multisampled render's colour intervals come from the stock "
                         "shading (colour='hull'); with edited shaders (--shaders, GLPIPE_SHADERS) check "
                         "a multisampled render in exact mode, or render it with samples=1")
    if subpixel_bits < SUBPIXEL_BITS_MIN:
        raise UsageError(f"conformance: subpixel_bits={subpixel_bits} is below the GL minimum of "
                         f"{SUBPIXEL_BITS_MIN}; pass the driver's GL_SUBPIXEL_BITS")
    if shading_position not in SHADING_POSITIONS:
        raise UsageError(f"conformance: shading_position must be one of {', '.join(SHADING_POSITIONS)}, "
                         f"got {shading_position!r}")
    if resolve not in RESOLVES:
        raise UsageError(f"conformance: resolve must be one of {', '.join(RESOLVES)}, got {resolve!r}")
    samples = int(samples)
    offsets = sample_positions_for(samples, sample_positions)
    snap = vertex_snap(subpixel_bits)
    prep = prepare(scene, width, height, False)
    W, H = prep.width, prep.height
    draw_order = blending.draw_order(scene, prep)
    _check_blending(scene, draw_order, samples, colour, ids)
    parts, colour_parts, blended_parts = [], [], []
    order = edge_base = colours = 0
    for object_index in draw_order:
        draw = prep.draws[object_index]
        if draw.obj.blended:
            # the colour and alpha from the interval execution whatever ``colour`` (multisampled,
            # the opaque objects' is the hull model's): over the pixel's shading reach
            reach = snap + (0.5 if samples > 1 and shading_position == "anywhere" else 0.0)
            for f in _draw_fragments(draw, prep, W, H, snap, offsets, reach, lit_as_back, "glsl", shaders):
                blended_parts.append({"pixel": f["pixel"], "order": f["order"] + order,
                                      "mode": np.full(len(f["pixel"]), BLEND_MODES.index(draw.obj.blend)),
                                      "sure": f["definite"], "z_lo": f["z_lo"], "z_hi": f["z_hi"],
                                      "c_lo": f["c_lo"], "c_hi": f["c_hi"], "a_lo": f["a_lo"], "a_hi": f["a_hi"],
                                      **({"sample": f["sample"]} if "sample" in f else {})})
            order += draw.obj.mesh.n_faces
            continue
        top = edge_base
        for f in _draw_fragments(draw, prep, W, H, snap, offsets,
                                 snap + (0.5 if shading_position == "anywhere" else 0.0), lit_as_back, colour, shaders):
            f["order"] = f["order"] + order
            f["object"] = np.full(len(f["order"]), object_index, np.int64)
            top = max(top, edge_base + int(f["edge_id"].max(initial=-1)) + 1)
            f["edge_id"] = f["edge_id"] + edge_base      # edges are shared within one object
            if "colour" in f:                             # multisampled: one shading per (triangle, pixel)
                colour = f.pop("colour")
                f["cidx"] = f["cidx"] + colours
                colours += len(colour["c_lo"])
                colour_parts.append(colour)
            parts.append(f)
        order += draw.obj.mesh.n_faces
        edge_base = top
    background = np.asarray(prep.background, np.float64)
    if samples == 1:
        out = _resolve(parts, W, H, background, ids=ids)
        if blended_parts:
            from . import conformance_blend
            frags = {k: np.concatenate([q[k] for q in blended_parts]) for k in blended_parts[0]}
            out = conformance_blend.apply_layers(out, frags, list(BLEND_MODES), W, H)
        return dataclasses.replace(out, scene=scene, subpixel_bits=int(subpixel_bits))
    blended = None
    if blended_parts:
        blended = {k: np.concatenate([q[k] for q in blended_parts]) for k in blended_parts[0]}
    out = _resolve_samples(parts, colour_parts, W, H, background, samples, resolve, blended)
    if ids or msaa_depth == "center":
        # the passes, and the depth at the pixel centres: a single-sample render's
        single = allowed(scene, width, height, subpixel_bits, ids=ids)
        if ids:
            out = dataclasses.replace(out, ids=single.ids)
        if msaa_depth == "center":
            out = dataclasses.replace(out, depth_lo=single.depth_lo, depth_hi=single.depth_hi)
    return dataclasses.replace(out, scene=scene, subpixel_bits=int(subpixel_bits))


BLEND_MODES = ("alpha", "premultiplied", "additive", "multiply")


def _check_blending(scene, draw_order, samples: int, colour: str, ids: bool) -> None:
    """Refuse what conformance mode does not model of blending and cut-outs
    (``reference.conformance_blend``), saying why."""
    from glpipe.errors import UsageError
    from glpipe.scene.blending import per_fragment
    objs = scene.objects
    special = [i for i in draw_order if per_fragment(objs[i])]
    if not special:
        return
    why = None
    if samples > 1 and any(not objs[i].blended for i in special):
        why = ("multisampled cut-out objects, or objects that write no depth (the multisampled opaque "
               "objects' colour model has no alpha test)")
    elif samples == 1 and colour != "glsl":
        why = "colour='hull' (the alpha and the cut-out's discard come from the interval execution, colour='glsl')"
    elif ids:
        why = "the passes (refused for such objects)"
    else:
        bad = [i for i in special if objs[i].blended and objs[i].depth_write]
        if bad:
            why = f"blended objects that write depth (objects {bad[:5]}; set depth_write = false)"
        bad = [i for i in special if not objs[i].blended and not objs[i].depth_write]
        if bad and why is None:
            why = f"opaque objects that write no depth (objects {bad[:5]})"
        first = next((k for k, i in enumerate(draw_order) if objs[i].blended), len(draw_order))
        late = [i for i in draw_order[first:] if not objs[i].blended]
        if late and why is None:
            why = (f"opaque objects drawn after blended ones (objects {late[:5]}; use transparency = "
                   "\"sorted\" or list the blended objects last)")
    if why is not None:
        raise UsageError(f"conformance mode does not model blending with {why}: check the scene in exact "
                         "mode, where the reference reproduces llvmpipe's blending bit for bit "
                         "(see docs/blending.md)")


def _light_variants(prep):
    """Prepared copies with every light position nudged along ±x, ±y, ±z."""
    L = prep.lights
    if len(L) == 0:
        return []
    pos = np.asarray(L.position, np.float64)
    size = np.maximum(np.abs(pos[:, :3]).max(axis=1, keepdims=True), 1.0)
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            p = pos.copy()
            p[:, axis] += sign * LIGHT_NUDGE * size[:, 0]
            directional = p[:, 3] == 0
            p[directional, :3] /= np.linalg.norm(p[directional, :3], axis=1, keepdims=True)
            out.append(dataclasses.replace(prep, lights=dataclasses.replace(L, position=p.astype(F32))))
    return out


def _has_mipmaps(scene) -> bool:
    return any(not t.is_procedural and t.mipmapped for o in scene.objects for t in o.textures)


def refuse_level_of_detail(slots, glsl: bool = False) -> None:
    """Conformance mode's set for a mipmapped lookup is the hull of the levels GL 4.6 §8.14 allows
    (``_level_variants``), for the hand-written shading with the same minification and
    magnification image filter only; a texture whose filters differ, or any mipmapped texture
    under colour="glsl" (the interval execution), is refused, not answered with the driver's one
    value."""
    from glpipe.errors import UsageError
    for s in slots:
        t = s.texture
        if not s.kind and (t.single_filter is None and (glsl or t.min_filter.split("_")[0] != t.mag_filter)):
            raise UsageError(f"conformance: texture {t.source!r} has min_filter {t.min_filter!r} and mag_filter "
                             f"{t.mag_filter!r}; conformance mode supports mipmaps only with the same image filter for "
                             "minification and magnification, and not with colour=\"glsl\"; compare this scene "
                             "against the reference in exact mode (docs/mipmaps.md)")


def _draw_fragments(draw, prep, W, H, snap, offsets=None, shading_reach=None, lit_as_back=False, colour="hull", shaders=None):
    """Candidate fragments of one object: dicts of per-fragment arrays (see ``_resolve``)."""
    obj = draw.obj
    mesh = obj.mesh
    slots = texture_slots(obj)
    refuse_level_of_detail(slots, glsl=colour == "glsl")
    vin = vertex_input(mesh)
    T = mesh.n_faces
    stage = None
    if colour == "glsl":
        # the interval execution of the object's GLSL (reference.conformance_colour)
        from . import conformance_colour
        from .glsl import program_model
        program = program_model(draw, prep, slots, shaders)
        pos_clip, ivo = conformance_colour.vertex_intervals(program, draw, prep, slots, vin, mesh)
        stage = conformance_colour.FragmentStage(program, draw, prep, slots)
        values = ivo.corners()
        cv = vin.corner_vertex.reshape(T, 3)
    else:
        verts = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        pos_clip = verts.pos_clip
        preps = [prep] + _light_variants(prep)
        outs = [shade.vertex_outputs(draw, p, verts, vin, mesh, slots) for p in preps]
        K = outs[0].unique.shape[1]
        cv = outs[0].corner_vertex.reshape(T, 3)
        values = np.concatenate([o.corners(0, T) for o in outs], axis=2)
        flat = np.tile(outs[0].flat, len(outs))
        if flat.any():
            values[:, :, flat] = values[:, :1, flat]
    clipped = clip.clip_triangles(pos_clip[cv], values)
    window = transform.viewport_transform(clipped.pos_clip, W, H, clipped.made)
    # how far a conformant driver's window corners may lie from these (_depth_interval)
    if stage is not None and ivo.pos_lo is not None:
        c_err = clip_error(pos_clip, ivo.pos_lo, ivo.pos_hi)
    else:
        c_err = clip_error(pos_clip, draw=draw, positions=vin.positions)
    tri_err = c_err[cv].max(axis=1)                       # (T, 4): the source triangle's worst corner
    werr = window_error(clipped.pos_clip, np.broadcast_to(tri_err[clipped.source][:, None, :],
                                                          clipped.pos_clip.shape), clipped.made, W, H)
    werr = np.concatenate([werr, exact_window_z(clipped.pos_clip)[..., None]], axis=2)
    cvals = clipped.values if stage is None else conformance_colour.widen_clipped(clipped.values, clipped.made, ivo)
    finite = np.isfinite(window).all(axis=(1, 2))
    if stage is None:
        # a triangle whose vertex values are not finite (normalize(L - P) with a light at a
        # vertex: undefined) is still drawn: its colour is undefined there, any value
        # (``_colour_interval``'s NaN), not its coverage
        cvals = np.where(np.isfinite(cvals), cvals, np.nan).astype(cvals.dtype, copy=False)
    window, vals, source, werr = window[finite], cvals[finite], clipped.source[finite], werr[finite]
    if not len(window):
        return
    xy = window[:, :, :2].astype(np.float64)
    area2 = ((xy[:, 1, 0] - xy[:, 0, 0]) * (xy[:, 2, 1] - xy[:, 0, 1])
             - (xy[:, 2, 0] - xy[:, 0, 0]) * (xy[:, 1, 1] - xy[:, 0, 1]))
    edge_len = np.linalg.norm(xy[:, [1, 2, 0]] - xy, axis=2)
    # moving each corner by snap in x and y changes 2·area by at most 2·snap·Σ|edges|·√2
    area_reach = 2.0 * np.sqrt(2.0) * snap * edge_len.sum(axis=1) + 2.0 ** -20 * (W + H) ** 2
    ambiguous = np.abs(area2) <= area_reach
    front = area2 > 0
    keep = np.ones(len(window), bool)
    if obj.cull == "back":
        keep = front | ambiguous
    elif obj.cull == "front":
        keep = ~front | ambiguous
    idx = np.flatnonzero(keep)
    window, vals, source, xy, werr = window[idx], vals[idx], source[idx], xy[idx], werr[idx]
    area2, ambiguous, front = area2[idx], ambiguous[idx], front[idx]
    # the facing the shading sees: the true one, or "back" everywhere under softpipe's defect
    lit_front = front & ~(lit_as_back and obj.two_sided and obj.shading == "phong")
    edge_id, forward = _edge_ids(window)
    # which side of its edge (in the edge's canonical direction) each triangle lies on
    edge_side = np.where(forward == (area2 > 0)[:, None], 1, -1).astype(np.int8)
    # the axis a run across each edge goes along: x (1) for a mostly vertical edge, else y (0)
    d_edge = xy[:, [1, 2, 0]] - xy
    crossing = (np.abs(d_edge[..., 1]) > np.abs(d_edge[..., 0])).astype(np.int8)
    # float32 window positions stand for the exact ones: their error (a few ulps of
    # coordinates below W + H) is far inside the band
    slack = 2.0 ** -18 * (W + H)
    x0 = np.clip(np.floor(xy[:, :, 0].min(axis=1) - 1), 0, W - 1).astype(np.int64)
    x1 = np.clip(np.ceil(xy[:, :, 0].max(axis=1) + 1), 0, W - 1).astype(np.int64)
    y0 = np.clip(np.floor(xy[:, :, 1].min(axis=1) - 1), 0, H - 1).astype(np.int64)
    y1 = np.clip(np.ceil(xy[:, :, 1].max(axis=1) + 1), 0, H - 1).astype(np.int64)
    nx, ny = x1 - x0 + 1, y1 - y0 + 1
    boxes = nx * ny
    ends = np.cumsum(boxes)
    lo = 0
    while lo < len(boxes):
        before = ends[lo - 1] if lo else 0
        hi = max(int(np.searchsorted(ends, before + MAX_FRAGMENTS, side="right")), lo + 1)
        sl = slice(lo, hi)
        tri = np.repeat(np.arange(lo, hi), boxes[sl])
        k = np.arange(len(tri)) - np.repeat(np.cumsum(boxes[sl]) - boxes[sl], boxes[sl])
        px = x0[tri] + k % nx[tri]
        py = y0[tri] + k // nx[tri]
        if offsets is None or len(offsets) == 1:
            f = _classify(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap)
            if f is None:
                lo = hi
                continue
            c, definite, near, amb, edist, ek = f
            t, fx, fy = tri[c], px[c], py[c]
            if stage is None:
                c_lo, c_hi, reason, value = _colour_interval(draw, preps, outs, slots, window, vals, lit_front, K,
                                                             t, fx, fy, snap)
            else:
                c_lo, c_hi, reason, value, k_may, k_must = _colour_interval_glsl(
                    stage, ivo, window, vals, lit_front, amb, t, fx, fy, snap, W + H)
                if ivo.undefined is not None:
                    # the vertex stage's undefined results reach the fragments as unbounded
                    # inputs: name what made them so
                    from .glsl import intervals as ivm
                    for kind, bit in ((ivm.ZERO_NORMALIZE, UNDEFINED_NORMALIZE), (ivm.BAD_INDEX, UNDEFINED_INDEX)):
                        hit = ivo.undefined[kind][cv].any(axis=1)[source[t]] & ((reason & UNDEFINED) > 0)
                        reason[hit] = (reason[hit] & ~np.uint16(UNDEFINED)) | bit
                # a fragment the shader surely discards is no candidate; one it may discard may
                # be missing: never a sure cover, nor half of a watertight pair
                keep = ~k_must
                t, fx, fy, definite, near, amb = t[keep], fx[keep], fy[keep], definite[keep], near[keep], amb[keep]
                c_lo, c_hi, reason, value, k_may = c_lo[keep], c_hi[keep], reason[keep], value[keep], k_may[keep]
                edist, ek = edist[keep], ek[keep]
                definite = definite & ~k_may
                amb = amb | k_may
                reason[k_may] |= DISCARD
                if not len(t):
                    lo = hi
                    continue
            z_lo, z_hi = _depth_interval(window, t, fx, fy, snap, werr=werr, size=max(W, H))
            yield {"pixel": fy * W + fx, "tri": t, "order": source[t], "face": source[t],
                   "definite": definite, "near_edge": near, "ambiguous": amb, "edge_id": edge_id[t],
                   "edge_side": edge_side[t], "z_lo": z_lo, "z_hi": z_hi,
                   "c_lo": c_lo[:, :3], "c_hi": c_hi[:, :3], "reason": reason, "value": value,
                   "a_lo": c_lo[:, 3] if c_lo.shape[1] == 4 else np.ones(len(t)),
                   "a_hi": c_hi[:, 3] if c_hi.shape[1] == 4 else np.ones(len(t)),
                   "edge_dist": edist, "edge_near": edge_id[t, ek], "edge_axis": crossing[t, ek]}
        elif stage is not None:
            yield from _sample_fragments_glsl(stage, ivo, window, vals, lit_front, source, xy, area2, ambiguous,
                                              edge_id, tri, px, py, slack, snap, offsets, W, H, shading_reach,
                                              werr)
        else:
            yield from _sample_fragments(draw, preps, outs, slots, window, vals, lit_front, K, source, xy, area2,
                                         ambiguous, edge_id, edge_side, tri, px, py, slack, snap, offsets, W,
                                         shading_reach, werr, max(W, H))
        lo = hi


def _classified_samples(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap, offsets):
    """Each sample's classification at its offset ``[(sample, ox, oy, _classify's tuple)]``
    for the samples some candidate may cover, and the union of those candidates' indices."""
    per = []
    for s, (ox, oy) in enumerate(offsets):
        f = _classify(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap, ox, oy)
        if f is not None:
            per.append((s, ox, oy, f))
    union = np.unique(np.concatenate([f[0] for _, _, _, f in per])) if per else None
    return per, union


def _sample_fragments(draw, preps, outs, slots, window, vals, front, K, source, xy, area2, ambiguous,
                      edge_id, edge_side, tri, px, py, slack, snap, offsets, W, shading_reach, werr=None, size=None):
    """One chunk of box pixels, multisampled: each sample classified at its position (its
    coverage band and depth plane there), and one colour interval per candidate (triangle,
    pixel), over the whole pixel: GL 4.6 §14.6.6 lets an implementation evaluate the
    associated data "anywhere within the pixel including the fragment center or any of the
    sample locations", so the sampling position moves by half a pixel (plus the snapping);
    ``shading_reach`` px in x and y from the centre."""
    per, union = _classified_samples(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap, offsets)
    if not per:
        return
    t, fx, fy = tri[union], px[union], py[union]
    # rings of evaluation points: the box's corners alone miss what a texture aliased
    # within the pixel (a checker far off) shows nearer the centre, so also at a half and at
    # the single-sample reach: never narrower than the single-sample set
    # and where the centre lies outside the triangle (a sample covered, the centre not) the
    # snapped corners move the extrapolated planes by snap·Σ|b_i| (b: the centre's
    # barycentrics; 1 inside), far more for a sliver
    plane = snap * _barycentric_sum(window, t, fx, fy)
    box = shading_reach - snap
    reaches = [plane] + ([plane + 0.5 * box, plane + box] if box > 0 else [])
    rings = [_colour_interval(draw, preps, outs, slots, window, vals, front, K, t, fx, fy, r) for r in reaches]
    c_lo = np.min([r[0] for r in rings], axis=0)
    c_hi = np.max([r[1] for r in rings], axis=0)
    reason = np.bitwise_or.reduce([r[2] for r in rings], axis=0)
    value = rings[0][3]
    colour = {"c_lo": c_lo, "c_hi": c_hi, "reason": reason, "value": value}
    frags = []
    for s, ox, oy, (c, definite, near, amb, _d, _k) in per:
        ts = tri[c]
        z_lo, z_hi = _depth_interval(window, ts, px[c], py[c], snap, ox, oy, werr, size)
        frags.append({"pixel": py[c] * W + px[c], "sample": np.full(len(c), s, np.int8), "tri": ts,
                      "order": source[ts], "face": source[ts], "definite": definite, "near_edge": near,
                      "ambiguous": amb, "edge_id": edge_id[ts], "edge_side": edge_side[ts],
                      "z_lo": z_lo, "z_hi": z_hi, "cidx": np.searchsorted(union, c)})
    out = {k: np.concatenate([f[k] for f in frags]) for k in frags[0]}
    out["colour"] = colour
    yield out


def _sample_fragments_glsl(stage, ivo, window, vals, front, source, xy, area2, ambiguous, edge_id, tri, px,
                           py, slack, snap, offsets, W, H, shading_reach, werr):
    """``_sample_fragments`` of a blended object, its colour and alpha from the interval execution
    of its shaders (``_colour_interval_glsl``): one interval per candidate (triangle, pixel) over
    every point the shading may be evaluated at -- anywhere within the pixel (GL 4.6 §14.6.6),
    ``shading_reach`` px from the centre, plus where the centre lies outside the triangle the
    snapped corners' reach on the extrapolated planes, snap·Σ|b_i| (b: the centre's
    barycentrics) as the hull model has it; then each covered sample a fragment of its own with
    that interval (the driver shades once per pixel and blends every covered sample). A
    fragment the shader may discard may be missing; one it must is none."""
    per, union = _classified_samples(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap, offsets)
    if not per:
        return
    t, fx, fy = tri[union], px[union], py[union]
    amb = ambiguous[t]
    # the interval execution takes one box for a batch: fragments grouped by a reach rounded up
    # to a power of two of the centre-inside one (a sliver's far outside centre, alone)
    base = shading_reach
    reach = shading_reach - snap + snap * np.maximum(_barycentric_sum(window, t, fx, fy), 1.0)
    step = np.ceil(np.log2(np.maximum(reach / base, 1.0))).astype(np.int64)
    c_lo, c_hi = np.zeros((len(t), 4)), np.zeros((len(t), 4))
    k_may, k_must = np.zeros(len(t), bool), np.zeros(len(t), bool)
    for k in np.unique(step):
        g = np.flatnonzero(step == k)
        c_lo[g], c_hi[g], _, _, k_may[g], k_must[g] = _colour_interval_glsl(
            stage, ivo, window, vals, front, amb[g], t[g], fx[g], fy[g], base * 2.0 ** int(k), W + H)
    frags = []
    for s, ox, oy, (c, definite, _near, _amb, _d, _k) in per:
        ci = np.searchsorted(union, c)
        keep = np.flatnonzero(~k_must[ci])
        c, ci, definite = c[keep], ci[keep], definite[keep]
        ts = tri[c]
        z_lo, z_hi = _depth_interval(window, ts, px[c], py[c], snap, ox, oy, werr, max(W, H))
        frags.append({"pixel": py[c] * W + px[c], "sample": np.full(len(c), s, np.int8), "order": source[ts],
                      "definite": definite & ~k_may[ci], "z_lo": z_lo, "z_hi": z_hi,
                      "c_lo": c_lo[ci, :3], "c_hi": c_hi[ci, :3], "a_lo": c_lo[ci, 3], "a_hi": c_hi[ci, 3]})
    yield {k: np.concatenate([f[k] for f in frags]) for k in frags[0]}


def _edge_ids(window):
    """(T, 3) int64: an id per edge (corner k to k+1) shared by triangles whose window
    positions of its ends are bit-identical (shared vertices transform identically), and
    (T, 3) bool: the edge runs in its canonical direction (lower end first)."""
    xy = np.ascontiguousarray(window[:, :, :2]).view(np.uint64)[..., 0]      # (T, 3) both floats' bits
    a, b = xy, xy[:, [1, 2, 0]]
    pairs = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=2).reshape(-1, 2)
    _, inv = np.unique(pairs, axis=0, return_inverse=True)
    return inv.reshape(-1, 3).astype(np.int64), a < b


def _classify(xy, area2, ambiguous, edge_id, tri, px, py, slack, snap, ox=0.5, oy=0.5):
    """Which box pixels each triangle surely / maybe covers at the point (ox, oy) of the
    pixel (the centre, or a sample position): (c, definite, near, ambiguous, distance,
    nearest) for the candidates, c their indexes into tri / px / py; near: (n, 3) bool, the
    point lies in edge k's band; ambiguous: (n,) bool, the triangle may be dropped or face
    either way; distance: (n,) px from the point to the nearest of the triangle's edges (as
    segments), nearest: (n,) which edge (0..2)."""
    cx, cy = px + ox, py + oy
    p = xy[tri]                                          # (n, 3, 2)
    q = p[:, [1, 2, 0]]
    d = q - p
    length = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        rx, ry = cx[:, None] - p[..., 0], cy[:, None] - p[..., 1]
        cross = d[..., 0] * ry - d[..., 1] * rx          # > 0 on the left of the edge
        dist = cross / length
        t = (rx * d[..., 0] + ry * d[..., 1]) / (length * length)
        n1 = (np.abs(d[..., 0]) + np.abs(d[..., 1])) / length
        band = snap * n1 * (np.abs(1 - t) + np.abs(t)) + slack
    zero = ~(length > 0)
    dist[zero] = 0.0
    band[zero] = 2 * snap + slack
    sign = np.where(area2[tri] >= 0, 1.0, -1.0)[:, None]
    inside = sign * dist
    maybe_ccw = (dist >= -band).all(axis=1)
    maybe_cw = (-dist >= -band).all(axis=1)
    amb = ambiguous[tri]
    candidate = np.where(amb, maybe_ccw | maybe_cw, (inside >= -band).all(axis=1))
    if not candidate.any():
        return None
    definite = (inside > band).all(axis=1) & ~amb
    near = np.abs(inside) <= band
    c = np.flatnonzero(candidate)
    with np.errstate(invalid="ignore"):
        tc = np.clip(np.nan_to_num(t[c]), 0.0, 1.0)
        seg = np.hypot(rx[c] - tc * d[c][..., 0], ry[c] - tc * d[c][..., 1])
    nearest = np.argmin(seg, axis=1)
    distance = seg[np.arange(len(c)), nearest]
    # the snapped triangle lies within snap·√2 of the exact one (each corner moves by at
    # most snap in x and y): a point farther from it is never covered, whatever the lines'
    # bands say (they run on past the corners; a degenerate triangle's do along its line)
    within = (distance <= np.sqrt(2.0) * snap + slack) | (inside[c] >= 0).all(axis=1)
    within |= amb[c] & ((dist[c] >= 0).all(axis=1) | (dist[c] <= 0).all(axis=1))
    if not within.all():
        keep = np.flatnonzero(within)
        c, nearest, distance = c[keep], nearest[keep], distance[keep]
    return c, definite[c], near[c] & ~amb[c][:, None], amb[c], distance.astype(F32), nearest


def _barycentric_sum(window, tri, x, y):
    """(n,) Σ|b_i| of the pixel centres in their triangles (1 inside; huge, capped at 2^20,
    for a point far outside a sliver)."""
    w = window[tri].astype(np.float64)
    x0, y0 = w[:, 0, 0], w[:, 0, 1]
    e1x, e1y = w[:, 1, 0] - x0, w[:, 1, 1] - y0
    e2x, e2y = w[:, 2, 0] - x0, w[:, 2, 1] - y0
    rx, ry = x + 0.5 - x0, y + 0.5 - y0
    with np.errstate(divide="ignore", invalid="ignore"):
        det = e1x * e2y - e2x * e1y
        b1 = (rx * e2y - e2x * ry) / det
        b2 = (e1x * ry - rx * e1y) / det
        total = np.abs(1 - b1 - b2) + np.abs(b1) + np.abs(b2)
    return np.where(np.isfinite(total), np.minimum(total, 2.0 ** 20), 2.0 ** 20)


U24 = 2.0 ** -24                                     # float32 unit roundoff (half an ulp, relative)
DEPTH_QUANTISE = 1.01                               # units of 2^-24: the 24-bit conversion (see _depth_interval)
CLIP_LERP = 16.0                                    # roundoffs of a vertex made by (repeated) clipping


def clip_error(pos_clip, lo=None, hi=None, draw=None, positions=None) -> np.ndarray:
    """(V, 4) float64: how far any conformant evaluation of gl_Position may lie from the
    model's float32 ``pos_clip``, per component (absolute).

    From the interval execution of the vertex shader where given (``lo``, ``hi``: every
    order, fused or not, GLSL 4.50 §4.7.1 allows; the model's value is one of them, so the
    distance to the farther bound); else from the stock transform ``P·(MV·(p, 1))``: a
    4-term dot product evaluated in any order, fused or not, is within 4·u·Σ|terms| (u =
    2^-24; the standard γ_4 bound), the eye position's error passed on through |P|."""
    pos = np.asarray(pos_clip, np.float64)
    if lo is not None:
        return np.maximum(np.abs(hi - pos), np.abs(pos - lo))
    mv = np.abs(np.asarray(draw.modelview, np.float64))
    pr = np.abs(np.asarray(draw.projection, np.float64))
    p1 = np.concatenate([np.abs(np.asarray(positions, np.float64)), np.ones((len(positions), 1))], axis=1)
    eye_mag = p1 @ mv.T                                  # Σ|MV_ik p_k|
    eye_err = 4 * U24 * eye_mag
    eye = np.abs(p1 @ np.asarray(draw.modelview, np.float64).T)
    return 4 * U24 * ((eye + eye_err) @ pr.T) + eye_err @ pr.T


def window_error(pos_clip, err, made, W, H) -> np.ndarray:
    """(T, 3, 3) float64: how far a conformant driver's window x, y, z of each clipped corner
    may lie from the model's (``transform.viewport_transform``), from the clip position's
    error ``err`` (T, 3, 4) (the source triangle's, ``clip_error``).

    Per step, absolute bounds on a component c (x, y or z) of a corner:
      * clipping (``made``): the new corner is a float32 lerp of two clip positions; with
        the parameter t's own rounding it stays on the edge (the plane), and the lerp's
        roundings add CLIP_LERP·u·max(|c|, |w|) of the triangle (a few per plane, repeated
        over the planes that clip it);
      * perspective division c/w: correctly rounded or 1/w (2.5 ulp, GLSL's division) then a
        product: 6·u·|c/w|, and the clip errors e_c, e_w carried through the quotient
        (e_c + |c/w|·e_w)/|w| (first order; the margin below covers the second);
      * viewport: ndc·s + o with s, o the half size and centre (x, y) or 0.5 and 0.5 (z,
        depth range [0, 1]): s·(the ndc error), plus one rounding of the product and one
        of the sum, fused or not: 2·u·(|s·ndc| + |o|).
    The bound is from the exact value (``exact_window_z`` for z; x, y: the model's float32
    value is one such evaluation, so another lies within twice the bound of it, as the caller
    takes it), plus 2^-10 of itself."""
    pc = np.asarray(pos_clip, np.float64)
    err = np.array(err, np.float64, copy=True)
    mag = np.abs(pc).max(axis=1, keepdims=True)          # (T, 1, 4) the triangle's largest
    if made is not None and np.any(made):
        lerp = CLIP_LERP * U24 * np.maximum(mag[..., :3], mag[..., 3:])
        err[..., :3] += np.where(made[..., None], lerp, 0.0)
        err[..., 3:] += np.where(made[..., None], CLIP_LERP * U24 * mag[..., 3:], 0.0)
    w = pc[..., 3:]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ndc = pc[..., :3] / w
        e_ndc = 6 * U24 * np.abs(ndc) + (err[..., :3] + np.abs(ndc) * err[..., 3:]) / np.abs(w)
        scale = np.array([W / 2.0, H / 2.0, 0.5])
        # z: the scale 0.5 is exact, one rounding of the sum; x, y: the product's and the sum's
        rounds = np.array([2.0, 2.0, 1.0]) * U24 * (scale * np.abs(ndc) + scale)
        e = scale * e_ndc + rounds
    e = e * (1 + 2.0 ** -10)
    return np.where(np.isfinite(e), e, np.inf)


def exact_window_z(pos_clip) -> np.ndarray:
    """(T, 3) float64 window z = 0.5·(z/w) + 0.5 of the float32 clip corners, without the
    float32 roundings of the division and the viewport (``window_error`` bounds those)."""
    pc = np.asarray(pos_clip, np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return 0.5 * (pc[..., 2] / pc[..., 3]) + 0.5


def _depth_interval(window, tri, x, y, snap, ox=0.5, oy=0.5, werr=None, size=None):
    """(z_lo, z_hi) (n,) float64: every window depth a conformant driver may store for the
    fragments (tri, x, y) of the triangles ``window`` (T, 3, 4) float32 at the point (x + ox,
    y + oy) (the pixel centre, or a sample position), the 24-bit quantisation included.
    werr (T, 3, 3 or 4): per corner the bounds of ``window_error`` on x, y, z and, as a
    fourth channel, the exact window z (``exact_window_z``), which then stands for z_j;
    size: the viewport's larger side.

    Derivation (u = 2^-24, the float32 unit roundoff; z_j, (x_j, y_j): the model's float32
    window corners; b_j: the point's screen-space barycentrics in that triangle, S = Σ|b_j|,
    1 inside; zc = Σ b_j z_j; ∇z the plane's gradient, |∇z|_1 = |dz/dx| + |dz/dy|):

    1. Vertex: the driver's window z_j (and x_j, y_j) come from clip z/w by a perspective
       division (2.5 ulp allowed) and the viewport transform (z·0.5 + 0.5, fused or not),
       from a gl_Position computed in any order the GLSL precision allows
       (``window_error``): each corner's window coordinates within e_j of the model's.
       Interpolating moves the plane by Σ b_j·δz_j: at most S·max_j e_z,j.
    2. Sampling position / snapping. The driver rasterizes with its window x, y moved by at
       most s = snap + max_j e_xy,j (GL_SUBPIXEL_BITS; ``window_error``). Its plane is the
       one through those moved corners (z_j at v_j + δ_j): z'(p) = zc + Σ b'_j(p)·(−∇z·δ_j)
       exactly (the two planes differ by a linear function taking −∇z·δ_j at v'_j), with b'
       the point's barycentrics in the moved triangle. If the plane uses the same corners as
       the coverage test, the point is inside (b' convex): |z' − zc| <= |∇z|_1·s, and z'
       lies in [min z_j, max z_j]. If the plane comes from other corners (llvmpipe: set-up
       from the unsnapped float positions, coverage from the snapped ones; or a finer grid),
       b' is the point's barycentrics in a triangle within s of the model's, Σ|b'| <=
       (S + q)/(1 - q) with q = 2√2·s·perimeter/|2A| the relative change of the area the
       moves make (A: the area); past q = 1/2 that family is dropped and the first
       (bounded by the corners' z) stands.
    3. Float32 plane set-up and evaluation, in any order and fused or not: with origin at the
       window origin (llvmpipe: a0 - (dzdx·x0 + dzdy·y0), then fma(dzdy, y, fma(dzdx, x, o))),
       at a corner (z0 + dzdx·(x - x0) + dzdy·(y - y0)), or barycentric (z0 + b1·(z1 - z0) +
       b2·(z2 - z0), or Σ E_j z_j / Σ E_j with edge functions E_j, fixed or float):
       - the gradient: each of its numerator's two products of a difference (1 rounding
         each of the differences, the product, the scaling by 1/area) costs 4·u of
         |z_j - z_0|·|edge|/|2A|, summed <= 4·u·spread·G, G = Σ_edges (|dx| + |dy|)/|2A|
         (spread: max z_j - min z_j); the subtraction 1·u·|∇z|_1. An error δ in the
         gradient moves the value by |δ|_1·Dv (Dv: the point's largest distance in x or y
         from a corner, where the origin absorbs the rest): 5·u·spread·G·Dv;
       - the area's relative error (it scales the whole gradient, the plane then off by that
         fraction of zc - z_0, <= S·spread): 3·u·P/|2A| + 6·u (P: the largest
         |dx_a·dy_b| + |dy_a·dx_b| of two edges; the reciprocal 2.5 ulp) — the barycentric
         forms' normalisation by their sum has the same;
       - the origin and the evaluation: each rounding of a term below |∇z|_1·D (D: the
         largest |x|, |y| of the corners and the viewport) or below max|z_j|: at most 6 of
         the first (the two products and sums of the origin, the two products or fmas of the
         evaluation) and 3 of the second (the origin's difference and the evaluation's two
         sums, or a corner form's and a barycentric form's two sums):
         6·u·|∇z|_1·D + 3·u·max|z_j|.
       Not covered: a raw Σ b_j z_j whose weights do not sum to 1 (edge functions in float
       divided by an area computed apart), which does not even reproduce a constant depth.
    4. Quantisation to 24 bits: round(z·(2^24 - 1)), the product in float32 (0.5 unit) and
       either neighbour at a tie (0.5): DEPTH_QUANTISE units of 2^-24 (and reading it back,
       half a unit, in ``outside``).
    Every term is a bound of its step's freedom; the steps add. Where the plane is not finite
    (a sliver whose float area is 0), the corners' z range."""
    w = window[tri].astype(np.float64)                   # (n, 3, 4)
    n = len(tri)
    if werr is None:
        werr = np.zeros((n, 3, 3))
    else:
        werr = np.asarray(werr, np.float64)[tri]
        if werr.shape[2] > 3:                           # the corners' exact window z
            w[:, :, 2] = np.where(np.isfinite(werr[:, :, 3]), werr[:, :, 3], w[:, :, 2])
    if size is None:
        size = 0.0
    x0, y0 = w[:, 0, 0], w[:, 0, 1]
    e1x, e1y = w[:, 1, 0] - x0, w[:, 1, 1] - y0
    e2x, e2y = w[:, 2, 0] - x0, w[:, 2, 1] - y0
    det = e1x * e2y - e2x * e1y
    px, py = x + ox, y + oy
    rx, ry = px - x0, py - y0
    z = w[:, :, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        b1 = (rx * e2y - e2x * ry) / det
        b2 = (e1x * ry - rx * e1y) / det
        b0 = 1 - b1 - b2
        S = np.abs(b0) + np.abs(b1) + np.abs(b2)
        dz1, dz2 = z[:, 1] - z[:, 0], z[:, 2] - z[:, 0]
        dzdx = (dz1 * e2y - dz2 * e1y) / det
        dzdy = (dz2 * e1x - dz1 * e2x) / det
        grad = np.abs(dzdx) + np.abs(dzdy)
        zc = z[:, 0] + b1 * dz1 + b2 * dz2
        zmin, zmax = z.min(axis=1), z.max(axis=1)
        spread = zmax - zmin
        ez = werr[:, :, 2].max(axis=1)
        s = snap + 2.0 * werr[:, :, :2].max(axis=(1, 2))
        # step 2: the plane through the coverage's corners (bounded by the corners' z) or
        # through other corners within s (Σ|b'| <= (S + q)/(1 - q))
        d = w[:, [1, 2, 0], :2] - w[:, :, :2]                # edges (n, 3, 2)
        n1 = np.abs(d).sum(axis=2)                           # |dx| + |dy| per edge
        q = 2.0 * np.sqrt(2.0) * s * np.hypot(d[..., 0], d[..., 1]).sum(axis=1) / np.abs(det)
        r_same = grad * s
        other = q < 0.5
        r_other = np.where(other, grad * s * (S + q) / np.where(other, 1 - q, 1.0), 0.0)
        # step 3: float32 set-up and evaluation
        G = n1.sum(axis=1) / np.abs(det)
        Dv = np.maximum(np.abs(px[:, None] - w[:, :, 0]), np.abs(py[:, None] - w[:, :, 1])).max(axis=1)
        D = np.maximum(np.abs(w[:, :, :2]).max(axis=(1, 2)), float(size))
        cross = np.abs(d[:, :, 0, None] * d[:, None, :, 1]) + np.abs(d[:, :, 1, None] * d[:, None, :, 0])
        P = cross.reshape(n, 9).max(axis=1)
        rho = 3 * U24 * P / np.abs(det) + 6 * U24
        e_plane = (5 * U24 * spread * G * Dv + rho * S * spread + 6 * U24 * grad * D
                   + 3 * U24 * np.abs(z).max(axis=1))
        # step 1 and 4
        e_fixed = S * ez + e_plane + DEPTH_QUANTISE * U24
        lo_same = np.maximum(zc - r_same, zmin - ez)
        hi_same = np.minimum(zc + r_same, zmax + ez)
        z_lo = np.minimum(lo_same, zc - r_other) - e_fixed
        z_hi = np.maximum(hi_same, zc + r_other) + e_fixed
    bad = ~np.isfinite(z_lo) | ~np.isfinite(z_hi)
    if bad.any():
        pad = DEPTH_QUANTISE * U24 + np.where(np.isfinite(ez), ez, 1.0)
        z_lo = np.where(bad, zmin - pad, z_lo)
        z_hi = np.where(bad, zmax + pad, z_hi)
    return z_lo, z_hi


def _colour_interval(draw, preps, outs, slots, window, vals, front, K, tri, x, y, snap):
    """Per fragment: colour lo, hi (n, 3) float64 in [0, 1], reason flags, base value."""
    base = outs[0]
    v0 = vals[:, :, :K]
    fx, fy = x.astype(np.float64), y.astype(np.float64)

    def colours(p, o, values, dx=0.0, dy=0.0):
        c = shade.fragment_colors(draw, p, o, slots, window, values, front, tri, fx + dx, fy + dy)
        return np.asarray(c, np.float64)

    value = colours(preps[0], base, v0)
    groups = {}
    if len(preps) > 1:
        groups[LIGHT_GATE] = [colours(p, o, vals[:, :, K * i:K * (i + 1)])
                              for i, (p, o) in enumerate(zip(preps, outs)) if i]
    s = snap
    groups[SAMPLE_POSITION] = [colours(preps[0], base, v0, dx, dy) for dx in (-s, s) for dy in (-s, s)]
    st_cols = [base.columns[n] for n in ("st", "st_affine") if n in base.columns]
    if st_cols and slots:
        eps = _st_nudge(slots)
        wcol = base.columns.get("w")
        variants = []
        for es, et in ((eps, eps), (-eps, -eps), (eps, -eps), (-eps, eps)):
            nv = v0.copy()
            for name in ("st", "st_affine"):
                if name not in base.columns:
                    continue
                cs = base.columns[name]
                scale = nv[:, :, wcol.start] if name == "st_affine" else 1.0
                nv[:, :, cs.start] += F32(es) * scale
                nv[:, :, cs.start + 1] += F32(et) * scale
            variants.append(colours(preps[0], base, nv))
            variants += _level_variants(slots, lambda nv=nv: colours(preps[0], base, nv))
        groups[TEXEL] = variants
        groups[TEXEL] += _level_variants(slots, lambda: colours(preps[0], base, v0))
    lo, hi = value.copy(), value.copy()
    reason = np.zeros(len(tri), np.uint16)
    nan = np.isnan(value).any(axis=1)
    for flag, cs in groups.items():
        stack = np.stack(cs)
        nan |= np.isnan(stack).any(axis=(0, 2))
        with warnings.catch_warnings():          # an all-NaN column: undefined, set below
            warnings.simplefilter("ignore", RuntimeWarning)
            glo, ghi = np.nanmin(stack, axis=0), np.nanmax(stack, axis=0)
        spread = (np.maximum(ghi, value) - np.minimum(glo, value)).max(axis=1)
        reason[spread * 255 >= 0.5] |= flag
        lo, hi = np.fmin(lo, glo), np.fmax(hi, ghi)
    lo, hi = lo - ROUND_ABS, hi + ROUND_ABS
    lo[nan], hi[nan] = 0.0, 1.0
    reason[nan] |= UNDEFINED
    return np.clip(lo, 0, 1), np.clip(hi, 0, 1), reason, np.nan_to_num(value)


def _colour_interval_glsl(stage, ivo, window, vals, front, amb, tri, x, y, snap, size):
    """Per fragment, from the interval execution of the object's shaders: colour lo, hi (n, 4)
    RGBA in [0, 1] (alpha the shader's), reason flags, a representative value (n, 3), and
    whether the shader may / must discard."""
    c_lo, c_hi, flags, k_may, k_must, value = stage.run(ivo, window, vals, front, amb, tri, x, y, snap, size)
    wide = (c_hi - c_lo).max(axis=1) * 255 >= 0.5
    c_lo, c_hi, value = c_lo.copy(), c_hi.copy(), value[:, :3].copy()
    reason = np.zeros(len(tri), np.uint16)
    reason[wide & flags["compared"]] |= LIGHT_GATE
    reason[wide & flags["texel"]] |= TEXEL
    reason[wide & ~flags["compared"] & ~flags["texel"]] |= SAMPLE_POSITION
    reason[flags["undefined"] & ~flags["undef_normalize"] & ~flags["undef_index"]] |= UNDEFINED
    reason[flags["undef_normalize"]] |= UNDEFINED_NORMALIZE
    reason[flags["undef_index"]] |= UNDEFINED_INDEX
    return c_lo, c_hi, reason, value, k_may, k_must


def _level_variants(slots, colours) -> list:
    """The colours with each mipmapped lookup reading one level alone wherever GL 4.6 §8.14 allows
    that level for it (texture.forcing_level), one variant per level: their hull holds every
    blend of two allowed levels (linear mip filter) and every allowed level (nearest)."""
    n_levels = max((len(s.texture.levels) for s in slots if not s.kind and s.texture.mipmapped), default=0)
    out = []
    for k in range(n_levels):
        with texture.forcing_level(k):
            out.append(colours())
    return out


def _st_nudge(slots) -> float:
    eps = []
    for s in slots:
        scale = max(float(np.abs(s.scale).max()), 1e-6)
        if s.kind:
            eps.append(2.0 ** -18 / scale)            # procedural: float32 st and its scaling
        else:
            h, w = s.texture.image.shape[:2]
            eps.append(TEXEL_NUDGE / (max(h, w) * scale))
    return min(eps)


def to_8bit_interval(lo, hi):
    """[lo, hi] in [0, 1] -> the inclusive 8-bit values round-to-nearest of any value in it
    may give, either neighbour at a tie (GL 4.6 §2.3.5.2 leaves the tie to the driver),
    and either within the float32 rounding of the product c·255 of a tie."""
    # the driver's c·255 is a float32 product (±0.5 ulp of values below 256, 2^-16)
    tol = 2.0 ** -16
    lo8 = np.ceil(np.asarray(lo, np.float64) * 255.0 - 0.5 - tol)
    hi8 = np.floor(np.asarray(hi, np.float64) * 255.0 + 0.5 + tol)
    return np.clip(lo8, 0, 255).astype(np.uint8), np.clip(hi8, 0, 255).astype(np.uint8)


def _resolve(parts, W, H, background, ids: bool = False):
    n = W * H
    bg_lo, bg_hi = to_8bit_interval(background, background)
    if not parts:
        cov = np.zeros((H, W), np.uint8)
        one = np.ones((H, W))
        none = np.zeros(0, np.int64)
        return Allowed(cov, one, one.copy(), np.broadcast_to(bg_lo, (H, W, 3)).copy(),
                       np.broadcast_to(bg_hi, (H, W, 3)).copy(), np.zeros((H, W), np.uint16),
                       np.broadcast_to(background.astype(F32), (H, W, 3)).copy(),
                       np.full((H, W), np.inf, F32), np.full((H, W), -1, np.int8), np.full((H, W), -1, np.int64),
                       AllowedIds(none, none, none, np.ones((H, W), bool)) if ids else None)
    f = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    pixel = f["pixel"]
    # depth "less" against the cleared 1.0: a fragment at the far plane may fail it
    drawable = f["z_lo"] < 1.0
    definite = f["definite"] & (f["z_hi"] < 1.0)
    grouped, z_sure = _watertight(f, n)
    grouped &= (z_sure < 1.0) & ~definite
    sure = definite | grouped
    min_sure = np.full(n, np.inf)
    np.minimum.at(min_sure, pixel[sure], z_sure[sure])
    possible = drawable & (f["z_lo"] <= np.take(min_sure, pixel))
    p = np.flatnonzero(possible)
    pix = pixel[p]
    c_lo8, c_hi8 = to_8bit_interval(f["c_lo"][p], f["c_hi"][p])
    lo = np.full((n, 3), 255, np.uint8)
    hi = np.zeros((n, 3), np.uint8)
    np.minimum.at(lo, pix, c_lo8)
    np.maximum.at(hi, pix, c_hi8)
    z_lo = np.full(n, np.inf)
    z_hi = np.full(n, -np.inf)
    np.minimum.at(z_lo, pix, np.clip(f["z_lo"][p], 0, 1))
    np.maximum.at(z_hi, pix, np.clip(f["z_hi"][p], 0, 1))
    count = np.bincount(pix, minlength=n)
    reason = np.zeros(n, np.uint16)
    np.bitwise_or.at(reason, pix, f["reason"][p])
    covered = np.isfinite(min_sure)
    # a pixel a fragment may (but need not) cover, or that two fragments may win
    reason[(count > 1) & covered] |= DEPTH_TIE
    either = (count > 0) & ~covered
    reason[either] |= EDGE
    # the background where nothing surely covers
    lo[~covered] = np.minimum(lo[~covered], bg_lo)
    hi[~covered] = np.maximum(hi[~covered], bg_hi)
    z_lo[~covered] = np.minimum(z_lo[~covered], 1.0)
    z_hi[~covered] = 1.0
    cov = np.where(covered, COVERED, np.where(count > 0, EITHER, NOT_COVERED)).astype(np.uint8)
    rounding = (hi.astype(np.int16) - lo.astype(np.int16)).max(axis=1) > 0
    reason[rounding & (reason == 0)] |= ROUNDING
    value = np.broadcast_to(background.astype(F32), (n, 3)).copy()
    # the value shown in reports: the nearest possible fragment's unperturbed shading
    first = np.full(n, np.inf)
    np.minimum.at(first, pix, f["z_lo"][p])
    pick = p[f["z_lo"][p] == np.take(first, pix)]
    value[pixel[pick]] = f["value"][pick]
    flip = lambda a: a.reshape((H, W) + a.shape[1:])[::-1].copy()   # noqa: E731  row 0 = top
    edges = {}
    if "edge_dist" in f:
        # where the "may be either" pixels lie: the nearest projected edge of any candidate
        dist = np.full(n, np.inf, F32)
        np.minimum.at(dist, pixel, f["edge_dist"])
        at = np.flatnonzero(f["edge_dist"] == np.take(dist, pixel))
        nearest = np.full(n, -1, np.int64)
        crossing = np.full(n, -1, np.int8)
        nearest[pixel[at]] = f["edge_near"][at]
        crossing[pixel[at]] = f["edge_axis"][at]
        edges = {"edge_distance": flip(dist), "edge_crossing": flip(crossing), "edge_nearest": flip(nearest)}
    id_set = None
    if ids:
        top = (H - 1 - pix // W) * W + pix % W             # row 0 = top, as the Frame's passes
        rows = np.unique(np.stack([top, f["object"][p], f["face"][p]], axis=1), axis=0)
        id_set = AllowedIds(rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy(), flip(~covered))
    drawn = {}
    if all("a_lo" in q for q in parts):
        # the alpha a drawn fragment may have: the shader's (1, so 255, for the stock shaders)
        a_lo8, a_hi8 = to_8bit_interval(np.clip(f["a_lo"][p], 0, 1), np.clip(f["a_hi"][p], 0, 1))
        if not ((a_lo8 == 255) & (a_hi8 == 255)).all():
            d_lo = np.full(n, 255, np.uint8)
            d_hi = np.zeros(n, np.uint8)
            np.minimum.at(d_lo, pix, a_lo8)
            np.maximum.at(d_hi, pix, a_hi8)
            d_hi[count == 0] = 255
            drawn = {"drawn_alpha_lo": flip(d_lo), "drawn_alpha_hi": flip(d_hi)}
    return Allowed(flip(cov), flip(z_lo), flip(z_hi), flip(lo), flip(hi), flip(reason), flip(value),
                   ids=id_set, **edges, **drawn)


def _resolve_samples(parts, colour_parts, W, H, background, samples, resolve, blended=None):
    """Multisampled: each sample resolved as a pixel of its own (its candidates, depth winners,
    watertight pairs), then the pixel's resolved colour, alpha and depth from its samples'.
    blended: the blended objects' candidate fragments of every sample (``sample`` says which),
    applied to each sample's set as to a single-sample pixel's (``conformance_blend.apply_layers``:
    the driver blends every covered sample on its own) before the samples are resolved."""
    colour = {k: np.concatenate([c[k] for c in colour_parts]) for k in ("c_lo", "c_hi", "reason", "value")} \
        if colour_parts else None
    per = []
    for s in range(samples):
        fs = []
        for part in parts:
            keep = np.flatnonzero(part["sample"] == s)
            if not len(keep):
                continue
            f = {k: v[keep] for k, v in part.items() if k not in ("sample", "cidx")}
            ci = part["cidx"][keep]
            for k in ("c_lo", "c_hi", "reason", "value"):
                f[k] = colour[k][ci]
            fs.append(f)
        per.append(_resolve(fs, W, H, background))
    if blended is not None:
        from . import conformance_blend
        return conformance_blend.resolve_blended_samples(per, blended, list(BLEND_MODES), W, H, samples, resolve)
    return combine_samples(per, samples, resolve)


def combine_samples(per, samples, resolve, alpha_s=None):
    """The pixel's set from its samples' sets ``per`` (an ``Allowed`` each, single-sample
    classes), resolved by ``resolve`` ("mean" or "hull", ``RESOLVES``). alpha_s: None, every
    sample's alpha 255 where surely covered, 0 where surely not, either else; or the samples'
    (lo, hi) (S, H, W) 8-bit alpha sets (blended samples: ``conformance_blend``), resolved as
    the colour is, the pixel covered where its resolved alpha is surely > 0."""
    cov_s = np.stack([a.coverage for a in per])
    lo_s = np.stack([a.color_lo for a in per]).astype(np.float64)
    hi_s = np.stack([a.color_hi for a in per]).astype(np.float64)
    sure = (cov_s == COVERED).sum(axis=0)
    maybe = (cov_s != NOT_COVERED).sum(axis=0)
    if resolve == "mean":
        # each sample an 8-bit value, their mean converted back as any colour (either
        # neighbour at a tie)
        lo, hi = to_8bit_interval(lo_s.mean(axis=0) / 255.0, hi_s.mean(axis=0) / 255.0)
        if alpha_s is None:
            a_lo, a_hi = to_8bit_interval(sure / samples, maybe / samples)
        else:
            a_lo, a_hi = to_8bit_interval(alpha_s[0].mean(axis=0) / 255.0, alpha_s[1].mean(axis=0) / 255.0)
    else:
        lo, hi = lo_s.min(axis=0).astype(np.uint8), hi_s.max(axis=0).astype(np.uint8)
        if alpha_s is None:
            a_lo = np.where(sure == samples, 255, 0).astype(np.uint8)
            a_hi = np.where(maybe > 0, 255, 0).astype(np.uint8)
        else:
            a_lo, a_hi = alpha_s[0].min(axis=0).astype(np.uint8), alpha_s[1].max(axis=0).astype(np.uint8)
    if alpha_s is None:
        cov = np.where(sure > 0, COVERED, np.where(maybe > 0, EITHER, NOT_COVERED)).astype(np.uint8)
    else:
        # what ``outside`` reads coverage from: the frame's alpha (an additive layer covers
        # nothing; a sample's coverage may round away in the mean)
        cov = np.where(a_lo > 0, COVERED, np.where(a_hi == 0, NOT_COVERED, EITHER)).astype(np.uint8)
    reason = np.bitwise_or.reduce(np.stack([a.reason for a in per]), axis=0)
    reason[(maybe > sure) & (cov != NOT_COVERED)] |= EDGE
    z_lo = np.min([a.depth_lo for a in per], axis=0)
    z_hi = np.max([a.depth_hi for a in per], axis=0)
    value = np.mean([a.value for a in per], axis=0).astype(F32)
    return Allowed(cov, z_lo, z_hi, lo, hi, reason, value, samples=samples, alpha_lo=a_lo, alpha_hi=a_hi,
                   sample_coverage=cov_s)


def _watertight(f, n):
    """(m,) bool and (m,) float64: a candidate fragment whose centre is in the band of exactly one edge,
    an edge shared with a triangle on its other side that is a candidate at the pixel with
    that same edge its only band: one of the two covers the pixel (any consistent rule is
    watertight); the depth up to which the pair surely reaches (the farther z_hi).
    Near a vertex (two bands) nothing is assumed."""
    near = f["near_edge"]
    one = (near.sum(axis=1) == 1) & ~f["definite"] & ~f["ambiguous"]
    k = np.argmax(near, axis=1)
    rows = np.flatnonzero(one)
    edge = f["edge_id"][rows, k[rows]]
    side = f["edge_side"][rows, k[rows]]
    key = edge * n + f["pixel"][rows]
    # both sides of the (edge, pixel) present
    pos = np.unique(key[side > 0])
    neg = np.unique(key[side < 0])
    out = np.zeros(len(near), bool)
    out[rows] = np.isin(key, pos) & np.isin(key, neg)
    # either of the pair may be the one drawn: the pixel is surely reached only as near
    # as the farther of the two
    z_sure = np.array(f["z_hi"], np.float64, copy=True)
    g = np.flatnonzero(out)
    if len(g):
        gkey = f["edge_id"][g, k[g]] * n + f["pixel"][g]
        uniq, inv = np.unique(gkey, return_inverse=True)
        far = np.full(len(uniq), -np.inf)
        np.maximum.at(far, inv, f["z_hi"][g])
        z_sure[g] = far[inv]
    return out, z_sure


def outside(frame, allowed: Allowed) -> dict:
    """Where ``frame`` (a ``Frame``) leaves ``allowed``: (H, W) bool masks "coverage",
    "color", "depth" (each pixel in one of them at most, coverage first), "ids" (the passes'
    object_id / face_id no fragment that may win there has) and "any", "alpha" (the coverage
    violations whose alpha is no value the pixel may have though drawn or not as it may be:
    single-sample neither 255 nor 0, multisampled outside the covered fractions), and "by",
    (H, W, 3) int16, how many 8-bit steps each channel lies outside (> 0 outside)."""
    color = np.asarray(frame.color)
    rgb = color[..., :3].astype(np.int16)
    alpha = color[..., 3]
    cov = alpha > 0
    depth = np.asarray(frame.depth, np.float64)
    if allowed.drawn_alpha_lo is not None:
        # a shader that may write alpha 0 draws pixels alpha does not show: depth does
        cov = cov | ((allowed.drawn_alpha_lo == 0) & (depth < 1))
    lo, hi = allowed.color_lo.astype(np.int16), allowed.color_hi.astype(np.int16)
    bad_cov = (((allowed.coverage == COVERED) & ~cov)
               | ((allowed.coverage == NOT_COVERED) & cov))
    if allowed.alpha_lo is not None:
        # multisampled: the resolved alpha is the covered fraction of the samples
        bad_alpha = (alpha < allowed.alpha_lo) | (alpha > allowed.alpha_hi)
    else:
        # single-sample: every colour write sets alpha 255 (the shader's alpha, 1) and the
        # clear leaves 0, so a surely covered pixel has 255, a surely empty one 0 and a "may be
        # either" one either; a shader writing another alpha, that alpha where drawn
        d_lo, d_hi = allowed.drawn_alpha_lo, allowed.drawn_alpha_hi
        if d_lo is None:
            bad_alpha = cov & (alpha != 255)
        else:
            bad_alpha = cov & ((alpha < d_lo) | (alpha > d_hi))
    bad_alpha &= ~bad_cov
    bad_cov |= bad_alpha
    by = np.maximum(lo - rgb, rgb - hi)
    bad_col = (by > 0).any(axis=2) & ~bad_cov
    # the frame's depth is float32 of a 24-bit value: half a unit of reading back
    tol = 0.5 / ((1 << 24) - 1)
    bad_z = cov & ~bad_cov & ((depth < allowed.depth_lo - tol) | (depth > allowed.depth_hi + tol))
    object_id, face_id = getattr(frame, "object_id", None), getattr(frame, "face_id", None)
    bad_id = np.zeros_like(bad_cov)
    if allowed.ids is not None and (object_id is not None or face_id is not None):
        bad_id = ~allowed.ids.contains(object_id, face_id)
    return {"coverage": bad_cov, "color": bad_col, "depth": bad_z, "ids": bad_id,
            "any": bad_cov | bad_col | bad_z | bad_id, "by": by, "alpha": bad_alpha}


def _softpipe_front_facing(frame, spec: Allowed) -> np.ndarray:
    """The pixels softpipe's facing defect explains: within the set of the scene rendered
    with two-sided Phong objects lit as back faces everywhere, outside the specification's."""
    scene = spec.scene
    none = np.zeros(spec.coverage.shape, bool)
    if scene is None or not any(o.two_sided and o.shading == "phong" for o in scene.objects):
        return none
    if spec.samples > 1:
        return none             # softpipe has no multisampling (GL_MAX_SAMPLES 1)
    bad = outside(frame, spec)["any"]
    if not bad.any():
        return none
    defect = allowed(scene, spec.width, spec.height, spec.subpixel_bits, lit_as_back=True)
    return bad & ~outside(frame, defect)["any"]


def _agrees(frame, other, color_tolerance: int = 1) -> np.ndarray:
    """(H, W) bool: same coverage, colour within ``color_tolerance`` per channel and depth
    within one unit of 2^-24 where both cover (exact mode's policy, per pixel)."""
    a, b = np.asarray(frame.color), np.asarray(other.color)
    ca, cb = a[..., 3] > 0, b[..., 3] > 0
    # R, G, B and alpha, where both draw and where neither does (the clear colour)
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2)
    dz = np.abs(np.asarray(frame.depth, np.float64) - np.asarray(other.depth, np.float64))
    both = ca & cb
    return (ca == cb) & (diff <= color_tolerance) & ~(both & (dz > 1.0 / ((1 << 24) - 1)))


def _softpipe_front_facing_exact(frame, ref, scene, shaders, policy) -> np.ndarray:
    """Exact mode: the same pixels as conformance mode (``_softpipe_front_facing``), for the
    shipped shaders, whose lighting that model computes."""
    from .render import uses_glsl
    if uses_glsl(shaders) or getattr(scene, "samples", 1) > 1:
        return np.zeros(np.asarray(frame.color).shape[:2], bool)
    H, W = np.asarray(frame.color).shape[:2]
    # at the reference's precision (8 bits, llvmpipe's), the one exact mode compares with: at
    # a coarser one a pixel the defect changes may lie in both sets and go unexplained
    bits = getattr(ref, "subpixel_bits", None) or 8
    return _softpipe_front_facing(frame, allowed(scene, W, H, bits))


def _noperspective_clip_exact(frame, ref, scene, shaders, policy) -> np.ndarray:
    """Exact mode with edited shaders: the pixels where ``frame`` shows what the scene's render
    with Mesa's noperspective clipping (``clip.driver_noperspective``) shows and the render the
    specification requires (both the CPU model of ``shaders``) does not. Both are rendered
    here, not taken from ``ref``, which a caller may have rendered with other shaders."""
    from . import clip
    from .render import render, uses_glsl
    none = np.zeros(np.asarray(frame.color).shape[:2], bool)
    if not uses_glsl(shaders):
        return none             # the shipped shaders send value·w and declare no noperspective
    H, W = none.shape
    spec = render(scene, W, H, shaders=shaders)
    with clip.driver_noperspective():
        defect = render(scene, W, H, shaders=shaders)
    if np.array_equal(defect.color, spec.color) and np.array_equal(defect.depth, spec.depth):
        return none
    tol = int(policy.get("color_tolerance", 1))
    return _agrees(frame, defect, tol) & ~_agrees(frame, spec, tol) & ~_agrees(spec, defect, tol)


class DriverDefect(NamedTuple):
    """A known defect of a driver, reported instead of copied.

    renderer: GL_RENDERER substrings of the drivers that have it; text: the reason, naming
    the driver's function and what the specification requires.
    predicate(frame, allowed) -> (H, W) bool, conformance mode: ``allowed`` is the
    specification's set (it carries its scene); the pixels the defect explains and the
    specification does not allow. None where conformance mode cannot meet it.
    exact(frame, ref, scene, shaders, policy) -> (H, W) bool, exact mode: ``ref`` the
    reference's frame of ``scene`` (with ``shaders``); the pixels where the frame shows what
    the defect makes and the reference differs beyond ``policy``. None: not in exact mode."""

    renderer: tuple
    predicate: object
    text: str
    exact: object = None

    def applies_to(self, renderer: str) -> bool:
        return any(r in (renderer or "") for r in self.renderer)


SOFTPIPE_FRONT_FACING = (
    "softpipe reads gl_FrontFacing as the float 1.0 where the shader uses it as a boolean (~0): "
    "!gl_FrontFacing is then true on front faces too, and the front faces of a two-sided Phong object "
    "are lit as back faces (Mesa src/gallium/auxiliary/nir/nir_to_tgsi.c, ntt_setup_inputs(): the TGSI "
    "FACE input is converted with SGE, a float 1.0/0.0, not to a native-integer boolean ~0/0; the TGSI "
    "softpipe runs, SOFTPIPE_DEBUG=fs on Mesa 22.3.6, shows SGE then NOT); the specification requires "
    "gl_FrontFacing to be true exactly on front-facing fragments (GLSL 4.60 §7.1; facing as OpenGL 4.6 "
    "§14.6.1 defines it), so front faces lit with their own normal")
NOPERSPECTIVE_CLIP_NAN = (
    "Mesa's clipper gives a noperspective varying NaN at the vertices it makes on an edge lying along "
    "a plane clipped earlier, and so on every pixel of their triangles (Mesa "
    "src/gallium/auxiliary/draw/draw_pipe_clip.c, interp(), the t_nopersp block: the weight is the "
    "fraction of the edge in NDC x, or y where the ends' clip x are equal, 0/0 when both ends lie at "
    "NDC x = ±1 with different clip x; llvmpipe and softpipe share it, Mesa 22.3.6); the specification "
    "requires the value interpolated linearly in window space (OpenGL 4.6 §13.5.1), which the reference "
    "shows")
SOFTPIPE_PRIMITIVE_ID = (
    "softpipe draws nothing when the fragment shader reads gl_PrimitiveID without a geometry shader "
    "(the face_id pass; the same draw without it fills the triangle, and GL reports no error); the "
    "specification requires gl_PrimitiveID to count the primitives of the draw (GLSL 4.60 §7.1)")
# The noperspective NaN is met only by edited shaders (--shaders): the shipped ones send a·w and
# divide (shaders/vertex_lit.vert), so conformance mode, which models those, never sees it.
DRIVER_DEFECTS: list = [
    DriverDefect(("softpipe",), _softpipe_front_facing, SOFTPIPE_FRONT_FACING, _softpipe_front_facing_exact),
    DriverDefect(("llvmpipe", "softpipe"), None, NOPERSPECTIVE_CLIP_NAN, _noperspective_clip_exact),
    DriverDefect(("softpipe",), _draws_nothing_with_primitive_id, SOFTPIPE_PRIMITIVE_ID),
]
