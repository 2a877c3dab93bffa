"""The records that flow through the pipeline: chunks of samples as numpy arrays (SI units).

Every chunk carries ``stamp_ns`` (int64 ns, the acquisition stamp of each sample, copied to the
output messages' headers) and ``t_s`` (float64 s, run time since the first sample of the run, which
is what the physics uses: small numbers, exact differences).

A *chunk* holds ``N >= 1`` consecutive samples of one stage's output, as a struct of arrays
(one row per sample). The ROS nodes handle chunks of one sample, the offline replay chunks of
many; the stages compute the same numbers either way. No ROS imports here.

Flow: ``RigChunk`` (bag / rig) → ingest → ``LoadChunk`` → dynamics → ``StateChunk`` →
monitor → ``MonitorChunk`` (+ ``ContactEvent`` list).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.model.constraints import FAMILIES  # the contact families (paper λ1–λ8): one source

F64 = NDArray[np.float64]

__all__ = ["FAMILIES", "LOAD_COLUMNS", "ContactEvent", "LoadChunk", "MonitorChunk", "RigChunk", "StateChunk"]

LOAD_COLUMNS = ("Fz_N", "Mx_Nm", "My_Nm", "Fx_N", "Fy_N", "Mz_Nm", "Fr_N", "Ft_N")
"""Load columns of :class:`LoadChunk` (about ``O_o``, fixed-frame axes; ``Fr``/``Ft`` radial/tangential)."""


@dataclass
class RigChunk:
    """Rig samples: crank angle and speed, pressure channels, optional probe displacements.

    ``pressures_pa[:, j]`` is channel ``pressure_names[j]`` (transducers, ``backchamber``,
    ``suction``, ``discharge`` — or chamber names for per-chamber input). ``probes_m[:, j]`` is the
    axial displacement (m, + towards the fixed scroll) seen by probe ``probe_names[j]``.
    """

    stamp_ns: NDArray[np.int64]
    t_s: F64
    crank_rad: F64
    omega_rad_s: F64
    pressure_names: tuple[str, ...]
    pressures_pa: F64
    probe_names: tuple[str, ...] = ()
    probes_m: F64 | None = None

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def slice(self, a: int, b: int) -> RigChunk:
        """Samples ``a:b`` as a new chunk (views)."""
        return RigChunk(self.stamp_ns[a:b], self.t_s[a:b], self.crank_rad[a:b], self.omega_rad_s[a:b],
                        self.pressure_names, self.pressures_pa[a:b], self.probe_names,
                        None if self.probes_m is None else self.probes_m[a:b])


@dataclass
class LoadChunk:
    """Forcing functions per sample (paper Fig. 6): ``values[:, k]`` is ``LOAD_COLUMNS[k]``."""

    stamp_ns: NDArray[np.int64]
    t_s: F64
    crank_rad: F64
    omega_rad_s: F64
    values: F64

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def column(self, name: str) -> F64:
        return self.values[:, LOAD_COLUMNS.index(name)]


@dataclass
class StateChunk:
    """Orbiter state per sample from the dynamics stage.

    ``q``, ``qd``, ``qdd``: ``(N, 3)`` in ``(z_o [m], θx [rad], θy [rad])`` and rates.
    ``contact_force_N[:, f]``: resultant normal force of family ``FAMILIES[f]`` (>= 0);
    ``min_gap_m[:, f]``: its smallest gap; ``active_points[:, f]``: points in contact.
    ``energy_J``: cumulative energy terms (columns ``ENERGY_COLUMNS`` of the solver).
    """

    stamp_ns: NDArray[np.int64]
    t_s: F64
    crank_rad: F64
    omega_rad_s: F64
    q: F64
    qd: F64
    qdd: F64
    contact_force_N: F64
    min_gap_m: F64
    active_points: NDArray[np.int64]
    energy_J: F64 = field(default_factory=lambda: np.zeros((0, 0)))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass
class ContactEvent:
    """One contact episode of a family: onset/release crank angle and time, duration, peak force."""

    family: str
    onset_t_s: float
    onset_crank_rad: float
    release_t_s: float
    release_crank_rad: float
    peak_force_N: float

    @property
    def duration_s(self) -> float:
        return self.release_t_s - self.onset_t_s


@dataclass
class MonitorChunk:
    """Wobble and model-vs-measured per sample.

    ``tilt_rad``: tilt magnitude ``sqrt(θx² + θy²)``; ``tilt_direction_rad``: direction (in the
    fixed x-y plane) of the baseplate's highest point, ``atan2(θx, −θy)`` (a point ``(x, y)`` rises by
    ``y θx − x θy``); ``z_o_m``. ``measured_q``: ``(N, 3)`` reconstructed from the probes (NaN-free;
    absent when no probes are recorded), ``error_q = q_model − q_measured``.
    """

    stamp_ns: NDArray[np.int64]
    t_s: F64
    crank_rad: F64
    tilt_rad: F64
    tilt_direction_rad: F64
    z_o_m: F64
    measured_q: F64 | None = None
    error_q: F64 | None = None
    events: list[ContactEvent] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def concat_chunks(chunks: Sequence[Any]) -> Any:
    """Consecutive record chunks of one type as one (per-sample arrays concatenated, event lists joined)."""
    c0 = chunks[0]
    if c0 is None:
        return None
    kw: dict[str, Any] = {}
    for k, v in vars(c0).items():
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == len(c0):
            kw[k] = np.concatenate([getattr(c, k) for c in chunks])
        elif isinstance(v, list):
            kw[k] = [e for c in chunks for e in getattr(c, k)]
        else:
            kw[k] = v
    return type(c0)(**kw)
