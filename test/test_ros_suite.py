"""The node suite over real DDS: lossless, and the same numbers as the offline pipeline.

Starts pressure_ingest, dynamics and monitor as separate processes, plays a bundled bag into
them with bag_replay (flow control), records their outputs, and compares every published
message with the offline replay of the same bag. Twice: with the suite's internal blocks of samples
(ingest -> dynamics -> monitor -> bag_replay on hidden topics, the default) and with every node on
the documented per-sample topics only (``inputs:=topics``, ``record_source:=topics``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from rosutil import assert_close, isolated_domain, numeric, read_topics, run_on_a_terminal, stamp

from orbiter_ros import outputs
from orbiter_ros.cli._common import bundled_bags_dir
from orbiter_ros.model.design import load_design
from orbiter_ros.replay import ReplayOptions, replay
from orbiter_ros.suite import NODES, run_replay

BAG = "steady-high-load-a"
COMPARED = (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC)


@pytest.fixture(scope="module")
def offline(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    base = tmp_path_factory.mktemp("offline")
    off = replay(bundled_bags_dir() / BAG, load_design(), ReplayOptions(out_dir=base, rrd=True, progress=False))
    return base, off


@pytest.fixture(scope="module", params=["block", "topics"])
def runs(request: pytest.FixtureRequest, offline: tuple[Path, dict[str, object]],
         tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    bag = bundled_bags_dir() / BAG
    base = tmp_path_factory.mktemp("suite")
    off_dir, off = offline
    topics = request.param == "topics"
    live = base / "monitor.rrd"  # the monitor's live Rerun log (every 3rd sample)
    progress: list[dict[str, int]] = []
    ros = run_replay(bag, base / "ros", domain_id=isolated_domain(1 if topics else 0),
                     node_params={"inputs": "topics"} if topics else None,
                     extra_replay_params={"record_source": "topics"} if topics else None,
                     monitor_params={"rerun": str(live), "rerun_every_n": 3}, progress=progress.append)
    return {"bag": bag, "offline": off, "ros": ros, "off_bag": off_dir / "results",
            "ros_bag": base / "ros" / "results", "live_rrd": live, "progress": progress,
            "progress_file": base / "ros" / "logs" / "bag_replay.progress.json"}


def test_lossless_and_nodes_alive(runs: dict) -> None:
    ros = runs["ros"]
    off = runs["offline"]
    assert ros["messages_lost"] == 0
    assert ros["samples_published"] == off["samples"] == ros["samples_acknowledged"]
    log = (runs["ros_bag"].parent / "logs" / "bag_replay.log").read_text()
    assert "links of the suite still not matched" not in log, log  # each node said its outputs matched, in time
    assert all(ros["nodes_alive_at_end"].values()), ros["nodes_alive_at_end"]
    assert ros["latency_median_ms"] is not None and ros["latency_p99_ms"] >= ros["latency_median_ms"]


def test_progress_counts_up_to_the_summary(runs: dict) -> None:
    """bag_replay's progress (run_replay's callback, orbiter suite's bar): ``{}`` while the nodes start, then the
    bag's sample count as the total and counts that never go back, the last of them the summary's."""
    seen = runs["progress"]
    ros = runs["ros"]
    started = [d for d in seen if d]
    assert started and all(seen[seen.index(started[0]):]), seen  # no "not begun" once it has begun
    assert {d["total"] for d in started} == {runs["offline"]["samples"]}, started
    for key in ("published", "done"):
        values = [d[key] for d in started]
        assert values == sorted(values), (key, values)
    assert all(d["done"] <= d["published"] for d in started), started
    assert started[-1] == {"total": ros["samples_published"], "published": ros["samples_published"],
                           "done": ros["samples_acknowledged"], "lost": 0, "late": 0}, started[-1]
    assert not runs["progress_file"].exists()  # a file for the run only


def test_ros_outputs_identical_to_offline(runs: dict) -> None:
    a = read_topics(runs["off_bag"])
    b = read_topics(runs["ros_bag"])
    n = runs["offline"]["samples"]
    for topic in COMPARED:
        ma, mb = a[topic], b[topic]
        assert len(ma) == len(mb) == n, (topic, len(ma), len(mb), n)
        sa = np.array([stamp(m) for _, m in ma])
        sb = np.array([stamp(m) for _, m in mb])
        np.testing.assert_array_equal(sa, sb)
        va = np.array([numeric(m) for _, m in ma])
        vb = np.array([numeric(m) for _, m in mb])
        assert np.isfinite(va).all()
        scale = np.maximum(np.abs(va).max(axis=0), 1e-300)
        err = np.abs(va - vb) / scale
        assert err.max() <= 1e-12, (topic, float(err.max()))
        if hasattr(ma[0][1], "name"):
            assert list(ma[0][1].name) == list(mb[0][1].name)


def test_monitor_logs_the_recording_layout_live(runs: dict, offline: tuple[Path, dict[str, object]]) -> None:
    """The monitor node's Rerun log (``rerun:=monitor.rrd``, ``rerun_every_n:=3``) is the offline recording's
    layout, every 3rd sample: the same entities (pressures and forcing functions included: from the dynamics
    blocks, or with ``inputs:=topics`` from /orbiter/loads) and, entity by entity,
    every 3rd row of the offline ``recording.rrd`` (its stamps; values to 1e-12 of their scale: ROS and offline give
    the same numbers), the crank-order bars row for row (summed over every sample), and an events line per episode
    the monitor published."""
    from test_rerun import column, read_rrd, times

    from orbiter_ros.adapters.rerun_log import entity_paths

    rec = read_rrd(runs["live_rrd"])
    off = read_rrd(offline[0] / "recording.rrd")
    paths = ["/" + p for p in entity_paths(measured=True, probes=False)]
    assert not set(paths) - set(rec), sorted(set(paths) - set(rec))
    assert {"/model/tilt_trajectory", "/measured/tilt_trajectory", "/scene/orbiting_scroll"} <= set(rec)
    for p in paths:
        want = column(off[p], "Scalars:scalars")[::3]
        got = column(rec[p], "Scalars:scalars")
        np.testing.assert_array_equal(times(rec[p], "time"), times(off[p], "time")[::3], err_msg=p)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * max(float(np.abs(want).max()), 1e-300),
                                   err_msg=p)
    # the wobble by crank order is summed over every sample, not every 3rd: the offline bars, row for row
    from test_rerun import bars

    for p in ("/model/orders/z_o_um", "/model/orders/tilt_mrad", "/measured/orders/z_o_um"):
        (got, st_got, _), (want, st_want, _) = bars(rec[p]), bars(off[p])
        assert len(got) > 100 and np.array_equal(st_got, st_want), p
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * float(np.abs(b).max()), err_msg=p)
    # one text line per episode the monitor published (the offline run also closes the episode still open at the
    # end of the bag; a node cannot know the bag ended)
    published = sum(len(m.status) for _, m in read_topics(runs["ros_bag"])[outputs.EVENTS_TOPIC])
    assert len(column(rec["/contact/events"], "TextLog:text")) == published > 0


def test_events_match(runs: dict) -> None:
    """The ROS suite reports the same contact episodes as the offline run, the last one too: at the end of the bag
    the replayer calls the monitor's end-of-stream service, which closes the episodes still open at the last sample
    (as the offline replay does)."""
    def episodes(bag: Path) -> set[tuple[str, ...]]:
        out = set()
        for _, arr in read_topics(bag).get(outputs.EVENTS_TOPIC, []):
            for st in arr.status:
                kv = {k.key: k.value for k in st.values}
                out.add((kv["family"], kv["onset_t_s"], kv["release_t_s"], kv["peak_force_N"]))
        return out

    ea, eb = episodes(runs["off_bag"]), episodes(runs["ros_bag"])
    assert eb, "the reference bag has contact episodes"
    assert eb == ea
    assert runs["ros"]["episodes_closed_at_end"] >= 1  # on this bag a contact is open at the end


def test_report_of_the_suite_results_is_the_offline_report(runs: dict, tmp_path: Path) -> None:
    """``orbiter suite``'s report/ (report_from_results on its results bag): the offline replay's summary, every
    number of it to 1e-12 (the suite's outputs are the offline ones to 1e-12), and the same plots written."""
    from orbiter_ros.replay import report_from_results

    rep = report_from_results(runs["ros_bag"], runs["bag"], load_design(), tmp_path / "report")
    off = runs["offline"]
    for key in ("samples", "data_duration_s", "design_frequencies_hz", "wobble", "contacts", "contact_changes",
                "lift_off", "measured_crank_case", "model_vs_measured", "revolutions", "first_revolution", "orders"):
        assert_close(rep[key], off[key], key)
    assert json.loads((tmp_path / "report" / "summary.json").read_text())["samples"] == off["samples"]
    for png in ("pressures.png", "loads.png", "wobble.png", "revolutions.png", "orders.png"):
        assert (tmp_path / "report" / png).stat().st_size > 20_000, png


def test_results_bags_record_the_design_they_were_computed_with(runs: dict) -> None:
    """The suite's and the offline results bags say in their metadata which design computed them (name and
    fingerprint, the same for both; ``orbiter report`` checks it against the design it is given)."""
    from orbiter_ros.adapters.bag import bag_summary
    from orbiter_ros.model.design import design_fingerprint

    want = {"design": "reference-residential-scroll", "design_fingerprint": design_fingerprint(load_design())}
    for bag in (runs["ros_bag"], runs["off_bag"]):
        cd = bag_summary(bag).custom_data
        assert {k: cd.get(k) for k in want} == want, (bag, cd)


def test_the_suite_gives_its_nodes_no_parameter_they_lack(runs: dict) -> None:
    """orbiter suite's parameters (config/nodes.yaml, its own -p) raise no misspelt-parameter warning in any node's
    log (``warn_misspelt_parameters``)."""
    logs = list((runs["ros_bag"].parent / "logs").glob("*.log"))
    assert len(logs) >= 4, logs
    for log in logs:
        assert "did you mean" not in log.read_text(errors="replace"), log


def test_summary_is_json(runs: dict) -> None:
    json.dumps(runs["ros"])
    assert runs["ros"]["realtime_factor"] > 0


def test_orbiter_suite_cli_live_rerun_log(tmp_path: Path) -> None:
    """``orbiter suite --composed --rrd FILE --rrd-every 5``: the composed nodes' monitor writes the Rerun log, every
    5th sample of the bag (its stamps), the suite still lossless; a bad --rrd is a clean error."""
    import os
    import subprocess
    import sys

    from test_rerun import read_rrd, times

    bag = bundled_bags_dir() / BAG
    live = tmp_path / "live.rrd"
    env = {**os.environ, "ROS_DOMAIN_ID": str(isolated_domain(7))}
    rc, stdout, terminal = run_on_a_terminal([sys.executable, "-m", "orbiter_ros", "suite", str(bag), "--out",
                                              str(tmp_path / "s"), "--no-record", "--composed", "--rrd", str(live),
                                              "--rrd-every", "5", "--json"], env, 300)
    assert rc == 0, terminal[-3000:]
    n = len(read_topics(bag)["/rig/crank"])
    assert f"suite {BAG}: starting the nodes" in terminal and f"{n}/{n}" in terminal  # the progress bar
    assert json.loads(stdout)["messages_lost"] == 0
    # the printed summary is the file's, the nodes' part included
    assert json.loads((tmp_path / "s" / "suite_summary.json").read_text()) == json.loads(stdout)
    assert json.loads(stdout)["node_exit_codes"] == {"composed": 0}  # the three nodes in one process
    crank = np.array([stamp(m) for _, m in read_topics(bag)["/rig/crank"]], dtype=np.int64)
    np.testing.assert_array_equal(times(read_rrd(live)["/model/wobble/z_o_um"], "time"), crank[::5])
    bad = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", str(bag), "--rrd", str(tmp_path / "x.txt")],
                         capture_output=True, text=True, timeout=60, env=env)
    assert bad.returncode != 0 and "ends in .rrd" in bad.stderr and "Traceback" not in bad.stderr


def test_orbiter_suite_does_not_wait_for_a_viewer_that_is_not_there(tmp_path: Path) -> None:
    """``orbiter suite --connect URL`` with nothing listening: one warning, the monitor runs without a Rerun log, the
    suite lossless and every node exits 0 (before: Rerun's connecting sink held the monitor back, the lock-step
    suite ran at 0.36x real time instead of ~5x, and the monitor was killed at the end, exit -9)."""
    import os
    import subprocess
    import sys

    from test_rerun import no_viewer

    env = {**os.environ, "ROS_DOMAIN_ID": str(isolated_domain(8))}
    with no_viewer("closed") as url:
        r = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", str(bundled_bags_dir() / BAG), "--out",
                            str(tmp_path / "s"), "--no-record", "--connect", url],
                           capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((tmp_path / "s" / "suite_summary.json").read_text())
    assert s["messages_lost"] == 0
    assert s["node_exit_codes"] == dict.fromkeys(("pressure_ingest", "dynamics", "monitor"), 0), s["node_exit_codes"]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and url in lines[0] and "not streaming to it" in lines[0], r.stderr
    # the terminal's summary: lines, with the file's numbers
    out = r.stdout.splitlines()
    assert out[0].startswith(f"replayed {s['samples_published']} samples (") and out[0].endswith(
        f"{s['realtime_factor']:.2f}x real time, lossless"), r.stdout
    assert f"median {s['latency_median_ms']:.1f} ms" in out[1] and "CPU per sample (us): bag_replay " in out[2]
    assert "results/" not in out[3] and "suite_summary.json" in out[3], r.stdout  # --no-record
    # again into the same --out: refused before any node starts, the first run's outputs untouched
    before = (tmp_path / "s" / "suite_summary.json").read_bytes()
    again = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", str(bundled_bags_dir() / BAG), "--out",
                            str(tmp_path / "s"), "--no-record"], capture_output=True, text=True, timeout=120, env=env)
    assert again.returncode == 2 and "outputs of an earlier run exist (logs, suite_summary.json); add --force" in \
        again.stderr and "Traceback" not in again.stderr, again.stderr
    assert (tmp_path / "s" / "suite_summary.json").read_bytes() == before


def test_suite_refuses_a_shared_ros_domain(tmp_path: Path) -> None:
    """Something already publishing the rig topics on the run's ROS domain (a live rig, another replay: here a real
    rclpy publisher on /rig/crank in a process of its own): ``orbiter suite`` refuses, one line naming the domain and
    what is on it, before any node of the run joins the domain (they start during the look, held at their gates), and
    keeps nothing of the run (or, when its look missed it, bag_replay refuses before its first sample). The rig
    process lists every node it saw on the domain. Before: the two runs' samples mixed, 5273 samples acknowledged of
    2161 published, ``messages_lost: -3112``."""
    import os
    import subprocess
    import sys

    from orbiter_ros.suite import ros_env

    dom = isolated_domain(9)
    env = ros_env(dom)  # the discovery settings of the suite's own processes
    rig = subprocess.Popen([sys.executable, "-c", (
        "import rclpy, sys\nfrom rclpy.node import Node\nfrom sensor_msgs.msg import JointState\nrclpy.init()\n"
        "import threading\nn = Node('live_rig')\nn.create_publisher(JointState, '/rig/crank', 10)\n"
        "done = threading.Event()\n"
        "threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()\n"
        "print('up', flush=True)\nseen = set()\nwhile not done.is_set():\n    rclpy.spin_once(n, timeout_sec=0.05)\n"
        "    seen.update(n.get_node_names())\nprint(','.join(sorted(seen)), flush=True)\n")],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert rig.stdout is not None and rig.stdout.readline().strip() == "up"
        r = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", str(bundled_bags_dir() / BAG), "--out",
                            str(tmp_path / "s"), "--no-record"], capture_output=True, text=True, timeout=300,
                           env={**os.environ, "ROS_DOMAIN_ID": str(dom)})
    finally:
        seen = set(rig.communicate(timeout=30)[0].split()[-1].split(","))  # its stdin closed: it exits
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-3000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr[-3000:]
    assert f"ROS domain {dom} is shared" in lines[0] and "/rig/crank" in lines[0], r.stderr[-3000:]
    if "bag_replay failed" in lines[0]:  # the launcher's look (3 s of discovery) missed it, so bag_replay's check
        # refused, still before its first sample
        assert lines[0].startswith("orbiter suite: error: bag_replay failed (exit 2): "), lines[0]
        assert "samples_published" not in (tmp_path / "s" / "logs" / "bag_replay.log").read_text()
        assert "(seen after sample 0)" in lines[0], lines[0]
    else:
        assert "live_rig" in seen and not seen & {*NODES, "bag_replay"}, seen  # none of the run's nodes joined
        assert not (tmp_path / "s" / "logs").exists()  # and nothing of the run is kept: a run again needs no --force


def test_two_suites_on_one_domain_never_mix(tmp_path: Path) -> None:
    """Two ``orbiter suite`` runs started together on one ROS domain: each either finishes lossless on its own
    samples or stops with the shared-domain error; never a mixed result (the replayer's check of the graph before
    sample 0, and of the answers' stamp order after it)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "ROS_DOMAIN_ID": str(isolated_domain(10))}
    runs = [subprocess.Popen([sys.executable, "-m", "orbiter_ros", "suite", str(bundled_bags_dir() / bag), "--out",
                              str(tmp_path / bag), "--no-record", "--json"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env) for bag in (BAG, "startup")]
    done = [p.communicate(timeout=300) for p in runs]
    for p, (out, err) in zip(runs, done, strict=True):
        if p.returncode == 0:
            s = json.loads(out)
            assert s["messages_lost"] == 0 and s["samples_acknowledged"] == s["samples_published"], s
        else:
            assert p.returncode == 2 and "is shared" in err and "Traceback" not in err, err[-3000:]
    assert any(p.returncode == 2 for p in runs)  # they cannot both have had the domain to themselves


@pytest.mark.parametrize("others", [NODES, ("pressure_ingest", "dynamics")], ids=["a-whole-suite", "no-monitor"])
def test_a_suite_that_comes_up_mid_replay_stops_the_replay(others: tuple[str, ...], tmp_path: Path) -> None:
    """A second suite's nodes coming up on the domain while a replay runs (they take its samples, and their
    monitor answers it): the replay stops with the shared-domain error once the graph shows them, instead of
    finishing with mixed numbers (the replayer looks at the graph every 0.25 s over the whole replay, not only
    before sample 0; CI once saw a mixed run exit 1 with no word why). Paced at 0.05x: played to its end it
    would take 40 s, time for the other nodes to come up on a slow machine.

    Without their monitor (no second /orbiter/wobble), or before it is up, the other nodes feed this suite's
    stamps it has seen already, and a node rejects them: that rejection is said as the shared domain too (CI: it
    was "monitor node: 8 message(s) of /orbiter/_dynamics_block ... ignored", a wrong diagnosis)."""
    import os
    import subprocess
    import sys
    import time

    from orbiter_ros.suite import start_nodes

    dom = isolated_domain(11)
    a = subprocess.Popen([sys.executable, "-m", "orbiter_ros", "suite", str(bundled_bags_dir() / BAG), "--out",
                          str(tmp_path / "a"), "--no-record", "--rate", "0.05"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env={**os.environ, "ROS_DOMAIN_ID": str(dom)})
    log = tmp_path / "a" / "logs" / "bag_replay.log"
    t_end = time.monotonic() + 180
    while a.poll() is None and time.monotonic() < t_end and not (log.exists() and "the suite is up" in
                                                                  log.read_text(errors="replace")):
        time.sleep(0.1)
    assert a.poll() is None, a.communicate()
    other = start_nodes(tmp_path / "b", domain_id=dom, nodes=others)  # another suite's, without their launcher's look
    try:
        out, err = a.communicate(timeout=120)
    finally:
        other.stop()
    assert a.returncode == 2 and "Traceback" not in err, (a.returncode, err[-3000:], out[-1000:])
    line = err.strip().splitlines()[-1]
    assert f"ROS domain {dom} is shared" in line, err[-3000:]
    m = re.search(r"seen after sample (\d+)", line)
    assert m is not None and int(m.group(1)) < 2000, line  # mid-replay, not at the end of the bag's 2161 samples
