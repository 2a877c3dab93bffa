"""The equations of motion re-derived with sympy from T, V, D and δW (paper eq. 2-7).

The derivation is the judge (SPEC §2): the numeric assembly in ``orbiter_ros.model.eom`` must
match it for random parameters, and the printed eq. 3/7 signs that the derivation contradicts are
recorded here as tests too.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import sympy as sp

from orbiter_ros.model import eom
from orbiter_ros.model.design import Design, MassProperties, Seal

t = sp.Symbol("t", real=True)
x, y, z = sp.symbols("x y z", real=True)
r_o = sp.Symbol("r_o", positive=True)
psi = sp.Function("psi")(t)
zo, thx, thy = (sp.Function(n)(t) for n in ("z_o", "theta_x", "theta_y"))
Q = [zo, thx, thy]
Qd = [sp.diff(qq, t) for qq in Q]
Qdd = [sp.diff(qq, t, 2) for qq in Q]
gx, gy, gz = sp.symbols("g_x g_y g_z", real=True)

# moments of the mass distribution: ∫ x^a y^b z^c dm
m, S_x, S_y, S_z = sp.symbols("m S_x S_y S_z", real=True)
S_xx, S_yy, S_zz, S_xy, S_xz, S_yz = sp.symbols("S_xx S_yy S_zz S_xy S_xz S_yz", real=True)
MOMENTS = {
    (0, 0, 0): m, (1, 0, 0): S_x, (0, 1, 0): S_y, (0, 0, 1): S_z,
    (2, 0, 0): S_xx, (0, 2, 0): S_yy, (0, 0, 2): S_zz, (1, 1, 0): S_xy, (1, 0, 1): S_xz, (0, 1, 1): S_yz,
}


def integrate_over_mass(expr: sp.Expr) -> sp.Expr:
    """Replace ∫(polynomial in x, y, z) dm by the mass moments."""
    poly = sp.Poly(sp.expand(expr), x, y, z)
    return sp.Add(*[coef * MOMENTS[mon] for mon, coef in poly.terms()])


def derive() -> dict[str, sp.Expr]:
    """Lagrange's equations (eq. 6) for the kinematics of eq. 2; returns M, RHS terms, K, C."""
    c = sp.Matrix([r_o * sp.cos(psi), r_o * sp.sin(psi), 0])
    # Velocity of body point (x, y, z), paper eq. 2 with a general orbit angle psi(t).
    v = sp.diff(c, t) + sp.Matrix([z * Qd[2], -z * Qd[1], y * Qd[1] - x * Qd[2] + Qd[0]])
    T = integrate_over_mass(sp.Rational(1, 2) * v.dot(v))
    # Gravity: V_g = -∫ g·(c + p + u(p)) dm, u = small-rotation displacement (first order).
    u = sp.Matrix([z * thy, -z * thx, zo + y * thx - x * thy])
    g = sp.Matrix([gx, gy, gz])
    Vg = integrate_over_mass(-g.dot(c + sp.Matrix([x, y, z]) + u))
    # Seals (eq. 4, r³ in the tilt term): one seal ring of radius r, stiffness k, damping c_s.
    r, k, cs, ph = sp.symbols("r k c_s phi", positive=True)
    w = zo + r * sp.sin(ph) * thx - r * sp.cos(ph) * thy
    Vs = sp.integrate(sp.Rational(1, 2) * k * w**2 * r, (ph, 0, 2 * sp.pi))
    wd = sp.diff(w, t)
    D = sp.integrate(sp.Rational(1, 2) * cs * wd**2 * r, (ph, 0, 2 * sp.pi))  # Rayleigh dissipation
    L = T - Vg - Vs
    eqs = []
    for qq, qd in zip(Q, Qd, strict=True):
        eqs.append(sp.expand(sp.diff(sp.diff(L, qd), t) - sp.diff(L, qq) + sp.diff(D, qd)))
    # M q'' + C q' + K q = RHS
    Mm = sp.Matrix(3, 3, lambda i, j: eqs[i].coeff(Qdd[j]))
    Cm = sp.Matrix(3, 3, lambda i, j: eqs[i].coeff(Qd[j]))
    Km = sp.Matrix(3, 3, lambda i, j: eqs[i].coeff(Q[j]))
    rest = [sp.expand(e - sum(Mm[i, j] * Qdd[j] + Cm[i, j] * Qd[j] + Km[i, j] * Q[j] for j in range(3)))
            for i, e in enumerate(eqs)]
    rhs = sp.Matrix([-e for e in rest])
    return {"M": Mm, "C": Cm, "K": Km, "RHS": rhs, "Vs": sp.expand(Vs), "r": r, "k": k, "c_s": cs, "T": T}


@pytest.fixture(scope="module")
def derived() -> dict[str, sp.Expr]:
    return derive()


def _random_body(rng: np.random.Generator, n: int = 40) -> tuple[MassProperties, dict[sp.Symbol, float]]:
    """A random cloud of point masses: its moments and the matching MassProperties."""
    pts = rng.normal(size=(n, 3)) * [0.04, 0.03, 0.01] + [0.003, -0.002, 0.008]
    w = rng.uniform(0.01, 0.1, n)
    mom = {m: w.sum(), S_x: w @ pts[:, 0], S_y: w @ pts[:, 1], S_z: w @ pts[:, 2],
           S_xx: w @ pts[:, 0] ** 2, S_yy: w @ pts[:, 1] ** 2, S_zz: w @ pts[:, 2] ** 2,
           S_xy: w @ (pts[:, 0] * pts[:, 1]), S_xz: w @ (pts[:, 0] * pts[:, 2]), S_yz: w @ (pts[:, 1] * pts[:, 2])}
    mt = float(mom[m])
    mp = MassProperties(m_kg=mt, e_cx_m=float(mom[S_x]) / mt, e_cy_m=float(mom[S_y]) / mt,
                        e_cz_m=float(mom[S_z]) / mt, I_xx_kgm2=float(mom[S_yy] + mom[S_zz]),
                        I_yy_kgm2=float(mom[S_xx] + mom[S_zz]), I_xy_kgm2=float(mom[S_xy]))
    return mp, {kk: float(vv) for kk, vv in mom.items()}


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mass_matrix_matches_derivation(derived, reference_design: Design, seed: int) -> None:
    rng = np.random.default_rng(seed)
    mp, mom = _random_body(rng)
    d = replace(reference_design, mass=mp)
    M_sym = np.array(derived["M"].subs(mom), dtype=float)
    np.testing.assert_allclose(eom.mass_matrix(d), M_sym, rtol=1e-12, atol=1e-15)
    # The derivation's couplings (SPEC errata): +m e_cy to θx, -m e_cx to θy, -I_xy between tilts.
    assert M_sym[0, 1] == pytest.approx(mp.m_kg * mp.e_cy_m)
    assert M_sym[0, 2] == pytest.approx(-mp.m_kg * mp.e_cx_m)
    assert M_sym[1, 2] == pytest.approx(-mp.I_xy_kgm2)


def test_printed_eq7_mass_matrix_signs_are_the_erratum(derived, reference_design: Design) -> None:
    """Eq. 7 prints M[0,1] = -m e_cy and M[0,2] = +m e_cx: the derivation says the opposite."""
    mp, mom = _random_body(np.random.default_rng(7))
    M_sym = np.array(derived["M"].subs(mom), dtype=float)
    printed_01, printed_02 = -mp.m_kg * mp.e_cy_m, mp.m_kg * mp.e_cx_m
    assert np.sign(M_sym[0, 1]) == -np.sign(printed_01)
    assert np.sign(M_sym[0, 2]) == -np.sign(printed_02)


def test_seal_potential_has_r_cubed(derived) -> None:
    """Eq. 4 erratum: V_i = π k r z_o² + (π/2) k r³ (θx² + θy²)."""
    r, k = derived["r"], derived["k"]
    expected = sp.pi * k * r * zo**2 + sp.pi / 2 * k * r**3 * (thx**2 + thy**2)
    assert sp.simplify(derived["Vs"] - sp.expand(expected)) == 0


@pytest.mark.parametrize("seed", [4, 5])
def test_stiffness_and_damping_match_derivation(derived, reference_design: Design, seed: int) -> None:
    rng = np.random.default_rng(seed)
    seals = tuple(Seal(r_m=float(rng.uniform(0.02, 0.06)), k_N_per_m2=float(rng.uniform(1e6, 1e7)),
                       c_Ns_per_m2=float(rng.uniform(10, 1000))) for _ in range(int(rng.integers(1, 4))))
    d = replace(reference_design, seals=seals)
    K = np.zeros((3, 3))
    C = np.zeros((3, 3))
    for s in seals:
        sub = {derived["r"]: s.r_m, derived["k"]: s.k_N_per_m2, derived["c_s"]: s.c_Ns_per_m2}
        K += np.array(derived["K"].subs(sub), dtype=float)
        C += np.array(derived["C"].subs(sub), dtype=float)
    np.testing.assert_allclose(eom.stiffness_matrix(d), K, rtol=1e-12)
    np.testing.assert_allclose(eom.damping_matrix(d), C, rtol=1e-12)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_forcing_matches_derivation(derived, reference_design: Design, seed: int) -> None:
    """Gravity (any direction) and the orbiting inertia with variable shaft speed (start-up)."""
    rng = np.random.default_rng(seed)
    mp, mom = _random_body(rng)
    g = rng.normal(size=3) * 9.8
    d = replace(reference_design, mass=mp, gravity_m_s2=(float(g[0]), float(g[1]), float(g[2])))
    ps, pd, pdd = (float(v) for v in rng.uniform([-3, -400, -3000], [3, 400, 3000]))
    ro = d.wrap.r_o_m
    rhs = derived["RHS"].subs({sp.Derivative(psi, (t, 2)): pdd}).subs({sp.Derivative(psi, t): pd}).subs(psi, ps)
    rhs = rhs.subs({r_o: ro, gx: g[0], gy: g[1], gz: g[2], **mom})
    expected = np.array(rhs, dtype=float).ravel()
    got = eom.generalized_force(d, 0.0, 0.0, 0.0, ps, pd, pdd)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())


def test_centrifugal_moment_acts_through_cg_height(reference_design: Design) -> None:
    """Eq. 7 RHS erratum: the orbiting inertia tilts the orbiter through e_cz, not e_cx/e_cy."""
    mp = replace(reference_design.mass, e_cx_m=0.0, e_cy_m=0.0)
    d = replace(reference_design, mass=mp, gravity_m_s2=(0.0, 0.0, 0.0))
    omega = 2 * math.pi * 60
    q = eom.generalized_force(d, 0.0, 0.0, 0.0, 0.3, -omega, 0.0)
    # centrifugal force m r_o Ω² along (cos ψ, sin ψ) at height e_cz: moment (−e_cz F_y, e_cz F_x)
    F = mp.m_kg * d.wrap.r_o_m * omega**2
    np.testing.assert_allclose(q[1:], [-mp.e_cz_m * F * math.sin(0.3), mp.e_cz_m * F * math.cos(0.3)], rtol=1e-12)


def test_point_force_generalised_force_is_moment_about_origin() -> None:
    """Virtual work (eq. 5): a force F at p gives Q = (F_z, (p×F)_x, (p×F)_y)."""
    Fx_, Fy_, Fz_ = sp.symbols("F_x F_y F_z", real=True)
    u = sp.Matrix([z * thy, -z * thx, zo + y * thx - x * thy])
    dW = sp.Matrix([Fx_, Fy_, Fz_]).dot(u)
    Qg = [sp.diff(dW, qq) for qq in Q]
    mom = sp.Matrix([x, y, z]).cross(sp.Matrix([Fx_, Fy_, Fz_]))
    assert sp.simplify(Qg[0] - Fz_) == 0
    assert sp.simplify(Qg[1] - mom[0]) == 0
    assert sp.simplify(Qg[2] - mom[1]) == 0
