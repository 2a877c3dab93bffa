"""The design loader: every kind of invalid design gives an error naming the field."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from orbiter_ros.errors import DesignError
from orbiter_ros.model.design import (
    config_path,
    design_from_mapping,
    load_design,
    mass_properties_from_geometry,
)

GIVEN_MASS = {"mass_kg": 1.3, "cg_m": [0.001, 0.0005, 0.0067],
              "inertia_kgm2": {"I_xx": 1.5e-3, "I_yy": 1.5e-3, "I_xy": 3.0e-5}}


def reference_mapping() -> dict[str, Any]:
    return yaml.safe_load(config_path("reference_compressor.yaml").read_text())


def mutate(path: str, value: Any, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """Set (or delete, with value=...) a dotted path like 'seals[1].stiffness_N_per_m2'."""
    data = copy.deepcopy(base if base is not None else reference_mapping())
    node: Any = data
    parts = path.replace("]", "").replace("[", ".").split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node[p]
    last = parts[-1]
    if value is ...:
        del node[int(last) if last.isdigit() else last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return data


def with_given_mass(**over: Any) -> dict[str, Any]:
    d = reference_mapping()
    mp = copy.deepcopy(GIVEN_MASS)
    mp.update(over)
    d["orbiter"]["mass_properties"] = mp
    return d


CASES = [
    # (description, mapping, field named in the error, words in the reason)
    ("missing key", mutate("wrap.height_m", ...), "wrap.height_m", "missing"),
    ("unknown key", mutate("wrap.heigth_m", 0.02), "wrap.heigth_m", "unknown"),
    ("wrong type", mutate("seals[0].radius_m", "32 mm"), "seals[0].radius_m", "number"),
    ("string units", mutate("wrap.base_circle_radius_m", [1, 2]), "wrap.base_circle_radius_m", "number"),
    ("negative stiffness", mutate("seals[1].stiffness_N_per_m2", -6.0e6), "seals[1].stiffness_N_per_m2", "> 0"),
    ("zero stiffness", mutate("seals[0].stiffness_N_per_m2", 0.0), "seals[0].stiffness_N_per_m2", "> 0"),
    ("negative damping", mutate("seals[0].damping_Ns_per_m2", -1.0), "seals[0].damping_Ns_per_m2", ">= 0"),
    ("negative clearance", mutate("contacts.crank_case.clearance_m", -1e-6), "contacts.crank_case.clearance_m", ">= 0"),
    ("negative tip relief", mutate("contacts.tip.orbiting_relief_inner_m", -2e-6),
     "contacts.tip.orbiting_relief_inner_m", ">= 0"),
    ("negative hub clearance", mutate("contacts.hub.clearance_m", -2e-6), "contacts.hub.clearance_m", ">= 0"),
    ("non-positive mass", with_given_mass(mass_kg=0.0), "orbiter.mass_properties.mass_kg", "> 0"),
    ("negative mass", with_given_mass(mass_kg=-1.0), "orbiter.mass_properties.mass_kg", "> 0"),
    ("mass matrix not PD",
     with_given_mass(cg_m=[0.0, 0.0, 0.0], inertia_kgm2={"I_xx": 1e-3, "I_yy": 1e-3, "I_xy": 2e-3}),
     "orbiter.mass_properties", "positive definite"),
    ("mass matrix not PD via CG", with_given_mass(cg_m=[0.05, 0.0, 0.0]), "orbiter.mass_properties",
     "positive definite"),
    ("inconsistent involute angles: thickness", mutate("wrap.phi_o0_rad", 0.5), "wrap.phi_o0_rad", "inconsistent"),
    ("inconsistent involute angles: orbit radius", mutate("wrap.phi_o0_rad", -3.5), "wrap.phi_o0_rad",
     "orbiting radius"),
    ("inconsistent involute angles: end", mutate("wrap.phi_ie_rad", 6.0), "wrap.phi_ie_rad", "inconsistent"),
    ("inconsistent involute angles: start", mutate("wrap.phi_is_rad", -0.5), "wrap.phi_is_rad", "inconsistent"),
    ("non-finite", mutate("wrap.height_m", float("nan")), "wrap.height_m", "finite"),
    ("seal off the baseplate", mutate("seals[1].radius_m", 0.2), "seals[1].radius_m", "outside"),
    ("no seals", mutate("seals", []), "seals", "1-3"),
    ("no mass source", mutate("orbiter.density_kg_m3", ...), "orbiter.mass_properties", "density"),
    ("bad gravity", mutate("gravity.acceleration_m_s2", [0, -9.8]), "gravity.acceleration_m_s2", "3 numbers"),
    ("bad scheme", mutate("solver.scheme", "euler"), "solver.scheme", "one of"),
    ("impact location not a boolean", mutate("solver.locate_impacts", "yes"), "solver.locate_impacts",
     "true or false"),
    ("too few probes", mutate("instrumentation.probes", [{"name": "p1", "x_m": 0.05, "y_m": 0.0}]),
     "instrumentation.probes", "at least 3"),
    ("hub larger than baseplate", mutate("orbiter.hub_outer_radius_m", 0.1), "orbiter.hub_outer_radius_m", "smaller"),
]


@pytest.mark.parametrize(("what", "data", "field", "words"), CASES, ids=[c[0] for c in CASES])
def test_invalid_design_names_field(what: str, data: dict[str, Any], field: str, words: str) -> None:
    with pytest.raises(DesignError) as ei:
        design_from_mapping(data, "bad.yaml")
    assert ei.value.field == field, str(ei.value)
    assert words in ei.value.reason, str(ei.value)
    assert "bad.yaml" in str(ei.value) and field in str(ei.value)


def test_reference_design_loads_with_si_values() -> None:
    d = load_design()
    assert d.wrap.thickness_m == pytest.approx(0.0042)
    assert d.wrap.r_o_m == pytest.approx(math.pi * 0.003 - 0.0042)
    assert d.gravity_m_s2 == (0.0, 0.0, -9.80665)
    assert d.mass.source == "geometry"


def test_given_mass_properties_are_used() -> None:
    d = design_from_mapping(with_given_mass())
    assert d.mass.m_kg == 1.3 and d.mass.I_xy_kgm2 == 3.0e-5 and d.mass.source == "given"


def test_mass_from_geometry_disc_closed_form() -> None:
    """Baseplate disc + hub tube alone (wrap of negligible height) against closed forms."""
    d = load_design()
    from dataclasses import replace

    rho = 7000.0
    thin = replace(d.wrap, height_m=1e-12)
    mp = mass_properties_from_geometry(thin, d.body, rho)
    b = d.body
    m_disc = rho * math.pi * b.baseplate_radius_m**2 * b.baseplate_thickness_m
    a_hub = math.pi * (b.hub_outer_radius_m**2 - b.hub_inner_radius_m**2)
    m_hub = rho * a_hub * b.hub_length_m
    assert mp.m_kg == pytest.approx(m_disc + m_hub, rel=1e-9)
    zc = (m_disc * b.baseplate_thickness_m / 2 - m_hub * b.hub_length_m / 2) / (m_disc + m_hub)
    assert mp.e_cz_m == pytest.approx(zc, rel=1e-9)
    ixx = (m_disc * (b.baseplate_radius_m**2 / 4 + b.baseplate_thickness_m**2 / 3)
           + m_hub * ((b.hub_outer_radius_m**2 + b.hub_inner_radius_m**2) / 4 + b.hub_length_m**2 / 3))
    assert mp.I_xx_kgm2 == pytest.approx(ixx, rel=1e-9)
    assert abs(mp.I_xy_kgm2) < 1e-9 * ixx


def test_mass_from_geometry_wrap_against_shapely() -> None:
    """The wrap's area and centroid from Green's theorem against shapely's polygon."""
    from shapely.geometry import Polygon

    from orbiter_ros.model.involute import wrap_outline_xy

    d = load_design()
    w = d.wrap
    xy = -wrap_outline_xy(w.r_b_m, w.phi_i0_rad, w.phi_is_rad, w.phi_ie_rad, w.phi_o0_rad, w.phi_os_rad)
    poly = Polygon(xy)
    assert poly.is_valid
    rho = 7100.0
    base = mass_properties_from_geometry(w, d.body, rho)
    from dataclasses import replace

    nowrap = mass_properties_from_geometry(replace(w, height_m=1e-12), d.body, rho)
    m_wrap = base.m_kg - nowrap.m_kg
    assert m_wrap == pytest.approx(rho * poly.area * w.height_m, rel=1e-6)
    cx = (base.m_kg * base.e_cx_m - nowrap.m_kg * nowrap.e_cx_m) / m_wrap
    assert cx == pytest.approx(poly.centroid.x, rel=1e-6)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orbiter_ros", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("case", [CASES[4], CASES[12], CASES[14], CASES[1]], ids=lambda c: c[0])
def test_cli_rejects_bad_design_without_traceback(tmp_path: Path, case: tuple[Any, ...]) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(case[1]))
    p = _cli("modes", "--config", str(f))
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and case[2] in p.stderr


def test_cli_rejects_unreadable_and_non_yaml(tmp_path: Path) -> None:
    f = tmp_path / "x.yaml"
    f.write_text("wrap: [unclosed\n")
    p = _cli("modes", "--config", str(f))
    assert p.returncode == 2 and "YAML" in p.stderr and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "at line 2, column 1" in lines[0], p.stderr  # one line, with where (not yaml's excerpt)
    assert lines[0] == f"orbiter modes: error: {f}: not valid YAML: expected ',' or ']', but got '<stream end>' at " \
        "line 2, column 1", lines[0]  # the file is not called a design field ("invalid design field '<file>'")
    p = _cli("modes", "--config", str(tmp_path / "missing.yaml"))
    assert p.returncode == 2
    assert p.stderr == f"orbiter modes: error: {tmp_path / 'missing.yaml'}: cannot read design file: No such file or " \
        "directory\n", p.stderr
