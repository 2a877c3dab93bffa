"""The one pipeline: ingest → dynamics → monitor, shared by the ROS nodes and the offline replay.

Each stage is an object with a ``process(chunk) -> chunk`` step contract over chunks of ``N >= 1``
consecutive samples (``orbiter_ros.records``). The node shells call the stages with one sample per
message; the offline replay calls them with thousands. A stage's output for a sample does not
depend on how the stream was chunked, so ROS replay and offline replay give the same numbers
(``test/test_ros_suite.py`` checks it to 1e-12).

Bad samples raise :class:`orbiter_ros.errors.InputDataError` naming the channel and the sample's
stamp; the offline replay stops with that message (non-zero exit), a node publishes it as a
diagnostic and drops the sample (nothing is published from bad data). Recoverable oddities
(gaps in the stream, crank-angle jumps, a stopped shaft) are appended to ``stage.notes`` and the
stage carries on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orbiter_ros.contract import PROBE_MAX_M, implausible_pressures, pressure_problem
from orbiter_ros.errors import InputDataError
from orbiter_ros.model.design import Design
from orbiter_ros.model.reconstruct import CausalReconstruction
from orbiter_ros.model.statics import static_equilibrium
from orbiter_ros.model.wobble import ContactEventDetector, tilt
from orbiter_ros.records import (
    FAMILIES,
    LOAD_COLUMNS,
    ContactEvent,
    LoadChunk,
    MonitorChunk,
    RigChunk,
    StateChunk,
)


def _stamp(ns: int) -> str:
    return f"stamp {ns * 1e-9:.6f} s"


def check_pressures(stamp_ns: np.ndarray, names: Sequence[str], p_pa: np.ndarray, topic: str) -> None:
    """Raise InputDataError at the first implausible pressure, naming the channel and the sample, with the reason of
    :func:`~orbiter_ros.contract.pressure_problem` (not finite, not positive, outside 5 kPa to 20 MPa absolute)."""
    bad = implausible_pressures(p_pa)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        v = float(p_pa[i, j])
        raise InputDataError(f"{topic}: channel {names[j]!r}, {_stamp(int(stamp_ns[i]))}: pressure {v!r} Pa "
                             f"is {pressure_problem(v)}")


class IngestStage:
    """Pressures → forcing functions ``F_z, M_x, M_y`` (+ in-plane terms) about ``O_o`` (paper §4.2, Fig. 6).

    ``source``: ``"transducers"`` (rig transducer channels + backchamber) or ``"chambers"``
    (per-chamber pressures + backchamber). The shaft's angular acceleration (for the hub
    reaction's tangential inertia) is the backward difference of the shaft speed over the sample
    interval (carried across chunks).
    """

    def __init__(self, design: Design, pressure_names: Sequence[str], source: str = "transducers",
                 topic: str = "/rig/pressures") -> None:
        from orbiter_ros.model.loads import LoadModel

        self.design = design
        self.names = tuple(pressure_names)
        self.source = source
        self.topic = topic
        self.model = LoadModel(design)
        if "backchamber" not in self.names:
            raise InputDataError(f"{topic}: no 'backchamber' channel (channels: {', '.join(self.names)})")
        self._i_bc = self.names.index("backchamber")
        self._i_suction = self.names.index("suction") if "suction" in self.names else None
        self._i_discharge = self.names.index("discharge") if "discharge" in self.names else None
        if source == "transducers":
            want = [t.name for t in design.instrumentation.transducers]
        else:
            want = [n for n in self.names if n not in ("backchamber", "suction", "discharge")]
        missing = [n for n in want if n not in self.names]
        if missing:
            raise InputDataError(f"{topic}: missing channel(s) {', '.join(missing)} required by the design")
        self._cols = [(n, self.names.index(n)) for n in want]
        self._prev: tuple[int, float] | None = None
        self._tcols = [j for _, j in self._cols]
        self._recon = self._new_recon()

    def _new_recon(self) -> CausalReconstruction | None:
        if self.source != "transducers":
            return None
        return CausalReconstruction(self.model.transducers, tuple(n for n, _ in self._cols))

    def reset(self) -> None:
        self._prev = None
        self._recon = self._new_recon()

    def warm_up(self) -> None:
        """Run one plausible sample through the stage and reset it: compiled kernels load now, not at sample 1."""
        n = len(self.names)
        p = np.full((1, n), 1.0e6)
        self.process(RigChunk(np.zeros(1, np.int64), np.zeros(1), np.zeros(1), np.zeros(1), self.names, p))
        self.reset()

    def check(self, rig: RigChunk) -> None:
        """Raise InputDataError naming the first bad pressure, crank angle or shaft speed (changes nothing)."""
        check_pressures(rig.stamp_ns, rig.pressure_names, rig.pressures_pa, self.topic)
        om = rig.omega_rad_s
        if not np.isfinite(om).all() or not np.isfinite(rig.crank_rad).all():
            i = int(np.flatnonzero(~(np.isfinite(om) & np.isfinite(rig.crank_rad)))[0])
            raise InputDataError(f"/rig/crank: {_stamp(int(rig.stamp_ns[i]))}: crank angle or shaft speed not finite")
        th = rig.crank_rad
        out = (th < -1e-9) | (th > 2 * math.pi + 1e-9)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise InputDataError(f"/rig/crank: position[0] (crank angle), {_stamp(int(rig.stamp_ns[i]))}: "
                                 f"{float(th[i]):g} rad is outside [0, 2 pi) (the contract's wrapped crank angle)")
        if (om < 0).any():
            i = int(np.flatnonzero(om < 0)[0])
            raise InputDataError(f"/rig/crank: velocity[0] (shaft speed), {_stamp(int(rig.stamp_ns[i]))}: "
                                 f"{float(om[i]):g} rad/s is negative (reverse rotation is outside the model)")

    def process(self, rig: RigChunk) -> LoadChunk:
        """Loads for every sample of ``rig`` (raises InputDataError on a bad pressure, crank angle or speed)."""
        self.check(rig)
        om = rig.omega_rad_s
        alpha = self._alpha(rig.stamp_ns, om)
        p = {n: rig.pressures_pa[:, j] for n, j in self._cols}
        pbc = rig.pressures_pa[:, self._i_bc]
        if self._recon is not None:
            P = np.empty((len(rig), len(self.model.channels)))
            P[:, :-1] = self._recon.pressures(
                rig.crank_rad, rig.pressures_pa[:, self._tcols],
                None if self._i_suction is None else rig.pressures_pa[:, self._i_suction],
                None if self._i_discharge is None else rig.pressures_pa[:, self._i_discharge])
            P[:, -1] = pbc
            ls = self.model.from_pressure_matrix(rig.crank_rad, P, om, alpha)
        else:
            ls = self.model.from_chamber_pressures(rig.crank_rad, p, pbc, omega_rad_s=om, alpha_rad_s2=alpha)
        values = np.column_stack([np.asarray(getattr(ls.total, c), dtype=np.float64) for c in LOAD_COLUMNS])
        return LoadChunk(rig.stamp_ns, rig.t_s, rig.crank_rad, om, values)

    def _alpha(self, stamp_ns: np.ndarray, om: np.ndarray) -> np.ndarray:
        prev_ns = np.empty_like(stamp_ns)
        prev_om = np.empty_like(om)
        prev_ns[1:], prev_om[1:] = stamp_ns[:-1], om[:-1]
        if self._prev is None:
            prev_ns[0], prev_om[0] = stamp_ns[0], om[0]
        else:
            prev_ns[0], prev_om[0] = self._prev
        self._prev = (int(stamp_ns[-1]), float(om[-1]))
        dt = (stamp_ns - prev_ns).astype(np.float64) * 1e-9
        # an absurd speed step over a tiny interval overflows to ±inf: the loads become non-finite and the
        # dynamics stage rejects the sample by name (no warning noise here)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            a = np.where(dt > 0, (om - prev_om) / np.where(dt > 0, dt, 1.0), 0.0)
        return a


@dataclass
class DynamicsJob:
    """A chunk prepared for the solver (:meth:`DynamicsStage.prepare`): its loads, the solver's input
    (``None`` for an empty chunk) and the notes made while preparing it."""

    loads: LoadChunk
    X: np.ndarray | None
    notes: list[str]


class SpeedUnitCheck:
    """The shaft speed's unit, checked against the crank angle's own advance (``/rig/crank``: ``position[0]``
    rad, ``velocity[0]`` rad/s).

    For each sample after the first, the ratio of the angle's advance (wrapped to (−π, π]) to the speed's
    trapezoidal advance over the interval; the median of the first :attr:`SAMPLES` ratios where the angle
    advances :attr:`MIN_ADVANCE_RAD` to 170° per sample (≥ 15 Hz at 1080 Hz: slow start-up samples, a lagging
    speed filter and encoder quantisation would bias it) must lie in :attr:`LIMITS`. A speed in Hz gives 2π, in
    rpm 2π/60, in deg/s π/180. An angle in revolutions gives 1/(2π), an encoder counting the other way −1
    (:attr:`ANGLES`): their angles never advance 5–170°, so the same median over the first samples whose *speed*
    advances that much decides these two (only these: on a start-up a speed in rpm reaches that window first at
    a few Hz, where the lag biases the ratio). Each makes every output of the model wrong (the orbiting inertia
    ``m r_o Ω²``, the hub reaction, the step count, the phase of the loads) without a word, or with a "crank-angle
    jump" note at every sample. Streaming: the ratios carry over chunks; decided once.
    """

    SAMPLES = 32
    MIN_ADVANCE_RAD = math.radians(5.0)
    LIMITS = (0.5, 2.0)
    UNITS = ((2.0 * math.pi, "in Hz (rev/s)"), (2.0 * math.pi / 60.0, "in rpm"), (math.pi / 180.0, "in deg/s"))
    ANGLES = ((1.0 / (2.0 * math.pi), "the crank angle position[0] is in revolutions (0 to 1) rather than rad?"),
              (-1.0, "the crank angle runs backwards against the shaft speed: the encoder counts the other way, or the "
                     "speed's sign is flipped?"))

    def __init__(self) -> None:
        self._ratios: list[float] = []
        self._by_speed: list[float] = []  # the same ratios, of the samples picked by the speed's advance
        self.error: str | None = None
        """Set once the speed is found out of step with the angle: the reason (names the field and sample)."""
        self.decided = False

    def update(self, stamp_ns: np.ndarray, th: np.ndarray, th_prev: np.ndarray, om: np.ndarray, om_prev: np.ndarray,
               dt_s: np.ndarray, valid: np.ndarray) -> str | None:
        """Feed samples (each with the one before it: ``th_prev``, ``om_prev``, ``dt_s``; ``valid``: it has one and
        no gap is between them); returns :attr:`error` (None while it is not known to be wrong)."""
        if self.decided:
            return self.error
        a = th - th_prev
        a = a - 2.0 * np.pi * np.floor((a + np.pi) / (2.0 * np.pi))
        pr = 0.5 * (om + om_prev) * dt_s
        lo, hi = self.MIN_ADVANCE_RAD, math.radians(170.0)
        base = valid & (pr > 0)
        idx = np.flatnonzero(base & (a >= lo) & (a <= hi))[: self.SAMPLES - len(self._ratios)]
        self._ratios.extend((a[idx] / pr[idx]).tolist())
        jdx = np.flatnonzero(base & (pr >= lo) & (pr <= hi))[: self.SAMPLES - len(self._by_speed)]
        self._by_speed.extend((a[jdx] / pr[jdx]).tolist())
        if len(self._ratios) >= self.SAMPLES:  # picked by the angle's advance: decides
            self.decided = True
            m = float(np.median(self._ratios))
            if self.LIMITS[0] <= m <= self.LIMITS[1]:
                return None
            guess = next((f"the speed is {u} rather than rad/s?" for f, u in self.UNITS if abs(m / f - 1.0) < 0.15),
                         None)
            return self._fail(stamp_ns, om, int(idx[-1]), m, guess)
        if len(self._by_speed) == self.SAMPLES and len(jdx):  # picked by the speed's: an angle that does not advance
            m = float(np.median(self._by_speed))  # 5-170 deg while the speed says it does (a unit, a direction)
            guess = next((u for f, u in self.ANGLES if abs(m / f - 1.0) < 0.15), None)
            if guess is not None:
                self.decided = True
                return self._fail(stamp_ns, om, int(jdx[-1]), m, guess)
        return None

    def _fail(self, stamp_ns: np.ndarray, om: np.ndarray, i: int, m: float, guess: str | None) -> str:
        """Set :attr:`error` for the ratio ``m`` (median), at sample ``i`` of this update."""
        why = guess or "a scaling error, or speed and angle from different sources?"
        self.error = (f"/rig/crank: {_stamp(int(stamp_ns[i]))}: the shaft speed velocity[0] = {float(om[i]):g} rad/s "
                      f"does not match the crank angle position[0], which advances {m:.4g} times as fast (median of "
                      f"{self.SAMPLES} samples): {why} The rig contract: the crank angle in rad, in [0, 2 pi) and "
                      "growing with the shaft's rotation, the shaft speed in rad/s")
        return self.error


class DynamicsStage:
    """The constrained Newmark solver in lock-step with the crank samples (paper §2.4, §3).

    Each sample advances the solver exactly to that sample's time (sub-stepping internally), with
    the loads of that sample. The first sample after construction or :meth:`reset` starts the
    solver at rest in the static equilibrium under that sample's loads (``orbiter_ros.model.statics``;
    ``start_from_equilibrium=False``: at ``q = 0``), so a replay does not begin with an artificial impact.
    """

    GAP_SAMPLES = 20
    """A sample interval longer than this many nominal periods is noted as a gap (and bridged)."""
    CRANK_JUMP_RAD = math.radians(20.0)
    """A crank advance differing from the shaft speed's (trapezoidal) prediction by more than this (rad)
    is noted as a crank-angle jump; the solver spreads the difference over the sample interval."""

    def __init__(self, design: Design, scheme: str | None = None, sample_rate_hz: float | None = None,
                 start_from_equilibrium: bool = True) -> None:
        from orbiter_ros.contract import SAMPLE_RATE_HZ
        from orbiter_ros.model.solver import OrbiterSolver

        self.design = design
        self.solver = OrbiterSolver(design, scheme=scheme or design.solver.scheme)
        self.period_s = 1.0 / (sample_rate_hz or SAMPLE_RATE_HZ)
        self.start_from_equilibrium = start_from_equilibrium
        self.notes: list[str] = []
        self._started = False
        self._last_ns = -1
        self._last_crank = (0.0, 0.0)
        self.speed_unit = SpeedUnitCheck()

    def reset(self) -> None:
        self._started = False
        self._last_ns = -1
        self.speed_unit = SpeedUnitCheck()

    def warm_up(self) -> None:
        """Advance over two dummy samples and reset: the compiled solver loads now, not at sample 1."""
        z = np.zeros((2, len(LOAD_COLUMNS)))
        self.process(LoadChunk(np.array([1, 2], np.int64), np.array([0.0, 1e-3]), np.zeros(2), np.zeros(2), z))
        self.reset()
        self.notes.clear()

    def check_stamps(self, stamp_ns: np.ndarray, last_ns: int | None = None) -> None:
        """Raise InputDataError at the first repeated or out-of-order stamp (changes nothing); ``last_ns``: the
        stamp before the chunk (default: the last one this stage processed)."""
        if len(stamp_ns) == 0:
            return
        prev = np.concatenate([[self._last_ns if last_ns is None else last_ns], stamp_ns[:-1]])
        bad = stamp_ns <= prev
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            kind = "repeated" if stamp_ns[i] == prev[i] else "out-of-order"
            raise InputDataError(f"/rig/crank: {_stamp(int(stamp_ns[i]))}: {kind} stamp "
                                 f"(previous {_stamp(int(prev[i]))})")

    def process(self, loads: LoadChunk) -> StateChunk:
        """States for every sample of ``loads`` (which carries each sample's crank angle and speed); the notes
        made stay in ``self.notes``."""
        job = self.prepare(loads)
        state = self.finish(job, self.run(job))
        self.notes = job.notes  # (prepare took them, with any not yet taken)
        return state

    def prepare(self, loads: LoadChunk) -> DynamicsJob:
        """Everything before the solver call: the checks (stamps, finite loads), the notes (gaps, crank jumps,
        a stopped shaft), the start at the first sample, the solver's input. Raises InputDataError."""
        n = len(loads)
        st = loads.stamp_ns
        if n == 0:
            return DynamicsJob(loads, None, [])
        self.check_stamps(st)
        prev = np.concatenate([[self._last_ns], st[:-1]])
        F = loads.values[:, :3]
        if not np.isfinite(F).all():
            i = int(np.flatnonzero(~np.isfinite(F).all(axis=1))[0])
            raise InputDataError(f"/orbiter/loads: {_stamp(int(st[i]))}: non-finite load")
        if not self._started:
            th0, om0 = float(loads.crank_rad[0]), float(loads.omega_rad_s[0])
            q0 = None
            if self.start_from_equilibrium:
                q0, _ = static_equilibrium(self.design, self.solver.constraints, th0, om0,
                                           float(F[0, 0]), float(F[0, 1]), float(F[0, 2]))
            self.solver.reset(float(loads.t_s[0]), th0, om0, q=q0)
            self._started = True
        dt_s = (st - prev).astype(np.float64) * 1e-9
        for i in (int(k) for k in np.flatnonzero(dt_s > self.GAP_SAMPLES * self.period_s)):
            if prev[i] >= 0:
                self.notes.append(f"gap of {dt_s[i] * 1e3:.1f} ms before {_stamp(int(st[i]))}: bridged")
        self._note_crank(st, loads.crank_rad, loads.omega_rad_s, dt_s, prev >= 0)
        self._last_ns = int(st[-1])
        self._last_crank = (float(loads.crank_rad[-1]), float(loads.omega_rad_s[-1]))
        notes, self.notes = self.notes, []  # (with any not yet taken)
        return DynamicsJob(loads, self.solver.pack(loads.t_s, loads.crank_rad, loads.omega_rad_s, F), notes)

    def run(self, job: DynamicsJob) -> Any:
        """The solver call (compiled, releases the GIL: may run on another thread while :meth:`prepare` takes
        the next chunk); its packed outputs. Raises SolverError."""
        return None if job.X is None else self.solver.run_packed(job.X)

    def finish(self, job: DynamicsJob, packed: Any) -> StateChunk:
        """The states of a job from :meth:`run`'s outputs (its notes are in ``job.notes``)."""
        if job.X is None:
            return self._empty()
        res = self.solver.unpack(job.X, packed)
        lo = job.loads
        return StateChunk(lo.stamp_ns, lo.t_s, lo.crank_rad, lo.omega_rad_s, res.q, res.qd, res.qdd,
                          res.contact_force_N, res.min_gap_m, res.active_points, res.energy_J)

    def _note_crank(self, st: np.ndarray, th: np.ndarray, om: np.ndarray, dt_s: np.ndarray,
                    has_prev: np.ndarray) -> None:
        """Notes (carry on) for crank-angle jumps and a stopped shaft (speed 0 rad/s) in a chunk; InputDataError
        for a shaft speed out of step with the angle (:class:`SpeedUnitCheck`)."""
        th_p = np.concatenate([[self._last_crank[0]], th[:-1]])
        om_p = np.concatenate([[self._last_crank[1]], om[:-1]])
        near = has_prev & (dt_s <= self.GAP_SAMPLES * self.period_s)
        err = self.speed_unit.update(st, th, th_p, om, om_p, dt_s, near)
        if err is not None:
            raise InputDataError(err)
        r = th - (th_p + 0.5 * (om + om_p) * dt_s)
        r = r - 2.0 * np.pi * np.floor((r + np.pi) / (2.0 * np.pi))
        jump = near & (np.abs(r) > self.CRANK_JUMP_RAD)
        stop = (om == 0.0) & ((om_p != 0.0) | ~has_prev)
        for i in (int(k) for k in np.flatnonzero(jump | stop)):
            if jump[i]:
                self.notes.append(f"crank-angle jump of {math.degrees(r[i]):+.1f} deg (beyond the shaft speed's "
                                  f"advance) at {_stamp(int(st[i]))}: continued")
            if stop[i]:
                self.notes.append(f"shaft stopped (speed 0 rad/s) at {_stamp(int(st[i]))}: continued")

    def _empty(self) -> StateChunk:
        z = np.zeros((0, 3))
        zf = np.zeros((0, len(FAMILIES)))
        return StateChunk(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0), z, z, z, zf, zf,
                          np.zeros((0, len(FAMILIES)), np.int64))


class MonitorStage:
    """Wobble, contact events and model-vs-measured from the proximity probes (paper Fig. 7)."""

    def __init__(self, design: Design, probe_names: Sequence[str] = (), event_threshold_N: float = 1e-3) -> None:
        self.design = design
        pos = {p.name: (p.x_m, p.y_m) for p in design.instrumentation.probes}
        unknown = [n for n in probe_names if n not in pos]
        if unknown:
            raise InputDataError(f"/rig/probes: channel(s) {', '.join(unknown)} not in the design's instrumentation")
        self.probe_names = tuple(probe_names)
        self.probe_xy = np.array([pos[n] for n in self.probe_names]) if self.probe_names else np.zeros((0, 2))
        if len(self.probe_names) >= 3:
            from orbiter_ros.model.probes import check_probe_layout

            check_probe_layout(self.probe_xy)
        self.events = ContactEventDetector(FAMILIES, event_threshold_N)

    @property
    def has_probes(self) -> bool:
        return len(self.probe_names) >= 3

    def check_probes(self, stamp_ns: np.ndarray, probes_m: np.ndarray | None) -> None:
        """Raise InputDataError naming the first non-finite or implausible (|value| > :data:`PROBE_MAX_M`) probe
        reading (changes nothing)."""
        if not self.has_probes or probes_m is None:
            return
        if not np.isfinite(probes_m).all():
            i, j = (int(v) for v in np.argwhere(~np.isfinite(probes_m))[0])
            raise InputDataError(f"/rig/probes: channel {self.probe_names[j]!r}, {_stamp(int(stamp_ns[i]))}: "
                                 "value not finite")
        if (np.abs(probes_m) > PROBE_MAX_M).any():
            i, j = (int(v) for v in np.argwhere(np.abs(probes_m) > PROBE_MAX_M)[0])
            raise InputDataError(f"/rig/probes: channel {self.probe_names[j]!r}, {_stamp(int(stamp_ns[i]))}: "
                                 f"{float(probes_m[i, j]):g} m is more than {PROBE_MAX_M * 1e3:g} mm of axial "
                                 "travel: in mm or um rather than m, or the probe not zeroed at the seated reference? "
                                 "The rig contract's probe readings are m")

    def process(self, state: StateChunk, probes_m: np.ndarray | None = None) -> MonitorChunk:
        mag, ang = tilt(state.q)
        meas = err = None
        if self.has_probes and probes_m is not None:
            self.check_probes(state.stamp_ns, probes_m)
            from orbiter_ros.model.geometry import orbit_centre_m
            from orbiter_ros.model.probes import reconstruct_q

            cx, cy = orbit_centre_m(self.design.wrap, state.crank_rad)
            meas = reconstruct_q(probes_m, self.probe_xy, np.column_stack([cx, cy]))
            err = state.q - meas
        ev = self.events.update(state.t_s, state.crank_rad, state.contact_force_N)
        return MonitorChunk(state.stamp_ns, state.t_s, state.crank_rad, mag, ang, state.q[:, 0].copy(), meas, err, ev)

    def finish(self) -> list[ContactEvent]:
        """Episodes still open at the end of the stream."""
        return self.events.flush()

    def warm_up(self) -> None:
        """One dummy sample through the stage (probe reconstruction included), then a fresh event detector."""
        z = np.zeros((1, 3))
        zf = np.zeros((1, len(FAMILIES)))
        st = StateChunk(np.zeros(1, np.int64), np.zeros(1), np.zeros(1), np.zeros(1), z, z, z, zf, zf,
                        np.zeros((1, len(FAMILIES)), np.int64))
        self.process(st, np.zeros((1, len(self.probe_names))) if self.has_probes else None)
        self.events = ContactEventDetector(FAMILIES, self.events.threshold_N)


@dataclass
class PipelineOutput:
    """What one chunk produced at every stage."""

    rig: RigChunk
    loads: LoadChunk
    state: StateChunk
    monitor: MonitorChunk
    notes: list[str] = field(default_factory=list)


class Pipeline:
    """ingest → dynamics → monitor over a stream of :class:`RigChunk`.

    :meth:`process` runs a chunk through all three: :meth:`front` (every stage's raw-input checks, then
    ingest), :meth:`dynamics_step` and :meth:`back` (monitor). The offline replay runs the same steps, chunks
    in sample order, with only the solver call (:meth:`DynamicsStage.run`: compiled, it releases the GIL)
    on a worker thread; the numbers are those of :meth:`process`.
    """

    def __init__(self, design: Design, pressure_names: Sequence[str], probe_names: Sequence[str] = (),
                 source: str = "transducers", scheme: str | None = None) -> None:
        self.design = design
        topic = "/rig/pressures" if source == "transducers" else "/rig/chamber_pressures"
        self.ingest = IngestStage(design, pressure_names, source, topic)
        self.dynamics = DynamicsStage(design, scheme)
        self.monitor = MonitorStage(design, probe_names)
        self._front_ns = -1  # the last stamp through front()

    def warm_up(self) -> None:
        """Each stage's :meth:`warm_up` (a dummy sample, then reset): the compiled kernels load now, not in the
        first chunk (numba's first cache load in a process takes ~0.3 s)."""
        self.ingest.warm_up()
        self.dynamics.warm_up()
        self.monitor.warm_up()

    def front(self, rig: RigChunk) -> LoadChunk:
        """Every stage's raw-input checks (pressures, crank, stamps, probes), then ingest: the loads.

        The checks come first, so a bad sample raises before any stage has changed its state
        (:meth:`split_front` relies on it).
        """
        self.ingest.check(rig)
        self.dynamics.check_stamps(rig.stamp_ns, self._front_ns)
        self.monitor.check_probes(rig.stamp_ns, rig.probes_m)
        loads = self.ingest.process(rig)
        if len(rig):
            self._front_ns = int(rig.stamp_ns[-1])
        return loads

    def dynamics_step(self, loads: LoadChunk) -> tuple[StateChunk, list[str]]:
        """The dynamics stage on ``loads``: the states and the notes it made (gaps, jumps, stops)."""
        job = self.dynamics.prepare(loads)
        return self.dynamics.finish(job, self.dynamics.run(job)), job.notes

    def back(self, rig: RigChunk, loads: LoadChunk, state: StateChunk, notes: list[str]) -> PipelineOutput:
        """The monitor stage: the chunk's whole output."""
        return PipelineOutput(rig, loads, state, self.monitor.process(state, rig.probes_m), notes)

    def process(self, rig: RigChunk) -> PipelineOutput:
        loads = self.front(rig)
        state, notes = self.dynamics_step(loads)
        return self.back(rig, loads, state, notes)

    def split_front(self, rig: RigChunk) -> tuple[RigChunk | None, InputDataError | None]:
        """The samples before the first bad one, and that sample's error (``None`` when all are good).

        :meth:`front` checks the raw input of every stage before it changes any state, so a chunk that fails
        on bad input can be cut at its first bad sample and the good prefix processed: a replay that stops on
        bad input keeps every sample before it. Found by bisection over :meth:`front` on a throw-away copy of
        the ingest stage (the dynamics and monitor stages are only read, so this can run while the dynamics
        stage works on an earlier chunk). A load made non-finite from finite inputs is rejected later, by the
        dynamics stage, and stops the replay with that chunk.
        """
        import copy

        def fails(chunk: RigChunk) -> InputDataError | None:
            probe = copy.copy(self)
            probe.ingest = copy.deepcopy(self.ingest)
            try:
                probe.front(chunk)
            except InputDataError as e:
                return e
            return None

        err = fails(rig)
        if err is None:
            return rig, None
        lo, hi = 0, len(rig)  # rig[:lo] passes, rig[:hi] fails with err
        while hi - lo > 1:
            mid = (lo + hi) // 2
            e = fails(rig.slice(0, mid))
            if e is None:
                lo = mid
            else:
                hi, err = mid, e
        return (rig.slice(0, lo) if lo > 0 else None), err

    def finish(self) -> list[ContactEvent]:
        return self.monitor.finish()
