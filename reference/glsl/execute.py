"""Run a SPIR-V entry point over many invocations at once in NumPy.

Every invocation is a lane. A value is an array whose LAST axis is the lane axis, of length
N (varying) or 1 (uniform: constants, uniforms and what is computed from them only), so
NumPy's broadcasting mixes the two: float/int/bool scalars (L,), vectors (n, L), matrices
(columns, rows, L); arrays and structs are Python lists of their elements.

Control flow is masks over the structured CFG spirv-opt leaves (OpSelectionMerge,
OpLoopMerge): both sides of a selection run under their lanes' masks, a loop repeats while
any lane is in it, and each lane leaves by its own break, continue, return or discard.
OpPhi picks, per lane, the value of the edge that lane came in by. Instructions compute
all lanes; inside a loop a result keeps its previous value on lanes not running this
iteration (so a value read after the loop is the one of the iteration its lane left in).

Arithmetic is float32 throughout, in the operations and order the SPIR-V says, subnormal
results flushed to zero as llvmpipe's DAZ/FTZ does; +, -, *, /, sqrt, floor, min, max and
comparisons are the driver's to the bit. The built-ins are computed as Mesa 22.3 lowers them
for llvmpipe and gallivm approximates them (``builtins``: dot summed from the last component
down, normalize = v * (1 / sqrt(dot)), fma() unfused, gallivm's exp2/log2/pow/sin/cos
polynomials, ...), measured bit for bit against the driver by benchmarks/builtins_sweep.py;
the hand-written reference (reference/lighting.py, texture.py) takes the same functions, so
the CPU model of the stock shaders equals it bit for bit.
"""
from __future__ import annotations

import re

import numpy as np

from glpipe.errors import ShaderError
from glpipe.scene.procedural import flush_subnormals, has_subnormal

from . import algebraic
from . import builtins as _bi
from .optable import GLSL_STD_450

F32 = np.float32

# llvmpipe runs shaders, vertex shaders included, with the x86 DAZ and FTZ flags set
# (util_fpstate_set_denorms_to_zero: Mesa's draw_pt.c draw_vbo() and lp_rast.c), so a subnormal
# operand reads as 0 and a subnormal result is 0; the CPU model does the same. The hand-written
# lighting (reference/lighting.py, reference/transform.py) does not, so where a value is
# subnormal (pow(phong, 128) < 1.2e-38) it differs from the driver in the last bits of a colour
# far below 1/255; tests/test_glsl_model.py compares the two with this off.
FLUSH_SUBNORMALS = True


def ftz(x):
    """Subnormal float32 values flushed to (signed) zero, as the driver's DAZ/FTZ."""
    return flush_subnormals(x) if FLUSH_SUBNORMALS else x


def _lanes(*vals):
    return max(v.shape[-1] for v in vals)


def _daz(v):
    """A loaded input or uniform as the driver's DAZ reads it: subnormal floats as zero."""
    if isinstance(v, list):
        return [_daz(x) for x in v]
    if isinstance(v, np.ndarray) and v.dtype == np.float32:
        return ftz(v)
    return v


# Machine attributes of one machine or one run, never taken from another machine of the module
_PER_MACHINE = frozenset({"m", "trace", "_ret", "lines", "file", "vals", "mem"})


def _copy_value(v):
    """A value (an array, or the lists of an array or struct) as a copy: a constant shared by
    the runs of a module must not be changed through one run's outputs."""
    if isinstance(v, list):
        return [_copy_value(x) for x in v]
    return v.copy() if isinstance(v, np.ndarray) else v


def _has_subnormal(v) -> bool:
    if isinstance(v, list):
        return any(_has_subnormal(x) for x in v)
    if isinstance(v, np.ndarray) and v.dtype == np.float32 and v.size:
        return has_subnormal(v.reshape(-1))
    return False


def _where(mask, new, old):
    """new on ``mask`` lanes, old elsewhere, through lists (arrays, structs). A mask with a
    ``where`` of its own (the interval model's may/must lanes, ``intervals.Lanes``) decides."""
    own = getattr(mask, "where", None)
    if own is not None:
        return own(new, old)
    if isinstance(new, list):
        return [_where(mask, a, b) for a, b in zip(new, old)]
    return np.where(mask, new, old)


def zero(m, type_id, n):
    """The zero value of a SPIR-V type with ``n`` lanes."""
    t = m.types[type_id]
    if t.kind == "float":
        return np.zeros(n, F32)
    if t.kind == "int":
        return np.zeros(n, np.int32 if t.signed else np.uint32)
    if t.kind == "bool":
        return np.zeros(n, bool)
    if t.kind == "vector":
        return np.stack([zero(m, t.of[0], n)] * t.n)
    if t.kind == "matrix":
        return np.stack([zero(m, t.of[0], n)] * t.n)
    if t.kind == "array":
        return [zero(m, t.of[0], n) for _ in range(t.n)]
    if t.kind == "struct":
        return [zero(m, k, n) for k in t.of]
    return None


MAX_LOOP_TRIPS = 1 << 16     # a loop no lane leaves would hang the model (and the GPU)


_RECIPROCAL = re.compile(r"(?<![\w.])1(?:\.0*)?(?:[eE][+-]?0*)?[fF]?\s*/(?![/*=])")


_DIVISOR = re.compile(r"/\s*\(?\s*((?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)[fF]?(?![\w.])")


def _divisor(c, row: str):
    """The literal d of a ``/ d`` on the source line whose float32 reciprocal is the constant
    c (glslang's folded 1 / d), as a float32 array, or None."""
    if not (isinstance(c, np.ndarray) and c.dtype == F32 and c.shape == (1,)) or c[0] == 0:
        return None
    with np.errstate(all="ignore"):
        for m in _DIVISOR.finditer(row):
            d = F32(float(m.group(1)))
            if d != 0 and F32(1) / d == c[0]:
                return np.array([d], F32)
    return None


# "/ 0.0", "/ 0.", "/ (0.0)", "/ 0e0": a literal zero divisor on a source line
_ZERO_DIVISOR = re.compile(r"/\s*\(?\s*(?:0+\.?0*|\.0+)(?:[eE][+-]?\d+)?[fF]?(?![\w.])")


# ---------------------------------------------------------------------- a constant channel
# llvmpipe builds each channel of a vector operation on its own (SoA: a vec4 is four LLVM
# values), and gallivm's lp_build_add / lp_build_sub / lp_build_mul / lp_build_div
# (src/gallium/auxiliary/gallivm/lp_bld_arit.c, Mesa 22.3) return an operand itself where the
# other is the constant 0.0 or 1.0 (``a == bld->zero`` ... ``return b``), LLVM folds the exact
# x * -1.0 (fneg), x + -0.0 and x / 1.0, and NIR's exact fmul a -1.0 -> fneg a does the same.
# Measured per channel through transform feedback, for x in +-0, +-1e-40, +-inf, NaN, 1.5,
# with constants mixing 0.0, -0.0, 1.0, -1.0 and others, `precise` or not: a channel whose
# constant is +-0.0 gives x (add, x - k) or -x (k - x) with every bit kept (no addps: a
# subnormal and -0.0 survive DAZ), and +0.0 for a product (NaN and inf x too); a channel whose
# constant is 1.0 (product, quotient) gives x, -1.0 (product) -x. The other channels compute.
_KEEP, _NEG, _ZERO = 1, 2, 3


def constant_channels(module, consts) -> dict:
    """result id -> (the other operand, (k,) int8 codes per channel: 0 computed, _KEEP,
    _NEG, _ZERO) for the float adds, subtractions, products and quotients with one constant
    operand that has such a channel."""
    out = {}
    for f in module.functions.values():
        for blk in f.blocks.values():
            for ins in blk.body:
                op = ins.op
                if op not in ("FAdd", "FSub", "FMul", "VectorTimesScalar", "MatrixTimesScalar", "FDiv") \
                        or len(ins.operands) != 2:
                    continue
                p, q = ins.operands
                cp, cq = consts.get(p), consts.get(q)
                if (cp is None) == (cq is None):
                    continue
                k_left = cp is not None
                k, x = (cp, q) if k_left else (cq, p)
                if not (isinstance(k, np.ndarray) and k.dtype == F32 and k.size):
                    continue
                if op == "MatrixTimesScalar" and k.size != 1:
                    continue
                kc = k.reshape(-1)
                codes = np.zeros(kc.shape, np.int8)
                if op == "FAdd" or op == "FSub" and not k_left:
                    codes[kc == 0] = _KEEP
                elif op == "FSub":
                    codes[kc == 0] = _NEG
                elif op == "FDiv":
                    if k_left:
                        continue        # 0.0 / x and 1.0 / x: zero_over and over
                    codes[kc == 1] = _KEEP
                else:
                    codes[kc == 0] = _ZERO
                    codes[kc == 1] = _KEEP
                    codes[kc == -1] = _NEG
                if codes.any():
                    out[ins.result] = (x, codes)
    return out


def _channels(r, x, codes):
    """r with each channel of ``codes`` replaced by x's (raw), -x's or +0.0."""
    # one code for a scalar constant (a scalar, or every channel of VectorTimesScalar and
    # MatrixTimesScalar), else one per vector channel (k, 1) against (k, lanes)
    c = codes[0] if codes.size == 1 else codes.reshape(-1, 1)
    out = np.where(c == _KEEP, x, r)
    out = np.where(c == _NEG, np.negative(x), out)
    return np.where(c == _ZERO, F32(0), out).astype(F32)


def _zero_components(r, zero):
    """r with the components ``zero`` ((k,) bool; a scalar's k is 1) set to +0.0."""
    if r.ndim == 1:
        return np.where(zero[0], F32(0), r).astype(F32)
    return np.where(zero.reshape(-1, 1), F32(0), r).astype(F32)


def _is_one(c) -> bool:
    return isinstance(c, np.ndarray) and c.dtype == F32 and c.shape == (1,) and c[0] == 1


# SPIR-V instruction or GLSL.std.450 name -> the GLSL built-in glslang made it from
GLSL_FUNCTIONS = {
    "BitCount": "bitCount()", "BitReverse": "bitfieldReverse()", "BitFieldInsert": "bitfieldInsert()",
    "BitFieldSExtract": "bitfieldExtract()", "BitFieldUExtract": "bitfieldExtract()",
    "IAddCarry": "uaddCarry()", "ISubBorrow": "usubBorrow()", "UMulExtended": "umulExtended()",
    "SMulExtended": "imulExtended()", "ImageGather": "textureGather()", "ImageDrefGather": "textureGather()",
    "FindILsb": "findLSB()", "FindSMsb": "findMSB()", "FindUMsb": "findMSB()",
    "PackSnorm4x8": "packSnorm4x8()", "PackUnorm4x8": "packUnorm4x8()", "UnpackSnorm4x8": "unpackSnorm4x8()",
    "UnpackUnorm4x8": "unpackUnorm4x8()", "InterpolateAtCentroid": "interpolateAtCentroid()",
    "InterpolateAtSample": "interpolateAtSample()", "InterpolateAtOffset": "interpolateAtOffset()",
}


class Unsupported(Exception):
    pass


class Machine:
    """One entry point of a module, run by ``run(inputs, uniforms, samplers, n)``.

    inputs: id of an Input variable -> value; uniforms: id -> value; samplers: id -> callable
    (coords (2, L) float32 -> (4, L) float32, with .size (w, h)). After ``run``: ``outputs``
    (Output variable id -> value), ``killed`` ((N,) bool, lanes that executed discard).
    """

    def __init__(self, module, lines, stage_file: str, calls: bool = False, trace=None):
        """calls: run OpFunctionCall (the probe's unoptimised module, whose functions keep their
        locals' OpNames); trace: a ``Trace`` recording named stores and intermediate results."""
        self.m = module
        self.trace = trace
        self._ret = None
        self.lines = lines
        self.file = stage_file
        # Everything below depends on the module alone once it is folded (the first machine of
        # a module folds and rewrites it): later machines, one per run, copy it from the
        # module (1.7 ms a run, of a 5 ms fragment run's fixed cost, for the stock Phong
        # shader). The module-level analyses below are in the key, so one a test replaces
        # (monkeypatch) is run again: _last_additions, the algebraic.is_product it asks, and
        # constant_channels; an analysis added below that a test replaces belongs here too.
        key = (type(self), calls, _last_additions, algebraic.is_product, constant_channels)
        static = module.machine_static.get(key) if module.folded is not None else None
        if static is not None:
            self.__dict__.update(static)
            self.consts = {cid: _copy_value(v) for cid, v in static["consts"].items()}
            return
        was_folded = module.folded is not None
        # the compiler folds on the application's thread, without the rasterizer's DAZ (run()
        # sets it for the shader's own arithmetic)
        self.daz_args = False
        self.zero_over, self.undefined_division = {}, set()     # filled after the folding, below
        # a spec constant's operation runs through the ops below: their state exists first
        self.over, self.over_const = {}, {}
        self.last_add = _last_additions(module)
        self.identities, self._in_identity = {}, False
        self.consts: dict = {}
        for cid in module.constants:
            self.consts[cid] = self._constant(cid)
        fn = module.functions.get(module.entry)
        if fn is None:
            raise ShaderError(f"{stage_file}: no entry point in the compiled shader")
        for f in module.functions.values():
            for b in f.blocks.values():
                for ins in b.body:
                    if ins.op == "FunctionCall" and not calls and ins.operands[0] not in module.no_body:
                        self._fail(ins, "a function call the optimiser could not inline (recursion?)")
        self.fn = fn
        # glslang writes m / s as OpMatrixTimesScalar(m, OpFDiv(1.0, s)); Mesa divides each
        # component, so such a product is run as the division (reference/glsl/builtins.py).
        # The SPIR-V of a written m * (1.0 / s) is the same; its source line shows the literal
        # reciprocal, and that product stays a product, as on the driver.
        rows = getattr(lines, "rows", None) or []
        for f in module.functions.values():
            for blk in f.blocks.values():
                for ins in blk.body:
                    row = rows[ins.line - 1] if ins.line and 0 < ins.line <= len(rows) else ""
                    if ins.op == "FDiv" and _is_one(self.consts.get(ins.operands[0])):
                        if not _RECIPROCAL.search(row):
                            self.over[ins.result] = ins.operands[1]
                    elif ins.op == "MatrixTimesScalar" and ins.operands[1] in self.consts:
                        # m / 3.0: glslang folds 1 / 3.0 into the constant; the line says 3.0
                        d = _divisor(self.consts[ins.operands[1]], row)
                        if d is not None:
                            self.over_const[ins.result] = d
        # values that may be subnormal without an input saying so: a float constant or a bitcast
        self.subnormal_sources = any(_has_subnormal(c) for c in self.consts.values()) or any(
            ins.op == "Bitcast" for f in module.functions.values() for b in f.blocks.values()
            for ins in b.body)
        self.discards = any(b.terminator is not None and b.terminator.op in ("Kill", "TerminateInvocation")
                            for b in fn.blocks.values())
        # what Mesa folds at compile time, computed once as it folds (``fold``), then constants
        if module.folded is None and type(self) is not Machine:
            Machine(module, lines, stage_file, calls)      # folds and rewrites the module, once
        if module.folded is None:
            module.folded = fold(self)
            # GLSL IR's rebalancing of add / mul trees (do_rebalance_tree) and the identities of its
            # opt_algebraic that runs next (x + 0.0, x * 0.0), then NIR's reassociations of
            # constants in add / mul chains (algebraic), once per module
            values = {**self.consts, **module.folded}
            algebraic.rebalance_trees(module, set(values))
            module.folded.update(algebraic.identities(module, values))
            module.folded.update(algebraic.reassociate_constants(module, values))
            module.pow_forms = algebraic.pow_forms(module, values)
        for rid, v in module.folded.items():
            self.consts[rid] = self._folded(v)
        # the sums as the rewrites above left them (the first machine of a module read them before)
        self.last_add = _last_additions(module)
        self.identities = constant_channels(module, self.consts)
        self._in_identity = False
        # after the folding: a literal 0.0 is a folded specialization constant (constfold), and
        # glslang's splat of it into a vector, or its 1 / 0.0 for a matrix, folded values
        self.zero_over = {}     # FDiv result -> (k,) bool: components whose dividend is the constant +0.0
        self.undefined_division = set()     # results with a constant +0.0 divisor, refused when run
        for f in module.functions.values():
            for blk in f.blocks.values():
                for ins in blk.body:
                    self._literal_zero_division(ins, rows)
        if was_folded:
            # every attribute made above (whatever a later analysis adds), less one run's state
            static = {k: v for k, v in self.__dict__.items() if k not in _PER_MACHINE}
            static["consts"] = {cid: _copy_value(v) for cid, v in self.consts.items()}
            module.machine_static[key] = static

    def _folded(self, v):
        """A value ``fold`` computed, as this machine holds values (the interval model: a point)."""
        return v

    def _literal_zero_division(self, ins, rows):
        """Division with a constant +0.0 operand, as llvmpipe compiles it. gallivm's
        ``lp_build_div`` (src/gallium/auxiliary/gallivm/lp_bld_arit.c, Mesa 22.3) tests each
        channel's operands for the LLVM constant null (+0.0; -0.0 is another constant) before it
        divides: ``a == bld->zero`` returns +0.0 and ``b == bld->zero`` returns LLVM ``undef``.
        Mesa's GLSL front end folds ``0.0 / x`` to +0.0 before that (opt_algebraic.cpp), the same
        value. So ``0.0 / x`` is +0.0 for every x (0, NaN and inf included: IEEE says NaN or
        -0.0), and ``x / 0.0`` has no value at all: LLVM fills an undef with whatever a register
        holds, so the same shader gave 0.0 on one build and NaN or inf on another (measured
        through transform feedback and a float framebuffer), as GLSL allows (3.30 section 4.1.4:
        division by zero results in an unspecified value). Nothing can reproduce that, so the
        model refuses it when a lane runs it (conformance mode's intervals, which allow what
        GLSL allows, are not refused); a zero from a uniform is an ordinary IEEE division on
        both. glslang
        keeps such a division as an OpFDiv with the constant operand, except ``m / 0.0`` on a
        matrix, which it writes as m * (1 / 0.0) with the reciprocal folded to +inf."""
        if ins.op == "MatrixTimesScalar" and ins.operands[1] in self.consts:
            c = self.consts[ins.operands[1]]
            row = rows[ins.line - 1] if ins.line and 0 < ins.line <= len(rows) else ""
            if (isinstance(c, np.ndarray) and c.dtype == F32 and np.isposinf(c).all()
                    and _ZERO_DIVISOR.search(row)):
                self.undefined_division.add(ins.result)
            return
        if ins.op != "FDiv":
            return
        a, b = (self.consts.get(i) for i in ins.operands)
        if a is not None and b is not None:
            return              # constant / constant: folded by both front ends alike
        if isinstance(b, np.ndarray) and b.dtype == F32 and (b.view(np.uint32) == 0).any():
            self.undefined_division.add(ins.result)
        if isinstance(a, np.ndarray) and a.dtype == F32 and (a.view(np.uint32) == 0).any():
            self.zero_over[ins.result] = (a.view(np.uint32) == 0).reshape(-1)

    def _undefined_division(self, ins):
        raise ShaderError(f"{self.lines.where(ins.line)}: a division by the constant 0.0 has no defined value on "
                          "the GL driver (llvmpipe compiles it to LLVM's undef: 0.0, NaN or inf depending on the "
                          "code around it; GLSL leaves it unspecified), so the reference's CPU model of the shaders "
                          f"({self.file}) cannot reproduce it; divide by a uniform, or write the value you mean "
                          "(e.g. 1.0 / 0.0 for +inf, folded to a constant by both compilers)")

    # ------------------------------------------------------------------ errors
    def _construct(self, ins) -> str:
        """The GLSL built-in an instruction is, where SPIR-V names it otherwise (GLSL 4.00 and
        GL_ARB_gpu_shader5's functions), else the instruction."""
        name = ins.op
        if ins.op == "ExtInst" and len(ins.operands) > 1 and ins.operands[0] == self.m.ext_glsl:
            name = GLSL_STD_450.get(ins.operands[1], "")
        glsl = GLSL_FUNCTIONS.get(name)
        return f"the built-in {glsl} (SPIR-V {name})" if glsl else f"Op{ins.op}"

    def _fail(self, ins, what: str):
        line = ins.line if ins is not None else None
        raise ShaderError(f"{self.lines.where(line)}: {what} is not supported by the reference's CPU "
                          f"model of the shaders ({self.file}); rewrite it with the constructs docs/explanation/cpu-model.md "
                          "lists, or render with --backend gl")

    # ------------------------------------------------------------------ constants
    def _constant(self, cid):
        type_id, raw = self.m.constants[cid]
        return self._const_value(type_id, raw)

    def _const_value(self, type_id, raw):
        t = self.m.types[type_id]
        if raw is None:
            return self.zero(type_id, 1)
        if isinstance(raw, bool):
            return np.array([raw])
        if raw and raw[0] == "op":
            # OpSpecConstantOp: a structural operation (CompositeExtract, VectorShuffle, ...) on
            # constants, run once as the instruction it names
            ins = raw[1]
            for c in value_ids(ins):
                if c not in self.consts:
                    self.consts[c] = self._constant(c)
            saved, self.vals = getattr(self, "vals", None), self.consts
            try:
                return Machine._exec(self, ins, None)
            except (Unsupported, KeyError, IndexError) as e:
                raise ShaderError(f"{self.lines.where(ins.line)}: OpSpecConstantOp {ins.op} is not supported "
                                  f"by the reference's CPU model ({self.file}): {e}") from None
            finally:
                self.vals = saved
        if raw and raw[0] == "composite":
            parts = [self.consts[c] if c in self.consts else self._constant(c) for c in raw[1:]]
            if t.kind in ("vector", "matrix"):
                return np.stack(parts)
            return parts
        if t.kind == "float":
            return np.array([raw[0]], np.uint32).view(F32)
        if t.kind == "int":
            return np.array([raw[0]], np.uint32).view(np.int32 if t.signed else np.uint32)
        if t.kind == "bool":
            return np.array([bool(raw[0])])
        raise ShaderError(f"{self.file}: a constant of type {t.kind} is not supported by the CPU model")

    def zero(self, type_id, n):
        return zero(self.m, type_id, n)

    # ------------------------------------------------------------------ run
    # llvmpipe runs shaders with MXCSR's DAZ and FTZ set (util_fpstate_set_denorms_to_zero:
    # lp_rast.c's rasterizer threads, draw_pt.c's draw_vbo for the vertex stage). DAZ is an
    # arithmetic instruction's rule: addps, mulps, cmpps, minps, cvttps2dq... read a subnormal
    # operand as 0, while bitwise ones and moves keep its bits: abs (andps), negation (xorps),
    # a select (blendvps: mix(bvec), ?:, faceforward's choice of N or -N), transpose and every
    # copy. So a subnormal input reaches an output unchanged through those and as 0 through
    # arithmetic. The model loads inputs as they are and flushes the operands of each
    # arithmetic operation (``_args``); where nothing can be subnormal it skips that pass.
    DAZ_PER_OPERATION = True

    def _args(self, ids):
        V = self.vals
        if self.daz_args:
            return [_daz(V[i]) for i in ids]
        return [V[i] for i in ids]

    def run(self, inputs: dict, uniforms: dict, samplers: dict, n: int, unread_outputs=frozenset()):
        """unread_outputs: Output variable ids the caller does not read (a vertex shader's
        varyings the fragment shader does not declare): the instructions that compute only
        them are not run (``unread_instructions``), as Mesa's linker removes such varyings
        (nir_remove_unused_varyings); those outputs are then left at zero."""
        self.n = n
        self.skip = unread_instructions(self.m, unread_outputs) if unread_outputs else frozenset()
        per_op = self.DAZ_PER_OPERATION and FLUSH_SUBNORMALS
        load = (lambda v: v) if per_op else _daz
        self.daz_args = per_op and (self.subnormal_sources or any(
            _has_subnormal(v) for v in list(inputs.values()) + list(uniforms.values())))
        self.vals = dict(self.consts)
        self.mem: dict = {}          # variable id -> value (every storage class)
        for vid, (ptype, storage) in self.m.variables.items():
            tid = self.m.pointee(ptype)
            if storage == "Input":
                if vid not in inputs:
                    raise ShaderError(f"{self.file}: input {self.m.name(vid)} has no value")
                self.mem[vid] = load(inputs[vid])
            elif storage == "UniformConstant" and self.m.types[tid].kind in ("sampled_image", "image"):
                self.mem[vid] = samplers.get(vid)
            elif storage in ("UniformConstant", "Uniform"):
                # a uniform the program does not set keeps its initializer (`uniform int u = 1;`,
                # GLSL 1.20 4.3.5: the value at link time), else 0, as in GL
                if vid in uniforms:
                    self.mem[vid] = load(uniforms[vid])
                elif vid in self.m.initializers:
                    self.mem[vid] = self.consts[self.m.initializers[vid]]
                else:
                    self.mem[vid] = self.zero(tid, 1)
            elif vid in self.m.initializers:
                self.mem[vid] = self.consts[self.m.initializers[vid]]
            else:
                self.mem[vid] = self.zero(tid, 1)
        self.edges: dict = {}        # block -> [(from block, mask)]
        self.killed = self._no_lanes()
        self.loops: list = []        # (merge, continue) of the enclosing loops
        self.depth = 0
        with np.errstate(all="ignore"):
            start = self.fn.entry
            self.edges[start] = [(None, self._all_lanes(n))]
            self._walk(start, None)
        self.outputs = {vid: self.mem[vid] for vid, (_, s) in self.m.variables.items() if s == "Output"}
        return self.outputs

    # lane sets: bool arrays here; the interval model (``intervals``) overrides these three
    def _all_lanes(self, n):
        return np.ones(n, bool)

    def _no_lanes(self):
        return np.zeros(self.n, bool)

    def _split(self, mask, c):
        """The lanes of ``mask`` a conditional branch on ``c`` sends to its true and false targets."""
        return mask & c, mask & ~c

    def _arrival(self, b):
        got = self.edges.pop(b, [])
        mask = self._no_lanes()
        for _, m in got:
            mask = mask | m
        return mask, got

    def _exits(self, b, stop):
        if b == stop:
            return True
        return any(b == merge or b == cont for merge, cont in self.loops)

    def _edge(self, frm, to, mask):
        self.edges.setdefault(to, []).append((frm, mask))

    def _walk(self, b, stop):
        """Run from block ``b`` (its arrivals recorded) until lanes reach ``stop`` or leave by an
        enclosing loop's merge/continue, a return or a discard."""
        while b is not None and not self._exits(b, stop):
            block = self.fn.blocks[b]
            if block.merge is not None and block.merge[0] == "loop":
                b = self._loop(block)
                continue
            mask, got = self._arrival(b)
            if not mask.any():
                b = self._skip(block, stop)
                continue
            self._block(block, mask, got)
            b = self._terminate(block, mask, stop)

    def _skip(self, block, stop):
        """No lane reaches this block: go on where its construct rejoins (nothing to run)."""
        if block.merge is not None:
            return block.merge[1]
        t = block.terminator
        if t.op == "Branch":
            return t.operands[0]
        return None

    def _loop(self, header):
        merge, cont = header.merge[1], header.merge[2]
        self.loops.append((merge, cont))
        self.depth += 1
        trips = 0
        while True:
            mask, got = self._arrival(header.label)
            if not mask.any():
                break
            trips += 1
            if trips > MAX_LOOP_TRIPS:
                where = self.lines.where(header.terminator.line if header.terminator else None)
                raise ShaderError(f"{where}: a loop ran {MAX_LOOP_TRIPS} times for some invocation "
                                  f"({self.file}); the CPU model stops there rather than hang: bound the loop")
            self._block(header, mask, got)
            nxt = self._terminate(header, mask, cont, in_header=True)
            if nxt is not None:
                self._walk(nxt, cont)
            if cont != header.label and cont in self.edges:
                self.loops[-1] = (merge, None)     # the continue construct runs until the back edge
                self._walk(cont, header.label)
                self.loops[-1] = (merge, cont)
        self.depth -= 1
        self.loops.pop()
        return merge

    def _terminate(self, block, mask, stop, in_header=False):
        t = block.terminator
        op = t.op
        if op == "Branch":
            self._edge(block.label, t.operands[0], mask)
            return t.operands[0]
        if op == "BranchConditional":
            c = self.vals[t.operands[0]]
            yes, no = self._split(mask, c)
            a, b = t.operands[1], t.operands[2]
            self._edge(block.label, a, yes)
            self._edge(block.label, b, no)
            merge = block.merge[1] if block.merge is not None and block.merge[0] == "selection" else None
            if merge is None:
                # a conditional branch without a selection: a loop's header or a break/continue
                # test; at most one target stays inside
                inner = [x for x in (a, b) if not self._exits(x, stop)]
                if len(inner) > 1:
                    self._fail(t, "unstructured control flow")
                return inner[0] if inner else None
            for target, m in ((a, yes), (b, no)):
                if m.any() and target in self.edges:
                    self._walk(target, merge)
                elif target in self.edges and target != merge:
                    self.edges.pop(target, None)
            return merge
        if op == "Switch":
            sel = self.vals[t.operands[0]]
            default = t.operands[1]
            pairs = list(zip(t.operands[2::2], t.operands[3::2]))
            rest = mask.copy()
            targets = []
            for lit, target in pairs:
                m = mask & (sel == np.array(lit, np.uint32).astype(sel.dtype))
                rest &= ~m
                self._edge(block.label, target, m)
                targets.append(target)
            self._edge(block.label, default, rest)
            targets.append(default)
            merge = block.merge[1] if block.merge is not None else stop
            for target in dict.fromkeys(targets):
                if target in self.edges and not self._exits(target, merge):
                    self._walk(target, merge)
            return merge
        if op in ("Return", "ReturnValue"):
            if op == "ReturnValue" and self._ret is not None:
                self._ret[0] = _where(mask, self.vals[t.operands[0]], self._ret[0])
            return None
        if op in ("Kill", "TerminateInvocation"):
            self.killed = self.killed | mask
            return None
        if op == "Unreachable":
            return None
        self._fail(t, f"the instruction Op{op}")

    def _block(self, block, mask, got):
        full = bool(mask.all())
        merge_old = self.depth > 0 and not full
        vals = self.vals
        folded = self.m.folded
        skip = getattr(self, "skip", ())
        for ins in block.body:
            if skip and id(ins) in skip:
                continue
            if ins.result in folded:
                if self.trace is not None:
                    self.trace.value(self, ins, vals[ins.result], mask)
                continue
            try:
                if ins.op == "Phi":
                    v = self._phi(ins, got)
                elif ins.op == "Store":
                    self._store(ins.operands[0], vals[ins.operands[1]], None if full else mask)
                    if self.trace is not None:
                        self.trace.store(self, ins, mask)
                    continue
                elif ins.op == "FunctionCall":
                    v = self._call(ins, mask)
                else:
                    v = self._exec(ins, mask)
            except IndexError:
                self._fail(ins, f"Op{ins.op} with a constant index outside its array, vector or matrix (GLSL "
                                "leaves the value undefined; the driver's is its own)")
            except (Unsupported, KeyError) as e:
                what = self._construct(ins)
                detail = str(e) if isinstance(e, Unsupported) else ""
                if detail and not (what.startswith("the built-in") and detail.startswith("the built-in")):
                    what += f" ({detail})"
                self._fail(ins, what)
            if ins.result is None:
                continue
            if merge_old and ins.result in vals and not isinstance(v, tuple) and v is not None:
                v = _where(mask, v, vals[ins.result])
            vals[ins.result] = v
            if self.trace is not None:
                self.trace.value(self, ins, v, mask)

    def _call(self, ins, mask):
        """OpFunctionCall on ``mask`` lanes: the callee's CFG walked like the entry point's, its
        parameters bound to the arguments (glslang passes every parameter as a pointer to a
        Function variable, so out/inout write through), ReturnValue gathered per lane."""
        name = self.m.no_body.get(ins.operands[0])
        if name is not None:
            # glslang_fixups.stub_bodies: Mesa links a declared, never defined function only
            # where its optimiser removed every call; this one is reached
            raise ShaderError(f"{self.lines.where(ins.line)}: the function {name} is declared but never "
                              f"defined, and this call to it is not dead code the compiler removes "
                              f"({self.file}); the driver refuses to link it: define {name}")
        fn = self.m.functions[ins.operands[0]]
        for param, arg in zip(fn.params, ins.operands[1:]):
            # a global variable passed as it is (glslang passes a sampler, an opaque type, by its
            # UniformConstant variable, not a copy): a pointer to it
            self.vals[param] = self.vals[arg] if arg in self.vals else self._pointer(arg)
        saved = (self.fn, self.loops, self._ret)
        t = self.m.types[ins.type_id]
        self._ret = None if t.kind == "void" else [self.zero(ins.type_id, 1)]
        self.fn, self.loops = fn, []
        self.edges[fn.entry] = [(None, mask)]
        self._walk(fn.entry, None)
        for label in fn.blocks:
            self.edges.pop(label, None)
        ret = self._ret
        self.fn, self.loops, self._ret = saved
        return None if ret is None else ret[0]

    def _phi(self, ins, got):
        pairs = dict(zip(ins.operands[1::2], ins.operands[0::2]))     # parent -> value id
        out = None
        for parent, m in got:
            if parent not in pairs or not m.any():
                continue
            v = self.vals.get(pairs[parent])
            if v is None:
                continue
            out = v if out is None else _where(m, v, out)
        if out is None:
            out = self.zero(ins.type_id, 1)
        return out

    # ------------------------------------------------------------------ memory
    def _pointer(self, pid):
        v = self.vals.get(pid)
        if isinstance(v, tuple):
            return v
        if pid in self.mem:
            return (pid, ())
        raise Unsupported(f"pointer %{pid}")

    def _load(self, pid):
        root, path = self._pointer(pid)
        return _get(self.mem[root], path)

    def load(self, pid):
        """The value a pointer (a variable, a parameter, an access chain) points at, now."""
        return self._load(pid)

    def _store(self, pid, value, mask):
        root, path = self._pointer(pid)
        self.mem[root] = _set(self.mem[root], path, value, mask)

    # ------------------------------------------------------------------ instructions
    def _exec(self, ins, mask):
        op = ins.op
        o = ins.operands
        V = self.vals
        if ins.result in self.undefined_division:
            self._undefined_division(ins)
        if ins.result in self.identities and not self._in_identity:
            x_id, codes = self.identities[ins.result]
            self._in_identity = True
            try:
                r = self._exec(ins, mask)
            finally:
                self._in_identity = False
            return _channels(r, V[x_id], codes)
        if op == "MatrixTimesScalar":
            if o[1] in self.over:
                return _bi.matrix_over_scalar(*self._args((o[0], self.over[o[1]])))
            if ins.result in self.over_const:
                return _bi.matrix_over_scalar(self._args(o[:1])[0], self.over_const[ins.result])
        if ins.result in self.last_add:
            r = self._last_addition(ins)
            if r is not None:
                return r
        f = _OPS.get(op)
        if f is not None:
            r = f(*[V[i] for i in o]) if op in _KEEPS_BITS else f(*self._args(o))
            if op == "FDiv" and ins.result in self.zero_over:
                r = _zero_components(r, self.zero_over[ins.result])
            return r
        if op == "Load":
            return self._load(o[0])
        if op in ("AccessChain", "InBoundsAccessChain"):
            root, path = self._pointer(o[0])
            idx = []
            for i in o[1:]:
                v = V[i]
                idx.append(int(v[0]) if v.shape[-1] == 1 else v)
            return (root, path + tuple(idx))
        if op == "Variable":
            tid = self.m.pointee(ins.type_id)
            init = V[o[1]] if len(o) > 1 else self.zero(tid, 1)
            self.mem[ins.result] = init
            return (ins.result, ())
        if op == "CompositeExtract":
            return _get(V[o[0]], tuple(o[1:]))
        if op == "CompositeInsert":
            return _set(V[o[1]], tuple(o[2:]), V[o[0]], None)
        if op == "CompositeConstruct":
            t = self.m.types[ins.type_id]
            parts = [V[i] for i in o]
            if t.kind == "vector":
                comps = []
                for p in parts:
                    comps.extend([p] if p.ndim == 1 else list(p))
                return np.stack(np.broadcast_arrays(*comps))
            if t.kind == "matrix":
                return np.stack(np.broadcast_arrays(*parts))
            return parts
        if op == "VectorShuffle":
            a, b = V[o[0]], V[o[1]]
            sel = [k if k != 0xFFFFFFFF else 0 for k in o[2:]]
            if max(sel) < len(a) or min(sel) >= len(a):
                # components of one operand (v.xyz, v.yx): taken from it alone, a run of them
                # as a view (values are never written in place), not from a copy of both
                src, sel = (a, sel) if max(sel) < len(a) else (b, [k - len(a) for k in sel])
                if sel == list(range(sel[0], sel[0] + len(sel))):
                    return src[sel[0]:sel[0] + len(sel)]
                return src[sel]
            both = np.concatenate(np.broadcast_arrays(a, b) if a.shape[-1] != b.shape[-1] else (a, b))
            return both[sel]
        if op == "VectorExtractDynamic":
            v, i = V[o[0]], V[o[1]]
            return _get(v, (int(i[0]) if i.shape[-1] == 1 else i,))
        if op == "VectorInsertDynamic":
            v, x, i = V[o[0]], V[o[1]], V[o[2]]
            return _set(v, (int(i[0]) if i.shape[-1] == 1 else i,), x, None)
        if op == "CopyObject":
            return V[o[0]]
        if op == "Select":
            return _select(V[o[0]], V[o[1]], V[o[2]])
        if op == "ExtInst":
            if o[0] != self.m.ext_glsl:
                raise Unsupported(f"extended instruction set {self.m.ext_sets.get(o[0])}")
            name = GLSL_STD_450.get(o[1], str(o[1]))
            if name in ("Modf", "Frexp"):
                # modf(x, out i) / frexp(x, out e): the second result through its pointer
                a, b = (_modf if name == "Modf" else _frexp)(V[o[2]])
                self._store(o[3], b, None if bool(np.all(mask)) else mask)
                return a
            if name in ("ModfStruct", "FrexpStruct"):
                return list((_modf if name == "ModfStruct" else _frexp)(V[o[2]]))
            form = self.m.pow_forms.get(ins.result) if name == "Pow" else None
            if form is not None:
                # NIR's rewrite of pow by a constant (algebraic.pow_forms)
                x, y = V[o[2]], V[o[3]]
                if form == "exp2":
                    return _bi.exp2(y)
                if form == "one":
                    return x
                sq = _fmul(x, x)
                return sq if form == "square" else _fmul(sq, sq)
            g = _EXT.get(name)
            if g is None:
                raise Unsupported(f"the built-in {name}")
            if name == "FAbs":
                return g(V[o[2]])                       # andps: the bits kept
            if self.daz_args and name in _MIN_MAX_BITS:
                return _MIN_MAX_BITS[name](*[V[i] for i in o[2:]])
            if name == "FaceForward":
                # dot(Nref, I) < 0 ? N : -N: the dot reads through DAZ, N is selected as it is
                return g(V[o[2]], *self._args(o[3:]))
            if name in ON_ACTIVE_LANES and type(mask) is np.ndarray:
                return on_lanes(g, self._args(o[2:]), mask)
            return g(*self._args(o[2:]))
        if op in ("ConvertFToS", "ConvertFToU", "ConvertSToF", "ConvertUToF", "Bitcast", "SConvert",
                  "UConvert", "FConvert"):
            return self._convert(op, ins.type_id, V[o[0]])
        if op in ("SampledImage",):
            return V[o[0]]
        if op == "Image":
            return V[o[0]]
        if op in ("ImageSampleImplicitLod", "ImageSampleExplicitLod"):
            sampler = V[o[0]]
            coords = V[o[1]]
            mask = o[2] if len(o) > 2 else 0
            lod_sampler = getattr(sampler, "lod", False)
            if mask & ~0x3 and not (mask == 0x4 and lod_sampler):
                raise Unsupported("texture() with offsets or gradients (gradients: on mipmapped textures only)")
            if mask and lod_sampler:
                # Bias 0x1, Lod 0x2, Grad 0x4 (then two operands): the level of detail as given
                extra = {0x1: "bias", 0x2: "lod"}.get(mask)
                if extra is not None:
                    return sampler.explicit(coords, **{extra: V[o[3]]})
                return sampler.explicit(coords, grad=(V[o[3]], V[o[4]]))
            # Bias and Lod have no effect on a texture without a level of detail (one level, one filter)
            return _sample(sampler, coords)
        if op in ("ImageSampleDrefImplicitLod", "ImageSampleDrefExplicitLod", "ImageSampleProjDrefImplicitLod",
                  "ImageSampleProjDrefExplicitLod"):
            # a shadow lookup: the texel's depth compared with the reference (clamped to [0, 1],
            # the texture's unorm range), 1.0 or 0.0; nearest filtering only
            sampler, coords, dref = V[o[0]], V[o[1]], V[o[2]]
            if len(o) > 3 and o[3] & ~0x3:
                raise Unsupported("a shadow lookup with offsets or gradients")
            func = getattr(sampler, "compare", None)
            if sampler is None or func is None:
                raise Unsupported("a shadow sampler without a depth texture that compares")
            if "Proj" in op:
                rq = _fdiv(F32(1), coords[-1])
                coords = np.stack([_fmul(coords[0], rq), _fmul(coords[1], rq)])
                dref = _fmul(dref, rq)
            depth = sampler(coords[:2])[0]
            r = np.clip(dref, F32(0), F32(1))
            hit = {"greater": r > depth, "gequal": r >= depth, "less": r < depth, "lequal": r <= depth,
                   "equal": r == depth, "notequal": r != depth, "never": np.zeros_like(r, bool),
                   "always": np.ones_like(r, bool)}[func]
            return np.where(hit, F32(1), F32(0))
        if op in ("ImageSampleProjImplicitLod", "ImageSampleProjExplicitLod"):
            # textureProj: Mesa's nir_lower_tex (lower_txp) multiplies the coordinates by rcp(q),
            # the last component; llvmpipe's rcp is a division
            sampler, coords = V[o[0]], V[o[1]]
            if len(o) > 2 and o[2] & ~0x3:
                raise Unsupported("textureProj() with offsets or gradients")
            if len(o) > 2 and o[2] & 0x3 and getattr(sampler, "lod", False):
                raise Unsupported("textureProjLod() or a bias on a texture with mipmaps (not modelled yet)")
            rq = _fdiv(F32(1), coords[-1])
            return _sample(sampler, np.stack([_fmul(coords[0], rq), _fmul(coords[1], rq)]))
        if op == "ImageFetch":
            # texelFetch(unit, ivec2, lod): texel (x, y), row 0 = t 0, no filtering or wrapping
            if len(o) > 2 and o[2] & ~0x2:
                raise Unsupported("texelFetch with offsets")
            sampler, coords = V[o[0]], V[o[1]]
            if sampler is None:
                return _sample(None, coords)
            return sampler.fetch(coords, V[o[3]] if len(o) > 3 and o[2] & 0x2 else None)
        if op in ("ImageQuerySizeLod", "ImageQuerySize"):
            sampler = V[o[0]]
            w, h = (1, 1) if sampler is None else sampler.size
            return np.array([[w], [h]], np.int32)
        if op == "Undef":
            return self.zero(ins.type_id, 1)
        if op in _DERIVATIVES:
            if self.n % 4:
                raise Unsupported("derivatives (dFdx, dFdy, fwidth) outside a fragment shader's 2x2 quads")
            return _DERIVATIVES[op](*self._args(o[:1]))
        raise Unsupported("")

    def _last_addition(self, ins):
        """``x + g`` (or ``x - g``) where x is a two-term sum a + b of a built-in product (see
        ``_last_additions``), as Mesa's late NIR reassociates it: outer + (inner + g)."""
        x_id, g_id, negate, prod = self.last_add[ins.result]
        V = self.vals
        if self.daz_args:
            V = {i: _daz(V[i]) for i in (g_id, *prod[1])}
        g = V[g_id]
        if negate:
            g = np.negative(g)
        terms = _two_terms(prod, V)
        if terms is None:
            return None
        outer, inner = terms
        r = _fadd(outer, _fadd(inner, g))
        return _bi.length(r) if ins.op == "ExtInst" else r

    def _convert(self, op, type_id, x):
        t = self.m.types[type_id]
        elem = self.m.types[t.of[0]] if t.kind == "vector" else t
        if op == "Bitcast":
            dt = F32 if elem.kind == "float" else (np.int32 if elem.signed else np.uint32)
            return np.ascontiguousarray(x).view(dt)
        if elem.kind == "float":
            return x.astype(F32)
        dt = np.int32 if elem.signed else np.uint32
        if x.dtype == F32:
            # cvttps2dq: truncation, NaN and out-of-range values become 0x80000000
            t_ = np.trunc(x)
            bad = ~np.isfinite(t_) | (t_ >= 2.0 ** 31) | (t_ < -(2.0 ** 31))
            if elem.signed:
                if not bad.any():
                    return t_.astype(np.int32)
                return np.where(bad, np.int32(-2 ** 31), np.where(bad, 0, t_).astype(np.int32))
            # LLVM's fptoui on x86 (gallivm emits LLVMBuildFPToUI for f2u32): below 2^31 the signed
            # cvttps2dq (a negative value keeps its two's-complement bits, uint(-1.0) == 0xFFFFFFFF),
            # from 2^31 cvttps2dq(x - 2^31) with the top bit flipped, so 4278190080.0 converts
            # exactly; NaN and values out of both ranges give 0x80000000 (^ 2^31 above: 0)
            hi = t_ >= 2.0 ** 31
            t2 = np.where(hi, t_ - 2.0 ** 31, t_)
            bad2 = ~np.isfinite(t2) | (t2 >= 2.0 ** 31) | (t2 < -(2.0 ** 31))
            lo = np.where(bad2, np.int64(-2 ** 31), np.where(bad2, 0, t2).astype(np.int64))
            bits = lo.astype(np.int64) & 0xFFFFFFFF
            return np.where(hi, bits ^ 0x80000000, bits).astype(np.uint32)
        return x.astype(dt)


# ---------------------------------------------------------------------- Mesa's constant folding
# SPIR-V operations that compute a value from their operands alone: with constant operands,
# Mesa folds them at compile time (ir_constant_expression.cpp, nir_opt_constant_folding)
_PURE = {
    "CompositeExtract", "CompositeInsert", "CompositeConstruct", "VectorShuffle", "VectorExtractDynamic",
    "VectorInsertDynamic", "CopyObject", "Select", "ExtInst", "ConvertFToS", "ConvertFToU", "ConvertSToF",
    "ConvertUToF", "Bitcast", "SConvert", "UConvert", "FConvert"}
_LITERAL_TAIL = {"CompositeExtract": 1, "CompositeInsert": 2, "VectorShuffle": 2}


def value_ids(ins):
    """The operands of ``ins`` that are ids of values (not literals, not the ExtInst set)."""
    o = ins.operands
    if ins.op == "ExtInst":
        return o[2:]
    k = _LITERAL_TAIL.get(ins.op)
    return o if k is None else o[:k]


def fold(machine) -> dict:
    """id -> value of every instruction whose operands are all constants (the module's, glslang's
    specialization constants for the float literals (constfold), and results of such
    instructions), computed as Mesa folds it: float32 per operation, the built-ins of
    ``constfold.FOLDS`` with glibc's float functions and the IR's own expansions, the rest with
    the run-time arithmetic, which Mesa's fold equals there. A value Mesa folds only after
    propagating it through a variable, a phi or an unrolled loop is computed at run time (as
    gallivm would: the model's known difference)."""
    from . import constfold
    m = machine.m
    known = set(machine.consts)
    machine.vals = vals = dict(machine.consts)
    machine.mem = {}
    out = {}
    body = [ins for f in m.functions.values() for b in f.blocks.values() for ins in b.body]
    with np.errstate(all="ignore"):
        for ins in body:
            if ins.result is None or (ins.op not in _PURE and ins.op not in _OPS):
                continue
            ids = value_ids(ins)
            if not all(i in known for i in ids):
                continue
            args = [vals[i] for i in ids]
            try:
                g = constfold.OP_FOLDS.get(ins.op)
                if ins.op == "ExtInst":
                    name = GLSL_STD_450.get(ins.operands[1], "")
                    if ins.operands[0] != m.ext_glsl or name in ("Modf", "Frexp"):
                        continue
                    g = constfold.FOLDS.get(name)
                v = g(*args) if g is not None else machine._exec(ins, None)
            except (Unsupported, KeyError, IndexError, TypeError, ValueError):
                continue        # left to run time, which says what it does not support
            if v is None or isinstance(v, tuple):
                continue
            vals[ins.result] = out[ins.result] = v
            known.add(ins.result)
    return out


# Instructions that only compute a value (no store, no call, no discard): ``unread_instructions``
# may leave them out. Any other instruction is kept with everything it reads.
_VALUE_ONLY = frozenset({"Load", "AccessChain", "InBoundsAccessChain", "Phi", "Variable", "Undef", "Image",
                         "SampledImage", "ImageSampleImplicitLod", "ImageSampleExplicitLod",
                         "ImageSampleProjImplicitLod", "ImageSampleProjExplicitLod", "ImageFetch",
                         "ImageQuerySize", "ImageQuerySizeLod"})


def unread_instructions(module, unread_outputs) -> frozenset:
    """The ``id()`` of each instruction of ``module`` that only computes what is stored to the
    Output variables ``unread_outputs`` (set of ids): their stores, and the values nothing else
    reads. An output the shader loads back (``v *= w`` on an output) is kept. Computed once
    per module and set of outputs."""
    key = ("unread", frozenset(unread_outputs))
    hit = module.machine_static.get(key)
    if hit is not None:
        return hit
    defs, body, terms = {}, [], []
    for f in module.functions.values():
        for blk in f.blocks.values():
            body.extend(blk.body)
            if blk.terminator is not None:
                terms.append(blk.terminator)
    for ins in body:
        if ins.result is not None:
            defs[ins.result] = ins

    def root(pid):
        while pid in defs and defs[pid].op in ("AccessChain", "InBoundsAccessChain"):
            pid = defs[pid].operands[0]
        return pid

    def reads(ins):
        return value_ids(ins) if ins.op in _LITERAL_TAIL or ins.op == "ExtInst" else ins.operands

    unread = set(unread_outputs)
    while True:
        needed, work = set(), []

        def need(ins):
            for i in reads(ins):
                if isinstance(i, int) and i not in needed:
                    needed.add(i)
                    work.append(i)
        skip = set()
        for ins in body:
            if ins.op == "Store" and root(ins.operands[0]) in unread:
                skip.add(id(ins))
            elif ins.op == "Store" or not (ins.op in _VALUE_ONLY or ins.op in _OPS or ins.op in _PURE
                                           or ins.op in _DERIVATIVES) or (
                    ins.op == "ExtInst" and GLSL_STD_450.get(ins.operands[1]) in ("Modf", "Frexp")):
                need(ins)
                if ins.result is not None:
                    needed.add(ins.result)
        for t in terms:
            need(t)
        while work:
            d = defs.get(work.pop())
            if d is not None:
                need(d)
        loaded_back = {root(ins.operands[0]) for ins in body if ins.op == "Load" and ins.result in needed} & unread
        if not loaded_back:
            break
        unread -= loaded_back
    skip |= {id(ins) for ins in body if ins.result is not None and ins.result not in needed}
    module.machine_static[key] = out = frozenset(skip)
    return out


# ---------------------------------------------------------------------- values by path
def _get(v, path):
    for k in path:
        if isinstance(k, np.ndarray):          # an index that differs per lane
            if isinstance(v, list):
                out = v[0]
                for j in range(1, len(v)):
                    out = _where(k == j, v[j], out)
                v = out
            else:
                kk = np.clip(k, 0, v.shape[0] - 1)
                b = np.broadcast_to(v, v.shape[:-1] + (max(v.shape[-1], kk.shape[-1]),))
                v = np.take_along_axis(b, kk.reshape((1,) + (1,) * (b.ndim - 2) + (-1,)).astype(np.intp), 0)[0]
        elif k >= len(v) or k < 0:
            # a constant index outside the array, vector or matrix: undefined in GLSL (4.60
            # section 5.11); Mesa reads such an I/O element as zero (nir_lower_io: "known out of
            # bounds") and makes it undef for locals and vector components (nir_vector_extract),
            # which llvmpipe's LLVM takes as any value: zero here
            v = _zero_like(v[0])
        else:
            v = v[k]
    return v


def _zero_like(v):
    return [_zero_like(x) for x in v] if isinstance(v, list) else np.zeros_like(v)


def _set(v, path, value, mask):
    """A copy of ``v`` with ``value`` at ``path`` (on ``mask`` lanes only, None: all)."""
    if not path:
        return value if mask is None else _where(mask, value, v)
    k, rest = path[0], path[1:]
    if not isinstance(k, np.ndarray) and (k >= len(v) or k < 0):
        return v        # a store outside the array is dropped (Mesa removes it, nir_lower_io)
    if isinstance(k, np.ndarray):
        out = v
        for j in range(len(v)):
            sel = k == j
            m = sel if mask is None else (sel & mask)
            if m.any():
                out = _set(out, (j,) + rest, value, m)
        return out
    if isinstance(v, list):
        out = list(v)
        out[k] = _set(v[k], rest, value, mask)
        return out
    sub = _set(v[k], rest, value, mask)
    lanes = max(v.shape[-1], np.shape(sub)[-1])
    out = np.array(np.broadcast_to(v, v.shape[:-1] + (lanes,)))
    out[k] = sub
    return out


def _select(c, a, b):
    if isinstance(a, list):
        return [_select(c, x, y) for x, y in zip(a, b)]
    return np.where(c, a, b)


def _sample(sampler, coords):
    if sampler is None:
        # an unbound unit samples as GL's incomplete texture: (0, 0, 0, 1)
        n = coords.shape[-1]
        return np.stack([np.zeros(n, F32)] * 3 + [np.ones(n, F32)])
    return sampler(coords)


# ---------------------------------------------------------------------- arithmetic
def _driver_min(a, b):
    """GLSL min as llvmpipe computes it: x86 ``minps(a, b)`` (``a < b ? a : b``, so the second
    operand of two equal zeros, -0.0 and +0.0, and of a NaN a) and then ``isnan(b) ? a : that``
    (gallivm lp_build_min_ext, GALLIVM_NAN_RETURN_OTHER); the same on the SSE, AVX2 and AVX-512
    paths (measured with GALLIUM_OVERRIDE_CPU_CAPS). Not np.fmin: which zero it returns depends
    on NumPy's SIMD kernel, so on the CPU and on where in the array the value lies (the
    vectorised body and the scalar tail of one call disagree)."""
    if _few_lanes_not_nan(b):
        return np.where(a < b, a, b)        # max(x, 0.0), clamp's bounds: no NaN b to select for
    return np.where(b != b, a, np.where(a < b, a, b))


def _driver_max(a, b):
    """GLSL max as llvmpipe computes it: ``maxps(a, b)`` then ``isnan(b) ? a : that``; see
    ``_driver_min``."""
    if _few_lanes_not_nan(b):
        return np.where(a > b, a, b)
    return np.where(b != b, a, np.where(a > b, a, b))


def _few_lanes_not_nan(b) -> bool:
    """b is a uniform value (one lane: a constant, a uniform) without a NaN: then min and max
    need no NaN select, a pass over all lanes saved (checking more lanes would cost one)."""
    return isinstance(b, np.ndarray) and b.shape[-1:] == (1,) and b.size <= 16 and not np.isnan(b).any()


def _fadd(a, b):
    return ftz(a + b)


def _fsub(a, b):
    return ftz(a - b)


def _fmul(a, b):
    return ftz(a * b)


def _fdiv(a, b):
    return ftz(a / b)


# ---------------------------------------------------------------------- the last addition
# A built-in sum of two products (dot(vec2) lowered by lower_fdot to fadd(a.y*b.y, a.x*b.x),
# a matrix product of inner size 2), used once by an addition ``x + g``, meets
# nir_opt_algebraic's "Reassociate add chains for more MAD/FMA-friendly code",
# ``('~fadd', ('fadd(is_used_once)', 'a(is_fmul)', 'b(is_fmul)'), 'c(is_not_fmul)') ->
# ('fadd', ('fadd', a, c), b)``, as the user's own ``a*b + c*d + g`` does
# (algebraic.products_outermost): a*b + (e*f + g). Measured on llvmpipe (Mesa 22.3.6) by
# transform feedback: which product stays outside is the first of a dot and the second (the
# last column's) of a matrix times a vector; ``g - x`` is left alone (the fneg between them
# stops the match), three- and four-term sums are left alone (the inner sum's first operand
# is a sum), and so is a sum used twice and ``x + a*b`` (c a product: dot(u, v) + a*b is the
# plain sum). tests/test_glsl_builtins.py: test_last_addition_reassociated_as_the_driver_does.
_TWO_TERM_OPS = ("Dot", "VectorTimesMatrix", "MatrixTimesVector", "MatrixTimesMatrix")


def _last_additions(module) -> dict:
    """FAdd/FSub result id -> (sum id, other operand id, negate it, (op, operand ids, column))
    for each addition whose operand is a used-once built-in two-term sum."""
    uses: dict = {}
    prods: dict = {}
    extracts: dict = {}
    adds = []
    for f in module.functions.values():
        for blk in f.blocks.values():
            for ins in blk.body + ([blk.terminator] if blk.terminator is not None else []):
                ids = ins.operands
                if ins.op == "ExtInst":
                    ids = ids[2:]                     # the set and the instruction number
                elif ins.op in ("CompositeExtract", "VectorShuffle"):
                    ids = ids[:1 if ins.op == "CompositeExtract" else 2]     # then literal indices
                for i in ids:
                    if isinstance(i, int):
                        uses[i] = uses.get(i, 0) + 1
                if ins.op in _TWO_TERM_OPS:
                    prods[ins.result] = (ins.op, ins.operands, None)
                elif ins.op == "CompositeExtract" and len(ins.operands) == 2:
                    extracts[ins.result] = ins.operands
                elif ins.op in ("FAdd", "FSub"):
                    adds.append(ins)
                elif ins.op == "ExtInst" and ins.operands[0] == module.ext_glsl and \
                        GLSL_STD_450.get(ins.operands[1]) == "Distance":
                    adds.append(ins)          # distance(x, g): length(x - g), Mesa's _distance
    # a column of a matrix product read once, the product read only by such column reads
    cols = {}
    for eid, (mid, c) in extracts.items():
        if mid in prods and prods[mid][0] == "MatrixTimesMatrix":
            cols.setdefault(mid, []).append((eid, c))
    for mid, es in cols.items():
        if uses.get(mid, 0) == len(es) and len({c for _, c in es}) == len(es):
            for eid, c in es:
                prods[eid] = ("MatrixTimesMatrix", prods[mid][1], c)
    defs = {ins.result: ins for f in module.functions.values() for blk in f.blocks.values()
            for ins in blk.body if ins.result is not None}
    out = {}
    for ins in adds:
        a, b = ins.operands[-2:]
        sub = ins.op != "FAdd"
        for x, g, neg in ((a, b, sub), (b, a, False)):
            if sub and x == b:
                continue                  # g - x: fadd(g, fneg(x)), no match
            if algebraic.is_product(module, g, defs):
                continue                  # the rule's c(is_not_fmul): x + a*b stays as written
            p = prods.get(x)
            if p is not None and uses.get(x, 0) == 1 and (p[2] is None or p[0] == "MatrixTimesMatrix"):
                if p[0] == "MatrixTimesMatrix" and p[2] is None:
                    continue              # a whole matrix added: glslang adds by columns
                out[ins.result] = (x, g, neg, p)
                break
    return out


def _two_terms(prod, V):
    """(outer, inner) products of a two-term built-in sum, or None where it has more terms."""
    op, o, col = prod
    if op == "Dot":
        a, b = V[o[0]], V[o[1]]
        if a.shape[0] != 2:
            return None
        return _fmul(a[0], b[0]), _fmul(a[1], b[1])
    if op == "VectorTimesMatrix":
        v, m = V[o[0]], V[o[1]]
        if v.shape[0] != 2:
            return None
        outer = np.stack(np.broadcast_arrays(*[_fmul(v[0], m[c][0]) for c in range(m.shape[0])]))
        inner = np.stack(np.broadcast_arrays(*[_fmul(v[1], m[c][1]) for c in range(m.shape[0])]))
        return outer, inner
    if op == "MatrixTimesVector":
        m, v = V[o[0]], V[o[1]]
        if m.shape[0] != 2:
            return None
        return _fmul(m[1], v[1]), _fmul(m[0], v[0])
    a, b = V[o[0]], V[o[1]]
    if a.shape[0] != 2:
        return None
    return _fmul(a[1], b[col][1]), _fmul(a[0], b[col][0])


def _min_bits(a, b):
    """min as the driver computes it under DAZ: ``isnan(b) ? a : minps(a, b)`` (gallivm's
    lp_build_min_ext, NaN returns the other): minps reads a subnormal as a signed zero and
    returns that zero, while the select for a NaN b keeps a's bits (measured:
    min(-1.17e-38, -7e-31) is -0.0, min(1e-40, NaN) is 1e-40)."""
    return np.where(b != b, a, _driver_min(_daz(a), _daz(b)))


def _max_bits(a, b):
    return np.where(b != b, a, _driver_max(_daz(a), _daz(b)))


_MIN_MAX_BITS = {"FMin": _min_bits, "NMin": _min_bits, "FMax": _max_bits, "NMax": _max_bits,
                 "FClamp": lambda x, a, b: _min_bits(_max_bits(x, a), b),
                 "NClamp": lambda x, a, b: _min_bits(_max_bits(x, a), b)}


# _OPS whose x86 instruction is bitwise or a move (DAZ does not apply; see Machine._args)
_KEEPS_BITS = frozenset({"FNegate", "Transpose"})


def _mat_vec(m, v):
    # col0*x + col1*y + ...: llvmpipe's mat * vec (reference/transform.py mat_vec)
    out = ftz(m[0] * v[0])
    for k in range(1, m.shape[0]):
        out = ftz(out + ftz(m[k] * v[k]))
    return out


def _mat_mat(a, b):
    return np.stack(np.broadcast_arrays(*[_mat_vec(a, b[c]) for c in range(b.shape[0])]))


def _outer(a, b):
    return np.stack(np.broadcast_arrays(*[ftz(a * b[c]) for c in range(b.shape[0])]))


def _fmod(x, y):
    # GLSL mod(x, y) = x - y * floor(x / y), three roundings
    return _fsub(x, _fmul(y, np.floor(_fdiv(x, y))))


def _frem(x, y):
    return ftz(np.fmod(x, y))


# Integer division and remainder as llvmpipe computes them where GLSL leaves the result undefined
# (measured by tests/test_glsl_model.py::test_undefined_arithmetic_as_the_driver; docs/explanation/
# cpu-model.md): gallivm's do_int_divide (lp_bld_nir.c) gives 0 for a signed and 0xFFFFFFFF for an
# unsigned division by zero, do_int_mod 0xFFFFFFFF for either remainder by zero; INT_MIN / -1
# wraps to INT_MIN. GLSL's `%` on int (SPIR-V OpSMod from glslang) reaches the driver from Mesa's
# GLSL compiler as an unsigned remainder of the two's-complement bit patterns (7 % -2 == 7,
# -7 % 2 == 1, -1 % 3 == 0), so SMod and SRem here are that too.
def _sdiv(a, b):
    a64, b64 = a.astype(np.int64), b.astype(np.int64)
    q = np.abs(a64) // np.where(b64 == 0, 1, np.abs(b64))
    q = np.where((a64 < 0) != (b64 < 0), -q, q)
    return np.where(b64 == 0, 0, q).astype(np.int32)      # INT_MIN / -1: 2^31 wraps to INT_MIN


def _udiv(a, b):
    return np.where(b == 0, np.uint32(0xFFFFFFFF), a // np.where(b == 0, 1, b)).astype(a.dtype)


def _int_remainder(a, b):
    """The driver's `%` on int or uint: the unsigned remainder of the bit patterns, ~0 by zero."""
    dt = np.result_type(a, b)
    ua, ub = np.asarray(a).astype(dt).view(np.uint32), np.asarray(b).astype(dt).view(np.uint32)
    r = np.where(ub == 0, np.uint32(0xFFFFFFFF), ua % np.where(ub == 0, np.uint32(1), ub)).astype(np.uint32)
    return r.view(dt)


def _shift_mask(b):
    return (b.astype(np.int64) & 31).astype(np.uint32)


# GLSL 4.00 / GL_ARB_gpu_shader5's integer built-ins. Exact where GLSL defines them; where it
# does not (bitfieldExtract/Insert with offset < 0, bits < 0 or offset + bits > 32) the shader
# is refused by name, as glpipe cannot know what the driver's code does there.
def _u32(a):
    return np.asarray(a).astype(np.uint32)


def _popcount(a):
    v = _u32(a)
    v = v - ((v >> np.uint32(1)) & np.uint32(0x55555555))
    v = (v & np.uint32(0x33333333)) + ((v >> np.uint32(2)) & np.uint32(0x33333333))
    v = (v + (v >> np.uint32(4))) & np.uint32(0x0F0F0F0F)
    return ((v * np.uint32(0x01010101)) >> np.uint32(24)).astype(np.int32)


def _bit_reverse(a):
    v = _u32(a)
    for shift, mask in ((1, 0x55555555), (2, 0x33333333), (4, 0x0F0F0F0F), (8, 0x00FF00FF)):
        m = np.uint32(mask)
        v = ((v >> np.uint32(shift)) & m) | ((v & m) << np.uint32(shift))
    v = (v >> np.uint32(16)) | (v << np.uint32(16))
    return v.astype(np.asarray(a).dtype)


def _field(offset, bits):
    off = np.asarray(offset).astype(np.int64)
    n = np.asarray(bits).astype(np.int64)
    if np.any((off < 0) | (n < 0) | (off + n > 32)):
        raise Unsupported("bitfieldExtract/bitfieldInsert with offset < 0, bits < 0 or offset + bits > 32 "
                          "(GLSL leaves the value undefined; the driver's is its own)")
    mask = ((np.int64(1) << n) - 1).astype(np.uint64) << off.astype(np.uint64)
    return off, n, mask


def _bitfield_insert(base, insert, offset, bits):
    off, n, mask = _field(offset, bits)
    b, i = _u32(base).astype(np.uint64), _u32(insert).astype(np.uint64)
    out = (b & ~mask & np.uint64(0xFFFFFFFF)) | ((i << off.astype(np.uint64)) & mask)
    return out.astype(np.uint32).astype(np.asarray(base).dtype)


def _bitfield_extract(signed):
    def f(base, offset, bits):
        off, n, mask = _field(offset, bits)
        v = (_u32(base).astype(np.uint64) & mask) >> off.astype(np.uint64)
        if signed:      # the field's top bit, copied up (bits == 0: 0)
            top = np.where(n > 0, (v >> np.maximum(n - 1, 0).astype(np.uint64)) & np.uint64(1), 0)
            v = np.where(top == 1, v | (~((np.uint64(1) << n.astype(np.uint64)) - np.uint64(1))
                                        & np.uint64(0xFFFFFFFF)), v)
        return (v & np.uint64(0xFFFFFFFF)).astype(np.uint32).astype(np.asarray(base).dtype)
    return f


def _find_lsb(a):
    v = _u32(a).astype(np.int64)
    low = v & -v
    out = np.where(v == 0, -1, np.log2(np.maximum(low, 1)).astype(np.int64))
    return out.astype(np.int32)


def _find_umsb(a):
    v = _u32(a).astype(np.int64)
    out = np.full(v.shape, -1, np.int64)
    for k in range(32):
        out = np.where((v >> k) & 1 == 1, k, out)
    return out.astype(np.int32)


def _find_smsb(a):
    v = np.asarray(a).astype(np.int32)
    return _find_umsb(np.where(v < 0, ~v, v))


def _add_carry(a, b):
    s = _u32(a).astype(np.uint64) + _u32(b).astype(np.uint64)
    return [(s & np.uint64(0xFFFFFFFF)).astype(np.uint32), (s >> np.uint64(32)).astype(np.uint32)]


def _sub_borrow(a, b):
    x, y = _u32(a), _u32(b)
    return [x - y, (x < y).astype(np.uint32)]


def _mul_extended(signed):
    def f(a, b):
        if signed:
            p = np.asarray(a).astype(np.int64) * np.asarray(b).astype(np.int64)
            u = p.astype(np.uint64)
            return [(u & np.uint64(0xFFFFFFFF)).astype(np.uint32).astype(np.int32),
                    (u >> np.uint64(32)).astype(np.uint32).astype(np.int32)]
        p = _u32(a).astype(np.uint64) * _u32(b).astype(np.uint64)
        return [(p & np.uint64(0xFFFFFFFF)).astype(np.uint32), (p >> np.uint64(32)).astype(np.uint32)]
    return f


_OPS = {
    "BitCount": _popcount, "BitReverse": _bit_reverse, "BitFieldInsert": _bitfield_insert,
    "BitFieldSExtract": _bitfield_extract(True), "BitFieldUExtract": _bitfield_extract(False),
    "IAddCarry": _add_carry, "ISubBorrow": _sub_borrow, "UMulExtended": _mul_extended(False),
    "SMulExtended": _mul_extended(True),
    "FAdd": _fadd, "FSub": _fsub, "FMul": _fmul, "FDiv": _fdiv, "FNegate": np.negative,
    "FMod": _fmod, "FRem": _frem,
    "IAdd": lambda a, b: a + b, "ISub": lambda a, b: a - b, "IMul": lambda a, b: a * b,
    "SNegate": np.negative, "SDiv": _sdiv, "UDiv": _udiv, "SRem": _int_remainder, "SMod": _int_remainder,
    "UMod": _int_remainder,
    "VectorTimesScalar": lambda v, s: ftz(v * s), "MatrixTimesScalar": lambda m, s: ftz(m * s),
    "MatrixTimesVector": _mat_vec, "VectorTimesMatrix": _bi.vec_mat, "MatrixTimesMatrix": _mat_mat,
    "OuterProduct": _outer, "Dot": _bi.dot, "Transpose": lambda m: np.swapaxes(m, 0, 1).copy(),
    "Any": lambda v: v.any(axis=0), "All": lambda v: v.all(axis=0),
    "IsNan": np.isnan, "IsInf": np.isinf,
    "LogicalEqual": np.equal, "LogicalNotEqual": np.not_equal, "LogicalOr": np.logical_or,
    "LogicalAnd": np.logical_and, "LogicalNot": np.logical_not,
    "IEqual": np.equal, "INotEqual": np.not_equal,
    "UGreaterThan": np.greater, "SGreaterThan": np.greater, "UGreaterThanEqual": np.greater_equal,
    "SGreaterThanEqual": np.greater_equal, "ULessThan": np.less, "SLessThan": np.less,
    "ULessThanEqual": np.less_equal, "SLessThanEqual": np.less_equal,
    "FOrdEqual": np.equal, "FUnordNotEqual": np.not_equal,
    "FOrdNotEqual": lambda a, b: (a < b) | (a > b), "FUnordEqual": lambda a, b: ~((a < b) | (a > b)),
    "FOrdLessThan": np.less, "FOrdGreaterThan": np.greater, "FOrdLessThanEqual": np.less_equal,
    "FOrdGreaterThanEqual": np.greater_equal,
    "FUnordLessThan": lambda a, b: ~(a >= b), "FUnordGreaterThan": lambda a, b: ~(a <= b),
    "FUnordLessThanEqual": lambda a, b: ~(a > b), "FUnordGreaterThanEqual": lambda a, b: ~(a < b),
    "ShiftLeftLogical": lambda a, b: np.left_shift(a, _shift_mask(b).astype(a.dtype)),
    "ShiftRightLogical": lambda a, b: np.right_shift(a.view(np.uint32), _shift_mask(b)).view(a.dtype),
    "ShiftRightArithmetic": lambda a, b: np.right_shift(a.view(np.int32), _shift_mask(b).astype(np.int32)).view(a.dtype),
    "BitwiseOr": np.bitwise_or, "BitwiseXor": np.bitwise_xor, "BitwiseAnd": np.bitwise_and,
    "Not": np.invert,
}


# ---------------------------------------------------------------------- derivatives
# The fragment stage runs derivative-taking shaders on whole 2x2 quads (``ProgramModel.fragment``:
# helper lanes at the pixels of the quad the triangle does not cover, its plane equations
# extrapolated), four consecutive lanes per quad in lp_bld_quad.h's order: 0 top-left,
# 1 top-right, 2 bottom-left, 3 bottom-right, where llvmpipe's "top" row is the smaller y of
# its framebuffer, which for glpipe's FBO is GL's window y (no flip: Mesa flips only
# window-system buffers), so lanes 0, 1 are at even y and 2, 3 at y + 1. llvmpipe turns
# dFdx, dFdy and their Fine and Coarse forms alike into lp_build_ddx / lp_build_ddy (gallivm
# lp_bld_nir.c), which subtract per row and per column of the quad (lp_bld_quad.c:
# swizzle_left/right = TL TL BL BL / TR TR BR BR, swizzle_top/bottom = TL TR TL TR / BL BR BL BR);
# fwidth is |dFdx| + |dFdy| (glsl_to_nir). A value the same on every lane has derivative 0.
def _quads(v):
    return v.reshape(v.shape[:-1] + (-1, 2, 2))          # (..., quad, row, column)


def _ddx(v):
    if v.shape[-1] == 1:
        return ftz(v - v)
    q = _quads(v)
    d = q[..., 1:2] - q[..., 0:1]                         # right - left, per row
    return ftz(np.broadcast_to(d, q.shape).reshape(v.shape))


def _ddy(v):
    if v.shape[-1] == 1:
        return ftz(v - v)
    q = _quads(v)
    d = q[..., 1:2, :] - q[..., 0:1, :]                   # bottom (y + 1) - top (y), per column
    return ftz(np.broadcast_to(d, q.shape).reshape(v.shape))


def _fwidth(v):
    return ftz(np.abs(_ddx(v)) + np.abs(_ddy(v)))


_DERIVATIVES = {"DPdx": _ddx, "DPdxFine": _ddx, "DPdxCoarse": _ddx, "DPdy": _ddy, "DPdyFine": _ddy,
                "DPdyCoarse": _ddy, "Fwidth": _fwidth, "FwidthFine": _fwidth, "FwidthCoarse": _fwidth}


# ---------------------------------------------------------------------- GLSL.std.450
def _sqrt(x):
    return np.sqrt(x)


def _cross(a, b):
    # np.cross's order (reference/texture.py bump_normal): a1*b2 - a2*b1, ...
    return np.stack(np.broadcast_arrays(_fsub(_fmul(a[1], b[2]), _fmul(a[2], b[1])),
                                        _fsub(_fmul(a[2], b[0]), _fmul(a[0], b[2])),
                                        _fsub(_fmul(a[0], b[1]), _fmul(a[1], b[0]))))


def _mix(x, y, a):
    # x + (y - x) * a: llvmpipe's lerp (gallivm lp_build_lerp), two roundings
    return _fadd(x, _fmul(_fsub(y, x), a))


def _modf(x):
    # Mesa (glsl_to_nir, nir_builtin_builder): whole = trunc(x), fraction = x - whole
    whole = np.trunc(x)
    return _fsub(x, whole), whole


def _frexp(x):
    m, e = np.frexp(x)
    return m.astype(F32), e.astype(np.int32)


# Built-ins computed on the lanes that run them only, where a selection leaves out enough of
# them (``on_lanes``): each is tens of passes over its lanes (gallivm's polynomials), so
# gathering the operands and scattering the result pays. Lighting's ``if (lambert > 0.0)
# spec = pow(phong, shininess)`` is one: the lanes facing away from the light skip the pow.
ON_ACTIVE_LANES = frozenset({"Pow", "Exp", "Exp2", "Log", "Log2", "Sin", "Cos", "Tan", "Asin", "Acos",
                              "Atan", "Atan2", "Sinh", "Cosh", "Tanh", "Asinh", "Acosh", "Atanh"})
# ... when at most this fraction of the lanes runs them (the gather and scatter cost ~4 passes)
ON_LANES_FRACTION = 0.8


def on_lanes(g, args, mask):
    """g(*args), elementwise over the lanes, computed on the ``mask`` lanes only: the other
    lanes of the result are 0. A lane outside the mask of the block an instruction runs in
    never reads its result (its Phi takes another edge's value; in a loop the lane keeps its
    previous value, ``Machine._block``), so only the bits of the mask lanes matter, and an
    elementwise function gives them from those lanes alone."""
    n = mask.shape[-1]
    if n < 2 or not any(isinstance(a, np.ndarray) and a.shape[-1:] == (n,) for a in args):
        return g(*args)
    lanes = np.flatnonzero(mask)
    if len(lanes) > ON_LANES_FRACTION * n:
        return g(*args)
    r = g(*[np.take(a, lanes, axis=-1) if isinstance(a, np.ndarray) and a.shape[-1:] == (n,) else a
            for a in args])
    out = np.zeros(r.shape[:-1] + (n,), r.dtype)
    out[..., lanes] = r
    return out


_RAD = F32(np.pi / 180)
_DEG = F32(180 / np.pi)

_EXT = {
    "Round": np.rint, "RoundEven": np.rint, "Trunc": np.trunc, "FAbs": np.abs, "SAbs": np.abs,
    "FSign": _bi.sign, "SSign": np.sign, "Floor": np.floor, "Ceil": np.ceil,
    "Fract": lambda x: _fsub(x, np.floor(x)),
    "Radians": lambda x: _fmul(x, _RAD), "Degrees": lambda x: _fmul(x, _DEG),
    # gallivm's polynomials and Mesa's expansions (reference/glsl/builtins.py)
    "Sin": _bi.sin, "Cos": _bi.cos, "Tan": _bi.tan, "Asin": _bi.asin, "Acos": _bi.acos, "Atan": _bi.atan,
    "Sinh": _bi.sinh, "Cosh": _bi.cosh, "Tanh": _bi.tanh, "Asinh": _bi.asinh, "Acosh": _bi.acosh,
    "Atanh": _bi.atanh, "Atan2": _bi.atan2,
    "Pow": _bi.pow, "Exp": _bi.exp, "Log": _bi.log, "Exp2": _bi.exp2, "Log2": _bi.log2, "Sqrt": _sqrt,
    "InverseSqrt": _bi.inversesqrt,
    "Determinant": _bi.determinant, "MatrixInverse": _bi.inverse,
    # min/max/clamp with a NaN operand: llvmpipe returns the other operand, in either position
    # (measured: test_undefined_arithmetic_as_the_driver; gallivm lp_build_min_ext/lp_build_max_ext
    # with GALLIVM_NAN_RETURN_OTHER), and clamp is max then min, so clamp(NaN, lo, hi) == lo
    "FMin": lambda a, b: _driver_min(a, b), "UMin": np.minimum, "SMin": np.minimum,
    "NMin": lambda a, b: _driver_min(a, b),
    "FMax": lambda a, b: _driver_max(a, b), "UMax": np.maximum, "SMax": np.maximum,
    "NMax": lambda a, b: _driver_max(a, b),
    "FClamp": lambda x, a, b: _driver_min(_driver_max(x, a), b),
    "UClamp": lambda x, a, b: np.minimum(np.maximum(x, a), b),
    "SClamp": lambda x, a, b: np.minimum(np.maximum(x, a), b),
    "NClamp": lambda x, a, b: _driver_min(_driver_max(x, a), b),
    "FMix": _mix, "Step": _bi.step, "SmoothStep": _bi.smoothstep, "Fma": _bi.fma,
    # Mesa's expansions of these (reference/glsl/builtins.py), not glslang's single instructions
    "Length": _bi.length, "Distance": _bi.distance, "Cross": _cross, "Normalize": _bi.normalize,
    "FaceForward": _bi.faceforward, "Reflect": _bi.reflect, "Refract": _bi.refract,
    "Ldexp": lambda x, e: ftz(np.ldexp(x, e).astype(F32)),
    "FindILsb": _find_lsb, "FindUMsb": _find_umsb, "FindSMsb": _find_smsb,
}
