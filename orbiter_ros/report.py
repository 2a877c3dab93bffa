"""The replay report: bounded accumulation of the pipeline's chunks, the summary, and the plots.

:class:`ReportAccumulator` takes the chunks of a run (:mod:`orbiter_ros.records`) and keeps only
bounded state: the last ``keep_revolutions`` revolutions at full resolution (for the plots, also
capped at ``max_samples``), per-revolution statistics of the last ``max_revolution_stats``
revolutions, the whole run's per-revolution trend in at most ``max_trend_points`` points, and
running totals over the whole run (counts, maxima, sums of squared errors). Its memory does not
grow with the bag length.

Outputs (paper §4, Fig. 5–7 analogues), written by :meth:`ReportAccumulator.write`:

- ``pressures.png``: pressure channels vs crank angle, last revolutions (Fig. 5);
- ``loads.png``: the forcing functions ``F_z``, ``M_x``, ``M_y`` about ``O_o`` vs crank angle (Fig. 6);
- ``wobble.png``: tilt trajectory ``θx``–``θy``, tilt magnitude and ``z_o`` vs crank angle, model and
  measured together (Fig. 7);
- ``revolutions.png``: per-revolution trends over the whole run (shaft speed, max tilt and the ``z_o`` band,
  model and measured, contact duty per family; the partial first and last revolutions marked): a start-up
  transient at a glance (:class:`RevolutionTrend`, bounded: consecutive revolutions fold into one point once a
  run outgrows it);
- ``orders.png``: the wobble by crank order, model and measured: the amplitude of ``z_o``, ``θx``, ``θy`` at
  orders 1, 2, ... of the crank angle, the synchronous average of the last whole revolutions
  (:class:`~orbiter_ros.model.wobble.OrderAnalyzer`);
- ``startup.png``: a start-up only, its start at full resolution vs time, the lift-off from the crank case and each
  family's first contact marked (:meth:`ReportAccumulator.startup_window`, bounded to its first samples);
- ``summary.json``: :meth:`ReportAccumulator.summary`, with each family's first closing and last opening and the
  lift-off, the model's and the probes' (:meth:`ReportAccumulator.contact_changes`).

Several replays side by side: :func:`plot_runs` (``runs.png`` of ``orbiter replay BAG BAG ...``). The plots can be
drawn half in a second process (:class:`PlotWorker`), to the same bytes.

Revolutions are counted on the *unwrapped* crank angle (:class:`CrankCounter`): revolution ``n``
holds the samples with ``2πn <= θ_cum < 2π(n+1)``, so revolutions start at crank angle 0. The first
and the last revolution of a run are usually partial (``complete: false`` in the statistics).

No ROS or Rerun imports; matplotlib (Agg) only in the plot functions.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.errors import InputDataError
from orbiter_ros.model.design import Design
from orbiter_ros.model.wobble import OrderAnalyzer
from orbiter_ros.records import FAMILIES, LOAD_COLUMNS, ContactEvent, LoadChunk, MonitorChunk, RigChunk, StateChunk

F64 = NDArray[np.float64]
TWO_PI = 2.0 * math.pi
COORDS = ("z_o_m", "theta_x_rad", "theta_y_rad")
PLOT_FILES = {"pressures": "pressures.png", "loads": "loads.png", "wobble": "wobble.png",
              "revolutions": "revolutions.png", "orders": "orders.png", "startup": "startup.png"}
"""The PNGs :meth:`ReportAccumulator.write` can write, by name (a plot with nothing to draw is not written)."""
SUMMARY_FILE = "summary.json"


def write_summary(out_dir: Path, summary: dict[str, Any]) -> Path:
    """``summary`` as ``out_dir/summary.json`` (indented JSON, strict: a NaN is an error, never written)."""
    p = out_dir / SUMMARY_FILE
    p.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return p


START_PRESSURES = ("backchamber", "suction", "discharge")
"""The rig's pressure channels ``startup.png`` draws (those the rig has)."""
_ERR_BLOCK = 4096
"""Samples per block of the model-vs-measured squared-error sums (blocks of the run, not of its chunks)."""
ORDER_MAX = 12
"""Crank orders summed per revolution (``orders.png`` and ``summary.json`` show those below the Nyquist order)."""
ORDER_REVOLUTIONS = 50
"""The last whole revolutions whose order coefficients are averaged (synchronously) for the report."""


def orders_shown(pieces: Any) -> Any:
    """The highest crank order shown for windows of ``pieces`` sample intervals (an int or an array of them): the
    Nyquist order of the sampling, half the samples in a revolution, at most :data:`ORDER_MAX` (0: none)."""
    return np.minimum(ORDER_MAX, np.asarray(pieces) // 2)


class CrankCounter:
    """Unwraps a crank-angle stream (wrapped to ``[0, 2π)`` or already continuous) across chunks.

    Assumes less than half a turn between consecutive samples (true at the rig's 1080 Hz up to
    1080 Hz shaft speed). The cumulative angle is ``numpy.unwrap`` of the whole stream (it starts at
    the first sample's angle, so revolution ``floor(θ_cum / 2π)`` changes when the crank passes 0),
    to the last bit whatever the chunking: numpy's corrections, summed in stream order.
    """

    def __init__(self) -> None:
        self._last_wrapped: float | None = None
        self._last_cum = 0.0
        self._correction = 0.0  # the running sum of numpy.unwrap's corrections

    def unwrap(self, crank_rad: F64) -> F64:
        """Cumulative crank angle (rad) of the samples ``crank_rad`` (continuing from the last call)."""
        a = np.asarray(crank_rad, dtype=np.float64)
        if a.size == 0:
            return a.copy()
        head = float(a[0]) if self._last_wrapped is None else self._last_wrapped
        dd = np.diff(np.concatenate([[head], a]))
        ddmod = np.mod(dd + math.pi, TWO_PI) - math.pi  # numpy.unwrap (period 2π, discont π)
        np.copyto(ddmod, math.pi, where=(ddmod == -math.pi) & (dd > 0))
        pc = ddmod - dd
        np.copyto(pc, 0.0, where=np.abs(dd) < math.pi)
        corr = np.cumsum(np.concatenate([[self._correction], pc]))[1:]  # sequential, as over the whole stream
        cum = a + corr
        self._last_wrapped = float(a[-1])
        self._last_cum = float(cum[-1])
        self._correction = float(corr[-1])
        return cum

    @property
    def last_cum_rad(self) -> float:
        """Cumulative crank angle (rad) of the last sample seen."""
        return self._last_cum


def _check_lengths(n: int, **chunks: Any) -> None:
    for name, c in chunks.items():
        if c is not None and len(c) != n:
            raise InputDataError(f"report: {name} chunk has {len(c)} samples, the state chunk {n}: "
                                 "chunks of one step must cover the same samples")


# --------------------------------------------------------------------------------------------
# Per-revolution statistics
# --------------------------------------------------------------------------------------------
@dataclass
class RevolutionStats:
    """Wobble and contact statistics of one revolution (SI units; angles in rad)."""

    revolution: int
    complete: bool
    t_start_s: float
    t_end_s: float
    samples: int
    max_tilt_rad: float
    tilt_direction_at_max_rad: float
    crank_at_max_tilt_rad: float
    z_o_min_m: float
    z_o_max_m: float
    contact_samples: list[int]
    peak_force_N: list[float]
    measured_max_tilt_rad: float | None = None
    crank_start_rad: float = math.nan
    """Unwrapped crank angle (rad) of the first sample (with :attr:`crank_end_rad`: the mean shaft speed)."""
    crank_end_rad: float = math.nan
    measured_z_o_min_m: float | None = None
    """Measured (probes) ``z_o`` range over the revolution (m); ``None`` without probes."""
    measured_z_o_max_m: float | None = None

    @property
    def axial_range_m(self) -> float:
        """``max z_o − min z_o`` over the revolution (m)."""
        return self.z_o_max_m - self.z_o_min_m

    @property
    def measured_axial_range_m(self) -> float | None:
        """The same of the measured ``z_o`` (m); ``None`` without probes."""
        if self.measured_z_o_min_m is None or self.measured_z_o_max_m is None:
            return None
        return self.measured_z_o_max_m - self.measured_z_o_min_m

    def merge(self, o: RevolutionStats) -> None:
        """Fold the statistics of a later part ``o`` of the same revolution into this one."""
        if o.max_tilt_rad > self.max_tilt_rad:
            self.max_tilt_rad = o.max_tilt_rad
            self.tilt_direction_at_max_rad = o.tilt_direction_at_max_rad
            self.crank_at_max_tilt_rad = o.crank_at_max_tilt_rad
        self.t_end_s = o.t_end_s
        self.crank_end_rad = o.crank_end_rad
        self.samples += o.samples
        self.z_o_min_m = min(self.z_o_min_m, o.z_o_min_m)
        self.z_o_max_m = max(self.z_o_max_m, o.z_o_max_m)
        self.contact_samples = [a + b for a, b in zip(self.contact_samples, o.contact_samples, strict=True)]
        self.peak_force_N = [max(a, b) for a, b in zip(self.peak_force_N, o.peak_force_N, strict=True)]
        if o.measured_max_tilt_rad is not None:
            self.measured_max_tilt_rad = max(self.measured_max_tilt_rad or 0.0, o.measured_max_tilt_rad)
        if o.measured_z_o_min_m is not None and o.measured_z_o_max_m is not None:
            self.measured_z_o_min_m = o.measured_z_o_min_m if self.measured_z_o_min_m is None else \
                min(self.measured_z_o_min_m, o.measured_z_o_min_m)
            self.measured_z_o_max_m = o.measured_z_o_max_m if self.measured_z_o_max_m is None else \
                max(self.measured_z_o_max_m, o.measured_z_o_max_m)

    @property
    def shaft_speed_hz(self) -> float | None:
        """Mean shaft speed over the revolution (rev/s): crank angle swept / time, first to last sample."""
        dt = self.t_end_s - self.t_start_s
        return (self.crank_end_rad - self.crank_start_rad) / dt / TWO_PI if dt > 0 else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "revolution": self.revolution, "complete": self.complete,
            "t_start_s": self.t_start_s, "t_end_s": self.t_end_s, "samples": self.samples,
            "shaft_speed_hz": self.shaft_speed_hz,
            "max_tilt_rad": self.max_tilt_rad, "tilt_direction_at_max_rad": self.tilt_direction_at_max_rad,
            "crank_at_max_tilt_rad": self.crank_at_max_tilt_rad,
            "z_o_min_m": self.z_o_min_m, "z_o_max_m": self.z_o_max_m, "axial_range_m": self.axial_range_m,
            "contact_duty": {f: c / self.samples for f, c in zip(FAMILIES, self.contact_samples, strict=True)},
            "peak_force_N": dict(zip(FAMILIES, self.peak_force_N, strict=True)),
            "measured_max_tilt_rad": self.measured_max_tilt_rad,
            "measured_z_o_min_m": self.measured_z_o_min_m, "measured_z_o_max_m": self.measured_z_o_max_m,
            "measured_axial_range_m": self.measured_axial_range_m,
        }


def revolution_segments(rev: NDArray[np.int64]) -> NDArray[np.intp]:
    """Start indices of the runs of equal revolution number in ``rev`` (first is 0)."""
    return np.concatenate([[0], np.flatnonzero(np.diff(rev) != 0) + 1]).astype(np.intp)


def _segment_stats(rev: NDArray[np.int64], t_s: F64, crank_cum: F64, tilt: F64, tilt_dir: F64, z_o: F64,
                   active: NDArray[np.bool_], force: F64, meas_tilt: F64 | None,
                   meas_z: F64 | None = None) -> list[RevolutionStats]:
    """Statistics of each run of equal revolution number (vectorised with ``ufunc.reduceat``)."""
    n = rev.shape[0]
    starts = revolution_segments(rev)
    ends = np.append(starts[1:], n)
    seg = np.repeat(np.arange(starts.size), ends - starts)
    tmax = np.maximum.reduceat(tilt, starts)
    idx = np.where(tilt == tmax[seg], np.arange(n), n)
    imax = np.minimum.reduceat(idx, starts)
    zmin = np.minimum.reduceat(z_o, starts)
    zmax = np.maximum.reduceat(z_o, starts)
    csum = np.add.reduceat(active.astype(np.int64), starts, axis=0)
    fmax = np.maximum.reduceat(force, starts, axis=0)
    mmax = np.maximum.reduceat(meas_tilt, starts) if meas_tilt is not None else None
    mzmin = np.minimum.reduceat(meas_z, starts) if meas_z is not None else None
    mzmax = np.maximum.reduceat(meas_z, starts) if meas_z is not None else None
    out = []
    for k, (a, b) in enumerate(zip(starts, ends, strict=True)):
        i = int(imax[k])
        out.append(RevolutionStats(
            revolution=int(rev[a]), complete=False, t_start_s=float(t_s[a]), t_end_s=float(t_s[b - 1]),
            samples=int(b - a), max_tilt_rad=float(tmax[k]), tilt_direction_at_max_rad=float(tilt_dir[i]),
            crank_at_max_tilt_rad=float(np.mod(crank_cum[i], TWO_PI)),
            z_o_min_m=float(zmin[k]), z_o_max_m=float(zmax[k]),
            contact_samples=[int(v) for v in csum[k]], peak_force_N=[float(v) for v in fmax[k]],
            measured_max_tilt_rad=None if mmax is None else float(mmax[k]),
            crank_start_rad=float(crank_cum[a]), crank_end_rad=float(crank_cum[b - 1]),
            measured_z_o_min_m=None if mzmin is None else float(mzmin[k]),
            measured_z_o_max_m=None if mzmax is None else float(mzmax[k]),
        ))
    return out


class _TrendPoint:
    """Consecutive complete revolutions folded together (one point of :class:`RevolutionTrend`)."""

    __slots__ = ("contact", "count", "crank_end_rad", "crank_start_rad", "m_tilt_max", "m_tilt_min", "m_tilt_sum",
                 "mz_max", "mz_min", "peak", "rev_first", "rev_last", "samples", "t_end_s", "t_start_s", "tilt_max",
                 "tilt_min", "tilt_sum", "z_max", "z_min")

    def __init__(self, r: RevolutionStats) -> None:
        nan = math.nan
        self.rev_first = self.rev_last = r.revolution
        self.count = 1
        self.t_start_s, self.t_end_s = r.t_start_s, r.t_end_s
        self.crank_start_rad, self.crank_end_rad = r.crank_start_rad, r.crank_end_rad
        self.tilt_max = self.tilt_min = self.tilt_sum = r.max_tilt_rad
        m = nan if r.measured_max_tilt_rad is None else r.measured_max_tilt_rad
        self.m_tilt_max = self.m_tilt_min = self.m_tilt_sum = m
        self.z_min, self.z_max = r.z_o_min_m, r.z_o_max_m
        self.mz_min = nan if r.measured_z_o_min_m is None else r.measured_z_o_min_m
        self.mz_max = nan if r.measured_z_o_max_m is None else r.measured_z_o_max_m
        self.samples = r.samples
        self.contact = list(r.contact_samples)
        self.peak = list(r.peak_force_N)

    def merge(self, o: _TrendPoint) -> None:
        """Fold the later point ``o`` into this one (measured values: NaN when a run has no probes)."""
        self.rev_last = o.rev_last
        self.count += o.count
        self.t_end_s, self.crank_end_rad = o.t_end_s, o.crank_end_rad
        self.tilt_max, self.tilt_min = max(self.tilt_max, o.tilt_max), min(self.tilt_min, o.tilt_min)
        self.tilt_sum += o.tilt_sum
        self.m_tilt_max, self.m_tilt_min = max(self.m_tilt_max, o.m_tilt_max), min(self.m_tilt_min, o.m_tilt_min)
        self.m_tilt_sum += o.m_tilt_sum
        self.z_min, self.z_max = min(self.z_min, o.z_min), max(self.z_max, o.z_max)
        self.mz_min, self.mz_max = min(self.mz_min, o.mz_min), max(self.mz_max, o.mz_max)
        self.samples += o.samples
        self.contact = [a + b for a, b in zip(self.contact, o.contact, strict=True)]
        self.peak = [max(a, b) for a, b in zip(self.peak, o.peak, strict=True)]


class RevolutionTrend:
    """The per-revolution statistics of a *whole* run in bounded memory (what ``revolutions.png`` draws).

    Holds at most ``max_points`` points. Each point folds ``per_point`` consecutive complete revolutions
    (1 at first): when a run outgrows ``max_points``, neighbouring points are merged pairwise and
    ``per_point`` doubles, so an hour-long bag (216,000 revolutions at 60 Hz) still shows its start-up, at
    ~128 revolutions per point. A point keeps the maximum, minimum and mean of its revolutions' max tilt, the
    ``z_o`` extremes, the contact samples and peak forces per family (model; measured where the probes
    recorded it).
    """

    def __init__(self, max_points: int = 2000) -> None:
        if max_points < 2:
            raise ValueError("max_points must be >= 2")
        self.max_points = max_points
        self.per_point = 1
        self._points: list[_TrendPoint] = []

    def __len__(self) -> int:
        return len(self._points)

    @property
    def revolutions(self) -> int:
        """Complete revolutions added."""
        return sum(p.count for p in self._points)

    def add(self, r: RevolutionStats) -> None:
        """Add the next complete revolution (in run order)."""
        p = _TrendPoint(r)
        pts = self._points
        if pts and pts[-1].count < self.per_point:
            pts[-1].merge(p)
            return
        pts.append(p)
        if len(pts) > self.max_points:
            merged = pts[0::2]
            for a, b in zip(merged, pts[1::2], strict=False):  # (an odd last point stays; it fills up from here)
                a.merge(b)
            self._points = merged
            self.per_point *= 2

    def columns(self) -> dict[str, F64]:
        """The points as arrays, oldest first (SI units, NaN where not recorded); see :func:`revolution_trends`."""
        pts = self._points

        def col(f: Any) -> F64:
            return np.array([f(p) for p in pts], dtype=np.float64)

        dt = col(lambda p: p.t_end_s - p.t_start_s)
        swept = col(lambda p: p.crank_end_rad - p.crank_start_rad)
        count = col(lambda p: p.count)
        with np.errstate(divide="ignore", invalid="ignore"):
            speed = np.where(dt > 0, swept / np.where(dt > 0, dt, 1.0) / TWO_PI, np.nan)
        samples = col(lambda p: p.samples)
        out = {"t_s": col(lambda p: 0.5 * (p.t_start_s + p.t_end_s)), "revolution": col(lambda p: p.rev_first),
               "revolution_last": col(lambda p: p.rev_last), "revolutions": count, "shaft_speed_hz": speed,
               "max_tilt_rad": col(lambda p: p.tilt_max), "max_tilt_min_rad": col(lambda p: p.tilt_min),
               "max_tilt_mean_rad": col(lambda p: p.tilt_sum) / np.maximum(count, 1.0),
               "measured_max_tilt_rad": col(lambda p: p.m_tilt_max),
               "measured_max_tilt_min_rad": col(lambda p: p.m_tilt_min),
               "measured_max_tilt_mean_rad": col(lambda p: p.m_tilt_sum) / np.maximum(count, 1.0),
               "z_o_min_m": col(lambda p: p.z_min), "z_o_max_m": col(lambda p: p.z_max),
               "measured_z_o_min_m": col(lambda p: p.mz_min), "measured_z_o_max_m": col(lambda p: p.mz_max)}
        for k, f in enumerate(FAMILIES):
            out[f"duty_{f}"] = col(lambda p, k=k: p.contact[k]) / np.maximum(samples, 1.0)
            out[f"peak_force_{f}_N"] = col(lambda p, k=k: p.peak[k])
        return out


# --------------------------------------------------------------------------------------------
# Full-resolution window of the last revolutions
# --------------------------------------------------------------------------------------------
@dataclass
class ReportWindow:
    """Full-resolution samples of the last revolutions (what the plots draw); SI units.

    ``crank_cum_rad`` is the unwrapped crank angle; ``q``/``measured_q`` are ``(N, 3)`` in
    ``(z_o, θx, θy)``; ``loads`` is ``(N, 3)`` in ``(F_z [N], M_x [N m], M_y [N m])``.
    """

    t_s: F64
    crank_cum_rad: F64
    q: F64
    tilt_rad: F64
    measured_q: F64 | None
    loads: F64 | None
    pressure_names: tuple[str, ...]
    pressures_pa: F64 | None
    design_name: str = ""

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def revolutions(self) -> list[tuple[int, slice]]:
        """``(revolution number, slice)`` of each revolution in the window, oldest first."""
        if len(self) == 0:
            return []
        rev = np.floor(self.crank_cum_rad / TWO_PI).astype(np.int64)
        starts = revolution_segments(rev)
        ends = np.append(starts[1:], len(self))
        return [(int(rev[a]), slice(int(a), int(b))) for a, b in zip(starts, ends, strict=True)]


_WINDOW_FIELDS = ("t", "cum", "q", "tilt", "mq", "loads", "p")


class ContactChanges:
    """The first closing and the last opening of each column of a boolean contact stream (samples × columns), fed
    chunk by chunk: a change across two chunks counts at the later chunk's first sample. Each is recorded as the
    dict ``at(i)`` gives for that sample of its chunk."""

    def __init__(self, columns: int) -> None:
        self.first: NDArray[np.bool_] | None = None  # in contact at the first sample / the latest one
        self.last: NDArray[np.bool_] | None = None
        self.first_onset: list[dict[str, Any] | None] = [None] * columns
        self.last_release: list[dict[str, Any] | None] = [None] * columns

    def add(self, active: NDArray[np.bool_], at: Callable[[int], dict[str, Any]]) -> None:
        if self.first is None or self.last is None:
            self.first, self.last = active[0].copy(), active[0].copy()
        a = np.vstack([self.last[None, :], active])
        on, off = ~a[:-1] & a[1:], a[:-1] & ~a[1:]
        for k in np.flatnonzero(on.any(axis=0)):
            if self.first_onset[k] is None:
                self.first_onset[k] = at(int(np.argmax(on[:, k])))
        for k in np.flatnonzero(off.any(axis=0)):
            self.last_release[k] = at(len(active) - 1 - int(np.argmax(off[::-1, k])))
        self.last = active[-1].copy()

    def column(self, k: int) -> dict[str, Any]:
        """Column ``k``: ``in_contact_at_start``, ``in_contact_at_end`` (None before a sample), ``first_onset``,
        ``last_release``."""
        return {"in_contact_at_start": None if self.first is None else bool(self.first[k]),
                "in_contact_at_end": None if self.last is None else bool(self.last[k]),
                "first_onset": self.first_onset[k], "last_release": self.last_release[k]}

    def left_for_good(self, k: int) -> dict[str, Any] | None:
        """Column ``k``'s last opening if it is out of contact at the end, else None."""
        return None if self.last is None or self.last[k] else self.last_release[k]


def is_startup_speed(first: float, top: float) -> bool:
    """A start-up: the shaft's first speed is below half of the run's largest (any unit, the same for both)."""
    return first < 0.5 * top


def run_label(row: dict[str, Any]) -> str:
    """How a row of runs.csv is named in its table and runs.png: its ``run`` (the bag's name by default)."""
    return str(row.get("run") or Path(str(row["bag"])).name)


def sweep_names(fields: Sequence[str]) -> list[str]:
    """Short names of swept design fields, for folders and labels: each field's last part
    (``contacts.crank_case.clearance_m`` -> ``clearance_m``), or as many last parts as it takes to tell the fields
    apart (``seals[0].stiffness_N_per_m2`` and ``seals[1]...`` -> ``seals0.stiffness_N_per_m2``, ``seals1...``);
    list indices become digits, which a shell does not take for a pattern."""
    parts = [f.split(".") for f in fields]

    def tail(p: list[str], k: int) -> str:
        if k == 1:
            return re.sub(r"\[\d+\]", "", p[-1])
        return ".".join(p[-k:]).replace("[", "").replace("]", "")

    names = []
    for p in parts:
        k = 1
        while k < len(p) and sum(tail(o, k) == tail(p, k) for o in parts) > 1:
            k += 1
        names.append(tail(p, k))
    return names


MEASURED_CONTACT_TOL_M = 1e-6
"""The probes put the orbiter on the crank case when their motion leaves one of its points within this gap (m):
above the probes' noise (the bundled bags': 0.03 µm at rest), below the seat's travel (tens of µm)."""


class ReportAccumulator:
    """Takes a run's chunks, keeps bounded state, and produces the summary and the plots.

    ``keep_revolutions``: revolutions kept at full resolution for the plots (the last, possibly
    partial, one plus ``keep_revolutions - 1`` before it); ``max_samples``: hard cap on those
    samples (slow shafts); ``max_revolution_stats``: per-revolution statistics kept (the last ones;
    the whole-run aggregates cover every revolution); ``max_trend_points``: points of the whole run's
    per-revolution trend (:class:`RevolutionTrend`, ``revolutions.png``).
    """

    def __init__(self, design: Design, *, keep_revolutions: int = 4, max_samples: int = 100_000,
                 max_revolution_stats: int = 2000, contact_threshold_N: float = 1e-3,
                 max_trend_points: int = 2000, start_samples: int = 20_000) -> None:
        if keep_revolutions < 1 or max_samples < 1 or max_revolution_stats < 1:
            raise ValueError("keep_revolutions, max_samples and max_revolution_stats must be >= 1")
        self.design = design
        self.contact_threshold_N = float(contact_threshold_N)
        self.keep_revolutions = keep_revolutions
        self.max_samples = max_samples
        self._crank = CrankCounter()
        self._segs: deque[dict[str, Any]] = deque()
        self._nwin = 0
        self._pressure_names: tuple[str, ...] = ()
        self.revolutions: deque[RevolutionStats] = deque(maxlen=max_revolution_stats)
        self._pending: RevolutionStats | None = None
        self._first_rev: int | None = None
        self.trend = RevolutionTrend(max_trend_points)
        """Every complete revolution of the run, folded into at most ``max_trend_points`` points."""
        self._first_partial: RevolutionStats | None = None
        # whole-run totals
        self.samples = 0
        self.t_first_s: float | None = None
        self.t_last_s: float | None = None
        self._dt_s = 0.0
        self._contact_samples = np.zeros(len(FAMILIES), dtype=np.int64)
        self._peak_force = np.zeros(len(FAMILIES))
        self._peak_force_t = np.full(len(FAMILIES), np.nan)
        self._max_tilt = 0.0
        self._max_tilt_t: float | None = None
        self._z_min = math.inf
        self._z_max = -math.inf
        self._nrev_done = 0
        self._rev_max_tilt_sum = 0.0
        self._rev_max_tilt_max = 0.0
        self._rev_range_sum = 0.0
        self._rev_range_max = 0.0
        self._err_n = 0
        self._err_sq = np.zeros(3)
        self._err_buf: list[F64] = []  # squared errors not yet in a whole block (see _ERR_BLOCK)
        self._err_buf_n = 0
        self._err_max = np.zeros(3)
        self._event_count = np.zeros(len(FAMILIES), dtype=np.int64)
        self._event_peak = np.zeros(len(FAMILIES))
        self._event_time = np.zeros(len(FAMILIES))
        # per family: in contact at the first / the latest sample, the first closing and the last opening; and
        # the crank case by the probes (the measured motion's gaps to its points)
        self._changes = ContactChanges(len(FAMILIES))
        self._measured_changes = ContactChanges(1)
        from orbiter_ros.model.constraints import build_constraints

        cs = build_constraints(design)
        self._crank_case = cs.subset(cs.family == FAMILIES.index("crank_case"))
        # the run's first samples at full resolution (startup.png), and the shaft speed's first and largest value
        self.start_samples = start_samples
        self._start: list[dict[str, Any]] = []
        self._start_n = 0
        self._omega_first: float | None = None
        self._omega_max = 0.0
        # the wobble by crank order: model, probes, forcing functions (each from its first values)
        self._order_groups: dict[str, OrderAnalyzer] = {}
        OrderAnalyzer.warm_up()

    def _add_err_sq(self, sq: F64) -> None:
        """Sum squared errors in blocks of :data:`_ERR_BLOCK` samples of the run: the sums (and the RMS in the
        summary) are then the same bits however the samples came in chunks."""
        self._err_buf.append(sq)
        self._err_buf_n += len(sq)
        if self._err_buf_n < _ERR_BLOCK:
            return
        allsq = np.concatenate(self._err_buf)
        k = len(allsq) - len(allsq) % _ERR_BLOCK
        for j in range(0, k, _ERR_BLOCK):
            self._err_sq += allsq[j:j + _ERR_BLOCK].sum(axis=0)
        self._err_buf = [allsq[k:]] if k < len(allsq) else []
        self._err_buf_n = len(allsq) - k

    # ---------------------------------------------------------------- input
    def add(self, rig: RigChunk | None, loads: LoadChunk | None, state: StateChunk, monitor: MonitorChunk) -> None:
        """Take one step's chunks (same samples); ``monitor.events`` are counted too."""
        n = len(state)
        _check_lengths(n, rig=rig, loads=loads, monitor=monitor)
        if n == 0:
            self.add_events(monitor.events)
            return
        t = np.asarray(state.t_s, dtype=np.float64)
        cum = self._crank.unwrap(state.crank_rad)
        q = np.asarray(state.q, dtype=np.float64)
        tilt = np.asarray(monitor.tilt_rad, dtype=np.float64)
        force = np.asarray(state.contact_force_N, dtype=np.float64)
        active = force > self.contact_threshold_N  # loaded contact, the event detector's criterion
        mq = None if monitor.measured_q is None else np.asarray(monitor.measured_q, dtype=np.float64)

        # whole-run totals
        if self.t_first_s is None:
            self.t_first_s = float(t[0])
        if n > 1:
            self._dt_s = float(t[-1] - t[-2])
        elif self.t_last_s is not None:
            self._dt_s = float(t[0] - self.t_last_s)
        self.t_last_s = float(t[-1])
        self.samples += n
        self._contact_samples += active.sum(axis=0)
        fmax = force.max(axis=0)
        better = fmax > self._peak_force
        if better.any():
            self._peak_force_t[better] = t[force[:, better].argmax(axis=0)]
            self._peak_force[better] = fmax[better]
        i = int(np.argmax(tilt))
        if tilt[i] > self._max_tilt or self._max_tilt_t is None:
            self._max_tilt, self._max_tilt_t = float(tilt[i]), float(t[i])
        z = np.asarray(monitor.z_o_m, dtype=np.float64)
        self._z_min = min(self._z_min, float(z.min()))
        self._z_max = max(self._z_max, float(z.max()))
        if mq is not None:
            err = monitor.error_q if monitor.error_q is not None else q - mq
            err = np.asarray(err, dtype=np.float64)
            self._err_n += n
            self._add_err_sq(err * err)
            self._err_max = np.maximum(self._err_max, np.abs(err).max(axis=0))

        omega = np.asarray(state.omega_rad_s, dtype=np.float64)
        self._contact_changes(active, t, cum, omega, z, loads, np.asarray(state.crank_rad, dtype=np.float64), mq)
        if self._omega_first is None:
            self._omega_first = float(omega[0])
        self._omega_max = max(self._omega_max, float(omega.max()))
        if self._start_n < self.start_samples:
            m = min(n, self.start_samples - self._start_n)
            pick = [j for j, nm in enumerate(rig.pressure_names) if nm in START_PRESSURES] if rig is not None else []
            self._start.append({
                "t": t[:m].copy(), "omega": omega[:m].copy(), "q": q[:m].copy(), "tilt": tilt[:m].copy(),
                "mq": None if mq is None else mq[:m].copy(), "force": force[:m].copy(),
                "fz": None if loads is None else np.asarray(loads.values, dtype=np.float64)[:m,
                                                                                            LOAD_COLUMNS.index("Fz_N")],
                "p": np.asarray(rig.pressures_pa, dtype=np.float64)[:m, pick] if rig is not None else None,
                "p_names": tuple(rig.pressure_names[j] for j in pick) if rig is not None else ()})
            self._start_n += m

        # per-revolution statistics
        rev = np.floor(cum / TWO_PI).astype(np.int64)
        mtilt = None if mq is None else np.hypot(mq[:, 1], mq[:, 2])
        segs = _segment_stats(rev, t, cum, tilt, np.asarray(monitor.tilt_direction_rad, dtype=np.float64), z,
                              active, force, mtilt, None if mq is None else mq[:, 0])
        if self._first_rev is None:
            self._first_rev = segs[0].revolution
        for s in segs:
            if self._pending is not None and s.revolution == self._pending.revolution:
                self._pending.merge(s)
            else:
                if self._pending is not None:
                    self._finish(self._pending, complete=self._pending.revolution != self._first_rev)
                self._pending = s

        lo = self._load_cols(loads)
        for name, x in (("model", q), ("measured", mq), ("loads", lo)):
            self._add_orders(name, cum, x)

        # full-resolution window
        if rig is not None:
            if self._pressure_names and rig.pressure_names != self._pressure_names:
                self._segs.clear()
                self._nwin = 0
            self._pressure_names = rig.pressure_names
        self._segs.append({"t": t, "cum": cum, "q": q, "tilt": tilt, "mq": mq, "loads": lo,
                           "p": None if rig is None else np.asarray(rig.pressures_pa, dtype=np.float64)})
        self._nwin += n
        self._trim()
        self.add_events(monitor.events)

    def _add_orders(self, name: str, cum: F64, x: F64 | None) -> None:
        """Feed one signal group's crank orders; a chunk without its values is a gap in its stream."""
        a = self._order_groups.get(name)
        if x is None:
            if a is not None:
                a.break_stream()
            return
        if a is None:
            a = self._order_groups[name] = OrderAnalyzer(3, ORDER_MAX, ORDER_REVOLUTIONS)
        a.update(cum, x)

    def _contact_changes(self, active: NDArray[np.bool_], t: F64, cum: F64, omega: F64, z: F64,
                         loads: LoadChunk | None, crank: F64, mq: F64 | None) -> None:
        """Each family's first closing and last opening, with the state at that sample (``contact_changes`` in
        :meth:`summary`); the same for the crank case by the probes, when recorded."""
        fz = None if loads is None else np.asarray(loads.values, dtype=np.float64)[:, LOAD_COLUMNS.index("Fz_N")]

        def at(i: int) -> dict[str, float | None]:
            return {"t_s": float(t[i]), "revolution": float(cum[i] / TWO_PI),
                    "shaft_speed_hz": float(omega[i] / TWO_PI), "z_o_m": float(z[i]),
                    "F_z_N": None if fz is None else float(fz[i])}

        self._changes.add(active, at)
        if mq is not None and len(self._crank_case):
            gap = self.crank_case_gap_m(mq, crank)
            self._measured_changes.add((gap <= MEASURED_CONTACT_TOL_M)[:, None], at)

    def crank_case_gap_m(self, q: F64, crank_rad: F64) -> F64:
        """The smallest gap (m) of the crank case's points for motions ``q`` ``(N, 3)`` at crank angles ``crank_rad``:
        the solver's rows ``b − A(ψ) q`` (:meth:`ConstraintSet.gaps_series_m`)."""
        from orbiter_ros.model.geometry import orbit_angle_rad

        gaps = self._crank_case.gaps_series_m(q, orbit_angle_rad(self.design, crank_rad))
        return np.asarray(gaps.min(axis=0))

    def contact_changes(self) -> dict[str, dict[str, Any]]:
        """Per family: in contact at the first and at the last sample, the first closing (``first_onset``: the
        first sample in contact after one out of it) and the last opening (``last_release``: the first sample out
        of contact after the last one in it), each with ``t_s``, ``revolution`` (unwrapped crank angle / 2π),
        ``shaft_speed_hz``, ``z_o_m`` and the axial load ``F_z_N`` at that sample, or None. A start from rest on
        the crank case lifts off at the crank case's ``last_release`` (:meth:`lift_off`)."""
        return {f: self._changes.column(k) for k, f in enumerate(FAMILIES)}

    def lift_off(self) -> dict[str, float | None] | None:
        """Where the orbiter left the crank case for good (its seat at rest), if it did: the crank case's last
        opening, when it is out of contact at the end; None if it never touched it or ends on it."""
        return self._changes.left_for_good(FAMILIES.index("crank_case"))

    def measured_crank_case(self) -> dict[str, Any] | None:
        """The crank case by the probes (a point of it within :data:`MEASURED_CONTACT_TOL_M` of the measured
        motion), as a column of :meth:`contact_changes` plus ``lift_off`` (its last opening if it is off at the
        end); the state in each record is the model's at that sample. None without probes."""
        if self._measured_changes.first is None:
            return None
        return {**self._measured_changes.column(0), "lift_off": self._measured_changes.left_for_good(0),
                "tolerance_m": MEASURED_CONTACT_TOL_M}

    @staticmethod
    def _load_cols(loads: LoadChunk | None) -> F64 | None:
        if loads is None:
            return None
        cols = [LOAD_COLUMNS.index(c) for c in ("Fz_N", "Mx_Nm", "My_Nm")]
        return np.asarray(loads.values, dtype=np.float64)[:, cols]

    def add_events(self, events: Sequence[ContactEvent]) -> None:
        """Count finished contact events (per family: count, peak force, total duration)."""
        for e in events:
            if e.family not in FAMILIES:
                raise InputDataError(f"report: contact event of unknown family {e.family!r} "
                                     f"(expected one of {', '.join(FAMILIES)})")
            k = FAMILIES.index(e.family)
            self._event_count[k] += 1
            self._event_peak[k] = max(self._event_peak[k], e.peak_force_N)
            self._event_time[k] += e.duration_s

    def _finish(self, r: RevolutionStats, complete: bool) -> None:
        r.complete = complete
        self.revolutions.append(r)
        if not complete and self._first_partial is None:
            self._first_partial = r
        if complete:
            self.trend.add(r)
            self._nrev_done += 1
            self._rev_max_tilt_sum += r.max_tilt_rad
            self._rev_max_tilt_max = max(self._rev_max_tilt_max, r.max_tilt_rad)
            self._rev_range_sum += r.axial_range_m
            self._rev_range_max = max(self._rev_range_max, r.axial_range_m)

    def _trim(self) -> None:
        last = self._segs[-1]["cum"][-1]
        lo_cum = (math.floor(last / TWO_PI) - (self.keep_revolutions - 1)) * TWO_PI
        while self._segs and (self._segs[0]["cum"][-1] < lo_cum
                              or self._nwin - len(self._segs[0]["t"]) >= self.max_samples):
            self._nwin -= len(self._segs.popleft()["t"])
        first = self._segs[0]
        cut = int(np.searchsorted(first["cum"], lo_cum, side="left")) if first["cum"][0] < lo_cum else 0
        cut = max(cut, self._nwin - self.max_samples)
        if cut > 0:
            self._segs[0] = {k: (None if v is None else v[cut:]) for k, v in first.items()}
            self._nwin -= cut

    # ---------------------------------------------------------------- output
    @property
    def nbytes(self) -> int:
        """Bytes held in the full-resolution window (the only part that scales with samples)."""
        return sum(v.nbytes for s in self._segs for v in s.values() if v is not None)

    def window(self) -> ReportWindow:
        """The full-resolution samples kept (the last revolutions)."""
        segs = list(self._segs)

        def cat(key: str, width: int) -> F64 | None:
            if not segs or any(s[key] is None for s in segs):
                return None
            return np.concatenate([s[key] for s in segs]).reshape(-1, width) if width else np.concatenate(
                [s[key] for s in segs])

        if not segs:
            z = np.zeros(0)
            return ReportWindow(z, z, np.zeros((0, 3)), z, None, None, self._pressure_names, None, self.design.name)
        return ReportWindow(
            t_s=np.concatenate([s["t"] for s in segs]), crank_cum_rad=np.concatenate([s["cum"] for s in segs]),
            q=np.concatenate([s["q"] for s in segs]), tilt_rad=np.concatenate([s["tilt"] for s in segs]),
            measured_q=cat("mq", 3), loads=cat("loads", 3), pressure_names=self._pressure_names,
            pressures_pa=cat("p", len(self._pressure_names)), design_name=self.design.name)

    def is_startup(self) -> bool:
        """A start-up (:func:`is_startup_speed`)."""
        return self._omega_first is not None and is_startup_speed(self._omega_first, self._omega_max)

    def startup_window(self) -> dict[str, Any] | None:
        """The run's start at full resolution (what ``startup.png`` draws; SI units), or None if the run is not a
        start-up (:meth:`is_startup`): from the first sample until the shaft first reaches 95 % of its largest
        speed or the lift-off (:meth:`lift_off`), whichever is later, plus a quarter of that, within the first
        ``start_samples`` samples. Keys ``t_s``, ``omega_rad_s``, ``q`` ``(N, 3)``, ``tilt_rad``, ``measured_q``
        (or None), ``contact_force_N`` ``(N, 8)``, ``F_z_N`` (or None), ``pressures_pa`` ``(N, k)`` with
        ``pressure_names`` (those of :data:`START_PRESSURES` the rig has)."""
        if not self.is_startup() or not self._start:
            return None
        segs, names = self._start, self._start[0]["p_names"]

        def cat(key: str) -> Any:
            return None if any(sg[key] is None for sg in segs) else np.concatenate([sg[key] for sg in segs])

        t, omega = cat("t"), cat("omega")
        fast = np.flatnonzero(omega >= 0.95 * self._omega_max)
        t_ramp = float(t[fast[0]]) if fast.size else float(t[-1])
        lo = self.lift_off()
        t_key = max(t_ramp, lo["t_s"] if lo is not None and lo["t_s"] is not None else t_ramp)
        keep = t <= t_key + 0.25 * (t_key - t[0])
        p = cat("p") if all(sg["p_names"] == names for sg in segs) else None
        return {"t_s": t[keep], "omega_rad_s": omega[keep], "q": cat("q")[keep], "tilt_rad": cat("tilt")[keep],
                "measured_q": None if (mq := cat("mq")) is None else mq[keep],
                "contact_force_N": cat("force")[keep], "F_z_N": None if (fz := cat("fz")) is None else fz[keep],
                "pressures_pa": None if p is None else p[keep], "pressure_names": names if p is not None else (),
                "design_name": self.design.name}

    def partial_revolutions(self) -> list[RevolutionStats]:
        """The run's partial revolutions: its first (from the first sample to the first crank wrap, e.g. a
        start-up from rest) once finished, and the current one."""
        return ([] if self._first_partial is None else [self._first_partial]) + self._current()

    def all_revolutions(self) -> list[RevolutionStats]:
        """Kept per-revolution statistics, including the current (unfinished) revolution."""
        return list(self.revolutions) + self._current()

    def _current(self) -> list[RevolutionStats]:
        """The current (unfinished) revolution's statistics so far, as a copy marked partial (none before a sample)."""
        return [] if self._pending is None else [RevolutionStats(**{**self._pending.__dict__, "complete": False})]

    def summary(self, *, run_time_s: float | None = None, realtime_factor: float | None = None,
                max_revolutions: int = 200) -> dict[str, Any]:
        """The ``summary.json`` content (JSON-safe: no NaN; ``None`` where undefined).

        ``run_time_s``: wall-clock run time; ``realtime_factor``: data time / run time (computed
        from ``run_time_s`` when not given). ``max_revolutions``: per-revolution records listed
        (the last ones); the ``wobble`` aggregates cover every complete revolution.
        """
        from orbiter_ros.model.eom import modes

        md = modes(self.design)
        duration = 0.0 if self.t_first_s is None or self.t_last_s is None else \
            self.t_last_s - self.t_first_s + self._dt_s
        if realtime_factor is None and run_time_s:
            realtime_factor = duration / run_time_s
        n = max(self.samples, 1)
        mvm: dict[str, Any] | None = None
        if self._err_n:
            rest = np.concatenate(self._err_buf).sum(axis=0) if self._err_buf else 0.0
            rms = np.sqrt((self._err_sq + rest) / self._err_n)
            mvm = {"samples": self._err_n,
                   **{c: {"rms": float(rms[k]), "max_abs": float(self._err_max[k])} for k, c in enumerate(COORDS)}}
        revs = self.all_revolutions()[-max_revolutions:] if max_revolutions > 0 else []
        nd = self._nrev_done
        return {
            "design": self.design.name,
            "design_frequencies_hz": [float(f) for f in md.frequencies_hz],
            "modal_damping_ratios": [float(z) for z in md.damping_ratios],
            "samples": self.samples,
            "data_duration_s": duration,
            "run_time_s": run_time_s,
            "realtime_factor": realtime_factor,
            "wobble": {
                "max_tilt_rad": self._max_tilt, "max_tilt_t_s": self._max_tilt_t,
                "z_o_min_m": None if self.samples == 0 else self._z_min,
                "z_o_max_m": None if self.samples == 0 else self._z_max,
                "complete_revolutions": nd,
                "revolution_max_tilt_rad": {"mean": self._rev_max_tilt_sum / nd if nd else None,
                                            "max": self._rev_max_tilt_max if nd else None},
                "revolution_axial_range_m": {"mean": self._rev_range_sum / nd if nd else None,
                                             "max": self._rev_range_max if nd else None},
            },
            "contacts": {
                f: {"duty": float(self._contact_samples[k] / n), "events": int(self._event_count[k]),
                    "events_duration_s": float(self._event_time[k]),
                    "peak_force_N": float(self._peak_force[k]),
                    "peak_force_t_s": None if math.isnan(self._peak_force_t[k]) else float(self._peak_force_t[k]),
                    "events_peak_force_N": float(self._event_peak[k])}
                for k, f in enumerate(FAMILIES)},
            "contact_changes": self.contact_changes(),
            "lift_off": self.lift_off(),
            "measured_crank_case": self.measured_crank_case(),
            "model_vs_measured": mvm,
            "revolutions": [r.as_dict() for r in revs],
            "first_revolution": None if self._first_partial is None else self._first_partial.as_dict(),
            "orders": self.orders(),
        }

    def orders(self) -> dict[str, Any] | None:
        """The wobble by crank order (``summary.json``'s ``orders``, ``orders.png``): per coordinate (SI) the
        amplitude and phase (rad) of orders ``1..max_order`` of the crank angle, ``x = A cos(kθ + phase)``, the
        synchronous average of the last whole revolutions (at most :data:`ORDER_REVOLUTIONS`): the model's, the
        probes' (``measured``) and the forcing functions' ``F_z``, ``M_x``, ``M_y`` (``loads``), each over the
        revolutions all of them have; orders up to the Nyquist order of the sampling (half the samples in a
        revolution), at most :data:`ORDER_MAX`. None before a whole revolution."""
        kept = {k: {r[0]: r for r in a.revolutions} for k, a in self._order_groups.items() if a.revolutions}
        if "model" not in kept:
            return None
        revs = [r for r in kept["model"] if all(r in v for v in kept.values())]
        if not revs:
            return None
        pieces = min(v[r][2] for v in kept.values() for r in revs)
        kmax = int(orders_shown(pieces))
        if kmax < 1:
            return None
        names = {"model": COORDS, "measured": COORDS, "loads": ("F_z_N", "M_x_Nm", "M_y_Nm")}
        out: dict[str, Any] = {"orders": list(range(1, kmax + 1)), "revolutions": len(revs),
                               "first_revolution": revs[0], "last_revolution": revs[-1],
                               "samples_per_revolution": pieces, "measured": None, "loads": None}
        for src, by_rev in kept.items():
            c = np.mean(np.stack([by_rev[r][1] for r in revs]), axis=0)
            out[src] = {name: {"amplitude": [float(v) for v in np.abs(c[:kmax, j])],
                               "phase_rad": [float(v) for v in np.angle(c[:kmax, j])]}
                        for j, name in enumerate(names[src])}
        return out

    def write(self, out_dir: str | Path, *, run_time_s: float | None = None,
              realtime_factor: float | None = None, plotter: PlotWorker | None = None,
              summary: dict[str, Any] | None = None, plots: bool = True) -> dict[str, Path]:
        """Write ``summary.json`` and the plots (:data:`PLOT_FILES`; none unless ``plots``) into ``out_dir``, the
        summary first.

        ``summary``: the content to write, which must hold :meth:`summary`'s (a replay's, with its own fields
        around it); by default :meth:`summary` with ``run_time_s`` and ``realtime_factor``. Plots with nothing to
        draw (no rig pressures, no loads) are skipped. ``plotter``: a second process that draws every other plot
        meanwhile (:class:`PlotWorker`; the same files). Returns name -> path.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths: dict[str, Path] = {}
        summ = self.summary(run_time_s=run_time_s, realtime_factor=realtime_factor) if summary is None else summary
        paths["summary"] = write_summary(out, summ)
        if not plots:
            return paths
        w = self.window()
        jobs: list[tuple[str, Callable[..., Path], tuple[Any, ...]]] = []
        if len(w):
            if w.pressures_pa is not None:
                jobs.append(("pressures", plot_pressures, (w, out / PLOT_FILES["pressures"])))
            if w.loads is not None:
                jobs.append(("loads", plot_loads, (w, out / PLOT_FILES["loads"])))
            jobs.append(("wobble", plot_wobble, (w, out / PLOT_FILES["wobble"])))
        tr = revolution_trends(self.trend)
        if len(tr["t_s"]) >= 2:
            jobs.append(("revolutions", plot_revolutions, (tr, w.design_name, out / PLOT_FILES["revolutions"],
                                                           revolution_trends(self.partial_revolutions(),
                                                                             partial=True))))
        od = summ["orders"]
        if od is not None:
            jobs.append(("orders", plot_orders, (od, self.design.name, out / PLOT_FILES["orders"])))
        sw = self.startup_window()
        if sw is not None and len(sw["t_s"]) >= 2:
            jobs.append(("startup", plot_startup, (sw, self.lift_off(), self.contact_changes(),
                                                   out / PLOT_FILES["startup"],
                                                   (self.measured_crank_case() or {}).get("lift_off"))))
        paths.update(draw_plots(jobs, plotter))
        return paths


# --------------------------------------------------------------------------------------------
# Plots (matplotlib, Agg)
# --------------------------------------------------------------------------------------------
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


class _Stop(BaseException):
    """Raised in the plot worker by SIGTERM while it imports (:meth:`PlotWorker.close` before any plot)."""


_WORKER_IMPORTING = [False]


def _on_sigterm(_signum: int, _frame: object) -> None:
    if _WORKER_IMPORTING[0]:
        raise _Stop  # unwinds the imports: a lock file matplotlib holds (its font cache, built once) is removed
    os._exit(0)


def _plot_worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops after the plot at hand
    _WORKER_IMPORTING[0] = True
    signal.signal(signal.SIGTERM, _on_sigterm)  # the parent is done without a plot (an error): exit, imports or not
    try:
        _pyplot()  # the imports (~1-1.5 s) now, while the parent sets up and replays
    except _Stop:
        os._exit(0)
    finally:
        _WORKER_IMPORTING[0] = False


def _ready() -> bool:
    return True


def _processes(ex: Executor) -> list[Any]:
    """The worker processes of a ProcessPoolExecutor (its own ``_processes``: pid -> Process)."""
    return list((getattr(ex, "_processes", None) or {}).values())


PLOT_WORKER_ENV = "ORBITER_PLOT_WORKER"
"""``ORBITER_PLOT_WORKER=0``: no second process for the plots, every plot drawn by the command itself. The worker
buys wall time with a core that is free; where none is (a busy machine, a test suite running on every core) it
only adds its start and imports, ~1 s of CPU a command. The test suite sets it (test/conftest.py)."""

PLOT_TIMEOUT_S = 120.0
"""How long :func:`draw_plots` waits for the worker's plots (each takes ~0.5-2 s) before it kills the worker and
draws them here: a stuck worker must not hang the replay."""


class PlotWorker:
    """A second process (``spawn``) that draws some of a report's plots while this one draws the others: matplotlib
    is pure Python, one core per figure, and the plots are most of a short bag's replay (~2.5 s of ~3 s here).

    Started ahead, so that its imports overlap the caller's set-up; :meth:`close` ends it. If it dies, the
    plots it had are drawn here (:func:`draw_plots`): the files are the same either way.
    """

    def __init__(self) -> None:
        import multiprocessing
        import shlex
        import shutil
        import sys
        import tempfile
        import weakref
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import spawn

        self._ex: Executor | None = None
        self._used = False  # a plot was submitted (not only the start-up's no-op)
        # the worker is born with Ctrl-C ignored, so that a Ctrl-C during its start and imports is not its
        # KeyboardInterrupt traceback (Ctrl-C is this process's): its interpreter is started by a shell that ignores
        # SIGINT first (an ignored signal stays ignored through exec). Not by ignoring SIGINT here while it is
        # spawned: a Ctrl-C in those 1-5 ms was lost (measured: 1 of 30 scripted ones)
        tmp = tempfile.mkdtemp(prefix="orbiter-plot-worker-")
        weakref.finalize(self, shutil.rmtree, tmp, True)
        exe = Path(tmp) / "python"
        exe.write_text(f"#!/bin/sh\ntrap '' INT\nexec {shlex.quote(sys.executable)} \"$@\"\n", encoding="utf-8")
        exe.chmod(0o755)
        prev = spawn.get_executable()
        spawn.set_executable(str(exe))
        try:
            self._ex = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_plot_worker_init)
            self._ex.submit(_ready)  # the first submit starts the process
        except BaseException:  # a Ctrl-C meanwhile: no worker left behind
            self.abandon()
            raise
        finally:
            spawn.set_executable(prev)

    @classmethod
    def start(cls) -> PlotWorker | None:
        """A worker, or None where there is one core, :data:`PLOT_WORKER_ENV` is ``0``, or no process can be started
        (no ``/dev/shm``, say): then every plot is drawn here."""
        if len(os.sched_getaffinity(0)) < 2 or os.environ.get(PLOT_WORKER_ENV, "1").strip() == "0":
            return None
        try:
            return cls()
        except (OSError, ImportError, NotImplementedError):
            return None

    def submit(self, fn: Callable[..., Path], *args: Any) -> Future[Path] | None:
        """``fn(*args)`` in the worker, or None if it is gone (the caller draws it)."""
        if self._ex is None:
            return None
        self._used = True
        try:
            return self._ex.submit(fn, *args)
        except RuntimeError:  # BrokenProcessPool (a RuntimeError) or shut down
            self._ex = None
            return None

    def abandon(self) -> None:
        """Kill the worker now (it did not answer within :data:`PLOT_TIMEOUT_S`); later plots are drawn here."""
        ex, self._ex = self._ex, None
        if ex is not None:
            for proc in _processes(ex):
                proc.kill()
            ex.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """End the worker (waits for a plot it is drawing; the plots not started are dropped). A worker that was
        given no plot (the command ended early, on an error say) is stopped at once, not after its imports: a bad
        option's error took 1.9 s, now 0.95 s."""
        if self._ex is None:
            return
        if not self._used:
            for proc in _processes(self._ex):
                with contextlib.suppress(OSError, ValueError):  # gone already
                    proc.terminate()  # SIGTERM: see _plot_worker_init
        self._ex.shutdown(wait=True, cancel_futures=True)
        self._ex = None

    def __enter__(self) -> PlotWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def draw_plots(jobs: Sequence[tuple[str, Callable[..., Path], tuple[Any, ...]]],
               plotter: PlotWorker | None = None) -> dict[str, Path]:
    """Run the plot ``jobs`` (name, plot function, its arguments): every other one, the first included, in
    ``plotter`` if given, the rest here meanwhile (this process may still have to import matplotlib). A plot's own
    error is raised as if it were drawn here; a worker that died only moves its plots back here."""
    from concurrent.futures import CancelledError
    from concurrent.futures.process import BrokenProcessPool

    away: dict[str, Future[Path]] = {}
    for name, fn, args in jobs[0::2]:
        if plotter is not None and (f := plotter.submit(fn, *args)) is not None:
            away[name] = f
    paths = {name: fn(*args) for name, fn, args in jobs if name not in away}
    deadline = time.monotonic() + PLOT_TIMEOUT_S
    for name, fn, args in jobs:
        if name in away:
            try:
                paths[name] = away[name].result(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:  # stuck: it goes, and its plots are drawn here
                if plotter is not None:
                    plotter.abandon()
                deadline = -math.inf
                paths[name] = fn(*args)
            except (BrokenProcessPool, CancelledError):  # died, or dropped when a stuck worker was killed
                paths[name] = fn(*args)
    return {name: paths[name] for name, _, _ in jobs}


def _layout(fig: Any) -> None:
    """``tight_layout`` once, then no layout engine: ``savefig`` would otherwise draw the figure twice to re-run
    it (the same pixels, ~15 % of the three plots' time)."""
    fig.tight_layout()
    fig.set_layout_engine(None)


PNG_COMPRESS_LEVEL = 1
"""zlib level of the PNGs (Pillow's default is 6): the four plots' encoding 133 -> 33 ms, files 672 -> 721 kB."""


def _save(plt: Any, fig: Any, path: str | Path) -> None:
    fig.savefig(path, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    plt.close(fig)


def _crank_axis(ax: Any) -> None:
    ax.set_xlim(0, 360)
    ax.set_xticks(np.arange(0, 361, 60))
    ax.set_xlabel("crank angle θ (deg)")
    ax.grid(True, alpha=0.3)


def _rev_lines(w: ReportWindow) -> list[tuple[int, slice, float]]:
    """Revolutions to draw, oldest first, with a line alpha (the latest is opaque)."""
    revs = w.revolutions()
    n = len(revs)
    return [(r, s, 1.0 if i == n - 1 else 0.25 + 0.5 * i / max(n - 1, 1)) for i, (r, s) in enumerate(revs)]


def _deg(w: ReportWindow, s: slice) -> F64:
    return np.asarray(np.degrees(w.crank_cum_rad[s] - TWO_PI * np.floor(w.crank_cum_rad[s][0] / TWO_PI)))


def _title(w: ReportWindow, what: str) -> str:
    revs = w.revolutions()
    span = f"revolutions {revs[0][0]}–{revs[-1][0]}" if len(revs) > 1 else f"revolution {revs[-1][0]}"
    return f"{what} — {w.design_name} ({span}, latest opaque)"


def plot_pressures(w: ReportWindow, path: str | Path) -> Path:
    """Pressure channels (bar abs) vs crank angle over the window's revolutions (paper Fig. 5)."""
    if w.pressures_pa is None:
        raise InputDataError("report: no rig pressures to plot")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 5.5), dpi=110)
    colors = plt.get_cmap("tab10")
    for _r, s, alpha in _rev_lines(w):
        x = _deg(w, s)
        for j, name in enumerate(w.pressure_names):
            ax.plot(x, w.pressures_pa[s, j] / 1e5, color=colors(j % 10), alpha=alpha, lw=1.4 if alpha == 1 else 0.8,
                    label=name if alpha == 1 else None)
    _crank_axis(ax)
    ax.set_ylabel("pressure (bar abs)")
    ax.set_title(_title(w, "Pressures"))
    ax.legend(loc="upper left", ncol=min(len(w.pressure_names), 4), fontsize="small", title="channel")
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def plot_loads(w: ReportWindow, path: str | Path) -> Path:
    """Forcing functions ``F_z`` (kN), ``M_x``, ``M_y`` (N m) about ``O_o`` vs crank angle (paper Fig. 6)."""
    if w.loads is None:
        raise InputDataError("report: no loads to plot")
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), dpi=110, sharex=True)
    spec = (("axial force $F_z$ (kN)", 1e-3, "tab:blue"), ("tilting moment $M_x$ (N·m)", 1.0, "tab:orange"),
            ("tilting moment $M_y$ (N·m)", 1.0, "tab:green"))
    for k, (label, scale, color) in enumerate(spec):
        ax = axes[k]
        for r, s, alpha in _rev_lines(w):
            ax.plot(_deg(w, s), w.loads[s, k] * scale, color=color, alpha=alpha, lw=1.4 if alpha == 1 else 0.8,
                    label=f"revolution {r}")
        ax.set_ylabel(label)
        _crank_axis(ax)
        if k < 2:
            ax.set_xlabel("")
    axes[0].legend(loc="best", fontsize="small")
    axes[0].set_title(_title(w, "Forcing functions about $O_o$"))
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def revolution_trends(revs: Sequence[RevolutionStats] | RevolutionTrend, *, partial: bool = False) -> dict[str, F64]:
    """Per-revolution trends, oldest first (what ``revolutions.png`` draws; SI units, NaN where not recorded).

    ``revs``: a :class:`RevolutionTrend` (a whole run, bounded), or revolution statistics, of which the complete
    ones are taken (``partial=True``: every one given, e.g. :meth:`ReportAccumulator.partial_revolutions`).
    Per point: ``t_s`` (mid-time), ``revolution`` and ``revolution_last`` (the first and last revolution folded
    into it), ``revolutions`` (how many), ``shaft_speed_hz`` (crank angle swept / time), ``max_tilt_rad`` with
    ``max_tilt_min_rad`` and ``max_tilt_mean_rad`` (over the point's revolutions' maxima), the same
    ``measured_...``, ``z_o_min_m``, ``z_o_max_m``, ``measured_z_o_min_m``, ``measured_z_o_max_m``,
    ``peak_force_<family>_N`` and ``duty_<family>`` (fraction of the samples in contact) for each of
    :data:`FAMILIES`.
    """
    if isinstance(revs, RevolutionTrend):
        return revs.columns()
    tr = RevolutionTrend(max_points=max(2, len(revs)))
    for r in revs:
        if partial or r.complete:
            tr.add(r)
    return tr.columns()


def _speed_axis(ax: Any, speed_hz: F64) -> None:
    """Shaft speed in plain Hz (no offset notation), at least 1 Hz of range (a steady run is a flat line)."""
    ax.ticklabel_format(axis="y", useOffset=False, style="plain")
    v = speed_hz[np.isfinite(speed_hz)]
    if v.size and float(v.max() - v.min()) < 1.0:
        c = 0.5 * float(v.max() + v.min())
        ax.set_ylim(c - 0.5, c + 0.5)


def plot_orders(od: dict[str, Any], design_name: str, path: str | Path) -> Path:
    """The wobble by crank order (:meth:`ReportAccumulator.orders`): the amplitude of ``z_o`` (µm), ``θx`` and
    ``θy`` (mrad) at each order, model and measured side by side; below, when the run has them, the forcing
    functions' ``F_z`` (kN), ``M_x``, ``M_y`` (N m) at the same orders."""
    plt = _pyplot()
    k = np.asarray(od["orders"])
    loads = od.get("loads")
    rows = 2 if loads is not None else 1
    fig, axes = plt.subplots(rows, 3, figsize=(13, 4.2 * rows), dpi=110, sharex=True, squeeze=False)
    meas = od["measured"]
    width = 0.4 if meas is not None else 0.7
    for ax, (name, label, scale) in zip(axes[0], (("z_o_m", "$z_o$ amplitude (µm)", 1e6),
                                                  ("theta_x_rad", "θx amplitude (mrad)", 1e3),
                                                  ("theta_y_rad", "θy amplitude (mrad)", 1e3)), strict=True):
        ax.bar(k - (width / 2 if meas is not None else 0.0), np.asarray(od["model"][name]["amplitude"]) * scale,
               width=width, color="tab:blue", label="model")
        if meas is not None:
            ax.bar(k + width / 2, np.asarray(meas[name]["amplitude"]) * scale, width=width, color="tab:red",
                   alpha=0.8, label="measured (probes)")
        ax.set_title(label, fontsize="medium")
    axes[0, 0].legend(loc="best", fontsize="small")
    if loads is not None:
        for ax, (name, label, scale) in zip(axes[1], (("F_z_N", "forcing $F_z$ amplitude (kN)", 1e-3),
                                                      ("M_x_Nm", "forcing $M_x$ amplitude (N m)", 1.0),
                                                      ("M_y_Nm", "forcing $M_y$ amplitude (N m)", 1.0)), strict=True):
            ax.bar(k, np.asarray(loads[name]["amplitude"]) * scale, width=0.7, color="0.35")
            ax.set_title(label, fontsize="medium")
    for ax in axes.ravel():
        ax.set_xticks(k)
        ax.grid(True, axis="y", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("order of the crank angle (× shaft speed)")
    span = f"revolutions {od['first_revolution']}–{od['last_revolution']}"
    fig.suptitle(f"Wobble by crank order — {design_name} (synchronous average of {od['revolutions']} revolutions, "
                 f"{span}; {od['samples_per_revolution']} samples per revolution)")
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def plot_revolutions(tr: dict[str, F64], design_name: str, path: str | Path,
                     partial: dict[str, F64] | None = None) -> Path:
    """Per-revolution trends over the run (:func:`revolution_trends`): shaft speed, max tilt (model and measured),
    the ``z_o`` band (model and measured), contact duty per family; a start-up transient at a glance. Points that
    fold several revolutions draw the mean of their maxima with the range shaded. ``partial``: the run's partial
    revolutions (hollow markers; e.g. the first, from rest up to the first crank wrap)."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), dpi=110, sharex=True)
    t = tr["t_s"]
    folded = bool(np.nanmax(tr["revolutions"], initial=1.0) > 1)
    pt = partial if partial is not None and len(partial["t_s"]) else None
    hollow = {"ls": "none", "marker": "o", "mfc": "white", "ms": 5}
    axes[0].plot(t, tr["shaft_speed_hz"], color="k", lw=1.2)
    if pt is not None:
        axes[0].plot(pt["t_s"], pt["shaft_speed_hz"], color="k", **hollow)
    axes[0].set_ylabel("shaft speed (Hz)")
    _speed_axis(axes[0], np.concatenate([tr["shaft_speed_hz"], [] if pt is None else pt["shaft_speed_hz"]]))
    for key, colour, ls, who in (("max_tilt", "tab:blue", "-", "model"),
                                 ("measured_max_tilt", "tab:red", "--", "measured (probes)")):
        if not np.isfinite(tr[f"{key}_rad"]).any():
            continue
        line = tr[f"{key}_mean_rad"] if folded else tr[f"{key}_rad"]
        axes[1].plot(t, line * 1e3, color=colour, ls=ls, lw=1.3, label=who + (", mean" if folded else ""))
        if folded:
            axes[1].fill_between(t, tr[f"{key}_min_rad"] * 1e3, tr[f"{key}_rad"] * 1e3, color=colour, alpha=0.2,
                                 lw=0, label=f"{who}, range")
        if pt is not None and np.isfinite(pt[f"{key}_rad"]).any():
            axes[1].plot(pt["t_s"], pt[f"{key}_rad"] * 1e3, color=colour, **hollow)
    axes[1].set_ylabel("max tilt |θ| (mrad)")
    axes[2].fill_between(t, tr["z_o_min_m"] * 1e6, tr["z_o_max_m"] * 1e6, color="tab:blue", alpha=0.35, lw=0,
                         label="model, min–max")
    if np.isfinite(tr["measured_z_o_min_m"]).any():
        axes[2].plot(t, tr["measured_z_o_min_m"] * 1e6, color="tab:red", ls="--", lw=1.0,
                     label="measured (probes), min–max")
        axes[2].plot(t, tr["measured_z_o_max_m"] * 1e6, color="tab:red", ls="--", lw=1.0)
    if pt is not None:
        axes[2].vlines(pt["t_s"], pt["z_o_min_m"] * 1e6, pt["z_o_max_m"] * 1e6, color="tab:blue", lw=2.0)
        if np.isfinite(pt["measured_z_o_min_m"]).any():
            axes[2].vlines(pt["t_s"], pt["measured_z_o_min_m"] * 1e6, pt["measured_z_o_max_m"] * 1e6,
                           color="tab:red", lw=1.0, ls="--")
    axes[2].set_ylabel("$z_o$ range (µm)")
    colors = plt.get_cmap("tab10")
    for k, f in enumerate(FAMILIES):
        d = tr[f"duty_{f}"]
        dp = pt[f"duty_{f}"] if pt is not None else np.zeros(0)
        if np.nanmax(d, initial=0.0) > 0 or np.nanmax(dp, initial=0.0) > 0:
            axes[3].plot(t, d * 100, color=colors(k % 10), lw=1.2, label=f)
            if pt is not None:
                axes[3].plot(pt["t_s"], dp * 100, color=colors(k % 10), **hollow)
    axes[3].set_ylabel("contact duty (%)")
    axes[3].set_ylim(-3, 103)
    if pt is not None:
        axes[0].plot([], [], color="k", **hollow, label="partial revolution (start or end of the data)")
        axes[0].legend(loc="best", fontsize="small")
    for ax in axes[1:]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small", ncol=4 if ax is axes[3] else 2)
    axes[3].set_xlabel("time (s, mid-revolution)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    n, r0, r1 = int(np.nansum(tr["revolutions"])), int(tr["revolution"][0]), int(tr["revolution_last"][-1])
    per = f"; up to {int(np.nanmax(tr['revolutions']))} per point" if folded else ""
    axes[0].set_title(f"Per-revolution trends — {design_name} ({n} complete revolutions, {r0}–{r1}{per})")
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def plot_startup(sw: dict[str, Any], lift_off: dict[str, Any] | None, changes: dict[str, dict[str, Any]],
                 path: str | Path, measured_lift_off: dict[str, Any] | None = None) -> Path:
    """The start of a start-up at full resolution vs time (:meth:`ReportAccumulator.startup_window`): shaft speed
    and the backchamber, suction and discharge pressures, the axial load ``F_z``, ``z_o`` and the tilt (model and
    measured), the contact force per family; the lift-off from the crank case (the model's; the probes' in red)
    and each family's first closing marked."""
    plt = _pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), dpi=110, sharex=True)
    t = sw["t_s"]
    axes[0].plot(t, sw["omega_rad_s"] / TWO_PI, color="k", lw=1.3, label="shaft speed")
    axes[0].set_ylabel("shaft speed (Hz)")
    if sw["pressures_pa"] is not None and len(sw["pressure_names"]):
        ax_p = axes[0].twinx()
        for j, name in enumerate(sw["pressure_names"]):
            ax_p.plot(t, sw["pressures_pa"][:, j] / 1e5, lw=1.0, ls="--", label=name,
                      color=("tab:purple", "tab:green", "tab:red")[j % 3])
        ax_p.set_ylabel("pressure (bar abs)")
        lines = axes[0].get_legend_handles_labels()[0] + ax_p.get_legend_handles_labels()[0]
        axes[0].legend(lines, [ln.get_label() for ln in lines], loc="upper left", fontsize="small", ncol=2)
    if sw["F_z_N"] is not None:
        axes[1].plot(t, sw["F_z_N"] / 1e3, color="tab:blue", lw=1.2)
    axes[1].set_ylabel("axial load $F_z$ (kN)")
    mq = sw["measured_q"]
    axes[2].plot(t, sw["q"][:, 0] * 1e6, color="tab:blue", lw=1.2, label="model")
    axes[3].plot(t, sw["tilt_rad"] * 1e3, color="tab:blue", lw=1.2, label="model")
    if mq is not None:
        axes[2].plot(t, mq[:, 0] * 1e6, color="tab:red", ls="--", lw=1.0, label="measured (probes)")
        axes[3].plot(t, np.hypot(mq[:, 1], mq[:, 2]) * 1e3, color="tab:red", ls="--", lw=1.0,
                     label="measured (probes)")
    axes[2].set_ylabel("$z_o$ (µm)")
    axes[3].set_ylabel("tilt |θ| (mrad)")
    colors = plt.get_cmap("tab10")
    for k, f in enumerate(FAMILIES):
        force = sw["contact_force_N"][:, k]
        if force.max(initial=0.0) > 0:
            axes[4].plot(t, force / 1e3, color=colors(k % 10), lw=1.0, label=f)
        first = (changes.get(f) or {}).get("first_onset")
        if first is not None and first["t_s"] <= t[-1]:
            for ax in axes[2:]:
                ax.axvline(first["t_s"], color=colors(k % 10), ls=":", lw=1.0)
    axes[4].set_ylabel("contact force (kN)")
    axes[4].set_xlabel("time (s)")
    title = f"Start-up — {sw['design_name']}"
    if lift_off is not None and lift_off["t_s"] <= t[-1]:
        for ax in axes:
            ax.axvline(lift_off["t_s"], color="k", ls="--", lw=1.0)
        axes[2].annotate(f"lift-off {lift_off['t_s']:.3f} s, {lift_off['shaft_speed_hz']:.1f} Hz",
                         (lift_off["t_s"], 0.05), xycoords=("data", "axes fraction"), xytext=(4, 0),
                         textcoords="offset points", fontsize="small")
        title += f": off the crank case at {lift_off['t_s']:.3f} s ({lift_off['shaft_speed_hz']:.1f} Hz)"
    if measured_lift_off is not None and measured_lift_off["t_s"] <= t[-1]:
        for ax in axes[2:4]:
            ax.axvline(measured_lift_off["t_s"], color="tab:red", ls="--", lw=0.8)
    axes[0].set_title(title + "; dotted: each family's first contact")
    for ax in axes[2:]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small", ncol=4 if ax is axes[4] else 2)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_xlim(float(t[0]), float(t[-1]))
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def _run_value(r: dict[str, Any], k: str) -> float:
    """A number of a runs.csv row (NaN where missing: a failed bag, no probes, no lift-off)."""
    v = r.get(k)
    return float(v) if isinstance(v, (int, float)) else math.nan


def _run_panels(rows: Sequence[dict[str, Any]]) -> list[tuple[str, list[tuple[str, list[float], str]]]]:
    """What runs.png shows of each run, panel by panel: (title, [(series label, values, colour)]), display units."""
    val = _run_value
    z_range = [val(r, "z_o_max_m") - val(r, "z_o_min_m") for r in rows]
    tilt_err = [max(val(r, "rms_theta_x_rad"), val(r, "rms_theta_y_rad")) for r in rows]
    panels: list[tuple[str, list[tuple[str, list[float], str]]]] = [
        ("max tilt |θ| (mrad)", [("", [val(r, "max_tilt_rad") * 1e3 for r in rows], "tab:blue")]),
        ("$z_o$ range (µm)", [("", [v * 1e6 for v in z_range], "tab:blue")]),
        ("contact duty (%)", [("tip", [val(r, "duty_tip") * 100 for r in rows], "tab:blue"),
                              ("thrust", [val(r, "duty_thrust") * 100 for r in rows], "tab:brown")]),
        ("tilt error, model − measured, RMS (mrad)", [("", [v * 1e3 for v in tilt_err], "tab:red")]),
        ("$z_o$ error, model − measured, RMS (µm)", [("", [val(r, "rms_z_o_m") * 1e6 for r in rows], "tab:red")]),
    ]
    lift = [val(r, "lift_off_t_s") for r in rows]
    if np.isfinite(lift).any():
        panels.append(("lift-off from the crank case (s)",
                       [("model", lift, "k"), ("probes", [val(r, "lift_off_measured_t_s") for r in rows], "tab:red")]))
    return panels


def plot_runs(rows: Sequence[dict[str, Any]], path: str | Path, sweep_fields: Sequence[str] | str = ()) -> Path:
    """Several replays side by side (``runs.csv``'s rows, SI units): per run, max tilt (mrad), the ``z_o`` range
    (µm), the tip and thrust contact duty (%), the model-vs-measured RMS of the tilt (mrad, the larger of ``θx`` and
    ``θy``) and of ``z_o`` (µm) and, when a run has one, the lift-off time (s; the probes' as a hollow marker). A
    run that failed is named with "(error)" and has no bars. With ``sweep_fields`` (``--sweep``), one of them with
    numbers for values, the same against that field's value instead (:func:`plot_sweep`)."""
    fields = [sweep_fields] if isinstance(sweep_fields, str) else list(sweep_fields)
    if numeric := [f for f in fields if all(_is_number(r.get(f)) for r in rows)]:
        return plot_sweep(rows, fields, path, x_field=numeric[0])
    names = [run_label(r) + (" (error)" if "samples" not in r else "") for r in rows]
    y = np.arange(len(rows))[::-1]
    panels = _run_panels(rows)
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels) + 2.0, 0.45 * len(rows) + 1.8), dpi=110,
                             sharey=True)
    for ax, (title, series) in zip(axes, panels, strict=True):
        bars = [sr for sr in series if sr[0] != "probes"]
        h = 0.8 / len(bars)
        for j, (label, v, colour) in enumerate(bars):
            ax.barh(y + 0.4 - h * (j + 0.5), v, height=h, color=colour, label=label or None)
        for label, v, colour in series:
            if label == "probes":
                ax.plot(v, y, ls="none", marker="o", mfc="white", color=colour, label=label)
        if len(series) > 1:  # below the axes: the bars fill them
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize="small", frameon=False)
        ax.set_title(title, fontsize="medium")
        ax.grid(True, axis="x", alpha=0.3)
    axes[0].set_yticks(y, names)
    fig.suptitle(f"{len(rows)} replays compared (runs.csv)")
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def _is_number(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def plot_sweep(rows: Sequence[dict[str, Any]], fields: Sequence[str], path: str | Path,
               x_field: str | None = None) -> Path:
    """A sweep (``orbiter replay --sweep FIELD=V1,V2,...``, repeated for a grid): runs.png's quantities against
    ``x_field``'s value (default the first field; SI, the field's unit suffix), one line per bag and value of the
    other fields; the lift-off by the probes as hollow markers. A failed run is a gap."""
    x_field = x_field or fields[0]
    others = [(f, n) for f, n in zip(fields, sweep_names(fields), strict=True) if f != x_field]
    bags = list(dict.fromkeys(str(r["bag"]) for r in rows))

    def group(r: dict[str, Any]) -> tuple[str, ...]:
        return (str(r["bag"]), *(str(r.get(f)) for f, _ in others))

    groups = list(dict.fromkeys(group(r) for r in rows))
    panels = _run_panels(rows)
    x = np.array([float(r[x_field]) for r in rows])
    top = float(np.abs(x).max())
    exp = 3 * math.floor(math.log10(top) / 3) if top > 0 and not 1e-3 <= top < 1e3 else 0  # 40 (×1e-6), not 0.00004
    x = x / 10.0**exp
    plt = _pyplot()
    colours = plt.get_cmap("tab10")
    many = len(groups) > 1
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels) + 1.0, 3.6), dpi=110, sharex=True)
    for p_i, (ax, (title, series)) in enumerate(zip(axes, panels, strict=True)):
        for g_i, g in enumerate(groups):
            sel = np.array([group(r) == g for r in rows])
            order = np.argsort(x[sel])
            xs = x[sel][order]
            name = " ".join([Path(g[0]).name] * (len(bags) > 1) + [f"{n}={v}" for (_, n), v in zip(others, g[1:],
                                                                                                   strict=True)])
            for label, v, colour in series:
                vs = np.asarray(v, float)[sel][order]
                c = colours(g_i % 10) if many else colour
                if label == "probes":
                    ax.plot(xs, vs, ls="none", marker="o", mfc="white", color=c if many else "tab:red",
                            label=" ".join(t for t in (name, label) if t) or None)
                else:
                    ls = "--" if label == "thrust" else "-"
                    ax.plot(xs, vs, ls=ls, marker="o", color=c, label=" ".join(t for t in (name, label) if t) or None)
        if many:  # the groups' colours once, in the first panel; elsewhere the series' styles only
            if p_i == 0:
                ax.legend(loc="best", fontsize="x-small")
            elif len(series) > 1:
                from matplotlib.lines import Line2D

                ax.legend([Line2D([], [], color="0.3", marker="o", ls="none" if label == "probes" else
                                  "--" if label == "thrust" else "-", mfc="white" if label == "probes" else "0.3")
                           for label, _, _ in series], [label for label, _, _ in series], loc="best",
                          fontsize="x-small")
        elif len(series) > 1:
            ax.legend(loc="best", fontsize="x-small")
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel(x_field + (f" (×1e{exp})" if exp else ""), fontsize="small")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"sweep of {' × '.join(fields)}: {len(rows)} replays (runs.csv)")
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


GRID_PANELS = (("rms_z_o_m", "$z_o$ error, model − measured, RMS (µm)", 1e6),
               ("rms_tilt_rad", "tilt error, model − measured, RMS (mrad)", 1e3),
               ("max_tilt_rad", "max tilt |θ| (mrad)", 1e3),
               ("z_o_range_m", "$z_o$ range (µm)", 1e6))
"""grid.png's panels: (quantity of a runs.csv row, title, display scale); ``rms_tilt_rad`` is the larger of the
θx and θy RMS errors, ``z_o_range_m`` max − min."""


def is_grid(rows: Sequence[dict[str, Any]], fields: Sequence[str]) -> bool:
    """A sweep of exactly two fields with numbers for values (``grid.png``)."""
    return len(fields) == 2 and all(_is_number(r.get(f)) for r in rows for f in fields)


def plot_grid(rows: Sequence[dict[str, Any]], fields: Sequence[str], path: str | Path) -> Path:
    """A sweep of two numeric fields (``--sweep A=... --sweep B=...``) as maps: per bag a row of panels of
    :data:`GRID_PANELS` over the grid (columns: the first field's values, rows: the second's), each cell coloured
    and labelled with its value, the smallest model-vs-measured error outlined; a failed run is an empty cell."""
    fa, fb = fields
    names = sweep_names(fields)
    bags = list(dict.fromkeys(str(r["bag"]) for r in rows))
    va = sorted({float(r[fa]) for r in rows})
    vb = sorted({float(r[fb]) for r in rows})
    la = {float(r[fa]): str(r[fa]) for r in rows}
    lb = {float(r[fb]): str(r[fb]) for r in rows}

    def value(r: dict[str, Any], key: str) -> float:
        if key == "rms_tilt_rad":
            return max(_run_value(r, "rms_theta_x_rad"), _run_value(r, "rms_theta_y_rad"))
        if key == "z_o_range_m":
            return _run_value(r, "z_o_max_m") - _run_value(r, "z_o_min_m")
        return _run_value(r, key)

    plt = _pyplot()
    npan = len(GRID_PANELS)
    fig, axes = plt.subplots(len(bags), npan, figsize=(3.6 * npan + 0.6, 0.45 * len(vb) + 2.4 * len(bags) + 0.6),
                             dpi=110, squeeze=False)
    for b_i, bag in enumerate(bags):
        for p_i, (key, title, scale) in enumerate(GRID_PANELS):
            ax = axes[b_i, p_i]
            m = np.full((len(vb), len(va)), np.nan)
            for r in rows:
                if str(r["bag"]) == bag:
                    m[vb.index(float(r[fb])), va.index(float(r[fa]))] = value(r, key) * scale
            ax.imshow(m, cmap="viridis_r" if key.startswith("rms") else "viridis", aspect="auto", origin="lower")
            finite = np.isfinite(m)
            mid = 0.5 * (np.nanmin(m) + np.nanmax(m)) if finite.any() else 0.0
            for (i, j), v in np.ndenumerate(m):
                if np.isfinite(v):
                    dark = (v > mid) == key.startswith("rms")  # the cell's colour is dark: white text
                    ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize="small",
                            color="white" if dark else "black")
            if key.startswith("rms") and finite.any():
                i, j = np.unravel_index(np.nanargmin(m), m.shape)
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="tab:red", lw=2.5))
            ax.set_xticks(range(len(va)), [la[v] for v in va], fontsize="small")
            ax.set_yticks(range(len(vb)), [lb[v] for v in vb], fontsize="small")
            ax.set_xlabel(names[0], fontsize="small")
            if p_i == 0:
                ax.set_ylabel((f"{Path(bag).name}\n" if len(bags) > 1 else "") + names[1], fontsize="small")
            ax.set_title(title, fontsize="medium")
    fig.suptitle(f"sweep of {fa} × {fb}: {len(rows)} replays (runs.csv); the smallest error outlined")
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)


def plot_wobble(w: ReportWindow, path: str | Path) -> Path:
    """Wobble, model and measured (paper Fig. 7): ``θx``–``θy`` trajectory (mrad), tilt (mrad), ``z_o`` (µm)."""
    plt = _pyplot()
    fig = plt.figure(figsize=(12, 6.5), dpi=110)
    gs = fig.add_gridspec(2, 2, width_ratios=(1, 1.4))
    ax_t = fig.add_subplot(gs[:, 0])
    ax_m = fig.add_subplot(gs[0, 1])
    ax_z = fig.add_subplot(gs[1, 1], sharex=ax_m)
    mq = w.measured_q
    for _r, s, alpha in _rev_lines(w):
        lw = 1.6 if alpha == 1 else 0.8
        last = alpha == 1
        x = _deg(w, s)
        ax_t.plot(w.q[s, 1] * 1e3, w.q[s, 2] * 1e3, color="tab:blue", alpha=alpha, lw=lw,
                  label="model" if last else None)
        ax_m.plot(x, w.tilt_rad[s] * 1e3, color="tab:blue", alpha=alpha, lw=lw, label="model" if last else None)
        ax_z.plot(x, w.q[s, 0] * 1e6, color="tab:blue", alpha=alpha, lw=lw, label="model" if last else None)
        if mq is not None:
            ax_t.plot(mq[s, 1] * 1e3, mq[s, 2] * 1e3, color="tab:red", ls="--", alpha=alpha, lw=lw,
                      label="measured (probes)" if last else None)
            ax_m.plot(x, np.hypot(mq[s, 1], mq[s, 2]) * 1e3, color="tab:red", ls="--", alpha=alpha, lw=lw,
                      label="measured (probes)" if last else None)
            ax_z.plot(x, mq[s, 0] * 1e6, color="tab:red", ls="--", alpha=alpha, lw=lw,
                      label="measured (probes)" if last else None)
    ax_t.set_xlabel("tilt θx (mrad)")
    ax_t.set_ylabel("tilt θy (mrad)")
    ax_t.set_title("tilt trajectory θx–θy")
    ax_t.set_aspect("equal", adjustable="datalim")
    ax_t.axhline(0, color="k", lw=0.5)
    ax_t.axvline(0, color="k", lw=0.5)
    ax_t.grid(True, alpha=0.3)
    ax_t.legend(loc="best", fontsize="small")
    ax_m.set_ylabel("tilt magnitude |θ| (mrad)")
    ax_m.set_title("tilt magnitude and axial displacement vs crank angle")
    _crank_axis(ax_m)
    ax_m.set_xlabel("")
    ax_m.legend(loc="best", fontsize="small")
    ax_z.set_ylabel("axial displacement $z_o$ (µm)")
    _crank_axis(ax_z)
    fig.suptitle(_title(w, "Orbiter wobble"))
    _layout(fig)
    _save(plt, fig, path)
    return Path(path)
