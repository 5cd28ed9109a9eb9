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
