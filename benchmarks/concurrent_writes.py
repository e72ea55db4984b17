"""Two processes replace one gallery's index.html N times each while a third reads it;
prints the writers' errors and the reads that saw an empty or truncated page, then the
cost of one atomic write (temp + fsync + rename) against a plain write_bytes.

    PYTHONPATH=. python benchmarks/concurrent_writes.py [N] [DIR]
"""
from __future__ import annotations

import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path


def rows(tag, n=40):
    return [{"scene": f"{tag}{i}", "description": "d", "renderer": "r", "backend": "b", "ok": True,
             "exact_fraction": 1.0, "max_color_diff": 0, "coverage_a": 1, "coverage_b": 1,
             "coverage_mismatch": 0, "gl_ms": 1.0, "reference_ms": 2.0} for i in range(n)]


def writer(out, tag, n, q):
    from glpipe.tools import gallery
    errors = 0
    for _ in range(n):
        try:
            gallery.write_index(Path(out), rows(tag))
        except OSError:
            errors += 1
    q.put(errors)


def reader(out, stop, q):
    seen = bad = 0
    p = Path(out) / "index.html"
    while not stop.is_set():
        try:
            page = p.read_text()
        except FileNotFoundError:
            continue
        seen += 1
        bad += not page.endswith("</html>")
    q.put((seen, bad))


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    out = sys.argv[2] if len(sys.argv) > 2 else tempfile.mkdtemp()
    ctx = mp.get_context("spawn")
    q, rq, stop = ctx.Queue(), ctx.Queue(), ctx.Event()
    r = ctx.Process(target=reader, args=(out, stop, rq))
    r.start()
    ws = [ctx.Process(target=writer, args=(out, t, n, q)) for t in "ab"]
    for w in ws:
        w.start()
    for w in ws:
        w.join()
    stop.set()
    r.join()
    errors = q.get() + q.get()
    seen, bad = rq.get()
    left = [f for f in os.listdir(out) if f.endswith(".tmp")]
    print(f"{2 * n} index.html writes by 2 processes: {errors} writer errors; {seen} reads, "
          f"{bad} empty or truncated; {len(left)} temporary files left")
    try:
        from glpipe.formats import files
    except ImportError:
        return
    data = os.urandom(200_000)
    for fsync in (False, True):
        t = time.perf_counter()
        for i in range(200):
            files.write_bytes(Path(out) / "x.bin", data, fsync=fsync)
        print(f"write_bytes 200 KB, fsync={fsync}: {(time.perf_counter() - t) / 200 * 1e3:.2f} ms each "
              f"({out})")


if __name__ == "__main__":
    main()
