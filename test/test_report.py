"""The replay report: summary numbers against values computed independently from the input
arrays (closed-form synthetic run), bounded memory over many chunks, non-trivial PNGs."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from imgutil import colours
from test_rerun import FS_HZ, OMEGA, PEAK_TIP_N, closed_form, synthetic_run, tip_events_released_in

from orbiter_ros.model.design import Design
from orbiter_ros.model.eom import modes
from orbiter_ros.records import FAMILIES
from orbiter_ros.report import PLOT_WORKER_ENV, CrankCounter, PlotWorker, ReportAccumulator, draw_plots

N_CHUNKS, CHUNK = 12, 450


@pytest.fixture(scope="module")
def run(reference_design: Design) -> tuple[ReportAccumulator, dict[str, np.ndarray]]:
    acc = ReportAccumulator(reference_design, keep_revolutions=3)
    for ch in synthetic_run(N_CHUNKS, CHUNK):
        acc.add(*ch)
    return acc, closed_form(np.arange(N_CHUNKS * CHUNK, dtype=float))


def test_crank_counter_is_numpy_unwrap_whatever_the_chunking() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        n = int(rng.integers(2, 2000))
        th = np.mod(np.cumsum(rng.uniform(0, rng.uniform(0.05, 3.0), n)) + rng.uniform(0, 6.28), 2 * math.pi)
        cuts = np.sort(rng.choice(np.arange(1, n), size=min(6, n - 1), replace=False))
        c = CrankCounter()
        out = np.concatenate([c.unwrap(th[a:b]) for a, b in zip([0, *cuts], [*cuts, n], strict=True)])
        np.testing.assert_array_equal(out, np.unwrap(th))
        assert c.last_cum_rad == np.unwrap(th)[-1]


def test_crank_counter_unwraps_across_chunks() -> None:
    th = 0.2 + np.linspace(0, 40 * math.pi, 3001)
    c = CrankCounter()
    parts = [c.unwrap(np.mod(p, 2 * math.pi)) for p in np.array_split(th, 7)]
    np.testing.assert_allclose(np.concatenate(parts), th, atol=1e-9)


def test_summary_against_inputs(run: tuple[ReportAccumulator, dict[str, np.ndarray]],
                                reference_design: Design) -> None:
    acc, ref = run
    s = acc.summary(run_time_s=0.5)
    assert s["design_frequencies_hz"] == pytest.approx(list(modes(reference_design).frequencies_hz), rel=1e-12)
    n = N_CHUNKS * CHUNK
    assert s["samples"] == n
    assert s["data_duration_s"] == pytest.approx(n / FS_HZ, rel=1e-12)
    assert s["realtime_factor"] == pytest.approx(n / FS_HZ / 0.5, rel=1e-12)
    # wobble over the run
    assert s["wobble"]["max_tilt_rad"] == ref["tilt"].max()
    assert s["wobble"]["z_o_max_m"] == ref["q"][:, 0].max()
    # contacts: duty = fraction of samples with a loaded contact (force above 1e-3 N), peak force, events
    for f, fam in enumerate(FAMILIES):
        c = s["contacts"][fam]
        assert c["duty"] == pytest.approx(float((ref["force"][:, f] > 1e-3).mean()), abs=1e-15)
        assert c["peak_force_N"] == ref["force"][:, f].max()
    ev = tip_events_released_in(0.0, n / FS_HZ)
    assert s["contacts"]["tip"]["events"] == len(ev) > 10
    assert s["contacts"]["tip"]["events_peak_force_N"] == PEAK_TIP_N
    # each tip episode is half a revolution (cos θ > 0): their total duration in closed form
    assert s["contacts"]["tip"]["events_duration_s"] == pytest.approx(len(ev) * math.pi / OMEGA, rel=1e-9)
    assert s["contacts"]["thrust"]["events_duration_s"] == 0.0
    assert s["contacts"]["thrust"]["events"] == 0
    # model vs measured, from the error arrays
    err = ref["q"] - ref["mq"]
    for k, c in enumerate(("z_o_m", "theta_x_rad", "theta_y_rad")):
        assert s["model_vs_measured"][c]["rms"] == pytest.approx(float(np.sqrt(np.mean(err[:, k] ** 2))), rel=1e-12)
        assert s["model_vs_measured"][c]["max_abs"] == np.abs(err[:, k]).max()
    json.dumps(s, allow_nan=False)


def test_summary_is_the_same_whatever_the_chunking(reference_design: Design) -> None:
    """The same samples in other chunks give the same summary, bit for bit (the offline replay's batches depend on
    timing: summary.json must not)."""
    dumps = []
    for n_chunks, chunk in ((N_CHUNKS, CHUNK), (27, 200), (1, N_CHUNKS * CHUNK), (100, 54)):
        acc = ReportAccumulator(reference_design, keep_revolutions=3)
        for ch in synthetic_run(n_chunks, chunk):
            acc.add(*ch)
        dumps.append(json.dumps(acc.summary(run_time_s=0.5), sort_keys=True))
    assert all(d == dumps[0] for d in dumps[1:])


def test_revolution_statistics(run: tuple[ReportAccumulator, dict[str, np.ndarray]]) -> None:
    acc, ref = run
    rev = np.floor(ref["cum"] / (2 * math.pi)).astype(int)
    revs = acc.all_revolutions()
    assert [r.revolution for r in revs] == sorted(set(rev.tolist()))
    assert not revs[0].complete and not revs[-1].complete and all(r.complete for r in revs[1:-1])
    for r in revs:
        m = rev == r.revolution
        i = np.flatnonzero(m)[np.argmax(ref["tilt"][m])]
        assert r.samples == m.sum()
        assert r.max_tilt_rad == ref["tilt"][i]
        assert r.tilt_direction_at_max_rad == ref["dir"][i]
        # numpy.unwrap's corrections accumulate rounding over the run's (large synthetic) steps: ~1e-12 rad
        assert r.crank_at_max_tilt_rad == pytest.approx(ref["crank"][i], abs=1e-11)
        assert r.axial_range_m == ref["q"][m, 0].max() - ref["q"][m, 0].min()
        assert r.contact_samples[0] == int((ref["active"][m, 0] > 0).sum())
        assert r.peak_force_N[5] == ref["force"][m, 5].max()
    d = acc.summary()["wobble"]
    complete = [r for r in revs if r.complete]
    assert d["complete_revolutions"] == len(complete)
    assert d["revolution_axial_range_m"]["max"] == max(r.axial_range_m for r in complete)


def test_revolution_trends(run: tuple[ReportAccumulator, dict[str, np.ndarray]]) -> None:
    """What revolutions.png draws, per complete revolution, against the closed-form run."""
    from orbiter_ros.report import revolution_trends

    acc, ref = run
    tr = revolution_trends(acc.all_revolutions())
    rev = np.floor(ref["cum"] / (2 * math.pi)).astype(int)
    complete = np.unique(rev)[1:-1]  # the first and the last revolution are partial
    assert np.array_equal(tr["revolution"], complete)
    for j, n in enumerate(complete):
        m = rev == n
        assert tr["t_s"][j] == pytest.approx(0.5 * (ref["t"][m][0] + ref["t"][m][-1]), rel=1e-15)
        assert tr["max_tilt_rad"][j] == ref["tilt"][m].max()
        assert tr["measured_max_tilt_rad"][j] == pytest.approx(np.hypot(ref["mq"][m, 1], ref["mq"][m, 2]).max(),
                                                               rel=1e-12)
        assert tr["z_o_min_m"][j] == ref["q"][m, 0].min() and tr["z_o_max_m"][j] == ref["q"][m, 0].max()
        assert tr["measured_z_o_min_m"][j] == ref["mq"][m, 0].min()
        assert tr["measured_z_o_max_m"][j] == ref["mq"][m, 0].max()
        for f, fam in enumerate(FAMILIES):
            assert tr[f"duty_{fam}"][j] == (ref["active"][m, f] > 0).mean()
    np.testing.assert_allclose(tr["shaft_speed_hz"], OMEGA / (2 * math.pi), rtol=1e-9)  # the run's constant speed


def _modulated_run(n_chunks: int, chunk: int, rate: float) -> tuple[list[Any], dict[str, np.ndarray]]:
    """The closed-form run with its tilt and measured ``z_o`` scaled by a slow sine (``rate`` rad/s), so that
    revolutions differ; the chunks and the arrays they hold."""
    chunks, ref = [], closed_form(np.arange(n_chunks * chunk, dtype=float))
    scale = 1.0 + 0.5 * np.sin(rate * ref["t"])
    ref["tilt"] = ref["tilt"] * scale
    ref["mq"] = ref["mq"].copy()
    ref["mq"][:, 0] *= scale
    for c, (rig, lo, st, mon) in enumerate(synthetic_run(n_chunks, chunk)):
        sl = slice(c * chunk, (c + 1) * chunk)
        mq = mon.measured_q.copy()
        mq[:, 0] = ref["mq"][sl, 0]
        chunks.append((rig, lo, st, dataclasses.replace(mon, tilt_rad=ref["tilt"][sl], measured_q=mq)))
    return chunks, ref


def test_trend_folds_revolutions_in_bounded_memory(reference_design: Design, tmp_path: Path) -> None:
    """revolutions.png covers the whole run in at most ``max_trend_points`` points: each folds a run of consecutive
    complete revolutions (a power of two of them), with the extremes, mean and duty computed here from the
    samples themselves; the same whatever the chunking."""
    import matplotlib.image as mpimg

    from orbiter_ros.report import plot_revolutions, revolution_trends

    n_chunks, chunk, cap = 40, 500, 16
    chunks, ref = _modulated_run(n_chunks, chunk, rate=7.0)
    rev = np.floor(ref["cum"] / (2 * math.pi)).astype(int)
    complete = np.unique(rev)[1:-1]
    assert len(complete) > 8 * cap  # folded three times at least
    trends = []
    for cut in (chunk, 333):  # two chunkings of the same samples
        acc = ReportAccumulator(reference_design, max_trend_points=cap)
        for part in np.array_split(np.arange(n_chunks * chunk), max(1, n_chunks * chunk // cut)):
            a, b = int(part[0]), int(part[-1]) + 1
            j0, j1 = a // chunk, (b - 1) // chunk
            pieces = [_slice_chunk(chunks[j], max(a - j * chunk, 0), min(b - j * chunk, chunk))
                      for j in range(j0, j1 + 1)]
            for pc in pieces:
                acc.add(*pc)
        assert len(acc.trend) <= cap
        trends.append(revolution_trends(acc.trend))
    tr = trends[0]
    for k in tr:
        np.testing.assert_array_equal(trends[1][k], tr[k], err_msg=k)
    first, last, count = tr["revolution"].astype(int), tr["revolution_last"].astype(int), tr["revolutions"]
    np.testing.assert_array_equal(np.concatenate([np.arange(a, b + 1) for a, b in zip(first, last, strict=True)]),
                                  complete)  # every complete revolution once, in order
    per = int(count[0])
    assert per >= 8 and per & (per - 1) == 0 and np.all(count[:-1] == per) and 1 <= count[-1] <= per
    for j, (a, b) in enumerate(zip(first, last, strict=True)):
        m = (rev >= a) & (rev <= b)
        maxima = np.array([ref["tilt"][rev == r].max() for r in range(a, b + 1)])
        assert tr["max_tilt_rad"][j] == maxima.max() and tr["max_tilt_min_rad"][j] == maxima.min()
        assert tr["max_tilt_mean_rad"][j] == pytest.approx(maxima.mean(), rel=1e-12)
        assert tr["z_o_min_m"][j] == ref["q"][m, 0].min()
        assert tr["measured_z_o_max_m"][j] == ref["mq"][m, 0].max()
        assert tr["duty_thrust"][j] == pytest.approx((ref["active"][m, 5] > 0).mean(), rel=1e-12)
        assert tr["t_s"][j] == pytest.approx(0.5 * (ref["t"][m][0] + ref["t"][m][-1]), rel=1e-14)
    np.testing.assert_allclose(tr["shaft_speed_hz"], OMEGA / (2 * math.pi), rtol=1e-9)
    # the partial revolutions: the first (from sample 0) and the current one
    part = revolution_trends(acc.partial_revolutions(), partial=True)
    np.testing.assert_array_equal(part["revolution"], [rev[0], rev[-1]])
    for j, r in enumerate((rev[0], rev[-1])):
        assert part["max_tilt_rad"][j] == ref["tilt"][rev == r].max()
    img = np.asarray(mpimg.imread(str(plot_revolutions(tr, "folded", tmp_path / "r.png", part))))[..., :3]
    assert 0.01 < float((img.mean(axis=-1) < 0.6).mean()) < 0.5  # drawn, not blank


def _slice_chunk(ch: tuple[Any, ...], a: int, b: int) -> tuple[Any, ...]:
    """Samples ``a:b`` of one synthetic step (rig, loads, state, monitor)."""
    out = []
    for c in ch:
        kw = {k: (v[a:b] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == len(c) else v)
              for k, v in vars(c).items()}
        if "events" in kw:
            kw["events"] = [] if a else kw["events"]
        out.append(type(c)(**kw))
    return tuple(out)


def test_window_is_last_revolutions(run: tuple[ReportAccumulator, dict[str, np.ndarray]]) -> None:
    acc, ref = run
    w = acc.window()
    rev = np.floor(ref["cum"] / (2 * math.pi)).astype(int)
    keep = rev >= rev[-1] - 2
    np.testing.assert_array_equal(w.t_s, ref["t"][keep])
    np.testing.assert_array_equal(w.q, ref["q"][keep])
    np.testing.assert_array_equal(w.pressures_pa, ref["p"][keep])
    assert w.measured_q is not None and w.loads is not None


def test_memory_bounded(reference_design: Design) -> None:
    """The full-resolution window and the statistics stay bounded however long the run."""
    acc = ReportAccumulator(reference_design, keep_revolutions=2, max_revolution_stats=50)
    sizes = []
    for i, ch in enumerate(synthetic_run(120, 216)):
        acc.add(*ch)
        if i >= 10:
            sizes.append(acc.nbytes)
    samples_per_rev = FS_HZ / (OMEGA / (2 * math.pi))
    assert len(acc.window()) <= 2 * samples_per_rev + 216
    assert max(sizes) <= 1.05 * min(sizes[5:]) + 216 * 40 * 8
    assert len(acc.revolutions) == 50
    assert len(acc.trend) <= 2000 and acc.trend.revolutions == acc.summary()["wobble"]["complete_revolutions"]
    rev = np.floor(closed_form(np.arange(120 * 216, dtype=float))["cum"] / (2 * math.pi)).astype(int)
    assert acc.summary()["wobble"]["complete_revolutions"] == len(set(rev.tolist())) - 2  # first, last partial
    first = acc.summary()["first_revolution"]  # kept although its statistics left the last 50
    assert acc.revolutions[0].revolution > rev[0]
    assert first["revolution"] == rev[0] and not first["complete"] and first["samples"] == int((rev == rev[0]).sum())


def test_pngs(run: tuple[ReportAccumulator, dict[str, np.ndarray]], tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    acc, _ = run
    paths = acc.write(tmp_path, run_time_s=1.0)
    assert set(paths) == {"summary", "pressures", "loads", "wobble", "revolutions", "orders"}
    assert json.loads(paths["summary"].read_text())["samples"] == N_CHUNKS * CHUNK
    for name in ("pressures", "loads", "wobble", "revolutions", "orders"):
        img = np.asarray(mpimg.imread(str(paths[name])))[..., :3]
        assert img.shape[0] > 400 and img.shape[1] > 600
        n_colours = colours(img)
        dark = float((img.mean(axis=-1) < 0.6).mean())
        assert n_colours > 100, f"{name}.png has only {n_colours} colours"
        assert 0.01 < dark < 0.5, f"{name}.png: {dark:.1%} of the pixels are drawn"


def test_plot_worker_draws_the_same_files(run: tuple[ReportAccumulator, dict[str, np.ndarray]],
                                          tmp_path: Path) -> None:
    """Half of the plots drawn in a second process: the same PNG files, byte for byte, as all drawn here."""
    acc, _ = run
    here = acc.write(tmp_path / "here", run_time_s=1.0)
    with PlotWorker() as w:
        # every other job goes to the worker, a process of its own
        pids = draw_plots([(str(k), os.getpid, ()) for k in range(4)], w)
        assert [pids[k] == os.getpid() for k in "0123"] == [False, True, False, True], pids
        both = acc.write(tmp_path / "both", run_time_s=1.0, plotter=w)
    assert set(both) == set(here)
    for name in ("pressures", "loads", "wobble", "revolutions"):
        assert both[name].read_bytes() == here[name].read_bytes(), name


def _exit_in_worker(parent_pid: int, path: Path) -> Path:
    if os.getpid() != parent_pid:
        os._exit(3)  # the worker dies (as if killed)
    path.write_text("drawn here")
    return path


def test_plot_worker_that_dies_leaves_its_plots_to_this_process(tmp_path: Path) -> None:
    """A worker that dies mid-plot: its plots are drawn here, and later ones too (no error, no hang)."""
    with PlotWorker() as w:
        jobs = [(n, _exit_in_worker, (os.getpid(), tmp_path / n)) for n in ("a", "b", "c", "d")]
        got = draw_plots(jobs, w)
        assert list(got) == ["a", "b", "c", "d"]
        assert all(p.read_text() == "drawn here" for p in got.values())
        assert w.submit(os.getpid) is None  # gone: the caller draws
        assert draw_plots([("e", os.getpid, ()), ("f", os.getpid, ())], w) == {"e": os.getpid(), "f": os.getpid()}


def test_ctrl_c_while_the_plot_worker_starts_is_not_lost(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C in the moment the worker is being started is this process's KeyboardInterrupt, not lost (SIGINT is
    never ignored here: before, it was for the 1-5 ms of the spawn), and no worker is left behind; the worker itself
    ignores SIGINT from birth: one sent to it as soon as it exists does not stop it."""
    import signal
    from concurrent.futures import ProcessPoolExecutor

    real = ProcessPoolExecutor.submit
    started: list[Any] = []
    dispositions: list[Any] = []

    def submit_with_ctrl_c(self: Any, *a: Any, **k: Any) -> Any:
        f = real(self, *a, **k)  # the worker process is spawned here
        started.extend(getattr(self, "_processes", {}).values())
        dispositions.append(signal.getsignal(signal.SIGINT))
        os.kill(os.getpid(), signal.SIGINT)  # as a Ctrl-C from the terminal, to this process
        time.sleep(0.5)
        return f

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(ProcessPoolExecutor, "submit", submit_with_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        PlotWorker()
    assert dispositions == [before] and signal.getsignal(signal.SIGINT) is before
    def gone(p: Any) -> bool:
        """Killed and reaped. (The executor's own thread may reap it: then this process's waitpid finds no child,
        and ``exitcode`` stays None although the worker is gone: seen once in CI, 1 in ~20 runs on a loaded host.)"""
        if p.exitcode is not None:
            return True
        try:
            os.kill(p.pid, 0)
        except ProcessLookupError:
            return True
        return False

    for p in started:
        p.join(10)
    t_end = time.monotonic() + 10
    while not all(gone(p) for p in started) and time.monotonic() < t_end:
        time.sleep(0.05)
    assert started and all(gone(p) for p in started), [(p, p.exitcode) for p in started]  # killed
    monkeypatch.setattr(ProcessPoolExecutor, "submit", real)
    import sys

    python = os.path.realpath(sys.executable)
    with PlotWorker() as w:
        pid = next(iter(getattr(w._ex, "_processes", {})))
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:  # the shell that starts it, until it is the interpreter
            try:
                if os.path.realpath(f"/proc/{pid}/exe") == python:
                    break
            except OSError:
                pass
            time.sleep(0.001)
        status = Path(f"/proc/{pid}/status").read_text()
        ignored = int(next(ln for ln in status.splitlines() if ln.startswith("SigIgn:")).split()[1], 16)
        assert ignored & (1 << (signal.SIGINT - 1)), status  # from the interpreter's first instruction
        os.kill(pid, signal.SIGINT)  # still in its imports: no KeyboardInterrupt there
        assert w.submit(os.getpid).result(timeout=60) == pid


def test_contact_changes_whatever_the_chunking(reference_design: Design) -> None:
    """First closing and last opening per family, and the lift-off, streamed in chunks of 2000, 400, 80 and 1
    samples: those of the whole run's contact pattern, found on it at once with numpy (a change across two chunks
    included)."""
    n = 2000
    rng = np.random.default_rng(11)
    act = np.zeros((n, len(FAMILIES)), dtype=bool)
    for k in range(len(FAMILIES)):
        for _ in range(int(rng.integers(0, 4))):
            a = int(rng.integers(0, n))
            act[a:a + int(rng.integers(1, 300)), k] = True
    cc = FAMILIES.index("crank_case")
    act[:, cc] = False
    act[:1200, cc] = True  # seated at the start, off for good at sample 1200 (a chunk boundary for 400 and 80)
    act[1500:, FAMILIES.index("tip")] = True  # in contact at the end
    ref = closed_form(np.arange(n, dtype=float))
    cum = np.unwrap(ref["crank"])

    def at(i: int) -> dict[str, float]:
        return {"t_s": ref["t"][i], "revolution": cum[i] / (2 * math.pi), "shaft_speed_hz": OMEGA / (2 * math.pi),
                "z_o_m": ref["q"][i, 0], "F_z_N": ref["loads"][i, 0]}

    want = {}
    for k, fam in enumerate(FAMILIES):
        a = act[:, k]
        on, off = np.flatnonzero(~a[:-1] & a[1:]) + 1, np.flatnonzero(a[:-1] & ~a[1:]) + 1
        want[fam] = {"in_contact_at_start": bool(a[0]), "in_contact_at_end": bool(a[-1]),
                     "first_onset": at(int(on[0])) if on.size else None,
                     "last_release": at(int(off[-1])) if off.size else None}
    for chunk in (2000, 400, 80, 1):
        acc = ReportAccumulator(reference_design, keep_revolutions=1)
        for rig, loads, state, mon in synthetic_run(n // chunk, chunk):
            k0 = round(float(state.t_s[0]) * FS_HZ)
            force = np.where(act[k0:k0 + len(state)], 50.0, 0.0)
            acc.add(rig, loads, dataclasses.replace(state, contact_force_N=force), mon)
        got = acc.contact_changes()
        for fam in FAMILIES:
            for key in ("in_contact_at_start", "in_contact_at_end"):
                assert got[fam][key] == want[fam][key], (chunk, fam, key)
            for key in ("first_onset", "last_release"):
                w = want[fam][key]
                assert (got[fam][key] is None) == (w is None), (chunk, fam, key)
                if w is not None:
                    assert got[fam][key] == {c: pytest.approx(v, rel=1e-12, abs=1e-15) for c, v in w.items()}, \
                        (chunk, fam, key)
        assert acc.lift_off() == got["crank_case"]["last_release"] and acc.lift_off()["t_s"] == ref["t"][1200]


def test_startup_window(reference_design: Design) -> None:
    """startup.png's data: none at a steady speed; for a ramp from rest, the first samples unchanged, until the
    shaft first reaches 95 % of its top speed or the lift-off, whichever is later, plus a quarter of that, and
    never more than ``start_samples``."""
    n, chunk = 2000, 200
    ramp = np.minimum(np.arange(n) / 800.0, 1.0) * OMEGA  # rest -> OMEGA at sample 800; 95 % at sample 760
    cc = FAMILIES.index("crank_case")

    def feed(acc: ReportAccumulator, speed: np.ndarray, lift_at: int | None) -> None:
        for rig, loads, state, mon in synthetic_run(n // chunk, chunk):
            k0 = round(float(state.t_s[0]) * FS_HZ)
            force = np.asarray(state.contact_force_N).copy()
            if lift_at is not None:
                force[:, cc] = np.where(np.arange(k0, k0 + len(state)) < lift_at, 80.0, 0.0)
            om = speed[k0:k0 + len(state)]
            acc.add(dataclasses.replace(rig, omega_rad_s=om), loads,
                    dataclasses.replace(state, omega_rad_s=om, contact_force_N=force), mon)

    steady = ReportAccumulator(reference_design, keep_revolutions=1)
    feed(steady, np.full(n, OMEGA), None)
    assert not steady.is_startup() and steady.startup_window() is None
    ref = closed_form(np.arange(n, dtype=float))
    t = ref["t"]
    for lift_at, end in ((300, 760), (1200, 1200)):  # lift-off before / after the ramp's end
        acc = ReportAccumulator(reference_design, keep_revolutions=1)
        feed(acc, ramp, lift_at)
        w = acc.startup_window()
        assert acc.is_startup() and w is not None
        assert acc.lift_off() is not None and acc.lift_off()["t_s"] == t[lift_at]
        m = int(np.sum(t <= t[end] + 0.25 * (t[end] - t[0])))
        assert len(w["t_s"]) == m, (lift_at, len(w["t_s"]), m)
        np.testing.assert_array_equal(w["t_s"], t[:m])
        np.testing.assert_array_equal(w["omega_rad_s"], ramp[:m])
        np.testing.assert_array_equal(w["q"], ref["q"][:m])
        np.testing.assert_array_equal(w["F_z_N"], ref["loads"][:m, 0])
        assert w["measured_q"] is not None and w["contact_force_N"].shape == (m, len(FAMILIES))
    small = ReportAccumulator(reference_design, keep_revolutions=1, start_samples=500)
    feed(small, ramp, 1200)
    w = small.startup_window()
    assert w is not None and len(w["t_s"]) == 500  # bounded: the first 500 samples only


def test_startup_png_drawn_for_a_start_up_only(reference_design: Design, tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    n, chunk = 2000, 400
    ramp = np.minimum(np.arange(n) / 800.0, 1.0) * OMEGA
    acc = ReportAccumulator(reference_design, keep_revolutions=2)
    for rig, loads, state, mon in synthetic_run(n // chunk, chunk):
        k0 = round(float(state.t_s[0]) * FS_HZ)
        om = ramp[k0:k0 + len(state)]
        acc.add(dataclasses.replace(rig, omega_rad_s=om), loads, dataclasses.replace(state, omega_rad_s=om), mon)
    paths = acc.write(tmp_path, run_time_s=1.0)
    img = np.asarray(mpimg.imread(str(paths["startup"])))[..., :3]
    assert img.shape[0] > 800 and img.shape[1] > 600
    dark = float((img.mean(axis=-1) < 0.6).mean())
    assert colours(img) > 100 and 0.01 < dark < 0.5
    steady = ReportAccumulator(reference_design, keep_revolutions=2)
    for ch in synthetic_run(n // chunk, chunk):
        steady.add(*ch)
    assert "startup" not in steady.write(tmp_path / "steady", run_time_s=1.0)
    assert not (tmp_path / "steady" / "startup.png").exists()


def _hang_in_worker(parent_pid: int, path: Path) -> Path:
    if os.getpid() != parent_pid:
        time.sleep(600)  # the worker is stuck
    path.write_text("drawn here")
    return path


_SLOW_IMPORTS = """
import contextlib, os, sys, time
from pathlib import Path
import orbiter_ros.report as report

lock = Path(sys.argv[1])

def slow_pyplot():  # as matplotlib building its font cache: a lock file, removed on the way out
    lock.write_text("held")
    try:
        time.sleep(60)
    finally:
        lock.unlink()

report._pyplot = slow_pyplot
report._plot_worker_init()
print("imports done")
"""


def test_a_plot_worker_stopped_in_its_imports_exits_cleanly(tmp_path: Path) -> None:
    """SIGTERM (what :meth:`PlotWorker.close` sends a worker given no plot) while the worker imports: the imports
    unwind, their ``finally`` blocks run (matplotlib's lock file of its font cache goes with them: left behind,
    every later matplotlib import here would wait for it and fail), and the worker exits 0. Killed outright, the
    lock would stay and the exit code be -15."""
    import signal
    import subprocess
    import sys

    lock = tmp_path / "fontlist.json.matplotlib-lock"
    p = subprocess.Popen([sys.executable, "-c", _SLOW_IMPORTS, str(lock)], stdout=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 60
    while not lock.exists() and time.monotonic() < t_end and p.poll() is None:
        time.sleep(0.01)
    assert lock.exists(), p.poll()
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 0 and not lock.exists() and "imports done" not in out, (p.returncode, out)


def test_orbiter_plot_worker_0_draws_every_plot_here(monkeypatch: pytest.MonkeyPatch) -> None:
    """``ORBITER_PLOT_WORKER=0`` (a busy machine; this test suite, on every core): no second process."""
    monkeypatch.setenv(PLOT_WORKER_ENV, "0")
    assert PlotWorker.start() is None
    monkeypatch.setenv(PLOT_WORKER_ENV, "1")
    w = PlotWorker.start()
    assert w is not None
    with w:
        assert w.submit(os.getpid).result(timeout=60) != os.getpid()


def test_a_command_that_fails_at_once_does_not_wait_for_the_plot_worker(tmp_path: Path) -> None:
    """``orbiter replay`` with a bad option starts its plot worker first (its imports overlap the replay's): on the
    error the worker is stopped where it is, not left to finish its ~1-1.5 s of imports (the error took 1.9 s, now
    0.5 s). Seen from outside: with a fresh matplotlib config folder, the worker never got as far as writing its
    font cache, and it left no lock behind; a later import of pyplot there works."""
    import subprocess
    import sys

    mpl = tmp_path / "mplconfig"
    mpl.mkdir()
    env = {**os.environ, "MPLCONFIGDIR": str(mpl), PLOT_WORKER_ENV: "1"}
    r = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", "--rrd-every", "0", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == "orbiter replay: error: --rrd-every must be >= 1, got 0", r
    assert not list(mpl.iterdir()), list(mpl.iterdir())  # no font cache (the imports were cut), no lock file
    r = subprocess.run([sys.executable, "-c", "import matplotlib; matplotlib.use('Agg'); "
                        "import matplotlib.pyplot"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr


@pytest.mark.timeout(180)
def test_plot_worker_that_hangs_is_killed_and_its_plots_drawn_here(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A worker that does not answer within PLOT_TIMEOUT_S: killed, its plots (the one it had and the ones queued
    behind it) drawn here; no hang, no error."""
    import orbiter_ros.report as report

    monkeypatch.setattr(report, "PLOT_TIMEOUT_S", 3.0)
    with PlotWorker() as w:
        f = w.submit(os.getpid)
        assert f is not None
        pid = f.result(timeout=60)
        jobs = [(n, _hang_in_worker, (os.getpid(), tmp_path / n)) for n in ("a", "b", "c", "d", "e")]
        got = draw_plots(jobs, w)
        assert list(got) == ["a", "b", "c", "d", "e"] and all(p.read_text() == "drawn here" for p in got.values())
        assert w.submit(os.getpid) is None
    stat = Path(f"/proc/{pid}/stat")

    def gone() -> bool:  # exited, or a zombie (SIGKILL takes effect when the process next runs)
        try:
            return stat.read_text().split(") ")[1][0] in "ZX"
        except (FileNotFoundError, ProcessLookupError):
            return True

    t_end = time.monotonic() + 30
    while not gone() and time.monotonic() < t_end:
        time.sleep(0.05)
    assert gone(), "the stuck worker is still alive"


def test_sweep_names() -> None:
    """Folder names of swept fields: the last part, or as many last parts as tell the fields apart (indices as
    digits)."""
    from orbiter_ros.report import sweep_names

    assert sweep_names(["contacts.crank_case.clearance_m"]) == ["clearance_m"]
    assert sweep_names(["seals[0].stiffness_N_per_m2"]) == ["stiffness_N_per_m2"]
    assert sweep_names(["contacts.crank_case.clearance_m", "contacts.thrust.clearance_m", "solver.scheme"]) == [
        "crank_case.clearance_m", "thrust.clearance_m", "scheme"]
    assert sweep_names(["seals[0].stiffness_N_per_m2", "seals[1].stiffness_N_per_m2"]) == [
        "seals0.stiffness_N_per_m2", "seals1.stiffness_N_per_m2"]
    assert sweep_names(["a.x", "b.a.x"]) == ["a.x", "b.a.x"]  # one path the other's tail: the whole paths


def test_runs_png_of_a_sweep_and_of_words() -> None:
    """runs.png: numeric swept values plot against the value (figure 3.6 in high whatever the runs), a failed run a
    gap, two bags two lines; words (a scheme) fall back to the bars (0.45 in per run + 1.8)."""
    import tempfile

    import matplotlib.image as mpimg

    from orbiter_ros.report import plot_runs

    def row(bag: str, v: str, tilt: float | None) -> dict[str, object]:
        r: dict[str, object] = {"bag": bag, "run": f"x={v}", "f.x_m": v}
        if tilt is None:
            return {**r, "error": "failed"}
        return {**r, "samples": 10, "max_tilt_rad": tilt, "z_o_min_m": -tilt * 0.01, "z_o_max_m": 0.0,
                "rms_z_o_m": 1e-6, "rms_theta_x_rad": 1e-5, "rms_theta_y_rad": 2e-5, "duty_tip": 0.8,
                "duty_thrust": 0.2, "lift_off_t_s": 0.2, "lift_off_measured_t_s": 0.21}

    rows = [row("a", "40e-6", 3e-4), row("a", "60e-6", None), row("a", "80e-6", 5e-4), row("b", "40e-6", 4e-4),
            row("b", "80e-6", 6e-4)]
    with tempfile.TemporaryDirectory() as tmp:
        sweep = mpimg.imread(str(plot_runs(rows, Path(tmp) / "s.png", "f.x_m")))
        words = [{**r, "f.x_m": w} for r, w in zip(rows, ("stabilised", "paper", "a", "b", "c"), strict=True)]
        bars = mpimg.imread(str(plot_runs(words, Path(tmp) / "w.png", ["f.x_m"])))
        # a grid whose first field is words: against the numeric one, a line per word
        grid = [{**r, "s.scheme": w} for r, w in zip(rows, ("paper", "paper", "paper", "stabilised", "stabilised"),
                                                      strict=True)]
        by_number = mpimg.imread(str(plot_runs(grid, Path(tmp) / "g.png", ["s.scheme", "f.x_m"])))
    assert by_number.shape[:2] == sweep.shape[:2] == (round(3.6 * 110), round((3.3 * 6 + 1.0) * 110))
    assert abs(sweep.shape[0] - 3.6 * 110) <= 1  # pixels: the figure's inches at 110 dpi, rounded down
    assert abs(bars.shape[0] - (0.45 * 5 + 1.8) * 110) <= 1
    for img in (sweep, bars, by_number):
        dark = float((np.asarray(img)[..., :3].mean(axis=-1) < 0.6).mean())
        assert 0.005 < dark < 0.6


def test_summary_orders_against_the_closed_form(run: tuple[ReportAccumulator, dict[str, np.ndarray]]) -> None:
    """The wobble by crank order of the synthetic run, whose signals are trigonometric in the crank angle: z_o
    3 µm sin θ, the tilt TILT_A (1 + 0.3 cos 2θ) at θ + 0.5 (orders 1 and 3), the probes that plus 0.1 µm sin 5θ,
    2 mrad... (see closed_form), the forcing F_z 2 kN + 0.5 kN cos θ, M_x 10 N m sin θ, M_y 10 N m cos 2θ: every
    order's amplitude and phase, model, measured and forcing."""
    from test_rerun import TILT_A

    acc, _ = run
    od = acc.summary()["orders"]
    e = np.exp
    hp = math.pi / 2
    model = {"z_o_m": {1: 3e-6 * e(-1j * hp)},
             "theta_x_rad": {1: TILT_A * (e(0.5j) + 0.15 * e(-0.5j)), 3: 0.15 * TILT_A * e(0.5j)},
             "theta_y_rad": {1: TILT_A * (e(1j * (0.5 - hp)) - 0.15 * e(1j * (-0.5 - hp))),
                             3: 0.15 * TILT_A * e(1j * (0.5 - hp))}}
    extra = {"z_o_m": {5: 1e-7 * e(-1j * hp)}, "theta_x_rad": {3: 2e-6}, "theta_y_rad": {2: 2e-6 * e(1j * hp)}}
    forcing = {"F_z_N": {1: 500.0}, "M_x_Nm": {1: 10 * e(-1j * hp)}, "M_y_Nm": {2: 10.0}}
    assert od["orders"] == list(range(1, min(12, od["samples_per_revolution"] // 2) + 1))
    for src, want in (("model", model), ("measured", {c: {k: model[c].get(k, 0) + extra[c].get(k, 0)
                                                          for k in {*model[c], *extra[c]}} for c in model}),
                      ("loads", forcing)):
        for c, by_order in want.items():
            got = np.asarray(od[src][c]["amplitude"]) * np.exp(1j * np.asarray(od[src][c]["phase_rad"]))
            ref = np.array([by_order.get(k, 0) for k in od["orders"]], dtype=complex)
            scale = float(np.abs(ref).max())
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * scale, err_msg=f"{src} {c}")
