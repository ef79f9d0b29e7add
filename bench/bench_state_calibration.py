"""Calibration of the state probabilities: predicted probability of the most probable state
against how often it is the true state, over all rut points of >= 6 rendered demo scenes.

The scenes are bench/bench_sigma.py's (seeds 301.., depths chosen so that every state and
both overlap bands are hit; the sigma was fitted on other seeds), run through ``lunarviz
reconstruct``'s default pipeline; each rut point's probabilities are its points.csv columns
(:func:`lunarviz.soil.state_probability.probability_columns`, the neighbours as the judgment drew
them). The true state is the one the truth depth gets through the same rule:
:func:`lunarviz.soil.classify` of ``ground_truth/depth_mm.npy`` at the point's pixel, its
neighbours drawn among the same floor points (their true depths); where that gives two
states (conditions i, j) each counts half, as the probabilities count them. A point scores
p_true(most probable state): 1, 1/2 or 0.

Reliability: 10 equal bins of the predicted probability; per bin the mean predicted
probability against the mean score. Target (issue 14): every bin within 0.05 (bins with
fewer than ``--min-bin`` points are shown but not judged: their own sampling noise exceeds
the tolerance). A reliability plot goes to bench/out/state_calibration_<scale>.png, the
numbers to the .json beside it.

    .venv/bin/python bench/bench_state_calibration.py [--scale 0.35] [--n 6] [--keep DIR]

Figures: docs/measured.md, "Calibration of the state probabilities", one section per scale.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_sigma import FIRST_SEED, SCENES, render, rut_points, scene_root  # noqa: E402


def true_scores(rec, sel, true_depth_sel, seed: int = 0) -> np.ndarray:
    """(n, k) the truth's state shares per point of ``sel`` (1; 1/2 and 1/2; NaN none)."""
    from lunarviz.soil import classify

    true = np.full(len(rec), np.nan)
    true[sel] = true_depth_sel
    par = rec.report.get("parameters", {})
    res = classify(np.where(np.isfinite(true), true, np.nan),
                   rec.plane.to_plane_xy(rec.points_mm), rec.floor & np.isfinite(true),
                   rec.soil.model, par.get("radius_mm", 200.0), par.get("n_neighbours", 10),
                   rng=seed)
    sm = res.state_mask[sel].astype(float)
    cnt = sm.sum(axis=1, keepdims=True)
    return np.divide(sm, cnt, out=np.full(sm.shape, np.nan), where=cnt > 0)


def reliability(p_most: np.ndarray, score: np.ndarray, bins: int = 10) -> list[dict]:
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(p_most, edges[1:-1]), 0, bins - 1)
    rows = []
    for b in range(bins):
        m = idx == b
        rows.append({"bin": [float(edges[b]), float(edges[b + 1])], "n": int(m.sum()),
                     "predicted": float(p_most[m].mean()) if m.any() else None,
                     "observed": float(score[m].mean()) if m.any() else None})
    return rows


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, label="perfect")
    ax.fill_between([0, 1], [-0.05, 0.95], [0.05, 1.05], color="0.9", label="within 0.05")
    pr = [r["predicted"] for r in rows if r["n"]]
    ob = [r["observed"] for r in rows if r["n"]]
    ns = [r["n"] for r in rows if r["n"]]
    ax.plot(pr, ob, "o-", color="C0", label="rut points")
    for x, y, n in zip(pr, ob, ns, strict=True):
        ax.annotate(f"{n}", (x, y), textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("predicted probability of the most probable state")
    ax.set_ylabel("share of points whose true state it is")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    from lunarviz import atomic

    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", type=float, default=0.35)
    ap.add_argument("--n", type=int, default=len(SCENES))
    ap.add_argument("--min-bin", type=int, default=200)
    ap.add_argument("--keep", default=None, help="keep the sessions in this folder")
    args = ap.parse_args(argv)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="lv_sigma_"))
    work.mkdir(parents=True, exist_ok=True)
    from bench.run import machine
    from lunarviz.reconstruct import _probability_columns

    P, S, per_scene = [], [], []
    for i in range(min(args.n, len(SCENES))):
        root = scene_root(work, i, args.scale)
        render(root, FIRST_SEED + i, args.scale, SCENES[i])
        err, sig, _, true, rec, sel = rut_points(root)
        cols = _probability_columns(rec)
        most = cols["state_most_probable"][sel]
        p_most = cols["state_probability"][sel].astype(np.float64)
        shares = true_scores(rec, sel, true)
        ok = (most >= 0) & np.isfinite(shares).all(axis=1)
        score = shares[ok, most[ok]]
        P.append(p_most[ok])
        S.append(score)
        per_scene.append({"seed": FIRST_SEED + i, "flags": " ".join(SCENES[i]),
                          "points": int(ok.sum()), "mean_predicted": float(p_most[ok].mean()),
                          "mean_observed": float(score.mean())})
        sys.stdout.write(f"seed {FIRST_SEED + i} {' '.join(SCENES[i]):<44s} points {ok.sum()} "
                         f"predicted {p_most[ok].mean():.3f} observed {score.mean():.3f}\n")
        sys.stdout.flush()
    p, s = np.concatenate(P), np.concatenate(S)
    rows = reliability(p, s)
    judged = [r for r in rows if r["n"] >= args.min_bin]
    worst = max((abs(r["predicted"] - r["observed"]) for r in judged), default=None)
    for r in rows:
        gap = (f"{r['observed'] - r['predicted']:+.3f}" if r["n"] else "")
        sys.stdout.write(f"  p {r['bin'][0]:.1f}-{r['bin'][1]:.1f}  n {r['n']:6d}  predicted "
                         f"{r['predicted'] or 0:.3f}  observed {r['observed'] or 0:.3f}  {gap}"
                         f"{'' if r['n'] >= args.min_bin else '  (not judged)'}\n")
    # the docstring's rule: small bins are shown (and their gap reported) but not judged
    worst_all = max((abs(r["predicted"] - r["observed"]) for r in rows if r["n"]), default=None)
    summary = {"scale": args.scale, "scenes": len(per_scene), "points": int(len(p)),
               "bins_judged": len(judged), "worst_gap": worst, "worst_gap_all_bins": worst_all,
               "target_met": bool(worst is not None and worst <= 0.05)}
    out = REPO / "bench" / "out"
    out.mkdir(exist_ok=True)
    plot(rows, out / f"state_calibration_{args.scale:g}.png",
         f"{len(per_scene)} demo scenes at scale {args.scale:g}, {len(p)} rut points; "
         f"worst bin gap {worst:.3f}" if worst is not None else "")
    (out / f"state_calibration_{args.scale:g}.json").write_text(json.dumps(
        {"machine": machine(), "summary": summary, "bins": rows, "scenes": per_scene},
        indent=1))
    sys.stdout.write(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
