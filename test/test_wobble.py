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


# ------------------------------------------------------------------------------------------------
# crank orders (OrderAnalyzer) against closed forms
# ------------------------------------------------------------------------------------------------
HARMONICS = ((1, 0.5, -1.0), (3, 2.0, 0.4), (8, 0.25, 2.5))  # (order, amplitude, phase): A cos(k θ + φ)


def _harmonic(theta: np.ndarray, offset: float = 0.3) -> np.ndarray:
    return offset + sum(a * np.cos(k * theta + p) for k, a, p in HARMONICS)


def _coefficients(max_order: int = 12) -> np.ndarray:
    c = np.zeros(max_order, dtype=complex)
    for k, a, p in HARMONICS:
        c[k - 1] = a * np.exp(1j * p)
    return c


@pytest.mark.parametrize(("chunk", "offset"), [(1, 0.0), (7, 0.0), (64, 0.1234), (10_000, 0.1234), (5, 0.3)])
def test_orders_of_evenly_sampled_harmonics_are_exact(chunk: int, offset: float) -> None:
    """18 evenly spaced samples per revolution, on the revolutions' starts or off them: every revolution's
    coefficients are the closed form's (A e^{iφ}) below the Nyquist order 9 (the window from a revolution's first
    sample spans whole sample intervals: the DFT), whatever the chunks; a second channel (x 2) too."""
    from orbiter_ros.model.wobble import OrderAnalyzer

    n = 18
    th = np.arange(12 * n + 1) * 2 * np.pi / n + 2 * np.pi * 3 + offset  # from revolution 3
    x = np.column_stack([_harmonic(th), 2 * _harmonic(th)])
    oa = OrderAnalyzer(2, 12)
    for i in range(0, len(th), chunk):
        oa.update(th[i:i + chunk], x[i:i + chunk])
    # on the starts, the first sample opens revolution 3; off them that one is partial
    first, last = (3, 15) if offset == 0 else (4, 15)
    assert [r[0] for r in oa.revolutions] == list(range(first, last)) and {r[2] for r in oa.revolutions} == {n}
    want = _coefficients()
    for _, c, _ in oa.revolutions:
        np.testing.assert_allclose(c[:8, 0], want[:8], rtol=0, atol=1e-12)
        np.testing.assert_allclose(c[:8, 1], 2 * want[:8], rtol=0, atol=1e-12)
    avg = oa.average()
    assert avg is not None and avg[1] == last - first and avg[2] == n


def test_orders_converge_at_second_order_on_uneven_samples() -> None:
    """A shaft speeding up (samples even in time, not in angle, off the revolutions' starts): the error against
    the closed form falls at least 4x per halving of the spacing (the trapezoidal rule's second order, at the
    revolutions' ends; within them the even samples of a smooth periodic signal do better)."""
    from orbiter_ros.model.wobble import OrderAnalyzer

    errs = []
    for per_rev in (90, 180, 360):
        t = np.arange(0.0, 0.2, 1 / (60 * per_rev))
        th = 0.1 + 2 * np.pi * (50 * t + 0.5 * 100 * t**2)  # 50 -> 70 Hz
        oa = OrderAnalyzer(1, 12)
        oa.update(th, _harmonic(th)[:, None])
        assert len(oa.revolutions) >= 10
        errs.append(max(float(np.abs(c[:8, 0] - _coefficients()[:8]).max()) for _, c, _ in oa.revolutions))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(r > 3.5 for r in ratios), (errs, ratios)
    assert errs[-1] < 1e-3


def test_broken_revolutions_are_dropped() -> None:
    """Kept: only the one-revolution windows covered whole, forwards, with finite values. Dropped: the partial
    first one, one with a NaN, the one a gap over a whole revolution cuts (the next begins at the first sample after
    the gap: its revolution's first), one the crank goes back in, one with a break in the stream; a stopped shaft
    (repeated angles) inside a revolution changes nothing."""
    from orbiter_ros.model.wobble import OrderAnalyzer

    n = 18

    def at(rev: int, k: int) -> int:  # the index of revolution rev's k-th sample
        return rev * n + k + 5

    th = np.arange(-5, 20 * n + 1) * 2 * np.pi / n + 1e-3  # revolution -1 partial; then samples off the starts
    x = _harmonic(th)[:, None].copy()
    x[at(4, 9)] = np.nan
    keep = np.ones(len(th), dtype=bool)
    keep[at(6, 12):at(8, 3)] = False  # a gap from revolution 6 into 8, over the whole of 7
    th[at(10, 9)] -= 1.5 * (2 * np.pi / n)  # revolution 10: back by half a step
    stop = at(13, 5)  # revolution 13: the shaft stands for three samples
    th = np.insert(th, stop, [th[stop]] * 3)
    x = np.insert(x, stop, [x[stop]] * 3, axis=0)
    keep = np.insert(keep, stop, [True] * 3)
    oa = OrderAnalyzer(1, 12)
    brk = at(16, 7) + 3  # revolution 16: a break in the stream (after the three inserted)
    oa.update(th[:brk][keep[:brk]], x[:brk][keep[:brk]])
    oa.break_stream()
    oa.update(th[brk:][keep[brk:]], x[brk:][keep[brk:]])
    got = [r[0] for r in oa.revolutions]
    assert got == [0, 1, 2, 3, 5, 8, 9, 11, 12, 13, 14, 15, 17, 18, 19], got
    for r, c, _ in oa.revolutions:  # 18 even samples in each window: exact
        np.testing.assert_allclose(c[:8, 0], _coefficients()[:8], rtol=0, atol=1e-12, err_msg=str(r))


def test_orders_do_not_depend_on_the_chunks_of_a_rough_stream() -> None:
    """Random streams with speed changes, stops, steps back, NaNs and gaps: whatever the chunks, and with the
    kernel's output buffer full after every window, the same revolutions with the same coefficients (bit for bit),
    every one finite."""
    from orbiter_ros.model.wobble import OrderAnalyzer

    rng = np.random.default_rng(7)
    kept = 0
    for _ in range(20):
        n = int(rng.integers(50, 3000))
        step = rng.uniform(0.0, 0.6, n) * (rng.random(n) > 0.05)  # stops
        step[rng.random(n) < 0.01] *= -1  # steps back
        step[rng.random(n) < 0.003] += 2 * np.pi * rng.integers(1, 3)  # gaps
        th = np.cumsum(step) + rng.uniform(-10, 10)
        x = np.column_stack([np.cos(th), rng.normal(size=n)])
        x[rng.random(n) < 0.005, int(rng.integers(0, 2))] = np.nan
        whole = OrderAnalyzer(2, 6, keep=10_000)
        whole.update(th, x)
        cuts = np.sort(rng.choice(np.arange(1, n), size=int(rng.integers(1, 30)), replace=False))
        parts = OrderAnalyzer(2, 6, keep=10_000)
        for a, b in zip([0, *cuts], [*cuts, n], strict=True):
            parts.update(th[a:b], x[a:b])
        small = OrderAnalyzer(2, 6, keep=10_000)  # an output buffer of 2: the kernel stops and resumes per window
        small._out_c, small._out_r, small._out_n, small._out_s = (small._out_c[:2], small._out_r[:2],
                                                                   small._out_n[:2], small._out_s[:2])
        small.update(th, x)
        for other in (parts, small):
            assert [r[0] for r in other.revolutions] == [r[0] for r in whole.revolutions]
            for (_, c1, n1), (_, c2, n2) in zip(other.revolutions, whole.revolutions, strict=True):
                assert n1 == n2 and np.array_equal(c1, c2) and np.isfinite(c1).all()
        kept += len(whole.revolutions)
    assert kept > 100  # not a test of empty lists


def test_update_returns_its_windows_and_running_averages() -> None:
    """What ``update`` returns, over random chunks of rough streams: the windows it completed (those of a whole-stream
    run, in order) and the sample that completed each; and ``running_average`` of them, chunk by chunk with the
    windows before as history, is the average of the last ``keep`` windows up to each, recomputed here with
    ``np.mean`` over the whole list (the live orders view of the Rerun recording)."""
    from orbiter_ros.model.wobble import OrderAnalyzer, running_average

    rng = np.random.default_rng(11)
    checked = smooth = 0
    for trial in range(12):
        n = int(rng.integers(200, 3000))
        step = rng.uniform(0.05, 0.6, n)
        if trial % 2:  # rough: stops, steps back, gaps, NaNs
            step *= rng.random(n) > 0.05
            step[rng.random(n) < 0.01] *= -1
            step[rng.random(n) < 0.003] += 2 * np.pi
        th = np.cumsum(step) + rng.uniform(-10, 10)
        x = np.column_stack([np.cos(2 * th), rng.normal(size=n)])
        if trial % 2:
            x[rng.random(n) < 0.003, 1] = np.nan
        whole = OrderAnalyzer(2, 5, keep=10_000)
        whole.update(th, x)
        ref = list(whole.revolutions)
        keep = int(rng.integers(1, 9))
        oa = OrderAnalyzer(2, 5, keep=keep)
        cuts = np.sort(rng.choice(np.arange(1, n), size=int(rng.integers(1, 40)), replace=False))
        got = []
        hist_c, hist_p = np.zeros((0, 5, 2), dtype=complex), np.zeros(0, dtype=np.int64)
        for a, b in zip([0, *cuts], [*cuts, n], strict=True):
            w = oa.update(th[a:b], x[a:b])
            all_c, all_p = np.concatenate([hist_c, w.coefficients]), np.concatenate([hist_p, w.pieces])
            avg, fewest = running_average(all_c, all_p, keep, len(w))
            hist_c, hist_p = all_c[max(0, len(all_c) - keep + 1):], all_p[max(0, len(all_c) - keep + 1):]
            for j in range(len(w)):
                got.append((int(w.revolution[j]), w.coefficients[j], int(w.pieces[j]), a + int(w.sample[j]),
                            avg[j], int(fewest[j])))
        assert [g[0] for g in got] == [r[0] for r in ref]
        for i, (rev, c, pieces, at, avg_i, fewest_i) in enumerate(got):
            assert np.array_equal(c, ref[i][1]) and pieces == ref[i][2]
            last = ref[max(0, i + 1 - keep):i + 1]
            np.testing.assert_allclose(avg_i, np.mean([r[1] for r in last], axis=0), rtol=1e-12, atol=1e-14)
            assert fewest_i == min(r[2] for r in last)
            checked += 1
            if trial % 2:
                continue  # (with stops, the pieces are not the samples)
            # the completing sample: the window began at its revolution's first sample (the first past 2π rev), and
            # th[at] is the first to reach one revolution further
            start = th[at - pieces]
            assert np.floor(start / (2 * np.pi)) == rev
            assert th[at - pieces - 1] < 2 * np.pi * rev
            assert th[at] >= start + 2 * np.pi * (1 - 1e-9) and th[at - 1] < start + 2 * np.pi * (1 - 1e-9)
            smooth += 1
    assert checked > 200 and smooth > 100


def test_tilt_ellipse_semi_major_is_the_largest_tilt() -> None:
    """The formula against the largest ``|Re(c e^{iφ})|`` over a fine grid of phases (random coefficients), and the
    two limits: a circular wobble (its amplitude) and a rocking about one axis."""
    from orbiter_ros.model.wobble import tilt_ellipse_semi_major

    rng = np.random.default_rng(3)
    c = rng.normal(size=(50, 2)) + 1j * rng.normal(size=(50, 2))
    phi = np.linspace(0.0, 2 * np.pi, 200_001)
    e = np.exp(1j * phi)
    brute = [np.sqrt((np.real(cx * e) ** 2 + np.real(cy * e) ** 2).max()) for cx, cy in c]
    np.testing.assert_allclose(tilt_ellipse_semi_major(c[:, 0], c[:, 1]), brute, rtol=1e-9)
    assert tilt_ellipse_semi_major(np.array([2.0 + 0j]), np.array([-2.0j]))[0] == 2.0  # θx = 2cos, θy = 2sin
    np.testing.assert_allclose(tilt_ellipse_semi_major(np.array([3 * np.exp(0.4j)]), np.array([0j])), [3.0])


def _reference_windows(th: np.ndarray, x: np.ndarray, max_order: int) -> list[tuple[int, np.ndarray, int]]:
    """:class:`OrderAnalyzer`'s rule written out sample by sample, as its docstring states it: a window opens at
    every first sample of a revolution (a forward step that crosses a boundary, or the stream's first sample on one)
    with finite values, and is kept when the samples from it up to the first at or past one revolution further step
    forwards (or stand), never over a whole revolution, with finite values; ``c_k`` by ``np.trapezoid`` with the
    window's end interpolated linearly."""
    two_pi = 2 * np.pi
    fin = np.isfinite(x).all(axis=1)
    out = []
    for j in range(len(th)):
        if not fin[j]:
            continue
        if j == 0:
            if abs(th[0] - two_pi * np.round(th[0] / two_pi)) > 1e-12 * max(1.0, abs(th[0])):
                continue
        elif not (th[j] > th[j - 1] and np.floor(th[j] / two_pi) > np.floor(th[j - 1] / two_pi)):
            continue
        end = th[j] + two_pi
        k = j + 1
        while k < len(th) and th[k] < end - 1e-9 * two_pi:
            k += 1
        if k == len(th):
            break  # the stream ends first
        seg = slice(j, k + 1)
        steps = np.diff(th[seg])
        if (steps < 0).any() or not fin[seg].all() or (np.diff(np.floor(th[seg] / two_pi)) > 1).any():
            continue
        v = min(th[k], end)
        f = (v - th[k - 1]) / (th[k] - th[k - 1])
        tt = np.append(th[j:k], v)
        xx = np.vstack([x[j:k], x[k - 1] + f * (x[k] - x[k - 1])])
        orders = np.arange(1, max_order + 1)
        c = np.trapezoid(xx[:, None, :] * np.exp(-1j * orders[None, :, None] * tt[:, None, None]), tt, axis=0) / np.pi
        out.append((int(np.floor(th[j] / two_pi + 1e-12)), c, k - j - int((steps == 0).sum())))
    return out


def test_orders_follow_the_window_rule_when_the_crank_goes_back_over_a_boundary() -> None:
    """Streams that step back over revolution boundaries, often while two windows are open (one ending, the next
    begun: uneven samples), and then forwards again: every window the rule keeps is summed, with the coefficients of
    an independent trapezoidal sum (``_reference_windows``), none more. Before a fix, the windows the crank had gone
    back in stayed open (marked dropped) and the revolution opened on the way forward again found no free window."""
    from orbiter_ros.model.wobble import OrderAnalyzer

    rng = np.random.default_rng(3)
    two_open = 0
    for trial in range(30):
        n = int(rng.integers(300, 1500))
        step = rng.uniform(0.1, 0.5, n)
        back = rng.random(n) < 0.03
        step[back] = -rng.uniform(0.1, 0.6, int(back.sum()))
        if trial % 3 == 0:
            step[rng.random(n) < 0.004] += 2 * np.pi
        th = np.cumsum(step) + rng.uniform(-10, 10)
        x = np.column_stack([np.cos(th) + 0.3 * np.sin(3 * th), rng.normal(size=n)])
        if trial % 2:
            x[rng.random(n) < 0.003, 0] = np.nan
        ref = _reference_windows(th, x, 4)
        oa = OrderAnalyzer(2, 4, keep=10_000)
        oa.update(th, x)
        got = list(oa.revolutions)
        assert [r[0] for r in got] == [r[0] for r in ref], trial
        for (_, c1, n1), (_, c2, n2) in zip(got, ref, strict=True):
            np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-12)
            assert n1 == n2
        # the case the fix is for: a step back over a boundary while the previous window is still open
        for i in np.flatnonzero(step < 0):
            if i and np.floor(th[i] / (2 * np.pi)) < np.floor(th[i - 1] / (2 * np.pi)):
                two_open += 1
    assert two_open > 20
