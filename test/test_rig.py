"""The rig simulator: saturation levels vs CoolProp, compression along the geometry's volumes,
monotonic pressure rise without over-compression, transducers vs geometry.chamber_at, shaft
kinematics, the backchamber lag, and the start-up contact sequence."""

from __future__ import annotations

import dataclasses
import itertools
import math

import CoolProp.CoolProp as CP  # noqa: N817 - CoolProp's documented alias
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from orbiter_ros.errors import InputDataError
from orbiter_ros.model.constraints import FAMILIES, build_constraints
from orbiter_ros.model.geometry import geometry_of
from orbiter_ros.model.rig import (
    ChamberPressureModel,
    CompressionParams,
    SpeedProfile,
    boundary_state,
    crank_kinematics,
    first_order_lag,
    get_scenario,
    load_scenarios,
    scenario_from_mapping,
    simulate_rig,
)
from orbiter_ros.model.thermo import CompressionCurve, suction_state

TWO_PI = 2 * math.pi


@pytest.fixture(scope="module")
def steady_run(reference_design):
    s = get_scenario("steady-high-load-a")
    return simulate_rig(s, reference_design, duration_s=1 / 60 + 1e-9, ideal_sensors=True, motion=False)


@pytest.mark.parametrize("fluid", ["R410A", "R22"])
def test_suction_discharge_match_saturation(reference_design, fluid):
    s = dataclasses.replace(get_scenario("steady-high-load-b"), fluid=fluid)
    run = simulate_rig(s, reference_design, duration_s=1 / 60 + 1e-9, ideal_sensors=True, motion=False)
    p_evap = CP.PropsSI("P", "T", s.T_evap_K, "Q", 1, fluid)
    p_cond = CP.PropsSI("P", "T", s.T_cond_K, "Q", 1, fluid)
    np.testing.assert_allclose(run.p_suc_pa, p_evap, rtol=1e-12)
    np.testing.assert_allclose(run.p_dis_pa, p_cond, rtol=1e-12)
    names = list(run.pressure_names)
    np.testing.assert_allclose(run.pressures_pa[:, names.index("suction")], p_evap, rtol=1e-12)
    np.testing.assert_allclose(run.pressures_pa[:, names.index("discharge")], p_cond, rtol=1e-12)
    for c in ("s1", "s2"):
        np.testing.assert_allclose(run.chamber_p_pa[:, run.chamber_names.index(c)], p_evap, rtol=1e-12)
    # the discharge region has equalised with the plenum by the time it reopens (θ → θ_d⁻)
    g = geometry_of(reference_design)
    cm = ChamberPressureModel(reference_design, CompressionCurve(boundary_state(s).suction), s.compression)
    p = cm.pressures_pa([g.discharge_angle_rad - 1e-9], [TWO_PI * 60], [p_evap], [p_cond])
    np.testing.assert_allclose(p[0, cm.names.index("ddd")], p_cond, rtol=1e-6)


def test_compression_follows_geometry_volumes_isentropically(reference_design):
    """Pocket pressure = CoolProp p(ρ_suc V_0/V, s_suc) with V from geometry.chamber_volumes_m3."""
    s = get_scenario("steady-high-load-a")
    suc = suction_state(s.fluid, s.T_evap_K, s.superheat_K)
    cm = ChamberPressureModel(reference_design, CompressionCurve(suc), CompressionParams(leak_speed_hz=0.0))
    g = geometry_of(reference_design)
    th = np.array([0.3, 1.7, 2.5, 4.0, 5.5])
    vols = g.chamber_volumes_m3(th)
    P = cm.pressures_pa(th, np.full(th.size, TWO_PI * 60), np.full(th.size, suc.p_pa), np.full(th.size, 5e6))
    v0 = g.chamber_volumes_m3([0.0])["c1.1"][0]
    checked = 0
    for k in range(1, g.n_c_max + 1):
        for i, t in enumerate(th):
            if k == g.n_c_max and t >= g.discharge_angle_rad:
                continue
            rho = suc.rho_kg_m3 * v0 / vols[f"c1.{k}"][i]
            p_ref = CP.PropsSI("P", "Dmass", rho, "Smass", suc.s_J_kgK, s.fluid)
            assert P[i, cm.names.index(f"c1.{k}")] == pytest.approx(p_ref, rel=2e-4)
            assert P[i, cm.names.index(f"c2.{k}")] == P[i, cm.names.index(f"c1.{k}")]
            checked += 1
    assert checked >= 7


def _pocket_history(cm, ps, pd, n=4000):
    """Pressure of one gas pocket from suction closure through discharge, one revolution past opening."""
    g = cm.geom
    out = []
    for k in range(1, cm.n_c + 1):
        th = np.linspace(0.0, TWO_PI, n, endpoint=False)
        if k == cm.n_c:
            th = th[th < g.discharge_angle_rad]
        P = cm.pressures_pa(th, np.full(th.size, TWO_PI * 60), np.full(th.size, ps), np.full(th.size, pd))
        out.append(P[:, cm.names.index(f"c1.{k}")])
    th = np.linspace(g.discharge_angle_rad, TWO_PI, n, endpoint=False)
    P = cm.pressures_pa(th, np.full(th.size, TWO_PI * 60), np.full(th.size, ps), np.full(th.size, pd))
    out.append(P[:, cm.names.index("d1")])
    return np.concatenate(out)


def test_pressure_rises_monotonically_without_over_compression(reference_design):
    s = get_scenario("steady-high-load-a")
    b = boundary_state(s)
    cm = ChamberPressureModel(reference_design, CompressionCurve(b.suction), s.compression)
    assert cm.open_ratio * b.suction.p_pa < b.p_dis_pa  # premise: this condition under-compresses
    h = _pocket_history(cm, b.suction.p_pa, b.p_dis_pa)
    assert np.all(np.diff(h) >= 0)
    assert h[0] == pytest.approx(b.suction.p_pa) and h[-1] == pytest.approx(b.p_dis_pa, rel=1e-3)
    # the same pocket over-compressed (discharge below the built-in pressure) falls after opening
    h2 = _pocket_history(cm, b.suction.p_pa, 0.8 * cm.open_ratio * b.suction.p_pa)
    assert np.any(np.diff(h2) < 0)


def test_transducer_sees_the_chamber_the_geometry_says(reference_design, steady_run):
    run = steady_run
    g = geometry_of(reference_design)
    seen_chambers, covered = set(), 0
    for j, tr in enumerate(reference_design.instrumentation.transducers):
        col = run.pressure_names.index(tr.name)
        for i, th in enumerate(run.crank_rad):
            name = g.chamber_at(tr.x_m, tr.y_m, float(th))
            got = run.pressures_pa[i, col]
            assert got == run.transducer_true_pa[i, j]
            if name is None:  # port covered by a wrap: holds the last reading
                covered += 1
                if i:
                    assert got == run.pressures_pa[i - 1, col]
            elif name == "sa":
                assert got == run.p_suc_pa[i]
            else:
                assert got == run.chamber_p_pa[i, run.chamber_names.index(name)]
                seen_chambers.add(name)
    assert len(seen_chambers) >= 5 and covered > 0


def test_crank_kinematics_ramp():
    sp = SpeedProfile("ramp", 60.0, 0.1, 0.35)
    t = np.linspace(0, 0.6, 60001)
    th, om, acc = crank_kinematics(sp, t)
    np.testing.assert_allclose(th, cumulative_trapezoid(om, t, initial=0.0), rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.gradient(om, t)[1:-1], acc[1:-1], rtol=0, atol=2e-2 * acc.max())
    assert om[t < 0.1].max() == 0 and om[-1] == pytest.approx(TWO_PI * 60)
    assert np.all(np.diff(om) >= 0)


def test_first_order_lag_exact_for_ramp_input():
    tau, a, b, y0 = 0.08, 2e6, 1e6, 1.5e6
    t = np.linspace(0, 0.5, 37)
    y = first_order_lag(t, a + b * t, tau, y0)
    exact = a + b * (t - tau) + (y0 - a + b * tau) * np.exp(-t / tau)
    np.testing.assert_allclose(y, exact, rtol=1e-12)


def test_sensor_effects_and_determinism(reference_design):
    s = get_scenario("steady-high-load-a")
    a = simulate_rig(s, reference_design, duration_s=0.02, motion=False, seed=5)
    b = simulate_rig(s, reference_design, duration_s=0.02, motion=False, seed=5)
    c = simulate_rig(s, reference_design, duration_s=0.02, motion=False, seed=6)
    np.testing.assert_array_equal(a.pressures_pa, b.pressures_pa)
    np.testing.assert_array_equal(a.probes_m, b.probes_m)
    assert not np.array_equal(a.pressures_pa, c.pressures_pa)
    nt = len(a.transducer_names)
    err = a.pressures_pa[:, :nt] - a.transducer_true_pa
    sp = s.sensors
    bound = sp.transducer_offset_pa + sp.transducer_drift_pa_s * 0.02 + 6 * sp.transducer_noise_pa
    assert np.all(np.abs(err) < bound) and np.std(err - err.mean(axis=0)) > 0.3 * sp.transducer_noise_pa
    q = np.round(a.probes_m / sp.probe_quantum_m)
    np.testing.assert_allclose(a.probes_m, q * sp.probe_quantum_m, rtol=0, atol=1e-15)


def test_scenarios_file_and_errors():
    sc = load_scenarios()
    assert {"steady-high-load-a", "steady-high-load-b", "startup"} <= set(sc)
    assert sc["startup"].is_startup and not sc["steady-high-load-a"].is_startup
    base = {"T_evap_K": 280.0, "T_cond_K": 320.0, "speed": {"kind": "steady", "speed_hz": 60.0}}
    with pytest.raises(InputDataError, match=r"scenarios\.x\.T_cond_K"):
        scenario_from_mapping("x", {**base, "T_cond_K": 270.0})
    with pytest.raises(InputDataError, match=r"scenarios\.x\.sensors\.probe_nois"):
        scenario_from_mapping("x", {**base, "sensors": {"probe_nois_m": 1e-6}})
    with pytest.raises(InputDataError, match=r"speed\.kind"):
        scenario_from_mapping("x", {**base, "speed": {"kind": "warp"}})
    with pytest.raises(InputDataError, match="refrigerant"):
        simulate_rig(scenario_from_mapping("x", {**base, "fluid": "R999"}), duration_s=0.01, motion=False)


def test_startup_lifts_off_crank_case_and_seats(reference_design):
    """Start-up: seated on the crank case (flat, zero gap) early on, later pushed towards the fixed scroll."""
    s = get_scenario("startup")
    run = simulate_rig(s, reference_design, duration_s=0.35, ideal_sensors=True)
    cs = build_constraints(reference_design)
    fam = np.asarray(cs.family)
    psi = reference_design.wrap.phi_ie_rad - math.pi / 2 - run.crank_rad
    is_cc = fam == FAMILIES.index("crank_case")
    cc = np.array([cs.gaps_m(q, p)[is_cc].min() for q, p in zip(run.q_true, psi, strict=True)])
    on_cc = cc < 1e-9
    assert on_cc.any(), "the orbiter never reaches the crank case"
    i_on = int(np.flatnonzero(on_cc)[0])
    i_off = int(np.flatnonzero(on_cc)[-1])
    assert run.t_s[i_on] > s.speed.t_rest_s  # pushed down once the shaft turns
    assert np.all(run.q_true[i_off + 50:, 0] > run.q_true[i_on, 0] + 5e-6)  # lifted off and stays off
    assert run.p_bc_pa[-1] > run.p_bc_pa[0] * 1.2  # backchamber pressure built up
    assert run.omega_rad_s[0] == 0 and run.omega_rad_s[-1] > 0.75 * TWO_PI * 60


def test_rig_motion_starts_settled(reference_design):
    """A rig at rest has settled: the "measured" motion starts in the static equilibrium under the first sample's
    loads and stays there while the shaft is at rest with equalised, constant pressures (it used to start at
    q = 0 and fall and ring by micrometres for ~15 ms); the equilibrium is checked against the KKT conditions."""
    from orbiter_ros.model.eom import generalized_force, stiffness_matrix
    from orbiter_ros.model.rig import rig_loads

    s = get_scenario("startup")
    run = simulate_rig(s, reference_design, duration_s=0.05, ideal_sensors=True)
    rest = run.t_s < s.speed.t_rest_s
    assert rest.sum() > 20 and np.all(run.omega_rad_s[rest] == 0.0)
    q = run.q_true[rest]
    assert np.abs(q[:, 0] - q[0, 0]).max() < 1e-10  # m (the old start: 7 µm of ringing)
    assert np.abs(q[:, 1:] - q[0, 1:]).max() < 1e-9  # rad
    # K q0 = Q(q0-independent forcing) + A^T λ with λ >= 0 on the closed rows only (here: none closed)
    F, _ = rig_loads(reference_design, run.crank_rad[:1], run.omega_rad_s[:1], np.zeros(1), run.chamber_names,
                     run.chamber_p_pa[:1], run.p_bc_pa[:1])
    psi = reference_design.wrap.phi_ie_rad - math.pi / 2 - float(run.crank_rad[0])
    Q = generalized_force(reference_design, float(F[0, 0]), float(F[0, 1]), float(F[0, 2]), psi, 0.0, 0.0)
    gaps = build_constraints(reference_design).gaps_m(q[0], psi)
    assert gaps.min() > 1e-9  # no contact at rest: the equilibrium is the unconstrained one
    np.testing.assert_allclose(stiffness_matrix(reference_design) @ q[0], Q, rtol=1e-9, atol=1e-9 * np.abs(Q).max())


def test_progress_reports_the_same_motion(reference_design, monkeypatch: pytest.MonkeyPatch) -> None:
    """``simulate_rig(progress=...)`` runs the orbiter model in consecutive batches and reports each: counts rise
    to the total, and the motion is bit for bit the one-call run's."""
    from orbiter_ros.model import rig

    s = get_scenario("steady-high-load-a")
    monkeypatch.setattr(rig, "PROGRESS_POINTS", 500)  # several batches in a short run
    calls: list[tuple[int, int]] = []
    a = simulate_rig(s, reference_design, duration_s=0.06, seed=3)
    b = simulate_rig(s, reference_design, duration_s=0.06, seed=3, progress=lambda d, n: calls.append((d, n)))
    n = len(a.t_s)
    total = (n - 1) * rig.PHYSICS_OVERSAMPLE + 1
    assert len(calls) == -(-total // rig.PROGRESS_POINTS) >= 2
    assert [c[1] for c in calls] == [total] * len(calls) and calls[-1][0] == total
    assert all(x[0] < y[0] for x, y in itertools.pairwise(calls))
    np.testing.assert_array_equal(a.q_true, b.q_true)
    np.testing.assert_array_equal(a.probes_m, b.probes_m)


def test_bad_scenarios_file_is_one_line(tmp_path) -> None:
    """A scenarios file that is not YAML, or not there: one line saying what and where."""
    from orbiter_ros.model.rig import load_scenarios

    f = tmp_path / "s.yaml"
    f.write_text("scenarios: [unclosed\n")
    with pytest.raises(InputDataError, match=r"not valid YAML: .* at line 2, column 1$") as e:
        load_scenarios(f)
    assert "\n" not in str(e.value)
    with pytest.raises(InputDataError, match="cannot read scenarios: No such file"):
        load_scenarios(tmp_path / "missing.yaml")
