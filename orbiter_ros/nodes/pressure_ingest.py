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
from typing import Any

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

    @classmethod
    def preload(cls) -> None:
        """The ingest stage's kernels, with the bundled design (:meth:`SampleNode.preload`)."""
        from orbiter_ros.model.design import load_design

        d = load_design(None)
        IngestStage(d, contract.pressure_channels(d)).warm_up()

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
        self.warm_up(self.stage.warm_up)
        self.wrench = WrenchCodec(outputs.ORBITER_FRAME)
        self.dec = (JointStateDecoder(), JointStateDecoder())
        self.pick_p = ChannelPicker(self.stage.names, self.topic)
        self.subscribe_inputs([(JointState, contract.CRANK_TOPIC, contract.JOINT_STATE),
                               (JointState, self.topic, contract.JOINT_STATE)])
        # outputs after inputs: once an output is visible, this node already listens
        self.pub = self.create_publisher(WrenchStamped, outputs.LOADS_TOPIC, self.qos)
        # the dynamics node's input: crank and loads per sample
        self.enable_blocks(INGEST_BLOCK_TOPIC, batch_inputs=True)

    restart_note = "the pressure reconstruction starts over"

    def reset_stream(self) -> None:
        self.stage.reset()

    def process_batch(self, samples: list[tuple[int, list[Any]]]) -> None:
        """Loads of the samples (one stage call), then each sample's ``/orbiter/loads``."""
        n = len(samples)
        stamps, t_s, th, om = np.empty(n, np.int64), np.empty(n), np.empty(n), np.empty(n)
        p = np.empty((n, len(self.stage.names)))
        for i, (ns, raws) in enumerate(samples):
            crank = self.dec[0].decode(raws[0])
            p[i] = self.pick_p.position(self.dec[1].decode(raws[1]))
            if len(crank.position) < 1 or len(crank.velocity) < 1:
                raise ValueError(f"{contract.CRANK_TOPIC}: needs position[0] (rad) and velocity[0] (rad/s)")
            stamps[i], t_s[i], th[i], om[i] = ns, self.clock.t_s(ns), crank.position[0], crank.velocity[0]
        loads = self.stage.process(RigChunk(stamps, t_s, th, om, self.stage.names, p))
        w = outputs.wrench_fields(loads)
        b = self.block
        assert b is not None
        for i, (ns, raws) in enumerate(samples):
            raw = self.wrench.encode(ns, w[i])
            self.emit(self.pub, raw)
            b.add(CRANK, raws[0])
            b.add(LOADS, raw)
            self.sample_done()

def main(argv: list[str] | None = None) -> int:
    """Console script ``pressure_ingest [--ros-args -p design_file:=FILE -p source:=transducers]``."""
    return run_node(PressureIngest, "pressure_ingest", argv)


if __name__ == "__main__":
    sys.exit(main())
