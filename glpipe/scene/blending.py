"""Blending and transparency, as both renderers read them: the blend factors of each mode,
the draw order, and what neither renderer does with blending.

Each mode is one blend equation (ADD) with separate factors for the colour and the alpha
channel (``glBlendFuncSeparate``); ``s``/``d`` are the fragment's and the frame's values,
``a`` the fragment's alpha:

============== ===================== ==========================================
mode           colour                frame alpha
============== ===================== ==========================================
opaque         s (no blending)       1 where a fragment is written
alpha          s a + d (1 - a)       a + d_a (1 - a)  (coverage, "over")
premultiplied  s + d (1 - a)         a + d_a (1 - a)
additive       s a + d               d_a (light added, nothing covered)
multiply       s d                   d_a
============== ===================== ==========================================

The frame's alpha channel starts at 0 (the background) and is, after every draw, how much
of the pixel the surfaces drawn so far cover: an opaque fragment sets it to 1.
"""
from __future__ import annotations

import numpy as np

from glpipe.errors import UsageError

# factor names: zero, one, src_alpha, one_minus_src_alpha, dst_color
# mode -> (colour source, colour destination, alpha source, alpha destination)
BLEND_FACTORS = {
    "alpha": ("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha"),
    "premultiplied": ("one", "one_minus_src_alpha", "one", "one_minus_src_alpha"),
    "additive": ("src_alpha", "one", "zero", "one"),
    "multiply": ("dst_color", "zero", "zero", "one"),
}


def needs_alpha(obj) -> bool:
    """Whether the object's program computes the fragments' alpha (blended, or cut out)."""
    return obj.blended or obj.alpha_cutoff > 0


def per_fragment(obj) -> bool:
    """Whether the object's fragments must be tested and written one after another in
    primitive order (blended, cut out, or not writing depth) rather than resolved per pixel."""
    return needs_alpha(obj) or not obj.depth_write


def draw_order(scene, prep) -> list[int]:
    """The indices of ``prep.draws`` (= of ``scene.objects``) in the order they are drawn.

    "ordered": as listed. "sorted": the opaque objects first, as listed, then the blended
    ones from the farthest to the nearest by the eye-space z of their bounding box's centre
    (the camera looks down -z: the most negative first; the model-view matrix in float64 from
    its float32 entries), ties in the order listed (a stable sort)."""
    n = len(prep.draws)
    if scene.transparency == "ordered":
        return list(range(n))
    opaque = [i for i, d in enumerate(prep.draws) if not d.obj.blended]
    blended = [i for i, d in enumerate(prep.draws) if d.obj.blended]
    z_eye = []
    for i in blended:
        d = prep.draws[i]
        pos = d.obj.mesh.positions
        centre = (pos.min(axis=0).astype(np.float64) + pos.max(axis=0)) / 2 if len(pos) else np.zeros(3)
        z_eye.append(float((d.modelview.astype(np.float64) @ np.append(centre, 1.0))[2]))
    order = sorted(range(len(blended)), key=lambda k: z_eye[k])     # sorted() is stable
    return opaque + [blended[k] for k in order]


def check_samples(scene, samples: int, passes=()) -> None:
    """Refuse render passes with blended or cut-out objects, or ones that write no depth: which
    fragment an ID, normal or texture-coordinate pass shows is not defined there. (Both backends
    blend multisampled frames per sample.)"""
    blended = [i for i, o in enumerate(scene.objects) if per_fragment(o)]
    if passes and blended:
        raise UsageError(f"passes {list(passes)} with blended or cut-out objects, or ones not writing "
                         f"depth (objects {blended[:5]}): which "
                         "fragment an ID, normal or texture-coordinate pass would show under a blend is "
                         "not defined; render the passes of the opaque objects alone, or the colour "
                         "without passes")
