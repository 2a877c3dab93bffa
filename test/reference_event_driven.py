"""Event-driven reference for the constrained orbiter: scipy ``solve_ivp`` (DOP853) with gap and
release events and plastic impacts. Independent of the solver under test (no shared code but the
design's matrices): free flight and sustained contact are smooth ODE segments, impacts are
mass-metric projections found by exhaustive enumeration of the contact sets.

Limited to *fixed* constraint rows ``A q <= b`` (stopped shaft or fixed-body contacts) and few
points, which is what the tests need.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp


def _lcp_projection(Minv: np.ndarray, A: np.ndarray, rhs: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min ½|x − y|²_M s.t. A x <= rhs, by enumerating active subsets (A small). Returns x, λ."""
    k = A.shape[0]
    if k == 0 or np.all(A @ y <= rhs + 1e-15 * (1 + np.abs(rhs).max())):
        return y.copy(), np.zeros(k)
    best = None
    for size in range(1, min(k, 3) + 1):
        for S in itertools.combinations(range(k), size):
            As = A[list(S)]
            W = As @ Minv @ As.T
            if np.linalg.matrix_rank(W) < size:
                continue
            lam = np.linalg.solve(W, As @ y - rhs[list(S)])
            if np.any(lam < -1e-12 * (1 + np.abs(lam).max())):
                continue
            x = y - Minv @ As.T @ lam
            if np.all(A @ x <= rhs + 1e-12 * (1 + np.abs(rhs).max() + np.abs(A @ x).max())):
                full = np.zeros(k)
                full[list(S)] = np.maximum(lam, 0)
                d = (x - y) @ np.linalg.inv(Minv) @ (x - y)
                if best is None or d < best[0] - 1e-18:
                    best = (d, x, full)
        if best is not None:
            break
    assert best is not None, "no LCP solution found"
    return best[1], best[2]


@dataclass
class ReferenceResult:
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    lam: np.ndarray
    impact_loss_J: list[tuple[float, float]] = field(default_factory=list)


def simulate(M: np.ndarray, C: np.ndarray, K: np.ndarray, A: np.ndarray, b: np.ndarray,
             force: Callable[[float], np.ndarray], q0: np.ndarray, v0: np.ndarray, t_end: float,
             t_out: np.ndarray, rtol: float = 1e-11, max_events: int = 10000) -> ReferenceResult:
    """Integrate ``M q'' + C q' + K q = F(t) − Aᵀλ`` with ``A q <= b``, plastic impacts.

    Returns the state and point forces at ``t_out`` and the list of (time, energy loss) of impacts.
    """
    Minv = np.linalg.inv(M)
    m = A.shape[0]
    tol_g = 1e-14
    t, q, v = 0.0, q0.astype(float).copy(), v0.astype(float).copy()
    out_q = np.zeros((len(t_out), 3))
    out_v = np.zeros((len(t_out), 3))
    out_l = np.zeros((len(t_out), m))
    res = ReferenceResult(t_out, out_q, out_v, out_l)

    def active_set(t: float, q: np.ndarray, v: np.ndarray) -> tuple[list[int], np.ndarray]:
        gap = b - A @ q
        closed = [k for k in range(m) if gap[k] <= tol_g and -(A[k] @ v) <= 1e-12]
        if not closed:
            return [], np.zeros(m)
        af = Minv @ (force(t) - C @ v - K @ q)
        Ac = A[closed]
        _, lam_c = _lcp_projection(Minv, Ac, np.zeros(len(closed)), af)
        lam = np.zeros(m)
        lam[closed] = lam_c
        lam_tol = 1e-7 * (1.0 + np.abs(force(t)).max())  # release chains at flat seating: a vanishing λ is 0
        act = [closed[i] for i in range(len(closed)) if lam_c[i] > lam_tol]
        return act, lam

    def projector(J: list[int]) -> np.ndarray:
        """λ_J = P r for the sustained contacts J (from A_J a = 0)."""
        if not J:
            return np.zeros((0, 3))
        AJ = A[J]
        return np.linalg.pinv(AJ @ Minv @ AJ.T) @ AJ @ Minv

    def rhs_fn(J: list[int], P: np.ndarray) -> Callable[[float, np.ndarray], np.ndarray]:
        AJt = A[J].T

        def f(t: float, y: np.ndarray) -> np.ndarray:
            q, v = y[:3], y[3:]
            r = force(t) - C @ v - K @ q
            if J:
                r = r - AJt @ (P @ r)
            return np.concatenate([v, Minv @ r])
        return f

    def lam_of(J: list[int], P: np.ndarray, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        lam = np.zeros(m)
        if J:
            lam[J] = P @ (force(t) - C @ v - K @ q)
        return lam

    n_ev = 0
    iout = 0
    while t < t_end and n_ev < max_events:
        n_ev += 1
        # impact if a closed contact approaches
        gap = b - A @ q
        closed = [k for k in range(m) if gap[k] <= tol_g]
        if closed and np.any(A[closed] @ v > 1e-13):
            T0 = 0.5 * v @ M @ v
            v, _ = _lcp_projection(Minv, A[closed], np.zeros(len(closed)), v)
            res.impact_loss_J.append((t, T0 - 0.5 * v @ M @ v))
        J, _ = active_set(t, q, v)
        P = projector(J)
        events = []
        for k in range(m):
            if k in J:
                continue
            def ev(t: float, y: np.ndarray, k: int = k) -> float:
                return b[k] - A[k] @ y[:3]
            ev.terminal = True  # type: ignore[attr-defined]
            ev.direction = -1  # type: ignore[attr-defined]
            events.append(ev)
        for i in range(len(J)):
            def evl(t: float, y: np.ndarray, i: int = i, P: np.ndarray = P) -> float:
                return float(P[i] @ (force(t) - C @ y[3:] - K @ y[:3]))
            evl.terminal = True  # type: ignore[attr-defined]
            evl.direction = -1  # type: ignore[attr-defined]
            events.append(evl)
        sol = solve_ivp(rhs_fn(J, P), (t, t_end), np.concatenate([q, v]), method="DOP853", rtol=rtol,
                        atol=1e-16, events=events, dense_output=True)
        t_new = float(sol.t[-1])
        while iout < len(t_out) and t_out[iout] <= t_new:
            y = sol.sol(t_out[iout])
            out_q[iout], out_v[iout] = y[:3], y[3:]
            out_l[iout] = lam_of(J, P, t_out[iout], y[:3], y[3:])
            iout += 1
        y = sol.y[:, -1]
        q, v, t = y[:3].copy(), y[3:].copy(), t_new
    res.n_events = n_ev  # type: ignore[attr-defined]
    return res
