"""gi_solve3 (the solver's n = 3 specialisation) returns exactly what the general gi_solve returns."""

from __future__ import annotations

import numpy as np

from orbiter_ros.model.qp import GIWork, chol_inv_t, gi_solve, gi_solve3


def _run(fn, J0, x0, A, b, warm):  # type: ignore[no-untyped-def]
    m = A.shape[0]
    w = GIWork.create(3, m)
    x, lam, wm = np.zeros(3), np.zeros(m), warm.copy()
    st = fn(J0, x0, A, b, m, np.ones(m, dtype=np.bool_), wm, x, lam, w.J, w.R, w.V, w.act, w.excl)
    return st, x, lam, wm


def test_gi_solve3_bit_identical_to_gi_solve():
    rng = np.random.default_rng(7)
    n_active = 0
    for trial in range(400):
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        G = Q @ np.diag(np.geomspace(1, 10 ** rng.uniform(0, 4), 3)) @ Q.T
        J0 = np.zeros((3, 3))
        assert chol_inv_t(G, J0)
        x0 = rng.normal(size=3) * 3
        m = int(rng.integers(1, 12))
        A = rng.normal(size=(m, 3))
        if trial % 3 == 0:  # flat seating: many parallel / duplicated rows
            A[: m // 2 + 1] = A[0] * rng.uniform(0.5, 2.0, size=(m // 2 + 1, 1))
        b = A @ rng.normal(size=3) * rng.uniform(0, 2) - np.abs(rng.normal(size=m)) * (rng.random(m) < 0.5)
        warm = rng.random(m) < 0.3
        r_gen = _run(gi_solve, J0, x0, A, b, warm)
        r_3 = _run(gi_solve3, J0, x0, A, b, warm)
        assert r_gen[0] == r_3[0]
        for u, v in zip(r_gen[1:], r_3[1:], strict=True):
            assert np.array_equal(u, v)
        n_active += int(r_gen[3].sum())
    assert n_active > 200  # the cases exercise active sets, not only the unconstrained minimiser
