"""NIR's inexact rewrites of the user's own arithmetic that change float values on llvmpipe.

Mesa's NIR optimiser (nir_opt_algebraic.py) rewrites an inexact (not ``precise``) expression
by rules that are exact in real arithmetic but not in float32. The CPU model runs the SPIR-V
glslang writes, so where such a rule fires the driver computes another value. Followed here:

"Propagate constants up addition / multiplication chains" (nir_opt_algebraic.py, Mesa 22.3)::

    ('~fadd(is_used_once)', ('fadd(is_used_once)', 'a(is_not_const)', 'b(is_not_const)'), '#c')
        -> ('fadd', ('fadd', a, c), b)
    ('~fmul(is_used_once)', ('fmul(is_used_once)', 'a(is_not_const)', 'b(is_not_const)'), '#c')
        -> ('fmul', ('fmul', a, c), b)

fadd and fmul are commutative to NIR's matcher (the constant on either side), and NIR has no
fsub: ``x - y`` is ``fadd(x, fneg(y))``, so ``a + b + c - 1.0`` is computed as
``((a - 1.0) + b) + c`` (measured: piglit's glsl-vs-large-uniform-array, 0.4 + 0.7 + 0.6 - 1.0
is 0.7 on llvmpipe, 0.70000005 in SPIR-V's order), ``(a - b) + 0.7`` as ``(a + 0.7) - b`` and
``a * b * 0.3`` as ``(a * 0.3) * b``. "Used once" counts the SPIR-V uses of the value (NIR's
uses after the same CSE); a value ``precise`` marks (NoContraction) is left alone.

Not followed (a known difference): GLSL IR's opt_rebalance_tree, which rebalances a chain of
three or more operations of one kind holding at most one constant and no array or struct
access (``a.z + b.z + c.z + -1.0`` is ``(a.z + b.z) + (c.z + -1.0)`` on llvmpipe).
"""
from __future__ import annotations

DECORATION_NO_CONTRACTION = 42
_ADD = ("FAdd", "FSub")
_MUL = ("FMul", "VectorTimesScalar")


def _uses(module) -> dict:
    from .execute import value_ids
    n: dict = {}
    for f in module.functions.values():
        for b in f.blocks.values():
            for ins in b.body:
                for o in (ins.operands[0::2] if ins.op == "Phi" else value_ids(ins)):
                    n[o] = n.get(o, 0) + 1
            t = b.terminator
            if t is not None:
                for o in t.operands:
                    n[o] = n.get(o, 0) + 1
    return n


def propagate_constants(module, constants) -> int:
    """Rewrite, in place, each chain the two rules above match (``constants``: the ids whose
    value is known at compile time: the module's constants and what Mesa folds). Returns the
    number of rewrites."""
    uses = _uses(module)
    exact = {i for i, d in module.decorations.items() if DECORATION_NO_CONTRACTION in d}
    defs = {ins.result: ins for f in module.functions.values() for b in f.blocks.values()
            for ins in b.body if ins.result is not None}
    done = 0
    changed = True
    while changed:
        changed = False
        for outer in list(defs.values()):
            kinds = _ADD if outer.op in _ADD else _MUL if outer.op in _MUL else None
            if kinds is None or outer.result in exact or uses.get(outer.result, 0) != 1:
                continue
            p, q = outer.operands
            if outer.op == "FSub":
                # x - K is fadd(x, fneg(K)); K - x is fadd(K, fneg(x)), no fadd under it
                pairs = [(p, q)] if q in constants else []
            elif outer.op == "VectorTimesScalar":
                pairs = [(p, q)] if q in constants else []
            else:
                pairs = [(x, k) for x, k in ((p, q), (q, p)) if k in constants]
            for x, k in pairs:
                inner = defs.get(x)
                if (inner is None or inner.op not in kinds or x in exact or x in constants
                        or uses.get(x, 0) != 1):
                    continue
                a, b = inner.operands
                if a in constants or b in constants:
                    continue
                # (a . b) . K  ->  (a . K) . b, the inner value reused for a . K (used once)
                new_inner_op = outer.op
                if outer.op == "VectorTimesScalar" or inner.op == "VectorTimesScalar":
                    # the scalar factor must stay the second operand of a VectorTimesScalar
                    new_inner_op = "VectorTimesScalar" if _is_scalar(module, k) else "FMul"
                    new_outer_op = "VectorTimesScalar" if _is_scalar(module, b) else "FMul"
                else:
                    new_outer_op = inner.op
                inner.op, inner.operands = new_inner_op, (a, k)
                outer.op, outer.operands = new_outer_op, (x, b)
                changed = True
                done += 1
                break
    return done


def _is_scalar(module, vid) -> bool:
    tid = module.constants[vid][0] if vid in module.constants else _type_of(module, vid)
    return tid is not None and module.types[tid].kind == "float"


def _type_of(module, vid):
    for f in module.functions.values():
        for b in f.blocks.values():
            for ins in b.body:
                if ins.result == vid:
                    return ins.type_id
    return None
