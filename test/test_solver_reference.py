"""The solver against the event-driven reference (scipy DOP853, gap/release events, plastic impacts)."""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from orbiter_ros.model.constraints import FAMILIES, build_constraints
from orbiter_ros.model.eom import generalized_force
from orbiter_ros.model.solver import ENERGY_COLUMNS, OrbiterSolver

sys.path.insert(0, str(Path(__file__).parent))
from reference_event_driven import simulate


def ring_design(reference_design):
    c = reference_design.contacts
    d = replace(reference_design, contacts=replace(c, thrust=replace(c.thrust, points=3),
                                                   crank_case=replace(c.crank_case, points=3)))
    cs = build_constraints(d)
    keep = (cs.family == FAMILIES.index("thrust")) | (cs.family == FAMILIES.index("crank_case"))
    return d, cs.subset(keep)


@pytest.fixture(scope="module")
def cycles(reference_design):
    """Three load cycles (60 Hz) with stopped-shaft (fixed) rows: thrust + crank-case rings of 3 points."""
    d, cs = ring_design(reference_design)
    dts = 2e-5
    ts = np.arange(0, 3 / 60 + 1e-12, dts)
    ph = 2 * math.pi * 60 * ts
    L = np.column_stack([100 + 300 * np.sin(ph), 3 * np.cos(ph), 3 * np.sin(ph)])
    psi = d.wrap.phi_ie_rad - math.pi / 2
    Q = generalized_force(d, L[:, 0], L[:, 1], L[:, 2], psi, 0.0, 0.0)

    def force(t: float) -> np.ndarray:
        return np.array([np.interp(t, ts, Q[:, j]) for j in range(3)])

    s = OrbiterSolver(d, constraints=cs, max_step_s=dts / 2)
    ref = simulate(s.M, s.C, s.K, cs.rows(psi), cs.b_m, force, np.zeros(3), np.zeros(3), ts[-1], ts)
    s.reset(0.0, 0.0, 0.0)
    r = s.advance_many(ts[1:], np.zeros(ts.size - 1), np.zeros(ts.size - 1), L[1:])
    return d, cs, ts, ref, r


def test_per_cycle_statistics_within_2_percent(cycles):
    _, cs, ts, ref, r = cycles
    n_cyc = round(1 / 60 / (ts[1] - ts[0]))
    fam = cs.family
    for c in range(3):
        sl = slice(c * n_cyc, (c + 1) * n_cyc)  # solver rows are samples 1..N
        # impact energy loss per cycle (solver: impact projection + position-level contact work)
        e = r.energy_J
        loss = e[:, ENERGY_COLUMNS.index("impact_loss_J")] - e[:, ENERGY_COLUMNS.index("contact_work_J")]
        sol_loss = loss[min((c + 1) * n_cyc, len(e) - 1)] - (loss[c * n_cyc - 1] if c else 0.0)
        t0, t1 = ts[c * n_cyc], ts[min((c + 1) * n_cyc, len(ts) - 1)]
        ref_loss = sum(el for t, el in ref.impact_loss_J if t0 < t <= t1)
        assert sol_loss == pytest.approx(ref_loss, rel=0.02)
        for f in ("thrust", "crank_case"):
            k = FAMILIES.index(f)
            lam_ref = ref.lam[1:][sl][:, fam == k].sum(axis=1)
            lam_sol = r.contact_force_N[sl, k]
            assert lam_sol.max() == pytest.approx(lam_ref.max(), rel=0.02)
            duty_ref = np.mean(lam_ref > 1e-6 * lam_ref.max())
            duty_sol = np.mean(lam_sol > 1e-6 * lam_sol.max())
            assert duty_sol == pytest.approx(duty_ref, rel=0.02, abs=2 / n_cyc)


def test_trajectory_close_to_reference_first_half_cycle(cycles):
    """Pointwise only up to the first release from flat seating (later the impact sequence is chaotic)."""
    _, _, ts, ref, r = cycles
    n = int(8e-3 / (ts[1] - ts[0]))
    scale = np.array([1.0, 0.068, 0.068])
    err = np.abs((r.q[:n] - ref.q[1:n + 1]) * scale).max()
    assert err < 0.01 * 15.56e-6


@pytest.mark.parametrize("phase", [0.1, 0.5, 0.9])
def test_isolated_impact_converges_at_second_order(reference_design, phase):
    """One point, one plastic impact then sustained contact: state and impact loss converge at order ≈ 2.

    The impact falls at ``phase`` of a step (h = t*/(8·2^k + phase)). With impact location (the default)
    the measured orders are 1.9-2.0 at every phase; lumping the impact at the end of the step
    (``locate_impacts=False``) gives order 1.0, also checked here. The crank-case clearance is pinned
    (25 µm) so that the impact happens within the window.
    """
    c = reference_design.contacts
    reference_design = replace(reference_design, contacts=replace(c, crank_case=replace(c.crank_case,
                                                                                        clearance_m=25e-6)))
    cs = build_constraints(reference_design)
    keep = np.zeros(len(cs), dtype=bool)
    keep[np.flatnonzero(cs.family == FAMILIES.index("crank_case"))[0]] = True
    cs = cs.subset(keep)
    psi = reference_design.wrap.phi_ie_rad - math.pi / 2
    Q = generalized_force(reference_design, 0.0, 0.0, 0.0, psi, 0.0, 0.0)
    v0 = np.array([-0.01, 0.05, 0.03])
    s = OrbiterSolver(reference_design, constraints=cs)
    first = simulate(s.M, s.C, s.K, cs.rows(psi), cs.b_m, lambda t: Q, np.zeros(3), v0, 3e-3, np.array([3e-3]))
    tstar = first.impact_loss_J[0][0]
    errs: dict[bool, list[float]] = {True: [], False: []}
    lerrs: dict[bool, list[float]] = {True: [], False: []}
    for k in range(4):
        h = tstar / (8 * 2**k + phase)
        T = math.ceil(2e-3 / h) * h
        ref = simulate(s.M, s.C, s.K, cs.rows(psi), cs.b_m, lambda t: Q, np.zeros(3), v0, T, np.array([T]))
        for locate in (True, False):
            s = OrbiterSolver(reference_design, constraints=cs, max_step_s=h * (1 + 1e-13), locate_impacts=locate)
            s.reset(0.0, 0.0, 0.0, qd=v0)
            r = s.advance_to(T, 0.0, 0.0, 0.0, 0.0, 0.0)
            errs[locate].append(np.abs((r.q - ref.q[0]) * np.array([1, 0.068, 0.068])).max())
            lerrs[locate].append(abs(r.energy("impact_loss_J") - r.energy("contact_work_J")
                                     - ref.impact_loss_J[0][1]))

    def orders(e: list[float]) -> np.ndarray:
        return np.log2(np.array(e[:-1]) / np.array(e[1:]))

    for e in (errs[True], lerrs[True]):
        o = orders(e)
        assert np.all(o[1:] > 1.85) and o[0] > 1.7, o
    for e in (errs[False], lerrs[False]):
        o = orders(e)
        assert np.all(np.abs(o[1:] - 1.0) < 0.2), o
    assert lerrs[True][-1] < 2e-5 * ref.impact_loss_J[0][1]
