"""Constrained Newmark time integration of the orbiter (paper §2.4, §3, eq. 17–19; SPEC §2).

Newmark average acceleration (β = 1/4, γ = 1/2) with the unilateral constraints ``A(t) q <= b``
of :mod:`orbiter_ros.model.constraints` solved together with the equations of motion through
multipliers (eq. 17): each implicit step is the convex QP

    min ½ qᵀ K_eff q − f_effᵀ q   s.t.  A(t₁) q <= b,      K_eff = 4/h² M + 2/h C + K,

whose multipliers are the contact forces, solved by the Goldfarb–Idnani method of
:mod:`orbiter_ros.model.qp` in scaled variables (lengths by the clearance scale ``ℓ``, tilts by
``ℓ / r_bp``: the role of eq. 18–19, so the QP sees O(1) numbers).

Two schemes:

- ``"paper"``: the position-level step alone (as printed). Feasible positions, but the velocity
  of a closed contact alternates ±v and impacts create energy (``test_solver_energy.py``).
- ``"stabilised"`` (default, in the spirit of Deuflhard, Krause & Ertel 2008): after the position
  QP, (1) the velocity of contacts that *just closed* is projected to zero gap rate in the mass
  metric, (2) a plastic-impact LCP (a mass-metric projection onto ``ġ >= 0``) acts on all closed
  contacts, (3) the acceleration and the contact forces come from an acceleration-level LCP on
  the closed contacts with zero gap rate. Penetration stays at round-off and impact losses are
  the plastic ones.

Energy terms (cumulative, J; discrete identities of the trapezoidal rule, so the balance closes
to round-off): work of the loads ``Σ Δqᵀ(F₀+F₁)/2`` (``F`` = gas loads + gravity + orbiting
inertia, the generalised force of :func:`orbiter_ros.model.eom.generalized_force`), seal
dissipation ``Σ Δqᵀ C (v₀+v₁)/2``, contact work ``−Σ Δqᵀ(A₀ᵀλ₀ + A₁ᵀλ₁)/2`` (position-level part
of an impact; zero in persistent contact with a fixed surface), impact loss (kinetic energy
removed by the velocity projections). ``kinetic + seal_potential − initial = work_loads −
seal_dissipation − impact_loss + contact_work``; the residual is reported.

The whole time loop is one ``numba`` kernel; :class:`OrbiterSolver` is the stepping object
(per sample: :meth:`OrbiterSolver.advance_to`; in batches: :meth:`OrbiterSolver.advance_many`,
the same kernel, bit-identical results).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from orbiter_ros.errors import SolverError
from orbiter_ros.model.constraints import FAMILIES, ConstraintSet, build_constraints
from orbiter_ros.model.design import Design
from orbiter_ros.model.eom import damping_matrix, mass_matrix, stiffness_matrix
from orbiter_ros.model.qp import chol_inv_t, gi_solve

F64 = NDArray[np.float64]
SCHEMES = ("stabilised", "paper")
ENERGY_COLUMNS = ("kinetic_J", "seal_potential_J", "work_loads_J", "seal_dissipation_J", "impact_loss_J",
                  "contact_work_J", "residual_J")
"""Columns of the cumulative energy terms (J); residual = balance error of the discrete identity."""
NF = len(FAMILIES)

# parameter vector layout
_P_M, _P_ECX, _P_ECY, _P_ECZ, _P_GX, _P_GY, _P_GZ, _P_RO, _P_PHIE, _P_RBP, _P_ELL = range(11)
_P_STEP, _P_HMAX, _P_PEN, _P_SCHEME, _P_DIV, _P_MAXSUB = range(11, 17)
# state vector layout
_S_T, _S_TH, _S_W = 0, 1, 2
_S_L, _S_Q, _S_V, _S_A, _S_F, _S_GC = 3, 6, 9, 12, 15, 18
_S_WL, _S_DS, _S_IMP, _S_WC, _S_E0, _S_INIT, _S_HAVEL = 21, 22, 23, 24, 25, 26, 27
_S_LEN = 28
# error codes
ERR_NONE, ERR_NONFINITE, ERR_BACKWARDS, ERR_QP, ERR_PENETRATION, ERR_DIVERGED, ERR_GAP = range(7)
_ERR_TEXT = {
    ERR_NONFINITE: "non-finite input (time, crank angle, shaft speed or load)",
    ERR_BACKWARDS: "time goes backwards",
    ERR_QP: "contact QP failed (inconsistent constraints)",
    ERR_PENETRATION: "penetration beyond penetration_tol_m",
    ERR_DIVERGED: "solution diverged (non-finite or beyond 1 mm / 1 mm per r_bp)",
    ERR_GAP: "interval between samples needs more than the allowed number of substeps",
}


# --------------------------------------------------------------------------------------------
# compiled kernel
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def gen_force(P: F64, Fz: float, Mx: float, My: float, psi: float, psid: float, psidd: float, out: F64) -> None:
    """Generalised force (eq. 7 RHS, corrected) — same arithmetic as ``eom.generalized_force``."""
    r_o = P[_P_RO]
    s, c = np.sin(psi), np.cos(psi)
    ax = r_o * (-psidd * s - psid * psid * c)
    ay = r_o * (psidd * c - psid * psid * s)
    tx = P[_P_GX] - ax
    ty = P[_P_GY] - ay
    tz = P[_P_GZ]
    m = P[_P_M]
    out[0] = m * tz + Fz
    out[1] = m * (P[_P_ECY] * tz - P[_P_ECZ] * ty) + Mx
    out[2] = m * (P[_P_ECZ] * tx - P[_P_ECX] * tz) + My


@njit(cache=True)
def _rows(A0: F64, kap: F64, cx: float, cy: float, A: F64) -> None:
    for k in range(A0.shape[0]):
        A[k, 0] = A0[k, 0]
        A[k, 1] = A0[k, 1] - kap[k] * cy
        A[k, 2] = A0[k, 2] + kap[k] * cx


@njit(cache=True)
def _rows2(A0: F64, kap: F64, irb: float, cx: float, cy: float, A: F64, Ab: F64) -> None:
    """Rows ``A`` and their scaled copy ``Ab = A diag(1, 1/r_bp, 1/r_bp)``."""
    for k in range(A0.shape[0]):
        a1 = A0[k, 1] - kap[k] * cy
        a2 = A0[k, 2] + kap[k] * cx
        A[k, 0] = A0[k, 0]
        A[k, 1] = a1
        A[k, 2] = a2
        Ab[k, 0] = A0[k, 0]
        Ab[k, 1] = a1 * irb
        Ab[k, 2] = a2 * irb


@njit(cache=True)
def _mv(Mx: F64, v: F64, out: F64) -> None:
    for i in range(3):
        out[i] = Mx[i, 0] * v[0] + Mx[i, 1] * v[1] + Mx[i, 2] * v[2]


@njit(cache=True)
def _quad(Mx: F64, v: F64) -> float:
    s = 0.0
    for i in range(3):
        for j in range(3):
            s += v[i] * Mx[i, j] * v[j]
    return 0.5 * s


@njit(cache=True)
def _scaled_metric(G: F64, rbp: float, JH: F64) -> bool:
    H = np.empty((3, 3))
    dd = np.array([1.0, 1.0 / rbp, 1.0 / rbp])
    for i in range(3):
        for j in range(3):
            H[i, j] = dd[i] * G[i, j] * dd[j] / G[0, 0]
    return chol_inv_t(H, JH)


@njit(cache=True)
def _project(JH: F64, G00: float, sigma: float, rbp: float, ystar: F64, A: F64, rhs: F64, use: NDArray[np.bool_],
             warm: NDArray[np.bool_], y: F64, lam: F64, Ab: F64, bb: F64, xs: F64, xo: F64, mu: F64,
             wJ: F64, wR: F64, wd: F64, wz: F64, wr: F64, wu: F64, wact: NDArray[np.int64],
             wexcl: NDArray[np.bool_], wrn: F64, prebuilt: bool = False) -> int:
    """Mass/stiffness-metric projection ``min ½|y − y*|²_G s.t. A y <= rhs`` in scaled variables.

    ``prebuilt``: ``Ab``/``bb`` already hold the scaled rows and right-hand sides.
    """
    m = A.shape[0]
    isig = 1.0 / sigma
    irb = 1.0 / rbp
    xs[0] = ystar[0] * isig
    xs[1] = ystar[1] * rbp * isig
    xs[2] = ystar[2] * rbp * isig
    for k in range(m):
        if use[k] and not prebuilt:
            Ab[k, 0] = A[k, 0]
            Ab[k, 1] = A[k, 1] * irb
            Ab[k, 2] = A[k, 2] * irb
            bb[k] = rhs[k] * isig
    st = gi_solve(JH, xs, Ab[:m], bb[:m], use, warm, xo, mu[:m], wJ, wR, wd, wz, wr, wu, wact, wexcl[:m], wrn)
    y[0] = sigma * xo[0]
    y[1] = sigma * xo[1] / rbp
    y[2] = sigma * xo[2] / rbp
    f = sigma * G00
    for k in range(m):
        lam[k] = f * mu[k]
    return st


@njit(cache=True)
def _finite3(v: F64) -> bool:
    return np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])


@njit(cache=True)
def _acc_lcp(P: F64, Mm: F64, Cm: F64, Km: F64, Minv: F64, JM: F64, A: F64, Ad: F64, Add: F64, b: F64,
             q: F64, v: F64, F: F64, h: float, closed: NDArray[np.bool_], warm: NDArray[np.bool_], acc: F64,
             lam: F64, gc: F64, use: NDArray[np.bool_], rhs: F64, tmp3: F64, afree: F64,
             Ab: F64, bb: F64, xs: F64, xo: F64, mu: F64, wJ: F64, wR: F64, wd: F64, wz: F64, wr: F64, wu: F64,
             wact: NDArray[np.int64], wexcl: NDArray[np.bool_], wrn: F64) -> int:
    """Step (3): acceleration and contact forces from the acceleration-level LCP on closed contacts."""
    m = A.shape[0]
    ell = P[_P_ELL]
    for i in range(3):
        tmp3[i] = F[i] - (Cm[i, 0] * v[0] + Cm[i, 1] * v[1] + Cm[i, 2] * v[2]) \
            - (Km[i, 0] * q[0] + Km[i, 1] * q[1] + Km[i, 2] * q[2])
    _mv(Minv, tmp3, afree)
    tol_v = 1e-9 * ell / h
    any_use = False
    for k in range(m):
        u = False
        if closed[k]:
            rate = -(Ad[k, 0] * q[0] + Ad[k, 1] * q[1] + Ad[k, 2] * q[2]) \
                - (A[k, 0] * v[0] + A[k, 1] * v[1] + A[k, 2] * v[2])
            if rate <= tol_v:
                u = True
                rhs[k] = -(Add[k, 0] * q[0] + Add[k, 1] * q[1] + Add[k, 2] * q[2]) \
                    - 2.0 * (Ad[k, 0] * v[0] + Ad[k, 1] * v[1] + Ad[k, 2] * v[2])
        use[k] = u
        any_use = any_use or u
        lam[k] = 0.0
    st = 0
    if any_use:
        st = _project(JM, Mm[0, 0], ell / (h * h), P[_P_RBP], afree, A, rhs, use, warm, acc, lam, Ab, bb, xs, xo,
                      mu, wJ, wR, wd, wz, wr, wu, wact, wexcl, wrn)
    else:
        for i in range(3):
            acc[i] = afree[i]
    for i in range(3):
        s = 0.0
        for k in range(m):
            s += lam[k] * A[k, i]
        gc[i] = s
    return st


@njit(cache=True)
def advance_kernel(P: F64, Mm: F64, Cm: F64, Km: F64, Minv: F64, JM: F64, A0: F64, kap: F64, b: F64,
                   fam: NDArray[np.int64], S: F64, lam: F64, closed: NDArray[np.bool_],
                   warm_p: NDArray[np.bool_], warm_v: NDArray[np.bool_], warm_a: NDArray[np.bool_],
                   ts: F64, crank: F64, omega: F64, loads: F64,
                   o_q: F64, o_v: F64, o_a: F64, o_lam: F64, o_gf: F64, o_gap: F64, o_nact: NDArray[np.int64],
                   o_peak: F64, o_imp: F64, o_en: F64, o_nsub: NDArray[np.int64], o_mask: NDArray[np.bool_],
                   err: NDArray[np.int64], errf: F64) -> None:
    """Advance the state ``S`` through the samples ``ts`` (see :class:`OrbiterSolver`); outputs per sample."""
    m = A0.shape[0]
    paper = P[_P_SCHEME] == 1.0
    rbp = P[_P_RBP]
    ell = P[_P_ELL]
    r_o = P[_P_RO]
    # work arrays
    A = np.zeros((m, 3))
    Ad = np.zeros((m, 3))
    Add = np.zeros((m, 3))
    A2 = np.zeros((2 * m, 3))
    rhs = np.zeros(m)
    rhs2 = np.zeros(2 * m)
    use = np.zeros(m, dtype=np.bool_)
    use2 = np.zeros(2 * m, dtype=np.bool_)
    warm2 = np.zeros(2 * m, dtype=np.bool_)
    lam2 = np.zeros(2 * m)
    lpos = np.zeros(m)
    limp = np.zeros(m)
    gap = np.zeros(m)
    just = np.zeros(m, dtype=np.bool_)
    Ab = np.zeros((2 * m, 3))
    bb = np.zeros(2 * m)
    mu = np.zeros(2 * m)
    wexcl = np.zeros(2 * m, dtype=np.bool_)
    xs = np.zeros(3)
    xo = np.zeros(3)
    wJ = np.zeros((3, 3))
    wR = np.zeros((3, 3))
    wd = np.zeros(3)
    wz = np.zeros(3)
    wr = np.zeros(3)
    wu = np.zeros(4)
    wact = np.zeros(4, dtype=np.int64)
    wrn = np.zeros(1)
    JK = np.zeros((3, 3))
    Keff = np.zeros((3, 3))
    Kinv = np.zeros((3, 3))
    q0 = np.zeros(3)
    v0 = np.zeros(3)
    a0 = np.zeros(3)
    F0 = np.zeros(3)
    gc0 = np.zeros(3)
    q1 = np.zeros(3)
    v1 = np.zeros(3)
    a1 = np.zeros(3)
    F1 = np.zeros(3)
    gc1 = np.zeros(3)
    feff = np.zeros(3)
    qstar = np.zeros(3)
    tmp = np.zeros(3)
    tmp2 = np.zeros(3)
    Lc = np.zeros(3)
    fam_peak = np.zeros(NF)
    fam_imp = np.zeros(NF)
    fam_sum = np.zeros(NF)
    bpos = b / ell
    backup = S.copy()
    lam_b = lam.copy()
    closed_b = closed.copy()
    N = ts.shape[0]
    err[0] = ERR_NONE
    for i in range(N):
        backup[:] = S
        lam_b[:] = lam
        closed_b[:] = closed
        code = ERR_NONE
        t1 = ts[i]
        th1 = crank[i]
        w1 = omega[i]
        if not (np.isfinite(t1) and np.isfinite(th1) and np.isfinite(w1) and np.isfinite(loads[i, 0])
                and np.isfinite(loads[i, 1]) and np.isfinite(loads[i, 2])):
            code = ERR_NONFINITE
        t0 = S[_S_T]
        th0 = S[_S_TH]
        w0 = S[_S_W]
        dt = t1 - t0
        if code == ERR_NONE and dt < 0.0:
            code = ERR_BACKWARDS
        if code == ERR_NONE and S[_S_HAVEL] == 0.0:
            for j in range(3):
                S[_S_L + j] = loads[i, j]
            S[_S_HAVEL] = 1.0
        fail_t = t0
        fail_th = th0
        nsub = 0
        for f in range(NF):
            fam_peak[f] = 0.0
            fam_imp[f] = 0.0
        if code == ERR_NONE and (S[_S_INIT] == 0.0 or dt == 0.0):
            # (re)initialise the acceleration at the current state with the current loads
            if dt == 0.0:
                for j in range(3):
                    S[_S_L + j] = loads[i, j]
                S[_S_TH] = th1
                S[_S_W] = w1
                th0 = th1
                w0 = w1
            psi = P[_P_PHIE] - 0.5 * np.pi - th0
            gen_force(P, S[_S_L], S[_S_L + 1], S[_S_L + 2], psi, -w0, 0.0, F0)
            cx, cy = r_o * np.cos(psi), r_o * np.sin(psi)
            cdx, cdy = r_o * w0 * np.sin(psi), -r_o * w0 * np.cos(psi)
            cddx, cddy = -r_o * w0 * w0 * np.cos(psi), -r_o * w0 * w0 * np.sin(psi)
            _rows(A0, kap, cx, cy, A)
            for k in range(m):
                Ad[k, 0] = 0.0
                Ad[k, 1] = -kap[k] * cdy
                Ad[k, 2] = kap[k] * cdx
                Add[k, 0] = 0.0
                Add[k, 1] = -kap[k] * cddy
                Add[k, 2] = kap[k] * cddx
            for j in range(3):
                q0[j] = S[_S_Q + j]
                v0[j] = S[_S_V + j]
            hnom = P[_P_HMAX]
            if w0 != 0.0:
                hnom = min(hnom, P[_P_STEP] / abs(w0))
            pen = P[_P_PEN]
            for k in range(m):
                g = b[k] - (A[k, 0] * q0[0] + A[k, 1] * q0[1] + A[k, 2] * q0[2])
                if g < -pen:
                    code = ERR_PENETRATION
                closed[k] = g <= 1e-9 * ell
            if code == ERR_NONE:
                st = _acc_lcp(P, Mm, Cm, Km, Minv, JM, A, Ad, Add, b, q0, v0, F0, hnom, closed, warm_a, a0, lam,
                              gc0, use, rhs, tmp, tmp2, Ab, bb, xs, xo, mu, wJ, wR, wd, wz, wr, wu, wact, wexcl,
                              wrn)
                if st != 0:
                    code = ERR_QP
                for j in range(3):
                    S[_S_A + j] = a0[j]
                    S[_S_F + j] = F0[j]
                    S[_S_GC + j] = gc0[j]
                if S[_S_INIT] == 0.0:
                    S[_S_E0] = _quad(Mm, v0) + _quad(Km, q0)
                S[_S_INIT] = 1.0
        if code == ERR_NONE and dt > 0.0:
            hnom = P[_P_HMAX]
            wmax = max(abs(w0), abs(w1))
            if wmax > 0.0:
                hnom = min(hnom, P[_P_STEP] / wmax)
            nsub = int(np.ceil(dt / hnom - 1e-9))
            if nsub < 1:
                nsub = 1
            if nsub > P[_P_MAXSUB]:
                code = ERR_GAP
                nsub = 0
            h = dt / max(nsub, 1)
            # K_eff and its scaled Cholesky factor for this interval
            for r_ in range(3):
                for c_ in range(3):
                    Keff[r_, c_] = 4.0 / (h * h) * Mm[r_, c_] + 2.0 / h * Cm[r_, c_] + Km[r_, c_]
            if code == ERR_NONE and not _scaled_metric(Keff, rbp, JK):
                code = ERR_QP
            _inv3(Keff, Kinv)
            alpha = (w1 - w0) / dt
            dth = th1 - (th0 + 0.5 * (w0 + w1) * dt)
            dth = dth - 2.0 * np.pi * np.floor((dth + np.pi) / (2.0 * np.pi))
            for j in range(3):
                q0[j] = S[_S_Q + j]
                v0[j] = S[_S_V + j]
                a0[j] = S[_S_A + j]
                F0[j] = S[_S_F + j]
                gc0[j] = S[_S_GC + j]
            L0x, L0y, L0z = S[_S_L], S[_S_L + 1], S[_S_L + 2]
            for js in range(1, nsub + 1):
                if code != ERR_NONE:
                    break
                tau = dt if js == nsub else js * h
                th = th0 + w0 * tau + 0.5 * alpha * tau * tau + dth * tau / dt
                w = w0 + alpha * tau
                fr = tau / dt
                Lc[0] = L0x + (loads[i, 0] - L0x) * fr
                Lc[1] = L0y + (loads[i, 1] - L0y) * fr
                Lc[2] = L0z + (loads[i, 2] - L0z) * fr
                fail_t = t0 + tau
                fail_th = th
                psi = P[_P_PHIE] - 0.5 * np.pi - th
                psid = -w
                psidd = -alpha
                gen_force(P, Lc[0], Lc[1], Lc[2], psi, psid, psidd, F1)
                sn, cs = np.sin(psi), np.cos(psi)
                _rows2(A0, kap, 1.0 / rbp, r_o * cs, r_o * sn, A, Ab)
                # --- position QP (eq. 17 as a QP)
                for r_ in range(3):
                    tmp[r_] = 4.0 / (h * h) * (q0[r_] + h * v0[r_]) + a0[r_]
                    tmp2[r_] = 2.0 / h * q0[r_] + v0[r_]
                for r_ in range(3):
                    feff[r_] = F1[r_] + Mm[r_, 0] * tmp[0] + Mm[r_, 1] * tmp[1] + Mm[r_, 2] * tmp[2] \
                        + Cm[r_, 0] * tmp2[0] + Cm[r_, 1] * tmp2[1] + Cm[r_, 2] * tmp2[2]
                _mv(Kinv, feff, qstar)  # unconstrained minimiser q* = K_eff⁻¹ f_eff
                for k in range(m):
                    use[k] = True
                st = _project(JK, Keff[0, 0], ell, rbp, qstar, A, b, use, warm_p, q1, lpos, Ab, bpos, xs, xo, mu,
                              wJ, wR, wd, wz, wr, wu, wact, wexcl, wrn, True)
                if st != 0:
                    code = ERR_QP
                    break
                for r_ in range(3):
                    v1[r_] = 2.0 / h * (q1[r_] - q0[r_]) - v0[r_]
                    a1[r_] = 4.0 / (h * h) * (q1[r_] - q0[r_] - h * v0[r_]) - a0[r_]
                gc1[0] = 0.0
                gc1[1] = 0.0
                gc1[2] = 0.0
                for k in range(m):
                    if lpos[k] != 0.0:
                        gc1[0] += lpos[k] * A[k, 0]
                        gc1[1] += lpos[k] * A[k, 1]
                        gc1[2] += lpos[k] * A[k, 2]
                # energy increments of the Newmark step
                dW = 0.0
                dD = 0.0
                dC = 0.0
                for r_ in range(3):
                    dq = q1[r_] - q0[r_]
                    dW += dq * 0.5 * (F0[r_] + F1[r_])
                    dC -= dq * 0.5 * (gc0[r_] + gc1[r_])
                    dD += dq * 0.5 * (Cm[r_, 0] * (v0[0] + v1[0]) + Cm[r_, 1] * (v0[1] + v1[1])
                                      + Cm[r_, 2] * (v0[2] + v1[2]))
                S[_S_WL] += dW
                S[_S_DS] += dD
                S[_S_WC] += dC
                pen = P[_P_PEN]
                for k in range(m):
                    g = b[k] - (A[k, 0] * q1[0] + A[k, 1] * q1[1] + A[k, 2] * q1[2])
                    gap[k] = g
                    if g < -pen:
                        code = ERR_PENETRATION
                    c_now = g <= 1e-9 * ell
                    just[k] = c_now and not closed[k]
                    closed[k] = c_now
                if code != ERR_NONE:
                    break
                if paper:
                    for k in range(m):
                        lam[k] = lpos[k]
                else:
                    cdx, cdy = -r_o * psid * sn, r_o * psid * cs
                    cddx = r_o * (-psidd * sn - psid * psid * cs)
                    cddy = r_o * (psidd * cs - psid * psid * sn)
                    for k in range(m):
                        Ad[k, 0] = 0.0
                        Ad[k, 1] = -kap[k] * cdy
                        Ad[k, 2] = kap[k] * cdx
                        Add[k, 0] = 0.0
                        Add[k, 1] = -kap[k] * cddy
                        Add[k, 2] = kap[k] * cddx
                    T_before = _quad(Mm, v1)
                    for k in range(m):
                        limp[k] = 0.0
                    # (1) just-closed contacts: zero gap rate (two-sided), mass metric
                    n_just = 0
                    for k in range(m):
                        r0 = -(Ad[k, 0] * q1[0] + Ad[k, 1] * q1[1] + Ad[k, 2] * q1[2])
                        for c_ in range(3):
                            A2[k, c_] = A[k, c_]
                            A2[m + k, c_] = -A[k, c_]
                        rhs2[k] = r0
                        rhs2[m + k] = -r0
                        use2[k] = just[k]
                        use2[m + k] = just[k]
                        warm2[k] = False
                        warm2[m + k] = False
                        if just[k]:
                            n_just += 1
                    if n_just > 0:
                        for c_ in range(3):
                            tmp[c_] = v1[c_]
                        st = _project(JM, Mm[0, 0], ell / h, rbp, tmp, A2, rhs2, use2, warm2, v1, lam2, Ab, bb, xs,
                                      xo, mu, wJ, wR, wd, wz, wr, wu, wact, wexcl, wrn)
                        if st != 0:
                            code = ERR_QP
                            break
                        for k in range(m):
                            limp[k] += lam2[k] - lam2[m + k]
                    # (2) plastic impact LCP on all closed contacts
                    n_cl = 0
                    for k in range(m):
                        use[k] = closed[k]
                        rhs[k] = rhs2[k]
                        if closed[k]:
                            n_cl += 1
                    if n_cl > 0:
                        for c_ in range(3):
                            tmp[c_] = v1[c_]
                        st = _project(JM, Mm[0, 0], ell / h, rbp, tmp, A, rhs, use, warm_v, v1, lam2, Ab, bb, xs,
                                      xo, mu, wJ, wR, wd, wz, wr, wu, wact, wexcl, wrn)
                        if st != 0:
                            code = ERR_QP
                            break
                        for k in range(m):
                            limp[k] += lam2[k]
                    S[_S_IMP] += T_before - _quad(Mm, v1)
                    for k in range(m):
                        fam_imp[fam[k]] += limp[k]
                    # (3) acceleration-level LCP
                    st = _acc_lcp(P, Mm, Cm, Km, Minv, JM, A, Ad, Add, b, q1, v1, F1, h, closed, warm_a, a1, lam,
                                  gc1, use, rhs, tmp, tmp2, Ab, bb, xs, xo, mu, wJ, wR, wd, wz, wr, wu, wact, wexcl,
                                  wrn)
                    if st != 0:
                        code = ERR_QP
                        break
                if not (_finite3(q1) and _finite3(v1) and _finite3(a1)) or abs(q1[0]) > P[_P_DIV] \
                        or abs(q1[1]) * rbp > P[_P_DIV] or abs(q1[2]) * rbp > P[_P_DIV]:
                    code = ERR_DIVERGED
                    break
                # family peak of the contact force over the interval
                for f in range(NF):
                    fam_sum[f] = 0.0
                for k in range(m):
                    fam_sum[fam[k]] += lam[k]
                for f in range(NF):
                    if fam_sum[f] > fam_peak[f]:
                        fam_peak[f] = fam_sum[f]
                for r_ in range(3):
                    q0[r_] = q1[r_]
                    v0[r_] = v1[r_]
                    a0[r_] = a1[r_]
                    F0[r_] = F1[r_]
                    gc0[r_] = gc1[r_]
            if code == ERR_NONE:
                S[_S_T] = t1
                S[_S_TH] = th1
                S[_S_W] = w1
                for j in range(3):
                    S[_S_L + j] = loads[i, j]
                    S[_S_Q + j] = q0[j]
                    S[_S_V + j] = v0[j]
                    S[_S_A + j] = a0[j]
                    S[_S_F + j] = F0[j]
                    S[_S_GC + j] = gc0[j]
        if code != ERR_NONE:
            S[:] = backup
            lam[:] = lam_b
            closed[:] = closed_b
            err[0] = code
            err[1] = i
            errf[0] = fail_t
            errf[1] = fail_th
            return
        # ---- outputs at the sample
        psi = P[_P_PHIE] - 0.5 * np.pi - S[_S_TH]
        _rows(A0, kap, r_o * np.cos(psi), r_o * np.sin(psi), A)
        for j in range(3):
            o_q[i, j] = S[_S_Q + j]
            o_v[i, j] = S[_S_V + j]
            o_a[i, j] = S[_S_A + j]
            q1[j] = S[_S_Q + j]
            v1[j] = S[_S_V + j]
        for f in range(NF):
            o_lam[i, f] = 0.0
            o_gap[i, f] = np.inf
            o_nact[i, f] = 0
            o_gf[i, f, 0] = 0.0
            o_gf[i, f, 1] = 0.0
            o_gf[i, f, 2] = 0.0
        for k in range(m):
            f = fam[k]
            g = b[k] - (A[k, 0] * q1[0] + A[k, 1] * q1[1] + A[k, 2] * q1[2])
            o_lam[i, f] += lam[k]
            for j in range(3):
                o_gf[i, f, j] -= lam[k] * A[k, j]
            if g < o_gap[i, f]:
                o_gap[i, f] = g
            o_mask[i, k] = closed[k]
            if closed[k]:
                o_nact[i, f] += 1
        for f in range(NF):
            o_peak[i, f] = max(fam_peak[f], o_lam[i, f])
            o_imp[i, f] = fam_imp[f]
            if o_gap[i, f] == np.inf:
                o_gap[i, f] = 0.0
        T = _quad(Mm, v1)
        V = _quad(Km, q1)
        o_en[i, 0] = T
        o_en[i, 1] = V
        o_en[i, 2] = S[_S_WL]
        o_en[i, 3] = S[_S_DS]
        o_en[i, 4] = S[_S_IMP]
        o_en[i, 5] = S[_S_WC]
        o_en[i, 6] = T + V - S[_S_E0] - (S[_S_WL] - S[_S_DS] - S[_S_IMP] + S[_S_WC])
        o_nsub[i] = nsub


@njit(cache=True)
def _inv3(G: F64, out: F64) -> None:
    """Inverse of a 3×3 matrix by the adjugate (used for the well-conditioned K_eff)."""
    a, b_, c = G[0, 0], G[0, 1], G[0, 2]
    d, e, f = G[1, 0], G[1, 1], G[1, 2]
    g, h, k = G[2, 0], G[2, 1], G[2, 2]
    A_ = e * k - f * h
    B_ = -(d * k - f * g)
    C_ = d * h - e * g
    det = a * A_ + b_ * B_ + c * C_
    out[0, 0] = A_ / det
    out[1, 0] = B_ / det
    out[2, 0] = C_ / det
    out[0, 1] = -(b_ * k - c * h) / det
    out[1, 1] = (a * k - c * g) / det
    out[2, 1] = -(a * h - b_ * g) / det
    out[0, 2] = (b_ * f - c * e) / det
    out[1, 2] = -(a * f - c * d) / det
    out[2, 2] = (a * e - b_ * d) / det


# --------------------------------------------------------------------------------------------
# the stepping object
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StepResult:
    """State at one sample (SI): ``q = (z_o [m], θx [rad], θy [rad])``, ``qd``, ``qdd`` its rates.

    Per family (order :data:`~orbiter_ros.model.constraints.FAMILIES`): ``contact_force_N`` the
    resultant normal force ``Σλ`` (N, >= 0; with flat seating the split among points is not
    unique, the resultant is), ``contact_wrench`` the generalised force it exerts on the orbiter
    ``(F_z [N], M_x [N m], M_y [N m])`` about ``O_o``, ``peak_force_N`` its largest value over the
    substeps since the previous sample, ``impulse_Ns`` the impact impulse over them, ``min_gap_m``
    the smallest gap, ``active_points`` the number of closed points; ``active_mask`` per point.
    ``energy_J`` cumulative terms, columns :data:`ENERGY_COLUMNS`; ``n_substeps`` the substeps taken.
    """

    t_s: float
    crank_rad: float
    omega_rad_s: float
    q: F64
    qd: F64
    qdd: F64
    contact_force_N: F64
    contact_wrench: F64
    peak_force_N: F64
    impulse_Ns: F64
    min_gap_m: F64
    active_points: NDArray[np.int64]
    active_mask: NDArray[np.bool_]
    energy_J: F64
    n_substeps: int

    def energy(self, name: str) -> float:
        """One energy term by its column name, e.g. ``"impact_loss_J"``."""
        return float(self.energy_J[ENERGY_COLUMNS.index(name)])


@dataclass(frozen=True)
class BatchResult:
    """:class:`StepResult` fields stacked over ``N`` samples (leading axis)."""

    t_s: F64
    crank_rad: F64
    omega_rad_s: F64
    q: F64
    qd: F64
    qdd: F64
    contact_force_N: F64
    contact_wrench: F64
    peak_force_N: F64
    impulse_Ns: F64
    min_gap_m: F64
    active_points: NDArray[np.int64]
    active_mask: NDArray[np.bool_]
    energy_J: F64
    n_substeps: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


class OrbiterSolver:
    """Constrained Newmark integrator of one orbiter design, advanced sample by sample.

    ``scheme``: ``"stabilised"`` (default) or ``"paper"``; ``max_step_s``: hard bound of the
    substep (s; default ``design.solver.max_step_s``); ``step_deg``: nominal substep in crank
    degrees at the current speed (default ``design.solver.step_deg``); ``n_points``: points per
    ring for the thrust, crank-case and hub families (default: the design's); ``constraints``: a
    ready :class:`~orbiter_ros.model.constraints.ConstraintSet` instead of the design's.

    Contract: :meth:`reset` sets time, crank angle and speed (and optionally ``q``, ``qd``);
    :meth:`advance_to` integrates from the current sample to the next with its own substeps
    (``step_deg`` of crank at the larger of the two speeds, never longer than ``max_step_s``; a
    stopped shaft uses ``max_step_s``), loads and speed linear across the interval, the crank
    angle from the integrated speed corrected linearly so that it ends exactly at the sample's
    angle (wrap-around 2π → 0 handled). A repeated time stamp only replaces the loads. Errors
    raise :class:`~orbiter_ros.errors.SolverError` with time and crank angle and leave the state
    as it was after the last good sample.
    """

    def __init__(self, design: Design, scheme: str | None = None, max_step_s: float | None = None,
                 n_points: int | None = None, step_deg: float | None = None,
                 constraints: ConstraintSet | None = None) -> None:
        from dataclasses import replace

        sv = design.solver
        self.scheme = scheme if scheme is not None else sv.scheme
        if self.scheme not in SCHEMES:
            raise SolverError(f"unknown scheme {self.scheme!r}; choose one of {', '.join(SCHEMES)}")
        self.max_step_s = float(max_step_s if max_step_s is not None else sv.max_step_s)
        self.step_deg = float(step_deg if step_deg is not None else sv.step_deg)
        if not (self.max_step_s > 0 and math.isfinite(self.max_step_s)):
            raise SolverError(f"max_step_s must be > 0, got {self.max_step_s!r}")
        if not (self.step_deg > 0 and math.isfinite(self.step_deg)):
            raise SolverError(f"step_deg must be > 0, got {self.step_deg!r}")
        if n_points is not None:
            c = design.contacts
            design = replace(design, contacts=replace(
                c, thrust=replace(c.thrust, points=n_points), crank_case=replace(c.crank_case, points=n_points),
                hub=replace(c.hub, points=n_points)))
        self.design = design
        self.constraints = constraints if constraints is not None else build_constraints(design)
        cs = self.constraints
        self.M = mass_matrix(design)
        self.C = damping_matrix(design)
        self.K = stiffness_matrix(design)
        self._Minv: F64 = np.ascontiguousarray(np.linalg.inv(self.M), dtype=np.float64)
        rbp = design.body.baseplate_radius_m
        self._JM = np.zeros((3, 3))
        dd = np.array([1.0, 1 / rbp, 1 / rbp])
        H = dd[:, None] * self.M * dd[None, :] / self.M[0, 0]
        if not chol_inv_t(H, self._JM):
            raise SolverError("mass matrix is not positive definite")
        mp = design.mass
        ell = float(np.clip(np.max(np.abs(cs.b_m)) if len(cs) else 1e-5, 1e-6, 1e-3))
        gx, gy, gz = design.gravity_m_s2
        self._P = np.array([mp.m_kg, mp.e_cx_m, mp.e_cy_m, mp.e_cz_m, gx, gy, gz, design.wrap.r_o_m,
                            design.wrap.phi_ie_rad, rbp, ell, math.radians(self.step_deg), self.max_step_s,
                            sv.penetration_tol_m, 1.0 if self.scheme == "paper" else 0.0, 1e-3, 1e6])
        self._A0 = np.ascontiguousarray(cs.a0, dtype=np.float64)
        self._kap = np.ascontiguousarray(cs.kappa, dtype=np.float64)
        self._b = np.ascontiguousarray(cs.b_m, dtype=np.float64)
        self._fam = np.ascontiguousarray(cs.family, dtype=np.int64)
        self._S = np.zeros(_S_LEN)
        m = len(cs)
        self._lam = np.zeros(m)
        self._closed = np.zeros(m, dtype=np.bool_)
        self._warm = [np.zeros(m, dtype=np.bool_) for _ in range(3)]
        self._ready = False

    @property
    def n_constraints(self) -> int:
        """Number of constraint rows (points)."""
        return len(self.constraints)

    @property
    def t_s(self) -> float:
        """Current time (s)."""
        return float(self._S[_S_T])

    def reset(self, t_s: float, crank_rad: float, omega_rad_s: float, q: F64 | None = None,
              qd: F64 | None = None) -> None:
        """Start at time ``t_s`` (s), crank angle (rad), shaft speed (rad/s); ``q``/``qd`` default 0.

        The loads at ``t_s`` are taken from the first sample passed to :meth:`advance_to`.
        """
        vals = [t_s, crank_rad, omega_rad_s]
        qq = np.zeros(3) if q is None else np.asarray(q, dtype=float).reshape(3)
        vv = np.zeros(3) if qd is None else np.asarray(qd, dtype=float).reshape(3)
        if not (all(math.isfinite(float(v)) for v in vals) and np.all(np.isfinite(qq)) and np.all(np.isfinite(vv))):
            raise SolverError(f"reset at t = {t_s!r} s, crank = {crank_rad!r} rad: non-finite time, angle, "
                              "speed or state")
        gaps = self.constraints.gaps_m(qq, self.design.wrap.phi_ie_rad - math.pi / 2 - float(crank_rad))
        if gaps.size and gaps.min() < -self.design.solver.penetration_tol_m:
            raise SolverError(f"reset at t = {t_s:g} s, crank = {crank_rad:g} rad: initial q penetrates "
                              f"a contact by {-gaps.min():.3g} m")
        self._S[:] = 0.0
        self._S[_S_T], self._S[_S_TH], self._S[_S_W] = float(t_s), float(crank_rad), float(omega_rad_s)
        self._S[_S_Q:_S_Q + 3] = qq
        self._S[_S_V:_S_V + 3] = vv
        self._lam[:] = 0.0
        self._closed[:] = False
        for w in self._warm:
            w[:] = False
        self._ready = True

    def _run(self, t: F64, th: F64, w: F64, loads: F64) -> BatchResult:
        if not self._ready:
            raise SolverError("call reset(t_s, crank_rad, omega_rad_s) before advancing the solver")
        N = t.shape[0]
        m = self.n_constraints
        o_q, o_v, o_a = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
        o_lam, o_gf, o_gap = np.zeros((N, NF)), np.zeros((N, NF, 3)), np.zeros((N, NF))
        o_nact = np.zeros((N, NF), dtype=np.int64)
        o_peak, o_imp = np.zeros((N, NF)), np.zeros((N, NF))
        o_en = np.zeros((N, len(ENERGY_COLUMNS)))
        o_nsub = np.zeros(N, dtype=np.int64)
        o_mask = np.zeros((N, m), dtype=np.bool_)
        err = np.zeros(2, dtype=np.int64)
        errf = np.zeros(2)
        advance_kernel(self._P, self.M, self.C, self.K, self._Minv, self._JM, self._A0, self._kap, self._b,
                       self._fam, self._S, self._lam, self._closed, self._warm[0], self._warm[1], self._warm[2],
                       t, th, w, loads, o_q, o_v, o_a, o_lam, o_gf, o_gap, o_nact, o_peak, o_imp, o_en, o_nsub,
                       o_mask, err, errf)
        if err[0] != ERR_NONE:
            i = int(err[1])
            e = SolverError(f"sample {i} (t = {t[i]:.9g} s, crank = {th[i]:.6g} rad): {_ERR_TEXT[int(err[0])]} "
                            f"at t = {errf[0]:.9g} s, crank = {errf[1]:.6g} rad")
            e.sample = i  # type: ignore[attr-defined]
            e.t_s = float(errf[0])  # type: ignore[attr-defined]
            e.crank_rad = float(errf[1])  # type: ignore[attr-defined]
            raise e
        return BatchResult(t.copy(), th.copy(), w.copy(), o_q, o_v, o_a, o_lam, o_gf, o_peak, o_imp, o_gap, o_nact,
                           o_mask, o_en, o_nsub)

    def advance_to(self, t_s: float, crank_rad: float, omega_rad_s: float, Fz_N: float, Mx_Nm: float,
                   My_Nm: float) -> StepResult:
        """Integrate to the sample at ``t_s`` (s) with its crank angle (rad), speed (rad/s) and loads
        ``F_z`` (N), ``M_x``, ``M_y`` (N m) about ``O_o`` (the paper's forcing functions)."""
        r = self._run(np.array([float(t_s)]), np.array([float(crank_rad)]), np.array([float(omega_rad_s)]),
                      np.array([[float(Fz_N), float(Mx_Nm), float(My_Nm)]]))
        return StepResult(float(r.t_s[0]), float(r.crank_rad[0]), float(r.omega_rad_s[0]), r.q[0], r.qd[0],
                          r.qdd[0], r.contact_force_N[0], r.contact_wrench[0], r.peak_force_N[0], r.impulse_Ns[0],
                          r.min_gap_m[0], r.active_points[0], r.active_mask[0], r.energy_J[0], int(r.n_substeps[0]))

    def advance_many(self, t_s: F64, crank_rad: F64, omega_rad_s: F64, loads: F64) -> BatchResult:
        """:meth:`advance_to` over ``N`` samples in one compiled call; ``loads`` is ``(N, 3)`` of
        ``(F_z [N], M_x [N m], M_y [N m])``. Bit-identical to ``N`` single calls."""
        t = np.ascontiguousarray(t_s, dtype=np.float64).reshape(-1)
        th = np.ascontiguousarray(crank_rad, dtype=np.float64).reshape(-1)
        w = np.ascontiguousarray(omega_rad_s, dtype=np.float64).reshape(-1)
        L = np.ascontiguousarray(loads, dtype=np.float64).reshape(-1, 3)
        if not (t.shape == th.shape == w.shape and L.shape[0] == t.shape[0]):
            raise SolverError(f"advance_many: t_s {t.shape}, crank_rad {th.shape}, omega_rad_s {w.shape} and "
                              f"loads {L.shape} must have the same number of samples")
        return self._run(t, th, w, L)


def generalized_force_compiled(d: Design, Fz_N: float, Mx_Nm: float, My_Nm: float, psi_rad: float,
                               psi_dot_rad_s: float, psi_ddot_rad_s2: float = 0.0) -> F64:
    """The compiled loop's generalised force (N, N m, N m); equals ``eom.generalized_force``."""
    s = OrbiterSolver.__new__(OrbiterSolver)
    mp = d.mass
    gx, gy, gz = d.gravity_m_s2
    P = np.zeros(17)
    P[[_P_M, _P_ECX, _P_ECY, _P_ECZ, _P_GX, _P_GY, _P_GZ, _P_RO]] = [mp.m_kg, mp.e_cx_m, mp.e_cy_m, mp.e_cz_m,
                                                                       gx, gy, gz, d.wrap.r_o_m]
    del s
    out = np.zeros(3)
    gen_force(P, Fz_N, Mx_Nm, My_Nm, psi_rad, psi_dot_rad_s, psi_ddot_rad_s2, out)
    return out
