"""Coverage and depth of random triangle soups: the reference's rasterizer and clipper
against the driver's, triangle by triangle.

Each GL triangle writes its gl_PrimitiveID; with depth testing off the last triangle
drawn over a pixel wins, so the image shows, per pixel, the highest-numbered triangle
covering it — one wrong pixel of one triangle's coverage shows up.
"""
from __future__ import annotations

import moderngl
import numpy as np
import pytest

from glpipe.reference import clip, depth, rasterize, transform
from glpipe.reference.interpolate import interpolate

ID_VS = """#version 330 core
in vec4 a_pos;
void main() { gl_Position = a_pos; }
"""
ID_FS = """#version 330 core
out vec4 f;
void main() {
    int id = gl_PrimitiveID + 1;
    f = vec4(float(id & 255), float((id >> 8) & 255), float((id >> 16) & 255), 255.0) / 255.0;
}
"""


@pytest.fixture(scope="module")
def id_renderer(gl_context):
    ctx = gl_context.ctx
    gl_context.make_current()
    prog = ctx.program(vertex_shader=ID_VS, fragment_shader=ID_FS)
    fbos = {}

    def draw(pos_clip: np.ndarray, width: int, height: int, depth_test: bool = False, cull: str = "none",
             depth_func: str = "<"):
        gl_context.make_current()
        key = (width, height)
        if key not in fbos:
            fbos[key] = ctx.framebuffer([ctx.renderbuffer(key, 4)], ctx.depth_renderbuffer(key))
        fbo = fbos[key]
        vbo = ctx.buffer(np.ascontiguousarray(pos_clip, np.float32).tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "4f", "a_pos")])
        fbo.use()
        ctx.viewport = (0, 0, width, height)
        ctx.provoking_vertex = moderngl.FIRST_VERTEX_CONVENTION
        ctx.front_face = "ccw"
        if cull == "none":
            ctx.disable(moderngl.CULL_FACE)
        else:
            ctx.enable(moderngl.CULL_FACE)
            ctx.cull_face = cull
        if depth_test:
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = depth_func
        else:
            ctx.disable(moderngl.DEPTH_TEST)
        ctx.clear(0, 0, 0, 0, depth=1.0)
        vao.render(moderngl.TRIANGLES)
        img = np.frombuffer(fbo.read(components=4), np.uint8).reshape(height, width, 4).astype(np.int64)
        z = np.frombuffer(fbo.read(components=1, attachment=-1, dtype="f4"), np.float32).reshape(height, width)
        vao.release()
        vbo.release()
        ctx.disable(moderngl.CULL_FACE)
        return img[..., 0] + (img[..., 1] << 8) + (img[..., 2] << 16) - 1, z   # row 0 = bottom

    yield draw
    gl_context.make_current()
    ctx.detect_framebuffer(0).use()
    for f in fbos.values():
        f.color_attachments[0].release()
        f.depth_attachment.release()
        f.release()
    prog.release()


def reference_ids(pos_clip: np.ndarray, width: int, height: int, depth_test: bool = False,
                  cull: str = "none", float_cull: str = "driver", depth_func: str = "less"):
    """The ID image of one array draw (``glDrawArrays``). float_cull: which triangles are
    also culled by their float area: "driver" those of batches that need clipping (the
    driver's rule), "none" or "all" to show a test would see a rule other than that."""
    tris = pos_clip.reshape(-1, 3, 4).astype(np.float32)
    c = clip.clip_triangles(tris, np.zeros((len(tris), 3, 1), np.float32))
    win = transform.viewport_transform(c.pos_clip, width, height, c.made)
    pipeline = {"driver": lambda: rasterize.draw_pipeline_faces(rasterize.driver_outside(tris).any(axis=1),
                                                                rasterize.BATCH_TRIANGLES_ARRAYS),
                "none": lambda: np.zeros(len(tris), bool), "all": lambda: np.ones(len(tris), bool)}[float_cull]()
    t = rasterize.setup(win, width, height, cull, float_cull=pipeline[c.source])
    f = rasterize.coverage(t)
    src = c.source[t.source[f.tri]]
    pixel = f.y * width + f.x
    ids = np.full(width * height, -1, np.int64)
    zimg = np.full(width * height, depth.DEPTH_MAX, np.int64)
    if depth_test:
        z = interpolate(t.window, t.window[:, :, 2:3], f.tri, f.x, f.y, perspective=False)[:, 0]
        vis = depth.resolve(pixel, depth.quantize(z), src, zimg, depth_func)
        ids[pixel[vis]] = src[vis]
    else:
        np.maximum.at(ids, pixel, src)
    return ids.reshape(height, width), depth.to_window_depth(zimg).reshape(height, width)


def slivers(rng, n, width, height, *, z_range=(-0.9, 0.9), margin=0):
    """(n, 3, 4) float32 clip-space slivers (w = 1): two corners a, b a few pixels apart
    (mostly on pixel centres, along a direction of small integer steps, so the segment
    crosses pixel centres), the third a hair off the segment between them, in random
    corner order. Their float and snapped areas are tiny and of random sign each: a hair
    under 1/512 pixel is lost or flipped by the snapping, one of ~1e-5 pixel decides the
    float area only through its float32 rounding, and a fifth lie exactly on the segment
    (float area 0) at a point the snapping moves off it. With margin 0 every corner is
    inside the viewport (no clipping), else within ``margin`` pixels of it."""
    lo_x, hi_x, lo_y, hi_y = 0.5 - margin, width - 0.5 + margin, 0.5 - margin, height - 0.5 + margin
    a = np.stack([rng.integers(0, int(hi_x - lo_x) + 1, n) + lo_x,
                  rng.integers(0, int(hi_y - lo_y) + 1, n) + lo_y], axis=1)
    step = rng.integers(-3, 4, (n, 2))
    step[(step == 0).all(axis=1), 0] = 1
    d = step * rng.integers(2, 8, (n, 1))
    b = a + d
    for k, (lo, hi) in enumerate(((lo_x, hi_x), (lo_y, hi_y))):
        out = (b[:, k] < lo) | (b[:, k] > hi)        # |d| <= half the range: the mirror fits,
        b[out, k] = a[out, k] - d[out, k]
        b[:, k] = np.clip(b[:, k], lo, hi)            # a viewport too small for that
    off_grid = rng.random(n) < 0.3
    a[off_grid] += rng.uniform(-0.5, 0.5, (off_grid.sum(), 2))
    b[off_grid] += rng.uniform(-0.5, 0.5, (off_grid.sum(), 2))
    along = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    hair = np.where(rng.random(n) < 0.5, rng.uniform(-1e-3, 1e-3, n), rng.uniform(-2e-5, 2e-5, n))
    t = rng.uniform(0.05, 0.95, n)
    on_segment = ~off_grid & (rng.random(n) < 0.3)   # t = k/4096: c is exact in float32
    t[on_segment] = rng.integers(205, 3891, on_segment.sum()) / 4096
    hair[on_segment] = 0
    c = a + t[:, None] * (b - a) + hair[:, None] * np.stack([-along[:, 1], along[:, 0]], 1)
    xy = np.take_along_axis(np.stack([a, b, c], axis=1),
                            rng.permuted(np.tile(np.arange(3), (n, 1)), axis=1)[..., None], axis=1)
    P = np.zeros((n, 3, 4))
    P[..., 0] = xy[..., 0] / width * 2 - 1
    P[..., 1] = xy[..., 1] / height * 2 - 1
    P[..., 2] = rng.uniform(*z_range, (n, 3))
    P[..., 3] = 1.0
    return P.astype(np.float32)


def soup(rng, n, width, height, *, z_range=(-0.9, 0.9), w_range=(1.0, 1.0), margin=4, n_slivers=0):
    """Random triangles on a half-pixel grid (vertices on pixel centres and edges), half of
    them sharing an edge with their predecessor, some nudged off the grid, some tiny;
    plus ``n_slivers`` slivers (``slivers``) at random places in the draw."""
    gx = rng.integers(-2 * margin, 2 * (width + margin), size=(n, 3))
    gy = rng.integers(-2 * margin, 2 * (height + margin), size=(n, 3))
    xw, yw = gx / 2.0, gy / 2.0
    nudge = rng.random((n, 3)) < 0.3
    xw = xw + np.where(nudge, rng.uniform(-0.02, 0.02, (n, 3)), 0)
    tiny = rng.random(n) < 0.2
    xw[tiny] = xw[tiny, :1] + rng.uniform(-1.5, 1.5, (tiny.sum(), 3))
    yw[tiny] = yw[tiny, :1] + rng.uniform(-1.5, 1.5, (tiny.sum(), 3))
    P = np.zeros((n, 3, 4))
    P[..., 0] = xw / width * 2 - 1
    P[..., 1] = yw / height * 2 - 1
    P[..., 2] = rng.uniform(*z_range, (n, 3))
    P[..., 3] = 1.0
    P[1::2, 0], P[1::2, 1] = P[0::2, 1], P[0::2, 0]          # shared edges, opposite winding
    if n_slivers:
        P = np.concatenate([P, slivers(rng, n_slivers, width, height, z_range=z_range, margin=margin)])
        P = P[rng.permutation(len(P))]
        n = len(P)
    P *= rng.uniform(*w_range, (n, 3, 1))                     # same NDC point, different w
    return P.reshape(-1, 4).astype(np.float32)


CULLS = ["none", "back", "front"]


@pytest.mark.parametrize("cull", CULLS)
@pytest.mark.parametrize("seed", range(6))
def test_random_soup_coverage_is_identical(id_renderer, seed, cull):
    """600 triangles and 200 slivers in one draw that needs clipping (corners up to 4
    pixels outside), so the driver culls in its draw pipeline."""
    rng = np.random.default_rng(seed)
    W, H = 64, 48
    P = soup(rng, 600, W, H, n_slivers=200)
    gl_ids, _ = id_renderer(P, W, H, cull=cull)
    ref_ids, _ = reference_ids(P, W, H, cull=cull)
    bad = np.argwhere(gl_ids != ref_ids)
    assert len(bad) == 0, f"{len(bad)} pixels differ, first (row from bottom, col): {bad[:5].tolist()}"


@pytest.mark.parametrize("cull", CULLS)
@pytest.mark.parametrize("seed", range(4))
def test_soup_crossing_near_far_and_behind_the_eye(id_renderer, seed, cull):
    """Triangles through the near and far planes, and with corners behind the eye (w < 0)."""
    rng = np.random.default_rng(100 + seed)
    W, H = 80, 60
    P = soup(rng, 500, W, H, z_range=(-2.5, 2.5), w_range=(-0.6, 2.0), margin=20, n_slivers=150)
    gl_ids, _ = id_renderer(P, W, H, cull=cull)
    ref_ids, _ = reference_ids(P, W, H, cull=cull)
    assert (gl_ids != ref_ids).sum() == 0


@pytest.mark.parametrize("cull", CULLS)
@pytest.mark.parametrize("seed", range(3))
def test_soup_depth_buffer(id_renderer, seed, cull):
    """With the depth test on, the visible triangle and the stored depth match the driver's."""
    rng = np.random.default_rng(200 + seed)
    W, H = 64, 64
    P = soup(rng, 800, W, H, z_range=(-1.2, 1.2), w_range=(0.5, 2.0), n_slivers=200)
    gl_ids, gl_z = id_renderer(P, W, H, depth_test=True, cull=cull)
    ref_ids, ref_z = reference_ids(P, W, H, depth_test=True, cull=cull)
    covered = gl_ids >= 0
    assert ((gl_ids >= 0) == (ref_ids >= 0)).all()
    # the driver's float32 operations reproduced: depth is bit-identical
    assert np.abs(gl_z - ref_z)[covered].max() == 0
    assert (gl_ids == ref_ids).all()


# A triangle with two equal corners, one corner right of the view volume: it needs
# clipping (so its batch goes through the draw module's pipeline) and covers nothing.
CLIPPED_DEGENERATE = np.array([[[0.1, 0.1, 0, 1], [0.1, 0.1, 0, 1], [3.0, 0.5, 0, 1]]], np.float32)


def _decisive_slivers(P: np.ndarray, width: int, height: int, cull: str) -> np.ndarray:
    """Rows of the (n, 3, 4) slivers P that cover a pixel when culled by their snapped
    area alone and are culled by their float area (the draw pipeline's rule)."""
    win = transform.viewport_transform(P, width, height)
    snapped = rasterize.setup(win, width, height, cull)
    covering = np.unique(snapped.source[rasterize.coverage(snapped).tri])
    both = rasterize.setup(win, width, height, cull, float_cull=np.ones(len(P), bool))
    return np.setdiff1d(covering, both.source)


def _issue_sliver(width, height):
    """A sliver inside the view whose snapped area says front-facing and whose float area
    says back-facing, covering one pixel: the first such one of a seeded search."""
    S = slivers(np.random.default_rng(12), 4000, width, height)
    win = transform.viewport_transform(S, width, height)
    det = rasterize.float_area(win[..., 0].T, win[..., 1].T)
    for i in _decisive_slivers(S, width, height, "back"):
        t = rasterize.setup(win[i:i + 1], width, height, "back")
        if len(t) and t.front[0] and det[i] < 0 and len(rasterize.coverage(t)) == 1:
            return S[i:i + 1]
    raise AssertionError("the search found no such sliver")


def test_sliver_after_a_clipped_triangle_is_culled_by_its_float_area(id_renderer):
    """Issue 12: in a draw where a triangle needs clipping the driver culls in its draw
    module (draw_pipe_cull.c, cull_tri: the float determinant of the window corners)
    before the rasterizer's set-up culls by the snapped area. A sliver whose two areas
    disagree is dropped there, drawn when alone (no clipping, set-up culling only) and
    drawn with culling off."""
    W, H = 64, 48
    sliver = _issue_sliver(W, H)
    after_clipped = np.concatenate([CLIPPED_DEGENERATE, sliver])
    for P, cull, drawn in [(sliver, "back", 1), (after_clipped, "none", 1), (after_clipped, "back", 0)]:
        gl_ids, _ = id_renderer(P, W, H, cull=cull)
        ref_ids, _ = reference_ids(P, W, H, cull=cull)
        assert (gl_ids == len(P) - 1).sum() == drawn, (cull, len(P))
        assert (gl_ids == ref_ids).all(), (cull, len(P))


@pytest.mark.parametrize("last_batched", [True, False], ids=["same-batch", "next-batch"])
def test_float_cull_reaches_exactly_one_batch(id_renderer, last_batched):
    """The draw module decides per batch of an array draw (4095 vertices): the sliver is
    culled by its float area only in the batch of the clipped triangle."""
    W, H = 64, 48
    sliver = _issue_sliver(W, H)
    k = rasterize.BATCH_TRIANGLES_ARRAYS - (1 if last_batched else 0)
    filler = np.tile(np.array([[[-0.5, -0.5, 0, 1]]], np.float32), (k - 1, 3, 1))   # zero area, inside
    P = np.concatenate([CLIPPED_DEGENERATE, filler, sliver])
    gl_ids, _ = id_renderer(P, W, H, cull="back")
    ref_ids, _ = reference_ids(P, W, H, cull="back")
    assert (gl_ids == k).sum() == (0 if last_batched else 1)
    assert (gl_ids == ref_ids).all()


def test_the_float_area_is_rounded_unfused(id_renderer, monkeypatch):
    """The cull stage's ``ex*fy - ey*fx`` rounds each product (compiled C, no FMA): among
    slivers whose float area has another sign when the first product is fused, the driver
    follows the unfused one every time."""
    W, H = 64, 48
    S = slivers(np.random.default_rng(21), 150000, W, H)
    unfused = _decisive_slivers(S, W, H, "back")

    def fused(x, y):
        ex, ey, fx, fy = x[0] - x[2], y[0] - y[2], x[1] - x[2], y[1] - y[2]
        return (ex.astype(np.float64) * fy - (ey * fx).astype(np.float64)).astype(np.float32)
    monkeypatch.setattr(rasterize, "float_area", fused)
    differ = np.setxor1d(unfused, _decisive_slivers(S, W, H, "back"))
    monkeypatch.undo()
    assert len(differ) >= 5
    for i in differ[:12]:
        P = np.concatenate([CLIPPED_DEGENERATE, S[i:i + 1]])
        gl_ids, _ = id_renderer(P, W, H, cull="back")
        ref_ids, _ = reference_ids(P, W, H, cull="back")
        assert (gl_ids == ref_ids).all() and ((gl_ids == 1).any() != (i in unfused))


@pytest.mark.parametrize("cull", ["back", "front"])
@pytest.mark.parametrize("layout", ["inside", "clipped-first", "clipped-second"])
@pytest.mark.parametrize("seed", range(2))
def test_slivers_with_culling_in_draws_with_and_without_clipping(id_renderer, seed, layout, cull):
    """4000 slivers in one draw of three batches: all inside, so no batch needs clipping
    and the set-up culls alone; or with a clipped triangle in the first or the second
    batch, which the draw pipeline then culls by float area too, the others not. Culling
    every sliver by its snapped area alone, or every one by its float area too, changes
    pixels: the test tells the driver's rule from both."""
    W, H = 96, 72
    rng = np.random.default_rng(300 + seed)
    # 4000 rather than 3000 (still three batches): on the unfused path (a CPU without FMA3,
    # glpipe.reference.driver) 3000 held only 40 decisive front-facing slivers, 4000 hold 57+
    S = slivers(rng, 4000, W, H)
    assert not rasterize.driver_outside(S).any()
    assert len(_decisive_slivers(S, W, H, cull)) > 50
    at = {"inside": None, "clipped-first": 0, "clipped-second": rasterize.BATCH_TRIANGLES_ARRAYS + 35}[layout]
    P = S if at is None else np.concatenate([S[:at], CLIPPED_DEGENERATE, S[at:]])
    gl_ids, _ = id_renderer(P, W, H, cull=cull)
    ref_ids, _ = reference_ids(P, W, H, cull=cull)
    assert (gl_ids == ref_ids).all(), f"{(gl_ids != ref_ids).sum()} pixels differ"
    for other, differs in (("none", at is not None), ("all", True)):
        other_ids, _ = reference_ids(P, W, H, cull=cull, float_cull=other)
        assert ((gl_ids != other_ids).sum() > 0) == differs, other


@pytest.mark.parametrize("func", ["less", "lequal"])
def test_a_zero_float_area_has_depth_one(id_renderer, func):
    """A sliver whose corners lie exactly on a line in float32, but not once snapped: the
    set-up's plane equations divide by its zero float area, its depth is NaN, and the
    driver's depth clamp makes that 1.0, so it fails "less" against the cleared buffer
    and passes "lequal" (reference/depth.py, quantize)."""
    W, H = 64, 48
    a, b = np.array([10.5, 10.5]), np.array([22.5, 14.5])
    c = a + (0.5 + 2.0 ** -12) * (b - a)                    # exact in float32, on segment a-b
    P = np.zeros((1, 3, 4), np.float32)
    P[0, :, :2] = np.stack([a, b, c]) / [W / 2, H / 2] - 1
    P[0, :, 2:] = [0.2, 1]
    win = transform.viewport_transform(P, W, H)
    assert rasterize.float_area(win[..., 0].T, win[..., 1].T)[0] == 0
    assert len(rasterize.coverage(rasterize.setup(win, W, H))) == 3
    gl_ids, gl_z = id_renderer(P, W, H, depth_test=True, depth_func={"less": "<", "lequal": "<="}[func])
    ref_ids, ref_z = reference_ids(P, W, H, depth_test=True, depth_func=func)
    assert (gl_ids >= 0).sum() == (3 if func == "lequal" else 0)
    assert (gl_ids == ref_ids).all() and (gl_z == ref_z).all() and (gl_z == 1).all()


def test_the_other_fill_convention_is_detected(id_renderer, monkeypatch):
    """The soup test has the power to tell the fill conventions apart."""
    rng = np.random.default_rng(0)
    W, H = 64, 48
    P = soup(rng, 600, W, H)
    gl_ids, _ = id_renderer(P, W, H)
    monkeypatch.setattr(rasterize, "BOTTOM_EDGE_RULE", not rasterize.BOTTOM_EDGE_RULE)
    ref_ids, _ = reference_ids(P, W, H)
    assert (gl_ids != ref_ids).sum() > 0


def test_shared_edges_cover_every_pixel_once():
    """A triangulated grid with vertices on pixel centres: every pixel exactly once."""
    W, H = 40, 30
    n = 7
    gx, gy = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1))
    rng = np.random.default_rng(3)
    gx[1:-1, 1:-1] += rng.uniform(-0.05, 0.05, (n - 1, n - 1))
    gy[1:-1, 1:-1] += rng.uniform(-0.05, 0.05, (n - 1, n - 1))
    tris = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = (gx[i, j], gy[i, j]), (gx[i, j + 1], gy[i, j + 1]), \
                         (gx[i + 1, j + 1], gy[i + 1, j + 1]), (gx[i + 1, j], gy[i + 1, j])
            tris += [[a, b, c], [a, c, d]]
    P = np.zeros((len(tris), 3, 4), np.float32)
    P[..., :2] = np.array(tris)
    P[..., 3] = 1
    win = transform.viewport_transform(P, W, H)
    f = rasterize.coverage(rasterize.setup(win, W, H))
    counts = np.bincount(f.y * W + f.x, minlength=W * H)
    assert (counts == 1).all()


def _edge_test_everywhere(t: rasterize.TriangleSetup, width: int, height: int) -> set:
    """The definition the scanline spans must reproduce: every pixel of the image where
    all three edge functions are > 0, inside the triangle's bounding box."""
    px = np.arange(width)[None, None, :]
    py = np.arange(height)[None, :, None]
    inside = np.ones((len(t), height, width), bool)
    for e in range(3):
        E = t.c[:, e, None, None] - t.dcdx[:, e, None, None] * px + t.dcdy[:, e, None, None] * py
        inside &= E > 0
    x0, y0, x1, y1 = (t.bbox[:, i, None, None] for i in range(4))
    inside &= (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
    ti, yy, xx = np.nonzero(inside)
    return set(zip(ti.tolist(), xx.tolist(), yy.tolist()))


@pytest.mark.parametrize("boxes,wide_box", [(True, 0), (True, 8), (False, 0)],
                         ids=["boxes-columns-at-once-and-scanlines", "boxes-column-by-column-and-scanlines",
                              "scanlines"])
@pytest.mark.parametrize("huge", [False, True], ids=["on-screen", "huge"])
@pytest.mark.parametrize("float_division", [True, False], ids=["float", "integer"])
def test_spans_equal_the_edge_test_at_every_pixel(monkeypatch, huge, float_division, boxes, wide_box):
    """Coverage from spans (small boxes by testing their centres, every column of a group at
    once or column by column, the others by scanline bounds: float64 floor division, or
    integer division when the edge values could exceed float64's exact range) = the
    per-pixel edge-function test."""
    monkeypatch.setattr(rasterize, "WIDE_BOX", wide_box)
    monkeypatch.setattr(rasterize, "BOX_MIN_TRIANGLES", 0)     # boxes tested however few
    if not float_division:
        monkeypatch.setattr(rasterize, "_FLOAT_EXACT", 0.0)
    if not boxes:
        monkeypatch.setattr(rasterize, "BOX_COLUMNS", 0)
    rng = np.random.default_rng(7)
    W, H = 48, 40
    P = soup(rng, 400, W, H).reshape(-1, 3, 4)
    if huge:       # corners up to 2^21 pixels away: edge values far beyond 2^53
        far = rng.random((len(P), 3)) < 0.4
        P[..., :2] = np.where(far[..., None], P[..., :2] * rng.uniform(2e4, 8e4, (len(P), 3, 1)), P[..., :2])
    win = transform.viewport_transform(P, W, H)
    t = rasterize.setup(win, W, H)
    assert len(t) > 300
    if huge:
        assert np.abs(t.c).max() > 2 ** 53
    w, h = t.bbox[:, 2] - t.bbox[:, 0] + 1, t.bbox[:, 3] - t.bbox[:, 1] + 1
    small = (w > 0) & (h > 0) & (w <= rasterize.BOX_COLUMNS) & (h <= rasterize.BOX_ROWS)
    assert (small.sum() > (10 if huge else 30) and (~small).sum() > 100) if boxes else not small.any()
    f = rasterize.coverage(t)
    got = list(zip(f.tri.tolist(), f.x.tolist(), f.y.tolist()))
    assert len(got) == len(set(got)), "a fragment was emitted twice"
    assert set(got) == _edge_test_everywhere(t, W, H)


def _fragment_set(t: rasterize.TriangleSetup) -> set:
    f = rasterize.coverage(t)
    return set(zip(t.source[f.tri].tolist(), f.x.tolist(), f.y.tolist()))


@pytest.mark.parametrize("rule", [False, True], ids=["top-left", "bottom-edge"])
@pytest.mark.parametrize("cull", CULLS)
@pytest.mark.parametrize("seed", range(3))
def test_a_covering_set_up_covers_the_same_pixels(monkeypatch, seed, cull, rule):
    """``setup(covering=True)`` first drops the triangles whose corners' extent holds no pixel
    centre, and gives the box of the centres within it: the same fragments of the same
    triangles (shared edges, vertices on centres, slivers, sub-pixel triangles, corners
    outside the image, float culling), per corner and per distinct vertex."""
    monkeypatch.setattr(rasterize, "BOTTOM_EDGE_RULE", rule)
    monkeypatch.setattr(rasterize, "COVERING_KEEP", 2.0)       # always test every triangle
    rng = np.random.default_rng(40 + seed)
    W, H = 64, 48
    P = soup(rng, 500, W, H, n_slivers=150).reshape(-1, 3, 4)
    # sub-pixel triangles around pixel centres and edges: most hold no centre
    c = np.stack([rng.integers(-2, 2 * W + 2, 600) / 2, rng.integers(-2, 2 * H + 2, 600) / 2], 1)
    sub = np.zeros((600, 3, 4), np.float32)
    sub[..., :2] = c[:, None] + rng.uniform(-0.6, 0.6, (600, 3, 2)) * rng.choice([0.02, 0.3, 1], (600, 1, 1))
    sub[..., 0] = sub[..., 0] / W * 2 - 1
    sub[..., 1] = sub[..., 1] / H * 2 - 1
    sub[..., 2], sub[..., 3] = rng.uniform(-0.5, 0.5, (600, 3)), 1
    P = np.concatenate([P, sub])[rng.permutation(len(P) + 600)]
    win = transform.viewport_transform(P, W, H)
    float_cull = rng.random(len(P)) < 0.5
    whole = rasterize.setup(win, W, H, cull, float_cull=float_cull)
    expected = _fragment_set(whole)
    covering = rasterize.setup(win, W, H, cull, float_cull=float_cull, covering=True)
    assert len(covering) < 0.8 * len(whole) and len(expected) > 2000
    assert _fragment_set(covering) == expected
    # the same through distinct vertices (rasterize.snap_vertices, as the renderer does it)
    window_v = win.reshape(-1, 4)
    cv = np.arange(len(window_v)).reshape(-1, 3)
    per_vertex = rasterize.setup(window_v, W, H, cull, corner_vertex=cv, float_cull=float_cull, covering=True,
                                 fixed=rasterize.snap_vertices(window_v, W, H))
    assert np.array_equal(per_vertex.source, covering.source) and np.array_equal(per_vertex.bbox, covering.bbox)
    # a covering triangle's box lies within the driver's box
    at = np.searchsorted(whole.source, covering.source)
    assert (covering.bbox[:, :2] >= whole.bbox[at, :2]).all() and (covering.bbox[:, 2:] == whole.bbox[at, 2:]).all()


@pytest.mark.parametrize("size", [(64, 48), (40000, 30)], ids=["small", "wide"])
def test_snap_vertices_is_vertex_fixed_with_pixel_cells(size):
    """``snap_vertices``: ``vertex_fixed``'s positions and flags, and each usable vertex's
    column and row of the last centre left of and below it, clamped to the image."""
    W, H = size
    rng = np.random.default_rng(5)
    n = 20000
    w = np.zeros((n, 4), np.float32)
    w[:, 0], w[:, 1] = rng.uniform(-2 * W, 3 * W, n), rng.uniform(-2 * H, 3 * H, n)
    w[::7, 0] = np.round(w[::7, 0] * 2) / 2                   # on centres and pixel edges
    w[::5, 1] = np.round(w[::5, 1] * 256) / 256
    w[::11, 0] = rng.choice([np.nan, np.inf, 1e9, -1e9, 2.0 ** 22, 2.0 ** 24 + 0.5, -2.0 ** 23], len(w[::11]))
    w[::13, 2] = np.nan
    w[:, 3] = 1
    xy, ok = rasterize.vertex_fixed(w)
    s = rasterize.snap_vertices(w, W, H)
    assert np.array_equal(s.x, xy[:, 0]) and np.array_equal(s.y, xy[:, 1]) and np.array_equal(s.ok, ok)
    assert not ok.all() and ok.mean() > 0.8
    mask = (1 << s.cell_bits) - 1
    for got, v, size in ((s.cells & mask, xy[:, 0], W), (s.cells >> s.cell_bits, xy[:, 1], H)):
        assert np.array_equal(got[ok], np.clip((v[ok] - 1) >> rasterize.SUBPIXEL_BITS, -1, size - 1) + 1)
