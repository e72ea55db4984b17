"""How close llvmpipe's float32 attribute interpolation (reproduced bit for bit by
reference.interpolate) comes to the bound conformance mode allows for it
(reference/conformance_colour.py, the module's "Interpolation bound").

    PYTHONPATH=. python benchmarks/interpolation_error.py [examples/x.toml ...]

Per example and object: the largest |llvmpipe - float64 exact| / bound over 200,000 random
points of the triangles (perspective-correct columns of the stock shading)."""
import sys
from pathlib import Path

import numpy as np

import glpipe
from glpipe.reference import clip, conformance_colour as cc, interpolate as ip, shade, transform
from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import prepare, texture_slots

paths = sys.argv[1:] or sorted(str(p) for p in Path("examples").glob("*.toml"))
for path in paths:
    scene = glpipe.load_scene(path)
    prep = prepare(scene, None, None, False)
    W, H = prep.width, prep.height
    for draw in prep.draws:
        mesh = draw.obj.mesh
        slots, vin = texture_slots(draw.obj), vertex_input(mesh)
        verts = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        outs = shade.vertex_outputs(draw, prep, verts, vin, mesh, slots)
        T = mesh.n_faces
        c = clip.clip_triangles(verts.pos_clip[outs.corner_vertex.reshape(T, 3)], outs.corners(0, T))
        win = transform.viewport_transform(c.pos_clip, W, H, c.made)
        ok = np.isfinite(win).all(axis=(1, 2))
        win, vals = win[ok], c.values[ok]
        rng = np.random.default_rng(0)
        tri = rng.integers(0, len(win), 200_000)
        b = rng.dirichlet((1, 1, 1), len(tri))
        xy = (b[:, :, None] * win[tri][:, :, :2]).sum(1)
        x = np.clip(np.floor(xy[:, 0]), 0, W - 1).astype(np.int64)
        y = np.clip(np.floor(xy[:, 1]), 0, H - 1).astype(np.int64)
        sm = ~outs.flat & ~outs.linear
        got = ip.interpolate(win, vals[:, :, sm], tri, x, y).astype(np.float64)
        w = win[tri].astype(np.float64)
        lam, g = cc._barycentrics(w, x + 0.5, y + 0.5)
        oow = w[:, :, 3]
        q = lam * oow
        v = vals[tri][:, :, sm].astype(np.float64)
        exact = ((q / q.sum(1, keepdims=True))[:, :, None] * v).sum(1)
        gs = (g * (W + H))[:, None]
        p = v * np.abs(oow)[:, :, None]
        e_p = cc.INTERP_VALUE * np.abs(p).max(1) + cc.INTERP_GRADIENT * gs * (p.max(1) - p.min(1))
        e_q = (cc.INTERP_VALUE * np.abs(oow).max(1) + cc.INTERP_GRADIENT * g * (W + H) * (oow.max(1) - oow.min(1)))
        bound = (e_p + np.abs(exact) * e_q[:, None]) / q.sum(1)[:, None] + 3 * cc.U32 * np.abs(exact)
        inside = (lam >= 0).all(1)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = (np.abs(got - exact) / bound)[inside]
        r = r[np.isfinite(r)]
        print(f"{Path(path).stem:22s} {mesh.name:14s} {r.max() if r.size else 0:.3f}")
