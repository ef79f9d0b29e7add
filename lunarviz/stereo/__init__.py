"""Stereo: from a rectified pair to 3-D points.

Modules:
    rectify      calibrated, weak (pose from matches) and uncalibrated rectification.
    features     sparse matches (SIFT/SURF, ratio test, RANSAC, sub-pixel refinement).
    dense        SGBM with a left-right check and the slanted-window refinement; sigma_d.
    gap          the second, fine-window matching pass over the gap beside the ruts.
    triangulate  points, reprojection errors and depth sigmas from matches or disparities.
"""
