"""The GL driver's verdict on a program the reference's CPU model is about to run.

glslang (the CPU model's front end) and Mesa's compiler disagree at the edges of GLSL: shaders one
accepts and the other refuses, stages that link in one and not the other (a vertex output read
as another type). Where a GL context is at hand (one this process already made: none is made for
this), the CPU model's program is compiled and linked on the driver first, and what the driver
refuses is a ``ShaderError`` with the driver's messages at file:line, through glpipe's includes
(``format_compile_error``), as ``render(backend="gl")`` would say it. Registered with
``glpipe.reference.glsl.program.VALIDATORS`` when the first context is made.
"""
from __future__ import annotations

import moderngl

from glpipe.errors import ShaderError
from glpipe.gl.shaders import format_compile_error

_verdicts: dict = {}        # (renderer, vertex text, fragment text) -> None | message


def _context():
    from glpipe.gl import context
    for ctx in list(context._contexts.values()):
        if context._live(ctx):
            return ctx
    return None


def validate(vs, fs) -> None:
    """Raise ShaderError if the driver of a live context refuses ``vs`` + ``fs`` (ShaderSources)."""
    gl = _context()
    if gl is None:
        return
    key = (gl.renderer, vs.text, fs.text)
    if key not in _verdicts:
        with gl.bound():
            try:
                gl.ctx.program(vertex_shader=vs.text, fragment_shader=fs.text).release()
                verdict = None
            except moderngl.Error as e:
                msg = str(e)
                stage, src = ("fragment", fs) if "fragment" in msg.lower() else ("vertex", vs)
                if "link" in msg.lower() and "compile" not in msg.lower():
                    stage = "program (link)"
                verdict = (f"the GL driver ({gl.renderer}) refuses the program the CPU model was asked "
                           f"to run (vertex shader {vs.files[0]}, fragment shader {fs.files[0]}): "
                           + format_compile_error(stage, src, msg))
        if len(_verdicts) > 256:
            _verdicts.clear()
        _verdicts[key] = verdict
    if _verdicts[key] is not None:
        raise ShaderError(_verdicts[key])


def register() -> None:
    from glpipe.reference.glsl import program
    if validate not in program.VALIDATORS:
        program.VALIDATORS.append(validate)
