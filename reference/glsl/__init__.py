"""The reference's CPU model of GLSL: the shaders in use (glpipe's, or a user's edited copies)
compiled by glslang to SPIR-V (``compile``), read (``spirv``) and run over all vertices or
fragments of a draw at once in NumPy (``execute``), as the reference's programmable stages
(``program``). See the README's "The CPU model of the shaders" for the language supported."""
from .program import ProgramModel, program_model

__all__ = ["ProgramModel", "program_model"]
