"""The reference's CPU model of the GLSL (glpipe.reference.glsl).

* The CPU model of the stock shaders equals the hand-written model (reference/lighting.py,
  shade.py, texture.py, glpipe/scene/procedural.py) bit for bit: vertex outputs and the
  float fragment colours before quantisation, on every example and on lit random-triangle
  soups through every program variant (flat, Gouraud, Phong; textured; every light kind;
  screen-linear; two-sided).
* User edits of the shaders, GL against the CPU model of the edited files, under the policy.
* Compile errors and unsupported constructs name the file and line.
"""
from __future__ import annotations

import importlib
import shutil
from pathlib import Path

import numpy as np
import pytest

import glpipe
from glpipe import Camera, Light, Mesh, Object, Scene, Texture, MATERIAL_PRESETS, primitives
from glpipe.errors import ShaderError
from glpipe.gl.shaders import packaged_shader_dir
from glpipe.reference import shade, transform

R = importlib.import_module("glpipe.reference.render")
from glpipe.reference.glsl import execute, program_model
from glpipe.scene.geometry import vertex_input
from glpipe.scene.prepare import prepare, texture_slots
from glpipe.testing.comparison import policy_for

from conftest import EXAMPLES

STOCK = packaged_shader_dir()
# hand-written column -> the stock shaders' varying
_VARYING = {"pos": "v_pos_eye", "normal": "v_normal_eye"}


def _bits(a):
    return np.ascontiguousarray(np.asarray(a, np.float32)).view(np.uint32)


def _same(a, b) -> bool:
    return a.shape == b.shape and np.array_equal(_bits(a), _bits(b))


def _vertex_outputs_equal(scene, width=96, height=96):
    prep = prepare(scene, width, height)
    for draw in prep.draws:
        mesh = draw.obj.mesh
        if mesh.n_faces == 0:
            continue
        slots = texture_slots(draw.obj)
        vin = vertex_input(mesh)
        verts = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        hand = shade.vertex_outputs(draw, prep, verts, vin, mesh, slots)
        pos_clip, model = program_model(draw, prep, slots, STOCK).vertex(draw, prep, slots, vin, mesh)
        assert _same(verts.pos_clip, pos_clip), f"{scene.name}: gl_Position differs"
        for name, cols in hand.columns.items():
            var = _VARYING.get(name, f"v_{name}")
            assert var in model.columns, f"{scene.name}: no varying {var}"
            assert _same(hand.unique[:, cols], model.unique[:, model.columns[var]]), \
                f"{scene.name}: vertex output {name} ({var}) differs"
            assert (hand.flat[cols] == model.flat[model.columns[var]]).all()


def _fragment_colors(scene, shaders, monkeypatch, width=96, height=96):
    """The float colour last written to each pixel (pixels ascending), and the frame."""
    got = []
    real = R.write_colors

    def record(fb, pixel, colors):
        got.append((np.array(pixel, np.int64), np.array(colors, np.float32)))
        return real(fb, pixel, colors)
    monkeypatch.setattr(R, "write_colors", record)
    frame = glpipe.render(scene, width, height, backend="reference", shaders=shaders)
    monkeypatch.setattr(R, "write_colors", real)
    if not got:
        return np.zeros(0, np.int64), np.zeros((0, 4), np.float32), frame
    pixel = np.concatenate([p for p, _ in got])
    colors = np.concatenate([np.pad(c, ((0, 0), (0, 4 - c.shape[1])), constant_values=1) for _, c in got])
    # a pixel's writes come in draw order (from one thread: its row band's); the last one stays
    last = len(pixel) - 1 - np.unique(pixel[::-1], return_index=True)[1]
    return pixel[last], colors[last], frame


def assert_model_equals_hand_written(scene, monkeypatch, width=96, height=96):
    # the hand-written model does not flush subnormals as the driver and the CPU model do
    # (reference/glsl/execute.py FLUSH_SUBNORMALS; test_model_flushes_subnormals_as_the_driver)
    monkeypatch.setattr(execute, "FLUSH_SUBNORMALS", False)
    _vertex_outputs_equal(scene, width, height)
    hand_px, hand, a = _fragment_colors(scene, None, monkeypatch, width, height)
    model_px, model, b = _fragment_colors(scene, STOCK, monkeypatch, width, height)
    # the hand-written path shades each row band's blocks as they are depth-tested (a pixel
    # may be written again by a later block), the model whole pieces: the float colour each
    # pixel keeps is the same, bit for bit
    assert (model[:, 3] == 1).all()
    assert np.array_equal(hand_px, model_px)
    assert _same(hand[:, :3], model[:, :3]), f"{scene.name}: a fragment colour differs"
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    return b


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_stock_model_equals_hand_written_on_examples(path, monkeypatch):
    scene = glpipe.load_scene(path)
    frame = assert_model_equals_hand_written(scene, monkeypatch, 128, 96)
    assert frame.color[..., 3].any()


def _soup(n, seed, spread=1.5):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-spread, spread, (n, 1, 3))
    pos = centres + rng.normal(scale=0.5, size=(n, 3, 3))
    nrm = rng.normal(size=(n * 3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tc = rng.uniform(-1, 2, (n * 3, 2))
    idx = np.arange(n * 3).reshape(-1, 3)
    return Mesh(pos.reshape(-1, 3), nrm, idx, idx, texcoords=tc, face_texcoords=idx, closed=False,
                name="soup")


_LIGHT_KINDS = {
    "directional": [Light(direction=(-0.4, -0.5, -1.0))],
    "point": [Light(position=(1.0, 2.0, 3.0), ambient=(0.1, 0.1, 0.1))],
    "attenuated": [Light(position=(-1.0, 1.0, 2.0), attenuation=(1.0, 0.2, 0.05))],
    "spot": [Light(position=(0.0, 0.0, 4.0), spot_direction=(0.0, 0.0, -1.0), spot_cutoff=25.0,
                   spot_exponent=8.0)],
    "mixed": [Light(direction=(0.3, 0.4, 1.0), diffuse=(0.3, 0.3, 0.6)),
              Light(position=(2.0, -1.0, 2.0), attenuation=(1.0, 0.1, 0.0), specular=(0.5, 0.5, 0.5)),
              Light(position=(-2.0, 2.0, 3.0), spot_direction=(0.5, -0.5, -1.0), spot_cutoff=40.0)],
}

_TEXTURES = {
    "none": (),
    "procedural": (Texture("checker", use="diffuse", scale=(3, 3)),
                   Texture("wood", use="color", scale=(1, 1), interpolation="affine")),
    "bump": (Texture("bricks", use="bump", scale=(2, 2), bump_height=0.02),
             Texture("radial", use="specular", wrap="mirror")),
}


def _variant_scene(shading, lights, textures, interpolation="perspective", two_sided=True, seed=0):
    mat = MATERIAL_PRESETS["shiny"]
    return Scene(objects=[Object(_soup(120, seed), mat, shading=shading, interpolation=interpolation,
                                 cull="none", two_sided=two_sided, textures=_TEXTURES[textures]),
                          Object(primitives.sphere(12, 8), MATERIAL_PRESETS["plastic"], shading=shading,
                                 translate=(0.5, 0.3, 0.5), scale=0.6, textures=_TEXTURES[textures])],
                 lights=_LIGHT_KINDS[lights], global_ambient=(0.05, 0.05, 0.05),
                 camera=Camera(eye=(0, 0, 4), target=(0, 0, 0), near=1.0, far=8.0),
                 name=f"{shading}-{lights}-{textures}-{interpolation}")


@pytest.mark.parametrize("lights", list(_LIGHT_KINDS))
@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_stock_model_equals_hand_written_per_light_kind(shading, lights, monkeypatch):
    assert_model_equals_hand_written(_variant_scene(shading, lights, "none"), monkeypatch)


@pytest.mark.parametrize("interpolation", ["perspective", "linear"])
@pytest.mark.parametrize("textures", ["procedural", "bump"])
@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_stock_model_equals_hand_written_textured(shading, textures, interpolation, monkeypatch):
    scene = _variant_scene(shading, "mixed", textures, interpolation, seed=1)
    assert_model_equals_hand_written(scene, monkeypatch)


def test_stock_model_equals_hand_written_one_sided_screen_linear(monkeypatch):
    for shading in ("gouraud", "phong"):
        scene = _variant_scene(shading, "point", "none", "linear", two_sided=False, seed=2)
        assert_model_equals_hand_written(scene, monkeypatch)


def test_model_in_pieces_and_flushes_keeps_the_bits(monkeypatch):
    """The model's fragment shader runs once over a draw's depth-tested pieces (render's
    _ProgramShading, colours written piece after piece), in runs of up to FRAGMENTS_PER_BATCH.
    Cut into many pieces and several runs per draw, overlapping two-sided faces with a bump
    map (quads) keep every colour: the hand-written model's, and the frame of one run per draw."""
    from glpipe.reference.glsl.program import ProgramModel
    scene = _variant_scene("phong", "mixed", "bump", seed=3)
    whole = assert_model_equals_hand_written(scene, monkeypatch, 128, 96)
    runs = []
    real_fragments = ProgramModel.fragments

    def fragments(self, draw, prep, outs, slots, batches):
        runs.append(len(batches))
        return real_fragments(self, draw, prep, outs, slots, batches)
    monkeypatch.setattr(ProgramModel, "fragments", fragments)
    monkeypatch.setattr(ProgramModel, "INTERPOLATION_BLOCK", 100)
    monkeypatch.setattr(R, "FRAGMENTS_PER_CHUNK", 300)
    monkeypatch.setattr(R, "FRAGMENTS_PER_BATCH", 2000)
    cut = assert_model_equals_hand_written(scene, monkeypatch, 128, 96)
    assert np.array_equal(whole.color, cut.color)
    assert max(runs) > 1 and len(runs) > len(scene.objects), runs      # pieces joined, flushed again


def test_unread_vertex_outputs_are_skipped_unless_loaded_back(tmp_path):
    """A vertex output no fragment input reads (the tangents of a shading without a bump map)
    is not computed (execute.unread_instructions, as Mesa's linker removes the varying); one the
    vertex shader loads back keeps its store, and the outputs read are the same bits either way."""
    scene = _variant_scene("phong", "point", "procedural", seed=4)
    readback = {"readback": [("phong.vert", "v_w = gl_Position.w;", "v_w = gl_Position.w + v_tangent_s.x;")]}
    prep = prepare(scene, 96, 96)
    draw = prep.draws[0]
    slots, mesh = texture_slots(draw.obj), draw.obj.mesh
    vin = vertex_input(mesh)
    for shaders, loaded_back in ((STOCK, False), (edited_shaders(tmp_path, "readback", readback), True)):
        model = program_model(draw, prep, slots, shaders)
        vm = model.vs.module
        assert {vm.name(v) for v in model.unread_outputs} == {"v_tangent_s", "v_tangent_t"}
        skipped = execute.unread_instructions(vm, model.unread_outputs)
        stores = {vm.name(ins.operands[0]): id(ins) in skipped for f in vm.functions.values()
                  for b in f.blocks.values() for ins in b.body if ins.op == "Store"}
        assert stores["v_tangent_t"] and stores["v_tangent_s"] != loaded_back, stores
        assert not stores["v_pos_eye"] and not stores["v_w"]
        pos, outs = model.vertex(draw, prep, slots, vin, mesh)
        model.unread_outputs = frozenset()
        try:
            pos_all, outs_all = model.vertex(draw, prep, slots, vin, mesh)
        finally:
            del model.unread_outputs
            model.__init__(*model.sources)
        assert _same(pos, pos_all) and _same(outs.unique, outs_all.unique)


def test_subnormal_check_and_builtins_on_active_lanes():
    """has_subnormal answers 0 < |x| < FLT_MIN for every bit pattern near both bounds, either
    sign, wherever the value lies in the array; the built-ins computed on a block's lanes only
    (execute.on_lanes) give those lanes the bits of computing every lane; min/max with a
    one-lane bound (no NaN select, execute._driver_min) keep the driver's zeros."""
    from glpipe.scene.procedural import has_subnormal
    tiny = np.finfo(np.float32).tiny
    bits = np.concatenate([np.arange(0, 1 << 24, 97, dtype=np.uint32),
                           np.arange(0x7F000000, 0x80000000, 4099, dtype=np.uint32),
                           np.array([0x007FFFFF, 0x00800000, 1, 0], np.uint32)])
    for sign in (0, 0x80000000):
        x = (bits | np.uint32(sign)).view(np.float32)
        want = (np.abs(x) < tiny) & (x != 0)
        for k in range(0, len(x), 997):
            block = x[k:k + 997]
            assert has_subnormal(block) == bool(want[k:k + 997].any())
            assert has_subnormal(block[::-1].reshape(1, -1).T) == bool(want[k:k + 997].any())
    assert not has_subnormal(np.zeros(0, np.float32))
    rng = np.random.default_rng(7)
    n = 5000
    special = np.array([0, -0.0, 1e-40, -1e-40, np.inf, -np.inf, np.nan, 1, -1, 88.7, -103.0], np.float32)
    x = np.where(rng.random(n) < 0.1, rng.choice(special, n), rng.normal(0, 3, n)).astype(np.float32)
    y = np.where(rng.random(n) < 0.1, rng.choice(special, n), rng.normal(0, 3, n)).astype(np.float32)
    mask = rng.random(n) < 0.4
    for name in sorted(execute.ON_ACTIVE_LANES):
        g = execute._EXT[name]
        args = (x, y) if name in ("Pow", "Atan2") else (x,)
        with np.errstate(all="ignore"):
            full, part = g(*args), execute.on_lanes(g, args, mask)
            vec = execute.on_lanes(g, tuple(np.stack([a, a[::-1]]) for a in args), mask)
        # a NaN's sign and payload come from NumPy's loops, which take operands in another order
        # in a SIMD body than in its scalar tail (so by position in the array, with or without
        # this): NaN lanes compare as NaN
        for got in (part, vec[0]):
            nan = np.isnan(full[mask])
            assert np.array_equal(np.isnan(got[mask]), nan), name
            assert np.array_equal(_bits(full)[mask][~nan], _bits(got)[mask][~nan]), name
    for a, b, want_min, want_max in ((-0.0, 0.0, 0.0, 0.0), (0.0, -0.0, -0.0, -0.0), (np.nan, 1.0, 1.0, 1.0)):
        av = np.full(33, a, np.float32)
        lo = execute._EXT["FMin"](av, np.array([b], np.float32))
        hi = execute._EXT["FMax"](av, np.array([b], np.float32))
        assert (_bits(lo) == _bits(np.float32(want_min))).all() and (_bits(hi) == _bits(np.float32(want_max))).all()


def _transform_feedback(gl_context, vs_text, fs_text, names, sizes, values, attributes):
    """The GL program's vertex outputs ``names`` for vertices ``attributes`` (name -> (n, k))."""
    import moderngl
    from glpipe.gl.renderer import _set
    ctx = gl_context.ctx
    gl_context.make_current()
    prog = ctx.program(vertex_shader=vs_text, fragment_shader=fs_text, varyings=names)
    for name, value in values.items():
        _set(prog, name, value)
    used = [(k, a) for k, a in attributes.items() if prog.get(k, None) is not None]
    data = np.hstack([np.asarray(a, np.float32) for _, a in used])
    fmt = " ".join(f"{a.shape[1]}f" for _, a in used)
    vbo = ctx.buffer(np.ascontiguousarray(data).tobytes())
    n = len(data)
    out = ctx.buffer(reserve=n * sum(sizes) * 4)
    vao = ctx.vertex_array(prog, [(vbo, fmt, *[k for k, _ in used])])
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    vao.transform(out, moderngl.POINTS, vertices=n)
    got = np.frombuffer(out.read(), np.float32).reshape(n, -1)
    ctx.detect_framebuffer(0).use()
    for o in (vao, vbo, out, prog, fbo):
        o.release()
    res, k = {}, 0
    for name, s in zip(names, sizes):
        res[name] = got[:, k:k + s]
        k += s
    return res


def test_model_flushes_subnormals_as_the_driver(gl_context):
    """The stock vertex shader by transform feedback on llvmpipe against its CPU model: where a
    value is subnormal in the hand-written model (a clip x of 1.3e-39 in radial_sphere), the
    driver and the CPU model have 0; and the vertex lighting (dot, normalize, length, pow as
    Mesa and gallivm compute them, reference/glsl/builtins.py) is the driver's bit for bit."""
    from glpipe.gl.programs import light_defines, program_defines, program_files, uniform_values
    from glpipe.gl.shaders import load_shader
    tiny = np.finfo(np.float32).tiny
    for scene, name in ((_variant_scene("flat", "mixed", "procedural", seed=1), "S"),
                        (glpipe.load_scene(Path(EXAMPLES[0]).parent / "radial_sphere.toml"), None)):
        prep = prepare(scene, 96, 96)
        draw = prep.draws[0]
        slots = texture_slots(draw.obj)
        vin = vertex_input(draw.obj.mesh)
        defines = program_defines(draw.obj.shading, draw.obj.interpolation, slots, light_defines(prep.lights))
        vs, fs = (load_shader(f, STOCK, defines) for f in program_files(draw.obj.shading))
        pos_clip, model = program_model(draw, prep, slots, STOCK).vertex(draw, prep, slots, vin, draw.obj.mesh)
        verts = transform.vertex_stage(vin.positions, vin.normals, draw.modelview, draw.projection,
                                       draw.normal_matrix)
        hand = shade.vertex_outputs(draw, prep, verts, vin, draw.obj.mesh, slots)
        attributes = {"a_position": vin.positions, "a_normal": vin.normals}
        if slots:
            from glpipe.scene.geometry import vertex_tangents
            ts, tt = vertex_tangents(draw.obj.mesh)
            attributes.update(a_texcoord=vin.texcoords, a_tangent_s=ts, a_tangent_t=tt)
        names = ["gl_Position"] + ([f"v_{name}"] if name else [])
        sizes = [4] + ([3] if name else [])
        gl = _transform_feedback(gl_context, vs.text, fs.text, names, sizes, uniform_values(prep, draw, slots),
                                 attributes)
        if name:
            h = hand.unique[:, hand.columns[name]]
            m = model.unique[:, model.columns[f"v_{name}"]]
            g = gl[f"v_{name}"]
        else:
            h, m, g = verts.pos_clip, pos_clip, gl["gl_Position"]
        if name:
            # the driver's pow (gallivm's exp2 makes no subnormal: 2^-127 and below are 0) and
            # its dot, normalize and length: the vertex lighting is the driver's to the bit
            assert _same(m, g), f"{scene.name}: v_{name} differs from the driver"
            assert _same(gl["gl_Position"], pos_clip)
            continue
        sub = (h != 0) & (np.abs(h) < tiny)
        assert sub.any(), f"{scene.name}: no subnormal to test"
        assert (g[sub] == 0).all() and (m[sub] == 0).all()
        assert _same(gl["gl_Position"], pos_clip)


# ---------------------------------------------------------------------------- user edits
# (file, the stock text, its replacement): what a user experimenting with the shaders writes
_PHONG_END = "    f_color = vec4(phong_lighting(pos_eye, n), 1.0);\n"
EDITS = {
    "toon": [("lighting.glsl", "float lambert = max(dot(s_hat, m), 0.0);",
              "float lambert = floor(max(dot(s_hat, m), 0.0) * 4.0) / 4.0;")],
    "rim": [("phong.frag", _PHONG_END, _PHONG_END +
             "    f_color.rgb += vec3(0.3, 0.3, 0.5) * pow(1.0 - max(dot(normalize(n), normalize(-pos_eye)),"
             " 0.0), 3.0);\n")],
    "fog": [("phong.frag", _PHONG_END, _PHONG_END +
             "    float fog = clamp((length(pos_eye) - 3.0) / 3.0, 0.0, 1.0);\n"
             "    f_color.rgb = mix(f_color.rgb, vec3(0.5, 0.6, 0.7), fog);\n")],
    "cutout": [("phong.frag", _PHONG_END, _PHONG_END +
                "    if (fract(pos_eye.x * 3.0) < 0.3)\n        discard;\n")],
    "loop_break": [("phong.frag", _PHONG_END, _PHONG_END +
                    "    float acc = 0.0;\n"
                    "    for (int i = 0; i < u_num_lights + 6; ++i) {\n"
                    "        if (acc > 0.6)\n            break;\n"
                    "        if (i == 1 && pos_eye.y > 0.0)\n            continue;\n"
                    "        acc += 0.15 * abs(normalize(n).x) + 0.05;\n"
                    "    }\n"
                    "    f_color.rgb *= 0.4 + acc;\n")],
    "struct_out": [("phong.frag", "void main()\n",
                    "struct Tint { vec3 color; float amount; };\n"
                    "void tint_of(vec3 n, out Tint t, inout float k)\n{\n"
                    "    t.color = abs(normalize(n));\n    t.amount = n.z > 0.0 ? 0.25 : 0.5;\n    k *= 0.9;\n}\n"
                    "void main()\n"),
                   ("phong.frag", _PHONG_END, _PHONG_END +
                    "    Tint t;\n    float k = 1.0;\n    tint_of(n, t, k);\n"
                    "    f_color.rgb = mix(f_color.rgb, t.color, t.amount) * k;\n")],
    "smoothstep": [("phong.frag", _PHONG_END, _PHONG_END +
                    "    f_color.rgb *= smoothstep(-1.0, 0.8, pos_eye.y);\n")],
    "frag_coord": [("phong.frag", _PHONG_END, _PHONG_END +
                    "    if (mod(gl_FragCoord.x, 8.0) < 4.0)\n        f_color.rgb *= 0.5;\n")],
    # issue 26: Mesa folds a constant expression in float32 per operation from the literal's
    # float32 value, so k is 965.899963 and not 965.9 (965.900024, glslang's 64-bit folding)
    "const_fold": [("phong.frag", _PHONG_END, _PHONG_END +
                    "    const float k = float(123 * 6 + 5) * 1.3;\n"
                    "    f_color.rgb *= (k == 965.9) ? 0.5 : 0.8;\n")],
    # constant built-ins folded with glibc's float functions: cosf's 0.49999997, expf's exp(1.3)
    "const_builtin": [("phong.frag", _PHONG_END, _PHONG_END +
                       "    const float half_ = cos(-1.0471975511966);\n"
                       "    f_color.rgb *= (half_ < 0.5 ? 0.5 : 0.8) + (exp(1.3) == 3.6692965 ? 0.1 : 0.2);\n")],
    "hemisphere": [("vertex_lit.vert", "    v_color = phong_lighting(pos_eye.xyz, normal_eye);\n",
                    "    float up = 0.5 + 0.5 * normalize(normal_eye).y;\n"
                    "    v_color = mix(vec3(0.1, 0.1, 0.25), vec3(0.9, 0.85, 0.6), up);\n")],
    "normals": [("vertex_lit.vert", "    v_color = phong_lighting(pos_eye.xyz, normal_eye);\n",
                 "    v_color = normalize(normal_eye) * 0.5 + 0.5;\n")],
}


# many of the language features at once, each lane taking its own path
_LANGUAGE = """
struct Band { vec3 tint; float width; };
const float SCALE = 3.0;
float bands(float x, inout int hits)
{
    float acc = 0.0;
    int n = int(mod(floor(abs(x) * SCALE), 4.0)) + 1;      // 1..4 iterations, per lane
    for (int i = 0; i < n; ++i) {
        for (int j = 0; j < 3; ++j) {
            if (j > i)
                break;
            acc += 0.03;
            hits += 1;
        }
    }
    int k = 0;
    do {
        k++;
        if ((k & 1) == 0)
            continue;
        acc += 0.01;
    } while (k < n);
    return acc;
}
"""
_LANGUAGE_MAIN = """
    vec3 nn = normalize(n);
    int hits = 0;
    float b = bands(pos_eye.x + pos_eye.y, hits);
    Band table[3] = Band[3](Band(vec3(1.0, 0.2, 0.2), 0.1), Band(vec3(0.2, 1.0, 0.2), 0.2),
                            Band(vec3(0.2, 0.2, 1.0), 0.3));
    int pick = hits % 3;
    vec3 c = table[pick].tint * table[pick].width;
    switch (hits) {
    case 1: c += vec3(0.05); break;
    case 3: c.r += 0.1;
    case 6: c.g += 0.1; break;
    default: c.b += 0.05;
    }
    uint bits = uint(hits) * 2654435761u;
    c += float(bits >> 30) * 0.02;
    mat3 m = mat3(1.0, 0.1, 0.0, 0.0, 1.0, 0.2, 0.3, 0.0, 1.0);
    vec3 r = reflect(-nn, vec3(0.0, 0.0, 1.0)) + inverse(m) * nn * determinant(m) + transpose(m)[0];
    vec3 t = refract(vec3(0.0, 0.0, -1.0), nn, 0.9);
    c += 0.05 * abs(r) + 0.05 * abs(t) + 0.02 * faceforward(nn, vec3(0.0, 0.0, -1.0), nn);
    c += 0.1 * clamp(cross(nn, vec3(0.0, 1.0, 0.0)), 0.0, 1.0) + step(0.0, nn.y) * 0.05;
    c = mix(c, vec3(b), 0.3) + 0.02 * (sin(pos_eye.x * 4.0) + cos(pos_eye.y * 3.0))
        + 0.01 * atan(pos_eye.y, pos_eye.x) + 0.01 * distance(pos_eye, vec3(0.0));
    f_color.rgb = 0.5 * f_color.rgb + 0.5 * clamp(c, 0.0, 1.0);
"""
EDITS["language"] = [("phong.frag", "void main()\n", _LANGUAGE + "void main()\n"),
                     ("phong.frag", _PHONG_END, _PHONG_END + _LANGUAGE_MAIN)]

# flat integer varyings from the vertex shader, bits exact: a band index, gl_VertexID % 5, and a
# uint whose bits read as a float32 signalling NaN (0x7F800001 + id), which float arithmetic quietens
EDITS["flat_int"] = [("phong.vert", "void main()\n{\n",
                      "flat out ivec2 v_band;\nflat out uint v_tag;\nvoid main()\n{\n"
                      "    v_band = ivec2(int(floor(a_position.x * 4.0)), gl_VertexID % 5);\n"
                      "    v_tag = 0x7F800001u + uint(gl_VertexID);\n"),
                     ("phong.frag", "void main()\n", "flat in ivec2 v_band;\nflat in uint v_tag;\nvoid main()\n"),
                     ("phong.frag", _PHONG_END, _PHONG_END +
                      "    f_color.rgb *= 0.6 + 0.1 * float((v_band.x + v_band.y) & 3) + 0.03 * float((v_tag >> 1) & 7u)\n"
                      "        + 0.2 * float((v_tag >> 22) & 1u);\n")]
# a noperspective varying: linear in window space, where smooth would be perspective-correct
_NOPERSPECTIVE = [("phong.vert", "void main()\n{\n",
                   "noperspective out vec2 v_screen;\nvoid main()\n{\n"
                   "    v_screen = a_position.xz * 2.0;\n"),
                  ("phong.frag", "void main()\n", "noperspective in vec2 v_screen;\nvoid main()\n"),
                  ("phong.frag", _PHONG_END, _PHONG_END +
                   "    f_color.rgb = mix(f_color.rgb, vec3(fract(v_screen), 0.5), 0.7);\n")]
EDITS["noperspective"] = _NOPERSPECTIVE


def edited_shaders(tmp_path, edit, edits=None) -> Path:
    """A copy of the shipped shaders in tmp_path with ``edits[edit]`` (default EDITS) applied:
    (file, old text, new text) each; a copy left by an earlier call is replaced."""
    d = Path(tmp_path) / f"shaders-{edit}"
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(STOCK, d)
    for name, old, new in (EDITS if edits is None else edits)[edit]:
        p = d / name
        text = p.read_text()
        assert old in text, f"the stock {name} changed: update the {edit} edit"
        p.write_text(text.replace(old, new, 1))
    return d


def _edit_scene(shading):
    return Scene(objects=[Object(primitives.sphere(40, 20), MATERIAL_PRESETS["plastic"], shading=shading),
                          Object(primitives.torus(24, 12, 0.9, 0.3), MATERIAL_PRESETS["shiny"], shading=shading,
                                 translate=(0.6, -0.4, 1.2), rotate=(60, 0, 20), scale=0.6)],
                 lights=[Light(position=(2.0, 3.0, 4.0)), Light(direction=(-1.0, 0.5, 0.5), diffuse=(0.3, 0.3, 0.4))],
                 camera=Camera(eye=(0, 0.3, 4.0), target=(0, 0, 0)), name=f"edits-{shading}")


@pytest.mark.parametrize("edit", list(EDITS))
def test_user_edit_gl_matches_cpu_model(edit, tmp_path, gl_context):
    d = edited_shaders(tmp_path, edit)
    shading = "gouraud" if any(f == "vertex_lit.vert" for f, _, _ in EDITS[edit]) else "phong"
    scene = _edit_scene(shading)
    gl = glpipe.render(scene, 96, 96, backend="gl", shaders=d)
    ref = glpipe.render(scene, 96, 96, backend="reference", shaders=d)
    stock = glpipe.render(scene, 96, 96, backend="reference")
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result, f"{edit}:\n{result.summary()}"
    # the edit shows: the CPU model follows the edited files, not the stock shaders
    assert not np.array_equal(ref.color, stock.color)


def _reference_error(d, shading="phong"):
    with pytest.raises(ShaderError) as e:
        glpipe.render(_edit_scene(shading), 32, 32, backend="reference", shaders=d)
    return str(e.value)


def test_compile_error_names_the_included_file_and_line(tmp_path, gl_context, monkeypatch):
    d = tmp_path / "broken"
    shutil.copytree(STOCK, d)
    p = d / "lighting.glsl"
    lines = p.read_text().split("\n")
    k = next(i for i, l in enumerate(lines) if "float lambert" in l)
    lines[k] = lines[k].replace("max(dot(s_hat, m), 0.0)", "max(dot(s_hat, m), undeclared_thing)")
    p.write_text("\n".join(lines))
    # with a GL context at hand the driver's verdict comes first (glpipe.gl.validate): its
    # messages as a GL render gives them, with the line excerpt
    msg = _reference_error(d)
    assert "GL driver" in msg and f"{p}:{k + 1}:" in msg and "undeclared_thing" in msg
    # the model's own (glslang's), on one line
    from glpipe.reference.glsl import program as P
    monkeypatch.setattr(P, "VALIDATORS", [])
    P._models.clear()
    msg = _reference_error(d)
    assert f"{p}:{k + 1}:" in msg and "undeclared_thing" in msg and "\n" not in msg


def phong_with_line(folder: Path, edit: str) -> tuple[Path, int]:
    """A copy of the shipped shaders in ``folder`` whose phong.frag has the line ``edit`` added
    at the end of main -> (phong.frag's path, the edit's line number)."""
    shutil.copytree(STOCK, folder)
    p = folder / "phong.frag"
    text = p.read_text().replace(_PHONG_END, _PHONG_END + edit + "\n", 1)
    p.write_text(text)
    return p, text.split("\n").index(edit) + 1


def test_unsupported_construct_names_file_line_and_construct(tmp_path):
    # (derivatives were the construct here until the model ran them: tests/test_glsl_derivatives.py)
    p, line = phong_with_line(tmp_path / "offsets",
                              "    f_color.rgb += textureOffset(u_tex_color, pos_eye.xy, ivec2(1, 0)).rgb;")
    msg = _reference_error(p.parent)
    assert f"{p}:{line}:" in msg and "offsets or gradients" in msg and "not supported" in msg


def test_a_reached_call_to_an_undefined_function_is_refused(tmp_path, monkeypatch):
    # declared, never defined: the driver links it only where every call is dead code
    # (tests/data/shader_tests/undefined-function-in-dead-code.shader_test); this one is reached
    p, line = phong_with_line(tmp_path / "undefined", "    f_color.rgb *= undefined_tint(n);")
    p.write_text(p.read_text().replace("void main()\n", "vec3 undefined_tint(vec3 n);\nvoid main()\n", 1))
    from glpipe.reference.glsl import program as P
    monkeypatch.setattr(P, "VALIDATORS", [])     # the model's own verdict, not the driver's
    P._models.clear()
    msg = _reference_error(p.parent)
    assert f"{p}:{line + 1}:" in msg and "undefined_tint" in msg and "never defined" in msg


def test_check_with_edited_shaders_compares_gl_with_their_cpu_model(tmp_path, capsys, gl_context):
    from glpipe.tools.cli import main
    d = edited_shaders(tmp_path, "toon")
    scene = Path(EXAMPLES[0]).parent / "red_in_green.toml"
    rc = main(["check", str(scene), "--shaders", str(d), "--size", "64x48", "--diff", str(tmp_path / "d.png")])
    out = capsys.readouterr().out
    assert rc == 0 and "AGREE" in out and "CPU model" in out


def test_endless_loop_is_an_error_not_a_hang(tmp_path, monkeypatch):
    monkeypatch.setattr(execute, "MAX_LOOP_TRIPS", 50)
    d = tmp_path / "endless"
    shutil.copytree(STOCK, d)
    p = d / "phong.frag"
    p.write_text(p.read_text().replace(_PHONG_END, _PHONG_END + "    float k = 0.0;\n"
                                       "    while (k >= 0.0)\n        k += 1.0;\n    f_color.r += k;\n", 1))
    msg = _reference_error(d)
    assert f"{p}:" in msg and "loop ran 50 times" in msg


def test_glpipe_shaders_makes_the_reference_run_the_edit(tmp_path, monkeypatch):
    d = edited_shaders(tmp_path, "normals")
    scene = _edit_scene("gouraud")
    stock = glpipe.render(scene, 48, 48, backend="reference")
    monkeypatch.setenv("GLPIPE_SHADERS", str(d))
    edited = glpipe.render(scene, 48, 48, backend="reference")
    assert np.array_equal(edited.color, glpipe.render(scene, 48, 48, backend="reference", shaders=d).color)
    assert not np.array_equal(edited.color, stock.color)


@pytest.mark.parametrize("textures", ["none", "procedural"])
@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_stock_model_equals_hand_written_with_vertex_colours(shading, textures, monkeypatch):
    """Meshes with per-vertex colours compile VERTEX_COLOR into the shaders; the CPU model
    reads the colour attribute as the GL path binds it and equals the hand-written model."""
    import dataclasses
    scene = _variant_scene(shading, "mixed", textures, seed=3)
    objs = tuple(dataclasses.replace(o, mesh=dataclasses.replace(
        o.mesh, colors=((o.mesh.positions - o.mesh.positions.min(0)) /
                        np.ptp(o.mesh.positions, axis=0).clip(1e-6)).astype(np.float32)))
        for o in scene.objects)
    assert_model_equals_hand_written(dataclasses.replace(scene, objects=objs), monkeypatch)


# ------------------------------------------------- what GLSL leaves undefined, as the driver does it
_UNDEFINED_VS = """in vec3 a_f;
in vec2 a_i;
uniform int u_max;
uniform int u_min;
out vec4 v_f;
out vec4 v_f2;
flat out ivec4 v_i;
flat out ivec4 v_i2;
flat out uvec4 v_u;
void main() {
    v_f = vec4(min(a_f.x, a_f.y), max(a_f.x, a_f.y), clamp(a_f.x, a_f.y, a_f.z), a_f.x / a_f.y);
    v_f2 = vec4(mod(a_f.x, a_f.y), a_f.z / a_f.x, 0.0, 0.0);
    int i = int(a_i.x), j = int(a_i.y);
    v_i = ivec4(i / j, i % j, u_max + i, u_max * i);
    v_i2 = ivec4(u_min / j, u_min % j, -u_min, u_min - i);
    uint ui = uint(i), uj = uint(j);
    v_u = uvec4(ui / uj, ui % uj, uint(u_max) * 3u + ui, 0u - ui);
    gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
}
"""
_UNDEFINED_FS = "out vec4 f_color;\nvoid main() { f_color = vec4(1.0); }\n"
_NAN, _INF = np.float32("nan"), np.float32("inf")
# per vertex (a, b, c): NaN in each operand position of min/max/clamp; x/0, 0/0, -x/0, -x/-0, inf/inf
_UNDEFINED_F = np.array([[_NAN, 1, 2], [1, _NAN, 2], [_NAN, _NAN, _NAN], [0.5, _NAN, 1], [0.5, 0, _NAN],
                         [_NAN, 0, 1], [1, 0, 0], [0, 0, 0], [-1, 0, 0], [-1, -0.0, 0], [_INF, _INF, 1],
                         [1, _INF, -_INF]], np.float32)
# per vertex (i, j): division and remainder by zero, negative operands, INT_MIN / -1, wrapping
_UNDEFINED_I = np.array([[7, 0], [-7, 0], [0, 0], [7, 2], [-7, 2], [7, -2], [-7, -2], [1, -1], [2, 1],
                         [-1, 3], [3, -1], [5, 0]], np.float32)
_UNDEFINED_OUT = {"v_f": np.float32, "v_f2": np.float32, "v_i": np.int32, "v_i2": np.int32, "v_u": np.uint32}
_UNDEFINED_U = {"u_max": 2147483647, "u_min": -2147483648}


def _undefined_model(tmp_path):
    """The CPU model of _UNDEFINED_VS: output name -> (vertices, 4), run with warnings as errors
    (int32 wrapping must be silent)."""
    import warnings
    from glpipe.gl.shaders import load_shader
    from glpipe.reference.glsl.program import Stage
    (tmp_path / "undefined.vert").write_text(_UNDEFINED_VS)
    st = Stage(load_shader("undefined.vert", tmp_path), "vertex")
    inputs = {st.vars[("Input", "a_f")]: _UNDEFINED_F.T.copy(), st.vars[("Input", "a_i")]: _UNDEFINED_I.T.copy()}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        outs, _ = st.run(inputs, st.uniforms(_UNDEFINED_U), {}, len(_UNDEFINED_F))
    n = len(_UNDEFINED_F)
    return {k: np.ascontiguousarray(np.broadcast_to(outs[st.vars[("Output", k)]], (4, n)).T).astype(dt)
            for k, dt in _UNDEFINED_OUT.items()}


def test_undefined_arithmetic_as_the_driver(gl_context, tmp_path):
    """NaN in min/max/clamp, float and integer division and remainder by zero, `%` on negative
    ints, int/uint wrapping: the driver's results by transform feedback equal the CPU model's
    bit for bit (the measured table is in docs/explanation/cpu-model.md)."""
    from glpipe.gl.shaders import GLSL_VERSION
    names = list(_UNDEFINED_OUT)
    gl = _transform_feedback(gl_context, GLSL_VERSION + "\n" + _UNDEFINED_VS, GLSL_VERSION + "\n" + _UNDEFINED_FS,
                             names, [4] * len(names), _UNDEFINED_U, {"a_f": _UNDEFINED_F, "a_i": _UNDEFINED_I})
    model = _undefined_model(tmp_path)
    for name, dt in _UNDEFINED_OUT.items():
        g = np.ascontiguousarray(gl[name]).view(dt)
        bad = np.flatnonzero((g.view(np.uint32) != model[name].view(np.uint32)).any(axis=1))
        assert bad.size == 0, (f"{name}: driver {g[bad].tolist()} model {model[name][bad].tolist()} "
                               f"for inputs {_UNDEFINED_F[bad].tolist()} / {_UNDEFINED_I[bad].tolist()}")


def test_undefined_arithmetic_documented_values(tmp_path):
    """The entries of docs/explanation/cpu-model.md's table, from the CPU model alone (runs where there is no GL)."""
    m = _undefined_model(tmp_path)
    f, i, i2, u = m["v_f"], m["v_i"], m["v_i2"], m["v_u"]
    assert f[0, :3].tolist() == [1, 1, 1] and f[1, :3].tolist() == [1, 1, 1]      # min/max/clamp(NaN, 1, 2)
    assert f[3, 2] == 0.5 and f[4, 2] == 0.5 and f[5, 2] == 0                     # NaN bound; clamp(NaN, 0, 1)
    assert np.isnan(f[2]).all()                                                    # all NaN: NaN
    assert f[6, 3] == _INF and np.isnan(f[7, 3]) and f[8, 3] == -_INF and f[9, 3] == _INF
    assert (i[[0, 1, 2, 11], 0] == 0).all() and (i[[0, 1, 2, 11], 1] == -1).all()  # int / 0, int % 0
    assert (u[[0, 1, 2, 11], :2] == 0xFFFFFFFF).all()                               # uint / 0, uint % 0
    assert i[5, 1] == 7 and i[4, 1] == 1 and i[9, 1] == 0                          # % as unsigned bits
    assert i[0, 2] == -2147483642 and i2[7, 0] == -2147483648 and i2[0, 2] == -2147483648   # wrapping



def test_flat_int_varying_through_the_clipper(tmp_path, gl_context):
    """The flat_int edit with the near plane cutting both objects: the clipper's new vertices
    carry the provoking vertex's int bits unchanged (reference/render.py restores the flat
    columns after clipping), so GL and the CPU model still agree under the policy."""
    d = edited_shaders(tmp_path, "flat_int")
    scene = _edit_scene("phong")
    scene = Scene(objects=scene.objects, lights=scene.lights,
                  camera=Camera(eye=(0, 0.3, 4.0), target=(0, 0, 0), near=3.6), name="edits-flat-int-clipped")
    gl = glpipe.render(scene, 96, 96, backend="gl", shaders=d)
    ref = glpipe.render(scene, 96, 96, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result, result.summary()


def test_noperspective_varying_is_screen_linear(tmp_path, gl_context):
    """A floor plane seen at a grazing angle (unclipped), its noperspective varying: GL and the
    CPU model agree under the policy, and the same shader with `smooth` differs from both far
    beyond it (so the model really interpolates in window space)."""
    d = edited_shaders(tmp_path, "noperspective")
    smooth = tmp_path / "smooth"
    shutil.copytree(d, smooth)
    for name in ("phong.vert", "phong.frag"):
        p = smooth / name
        p.write_text(p.read_text().replace("noperspective ", "smooth "))
    scene = Scene(objects=[Object(primitives.plane(1, 2.0), MATERIAL_PRESETS["plastic"], shading="phong")],
                  lights=[Light(position=(2.0, 3.0, 4.0))],
                  camera=Camera(eye=(0, 0.6, 1.9), target=(0, 0, -0.2), near=0.5), name="noperspective-floor")
    gl = glpipe.render(scene, 96, 96, backend="gl", shaders=d)
    ref = glpipe.render(scene, 96, 96, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result, result.summary()
    ref_smooth = glpipe.render(scene, 96, 96, backend="reference", shaders=smooth)
    assert not glpipe.compare(gl, ref_smooth, **policy_for(scene))


# a noperspective varying that is 1 on every vertex, shown magenta wherever it is not (a NaN)
_NOPERSPECTIVE_ONE = [("phong.vert", "void main()\n{\n",
                       "noperspective out float v_one;\nvoid main()\n{\n    v_one = 1.0 + 0.01 * a_position.x;\n"),
                      ("phong.frag", "void main()\n", "noperspective in float v_one;\nvoid main()\n"),
                      ("phong.frag", _PHONG_END, _PHONG_END +
                       "    if (!(v_one > 0.0 && v_one < 2.0)) f_color = vec4(1.0, 0.0, 1.0, 1.0);\n")]
EDITS["noperspective_one"] = _NOPERSPECTIVE_ONE


def _clipped_everywhere_plane() -> Scene:
    """Issue 12.1's plane, cut by the side planes and then the near plane."""
    return Scene(objects=[Object(primitives.plane(1), glpipe.Material(emission=(0.2, 0.1, 0.3)), scale=100,
                                 shading="phong")],
                 lights=[Light(direction=(0, -1, -0.5))], camera=Camera(eye=(0, 1, 3)), name="np-clipped")


def _magenta(frame):
    c = frame.color
    return (c[..., 0] == 255) & (c[..., 1] == 0) & (c[..., 2] == 255)


def test_driver_noperspective_nan_is_reported_not_copied(tmp_path, gl_context, capsys):
    """An edited shader's noperspective varying on a plane clipped by a side plane and then the
    near plane: the driver's clipper makes NaN there (Mesa draw_pipe_clip.c interp()); the
    reference shows what the specification requires, its model of the clipper
    (clip.driver_noperspective) the driver's image bit for bit, and exact mode reports those
    pixels as the driver's defect; a +3/255 error elsewhere still fails."""
    from glpipe.reference import clip
    from glpipe.tools.cli import main
    d = edited_shaders(tmp_path, "noperspective_one")
    scene = _clipped_everywhere_plane()
    gl = glpipe.render(scene, 64, 48, backend="gl", shaders=d)
    ref = glpipe.render(scene, 64, 48, backend="reference", shaders=d)
    nan = _magenta(gl)
    assert nan.sum() > 300 and not _magenta(ref).any()
    with clip.driver_noperspective():
        driver = glpipe.render(scene, 64, 48, backend="reference", shaders=d)
    assert np.array_equal(driver.color, gl.color)
    assert not glpipe.compare(gl, ref, mode="exact")            # the difference is not copied
    result = glpipe.compare(gl, ref, mode="exact", scene=scene, shaders=d)
    assert result and result.defects == nan.sum(), result.summary()
    assert "draw_pipe_clip.c, interp()" in result.summary()
    # a reference of other shaders (dimmed): the defect still explains only the NaN pixels
    import dataclasses
    dim = dataclasses.replace(ref, color=np.concatenate([(ref.color[..., :3] * 0.9).astype(np.uint8),
                                                         ref.color[..., 3:]], axis=2))
    other = glpipe.compare(gl, dim, mode="exact", scene=scene, shaders=d)
    assert not other and other.defects == nan.sum(), other.summary()
    ys, xs = np.nonzero((gl.color[..., 3] > 0) & ~nan)
    y, x = ys[len(ys) // 2], xs[len(xs) // 2]
    color = gl.color.copy()
    color[y, x, :3] = np.where(color[y, x, :3] > 127, color[y, x, :3] - 3, color[y, x, :3] + 3)
    bad = glpipe.compare(dataclasses.replace(gl, color=color), ref, mode="exact", scene=scene, shaders=d)
    assert not bad and bad.mismatch[y, x] and bad.mismatch.sum() == 1, bad.summary()
    assert main(["check", str(_scene_file(tmp_path, scene)), "--size", "64x48", "--shaders", str(d),
                 "--diff", str(tmp_path / "d.png")]) == 0
    assert "known driver defect" in capsys.readouterr().out


def _scene_file(tmp_path, scene) -> Path:
    p = tmp_path / "np.toml"
    p.write_text('''width = 64
height = 48
[camera]
eye = [0.0, 1.0, 3.0]
[[lights]]
direction = [0.0, -1.0, -0.5]
[[objects]]
mesh = "plane"
material = { emission = [0.2, 0.1, 0.3] }
scale = 100
shading = "phong"
''')
    assert glpipe.load_scene(p).camera == scene.camera
    return p


def test_texel_fetch_gl_matches_cpu_model(tmp_path, gl_context):
    """texelFetch on an image texture's unit at per-pixel integer coordinates, some outside the
    12x8 image (negative and past the edge: (0, 0, 0, 0) on the driver and in the model)."""
    d = tmp_path / "fetch"
    shutil.copytree(STOCK, d)
    p = d / "phong.frag"
    text = p.read_text()
    end = "#ifdef PASS_OBJECT_ID\n    f_object_id"          # after both branches: the textured one runs
    assert end in text
    p.write_text(text.replace(end, "#ifdef TEXTURED\n    ivec2 texel = ivec2(floor(gl_FragCoord.xy / 6.0)) - ivec2(2);\n"
                              "    f_color.rgb = mix(f_color.rgb, texelFetch(u_tex_color, texel, 0).rgb, 0.8);\n"
                              "#endif\n" + end, 1))
    img = np.random.default_rng(1).random((8, 12, 4)).astype(np.float32)
    img[..., 3] = 1
    scene = Scene(objects=[Object(primitives.plane(1, 2.0), MATERIAL_PRESETS["plastic"], shading="phong",
                                  textures=(Texture("img", image=img, use="color", filter="nearest"),),
                                  rotate=(70, 0, 0))],
                  lights=[Light(position=(2.0, 3.0, 4.0))], camera=Camera(eye=(0, 0, 3), target=(0, 0, 0)),
                  name="texel-fetch")
    gl = glpipe.render(scene, 96, 96, backend="gl", shaders=d)
    ref = glpipe.render(scene, 96, 96, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result, result.summary()
    assert not np.array_equal(ref.color, glpipe.render(scene, 96, 96, backend="reference").color)


# A varying the vertex shader sets to a uniform component (through `* 1.0 + 0.0`), to a
# constant, or to an expression of a uniform, shown as its float32 bits in the four channels
_BITS_OUT = ("    {\n        uint b = floatBitsToUint(v_probe);\n"
             "        f_color = vec4(float((b >> 24) & 255u), float((b >> 16) & 255u), float((b >> 8) & 255u),"
             " float(b & 255u)) / 255.0;\n    }\n")


def _probe_edit(expr):
    return [("phong.vert", "void main()\n{\n", f"out float v_probe;\nvoid main()\n{{\n    v_probe = {expr};\n"),
            ("phong.frag", "void main()\n", "in float v_probe;\nvoid main()\n"),
            ("phong.frag", _PHONG_END, _PHONG_END + _BITS_OUT)]


@pytest.mark.parametrize("expr,copied", [("u_modelview[3].z * 1.0 + 0.0", True), ("0.3", True),
                                         ("u_modelview[3].z * 0.5", False)])
def test_uniform_copy_varyings_as_the_driver(tmp_path, gl_context, expr, copied):
    """Mesa's linker replaces a fragment input whose vertex-shader value is a uniform load or a
    constant by that value (nir_link_opt_varyings): the fragment reads it exactly, where an
    interpolated value is a few ulps off. GL and the CPU model agree bit for bit on each form;
    only the copies are exact everywhere, so the test fails if the model treats either kind as
    the other."""
    d = edited_shaders(tmp_path, "probe", {"probe": _probe_edit(expr)})
    scene = Scene(objects=[Object(primitives.plane(4, 6.0), MATERIAL_PRESETS["plastic"], shading="phong")],
                  lights=[Light(position=(2.0, 3.0, 4.0))],
                  camera=Camera(eye=(0, 0.6, 1.9), target=(0, 0, -0.2), near=0.5), name="uniform-copy")
    gl = glpipe.render(scene, 96, 96, backend="gl", shaders=d)
    ref = glpipe.render(scene, 96, 96, backend="reference", shaders=d)
    drawn = gl.color[..., 3] > 0
    assert drawn.sum() > 1000 and (ref.color[..., 3] > 0).sum() == drawn.sum()
    bits = lambda f: (f.color.astype(np.uint32) * np.array([1 << 24, 1 << 16, 1 << 8, 1], np.uint32)).sum(-1)
    g, r = bits(gl)[drawn], bits(ref)[drawn]
    assert (g == r).all(), f"{(g != r).sum()} of {g.size} pixels differ"
    assert (len(np.unique(g)) == 1) == copied


def test_min_max_of_zeros_and_nan_do_not_depend_on_the_array():
    """The model's min/max/clamp of -0.0 and +0.0 (either order) and of NaN give the driver's rule
    (x86 minps/maxps then isnan(b) ? a, the second operand of equal zeros) at every position of
    arrays of every length: NumPy's fmin/fmax give the other zero in the scalar tail of a SIMD
    loop, so the model's verdicts changed with the CPU (an AVX2 machine's 8 lanes against an
    AVX-512 machine's 16) and with the vertex count."""
    nan = np.float32("nan")
    pairs = np.array([[-0.0, 0.0], [0.0, -0.0], [nan, 1.0], [1.0, nan], [nan, nan], [-1.0, -0.0]], np.float32)
    want_min = np.array([0.0, -0.0, 1.0, 1.0, nan, -1.0], np.float32)
    want_max = np.array([0.0, -0.0, 1.0, 1.0, nan, -0.0], np.float32)
    for n in range(1, 70):
        for k in range(len(pairs)):
            a = np.full(n, pairs[k, 0], np.float32)
            b = np.full(n, pairs[k, 1], np.float32)
            for op, want in (("FMin", want_min[k]), ("FMax", want_max[k]), ("NMin", want_min[k])):
                got = execute._EXT[op](a, b)
                assert (got.view(np.uint32) == np.float32(want).view(np.uint32)).all() or \
                    (np.isnan(want) and np.isnan(got).all()), (op, pairs[k].tolist(), n, got.tolist())
    x = np.full(13, -1.0, np.float32)
    got = execute._EXT["FClamp"](x, np.full(13, -0.0, np.float32), np.zeros(13, np.float32))
    assert (got.view(np.uint32) == 0).all(), got.tolist()     # max(-1, -0) = -0, min(-0, +0) = +0


_LINK_EDITS = {
    "type": ("out vec2 v_extra;", "v_extra = a_position.xy;", "in float v_extra;", "v_extra",
             "declared as type `vec2', but fragment shader input declared as type `float'"),
    "flat": ("flat out float v_extra;", "v_extra = a_position.x;", "in float v_extra;", "v_extra",
             "specifies flat interpolation qualifier"),
    "invariant": ("invariant out float v_extra;", "v_extra = a_position.x;", "in float v_extra;", "v_extra",
                  "has invariant qualifier, but fragment shader input lacks invariant qualifier"),
    "signedness": ("flat out int v_extra;", "v_extra = gl_VertexID;", "flat in uint v_extra;", "float(v_extra)",
                   "declared as type `int', but fragment shader input declared as type `uint'"),
}


@pytest.mark.parametrize("kind", list(_LINK_EDITS))
@pytest.mark.parametrize("with_driver", [True, False], ids=["driver", "model-only"])
def test_link_mismatch_is_refused_naming_both_declarations(tmp_path, gl_context, monkeypatch, kind, with_driver):
    """A varying declared differently in the two stages: GL refuses to link the program; the
    reference refuses it too, with the driver's message where a GL context is at hand and with
    its own interface check (the same words, both files and lines) where none is, never with a
    NumPy error."""
    from glpipe.reference.glsl import program as P
    vdecl, vset, fdecl, use, words = _LINK_EDITS[kind]
    edits = {kind: [("phong.vert", "void main()\n{\n", f"{vdecl}\nvoid main()\n{{\n    {vset}\n"),
                    ("phong.frag", "void main()\n", f"{fdecl}\nvoid main()\n"),
                    ("phong.frag", _PHONG_END, _PHONG_END + f"    f_color.r += 0.001 * {use};\n")]}
    d = edited_shaders(tmp_path, kind, edits)
    scene = _edit_scene("phong")
    with pytest.raises(ShaderError, match="link"):
        glpipe.render(scene, 32, 32, backend="gl", shaders=d)
    if not with_driver:
        monkeypatch.setattr(P, "VALIDATORS", [])
    P._models.clear()
    with pytest.raises(ShaderError) as e:
        glpipe.render(scene, 32, 32, backend="reference", shaders=d)
    text = str(e.value)
    assert words in text, text
    assert "phong.frag" in text and (with_driver or "phong.vert" in text), text


_LINE_EDITS = {
    "line": [("phong.frag", _PHONG_END, _PHONG_END + "#line 200\n"
              "    f_color.r = clamp(float(__LINE__ - 200) * 0.25 + 0.5, 0.0, 1.0);\n")],
    "file": [("phong.frag", _PHONG_END, _PHONG_END + "#line 7 3\n"
              "    f_color.g = float(__FILE__) * 0.2 + float(__LINE__) * 0.01;\n")],
    "include_line": [("lighting.glsl", "float lambert = max(dot(s_hat, m), 0.0);",
                      "float lambert = max(dot(s_hat, m), 0.0) * (float(__LINE__ % 7) * 0.1 + 0.4)"
                      " * (float(__FILE__) * 0.1 + 0.7);")],
}


@pytest.mark.parametrize("edit", list(_LINE_EDITS))
def test_line_and_file_as_the_driver(tmp_path, gl_context, edit):
    """__LINE__ and __FILE__ after the shader's own #line and inside an included file: the CPU
    model gives them the driver's values (glslang, fed the text with glpipe's #line directives
    blanked, gave the physical line: DIFFER at 85 % exact)."""
    d = edited_shaders(tmp_path, edit, _LINE_EDITS)
    scene = _edit_scene("phong")
    gl = glpipe.render(scene, 64, 64, backend="gl", shaders=d)
    ref = glpipe.render(scene, 64, 64, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result and result.exact_fraction > 0.995, result.summary()


def test_macro_of_line_is_refused(tmp_path):
    d = edited_shaders(tmp_path, "macro", {"macro": [("phong.frag", _PHONG_END, _PHONG_END +
                                                      "#define HERE __LINE__\n    f_color.r += float(HERE) * 0.0;\n")]})
    with pytest.raises(ShaderError, match="macro that expands to __LINE__"):
        glpipe.render(_edit_scene("phong"), 16, 16, backend="reference", shaders=d)


def test_defined_from_a_macro_as_the_driver(tmp_path, gl_context):
    """`#define NO_FOG !defined(USE_FOG)` then `#if NO_FOG`: Mesa's preprocessor evaluates the
    `defined` the macro expands to; the CPU model does too (glslang refused the shader)."""
    edits = {"defined": [("phong.frag", "void main()\n",
                          "#define USE_FOG 1\n#define NO_FOG !defined(USE_FOG)\n#define NO_RIM (NO_FOG || defined(NOPE))\n"
                          "void main()\n"),
                         ("phong.frag", _PHONG_END, _PHONG_END + "#if NO_FOG\n    f_color.r = 1.0;\n#elif !NO_RIM\n"
                          "    f_color.b = 1.0;\n#endif\n")]}
    d = edited_shaders(tmp_path, "defined", edits)
    scene = _edit_scene("phong")
    gl = glpipe.render(scene, 48, 48, backend="gl", shaders=d)
    ref = glpipe.render(scene, 48, 48, backend="reference", shaders=d)
    assert glpipe.compare(gl, ref, **policy_for(scene))
    drawn = gl.color[..., 3] > 0
    assert (gl.color[..., 2][drawn] == 255).all() and not (gl.color[..., 0][drawn] == 255).all()


def test_frag_depth_and_clip_distance_are_refused_not_ignored(tmp_path):
    """The driver acts on gl_FragDepth and gl_ClipDistance (llvmpipe clips by a written clip
    distance even with no plane enabled); the model would have ignored them silently."""
    p, line = phong_with_line(tmp_path / "depth", "    gl_FragDepth = 0.25;")
    msg = _reference_error(p.parent)
    assert f"{p}:{line}:" in msg and "gl_FragDepth" in msg and "not supported" in msg
    d = tmp_path / "clip"
    shutil.copytree(STOCK, d)
    v = d / "phong.vert"
    text = v.read_text().replace("    gl_Position = u_projection * pos_eye;",
                                 "    gl_Position = u_projection * pos_eye;\n    gl_ClipDistance[0] = a_position.x;", 1)
    v.write_text(text)
    msg = _reference_error(d)
    assert f"{v}:{text.split(chr(10)).index('    gl_ClipDistance[0] = a_position.x;') + 1}:" in msg
    assert "gl_ClipDistance" in msg


# a quantity that is exactly 0.0 on about half the fragments, and not a constant to either compiler
_HALF_ZERO = "floor(fract(pos_eye.x * 4.0) * 2.0)"
_DIVISION_EDITS = {
    # llvmpipe: 0.0 / x is +0.0 for every x; IEEE (the model before): NaN where x is 0
    "zero_dividend": [("phong.frag", _PHONG_END, _PHONG_END +
                       f"    f_color.r = isnan(0.0 / {_HALF_ZERO}) ? 1.0 : 0.2;\n")],
    # -0.0 is not the constant llvmpipe tests for: an IEEE division on both, ±inf and NaN
    "negative_zero_divisor": [("phong.frag", _PHONG_END, _PHONG_END +
                               f"    float q = {_HALF_ZERO} / -0.0;\n"
                               "    f_color.rg = vec2(isnan(q) ? 1.0 : 0.1, isinf(q) ? 1.0 : 0.3);\n")],
}


@pytest.mark.parametrize("edit", list(_DIVISION_EDITS))
def test_division_by_a_literal_zero_as_the_driver(tmp_path, gl_context, edit):
    d = edited_shaders(tmp_path, edit, _DIVISION_EDITS)
    scene = _edit_scene("phong")
    gl = glpipe.render(scene, 64, 64, backend="gl", shaders=d)
    ref = glpipe.render(scene, 64, 64, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result and result.exact_fraction > 0.995, result.summary()
    if edit == "zero_dividend":
        drawn = gl.color[..., 3] > 0
        assert not (gl.color[..., 0][drawn] == 255).any()      # never NaN on the driver


@pytest.mark.parametrize("expr", ["pos_eye.x / 0.0", "((pos_eye + 1.0) / 0.).y", "(vec2(pos_eye.x, 1.0) / vec2(0.0, 2.0)).x",
                                  "(mat2(pos_eye.x) / 0.0)[1].y"])
def test_division_by_the_constant_zero_is_refused(tmp_path, gl_context, expr):
    """x / 0.0: the driver compiles it, to LLVM's undef (0.0 in one shader, NaN or inf in another:
    execute.Machine._literal_zero_division); the model cannot reproduce a register's leftovers,
    so it refuses, at the line, rather than give IEEE's ±inf (what it did)."""
    p, line = phong_with_line(tmp_path / "div", f"    f_color.r += 0.001 * {expr};")
    glpipe.render(_edit_scene("phong"), 16, 16, backend="gl", shaders=p.parent)      # the driver compiles it
    msg = _reference_error(p.parent)
    assert f"{p}:{line}:" in msg and "division by the constant 0.0" in msg, msg


_GPU_SHADER5 = [("phong.frag", "#include \"lighting.glsl\"", "#extension GL_ARB_gpu_shader5 : enable\n#include \"lighting.glsl\"")]


def test_gpu_shader5_as_the_driver(tmp_path, gl_context):
    """`#extension GL_ARB_gpu_shader5 : enable` under #version 330: Mesa gives the shader the
    extension's built-ins; glslang, which knows the extension only in part, refused fma() as
    an unknown function ("the GL driver would refuse it too")."""
    edits = {"gs5": _GPU_SHADER5 + [("phong.frag", _PHONG_END, _PHONG_END +
                                     "    f_color.rg = vec2(fma(f_color.r, 0.5, 0.25), ldexp(f_color.g, -1));\n"
                                     "    f_color.b *= float(bitCount(int(pos_eye.x * 1000.0)) + findMSB(int(pos_eye.y * 99.0))) * 0.05;\n")]}
    d = edited_shaders(tmp_path, "gs5", edits)
    scene = _edit_scene("phong")
    gl = glpipe.render(scene, 64, 64, backend="gl", shaders=d)
    ref = glpipe.render(scene, 64, 64, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result and result.exact_fraction > 0.995, result.summary()


def test_gpu_shader5_function_the_model_lacks_is_named(tmp_path, gl_context):
    edits = {"gs5": _GPU_SHADER5}
    d = edited_shaders(tmp_path, "gs5", edits)
    p = d / "phong.frag"
    edit = "    f_color.g = interpolateAtCentroid(v_w) * 0.1;"
    text = p.read_text().replace(_PHONG_END, _PHONG_END + edit + "\n")
    p.write_text(text)
    line = text.split("\n").index(edit) + 1
    glpipe.render(_edit_scene("phong"), 16, 16, backend="gl", shaders=d)       # the driver compiles it
    msg = _reference_error(d)
    assert f"{p}:{line}:" in msg and "the built-in interpolateAtCentroid()" in msg and "not supported" in msg, msg


_LONG = "a" * 1100
_MESA_ACCEPTS = {
    # (declarations before the includes, lines at the end of main)
    # (one sampler type a shader: the untextured draw leaves every sampler on unit 0)
    "deprecated_lod_2d": ("", "    f_color.rgb = mix(f_color.rgb, texture2DLod(u_tex_color, pos_eye.xy, 0.0).rgb, 0.5)\n"
                              "        + texture2D(u_tex_color, n.xy).rgb * 0.1;\n"),
    "deprecated_lod_cube": ("uniform samplerCube u_cube;\n", "    f_color.rgb += textureCubeLod(u_cube, n, 0.0).rgb * 0.25;\n"),
    "long_identifier": (f"uniform float u_{_LONG};\n",
                        f"    float {_LONG} = 0.5 + u_{_LONG};\n    f_color.r *= {_LONG};\n"),
    "per_vertex_redeclared": ("", ""),      # (phong.vert: below)
    "unnamed_declaration": ("float[2];\n", "    const vec3[3];\n    int[2];\n    f_color.g *= 0.5;\n"),
}


@pytest.mark.parametrize("edit", list(_MESA_ACCEPTS))
def test_valid_shaders_glslang_refused_as_the_driver(tmp_path, gl_context, monkeypatch, edit):
    """Shaders Mesa compiles and glslang 12 refused ("the GL driver would refuse it too"):
    compile.mesa_accepts hands glslang the text it reads as Mesa does. The model's own
    verdict (no driver validation) and its pixels against the driver's."""
    from glpipe.reference.glsl import program as P
    head, tail = _MESA_ACCEPTS[edit]
    edits = {edit: [("phong.frag", '#include "lighting.glsl"', head + '#include "lighting.glsl"'),
                    ("phong.frag", _PHONG_END, _PHONG_END + tail)]}
    if edit == "per_vertex_redeclared":         # GLSL 1.50's built-in block, a subset of it
        edits[edit] = [("phong.vert", "void main()\n", "out gl_PerVertex { vec4 gl_Position; };\nvoid main()\n")]
    d = edited_shaders(tmp_path, edit, edits)
    scene = _edit_scene("phong")
    gl = glpipe.render(scene, 48, 48, backend="gl", shaders=d)
    monkeypatch.setattr(P, "VALIDATORS", [])
    P._models.clear()
    ref = glpipe.render(scene, 48, 48, backend="reference", shaders=d)
    result = glpipe.compare(gl, ref, **policy_for(scene))
    assert result and result.exact_fraction > 0.995, result.summary()


def test_texture_offset_on_an_array_shadow_sampler_is_a_construct_not_a_compile_error(tmp_path, gl_context,
                                                                                        monkeypatch):
    """textureOffset(sampler2DArrayShadow, ...) is GLSL 1.30 in Mesa, 4.30 in glslang: the model
    compiles it and then names what it cannot run (glpipe binds no array textures)."""
    from glpipe.reference.glsl import program as P
    edits = {"ofs": [("phong.frag", '#include "lighting.glsl"', 'uniform sampler2DArrayShadow u_layers;\n#include "lighting.glsl"'),
                     ("phong.frag", _PHONG_END, _PHONG_END +
                      "    f_color.r += textureOffset(u_layers, vec4(pos_eye, 0.5), ivec2(1, 0));\n")]}
    d = edited_shaders(tmp_path, "ofs", edits)
    glpipe.render(_edit_scene("phong"), 16, 16, backend="gl", shaders=d)          # the driver compiles it
    monkeypatch.setattr(P, "VALIDATORS", [])
    P._models.clear()
    msg = _reference_error(d)
    text = (d / "phong.frag").read_text().split("\n")
    line = next(k for k, t in enumerate(text, 1) if "textureOffset(u_layers" in t)
    assert f"phong.frag:{line}:" in msg and "does not compile" not in msg and "offsets" in msg, msg


# (declarations before phong.frag's includes, lines at the end of its main, Mesa's words)
_MESA_REFUSES = {
    "precision_first": ("highp in vec3 v_pos_eye_again;\n", "", "precision qualifiers must come last"),
    "precision_parameter": ("float scaled(highp in float x) { return 2.0 * x; }\n", "",
                            "precision qualifiers must come last"),
    "prototype_in_body": ("", "    float helper(float x);\n", "declaration of function `helper' not allowed within function body"),
    "extension_late": ("float early_global = 1.0;\n#extension GL_ARB_gpu_shader5 : enable\n", "",
                       "#extension directive is not allowed in the middle of a shader"),
    "reserved_image1DShadow": ("", "    float image1DShadow = 0.5;\n    f_color.r *= image1DShadow;\n",
                               "illegal use of reserved word `image1DShadow'"),
    "reserved_packed": ("", "    float packed = 0.5;\n    f_color.r *= packed;\n", "unexpected PACKED_TOK"),
    "hidden_builtin": ("int sin(int x) { return x; }\n", "    f_color.r = sin(f_color.r) + f_color.g;\n",
                       "no matching function for call to `sin"),
    "invariant_all_fragment": ("#pragma STDGL invariant(all)\n", "", "pragma `invariant(all)' cannot be used in a fragment shader"),
}


@pytest.mark.parametrize("with_driver", [True, False], ids=["driver", "model-only"])
@pytest.mark.parametrize("edit", list(_MESA_REFUSES))
def test_invalid_shaders_glslang_accepts_are_refused_as_the_driver(tmp_path, gl_context, monkeypatch, edit,
                                                                   with_driver):
    """Compile errors of Mesa's front end that glslang lets through (reference/glsl/mesa_rules.py):
    GL refuses the edit; the reference refuses it too, with a GL context (the driver's verdict)
    and without one (the model's own check), in the driver's words at phong.frag's line."""
    from glpipe.reference.glsl import program as P
    head, tail, words = _MESA_REFUSES[edit]
    edits = {edit: [("phong.frag", '#include "lighting.glsl"', head + '#include "lighting.glsl"')]
             + ([("phong.frag", _PHONG_END, _PHONG_END + tail)] if tail else [])}
    d = edited_shaders(tmp_path, edit, edits)
    scene = _edit_scene("phong")
    with pytest.raises(ShaderError) as e:
        glpipe.render(scene, 16, 16, backend="gl", shaders=d)
    assert words in str(e.value), str(e.value)
    if not with_driver:
        monkeypatch.setattr(P, "VALIDATORS", [])
    P._models.clear()
    msg = _reference_error(d)
    # the line Mesa names: the edit's last line, but the declaration for a reserved word
    at = (tail.split("\n")[0] if edit.startswith("reserved") else (tail or head).split("\n")[-2])
    text = (d / "phong.frag").read_text().split("\n")
    # searched from the edit's first line on: the shader has an #extension line of its own above
    start = text.index('#include "lighting.glsl"') - len(head.split("\n")) + 1
    line = text.index(at, start) + 1
    assert words in msg and f"phong.frag:{line}" in msg, msg


def test_division_by_the_constant_zero_is_any_value_in_conformance_mode(tmp_path, gl_context):
    """GLSL leaves x / 0.0 unspecified: conformance mode (what the specification allows) takes
    the driver's frame, whatever its undef gave, where the exact model refuses the shader."""
    from glpipe.reference import conformance as model
    from glpipe.testing import conformance
    p, _ = phong_with_line(tmp_path / "div", "    f_color.r = clamp(pos_eye.x / 0.0, 0.0, 1.0);")
    scene = _edit_scene("phong")
    frame = glpipe.render(scene, 32, 32, shaders=p.parent)
    result = conformance.check(frame, model.allowed(scene, 32, 32, shaders=p.parent))
    assert result.ok and result.widths["max_width"] == 255, result


def test_bitfield_outside_the_word_is_refused_by_name(tmp_path, gl_context):
    """bitfieldExtract with offset + bits > 32: GLSL leaves the result undefined; the model names it."""
    edits = {"gs5": _GPU_SHADER5 + [("phong.frag", _PHONG_END, _PHONG_END +
                                     "    f_color.g *= float(bitfieldExtract(int(pos_eye.x * 100.0), 30, 8) & 1);\n")]}
    d = edited_shaders(tmp_path, "gs5", edits)
    glpipe.render(_edit_scene("phong"), 16, 16, backend="gl", shaders=d)       # the driver compiles it
    msg = _reference_error(d)
    assert "the built-in bitfieldExtract()" in msg and "offset + bits > 32" in msg and "phong.frag:" in msg, msg
