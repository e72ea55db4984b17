"""The benchmark scripts that print the issue's targets still run end to end, at toy sizes:
a script that stops with an error reports nothing (benchmarks/views.py did so for a stop when
compare's default mode changed). Their figures are not checked here; timings are never tests."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

SCRIPTS = [
    ("views.py", ["--views", "3", "--size", "32", "--repeat", "1", "--no-pyrender"],
     "identical to glpipe's within the policy for all 3 views"),
    ("glsl_model.py", ["--size", "32", "--runs", "1"], "equal"),
    ("builtins_sweep.py", ["--n", "300", "--markdown", "pow", "normalize(vec3)"], "| `pow` | 2,400 | 100.0000 | 0 |"),
    ("small_frames.py", ["--rounds", "1", "--frames", "2"], "| sphere-10k | 512² | textured |"),
    ("reference_threads.py", ["--frames", "1", "--threads", "2", "sphere-1k:64:gouraud"], "| sphere-1k 64² gouraud |"),
    ("reference_processes.py", ["--frames", "1", "--processes", "2", "--min-pixels", "0", "sphere-1k:64:gouraud"],
     "| yes | yes |"),
    ("mipmaps.py", ["--size", "32", "--tessellation", "4", "--frames", "1"], "| linear_mipmap_linear |"),
    ("blending.py", ["--sizes", "32", "--frames", "1"], "| quads-4 | 32² |"),
    ("conformance_property.py", ["--scenes", "2", "--backends", "reference,default", "--size", "24x16"],
     "llvmpipe"),
    ("dask_jobs.py", ["--jobs", "4", "--views", "2", "--size", "16", "--repeat", "1"], "| 2 workers |"),
]


@pytest.mark.parametrize("script,args,expect", SCRIPTS, ids=[s for s, _, _ in SCRIPTS])
def test_benchmark_script_runs(script, args, expect):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert expect in run.stdout, run.stdout[-2000:]
