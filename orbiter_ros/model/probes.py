"""Orbiter motion from proximity probes: forward model and reconstruction of ``q = (z_o, θx, θy)``.

A probe is fixed in the crank case at ``(X_i, Y_i)`` (fixed frame) and looks up at the baseplate
bottom surface (``z = 0`` of the orbiter frame). The baseplate moves with the orbit, so the surface
point over probe ``i`` is, in the orbiter frame, ``(x_i, y_i) = (X_i − c_x, Y_i − c_y)`` with the
orbit centre ``c(θ)``. With the small-angle displacement ``u_z = z_o + y θx − x θy`` (docs/model.md,
paper eq. 2) the probe reads

    d_i = z_o + y_i θx − x_i θy          (m, + towards the fixed scroll)

so ``d = A(θ) q`` with rows ``[1, y_i, −x_i]``; three non-collinear probes determine ``q`` and more
are fitted by least squares (column-scaled normal equations, batched over samples).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.errors import InputDataError

F64 = NDArray[np.float64]


def _positions(probe_xy_m: ArrayLike, centre_xy_m: ArrayLike) -> tuple[F64, F64]:
    """Orbiter-frame ``x, y`` (n, P) of the surface points over the probes."""
    P = np.asarray(probe_xy_m, dtype=float).reshape(-1, 2)
    c = np.asarray(centre_xy_m, dtype=float).reshape(-1, 2)
    return P[None, :, 0] - c[:, None, 0], P[None, :, 1] - c[:, None, 1]


def probe_matrix(probe_xy_m: ArrayLike, centre_xy_m: ArrayLike) -> F64:
    """``A`` (n, P, 3) with ``d = A q``: rows ``[1, y_i, −x_i]`` at orbit centres ``centre_xy_m`` (n, 2)."""
    x, y = _positions(probe_xy_m, centre_xy_m)
    return np.stack([np.ones_like(x), y, -x], axis=-1)


def probe_displacements_m(q: ArrayLike, probe_xy_m: ArrayLike, centre_xy_m: ArrayLike) -> F64:
    """Noise-free probe readings ``d`` (n, P) in m of the motion ``q`` (n, 3) (module docstring)."""
    qq = np.asarray(q, dtype=float).reshape(-1, 3)
    x, y = _positions(probe_xy_m, centre_xy_m)
    return np.asarray(qq[:, :1] + y * qq[:, 1:2] - x * qq[:, 2:3], dtype=float)


def check_probe_layout(probe_xy_m: ArrayLike, max_orbit_m: float = 0.0) -> None:
    """Raise InputDataError unless ≥ 3 probes span a triangle (z_o, θx, θy observable)."""
    P = np.asarray(probe_xy_m, dtype=float).reshape(-1, 2)
    if P.shape[0] < 3:
        raise InputDataError(f"need at least 3 proximity probes to reconstruct z_o, θx, θy; got {P.shape[0]}")
    d = P - P.mean(axis=0)
    s = np.linalg.svd(d, compute_uv=False)
    span = float(np.max(np.linalg.norm(d, axis=1)))
    if span <= 0 or s[-1] < 1e-3 * span * np.sqrt(P.shape[0]) or s[-1] < 2 * max_orbit_m:
        raise InputDataError("the proximity probes are (nearly) collinear: θx and θy cannot be reconstructed")


def reconstruct_q(d_m: ArrayLike, probe_xy_m: ArrayLike, centre_xy_m: ArrayLike) -> F64:
    """Least-squares ``q = (z_o [m], θx [rad], θy [rad])`` (n, 3) from probe readings ``d_m`` (n, P).

    Exact (to round-off) for three probes and noise-free readings; ``centre_xy_m`` (n, 2) is the orbit
    centre at each sample (``orbiter_ros.model.geometry.orbit_centre_m``).
    """
    d = np.asarray(d_m, dtype=float)
    d = d.reshape(d.shape[0], -1) if d.ndim == 2 else d.reshape(1, -1)
    A = probe_matrix(probe_xy_m, centre_xy_m)
    if A.shape[0] == 1 and d.shape[0] > 1:
        A = np.broadcast_to(A, (d.shape[0], *A.shape[1:]))
    if A.shape[:2] != d.shape:
        raise InputDataError(f"probe readings have shape {d.shape}, expected (n, {A.shape[1]}) matching the "
                             f"{A.shape[0]} orbit centres")
    # column scaling (m -> ~1) for conditioning: tilts multiply lengths of ~0.05 m
    L = float(np.max(np.abs(np.asarray(probe_xy_m, dtype=float)))) or 1.0
    S = np.array([1.0, L, L])
    As = A / S
    if A.shape[1] == 3:
        qs = np.linalg.solve(As, d[..., None])[..., 0]
    else:
        AtA = np.einsum("npi,npj->nij", As, As)
        Atd = np.einsum("npi,np->ni", As, d)
        qs = np.linalg.solve(AtA, Atd[..., None])[..., 0]
    return np.asarray(qs / S, dtype=float)
