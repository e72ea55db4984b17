"""Scene files: TOML in, ``glpipe.scene.model.Scene`` out.

    scene = load_scene("examples/red_in_green.toml")

Every key the loader accepts is defined once, in :data:`SCHEMA`::

    SCHEMA[section][key] = (kind, default, doc)

Sections: ``"scene"`` (top-level keys), ``"camera"`` (the ``[camera]`` table),
``"lights"`` (each ``[[lights]]`` table), ``"materials"`` (each ``[materials.NAME]``
table, and an inline ``material = {...}`` table of an object), ``"objects"`` (each
``[[objects]]`` table) and ``"mesh_params.<mesh>"`` (the ``[objects.mesh_params]``
table of an object whose ``mesh`` is ``<mesh>``; built from the primitive's signature).
``kind`` is a :class:`Kind`; ``str(kind)`` says in words what a value must look like.
A default of ``REQUIRED`` means the key must be given; ``None`` means "not set".

Every error is a :class:`~glpipe.errors.SceneError` whose message starts with
``<file>: <key path>: `` (``<file>: line N: `` for TOML syntax errors), e.g.
``scene.toml: objects[2].material.diffuse: must have 3 components, got 2: [0.1, 0.2]``.
Array indices in key paths count from 0: ``objects[0]`` is the first ``[[objects]]``.
"""
from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from glpipe.scene import primitives
from glpipe.errors import MeshError, SceneError
from glpipe.formats.inputs import check_regular, exists, read_bytes
from glpipe.scene.model import (AXES, BLEND_MODES, DEFAULT_SIZE, TRANSPARENCY_ORDERS, PROJECTIONS, CULL_MODES, DEPTH_FUNCS, INTERPOLATIONS, MATERIAL_PRESETS, MAX_FLOAT, MAX_LIGHTS,
                    PROCEDURAL_TEXTURES, SAMPLE_COUNTS, SHADING_MODES, TEXTURE_FILTERS, TEXTURE_INTERPOLATIONS, TEXTURE_MIN_FILTERS,
                    TEXTURE_USES, TEXTURE_WRAPS, Camera, Light, Material, Object, Scene, Texture,
                    check_size)

__all__ = ["load_scene", "SCHEMA", "Kind", "REQUIRED"]


class _Required:
    def __repr__(self):
        return "REQUIRED"


REQUIRED = _Required()


class _Fail(Exception):
    """Internal: a problem at a key path; ``load_scene`` adds the file name."""

    def __init__(self, path: str, message: str):
        super().__init__(path, message)
        self.path, self.message = path, message


def _fail(path: str, message: str):
    raise _Fail(path, message)


def _show(value) -> str:
    """A value as an error message quotes it, cut to about 100 characters."""
    text = _show_whole(value)
    if len(text) > 100 and not isinstance(value, int):     # long integers: abbreviate_numbers
        text = f"{text[:60]}...{text[-20:]} ({len(text)} characters)"
    return text


def _show_whole(value) -> str:
    if isinstance(value, dict):
        keys = ", ".join(value)
        return f"a table {{{keys}}}" if keys else "an empty table {}"
    if isinstance(value, list):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, str)):
        return repr(value)
    return f"{value!r} ({type(value).__name__})"


# ------------------------------------------------------------------------- kinds
class Kind(NamedTuple):
    """How a value must look (``name``, for messages and docs) and how it is checked:
    ``parse(path, value)`` returns the value for the scene model or raises."""

    name: str
    parse: Callable[[str, Any], Any] | None

    def __str__(self):
        return self.name


def _number(path, value, minimum=None, strict=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, f"must be a number, got {_show(value)}")
    try:
        v = float(value)
    except OverflowError:                       # an integer beyond any float
        v = MAX_FLOAT * 2
    if not math.isfinite(v):
        _fail(path, f"must be finite, got {_show(value)}")
    if abs(v) > MAX_FLOAT:
        _fail(path, f"must be within +-{MAX_FLOAT:.4g} (float32, what the renderers compute in), "
                    f"got {_show(value)}")
    if minimum is not None and (v <= minimum if strict else v < minimum):
        _fail(path, f"must be {'>' if strict else '>='} {minimum:g}, got {_show(value)}")
    return v


def _vector(path, value, n=3, minimum=None, what="numbers"):
    if not isinstance(value, list):
        _fail(path, f"must be a list of {n} {what}, got {_show(value)}")
    if len(value) != n:
        _fail(path, f"must have {n} components, got {len(value)}: {_show(value)}")
    return tuple(_number(f"{path}[{i}]", v, minimum) for i, v in enumerate(value))


def _positive_int(path, value):
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, f"must be a positive integer, got {_show(value)}")
    if value < 1:
        _fail(path, f"must be a positive integer, got {_show(value)}")
    return value


def _samples(path, value):
    if isinstance(value, bool) or not isinstance(value, int) or value not in SAMPLE_COUNTS:
        _fail(path, f"must be 1, 2 or 4 (samples per pixel; 1 = no anti-aliasing), got {_show(value)}")
    return value


def _integer(path, value):
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, f"must be an integer, got {_show(value)}")
    return value


def _unit(path, value):
    v = _number(path, value)
    if not 0.0 <= v <= 1.0:
        _fail(path, f"must be in [0, 1], got {_show(value)}")
    return v


def _string(path, value):
    if not isinstance(value, str):
        _fail(path, f"must be a string, got {_show(value)}")
    return value


def _bool(path, value):
    if not isinstance(value, bool):
        _fail(path, f"must be true or false, got {_show(value)}")
    return value


def _choice_kind(choices) -> Kind:
    def parse(path, value):
        if not isinstance(value, str):
            _fail(path, f"must be one of {_quoted(choices)}; got {_show(value)}")
        if value not in choices:
            _fail(path, f"must be one of {_quoted(choices)}; got {_show(value)}"
                  f"{_suggest(value, choices)}")
        return value
    return Kind(" | ".join(f'"{c}"' for c in choices), parse)


def _scale(path, value):
    if isinstance(value, list):
        s = _vector(path, value)
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(path, f"must be a number or a list of 3 numbers, got {_show(value)}")
        s = (_number(path, value),) * 3
    if any(c == 0 for c in s):
        _fail(path, f"must not be zero (in any component), got {_show(value)}")
    return s


def _quoted(names) -> str:
    return ", ".join(f'"{n}"' for n in names)


def _suggest(word, candidates, before=" ", after="") -> str:
    """A "(did you mean 'x'?)" hint when a candidate is close to ``word``, else an empty string."""
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1, cutoff=0.6)
    return f"{before}(did you mean {close[0]!r}?){after}" if close else ""


def _matrix4(path, value):
    if not isinstance(value, list) or len(value) != 4:
        _fail(path, f"must be a 4x4 matrix, a list of 4 rows of 4 numbers, got {_show(value)}")
    return tuple(_vector(f"{path}[{i}]", row, n=4) for i, row in enumerate(value))


def _intrinsics(path, value):
    if isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) for r in value):
        return tuple(_vector(f"{path}[{i}]", row) for i, row in enumerate(value))
    if isinstance(value, list) and len(value) == 4:
        return _vector(path, value, n=4)
    _fail(path, f"must be [fx, fy, cx, cy] or a 3x3 K [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got "
                f"{_show(value)}")


def _max_anisotropy(path, value):
    if _number(path, value) != 1:
        _fail(path, f"must be 1, got {_show(value)}: anisotropic filtering is not supported (the reference "
                    "does not reproduce llvmpipe's anisotropic filter, so the backends would disagree); use "
                    'min_filter = "linear_mipmap_linear" for filtered minification')
    return value


COLOR = Kind("[r, g, b], each >= 0", lambda p, v: _vector(p, v, minimum=0.0))
VEC3 = Kind("[x, y, z]", _vector)
ATTENUATION = Kind("[constant, linear, quadratic], each >= 0", lambda p, v: _vector(p, v, minimum=0.0))
NUMBER = Kind("number", _number)
NONNEG = Kind("number >= 0", lambda p, v: _number(p, v, minimum=0.0))
POSITIVE = Kind("number > 0", lambda p, v: _number(p, v, minimum=0.0, strict=True))
POSITIVE_INT = Kind("integer >= 1", _positive_int)
UNIT = Kind("number in [0, 1]", _unit)
SAMPLES = Kind("1 | 2 | 4", _samples)
MESH_INT = Kind("integer (the mesh sets the minimum)", _integer)
STRING = Kind("string", _string)
BOOL = Kind("true | false", _bool)
SCALE = Kind("number or [sx, sy, sz], non-zero", _scale)
MATRIX4 = Kind("4x4 matrix [[a, b, c, d], ...], row by row", _matrix4)
INTRINSICS = Kind("[fx, fy, cx, cy] or [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]", _intrinsics)
MESH = Kind(" | ".join(f'"{m}"' for m in primitives.PRIMITIVES)
            + ' | "path.obj" | "path.ply" | "path.stl" | "path.off" | "path.glb" | "path.gltf"', None)
MATERIAL_REF = Kind("material name (from [materials] or a preset) or inline table", None)
PRESET = Kind(" | ".join(f'"{m}"' for m in MATERIAL_PRESETS), None)
TABLE = Kind("table", None)
ARRAY_OF_TABLES = Kind("array of tables", None)
TABLE_OF_TABLES = Kind("table of tables", None)


def _default(cls, name):
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # pragma: no cover - none today
        return f.default_factory()
    return REQUIRED


# ------------------------------------------------------------------------ schema
_SCENE_KEYS = {
    "description": (STRING, _default(Scene, "description"),
                    "One sentence saying what a correct image of the scene shows."),
    "width": (POSITIVE_INT, DEFAULT_SIZE, "Default image width in pixels (required with "
              "camera.intrinsics: the width K is for)."),
    "height": (POSITIVE_INT, DEFAULT_SIZE, "Default image height in pixels (required with "
               "camera.intrinsics)."),
    "samples": (SAMPLES, _default(Scene, "samples"),
                "Multisample anti-aliasing: samples per pixel (1 = none). llvmpipe has 4 only."),
    "background": (COLOR, _default(Scene, "background"),
                   "Colour of pixels no object covers."),
    "global_ambient": (COLOR, _default(Scene, "global_ambient"),
                       "Ambient light present without any light source (times each material's ambient)."),
    "camera": (TABLE, {}, "The [camera] table; every key optional."),
    "lights": (ARRAY_OF_TABLES, [], f"[[lights]] tables, at most {MAX_LIGHTS}."),
    "materials": (TABLE_OF_TABLES, {}, "[materials.NAME] tables, named materials objects can use."),
    "objects": (ARRAY_OF_TABLES, [], "[[objects]] tables, drawn in order (see transparency)."),
    "transparency": (_choice_kind(TRANSPARENCY_ORDERS), _default(Scene, "transparency"),
                     "Draw order: ordered draws the objects as listed; sorted draws the opaque "
                     "ones first, as listed, then the blended ones back to front by the centres "
                     "of their bounding boxes in eye space (ties as listed). See docs/blending.md."),
}

_CAMERA_KEYS = {
    "eye": (VEC3, _default(Camera, "eye"), "Camera position, world space."),
    "target": (VEC3, _default(Camera, "target"), "Point the camera looks at, world space."),
    "up": (VEC3, _default(Camera, "up"), "Up direction; must not be parallel to target - eye."),
    "fov_y": (NUMBER, _default(Camera, "fov_y"), "Vertical field of view in degrees, in (0, 180)."),
    "near": (NUMBER, _default(Camera, "near"), "Near clip distance along the view direction, > 0."),
    "far": (NUMBER, _default(Camera, "far"), "Far clip distance, > near."),
    "projection": (_choice_kind(PROJECTIONS), _default(Camera, "projection"),
                   "perspective, or orthographic: parallel rays, a view volume ortho_height high "
                   "(and ortho_height x width/height wide) centred on the view axis."),
    "ortho_height": (POSITIVE, _default(Camera, "ortho_height"),
                     "Height of the orthographic view volume, world units."),
    "camera_to_world": (MATRIX4, None, "The camera's pose, instead of eye/target/up: its axes "
                        "(see axes) and position in world space; a rotation and a translation."),
    "world_to_camera": (MATRIX4, None, "The inverse pose (the view matrix; OpenCV's extrinsics "
                        "R and t), instead of camera_to_world."),
    "axes": (_choice_kind(AXES), None, "The camera axes of the pose: opengl (x right, y up, looks "
             "down -z) or opencv (x right, y down, looks down +z); default opencv with intrinsics, "
             "else opengl."),
    "intrinsics": (INTRINSICS, None, "OpenCV pinhole intrinsics in pixels of the scene's width x "
                   "height image (give both): pixel (u, v), row v from the top, has its centre at "
                   "(u, v); replaces fov_y. Without a pose the camera sits at the world origin "
                   "in OpenCV axes."),
}

_LIGHT_KEYS = {
    "position": (VEC3, None, "Point light position, world space (give position or direction)."),
    "direction": (VEC3, None, "Directional light: the way the light travels, world space, non-zero."),
    "ambient": (COLOR, _default(Light, "ambient"), "Ambient intensity (times the material's ambient)."),
    "diffuse": (COLOR, _default(Light, "diffuse"), "Diffuse intensity (times the material's diffuse)."),
    "specular": (COLOR, _default(Light, "specular"), "Specular intensity (times the material's specular)."),
    "spot_direction": (VEC3, _default(Light, "spot_direction"),
                       "Spotlight axis, world space (used when spot_cutoff != 180)."),
    "spot_cutoff": (NUMBER, _default(Light, "spot_cutoff"),
                    "Spotlight half-angle in degrees, in [0, 90]; 180 = not a spot."),
    "spot_exponent": (NONNEG, _default(Light, "spot_exponent"),
                      "Spotlight falloff: the spot factor is cos(angle)^spot_exponent."),
    "attenuation": (ATTENUATION, _default(Light, "attenuation"),
                    "Point light falloff 1/(constant + linear*d + quadratic*d^2); not all zero."),
}

_MATERIAL_KEYS = {
    "preset": (PRESET, None, "Start from this built-in material; the other keys override it."),
    "ambient": (COLOR, _default(Material, "ambient"), "Ambient reflection coefficients."),
    "diffuse": (COLOR, _default(Material, "diffuse"), "Diffuse reflection coefficients."),
    "specular": (COLOR, _default(Material, "specular"),
                 "Specular reflection coefficients (equal r, g, b: highlights the light's colour)."),
    "shininess": (NONNEG, _default(Material, "shininess"), "Phong exponent f, >= 0."),
    "emission": (COLOR, _default(Material, "emission"), "Colour the surface emits, added unlit."),
    "opacity": (UNIT, _default(Material, "opacity"),
                "The fragments' alpha (times the alpha of a diffuse or color image texture); used by "
                "an object's blend and alpha_cutoff only."),
}

_OBJECT_KEYS = {
    "mesh": (MESH, REQUIRED, "Built-in mesh name, or a Wavefront .obj file (path relative to the "
             "scene file; one object per usemtl material, with the MTL's materials and maps, "
             "d/Tr as the opacity and blend \"alpha\" below 1), or a "
             "PLY, STL, OFF, glTF or GLB file read by trimesh (`pip install 'glpipe[formats]'`; one "
             "object per geometry, with the file's vertex colours, materials and base colour "
             "texture, glTF's alphaMode as blend/alpha_cutoff: see glpipe.formats.meshes)."),
    "mesh_params": (TABLE, {}, "Parameters for the mesh (see mesh_params.<mesh>)."),
    "material": (MATERIAL_REF, None,
                 "Material name ([materials] first, then presets) or inline table; default: grey "
                 "(for .obj meshes: the MTL material, which this key overrides)."),
    "shading": (_choice_kind(SHADING_MODES), _default(Object, "shading"),
                "flat: one colour per face; gouraud: lit per vertex; phong: lit per pixel."),
    "interpolation": (_choice_kind(INTERPOLATIONS), _default(Object, "interpolation"),
                      "How vertex outputs are interpolated across a triangle."),
    "cull": (_choice_kind(CULL_MODES), None,
             "Faces to cull; default back for closed meshes, none for open ones (plane)."),
    "two_sided": (BOOL, _default(Object, "two_sided"), "Light back faces with the flipped normal."),
    "depth_func": (_choice_kind(DEPTH_FUNCS), _default(Object, "depth_func"), "Depth test."),
    "translate": (VEC3, _default(Object, "translate"), "Translation, applied last."),
    "rotate": (VEC3, _default(Object, "rotate"),
               "Rotation in degrees about x, then y, then z (after scaling)."),
    "scale": (SCALE, _default(Object, "scale"), "Uniform (number) or per-axis [sx, sy, sz] scale."),
    "model": (MATRIX4, None, "The object -> world matrix, instead of translate/rotate/scale: row by "
              "row, for column vectors (translation in the last column, last row [0, 0, 0, 1])."),
    "textures": (ARRAY_OF_TABLES, [], "[[objects.textures]] tables, at most one per use."),
    "blend": (_choice_kind(BLEND_MODES), _default(Object, "blend"),
              "How the fragments combine with the frame: opaque replaces; alpha: src*a + "
              "dst*(1 - a); premultiplied: src + dst*(1 - a); additive: src*a + dst; multiply: "
              "src*dst (see docs/blending.md, also for the frame's alpha channel)."),
    "alpha_cutoff": (UNIT, _default(Object, "alpha_cutoff"),
                     "Discard fragments whose alpha is below this (cut-outs); 0 keeps every one."),
    "depth_write": (BOOL, None, "Whether the object's fragments write the depth buffer; default "
                    "true for opaque objects, false for blended ones."),
}

_TEXTURE_KEYS = {
    "source": (Kind(" | ".join(f'"{p}"' for p in PROCEDURAL_TEXTURES) + " | image path", None), REQUIRED,
               "A procedural texture's name, or an image file (PNG, JPEG; path relative to the scene file)."),
    "use": (_choice_kind(TEXTURE_USES), _default(Texture, "use"),
            "color: added as emission (the face glows); ambient/diffuse/specular: multiplies those "
            "coefficients; bump: the red channel is a height map tilting the normal (Phong shading)."),
    "filter": (_choice_kind(TEXTURE_FILTERS), _default(Texture, "filter"),
               "Image texture filtering: shorthand for min_filter and mag_filter both."),
    "min_filter": (_choice_kind(TEXTURE_MIN_FILTERS), None,
                   "Minification filter (GL's six; trilinear = linear_mipmap_linear); the *_mipmap_* ones "
                   "sample glpipe's mip chain (docs/mipmaps.md); default: filter."),
    "mag_filter": (_choice_kind(TEXTURE_FILTERS), None, "Magnification filter; default: filter."),
    "mipmaps": (Kind("[path, ...]", None), [],
                "The mip chain's levels 1..n as image files (each half the last, down to 1x1; paths "
                "relative to the scene file); default: glpipe's 2x2 box chain."),
    "max_anisotropy": (Kind("1", _max_anisotropy), _default(Texture, "max_anisotropy"),
                       "Only 1: anisotropic filtering is refused (the reference does not model llvmpipe's)."),
    "wrap": (_choice_kind(TEXTURE_WRAPS), _default(Texture, "wrap"), "Image texture wrapping outside [0, 1]."),
    "interpolation": (_choice_kind(TEXTURE_INTERPOLATIONS), _default(Texture, "interpolation"),
                      "perspective: hyperbolic (correct); affine: screen-linear, the warped look."),
    "scale": (Kind("[repeat_s, repeat_t]", lambda p, v: _vector(p, v, n=2)), _default(Texture, "scale"),
              "Repetitions along s and t."),
    "params": (TABLE, {}, "The procedural texture's parameters (see the procedural textures table)."),
    "bump_height": (NUMBER, _default(Texture, "bump_height"), "Strength of a bump map."),
}

_MESH_PARAM_DOCS = {
    "slices": "Segments around the axis (longitude).",
    "stacks": "Segments from pole to pole (latitude).",
    "radius": "Radius.",
    "major_segments": "Segments around the ring.",
    "minor_segments": "Segments around the tube.",
    "major_radius": "Distance from the centre to the middle of the tube.",
    "minor_radius": "Radius of the tube.",
    "tessellation": "Each flat face is split into tessellation x tessellation quads.",
    "size": "Edge length.",
    "width": "Width along x.",
    "height": "Wall height.",
    "roof": "Height of the roof ridge above the walls.",
    "depth": "Length along z.",
}


def _mesh_param_keys(fn) -> dict:
    keys = {}
    for p in inspect.signature(fn).parameters.values():
        if p.kind not in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) or p.default is p.empty:
            continue
        if isinstance(p.default, int) and not isinstance(p.default, bool):
            kind = MESH_INT
        else:
            kind = POSITIVE
        keys[p.name] = (kind, p.default, _MESH_PARAM_DOCS.get(p.name, f"See primitives.{fn.__name__}."))
    return keys


_OBJ_PARAMS = {
    "smooth": (BOOL, None, "Compute missing normals smooth (area-weighted) instead of flat (Newell); "
               "default: smooth inside the file's `s` groups."),
    "crease_angle": (NONNEG, None, "Smooth, but faces meeting at more than this angle (degrees) keep "
                     "separate normals."),
    "closed": (BOOL, None, "Whether back faces are culled by default; default: true when the surface "
               "is watertight."),
}

_FILE_PARAMS = {
    "smooth": (BOOL, None, "Compute the normals smooth (area-weighted) or flat (Newell) instead of using "
               "the file's; default: the file's vertex normals, else smooth."),
    "crease_angle": (NONNEG, None, "Computed normals smooth, but faces meeting at more than this angle "
                     "(degrees) keep separate normals."),
    "closed": (BOOL, None, "Whether back faces are culled by default; default: true when the surface "
               "is watertight."),
}

SCHEMA: dict[str, dict[str, tuple]] = {
    "scene": _SCENE_KEYS,
    "camera": _CAMERA_KEYS,
    "lights": _LIGHT_KEYS,
    "materials": _MATERIAL_KEYS,
    "objects": _OBJECT_KEYS,
    "textures": _TEXTURE_KEYS,
    **{f"mesh_params.{name}": _mesh_param_keys(fn) for name, fn in primitives.PRIMITIVES.items()},
    "mesh_params.obj": _OBJ_PARAMS,
    "mesh_params.file": _FILE_PARAMS,
}


# ------------------------------------------------------------------------ loader
def _join(path: str, key: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_-]+", key):
        key = '"' + key.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return f"{path}.{key}" if path else key


def _check_keys(path: str, table: dict, keys: dict, what: str):
    for k in table:
        if k not in keys:
            _fail(_join(path, k), f"unknown key {k!r}{_suggest(k, keys)}; valid keys in {what} "
                  f"are: {', '.join(keys)}")


def _table(path, value, what):
    if not isinstance(value, dict):
        _fail(path, f"must be a table ({what}), got {_show(value)}")
    return value


def _array_of_tables(path, value, header):
    if isinstance(value, dict):
        _fail(path, f"must be an array of tables (write [[{header}]] for each one), got {_show(value)}")
    if not isinstance(value, list):
        _fail(path, f"must be an array of tables (write [[{header}]] for each one), got {_show(value)}")
    for i, item in enumerate(value):
        if not isinstance(item, dict):
            _fail(f"{path}[{i}]", f"must be a table, got {_show(item)}")
    return value


def _parse_keys(path: str, table: dict, keys: dict, skip=()) -> dict:
    """Parse the keys of ``table`` whose kind has a parser (tables, meshes and material
    references are the caller's), except ``skip``; returns constructor keyword arguments."""
    out = {}
    for k, (kind, _default_value, _doc) in keys.items():
        if k in table and k not in skip and kind.parse is not None:
            out[k] = kind.parse(_join(path, k), table[k])
    return out


_MODEL_FIELD = re.compile(r"^(?:material|light|camera|object)\.(\w+)((?:\[\d+\])*)\s*(.*)$", re.S)


def _model(path: str, build: Callable[..., Any], kw: dict):
    """``build(**kw)`` (a scene-model constructor); its validation errors are re-raised at
    ``path``: "material.diffuse must ..." becomes "<path>.diffuse: must ...", with the
    offending value appended when the model's message does not quote it."""
    try:
        return build(**kw)
    except (SceneError, MeshError) as e:
        msg = str(e)
        m = _MODEL_FIELD.match(msg)
        if not m:
            raise _Fail(path, msg) from e
        field, index, rest = m.groups()
        rest = rest or "is invalid"
        if not index and field in kw:
            v = kw[field]
            shown = _show(list(v) if isinstance(v, tuple) else v)
            if shown not in rest:
                rest = f"{rest}; got {shown}"
        raise _Fail(_join(path, field) + index, rest) from e


class _Loader:
    def __init__(self, doc: dict, base_dir: Path = Path(".")):
        self.doc = doc
        self.base_dir = base_dir
        self.materials: dict[str, Material] = {}

    def scene(self, name: str) -> Scene:
        doc = self.doc
        _check_keys("", doc, _SCENE_KEYS, "the top level")
        kw = _parse_keys("", doc, _SCENE_KEYS)
        camera = self.camera(doc["camera"], doc) if "camera" in doc else Camera()
        lights_doc = _array_of_tables("lights", doc.get("lights", []), "lights")
        if len(lights_doc) > MAX_LIGHTS:
            _fail("lights", f"a scene may have at most {MAX_LIGHTS} lights, got {len(lights_doc)}")
        lights = [self.light(f"lights[{i}]", t) for i, t in enumerate(lights_doc)]
        mats = _table("materials", doc.get("materials", {}), "one [materials.NAME] table per material")
        for mname, mt in mats.items():
            p = _join("materials", mname)
            self.materials[mname] = self.material(
                p, _table(p, mt, "material keys: " + ", ".join(_MATERIAL_KEYS)))
        objs_doc = _array_of_tables("objects", doc.get("objects", []), "objects")
        objects = [o for i, t in enumerate(objs_doc) for o in self.object(f"objects[{i}]", t)]
        return _model("", Scene, dict(objects=objects, lights=lights, camera=camera,
                                      name=name, **kw))

    def camera(self, value, doc) -> Camera:
        t = _table("camera", value, "camera keys: " + ", ".join(_CAMERA_KEYS))
        _check_keys("camera", t, _CAMERA_KEYS, "[camera]")
        kw = _parse_keys("camera", t, _CAMERA_KEYS)
        posed = [k for k in ("camera_to_world", "world_to_camera", "intrinsics") if k in t]
        if "camera_to_world" in t and "world_to_camera" in t:
            _fail("camera.world_to_camera", "give camera_to_world or world_to_camera, not both "
                  "(one is the other's inverse)")
        for k in ("eye", "target", "up"):
            if k in t and posed:
                _fail(_join("camera", k), f"not with camera.{posed[0]}: the camera's place comes "
                      "from its pose (or, for intrinsics alone, the world origin)")
        if "intrinsics" in t:
            if "fov_y" in t:
                _fail("camera.fov_y", "not with camera.intrinsics: fy sets the field of view")
            missing = [k for k in ("width", "height") if k not in doc]
            if missing:
                _fail("camera.intrinsics", f"give the image's {' and '.join(missing)} at the top "
                      "level: K is in pixels of one image size")
            kw["intrinsics_size"] = (doc["width"], doc["height"])
        return _model("camera", Camera, kw)

    def light(self, path, t) -> Light:
        _check_keys(path, t, _LIGHT_KEYS, "[[lights]]")
        if ("position" in t) == ("direction" in t):
            _fail(path, "give exactly one of position (a point light) or direction (a directional "
                  "light, the way the light travels)" + (", not both" if "position" in t else ""))
        kw = _parse_keys(path, t, _LIGHT_KEYS)
        return _model(path, Light, kw)

    def material(self, path, t) -> Material:
        _check_keys(path, t, _MATERIAL_KEYS, "a material")
        base = {}
        if "preset" in t:
            preset = t["preset"]
            if not isinstance(preset, str) or preset not in MATERIAL_PRESETS:
                _fail(_join(path, "preset"), f"unknown preset {_show(preset)}"
                      f"{_suggest(preset, MATERIAL_PRESETS) if isinstance(preset, str) else ''}; "
                      f"presets are {', '.join(MATERIAL_PRESETS)}")
            base = dataclasses.asdict(MATERIAL_PRESETS[preset])
        kw = {**base, **_parse_keys(path, t, _MATERIAL_KEYS)}
        return _model(path, Material, kw)

    def material_ref(self, path, value) -> Material:
        if isinstance(value, dict):
            return self.material(path, value)
        if not isinstance(value, str):
            _fail(path, f"must be a material name or an inline table, got {_show(value)}")
        if value in self.materials:
            return self.materials[value]
        if value in MATERIAL_PRESETS:
            return MATERIAL_PRESETS[value]
        names = list(self.materials) + [n for n in MATERIAL_PRESETS if n not in self.materials]
        own = (f"materials defined in this file: {', '.join(self.materials)}; "
               if self.materials else "this file defines no [materials]; ")
        _fail(path, f"unknown material {value!r}{_suggest(value, names)}; {own}"
              f"presets: {', '.join(MATERIAL_PRESETS)}")

    def mesh(self, path, t):
        if "mesh" not in t:
            _fail(_join(path, "mesh"), f"missing; every object needs a mesh, one of "
                  f"{', '.join(primitives.PRIMITIVES)}")
        name = t["mesh"]
        mpath = _join(path, "mesh")
        if not isinstance(name, str):
            _fail(mpath, f"must be a mesh name ({', '.join(primitives.PRIMITIVES)}), got {_show(name)}")
        if name.lower().endswith(".obj"):
            return self.obj_mesh(path, t, name)
        from glpipe.formats.meshes import is_mesh_file
        if is_mesh_file(name):
            return self.file_mesh(path, t, name)
        if name not in primitives.PRIMITIVES:
            _fail(mpath, f"unknown mesh {name!r}{_suggest(name, primitives.PRIMITIVES)}; "
                  f"built-in meshes are {', '.join(primitives.PRIMITIVES)}")
        keys = SCHEMA[f"mesh_params.{name}"]
        ppath = _join(path, "mesh_params")
        params_doc = _table(ppath, t.get("mesh_params", {}),
                            f"parameters for {name}: {', '.join(keys) or 'none'}")
        _check_keys(ppath, params_doc, keys, f"mesh_params for {name!r}")
        params = _parse_keys(ppath, params_doc, keys)
        try:
            return primitives.make(name, **params)
        except (SceneError, MeshError) as e:
            msg = str(e)
            m = re.match(rf"^{re.escape(name)} (\w+) (.*)$", msg, re.S)
            if m and m.group(1) in keys:
                raise _Fail(_join(ppath, m.group(1)), m.group(2)) from e
            raise _Fail(mpath, msg) from e

    def texture(self, path, t) -> Texture:
        from glpipe.scene.procedural import pack_params
        from glpipe.formats.textures import load_image
        _check_keys(path, t, _TEXTURE_KEYS, "[[objects.textures]]")
        if "source" not in t:
            _fail(_join(path, "source"), "missing; give a procedural texture "
                  f"({', '.join(PROCEDURAL_TEXTURES)}) or an image path")
        src = t["source"]
        spath = _join(path, "source")
        if not isinstance(src, str) or not src:
            _fail(spath, f"must be a procedural texture name or an image path, got {_show(src)}")
        kw = _parse_keys(path, t, _TEXTURE_KEYS, skip=("source", "params", "mipmaps"))
        if "mipmaps" in t:
            kw["mipmaps"] = self.mipmap_images(_join(path, "mipmaps"), t["mipmaps"])
        params = _table(_join(path, "params"), t.get("params", {}), "procedural texture parameters")
        if src in PROCEDURAL_TEXTURES:
            try:
                pack_params(src, params)
            except SceneError as e:
                raise _Fail(_join(path, "params"), str(e)) from e
            return _model(path, Texture, dict(source=src, params=params, **kw))
        if params:
            _fail(_join(path, "params"), "only procedural textures take params; "
                  f"{src!r} is an image")
        image_path = (self.base_dir / src)
        # only a missing file can be a mistyped procedural name; anything else that is
        # there (a FIFO, a directory) is refused by load_image, saying what it is
        if not exists(image_path):
            hint = _suggest(src, PROCEDURAL_TEXTURES)
            _fail(spath, f"{src!r} is neither a procedural texture ({', '.join(PROCEDURAL_TEXTURES)})"
                  f"{hint} nor an image file (looked for {os.path.abspath(image_path)})")
        try:
            image = load_image(image_path)
        except SceneError as e:
            raise _Fail(spath, str(e)) from e
        return _model(path, Texture, dict(source=str(image_path), image=image, **kw))

    def mipmap_images(self, path, value) -> list:
        """[[objects.textures]] mipmaps: a list of image paths -> their texels, level 1 first."""
        from glpipe.formats.textures import load_image
        if not isinstance(value, list):
            _fail(path, f"must be a list of image paths (levels 1, 2, ... of the mip chain), got {_show(value)}")
        images = []
        for i, name in enumerate(value):
            ipath = f"{path}[{i}]"
            if not isinstance(name, str) or not name:
                _fail(ipath, f"must be an image path, got {_show(name)}")
            file = self.base_dir / name
            if not exists(file):
                _fail(ipath, f"no such image file (looked for {os.path.abspath(file)})")
            try:
                images.append(load_image(file))
            except SceneError as e:
                raise _Fail(ipath, str(e)) from e
        return images

    def obj_mesh(self, path, t, name):
        """An .obj file -> [(mesh, MtlMaterial or None)], one per material group."""
        from glpipe.formats.objfile import load_obj
        mpath = _join(path, "mesh")
        ppath = _join(path, "mesh_params")
        params_doc = _table(ppath, t.get("mesh_params", {}), f"parameters for .obj meshes: {', '.join(_OBJ_PARAMS)}")
        _check_keys(ppath, params_doc, _OBJ_PARAMS, "mesh_params for an .obj mesh")
        params = _parse_keys(ppath, params_doc, _OBJ_PARAMS)
        file = self.base_dir / name
        if not exists(file):
            _fail(mpath, f"{name!r} is not a built-in mesh and no such file (looked for {file.absolute()})")
        try:
            model = load_obj(file, **params)
        except (SceneError, MeshError) as e:
            raise _Fail(mpath, str(e)) from e
        parts = []
        for mesh, mtl_name in model.split():
            object.__setattr__(mesh, "source", str(file.resolve()))
            parts.append((mesh, model.materials.get(mtl_name) if mtl_name else None))
        return parts

    def file_mesh(self, path, t, name):
        """A PLY/STL/OFF/glTF/GLB file -> [MeshPart], one per geometry (glpipe.formats.meshes)."""
        from glpipe.formats.meshes import load_mesh_file
        mpath = _join(path, "mesh")
        ppath = _join(path, "mesh_params")
        params_doc = _table(ppath, t.get("mesh_params", {}),
                            f"parameters for mesh files: {', '.join(_FILE_PARAMS)}")
        _check_keys(ppath, params_doc, _FILE_PARAMS, "mesh_params for a mesh file")
        params = _parse_keys(ppath, params_doc, _FILE_PARAMS)
        file = self.base_dir / name
        if not exists(file):
            _fail(mpath, f"{name!r} is not a built-in mesh and no such file (looked for {file.absolute()})")
        try:
            return load_mesh_file(file, **params)
        except (SceneError, MeshError) as e:
            raise _Fail(mpath, str(e)) from e

    def object(self, path, t) -> list:
        """One [[objects]] table -> its Objects (several for an .obj with several materials)."""
        from glpipe.formats.textures import load_image
        _check_keys(path, t, _OBJECT_KEYS, "[[objects]]")
        both = [k for k in ("translate", "rotate", "scale") if k in t]
        if "model" in t and both:
            _fail(_join(path, both[0]), "not with model: the model matrix is the whole object -> "
                  "world transform; give one or the other")
        mesh = self.mesh(path, t)
        kw = _parse_keys(path, t, _OBJECT_KEYS)
        if "material" in t:
            kw["material"] = self.material_ref(_join(path, "material"), t["material"])
        tpath = _join(path, "textures")
        textures = _array_of_tables(tpath, t.get("textures", []), "objects.textures")
        kw["textures"] = [self.texture(f"{tpath}[{i}]", tt) for i, tt in enumerate(textures)]
        if not isinstance(mesh, list):
            return [_model(path, Object, dict(mesh=mesh, **kw))]
        from glpipe.formats.meshes import MeshPart
        if mesh and isinstance(mesh[0], MeshPart):
            # the file's material and textures unless the scene gives its own; its alphaMode
            # (blend, alpha_cutoff) with its material, unless the scene gives those keys
            return [(_file_opaque_object if part.material is not None and "material" not in t
                     and "blend" not in t else _model)(path, Object, dict(kw, mesh=part.mesh, **(
                {"material": part.material, **_file_alpha(t, part.blend, part.alpha_cutoff)}
                if part.material is not None and "material" not in t else {}),
                **({"textures": list(part.textures)} if part.textures and not textures else {})))
                for part in mesh]
        objects = []
        for m, mtl in mesh:
            okw = dict(kw)
            if mtl is not None and "material" not in t:
                okw["material"] = mtl.material
                okw.update(_file_alpha(t, mtl.blend, 0.0))
            if mtl is not None and not textures and m.face_texcoords is not None:
                texs = []
                for use, img in mtl.maps.items():
                    try:
                        image = load_image(img)
                    except SceneError as e:
                        raise _Fail(_join(path, "mesh"), f"{mtl.where}: {e}") from e
                    try:
                        texs.append(Texture(source=img, image=image, use=use,
                                            scale=mtl.scales.get(use, (1.0, 1.0)),
                                            bump_height=mtl.bump_height if use == "bump" else 1.0))
                    except SceneError as e:
                        raise _Fail(_join(path, "mesh"), f"{mtl.where}: {e}") from e
                okw["textures"] = texs
            objects.append(_model(path, Object, dict(mesh=m, **okw)))
        return objects


def _file_opaque_object(path: str, build, kw: dict):
    """``_model`` of an object whose material and blend are a mesh file's: a glTF OPAQUE
    material's baseColorFactor alpha is unused by glTF's own rule, so the model's warning that
    an opaque object's opacity has no effect is not the file's reader's to hear."""
    import warnings
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"object \(mesh .*\): material\.opacity .* has no effect")
        return _model(path, build, kw)


def _file_alpha(t: dict, blend: str, alpha_cutoff: float) -> dict:
    """The blend and alpha_cutoff a mesh file's material asks for (glTF alphaMode, MTL d/Tr),
    as Object keywords, each unless the [[objects]] table gives its own."""
    out = {}
    if "blend" not in t and blend != "opaque":
        out["blend"] = blend
    if "alpha_cutoff" not in t and alpha_cutoff > 0:
        out["alpha_cutoff"] = alpha_cutoff
    return out


_TOML_POS = re.compile(r"\(at line (\d+), column (\d+)\)")


def _read(label: str, path: Path) -> dict:
    # refuses a FIFO, a directory or a device before opening it; names the absolute path
    data = read_bytes(path, "scene file", SceneError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise SceneError(f"{label}: line {line}: not valid UTF-8 (TOML files must be UTF-8)") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        return tomllib.loads(text)
    except RecursionError:
        # tomllib parses nested arrays and inline tables recursively
        raise SceneError(f"{label}: invalid TOML: arrays or inline tables nested too deeply to read "
                         "(hundreds of levels; a scene needs a few)") from None
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = _TOML_POS.search(msg)
        if m:
            line = int(m.group(1))
            lines = text.splitlines()
            src = lines[line - 1] if 0 < line <= len(lines) else ""
            where = f"line {line}"
            detail = f"invalid TOML: {msg}" + (f"\n    {line} | {src}" if src.strip() else "")
        else:
            where, detail = "end of file", f"invalid TOML: {msg}"
        raise SceneError(f"{label}: {where}: {detail}") from None
    except ValueError:
        # not a TOMLDecodeError: int() refused an integer longer than Python's limit
        # (sys.get_int_max_str_digits(), 4300 by default)
        m = _LONG_NUMBER.search(text)
        where = f"line {text.count(chr(10), 0, m.start()) + 1}: " if m else ""
        digits = f"an integer of {len(m.group().replace('_', ''))} digits" if m else "an integer too long"
        raise SceneError(f"{label}: {where}invalid TOML: {digits} is more than glpipe reads; "
                         "scene numbers need a few digits") from None


_LONG_NUMBER = re.compile(r"[0-9][0-9_]{40,}")   # 41+ digits: abbreviated in messages


def abbreviate_numbers(message: str) -> str:
    """``message`` with every run of more than 40 digits cut to its first and last few
    digits and its length, so a 4300-digit value does not fill the terminal."""
    def cut(m):
        d = m.group()
        return f"{d[:8]}...{d[-4:]} ({len(d.replace('_', ''))} digits)"
    return _LONG_NUMBER.sub(cut, message)


def load_scene(path) -> Scene:
    """Load a TOML scene file (schema: :data:`SCHEMA`). The scene's name is the file stem.

    Raises ``SceneError`` (a ``ValueError``) for a missing file, invalid TOML, an unknown
    key or any bad value; the message starts with ``<file>: <key path>: ``.
    """
    label = os.fspath(path)
    if isinstance(label, bytes):
        label = os.fsdecode(label)
    p = Path(label)
    doc = _read(label, p)
    try:
        return _Loader(doc, p.parent).scene(p.stem)
    except _Fail as f:
        where = f.path or "(top level)"
        raise SceneError(abbreviate_numbers(f"{label}: {where}: {f.message}")) from f.__cause__
    except RecursionError:
        raise SceneError(f"{label}: values nested too deeply to check (hundreds of levels; a scene "
                         "needs a few)") from None


MESH_FILE_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")


def is_mesh_path(path) -> bool:
    """Whether ``path`` names a mesh file (OBJ, or a format trimesh reads) rather than a scene."""
    return os.fspath(path).lower().endswith(MESH_FILE_SUFFIXES) if isinstance(path, (str, os.PathLike)) \
        else False


MESH_FILE_SIZE = (512, 512)        # a mesh file's image without --size


def load_scene_or_mesh(path, size=None) -> Scene:
    """A scene file, or a mesh file on its own (``scene_from_mesh_file``, framed at ``size``
    or ``MESH_FILE_SIZE``): what `glpipe render`, `check` and `watch` take."""
    if is_mesh_path(path):
        return scene_from_mesh_file(path, *(size or MESH_FILE_SIZE))
    from glpipe import load_scene
    return load_scene(path)


def scene_from_mesh_file(path, width: int = 512, height: int = 512) -> Scene:
    """A scene of one mesh file, as ``mesh = "file"`` in a scene file reads it (the file's
    materials, textures and vertex colours; several objects for several materials or
    geometries), framed for a look at it:

    * camera: fov_y 45 degrees, looking at the centre c of the world-space bounding box
      from c + d*(1, 1, 2)/sqrt(6) (y up, as OBJ and glTF are), d such that the sphere
      about c through the farthest vertex (radius r) fits the narrower of the two fields
      of view with a 5% margin; near = (d - r)/2, far = d + 2r;
    * one directional light from over the camera's upper left shoulder (white, with
      ambient 0.3 so the unlit side still shows the material);
    * background black, no global ambient;
    * transparency "sorted" where the file has blended materials (glTF BLEND, MTL d < 1).
    """
    import dataclasses
    p = Path(os.fspath(path))
    label = str(p)
    if not is_mesh_path(p):
        raise SceneError(f"{label}: not a mesh file ({', '.join(MESH_FILE_SUFFIXES)})")
    w, h = check_size(width, height)
    check_regular(p, "mesh file", SceneError)       # missing, a folder, a FIFO: said as such
    doc = {"width": w, "height": h, "objects": [{"mesh": p.name}]}
    try:
        scene = _Loader(doc, p.parent).scene(p.stem)
    except _Fail as f:
        raise SceneError(abbreviate_numbers(f"{label}: {f.message}")) from f.__cause__
    pts = [o.mesh.positions for o in scene.objects if len(o.mesh.positions)]
    if not pts:
        raise SceneError(f"{label}: the mesh has no vertices to frame")
    allp = np.concatenate(pts).astype(np.float64)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = (lo + hi) / 2
    # the farthest vertex from the box's centre: a sphere holding every vertex, tighter than
    # the box's own (a sphere's box corners lie sqrt(3) times farther out than its surface)
    radius = max(float(np.sqrt(np.square(allp - centre).sum(axis=1).max())), 1e-6)
    fov_y = 45.0
    half_y = math.radians(fov_y) / 2
    half = min(half_y, math.atan(math.tan(half_y) * w / h))       # the narrower field of view
    dist = 1.05 * radius / math.sin(half)
    back = np.array([1.0, 1.0, 2.0]) / math.sqrt(6.0)
    eye = centre + dist * back
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    towards_light = back + 0.5 * up - 0.5 * right
    camera = Camera(eye=tuple(eye), target=tuple(centre), up=(0.0, 1.0, 0.0), fov_y=fov_y,
                    near=(dist - radius) / 2, far=dist + 2 * radius)
    light = Light(direction=tuple(-towards_light / np.linalg.norm(towards_light)),
                  ambient=(0.3, 0.3, 0.3), diffuse=(1.0, 1.0, 1.0), specular=(1.0, 1.0, 1.0))
    # a file's blended geometries (glTF BLEND, MTL d < 1) drawn after its opaque ones, back to
    # front, as viewers of such files draw them
    transparency = "sorted" if any(o.blended for o in scene.objects) else scene.transparency
    return dataclasses.replace(scene, camera=camera, lights=(light,), transparency=transparency,
                               description=f"{p.name}, framed by glpipe render")
