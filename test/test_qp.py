"""The per-step QP (Goldfarb–Idnani dual active set) against independent solvers, random and degenerate."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from orbiter_ros.model.qp import solve_qp


def enumerate_qp(G: np.ndarray, g: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Exhaustive active-set enumeration: the best feasible KKT point over all independent subsets."""
    n, m = G.shape[0], A.shape[0]
    best_x, best_f = None, np.inf
    for k in range(0, n + 1):
        for S in itertools.combinations(range(m), k):
            As = A[list(S)]
            if k and np.linalg.matrix_rank(As) < k:
                continue
            K = np.block([[G, As.T], [As, np.zeros((k, k))]])
            sol = np.linalg.solve(K, np.concatenate([-g, b[list(S)]]))
            x, lam = sol[:n], sol[n:]
            if np.all(lam >= -1e-9) and np.all(A @ x <= b + 1e-9):
                f = 0.5 * x @ G @ x + g @ x
                if f < best_f:
                    best_x, best_f = x, f
    assert best_x is not None
    return best_x, best_f


def check_kkt(G, g, A, b, res, tol=1e-8):
    x, lam = res.x, res.lam
    scale = 1 + np.abs(b).max() + np.abs(g).max()
    assert res.status == 0
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(lam))
    assert np.all(lam >= 0)
    assert np.all(A @ x <= b + tol * scale)
    np.testing.assert_allclose(G @ x + g + A.T @ lam, 0, atol=tol * scale * (1 + lam.max()))
    assert abs(lam @ (b - A @ x)) <= tol * scale * (1 + lam.sum())


def random_spd(rng: np.random.Generator, n: int, cond: float = 100.0) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return Q @ np.diag(np.geomspace(1, cond, n)) @ Q.T


def test_random_against_enumeration():
    rng = np.random.default_rng(1)
    for _ in range(300):
        G = random_spd(rng, 3)
        g = rng.normal(size=3) * 3
        m = int(rng.integers(1, 8))
        A = rng.normal(size=(m, 3))
        b = A @ rng.normal(size=3) + np.abs(rng.normal(size=m)) * (rng.random(m) < 0.7)
        if rng.random() < 0.3:  # duplicated and parallel rows
            A = np.vstack([A, A[:2] * 2.0])
            b = np.concatenate([b, b[:2] * 2.0])
        x_ref, f_ref = enumerate_qp(G, g, A, b)
        res = solve_qp(G, g, A, b)
        check_kkt(G, g, A, b, res)
        assert 0.5 * res.x @ G @ res.x + g @ res.x == pytest.approx(f_ref, rel=1e-9, abs=1e-9)
        np.testing.assert_allclose(res.x, x_ref, atol=1e-7)


def flat_ring(n_points: int, radius: float = 1.0) -> np.ndarray:
    a = 2 * np.pi * np.arange(n_points) / n_points
    return np.column_stack([np.ones(n_points), radius * np.sin(a), -radius * np.cos(a)])


@pytest.mark.parametrize("n_points", [3, 4, 24, 50])
def test_flat_seating_coplanar_points(n_points):
    """Many coplanar points with equal gaps, pressed flat: x must be the seated plane, against scipy."""
    rng = np.random.default_rng(n_points)
    for _ in range(50):
        G = random_spd(rng, 3, cond=10.0)
        A = flat_ring(n_points)
        b = np.full(n_points, rng.uniform(0, 1))
        # press straight into the plane (unconstrained minimiser far beyond it, no tilt)
        x_free = np.array([b[0] + rng.uniform(1, 10), rng.normal() * 1e-3, rng.normal() * 1e-3])
        g = -G @ x_free
        res = solve_qp(G, g, A, b)
        check_kkt(G, g, A, b, res)
        ref = minimize(lambda x, G=G, g=g: 0.5 * x @ G @ x + g @ x, np.zeros(3), jac=lambda x, G=G, g=g: G @ x + g,
                       constraints=[{"type": "ineq", "fun": lambda x, A=A, b=b: b - A @ x, "jac": lambda x, A=A: -A}],
                       method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
        # the resultant (not the individual forces) is what is unique
        np.testing.assert_allclose(A.T @ res.lam, -(G @ res.x + g), atol=1e-9 * (1 + res.lam.sum()))


def test_warm_start_same_answer():
    rng = np.random.default_rng(5)
    for _ in range(200):
        G = random_spd(rng, 3)
        g = rng.normal(size=3) * 5
        A = np.vstack([flat_ring(50), rng.normal(size=(5, 3))])
        b = np.concatenate([np.full(50, 0.3), rng.uniform(0, 1, 5)])
        cold = solve_qp(G, g, A, b)
        warm = solve_qp(G, g, A, b, warm=rng.random(A.shape[0]) < 0.2)
        check_kkt(G, g, A, b, cold)
        check_kkt(G, g, A, b, warm)
        np.testing.assert_allclose(warm.x, cold.x, atol=1e-9)


def test_infeasible_reported():
    res = solve_qp(np.eye(3), np.zeros(3), np.array([[1.0, 0, 0], [-1.0, 0, 0]]), np.array([-1.0, -1.0]))
    assert res.status != 0


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 60), dup=st.booleans())
def test_property_kkt(seed, m, dup):
    rng = np.random.default_rng(seed)
    G = random_spd(rng, 3, cond=float(rng.uniform(1, 1e4)))
    g = rng.normal(size=3) * 10
    A = rng.normal(size=(m, 3))
    if dup:
        A = np.vstack([A, flat_ring(12)])
    b = np.abs(rng.normal(size=A.shape[0]))  # x = 0 feasible
    res = solve_qp(G, g, A, b)
    check_kkt(G, g, A, b, res, tol=1e-7)
