"""Milliseconds per file of glpipe.formats.files.write_bytes as one folder fills (no fsync):
each write sweeps dead writers' temporary files only at its process's first write into the
folder, so the time per file stays flat (a sweep per write made n files O(n^2): 10,000 files
took 103 s, the last write 16 ms).

    PYTHONPATH=. .venv/bin/python benchmarks/folder_writes.py [--files 10000] [--dir /tmp]
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from glpipe.formats import files


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", type=int, default=10000)
    ap.add_argument("--dir", help="where the folder is made (default: the system's temporary folder)")
    args = ap.parse_args(argv)
    d = Path(tempfile.mkdtemp(prefix="glpipe-bench-writes-", dir=args.dir))
    n = args.files
    marks = sorted({0, n // 10, n // 2, n - 1})
    try:
        t = time.perf_counter()
        for i in range(n):
            t0 = time.perf_counter()
            files.write_bytes(d / f"v{i:06d}.png", b"x" * 200, fsync=False)
            if i in marks:
                print(f"file {i + 1:>6}: {(time.perf_counter() - t0) * 1e3:.3f} ms")
        print(f"{n} files into one folder: {time.perf_counter() - t:.2f} s")
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
