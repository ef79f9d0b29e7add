"""Rut finding: where the ruts are in the left image.

Modules:
    geometry     the default finder: depressions below the ground in a coarse dense pass.
    image        the paper's image chain (PSO-Otsu) and the shadowed/lit-walls cue.
    surface      the usable surface (no sky, black, saturated or textureless area).
    groundview   the ground seen from above (orthographic maps of the ground plane).
"""
