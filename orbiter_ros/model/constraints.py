"""Unilateral contact constraints of the orbiter as point sets: ``A(t) q <= b`` (paper §2.2–2.3).

Each family (paper λ1–λ8) is a set of points on the orbiter, each with a unit normal ``n`` (the
direction in which the orbiter's motion closes the gap) and a gap ``b`` (m) at ``q = 0``. A body
point ``(x, y, z)`` moves by ``u = (z θy, −z θx, z_o + y θx − x θy)``, so its gap closes by
``n·u = a q`` with the row

    a = [n_z,  n_z y − n_y z,  n_x z − n_z x]                      (exact to first order in the tilts)

The rows of points that are fixed in the *fixed* frame (fixed-scroll wrap tips, seen from the
orbiter at ``X − c(t)``) and of the flank contacts (normal along the orbit direction ``ĉ(t)``) vary
with the orbit-centre position ``c = r_o (cos ψ, sin ψ)``; every row has the form

    a_k(t) = a0_k + κ_k [0, −c_y(t), c_x(t)]

(``κ = 1`` for a fixed-frame point with normal ``+z``, ``κ = z/r_o`` for a flank point at height ``z``),
which is what the compiled solver evaluates each step. Gaps ``b_k`` are constant. The paper's
worst-point form (eq. 15) is the special case of one point of a family placed in the tilt
direction ``φ_c`` (eq. 11); ``test/test_constraints.py`` shows it.

Clearances (eq. 16 generalised, with its erratum ``h_tsp − MAX{...}``): a wrap tip's hot height
above the fixed scroll's thrust pad is ``e(s) = growth(s) − relief(s)``; the tallest hot tip sets
``Δz_ts = max(0, max_s e(s))`` — at ``q = 0`` the orbiter is seated on it — and

    tip gap(s) = Δz_ts − e(s),   thrust gap = clearance_ts + Δz_ts,   crank-case gap = clearance_cc − Δz_ts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.errors import DesignError
from orbiter_ros.model.design import Design
from orbiter_ros.model.involute import involute_xy

FAMILIES = ("tip", "flank_2", "flank_3", "flank_4", "flank_5", "thrust", "crank_case", "hub")
"""Contact families (paper λ1–λ8), in this order everywhere (topic and CSV labels)."""

FAMILY_INDEX = {f: i for i, f in enumerate(FAMILIES)}


@dataclass(frozen=True)
class ConstraintSet:
    """Constraint rows ``a_k(t) q <= b_k`` of all families.

    ``a0`` (m×3, units 1, m, m), ``kappa`` (m×... dimensionless factor of ``[0, −c_y, c_x]``),
    ``b_m`` gaps (m) at ``q = 0``, ``family`` index into :data:`FAMILIES`, ``points_m`` point
    positions (m) in the orbiter frame at ``c = 0`` (fixed-frame points: their fixed-frame
    position; flank points: on the axis, at the contact height), ``normals`` unit normals at
    ``ψ = 0``, ``r_o_m`` the orbiting radius, ``delta_z_ts_m`` the eq. 16 thrust offset.
    """

    a0: NDArray[np.float64]
    kappa: NDArray[np.float64]
    b_m: NDArray[np.float64]
    family: NDArray[np.int64]
    points_m: NDArray[np.float64]
    normals: NDArray[np.float64]
    r_o_m: float
    delta_z_ts_m: float

    def __len__(self) -> int:
        return int(self.b_m.shape[0])

    def rows(self, psi_rad: float) -> NDArray[np.float64]:
        """The matrix ``A(ψ)`` (m×3) at orbit angle ``psi_rad``."""
        cx, cy = self.r_o_m * math.cos(psi_rad), self.r_o_m * math.sin(psi_rad)
        A = self.a0.copy()
        A[:, 1] -= self.kappa * cy
        A[:, 2] += self.kappa * cx
        return A

    def gaps_m(self, q: NDArray[np.float64], psi_rad: float) -> NDArray[np.float64]:
        """Gaps ``b − A(ψ) q`` (m) of every point for coordinates ``q = (z_o, θx, θy)``."""
        return self.b_m - self.rows(psi_rad) @ np.asarray(q, dtype=float)

    def gaps_series_m(self, q: NDArray[np.float64], psi_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`gaps_m` of many states: ``q`` ``(N, 3)`` at orbit angles ``psi_rad`` ``(N,)`` -> ``(m, N)``."""
        psi = np.asarray(psi_rad, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        cx, cy = self.r_o_m * np.cos(psi), self.r_o_m * np.sin(psi)
        aq = self.a0 @ q.T + self.kappa[:, None] * (-cy[None, :] * q[:, 1] + cx[None, :] * q[:, 2])
        return np.asarray(self.b_m[:, None] - aq)

    def count(self, fam: str) -> int:
        """Number of points of family ``fam``."""
        return int(np.count_nonzero(self.family == FAMILY_INDEX[fam]))

    def subset(self, keep: NDArray[np.bool_]) -> ConstraintSet:
        """The rows selected by the boolean mask ``keep``."""
        return ConstraintSet(self.a0[keep], self.kappa[keep], self.b_m[keep], self.family[keep],
                             self.points_m[keep], self.normals[keep], self.r_o_m, self.delta_z_ts_m)


def point_row(p_m: NDArray[np.float64], n: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row ``a = [n_z, n_z y − n_y z, n_x z − n_z x]`` of a point ``p = (x, y, z)`` with normal ``n``."""
    x, y, z = p_m
    return np.array([n[2], n[2] * y - n[1] * z, n[0] * z - n[2] * x])


def ring_points(radius_m: float, z_m: float, n_points: int) -> NDArray[np.float64]:
    """``n_points`` equally spaced points (m) on a ring of ``radius_m`` at height ``z_m``, first at +x."""
    a = 2 * math.pi * np.arange(n_points) / n_points
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a), np.full(n_points, z_m)])


@dataclass(frozen=True)
class TipSamples:
    """Wrap-tip sample points: fixed-frame centre-line positions (m), involute angle, hot excess (m)."""

    xy_m: NDArray[np.float64]
    phi_rad: NDArray[np.float64]
    excess_orbiting_m: NDArray[np.float64]
    excess_fixed_m: NDArray[np.float64]


def tip_samples(d: Design) -> TipSamples:
    """Sample the wrap tip centre line along the involute, ``samples_per_turn`` per turn (eq. 16 inputs).

    The centre line of the tip face is the involute with initial angle ``(φ_i0 + φ_o0)/2``; reliefs
    and thermal growth vary linearly in involute angle from ``φ_is`` (inner) to ``φ_ie`` (outer).
    Positions are in the fixed scroll's frame; the orbiting wrap's points are at ``−xy``.
    """
    w, tc = d.wrap, d.contacts.tip
    phi0 = 0.5 * (w.phi_i0_rad + w.phi_o0_rad)
    start = max(w.phi_is_rad, w.phi_os_rad)
    n = max(2, math.ceil(tc.samples_per_turn * (w.phi_ie_rad - start) / (2 * math.pi)) + 1)
    phi = np.linspace(start, w.phi_ie_rad, n)
    x, y = involute_xy(w.r_b_m, phi, phi0)
    frac = np.clip((phi - w.phi_is_rad) / (w.phi_ie_rad - w.phi_is_rad), 0.0, 1.0)

    def lin(inner: float, outer: float) -> NDArray[np.float64]:
        return inner + (outer - inner) * frac

    growth = lin(tc.thermal_growth_inner_m, tc.thermal_growth_outer_m)
    return TipSamples(np.column_stack([x, y]), phi,
                      growth - lin(tc.orbiting_relief_inner_m, tc.orbiting_relief_outer_m),
                      growth - lin(tc.fixed_relief_inner_m, tc.fixed_relief_outer_m))


def axial_clearances(d: Design) -> tuple[float, float, float]:
    """``(Δz_ts, thrust gap, crank-case gap)`` (m) at ``q = 0`` (paper eq. 16 generalised)."""
    ts = tip_samples(d)
    dz_ts = max(0.0, float(ts.excess_orbiting_m.max()), float(ts.excess_fixed_m.max()))
    thrust = d.contacts.thrust.clearance_m + dz_ts
    cc = d.contacts.crank_case.clearance_m - dz_ts
    if cc < 0:
        raise DesignError("contacts.crank_case.clearance_m",
                          f"{d.contacts.crank_case.clearance_m:g} m is smaller than the thrust offset Δz_ts = "
                          f"{dz_ts:g} m of the tallest hot wrap tip (eq. 16): the orbiter cannot fit", d.source)
    return dz_ts, thrust, cc


def flank_contact_points_m(d: Design, psi_rad: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Conjugate flank contact points (fixed frame, m) at orbit angle ``psi_rad``: pairs A and B.

    Pair A: fixed inner involute / orbiting outer involute, where the fixed involute's normal
    ``(sin φ, −cos φ)`` equals ``ĉ`` (``φ = ψ + π/2 + 2πk``); pair B: fixed outer / orbiting inner,
    normal ``−ĉ`` (``φ = ψ − π/2 + 2πk``). Moving the orbiter along ``+ĉ`` closes both.
    """
    w = d.wrap
    out = []
    # pair A: fixed inner at φ meets orbiting outer at φ − π; pair B: fixed outer at φ meets orbiting inner at φ + π
    for base, phi0, lo, hi in ((psi_rad + math.pi / 2, w.phi_i0_rad, max(w.phi_is_rad, w.phi_os_rad + math.pi),
                                w.phi_ie_rad),
                               (psi_rad - math.pi / 2, w.phi_o0_rad, max(w.phi_os_rad, w.phi_is_rad - math.pi),
                                w.phi_ie_rad - math.pi)):
        k0 = math.ceil((lo - base) / (2 * math.pi))
        k1 = math.floor((hi - base) / (2 * math.pi))
        phi = base + 2 * math.pi * np.arange(k0, k1 + 1)
        x, y = involute_xy(w.r_b_m, phi, phi0)
        out.append(np.column_stack([x, y]))
    return out[0], out[1]


def build_constraints(d: Design, prune: bool = True) -> ConstraintSet:
    """All eight families of ``d`` as one :class:`ConstraintSet` (rows in :data:`FAMILIES` order).

    - ``tip`` (λ1): orbiting wrap tips (orbiter points ``(−X, −Y, t_bp + h)``) against the fixed
      baseplate and fixed wrap tips (fixed-frame points ``(X, Y)`` at the orbiter baseplate top
      ``z = t_bp``) against the orbiter baseplate; normal ``+z``; gap ``Δz_ts − e(s)``. With
      ``prune``, tip points that can never touch before the thrust ring are dropped: a point with
      a gap not below the thrust gap lying inside the thrust ring's polygon (the ring bounds the
      rise of every point inside it; the affine rise is largest at a vertex). The smallest-gap
      tip point is always kept.
    - ``flank_2``/``flank_3`` (λ2–3): the orbiting wrap's tip edge (``z = t_bp + h``) against the
      fixed flank, conjugate pairs A and B; ``flank_4``/``flank_5`` (λ4–5): the fixed wrap's tip edge
      at the orbiter's flank root (``z = t_bp``), pairs A and B. Normal ``ĉ(t)`` (in-plane), gap
      ``contacts.flank.clearance_m``. In-plane rows depend only on the normal and the height, so
      one point per family represents every contact point of its line.
    - ``thrust`` (λ6): baseplate top ring ``z = t_bp``, normal ``+z``.
    - ``crank_case`` (λ7): baseplate bottom ring ``z = 0``, normal ``−z``.
    - ``hub`` (λ8): bearing bore ring at the hub's lower end ``z = −l_hub``, radial normals.
    """
    body, w, c = d.body, d.wrap, d.contacts
    tbp, h = body.baseplate_thickness_m, w.height_m
    r_o = w.r_o_m
    dz_ts, thrust_gap, cc_gap = axial_clearances(d)
    a0: list[NDArray[np.float64]] = []
    kap: list[float] = []
    bb: list[float] = []
    fam: list[int] = []
    pts: list[NDArray[np.float64]] = []
    nrm: list[NDArray[np.float64]] = []

    def add(p: NDArray[np.float64], n: NDArray[np.float64], k: float, gap: float, f: str) -> None:
        a0.append(point_row(p, n) if f[:5] != "flank" else np.zeros(3))
        kap.append(k)
        bb.append(gap)
        fam.append(FAMILY_INDEX[f])
        pts.append(np.asarray(p, dtype=float))
        nrm.append(np.asarray(n, dtype=float))

    ez = np.array([0.0, 0.0, 1.0])
    # --- tip (λ1)
    ts = tip_samples(d)
    cand = []  # (gap, max radius over an orbit, point, kappa)
    for X, Y, e in zip(ts.xy_m[:, 0], ts.xy_m[:, 1], ts.excess_orbiting_m, strict=True):
        cand.append((dz_ts - e, math.hypot(X, Y), np.array([-X, -Y, tbp + h]), 0.0))
    for X, Y, e in zip(ts.xy_m[:, 0], ts.xy_m[:, 1], ts.excess_fixed_m, strict=True):
        cand.append((dz_ts - e, math.hypot(X, Y) + r_o, np.array([X, Y, tbp]), 1.0))
    inradius = c.thrust.radius_m * math.cos(math.pi / c.thrust.points)
    best = min(range(len(cand)), key=lambda i: cand[i][0])
    for i, (gap, rmax, p, k) in enumerate(cand):
        if prune and i != best and gap >= thrust_gap and rmax < inradius:
            continue
        add(p, ez, k, gap, "tip")
    # --- flanks (λ2–5): normal ĉ = c / r_o -> kappa = z / r_o, a0 = 0
    for f, z in (("flank_2", tbp + h), ("flank_3", tbp + h), ("flank_4", tbp), ("flank_5", tbp)):
        add(np.array([0.0, 0.0, z]), np.array([1.0, 0.0, 0.0]), z / r_o, c.flank.clearance_m, f)
    # --- rings
    for p in ring_points(c.thrust.radius_m, tbp, c.thrust.points):
        add(p, ez, 0.0, thrust_gap, "thrust")
    for p in ring_points(c.crank_case.radius_m, 0.0, c.crank_case.points):
        add(p, -ez, 0.0, cc_gap, "crank_case")
    for p in ring_points(c.hub.radius_m, -body.hub_length_m, c.hub.points):
        n = -np.array([p[0], p[1], 0.0]) / c.hub.radius_m
        add(p, n, 0.0, c.hub.clearance_m, "hub")
    return ConstraintSet(np.array(a0), np.array(kap), np.array(bb), np.array(fam, dtype=np.int64),
                         np.array(pts), np.array(nrm), r_o, dz_ts)


def one_point_per_family(cs: ConstraintSet) -> ConstraintSet:
    """The paper's form (eq. 15): one row per family (its smallest-gap point, the first on ties)."""
    keep = np.zeros(len(cs), dtype=bool)
    for f in range(len(FAMILIES)):
        idx = np.flatnonzero(cs.family == f)
        if idx.size:
            keep[idx[np.argmin(cs.b_m[idx])]] = True
    return cs.subset(keep)
