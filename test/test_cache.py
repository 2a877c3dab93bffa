"""The disk cache of design-derived tables (orbiter_ros.model.cache): same arrays, reused across processes."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from orbiter_ros.errors import DesignError
from orbiter_ros.model import cache, loads
from orbiter_ros.model.design import Design


@pytest.fixture()
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv(cache.CACHE_ENV, str(d))
    return d


def _channels(design: Design) -> tuple[str, ...]:
    return loads.LoadModel(design).channels[:-1]


def test_cached_tables_are_the_built_ones(reference_design: Design, cache_dir: Path) -> None:
    d = loads.TableInputs.of(reference_design)
    built = loads._build_load_tables(d, 0.25)
    first = cache.cached_arrays("load_tables", (d, 0.25), lambda: loads._build_load_tables(d, 0.25))  # a miss
    assert len(list(cache_dir.glob("load_tables-*.npz"))) == 1

    def no_build() -> dict[str, np.ndarray]:
        raise AssertionError("the entry on disk was not used")

    again = cache.cached_arrays("load_tables", (d, 0.25), no_build)  # a hit
    for got in (first, again):
        assert set(got) == {"nodes_rad", "table"}
        for k in got:
            np.testing.assert_array_equal(got[k], built[k])
    ch = _channels(reference_design)
    dt = loads.TransducerInputs.of(reference_design)
    tr = loads._build_transitions(dt, ch, None)
    hit = cache.cached_arrays("transitions", (dt, ch), lambda: tr)
    hit = cache.cached_arrays("transitions", (dt, ch), no_build)
    assert set(hit) == set(tr) and all(np.array_equal(hit[k], tr[k]) for k in tr)


def test_a_new_process_loads_the_entry_without_building(reference_design: Design, cache_dir: Path) -> None:
    ch = _channels(reference_design)
    starts, index = loads._transitions(loads.TransducerInputs.of(reference_design), ch, None)  # written here
    script = textwrap.dedent("""
        import sys
        import numpy as np
        from orbiter_ros.model import loads
        from orbiter_ros.model.design import load_design
        def no_build(*a, **k):
            raise SystemExit("built again: the disk entry was not used")
        loads._build_transitions = no_build
        loads._build_load_tables = no_build
        d = load_design()
        lm = loads.LoadModel(d)
        tm = loads.TransducerMap(d, lm.channels[:-1])
        np.save(sys.argv[1], np.concatenate(tm.starts))
    """)
    out = cache_dir.parent / "starts.npy"
    # the LoadModel's tables too (the subprocess must not build either)
    tables = loads.TableInputs.of(reference_design)
    cache.cached_arrays("load_tables", (tables, 0.25), lambda: loads._build_load_tables(tables, 0.25))
    r = subprocess.run([sys.executable, "-c", script, str(out)], env=os.environ.copy(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr + r.stdout
    np.testing.assert_array_equal(np.load(out), np.concatenate(starts))
    assert len(index) == len(starts) == len(reference_design.instrumentation.transducers)


def test_an_unreadable_entry_is_rebuilt(reference_design: Design, cache_dir: Path) -> None:
    d = loads.TransducerInputs.of(reference_design)
    ch = _channels(reference_design)
    good = cache.cached_arrays("transitions", (d, ch), lambda: loads._build_transitions(d, ch, None))
    (entry,) = cache_dir.glob("transitions-*.npz")
    entry.write_bytes(b"not an npz file")
    calls = []

    def build() -> dict[str, np.ndarray]:
        calls.append(1)
        return loads._build_transitions(d, ch, None)

    again = cache.cached_arrays("transitions", (d, ch), build)
    assert calls == [1]
    assert all(np.array_equal(again[k], good[k]) for k in good)
    with np.load(entry, allow_pickle=False) as z:  # rewritten, readable
        assert sorted(z.files) == sorted(good)


def test_the_key_separates_designs_and_code(reference_design: Design, cache_dir: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    d = loads.TransducerInputs.of(reference_design)
    t0 = reference_design.instrumentation.transducers[0]
    moved = dataclasses.replace(t0, x_m=t0.x_m + 1e-4)
    other = loads.TransducerInputs.of(dataclasses.replace(reference_design, instrumentation=dataclasses.replace(
        reference_design.instrumentation, transducers=(moved, *reference_design.instrumentation.transducers[1:]))))
    ch = _channels(reference_design)
    assert cache.entry_path("transitions", d, ch) != cache.entry_path("transitions", other, ch)
    # the file name is not part of the key; the parsed values are
    assert loads.TransducerInputs.of(dataclasses.replace(reference_design, source="/elsewhere.yaml")) == d
    # the code key hashes the modules that compute the tables
    key = cache.code_key()
    monkeypatch.setattr(cache, "_CODE_MODULES", ("cache", "geometry"))
    assert cache.code_key.__wrapped__() != key


def test_cache_off_or_unwritable(reference_design: Design, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = loads.TableInputs.of(reference_design)
    build = lambda: loads._build_load_tables(d, 0.25)  # noqa: E731
    ref = build()
    monkeypatch.setenv(cache.CACHE_ENV, "off")
    assert cache.cache_dir() is None and cache.entry_path("load_tables", d, 0.25) is None
    np.testing.assert_array_equal(cache.cached_arrays("load_tables", (d, 0.25), build)["table"], ref["table"])
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv(cache.CACHE_ENV, str(blocker / "cache"))  # cannot be created: used not at all
    np.testing.assert_array_equal(cache.cached_arrays("load_tables", (d, 0.25), build)["table"], ref["table"])
    assert blocker.read_text() == "x"


def test_a_design_error_is_not_cached(reference_design: Design, cache_dir: Path) -> None:
    from orbiter_ros.model.constraints import tip_samples

    xy = tip_samples(reference_design).xy_m
    x, y = xy[len(xy) // 2]  # on the fixed wrap's centre line
    ts = reference_design.instrumentation.transducers
    inside = dataclasses.replace(ts[0], x_m=float(x), y_m=float(y))
    d = dataclasses.replace(reference_design, source="my-design.yaml", instrumentation=dataclasses.replace(
        reference_design.instrumentation, transducers=(inside, *ts[1:])))
    assert loads.geometry_of(d).in_fixed_wrap([x], [y])[0]
    for _ in range(2):  # raised again: nothing was stored
        with pytest.raises(DesignError, match=r"my-design\.yaml") as e:
            loads.TransducerMap(d, _channels(reference_design))
        assert "instrumentation.transducers[0]" in str(e.value) and "inside the fixed wrap" in str(e.value)
    assert not list(cache_dir.glob("transitions-*.npz"))


def test_designs_that_differ_only_where_the_tables_do_not_look_share_them(reference_design: Design,
                                                                          cache_dir: Path) -> None:
    """A sweep of a seal's stiffness or a clearance (``--set``/``--sweep``) builds the tables once: the key is what
    the builders are given (TableInputs, TransducerInputs), not the design. What they are given does separate: a
    seal's radius moves the backchamber's regions, so its tables differ (in their backchamber column only)."""
    from orbiter_ros.model.design import load_design

    same = [load_design(None, [o]) for o in ("seals[0].stiffness_N_per_m2=8e6", "contacts.crank_case.clearance_m=4e-5",
                                             "solver.step_deg=0.5", "operating.shaft_speed_hz=50")]
    same.append(dataclasses.replace(reference_design, source="/elsewhere.yaml", overrides=("x=1",)))
    assert {loads.TableInputs.of(d) for d in same} == {loads.TableInputs.of(reference_design)}
    assert {loads.TransducerInputs.of(d) for d in same} == {loads.TransducerInputs.of(reference_design)}
    builds: list[int] = []
    real = loads._build_load_tables

    def counted(inp: loads.TableInputs, step: float) -> dict[str, np.ndarray]:
        builds.append(1)
        return real(inp, step)

    loads._load_tables.cache_clear()
    loads._build_load_tables = counted  # type: ignore[assignment]
    try:
        tables = [loads.LoadModel(d).table for d in (reference_design, *same)]
        loads._load_tables.cache_clear()  # the disk entry, not this process's memory
        again = loads.LoadModel(same[0]).table
        wider = load_design(None, ["seals[0].radius_m=0.034"])
        assert loads.TableInputs.of(wider) != loads.TableInputs.of(reference_design)
        wide = loads.LoadModel(wider).table
    finally:
        loads._build_load_tables = real  # type: ignore[assignment]
        loads._load_tables.cache_clear()
    assert builds == [1, 1]  # the reference design's tables, then the wider seal's
    for t in (*tables, again):
        np.testing.assert_array_equal(t, tables[0])
    bc = loads.CONTRIBUTIONS.index("backchamber")
    differ = np.nonzero((wide != tables[0]).any(axis=(0, 2, 3)))[0]
    assert differ.tolist() == [bc], differ
