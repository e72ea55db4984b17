"""Writes the example textures (run once; the PNGs are committed): python make_textures.py"""
from pathlib import Path

import numpy as np
from PIL import Image

here = Path(__file__).parent

# barn_wall.png: red boards with white trim and an X brace, 96 x 64 (not a power of two):
# straight lines that show whether a texture is interpolated correctly
h, w = 64, 96
y, x = np.mgrid[0:h, 0:w]
img = np.zeros((h, w, 3), np.uint8)
img[...] = (150, 30, 25)
img[(x % 12) == 0] = (110, 20, 18)                       # board joints
trim = (x < 4) | (x >= w - 4) | (y < 4) | (y >= h - 4)
brace = (np.abs(x * h / w - y) < 2.5) | (np.abs(x * h / w - (h - 1 - y)) < 2.5)
img[trim | brace] = (235, 230, 220)
Image.fromarray(img).save(here / "barn_wall.png")

# bumps16.png: a 16-bit greyscale height field of round bumps, 64 x 64
y, x = (np.mgrid[0:64, 0:64] + 0.5) / 16.0
r = np.hypot(x % 1 - 0.5, y % 1 - 0.5)
height = np.clip(1 - r / 0.45, 0, 1) ** 0.5
Image.fromarray((height * 65535).astype(np.uint16)).save(here / "bumps16.png")

# grey_rings.png: an 8-bit greyscale image, 50 x 30
y, x = np.mgrid[0:30, 0:50]
Image.fromarray(((np.hypot(x - 25, y - 15) * 20) % 256).astype(np.uint8)).save(here / "grey_rings.png")

# checker128.png: a 2 x 2 black-and-white checker of 64 x 64 texel cells, 128 x 128 (a power of
# two, so glpipe's box chain keeps it a checker down to 2 x 2 and the 1 x 1 level is the mean grey)
y, x = np.mgrid[0:128, 0:128]
Image.fromarray(np.where(((x // 64) + (y // 64)) % 2 == 0, 255, 0).astype(np.uint8)).save(here / "checker128.png")

# terrain_ground.png: grass with rock streaks and a fine 2-texel grid of pebbles, 128 x 128:
# high-frequency detail that aliases into noise where the terrain is minified without mipmaps
rng = np.random.default_rng(7)
y, x = np.mgrid[0:128, 0:128]
grass = np.stack([60 + 40 * rng.random((128, 128)), 110 + 60 * rng.random((128, 128)), 40 + 30 * rng.random((128, 128))], -1)
rock = (np.sin(x / 128 * 2 * np.pi * 3 + 2 * np.sin(y / 128 * 2 * np.pi * 2)) > 0.6)[..., None]
pebbles = (((x // 2) + (y // 2)) % 2 == 0)[..., None]
ground = np.where(rock, np.array([150, 140, 130]) + 60 * pebbles, grass * (0.7 + 0.5 * pebbles))
Image.fromarray(np.clip(ground, 0, 255).astype(np.uint8)).save(here / "terrain_ground.png")

# leaf.png: an RGBA leaf, 64 x 64: opaque green inside the leaf's outline (a pointed ellipse
# with a pale midrib and veins), alpha 0 outside, for alpha cut-outs (alpha_cutoff)
y, x = (np.mgrid[0:64, 0:64] + 0.5) / 32.0 - 1.0          # [-1, 1], y down
t = (1 - y) / 2                                           # 0 at the bottom tip, 1 at the top
half_width = 0.62 * np.sin(np.pi * np.clip(t, 0, 1)) ** 0.8
inside = (np.abs(x) < half_width) & (np.abs(y) < 0.95)
leaf = np.zeros((64, 64, 4), np.uint8)
leaf[..., :3] = (40, 120, 30)
vein = (np.abs(x) < 0.04) | ((np.abs(np.abs(x) * 1.2 - (y + 1) * 0.5 + 0.3) % 0.35) < 0.04)
leaf[vein & inside, :3] = (120, 190, 80)
leaf[..., 3] = np.where(inside, 255, 0)
Image.fromarray(leaf, "RGBA").save(here / "leaf.png")
