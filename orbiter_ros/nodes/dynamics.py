"""dynamics: the constrained Newmark solver in lock-step with the crank-angle topic.

Subscribes ``/rig/crank`` and ``/orbiter/loads``; for each crank sample it waits for that
sample's loads, advances the solver exactly to the sample's time (sub-stepping internally) and
publishes ``/orbiter/state`` and ``/orbiter/contact`` for that sample; the same messages (with the
sample's loads) also go to the monitor in blocks of samples on the hidden ``/orbiter/_dynamics_block``.
Speed changes, a stopped shaft, angle wrap-around and gaps are handled by ``orbiter_ros.pipeline.DynamicsStage``. The
service ``~/reset`` (std_srvs/Trigger) re-initialises the solver at the next sample.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from orbiter_ros import contract, outputs
from orbiter_ros.nodes._base import SampleNode, run_node
from orbiter_ros.nodes._codec import (
    CONTACT,
    DYNAMICS_BLOCK_TOPIC,
    LOADS,
    STATE,
    TIMING,
    TIMING_REC,
    JointStateDecoder,
    JointStateEncoder,
    WrenchCodec,
)
from orbiter_ros.nodes._ros import WARN
from orbiter_ros.pipeline import DynamicsStage
from orbiter_ros.records import FAMILIES, LOAD_COLUMNS, LoadChunk

_WRENCH_COLUMNS = [LOAD_COLUMNS.index(c) for c in ("Fx_N", "Fy_N", "Fz_N", "Mx_Nm", "My_Nm", "Mz_Nm")]


class Dynamics(SampleNode):
    """Advances the orbiter model sample by sample."""

    def __init__(self) -> None:
        super().__init__("dynamics")
        self.declare_parameter("scheme", self.design.solver.scheme, ParameterDescriptor(
            description="time-integration scheme: 'stabilised' (default, contact-stabilised Newmark) or 'paper' "
            "(position-level Newmark as printed, for comparison only)", read_only=True))
        self.stage = DynamicsStage(self.design, str(self.get_parameter("scheme").value))
        self.stage.warm_up()  # load the compiled kernels before the first sample arrives
        self.dec = JointStateDecoder()
        self.enc_state = JointStateEncoder(outputs.ORBITER_FRAME, outputs.STATE_CHANNELS)
        self.enc_contact = JointStateEncoder(outputs.ORBITER_FRAME, FAMILIES)
        self.subscribe_inputs([(JointState, contract.CRANK_TOPIC, contract.JOINT_STATE),
                               (WrenchStamped, outputs.LOADS_TOPIC, outputs.WRENCH)])
        # outputs after inputs: once an output is visible, this node already listens
        self.pub_state = self.create_publisher(JointState, outputs.STATE_TOPIC, self.qos)
        self.pub_contact = self.create_publisher(JointState, outputs.CONTACT_TOPIC, self.qos)
        self.enable_blocks(DYNAMICS_BLOCK_TOPIC)  # the monitor's input: loads, state, contact per sample
        self.create_service(Trigger, "~/reset", self._reset)
        self.health.problem("started: solver at rest, waiting for the first crank sample", WARN)

    def _reset(self, _req: Any, resp: Any) -> Any:
        self.stage.reset()
        self.clock.reset()
        self.sync.reset()
        self.health.problem("reset requested: the solver restarts at rest at the next sample", WARN)
        resp.success, resp.message = True, "solver reset"
        return resp

    def process_sample(self, ns: int, raws: list[bytes]) -> None:
        crank = self.dec.decode(raws[0])
        if len(crank.position) < 1 or len(crank.velocity) < 1:
            raise ValueError(f"{contract.CRANK_TOPIC}: needs position[0] (rad) and velocity[0] (rad/s)")
        _, f6 = WrenchCodec.decode(raws[1])  # Fx, Fy, Fz, Mx, My, Mz
        row = np.zeros((1, len(LOAD_COLUMNS)))
        row[0, _WRENCH_COLUMNS] = f6
        loads = LoadChunk(np.array([ns], np.int64), np.array([self.clock.t_s(ns)]),
                          np.array([crank.position[0]], float), np.array([crank.velocity[0]], float), row)
        st = self.stage.process(loads)
        for note in self.stage.notes:
            self.health.problem(note, WARN)
        self.stage.notes.clear()
        pos, vel, eff = outputs.state_fields(st)
        state = self.enc_state.encode(ns, pos[0], vel[0], eff[0])
        self.emit(self.pub_state, state)
        t_mono = time.monotonic_ns()
        gp, gv, ge = outputs.contact_fields(st)
        contact = self.enc_contact.encode(ns, gp[0], gv[0], ge[0])
        self.emit(self.pub_contact, contact)
        b = self.block
        assert b is not None
        b.add(LOADS, raws[1])
        b.add(STATE, state)
        b.add(CONTACT, contact)
        b.add(TIMING, TIMING_REC.pack(ns, t_mono))
        self.sample_done()


def main(argv: list[str] | None = None) -> int:
    """Console script ``dynamics [--ros-args -p design_file:=FILE -p scheme:=stabilised]``."""
    return run_node(Dynamics, "dynamics", argv)


if __name__ == "__main__":
    sys.exit(main())
