"""Scroll geometry against closed forms (Bell et al. 2014), exact sympy integrals and shapely polygons."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
import sympy as sp
from shapely.geometry import Point, Polygon

from orbiter_ros.errors import DesignError
from orbiter_ros.model.design import design_from_mapping, load_design
from orbiter_ros.model.geometry import ScrollGeometry, orbit_angle_rad, orbit_centre_m

PI = math.pi


@pytest.fixture(scope="module")
def geo(reference_design):
    return ScrollGeometry(reference_design.wrap)


def _closed_form_pocket_area(w, phi_hi):
    """Full-turn pocket between contacts phi_hi and phi_hi - 2 pi: pi r_b r_o (2 phi_hi - 3 pi - phi_i0 - phi_o0)."""
    return PI * w.r_b_m * w.r_o_m * (2 * phi_hi - 3 * PI - w.phi_i0_rad - w.phi_o0_rad)


def test_displacement_and_volume_ratio_closed_form(geo, reference_design):
    w = reference_design.wrap
    k = 3 * PI - 2 * w.phi_ie_rad + w.phi_i0_rad + w.phi_o0_rad
    v_disp = -2 * PI * w.height_m * w.r_b_m * w.r_o_m * k
    v_ratio = k / (-2 * w.phi_os_rad - 3 * PI + w.phi_i0_rad + w.phi_o0_rad)
    assert geo.displacement_m3 == pytest.approx(v_disp, rel=1e-9)
    assert geo.volume_ratio == pytest.approx(v_ratio, rel=1e-9)
    n_c = math.floor((w.phi_ie_rad - w.phi_os_rad - PI) / (2 * PI))
    assert geo.n_c_max == n_c
    assert geo.discharge_angle_rad == pytest.approx(w.phi_ie_rad - w.phi_os_rad - PI - 2 * PI * n_c, abs=1e-12)


def test_compression_chambers_closed_form(geo, reference_design):
    w = reference_design.wrap
    th = np.linspace(0, 2 * PI, 721)[:-1]
    cs = geo.chambers(th)
    npairs = geo.n_pairs(th)
    for k in range(1, geo.n_c_max + 1):
        phi_hi = w.phi_ie_rad - th - 2 * PI * (k - 1)
        exists = npairs >= k
        expect = np.where(exists, _closed_form_pocket_area(w, phi_hi) * w.height_m, 0.0)
        for side in (1, 2):
            v = cs.volume_m3[:, cs.column(f"c{side}.{k}")]
            np.testing.assert_allclose(v, expect, rtol=1e-9, atol=1e-15)
            dv = cs.dvolume_dcrank_m3_per_rad[:, cs.column(f"c{side}.{k}")][exists]
            np.testing.assert_allclose(dv, -2 * PI * w.height_m * w.r_b_m * w.r_o_m, rtol=1e-6)


_PH, _RB, _P0, _CX, _CY = sp.symbols("phi r_b phi_0 c_x c_y", real=True)


def _antiderivatives(orbiting):
    """Exact antiderivatives (sympy) of the Green integrands along an involute (fixed or orbiting)."""
    x = _RB * (sp.cos(_PH) + (_PH - _P0) * sp.sin(_PH))
    y = _RB * (sp.sin(_PH) - (_PH - _P0) * sp.cos(_PH))
    if orbiting:
        x, y = _CX - x, _CY - y
    dx, dy = sp.diff(x, _PH), sp.diff(y, _PH)
    prims = [sp.integrate(sp.expand(e), _PH) for e in ((x * dy - y * dx) / 2, x**2 * dy / 2, -(y**2) * dx / 2)]
    return x, y, prims


_PRIMS = {False: _antiderivatives(False), True: _antiderivatives(True)}


def _sym_region(wrap, arcs, theta):
    """Area and centroid from the exact antiderivatives along involute arcs joined by straight lines."""
    psi = wrap.phi_ie_rad - PI / 2 - theta
    ro = wrap.r_o_m
    sub = {_RB: wrap.r_b_m, _CX: ro * math.cos(psi), _CY: ro * math.sin(psi)}
    tot = [0.0, 0.0, 0.0]
    ends = []
    for scroll, which, a, b in arcs:
        x, y, prims = _PRIMS[scroll == "O"]
        s = dict(sub)
        s[_P0] = wrap.phi_i0_rad if which == "i" else wrap.phi_o0_rad
        for k, F in enumerate(prims):
            tot[k] += float(F.subs({**s, _PH: b}).evalf(30) - F.subs({**s, _PH: a}).evalf(30))
        ends.append(tuple((float(x.subs({**s, _PH: v})), float(y.subs({**s, _PH: v}))) for v in (a, b)))
    A, Sx, Sy = tot
    for k in range(len(ends)):
        (x0, y0), (x1, y1) = ends[k][1], ends[(k + 1) % len(ends)][0]
        A += (x0 * y1 - x1 * y0) / 2
        Sx += (y1 - y0) * (x0**2 + x0 * x1 + x1**2) / 6
        Sy -= (x1 - x0) * (y0**2 + y0 * y1 + y1**2) / 6
    s = 1.0 if A > 0 else -1.0
    return s * A, Sx / A, Sy / A


@pytest.mark.parametrize(("theta", "name"), [(2.0, "s1"), (5.0, "s1"), (1.0, "dd"), (4.0, "ddd"), (0.7, "c1.1")])
def test_exact_symbolic_integrals(reference_design, theta, name):
    w = reference_design.wrap
    g = ScrollGeometry(w)
    nc = g.n_c_max - (theta >= g.theta_d)
    pc = [w.phi_ie_rad - theta - 2 * PI * j for j in range(nc + 1)]
    if name == "s1":
        arcs = [("F", "i", pc[0], w.phi_ie_rad), ("O", "o", w.phi_ie_rad - PI, pc[0] - PI)]
    elif name == "c1.1":
        arcs = [("F", "i", pc[1], pc[0]), ("O", "o", pc[0] - PI, pc[1] - PI)]
    else:
        arcs = [("F", "i", pc[nc], w.phi_is_rad), ("F", "o", w.phi_os_rad, pc[nc] - PI),
                ("O", "i", pc[nc], w.phi_is_rad), ("O", "o", w.phi_os_rad, pc[nc] - PI)]
    A, gx, gy = _sym_region(w, arcs, theta)
    cs = g.chambers([theta])
    i = cs.column(name)
    assert cs.area_m2[0, i] == pytest.approx(A, rel=1e-9)
    assert cs.centroid_x_m[0, i] == pytest.approx(gx, rel=1e-9, abs=1e-12)
    assert cs.centroid_y_m[0, i] == pytest.approx(gy, rel=1e-9, abs=1e-12)


def test_against_shapely_polygons(geo):
    for th in np.linspace(0.25, 2 * PI - 0.05, 6):
        cs = geo.chambers([th])
        outl = geo.chamber_outlines(th, 0.002)
        f, o = geo.wrap_outlines(th, 0.002)
        polys = [Polygon(f), Polygon(o)]
        for name, xy in outl.items():
            P = shapely.make_valid(Polygon(xy))
            polys.append(P)
            i = cs.column(name)
            a = cs.area_m2[0, i]
            assert P.area == pytest.approx(a, rel=1e-4), (th, name)
            d = math.hypot(P.centroid.x - cs.centroid_x_m[0, i], P.centroid.y - cs.centroid_y_m[0, i])
            assert d < 1e-4 * math.sqrt(a), (th, name)
        # absent chambers have zero area; present ones have polygons
        present = {n for n in geo.names if cs.area_m2[0, cs.column(n)] > 0}
        assert present <= set(outl)
        # wraps and chambers do not overlap (the wraps never interfere): the pairwise intersections' areas, an upper
        # bound of sum(areas) - union's area (equal to 8 digits here, and 4x faster than shapely.union_all)
        a, b = shapely.STRtree(polys).query(polys, predicate="intersects")
        overlap = sum(shapely.intersection(polys[i], polys[j]).area for i, j in zip(a, b, strict=True) if i < j)
        assert overlap < 1e-6 * sum(p.area for p in polys), th


def test_conjugate_contact_and_orbit_convention(geo, reference_design):
    w = reference_design.wrap
    th = np.linspace(0, 2 * PI, 37)
    psi = orbit_angle_rad(w, th)
    np.testing.assert_allclose(psi, w.phi_ie_rad - PI / 2 - th)
    cx, cy = orbit_centre_m(w, th)
    np.testing.assert_allclose(np.hypot(cx, cy), w.r_o_m)
    # the orbiting outer involute at phi_c - pi touches the fixed inner one at phi_c = phi_ie - theta - 2 pi j
    from orbiter_ros.model.involute import involute_xy

    for j in range(geo.n_c_max):
        pc = w.phi_ie_rad - th - 2 * PI * j
        fx, fy = involute_xy(w.r_b_m, pc, w.phi_i0_rad)
        ox, oy = involute_xy(w.r_b_m, pc - PI, w.phi_o0_rad)
        np.testing.assert_allclose(cx - ox, fx, atol=1e-12)
        np.testing.assert_allclose(cy - oy, fy, atol=1e-12)


def test_volume_continuity_at_hand_overs(geo):
    eps = 1e-9
    a, b = geo.chambers([2 * PI - eps]), geo.chambers([0.0])
    assert a.area_m2[0, a.column("s1")] == pytest.approx(b.area_m2[0, b.column("c1.1")], rel=1e-6)
    assert a.area_m2[0, a.column("ddd")] == pytest.approx(b.area_m2[0, b.column("dd")], rel=1e-6)
    td = geo.discharge_angle_rad
    a, b = geo.chambers([td - eps]), geo.chambers([td])
    n = geo.n_c_max
    before = a.area_m2[0, a.column("dd")] + 2 * a.area_m2[0, a.column(f"c1.{n}")]
    assert b.area_m2[0, b.column("ddd")] == pytest.approx(before, rel=1e-6)
    assert b.area_m2[0, b.column(f"c1.{n}")] == 0.0
    assert np.all(geo.chambers(np.linspace(0, 2 * PI, 50)).area_m2[:, [geo.names.index("d1"),
                                                                       geo.names.index("d2")]] == 0)


def test_chamber_at_matches_polygons(geo):
    for th in (0.3, 2.0, 3.5, 5.5):
        for name, xy in geo.chamber_outlines(th).items():
            P = shapely.make_valid(Polygon(xy))
            rp = P.representative_point()
            assert geo.chamber_at(rp.x, rp.y, th) == name
        f, o = geo.wrap_outlines(th)
        rp = Polygon(o).representative_point()
        assert geo.chamber_at(rp.x, rp.y, th) is None  # under the orbiting wrap's tip
        rp = Polygon(f).representative_point()
        assert geo.chamber_at(rp.x, rp.y, th) is None
        assert geo.chamber_at(0.0, 0.066, th) == "sa"
        assert Polygon(o).contains(Point(rp.x, rp.y)) is False


def test_wrap_polylines_are_closed(geo):
    pl = geo.wrap_polylines(1.0)
    for xy in pl.values():
        np.testing.assert_array_equal(xy[0], xy[-1])


def test_inconsistent_inner_end_is_rejected(reference_design):
    import yaml

    from orbiter_ros.model.design import config_path

    data = yaml.safe_load(config_path("reference_compressor.yaml").read_text())
    data["wrap"]["phi_is_rad"] = 4.0  # > phi_os + pi
    with pytest.raises(DesignError, match="phi_is_rad"):
        design_from_mapping(data)
    w = dataclasses.replace(reference_design.wrap, phi_is_rad=0.1)  # < phi_os
    with pytest.raises(DesignError, match="phi_is"):
        ScrollGeometry(w)


def test_load_design_unchanged_frequencies_band():
    from orbiter_ros.model.eom import modes

    f = modes(load_design()).frequencies_hz
    assert np.all((f > 190) & (f < 270))
