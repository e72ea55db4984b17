"""The driver's arithmetic where it depends on the CPU: whether llvmpipe fuses a multiply-add.

gallivm builds the plane evaluation of every interpolated value and depth (lp_bld_interp.c,
``a = a0 + dadx*x + dady*y``) and the viewport transform of a vertex from the vertex shader
(draw_llvm.c) with ``lp_build_fmuladd``, LLVM's ``llvm.fmuladd``, which LLVM lowers to one fused
multiply-add (one rounding) where the target has FMA3 and to a multiply and an add (two
roundings) where it has not. So the same Mesa gives other depths and colours on a CPU without
FMA3, and on one whose FMA3 llvmpipe is told not to use (``GALLIUM_OVERRIDE_CPU_CAPS=sse4.1``
or lower clears it, Mesa's util/u_cpu_detect.c): thousands of depths differ by one unit of the
24-bit buffer per example, and a few colours by a whole checker cell.

The reference follows ``current()``:

* measured: the GL side measures its driver at its first render (``glpipe.gl.calibrate``: a
  depth-only frame of random triangles, whose depths match the reference's bit for bit under
  one choice only) and hands the result to ``use_measured``; later reference renders in the
  process follow the driver last measured;
* otherwise predicted from this machine: FMA3 in /proc/cpuinfo's flags, and not cleared by
  ``GALLIUM_OVERRIDE_CPU_CAPS`` (the values below ``avx``).

``using(Arithmetic(...))`` sets it for the renders of one thread (a context variable), as the
calibration does to render the reference both ways.
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import os
from dataclasses import dataclass
from functools import lru_cache


@dataclass(frozen=True)
class Arithmetic:
    """fused: llvm.fmuladd is one fused multiply-add (plane evaluation, viewport transform).
    source: where the choice came from ("measured on <renderer>", "predicted: ...")."""

    fused: bool = True
    source: str = "default"
    # llvmpipe's SIMD width (lp_native_vector_width): 256 shades two 2x2 quads per vector, 128
    # one, which decides a lookup whose min and mag filters differ (reference.texture.sample_min_mag)
    vector_bits: int = 256


# GALLIUM_OVERRIDE_CPU_CAPS values that clear AVX, and with it FMA3 (u_cpu_detect.c)
_NO_FMA_CAPS = ("nosse", "sse", "sse2", "sse3", "ssse3", "sse4.1")


@lru_cache(maxsize=None)
def _cpu_flags() -> tuple[bool, frozenset | None]:
    """(readable, flags): /proc/cpuinfo's flags (None: it has no flags line), read once:
    they do not change while the process runs, and reading the file at every lookup cost
    ~0.1 ms a call, ten calls a frame (a 1k-triangle 256² frame: ~15 % of it)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return True, frozenset(line.split(":", 1)[1].split())
    except OSError:
        return False, None
    return True, None


@lru_cache(maxsize=None)
def _predicted(caps: str) -> Arithmetic:
    readable, flags = _cpu_flags()
    if not readable:
        return Arithmetic(True, "predicted: /proc/cpuinfo unreadable, FMA3 assumed")
    if caps in _NO_FMA_CAPS:
        return Arithmetic(False, f"predicted: GALLIUM_OVERRIDE_CPU_CAPS={caps} clears FMA3")
    if "fma" not in (flags or ()):
        return Arithmetic(False, "predicted: the CPU has no FMA3")
    return Arithmetic(True, "predicted: the CPU has FMA3")


def predicted() -> Arithmetic:
    caps = os.environ.get("GALLIUM_OVERRIDE_CPU_CAPS", "").strip()
    return _predicted_with_width(caps, os.environ.get("LP_NATIVE_VECTOR_WIDTH", "").strip())


@lru_cache(maxsize=None)
def _predicted_with_width(caps: str, width: str) -> Arithmetic:
    # keyed by the two variables' values: a change of either is a new prediction
    return dataclasses.replace(_predicted(caps), vector_bits=_vector_bits(caps, width))


def predicted_vector_bits(caps: str) -> int:
    """lp_native_vector_width: $LP_NATIVE_VECTOR_WIDTH, else 256 with AVX (not cleared by
    GALLIUM_OVERRIDE_CPU_CAPS), else 128 (gallivm lp_bld_init.c, util/u_cpu_detect.c)."""
    return _vector_bits(caps, os.environ.get("LP_NATIVE_VECTOR_WIDTH", "").strip())


def _vector_bits(caps: str, width: str) -> int:
    if width.isdigit():
        return min(int(width), 256)
    if caps in _NO_FMA_CAPS:
        return 128
    flags = _cpu_flags()[1]
    if flags is None:          # unreadable, or no flags line
        return 256
    return 256 if "avx" in flags else 128


def vector_bits_of(renderer: str) -> int | None:
    """The SIMD width llvmpipe names in its renderer string ("llvmpipe (LLVM 15.0.6, 256 bits)")."""
    import re
    m = re.search(r"(\d+) bits\)", renderer or "")
    return int(m.group(1)) if m else None


_measured: dict = {}            # renderer string -> Arithmetic, the last measured first
_local: contextvars.ContextVar = contextvars.ContextVar("glpipe_reference_arithmetic", default=None)


def use_measured(renderer: str, arithmetic: Arithmetic) -> None:
    _measured.pop(renderer, None)
    _measured[renderer] = arithmetic


def measured(renderer: str) -> Arithmetic | None:
    return _measured.get(renderer)


def current() -> Arithmetic:
    local = _local.get()
    if local is not None:
        return local
    if _measured:
        return next(reversed(_measured.values()))
    return predicted()


@contextlib.contextmanager
def using(arithmetic: Arithmetic):
    token = _local.set(arithmetic)
    try:
        yield arithmetic
    finally:
        _local.reset(token)
