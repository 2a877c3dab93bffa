"""bag_replay: plays a rig rosbag2 (MCAP or sqlite3, read with ``rosbags``) onto the rig topics.

Real time (``rate: 1.0``), at a rate factor, or as fast as lossless lock-step allows
(``rate: 0.0``). Publishes ``/clock`` for ``use_sim_time`` at ``clock_rate_hz`` of sim time (100 Hz,
like ``ros2 bag play --clock``). Messages are published as the bag's raw CDR bytes (no
re-serialisation). Flow control keeps at most ``window`` samples in flight: a sample counts as done
when the monitor's ``/orbiter/wobble`` for its stamp arrives, so no queue in the suite can overflow
(all queues are deeper than ``window``); once the window is full, the next ``burst`` samples go out
together when that many are done. When paced (rate > 0) and the suite falls behind by more than
``late_ms``, the late samples are counted and reported: a stream that outruns the nodes is never
silently absorbed. When a node of the suite rejects a sample (bad data: its ``/diagnostics`` status counts it in
``samples_rejected`` and names the topic and stamp), the replay stops publishing, lets the samples in flight come
back and records them, and exits 2 with that node's message (``stop_on_rejected``), as ``orbiter replay`` stops at
a bad sample: a unit error that rejects every sample ends the replay at once instead of after stall timeouts.

The outputs come back in blocks of samples from the monitor on the hidden ``/orbiter/_record``
(``record_source: block``, the suite; one message per block instead of four or five per sample: each
message between processes costs a thread wake-up on both sides) or from a subscription to every
output topic (``record_source: topics``, any nodes). With ``record`` set, the node writes them (the
very bytes published on each output topic) to a results bag (MCAP), and it measures the latency
from publishing a crank sample to the dynamics node publishing its ``/orbiter/state`` (``topics``:
to receiving it). At the end it prints one JSON summary line (and writes it to ``summary_file`` if
given) and exits.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from orbiter_ros import contract, outputs
from orbiter_ros.adapters.bag import header_stamp_ns
from orbiter_ros.errors import InputDataError, OrbiterError
from orbiter_ros.nodes._base import STARTUP_ERRORS, init_ros, refuse_to_start, warn_misspelt_parameters
from orbiter_ros.nodes._codec import (
    CONTACT,
    DYNAMICS_BLOCK_TOPIC,
    EVENTS,
    INGEST_BLOCK_TOPIC,
    LOADS,
    RECORD_BLOCK_TOPIC,
    STATE,
    TIMING,
    TIMING_REC,
    WOBBLE,
    block_records,
)
from orbiter_ros.nodes._ros import DATA_QOS, DIAG_QOS, QUEUE_DEPTH, WARN, CpuMeter, Health, to_time
from orbiter_ros.paths import check_output_file
from orbiter_ros.suite import NODES, REPLAY_ERROR, shared_domain

RECORD_TOPICS = (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC,
                 outputs.EVENTS_TOPIC)
_TYPES = {t.name: t.msgtype for t in outputs.OUTPUT_TOPICS}
_KIND_TOPIC = {LOADS: outputs.LOADS_TOPIC, STATE: outputs.STATE_TOPIC, CONTACT: outputs.CONTACT_TOPIC,
               WOBBLE: outputs.WOBBLE_TOPIC, EVENTS: outputs.EVENTS_TOPIC}


class ResultsRecorder:
    """Writes raw messages to a results bag (MCAP, rosbags); log time = the message's header stamp."""

    def __init__(self, path: Path, topics: dict[str, str]) -> None:
        from orbiter_ros.adapters.bag import BagWriter

        self.w = BagWriter(path, "mcap", custom_data={"producer": "orbiter_ros node suite"})
        self.w.__enter__()
        self.conns = {t: self.w.add_topic(t, ty) for t, ty in topics.items()}
        self.count = 0

    def write(self, topic: str, raw: bytes) -> None:
        self.w.write_raw(self.conns[topic], header_stamp_ns(raw), raw)
        self.count += 1

    def close(self) -> None:
        self.w.__exit__(None, None, None)


RATE_MAX = 1000.0
"""The largest playback rate factor the ``rate`` parameter takes (0 = as fast as lossless lock-step allows)."""
WINDOW_MAX = QUEUE_DEPTH // 2
"""The most samples in flight the ``window`` parameter takes (half the queue depth)."""

DISCOVERY_S = 3.5
"""Default of the ``discovery_s`` parameter: one Fast DDS participant announcement period (3 s) and a margin."""
REJECTED_QUIET_S = 2.0
"""After a node rejected a sample (``stop_on_rejected``), the drain ends once no answer came for this long (s): the
rejected sample's never comes, the samples in flight around it answer within milliseconds (2 s: a margin for a
loaded machine)."""
REORDER_SAMPLES = 64
"""A sample still missing a topic's message when this many newer samples wait behind it goes out as it is (its
message lost, or far out of order in the bag): the bag's log-time order regrouped by header stamp."""
PROGRESS_PERIOD_S = 0.5
"""How often (wall s) the replay writes its ``progress_file``."""
DESIGN_REPORT_S = 3.0
"""Before sample 0, how long (s) the replay waits for each processing node's ``/diagnostics`` to give its design (a
node publishes its status once a second)."""
LINK_WAIT_S = 10.0
"""Default of the ``link_wait_s`` parameter: before sample 0, how long (s) the replay waits for every link of the
suite to be matched at its publishing end (:meth:`BagReplay._unmatched`); then it starts with a warning naming the
links still unmatched."""
SHARED_CHECK_PERIOD_S = 0.25
"""How often (wall s) the replay looks at the ROS graph for a second publisher of one of :data:`RUN_SHARED_TOPICS`
(8 counts of :data:`SHARED_TOPICS` take 0.11 ms here, i.e. 0.04 % of the replay)."""

_OUTPUT_NODE = {outputs.LOADS_TOPIC: "pressure_ingest", outputs.STATE_TOPIC: "dynamics",
                outputs.CONTACT_TOPIC: "dynamics", outputs.WOBBLE_TOPIC: "monitor", RECORD_BLOCK_TOPIC: "monitor"}
"""The node that publishes each output the replayer records (to name it when it does not come up)."""
_INPUT_FIX = {contract.PROBES_TOPIC: "-p use_probes:=false", contract.PRESSURES_TOPIC: "-p source:=chambers",
              contract.CHAMBER_PRESSURES_TOPIC: "-p source:=transducers"}
"""The rig topics a node may subscribe to that a bag may lack, and the parameter that stops the subscription."""
SHARED_TOPICS = (contract.CRANK_TOPIC, outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC,
                 outputs.WOBBLE_TOPIC, INGEST_BLOCK_TOPIC, DYNAMICS_BLOCK_TOPIC, RECORD_BLOCK_TOPIC)
"""Topics one replayer and one suite each publish once: before sample 0, a second publisher of any is another
replayer, rig or suite on the domain. Not the crank and wobble only: another suite's ingest or dynamics node, up
before its monitor or still running after it, feeds this suite's nodes without a publisher of either (CI: a run of
two suites started together on one domain ended "not lossless: 87 of 2161 samples got no answer", without the
error)."""
RUN_SHARED_TOPICS = (contract.CRANK_TOPIC, outputs.WOBBLE_TOPIC)
"""After sample 0, the topics looked at: a node killed (SIGKILL) and restarted mid-replay, which the replay rides
through, stays on the graph beside its restart for Fast DDS's lease (20 s), a second publisher of its outputs."""


class BagReplay(Node):
    """Publishes a rig bag sample by sample with flow control; optionally records the outputs."""

    def __init__(self) -> None:
        super().__init__("bag_replay")
        self._t_started = time.monotonic()  # when this node (its DDS participant) came up
        p = self.declare_parameter
        p("bag", "", ParameterDescriptor(description="rig bag to play (directory with metadata.yaml, MCAP or sqlite3)"))
        p("rate", 0.0, ParameterDescriptor(
            description="playback rate factor: 1.0 = real time, 2.0 = twice as fast, 0.0 = as fast as lossless "
            "lock-step allows", floating_point_range=[FloatingPointRange(from_value=0.0, to_value=RATE_MAX)]))
        p("window", 200, ParameterDescriptor(
            description="max samples in flight (published, not yet seen on /orbiter/wobble); must stay below the "
            f"queue depth {QUEUE_DEPTH}", integer_range=[IntegerRange(from_value=1, to_value=WINDOW_MAX)]))
        p("burst", 50, ParameterDescriptor(
            description="flow control: once the window is full, wait until this many samples are done, then publish "
            "them back to back (fewer wake-ups per sample in every node than one-in-one-out)",
            integer_range=[IntegerRange(from_value=1, to_value=QUEUE_DEPTH // 2)]))
        p("clock_rate_hz", 100.0, ParameterDescriptor(
            description="/clock publish rate in sim time (Hz), like 'ros2 bag play --clock'; 0 = at every sample",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=100_000.0)]))
        p("flow_control", True, ParameterDescriptor(
            description="keep at most 'window' samples in flight (lossless); false = publish on schedule like a "
            "live rig (needs rate > 0), and count what the suite drops"))
        p("record", "", ParameterDescriptor(description="results bag to write (MCAP directory); empty = none"))
        p("record_source", "block", ParameterDescriptor(
            description="where the outputs come from: 'block' = the monitor's blocks of samples on /orbiter/_record "
            "(the suite's monitor with inputs:=block; one message per block instead of ~4 per sample), 'topics' = "
            "a subscription to every output topic (any nodes)"))
        p("end_of_stream_service", outputs.END_OF_STREAM_SERVICE, ParameterDescriptor(
            description="at the end of the bag, call this std_srvs/Trigger of the monitor: it closes the contact "
            "episodes still open at the last sample (as the offline replay does) and publishes them, and they are "
            "recorded before the results bag is closed; '' = do not"))
        p("summary_file", "", ParameterDescriptor(description="write the JSON summary here; empty = stdout only"))
        p("wait_for_nodes_s", 120.0, ParameterDescriptor(
            description="how long to wait for the suite's nodes (s; a numba compile after a cache miss takes "
            "30-70 s on a busy 2-core machine)"))
        p("discovery_s", DISCOVERY_S, ParameterDescriptor(
            description="before sample 0, look at the ROS graph for another replayer, rig or suite on this domain "
            "no sooner than this long after this node started (s): Fast DDS's participants announce themselves "
            "every 3 s, and one that was there first took up to 2.4 s to be seen (26 of 60 tries took > 0.3 s)",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0)]))
        p("link_wait_s", LINK_WAIT_S, ParameterDescriptor(
            description="before sample 0, wait up to this long (s) for every link of the suite to be matched at both "
            "ends (the nodes' /diagnostics say it); then start with a warning naming the links not matched: their "
            "first samples may be lost",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=600.0)]))
        p("expect_nodes", "", ParameterDescriptor(
            description="the processing nodes whose statuses the look before sample 0 waits for (comma-separated; "
            "orbiter suite: those it started), besides those on the graph: a node's name can reach the graph after "
            "its topics, and a link of a node not heard of is not checked", read_only=True))
        p("stall_timeout_s", 10.0, ParameterDescriptor(description="give up when nothing comes back for this long (s)"))
        p("late_ms", 50.0, ParameterDescriptor(description="paced replay: a sample acknowledged later than this "
                                               "behind schedule counts as late (ms)"))
        p("max_samples", 0, ParameterDescriptor(description="stop after this many samples (0 = whole bag)"))
        p("progress_file", "", ParameterDescriptor(
            description="write the replay's progress here every 0.5 s (JSON: total, published, done, lost, late "
            "samples; replaced atomically), e.g. for orbiter suite's progress bar; empty = none"))
        p("stop_on_rejected", True, ParameterDescriptor(
            description="a node of the suite rejected a sample (bad data; its /diagnostics names the topic and the "
            "stamp): stop publishing, record the samples in flight as they come back, exit 2 with that diagnostic "
            "(as 'orbiter replay' stops at a bad sample); false = go on (each rejected sample counts as lost)"))
        g = self.get_parameter
        self.bag = Path(str(g("bag").value))
        self.rate = float(g("rate").value)
        self.window = int(g("window").value)
        self.burst = min(int(g("burst").value), self.window)
        rate_hz = float(g("clock_rate_hz").value)
        self.clock_period_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
        self._clock_ns: int | None = None
        self.flow_control = bool(g("flow_control").value)
        if not self.flow_control and self.rate <= 0:
            raise OrbiterError("flow_control:=false needs a playback rate > 0 (a live rig has a schedule)")
        self.record = str(g("record").value)
        self.record_source = str(g("record_source").value)
        if self.record_source not in ("block", "topics"):
            raise OrbiterError(f"parameter 'record_source' must be 'block' or 'topics', got {self.record_source!r}")
        self.summary_file = str(g("summary_file").value)
        if self.summary_file:  # checked now, not when the replay is over
            check_output_file(Path(self.summary_file), self.summary_file)
        self.end_of_stream_service = str(g("end_of_stream_service").value)
        self.event_messages = 0  # /orbiter/events messages received (recorded)
        self.wait_for_nodes_s = float(g("wait_for_nodes_s").value)
        self.discovery_s = float(g("discovery_s").value)
        self.link_wait_s = float(g("link_wait_s").value)
        self.expect_nodes = set(filter(None, str(g("expect_nodes").value).split(",")))
        self.stall_timeout_s = float(g("stall_timeout_s").value)
        self.late_s = float(g("late_ms").value) * 1e-3
        self.max_samples = int(g("max_samples").value)
        self.stop_on_rejected = bool(g("stop_on_rejected").value)
        self.progress_file = Path(str(g("progress_file").value)) if g("progress_file").value else None
        if self.progress_file is not None:
            check_output_file(self.progress_file, str(self.progress_file))
        self._progress_wall = 0.0  # when the progress file was last written (monotonic s)
        self._total = 0  # samples this replay will publish (the crank topic's count, or max_samples)
        self.rejected: str | None = None  # the first rejection a node reported during this replay
        self._rejected_before: dict[str, int] = {}  # each node's samples_rejected before sample 0 (not this replay's)
        self._designs: dict[str, tuple[str, str, str]] = {}  # node -> its design's (fingerprint, name, file)
        # node -> (its inputs' matched publishers, its outputs' matched subscriptions), by topic
        self._endpoints: dict[str, tuple[dict[str, int], dict[str, int]]] = {}
        self.health = Health(self, "bag_replay")
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.pubs: dict[str, Any] = {}
        self.acked_ns = -1
        self.acked = 0
        self.foreign = 0  # wobble samples out of stamp order: another replay's, on the same ROS domain
        self._graph_checked = 0.0  # when the graph was last looked at for a second replayer or suite (monotonic s)
        self.last_ack_wall = time.monotonic()
        self.sent_wall: dict[int, float] = {}
        self.latency_s: list[float] = []
        self.due_wall: deque[tuple[int, float]] = deque()
        self.late = 0
        self._late_reported = 0.0
        self._inflight: deque[int] = deque()  # stamps published, output not yet seen
        self.stalls = 0
        self.max_stalls = 3
        self._stalled: OrbiterError | None = None  # the replay given up on (stalled too often): ends as an error
        self._done = 0
        self.n_published = 0  # samples published so far (for the message when interrupted)
        self.meter = CpuMeter()
        self.recorder: ResultsRecorder | None = None
        if self.record:
            self.recorder = ResultsRecorder(Path(self.record), {t: _TYPES[t] for t in RECORD_TOPICS})
        self.subs: dict[str, Any] = {}
        from diagnostic_msgs.msg import DiagnosticArray

        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, DIAG_QOS)
        if self.record_source == "block":
            from std_msgs.msg import UInt8MultiArray

            self.subs[RECORD_BLOCK_TOPIC] = self.create_subscription(UInt8MultiArray, RECORD_BLOCK_TOPIC,
                                                                     self._on_block, DATA_QOS, raw=True)
        else:
            for topic in RECORD_TOPICS:
                self.subs[topic] = self.create_subscription(_msg_class(topic), topic, self._make_cb(topic), DATA_QOS,
                                                            raw=True)

    def _on_block(self, raw: bytes) -> None:
        """The monitor's block: each record as if it came on its own topic (timing: the state's publish time)."""
        self.meter.takes += 1
        try:
            recs = block_records(raw)
        except ValueError as e:
            self.health.problem(f"{RECORD_BLOCK_TOPIC}: {e}")
            return
        for kind, rec in recs:
            if kind == TIMING:
                ns, t_mono = TIMING_REC.unpack(rec)
                t_sent = self.sent_wall.pop(ns, None)
                if t_sent is not None:
                    self.latency_s.append((t_mono - t_sent) * 1e-9)
            elif kind in _KIND_TOPIC:
                self._on_output(_KIND_TOPIC[kind], rec)

    def _on_diagnostics(self, msg: Any) -> None:
        """A node's status: a ``samples_rejected`` count above the one it had before sample 0 is a sample of this
        replay that the node refused (its message names the topic and stamp): noted once, for
        ``stop_on_rejected``."""
        for st in msg.status:
            node = st.name.removeprefix("orbiter/")
            if node == st.name or node == "bag_replay":
                continue
            vals = {kv.key: kv.value for kv in st.values}
            if "outputs_matched" in vals and "inputs_matched" in vals:
                # a count that is not a number: not a status of ours (another program's "orbiter/..."): no link
                with contextlib.suppress(ValueError):
                    self._endpoints[node] = (_counts(vals["inputs_matched"]), _counts(vals["outputs_matched"]))
            if "design_fingerprint" in vals:
                self._designs[node] = (vals["design_fingerprint"], vals.get("design", "?"), vals.get("design_file", ""))
            n = int(vals["samples_rejected"]) if vals.get("samples_rejected", "").isdigit() else 0
            if self.n_published == 0:
                self._rejected_before[node] = n
            elif n > self._rejected_before.get(node, 0) and self.rejected is None:
                self.rejected = f"{node} node: {st.message}"

    def _progress(self, force: bool = False) -> None:
        """Write the progress file (``progress_file``) if :data:`PROGRESS_PERIOD_S` has passed (or ``force``)."""
        if self.progress_file is None:
            return
        now = time.monotonic()
        if not force and now - self._progress_wall < PROGRESS_PERIOD_S:
            return
        self._progress_wall = now
        d = {"total": self._total, "published": self.n_published, "done": self.acked,
             "lost": self.health.counters.get("samples_given_up", 0), "late": self.late}
        tmp = self.progress_file.with_name(self.progress_file.name + ".tmp")
        try:
            tmp.write_text(json.dumps(d))
            tmp.replace(self.progress_file)
        except OSError as e:  # its folder removed, a full disk: the replay goes on without it
            self.health.problem(f"{self.progress_file}: cannot write the progress ({e.strerror or e}); no more "
                                "progress reports")
            self.progress_file = None

    def _stop_for_rejected(self) -> bool:
        return self.rejected is not None and self.stop_on_rejected

    def _make_cb(self, topic: str) -> Any:
        def cb(raw: bytes) -> None:
            self.meter.takes += 1
            self._on_output(topic, raw)
            if topic == outputs.STATE_TOPIC:
                t_sent = self.sent_wall.pop(header_stamp_ns(raw), None)
                if t_sent is not None:
                    self.latency_s.append((time.monotonic_ns() - t_sent) * 1e-9)
        return cb

    def _on_output(self, topic: str, raw: bytes) -> None:
        """One output message: recorded; the wobble of a sample marks it done (flow control, lateness)."""
        if self.recorder is not None:
            self.recorder.write(topic, raw)
        if topic == outputs.EVENTS_TOPIC:
            self.event_messages += 1
        if topic == outputs.WOBBLE_TOPIC:
            ns = header_stamp_ns(raw)
            if ns <= self.acked_ns:  # the suite answers in stamp order: an older or repeated sample is not ours
                self.foreign += 1
                return
            self.acked_ns = ns
            self.acked += 1
            self.stalls = 0
            self.last_ack_wall = time.monotonic()
            while self.due_wall and self.due_wall[0][0] <= ns:
                s, due = self.due_wall.popleft()
                if s == ns and time.monotonic() - due > self.late_s:
                    self.late += 1
                    self.health.count("late_samples")
                    if time.monotonic() - self._late_reported > 1.0:
                        self._late_reported = time.monotonic()
                        self.health.problem(f"the suite is behind the replay schedule: {self.late} sample(s) "
                                            f"acknowledged more than {self.late_s * 1e3:g} ms late")

    # ----------------------------------------------------------------------------------------
    def run(self, executor: Any) -> dict[str, Any]:
        """Play the bag; returns the summary."""
        from orbiter_ros.adapters.bag import bag_summary, iter_raw, replay_topics

        summ = bag_summary(self.bag)
        topics = replay_topics(summ, self.bag)
        for t in topics:
            self.pubs[t] = self.create_publisher(JointState, t, DATA_QOS)
        self._wait_for_suite(executor, topics)
        n_crank = summ.topics[contract.CRANK_TOPIC].count
        self._total = min(n_crank, self.max_samples) if self.max_samples else n_crank
        self._progress(force=True)
        self.get_logger().info(f"the suite is up: replaying {self.bag} ({summ.duration_s:.3g} s of "
                               f"{', '.join(topics)}" + (f" at {self.rate:g}x real time)" if self.rate else ")"))
        n_pub = 0
        t0_bag: int | None = None
        wall0 = time.monotonic()
        stop = False

        def flush(ns: int, group: list[tuple[str, bytes]]) -> bool:
            """Publish the sample ``group`` (stamp ``ns``) when flow control and the schedule allow; False (and
            nothing published) when a node rejected a sample meanwhile and the replay stops."""
            nonlocal n_pub
            if self.flow_control and n_pub - self._acked_samples() >= self.window:
                # window full: wait until a burst's worth is done, then publish that many back to back
                while n_pub - self._acked_samples() > self.window - self.burst:
                    executor.spin_once(timeout_sec=0.05)
                    self._check_shared()
                    self._progress()
                    if self._stop_for_rejected():
                        return False
                    if time.monotonic() - self.last_ack_wall > self.stall_timeout_s:
                        self._stall(n_pub, ns)
                        if self._stalled is not None:
                            return False
            if self._stop_for_rejected():
                return False
            if self.rate > 0 and t0_bag is not None:
                due = wall0 + (ns - t0_bag) * 1e-9 / self.rate
                while (dt := due - time.monotonic()) > 0:
                    executor.spin_once(timeout_sec=min(dt, 0.01))
                self.due_wall.append((ns, due))
            if n_pub == 0:
                self.meter.start()
            if self._clock_ns is None or ns - self._clock_ns >= self.clock_period_ns:
                self._clock_ns = ns
                self.clock_pub.publish(Clock(clock=to_time(ns)))
                self.meter.publishes += 1
            self._check_shared()
            self.sent_wall[ns] = time.monotonic_ns()
            for topic, raw in group:
                self.pubs[topic].publish(raw)
            self.meter.publishes += len(group)
            n_pub += 1
            self.meter.samples = n_pub
            self.n_published = n_pub
            if n_pub % 64 == 0:  # the outputs are taken while waiting for the window or the schedule;
                executor.spin_once(timeout_sec=0.0)  # this keeps timers going otherwise (a call costs ~20-100 us)
                self._progress()
            return True

        last = -1  # the newest sample published (its crank message's stamp)
        read_error: InputDataError | None = None
        # the bag's messages regrouped into samples by header stamp: a bag's order is its log (receive) time, and a
        # recorder can log one topic's message of a sample after the next sample's crank
        buf: dict[int, list[tuple[str, bytes]]] = {}
        sent = -1  # the newest stamp whose messages went out

        def emit(final: bool) -> bool:
            """Publish the samples that are complete (every topic of the bag; or :data:`REORDER_SAMPLES` newer ones
            wait behind it; or ``final``), oldest first; False when the replay stops."""
            nonlocal t0_bag, last, sent
            while buf:
                ns = min(buf)
                if not final and len({t for t, _ in buf[ns]}) < len(topics) and len(buf) <= REORDER_SAMPLES:
                    return True
                group = buf.pop(ns)
                sent = ns
                if all(t != contract.CRANK_TOPIC for t, _ in group):  # no crank: nothing drives this stamp
                    for t, raw in group:
                        self.pubs[t].publish(raw)
                    continue
                if t0_bag is None:
                    t0_bag = ns
                if not flush(ns, group):
                    return False
                self._inflight.append(ns)
                last = ns
                if self.max_samples and n_pub >= self.max_samples:
                    return False
            return True

        # each topic's stamps increase strictly (the rig contract), checked as the offline reader checks them
        last_of = dict.fromkeys(topics, -1)  # each topic's newest stamp
        count_of = dict.fromkeys(topics, 0)  # and its messages so far
        try:
            for topic, _log_ns, raw in iter_raw(self.bag, topics):
                ns = header_stamp_ns(raw)
                if ns <= last_of[topic]:
                    kind = "repeated" if ns == last_of[topic] else "out-of-order (decreasing)"
                    raise InputDataError(f"{self.bag}: {topic}: sample {count_of[topic]}: {kind} header stamp {ns} ns")
                last_of[topic] = ns
                count_of[topic] += 1
                if ns <= sent:  # its sample went out already, incomplete: on its own
                    self.pubs[topic].publish(raw)
                    continue
                buf.setdefault(ns, []).append((topic, raw))
                if not emit(False):
                    stop = True
                    break
        except InputDataError as e:  # a damaged bag: the samples read are published, drained and recorded, then
            read_error = e  # the error
        if not stop:
            emit(True)
        # drain: wait for the last sample's output (or a stall; after a rejection, which never comes back: until
        # the answers to the samples in flight stop)
        self.last_ack_wall = time.monotonic()
        while self.acked_ns < last and time.monotonic() - self.last_ack_wall < (
                REJECTED_QUIET_S if self._stop_for_rejected() else min(self.stall_timeout_s, 5.0)):
            executor.spin_once(timeout_sec=0.05)
            self._check_shared()
            self._progress()
        t_end = time.monotonic()
        for _ in range(20):  # let the last events/diagnostics arrive
            executor.spin_once(timeout_sec=0.01)
        # a node's rejection may be another suite's nodes feeding these (stamps they saw already): that is said
        # instead. Every topic then, as before sample 0 (a node killed and restarted rejects nothing)
        self._check_shared(force=True, every_topic=self._stop_for_rejected())
        closed_at_end = self._end_of_stream(executor) if n_pub else None
        span_s = (last - t0_bag) * 1e-9 + 1.0 / contract.SAMPLE_RATE_HZ if t0_bag is not None else 0.0
        wall = t_end - wall0
        lat = np.array(self.latency_s) * 1e3
        summary = {
            "bag": str(self.bag), "samples_published": n_pub, "samples_acknowledged": self.acked,
            "messages_lost": n_pub - self.acked, "late_samples": self.late,
            "bag_duration_s": span_s, "wall_s": wall, "realtime_factor": span_s / wall if wall > 0 else math.inf,
            "messages_per_s_published": n_pub * len(topics) / wall if wall > 0 else 0.0,
            "latency_median_ms": float(np.median(lat)) if lat.size else None,
            "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
            "episodes_closed_at_end": closed_at_end,
            "recorded_messages": self.recorder.count if self.recorder else 0,
            "record": self.record or None,
            "cpu": self.meter.report(),
        }
        if self.recorder:
            self.recorder.close()
            self.recorder = None
        self._progress(force=True)
        error = read_error or self._stalled or (InputDataError(
            f"{self.rejected}; the replay stopped there (after sample {n_pub}; stop_on_rejected)")
            if self._stop_for_rejected() else None)
        if error is not None:
            if self.summary_file:  # what was replayed and recorded up to the error, for the record
                Path(self.summary_file).write_text(json.dumps({**summary, "error": str(error)}) + "\n")
            raise error
        return summary

    def _end_of_stream(self, executor: Any) -> int | None:
        """Call the monitor's ``end_of_stream_service`` and wait until the episodes it closes are received (so they
        are in the results bag). Returns how many it closed; ``None`` (and a diagnostic) when no monitor answered."""
        from std_srvs.srv import Trigger

        name = self.end_of_stream_service
        if not name:
            return None
        cli = self.create_client(Trigger, name)
        try:
            t_give_up = time.monotonic() + 2.0
            while not cli.service_is_ready():
                if time.monotonic() > t_give_up:
                    self.health.problem(f"{name}: no monitor answered; the contact episodes still open at the end of "
                                        "the bag are not closed")
                    return None
                executor.spin_once(timeout_sec=0.05)
            before = self.event_messages
            fut = cli.call_async(Trigger.Request())
            t_give_up = time.monotonic() + 5.0
            while not fut.done() and time.monotonic() < t_give_up:
                executor.spin_once(timeout_sec=0.02)
            res = fut.result() if fut.done() else None
            if res is None:
                self.health.problem(f"{name}: no reply within 5 s; the episodes still open are not closed")
                return None
            try:
                n = outputs.end_of_stream_count(res.message)
            except ValueError as e:
                self.health.problem(f"{name}: {e}")
                return None
            # the closed episodes come as one events message (reliable): wait for it, as for the samples' outputs
            t_give_up = time.monotonic() + 5.0
            while n and self.event_messages == before and time.monotonic() < t_give_up:
                executor.spin_once(timeout_sec=0.02)
            if n and self.event_messages == before:
                self.health.problem(f"{name}: the {n} episode(s) closed at the end did not arrive within 5 s")
            return n
        finally:
            self.destroy_client(cli)

    def _stall(self, n_pub: int, ns: int) -> None:
        """No output for ``stall_timeout_s``: declare the in-flight samples lost and go on (a node restart); the
        ``max_stalls + 1``-th time in a row the replay stops (:attr:`_stalled`: it ends as an error, with its summary
        and its results bag, as a rejected sample does)."""
        self.stalls += 1
        if self.stalls > self.max_stalls:
            gone = [n for n in NODES if n not in set(self.get_node_names())]
            self._stalled = OrbiterError(
                f"suite stalled: no {outputs.WOBBLE_TOPIC} for {self.stall_timeout_s:g} s, {self.stalls} times in a "
                f"row, after sample {n_pub} (stamp {ns})"
                + (f"; not on the ROS graph now: {', '.join(gone)} (stopped, or crashed: its log says why)"
                   if gone else ""))
            return
        n = len(self._inflight)
        self._done += n
        self._inflight.clear()
        self.health.count("samples_given_up", n)
        self.health.problem(f"no {outputs.WOBBLE_TOPIC} for {self.stall_timeout_s:g} s: {n} samples in flight "
                            f"declared lost (a node down or restarting?); continuing at sample {n_pub}")
        self.last_ack_wall = time.monotonic()

    def _acked_samples(self) -> int:
        """How many published samples are done (stamps <= the newest acknowledged output)."""
        while self._inflight and self._inflight[0] <= self.acked_ns:
            self._inflight.popleft()
            self._done += 1
        return self._done

    def _check_shared(self, force: bool = False, every_topic: bool = False) -> None:
        """Stop when another replayer, rig or suite shares this ROS domain: an answer came out of stamp order (the
        suite answers in order, so it was another replay's), or the graph has a second publisher of one of
        :data:`SHARED_TOPICS` (before sample 0 or ``every_topic``; else of :data:`RUN_SHARED_TOPICS`). The graph is
        looked at whenever ``force`` and otherwise at most every :data:`SHARED_CHECK_PERIOD_S` over the whole
        replay, not only before sample 0: a process that was there first can take seconds to be discovered, and two
        suites started together check before the other is up."""
        if self.foreign:
            raise OrbiterError(shared_domain(f"{self.foreign} {outputs.WOBBLE_TOPIC} sample(s) arrived out of stamp "
                                             f"order, which this replay's suite never does (seen after sample "
                                             f"{self.n_published})"))
        now = time.monotonic()
        if not force and now - self._graph_checked < SHARED_CHECK_PERIOD_S:
            return
        self._graph_checked = now
        for topic in SHARED_TOPICS if self.n_published == 0 or every_topic else RUN_SHARED_TOPICS:
            if (n := self.count_publishers(topic)) > 1:
                raise OrbiterError(shared_domain(f"{topic} has {n} publishers (seen after sample "
                                                 f"{self.n_published})"))

    def _suite_missing(self, topics: list[str]) -> list[str]:
        """What the node suite still lacks before sample 0 can go out (empty: ready), each with the node it points
        to: every subscriber the graph knows of each rig topic matched (crank: ingest AND dynamics); every
        per-sample output matched to this node's subscription (volatile topics: else the first samples' outputs
        would miss the results bag); with blocks, the dynamics node's block published (it subscribes its inputs
        first)."""
        out = []
        for t in topics:
            if t in (contract.CRANK_TOPIC, contract.PRESSURES_TOPIC, contract.CHAMBER_PRESSURES_TOPIC):
                known, matched = self.count_subscribers(t), self.pubs[t].get_subscription_count()
                if known == 0:
                    out.append(f"nothing subscribes to {t} (pressure_ingest)")
                elif matched != known:
                    out.append(f"{matched} of the {known} subscribers of {t} matched (a QoS that does not match?)")
        for t, sub in self.subs.items():
            if t != outputs.EVENTS_TOPIC and sub.get_publisher_count() == 0:
                node = _OUTPUT_NODE.get(t, "monitor")
                why = (": it is running, so probably with inputs:=topics; then give this replay "
                       "-p record_source:=topics" if t == RECORD_BLOCK_TOPIC and node in self.get_node_names() else "")
                out.append(f"nothing publishes {t} ({node}{why})")
        if self.record_source == "block" and self.count_publishers(DYNAMICS_BLOCK_TOPIC) == 0:
            out.append(f"nothing publishes {DYNAMICS_BLOCK_TOPIC} (dynamics)")
        return out

    def _check_designs(self, executor: Any) -> None:
        """The processing nodes must run one design (their ``/diagnostics`` give its fingerprint): nodes started
        by hand with ``design_file`` set on one of them only would compute loads of one compressor and the motion
        of another, without a word. Waits up to :data:`DESIGN_REPORT_S` for the nodes on the graph, and those
        ``expect_nodes`` names, to report (their links too: :meth:`_unmatched`)."""
        t_end = time.monotonic() + DESIGN_REPORT_S
        while time.monotonic() < t_end:
            heard = set(self.get_node_names()) | self.expect_nodes
            if all(n in self._designs and n in self._endpoints for n in NODES if n in heard):
                break
            executor.spin_once(timeout_sec=0.05)
        if len({fp for fp, _, _ in self._designs.values()}) > 1:
            nodes = "; ".join(f"{n}: {name} (fingerprint {fp}, design_file {file or 'empty: the bundled reference'})"
                              for n, (fp, name, file) in sorted(self._designs.items()))
            raise OrbiterError(f"the nodes of the suite run different designs ({nodes}): their numbers would not fit "
                               "together; start every node with the same design_file (orbiter suite does)")
        if self.recorder is not None and self._designs:  # the results bag says what it was computed with
            fp, name, file = next(iter(self._designs.values()))
            for k, v in (("design", name), ("design_fingerprint", fp),
                         ("design_source", file or "the bundled reference design")):
                self.recorder.w.set_custom_data(k, v)

    def _unmatched(self) -> list[str]:
        """The suite's links not matched at both ends yet, each named. A link: a topic that a processing node or
        this replayer publishes and another subscribes to (by the matches each node's last status gives, this
        replayer's own counts). Each end of a DDS link is matched on its own, and a message published before both
        ends matched is lost without a trace (volatile topics): a node seen on the graph, even publishing to this
        replayer, does not mean that the other nodes hear it yet (``inputs:=topics``, CI: the first 181 samples
        lost), nor a publisher matched to a subscription that the subscription has matched the publisher (the
        link test, without the 0.5 s that :meth:`_wait_for_suite` waits first: 200 samples lost). Subscribers of
        another program count too at the publishing end, unless their QoS cannot match (transient local)."""
        from rclpy.qos import DurabilityPolicy

        me = self.get_name()
        ins = {**{n: i for n, (i, _) in self._endpoints.items()},
               me: {t: s.get_publisher_count() for t, s in self.subs.items()}}
        ends = {**{n: o for n, (_, o) in self._endpoints.items()},
                me: {t: p.get_subscription_count() for t, p in self.pubs.items()}}
        wanted: dict[str, set[str]] = {}  # topic -> the nodes of the suite (and this one) subscribing to it
        for node, matched in ins.items():
            for t in matched:
                wanted.setdefault(t, set()).add(node)
        sources: dict[str, set[str]] = {}  # topic -> the nodes of the suite (and this one) publishing it
        for node, matched in ends.items():
            for t in matched:
                sources.setdefault(t, set()).add(node)
        out = []
        for node, matched in sorted(ins.items()):
            for t, n in sorted(matched.items()):
                pubs = sources.get(t, set()) - {node}
                if n < len(pubs):
                    out.append(f"{node}'s subscription to {t} has matched {n} of its {len(pubs)} publishers "
                               f"({', '.join(sorted(pubs))})")
        for node, matched in sorted(ends.items()):
            for t, n in sorted(matched.items()):
                want = wanted.get(t, set()) - {node}
                if not want:
                    continue
                others = [i for i in self.get_subscriptions_info_by_topic(t) if i.node_name not in want
                          and i.node_name != node and i.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL]
                if n < len(want) + len(others):
                    out.append(f"{node}'s {t} has matched {n} of its {len(want) + len(others)} subscribers "
                               f"({', '.join(sorted(want))}{f' and {len(others)} other(s)' if others else ''})")
        return out

    def _wait_for_links(self, executor: Any) -> None:
        """Before sample 0: every link of the suite matched at both ends (:meth:`_unmatched`; the nodes' statuses
        come once a second), up to ``link_wait_s``. Then the replay starts anyway, with a warning
        naming the links: their first samples may be lost (and are counted as lost)."""
        t_end = time.monotonic() + self.link_wait_s
        while (missing := self._unmatched()) and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
        if missing:
            self.health.problem(f"links of the suite still not matched after {self.link_wait_s:g} s: "
                                f"{'; '.join(missing)}; their first samples may be lost (counted in messages_lost)",
                                WARN)

    def _check_inputs_the_bag_lacks(self, topics: list[str]) -> None:
        """A node of the suite that subscribes to a rig topic this bag does not have (the monitor's ``/rig/probes``
        with ``use_probes: true``, the ingest's other pressures) pairs every sample with a message that never comes:
        its samples never complete, and all of them would be declared lost, one stall timeout after another (other
        nodes, e.g. a plotting tool, may subscribe to what they like)."""
        for t, fix in _INPUT_FIX.items():
            if t in topics:
                continue
            if subs := sorted({i.node_name for i in self.get_subscriptions_info_by_topic(t)} & set(NODES)):
                raise OrbiterError(f"{', '.join(subs)} subscribes to {t}, which the bag {self.bag} does not have: "
                                   f"its samples would never complete; start it with {fix} (orbiter suite sets it "
                                   "from the bag)")

    def _wait_for_suite(self, executor: Any, topics: list[str]) -> None:
        """Until the suite's nodes are on the graph (up to ``wait_for_nodes_s``), then the looks before sample 0. A
        wait longer than :data:`WAIT_NOTE_S` is said once, naming what is missing (it was silent up to the error)."""
        t0 = time.monotonic()
        t_end = t0 + self.wait_for_nodes_s
        said = False
        while time.monotonic() < t_end:
            if not said and time.monotonic() - t0 > WAIT_NOTE_S and (missing := self._suite_missing(topics)):
                said = True
                self.get_logger().info(
                    f"waiting for the node suite on ROS domain {os.environ.get('ROS_DOMAIN_ID') or '0'} (up to "
                    f"{self.wait_for_nodes_s:g} s, wait_for_nodes_s): {'; '.join(missing)}")
            if not self._suite_missing(topics):
                for _ in range(10):
                    executor.spin_once(timeout_sec=0.05)
                while time.monotonic() - self._t_started < self.discovery_s:  # a participant there before us
                    executor.spin_once(timeout_sec=0.05)  # announces itself only every 3 s
                self._check_inputs_the_bag_lacks(topics)
                self._check_designs(executor)  # (may spin up to DESIGN_REPORT_S: before the last look at the graph)
                self._wait_for_links(executor)  # (up to LINK_WAIT_S, idem)
                # one replayer and one suite on this domain: a second would feed these nodes (and they its); the
                # last check before sample 0
                self._check_shared(force=True)
                return
            executor.spin_once(timeout_sec=0.1)
        seen = sorted({n for n in self.get_node_names() if n != self.get_name()})
        raise OrbiterError(f"the node suite did not come up within {self.wait_for_nodes_s:g} s: "
                           f"{'; '.join(self._suite_missing(topics))}; the nodes seen on ROS domain "
                           f"{os.environ.get('ROS_DOMAIN_ID') or '0'}: {', '.join(seen) or 'none'} (start "
                           f"{', '.join(NODES)} first, on the same ROS_DOMAIN_ID, or use 'orbiter suite')")


WAIT_NOTE_S = 3.0
"""After this long waiting for the node suite, ``bag_replay`` says what it waits for (once)."""


def _counts(text: str) -> dict[str, int]:
    """``/orbiter/loads=2,/orbiter/state=1`` (a node's status: :meth:`~orbiter_ros.nodes._ros.Health.endpoints`)
    -> ``{topic: count}``; ValueError if a count is not a number."""
    return {t: int(n) for t, _, n in (x.rpartition("=") for x in text.split(",") if x)}


class InterruptBetweenCallbacks:
    """The executor with SIGINT turned into a flag that ``spin_once`` raises as ``KeyboardInterrupt`` when it
    returns, i.e. between callbacks: an output is then never half handled (recorded in the results bag but not
    counted as done, which Python's default handler, raising wherever the main thread is, once did in CI)."""

    def __init__(self, executor: Any) -> None:
        self.executor = executor
        self.hit = False
        signal.signal(signal.SIGINT, self._handler)

    def _handler(self, _signum: int, _frame: object) -> None:
        self.hit = True

    def spin_once(self, timeout_sec: float | None = None) -> None:
        if not self.hit:
            self.executor.spin_once(timeout_sec=timeout_sec)
        if self.hit:
            raise KeyboardInterrupt


def _msg_class(topic: str) -> Any:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped

    return {outputs.WRENCH: WrenchStamped, outputs.JOINT_STATE: JointState,
            outputs.DIAGNOSTIC_ARRAY: DiagnosticArray}[_TYPES[topic]]


def main(argv: list[str] | None = None) -> int:
    """Console script ``bag_replay``: ``bag_replay --ros-args -p bag:=BAG [-p rate:=1.0] [-p record:=OUT]``."""
    from rclpy.experimental import EventsExecutor

    if (rc := init_ros("bag_replay", argv)) is not None:
        return rc
    try:
        node = BagReplay()
    except STARTUP_ERRORS as e:
        return refuse_to_start("bag_replay", e)
    warn_misspelt_parameters(node)
    ex = EventsExecutor()
    ex.add_node(node)
    rc = 0
    try:
        if not str(node.bag) or str(node.bag) == ".":
            raise OrbiterError("parameter 'bag' is required (-p bag:=/path/to/bag)")
        summary = node.run(InterruptBetweenCallbacks(ex))
        line = json.dumps(summary)
        print(line, flush=True)
        if node.summary_file:
            Path(node.summary_file).write_text(line + "\n")
        done = (f"replayed {summary['samples_published']} samples at {summary['realtime_factor']:.2f}x real time, "
                f"lost {summary['messages_lost']}" + (f", late {summary['late_samples']} (more than late_ms behind "
                                                      "the schedule)" if node.rate > 0 else ""))
        if summary["messages_lost"] or summary["late_samples"]:
            node.get_logger().warning(done)
        else:
            node.get_logger().info(done)
    except OrbiterError as e:
        node.get_logger().error(str(e))
        print(f"{REPLAY_ERROR}{e}", file=sys.stderr)
        rc = 2
    except BaseException as e:  # SIGINT: KeyboardInterrupt; SIGTERM: rclpy shuts the context down, then the next
        # spin raises ExternalShutdownException or the next publish an RCLError ("publisher's context is invalid")
        sigint = isinstance(e, KeyboardInterrupt)
        if not (sigint or isinstance(e, ExternalShutdownException) or not rclpy.ok()):
            raise
        rc = 130 if sigint else 143
        print(f"bag_replay: interrupted by {'SIGINT' if sigint else 'SIGTERM (or an external shutdown)'} after "
              f"{node.n_published} samples published, {node.acked} done (last done: stamp {node.acked_ns} ns); "
              f"the results bag {node.record or '(none)'} is closed with the "
              f"{node.recorder.count if node.recorder else 0} messages received up to there",
              file=sys.stderr, flush=True)
    finally:
        if node.recorder:
            node.recorder.close()
        ex.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
