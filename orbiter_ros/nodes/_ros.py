"""What every node shell shares: QoS, stamps, message filling, stamp synchronisation, diagnostics.

QoS for the lossless replay path: RELIABLE, KEEP_LAST with a deep queue (:data:`QUEUE_DEPTH`),
VOLATILE. Reliable keep-last drops silently when a subscriber falls behind by more than the
depth, so the bag replayer keeps at most ``window`` samples in flight (explicit flow control on
the monitor's output) with ``window`` well below the depth: nothing can be dropped. Samples that
never complete (a live stream that outruns the nodes, a node restarted mid-stream) are detected
by :class:`StampSync` and counted as lost on ``/diagnostics``.

Inside the suite, ingest -> dynamics -> monitor -> bag_replay also pass every sample's messages in
blocks on hidden topics (``_codec.BlockWriter``), same QoS: the per-sample output topics are
published as documented, but each process takes about one message per sample instead of three to
five (measured: a message between processes costs ~40-90 us of CPU in thread wake-ups on this
2-core VM, more than the stages' work).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

QUEUE_DEPTH = 5000
"""Queue depth of every data topic (samples); the replayer's flow-control window stays below it."""

DATA_QOS = QoSProfile(depth=QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
DIAG_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def stamp_ns(t: Time) -> int:
    """Header stamp to int ns."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def to_time(ns: int) -> Time:
    """Int ns to a header stamp."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def joint_state(ns: int, frame: str, names: Sequence[str], position: Sequence[float] | np.ndarray,
                velocity: Sequence[float] | np.ndarray = (), effort: Sequence[float] | np.ndarray = ()) -> JointState:
    """A JointState used as a stamped named-channel array."""
    m = JointState()
    m.header.stamp = to_time(ns)
    m.header.frame_id = frame
    m.name = list(names)
    m.position = [float(v) for v in position]
    m.velocity = [float(v) for v in velocity]
    m.effort = [float(v) for v in effort]
    return m


def wrench(ns: int, frame: str, f6: np.ndarray) -> WrenchStamped:
    """WrenchStamped from ``(Fx, Fy, Fz, Mx, My, Mz)``."""
    m = WrenchStamped()
    m.header.stamp = to_time(ns)
    m.header.frame_id = frame
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(v) for v in f6[:3])
    m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z = (float(v) for v in f6[3:])
    return m


def channel_values(msg: JointState, names: Sequence[str], topic: str) -> np.ndarray:
    """The JointState ``position`` values of ``names`` (matched by name); raises ValueError naming what is wrong."""
    idx = {n: i for i, n in enumerate(msg.name)}
    if len(msg.position) != len(msg.name):
        raise ValueError(f"{topic}: {len(msg.name)} names but {len(msg.position)} positions")
    missing = [n for n in names if n not in idx]
    if missing:
        raise ValueError(f"{topic}: missing channel(s) {', '.join(missing)}")
    return np.array([msg.position[idx[n]] for n in names], dtype=np.float64)


JUMP_BACK_NS = 500_000_000
"""A message this much (ns) or more before the last sample's stamp starts a new stream (:class:`StampSync`'s default;
the processing nodes' parameter ``new_stream_jump_s``)."""
SKEW_MAX_NS = 400_000
"""Two topics' messages this close in stamp (ns; under half a 1080 Hz sample period) but not equal are one sample
stamped twice, by two clocks or two reads (:class:`StampSync`'s ``skew``): the contract wants one stamp."""


@dataclass
class StampSync:
    """Pairs the messages of several topics by header stamp, in stamp order.

    ``put(i, ns, payload)`` returns the complete samples now ready (oldest first) as
    ``(ns, [payload_0, ...])``. A sample still incomplete when a later one completes is *lost*
    (one of its messages never came): it is counted in ``lost`` and its stamp kept in ``lost_stamps``
    (last few). A message at or before the last emitted stamp is *stale* (repeated or out of order: counted in
    ``stale``, the latest in ``stale_stamp``), unless it is ``jump_back_ns`` or more before it: then the stamps
    went back, as when a bag is played again or a rig's clock restarts, and a new stream begins (``restarts``
    counts them, ``jumped_from`` is the last stamp before; the old stream's incomplete samples count as lost).
    A new sample's message that lands within :data:`SKEW_MAX_NS` of the previous new sample's, which came on
    another input and is still incomplete, sets ``skew`` to ``(input, other input, ns offset, stamp)``: the
    topics are stamped apart and can never pair.
    """

    n_inputs: int
    max_pending: int = 20000
    jump_back_ns: int = JUMP_BACK_NS
    pending: dict[int, list[Any]] = field(default_factory=dict)
    last_emitted: int = -1
    lost: int = 0
    stale: int = 0
    stale_stamp: int = -1
    restarts: int = 0
    jumped_from: int = -1
    skew: tuple[int, int, int, int] | None = None
    lost_stamps: list[int] = field(default_factory=list)
    _newest: tuple[int, int] = (-1, -1)  # (stamp, input) of the message that opened the newest pending sample

    def put(self, i: int, ns: int, payload: Any) -> list[tuple[int, list[Any]]]:
        if ns <= self.last_emitted:
            if self.last_emitted - ns < self.jump_back_ns:
                self.stale += 1
                self.stale_stamp = ns
                return []
            self.restarts += 1
            self.jumped_from = self.last_emitted
            for s in list(self.pending):
                self._drop(s)
            self.last_emitted = -1
        slot = self.pending.get(ns)
        if slot is None:
            slot = self.pending[ns] = [None] * self.n_inputs
            prev_ns, prev_i = self._newest
            if prev_i not in (-1, i) and 0 < abs(ns - prev_ns) < SKEW_MAX_NS and prev_ns in self.pending:
                self.skew = (i, prev_i, ns - prev_ns, ns)
            self._newest = (ns, i)
        slot[i] = payload
        if any(p is None for p in slot):
            if len(self.pending) > self.max_pending:
                self._drop(min(self.pending))
            return []
        ready = []
        for s in sorted(k for k in self.pending if k <= ns):
            vals = self.pending[s]
            if s == ns or all(p is not None for p in vals):
                del self.pending[s]
                ready.append((s, vals))
            else:
                self._drop(s)
        if ready:
            self.last_emitted = ready[-1][0]
        return ready

    def _drop(self, s: int) -> None:
        del self.pending[s]
        self.lost += 1
        self.lost_stamps = [*self.lost_stamps[-9:], s]

    def reset(self) -> None:
        self.pending.clear()
        self.last_emitted = -1
        self._newest = (-1, -1)


def data_qos(depth: int = QUEUE_DEPTH) -> QoSProfile:
    """The data-topic QoS with another queue depth (node parameter ``queue_depth``)."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      durability=DurabilityPolicy.VOLATILE)


def declare_queue_depth(node: Node) -> QoSProfile:
    """Declare ``queue_depth`` (samples kept per input topic) and return the data QoS for it."""
    from rcl_interfaces.msg import IntegerRange, ParameterDescriptor

    node.declare_parameter("queue_depth", QUEUE_DEPTH, ParameterDescriptor(
        description="reliable keep-last queue depth of every data topic (samples); the bag replayer's "
        "flow-control window must stay below it", read_only=True,
        integer_range=[IntegerRange(from_value=1, to_value=100_000)]))
    return data_qos(int(node.get_parameter("queue_depth").value))


PROBLEM_REPEAT_S = 1.0
"""A problem of a kind already reported (the same text but for its numbers: stamps, values) less than this long ago
(s) is counted, not logged nor published again; the count follows in one line once this long has passed. A rig
channel in the wrong unit makes a node reject every sample: 1080 error lines and diagnostics a second before."""
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def problem_kind(message: str) -> str:
    """``message`` with its numbers replaced by ``#``: problems of one kind (e.g. every sample rejected for the same
    reason) share it."""
    return _NUMBER.sub("#", message)


NOTE_S = 5.0
"""How long a note (:meth:`Health.note`, e.g. a start) stays in a node's once-a-second statuses."""
MISSING_TOPIC_GRACE_S = 10.0
"""How long after its start a node waits for a publisher of an input topic before it reports the topic missing: the
suite's nodes and the replayer (or the rig's driver) start in any order, each in a few seconds."""


class Health:
    """Counters a node publishes on ``/diagnostics`` about once a second, plus immediate problems.

    Repeats of a problem within :data:`PROBLEM_REPEAT_S` are counted and then reported in one line ("N more like
    the last reported, the latest: ..."), so a fault that hits every sample does not flood the log and
    ``/diagnostics``; the counters (e.g. ``samples_rejected``) count every one.

    :meth:`watch_inputs` also checks the ROS graph every few seconds: an input topic with no
    publisher (from :data:`MISSING_TOPIC_GRACE_S` after the start), or published with another message type, is
    reported by name, at once and then in every
    once-a-second status while it lasts (a consumer that subscribes late, or missed the one message, still
    learns of it), followed by the last other problem. A topic whose publisher leaves after it was seen (a replay's
    end: ``bag_replay`` exits before the suite stops the nodes) is no problem: it is said once in the log, at INFO.
    """

    def __init__(self, node: Node, name: str) -> None:
        self.node = node
        self.name = name
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", DIAG_QOS)
        self.counters: dict[str, int] = {}
        self.info: dict[str, str] = {}  # fixed facts published with the counters (e.g. the node's design)
        self.last_problem = ""
        self.last_note = ""
        self.level = OK
        self._inputs: dict[str, str] = {}
        self._input_problems: dict[str, tuple[str, int]] = {}  # input topic -> its problem now, its level
        self._note_until = 0.0  # the last note is in the statuses until then (monotonic s)
        self._t_start = time.monotonic()
        self._had_publisher: set[str] = set()  # input topics seen on the graph with a publisher
        self._publisher_left: set[str] = set()  # ... whose publisher has left (said once, at INFO)
        self._reported: dict[str, float] = {}  # problem kind -> when last logged and published (monotonic s)
        self._held: dict[str, tuple[int, str, int]] = {}  # problem kind -> (repeats not reported, the last, level)
        node.create_timer(1.0, self._tick)

    def watch_inputs(self, topics: dict[str, str], period_s: float = 2.0) -> None:
        """Watch input topics: ``{topic: 'pkg/msg/Type'}``."""
        self._inputs.update(topics)
        self.node.create_timer(period_s, self._check_graph)

    def _check_graph(self) -> None:
        for topic, want in self._inputs.items():
            pubs = self.node.get_publishers_info_by_topic(topic)
            types = sorted({i.topic_type for i in pubs})
            wrong = [t for t in types if t != want]
            # a best-effort publisher never matches this node's reliable subscription (DDS: incompatible QoS), so
            # none of its messages arrives, while the graph shows a publisher of the right type
            unreliable = sorted({i.node_name or "?" for i in pubs
                                 if i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT})
            key = ""
            level = ERROR
            if wrong:
                key = f"{topic}: published with type {', '.join(wrong)}, but this node expects {want}"
            elif unreliable:
                key = (f"{topic}: published best-effort (by {', '.join(unreliable)}), but this node subscribes "
                       "reliable, the lossless replay's QoS: none of its messages arrives (DDS: incompatible QoS); "
                       "publish it RELIABLE (e.g. rclpy QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE) "
                       "instead of qos_profile_sensor_data)")
            elif not types:
                # seen published, or samples came in (each needs every input topic): the end of a replay
                # (bag_replay exits), or the rig stopped
                if topic in self._had_publisher or self.counters.get("samples_in", 0) > 0:
                    self._input_problems.pop(topic, None)
                    if topic not in self._publisher_left:
                        self._publisher_left.add(topic)
                        self.node.get_logger().info(f"{topic}: its publisher has left (the end of the stream?)")
                    continue
                since = time.monotonic() - self._t_start
                if since < MISSING_TOPIC_GRACE_S:  # the suite's nodes and its replayer come up in any order
                    continue
                key, level = f"{topic}: no publisher (missing topic; none in the {MISSING_TOPIC_GRACE_S:g} s " \
                    "since this node started)", WARN
            else:
                self._had_publisher.add(topic)
                self._publisher_left.discard(topic)
            if key and self._input_problems.get(topic, ("", OK))[0] != key:
                # a condition, not an event: said when it starts, in the statuses while it lasts (at its level),
                # and gone from them when it ends (it does not stay as the last problem, nor raise the node's level)
                self._input_problems[topic] = (key, level)
                self.count("input_topic_problems")
                self.node.get_logger().warning(key) if level == WARN else self.node.get_logger().error(key)
                self.publish(key, level)
            elif not key and self._input_problems.pop(topic, None) is not None:
                self.node.get_logger().info(f"{topic}: now published as this node expects")

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def note(self, message: str) -> None:
        """Say something that is not a problem, e.g. a start (logged at INFO, published at level OK now and then for
        :data:`NOTE_S` in the once-a-second statuses while no problem is: a consumer that matched late still learns
        it, e.g. that a restarted node starts from rest)."""
        self.last_note = message
        self._note_until = time.monotonic() + NOTE_S
        self.node.get_logger().info(message)
        self.publish(message, OK)

    def problem(self, message: str, level: int = WARN) -> None:
        """Report a problem now (logged and published), e.g. bad data on a topic; a repeat of its kind within
        :data:`PROBLEM_REPEAT_S` is held and counted (:meth:`_tick` reports the count)."""
        self.last_problem = message
        self.level = max(self.level, level)
        self.count("problems")
        kind = problem_kind(message)
        now = time.monotonic()
        if now - self._reported.get(kind, -math.inf) < PROBLEM_REPEAT_S:
            n, _, lv = self._held.get(kind, (0, "", level))
            self._held[kind] = (n + 1, message, max(lv, level))
            return
        self._report(kind, message, level, now)

    def _report(self, kind: str, message: str, level: int, now: float) -> None:
        if len(self._reported) > 1000:  # many kinds (numbers in words?): forget the old ones
            self._reported.clear()
        self._reported[kind] = now
        self.node.get_logger().warning(message) if level == WARN else self.node.get_logger().error(message)
        self.publish(message, level)

    def _tick(self) -> None:
        """Once a second: the held repeats reported (one line per kind), then the status."""
        now = time.monotonic()
        for kind, (n, last, level) in list(self._held.items()):
            if now - self._reported.get(kind, -math.inf) >= PROBLEM_REPEAT_S:
                del self._held[kind]
                self._report(kind, f"{n} more like the last reported, the latest: {last}", level, now)
        self.publish()

    def publish(self, message: str | None = None, level: int | None = None) -> None:
        st = DiagnosticStatus()
        st.name = f"orbiter/{self.name}"
        st.hardware_id = "orbiter_ros"
        st.level = max([self.level, *(lv for _, lv in self._input_problems.values())]) if level is None else level
        if message is None:
            now = [k for k, _ in self._input_problems.values()]
            if self.last_problem and self.last_problem not in now:
                now.append(self.last_problem)
            note = self.last_note if time.monotonic() < self._note_until else ""
            message = "; ".join(now) or note or "ok"
        st.message = message
        st.values = [KeyValue(key=k, value=str(v))
                     for k, v in sorted({**self.counters, **self.info, **self.endpoints()}.items())]
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [st]
        publish_unless_stopped(self.pub, arr)

    def endpoints(self) -> dict[str, str]:
        """The node's data topics, for ``bag_replay``'s look before sample 0 at every link of the suite:
        ``inputs_matched``, each topic it subscribes to with the publishers matched to its subscription now;
        ``outputs_matched``, each topic it publishes with the subscriptions matched to it now
        (``/orbiter/loads=2,...``). A link not matched at both ends yet loses its first messages without a trace
        (volatile topics); the graph alone does not show it: each end of a link is matched on its own."""
        subs = sorted((s.topic_name, s.get_publisher_count()) for s in self.node.subscriptions
                      if s.topic_name not in NOT_DATA_TOPICS)
        pubs = sorted((q.topic_name, q.get_subscription_count()) for q in self.node.publishers
                      if q.topic_name not in NOT_DATA_TOPICS)
        return {"inputs_matched": ",".join(f"{t}={n}" for t, n in subs),
                "outputs_matched": ",".join(f"{t}={n}" for t, n in pubs)}


NOT_DATA_TOPICS = frozenset({"/diagnostics", "/rosout", "/parameter_events", "/clock"})
"""Topics of a node that carry no samples (left out of :meth:`Health.endpoints`)."""


def _stat_cpu_s(path: str, tick: float) -> tuple[str, float]:
    with open(path) as fh:
        stat = fh.read()
    f = stat[stat.rindex(")") + 2:].split()
    return stat[stat.index("(") + 1:stat.rindex(")")], (int(f[11]) + int(f[12])) / tick  # comm; utime + stime


def thread_cpu_s() -> dict[str, tuple[str, float]]:
    """CPU time (user + sys, s) of this process so far: ``{tid: (thread name, s)}`` and ``{"total": ...}``.

    From Linux ``/proc/self/task``: ``python`` is the main (executor) thread (and threads started
    from C++ that keep its name), the others are Fast DDS's (``dds.*``: receive, event, flow
    controller) and numba's. ``"total"`` (``/proc/self/stat``) includes threads that ended. Empty off Linux.
    """
    import os

    out: dict[str, tuple[str, float]] = {}
    tick = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0
    try:
        out["total"] = _stat_cpu_s("/proc/self/stat", tick)
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            out[tid] = _stat_cpu_s(f"/proc/self/task/{tid}/stat", tick)
        except OSError:
            continue
    return out


class CpuMeter:
    """Per-sample CPU of a node between its first and its last sample, per thread, plus message counts.

    ``start()`` at the first sample; :meth:`report` returns ``{"samples", "cpu_us_per_sample"`` (the
    whole process), ``"threads_us_per_sample"`` (by thread name), ``"takes_per_sample",
    "publishes_per_sample"}`` (messages taken and published by this node's code). Resolution: the
    kernel's clock tick (10 ms), i.e. ~5 us per sample over 2000 samples.
    """

    def __init__(self) -> None:
        self.t0: dict[str, tuple[str, float]] | None = None
        self.samples = 0
        self.takes = 0
        self.publishes = 0

    def start(self) -> None:
        if self.t0 is None:
            self.t0 = thread_cpu_s()

    def report(self) -> dict[str, object]:
        if self.t0 is None or self.samples == 0:
            return {"samples": 0}
        now = thread_cpu_s()
        k = 1e6 / self.samples
        per: dict[str, float] = {}
        for tid, (name, s) in now.items():
            if tid != "total":
                per[name] = per.get(name, 0.0) + (s - self.t0.get(tid, (name, 0.0))[1]) * k
        total = (now.get("total", ("", 0.0))[1] - self.t0.get("total", ("", 0.0))[1]) * k
        return {"samples": self.samples, "cpu_us_per_sample": round(total, 1),
                "threads_us_per_sample": {n: round(v, 1) for n, v in sorted(per.items(), key=lambda kv: -kv[1])
                                          if v > 0},
                "takes_per_sample": round(self.takes / self.samples, 2),
                "publishes_per_sample": round(self.publishes / self.samples, 2)}


STATS_PREFIX = "orbiter-stats: "
"""Log-line prefix of a node's :class:`CpuMeter` report (one JSON object) when it stops."""


def publish_unless_stopped(pub: Any, msg: Any) -> None:
    """``pub.publish(msg)``, except that once the context is shut down (SIGINT or SIGTERM: rclpy's handler shuts it
    down while a callback may still run) the message is dropped: the node is stopping. Before, a Ctrl-C mid-replay
    sometimes ended the monitor with ``[FATAL] Exception in 'subscriptions' callback: Failed to publish: publisher's
    context is invalid`` and a traceback (2 of 7 tries)."""
    try:
        pub.publish(msg)
    except Exception:  # rclpy's RCLError ("publisher's context is invalid")
        if rclpy.ok():  # the nodes' (default) context
            raise


def spin(node: Node, stop: Callable[[], bool] | None = None) -> None:
    """Spin a node with the EventsExecutor (the fastest here: ~20k msgs/s) until shutdown or ``stop()``."""
    from rclpy.experimental import EventsExecutor

    ex = EventsExecutor()
    ex.add_node(node)
    try:
        spin_until_shutdown(ex, stop)
    finally:
        ex.shutdown()


def spin_until_shutdown(ex: Any, stop: Callable[[], bool] | None = None) -> None:
    """Spin executor ``ex`` until SIGINT, SIGTERM (rclpy shuts the context down) or ``stop()``. A SIGTERM that
    lands while the executor builds its wait set comes out as an ``RCLError`` ("the given context is not valid")
    rather than ``ExternalShutdownException`` (seen once in a local run of the node tests): with the context shut
    down, that is the shutdown too, not a crash."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        while rclpy.ok() and not (stop and stop()):
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
