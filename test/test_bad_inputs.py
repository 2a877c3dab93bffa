"""The bad-input corpus through the real CLI: ``orbiter replay`` and ``orbiter bag-info`` as processes.

For every case of ``test/bad_inputs`` (one defect per bag): an error case exits 2 with one line on
stderr naming the topic/channel and the sample; a continue case exits 0 and says where (a note);
never a traceback, never a hang (subprocess timeouts), never a NaN in what was written (the
results bag is read back with rosbags' AnyReader). A replay that fails at 60 % of a long bag
leaves a readable results bag and ``.rrd`` holding every sample before the bad one,
and says where it stopped. Each design-file error of ``test/test_design.py`` goes through
``orbiter replay --config``.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from bad_inputs import BAG_CASES, N_SAMPLES, BagCase, tiled_rig, write_rig_bag
from rosutil import numeric, read_topics, stamp

from orbiter_ros import outputs

TIMEOUT_S = 300.0
"""A subprocess running longer than this is a hang (a 400-sample replay takes ~10 s on a busy machine)."""
ORBITER = [sys.executable, "-m", "orbiter_ros"]


def run_both(cmds: list[list[str]]) -> list[subprocess.CompletedProcess[str]]:
    """Run the commands concurrently; fail (not hang) if one outlives TIMEOUT_S."""
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    out = []
    for c, p in zip(cmds, procs, strict=True):
        try:
            so, se = p.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            pytest.fail(f"hang: {' '.join(c)} still running after {TIMEOUT_S:g} s")
        out.append(subprocess.CompletedProcess(c, p.returncode, so, se))
    return out


def assert_clean_error(r: subprocess.CompletedProcess[str], command: str, words: tuple[str, ...]) -> str:
    """Exit 2, no traceback, one error line on stderr holding every word; returns that line."""
    assert "Traceback" not in r.stderr + r.stdout, r.stderr[-3000:]
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"orbiter {command}: error: ")
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def read_results(results: Path) -> dict[str, list[tuple[int, Any]]]:
    """The results bag read back; asserts every number in it is finite and the contact invariants hold."""
    msgs = read_topics(results)
    for topic in (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC):
        for _t, m in msgs.get(topic, []):
            v = numeric(m)
            assert np.isfinite(v).all(), (topic, stamp(m), v)
    tol = 1e-6  # m: the solver's penetration tolerance is far below
    for _t, m in msgs.get(outputs.CONTACT_TOPIC, []):
        assert min(m.effort) >= 0.0, m.effort  # contact forces (N)
        assert min(m.position) >= -tol, m.position  # smallest gaps (m)
    return msgs


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("bad_inputs")


@pytest.mark.parametrize("case", BAG_CASES, ids=[c.name for c in BAG_CASES])
def test_bag_case(case: BagCase, corpus: Path) -> None:
    bag = case.build(corpus / case.name)
    out = corpus / f"out-{case.name}"
    rep, info = run_both([[*ORBITER, "replay", str(bag), "--out", str(out), "--quiet", "--no-rrd"],
                          [*ORBITER, "bag-info", str(bag)]])
    # orbiter replay
    if case.replay == "error":
        line = assert_clean_error(rep, "replay", case.replay_words)
        assert "stopped" in line or "cannot read bag" in line or "neither" in line
        if (out / "results").exists():  # anything written before the error is readable and finite
            read_results(out / "results")
    else:
        assert "Traceback" not in rep.stderr, rep.stderr[-3000:]
        assert rep.returncode == 0, rep.stderr[-3000:]
        summary = json.loads((out / "summary.json").read_text())
        notes = " | ".join(summary["notes"])
        for w in case.replay_words:
            assert w in notes, (w, notes)
        msgs = read_results(out / "results")
        n_in = N_SAMPLES - (50 if case.name == "short-dropout" else 0)
        assert summary["samples"] == n_in
        assert len(msgs[outputs.STATE_TOPIC]) == n_in
    # orbiter bag-info
    if case.bag_info == "error":
        assert_clean_error(info, "bag-info", case.bag_info_words[:1])
        text = info.stdout + info.stderr
        for w in case.bag_info_words:
            assert w in text, (w, text)
    else:
        assert "Traceback" not in info.stderr, info.stderr[-3000:]
        assert info.returncode == 0, info.stderr[-3000:]
        notes = [ln for ln in info.stdout.splitlines() if ln.startswith("note: ")]
        assert any(all(w in n for w in case.bag_info_words) for n in notes), info.stdout


# ------------------------------------------------------------------------------------------------
# a replay that fails mid-bag keeps everything written so far
# ------------------------------------------------------------------------------------------------
def rrd_times(path: Path, entity: str = "/model/wobble/z_o_um") -> np.ndarray:
    """The ``time`` timeline (ns) of one entity's rows in an .rrd (rerun.chunk.RrdReader)."""
    from rerun.chunk import RrdReader

    batches = [c.to_record_batch() for c in RrdReader(path).stream().to_chunks() if c.entity_path == entity]
    t = [b.column("time").cast("int64").to_numpy() for b in batches if "time" in b.schema.names]
    return np.sort(np.concatenate(t)) if t else np.zeros(0, np.int64)


def test_failure_mid_bag_keeps_outputs(corpus: Path) -> None:
    n, bad = 10_000, 6_000
    d = tiled_rig(n)
    d.pressures_pa[bad, 1] = math.nan
    bag = write_rig_bag(corpus / "nan-at-60pct", d)
    out = corpus / "out-nan-at-60pct"
    (r,) = run_both([[*ORBITER, "replay", str(bag), "--out", str(out), "--quiet"]])
    line = assert_clean_error(r, "replay", ("/rig/pressures", f"sample {bad}", "'t2'", "stopped after"))
    m = re.search(r"stopped after (\d+) of (\d+) samples \(last processed: stamp (\d+) ns", line)
    assert m, line
    done, total, last = (int(g) for g in m.groups())
    assert total == n and done == bad  # every sample before the bad one is kept
    assert last == int(d.stamp_ns[done - 1])
    msgs = read_results(out / "results")
    st = [stamp(m) for _t, m in msgs[outputs.STATE_TOPIC]]
    np.testing.assert_array_equal(st, d.stamp_ns[:done])
    t = rrd_times(out / "recording.rrd")
    np.testing.assert_array_equal(t, d.stamp_ns[:done])
    s = json.loads((out / "summary.json").read_text())
    assert s["samples"] == done and s["last_sample_stamp_ns"] == last and "sample 6000" in s["error"]


# ------------------------------------------------------------------------------------------------
# design files with each kind of error (the catalogue of test_design.py) through orbiter replay --config
# ------------------------------------------------------------------------------------------------
_DRIVER = textwrap.dedent("""
    import contextlib, io, json, sys
    from orbiter_ros.cli import main
    res = []
    for f, out in json.loads(sys.argv[1]):
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                rc = main(["replay", "--config", f, "--out", out, "--quiet"])
        except BaseException as e:  # anything escaping main() is what a user would see as a traceback
            rc, err = -1, io.StringIO(f"ESCAPED {type(e).__name__}: {e}")
        res.append([rc, err.getvalue()])
    print(json.dumps(res))
""")


def test_design_errors_through_replay_cli(tmp_path: Path) -> None:
    from test_design import CASES

    jobs = []
    for i, (_what, data, _field, _words) in enumerate(CASES):
        f = tmp_path / f"design{i}.yaml"
        f.write_text(yaml.safe_dump(data))
        jobs.append([str(f), str(tmp_path / f"out{i}")])
    # every case in one process (the CLI's main(), as the console script calls it) ...
    r = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps(jobs)], capture_output=True, text=True,
                       timeout=TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for (what, _data, field, words), (f, out), (rc, err) in zip(CASES, jobs, res, strict=True):
        assert rc == 2, (what, rc, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("orbiter replay: error: "), (what, err)
        assert f in lines[0] and f"'{field}'" in lines[0] and words in lines[0], (what, lines[0])
        assert not Path(out).exists(), what  # nothing written for an invalid design
    # ... and three of them as real processes (exit code and stderr end to end)
    picks = [0, 12, 14]
    procs = run_both([[*ORBITER, "replay", "--config", jobs[i][0], "--out", jobs[i][1], "--quiet"] for i in picks])
    for i, p in zip(picks, procs, strict=True):
        assert_clean_error(p, "replay", (jobs[i][0], f"'{CASES[i][2]}'", CASES[i][3]))


# ------------------------------------------------------------------------------------------------
# output paths that cannot be written: every subcommand's output options, checked before any work
# ------------------------------------------------------------------------------------------------
_ARGV_DRIVER = textwrap.dedent("""
    import contextlib, io, json, sys
    from orbiter_ros.cli import main
    res = []
    for argv in json.loads(sys.argv[1]):
        err, out = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                rc = main(argv)
        except BaseException as e:  # anything escaping main() is what a user would see as a traceback
            rc, err = -1, io.StringIO(f"ESCAPED {type(e).__name__}: {e}")
        res.append([rc, err.getvalue(), out.getvalue()])
    print(json.dumps(res))
""")


def run_in_one_process(argvs: list[list[str]]) -> list[tuple[int, str, str]]:
    """``(exit code, stderr, stdout)`` of ``orbiter`` with each command line, all in one process (_ARGV_DRIVER)."""
    r = subprocess.run([sys.executable, "-c", _ARGV_DRIVER, json.dumps(argvs)], capture_output=True, text=True,
                       timeout=TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-3000:]
    return [tuple(x) for x in json.loads(r.stdout.strip().splitlines()[-1])]


def test_unwritable_outputs_are_clean_errors(tmp_path: Path) -> None:
    """A file where a folder must be, or a folder where a file must be: exit 2 and one line naming the option
    and the path, nothing computed or written (before, most of these were tracebacks, and ``geometry --plot DIR``
    wrote ``DIR.png`` while saying it wrote ``DIR``)."""
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder\n")
    a_dir = tmp_path / "a_dir"
    a_dir.mkdir()
    f, d = str(a_file), str(a_dir)
    cases = [
        (["replay", "--out", f], "--out", f"{f} is a file"),
        (["replay", "--out", f"{f}/sub"], "--out", f"{f} is a file"),
        (["suite", "--out", f], "--out", f"{f} is a file"),
        (["suite", "--rrd", f"{f}/x.rrd"], "--rrd", f"{f} is a file"),
        (["simulate", "--revs", "1", "--out", f"{f}/x.csv"], "--out", f"{f} is a file"),
        (["simulate", "--revs", "1", "--plot", d], "--plot", "is a folder"),
        (["loads", "--synthetic", "--out", d], "--out", "is a folder"),
        (["loads", "--synthetic", "--plot", f"{f}/p.png"], "--plot", f"{f} is a file"),
        (["loads", "--synthetic", "--write-pressures", f"{f}/p.csv"], "--write-pressures", f"{f} is a file"),
        (["geometry", "--plot", d], "--plot", "is a folder"),
        (["geometry", "--out", f"{f}/g.csv"], "--out", f"{f} is a file"),
        (["rig-sim", "--scenario", "startup", "--duration", "0.05", "--out", f"{f}/bag"], "--out", f"{f} is a file"),
        (["rig-sim", "--all", "--out-dir", f], "--out-dir", f"{f} is a file"),
    ]
    for (argv, option, words), (rc, err, out) in zip(cases, run_in_one_process([c[0] for c in cases]), strict=True):
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1, (argv, rc, err)
        assert lines[0].startswith(f"orbiter {argv[0]}: error: {option} "), (argv, lines[0])
        assert words in lines[0], (argv, lines[0])
        assert "wrote" not in out and "replayed" not in out, (argv, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_dir", "a_file"] and not any(a_dir.iterdir())
    assert a_file.read_text() == "not a folder\n"
    # and one as a real process: exit code and stderr end to end
    p = subprocess.run([*ORBITER, "geometry", "--plot", d], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert_clean_error(p, "geometry", ("--plot", d, "is a folder"))
    assert not Path(d + ".png").exists()


def test_bad_numeric_options_are_clean_errors(tmp_path: Path) -> None:
    """Out-of-range numbers a user can type: exit 2 and one line naming the option (``--seed -3`` was a numpy
    traceback; ``--max-samples -5`` replayed the whole bag)."""
    cases = [
        (["rig-sim", "--scenario", "startup", "--seed", "-3", "--out", str(tmp_path / "b1")], "--seed"),
        (["rig-sim", "--scenario", "startup", "--duration", "nan", "--out", str(tmp_path / "b2")], "--duration"),
        (["rig-sim", "--scenario", "startup", "--duration", "0", "--out", str(tmp_path / "b3")], "--duration"),
        (["replay", "--max-samples", "-5", "--quiet", "--out", str(tmp_path / "r")], "--max-samples"),
        (["replay", "--rrd-every", "0", "--quiet", "--out", str(tmp_path / "r")], "--rrd-every"),
        (["suite", "--rate", "-1", "--out", str(tmp_path / "s")], "--rate"),
        (["suite", "--rate", "nan", "--out", str(tmp_path / "s")], "--rate"),
        (["suite", "--window", "0", "--out", str(tmp_path / "s")], "--window"),
        (["loads", "--synthetic", "--p-suction", "2e6", "--p-discharge", "1e6", "--out", str(tmp_path / "l.csv")],
         "--p-discharge"),
        (["loads", "--synthetic", "--p-backchamber", "-1", "--out", str(tmp_path / "l.csv")], "--p-backchamber"),
        (["loads", "--synthetic", "--n-polytropic", "0", "--out", str(tmp_path / "l.csv")], "--n-polytropic"),
    ]
    for (argv, option), (rc, err, _out) in zip(cases, run_in_one_process([c[0] for c in cases]), strict=True):
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1, (argv, rc, err)
        assert lines[0].startswith(f"orbiter {argv[0]}: error: {option} must be"), (argv, lines[0])
    assert not any(tmp_path.iterdir())  # nothing written


def test_closed_stdout_is_quiet() -> None:
    """``orbiter ... | head``: stdout closed under the command is exit 141 (SIGPIPE's) and nothing on stderr, not
    ``error: Broken pipe`` or a traceback."""
    code = textwrap.dedent("""
        import os, sys
        r, w = os.pipe()
        os.close(r)
        os.dup2(w, 1)  # stdout: a pipe nobody reads any more
        sys.stdout = os.fdopen(1, "w", buffering=1)
        from orbiter_ros.cli import main
        sys.exit(main(["modes"]))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 141, (p.returncode, p.stderr)
    assert p.stderr == ""


def test_binary_input_files_are_clean_errors(tmp_path: Path) -> None:
    """A binary file where a CSV or YAML is expected: one line naming the file and the first bad byte (was a
    UnicodeDecodeError traceback)."""
    b = tmp_path / "binary"
    b.write_bytes(b"a: \xff\xfe\x00")
    cases = [(["simulate", "--loads", str(b)], "cannot read loads file"),
             (["loads", "--pressures", str(b)], "cannot read pressure file"),
             (["modes", "--config", str(b)], "cannot read design file"),
             (["rig-sim", "--scenarios", str(b), "--scenario", "x", "--out", str(tmp_path / "o")],
              "cannot read scenarios")]
    for (argv, words), (rc, err, _out) in zip(cases, run_in_one_process([c[0] for c in cases]), strict=True):
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1, (argv, rc, err)
        assert str(b) in lines[0] and words in lines[0] and "not UTF-8 text (byte 3 is 0xff)" in lines[0], lines[0]


def test_unreadable_bag_leaves_no_output_folder(tmp_path: Path) -> None:
    """A bag that cannot be opened (its metadata.yaml not YAML): one line naming it, and no (empty) output folder
    left behind."""
    import shutil

    from orbiter_ros.cli._common import bundled_bags_dir

    bag = tmp_path / "bag"
    shutil.copytree(bundled_bags_dir() / "startup", bag)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    out = tmp_path / "out" / "r"
    p = subprocess.run([*ORBITER, "replay", str(bag), "--out", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=TIMEOUT_S)
    assert_clean_error(p, "replay", (str(bag), "cannot read bag", "metadata.yaml"))
    assert not (tmp_path / "out").exists()


def test_a_folder_of_bags_is_named_as_such() -> None:
    """``orbiter replay bags`` (the folder holding the bags, not a bag): one line listing them and how to give one
    (was: ``cannot read bag (FileNotFoundError: Expected metadata file 'bags' does not exist.)``)."""
    from orbiter_ros.cli._common import bundled_bags_dir

    d = bundled_bags_dir()
    p = subprocess.run([*ORBITER, "replay", str(d), "--quiet"], capture_output=True, text=True, timeout=TIMEOUT_S)
    line = assert_clean_error(p, "replay", (str(d), "a folder of bags", "startup", "steady-high-load-a"))
    assert f"e.g. {d / 'startup'}" in line


def test_full_disk_mid_replay_is_one_line(tmp_path: Path) -> None:
    """The outputs' file system refusing a write mid-replay (a real write failure: the process's file-size limit,
    RLIMIT_FSIZE, at 200 kB, as a full disk would): exit 2, one line from us naming the folder and where it stopped,
    no traceback (before: ``error: No space left on device`` with no file named; a close failing on the same disk
    could replace the error)."""
    import resource
    import signal

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    out = tmp_path / "r"
    p = subprocess.run([*ORBITER, "replay", "--out", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=TIMEOUT_S, preexec_fn=limit)
    assert "Traceback" not in p.stderr and p.returncode == 2, p.stderr
    ours = [ln for ln in p.stderr.splitlines() if ln.startswith("orbiter replay: ")]  # (Rerun logs its own too)
    assert len(ours) == 1, p.stderr
    assert ours[0].startswith(f"orbiter replay: error: {out}") and "File too large while writing the outputs" in ours[0]
    assert "stopped after" in ours[0] and " of 2161 samples" in ours[0], ours[0]
