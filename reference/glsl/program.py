"""The CPU model of one draw's program: glpipe's vertex and fragment shaders (or the user's, from
the shader directory in use) compiled by ``compile`` and run by ``execute``, as the
reference's programmable stages. The fixed-function stages around them (vertex fetch,
clipping, set-up, rasterization, interpolation, depth test, output) stay the reference's own.

Interface, as the GL path binds it (glpipe.gl.renderer): attributes by name (a_position,
a_normal; a_texcoord, a_tangent_s, a_tangent_t when the object has textures; any other, or
one with no buffer bound, reads GL's default (0, 0, 0, 1)); uniforms by name with the values
``glpipe.gl.programs.uniform_values`` gives the GL program (one glpipe does not set is 0, as
in GL); varyings matched by name, interpolated as the fragment shader declares them
(``flat`` or ``smooth``); the fragment colour is the output at location 0.
"""
from __future__ import annotations

import re

import numpy as np

from glpipe.errors import ShaderError
from glpipe.gl.programs import alpha_defines, program_defines, program_files, light_defines, uniform_values
from glpipe.gl.shaders import load_shader

from ..interpolate import evaluate_perspective, interpolate, perspective_planes
from ..shade import VertexOutputs
from ..texture import needs_quads, sample_image, sample_mipmapped
from . import spirv
from .compile import compile_stage
from .execute import F32, Machine, _get, _set, zero

_DEFAULT_ATTRIBUTE = np.array([0, 0, 0, 1], F32)
W_CLIP = " w_clip"          # the hidden column beside noperspective varyings (no GLSL name has a space)


class Stage:
    def __init__(self, source, stage: str, optimise: bool = True):
        module, lines = compile_stage(source, stage, optimise)
        self.module, self.lines = module, lines
        # a Machine holds one run's state: a fresh one per run keeps renders in threads apart
        self.discards = Machine(module, lines, str(source.files[0]), calls=not optimise).discards
        # dFdx/dFdy/fwidth: the fragment stage then runs whole 2x2 quads (execute._ddx)
        self.derivatives = any(ins.op.startswith(("DPd", "Fwidth")) for f in module.functions.values()
                               for b in f.blocks.values() for ins in b.body)
        # texture(), textureLod(), textureGrad(): with a mipmapped texture the fragment stage runs
        # whole quads too (texture.sample_mipmapped derives the level from the quad's lanes)
        self.samples_levels = any(ins.op in ("ImageSampleImplicitLod", "ImageSampleProjImplicitLod",
                                             "ImageSampleExplicitLod")
                                for f in module.functions.values() for b in f.blocks.values() for ins in b.body)
        self.file = source.files[0]
        self.vars = {}          # (storage, name or builtin) -> variable id
        for vid, (ptype, storage) in module.variables.items():
            key = module.builtin(vid) or module.name(vid)
            self.vars[(storage, key)] = vid

    def run(self, inputs, uniforms, samplers, n, machine=Machine, unread_outputs=frozenset()):
        """machine: the executor class (``intervals.IntervalMachine`` for conformance mode).
        unread_outputs: see ``execute.Machine.run``."""
        machine = machine(self.module, self.lines, str(self.file))
        if unread_outputs:
            return machine.run(inputs, uniforms, samplers, n, unread_outputs), machine.killed
        return machine.run(inputs, uniforms, samplers, n), machine.killed

    def type_of(self, vid):
        return self.module.pointee(self.module.variables[vid][0])

    def uniforms(self, values: dict) -> dict:
        out = {}
        m = self.module
        for vid, (ptype, storage) in m.variables.items():
            if storage not in ("UniformConstant", "Uniform"):
                continue
            name = m.name(vid)
            tid = m.pointee(ptype)
            if m.types[tid].kind in ("sampled_image", "image", "sampler"):
                continue
            if name in values:
                out[vid] = _convert(m, tid, values[name], name, self.file)
        return out

    def samplers(self, values: dict, slots, quad_lanes: int | None = None) -> dict:
        """The sampler of each sampler uniform; quad_lanes: see ``Sampler``."""
        out = {}
        m = self.module
        by_unit = {s.slot: s for s in slots if s.kind == 0}
        for vid, (ptype, storage) in m.variables.items():
            if storage == "UniformConstant" and m.types[m.pointee(ptype)].kind in ("sampled_image", "image"):
                unit = int(values.get(m.name(vid), 0))
                slot = by_unit.get(unit)
                out[vid] = None if slot is None else Sampler(slot.texture, quad_lanes)
        return out


class Sampler:
    """texture() on a unit glpipe binds: the reference's exact sampler (reference.texture)."""

    def __init__(self, tex, quad_lanes: int | None = None):
        """quad_lanes: in the fragment stage run as whole 2x2 quads (``quad_lanes``), the number
        of lanes, whose texture() of a texture with a level of detail (``lod``) derives it per
        quad as llvmpipe does (reference.texture.sample_mipmapped); None elsewhere."""
        self.tex = tex
        self.lod = tex.mipmapped or tex.single_filter is None
        self.quad_lanes = quad_lanes
        h, w = tex.image.shape[:2]
        self.size = (w, h)
        # mirror is folded by the shader and then looked up clamped (as glpipe sets the GL texture)
        self.wrap = "clamp" if tex.wrap == "mirror" else tex.wrap

    def __call__(self, coords):
        if self.lod:
            return self._with_lod(coords)
        u = np.ascontiguousarray(coords[:2].T, F32)
        # (4, n) row-major: the shader's arithmetic on a texel's components reads whole rows
        return np.ascontiguousarray(sample_image(self.tex.image, u, self.tex.single_filter, self.wrap).T)

    def explicit(self, coords, lod=None, bias=None, grad=None):
        """textureLod (lod), texture with a bias, textureGrad (grad: d/dx, d/dy, each (2, lanes))
        on a texture with a level of detail (reference.texture.explicit_level_of_detail). The
        level of detail is then per pixel (measured: llvmpipe's pixels equal the model's with
        each lane's own lod, bias or gradients, not its quad's top-left lane's); a bias adds to
        the quad's implicit level of detail."""
        tex = self.tex
        if self.quad_lanes is None:
            raise ShaderError(f"texture {tex.source!r}: a lookup with an explicit level of detail, bias or "
                              "gradients on a mipmapped texture is modelled in the fragment stage only")
        n = self.quad_lanes
        u = np.ascontiguousarray(np.broadcast_to(np.asarray(coords[:2], F32), (2, n)).T, F32)

        def lanes(v, comps=1):
            v = np.broadcast_to(np.asarray(v, F32), (comps, n) if comps > 1 else (n,))
            return np.ascontiguousarray(v.T if comps > 1 else v)
        quad = None
        if bias is not None:
            by_quad = u.reshape(-1, 4, 2)               # quad_lanes' order: TL, TR, BL, BR
            quad = [np.repeat(by_quad[:, k], 4, axis=0) for k in range(3)]
        return sample_mipmapped(tex, u, quad, self.wrap, lod=None if lod is None else lanes(lod),
                                bias=None if bias is None else lanes(bias),
                                grad=None if grad is None else (lanes(np.asarray(grad[0])[:2], 2),
                                                                lanes(np.asarray(grad[1])[:2], 2))).T

    def _with_lod(self, coords):
        tex = self.tex
        if self.quad_lanes is None:
            raise ShaderError(f"texture {tex.source!r}: min_filter {tex.min_filter!r} needs a level of detail, "
                              "which the CPU model derives only in the fragment stage (a vertex shader's "
                              "texture() has no derivatives)")
        n = self.quad_lanes
        u = np.ascontiguousarray(np.broadcast_to(np.asarray(coords[:2], F32), (2, n)).T, F32)
        lanes = u.reshape(-1, 4, 2)                 # quad_lanes' order: TL, TR, BL, BR
        quad = [np.repeat(lanes[:, k], 4, axis=0) for k in range(3)]
        return sample_mipmapped(tex, u, quad, self.wrap).T

    def fetch(self, coords, lod):
        """texelFetch at integer texel coordinates (2, n): glpipe's textures have one level, and
        a texel outside the image or a lod other than 0 reads as (0, 0, 0, 0), as llvmpipe's
        fetch does for out-of-bounds texels (GLSL leaves them undefined)."""
        w, h = self.size
        x = np.asarray(coords[0]).astype(np.int64)
        y = np.asarray(coords[1]).astype(np.int64)
        x, y = np.broadcast_arrays(x, y)
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        if lod is not None:
            inside = inside & (np.asarray(lod) == 0)
        t = self.tex.image[np.where(inside, y, 0), np.where(inside, x, 0)].astype(F32)
        return np.where(inside[:, None], t, F32(0)).T


def attribute_inputs(stage, data, n) -> dict:
    """The vertex stage's inputs for ``n`` vertices: ``data`` maps an attribute's name to its (n, k)
    values (float, int or uint columns; a missing one, or missing components, read GL's default
    (0, 0, 0, 1)); gl_VertexID counts the vertices; any other built-in input is refused by name."""
    m = stage.module
    inputs = {}
    for vid, (ptype, storage) in m.variables.items():
        if storage != "Input":
            continue
        b = m.builtin(vid)
        if b in ("VertexId", "VertexIndex"):
            inputs[vid] = np.arange(n, dtype=np.int32)
            continue
        if b in ("InstanceId", "InstanceIndex"):
            inputs[vid] = np.zeros(1, np.int32)
            continue
        if b is not None:
            raise ShaderError(f"{stage.lines.where(m.first_use_line(vid))}: the built-in vertex input "
                              f"{m.glsl_builtin(vid)} is not supported by the reference's CPU model")
        t = m.types[m.pointee(ptype)]
        if t.kind not in ("vector", "float", "int"):
            raise ShaderError(f"{stage.lines.where(m.line_of.get(vid))}: vertex input {m.name(vid)}: "
                              f"a {t.kind} attribute is not supported by the reference's CPU model")
        e = m.types[t.of[0]] if t.kind == "vector" else t
        dt = F32 if e.kind == "float" else (np.int32 if e.signed else np.uint32)
        comps = t.n if t.kind == "vector" else 1
        src = data.get(m.name(vid))
        if src is None:
            col = _DEFAULT_ATTRIBUTE[:comps].astype(dt).reshape(comps, 1)
        else:
            src = np.asarray(src)
            if e.kind == "float":
                src = src.astype(F32)
            else:
                src = src.view(dt) if src.dtype.itemsize == 4 and src.dtype.kind in "iu" else src.astype(dt)
            col = np.empty((comps, n), dt)
            k = min(comps, src.shape[1])
            col[:k] = src[:, :k].T
            col[k:] = _DEFAULT_ATTRIBUTE[k:comps, None].astype(dt)
        inputs[vid] = col if t.kind == "vector" else col[0]
    return inputs

def _declared(source, lines, name) -> str:
    """file:line of the first line of the resolved source that declares interface variable
    ``name`` (an ``in`` or ``out`` declaration ending in it): where a link message points. A
    text search for a message's location only; the declaration's meaning comes from SPIR-V."""
    pattern = re.compile(rf"\b(in|out)\b[^;(){{}}]*\b{re.escape(name)}\s*(\[[^\]]*\])?\s*;")
    for k, text in enumerate(source.text.split("\n"), start=1):
        if pattern.search(text):
            return lines.where(k)
    return f"{source.files[0]}"


def _randomised(value, rng):
    """A uniform's or attribute's value (the executor's layout) with every float32 replaced by a
    random one of either sign (ints and bools kept)."""
    if isinstance(value, list):
        return [_randomised(v, rng) for v in value]
    a = np.asarray(value)
    if a.dtype != F32:
        return value
    r = rng.uniform(0.5, 2.0, a.shape) * rng.choice((-1.0, 1.0), a.shape)
    return r.astype(F32)


def _value_bytes(values: dict) -> tuple:
    """Inputs or uniforms (id -> array or nested lists of arrays) as a hashable key of their bits."""
    def walk(v):
        if isinstance(v, list):
            return tuple(walk(e) for e in v)
        a = np.asarray(v)
        return (a.dtype.str, a.shape, a.tobytes())
    return tuple((vid, walk(values[vid])) for vid in sorted(values))


def _float_components(uniforms) -> np.ndarray:
    """Every float32 component of the uniforms, as bits (one flat array, in a fixed order)."""
    out = []

    def walk(v):
        if isinstance(v, list):
            for e in v:
                walk(e)
        else:
            a = np.asarray(v)
            if a.dtype == F32:
                out.append(a.reshape(-1).view(np.uint32))
    for vid in sorted(uniforms):
        walk(uniforms[vid])
    return np.concatenate(out) if out else np.zeros(0, np.uint32)


def _convert(m, tid, value, name, file):
    """A uniform's value as glpipe sets it -> the executor's layout for SPIR-V type ``tid``."""
    t = m.types[tid]
    if t.kind == "float":
        return np.array([np.float32(np.asarray(value).reshape(-1)[0])], F32)
    if t.kind == "int":
        return np.array([int(np.asarray(value).reshape(-1)[0])], np.int32 if t.signed else np.uint32)
    if t.kind == "bool":
        return np.array([bool(np.asarray(value).reshape(-1)[0])])
    if t.kind == "vector":
        e = m.types[t.of[0]]
        dt = {"float": F32, "bool": bool}.get(e.kind, np.int32 if e.signed else np.uint32)
        return np.asarray(value).astype(dt).reshape(-1)[:t.n].reshape(t.n, 1)
    if t.kind == "matrix":
        rows = m.types[t.of[0]].n
        return np.asarray(value, F32).reshape(t.n, rows)[..., None].copy()
    if t.kind == "array":
        arr = np.asarray(value)
        elems = [_convert(m, t.of[0], arr[k], name, file) for k in range(min(t.n, len(arr)))]
        while len(elems) < t.n:
            elems.append(zero(m, t.of[0], 1))
        return elems
    raise ShaderError(f"{file}: uniform {name}: glpipe sets it, but its type ({t.kind}) is not the one "
                      "glpipe's shaders declare; declare it as in the shipped shaders")


class ProgramModel:
    """The CPU model of the program glpipe would build for an object."""

    def __init__(self, vs_source, fs_source, allow_no_output: bool = False, depth_used: bool = True,
                 clip_distances: bool = False):
        """allow_no_output: a fragment shader without a colour output is accepted (piglit's
        shader tests: one that only discards); ``fragment`` then refuses to colour a pixel.
        depth_used: the draw depth-tests (glpipe's do), so a gl_FragDepth the model cannot
        honour is refused rather than ignored. clip_distances: the caller clips by
        gl_ClipDistance (``vertex(..., clip_distances=...)``), so writing it is not refused."""
        self.sources = (vs_source, fs_source)      # the probe compiles them unoptimised
        self.vs = Stage(vs_source, "vertex")
        self.fs = Stage(fs_source, "fragment")
        self.discards = self.fs.discards
        fm = self.fs.module
        self.varyings = []      # (name, fs var id, vs var id, components, flat)
        self.int_varyings = {}  # name -> NumPy dtype of a flat int/uint varying
        # noperspective varyings: carried as value·w beside the clip w (the column W_CLIP),
        # clipped and interpolated perspective-correctly, then divided by the interpolated w: a
        # value linear in window space, on a clipped triangle too, as the GL specification says
        # (section 13.5.1: t adjusted to vary linearly in screen space; reference/clip.py). The
        # driver measures that t from NDC x or y instead, 0/0 on an edge along a plane clipped
        # earlier (draw_pipe_clip.c interp()): there it may give NaN where this gives the value.
        self.noperspective = set()
        # matrices, arrays, structs and interface blocks: carried as their leaves (each vector or
        # scalar a group of columns), matched as GLSL links them (blocks by block name)
        self.composites = []    # (name, fs var id, vs var id, fs type id, [(path, comps, int dtype, flat, linear)])
        self._composite_linear = False
        for vid, (ptype, storage) in fm.variables.items():
            if storage != "Input" or fm.builtin(vid):
                continue
            tid = fm.pointee(ptype)
            if fm.types[tid].kind in ("matrix", "array", "struct"):
                self.composites.append(self._composite(vid, tid, vs_source, fs_source))
        for vid, (ptype, storage) in fm.variables.items():
            if storage != "Input" or fm.builtin(vid):
                continue
            if fm.types[fm.pointee(ptype)].kind in ("matrix", "array", "struct"):
                continue
            name = fm.name(vid)
            vs_vid = self.vs.vars.get(("Output", name))
            if vs_vid is None:
                raise ShaderError(f"{fs_source.files[0]}: input {name} is not written by the vertex shader "
                                  f"{vs_source.files[0]} (the GL link would fail); declare `out ... {name}` there")
            self._check_link(name, vid, vs_vid)
            t = fm.types[fm.pointee(ptype)]
            e = fm.types[t.of[0]] if t.kind == "vector" else t
            comps = t.n if t.kind == "vector" else 0
            deco = fm.decorations.get(vid, {})
            if e.kind == "int" and spirv.DECORATION_FLAT in deco:
                # carried through the float32 columns as their bit patterns, never interpolated
                self.int_varyings[name] = np.int32 if e.signed else np.uint32
            elif e.kind != "float" or t.kind not in ("vector", "float", "int"):
                raise ShaderError(f"{self.fs.lines.where(fm.line_of.get(vid))}: input {name}: only float "
                                  "and flat int/uint scalar and vector varyings are supported by the "
                                  "reference's CPU model")
            if spirv.DECORATION_NOPERSPECTIVE in deco and name not in self.int_varyings:
                self.noperspective.add(name)
            self.varyings.append((name, vid, vs_vid, comps, spirv.DECORATION_FLAT in deco))
        self._refuse_unmodelled(depth_used, clip_distances)
        # the vertex shader's outputs no fragment input reads (a tangent the shading without a
        # bump map declares and never uses): the vertex stage does not compute them, as the
        # driver's linker removes them; the built-ins (gl_Position, gl_ClipDistance) stay
        vm = self.vs.module
        read = {vs_vid for _, _, vs_vid, _, _ in self.varyings} | {c[2] for c in self.composites}
        self.unread_outputs = frozenset(vid for vid, (ptype, storage) in vm.variables.items()
                                        if storage == "Output" and vid not in read and not vm.builtin(vid)
                                        and not self._builtin_block(vm, ptype))
        self.frag_out = None
        for vid, (ptype, storage) in fm.variables.items():
            if storage == "Output" and not fm.builtin(vid):
                if fm.decorations.get(vid, {}).get(spirv.DECORATION_LOCATION, (0,))[0] == 0:
                    self.frag_out = vid
        self._no_output = f"{fs_source.files[0]}: no fragment colour output (out vec4 at location 0)"
        if self.frag_out is None and not allow_no_output:
            raise ShaderError(self._no_output)

    def _refuse_unmodelled(self, depth_used, clip_distances=False):
        """Outputs the driver acts on and the model would silently ignore: gl_ClipDistance /
        gl_CullDistance (llvmpipe clips by them: half a sphere with gl_ClipDistance[0] = x) and,
        where depth is tested, gl_FragDepth. A ShaderError naming the built-in and its line."""
        for st, names in ((self.vs, ("CullDistance",) if clip_distances else ("ClipDistance", "CullDistance")),
                          (self.fs, ("FragDepth",) if depth_used else ())):
            m = st.module
            for vid, (ptype, storage) in m.variables.items():
                if storage != "Output":
                    continue
                t = m.types[m.pointee(ptype)]
                found = [None] if m.builtin(vid) in names else \
                    [k for k in range(t.n) if t.kind == "struct" and m.builtin(m.pointee(ptype), k) in names]
                for member in found:
                    b = m.builtin(vid) if member is None else m.builtin(m.pointee(ptype), member)
                    line = m.first_use_line(vid)
                    if member is not None:
                        written = self._member_written(m, vid, member)
                        if not written:
                            continue
                        line = written if written is not True else line
                    raise ShaderError(f"{st.lines.where(line)}: writing "
                                      f"{spirv.GLSL_BUILTINS.get(b, b)} is not supported by the reference's "
                                      "CPU model (the driver acts on it; the model would ignore it)")

    @staticmethod
    def _builtin_block(m, ptype) -> bool:
        """A pointer type to a struct with built-in members (gl_PerVertex)."""
        t = m.types[m.pointee(ptype)]
        return t.kind == "struct" and any(m.builtin(m.pointee(ptype), k) for k in range(t.n))

    @staticmethod
    def _member_written(m, vid, member):
        """An access chain into member ``member`` of the block variable ``vid`` is stored to: the
        store's line (True if it has none), else False."""
        chains = {}
        for f in m.functions.values():
            for b in f.blocks.values():
                for ins in b.body:
                    if ins.op in ("AccessChain", "InBoundsAccessChain") and ins.operands[0] == vid:
                        c = m.constants.get(ins.operands[1])
                        if c is not None and c[1] and not isinstance(c[1], bool) and c[1][0] == member:
                            chains[ins.result] = True
        for f in m.functions.values():
            for b in f.blocks.values():
                for ins in b.body:
                    if ins.op == "Store" and ins.operands[0] in chains:
                        return ins.line if ins.line is not None else True
                    if ins.op in ("AccessChain", "InBoundsAccessChain") and ins.operands[0] in chains:
                        chains[ins.result] = True
        return False

    def _composite(self, vid, tid, vs_source, fs_source):
        fm, vm = self.fs.module, self.vs.module
        where = self.fs.lines.where(fm.first_use_line(vid))
        block = spirv.DECORATION_BLOCK in fm.decorations.get(tid, {})
        name = fm.name(vid)
        vs_vid = None
        for v, (pt, st) in vm.variables.items():
            if st != "Output":
                continue
            vt = vm.pointee(pt)
            if block:
                # an interface block links by its block name, not its instance name
                if vm.types[vt].kind == "struct" and vm.name(vt) == fm.name(tid) and \
                        spirv.DECORATION_BLOCK in vm.decorations.get(vt, {}):
                    vs_vid = v
            elif vm.name(v) == name and not vm.builtin(v):
                vs_vid = v
        label = f"block {fm.name(tid)}" if block else name
        if vs_vid is None:
            raise ShaderError(f"{where}: input {label} is not written by the vertex shader "
                              f"{vs_source.files[0]} (the GL link would fail)")
        flat = spirv.DECORATION_FLAT in fm.decorations.get(vid, {})
        leaves = []

        linear = spirv.DECORATION_NOPERSPECTIVE in fm.decorations.get(vid, {})

        def walk(t_id, path, member_flat, member_linear):
            t = fm.types[t_id]
            if t.kind in ("array", "matrix"):
                for k in range(t.n):
                    walk(t.of[0], path + (k,), member_flat, member_linear)
                return
            if t.kind == "struct":
                for k in range(t.n):
                    d = fm.member_decorations.get((t_id, k), {})
                    walk(t.of[k], path + (k,), member_flat or spirv.DECORATION_FLAT in d,
                         member_linear or spirv.DECORATION_NOPERSPECTIVE in d)
                return
            e = fm.types[t.of[0]] if t.kind == "vector" else t
            comps = t.n if t.kind == "vector" else 0
            if e.kind == "int" and (flat or member_flat):
                leaves.append((path, comps, np.int32 if e.signed else np.uint32, True, False))
            elif e.kind == "float" and e.width == 32 and t.kind in ("vector", "float"):
                is_flat = flat or member_flat
                # noperspective: value·w beside the clip w, as the plain varyings (see __init__)
                leaves.append((path, comps, None, is_flat, (linear or member_linear) and not is_flat))
            else:
                raise ShaderError(f"{where}: input {label}: a {e.kind} member that is not flat is not "
                                  "supported by the reference's CPU model")
        walk(tid, (), False, False)
        if any(leaf[4] for leaf in leaves):
            self._composite_linear = True
        return (label, vid, vs_vid, tid, leaves)

    def _check_link(self, name, fs_vid, vs_vid):
        """The GLSL 3.30 interface rules Mesa's linker applies to a varying (link_varyings.cpp,
        cross_validate_types_and_qualifiers): the same type, the same interpolation qualifier
        (flat, noperspective) and invariant on both sides or neither; each mismatch is refused
        with both declarations, in the driver's words. ``smooth`` written on one side only is
        refused by Mesa too, but SPIR-V does not say whether it was written: only the driver
        (glpipe.gl.validate, with a GL context at hand) catches that one."""
        vm, fm = self.vs.module, self.fs.module
        where = f"{_declared(self.sources[0], self.vs.lines, name)} and {_declared(self.sources[1], self.fs.lines, name)}"
        vt = spirv.type_name(vm, vm.pointee(vm.variables[vs_vid][0]), members=True)
        ft = spirv.type_name(fm, fm.pointee(fm.variables[fs_vid][0]), members=True)
        if vt != ft:
            raise ShaderError(f"{where}: vertex shader output `{name}' declared as type `{vt}', but fragment "
                              f"shader input declared as type `{ft}' (the GL link fails); declare both alike")
        vd, fd = vm.decorations.get(vs_vid, {}), fm.decorations.get(fs_vid, {})
        for deco, word in ((spirv.DECORATION_FLAT, "flat"), (spirv.DECORATION_NOPERSPECTIVE, "noperspective")):
            if (deco in vd) != (deco in fd):
                a, b = ((f"specifies {word}", "specifies no such") if deco in vd else
                        ("specifies no such", f"specifies {word}"))
                raise ShaderError(f"{where}: vertex shader output `{name}' {a} interpolation qualifier, but "
                                  f"fragment shader input {b} interpolation qualifier (the GL link fails); "
                                  "qualify both alike")
        if (spirv.DECORATION_INVARIANT in vd) != (spirv.DECORATION_INVARIANT in fd):
            a, b = ("has", "lacks") if spirv.DECORATION_INVARIANT in vd else ("lacks", "has")
            raise ShaderError(f"{where}: vertex shader output `{name}' {a} invariant qualifier, but fragment "
                              f"shader input {b} invariant qualifier (the GL link fails); qualify both alike")

    # ------------------------------------------------------------------ vertex stage
    def vertex(self, draw, prep, slots, vin, mesh, clip_distances=()):
        """-> (pos_clip (V', 4) float32, VertexOutputs) per distinct vertex. clip_distances: the
        enabled gl_ClipDistance[i], added as the columns (" clip", i) for the clipper."""
        st = self.vs
        inputs, uniforms, samplers, n = self.vertex_inputs(draw, prep, slots, vin, mesh)
        outs, _ = st.run(inputs, uniforms, samplers, n, unread_outputs=self.unread_outputs)
        pos = self._position(outs, n)
        copies = self.uniform_copies(inputs, uniforms, samplers, n)
        parts, columns, flat, linear, k = [], {}, [], [], 0
        for name, _, vs_vid, comps, is_flat in self.varyings:
            v = np.broadcast_to(outs[vs_vid], ((comps,) if comps else ()) + (n,))
            v = v.reshape(-1, n)
            copy = copies.get(name, np.zeros(v.shape[0], bool))
            dt = self.int_varyings.get(name)
            if dt:
                v = np.ascontiguousarray(v.astype(dt)).view(F32)
            elif name in self.noperspective:
                v = np.where(copy[:, None], v, (v * pos[:, 3]).astype(F32))
            parts.append(v.astype(F32, copy=False))
            columns[name] = slice(k, k + v.shape[0])
            flat += list(is_flat | copy)
            linear += list((name in self.noperspective) & ~copy)
            k += v.shape[0]
        for label, _, vs_vid, _, leaves in self.composites:
            for path, comps, dt, is_flat, is_linear in leaves:
                v = np.broadcast_to(_get(outs[vs_vid], path), ((comps,) if comps else ()) + (n,)).reshape(-1, n)
                if dt:
                    v = np.ascontiguousarray(v.astype(dt)).view(F32)
                elif is_linear:
                    v = (v * pos[:, 3]).astype(F32)
                parts.append(v.astype(F32, copy=False))
                columns[(label, path)] = slice(k, k + v.shape[0])
                flat += [is_flat] * v.shape[0]
                linear += [is_linear] * v.shape[0]
                k += v.shape[0]
        for i in clip_distances:
            d = self._clip_distance(outs, i)
            parts.append(np.broadcast_to(d, (n,))[None].astype(F32))
            columns[(" clip", i)] = slice(k, k + 1)
            flat.append(False)
            linear.append(False)
            k += 1
        if self.noperspective or self._composite_linear:
            parts.append(pos[:, 3][None].astype(F32))
            columns[W_CLIP] = slice(k, k + 1)
            flat.append(False)
            linear.append(False)
            k += 1
        unique = (np.concatenate(parts, axis=0) if parts else np.zeros((0, n), F32)).T
        return pos, VertexOutputs(unique, vin.corner_vertex, columns, np.array(linear, bool), np.array(flat, bool))

    # vertices and perturbations the link-time analysis below runs the vertex stage on
    _COPY_VERTICES, _COPY_TRIALS = 4, 2

    def uniform_copies(self, inputs, uniforms, samplers, n) -> dict:
        """Varying name -> (components,) bool: the components the driver does not interpolate.

        Mesa's linker (``nir_link_opt_varyings``, src/compiler/nir/nir_linking_helpers.c; llvmpipe
        sets ``lower_varying_from_uniform``) replaces a fragment input by its value when the
        vertex shader's store of it is, after NIR's optimisations, a constant or a direct
        uniform load: the fragment shader then reads it exactly instead of interpolating it
        (which rounds: the a/w plane over the 1/w plane). NIR decides on its optimised IR
        (``x * 1.0``, ``x + 0.0``, ``max(x, x)`` and unrolled loops reduce to the load); the
        model decides by running the vertex stage on a few vertices again with every float
        uniform and every attribute replaced by random values: a component that equals, bit
        for bit, the same uniform component (or the same value) at every vertex and under
        every replacement is such a copy. A component that merely happens to be the same at
        every vertex (a plane's lambert term) changes with the attributes; an expression of
        uniforms (``2.0 * u``) does not equal a uniform. Int and bool uniforms keep their
        values (they may steer loops), so a uniform selected by one (``u_i > 0 ? u_a : u_b``)
        counts as a copy here where NIR, which cannot fold the selection, interpolates it: the
        one known way this analysis and the driver's part."""
        float_names = [name for name, _, _, _, _ in self.varyings if name not in self.int_varyings]
        if not float_names:
            return {}
        k = min(n, self._COPY_VERTICES)
        first = {vid: (a[..., :k] if np.ndim(a) and np.shape(a)[-1] == n else a) for vid, a in inputs.items()}
        # the analysis sees only these values, so a render of the same draw again (a loop over
        # frames) reuses its answer instead of running the vertex stage three more times
        # (a vertex shader that samples a texture is analysed each time: its texels are not in the key)
        key = None if any(v is not None for v in samplers.values()) else (_value_bytes(first), _value_bytes(uniforms))
        cache = self.__dict__.setdefault("_copies", {})
        if key is not None and key in cache:
            return cache[key]
        rng = np.random.default_rng(0x5EED)
        runs = []
        for trial in range(self._COPY_TRIALS + 1):
            ins, uni = first, uniforms
            if trial:
                ins = {vid: _randomised(a, rng) for vid, a in first.items()}
                uni = {vid: _randomised(u, rng) for vid, u in uniforms.items()}
            with np.errstate(all="ignore"):
                outs, _ = self.vs.run(ins, uni, samplers, k)
            runs.append((outs, _float_components(uni)))
        result = {}
        for name, _, vs_vid, comps, _ in self.varyings:
            if name in self.int_varyings:
                continue
            rows = max(comps, 1)
            vals = [np.broadcast_to(np.asarray(o[vs_vid], F32), ((comps,) if comps else ()) + (k,))
                    .reshape(rows, k).view(np.uint32) for o, _ in runs]
            same = np.logical_and.reduce([(v == v[:, :1]).all(axis=1) for v in vals])
            const = same & np.logical_and.reduce([(v[:, 0] == vals[0][:, 0]) for v in vals])
            copy = const.copy()
            for c in np.flatnonzero(same & ~const):
                hit = np.ones(len(runs[0][1]), bool)
                for v, (_, u) in zip(vals, runs):
                    hit &= u == v[c, 0]
                copy[c] = hit.any()
            if copy.any():
                result[name] = copy
        if key is not None:
            if len(cache) > 64:
                cache.clear()
            cache[key] = result
        return result

    def vertex_inputs(self, draw, prep, slots, vin, mesh):
        """The vertex stage's (inputs, uniforms, samplers, vertex count) for one draw."""
        n = len(vin.positions)
        st = self.vs
        data = {"a_position": vin.positions, "a_normal": vin.normals}
        if vin.colors is not None:
            data["a_color"] = vin.colors
        if vin.alphas is not None:
            data["a_alpha"] = vin.alphas[:, None]
        if slots:
            from glpipe.scene.geometry import vertex_tangents
            ts, tt = vertex_tangents(mesh)
            data.update(a_texcoord=vin.texcoords, a_tangent_s=ts, a_tangent_t=tt)
        inputs = attribute_inputs(st, data, n)
        values = uniform_values(prep, draw, slots)
        return inputs, st.uniforms(values), st.samplers(values, slots), n

    def clip_distance_count(self) -> int:
        """The size of the vertex shader's gl_ClipDistance array (0: it writes none)."""
        m = self.vs.module
        for vid, (ptype, storage) in m.variables.items():
            if storage != "Output":
                continue
            tid = m.pointee(ptype)
            t = m.types[tid]
            if m.builtin(vid) == "ClipDistance":
                return t.n
            if t.kind == "struct":
                for k in range(t.n):
                    if m.builtin(tid, k) == "ClipDistance" and self._member_written(m, vid, k):
                        return m.types[t.of[k]].n
        return 0

    def _clip_distance(self, outs, i):
        """gl_ClipDistance[i] as the vertex shader wrote it (0 where it did not)."""
        m = self.vs.module
        for vid, (ptype, storage) in m.variables.items():
            if storage != "Output":
                continue
            t = m.types[m.pointee(ptype)]
            if m.builtin(vid) == "ClipDistance":
                arr = outs[vid]
            elif t.kind == "struct":
                hit = [k for k in range(t.n) if m.builtin(m.pointee(ptype), k) == "ClipDistance"]
                if not hit:
                    continue
                arr = outs[vid][hit[0]]
            else:
                continue
            return arr[i] if i < len(arr) else np.zeros(1, F32)
        return np.zeros(1, F32)

    def _position(self, outs, n, raw=False):
        """gl_Position (n, 4) float32 from a run's outputs; raw: as the run holds it (an
        interval run's complex (lo, hi) pairs), (4, n)."""
        m = self.vs.module
        for vid, (ptype, storage) in m.variables.items():
            if storage != "Output":
                continue
            if m.builtin(vid) == "Position":
                p = outs[vid]
                break
            t = m.types[m.pointee(ptype)]
            if t.kind == "struct":
                hit = [k for k in range(t.n) if m.builtin(m.pointee(ptype), k) == "Position"]
                if hit:
                    p = outs[vid][hit[0]]
                    break
        else:
            raise ShaderError(f"{self.vs.file}: the vertex shader writes no gl_Position")
        if raw:
            return np.broadcast_to(p, (4, n))
        # (n, 4) column-major, as transform.mat_vec gives the hand-written path's: clip codes,
        # the finite test and the viewport transform read it by coordinate (row-major, their
        # passes over 4-wide rows took 8 ms more at 51k vertices)
        return np.ascontiguousarray(np.broadcast_to(p, (4, n)), F32).T

    # ------------------------------------------------------------------ fragment stage
    def fragment(self, draw, prep, outs, slots, window, values, front, tri, x, y):
        """-> (rgba (n, 4) float32, killed (n,) bool) for fragments (tri, x, y)."""
        return self.fragments(draw, prep, outs, slots, [(window, values, front, tri, x, y)])

    def fragments(self, draw, prep, outs, slots, batches):
        """``fragment`` of several pieces of one draw in one run of the fragment shader:
        batches, a list of (window, values, front, tri, x, y) each as ``fragment`` takes them
        (tri indexing its own window, values and front) -> (rgba (n, 4), killed (n,)) of all
        their fragments, one batch after another. Every lane computes alone (a quad's lanes
        are of one batch), so the bits are those of one run per batch; one run costs a
        shader's fixed cost (~2 ms of Python for the stock Phong shader) once, not per piece."""
        batches = list(batches)
        n = sum(len(b[3]) for b in batches)
        st = self.fs
        quads = st.derivatives or (st.samples_levels and needs_quads(slots))
        picks = []
        if quads:
            off = 0
            for k, (window, values, front, tri, x, y) in enumerate(batches):
                tri4, x4, y4, pick = quad_lanes(tri, x, y)
                batches[k] = (window, values, front, tri4, x4, y4)
                picks.append(pick + off)
                off += len(tri4)
        batches = [b + (None,) for b in batches]
        m = sum(len(b[3]) for b in batches)
        uvals = uniform_values(prep, draw, slots)
        uniforms = st.uniforms(uvals)
        if self.frag_out is None:
            raise ShaderError(self._no_output)
        # one run over every lane: cut into blocks on the reference's threads (parallel.run_blocks)
        # it took longer, the runs' Python dispatch and small NumPy calls waiting for each other's
        # GIL (512² textured, 2 threads on 2 cores: the fragment stage 36 ms against 32 on one)
        inputs = self._fragment_inputs(outs, batches)
        res, killed = st.run(inputs, uniforms, st.samplers(uvals, slots, m if quads else None), m)
        c = res[self.frag_out]
        comps = c.shape[0] if c.ndim == 2 else 1
        c = np.broadcast_to(c.reshape(comps, -1), (comps, m))
        if quads:
            pick = np.concatenate(picks) if len(picks) > 1 else picks[0]
            c, killed = c[:, pick], killed[pick]
        rgba = np.zeros((n, 4), F32)
        rgba[:, 3] = 1
        rgba[:, :min(comps, 4)] = c[:4].T
        return rgba, killed

    def fragment_inputs(self, outs, window, values, front, tri, x, y, stage=None, primitive=None) -> dict:
        """The fragment shader's inputs (Input variable id -> value) for fragments (tri, x, y):
        the varyings interpolated as declared, gl_FragCoord, gl_FrontFacing. ``stage``: another
        compilation of the same fragment shader (the probe's unoptimised one), whose variables
        have other ids: its inputs are matched by name. primitive: per set-up triangle, its
        primitive's index in the draw (gl_PrimitiveID without a geometry shader), if known."""
        return self._fragment_inputs(outs, [(window, values, front, tri, x, y, primitive)], stage)

    # Fragments interpolated at a time (the reference's parallel.BLOCK_FRAGMENTS): a channel's
    # float64 temporaries stay in the L2 cache. 2^14 cost more in calls than it saved (the
    # 512² textured frame's evaluation: 2^14 28-38 ms, 2^15-2^16 18-33 ms, all at once 22-37
    # ms, min-median of 9 on a loaded machine)
    INTERPOLATION_BLOCK = 1 << 16

    def _fragment_inputs(self, outs, batches, stage=None) -> dict:
        """``fragment_inputs`` of the fragments of several batches (window, values, front, tri,
        x, y, primitive), one after another in the lanes."""
        n = sum(len(b[3]) for b in batches)
        v = np.empty((n, batches[0][1].shape[2]), F32, order="F")
        a = 0
        for window, values, _, tri, x, y, _ in batches:
            b = a + len(tri)
            self._interpolate(outs, window, values, tri, x, y, v[a:b])
            a = b
        st = self.fs if stage is None else stage
        inputs = {}
        for name, vid, _, comps, _ in self.varyings:
            if stage is not None:
                vid = stage.vars[("Input", name)]
            col = np.ascontiguousarray(v[:, outs.columns[name]].T)
            dt = self.int_varyings.get(name)
            if dt:
                col = col.view(dt)          # the vertex shader's bits (a float view would meet DAZ)
            inputs[vid] = col if comps else np.ascontiguousarray(col[0])
        for label, vid, _, tid, leaves in self.composites:
            if stage is not None:       # the probe's unoptimised compilation: its own ids, by name
                vid = stage.vars.get(("Input", self.fs.module.name(vid)), vid)
            val = zero(self.fs.module, tid, 1)
            for path, comps, dt, _, _ in leaves:
                col = np.ascontiguousarray(v[:, outs.columns[(label, path)]].T)
                if dt:
                    col = col.view(dt)
                val = _set(val, path, col if comps else np.ascontiguousarray(col[0]), None)
            inputs[vid] = val

        def joined(per_batch):
            parts = [per_batch(*b) for b in batches]
            return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=-1)

        def frag_coord(window, values, front, tri, x, y, primitive):
            zw = interpolate(window, window[:, :, 2:4], tri, x, y, perspective=False)
            return np.stack([(x + F32(0.5)).astype(F32), (y + F32(0.5)).astype(F32), zw[:, 0], zw[:, 1]])
        for vid, (ptype, storage) in st.module.variables.items():
            if storage != "Input":
                continue
            b = st.module.builtin(vid)
            if b is None and vid not in inputs:
                # declared, unused, so the optimised module dropped it: GL's default for it
                t = st.module.types[st.type_of(vid)]
                inputs[vid] = np.zeros((t.n, 1) if t.kind == "vector" else 1, F32)
            if b == "FrontFacing":
                inputs[vid] = joined(lambda window, values, front, tri, x, y, primitive: front[tri])
            elif b == "FragCoord":
                inputs[vid] = joined(frag_coord)
            elif b == "PrimitiveId" and all(batch[6] is not None for batch in batches):
                # primitive: (T,) the index in its draw of each set-up triangle's primitive
                inputs[vid] = joined(lambda window, values, front, tri, x, y, primitive:
                                     np.asarray(primitive)[tri].astype(np.int32))
            elif b is not None:
                raise ShaderError(f"{st.lines.where(st.module.first_use_line(vid))}: the built-in input "
                                  f"{st.module.glsl_builtin(vid)} is not supported by the reference's CPU model")
        return inputs

    def _interpolate(self, outs, window, values, tri, x, y, v):
        """The varyings' columns of fragments (tri, x, y) into v (n, K), column-major: smooth
        ones perspective-correct (set up once, evaluated in blocks of INTERPOLATION_BLOCK
        fragments), noperspective ones divided by the interpolated clip w, flat ones the
        provoking vertex's."""
        n = len(tri)
        smooth = ~outs.flat
        if smooth.any():
            planes = perspective_planes(window, values[:, :, smooth] if not smooth.all() else values)
            step = self.INTERPOLATION_BLOCK
            for a in range(0, n, step):
                b = min(n, a + step)
                if smooth.all():
                    evaluate_perspective(planes, tri[a:b], x[a:b], y[a:b], out=v[a:b])
                else:
                    v[a:b, smooth] = evaluate_perspective(planes, tri[a:b], x[a:b], y[a:b])
        if outs.linear.any():
            v[:, outs.linear] /= v[:, outs.columns[W_CLIP]]
        if outs.flat.any():
            v[:, outs.flat] = values[tri, 0][:, outs.flat]      # corner 0 is the provoking vertex


def quad_lanes(tri, x, y):
    """Fragments (tri, x, y) -> the lanes of their 2x2 quads (each fragment's own quad, four
    lanes in execute._ddx's order, the others helper invocations of the same triangle) and, per
    fragment, the index of its own lane: (tri4, x4, y4, pick)."""
    n = len(tri)
    x0, y0 = x - (x & 1), y - (y & 1)
    dx = np.tile(np.array([0, 1, 0, 1], x0.dtype), n)
    dy = np.tile(np.array([0, 0, 1, 1], y0.dtype), n)
    pick = 4 * np.arange(n) + (x & 1) + 2 * (y & 1)
    return np.repeat(tri, 4), np.repeat(x0, 4) + dx, np.repeat(y0, 4) + dy, pick


_models: dict = {}


# Callables (vertex ShaderSource, fragment ShaderSource) that raise ShaderError for a program the
# model must refuse; glpipe.gl.validate adds the GL driver's verdict once a context exists (the
# reference itself imports nothing from OpenGL).
VALIDATORS: list = []


def program_model(draw, prep, slots, shaders) -> ProgramModel:
    """The CPU model of the program glpipe builds for ``draw.obj`` from shader directory ``shaders``
    (None: $GLPIPE_SHADERS, else the shipped shaders), compiled once per resolved source."""
    obj = draw.obj
    defines = program_defines(obj.shading, obj.interpolation, slots, light_defines(prep.lights),
                              colored=obj.mesh.colors is not None, two_sided=bool(obj.two_sided),
                              alpha_defs=alpha_defines(obj))
    vs_name, fs_name = program_files(obj.shading)
    vs = load_shader(vs_name, shaders, defines)
    fs = load_shader(fs_name, shaders, defines)
    key = (vs.text, fs.text, vs.files, fs.files)
    hit = _models.get(key)
    if hit is None:
        for validate in VALIDATORS:
            validate(vs, fs)
        hit = ProgramModel(vs, fs)
        if len(_models) > 64:
            _models.clear()
        _models[key] = hit
    return hit
