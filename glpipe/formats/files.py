"""Files glpipe writes: every write (images, goldens, reports, index.html, results.json)
goes through here.

A write goes to a temporary file in the target's own folder (so the final rename never
crosses filesystems), named ``.<name>.<host>-<pid>-<random>.tmp`` (two processes, even
on two machines sharing the folder, never share one), is fsynced, and replaces the
target in one ``os.replace``, and the folder is fsynced after it (POSIX), so the rename
survives a crash too. A reader sees the old file or the new one, never a
truncated one; a failed write (a full disk, an exception, Ctrl-C) removes its temporary
file and leaves the old target as it was; a killed process's temporary file is removed
by the next write of the same target on the same machine.

``AtomicSet`` replaces several files as one step as far as a filesystem allows: every
new file is written completely first, then all are renamed in the caller's order, so a
failure while writing leaves the whole previous set in place.

Images are written in the format their extension names (``IMAGE_FORMATS``); an unknown
or missing extension is refused with the list. Outputs that are one of the run's inputs
are refused by ``refuse_inputs``.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import os
import re
import secrets
import shutil
import socket
import threading
from pathlib import Path
from typing import Iterable

import numpy as np

from glpipe.errors import GlpipeError, OutputPathError, WriteError

# extension -> Pillow format. JPEG and BMP keep no alpha: RGBA is written as its RGB.
IMAGE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".webp": "WEBP", ".bmp": "BMP",
                 ".tif": "TIFF", ".tiff": "TIFF"}
_NO_ALPHA = {"JPEG", "BMP"}   # BMP: most readers (Pillow too) ignore a 32-bit BMP's alpha
# glpipe's images are compared pixel by pixel: keep them as exact as each format allows
_SAVE_OPTIONS = {"JPEG": {"quality": 95}, "WEBP": {"lossless": True, "exact": True}, "PNG": {}, "BMP": {},
                 "TIFF": {"compression": "tiff_deflate"}}


def _host_tag() -> str:
    return hashlib.sha1(socket.gethostname().encode("utf-8", "surrogateescape")).hexdigest()[:6]


_HOST = _host_tag()


def unique_suffix() -> str:
    """``<host>-<pid>-<random>``: unique among every process writing into one folder."""
    return f"{_HOST}-{os.getpid()}-{secrets.token_hex(4)}"


def _glob_escape(name: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", name)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_owner_dead(name: str) -> bool:
    """Whether a temporary name made by ``unique_suffix`` belongs to a process of this
    machine that no longer runs (another machine's pids cannot be checked: kept)."""
    m = re.search(r"([0-9a-f]{6})-(\d+)-[0-9a-f]{8}(?:\.tmp)?$", name)
    if not m or m.group(1) != _HOST:
        return False
    pid = int(m.group(2))
    return pid != os.getpid() and not _pid_alive(pid)


def remove_stale_temps(path) -> list[Path]:
    """Remove temporary files left beside ``path`` by a dead process of this machine (a glob
    of the folder: O(files in it); ``write_temp`` sweeps each folder once per process instead)."""
    path = Path(path)
    removed = []
    try:
        candidates = list(path.parent.glob(f".{_glob_escape(path.name)}.*.tmp"))
    except OSError:
        return removed
    for tmp in candidates:
        if stale_owner_dead(tmp.name):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
                removed.append(tmp)
    return removed


# (pid, folder) pairs this process has swept of dead writers' temporary files. Once per
# folder and process, not once per write: a glob per write made writing n files into one
# folder O(n^2) (10,000 files: 103 s, the last write 16 ms). A writer that dies after the
# sweep leaves its file for the next process's sweep (or run_jobs' own, at a run's end).
_SWEPT: set = set()
_SWEPT_LOCK = threading.Lock()


def sweep_folder_once(folder) -> list[Path]:
    """Remove every temporary file in ``folder`` left by a dead process of this machine, the
    first time this process writes into that folder; later calls return [] at once."""
    key = (os.getpid(), os.path.abspath(folder))     # a forked child sweeps again
    with _SWEPT_LOCK:
        if key in _SWEPT:
            return []
        _SWEPT.add(key)
    removed = []
    try:
        with os.scandir(folder) as entries:
            candidates = [e.name for e in entries if e.name.startswith(".") and e.name.endswith(".tmp")]
    except OSError:
        return removed
    for name in candidates:
        if stale_owner_dead(name):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(os.path.join(folder, name))
                removed.append(Path(folder) / name)
    return removed


def check_output(path) -> Path:
    """The output ``path`` as a Path, refused up front when it cannot be a file: empty, a
    folder (``-o /tmp``), or under a path that is a file."""
    if path is None or str(path) == "":
        raise OutputPathError("the output path is empty; name a file, e.g. -o out.png")
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{path}: is a folder; name a file in it, like {path / 'out.png'}")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputPathError(f"{path}: {parent} is a file, not a folder; choose another output path")
            break
    return path


def _describe(e: OSError) -> str:
    return e.strerror or str(e)


def _mkdir_parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError(f"{path}: cannot create its folder {path.parent} ({_describe(e)})", e.errno) from None


def _write_all(f, data: bytes) -> None:
    f.write(data)


def write_temp(path, data: bytes, writer=None, fsync: bool = True) -> Path:
    """Write ``data`` completely to a new temporary file beside ``path`` and return it
    (not yet renamed: ``os.replace(tmp, path)`` or an ``AtomicSet`` does that). On any
    failure the temporary file is removed and nothing else changed.

    ``writer(file, data)`` does the writing (a test seam)."""
    path = check_output(path)
    _mkdir_parent(path)
    sweep_folder_once(path.parent)
    tmp = path.with_name(f".{path.name}.{unique_suffix()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)   # honours the umask
    except OSError as e:
        raise WriteError(f"{path}: cannot write here ({_describe(e)}); choose a folder you can write to",
                         e.errno) from None
    try:
        with os.fdopen(fd, "wb") as f:
            (writer or _write_all)(f, data)
            f.flush()
            # without it, a power cut after the rename can leave an empty file where the
            # old one was (delayed allocation); the rename is made durable after it
            # (``fsync_dir``)
            if fsync:
                os.fsync(f.fileno())
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and not isinstance(e, WriteError):
            kept = ("the previous file is unchanged" if os.path.lexists(path)
                    else "nothing was written")
            fix = ("; free space on that disk or write elsewhere"
                   if e.errno in (errno.ENOSPC, errno.EDQUOT) else "")
            raise WriteError(f"{path}: writing failed ({_describe(e)}); {kept}{fix}",
                             e.errno) from e
        raise
    return tmp


# errors of fsync on a folder that mean "this filesystem or platform cannot", not "it failed"
_DIR_SYNC_UNSUPPORTED = {errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EBADF, errno.EACCES,
                         errno.EPERM, errno.EISDIR, errno.EROFS}


def fsync_dir(folder) -> None:
    """fsync a folder, so a rename in it survives a crash (POSIX: a rename is an entry in the
    folder, which fsync of the file does not write). Skipped where folders cannot be opened
    (Windows) or the filesystem does not sync them; a real I/O error is a WriteError."""
    if os.name == "nt":
        return
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as e:
        if e.errno in _DIR_SYNC_UNSUPPORTED:
            return
        raise WriteError(f"{folder}: cannot open the folder to sync it ({_describe(e)})", e.errno) from None
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in _DIR_SYNC_UNSUPPORTED:
            raise WriteError(f"{folder}: syncing the folder failed ({_describe(e)}); the file was "
                             "renamed but may not survive a crash", e.errno) from None
    finally:
        os.close(fd)


def _replace(tmp: Path, path: Path, fsync: bool = True) -> None:
    try:
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise WriteError(f"{path}: cannot replace it ({_describe(e)}); the previous file is "
                         "unchanged", e.errno) from None
    if fsync:
        fsync_dir(path.parent)


def write_bytes(path, data: bytes, writer=None, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (see the module's docstring)."""
    path = Path(path)
    _replace(write_temp(path, data, writer, fsync), path, fsync)
    return path


def write_text(path, text: str, fsync: bool = True) -> Path:
    return write_bytes(path, text.encode("utf-8"), fsync=fsync)


def copy_file(source, path) -> Path:
    """Copy ``source`` to ``path`` atomically, with its permission bits and times (as
    ``shutil.copy2``, which writes the target in place)."""
    source, path = Path(source), Path(path)
    try:
        data = source.read_bytes()
    except OSError as e:
        raise GlpipeError(f"{source}: cannot read it ({_describe(e)})") from None
    tmp = write_temp(path, data)
    try:
        shutil.copystat(source, tmp)
    except OSError:
        pass            # a filesystem without modes or times: the copy is still whole
    _replace(tmp, path)
    return path


def image_format(path) -> str:
    """The Pillow format ``path``'s extension names; an OutputPathError listing the
    supported extensions otherwise."""
    ext = Path(path).suffix.lower()
    fmt = IMAGE_FORMATS.get(ext)
    if fmt is None:
        what = f"{ext!r} is not an image format glpipe writes" if ext else "has no extension"
        raise OutputPathError(f"{path}: {what}; end the name with one of "
                              f"{', '.join(IMAGE_FORMATS)} (the extension picks the format)")
    return fmt


def image_format_checked(path) -> Path:
    """``check_output`` and ``image_format`` in one: a Path glpipe can write an image to."""
    path = check_output(path)
    image_format(path)
    return path


def encode_image(image: np.ndarray, fmt: str = "PNG") -> bytes:
    """An (H, W), (H, W, 3) or (H, W, 4) uint8 image encoded in memory (so a failure
    while encoding writes nothing). RGBA keeps its alpha except in JPEG."""
    from PIL import Image
    arr = np.ascontiguousarray(image)
    if arr.dtype != np.uint8:
        raise GlpipeError(f"images are written from uint8 arrays, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 4 and fmt in _NO_ALPHA:
        arr = np.ascontiguousarray(arr[..., :3])
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format=fmt, **_SAVE_OPTIONS.get(fmt, {}))
    return buf.getvalue()


def save_image(path, image: np.ndarray, writer=None, fsync: bool = True) -> Path:
    """Write ``image`` atomically in the format ``path``'s extension names."""
    path = check_output(path)
    return write_bytes(path, encode_image(image, image_format(path)), writer, fsync)


def save_png(path, image: np.ndarray) -> Path:
    """Kept for callers of the PNG-only days: the extension decides, as in ``save_image``."""
    return save_image(path, image)


# ------------------------------------------------------------------ a frame's other images
DEPTH_PNG_MAX = 65535


def encode_array(array: np.ndarray) -> bytes:
    """``array`` in NumPy's .npy format (dtype and shape kept; no pickled objects)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def encode_depth_png(depth_window: np.ndarray) -> bytes:
    """(H, W) window depth in [0, 1] -> a 16-bit greyscale PNG of round(depth * 65535)."""
    from PIL import Image
    d = np.clip(np.nan_to_num(np.asarray(depth_window, np.float64), nan=1.0), 0.0, 1.0)
    q = np.rint(d * DEPTH_PNG_MAX).astype(np.uint16)
    buf = io.BytesIO()
    # a uint16 array is Pillow's mode I;16, which it writes as a 16-bit greyscale PNG
    Image.fromarray(np.ascontiguousarray(q.astype("<u2"))).save(buf, format="PNG")
    return buf.getvalue()


def load_depth_png(path) -> np.ndarray:
    """A depth PNG written by ``Frame.save(path, "depth")`` -> (H, W) float32 window depth."""
    from PIL import Image
    with Image.open(path) as im:
        q = np.asarray(im).astype(np.float64)
    return (q / DEPTH_PNG_MAX).astype(np.float32)


def save_frame_image(path, frame, what: str = "color") -> Path:
    """Write ``frame``'s ``what`` ("color", "depth" or a pass name) atomically in the format
    the extension names; see ``glpipe.Frame.save``."""
    path = check_output(path)
    return write_bytes(path, encode_frame_image(path, frame, what))


def encode_frame_image(path, frame, what: str = "color") -> bytes:
    """The bytes ``save_frame_image`` writes to ``path``, made in memory."""
    from glpipe.frame import PASSES
    path = Path(path)
    ext = path.suffix.lower()
    if what == "color":
        data = encode_array(frame.color) if ext == ".npy" else encode_image(frame.color, image_format(path))
    elif what == "depth":
        if ext not in (".npy", ".png"):
            raise OutputPathError(f"{path}: depth is written as .png (16-bit) or .npy; "
                                  "end the name with one of them")
        data = encode_array(frame.depth) if ext == ".npy" else encode_depth_png(frame.depth)
    elif what == "linear_depth":
        if ext != ".npy":
            raise OutputPathError(f"{path}: linear_depth is written as .npy (float32 distances); "
                                  "end the name with .npy")
        data = encode_array(frame.linear_depth())
    elif what in PASSES:
        value = getattr(frame, what)
        if value is None:
            raise GlpipeError(f"{path}: this frame has no {what} pass; render it with "
                              f"passes=({what!r},)")
        if ext != ".npy":
            raise OutputPathError(f"{path}: the {what} pass is written as .npy (its int32 or float32 "
                                  "values kept exactly); end the name with .npy")
        data = encode_array(value)
    else:
        raise GlpipeError(f"Frame.save: unknown image {what!r}; use color, depth, linear_depth "
                          f"or one of {', '.join(PASSES)}")
    return data


def beside_paths(image_path, names) -> dict:
    """The files ``glpipe render --passes`` writes beside ``image_path`` (out.png): name ->
    [paths], out.<pass>.npy for each pass, out.depth.png and out.depth.npy for "depth"."""
    image_path = Path(image_path)
    stem = image_path.with_suffix("")
    out = {}
    for n in names:
        exts = (".png", ".npy") if n == "depth" else (".npy",)
        out[n] = [stem.with_name(f"{stem.name}.{n}{e}") for e in exts]
    return out


def save_frame_set(image_path, frame, names) -> list[Path]:
    """The colour image at ``image_path`` and ``beside_paths(image_path, names)``, replaced
    as one set (``AtomicSet``): a failure leaves every previous file as it was."""
    image_path = check_output(image_path)
    paths = [image_path]
    with AtomicSet() as s:
        for n, targets in beside_paths(image_path, names).items():
            for t in targets:
                s.add_bytes(t, encode_frame_image(t, frame, n))
                paths.append(t)
        s.add_bytes(image_path, encode_image(frame.color[..., :3], image_format(image_path)))
    return paths


# ------------------------------------------------------------------ several files at once
class AtomicSet:
    """New versions of several files, replaced together::

        with AtomicSet() as s:
            s.add_bytes(out / "index.html", page)
            s.add_bytes(out / "results.json", data)     # renamed last
        # leaving the block without an exception renames them all, in the order added

    Every file is complete on disk before the first rename, so a failure while writing
    (a full disk) leaves the previous set untouched; the renames that follow do not
    allocate space. ``add_file`` adopts a file already written elsewhere on the same
    filesystem (a staging folder)."""

    def __init__(self):
        self._pending: list[tuple[Path, Path, bool]] = []   # (source, target, source is a temp)

    def add_bytes(self, path, data: bytes) -> None:
        path = Path(path)
        self._pending.append((write_temp(path, data), path, True))

    def add_file(self, source, path, fsync: bool = True) -> None:
        """Adopt ``source`` (fsynced now, unless told it already is) as ``path``'s new version."""
        source = Path(source)
        if fsync:
            try:
                fd = os.open(source, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            except OSError as e:
                raise WriteError(f"{source}: cannot sync it ({_describe(e)})", e.errno) from None
        self._pending.append((source, check_output(path), False))

    def commit(self) -> None:
        pending, self._pending = self._pending, []
        for i, (src, dst, _) in enumerate(pending):
            try:
                os.replace(src, dst)
            except OSError as e:
                self._pending = pending[i + 1:]
                self.abort()
                raise WriteError(f"{dst}: cannot replace it ({_describe(e)})", e.errno) from None
        # the renames made durable once all are done: each target folder synced once
        for folder in dict.fromkeys(dst.parent for _, dst, _ in pending):
            fsync_dir(folder)

    def abort(self) -> None:
        for src, _, temp in self._pending:
            if temp:
                with contextlib.suppress(OSError):
                    os.unlink(src)
        self._pending = []

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            self.commit()
        else:
            self.abort()
        return False


def make_staging_dir(parent, label: str) -> Path:
    """A new private folder ``parent/.<label>.<host>-<pid>-<random>`` to render into before
    an ``AtomicSet`` moves the files into ``parent``; folders of dead processes of the same
    label are removed first."""
    parent = Path(parent)
    with contextlib.suppress(OSError):
        for old in parent.glob(f".{_glob_escape(label)}.*"):
            if old.is_dir() and not old.is_symlink() and stale_owner_dead(old.name):
                shutil.rmtree(old, ignore_errors=True)
    d = parent / f".{label}.{unique_suffix()}"
    try:
        d.mkdir(parents=True)
    except OSError as e:
        raise WriteError(f"{parent}: cannot create a folder in it ({_describe(e)})", e.errno) from None
    return d


# ----------------------------------------------------------------------- outputs vs inputs
def path_key(p: Path):
    """(device, inode) for an existing file (hard links, symlinks and case-insensitive
    names alike, as os.path.samefile), else the resolved path."""
    for q in (p, p.resolve(strict=False)):   # "new/../a.png" is a.png once new/ is made
        try:
            st = q.stat()
            return ("inode", st.st_dev, st.st_ino)
        except OSError:
            pass
    return ("path", str(p.resolve(strict=False)))


def refuse_inputs(outputs: Iterable, inputs: Iterable, what: str = "output") -> None:
    """Raise OutputPathError if any of ``outputs`` is the same file as one of ``inputs``
    (a scene, texture, mesh, shader or image the run reads), before anything is written.
    One stat per path, so a gallery of hundreds of scenes checks in linear time."""
    known = {}
    for p in inputs:
        if p is not None and str(p) != "":
            known.setdefault(path_key(Path(p)), Path(p))
    for out in outputs:
        if out is None or str(out) == "":
            continue
        hit = known.get(path_key(Path(out)))
        if hit is not None:
            raise OutputPathError(f"{out}: the {what} would overwrite {hit}, an input of this run; "
                                  "choose another output path")
