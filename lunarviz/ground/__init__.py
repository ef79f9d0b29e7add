"""Ground: the undisturbed surface and the depths below it.

Modules:
    plane     the robust ground plane fit beside the ruts.
    measure   rut depths below the ground, soil state and hardness per point.
    profiles  cross-sections of each track (floor depth, width, berms, straightedge).
"""
