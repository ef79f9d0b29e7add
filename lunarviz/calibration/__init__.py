"""Calibration: the stereo rig and where it comes from.

Modules:
    calibrate  ``lunarviz calibrate``: Zhang's method on chessboard pairs (OpenCV).
    importer   ``lunarviz import-calibration``: OpenCV, ROS, Kalibr, MATLAB and CAHV files.
    report     the calibration report (coverage maps, per-view errors).
    rig        :class:`StereoRig`, lunarviz's calibration file (``calibration.yaml``).
"""
