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

Before NIR, GLSL IR's opt_rebalance_tree (``rebalance_trees``): a tree of three or more float
adds, or muls, of one result type, whose leaves are variables, their components and at most
one constant, with no array or struct element and no other operation in it, is rebuilt by
the Day-Stout-Warren algorithm (``dsw``, the pass's tree_to_vine and vine_to_tree): ``a + b +
c + d`` is ``(a + b) + (c + d)`` on llvmpipe, five terms ``(a + b) + ((c + d) + e)``
(measured, 4 to 7 terms); over ``arr[i]`` elements, with a product among the terms, or
``precise``, the order stays. The SPIR-V view of the IR's tree: an inner node is an
operation used once; a value used more than once stands for a variable (a leaf); any other
operation used once is an expression grafted into the tree, which is then no reduction.
Where glslang's SPIR-V and Mesa's IR cut a tree differently (tree grafting, which this does
not model), the model may still differ.

Also here: NIR's "Reassociate add chains for more MAD/FMA-friendly code" (``(a*b + c*d) + g``
-> ``(a*b + g) + c*d``, ``products_outermost``), NIR's factoring (``factor_products``) and
rewrites of pow by a constant (``pow_forms``), and GLSL IR's identities with a constant 0.0 or
1.0 operand plus NIR's ``x - x -> 0.0`` (``identities``).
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
    types = _types(module, defs)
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
                    new_inner_op = "VectorTimesScalar" if _is_scalar(module, k, types) else "FMul"
                    new_outer_op = "VectorTimesScalar" if _is_scalar(module, b, types) else "FMul"
                else:
                    new_outer_op = inner.op
                inner.op, inner.operands = new_inner_op, (a, k)
                outer.op, outer.operands = new_outer_op, (x, b)
                changed = True
                done += 1
                break
    return done


def _is_scalar(module, vid, types) -> bool:
    tid = types.get(vid)
    return tid is not None and module.types[tid].kind == "float"


# ---------------------------------------------------------------------- GLSL IR's tree rebalancing
class _Node:
    __slots__ = ("left", "right", "ins")

    def __init__(self, left, right, ins=None):
        self.left, self.right, self.ins = left, right, ins


def _tree_to_vine(root) -> int:
    size, tail, rest = 0, root, root.right
    while rest is not None:
        rest_left = rest.left if isinstance(rest, _Node) and isinstance(rest.left, _Node) else None
        if rest_left is None:
            tail = rest
            rest = rest.right if isinstance(rest, _Node) else None
            size += 1
        else:
            rest.left = rest_left.right
            rest_left.right = rest
            rest = rest_left
            tail.right = rest_left
    return size


def _compression(root, count: int) -> None:
    scanner = root
    for _ in range(count):
        child = scanner.right
        scanner.right = child.right
        scanner = scanner.right
        child.right = scanner.left
        scanner.left = child


def dsw(tree):
    """opt_rebalance_tree.cpp's tree_to_vine + vine_to_tree (Day-Stout-Warren) on ``tree``
    (``_Node``s, leaves anything else), as Mesa runs it under a pseudo root; the new tree."""
    pseudo = _Node(None, tree)
    size = _tree_to_vine(pseudo)
    n = size - 1
    m = n // 2
    while m > 0:
        _compression(pseudo, m)
        n -= m + 1
        m = n // 2
    return pseudo.right


_REDUCTION = {"FAdd": "add", "FMul": "mul", "VectorTimesScalar": "mul"}


def rebalance_trees(module, constants) -> int:
    """GLSL IR's opt_rebalance_tree on the module's float add and mul chains (see the module):
    a tree of one operation and one result type, of three or more operations, whose leaves are
    variables, swizzles of them and at most one constant (no array or struct element, no other
    expression), rebuilt as Mesa's Day-Stout-Warren rebalancing builds it. In SPIR-V terms an
    inner node is an operation used once; a value used more than once is a variable of the IR
    (a leaf); any other operation used once is an expression grafted into the tree, which is
    then no reduction. Returns the number of trees rebuilt."""
    uses = _uses(module)
    exact = {i for i, d in module.decorations.items() if DECORATION_NO_CONTRACTION in d}
    if any(18 in d for d in module.decorations.values()):
        return 0          # invariant: Mesa's pass bails on assignments to invariant variables
    done = 0
    for f in module.functions.values():
        for blk in f.blocks.values():
            defs = {ins.result: ins for ins in blk.body if ins.result is not None}
            alldefs = {ins.result: ins for b in f.blocks.values() for ins in b.body if ins.result is not None}
            inner_of = set()
            for ins in blk.body:
                if ins.op in _REDUCTION:
                    for o in ins.operands:
                        d = defs.get(o)
                        if d is not None and _REDUCTION.get(d.op) == _REDUCTION[ins.op] and uses.get(o, 0) == 1:
                            inner_of.add(o)
            for root in list(blk.body):
                if root.op not in _REDUCTION or root.result in inner_of:
                    continue
                tree = _collect(module, root, defs, alldefs, uses, exact, constants)
                if tree is None:
                    continue
                nodes, shape = tree
                if len(nodes) <= 2:
                    continue
                _rewrite(blk, root, nodes, dsw(shape), _types(module, alldefs), module)
                done += 1
    return done


def _types(module, alldefs) -> dict:
    t = {i: c[0] for i, c in module.constants.items()}
    t.update(module.param_types)
    t.update({i: d.type_id for i, d in alldefs.items()})
    return t


def _rewrite_state(module, values):
    """What a rewriting pass starts from: the ids marked ``precise`` (NoContraction), each
    result id's instruction, the result types, and the first id free for new constants."""
    exact = {i for i, d in module.decorations.items() if DECORATION_NO_CONTRACTION in d}
    defs = {ins.result: ins for f in module.functions.values() for b in f.blocks.values()
            for ins in b.body if ins.result is not None}
    types = _types(module, defs)
    labels = [lab for f in module.functions.values() for lab in f.blocks]
    next_id = max([*module.types, *module.constants, *module.variables, *module.functions, *labels, *defs,
                   *module.param_types, *values, 0]) + 1
    return exact, defs, types, next_id


def _collect(module, root, defs, alldefs, uses, exact, constants):
    """(the inner instructions, the tree as _Nodes) of the reduction rooted at ``root``, or None."""
    kind = _REDUCTION[root.op]
    rtype = root.type_id
    nodes = []
    state = {"consts": 0}

    def build(ins):
        if ins.result in exact:
            raise _NotReduction
        nodes.append(ins)
        kids = []
        for o in ins.operands:
            d = defs.get(o)
            if (d is not None and _REDUCTION.get(d.op) == kind and uses.get(o, 0) == 1):
                if d.type_id != rtype:
                    raise _NotReduction
                kids.append(build(d))
            else:
                _leaf(module, o, alldefs, uses, constants, state)
                kids.append(o)
        return _Node(kids[0], kids[1], ins)

    try:
        shape = build(root)
    except _NotReduction:
        return None
    return nodes, shape


class _NotReduction(Exception):
    pass


def _leaf(module, vid, alldefs, uses, constants, state):
    if vid in constants:
        state["consts"] += 1
        if state["consts"] > 1:
            raise _NotReduction
        return
    d = alldefs.get(vid)
    if d is None:
        return                  # a function parameter
    if uses.get(vid, 0) > 1:
        return                  # a value used twice: a variable of the IR
    if d.op == "Load":
        ptr = d.operands[0]
        if ptr in module.variables:
            return
        chain = alldefs.get(ptr)
        if chain is not None and chain.op in ("AccessChain", "InBoundsAccessChain") and len(chain.operands) == 2 \
                and chain.operands[0] in module.variables \
                and module.types[module.pointee(module.variables[chain.operands[0]][0])].kind == "vector":
            return              # a component of a vector variable: a swizzle
        raise _NotReduction     # an array or struct element
    if d.op in ("CompositeExtract", "VectorShuffle"):
        src_id = d.operands[0]
        src = alldefs.get(src_id)
        if src is None:
            return              # a swizzle of a parameter
        t = module.types.get(src.type_id)
        variable = (src.op == "Load" and src.operands[0] in module.variables) or src.op == "Phi" \
            or uses.get(src_id, 0) > 1
        if t is not None and t.kind == "vector" and variable:
            return              # a swizzle of a variable
        raise _NotReduction     # of an expression, or an array or struct element
    if d.op == "Phi":
        return
    raise _NotReduction         # an expression grafted into the tree


def _rewrite(blk, root, nodes, new, types, module):
    """The instructions of ``nodes`` given the operands of tree ``new``, in post-order just
    before ``root``, which keeps its result id (each inner node is used once, in the tree, so
    the others' ids and places are free). A product's type follows its operands, as Mesa's
    update_types sets it: vector * scalar is a VectorTimesScalar, the vector first."""
    spare = [n for n in nodes if n is not root]
    placed = []
    scalars = {k for k, v in module.types.items() if v.kind == "float"}

    def walk(t):
        if not isinstance(t, _Node):
            return t
        a, b = walk(t.left), walk(t.right)
        ins = root if t is new else spare.pop()
        if ins.op in ("FMul", "VectorTimesScalar"):
            ta, tb = types.get(a), types.get(b)
            scalar = scalars.__contains__
            if scalar(ta) and not scalar(tb):
                a, b, ta, tb = b, a, tb, ta
            ins.op = "VectorTimesScalar" if scalar(tb) and not scalar(ta) else "FMul"
            ins.type_id = ta if ta is not None else ins.type_id
        ins.operands = (a, b)
        types[ins.result] = ins.type_id
        placed.append(ins)
        return ins.result

    walk(new)
    inner = {n.result for n in nodes if n is not root}
    blk.body = [ins for ins in blk.body if ins.result not in inner]
    at = blk.body.index(root)
    blk.body[at:at + 1] = placed


# ---------------------------------------------------------------------- constants folded together
def _const_pair(ins, values, adds: bool):
    """(constant id, the other operand, the constant's sign) of an add or mul with one constant
    operand, else None; x - K is x + (-K) and K - x is K + (-x) (sign of x: -1)."""
    p, q = ins.operands
    if adds and ins.op == "FSub":
        if q in values and p not in values:
            return q, p, -1, 1
        if p in values and q not in values:
            return p, q, 1, -1
        return None
    if q in values and p not in values:
        return q, p, 1, 1
    if p in values and q not in values and ins.op != "VectorTimesScalar":
        return p, q, 1, 1
    return None


def reassociate_constants(module, values) -> dict:
    """NIR's "reassociate constants in add/mul chains so they can be folded together"
    (nir_opt_algebraic.py), ``('~fadd', '#a', ('fadd', 'b(is_not_const)', '#c')) ->
    ('fadd', ('fadd', a, c), b)`` and the same for fmul: ``(x + 0.3) + 0.7`` is ``x + 1.0`` on
    llvmpipe, ``(x * 0.3) * 0.7`` is ``x * 0.21000001`` (measured, 12 of 12), the two constants
    folded in float32; run to a fixed point with ``propagate_constants``. ``values``: the
    constants' values (id -> float32 array), extended by the new ones. Returns the new constants
    (id -> value)."""
    import numpy as np
    exact, defs, types, next_id = _rewrite_state(module, values)
    new: dict = {}
    rounds = 0
    while True:
        changed = products_outermost(module) > 0
        changed = propagate_constants(module, set(values)) > 0 or changed
        made = factor_products(module, defs, exact, next_id)
        next_id += made
        changed = changed or made > 0
        for outer in defs.values():
            adds = outer.op in _ADD
            if not adds and outer.op not in _MUL or outer.result in exact:
                continue
            got = _const_pair(outer, values, adds)
            if got is None:
                continue
            k1, x, s1, sx = got
            inner = defs.get(x)
            if inner is None or (sx != 1 and not adds) or (inner.op in _ADD) != adds \
                    or inner.op not in _ADD + _MUL:
                continue
            got2 = _const_pair(inner, values, adds)
            if got2 is None:
                continue
            k2, b, s2, sb = got2
            # K - (b + C): NIR's fneg of a sum is the sum of the fnegs, so the same rule folds
            # K + (-C) and leaves -b: 2.0 - (x + 0.5) is 1.5 - x, -1.0 - (x - 1.0) is -x (measured)
            s2, sb = s2 * sx, sb * sx
            with np.errstate(all="ignore"):
                a_v, c_v = values[k1], values[k2]
                if adds:
                    v = np.asarray((a_v if s1 > 0 else -a_v) + (c_v if s2 > 0 else -c_v), np.float32)
                else:
                    v = np.asarray(a_v * c_v, np.float32)
            from .execute import ftz
            v = ftz(v)
            kid = next_id
            next_id += 1
            ta, tc = types.get(k1), types.get(k2)
            types[kid] = ta if ta is not None and module.types[ta].kind != "float" else tc
            values[kid] = new[kid] = v
            if adds:
                outer.op, outer.operands = ("FAdd", (b, kid)) if sb > 0 else ("FSub", (kid, b))
            else:
                vec_b = not _is_scalar(module, b, types)
                outer.op = "VectorTimesScalar" if vec_b and _is_scalar(module, kid, types) else "FMul"
                outer.operands = (b, kid)
            changed = True
        rounds += 1
        if not changed or rounds > 64:
            return new


# ---------------------------------------------------------------------- pow with a constant
# nir_opt_algebraic.py: ('~fpow', a, 1.0) -> a, ('~fpow', a, 2.0) -> a * a,
# ('~fpow', a, 4.0) -> (a * a) * (a * a), ('~fpow', 2.0, a) -> fexp2(a); measured on llvmpipe
# (8 of 8 each, where gallivm's exp2(log2(a) * y) differs for 2.0 and 4.0). glslang marks no
# built-in call NoContraction, so a `precise` pow is rewritten here too (on Mesa it stays exact).
POW_FORMS = {1.0: "one", 2.0: "square", 4.0: "fourth"}


def pow_forms(module, values) -> dict:
    """OpExtInst Pow result id -> the form NIR rewrites it to ("one", "square", "fourth",
    "exp2"), for the Pows with such a constant operand (not ``precise``)."""
    import numpy as np
    from .optable import GLSL_STD_450
    exact = {i for i, d in module.decorations.items() if DECORATION_NO_CONTRACTION in d}
    out = {}
    for f in module.functions.values():
        for b in f.blocks.values():
            for ins in b.body:
                if ins.op != "ExtInst" or ins.operands[0] != module.ext_glsl or ins.result in exact \
                        or GLSL_STD_450.get(ins.operands[1]) != "Pow":
                    continue
                x, y = ins.operands[2], ins.operands[3]
                if x in values:
                    if y not in values and np.all(np.asarray(values[x]) == 2.0):
                        out[ins.result] = "exp2"
                    continue
                if y in values:
                    v = np.unique(np.asarray(values[y]))
                    if v.size == 1 and float(v[0]) in POW_FORMS:
                        out[ins.result] = POW_FORMS[float(v[0])]
    return out


# ---------------------------------------------------------------------- a * b + a * c
def factor_products(module, defs, exact, next_id) -> int:
    """nir_opt_algebraic.py ``('~fadd', ('fmul', a, b), ('fmul', a, c)) -> ('fmul', a,
    ('fadd', b, c))``: ``a * b + a * c`` is ``a * (b + c)`` on llvmpipe (measured, 10 of 10),
    for scalar or same-type products; the sum is a new instruction (id ``next_id`` on) before
    the add. Returns the number of rewrites."""
    from .spirv import Instruction
    done = 0
    for f in module.functions.values():
        for blk in f.blocks.values():
            k = 0
            while k < len(blk.body):
                outer = blk.body[k]
                k += 1
                if outer.op != "FAdd" or outer.result in exact:
                    continue
                x, y = (defs.get(o) for o in outer.operands)
                if x is None or y is None or x.op != "FMul" or y.op != "FMul" \
                        or x.type_id != outer.type_id or y.type_id != outer.type_id:
                    continue
                shared = None
                for i in (0, 1):
                    for j in (0, 1):
                        if shared is None and x.operands[i] == y.operands[j]:
                            shared = (x.operands[i], x.operands[1 - i], y.operands[1 - j])
                if shared is None:
                    continue
                a, b, c = shared
                rid = next_id + done
                total = Instruction("FAdd", outer.type_id, rid, (b, c), outer.line)
                blk.body.insert(k - 1, total)
                defs[rid] = total
                outer.op, outer.operands = "FMul", (a, rid)
                k += 1
                done += 1
    return done


# ---------------------------------------------------------------------- (a*b + c*d) + g
_PRODUCT = ("FMul", "VectorTimesScalar")


def is_product(module, vid, defs) -> bool:
    """nir_search_helpers.h's ``is_fmul``: the value is an fmul, an fneg of one, or (NIR reads
    an ALU source through its swizzle) a component or swizzle of one."""
    d = defs.get(vid)
    while d is not None:
        if d.op in _PRODUCT:
            return True
        if d.op == "FNegate" or d.op == "CompositeExtract" and len(d.operands) == 2 \
                and module.types[d.type_id].kind == "float":
            d = defs.get(d.operands[0])
        elif d.op == "VectorShuffle" and d.operands[0] == d.operands[1]:
            d = defs.get(d.operands[0])
        else:
            return False
    return False


def products_outermost(module) -> int:
    """nir_opt_algebraic.py's "Reassociate add chains for more MAD/FMA-friendly code" (Mesa
    22.3, in the main ``optimizations`` list)::

        ('~fadd', ('fadd(is_used_once)', 'a(is_fmul)', 'b(is_fmul)'), 'c(is_not_fmul)')
            -> ('fadd', ('fadd', a, c), b)

    ``a*b + c*d + g`` is ``(a*b + g) + c*d`` on llvmpipe, ``a*b - c*d + g`` is ``(a*b + g) -
    c*d``, ``a*b + c*d - g`` is ``(a*b - g) + c*d`` (x - y is fadd(x, fneg(y)); an fneg of a
    product is a product to ``is_fmul``). NIR's matcher tries the sources in their order
    first, so ``a`` is the inner sum's first operand and the inner sum the outer's first
    operand where both could be. The rule leaves ``g - (a*b + c*d)`` (an fneg between them),
    ``a*b + c*d + e*f`` (c a product) and ``a*b + c*d + e*f + g`` (the inner sum's first
    operand a sum) alone, and so a sum used twice and a ``precise`` one. nir_algebraic works
    from a block's last instruction up, so in ``(a*b + a*c) + g`` this rule takes the sum
    before the factoring ``a*b + a*c -> a*(b + c)`` could (measured: ``(a*b + g) + a*c``). The
    inner instruction moves to just before the outer one (``g`` may be computed after it).
    Returns the number of rewrites."""
    uses = _uses(module)
    exact = {i for i, d in module.decorations.items() if DECORATION_NO_CONTRACTION in d}
    defs = {ins.result: ins for f in module.functions.values() for b in f.blocks.values()
            for ins in b.body if ins.result is not None}
    where = {ins.result: b for f in module.functions.values() for b in f.blocks.values()
             for ins in b.body if ins.result is not None}
    done = 0
    changed = True
    while changed:
        changed = False
        for f in module.functions.values():
            for blk in f.blocks.values():
                for outer in reversed(list(blk.body)):
                    if outer.op not in _ADD or outer.result in exact:
                        continue
                    p, q = outer.operands
                    # (inner, c, c negated): fadd is commutative to the matcher, fsub x - y is
                    # fadd(x, fneg(y)) whose fneg is no sum
                    tries = [(p, q, outer.op == "FSub")] + ([(q, p, False)] if outer.op == "FAdd" else [])
                    for x, c, c_neg in tries:
                        inner = defs.get(x)
                        if inner is None or inner.op not in _ADD or x in exact or uses.get(x, 0) != 1:
                            continue
                        a, b = inner.operands
                        if not (is_product(module, a, defs) and is_product(module, b, defs)) \
                                or is_product(module, c, defs):
                            continue
                        b_neg = inner.op == "FSub"
                        inner.op, inner.operands = ("FSub" if c_neg else "FAdd"), (a, c)
                        outer.op, outer.operands = ("FSub" if b_neg else "FAdd"), (x, b)
                        home = where[x]
                        home.body.remove(inner)
                        blk.body.insert(blk.body.index(outer), inner)
                        where[x] = blk
                        done += 1
                        changed = True
                        break
    return done


# ---------------------------------------------------------------------- x + 0.0, x * 0.0, x - x
def _all_equal(values, vid, to: float) -> bool:
    import numpy as np
    v = values.get(vid)
    return isinstance(v, np.ndarray) and v.dtype == np.float32 and v.size > 0 and bool(np.all(v == to))


def _same_value(defs, p, q) -> bool:
    """p and q are one SSA value to NIR (after its CSE): the same id, or the same component
    of the same id."""
    if p == q:
        return True
    dp, dq = defs.get(p), defs.get(q)
    return (dp is not None and dq is not None and dp.op == dq.op == "CompositeExtract"
            and dp.operands == dq.operands)


def identities(module, values) -> dict:
    """GLSL IR's opt_algebraic identities on float adds, subtractions, products and
    quotients with a constant operand every component of which is 0.0 (-0.0 too) or 1.0
    (src/compiler/glsl/opt_algebraic.cpp, Mesa 22.3, ``is_vec_zero`` / ``is_vec_one``; it does
    not look at ``precise``), rewritten in place: ``x + 0.0``, ``0.0 + x``, ``x - 0.0`` and
    ``x / 1.0`` and ``x * 1.0`` are ``x``, ``0.0 - x`` and ``x * -1.0`` are ``-x``, ``x * 0.0``
    and ``0.0 * x`` (a matrix too) are the constant +0.0. ``values``: the constants' and Mesa's folded values, id -> float32
    array, extended by the new zeros (returned, id -> value). A zero folded from constants
    (``x + (2.0 - 2.0)``) counts; a zero from a uniform does not.

    The values are those the executor gives such a channel anyway (``execute.constant_channels``,
    gallivm's per-channel shortcuts, which also cover a vector constant with only some zero
    or one channels); what this adds is the shape Mesa's later passes see: the operation is
    gone, so ``x1.z + 0.0 + x1.w + x2.x``, rebalanced first (do_rebalance_tree runs before
    do_algebraic), is ``x1.z + (x1.w + x2.x)`` on llvmpipe (measured), and ``x * 0.0 + c * d + g``
    meets NIR's rules as ``c * d + g``.

    NIR's ``(('~fadd', a, ('fneg', a)), 0.0)`` (nir_opt_algebraic.py): ``x - x`` and ``-x + x``
    are +0.0 (inf and NaN included), unless ``precise`` (measured: precise keeps the NaN)."""
    import numpy as np
    from .execute import zero
    exact, defs, types, next_id = _rewrite_state(module, values)
    new: dict = {}

    def zero_of(ins):
        # the product is a constant from here on (GLSL IR puts an ir_constant in its place):
        # x + 0.0 * y is x
        nonlocal next_id
        kid = next_id
        next_id += 1
        values[kid] = new[kid] = zero(module, ins.type_id, 1)
        types[kid] = ins.type_id
        gone[ins.result] = kid

    gone: dict = {}             # result id -> the id that stands for it now

    def keep(ins, vid):
        if types.get(vid) != ins.type_id:
            return False        # a scalar kept for a vector result: GLSL IR would splat it
        gone[ins.result] = gone.get(vid, vid)
        return True

    for ins in defs.values():
        if ins.op not in ("FAdd", "FSub", "FMul", "VectorTimesScalar", "MatrixTimesScalar", "FDiv") \
                or len(ins.operands) != 2:
            continue
        ins.operands = tuple(gone.get(o, o) for o in ins.operands)
        p, q = ins.operands
        if p in values and q in values:
            continue            # folded
        if ins.op == "FAdd":
            if _all_equal(values, p, 0.0):
                keep(ins, q)
            elif _all_equal(values, q, 0.0):
                keep(ins, p)
            elif ins.result not in exact:
                dp, dq = defs.get(p), defs.get(q)
                if (dp is not None and dp.op == "FNegate" and _same_value(defs, dp.operands[0], q)) or \
                        (dq is not None and dq.op == "FNegate" and _same_value(defs, dq.operands[0], p)):
                    zero_of(ins)
        elif ins.op == "FSub":
            if _all_equal(values, p, 0.0):
                ins.op, ins.operands = "FNegate", (q,)
            elif _all_equal(values, q, 0.0):
                keep(ins, p)
            elif ins.result not in exact and _same_value(defs, p, q):
                zero_of(ins)
        elif ins.op == "FDiv":
            if _all_equal(values, q, 1.0):
                keep(ins, p)
        elif _all_equal(values, p, 1.0):
            keep(ins, q)
        elif _all_equal(values, q, 1.0):
            keep(ins, p)
        elif _all_equal(values, p, 0.0) or _all_equal(values, q, 0.0):
            zero_of(ins)
        elif _all_equal(values, p, -1.0) and types.get(q) == ins.type_id:
            ins.op, ins.operands = "FNegate", (q,)
        elif _all_equal(values, q, -1.0) and types.get(p) == ins.type_id:
            ins.op, ins.operands = "FNegate", (p,)
    if gone:
        replace_uses(module, gone)
    return new


def replace_uses(module, gone: dict) -> None:
    """Each use of a result id in ``gone`` made a use of the id it maps to, and the
    instructions that computed them removed (what Mesa's rewrite leaves: the operand itself
    in the expression's place)."""
    from .execute import value_ids
    for f in module.functions.values():
        for b in f.blocks.values():
            b.body = [ins for ins in b.body if ins.result not in gone]
            for ins in b.body + ([b.terminator] if b.terminator is not None else []):
                o = list(ins.operands)
                if ins.op == "Phi":
                    at = range(0, len(o), 2)
                elif ins is b.terminator:
                    at = range(min(1, len(o)))       # ReturnValue's value, a branch's condition
                elif ins.op.startswith("Image") and len(o) > 2:
                    at = [k for k in range(len(o)) if k != 2]    # the image operands mask
                elif ins.op == "ExtInst":
                    at = range(2, len(o))                # after the set and the instruction
                else:
                    at = range(len(value_ids(ins)))      # the ids come first, then literals
                for k in at:
                    if isinstance(o[k], int) and o[k] in gone:
                        o[k] = gone[o[k]]
                ins.operands = tuple(o)
