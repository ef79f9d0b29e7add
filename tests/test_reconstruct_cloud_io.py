"""cloud.ply / points.csv writers and the PLY reader."""

from __future__ import annotations

import numpy as np
import pytest

from lunarviz.cloud_io import ply_complete, read_ply, write_csv, write_ply
from lunarviz.errors import InputError


def _cols(n=1000):
    rng = np.random.default_rng(0)
    return {
        "x": rng.normal(size=n).astype(np.float32), "red": rng.integers(0, 256, n).astype(np.uint8),
        "state": rng.integers(-1, 7, n).astype(np.int16),
        "flags": rng.integers(0, 2**16, n).astype(np.uint16),
        "d": rng.normal(size=n), "i": rng.integers(-5, 5, n).astype(np.int32),
    }


def test_ply_round_trip_and_open3d(tmp_path):
    cols = _cols()
    p = write_ply(tmp_path / "c.ply", cols, comments=["state 0 loose"])
    back = read_ply(p)
    assert back["comments"] == ["state 0 loose"]
    for k, v in cols.items():
        assert back[k].dtype == v.dtype and np.array_equal(back[k], v), k
    assert ply_complete(p)
    head = p.read_bytes()[:300].decode("ascii", "replace")
    # write_ply writes (and read_ply reads) any scalar type: short/ushort as in older clouds
    assert "format binary_little_endian 1.0" in head and "property short state" in head
    # a standard reader gets the positions
    o3d = pytest.importorskip("open3d")
    xyz = {"x": cols["x"], "y": cols["x"] * 2, "z": cols["x"] * 3}
    q = write_ply(tmp_path / "xyz.ply", xyz)
    pc = o3d.io.read_point_cloud(str(q))
    assert np.allclose(np.asarray(pc.points)[:, 1], cols["x"] * 2, atol=1e-6)


def test_ply_refusals(tmp_path):
    p = write_ply(tmp_path / "c.ply", _cols())
    data = p.read_bytes()
    (tmp_path / "t.ply").write_bytes(data[: len(data) - 10])
    assert not ply_complete(tmp_path / "t.ply")
    with pytest.raises(InputError, match="truncated"):
        read_ply(tmp_path / "t.ply")
    (tmp_path / "b.ply").write_bytes(data.replace(b"element vertex ", b"element vertex x", 1))
    with pytest.raises(InputError, match="element"):
        read_ply(tmp_path / "b.ply")
    (tmp_path / "a.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\n"
                                    "property float x\nend_header\n1\n")
    with pytest.raises(InputError, match="binary only"):
        read_ply(tmp_path / "a.ply")


def test_csv(tmp_path):
    p = write_csv(tmp_path / "p.csv",
                  {"u": np.array([1.5, 2.25]), "state": np.array(["loose", "a+b"], dtype=object),
                   "n": np.array([3, 4]), "d": np.array([np.nan, 1.0])},
                  {"u": "%.2f", "state": "%s", "n": "%d", "d": "%.3f"})
    assert p.read_text().splitlines() == ["u,state,n,d", "1.50,loose,3,nan", "2.25,a+b,4,1.000"]


def test_csv_vectorised_rows_equal_printf(tmp_path):
    """The vectorised writer gives exactly ``fmt % value`` per cell: halves (binary-exact and
    near-decimal), -0.0, tiny negatives, nan/inf, large values, ints, strings."""
    from lunarviz import cloud_io

    rng = np.random.default_rng(5)
    n = 20000
    v = rng.normal(0, 10 ** rng.uniform(-3, 4, n), n)
    k = rng.permutation(n)
    v[k[:200]] = np.nan
    v[k[200:250]] = np.inf
    v[k[250:300]] = -np.inf
    v[k[300:400]] = -0.0
    v[k[400:1400]] = rng.integers(-10**5, 10**5, 1000) / 10**4 + 5e-5  # near decimal halves
    v[k[1400:2400]] = rng.integers(-1000, 1000, 1000) / 8  # exact binary halves
    v[k[2400:3000]] = -rng.uniform(0, 1e-5, 600)  # prints as -0.0000
    v[k[3000:3100]] = rng.uniform(1e9, 1e10, 100)
    cols = {f"f{i}": v[rng.permutation(n)] for i in range(5)}
    fmts = {"f0": "%.0f", "f1": "%.1f", "f2": "%.3f", "f3": "%.4f", "f4": "%.5f"}
    cols["i"] = rng.integers(-10**12, 10**12, n)
    cols["b"] = rng.integers(0, 255, n).astype(np.uint8)
    cols["s"] = np.array(["loose", "a+b", "", "é"], dtype=object)[rng.integers(0, 4, n)]
    fmts.update(i="%d", b="%d", s="%s")
    rows = cloud_io._format_rows(
        [np.asarray(cols[c]).astype(object if f == "%s" else np.int64 if f == "%d"
                                    else np.float64) for c, f in fmts.items()],
        list(fmts.values()))
    ref = "".join(",".join(f % val for f, val in zip(fmts.values(), r, strict=True)) + "\n"
                  for r in zip(*(cols[c].tolist() for c in fmts), strict=True))
    assert rows.decode("utf-8") == ref
    # and through write_csv, with a chunk boundary inside
    p = write_csv(tmp_path / "p.csv", cols, fmts, chunk=7000)
    assert p.read_text(encoding="utf-8") == ",".join(fmts) + "\n" + ref
