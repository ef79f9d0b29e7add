"""Scenes: rendered stereo sessions with exact truth (``lunarviz demo``).

Modules:
    scene     the terrain: ground, tracks, footprints, relief (analytic heights).
    render    the ray-cast stereo renderer (Open3D) with lighting and exposure.
    demo      ``lunarviz demo``: a session folder with its truth.
    evaluate  reconstructions against a scene's truth.
"""
