"""Contact constraint rows: exact first-order kinematics, eq. 15 as a special case, eq. 16 clearances."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from orbiter_ros.errors import DesignError
from orbiter_ros.model.constraints import (
    FAMILIES,
    axial_clearances,
    build_constraints,
    flank_contact_points_m,
    point_row,
    ring_points,
    tip_samples,
)
from orbiter_ros.model.involute import involute_xy


def rotation(theta_x: float, theta_y: float) -> np.ndarray:
    """Exact rotation with small-angle generator matching u = (z θy, −z θx, y θx − x θy)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec([theta_x, theta_y, 0.0]).as_matrix()


def test_row_is_first_order_exact(reference_design):
    """a·q equals n·(displacement) of the rigidly moved point to first order (error O(θ²))."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = rng.normal(size=3) * 0.05
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        a = point_row(p, n)
        for eps in (1e-4, 1e-5):
            q = rng.normal(size=3) * np.array([1e-5, 1e-4, 1e-4]) * eps / 1e-4
            moved = rotation(q[1], q[2]) @ p + np.array([0, 0, q[0]])
            exact = n @ (moved - p)
            assert abs(a @ q - exact) <= 2 * (np.abs(q[1:]).max() ** 2) * np.linalg.norm(p) + 1e-20


def test_paper_eq15_is_one_point_in_the_tilt_direction():
    """Eq. 15 (thrust row, +z up here) is the ring's single point at φ_c (eq. 11), which is its worst point."""
    r, z_bp = 0.064, 0.008
    rng = np.random.default_rng(1)
    ring = ring_points(r, z_bp, 3600)
    A = np.array([point_row(p, np.array([0, 0, 1.0])) for p in ring])
    for _ in range(20):
        q = np.array([rng.normal() * 1e-6, *(rng.normal(size=2) * 1e-4)])
        tx, ty = q[1], q[2]
        phi_c = math.atan2(-tx, ty) + math.pi  # eq. 11, branch of the highest point
        # one point at φ_c gives exactly the paper's row [1, r sin φc, −r cos φc]
        a_pc = point_row(np.array([r * math.cos(phi_c), r * math.sin(phi_c), z_bp]), np.array([0, 0, 1.0]))
        np.testing.assert_allclose(a_pc, [1.0, r * math.sin(phi_c), -r * math.cos(phi_c)], atol=1e-15)
        # ... and it is the worst point of the whole ring: z_o + r |θ| (eq. 14)
        assert (A @ q).max() == pytest.approx(a_pc @ q, rel=1e-6)
        assert a_pc @ q == pytest.approx(q[0] + r * math.hypot(tx, ty), rel=1e-12)


def test_eq16_clearances(reference_design):
    d = reference_design
    ts = tip_samples(d)
    dz, thrust, cc = axial_clearances(d)
    tc = d.contacts.tip
    # the tallest hot tip is the orbiting inner tip: growth − relief
    assert dz == pytest.approx(tc.thermal_growth_inner_m - min(tc.orbiting_relief_inner_m, tc.fixed_relief_inner_m))
    assert thrust == pytest.approx(d.contacts.thrust.clearance_m + dz)
    assert cc == pytest.approx(d.contacts.crank_case.clearance_m - dz)
    assert ts.excess_orbiting_m.max() == pytest.approx(dz)
    cs = build_constraints(d, prune=False)
    tip = cs.b_m[cs.family == 0]
    assert tip.min() == pytest.approx(0.0, abs=1e-18) and np.all(tip >= -1e-18)
    # cold wraps (no growth, all below the pad): eq. 16 case 1, Δz_ts = 0, tip gaps = reliefs
    cold = replace(d, contacts=replace(d.contacts, tip=replace(tc, thermal_growth_inner_m=0.0)))
    dz0, thrust0, _ = axial_clearances(cold)
    assert dz0 == 0.0 and thrust0 == d.contacts.thrust.clearance_m
    # a crank-case clearance smaller than Δz_ts is a design error naming the field
    bad = replace(d, contacts=replace(d.contacts, crank_case=replace(d.contacts.crank_case, clearance_m=1e-6)))
    with pytest.raises(DesignError, match=r"crank_case\.clearance_m"):
        build_constraints(bad)


def test_pruned_tip_points_are_redundant(reference_design):
    """Pruned tip points never bind: for random feasible q of the pruned set they stay feasible."""
    d = reference_design
    full, pruned = build_constraints(d, prune=False), build_constraints(d)
    assert len(pruned) < len(full)
    assert [pruned.count(f) for f in FAMILIES][1:] == [full.count(f) for f in FAMILIES][1:]
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(3000):
        q = rng.normal(size=3) * np.array([1e-5, 3e-4, 3e-4])
        psi = rng.uniform(0, 2 * math.pi)
        if np.all(pruned.gaps_m(q, psi) >= 0):
            hits += 1
            assert np.all(full.gaps_m(q, psi) >= -1e-15)
    assert hits > 20


def test_fixed_tip_rows_follow_the_orbit(reference_design):
    """A fixed-scroll tip point seen from the orbiter sits at X − c(t): its row equals point_row there."""
    d = reference_design
    cs = build_constraints(d)
    k = int(np.flatnonzero((cs.family == 0) & (cs.kappa == 1.0))[0])
    for psi in np.linspace(0, 2 * math.pi, 7):
        c = d.wrap.r_o_m * np.array([math.cos(psi), math.sin(psi), 0.0])
        np.testing.assert_allclose(cs.rows(psi)[k], point_row(cs.points_m[k] - c, np.array([0, 0, 1.0])), atol=1e-15)


def test_flank_normal_closes_the_conjugate_contacts(reference_design):
    """At the conjugate points the wraps touch; moving the orbiter along +ĉ makes them interpenetrate."""
    d = reference_design
    w = d.wrap
    psi = 0.7
    ca, cb = flank_contact_points_m(d, psi)
    assert len(ca) >= 2 and len(cb) >= 2
    chat = np.array([math.cos(psi), math.sin(psi)])

    def curve_dist(pt, phi0):
        """Distance from pt to the orbiting involute with initial angle phi0 (refined grid)."""
        def dist(ph):
            x, y = involute_xy(w.r_b_m, ph, phi0)
            return np.hypot(-x + w.r_o_m * chat[0] - pt[0], -y + w.r_o_m * chat[1] - pt[1])
        ph = np.linspace(w.phi_os_rad, w.phi_ie_rad, 20001)
        j = int(np.argmin(dist(ph)))
        fine = np.linspace(ph[max(j - 1, 0)], ph[min(j + 1, len(ph) - 1)], 20001)
        return float(dist(fine).min())

    def signed_dist(pt, delta):
        return curve_dist(pt, w.phi_o0_rad), curve_dist(pt, w.phi_i0_rad)

    for pt in ca:
        assert signed_dist(pt, 0.0)[0] < 1e-8  # orbiting outer involute passes through pair-A points
    for pt in cb:
        assert signed_dist(pt, 0.0)[1] < 1e-8
    # the row of every flank family is n·u at its height with n = ĉ
    cs = build_constraints(d)
    for f in ("flank_2", "flank_3", "flank_4", "flank_5"):
        k = int(np.flatnonzero(cs.family == FAMILIES.index(f))[0])
        z = cs.points_m[k, 2]
        np.testing.assert_allclose(cs.rows(psi)[k], point_row(np.array([0, 0, z]), np.array([*chat, 0.0])), atol=1e-15)
    # moving along +ĉ: the orbiting outer involute enters the fixed wall at the pair-A points
    # (fixed wall lies on the +n side of the fixed inner involute, n = ĉ there)
    for pt in ca:
        ph = np.linspace(w.phi_is_rad, w.phi_ie_rad, 400001)
        xf, yf = involute_xy(w.r_b_m, ph, w.phi_i0_rad)
        j = np.argmin(np.hypot(xf - pt[0], yf - pt[1]))
        n = np.array([math.sin(ph[j]), -math.cos(ph[j])])
        np.testing.assert_allclose(n, chat, atol=1e-4)


def test_gaps_of_many_states_are_each_states_gaps(reference_design):
    """``gaps_series_m`` (N states at once, the report's crank case by the probes) is ``gaps_m`` state by state."""
    cs = build_constraints(reference_design)
    rng = np.random.default_rng(3)
    q = rng.normal(0.0, 1.0, (50, 3)) * np.array([2e-5, 2e-4, 2e-4])
    psi = rng.uniform(-math.pi, 3 * math.pi, 50)
    got = cs.gaps_series_m(q, psi)
    want = np.column_stack([cs.gaps_m(q[i], float(psi[i])) for i in range(50)])
    assert got.shape == (len(cs), 50)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
