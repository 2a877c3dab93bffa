"""Equations of motion of the orbiter, ``M q'' + C q' + K q = Q(t)`` (paper eq. 3–7, corrected).

Coordinates ``q = (z_o, θx, θy)`` (m, rad, rad) about ``O_o``. Derived from the kinetic energy
of the small-angle kinematics (paper eq. 2), the seal potential (eq. 4, with ``r³`` in the tilt
term) and the virtual work (eq. 5); ``test/test_eom_derivation.py`` re-derives everything with
sympy and checks this assembly for random parameters. Differences from the printed equations
are listed in ``docs/model.md``:

- mass matrix: ``M[0,1] = +m e_cy``, ``M[0,2] = -m e_cx``, ``M[1,2] = -I_xy`` with ``I_xy = ∫xy dm``;
- the orbiting inertia of the orbiter gives a tilting moment through the CG height ``e_cz``
  (not ``e_cx``/``e_cy``), including the tangential term of a crank angular acceleration.

Gravity and the orbiting inertia enter together through the effective body acceleration
``g̃ = g - c''`` where ``c(t)`` is the orbit-centre position (in-plane):

    Q = [F_z + m g̃_z,  M_x + m (e_cy g̃_z - e_cz g̃_y),  M_y + m (e_cz g̃_x - e_cx g̃_z)]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.model.design import Design

COORDINATES = ("z_o", "theta_x", "theta_y")
COORDINATE_UNITS = ("m", "rad", "rad")


def mass_matrix(d: Design) -> NDArray[np.float64]:
    """Mass matrix (SI) in coordinate order ``(z_o, θx, θy)`` (paper eq. 7, signs corrected)."""
    p = d.mass
    m = p.m_kg
    return np.array([
        [m, m * p.e_cy_m, -m * p.e_cx_m],
        [m * p.e_cy_m, p.I_xx_kgm2, -p.I_xy_kgm2],
        [-m * p.e_cx_m, -p.I_xy_kgm2, p.I_yy_kgm2],
    ])


def damping_matrix(d: Design) -> NDArray[np.float64]:
    """Seal damping ``diag(2π Σ c_i r_i, π Σ c_i r_i³, π Σ c_i r_i³)`` (paper eq. 5/7)."""
    c1 = sum(s.c_Ns_per_m2 * s.r_m for s in d.seals)
    c3 = sum(s.c_Ns_per_m2 * s.r_m**3 for s in d.seals)
    return np.diag([2 * math.pi * c1, math.pi * c3, math.pi * c3])


def stiffness_matrix(d: Design) -> NDArray[np.float64]:
    """Seal stiffness ``diag(2π Σ k_i r_i, π Σ k_i r_i³, π Σ k_i r_i³)`` (paper eq. 4 corrected, eq. 7)."""
    k1 = sum(s.k_N_per_m2 * s.r_m for s in d.seals)
    k3 = sum(s.k_N_per_m2 * s.r_m**3 for s in d.seals)
    return np.diag([2 * math.pi * k1, math.pi * k3, math.pi * k3])


def orbit_centre_acceleration(r_o_m: float, psi_rad: ArrayLike, psi_dot_rad_s: ArrayLike,
                              psi_ddot_rad_s2: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """In-plane acceleration (m/s²) of the orbit centre ``c = r_o (cos ψ, sin ψ)``."""
    psi = np.asarray(psi_rad, dtype=float)
    w = np.asarray(psi_dot_rad_s, dtype=float)
    a = np.asarray(psi_ddot_rad_s2, dtype=float)
    s, c = np.sin(psi), np.cos(psi)
    return r_o_m * (-a * s - w * w * c), r_o_m * (a * c - w * w * s)


def body_force_terms(d: Design, ax_m_s2: ArrayLike, ay_m_s2: ArrayLike) -> NDArray[np.float64]:
    """Generalised force (N, N m, N m) of gravity plus orbiting inertia; shape ``(..., 3)``.

    ``ax, ay``: the orbit-centre acceleration ``c''``. Uses ``g̃ = g - c''`` (module docstring).
    """
    p = d.mass
    gx, gy, gz = d.gravity_m_s2
    tx = gx - np.asarray(ax_m_s2, dtype=float)
    ty = gy - np.asarray(ay_m_s2, dtype=float)
    tz = np.full(np.broadcast(tx, ty).shape, gz)
    m = p.m_kg
    return np.stack([m * tz, m * (p.e_cy_m * tz - p.e_cz_m * ty), m * (p.e_cz_m * tx - p.e_cx_m * tz)], axis=-1)


def generalized_force(d: Design, Fz_N: ArrayLike, Mx_Nm: ArrayLike, My_Nm: ArrayLike, psi_rad: ArrayLike,
                      psi_dot_rad_s: ArrayLike, psi_ddot_rad_s2: ArrayLike = 0.0) -> NDArray[np.float64]:
    """Right-hand side ``Q`` of eq. 7 (corrected) for gas loads about ``O_o`` and orbit angle ψ(t).

    ``Fz, Mx, My``: external (gas, backchamber, drive) loads about ``O_o`` (the forcing
    functions of the paper's Fig. 6). ``psi``: orbit-centre angle (rad), ``psi_dot`` its rate
    (rad/s), ``psi_ddot`` its acceleration (rad/s², non-zero during start-up).
    """
    ax, ay = orbit_centre_acceleration(d.wrap.r_o_m, psi_rad, psi_dot_rad_s, psi_ddot_rad_s2)
    q = body_force_terms(d, ax, ay)
    ext = np.stack(np.broadcast_arrays(np.asarray(Fz_N, float), np.asarray(Mx_Nm, float),
                                       np.asarray(My_Nm, float)), axis=-1)
    return q + ext


@dataclass(frozen=True)
class Modes:
    """Undamped modes of ``K φ = ω² M φ``: frequencies (Hz, ascending), mass-normalised shapes (columns)."""

    frequencies_hz: NDArray[np.float64]
    mode_shapes: NDArray[np.float64]
    damping_ratios: NDArray[np.float64]
    M: NDArray[np.float64]
    C: NDArray[np.float64]
    K: NDArray[np.float64]


def modes(d: Design) -> Modes:
    """Natural frequencies and mass-normalised mode shapes (paper §4.1).

    Modal damping ratios are ``ζ_i = φ_iᵀ C φ_i / (2 ω_i)`` (the diagonal of the modal damping
    matrix; exact when C is classical).
    """
    from scipy.linalg import eigh

    M, C, K = mass_matrix(d), damping_matrix(d), stiffness_matrix(d)
    w2, phi = eigh(K, M)
    omega = np.sqrt(w2)
    # deterministic sign: largest-magnitude component positive
    for j in range(phi.shape[1]):
        if phi[np.argmax(np.abs(phi[:, j])), j] < 0:
            phi[:, j] *= -1
    zeta = np.einsum("ij,ik,kj->j", phi, C, phi) / (2 * omega)
    return Modes(frequencies_hz=omega / (2 * math.pi), mode_shapes=phi, damping_ratios=zeta, M=M, C=C, K=K)
