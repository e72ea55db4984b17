"""Every file glpipe reads is opened here, and only if it is a regular file.

A FIFO, socket or device named where a file is expected (a texture, a mesh, a shader)
would block ``open()`` or ``read()`` forever, and a directory fails with an error that
says nothing about what was expected. So each input is checked with ``os.stat`` before
anything opens it (a symlink counts as what it points to: a link to a FIFO is a FIFO),
and then opened with ``O_NONBLOCK`` and checked again with ``fstat`` on the open
descriptor: a file swapped for a FIFO between the two checks cannot hang the open
(a FIFO opened for reading with O_NONBLOCK returns at once) and is refused before any
read. Errors name the file by its absolute path, say what it is and what to do.

:func:`recording` also collects every path a load consulted, found or not, so
``glpipe watch`` knows what a scene that failed to load was waiting for.
"""
from __future__ import annotations

import contextlib
import contextvars
import os
import stat
from pathlib import Path

from glpipe.errors import GlpipeError

try:
    import fcntl
except ImportError:                  # not POSIX: no FIFOs to fear from O_NONBLOCK either
    fcntl = None

# each thread (and asyncio task) records only its own loads
_recorder: contextvars.ContextVar = contextvars.ContextVar("glpipe_inputs_recorder", default=None)


@contextlib.contextmanager
def recording():
    """``with recording() as paths:`` collects the absolute path of every input the
    block looked for (found, missing or refused) into the set ``paths``."""
    paths: set[Path] = set()
    token = _recorder.set(paths)
    try:
        yield paths
    finally:
        _recorder.reset(token)


def _absolute(path) -> Path:
    # not os.path.abspath: collapsing "link/.." by text can name another file than the
    # one the system opens
    p = Path(os.fsdecode(os.fspath(path)))
    try:
        return p.absolute()
    except OSError:                              # the working directory is gone
        return p


def _record(p: Path) -> None:
    paths = _recorder.get()
    if paths is not None:
        paths.add(p)


def _shown(p) -> str:
    """A path as a message can show it (names read with surrogateescape included)."""
    name = str(p)
    try:
        return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:
        return name.encode("utf-8", "backslashreplace").decode("utf-8")


def kind_of(mode: int) -> str:
    """What a file of ``st_mode`` is, in words ("a FIFO (named pipe)", "a directory", ...)."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    return "not a regular file"


def _refusal(abs_path: Path, what: str, mode: int, error):
    kind = kind_of(mode)
    if stat.S_ISDIR(mode):
        todo = f"name the {what} inside it"
    else:
        todo = (f"glpipe reads only regular files (reading this one could block forever); "
                f"save the data to a file and name that")
    return error(f"{_shown(abs_path)}: is {kind}, not a regular {what}; {todo}")


def exists(path) -> bool:
    """Whether anything is at ``path`` (following symlinks; False for an unusable name).
    Recorded like a read: a load that looked for a file depends on it."""
    p = _absolute(path)
    _record(p)
    try:
        os.stat(p)
    except (OSError, ValueError):
        return False
    return True


def check_regular(path, what: str, error=GlpipeError) -> Path:
    """The absolute path of ``path`` if it is a regular file (or a symlink to one), else
    ``error`` (a GlpipeError subclass) naming the absolute path, what is there instead
    (missing, a directory, a FIFO, a socket, a device) and what to do. Opens nothing."""
    p = _absolute(path)
    _record(p)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise error(f"{_shown(p)}: no such {what}; check the name and the folder it is "
                    f"relative to") from None
    except ValueError:
        raise error(f"{_shown(p)}: not a usable file name for a {what} (it holds a NUL "
                    f"character); rename it") from None
    except OSError as e:
        raise error(f"{_shown(p)}: cannot read the {what}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise _refusal(p, what, st.st_mode, error)
    return p


def open_input(path, what: str, mode: str = "rb", error=GlpipeError, encoding: str | None = None,
               errors: str | None = None):
    """Open a regular file for reading (``mode`` "rb" or "r"); anything else is ``error``
    (see :func:`check_regular`). A file swapped for a FIFO after the check is refused on
    the open descriptor, without blocking."""
    if mode not in ("rb", "r"):
        raise ValueError(f"open_input reads only: mode 'rb' or 'r', got {mode!r}")
    p = check_regular(path, what, error)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:                   # removed since the check
        raise error(f"{_shown(p)}: no such {what}; check the name and the folder it is "
                    f"relative to") from None
    except OSError as e:
        raise error(f"{_shown(p)}: cannot read the {what}: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _refusal(p, what, st.st_mode, error)
        # reads of a regular file never block; clear the flag so nothing downstream
        # sees EAGAIN semantics
        if fcntl is not None:
            fl = fcntl.fcntl(fd, fcntl.F_GETFL)
            fcntl.fcntl(fd, fcntl.F_SETFL, fl & ~getattr(os, "O_NONBLOCK", 0))
        if mode == "rb":
            return os.fdopen(fd, "rb")
        return os.fdopen(fd, "r", encoding=encoding or "utf-8", errors=errors)
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path, what: str, error=GlpipeError) -> bytes:
    """The bytes of a regular file (see :func:`open_input`); a read error is ``error``."""
    with open_input(path, what, "rb", error) as f:
        try:
            return f.read()
        except OSError as e:
            raise error(f"{_shown(_absolute(path))}: cannot read the {what}: {e.strerror or e}") from None


def read_text(path, what: str, error=GlpipeError, encoding: str = "utf-8") -> str:
    """The text of a regular file; bytes that are not ``encoding`` are ``error`` naming the line."""
    data = read_bytes(path, what, error)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise error(f"{_shown(_absolute(path))}:{line}: not valid {encoding.upper()} "
                    f"(a {what} must be {encoding.upper()} text)") from None


def image_read_problem(path, error: Exception) -> str:
    """Why Pillow could not read the image file ``path``, in words for a message: "it is
    empty (0 bytes)", "it is not an image file Pillow reads (...)", or Pillow's own text.
    Pillow's text for an unidentified file names its file object ("cannot identify image
    file <_io.BufferedReader name=3>"), not the file, when it was given an open file."""
    from PIL import UnidentifiedImageError
    try:
        empty = os.stat(path).st_size == 0
    except (OSError, ValueError):
        empty = False
    if empty:
        return "it is empty (0 bytes)"
    if isinstance(error, UnidentifiedImageError):
        return "it is not an image file Pillow reads (PNG, JPEG, BMP, TGA, TIFF, ...)"
    return str(error)
