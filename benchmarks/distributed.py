"""Jobs per second on Dask's distributed scheduler (glpipe.distributed) with 1 and 2 workers,
against a local loop doing the same work in this process, measured side by side in one run:

  local loop          render_job(job) for each job here: render_views, PNG encoding, hashing
                      and the atomic writes, exactly a worker's work, without Dask
  render_views only   glpipe.render_views(scene, cameras) for each job: the frames alone
  1 worker, 2 workers run_jobs on a LocalCluster of that many worker processes (1 thread
                      each), the manifest written, every job rendered (redo=True)

Every configuration renders the same jobs (default 200 jobs of 10 views each at 64x64, four
example scenes in turn) after a warm-up round (the GL context made, the scenes loaded on
every worker). llvmpipe runs one thread per context everywhere (LP_NUM_THREADS=1, unless
--lp-threads says otherwise), so 2 workers against 1 is the scaling of worker processes.
The per-job overhead is (1 worker's seconds - the local loop's) / jobs. Best of --repeat.

    PYTHONPATH=. .venv/bin/python benchmarks/distributed.py [--jobs 200] [--views 10] [--size 64] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# run as a script, this file's folder is sys.path[0], and this file would shadow the
# `distributed` package itself
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
sys.path.insert(0, str(ROOT))

SCENES = ["sphere_30_45_25.toml", "torus_spot.toml", "barn.toml", "red_in_green.toml"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=200)
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--lp-threads", default="1", help="LP_NUM_THREADS for every GL context (default 1)")
    ap.add_argument("--trim", help="MALLOC_TRIM_THRESHOLD_ for the workers (Dask's nanny sets 65536)")
    args = ap.parse_args(argv)
    os.environ["LP_NUM_THREADS"] = args.lp_threads      # before any GL context, here or in a worker

    import glpipe
    from glpipe.distributed import Job, job_cameras, local_cluster, render_job, run_jobs

    scenes = [str(ROOT / "examples" / s) for s in SCENES]
    jobs = [Job(scene=scenes[i % len(scenes)], output=f"j{i:04d}", cameras=args.views,
                size=(args.size, args.size)) for i in range(args.jobs)]
    warm = [Job(scene=s, output=f"warm{i}", cameras=1, size=(args.size, args.size)) for i, s in enumerate(scenes)]
    tmp = Path(tempfile.mkdtemp(prefix="glpipe-bench-distributed-"))
    cluster_kw = {}
    if args.trim is not None:
        cluster_kw["env"] = {"MALLOC_TRIM_THRESHOLD_": args.trim}
    rows = {}
    in_worker = {}      # the jobs' own seconds on their workers (the manifest's), summed
    job_cpu = {}        # the jobs' threads' CPU seconds (the manifest's cpu_seconds), summed
    client_cpu = {}     # this process's CPU seconds during run_jobs: the client and the scheduler
    try:
        def local_loop():
            out = tmp / "local"
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            t0 = time.perf_counter()
            cpu = 0.0
            for j in jobs:
                e = render_job(j, out)
                if "error" in e:
                    raise SystemExit(f"job {j.id} failed: {e['error']}")
                cpu += e["cpu_seconds"]
            return time.perf_counter() - t0, cpu

        def best_local(name):
            runs = [local_loop() for _ in range(args.repeat)]
            rows[name], job_cpu[name] = min(runs)

        loaded = {s: glpipe.load_scene(s) for s in scenes}

        def views_only():
            t0 = time.perf_counter()
            for j in jobs:
                scene = loaded[j.scene]
                glpipe.render_views(scene, job_cameras(j, scene), args.size, args.size)
            return time.perf_counter() - t0

        for j in warm:
            render_job(j, tmp / "warm-local")
        best_local("local loop")
        rows["render_views only"] = min(views_only() for _ in range(args.repeat))
        for n in (1, 2):
            with local_cluster(n, **cluster_kw) as client:
                client.wait_for_workers(n, timeout=120)
                # warm every worker: each renders every scene once (its context, its scene cache)
                for w in range(n):
                    addr = sorted(client.scheduler_info()["workers"])[w]
                    futs = [client.submit(render_job, j, str(tmp / f"warm{n}"), key=f"warm-{n}-{w}-{j.id}",
                                          workers=[addr], pure=False) for j in warm]
                    client.gather(futs)
                best = None
                for r in range(args.repeat):
                    out = tmp / f"cluster{n}-{r}"
                    t0, c0 = time.perf_counter(), time.process_time()
                    report = run_jobs(jobs, out, client, redo=True)
                    dt, dc = time.perf_counter() - t0, time.process_time() - c0
                    if not report.ok:
                        raise SystemExit(f"{len(report.failed)} job(s) failed: {report.failed[0]['error']}")
                    if best is None or dt < best[0]:
                        best = (dt, sum(e["seconds"] for e in report.rendered),
                                sum(e["cpu_seconds"] for e in report.rendered), dc)
                    shutil.rmtree(out, ignore_errors=True)
                rows[f"{n} worker{'s' if n > 1 else ''}"] = best[0]
                name = f"{n} worker{'s' if n > 1 else ''}"
                in_worker[name], job_cpu[name], client_cpu[name] = best[1:]
        best_local("local loop (again)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    n = len(jobs)
    try:
        load = "%.1f %.1f %.1f" % os.getloadavg()
    except OSError:
        load = "?"
    print(f"{n} jobs of {args.views} views at {args.size}x{args.size}, LP_NUM_THREADS={args.lp_threads}, "
          f"{os.cpu_count()} CPUs, load average {load}; best of {args.repeat}")
    print()
    print("| configuration | seconds | jobs/s | ms/job | ms/job on the worker | job thread CPU ms/job "
          "| client + scheduler CPU ms/job |")
    print("|---|---:|---:|---:|---:|---:|---:|")

    def ms(d, name):
        return f"{1000 * d[name] / n:.2f}" if name in d else ""
    for name, s in rows.items():
        print(f"| {name} | {s:.3f} | {n / s:.1f} | {1000 * s / n:.2f} | {ms(in_worker, name)} | "
              f"{ms(job_cpu, name)} | {ms(client_cpu, name)} |")
    local = min(rows["local loop"], rows["local loop (again)"])
    print()
    speedup = rows["1 worker"] / rows["2 workers"]
    overhead = 1000 * (rows["1 worker"] - local) / n
    print(f"2 workers / 1 worker: {speedup:.2f}x (target >= 1.8x)")
    print(f"per-job overhead of 1 worker over the local loop: {overhead:.2f} ms/job (target <= 5 ms)")
    # one worker runs its jobs one after another: what its wall time has beyond the jobs' own
    # seconds is the scheduler's, the transfers' and the client's (the manifest) per job
    gap = 1000 * (rows["1 worker"] - in_worker["1 worker"]) / n
    slower = 1000 * (in_worker["1 worker"] - local) / n
    print(f"  of which between jobs (scheduler, transfers, client): {gap:.2f} ms/job; "
          f"the job itself slower on the worker than here: {slower:.2f} ms/job")
    return 0


if __name__ == "__main__":
    sys.exit(main())
