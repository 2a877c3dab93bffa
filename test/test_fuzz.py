"""Property tests (hypothesis): random pressure streams, crank streams and designs through the pipeline.

The invariants, whatever the input: either the pipeline raises a clear error (a subclass of
:class:`orbiter_ros.errors.OrbiterError`: InputDataError, DesignError, SolverError) or every
output is finite, every contact force is >= 0 (λ ≥ 0, paper eq. 17) and every gap >= −tol
(the solver's penetration tolerance). Nothing else may escape (no ValueError, ZeroDivisionError,
numba/numpy errors, ...). Chunks are built in memory (orbiter_ros.records.RigChunk), no bags.
"""

from __future__ import annotations

import copy
import itertools
import math
from typing import Any

import numpy as np
import pytest
import yaml
from bad_inputs import tiled_rig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orbiter_ros.errors import OrbiterError
from orbiter_ros.model.design import Design, config_path, design_from_mapping, load_design
from orbiter_ros.pipeline import MonitorStage, Pipeline, PipelineOutput
from orbiter_ros.records import RigChunk

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                        HealthCheck.too_slow])


@pytest.fixture(scope="module")
def design() -> Design:
    return load_design()


@pytest.fixture(scope="module")
def pipe(design: Design) -> Pipeline:
    d = tiled_rig(1)
    return Pipeline(design, d.pressure_names, d.probe_names)


def fresh(pipe: Pipeline) -> Pipeline:
    """The module's pipeline with every stage back at its initial state (cheap: no table rebuild)."""
    pipe.ingest.reset()
    pipe.dynamics.reset()
    pipe.dynamics.notes.clear()
    pipe.monitor = MonitorStage(pipe.design, pipe.monitor.probe_names)
    return pipe


def check_invariants(out: PipelineOutput, design: Design) -> None:
    """Finite outputs, contact forces >= 0, gaps >= -tol."""
    tol = design.solver.penetration_tol_m * (1 + 1e-9) + 1e-15
    s = out.state
    for name, a in (("loads", out.loads.values), ("q", s.q), ("qd", s.qd), ("qdd", s.qdd),
                    ("contact_force_N", s.contact_force_N), ("tilt", out.monitor.tilt_rad),
                    ("tilt_direction", out.monitor.tilt_direction_rad), ("z_o", out.monitor.z_o_m)):
        assert np.isfinite(a).all(), name
    assert (s.contact_force_N >= 0).all(), s.contact_force_N.min()
    gaps = s.min_gap_m[np.isfinite(s.min_gap_m)]
    assert not np.isnan(s.min_gap_m).any()
    assert (gaps >= -tol).all(), gaps.min()
    if out.monitor.measured_q is not None:
        assert np.isfinite(out.monitor.measured_q).all()


def run_chunks(pipe: Pipeline, chunks: list[RigChunk], design: Design) -> str:
    """Feed the chunks; 'ok' or the OrbiterError subclass name. Anything else fails the test."""
    try:
        for c in chunks:
            check_invariants(pipe.process(c), design)
        pipe.finish()
    except OrbiterError as e:
        assert str(e).strip(), "an error must say something"
        return type(e).__name__
    return "ok"


# --------------------------------------------------------------------------------------------
# random pressure streams
# --------------------------------------------------------------------------------------------
weird = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -1e5, 1e-300, 2.1e7, 1e12]))


@st.composite
def pressure_stream(draw: Any) -> tuple[RigChunk, list[int]]:
    n = draw(st.integers(2, 60))
    d = tiled_rig(n, start=draw(st.integers(0, 2000)))
    p = d.pressures_pa.copy()
    scale = draw(st.lists(st.floats(0.3, 3.0), min_size=p.shape[1], max_size=p.shape[1]))
    p *= np.asarray(scale)
    for _ in range(draw(st.sampled_from([0, 0, 1, 2]))):
        p[draw(st.integers(0, n - 1)), draw(st.integers(0, p.shape[1] - 1))] = draw(weird)
    t = (d.stamp_ns - d.stamp_ns[0]).astype(float) * 1e-9
    chunk = RigChunk(d.stamp_ns, t, d.crank_rad, d.omega_rad_s, d.pressure_names, p, d.probe_names, d.probes_m)
    cuts = sorted(set(draw(st.lists(st.integers(1, n - 1), max_size=3))))
    return chunk, cuts


def split(c: RigChunk, cuts: list[int]) -> list[RigChunk]:
    b = [0, *cuts, len(c)]
    return [c.slice(x, y) for x, y in itertools.pairwise(b) if y > x]


@FUZZ
@given(pressure_stream())
def test_random_pressure_streams(pipe: Pipeline, design: Design, s: tuple[RigChunk, list[int]]) -> None:
    chunk, cuts = s
    outcome = run_chunks(fresh(pipe), split(chunk, cuts), design)
    p = chunk.pressures_pa
    plausible = np.isfinite(p).all() and (p > 0).all() and (p <= 2.0e7).all()
    if not plausible:  # a non-finite, non-positive or absurd pressure is always reported, never computed on
        assert outcome == "InputDataError"


# --------------------------------------------------------------------------------------------
# random crank streams (stamps, angles, speeds)
# --------------------------------------------------------------------------------------------
@st.composite
def crank_stream(draw: Any) -> list[RigChunk]:
    n = draw(st.integers(2, 40))
    d = tiled_rig(n)
    dt = np.asarray(draw(st.lists(st.one_of(st.just(925_926), st.integers(1, 20_000_000)),
                                  min_size=n - 1, max_size=n - 1)), dtype=np.int64)
    if draw(st.booleans()):  # one repeated or out-of-order stamp
        dt[draw(st.integers(0, n - 2))] = draw(st.integers(-2_000_000, 0))
    stamps = d.stamp_ns[0] + np.concatenate([[0], np.cumsum(dt)])
    mode = draw(st.sampled_from(["recorded", "random", "stopped", "jumps"]))
    th, om = d.crank_rad.copy(), d.omega_rad_s.copy()
    if mode == "random":
        th = np.asarray(draw(st.lists(st.floats(0.0, 2 * math.pi, exclude_max=True), min_size=n, max_size=n)))
        om = np.asarray(draw(st.lists(st.floats(0.0, 800.0), min_size=n, max_size=n)))
    elif mode == "stopped":
        k = draw(st.integers(0, n - 1))
        th[k:], om[k:] = th[k], 0.0
    elif mode == "jumps":
        k = draw(st.integers(1, n - 1))
        th[k:] = np.mod(th[k:] + draw(st.floats(-math.pi, math.pi)), 2 * math.pi)
    for _ in range(draw(st.integers(0, 2))):
        which = draw(st.sampled_from(["th", "om"]))
        (th if which == "th" else om)[draw(st.integers(0, n - 1))] = draw(weird)
    t = (stamps - stamps[0]).astype(float) * 1e-9
    c = RigChunk(stamps, t, th, om, d.pressure_names, d.pressures_pa, d.probe_names, d.probes_m)
    cuts = sorted(set(draw(st.lists(st.integers(1, n - 1), max_size=2))))
    return split(c, cuts)


@FUZZ
@given(crank_stream())
def test_random_crank_streams(pipe: Pipeline, design: Design, chunks: list[RigChunk]) -> None:
    outcome = run_chunks(fresh(pipe), chunks, design)
    st_ns = np.concatenate([c.stamp_ns for c in chunks])
    om = np.concatenate([c.omega_rad_s for c in chunks])
    th = np.concatenate([c.crank_rad for c in chunks])
    if ((np.diff(st_ns) <= 0).any() or not np.isfinite(om).all() or (om < 0).any() or not np.isfinite(th).all()
            or (th < -1e-9).any() or (th > 2 * math.pi + 1e-9).any()):
        assert outcome != "ok"  # bad stamps, NaN, negative speed, unwrapped angle: reported (an earlier
        # chunk may already have stopped the solver with a SolverError)


# --------------------------------------------------------------------------------------------
# random designs
# --------------------------------------------------------------------------------------------
_REF = yaml.safe_load(config_path("reference_compressor.yaml").read_text())
_KNOBS = [  # (dotted path, a strategy of values for it: plausible and not)
    ("seals[0].stiffness_N_per_m2", st.floats(-1e7, 1e9)),
    ("seals[1].stiffness_N_per_m2", st.floats(1e3, 1e9)),
    ("seals[0].damping_Ns_per_m2", st.floats(-10.0, 1e5)),
    ("contacts.crank_case.clearance_m", st.floats(-1e-5, 2e-4)),
    ("contacts.hub.clearance_m", st.floats(-1e-6, 1e-4)),
    ("contacts.tip.orbiting_relief_inner_m", st.floats(-1e-6, 2e-5)),
    ("wrap.height_m", st.one_of(st.floats(0.005, 0.05), st.just(float("nan")))),
    ("wrap.phi_o0_rad", st.floats(-4.0, 0.5)),
    ("wrap.phi_is_rad", st.floats(-0.5, 3.5)),
]


def _set(data: dict[str, Any], path: str, value: Any) -> None:
    node: Any = data
    parts = path.replace("]", "").replace("[", ".").split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node[p]
    node[int(parts[-1]) if parts[-1].isdigit() else parts[-1]] = value


@st.composite
def design_mapping(draw: Any) -> dict[str, Any]:
    data = copy.deepcopy(_REF)
    for path, strat in draw(st.lists(st.sampled_from(_KNOBS), min_size=1, max_size=3, unique_by=lambda k: k[0])):
        _set(data, path, draw(strat))
    return data


_CHAMBER_RUN: dict[str, Any] = {}


@settings(max_examples=30, deadline=None)
@given(design_mapping())
def test_random_designs(data: dict[str, Any]) -> None:
    """A random design either is rejected (DesignError naming the field) or replays cleanly/with a clear error."""
    from orbiter_ros.model.geometry import geometry_of
    from orbiter_ros.model.loads import synthetic_chamber_pressures

    try:
        d = design_from_mapping(data, source="fuzz.yaml")
    except OrbiterError as e:
        assert "fuzz.yaml" in str(e) or "invalid design" in str(e)
        return
    n = 60
    try:
        g = geometry_of(d)
        th = np.mod(np.arange(n) * (2 * math.pi / 18), 2 * math.pi)
        pc = synthetic_chamber_pressures(d, th, 1.0e6, 3.4e6)
        names = (*g.names, "backchamber")
        p = np.column_stack([pc[k] for k in g.names] + [np.full(n, 2.0e6)])
        stamps = (np.arange(n) * 925_926).astype(np.int64)
        chunk = RigChunk(stamps, stamps * 1e-9, th, np.full(n, 2 * math.pi * 60), names, p)
        pipe = Pipeline(d, names, (), source="chambers")
        out = pipe.process(chunk)
    except OrbiterError as e:
        assert str(e).strip()
        return
    check_invariants(out, d)
