"""``orbiter replay BAG BAG ...``: several bags in one run, each in its own folder, compared in ``runs.csv``.

Real replays of the bundled bags (the first samples of each), a real damaged bag (a recording cut short), and the
CSV read back with the csv module and checked against each bag's own ``summary.json``.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from imgutil import colours

ROOT = Path(__file__).resolve().parent.parent
BAGS = ROOT / "bags"
N = 150


def orbiter(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orbiter_ros", *args], capture_output=True, text=True, timeout=300)


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_several_bags_each_in_its_folder_and_compared(tmp_path: Path) -> None:
    """Two bags and one cut short between them: the two replay, the damaged one is one error line and a row with
    its error, exit 2; every number of runs.csv is the bag's own summary.json's."""
    cut = tmp_path / "cut-short"
    shutil.copytree(BAGS / "startup", cut)
    mcap = next(cut.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    (cut / "metadata.yaml").unlink()
    out = tmp_path / "sweep"
    p = orbiter("replay", str(BAGS / "steady-high-load-a"), str(cut), str(BAGS / "startup"), "--out", str(out),
                "--max-samples", str(N), "--quiet", "--no-rrd")
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.count("orbiter replay: error: ") == 1 and str(cut) in p.stderr, p.stderr
    assert "[3/3]" in p.stdout and "2 of 3 bags replayed" in p.stdout
    assert not (out / "cut-short" / "summary.json").exists()
    table = rows(out / "runs.csv")
    assert [Path(r["bag"]).name for r in table] == ["steady-high-load-a", "cut-short", "startup"]
    assert table[1]["error"] and table[1]["samples"] == ""
    for r in (table[0], table[2]):
        s = json.loads((out / Path(r["bag"]).name / "summary.json").read_text())
        assert r["error"] == "" and int(r["samples"]) == s["samples"] == N
        assert float(r["max_tilt_rad"]) == s["wobble"]["max_tilt_rad"]
        assert float(r["z_o_min_m"]) == s["wobble"]["z_o_min_m"] and float(r["z_o_max_m"]) == s["wobble"]["z_o_max_m"]
        assert float(r["rms_theta_x_rad"]) == s["model_vs_measured"]["theta_x_rad"]["rms"]
        for k in ("z_o_m", "theta_x_rad", "theta_y_rad"):  # the first crank order; none in the start from rest's
            if s["orders"] is None:  # first 150 samples (no whole revolution yet): empty cells
                assert r[f"order1_{k}"] == r[f"order1_measured_{k}"] == "" and Path(r["bag"]).name == "startup"
                continue
            assert float(r[f"order1_{k}"]) == s["orders"]["model"][k]["amplitude"][0] > 0
            assert float(r[f"order1_measured_{k}"]) == s["orders"]["measured"][k]["amplitude"][0] > 0
        for fam, c in s["contacts"].items():
            assert float(r[f"duty_{fam}"]) == c["duty"] and int(r[f"events_{fam}"]) == c["events"]
            assert float(r[f"peak_force_N_{fam}"]) == c["peak_force_N"]
    # the two bags differ (not one summary written twice): the start from rest has the larger axial range
    assert float(table[2]["z_o_min_m"]) < float(table[0]["z_o_min_m"])
    # runs.png: the same bags side by side, a plot (not a blank page), named in the last line
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(str(out / "runs.png")))[..., :3]
    assert img.shape[0] > 200 and img.shape[1] > 1000
    assert colours(img) > 50
    assert 0.01 < float((img.mean(axis=-1) < 0.6).mean()) < 0.6
    assert f"comparison in {out / 'runs.csv'} and {out / 'runs.png'}" in p.stdout
    # the terminal table has the same max tilt, in mrad
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("steady-high-load-a "))
    assert f"{float(table[0]['max_tilt_rad']) * 1e3:.4f}" in line
    # the same run again without --force: refused at once, for the bags with outputs, nothing touched
    before = (out / "runs.csv").read_bytes()
    p = orbiter("replay", str(BAGS / "steady-high-load-a"), str(BAGS / "startup"), "--out", str(out), "--quiet")
    assert p.returncode == 2 and "earlier run exist for steady-high-load-a, startup" in p.stderr, p.stderr
    assert "[1/2]" not in p.stdout and (out / "runs.csv").read_bytes() == before


def test_several_bags_refused_before_any_work(tmp_path: Path) -> None:
    """A missing bag, a file or folder that is not a bag, or two bags with one name (one output folder), are refused
    before anything is written."""
    out = tmp_path / "sweep"
    p = orbiter("replay", str(BAGS / "startup"), str(tmp_path / "nope"), "--out", str(out), "--quiet")
    assert p.returncode == 2 and "no such bag" in p.stderr and str(tmp_path / "nope") in p.stderr, p.stderr
    # bags/* takes the .json sidecars and any other file or folder along: each named, with what it is
    (tmp_path / "empty").mkdir()
    p = orbiter("replay", str(BAGS / "startup"), str(BAGS / "startup.json"), str(tmp_path / "empty"), str(BAGS),
                "--out", str(out), "--quiet")
    assert p.returncode == 2 and p.stderr.count("orbiter replay: error: not a bag: ") == 1, p.stderr
    for what in (f"{BAGS / 'startup.json'} (a .json file", f"{tmp_path / 'empty'} (a folder with no metadata.yaml",
                 f"{BAGS} (a folder of bags"):
        assert what in p.stderr, p.stderr
    assert f"{BAGS / 'startup'} (" not in p.stderr
    twin = tmp_path / "other" / "startup"
    shutil.copytree(BAGS / "startup", twin)
    p = orbiter("replay", str(BAGS / "startup"), str(twin), "--out", str(out), "--quiet")
    assert p.returncode == 2 and "several bags named startup" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and not out.exists()


def test_ctrl_c_stops_the_batch_and_keeps_the_comparison(tmp_path: Path) -> None:
    """SIGINT while the second of two bags replays: exit 130, the first bag's row complete in runs.csv, the second
    marked interrupted, no traceback."""
    import signal
    import time

    out = tmp_path / "sweep"
    p = subprocess.Popen([sys.executable, "-m", "orbiter_ros", "replay", str(BAGS / "startup"),
                          str(BAGS / "steady-high-load-a"), "--out", str(out), "--no-rrd"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None
    seen = ""
    t_end = time.monotonic() + 240
    while "[2/2]" not in seen and p.poll() is None and time.monotonic() < t_end:
        seen += p.stdout.readline()
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "Traceback" not in err, (p.returncode, err)
    table = rows(out / "runs.csv")
    assert [Path(r["bag"]).name for r in table] == ["startup", "steady-high-load-a"], seen + rest
    assert table[0]["error"] == "" and int(table[0]["samples"]) == 3241
    assert table[1]["error"].startswith("interrupted")


def test_sweep_of_a_design_field(tmp_path: Path) -> None:
    """``--sweep contacts.crank_case.clearance_m=40e-6,60e-6`` on the start-up bag: one folder per value, runs.csv
    with the field's column; seated flat on the crank case the orbiter sits exactly 20 µm higher with 20 µm less
    clearance (the constraint's geometry), and the run at the file's own value (60e-6) is the plain replay's. The
    sweep with ``--no-plots``: no run's plots, the same numbers, still runs.png."""
    out = tmp_path / "sw"
    n = "300"  # 0.28 s: the orbiter is flat on the crank case over 0.15-0.195 s
    p = orbiter("replay", str(BAGS / "startup"), "--sweep", "contacts.crank_case.clearance_m=40e-6,60e-6",
                "--out", str(out), "--max-samples", n, "--quiet", "--no-rrd", "--no-plots")
    assert p.returncode == 0, p.stderr
    assert "[2/2]" in p.stdout and "2 of 2 runs replayed" in p.stdout
    table = rows(out / "runs.csv")
    assert list(table[0])[:3] == ["bag", "run", "contacts.crank_case.clearance_m"]
    assert [(r["run"], r["contacts.crank_case.clearance_m"]) for r in table] == [
        ("clearance_m=40e-6", "40e-6"), ("clearance_m=60e-6", "60e-6")]
    s40, s60 = (json.loads((out / "startup" / f"clearance_m={v}" / "summary.json").read_text())
                for v in ("40e-6", "60e-6"))
    assert s40["design_overrides"] == ["contacts.crank_case.clearance_m=40e-6"]
    for r, s in zip(table, (s40, s60), strict=True):
        assert float(r["z_o_min_m"]) == s["wobble"]["z_o_min_m"] and float(r["max_tilt_rad"]) == s["wobble"][
            "max_tilt_rad"]
    assert abs((s40["wobble"]["z_o_min_m"] - s60["wobble"]["z_o_min_m"]) - 20e-6) < 1e-9
    plain = orbiter("replay", str(BAGS / "startup"), "--out", str(tmp_path / "plain"), "--max-samples", n, "--quiet",
                    "--no-rrd")
    assert plain.returncode == 0, plain.stderr
    sp = json.loads((tmp_path / "plain" / "summary.json").read_text())
    for key in ("wobble", "contacts", "model_vs_measured", "lift_off", "orders", "revolutions"):
        assert sp[key] == s60[key], key
    assert sorted(x.name for x in (out / "startup" / "clearance_m=60e-6").iterdir()) == ["results", "summary.json"]
    assert (tmp_path / "plain" / "wobble.png").is_file() and (tmp_path / "plain" / "startup.png").is_file()
    assert next(ln for ln in p.stdout.splitlines() if ln.startswith("clearance_m=40e-6 "))
    # runs.png: the sweep against the swept value, a plot (not a blank page)
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(str(out / "runs.png")))[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 1500
    assert 0.005 < float((img.mean(axis=-1) < 0.6).mean()) < 0.6
    assert f"comparison in {out / 'runs.csv'} and {out / 'runs.png'}" in p.stdout
    assert not (out / "grid.png").exists()  # one field: no maps


def test_grid_of_two_swept_fields(tmp_path: Path) -> None:
    """Two ``--sweep``s make a grid: every pair of values, ``<bag>/<name1>=<V1>/<name2>=<V2>/`` each, both fields
    columns of runs.csv. Checked against physics, not against the code that applied the values: at each seal
    stiffness 20 µm less crank-case clearance seats the orbiter exactly 20 µm higher; at each clearance a stiffer
    first seal raises every natural frequency (eigenvalue monotonicity) and raises sum(omega^2) = tr(M^-1 K) by
    tr(M^-1 dK), dK from the paper's eq. 4 by hand (axial 2 pi r dk, each tilt pi r^3 dk); the corner at the file's
    own values is the plain replay."""
    from orbiter_ros.model.design import load_design
    from orbiter_ros.model.eom import mass_matrix

    out = tmp_path / "grid"
    cc, k0 = "contacts.crank_case.clearance_m", "seals[0].stiffness_N_per_m2"
    n = "300"
    p = orbiter("replay", str(BAGS / "startup"), "--sweep", f"{cc}=40e-6,60e-6", "--sweep", f"{k0}=6e6,10e6",
                "--out", str(out), "--max-samples", n, "--quiet", "--no-rrd")
    assert p.returncode == 0, p.stderr
    assert "4 of 4 runs replayed" in p.stdout
    table = rows(out / "runs.csv")
    assert list(table[0])[:4] == ["bag", "run", cc, k0]
    assert [(r["run"], r[cc], r[k0]) for r in table] == [
        (f"clearance_m={c} stiffness_N_per_m2={k}", c, k) for c in ("40e-6", "60e-6") for k in ("6e6", "10e6")]
    s = {(c, k): json.loads((out / "startup" / f"clearance_m={c}" / f"stiffness_N_per_m2={k}" / "summary.json")
                            .read_text()) for c in ("40e-6", "60e-6") for k in ("6e6", "10e6")}
    assert s["40e-6", "10e6"]["design_overrides"] == [f"{cc}=40e-6", f"{k0}=10e6"]
    for k in ("6e6", "10e6"):
        assert abs((s["40e-6", k]["wobble"]["z_o_min_m"] - s["60e-6", k]["wobble"]["z_o_min_m"]) - 20e-6) < 1e-9
    d = load_design(None)
    r0 = d.seals[0].r_m
    dk = 10e6 - 6e6
    minv = np.linalg.inv(mass_matrix(d))
    expected = float(np.trace(minv @ np.diag([2 * np.pi * r0 * dk, np.pi * r0**3 * dk, np.pi * r0**3 * dk])))
    for c in ("40e-6", "60e-6"):
        f6, f10 = (np.sort(np.asarray(s[c, k]["design_frequencies_hz"])) for k in ("6e6", "10e6"))
        assert (f10 > f6).all(), (f6, f10)
        got = float(np.sum((2 * np.pi * f10) ** 2) - np.sum((2 * np.pi * f6) ** 2))
        assert abs(got - expected) < 1e-9 * expected, (got, expected)
    plain = orbiter("replay", str(BAGS / "startup"), "--out", str(tmp_path / "plain"), "--max-samples", n, "--quiet",
                    "--no-rrd")
    assert plain.returncode == 0, plain.stderr
    sp = json.loads((tmp_path / "plain" / "summary.json").read_text())
    assert d.seals[0].k_N_per_m2 == 6e6 and d.contacts.crank_case.clearance_m == 60e-6
    for key in ("wobble", "contacts", "model_vs_measured", "lift_off", "design_frequencies_hz"):
        assert sp[key] == s["60e-6", "6e6"][key], key
    # runs.png: against the first field (the sweep's width, 3.3 in per panel + 1, not the bars' 3.0 + 2)
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(str(out / "runs.png")))[..., :3]
    assert img.shape[:2] == (round(3.6 * 110), round((3.3 * 6 + 1.0) * 110)), img.shape
    assert 0.005 < float((img.mean(axis=-1) < 0.6).mean()) < 0.6
    # grid.png: the two fields' maps (4 panels, one bag, 2 rows of cells), the smallest errors outlined in red
    assert f"the grid's maps in {out / 'grid.png'}" in p.stdout
    g = np.asarray(mpimg.imread(str(out / "grid.png")))[..., :3]
    assert g.shape[:2] == (round((0.45 * 2 + 2.4 + 0.6) * 110), round((3.6 * 4 + 0.6) * 110)), g.shape
    px = (g * 255).astype(int)
    red = (np.abs(px - [214, 39, 40]).sum(axis=-1) < 30).sum()
    assert red > 200, red  # two outlines (z_o and tilt errors)


def test_grid_of_two_seals_names_them_apart(tmp_path: Path) -> None:
    """Two fields with one last part (both seals' stiffness) get folder names that tell them apart, and a field swept
    twice is refused before any work."""
    out = tmp_path / "g"
    p = orbiter("replay", str(BAGS / "startup"), "--sweep", "seals[0].stiffness_N_per_m2=6e6",
                "--sweep", "seals[1].stiffness_N_per_m2=5e6,7e6", "--out", str(out), "--max-samples", "40",
                "--quiet", "--no-rrd")
    assert p.returncode == 0, p.stderr
    assert sorted(str(x.relative_to(out)) for x in out.glob("startup/*/*")) == [
        "startup/seals0.stiffness_N_per_m2=6e6/seals1.stiffness_N_per_m2=5e6",
        "startup/seals0.stiffness_N_per_m2=6e6/seals1.stiffness_N_per_m2=7e6"]
    p = orbiter("replay", str(BAGS / "startup"), "--sweep", "seals[0].stiffness_N_per_m2=6e6,7e6",
                "--sweep", "seals[0].stiffness_N_per_m2=8e6", "--out", str(tmp_path / "never"), "--quiet")
    assert p.returncode == 2 and "seals[0].stiffness_N_per_m2 is swept twice" in p.stderr, p.stderr
    assert p.stderr.count("\n") == 1 and not (tmp_path / "never").exists()


def test_bad_sweeps_refused_before_any_work(tmp_path: Path) -> None:
    """A bad ``--sweep`` is one line, exit 2, before any replay; a value the design refuses is named with its
    ``--sweep`` and value (it used to be called a ``--set`` the user never typed), and the same number written
    twice (``40e-6``, ``4e-5``) is one value given twice, not two identical runs."""
    cc = "contacts.crank_case.clearance_m"
    for sweep, says in [(f"{cc}=40e-6,wide", f"error: --sweep {cc}=40e-6,wide: {cc}=wide: must be a number"),
                        (f"{cc}=40e-6,-1", f"error: --sweep {cc}=40e-6,-1: {cc}=-1: must be >= 0, got -1"),
                        ("contacts.crank_case.clerance_m=1e-6,2e-6",
                         "error: --sweep contacts.crank_case.clerance_m=1e-6,2e-6: "
                         "contacts.crank_case.clerance_m=1e-6: unknown key"),
                        ("contacts.crank_case.clearance_m=40e-6,40e-6", "a value is given twice"),
                        (f"{cc}=40e-6,60e-6,4e-5", "a value is given twice (40e-6 and 4e-5 are the same number)"),
                        ("contacts.crank_case.clearance_m", "expected FIELD=V1,V2,..."),
                        ("contacts.crank_case.clearance_m=40e-6,", "expected FIELD=V1,V2,..."),
                        ("gravity.acceleration_m_s2=[0,0,-9.8]", "each value names a folder")]:
        out = tmp_path / "never"
        p = orbiter("replay", str(BAGS / "startup"), "--sweep", sweep, "--out", str(out), "--quiet")
        assert p.returncode == 2 and says in p.stderr and "Traceback" not in p.stderr, (sweep, p.stderr)
        assert "--set" not in p.stderr or "a list field is overridden with --set" in p.stderr, p.stderr
        assert p.stderr.count("\n") == 1 and "[1/" not in p.stdout and not (out / "startup").exists(), sweep
