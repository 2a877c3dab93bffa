"""Faults around the real nodes over DDS: bad data, missing and mistyped topics, a killed node, overload.

Each test starts the node(s) as separate processes on a domain of its own and drives them from
an rclpy node in the test process. A domain of its own: the looks for another suite, replayer or rig on the
domain before sample 0 (``orbiter suite``'s probe, bag_replay's ``discovery_s``), 4-7 s of waiting a replay, are
left out here (:data:`OWN_DOMAIN`, :func:`_replay`); test_ros_suite tests them.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from rosutil import isolated_domain

from orbiter_ros import contract, outputs
from orbiter_ros.cli._common import bundled_bags_dir
from orbiter_ros.errors import OrbiterError
from orbiter_ros.model.design import load_design
from orbiter_ros.suite import node_cmd, ros_env, run_replay, start_nodes

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from orbiter_ros.nodes._codec import DYNAMICS_BLOCK_TOPIC  # noqa: E402
from orbiter_ros.nodes._ros import DATA_QOS, DIAG_QOS, joint_state  # noqa: E402

_DOMAIN = [20]


def _next_domain() -> int:
    """A fresh (valid) domain id per test: this process's id, 21, 22 ... ids on."""
    _DOMAIN[0] += 1
    return isolated_domain(_DOMAIN[0])


OWN_DOMAIN = {"discovery_s": 0.0}
"""bag_replay's parameters on a domain of the test's own: no wait for a participant that was there first."""


def _replay(bag: Path, out: Path, domain_id: int | None = None, **kw: Any) -> dict[str, Any]:
    """:func:`run_replay` on a domain of its own (a fresh one unless ``domain_id``), without the looks for another
    suite there."""
    kw["extra_replay_params"] = {**OWN_DOMAIN, **(kw.get("extra_replay_params") or {})}
    return run_replay(bag, out, domain_id=_next_domain() if domain_id is None else domain_id, domain_probe_s=0.0,
                      **kw)


class Driver:
    """An rclpy node in the test process that publishes rig messages and collects outputs."""

    def __init__(self, domain: int) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("test_driver", context=self.ctx)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.diags: list[tuple[str, int, str]] = []
        self.counters: dict[str, dict[str, str]] = {}  # status name -> its latest counters
        self.loads: list[WrenchStamped] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, DIAG_QOS)
        self.node.create_subscription(WrenchStamped, outputs.LOADS_TOPIC, self.loads.append, DATA_QOS)
        self.wobble = 0
        self.node.create_subscription(JointState, outputs.WOBBLE_TOPIC, self._wob, DATA_QOS)

    def _wob(self, _m: JointState) -> None:
        self.wobble += 1

    def _diag(self, m: DiagnosticArray) -> None:
        for st in m.status:
            self.counters[st.name] = {kv.key: kv.value for kv in st.values}
            self.diags.append((st.name, int.from_bytes(st.level, "little") if isinstance(st.level, bytes)
                               else int(st.level), st.message))

    def spin_until(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.05)
        return cond()

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)

    def messages(self, needle: str) -> list[str]:
        return [m for _, _, m in self.diags if needle in m]


@pytest.fixture
def ingest(tmp_path: Path) -> Iterator[tuple[Driver, subprocess.Popen[bytes]]]:
    """pressure_ingest alone, plus a driver on the same domain."""
    dom = _next_domain()
    log = (tmp_path / "ingest.log").open("wb")
    proc = subprocess.Popen(node_cmd("pressure_ingest", {}), stdout=log, stderr=subprocess.STDOUT,
                            env=ros_env(dom))
    drv = Driver(dom)
    assert drv.spin_until(lambda: drv.node.count_subscribers(contract.PRESSURES_TOPIC) > 0, 60), \
        (tmp_path / "ingest.log").read_text()
    yield drv, proc
    drv.close()
    proc.send_signal(signal.SIGINT)
    proc.wait(20)
    log.close()


def _pressures(design: Any, p_pa: float) -> tuple[tuple[str, ...], list[float]]:
    names = contract.pressure_channels(design)
    return names, [p_pa] * len(names)


def _rig_into(drv: Driver) -> tuple[Callable[[int, float, list[float]], None], tuple[str, ...], list[float]]:
    """Crank and pressure publishers for the node under test, once it is up: ``send(stamp_ns, crank_rad,
    pressures_pa)`` (shaft at 60 Hz), the design's channel names and 1.5 MPa on each."""
    pub_c = drv.node.create_publisher(JointState, contract.CRANK_TOPIC, DATA_QOS)
    pub_p = drv.node.create_publisher(JointState, contract.PRESSURES_TOPIC, DATA_QOS)
    drv.spin_until(lambda: drv.node.count_publishers(outputs.LOADS_TOPIC) > 0, 30)
    time.sleep(0.5)
    names, vals = _pressures(load_design(), 1.5e6)

    def send(ns: int, crank_rad: float, p_pa: list[float]) -> None:
        pub_c.publish(joint_state(ns, "crank_case", ("crank",), [crank_rad], [2 * math.pi * 60]))
        pub_p.publish(joint_state(ns, "fixed_scroll", names, p_pa))
    return send, names, vals


def test_nan_pressure_gives_diagnostic_and_no_output(ingest: tuple[Driver, Any]) -> None:
    drv, proc = ingest
    send, names, vals = _rig_into(drv)
    t0 = contract.SYNTHETIC_EPOCH_NS
    for k in range(3):
        v = list(vals)
        if k == 1:
            v[names.index("t2")] = math.nan
        send(t0 + k * 1_000_000, 0.1 * k, v)
    assert drv.spin_until(lambda: len(drv.loads) >= 2 and drv.messages("not finite"), 30), drv.diags
    stamps = [m.header.stamp.nanosec for m in drv.loads]
    assert (t0 + 1_000_000) % 1_000_000_000 not in stamps  # nothing published from the bad sample
    assert len(drv.loads) == 2
    msg = drv.messages("not finite")[0]
    assert "/rig/pressures" in msg and "'t2'" in msg
    for m in drv.loads:
        f = m.wrench.force
        assert all(math.isfinite(x) for x in (f.x, f.y, f.z))
    assert proc.poll() is None  # no crash


def test_a_fault_at_every_sample_is_counted_not_flooded(ingest: tuple[Driver, Any], tmp_path: Path) -> None:
    """300 samples in a row with a NaN pressure (a dead channel): every one is rejected and counted, but the log and
    /diagnostics get the first and then one line per second with the count of the rest ("N more like the last
    reported"), not 300 lines; the log's lines account for every rejection."""
    import re

    drv, proc = ingest
    send, names, vals = _rig_into(drv)
    vals[names.index("t2")] = math.nan
    n = 300
    for k in range(n):
        send(contract.SYNTHETIC_EPOCH_NS + k * 1_000_000, 0.02 * k, vals)

    def accounted() -> int:  # the node's log: each plain line one rejection, each count line its count
        lines = [ln for ln in (tmp_path / "ingest.log").read_text().splitlines() if "not finite" in ln]
        more = [int(m[1]) for ln in lines if (m := re.search(r"\]: (\d+) more like the last reported", ln))]
        return len(lines) - len(more) + sum(more)

    node = "orbiter/pressure_ingest"
    assert drv.spin_until(lambda: drv.counters.get(node, {}).get("samples_rejected") == str(n), 60), drv.counters
    assert drv.spin_until(lambda: accounted() >= n, 10), (tmp_path / "ingest.log").read_text()[-3000:]
    assert accounted() == n, (tmp_path / "ingest.log").read_text()[-3000:]
    assert len(drv.messages("not finite")) < 20, drv.messages("not finite")  # with the once-a-second statuses
    assert not drv.loads and proc.poll() is None


def test_wrong_type_and_missing_topic_are_reported(ingest: tuple[Driver, Any], tmp_path: Path) -> None:
    """An input published with another type, and one not published at all (from 10 s after the node's start): each
    named in the statuses while it lasts; said once in the log, not at every graph check; and gone when it ends, the
    status back to OK (it stayed at WARN, the missing topic named, for the node's life)."""
    drv, proc = ingest
    wrong = drv.node.create_publisher(Float64MultiArray, contract.PRESSURES_TOPIC, DATA_QOS)
    ok = drv.spin_until(lambda: bool(drv.messages("published with type")), 30)
    assert ok, drv.diags
    m = drv.messages("published with type")[0]
    assert contract.PRESSURES_TOPIC in m and "std_msgs/msg/Float64MultiArray" in m
    # /rig/crank has no publisher at all
    assert drv.spin_until(lambda: bool(drv.messages(f"{contract.CRANK_TOPIC}: no publisher")), 30), drv.diags
    # the once-a-second status names every input problem still present (a late subscriber learns of them all)
    both = [m for m in drv.messages(f"{contract.CRANK_TOPIC}: no publisher") if "published with type" in m]
    assert both or drv.spin_until(lambda: any("published with type" in m for m in drv.messages(
        f"{contract.CRANK_TOPIC}: no publisher")), 10), drv.diags
    assert proc.poll() is None
    drv.spin_until(lambda: False, 4.5)  # two more graph checks
    log = (tmp_path / "ingest.log").read_text()
    assert sum(f"{contract.CRANK_TOPIC}: no publisher" in ln for ln in log.splitlines()) == 1, log
    drv.node.destroy_publisher(wrong)
    rig = Driver(drv.ctx.get_domain_id())  # a participant of its own: this one has the topic with the other type
    try:
        for topic in (contract.CRANK_TOPIC, contract.PRESSURES_TOPIC):
            rig.node.create_publisher(JointState, topic, DATA_QOS)
        n0 = len(drv.diags)
        assert drv.spin_until(lambda: any(name == "orbiter/pressure_ingest" and lv == 0 and m == "ok"
                                          for name, lv, m in drv.diags[n0:]), 20), drv.diags[-5:]
    finally:
        rig.close()
    assert f"{contract.CRANK_TOPIC}: now published as this node expects" in (tmp_path / "ingest.log").read_text()


def test_a_best_effort_rig_publisher_is_named(ingest: tuple[Driver, Any]) -> None:
    """A live rig's driver that publishes /rig/crank best-effort (ROS's sensor-data QoS): DDS never matches it to
    the node's reliable subscription, so no message of it arrives while the graph shows a publisher of the right
    type. The node says so, naming the publisher and the QoS to use (before: silence, the node waiting)."""
    from rclpy.qos import qos_profile_sensor_data

    drv, proc = ingest
    drv.node.create_publisher(JointState, contract.CRANK_TOPIC, qos_profile_sensor_data)
    needle = f"{contract.CRANK_TOPIC}: published best-effort (by test_driver), but this node subscribes reliable"
    assert drv.spin_until(lambda: bool(drv.messages(needle)), 30), drv.diags
    assert "publish it RELIABLE" in drv.messages(needle)[0]
    assert proc.poll() is None


def _suite_bag() -> Path:
    return bundled_bags_dir() / "steady-high-load-a"


def _suite_and_driver(tmp_path: Path) -> tuple[Any, Driver]:
    """The processing nodes (logs in ``tmp_path/logs``) and a driver on a domain of their own."""
    dom = _next_domain()
    return start_nodes(tmp_path / "logs", domain_id=dom), Driver(dom)


def _paced_replay_under_way(tmp_path: Path, suite: Any, drv: Driver, params: dict[str, Any]) -> tuple[Any, Any]:
    """Once the suite is up (the monitor publishes, the dynamics node its block to the monitor: inputs first),
    bag_replay at real time on the suite bag (``params`` added; summary ``tmp_path/s.json``, its output in
    ``replay.log``) until 200 samples are answered: the replay's process and the dynamics node's."""
    assert drv.spin_until(lambda: drv.node.count_publishers(outputs.WOBBLE_TOPIC) > 0
                          and drv.node.count_publishers(DYNAMICS_BLOCK_TOPIC) > 0
                          and drv.node.count_subscribers(contract.CRANK_TOPIC) >= 1, 60)
    rp = subprocess.Popen(node_cmd("bag_replay", {**OWN_DOMAIN, "bag": str(_suite_bag()), "rate": 1.0,
                                                  "summary_file": str(tmp_path / "s.json"), **params}),
                          stdout=(tmp_path / "replay.log").open("wb"), stderr=subprocess.STDOUT, env=suite.env)
    assert drv.spin_until(lambda: drv.wobble > 200, 60), (tmp_path / "replay.log").read_text()
    return rp, next(p for p in suite.procs if p.name == "dynamics")


def test_a_node_stopped_for_good_ends_the_replay_with_its_summary_and_names_it(tmp_path: Path) -> None:
    """The dynamics node stopped mid-replay and not restarted: after ``max_stalls`` stall timeouts the replay gives up
    (exit 2) naming the node gone from the ROS graph, and writes its summary (the error in it) and its results bag,
    as a rejected sample does (before: the error alone; no summary file)."""
    import json

    from rosutil import read_topics

    suite, drv = _suite_and_driver(tmp_path)
    try:
        rp, dyn = _paced_replay_under_way(tmp_path, suite, drv, {"record": str(tmp_path / "results"),
                                                                 "stall_timeout_s": 1.0})
        dyn.proc.send_signal(signal.SIGINT)  # a clean stop: it leaves the graph (SIGKILL: only after DDS's lease)
        dyn.proc.wait(20)
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and rp.poll() is None:
            drv.ex.spin_once(timeout_sec=0.1)
        err = (tmp_path / "replay.log").read_text()
        assert rp.returncode == 2, err[-3000:]
        line = err.strip().splitlines()[-1]
        assert "suite stalled: no /orbiter/wobble for 1 s, 4 times in a row" in line, line
        assert "not on the ROS graph now: dynamics (stopped, or crashed: its log says why)" in line, line
        s = json.loads((tmp_path / "s.json").read_text())
        assert s["error"] in line and s["messages_lost"] > 0 and s["samples_acknowledged"] > 200, s
        recorded = read_topics(tmp_path / "results")[outputs.WOBBLE_TOPIC]
        assert len(recorded) == s["samples_acknowledged"], (len(recorded), s)
    finally:
        drv.close()
        suite.stop()


def test_dynamics_killed_and_restarted_mid_replay(tmp_path: Path) -> None:
    """The replay goes on, the loss is reported, the restarted dynamics node resumes from a clean state."""
    suite, drv = _suite_and_driver(tmp_path)
    try:
        rp, dyn = _paced_replay_under_way(tmp_path, suite, drv, {"stall_timeout_s": 8.0})
        dyn.proc.send_signal(signal.SIGKILL)
        dyn.proc.wait(10)
        new = subprocess.Popen(node_cmd("dynamics", {"design_file": ""}),
                               stdout=(tmp_path / "dyn2.log").open("wb"), stderr=subprocess.STDOUT, env=suite.env)
        dyn.proc = new
        rc = None
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and (rc := rp.poll()) is None:
            drv.ex.spin_once(timeout_sec=0.1)
        assert rc == 0, (tmp_path / "replay.log").read_text()
        import json

        s = json.loads((tmp_path / "s.json").read_text())
        assert s["messages_lost"] > 0  # reported, not silently absorbed
        assert s["samples_acknowledged"] > 0
        alive = suite.alive()
        assert all(alive.values()), alive
        # the restarted node said it starts from rest; someone downstream said samples were lost
        assert any("solver at rest" in m and "dynamics" in n for n, _, m in drv.diags), drv.diags[-5:]
        assert any("lost" in m for _, _, m in drv.diags), drv.diags[-5:]
    finally:
        drv.close()
        suite.stop()


def test_dynamics_reset_service_restarts_the_solver_at_rest(tmp_path: Path) -> None:
    """``/dynamics/reset`` (std_srvs/Trigger): the next sample starts the solver at rest, as the first sample of a
    run does (its state's velocities exactly 0), where without the reset the orbiter is still moving there."""
    from std_srvs.srv import Trigger

    dom = _next_domain()
    suite = start_nodes(tmp_path / "logs", domain_id=dom, nodes=("pressure_ingest", "dynamics"),
                        node_params={"inputs": "topics"})
    drv = Driver(dom)
    vel: list[tuple[float, ...]] = []  # each state's (z_o', theta_x', theta_y')
    drv.node.create_subscription(JointState, outputs.STATE_TOPIC, lambda m: vel.append(tuple(m.velocity[:3])),
                                 DATA_QOS)
    try:
        assert drv.spin_until(lambda: drv.node.count_publishers(outputs.STATE_TOPIC) > 0, 60)
        send, _, vals = _rig_into(drv)
        n, dt = 200, 925_926
        cli = drv.node.create_client(Trigger, "/dynamics/reset")
        for rnd in range(2):  # the second run 10 s later (a gap, bridged), after the reset
            t0 = contract.SYNTHETIC_EPOCH_NS + rnd * 10_000_000_000
            for k in range(n):
                send(t0 + k * dt, (2 * math.pi * 60 * k * dt * 1e-9) % (2 * math.pi), vals)
            want = (rnd + 1) * n
            assert drv.spin_until(lambda: len(vel) == want, 60), len(vel)  # noqa: B023
            if rnd == 0:
                assert drv.spin_until(cli.service_is_ready, 30)
                fut = cli.call_async(Trigger.Request())
                assert drv.spin_until(fut.done, 30)
                assert fut.result().success and fut.result().message == "solver reset"
        assert vel[0] == vel[n] == (0.0, 0.0, 0.0) and any(vel[n - 1]) and any(vel[n + 1]), (vel[n - 1:n + 2])
    finally:
        drv.close()
        suite.stop()
    assert "reset requested: the solver restarts at rest" in (tmp_path / "logs" / "dynamics.log").read_text()


def test_a_bag_with_a_topic_logged_late_replays_lossless(tmp_path: Path) -> None:
    """The pressures logged 1.5 ms late (receive times, as 'ros2 bag record' logs them: after the next sample's
    crank in the bag's order). bag_replay regroups the messages by header stamp: every sample published once with
    its three messages, lossless, a state for each crank sample. Before: the suite counted 800 'samples' for the 400
    and said 'NOT lossless: 400 of 800 samples got no answer', exit 1 (the bundled bag: 2161 of 4322)."""
    from bad_inputs import N_SAMPLES, late_logged
    from rosutil import read_topics, stamp

    bag = late_logged(tmp_path / "late")
    out = tmp_path / "out"
    s = _replay(bag, out)
    assert s["samples_published"] == s["samples_acknowledged"] == N_SAMPLES and s["messages_lost"] == 0, s
    crank = [stamp(m) for _, m in read_topics(bag)[contract.CRANK_TOPIC]]
    assert [stamp(m) for _, m in read_topics(out / "results")[outputs.STATE_TOPIC]] == crank


@pytest.mark.parametrize("case", ["repeated-stamp", "out-of-order-stamp"])
def test_a_stamp_out_of_order_in_the_bag_ends_the_replay_as_offline(case: str, tmp_path: Path) -> None:
    """A repeated or decreasing header stamp in the bag: bag_replay refuses it with the offline reader's words (the
    topic, the sample), exit 2, after recording the samples before it. Before: the suite called a replay with one
    sample fewer "lossless" (out of order; exit 0) or lost one (repeated; exit 1)."""
    from bad_inputs import BAD, CASES_BY_NAME
    from rosutil import read_topics

    bag = CASES_BY_NAME[case].build(tmp_path / case)
    out = tmp_path / "out"
    with pytest.raises(OrbiterError) as e:
        _replay(bag, out)
    msg = str(e.value)
    assert msg.startswith("bag_replay failed (exit 2): ") and contract.CRANK_TOPIC in msg, msg
    assert all(w in msg for w in CASES_BY_NAME[case].replay_words), msg  # the words of 'orbiter replay'
    assert len(read_topics(out / "results")[outputs.STATE_TOPIC]) >= BAD  # the samples before it, recorded


@pytest.mark.parametrize("case", ["missing-pressures", "missing-crank", "wrong-type-pressures"])
def test_a_bag_without_the_rig_topics_is_refused_before_the_nodes_start(case: str, tmp_path: Path) -> None:
    """A bag missing the crank or the pressures, or with its pressures of another type: the suite refuses it with the
    offline reader's words before any node starts. Before: no pressures gave 400 samples "lost" after a stall
    timeout and then a TypeError traceback in orbiter suite's summary (no latency); the Float64MultiArray
    pressures, headerless, were refused as "repeated header stamp 0 ns" after the nodes started."""
    from bad_inputs import CASES_BY_NAME

    c = CASES_BY_NAME[case]
    bag = c.build(tmp_path / case)
    with pytest.raises(OrbiterError) as e:
        _replay(bag, tmp_path / "out")
    assert all(w in str(e.value) for w in c.replay_words), str(e.value)
    assert not (tmp_path / "out" / "logs").exists()  # no node was started


def test_a_bag_with_chamber_pressures_only_replays_through_the_suite(tmp_path: Path) -> None:
    """A bag with /rig/chamber_pressures and no /rig/pressures (a simulation's per-chamber pressures): the suite's
    ingest node reads them, as the offline replay does (source 'auto'), lossless. Before, the ingest node always
    read /rig/pressures and the replay stalled."""
    import sys

    from rosbags.highlevel import AnyReader
    from rosutil import read_topics, stamp

    from orbiter_ros.adapters.bag import BagWriter, typestore

    sim = tmp_path / "sim"
    r = subprocess.run([sys.executable, "-m", "orbiter_ros", "rig-sim", "--scenario", "steady-high-load-a",
                        "--duration", "0.1", "--chamber-pressures", "--out", str(sim)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    bag = tmp_path / "chambers-only"
    with AnyReader([sim], default_typestore=typestore()) as rd, BagWriter(bag) as w:
        conns = {c.topic: w.add_topic(c.topic, c.msgtype) for c in rd.connections
                 if c.topic != contract.PRESSURES_TOPIC}
        for con, t, raw in rd.messages():
            if con.topic in conns:
                w.write_raw(conns[con.topic], t, raw)
    s = _replay(bag, tmp_path / "out")
    crank = [stamp(m) for _, m in read_topics(bag)[contract.CRANK_TOPIC]]
    assert s["messages_lost"] == 0 and s["samples_acknowledged"] == len(crank) > 100, s
    assert [stamp(m) for _, m in read_topics(tmp_path / "out" / "results")[outputs.STATE_TOPIC]] == crank


def test_a_short_bag_played_again_is_refused_not_stalled(tmp_path: Path) -> None:
    """A 0.37 s bag played a second time into running nodes goes back by less than JUMP_BACK_NS: its messages are
    stale. The ingest node says so as rejected samples, so the second replay ends at once with that line (exit 2),
    not in stall timeouts."""
    from bad_inputs import CASES_BY_NAME

    bag = CASES_BY_NAME["crank-angle-jump"].build(tmp_path / "short")  # 400 samples, 0.37 s (a note, no error)
    dom = _next_domain()
    suite = start_nodes(tmp_path / "logs", domain_id=dom)
    try:
        runs = [subprocess.run(node_cmd("bag_replay", {**OWN_DOMAIN, "bag": str(bag), "stall_timeout_s": 20.0}),
                               capture_output=True, text=True, env=suite.env, timeout=300) for _ in range(2)]
    finally:
        suite.stop()
    assert runs[0].returncode == 0, runs[0].stderr[-2000:]
    assert runs[1].returncode == 2, runs[1].stdout[-2000:] + runs[1].stderr[-2000:]
    line = runs[1].stderr.strip().splitlines()[-1]
    assert "ignored so far: at or before the last sample's stamp" in line and "stop_on_rejected" in line, line
    assert "declared lost" not in runs[1].stdout + runs[1].stderr


def _refused(tmp_path: Path, bag: Path, replay_params: dict[str, Any], domain_id: int | None = None,
             **start: Any) -> tuple[str, str]:
    """Start processing nodes (``start``: start_nodes' arguments), run bag_replay on ``bag`` with ``replay_params``
    into them; it must exit 2: its last line on stderr, and all it printed."""
    suite = start_nodes(tmp_path / "logs", domain_id=domain_id if domain_id is not None else _next_domain(), **start)
    try:
        r = subprocess.run(node_cmd("bag_replay", {**OWN_DOMAIN, "bag": str(bag), **replay_params}),
                           capture_output=True, text=True, env=suite.env, timeout=300)
    finally:
        suite.stop()
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    return r.stderr.strip().splitlines()[-1], r.stdout + r.stderr


def test_a_node_that_never_comes_up_is_named(tmp_path: Path) -> None:
    """bag_replay started with the monitor missing (an engineer who starts the nodes by hand and forgets one): when
    it gives up waiting, its one line names what is missing and the node it points to, the ROS domain and the nodes
    it saw there (before: "no subscriber on /rig/crank, or an /orbiter/* output not published yet", whichever)."""
    from bad_inputs import CASES_BY_NAME

    bag = CASES_BY_NAME["crank-angle-jump"].build(tmp_path / "short")
    dom = _next_domain()
    line, printed = _refused(tmp_path, bag, {"wait_for_nodes_s": 6.0}, dom, nodes=("pressure_ingest", "dynamics"))
    assert "did not come up within 6 s: " in line and "nothing publishes /orbiter/_record (monitor)" in line, line
    assert f"the nodes seen on ROS domain {dom}: " in line and "start pressure_ingest, dynamics, monitor" in line, line
    # and it said what it waits for while it waited (it was silent until the error: 120 s by default)
    waits = [ln for ln in printed.splitlines() if "waiting for the node suite" in ln]
    assert len(waits) == 1 and f"on ROS domain {dom} (up to 6 s, wait_for_nodes_s)" in waits[0] \
        and "nothing publishes /orbiter/_record (monitor)" in waits[0], printed[-3000:]


def test_a_monitor_on_topics_inputs_is_named_with_the_replay_parameter(tmp_path: Path) -> None:
    """The monitor started by hand with ``inputs:=topics`` publishes no ``/orbiter/_record`` block, which the replay
    records by default: the error says that the monitor is running and gives the replay's parameter that fits it."""
    from bad_inputs import CASES_BY_NAME

    bag = CASES_BY_NAME["crank-angle-jump"].build(tmp_path / "short")
    line, _ = _refused(tmp_path, bag, {"wait_for_nodes_s": 12.0}, monitor_params={"inputs": "topics"})
    assert "nothing publishes /orbiter/_record (monitor: it is running, so probably with inputs:=topics; then give " \
           "this replay -p record_source:=topics)" in line, line


def test_another_suite_s_ingest_node_alone_on_the_domain_is_refused(tmp_path: Path) -> None:
    """A second pressure_ingest on the domain (another suite's, up before its monitor and replayer, or still running
    after them) takes this replay's rig samples and feeds its blocks to this suite's dynamics node, with no second
    publisher of /rig/crank or /orbiter/wobble, the two topics bag_replay used to look at: the replay stopped with
    "dynamics node: ... ignored ... repeated or out of order", a wrong diagnosis (and CI once ended two suites
    started together "not lossless: 87 of 2161 samples got no answer", likely this way). Now any output topic of
    the suite with a second publisher before sample 0 is the shared-domain error."""
    dom = _next_domain()
    other = start_nodes(tmp_path / "other", domain_id=dom, nodes=("pressure_ingest",))
    try:
        line, _ = _refused(tmp_path, _suite_bag(), {}, dom)
    finally:
        other.stop()
    assert "ROS domain" in line and "is shared: " in line and "has 2 publishers (seen after sample 0)" in line, line
    assert f"{outputs.LOADS_TOPIC} has 2 publishers" in line or "/orbiter/_ingest_block has 2 publishers" in line, line


def test_a_monitor_waiting_for_probes_the_bag_lacks_is_refused(tmp_path: Path) -> None:
    """Nodes started by hand with the monitor's default ``use_probes: true``, and a bag without /rig/probes: the
    monitor would wait for a probe message at every sample. bag_replay refuses at once, naming the monitor, the
    topic and the parameter (before: all 400 samples declared lost after stall timeouts, exit 0, with "a node down
    or restarting?")."""
    from bad_inputs import _bag, _ident

    bag = _bag(_ident, omit=(contract.PROBES_TOPIC,))(tmp_path / "no-probes")
    line, printed = _refused(tmp_path, bag, {"stall_timeout_s": 5.0}, use_probes=True)
    assert "monitor subscribes to /rig/probes, which the bag" in line and "-p use_probes:=false" in line, line
    assert "declared lost" not in printed


def test_a_node_at_its_start_gate_stays_off_the_domain_until_released(tmp_path: Path) -> None:
    """``orbiter suite`` starts its nodes while it looks at the domain for another run (3 s), each held at its start
    gate (``ORBITER_START_GATE``): it loads its kernels, but joins the domain only on the suite's go, so the look
    does not see the run's own nodes and no node of a refused run ever joins. Two nodes held: the driver sees neither
    for 4 s; the dynamics node, released, comes up; the ingest node, whose stdin ends without a go (the suite
    refused), exits 0 without a line, never seen. The gate is the suite's own: a monitor started by another process
    with ``ORBITER_START_GATE=1`` inherited (exported in a user's shell) ignores it and comes up without a go."""
    from orbiter_ros.suite import START_GATE_ENV, gated_popen, release_gate

    dom = _next_domain()
    drv = Driver(dom)
    names = ("dynamics", "pressure_ingest")
    logs = {n: (tmp_path / f"{n}.log").open("wb") for n in names}
    procs = {n: gated_popen(node_cmd(n, {}), logs[n], ros_env(dom)) for n in names}
    logs["monitor"] = (tmp_path / "monitor.log").open("wb")
    procs["monitor"] = subprocess.Popen(node_cmd("monitor", {}), stdin=subprocess.PIPE, stdout=logs["monitor"],
                                        stderr=subprocess.STDOUT, env={**ros_env(dom), START_GATE_ENV: "1"})
    seen: set[str] = set()

    def watch(until: Callable[[], bool], timeout_s: float) -> bool:
        return drv.spin_until(lambda: bool(seen.update(drv.node.get_node_names())) or until(), timeout_s)

    try:
        t_held = time.monotonic() + 4.0
        watch(lambda: time.monotonic() > t_held and "monitor" in seen, 60.0)
        assert not seen & set(names) and "monitor" in seen, seen
        release_gate(procs["dynamics"])
        release_gate(procs["pressure_ingest"], go=False)
        ready = tmp_path / "dynamics.log"  # (a SIGINT before "ready", in its constructor, ends it with 130)
        assert watch(lambda: "dynamics" in seen and "dynamics ready" in ready.read_text()
                     and procs["pressure_ingest"].poll() is not None, 60.0), seen
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                proc.wait(30)
        drv.close()
        for f in logs.values():
            f.close()
    assert "pressure_ingest" not in seen and procs["pressure_ingest"].returncode == 0, seen
    assert (tmp_path / "pressure_ingest.log").read_text() == ""
    assert procs["dynamics"].returncode == 0


def test_the_replay_waits_for_every_link_of_the_suite_to_be_matched(tmp_path: Path) -> None:
    """Each end of a DDS link is matched on its own: a node on the graph, even one publishing to the replayer, may not
    reach the other nodes yet, and its first messages are then lost without a trace (CI, ``inputs:=topics``: the
    first 181 samples). bag_replay waits until each node's status says its outputs have matched every subscriber.
    One that can never match (it requests a deadline the publisher does not offer) holds it ``link_wait_s``; then
    the replay starts, with a warning naming the link and its real counts: the ingest's loads reach the replayer,
    the dynamics and the driver's own subscription, 3 of 4. The wait is 5 s: the statuses come once a second, and
    on a loaded 2-core CI the suite's own links took more than the 2 s first given (CI: "2 of its 4")."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from orbiter_ros.nodes.bag_replay import LINK_WAIT_S

    dom = _next_domain()
    drv = Driver(dom)
    drv.node.create_subscription(WrenchStamped, outputs.LOADS_TOPIC, lambda _m: None, QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE, deadline=Duration(seconds=1)))
    try:
        s = _replay(_suite_bag(), tmp_path, domain_id=dom, node_params={"inputs": "topics"},
                    extra_replay_params={"record_source": "topics", "link_wait_s": 5.0})
    finally:
        drv.close()
    assert s["messages_lost"] == 0 and s["samples_published"] == s["samples_acknowledged"], s
    log = (tmp_path / "logs" / "bag_replay.log").read_text()
    assert ("links of the suite still not matched after 5 s: pressure_ingest's /orbiter/loads has matched 3 of its "
            "4 subscribers (bag_replay, dynamics and 2 other(s)); their first samples may be lost") in log, log
    assert LINK_WAIT_S == 10.0  # the default: a suite's own links match within milliseconds


def test_nodes_on_different_designs_are_refused_before_sample_0(tmp_path: Path) -> None:
    """The dynamics node started with another design file than the ingest and monitor nodes (one seal's stiffness
    changed): bag_replay refuses to start, naming each node's design and file, instead of replaying the loads of
    one compressor through the motion of another without a word."""
    from orbiter_ros.model.design import design_yaml

    bag = bundled_bags_dir() / "startup"
    other = tmp_path / "stiffer.yaml"
    other.write_text(design_yaml(None, ["seals[0].stiffness_N_per_m2=8e6"]), encoding="utf-8")
    dom = _next_domain()
    suites = [start_nodes(tmp_path / "logs", domain_id=dom, nodes=("pressure_ingest", "monitor")),
              start_nodes(tmp_path / "logs", domain_id=dom, nodes=("dynamics",), design_file=str(other))]
    try:
        r = subprocess.run(node_cmd("bag_replay", {**OWN_DOMAIN, "bag": str(bag), "record": str(tmp_path / "run")}),
                           capture_output=True, text=True, env=suites[0].env, timeout=300)
    finally:
        for s in suites:
            s.stop()
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    line = r.stderr.strip().splitlines()[-1]
    assert "the nodes of the suite run different designs" in line, line
    assert "dynamics: reference-residential-scroll (fingerprint " in line and f"design_file {other})" in line, line
    assert "pressure_ingest: reference-residential-scroll" in line and "empty: the bundled reference" in line, line
    from rosutil import read_topics

    assert not any(read_topics(tmp_path / "run").values())  # refused before sample 0: no output recorded


def _play_twice(bag: Path, tmp_path: Path, node_params: dict[str, Any] | None = None,
                after: Callable[[], None] | None = None) -> None:
    """Start the processing nodes (``node_params``), run bag_replay on ``bag`` twice into them (results bags
    ``tmp_path/run1``, ``run2``, summaries ``s1.json``, ``s2.json``, node logs in ``logs/``); both must end with
    exit 0 and the nodes still running (``after`` runs then, before they are stopped)."""
    suite = start_nodes(tmp_path / "logs", domain_id=_next_domain(), node_params=node_params)
    try:
        for k in (1, 2):
            r = subprocess.run(node_cmd("bag_replay", {**OWN_DOMAIN, "bag": str(bag),
                                                       "record": str(tmp_path / f"run{k}"),
                                                       "summary_file": str(tmp_path / f"s{k}.json"),
                                                       "stall_timeout_s": 20.0}),
                               capture_output=True, text=True, env=suite.env, timeout=300)
            assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        assert all(suite.alive().values()), suite.alive()
        if after is not None:
            after()
    finally:
        suite.stop()


def test_a_short_bag_played_again_replays_with_a_shorter_new_stream_jump(tmp_path: Path) -> None:
    """The same 0.37 s bag played twice into nodes started with ``new_stream_jump_s`` 0.1 s (below the bag's length):
    the second run's stamps go back by 0.37 s, a new stream for every node, and it replays lossless, each crank
    sample's state in its results bag (with the default 0.5 s it is refused: the test above)."""
    import json

    from bad_inputs import CASES_BY_NAME
    from rosutil import read_topics, stamp

    bag = CASES_BY_NAME["crank-angle-jump"].build(tmp_path / "short")
    _play_twice(bag, tmp_path, {"new_stream_jump_s": 0.1})
    crank = [stamp(m) for _, m in read_topics(bag)[contract.CRANK_TOPIC]]
    s = json.loads((tmp_path / "s2.json").read_text())
    assert s["messages_lost"] == 0 and s["samples_acknowledged"] == len(crank) == 400, s
    assert [stamp(m) for _, m in read_topics(tmp_path / "run2")[outputs.STATE_TOPIC]] == crank
    for node in ("pressure_ingest", "dynamics", "monitor"):
        log = (tmp_path / "logs" / f"{node}.log").read_text()
        assert sum("the stamps went back by 0.369 s" in ln for ln in log.splitlines()) == 1, log[-2000:]


def test_topics_stamped_apart_end_the_replay_with_the_offset(tmp_path: Path) -> None:
    """A bag whose pressures are stamped 10 us after the crank (the rig contract wants one stamp per sample): no
    sample can be paired, and the ingest node says why at its first sample (the offset, both topics), which ends
    the replay (exit 2), instead of holding the messages until 20000 were pending while the replay stalled."""
    from bad_inputs import CASES_BY_NAME

    bag = CASES_BY_NAME["topics-stamped-apart"].build(tmp_path / "apart")
    out = tmp_path / "out"
    with pytest.raises(OrbiterError) as e:
        _replay(bag, out, extra_replay_params={"stall_timeout_s": 20.0})
    msg = str(e.value)
    assert msg.startswith("bag_replay failed (exit 2): pressure_ingest node: sample at stamp "), msg
    assert "/rig/pressures is stamped +10.0 us from /rig/crank" in msg and "same header.stamp" in msg, msg
    assert "declared lost" not in (out / "logs" / "bag_replay.log").read_text()


def test_a_bag_played_twice_into_running_nodes_gives_the_same_results_twice(tmp_path: Path) -> None:
    """Two bag_replay runs of one bag into the same running nodes (as an engineer plays a bag again, or with
    'ros2 bag play'): at the second, the stamps go back by the bag's length, every node says it starts a new stream
    (the solver restarts at rest, the monitor's detector starts over), and the second results bag holds the same
    messages, byte for byte, as the first. Before, every node ignored the second run's messages as stale without a
    word, and the replay stalled."""
    from rosutil import read_topics, stamp

    bag = bundled_bags_dir() / "startup"  # 3 s: the stamps go back by 3 s
    logs_dir = tmp_path / "logs"

    def publishers_left() -> None:  # the nodes' graph checks (every 2 s) see bag_replay gone
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and not all(
                f"{t}: its publisher has left" in (logs_dir / f"{n}.log").read_text()
                for n, t in (("pressure_ingest", contract.CRANK_TOPIC), ("monitor", contract.PROBES_TOPIC))):
            time.sleep(0.2)

    _play_twice(bag, tmp_path, after=publishers_left)
    import json

    for k in (1, 2):
        s = json.loads((tmp_path / f"s{k}.json").read_text())
        assert s["messages_lost"] == 0 and s["samples_acknowledged"] == s["samples_published"] == 3241, s
    first, second = read_topics(tmp_path / "run1"), read_topics(tmp_path / "run2")
    assert set(first) == set(second)
    for topic in first:
        a, b = [(stamp(m), repr(m)) for _, m in first[topic]], [(stamp(m), repr(m)) for _, m in second[topic]]
        assert a == b, topic
    logs = {p.stem: p.read_text() for p in (tmp_path / "logs").glob("*.log")}
    for node, note in (("pressure_ingest", "the pressure reconstruction starts over"),
                       ("dynamics", "the solver restarts at rest"), ("monitor", "detection starts over")):
        lines = [ln for ln in logs[node].splitlines() if "the stamps went back by 3.000 s" in ln]
        assert len(lines) == 1 and note in lines[0], logs[node][-2000:]
    # the replayer's end is not a problem: its topics' publisher leaving is said at INFO (it was "[WARN] ...: no
    # publisher (missing topic)"), and so is a node's start
    assert "[INFO]" in next(ln for ln in logs["pressure_ingest"].splitlines()
                            if f"{contract.CRANK_TOPIC}: its publisher has left" in ln), logs["pressure_ingest"]
    assert "[INFO]" in next(ln for ln in logs["monitor"].splitlines()
                            if f"{contract.PROBES_TOPIC}: its publisher has left" in ln), logs["monitor"]
    missing = [ln for text in logs.values() for ln in text.splitlines() if "missing topic" in ln]
    assert not missing, missing
    assert "[INFO]" in next(ln for ln in logs["dynamics"].splitlines() if "started: solver at rest" in ln)


def test_a_damaged_bag_ends_the_replay_with_its_samples_recorded(tmp_path: Path) -> None:
    """A bag one of whose Message records lost its opcode (no chunk CRC to catch it; rosbags' reader skips such a
    record without a word): the replayer plays what it can read, drains the suite, records it, and then fails
    naming the damage, the topic and the count, instead of calling a short replay complete and lossless."""
    from rosutil import read_topics
    from test_bag_read import lost_message_copy

    bag, topic = lost_message_copy(_suite_bag(), tmp_path / "lost", 1001)
    with pytest.raises(OrbiterError) as e:
        _replay(bag, tmp_path / "out", extra_replay_params={"stall_timeout_s": 20.0})
    msg = str(e.value)
    assert "bag_replay failed (exit 2)" in msg and "damaged" in msg and "orbiter recover" in msg, msg
    assert f"{topic} ended after 2160 of the 2161 messages" in msg, msg
    state = read_topics(tmp_path / "out" / "results")[outputs.STATE_TOPIC]
    # every sample but the damaged one: the samples read before the error go out, the last one included (before
    # this session's regrouping by stamp, the last was not published: 2159)
    assert len(state) == 2160, len(state)


@pytest.mark.parametrize("case, node, words", [
    ("nan-pressure", "pressure_ingest", ("/rig/pressures", "'t2'")),
    ("shaft-speed-in-hz", "dynamics", ("/rig/crank", "in Hz (rev/s) rather than rad/s")),
])
def test_a_rejected_sample_ends_the_replay_with_the_node_s_diagnostic(case: str, node: str, words: tuple[str, ...],
                                                                      tmp_path: Path) -> None:
    """A node that rejects a sample (a NaN pressure at one sample; a shaft speed in Hz, which the dynamics refuses
    from its 32nd sample on) ends the replay with that node's diagnostic as one line, exit 2, as ``orbiter replay``
    stops at a bad sample, and the samples answered before are in the results bag. Before, the suite went on: the
    NaN sample counted as one message lost, and the unit error was 380 samples lost to stall timeouts with the
    cause only in the node's log."""
    import json

    from bad_inputs import BAD, CASES_BY_NAME
    from rosutil import read_topics, stamp

    bag = CASES_BY_NAME[case].build(tmp_path / case)
    crank = [stamp(m) for _, m in read_topics(bag)[contract.CRANK_TOPIC]]
    out = tmp_path / "out"
    with pytest.raises(OrbiterError) as e:
        _replay(bag, out, extra_replay_params={"stall_timeout_s": 20.0})
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"bag_replay failed (exit 2): {node} node: sample at stamp "), msg
    assert all(w in msg for w in words) and "stop_on_rejected" in msg, msg
    assert "declared lost" not in (out / "logs" / "bag_replay.log").read_text()  # no stall timeout was waited out
    summary = json.loads((out / "suite_summary.json").read_text())
    assert summary["error"] in msg and summary["samples_acknowledged"] > 0, summary
    recorded = {stamp(m) for _, m in read_topics(out / "results")[outputs.STATE_TOPIC]}
    assert len(recorded) == summary["samples_acknowledged"], (len(recorded), summary)
    rejected = int(msg.split("sample at stamp ")[1].split()[0])
    assert rejected in crank and rejected not in recorded
    assert set(crank[:crank.index(rejected)]) <= recorded  # every sample before the rejected one was answered
    if case == "nan-pressure":
        assert rejected == crank[BAD]


def test_live_stream_that_outruns_the_suite_is_reported(tmp_path: Path) -> None:
    """A paced replay without flow control into tiny queues: drops are counted, not absorbed."""
    dom = _next_domain()
    s = _replay(_suite_bag(), tmp_path / "out", rate=50.0, domain_id=dom, record=False,
                extra_replay_params={"flow_control": False, "stall_timeout_s": 5.0,
                                     "end_of_stream_service": "/nobody/end_of_stream"},
                node_params={"queue_depth": 2})
    assert s["messages_lost"] > 0
    assert s["late_samples"] > 0 or s["messages_lost"] > 0
    logs = "".join(p.read_text(errors="replace") for p in (tmp_path / "out" / "logs").glob("*.log"))
    assert "lost" in logs  # the nodes said so on /diagnostics (and in their logs)
    # an end-of-stream service nobody offers: said, and the replay still ends
    assert s["episodes_closed_at_end"] is None
    assert "/nobody/end_of_stream: no monitor answered" in logs


def test_end_of_stream_reply_round_trip() -> None:
    from orbiter_ros import outputs

    for n, ns in ((0, None), (1, 1704067200000000000), (12, 5)):
        assert outputs.end_of_stream_count(outputs.end_of_stream_reply(n, ns)) == n
    for bad in ("", "closed", "x open contact episode(s) closed", "3 episodes"):
        with pytest.raises(ValueError, match="not an end-of-stream reply"):
            outputs.end_of_stream_count(bad)


def test_bag_replay_reads_the_nodes_endpoints_from_their_statuses() -> None:
    """bag_replay's reading of a node's ``inputs_matched`` and ``outputs_matched`` (the link check before sample 0),
    on a real node: the counts as numbers; a status of another program with the same keys but no numbers is no
    link, not an exception in the callback."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from orbiter_ros.nodes.bag_replay import BagReplay

    rclpy.init(domain_id=_next_domain())
    try:
        node = BagReplay()

        def status(name: str, inputs: str, matched: str) -> DiagnosticArray:
            return DiagnosticArray(status=[DiagnosticStatus(name=name, values=[
                KeyValue(key="inputs_matched", value=inputs), KeyValue(key="outputs_matched", value=matched)])])

        node._on_diagnostics(status("orbiter/dynamics", "/orbiter/_ingest_block=1,/rig/crank=0",
                                    "/orbiter/contact=2,/orbiter/state=12"))
        node._on_diagnostics(status("orbiter/monitor", "", "/orbiter/wobble=x"))
        node._on_diagnostics(status("orbiter/pressure_ingest", "/rig/crank=?", "/orbiter/loads=1"))
        assert node._endpoints == {"dynamics": ({"/orbiter/_ingest_block": 1, "/rig/crank": 0},
                                                {"/orbiter/contact": 2, "/orbiter/state": 12})}
        # both ends of a link: the ingest's block has matched the dynamics node, not the dynamics node the block
        node._on_diagnostics(status("orbiter/pressure_ingest", "", "/orbiter/_ingest_block=1"))
        node._on_diagnostics(status("orbiter/dynamics", "/orbiter/_ingest_block=0", "/orbiter/state=1"))
        assert "dynamics's subscription to /orbiter/_ingest_block has matched 0 of its 1 publishers (pressure_ingest)" \
            in node._unmatched()
        node._on_diagnostics(status("orbiter/dynamics", "/orbiter/_ingest_block=1", "/orbiter/state=1"))
        assert not [u for u in node._unmatched() if "_ingest_block" in u], node._unmatched()
        node.destroy_node()
    finally:
        rclpy.shutdown()


def test_params_file_is_loaded_and_bad_values_named(tmp_path: Path) -> None:
    """--params-file reaches the node: a bad value in it is rejected with the parameter's name."""
    f = tmp_path / "p.yaml"
    f.write_text("pressure_ingest:\n  ros__parameters:\n    source: bogus\n")
    p = subprocess.run(node_cmd("pressure_ingest", {}, params_file=f), capture_output=True, text=True,
                       env=ros_env(_next_domain()), timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "'source'" in p.stderr and "bogus" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("node", ["dynamics", "bag_replay", "composed"])
def test_unparsable_params_file_is_one_line(node: str, tmp_path: Path) -> None:
    """A --params-file that is not YAML, not there, or not a parameter file: exactly one line on stderr (ours, with
    the YAML error's line and column), exit 2 (before: rclpy's RCLError traceback and exit 1; then rcl's own
    "Failed to parse global arguments" log line before ours; a YAML scalar was taken silently and the node ran)."""
    bad = tmp_path / "p.yaml"
    bad.write_text("wrap: [unclosed\n")
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("just some text\n")
    name = "orbiter_nodes" if node == "composed" else node
    for f, words in ((bad, "line 2, column 1"), (tmp_path / "missing.yaml", "no such file"),
                     (scalar, "not a parameter file")):
        p = subprocess.run(node_cmd(node, {}, params_file=f), capture_output=True, text=True,
                           env=ros_env(_next_domain()), timeout=120)
        lines = p.stderr.splitlines()
        assert p.returncode == 2 and len(lines) == 1, p.stderr
        assert lines[0].startswith(f"{name}: error: --params-file {f}: ") and words in lines[0], p.stderr


def test_params_file_check_takes_real_parameter_files(tmp_path: Path) -> None:
    """The check before rcl does not refuse what rcl takes: the bundled config, wildcard and namespaced files."""
    from orbiter_ros.model.design import config_path
    from orbiter_ros.nodes._base import params_file_error, params_files

    ok = [config_path("nodes.yaml")]
    for i, text in enumerate(("/**:\n  ros__parameters:\n    use_sim_time: true\n",
                              "/rig:\n  dynamics:\n    ros__parameters: {queue_depth: 64}\n")):
        ok.append(tmp_path / f"ok{i}.yaml")
        ok[-1].write_text(text)
    for f in ok:
        assert params_file_error(str(f)) is None, f
    assert params_files(["x", "--ros-args", "-p", "a:=1", "--params-file", "a.yaml", "--", "--params-file", "no",
                         "--ros-args", "--params-file", "b.yaml"]) == ["a.yaml", "b.yaml"]


@pytest.mark.parametrize(("node", "params", "words"), [
    ("dynamics", {"queue_depth": -5}, ("queue_depth", "out of range", "-5")),
    ("bag_replay", {"rate": -2.0}, ("rate", "out of range", "-2.0")),
    ("monitor", {"event_threshold_N": "abc"}, ("event_threshold_N", "'abc'", "DOUBLE")),
    ("composed", {"queue_depth": 0}, ("queue_depth", "out of range")),
])
def test_parameter_outside_its_descriptor_is_one_line(node: str, params: dict[str, Any],
                                                      words: tuple[str, ...]) -> None:
    """A value the parameter's descriptor rejects (range, type): exit 2, one line naming the parameter (before:
    rclpy's traceback, and exit 0 from the composed process)."""
    p = subprocess.run(node_cmd(node, params), capture_output=True, text=True, env=ros_env(_next_domain()),
                       timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert lines[0].startswith(f"{'orbiter_nodes' if node == 'composed' else node}: error: bad parameter: ")
    for w in words:
        assert w in lines[0], (w, lines[0])


_DECLARED = """
import json, sys
import rclpy
import rclpy.node
from orbiter_ros.nodes.bag_replay import BagReplay
from orbiter_ros.nodes.dynamics import Dynamics
from orbiter_ros.nodes.monitor import Monitor
from orbiter_ros.nodes.pressure_ingest import PressureIngest
rclpy.init(args=["declared", "--ros-args", "-p", "bag:=" + sys.argv[1]])
bare = rclpy.node.Node("bare")  # rclpy's own parameters (use_sim_time, ...), declared by every node
own = set(bare.list_parameters([], 0).names)
bare.destroy_node()
out = {}
for cls in (PressureIngest, Dynamics, Monitor, BagReplay):
    n = cls()
    out[n.get_name()] = sorted(set(n.list_parameters([], 0).names) - own)
    n.destroy_node()
rclpy.shutdown()
print(json.dumps(out))
"""


def test_a_misspelt_parameter_is_named_with_the_one_meant(tmp_path: Path) -> None:
    """The monitor started with ``-p use_probe:=false`` and ``-p rerun_every:=3`` (typos): rclpy ignores both
    without a word, so the probes would still be waited for. The node warns of each, naming the parameter meant,
    in its log and on /diagnostics; it still runs."""
    log = tmp_path / "monitor.log"
    with log.open("wb") as f:
        proc = subprocess.Popen(node_cmd("monitor", {"use_probe": False, "rerun_every": 3}), stdout=f,
                                stderr=subprocess.STDOUT, env=ros_env(_next_domain()))
        try:
            t_end = time.monotonic() + 120
            while time.monotonic() < t_end and " ready" not in log.read_text(errors="replace"):
                time.sleep(0.2)
            text = log.read_text(errors="replace")
            assert proc.poll() is None, text
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    for typo, meant in (("use_probe", "use_probes"), ("rerun_every", "rerun_every_n")):
        assert f"parameter '{typo}' is not one of monitor's and is ignored: did you mean '{meant}'?" in text, text


def test_nodes_yaml_and_help_list_every_declared_parameter() -> None:
    """Each node's block of config/nodes.yaml (the defaults orbiter suite passes, and the parameters' documentation
    here, without a ros2 CLI to describe them) has exactly the parameters the node declares, and ``NODE --help``
    prints it (before, a parameter added to a node reached the file only by hand)."""
    import json
    import sys

    import yaml

    from orbiter_ros.model.design import config_path

    r = subprocess.run([sys.executable, "-c", _DECLARED, str(bundled_bags_dir() / "startup")], capture_output=True,
                       text=True, env=ros_env(_next_domain()), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    declared = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(declared) == {"pressure_ingest", "dynamics", "monitor", "bag_replay"}
    in_file = yaml.safe_load(config_path("nodes.yaml").read_text(encoding="utf-8"))
    for node, params in declared.items():
        assert sorted(in_file[node]["ros__parameters"]) == params, node
        h = subprocess.run([sys.executable, "-m", f"orbiter_ros.nodes.{node}", "--help"], capture_output=True,
                           text=True, timeout=60)
        assert h.returncode == 0 and h.stdout.startswith(f"usage: {node} "), h.stdout[:500] + h.stderr[-1000:]
        assert all(f"\n    {p}: " in h.stdout for p in params), (node, h.stdout)
        assert "ready" not in h.stdout + h.stderr  # it printed its help; it did not start


@pytest.mark.parametrize(("node", "param", "sub"), [("monitor", "rerun", "live.rrd"), ("bag_replay", "record", "res"),
                                                   ("bag_replay", "summary_file", "s.json"),
                                                   ("bag_replay", "progress_file", "p.json")])
def test_unwritable_node_output_is_one_line(node: str, param: str, sub: str, tmp_path: Path) -> None:
    """A node's output path under a file (the monitor's .rrd, the replayer's results bag), or a folder where the
    .rrd file must be: one line naming the path, exit 2 (before: an OSError or Rerun RuntimeError traceback)."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x\n")
    targets = [(a_file / sub, f"{a_file} is a file, not a folder")]
    if node == "monitor":
        (tmp_path / "a_dir.rrd").mkdir()
        targets.append((tmp_path / "a_dir.rrd", "is a folder"))
    for target, words in targets:
        params: dict[str, Any] = {param: str(target)}
        if node == "bag_replay":
            params["bag"] = str(bundled_bags_dir() / "startup")
        p = subprocess.run(node_cmd(node, params), capture_output=True, text=True, env=ros_env(_next_domain()),
                           timeout=120)
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"{node}: error: {target}: ") and words in lines[0], p.stderr
    assert a_file.read_text() == "x\n"


@pytest.mark.parametrize(("node", "ready"), [("monitor", "monitor ready"), ("composed", "orbiter_nodes ready")])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_processing_node_stops_cleanly(node: str, ready: str, sig: signal.Signals, tmp_path: Path) -> None:
    """SIGTERM (rclpy: a context shutdown, ExternalShutdownException in the spin) or SIGINT to a processing node:
    exit 0 with its stats line, no traceback (SIGTERM was a traceback)."""
    log = tmp_path / "node.log"
    with log.open("wb") as f:
        proc = subprocess.Popen(node_cmd(node, {}), stdout=f, stderr=subprocess.STDOUT, env=ros_env(_next_domain()))
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and proc.poll() is None and ready not in log.read_text(errors="replace"):
            time.sleep(0.2)
        assert proc.poll() is None, log.read_text(errors="replace")
        proc.send_signal(sig)
        rc = proc.wait(30)
    out = log.read_text(errors="replace")
    assert rc == 0 and "Traceback" not in out, out
    assert '"node": "monitor"' in out  # the stats line, printed on the way out


@pytest.mark.parametrize("value", ["250", "abc"])
def test_bad_domain_id_is_named(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """An invalid ROS_DOMAIN_ID: one line naming it, exit 2 (Fast DDS alone exits on 250 without saying why);
    the suite's launcher refuses it too."""
    monkeypatch.setenv("ROS_DOMAIN_ID", value)
    for node in ("pressure_ingest", "bag_replay", "composed"):  # every kind of node process
        p = subprocess.run(node_cmd(node, {}), capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, (node, p.stdout + p.stderr)
        assert f"ROS_DOMAIN_ID={value}" in p.stderr.replace("'", "") and "Traceback" not in p.stderr, node
    with pytest.raises(OrbiterError, match="ROS_DOMAIN_ID"):
        ros_env()


def test_malformed_block_is_reported_by_name(tmp_path: Path) -> None:
    """A bad message on the monitor's internal block topic: a diagnostic naming the topic, no crash."""
    import struct

    from std_msgs.msg import UInt8MultiArray

    dom = _next_domain()
    log = (tmp_path / "monitor.log").open("wb")
    proc = subprocess.Popen(node_cmd("monitor", {}), stdout=log, stderr=subprocess.STDOUT, env=ros_env(dom))
    drv = Driver(dom)
    try:
        assert drv.spin_until(lambda: drv.node.count_subscribers(DYNAMICS_BLOCK_TOPIC) > 0, 60), \
            (tmp_path / "monitor.log").read_text()
        pub = drv.node.create_publisher(UInt8MultiArray, DYNAMICS_BLOCK_TOPIC, DATA_QOS)
        drv.spin_until(lambda: pub.get_subscription_count() > 0, 30)
        time.sleep(0.5)
        # one record that claims 1000 bytes but carries 3
        pub.publish(UInt8MultiArray(data=list(struct.pack("<BI", 2, 1000) + b"abc")))
        # (the monitor may first report the topic's missing publisher: discovery is not instant)
        assert drv.spin_until(lambda: any("truncated" in m for m in drv.messages(DYNAMICS_BLOCK_TOPIC)), 30), \
            drv.diags
        assert proc.poll() is None
    finally:
        drv.close()
        proc.send_signal(signal.SIGINT)
        proc.wait(20)
        log.close()


def test_block_held_until_the_next_stage_matches() -> None:
    """A block publisher that no subscriber has matched yet holds the block (DDS discovery is pairwise: the replayer
    seeing every node does not mean ingest and dynamics have matched), and publishes it once one matches; a block
    published to no one would never reach the late subscriber."""
    from std_msgs.msg import UInt8MultiArray

    from orbiter_ros.nodes._base import SampleNode
    from orbiter_ros.nodes._codec import block_records

    rclpy.init(domain_id=_next_domain())
    try:
        node = SampleNode("block_hold_test")
        topic = "/orbiter/_test_block"
        node.enable_blocks(topic)
        node.block.add(3, b"first sample")
        node.sample_done()
        node.flush_block()  # no subscriber: held
        assert node.block.samples == 1
        got: list[bytes] = []
        sub = rclpy.create_node("block_hold_sub")
        sub.create_subscription(UInt8MultiArray, topic, got.append, DATA_QOS, raw=True)
        ex = EventsExecutor()
        ex.add_node(node)
        ex.add_node(sub)
        t_end = time.monotonic() + 20.0
        while not got and time.monotonic() < t_end:  # the node's timer flushes the block once matched
            ex.spin_once(timeout_sec=0.05)
        assert got, "the held block never arrived"
        assert block_records(got[0]) == [(3, b"first sample")]
        assert node.health.counters.get("block_holds") == 1
        ex.shutdown()
        sub.destroy_node()
        node.destroy_node()
    finally:
        rclpy.shutdown()


@pytest.mark.parametrize("peer", ["closed", "mute"])
def test_monitor_without_a_viewer_runs_without_rerun(peer: str, tmp_path: Path) -> None:
    """The monitor node with ``rerun: connect:URL`` and no viewer there (nothing listening, or a port that takes the
    connection and never answers): a warning in its log, then it runs without a Rerun log (Rerun's sink would hold
    its logging back, or with the mute port block it for good in ``set_sinks``); a URL that is not a Rerun
    endpoint is still a one-line refusal, exit 2."""
    from test_rerun import no_viewer

    log = tmp_path / "node.log"
    with no_viewer(peer) as url, log.open("wb") as f:
        proc = subprocess.Popen(node_cmd("monitor", {"rerun": f"connect:{url}"}),
                                stdout=f, stderr=subprocess.STDOUT, env=ros_env(_next_domain()))
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and proc.poll() is None and "monitor ready" not in log.read_text():
            time.sleep(0.2)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
    out = log.read_text(errors="replace")
    assert alive and rc == 0, out
    warn = [ln for ln in out.splitlines() if url in ln]
    assert len(warn) == 1 and "WARN" in warn[0] and "running without a Rerun log" in warn[0], out
    if peer == "closed":
        bad = subprocess.run(node_cmd("monitor", {"rerun": "connect:notaurl"}), capture_output=True, text=True,
                             env=ros_env(_next_domain()), timeout=120)
        assert bad.returncode == 2 and "'notaurl' is not a Rerun viewer URL" in bad.stderr, bad.stderr
