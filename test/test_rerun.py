"""The Rerun recording: written from synthetic chunks of a closed-form motion, read back with
``rerun.chunk.RrdReader`` and compared with the closed form (entity paths, timelines, values)."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from orbiter_ros.contract import SYNTHETIC_EPOCH_NS
from orbiter_ros.model.design import Design
from orbiter_ros.records import FAMILIES, LOAD_COLUMNS, ContactEvent, LoadChunk, MonitorChunk, RigChunk, StateChunk

FS_HZ = 2160.0
SHAFT_HZ = 60.0
OMEGA = 2 * math.pi * SHAFT_HZ
THETA0 = 0.3
TILT_A = 1.0e-4
PEAK_TIP_N = 800.0
PRESSURES = ("t1", "t2", "t3", "t4", "t5", "backchamber", "suction", "discharge")


def closed_form(k: np.ndarray) -> dict[str, np.ndarray]:
    """The synthetic run at sample indices ``k``: every signal in closed form."""
    t = k / FS_HZ
    th = OMEGA * t + THETA0  # unwrapped crank angle
    tilt = TILT_A * (1 + 0.3 * np.cos(2 * th))
    tx, ty = tilt * np.cos(th + 0.5), tilt * np.sin(th + 0.5)
    z = 5e-6 + 3e-6 * np.sin(th)
    q = np.column_stack([z, tx, ty])
    mq = q + np.column_stack([1e-7 * np.sin(5 * th), 2e-6 * np.cos(3 * th), -2e-6 * np.sin(2 * th)])
    force = np.zeros((k.size, len(FAMILIES)))
    force[:, 0] = np.maximum(0.0, PEAK_TIP_N * np.cos(th))
    force[:, 5] = np.maximum(0.0, 300.0 * np.sin(3 * th))
    active = (force > 0).astype(np.int64) * 2
    loads = np.zeros((k.size, len(LOAD_COLUMNS)))
    loads[:, 0] = 2000 + 500 * np.cos(th)
    loads[:, 1] = 10 * np.sin(th)
    loads[:, 2] = 10 * np.cos(2 * th)
    loads[:, 3:] = np.sin(th)[:, None] * np.arange(1, 6)
    p = 3e5 + 1e5 * np.arange(len(PRESSURES)) + 2e5 * np.sin(th[:, None] + np.arange(len(PRESSURES)))
    return {"t": t, "stamp": SYNTHETIC_EPOCH_NS + np.round(k * 1e9 / FS_HZ).astype(np.int64), "cum": th,
            "crank": np.mod(th, 2 * math.pi), "q": q, "mq": mq, "tilt": tilt, "dir": np.arctan2(tx, -ty),
            "force": force, "active": active, "gap": 1e-5 * (1 + np.cos(th))[:, None] * np.ones(len(FAMILIES)),
            "loads": loads, "p": p}


def tip_events_released_in(t0: float, t1: float) -> list[ContactEvent]:
    """Tip episodes (cos θ > 0, θ in (2πn − π/2, 2πn + π/2)) released in ``[t0, t1)``."""
    out = []
    n0 = math.floor((OMEGA * t0 + THETA0 - math.pi / 2) / (2 * math.pi))
    for n in range(n0, n0 + 1000):
        on, off = 2 * math.pi * n - math.pi / 2, 2 * math.pi * n + math.pi / 2
        t_on, t_off = (on - THETA0) / OMEGA, (off - THETA0) / OMEGA
        if t_off >= t1:
            break
        if t_off >= t0 and t_on >= 0:
            out.append(ContactEvent("tip", t_on, on % (2 * math.pi), t_off, off % (2 * math.pi), PEAK_TIP_N))
    return out


def synthetic_run(n_chunks: int, chunk_len: int, probes: bool = True
                  ) -> Iterator[tuple[RigChunk, LoadChunk, StateChunk, MonitorChunk]]:
    """Chunks of the closed-form run, as the pipeline would hand them over."""
    for c in range(n_chunks):
        k = np.arange(c * chunk_len, (c + 1) * chunk_len, dtype=np.float64)
        s = closed_form(k)
        om = np.full(k.size, OMEGA)
        rig = RigChunk(s["stamp"], s["t"], s["crank"], om, PRESSURES, s["p"],
                       ("p1", "p2", "p3") if probes else (), s["mq"][:, :3].copy() if probes else None)
        loads = LoadChunk(s["stamp"], s["t"], s["crank"], om, s["loads"])
        state = StateChunk(s["stamp"], s["t"], s["crank"], om, s["q"], np.zeros_like(s["q"]), np.zeros_like(s["q"]),
                           s["force"], s["gap"], s["active"])
        t_end = (c + 1) * chunk_len / FS_HZ
        mon = MonitorChunk(s["stamp"], s["t"], s["crank"], s["tilt"], s["dir"], s["q"][:, 0],
                           s["mq"] if probes else None, (s["q"] - s["mq"]) if probes else None,
                           tip_events_released_in(s["t"][0], t_end))
        yield rig, loads, state, mon


# ------------------------------------------------------------------------------------------------
# Reading the .rrd back
# ------------------------------------------------------------------------------------------------
def read_rrd(path: Path) -> dict[str, list[Any]]:
    """entity path -> its chunks' record batches (rerun.chunk.RrdReader, streamed)."""
    from rerun.chunk import RrdReader

    out: dict[str, list[Any]] = {}
    for c in RrdReader(path).stream().to_chunks():
        out.setdefault(c.entity_path, []).append(c.to_record_batch())
    return out


@contextlib.contextmanager
def no_viewer(peer: str) -> Iterator[str]:
    """A viewer URL where no Rerun viewer answers: ``closed`` (nothing listens) or ``mute`` (the kernel takes the
    connection, nobody answers)."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    url = f"rerun+http://127.0.0.1:{srv.getsockname()[1]}/proxy"
    if peer == "mute":
        srv.listen()
    else:
        srv.close()
    try:
        yield url
    finally:
        srv.close()


@contextlib.contextmanager
def grpc_viewer() -> Iterator[str]:
    """The URL of a real Rerun gRPC server in this process (``serve_grpc``: what a viewer runs) on a free port."""
    import socket

    import rerun as rr

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        free = probe.getsockname()[1]
    server = rr.RecordingStream("orbiter_ros_test_viewer")
    try:
        yield server.serve_grpc(grpc_port=free)
    finally:
        server.disconnect()


def column(batches: list[Any], name: str) -> np.ndarray:
    """One column of an entity over all its temporal chunks, sorted by the ``time`` timeline."""
    rows = [b for b in batches if name in b.schema.names and "time" in b.schema.names]
    t = np.concatenate([b.column("time").cast("int64").to_numpy() for b in rows])
    order = np.argsort(t, kind="stable")
    vals = []
    for b in rows:
        py = b.column(name).to_pylist()
        is_text = bool(py) and isinstance(py[0], list) and bool(py[0]) and isinstance(py[0][0], str)
        vals.append(np.array([v[0] for v in py], dtype=object)[:, None] if is_text else
                    np.stack([np.asarray(v, dtype=float) for v in py]))
    return np.concatenate(vals)[order]


def times(batches: list[Any], timeline: str) -> np.ndarray:
    rows = [b for b in batches if "time" in b.schema.names]
    t = np.concatenate([b.column("time").cast("int64").to_numpy() for b in rows])
    v = np.concatenate([b.column(timeline).cast("int64").to_numpy() for b in rows])
    return v[np.argsort(t, kind="stable")]


def write_run(design: Design, path: Path, n_chunks: int = 6, chunk_len: int = 360, probes: bool = True,
              **kw: Any) -> None:
    from orbiter_ros.adapters.rerun_log import RerunLogger

    log = RerunLogger(design, recording_id="test-run", **kw)
    log.start(path)
    log.log_static(PRESSURES, ("p1", "p2", "p3") if probes else ())
    for ch in synthetic_run(n_chunks, chunk_len, probes):
        log.log_chunk(*ch)
    log.close()


@pytest.fixture(scope="module")
def recording(reference_design: Design, tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Any]]:
    path = tmp_path_factory.mktemp("rrd") / "recording.rrd"
    write_run(reference_design, path)
    return read_rrd(path)


N_TOTAL = 6 * 360


def test_entity_paths_and_timelines(recording: dict[str, list[Any]]) -> None:
    from orbiter_ros.adapters.rerun_log import entity_paths

    expected = {"/" + p for p in entity_paths(measured=True, probes=True)}
    expected |= {"/model/tilt_trajectory", "/model/tilt_trajectory/current", "/measured/tilt_trajectory",
                 "/contact/events", "/scene/fixed_scroll", "/scene/orbiting_scroll", "/scene/scale",
                 "/scene/orbiting_scroll/contacts/tip", "/scene/orbiting_scroll/contacts/thrust",
                 "/scene/orbiting_scroll/contacts/crank_case", "/scene/orbiting_scroll/contacts/hub"}
    missing = expected - set(recording)
    assert not missing, f"missing entities {sorted(missing)}"
    k = np.arange(N_TOTAL, dtype=float)
    ref = closed_form(k)
    b = recording["/model/wobble/theta_x_mrad"]
    # time = the acquisition stamps (ns); crank = floor of the unwrapped crank angle in degrees
    assert np.array_equal(times(b, "time"), ref["stamp"])
    assert np.array_equal(times(b, "crank"), np.floor(np.degrees(ref["cum"])).astype(np.int64))


@pytest.mark.parametrize(("entity", "key", "col", "unit"), [
    ("/model/wobble/z_o_um", "q", 0, 1e6), ("/model/wobble/theta_x_mrad", "q", 1, 1e3),
    ("/model/wobble/theta_y_mrad", "q", 2, 1e3), ("/model/wobble/tilt_mrad", "tilt", None, 1e3),
    ("/measured/wobble/theta_y_mrad", "mq", 2, 1e3), ("/measured/wobble/z_o_um", "mq", 0, 1e6),
    ("/contact/force", "force", slice(None), 1.0), ("/contact/min_gap_um", "gap", slice(None), 1e6),
    ("/pressures_bar", "p", slice(None), 1e-5),
])
def test_scalar_values(recording: dict[str, list[Any]], entity: str, key: str, col: int | slice | None,
                       unit: float) -> None:
    """The recording's series are the run's values in the display unit the entity names (SI × ``unit``)."""
    ref = closed_form(np.arange(N_TOTAL, dtype=float))[key]
    want = (ref if col is None else ref[:, col]) * unit
    got = column(recording[entity], "Scalars:scalars")
    got = got[:, 0] if want.ndim == 1 else got
    np.testing.assert_array_equal(got, want)


def test_error_and_loads(recording: dict[str, list[Any]]) -> None:
    ref = closed_form(np.arange(N_TOTAL, dtype=float))
    np.testing.assert_array_equal(column(recording["/error/q"], "Scalars:scalars"),
                                  (ref["q"] - ref["mq"]) * np.array([1e6, 1e3, 1e3]))  # µm, mrad, mrad
    np.testing.assert_array_equal(column(recording["/loads/Fz_N"], "Scalars:scalars")[:, 0], ref["loads"][:, 0])
    np.testing.assert_array_equal(column(recording["/loads/My_Nm"], "Scalars:scalars")[:, 0], ref["loads"][:, 2])
    in_plane = [LOAD_COLUMNS.index(c) for c in ("Fx_N", "Fy_N", "Mz_Nm", "Fr_N", "Ft_N")]
    np.testing.assert_array_equal(column(recording["/loads/in_plane"], "Scalars:scalars"), ref["loads"][:, in_plane])


def test_orbiter_pose(recording: dict[str, list[Any]], reference_design: Design) -> None:
    """Translation = orbit centre c(ψ) (true scale) and ×500 z_o; rotation = ×500 tilt rotation vector."""
    from scipy.spatial.transform import Rotation

    ref = closed_form(np.arange(N_TOTAL, dtype=float))
    b = recording["/scene/orbiting_scroll"]
    tr = column(b, "Transform3D:translation")[:, 0, :]  # one instance per row
    quat = column(b, "Transform3D:quaternion")[:, 0, :]
    w = reference_design.wrap
    psi = w.phi_ie_rad - math.pi / 2 - ref["crank"]
    np.testing.assert_allclose(tr[:, 0], w.r_o_m * np.cos(psi), rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr[:, 1], w.r_o_m * np.sin(psi), rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr[:, 2], 500 * ref["q"][:, 0], rtol=1e-6, atol=1e-12)
    rv = Rotation.from_quat(quat).as_rotvec()
    np.testing.assert_allclose(rv[:, :2], 500 * ref["q"][:, 1:], rtol=1e-5, atol=1e-9)
    # first-order kinematics: the body point (0, 0, z) moves by (z θy, −z θx, ·)
    z = 0.05
    moved = Rotation.from_rotvec(ref["q"][:, 1:2] * [1, 0, 0] + ref["q"][:, 2:3] * [0, 1, 0]).apply([0, 0, z])
    np.testing.assert_allclose(moved[:, :2], np.column_stack([z * ref["q"][:, 2], -z * ref["q"][:, 1]]),
                               rtol=1e-3, atol=1e-12)


@pytest.mark.parametrize("batched", [False, True])
def test_tilt_trajectory_every_revolution(recording: dict[str, list[Any]], reference_design: Design,
                                          tmp_path: Path, batched: bool) -> None:
    """A strip for every revolution completed, as (θx, −θy) in mrad, logged where it completes (so the 2D view
    shows the latest complete revolution wherever the time cursor is); also when the chunks are logged as one
    batch (the offline replay of a short bag)."""
    if batched:
        write_run(reference_design, tmp_path / "batched.rrd", batch_samples=N_TOTAL)
        recording = read_rrd(tmp_path / "batched.rrd")
    b = [x for x in recording["/model/tilt_trajectory"] if "time" in x.schema.names]
    t = np.concatenate([x.column("time").cast("int64").to_numpy() for x in b])
    order = np.argsort(t, kind="stable")
    strips = [s for x in b for s in x.column("LineStrips2D:strips").to_pylist()]
    strips = [strips[i] for i in order]
    cranks = times(b, "crank")
    k = np.arange(N_TOTAL, dtype=float)
    ref = closed_form(k)
    rev = np.floor(ref["cum"] / (2 * math.pi)).astype(int)
    completed = np.unique(rev[:-1][np.diff(rev) != 0])  # revolutions that end inside the run
    assert len(completed) >= 10
    assert np.array_equal(cranks // 360 - 1, completed)  # one strip each, in order, at its completion
    first_after = np.flatnonzero(np.diff(rev) != 0) + 1
    assert np.array_equal(cranks, np.floor(np.degrees(ref["cum"][first_after])).astype(int))
    for strip, done in zip(strips, completed, strict=True):
        m = rev == done
        want = np.column_stack([ref["q"][m, 1], -ref["q"][m, 2]]) * 1e3
        got = np.asarray(strip, dtype=float)[0]  # one strip per row
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)  # float32 positions


def bars(batches: list[Any], component: str = "BarChart:values") -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """A bar chart entity's temporal rows, sorted by ``time``: each row's 1D tensor (or list, for ``widths`` and
    ``color``), its stamps (ns) and crank degrees."""
    b = [x for x in batches if "time" in x.schema.names and component in x.schema.names]
    t = np.concatenate([x.column("time").cast("int64").to_numpy() for x in b])
    order = np.argsort(t, kind="stable")
    rows = []
    for x in b:
        for v in x.column(component).to_pylist():
            rows.append(np.asarray(v[0]["buffer"] if isinstance(v[0], dict) else v, dtype=float))
    return [rows[i] for i in order], t[order], times(b, "crank")


def order_reference(x: Any, max_order: int) -> tuple[np.ndarray, np.ndarray]:
    """Independent of the analyzer: the crank orders ``1..max_order`` of one revolution of the closed-form signals
    ``x(θ) -> (z, θx, θy)`` by a 7200-point DFT, and the largest tilt of each order by the maximum of ``|θ|`` of
    that order's motion over 200 000 phases: ``(|c_z|, max tilt)``."""
    th = np.linspace(0.0, 2 * np.pi, 7200, endpoint=False)
    q = x(th)
    k = np.arange(1, max_order + 1)[:, None]
    c = (2.0 / th.size) * (np.exp(-1j * k * th[None, :]) @ q)  # (K, 3)
    ph = np.linspace(0.0, 2 * np.pi, 200_000, endpoint=False)
    e = np.exp(1j * ph)[None, :]
    tilt = np.sqrt(np.real(c[:, 1:2] * e) ** 2 + np.real(c[:, 2:3] * e) ** 2).max(axis=1)
    return np.abs(c[:, 0]), tilt


def closed_form_q(src: str) -> Any:
    """The synthetic run's model (``q``) or measured (``mq``) motion as a function of the crank angle."""
    def x(th: np.ndarray) -> np.ndarray:
        k = (th - THETA0) / OMEGA * FS_HZ  # the fractional sample index of these angles
        return closed_form(k)["q" if src == "model" else "mq"]
    return x


@pytest.mark.parametrize("src", ["model", "measured"])
def test_orders_bar_charts_every_revolution(recording: dict[str, list[Any]], src: str) -> None:
    """``<src>/orders/{z_o_um,tilt_mrad}``: a bar chart row per whole revolution, at the sample that completed it
    (one revolution, 36 samples, after the revolution's first), with the orders 1..12 of ``z_o`` (µm) and the
    largest tilt of each order (mrad) against an independent DFT of the closed form; bars at ``k ∓ 0.2``, 0.4
    wide, in the source's colour."""
    from orbiter_ros.adapters.rerun_log import MEASURED_COLOR, MODEL_COLOR, ORDER_BAR_WIDTH

    ref = closed_form(np.arange(N_TOTAL, dtype=float))
    rev = np.floor(ref["cum"] / (2 * math.pi)).astype(int)
    starts = np.flatnonzero(np.diff(rev) != 0) + 1  # each revolution's first sample
    done = starts[starts + 36 < N_TOTAL] + 36  # the window's end, one revolution on: 36 samples later
    z_ref, tilt_ref = order_reference(closed_form_q(src), 12)
    assert z_ref[0] > 1e-6 and tilt_ref[0] > 1e-5  # (3 µm; ~0.1 mrad)
    for entity, want, scale in (("z_o_um", z_ref, 1e6), ("tilt_mrad", tilt_ref, 1e3)):
        batches = recording[f"/{src}/orders/{entity}"]
        rows, stamps, cranks = bars(batches)
        assert np.array_equal(stamps, ref["stamp"][done])
        assert np.array_equal(cranks, np.floor(np.degrees(ref["cum"][done])).astype(np.int64))
        for r in rows:
            np.testing.assert_allclose(r, want * scale, rtol=1e-9, atol=1e-9 * float(want.max()) * scale)
        shift = -0.2 if src == "model" else 0.2
        for r in bars(batches, "BarChart:abscissa")[0]:
            np.testing.assert_allclose(r, np.arange(1, 13) + shift, rtol=0, atol=1e-12)
        for r in bars(batches, "BarChart:widths")[0]:
            np.testing.assert_allclose(r, np.full(12, ORDER_BAR_WIDTH), rtol=1e-7)
        rgb = MODEL_COLOR if src == "model" else MEASURED_COLOR
        packed = (rgb[0] << 24) | (rgb[1] << 16) | (rgb[2] << 8) | 0xFF
        assert {int(c[0]) for c in bars(batches, "BarChart:color")[0]} == {packed}


def test_orders_bars_do_not_depend_on_the_sends(reference_design: Design, tmp_path: Path) -> None:
    """A motion that does not repeat (its amplitude grows, so each revolution's orders differ): the bars sent every
    50 samples (a node's live log) and all at the close are the same rows; each is the mean of the last 50
    revolutions' coefficients up to it, from an OrderAnalyzer fed the whole run."""
    from orbiter_ros.adapters.rerun_log import RerunLogger
    from orbiter_ros.model.wobble import OrderAnalyzer

    grow = 1.0 + 2.0 * np.arange(N_TOTAL) / N_TOTAL
    runs = {}
    for every in (50, 10**9):
        path = tmp_path / f"every{every}.rrd"
        log = RerunLogger(reference_design, recording_id="t", orders_every=every, batch_samples=1)
        log.start(path)
        log.log_static(PRESSURES, ("p1", "p2", "p3"))
        for rig, loads, st, mon in synthetic_run(6, 360):
            k = np.rint(st.t_s * FS_HZ).astype(int)
            st.q[:, 0] *= grow[k]
            log.log_chunk(rig, loads, st, mon)
        log.close()
        runs[every] = bars(read_rrd(path)["/model/orders/z_o_um"])
    (a, ta, _), (b, tb, _) = runs[50], runs[10**9]
    assert np.array_equal(ta, tb) and len(a) > 50
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12)
    ref = closed_form(np.arange(N_TOTAL, dtype=float))
    oa = OrderAnalyzer(3, 12, keep=10_000)
    oa.update(ref["cum"], ref["q"] * np.array([1.0, 0.0, 0.0]) * grow[:, None])
    coefs = [r[1] for r in oa.revolutions]
    assert len(coefs) == len(a)
    for i, row in enumerate(a):
        want = np.abs(np.mean(coefs[max(0, i - 49):i + 1], axis=0)[:, 0]) * 1e6
        np.testing.assert_allclose(row, want, rtol=1e-9, atol=1e-12)
    assert not np.allclose(a[10], a[-1], rtol=1e-3)  # the average does move


def test_contact_highlight_at_changes_only(recording: dict[str, list[Any]]) -> None:
    ref = closed_form(np.arange(N_TOTAL, dtype=float))
    on = ref["active"][:, 0] > 0
    changes = np.flatnonzero(np.diff(np.concatenate([[not on[0]], on]).astype(int)) != 0)
    b = recording["/scene/orbiting_scroll/contacts/tip"]
    t = times(b, "time")
    assert np.array_equal(t, ref["stamp"][changes])
    radii = column(b, "Points3D:radii")
    assert np.array_equal(radii[:, 0] > 1e-3, on[changes])


def test_events_text_log(recording: dict[str, list[Any]]) -> None:
    ev = tip_events_released_in(0.0, N_TOTAL / FS_HZ)
    b = recording["/contact/events"]
    text = column(b, "TextLog:text")
    assert len(text) == len(ev) > 0
    assert all(s[0].startswith("tip: contact") and "peak 800 N" in s[0] for s in text)
    # logged at the release: stamp and unwrapped crank angle of the release time
    t_rel = np.array([e.release_t_s for e in ev])
    stamp = SYNTHETIC_EPOCH_NS + np.round(t_rel * 1e9).astype(np.int64)
    assert np.all(np.abs(times(b, "time") - stamp) <= 1)
    crank = np.floor(np.degrees(OMEGA * t_rel + THETA0) + 1e-9).astype(np.int64)
    assert np.all(np.abs(times(b, "crank") - crank) <= 1)


def test_batched_logging_same_signals(reference_design: Design, recording: dict[str, list[Any]],
                                     tmp_path: Path) -> None:
    """Chunks gathered into batches of >= 1000 samples: the same per-sample rows, contact changes and events."""
    path = tmp_path / "batched.rrd"
    write_run(reference_design, path, batch_samples=1000)
    got = read_rrd(path)
    assert len(got["/model/wobble/z_o_um"]) < len(recording["/model/wobble/z_o_um"])  # fewer, larger chunks
    for entity, comp in (("/model/wobble/z_o_um", "Scalars:scalars"), ("/contact/force", "Scalars:scalars"),
                         ("/pressures_bar", "Scalars:scalars"), ("/error/q", "Scalars:scalars"),
                         ("/scene/orbiting_scroll", "Transform3D:translation"),
                         ("/scene/orbiting_scroll/contacts/tip", "Points3D:radii"),
                         ("/contact/events", "TextLog:text")):
        np.testing.assert_array_equal(column(got[entity], comp), column(recording[entity], comp))
        for tl in ("time", "crank"):
            np.testing.assert_array_equal(times(got[entity], tl), times(recording[entity], tl))


def test_no_probes_no_measured(reference_design: Design, tmp_path: Path) -> None:
    path = tmp_path / "r.rrd"
    write_run(reference_design, path, n_chunks=2, probes=False)
    rec = read_rrd(path)
    assert not any(p.startswith("/measured/wobble") or p.startswith("/error") for p in rec if
                   any("time" in b.schema.names for b in rec[p]))
    assert "/model/wobble/tilt_mrad" in rec


def test_decimate(reference_design: Design, tmp_path: Path) -> None:
    path = tmp_path / "r.rrd"
    write_run(reference_design, path, n_chunks=3, chunk_len=100, decimate=7)
    rec = read_rrd(path)
    ref = closed_form(np.arange(300, dtype=float))
    keep = np.arange(300) % 7 == 0
    np.testing.assert_array_equal(times(rec["/model/wobble/z_o_um"], "time"), ref["stamp"][keep])
    np.testing.assert_array_equal(column(rec["/model/wobble/z_o_um"], "Scalars:scalars")[:, 0],
                                  ref["q"][keep, 0] * 1e6)
    # the crank orders are summed over every sample, not the logged ones: the same bars as without decimation
    write_run(reference_design, tmp_path / "all.rrd", n_chunks=3, chunk_len=100)
    full = read_rrd(tmp_path / "all.rrd")
    for p in ("/model/orders/z_o_um", "/measured/orders/tilt_mrad"):
        got, want = bars(rec[p]), bars(full[p])
        assert len(got[0]) == len(want[0]) >= 6 and np.array_equal(got[1], want[1])
        for a, b in zip(got[0], want[0], strict=True):
            np.testing.assert_array_equal(a, b)


def test_bad_chunk_lengths(reference_design: Design, tmp_path: Path) -> None:
    from orbiter_ros.adapters.rerun_log import RerunLogger
    from orbiter_ros.errors import InputDataError

    rig, loads, state, mon = next(synthetic_run(1, 50))
    log = RerunLogger(reference_design)
    log.start(tmp_path / "r.rrd")
    with pytest.raises(InputDataError, match="rig chunk has 49 samples"):
        log.log_chunk(rig.slice(0, 49), loads, state, mon)
    log.close()


_INTERRUPTED = """
import sys, os, signal, time
sys.path.insert(0, {testdir!r})
from test_rerun import synthetic_run, PRESSURES
from orbiter_ros.model.design import load_design
from orbiter_ros.adapters.rerun_log import RerunLogger
log = RerunLogger(load_design(), recording_id="killed", flush_every_s=0.0)
log.start({path!r})
log.log_static(PRESSURES, ("p1", "p2", "p3"))
for ch in synthetic_run(4, 200):
    log.log_chunk(*ch)
log.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_interrupted_run_leaves_readable_rrd(tmp_path: Path) -> None:
    """A run killed without close() (no footer) still leaves the flushed samples readable."""
    path = tmp_path / "killed.rrd"
    code = _INTERRUPTED.format(testdir=str(Path(__file__).parent), path=str(path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr.decode()[-2000:]
    rec = read_rrd(path)
    z = column(rec["/model/wobble/z_o_um"], "Scalars:scalars")[:, 0]
    np.testing.assert_array_equal(z, closed_form(np.arange(800, dtype=float))["q"][:, 0] * 1e6)
    assert os.path.getsize(path) > 0


def test_viewer_url_checked_and_unreachable_viewer_warned() -> None:
    """``--connect URL``: not a Rerun endpoint is an error naming it; a real Rerun gRPC server (``serve_grpc``)
    passes silently; a port that takes connections but does not speak gRPC, one that answers HTTP/1, and a port
    nobody listens on each give a warning (the command then goes on without the viewer)."""
    import socket
    import threading

    from orbiter_ros.adapters.rerun_log import check_viewer_url, viewer_warning
    from orbiter_ros.errors import OrbiterError

    for bad in ("notaurl", "http://127.0.0.1:9876/proxy", "rerun+http://127.0.0.1:notaport/proxy"):
        with pytest.raises(OrbiterError, match="is not a Rerun viewer URL"):
            check_viewer_url(bad)
    assert check_viewer_url("rerun+http://10.1.2.3:9000/proxy") == ("10.1.2.3", 9000)
    assert check_viewer_url("rerun://example.org/proxy") == ("example.org", 9876)
    with grpc_viewer() as url:
        assert viewer_warning(url) is None
    with socket.socket() as mute:  # the kernel takes the connection; nobody answers
        mute.bind(("127.0.0.1", 0))
        mute.listen()
        port = mute.getsockname()[1]
        w = viewer_warning(f"rerun+http://127.0.0.1:{port}/proxy")
        assert w is not None and "does not answer as a Rerun viewer" in w
    w = viewer_warning(f"rerun+http://127.0.0.1:{port}/proxy")  # closed now
    assert w is not None and f"127.0.0.1:{port}" in w and "no Rerun viewer answers" in w
    with socket.socket() as http1:
        http1.bind(("127.0.0.1", 0))
        http1.listen()

        def answer() -> None:
            c, _ = http1.accept()
            with c:
                c.recv(64)
                c.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")

        th = threading.Thread(target=answer, daemon=True)
        th.start()
        w = viewer_warning(f"rerun+http://127.0.0.1:{http1.getsockname()[1]}/proxy")
        th.join(5)
        assert w is not None and "not as a Rerun viewer" in w and "HTTP/1.1" in w


def test_replay_rejects_a_bad_viewer_url(tmp_path: Path) -> None:
    """Before any work: exit 2, one line naming the URL, nothing written (was a Rerun RuntimeError traceback)."""
    out = tmp_path / "r"
    p = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", "--connect", "notaurl", "--out", str(out),
                        "--quiet"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "'notaurl' is not a Rerun viewer URL" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("peer", ["closed", "mute"])
def test_replay_does_not_wait_for_a_viewer_that_is_not_there(peer: str, tmp_path: Path) -> None:
    """``orbiter replay --connect`` with nothing listening (``closed``), or a port that takes the connection and
    never answers (``mute``): one warning saying the recording goes to the ``.rrd`` only, and a whole ``.rrd``
    (before: against nothing, Rerun stalled ~5 s at the start and ~35 s at the close, printed its own ERROR lines,
    and the replay ended with a second warning; against a mute port, Rerun's ``set_sinks`` never returned)."""
    import json

    out = tmp_path / "r"
    with no_viewer(peer) as url:
        p = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", "--connect", url, "--out", str(out),
                            "--quiet", "--max-samples", "600"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and url in lines[0] and "not streaming to it" in lines[0], p.stderr
    assert str(out / "recording.rrd") in lines[0]
    assert json.loads((out / "summary.json").read_text()).get("warnings", []) == []
    entities = read_rrd(out / "recording.rrd")
    z_um = column(entities["/model/wobble/z_o_um"], "Scalars:scalars")
    assert z_um.shape == (600, 1) and np.isfinite(z_um).all()


def test_replay_streams_to_a_real_viewer_without_a_word(tmp_path: Path) -> None:
    """A Rerun gRPC server that answers (``serve_grpc``, what a viewer runs): no warning, exit 0, the ``.rrd`` too."""
    with grpc_viewer() as url:
        p = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", "--connect", url, "--out",
                            str(tmp_path / "r"), "--quiet", "--max-samples", "300"], capture_output=True, text=True,
                           timeout=300)
    assert p.returncode == 0 and p.stderr.strip() == "", p.stderr
    assert (tmp_path / "r" / "recording.rrd").stat().st_size > 0


def test_spawn_without_a_display_or_a_working_viewer_writes_the_rrd(tmp_path: Path) -> None:
    """``orbiter replay --spawn`` where no viewer window can open: with no display, one warning and the ``.rrd``
    (before: the viewer exited at once, Rerun stalled the replay ~47 s with its ERROR lines, and without the venv's
    ``bin`` on PATH it was a RuntimeError traceback); with a display that is not there (``DISPLAY=:99``) the viewer
    is really started, does not answer, and the same follows. A viewer already answering on the port is used."""
    from orbiter_ros.adapters.rerun_log import spawn_viewer

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PATH"] = "/usr/bin:/bin"  # the viewer executable is found next to Python all the same
    # with DISPLAY=:99 the viewer either never answers or answers once (its gRPC server is up before its window)
    # and exits; both are given up, as "did not answer"
    for extra, words in (({}, "no display here"), ({"DISPLAY": ":99"}, "did not answer")):
        out = tmp_path / f"r{len(extra)}"
        p = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", "--spawn", "--out", str(out), "--quiet",
                            "--max-samples", "300"], capture_output=True, text=True, timeout=300, env={**env, **extra})
        assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
        ours = [ln for ln in p.stderr.splitlines() if ln.startswith("orbiter replay: warning: ")]
        assert len(ours) == 1 and "not spawning a Rerun viewer" in ours[0] and words in ours[0], p.stderr
        z_um = column(read_rrd(out / "recording.rrd")["/model/wobble/z_o_um"], "Scalars:scalars")
        assert z_um.shape == (300, 1)
    with grpc_viewer() as url:
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        assert spawn_viewer(port) == (url, None)
