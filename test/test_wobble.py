"""Wobble and contact-event analysis against hand-made signals."""

from __future__ import annotations

import numpy as np
import pytest

from orbiter_ros.model.wobble import ContactEventDetector, tilt


def test_tilt_direction_is_highest_point() -> None:
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.normal(size=50) * 1e-5, rng.normal(size=50) * 1e-4, rng.normal(size=50) * 1e-4])
    mag, ang = tilt(q)
    # brute force: rise y θx − x θy of points on a unit circle, the maximum's angle
    a = np.linspace(-np.pi, np.pi, 200001)
    for i in range(5):
        rise = np.sin(a) * q[i, 1] - np.cos(a) * q[i, 2]
        k = int(np.argmax(rise))
        assert ang[i] == pytest.approx(a[k], abs=1e-4)
        assert mag[i] == pytest.approx(rise[k], rel=1e-8)


def _signal() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(100) * 1e-3
    crank = (t * 2 * np.pi * 60) % (2 * np.pi)
    f = np.zeros((100, 2))
    f[10:20, 0] = np.linspace(1, 10, 10)   # episode 1 on family a: peak 10
    f[50:51, 0] = 3.0                       # episode 2: one sample
    f[90:, 1] = 5.0                         # family b: open at the end
    return t, crank, f


@pytest.mark.parametrize("chunk", [1, 7, 100])
def test_events_independent_of_chunking(chunk: int) -> None:
    t, crank, f = _signal()
    det = ContactEventDetector(("a", "b"))
    ev = []
    for i in range(0, 100, chunk):
        ev += det.update(t[i:i + chunk], crank[i:i + chunk], f[i:i + chunk])
    ev += det.flush()
    assert [(e.family, round(e.onset_t_s, 6), round(e.release_t_s, 6), e.peak_force_N) for e in ev] == [
        ("a", 0.010, 0.020, 10.0), ("a", 0.050, 0.051, 3.0), ("b", 0.090, 0.099, 5.0)]
    assert ev[0].onset_crank_rad == pytest.approx(crank[10])
    assert ev[0].duration_s == pytest.approx(0.01)
    assert list(det.counts) == [2, 1]
