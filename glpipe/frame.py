"""The result of a render, the same for every backend."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from glpipe.errors import UsageError

# The per-pixel outputs ``render(..., passes=...)`` can add to a frame, in one render: each is
# the value of the fragment that won the depth test (the one whose colour is in ``color``),
# never anti-aliased.
PASSES = ("object_id", "face_id", "normal", "texcoord")


def unit_normals(normal_eye: np.ndarray, covered: np.ndarray, flip_rows: bool = False) -> np.ndarray:
    """The normal pass from the interpolated eye-space normals (bit for bit the driver's): (H, W,
    3) float32 scaled to unit length where ``covered``, 0 elsewhere, in float32: v * (1 /
    sqrt(dot(v, v))), the dot summed x, y, z in order. The reference calls it; the shaders compute
    the same arithmetic per fragment (pass_unit_normal, with ``precise``), so the renderers agree
    exactly. GLSL's normalize() in llvmpipe differed from this and from v / sqrt(...) by up to
    2^-23 in up to 1 drawn pixel in 14 of the examples (benchmarks/passes_agreement.py).

    ``normal_eye`` is (H, W, 3) or (H, W, 4) (the 4th ignored); ``flip_rows``: it and
    ``covered`` are bottom row first (as GL reads them back) and the result is top row first.
    Only the covered pixels are computed (a mask over the whole interleaved image, and strided
    arithmetic on it, took 4 to 5 times as long at 640x480 with a quarter covered)."""
    v = np.ascontiguousarray(normal_eye, np.float32)
    h, w, c = v.shape
    idx = np.flatnonzero(np.asarray(covered, bool))
    # one contiguous array per component of the covered pixels: 1-D gathers and scatters cost
    # less than row indexing of the (n, c) block and arithmetic on its strided columns
    flat, src = v.reshape(-1), idx * c
    x, y, z = np.take(flat, src), np.take(flat, src + 1), np.take(flat, src + 2)
    d = x * x
    d += y * y
    d += z * z
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):   # a zero normal: 0 * inf
        rsq = np.float32(1) / np.sqrt(d)
        x *= rsq
        y *= rsq
        z *= rsq
    out = np.zeros(h * w * 3, np.float32)
    if flip_rows:
        idx = (h - 1 - idx // w) * w + idx % w
    dst = idx * 3
    np.put(out, dst, x)
    np.put(out, dst + 1, y)
    np.put(out, dst + 2, z)
    return out.reshape(h, w, 3)


def check_passes(passes, depth_only: bool = False) -> tuple:
    """``passes`` (names from PASSES, or a comma-separated string) as a tuple; a UsageError
    naming the unknown one otherwise."""
    from glpipe.errors import UsageError
    if passes is None:
        return ()
    if isinstance(passes, str):
        passes = [p.strip() for p in passes.split(",") if p.strip()]
    out = []
    for p in passes:
        if p not in PASSES:
            raise UsageError(f"passes: unknown pass {p!r}; use any of {', '.join(PASSES)}")
        if p not in out:
            out.append(p)
    if out and depth_only:
        raise UsageError("passes: a depth_only render draws no fragments' values; "
                         "leave out depth_only or the passes")
    return tuple(out)


@dataclass(frozen=True, eq=False)
class Frame:
    """color: (H, W, 4) uint8 RGBA, row 0 = top of the image, alpha 255 where drawn.
    depth: (H, W) float32 window depth (pseudodepth) in [0, 1]; 1 where nothing was drawn.
    backend: which renderer made it ("egl", "egl-surfaceless", "osmesa" or "reference"; with
             backend="gl", the step of the fallback chain that was taken).
    renderer: the GL_RENDERER string, or "glpipe reference (NumPy)".
    timings: seconds per stage, for benchmarks.
    object_id, face_id, normal, texcoord: the passes, None unless asked (``PASSES``):
      object_id (H, W) int32, the object's index in ``scene.objects``, -1 where empty;
      face_id (H, W) int32, the triangle's index in its mesh's faces, -1 where empty;
      normal (H, W, 3) float32, the interpolated eye-space normal (as the lighting receives
        it, before a two-sided flip or a bump map), normalised; 0 where empty; always in
        OpenGL eye axes (x right, y up, z toward the viewer), whatever the camera's ``axes``:
        ``normal_in("opencv")`` gives it in OpenCV camera axes (x right, y down, z forward);
      texcoord (H, W, 2) float32, the mesh's (s, t) interpolated perspective-correctly
        (0 for a mesh without texture coordinates, and where empty).
    projection: the camera's, "perspective" or "orthographic" (how depth maps to distance).
    subpixel_bits: the driver's GL_SUBPIXEL_BITS (the reference: the 8 of the llvmpipe it
      models); None where unknown (a frame built from a saved image). Conformance mode's
      default: the coverage and sampling freedoms follow it (4, the GL minimum, when None).
    samples: samples per pixel of the colour and depth (1, or the MSAA count); the passes of
      a multisampled frame come from a single-sample render. None: unknown.
    sample_positions: multisampled, the driver's sample positions ((x, y) in pixels from the
      pixel's lower-left corner, y up, as gl_SamplePosition reads them); None where unknown.
    msaa_depth: multisampled, what ``depth`` holds (``glpipe.RenderRequest.msaa_depth``):
      "center" (the pixel centre's, as the passes), "nearest" (the nearest sample's) or
      "sample0"; None for a single-sample frame or where unknown.
    """

    color: np.ndarray
    depth: np.ndarray
    backend: str
    renderer: str = ""
    near: float = 0.1
    far: float = 100.0
    timings: dict = field(default_factory=dict)
    object_id: np.ndarray | None = None
    face_id: np.ndarray | None = None
    normal: np.ndarray | None = None
    texcoord: np.ndarray | None = None
    projection: str = "perspective"
    subpixel_bits: int | None = None
    samples: int | None = None
    sample_positions: tuple | None = None
    msaa_depth: str | None = None

    @property
    def width(self) -> int:
        return self.color.shape[1]

    @property
    def height(self) -> int:
        return self.color.shape[0]

    def linear_depth(self, empty="far") -> np.ndarray:
        """Planar depth per pixel: the distance along the camera's optical axis (-z_eye,
        OpenCV's Z), not along the pixel's ray (for that, ``range_depth``), inverted from the
        window depth. (H, W) float32. ``empty``: the value where nothing was drawn (window
        depth 1): "far" (the far plane's distance, the default) or a number, e.g. 0 as
        OpenCV and pyrender pipelines use."""
        from glpipe.scene.transforms import linear_depth
        z = linear_depth(self.depth, self.near, self.far,
                         self.projection == "orthographic").astype(np.float32)
        return self._empty(z, empty, "linear_depth")

    def range_depth(self, camera, empty="far") -> np.ndarray:
        """Euclidean distance from the camera's centre to the surface along each pixel's ray
        through its centre (a lidar's or a ray caster's range): ``linear_depth`` times
        |(x/z, y/z, 1)| of the pixel's eye-space direction, from ``camera`` (the scene's
        ``Camera``, whose projection made this frame). Orthographic rays are parallel to the
        axis: the range is the planar depth. (H, W) float32; ``empty`` as for linear_depth
        (a far-plane pixel's range is its ray's length to the far plane)."""
        from glpipe.scene.model import Camera
        if not isinstance(camera, Camera):
            raise UsageError(f"Frame.range_depth needs the scene's Camera (its projection gives "
                             f"each pixel's ray), got {type(camera).__name__}")
        z = linear_depth_far = self.linear_depth()
        if self.projection != "orthographic":
            p = camera.projection_matrix(self.width, self.height)
            h, w = self.height, self.width
            x_ndc = (np.arange(w, dtype=np.float64) + 0.5) * (2.0 / w) - 1.0
            y_ndc = 1.0 - (np.arange(h, dtype=np.float64) + 0.5) * (2.0 / h)   # row 0 = top
            # clip x = p00 x + p02 z, w = -z: x / -z = (x_ndc + p02) / p00 (and so for y)
            tx = (x_ndc + p[0, 2]) / p[0, 0]
            ty = (y_ndc + p[1, 2]) / p[1, 1]
            scale = np.sqrt(1.0 + ty[:, None] ** 2 + tx[None, :] ** 2)
            z = (linear_depth_far.astype(np.float64) * scale).astype(np.float32)
        return self._empty(z, empty, "range_depth")

    def normal_in(self, axes: str = "opengl") -> np.ndarray:
        """The normal pass in the camera axes ``axes`` names: "opengl" (x right, y up, z toward
        the viewer: ``normal`` as it is) or "opencv" (x right, y down, z forward: y and z
        negated). (H, W, 3) float32, 0 where empty."""
        if self.normal is None:
            raise UsageError("Frame.normal_in: this frame has no normal pass; render it with "
                             "passes=('normal',)")
        if axes == "opengl":
            return self.normal
        if axes == "opencv":
            return (self.normal * np.array([1.0, -1.0, -1.0], np.float32)) + np.float32(0.0)
        raise UsageError(f"Frame.normal_in: axes must be \"opengl\" or \"opencv\", got {axes!r}")

    def _empty(self, z: np.ndarray, empty, what: str) -> np.ndarray:
        if isinstance(empty, str) and empty == "far":
            return z
        if isinstance(empty, bool) or not isinstance(empty, (int, float, np.integer, np.floating)):
            raise UsageError(f"Frame.{what}: empty must be \"far\" or a number (0 as OpenCV and "
                             f"pyrender use), got {empty!r}")
        return np.where(self.depth >= 1.0, np.float32(empty), z).astype(np.float32)

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: where a fragment passed the depth test. alpha > 0 (every colour
        write sets alpha 255, the clear leaves 0) or depth < 1 (depth-only frames write no
        colour; a fragment exactly at the far plane drawn there with lequal is then missed).
        With the object_id pass it is exactly object_id >= 0."""
        if self.object_id is not None:
            return self.object_id >= 0
        return (self.color[..., 3] > 0) | (self.depth < 1)

    def save(self, path, what: str = "color") -> None:
        """Write one of the frame's images, atomically, in the format the extension names.

        what = "color": .png, .jpg, .webp, .bmp, .tif; RGBA with its alpha mask, except JPEG
        and BMP (RGB); .npy: the (H, W, 4) uint8 array.
        what = "depth": .npy, the float32 window depth as it is; .png, 16-bit greyscale,
        round(depth * 65535) (window depth, not linear: 65535 = the far plane and empty
        pixels; ``glpipe.formats.files.load_depth_png`` reads it back to within 1/131070).
        what = "linear_depth": .npy, ``linear_depth()`` (float32 planar depth in the scene's
        units, ``far`` where empty).
        what = a pass name (``PASSES``): .npy, the array as it is (int32 or float32).
        """
        from glpipe.formats.files import save_frame_image
        save_frame_image(path, self, what)

    def to_pil(self):
        """The colour image as an RGBA ``PIL.Image.Image``."""
        from PIL import Image
        return Image.fromarray(np.ascontiguousarray(self.color))     # (H, W, 4) uint8: mode RGBA

    def _repr_png_(self) -> bytes:
        """PNG bytes of the colour image: a Jupyter notebook shows a frame as its picture."""
        from glpipe.formats.files import encode_image
        return encode_image(self.color, "PNG")
