"""Histogram images of depth or hardness (numpy counts, OpenCV drawing; no matplotlib)."""

from __future__ import annotations

import cv2
import numpy as np


def histogram_image(
    values,
    value_range: tuple[float, float],
    title: str,
    bins: int = 40,
    marks: dict[str, float] | None = None,
    bands: list[tuple[float, float]] | None = None,
    size: tuple[int, int] = (340, 190),
) -> np.ndarray:
    """(h, w, 3) uint8 RGB histogram of the finite ``values`` inside ``value_range``.

    Args:
        values: (n,) numbers.
        value_range: (lo, hi) of the x axis (fixed: values outside are counted in the edge bins).
        title: caption (drawn with the point count).
        bins: number of bins.
        marks: label -> value, drawn as red vertical lines (e.g. the picked point).
        bands: (lo, hi) spans shaded on the x axis (e.g. the overlap bands).
        size: (width, height) in pixels.
    """
    w, h = size
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    lo, hi = value_range
    counts, edges = np.histogram(np.clip(v, lo, hi), bins=bins, range=(lo, hi))
    img = np.full((h, w, 3), 255, np.uint8)
    x0, x1, y0, y1 = 36, w - 10, 22, h - 28

    def px(x):
        return int(round(x0 + (x - lo) / (hi - lo) * (x1 - x0)))

    for a, b in bands or []:
        cv2.rectangle(img, (px(max(a, lo)), y0), (px(min(b, hi)), y1), (235, 225, 200), -1)
    top = max(int(counts.max()) if len(counts) else 0, 1)
    for k, c in enumerate(counts):
        if c == 0:
            continue
        xa, xb = px(edges[k]), px(edges[k + 1]) - 1
        ya = int(round(y1 - c / top * (y1 - y0)))
        cv2.rectangle(img, (xa, ya), (max(xa, xb), y1), (180, 110, 40), -1)  # BGR
    cv2.line(img, (x0, y1), (x1, y1), (0, 0, 0), 1)
    cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(6):
        x = lo + k / 5 * (hi - lo)
        cv2.line(img, (px(x), y1), (px(x), y1 + 4), (0, 0, 0), 1)
        label = f"{x:g}" if abs(x) >= 10 or x == 0 else f"{x:.2g}"
        (tw, _), _ = cv2.getTextSize(label, font, 0.35, 1)
        cv2.putText(img, label, (px(x) - tw // 2, y1 + 16), font, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, str(top), (2, y0 + 8), font, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{title}  (n={len(v)})", (x0, 14), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for label, x in (marks or {}).items():
        if np.isfinite(x):
            xx = px(min(max(x, lo), hi))
            cv2.line(img, (xx, y0), (xx, y1), (0, 0, 220), 2)
            cv2.putText(img, label, (min(xx + 3, w - 60), y0 + 12), font, 0.35, (0, 0, 220), 1,
                        cv2.LINE_AA)
    return img[:, :, ::-1].copy()
