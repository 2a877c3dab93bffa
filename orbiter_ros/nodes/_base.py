"""What every orbiter processing node shares: the design parameter, synced raw inputs, ``main()``.

A processing node pairs its input topics by ``header.stamp`` (:class:`~orbiter_ros.nodes._ros.StampSync`),
handles each complete sample in :meth:`SampleNode.process_sample` and publishes what that returns.
Bad data in a sample (anything that raises an :class:`~orbiter_ros.errors.OrbiterError` or a
decoding error) is reported on ``/diagnostics`` with the sample's stamp and nothing is published
for it; samples that never complete are counted as lost.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from orbiter_ros.errors import OrbiterError
from orbiter_ros.model.design import Design, load_design
from orbiter_ros.nodes._codec import stamp_of
from orbiter_ros.nodes._ros import ERROR, STATS_PREFIX, CpuMeter, Health, StampSync, declare_queue_depth, spin

BAD_SAMPLE_ERRORS = (OrbiterError, ValueError, KeyError, IndexError, struct.error)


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
        self.clock = RunClock()
        self.sync = StampSync(1)
        self._input_names = ""
        self.meter = CpuMeter()

    def subscribe_inputs(self, inputs: Sequence[tuple[type, str, str]]) -> None:
        """Subscribe (raw CDR) to ``[(msg_class, topic, 'pkg/msg/Type'), ...]``, paired by stamp."""
        self.sync = StampSync(len(inputs))
        self._input_names = ", ".join(t for _, t, _ in inputs)
        for i, (cls, topic, _) in enumerate(inputs):
            self.create_subscription(cls, topic, self._make_cb(i), self.qos, raw=True)
        self.health.watch_inputs({topic: ty for _, topic, ty in inputs})

    def _make_cb(self, i: int) -> Callable[[Any], None]:
        def cb(raw: Any) -> None:  # raw=True subscriptions deliver the serialised bytes
            self.meter.takes += 1
            lost = self.sync.lost
            for ns, raws in self.sync.put(i, stamp_of(raw), raw):
                self._handle(ns, raws)
            if self.sync.lost > lost:
                self.health.count("samples_lost", self.sync.lost - lost)
                self.health.problem(f"{self.sync.lost} sample(s) lost so far: a message of {self._input_names} "
                                    f"never came (last at stamp {self.sync.lost_stamps[-1]})")
        return cb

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
        """Decode, compute and publish one complete sample (raise on bad data: nothing is published)."""
        raise NotImplementedError

    def emit(self, pub: Any, raw: bytes) -> None:
        """Publish serialised bytes on ``pub`` (counted for the CPU report)."""
        self.meter.publishes += 1
        pub.publish(raw)

    def close(self) -> None:
        """Release what the node holds (files, viewers) before it is destroyed."""

    def print_stats(self) -> None:
        """Print the CPU report (``orbiter-stats: {json}``) on stdout, for the suite's summary."""
        import json

        print(STATS_PREFIX + json.dumps({"node": self.get_name(), **self.meter.report()}), flush=True)


def run_node(factory: Callable[[], Node], name: str, argv: list[str] | None = None) -> int:
    """``main()`` of a node: init, construct (a bad parameter or design: one line, exit 2), spin, clean up."""
    rclpy.init(args=argv if argv is not None else sys.argv)
    try:
        node = factory()
    except OrbiterError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    except KeyboardInterrupt:  # stopped while starting (e.g. during the first numba compile)
        if rclpy.ok():
            rclpy.shutdown()
        return 130
    node.get_logger().info(f"{name} ready")
    try:
        spin(node)
    finally:
        if isinstance(node, SampleNode):
            node.close()
            node.print_stats()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
