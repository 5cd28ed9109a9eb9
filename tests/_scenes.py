"""Scenes several test files share."""

from __future__ import annotations

#: A textured scene with depth edges: three planes at slopes 1.4, 0.7 and 0, one partly
#: occluding the others, 9x9 views of 64x64 pixels, no effects.
THREE_PLANES = {
    "geometry": {"views": [9, 9], "size": [64, 64]},
    "layers": [
        {"type": "plane", "slope": 1.4, "seed": 11, "mean": 0.45, "contrast": 0.18},
        {"type": "plane", "slope": 0.7, "seed": 12, "mean": 0.55, "contrast": 0.18,
         "extent": {"shape": "rect", "center": [22, 38], "size": [38, 46]}},
        {"type": "plane", "slope": 0.0, "seed": 13, "mean": 0.5, "contrast": 0.18,
         "extent": {"shape": "disc", "center": [43, 21], "radius": 17}},
    ],
}

#: A flat checkerboard 1 m away in turbid water (uniform veil, no lamp) behind suspended
#: particles, with sensor noise: slope = 2 (1 - 1/z), so the target has slope 0.
FLAT_TURBID = {
    "name": "flat turbid",
    "geometry": {"views": [9, 9], "size": [96, 96], "channels": 3, "slope_range": [-0.2, 0.2],
                 "spacing": 0.002, "focal": 0.01, "pitch": 1e-5, "focus_depth": 1.0},
    "layers": [
        {"type": "checkerboard", "name": "target", "depth": 1.0, "square": 8, "white": 0.9, "black": 0.1,
         "color": [0.9, 1.0, 1.0], "extent": {"shape": "rect", "center": [47.5, 47.5], "size": [64.0, 64.0]}},
        {"type": "particles", "name": "particles", "slope_range": [-3.0, -1.0], "density": 0.004,
         "radius": [0.6, 1.6], "intensity": [0.5, 1.0], "shape": "blob", "seed": 7},
    ],
    "effects": [
        {"type": "backscatter", "attenuation": [0.9, 0.45, 0.35], "veil": [0.05, 0.25, 0.3]},
        {"type": "gaussian", "sigma": 0.03},
    ],
}
