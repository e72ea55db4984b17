"""One exception hierarchy for everything glpipe refuses.

Every error says what was wrong, where (file, line or key path) and what to do.
``SceneError`` derives from ``ValueError`` so that bad scene values can be caught
the way the scene model's contract promises ("a clear ValueError").
"""


class GlpipeError(Exception):
    """Base class of every error glpipe raises on purpose."""


class SceneError(GlpipeError, ValueError):
    """A scene value or scene file is invalid."""


class MeshError(GlpipeError, ValueError):
    """A mesh is malformed (bad indices, non-finite positions, ...)."""


class ShaderError(GlpipeError):
    """A GLSL file is missing, includes itself, or fails to compile or link."""


class BackendError(GlpipeError, RuntimeError):
    """No headless OpenGL context could be created, or the driver refused a request."""


class UsageError(GlpipeError, ValueError):
    """A command-line option or argument is wrong (the CLI exits 2 for these, 1 for other errors)."""


class OutOfMemoryError(GlpipeError, MemoryError):
    """A render or a file needed more memory than the process may have (``ulimit -v``, a
    container's limit); still a ``MemoryError`` for code that catches those."""


class OutputPathError(UsageError):
    """An output path glpipe refuses before writing anything (a folder, an input of the
    run, an unknown image extension)."""


class WriteError(GlpipeError, OSError):
    """Writing a file failed (full disk, no permission, ...); the previous file is intact.
    Also an ``OSError``, with the cause's ``errno``, for callers that catch those."""

    def __init__(self, message: str, err: int | None = None):
        super().__init__(message)
        self.errno = err

    def __str__(self) -> str:
        return self.args[0]
