"""lunarviz: wheel-rut depth, soil state and soil hardness from stereo images.

The core is headless (numpy, OpenCV, Open3D); the browser viewer (``lunarviz.viewer``) is a
thin layer on it and is imported only by ``lunarviz serve``.
"""

from __future__ import annotations

__version__ = "0.1.0"
