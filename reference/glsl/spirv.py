"""A SPIR-V module read from its words: types, constants, decorations, global variables and
the functions' blocks, ready for ``execute``.

SPIR-V's binary format is a 5-word header and then instructions, each a word
``(word count << 16) | opcode`` followed by its operands; which operands are the result type
and result id comes from the grammar (``optable``). Nothing here parses GLSL: glslang did.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .optable import OPCODES

MAGIC = 0x07230203

# storage classes and decorations this model reads (SPIR-V spec, 3.7 and 3.20)
STORAGE = {0: "UniformConstant", 1: "Input", 2: "Uniform", 3: "Output", 4: "Workgroup", 5: "CrossWorkgroup",
           6: "Private", 7: "Function", 8: "Generic", 9: "PushConstant", 10: "AtomicCounter", 11: "Image",
           12: "StorageBuffer"}
DECORATION_BUILTIN, DECORATION_FLAT, DECORATION_NOPERSPECTIVE, DECORATION_LOCATION = 11, 14, 13, 30
DECORATION_INVARIANT = 18
DECORATION_BLOCK = 2
BUILTINS = {0: "Position", 1: "PointSize", 3: "ClipDistance", 4: "CullDistance", 5: "VertexId",
            6: "InstanceId", 7: "PrimitiveId", 8: "InvocationId", 9: "Layer", 10: "ViewportIndex",
            15: "FragCoord", 16: "PointCoord", 17: "FrontFacing", 18: "SampleId", 19: "SamplePosition",
            20: "SampleMask", 22: "FragDepth", 23: "HelperInvocation", 42: "VertexIndex", 43: "InstanceIndex",
            4424: "BaseVertex", 4425: "BaseInstance", 4426: "DrawIndex"}
# the GLSL names of those built-ins, for messages
GLSL_BUILTINS = {"Position": "gl_Position", "PointSize": "gl_PointSize", "ClipDistance": "gl_ClipDistance",
                 "CullDistance": "gl_CullDistance", "VertexId": "gl_VertexID", "InstanceId": "gl_InstanceID",
                 "PrimitiveId": "gl_PrimitiveID", "InvocationId": "gl_InvocationID", "Layer": "gl_Layer",
                 "ViewportIndex": "gl_ViewportIndex", "FragCoord": "gl_FragCoord", "PointCoord": "gl_PointCoord",
                 "FrontFacing": "gl_FrontFacing", "SampleId": "gl_SampleID", "SamplePosition": "gl_SamplePosition",
                 "SampleMask": "gl_SampleMask", "FragDepth": "gl_FragDepth",
                 "HelperInvocation": "gl_HelperInvocation", "VertexIndex": "gl_VertexID",
                 "InstanceIndex": "gl_InstanceID", "BaseVertex": "gl_BaseVertex",
                 "BaseInstance": "gl_BaseInstance", "DrawIndex": "gl_DrawID"}


@dataclass(frozen=True)
class Type:
    """kind: void bool int float vector matrix array struct pointer function image sampled_image
    sampler; ``of``: element/column/member/pointee type ids; ``n``: vector size, column count or
    array length; ``width``/``signed`` for int and float; ``storage`` for pointers."""

    kind: str
    of: tuple = ()
    n: int = 0
    width: int = 32
    signed: bool = True
    storage: str = ""
    dim: int = 0


@dataclass
class Instruction:
    op: str
    type_id: int | None
    result: int | None
    operands: tuple
    line: int | None          # physical line of the resolved source (OpLine), None if unknown


@dataclass
class Block:
    label: int
    body: list = field(default_factory=list)        # Instructions, OpPhi first
    merge: tuple | None = None                       # ("selection", merge) | ("loop", merge, continue)
    terminator: Instruction | None = None


@dataclass
class Function:
    id: int
    blocks: dict                                     # label -> Block, in module order
    entry: int
    params: list


@dataclass
class Module:
    types: dict = field(default_factory=dict)
    constants: dict = field(default_factory=dict)   # id -> (type id, raw words, composite ids or ("op", ins))
    names: dict = field(default_factory=dict)
    member_names: dict = field(default_factory=dict)
    decorations: dict = field(default_factory=dict)   # id -> {decoration: operands}
    member_decorations: dict = field(default_factory=dict)   # (id, member) -> {decoration: operands}
    variables: dict = field(default_factory=dict)     # id -> (pointer type id, storage)
    functions: dict = field(default_factory=dict)
    entry: int | None = None
    stage: str = ""
    interface: tuple = ()
    ext_glsl: int | None = None
    ext_sets: dict = field(default_factory=dict)
    strings: dict = field(default_factory=dict)
    line_of: dict = field(default_factory=dict)       # id -> physical line where it was defined
    param_types: dict = field(default_factory=dict)   # function parameter id -> its type id
    initializers: dict = field(default_factory=dict)  # global variable id -> its initializer's id
    folded: dict | None = None                        # id -> value Mesa folds it to (execute.fold)
    no_body: dict = field(default_factory=dict)       # function id -> name: declared, never defined
    pow_forms: dict = field(default_factory=dict)     # Pow result id -> NIR's rewrite (algebraic.pow_forms)
    machine_static: dict = field(default_factory=dict)   # execute.Machine's analyses of the folded module

    def name(self, i: int) -> str:
        return self.names.get(i, f"%{i}")

    def builtin(self, var: int, member: int | None = None) -> str | None:
        d = self.decorations.get(var, {}) if member is None else self.member_decorations.get((var, member), {})
        b = d.get(DECORATION_BUILTIN)
        return BUILTINS.get(b[0], f"BuiltIn{b[0]}") if b else None

    def glsl_builtin(self, var: int, member: int | None = None) -> str | None:
        """The GLSL name of a built-in variable (gl_PrimitiveID), for messages."""
        b = self.builtin(var, member)
        return None if b is None else GLSL_BUILTINS.get(b, f"the SPIR-V built-in {b}")

    def first_use_line(self, var: int) -> int | None:
        """The line of the first instruction that reads or writes ``var`` (a variable has no
        OpLine of its own in glslang's output)."""
        line = self.line_of.get(var)
        if line is not None:
            return line
        for f in self.functions.values():
            for b in f.blocks.values():
                for ins in b.body:
                    if var in ins.operands and ins.line is not None:
                        return ins.line
        return None

    def pointee(self, ptr_type: int) -> int:
        return self.types[ptr_type].of[0]


def _string(words, i: int) -> tuple[str, int]:
    """A literal string from word i: UTF-8, NUL-terminated, padded to whole words."""
    raw = bytearray()
    while True:
        w = int(words[i])
        i += 1
        b = w.to_bytes(4, "little")
        if 0 in b:
            raw += b[:b.index(0)]
            return raw.decode("utf-8", "replace"), i
        raw += b


def parse(binary: bytes) -> Module:
    words = np.frombuffer(binary, dtype="<u4")
    if len(words) < 5 or int(words[0]) != MAGIC:
        raise ValueError("not a SPIR-V module (bad magic number)")
    m = Module()
    fn: Function | None = None
    block: Block | None = None
    line = None
    i = 5
    n_words = len(words)
    while i < n_words:
        head = int(words[i])
        count, code = head >> 16, head & 0xFFFF
        if count == 0:
            raise ValueError(f"malformed SPIR-V: zero-length instruction at word {i}")
        ops = [int(w) for w in words[i + 1:i + count]]
        i += count
        name, has_type, has_result = OPCODES.get(code, (f"opcode {code}", 0, 0))
        type_id = ops[0] if has_type else None
        result = ops[has_type] if has_result else None
        rest = tuple(ops[has_type + has_result:])
        if name == "Line":
            line = rest[1]
            continue
        if name == "NoLine":
            line = None
            continue
        if result is not None and line is not None:
            m.line_of[result] = line
        if name == "Name":
            m.names[ops[0]] = _string(words, i - count + 2)[0]
        elif name == "MemberName":
            m.member_names[(ops[0], ops[1])] = _string(words, i - count + 3)[0]
        elif name == "String":
            m.strings[result] = _string(words, i - count + 2)[0]
        elif name == "ExtInstImport":
            s = _string(words, i - count + 2)[0]
            m.ext_sets[result] = s
            if s == "GLSL.std.450":
                m.ext_glsl = result
        elif name == "EntryPoint":
            model = ops[0]
            m.stage = {0: "vertex", 4: "fragment"}.get(model, f"execution model {model}")
            m.entry = ops[1]
            _, j = _string(words, i - count + 3)
            m.interface = tuple(int(w) for w in words[j:i])
        elif name == "Decorate":
            m.decorations.setdefault(ops[0], {})[ops[1]] = tuple(ops[2:])
        elif name == "MemberDecorate":
            m.member_decorations.setdefault((ops[0], ops[1]), {})[ops[2]] = tuple(ops[3:])
        elif name.startswith("Type"):
            m.types[result] = _type(name, rest, m)
        elif name in ("Constant", "SpecConstant"):
            m.constants[result] = (type_id, rest)
        elif name in ("ConstantTrue", "SpecConstantTrue"):
            m.constants[result] = (type_id, True)
        elif name in ("ConstantFalse", "SpecConstantFalse"):
            m.constants[result] = (type_id, False)
        elif name in ("ConstantComposite", "SpecConstantComposite"):
            m.constants[result] = (type_id, ("composite",) + rest)
        elif name == "SpecConstantOp":
            # glslang's operation on the specialization constants that stand for the shader's
            # float literals (compile.py, constfold), such as a component of a vec4(bvec3, 1.0)
            op_name = OPCODES.get(rest[0], (f"opcode {rest[0]}", 0, 0))[0]
            m.constants[result] = (type_id, ("op", Instruction(op_name, type_id, result, tuple(rest[1:]), line)))
        elif name in ("ConstantNull", "Undef") and fn is None:
            m.constants[result] = (type_id, None)
        elif name == "Variable" and fn is None:
            m.variables[result] = (type_id, STORAGE.get(rest[0], str(rest[0])))
            if len(rest) > 1:       # `uniform int u = 1;`: GL's value until the program sets one
                m.initializers[result] = rest[1]
        elif name == "Function":
            fn = Function(result, {}, 0, [])
        elif name == "FunctionParameter":
            fn.params.append(result)
            m.param_types[result] = type_id
        elif name == "FunctionEnd":
            m.functions[fn.id] = fn
            fn = block = None
        elif name == "Label":
            block = Block(result)
            if not fn.blocks:
                fn.entry = result
            fn.blocks[result] = block
        elif fn is not None and block is not None:
            ins = Instruction(name, type_id, result, rest, line)
            if name == "SelectionMerge":
                block.merge = ("selection", rest[0])
            elif name == "LoopMerge":
                block.merge = ("loop", rest[0], rest[1])
            elif name in ("Branch", "BranchConditional", "Switch", "Return", "ReturnValue", "Kill",
                          "TerminateInvocation", "Unreachable"):
                block.terminator = ins
            else:
                block.body.append(ins)
        # anything else outside a function (Capability, MemoryModel, Source, ...) says nothing
        # the model needs
    return m


def _type(name: str, rest: tuple, m: Module) -> Type:
    if name == "TypeVoid":
        return Type("void")
    if name == "TypeBool":
        return Type("bool")
    if name == "TypeInt":
        return Type("int", width=rest[0], signed=bool(rest[1]))
    if name == "TypeFloat":
        return Type("float", width=rest[0])
    if name == "TypeVector":
        return Type("vector", (rest[0],), rest[1])
    if name == "TypeMatrix":
        return Type("matrix", (rest[0],), rest[1])
    if name == "TypeArray":
        length_type, words = m.constants[rest[1]]
        return Type("array", (rest[0],), words[0])
    if name == "TypeStruct":
        return Type("struct", tuple(rest), len(rest))
    if name == "TypePointer":
        return Type("pointer", (rest[1],), storage=STORAGE.get(rest[0], str(rest[0])))
    if name == "TypeFunction":
        return Type("function", tuple(rest))
    if name == "TypeImage":
        return Type("image", (rest[0],), dim=rest[1])
    if name == "TypeSampledImage":
        return Type("sampled_image", (rest[0],))
    if name == "TypeSampler":
        return Type("sampler")
    return Type(name[4:].lower() or name)


def type_name(m: Module, tid: int, members: bool = False) -> str:
    """A SPIR-V type as GLSL spells it (vec3, ivec2, mat4, float[8], the struct's name; with
    ``members``, a struct's member types too, as interface matching compares them)."""
    t = m.types[tid]
    if t.kind == "float":
        return "float"
    if t.kind == "int":
        return "int" if t.signed else "uint"
    if t.kind == "bool":
        return "bool"
    if t.kind == "vector":
        e = m.types[t.of[0]]
        prefix = {"float": "", "bool": "b"}.get(e.kind, "i" if e.signed else "u")
        return f"{prefix}vec{t.n}"
    if t.kind == "matrix":
        rows = m.types[t.of[0]].n
        return f"mat{t.n}" if rows == t.n else f"mat{t.n}x{rows}"
    if t.kind == "array":
        return f"{type_name(m, t.of[0], members)}[{t.n}]"
    if t.kind == "struct":
        name = m.names.get(tid, "struct")
        return f"{name} {{{', '.join(type_name(m, k, True) for k in t.of)}}}" if members else name
    return t.kind
