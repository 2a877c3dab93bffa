"""Static equilibrium on seals and contacts: KKT conditions, and the free closed form."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from orbiter_ros.model.constraints import build_constraints
from orbiter_ros.model.design import Design
from orbiter_ros.model.eom import generalized_force, stiffness_matrix
from orbiter_ros.model.statics import static_equilibrium


@pytest.mark.parametrize(("Fz", "Mx", "My"), [(3000.0, 40.0, -60.0), (800.0, -80.0, 20.0), (-50.0, 0.0, 0.0)])
def test_kkt_conditions(reference_design: Design, Fz: float, Mx: float, My: float) -> None:
    d = reference_design
    cs = build_constraints(d)
    th, om = 1.1, 2 * math.pi * 60
    q, lam = static_equilibrium(d, cs, th, om, Fz, Mx, My)
    psi = d.wrap.phi_ie_rad - math.pi / 2 - th
    A = cs.rows(psi)
    Q = generalized_force(d, Fz, Mx, My, psi, -om, 0.0)
    K = stiffness_matrix(d)
    gap = cs.b_m - A @ q
    assert gap.min() >= -1e-12
    assert lam.min() >= -1e-9
    np.testing.assert_allclose(K @ q + A.T @ lam, Q, atol=1e-6 * max(1.0, float(np.abs(Q).max())))
    assert np.abs(lam * gap).max() <= 1e-9 * max(1.0, float(np.abs(Q).max())) * 1e-4
    # an independent optimiser finds the same minimum
    S = np.diag([1e-5, 1e-5 / 0.068, 1e-5 / 0.068])
    f = lambda y: 0.5 * (S @ y) @ K @ (S @ y) - Q @ (S @ y)  # noqa: E731
    r = minimize(f, np.zeros(3), method="SLSQP", constraints=[{"type": "ineq", "fun": lambda y: cs.b_m - A @ (S @ y)}],
                 options={"ftol": 1e-14, "maxiter": 500})
    np.testing.assert_allclose(S @ r.x, q, atol=1e-3 * max(float(np.abs(q).max()), 1e-9))


def test_free_equilibrium_is_k_inverse_q(reference_design: Design) -> None:
    """With clearances far away nothing touches: q = K⁻¹ Q."""
    d = reference_design
    c = d.contacts
    far = replace(c, tip=replace(c.tip, orbiting_relief_inner_m=5e-3, orbiting_relief_outer_m=5e-3,
                                 fixed_relief_inner_m=5e-3, fixed_relief_outer_m=5e-3, thermal_growth_inner_m=0.0),
                  flank=replace(c.flank, clearance_m=5e-3), thrust=replace(c.thrust, clearance_m=5e-3),
                  crank_case=replace(c.crank_case, clearance_m=5e-3), hub=replace(c.hub, clearance_m=5e-3))
    d2 = replace(d, contacts=far)
    cs = build_constraints(d2)
    q, lam = static_equilibrium(d2, cs, 0.3, 300.0, 500.0, 5.0, -3.0)
    psi = d.wrap.phi_ie_rad - math.pi / 2 - 0.3
    Q = generalized_force(d2, 500.0, 5.0, -3.0, psi, -300.0, 0.0)
    np.testing.assert_allclose(q, np.linalg.solve(stiffness_matrix(d2), Q), rtol=1e-10)
    assert np.all(lam == 0)
