"""What every orbiter processing node shares: the design parameter, synced raw inputs, ``main()``.

A processing node pairs its input topics by ``header.stamp`` (:class:`~orbiter_ros.nodes._ros.StampSync`),
handles each complete sample in :meth:`SampleNode.process_sample` and publishes what that returns.
Bad data in a sample (anything that raises an :class:`~orbiter_ros.errors.OrbiterError` or a
decoding error) is reported on ``/diagnostics`` with the sample's stamp and nothing is published
for it; samples that never complete are counted as lost.
"""

from __future__ import annotations

import os
import struct
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import QoSProfile

from orbiter_ros.adapters.bag import header_stamp_ns
from orbiter_ros.errors import OrbiterError
from orbiter_ros.model.design import Design, design_fingerprint, load_design
from orbiter_ros.nodes._codec import BlockWriter, split_block
from orbiter_ros.nodes._ros import (
    ERROR,
    JUMP_BACK_NS,
    STATS_PREFIX,
    WARN,
    CpuMeter,
    Health,
    StampSync,
    declare_queue_depth,
    publish_unless_stopped,
    spin,
)

BAD_SAMPLE_ERRORS = (OrbiterError, ValueError, KeyError, IndexError, struct.error)
BLOCK_HOLD_S = 5.0
"""A block topic that no subscriber has matched yet holds its samples up to this long (s) instead of publishing
them to no one: DDS discovery is pairwise, so the bag replayer seeing every node of the suite does not mean that
ingest and dynamics (or dynamics and monitor) have matched each other; their first blocks would be lost (the likely
cause of the one CI run in which the first 200 samples of a replay were declared lost after the stall timeout)."""


def declare_design(node: Node) -> Design:
    """Declare ``design_file`` (YAML; empty = the bundled reference design) and load it."""
    node.declare_parameter("design_file", "", ParameterDescriptor(
        description="compressor design YAML (SI units); empty = bundled config/reference_compressor.yaml",
        read_only=True))
    path = str(node.get_parameter("design_file").value)
    return load_design(path or None)


class RunClock:
    """Run time (s) since the first sample this node has seen (the physics' time origin)."""

    def __init__(self) -> None:
        self.t0_ns: int | None = None

    def t_s(self, ns: int) -> float:
        if self.t0_ns is None:
            self.t0_ns = ns
        return float(ns - self.t0_ns) * 1e-9

    def reset(self) -> None:
        self.t0_ns = None


class SampleNode(Node):
    """A node that processes one rig sample at a time from several stamp-paired input topics."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.design = declare_design(self)
        self.qos: QoSProfile = declare_queue_depth(self)
        self.health = Health(self, name)
        self.health.info.update({"design": self.design.name, "design_fingerprint": design_fingerprint(self.design),
                                 "design_file": str(self.get_parameter("design_file").value)})
        self.clock = RunClock()
        self.declare_parameter("new_stream_jump_s", JUMP_BACK_NS * 1e-9, ParameterDescriptor(
            description="stamps that go back by at least this much (s) start a new stream (a bag played again, a "
            "rig's clock restarted): the node finishes the samples before and starts over; messages less far back "
            "are stale (repeated or out of order) and rejected", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=1e-3, to_value=86400.0)]))
        self.jump_back_ns = round(float(self.get_parameter("new_stream_jump_s").value) * 1e9)
        self.sync = StampSync(1, jump_back_ns=self.jump_back_ns)
        self._input_names = ""
        self._inputs: list[str] = []
        self.meter = CpuMeter()
        self.block: BlockWriter | None = None
        self.block_pub: Any = None
        self.block_samples = 1
        self.batch_inputs = False
        self._held_since: float | None = None  # the block is held (no matched subscriber) since (monotonic s)
        self._pending: list[tuple[int, list[Any]]] = []

    @classmethod
    def preload(cls) -> None:
        """Before the start gate (:func:`init_ros`, the suite's ``ORBITER_START_GATE``): load what this node's
        constructor would, with the bundled design, while the suite looks at its domain; the node's own design then
        finds its kernels loaded (numba's compiled code does not depend on the design's values)."""

    def warm_up(self, *warm_ups: Callable[[], None]) -> None:
        """Call each of ``warm_ups`` (e.g. a stage's ``warm_up``): the compiled kernels load before the first sample
        arrives. If numba has to compile them (the first run after an install or a code change: ~1.5 min), the
        log says so, kernel by kernel."""
        from orbiter_ros.kernels import compile_notice  # numba (~0.4 s of imports): not for bag_replay

        with compile_notice(self.get_logger().info):
            for f in warm_ups:
                f()

    def subscribe_inputs(self, inputs: Sequence[tuple[Any, ...]]) -> None:
        """Subscribe (raw CDR) to ``[(msg_class, topic, 'pkg/msg/Type'[, callback]), ...]``, paired by stamp.

        Without a callback, input ``i``'s messages are its parts of the samples (by ``header.stamp``);
        a callback of its own (a block of samples) calls :meth:`put` for each sample it carries.
        """
        self.sync = StampSync(len(inputs), jump_back_ns=self.jump_back_ns)
        self._inputs = [str(spec[1]) for spec in inputs]
        self._input_names = ", ".join(self._inputs)
        for i, spec in enumerate(inputs):
            cb = spec[3] if len(spec) > 3 else self._make_cb(i)
            self.create_subscription(spec[0], spec[1], cb, self.qos, raw=True)
        self.health.watch_inputs({str(spec[1]): str(spec[2]) for spec in inputs})

    def _make_cb(self, i: int) -> Callable[[Any], None]:
        def cb(raw: Any) -> None:  # raw=True subscriptions deliver the serialised bytes
            self.meter.takes += 1
            self.put(i, header_stamp_ns(raw), raw)
        return cb

    def put(self, i: int, ns: int, payload: Any) -> None:
        """Input ``i``'s part of the sample at stamp ``ns``: handle every sample it completes."""
        self.put_many(i, ((ns, payload),))

    def put_many(self, i: int, parts: Iterable[tuple[int, Any]]) -> None:
        """Input ``i``'s parts of several samples ``(ns, payload)`` (a block): the samples they complete
        go to :meth:`process_batch` together. Stamps that go back (:class:`StampSync`: a bag played again, a rig's
        clock restarted) end the stream: the samples before are processed, then :meth:`restart_stream`."""
        lost, stale = self.sync.lost, self.sync.stale
        ready: list[tuple[int, list[Any]]] = []
        for ns, payload in parts:
            restarts = self.sync.restarts
            got = self.sync.put(i, ns, payload)
            if self.sync.restarts != restarts:
                self._dispatch(ready)
                ready = []
                self.flush_pending()
                self.restart_stream(self.sync.jumped_from, ns)
            ready += got
        self._dispatch(ready)
        if self.sync.lost > lost:
            self.health.count("samples_lost", self.sync.lost - lost)
            self.health.problem(f"{self.sync.lost} sample(s) lost so far: a message of {self._input_names} "
                                f"never came (last at stamp {self.sync.lost_stamps[-1]})")
        if self.sync.skew is not None:
            self._report_skew(*self.sync.skew)
            self.sync.skew = None
        if self.sync.stale > stale:  # rejected samples too (bag_replay's stop_on_rejected stops on them)
            self.health.count("messages_stale", self.sync.stale - stale)
            self.health.count("samples_rejected", self.sync.stale - stale)
            self.health.problem(f"{self.sync.stale} message(s) of {self._input_names} ignored so far: at or before "
                                f"the last sample's stamp (repeated or out of order, or a stream played again less "
                                f"than {self.jump_back_ns * 1e-9:g} s back, the parameter new_stream_jump_s; the "
                                f"latest at stamp {self.sync.stale_stamp})")

    def _report_skew(self, i: int, j: int, offset_ns: int, ns: int) -> None:
        """Input ``i``'s message at ``ns`` is ``offset_ns`` from input ``j``'s of the same sample: they never pair.
        Counted as a rejected sample (``bag_replay`` stops on it, ``stop_on_rejected``)."""
        a, b = (self._inputs[k] if k < len(self._inputs) else f"input {k}" for k in (i, j))
        self.health.count("samples_rejected")
        self.health.problem(f"sample at stamp {ns} rejected: {a} is stamped {offset_ns * 1e-3:+.1f} us from {b} "
                            f"(stamp {ns} against {ns - offset_ns}): every topic of a sample must carry the same "
                            "header.stamp, the sample's acquisition time (the rig contract), or its messages cannot "
                            "be paired", ERROR)

    def _dispatch(self, ready: list[tuple[int, list[Any]]]) -> None:
        if self.batch_inputs:
            self._pending += ready
            if len(self._pending) >= self.block_samples:
                self.flush_pending()
        elif len(ready) == 1:
            self._handle(*ready[0])
        elif ready:
            self._handle_batch(ready)

    def restart_stream(self, last_ns: int, ns: int) -> None:
        """The stamps went back from ``last_ns`` to ``ns`` (ns): a new stream. The node starts over (its run clock;
        nodes with state reset it too: :meth:`reset_stream`) and says so."""
        self.flush_block()
        self.reset_stream()
        self.clock.reset()
        self.health.count("stream_restarts")
        self.health.problem(f"the stamps went back by {(last_ns - ns) * 1e-9:.3f} s (stamp {ns} after {last_ns}): "
                            f"a new stream (a bag played again, or the rig's clock restarted); {self.restart_note}",
                            WARN)

    restart_note = "starting over"
    """What :meth:`restart_stream` says the node does."""

    def reset_stream(self) -> None:
        """Forget the stream so far (a node with state overrides this)."""

    def enable_blocks(self, topic: str, batch_inputs: bool = False) -> None:
        """Also publish every sample's records in blocks on the hidden ``topic`` (see ``_codec.BlockWriter``).

        A block goes out when it holds ``block_samples`` samples, or at the next ``block_period_ms`` tick.
        ``batch_inputs``: complete samples from per-sample topics wait too (up to ``block_samples`` or the
        next tick) and go to :meth:`process_batch` together (one stage call for several samples).
        """
        from rcl_interfaces.msg import IntegerRange
        from std_msgs.msg import UInt8MultiArray

        self.declare_parameter("block_samples", 20, ParameterDescriptor(
            description=f"samples per message on {topic} (internal: one wake-up per block, not per message)",
            read_only=True, integer_range=[IntegerRange(from_value=1, to_value=1000)]))
        self.declare_parameter("block_period_ms", 5, ParameterDescriptor(
            description=f"a partly filled block on {topic} goes out after at most this long (ms)", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=1000)]))
        self.block_samples = int(self.get_parameter("block_samples").value)
        self.block = BlockWriter()
        self.block_pub = self.create_publisher(UInt8MultiArray, topic, self.qos)
        self.batch_inputs = batch_inputs
        self.create_timer(int(self.get_parameter("block_period_ms").value) * 1e-3, self._tick)

    def _tick(self) -> None:
        self.flush_pending()
        self.flush_block()

    def flush_pending(self) -> None:
        """Process the complete samples waiting for a batch."""
        ready, self._pending = self._pending, []
        if len(ready) == 1:
            self._handle(*ready[0])
        elif ready:
            self._handle_batch(ready)

    def sample_done(self) -> None:
        """A sample's records are in the block: send the block when it is full."""
        b = self.block
        assert b is not None, "enable_blocks() first"
        b.samples += 1
        if b.samples >= self.block_samples:
            self.flush_block()

    def flush_block(self) -> None:
        """Publish the block, unless no subscriber has matched its topic yet (then it is held, up to
        :data:`BLOCK_HOLD_S`, and goes out at a later flush: the timer's or the next full block's)."""
        if self.block is None or not self.block.samples:
            return
        if self.block_pub.get_subscription_count() == 0:
            now = time.monotonic()
            if self._held_since is None:
                self._held_since = now
                self.health.count("block_holds")
                if self.health.counters["block_holds"] == 1:  # said once (a block topic nobody reads: every hold)
                    self.health.problem(f"no subscriber on {self.block_pub.topic_name} yet: holding its samples "
                                        f"(up to {BLOCK_HOLD_S:g} s at a time)", WARN)
            if now - self._held_since < BLOCK_HOLD_S:
                return
        self._held_since = None
        self.emit(self.block_pub, self.block.take())

    def _handle_batch(self, samples: list[tuple[int, list[Any]]]) -> None:
        """Several complete samples in one go; any bad one: each sample on its own (stages check first)."""
        if self.meter.samples == 0:
            self.meter.start()
        try:
            self.process_batch(samples)
        except BAD_SAMPLE_ERRORS:
            for ns, raws in samples:
                self._handle(ns, raws)
            return
        n = len(samples)
        self.meter.samples += n
        self.health.count("samples_in", n)
        self.health.count("samples_out", n)

    def process_batch(self, samples: list[tuple[int, list[Any]]]) -> None:
        """Process several samples at once (default: one at a time); raise before publishing anything
        on bad data, so that the caller can redo them one by one."""
        raise ValueError("no batch path")

    def _handle(self, ns: int, raws: list[bytes]) -> None:
        if self.meter.samples == 0:
            self.meter.start()
        self.meter.samples += 1
        self.health.count("samples_in")
        try:
            self.process_sample(ns, raws)
        except BAD_SAMPLE_ERRORS as e:
            self.health.count("samples_rejected")
            self.health.problem(f"sample at stamp {ns} rejected: {e}", ERROR)
            return
        self.health.count("samples_out")

    def process_sample(self, ns: int, raws: list[bytes]) -> None:
        """Decode, compute and publish one complete sample (raise on bad data: nothing is published);
        default: :meth:`process_batch` of that one sample."""
        self.process_batch([(ns, raws)])

    def take_block(self, raw: bytes, topic: str, last: int, needs: tuple[int, ...],
                   stamp: Callable[[bytes], int]) -> None:
        """A block on ``topic``: its samples (:func:`~orbiter_ros.nodes._codec.split_block`) become input 0;
        a malformed block is a diagnostic naming the topic, nothing else."""
        self.meter.takes += 1
        try:
            parts = split_block(raw, last, needs, stamp)
        except ValueError as e:
            self.health.problem(f"{topic}: {e}", ERROR)
            return
        self.put_many(0, parts)

    def emit(self, pub: Any, raw: bytes) -> None:
        """Publish serialised bytes on ``pub`` (counted for the CPU report)."""
        self.meter.publishes += 1
        publish_unless_stopped(pub, raw)

    def close(self) -> None:
        """Release what the node holds (files, viewers) before it is destroyed."""

    def print_stats(self) -> None:
        """Print the CPU report (``orbiter-stats: {json}``) on stdout, for the suite's summary."""
        import json

        print(STATS_PREFIX + json.dumps({"node": self.get_name(), **self.meter.report()}), flush=True)


def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths in the ``--ros-args`` sections of a command line (a section ends at ``--``)."""
    files: list[str] = []
    inside = False
    it = iter(argv)
    for a in it:
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a == "--params-file":
            files.append(next(it, ""))
    return files


def params_file_error(path: str) -> str | None:
    """Why ``path`` is not a ROS 2 parameter file, in one line (None if it is one): not there or unreadable, a YAML
    error with its line and column, or not a mapping of node names with ``ros__parameters`` under them. rcl would
    say the first two with its own log line first, and take the last silently."""
    import yaml

    from orbiter_ros.errors import not_text, yaml_error_text

    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return f"--params-file {path}: no such file"
    except UnicodeDecodeError as e:
        return f"--params-file {path}: {not_text(e)}"
    except OSError as e:
        return f"--params-file {path}: {e.strerror or e}"
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        return f"--params-file {path}: {yaml_error_text(e)}"

    def has_params(d: Any) -> bool:
        return isinstance(d, dict) and any(k == "ros__parameters" or has_params(v) for k, v in d.items())

    if not has_params(doc):
        return (f"--params-file {path}: not a parameter file (expected node names, each with its parameters under "
                "'ros__parameters', e.g. 'dynamics: {ros__parameters: {queue_depth: 64}}')")
    return None


HELP_MODULES = {"pressure_ingest": ("pressure_ingest",), "dynamics": ("dynamics",), "monitor": ("monitor",),
                "bag_replay": ("bag_replay",), "orbiter_nodes": ("composed", "pressure_ingest", "dynamics", "monitor")}
"""Per console script: the modules whose docstrings its ``--help`` shows (the first's in full), whose parameter blocks
of ``config/nodes.yaml`` it lists (those that are nodes)."""


def params_block(node: str) -> str:
    """The block of ``node`` in the bundled ``config/nodes.yaml`` (its parameters, defaults and comments), or ''."""
    from orbiter_ros.model.design import config_path

    try:
        lines = config_path("nodes.yaml").read_text(encoding="utf-8").splitlines()
    except (OSError, OrbiterError):
        return ""
    start = next((i for i, ln in enumerate(lines) if ln == f"{node}:"), None)
    if start is None:
        return ""
    end = next((i for i in range(start + 1, len(lines)) if lines[i] and not lines[i][0].isspace()), len(lines))
    return "\n".join(ln for ln in lines[start:end] if ln.strip())


def node_help(name: str) -> str:
    """What ``NAME --help`` prints: the node's docstring, how to set its parameters, and its ``config/nodes.yaml``
    block (every declared parameter with its default and a comment)."""
    import importlib

    mods = HELP_MODULES.get(name, (name,))
    doc = (importlib.import_module(f"orbiter_ros.nodes.{mods[0]}").__doc__ or "").strip()
    blocks = [b for b in (params_block(m) for m in mods) if b]
    return (f"usage: {name} [--ros-args [-p NAME:=VALUE ...] [--params-file config/nodes.yaml] [-r OLD:=NEW ...]]\n\n"
            f"{doc}\n\nParameters (SI units; the defaults of config/nodes.yaml, which orbiter suite passes to every "
            "node it starts):\n\n" + "\n\n".join(blocks)
            + "\n\nThe ROS domain is ROS_DOMAIN_ID (default 0). " + (
                "It ends at the bag's end with its summary (JSON, messages_lost among it) on stdout and exit 0; 2 on "
                "an error (one line on stderr); 130 / 143 on SIGINT / SIGTERM." if name == "bag_replay" else
                "Stop with Ctrl-C or SIGTERM: the node prints its CPU report (orbiter-stats) and exits 0.")
            + " Started by orbiter suite (ORBITER_START_GATE set to the suite's process id; inherited by anything "
            "else, it is ignored), it waits for a line 'go' on stdin before it joins the domain (the suite looks at "
            "the domain meanwhile); stdin's end without one: exit 0.\n")


def at_start_gate(preload: Callable[[], None] | None) -> int | None:
    """With ``ORBITER_START_GATE`` set to its parent's process id (by ``orbiter suite``; any other value, as when
    exported in a shell, is ignored): ``preload``, then wait for the suite's go (a line
    ``go`` on stdin) before joining the ROS domain, so that the node's start-up overlaps the suite's look at the
    domain (:class:`~orbiter_ros.suite.DomainProbe`) without the look seeing it. None: go on; or the exit code:
    0 when stdin ends without a go (the suite stopped: the domain is another run's, or an error), 130 on SIGINT.
    A compile in ``preload`` (stale cache) is said on stderr, as :meth:`SampleNode.warm_up` says it in the log."""
    from orbiter_ros.suite import GATE_GO, START_GATE_ENV

    if os.environ.get(START_GATE_ENV) != str(os.getppid()):
        return None
    try:
        if preload is not None:
            from orbiter_ros.kernels import compile_notice

            with compile_notice(lambda text: print(text, file=sys.stderr, flush=True)):
                preload()
        line = sys.stdin.readline()
    except KeyboardInterrupt:
        return 130
    return None if line.strip() == GATE_GO else 0


def init_ros(name: str, argv: list[str] | None, preload: Callable[[], None] | None = None) -> int | None:
    """``rclpy.init`` with the node's command line; None, or the exit code: 0 after :func:`node_help` for ``-h`` or
    ``--help`` before ``--ros-args``; 2 after one line on stderr if rcl refuses it (a malformed ``--ros-args``), a
    ``--params-file`` is not a parameter file (:func:`params_file_error`, checked first so that rcl's own log line
    does not precede ours) or ``ROS_DOMAIN_ID`` is invalid (Fast DDS would exit without saying why). Before
    ``rclpy.init``: the suite's start gate (:func:`at_start_gate`, with ``preload``)."""
    from orbiter_ros.suite import domain_id_error

    args = argv if argv is not None else sys.argv
    own = args[1:args.index("--ros-args")] if "--ros-args" in args else args[1:]
    if "-h" in own or "--help" in own:
        print(node_help(name), end="")
        return 0
    err = domain_id_error(os.environ.get("ROS_DOMAIN_ID"))
    if err is not None:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2
    for f in params_files(args):
        if (err := params_file_error(f)) is not None:
            print(f"{name}: error: {err}", file=sys.stderr)
            return 2
    if (rc := at_start_gate(preload)) is not None:
        return rc
    try:
        rclpy.init(args=args)
    except RuntimeError as e:  # rclpy's RCLError: "failed to initialize rcl: ..., at /project/src/...c:841, ..."
        text = " ".join(str(e).split(", at /")[0].split())
        print(f"{name}: error: {text}", file=sys.stderr)
        return 2
    return None


STARTUP_ERRORS = (OrbiterError, ParameterException)
"""What a node's constructor raises for a bad design or parameter (a value outside its descriptor's range, or of
the wrong type): :func:`refuse_to_start` says it in one line."""


def refuse_to_start(name: str, e: Exception) -> int:
    """One line on stderr saying why node ``name`` did not start (one of :data:`STARTUP_ERRORS`), shut rclpy down;
    returns the exit code, 2."""
    print(f"{name}: error: {'bad parameter: ' if isinstance(e, ParameterException) else ''}{e}", file=sys.stderr)
    if rclpy.ok():
        rclpy.shutdown()
    return 2


def warn_misspelt_parameters(node: Node, declared_elsewhere: Iterable[str] = ()) -> list[str]:
    """Warn of each parameter given to ``node`` (``-p``, a params file) that it does not declare but that is close
    to one it does (``use_probe`` for ``use_probes``): rclpy ignores it without a word, so the setting is lost.
    Given parameters far from every declared one are left alone: a params file's ``/**`` section and ``orbiter
    suite`` give every node the same ones; so are those ``declared_elsewhere`` (by another node of the same
    process: a ``-p`` reaches them all). Returns the warnings."""
    import difflib

    declared = set(node.list_parameters([], 0).names)
    out = []
    for given in sorted(set(getattr(node, "_parameter_overrides", {})) - declared - set(declared_elsewhere)):
        close = difflib.get_close_matches(given, sorted(declared), n=1, cutoff=0.8)
        if close:
            out.append(f"parameter '{given}' is not one of {node.get_name()}'s and is ignored: did you mean "
                       f"'{close[0]}'? ({node.get_name()} --help lists them)")
    for text in out:
        health = getattr(node, "health", None)
        if health is not None:
            health.problem(text, WARN)
        else:
            node.get_logger().warning(text)
    return out


def run_node(factory: Callable[[], Node], name: str, argv: list[str] | None = None) -> int:
    """``main()`` of a node: init (the start gate: a :class:`SampleNode`'s ``preload``), construct (a bad parameter or
    design: one line, exit 2), spin, clean up."""
    if (rc := init_ros(name, argv, getattr(factory, "preload", None))) is not None:
        return rc
    try:
        node = factory()
    except STARTUP_ERRORS as e:
        return refuse_to_start(name, e)
    except KeyboardInterrupt:  # stopped while starting (e.g. during the first numba compile)
        if rclpy.ok():
            rclpy.shutdown()
        return 130
    try:
        warn_misspelt_parameters(node)
        node.get_logger().info(f"{name} ready")
        spin(node)
    except KeyboardInterrupt:  # SIGINT at "ready" (in the logging call itself), or before spin's loop: a stop
        pass
    finally:
        if isinstance(node, SampleNode):
            node.close()
            node.print_stats()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
