"""fit-soil: polynomial fits from penetrometer readings, as the paper got eqs. 4-8."""

from __future__ import annotations

import csv

import numpy as np

from lunarviz.soil import fit
from lunarviz import soil

PAPER = soil.load_model()
DEPTHS = np.arange(1, 12) * 2.5  # 2.5, 5, ..., 27.5 mm, the paper's penetration depths


def write_readings(path, model=PAPER, noise=0.0, seed=0, states=None):
    rng = np.random.default_rng(seed)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["state", "depth_mm", "hardness_kgcm2"])
        for s in states or model.state_names:
            for h in DEPTHS:
                y = float(model.hardness_kgcm2(s, h)) + rng.normal(0, noise) * (noise > 0)
                w.writerow([s, h, y])
    return path


def test_recovers_the_paper_coefficients_and_degrees(tmp_path, run_cli):
    readings = write_readings(tmp_path / "r.csv")
    out = tmp_path / "m.toml"
    code, stdout, err = run_cli("fit-soil", readings, "-o", out, "--no-surface-point")
    assert code == 0, err
    m = soil.load_model(out)
    for i, s in enumerate(PAPER.state_names):
        assert len(m.coefficients[i]) == len(PAPER.coefficients[i]), s  # degree by LOO CV
        assert np.allclose(m.coefficients[i], PAPER.coefficients[i], rtol=1e-8, atol=1e-12), s
    assert "R^2" in stdout and "relatively_compacted" in stdout
    # the fitted model judges exactly like the paper's
    d = np.linspace(0, 27.5, 500)
    assert np.allclose(
        soil.classify(d, model=m).hardness_kgcm2,
        soil.classify(d, model=PAPER).hardness_kgcm2,
        equal_nan=True,
        atol=1e-9,
    )
    assert list(m.calibrated_depth_mm) == [0.0, 27.5]


def test_surface_point_is_added_as_the_paper_did():
    h, y = DEPTHS, PAPER.hardness_kgcm2("natural", DEPTHS)
    f = fit.fit_state("natural", h, y, degree=3)
    assert f.depth_mm[0] == 0.0 and f.hardness_kgcm2[0] == 0.0 and len(f.depth_mm) == 12
    # the paper's curve does not pass through (0, 0) exactly, so the fit moves a little
    assert np.max(np.abs(np.polynomial.polynomial.polyval(h, f.coefficients) - y)) < 0.01
    assert f.r2 > 0.9999
    assert abs(f.residuals_kgcm2[0]) > 0  # residual at the surface is reported


def test_noisy_readings_report_r2_and_residuals():
    rng = np.random.default_rng(1)
    y = PAPER.hardness_kgcm2("compacted", DEPTHS) + rng.normal(0, 0.02, len(DEPTHS))
    f = fit.fit_state("compacted", DEPTHS, y)
    assert f.degree in (2, 3, 4)
    assert set(f.loo_rmse_kgcm2) == {2, 3, 4}
    assert 0.99 < f.r2 < 1.0
    assert np.allclose(
        f.residuals_kgcm2,
        f.hardness_kgcm2 - np.polynomial.polynomial.polyval(f.depth_mm, f.coefficients),
    )


def test_fixed_degree_and_partial_states(tmp_path, run_cli):
    readings = write_readings(tmp_path / "r.csv", states=["loose"])
    out = tmp_path / "m.toml"
    assert run_cli("fit-soil", readings, "-o", out, "--degree", "2")[0] == 0
    m = soil.load_model(out)
    assert len(m.coefficients[0]) == 3
    assert np.array_equal(m.coefficients[2], PAPER.coefficients[2])  # untouched state kept


def test_bad_readings(tmp_path, run_cli):
    bad = tmp_path / "bad.csv"
    bad.write_text("state,depth_mm\nloose,2.5\n")
    code, out, err = run_cli("fit-soil", bad, "-o", tmp_path / "m.toml")
    assert code == 2 and "hardness_kgcm2" in err and str(bad) in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "m.toml").exists()

    bad.write_text("state,depth_mm,hardness_kgcm2\nmud,2.5,0.1\n")
    code, _, err = run_cli("fit-soil", bad, "-o", tmp_path / "m.toml")
    assert code == 2 and "mud" in err

    bad.write_bytes(b"state,depth_mm,hardness_kgcm2\n\xff\xfe,1,2\n")
    code, _, err = run_cli("fit-soil", bad, "-o", tmp_path / "m.toml")
    assert code == 2 and "encoding" in err

    bad.write_text("state,depth_mm,hardness_kgcm2\nloose,abc,0.1\n")
    code, _, err = run_cli("fit-soil", bad, "-o", tmp_path / "m.toml")
    assert code == 2 and ":2:" in err
