"""pressure_ingest: rig pressures + crank angle → the forcing ``F_z, M_x, M_y`` (+ in-plane terms).

Subscribes ``/rig/crank`` and ``/rig/pressures`` (or ``/rig/chamber_pressures`` with
``source: chambers``), pairs them by header stamp, and publishes ``/orbiter/loads``
(geometry_msgs/WrenchStamped about ``O_o``, frame ``orbiter``) stamped with the sample's time.
Each sample's crank and loads messages also go to the dynamics node in blocks of samples on the
hidden ``/orbiter/_ingest_block``.
The physics is ``orbiter_ros.pipeline.IngestStage``; this node only moves messages.
"""

from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import JointState

from orbiter_ros import contract, outputs
from orbiter_ros.errors import OrbiterError
from orbiter_ros.nodes._base import SampleNode, run_node
from orbiter_ros.nodes._codec import CRANK, INGEST_BLOCK_TOPIC, LOADS, ChannelPicker, JointStateDecoder, WrenchCodec
from orbiter_ros.pipeline import IngestStage
from orbiter_ros.records import RigChunk


class PressureIngest(SampleNode):
    """Pairs crank and pressure samples by stamp and publishes the loads of each sample."""

    def __init__(self) -> None:
        super().__init__("pressure_ingest")
        self.declare_parameter("source", "transducers", ParameterDescriptor(
            description="pressure input: 'transducers' (/rig/pressures) or 'chambers' (/rig/chamber_pressures)",
            read_only=True))
        source = str(self.get_parameter("source").value)
        if source == "transducers":
            self.topic, names = contract.PRESSURES_TOPIC, contract.pressure_channels(self.design)
        elif source == "chambers":
            from orbiter_ros.model.geometry import geometry_of

            self.topic = contract.CHAMBER_PRESSURES_TOPIC
            names = contract.chamber_pressure_channels(geometry_of(self.design).names)
        else:
            raise OrbiterError(f"parameter 'source' must be 'transducers' or 'chambers', got {source!r}")
        self.stage = IngestStage(self.design, names, source, self.topic)
        self.stage.warm_up()  # load the compiled kernels before the first sample arrives
        self.wrench = WrenchCodec(outputs.ORBITER_FRAME)
        self.dec = (JointStateDecoder(), JointStateDecoder())
        self.pick_p = ChannelPicker(self.stage.names, self.topic)
        self.subscribe_inputs([(JointState, contract.CRANK_TOPIC, contract.JOINT_STATE),
                               (JointState, self.topic, contract.JOINT_STATE)])
        # outputs after inputs: once an output is visible, this node already listens
        self.pub = self.create_publisher(WrenchStamped, outputs.LOADS_TOPIC, self.qos)
        self.enable_blocks(INGEST_BLOCK_TOPIC)  # the dynamics node's input: crank and loads per sample

    def process_sample(self, ns: int, raws: list[bytes]) -> None:
        crank = self.dec[0].decode(raws[0])
        p = self.pick_p.position(self.dec[1].decode(raws[1]))
        if len(crank.position) < 1 or len(crank.velocity) < 1:
            raise ValueError(f"{contract.CRANK_TOPIC}: needs position[0] (rad) and velocity[0] (rad/s)")
        rig = RigChunk(np.array([ns], np.int64), np.array([self.clock.t_s(ns)]),
                       np.array([crank.position[0]], float), np.array([crank.velocity[0]], float),
                       self.stage.names, p[None, :])
        loads = self.stage.process(rig)
        raw = self.wrench.encode(ns, outputs.wrench_fields(loads)[0])
        self.emit(self.pub, raw)
        b = self.block
        assert b is not None
        b.add(CRANK, raws[0])
        b.add(LOADS, raw)
        self.sample_done()


def main(argv: list[str] | None = None) -> int:
    """Console script ``pressure_ingest [--ros-args -p design_file:=FILE -p source:=transducers]``."""
    return run_node(PressureIngest, "pressure_ingest", argv)


if __name__ == "__main__":
    sys.exit(main())
