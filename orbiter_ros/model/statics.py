"""Static equilibrium of the orbiter on its seals and contacts (the solver's initial state).

``K q = Q(t₀)`` with the unilateral constraints ``A(ψ₀) q <= b``: the convex QP
``min ½ qᵀKq − Qᵀq  s.t.  A q <= b`` (its KKT conditions are exactly the equilibrium with contact
forces ``λ >= 0``), solved by the Goldfarb–Idnani method in scaled variables (lengths by the
clearance scale ℓ = 10 µm, tilts by ℓ / r_bp, as in paper eq. 18–19). A replay that starts from
this state instead of ``q = 0`` at rest does not begin with an artificial impact.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.errors import SolverError
from orbiter_ros.model.constraints import ConstraintSet
from orbiter_ros.model.design import Design
from orbiter_ros.model.eom import generalized_force, stiffness_matrix
from orbiter_ros.model.geometry import orbit_angle_rad
from orbiter_ros.model.qp import solve_qp

F64 = NDArray[np.float64]
LENGTH_SCALE_M = 1.0e-5


def static_equilibrium(design: Design, constraints: ConstraintSet, crank_rad: float, omega_rad_s: float,
                       Fz_N: float, Mx_Nm: float, My_Nm: float) -> tuple[F64, F64]:
    """``(q, λ)`` of the static equilibrium under the loads and the steady orbiting inertia at the crank angle.

    ``q = (z_o [m], θx [rad], θy [rad])``; ``λ`` (N) per constraint row. Gravity and the centrifugal
    force of the orbit at speed ``omega_rad_s`` are included (``eom.generalized_force`` with ψ'' = 0).
    """
    psi = float(orbit_angle_rad(design, crank_rad))
    Q = generalized_force(design, Fz_N, Mx_Nm, My_Nm, psi, -omega_rad_s, 0.0)
    K = stiffness_matrix(design)
    ell, R = LENGTH_SCALE_M, design.body.baseplate_radius_m
    S = np.diag([ell, ell / R, ell / R])
    A = constraints.rows(psi) @ S / ell
    b = constraints.b_m / ell
    G = S @ K @ S
    g = -(S @ Q)
    scale = float(np.abs(G).max())
    res = solve_qp(G / scale, g / scale, A, b)
    if res.status != 0 or not np.isfinite(res.x).all():
        raise SolverError(f"static equilibrium at crank {crank_rad:.4f} rad: QP failed (status {res.status}); "
                          "are the clearances consistent (a non-empty feasible set)?")
    q = S @ res.x
    lam = res.lam * scale / ell  # multipliers of the unscaled rows (N)
    return q, lam
