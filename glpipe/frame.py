"""The result of a render, the same for every backend."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Frame:
    """color: (H, W, 4) uint8 RGBA, row 0 = top of the image, alpha 255 where drawn.
    depth: (H, W) float32 window depth (pseudodepth) in [0, 1]; 1 where nothing was drawn.
    backend: which renderer made it ("egl", "osmesa" or "reference").
    renderer: the GL_RENDERER string, or "glpipe reference (NumPy)".
    timings: seconds per stage, for benchmarks.
    projection: the camera's, "perspective" or "orthographic" (how depth maps to distance).
    """

    color: np.ndarray
    depth: np.ndarray
    backend: str
    renderer: str = ""
    near: float = 0.1
    far: float = 100.0
    timings: dict = field(default_factory=dict)
    projection: str = "perspective"

    @property
    def width(self) -> int:
        return self.color.shape[1]

    @property
    def height(self) -> int:
        return self.color.shape[0]

    def linear_depth(self) -> np.ndarray:
        """Eye-space distance (-z_eye) per pixel from the pseudodepth; ``far`` where empty."""
        from glpipe.scene.transforms import linear_depth
        return linear_depth(self.depth, self.near, self.far,
                            self.projection == "orthographic").astype(np.float32)

    def save(self, path) -> None:
        """Write the colour image, atomically, in the format the extension names (.png,
        .jpg, .webp, .bmp, .tif); RGBA with its alpha mask, except JPEG and BMP (RGB)."""
        from glpipe.formats.files import save_image
        save_image(path, self.color)
