"""glpipe.distributed and `glpipe batch --cluster`: jobs on a real Dask scheduler and worker
processes (a LocalCluster, and `dask scheduler` + two `dask worker` processes), the manifest,
resuming, verifying, a worker killed with kill -9, a failing job, and Ctrl-C."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

distributed = pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

import glpipe  # noqa: E402
from glpipe.distributed import (MANIFEST, Job, local_cluster, orbit_cameras, read_manifest,  # noqa: E402
                                run_jobs, verify_jobs, worker_stats)
from glpipe.tools.cli import main  # noqa: E402

DASK = Path(sys.executable).parent / "dask"

SCENE = """\
width = 24
height = 24
background = [0.05, 0.05, 0.1]

[camera]
eye = [0.0, 1.0, 4.0]
target = [0.0, 0.0, 0.0]

[[lights]]
position = [3.0, 4.0, 5.0]

[[objects]]
mesh = "{mesh}"
material = {{ ambient = [0.2, 0.2, 0.2], diffuse = {colour}, specular = [0.5, 0.5, 0.5], shininess = 20.0 }}
shading = "{shading}"
"""


def write_scene(folder: Path, name: str, mesh="sphere", shading="phong", colour="[0.8, 0.2, 0.1]") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}.toml"
    p.write_text(SCENE.format(mesh=mesh, shading=shading, colour=colour), encoding="utf-8")
    return p


def png(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def listing(folder: Path) -> set[str]:
    """Every file under ``folder`` (hidden ones too), relative."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def check_outputs_match_manifest(out: Path, jobs) -> None:
    """Every output exists exactly once, nothing else is in the folder (no temporary file), and
    each file's hash is the manifest's."""
    entries = read_manifest(out)
    expected = {MANIFEST}
    for j in jobs:
        e = entries[j.id]
        assert "error" not in e, e
        assert set(e["outputs"]) == set(j.output_names())
        expected |= set(e["outputs"])
        for name, h in e["outputs"].items():
            assert sha(out / name) == h, name
    assert listing(out) == expected


# ------------------------------------------------------------------------ fixtures
def _children() -> set[int]:
    """This process's descendants, less multiprocessing's resource tracker: Python starts one
    per process with the first spawned child, and it lives as long as this process does."""
    out = set()
    for p in psutil.Process().children(recursive=True):
        try:
            if "multiprocessing.resource_tracker" not in " ".join(p.cmdline()):
                out.add(p.pid)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture(scope="module", autouse=True)
def no_leaked_processes():
    """Every scheduler, worker and nanny the tests start is gone at the end (checked with ps)."""
    before = _children()
    yield
    deadline = time.monotonic() + 15
    while True:
        left = _children() - before
        alive = []
        for pid in left:
            try:
                p = psutil.Process(pid)
                if p.status() != psutil.STATUS_ZOMBIE:
                    alive.append(pid)
            except psutil.NoSuchProcess:
                pass
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    ps = subprocess.run(["ps", "-o", "pid,args", "-p", ",".join(map(str, alive))],
                        capture_output=True, text=True).stdout if alive else ""
    assert not alive, f"processes left running:\n{ps}"


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 worker processes, 1 thread each."""
    with local_cluster(2) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("scenes")
    return {"sphere": write_scene(d, "sphere"),
            "torus": write_scene(d, "torus", mesh="torus", shading="gouraud", colour="[0.1, 0.7, 0.2]"),
            "cube": write_scene(d, "cube", mesh="cube", shading="flat", colour="[0.2, 0.3, 0.9]")}


# --------------------------------------------------------------------------- tests
def test_jobs_on_a_local_cluster_give_the_local_renders(gl_context, client, scenes, tmp_path):
    out = tmp_path / "out"
    cams = [glpipe.Camera(eye=(0.0, 1.0, 4.0)), glpipe.Camera(eye=(2.0, 0.5, 3.0), fov_y=30.0)]
    torus_scene = glpipe.load_scene(scenes["torus"])
    jobs = [Job(scene=str(scenes["sphere"]), output="sphere/orbit", cameras=3, size=(20, 16)),
            Job(scene=str(scenes["cube"]), output="cube", cameras=cams, passes=("object_id", "normal")),
            Job(scene=torus_scene, output="torus_ref", backend="reference", id="torus in memory"),
            Job(scene=str(scenes["torus"]), output="torus_msaa", samples=4),
            Job(scene=str(ROOT / "examples" / "models" / "vase.obj"), output="vase", size=(24, 20))]
    report = run_jobs(jobs, out, client)
    assert report.ok and not report.skipped, report.failed
    assert sorted(e["job"] for e in report.rendered) == sorted(j.id for j in jobs)
    check_outputs_match_manifest(out, jobs)

    sphere = glpipe.load_scene(scenes["sphere"])
    for i, cam in enumerate(orbit_cameras(sphere.camera, 3)):
        want = glpipe.render(sphere, 20, 16, camera=cam).color
        np.testing.assert_array_equal(png(out / f"sphere/orbit.{i:04d}.png"), want)
    assert not np.array_equal(png(out / "sphere/orbit.0000.png"), png(out / "sphere/orbit.0001.png"))
    cube = glpipe.load_scene(scenes["cube"])
    for i, cam in enumerate(cams):
        want = glpipe.render(cube, camera=cam, passes=("object_id", "normal"))
        np.testing.assert_array_equal(png(out / f"cube.{i:04d}.png"), want.color)
        np.testing.assert_array_equal(np.load(out / f"cube.{i:04d}.object_id.npy"), want.object_id)
        np.testing.assert_array_equal(np.load(out / f"cube.{i:04d}.normal.npy"), want.normal)
    np.testing.assert_array_equal(png(out / "torus_ref.0000.png"),
                                  glpipe.render(torus_scene, backend="reference").color)
    np.testing.assert_array_equal(png(out / "torus_msaa.0000.png"),
                                  glpipe.render(torus_scene, samples=4).color)

    from glpipe.formats.scenefile import load_scene_or_mesh     # a mesh file framed as `render` does
    vase = load_scene_or_mesh(ROOT / "examples" / "models" / "vase.obj", (24, 20))
    np.testing.assert_array_equal(png(out / "vase.0000.png"), glpipe.render(vase, 24, 20).color)

    entries = read_manifest(out)
    assert entries["torus in memory"]["renderer"] == "glpipe reference (NumPy)"
    assert "llvmpipe" in entries["cube"]["renderer"] or entries["cube"]["renderer"]
    assert all(e["seconds"] > 0 for e in entries.values())
    # the scene file and the shaders GL read are the inputs, with their hashes
    files = entries["cube"]["inputs"]["files"]
    assert files[str(scenes["cube"])] == sha(scenes["cube"])
    assert any(p.endswith(".frag") for p in files)


def test_a_worker_loads_a_scene_once_for_many_jobs(client, tmp_path):
    scene = write_scene(tmp_path / "s", "many", mesh="torus")
    before = client.run(worker_stats)
    jobs = [Job(scene=str(scene), output=f"v{i}", cameras=2, size=(16, 16)) for i in range(8)]
    assert run_jobs(jobs, tmp_path / "out", client).ok
    after = client.run(worker_stats)
    loads = sum(after[w]["loads"] - before[w]["loads"] for w in after)
    hits = sum(after[w]["hits"] - before[w]["hits"] for w in after)
    assert 1 <= loads <= len(after), (before, after)     # at most once per worker process
    assert loads + hits == len(jobs)

    # an edited scene file is loaded again, and its jobs are not done any more
    scene.write_text(scene.read_text().replace("0.8, 0.2, 0.1", "0.1, 0.2, 0.8"), encoding="utf-8")
    report = run_jobs(jobs[:1], tmp_path / "out", client)
    assert len(report.rendered) == 1 and not report.skipped
    after2 = client.run(worker_stats)
    assert sum(after2[w]["loads"] - after[w]["loads"] for w in after2) == 1


def test_resubmission_redoes_only_the_jobs_not_complete(client, scenes, tmp_path):
    out = tmp_path / "out"
    jobs = [Job(scene=str(scenes["sphere"]), output=f"j{i}", cameras=2, size=(16, 16)) for i in range(5)]
    assert run_jobs(jobs, out, client).ok
    kept = {n: os.stat(out / n).st_mtime_ns for n in jobs[0].output_names()}
    (out / "j1.0001.png").unlink()                                   # an output gone
    (out / "j2.0000.png").write_bytes((out / "j0.0000.png").read_bytes()[:-7])   # one cut short
    lines = (out / MANIFEST).read_text().splitlines()
    j3 = next(i for i, line in enumerate(lines) if json.loads(line)["job"] == "j3")
    lines[j3] = lines[j3][:len(lines[j3]) // 2]                     # its entry cut (a killed client)
    (out / MANIFEST).write_text("\n".join(lines) + "\n")
    changed = jobs[:4] + [Job(scene=str(scenes["sphere"]), output="j4", cameras=2, size=(16, 20))]

    report = run_jobs(changed, out, client)
    assert sorted(report.skipped) == ["j0"]
    assert sorted(e["job"] for e in report.rendered) == ["j1", "j2", "j3", "j4"]
    assert {n: os.stat(out / n).st_mtime_ns for n in jobs[0].output_names()} == kept   # not rewritten
    check_outputs_match_manifest(out, changed)
    assert png(out / "j4.0000.png").shape[:2] == (20, 16)
    # and a third submission has nothing to do
    again = run_jobs(changed, out, client)
    assert sorted(again.skipped) == [j.id for j in changed] and not again.rendered


def test_a_failing_job_is_reported_and_the_others_render(client, scenes, tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("width = 16\n[[objects]]\nmesh = \"no_such_mesh_anywhere\"\n", encoding="utf-8")
    bad_toml = tmp_path / "bad_syntax.toml"
    bad_toml.write_text("width = = 3\n", encoding="utf-8")
    out = tmp_path / "out"
    jobs = [Job(scene=str(scenes["sphere"]), output="a", size=(16, 16)),
            Job(scene=str(broken), output="broken"),
            Job(scene=str(bad_toml), output="syntax"),
            Job(scene=str(scenes["cube"]), output="b", size=(16, 16))]
    report = run_jobs(jobs, out, client)
    assert not report.ok
    assert sorted(e["job"] for e in report.rendered) == ["a", "b"]
    failed = {e["job"]: e["error"] for e in report.failed}
    assert sorted(failed) == ["broken", "syntax"]
    assert "no_such_mesh_anywhere" in failed["broken"] and str(broken) in failed["broken"]
    assert str(bad_toml) in failed["syntax"] and "line 1" in failed["syntax"]
    assert "Traceback" not in failed["broken"] + failed["syntax"]      # a scene error, not a bug
    assert listing(out) == {MANIFEST, "a.0000.png", "b.0000.png"}
    assert read_manifest(out)["broken"]["error"] == failed["broken"]
    # a fixed scene renders on the next submission; the done jobs are not redone
    broken.write_text(scenes["torus"].read_text(), encoding="utf-8")
    again = run_jobs(jobs, out, client)
    assert sorted(again.skipped) == ["a", "b"] and [e["job"] for e in again.rendered] == ["broken"]
    assert [e["job"] for e in again.failed] == ["syntax"]


def test_an_output_over_one_of_its_jobs_inputs_is_refused_unwritten(client, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    texture = out / "wall.0000.png"
    texture.write_bytes((ROOT / "examples" / "textures" / "barn_wall.png").read_bytes())
    scene = tmp_path / "textured.toml"
    scene.write_text(SCENE.format(mesh="cube", shading="flat", colour="[1, 1, 1]")
                     + f'\n[[objects.textures]]\nsource = "{texture}"\nuse = "diffuse"\n', encoding="utf-8")
    before = texture.read_bytes()
    report = run_jobs([Job(scene=str(scene), output="wall", size=(16, 16)),
                       Job(scene=str(scene), output="other", size=(16, 16))], out, client)
    assert [e["job"] for e in report.failed] == ["wall"] and [e["job"] for e in report.rendered] == ["other"]
    assert str(texture) in report.failed[0]["error"]
    assert texture.read_bytes() == before


def test_verify_re_renders_with_the_reference_and_reports_by_job(client, scenes, tmp_path):
    out = tmp_path / "out"
    jobs = [Job(scene=str(scenes[k]), output=k, cameras=2, size=(24, 24)) for k in ("sphere", "torus", "cube")]
    assert run_jobs(jobs, out, client).ok
    results = verify_jobs(jobs, out, client)
    assert [r["job"] for r in results] == ["sphere", "torus", "cube"]
    assert all(r["ok"] and r["error"] is None for r in results), results
    assert all(v["exact_fraction"] == 1.0 for r in results for v in r["views"])
    # a stored image that is not what the job renders (its manifest hash updated with it, as a
    # wrong driver would have recorded it): only that job, that view is reported
    p = out / "torus.0001.png"
    img = png(p).copy()
    img[5, 7, 0] ^= 0x40
    Image.fromarray(img).save(p)
    lines = [json.loads(x) for x in (out / MANIFEST).read_text().splitlines()]
    for e in lines:
        if e["job"] == "torus":
            e["outputs"]["torus.0001.png"] = sha(p)
    (out / MANIFEST).write_text("".join(json.dumps(e) + "\n" for e in lines))
    results = {r["job"]: r for r in verify_jobs(jobs, out, client)}
    assert results["sphere"]["ok"] and results["cube"]["ok"]
    assert not results["torus"]["ok"]
    assert [v["stored_matches"] for v in results["torus"]["views"]] == [True, False]
    assert len(verify_jobs(jobs, out, client, sample=2)) == 2


def test_cli_cluster_with_a_job_file(client, scenes, tmp_path, capsys):
    jf = tmp_path / "jobs.jsonl"
    rel = os.path.relpath(scenes["sphere"], tmp_path)
    jf.write_text("# two jobs\n"
                  + json.dumps({"scene": rel, "output": "s", "cameras": 3, "size": "16x12"}) + "\n\n"
                  + json.dumps({"id": "cam", "scene": rel, "output": "c",
                                "cameras": [{"eye": [1, 1, 3], "fov_y": 50}], "passes": ["face_id"]}) + "\n",
                  encoding="utf-8")
    out = tmp_path / "out"
    address = client.scheduler.address
    rc = main(["batch", "--cluster", address, "--job-file", str(jf), "-o", str(out), "--verify", "1"])
    cap = capsys.readouterr()
    assert rc == 0, cap.out + cap.err
    assert "rendered 2 job(s), 0 already done, 0 failed" in cap.out
    assert "verified 1 job(s) against the reference: 1 agree" in cap.out
    assert listing(out) == {MANIFEST, "s.0000.png", "s.0001.png", "s.0002.png", "c.0000.png",
                            "c.0000.face_id.npy"}
    assert png(out / "s.0000.png").shape[:2] == (12, 16)
    rc = main(["batch", "--cluster", address, "--job-file", str(jf), "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0 and "all 2 job(s) are done" in cap.out
    # a bad job file line is named with its line number, before anything runs
    jf.write_text(json.dumps({"scene": rel, "output": "x", "colour": 1}) + "\n", encoding="utf-8")
    rc = main(["batch", "--cluster", address, "--job-file", str(jf), "-o", str(out)])
    cap = capsys.readouterr()
    assert rc != 0 and f"{jf}:1" in cap.err and "colour" in cap.err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_dask_scheduler_and_two_dask_worker_processes(scenes, tmp_path, capsys):
    """As on a cluster: `dask scheduler` and two `dask worker` processes on localhost ports,
    one of them with the resource GPU=1 and its EGL device."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, LP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    common = dict(cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **common)]
    try:
        worker = [str(DASK), "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                  "--host", "127.0.0.1", "--death-timeout", "60"]
        procs.append(subprocess.Popen(worker + ["--name", "gpu0", "--resources", "GPU=1"],
                                      **{**common, "env": {**env, "GLPIPE_EGL_DEVICE": "0"}}))
        procs.append(subprocess.Popen(worker + ["--name", "cpu"], **common))
        with distributed.Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=60)
            pids = {info["name"]: c.run(os.getpid, workers=[addr])[addr]
                    for addr, info in c.scheduler_info()["workers"].items()}
        jf = tmp_path / "jobs.jsonl"
        jf.write_text("".join(json.dumps({"scene": str(scenes["torus"]), "output": f"t{i}", "cameras": 10,
                                          "size": [16, 16]}) + "\n" for i in range(6)), encoding="utf-8")
        rc = main(["batch", "--cluster", address, "--job-file", str(jf), "-o", str(tmp_path / "all")])
        cap = capsys.readouterr()
        assert rc == 0, cap.out + cap.err
        used = {int(e["worker"].rsplit(":", 1)[1]) for e in read_manifest(tmp_path / "all").values()}
        assert used == set(pids.values())          # both workers took jobs
        # jobs that need a GPU go only to the worker that has one
        rc = main(["batch", "--cluster", address, "--job-file", str(jf), "-o", str(tmp_path / "gpu"),
                   "--resources", "GPU=1"])
        cap = capsys.readouterr()
        assert rc == 0, cap.out + cap.err
        used = {int(e["worker"].rsplit(":", 1)[1]) for e in read_manifest(tmp_path / "gpu").values()}
        assert used == {pids["gpu0"]}
        for i in range(6):
            assert sha(tmp_path / "all" / f"t{i}.0009.png") == sha(tmp_path / "gpu" / f"t{i}.0009.png")
    finally:
        _stop(procs[1:])
        _stop(procs[:1])


def test_a_worker_killed_mid_job_is_rescheduled_and_every_output_is_whole(client, scenes, tmp_path):
    """On the module's cluster, whose nanny starts a new worker in the killed one's place."""
    out = tmp_path / "out"
    views = 200
    jobs = [Job(scene=str(scenes["torus"]), output=f"k{i}", cameras=views, size=(8, 8)) for i in range(3)]
    killed = {}

    def killer(c):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            for addr, keys in c.processing().items():
                for key in keys:
                    job = str(key).split("-")[2]
                    n = len(list(out.glob(f"{job}.*.png")))
                    if 20 <= n <= views - 80:            # in the middle of its files
                        pid = c.run(os.getpid, workers=[addr])[addr]
                        os.kill(pid, signal.SIGKILL)
                        killed.update(job=job, pid=pid, files=n)
                        # right after: every file at a final name is whole
                        killed["whole"] = all(png(p).shape == (8, 8, 4) for p in out.glob("*.png"))
                        return
            time.sleep(0.02)

    t = threading.Thread(target=killer, args=(client,), daemon=True)
    t.start()
    report = run_jobs(jobs, out, client)
    t.join()
    assert killed, "no worker was caught in the middle of a job (the jobs were too fast?)"
    assert killed["whole"]
    assert report.ok, report.failed
    entries = read_manifest(out)
    assert int(entries[killed["job"]]["worker"].rsplit(":", 1)[1]) != killed["pid"]   # redone elsewhere
    lines = (out / MANIFEST).read_text().splitlines()
    assert sorted(json.loads(x)["job"] for x in lines) == sorted(j.id for j in jobs)   # one entry each
    check_outputs_match_manifest(out, jobs)


def test_ctrl_c_of_the_client_cancels_cleanly(client, scenes, tmp_path, capsys):
    """SIGINT to the whole process group, as a terminal's Ctrl-C: exit code 130, the message,
    no temporary or partial file, no process left."""
    jf = tmp_path / "jobs.jsonl"
    jf.write_text("".join(json.dumps({"scene": str(scenes["sphere"]), "output": f"c{i}", "cameras": 40,
                                      "size": [8, 8]}) + "\n" for i in range(12)), encoding="utf-8")
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT), LP_NUM_THREADS="1")
    # local:1: a local cluster's worker and nanny processes are in the client's process group
    # too, as under a terminal, and one of each is cheaper to start than two
    p = subprocess.Popen([sys.executable, "-m", "glpipe", "batch", "--cluster", "local:1", "--job-file",
                          str(jf), "-o", str(out)], env=env, cwd=tmp_path, start_new_session=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and p.poll() is None:
            if (out / MANIFEST).exists() and (out / MANIFEST).read_text().count("\n") >= 2:
                break
            time.sleep(0.05)
        assert p.poll() is None, p.communicate()
        os.killpg(p.pid, signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 130, stdout + stderr
    assert "interrupted" in stderr and "resume" in stderr
    deadline = time.monotonic() + 10        # a nanny may take a moment to see its worker go
    while (left := [q for q in psutil.process_iter(["pid"]) if _session(q) == p.pid]) and \
            time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, f"processes of the interrupted run still running: {[q.cmdline() for q in left]}"
    files = listing(out)
    assert not [f for f in files if f.endswith(".tmp")], files
    for f in files:
        if f.endswith(".png"):
            assert png(out / f).shape == (8, 8, 4)
    entries = read_manifest(out)
    assert 2 <= len(entries) < 12
    # the same command again (on the module's cluster) renders the rest, and only the rest
    rc = main(["batch", "--cluster", client.scheduler.address, "--job-file", str(jf), "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.out + cap.err
    assert f"rendered {12 - len(entries)} job(s), {len(entries)} already done, 0 failed" in cap.out
    jobs = [Job(scene=str(scenes["sphere"]), output=f"c{i}", cameras=40, size=(8, 8)) for i in range(12)]
    check_outputs_match_manifest(out, jobs)


def _session(proc) -> int | None:
    try:
        return os.getsid(proc.pid)
    except OSError:
        return None


def test_job_definitions_are_checked_with_clear_errors(scenes, capsys):
    from glpipe.errors import UsageError
    with pytest.raises(UsageError, match=r"output '\.\./x' must stay inside"):
        Job(scene=str(scenes["sphere"]), output="../x")
    with pytest.raises(UsageError, match="unknown backend 'vulkan'"):
        Job(scene=str(scenes["sphere"]), output="x", backend="vulkan")
    with pytest.raises(UsageError, match="unknown pass 'albedo'"):
        Job(scene=str(scenes["sphere"]), output="x", passes=("albedo",))
    with pytest.raises(UsageError, match="size must be"):
        Job(scene=str(scenes["sphere"]), output="x", size=(0, 4))
    from glpipe.distributed import check_jobs
    with pytest.raises(UsageError, match="both write x"):
        check_jobs([Job(scene=str(scenes["sphere"]), output="x", id="a"),
                    Job(scene=str(scenes["cube"]), output="x", id="b")])
    assert main(["batch", str(scenes["sphere"]), "-o", "/tmp/never", "--verify"]) != 0
    assert "--verify needs --cluster" in capsys.readouterr().err


def test_a_scene_rewritten_with_its_size_and_mtime_is_loaded_again(tmp_path):
    """cp -p, tar x or rsync -t onto a scene file keep its inode, size and modification time:
    the worker's scene cache and file hashes must still see the new content (keyed on the
    status-change time too, as load_image's cache is). Before, the worker rendered the scene
    it had loaded, and recorded the old file's hash for the new one."""
    from glpipe.distributed import SceneCache
    scene = write_scene(tmp_path, "s", colour="[0.8, 0.2, 0.1]")
    cache = SceneCache()
    job = Job(scene=str(scene), output="x", size=(16, 16), backend="reference")
    first, hashes = cache.get(job)
    st = os.stat(scene)
    time.sleep(0.05)                   # a later ctime on a filesystem with coarse timestamps
    with open(scene, "r+b") as f:      # in place: the same inode
        text = f.read().replace(b"0.8, 0.2, 0.1", b"0.1, 0.2, 0.8")
        f.seek(0)
        f.write(text)
    os.utime(scene, ns=(st.st_atime_ns, st.st_mtime_ns))
    after = os.stat(scene)
    assert (after.st_ino, after.st_size, after.st_mtime_ns) == (st.st_ino, st.st_size, st.st_mtime_ns)
    second, hashes2 = cache.get(job)
    assert second.objects[0].material.diffuse == pytest.approx((0.1, 0.2, 0.8))
    assert first.objects[0].material.diffuse == pytest.approx((0.8, 0.2, 0.1))
    assert hashes2[str(scene)] == hashlib.sha256(text).hexdigest() != hashes[str(scene)]


def test_job_file_errors_name_the_line(scenes, tmp_path):
    """Every refusal of a job file names the file and line, before anything runs: a bad
    `samples` (checked by the scene model's rule) was reported at run time with exit 1 and no
    line, and two jobs sharing an id or an output named neither line."""
    from glpipe.distributed import load_job_file
    from glpipe.errors import UsageError
    jf = tmp_path / "jobs.jsonl"
    s = json.dumps(str(scenes["sphere"]))
    jf.write_text(f'{{"scene": {s}, "output": "a"}}\n{{"scene": {s}, "output": "b", "samples": 3}}\n')
    with pytest.raises(UsageError, match=r"jobs\.jsonl:2: job 'b': samples must be 1, 2 or 4"):
        load_job_file(jf)
    jf.write_text(f'{{"scene": {s}, "output": "a"}}\n\n{{"id": "a", "scene": {s}, "output": "b"}}\n')
    with pytest.raises(UsageError, match=r"jobs\.jsonl:3: the job's id 'a' is also line 1's"):
        load_job_file(jf)
    jf.write_text(f'{{"id": "x", "scene": {s}, "output": "o"}}\n{{"id": "y", "scene": {s}, "output": "./o"}}\n')
    with pytest.raises(UsageError, match=r"jobs\.jsonl:2: the job's output 'o' is also line 1's"):
        load_job_file(jf)


def test_cluster_local_without_a_count_says_local_n():
    """--cluster local was handed to Dask, which said "missing port number in address 'local'"."""
    from glpipe.distributed import parse_cluster
    from glpipe.errors import UsageError
    assert parse_cluster("local:2") == ("local", 2)
    assert parse_cluster("tcp://10.0.0.5:8786") == ("address", "tcp://10.0.0.5:8786")
    for value in ("local", "LOCAL", "localhost"):
        with pytest.raises(UsageError, match=r"write local:N for a local cluster of N worker processes"):
            parse_cluster(value)


def test_job_outputs_that_cannot_be_file_names_are_refused_up_front(scenes):
    """A NUL in output crashed the worker with a raw ValueError, a 300-character output with a
    raw ENAMETOOLONG OSError, and "." wrote hidden files named "..0000.png"."""
    from glpipe.errors import UsageError
    scene = str(scenes["sphere"])
    with pytest.raises(UsageError, match=r"holds control characters \('\\x00'\)"):
        Job(scene=scene, output="a\x00b")
    with pytest.raises(UsageError, match=r"holds control characters \('\\n'\)"):
        Job(scene=scene, output="a\nb")
    with pytest.raises(UsageError, match="names a folder, not a file prefix"):
        Job(scene=scene, output=".")
    with pytest.raises(UsageError, match="is too long: a file name is at most 255 bytes"):
        Job(scene=scene, output="x" * 300)
    with pytest.raises(UsageError, match="is too long"):
        Job(scene=scene, output="d/" + "x" * 240)
    assert Job(scene=scene, output="d/" + "x" * 230).output == "d/" + "x" * 230
    assert Job(scene=scene, output="a/./b/").output == "a/b"


def test_cluster_scene_files_of_one_stem_are_refused_naming_both(scenes, tmp_path, capsys):
    """Two scene files a/barn.toml and b/barn.toml (or one given twice) were refused as "two jobs
    have the id 'barn'; give each its own", an id the command line has no way to give."""
    other = write_scene(tmp_path / "b", "sphere")
    for pair in ((scenes["sphere"], other), (scenes["sphere"], scenes["sphere"])):
        assert main(["batch", "--cluster", "local:1", str(pair[0]), str(pair[1]), "-o", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert f"{pair[0]} and {pair[1]} would write the same files (sphere.*)" in err, err
        assert "--job-file" in err
    assert not (tmp_path / "out").exists()


def test_resources_on_a_local_cluster_are_refused_rather_than_waiting_forever(scenes, tmp_path, capsys):
    """--resources GPU=1 with --cluster local:1 waited forever without a word (the local
    workers have no resources, so Dask never starts a job): refused before any cluster starts."""
    t0 = time.monotonic()
    assert main(["batch", "--cluster", "local:1", "--resources", "GPU=1", str(scenes["sphere"]),
                 "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--resources GPU=1: the workers of --cluster local:1 have no resources" in err, err
    assert time.monotonic() - t0 < 30 and not (tmp_path / "out").exists()


def test_an_orbit_of_a_posed_camera_is_refused_not_n_copies_of_one_view():
    """cameras=N on examples/opencv_camera.toml (a camera_to_world pose) gave N identical
    views: replacing eye does not move a posed camera. A look-at camera still orbits."""
    from glpipe.distributed import orbit_cameras
    from glpipe.errors import UsageError
    posed = glpipe.load_scene(ROOT / "examples" / "opencv_camera.toml").camera
    with pytest.raises(UsageError, match=r"cameras=3: an orbit moves the camera's eye .* placed by "
                                         r"camera_to_world, world_to_camera or intrinsics"):
        orbit_cameras(posed, 3)
    with pytest.raises(UsageError, match="every view would be the same image"):
        orbit_cameras(glpipe.Camera.from_intrinsics(60, 60, 31.5, 23.5, 64, 48), 2)
    assert len(orbit_cameras(posed, 1)) == 1                 # one view: the camera itself
    views = orbit_cameras(glpipe.Camera(eye=(0, 1, 4)), 4)
    assert len({tuple(np.round(v.eye, 6)) for v in views}) == 4


def test_resources_no_worker_holds_are_refused_from_python(scenes, tmp_path):
    """run_jobs(resources={"GPU": 1}) on a cluster none of whose workers holds a GPU waited
    forever without a word (only the CLI's local:N case was refused)."""
    from glpipe.distributed import Job, local_cluster, run_jobs
    from glpipe.errors import UsageError
    jobs = [Job(scene=str(scenes["sphere"]), output="a", size=(16, 16))]
    with local_cluster(1) as client:
        t0 = time.monotonic()
        with pytest.raises(UsageError, match=r"resources GPU=1: no worker of the cluster holds them"):
            run_jobs(jobs, tmp_path / "out", client, resources={"GPU": 1})
        assert time.monotonic() - t0 < 30
        assert run_jobs(jobs, tmp_path / "out", client).ok      # without them it renders
