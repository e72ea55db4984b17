"""The numbers both renderers draw from, computed once on the CPU in float64 and
rounded to float32: per-object matrices and eye-space light parameters.

Handing both backends the same float32 values is what lets the reference match the
driver: the remaining differences are the GPU's arithmetic, not our set-up.
"""
from __future__ import annotations

import collections
import math
import threading
import weakref
from dataclasses import dataclass

import numpy as np

from glpipe.scene import transforms
from glpipe.scene.model import Object, Scene, check_size


@dataclass(frozen=True)
class Lights:
    """Eye-space lights, L rows each (L <= MAX_LIGHTS), float32.

    position:        (L, 4) w = 1 point light position; w = 0 unit vector towards a directional light
    ambient/diffuse/specular: (L, 3) RGB intensities
    spot_direction:  (L, 3) unit vector the spot points along
    spot_cos_cutoff: (L,) cos(cutoff); -1 where the light is not a spot
    spot_exponent:   (L,)
    attenuation:     (L, 3) constant, linear, quadratic
    """

    position: np.ndarray
    ambient: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    spot_direction: np.ndarray
    spot_cos_cutoff: np.ndarray
    spot_exponent: np.ndarray
    attenuation: np.ndarray

    def __len__(self):
        return len(self.position)


@dataclass(frozen=True)
class DrawCall:
    """One object ready to draw: float32 matrices and its scene ``Object``.

    modelview:     (4, 4) object -> eye
    projection:    (4, 4) eye -> clip
    normal_matrix: (3, 3) (modelview 3x3)^-T, scaled by a power of two (transforms.normal_matrix)
    """

    obj: Object
    modelview: np.ndarray
    projection: np.ndarray
    normal_matrix: np.ndarray


@dataclass(frozen=True)
class Prepared:
    width: int
    height: int
    draws: tuple
    lights: Lights
    global_ambient: np.ndarray   # (3,) float32
    background: np.ndarray       # (3,) float32
    depth_only: bool = False


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


# Per scene (dropped with it), the last few sizes it was prepared at: enough for an
# unchanged scene drawn again to reuse its Prepared (the GL path then skips its uniform
# uploads), bounded for a scene rendered at thousands of sizes.
SIZES_PER_SCENE = 8
_prepared: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_prepared_lock = threading.Lock()   # renders from several threads share the cache


def prepare(scene: Scene, width: int | None = None, height: int | None = None,
            depth_only: bool = False) -> Prepared:
    """The float32 matrices and eye-space lights of ``scene`` at this size (scenes are
    immutable, so the result is kept while the scene lives, for its last few sizes)."""
    width, height = check_size(scene.width if width is None else width,
                               scene.height if height is None else height)
    key = (width, height, depth_only)
    with _prepared_lock:
        per_scene = _prepared.get(scene)
        hit = per_scene.get(key) if per_scene is not None else None
        if hit is not None:
            per_scene.move_to_end(key)
            return hit
    hit = _prepare(scene, width, height, depth_only)
    with _prepared_lock:
        per_scene = _prepared.get(scene)
        if per_scene is None:
            per_scene = _prepared[scene] = collections.OrderedDict()
        hit = per_scene.setdefault(key, hit)    # another thread's, if it was first
        while len(per_scene) > SIZES_PER_SCENE:
            per_scene.popitem(last=False)
    return hit


def cached_sizes(scene: Scene) -> int:
    """How many sizes of ``scene`` the cache holds (at most SIZES_PER_SCENE)."""
    with _prepared_lock:
        return len(_prepared.get(scene, ()))


def cached_scenes() -> int:
    """How many live scenes the cache holds entries for."""
    with _prepared_lock:
        return len(_prepared)


def _prepare(scene: Scene, width: int, height: int, depth_only: bool) -> Prepared:
    view = scene.camera.view_matrix()
    proj = scene.camera.projection_matrix(width, height)
    draws = []
    for obj in scene.objects:
        mv = view @ obj.model_matrix()
        draws.append(DrawCall(obj, mv.astype(np.float32), proj.astype(np.float32),
                              transforms.normal_matrix(mv).astype(np.float32)))
    rows = {k: [] for k in Lights.__dataclass_fields__}
    for li in scene.lights:
        if li.is_directional:
            rows["position"].append([*(view[:3, :3] @ -_unit(li.direction)), 0.0])
        else:
            rows["position"].append([*(view @ [*li.position, 1.0])[:3], 1.0])
        rows["ambient"].append(li.ambient)
        rows["diffuse"].append(li.diffuse)
        rows["specular"].append(li.specular)
        rows["spot_direction"].append(view[:3, :3] @ _unit(li.spot_direction)
                                      if any(li.spot_direction) else [0.0, 0.0, -1.0])
        rows["spot_cos_cutoff"].append(-1.0 if li.spot_cutoff == 180.0
                                       else math.cos(math.radians(li.spot_cutoff)))
        rows["spot_exponent"].append(li.spot_exponent)
        rows["attenuation"].append(li.attenuation)
    shapes = {"position": (0, 4), "spot_cos_cutoff": (0,), "spot_exponent": (0,)}
    lights = Lights(**{k: np.asarray(v, np.float32).reshape(-1, *shapes.get(k, (0, 3))[1:])
                       for k, v in rows.items()})
    return Prepared(width, height, tuple(draws), lights,
                    np.asarray(scene.global_ambient, np.float32),
                    np.asarray(scene.background, np.float32), depth_only)


# ----------------------------------------------------------------- textures
TEXTURE_SLOTS = {"color": 0, "ambient": 1, "diffuse": 2, "specular": 3, "bump": 4}


@dataclass(frozen=True)
class TextureSlot:
    """One texture of an object, in the form both renderers use.

    slot: 0 color, 1 ambient, 2 diffuse, 3 specular, 4 bump (the shaders' SLOT_*)
    kind: 0 for an image, else the procedural texture's kind (glpipe.scene.procedural.KINDS)
    p0, p1: (4,) float32 procedural parameters; color_a, color_b: (3,) float32
    scale: (2,) float32 repetitions; affine: screen-linear texture coordinates
    """

    slot: int
    texture: object
    kind: int
    p0: np.ndarray
    p1: np.ndarray
    color_a: np.ndarray
    color_b: np.ndarray
    scale: np.ndarray
    affine: bool


def texture_slots(obj: Object) -> tuple:
    from glpipe.scene.procedural import KINDS, pack_params
    slots = []
    for tex in obj.textures:
        if tex.is_procedural:
            p0, p1, ca, cb = pack_params(tex.source, tex.params)
            kind = KINDS[tex.source]
        else:
            p0 = p1 = np.zeros(4, np.float32)
            ca = cb = np.zeros(3, np.float32)
            kind = 0
        slots.append(TextureSlot(TEXTURE_SLOTS[tex.use], tex, kind, p0, p1, ca, cb,
                                 np.asarray(tex.scale, np.float32), tex.interpolation == "affine"))
    return tuple(sorted(slots, key=lambda s: s.slot))
