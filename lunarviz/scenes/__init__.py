"""Scenes: rendered stereo sessions with exact truth (``lunarviz demo``).

Modules:
    config    SceneConfig: the parameters of the synthetic ground.
    tracks    the wheel tracks: layout, depth segments, the relief they carve.
    terrain   the ground besides the tracks: noise, relief, ripples, rocks, depressions.
    scene     the Scene: height field, albedo, lighting, built from a SceneConfig.
    render    the ray-cast stereo renderer (Open3D) with lighting and exposure.
    demorig   the demo's stereo rig posed over the ground.
    truth     the truth files of a session.
    demo      ``lunarviz demo``: a session folder with its truth; chessboard renders.
    evaluate  reconstructions against a scene's truth.
"""
