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

    def draw(pos_clip: np.ndarray, width: int, height: int, depth_test: bool = False):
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
        ctx.disable(moderngl.CULL_FACE)
        if depth_test:
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
        else:
            ctx.disable(moderngl.DEPTH_TEST)
        ctx.clear(0, 0, 0, 0, depth=1.0)
        vao.render(moderngl.TRIANGLES)
        img = np.frombuffer(fbo.read(components=4), np.uint8).reshape(height, width, 4).astype(np.int64)
        z = np.frombuffer(fbo.read(components=1, attachment=-1, dtype="f4"), np.float32).reshape(height, width)
        vao.release()
        vbo.release()
        return img[..., 0] + (img[..., 1] << 8) + (img[..., 2] << 16) - 1, z   # row 0 = bottom

    yield draw
    gl_context.make_current()
    ctx.detect_framebuffer(0).use()
    for f in fbos.values():
        f.color_attachments[0].release()
        f.depth_attachment.release()
        f.release()
    prog.release()


def reference_ids(pos_clip: np.ndarray, width: int, height: int, depth_test: bool = False):
    tris = pos_clip.reshape(-1, 3, 4).astype(np.float32)
    c = clip.clip_triangles(tris, np.zeros((len(tris), 3, 1), np.float32))
    win = transform.viewport_transform(c.pos_clip, width, height, c.made)
    t = rasterize.setup(win, width, height, "none")
    f = rasterize.coverage(t)
    src = c.source[t.source[f.tri]]
    pixel = f.y * width + f.x
    ids = np.full(width * height, -1, np.int64)
    zimg = np.full(width * height, depth.DEPTH_MAX, np.int64)
    if depth_test:
        z = interpolate(t.window, t.window[:, :, 2:3], f.tri, f.x, f.y, perspective=False)[:, 0]
        vis = depth.resolve(pixel, depth.quantize(z), src, zimg, "less")
        ids[pixel[vis]] = src[vis]
    else:
        np.maximum.at(ids, pixel, src)
    return ids.reshape(height, width), depth.to_window_depth(zimg).reshape(height, width)


def soup(rng, n, width, height, *, z_range=(-0.9, 0.9), w_range=(1.0, 1.0), margin=4):
    """Random triangles on a half-pixel grid (vertices on pixel centres and edges), half of
    them sharing an edge with their predecessor, some nudged off the grid, some tiny."""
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
    P *= rng.uniform(*w_range, (n, 3, 1))                     # same NDC point, different w
    return P.reshape(-1, 4).astype(np.float32)


@pytest.mark.parametrize("seed", range(6))
def test_random_soup_coverage_is_identical(id_renderer, seed):
    rng = np.random.default_rng(seed)
    W, H = 64, 48
    P = soup(rng, 600, W, H)
    gl_ids, _ = id_renderer(P, W, H)
    ref_ids, _ = reference_ids(P, W, H)
    bad = np.argwhere(gl_ids != ref_ids)
    assert len(bad) == 0, f"{len(bad)} pixels differ, first (row from bottom, col): {bad[:5].tolist()}"


@pytest.mark.parametrize("seed", range(4))
def test_soup_crossing_near_far_and_behind_the_eye(id_renderer, seed):
    """Triangles through the near and far planes, and with corners behind the eye (w < 0)."""
    rng = np.random.default_rng(100 + seed)
    W, H = 80, 60
    P = soup(rng, 500, W, H, z_range=(-2.5, 2.5), w_range=(-0.6, 2.0), margin=20)
    gl_ids, _ = id_renderer(P, W, H)
    ref_ids, _ = reference_ids(P, W, H)
    assert (gl_ids != ref_ids).sum() == 0


@pytest.mark.parametrize("seed", range(3))
def test_soup_depth_buffer(id_renderer, seed):
    """With the depth test on, the visible triangle and the stored depth match the driver's."""
    rng = np.random.default_rng(200 + seed)
    W, H = 64, 64
    P = soup(rng, 800, W, H, z_range=(-1.2, 1.2), w_range=(0.5, 2.0))
    gl_ids, gl_z = id_renderer(P, W, H, depth_test=True)
    ref_ids, ref_z = reference_ids(P, W, H, depth_test=True)
    covered = gl_ids >= 0
    assert ((gl_ids >= 0) == (ref_ids >= 0)).all()
    # the driver's float32 operations reproduced: depth is bit-identical
    assert np.abs(gl_z - ref_z)[covered].max() == 0
    assert (gl_ids == ref_ids).all()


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


@pytest.mark.parametrize("huge", [False, True], ids=["on-screen", "huge"])
@pytest.mark.parametrize("float_division", [True, False], ids=["float", "integer"])
def test_spans_equal_the_edge_test_at_every_pixel(monkeypatch, huge, float_division):
    """Coverage from spans (float64 floor division, or integer division when the edge
    values could exceed float64's exact range) = the per-pixel edge-function test."""
    if not float_division:
        monkeypatch.setattr(rasterize, "_FLOAT_EXACT", 0.0)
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
    f = rasterize.coverage(t)
    got = list(zip(f.tri.tolist(), f.x.tolist(), f.y.tolist()))
    assert len(got) == len(set(got)), "a fragment was emitted twice"
    assert set(got) == _edge_test_everywhere(t, W, H)
