"""Loading GLSL files: one cached loader, ``#include`` resolved with ``#line`` directives.

Each file gets a source-string number; ``#line N S`` directives are emitted around
every include so the driver's messages ("S:N(col): error ...") map back to the user's
file and line. Nothing here imports OpenGL.
"""
from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from glpipe.errors import ShaderError
from glpipe.formats.inputs import check_regular, exists, read_text

GLSL_VERSION = "#version 330 core"
_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$')
_INCLUDE_ANY = re.compile(r"^\s*#\s*include\b")
_COND_OPEN = re.compile(r"^\s*#\s*if(def|ndef)?\b")
_COND_CLOSE = re.compile(r"^\s*#\s*endif\b")
# Mesa: "0:12(5): error: ...";  other drivers: "ERROR: 0:12: ..."
_MSG = re.compile(r"(?:ERROR:\s*)?(\d+):(\d+)(?:\((\d+)\))?:?\s*(.*)")


def packaged_shader_dir() -> Path:
    """The shipped shaders: inside the wheel (glpipe/shaders) or the repo's shaders/."""
    pkg = Path(__file__).resolve().parent.parent   # glpipe/
    for cand in (pkg / "shaders", pkg.parent / "shaders"):
        if (cand / "lighting.glsl").is_file():
            return cand
    raise ShaderError(f"glpipe's shaders are missing: looked in {pkg / 'shaders'} and "
                      f"{pkg.parent / 'shaders'}; reinstall glpipe")


def shader_dir(override: str | os.PathLike | None = None) -> Path:
    """The directory shaders are read from: ``override``, else $GLPIPE_SHADERS, else the shipped ones."""
    d = override or os.environ.get("GLPIPE_SHADERS")
    if not d:
        return packaged_shader_dir()
    p = Path(d).expanduser().resolve()
    if not p.is_dir():
        named = "$GLPIPE_SHADERS" if not override else "--shaders (shaders=)"
        undo = "unset GLPIPE_SHADERS" if not override else "leave --shaders out for the shipped ones"
        if p.exists():
            # exporting into it would fail: a folder is wanted, and p is a file
            raise ShaderError(f"shader directory {p} (from {named}) is a file, not a folder; name the folder "
                              f"that holds the GLSL files: `glpipe shaders export DIR` copies the shipped ones "
                              f"into a new folder DIR to edit; or {undo}")
        raise ShaderError(f"shader directory {p} (from {named}) does not exist; create it with "
                          f"`glpipe shaders export {p}`, or {undo}")
    return p


@dataclass(frozen=True)
class ShaderSource:
    """A resolved shader: ``text`` for the driver; ``files[i]`` is the path of source string i."""

    text: str
    files: tuple[Path, ...]

    def locate(self, string_no: int, line: int) -> tuple[Path | None, int]:
        if 0 <= string_no < len(self.files):
            return self.files[string_no], line
        return None, line


def _resolve(path: Path, files: list[Path], chain: tuple[Path, ...], out: list[str]) -> None:
    if path in chain:
        cycle = " -> ".join(str(p.name) for p in chain + (path,))
        raise ShaderError(f"include cycle: {cycle}; remove one of these #include lines")
    # a FIFO named as a shader or include would block the read forever: refused unopened
    lines = read_text(path, "shader file", ShaderError).splitlines()
    if path not in files:
        files.append(path)
    idx = files.index(path)
    out.append(f"#line 1 {idx}")
    depth = 0
    for lineno, line in enumerate(lines, start=1):
        if _COND_OPEN.match(line):
            depth += 1
        elif _COND_CLOSE.match(line):
            depth = max(0, depth - 1)
        m = _INCLUDE.match(line)
        if m and depth:
            # the driver ignores #line inside a block it skips, so every line after the
            # include would be misnumbered in error messages
            raise ShaderError(f'{path}:{lineno}: #include "{m.group(1)}" inside an #if/#ifdef block; '
                              "move it outside the block (an unused include costs nothing)")
        if m:
            target = (path.parent / m.group(1)).resolve()
            if not exists(target):
                where = " <- ".join(f"{p.name}" for p in reversed(chain + (path,)))
                raise ShaderError(f"{path}:{lineno}: #include \"{m.group(1)}\" not found "
                                  f"(looked for {target}; included from {where}); "
                                  "check the file name or copy the file into the shader directory")
            try:            # a FIFO or a directory there: said at the #include, unopened
                check_regular(target, "shader file", ShaderError)
            except ShaderError as e:
                raise ShaderError(f'{path}:{lineno}: #include "{m.group(1)}": {e}') from None
            _resolve(target, files, chain + (path,), out)
            out.append(f"#line {lineno + 1} {idx}")
        elif _INCLUDE_ANY.match(line):
            raise ShaderError(f'{path}:{lineno}: malformed #include, write #include "file.glsl"')
        else:
            out.append(line)


def _stamp(files) -> tuple:
    out = []
    for p in files:
        try:
            st = p.stat()
            # ctime too: a file rewritten with its size and mtime kept (cp -p, rsync -t) is edited
            out.append((str(p), st.st_mtime_ns, st.st_size, st.st_ctime_ns))
        except OSError:
            out.append((str(p), None, None))
    return tuple(out)


def _load(path: Path, defines: tuple[tuple[str, str], ...]) -> ShaderSource:
    """Resolve ``path`` and its includes into one source with ``defines`` after ``#version``."""
    files: list[Path] = []
    body: list[str] = []
    _resolve(path, files, (), body)
    head = [GLSL_VERSION] + [f"#define {k} {v}" for k, v in defines]
    return ShaderSource("\n".join(head + body) + "\n", tuple(files))


# (name, directory as given, working directory, defines) -> (ShaderSource, stamp of its files)
_cache: dict = {}


def load_shader(name: str, directory: str | os.PathLike | None = None,
                defines: dict[str, str] | None = None) -> ShaderSource:
    """Resolve shader ``name`` from the shader directory, with ``defines`` after ``#version``.

    Cached on the modification stamps of every file it read (itself and every include,
    wherever they live), so an edited file is re-read on the next call and an unchanged
    one costs a stat per file.
    """
    key = (name, os.fspath(directory) if directory else os.environ.get("GLPIPE_SHADERS"),
           os.getcwd(), tuple(sorted((defines or {}).items())))
    hit = _cache.get(key)
    if hit is not None and _stamp(hit[0].files) == hit[1]:
        return hit[0]
    d = shader_dir(directory)
    path = (d / name).resolve()
    if not exists(path):
        raise ShaderError(f"shader {name!r} not found in {d}; the shipped shaders are in "
                          f"{packaged_shader_dir()} (`glpipe shaders export DIR` copies them)")
    src = _load(path, key[3])
    if len(_cache) > 256:
        _cache.clear()
    _cache[key] = (src, _stamp(src.files))
    return src


def source_files(sources) -> list[str]:
    """The distinct files (as strings) the ShaderSources ``sources`` were read from."""
    return list(dict.fromkeys(str(f) for src in sources for f in src.files))


def files_stamp(files) -> tuple:
    """(mtime_ns, size, ctime_ns) per file of ``files`` (strings; None for one that is gone),
    one stat each: equal stamps at two times mean ``load_shader`` gives the same sources at both."""
    out = []
    for f in files:
        try:
            st = os.stat(f)
            out.append((st.st_mtime_ns, st.st_size, st.st_ctime_ns))
        except OSError:
            out.append(None)
    return tuple(out)


def loaded_files() -> set[Path]:
    """Every file (shader or include, wherever it lives) that the shaders loaded so far read:
    what a watcher must watch for the programs it has compiled."""
    return {Path(f) for src, _ in list(_cache.values()) for f in src.files}


# Mesa's no_matching_function_error() (src/compiler/glsl/ast_function.cpp) follows
# "no matching function for call to `f(...)'; candidates are:" with one message per
# overload, at the same location, each "error:    <prototype>" (print_function_prototypes)
_CANDIDATE = re.compile(r"(?:error|warning):\s{3,}(\S.*)")


def format_compile_error(stage: str, source: ShaderSource, log: str, context: int = 2) -> str:
    """Turn a driver log into "file:line: message" lines with the offending lines numbered.

    Messages about the same line share one excerpt; a "candidates are:" list is folded
    under its error; where the driver names no file (Mesa's string 0) the other files
    with that line are listed once per line and the reason is said once at the end."""
    records: list = []          # [raw] or [s, line, col, msg, candidates]
    for raw in log.strip().splitlines():
        m = _MSG.match(raw.strip())
        if not m:
            records.append([raw.strip()])
            continue
        s, line, col, msg = int(m.group(1)), int(m.group(2)), m.group(3), m.group(4)
        head = records[-1] if records and len(records[-1]) > 1 else None
        cand = _CANDIDATE.fullmatch(msg)
        if (cand and head is not None and head[:3] == [s, line, col]
                and head[3].rstrip().endswith("candidates are:")):
            head[4].append(cand.group(1).strip())
            continue
        records.append([s, line, col, msg, []])

    texts = {p: _lines(p) for p in source.files}
    parts = [f"{stage} shader failed to compile or link:"]
    groups: list = []           # consecutive messages about one line: (where, [text lines])
    pinned: dict = {}           # line -> the file a string-0 message there was found in
    for r in records:
        if len(r) == 1:
            groups.append((None, [f"  {r[0]}"]))
            continue
        s, line, col, msg, cands = r
        path, line = source.locate(s, line)
        if path is None:
            groups.append((None, [f"  {s}:{line}{'(' + col + ')' if col else ''}: {msg}"]))
            continue
        others: list[Path] = []
        if s == 0 and len(source.files) > 1:
            path, others = _mesa_string0(source.files, texts, line, msg)
            if not others:
                pinned[line] = path
            elif pinned.get(line) in [path] + others:
                # an earlier message on this line named an identifier found in one file;
                # Mesa's messages about one expression share its line
                path, others = pinned[line], []
        out = [f"{path}:{line}{':' + col if col else ''}: {msg}"]
        if cands:
            out.extend(_pack(cands))
        where = (path, line, tuple(others))
        if groups and groups[-1][0] == where:
            groups[-1][1].extend(out)
        else:
            groups.append((where, out))
    guessed = False
    for where, out in groups:
        parts.extend(out)
        if where is None:
            continue
        path, line, others = where
        lines = texts[path]
        for k in range(max(1, line - context), min(len(lines), line + context) + 1):
            mark = ">" if k == line else " "
            parts.append(f"  {mark}{k:5d} | {lines[k - 1]}")
        for o in others:
            guessed = True
            parts.append(f"  (or {o}:{line}: line {line} of another file, see the note below)")
            parts.append(f"  >{line:5d} | {texts[o][line - 1]}")
    if guessed:
        parts.append("note: the driver names no file for the messages followed by \"(or ...)\" "
                     "(Mesa reports them in source string 0): the file first named is glpipe's guess")
    return "\n".join(parts)


def _pack(items: list[str], width: int = 100, indent: str = "      ") -> list[str]:
    """``items`` joined by "; " into lines of about ``width``, never splitting an item."""
    lines, cur = [], ""
    for it in items:
        if cur and len(indent) + len(cur) + 2 + len(it) > width:
            lines.append(indent + cur + ";")
            cur = it
        else:
            cur = f"{cur}; {it}" if cur else it
    return lines + [indent + cur]


def _lines(path: Path) -> list[str]:
    try:
        return read_text(path, "shader file", ShaderError).splitlines()
    except ShaderError:     # gone or replaced since the compile: show the message alone
        return []


_QUOTED = re.compile(r"[`'\"]([A-Za-z_]\w*)'")


def _mesa_string0(files, texts, line: int, msg: str) -> tuple[Path, list[Path]]:
    """Where a message reported in source string 0 really is.

    Mesa reports many expression errors ("`x' undeclared", "no function with name 'f'")
    with source string 0 whatever ``#line`` said (its parser's location merge drops the
    string number), though the line number is right. So every file with that many lines
    is a candidate; one whose line contains the quoted identifier wins, else string 0
    stays first and the others are listed.
    """
    cands = [p for p in files if len(texts[p]) >= line] or [files[0]]
    names = _QUOTED.findall(msg)
    if names:
        hit = [p for p in cands
               if any(re.search(rf"\b{re.escape(n)}\b", texts[p][line - 1]) for n in names)]
        if hit:
            cands = hit
    if files[0] in cands:
        return files[0], [p for p in cands if p != files[0]]
    return cands[0], cands[1:]


# ------------------------------------------------------------------ watching the files
# Linux filesystem types whose changes made on this machine inotify reports (statfs f_type):
# ext2/3/4, xfs, btrfs, tmpfs, overlayfs, f2fs, zfs, ramfs. A network or FUSE filesystem (NFS,
# 9p, virtiofs, a host's edits seen in a VM) may change a file with no event here: its files
# are stat'ed on every render instead.
_LOCAL_FS = {0xEF53, 0x58465342, 0x9123683E, 0x01021994, 0x794C7630, 0xF2F52010, 0x2FC12FC1, 0x858458F6}
# IN_MODIFY | IN_ATTRIB (utime, chmod, the link count of a file replaced by a rename or
# deleted) | IN_CLOSE_WRITE | IN_DELETE_SELF | IN_MOVE_SELF
_WATCH_MASK = 0x2 | 0x4 | 0x8 | 0x400 | 0x800
_IN_IGNORED = 0x8000
_MAX_WATCHES = 512


class FileWatch:
    """Whether any of a set of files may have changed, from inotify events instead of a stat per
    file: ``watch(files)`` (under ``lock``) adds the files and says whether all of them are
    watched (Linux, a local filesystem, inotify available, fewer than _MAX_WATCHES); ``seen``
    counts the batches of events read so far (``poll()`` reads what arrived), so a caller that
    noted ``seen`` after checking its files' stamps needs no stat while it is unchanged.
    Any event at all counts, for any watched file: the caller then stats its own files again."""

    def __init__(self):
        import threading
        self.lock = threading.Lock()
        self.seen = 0
        self._fd = None           # the inotify descriptor; -1: not available in this process
        self._poll = None
        self._wds: set = set()
        self._fs: dict = {}       # directory -> whether its filesystem is local

    def _start(self) -> bool:
        if self._fd is None:
            self._fd = -1
            if not sys.platform.startswith("linux"):
                return False
            try:
                import ctypes
                import select
                libc = ctypes.CDLL(None, use_errno=True)
                fd = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
                if fd < 0:
                    return False
                self._libc, self._statfs_buf = libc, ctypes.create_string_buffer(256)
                self._poll = select.poll()
                self._poll.register(fd, select.POLLIN)
                self._fd = fd
            except (OSError, AttributeError):
                return False
        return self._fd >= 0

    def _local(self, path: str) -> bool:
        d = os.path.dirname(path)
        known = self._fs.get(d)
        if known is None:
            ok = self._libc.statfs(os.fsencode(d), self._statfs_buf) == 0
            f_type = int.from_bytes(self._statfs_buf.raw[:8], sys.byteorder) & 0xFFFFFFFF
            known = self._fs[d] = ok and f_type in _LOCAL_FS
        return known

    def watch(self, files) -> bool:
        """Add a watch on each of ``files`` (strings) as it is now (a file replaced since is
        watched anew). The caller holds ``lock``."""
        if not self._start():
            return False
        for f in files:
            if not self._local(f) or len(self._wds) >= _MAX_WATCHES:
                return False
            wd = self._libc.inotify_add_watch(self._fd, os.fsencode(f), _WATCH_MASK)
            if wd < 0:
                return False
            self._wds.add(wd)
        return True

    def poll(self) -> None:
        """Read the events that arrived (``seen`` + 1 if any). The caller holds ``lock``."""
        if self._fd is None or self._fd < 0 or not self._poll.poll(0):
            return
        self.seen += 1
        while True:
            try:
                data = os.read(self._fd, 65536)
            except BlockingIOError:
                return
            i = 0
            while i + 16 <= len(data):         # struct inotify_event: wd, mask, cookie, len, name
                wd, mask, _cookie, n = (int.from_bytes(data[i + k:i + k + 4], sys.byteorder) for k in (0, 4, 8, 12))
                if mask & _IN_IGNORED:          # the file is gone (its watch with it)
                    self._wds.discard(wd)
                i += 16 + n

    def _after_fork(self) -> None:
        # a child shares the parent's inotify queue: reading it would take the parent's events
        if self._fd is not None and self._fd >= 0:
            try:
                os.close(self._fd)
            except OSError:
                pass
        self.__init__()


WATCH = FileWatch()
os.register_at_fork(after_in_child=WATCH._after_fork)
