"""Uniform values set by name, as a GL program's glUniform* sets them, for the CPU model.

A name is GL's: ``u``, ``a[2]``, ``s.member``, ``s[1].m[0]``, or a member of a uniform block
(``block_member`` for an unnamed block's member). Each name's value is written into the
variable's value at that path, over the uniform's initializer (``uniform int u = 1;``) or 0.
A name with no variable behind it is not an active uniform and sets nothing, as in GL.
"""
from __future__ import annotations

import re

import numpy as np

from glpipe.errors import ShaderError

from .execute import _set, zero
from .program import _convert

_PART = re.compile(r"([A-Za-z_]\w*)|\[(\d+)\]|\.")


def _path(name: str) -> list:
    out = []
    for m in _PART.finditer(name):
        if m.group(1) is not None:
            out.append(m.group(1))
        elif m.group(2) is not None:
            out.append(int(m.group(2)))
    return out


def _resolve(m, tid, parts):
    """parts after the variable's own name -> (index path, leaf type id) or None."""
    path = []
    for p in parts:
        t = m.types[tid]
        if isinstance(p, int):
            if t.kind != "array" or p >= t.n:
                return None
            path.append(p)
            tid = t.of[0]
        else:
            if t.kind != "struct":
                return None
            for k in range(t.n):
                if m.member_names.get((tid, k)) == p:
                    path.append(k)
                    tid = t.of[k]
                    break
            else:
                return None
    return path, tid


def _has_sampler(m, tid) -> bool:
    t = m.types[tid]
    if t.kind in ("sampled_image", "image", "sampler"):
        return True
    return t.kind in ("array", "struct") and any(_has_sampler(m, k) for k in t.of)


def _samplers_of(m, tid, name, values, sampler_for):
    """A sampler, or an array or struct holding samplers, from the units set by name (GL names
    each sampler by its own path: tex[1], s.tex, s.arr[0].tex)."""
    t = m.types[tid]
    if t.kind in ("sampled_image", "image", "sampler"):
        kind, unit = values.get(name, ("int", np.zeros(1, np.int32)))
        return sampler_for(int(np.asarray(unit).reshape(-1)[0]), tid, name)
    if t.kind == "array":
        out = [_samplers_of(m, t.of[0], f"{name}[{k}]", values, sampler_for) for k in range(t.n)]
        if name not in values and f"{name}[0]" not in values:
            pass
        elif name in values and f"{name}[0]" not in values:       # `uniform int tex 1` sets tex[0]
            out[0] = _samplers_of(m, t.of[0], name, values, sampler_for)
        return out
    if t.kind == "struct":
        return [_samplers_of(m, t.of[k], f"{name}.{m.member_names.get((tid, k), k)}", values, sampler_for)
                if _has_sampler(m, t.of[k]) else zero(m, t.of[k], 1) for k in range(t.n)]
    return zero(m, tid, 1)


def sampler_inputs(stage, values: dict, sampler_for) -> dict:
    """Variables that are samplers or arrays of them -> their samplers: ``sampler_for(unit,
    sampler type id, GL name)`` gives the one bound to a texture unit."""
    m = stage.module
    out = {}
    for vid, (ptype, storage) in m.variables.items():
        tid = m.pointee(ptype)
        if storage == "UniformConstant" and m.types[tid].kind in ("sampled_image", "image", "array") and \
                _has_sampler(m, tid) and m.types[tid].kind != "struct":
            out[vid] = _samplers_of(m, tid, m.name(vid), values, sampler_for)
    return out


def uniform_inputs(stage, values: dict, sampler_for=None) -> dict:
    """values: GL uniform name -> (kind, NumPy array) -> {variable id: the executor's value}.
    sampler_for: as ``sampler_inputs``, for the samplers inside struct uniforms."""
    m = stage.module
    roots = {}          # name a GL path starts with -> (vid, type id, path prefix)
    for vid, (ptype, storage) in m.variables.items():
        if storage not in ("UniformConstant", "Uniform"):
            continue
        tid = m.pointee(ptype)
        t = m.types[tid]
        if t.kind in ("sampled_image", "image", "sampler"):
            continue
        name = m.name(vid)
        if t.kind == "struct" and _has_sampler(m, tid) and sampler_for is not None:
            base = _samplers_of(m, tid, name, values, sampler_for)
            roots[name] = (vid, tid, [], base)
            continue
        if t.kind == "array" and _has_sampler(m, tid):
            continue
        if storage == "Uniform" and t.kind == "struct":
            # a uniform block: its members are named alone (an instance name is GL's block name
            # only, not part of a member's name, unless the block is an array)
            for k in range(t.n):
                member = m.member_names.get((tid, k), f"%{k}")
                roots[member] = (vid, t.of[k], [k], None)               # an unnamed instance's
                roots[f"{m.name(tid)}.{member}"] = (vid, t.of[k], [k], None)   # Block.member
            continue
        roots[name] = (vid, tid, [], None)
    out: dict = {}
    for vid, tid, prefix, base in roots.values():
        if base is not None:
            out[vid] = base
    for gl_name, (kind, val) in values.items():
        parts = _path(gl_name)
        if len(parts) > 1 and isinstance(parts[1], str) and f"{parts[0]}.{parts[1]}" in roots:
            parts = [f"{parts[0]}.{parts[1]}"] + parts[2:]
        if not parts or not isinstance(parts[0], str) or parts[0] not in roots:
            continue
        vid, tid, prefix, _ = roots[parts[0]]
        hit = _resolve(m, tid, parts[1:])
        if hit is None:
            continue
        path, leaf = hit
        if kind == "value":         # already the executor's value (another stage's initializer)
            if vid not in out:
                out[vid] = zero(m, m.pointee(m.variables[vid][0]), 1)
            out[vid] = _set(out[vid], tuple(prefix + path), val, None)
            continue
        if m.types[leaf].kind == "array":       # `uniform float a 1` sets a[0], as glUniform1fv
            path, leaf = path + [0], m.types[leaf].of[0]
        if m.types[leaf].kind in ("struct", "sampled_image", "image", "sampler"):
            continue
        if vid not in out:
            top = m.pointee(m.variables[vid][0])
            init = m.initializers.get(vid)
            out[vid] = _constant_value(stage, init) if init is not None else zero(m, top, 1)
        t = m.types[leaf]
        want = t.n * (m.types[t.of[0]].n if t.kind == "matrix" else 1) if t.kind in ("vector", "matrix") else 1
        if np.asarray(val).size != want:
            if m.variables[vid][1] != "Uniform":
                continue    # glUniform* of another size: GL_INVALID_OPERATION, the value stays
            # a uniform block's member is bytes in a buffer, which shader_runner writes as the
            # command's type says (`uniform vec2 s.x 0.1` into a float): the first values go
            # to the member (the buffer starts as zeros; what would spill over is dropped)
            flat = np.zeros(want, np.asarray(val).dtype)
            given = np.asarray(val).reshape(-1)[:want]
            flat[:given.size] = given
            val = flat
        try:
            v = _convert(m, leaf, val, gl_name, stage.file)
        except (ValueError, IndexError) as e:
            raise ShaderError(f"{stage.file}: uniform {gl_name}: the value does not fit its type ({e})") from None
        out[vid] = _set(out[vid], tuple(prefix + path), v, None)
    return out


def _constant_value(stage, cid):
    from .execute import Machine
    mach = Machine.__new__(Machine)
    mach.m = stage.module
    mach.consts = {}
    mach.file = str(stage.file)
    for c in stage.module.constants:
        mach.consts[c] = mach._constant(c)
    return mach.consts[cid]


def _np(v):
    return np.asarray(v)


def linked_initializers(stages) -> dict:
    """GL links a uniform declared in several stages into one: an initializer in any stage is
    the program's value (GLSL 4.3.5). -> {name: ("value", the executor's value)}."""
    out = {}
    for st in stages:
        m = st.module
        for vid, init in m.initializers.items():
            ptype, storage = m.variables[vid]
            if storage == "UniformConstant":
                out.setdefault(m.name(vid), ("value", _constant_value(st, init)))
    return out
