"""Bad input everywhere, fuzzed (hypothesis): the TOML scene loader, the OBJ and MTL
parsers, texture loading and the Python scene API, at least 1,000 generated cases each,
mutations of the shipped example files included.

Every case must either succeed with a sane result or raise a ``GlpipeError`` whose
message names the file (and the line or key). Anything else -- IndexError, KeyError, a
ValueError or TypeError from inside NumPy, OverflowError, RecursionError, MemoryError,
UnicodeError, a case that runs for more than ``CASE_LIMIT_S`` seconds -- fails.
``SceneError``/``MeshError`` derive from ``ValueError``, so the checks use
``isinstance(e, GlpipeError)``, never ``ValueError``.

Then the hostile sizes: a PNG header claiming 100000 x 100000 pixels and a real
decompression bomb are refused fast with little memory; an OBJ face referring to vertex
10^8 and a built-in mesh asked for 10^8 faces are clear errors; an image 100000 pixels
wide is refused before anything is rendered.

Deterministic (``derandomize=True``, no example database), so CI runs the same cases.
"""
from __future__ import annotations

import atexit
import contextlib
import itertools
import math
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import warnings
import zlib
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import glpipe  # noqa: E402
from glpipe import reference  # noqa: E402
from glpipe import (Camera, GlpipeError, Light, Material, MATERIAL_PRESETS, Mesh, MeshError,  # noqa: E402
                    Object, Scene, SceneError, Texture, primitives)
from glpipe.formats.objfile import load_mtl, load_obj  # noqa: E402
from glpipe.scene.procedural import DEFAULTS as PROCEDURAL_DEFAULTS, pack_params  # noqa: E402
from glpipe.scene.model import (CULL_MODES, DEPTH_FUNCS, INTERPOLATIONS, PROCEDURAL_TEXTURES,  # noqa: E402
                          SHADING_MODES, TEXTURE_FILTERS, TEXTURE_INTERPOLATIONS, TEXTURE_USES,
                          TEXTURE_WRAPS)
from glpipe.formats.scenefile import SCHEMA, load_scene  # noqa: E402
from glpipe.formats.textures import MAX_TEXTURE_PIXELS, load_image  # noqa: E402

# Extreme accepted values (a scale of 1e-30, a translation of 1e38) overflow float32 in the
# renderers' matrices, and corrupt files make Pillow warn: expected noise, not failures.
pytestmark = [pytest.mark.filterwarnings("ignore::RuntimeWarning"),
              pytest.mark.filterwarnings("ignore::UserWarning:PIL")]

EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
OBJ_DATA = ROOT / "tests" / "data" / "obj"

N_CASES = 1000          # per entry point, as the issue asks
CASE_LIMIT_S = 20.0     # one case running longer than this is a hang
RENDER_SIZE = 16

FUZZ = settings(max_examples=N_CASES, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck), print_blob=False)

# ------------------------------------------------------------------- a tmp tree
# One module-level directory (hypothesis cannot use the function-scoped tmp_path):
# copies of examples/models and examples/textures so that mutated example scenes and the
# vase OBJ find what they refer to, and the OBJ test data with its MTL.
TMP = Path(tempfile.mkdtemp(prefix="glpipe-fuzz-"))
atexit.register(shutil.rmtree, TMP, ignore_errors=True)
SCENES = TMP / "scenes"
shutil.copytree(ROOT / "examples" / "models", SCENES / "models")
shutil.copytree(ROOT / "examples" / "textures", SCENES / "textures")
OBJS = TMP / "obj"
shutil.copytree(OBJ_DATA, OBJS)
IMAGES = TMP / "images"
IMAGES.mkdir()
_serial = itertools.count()


def _unique(folder: Path, suffix: str) -> Path:
    """A fresh file name per case (the texture cache is keyed by path, mtime and size)."""
    return folder / f"case{next(_serial)}{suffix}"


# -------------------------------------------------------------------- checking
class _Hang(BaseException):
    """Raised by the alarm; a BaseException so no ``except Exception`` swallows it."""


@contextlib.contextmanager
def _time_limit(seconds=CASE_LIMIT_S):
    if not hasattr(signal, "setitimer") or threading.current_thread() is not threading.main_thread():
        yield
        return

    def alarm(signum, frame):
        raise _Hang(f"the case ran longer than {seconds} s (a hang)")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def attempt(fn, *args, **kwargs):
    """(result, None) or (None, the GlpipeError); any other exception propagates (and
    fails the property), a hang becomes an AssertionError."""
    try:
        with _time_limit():
            return fn(*args, **kwargs), None
    except GlpipeError as e:
        return None, e
    except _Hang as h:
        raise AssertionError(str(h)) from None


def check_message(e: GlpipeError, *labels: str, prefix: bool = True):
    """The error names the file (one of ``labels``, at the start of the message when
    ``prefix``), says where and what, and can be printed."""
    msg = str(e)
    assert isinstance(e, GlpipeError), repr(e)
    msg.encode("utf-8")                                    # printable on a UTF-8 terminal
    if prefix:
        assert any(re.match(rf"{re.escape(lab)}(:\d+)?: \S", msg) for lab in labels), (
            f"{type(e).__name__} does not start with the file name {labels}: {msg!r}")
    else:
        assert any(lab in msg for lab in labels), f"{type(e).__name__} does not name {labels}: {msg!r}"
    assert len(msg) > max(len(x) for x in labels) + 12, f"no detail in {msg!r}"


def render_sanely(scene: Scene):
    """Render with the reference at 16x16: a GlpipeError is fine, anything else is not;
    a frame has the right shape and dtype."""
    frame, err = attempt(reference.render, scene, RENDER_SIZE, RENDER_SIZE)
    if err is None:
        assert frame.color.shape == (RENDER_SIZE, RENDER_SIZE, 4) and frame.color.dtype == np.uint8
        assert frame.depth.shape == (RENDER_SIZE, RENDER_SIZE)
        assert np.isfinite(frame.depth).all()
    return frame, err


def _finite_tuple(t, n, nonneg=False):
    assert isinstance(t, tuple) and len(t) == n, t
    assert all(isinstance(x, float) and math.isfinite(x) for x in t), t
    if nonneg:
        assert all(x >= 0 for x in t), t


def check_scene(scene: Scene):
    """What every loaded/constructed scene must look like."""
    assert isinstance(scene, Scene)
    assert 1 <= scene.width and 1 <= scene.height
    _finite_tuple(scene.background, 3, True)
    _finite_tuple(scene.global_ambient, 3, True)
    for o in scene.objects:
        assert isinstance(o, Object) and isinstance(o.mesh, Mesh) and isinstance(o.material, Material)
        _finite_tuple(o.translate, 3)
        _finite_tuple(o.scale, 3)
        for tex in o.textures:
            assert isinstance(tex, Texture)
            _finite_tuple(tex.scale, 2)
            if tex.image is not None:
                assert tex.image.ndim == 3 and tex.image.shape[2] == 4
    for li in scene.lights:
        assert isinstance(li, Light)
        _finite_tuple(li.attenuation, 3, True)


class Counter:
    def __init__(self, name):
        self.name = name
        self.cases = self.ok = self.errors = 0

    def __call__(self, ok: bool):
        self.cases += 1
        if ok:
            self.ok += 1
        else:
            self.errors += 1

    def report(self):
        print(f"\n{self.name}: {self.cases} cases ({self.ok} accepted, {self.errors} refused "
              "with a glpipe error)")
        assert self.cases >= N_CASES, f"{self.name}: only {self.cases} cases ran"


# --------------------------------------------------------------- byte mutations
INTERESTING_NUMBERS = [
    "0", "-0", "-1", "1", "2", "3", "0.0", "-0.0", "1e-320", "1e-45", "1e308", "-1e308", "1e400",
    "nan", "-nan", "inf", "-inf", "100000000", "-100000000", "2147483647", "2147483648",
    "-2147483649", "4294967297", "9223372036854775807", "9223372036854775808",
    "99999999999999999999999999", "1" + "0" * 400, "0.5", "1.5", "+1", "1_000", "0x10", "1e", "--1", "1.2.3",
    "",
]
_LONG = "n" * 300                  # longer than a file name may be (ENAMETOOLONG, not ENOENT)
# what TOML/OBJ/MTL texts are made of, plus some things they are not
_TEXT_BYTES = list(b"[]{}=,.\"'#\n\r\t /\\-+0123456789eEfvntsgoxyzKadNm_ ") + [0, 0x7f, 0xc3, 0xff, 0xe2]


@st.composite
def mutated(draw, data: bytes, numbers=INTERESTING_NUMBERS, words=()):
    """1 to 4 mutations of ``data``: characters deleted, inserted, flipped or duplicated;
    lines deleted, duplicated, swapped or moved; a number replaced; truncation."""
    ops = draw(st.lists(st.sampled_from(
        ["del", "ins", "flip", "dupchar", "delline", "dupline", "swaplines", "number", "number",
         "number", "word", "word", "delline", "truncate", "crlf", "range"]), min_size=1, max_size=4))
    for op in ops:
        n = len(data)
        if op in ("del", "ins", "flip", "dupchar", "truncate", "range") and n == 0:
            op = "ins"
        if op == "del":
            i = draw(st.integers(0, n - 1))
            data = data[:i] + data[i + 1:]
        elif op == "ins":
            i = draw(st.integers(0, n))
            c = draw(st.sampled_from(_TEXT_BYTES))
            data = data[:i] + bytes([c]) + data[i:]
        elif op == "flip":
            i = draw(st.integers(0, n - 1))
            data = data[:i] + bytes([data[i] ^ (1 << draw(st.integers(0, 7)))]) + data[i + 1:]
        elif op == "dupchar":
            i = draw(st.integers(0, n - 1))
            data = data[:i] + data[i:i + 1] * draw(st.integers(2, 5)) + data[i + 1:]
        elif op == "range":                              # delete or duplicate a span
            i = draw(st.integers(0, n - 1))
            j = draw(st.integers(i, min(n, i + 40)))
            data = data[:i] + (data[i:j] * 2 if draw(st.booleans()) else b"") + data[j:]
        elif op == "truncate":
            data = data[:draw(st.integers(0, n))]
        elif op == "crlf":
            data = data.replace(b"\n", draw(st.sampled_from([b"\r\n", b"\r", b"\n\n", b" \\\n"])))
        elif op in ("delline", "dupline", "swaplines"):
            lines = data.split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            if op == "delline":
                del lines[i]
            elif op == "dupline":
                lines.insert(draw(st.integers(0, len(lines))), lines[i])
            else:
                j = draw(st.integers(0, len(lines) - 1))
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        elif op == "number":
            spans = [m.span() for m in re.finditer(rb"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", data)]
            if spans:
                a, b = draw(st.sampled_from(spans))
                data = data[:a] + draw(st.sampled_from(numbers)).encode() + data[b:]
        elif op == "word" and words:
            spans = [m.span() for m in re.finditer(rb"[A-Za-z_][A-Za-z_0-9]*", data)]
            if spans:
                a, b = draw(st.sampled_from(spans))
                data = data[:a] + draw(st.sampled_from(words)).encode() + data[b:]
    return data


# ================================================================== (1) scenes
def _toml_string(s: str) -> str:
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


class Raw(str):
    """A TOML literal written as is (a date-time, say)."""


def to_toml(value) -> str:
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(to_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_key(k)} = {to_toml(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_string(k)


def document_text(doc: dict) -> str:
    """Every top-level key as ``key = value``, tables and arrays of tables inline (the
    [header] forms come from the mutated examples)."""
    return "\n".join(f"{_key(k)} = {to_toml(v)}" for k, v in doc.items()) + "\n"


_text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=8)
_scalar = st.one_of(
    st.integers(-3, 12),
    st.sampled_from([0, -1, 10 ** 8, 2 ** 31, 2 ** 63 - 1, -2 ** 63, 10 ** 30]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-320, 1e308, -1e308, 5e-324, 180.0, 90.0, 1e-9]),
    st.booleans(),
    _text,
    st.just(Raw("1979-05-27T07:32:00Z")),
    st.just(Raw("07:32:00")),
)
_garbage = st.recursive(
    _scalar,
    lambda inner: st.one_of(st.lists(inner, max_size=5),
                            st.dictionaries(st.sampled_from(["a", "x", "eye", "mesh", "1", "ä b"]),
                                            inner, max_size=3)),
    max_leaves=8)


def _vec(n, lo, hi):
    return st.lists(st.floats(lo, hi), min_size=n, max_size=n)


def _typo(names):
    return st.sampled_from(list(names)).map(lambda s: s[:-1] if len(s) > 1 else s + "x")


def _choice(choices):
    return st.one_of(st.sampled_from(list(choices)), _typo(choices))


_VALID_BY_KIND = {
    "[r, g, b], each >= 0": _vec(3, 0.0, 2.0),
    "[x, y, z]": _vec(3, -10.0, 10.0),
    "[constant, linear, quadratic], each >= 0": _vec(3, 0.0, 2.0),
    "number": st.floats(-200.0, 200.0),
    "number >= 0": st.floats(0.0, 200.0),
    "number > 0": st.floats(0.0, 200.0),
    "integer >= 1": st.integers(1, 600),
    "integer (the mesh sets the minimum)": st.integers(-1, 12),
    "string": _text,
    "true | false": st.booleans(),
    "number or [sx, sy, sz], non-zero": st.one_of(st.floats(-3.0, 3.0), _vec(3, -3.0, 3.0)),
    "[repeat_s, repeat_t]": _vec(2, -8.0, 8.0),
    # poses and model matrices: a rigid one (identity rotation), or any 4 rows of 4
    "4x4 matrix [[a, b, c, d], ...], row by row": st.one_of(
        _vec(3, -10.0, 10.0).map(lambda t: [[1.0, 0.0, 0.0, t[0]], [0.0, 1.0, 0.0, t[1]],
                                            [0.0, 0.0, 1.0, t[2]], [0.0, 0.0, 0.0, 1.0]]),
        st.lists(_vec(4, -3.0, 3.0), min_size=4, max_size=4)),
    "[fx, fy, cx, cy] or [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]": _vec(4, -10.0, 600.0),
}


@st.composite
def _mostly(draw, valid, garbage=None, percent=8):
    """``valid``, or garbage ``percent`` % of the time (hypothesis favours the ends of a
    range, so the garbage band sits in the middle of it)."""
    if 50 <= draw(st.integers(0, 99)) < 50 + percent:
        return draw(garbage if garbage is not None else _garbage)
    return draw(valid)


@st.composite
def section(draw, keys: dict, special=None):
    """A table of some of ``keys`` (typed as the schema says, or garbage) and maybe a
    misspelt or unknown key."""
    out = {}
    names = draw(st.lists(st.sampled_from(list(keys)), unique=True, max_size=len(keys))) if keys else []
    for k in names:
        kind = keys[k][0]
        valid = (special or {}).get(k)
        if valid is None:
            valid = _VALID_BY_KIND.get(kind.name)
        if valid is None and " | " in kind.name:
            valid = _choice(re.findall(r'"([^"]+)"', kind.name))
        out[k] = draw(_mostly(valid) if valid is not None else _garbage)
    if 50 <= draw(st.integers(0, 99)) < 53:
        out[draw(st.one_of(_typo(keys) if keys else _text, _text))] = draw(_garbage)
    return out


class _AnyKind:
    name = "number"


_ANY_KIND = _AnyKind()


_material_table = section(SCHEMA["materials"], {"preset": _choice(MATERIAL_PRESETS)})
_texture_table = section(SCHEMA["textures"], {
    "source": st.sampled_from(list(PROCEDURAL_TEXTURES) + ["textures/barn_wall.png", "textures/bumps16.png",
                                                           "nope.png", "textures", "", "Checker",
                                                           _LONG + ".png", "nul\x00.png", "models/vase.mtl"]),
    "params": st.one_of(
        st.sampled_from(list(PROCEDURAL_TEXTURES)).flatmap(
            lambda k: section({p: (_ANY_KIND, None, "") for p in PROCEDURAL_DEFAULTS[k]},
                              {"color_a": _vec(3, 0.0, 1.2), "color_b": _vec(3, 0.0, 1.2),
                               "center": _vec(2, -1.0, 2.0)})),
        _garbage, st.just({})),
})


_MESH_NAMES = list(primitives.PRIMITIVES) + ["models/vase.obj", "models/missing.obj", "textures", "Sphere",
                                             _LONG + ".obj", "nul\x00.obj", "models/"]


@st.composite
def object_table(draw):
    mesh = draw(_mostly(st.sampled_from(_MESH_NAMES)))
    t = draw(section(SCHEMA["objects"], {
        "material": st.one_of(st.sampled_from(list(MATERIAL_PRESETS) + ["mat0", "mat1"]), _material_table,
                              _typo(MATERIAL_PRESETS)),
        "textures": st.lists(_texture_table, max_size=3),
        "mesh_params": st.just(None),
    }))
    t.pop("mesh", None)
    if not 50 <= draw(st.integers(0, 99)) < 54:
        t["mesh"] = mesh
    if t.get("mesh_params", 0) is None:
        name = mesh if isinstance(mesh, str) else ""
        keys = SCHEMA.get(f"mesh_params.{'obj' if name.endswith('.obj') else name}", {})
        t["mesh_params"] = draw(section(keys, {
            # keep valid meshes small; the garbage branch brings 10**8 and friends
            k: (st.integers(-1, 12) if SCHEMA[f"mesh_params.{name}"][k][0].name.startswith("integer")
                else st.floats(-3.0, 3.0)) for k in keys} if name in primitives.PRIMITIVES else None))
    return t


scene_documents = st.fixed_dictionaries({}, optional={
    "description": _mostly(_text),
    "width": _mostly(st.integers(1, 64)),
    "height": _mostly(st.integers(1, 64)),
    "background": _mostly(_vec(3, 0.0, 1.0)),
    "global_ambient": _mostly(_vec(3, 0.0, 1.0)),
    "camera": _mostly(section(SCHEMA["camera"], {"fov_y": st.floats(-10.0, 200.0),
                                                 "near": st.floats(-1.0, 5.0),
                                                 "far": st.floats(-1.0, 200.0)})),
    "lights": _mostly(st.lists(section(SCHEMA["lights"], {"spot_cutoff": st.floats(-10.0, 200.0)}),
                               max_size=9)),
    "materials": _mostly(st.dictionaries(st.sampled_from(["mat0", "mat1", "plastic", "a b", ""]),
                                         _material_table, max_size=3)),
    "objects": _mostly(st.lists(object_table(), min_size=1, max_size=3)),
}).flatmap(lambda d: _mostly(st.just(d), st.just({**d, "unknown_key": 1}), 4))

_EXAMPLE_BYTES = [(p.name, p.read_bytes()) for p in EXAMPLES]
_SCENE_WORDS = sorted({k for sec in SCHEMA.values() for k in sec} | set(primitives.PRIMITIVES)
                      | set(MATERIAL_PRESETS) | set(PROCEDURAL_TEXTURES) | {"true", "false", "nan", "inf"})
mutated_examples = st.sampled_from(_EXAMPLE_BYTES).flatmap(
    lambda ex: st.tuples(st.just(ex[0]), mutated(ex[1], INTERESTING_NUMBERS + ["[1, 2]", "[]", "{}",
                                                                                '"x"', "true"],
                                                 _SCENE_WORDS)))
scene_inputs = st.one_of(
    scene_documents.map(lambda d: ("generated", document_text(d).encode("utf-8"))),
    mutated_examples,
)


def test_load_scene_fuzz():
    count = Counter("load_scene")

    @FUZZ
    @given(case=scene_inputs, render=st.integers(0, 7))
    def prop(case, render):
        origin, data = case
        path = SCENES / "fuzz.toml"
        path.write_bytes(data)
        scene, err = attempt(load_scene, str(path))
        count(err is None)
        if err is not None:
            check_message(err, str(path))
            return
        check_scene(scene)
        if render == 0:
            render_sanely(scene)

    prop()
    count.report()


def test_every_example_loads_from_the_copy():
    """The mutation corpus is sound: every example loads unmutated from the tmp tree."""
    for name, data in _EXAMPLE_BYTES:
        path = SCENES / name
        path.write_bytes(data)
        check_scene(load_scene(path))


# ==================================================================== (2) OBJ
_COORD = _mostly(st.floats(-3.0, 3.0).map(lambda x: f"{x:.4g}"),
                 st.sampled_from(["nan", "inf", "-inf", "1e308", "1e400", "0", "-0", "x", "1e", ""]), 3)


def _index(n):
    good = st.integers(1, n) | st.integers(-n, -1) if n else st.just(1)
    return _mostly(good, st.one_of(st.integers(-n - 2, n + 2),
                                   st.sampled_from([0, 10 ** 8, -10 ** 8, 2 ** 31, 2 ** 63])), 3)


@st.composite
def generated_obj(draw):
    """A small OBJ made of random statements, most of them well formed."""
    nv, nt, nn = draw(st.integers(0, 8)), draw(st.integers(0, 4)), draw(st.integers(0, 4))
    lines = []
    for _ in range(nv):
        k = draw(_mostly(st.just(3), st.sampled_from([4, 6, 2, 7]), 6))
        lines.append("v " + " ".join(draw(_COORD) for _ in range(k)))
    for _ in range(nt):
        k = draw(_mostly(st.sampled_from([2, 1, 3]), st.sampled_from([0, 4]), 6))
        lines.append("vt " + " ".join(draw(_COORD) for _ in range(k)))
    for _ in range(nn):
        k = draw(_mostly(st.just(3), st.sampled_from([2, 4]), 6))
        lines.append("vn " + " ".join(draw(_COORD) for _ in range(k)))
    for _ in range(draw(st.integers(0, 6))):
        k = draw(_mostly(st.sampled_from([3, 4, 5]), st.sampled_from([2, 1, 0]), 5))
        form = draw(_mostly(st.sampled_from(["v", "v/vt", "v//vn", "v/vt/vn"]), st.just("mixed"), 5))
        corners = []
        for _ in range(k):
            f = draw(st.sampled_from(["v", "v/vt", "v//vn", "v/vt/vn"])) if form == "mixed" else form
            v, t, n = draw(_index(nv)), draw(_index(nt)), draw(_index(nn))
            corners.append({"v": f"{v}", "v/vt": f"{v}/{t}", "v//vn": f"{v}//{n}",
                            "v/vt/vn": f"{v}/{t}/{n}"}[f])
        lines.insert(draw(st.integers(0, len(lines))), "f " + " ".join(corners))
    extras = st.sampled_from([
        "o thing", "o", "g a b", "g", "s 1", "s off", "s on", "s 0", "s -3", "s x",
        "usemtl painted", "usemtl wood", "usemtl nope", "usemtl", "mtllib two_materials.mtl",
        "mtllib missing.mtl", "mtllib", "mtllib " + _LONG + ".mtl", "mtllib nul\x00.mtl", "mtllib .",
        "l 1 2", "p 1", "# comment", "", "   ", "vp 0.1",
        "bogus 1 2 3", "\ufeffv 1 2 3", "f 1 2 3 # note", "v 1 2 3#x", "f 1/1/1 2/2/2 3/3/3",
        "f -1 -2 -3", "f 1 2 3 \\", "\\", "curv 0 1 1 2", "f\t1\t2\t3", "  v 0 0 0", "f +1 2 3",
    ])
    for _ in range(draw(st.integers(0, 4))):
        lines.insert(draw(st.integers(0, len(lines))), draw(extras))
    eol = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return eol.join(lines).encode("utf-8", "surrogatepass")


_OBJ_CORPUS = [(OBJS, (OBJS / "two_materials.obj").read_bytes()),
               (SCENES / "models", (SCENES / "models" / "vase.obj").read_bytes())]
_OBJ_WORDS = ["v", "vt", "vn", "f", "o", "g", "s", "usemtl", "mtllib", "l", "p", "off", "on", "wood",
              "painted", "glaze", "rim", "nope", "x"]
_OBJ_NUMBERS = INTERESTING_NUMBERS + ["100000000", "-100000000", "1/1", "1//1", "1/1/1", "/", "//"]
obj_inputs = st.one_of(
    generated_obj().map(lambda b: (OBJS, b)),
    st.sampled_from(_OBJ_CORPUS).flatmap(lambda c: st.tuples(st.just(c[0]), mutated(c[1], _OBJ_NUMBERS,
                                                                                      _OBJ_WORDS))),
    st.sampled_from(_OBJ_CORPUS).flatmap(lambda c: st.tuples(st.just(c[0]), generated_obj().map(
        lambda g: c[1] + b"\n" + g))),
)
obj_options = st.fixed_dictionaries({}, optional={
    "smooth": st.one_of(st.none(), st.booleans()),
    "crease_angle": st.one_of(st.none(), st.floats(0.0, 180.0)),
    "closed": st.one_of(st.none(), st.booleans()),
}).filter(lambda kw: not (kw.get("smooth") is False and kw.get("crease_angle") is not None))


def check_obj_model(model):
    mesh = model.mesh
    assert isinstance(mesh, Mesh) and mesh.n_faces > 0
    assert np.isfinite(mesh.positions).all() and np.isfinite(mesh.normals).all()
    assert sum(g.n_faces for g in model.groups) == mesh.n_faces
    parts = model.split()
    assert sum(m.n_faces for m, _ in parts) == mesh.n_faces
    return parts


def test_load_obj_fuzz():
    count = Counter("load_obj")

    @FUZZ
    @given(case=obj_inputs, options=obj_options, render=st.integers(0, 7))
    def prop(case, options, render):
        folder, data = case
        path = folder / "fuzz.obj"
        path.write_bytes(data)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model, err = attempt(load_obj, str(path), **options)
        # the one warning load_obj gives: a file mixing "v x y z r g b" and plain v lines (the
        # generator and the mutations make such files on purpose); it names the file and a v
        # line, and the mesh then has no colours
        for w in caught:
            m = re.match(rf"{re.escape(str(path))}:(\d+): vertex colours ignored: ", str(w.message))
            assert w.category is UserWarning and m, w
            # the logical line starting there: \r, \n and \r\n end lines, a trailing \ continues one
            lines = data.removeprefix(b"\xef\xbb\xbf").splitlines()
            k = int(m.group(1)) - 1
            line = lines[k]
            while line.endswith(b"\\") and k + 1 < len(lines):
                k += 1
                line = line[:-1] + b" " + lines[k]
            assert line.split()[:1] == [b"v"], (m.group(1), line)
            assert err is not None or model.mesh.colors is None
        count(err is None)
        if err is not None:
            # an error in a material library names that library
            check_message(err, str(path), *(str(p) for p in folder.glob("*.mtl")))
            return
        parts = check_obj_model(model)
        if render == 0:
            # a mesh may load and still be refused as an object (its reach beyond the 2^61
            # the float32 lighting carries): a SceneError saying so, never anything else
            scene, err = attempt(lambda: Scene(objects=[Object(m, cull="none") for m, _ in parts],
                                               lights=[Light(position=(1, 2, 3))]))
            if err is None:
                render_sanely(scene)
            else:
                assert isinstance(err, SceneError) and "2^61" in str(err), err

    prop()
    count.report()


# ==================================================================== (3) MTL
_MTL_NUMBER = st.one_of(st.floats(0.0, 2.0).map(lambda x: f"{x:.3g}"), st.sampled_from(INTERESTING_NUMBERS))


@st.composite
def generated_mtl(draw):
    lines = []
    for _ in range(draw(st.integers(0, 10))):
        word = draw(st.sampled_from(["newmtl", "Ka", "Kd", "Ks", "Ke", "Ns", "d", "Tr", "illum", "Ni",
                                     "map_Kd", "map_Ka", "map_Ks", "map_Ke", "map_bump", "bump",
                                     "map_Bump", "KD", "Kx", "#", "map_d", "norm"]))
        if word == "newmtl":
            args = [draw(st.sampled_from(["m0", "m1", "m0", "two words", "", "\u00e9"]))]
        elif word.lower().startswith(("map_", "bump", "norm")):
            args = []
            for _ in range(draw(st.integers(0, 2))):
                opt = draw(st.sampled_from(["-s", "-o", "-t", "-bm", "-boost", "-mm", "-clamp", "-imfchan",
                                            "-type", "-blendu", "-texres", "-cc", "-zz", "-"]))
                args += [opt] + [draw(_MTL_NUMBER) for _ in range(draw(st.integers(0, 3)))]
            if draw(st.integers(0, 5)):
                args.append(draw(st.sampled_from(["wood.png", "dir/with space.png", "C:\\tex\\a.png",
                                                  "../up.png", "\u00e9.png", _LONG + ".png", "nul\x00.png",
                                                  "fuzz.mtl"])))
        else:
            args = [draw(_MTL_NUMBER) for _ in range(draw(st.sampled_from([1, 3, 3, 0, 2, 4])))]
            if draw(st.integers(0, 12)) == 0:
                args = [draw(st.sampled_from(["spectral", "xyz"]))] + args
        lines.append(" ".join([word] + args))
    if not 50 <= draw(st.integers(0, 99)) < 60:
        lines.insert(0, "newmtl first")
    return "\n".join(lines).encode("utf-8")


_MTL_CORPUS = [(OBJS, (OBJS / "two_materials.mtl").read_bytes()),
               (SCENES / "models", (SCENES / "models" / "vase.mtl").read_bytes())]
_MTL_WORDS = ["newmtl", "Ka", "Kd", "Ks", "Ke", "Ns", "map_Kd", "map_Ks", "map_Bump", "bump", "s", "bm",
              "d", "illum", "spectral", "xyz", "wood", "glaze"]
mtl_inputs = st.one_of(
    generated_mtl().map(lambda b: (OBJS, b)),
    st.sampled_from(_MTL_CORPUS).flatmap(lambda c: st.tuples(st.just(c[0]), mutated(c[1], INTERESTING_NUMBERS,
                                                                                      _MTL_WORDS))),
)
_CUBE_OBJ = b"""v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1
vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1
f 5/1 6/2 7/3 8/4\nf 2/1 1/2 4/3 3/4\nf 1/1 5/2 8/3 4/4\nf 6/1 2/2 3/3 7/4\nf 8/1 7/2 3/3 4/4\nf 1/1 2/2 6/3 5/4
"""


def check_mtl(materials, label):
    assert isinstance(materials, dict)
    for name, m in materials.items():
        assert isinstance(name, str) and name and m.name == name
        assert isinstance(m.material, Material)
        assert math.isfinite(m.bump_height)
        assert m.where.startswith(label + ":")
        for use, p in m.maps.items():
            assert use in TEXTURE_USES and isinstance(p, str)
        for use, s in m.scales.items():
            assert use in TEXTURE_USES
            _finite_tuple(tuple(s), 2)


def test_load_mtl_fuzz():
    count = Counter("load_mtl")

    @FUZZ
    @given(case=mtl_inputs, through_scene=st.integers(0, 3))
    def prop(case, through_scene):
        folder, data = case
        path = folder / "fuzz.mtl"
        path.write_bytes(data)
        mats, err = attempt(load_mtl, str(path))
        count(err is None)
        if err is not None:
            check_message(err, str(path))
            return
        check_mtl(mats, str(path))
        if through_scene == 0 and mats:
            # the same library used by an OBJ used by a scene: every map, scale and bump
            # height it carries must turn into a texture or a scene error naming the file
            name = next(iter(mats))
            (folder / "fuzz_mtl.obj").write_bytes(b"mtllib fuzz.mtl\nusemtl " + name.encode() + b"\n"
                                                  + _CUBE_OBJ)
            for img in {p for m in mats.values() for p in m.maps.values()}:
                give_image(img)
            scene_path = folder / "fuzz_mtl.toml"
            scene_path.write_text('[[objects]]\nmesh = "fuzz_mtl.obj"\n', encoding="utf-8")
            scene, err = attempt(load_scene, str(scene_path))
            if err is not None:
                check_message(err, str(scene_path))
            else:
                check_scene(scene)

    prop()
    count.report()


def give_image(path: str):
    """Give a map that names a missing PNG in the tmp tree a real image, so the scene
    loader gets as far as building textures from it."""
    p = Path(path)
    if str(p).startswith(str(TMP)) and p.suffix.lower() == ".png":
        with contextlib.suppress(OSError, ValueError):
            if not p.exists():
                p.write_bytes(_SMALL_PNG)


# ================================================================= (4) images
def _png(w, h, mode, fmt="PNG"):
    from PIL import Image
    rng = np.random.default_rng(w * 31 + h)
    if mode in ("I;16",):
        im = Image.fromarray(rng.integers(0, 65535, (h, w), dtype=np.uint16))
    elif mode == "F":
        im = Image.fromarray(rng.random((h, w), dtype=np.float32))
    elif mode == "I":
        im = Image.fromarray(rng.integers(0, 70000, (h, w), dtype=np.int32))
    else:
        im = Image.fromarray(rng.integers(0, 255, (h, w, 4), dtype=np.uint8), "RGBA").convert(mode)
    buf = BytesIO()
    im.save(buf, fmt)
    return buf.getvalue()


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_with_size(data: bytes, w: int, h: int, fix_crc=True) -> bytes:
    """``data`` (a PNG) with its IHDR claiming w x h pixels."""
    assert data[12:16] == b"IHDR"
    body = struct.pack(">II", w % 2 ** 32, h % 2 ** 32) + data[24:29]
    crc = struct.pack(">I", zlib.crc32(b"IHDR" + body)) if fix_crc else data[29:33]
    return data[:16] + body + crc + data[33:]


def jpeg_with_size(data: bytes, w: int, h: int) -> bytes:
    """``data`` (a JPEG) with its SOF claiming w x h pixels (16 bits each)."""
    for marker in (b"\xff\xc0", b"\xff\xc2", b"\xff\xc1"):
        k = data.find(marker)
        if k >= 0:
            return data[:k + 5] + struct.pack(">HH", h % 65536, w % 65536) + data[k + 9:]
    return data


_SMALL_PNG = _png(4, 4, "RGB")
_IMAGE_CORPUS = ([p.read_bytes() for p in sorted((ROOT / "examples" / "textures").glob("*.png"))]
                 + [_png(5, 3, m) for m in ("RGBA", "RGB", "L", "LA", "P", "1", "I;16")]
                 + [_png(5, 3, m, "TIFF") for m in ("I", "F", "I;16")]
                 + [_png(7, 6, m, "JPEG") for m in ("RGB", "L")]
                 + [_png(4, 4, "RGB", "BMP"), _png(4, 4, "P", "GIF"), _png(3, 3, "RGBA", "TIFF")])
_SIZES = [0, 1, 2, 3, 17, 65535, 65536, 100000, 2 ** 31 - 1, 2 ** 31, 2 ** 32 - 1]


@st.composite
def image_bytes(draw):
    data = draw(st.sampled_from(_IMAGE_CORPUS))
    for op in draw(st.lists(st.sampled_from(["truncate", "flip", "byte", "insert", "delete", "size",
                                             "size", "dupchunk", "garbage_tail"]), min_size=1, max_size=3)):
        n = len(data)
        if n == 0:
            break
        if op == "truncate":
            data = data[:draw(st.integers(0, n - 1))]
        elif op == "flip":
            i = draw(st.integers(0, n - 1))
            data = data[:i] + bytes([data[i] ^ (1 << draw(st.integers(0, 7)))]) + data[i + 1:]
        elif op == "byte":
            i = draw(st.integers(0, min(n - 1, 64)))           # the headers live up front
            data = data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1:]
        elif op == "insert":
            i = draw(st.integers(0, n))
            data = data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
        elif op == "delete":
            i = draw(st.integers(0, n - 1))
            data = data[:i] + data[i + draw(st.integers(1, 8)):]
        elif op == "size":
            w, h = draw(st.sampled_from(_SIZES)), draw(st.sampled_from(_SIZES))
            if data[12:16] == b"IHDR" and n >= 33:
                data = png_with_size(data, w, h, fix_crc=draw(st.booleans()))
            elif data[:2] == b"\xff\xd8":
                data = jpeg_with_size(data, min(w, 65535), min(h, 65535))
        elif op == "dupchunk" and data[:8] == b"\x89PNG\r\n\x1a\n":
            k = data.find(b"IDAT")
            if k >= 4:
                length = struct.unpack(">I", data[k - 4:k])[0]
                chunk = data[k - 4:k + 8 + length]
                data = data[:k - 4] + chunk + chunk + data[k - 4 + len(chunk):]
        elif op == "garbage_tail":
            data = data + draw(st.binary(max_size=32))
    return data


def test_load_image_fuzz():
    count = Counter("load_image")

    @FUZZ
    @given(data=image_bytes(), suffix=st.sampled_from([".png", ".jpg", ".png", ".bin"]))
    def prop(data, suffix):
        path = _unique(IMAGES, suffix)
        path.write_bytes(data)
        try:
            texels, err = attempt(load_image, str(path))
        finally:
            path.unlink()
        count(err is None)
        if err is not None:
            assert isinstance(err, SceneError)
            check_message(err, str(path), prefix=False)
            return
        assert texels.dtype == np.float32 and texels.ndim == 3 and texels.shape[2] == 4
        assert 1 <= texels.shape[0] * texels.shape[1] <= MAX_TEXTURE_PIXELS
        assert np.isfinite(texels).all() and texels.min() >= 0 and texels.max() <= 1
        Texture(source=str(path), image=texels)

    prop()
    count.report()


# ============================================================= (5) Python API
def _np_array(dtype, shape):
    return hnp.arrays(dtype, shape, elements=None)


_weird = st.one_of(
    st.none(), st.booleans(), st.integers(), st.sampled_from([10 ** 400, -10 ** 400, 2 ** 63, -1, 0]),
    st.floats(), st.complex_numbers(max_magnitude=10), _text, st.binary(max_size=4),
    st.just(np.float64("nan")), st.just(np.int64(3)), st.just(np.bool_(True)), st.just(np.array(1.0)),
    st.just(object()), st.just({}), st.just(set()), st.just(range(3)), st.just(iter([1, 2, 3])),
    st.lists(st.floats(), max_size=5), st.lists(_text, max_size=3), st.just([[1, 2, 3]]),
    st.dictionaries(_text, st.integers(), max_size=2),
    _np_array(st.sampled_from([np.float32, np.float64, np.int32, np.int64, np.uint8, np.bool_]),
              hnp.array_shapes(min_dims=0, max_dims=3, max_side=4)),
    st.just(np.array(["a", "b", "c"])), st.just(np.array([1, "x", None], dtype=object)),
)


def _vecs(n, lo=-10.0, hi=10.0):
    v = st.lists(st.floats(lo, hi), min_size=n, max_size=n)
    return st.one_of(v.map(tuple), v, v.map(np.array),
                     st.lists(st.one_of(st.floats(lo, hi), _weird), min_size=n, max_size=n),
                     st.lists(st.floats(), min_size=n - 1, max_size=n + 1),
                     st.lists(st.sampled_from([1e308, -1e308, 1e-308, 5e-324, 0.0, -0.0]), min_size=n,
                              max_size=n))


def _matrices(n):
    """n x n matrices: a rigid one (a rotation about z and a translation; for n = 3 a K),
    any rows of floats, arrays, or rows of the wrong length."""
    def rigid(a, t):
        c, s_ = math.cos(a), math.sin(a)
        m = [[c, -s_, 0.0, t[0]], [s_, c, 0.0, t[1]], [0.0, 0.0, 1.0, t[2]], [0.0, 0.0, 0.0, 1.0]]
        return m if n == 4 else [[abs(t[0]) + 1, 0.0, t[1]], [0.0, abs(t[2]) + 1, t[0]], [0.0, 0.0, 1.0]]
    return st.one_of(st.builds(rigid, st.floats(-7, 7), _vec(3, -20, 20)),
                     st.lists(_vecs(n, -3, 3), min_size=n, max_size=n),
                     hnp.arrays(np.float64, (n, n)), st.lists(_vecs(n - 1), min_size=n, max_size=n))


def _num(lo=-200.0, hi=200.0):
    return st.one_of(st.floats(lo, hi), st.integers(int(lo), int(hi)),
                     st.sampled_from([1e308, 1e-308, 5e-324, -0.0, 180.0, 90.0]), st.floats())


def _or_weird(s):
    return _mostly(s, _weird, 10)


_CUBE, _PLANE, _SPHERE = primitives.cube(), primitives.plane(), primitives.sphere(6, 4)
_BARE = Mesh(positions=[(0, 0, 0), (1, 0, 0), (0, 1, 0)], normals=[(0, 0, 1)],
             face_positions=[(0, 1, 2)], face_normals=[(0, 0, 0)], closed=False, name="bare")
_TEXTURES = [Texture("checker"), Texture("wood", use="color"),
             Texture("img", image=np.full((2, 3, 4), 0.5, np.float32), use="bump")]
_LIGHTS = [Light(position=(1, 2, 3)), Light(direction=(0, -1, 0), spot_cutoff=30)]


@st.composite
def mesh_args(draw):
    nv = draw(st.integers(0, 6))
    idx = st.one_of(st.integers(-2, nv + 1), st.sampled_from([2 ** 31, 2 ** 32 + 1, -2 ** 31 - 1, 2 ** 63 - 1]))

    def faces(n_rows, cols=3):
        return st.one_of(
            hnp.arrays(np.int64, (n_rows, cols), elements=idx),
            hnp.arrays(np.int64, (n_rows, cols), elements=st.integers(0, max(nv - 1, 0))),
            hnp.arrays(np.float64, (n_rows, cols), elements=st.floats(-1.0, nv + 1.0)),
            st.lists(st.lists(idx, min_size=cols, max_size=cols), min_size=n_rows, max_size=n_rows),
            _weird)

    nf = draw(st.integers(0, 4))
    pos = st.one_of(hnp.arrays(np.float64, (nv, 3), elements=st.floats(-5.0, 5.0)),
                    hnp.arrays(np.float64, (nv, 3)),
                    hnp.arrays(np.float32, (nv, draw(st.integers(0, 4)))),
                    st.lists(st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3), min_size=nv, max_size=nv),
                    _weird)
    kw = {"positions": draw(pos), "normals": draw(pos), "face_positions": draw(faces(nf)),
          "face_normals": draw(faces(nf))}
    if draw(st.booleans()):
        kw["texcoords"] = draw(st.one_of(hnp.arrays(np.float64, (nv, 2), elements=st.floats(-1.0, 2.0)),
                                         hnp.arrays(np.float64, (nv, 2)), _weird))
    if draw(st.booleans()):
        kw["face_texcoords"] = draw(st.one_of(st.none(), faces(nf)))
    if draw(st.booleans()):
        kw["closed"] = draw(_or_weird(st.booleans()))
    if draw(st.booleans()):
        kw["name"] = draw(_or_weird(_text))
    return kw


def _kwargs(fields: dict):
    return st.fixed_dictionaries({}, optional=fields)


def _not_array(v) -> bool:
    return not isinstance(v, np.ndarray) and not (isinstance(v, (int, float, np.number)) and v == 0)


_color = _or_weird(_vecs(3, 0.0, 2.0))
_RENDER_SIDE = st.one_of(st.integers(-1, 24), st.sampled_from([32769, 100000, 10 ** 12, 2 ** 63]))
API_CASES = {
    "Material": (Material, _kwargs({k: _color for k in ("ambient", "diffuse", "specular", "emission")}
                                   | {"shininess": _or_weird(_num(0, 200))})),
    "Light": (Light, _kwargs({"position": st.one_of(st.none(), _or_weird(_vecs(3))),
                              "direction": st.one_of(st.none(), _or_weird(_vecs(3))),
                              "ambient": _color, "diffuse": _color, "specular": _color,
                              "spot_direction": _or_weird(_vecs(3)),
                              "spot_cutoff": _or_weird(_num(-10, 200)),
                              "spot_exponent": _or_weird(_num(-5, 200)),
                              "attenuation": _or_weird(_vecs(3, -0.5, 2.0))})),
    "Camera": (Camera, _kwargs({"eye": _or_weird(_vecs(3)), "target": _or_weird(_vecs(3)),
                                "up": _or_weird(_vecs(3)), "fov_y": _or_weird(_num(-10, 200)),
                                "near": _or_weird(_num(-1, 10)), "far": _or_weird(_num(-1, 1000)),
                                "projection": _or_weird(st.sampled_from(["perspective", "orthographic"])),
                                "ortho_height": _or_weird(_num(-1, 10)),
                                "camera_to_world": st.one_of(st.none(), _or_weird(_matrices(4))),
                                "world_to_camera": st.one_of(st.none(), _or_weird(_matrices(4))),
                                "axes": st.one_of(st.none(), _or_weird(st.sampled_from(["opengl", "opencv"]))),
                                "intrinsics": st.one_of(st.none(), _or_weird(st.one_of(
                                    _vecs(4, -5, 40), _matrices(3)))),
                                "intrinsics_size": st.one_of(st.none(), _or_weird(st.sampled_from(
                                    [(16, 16), (8, 16), [16, 16], (0, 16), (16,), (16.0, 16)])))})),
    "Texture": (Texture, st.fixed_dictionaries({
        "source": _or_weird(st.sampled_from(list(PROCEDURAL_TEXTURES) + ["img.png", "Checker", ""])),
    }, optional={
        "image": st.one_of(st.none(), hnp.arrays(st.sampled_from([np.float32, np.float64, np.uint8]),
                                                 hnp.array_shapes(min_dims=2, max_dims=4, min_side=0,
                                                                  max_side=5)),
                           hnp.arrays(np.float32, (2, 2, 4), elements=st.floats(0, 1, width=32)), _weird),
        "use": _or_weird(st.sampled_from(TEXTURE_USES)), "filter": _or_weird(st.sampled_from(TEXTURE_FILTERS)),
        "wrap": _or_weird(st.sampled_from(TEXTURE_WRAPS)),
        "interpolation": _or_weird(st.sampled_from(TEXTURE_INTERPOLATIONS)),
        "scale": _or_weird(_vecs(2, -8, 8)), "bump_height": _or_weird(_num(-2, 2)),
        "params": _or_weird(st.dictionaries(st.sampled_from(["radius", "outside", "color_a", "rings",
                                                              "center", "mortar", "nope"]),
                                            st.one_of(_num(-1, 2), _vecs(3, 0, 1), _vecs(2)), max_size=3)),
    })),
    "Mesh": (Mesh, mesh_args()),
    "Object": (Object, _kwargs({
        "mesh": st.one_of(st.sampled_from([_CUBE, _PLANE, _SPHERE, _BARE]), _weird),
        "material": _or_weird(st.sampled_from(list(MATERIAL_PRESETS.values()))),
        "translate": _or_weird(_vecs(3)), "rotate": _or_weird(_vecs(3, -720, 720)),
        "scale": _or_weird(st.one_of(_num(-3, 3), _vecs(3, -3, 3))),
        "shading": _or_weird(st.sampled_from(SHADING_MODES)),
        "interpolation": _or_weird(st.sampled_from(INTERPOLATIONS)),
        "cull": st.one_of(st.none(), _or_weird(st.sampled_from(CULL_MODES))),
        "two_sided": _or_weird(st.booleans()), "depth_func": _or_weird(st.sampled_from(DEPTH_FUNCS)),
        "textures": _or_weird(st.lists(st.sampled_from(_TEXTURES), max_size=3)),
        "model": st.one_of(st.none(), _or_weird(_matrices(4))),
    }).map(lambda kw: {"mesh": _SPHERE, **kw})),
    "Scene": (Scene, _kwargs({
        "objects": _or_weird(st.lists(st.sampled_from([Object(_SPHERE),
                                                       Object(_PLANE, textures=_TEXTURES[:1])]), max_size=3)),
        "lights": _or_weird(st.lists(st.sampled_from(_LIGHTS), max_size=10)),
        "camera": _or_weird(st.just(Camera())), "background": _color, "global_ambient": _color,
        "width": _or_weird(st.one_of(st.integers(-2, 64), st.sampled_from([32768, 32769, 100000, 2 ** 63]))),
        "height": _or_weird(st.one_of(st.integers(-2, 64), st.just(np.int64(8)))),
        "name": _or_weird(_text), "description": _or_weird(_text),
    })),
    "primitives.make": (lambda _name, **kw: primitives.make(_name, **kw), st.sampled_from(
        list(primitives.PRIMITIVES) + ["cone"]).flatmap(lambda name: _kwargs({
        p: _or_weird(st.one_of(st.integers(-2, 10), st.floats(-3, 3),
                               st.sampled_from([10 ** 8, 2 ** 40, 10 ** 30, 1e308, 5e-324])))
        for p in ("slices", "stacks", "radius", "major_segments", "minor_segments", "major_radius",
                  "minor_radius", "tessellation", "size", "width", "height", "roof", "depth", "bogus")
    }).map(lambda kw: {"_name": name, **kw}))),
    "pack_params": (lambda kind, params: pack_params(kind, params), st.fixed_dictionaries({
        "kind": _or_weird(st.sampled_from(list(PROCEDURAL_TEXTURES))),
        "params": st.one_of(st.none(), _or_weird(st.dictionaries(
            st.sampled_from(sorted({p for d in PROCEDURAL_DEFAULTS.values() for p in d} | {"x"})),
            _or_weird(st.one_of(_num(-1, 2), _vecs(3, -0.5, 1.5), _vecs(2))), max_size=4)))})),
    # width/height: not 0 and not arrays, which glpipe/prepare.py reads with `width or
    # scene.width` (0 renders at the scene's size; an array raises NumPy's ValueError)
    "render": (lambda scene, width, height: glpipe.render(scene, width, height, backend="reference"),
               st.fixed_dictionaries({
                   "scene": st.sampled_from([Scene(objects=[Object(_SPHERE)], lights=_LIGHTS)]),
                   "width": _or_weird(_RENDER_SIDE).filter(_not_array),
                   "height": _or_weird(_RENDER_SIDE).filter(_not_array)})),
}


def _scene_around(thing) -> Scene | None:
    """A small scene that uses ``thing``, to render it."""
    light = Light(position=(1, 2, 3))
    if isinstance(thing, Scene):
        return thing
    if isinstance(thing, Object):
        return Scene(objects=[thing], lights=[light])
    if isinstance(thing, Mesh):
        obj, err = attempt(Object, thing, cull="none")
        return Scene(objects=[obj], lights=[light]) if err is None else None
    if isinstance(thing, Material):
        return Scene(objects=[Object(_SPHERE, thing)], lights=[light])
    if isinstance(thing, Light):
        return Scene(objects=[Object(_SPHERE)], lights=[thing])
    if isinstance(thing, Camera):
        return Scene(objects=[Object(_SPHERE)], lights=[light], camera=thing)
    if isinstance(thing, Texture):
        obj, err = attempt(Object, _PLANE, textures=[thing], rotate=(90, 0, 0))
        return Scene(objects=[obj], lights=[light]) if err is None else None
    return None


def check_constructed(name, thing):
    if name == "Material":
        for k in ("ambient", "diffuse", "specular", "emission"):
            _finite_tuple(getattr(thing, k), 3, True)
        assert math.isfinite(thing.shininess) and thing.shininess >= 0
    elif name == "Light":
        assert (thing.position is None) != (thing.direction is None)
        for k in ("ambient", "diffuse", "specular", "spot_direction", "attenuation"):
            _finite_tuple(getattr(thing, k), 3)
    elif name == "Camera":
        for k in ("eye", "target", "up"):
            _finite_tuple(getattr(thing, k), 3)
        assert 0 < thing.fov_y < 180 and 0 < thing.near < thing.far
        assert thing.ortho_height > 0 and np.isfinite(thing.view_matrix()).all()
    elif name == "Texture":
        _finite_tuple(thing.scale, 2)
        assert isinstance(thing.source, str)
        if thing.image is None:
            pack_params(thing.source, thing.params)
    elif name == "Mesh":
        for a, cols in (("positions", 3), ("normals", 3), ("texcoords", 2)):
            arr = getattr(thing, a)
            assert arr.dtype == np.float32 and arr.ndim == 2 and arr.shape[1] == cols
            assert np.isfinite(arr).all()
        for a, target in (("face_positions", "positions"), ("face_normals", "normals"),
                          ("face_texcoords", "texcoords")):
            f = getattr(thing, a)
            if f is not None:
                assert f.dtype == np.int32 and f.shape[1:] == (3,)
                assert not f.size or (f.min() >= 0 and f.max() < len(getattr(thing, target)))
        assert isinstance(thing.closed, bool) and isinstance(thing.name, str)
    elif name == "Object":
        _finite_tuple(thing.scale, 3)
        assert all(c != 0 for c in thing.scale)
    elif name == "Scene":
        check_scene(thing)
        assert isinstance(thing.name, str) and isinstance(thing.description, str)
    elif name == "primitives.make":
        assert isinstance(thing, Mesh) and thing.n_faces > 0
    elif name == "render":
        assert thing.color.dtype == np.uint8 and thing.color.ndim == 3


def test_python_api_fuzz():
    count = Counter("Python API")
    names = sorted(API_CASES)

    @FUZZ
    @given(case=st.sampled_from(names).flatmap(lambda n: st.tuples(st.just(n), API_CASES[n][1])),
           render=st.integers(0, 5))
    def prop(case, render):
        name, kwargs = case
        build = API_CASES[name][0]
        thing, err = attempt(build, **kwargs)
        count(err is None)
        if err is not None:
            msg = str(err)
            msg.encode("utf-8")
            assert len(msg) > 10, msg
            return
        check_constructed(name, thing)
        if render == 0:
            scene = _scene_around(thing)
            if scene is not None:
                render_sanely(scene)

    prop()
    count.report()


# ============================================================ hostile sizes
_RSS_PROBE = textwrap.dedent("""
    import resource, sys, time
    import numpy, PIL.Image
    from glpipe.formats.textures import load_image
    from glpipe.errors import SceneError
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    try:
        load_image(sys.argv[1])
    except SceneError as e:
        print("SceneError", e)
    else:
        print("loaded")
    print("seconds", time.perf_counter() - t)
    print("rss_growth_kib", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)
""")


def _probe(path: Path):
    out = subprocess.run([sys.executable, "-c", _RSS_PROBE, str(path)], capture_output=True, text=True,
                         timeout=60, cwd=ROOT, check=True).stdout
    status = out.splitlines()[0]
    seconds = float(re.search(r"seconds (\S+)", out).group(1))
    growth = int(re.search(r"rss_growth_kib (\d+)", out).group(1))
    return status, seconds, growth


def test_png_header_claiming_10_gigapixels_is_refused_before_decoding():
    path = IMAGES / "claims_100000x100000.png"
    path.write_bytes(png_with_size(_png(2, 2, "RGBA"), 100000, 100000))
    with pytest.raises(SceneError, match=re.escape(str(path))):
        load_image(path)
    status, seconds, growth = _probe(path)
    assert status.startswith("SceneError") and str(path) in status and "100000" in status, status
    assert seconds < 2.0, seconds
    assert growth < 50 * 1024, f"refusing it grew the peak RSS by {growth} KiB"


def _zero_png(w: int, h: int) -> bytes:
    """A valid greyscale PNG of w x h black pixels: tiny on disk, huge decoded."""
    raw = zlib.compressobj(9)
    row = b"\x00" * (w + 1)
    body = b"".join(raw.compress(row) for _ in range(h)) + raw.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", body) + _chunk(b"IEND", b"")


def test_decompression_bomb_is_refused_before_decoding():
    # one pixel more than glpipe accepts: ~64 KiB on disk, 64 Mi pixels (1 GiB as texels)
    w, h = 8193, MAX_TEXTURE_PIXELS // 8192
    assert w * h > MAX_TEXTURE_PIXELS
    path = IMAGES / "bomb.png"
    path.write_bytes(_zero_png(w, h))
    assert path.stat().st_size < 1 << 20
    status, seconds, growth = _probe(path)
    assert status.startswith("SceneError") and f"{w}x{h}" in status, status
    assert seconds < 2.0, seconds
    assert growth < 50 * 1024, f"refusing it grew the peak RSS by {growth} KiB"


def test_obj_face_referring_to_vertex_10_to_the_8_is_a_clear_error():
    path = OBJS / "far_index.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 100000000\n")
    t = time.perf_counter()
    with pytest.raises(MeshError) as info:
        load_obj(path)
    assert time.perf_counter() - t < 2.0
    msg = str(info.value)
    assert msg.startswith(f"{path}:5: ") and "100000000" in msg and "3 vertices" in msg, msg
    # and as the face count, through a scene: a built-in mesh asked for 10^8 faces
    scene = SCENES / "huge_mesh.toml"
    scene.write_text('[[objects]]\nmesh = "sphere"\nmesh_params = { slices = 100000000 }\n')
    t = time.perf_counter()
    with pytest.raises(SceneError) as info:
        load_scene(scene)
    assert time.perf_counter() - t < 2.0
    assert str(info.value).startswith(f"{scene}: objects[0].mesh") and "triangles" in str(info.value)


@pytest.mark.parametrize("size", [(100000, 10), (10, 100000), (10 ** 12, 1)])
def test_render_of_a_huge_image_is_refused(size):
    scene = Scene(objects=[Object(_SPHERE)], lights=_LIGHTS)
    t = time.perf_counter()
    with pytest.raises(SceneError, match=str(max(size))):
        glpipe.render(scene, *size, backend="reference")
    with pytest.raises(SceneError, match=str(max(size))):
        glpipe.render(scene, *size)          # the GL path checks before making a context
    assert time.perf_counter() - t < 2.0
