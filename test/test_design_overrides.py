"""``--set FIELD=VALUE``: one field of the design overridden from the command line, checked as in the file.

The reference for every override is the same design file edited as text (a regular expression on the YAML, not
the override code), loaded with ``--config``: the two must give the same design, the same modes and the same
replay, offline and through the ROS node suite (whose nodes load the overridden design from ``OUT/design.yaml``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosutil import assert_close, isolated_domain, numeric, read_topics

from orbiter_ros import outputs
from orbiter_ros.cli._common import bundled_bags_dir
from orbiter_ros.errors import DesignError
from orbiter_ros.model.design import Design, config_path, design_fingerprint, design_yaml, load_design
from orbiter_ros.replay import ReplayOptions, replay

REFERENCE = config_path("reference_compressor.yaml")


def edited(tmp_path: Path, pattern: str, value: str, count: int = 1, name: str = "edited.yaml") -> Path:
    """The reference design file with the ``count``-th match of ``pattern`` (group 1: the value) replaced."""
    text = REFERENCE.read_text()
    m = list(re.finditer(pattern, text, flags=re.M))[count - 1]
    out = tmp_path / name
    out.write_text(text[:m.start(1)] + value + text[m.end(1):])
    return out


def values(d: Design) -> Design:
    return dataclasses.replace(d, source=None, overrides=())


# (override, pattern of the same field in the YAML text, which match, value)
CASES = [
    ("contacts.crank_case.clearance_m=40e-6", r"^\s+clearance_m: (60\.0e-6)", 1, "40e-6"),
    ("seals[1].stiffness_N_per_m2=8.5e6", r"^\s+stiffness_N_per_m2: (6\.0e6)", 2, "8.5e6"),
    ("instrumentation.probes[2].x_m=-0.03", r"name: p3, x_m: (-0\.0275)", 1, "-0.03"),
    ("gravity.acceleration_m_s2=[0, -9.80665, 0]", r"acceleration_m_s2: (\[0\.0, 0\.0, -9\.80665\])", 1,
     "[0.0, -9.80665, 0.0]"),
]


@pytest.mark.parametrize(("override", "pattern", "count", "value"), CASES)
def test_override_equals_the_edited_file(tmp_path: Path, override: str, pattern: str, count: int,
                                         value: str) -> None:
    got = load_design(None, [override])
    want = load_design(edited(tmp_path, pattern, value, count))
    assert values(got) == values(want)
    assert values(got) != values(load_design())  # the override changed something
    assert got.overrides == (override,) and got.source == str(REFERENCE)
    # the design written for the nodes reads back as the same design
    written = tmp_path / "design.yaml"
    written.write_text(design_yaml(None, [override]))
    assert values(load_design(written)) == values(got)
    # the fingerprint (the node suite's check that its nodes run one design) follows the values, not the source
    fps = {design_fingerprint(d) for d in (got, want, load_design(written))}
    assert len(fps) == 1 and design_fingerprint(load_design()) not in fps


def test_overrides_apply_in_order_and_leave_the_file_alone() -> None:
    d = load_design(None, ["contacts.flank.clearance_m=10e-6", "contacts.flank.clearance_m=12e-6"])
    assert d.contacts.flank.clearance_m == pytest.approx(12e-6, rel=0, abs=0)
    assert load_design().contacts.flank.clearance_m == 15e-6


def test_a_missing_optional_section_is_created(tmp_path: Path) -> None:
    """The reference file has no ``gas_loads`` section: ``--set gas_loads.outside_outer_seal=discharge`` creates
    it, as the file with that section appended does."""
    assert not re.search(r"^gas_loads:", REFERENCE.read_text(), flags=re.M)  # only a commented example
    cfg = tmp_path / "with_gas_loads.yaml"
    cfg.write_text(REFERENCE.read_text() + "\ngas_loads:\n  outside_outer_seal: discharge\n")
    got = load_design(None, ["gas_loads.outside_outer_seal=discharge"])
    assert got.gas_loads.outside_outer_seal == "discharge"
    assert values(got) == values(load_design(cfg))


@pytest.mark.parametrize(("override", "field", "says"), [
    ("contacts.flank.clearance_m", "contacts.flank.clearance_m", "expected FIELD=VALUE"),
    ("=1", "<--set>", "expected FIELD=VALUE"),
    ("contacts.flank.clearence_m=1e-6", "contacts.flank.clearence_m", "unknown key"),
    ("contacts.flank.clearance_m=-1e-6", "contacts.flank.clearance_m", "must be >= 0"),
    ("contacts.flank.clearance_m=wide", "contacts.flank.clearance_m", "must be a number"),
    ("contacts.flank.clearance_m=[1", "contacts.flank.clearance_m", "not valid YAML"),
    ("seals.radius_m=0.03", "seals", "is a list: name an item, e.g. seals[0].radius_m"),
    ("seals[2].radius_m=0.03", "seals[2]", "has 2 item(s)"),
    ("name.first=x", "name", "is a value, not a section"),
    ("contacts..tip=1", "contacts..tip", "not a field path"),
    ("seals[0].radius_m=0.07", "seals[0].radius_m", "outside the baseplate"),
])
def test_bad_override_names_the_field(override: str, field: str, says: str) -> None:
    with pytest.raises(DesignError) as e:
        load_design(None, [override])
    assert e.value.field == field
    assert says in str(e.value)


def test_cli_modes_with_set(tmp_path: Path) -> None:
    """``orbiter modes --json --set``: the edited file's frequencies, the override recorded; a bad one is one line."""
    override, pattern, count, value = CASES[1]
    run = [sys.executable, "-m", "orbiter_ros", "modes", "--json"]
    a = subprocess.run([*run, "--set", override], capture_output=True, text=True, timeout=60)
    b = subprocess.run([*run, "--config", str(edited(tmp_path, pattern, value, count))], capture_output=True,
                       text=True, timeout=60)
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    assert ja["frequencies_hz"] == jb["frequencies_hz"] != json.loads(subprocess.run(
        run, capture_output=True, text=True, timeout=60).stdout)["frequencies_hz"]
    assert ja["design_overrides"] == [override] and jb["design_overrides"] == []
    bad = subprocess.run([*run, "--set", "seals[0].stiffnes_N_per_m2=8e6"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.count("\n") == 1 and "'seals[0].stiffnes_N_per_m2': unknown key" in bad.stderr, bad.stderr


OVERRIDE = "seals[0].stiffness_N_per_m2=8e6"
"""Changes the dynamics everywhere (the natural frequencies 230-249 -> 238-264 Hz), so every state differs."""


def test_replay_with_set_equals_the_edited_file(tmp_path: Path) -> None:
    """``orbiter replay --set``: the same summary and results as ``--config`` of the edited file, other than the
    default's; ``summary.json`` names the file and the override, the terminal says it."""
    bag = bundled_bags_dir() / "steady-high-load-a"
    cfg = edited(tmp_path, r"^\s+stiffness_N_per_m2: (6\.0e6)", "8e6")
    common = [sys.executable, "-m", "orbiter_ros", "replay", str(bag), "--max-samples", "400", "--no-rrd", "--quiet"]
    a = subprocess.run([*common, "--out", str(tmp_path / "a"), "--set", OVERRIDE], capture_output=True, text=True,
                       timeout=300)
    b = subprocess.run([*common, "--out", str(tmp_path / "b"), "--config", str(cfg)], capture_output=True,
                       text=True, timeout=300)
    assert a.returncode == 0 and b.returncode == 0, a.stderr[-2000:] + b.stderr[-2000:]
    assert f"design reference-residential-scroll with --set {OVERRIDE}" in a.stdout
    sa = json.loads((tmp_path / "a" / "summary.json").read_text())
    sb = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert sa["design_overrides"] == [OVERRIDE] and sa["design_file"] == str(REFERENCE)
    assert sb["design_overrides"] == [] and sb["design_file"] == str(cfg)
    for key in ("wobble", "contacts", "model_vs_measured", "design_frequencies_hz"):
        assert sa[key] == sb[key], key
    ta, tb = read_topics(tmp_path / "a" / "results"), read_topics(tmp_path / "b" / "results")
    za = np.array([numeric(m) for _, m in ta[outputs.STATE_TOPIC]])
    np.testing.assert_array_equal(za, np.array([numeric(m) for _, m in tb[outputs.STATE_TOPIC]]))
    default = replay(bag, load_design(), ReplayOptions(out_dir=tmp_path / "d", rrd=False, report=False,
                                                       progress=False, max_samples=400))
    zd = np.array([numeric(m) for _, m in read_topics(tmp_path / "d" / "results")[outputs.STATE_TOPIC]])
    assert default["samples"] == 400 and za.shape == zd.shape
    assert np.abs(za - zd).max() > 1e-3 * np.abs(zd).max()  # the override changed the motion


def test_suite_with_set_runs_the_nodes_on_the_overridden_design(tmp_path: Path) -> None:
    """``orbiter suite --set``: OUT/design.yaml is the overridden design, the nodes load it, and their results are
    the offline replay's of the same design (to 1e-12, as the suite's own test); so is OUT/report/, the report made
    from the suite's results (the overridden design's frequencies, wobble, contacts, errors and crank orders)."""
    bag = bundled_bags_dir() / "steady-high-load-a"
    env = {**os.environ, "ROS_DOMAIN_ID": str(isolated_domain(40))}
    out = tmp_path / "s"
    r = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", str(bag), "--out", str(out), "--composed",
                        "--json", "--set", OVERRIDE], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["messages_lost"] == 0 and s["design_file"] == str((out / "design.yaml").resolve())
    assert values(load_design(out / "design.yaml")) == values(load_design(None, [OVERRIDE]))
    import argparse

    from orbiter_ros.cli.suite import summary_lines

    lines = summary_lines(s, out, argparse.Namespace(composed=True, overrides=[OVERRIDE])).splitlines()
    assert lines[1] == f"  design with --set {OVERRIDE} (design.yaml)" and lines[-1].endswith(" design.yaml report/")
    off = replay(bag, load_design(None, [OVERRIDE]), ReplayOptions(out_dir=tmp_path / "off", rrd=False,
                                                                     progress=False))
    va = np.array([numeric(m) for _, m in read_topics(tmp_path / "off" / "results")[outputs.STATE_TOPIC]])
    vb = np.array([numeric(m) for _, m in read_topics(out / "results")[outputs.STATE_TOPIC]])
    assert va.shape == vb.shape == (off["samples"], va.shape[1])
    scale = np.maximum(np.abs(va).max(axis=0), 1e-300)
    assert (np.abs(va - vb) / scale).max() <= 1e-12
    # OUT/report/: the offline replay's report of the suite's results, on the overridden design: its numbers
    rep = json.loads((out / "report" / "summary.json").read_text())
    assert s["report"] == str(out / "report") and rep["design_overrides"] == [OVERRIDE]
    assert rep["design_frequencies_hz"] == off["design_frequencies_hz"]
    for key in ("wobble", "contacts", "model_vs_measured", "orders"):
        assert_close(rep[key], off[key], key)
    # a second run without --force is refused, design.yaml included in what --force replaces
    again = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", str(bag), "--out", str(out), "--set",
                            OVERRIDE], capture_output=True, text=True, timeout=120, env=env)
    assert again.returncode == 2 and "design.yaml" in again.stderr and "--force" in again.stderr


def test_rig_sim_with_set_equals_the_edited_file(tmp_path: Path) -> None:
    """``orbiter rig-sim --set``: the same bag, byte for byte, as ``--config`` of the edited file (not the default's);
    the sidecar records the override and its ``regenerate`` line repeats it, quoted for a shell."""
    import shlex

    from orbiter_ros.cli.rig_sim import generate
    from orbiter_ros.model.rig import load_scenarios

    s = load_scenarios(None)["startup"]
    cfg = edited(tmp_path, r"^\s+stiffness_N_per_m2: (6\.0e6)", "8e6")
    common = {"duration": 0.03, "seed": None, "storage": "mcap", "chamber_pressures": False, "force": False,
              "write_sidecar": True}
    for run, kw in (("a", {"config": None, "overrides": (OVERRIDE,)}), ("b", {"config": str(cfg)}),
                    ("c", {"config": None})):
        (tmp_path / run).mkdir()
        generate(s, tmp_path / run / "bag", **kw, **common)  # type: ignore[arg-type]

    def mcap(run: str) -> bytes:  # the bag's name is in its bytes: the same name in each run's folder
        return next((tmp_path / run / "bag").glob("*.mcap")).read_bytes()

    assert mcap("a") == mcap("b") != mcap("c")
    side = json.loads((tmp_path / "a" / "bag.json").read_text())
    assert side["design_overrides"] == [OVERRIDE]
    assert shlex.split(side["regenerate"])[-4:] == ["--set", OVERRIDE, "--out", "BAG"]
    assert "design_overrides" not in json.loads((tmp_path / "c" / "bag.json").read_text())
