"""``orbiter replay`` end to end: the CLI on a bundled bag, and every output read back independently.

The results bag is read with ``rosbags``' deserialiser, the recording with ``rerun.chunk.RrdReader``;
``summary.json`` is recomputed from the results bag (and the model-vs-measured error from the raw
probe readings of the input bag, by an independent 3x3 solve per sample); the PNGs are checked to
carry a plot. Also: the default bag, ``--out`` protection, bounded memory of the streaming loop,
and the block-written results bag being byte-identical to rosbags' per-message writer.
"""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from imgutil import colours
from rosutil import numeric, read_topics, stamp
from test_rerun import column, read_rrd, synthetic_run, times

from orbiter_ros import outputs
from orbiter_ros.model.design import Design
from orbiter_ros.records import FAMILIES
from orbiter_ros.report import PLOT_WORKER_ENV

ROOT = Path(__file__).resolve().parent.parent
BAG = ROOT / "bags" / "steady-high-load-a"
PER_SAMPLE = (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC)


def orbiter(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None
            ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orbiter_ros", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd, env=env)


class Run:
    """One ``orbiter replay`` output directory, read back."""

    def __init__(self, out: Path, bag: Path) -> None:
        self.out = out
        self.summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
        self.topics = read_topics(out / "results")
        self.rig = read_topics(bag)

    def stamps(self, topic: str) -> np.ndarray:
        return np.array([stamp(m) for _, m in self.topics[topic]], dtype=np.int64)

    def values(self, topic: str, field: str) -> np.ndarray:
        return np.array([np.asarray(getattr(m, field), dtype=float) for _, m in self.topics[topic]])

    def channel(self, topic: str, field: str, name: str) -> np.ndarray:
        names = list(self.topics[topic][0][1].name)
        return self.values(topic, field)[:, names.index(name)]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    out = tmp_path_factory.mktemp("replay") / "run"
    # as a user runs it: half of the plots in the plot worker (the suite turns it off elsewhere: conftest.py)
    r = orbiter("replay", str(BAG), "--out", str(out), "--quiet", env={**os.environ, PLOT_WORKER_ENV: "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "real time" in r.stdout and "streaming loop" in r.stdout
    return Run(out, BAG)


# ------------------------------------------------------------------------------------------------
# results/
# ------------------------------------------------------------------------------------------------
def test_results_bag_topics_one_message_per_sample(run: Run) -> None:
    meta = (run.out / "results" / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in meta
    assert list((run.out / "results").glob("*.mcap"))
    assert set(run.topics) == {*PER_SAMPLE, outputs.EVENTS_TOPIC}
    rig_stamps = np.array([stamp(m) for _, m in run.rig["/rig/crank"]], dtype=np.int64)
    assert run.summary["samples"] == rig_stamps.size == 2161
    for topic in PER_SAMPLE:
        st = run.stamps(topic)
        assert np.array_equal(st, rig_stamps), topic  # one message per input sample, its stamp
        assert np.array_equal([t for t, _ in run.topics[topic]], rig_stamps), topic  # log time = stamp
        assert all(m.header.frame_id == outputs.ORBITER_FRAME for _, m in run.topics[topic])
    assert list(run.topics[outputs.STATE_TOPIC][0][1].name) == list(outputs.STATE_CHANNELS)
    assert list(run.topics[outputs.CONTACT_TOPIC][0][1].name) == list(FAMILIES)
    assert list(run.topics[outputs.WOBBLE_TOPIC][0][1].name) == list(outputs.wobble_names(True))
    assert all(np.isfinite(numeric(m)).all() for t in PER_SAMPLE for _, m in run.topics[t])


def test_results_bag_consistent_with_input(run: Run) -> None:
    """State carries the input crank; wobble is the state's tilt; the measured motion is the probes'."""
    crank = np.array([m.position[0] for _, m in run.rig["/rig/crank"]])
    omega = np.array([m.velocity[0] for _, m in run.rig["/rig/crank"]])
    pos, vel = run.values(outputs.STATE_TOPIC, "position"), run.values(outputs.STATE_TOPIC, "velocity")
    np.testing.assert_array_equal(pos[:, 3], crank)
    np.testing.assert_array_equal(vel[:, 3], omega)
    q = pos[:, :3]
    np.testing.assert_array_equal(run.channel(outputs.WOBBLE_TOPIC, "position", "z_o_m"), q[:, 0])
    np.testing.assert_allclose(run.channel(outputs.WOBBLE_TOPIC, "position", "tilt_rad"), np.hypot(q[:, 1], q[:, 2]),
                               rtol=1e-12, atol=0)
    # the highest baseplate point: direction atan2(θx, −θy) (a point (x, y) rises by y θx − x θy)
    d = run.channel(outputs.WOBBLE_TOPIC, "position", "tilt_direction_rad")
    np.testing.assert_allclose(np.cos(d), np.cos(np.arctan2(q[:, 1], -q[:, 2])), atol=1e-12)
    meas = independent_measured_q(run)
    got = np.column_stack([run.channel(outputs.WOBBLE_TOPIC, "position", f"measured_{c}")
                           for c in ("z_o_m", "theta_x_rad", "theta_y_rad")])
    np.testing.assert_allclose(got[:, 0], meas[:, 0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(got[:, 1:], meas[:, 1:], rtol=0, atol=1e-11)
    err = np.column_stack([run.channel(outputs.WOBBLE_TOPIC, "position", f"error_{c}")
                           for c in ("z_o_m", "theta_x_rad", "theta_y_rad")])
    np.testing.assert_allclose(err, q - got, rtol=0, atol=1e-18)
    force = run.values(outputs.CONTACT_TOPIC, "effort")
    assert (force >= 0).all() and force.max() > 0


def independent_measured_q(run: Run) -> np.ndarray:
    """``(z_o, θx, θy)`` from the raw probe readings: ``d_i = z_o + y_i θx − x_i θy`` solved per sample.

    ``(x_i, y_i)`` = probe position minus the orbit centre ``r_o (cos ψ, sin ψ)``, ``ψ = φ_ie − π/2 − θ``.
    """
    import yaml

    cfg = yaml.safe_load((ROOT / "config" / "reference_compressor.yaml").read_text())
    from orbiter_ros.model.design import load_design

    w = load_design().wrap
    P = {p["name"]: (p["x_m"], p["y_m"]) for p in cfg["instrumentation"]["probes"]}
    names = list(run.rig["/rig/probes"][0][1].name)
    xy = np.array([P[n] for n in names])
    d = np.array([m.position for _, m in run.rig["/rig/probes"]], dtype=float)
    th = np.array([m.position[0] for _, m in run.rig["/rig/crank"]])
    psi = w.phi_ie_rad - math.pi / 2 - th
    out = np.empty((len(th), 3))
    for k in range(len(th)):
        x = xy[:, 0] - w.r_o_m * math.cos(psi[k])
        y = xy[:, 1] - w.r_o_m * math.sin(psi[k])
        out[k] = np.linalg.solve(np.column_stack([np.ones(3), y, -x]), d[k])
    return out


# ------------------------------------------------------------------------------------------------
# recording.rrd
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rrd(run: Run) -> dict[str, list[Any]]:
    return read_rrd(run.out / "recording.rrd")


def test_rrd_entity_paths_and_timelines(run: Run, rrd: dict[str, list[Any]]) -> None:
    from orbiter_ros.adapters.rerun_log import entity_paths

    expected = {"/" + p for p in entity_paths(measured=True, probes=True)}
    expected |= {"/model/tilt_trajectory", "/model/tilt_trajectory/current", "/measured/tilt_trajectory",
                 "/measured/tilt_trajectory/current", "/contact/events", "/scene/fixed_scroll",
                 "/scene/orbiting_scroll", "/scene/scale", "/scene/orbiting_scroll/contacts/tip"}
    missing = expected - set(rrd)
    assert not missing, f"missing entities {sorted(missing)}"
    st = run.stamps(outputs.STATE_TOPIC)
    b = rrd["/model/wobble/z_o_um"]
    assert np.array_equal(times(b, "time"), st)
    crank = run.values(outputs.STATE_TOPIC, "position")[:, 3]
    cum = np.unwrap(crank)  # starts at the first sample's angle, as the recording's crank timeline
    assert np.array_equal(times(b, "crank"), np.floor(np.degrees(cum)).astype(np.int64))


def test_rrd_every_n(tmp_path: Path) -> None:
    """``--rrd-every 4``: the recording holds every 4th sample (run-wide index) of the results bag's values, with
    their stamps; the contact events stay complete; the results bag keeps every sample."""
    out = tmp_path / "every"
    r = orbiter("replay", str(BAG), "--out", str(out), "--quiet", "--max-samples", "600", "--rrd-every", "4")
    assert r.returncode == 0, r.stderr[-3000:]
    run = Run(out, BAG)
    rrd = read_rrd(out / "recording.rrd")
    z = run.values(outputs.STATE_TOPIC, "position")[:, 0]
    assert len(z) == 600
    got = column(rrd["/model/wobble/z_o_um"], "Scalars:scalars")[:, 0]
    np.testing.assert_array_equal(got, z[::4] * 1e6)
    np.testing.assert_array_equal(times(rrd["/model/wobble/z_o_um"], "time"), run.stamps(outputs.STATE_TOPIC)[::4])
    n_status = sum(len(m.status) for _, m in run.topics[outputs.EVENTS_TOPIC])
    assert len(column(rrd["/contact/events"], "TextLog:text")) == n_status > 0
    bad = orbiter("replay", str(BAG), "--out", str(tmp_path / "bad"), "--quiet", "--rrd-every", "0")
    assert bad.returncode != 0 and "--rrd-every must be >= 1" in bad.stderr and "Traceback" not in bad.stderr


def test_rrd_values_equal_results_bag(run: Run, rrd: dict[str, list[Any]]) -> None:
    def sc(entity: str) -> np.ndarray:
        v = column(rrd[entity], "Scalars:scalars")
        return v[:, 0] if v.shape[1] == 1 else v

    # the recording in display units (µm, mrad, bar), the results bag in SI
    pos = run.values(outputs.STATE_TOPIC, "position")
    for k, (name, si, unit) in enumerate((("z_o_um", "z_o_m", 1e6), ("theta_x_mrad", "theta_x_rad", 1e3),
                                          ("theta_y_mrad", "theta_y_rad", 1e3))):
        np.testing.assert_array_equal(sc(f"/model/wobble/{name}"), pos[:, k] * unit)
        np.testing.assert_array_equal(sc(f"/measured/wobble/{name}"),
                                      run.channel(outputs.WOBBLE_TOPIC, "position", f"measured_{si}") * unit)
    np.testing.assert_array_equal(sc("/model/wobble/tilt_mrad"),
                                  run.channel(outputs.WOBBLE_TOPIC, "position", "tilt_rad") * 1e3)
    np.testing.assert_array_equal(sc("/error/q"), np.column_stack(
        [run.channel(outputs.WOBBLE_TOPIC, "position", f"error_{c}") for c in ("z_o_m", "theta_x_rad", "theta_y_rad")])
        * np.array([1e6, 1e3, 1e3]))
    np.testing.assert_array_equal(sc("/contact/force"), run.values(outputs.CONTACT_TOPIC, "effort"))
    np.testing.assert_array_equal(sc("/contact/min_gap_um"), run.values(outputs.CONTACT_TOPIC, "position") * 1e6)
    wrench = np.array([numeric(m) for _, m in run.topics[outputs.LOADS_TOPIC]])
    np.testing.assert_array_equal(sc("/loads/Fz_N"), wrench[:, 2])
    np.testing.assert_array_equal(sc("/loads/Mx_Nm"), wrench[:, 3])
    np.testing.assert_array_equal(sc("/loads/My_Nm"), wrench[:, 4])
    rig_p = np.array([m.position for _, m in run.rig["/rig/pressures"]], dtype=float)
    np.testing.assert_array_equal(sc("/pressures_bar"), rig_p * 1e-5)
    rig_d = np.array([m.position for _, m in run.rig["/rig/probes"]], dtype=float)
    np.testing.assert_array_equal(sc("/measured/probes_um"), rig_d * 1e6)
    # one text line per contact episode of the results bag's event statuses
    n_status = sum(len(m.status) for _, m in run.topics[outputs.EVENTS_TOPIC])
    assert len(column(rrd["/contact/events"], "TextLog:text")) == n_status > 0


# ------------------------------------------------------------------------------------------------
# summary.json
# ------------------------------------------------------------------------------------------------
def test_summary_keys(run: Run) -> None:
    s = run.summary
    for k in ("design_frequencies_hz", "wobble", "contacts", "model_vs_measured", "run_time_s", "realtime_factor",
              "stream_realtime_factor", "timings", "revolutions", "samples", "duration_s"):
        assert k in s, k
    for k in ("max_tilt_rad", "z_o_min_m", "z_o_max_m", "complete_revolutions", "revolution_max_tilt_rad",
              "revolution_axial_range_m"):
        assert k in s["wobble"], k
    for r in s["revolutions"]:
        assert {"max_tilt_rad", "tilt_direction_at_max_rad", "axial_range_m", "contact_duty"} <= set(r)
    assert set(s["contacts"]) == set(FAMILIES)
    for c in s["contacts"].values():
        assert {"duty", "events", "peak_force_N"} <= set(c)
    for c in ("z_o_m", "theta_x_rad", "theta_y_rad"):
        assert {"rms", "max_abs"} <= set(s["model_vs_measured"][c])
    tm = s["timings"]
    # the replay thread's parts of the loop and the pipeline thread's time are all reported (values: bench/)
    assert {"read_s", "wait_s", "pipeline_main_s", "results_bag_s", "rerun_s", "report_s", "pipeline_s",
            "stream_s"} <= set(tm)
    assert 0 < tm["setup_s"] + tm["stream_s"] + tm["plots_s"] <= tm["total_s"] == s["run_time_s"]
    assert s["realtime_factor"] == pytest.approx(s["duration_s"] / s["run_time_s"], rel=1e-12)
    assert s["stream_realtime_factor"] == pytest.approx(s["duration_s"] / tm["stream_s"], rel=1e-12)
    assert s["duration_s"] == pytest.approx(2161 / 1080.0, rel=1e-9)
    assert not s["interrupted"]


def test_summary_design_frequencies(run: Run, reference_design: Design) -> None:
    """sqrt of the eigenvalues of M⁻¹K (a general eigen-solve, not the symmetric one modes() uses)."""
    from orbiter_ros.model.eom import mass_matrix, stiffness_matrix

    lam = np.linalg.eigvals(np.linalg.solve(mass_matrix(reference_design), stiffness_matrix(reference_design)))
    f = np.sort(np.sqrt(lam.real)) / (2 * math.pi)
    np.testing.assert_allclose(run.summary["design_frequencies_hz"], f, rtol=1e-9)


def test_summary_recomputed_from_results_bag(run: Run) -> None:
    s = run.summary
    pos = run.values(outputs.STATE_TOPIC, "position")
    q, crank = pos[:, :3], pos[:, 3]
    tilt = np.hypot(q[:, 1], q[:, 2])
    assert s["wobble"]["max_tilt_rad"] == pytest.approx(tilt.max(), rel=1e-12)
    assert s["wobble"]["z_o_min_m"] == q[:, 0].min() and s["wobble"]["z_o_max_m"] == q[:, 0].max()
    force = run.values(outputs.CONTACT_TOPIC, "effort")
    active = force > 1e-3  # loaded contact: the monitor's event criterion
    events: dict[str, int] = {}
    for _, m in run.topics[outputs.EVENTS_TOPIC]:
        for st in m.status:
            events[st.name.rsplit("/", 1)[-1]] = events.get(st.name.rsplit("/", 1)[-1], 0) + 1
    for f, fam in enumerate(FAMILIES):
        c = s["contacts"][fam]
        assert c["duty"] == pytest.approx(active[:, f].mean(), rel=1e-12, abs=0), fam
        assert c["peak_force_N"] == force[:, f].max(), fam
        assert c["events"] == events.get(fam, 0), fam
    # model vs measured: from the independent probe reconstruction
    err = q - independent_measured_q(run)
    for k, c in enumerate(("z_o_m", "theta_x_rad", "theta_y_rad")):
        mvm = s["model_vs_measured"][c]
        assert mvm["rms"] == pytest.approx(np.sqrt(np.mean(err[:, k] ** 2)), rel=1e-6)
        assert mvm["max_abs"] == pytest.approx(np.abs(err[:, k]).max(), rel=1e-6)
    # per revolution: revolution n holds the samples with 2πn <= unwrapped crank < 2π(n+1)
    st = run.stamps(outputs.STATE_TOPIC)
    t_s = (st - st[0]) * 1e-9
    rev = np.floor(np.unwrap(crank) / (2 * math.pi)).astype(int)
    revs = np.unique(rev)
    assert s["wobble"]["complete_revolutions"] == len(revs) - 2  # the first and the running one are partial
    by_rev = {r["revolution"]: r for r in s["revolutions"]}
    assert set(by_rev) == set(revs.tolist())
    maxima, ranges = [], []
    for n in revs:
        m = rev == n
        r = by_rev[int(n)]
        i = int(np.flatnonzero(m)[np.argmax(tilt[m])])
        assert r["samples"] == m.sum()
        assert r["complete"] == (n not in (revs[0], revs[-1]))
        assert r["max_tilt_rad"] == pytest.approx(tilt[i], rel=1e-12)
        assert math.cos(r["tilt_direction_at_max_rad"]) == pytest.approx(math.cos(math.atan2(q[i, 1], -q[i, 2])),
                                                                         abs=1e-12)
        assert r["axial_range_m"] == pytest.approx(np.ptp(q[m, 0]), rel=1e-12, abs=1e-18)
        cum, ts = np.unwrap(crank)[m], t_s[m]
        if m.sum() > 1:  # the mean shaft speed: crank angle swept / time, first to last sample
            assert r["shaft_speed_hz"] == pytest.approx((cum[-1] - cum[0]) / (ts[-1] - ts[0]) / (2 * math.pi),
                                                        rel=1e-9)
        if r["complete"]:
            maxima.append(tilt[i])
            ranges.append(np.ptp(q[m, 0]))
    assert s["wobble"]["revolution_max_tilt_rad"]["mean"] == pytest.approx(np.mean(maxima), rel=1e-12)
    assert s["wobble"]["revolution_axial_range_m"]["max"] == pytest.approx(np.max(ranges), rel=1e-12)


def _orders_by_trapezoid(cum: np.ndarray, x: np.ndarray, revs: range, max_order: int) -> np.ndarray:
    """The mean over ``revs`` of ``(1/pi) int x e^{-ik theta} d theta``, k = 1..max_order, over one revolution from
    revolution n's first sample: numpy's trapezoid over the samples and the window's end, interpolated (np.interp)."""
    out = []
    for n in revs:
        i0 = int(np.searchsorted(cum, 2 * math.pi * n))  # the first sample at or past 2 pi n
        lo = cum[i0]
        hi = lo + 2 * math.pi
        m = (cum >= lo) & (cum < hi)
        th = np.concatenate([cum[m], [hi]])
        xv = np.concatenate([x[m], [np.interp(hi, cum, x)]])
        out.append([np.trapezoid(xv * np.exp(-1j * k * th), th) / math.pi for k in range(1, max_order + 1)])
    return np.mean(np.array(out), axis=0)


def test_rrd_orders_bars_end_at_the_summary(run: Run, rrd: dict[str, list[Any]]) -> None:
    """The recording's wobble by crank order (``model/orders``, ``measured/orders``): a row per whole revolution of
    the results bag's crank angles, at the state sample one revolution after the revolution's first; the last row
    is summary.json's ``orders`` (the same last 50 revolutions): ``z_o``'s amplitudes (µm) and the largest tilt of
    each order (mrad), here the maximum of ``|θ|`` over 200 000 phases of the summary's ``θx``, ``θy`` orders."""
    from test_rerun import bars

    od = run.summary["orders"]
    st = run.stamps(outputs.STATE_TOPIC)
    cum = np.unwrap(run.values(outputs.STATE_TOPIC, "position")[:, 3])
    tol = 1e-9 * 2 * math.pi
    done = []
    n0 = int(np.floor(cum[0] / (2 * math.pi)))
    on_boundary = abs(cum[0] - 2 * math.pi * n0) <= 1e-12  # the run's first revolution is whole only from its start
    for n in range(n0 if on_boundary else n0 + 1, int(cum[-1] / (2 * math.pi)) + 1):
        i0 = int(np.searchsorted(cum, 2 * math.pi * n))  # the revolution's first sample
        if i0 < len(cum) and cum[-1] >= cum[i0] + 2 * math.pi - tol:
            done.append(int(np.flatnonzero(cum >= cum[i0] + 2 * math.pi - tol)[0]))
    assert len(done) > 100
    ph = np.exp(1j * np.linspace(0.0, 2 * math.pi, 200_000, endpoint=False))[None, :]
    for src in ("model", "measured"):
        c = {name: np.asarray(od[src][name]["amplitude"]) * np.exp(1j * np.asarray(od[src][name]["phase_rad"]))
             for name in ("z_o_m", "theta_x_rad", "theta_y_rad")}
        tilt = np.sqrt(np.real(c["theta_x_rad"][:, None] * ph) ** 2 +
                       np.real(c["theta_y_rad"][:, None] * ph) ** 2).max(axis=1)
        for entity, want in (("z_o_um", np.abs(c["z_o_m"]) * 1e6), ("tilt_mrad", tilt * 1e3)):
            rows, stamps, _ = bars(rrd[f"/{src}/orders/{entity}"])
            assert np.array_equal(stamps, st[done]), f"{src} {entity}: a row per whole revolution, where it ends"
            np.testing.assert_allclose(rows[-1], want, rtol=1e-8, err_msg=f"{src} {entity}")


def test_summary_orders_recomputed_from_results_bag(run: Run) -> None:
    """summary.json's wobble by crank order: model (the results bag's states), measured (the probes, solved
    independently) and the forcing functions (the results bag's loads) over the same revolutions, against numpy's
    trapezoid; the bag's 18 samples per revolution, one
    on each revolution's start, make it the DFT too (numpy's FFT of each revolution's samples)."""
    od = run.summary["orders"]
    assert od["orders"] == list(range(1, 10)) and od["samples_per_revolution"] == 18  # Nyquist: 18 / 2
    revs = range(od["first_revolution"], od["last_revolution"] + 1)
    assert od["revolutions"] == len(revs) == 50
    pos = run.values(outputs.STATE_TOPIC, "position")
    cum = np.unwrap(pos[:, 3])
    w = [m.wrench for _, m in run.topics[outputs.LOADS_TOPIC]]  # the forcing functions: F_z, M_x, M_y
    loads = np.array([[x.force.z, x.torque.x, x.torque.y] for x in w])
    for src, q, names in (("model", pos[:, :3], ("z_o_m", "theta_x_rad", "theta_y_rad")),
                          ("measured", independent_measured_q(run), ("z_o_m", "theta_x_rad", "theta_y_rad")),
                          ("loads", loads, ("F_z_N", "M_x_Nm", "M_y_Nm"))):
        for j, name in enumerate(names):
            want = _orders_by_trapezoid(cum, q[:, j], revs, 9)
            got = np.asarray(od[src][name]["amplitude"]) * np.exp(1j * np.asarray(od[src][name]["phase_rad"]))
            scale = float(np.abs(want).max())
            tol = 1e-9 if src == "model" else 1e-6  # the probes' solve here and in the replay differ at ~1e-12 m
            np.testing.assert_allclose(got, want, rtol=0, atol=tol * scale, err_msg=f"{src} {name}")
            # the DFT of the revolution's 18 samples plus the trapezoid's end term (x(2 pi) - x(0)) / 18 (the motion
            # is not exactly periodic), phase from its first sample's angle
            dft = []
            for n in revs:
                i0 = int(np.searchsorted(cum, 2 * math.pi * n))
                k = np.arange(1, 10)
                dft.append((np.fft.rfft(q[i0:i0 + 18, j])[1:10] * 2 / 18 + (q[i0 + 18, j] - q[i0, j]) / 18)
                           * np.exp(-1j * k * cum[i0]))
            # (the samples are even to the stamps' ns rounding, ~1e-7 rad of crank: the step in F_z at the
            # discharge feels it at ~2e-5)
            np.testing.assert_allclose(got, np.mean(dft, axis=0), rtol=0, atol=5e-5 * scale,
                                       err_msg=f"{src} {name} (DFT)")


def test_report_from_the_results_bag_is_the_replays(run: Run, tmp_path: Path) -> None:
    """report_from_results (what ``orbiter suite`` writes into report/) on the replay's own results bag: the
    replay's summary, bit for bit (the same accumulator over the same numbers, the bag's chunks or not)."""
    from orbiter_ros.model.design import load_design
    from orbiter_ros.replay import report_from_results

    rep = report_from_results(run.out / "results", BAG, load_design(), tmp_path / "rep", chunk_samples=700)
    for key in ("samples", "data_duration_s", "design_frequencies_hz", "wobble", "contacts", "contact_changes",
                "lift_off", "measured_crank_case", "model_vs_measured", "revolutions", "first_revolution", "orders"):
        assert rep[key] == run.summary[key], key
    assert rep["samples_in_bag"] == run.summary["samples_in_bag"]
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == sorted(
        ["summary.json", "pressures.png", "loads.png", "wobble.png", "revolutions.png", "orders.png"])


def test_report_from_results_refuses_the_results_of_another_bag(run: Run, tmp_path: Path) -> None:
    """Another bag's results are refused, naming the first sample that differs: the start-up bag has the same
    stamps (both synthetic bags start at one epoch, 1080 Hz) but its crank angles differ from the second sample on;
    results cut short (a replay of the first 300 samples) give the report of those samples."""
    from orbiter_ros.errors import InputDataError
    from orbiter_ros.model.design import load_design
    from orbiter_ros.replay import report_from_results

    other = ROOT / "bags" / "startup"
    with pytest.raises(InputDataError, match=r"sample 1 has crank angle .* rad where the rig bag .*startup has .* rad"):
        report_from_results(run.out / "results", other, load_design(), tmp_path / "x")
    short = orbiter("replay", str(BAG), "--out", str(tmp_path / "short"), "--max-samples", "300", "--quiet",
                    "--no-rrd")
    assert short.returncode == 0, short.stderr
    rep = report_from_results(tmp_path / "short" / "results", BAG, load_design(), tmp_path / "r300")
    want = json.loads((tmp_path / "short" / "summary.json").read_text())
    assert rep["samples"] == 300 and rep["samples_in_bag"] == 2161
    for key in ("wobble", "contacts", "model_vs_measured", "orders"):
        assert rep[key] == want[key], key


def test_a_results_bag_given_for_a_rig_bag_is_named_as_one(run: Run, tmp_path: Path) -> None:
    """A replay's results bag given where a rig bag goes (replay, bag-info, suite), or first and second swapped in
    ``orbiter report``: one line that says what it is and what to give instead (before: only the missing rig
    topics), exit 2, nothing written."""
    res = str(run.out / "results")
    cases = {("replay", res, "--out", str(tmp_path / "r"), "--quiet"): "it is a results bag",
             ("bag-info", res): "it is a results bag",
             ("suite", res, "--out", str(tmp_path / "s")): "it is a results bag",
             ("report", str(BAG), res, "--out", str(tmp_path / "p")): "the results bag comes first, then the rig bag"}
    for cmd, said in cases.items():
        r = orbiter(*cmd)
        assert r.returncode == 2, (cmd, r.stderr[-2000:])
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and said in lines[0] and "Traceback" not in r.stderr, (cmd, r.stderr)
    assert not any(tmp_path.iterdir())


def test_report_refuses_results_of_another_design(run: Run, tmp_path: Path) -> None:
    """``orbiter report`` of the default design's results given another design (one seal stiffer): one line naming
    both designs' fingerprints and sources, exit 2, nothing written (before: a report mixing the two, the design
    frequencies and the probes' contact gaps of one over the motion of the other)."""
    from orbiter_ros.model.design import design_fingerprint, load_design

    r = orbiter("report", str(run.out / "results"), str(BAG), "--out", str(tmp_path / "p"),
                "--set", "seals[0].stiffness_N_per_m2=8e6")
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    fp_made, fp_given = (design_fingerprint(load_design(None, o)) for o in ([], ["seals[0].stiffness_N_per_m2=8e6"]))
    assert len(lines) == 1 and "computed with the design reference-residential-scroll (fingerprint " in lines[0]
    assert fp_made in lines[0] and fp_given in lines[0] and "--set seals[0].stiffness_N_per_m2=8e6" in lines[0]
    assert not (tmp_path / "p").exists()


def test_orbiter_report_cli(run: Run, tmp_path: Path) -> None:
    """``orbiter report RESULTS BAG``: the replay's summary and plots, its lines; errors are one line, exit 2: the
    results of another bag (naming the sample), a RESULTS that is not there, an earlier report without --force."""
    out = tmp_path / "rep"
    r = orbiter("report", str(run.out / "results"), str(BAG), "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    for key in ("samples", "wobble", "contacts", "model_vs_measured", "orders", "revolutions"):
        assert s[key] == run.summary[key], key
    assert f"report of {s['samples']} samples" in r.stdout and "z_o by crank order" in r.stdout
    assert r.stdout.rstrip().endswith(f"outputs in {out}/: summary.json pressures.png loads.png wobble.png "
                                      "revolutions.png orders.png")
    for args, says in (([str(run.out / "results"), str(ROOT / "bags" / "startup"), "--out", str(tmp_path / "o")],
                        "sample 1 has crank angle"),
                       ([str(tmp_path / "none"), str(BAG), "--out", str(tmp_path / "o2")], "RESULTS"),
                       ([str(BAG), str(BAG), "--out", str(tmp_path / "o3")], "not a results bag of the node suite's "
                        "topics: no /orbiter/loads, /orbiter/state"),
                       ([str(run.out / "results"), str(BAG), "--out", str(out)], "add --force")):
        bad = orbiter("report", *args)
        assert bad.returncode == 2 and says in bad.stderr, (args, bad.stderr)
        assert bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr, bad.stderr
    again = orbiter("report", str(run.out / "results"), str(BAG), "--out", str(out), "--force", "--json")
    assert again.returncode == 0 and json.loads(again.stdout)["orders"] == run.summary["orders"]


def test_pngs_are_plots(run: Run) -> None:
    import matplotlib.image as mpimg

    for name in ("pressures.png", "loads.png", "wobble.png", "revolutions.png", "orders.png"):
        img = np.asarray(mpimg.imread(str(run.out / name)))[..., :3]
        assert img.shape[0] >= 400 and img.shape[1] >= 600, name
        px = (img.reshape(-1, 3) * 255).astype(np.uint8)
        not_white = np.any(px < 245, axis=1).mean()
        n_colours = colours(px)
        assert 0.02 < not_white < 0.9 and n_colours > 100, f"{name}: {not_white:.1%} ink, {n_colours} colours"


# ------------------------------------------------------------------------------------------------
# CLI behaviour
# ------------------------------------------------------------------------------------------------
def test_default_bag_default_out_max_samples(tmp_path: Path) -> None:
    r = orbiter("replay", "--max-samples", "300", "--no-rrd", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "out" / "replay" / "steady-high-load-a"
    s = json.loads((out / "summary.json").read_text())
    assert Path(s["bag"]).resolve() == BAG.resolve()
    assert s["samples"] == 300 and s["samples_in_bag"] == 2161
    assert not (out / "recording.rrd").exists()
    topics = read_topics(out / "results")
    assert all(len(topics[t]) == 300 for t in PER_SAMPLE)
    assert "warning" not in r.stderr and s["warnings"] == [], r.stderr


def test_the_paper_scheme_is_said_to_be_unphysical(tmp_path: Path) -> None:
    """``--scheme paper`` (the printed position-level step, offered for comparison: its contact forces reach MN)
    replays, and says on stderr and in ``summary.json``'s warnings that its results are not physical."""
    out = tmp_path / "paper"
    r = orbiter("replay", str(BAG), "--out", str(out), "--max-samples", "60", "--no-rrd", "--no-plots", "--quiet",
                "--scheme", "paper")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert [w for w in s["warnings"] if "'paper' scheme" in w and "not physical" in w] == s["warnings"], s["warnings"]
    assert f"orbiter replay: warning: {s['warnings'][0]}" in r.stderr, r.stderr


def test_a_run_under_one_revolution_says_so(tmp_path: Path) -> None:
    """10 samples of a bag with 18 per revolution: the replay writes its outputs, and warns (stderr and
    ``summary.json``) that they hold no complete revolution (a 1-sample bag's wobble.png was axes only, unexplained)."""
    out = tmp_path / "few"
    r = orbiter("replay", str(BAG), "--out", str(out), "--max-samples", "10", "--no-rrd", "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["wobble"]["complete_revolutions"] == 0 and (out / "wobble.png").exists()
    assert s["warnings"] == ["the run's 10 sample(s) do not make one complete crank revolution: no per-revolution "
                             "statistics (revolutions.png), and the plots show only these samples"], s["warnings"]
    assert f"orbiter replay: warning: {s['warnings'][0]}" in r.stderr, r.stderr


def test_force_replaces_every_earlier_output(tmp_path: Path) -> None:
    """--force removes the earlier run's outputs, so a file the new run does not write is not left behind (30
    samples: under two complete revolutions, no revolutions.png), and the CLI lists what it wrote."""
    out = tmp_path / "out"
    (out / "results").mkdir(parents=True)
    (out / "revolutions.png").write_bytes(b"an earlier run's plot")
    r = orbiter("replay", str(BAG), "--out", str(out), "--max-samples", "30", "--no-rrd", "--quiet", "--force")
    assert r.returncode == 0, r.stderr[-3000:]
    assert not (out / "revolutions.png").exists() and not (out / "recording.rrd").exists()
    listed = next(ln for ln in r.stdout.splitlines() if "outputs in" in ln).split(":", 1)[1].split()
    assert listed == ["results/", "summary.json", "pressures.png", "loads.png", "wobble.png", "orders.png"]
    assert all((out / n.rstrip("/")).exists() for n in listed)


def test_out_exists_without_force_is_a_clear_error(run: Run) -> None:
    before = (run.out / "summary.json").read_bytes()
    r = orbiter("replay", str(BAG), "--out", str(run.out), "--quiet")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "earlier run" in lines[0] and "--force" in lines[0], r.stderr
    assert (run.out / "summary.json").read_bytes() == before


def test_a_folder_where_a_plot_goes_is_refused_before_the_replay(tmp_path: Path) -> None:
    """A folder named like one of the plots in --out: one line naming it, before any sample is replayed (before, it
    was found after the whole bag, by matplotlib), and nothing written."""
    out = tmp_path / "out"
    (out / "wobble.png").mkdir(parents=True)
    r = orbiter("replay", str(BAG), "--out", str(out), "--quiet")
    assert r.returncode == 2, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"{out / 'wobble.png'}: is a folder" in lines[0], r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["wobble.png"]


def test_a_plot_that_cannot_be_written_leaves_the_whole_summary(run: Run, tmp_path: Path) -> None:
    """wobble.png a link into a folder that does not exist: the plots fail after the loop. The error names the file
    and says what is complete, and summary.json is the replay's whole summary (the bag, notes, timings, the
    outputs, the same figures as a run that wrote every plot), not the report's part only (before: no bag, notes
    or timings)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "wobble.png").symlink_to(tmp_path / "no-such-folder" / "wobble.png")
    r = orbiter("replay", str(BAG), "--out", str(out), "--quiet")
    assert r.returncode == 2, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "wobble.png" in lines[0] and "while writing the plots" in lines[0], r.stderr
    assert "summary.json in" in lines[0] and "are complete" in lines[0], lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["bag"] == str(BAG) and s["samples"] == s["samples_in_bag"] == 2161
    assert {"notes", "timings", "outputs", "stream_realtime_factor"} <= set(s), sorted(s)
    assert list(s) == list(run.summary)  # the same fields, in the same order
    for k in ("wobble", "contacts", "model_vs_measured", "orders", "design_frequencies_hz"):
        assert s[k] == run.summary[k], k


# ------------------------------------------------------------------------------------------------
# Memory and the block writer
# ------------------------------------------------------------------------------------------------
_MEMORY_RUN = """
import json, sys, tracemalloc
from pathlib import Path
import numpy as np
from orbiter_ros.model.design import load_design
from orbiter_ros.replay import ReplayOptions, replay
bag, out = Path(sys.argv[1]), Path(sys.argv[2])
design = load_design()
traced, produced = [], []
def on_chunk(res):
    traced.append(tracemalloc.get_traced_memory()[0])
    produced.append(sum(v.nbytes for c in (res.rig, res.loads, res.state, res.monitor) for v in vars(c).values()
                        if isinstance(v, np.ndarray)))
import orbiter_ros.report as report
_write = report.ReportAccumulator.write
def write(self, *a, **k):  # the plots, after the last chunk: not the stream's memory, and 14 s under tracemalloc
    tracemalloc.stop()
    return _write(self, *a, **k)
report.ReportAccumulator.write = write
# imports and numba's cache load untraced (slow under tracemalloc)
replay(bag, design, ReplayOptions(out_dir=out / "warm", results_bag=False, rrd=False, report=False,
                                  progress=False, max_samples=20))
tracemalloc.start()
s = replay(bag, design, ReplayOptions(out_dir=out / "m", results_bag=False, rrd=False, chunk_samples=108,
                                      progress=False, on_chunk=on_chunk))
tracemalloc.stop()
print(json.dumps({"samples": s["samples"], "traced": traced, "produced": produced}))
"""


def test_streaming_memory_does_not_grow(tmp_path: Path) -> None:
    """Python/numpy memory (tracemalloc) over the 108-sample chunks of the 3 s start-up bag stays flat.

    The peak over the last half of the chunks is no higher than over the chunks before; keeping
    the outputs would raise it by the size of the later chunks. Bounded buffers cycle (rosbags'
    reader holds one decompressed MCAP chunk of the input, ~1 MiB), so peaks are compared, with
    tracing from the start. In a separate process, with the Rerun recording off: tracemalloc
    does not see Rerun's (Rust) memory, and starting/stopping it while Rerun's threads allocate
    crashes CPython 3.11. The results bag is off too: its writer's 1 MiB chunk buffer fills once
    over this short bag, which is bounded but the size of the signal.
    """
    r = subprocess.run([sys.executable, "-c", _MEMORY_RUN, str(ROOT / "bags" / "startup"), str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(r.stdout.strip().splitlines()[-1])
    traced, produced = m["traced"], m["produced"]
    # 3241 samples in chunks of 108 (31), the first and last ones cut into the replay's paced pieces (a few more)
    assert m["samples"] == 3241 and 31 <= len(traced) <= 40
    k0, k1 = 4, 16
    growth = max(traced[k1:]) - max(traced[k0:k1])
    kept_if_unbounded = sum(produced[k1:])
    assert kept_if_unbounded > 7e5
    assert growth < 0.2 * kept_if_unbounded, f"peak grew {growth} B over chunks that produced {kept_if_unbounded} B"


def test_block_written_results_bag_is_byte_identical(tmp_path: Path) -> None:
    """The numpy block path writes exactly the bytes of rosbags' per-message ``Writer.write`` and chunk writer
    (3+ MCAP chunks), but for each chunk's CRC, which rosbags leaves 0: there it is ``zlib.crc32`` of the chunk's
    records, decompressed here with ``zstandard``."""
    import zlib

    import zstandard
    from rosutil import mcap_chunk_spans

    from orbiter_ros.adapters.results import ResultsBag

    files, chunks, events = [], [], []
    for batched in (True, False):
        rb = ResultsBag(tmp_path / str(batched) / "results", True, batched=batched)
        assert (rb._block is not None) == batched
        if not batched:
            del rb.w._w.storage.close_chunk  # rosbags' own McapWriter.close_chunk
        n_ev = 0
        for _rig, loads, state, mon in synthetic_run(4, 1000):
            rb.write(loads, state, mon)  # its events: per-message writes between the blocks
            n_ev += len(mon.events)
        chunks.append(len(rb.w._w.storage.chunks))  # MCAP chunks closed so far (1 MiB each)
        events.append(n_ev)
        rb.close()
        files.append(bytearray((tmp_path / str(batched) / "results" / "results.mcap").read_bytes()))
        files[-1] += (tmp_path / str(batched) / "results" / "metadata.yaml").read_bytes()
    assert chunks[0] == chunks[1] >= 3
    assert events[0] == events[1] > 0
    ours, ref = files
    spans = mcap_chunk_spans(ref)
    for o, _ in spans:  # each Chunk record's CRC (at byte 24 of the record's content)
        size, crc_ref = struct.unpack_from("<QI", ref, o + 9 + 16)
        (crc,) = struct.unpack_from("<I", ours, o + 9 + 24)
        (clen,) = struct.unpack_from("<I", ref, o + 9 + 28)
        (zlen,) = struct.unpack_from("<Q", ref, o + 9 + 32 + clen)
        start = o + 9 + 40 + clen
        records = zstandard.ZstdDecompressor().decompress(bytes(ref[start:start + zlen]), max_output_size=size)
        assert crc_ref == 0 and crc == zlib.crc32(records) != 0
        ours[o + 9 + 24:o + 9 + 28] = b"\0\0\0\0"
    assert len(spans) == chunks[0] + 1  # the last one closed with the bag
    assert ours == ref


@pytest.mark.parametrize("frame_id", ["", "ab", "orbiter"])
def test_diagnostic_array_cdr_equals_rosbags_serialiser(frame_id: str) -> None:
    """The hand-written DiagnosticArray CDR == rosbags' ``serialize_cdr`` of the same message objects."""
    from rosbags.typesys import Stores, get_typestore
    from test_rerun import tip_events_released_in

    from orbiter_ros.adapters.results import diagnostic_array_cdr

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    statuses = [(0, *outputs.event_status(e)[:2], "orbiter_ros", outputs.event_status(e)[2])
                for e in tip_events_released_in(0.0, 0.1)]
    statuses += [(2, "x", "", "hw", []), (1, "odd name ü", "msg", "", [("k", "")])]
    stamp_ns = 1_704_067_201_123_456_789
    msg = T["diagnostic_msgs/msg/DiagnosticArray"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1_704_067_201, nanosec=123_456_789),
                                        frame_id=frame_id),
        status=[T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=lv, name=n, message=m, hardware_id=h, values=[T["diagnostic_msgs/msg/KeyValue"](key=k, value=v)
                                                                for k, v in kv]) for lv, n, m, h, kv in statuses])
    assert len(statuses) > 3
    assert diagnostic_array_cdr(stamp_ns, frame_id, statuses) == bytes(
        ts.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticArray"))


def test_threaded_replay_equals_sequential(tmp_path: Path) -> None:
    """The pipeline on its worker thread (overlapping reading and writing) gives the sequential path's bytes."""
    from orbiter_ros.model.design import load_design
    from orbiter_ros.replay import ReplayOptions, replay

    design = load_design()
    files, events = [], []
    for threaded in (True, False):
        out = tmp_path / str(threaded)
        chunks: list[int] = []
        s = replay(BAG, design, ReplayOptions(out_dir=out, rrd=False, report=False, progress=False, threaded=threaded,
                                              chunk_samples=100, max_samples=1234,
                                              on_chunk=lambda res, c=chunks: c.append(len(res.rig))))
        # the bag read in chunks of 64 (the replay's first piece), then 100; cut again where the replay's paced
        # start pieces end (64, 64 + 128, 64 + 128 + 256)
        ends = sorted({*range(64, 1234, 100), 1234, 192, 448})
        assert s["samples"] == 1234 and chunks == list(np.diff([0, *ends]))
        files.append((out / "results" / "results.mcap").read_bytes())
        events.append(len(read_topics(out / "results")[outputs.EVENTS_TOPIC]))
    assert events[0] == events[1] > 0
    assert files[0] == files[1]


def test_close_waits_for_a_solver_call_still_running(tmp_path: Path, reference_design: Design) -> None:
    """A replay failing mid-bag closes its sinks while the worker may still run a solver call: the results bag's
    close, queued behind that call, must run, not be cancelled (CI once: a ``CancelledError`` traceback on a full
    disk, the bag left without its summary). Real worker thread, results bag and ``.rrd``; the running call is a
    job that holds the worker for 1 s, longer than Rerun takes to close an empty recording."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from rosbags.highlevel import AnyReader

    from orbiter_ros.adapters.rerun_log import RerunLogger
    from orbiter_ros.adapters.results import ResultsBag
    from orbiter_ros.replay import _close_sinks

    release = threading.Event()
    work = ThreadPoolExecutor(max_workers=1)
    running = work.submit(release.wait, 10.0)
    pending = work.submit(release.wait, 10.0)  # a solver call not started: cancelled
    results = ResultsBag(tmp_path / "results", False)
    rr = RerunLogger(reference_design)
    rr.start(path=tmp_path / "recording.rrd")
    rr.log_static(("p_suction",), ())
    timer = threading.Timer(1.0, release.set)
    timer.start()
    try:
        t_bag, t_rr, warning = _close_sinks(work, [pending], results, rr, failing=True)
    finally:
        release.set()
        timer.cancel()
    assert running.done() and running.result() is True and pending.cancelled()
    assert warning is None and t_bag >= 0 and t_rr >= 0
    with AnyReader([tmp_path / "results"]) as r:  # closed: metadata.yaml and the MCAP summary are written
        assert {c.topic for c in r.connections} == {outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC,
                                                    outputs.WOBBLE_TOPIC, outputs.EVENTS_TOPIC}
    assert read_rrd(tmp_path / "recording.rrd")  # the static part logged before the close is in the file


def test_startup_lift_off_and_first_contacts_from_the_results_bag(tmp_path: Path) -> None:
    """The start-up bag: each family's first closing and last opening (``contact_changes``) and the lift-off from
    the crank case, recomputed from the results bag's contact forces, the rig's crank topic (shaft speed) and the
    loads; the terminal line and runs.csv say the same."""
    import csv

    bag = ROOT / "bags" / "startup"
    out = tmp_path / "sweep"
    r = orbiter("replay", str(bag), str(BAG), "--out", str(out), "--quiet", "--no-rrd")
    assert r.returncode == 0, r.stderr[-3000:]
    run = Run(out / "startup", bag)
    s = run.summary
    st = run.stamps(outputs.CONTACT_TOPIC)
    t_s = s["last_sample_t_s"] + (st - s["last_sample_stamp_ns"]) * 1e-9
    active = run.values(outputs.CONTACT_TOPIC, "effort") > 1e-3  # the monitor's criterion
    crank = np.unwrap(run.values(outputs.STATE_TOPIC, "position")[:, 3])
    omega = np.array([m.velocity[0] for _, m in run.rig["/rig/crank"]])
    fz = np.array([m.wrench.force.z for _, m in run.topics[outputs.LOADS_TOPIC]])
    z = run.values(outputs.STATE_TOPIC, "position")[:, 0]
    assert len(omega) == len(t_s) == len(fz)

    def at(i: int) -> dict[str, float]:
        return {"t_s": t_s[i], "revolution": crank[i] / (2 * math.pi), "shaft_speed_hz": omega[i] / (2 * math.pi),
                "z_o_m": z[i], "F_z_N": fz[i]}

    for f, fam in enumerate(FAMILIES):
        a = active[:, f]
        on, off = np.flatnonzero(~a[:-1] & a[1:]) + 1, np.flatnonzero(a[:-1] & ~a[1:]) + 1
        got = s["contact_changes"][fam]
        assert got["in_contact_at_start"] == bool(a[0]) and got["in_contact_at_end"] == bool(a[-1]), fam
        for key, idx in (("first_onset", on[:1]), ("last_release", off[-1:])):
            if not idx.size:
                assert got[key] is None, (fam, key)
                continue
            want = at(int(idx[0]))
            assert got[key] == {k: pytest.approx(v, rel=1e-9, abs=1e-12) for k, v in want.items()}, (fam, key)
    cc_k = FAMILIES.index("crank_case")
    # a start-up: it lands on the crank case and leaves it for good at its last opening, at ~14 Hz
    lo = s["lift_off"]
    assert lo == s["contact_changes"]["crank_case"]["last_release"] and 1.0 < lo["shaft_speed_hz"] < 50.0
    line = next(ln for ln in r.stdout.splitlines() if "lift-off" in ln)
    assert f"t = {lo['t_s']:.4f} s" in line and f"shaft {lo['shaft_speed_hz']:.2f} Hz" in line, line
    od = s["orders"]
    by_order = next(ln for ln in r.stdout.splitlines() if "z_o by crank order" in ln)
    for i in range(4):  # the terminal's first four orders of z_o, model/measured, as in summary.json
        m, p = (od[k]["z_o_m"]["amplitude"][i] * 1e6 for k in ("model", "measured"))
        assert f"{i + 1} {m:.2f}/{p:.2f}" in by_order, by_order
    first = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith("contact tip"))
    assert first.endswith(f"first at {s['contact_changes']['tip']['first_onset']['t_s']:.4f} s"), first
    with (out / "runs.csv").open(newline="") as fh:
        rows = {Path(row["bag"]).name: row for row in csv.DictReader(fh)}
    assert float(rows["startup"]["lift_off_t_s"]) == lo["t_s"]
    assert float(rows["startup"]["lift_off_shaft_speed_hz"]) == lo["shaft_speed_hz"]
    assert rows[BAG.name]["lift_off_t_s"] == ""  # steady: never on the crank case
    # the crank case by the probes: the raw probe readings solved for (z_o, θx, θy), each sample's gaps to the crank
    # case's points from the solver's own rows (ConstraintSet.gaps_m, one sample at a time)
    from orbiter_ros.model.constraints import build_constraints
    from orbiter_ros.model.design import load_design
    from orbiter_ros.report import MEASURED_CONTACT_TOL_M

    d = load_design()
    cs = build_constraints(d)
    cc = cs.subset(cs.family == FAMILIES.index("crank_case"))
    th = np.array([m.position[0] for _, m in run.rig["/rig/crank"]])
    psi = d.wrap.phi_ie_rad - math.pi / 2 - th
    pos = run.values(outputs.STATE_TOPIC, "position")
    # the rows reproduce the solver's smallest crank-case gap of the model's motion
    model_gap = np.array([cc.gaps_m(pos[k, :3], psi[k]).min() for k in range(len(th))])
    np.testing.assert_allclose(model_gap, run.channel(outputs.CONTACT_TOPIC, "position", "crank_case"),
                               rtol=0, atol=1e-12)
    mq = independent_measured_q(run)
    on = np.array([cc.gaps_m(mq[k], psi[k]).min() for k in range(len(th))]) <= MEASURED_CONTACT_TOL_M
    mcc = s["measured_crank_case"]
    assert mcc["in_contact_at_start"] == bool(on[0]) and mcc["in_contact_at_end"] == bool(on[-1]) is False
    i_on = int(np.flatnonzero(~on[:-1] & on[1:])[0]) + 1
    i_off = int(np.flatnonzero(on[:-1] & ~on[1:])[-1]) + 1
    assert mcc["first_onset"]["t_s"] == pytest.approx(t_s[i_on], abs=1e-9)
    assert mcc["lift_off"] == mcc["last_release"] and mcc["lift_off"]["t_s"] == pytest.approx(t_s[i_off], abs=1e-9)
    # the rig's motion is the model's with the true pressures: the probes see the same lift-off, within 2 samples
    off_model = np.flatnonzero(active[:-1, cc_k] & ~active[1:, cc_k]) + 1
    assert off_model.size and abs(i_off - int(off_model[-1])) <= 2, (i_off, off_model)
    assert f"by the probes at t = {mcc['lift_off']['t_s']:.4f} s" in line
    assert float(rows["startup"]["lift_off_measured_t_s"]) == mcc["lift_off"]["t_s"]
    # startup.png for the start-up only, and listed with the outputs
    assert (out / "startup" / "startup.png").stat().st_size > 50_000 and not (out / BAG.name / "startup.png").exists()
    listed = [ln for ln in r.stdout.splitlines() if ln.startswith("  outputs in ")]
    assert listed[0].endswith("revolutions.png orders.png startup.png"), listed
    assert not listed[1].endswith("startup.png"), listed
    assert json.loads((out / BAG.name / "summary.json").read_text())["lift_off"] is None


def test_printed_summary_lines_state_their_units(run: Run) -> None:
    """The replay's printed lines give each number in the unit they name, not beside an SI name (they said
    ``z_o_m 0.504 um``), and the crank orders' count as windows of one crank turn (they said "revolutions", beside
    the wobble's count of complete crank revolutions, a different count)."""
    from orbiter_ros.cli.replay import result_lines

    s = run.summary
    lines = result_lines(s)
    mvm = s["model_vs_measured"]
    assert (f"  model - measured RMS: z_o {mvm['z_o_m']['rms'] * 1e6:.3f} um, theta_x "
            f"{mvm['theta_x_rad']['rms'] * 1e3:.3f} mrad, theta_y {mvm['theta_y_rad']['rms'] * 1e3:.3f} mrad") in lines
    od = s["orders"]
    orders = [ln for ln in lines if "by crank order" in ln]
    assert len(orders) == 1 and od["revolutions"] > 1, (orders, od["revolutions"])
    assert orders[0].startswith(f"  z_o by crank order (model/measured, um, the average of {od['revolutions']} "
                                "windows of one crank turn): 1 "), orders[0]
