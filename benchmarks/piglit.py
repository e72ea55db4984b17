"""piglit's GLSL execution tests on llvmpipe and on the reference's CPU model.

    GLPIPE_PIGLIT=/path/to/piglit PYTHONPATH=. python benchmarks/piglit.py [--json OUT] [FOLDER...]
    GLPIPE_PIGLIT=/path/to/piglit PYTHONPATH=. python benchmarks/piglit.py --generated GENDIR
    ... --generated GENDIR --tolerance-zero [-k atan] [--fs-only] [--version 1.10]

Runs every ``.shader_test`` under ``tests/spec/glsl-1.10`` ... ``glsl-4.60``'s ``execution/``
folders (or the folders given, relative to the checkout) with ``glpipe.testing.shader_test`` on
both backends and prints, per folder: tests, run (by both backends), skipped by reason, pass
on llvmpipe, pass on the model, and model == llvmpipe (the model's probed pixels equal the
driver's). piglit's files are read where they are; nothing of them is copied into glpipe.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import time
import traceback
from pathlib import Path

FOLDERS = ("glsl-1.10", "glsl-1.20", "glsl-1.30", "glsl-1.40", "glsl-1.50", "glsl-3.30", "glsl-4.00",
           "glsl-4.10", "glsl-4.20", "glsl-4.30", "glsl-4.40", "glsl-4.50", "glsl-4.60")


def reason_class(reason: str) -> str:
    """A skip reason without its file:line, for the table."""
    r = re.sub(r"\s*\([^()]*\.shader_test:\d+\)$", "", reason)
    r = re.sub(r"[^\s]*\.shader_test:\d+:\s*", "", r)
    if r.startswith("the CPU model:"):
        m = re.search(r"\((the built-in \w+)\) is not supported", r) or \
            re.search(r"(the built-in \w+\(\)) \(SPIR-V \w+\) is not supported", r) or \
            re.search(r"(the built-in \w+ [\w_]+|writing gl_\w+|Op\w+|[a-z][^:;(]{8,80}) (?:is|are) not supported", r)
        return "model: " + (m.group(1) if m else r[15:90])
    if r.startswith("the command"):
        return "command `" + " ".join(r.split("`")[1].split()[:2]) + " ...`"
    if r.startswith("rewritten to GLSL"):
        return "rewritten to GLSL 3.30 core, the shader no longer compiles"
    if r.startswith("the extension"):
        return "extension " + r.split()[2]
    if r.startswith("`enable") or r.startswith("`disable"):
        return "state " + r.split()[1].rstrip("`")
    return r[:90]


_TOLERANCE = re.compile(r"^(\s*uniform\s+float\s+tolerance\s+)\S+", re.M)


def tolerance_zero_copy(path: str, folder: str) -> str:
    """A copy of piglit's test in ``folder`` whose ``tolerance`` uniforms are all 0.0: each float
    result then passes only when it equals the expected float32, so the colour shows whether the
    value was rounded or approximated as the test's expectation (the copy is never kept)."""
    src = Path(path)
    dst = Path(folder) / src.name
    dst.write_text(_TOLERANCE.sub(r"\g<1>0.0", src.read_text(encoding="utf-8", errors="replace")))
    return str(dst)


def one(path: str, name: str, tolerance_zero: bool = False) -> dict:
    """One test on both backends -> its record (in the worker process)."""
    from glpipe.testing import shader_test as st
    if tolerance_zero:
        import tempfile
        with tempfile.TemporaryDirectory(prefix="glpipe-piglit-") as tmp:
            return one(tolerance_zero_copy(path, tmp), name)
    try:
        cmp = st.run(path, "both")
        gl, ref = cmp.gl, cmp.reference
        return {"test": name, "gl": gl.status, "gl_reason": gl.reason, "ref": ref.status,
                "ref_reason": ref.reason, "equal": cmp.equal, "difference": cmp.first_difference}
    except Exception as e:           # a crash of the runner or the model: counted, shown
        return {"test": name, "gl": "?", "gl_reason": "", "ref": "CRASH",
                "ref_reason": f"{type(e).__name__}: {e}"[:300], "equal": None, "difference": "",
                "traceback": traceback.format_exc()[-1500:]}


class _Isolated:
    """Tests run in one worker process (spawned: it starts GL itself), replaced when a test kills
    it (Mesa's compiler crashes on glsl-fs-inline-explosion) or runs past the timeout."""

    def __init__(self, timeout, tolerance_zero=False):
        self.timeout = timeout
        self.tolerance_zero = tolerance_zero
        self.pool = None

    def run(self, path, name):
        import concurrent.futures as cf
        import multiprocessing as mp
        if self.pool is None:
            self.pool = cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))
        fut = self.pool.submit(one, path, name, self.tolerance_zero)
        try:
            return fut.result(timeout=self.timeout)
        except (cf.process.BrokenProcessPool, cf.TimeoutError) as e:
            for p in list(getattr(self.pool, "_processes", {}).values()):
                p.kill()
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None
            what = "ran past the timeout" if isinstance(e, cf.TimeoutError) else "the process died"
            return {"test": name, "gl": "CRASH", "gl_reason": what, "ref": "CRASH", "ref_reason": what,
                    "equal": None, "difference": ""}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="*")
    ap.add_argument("--json", help="write every test's result here")
    ap.add_argument("--limit", type=int, default=0, help="at most this many tests per folder")
    ap.add_argument("--generated", metavar="DIR",
                    help="instead: the fs- and vs- tests of GLSL 1.10-1.50 that piglit's "
                         "generated_tests/gen_builtin_uniform_tests.py wrote under DIR (run it in DIR; "
                         "under numpy 2 with np.set_printoptions(legacy='1.25') first)")
    ap.add_argument("--tolerance-zero", action="store_true",
                    help="with --generated: run each test with its `tolerance` uniforms set to 0.0 "
                         "(in a temporary copy) and list the tests whose pixels differ between the backends")
    ap.add_argument("-k", dest="keyword", action="append", default=[],
                    help="only tests whose file name contains this (repeatable: any of them)")
    ap.add_argument("--stage", choices=("fs", "vs"), help="with --generated: only this stage's tests")
    ap.add_argument("--version", action="append", default=[],
                    help="with --generated: only this GLSL version (1.10 ... 1.50; repeatable)")
    ap.add_argument("--timeout", type=float, default=300, help="seconds a test may take (then: a crash)")
    ap.add_argument("-v", "--verbose", action="store_true", help="each test's outcome on stderr")
    args = ap.parse_args(argv)
    root = os.environ.get("GLPIPE_PIGLIT")
    if not root:
        print("set GLPIPE_PIGLIT to a piglit checkout (github.com/Igalia/piglit or Mesa's)", file=sys.stderr)
        return 2
    root = Path(root)
    from glpipe.testing import shader_test as st
    folders = [root / f for f in args.folders] if args.folders else \
        [root / "tests" / "spec" / f / "execution" for f in FOLDERS]
    pick = None
    if args.generated:
        root = Path(args.generated)
        folders = [root / "spec" / f"glsl-{v}" / "execution" / "built-in-functions"
                   for v in (args.version or ("1.10", "1.20", "1.30", "1.40", "1.50"))]
        pick = (args.stage + "-",) if args.stage else ("fs-", "vs-")
    runner = _Isolated(args.timeout, args.tolerance_zero)
    rows, records = [], []
    skips_all = collections.Counter()
    t0 = time.time()
    for folder in folders:
        if not folder.is_dir():
            continue
        tests = st.collect([folder])
        if pick:
            tests = [t for t in tests if t.name.startswith(pick)]
        if args.keyword:
            tests = [t for t in tests if any(k in t.name for k in args.keyword)]
        if args.limit:
            tests = tests[:args.limit]
        c = collections.Counter()
        skips = collections.Counter()
        for path in tests:
            rec = runner.run(str(path), str(path.relative_to(root)))
            records.append(rec)
            if args.verbose:
                print(f"{rec['test']}: gl {rec['gl']} ref {rec['ref']} equal {rec['equal']} "
                      f"{(rec['gl_reason'] or rec['ref_reason'])[:150]}", file=sys.stderr, flush=True)
            c["tests"] += 1
            skip = rec["gl"] == "SKIP" and rec["gl_reason"] or rec["ref"] in ("SKIP", "CRASH") and \
                ("crash: " + rec["ref_reason"][:60] if rec["ref"] == "CRASH" else rec["ref_reason"])
            if rec["gl"] == "SKIP":
                skips[reason_class(rec["gl_reason"])] += 1
            elif rec["ref"] in ("SKIP", "CRASH"):
                skips[("crash: " + rec["ref_reason"][:50]) if rec["ref"] == "CRASH"
                      else reason_class(rec["ref_reason"])] += 1
            else:
                c["run"] += 1
            c["gl_pass"] += rec["gl"] == "PASS"
            c["ref_pass"] += rec["ref"] == "PASS"
            c["equal"] += rec["equal"] is True
            c["both_ran_probed"] += rec["equal"] is not None
            del skip
        spec = root / ("spec" if args.generated else "tests/spec")
        name = str(folder.relative_to(spec)) if spec in folder.parents else str(folder)
        rows.append((name, c, skips))
        skips_all.update(skips)
    print(f"| folder | tests | run | skipped | pass on llvmpipe | pass on the model | model == llvmpipe |")
    print("|---|---|---|---|---|---|---|")
    tot = collections.Counter()
    for name, c, skips in rows:
        tot.update(c)
        print(f"| {name} | {c['tests']} | {c['run']} | {c['tests'] - c['run']} | {c['gl_pass']} | "
              f"{c['ref_pass']} | {c['equal']} / {c['both_ran_probed']} |")
    print(f"| **all** | {tot['tests']} | {tot['run']} | {tot['tests'] - tot['run']} | {tot['gl_pass']} | "
          f"{tot['ref_pass']} | {tot['equal']} / {tot['both_ran_probed']} |")
    print()
    print("| skipped because | tests |")
    print("|---|---|")
    for reason, k in skips_all.most_common():
        print(f"| {reason} | {k} |")
    differ = [r for r in records if r["equal"] is False]
    if differ:
        print(f"\n{len(differ)} tests where the model's pixels differ from llvmpipe's"
              + (" (tolerance 0)" if args.tolerance_zero else "") + ":")
        for r in differ:
            print(f"  {r['test']}: gl {r['gl']} model {r['ref']}: {r['difference'][:200]}")
    print(f"\n({len(records)} tests in {time.time() - t0:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(records, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
