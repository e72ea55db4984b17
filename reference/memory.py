"""How much memory a reference render may take, and the allocator settings its temporaries
want: not a pipeline stage, but what ``render.FrameBuffer`` checks before it allocates.

``available_memory()``: the least of the free physical memory, the room under RLIMIT_AS and
the room under the process's cgroup's memory limit (v1 or v2, every ancestor);
``room_for(need)``: the same from a recent reading when the need is small beside it;
``tune_allocator()``: glibc's malloc trim and mmap thresholds raised once per process.
"""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path

from glpipe.errors import UsageError

# Where the memory controller's files are, and this process's cgroup (tests point them
# at a folder of their own).
CGROUP_ROOT = "/sys/fs/cgroup"
PROC_SELF = "/proc/self"
_UNLIMITED = 1 << 60          # cgroup v1 writes "no limit" as about 2^63


def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        return None
    return int(text) if text.isdigit() else None


def _stat_field(path: str, key: str) -> int | None:
    """A figure from a "key value" file (memory.stat, /proc/meminfo, /proc/self/status)."""
    try:
        lines = Path(path).read_text(encoding="ascii", errors="replace").splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.replace(":", " ").split()
        if len(parts) >= 2 and parts[0] == key and parts[1].isdigit():
            return int(parts[1]) * (1024 if parts[2:3] == ["kB"] else 1)
    return None


def _free_physical() -> int | None:
    avail = _stat_field("/proc/meminfo", "MemAvailable")   # free plus reclaimable page cache
    if avail is not None:
        return avail
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _address_space_headroom() -> int | None:
    """RLIMIT_AS (``ulimit -v``) minus what this process has mapped already."""
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, ValueError, OSError):
        return None
    if soft == resource.RLIM_INFINITY or soft < 0:
        return None
    used = _stat_field(f"{PROC_SELF}/status", "VmSize") or 0
    return max(soft - used, 0)


def _cgroup_headroom() -> int | None:
    """memory.max - memory.current (v2), or the hierarchical limit - usage (v1), of this
    process's cgroup and its ancestors, counting inactive page cache as reclaimable."""
    try:
        lines = Path(PROC_SELF, "cgroup").read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return None
    best = None

    def take(limit, used, reclaimable):
        nonlocal best
        if limit is None or used is None or limit >= _UNLIMITED:
            return
        room = max(limit - used + (reclaimable or 0), 0)
        best = room if best is None else min(best, room)

    for line in lines:
        hier, _, rest = line.partition(":")
        controllers, _, path = rest.partition(":")
        rel = path.strip().lstrip("/")
        if hier == "0" and controllers == "":                       # v2
            for mount in (CGROUP_ROOT, os.path.join(CGROUP_ROOT, "unified")):
                d = os.path.join(mount, rel)
                # the limits of every ancestor apply; the namespace's root is the mount
                while True:
                    limit = _read_int(os.path.join(d, "memory.max"))     # None: "max"
                    if limit is not None:
                        take(limit, _read_int(os.path.join(d, "memory.current")),
                             _stat_field(os.path.join(d, "memory.stat"), "inactive_file"))
                    if os.path.normpath(d) == os.path.normpath(mount):
                        break
                    d = os.path.dirname(d)
        elif "memory" in controllers.split(","):                   # v1
            mount = os.path.join(CGROUP_ROOT, "memory")
            d = os.path.join(mount, rel)
            if not os.path.isdir(d):       # a container sees its own cgroup as the mount
                d = mount
            stat = os.path.join(d, "memory.stat")
            limit = _stat_field(stat, "hierarchical_memory_limit")
            if limit is None:
                limit = _read_int(os.path.join(d, "memory.limit_in_bytes"))
            take(limit, _read_int(os.path.join(d, "memory.usage_in_bytes")),
                 _stat_field(stat, "total_inactive_file"))
    return best


_FREE = "free memory"
_AS_ROOM = "room under the address-space limit (RLIMIT_AS, ulimit -v)"
_CGROUP_ROOM = "room under the cgroup's memory limit (memory.max or memory.limit_in_bytes)"


def available_memory() -> tuple[int, str] | None:
    """(bytes, which limit) this process may still allocate: the least of the free physical
    memory, the room under RLIMIT_AS and the room under its cgroup's memory limit; None
    when none can be read."""
    return _least([(_free_physical(), _FREE), (_address_space_headroom(), _AS_ROOM),
                   (_cgroup_headroom(), _CGROUP_ROOM)])


def _least(readings) -> tuple[int, str] | None:
    found = [(v, what) for v, what in readings if v is not None]
    return min(found) if found else None


# Reading the free memory and the cgroup's room takes a handful of /proc and cgroup files,
# 0.2-0.8 ms in a render here (each read is a few syscalls; the cgroup's memory.stat is
# computed by the kernel), a tenth of a small frame. A render that needs at most
# 1/MEMORY_MARGIN of what a reading less than MEMORY_RECHECK_S old found goes by that reading
# (taken with the same CGROUP_ROOT and PROC_SELF); any other reads them again. The room under
# RLIMIT_AS (a getrlimit, and /proc/self/status only when a limit is set) is read every time.
MEMORY_RECHECK_S = 0.25
MEMORY_MARGIN = 4
_last_reading: dict = {}


def room_for(need: int) -> tuple[int, str] | None:
    """available_memory() for a render needing ``need`` bytes, the slow part from a recent
    reading when the need is small beside it (see MEMORY_RECHECK_S)."""
    key, now = (CGROUP_ROOT, PROC_SELF), time.monotonic()
    last = _last_reading.get("slow")
    if last is not None and last[0] == key and now - last[1] < MEMORY_RECHECK_S \
            and (last[2] is None or need * MEMORY_MARGIN <= last[2][0]):
        slow = last[2]
    else:
        slow = _least([(_free_physical(), _FREE), (_cgroup_headroom(), _CGROUP_ROOM)])
        _last_reading["slow"] = (key, now, slow)
    return _least([slow or (None, ""), (_address_space_headroom(), _AS_ROOM)])


# glibc's malloc hands the free top of its heap back to the kernel once it passes the trim
# threshold (by default twice the largest block freed lately: a few MB at the small frames),
# and the next temporaries fault those pages in again, zeroed: 1,355 minor faults and ~1.5 ms
# of system time in a 5 ms 1k-triangle 256² Gouraud frame, 8,400 faults and 11-13 ms in a
# 45 ms 512² textured one (getrusage, one thread), every frame, and inside one frame as well.
# A frame's temporaries are a few hundred NumPy arrays below 32 MB, so a fixed trim threshold of
# MALLOC_TRIM_BYTES and mmap threshold of MALLOC_MMAP_BYTES (glibc's own ceiling for its
# dynamic one) keep them in the heap and reuse its pages: no faults after the first frame.
# The cost is up to MALLOC_TRIM_BYTES of freed memory kept per malloc arena (the calling
# thread's and each pool worker's). Set on the first reference render, for the process (malloc
# has one set of thresholds); GLPIPE_REFERENCE_MALLOC=0, or a MALLOC_*_ / glibc.malloc tunable
# of the user's own, leaves glibc's settings alone.
MALLOC_ENV = "GLPIPE_REFERENCE_MALLOC"
MALLOC_TRIM_BYTES = 64 << 20
MALLOC_MMAP_BYTES = 32 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3          # glibc's <malloc.h>
_GLIBC_MALLOC_ENV = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_",
                     "MALLOC_MMAP_MAX_")
_allocator: dict = {}            # the outcome of tune_allocator's first call per not_the_users
_allocator_lock = threading.Lock()


def tune_allocator(not_the_users: dict | None = None) -> bool:
    """Raise glibc's malloc trim and mmap thresholds once per process (see MALLOC_TRIM_BYTES);
    True when they are raised, False where they are left (not glibc, GLPIPE_REFERENCE_MALLOC=0,
    the user's own malloc tunables). ``not_the_users``: {variable: value} set by the program
    that started this process, not by the user (a Dask nanny's MALLOC_TRIM_THRESHOLD_=65536),
    which do not count as the user's own."""
    key = tuple(sorted((not_the_users or {}).items()))
    with _allocator_lock:
        if True not in _allocator.values() and key not in _allocator:
            _allocator[key] = _set_malloc_thresholds(dict(key))
        return True in _allocator.values()


def _set_malloc_thresholds(not_the_users: dict) -> bool:
    text = os.environ.get(MALLOC_ENV, "").strip()
    if text not in ("", "0", "1"):
        raise UsageError(f"{MALLOC_ENV}={text!r}: give 1 (raise glibc's malloc trim and mmap thresholds "
                         "so a frame's temporaries reuse freed pages, the default) or 0 (leave them)")
    users = [k for k in _GLIBC_MALLOC_ENV if k in os.environ
             and str(not_the_users.get(k, "")) != os.environ[k]]
    if text == "0" or users or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None)              # the C library this process runs on
    except OSError:
        return False
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return False                          # musl, macOS, Windows: their own allocators
    mallopt = libc.mallopt
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # the mmap threshold first: setting either fixes both (glibc stops adjusting them itself)
    return mallopt(_M_MMAP_THRESHOLD, MALLOC_MMAP_BYTES) == 1 and mallopt(_M_TRIM_THRESHOLD, MALLOC_TRIM_BYTES) == 1
