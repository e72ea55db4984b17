"""Where glslang's SPIR-V evaluates the user's GLSL in another order than Mesa does, put right in
glslang's module before spirv-opt reads it.

The index of an ``out`` argument's l-value. Mesa (ast_function.cpp ``fix_parameter`` ->
``copy_index_derefs_to_temps``) copies an index that names a variable (``value[i]``,
``value[a[j]]``, ``value[s.k]``) into a temporary before the call, and evaluates any other
index (``w[i + 1]``) with the copy-back, after the call: where the callee changes ``i`` (an
``inout`` argument before it), ``value[i]`` is ``value[<i before>]`` and ``w[i + 1]`` is
``w[<i after> + 1]`` on llvmpipe (measured; GLSL 4.60 section 6.1.1 would evaluate both
before). glslang evaluates both before the call when the argument is passed as it is, and both
after when it converts it on the way back (``out int`` into a float, through a "tempArg"):
piglit's vs-out-conversion-int-to-float-vec4-index. ``out_argument_order`` moves each index's
computation (its loads and the integer arithmetic on them) to where Mesa evaluates it.
"""
from __future__ import annotations

import re

import numpy as np

_NAME, _FUNCTION_CALL, _LOAD, _STORE, _LABEL = 5, 57, 61, 62, 248
_ACCESS_CHAINS = (65, 66)
_CONVERTS = (109, 110, 111, 112, 113, 114, 115, 124)
# what an index may be computed by, every operand an id: a load (and the access chain it reads
# through), integer arithmetic, shifts, bitwise operations, conversions
_PURE_INDEX = {_LOAD, 65, 66, 109, 110, 111, 112, 113, 114, 115, 124, 126, 128, 130, 132, 134, 135, 137,
               139, 194, 195, 196, 197, 198, 199, 200}


def _string(words) -> str:
    raw = b"".join(int(w).to_bytes(4, "little") for w in words)
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def out_argument_order(binary: bytes) -> bytes:
    words = np.frombuffer(binary, dtype="<u4")
    ins = []                      # [opcode, words (the whole instruction)]
    i = 5
    while i < len(words):
        count, code = int(words[i]) >> 16, int(words[i]) & 0xFFFF
        if count == 0:
            return binary
        ins.append((code, [int(w) for w in words[i:i + count]]))
        i += count
    if not any(code == _FUNCTION_CALL for code, _ in ins):
        return binary
    temps = {w[1] for code, w in ins if code == _NAME and _string(w[2:]) == "tempArg"}
    where = {}                    # result id -> position (instructions with a type and result)
    for k, (code, w) in enumerate(ins):
        if code in _PURE_INDEX or code in _ACCESS_CHAINS or code == _FUNCTION_CALL or code in _CONVERTS:
            where[w[2]] = k
    uses: dict = {}
    for code, w in ins:
        if code in _PURE_INDEX or code in _CONVERTS or code in (_STORE, _FUNCTION_CALL):
            for o in (w[1:] if code == _STORE else w[3:]):
                uses[o] = uses.get(o, 0) + 1
    moves = []                    # (position, [positions to put before it])
    call = args = None
    for k, (code, w) in enumerate(ins):
        if code == _LABEL:
            call = None
        elif code == _FUNCTION_CALL:
            call, args = k, set(w[4:])
        elif code == _STORE and call is not None:
            ac = where.get(w[1])
            if ac is None or ins[ac][0] not in _ACCESS_CHAINS or ac < call or not _copy_back(ins, where, w[2], args, temps):
                continue
            for idx in ins[ac][1][4:]:
                pos = where.get(idx)
                if pos is None:
                    continue            # a constant
                plain = ins[pos][0] == _LOAD
                if plain and pos > call:
                    # Mesa copies an index that names a variable before the call
                    chain = _slice(ins, where, idx, lambda q: q > call)
                    if chain:
                        moves.append((call, chain))
                elif not plain and pos < call:
                    # ... and evaluates an expression index with the copy-back, after it
                    chain = _slice(ins, where, idx, lambda q: q < call)
                    if chain and all(uses.get(ins[q][1][2], 0) == 1 for q in chain):
                        moves.append((ac, chain))
    if not moves:
        return binary
    moved = {p for _, ps in moves for p in ps}
    if len(moved) != sum(len(ps) for _, ps in moves):
        return binary             # one computation claimed twice: leave glslang's order
    before: dict = {}
    for c, ps in moves:
        before.setdefault(c, []).extend(ps)
    out = [int(w) for w in words[:5]]
    for k, (code, w) in enumerate(ins):
        if k in moved:
            continue
        for p in before.get(k, ()):
            out.extend(ins[p][1])
        out.extend(w)
    return np.array(out, dtype="<u4").tobytes()


def _copy_back(ins, where, value, args, temps) -> bool:
    """Whether a store of ``value`` is glslang's copy-back of an out argument: a load of a
    variable the call was passed, or a conversion of a load of a "tempArg"."""
    pos = where.get(value)
    if pos is None:
        return False
    code, w = ins[pos]
    if code == _LOAD:
        return w[3] in args
    if code in _CONVERTS:
        src = where.get(w[3])
        return src is not None and ins[src][0] == _LOAD and ins[src][1][3] in temps
    return False


def _slice(ins, where, rid, inside) -> list:
    """The positions of the instructions that compute ``rid`` and lie where ``inside`` says,
    in order; [] if one of them is not a plain computation of an index."""
    chain, todo = set(), [rid]
    while todo:
        pos = where.get(todo.pop())
        if pos is None or not inside(pos) or pos in chain:
            continue
        code, w = ins[pos]
        if code not in _PURE_INDEX:
            return []
        chain.add(pos)
        todo.extend(w[3:4] if code == _LOAD else w[3:])
    return sorted(chain)


# ---------------------------------------------------------------------- prototypes without a body
# A function declared but never defined links on Mesa as long as every call to it is dead code
# that the compiler removes (piglit's glsl-const-folding-01: `if (degrees(0.0) != 0.0)
# undefined();`); glslang's linker wants the body regardless. So the CPU model gives such a
# prototype an empty body that spirv-opt may not inline (DontInline), and the executor refuses
# the program where a call to it is reached (``execute.Machine``), as the driver's linker
# refuses a call its optimiser could not remove.
_MISSING = re.compile(r"No function definition \(body\) found:\s*\n\s*(\S+)")
_OP_FUNCTION = 54
_DONT_INLINE = 0x2


def stub_bodies(text: str, log: str):
    """(the text with an empty definition after it for each prototype glslang's linker found
    no body for, their mangled names) or None when the log names none or a prototype is not
    found."""
    mangled = _MISSING.findall(log)
    if not mangled:
        return None
    stubs = []
    for m in dict.fromkeys(mangled):
        name = m.split("(", 1)[0]
        protos = re.findall(rf"(?m)^[ \t]*((?:\w+[ \t]+)*?\w+(?:\[\d*\])?)[ \t]+{re.escape(name)}[ \t]*\(([^)]*)\)[ \t]*;",
                            text)
        if not protos:
            return None
        for ret, params in protos:
            ret = ret.strip()
            body = "" if ret.split()[-1] == "void" else f" {ret.split()[-1]} _glp_r; return _glp_r;"
            stubs.append(f"{ret} {name}({params}) {{{body} }}")
    return text + "\n" + " ".join(stubs), set(mangled)


def dont_inline(binary: bytes, mangled: set) -> tuple[bytes, dict]:
    """The module with DontInline on the functions OpName calls ``mangled`` (glslang's
    "name(types;"), and their ids -> the GLSL names."""
    words = np.frombuffer(binary, dtype="<u4").copy()
    names, i = {}, 5
    while i < len(words):
        count, code = int(words[i]) >> 16, int(words[i]) & 0xFFFF
        if count == 0:
            break
        if code == _NAME:
            s = _string(words[i + 2:i + count])
            if s in mangled:
                names[int(words[i + 1])] = s.split("(", 1)[0]
        elif code == _OP_FUNCTION and int(words[i + 2]) in names:
            words[i + 3] |= _DONT_INLINE
        i += count
    return words.tobytes(), names
