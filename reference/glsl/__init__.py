"""The reference's CPU model of GLSL: the shaders in use (glpipe's, or a user's edited copies)
compiled by glslang to SPIR-V (``compile``), read (``spirv``) and run over all vertices or
fragments of a draw at once in NumPy (``execute``), as the reference's programmable stages
(``program``). See docs/explanation/cpu-model.md for the language supported.

``ProgramModel`` and ``program_model`` are imported on first use: the hand-written reference
takes the built-ins' arithmetic from ``builtins`` without loading the program side (which
imports glpipe.gl's uniform and shader code)."""

__all__ = ["ProgramModel", "program_model"]


def __getattr__(name):
    if name in __all__:
        from . import program
        return getattr(program, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
