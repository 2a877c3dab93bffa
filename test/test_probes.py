"""Proximity probes: forward model vs an independent rigid-body computation; reconstruction of
z_o, θx, θy from noise-free probes returns the model's motion to round-off."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orbiter_ros.errors import InputDataError
from orbiter_ros.model.geometry import orbit_centre_m
from orbiter_ros.model.probes import check_probe_layout, probe_displacements_m, reconstruct_q
from orbiter_ros.model.rig import get_scenario, simulate_rig


def _probe_xy(design):
    return np.array([[p.x_m, p.y_m] for p in design.instrumentation.probes])


def _rigid_body_uz(q, probe_xy, centre_xy):
    """Independent: axial displacement of the surface point over each probe from u = θ × r + z_o e_z."""
    out = np.empty((q.shape[0], probe_xy.shape[0]))
    for i in range(q.shape[0]):
        theta = np.array([q[i, 1], q[i, 2], 0.0])
        for j in range(probe_xy.shape[0]):
            r = np.array([probe_xy[j, 0] - centre_xy[i, 0], probe_xy[j, 1] - centre_xy[i, 1], 0.0])
            out[i, j] = q[i, 0] + np.cross(theta, r)[2]
    return out


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6))
def test_forward_model_matches_rigid_body(v):
    rng_q = np.array([[v[0] * 30e-6, v[1] * 3e-4, v[2] * 3e-4]])
    pxy = np.array([[0.055, 0.0], [-0.0275, 0.04763], [-0.0275, -0.04763], [0.01, -0.05]])
    c = np.array([[v[3] * 0.006, v[4] * 0.006]])
    np.testing.assert_allclose(probe_displacements_m(rng_q, pxy, c), _rigid_body_uz(rng_q, pxy, c),
                               rtol=0, atol=1e-18)


def test_reconstruct_rig_motion_to_round_off(reference_design):
    """Noise-free rig (no noise, runout, tilt, gain error): probes -> q equals the solver's q."""
    s = get_scenario("steady-high-load-a")
    run = simulate_rig(s, reference_design, duration_s=0.04, ideal_sensors=True)
    q = run.q_true
    assert np.max(np.abs(q[:, 1:])) > 1e-6  # the orbiter really wobbles (the check is not trivial)
    cx, cy = orbit_centre_m(reference_design, run.crank_rad)
    qr = reconstruct_q(run.probes_m, _probe_xy(reference_design), np.column_stack([cx, cy]))
    scale = np.max(np.abs(q), axis=0)
    np.testing.assert_allclose(qr, q, rtol=0, atol=float(1e-12 * scale.max() + 0.0))
    assert np.all(np.abs(qr - q) <= 1e-11 * scale)


def test_least_squares_and_rig_effects(reference_design):
    """With 4 probes the fit is exact for exact data; the mounting tilt shows up as a static tilt bias."""
    rng = np.random.default_rng(0)
    q = rng.normal(0, 1, (50, 3)) * [10e-6, 1e-4, 1e-4]
    c = rng.normal(0, 0.005, (50, 2))
    pxy = np.array([[0.055, 0.0], [-0.0275, 0.04763], [-0.0275, -0.04763], [0.0, -0.03]])
    np.testing.assert_allclose(reconstruct_q(probe_displacements_m(q, pxy, c), pxy, c), q, rtol=0, atol=1e-18)
    s = get_scenario("steady-high-load-a")
    sp = dataclasses.replace(s.sensors.ideal(), mounting_tilt_rad=(3e-6, -2e-6))
    run = simulate_rig(dataclasses.replace(s, sensors=sp), reference_design, duration_s=0.01, motion=False)
    cx, cy = orbit_centre_m(reference_design, run.crank_rad)
    qr = reconstruct_q(run.probes_m, _probe_xy(reference_design), np.column_stack([cx, cy]))
    # probe plane tilted by (ax, ay): a reading ax Y - ay X looks like θx = ax, θy = ay
    np.testing.assert_allclose(qr[:, 1], 3e-6, rtol=1e-9)
    np.testing.assert_allclose(qr[:, 2], -2e-6, rtol=1e-9)


def test_bad_layouts():
    with pytest.raises(InputDataError, match="at least 3"):
        check_probe_layout([[0.05, 0.0], [0.0, 0.05]])
    with pytest.raises(InputDataError, match="collinear"):
        check_probe_layout([[0.05, 0.0], [0.0, 0.0], [-0.05, 0.0]])
    check_probe_layout([[0.055, 0.0], [-0.0275, 0.04763], [-0.0275, -0.04763]])
