"""The rig simulator's physics (pure core, no ROS): SYNTHETIC rig data for the bundled bags.

Pieces (docs/rig.md has the full description and every named parameter):

1. **Shaft** — :func:`crank_kinematics`: steady speed, or rest then a quintic smooth-step ramp
   (finite crank acceleration, so the start-up inertia terms of eq. 7 stay bounded).
2. **Boundary pressures** — :func:`boundary_pressures`: suction/discharge from saturation
   temperatures (CoolProp, :mod:`orbiter_ros.model.thermo`); in a start-up they build up from the
   equalised pressure with a first-order time constant.
3. **Chambers** — :class:`ChamberPressureModel`: quasi-static compression over the scroll
   geometry. A gas pocket closes at crank 0 with volume ``V_0``; at age ``α`` (crank angle since
   closure) its pressure is ``p_suc · Π(V_0 / V(α))`` with ``Π`` the isentropic (or polytropic)
   pressure ratio of :class:`~orbiter_ros.model.thermo.CompressionCurve`. At the discharge angle the
   innermost pair opens into the discharge region and equalises with the plenum exponentially over
   ``discharge_equalisation_deg`` (over-compression: pressure falls to ``p_dis``; under-compression:
   it rises). Below ~``leak_speed_hz`` leakage equalises the pockets with suction.
4. **Backchamber** — fed from a port in the orbiter baseplate (the chamber the geometry says is
   over the port) or from discharge, through a first-order lag ``tau_s``.
5. **Sensors** — transducers read the chamber over them (``chamber_at``; a covered port holds its
   last reading) plus offset, drift and noise; probes read the baseplate motion plus runout
   (baseplate flatness in the orbiter frame), a mounting tilt, gain error, noise and quantisation.

The "measured" motion (the orbiter model integrated with a fine step) is in :func:`simulate_rig`.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.contract import SAMPLE_RATE_HZ  # the DAQ rate is part of the topic contract
from orbiter_ros.errors import InputDataError, not_text, yaml_error_text
from orbiter_ros.model.design import Design, config_path
from orbiter_ros.model.thermo import (
    CompressionCurve,
    GasState,
    discharge_pressure_pa,
    saturation_pressure_pa,
    suction_state,
)

F64 = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------
# Scenario parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CompressionParams:
    """Quasi-static compression: ``exponent`` None = isentropic; equalisation angle (deg); leak speed (Hz)."""

    exponent: float | None = None
    discharge_equalisation_deg: float = 25.0
    leak_speed_hz: float = 2.0


@dataclass(frozen=True)
class BackchamberParams:
    """Backchamber feed (``port`` | ``discharge``), port position (m, orbiter frame), lag (s)."""

    feed: str = "port"
    port_xy_m: tuple[float, float] = (0.0, -0.0245)
    tau_s: float = 0.08


@dataclass(frozen=True)
class SensorParams:
    """Named rig effects (docs/rig.md). Pressures in Pa, lengths in m, angles in rad."""

    transducer_noise_pa: float = 3000.0
    transducer_offset_pa: float = 5000.0
    transducer_drift_pa_s: float = 2000.0
    plenum_noise_pa: float = 1500.0
    probe_noise_m: float = 0.05e-6
    probe_quantum_m: float = 0.01e-6
    probe_gain_error: float = 0.01
    runout_dish_m: float = 0.4e-6
    runout_saddle_m: float = 0.25e-6
    runout_saddle_angle_rad: float = 0.6
    mounting_tilt_rad: tuple[float, float] = (2.0e-6, -1.5e-6)

    def ideal(self) -> SensorParams:
        """The same rig with every sensor effect switched off (noise-free, no runout/tilt/drift)."""
        return SensorParams(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.runout_saddle_angle_rad, (0.0, 0.0))


@dataclass(frozen=True)
class SpeedProfile:
    """Shaft speed: ``steady`` at ``speed_hz``, or ``ramp``: rest for ``t_rest_s``, then 0 -> speed in ``t_ramp_s``."""

    kind: str = "steady"
    speed_hz: float = 60.0
    t_rest_s: float = 0.0
    t_ramp_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """One rig-simulator scenario (config/scenarios.yaml); temperatures in K, times in s."""

    name: str
    description: str
    design: str
    fluid: str
    duration_s: float
    seed: int
    T_evap_K: float
    T_cond_K: float
    superheat_K: float
    speed: SpeedProfile
    compression: CompressionParams = field(default_factory=CompressionParams)
    backchamber: BackchamberParams = field(default_factory=BackchamberParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    max_step_s: float = 2.0e-6
    T_equalised_K: float | None = None
    pressure_tau_s: float = 0.6

    @property
    def is_startup(self) -> bool:
        """True when the shaft starts from rest (speed ramp)."""
        return self.speed.kind == "ramp"


def _num(d: Mapping[str, Any], key: str, where: str, *, default: Any = ..., lo: float | None = None,
         allow_none: bool = False) -> Any:
    if key not in d:
        if default is ...:
            raise InputDataError(f"scenario field '{where}.{key}': missing (required)")
        return default
    v = d[key]
    if v is None and allow_none:
        return None
    if isinstance(v, str):
        with contextlib.suppress(ValueError):
            v = float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise InputDataError(f"scenario field '{where}.{key}': must be a finite number, got {v!r}")
    if lo is not None and float(v) < lo:
        raise InputDataError(f"scenario field '{where}.{key}': must be >= {lo:g}, got {v!r}")
    return float(v)


def _merge(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def _section(cls: Any, data: Any, where: str) -> Any:
    if data is None:
        return cls()
    if not isinstance(data, Mapping):
        raise InputDataError(f"scenario field '{where}': must be a mapping")
    names = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise InputDataError(f"scenario field '{where}.{unknown[0]}': unknown key")
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("feed", "kind"):
            if not isinstance(v, str):
                raise InputDataError(f"scenario field '{where}.{k}': must be a string")
            kw[k] = v
        elif k in ("port_xy_m", "mounting_tilt_rad"):
            if not isinstance(v, (list, tuple)) or len(v) != 2:
                raise InputDataError(f"scenario field '{where}.{k}': must be a list of 2 numbers")
            kw[k] = tuple(_num({"v": e}, "v", f"{where}.{k}") for e in v)
        else:
            kw[k] = _num(data, k, where, lo=0.0, allow_none=(k == "exponent"))
    return cls(**kw)


def scenario_from_mapping(name: str, data: Mapping[str, Any], defaults: Mapping[str, Any] | None = None) -> Scenario:
    """Validate one scenario (merged over ``defaults``); errors name the field."""
    d = _merge(defaults or {}, data)
    where = f"scenarios.{name}"
    known = {"description", "design", "fluid", "duration_s", "seed", "T_evap_K", "T_cond_K", "superheat_K",
             "speed", "compression", "backchamber", "sensors", "motion", "T_equalised_K", "pressure_tau_s"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputDataError(f"scenario field '{where}.{unknown[0]}': unknown key")
    speed = _section(SpeedProfile, d.get("speed"), f"{where}.speed")
    if speed.kind not in ("steady", "ramp"):
        raise InputDataError(f"scenario field '{where}.speed.kind': must be 'steady' or 'ramp', got {speed.kind!r}")
    if speed.speed_hz <= 0:
        raise InputDataError(f"scenario field '{where}.speed.speed_hz': must be > 0")
    if speed.kind == "ramp" and speed.t_ramp_s <= 0:
        raise InputDataError(f"scenario field '{where}.speed.t_ramp_s': must be > 0 for a ramp")
    comp = _section(CompressionParams, d.get("compression"), f"{where}.compression")
    if comp.exponent is not None and comp.exponent < 1.0:
        raise InputDataError(f"scenario field '{where}.compression.exponent': must be >= 1 or null")
    bc = _section(BackchamberParams, d.get("backchamber"), f"{where}.backchamber")
    if bc.feed not in ("port", "discharge"):
        raise InputDataError(f"scenario field '{where}.backchamber.feed': must be 'port' or 'discharge'")
    if bc.tau_s <= 0:
        raise InputDataError(f"scenario field '{where}.backchamber.tau_s': must be > 0")
    motion = d.get("motion") or {}
    if not isinstance(motion, Mapping) or set(motion) - {"max_step_s"}:
        raise InputDataError(f"scenario field '{where}.motion': only max_step_s is allowed")
    seed = d.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputDataError(f"scenario field '{where}.seed': must be a non-negative integer")
    s = Scenario(
        name=name, description=str(d.get("description", "")), design=str(d.get("design", "reference_compressor.yaml")),
        fluid=str(d.get("fluid", "R410A")), duration_s=_num(d, "duration_s", where, default=2.0, lo=1e-3),
        seed=seed, T_evap_K=_num(d, "T_evap_K", where, lo=1.0), T_cond_K=_num(d, "T_cond_K", where, lo=1.0),
        superheat_K=_num(d, "superheat_K", where, default=11.0, lo=0.0), speed=speed, compression=comp,
        backchamber=bc, sensors=_section(SensorParams, d.get("sensors"), f"{where}.sensors"),
        max_step_s=_num(motion, "max_step_s", f"{where}.motion", default=2e-6, lo=1e-8),
        T_equalised_K=_num(d, "T_equalised_K", where, default=None, lo=1.0),
        pressure_tau_s=_num(d, "pressure_tau_s", where, default=0.6, lo=1e-6),
    )
    if s.T_cond_K <= s.T_evap_K:
        raise InputDataError(f"scenario field '{where}.T_cond_K': must exceed T_evap_K")
    if s.is_startup and s.T_equalised_K is None:
        raise InputDataError(f"scenario field '{where}.T_equalised_K': required for a start-up (speed.kind: ramp)")
    return s


def load_scenarios(path: str | Path | None = None) -> dict[str, Scenario]:
    """All scenarios of a scenarios YAML (default: the bundled ``config/scenarios.yaml``)."""
    p = Path(path) if path is not None else config_path("scenarios.yaml")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputDataError(f"{p}: cannot read scenarios: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise InputDataError(f"{p}: cannot read scenarios: {not_text(e)}") from None
    except yaml.YAMLError as e:
        raise InputDataError(f"{p}: scenarios not valid YAML: {yaml_error_text(e)}") from None
    if not isinstance(data, Mapping) or not isinstance(data.get("scenarios"), Mapping):
        raise InputDataError(f"{p}: needs a 'scenarios' mapping")
    defaults = data.get("defaults") or {}
    return {str(n): scenario_from_mapping(str(n), v or {}, defaults) for n, v in data["scenarios"].items()}


def get_scenario(name: str, path: str | Path | None = None) -> Scenario:
    """One scenario by name (InputDataError listing the known names if absent)."""
    sc = load_scenarios(path)
    if name not in sc:
        raise InputDataError(f"unknown scenario {name!r}; known: {', '.join(sc)}")
    return sc[name]


# --------------------------------------------------------------------------------------------
# Shaft and boundary pressures
# --------------------------------------------------------------------------------------------
def crank_kinematics(speed: SpeedProfile, t_s: ArrayLike) -> tuple[F64, F64, F64]:
    """Unwrapped crank angle θ (rad), speed Ω (rad/s), acceleration (rad/s²) at times ``t_s``.

    Ramp: ``Ω = Ω_f s(u)``, ``s = 10u³ − 15u⁴ + 6u⁵``, ``u = (t − t_rest)/t_ramp`` in [0, 1]; θ is
    its exact integral, so θ, Ω and the acceleration are continuous.
    """
    t = np.asarray(t_s, dtype=float)
    wf = TWO_PI * speed.speed_hz
    if speed.kind == "steady":
        return wf * t, np.full_like(t, wf), np.zeros_like(t)
    T = speed.t_ramp_s
    u = np.clip((t - speed.t_rest_s) / T, 0.0, 1.0)
    om = wf * (10 * u**3 - 15 * u**4 + 6 * u**5)
    acc = np.where((t > speed.t_rest_s) & (t < speed.t_rest_s + T), wf / T * (30 * u**2 - 60 * u**3 + 30 * u**4), 0.0)
    th_ramp = wf * T * (2.5 * u**4 - 3 * u**5 + u**6)
    after = np.maximum(t - speed.t_rest_s - T, 0.0)
    return th_ramp + wf * after, om, acc


@dataclass(frozen=True)
class Boundary:
    """Steady suction state, steady discharge pressure (Pa), equalised pressure (Pa, start-up only)."""

    suction: GasState
    p_dis_pa: float
    p_eq_pa: float | None


def boundary_state(s: Scenario) -> Boundary:
    """Steady suction and discharge levels of a scenario from its saturation temperatures (CoolProp)."""
    suc = suction_state(s.fluid, s.T_evap_K, s.superheat_K)
    p_dis = discharge_pressure_pa(s.fluid, s.T_cond_K)
    p_eq = saturation_pressure_pa(s.fluid, s.T_equalised_K, 1.0) if s.T_equalised_K is not None else None
    return Boundary(suc, p_dis, p_eq)


def boundary_pressures(s: Scenario, b: Boundary, t_s: ArrayLike) -> tuple[F64, F64]:
    """Suction and discharge pressure (Pa) vs time: steady, or built up from ``p_eq`` after the start."""
    t = np.asarray(t_s, dtype=float)
    ps = np.full_like(t, b.suction.p_pa)
    pd = np.full_like(t, b.p_dis_pa)
    if s.is_startup and b.p_eq_pa is not None:
        w = 1.0 - np.exp(-np.maximum(t - s.speed.t_rest_s, 0.0) / s.pressure_tau_s)
        ps = b.p_eq_pa + (b.suction.p_pa - b.p_eq_pa) * w
        pd = b.p_eq_pa + (b.p_dis_pa - b.p_eq_pa) * w
    return ps, pd


def first_order_lag(t_s: ArrayLike, target: ArrayLike, tau_s: float, y0: float) -> F64:
    """``y' = (target − y)/τ`` with ``target`` linear between samples (exact discretisation)."""
    t = np.asarray(t_s, dtype=float)
    u = np.asarray(target, dtype=float)
    y = np.empty_like(u)
    y[0] = y0
    dt = np.diff(t)
    a = np.exp(-dt / tau_s)
    # exact for piecewise-linear input: y1 = a y0 + (1-a) u0 + (u1-u0)(1 - tau/dt (1-a))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(dt > 0, 1.0 - tau_s / dt * (1.0 - a), 0.0)
    for i in range(len(dt)):
        y[i + 1] = a[i] * y[i] + (1 - a[i]) * u[i] + (u[i + 1] - u[i]) * g[i]
    return y


# --------------------------------------------------------------------------------------------
# Chambers: which chamber is over a point, and the quasi-static pressures
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Timeline:
    """A piecewise-constant chamber assignment over one revolution: on ``[edges[i], edges[i+1])``
    (crank rad, ``edges[0] = 0``, last edge ``2π``) the point is over ``names[i]`` (None: under a wrap)."""

    edges_rad: F64
    names: tuple[str | None, ...]

    def at(self, crank_rad: ArrayLike) -> NDArray[np.int64]:
        """Segment index at each crank angle (any real angle; taken mod 2π)."""
        th = np.mod(np.asarray(crank_rad, dtype=float), TWO_PI)
        return np.clip(np.searchsorted(self.edges_rad, th, side="right") - 1, 0, len(self.names) - 1)


def chamber_timeline(where: Any, coarse_deg: float = 2.0, tol_rad: float = 1e-6) -> Timeline:
    """Timeline of ``where(crank_rad) -> chamber name | None`` found on a coarse grid, edges bisected to ``tol_rad``.

    ``where`` is normally ``lambda th: geometry.chamber_at(x, y, th)`` (a fixed transducer) or the
    same at a point moving with the orbit (the backchamber port). Changes narrower than the coarse
    grid step are missed (the default 2° is well below the narrowest chamber passage here).
    """
    n = max(8, round(360.0 / coarse_deg))
    grid = np.linspace(0.0, TWO_PI, n + 1)
    vals = [where(float(t)) for t in grid[:-1]]
    vals.append(vals[0])
    edges = [0.0]
    names: list[str | None] = [vals[0]]
    for i in range(n):
        if vals[i + 1] == vals[i]:
            continue
        a, b = float(grid[i]), float(grid[i + 1])
        va = vals[i]
        while b - a > tol_rad:
            m = 0.5 * (a + b)
            if where(m) == va:
                a = m
            else:
                b = m
        if vals[i + 1] != names[-1]:
            edges.append(b)
            names.append(vals[i + 1] if i + 1 < n else vals[0])
    edges.append(TWO_PI)
    return Timeline(np.asarray(edges), tuple(names))


class ChamberPressureModel:
    """Quasi-static chamber pressures over the scroll geometry (module docstring, point 3).

    ``ratio(α)``: pressure ratio ``p/p_suc`` of a closed pocket at age ``α`` (rad of crank since
    suction closure, ``0 <= α < α_d``), from the geometry's chamber volumes (``V_0 = V_c1.1(0)``).
    ``α_d = θ_d + 2π (N_c,max − 1)`` is where the innermost pair opens to discharge.
    """

    def __init__(self, design: Design, curve: CompressionCurve, params: CompressionParams) -> None:
        from orbiter_ros.model.geometry import geometry_of

        self.design = design
        self.geom = geometry_of(design)
        g = self.geom
        self.names: tuple[str, ...] = g.names
        self.n_c = g.n_c_max
        self.theta_d = g.discharge_angle_rad
        self.alpha_d = self.theta_d + TWO_PI * (self.n_c - 1)
        self.curve = curve
        self.params = params
        # pocket volume vs age, tabulated from the geometry (0.05° steps within each revolution)
        per_rev = 7200
        al, vol = [], []
        for k in range(1, self.n_c + 1):
            hi = TWO_PI if k < self.n_c else self.theta_d
            th = np.linspace(0.0, hi, max(8, int(per_rev * hi / TWO_PI)), endpoint=(k == self.n_c))
            if k == self.n_c:
                th[-1] = np.nextafter(self.theta_d, 0.0)
            v = g.chambers(th).volume_m3[:, g.names.index(f"c1.{k}")]
            al.append(th + TWO_PI * (k - 1))
            vol.append(v)
        self._alpha = np.concatenate(al)
        self._vol = np.concatenate(vol)
        self.v0_m3 = float(self._vol[0])
        if not np.all(self._vol > 0):
            raise InputDataError(f"design {design.name}: non-positive compression-chamber volume in the geometry")
        self._ratio = curve.pressure_pa(self.v0_m3 / self._vol) / curve.suction.p_pa
        self.open_ratio = float(self._ratio[-1])  # p/p_suc just before the discharge opens

    def ratio(self, alpha_rad: ArrayLike) -> F64:
        """Pressure ratio ``p/p_suc`` of a closed pocket at age ``α`` (rad), ``0 <= α < α_d``."""
        return np.interp(np.asarray(alpha_rad, dtype=float), self._alpha, self._ratio)

    def volume_m3(self, alpha_rad: ArrayLike) -> F64:
        """Volume (m³) of the pocket of age ``α`` (rad), from the geometry."""
        return np.interp(np.asarray(alpha_rad, dtype=float), self._alpha, self._vol)

    def pressures_pa(self, crank_rad: ArrayLike, omega_rad_s: ArrayLike, p_suc_pa: ArrayLike,
                     p_dis_pa: ArrayLike) -> F64:
        """Pressure (Pa) of every chamber of :attr:`names` (columns) at each sample (rows).

        Absent chambers (``c·.N`` after ``θ_d``) carry the pressure of the region their gas went into
        (the discharge region), so every column is finite.
        """
        th = np.mod(np.asarray(crank_rad, dtype=float), TWO_PI)
        om = np.abs(np.asarray(omega_rad_s, dtype=float))
        ps = np.asarray(p_suc_pa, dtype=float) * np.ones_like(th)
        pd = np.asarray(p_dis_pa, dtype=float) * np.ones_like(th)
        wl = TWO_PI * self.params.leak_speed_hz
        w = om**2 / (om**2 + wl**2) if wl > 0 else np.ones_like(th)
        since = np.mod(th - self.theta_d, TWO_PI)  # crank angle since the last discharge opening
        p_open = ps * self.open_ratio
        eq = math.radians(max(self.params.discharge_equalisation_deg, 1e-9))
        p_d = pd + (p_open - pd) * np.exp(-since / eq)
        p_d = pd + w * (p_d - pd)
        out = np.empty((th.size, len(self.names)))
        col = self.names.index
        out[:, col("s1")] = ps
        out[:, col("s2")] = ps
        for k in range(1, self.n_c + 1):
            a = th + TWO_PI * (k - 1)
            closed = a < self.alpha_d
            pc = ps * self.ratio(np.minimum(a, self.alpha_d))
            pc = ps + w * (pc - ps)
            v = np.where(closed, pc, p_d)
            out[:, col(f"c1.{k}")] = v
            out[:, col(f"c2.{k}")] = v
        for nm in ("d1", "d2", "dd", "ddd"):
            if nm in self.names:
                out[:, col(nm)] = p_d
        return out


# --------------------------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------------------------
def read_timeline(tl: Timeline, crank_rad: F64, chamber_p: F64, names: tuple[str, ...], fallback: F64) -> F64:
    """Pressure seen at a point with chamber timeline ``tl``: the chamber's pressure, or the last one
    seen while the point is covered by a wrap (``fallback`` before the first uncovered sample)."""
    seg = tl.at(crank_rad)
    idx = np.array([names.index(n) if n is not None and n in names else -1 for n in tl.names])
    # points outside every chamber (the suction plenum "sa") read suction
    sa = np.array([n == "sa" for n in tl.names])
    j = idx[seg]
    val = np.where(j >= 0, chamber_p[np.arange(len(seg)), np.maximum(j, 0)], np.nan)
    val = np.where(sa[seg], chamber_p[:, names.index("s1")], val)
    # forward-fill the covered samples
    ok = np.isfinite(val)
    last = np.where(ok, np.arange(len(val)), -1)
    last = np.maximum.accumulate(last)
    return np.where(last >= 0, val[np.maximum(last, 0)], fallback)


def probe_runout_m(x_m: ArrayLike, y_m: ArrayLike, sp: SensorParams, radius_m: float) -> F64:
    """Baseplate bottom-surface flatness (m) at orbiter-frame points: a dish plus a saddle (∝ r²/R²)."""
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    r2 = (x * x + y * y) / radius_m**2
    phi = np.arctan2(y, x)
    return np.asarray(-sp.runout_dish_m * r2 + sp.runout_saddle_m * r2 * np.cos(2 * (phi - sp.runout_saddle_angle_rad)),
                      dtype=float)


# --------------------------------------------------------------------------------------------
# The whole rig
# --------------------------------------------------------------------------------------------
PHYSICS_OVERSAMPLE = 32
"""The loads and the motion are computed at 32 × the DAQ rate (34.56 kHz: 0.625° of crank at 60 Hz;
the solver sub-steps further, to ``Scenario.max_step_s``) and the DAQ samples every 32nd point."""


def sample_stamps_ns(n: int, t0_ns: int, rate_hz: float = SAMPLE_RATE_HZ) -> NDArray[np.int64]:
    """Stamps (ns) of ``n`` samples at ``rate_hz`` from ``t0_ns``: ``t0 + round(k 1e9 / rate)`` (exact integers)."""
    k = np.arange(n, dtype=np.int64)
    num = 1_000_000_000
    den = round(rate_hz)
    if abs(den - rate_hz) > 1e-9:
        return t0_ns + np.round(k * (1e9 / rate_hz)).astype(np.int64)
    return t0_ns + (k * num + den // 2) // den


@dataclass
class RigRun:
    """A simulated rig run at the DAQ rate (one row per sample). SYNTHETIC data. SI units.

    ``pressures_pa`` columns follow ``pressure_names`` (the contract: transducers, backchamber,
    suction, discharge) and are the *measured* readings (noise, offset, drift); ``*_true`` are the
    model's values. ``q_true`` is the "measured" motion (z_o [m], θx, θy [rad]) of the fine-step
    solver; ``probes_m`` the probe readings with the rig effects, ``probes_true_m`` without.
    """

    scenario: Scenario
    design: Design
    stamp_ns: NDArray[np.int64]
    t_s: F64
    crank_rad: F64
    omega_rad_s: F64
    chamber_names: tuple[str, ...]
    chamber_p_pa: F64
    p_suc_pa: F64
    p_dis_pa: F64
    p_bc_pa: F64
    transducer_names: tuple[str, ...]
    transducer_true_pa: F64
    pressure_names: tuple[str, ...]
    pressures_pa: F64
    probe_names: tuple[str, ...]
    q_true: F64
    probes_true_m: F64
    probes_m: F64
    timelines: dict[str, Timeline]
    motion_source: str
    port_timeline: Timeline | None = None
    extra: dict[str, Any] = field(default_factory=dict)


_TIMELINES: dict[Any, Timeline] = {}


def transducer_timelines(design: Design) -> dict[str, Timeline]:
    """Chamber timeline (over one revolution) of every transducer of the design, from ``chamber_at`` (cached)."""
    from orbiter_ros.model.geometry import geometry_of

    g = geometry_of(design)
    out = {}
    for tr in design.instrumentation.transducers:
        key = (design.wrap, "fixed", tr.x_m, tr.y_m)
        if key not in _TIMELINES:
            _TIMELINES[key] = chamber_timeline(lambda th, x=tr.x_m, y=tr.y_m: g.chamber_at(x, y, th))
        out[tr.name] = _TIMELINES[key]
    return out


def port_timeline(design: Design, port_xy_m: tuple[float, float]) -> Timeline:
    """Chamber timeline of the backchamber port (a point on the orbiter: it moves with the orbit; cached)."""
    from orbiter_ros.model.geometry import geometry_of, orbit_centre_m

    key = (design.wrap, "orbiting", float(port_xy_m[0]), float(port_xy_m[1]))
    if key in _TIMELINES:
        return _TIMELINES[key]
    g = geometry_of(design)

    def where(th: float) -> str | None:
        cx, cy = orbit_centre_m(design, th)
        return g.chamber_at(float(cx) + port_xy_m[0], float(cy) + port_xy_m[1], th)

    _TIMELINES[key] = chamber_timeline(where)
    return _TIMELINES[key]


def simulate_rig(s: Scenario, design: Design | None = None, *, duration_s: float | None = None,
                 seed: int | None = None, t0_ns: int = 0, ideal_sensors: bool = False,
                 motion: bool = True, progress: Callable[[int, int], None] | None = None) -> RigRun:
    """Simulate the rig for a scenario: DAQ samples of crank, pressures and probes (SYNTHETIC).

    ``ideal_sensors``: no noise/offset/drift/runout/tilt (the tests' noise-free rig). ``motion``:
    False skips the orbiter model (probes then read zero motion + rig effects; for pressure studies).
    ``progress(done, total)``: called as the orbiter model advances over the fine time base (most of the time;
    ~0.6 s per second of rig data on 2 cores), with its points done and in all.
    """
    from orbiter_ros.model.design import load_design
    from orbiter_ros.model.geometry import orbit_centre_m

    d = design if design is not None else load_design(config_path(s.design))
    T = s.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(T) and T > 0):
        raise InputDataError(f"duration must be > 0 s, got {duration_s!r}")
    sd = s.seed if seed is None else int(seed)
    sp = s.sensors.ideal() if ideal_sensors else s.sensors
    n = math.floor(T * SAMPLE_RATE_HZ + 1e-9) + 1
    stamps = sample_stamps_ns(n, t0_ns)
    t_s = (stamps - stamps[0]).astype(float) * 1e-9
    # fine (physics) time base: the DAQ samples are every PHYSICS_OVERSAMPLE-th point
    nf = (n - 1) * PHYSICS_OVERSAMPLE + 1
    tf = np.interp(np.arange(nf) / PHYSICS_OVERSAMPLE, np.arange(n), t_s)
    thf, omf, accf = crank_kinematics(s.speed, tf)
    b = boundary_state(s)
    psf, pdf = boundary_pressures(s, b, tf)
    curve = CompressionCurve(b.suction, exponent=s.compression.exponent,
                             max_ratio=max(12.0, 1.5 * _volume_ratio(d)))
    cm = ChamberPressureModel(d, curve, s.compression)
    chf = cm.pressures_pa(thf, omf, psf, pdf)
    # backchamber
    ptl: Timeline | None = None
    if s.backchamber.feed == "port":
        ptl = port_timeline(d, s.backchamber.port_xy_m)
        target = read_timeline(ptl, thf, chf, cm.names, psf)
    else:
        target = pdf
    if s.is_startup:
        y0 = float(target[0])
    else:  # steady: start at the revolution-average of the port pressure (no start transient)
        rev = tf <= tf[0] + 1.0 / s.speed.speed_hz
        y0 = float(np.mean(target[rev]))
    pbf = first_order_lag(tf, target, s.backchamber.tau_s, y0)
    # "measured" motion
    if motion:
        qf, source = measured_motion(d, s, tf, thf, omf, accf, cm.names, chf, pbf, progress)
    else:
        qf, source = np.zeros((nf, 3)), "none (motion=False)"
    sl = slice(0, nf, PHYSICS_OVERSAMPLE)
    th, om = thf[sl], omf[sl]
    chp, ps, pd, pb, q = chf[sl], psf[sl], pdf[sl], pbf[sl], qf[sl]
    # transducers: the chamber over each one (geometry), plus offset, drift, noise
    rng = np.random.default_rng(sd)
    tls = transducer_timelines(d)
    tnames = tuple(tls)
    ttrue = np.column_stack([read_timeline(tls[k], th, chp, cm.names, ps) for k in tnames]) if tnames \
        else np.zeros((n, 0))
    nt = len(tnames)
    off = rng.uniform(-1, 1, nt) * sp.transducer_offset_pa
    drift = rng.uniform(-1, 1, nt) * sp.transducer_drift_pa_s
    probes = d.instrumentation.probes
    gain = 1.0 + rng.uniform(-1, 1, len(probes)) * sp.probe_gain_error
    tmeas = ttrue + off + drift * t_s[:, None] + rng.normal(0.0, 1.0, ttrue.shape) * sp.transducer_noise_pa
    plen = np.column_stack([pb, ps, pd])
    plen_meas = plen + rng.normal(0.0, 1.0, plen.shape) * sp.plenum_noise_pa
    # probes: motion + runout (orbiter-frame flatness) + mounting tilt + gain + noise + quantisation
    from orbiter_ros.model.probes import probe_displacements_m

    pxy = np.array([[p.x_m, p.y_m] for p in probes]).reshape(-1, 2)
    cx, cy = orbit_centre_m(d, th)
    cxy = np.column_stack([cx, cy])
    dtrue = probe_displacements_m(q, pxy, cxy)
    xo = pxy[None, :, 0] - cx[:, None]
    yo = pxy[None, :, 1] - cy[:, None]
    ax, ay = sp.mounting_tilt_rad
    # a probe plane tilted by (ax, ay): static offsets (ax Y - ay X) and the orbit's projection on the
    # probe axis (ax c_y - ay c_x)
    tilt = (ax * pxy[None, :, 1] - ay * pxy[None, :, 0]) + (ax * cy - ay * cx)[:, None]
    runout = probe_runout_m(xo, yo, sp, d.body.baseplate_radius_m)
    dmeas = gain[None, :] * (dtrue + runout + tilt) + rng.normal(0.0, 1.0, dtrue.shape) * sp.probe_noise_m
    if sp.probe_quantum_m > 0:
        dmeas = np.round(dmeas / sp.probe_quantum_m) * sp.probe_quantum_m
    from orbiter_ros.contract import pressure_channels, probe_channels

    pm = np.column_stack([tmeas, plen_meas]) if nt else plen_meas
    for arr, what in ((pm, "pressure"), (dmeas, "probe"), (chp, "chamber pressure")):
        if not np.all(np.isfinite(arr)):
            raise InputDataError(f"scenario {s.name}: non-finite simulated {what}")
    return RigRun(scenario=s, design=d, stamp_ns=stamps, t_s=t_s, crank_rad=np.mod(th, TWO_PI), omega_rad_s=om,
                  chamber_names=cm.names, chamber_p_pa=chp, p_suc_pa=ps, p_dis_pa=pd, p_bc_pa=pb,
                  transducer_names=tnames, transducer_true_pa=ttrue, pressure_names=pressure_channels(d),
                  pressures_pa=pm, probe_names=probe_channels(d), q_true=q, probes_true_m=dtrue, probes_m=dmeas,
                  timelines=tls, motion_source=source, port_timeline=ptl,
                  extra={"seed": sd, "open_ratio": cm.open_ratio, "alpha_d_rad": cm.alpha_d, "v0_m3": cm.v0_m3,
                         "p_suc_steady_pa": b.suction.p_pa, "p_dis_steady_pa": b.p_dis_pa})


def _volume_ratio(d: Design) -> float:
    from orbiter_ros.model.geometry import geometry_of

    return float(geometry_of(d).volume_ratio)


PROGRESS_POINTS = 50_000
"""Fine-time-base points per progress report of :func:`measured_motion` (~0.3 s of work at 0.1° steps on 2 cores)."""


def measured_motion(d: Design, s: Scenario, t_s: F64, crank_unwrapped_rad: F64, omega_rad_s: F64,
                    accel_rad_s2: F64, chamber_names: tuple[str, ...], chamber_p_pa: F64,
                    p_bc_pa: F64, progress: Callable[[int, int], None] | None = None) -> tuple[F64, str]:
    """The "measured" orbiter motion ``q`` (n, 3): the loads of the true chamber pressures
    (:class:`orbiter_ros.model.loads.LoadModel`, per-chamber input) driving the constrained solver
    (:class:`orbiter_ros.model.solver.OrbiterSolver`) with substeps of at most ``s.max_step_s``
    (0.1° of crank nominal), at rest at ``t_s[0]`` in the static equilibrium under the first sample's loads,
    gravity and the orbit's centrifugal force (``orbiter_ros.model.statics``), as the replay's dynamics stage
    starts: a rig at rest has settled (before: ``q = 0``, from which the "measured" motion fell and rang for
    ~15 ms, e.g. ``z_o`` −0.3 → −7.6 → −4.4 µm at the start-up bag's start).

    Returns ``(q, source)``; ``source`` says which load model produced it. ``progress(done, total)``: called
    after each :data:`PROGRESS_POINTS` points (the solver runs them as consecutive batches: the same numbers).
    """
    from orbiter_ros.model.solver import OrbiterSolver
    from orbiter_ros.model.statics import static_equilibrium

    th = np.mod(crank_unwrapped_rad, TWO_PI)
    F, source = rig_loads(d, th, omega_rad_s, accel_rad_s2, chamber_names, chamber_p_pa, p_bc_pa)
    sol = OrbiterSolver(d, max_step_s=s.max_step_s, step_deg=0.1)
    q0, _ = static_equilibrium(d, sol.constraints, float(th[0]), float(omega_rad_s[0]),
                               float(F[0, 0]), float(F[0, 1]), float(F[0, 2]))
    sol.reset(float(t_s[0]), float(th[0]), float(omega_rad_s[0]), q=q0)
    n = len(t_s)
    step = n if progress is None else PROGRESS_POINTS
    q = np.empty((n, 3))
    for i in range(0, n, step):
        j = min(n, i + step)
        q[i:j] = sol.advance_many(t_s[i:j], th[i:j], omega_rad_s[i:j], F[i:j]).q
        if progress is not None:
            progress(j, n)
    return q, f"OrbiterSolver(max_step_s={s.max_step_s:g}, step_deg=0.1) + {source}"


def rig_loads(d: Design, crank_rad: F64, omega_rad_s: F64, accel_rad_s2: F64, chamber_names: tuple[str, ...],
              chamber_p_pa: F64, p_bc_pa: F64) -> tuple[F64, str]:
    """``(F_z [N], M_x [N m], M_y [N m])`` (n, 3) about ``O_o`` from per-chamber pressures and the backchamber.

    Uses :class:`orbiter_ros.model.loads.LoadModel` (``from_chamber_pressures``).
    """
    from orbiter_ros.model.loads import LoadModel

    lm = LoadModel(d)
    p = {n: chamber_p_pa[:, j] for j, n in enumerate(chamber_names)}
    ls = lm.from_chamber_pressures(crank_rad, p, p_bc_pa, omega_rad_s=omega_rad_s, alpha_rad_s2=accel_rad_s2)
    tot = ls.total
    F = np.column_stack([tot.Fz_N, tot.Mx_Nm, tot.My_Nm]).astype(np.float64)
    return F, "LoadModel.from_chamber_pressures"
