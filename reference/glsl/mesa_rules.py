"""Compile errors of Mesa's GLSL front end that glslang 12 does not raise.

The CPU model compiles the user's GLSL with glslang, which lets a few shaders through that the
GL driver (Mesa 22.3) refuses. Where a GL context is at hand, glpipe.gl.validate has the
driver's own verdict; without one, these checks give the same verdict for the rules below,
with Mesa's wording. Each runs on glslang's preprocessed text (``glslangValidator -E``: macros
expanded, comments gone, one output line per input line), token by token, and one on glslang's
AST (``-i``); none is a GLSL parser. Each follows the Mesa source named beside it:

* a precision qualifier before another qualifier (``highp in vec3 v;``) below GLSL 4.20
  without GL_ARB_shading_language_420pack: "precision qualifiers must come last"
  (glsl_parser.yy, ``precision_qualifier type_qualifier`` and ``... parameter_qualifier``);
* a function prototype inside a function body: "declaration of function `g' not allowed
  within function body" (ast_to_hir.cpp, ast_function::hir);
* ``#extension`` after the first declaration: "#extension directive is not allowed in the
  middle of a shader" (glsl_parser.yy, ``external_declaration_list extension_statement``);
* a reserved word as a name: "illegal use of reserved word `X'", or for a word that is a
  keyword at the shader's version and that glslang takes as a name (``packed``,
  ``row_major``), "syntax error, unexpected PACKED_TOK" (glsl_lexer.ll's KEYWORD table);
* a call that only a built-in matches while the shader declares a function of that name: on
  desktop GLSL a user signature hides every built-in of its name (ast_function.cpp,
  match_function_by_name: ``allow_builtins = state->es_shader || !f->has_user_signature()``):
  "no matching function for call to `sin'";
* ``#pragma STDGL invariant(all)`` in a fragment shader from GLSL 1.20: "pragma
  `invariant(all)' cannot be used in a fragment shader." (glsl_parser.yy, pragma_statement).
"""
from __future__ import annotations

import re

_TOKEN = re.compile(r"[A-Za-z_]\w*|\d+\.?\d*(?:[eE][+-]?\d+)?[A-Za-z]*|\.\d+(?:[eE][+-]?\d+)?[A-Za-z]*|\S")
_PRECISION = {"lowp", "mediump", "highp"}
_QUALIFIERS = {"const", "in", "out", "inout", "uniform", "attribute", "varying", "centroid", "invariant", "flat",
               "smooth", "noperspective", "layout", "sample", "patch", "precise", "buffer", "shared", "coherent",
               "volatile", "restrict", "readonly", "writeonly", "subroutine"}
_BASIC_TYPES = {"void", "bool", "int", "uint", "float", "double"} | {
    f"{p}vec{n}" for p in ("", "b", "i", "u", "d") for n in (2, 3, 4)} | {
    f"{p}mat{c}{r}" for p in ("", "d") for c in ("2", "3", "4") for r in ("", "x2", "x3", "x4")}

# word -> (reserved from, a keyword from (0: never), extensions that make it a keyword, the
# token Mesa's parser names): desktop GLSL's columns of glsl_lexer.ll. Words glslang refuses
# as names by itself are here too; the check only sees a shader glslang took.
_R110 = ("asm class union enum typedef template this goto inline noinline public static extern external "
         "interface long short half fixed unsigned input output hvec2 hvec3 hvec4 fvec2 fvec3 fvec4 "
         "sampler3DRect sizeof cast namespace using").split()
_IMAGES = [f"{p}image{d}" for p in ("", "i", "u") for d in ("1D", "2D", "3D", "2DRect", "Cube", "Buffer", "1DArray",
                                                             "2DArray", "CubeArray", "2DMS", "2DMSArray")]
RESERVED = {w: (110, 0, (), None) for w in _R110}
RESERVED.update({w: (130, 0, (), None) for w in ("common", "partition", "active", "superp", "filter", "image1DShadow",
                                                 "image2DShadow", "image1DArrayShadow", "image2DArrayShadow")})
RESERVED.update({w: (130, 420, ("GL_ARB_shader_image_load_store",), None) for w in _IMAGES})
RESERVED.update({
    "packed": (110, 140, ("GL_ARB_uniform_buffer_object",), "PACKED_TOK"),
    "row_major": (130, 140, ("GL_ARB_uniform_buffer_object",), "ROW_MAJOR"),
    "switch": (110, 130, (), "SWITCH"), "default": (110, 130, (), "DEFAULT"),
    "volatile": (110, 420, ("GL_ARB_shader_image_load_store", "GL_ARB_shader_storage_buffer_object"), "VOLATILE"),
    "resource": (420, 0, (), None),
    "sample": (400, 400, ("GL_ARB_gpu_shader5",), "SAMPLE"),
    "subroutine": (400, 400, ("GL_ARB_shader_subroutine",), "SUBROUTINE"),
    "precise": (400, 400, ("GL_ARB_gpu_shader5",), "PRECISE"),
})
for _w in ("dvec2", "dvec3", "dvec4", "dmat2", "dmat3", "dmat4") + tuple(
        f"dmat{c}x{r}" for c in "234" for r in "234"):
    RESERVED[_w] = (110, 400, ("GL_ARB_gpu_shader_fp64",), "BASIC_TYPE_TOK")

# GLSL's built-in functions (4.60 section 8, and the deprecated texture lookups): a shader
# declaring one of these names is the only one the hidden-built-in rule can apply to
BUILTIN_FUNCTIONS = set("""
radians degrees sin cos tan asin acos atan sinh cosh tanh asinh acosh atanh pow exp log exp2 log2 sqrt
inversesqrt abs sign floor trunc round roundEven ceil fract mod modf min max clamp mix step smoothstep isnan
isinf floatBitsToInt floatBitsToUint intBitsToFloat uintBitsToFloat fma frexp ldexp packUnorm2x16
packSnorm2x16 packUnorm4x8 packSnorm4x8 unpackUnorm2x16 unpackSnorm2x16 unpackUnorm4x8 unpackSnorm4x8
packHalf2x16 unpackHalf2x16 packDouble2x32 unpackDouble2x32 length distance dot cross normalize ftransform
faceforward reflect refract matrixCompMult outerProduct transpose determinant inverse lessThan
lessThanEqual greaterThan greaterThanEqual equal notEqual any all not uaddCarry usubBorrow umulExtended
imulExtended bitfieldExtract bitfieldInsert bitfieldReverse bitCount findLSB findMSB textureSize
textureQueryLod textureQueryLevels textureSamples texture textureProj textureLod textureOffset texelFetch
texelFetchOffset textureProjOffset textureLodOffset textureProjLod textureProjLodOffset textureGrad
textureGradOffset textureProjGrad textureProjGradOffset textureGather textureGatherOffset
textureGatherOffsets texture1D texture1DProj texture1DLod texture1DProjLod texture2D texture2DProj
texture2DLod texture2DProjLod texture3D texture3DProj texture3DLod texture3DProjLod textureCube
textureCubeLod shadow1D shadow2D shadow1DProj shadow2DProj shadow1DLod shadow2DLod shadow1DProjLod
shadow2DProjLod dFdx dFdy dFdxFine dFdyFine dFdxCoarse dFdyCoarse fwidth fwidthFine fwidthCoarse
interpolateAtCentroid interpolateAtSample interpolateAtOffset noise1 noise2 noise3 noise4 EmitVertex
EndPrimitive EmitStreamVertex EndStreamPrimitive barrier memoryBarrier groupMemoryBarrier
""".split())
_COMMENT = re.compile(r"//[^\n]*|/\*.*?\*/", re.S)
_TRIGGERS = re.compile(
    r"\b(?:lowp|mediump|highp|invariant|" + "|".join(sorted(RESERVED, key=len, reverse=True)) + r")\b"
    r"|#\s*extension"
    r"|\b(?:" + "|".join(sorted(_BASIC_TYPES, key=len, reverse=True)) + r")\s+\w+\s*\([^;{}()]*\)\s*;"
    r"|\b(?!return\b|else\b)\w+\s+(?:" + "|".join(sorted(BUILTIN_FUNCTIONS, key=len, reverse=True)) + r")\s*\(")


def may_apply(text: str) -> bool:
    """Whether any rule here can apply to glslang's input ``text`` (comments aside): the checks
    need glslang's preprocessed text, a second glslang run (about as long as the compile), made
    only then. A word or a prototype that an inactive #if block or a macro hides only costs that run."""
    return _TRIGGERS.search(_COMMENT.sub(" ", text)) is not None


_EXTENSION = re.compile(r"^\s*#\s*extension\s+(\w+)\s*:\s*(\w+)")
_VERSION = re.compile(r"^\s*#\s*version\s+(\d+)")
_INVARIANT_ALL = re.compile(r"^\s*#\s*pragma\s+STDGL\s*invariant\s*\(\s*all\s*\)")
_AST_CALL = re.compile(r"^\d+:(\d+)\s+Function Call: (\w+)\(", re.M)
_AST_DEF = re.compile(r"^\d+:(\d+)\s+Function Definition: (\w+)\(", re.M)


def _tokens(rows):
    """(physical line, token) of the code, and the preprocessor rows by line."""
    out, directives = [], {}
    for k, row in enumerate(rows, start=1):
        if row.lstrip().startswith("#"):
            directives[k] = row
            continue
        out.extend((k, t) for t in _TOKEN.findall(row))
    return out, directives


def check(preprocessed: str, ast: str, stage: str) -> list[tuple[int, str]]:
    """Mesa's errors for glslang's preprocessed text (physical lines as glslang numbered them)
    and glslang's AST dump: [(physical line, message)], in line order."""
    rows = preprocessed.split("\n")
    toks, directives = _tokens(rows)
    version = next((int(m.group(1)) for r in directives.values() if (m := _VERSION.match(r))), 110)
    enabled = {m.group(1) for r in directives.values() if (m := _EXTENSION.match(r)) and m.group(2) != "disable"}
    errors: list[tuple[int, str]] = []

    # #extension after the first declaration; #pragma STDGL invariant(all) in a fragment shader
    first_code = toks[0][0] if toks else None
    for line, row in sorted(directives.items()):
        if _EXTENSION.match(row) and first_code is not None and line > first_code:
            errors.append((line, "#extension directive is not allowed in the middle of a shader"))
        if stage == "fragment" and version >= 120 and _INVARIANT_ALL.match(row):
            errors.append((line, "pragma `invariant(all)' cannot be used in a fragment shader."))

    structs = {toks[i + 1][1] for i in range(len(toks) - 1) if toks[i][1] == "struct"}
    types = _BASIC_TYPES | structs | {t for t in RESERVED if t.startswith(("sampler", "image"))}
    pack420 = version >= 420 or "GL_ARB_shading_language_420pack" in enabled
    depth = 0
    start = True            # the token starts a statement (after ; { } or at the top)
    for i, (line, t) in enumerate(toks):
        nxt = toks[i + 1][1] if i + 1 < len(toks) else ""
        if t in _PRECISION and not pack420 and nxt in _QUALIFIERS and (i == 0 or toks[i - 1][1] != "precision"):
            errors.append((line, "precision qualifiers must come last"))
        if t in RESERVED:
            reserved, keyword, exts, token = RESERVED[t]
            if (keyword and version >= keyword) or enabled.intersection(exts):
                if token is not None and _used_as_name(toks, i):
                    errors.append((line, f"syntax error, unexpected {token}"))
            elif version >= reserved:
                errors.append((line, f"illegal use of reserved word `{t}'"))
        if depth > 0 and start and t in types and _is_prototype(toks, i):
            errors.append((line, f"declaration of function `{toks[i + 1][1]}' not allowed within function body"))
        if t == "{":
            depth += 1
        elif t == "}":
            depth = max(0, depth - 1)
        start = t in (";", "{", "}") or (start and t in _QUALIFIERS | _PRECISION)

    errors.extend(_hidden_builtins(toks, ast))
    return sorted(set(errors))


def _used_as_name(toks, i) -> bool:
    """A keyword glslang took as a name: a declaration's name or an operand, not a qualifier."""
    prev = toks[i - 1][1] if i else ""
    nxt = toks[i + 1][1] if i + 1 < len(toks) else ""
    return prev not in ("(", ",", "layout") and nxt in (";", "=", ",", ")", "[", "+", "-", "*", "/", ".")


def _is_prototype(toks, i) -> bool:
    """toks[i] a type, then a name, then a parenthesised list, then ``;``."""
    if i + 2 >= len(toks) or not re.match(r"[A-Za-z_]\w*$", toks[i + 1][1]) or toks[i + 2][1] != "(":
        return False
    return _followed_by(toks, i + 2, ";")


def _matching(toks, k, stop=()) -> int | None:
    """The index of the ``)`` matching the ``(`` at toks[k]; None when a token of ``stop`` or the
    end comes first."""
    level = 0
    for j in range(k, len(toks)):
        t = toks[j][1]
        if t == "(":
            level += 1
        elif t == ")":
            level -= 1
            if level == 0:
                return j
        elif t in stop:
            return None
    return None


def _followed_by(toks, k, what: str) -> bool:
    """toks[k] is ``(``: its matching ``)`` comes before any ``;``, ``{`` or ``}`` and is
    followed by ``what``."""
    j = _matching(toks, k, (";", "{", "}"))
    return j is not None and j + 1 < len(toks) and toks[j + 1][1] == what


def _hidden_builtins(toks, ast: str) -> list[tuple[int, str]]:
    """Calls of a name the shader declares as a function that glslang resolved to a built-in:
    per line, more calls ``name(`` in the text than user-function calls in glslang's AST."""
    declared = {}       # name -> the first line declaring it (definition or prototype)
    for i, (line, t) in enumerate(toks):
        if i and toks[i - 1][1] in _BASIC_TYPES | {"void"} and i + 1 < len(toks) and toks[i + 1][1] == "(" \
                and (i < 2 or toks[i - 2][1] in (";", "{", "}") or toks[i - 2][1] in _QUALIFIERS | _PRECISION):
            if _is_prototype(toks, i - 1) or _opens_body(toks, i + 1):
                declared.setdefault(t, line)
    if not declared:
        return []
    ast_lines: dict = {}        # name -> lines of glslang's user-function calls (a multiset)
    for m in _AST_CALL.finditer(ast):
        ast_lines.setdefault(m.group(2), []).append(int(m.group(1)))
    out = []
    for i, (line, t) in enumerate(toks):
        if t in declared and line >= declared[t] and i + 1 < len(toks) and toks[i + 1][1] == "(":
            prev = toks[i - 1][1] if i else ""
            if prev in _BASIC_TYPES | {"void", "."} or (prev and re.match(r"[A-Za-z_]\w*$", prev) and prev != "return"):
                continue        # a declaration, a field, a method
            # glslang dates a call by a line of its span (its closing parenthesis', for one
            # written over several lines)
            end = _closing_line(toks, i + 1)
            seen = ast_lines.get(t, [])
            hit = next((k for k, ln in enumerate(seen) if line <= ln <= end), None)
            if hit is None:
                out.append((line, f"no matching function for call to `{t}' (the shader's own {t}() hides every "
                                  f"built-in {t}, as desktop GLSL says)"))
            else:
                seen.pop(hit)
    return out


def _closing_line(toks, k) -> int:
    """The line of the ``)`` matching the ``(`` at toks[k]."""
    j = _matching(toks, k)
    return toks[j if j is not None else -1][0]


def _opens_body(toks, k) -> bool:
    """toks[k] is ``(``: its matching ``)`` is followed by ``{``."""
    return _followed_by(toks, k, "{")
