"""Refit the per-pixel disparity sigma's coefficients and the error model (issue 14).

Renders the calibration scenes (``lunarviz demo`` seeds 201-208 at scales 0.35 and 0.5: 16
scenes no benchmark evaluates on; bench/bench_sigma.py and bench_state_calibration.py use
seeds 301-306), runs each through ``lunarviz reconstruct``'s default pipeline (or with
``--dense KEY=VALUE`` matcher overrides, e.g. ``--dense field_fit='"box"'``), and on its rut
points (``in_rut``) collects the true error (``ground_truth/depth_mm.npy`` at the point's
original left pixel, bilinear), the terms of the disparity sigma at its rectified pixel
(:func:`lunarviz.stereo.dense.disparity_sigma_terms`) and the depth sigma of one pixel of disparity
there (the triangulation's, along the plane normal). Then:

1. **Sigma coefficients** (``SIGMA_LK``, ``SIGMA_CURVATURE``, ``SIGMA_WINDOW_MODEL`` of
   :mod:`lunarviz.stereo.dense`): median regression of |error| (in px of disparity) on 0.674 x the
   quadrature sum of the terms (the pinball loss at 0.5, each scene weighted alike: a
   Gaussian's median |z| is 0.674), Nelder-Mead from the current values; then all three
   scaled together so that the median of |error| / sigma over all the points is 0.674.
2. **Error model** (:data:`lunarviz.soil.state_probability.ERROR_MODEL`): a mixture of three
   normals fitted by EM (weighted: each scene alike) to (true - measured) / sigma of all the
   points with the new sigma, started from the current model; then the same per class of
   sigma (``--classes``, mm: < 1, 1-2.5, >= 2.5 by default), the error model
   :func:`lunarviz.soil.state_probability.state_probabilities` also takes. Printed with the |z|
   quantiles 0.5 / 0.8 / 0.9 / 0.95 of the points and of the mixture; also the share of
   points whose pipeline sigma the terms with the current coefficients do not reproduce
   within 1 % (0 when the points were collected with the current coefficients: the terms are
   read from the field the sigma came from).

Prints the constants to paste into lunarviz/stereo/dense.py and lunarviz/soil/state_probability.py and
writes them with the per-scene figures to bench/out/error_model_fit.json. Sessions and the
collected points are kept in ``--work`` (default /tmp/lv_fit): a rerun refits without
reconstructing (``--refresh`` reconstructs again, e.g. after a change of the matcher).

    .venv/bin/python bench/fit_error_model.py [--work DIR] [--scales 0.35,0.5]
        [--dense KEY=JSON ...] [--refresh]

Written by hand: the weighted EM of a 1-D normal mixture (numpy; no library in the venv fits
a mixture with sample weights). The optimiser is scipy's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_sigma import render, truth_and_px_sigma  # noqa: E402

# The calibration scenes: seed -> demo flags (depths 2.5-20 mm, every state and both overlap
# bands; the options the evaluation scenes vary, with other values)
CAL_SCENES: dict[int, list[str]] = {
    201: [],  # the default scene: 3,5.8,7,9,10,14,18
    202: ["--depths", "2.5,5.5,7.2,8.5,11,13.5,19", "--sun-elev", "65"],
    203: ["--depths", "4,6,7.6,9.3,10.8,15,17.5", "--yaw", "20"],
    204: ["--depths", "3.2,5.9,6.8,8.9,12.2,16,20", "--horizon"],
    205: ["--depths", "2.8,4.8,6.3,8.2,9.8,12.8,18.5", "--curve", "-7000"],
    206: ["--depths", "3.6,5.7,7.4,9.1,11.2,14.5,16.8", "--sun-az", "200"],
    207: ["--depths", "4.2,6.6,8.6,10.2,13,15.8,19.5", "--horizon", "--yaw", "10"],
    208: ["--depths", "2.6,5.6,7.9,9.5,11.8,14.2,17.2", "--sun-elev", "45"],
}
Z_MEDIAN = 0.6745  # median |z| of a standard normal


def collect(root: Path, dense_over: dict) -> dict[str, np.ndarray]:
    """Reconstruct ``root``; per rut point: err (true - measured, mm), mm_per_px (depth sigma
    of 1 px of disparity), the sigma terms lk / curvature / window_model (px)."""
    from lunarviz.stereo.dense import disparity_sigma_terms
    from lunarviz.reconstruct import ReconstructConfig, reconstruct

    # the gap's second pass (lunarviz.stereo.gap) leaves the rut points' disparities and sigmas as
    # the first pass made them, but the dense map the reconstruction keeps is the second
    # pass's; without it the map is the one the rut points' sigma came from
    cfg = dataclasses.replace(ReconstructConfig(seed=0), rim_window=0)
    if dense_over:
        cfg = dataclasses.replace(cfg, dense=dataclasses.replace(cfg.dense, **dense_over))
    rec = reconstruct(root, cfg, write=False, force=True)
    true, mm_per_px = truth_and_px_sigma(root, rec, 1.0)
    rect, xy = rec.rut_stage.rect, rec.rect_xy
    terms = disparity_sigma_terms(rec.disparity, rect.P1, cfg.dense.window)
    xi, yi = np.round(xy[:, 0]).astype(np.int64), np.round(xy[:, 1]).astype(np.int64)
    refined = terms["refined"][yi, xi]
    err = true - rec.depth_mm
    sel = (rec.in_rut & refined & np.isfinite(err) & np.isfinite(mm_per_px)
           & np.isfinite(rec.sigma_depth_mm))
    out = {"err": err[sel], "mm_per_px": mm_per_px[sel], "true": true[sel],
           "sigma_now": rec.sigma_depth_mm[sel]}
    for k in ("lk", "curvature", "window_model"):
        out[k] = terms[k][yi, xi][sel].astype(np.float64)
    return out


def sigma_px(c, s: dict) -> np.ndarray:
    a, b, w = np.abs(c)
    return np.sqrt((a * s["lk"]) ** 2 + (b * s["curvature"]) ** 2 + (w * s["window_model"]) ** 2)


def fit_sigma(scenes: list[dict], start) -> tuple[np.ndarray, float]:
    """Median regression of |err| px on Z_MEDIAN x sigma, scenes alike; then one scale so the
    pooled median |z| is Z_MEDIAN. Returns (coefficients, that scale)."""
    from scipy.optimize import minimize

    e_px = [np.abs(s["err"]) / s["mm_per_px"] for s in scenes]

    def loss(c):
        return sum(np.mean(np.abs(e - Z_MEDIAN * sigma_px(c, s)))
                   for e, s in zip(e_px, scenes, strict=True))

    # the lk term scales differently (it is ~0.01 px): search on a normalised vector
    x0 = np.asarray(start, float)
    x0 = np.where(x0 > 0, x0, [0.1, 0.1, 0.01])
    res = minimize(lambda u: loss(x0 * u), np.ones(3), method="Nelder-Mead",
                   options={"xatol": 1e-4, "fatol": 1e-9, "maxiter": 2000})
    c = np.abs(x0 * res.x)
    z = np.concatenate([e / sigma_px(c, s) for e, s in zip(e_px, scenes, strict=True)])
    k = float(np.median(z) / Z_MEDIAN)
    return c * k, k


def fit_mixture(z: list[np.ndarray], start, iterations: int = 500):
    """Weighted EM (each scene's points weigh 1 / n of the scene) of a 1-D normal mixture."""
    x = np.concatenate(z)
    wt = np.concatenate([np.full(len(a), 1.0 / len(a)) for a in z])
    wt /= wt.sum()
    pi = np.array([c[0] for c in start], float)
    mu = np.array([c[1] for c in start], float)
    sd = np.array([c[2] for c in start], float)
    for _ in range(iterations):
        logp = (-0.5 * ((x[:, None] - mu) / sd) ** 2 - np.log(sd) + np.log(pi))
        logp -= logp.max(axis=1, keepdims=True)
        r = np.exp(logp)
        r /= r.sum(axis=1, keepdims=True)
        rw = r * wt[:, None]
        nk = rw.sum(axis=0)
        pi = nk / nk.sum()
        mu = (rw * x[:, None]).sum(axis=0) / nk
        sd = np.sqrt(np.maximum((rw * (x[:, None] - mu) ** 2).sum(axis=0) / nk, 1e-6))
    order = np.argsort(sd)
    return tuple((round(float(pi[i]), 4), round(float(mu[i]), 4), round(float(sd[i]), 4))
                 for i in order)


def mixture_abs_quantiles(model, qs) -> list[float]:
    from scipy.special import ndtr

    t = np.linspace(0, 40, 40001)
    cdf = sum(w * (ndtr((t - m) / s) - ndtr((-t - m) / s)) for w, m, s in model)
    cdf /= sum(w for w, _, _ in model)
    return [float(np.interp(q, cdf, t)) for q in qs]


def weighted_quantiles(z: list[np.ndarray], qs) -> list[float]:
    x = np.concatenate(z)
    wt = np.concatenate([np.full(len(a), 1.0 / len(a)) for a in z])
    o = np.argsort(x)
    c = np.cumsum(wt[o]) / wt.sum()
    return [float(x[o][np.searchsorted(c, q)]) for q in qs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="/tmp/lv_fit")
    ap.add_argument("--scales", default="0.35,0.5")
    ap.add_argument("--dense", nargs="*", default=[], help="DenseConfig KEY=JSON overrides")
    ap.add_argument("--refresh", action="store_true", help="reconstruct again")
    ap.add_argument("--classes", default="1,2.5",
                    help="sigma class limits (mm) of the per-class mixtures ('': one class)")
    args = ap.parse_args(argv)
    from lunarviz.stereo import dense as dense_mod
    from lunarviz.soil import state_probability as sp

    over = {}
    for item in args.dense:
        k, v = item.split("=", 1)
        over[k] = json.loads(v)
    from lunarviz.stereo.dense import DenseConfig

    eff = {"field_fit": DenseConfig().field_fit, **over}  # the cache names the matcher
    tag = "_".join(f"{k}-{v}" for k, v in sorted(eff.items()))
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    scenes, names = [], []
    for scale in [float(s) for s in args.scales.split(",")]:
        for seed, flags in CAL_SCENES.items():
            root = work / f"c{seed}_{scale:g}"
            render(root, seed, scale, flags)
            cache = root / f"fit_points_{tag}.npz"
            if args.refresh or not cache.is_file():
                np.savez(cache, **collect(root, over))
            s = dict(np.load(cache))
            scenes.append(s)
            names.append((seed, scale))
            sys.stdout.write(f"seed {seed} scale {scale:g}: {len(s['err'])} rut points, mean "
                             f"error {s['err'].mean():+.3f} mm, median |z| now "
                             f"{np.median(np.abs(s['err']) / s['sigma_now']):.3f}\n")
            sys.stdout.flush()
    start = (dense_mod.SIGMA_LK, dense_mod.SIGMA_CURVATURE, dense_mod.SIGMA_WINDOW_MODEL)
    coef, k = fit_sigma(scenes, start)
    sig_mm = [s["mm_per_px"] * sigma_px(coef, s) for s in scenes]
    z = [s["err"] / sg for s, sg in zip(scenes, sig_mm, strict=True)]
    # the sigma's own check: the pipeline's sigma is these terms with the current coefficients
    mismatch = max(float(np.mean(np.abs(s["mm_per_px"] * sigma_px(start, s) / s["sigma_now"]
                                        - 1) > 0.01)) for s in scenes)
    model = fit_mixture(z, sp.error_mixture(0.0))
    qs = (0.5, 0.8, 0.9, 0.95)
    q_data = weighted_quantiles([np.abs(a) for a in z], qs)
    q_model = mixture_abs_quantiles(model, qs)
    # one mixture per class of sigma (mm): the z of the largest sigmas is narrower
    edges = [float(x) for x in args.classes.split(",") if x] + [np.inf]
    classes, lo = [], -np.inf
    for up in edges:
        zc = [a[(sg >= lo) & (sg < up)] for a, sg in zip(z, sig_mm, strict=True)]
        zc = [a for a in zc if len(a) >= 50]
        mix = fit_mixture(zc, model)
        classes.append({"upper_mm": up, "points": int(sum(map(len, zc))), "mixture": mix,
                        "abs_z_quantiles": weighted_quantiles([np.abs(a) for a in zc], qs),
                        "abs_z_quantiles_model": mixture_abs_quantiles(mix, qs)})
        lo = up
    per_scene = [{"seed": n[0], "scale": n[1], "points": int(len(a)),
                  "median_abs_z": float(np.median(np.abs(a))),
                  "median_z": float(np.median(a))} for n, a in zip(names, z, strict=True)]
    out = {"dense_overrides": over, "scenes": len(scenes),
           "points": int(sum(len(a) for a in z)),
           "sigma_coefficients": {"SIGMA_LK": float(coef[0]), "SIGMA_CURVATURE": float(coef[1]),
                                  "SIGMA_WINDOW_MODEL": float(coef[2]),
                                  "common_scale": k},
           "error_model": model, "abs_z_quantiles": dict(zip(map(str, qs), q_data, strict=True)),
           "abs_z_quantiles_model": dict(zip(map(str, qs), q_model, strict=True)),
           "median_z_pooled": weighted_quantiles(z, (0.5,))[0],
           "error_model_by_sigma": classes, "sigma_check_mismatch": mismatch,
           "per_scene": per_scene}
    (REPO / "bench" / "out").mkdir(exist_ok=True)
    (REPO / "bench" / "out" / "error_model_fit.json").write_text(json.dumps(out, indent=1))
    for r in per_scene:
        sys.stdout.write(f"  seed {r['seed']} scale {r['scale']:g}: median |z| "
                         f"{r['median_abs_z']:.3f}, median z {r['median_z']:+.3f}\n")
    sys.stdout.write(
        f"SIGMA_LK = {coef[0]:.4g}\nSIGMA_CURVATURE = {coef[1]:.4g}\n"
        f"SIGMA_WINDOW_MODEL = {coef[2]:.4g}\nERROR_MODEL = {model}  # pooled\n"
        f"|z| quantiles {qs}: points {[round(q, 3) for q in q_data]}, mixture "
        f"{[round(q, 3) for q in q_model]}; median z {out['median_z_pooled']:+.3f}; "
        f"{out['points']} points, load {os.getloadavg()[0]:.1f}\n"
        f"share of points whose sigma the terms do not reproduce: {mismatch:.4f}\n")
    sys.stdout.write("ERROR_MODEL_BY_SIGMA = (\n")
    for c in classes:
        sys.stdout.write(f"    ({c['upper_mm']}, {c['mixture']}),  # {c['points']} points, |z| "
                         f"{[round(q, 2) for q in c['abs_z_quantiles']]} / mixture "
                         f"{[round(q, 2) for q in c['abs_z_quantiles_model']]}\n")
    sys.stdout.write(")\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
