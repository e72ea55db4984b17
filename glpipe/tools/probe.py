"""``glpipe probe``: what the shaders computed for one pixel, from the reference's CPU model.

The fragment that won the depth test at a pixel is found by running the reference as a render
does (its fixed-function stages: clipping, set-up, rasterization, interpolation, depth test),
with the CPU model of the shaders in use as its programmable stages, and watching the
fragment batches for that pixel. That one fragment is then run again through an unoptimised
compilation of the same fragment shader (``compile_stage(optimise=False)``: spirv-opt's
inlining and mem2reg drop the names of locals, glslang's own module keeps every OpName and
OpLine), which records each store to a named variable and each intermediate result, with its
source line. Its final colour equals the render's (tests/test_probe.py), so the values shown
are the values the model rendered.

``probe_variable`` does the same for every pixel at once: the last value stored to a named
variable (or an input's value) in the fragment that won each pixel.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from glpipe.errors import SceneError, UsageError
from glpipe.gl.programs import uniform_values
from glpipe.reference import depth, output
from glpipe.reference.glsl import program_model, spirv
from glpipe.reference.glsl.execute import Machine
from glpipe.reference.glsl.program import Stage, quad_lanes
from glpipe.reference.interpolate import interpolate
from glpipe.reference.render import FrameBuffer, draw_object
from glpipe.scene.prepare import prepare, texture_slots

F32 = np.float32

# results that only move a value (loads, pointers, copies, component picks) are not listed as
# intermediates: the value they move is listed where it was computed
_MOVES = {"Load", "AccessChain", "InBoundsAccessChain", "Variable", "CopyObject", "CompositeExtract",
          "VectorShuffle", "SampledImage", "Image", "Phi", "Undef"}
_BINARY = {"FAdd": "+", "IAdd": "+", "FSub": "-", "ISub": "-", "FMul": "*", "IMul": "*",
           "VectorTimesScalar": "*", "MatrixTimesScalar": "*", "MatrixTimesVector": "*",
           "VectorTimesMatrix": "*", "MatrixTimesMatrix": "*", "FDiv": "/", "SDiv": "/", "UDiv": "/",
           "FOrdLessThan": "<", "FOrdGreaterThan": ">", "FOrdLessThanEqual": "<=",
           "FOrdGreaterThanEqual": ">=", "FOrdEqual": "==", "FOrdNotEqual": "!=", "FUnordNotEqual": "!=",
           "SLessThan": "<", "SGreaterThan": ">", "SLessThanEqual": "<=", "SGreaterThanEqual": ">=",
           "IEqual": "==", "INotEqual": "!=", "LogicalAnd": "&&", "LogicalOr": "||",
           "LogicalEqual": "==", "LogicalNotEqual": "!=", "BitwiseAnd": "&", "BitwiseOr": "|",
           "BitwiseXor": "^", "ShiftLeftLogical": "<<", "ShiftRightLogical": ">>",
           "ShiftRightArithmetic": ">>", "SRem": "%", "UMod": "%", "SMod": "%"}
_EXPR_MAX = 60


def type_name(m, tid) -> str:
    """A SPIR-V type as GLSL spells it (vec3, ivec2, mat4, float[8], the struct's name)."""
    return spirv.type_name(m, tid)


def format_value(v) -> str:
    """One lane's value: a scalar, (x, y, z) for a vector, [col, ...] for a matrix, 9 digits."""
    if isinstance(v, list):
        return "{" + ", ".join(format_value(x) for x in v) + "}"
    a = np.asarray(v)
    if a.dtype == bool:
        return ("true" if a else "false") if a.ndim == 0 else "(" + ", ".join(
            "true" if x else "false" for x in a) + ")"
    if a.ndim == 0:
        return f"{a.item():.9g}" if a.dtype.kind == "f" else str(a.item())
    return "(" + ", ".join(format_value(x) for x in a) + ")"


def _lane(v, k=0):
    """Lane ``k`` of an executor value (lanes on the last axis; length 1 = uniform)."""
    if isinstance(v, list):
        return [_lane(x, k) for x in v]
    a = np.asarray(v)
    return a[..., min(k, a.shape[-1] - 1)].copy()


@dataclass
class Row:
    """One recorded value: kind "input", "local" (a store to a named variable) or "value" (an
    intermediate result, named by the expression that made it); where: "file:line"."""

    kind: str
    name: str
    type: str
    value: object
    where: str = ""


class Trace:
    """Records, for ``Machine(trace=...)``, every store to a named variable and every
    intermediate result of a one-lane run; or, with ``only``, the last value stored to
    variables of that name on every lane (``final``, ``assigned``)."""

    def __init__(self, module, lines, only: str | None = None, lane: int = 0):
        self.m, self.lines, self.only, self.lane = module, lines, only, lane
        self.rows: list[Row] = []
        self.expr: dict = {}            # result id -> expression text
        self.named: dict = {}           # pointer id -> the named pointer it points into
        self.final = None
        self.assigned = None
        self.types: dict = {}           # result id -> type id

    def _where(self, ins) -> str:
        w = self.lines.where(ins.line)
        path, _, line = w.rpartition(":")
        return f"{Path(path).name}:{line}" if path else w

    def _text(self, i) -> str:
        t = self.expr.get(i)
        if t is not None:
            return t
        if i in self.m.names:
            return self.m.names[i]
        if i in self.m.constants:
            return _const_text(self.m, i)
        return f"%{i}"

    def store(self, machine, ins, mask):
        ptr = ins.operands[0]
        named = self.named.get(ptr, ptr)
        name = self.m.names.get(named)
        if name is None:
            return
        if self.only is not None:
            if name != self.only:
                return
            v = machine.load(named)
            n = machine.n
            if isinstance(v, list):
                raise UsageError(f"--var {name}: an array or struct; pick a float, vector or matrix variable")
            v = np.broadcast_to(v, v.shape[:-1] + (n,))
            self.final = v.copy() if self.final is None else np.where(mask, v, self.final)
            self.assigned = mask.copy() if self.assigned is None else (self.assigned | mask)
            return
        if not mask[self.lane]:
            return
        tid = self.m.pointee(self._ptr_type(named))
        self.rows.append(Row("local", name, type_name(self.m, tid), _lane(machine.load(named), self.lane),
                             self._where(ins)))

    def _ptr_type(self, pid):
        if pid in self.m.variables:
            return self.m.variables[pid][0]
        if pid in self.m.param_types:
            return self.m.param_types[pid]
        return self.types[pid]

    def value(self, machine, ins, v, mask):
        self.types[ins.result] = ins.type_id
        op, o = ins.op, ins.operands
        if op in ("AccessChain", "InBoundsAccessChain"):
            self.named[ins.result] = self.named.get(o[0], o[0])
            self.expr[ins.result] = self._chain_text(o)
            return
        if op == "Variable":
            self.expr[ins.result] = self.m.names.get(ins.result, f"%{ins.result}")
            return
        self.expr[ins.result] = self._describe(ins)
        if self.only is not None or op in _MOVES or v is None or not mask[self.lane]:
            return
        if isinstance(v, tuple):
            return
        self.rows.append(Row("value", self.expr[ins.result], type_name(self.m, ins.type_id),
                             _lane(v, self.lane), self._where(ins)))

    def _chain_text(self, o) -> str:
        # member indices show as [k] too: SPIR-V's access chains index structs by number
        return self._text(o[0]) + "".join(f"[{self._text(i)}]" for i in o[1:])

    def _describe(self, ins) -> str:
        op, o = ins.op, ins.operands
        t = self._text
        if op == "Load":
            s = t(o[0])
        elif op in _BINARY and len(o) == 2:
            s = f"{_paren(t(o[0]))} {_BINARY[op]} {_paren(t(o[1]))}"
        elif op in ("FNegate", "SNegate"):
            s = f"-{_paren(t(o[0]))}"
        elif op == "LogicalNot":
            s = f"!{_paren(t(o[0]))}"
        elif op == "Dot":
            s = f"dot({t(o[0])}, {t(o[1])})"
        elif op == "ExtInst":
            from glpipe.reference.glsl.optable import GLSL_STD_450
            fname = GLSL_STD_450.get(o[1], str(o[1]))
            fname = {"FMax": "max", "FMin": "min", "FClamp": "clamp", "FAbs": "abs", "FMix": "mix",
                     "InverseSqrt": "inversesqrt", "SmoothStep": "smoothstep"}.get(fname, fname[:1].lower() + fname[1:])
            s = f"{fname}({', '.join(t(i) for i in o[2:])})"
        elif op == "Select":
            s = f"{_paren(t(o[0]))} ? {_paren(t(o[1]))} : {_paren(t(o[2]))}"
        elif op == "CompositeExtract":
            s = t(o[0]) + "".join(f".{'xyzw'[k]}" if k < 4 else f"[{k}]" for k in o[1:])
        elif op == "VectorShuffle" and o[0] == o[1]:
            s = t(o[0]) + "." + "".join("xyzw"[k] for k in o[2:] if k < 4)
        elif op == "CompositeConstruct":
            s = f"{type_name(self.m, ins.type_id)}({', '.join(t(i) for i in o)})"
        elif op == "FunctionCall":
            s = f"{self.m.names.get(o[0], 'function').split('(')[0]}(...)"
        elif op.startswith("Convert"):
            s = f"{type_name(self.m, ins.type_id)}({t(o[0])})"
        else:
            s = f"Op{op}"
        return s if len(s) <= _EXPR_MAX else f"%{ins.result} = Op{op}"


def _paren(s: str) -> str:
    return f"({s})" if " " in s and not (s.startswith("(") and s.endswith(")")) else s


def _const_text(m, cid) -> str:
    tid, raw = m.constants[cid]
    t = m.types[tid]
    if isinstance(raw, bool):
        return "true" if raw else "false"
    if raw is None:
        return f"{type_name(m, tid)}(0)"
    if raw and raw[0] == "composite":
        return f"{type_name(m, tid)}({', '.join(_const_text(m, c) for c in raw[1:])})"
    if t.kind == "float":
        return f"{np.array([raw[0]], np.uint32).view(F32)[0]:.9g}"
    if t.kind == "int":
        return str(np.array([raw[0]], np.uint32).view(np.int32 if t.signed else np.uint32)[0])
    return "?"


# ---------------------------------------------------------------------- finding the fragment
@dataclass
class _Fragment:
    draw_index: int
    recorder: object
    window: np.ndarray      # (1, 3, 4) the set-up triangle's corners
    values: np.ndarray      # (1, 3, K) the vertex outputs at its corners
    front: np.ndarray       # (1,) bool
    x: int
    y: int                  # row 0 = bottom, as the reference's buffers
    killed: bool
    packed: int             # the colour as the frame buffer holds it
    zq: int
    rgba: np.ndarray        # the optimised model's colour, float32


class _Recorder:
    """Stands in for a ``ProgramModel`` in ``draw_object``: runs it, and keeps the fragments at
    the probed pixel (and, for ``probe_variable``, the variable over every fragment)."""

    def __init__(self, model, draw_index, pixel, variable=None):
        self.model, self.draw_index, self.pixel = model, draw_index, pixel
        self.discards = model.discards
        self.variable = variable
        self.found: list[_Fragment] = []
        self.pos_clip = self.outs = None
        self.draw = self.prep = self.slots = None

    def vertex(self, draw, prep, slots, vin, mesh):
        self.pos_clip, self.outs = self.model.vertex(draw, prep, slots, vin, mesh)
        return self.pos_clip, self.outs

    def fragment(self, draw, prep, outs, slots, window, values, front, tri, x, y):
        self.draw, self.prep, self.slots = draw, prep, slots
        rgba, killed = self.model.fragment(draw, prep, outs, slots, window, values, front, tri, x, y)
        packed = output.quantize_color(rgba).view(np.uint32)[:, 0]
        if self.pixel is not None:
            px, py = self.pixel
            for i in np.flatnonzero((x == px) & (y == py)):
                t = int(tri[i])
                w1 = window[t:t + 1].copy()
                z = interpolate(w1, w1[:, :, 2:3], np.zeros(1, np.intp), x[i:i + 1], y[i:i + 1],
                                perspective=False)[:, 0]
                self.found.append(_Fragment(self.draw_index, self, w1, values[t:t + 1].copy(),
                                            front[t:t + 1].copy(), int(x[i]), int(y[i]), bool(killed[i]),
                                            int(packed[i]), int(depth.quantize(z)[0]), rgba[i].copy()))
        if self.variable is not None:
            self.variable.collect(self, outs, window, values, front, tri, x, y, killed, packed)
        return rgba, killed

    def fragments(self, draw, prep, outs, slots, batches):
        """``ProgramModel.fragments``: each batch through ``fragment`` (its fragments recorded)."""
        parts = [self.fragment(draw, prep, outs, slots, *batch) for batch in batches]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _debug_stage(model):
    return Stage(model.sources[1], "fragment", optimise=False)


def _run_debug(rec, stage, outs, window, values, front, tri, x, y, only=None):
    """The unoptimised fragment shader on fragments (tri, x, y) (on their whole 2x2 quads when it
    takes derivatives, as the render does) -> (trace, inputs, outputs, pick: each fragment's lane)."""
    from glpipe.reference.texture import needs_quads
    quads = stage.derivatives or (stage.samples_levels and needs_quads(rec.slots))     # mipmaps: as the render
    if quads:
        tri, x, y, pick = quad_lanes(tri, x, y)
    else:
        pick = np.arange(len(tri))
    inputs = rec.model.fragment_inputs(outs, window, values, front, tri, x, y, stage=stage)
    uvals = uniform_values(rec.prep, rec.draw, rec.slots)
    trace = Trace(stage.module, stage.lines, only, lane=int(pick[0]))
    machine = Machine(stage.module, stage.lines, str(stage.file), calls=True, trace=trace)
    res = machine.run(inputs, stage.uniforms(uvals), stage.samplers(uvals, rec.slots, len(tri) if quads else None),
                      len(tri))
    return trace, inputs, res, pick


def _render(scene, width, height, shaders, pixel, variable=None):
    """The reference render with recorders as programmable stages -> (prep, fb, recorders)."""
    prep = prepare(scene, width, height, False)
    fb = FrameBuffer(prep)
    recorders = []
    order_base = 0
    for i, draw in enumerate(prep.draws):
        if not draw.obj.mesh.n_faces:
            recorders.append(None)
            continue
        rec = _Recorder(program_model(draw, prep, texture_slots(draw.obj), shaders), i, pixel, variable)
        recorders.append(rec)
        order_base += draw_object(fb, draw, prep, order_base, {}, program=rec)
    return prep, fb, recorders


def _winner(fragments, fb, p, func_of):
    """The fragment the frame buffer kept at flat pixel ``p``: not discarded, with the depth
    and colour the buffer holds (of equal ones, the first for ``less``, else the last)."""
    kept = [f for f in fragments if not f.killed and f.zq == int(fb.zbuf[p]) and f.packed == int(fb.rgba[p])]
    if not kept:
        return None
    return kept[0] if func_of(kept[0]) == "less" else kept[-1]


@dataclass
class Corner:
    """The vertex shader's outputs at one corner of the set-up triangle."""

    vertex: int | None          # the draw's vertex index (None: a corner made by clipping)
    pos_clip: np.ndarray | None
    outputs: dict               # varying name -> value
    xy_window: np.ndarray       # window position (row 0 = bottom), depth


@dataclass
class ProbeResult:
    """What ``probe`` found: ``rows`` (inputs, then locals and intermediates in execution
    order), the output colour, the three corners; ``value(name)``: a row's value by name."""

    x: int
    y: int                      # row 0 = top
    object_index: int
    face: int | None
    front_facing: bool
    depth: float
    color: np.ndarray           # the fragment shader's output, float32 RGBA
    shader: str
    rows: list = field(default_factory=list)
    corners: list = field(default_factory=list)
    model_color: np.ndarray | None = None   # the render's (optimised) model's colour: equals ``color``

    def values(self, name: str) -> list:
        """Every recorded value of ``name`` (an input, a variable, or an intermediate's
        expression as listed), in execution order."""
        return [r.value for r in self.rows if r.name == name]

    def value(self, name: str):
        """The last recorded value of ``name``."""
        hits = self.values(name)
        if not hits:
            raise KeyError(f"{name!r} was not recorded at pixel ({self.x}, {self.y}); "
                           f"recorded: {', '.join(sorted({r.name for r in self.rows})[:40])}")
        return hits[-1]

    def format(self) -> str:
        out = [f"pixel ({self.x}, {self.y}) (row 0 = top): object {self.object_index}, "
               + (f"face {self.face}" if self.face is not None else "a triangle made by clipping")
               + f", {'front' if self.front_facing else 'back'}-facing, window depth {self.depth:.9g}",
               f"fragment shader {self.shader} (the reference's CPU model)", "inputs:"]
        w = max([len(r.name) for r in self.rows] + [8])
        w = min(w, _EXPR_MAX)
        for r in self.rows:
            if r.kind == "input":
                out.append(f"  {r.name:<{w}}  {r.type:<6} {format_value(r.value)}")
        out.append("locals (=) and intermediates, in execution order:")
        for r in self.rows:
            if r.kind != "input":
                mark = "=" if r.kind == "local" else " "
                out.append(f"  {r.where:<20} {mark} {r.name:<{w}}  {r.type:<6} {format_value(r.value)}")
        out.append(f"output colour (RGBA): {format_value(self.color)}")
        out.append("vertex shader outputs at the triangle's corners:")
        for k, c in enumerate(self.corners):
            head = f"vertex {c.vertex}" if c.vertex is not None else "made by clipping"
            out.append(f"  corner {k} ({head}), window {format_value(c.xy_window)}")
            if c.pos_clip is not None:
                out.append(f"    gl_Position  {format_value(c.pos_clip)}")
            for name, v in c.outputs.items():
                out.append(f"    {name:<12} {format_value(v)}")
        return "\n".join(out)


def _check_pixel(x, y, width, height):
    if not (0 <= x < width and 0 <= y < height):
        raise UsageError(f"--pixel {x},{y} is outside the {width}x{height} image; x is 0..{width - 1}, "
                         f"y is 0..{height - 1} (row 0 = top)")


def probe(scene, x: int, y: int, width: int | None = None, height: int | None = None,
          shaders=None) -> ProbeResult:
    """The fragment that won the depth test at pixel (x, y) (row 0 = top) of the reference's
    render of ``scene`` with the CPU model of the shaders in use (``shaders``: a directory;
    None: $GLPIPE_SHADERS, else the shipped ones): its inputs, every store to a named local and
    every intermediate with its source line, its colour, and the vertex shader's outputs at its
    triangle's corners. Raises SceneError when no object covers the pixel."""
    prep0 = prepare(scene, width, height, True)
    W, H = prep0.width, prep0.height
    _check_pixel(x, y, W, H)
    yb = H - 1 - y
    prep, fb, recs = _render(scene, width, height, shaders, (x, yb))
    p = yb * W + x
    found = [f for r in recs if r is not None for f in r.found]
    win = _winner(found, fb, p, lambda f: prep.draws[f.draw_index].obj.depth_func)
    if win is None:
        # a blended pixel holds no one fragment's colour (nor, where blended objects write no
        # depth, its depth): it was reported as the background, with itself as the nearest
        # drawn pixel
        covering = sorted({f.draw_index for f in found if not f.killed})
        blended = [i for i in covering if prep.draws[i].obj.blended]
        if blended:
            modes = ", ".join(sorted({prep.draws[i].obj.blend for i in blended}))
            raise SceneError(f"{scene.name or 'scene'}: pixel ({x}, {y}) (row 0 = top) is a blend of the "
                             f"fragments of objects {covering} (objects {blended} have blend = {modes}), "
                             "so its colour is no one fragment's output and probe has none to trace; probe "
                             "a pixel no blended object covers, or give those objects blend = \"opaque\"")
        raise SceneError(f"{scene.name or 'scene'}: nothing is drawn at pixel ({x}, {y}) (row 0 = top): "
                         f"it shows the background{_nearest(fb, W, H, x, yb)}")
    rec = win.recorder
    stage = _debug_stage(rec.model)
    one = np.zeros(1, np.intp)
    trace, inputs, res, pick = _run_debug(rec, stage, rec.outs, win.window, win.values, win.front, one,
                                          np.array([win.x]), np.array([win.y]))
    lane = int(pick[0])
    m = stage.module
    rows = []
    for vid, value in inputs.items():
        name = m.builtin(vid)
        name = f"gl_{name}" if name else m.name(vid)
        rows.append(Row("input", name, type_name(m, m.pointee(m.variables[vid][0])), _lane(value, lane)))
    rows += trace.rows
    frag_out = stage.vars.get(("Output", rec.model.fs.module.name(rec.model.frag_out)))
    color = np.asarray(_lane(res[frag_out], lane), F32) if frag_out is not None else np.zeros(4, F32)
    return ProbeResult(x, y, win.draw_index, _face(rec, win), bool(win.front[0]),
                       float(depth.to_window_depth(np.array([win.zq]))[0]), color, str(stage.file), rows,
                       _corners(rec, win), win.rgba)


def _nearest(fb, W, H, x, yb) -> str:
    drawn = np.flatnonzero((fb.rgba.view(np.uint8).reshape(-1, 4)[:, 3]) != 0)
    if not len(drawn):
        return "; no object is drawn anywhere in the image"
    dx, dy = drawn % W - x, drawn // W - yb
    k = drawn[np.argmin(dx.astype(np.int64) ** 2 + dy.astype(np.int64) ** 2)]
    return f"; the nearest drawn pixel is --pixel {k % W},{H - 1 - k // W}"


def _vertex_of(rec, corner_values):
    """The draw's vertex whose outputs are these corner values bit for bit (None: clipping
    made the corner)."""
    u = rec.outs.unique
    same = (u.view(np.uint32) == corner_values.astype(F32).view(np.uint32)).all(axis=1)
    hits = np.flatnonzero(same)
    return int(hits[0]) if len(hits) else None


def _corners(rec, win):
    out = []
    for k in range(3):
        vals = win.values[0, k]
        v = _vertex_of(rec, vals)
        outputs = {name: (vals[sl] if sl.stop - sl.start > 1 else vals[sl][0])
                   for name, sl in rec.outs.columns.items()}
        out.append(Corner(v, None if v is None else rec.pos_clip[v].copy(), outputs, win.window[0, k].copy()))
    return out


def _face(rec, win):
    vs = [_vertex_of(rec, win.values[0, k]) for k in range(3)]
    if any(v is None for v in vs):
        return None
    cv = np.sort(rec.outs.corner_vertex.reshape(-1, 3), axis=1)
    hits = np.flatnonzero((cv == np.sort(vs)).all(axis=1))
    return int(hits[0]) if len(hits) else None


# ---------------------------------------------------------------------- one variable, every pixel
def input_variable(stage, name: str):
    """The variable id of the fragment shader's input ``name``: a declared ``in``, or a built-in
    by its GLSL name (gl_FrontFacing, gl_FragCoord), as the --pixel listing names them; the
    stage keys built-ins by SPIR-V's name, without gl_."""
    vid = stage.vars.get(("Input", name))
    if vid is None and name.startswith("gl_"):
        vid = stage.vars.get(("Input", name[3:]))
        if vid is not None and not stage.module.builtin(vid):
            vid = None              # a declared input named FrontFacing is not gl_FrontFacing
    return vid


class _Variable:
    def __init__(self, name, width):
        self.name, self.width = name, width
        self.parts = []             # (pixel, zq, killed, packed, value (C, n), assigned, order)
        self.stages = {}
        self.found_name = False

    def collect(self, rec, outs, window, values, front, tri, x, y, killed, packed):
        stage = self.stages.get(id(rec.model))
        if stage is None:
            stage = self.stages[id(rec.model)] = _debug_stage(rec.model)
        trace, inputs, _, pick = _run_debug(rec, stage, outs, window, values, front, tri, x, y, only=self.name)
        n = len(tri)
        val, assigned = trace.final, trace.assigned
        if val is None:
            vid = input_variable(stage, self.name)
            if vid is not None:
                lanes = int(pick[-1]) + 1 if n else 0
                val = np.broadcast_to(inputs[vid], np.shape(inputs[vid])[:-1] + (max(lanes, 1),))
                assigned = np.ones(val.shape[-1], bool)
        if val is None:
            return
        val, assigned = np.asarray(val)[..., pick], assigned[pick]
        self.found_name = True
        val = np.asarray(val)
        val = val.reshape(-1, n).astype(F32)
        z = interpolate(window, window[:, :, 2:3], tri, x, y, perspective=False)[:, 0]
        self.parts.append((y * self.width + x, depth.quantize(z), killed, packed, val, assigned,
                           rec.prep.draws[rec.draw_index].obj.depth_func))


def probe_variable(scene, name: str, width: int | None = None, height: int | None = None,
                   shaders=None) -> np.ndarray:
    """The last value stored to the fragment shader's variable ``name`` (or the input of that
    name) in the fragment that won each pixel: (H, W) or (H, W, C) float32, row 0 = top, NaN
    where no fragment was drawn, the variable was not assigned, or the pixel is a blend of
    several fragments (a blended object covers it: no one fragment won it). A SceneError where
    the variable is assigned only in such pixels, rather than an image of NaN alone."""
    prep0 = prepare(scene, width, height, True)
    W, H = prep0.width, prep0.height
    var = _Variable(name, W)
    prep, fb, _ = _render(scene, width, height, shaders, None, var)
    if not var.found_name:
        raise UsageError(f"--var {name}: no fragment shader variable or input of that name was assigned in "
                         "any drawn fragment; `glpipe probe SCENE --pixel X,Y` lists the names")
    comps = max(v.shape[0] for _, _, _, _, v, _, _ in var.parts)
    img = np.full((W * H, comps), np.nan, F32)
    for pixel, zq, killed, packed, val, assigned, func in var.parts:
        keep = ~killed & assigned & (zq == fb.zbuf[pixel]) & (packed == fb.rgba[pixel])
        sel = np.flatnonzero(keep)
        if func == "less":
            # of equal fragments the first drawn won: write this part only where none is yet
            sel = sel[np.isnan(img[pixel[sel], 0])]
        img[pixel[sel], :val.shape[0]] = val[:, sel].T
    if np.isnan(img[:, 0]).all():
        blended = sorted({i for i, d in enumerate(prep.draws) if d.obj.blended})
        if blended:
            raise SceneError(f"--var {name}: assigned only in fragments that are blended (objects "
                             f"{blended} have a blend other than \"opaque\"), whose pixels hold no one "
                             "fragment's values; probe a variable of the opaque objects, or give those "
                             "objects blend = \"opaque\"")
    img = img.reshape(H, W, comps)[::-1]
    return np.ascontiguousarray(img[..., 0] if comps == 1 else img)


def false_colour(values: np.ndarray, name: str) -> np.ndarray:
    """A scalar variable as a blue-to-yellow ramp, a vector's first three components as RGB,
    each over the range of its drawn values, with a legend strip below saying the range."""
    from PIL import Image, ImageDraw
    v = values if values.ndim == 3 else values[..., None]
    drawn = np.isfinite(v).all(axis=2)
    lo = float(np.nanmin(v)) if drawn.any() else 0.0
    hi = float(np.nanmax(v)) if drawn.any() else 1.0
    span = hi - lo if hi > lo else 1.0
    t = np.clip((np.nan_to_num(v, nan=lo) - lo) / span, 0, 1)
    H, W = v.shape[:2]
    if v.shape[2] == 1:
        ramp = _ramp(t[..., 0])
    else:
        ramp = np.zeros((H, W, 3))
        ramp[..., :min(3, v.shape[2])] = t[..., :3]
    img = (ramp * 255 + 0.5).astype(np.uint8)
    img[~drawn] = (40, 40, 40)
    legend_h = 28
    canvas = Image.new("RGB", (max(W, 160), H + legend_h), (0, 0, 0))
    canvas.paste(Image.fromarray(img), (0, 0))
    bar_w = canvas.width - 8
    bar = np.linspace(0, 1, bar_w)[None].repeat(8, 0)
    bar_rgb = _ramp(bar) if v.shape[2] == 1 else np.repeat(bar[..., None], 3, axis=2)
    canvas.paste(Image.fromarray((bar_rgb * 255 + 0.5).astype(np.uint8)), (4, H + 2))
    d = ImageDraw.Draw(canvas)
    d.text((4, H + 12), f"{lo:.4g}", fill=(255, 255, 255))
    label = f"{name}" + (f" (rgb = components)" if v.shape[2] > 1 else "")
    d.text((canvas.width // 2 - 3 * len(label), H + 12), label, fill=(255, 255, 255))
    d.text((canvas.width - 6 * len(f"{hi:.4g}") - 4, H + 12), f"{hi:.4g}", fill=(255, 255, 255))
    return np.asarray(canvas)


def _ramp(t):
    """Dark blue (low) through teal to yellow (high): readable and monotone in brightness."""
    stops = np.array([[0.15, 0.0, 0.35], [0.1, 0.45, 0.55], [0.3, 0.75, 0.4], [1.0, 0.9, 0.1]])
    pos = t * (len(stops) - 1)
    i = np.minimum(pos.astype(int), len(stops) - 2)
    f = (pos - i)[..., None]
    return stops[i] * (1 - f) + stops[i + 1] * f


# ---------------------------------------------------------------------- command line
def parse_pixel(text: str) -> tuple[int, int]:
    import argparse
    parts = text.split(",")
    if len(parts) != 2 or not all(p.strip().isdigit() and len(p.strip()) <= 6 for p in parts):
        raise argparse.ArgumentTypeError(f"--pixel must look like 120,80 (x, y with row 0 = top), got {text[:40]!r}")
    return int(parts[0]), int(parts[1])


def add_parser(sub, size_type, parents, output_file):
    p = sub.add_parser("probe", parents=parents,
                       help="print what the shaders computed for one pixel (the reference's CPU model)",
                       description="Print, for the fragment that won the depth test at a pixel, the fragment "
                                   "shader's inputs, every named local and intermediate with its source line, "
                                   "and the vertex shader's outputs at the triangle's corners; or, with --var, "
                                   "write one variable over the whole image.")
    p.add_argument("scene", help="a scene file (.toml), or a mesh file on its own (.obj, .ply, .stl, .off, "
                                 ".glb, .gltf), framed as glpipe render frames it")
    p.add_argument("--pixel", type=parse_pixel, metavar="X,Y",
                   help="the pixel to probe: x from the left, y from the top (row 0 = top)")
    p.add_argument("--var", metavar="NAME",
                   help="write the fragment shader variable (or input) NAME over the whole image instead: "
                        "its last value in the fragment that won each pixel")
    p.add_argument("-o", "--output", type=output_file, metavar="FILE",
                   help="with --var: the image to write (false colour with a legend), or the .npy of raw "
                        "float32 values with --npy")
    p.add_argument("--npy", action="store_true",
                   help="with --var: write the raw float32 values (H x W or H x W x C, row 0 = top, NaN where "
                        "nothing was drawn) as .npy instead of an image")
    p.add_argument("--size", type=size_type, metavar="WxH", help="render at this size (default: the scene's)")
    p.add_argument("--shaders", metavar="DIR",
                   help="probe the CPU model of the GLSL files in DIR (default: $GLPIPE_SHADERS or the "
                        "shipped ones)")
    from glpipe.tools import camera_options
    camera_options.add_options(p)
    p.set_defaults(func=cmd_probe)
    return p


def cmd_probe(args) -> int:
    import glpipe
    from glpipe.formats.files import check_output, encode_array, save_image, write_bytes
    if args.var is None and args.pixel is None:
        raise UsageError("probe: give --pixel X,Y (what one pixel computed) or --var NAME -o FILE "
                         "(one variable over the image)")
    if args.var is not None and args.output is None:
        raise UsageError("probe --var NAME: give -o FILE (an image, or .npy with --npy)")
    if args.var is None and (args.output is not None or args.npy):
        raise UsageError("probe: -o and --npy go with --var NAME")
    if args.npy and Path(args.output).suffix.lower() != ".npy":
        raise UsageError(f"probe --npy writes NumPy's .npy format: name the output {Path(args.output).stem}.npy "
                         f"(got {args.output}), or drop --npy for an image")
    from glpipe.formats.scenefile import load_scene_or_mesh
    # a mesh file on its own, framed as `glpipe render` frames it
    from glpipe.tools import camera_options
    scene = camera_options.with_camera(args, load_scene_or_mesh(args.scene, args.size))
    w, h = args.size or (None, None)
    if args.var is None:
        print(probe(scene, *args.pixel, w, h, args.shaders).format())
        return 0
    out = check_output(args.output)
    values = probe_variable(scene, args.var, w, h, args.shaders)
    if args.npy:
        write_bytes(out, encode_array(values))
    else:
        save_image(out, false_colour(values, args.var))
    drawn = np.isfinite(values if values.ndim == 2 else values[..., 0])
    rng = (f"{np.nanmin(values):.6g} .. {np.nanmax(values):.6g}" if drawn.any() else "nothing drawn")
    print(f"{out}: {args.var} over {values.shape[1]}x{values.shape[0]}, {int(drawn.sum())} pixels drawn, "
          f"values {rng}")
    return 0
