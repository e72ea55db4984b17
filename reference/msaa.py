"""Multisample anti-aliasing, the way llvmpipe does it; taken only when a render has
``samples > 1``, so single-sample renders go through ``render._draw_faces`` untouched.

What makes it match the driver sample for sample:
* positions: the standard patterns (Direct3D / Vulkan); llvmpipe has 4 samples only
  (lp_rast.c, ``lp_sample_pos_4x``: (0.375, 0.125), (0.875, 0.375), (0.125, 0.625),
  (0.625, 0.875) from the pixel's lower-left corner, y up), held in 1/256 pixel
  (lp_scene.c, lp_scene_begin_binning: ``util_iround(lp_sample_pos_4x[i][j] * FIXED_ONE)``);
* coverage: vertices are snapped without the half-pixel offset (lp_setup_tri.c,
  calc_fixed_position: ``pixel_offset = setup->multisample ? 0.0 : setup->pixel_offset``),
  and sample s of pixel (px, py) sits at (256·px + sx, 256·py + sy) in that grid. Moving
  the snapped corners by (-sx, -sy) puts the sample where a pixel centre is in the
  single-sample set-up, so ``rasterize.setup`` and ``rasterize.coverage`` (the driver's
  fill rule and integer edge functions) give each sample's coverage exactly;
* depth per sample: the depth plane evaluated at the sample position (lp_state_fs.c,
  generate_fs_loop: "for multisample Z needs to be interpolated at sample points for
  testing"; lp_bld_interp.c, attribs_update_simple), with plane set-up relative to the
  pixel corner (lp_state_setup.c, init_args: pixel_center 0 under multisample), then
  quantised and tested per sample;
* shading once per pixel and triangle, at the pixel centre (attribs_update_simple adds
  ``pix_center_offset`` 0.5 to non-centroid, non-sample inputs), also where the centre
  lies outside the triangle; the colour goes to each covered sample that passed depth;
* the resolve (``resolve_samples``) as Mesa's blitter shader does it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from glpipe.errors import BackendError

from glpipe.scene import blending

from . import blend, clip, depth, output, rasterize, shade, transform
from .interpolate import evaluate, plane_setup

F32 = np.float32

# Sample positions in pixels from the pixel's lower-left corner (window y up), per count:
# u_sample_positions.c (u_default_sample_positions_2x / _4x); llvmpipe's lp_sample_pos_4x.
SAMPLE_POSITIONS = {
    2: ((0.75, 0.75), (0.25, 0.25)),
    4: ((0.375, 0.125), (0.875, 0.375), (0.125, 0.625), (0.625, 0.875)),
}


def sample_offsets_fixed(samples: int) -> np.ndarray:
    """(S, 2) int64 sample positions in 1/256 pixel, as the driver holds them."""
    pos = np.asarray(SAMPLE_POSITIONS[samples], np.float64)
    return np.floor(pos * rasterize.FIXED_ONE + 0.5).astype(np.int64)   # util_iround, positive values


class SampleFrameBuffer:
    """Per-sample colour (S, H*W) packed RGBA8 and 24-bit depth (S, H*W) int64, row 0 = bottom."""

    def __init__(self, prep, samples: int, bytes_per_pixel: int, available: tuple[int, str] | None):
        n = prep.width * prep.height
        need = n * samples * bytes_per_pixel
        if available is not None and need > available[0]:
            raise BackendError(f"a {prep.width}x{prep.height} reference render with {samples} samples "
                               f"needs about {need / 2**30:.1f} GiB, more than the "
                               f"{available[0] / 2**30:.1f} GiB of {available[1]}; render a smaller image "
                               "or with fewer samples")
        self.width, self.height, self.samples = prep.width, prep.height, samples
        background = output.pack_rgba(np.asarray(prep.background, F32)[None], alpha=0)
        self.rgba = np.full((samples, n), background[0], np.uint32)
        self.zbuf = np.full((samples, n), depth.DEPTH_MAX, np.int64)


def multisample_fixed(window: np.ndarray):
    """Snapped x, y (V, 2) int64 without the half-pixel offset, and the usable flag (V,)."""
    with np.errstate(invalid="ignore", over="ignore"):
        ok = (np.isfinite(window[..., 2]) & (np.abs(window[..., 0]) < 2 ** 22)
              & (np.abs(window[..., 1]) < 2 ** 22))
        xy = np.rint(window[..., :2].astype(F32) * F32(rasterize.FIXED_ONE)).astype(np.int64)
    xy[~ok] = 0
    return xy, ok


@dataclass(frozen=True)
class SampleFragments:
    """Covered samples, one row per (triangle, pixel, sample): tri indexes the
    ``TriangleSetup`` rows, x, y the pixel (row 0 = bottom), sample the sample number."""

    tri: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sample: np.ndarray

    def __len__(self):
        return len(self.tri)


def sample_coverage(window: np.ndarray, width: int, height: int, samples: int, cull: str = "none",
                    corner_vertex: np.ndarray | None = None, float_cull: np.ndarray | None = None):
    """Window-space triangles (as ``rasterize.setup`` takes them) -> (TriangleSetup,
    SampleFragments): every sample of every pixel each triangle covers."""
    if corner_vertex is None:
        window = np.asarray(window, F32).reshape(-1, 4)
        corner_vertex = np.arange(len(window), dtype=np.int64).reshape(-1, 3)
    xy, ok = multisample_fixed(window)
    parts, tris = [], None
    for s, (sx, sy) in enumerate(sample_offsets_fixed(samples)):
        # the same integer shift of every corner keeps each triangle's area, so culling and
        # the triangle list are the same for every sample; only the edge constants move
        tris_s = rasterize.setup(window, width, height, cull, corner_vertex=corner_vertex,
                                 fixed=(xy - np.array([sx, sy]), ok), float_cull=float_cull)
        tris = tris_s if tris is None else tris
        parts.append(rasterize.coverage(tris_s))
    frags = SampleFragments(np.concatenate([f.tri for f in parts]), np.concatenate([f.x for f in parts]),
                            np.concatenate([f.y for f in parts]),
                            np.repeat(np.arange(samples, dtype=np.int64), [len(f) for f in parts]))
    return tris, frags


def sample_depth(tris, frags: SampleFragments, samples: int) -> np.ndarray:
    """(n,) float32 window depth of each covered sample: the depth plane (set up from the
    pixel corner) at the pixel corner plus the float sample position."""
    win = tris.window
    positions = np.asarray(SAMPLE_POSITIONS[samples], F32)
    planes = plane_setup(win, win[:, :, 2:3], pixel_offset=0.0)
    return evaluate(planes, frags.tri, frags.x.astype(F32) + positions[frags.sample, 0],
                    frags.y.astype(F32) + positions[frags.sample, 1])[:, 0]


def draw_faces(fb: SampleFrameBuffer, draw, prep, outs, slots, verts, per_vertex, a, b, order_base,
               lap, float_cull=None) -> None:
    """Faces a..b of one object into the sample buffers: clip (as the single-sample path),
    coverage and depth per sample, one shading per (triangle, pixel). ``lap(stage, t)``
    adds to the render's timings."""
    t = time.perf_counter()
    codes, window_vertex, _ = per_vertex
    cv = outs.corner_vertex[3 * a:3 * b].reshape(b - a, 3)
    if not codes.any() or not np.take(codes, cv).any():
        window, corner_vertex = window_vertex, cv
        face_cull = float_cull
        vertex_values = outs.unique
        source_of = None
    else:
        values = outs.corners(a, b)
        if outs.flat.any():
            values[:, :, outs.flat] = values[:, :1, outs.flat]
        clipped = clip.clip_triangles(verts.pos_clip[cv], values)
        window = transform.viewport_transform(clipped.pos_clip, fb.width, fb.height, clipped.made)
        window = np.asarray(window, F32).reshape(-1, 4)
        corner_vertex = np.arange(len(window), dtype=np.int64).reshape(-1, 3)
        face_cull = None if float_cull is None else float_cull[clipped.source]
        vertex_values = clipped.values.reshape(-1, clipped.values.shape[2])
        source_of = clipped.source
    t = lap("clip", t)
    tris, frags = sample_coverage(window, fb.width, fb.height, fb.samples, draw.obj.cull,
                                  corner_vertex, face_cull)
    t = lap("rasterize", t)
    if len(tris) == 0:
        return
    win = tris.window
    tri, x, y, sample = frags.tri, frags.x, frags.y, frags.sample
    z = sample_depth(tris, frags, fb.samples)
    n_pix = fb.width * fb.height
    pixel = y * fb.width + x
    source = tris.source if source_of is None else source_of[tris.source]
    order = np.take(order_base + a + source, tri)
    if blending.per_fragment(draw.obj) and not prep.depth_only:
        # blended or cut out: each covered sample blended in primitive order (chunks of a draw
        # come in primitive order, so one chunk's fragments may go before the next's are made)
        _blend_samples(fb, draw, prep, outs, slots, tris, vertex_values, tri, x, y, pixel,
                       sample * n_pix + pixel, depth.quantize(z), order)
        lap("shade", t)
        return
    visible = depth.resolve(sample * n_pix + pixel, depth.quantize(z), order, fb.zbuf.reshape(-1),
                            draw.obj.depth_func)
    t = lap("depth", t)
    if not prep.depth_only and len(visible):
        # one shading per (triangle, pixel): the driver runs the fragment shader once per
        # pixel for all its covered samples
        key = np.take(tri, visible) * n_pix + np.take(pixel, visible)
        uniq, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        f = np.take(visible, first)
        vals = np.take(np.ascontiguousarray(vertex_values.T), tris.corner_vertex.T, axis=1).transpose(2, 1, 0)
        colors = shade.fragment_colors(draw, prep, outs, slots, win, vals, tris.front, tri[f],
                                       x[f].astype(F32) + F32(0.5), y[f].astype(F32) + F32(0.5),
                                       pixel_offset=0.0)
        packed = output.pack_rgba(colors, alpha=255)
        fb.rgba.reshape(-1)[np.take(sample * n_pix + pixel, visible)] = np.take(packed, inverse.reshape(-1))
    lap("shade", t)


def _blend_samples(fb, draw, prep, outs, slots, tris, vertex_values, tri, x, y, pixel, index, zq, order):
    """Every covered sample of a blended or cut-out draw's chunk: shaded once per (triangle,
    pixel) at the pixel centre, as the visible ones of an opaque draw are, then alpha-tested,
    depth-tested and blended per sample (``blend.draw_sample_fragments``)."""
    n_pix = fb.width * fb.height
    uniq, first, inverse = np.unique(tri * n_pix + pixel, return_index=True, return_inverse=True)
    vals = np.take(np.ascontiguousarray(vertex_values.T), tris.corner_vertex.T, axis=1).transpose(2, 1, 0)
    cols: dict = {}
    colors = shade.fragment_colors(draw, prep, outs, slots, tris.window, vals, tris.front, tri[first],
                                   x[first].astype(F32) + F32(0.5), y[first].astype(F32) + F32(0.5),
                                   pixel_offset=0.0, columns=cols)
    alpha = blend.fragment_alpha(draw.obj, slots, cols, len(first))
    rgba = np.concatenate([np.broadcast_to(colors, (len(first), 3)), alpha[:, None]], axis=1)
    blend.draw_sample_fragments(fb, draw.obj, index, depth.key_ranks(order, draw.obj.depth_func), zq,
                                rgba[inverse.reshape(-1)])


def resolve_samples(rgba: np.ndarray) -> np.ndarray:
    """(S, n) packed RGBA8 samples -> (n, 4) uint8, as Mesa's blitter resolves them
    (u_simple_shaders.c, util_make_fs_msaa_resolve: each sample fetched as float, summed in
    sample order from 0, times 1/S, then stored as unorm8 like any fragment colour)."""
    samples = rgba.shape[0]
    total = np.zeros((rgba.shape[1], 4), F32)
    for s in range(samples):
        u = rgba[s].view(np.uint8).reshape(-1, 4)
        total += u.astype(F32) * F32(1.0 / 255.0)
    mean = total * F32(1.0 / samples)
    c = np.fmin(np.fmax(mean, F32(0)), F32(1))
    return np.rint(c * F32(255)).astype(np.uint8)


def fetched_depth(zq: np.ndarray) -> np.ndarray:
    """24-bit depth values -> float32 as the driver's sampler reads them (``texelFetch``,
    and the blitter's depth fetch): float(z) times float32(1/(2^24 - 1)) (lp_bld_conv.c,
    lp_build_unsigned_norm_to_float: "a straight multiplication" for up to 24 bits), which
    lies one float32 step above z/(2^24 - 1) for many z."""
    return zq.astype(F32) * F32(1.0 / depth.DEPTH_MAX)


def resolve(fb: SampleFrameBuffer):
    """The sample buffers -> (H, W, 4) uint8 resolved colour and (H, W) float32 depth, top
    row first. The depth is sample 0's as the driver's depth blit leaves it: fetched
    (``fetched_depth``) and written back as a fragment depth (``depth.quantize``), so one
    24-bit step above the stored value where the fetch rounds up (measured: a depth test
    against the stored values shows they are exactly the single-sample ones)."""
    h, w = fb.height, fb.width
    color = resolve_samples(fb.rgba).reshape(h, w, 4)[::-1]
    depth_img = depth.to_window_depth(depth.quantize(fetched_depth(fb.zbuf[0]))).reshape(h, w)[::-1]
    return color, depth_img


def resolve_nearest(fb: SampleFrameBuffer):
    """``resolve`` with the depth of each pixel the smallest over its samples (msaa_depth
    "nearest"): GL's pass fetches every sample (``fetched_depth``), takes the minimum and
    writes it as a fragment depth, as the depth blit writes sample 0's; the fetch is
    monotonic, so that is the fetch of the smallest stored value."""
    h, w = fb.height, fb.width
    color = resolve_samples(fb.rgba).reshape(h, w, 4)[::-1]
    nearest = fetched_depth(fb.zbuf.min(axis=0))
    depth_img = depth.to_window_depth(depth.quantize(nearest)).reshape(h, w)[::-1]
    return color, depth_img


def sample_images(fb: SampleFrameBuffer):
    """Unresolved: (S, H, W, 4) uint8 colour and (S, H, W) float32 depth as ``texelFetch``
    reads them (``fetched_depth``), top row first."""
    s, h, w = fb.samples, fb.height, fb.width
    color = fb.rgba.view(np.uint8).reshape(s, h, w, 4)[:, ::-1]
    depth_img = fetched_depth(fb.zbuf).reshape(s, h, w)[:, ::-1]
    return color, depth_img
