"""Interruption: SIGINT/SIGTERM mid-run leaves a readable results bag and ``.rrd`` and says where it stopped.

``orbiter replay`` (offline): the signal is sent once the progress bar shows the first chunk done;
the replay stops at the next chunk boundary, closes its outputs, exits 130 and prints the
number of samples and the stamp of the last one. The results bag (rosbags AnyReader) and the
``.rrd`` (rerun.chunk.RrdReader) hold exactly the bag's first N samples, N and the stamp as printed.

The node suite: the signal goes to the ``bag_replay`` node (which records the results bag) while
the suite is mid-replay; rclpy turns SIGINT into KeyboardInterrupt and SIGTERM into a context
shutdown (ExternalShutdownException) — both must close the results bag, print where it stopped
and exit 130 / 143. Every output topic in the bag then holds the first samples of the input, in
order, without a hole; the acknowledged topic ends at the stamp printed.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bad_inputs import RigData, tiled_rig, write_rig_bag
from rosutil import isolated_domain, read_topics, stamp
from test_bad_inputs import read_results, rrd_times

from orbiter_ros import outputs
from orbiter_ros.adapters.bag import chunk_sizes
from orbiter_ros.replay import PACE_SAMPLES, ReplayOptions
from orbiter_ros.suite import processes_on_domain

N_OFFLINE = 60_000
"""Samples of the offline bag (55.6 s of rig data at 1080 Hz)."""
N_SUITE = 20_000
"""Samples of the node-suite bag (18.5 s)."""


@pytest.fixture(scope="module")
def long_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, RigData]:
    d = tiled_rig(N_OFFLINE)
    return write_rig_bag(tmp_path_factory.mktemp("long") / "long", d), d


class StderrReader(threading.Thread):
    """Collects a process's stderr (tqdm's progress bar writes '\\r'-separated updates)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        super().__init__(daemon=True)
        self.proc, self.buf = proc, bytearray()

    def run(self) -> None:
        assert self.proc.stderr is not None
        while chunk := self.proc.stderr.read1(4096):  # type: ignore[attr-defined]
            self.buf += chunk

    def progress(self) -> int:
        done = [int(m.group(1)) for m in re.finditer(rb"(\d+)/\d+ \[", bytes(self.buf))]
        return max(done, default=0)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_replay_interrupted(sig: signal.Signals, long_bag: tuple[Path, RigData], tmp_path: Path) -> None:
    bag, d = long_bag
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "orbiter_ros", "replay", str(bag), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    err = StderrReader(p)
    err.start()
    t_end = time.monotonic() + 240
    while err.progress() < 4096 and p.poll() is None and time.monotonic() < t_end:
        time.sleep(0.05)
    assert p.poll() is None, "the replay ended before it could be interrupted"
    p.send_signal(sig)
    try:
        so, _ = p.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("hang: the replay did not stop after the signal")
    err.join(5)
    stdout = so.decode()
    assert b"Traceback" not in err.buf, err.buf.decode(errors="replace")[-3000:]
    assert p.returncode == 130, (p.returncode, stdout, err.buf[-2000:])
    m = re.search(rf"INTERRUPTED by {sig.name} after (\d+) samples", stdout)
    assert m, stdout
    n = int(m.group(1))
    chunk = ReplayOptions(out_dir=Path()).chunk_samples
    ends = set(itertools.accumulate(itertools.islice(chunk_sizes(chunk, PACE_SAMPLES), N_OFFLINE // 64)))
    assert 4096 <= n < N_OFFLINE and n in ends  # at a chunk boundary (64, 192, 448, then every 512), mid-bag
    last = int(d.stamp_ns[n - 1])
    assert f"stopped at sample stamp {last}" in stdout, stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] and s["stopped_by"] == sig.name and s["samples"] == n
    assert s["last_sample_stamp_ns"] == last
    msgs = read_results(out / "results")  # readable, finite, contact invariants
    for topic in (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC):
        np.testing.assert_array_equal([stamp(x) for _t, x in msgs[topic]], d.stamp_ns[:n], err_msg=topic)
    np.testing.assert_array_equal(rrd_times(out / "recording.rrd"), d.stamp_ns[:n])


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_suite_bag_replay_interrupted(sig: signal.Signals, code: int, tmp_path: Path) -> None:
    pytest.importorskip("rclpy")
    from orbiter_ros.suite import node_cmd, start_nodes

    d = tiled_rig(N_SUITE)
    bag = write_rig_bag(tmp_path / "bag", d)
    results = tmp_path / "results"
    suite = start_nodes(tmp_path / "logs", domain_id=isolated_domain(50 + int(sig)))
    log = tmp_path / "bag_replay.log"
    try:
        with log.open("wb") as f:
            params = {"bag": str(bag), "rate": 0.0, "record": str(results),
                      "wait_for_nodes_s": 180.0, "stall_timeout_s": 120.0}  # a busy machine may recompile numba
            rp = subprocess.Popen(node_cmd("bag_replay", params), stdout=f, stderr=subprocess.STDOUT, env=suite.env)

            def size() -> int:
                return sum(x.stat().st_size for x in results.glob("*.mcap")) if results.exists() else 0

            t_end = time.monotonic() + 300
            while size() < 300_000 and rp.poll() is None and time.monotonic() < t_end:
                time.sleep(0.1)
            assert rp.poll() is None, log.read_text()[-3000:]
            rp.send_signal(sig)
            try:
                rc = rp.wait(60)
            except subprocess.TimeoutExpired:
                rp.kill()
                pytest.fail("hang: bag_replay did not stop after the signal")
    finally:
        suite.stop()
    text = log.read_text(errors="replace")
    assert "Traceback" not in text, text[-3000:]
    assert rc == code, text[-3000:]
    m = re.search(rf"interrupted by {sig.name}.* after (\d+) samples published, (\d+) done \(last done: stamp "
                  r"(-?\d+) ns\)", text)
    assert m, text[-3000:]
    n_pub, n_done, last = (int(g) for g in m.groups())
    assert 0 < n_done <= n_pub < N_SUITE
    msgs = read_results(results)
    wob = [stamp(x) for _t, x in msgs[outputs.WOBBLE_TOPIC]]
    assert len(wob) == n_done and wob[-1] == last
    for topic in (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC):
        st = np.array([stamp(x) for _t, x in msgs[topic]])
        assert len(st) >= n_done, topic
        np.testing.assert_array_equal(np.sort(st), d.stamp_ns[:len(st)], err_msg=topic)  # a prefix, no hole
    assert read_topics(results)  # the events topic too: the whole bag deserialises


def test_node_interrupted_right_after_ready() -> None:
    """SIGINT the moment a node logs "ready" (before its executor's loop runs; a fresh-clone CI run hit this during
    the executor's import): a normal stop, exit 0 with its stats, no traceback (before: a KeyboardInterrupt
    traceback and death by SIGINT, 3 of 3 tries)."""
    from orbiter_ros.suite import node_cmd, ros_env

    p = subprocess.Popen(node_cmd("pressure_ingest", {}), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         env=ros_env(isolated_domain(70)), text=True)
    assert p.stdout is not None
    seen = ""
    t_end = time.monotonic() + 120
    while "pressure_ingest ready" not in seen and time.monotonic() < t_end and p.poll() is None:
        seen += p.stdout.readline()
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 0 and "Traceback" not in out, (p.returncode, seen + out)
    assert "orbiter-stats: " in out


def test_ctrl_c_while_the_command_imports_is_held(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Ctrl-C while ``orbiter`` imports numpy and numba (``build_parser``, ~1 s): held until the imports are done
    (a KeyboardInterrupt inside a C extension's import can come out as an ImportError, a traceback), then one
    line and exit 130; the SIGINT handler is given back."""
    import os

    import orbiter_ros.cli as cli

    real, done = cli.build_parser, []

    def interrupted_mid_import(argv: Any = None) -> Any:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)  # the handler runs meanwhile: a KeyboardInterrupt here if it were not held
        parser = real(argv)
        done.append(True)
        return parser

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(cli, "build_parser", interrupted_mid_import)
    assert cli.main(["modes"]) == 130
    assert done == [True]
    assert capsys.readouterr().err == "orbiter: interrupted\n"
    assert signal.getsignal(signal.SIGINT) is before


def _interrupting_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, tag: str) -> str:
    """A module whose import sends this process SIGINT and goes on for 0.2 s (as a Ctrl-C inside numba's import)."""
    name = f"orbiter_test_sigint_{tag}_{os.getpid()}"  # a new name each time: an imported module is not run again
    (tmp_path / f"{name}.py").write_text("import os, signal, time\nos.kill(os.getpid(), signal.SIGINT)\n"
                                         "time.sleep(0.2)\nDONE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


@pytest.mark.parametrize("command", ["modes", "replay"])
def test_ctrl_c_while_the_command_imports_its_libraries(command: str, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Ctrl-C while a command imports what it runs on (its module's PRELOAD; replay's REPLAY_IMPORTS, after its plot
    worker has started): held until the import is done, then one line, exit 130, nothing written."""
    import importlib
    import sys

    import orbiter_ros.cli as cli

    name = _interrupting_module(tmp_path, monkeypatch, command)
    mod = importlib.import_module(f"orbiter_ros.cli.{command}")
    if command == "replay":
        monkeypatch.setattr(mod, "REPLAY_IMPORTS", (name,))
        argv = ["replay", "--out", str(tmp_path / "out"), "--quiet"]
    else:
        monkeypatch.setattr(mod, "PRELOAD", (name,), raising=False)
        argv = ["modes"]
    before = signal.getsignal(signal.SIGINT)
    assert cli.main(argv) == 130
    assert sys.modules[name].DONE
    out = capsys.readouterr()
    assert out.err == f"orbiter {command}: interrupted\n" and out.out == "", out
    assert not (tmp_path / "out").exists()
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.parametrize("where", ["closing", "plots"])
def test_signal_after_the_last_chunk_finishes_the_outputs(where: str, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """SIGINT while the outputs close, or while the plots are drawn (after the last chunk was read): no
    KeyboardInterrupt through the closing (the results bag would lose its summary), every output complete and
    readable, the run marked interrupted by SIGINT with all its samples (a batch then stops after this bag).
    Before: the closing and the plots ran with Python's own handler (a KeyboardInterrupt), and a signal during
    the last chunks was swallowed (exit 0)."""
    import os

    import orbiter_ros.replay as rp
    import orbiter_ros.report as report
    from orbiter_ros.cli._common import bundled_bags_dir
    from orbiter_ros.model.design import load_design

    target, name = (rp, "_close_sinks") if where == "closing" else (report, "draw_plots")
    real = getattr(target, name)

    def interrupted(*a: Any, **k: Any) -> Any:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.1)  # the handler runs: a KeyboardInterrupt here without the replay's
        return real(*a, **k)

    monkeypatch.setattr(target, name, interrupted)
    out = tmp_path / "out"
    before = signal.getsignal(signal.SIGINT)
    s = rp.replay(bundled_bags_dir() / "steady-high-load-a", load_design(), ReplayOptions(
        out_dir=out, progress=False, max_samples=600))
    assert s["interrupted"] and s["stopped_by"] == "SIGINT" and s["samples"] == 600
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    msgs = read_results(out / "results")
    assert len(msgs[outputs.STATE_TOPIC]) == 600  # the bag closed: its summary and index are there
    assert rrd_times(out / "recording.rrd").size and (out / "wobble.png").stat().st_size > 10_000
    assert signal.getsignal(signal.SIGINT) is before  # the replay's handler is gone again


def _sigint_suite(p: subprocess.Popen[bytes]) -> str:
    """SIGINT to the ``orbiter suite`` process ``p`` alone: it must exit 130 within 60 s, without a traceback; its
    stderr."""
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("hang: orbiter suite did not stop after SIGINT")
    text = err.decode(errors="replace")
    assert p.returncode == 130 and "Traceback" not in text, text[-3000:]
    return text


def test_orbiter_suite_interrupted_stops_its_bag_replay(tmp_path: Path) -> None:
    """SIGINT to the ``orbiter suite`` process alone (a kill, a supervisor: not a terminal's Ctrl-C, which reaches
    the whole process group) while it replays: one line, exit 130, and its bag_replay node stopped too, its results
    bag closed and readable (before: bag_replay was left running, holding the ROS domain for the next run)."""
    d = tiled_rig(N_SUITE)
    bag = write_rig_bag(tmp_path / "bag", d)
    out = tmp_path / "s"
    env = {**os.environ, "ROS_DOMAIN_ID": str(isolated_domain(58))}
    p = subprocess.Popen([sys.executable, "-m", "orbiter_ros", "suite", str(bag), "--out", str(out), "--no-report"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True)

    def size() -> int:
        return sum(x.stat().st_size for x in (out / "results").glob("*.mcap")) if (out / "results").exists() else 0

    t_end = time.monotonic() + 300
    while size() < 300_000 and p.poll() is None and time.monotonic() < t_end:
        time.sleep(0.1)
    assert p.poll() is None, p.stderr.read().decode()[-3000:] if p.stderr else ""
    text = _sigint_suite(p)
    assert text.strip().splitlines()[-1] == "orbiter suite: interrupted", text[-3000:]
    left = subprocess.run(["pgrep", "-f", f"record:={out / 'results'}"], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"bag_replay still running: {left.stdout}"
    msgs = read_results(out / "results")  # closed: readable, finite
    n = len(msgs[outputs.WOBBLE_TOPIC])
    assert 0 < n < N_SUITE
    np.testing.assert_array_equal([stamp(x) for _t, x in msgs[outputs.WOBBLE_TOPIC]], d.stamp_ns[:n])


def test_orbiter_suite_interrupted_during_its_look_at_the_domain(tmp_path: Path) -> None:
    """SIGINT to ``orbiter suite`` alone while it looks at its ROS domain for another run, its nodes started meanwhile
    and held at their start gates (not on the domain yet): one line, exit 130, and no node process left behind, the
    held ones ended at once (they never joined the domain)."""
    out = tmp_path / "s"
    dom = isolated_domain(59)
    p = subprocess.Popen([sys.executable, "-m", "orbiter_ros", "suite", "--out", str(out), "--no-report"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "ROS_DOMAIN_ID": str(dom)},
                         start_new_session=True)
    t_end = time.monotonic() + 120
    while not (len(processes_on_domain(dom, b"orbiter_ros.nodes.")) == 4
               and processes_on_domain(dom, b"orbiter_suite_probe")) \
            and p.poll() is None and time.monotonic() < t_end:
        time.sleep(0.05)
    assert p.poll() is None and processes_on_domain(dom, b"orbiter_suite_probe"), "not seen during the look"
    log = out / "logs" / "bag_replay.log"
    assert "the suite is up" not in log.read_text()
    text = _sigint_suite(p)
    assert text.strip().splitlines() == ["orbiter suite: interrupted"], text[-3000:]
    assert processes_on_domain(dom, b"orbiter_ros.nodes.") == []
    assert processes_on_domain(dom, b"orbiter_suite_probe") == []
    assert "the suite is up" not in log.read_text()


def test_a_publish_after_the_context_is_shut_down_is_dropped() -> None:
    """SIGINT or SIGTERM shuts rclpy's context down while a node's callback may still run: its publishes then raise
    ``RCLError: Failed to publish: publisher's context is invalid``, which the executor logged as ``[FATAL]`` with
    a traceback (a Ctrl-C to the monitor mid-replay, 2 of 7 tries). The nodes' publish drops the message then, and
    raises as before while the context is up (a real fault). In a process of its own: rclpy's default context."""
    code = textwrap.dedent("""
        import rclpy
        from std_msgs.msg import String
        from orbiter_ros.nodes._ros import publish_unless_stopped
        rclpy.init()
        node = rclpy.create_node("publish_test")
        pub = node.create_publisher(String, "/publish_test", 10)
        publish_unless_stopped(pub, String(data="up"))
        node.destroy_publisher(pub)
        try:
            publish_unless_stopped(pub, String(data="destroyed"))
            print("destroyed: dropped")
        except Exception as e:
            print("destroyed: raised", type(e).__name__)
        pub = node.create_publisher(String, "/publish_test", 10)
        rclpy.shutdown()
        publish_unless_stopped(pub, String(data="stopping"))
        print("stopped: dropped")
        try:
            pub.publish(String(data="raw"))
        except Exception as e:
            print("raw: raised", type(e).__name__)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "ROS_DOMAIN_ID": str(isolated_domain(60))})
    assert p.returncode == 0, p.stderr
    said = ["destroyed: raised InvalidHandle", "stopped: dropped", "raw: raised RCLError"]
    assert p.stdout.split("\n")[:3] == said, p.stdout
