"""Natural frequencies and mode shapes (paper §4.1) and `orbiter modes`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from orbiter_ros.model.design import Design, MassProperties, Seal
from orbiter_ros.model.eom import mass_matrix, modes, stiffness_matrix


def test_eigen_residuals_and_orthogonality(reference_design: Design) -> None:
    md = modes(reference_design)
    M, K, phi = md.M, md.K, md.mode_shapes
    w2 = (2 * math.pi * md.frequencies_hz) ** 2
    for j in range(3):
        res = K @ phi[:, j] - w2[j] * M @ phi[:, j]
        assert np.linalg.norm(res) <= 1e-9 * np.linalg.norm(K @ phi[:, j])
    np.testing.assert_allclose(phi.T @ M @ phi, np.eye(3), atol=1e-10)
    np.testing.assert_allclose(phi.T @ K @ phi, np.diag(w2), rtol=1e-10, atol=1e-6 * w2.max())
    assert np.all(np.diff(md.frequencies_hz) >= 0)


def test_reference_design_in_paper_band(reference_design: Design) -> None:
    f = modes(reference_design).frequencies_hz
    assert np.all((f >= 190.0) & (f <= 270.0)), f


def test_one_seal_cg_on_axis_closed_form(reference_design: Design) -> None:
    """One seal, CG on the axis, I_xy = 0: ω_z² = 2πkr/m, ω_θ² = πkr³/I (hand-checkable)."""
    m, r, k, ixx, iyy = 1.7, 0.045, 8.0e6, 2.1e-3, 2.6e-3
    d = replace(reference_design,
                mass=MassProperties(m_kg=m, e_cx_m=0.0, e_cy_m=0.0, e_cz_m=0.01, I_xx_kgm2=ixx,
                                    I_yy_kgm2=iyy, I_xy_kgm2=0.0),
                seals=(Seal(r_m=r, k_N_per_m2=k, c_Ns_per_m2=100.0),))
    expect = sorted([math.sqrt(2 * math.pi * k * r / m), math.sqrt(math.pi * k * r**3 / ixx),
                     math.sqrt(math.pi * k * r**3 / iyy)])
    np.testing.assert_allclose(2 * math.pi * modes(d).frequencies_hz, expect, rtol=1e-12)
    # damping ratio of the axial mode: c/(2 sqrt(k m)) with the modal values
    md = modes(d)
    j = int(np.argmax(np.abs(md.mode_shapes[0])))
    c_z, k_z = 2 * math.pi * 100.0 * r, 2 * math.pi * k * r
    assert md.damping_ratios[j] == pytest.approx(c_z / (2 * math.sqrt(k_z * m)), rel=1e-12)


def test_coupled_case_matches_scipy_free_eig(reference_design: Design) -> None:
    """Independent route: eigenvalues of M⁻¹K by numpy's general eigensolver."""
    M, K = mass_matrix(reference_design), stiffness_matrix(reference_design)
    ev = np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)
    np.testing.assert_allclose(np.sqrt(ev) / (2 * math.pi), modes(reference_design).frequencies_hz, rtol=1e-10)


def _orbiter(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orbiter_ros", *args], capture_output=True, text=True, timeout=120)


def test_cli_modes_json() -> None:
    p = _orbiter("modes", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    f = np.array(out["frequencies_hz"])
    assert f.shape == (3,) and np.all((f >= 190) & (f <= 270))
    phi = np.array(out["mode_shapes"])
    M = np.array(out["mass_matrix"])
    np.testing.assert_allclose(phi.T @ M @ phi, np.eye(3), atol=1e-9)
    assert out["mode_shape_units"] == ["kg^-1/2", "m^-1 kg^-1/2", "m^-1 kg^-1/2"]
    for key in ("m_kg", "e_cx_m", "e_cy_m", "e_cz_m", "I_xx_kgm2", "I_yy_kgm2", "I_xy_kgm2", "seals"):
        assert key in out["parameters"]
    assert {"r_m", "k_N_per_m2", "c_Ns_per_m2"} <= set(out["parameters"]["seals"][0])
    assert len(out["damping_ratios"]) == 3 and len(out["stiffness_matrix"]) == 3


def test_cli_modes_table() -> None:
    p = _orbiter("modes")
    assert p.returncode == 0, p.stderr
    assert "f [Hz]" in p.stdout and "mass-normalised" in p.stdout
    # phi^T M phi = 1 with M_zz in kg and M_theta in kg m^2: the shapes are not in m and rad (they read as 245 mm)
    head = next(ln for ln in p.stdout.splitlines() if ln.lstrip().startswith("mode "))
    assert head.split()[4:] == ["z_o", "[kg^-1/2]", "theta_x", "[m^-1", "kg^-1/2]", "theta_y", "[m^-1", "kg^-1/2]"]
