"""Involute-of-a-circle primitives in the Bell, Groll, Braun, Horton & Lemort (2014) convention.

A point on an involute of the base circle of radius ``r_b`` with involute angle ``phi`` and
initial angle ``phi0`` is

    x = r_b (cos phi + (phi - phi0) sin phi)
    y = r_b (sin phi - (phi - phi0) cos phi)

in the frame of the scroll it belongs to. Its unit tangent is ``(cos phi, sin phi)`` and the
normal pointing away from the base circle's centre of curvature is ``(sin phi, -cos phi)``.
The *inner* involute of a wrap uses ``phi_i0``, the *outer* one ``phi_o0``; the wrap thickness is
``t = r_b (phi_i0 - phi_o0)`` and the orbiting radius ``r_o = pi r_b - t``.

The orbiting scroll's wrap is the fixed scroll's rotated by pi about the origin and translated
by the orbit-centre vector (see ``orbiter_ros.model.geometry``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def involute_xy(r_b_m: float, phi_rad: ArrayLike, phi0_rad: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coordinates (m) of involute points at angles ``phi_rad`` for initial angle ``phi0_rad``."""
    phi = np.asarray(phi_rad, dtype=np.float64)
    s = phi - phi0_rad
    x = r_b_m * (np.cos(phi) + s * np.sin(phi))
    y = r_b_m * (np.sin(phi) - s * np.cos(phi))
    return x, y


def involute_normal(phi_rad: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit normal ``(sin phi, -cos phi)`` of an involute at angle ``phi_rad`` (any phi0)."""
    phi = np.asarray(phi_rad, dtype=np.float64)
    return np.sin(phi), -np.cos(phi)


def wrap_outline_xy(
    r_b_m: float, phi_i0_rad: float, phi_is_rad: float, phi_ie_rad: float,
    phi_o0_rad: float, phi_os_rad: float, n: int = 2000,
) -> NDArray[np.float64]:
    """Closed polygon (N x 2, m) of a wrap's cross-section: inner involute out, outer involute back.

    The inner involute runs from ``phi_is`` to ``phi_ie``, the outer from ``phi_ie`` back to
    ``phi_os``; the two ends are joined by straight segments (the tip closure at ``phi_ie`` and a
    simple straight discharge-end closure). Used for mass properties of the wrap and plots; the
    chamber geometry lives in ``orbiter_ros.model.geometry``.
    """
    phi_in = np.linspace(phi_is_rad, phi_ie_rad, n)
    phi_out = np.linspace(phi_ie_rad, phi_os_rad, n)
    xi, yi = involute_xy(r_b_m, phi_in, phi_i0_rad)
    xo, yo = involute_xy(r_b_m, phi_out, phi_o0_rad)
    return np.column_stack([np.concatenate([xi, xo]), np.concatenate([yi, yo])])
