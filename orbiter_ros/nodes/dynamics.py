"""dynamics: the constrained Newmark solver in lock-step with the crank-angle topic.

Subscribes ``/rig/crank`` and ``/orbiter/loads`` (``inputs: topics``; in the suite, ``inputs: block``: the
same messages in blocks of samples from pressure_ingest); for each crank sample it waits for that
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
from std_msgs.msg import UInt8MultiArray
from std_srvs.srv import Trigger

from orbiter_ros import contract, outputs
from orbiter_ros.adapters.bag import header_stamp_ns
from orbiter_ros.errors import OrbiterError
from orbiter_ros.nodes._base import SampleNode, run_node
from orbiter_ros.nodes._codec import (
    BLOCK_MSGTYPE,
    CONTACT,
    CRANK,
    DYNAMICS_BLOCK_TOPIC,
    INGEST_BLOCK_TOPIC,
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

    @classmethod
    def preload(cls) -> None:
        """The solver's kernels, with the bundled design (:meth:`SampleNode.preload`)."""
        from orbiter_ros.model.design import load_design

        d = load_design(None)
        DynamicsStage(d, d.solver.scheme).warm_up()

    def __init__(self) -> None:
        super().__init__("dynamics")
        self.declare_parameter("scheme", self.design.solver.scheme, ParameterDescriptor(
            description="time-integration scheme: 'stabilised' (default, contact-stabilised Newmark) or 'paper' "
            "(position-level Newmark as printed, for comparison only)", read_only=True))
        self.stage = DynamicsStage(self.design, str(self.get_parameter("scheme").value))
        self.warm_up(self.stage.warm_up)
        self.dec = JointStateDecoder()
        self.enc_state = JointStateEncoder(outputs.ORBITER_FRAME, outputs.STATE_CHANNELS)
        self.enc_contact = JointStateEncoder(outputs.ORBITER_FRAME, FAMILIES)
        self.declare_parameter("inputs", "block", ParameterDescriptor(
            description="'block': each sample's crank and loads messages in blocks from pressure_ingest on "
            "/orbiter/_ingest_block (the suite: fewer messages); 'topics': /rig/crank and /orbiter/loads "
            "(any publisher of them)", read_only=True))
        mode = str(self.get_parameter("inputs").value)
        if mode not in ("block", "topics"):
            raise OrbiterError(f"parameter 'inputs' must be 'block' or 'topics', got {mode!r}")
        self.blocks = mode == "block"
        if self.blocks:
            self.subscribe_inputs([(UInt8MultiArray, INGEST_BLOCK_TOPIC, BLOCK_MSGTYPE, self._on_block)])
        else:
            self.subscribe_inputs([(JointState, contract.CRANK_TOPIC, contract.JOINT_STATE),
                                   (WrenchStamped, outputs.LOADS_TOPIC, outputs.WRENCH)])
        # outputs after inputs: once an output is visible, this node already listens
        self.pub_state = self.create_publisher(JointState, outputs.STATE_TOPIC, self.qos)
        self.pub_contact = self.create_publisher(JointState, outputs.CONTACT_TOPIC, self.qos)
        self.enable_blocks(DYNAMICS_BLOCK_TOPIC)  # the monitor's input: loads, state, contact per sample
        self.create_service(Trigger, "~/reset", self._reset)
        self.health.note("started: solver at rest, waiting for the first crank sample")

    def _reset(self, _req: Any, resp: Any) -> Any:
        self.reset_stream()
        self.clock.reset()
        self.sync.reset()
        self.health.problem("reset requested: the solver restarts at rest at the next sample", WARN)
        resp.success, resp.message = True, "solver reset"
        return resp

    restart_note = "the solver restarts at rest"

    def reset_stream(self) -> None:
        self.stage.reset()

    def _on_block(self, raw: bytes) -> None:
        """A block from pressure_ingest: each sample's crank and loads messages."""
        self.take_block(raw, INGEST_BLOCK_TOPIC, LOADS, (CRANK,), header_stamp_ns)

    def process_batch(self, samples: list[tuple[int, list[Any]]]) -> None:
        """Advance over the samples (one stage call), then publish each sample's state and contact."""
        n = len(samples)
        stamps = np.empty(n, np.int64)
        t_s, th, om = np.empty(n), np.empty(n), np.empty(n)
        rows = np.zeros((n, len(LOAD_COLUMNS)))
        loads_raw = []
        for i, (ns, raws) in enumerate(samples):
            crank_raw, load_raw = (raws[0][CRANK], raws[0][LOADS]) if self.blocks else (raws[0], raws[1])
            crank = self.dec.decode(crank_raw)
            if len(crank.position) < 1 or len(crank.velocity) < 1:
                raise ValueError(f"{contract.CRANK_TOPIC}: needs position[0] (rad) and velocity[0] (rad/s)")
            _, f6 = WrenchCodec.decode(load_raw)  # Fx, Fy, Fz, Mx, My, Mz
            rows[i, _WRENCH_COLUMNS] = f6
            stamps[i], t_s[i], th[i], om[i] = ns, self.clock.t_s(ns), crank.position[0], crank.velocity[0]
            loads_raw.append(load_raw)
        st = self.stage.process(LoadChunk(stamps, t_s, th, om, rows))
        for note in self.stage.notes:
            self.health.problem(note, WARN)
        self.stage.notes.clear()
        pos, vel, eff = outputs.state_fields(st)
        gp, gv, ge = outputs.contact_fields(st)
        b = self.block
        assert b is not None
        for i in range(n):
            ns = int(stamps[i])
            state = self.enc_state.encode(ns, pos[i], vel[i], eff[i])
            self.emit(self.pub_state, state)
            t_mono = time.monotonic_ns()
            contact = self.enc_contact.encode(ns, gp[i], gv[i], ge[i])
            self.emit(self.pub_contact, contact)
            b.add(LOADS, loads_raw[i])
            b.add(STATE, state)
            b.add(CONTACT, contact)
            b.add(TIMING, TIMING_REC.pack(ns, t_mono))
            self.sample_done()


def main(argv: list[str] | None = None) -> int:
    """Console script ``dynamics [--ros-args -p design_file:=FILE -p scheme:=stabilised]``."""
    return run_node(Dynamics, "dynamics", argv)


if __name__ == "__main__":
    sys.exit(main())
