"""Gas loads on the orbiting scroll: the forcing functions ``F_z, M_x, M_y`` about ``O_o`` (paper eq. 5/7, §4.2).

From per-chamber pressures (or pressure transducers in the fixed scroll, mapped to chambers)
and the backchamber pressure, at each crank angle (docs/model.md, "Gas loads"):

- ``gas_axial``: each chamber's pressure on its projected area of the orbiter baseplate top
  (``-z``), at the chamber centroid; the suction plenum ``sa`` over the rest of the baseplate top;
- ``wrap_tips``: the tip-gap pressure (mean of the two chambers either side) on the orbiting
  wrap's tip and on the orbiter baseplate under the fixed wrap's tip (``-z``);
- ``backchamber``: ``+z`` on the baseplate bottom over the seal-bounded annuli (centred on ``O_o``);
- ``gas_inplane``: the in-plane gas force on the orbiting wrap flanks at ``z = t_bp + h/2`` and
  its spin moment ``M_z`` about the orbiter axis;
- ``hub``: the drive (hub bearing) reaction ``F_hub = m c'' - F_gas`` at ``z = -l_hub/2``.

The orbiter's own inertia (its tilting moment through ``e_cz``) is in the equations of motion
(:mod:`orbiter_ros.model.eom`), not here. Moments about ``O_o`` of a force ``F`` at orbiter-frame
point ``r``: ``M = r x F``. Oldham coupling: assumed to react only ``M_z`` by a pure couple
(no net in-plane force, no tilting moment); not part of the LoadSet.

Per-sample evaluation interpolates tables precomputed on a fine crank grid (both discharge
regimes, split at ``theta_d`` so the chamber hand-over is exact) in one numba kernel.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.errors import DesignError, InputDataError
from orbiter_ros.model.cache import cached_arrays
from orbiter_ros.model.design import Design, OrbiterBody, SensorPosition, WrapGeometry
from orbiter_ros.model.geometry import _GW, _GX, TWO_PI, ScrollGeometry, geometry_of, orbit_centre_m
from orbiter_ros.model.involute import involute_xy

CONTRIBUTIONS = ("gas_axial", "wrap_tips", "backchamber", "gas_inplane", "hub")
COLUMNS = ("Fz_N", "Mx_Nm", "My_Nm", "Fx_N", "Fy_N", "Fr_N", "Ft_N", "Mz_Nm")
_TAB = 4  # tabulated contributions (hub is derived per sample)


@dataclass(frozen=True)
class LoadComponents:
    """One set of load columns (arrays over samples): forces (N), moments (N m) about ``O_o``.

    ``Fr`` is along ``e_r = (cos psi, sin psi)`` (from the shaft axis to the orbit centre,
    positive outwards), ``Ft`` along ``e_t = (sin psi, -cos psi)``, the direction of the orbiting
    motion for a positive shaft speed (a negative ``Ft`` opposes the motion).
    """

    Fz_N: NDArray[np.float64]
    Mx_Nm: NDArray[np.float64]
    My_Nm: NDArray[np.float64]
    Fx_N: NDArray[np.float64]
    Fy_N: NDArray[np.float64]
    Fr_N: NDArray[np.float64]
    Ft_N: NDArray[np.float64]
    Mz_Nm: NDArray[np.float64]

    def as_dict(self) -> dict[str, NDArray[np.float64]]:
        """Columns by name."""
        return {c: getattr(self, c) for c in COLUMNS}


@dataclass(frozen=True)
class LoadSet:
    """Loads at N samples.

    ``total.Fz_N, total.Mx_Nm, total.My_Nm``: the forcing functions of eq. 7 (sum of every
    contribution). ``total.Fx_N .. total.Mz_Nm``: the gas in-plane force and spin moment on the
    wrap flanks (the same as ``contributions['gas_inplane']``; the in-plane sum including the hub
    reaction is ``m c''`` by construction). ``contributions``: each term separately.
    """

    crank_rad: NDArray[np.float64]
    total: LoadComponents
    contributions: dict[str, LoadComponents]
    array: NDArray[np.float64] = field(repr=False)  # (N, 6, 8): contributions then total


# ------------------------------------------------------------------------------------------
# Table construction
# ------------------------------------------------------------------------------------------
def _strip_moments(g: ScrollGeometry, a: NDArray[np.float64],
                   b: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Area and first moments (fixed frame) of the fixed wrap's strip ``phi in [a, b]`` (clipped to the strips).

    The strip is ``r_b e(phi) + L n(phi)``, ``L`` in ``[r_b (phi - phi_i0), r_b (phi - phi_o0)]``, ``dA = L dL dphi``.
    """
    a = np.clip(a, g.phi_is, g.phi_ie)
    b = np.clip(b, g.phi_is, g.phi_ie)
    b = np.maximum(a, b)
    half = 0.5 * (b - a)
    phi = (0.5 * (a + b))[:, None] + half[:, None] * _GX[None, :]
    w = _GW[None, :] * half[:, None]
    L1 = g.rb * (phi - g.phi_i0)
    L2 = g.rb * (phi - g.phi_o0)
    q2 = 0.5 * (L2**2 - L1**2)
    q3 = (L2**3 - L1**3) / 3.0
    c, s = np.cos(phi), np.sin(phi)
    A = np.sum(w * q2, axis=1)
    Sx = np.sum(w * (g.rb * c * q2 + s * q3), axis=1)
    Sy = np.sum(w * (g.rb * s * q2 - c * q3), axis=1)
    return A, Sx, Sy


def _intervals(g: ScrollGeometry, th: NDArray[np.float64], regime: int) -> tuple[list[Any], list[Any], str]:
    """Which chamber faces each stretch of a wrap's inner and outer involute (names with side ``{}``)."""
    nc = g.n_c_max - regime
    pc = [g._contact(th, j) for j in range(nc + 1)]
    ie = np.full_like(th, g.phi_ie)
    central = "ddd" if regime == 1 else "dd"
    inner: list[Any] = [("s{}", pc[0], ie)]
    outer: list[Any] = [("sa", ie - math.pi, ie), ("s{}", pc[0] - math.pi, ie - math.pi)]
    for k in range(1, nc + 1):
        inner.append((f"c{{}}.{k}", pc[k], pc[k - 1]))
        outer.append((f"c{{}}.{k}", pc[k] - math.pi, pc[k - 1] - math.pi))
    inner.append((central, np.full_like(th, g.phi_is), pc[nc]))
    outer.append((central, np.full_like(th, g.phi_os), pc[nc] - math.pi))
    return inner, outer, central


def _region_areas(d: Design) -> list[tuple[str, float]]:
    """Backchamber-side annuli of the baseplate bottom: (pressure source, area m²)."""
    gl = d.gas_loads
    R = d.body.baseplate_radius_m
    radii = sorted(s.r_m for s in d.seals)
    inner = gl.inside_inner_seal or ("backchamber" if len(radii) == 1 else "discharge")
    out = [(inner, math.pi * radii[0] ** 2)]
    for r0, r1 in itertools.pairwise(radii):
        out.append(("backchamber", math.pi * (r1**2 - r0**2)))
    if len(radii) == 1:
        out[0] = ("backchamber", out[0][1])
    out.append((gl.outside_outer_seal, math.pi * (R**2 - radii[-1] ** 2)))
    return out


def _build_tables(inp: TableInputs, g: ScrollGeometry, th: NDArray[np.float64], regime: int,
                  channels: tuple[str, ...]) -> NDArray[np.float64]:
    """Per-unit-pressure loads ``T[node, contribution, channel, (Fz, Mx, My, Fx, Fy, Mz)]`` for one regime."""
    col = {n: i for i, n in enumerate(channels)}
    n = th.size
    T = np.zeros((n, _TAB, len(channels), 6))
    cx, cy = (np.asarray(v) for v in orbit_centre_m(g, th))
    R = inp.body.baseplate_radius_m
    z_f = inp.body.baseplate_thickness_m + 0.5 * g.h

    def axial(k: int, ch: str, A: NDArray[np.float64], Sx: NDArray[np.float64], Sy: NDArray[np.float64]) -> None:
        # force -A (per Pa) at the centroid; orbiter-frame first moments S - c A
        i = col[ch]
        T[:, k, i, 0] -= A
        T[:, k, i, 1] -= Sy - cy * A
        T[:, k, i, 2] += Sx - cx * A

    # chamber floors and the suction plenum on the rest of the disc
    A, Sx, Sy = g._raw(th, regime)
    rest_A = np.full(n, math.pi * R**2)
    rest_Sx = cx * rest_A
    rest_Sy = cy * rest_A
    for i, name in enumerate(g.names):
        axial(0, name, A[:, i], Sx[:, i], Sy[:, i])
        rest_A -= A[:, i]
        rest_Sx -= Sx[:, i]
        rest_Sy -= Sy[:, i]
    wA, wSx, wSy = g._green([("F", "i", np.array([g.phi_is]), np.array([g.phi_ie])),
                             ("F", "o", np.array([g.phi_ie]), np.array([g.phi_os]))], np.zeros(1), np.zeros(1))
    fixed_w = (np.full(n, wA[0]), np.full(n, wSx[0]), np.full(n, wSy[0]))
    orb_w = (fixed_w[0], cx * fixed_w[0] - fixed_w[1], cy * fixed_w[0] - fixed_w[2])
    for wa, wx, wy in (fixed_w, orb_w):
        rest_A -= wa
        rest_Sx -= wx
        rest_Sy -= wy
    axial(0, "sa", rest_A, rest_Sx, rest_Sy)

    # wrap tips: strips between the involutes get the mean of the chambers either side
    inner, outer, central = _intervals(g, th, regime)
    sA, sSx, sSy = _strip_moments(g, np.full(n, g.phi_is), np.full(n, g.phi_ie))
    end = (fixed_w[0] - sA, fixed_w[1] - sSx, fixed_w[2] - sSy)
    axial(1, central, *end)
    axial(1, central, end[0], cx * end[0] - end[1], cy * end[0] - end[2])
    for scroll, side_in, side_out in (("F", "1", "2"), ("O", "2", "1")):
        for lst, side in ((inner, side_in), (outer, side_out)):
            for tmpl, lo, hi in lst:
                a, sx, sy = _strip_moments(g, lo, hi)
                if scroll == "O":
                    sx, sy = cx * a - sx, cy * a - sy
                axial(1, tmpl.format(side), 0.5 * a, 0.5 * sx, 0.5 * sy)

    # backchamber: +z on the annuli, centred on O_o
    for src, area in inp.regions:
        if src == "suction":
            T[:, 2, col["sa"], 0] += area
        elif src == "discharge":
            T[:, 2, col[central], 0] += area
        else:
            T[:, 2, col["backchamber"], 0] += area

    # in-plane flank forces on the orbiting wrap (chord formula), z = t_bp + h/2
    f_out = g.wrap_outlines(0.0, 0.01)[0]
    sigma = 1.0 if _shoelace(f_out) > 0 else -1.0

    def pt(which: str, phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return involute_xy(g.rb, phi, g.phi_i0 if which == "i" else g.phi_o0)

    def flank(ch: str, fa: tuple[Any, Any], fb: tuple[Any, Any]) -> None:
        # orbiting piece traversed from c - fa to c - fb (outline orientation sigma)
        dX, dY = -(fb[0] - fa[0]), -(fb[1] - fa[1])
        i = col[ch]
        Fx, Fy = sigma * g.h * (-dY), sigma * g.h * dX
        T[:, 3, i, 3] += Fx
        T[:, 3, i, 4] += Fy
        T[:, 3, i, 1] += -z_f * Fy
        T[:, 3, i, 2] += z_f * Fx
        T[:, 3, i, 5] += sigma * g.h * 0.5 * ((fb[0] ** 2 + fb[1] ** 2) - (fa[0] ** 2 + fa[1] ** 2))

    for tmpl, lo, hi in inner:
        flank(tmpl.format("2"), pt("i", lo), pt("i", hi))
    for tmpl, lo, hi in outer:
        flank(tmpl.format("1"), pt("o", hi), pt("o", lo))
    ie = np.full(n, g.phi_ie)
    flank("sa", pt("i", ie), pt("o", ie))
    flank(central, pt("o", np.full(n, g.phi_os)), pt("i", np.full(n, g.phi_is)))
    return T


def _shoelace(xy: NDArray[np.float64]) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# ------------------------------------------------------------------------------------------
# The per-sample kernel
# ------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False, nogil=True)
def _kernel(theta: NDArray[np.float64], P: NDArray[np.float64], omega: NDArray[np.float64],
            alpha: NDArray[np.float64], tab: NDArray[np.float64], th_d: float, h0: float, n0: int, h1: float,
            n1: int, psi0: float, r_o: float, m: float, z_hub: float, out: NDArray[np.float64]) -> None:
    N = theta.shape[0]
    nch = tab.shape[2]
    for s in range(N):
        th = theta[s] % (2.0 * np.pi)
        if th < th_d:
            u = th / h0
            j = int(u)
            if j > n0 - 1:
                j = n0 - 1
            f = u - j
        else:
            u = (th - th_d) / h1
            j = int(u)
            if j > n1 - 1:
                j = n1 - 1
            f = u - j
            j += n0 + 1
        for k in range(6):
            for c in range(8):
                out[s, k, c] = 0.0
        for k in range(4):
            for q in range(6):
                acc = 0.0
                for c in range(nch):
                    acc += P[s, c] * ((1.0 - f) * tab[j, k, c, q] + f * tab[j + 1, k, c, q])
                cq = q if q < 5 else 7
                out[s, k, cq] = acc
        psi = psi0 - th
        cp, sp = np.cos(psi), np.sin(psi)
        w = omega[s]
        a = alpha[s]
        ax = r_o * (a * sp - w * w * cp)
        ay = r_o * (-a * cp - w * w * sp)
        fx = m * ax - out[s, 3, 3]
        fy = m * ay - out[s, 3, 4]
        out[s, 4, 3] = fx
        out[s, 4, 4] = fy
        out[s, 4, 1] = -z_hub * fy
        out[s, 4, 2] = z_hub * fx
        for k in range(5):
            out[s, k, 5] = out[s, k, 3] * cp + out[s, k, 4] * sp
            out[s, k, 6] = out[s, k, 3] * sp - out[s, k, 4] * cp
        for c in range(3):
            out[s, 5, c] = out[s, 0, c] + out[s, 1, c] + out[s, 2, c] + out[s, 3, c] + out[s, 4, c]
        for c in range(3, 8):
            out[s, 5, c] = out[s, 3, c]


# ------------------------------------------------------------------------------------------
# Input checking
# ------------------------------------------------------------------------------------------
def check_crank(crank_rad: ArrayLike, column: str = "crank_rad") -> NDArray[np.float64]:
    """Crank angles (rad) as a finite 1-D float array, else InputDataError naming column and row."""
    th = np.atleast_1d(np.asarray(crank_rad, dtype=np.float64))
    if th.ndim != 1:
        raise InputDataError(f"column '{column}': expected a 1-D array, got shape {th.shape}")
    if not np.isfinite(th).all():
        row = int(np.flatnonzero(~np.isfinite(th))[0])
        raise InputDataError(f"column '{column}', row {row}: crank angle is not finite ({th[row]!r})")
    return th


def check_pressure(p: ArrayLike, column: str, n: int) -> NDArray[np.float64]:
    """Absolute pressure (Pa) broadcast to ``n`` samples; NaN, infinite or negative -> InputDataError."""
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    elif a.shape != (n,):
        raise InputDataError(f"column '{column}': expected {n} samples, got shape {a.shape}")
    bad = ~np.isfinite(a) | (a < 0)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        what = "not finite" if not np.isfinite(a[row]) else "negative"
        raise InputDataError(f"column '{column}', row {row}: pressure is {what} ({a[row]!r} Pa; absolute Pa expected)")
    return a


def _fill_chambers(names: tuple[str, ...], given: Mapping[str, Any]) -> dict[str, Any]:
    """Missing chamber pressures from their counterparts (docs/model.md): side 2 <- side 1, sa <- s1, dd <-> ddd."""
    p = dict(given)
    disc = next((p[k] for k in ("dd", "ddd", "d1", "d2") if k in p), None)
    for n in (*names, "sa"):
        if n in p:
            continue
        alt: Any = None
        if n == "sa":
            alt = p.get("s1", p.get("s2"))
        elif n in ("dd", "ddd", "d1", "d2"):
            alt = disc
        else:
            other = n.replace("1", "2", 1) if n[1] == "1" else n.replace("2", "1", 1)
            alt = p.get(other)
        if alt is None:
            raise InputDataError(f"missing pressure for chamber '{n}' (column 'p_{n}_pa'); "
                                 f"chambers: {', '.join(names)}, sa")
        p[n] = alt
    return p


# ------------------------------------------------------------------------------------------
# The load model
# ------------------------------------------------------------------------------------------
class LoadModel:
    """Gas loads of a design; tables are precomputed once (``step_deg`` crank resolution)."""

    def __init__(self, design: Design, step_deg: float = 0.25) -> None:
        self.design = design
        g = self.geometry = geometry_of(design)
        self.channels = _load_channels(g)
        R = design.body.baseplate_radius_m
        f_out = g.wrap_outlines(0.0, 0.01)[0]
        r_max = float(np.max(np.hypot(f_out[:, 0], f_out[:, 1])))
        if r_max + g.ro >= R:
            raise DesignError("orbiter.baseplate_radius_m", f"the fixed wrap (outer radius {r_max:.4g} m) plus "
                              f"the orbiting radius {g.ro:.4g} m must lie within the baseplate ({R:g} m)",
                              design.source)
        th_d = g.theta_d
        self._n0, self._n1 = _node_counts(th_d, step_deg)
        self._h0 = th_d / self._n0 if th_d > 0 else 1.0
        self._h1 = (TWO_PI - th_d) / self._n1
        self.nodes_rad, self.table = _load_tables(TableInputs.of(design), float(step_deg))
        self._psi0 = g.phi_ie - 0.5 * math.pi
        self._zhub = -0.5 * design.body.hub_length_m
        self._omega0 = TWO_PI * design.shaft_speed_hz
        self._transducers: TransducerMap | None = None

    # -------------------------------------------------------------- per-chamber input (a)
    def pressure_matrix(self, crank_rad: ArrayLike, p_chambers_pa: Mapping[str, ArrayLike],
                        p_backchamber_pa: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Checked crank angles and the (N, channels) pressure matrix (Pa); see :meth:`from_chamber_pressures`."""
        th = check_crank(crank_rad)
        n = th.size
        known = set(self.channels) - {"backchamber"}
        for k in p_chambers_pa:
            if k not in known:
                raise InputDataError(f"unknown chamber '{k}' (column 'p_{k}_pa'); known: "
                                     f"{', '.join(self.channels[:-1])}")
        P = np.empty((n, len(self.channels)))
        checked = {k: check_pressure(v, f"p_{k}_pa", n) for k, v in p_chambers_pa.items()}
        full = _fill_chambers(self.geometry.names, checked)
        for i, name in enumerate(self.channels[:-1]):
            P[:, i] = full[name]
        P[:, -1] = check_pressure(p_backchamber_pa, "p_backchamber_pa", n)
        return th, P

    def from_pressure_matrix(self, th: NDArray[np.float64], P: NDArray[np.float64],
                             omega_rad_s: ArrayLike | None = None, alpha_rad_s2: ArrayLike = 0.0) -> LoadSet:
        """Loads from checked crank angles (rad) and an (N, channels) pressure matrix (Pa)."""
        n = th.size
        w = np.broadcast_to(np.asarray(self._omega0 if omega_rad_s is None else omega_rad_s, dtype=np.float64), (n,))
        a = np.broadcast_to(np.asarray(alpha_rad_s2, dtype=np.float64), (n,))
        if not (np.isfinite(w).all() and np.isfinite(a).all()):
            raise InputDataError("shaft speed / acceleration must be finite")
        out = np.empty((n, 6, 8))
        g = self.geometry
        _kernel(th, np.ascontiguousarray(P), np.ascontiguousarray(w), np.ascontiguousarray(a), self.table,
                g.theta_d, self._h0, self._n0, self._h1, self._n1, self._psi0, g.ro, self.design.mass.m_kg,
                self._zhub, out)
        comps = {name: LoadComponents(*(out[:, k, c] for c in range(8))) for k, name in enumerate(CONTRIBUTIONS)}
        return LoadSet(crank_rad=th, total=LoadComponents(*(out[:, 5, c] for c in range(8))),
                       contributions=comps, array=out)

    def from_chamber_pressures(self, crank_rad: ArrayLike, p_chambers_pa: Mapping[str, ArrayLike],
                               p_backchamber_pa: ArrayLike, omega_rad_s: ArrayLike | None = None,
                               alpha_rad_s2: ArrayLike = 0.0) -> LoadSet:
        """Loads from per-chamber absolute pressures (Pa) by chamber name, at crank angles (rad).

        ``omega_rad_s`` (default: the design shaft speed) and ``alpha_rad_s2`` give the orbit-centre
        acceleration for the hub reaction. Missing chambers are filled from their counterparts
        (side 2 from side 1 and back, ``sa`` from ``s1``, discharge names from each other).
        """
        th, P = self.pressure_matrix(crank_rad, p_chambers_pa, p_backchamber_pa)
        return self.from_pressure_matrix(th, P, omega_rad_s, alpha_rad_s2)

    # -------------------------------------------------------------- transducer input (b)
    @property
    def transducers(self) -> TransducerMap:
        """The :class:`TransducerMap` of the design (built on first use in a process, ~0.6 s; then shared by every
        LoadModel of an equal design: it is read-only)."""
        if self._transducers is None:
            self._transducers = _transducer_map(self.design, self.channels[:-1])
        return self._transducers

    def from_transducers(self, crank_rad: ArrayLike, p_transducers_pa: Mapping[str, ArrayLike],
                         p_backchamber_pa: ArrayLike, omega_rad_s: ArrayLike | None = None,
                         alpha_rad_s2: ArrayLike = 0.0, history: AgeHistory | None = None) -> LoadSet:
        """Loads from transducer pressures (Pa) at the design's transducer positions.

        Every chamber's pressure is reconstructed by :meth:`TransducerMap.chamber_pressures`
        (direct reading where a transducer sees the chamber, else the pressure-vs-age curve);
        pass an :class:`AgeHistory` to carry that curve across calls (streaming, one sample a call).
        """
        th = check_crank(crank_rad)
        p = self.transducers.chamber_pressures(th, p_transducers_pa, history=history)
        P = np.empty((th.size, len(self.channels)))
        P[:, :-1] = p
        P[:, -1] = check_pressure(p_backchamber_pa, "p_backchamber_pa", th.size)
        return self.from_pressure_matrix(th, P, omega_rad_s, alpha_rad_s2)


def synthetic_chamber_pressures(design: Design, crank_rad: ArrayLike, p_suction_pa: float, p_discharge_pa: float,
                                n_polytropic: float = 1.1) -> dict[str, NDArray[np.float64]]:
    """Per-chamber pressures (Pa) of a simple quasi-static cycle, for demos and tests.

    Suction chambers and ``sa`` at ``p_suction``; compression pockets ``p_s (V_closed / V)^n`` with
    ``V_closed = V_disp / 2``; the discharge region (``dd, ddd, d1, d2``) at ``p_discharge``. Values of
    absent chambers (area 0) are irrelevant and set to ``p_suction``.
    """
    g = geometry_of(design)
    th = check_crank(crank_rad)
    vols = g.chamber_volumes_m3(th)
    v0 = 0.5 * g.displacement_m3
    out: dict[str, NDArray[np.float64]] = {"sa": np.full(th.size, float(p_suction_pa))}
    for name, v in vols.items():
        if name[0] == "c":
            out[name] = p_suction_pa * (v0 / np.where(v > 0, v, v0)) ** n_polytropic
        elif name[0] == "d":
            out[name] = np.full(th.size, float(p_discharge_pa))
        else:
            out[name] = np.full(th.size, float(p_suction_pa))
    return out


# ------------------------------------------------------------------------------------------
# Transducer input: map transducers to chambers, reconstruct every chamber along the process
# ------------------------------------------------------------------------------------------
_AGE_BIN = math.radians(0.5)


@functools.lru_cache(maxsize=8)
def _transducer_map(design: Design, channels: tuple[str, ...]) -> TransducerMap:
    """The design's TransducerMap, one per process (designs are frozen; its transitions come from the cache)."""
    return TransducerMap(design, channels)


@dataclass(frozen=True)
class TableInputs:
    """All that a :class:`LoadModel`'s tables are built from, and so their key in the disk cache: the wrap, the
    orbiter body and the backchamber's pressure regions (source, area m²; from the seals' radii and ``gas_loads``).

    The builder is given this and not the design, so a design field it does not see (a seal's stiffness, a
    clearance, the solver) cannot leave a stale table, and designs that differ only there share their tables.
    """

    wrap: WrapGeometry
    body: OrbiterBody
    regions: tuple[tuple[str, float], ...]

    @staticmethod
    def of(design: Design) -> TableInputs:
        return TableInputs(design.wrap, design.body, tuple(_region_areas(design)))


@dataclass(frozen=True)
class TransducerInputs:
    """All that the transducers' chamber transitions are built from (their cache key): the wrap and the
    transducers' positions."""

    wrap: WrapGeometry
    transducers: tuple[SensorPosition, ...]

    @staticmethod
    def of(design: Design) -> TransducerInputs:
        return TransducerInputs(design.wrap, tuple(design.instrumentation.transducers))


@functools.lru_cache(maxsize=8)
def _load_tables(inp: TableInputs, step_deg: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(nodes_rad, table)`` of a :class:`LoadModel`, shared by every LoadModel of equal inputs (read only).

    From the disk cache (:mod:`orbiter_ros.model.cache`) once built.
    """
    a = cached_arrays("load_tables", (inp, step_deg), lambda: _build_load_tables(inp, step_deg))
    return a["nodes_rad"], np.ascontiguousarray(a["table"])


def _load_channels(g: ScrollGeometry) -> tuple[str, ...]:
    """The pressure channels of a :class:`LoadModel`'s tables: the chambers, the suction annulus, the backchamber."""
    return (*g.names, "sa", "backchamber")


def _node_counts(theta_d_rad: float, step_deg: float) -> tuple[int, int]:
    """Table intervals before and after the discharge angle (``[0, θ_d]``, ``[θ_d, 2π]``) at ``step_deg`` at most."""
    step = math.radians(step_deg)
    return max(1, math.ceil(theta_d_rad / step)), max(1, math.ceil((TWO_PI - theta_d_rad) / step))


def _build_load_tables(inp: TableInputs, step_deg: float) -> dict[str, NDArray[np.float64]]:
    """The crank-angle nodes (rad) of both regimes and the per-unit-pressure tables on them (~0.12 s)."""
    g = geometry_of(inp.wrap)
    channels = _load_channels(g)
    th_d = g.theta_d
    n0, n1 = _node_counts(th_d, step_deg)
    t0 = np.linspace(0.0, th_d, n0 + 1)
    t1 = np.linspace(th_d, TWO_PI, n1 + 1)
    table = np.ascontiguousarray(np.concatenate(
        [_build_tables(inp, g, t0, 0, channels), _build_tables(inp, g, t1, 1, channels)]))
    return {"nodes_rad": np.concatenate([t0, t1]), "table": table}


def _transitions(inp: TransducerInputs, channels: tuple[str, ...],
                 source: str | None) -> tuple[list[NDArray[np.float64]], list[NDArray[np.int64]]]:
    """Each transducer's chamber transitions over a revolution (:attr:`TransducerMap.starts`, ``.index``).

    From the disk cache (:mod:`orbiter_ros.model.cache`) once built; ``source`` (the design file) only names it
    in a DesignError.
    """
    a = cached_arrays("transitions", (inp, channels), lambda: _build_transitions(inp, channels, source))
    n = len(inp.transducers)
    return [a[f"starts_{i}"] for i in range(n)], [a[f"index_{i}"] for i in range(n)]


def _build_transitions(inp: TransducerInputs, channels: tuple[str, ...],
                       source: str | None) -> dict[str, NDArray[Any]]:
    """The chambers under each transducer on a 1° grid, transitions bisected to 1e-9 rad (~0.4 s).

    Raises DesignError (naming ``source``, the design file) for a transducer inside the fixed wrap.
    """
    g = geometry_of(inp.wrap)
    col = {n: i for i, n in enumerate(channels)}
    starts: list[NDArray[np.float64]] = []
    index: list[NDArray[np.int64]] = []
    pos = inp.transducers
    if pos:
        inside = g.in_fixed_wrap([p.x_m for p in pos], [p.y_m for p in pos])
        for i, p in enumerate(pos):
            if inside[i]:
                raise DesignError(f"instrumentation.transducers[{i}]", f"transducer {p.name!r} at "
                                  f"({p.x_m:g}, {p.y_m:g}) m lies inside the fixed wrap", source)
    grid = np.linspace(0.0, TWO_PI, 361)[:-1]
    grid = np.unique(np.concatenate([grid, [g.theta_d]]))
    xs = np.array([p.x_m for p in pos])
    ys = np.array([p.y_m for p in pos])
    cls = np.array([[-1 if c is None else col[c] for c in g.chambers_at(xs, ys, float(t))] for t in grid],
                   dtype=np.int64).reshape(grid.size, len(pos))
    for i, p in enumerate(pos):
        st, ix = [0.0], [int(cls[0, i])]
        for k in range(grid.size):
            a = grid[k]
            b = grid[k + 1] if k + 1 < grid.size else TWO_PI
            cb = int(cls[k + 1, i]) if k + 1 < grid.size else int(cls[0, i])
            ca = int(cls[k, i])
            if ca == cb:
                continue
            lo, hi = a, b
            while hi - lo > 1e-9:
                mid = 0.5 * (lo + hi)
                if _classify(g, p.x_m, p.y_m, mid, col) == ca:
                    lo = mid
                else:
                    hi = mid
            if hi < TWO_PI:
                st.append(hi)
                ix.append(cb)
        starts.append(np.array(st))
        index.append(np.array(ix, dtype=np.int64))
    return {**{f"starts_{i}": a for i, a in enumerate(starts)}, **{f"index_{i}": a for i, a in enumerate(index)}}


def _classify(g: ScrollGeometry, x: float, y: float, th: float, col: Mapping[str, int]) -> int:
    n = g.chamber_at(x, y, th)
    return -1 if n is None else col[n]


class AgeHistory:
    """Pressure (Pa) versus pocket age (rad of crank since suction began), last value per 0.5° bin.

    Carries the compression curve seen by the transducers from call to call (streaming use).
    """

    def __init__(self, n_bins: int) -> None:
        self.p_pa = np.zeros(n_bins)
        self.age_rad = np.zeros(n_bins)
        self.filled = np.zeros(n_bins, dtype=bool)

    def update(self, bins: NDArray[np.int64], ages_rad: NDArray[np.float64], p_pa: NDArray[np.float64]) -> None:
        """Store observations (in sample order: the last one of a bin wins)."""
        if bins.size == 0:
            return
        u, first = np.unique(bins[::-1], return_index=True)
        self.p_pa[u] = p_pa[::-1][first]
        self.age_rad[u] = ages_rad[::-1][first]
        self.filled[u] = True


class TransducerMap:
    """Which chamber each transducer (fixed-scroll position) sees over a revolution, and the reconstruction.

    A pocket's pressure is a function of its *age* (crank angle since its suction began):
    ``s: theta``, ``c.k: 2 pi k + theta``, discharge region: ``2 pi N_c,max + theta`` (``ddd``) and
    ``2 pi (N_c,max + 1) + theta`` (``dd``); ``sa`` has age 0. Both sides share one curve (symmetric
    wraps). Transitions (a wrap tip arriving over a transducer, a contact passing) are located by
    bisection to 1e-9 rad.
    """

    def __init__(self, design: Design, channels: tuple[str, ...]) -> None:
        g = self.geometry = geometry_of(design)
        self.channels = channels
        self.names = tuple(t.name for t in design.instrumentation.transducers)
        nc = g.n_c_max
        off = np.zeros(len(channels))
        kind = np.zeros(len(channels), dtype=np.int64)  # 0 ordinary, 1 discharge, 2 plenum (age 0)
        for i, n in enumerate(channels):
            if n == "sa":
                kind[i] = 2
            elif n in ("dd", "ddd", "d1", "d2"):
                kind[i] = 1
            elif n[0] == "c":
                off[i] = TWO_PI * int(n.split(".")[1])
        self._off, self._kind = off, kind
        self.max_age_rad = TWO_PI * (nc + 1) + g.theta_d
        self.n_bins = math.ceil(self.max_age_rad / _AGE_BIN) + 1
        self.starts, self.index = _transitions(TransducerInputs.of(design), channels, design.source)

    def chamber_index(self, transducer: int, crank_rad: NDArray[np.float64]) -> NDArray[np.int64]:
        """Channel index seen by a transducer at the crank angles (-1: covered by a wrap tip)."""
        th = np.mod(crank_rad, TWO_PI)
        k = np.searchsorted(self.starts[transducer], th, side="right") - 1
        return self.index[transducer][k]

    def ages_rad(self, channel: NDArray[np.int64] | int, crank_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """Age (rad) of the pocket in a channel at the crank angles."""
        th = np.mod(crank_rad, TWO_PI)
        kd = self._kind[channel]
        disc = np.where(th >= self.geometry.theta_d, TWO_PI * self.geometry.n_c_max,
                        TWO_PI * (self.geometry.n_c_max + 1)) + th
        return np.where(kd == 2, 0.0, np.where(kd == 1, disc, th + self._off[channel]))

    def chamber_pressures(self, crank_rad: ArrayLike, p_transducers_pa: Mapping[str, ArrayLike],
                          history: AgeHistory | None = None) -> NDArray[np.float64]:
        """Every chamber's pressure (Pa), shape (N, chambers incl. ``sa``), from transducer pressures.

        Direct reading where a transducer sees the chamber (mean if several); else the pressure
        at the chamber's age on the curve of all observations (this call's, or ``history`` updated
        with them; binned in 0.5° of age at the bins' mean ages), linear in age between them,
        constant beyond the ends. Readings of a transducer covered by a wrap tip are ignored.
        """
        th = check_crank(crank_rad)
        n = th.size
        if not p_transducers_pa:
            raise InputDataError("no transducer pressures given")
        nch = len(self.channels)
        sums = np.zeros((n, nch))
        cnt = np.zeros((n, nch))
        ages_l, p_l = [], []
        rows = np.arange(n)
        for name, v in p_transducers_pa.items():
            if name not in self.names:
                raise InputDataError(f"unknown transducer '{name}' (column 'p_{name}_pa'); the design has: "
                                     f"{', '.join(self.names) or 'no transducers'}")
            p = check_pressure(v, f"p_{name}_pa", n)
            ix = self.chamber_index(self.names.index(name), th)
            ok = ix >= 0
            sums[rows[ok], ix[ok]] += p[ok]
            cnt[rows[ok], ix[ok]] += 1
            ages_l.append(self.ages_rad(ix[ok], th[ok]))
            p_l.append(p[ok])
        ages = np.concatenate(ages_l)
        pp = np.concatenate(p_l)
        bins = np.minimum((ages / _AGE_BIN).astype(np.int64), self.n_bins - 1)
        if history is not None:
            history.update(bins, ages, pp)
            filled, curve, at = history.filled, history.p_pa, history.age_rad
        else:
            c = np.bincount(bins, minlength=self.n_bins)
            filled = c > 0
            cc = np.maximum(c, 1)
            curve = np.bincount(bins, weights=pp, minlength=self.n_bins) / cc
            at = np.bincount(bins, weights=ages, minlength=self.n_bins) / cc
        if not filled.any():
            raise InputDataError("no transducer sees any chamber in these samples (all covered by wrap tips)")
        centres = at[filled]
        vals = curve[filled]
        out = np.empty((n, nch))
        for i in range(nch):
            out[:, i] = np.interp(self.ages_rad(i, th), centres, vals)
        seen = cnt > 0
        out[seen] = sums[seen] / cnt[seen]
        return out

    def coverage(self, step_deg: float = 0.1) -> dict[str, Any]:
        """Static coverage over a revolution: chambers never seen directly, and uncovered stages.

        ``uncovered``: list of ``(stage, crank_from_rad, crank_to_rad)``; a stage names the pocket
        pair (``s``, ``c.k``, ``ddd``, ``dd``) and the crank range over which no transducer sees it
        on either side (those are interpolated in age).
        """
        g = self.geometry
        th = np.arange(0.0, TWO_PI, math.radians(step_deg))
        covered = np.zeros(self.n_bins, dtype=bool)
        seen: set[int] = set()
        for i in range(len(self.names)):
            ix = self.chamber_index(i, th)
            ok = ix >= 0
            seen.update(int(v) for v in np.unique(ix[ok]))
            a = self.ages_rad(ix[ok], th[ok])
            covered[np.minimum((a / _AGE_BIN).astype(np.int64), self.n_bins - 1)] = True
        edges = np.arange(self.n_bins + 1) * _AGE_BIN
        runs: list[tuple[str, float, float]] = []
        k = 0
        nb = int(self.max_age_rad / _AGE_BIN)
        while k < nb:
            if covered[k]:
                k += 1
                continue
            j = k
            while j < nb and not covered[j]:
                j += 1
            for stage, a0, a1 in _split_stages(g, float(edges[k]), float(min(edges[j], self.max_age_rad))):
                runs.append((stage, a0, a1))
            k = j
        never = [c for i, c in enumerate(self.channels) if i not in seen and c not in ("d1", "d2")]
        return {"never_seen": never, "uncovered": runs}


def _split_stages(g: ScrollGeometry, a0: float, a1: float) -> list[tuple[str, float, float]]:
    """Split an age range into (stage, crank_from, crank_to) pieces."""
    out = []
    nc = g.n_c_max
    bounds = [("s", 0.0, TWO_PI)] + [(f"c.{k}", TWO_PI * k, TWO_PI * (k + 1)) for k in range(1, nc)]
    bounds += [(f"c.{nc}", TWO_PI * nc, TWO_PI * nc + g.theta_d), ("ddd", TWO_PI * nc + g.theta_d, TWO_PI * (nc + 1)),
               ("dd", TWO_PI * (nc + 1), TWO_PI * (nc + 1) + g.theta_d)]
    for name, lo, hi in bounds:
        x0, x1 = max(a0, lo), min(a1, hi)
        if x1 > x0:
            base = TWO_PI * math.floor(lo / TWO_PI + 1e-12)
            out.append((name, x0 - base, x1 - base))
    return out
