"""Per-step QP: a warm-startable Goldfarb–Idnani dual active-set solver (numba).

Solves the strictly convex QP of each implicit step (paper eq. 17 as a QP, SPEC §2)

    min ½ xᵀ G x + gᵀ x   s.t.   A x <= b,

returning the minimiser and the multipliers ``λ >= 0`` (the contact forces). The dual method
(Goldfarb & Idnani, Math. Prog. 27, 1983) starts at the unconstrained minimum, which is dual
feasible, and adds violated constraints one at a time, dropping active ones whose multiplier
would turn negative. It handles linearly dependent constraints (flat seating: many coplanar
contact points) because a dependent constraint is only ever added when violated, and a
violated dependent constraint is resolved by dual steps that drop the constraints it depends
on. A *warm start* passes the previous step's active set: those constraints are tried first
when choosing the next violated one (any choice is valid in the dual method, so the answer is
the same; only the number of iterations changes).

The core :func:`gi_solve` takes ``G`` through ``J = L⁻ᵀ`` (``G = L Lᵀ``) and the unconstrained
minimiser, and uses preallocated work arrays (:class:`GIWork`), so the solver's time loop
allocates nothing. :func:`solve_qp` is the convenient wrapper for notebooks and tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

OK = 0
INFEASIBLE = 1
MAX_ITER = 2

FEAS_TOL = 1e-11
"""Constraint satisfaction tolerance in the (scaled) units of ``A x <= b``."""
DEP_TOL = 1e-12
"""Relative size below which a new constraint counts as linearly dependent on the active ones."""


@njit(cache=True)
def chol_inv_t(G: NDArray[np.float64], J: NDArray[np.float64]) -> bool:
    """Write ``J = L⁻ᵀ`` for ``G = L Lᵀ`` (Cholesky); False if ``G`` is not positive definite."""
    n = G.shape[0]
    return chol_inv_t_into(G, J, np.zeros((n, n)), np.zeros((n, n)))


@njit(cache=True, inline="always")
def chol_inv_t_into(G: NDArray[np.float64], J: NDArray[np.float64], L: NDArray[np.float64],
                    Li: NDArray[np.float64]) -> bool:
    """:func:`chol_inv_t` with caller-provided ``n×n`` work arrays ``L``, ``Li`` (no allocation)."""
    n = G.shape[0]
    for i in range(n):
        for j in range(n):
            L[i, j] = 0.0
            Li[i, j] = 0.0
    for j in range(n):
        s = G[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = G[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    # inverse of lower-triangular L, then transpose
    for i in range(n):
        Li[i, i] = 1.0 / L[i, i]
        for j in range(i):
            t = 0.0
            for k in range(j, i):
                t -= L[i, k] * Li[k, j]
            Li[i, j] = t / L[i, i]
    for i in range(n):
        for j in range(n):
            J[i, j] = Li[j, i]
    return True


@njit(cache=True, inline="always")
def _givens(a: float, b: float) -> tuple[float, float, float]:
    h = np.hypot(a, b)
    if h == 0.0:
        return 1.0, 0.0, 0.0
    cc = a / h
    ss = b / h
    if cc < 0.0:
        return -cc, -ss, -h
    return cc, ss, h


@njit(cache=True, inline="always")
def _add_constraint(R: NDArray[np.float64], J: NDArray[np.float64], V: NDArray[np.float64], iq: int, n: int) -> bool:
    for j in range(n - 1, iq, -1):
        if V[0, j] == 0.0:
            continue
        cc, ss, h = _givens(V[0, j - 1], V[0, j])
        V[0, j - 1] = h
        V[0, j] = 0.0
        xny = ss / (1.0 + cc)
        for k in range(n):
            t1 = J[k, j - 1]
            t2 = J[k, j]
            J[k, j - 1] = t1 * cc + t2 * ss
            J[k, j] = xny * (t1 + J[k, j - 1]) - t2
    for i in range(iq + 1):
        R[i, iq] = V[0, i]
    if abs(V[0, iq]) <= DEP_TOL * V[4, 0]:
        return False
    V[4, 0] = max(V[4, 0], abs(V[0, iq]))
    return True


@njit(cache=True, inline="always")
def _delete_constraint(R: NDArray[np.float64], J: NDArray[np.float64], act: NDArray[np.int64],
                       V: NDArray[np.float64], iq: int, pos: int, n: int) -> int:
    """Drop active constraint at position ``pos``; shifts ``V[3, iq]`` (the one being added) down too."""
    for i in range(pos, iq - 1):
        act[i] = act[i + 1]
        V[3, i] = V[3, i + 1]
        for j in range(n):
            R[j, i] = R[j, i + 1]
    act[iq - 1] = act[iq]
    V[3, iq - 1] = V[3, iq]
    V[3, iq] = 0.0
    for j in range(n):
        R[j, iq - 1] = 0.0
    iq -= 1
    for j in range(pos, iq):
        cc, ss, h = _givens(R[j, j], R[j + 1, j])
        if h == 0.0:
            continue
        R[j, j] = h
        R[j + 1, j] = 0.0
        xny = ss / (1.0 + cc)
        for k in range(j + 1, iq):
            t1 = R[j, k]
            t2 = R[j + 1, k]
            R[j, k] = t1 * cc + t2 * ss
            R[j + 1, k] = xny * (t1 + R[j, k]) - t2
        for k in range(n):
            t1 = J[k, j]
            t2 = J[k, j + 1]
            J[k, j] = t1 * cc + t2 * ss
            J[k, j + 1] = xny * (J[k, j] + t1) - t2
    return iq


@njit(cache=True)
def gi_solve(J0: NDArray[np.float64], x0: NDArray[np.float64], A: NDArray[np.float64], b: NDArray[np.float64],
             m: int, use: NDArray[np.bool_], warm: NDArray[np.bool_], x: NDArray[np.float64],
             lam: NDArray[np.float64], J: NDArray[np.float64], R: NDArray[np.float64], V: NDArray[np.float64],
             act: NDArray[np.int64], excl: NDArray[np.bool_]) -> int:
    """Goldfarb–Idnani dual active set for ``min ½xᵀGx + gᵀx, A x <= b`` (the first ``m`` rows, those with ``use``).

    ``J0 = L⁻ᵀ`` of ``G``; ``x0 = −G⁻¹ g`` the unconstrained minimiser. Writes ``x`` and ``lam``
    (multipliers of the ``m`` rows, 0 for inactive/unused) and sets ``warm`` to the final active set.
    Work arrays: ``J, R`` (n×n), ``V`` (5×(n+1): rows ``d, z, r, u`` and ``V[4, 0]`` the norm of ``R``),
    ``act`` (n+1), ``excl`` (m);
    arrays may be longer than ``m`` rows (only the first ``m`` are read), so callers pass
    preallocated buffers without slicing. Returns ``OK``, ``INFEASIBLE`` or ``MAX_ITER``.
    """
    n = J0.shape[0]
    for i in range(n):
        x[i] = x0[i]
        for j in range(n):
            J[i, j] = J0[i, j]
            R[i, j] = 0.0
    for k in range(m):
        lam[k] = 0.0
        excl[k] = False
    V[4, 0] = 1.0
    iq = 0
    # previously active constraints (at most n + 1 are tried first)
    nw = 0
    for k in range(m):
        if warm[k] and use[k] and nw <= n:
            act[nw] = k  # act doubles as the warm list until the first constraint is added
            nw += 1
    wl0 = act[0] if nw > 0 else -1
    wl1 = act[1] if nw > 1 else -1
    wl2 = act[2] if nw > 2 else -1
    wl3 = act[3] if nw > 3 else -1
    status = OK
    max_outer = 4 * (m + n) + 20
    converged = False
    for _outer in range(max_outer):
        # step 1: the most violated constraint, previously active ones first
        ip = -1
        worst = -FEAS_TOL
        for jw in range(nw):
            k = wl0 if jw == 0 else (wl1 if jw == 1 else (wl2 if jw == 2 else wl3))
            if not excl[k]:
                sk = b[k]
                for i in range(n):
                    sk -= A[k, i] * x[i]
                if sk < worst:
                    worst = sk
                    ip = k
        if ip < 0:
            for k in range(m):
                if use[k] and not excl[k]:
                    sk = b[k]
                    for i in range(n):
                        sk -= A[k, i] * x[i]
                    if sk < worst:
                        worst = sk
                        ip = k
        if ip < 0:
            converged = True
            break
        sp = worst
        V[3, iq] = 0.0
        # steps 2a-2c for constraint ip (GI form: n_p = -A[ip], s_p = n_p x + b[ip])
        inner_ok = False
        for _inner in range(2 * n + 4):
            for i in range(n):
                t = 0.0
                for k in range(n):
                    t -= J[k, i] * A[ip, k]
                V[0, i] = t
            for i in range(n):
                t = 0.0
                for j in range(iq, n):
                    t += J[i, j] * V[0, j]
                V[1, i] = t
            for i in range(iq - 1, -1, -1):
                t = V[0, i]
                for j in range(i + 1, iq):
                    t -= R[i, j] * V[2, j]
                V[2, i] = t / R[i, i]
            t1 = np.inf
            pos = -1
            for k in range(iq):
                if V[2, k] > 0.0:
                    tk = V[3, k] / V[2, k]
                    if tk < t1:
                        t1 = tk
                        pos = k
            d2 = 0.0  # |J2ᵀ n_p|² = zᵀ n_p: zero when n_p depends on the active normals
            for j in range(iq, n):
                d2 += V[0, j] * V[0, j]
            t2 = -sp / d2 if np.sqrt(d2) > DEP_TOL * V[4, 0] else np.inf
            t = min(t1, t2)
            if t == np.inf:
                status = INFEASIBLE
                break
            if t2 == np.inf:
                for k in range(iq):
                    V[3, k] -= t * V[2, k]
                V[3, iq] += t
                iq = _delete_constraint(R, J, act, V, iq, pos, n)
                continue
            for i in range(n):
                x[i] += t * V[1, i]
            for k in range(iq):
                V[3, k] -= t * V[2, k]
            V[3, iq] += t
            if t2 <= t1:
                if _add_constraint(R, J, V, iq, n):
                    act[iq] = ip
                    iq += 1
                else:
                    excl[ip] = True  # numerically dependent: leave it out of the active set
                inner_ok = True
                break
            iq = _delete_constraint(R, J, act, V, iq, pos, n)
            sp = b[ip]
            for i in range(n):
                sp -= A[ip, i] * x[i]
        if status != OK:
            break
        if not inner_ok:
            status = MAX_ITER
            break
    if status == OK and not converged:
        status = MAX_ITER
    for k in range(m):
        warm[k] = False
    for k in range(iq):
        lam[act[k]] = V[3, k]
        warm[act[k]] = True
    return status


@njit(cache=True)
def gi_solve3(J0: NDArray[np.float64], x0: NDArray[np.float64], A: NDArray[np.float64], b: NDArray[np.float64],
              m: int, use: NDArray[np.bool_], warm: NDArray[np.bool_], x: NDArray[np.float64],
              lam: NDArray[np.float64], J: NDArray[np.float64], R: NDArray[np.float64], V: NDArray[np.float64],
              act: NDArray[np.int64], excl: NDArray[np.bool_]) -> int:
    """:func:`gi_solve` for ``n = 3`` variables (the orbiter's ``z, θx, θy``), ``n`` a compile-time constant so
    the loops unroll: a copy of its body with ``n = 3`` — the same operations in the same order, the same bits
    (``test_qp_n3.py`` checks both agree bit for bit). A copy rather than a shared ``inline="always"`` core:
    numba's IR inlining of the body cost ≈ 8 s of first compile."""
    n = 3
    for i in range(n):
        x[i] = x0[i]
        for j in range(n):
            J[i, j] = J0[i, j]
            R[i, j] = 0.0
    for k in range(m):
        lam[k] = 0.0
        excl[k] = False
    V[4, 0] = 1.0
    iq = 0
    # previously active constraints (at most n + 1 are tried first)
    nw = 0
    for k in range(m):
        if warm[k] and use[k] and nw <= n:
            act[nw] = k  # act doubles as the warm list until the first constraint is added
            nw += 1
    wl0 = act[0] if nw > 0 else -1
    wl1 = act[1] if nw > 1 else -1
    wl2 = act[2] if nw > 2 else -1
    wl3 = act[3] if nw > 3 else -1
    status = OK
    max_outer = 4 * (m + n) + 20
    converged = False
    for _outer in range(max_outer):
        # step 1: the most violated constraint, previously active ones first
        ip = -1
        worst = -FEAS_TOL
        for jw in range(nw):
            k = wl0 if jw == 0 else (wl1 if jw == 1 else (wl2 if jw == 2 else wl3))
            if not excl[k]:
                sk = b[k]
                for i in range(n):
                    sk -= A[k, i] * x[i]
                if sk < worst:
                    worst = sk
                    ip = k
        if ip < 0:
            for k in range(m):
                if use[k] and not excl[k]:
                    sk = b[k]
                    for i in range(n):
                        sk -= A[k, i] * x[i]
                    if sk < worst:
                        worst = sk
                        ip = k
        if ip < 0:
            converged = True
            break
        sp = worst
        V[3, iq] = 0.0
        # steps 2a-2c for constraint ip (GI form: n_p = -A[ip], s_p = n_p x + b[ip])
        inner_ok = False
        for _inner in range(2 * n + 4):
            for i in range(n):
                t = 0.0
                for k in range(n):
                    t -= J[k, i] * A[ip, k]
                V[0, i] = t
            for i in range(n):
                t = 0.0
                for j in range(iq, n):
                    t += J[i, j] * V[0, j]
                V[1, i] = t
            for i in range(iq - 1, -1, -1):
                t = V[0, i]
                for j in range(i + 1, iq):
                    t -= R[i, j] * V[2, j]
                V[2, i] = t / R[i, i]
            t1 = np.inf
            pos = -1
            for k in range(iq):
                if V[2, k] > 0.0:
                    tk = V[3, k] / V[2, k]
                    if tk < t1:
                        t1 = tk
                        pos = k
            d2 = 0.0  # |J2ᵀ n_p|² = zᵀ n_p: zero when n_p depends on the active normals
            for j in range(iq, n):
                d2 += V[0, j] * V[0, j]
            t2 = -sp / d2 if np.sqrt(d2) > DEP_TOL * V[4, 0] else np.inf
            t = min(t1, t2)
            if t == np.inf:
                status = INFEASIBLE
                break
            if t2 == np.inf:
                for k in range(iq):
                    V[3, k] -= t * V[2, k]
                V[3, iq] += t
                iq = _delete_constraint(R, J, act, V, iq, pos, n)
                continue
            for i in range(n):
                x[i] += t * V[1, i]
            for k in range(iq):
                V[3, k] -= t * V[2, k]
            V[3, iq] += t
            if t2 <= t1:
                if _add_constraint(R, J, V, iq, n):
                    act[iq] = ip
                    iq += 1
                else:
                    excl[ip] = True  # numerically dependent: leave it out of the active set
                inner_ok = True
                break
            iq = _delete_constraint(R, J, act, V, iq, pos, n)
            sp = b[ip]
            for i in range(n):
                sp -= A[ip, i] * x[i]
        if status != OK:
            break
        if not inner_ok:
            status = MAX_ITER
            break
    if status == OK and not converged:
        status = MAX_ITER
    for k in range(m):
        warm[k] = False
    for k in range(iq):
        lam[act[k]] = V[3, k]
        warm[act[k]] = True
    return status


@dataclass
class GIWork:
    """Preallocated work arrays of :func:`gi_solve` for ``n`` variables and ``m`` constraints."""

    J: NDArray[np.float64]
    R: NDArray[np.float64]
    V: NDArray[np.float64]
    act: NDArray[np.int64]
    excl: NDArray[np.bool_]

    @staticmethod
    def create(n: int, m: int) -> GIWork:
        return GIWork(np.zeros((n, n)), np.zeros((n, n)), np.zeros((5, n + 1)), np.zeros(n + 1, dtype=np.int64),
                      np.zeros(max(m, 1), dtype=np.bool_))


@dataclass(frozen=True)
class QPResult:
    """Minimiser ``x``, multipliers ``lam`` (>= 0), active-set mask and status (0 = OK)."""

    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    active: NDArray[np.bool_]
    status: int


def solve_qp(G: NDArray[np.float64], g: NDArray[np.float64], A: NDArray[np.float64], b: NDArray[np.float64],
             warm: NDArray[np.bool_] | None = None) -> QPResult:
    """Solve ``min ½xᵀGx + gᵀx  s.t.  A x <= b`` (G symmetric positive definite) with :func:`gi_solve`.

    Units are the caller's; the tolerances (:data:`FEAS_TOL`) assume a problem scaled to O(1).
    Raises ``ValueError`` if ``G`` is not positive definite.
    """
    G = np.ascontiguousarray(G, dtype=np.float64)
    A = np.ascontiguousarray(np.atleast_2d(A), dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    n, m = G.shape[0], A.shape[0]
    J0 = np.zeros((n, n))
    if not chol_inv_t(G, J0):
        raise ValueError("G is not positive definite")
    x0 = -(J0 @ (J0.T @ np.asarray(g, dtype=np.float64)))
    w = GIWork.create(n, m)
    wm = np.zeros(m, dtype=np.bool_) if warm is None else np.array(warm, dtype=np.bool_)
    x = np.zeros(n)
    lam = np.zeros(m)
    st = gi_solve(J0, x0, A, b, m, np.ones(m, dtype=np.bool_), wm, x, lam, w.J, w.R, w.V, w.act, w.excl)
    return QPResult(x, lam, wm, int(st))
