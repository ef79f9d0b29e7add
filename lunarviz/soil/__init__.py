"""Soil: the state and hardness read from a rut's depth.

Modules:
    model              the soil model (judgment conditions a-j, penetrometer fits eqs. 4-8):
                       :func:`load_model`, :func:`classify`; re-exported here, so
                       ``from lunarviz import soil; soil.classify(...)`` works.
    state_probability  the probability of each state given a depth and its sigma.
    fit                ``lunarviz fit-soil``: a soil model fitted to penetrometer readings.
"""

from __future__ import annotations

from .model import (
    KPA_PER_KGCM2,
    FLAG_STATE_EXTRAPOLATED,
    FLAG_HARDNESS_EXTRAPOLATED,
    FLAG_HARDNESS_CLAMPED,
    FLAG_OVERLAP_RULE,
    FLAG_NO_NEIGHBOURS,
    FLAG_MEAN_OUTSIDE,
    FLAG_INVALID,
    FLAG_IMPLAUSIBLE,
    FLAG_HARDNESS_WITHHELD,
    FLAG_NAMES,
    IMPLAUSIBLE_DEPTH_FACTOR,
    ROUGH_GROUND_MM,
    HARDNESS_MAX_EXTRAPOLATION,
    flag_names,
    SoilModel,
    MODEL_KEYS,
    STATE_KEYS,
    OVERLAP_KEYS,
    load_model,
    model_from_dict,
    SoilResult,
    overlap_mean_depth,
    implausible_depth,
    classify,
)

__all__ = [
    "KPA_PER_KGCM2",
    "FLAG_STATE_EXTRAPOLATED",
    "FLAG_HARDNESS_EXTRAPOLATED",
    "FLAG_HARDNESS_CLAMPED",
    "FLAG_OVERLAP_RULE",
    "FLAG_NO_NEIGHBOURS",
    "FLAG_MEAN_OUTSIDE",
    "FLAG_INVALID",
    "FLAG_IMPLAUSIBLE",
    "FLAG_HARDNESS_WITHHELD",
    "FLAG_NAMES",
    "IMPLAUSIBLE_DEPTH_FACTOR",
    "ROUGH_GROUND_MM",
    "HARDNESS_MAX_EXTRAPOLATION",
    "flag_names",
    "SoilModel",
    "MODEL_KEYS",
    "STATE_KEYS",
    "OVERLAP_KEYS",
    "load_model",
    "model_from_dict",
    "SoilResult",
    "overlap_mean_depth",
    "implausible_depth",
    "classify",
]
