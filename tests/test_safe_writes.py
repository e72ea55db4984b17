"""Every write glpipe makes: atomic, unique temporary names, never over an input, in the
format the extension names; the gallery's files replaced as one consistent set.

Adversarial on purpose: a full disk (a real 64 KiB tmpfs where the tests run as root, and
ENOSPC injected into the writes everywhere), two galleries writing one folder at once,
outputs that are the run's own scene, texture, hard link or symlink.
"""
from __future__ import annotations

import errno
import html.parser
import json
import os
import shutil
import subprocess
import threading
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import glpipe
from glpipe.errors import GlpipeError
from glpipe.formats import files
from glpipe.tools import gallery
from glpipe.tools.cli import main

ROOT = Path(__file__).resolve().parent.parent
BARN = ROOT / "examples" / "barn_textured.toml"
SPHERE = ROOT / "examples" / "red_in_green.toml"



def run(argv) -> int:
    """The CLI's exit status, whether argparse refused the arguments (SystemExit) or glpipe did."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code

def temps(folder: Path) -> list[str]:
    return sorted(p.name for p in Path(folder).rglob("*") if p.name.endswith(".tmp")
                  or p.name.startswith(".glpipe-gallery."))


@pytest.fixture
def proj(tmp_path):
    """The textured barn with its texture folder, and a scene whose texture is named
    like the scene's own batch output (``own.png`` beside ``own.toml``)."""
    shutil.copy(BARN, tmp_path / "s.toml")
    shutil.copytree(ROOT / "examples" / "textures", tmp_path / "textures")
    text = BARN.read_text().replace('"textures/barn_wall.png"', '"own.png"')
    (tmp_path / "own.toml").write_text(text)
    shutil.copy(ROOT / "examples" / "textures" / "barn_wall.png", tmp_path / "own.png")
    return tmp_path


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# ----------------------------------------------------------------------- output over input
@pytest.mark.parametrize("argv, victim", [
    (["render", "s.toml", "-o", "s.toml"], "s.toml"),
    (["render", "s.toml", "-o", "textures/barn_wall.png"], "textures/barn_wall.png"),
    (["render", "s.toml", "-o", "hard.png"], "textures/barn_wall.png"),      # a hard link of it
    (["render", "sym.toml", "-o", "s.toml"], "s.toml"),                      # via a symlink
    (["render", "s.toml", "-o", "./textures/../s.toml"], "s.toml"),
    (["check", "s.toml", "--diff", "s.toml"], "s.toml"),
    (["check", "s.toml", "--diff", "textures/barn_wall.png"], "textures/barn_wall.png"),
    (["compare", "textures/barn_wall.png", "textures/bumps16.png", "--diff",
      "textures/bumps16.png"], "textures/bumps16.png"),
    (["watch", "s.toml", "-o", "s.toml", "--once"], "s.toml"),
    (["gallery", "s.toml", "-o", "s.toml"], "s.toml"),
    (["batch", "s.toml", "-o", "s.toml"], "s.toml"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_an_output_over_an_input_is_refused_and_the_input_kept(proj, monkeypatch, capsys, argv, victim):
    monkeypatch.chdir(proj)
    os.link(proj / "textures" / "barn_wall.png", proj / "hard.png")
    (proj / "sym.toml").symlink_to(proj / "s.toml")
    before = snapshot(proj)
    assert run(argv + (["--size", "8x6"] if argv[0] in ("render", "check", "watch") else [])) == 2
    err = capsys.readouterr().err
    assert "an input of this run" in err or "is a file" in err, err
    assert snapshot(proj) == before, f"{victim} or another file changed"


def test_batch_refuses_a_scene_whose_texture_is_its_output(proj, capsys):
    before = (proj / "own.png").read_bytes()
    assert run(["batch", str(proj / "own.toml"), str(proj / "s.toml"), "-o", str(proj),
                 "--backend", "reference", "-j", "1", "--size", "8x6"]) == 1
    out = capsys.readouterr().out
    assert "ERROR  own: " in out and "own.png, an input of this run" in out
    assert (proj / "own.png").read_bytes() == before
    assert (proj / "s.png").is_file()                   # the other scene still rendered


def test_gallery_refuses_to_move_an_image_over_a_scenes_texture(proj, gl_context, capsys):
    (proj / "own.toml").write_text((proj / "own.toml").read_text().replace('"own.png"', '"own.gl.png"'))
    shutil.copy(proj / "own.png", proj / "own.gl.png")
    (proj / gallery.MARKER).write_text(gallery.MARKER_TEXT)    # a gallery folder, else refused whole
    before = snapshot(proj)
    assert run(["gallery", str(proj / "own.toml"), "-o", str(proj), "-j", "1", "--size", "8x6"]) == 2
    assert "own.gl.png, an input of this run" in capsys.readouterr().err
    assert snapshot(proj) == before and not temps(proj)     # nothing moved, the staging gone


@pytest.mark.parametrize("victim", ["index.html", "results.json", "red_in_green.gl.png", "notes.txt"])
def test_gallery_refuses_a_folder_that_is_not_a_gallery(tmp_path, capsys, victim):
    """`gallery -o DIR` overwrote an index.html, results.json or SCENE.gl.png it did not make:
    a non-empty folder without the gallery's mark is now refused before anything is written
    (a usage error, exit 2), as the pytest plugin refuses a results folder not its own."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / victim).write_bytes(b"the user's own file")
    before = snapshot(out)
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "8x8"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"{out}: is not empty ({victim}) and is not a glpipe gallery" in err
    assert "pass -o with a new or empty folder" in err
    assert snapshot(out) == before and sorted(os.listdir(out)) == [victim]


def test_gallery_writes_into_new_empty_and_its_own_folders(tmp_path, gl_context, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    for out in (tmp_path / "new", empty):
        assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "8x8"]) == 0
        assert (out / gallery.MARKER).read_text() == gallery.MARKER_TEXT
        (out / "notes.txt").write_text("mine")                 # a user's file in glpipe's folder
        assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "8x8"]) == 0
        assert (out / "notes.txt").read_text() == "mine"
    # a gallery an older glpipe wrote (its index.html, no mark) is still one
    (empty / gallery.MARKER).unlink()
    assert run(["gallery", str(SPHERE), "-o", str(empty), "-j", "1", "--size", "8x8"]) == 0
    assert (empty / gallery.MARKER).is_file()


def test_refuse_inputs_unit(tmp_path):
    a = tmp_path / "a.png"
    a.write_bytes(b"x")
    files.refuse_inputs([tmp_path / "b.png", tmp_path / "new" / "c.png"], [a, tmp_path / "missing.png"])
    with pytest.raises(files.OutputPathError, match="an input of this run"):
        files.refuse_inputs([tmp_path / "sub" / ".." / "a.png"], [a])
    with pytest.raises(files.OutputPathError):      # neither exists yet: the same path all the same
        files.refuse_inputs([tmp_path / "later.png"], [tmp_path / "." / "later.png"])


# ------------------------------------------------------------------------ output paths
def test_render_into_a_folder_is_an_error_and_writes_nothing_beside_it(proj, capsys):
    parent_before = sorted(os.listdir(proj.parent))
    assert run(["render", str(proj / "s.toml"), "-o", str(proj / "textures"), "--size", "8x6",
                 "--backend", "reference"]) == 2
    assert "is a folder; name a file in it" in capsys.readouterr().err
    assert sorted(os.listdir(proj.parent)) == parent_before
    assert not temps(proj)


@pytest.mark.parametrize("bad", ["", "x.png/inner.png"])
def test_check_output_refuses_empty_and_a_file_as_folder(tmp_path, bad):
    (tmp_path / "x.png").write_bytes(b"mine")
    with pytest.raises(files.OutputPathError):
        files.save_image(tmp_path / bad if bad else bad, np.zeros((2, 2, 3), np.uint8))
    assert (tmp_path / "x.png").read_bytes() == b"mine"


# -------------------------------------------------------------------------------- formats
def _frame(alpha_hole=True):
    h, w = 6, 8
    color = np.zeros((h, w, 4), np.uint8)
    color[..., 0] = np.arange(w, dtype=np.uint8) * 30
    color[..., 1] = (np.arange(h, dtype=np.uint8) * 40)[:, None]
    color[..., 2] = 200
    color[..., 3] = 255
    if alpha_hole:
        color[:3, :4, 3] = 0
    return glpipe.Frame(color=color, depth=np.ones((h, w), np.float32), backend="reference")


@pytest.mark.parametrize("name, fmt, mode", [
    ("a.png", "PNG", "RGBA"), ("a.PNG", "PNG", "RGBA"), ("a.webp", "WEBP", "RGBA"),
    ("a.tif", "TIFF", "RGBA"), ("a.tiff", "TIFF", "RGBA"), ("a.bmp", "BMP", "RGB"),
    ("a.jpg", "JPEG", "RGB"), ("a.jpeg", "JPEG", "RGB"),
])
def test_frame_save_writes_the_extensions_format_and_keeps_alpha(tmp_path, name, fmt, mode):
    f = _frame()
    f.save(tmp_path / name)
    with Image.open(tmp_path / name) as im:
        assert (im.format, im.mode) == (fmt, mode)
        got = np.asarray(im)
    if fmt == "BMP":            # no alpha: the RGB, exact
        np.testing.assert_array_equal(got, f.color[..., :3])
    elif fmt == "JPEG":         # lossy and without alpha: the RGB, close
        assert np.abs(got.astype(int) - f.color[..., :3]).max() <= 24
    else:                       # lossless, the alpha mask included
        np.testing.assert_array_equal(got, f.color)
    assert not temps(tmp_path)


@pytest.mark.parametrize("name", ["x", "x.xyz", "x.toml", "x.gif.bak"])
def test_save_without_a_known_extension_is_a_glpipe_error_with_the_list(tmp_path, name):
    with pytest.raises(GlpipeError, match=r"\.png, \.jpg, \.jpeg, \.webp") as e:
        _frame().save(tmp_path / name)
    assert isinstance(e.value, files.OutputPathError)
    assert list(tmp_path.iterdir()) == []


def test_render_cli_jpg_is_jpeg(proj, capsys):
    assert run(["render", str(proj / "s.toml"), "-o", str(proj / "a.jpg"), "--size", "8x6",
                 "--backend", "reference"]) == 0
    with Image.open(proj / "a.jpg") as im:
        assert im.format == "JPEG"
    assert run(["render", str(proj / "s.toml"), "-o", str(proj / "a.gif"), "--size", "8x6",
                 "--backend", "reference"]) == 2
    assert "'.gif' is not an image format glpipe writes" in capsys.readouterr().err


# --------------------------------------------------------------------------- atomic writes
def test_temp_names_are_unique_and_in_the_targets_folder(tmp_path):
    target = tmp_path / "out.png"
    a, b = files.write_temp(target, b"1"), files.write_temp(target, b"2")
    assert a != b and a.parent == b.parent == tmp_path
    assert a.name.startswith(".out.png.") and f"-{os.getpid()}-" in a.name and a.name.endswith(".tmp")
    os.unlink(a), os.unlink(b)


def enospc_after(n_bytes: int):
    """A writer that writes ``n_bytes`` and then fails as a full disk does."""
    def writer(f, data):
        f.write(data[:n_bytes])
        raise OSError(errno.ENOSPC, "No space left on device")
    return writer


def _record_syncs(monkeypatch, tmp_path):
    """os.fsync and os.replace recorded in order: ("fsync", "dir" or "file", path) and
    ("replace", target)."""
    import stat
    calls = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        st = os.fstat(fd)
        kind = "dir" if stat.S_ISDIR(st.st_mode) else "file"
        where = next((str(p) for p in [tmp_path, *tmp_path.rglob("*")]
                      if p.stat().st_ino == st.st_ino), "?") if kind == "dir" else "file"
        calls.append(("fsync", kind, where))
        real_fsync(fd)

    def replace(src, dst):
        real_replace(src, dst)
        calls.append(("replace", str(dst)))

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    return calls


@pytest.mark.skipif(os.name == "nt", reason="a folder cannot be opened to fsync it on Windows")
def test_a_write_fsyncs_the_file_then_renames_then_fsyncs_the_folder(tmp_path, monkeypatch):
    """POSIX: the rename is an entry in the folder, made durable only by syncing the folder
    after it; and a write asked not to sync (a batch's images) syncs neither."""
    calls = _record_syncs(monkeypatch, tmp_path)
    (tmp_path / "d").mkdir()
    target = tmp_path / "d" / "a.txt"
    files.write_bytes(target, b"one")
    assert calls == [("fsync", "file", "file"), ("replace", str(target)), ("fsync", "dir", str(target.parent))]
    calls.clear()
    files.write_bytes(target, b"two", fsync=False)
    assert calls == [("replace", str(target))]
    calls.clear()
    with files.AtomicSet() as s:
        s.add_bytes(tmp_path / "d" / "x.html", b"x")
        s.add_bytes(tmp_path / "y.json", b"y")
    assert calls == [("fsync", "file", "file"), ("fsync", "file", "file"),
                     ("replace", str(tmp_path / "d" / "x.html")), ("replace", str(tmp_path / "y.json")),
                     ("fsync", "dir", str(tmp_path / "d")), ("fsync", "dir", str(tmp_path))]


def test_a_folder_that_cannot_be_synced_is_no_error(tmp_path, monkeypatch):
    def refuse(fd):
        raise OSError(errno.EINVAL, "Invalid argument")
    monkeypatch.setattr(os, "fsync", refuse)
    files.fsync_dir(tmp_path)                # EINVAL: the filesystem does not sync folders

    def broken(fd):
        raise OSError(errno.EIO, "Input/output error")
    monkeypatch.setattr(os, "fsync", broken)
    if os.name != "nt":
        with pytest.raises(GlpipeError, match="syncing the folder failed"):
            files.fsync_dir(tmp_path)


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    (tmp_path / "r.json").write_text('["old"]')
    with pytest.raises(files.WriteError, match="No space left on device.*previous file is unchanged") as e:
        files.write_bytes(tmp_path / "r.json", b"[]" * 100, writer=enospc_after(0))
    assert isinstance(e.value, OSError) and e.value.errno == errno.ENOSPC
    assert (tmp_path / "r.json").read_text() == '["old"]'
    assert sorted(os.listdir(tmp_path)) == ["r.json"]      # no 0-byte temp left behind


def test_a_failed_first_write_does_not_speak_of_a_previous_file(tmp_path):
    """`glpipe render -o full-disk/new.png` said "the previous file is unchanged" where there
    had never been one, and not what to do about a full disk."""
    with pytest.raises(files.WriteError) as e:
        files.write_bytes(tmp_path / "new.png", b"x" * 100, writer=enospc_after(0))
    msg = str(e.value)
    assert "previous file" not in msg and "nothing was written" in msg, msg
    assert "free space" in msg, msg
    assert os.listdir(tmp_path) == []


def _rows(tag: str, n: int = 3):
    return [{"scene": f"{tag}{i}", "description": f"{tag} scene", "renderer": "r", "backend": "b",
             "ok": True, "exact_fraction": 1.0, "max_color_diff": 0, "coverage_a": 1, "coverage_b": 1,
             "coverage_mismatch": 0, "gl_ms": 1.0, "reference_ms": 2.0} for i in range(n)]


def _staged(stage: Path, rows, tag: bytes):
    stage.mkdir(exist_ok=True)
    moves = []
    for r in rows:
        for kind in ("gl", "reference", "diff"):
            p = stage / f"{r['scene']}.{kind}.png"
            p.write_bytes(tag)
            moves.append((p, stage.parent / p.name))
    return moves


@pytest.mark.parametrize("fail_on", [1, 2])        # index.html's write, results.json's write
def test_gallery_set_failing_midway_leaves_the_previous_set_whole(tmp_path, monkeypatch, fail_on):
    out = tmp_path
    old = _rows("a")
    gallery.write_gallery(out, old, _staged(out / ".st1", old, b"old image"))
    before = snapshot(out)
    calls = []
    real = files._write_all

    def flaky(f, data):
        calls.append(1)
        if len(calls) == fail_on:
            f.write(data[:10])
            raise OSError(errno.ENOSPC, "No space left on device")
        real(f, data)

    monkeypatch.setattr(files, "_write_all", flaky)
    new = _rows("a")
    new[0]["ok"] = False
    with pytest.raises(files.WriteError, match="No space left"):
        gallery.write_gallery(out, new, _staged(out / ".st2", new, b"new image"))
    shutil.rmtree(out / ".st2")
    assert snapshot(out) == before
    assert json.loads((out / "results.json").read_text()) == old
    assert not temps(out)


def test_gallery_whose_image_write_fails_keeps_the_previous_gallery(tmp_path, monkeypatch, gl_context,
                                                                   capsys):
    """The second of a scene's three images hits a full disk: no results.json of `[]` over
    the good one (as before), no page without its images: the old set, whole."""
    out = tmp_path / "g"
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "16x16"]) == 0
    before = snapshot(out)
    calls, real = [], files._write_all

    def flaky(f, data):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(f, data)

    monkeypatch.setattr(files, "_write_all", flaky)
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "24x24"]) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and "previous gallery" in err
    assert snapshot(out) == before and not temps(out)


def test_gallery_with_a_broken_scene_keeps_the_previous_gallery(tmp_path, gl_context, capsys):
    out = tmp_path / "g"
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "16x16"]) == 0
    before = snapshot(out)
    capsys.readouterr()
    assert run(["gallery", str(tmp_path / "nope.toml"), "-o", str(out), "-j", "1"]) == 1
    cap = capsys.readouterr()
    assert "previous gallery" in cap.err and "wrote" not in cap.out
    assert snapshot(out) == before and not temps(out)


def _root() -> bool:
    return os.geteuid() == 0 and shutil.which("mount") is not None


@pytest.fixture
def small_disk(tmp_path):
    """A 64 KiB tmpfs: a real full disk (root only)."""
    if not _root():
        pytest.skip("mounting a tmpfs needs root")
    d = tmp_path / "disk"
    d.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)]).returncode:
        pytest.skip("cannot mount a tmpfs here")
    yield d
    subprocess.run(["umount", "-l", str(d)])


def fill(disk: Path) -> Path:
    """Fill ``disk`` to its last block (unbuffered, so the error comes from the write)."""
    filler = disk / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        for size in (4096, 1):
            with pytest.raises(OSError) as e:
                while True:
                    os.write(fd, b"\0" * size)
            assert e.value.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return filler


def test_gallery_on_a_full_disk_keeps_the_previous_gallery(small_disk, gl_context, capsys):
    out = small_disk / "g"
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "16x16"]) == 0
    before = snapshot(out)
    filler = fill(small_disk)
    # at another size, so every new file differs from the old one
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "24x24"]) == 1
    assert "No space left on device" in capsys.readouterr().err
    assert snapshot(out) == before and not temps(out)
    filler.unlink()
    assert run(["gallery", str(SPHERE), "-o", str(out), "-j", "1", "--size", "24x24"]) == 0
    rows = json.loads((out / "results.json").read_text())
    with Image.open(out / "red_in_green.gl.png") as im:
        assert im.size == (24, 24) and rows[0]["scene"] == "red_in_green"


def test_golden_write_on_a_full_disk_keeps_the_old_golden(small_disk):
    g = small_disk / "golden.png"
    g.write_bytes(b"old golden")
    fill(small_disk)
    with pytest.raises(files.WriteError, match="No space left on device"):
        files.write_bytes(g, os.urandom(32 * 1024))
    assert g.read_bytes() == b"old golden"
    assert sorted(os.listdir(small_disk)) == ["filler", "golden.png"]


def test_two_galleries_writing_one_folder_readers_see_whole_pages(tmp_path):
    """Two writers replace index.html 150 times each (then index.html and results.json
    together 50 times each) while a reader reads them: no writer fails (a fixed temporary
    name made them trip over each other's rename), and every page read is a whole one."""
    out = tmp_path
    errors, bad_reads, reads = [], [], [0]
    stop = threading.Event()

    def writer(tag):
        rows = _rows(tag, 40)
        try:
            for _ in range(150):
                gallery.write_index(out, rows)
            for _ in range(50):
                gallery.write_gallery(out, rows)
        except Exception as e:   # noqa: BLE001 - the test reports whatever it was
            errors.append(repr(e))

    def reader():
        while not stop.is_set():
            try:
                page = (out / "index.html").read_text()
                rows = json.loads((out / "results.json").read_text()) \
                    if (out / "results.json").exists() else [None] * 40
            except FileNotFoundError:
                continue
            except ValueError as e:
                bad_reads.append(repr(e))
                continue
            reads[0] += 1
            if not page.endswith("</html>") or len(rows) != 40:
                bad_reads.append(len(page))

    threads = [threading.Thread(target=writer, args=(t,)) for t in "ab"]
    r = threading.Thread(target=reader)
    r.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    r.join()
    assert errors == [] and bad_reads == []
    assert reads[0] > 0 and not temps(out)


# ----------------------------------------------------------------------- gallery URLs
class _Srcs(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.srcs = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.srcs.append(dict(attrs)["src"])


@pytest.mark.parametrize("scene", ["a#b", "p%41q", "what?x=1", "sp ace&<x>", "ü"])
def test_gallery_img_src_is_url_quoted(tmp_path, scene):
    rows = _rows("x", 1)
    rows[0]["scene"] = scene
    gallery.write_index(tmp_path, rows)
    for kind in ("gl", "reference", "diff"):
        (tmp_path / f"{scene}.{kind}.png").write_bytes(b"png")
    p = _Srcs()
    p.feed((tmp_path / "index.html").read_text())
    assert len(p.srcs) == 3
    base = (tmp_path / "index.html").as_uri()
    for src in p.srcs:                     # what a browser fetches: the URL joined to the page's
        url = urllib.parse.urljoin(base, src)
        parts = urllib.parse.urlsplit(url)
        assert not parts.query and not parts.fragment, url
        assert Path(urllib.request.url2pathname(parts.path)).is_file(), url


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_a_dead_writers_temporary_files_are_swept_at_the_first_write_into_a_folder(tmp_path, monkeypatch):
    # names as files.unique_suffix makes them: <host>-<pid>-<random>
    host = files.unique_suffix().split("-")[0]
    dead = tmp_path / f".old.png.{host}-{_dead_pid()}-0123abcd.tmp"
    alive = tmp_path / f".other.png.{host}-{os.getppid()}-0123abcd.tmp"
    foreign = tmp_path / f".x.png.ffffff-{_dead_pid()}-0123abcd.tmp"     # another machine's pid
    for p in (dead, alive, foreign):
        p.write_bytes(b"partial")
    scans = []
    real_scandir = os.scandir
    monkeypatch.setattr(files.os, "scandir", lambda d: scans.append(d) or real_scandir(d))
    files.write_bytes(tmp_path / "new.png", b"data", fsync=False)
    assert not dead.exists(), "a dead writer's temporary file (of another name) was left"
    assert alive.exists() and foreign.exists()
    for i in range(5):
        files.write_bytes(tmp_path / f"v{i}.png", b"data", fsync=False)
    # once per folder and process: a listing per write made n writes into one folder O(n^2)
    assert len(scans) == 1, scans
    later = tmp_path / f".late.png.{host}-{_dead_pid()}-0123abcd.tmp"
    later.write_bytes(b"partial")
    files.write_bytes(tmp_path / "v9.png", b"data", fsync=False)
    assert later.exists()       # swept by the next process's first write, not by every write
