"""pressure_ingest: rig pressures + crank angle → the forcing ``F_z, M_x, M_y`` (+ in-plane terms).

Subscribes ``/rig/crank`` and ``/rig/pressures`` (or ``/rig/chamber_pressures`` with
``source: chambers``), pairs them by header stamp, and publishes ``/orbiter/loads``
(geometry_msgs/WrenchStamped about ``O_o``, frame ``orbiter``) stamped with the sample's time.
The physics is ``orbiter_ros.pipeline.IngestStage``; this node only moves messages.
"""

from __future__ import annotations

import struct
import sys
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from orbiter_ros import contract, outputs
from orbiter_ros.errors import OrbiterError
from orbiter_ros.nodes._base import RunClock, declare_design
from orbiter_ros.nodes._codec import ChannelPicker, JointStateDecoder, WrenchCodec, stamp_of
from orbiter_ros.nodes._ros import (
    ERROR,
    Health,
    StampSync,
    declare_queue_depth,
    spin,
)
from orbiter_ros.pipeline import IngestStage
from orbiter_ros.records import RigChunk


class PressureIngest(Node):
    """Pairs crank and pressure samples by stamp and publishes the loads of each sample."""

    def __init__(self) -> None:
        super().__init__("pressure_ingest")
        design = declare_design(self)
        self.declare_parameter("source", "transducers", ParameterDescriptor(
            description="pressure input: 'transducers' (/rig/pressures) or 'chambers' (/rig/chamber_pressures)",
            read_only=True))
        source = str(self.get_parameter("source").value)
        if source == "transducers":
            self.topic, names = contract.PRESSURES_TOPIC, contract.pressure_channels(design)
        elif source == "chambers":
            from orbiter_ros.model.geometry import geometry_of

            self.topic = contract.CHAMBER_PRESSURES_TOPIC
            names = contract.chamber_pressure_channels(geometry_of(design).names)
        else:
            raise OrbiterError(f"parameter 'source' must be 'transducers' or 'chambers', got {source!r}")
        self.stage = IngestStage(design, names, source, self.topic)
        self.stage.warm_up()  # load the compiled kernels before the first sample arrives
        self.health = Health(self, "pressure_ingest")
        self.clock = RunClock()
        self.sync = StampSync(2)
        qos = declare_queue_depth(self)
        self.pub = self.create_publisher(WrenchStamped, outputs.LOADS_TOPIC, qos)
        self.wrench = WrenchCodec(outputs.ORBITER_FRAME)
        self.dec = (JointStateDecoder(), JointStateDecoder())
        self.pick_p = ChannelPicker(self.stage.names, self.topic)
        self.create_subscription(JointState, contract.CRANK_TOPIC, lambda m: self._put(0, m), qos, raw=True)
        self.create_subscription(JointState, self.topic, lambda m: self._put(1, m), qos, raw=True)
        self.health.watch_inputs({contract.CRANK_TOPIC: contract.JOINT_STATE, self.topic: contract.JOINT_STATE})

    def _put(self, i: int, raw: Any) -> None:  # raw=True subscriptions deliver bytes
        lost = self.sync.lost
        for ns, (crank, press) in self.sync.put(i, stamp_of(raw), raw):
            self._process(ns, crank, press)
        if self.sync.lost > lost:
            self.health.count("samples_lost", self.sync.lost - lost)
            self.health.problem(f"{self.sync.lost} sample(s) lost so far: crank or pressure message missing "
                                f"(last at stamp {self.sync.lost_stamps[-1]})")

    def _process(self, ns: int, crank_raw: bytes, press_raw: bytes) -> None:
        self.health.count("samples_in")
        try:
            crank = self.dec[0].decode(crank_raw)
            p = self.pick_p.position(self.dec[1].decode(press_raw))
            if len(crank.position) < 1 or len(crank.velocity) < 1:
                raise ValueError(f"{contract.CRANK_TOPIC}: needs position[0] (rad) and velocity[0] (rad/s)")
            rig = RigChunk(np.array([ns], np.int64), np.array([self.clock.t_s(ns)]),
                           np.array([crank.position[0]], float), np.array([crank.velocity[0]], float),
                           self.stage.names, p[None, :])
            loads = self.stage.process(rig)
        except (OrbiterError, ValueError, struct.error) as e:
            self.health.count("samples_rejected")
            self.health.problem(f"sample at stamp {ns} rejected: {e}", ERROR)
            return
        self.pub.publish(self.wrench.encode(ns, outputs.wrench_fields(loads)[0]))
        self.health.count("samples_out")


def main(argv: list[str] | None = None) -> int:
    """Console script ``pressure_ingest [--ros-args -p design_file:=FILE -p source:=transducers]``."""
    rclpy.init(args=argv if argv is not None else sys.argv)
    try:
        node = PressureIngest()
    except OrbiterError as e:
        print(f"pressure_ingest: error: {e}", file=sys.stderr)
        rclpy.shutdown()
        return 2
    spin(node)
    node.destroy_node()
    if rclpy.ok():
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
