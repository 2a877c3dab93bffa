"""Causal transducer reconstruction: direct readings, the age curve, chunking independence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orbiter_ros.model.design import Design
from orbiter_ros.model.loads import LoadModel, synthetic_chamber_pressures
from orbiter_ros.model.reconstruct import CausalReconstruction


@pytest.fixture(scope="module")
def setup(reference_design: Design):
    lm = LoadModel(reference_design)
    tm = lm.transducers
    n_rev, per_rev = 4, 180
    th = (np.arange(n_rev * per_rev) * (2 * math.pi / per_rev)) % (2 * math.pi)
    true = synthetic_chamber_pressures(reference_design, th, 8.0e5, 3.0e6, 1.1)
    names = tm.names
    P = np.zeros((th.size, len(tm.channels)))
    for j, c in enumerate(tm.channels):
        P[:, j] = true.get(c, np.nan)
    # each transducer reads the true pressure of the chamber over it (suction where covered)
    ptr = np.empty((th.size, len(names)))
    for i in range(len(names)):
        ix = tm.chamber_index(i, th)
        ptr[:, i] = np.where(ix >= 0, P[np.arange(th.size), np.maximum(ix, 0)], 8.0e5)
    areas = tm.geometry.chamber_areas_m2(th)
    present = np.column_stack([areas[c] > 0 if c in areas else np.zeros(th.size, bool) for c in tm.channels])
    return tm, th, P, ptr, per_rev, present


def test_direct_readings_are_exact(setup) -> None:
    tm, th, _P, ptr, _, _ = setup
    out = CausalReconstruction(tm, tm.names).pressures(th, ptr, np.full(th.size, 8.0e5))
    for i in range(len(tm.names)):
        ix = tm.chamber_index(i, th)
        ok = ix >= 0
        np.testing.assert_array_equal(out[np.flatnonzero(ok), ix[ok]], ptr[ok, i])


def test_reconstructed_chambers_follow_the_compression_curve(setup) -> None:
    """After one revolution every chamber is within 0.1 % of the discharge pressure of the truth."""
    tm, th, P, ptr, per_rev, present = setup
    out = CausalReconstruction(tm, tm.names).pressures(th, ptr, np.full(th.size, 8.0e5))
    later = slice(2 * per_rev, None)
    m = present[later] & np.isfinite(P[later])
    err = np.abs(out[later] - P[later])[m]
    assert m.sum() > 1000 and err.max() <= 1e-3 * 3.0e6, err.max()
    # and the non-causal whole-record reconstruction of TransducerMap agrees to the same level
    ref = tm.chamber_pressures(th[later], {n: ptr[later, i] for i, n in enumerate(tm.names)})
    assert np.abs(out[later] - ref)[m].max() <= 0.03 * 3.0e6


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_independent_of_chunking(setup, chunk: int) -> None:
    tm, th, _, ptr, _, _ = setup
    fb = np.full(th.size, 8.0e5)
    whole = CausalReconstruction(tm, tm.names).pressures(th, ptr, fb)
    r = CausalReconstruction(tm, tm.names)
    parts = [r.pressures(th[a:a + chunk], ptr[a:a + chunk], fb[a:a + chunk]) for a in range(0, th.size, chunk)]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_causal(setup) -> None:
    """Changing a later reading never changes an earlier result."""
    tm, th, _, ptr, per_rev, _ = setup
    fb = np.full(th.size, 8.0e5)
    a = CausalReconstruction(tm, tm.names).pressures(th, ptr, fb)
    p2 = ptr.copy()
    p2[per_rev * 2 + 5:] *= 1.5
    b = CausalReconstruction(tm, tm.names).pressures(th, p2, fb)
    np.testing.assert_array_equal(a[:per_rev * 2 + 5], b[:per_rev * 2 + 5])
    assert not np.array_equal(a[per_rev * 2 + 5:], b[per_rev * 2 + 5:])


def test_interp1_equals_numpy_interp() -> None:
    """The kernel's allocation-free scalar interpolation gives np.interp's bits (ends, knots, NaN, flat runs)."""
    from orbiter_ros.model.reconstruct import _interp1

    rng = np.random.default_rng(7)
    checked = 0
    for trial in range(2000):
        n = int(rng.integers(1, 25))
        xp = np.sort(rng.uniform(0.0, 10.0, n))
        fp = np.full(n, 3.0) if trial % 7 == 0 else rng.normal(size=n)
        pad_x, pad_f = np.append(xp, 99.0), np.append(fp, 7.0)  # the kernel passes longer buffers and n
        for x in [*rng.uniform(-1.0, 11.0, 4), *xp[:2], xp[-1], np.nan]:
            want, got = np.interp(x, xp, fp), _interp1(float(x), pad_x, pad_f, n)
            assert got == want or (np.isnan(got) and np.isnan(want)), (x, n)
            checked += 1
    assert checked > 10000



@pytest.fixture(scope="module")
def startup(reference_design: Design):
    """The rig model's start-up (rest, ramp to 60 Hz over 0.1-0.45 s, pressures building with a 0.6 s lag), 1.2 s:
    the ingest stage's axial load and the true one (the rig's per-chamber pressures through ``LoadModel``)."""
    from orbiter_ros.model.rig import get_scenario, rig_loads, simulate_rig
    from orbiter_ros.pipeline import IngestStage
    from orbiter_ros.records import RigChunk

    run = simulate_rig(get_scenario("startup"), reference_design, duration_s=1.2, motion=False)
    rig = RigChunk(run.stamp_ns, run.t_s, run.crank_rad, run.omega_rad_s, run.pressure_names, run.pressures_pa)
    fz = IngestStage(reference_design, run.pressure_names).process(rig).column("Fz_N")
    alpha = np.gradient(run.omega_rad_s, run.t_s)
    true = rig_loads(reference_design, run.crank_rad, run.omega_rad_s, alpha, run.chamber_names, run.chamber_p_pa,
                     run.p_bc_pa)[0][:, 0]
    turned = np.cumsum(np.abs(np.diff(np.unwrap(run.crank_rad), prepend=run.crank_rad[0])))
    return run.t_s, turned, fz, true


def test_startup_first_revolution_uses_the_line_pressures(startup) -> None:
    """A start-up's first revolution (~0.15 s while the pressures move by bars): the ingest stage's axial load
    against the true one.

    Before the line rule, the curve of the readings so far put the over-compressed pocket's ~38 bar into the
    ~19.5 bar discharge region: 2.3 kN RMS error, the load's sign wrong while the orbiter sits on the crank case.
    """
    t, turned, fz, true = startup
    first = (t > 0.1) & (turned < 2 * math.pi)  # the shaft turns, the first revolution is not complete
    assert first.sum() > 100 and true[first].min() < -1000.0  # the pockets push the orbiter down meanwhile
    err = np.sqrt(np.mean((fz[first] - true[first]) ** 2))
    assert err < 0.05 * np.abs(true[first]).max(), err
    assert np.all(np.sign(fz[first][true[first] < -500]) < 0)  # the axial load points down where it truly does


def test_startup_at_speed_curve_is_fresh(startup) -> None:
    """At speed after the ramp (0.7-1.2 s, 18 samples per revolution at the same crank angles every revolution),
    the curve holds only recent readings (``KEEP_REVOLUTIONS``): before, the slow first revolutions' readings
    stayed in the bins the rig's sampling never revisits, and the axial load was ~1.3-2.5 kN (~20-30 %) off."""
    t, _, fz, true = startup
    late = t > 0.7
    err = np.sqrt(np.mean((fz[late] - true[late]) ** 2))
    assert err < 0.02 * np.sqrt(np.mean(true[late] ** 2)), err
