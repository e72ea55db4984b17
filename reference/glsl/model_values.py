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


def uniform_inputs(stage, values: dict) -> dict:
    """values: GL uniform name -> (kind, NumPy array) -> {variable id: the executor's value}."""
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
        if storage == "Uniform" and t.kind == "struct":
            # a uniform block: its members are named alone (an instance name is GL's block name
            # only, not part of a member's name, unless the block is an array)
            for k in range(t.n):
                roots[m.member_names.get((tid, k), f"%{k}")] = (vid, t.of[k], [k])
            continue
        roots[name] = (vid, tid, [])
    out: dict = {}
    for gl_name, (kind, val) in values.items():
        parts = _path(gl_name)
        if not parts or not isinstance(parts[0], str) or parts[0] not in roots:
            continue
        vid, tid, prefix = roots[parts[0]]
        hit = _resolve(m, tid, parts[1:])
        if hit is None:
            continue
        path, leaf = hit
        if m.types[leaf].kind == "array":       # `uniform float a 1` sets a[0], as glUniform1fv
            path, leaf = path + [0], m.types[leaf].of[0]
        if m.types[leaf].kind == "struct":
            continue
        if vid not in out:
            top = m.pointee(m.variables[vid][0])
            init = m.initializers.get(vid)
            out[vid] = _constant_value(stage, init) if init is not None else zero(m, top, 1)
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
