"""`glpipe render`'s camera options: the scene file's ``[camera]`` fields on the command line.

``--eye/--target/--up/--fov/--near/--far`` are the fields ``eye``, ``target``, ``up``,
``fov_y``, ``near`` and ``far``; ``--intrinsics FX,FY,CX,CY`` with ``--size WxH`` is
``intrinsics`` with the top-level ``width`` and ``height``; ``--world-to-camera FILE`` (a 4x4
in .npy or text) is ``world_to_camera`` with ``axes = "opencv"`` (``--axes opengl`` for a
GL view matrix).

Each option replaces that part of the camera the render would use otherwise (the scene
file's ``[camera]``, or a mesh file's framing camera); what is not given is kept. The camera
has two parts: where it is (``--eye/--target/--up`` or ``--world-to-camera``) and its lens
(``--fov`` or ``--intrinsics``). A lens given alone keeps the camera where it was (its view
matrix), which a scene file cannot say in one table: there, intrinsics without a pose put the
camera at the origin. See docs/cli-cameras.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import math
from pathlib import Path

import numpy as np

from glpipe.errors import SceneError, UsageError
from glpipe.formats.inputs import read_bytes

_PLACE = ("eye", "target", "up")
# the options whose values may start with "-" (argparse then needs --eye=-1,2,3)
NUMBER_OPTIONS = ("--eye", "--target", "--up", "--fov", "--near", "--far", "--intrinsics")


def _numbers(text: str, count: int, what: str) -> tuple:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != count or not all(parts):
        raise argparse.ArgumentTypeError(f"needs {count} comma-separated numbers ({what}), got "
                                         f"{text[:60]!r}")
    out = []
    for p in parts:
        try:
            v = float(p) if len(p) <= 40 else None
        except ValueError:
            v = None
        if v is None or not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{p[:40]!r} is not a finite number; give {count} "
                                             f"comma-separated numbers ({what})")
        out.append(v)
    return tuple(out)


def vec3(text: str) -> tuple:
    """argparse type of --eye/--target/--up: x,y,z in world space."""
    return _numbers(text, 3, "x,y,z")


def intrinsics(text: str) -> tuple:
    """argparse type of --intrinsics: OpenCV's fx,fy,cx,cy in pixels."""
    fx, fy, cx, cy = _numbers(text, 4, "fx,fy,cx,cy in pixels")
    if fx <= 0 or fy <= 0:
        raise argparse.ArgumentTypeError(f"fx and fy are focal lengths in pixels and must be > 0, "
                                         f"got fx={fx:g}, fy={fy:g}")
    return fx, fy, cx, cy


def number(text: str) -> float:
    """argparse type of --fov/--near/--far: one finite number."""
    return _numbers(text, 1, "one number")[0]


def add_options(parser, note: str = "") -> None:
    """The camera options on ``parser`` (`glpipe render`, check, probe, watch, batch); ``note``:
    what the command does with them, said after the group's description."""
    g = parser.add_argument_group(
        "camera", "the scene file's [camera] fields (docs/cli-cameras.md); each replaces that part of "
        "the scene's camera (or a mesh file's framing camera), the rest is kept. Negative numbers "
        "need the = form: --eye=-1,2,3" + (f". {note}" if note else ""))
    g.add_argument("--eye", type=vec3, metavar="X,Y,Z", help="camera position, world space")
    g.add_argument("--target", type=vec3, metavar="X,Y,Z", help="the point it looks at, world space")
    g.add_argument("--up", type=vec3, metavar="X,Y,Z", help="up direction, not parallel to target - eye")
    g.add_argument("--fov", type=number, metavar="DEG",
                   help="vertical field of view in degrees, in (0, 180) (the scene file's fov_y)")
    g.add_argument("--near", type=number, metavar="D", help="near clip distance, > 0")
    g.add_argument("--far", type=number, metavar="D", help="far clip distance, > near")
    g.add_argument("--intrinsics", type=intrinsics, metavar="FX,FY,CX,CY",
                   help="OpenCV pinhole intrinsics in pixels of the --size image (give --size): pixel "
                        "(u, v), row v from the top, has its centre at (u, v); replaces the field of view")
    g.add_argument("--world-to-camera", metavar="FILE",
                   help="the camera's pose as a 4x4 world -> camera matrix (OpenCV's extrinsics [R | t; "
                        "0 0 0 1]) in a .npy file or a text file of 4 rows of 4 numbers; OpenCV camera "
                        "axes (x right, y down, looking down +z) unless --axes opengl")
    g.add_argument("--axes", choices=["opencv", "opengl"],
                   help="the camera axes of --world-to-camera: opencv (default) or opengl (x right, "
                        "y up, looking down -z: a GL view matrix)")


_NAMES = ("eye", "target", "up", "fov", "near", "far", "intrinsics", "world_to_camera", "axes")


def given(args) -> list[str]:
    """The camera options given, as their option strings."""
    return [f"--{n.replace('_', '-')}" for n in _NAMES if getattr(args, n, None) is not None]


@dataclasses.dataclass(frozen=True, eq=False)
class CameraOptions:
    """The camera options of one command line, checked against each other (not yet against a
    scene) and with the --world-to-camera file read: what `glpipe watch` keeps between renders
    and `glpipe batch` hands every worker (it pickles; a worker need not see the file).
    ``world_to_camera`` is the file's name, ``matrix`` its 4x4; ``size`` the command's --size."""

    eye: tuple | None = None
    target: tuple | None = None
    up: tuple | None = None
    fov: float | None = None
    near: float | None = None
    far: float | None = None
    intrinsics: tuple | None = None
    world_to_camera: str | None = None
    axes: str | None = None
    size: tuple | None = None
    matrix: np.ndarray | None = None

    @classmethod
    def from_args(cls, args) -> "CameraOptions | None":
        """The options in ``args`` (argparse's namespace), or None when none is given. Conflicts
        and a bad matrix file are UsageErrors naming the options, before any scene is read."""
        if not given(args):
            return None
        opts = cls(**{n: getattr(args, n, None) for n in _NAMES},
                   size=None if getattr(args, "size", None) is None else tuple(args.size))
        place = [o for o in ("--eye", "--target", "--up") if o in opts.given()]
        if opts.world_to_camera is not None and place:
            raise UsageError(f"{place[0]} is not with --world-to-camera: the matrix says where the camera "
                             "is and where it looks; give one or the other")
        if opts.axes is not None and opts.world_to_camera is None:
            raise UsageError("--axes says the axes of --world-to-camera; give the matrix too")
        if opts.intrinsics is not None and opts.fov is not None:
            raise UsageError("--fov is not with --intrinsics: fy sets the field of view")
        if opts.intrinsics is not None and opts.size is None:
            raise UsageError("--intrinsics needs --size WxH: fx, fy, cx, cy are pixels of one image size")
        return opts.reread()

    def given(self) -> list[str]:
        """The options given, as their option strings."""
        return given(self)

    def reread(self) -> "CameraOptions":
        """These options with the --world-to-camera file read again (watch: an edited pose is
        the next render's); themselves without one."""
        if self.world_to_camera is None:
            return self
        return dataclasses.replace(self, matrix=read_matrix(self.world_to_camera))

    def camera(self, scene):
        """``scene``'s camera changed by these options; a UsageError where the scene's camera
        and the options do not go together (--fov on an orthographic camera, a camera the scene
        model refuses)."""
        return _camera(self, scene)

    def apply(self, scene):
        """``scene`` with the camera these options make."""
        return dataclasses.replace(scene, camera=self.camera(scene))


def read_matrix(path) -> np.ndarray:
    """The 4x4 float64 matrix in ``path``: a .npy file, or text (4 rows of 4 numbers,
    separated by spaces or commas; # starts a comment). Errors are UsageErrors naming it."""
    label = str(path)
    # missing, a folder, a FIFO, unreadable: a UsageError naming the file
    data = read_bytes(path, "--world-to-camera matrix file", error=UsageError)
    if data[:6] == b"\x93NUMPY":
        try:
            m = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise UsageError(f"--world-to-camera {label}: not a readable .npy file ({e}); save the "
                             "matrix with numpy.save") from None
        if m.dtype.kind not in "fiu":
            raise UsageError(f"--world-to-camera {label}: holds {m.dtype} values; a pose is 16 numbers "
                             "(a 4x4 float array)")
        m = m.astype(np.float64)
    else:
        if Path(label).suffix.lower() == ".npy":
            raise UsageError(f"--world-to-camera {label}: not a .npy file (no NumPy header); save the "
                             "matrix with numpy.save, or write it as text, 4 rows of 4 numbers")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise UsageError(f"--world-to-camera {label}: neither a .npy file nor UTF-8 text; give the "
                             "matrix as a .npy file or as 4 rows of 4 numbers") from None
        rows = []
        for lineno, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].replace(",", " ").strip()
            if not line:
                continue
            try:
                rows.append([float(v) for v in line.split()])
            except ValueError:
                raise UsageError(f"--world-to-camera {label}, line {lineno}: {line[:60]!r} is not a row "
                                 "of numbers; write 4 rows of 4 numbers") from None
        if rows and len(set(map(len, rows))) != 1:
            raise UsageError(f"--world-to-camera {label}: rows of {sorted(set(map(len, rows)))} numbers; "
                             "a pose is 4 rows of 4 numbers")
        m = np.array(rows, dtype=np.float64)
    if m.shape != (4, 4):
        raise UsageError(f"--world-to-camera {label}: a matrix of shape {m.shape}, not 4x4; give the "
                         "full [R | t; 0 0 0 1] (OpenCV's 3x4 extrinsics with the row 0 0 0 1 added)")
    if not np.isfinite(m).all():
        i, j = map(int, np.argwhere(~np.isfinite(m))[0])
        raise UsageError(f"--world-to-camera {label}: entry [{i}][{j}] is {m[i, j]}; a pose has finite "
                         "numbers only")
    return m


def camera(args, scene):
    """The scene's camera changed by the camera options in ``args`` (argparse's namespace), or
    None when none is given. Conflicts and bad values are UsageErrors naming the options."""
    opts = CameraOptions.from_args(args)
    return None if opts is None else opts.camera(scene)


def _camera(options: CameraOptions, scene):
    from glpipe.scene import Camera
    opts = options.given()
    place = [o for o in ("--eye", "--target", "--up") if o in opts]
    base = scene.camera
    if options.fov is not None and base.projection == "orthographic":
        raise UsageError(f"--fov {options.fov:g}: the scene's camera is orthographic (a parallel "
                         "projection, no field of view); its view height is camera.ortho_height "
                         f"({base.ortho_height:g}) in the scene file")
    kw = dict(near=base.near, far=base.far, projection=base.projection, ortho_height=base.ortho_height)
    if options.near is not None:
        kw["near"] = options.near
    if options.far is not None:
        kw["far"] = options.far
    # the lens
    if options.intrinsics is not None:
        kw.update(intrinsics=options.intrinsics, intrinsics_size=tuple(options.size))
    elif options.fov is not None:
        kw["fov_y"] = options.fov
    elif base.intrinsics is not None:
        kw.update(intrinsics=base.intrinsics, intrinsics_size=base.intrinsics_size)
    else:
        kw["fov_y"] = base.fov_y
    # where it is
    if options.world_to_camera is not None:
        kw.update(world_to_camera=options.matrix, axes=options.axes or "opencv")
    elif place or (base.camera_to_world is None and base.world_to_camera is None
                   and base.intrinsics is None):
        # a look-at: the options given, the rest the scene camera's (derived from its pose, for
        # a posed camera); with intrinsics, its view matrix (intrinsics alone mean the origin)
        look = {k: getattr(options, k) if getattr(options, k) is not None else getattr(base, k) for k in _PLACE}
        if "intrinsics" in kw:
            from glpipe.scene.transforms import look_at
            kw.update(world_to_camera=_checked_look_at(look, look_at), axes="opengl")
        else:
            kw.update(look)
    else:
        kw.update(world_to_camera=base.view_matrix(), axes="opengl")
    try:
        return Camera(**kw)
    except SceneError as e:
        raise UsageError(f"the camera from {' '.join(opts)}: {e}") from None


def _checked_look_at(look: dict, look_at) -> np.ndarray:
    from glpipe.scene import Camera
    try:                # the look-at's own checks (eye == target, up parallel to the view)
        Camera(**look)
    except SceneError as e:
        raise UsageError(f"the camera from --eye/--target/--up: {e}") from None
    return look_at(look["eye"], look["target"], look["up"])


def with_camera(args, scene):
    """``scene`` with the camera the options in ``args`` make (the scene itself without any);
    ``args``: argparse's namespace, or CameraOptions (None: no options)."""
    if args is None:
        return scene
    opts = args if isinstance(args, CameraOptions) else CameraOptions.from_args(args)
    return scene if opts is None else opts.apply(scene)
