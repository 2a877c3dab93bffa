"""The constrained Newmark solver: exact free response, energy balance, schemes, step contract, bad input."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from orbiter_ros.errors import SolverError
from orbiter_ros.model.constraints import FAMILIES, build_constraints
from orbiter_ros.model.eom import generalized_force
from orbiter_ros.model.solver import (
    _P_ELL,
    _P_MARGIN,
    ENERGY_COLUMNS,
    STEP_SLACK,
    OrbiterSolver,
    generalized_force_compiled,
)

W60 = 2 * math.pi * 60


def rig_loads(n: int, revs: float = 1.0, fz: float = 300.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples every 1° at 60 Hz: times, crank angles (wrapped), realistic loads (N, N m)."""
    t = np.arange(1, n + 1) / (360 * 60)
    th = np.mod(W60 * t, 2 * math.pi)
    L = np.column_stack([fz + 80 * np.sin(th), 3 * np.cos(th + 0.3), 3 * np.sin(th + 0.3)])
    return t, th, L


def test_compiled_generalized_force_matches_eom(reference_design):
    rng = np.random.default_rng(0)
    for _ in range(50):
        args = (rng.normal() * 300, rng.normal() * 3, rng.normal() * 3, rng.uniform(-7, 7),
                rng.normal() * 400, rng.normal() * 1e4)
        np.testing.assert_allclose(generalized_force_compiled(reference_design, *args),
                                   generalized_force(reference_design, *args), rtol=1e-14, atol=1e-12)


def test_free_system_order_two(reference_design):
    """No contact (huge gaps): Newmark vs the exact solution (matrix exponential), order 2.00."""
    d = replace(reference_design, gravity_m_s2=(0.0, 0.0, -9.80665))
    cs = build_constraints(d)
    cs = replace(cs, b_m=cs.b_m + 5e-4)
    q0 = np.array([2e-6, 1e-5, -2e-5])
    v0 = np.array([1e-3, -0.02, 0.01])
    T = 4e-3
    errs = []
    for h in (4e-5, 2e-5, 1e-5, 5e-6):
        s = OrbiterSolver(d, constraints=cs, max_step_s=h)
        s.reset(0.0, 0.0, 0.0, q=q0, qd=v0)
        r = s.advance_to(T, 0.0, 0.0, 50.0, 0.5, -0.3)
        assert r.n_substeps == round(T / h)
        M, C, K = s.M, s.C, s.K
        F = generalized_force(d, 50.0, 0.5, -0.3, d.wrap.phi_ie_rad - math.pi / 2, 0.0)
        qp = np.linalg.solve(K, F)
        Acont = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        y = expm(Acont * T) @ np.concatenate([q0 - qp, v0])
        errs.append(np.abs((r.q - (y[:3] + qp)) * np.array([1, 0.068, 0.068])).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    np.testing.assert_allclose(orders, 2.0, atol=0.03)


@pytest.fixture(scope="module")
def reference_run(reference_design):
    """Two revolutions of the reference design under a realistic upward load, 1° samples."""
    t, th, L = rig_loads(720)
    s = OrbiterSolver(reference_design)
    s.reset(0.0, 0.0, W60)
    return s, s.advance_many(t, th, np.full(t.size, W60), L), (t, th, L)


def test_contacts_activate_on_reference_load(reference_run):
    _, r, _ = reference_run
    active = r.active_points.sum(axis=0)
    assert active[FAMILIES.index("tip")] > 0
    assert np.all(r.contact_force_N >= 0)
    assert np.all(np.isfinite(r.q)) and np.all(np.isfinite(r.contact_force_N))


def test_batch_and_per_sample_bit_identical(reference_design, reference_run):
    _, rb, (t, th, L) = reference_run
    s = OrbiterSolver(reference_design)
    s.reset(0.0, 0.0, W60)
    n = 200
    for i in range(n):
        r = s.advance_to(t[i], th[i], W60, *L[i])
        assert np.array_equal(r.q, rb.q[i]) and np.array_equal(r.qd, rb.qd[i]) and np.array_equal(r.qdd, rb.qdd[i])
        assert np.array_equal(r.contact_force_N, rb.contact_force_N[i])
        assert np.array_equal(r.energy_J, rb.energy_J[i])
        assert np.array_equal(r.active_mask, rb.active_mask[i])


def test_energy_balance_per_cycle(reference_run):
    """Kinetic + seal potential − initial = work of loads − dissipation − impact loss + contact work."""
    _, r, _ = reference_run
    e = r.energy_J
    W = e[:, ENERGY_COLUMNS.index("work_loads_J")]
    for cyc in (359, 719):
        assert abs(e[cyc, ENERGY_COLUMNS.index("residual_J")]) <= 1e-6 * abs(W[cyc])
        lhs = e[cyc, 0] + e[cyc, 1]
        rhs = W[cyc] - e[cyc, 3] - e[cyc, 4] + e[cyc, 5]
        assert lhs == pytest.approx(rhs, abs=1e-6 * abs(W[cyc]))
    assert np.all(e[:, ENERGY_COLUMNS.index("seal_dissipation_J")] >= 0)


def test_constraints_hold_and_complementarity(reference_run):
    s, r, _ = reference_run
    tol = s.design.solver.penetration_tol_m
    assert r.min_gap_m.min() >= -tol
    # a family carrying force has a closed point; a family with no closed point carries none
    assert np.all((r.contact_force_N > 0) <= (r.active_points > 0))


def test_paper_scheme_creates_energy_stabilised_does_not(reference_design):
    """Impact at the thrust surface, stopped shaft, no loads: contact must not add energy (plastic)."""
    d = replace(reference_design, gravity_m_s2=(0.0, 0.0, 0.0))
    created = {}
    for scheme in ("paper", "stabilised"):
        s = OrbiterSolver(d, scheme=scheme, max_step_s=2e-5)
        s.reset(0.0, 0.0, 0.0, q=np.array([-5e-6, 0, 0]), qd=np.array([0.02, 0.0, 0.0]))
        t = np.arange(1, 101) * 1e-4
        r = s.advance_many(t, np.zeros(100), np.zeros(100), np.zeros((100, 3)))
        e = r.energy_J[-1]
        assert abs(e[6]) < 1e-9 * (1 + abs(e[5]))  # both balances close: the error is in the physics
        created[scheme] = e[5] - e[4]  # net energy put in by contacts (plastic: <= 0)
        e0 = 0.5 * s.M[0, 0] * 0.02**2 + 0.5 * s.K[0, 0] * 25e-12
    assert created["stabilised"] <= 0
    assert created["paper"] > 10 * e0  # documents the printed scheme's energy creation


def test_crank_wraparound_equals_unwrapped(reference_design):
    t, th, L = rig_loads(400)
    out = []
    for angles in (th, np.unwrap(th)):
        s = OrbiterSolver(reference_design)
        s.reset(0.0, 0.0, W60)
        out.append(s.advance_many(t, angles, np.full(t.size, W60), L).q)
    np.testing.assert_allclose(out[0], out[1], rtol=1e-6, atol=1e-15)


def test_stopped_shaft_restart_and_substeps(reference_design):
    s = OrbiterSolver(reference_design, max_step_s=1e-4)
    s.reset(0.0, 0.0, 0.0)
    r = s.advance_to(0.01, 0.0, 0.0, 0.0, 0.0, 0.0)  # stopped: max_step_s
    assert r.n_substeps == 100
    # gravity alone sags the orbiter on its seals (m g / K_z = 4 µm < the crank-case gap)
    assert r.q[0] < 0 and r.active_points.sum() == 0
    # ramp up: 0 -> 60 Hz over 0.05 s, sampled at 1 kHz; 1° substeps at the larger speed
    tt = 0.01 + np.arange(1, 51) * 1e-3
    w = W60 * (tt - 0.01) / 0.05
    th = np.mod(np.cumsum(w * 1e-3), 2 * math.pi)
    L = np.column_stack([np.linspace(0, 300, 50), np.zeros(50), np.zeros(50)])
    rb = s.advance_many(tt, th, w, L)
    h_nom = np.minimum(1e-4, math.radians(1) / np.maximum(w, 1e-9))
    assert np.all(rb.n_substeps >= np.ceil(1e-3 / h_nom * (1 - STEP_SLACK)))
    assert np.all(np.isfinite(rb.q))
    # lifted and seated against the fixed scroll by the end (the orbiting inertia still tilts it)
    assert rb.active_points[-1, FAMILIES.index("tip")] + rb.active_points[-1, FAMILIES.index("thrust")] > 0


def test_ns_rounded_stamps_take_the_nominal_substeps(reference_design):
    """1080 Hz stamps rounded to the ns (925 925 or 925 926 ns) at 60 Hz: 20 one-degree substeps every sample,
    not 21 every other one; an interval 1e-3 longer than 20 nominal steps takes 21 (the slack is 1e-4)."""
    s = OrbiterSolver(reference_design)
    n = 40
    stamps = np.round(np.arange(n + 1) * (1e9 / 1080)).astype(np.int64)
    assert set(np.diff(stamps)) == {925_925, 925_926}
    t = stamps * 1e-9
    s.reset(0.0, 0.0, W60)
    r = s.advance_many(t[1:], np.mod(W60 * t[1:], 2 * math.pi), np.full(n, W60), np.zeros((n, 3)))
    assert np.all(r.n_substeps == 20)
    dt = 20 * math.radians(1) / W60 * (1 + 1e-3)
    s.reset(0.0, 0.0, W60)
    assert s.advance_to(dt, W60 * dt, W60, 0.0, 0.0, 0.0).n_substeps == 21


@pytest.mark.parametrize("bad", ["nan_load", "backwards", "inf_time"])
def test_bad_input_raises_and_keeps_state(reference_design, bad):
    s = OrbiterSolver(reference_design)
    s.reset(0.0, 0.0, W60)
    r0 = s.advance_to(1e-4, W60 * 1e-4, W60, 300.0, 1.0, 1.0)
    args = {"nan_load": (2e-4, W60 * 2e-4, W60, float("nan"), 1.0, 1.0),
            "backwards": (0.5e-4, W60 * 0.5e-4, W60, 300.0, 1.0, 1.0),
            "inf_time": (float("inf"), 0.0, W60, 300.0, 1.0, 1.0)}[bad]
    with pytest.raises(SolverError, match=r"t = .* crank = "):
        s.advance_to(*args)
    assert s.t_s == pytest.approx(1e-4)
    r1 = s.advance_to(2e-4, W60 * 2e-4, W60, 300.0, 1.0, 1.0)
    assert np.all(np.isfinite(r1.q)) and r1.t_s > r0.t_s


def test_reset_penetrating_state_rejected(reference_design):
    s = OrbiterSolver(reference_design)
    with pytest.raises(SolverError, match="penetrates"):
        s.reset(0.0, 0.0, W60, q=np.array([1e-3, 0, 0]))


@settings(max_examples=12, deadline=None)
@given(fz=st.floats(-400, 800), mx=st.floats(-8, 8), my=st.floats(-8, 8),
       clear=st.floats(2e-6, 40e-6), growth=st.floats(0, 40e-6), scheme=st.sampled_from(["stabilised", "paper"]))
def test_property_random_loads_and_clearances(reference_design, fz, mx, my, clear, growth, scheme):
    c = reference_design.contacts
    d = replace(reference_design, contacts=replace(
        c, flank=replace(c.flank, clearance_m=clear), hub=replace(c.hub, clearance_m=clear),
        crank_case=replace(c.crank_case, clearance_m=max(clear, growth + 1e-6)),
        tip=replace(c.tip, thermal_growth_inner_m=growth)))
    s = OrbiterSolver(d, scheme=scheme)
    s.reset(0.0, 0.0, W60)
    t, th, L = rig_loads(120, fz=fz)
    L[:, 1] += mx
    L[:, 2] += my
    r = s.advance_many(t, th, np.full(t.size, W60), L)
    assert np.all(np.isfinite(r.q)) and np.all(np.isfinite(r.contact_force_N)) and np.all(np.isfinite(r.energy_J))
    assert np.all(r.contact_force_N >= 0)
    assert r.min_gap_m.min() >= -d.solver.penetration_tol_m
    assert np.all((r.contact_force_N > 1e-9) <= (r.active_points > 0))


@pytest.mark.parametrize("scheme", ["stabilised", "paper"])
def test_row_screening_matches_unscreened(reference_design, scheme):
    """Screening (only near-contact rows in the QP, exact fallback) must not change the answer: same contact
    sequence, states to round-off, over a reference-design run with tip and thrust contacts."""
    t, th, L = rig_loads(240)
    out = []
    for screen in (True, False):
        s = OrbiterSolver(reference_design, scheme=scheme, screen=screen)
        s.reset(0.0, 0.0, W60)
        out.append(s.advance_many(t, th, np.full(t.size, W60), L))
    a, b = out
    n = 60 if scheme == "paper" else t.size  # the paper scheme amplifies round-off (it creates energy)
    assert a.active_points[:n].sum() > 0
    assert np.array_equal(a.active_mask[:n], b.active_mask[:n])
    for f in ("q", "qd", "contact_force_N"):
        x, y = getattr(a, f)[:n], getattr(b, f)[:n]
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.abs(y).max())


@pytest.mark.parametrize("margin_ell", [-0.05, -0.2])
def test_screening_exact_at_any_margin(reference_design, margin_ell):
    """The screening's exactness fallbacks (a screened-out family checked at the step's answer, the re-solve with
    every row) carry the answer at any margin, even a negative one that screens out rows about to close: bit for
    bit the unscreened states. Impact location off: it predicts closings among the candidates only."""
    t, th, L = rig_loads(240)
    out = []
    for screen in (True, False):
        s = OrbiterSolver(reference_design, screen=screen, locate_impacts=False)
        s._P[_P_MARGIN] = margin_ell * s._P[_P_ELL]
        s.reset(0.0, 0.0, W60)
        out.append(s.advance_many(t, th, np.full(t.size, W60), L))
        if screen:
            assert s.screen_counts > 0 and s.qp_counts[1] > 0  # both fallbacks ran
    a, b = out
    assert a.active_points.sum() > 0
    assert np.array_equal(a.active_mask, b.active_mask)
    for f in ("q", "qd", "contact_force_N"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_step_acceleration_lcp_equals_the_function(reference_design):
    """The acceleration LCP is written out in the step (speed) and kept as ``_acc_lcp`` for (re)initialisation:
    a repeated stamp re-initialises the acceleration at the same state, so both must agree (to round-off: the
    step interpolates the loads, ``L0 + (L1 − L0)·1``, the re-initialisation takes ``L1``)."""
    s = OrbiterSolver(reference_design)
    w = 2 * math.pi * 60
    s.reset(0.0, 0.0, w)
    n_checked = 0
    for i in range(1, 400):
        t = i / 1080
        th = math.fmod(w * t, 2 * math.pi)
        loads = (300 + 80 * math.sin(th), 3 * math.cos(th), 3 * math.sin(th))
        r = s.advance_to(t, th, w, *loads)
        if i % 7 == 0 and r.active_points.sum() > 0:
            again = s.advance_to(t, th, w, *loads)
            np.testing.assert_allclose(again.qdd, r.qdd, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(again.contact_force_N, r.contact_force_N, rtol=1e-12, atol=1e-9)
            n_checked += 1
    assert n_checked > 20
