"""``[pose]`` in session.toml (issue 13: a station's position along a traverse): read as floats and
an ISO-8601 string, strict like the other tables (an unknown key or a non-number is one line)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lunarviz.errors import SessionError
from lunarviz.session import open_session


@pytest.fixture
def root(tmp_path):
    root = tmp_path / "sess"
    root.mkdir()
    img = np.zeros((8, 8), np.uint8)
    for name in ("left.png", "right.png"):
        cv2.imwrite(str(root / name), img)
    return root


def test_pose_is_read_as_numbers_and_a_time(root):
    (root / "session.toml").write_text(
        '[pose]\nx_m = 3\ny_m = -1.25\nheading_deg = 90.5\ntime = "2026-12-16T19:00:00Z"\n')
    assert open_session(root).pose == {"x_m": 3.0, "y_m": -1.25, "heading_deg": 90.5,
                                       "time": "2026-12-16T19:00:00Z"}
    (root / "session.toml").write_text("[pose]\ntime = 2026-12-16T19:00:00\n")  # a TOML time
    assert open_session(root).pose == {"time": "2026-12-16T19:00:00"}
    (root / "session.toml").unlink()
    assert open_session(root).pose == {}


@pytest.mark.parametrize("text, expected", [
    ("[pose]\nx_mm = 1.0\n", "unknown [pose] key 'x_mm' (did you mean 'x_m'?)"),
    ('[pose]\nx_m = "1.0"\n', "[pose] x_m must be a finite number, got '1.0'"),
    ("[pose]\nheading_deg = nan\n", "[pose] heading_deg must be a finite number, got nan"),
    ("[pose]\ny_m = true\n", "[pose] y_m must be a finite number, got True"),
    ("[pose]\ntime = 12\n", "[pose] time must be an ISO-8601 time (a string), got 12"),
    ("pose = 1\n", "[pose] must be a table"),
])
def test_bad_pose_is_one_line_naming_the_file(root, text, expected):
    (root / "session.toml").write_text(text)
    with pytest.raises(SessionError) as e:
        open_session(root)
    assert str(e.value) == f"{root / 'session.toml'}: {expected}"
