"""``glpipe batch`` and the parallel gallery: a pool of worker processes with one GL
context each gives the same images as rendering one scene at a time in this process."""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe.tools.batch import render_batch  # noqa: E402
from glpipe.tools.cli import main  # noqa: E402

EX = ROOT / "examples"

SCENE = """\
description = "{desc}"
width = 48
height = 48
background = [0.05, 0.05, 0.1]

[camera]
eye = [0.0, 1.0, 4.0]
target = [0.0, 0.0, 0.0]

[[lights]]
position = [3.0, 4.0, 5.0]
diffuse = {light}
specular = [1.0, 1.0, 1.0]

[[objects]]
mesh = "{mesh}"
material = {{ ambient = [0.2, 0.2, 0.2], diffuse = {colour}, specular = [0.5, 0.5, 0.5], shininess = 20.0 }}
shading = "{shading}"
rotate = [20.0, 30.0, 0.0]
"""

VARIANTS = [
    ("sphere", "gouraud", "[0.8, 0.2, 0.1]", "[1.0, 1.0, 1.0]"),
    ("torus", "phong", "[0.1, 0.7, 0.2]", "[0.9, 0.9, 0.6]"),
    ("cube", "flat", "[0.2, 0.3, 0.9]", "[1.0, 0.8, 0.8]"),
    ("barn", "phong", "[0.7, 0.6, 0.2]", "[0.8, 1.0, 0.8]"),
]


def png(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


@pytest.fixture
def scenes(tmp_path) -> list[Path]:
    d = tmp_path / "scenes"
    d.mkdir()
    out = []
    for i, (mesh, shading, colour, light) in enumerate(VARIANTS):
        p = d / f"s{i}_{mesh}.toml"
        p.write_text(SCENE.format(desc=f"scene {i}", mesh=mesh, shading=shading, colour=colour,
                                  light=light), encoding="utf-8")
        out.append(p)
    return out


def test_batch_jobs_2_matches_single_process_renders(gl_context, scenes, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["batch", *map(str, scenes), "-o", str(out), "--size", "48x48", "--jobs", "2"])
    captured = capsys.readouterr()
    assert rc == 0, captured.out + captured.err
    for p in scenes:
        expected = glpipe.render(glpipe.load_scene(p), 48, 48, backend="gl").color[..., :3]
        got = png(out / f"{p.stem}.png")
        assert got.shape == (48, 48, 3)
        assert np.array_equal(got, expected), p.name
    assert "rendered 4 of 4 scenes" in captured.out
    # stderr is not a TTY here: plain progress lines, in the order of the scene list
    lines = [ln for ln in captured.err.splitlines() if ln.startswith("glpipe batch: [")]
    assert [ln.split()[3] for ln in lines] == [p.stem for p in scenes]
    assert not [f for f in out.iterdir() if f.name.endswith(".tmp")]


def test_render_batch_uses_worker_processes_and_keeps_order(gl_context, scenes, tmp_path):
    seen = []
    results = render_batch(scenes, tmp_path / "o", size=(48, 48), backend="both", jobs=2,
                           on_result=lambda done, total, i, r: seen.append((done, total, i)))
    assert [r["scene"] for r in results] == [p.stem for p in scenes]
    assert all(r["ok"] and r["error"] is None for r in results), results
    pids = {r["pid"] for r in results}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2       # rendered in the workers
    assert sorted(i for _d, _t, i in seen) == [0, 1, 2, 3]
    assert [d for d, _t, _i in seen] == [1, 2, 3, 4] and {t for _d, t, _i in seen} == {4}
    for r, p in zip(results, scenes):
        scene = glpipe.load_scene(p)
        gl = glpipe.render(scene, 48, 48, backend="gl")
        ref = glpipe.render(scene, 48, 48, backend="reference")
        assert r["figures"] == glpipe.compare(gl, ref, **glpipe.testing.comparison.policy_for(scene)).as_dict()
        assert [Path(f).name for f in r["paths"]] == [f"{p.stem}.{k}.png" for k in ("gl", "reference", "diff")]
        assert np.array_equal(png(r["paths"][1]), ref.color[..., :3])


def test_broken_scene_is_reported_and_the_others_render(gl_context, scenes, tmp_path, capsys):
    broken = scenes[0].parent / "broken.toml"
    broken.write_text(scenes[0].read_text().replace('mesh = "sphere"', 'mesh = "spere"'))
    missing = scenes[0].parent / "missing.toml"
    paths = [scenes[0], broken, scenes[1], missing, scenes[2]]
    out = tmp_path / "out"
    rc = main(["batch", *map(str, paths), "-o", str(out), "--jobs", "2", "--backend", "reference"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" not in captured.out + captured.err
    assert "rendered 3 of 5 scenes" in captured.out and "2 failed" in captured.out
    err_lines = [ln for ln in captured.out.splitlines() if ln.startswith("ERROR")]
    assert len(err_lines) == 2
    assert "broken" in err_lines[0] and "objects[0].mesh" in err_lines[0] and "sphere" in err_lines[0]
    assert "missing" in err_lines[1] and "no such scene file" in err_lines[1]
    for p in (scenes[0], scenes[1], scenes[2]):
        assert png(out / f"{p.stem}.png").shape == (48, 48, 3)
    assert not (out / "broken.png").exists() and not (out / "missing.png").exists()


def test_same_stem_twice_is_refused(scenes, tmp_path, capsys):
    other = tmp_path / "elsewhere"
    other.mkdir()
    twin = other / scenes[0].name
    twin.write_text(scenes[0].read_text())
    assert main(["batch", str(scenes[0]), str(twin), "-o", str(tmp_path / "o"), "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert "would write the same files" in err and "Traceback" not in err


def _figures(rows):
    return [{k: v for k, v in r.items() if not k.endswith("_ms")} for r in rows]


def test_gallery_jobs_2_same_results_as_jobs_1(gl_context, tmp_path, capsys):
    picks = [EX / "red_in_green.toml", EX / "barn_textured.toml", EX / "shading_models.toml",
             EX / "torus_spot.toml"]
    rows = {}
    for jobs in (1, 2):
        out = tmp_path / f"g{jobs}"
        rc = main(["gallery", *map(str, picks), "-o", str(out), "--size", "48x48", "--jobs", str(jobs)])
        assert rc == 0, capsys.readouterr().out
        rows[jobs] = json.loads((out / "results.json").read_text())
        assert [r["scene"] for r in rows[jobs]] == [p.stem for p in picks]
        assert (out / "index.html").is_file()
    capsys.readouterr()
    assert _figures(rows[1]) == _figures(rows[2])
    for r in rows[2]:
        for kind in ("gl", "reference", "diff"):
            assert np.array_equal(png(tmp_path / "g1" / f"{r['scene']}.{kind}.png"),
                                  png(tmp_path / "g2" / f"{r['scene']}.{kind}.png"))


def test_batch_on_a_local_dask_cluster(gl_context, scenes, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    t0 = time.perf_counter()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster, timeout=30) as client:
        results = render_batch(scenes + [scenes[0].parent / "missing.toml"], tmp_path / "d",
                               size=(48, 48), backend="gl", client=client)
        # the CLI connecting to a running scheduler: --dask ADDRESS
        rc = main(["batch", str(scenes[0]), "-o", str(tmp_path / "a"), "--size", "48x48",
                   "--dask", cluster.scheduler_address])
        assert rc == 0, capsys.readouterr().out
    assert time.perf_counter() - t0 < 60
    assert [r["scene"] for r in results] == [p.stem for p in scenes] + ["missing"]
    assert [r["ok"] for r in results] == [True] * 4 + [False]
    assert "no such scene file" in results[-1]["error"]
    assert os.getpid() not in {r["pid"] for r in results}
    for p in scenes:
        expected = glpipe.render(glpipe.load_scene(p), 48, 48, backend="gl").color[..., :3]
        assert np.array_equal(png(tmp_path / "d" / f"{p.stem}.png"), expected), p.name
    assert np.array_equal(png(tmp_path / "a" / f"{scenes[0].stem}.png"),
                          png(tmp_path / "d" / f"{scenes[0].stem}.png"))


def test_batch_cli_dask_local(scenes, tmp_path, capsys):
    pytest.importorskip("distributed")
    out = tmp_path / "o"
    rc = main(["batch", *map(str, scenes[:2]), "-o", str(out), "--dask-local", "2",
               "--backend", "reference", "--size", "32x32"])
    captured = capsys.readouterr()
    assert rc == 0, captured.out + captured.err
    assert "local cluster, 2 workers" in captured.out
    for p in scenes[:2]:
        assert png(out / f"{p.stem}.png").shape == (32, 32, 3)


def test_workers_see_the_callers_environment_now(gl_context, scenes, tmp_path, monkeypatch):
    """Workers fork from a server started earlier; $GLPIPE_SHADERS set since must count."""
    render_batch(scenes[:2], tmp_path / "warm", size=(16, 16), jobs=2)     # the server runs
    sh = tmp_path / "sh"
    assert main(["shaders", "export", str(sh)]) == 0
    frag = sh / "vertex_lit.frag"
    text = frag.read_text(encoding="utf-8")
    # the one-sided objects' line (SINGLE_SIDED) and the two-sided one
    line, line2 = "f_color = vec4(SCREEN(v_color), 1.0);", "f_color = vec4(SCREEN(gl_FrontFacing ? v_color : v_color_back), 1.0);"
    assert line in text and line2 in text, "vertex_lit.frag changed: update the edit this test makes"
    edited = text.replace(line, "f_color = vec4(1.0 - SCREEN(v_color), 1.0);").replace(
        line2, "f_color = vec4(1.0 - SCREEN(gl_FrontFacing ? v_color : v_color_back), 1.0);")
    frag.write_text(edited, encoding="utf-8")
    monkeypatch.setenv("GLPIPE_SHADERS", str(sh))
    results = render_batch(scenes[:2], tmp_path / "o", size=(48, 48), jobs=2)
    assert all(r["ok"] for r in results), results
    p = scenes[0]                                   # gouraud: vertex_lit.frag
    mine = glpipe.render(glpipe.load_scene(p), 48, 48, backend="gl").color[..., :3]
    assert np.array_equal(png(tmp_path / "o" / f"{p.stem}.png"), mine)
    monkeypatch.delenv("GLPIPE_SHADERS")
    shipped = glpipe.render(glpipe.load_scene(p), 48, 48, backend="gl").color[..., :3]
    assert not np.array_equal(mine, shipped)


# ------------------------------------------------------------ workers die with the parent
def _children_of() -> dict[int, set[int]]:
    """ppid -> pids of the live (non-zombie) processes, from /proc (psutil if installed)."""
    try:
        import psutil
    except ImportError:
        psutil = None
    kids: dict[int, set[int]] = {}
    if psutil is not None:
        for p in psutil.process_iter(["ppid", "status"]):
            if p.info["status"] != psutil.STATUS_ZOMBIE:
                kids.setdefault(p.info["ppid"], set()).add(p.pid)
        return kids
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if state not in ("Z", "X"):
            kids.setdefault(int(ppid), set()).add(int(d))
    return kids


def _descendants(pid: int) -> set[int]:
    kids, found, todo = _children_of(), set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), ()):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def _alive(pids) -> set[int]:
    live = set().union(*_children_of().values())
    return {p for p in pids if p in live}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_the_parent_takes_the_workers_forkserver_and_tracker_with_it(scenes, tmp_path):
    """Before: the workers blocked on a queue they hold both ends of, and kept the fork
    server and the resource tracker alive with them, forever."""
    import signal
    import subprocess
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # a slow render (the reference at a large size), so the workers are busy when the parent dies
    cmd = [sys.executable, "-c", "import sys; from glpipe.tools.cli import main; sys.exit(main())",
           "batch", *map(str, scenes), "-o", str(tmp_path / "out"), "-j", "2",
           "--backend", "reference", "--size", "1500x1500"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        family: set[int] = set()
        # parent -> fork server + resource tracker; fork server -> the two workers
        while time.monotonic() < deadline and len(family) < 4:
            family = _descendants(proc.pid)
            time.sleep(0.1)
        assert len(family) >= 4, f"the batch did not start its workers: {family}"
        time.sleep(0.5)              # the workers are inside their first render
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 15      # generous: the machine may be loaded
        while _alive(family) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(family), f"processes left behind by the killed batch: {_alive(family)}"
    finally:
        if proc.poll() is None:
            proc.kill()
        try:
            os.killpg(proc.pid, signal.SIGKILL)   # only this test's own session
        except ProcessLookupError:
            pass


def test_ctrl_c_while_the_fork_server_preloads_prints_no_traceback(tmp_path):
    """Ctrl-C signals the whole process group, the fork server included, and the server
    spends its first second importing numpy, moderngl and glpipe with Python's default
    SIGINT handler: `glpipe batch` interrupted then printed the server's KeyboardInterrupt
    traceback under its own "interrupted". The server must ignore SIGINT from its start
    (read from /proc while it preloads), and the workers forked from it must still take
    SIGINT as KeyboardInterrupt, as before."""
    import subprocess
    if sys.platform != "linux":
        pytest.skip("reads /proc/PID/status")
    code = (
        "import os, signal\n"
        "from glpipe.tools import batch\n"
        "if batch.start_method() != 'forkserver':\n"
        "    print('SKIP'); raise SystemExit\n"
        "ex = batch.worker_pool(1)\n"
        "def server():\n"
        "    for d in os.listdir('/proc'):\n"
        "        try:\n"
        "            status = open(f'/proc/{d}/status').read()\n"
        "            cmd = open(f'/proc/{d}/cmdline', 'rb').read()\n"
        "        except OSError:\n"
        "            continue\n"
        "        if f'PPid:\\t{os.getpid()}\\n' in status and b'forkserver' in cmd:\n"
        "            return status\n"
        "status = server()\n"
        "if status is None:\n"
        "    print('server ignores SIGINT: not started by the pool, so by its first task')\n"
        "else:\n"
        "    ignored = int(status.split('SigIgn:')[1].split()[0], 16)\n"
        "    print('server ignores SIGINT:', bool(ignored >> (signal.SIGINT - 1) & 1))\n"
        "print('worker handler default:', ex.submit(signal.getsignal, signal.SIGINT).result()"
        " is signal.default_int_handler)\n"
        "ex.shutdown()\n")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    if r.stdout.strip() == "SKIP":
        pytest.skip("no forkserver start method here")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "server ignores SIGINT: True" in r.stdout, r.stdout
    assert "worker handler default: True" in r.stdout, r.stdout


def test_a_ctrl_c_while_the_workers_start_is_held_back_until_they_have():
    """Interrupted while a worker was being started, the batch left before the worker had
    read its arguments, and the worker died printing FileNotFoundError (its semaphores were
    gone). The pool's first submits run under sigint_deferred: the Ctrl-C is raised after."""
    import signal
    from glpipe.tools.batch import sigint_deferred
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with sigint_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)                  # the handler runs between bytecodes
            reached.append("after the signal")
    assert reached == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_output_over_another_scenes_texture_is_refused_before_writing(scenes, tmp_path, capsys):
    """Scene s1's texture lives in the output folder under the name scene s0's image gets:
    refused before any scene renders, naming both scenes; the texture is left as it was."""
    out = tmp_path / "o"
    out.mkdir()
    texture = out / f"{scenes[0].stem}.png"
    Image.fromarray(np.full((4, 4, 3), (10, 200, 30), np.uint8)).save(texture)
    before = texture.read_bytes()
    textured = scenes[1].read_text() + f'\n[[objects.textures]]\nsource = "{texture.as_posix()}"\nuse = "color"\n'
    scenes[1].write_text(textured)
    assert main(["batch", *map(str, scenes), "-o", str(out), "--jobs", "1", "--backend", "reference"]) != 0
    err = capsys.readouterr().err
    assert str(scenes[0]) in err and str(scenes[1]) in err and "nothing was written" in err, err
    assert texture.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == [texture.name]
