"""Files glpipe reads and writes: every image it writes goes through here.

Writes are atomic (a temporary file in the target's folder, then one rename), so a
reader never sees a half-written file and a failed write leaves the old one intact.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def save_png(path: Path, rgb: np.ndarray) -> None:
    """Write atomically: a temporary file then a rename, so no truncated PNG is left."""
    from PIL import Image
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        Image.fromarray(np.ascontiguousarray(rgb)).save(tmp, format="PNG")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
