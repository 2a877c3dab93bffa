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
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from orbiter_ros.errors import SolverError
from orbiter_ros.model.constraints import FAMILIES, ConstraintSet, build_constraints
from orbiter_ros.model.design import Design
from orbiter_ros.model.eom import damping_matrix, mass_matrix, stiffness_matrix
from orbiter_ros.model.qp import FEAS_TOL, OK, chol_inv_t, chol_inv_t_into, gi_solve3

F64 = NDArray[np.float64]
SCHEMES = ("stabilised", "paper")
PAPER_SCHEME_WARNING = ("the 'paper' scheme (the position-level step as printed, kept for comparison) lets a closed "
                        "contact's velocity alternate +-v and creates energy at impacts: its contact forces and "
                        "motion are not physical (docs/model.md); use the default 'stabilised' scheme for results")
"""Said by ``orbiter simulate`` and ``orbiter replay`` (and in ``summary.json``'s warnings) when a run uses it."""
ENERGY_COLUMNS = ("kinetic_J", "seal_potential_J", "work_loads_J", "seal_dissipation_J", "impact_loss_J",
                  "contact_work_J", "residual_J")
"""Columns of the cumulative energy terms (J); residual = balance error of the discrete identity."""
NF = len(FAMILIES)
SCREEN_MARGIN = 0.05
"""Row screening: a row enters the position QP when its gap at the unconstrained minimiser is below
this fraction of the clearance scale ℓ (or it was closed or active); speed only, never the answer (any row that
ends closed and was left out triggers a re-solve with every row: bit for bit the unscreened states, at any
margin, ``test_screening_exact_at_any_margin``). One caveat: impact location predicts closings among these
candidates only, so a row predicted to close whose gap at the unconstrained minimiser exceeds the margin would
not be located. On the bundled bags the screened and unscreened runs are bit for bit the same."""
STEP_SLACK = 1e-4
"""A substep may be this much (relative) longer than nominal: sample stamps rounded to the ns (1080 Hz:
925 925 or 925 926 ns, 20.0000 nominal 1° steps at 60 Hz) then take 20 substeps, not 21 every other sample."""
SPLIT_MIN = 1e-3
"""Impact location: the shortest split piece, as a fraction of the step (a closing later than ``1 − SPLIT_MIN``
of the step is not split)."""

# parameter vector layout
_P_M, _P_ECX, _P_ECY, _P_ECZ, _P_GX, _P_GY, _P_GZ, _P_RO, _P_PHIE, _P_RBP, _P_ELL = range(11)
_P_STEP, _P_HMAX, _P_PEN, _P_SCHEME, _P_DIV, _P_MAXSUB, _P_SCREEN, _P_MARGIN, _P_LOCATE = range(11, 20)
_P_LEN = 20
# state vector layout (persistent between calls)
_S_T, _S_TH, _S_W = 0, 1, 2
_S_L, _S_Q, _S_V, _S_A, _S_F, _S_GC = 3, 6, 9, 12, 15, 18
_S_WL, _S_DS, _S_IMP, _S_WC, _S_E0, _S_INIT, _S_HAVEL = 21, 22, 23, 24, 25, 26, 27
_S_HC, _S_NFULL, _S_NQP = 28, 29, 30  # cached step h of MT[_MT_KEFF..]; full-set re-solves; position QPs
_S_ERR, _S_ERRI, _S_ERRT, _S_ERRTH = 31, 32, 33, 34  # error code, sample, time (s), crank (rad)
_S_NSTEP, _S_NSPLIT = 35, 36  # substeps taken; of which split at an impact (two steps each)
_S_HC2 = 37  # step h of the second K_eff cache slot (the nominal step, kept across a split)
_S_NFAMQ1 = 38  # screened-out families whose gap bound at the step's answer did not clear the closing threshold
_S_LEN = 39
# matrices MT (k, 3, 3)
_MT_M, _MT_C, _MT_K, _MT_MINV, _MT_JM, _MT_KEFF, _MT_JK, _MT_KINV, _MT_WJ, _MT_WR, _MT_L, _MT_LI, _MT_H = range(13)
_MT_KEFF2, _MT_JK2, _MT_KINV2 = 13, 14, 15  # second cache slot of K_eff, its factor and inverse
_MT_LEN = 16
# constant rows RW (6, m): row k of A(t) is (a00, a01 − κ c_y, a02 + κ c_x); gap b; b / ℓ
_R_A0, _R_A1, _R_A2, _R_KAP, _R_B, _R_BPOS = range(6)
_R_LEN = 6
# float work WF (rows, width): persistent multipliers, row-sized work, backups, 3-vectors
(_F_LAM, _F_A1, _F_A2, _F_G1, _F_BB, _F_MU, _F_LC, _F_LIMP, _F_RC, _F_LAMB, _F_SB, _F_FAM, _F_FSUM,
 _F_VEC) = range(14)
(_V_Q0, _V_V0, _V_A0, _V_F0, _V_GC0, _V_Q1, _V_V1, _V_A1, _V_F1, _V_GC1, _V_FEFF, _V_QS, _V_TMP, _V_TMP2, _V_LC,
 _V_XS, _V_XO, _V_AF, _V_T3, _V_GI) = range(_F_VEC, _F_VEC + 20)
_F_FB = _F_VEC + 20 + 4  # _V_GI: 5 rows of gi_solve work
"""Per family f (columns): the bound of its gaps, rows ``_F_FB + (0..4)``: min b, max |a₀|, max |a₁|, max |a₂|,
max |κ| over its rows (:func:`advance_kernel`'s family screening)."""
_F_LEN = _F_FB + 5
# int work WI (rows, width): constants (family, family starts) and index lists
_I_FAM, _I_FST, _I_CAND, _I_CL, _I_JL, _I_ACT, _I_SUP, _I_SPL, _I_FLG = range(9)
_I_LEN = 9
# bool work WB (rows, width): persistent closed / warm sets, constants, work; per family (columns < NF): a
# warm row of the position QP (persistent), the family skipped by the screening this step (work)
_B_CLOSED, _B_WP, _B_WV, _B_WA, _B_TRUE, _B_WC, _B_EXCL, _B_JUST, _B_CLB, _B_FWARM, _B_FSKIP = range(11)
_B_LEN = 11
# packed per-sample outputs OF (N, _O_LEN)
_O_Q, _O_V, _O_A, _O_LAM, _O_GF, _O_GAP, _O_PEAK, _O_IMP, _O_EN = 0, 3, 6, 9, 9 + NF, 9 + 4 * NF, 9 + 5 * NF, \
    9 + 6 * NF, 9 + 7 * NF
_O_LEN = _O_EN + len(ENERGY_COLUMNS)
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
_NO_NRT: dict[str, Any] = {"_nrt": False}
"""numba's option for a function compiled without NRT reference counting (for code that allocates nothing)."""

@njit(cache=True, inline="always")
def _ix(i: Any) -> Any:
    """``i`` as an unsigned index: numba then emits no negative-index wrap-around code (which also keeps LLVM
    from vectorising such loops into slow gathers)."""
    return np.uint64(i)


@njit(cache=True, inline="always")
def _sx(i: Any) -> Any:
    """``i`` (unsigned) back to a signed integer."""
    return np.int64(i)


@njit(cache=True, inline="always")
def gen_force(P: F64, Fz: float, Mx: float, My: float, s: float, c: float, psid: float, psidd: float,
              out: F64) -> None:
    """Generalised force (eq. 7 RHS, corrected) — same arithmetic as ``eom.generalized_force``; ``s, c`` are
    ``sin ψ, cos ψ`` (the step needs them for the rows too, so they are computed once)."""
    r_o = P[_P_RO]
    ax = r_o * (-psidd * s - psid * psid * c)
    ay = r_o * (psidd * c - psid * psid * s)
    tx = P[_P_GX] - ax
    ty = P[_P_GY] - ay
    tz = P[_P_GZ]
    m = P[_P_M]
    out[0] = m * tz + Fz
    out[1] = m * (P[_P_ECY] * tz - P[_P_ECZ] * ty) + Mx
    out[2] = m * (P[_P_ECZ] * tx - P[_P_ECX] * tz) + My


@njit(cache=True, inline="always")
def _rows(a1: F64, a2: F64, kap: F64, m: int, cx: float, cy: float, A1: F64, A2: F64) -> None:
    """Tilt columns of ``A(t)`` at orbit centre ``(cx, cy)``: ``a1 − κ c_y``, ``a2 + κ c_x``."""
    for k in range(m):
        A1[k] = a1[k] - kap[k] * cy
        A2[k] = a2[k] + kap[k] * cx


@njit(cache=True, inline="always")
def _gaps(a0: F64, b: F64, m: int, A1: F64, A2: F64, q: F64, out: F64) -> None:
    """Gaps ``b − A q`` (m) of every row (columns ``a0, A1, A2``)."""
    q0, q1, q2 = q[0], q[1], q[2]
    for k in range(m):
        out[k] = b[k] - (a0[k] * q0 + A1[k] * q1 + A2[k] * q2)


@njit(cache=True, inline="always")
def _all_rows(a0r: F64, A1: F64, A2: F64, bpos: F64, warm: NDArray[np.bool_], irb: float, m: int, WA: F64, bb: F64,
              wc: NDArray[np.bool_]) -> None:
    """Every row of A(t) into the position QP's scaled rows (``WA``, right-hand sides ``bb``, warm flags ``wc``)."""
    for k in range(m):
        WA[k, 0] = a0r[k]
        WA[k, 1] = A1[k] * irb
        WA[k, 2] = A2[k] * irb
        bb[k] = bpos[k]
        wc[k] = warm[k]


@njit(cache=True, inline="always")
def _mv(Mx: F64, v: F64, out: F64) -> None:
    for i in range(3):
        out[i] = Mx[i, 0] * v[0] + Mx[i, 1] * v[1] + Mx[i, 2] * v[2]


@njit(cache=True, inline="always")
def _quad(Mx: F64, v: F64) -> float:
    s = 0.0
    for i in range(3):
        for j in range(3):
            s += v[i] * Mx[i, j] * v[j]
    return 0.5 * s


@njit(cache=True, inline="always")
def _scaled_metric(G: F64, rbp: float, JH: F64, H: F64, L: F64, Li: F64) -> bool:
    """``JH = L⁻ᵀ`` of the scaled metric ``D G D / G₀₀``, ``D = diag(1, 1/r_bp, 1/r_bp)`` (eq. 18–19)."""
    irb = 1.0 / rbp
    for i in range(3):
        di = 1.0 if i == 0 else irb
        for j in range(3):
            dj = 1.0 if j == 0 else irb
            H[i, j] = di * G[i, j] * dj / G[0, 0]
    return chol_inv_t_into(H, JH, L, Li)


@njit(cache=True, inline="always")
def _finite3(v: F64) -> bool:
    return np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])


@njit(cache=True, inline="always")
def _kkt_set(JH: F64, xs: F64, Ab: F64, bb: F64, nc: int, x: F64, mu: F64, idx: NDArray[np.int64], p: int,
             W: F64) -> int:
    """Closed-form solve of ``min ½|x − xs|²_H s.t. Ab x <= bb`` with the rows ``idx[:p]`` (1–3) active,
    accepted only if it is the KKT point (multipliers >= 0, every row feasible): returns 0 (``x``, ``mu``
    written), −1 (singular), ``1 + c`` (the most negative multiplier is ``idx[c]``'s) or ``4 + j`` (row
    ``j`` the most violated).

    With ``H⁻¹ = JH JHᵀ`` and ``D = JHᵀ A_Wᵀ``: ``μ_W = (DᵀD)⁻¹ (A_W xs − b_W)``, ``x = xs − JH D μ_W``.
    The QP is strictly convex, so an accepted answer is *the* minimiser (to round-off), as from
    :func:`~orbiter_ros.model.qp.gi_solve3`. ``W`` (>= 3×4) is work.
    """
    # D columns (W rows 0..p-1) and residuals r = A_W xs − b_W (W[c, 3])
    for c in range(p):
        j = idx[c]
        a0_, a1_, a2_ = Ab[j, 0], Ab[j, 1], Ab[j, 2]
        for i in range(3):
            W[c, i] = JH[0, i] * a0_ + JH[1, i] * a1_ + JH[2, i] * a2_
        W[c, 3] = a0_ * xs[0] + a1_ * xs[1] + a2_ * xs[2] - bb[j]
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    if p == 1:
        s00 = W[0, 0] * W[0, 0] + W[0, 1] * W[0, 1] + W[0, 2] * W[0, 2]
        if not s00 > 0.0:
            return -1
        m0 = W[0, 3] / s00
    else:
        s00 = W[0, 0] * W[0, 0] + W[0, 1] * W[0, 1] + W[0, 2] * W[0, 2]
        s11 = W[1, 0] * W[1, 0] + W[1, 1] * W[1, 1] + W[1, 2] * W[1, 2]
        s01 = W[0, 0] * W[1, 0] + W[0, 1] * W[1, 1] + W[0, 2] * W[1, 2]
        if p == 2:
            det = s00 * s11 - s01 * s01
            if not det > 1e-8 * s00 * s11:
                return -1
            m0 = (s11 * W[0, 3] - s01 * W[1, 3]) / det
            m1 = (s00 * W[1, 3] - s01 * W[0, 3]) / det
        else:
            s22 = W[2, 0] * W[2, 0] + W[2, 1] * W[2, 1] + W[2, 2] * W[2, 2]
            s02 = W[0, 0] * W[2, 0] + W[0, 1] * W[2, 1] + W[0, 2] * W[2, 2]
            s12 = W[1, 0] * W[2, 0] + W[1, 1] * W[2, 1] + W[1, 2] * W[2, 2]
            c00 = s11 * s22 - s12 * s12
            c01 = s02 * s12 - s01 * s22
            c02 = s01 * s12 - s02 * s11
            det = s00 * c00 + s01 * c01 + s02 * c02
            if not det > 1e-8 * s00 * s11 * s22:
                return -1
            c11 = s00 * s22 - s02 * s02
            c12 = s01 * s02 - s00 * s12
            c22 = s00 * s11 - s01 * s01
            r0, r1, r2 = W[0, 3], W[1, 3], W[2, 3]
            m0 = (c00 * r0 + c01 * r1 + c02 * r2) / det
            m1 = (c01 * r0 + c11 * r1 + c12 * r2) / det
            m2 = (c02 * r0 + c12 * r1 + c22 * r2) / det
    if m0 < 0.0 or m1 < 0.0 or m2 < 0.0:
        if m0 <= m1 and m0 <= m2:
            return 1
        return 2 if m1 <= m2 else 3
    # x = xs − JH (D μ)
    u0 = m0 * W[0, 0]
    u1 = m0 * W[0, 1]
    u2 = m0 * W[0, 2]
    if p > 1:
        u0 += m1 * W[1, 0]
        u1 += m1 * W[1, 1]
        u2 += m1 * W[1, 2]
    if p > 2:
        u0 += m2 * W[2, 0]
        u1 += m2 * W[2, 1]
        u2 += m2 * W[2, 2]
    for i in range(3):
        x[i] = xs[i] - (JH[i, 0] * u0 + JH[i, 1] * u1 + JH[i, 2] * u2)
    # any row infeasible? (a scan without the argmin's dependency chain; the argmin only when so)
    viol = False
    for j in range(nc):
        sk = bb[j] - (Ab[j, 0] * x[0] + Ab[j, 1] * x[1] + Ab[j, 2] * x[2])
        if sk < -FEAS_TOL:
            viol = True
            break
    if viol:
        worst = -FEAS_TOL
        jw = -1
        for j in range(nc):
            sk = bb[j] - (Ab[j, 0] * x[0] + Ab[j, 1] * x[1] + Ab[j, 2] * x[2])
            if sk < worst:
                worst = sk
                jw = j
        return 4 + jw
    for j in range(nc):
        mu[j] = 0.0
    mu[idx[0]] = m0
    if p > 1:
        mu[idx[1]] = m1
    if p > 2:
        mu[idx[2]] = m2
    return 0


@njit(cache=True, inline="always")
def _warm_kkt(JH: F64, xs: F64, Ab: F64, bb: F64, nc: int, warm: NDArray[np.bool_], x: F64, mu: F64,
              idx: NDArray[np.int64], W: F64) -> bool:
    """A few closed-form active-set guesses (:func:`_kkt_set`) before the dual active-set method: the warm set
    (else the rows violated at ``xs``), then, while a guess fails, without its most negative multiplier or
    with the most violated row (at most 3 rows, 4 guesses). Only a verified KKT point is accepted, so the
    answer is the unique minimiser whatever the guesses; False: use
    :func:`~orbiter_ros.model.qp.gi_solve3`. On success ``warm`` is the active set. In persistent contact the
    first guess is nearly always right.
    """
    p = 0
    for j in range(nc):  # branch-free: idx[3] may be overwritten, then p > 3 and no guess is made
        idx[min(p, 3)] = j
        p += warm[j]
    if p > 3:
        return False
    if p == 0:
        for j in range(nc):
            sk = bb[j] - (Ab[j, 0] * xs[0] + Ab[j, 1] * xs[1] + Ab[j, 2] * xs[2])
            if sk < -FEAS_TOL:
                if p == 3:
                    return False
                idx[p] = j
                p += 1
    for _guess in range(4):
        if p == 0:
            return False
        r = _kkt_set(JH, xs, Ab, bb, nc, x, mu, idx, p, W)
        if r == 0:
            for j in range(nc):
                warm[j] = False
            for c in range(p):
                warm[idx[c]] = True
            return True
        if r < 0:
            return False
        if r <= 3:  # drop the row of the most negative multiplier
            for c in range(r - 1, p - 1):
                idx[c] = idx[c + 1]
            p -= 1
        else:  # add the most violated row
            if p == 3:
                return False
            idx[p] = r - 4
            p += 1
    return False


@njit(cache=True, inline="always")
def _project(JH: F64, G00: float, sigma: float, rbp: float, ystar: F64, Ab: F64, bb: F64, nc: int,
             tru: NDArray[np.bool_], warm: NDArray[np.bool_], excl: NDArray[np.bool_], y: F64, lam: F64, mu: F64,
             xs: F64, xo: F64, wJ: F64, wR: F64, V: F64, act: NDArray[np.int64], keep_warm: bool) -> int:
    """Metric projection ``min ½|y − y*|²_G s.t. Ab ŷ <= bb`` in scaled variables ``ŷ`` on ``nc`` compact rows.

    ``JH`` is ``L⁻ᵀ`` of the scaled metric, ``G00`` its scale; ``Ab``/``bb`` the scaled rows (``a·D``,
    ``rhs/σ``); ``warm`` their warm-start flags (updated; kept when the unconstrained point is feasible and
    ``keep_warm``: the velocity and acceleration LCPs of a persistent contact alternate between feasible and
    not from round-off, and the warm set makes the next one a closed-form solve); ``lam`` the multipliers in
    physical units.
    The rest are :func:`~orbiter_ros.model.qp.gi_solve` work arrays (views made once by the caller:
    creating views here would cost two atomic reference-count updates each, per call).
    """
    isig = 1.0 / sigma
    xs[0] = ystar[0] * isig
    xs[1] = ystar[1] * rbp * isig
    xs[2] = ystar[2] * rbp * isig
    # the unconstrained minimiser already feasible (often so for the impact LCP): gi_solve would stop at its
    # first scan with no active row; the same test, in its arithmetic order, and the same outputs, without the call
    feasible = True
    for j in range(nc):
        sk = bb[j]
        for i_ in range(3):
            sk -= Ab[j, i_] * xs[i_]
        if sk < -FEAS_TOL:
            feasible = False
            break
    if feasible:
        st = OK
        for i_ in range(3):
            xo[i_] = xs[i_]
        for j in range(nc):
            mu[j] = 0.0
            if not keep_warm:
                warm[j] = False
    elif _warm_kkt(JH, xs, Ab, bb, nc, warm, xo, mu, act, V):
        st = OK
    else:
        st = gi_solve3(JH, xs, Ab, bb, nc, tru, warm, xo, mu, wJ, wR, V, act, excl)
    y[0] = sigma * xo[0]
    y[1] = sigma * xo[1] / rbp
    y[2] = sigma * xo[2] / rbp
    f = sigma * G00
    for j in range(nc):
        lam[j] = f * mu[j]
    return st


@njit(cache=True)
def _acc_lcp(ell: float, rbp: float, Mm: F64, Cm: F64, Km: F64, Minv: F64, JM: F64, a0r: F64, kap: F64, A1: F64,
             A2: F64, lam: F64, cl: NDArray[np.int64], sup: NDArray[np.int64], rc: F64, bb: F64, WA: F64,
             warm_a: NDArray[np.bool_], wc: NDArray[np.bool_], m: int, ncl: int, cdx: float, cdy: float,
             cddx: float, cddy: float, q: F64, v: F64, F: F64, h: float, acc: F64, gc: F64, tmp3: F64, afree: F64,
             lc: F64, tru: NDArray[np.bool_], excl: NDArray[np.bool_], mu: F64, xs: F64, xo: F64, wJ: F64, wR: F64,
             V: F64, act: NDArray[np.int64]) -> tuple[int, int]:
    """Step (3): acceleration and contact forces from the acceleration-level LCP on the ``ncl`` closed rows
    ``cl``; writes the multipliers ``lam`` (all ``m`` rows) and their support ``sup``.

    Returns ``(status, support size)``.
    """
    irb = 1.0 / rbp
    for i in range(3):
        tmp3[i] = F[i] - (Cm[i, 0] * v[0] + Cm[i, 1] * v[1] + Cm[i, 2] * v[2]) \
            - (Km[i, 0] * q[0] + Km[i, 1] * q[1] + Km[i, 2] * q[2])
    _mv(Minv, tmp3, afree)
    tol_v = 1e-9 * ell / h
    for k in range(m):
        lam[k] = 0.0
    nu = 0
    for j in range(ncl):
        k = cl[j]
        ad1 = -kap[k] * cdy
        ad2 = kap[k] * cdx
        rate = -(0.0 * q[0] + ad1 * q[1] + ad2 * q[2]) - (a0r[k] * v[0] + A1[k] * v[1] + A2[k] * v[2])
        if rate <= tol_v:
            add1 = -kap[k] * cddy
            add2 = kap[k] * cddx
            rc[nu] = -(0.0 * q[0] + add1 * q[1] + add2 * q[2]) - 2.0 * (0.0 * v[0] + ad1 * v[1] + ad2 * v[2])
            sup[nu] = k
            nu += 1
    st = 0
    if nu > 0:
        sigma = ell / (h * h)
        isig = 1.0 / sigma
        for j in range(nu):
            k = sup[j]
            WA[j, 0] = a0r[k]
            WA[j, 1] = A1[k] * irb
            WA[j, 2] = A2[k] * irb
            bb[j] = rc[j] * isig
            wc[j] = warm_a[k]
        st = _project(JM, Mm[0, 0], sigma, rbp, afree, WA, bb, nu, tru, wc, excl, acc, lc, mu, xs, xo, wJ, wR, V,
                      act, True)
        for k in range(m):
            warm_a[k] = False
        for j in range(nu):
            k = sup[j]
            lam[k] = lc[j]
            warm_a[k] = wc[j]
    else:
        for i in range(3):
            acc[i] = afree[i]
    for i in range(3):
        gc[i] = 0.0
    for j in range(nu):
        k = sup[j]
        lk = lam[k]
        gc[0] += lk * a0r[k]
        gc[1] += lk * A1[k]
        gc[2] += lk * A2[k]
    return st, nu


@njit(cache=True, nogil=True, **_NO_NRT)
def advance_kernel(P: F64, MT: F64, RW: F64, S: F64, WF: F64, WA: F64, WI: NDArray[np.int64],
                   WB: NDArray[np.bool_], X: F64, OF: F64, OM: NDArray[np.bool_], ON: NDArray[np.int64]) -> None:
    """Advance the state through the samples ``X`` (N×6: t, crank, speed, F_z, M_x, M_y); see :class:`OrbiterSolver`.

    ``P`` parameters, ``MT`` matrices (M, C, K, M⁻¹, mass-metric factor, the cache of ``K_eff`` for the
    current step ``h``, work), ``RW`` constant rows, ``S`` state; ``WF``/``WA``/``WI``/``WB`` preallocated
    work (also holding the persistent multipliers, closed and warm-start sets); per-sample outputs in
    ``OF`` (packed floats, layout ``_O_*``), ``OM`` (closed mask), ``ON`` (closed points per family,
    substeps). Allocates nothing, so it is compiled without NRT reference counting (``_nrt=False``): numba
    would otherwise wrap every array use of the inlined helpers in atomic incref/decref calls, ~27 % of the
    step's time on the bundled bag. Errors: ``S[_S_ERR]`` and the state restored to the last good sample.

    Rows screening (``P[_P_SCREEN]``): the position QP sees only the rows whose gap at the
    unconstrained minimiser is below ``P[_P_MARGIN]`` plus the previously closed and warm rows; the
    step is re-solved with every row if any other row ends closed (so the answer is the unscreened one).
    """
    m = RW.shape[1]
    paper = P[_P_SCHEME] == 1.0
    screen = P[_P_SCREEN] != 0.0
    rbp = P[_P_RBP]
    irb = 1.0 / rbp
    ell = P[_P_ELL]
    r_o = P[_P_RO]
    pen = P[_P_PEN]
    thr_c = 1e-9 * ell
    isig_p = 1.0 / ell
    margin = P[_P_MARGIN]
    Mm = MT[_MT_M]
    Cm = MT[_MT_C]
    Km = MT[_MT_K]
    Keff = MT[_MT_KEFF]
    Hm = MT[_MT_H]
    Lm = MT[_MT_L]
    Lim = MT[_MT_LI]
    Kinv = MT[_MT_KINV]
    Keff2 = MT[_MT_KEFF2]
    JK2 = MT[_MT_JK2]
    Kinv2 = MT[_MT_KINV2]
    flg = WI[_I_FLG]
    fb_b = WF[_F_FB]
    fb_0 = WF[_F_FB + 1]
    fb_1 = WF[_F_FB + 2]
    fb_2 = WF[_F_FB + 3]
    fb_k = WF[_F_FB + 4]
    fwarm = WB[_B_FWARM]
    fskip = WB[_B_FSKIP]
    tol_b = 1e-9 * ell  # a family's bound must clear a threshold by this (round-off of the rows' own gaps)
    a0r = RW[_R_A0]
    bpos = RW[_R_BPOS]
    kap = RW[_R_KAP]
    fam = WI[_I_FAM]
    fst = WI[_I_FST]
    cst = WI[_I_FST, NF + 1:2 * NF + 2]  # the candidates of family f: cand[cst[f]:cst[f + 1]]
    cand = WI[_I_CAND]
    cl = WI[_I_CL]
    jl = WI[_I_JL]
    sup = WI[_I_SUP]
    spl = WI[_I_SPL]
    act = WI[_I_ACT, :4]
    lam = WF[_F_LAM]
    A1 = WF[_F_A1]
    A2 = WF[_F_A2]
    g1 = WF[_F_G1]
    bb = WF[_F_BB]
    lc = WF[_F_LC]
    limp = WF[_F_LIMP]
    rc = WF[_F_RC]
    lam_b = WF[_F_LAMB]
    backup = WF[_F_SB]
    fam_peak = WF[_F_FAM, :NF]
    fam_imp = WF[_F_FAM, NF:2 * NF]
    fam_sum = WF[_F_FSUM, :NF]
    q0 = WF[_V_Q0, :3]
    v0 = WF[_V_V0, :3]
    a0 = WF[_V_A0, :3]
    F0 = WF[_V_F0, :3]
    gc0 = WF[_V_GC0, :3]
    q1 = WF[_V_Q1, :3]
    v1 = WF[_V_V1, :3]
    a1 = WF[_V_A1, :3]
    F1 = WF[_V_F1, :3]
    gc1 = WF[_V_GC1, :3]
    feff = WF[_V_FEFF, :3]
    qstar = WF[_V_QS, :3]
    tmp = WF[_V_TMP, :3]
    tmp2 = WF[_V_TMP2, :3]
    closed = WB[_B_CLOSED]
    warm_p = WB[_B_WP]
    warm_v = WB[_B_WV]
    wc = WB[_B_WC]
    just = WB[_B_JUST]
    closed_b = WB[_B_CLB]
    warm_a = WB[_B_WA]
    tru = WB[_B_TRUE]
    excl = WB[_B_EXCL]
    a1r = RW[_R_A1]
    a2r = RW[_R_A2]
    b_r = RW[_R_B]
    Minv = MT[_MT_MINV]
    JM = MT[_MT_JM]
    JK = MT[_MT_JK]
    wJ = MT[_MT_WJ]
    wR = MT[_MT_WR]
    mu = WF[_F_MU]
    xs = WF[_V_XS, :3]
    xo = WF[_V_XO, :3]
    GV = WF[_V_GI:_V_GI + 5, :4]
    tmp3 = WF[_V_T3, :3]
    afree = WF[_V_AF, :3]
    N = X.shape[0]
    S[_S_ERR] = ERR_NONE
    # the closed list cl[:ncl] (kept equal to the closed flags from here on)
    ncl = 0
    for k in range(m):
        if closed[k]:
            cl[ncl] = k
            ncl += 1
    for i in range(N):
        for j in range(_S_LEN):
            backup[j] = S[j]
        for k in range(m):
            lam_b[k] = lam[k]
            closed_b[k] = closed[k]
        code = ERR_NONE
        t1 = X[i, 0]
        th1 = X[i, 1]
        w1 = X[i, 2]
        L1x, L1y, L1z = X[i, 3], X[i, 4], X[i, 5]
        if not (np.isfinite(t1) and np.isfinite(th1) and np.isfinite(w1) and np.isfinite(L1x)
                and np.isfinite(L1y) and np.isfinite(L1z)):
            code = ERR_NONFINITE
        t0 = S[_S_T]
        th0 = S[_S_TH]
        w0 = S[_S_W]
        dt = t1 - t0
        if code == ERR_NONE and dt < 0.0:
            code = ERR_BACKWARDS
        if code == ERR_NONE and S[_S_HAVEL] == 0.0:
            S[_S_L], S[_S_L + 1], S[_S_L + 2] = L1x, L1y, L1z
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
                S[_S_L], S[_S_L + 1], S[_S_L + 2] = L1x, L1y, L1z
                S[_S_TH] = th1
                S[_S_W] = w1
                th0 = th1
                w0 = w1
            psi = P[_P_PHIE] - 0.5 * np.pi - th0
            sn, cs = np.sin(psi), np.cos(psi)
            gen_force(P, S[_S_L], S[_S_L + 1], S[_S_L + 2], sn, cs, -w0, 0.0, F0)
            cx, cy = r_o * cs, r_o * sn
            cdx, cdy = r_o * w0 * sn, -r_o * w0 * cs
            cddx, cddy = -r_o * w0 * w0 * cs, -r_o * w0 * w0 * sn
            _rows(a1r, a2r, kap, m, cx, cy, A1, A2)
            for j in range(3):
                q0[j] = S[_S_Q + j]
                v0[j] = S[_S_V + j]
            hnom = P[_P_HMAX]
            if w0 != 0.0:
                hnom = min(hnom, P[_P_STEP] / abs(w0))
            _gaps(a0r, b_r, m, A1, A2, q0, g1)
            for k in range(m):
                if g1[k] < -pen:
                    code = ERR_PENETRATION
                closed[k] = g1[k] <= thr_c
            ncl = 0
            for k in range(m):
                if closed[k]:
                    cl[ncl] = k
                    ncl += 1
            if code == ERR_NONE:
                st, _ = _acc_lcp(ell, rbp, Mm, Cm, Km, Minv, JM, a0r, kap, A1, A2, lam, cl, sup, rc, bb, WA, warm_a,
                                 wc, m, ncl, cdx, cdy, cddx, cddy, q0, v0, F0, hnom, a0, gc0, tmp3, afree, lc, tru,
                                 excl, mu, xs, xo, wJ, wR, GV, act)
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
            nsub = int(np.ceil(dt / hnom * (1.0 - STEP_SLACK)))
            if nsub < 1:
                nsub = 1
            if nsub > P[_P_MAXSUB]:
                code = ERR_GAP
                nsub = 0
            h = dt / max(nsub, 1)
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
            # impact location (stabilised scheme): a step in which a contact closes is re-taken as two steps
            # that meet at the closing time (the gap interpolated linearly between the start of the step and
            # the unconstrained minimiser), with the plastic impact applied there (mode 1: up to the impact,
            # mode 2: the rest of the step); a closing at the end of a step is not split.
            locate = P[_P_LOCATE] != 0.0 and not paper
            psi_a = P[_P_PHIE] - 0.5 * np.pi - th0
            sna = np.sin(psi_a)
            csa = np.cos(psi_a)
            wa = w0
            js = 1
            mode = 0
            tau_a = 0.0
            tau_t = 0.0
            frac = 0.0
            nspl = 0
            while js <= nsub:
                if code != ERR_NONE:
                    break
                if mode == 0:
                    tau = dt if js == nsub else js * h
                    hc = h
                elif mode == 1:
                    hc = frac * h
                    tau = tau_a + hc
                else:
                    hc = h - frac * h
                    tau = tau_t
                # K_eff = 4/h² M + 2/h C + K, its scaled factor and inverse: cached while the step is unchanged
                # (two slots: a split's pieces do not evict the nominal step's)
                if S[_S_HC] != hc:
                    if S[_S_HC2] == hc:  # swap the slots
                        for r_ in range(3):
                            for c_ in range(3):
                                t_ = Keff[r_, c_]
                                Keff[r_, c_] = Keff2[r_, c_]
                                Keff2[r_, c_] = t_
                                t_ = JK[r_, c_]
                                JK[r_, c_] = JK2[r_, c_]
                                JK2[r_, c_] = t_
                                t_ = Kinv[r_, c_]
                                Kinv[r_, c_] = Kinv2[r_, c_]
                                Kinv2[r_, c_] = t_
                        S[_S_HC2] = S[_S_HC]
                        S[_S_HC] = hc
                    else:
                        if S[_S_HC] != 0.0 and mode == 1:  # keep the nominal step's in the second slot
                            for r_ in range(3):
                                for c_ in range(3):
                                    Keff2[r_, c_] = Keff[r_, c_]
                                    JK2[r_, c_] = JK[r_, c_]
                                    Kinv2[r_, c_] = Kinv[r_, c_]
                            S[_S_HC2] = S[_S_HC]
                        for r_ in range(3):
                            for c_ in range(3):
                                Keff[r_, c_] = 4.0 / (hc * hc) * Mm[r_, c_] + 2.0 / hc * Cm[r_, c_] + Km[r_, c_]
                        if _scaled_metric(Keff, rbp, JK, Hm, Lm, Lim):
                            _inv3(Keff, Kinv)
                            S[_S_HC] = hc
                        else:
                            S[_S_HC] = 0.0
                            code = ERR_QP
                            break
                G00 = Keff[0, 0]
                c4 = 4.0 / (hc * hc)
                c2 = 2.0 / hc
                th = th0 + w0 * tau + 0.5 * alpha * tau * tau + dth * tau / dt
                w = w0 + alpha * tau
                fr = tau / dt
                Lcx = L0x + (L1x - L0x) * fr
                Lcy = L0y + (L1y - L0y) * fr
                Lcz = L0z + (L1z - L0z) * fr
                fail_t = t0 + tau
                fail_th = th
                psi = P[_P_PHIE] - 0.5 * np.pi - th
                psid = -w
                psidd = -alpha
                sn, cs = np.sin(psi), np.cos(psi)
                gen_force(P, Lcx, Lcy, Lcz, sn, cs, psid, psidd, F1)
                cx = r_o * cs
                cy = r_o * sn
                # --- position QP (eq. 17 as a QP)
                for r_ in range(3):
                    tmp[r_] = c4 * (q0[r_] + hc * v0[r_]) + a0[r_]
                    tmp2[r_] = c2 * q0[r_] + v0[r_]
                for r_ in range(3):
                    feff[r_] = F1[r_] + Mm[r_, 0] * tmp[0] + Mm[r_, 1] * tmp[1] + Mm[r_, 2] * tmp[2] \
                        + Cm[r_, 0] * tmp2[0] + Cm[r_, 1] * tmp2[1] + Cm[r_, 2] * tmp2[2]
                _mv(Kinv, feff, qstar)  # unconstrained minimiser q* = K_eff⁻¹ f_eff
                nc = 0
                if screen:
                    # gaps at q* of every row: b − a·q + κ (c_y q₁ − c_x q₂) (the rows of A(t) unfolded: a
                    # branch-free loop the compiler vectorises), then the candidates and their rows of A(t). A
                    # family with no closed or warm row whose gap bound (min b − Σ max|a_i| |q_i| − max|κ| |e|)
                    # clears the margin has no candidate: its rows are skipped (on the bundled bags the crank
                    # case, hub and flank families, 52 of the 100 rows, nearly always)
                    qs0, qs1, qs2 = qstar[0], qstar[1], qstar[2]
                    e_s = cy * qs1 - cx * qs2
                    aq0, aq1, aq2, aqe = abs(qs0), abs(qs1), abs(qs2), abs(e_s)
                    for f in range(NF):  # families with a closed or warm row
                        fskip[f] = fwarm[f]
                    for j in range(ncl):
                        fskip[_ix(fam[_ix(cl[j])])] = True
                    ncu = _ix(0)  # branch-free compaction (the branchy form mispredicts: 14 % of the step)
                    for f in range(NF):  # family by family (rows are in family order)
                        cst[f] = ncu
                        if not fskip[f] and fb_b[f] - (fb_0[f] * aq0 + fb_1[f] * aq1 + fb_2[f] * aq2
                                                       + fb_k[f] * aqe) > margin + tol_b:
                            fskip[f] = True
                            continue
                        fskip[f] = False
                        for k in range(_ix(fst[f]), _ix(fst[f + 1])):
                            gk = b_r[k] - (a0r[k] * qs0 + a1r[k] * qs1 + a2r[k] * qs2) + kap[k] * e_s
                            flg[k] = (gk < margin) | closed[k] | warm_p[k]
                        for k in range(_ix(fst[f]), _ix(fst[f + 1])):
                            cand[ncu] = k
                            ncu += _ix(flg[k])
                    cst[NF] = ncu
                    nc = _sx(ncu)
                else:
                    _rows(a1r, a2r, kap, m, cx, cy, A1, A2)
                    for k in range(m):
                        cand[k] = k
                    for f in range(NF + 1):
                        cst[f] = fst[f]
                    nc = m
                full = nc == m
                if mode == 0 and locate:
                    # rows predicted to close in this step, and when: the gap's Taylor expansion at the start
                    cxa = r_o * csa
                    cya = r_o * sna
                    cdxa = r_o * wa * sna
                    cdya = -r_o * wa * csa
                    cddxa = r_o * (alpha * sna - wa * wa * csa)
                    cddya = r_o * (-alpha * csa - wa * wa * sna)
                    frac = 2.0
                    nspl = 0
                    # families with a closed point (their closings are hand-overs): fam_sum as work, from the
                    # closed list
                    for f in range(NF):
                        fam_sum[f] = 0.0
                    for j in range(ncl):
                        fam_sum[_ix(fam[_ix(cl[j])])] = 1.0
                    for f in range(NF):
                        if fam_sum[f] != 0.0:
                            continue
                        for j in range(_ix(cst[f]), _ix(cst[f + 1])):  # (none of them closed)
                            k = _ix(cand[j])
                            # gap, its rate and curvature at the start of the step (rows at the start, the
                            # constrained acceleration a0: the other contacts' forces included)
                            A1a = a1r[k] - kap[k] * cya
                            A2a = a2r[k] + kap[k] * cxa
                            g0k = b_r[k] - (a0r[k] * q0[0] + A1a * q0[1] + A2a * q0[2])
                            gd = -(a0r[k] * v0[0] + A1a * v0[1] + A2a * v0[2]) \
                                - kap[k] * (-cdya * q0[1] + cdxa * q0[2])
                            gdd = -(a0r[k] * a0[0] + A1a * a0[1] + A2a * a0[2]) \
                                - 2.0 * kap[k] * (-cdya * v0[1] + cdxa * v0[2]) \
                                - kap[k] * (-cddya * q0[1] + cddxa * q0[2])
                            disc = gd * gd - 2.0 * gdd * g0k
                            # an approaching impact of a family none of whose points is closed: not the hand-over
                            # of a contact between neighbouring points of a family already in contact
                            if g0k > 0.0 and gd < 0.0 and disc >= 0.0 and g0k + hc * (gd + 0.5 * hc * gdd) < 0.0:
                                # first zero of g0 + ġ τ + ½ g̈ τ² (stable form)
                                fk = 2.0 * g0k / (-gd + np.sqrt(disc)) / hc
                                spl[nspl] = k
                                rc[nspl] = fk
                                nspl += 1
                                if fk < frac:
                                    frac = fk
                    if frac < 1.0 - SPLIT_MIN:
                        # the impact rows: the first to close (ties within round-off)
                        ns = 0
                        for jj in range(nspl):
                            if rc[jj] <= frac * (1.0 + 1e-9):
                                spl[ns] = spl[jj]
                                ns += 1
                        nspl = ns
                        frac = max(frac, SPLIT_MIN)
                        S[_S_NSPLIT] += 1.0
                        mode = 1
                        tau_t = tau
                        continue
                # the candidates' rows of A(t) (A1, A2: used after the QP too) and their scaled copies for the QP
                if screen:
                    for j in range(nc):
                        k = _ix(cand[j])
                        A1k = a1r[k] - kap[k] * cy
                        A2k = a2r[k] + kap[k] * cx
                        A1[k] = A1k
                        A2[k] = A2k
                        WA[j, 0] = a0r[k]
                        WA[j, 1] = A1k * irb
                        WA[j, 2] = A2k * irb
                        bb[j] = bpos[k]
                        wc[j] = warm_p[k]
                else:
                    _all_rows(a0r, A1, A2, bpos, warm_p, irb, m, WA, bb, wc)
                n_lt = 0
                for _attempt in range(2):
                    S[_S_NQP] += 1.0
                    if nc == 0:  # no row near contact: q* with the QP's scaling round trip (same bits)
                        q1[0] = ell * (qstar[0] * isig_p)
                        q1[1] = ell * (qstar[1] * rbp * isig_p) / rbp
                        q1[2] = ell * (qstar[2] * rbp * isig_p) / rbp
                        st = 0
                    else:
                        st = _project(JK, G00, ell, rbp, qstar, WA, bb, nc, tru, wc, excl, q1, lc, mu, xs, xo, wJ,
                                      wR, GV, act, False)
                    if st != 0:
                        code = ERR_QP
                        break
                    # gaps at q1 (as at q*), with the closed and penetrating counts in the same pass; a skipped
                    # family only if its bound at q1 does not clear the closing threshold (its rows are not
                    # candidates: flg is not set for them)
                    n_out = 0
                    n_lt = 0
                    qa, qb, qc = q1[0], q1[1], q1[2]
                    e_1 = cy * qb - cx * qc
                    if full:
                        for k in range(m):
                            gk = b_r[k] - (a0r[k] * qa + a1r[k] * qb + a2r[k] * qc) + kap[k] * e_1
                            g1[k] = gk
                            n_lt += gk < -pen
                        break
                    aq0, aq1, aq2, aqe = abs(qa), abs(qb), abs(qc), abs(e_1)
                    for f in range(NF):
                        if fskip[f]:
                            if fb_b[f] - (fb_0[f] * aq0 + fb_1[f] * aq1 + fb_2[f] * aq2 + fb_k[f] * aqe) \
                                    > thr_c + tol_b:
                                continue
                            S[_S_NFAMQ1] += 1.0
                            for k in range(_ix(fst[f]), _ix(fst[f + 1])):
                                gk = b_r[k] - (a0r[k] * qa + a1r[k] * qb + a2r[k] * qc) + kap[k] * e_1
                                g1[k] = gk
                                n_out += gk <= thr_c
                                n_lt += gk < -pen
                        else:
                            for k in range(_ix(fst[f]), _ix(fst[f + 1])):
                                gk = b_r[k] - (a0r[k] * qa + a1r[k] * qb + a2r[k] * qc) + kap[k] * e_1
                                g1[k] = gk
                                n_out += (gk <= thr_c) & (flg[k] == 0)  # closed, not a candidate
                                n_lt += gk < -pen
                    # exactness check: every row that ends closed must have been in the QP
                    if n_out == 0:
                        break
                    for k in range(m):
                        cand[k] = k
                    nc = m
                    full = True
                    _rows(a1r, a2r, kap, m, cx, cy, A1, A2)
                    _all_rows(a0r, A1, A2, bpos, warm_p, irb, m, WA, bb, wc)
                    S[_S_NFULL] += 1.0
                if code != ERR_NONE:
                    break
                if n_lt > 0:
                    code = ERR_PENETRATION
                    break
                for r_ in range(3):
                    v1[r_] = c2 * (q1[r_] - q0[r_]) - v0[r_]
                    a1[r_] = c4 * (q1[r_] - q0[r_] - hc * v0[r_]) - a0[r_]
                # one pass over the candidates: the new warm set (every previously warm row is a candidate:
                # screening keeps them, else all rows), the contact force, the closed / just-closed flags and the
                # closed list (every closed row is a candidate, or the set is full)
                gc_0 = 0.0
                gc_1 = 0.0
                gc_2 = 0.0
                ncl = 0
                n_just = 0
                for f in range(NF):
                    fwarm[f] = False
                for j in range(nc):
                    k = _ix(cand[j])
                    warm_p[k] = wc[j]
                    fwarm[_ix(fam[k])] |= wc[j]
                    lp = lc[j]
                    if lp != 0.0:
                        gc_0 += lp * a0r[k]
                        gc_1 += lp * A1[k]
                        gc_2 += lp * A2[k]
                    c_now = g1[k] <= thr_c
                    jk = c_now and not closed[k]
                    just[k] = jk
                    closed[k] = c_now
                    if c_now:
                        cl[ncl] = k
                        ncl += 1
                        n_just += jk
                gc1[0] = gc_0
                gc1[1] = gc_1
                gc1[2] = gc_2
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
                if mode == 1:  # the located impact: its rows close now (their gap is zero to O(h³))
                    for jj in range(nspl):
                        k = _ix(spl[jj])
                        if not closed[k] and g1[k] <= 1e-3 * ell:
                            closed[k] = True
                            just[k] = True
                            cl[ncl] = k
                            ncl += 1
                            n_just += 1
                if paper:
                    for k in range(m):
                        lam[k] = 0.0
                    nsup = 0
                    for j in range(nc):
                        if lc[j] != 0.0:
                            lam[cand[j]] = lc[j]
                            sup[nsup] = cand[j]
                            nsup += 1
                else:
                    cdx, cdy = -r_o * psid * sn, r_o * psid * cs
                    cddx = r_o * (-psidd * sn - psid * psid * cs)
                    cddy = r_o * (psidd * cs - psid * psid * sn)
                    T_before = _quad(Mm, v1)
                    # gap rates at zero velocity of the closed rows
                    nj = 0
                    for j in range(ncl):
                        k = _ix(cl[j])
                        limp[k] = 0.0
                        rc[j] = -(0.0 * q1[0] + (-kap[k] * cdy) * q1[1] + (kap[k] * cdx) * q1[2])
                        if just[k]:
                            jl[nj] = j
                            nj += 1
                    sig_v = ell / hc
                    isig_v = 1.0 / sig_v
                    # (1) just-closed contacts: zero gap rate (two-sided), mass metric
                    if n_just > 0:
                        for jj in range(nj):
                            j = jl[jj]
                            k = _ix(cl[j])
                            WA[jj, 0] = a0r[k]
                            WA[jj, 1] = A1[k] * irb
                            WA[jj, 2] = A2[k] * irb
                            WA[nj + jj, 0] = -a0r[k]
                            WA[nj + jj, 1] = -A1[k] * irb
                            WA[nj + jj, 2] = -A2[k] * irb
                            bb[jj] = rc[j] * isig_v
                            bb[nj + jj] = -rc[j] * isig_v
                            wc[jj] = False
                            wc[nj + jj] = False
                        for c_ in range(3):
                            tmp[c_] = v1[c_]
                        st = _project(JM, Mm[0, 0], sig_v, rbp, tmp, WA, bb, 2 * nj, tru, wc, excl, v1, lc, mu, xs,
                                      xo, wJ, wR, GV, act, False)
                        if st != 0:
                            code = ERR_QP
                            break
                        for jj in range(nj):
                            k = _ix(cl[jl[jj]])
                            limp[k] += lc[jj] - lc[nj + jj]
                    # (2) plastic impact LCP on all closed contacts
                    if ncl > 0:
                        for j in range(ncl):
                            k = _ix(cl[j])
                            WA[j, 0] = a0r[k]
                            WA[j, 1] = A1[k] * irb
                            WA[j, 2] = A2[k] * irb
                            bb[j] = rc[j] * isig_v
                            wc[j] = warm_v[k]
                        for c_ in range(3):
                            tmp[c_] = v1[c_]
                        st = _project(JM, Mm[0, 0], sig_v, rbp, tmp, WA, bb, ncl, tru, wc, excl, v1, lc, mu, xs, xo,
                                      wJ, wR, GV, act, True)
                        if st != 0:
                            code = ERR_QP
                            break
                        for k in range(m):
                            warm_v[k] = False
                        for j in range(ncl):
                            k = _ix(cl[j])
                            limp[k] += lc[j]
                            warm_v[k] = wc[j]
                    S[_S_IMP] += T_before - _quad(Mm, v1)
                    for j in range(ncl):
                        k = _ix(cl[j])
                        fam_imp[_ix(fam[k])] += limp[k]
                    # (3) acceleration-level LCP
                    # _acc_lcp's body, written out (a call with its ~45 exploded array arguments cost about as
                    # much as the work; numba's IR inliner refuses it): same arithmetic, same order; kept equal
                    # to the function by test_step_acceleration_lcp_equals_the_function
                    for r_ in range(3):
                        tmp3[r_] = F1[r_] - (Cm[r_, 0] * v1[0] + Cm[r_, 1] * v1[1] + Cm[r_, 2] * v1[2]) \
                            - (Km[r_, 0] * q1[0] + Km[r_, 1] * q1[1] + Km[r_, 2] * q1[2])
                    _mv(Minv, tmp3, afree)
                    tol_v = 1e-9 * ell / hc
                    for k in range(m):
                        lam[k] = 0.0
                    nsup = 0
                    for j in range(ncl):
                        k = _ix(cl[j])
                        ad1 = -kap[k] * cdy
                        ad2 = kap[k] * cdx
                        rate = -(0.0 * q1[0] + ad1 * q1[1] + ad2 * q1[2]) \
                            - (a0r[k] * v1[0] + A1[k] * v1[1] + A2[k] * v1[2])
                        if rate <= tol_v:
                            add1 = -kap[k] * cddy
                            add2 = kap[k] * cddx
                            rc[nsup] = -(0.0 * q1[0] + add1 * q1[1] + add2 * q1[2]) \
                                - 2.0 * (0.0 * v1[0] + ad1 * v1[1] + ad2 * v1[2])
                            sup[nsup] = k
                            nsup += 1
                    st = 0
                    if nsup > 0:
                        sig_a = ell / (hc * hc)
                        isig_a = 1.0 / sig_a
                        for j in range(nsup):
                            k = _ix(sup[j])
                            WA[j, 0] = a0r[k]
                            WA[j, 1] = A1[k] * irb
                            WA[j, 2] = A2[k] * irb
                            bb[j] = rc[j] * isig_a
                            wc[j] = warm_a[k]
                        st = _project(JM, Mm[0, 0], sig_a, rbp, afree, WA, bb, nsup, tru, wc, excl, a1, lc, mu, xs,
                                      xo, wJ, wR, GV, act, True)
                        for k in range(m):
                            warm_a[k] = False
                        for j in range(nsup):
                            k = _ix(sup[j])
                            lam[k] = lc[j]
                            warm_a[k] = wc[j]
                    else:
                        for r_ in range(3):
                            a1[r_] = afree[r_]
                    gc1[0] = 0.0
                    gc1[1] = 0.0
                    gc1[2] = 0.0
                    for j in range(nsup):
                        k = _ix(sup[j])
                        lk = lam[k]
                        gc1[0] += lk * a0r[k]
                        gc1[1] += lk * A1[k]
                        gc1[2] += lk * A2[k]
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
                for j in range(nsup):
                    k = _ix(sup[j])
                    fam_sum[_ix(fam[k])] += lam[k]
                for f in range(NF):
                    if fam_sum[f] > fam_peak[f]:
                        fam_peak[f] = fam_sum[f]
                for r_ in range(3):
                    q0[r_] = q1[r_]
                    v0[r_] = v1[r_]
                    a0[r_] = a1[r_]
                    F0[r_] = F1[r_]
                    gc0[r_] = gc1[r_]
                tau_a = tau
                sna = sn
                csa = cs
                wa = w
                if mode == 1:
                    mode = 2
                else:
                    mode = 0
                    js += 1
            if code == ERR_NONE:
                S[_S_NSTEP] += nsub
                S[_S_T] = t1
                S[_S_TH] = th1
                S[_S_W] = w1
                S[_S_L], S[_S_L + 1], S[_S_L + 2] = L1x, L1y, L1z
                for j in range(3):
                    S[_S_Q + j] = q0[j]
                    S[_S_V + j] = v0[j]
                    S[_S_A + j] = a0[j]
                    S[_S_F + j] = F0[j]
                    S[_S_GC + j] = gc0[j]
        if code != ERR_NONE:
            for j in range(_S_LEN):
                S[j] = backup[j]
            for k in range(m):
                lam[k] = lam_b[k]
                closed[k] = closed_b[k]
            S[_S_HC] = 0.0  # the K_eff cache may hold another step
            S[_S_HC2] = 0.0
            S[_S_ERR] = code
            S[_S_ERRI] = i
            S[_S_ERRT] = fail_t
            S[_S_ERRTH] = fail_th
            return
        # ---- outputs at the sample (rows of A(t) and gaps as _rows / _gaps, fused into the family pass)
        psi = P[_P_PHIE] - 0.5 * np.pi - S[_S_TH]
        cxo = r_o * np.cos(psi)
        cyo = r_o * np.sin(psi)
        for j in range(3):
            OF[i, _O_Q + j] = S[_S_Q + j]
            OF[i, _O_V + j] = S[_S_V + j]
            OF[i, _O_A + j] = S[_S_A + j]
            q1[j] = S[_S_Q + j]
            v1[j] = S[_S_V + j]
        qa, qb, qc = q1[0], q1[1], q1[2]
        for f in range(NF):  # rows are in family order: the ranges fst cover every row once
            s_l = 0.0
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            gmin = np.inf
            na = 0
            for k in range(_ix(fst[f]), _ix(fst[f + 1])):  # unsigned: no wrap-around code
                A1k = a1r[k] - kap[k] * cyo
                A2k = a2r[k] + kap[k] * cxo
                gk = b_r[k] - (a0r[k] * qa + A1k * qb + A2k * qc)
                ck = closed[k]
                OM[i, k] = ck
                lk = lam[k]
                if lk != 0.0:
                    s_l += lk
                    s0 -= lk * a0r[k]
                    s1 -= lk * A1k
                    s2 -= lk * A2k
                if gk < gmin:
                    gmin = gk
                na += ck
            OF[i, _O_LAM + f] = s_l
            OF[i, _O_GF + 3 * f] = s0
            OF[i, _O_GF + 3 * f + 1] = s1
            OF[i, _O_GF + 3 * f + 2] = s2
            OF[i, _O_GAP + f] = 0.0 if gmin == np.inf else gmin
            OF[i, _O_PEAK + f] = max(fam_peak[f], s_l)
            OF[i, _O_IMP + f] = fam_imp[f]
            ON[i, f] = na
        T = _quad(Mm, v1)
        V = _quad(Km, q1)
        OF[i, _O_EN] = T
        OF[i, _O_EN + 1] = V
        OF[i, _O_EN + 2] = S[_S_WL]
        OF[i, _O_EN + 3] = S[_S_DS]
        OF[i, _O_EN + 4] = S[_S_IMP]
        OF[i, _O_EN + 5] = S[_S_WC]
        OF[i, _O_EN + 6] = T + V - S[_S_E0] - (S[_S_WL] - S[_S_DS] - S[_S_IMP] + S[_S_WC])
        ON[i, NF] = nsub


@njit(cache=True, inline="always")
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
    ready :class:`~orbiter_ros.model.constraints.ConstraintSet` instead of the design's; ``screen``:
    give the position QP only the rows near contact (:data:`SCREEN_MARGIN`), re-solving with every
    row whenever another row ends closed — the same answer as ``screen=False`` to round-off, faster;
    ``locate_impacts`` (stabilised scheme; default ``design.solver.locate_impacts``): a substep in which
    a contact family closes is split at the closing time and the plastic impact applied there, which
    makes an isolated impact converge at second order (without it: first order, the impact lumped at
    the end of the step).

    Contract: :meth:`reset` sets time, crank angle and speed (and optionally ``q``, ``qd``);
    :meth:`advance_to` integrates from the current sample to the next with its own substeps
    (``step_deg`` of crank at the larger of the two speeds, never longer than ``max_step_s``, both up to
    :data:`STEP_SLACK` longer; a stopped shaft uses ``max_step_s``), loads and speed linear across the
    interval, the crank angle from the integrated speed corrected linearly so that it ends exactly at the sample's
    angle (wrap-around 2π → 0 handled). A repeated time stamp only replaces the loads. Errors
    raise :class:`~orbiter_ros.errors.SolverError` with time and crank angle and leave the state
    as it was after the last good sample.
    """

    def __init__(self, design: Design, scheme: str | None = None, max_step_s: float | None = None,
                 n_points: int | None = None, step_deg: float | None = None,
                 constraints: ConstraintSet | None = None, screen: bool = True,
                 locate_impacts: bool | None = None) -> None:
        from dataclasses import replace

        sv = design.solver
        self.scheme = scheme if scheme is not None else sv.scheme
        if self.scheme not in SCHEMES:
            raise SolverError(f"unknown scheme {self.scheme!r}; choose one of {', '.join(SCHEMES)}")
        self.max_step_s = float(max_step_s if max_step_s is not None else sv.max_step_s)
        self.step_deg = float(step_deg if step_deg is not None else sv.step_deg)
        self.locate_impacts = bool(locate_impacts if locate_impacts is not None else sv.locate_impacts)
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
        rbp = design.body.baseplate_radius_m
        mp = design.mass
        ell = float(np.clip(np.max(np.abs(cs.b_m)) if len(cs) else 1e-5, 1e-6, 1e-3))
        gx, gy, gz = design.gravity_m_s2
        P = np.zeros(_P_LEN)
        P[:_P_LOCATE + 1] = [mp.m_kg, mp.e_cx_m, mp.e_cy_m, mp.e_cz_m, gx, gy, gz, design.wrap.r_o_m,
                             design.wrap.phi_ie_rad, rbp, ell, math.radians(self.step_deg), self.max_step_s,
                             sv.penetration_tol_m, 1.0 if self.scheme == "paper" else 0.0, 1e-3, 1e6,
                             1.0 if screen else 0.0, SCREEN_MARGIN * ell, 1.0 if self.locate_impacts else 0.0]
        self._P = P
        MT = np.zeros((_MT_LEN, 3, 3))
        MT[_MT_M], MT[_MT_C], MT[_MT_K] = self.M, self.C, self.K
        MT[_MT_MINV] = np.linalg.inv(self.M)
        dd = np.array([1.0, 1 / rbp, 1 / rbp])
        H = dd[:, None] * self.M * dd[None, :] / self.M[0, 0]
        if not chol_inv_t(H, MT[_MT_JM]):
            raise SolverError("mass matrix is not positive definite")
        self._MT = MT
        # rows in family order (the kernel sums each family over a contiguous range)
        m = len(cs)
        order = np.argsort(cs.family, kind="stable")
        self._perm: NDArray[np.int64] | None = None if np.array_equal(order, np.arange(m)) else order
        fam = np.asarray(cs.family, dtype=np.int64)[order]
        RW = np.zeros((_R_LEN, m))
        RW[_R_A0], RW[_R_A1], RW[_R_A2] = (np.asarray(cs.a0, dtype=np.float64)[order, j] for j in range(3))
        RW[_R_KAP] = np.asarray(cs.kappa, dtype=np.float64)[order]
        RW[_R_B] = np.asarray(cs.b_m, dtype=np.float64)[order]
        RW[_R_BPOS] = RW[_R_B] / ell
        self._RW = RW
        width = max(2 * m, _S_LEN, 2 * NF + 1, 4)
        self._S = np.zeros(_S_LEN)
        self._WF = np.zeros((_F_LEN, width))
        self._WA = np.zeros((max(2 * m, 1), 3))
        self._WI = np.zeros((_I_LEN, width), dtype=np.int64)
        self._WI[_I_FAM, :m] = fam
        self._WI[_I_FST, :NF + 1] = np.searchsorted(fam, np.arange(NF + 1))
        self._WB = np.zeros((_B_LEN, width), dtype=np.bool_)
        self._WB[_B_TRUE] = True
        for f in range(NF):  # the family screening's bounds (an empty family has no row to skip)
            r = slice(int(self._WI[_I_FST, f]), int(self._WI[_I_FST, f + 1]))
            if r.stop > r.start:
                self._WF[_F_FB:_F_FB + 5, f] = [RW[_R_B, r].min(), *np.abs(RW[[_R_A0, _R_A1, _R_A2, _R_KAP], r]).max(1)]
        self._X1 = np.zeros((1, 6))
        self._ready = False

    @property
    def n_constraints(self) -> int:
        """Number of constraint rows (points)."""
        return len(self.constraints)

    @property
    def t_s(self) -> float:
        """Current time (s)."""
        return float(self._S[_S_T])

    @property
    def step_counts(self) -> tuple[int, int]:
        """Diagnostics since :meth:`reset`: (substeps taken, of which split at a located impact)."""
        return int(self._S[_S_NSTEP]), int(self._S[_S_NSPLIT])

    @property
    def screen_counts(self) -> int:
        """Diagnostics since :meth:`reset`: steps × families screened out at q* whose rows were then checked at
        the step's answer (their gap bound there did not clear the closing threshold)."""
        return int(self._S[_S_NFAMQ1])

    @property
    def qp_counts(self) -> tuple[int, int]:
        """Diagnostics since :meth:`reset`: (position QPs solved, of which re-solved with every row)."""
        return int(self._S[_S_NQP]), int(self._S[_S_NFULL])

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
        self._WF[_F_LAM] = 0.0
        self._WB[_B_CLOSED:_B_WA + 1] = False
        self._WB[_B_FWARM] = False
        self._ready = True

    def run_packed(self, X: F64) -> tuple[F64, NDArray[np.bool_], NDArray[np.int64]]:
        """Run the compiled kernel over the samples ``X`` (N×6, :meth:`pack`); its packed outputs (for
        :meth:`unpack`) or :class:`SolverError`. The kernel releases the GIL: this is the part of
        :meth:`advance_many` worth running on another thread."""
        if not self._ready:
            raise SolverError("call reset(t_s, crank_rad, omega_rad_s) before advancing the solver")
        N = X.shape[0]
        OF = np.empty((N, _O_LEN))
        OM = np.empty((N, self._RW.shape[1]), dtype=np.bool_)
        ON = np.empty((N, NF + 1), dtype=np.int64)
        S = self._S
        advance_kernel(self._P, self._MT, self._RW, S, self._WF, self._WA, self._WI, self._WB, X, OF, OM, ON)
        if S[_S_ERR] != ERR_NONE:
            i = int(S[_S_ERRI])
            e = SolverError(f"sample {i} (t = {X[i, 0]:.9g} s, crank = {X[i, 1]:.6g} rad): "
                            f"{_ERR_TEXT[int(S[_S_ERR])]} at t = {S[_S_ERRT]:.9g} s, crank = {S[_S_ERRTH]:.6g} rad")
            e.sample = i  # type: ignore[attr-defined]
            e.t_s = float(S[_S_ERRT])  # type: ignore[attr-defined]
            e.crank_rad = float(S[_S_ERRTH])  # type: ignore[attr-defined]
            raise e
        if self._perm is not None:
            OM[:, self._perm] = OM.copy()
        return OF, OM, ON

    def advance_to(self, t_s: float, crank_rad: float, omega_rad_s: float, Fz_N: float, Mx_Nm: float,
                   My_Nm: float) -> StepResult:
        """Integrate to the sample at ``t_s`` (s) with its crank angle (rad), speed (rad/s) and loads
        ``F_z`` (N), ``M_x``, ``M_y`` (N m) about ``O_o`` (the paper's forcing functions)."""
        X = self._X1
        X[0] = (t_s, crank_rad, omega_rad_s, Fz_N, Mx_Nm, My_Nm)
        OF, OM, ON = self.run_packed(X)
        o = OF[0]
        return StepResult(float(X[0, 0]), float(X[0, 1]), float(X[0, 2]), o[_O_Q:_O_Q + 3], o[_O_V:_O_V + 3],
                          o[_O_A:_O_A + 3], o[_O_LAM:_O_LAM + NF], o[_O_GF:_O_GAP].reshape(NF, 3),
                          o[_O_PEAK:_O_PEAK + NF], o[_O_IMP:_O_IMP + NF], o[_O_GAP:_O_GAP + NF], ON[0, :NF], OM[0],
                          o[_O_EN:_O_LEN], int(ON[0, NF]))

    def advance_many(self, t_s: F64, crank_rad: F64, omega_rad_s: F64, loads: F64) -> BatchResult:
        """:meth:`advance_to` over ``N`` samples in one compiled call; ``loads`` is ``(N, 3)`` of
        ``(F_z [N], M_x [N m], M_y [N m])``. Bit-identical to ``N`` single calls."""
        X = self.pack(t_s, crank_rad, omega_rad_s, loads)
        return self.unpack(X, self.run_packed(X))

    @staticmethod
    def pack(t_s: F64, crank_rad: F64, omega_rad_s: F64, loads: F64) -> F64:
        """The kernel's input (N×6: t [s], crank [rad], speed [rad/s], F_z [N], M_x, M_y [N m])."""
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        th = np.asarray(crank_rad, dtype=np.float64).reshape(-1)
        w = np.asarray(omega_rad_s, dtype=np.float64).reshape(-1)
        L = np.asarray(loads, dtype=np.float64).reshape(-1, 3)
        if not (t.shape == th.shape == w.shape and L.shape[0] == t.shape[0]):
            raise SolverError(f"advance_many: t_s {t.shape}, crank_rad {th.shape}, omega_rad_s {w.shape} and "
                              f"loads {L.shape} must have the same number of samples")
        X = np.empty((t.shape[0], 6))
        X[:, 0], X[:, 1], X[:, 2], X[:, 3:] = t, th, w, L
        return X

    @staticmethod
    def unpack(X: F64, packed: tuple[F64, NDArray[np.bool_], NDArray[np.int64]]) -> BatchResult:
        """The :class:`BatchResult` of :meth:`run_packed`'s outputs for the samples ``X``."""
        OF, OM, ON = packed

        def col(a: int, b: int) -> F64:
            return np.ascontiguousarray(OF[:, a:b])

        return BatchResult(X[:, 0].copy(), X[:, 1].copy(), X[:, 2].copy(), col(_O_Q, _O_Q + 3), col(_O_V, _O_V + 3),
                           col(_O_A, _O_A + 3), col(_O_LAM, _O_LAM + NF), col(_O_GF, _O_GAP).reshape(-1, NF, 3),
                           col(_O_PEAK, _O_PEAK + NF), col(_O_IMP, _O_IMP + NF), col(_O_GAP, _O_GAP + NF),
                           np.ascontiguousarray(ON[:, :NF]), OM, col(_O_EN, _O_LEN), ON[:, NF].copy())


def generalized_force_compiled(d: Design, Fz_N: float, Mx_Nm: float, My_Nm: float, psi_rad: float,
                               psi_dot_rad_s: float, psi_ddot_rad_s2: float = 0.0) -> F64:
    """The compiled loop's generalised force (N, N m, N m); equals ``eom.generalized_force``."""
    s = OrbiterSolver.__new__(OrbiterSolver)
    mp = d.mass
    gx, gy, gz = d.gravity_m_s2
    P = np.zeros(_P_LEN)
    P[[_P_M, _P_ECX, _P_ECY, _P_ECZ, _P_GX, _P_GY, _P_GZ, _P_RO]] = [mp.m_kg, mp.e_cx_m, mp.e_cy_m, mp.e_cz_m,
                                                                       gx, gy, gz, d.wrap.r_o_m]
    del s
    out = np.zeros(3)
    gen_force(P, Fz_N, Mx_Nm, My_Nm, math.sin(psi_rad), math.cos(psi_rad), psi_dot_rad_s, psi_ddot_rad_s2, out)
    return out
