"""Helpers for the tests that look at images (the report's PNGs, the viewer's screenshots)."""

from __future__ import annotations

import numpy as np


def colours(img: np.ndarray) -> int:
    """How many distinct RGB colours an image has: ``img`` of shape (..., 3), floats in [0, 1] (as matplotlib reads
    a PNG: scaled to 0-255 and truncated) or integers 0-255. Each pixel packed into one 24-bit integer, so that
    ``np.unique`` sorts numbers: ``np.unique(rows, axis=0)`` took 1-2 s per plot."""
    a = np.asarray(img)
    px = ((a * 255).astype(np.uint8) if a.dtype.kind == "f" else a.astype(np.uint8)).reshape(-1, 3).astype(np.uint32)
    return int(np.unique((px[:, 0] << 16) | (px[:, 1] << 8) | px[:, 2]).size)
