"""Gas loads: hand cases, virtual work, independent polyline integration, hub balance, transducers, bad input."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import shapely
from matplotlib.path import Path
from shapely.geometry import Polygon

from orbiter_ros.errors import InputDataError
from orbiter_ros.model.eom import orbit_centre_acceleration
from orbiter_ros.model.geometry import orbit_angle_rad, orbit_centre_m
from orbiter_ros.model.loads import LoadModel, synthetic_chamber_pressures

PI = math.pi


@pytest.fixture(scope="module")
def lm(reference_design):
    return LoadModel(reference_design)


def _uniform(lm, p, n):
    return {c: np.full(n, p) for c in lm.channels[:-1]}


def test_uniform_pressure_on_baseplate_top(lm, reference_design):
    th = np.linspace(0, 2 * PI, 97)
    p = 2.5e5
    ls = lm.from_chamber_pressures(th, _uniform(lm, p, th.size), 0.0)
    top = [ls.contributions[k] for k in ("gas_axial", "wrap_tips")]
    R = reference_design.body.baseplate_radius_m
    np.testing.assert_allclose(sum(c.Fz_N for c in top), -p * PI * R**2, rtol=1e-9)
    for m in ("Mx_Nm", "My_Nm"):
        np.testing.assert_allclose(sum(getattr(c, m) for c in top), 0.0, atol=1e-9 * p * PI * R**3)
    g = ls.contributions["gas_inplane"]
    for m in ("Fx_N", "Fy_N", "Mz_Nm", "Mx_Nm", "My_Nm"):
        np.testing.assert_allclose(getattr(g, m), 0.0, atol=1e-9 * p * R * reference_design.wrap.height_m)
    # the same pressure below too: no net axial load
    ls = lm.from_chamber_pressures(th, _uniform(lm, p, th.size), p)
    np.testing.assert_allclose(ls.contributions["backchamber"].Fz_N, p * PI * R**2, rtol=1e-12)
    np.testing.assert_allclose(ls.total.Fz_N, 0.0, atol=1e-9 * p * PI * R**2)


def test_one_loaded_chamber_moment_about_O_o(lm, reference_design):
    """gas_axial of c1.1 alone = -p A at its centroid; A, centroid from a shapely polygon; sign checks."""
    g = lm.geometry
    p = 1.0e6
    for th in (0.4, 2.2, 4.0):
        pres = _uniform(lm, 0.0, 1)
        pres["c1.1"] = np.array([p])
        ls = lm.from_chamber_pressures([th], pres, 0.0)
        P = shapely.make_valid(Polygon(g.chamber_outlines(th, 0.002)["c1.1"]))
        cx, cy = (float(v) for v in orbit_centre_m(reference_design.wrap, th))
        Fz = -p * P.area
        x, y = P.centroid.x - cx, P.centroid.y - cy  # orbiter frame, about O_o
        ga = ls.contributions["gas_axial"]
        assert ga.Fz_N[0] == pytest.approx(Fz, rel=1e-4)
        assert ga.Mx_Nm[0] == pytest.approx(y * Fz, rel=1e-3, abs=1e-4 * abs(Fz) * 0.06)
        assert ga.My_Nm[0] == pytest.approx(-x * Fz, rel=1e-3, abs=1e-4 * abs(Fz) * 0.06)
        assert ga.Fz_N[0] < 0  # gas pushes the orbiter away from the fixed scroll (-z)
        # in-plane flank force acts at z = t_bp + h/2: M = (-z Fy, z Fx)
        gi = ls.contributions["gas_inplane"]
        z = reference_design.body.baseplate_thickness_m + reference_design.wrap.height_m / 2
        assert gi.Mx_Nm[0] == pytest.approx(-z * gi.Fy_N[0], rel=1e-12)
        assert gi.My_Nm[0] == pytest.approx(z * gi.Fx_N[0], rel=1e-12)


def test_virtual_work_of_compression_chambers(reference_design):
    """F_k . dc/dtheta = p dV_k/dtheta for a wall-bounded pocket, i.e. F_t = dV/dtheta / r_o (tangential).

    A 0.05° table keeps the linear-interpolation error of the rotating force (~(dθ)²/8) below 1e-6.
    """
    lm = LoadModel(reference_design, step_deg=0.05)
    w = reference_design.wrap
    th = np.linspace(0.01, 2 * PI - 0.01, 41)
    dV = lm.geometry.chambers(th).dvolume_dcrank_m3_per_rad
    for name in ("c1.1", "c2.1", "c1.2", "c2.2"):
        pres = _uniform(lm, 0.0, th.size)
        pres[name] = np.ones(th.size)
        gi = lm.from_chamber_pressures(th, pres, 0.0).contributions["gas_inplane"]
        ex = dV[:, lm.geometry.names.index(name)] != 0
        np.testing.assert_allclose(gi.Ft_N[ex] * w.r_o_m, dV[ex, lm.geometry.names.index(name)], rtol=1e-6)
        np.testing.assert_allclose(gi.Ft_N[ex], -2 * PI * w.r_b_m * w.height_m, rtol=1e-6)
        np.testing.assert_allclose(gi.Fr_N[ex], 0.0, atol=1e-9)


def test_flank_forces_against_polyline_integration(lm, reference_design):
    """Sum of -p n ds h over the sampled orbiting-wrap outline, each segment's pressure from the polygon it faces."""
    d = reference_design
    g = lm.geometry
    h = d.wrap.height_m
    for th in (0.5, 3.3, 5.2):
        pres = synthetic_chamber_pressures(d, [th], 1.0e6, 3.0e6, 1.1)
        ls = lm.from_chamber_pressures([th], pres, 0.0).contributions["gas_inplane"]
        o = g.wrap_outlines(th, 0.002)[1]
        a = o
        b = np.roll(o, -1, axis=0)
        t = b - a
        ds = np.hypot(t[:, 0], t[:, 1])
        keep = ds > 0
        a, t, ds = a[keep], t[keep], ds[keep]
        sgn = 1.0 if np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1]) > 0 else -1.0
        n = sgn * np.column_stack([t[:, 1], -t[:, 0]]) / ds[:, None]  # outward normal
        mid = a + 0.5 * t + 1e-7 * n  # tiny offset: the gap closes at the contact points
        p = np.full(len(mid), pres["sa"][0])
        for name, poly in g.chamber_outlines(th, 0.002).items():
            inside = Path(poly).contains_points(mid)
            p[inside] = pres[name][0]
        # next to a contact point the offset point can fall into the fixed wrap: take the nearest valid one
        bad = g.in_fixed_wrap(mid[:, 0], mid[:, 1])
        good = np.flatnonzero(~bad)
        near = good[np.clip(np.searchsorted(good, np.flatnonzero(bad)), 0, good.size - 1)]
        p[bad] = p[near]
        dF = -(p * ds * h)[:, None] * n
        F = dF.sum(axis=0)
        cx, cy = (float(v) for v in orbit_centre_m(d.wrap, th))
        r = a + 0.5 * t - np.array([cx, cy])
        Mz = np.sum(r[:, 0] * dF[:, 1] - r[:, 1] * dF[:, 0])
        scale = np.hypot(*F)
        assert ls.Fx_N[0] == pytest.approx(F[0], abs=3e-3 * scale)
        assert ls.Fy_N[0] == pytest.approx(F[1], abs=3e-3 * scale)
        m_scale = np.sum(np.abs(r[:, 0] * dF[:, 1] - r[:, 1] * dF[:, 0]))  # Mz is a small difference
        assert ls.Mz_Nm[0] == pytest.approx(Mz, abs=1e-3 * m_scale)
        assert ls.Ft_N[0] < 0  # the gas opposes the orbiting motion


def test_hub_balances_inplane_with_inertia(lm, reference_design):
    d = reference_design
    th = np.linspace(0, 2 * PI, 25)
    w, a = 300.0, 50.0
    ls = lm.from_chamber_pressures(th, synthetic_chamber_pressures(d, th, 1e6, 3e6), 2e6, omega_rad_s=w,
                                   alpha_rad_s2=a)
    ax, ay = orbit_centre_acceleration(d.wrap.r_o_m, orbit_angle_rad(d, th), -w, -a)
    hub, gas = ls.contributions["hub"], ls.contributions["gas_inplane"]
    m = d.mass.m_kg
    np.testing.assert_allclose(hub.Fx_N + gas.Fx_N, m * ax, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(hub.Fy_N + gas.Fy_N, m * ay, rtol=1e-9, atol=1e-9)
    z = -d.body.hub_length_m / 2
    np.testing.assert_allclose(hub.Mx_Nm, -z * hub.Fy_N, rtol=1e-12)
    np.testing.assert_allclose(hub.My_Nm, z * hub.Fx_N, rtol=1e-12)
    tot = sum(ls.contributions[k].Fz_N for k in ls.contributions)
    np.testing.assert_allclose(ls.total.Fz_N, tot, rtol=1e-12)
    psi = orbit_angle_rad(d, th)
    np.testing.assert_allclose(gas.Fr_N, gas.Fx_N * np.cos(psi) + gas.Fy_N * np.sin(psi), rtol=1e-9, atol=1e-9)


def test_tables_match_finer_tables(reference_design, lm):
    fine = LoadModel(reference_design, step_deg=0.05)
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * PI, 200)
    pres = synthetic_chamber_pressures(reference_design, th, 1e6, 3e6)
    a = lm.from_chamber_pressures(th, pres, 2e6).array
    b = fine.from_chamber_pressures(th, pres, 2e6).array
    scale = np.abs(b).max(axis=0, keepdims=True) + 1e-9
    assert np.max(np.abs(a - b) / scale) < 1e-4


def test_transducer_reconstruction_exact_for_linear_age_profile(lm):
    """Pressure linear in pocket age: direct readings exact, interpolated chambers exact within the covered ages."""
    tm = lm.transducers
    th = np.linspace(0, 2 * PI, 721)[:-1]

    def p_of_age(age):
        return 1.0e6 + 1.0e5 * age

    true = np.column_stack([p_of_age(tm.ages_rad(i, th)) for i in range(len(tm.channels))])
    readings = {}
    for k, name in enumerate(tm.names):
        ix = tm.chamber_index(k, th)
        readings[name] = np.where(ix >= 0, true[np.arange(th.size), np.maximum(ix, 0)], 7.0e6)  # covered: junk
    rec = tm.chamber_pressures(th, readings)
    cov = tm.coverage()
    allages = np.concatenate([tm.ages_rad(tm.chamber_index(k, th)[tm.chamber_index(k, th) >= 0],
                                          th[tm.chamber_index(k, th) >= 0]) for k in range(len(tm.names))])
    lo, hi = allages.min() + math.radians(0.5), allages.max() - math.radians(0.5)  # one age bin inside the ends
    for i in range(len(tm.channels)):
        ages = tm.ages_rad(i, th)
        inside = (ages >= lo) & (ages <= hi)
        np.testing.assert_allclose(rec[inside, i], true[inside, i], rtol=1e-9)
    assert "dd" in cov["never_seen"]
    assert any(stage == "dd" for stage, _, _ in cov["uncovered"])
    # a covered transducer's junk reading is never used
    assert rec.max() < 7.0e6


def test_from_transducers_with_history_streaming(lm):
    tm = lm.transducers
    th = np.linspace(0, 4 * PI, 1441)[:-1]
    p = {n: np.full(th.size, 1.5e6) for n in tm.names}
    hist = None
    from orbiter_ros.model.loads import AgeHistory

    hist = AgeHistory(tm.n_bins)
    batch = lm.from_transducers(th, p, 2e6)
    for k in range(0, th.size, 97):
        one = lm.from_transducers(th[k:k + 1], {n: v[k:k + 1] for n, v in p.items()}, 2e6, history=hist)
        assert one.total.Fz_N[0] == pytest.approx(batch.total.Fz_N[k], rel=1e-12)


@pytest.mark.parametrize(("bad", "match"), [
    ({"c1.1": [1e6, np.nan]}, r"p_c1\.1_pa', row 1.*not finite"),
    ({"c1.1": [1e6, -5.0]}, r"p_c1\.1_pa', row 1.*negative"),
    ({"c9.1": [1e6, 1e6]}, "unknown chamber 'c9.1'"),
])
def test_bad_chamber_input(lm, bad, match):
    pres = {c: np.full(2, 1e6) for c in ("s1", "c1.1", "c1.2", "dd")}
    pres.update({k: np.asarray(v) for k, v in bad.items()})
    with pytest.raises(InputDataError, match=match):
        lm.from_chamber_pressures([0.1, 0.2], pres, 1e6)


def test_bad_crank_and_transducer_input(lm):
    pres = {c: np.full(2, 1e6) for c in ("s1", "c1.1", "c1.2", "dd")}
    with pytest.raises(InputDataError, match=r"crank_rad', row 1"):
        lm.from_chamber_pressures([0.1, np.inf], pres, 1e6)
    with pytest.raises(InputDataError, match=r"p_backchamber_pa', row 0"):
        lm.from_chamber_pressures([0.1, 0.2], pres, [np.nan, 1e6])
    with pytest.raises(InputDataError, match="unknown transducer 'tx'"):
        lm.from_transducers([0.1], {"tx": [1e6]}, 1e6)
    with pytest.raises(InputDataError, match="missing pressure for chamber"):
        lm.from_chamber_pressures([0.1], {"c1.1": [1e6]}, 1e6)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "orbiter_ros", *args], capture_output=True, text=True, timeout=300)


def test_cli_loads_roundtrip_and_errors(tmp_path):
    pcsv, out, png = tmp_path / "p.csv", tmp_path / "loads.csv", tmp_path / "loads.png"
    r = _cli("loads", "--synthetic", "--step-deg", "5", "--write-pressures", str(pcsv), "--out", str(out),
             "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000
    header = out.read_text().splitlines()[0].split(",")
    assert header[:7] == ["crank_rad", "Fz_N", "Mx_Nm", "My_Nm", "Fr_N", "Ft_N", "Mz_Nm"]
    first = np.loadtxt(out, delimiter=",", skiprows=1)
    r = _cli("loads", "--pressures", str(pcsv), "--out", str(out))
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(np.loadtxt(out, delimiter=",", skiprows=1), first, rtol=1e-7)
    lines = pcsv.read_text().splitlines()
    cols = lines[0].split(",")
    row = lines[3].split(",")
    row[cols.index("p_c1.1_pa")] = "nan"
    lines[3] = ",".join(row)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    r = _cli("loads", "--pressures", str(bad))
    assert r.returncode == 2 and "p_c1.1_pa" in r.stderr and "row 2" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("crank_rad,p_zz_pa,p_backchamber_pa\n0,1e6,1e6\n")
    r = _cli("loads", "--pressures", str(bad))
    assert r.returncode == 2 and "p_zz_pa" in r.stderr


def test_cli_geometry(tmp_path):
    out, png = tmp_path / "chambers.csv", tmp_path / "wraps.png"
    r = _cli("geometry", "--step-deg", "10", "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert "built-in volume ratio" in r.stdout
    rows = out.read_text().splitlines()
    assert rows[0].startswith("crank_rad,chamber,area_m2,centroid_x_m,centroid_y_m")
    assert png.stat().st_size > 10_000


def test_loads_from_wrench_inverts_the_loads_topic(reference_design):
    """``/orbiter/loads`` carries Fx, Fy, Fz, Mx, My, Mz; ``outputs.loads_from_wrench`` gives back the ingest stage's
    eight columns, F_r and F_t included (which the load model computes from the gas forces itself), on a bundled
    bag's samples."""
    from pathlib import Path as FsPath

    from orbiter_ros import outputs
    from orbiter_ros.adapters.bag import RigBagStream
    from orbiter_ros.pipeline import IngestStage
    from orbiter_ros.records import LOAD_COLUMNS

    bag = FsPath(__file__).resolve().parent.parent / "bags" / "startup"
    rig = next(iter(RigBagStream(bag, chunk_samples=800)))
    lo = IngestStage(reference_design, rig.pressure_names).process(rig)
    back = outputs.loads_from_wrench(lo.stamp_ns, lo.t_s, lo.crank_rad, lo.omega_rad_s, outputs.wrench_fields(lo),
                                     reference_design.wrap.phi_ie_rad)
    scale = np.abs(lo.values).max(axis=0)
    assert np.all(scale[[LOAD_COLUMNS.index(c) for c in ("Fr_N", "Ft_N")]] > 1.0)  # not trivially zero
    np.testing.assert_allclose(back.values, lo.values, rtol=0, atol=1e-12 * scale.max())
