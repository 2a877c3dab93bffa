"""monitor: wobble, contact events and model-vs-measured, published and logged to Rerun.

Subscribes ``/orbiter/state``, ``/orbiter/contact`` and (``use_probes: true``) ``/rig/probes``,
pairs them by stamp and publishes ``/orbiter/wobble`` (tilt magnitude and direction, ``z_o``,
and the motion reconstructed from the proximity probes with the model-minus-measured error) and
``/orbiter/events`` (diagnostic_msgs: one status per finished contact episode). With ``rerun``
set (``spawn``, ``connect`` or a ``.rrd`` path) it logs the same recording layout as
``orbiter replay``. The analysis is ``orbiter_ros.pipeline.MonitorStage``.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import JointState

from orbiter_ros import contract, outputs
from orbiter_ros.errors import OrbiterError
from orbiter_ros.nodes._base import SampleNode, run_node
from orbiter_ros.nodes._codec import ChannelPicker, JointStateDecoder, JointStateEncoder
from orbiter_ros.nodes._ros import (
    to_time,
)
from orbiter_ros.pipeline import MonitorStage
from orbiter_ros.records import FAMILIES, ContactEvent, StateChunk


class LiveRerun:
    """Buffers a node's samples and logs them to Rerun in small chunks (columnar logging is per chunk)."""

    def __init__(self, design: Any, target: str, probe_names: tuple[str, ...], every: int = 54) -> None:
        from pathlib import Path

        from orbiter_ros.adapters.rerun_log import RerunLogger

        self.log = RerunLogger(design, application_id="orbiter_ros_monitor")
        if target == "spawn":
            self.log.start(spawn=True)
        elif target == "connect":
            self.log.start(connect_url="rerun+http://127.0.0.1:9876/proxy")
        elif target.startswith("connect:"):
            self.log.start(connect_url=target[len("connect:"):])
        elif target.endswith(".rrd"):
            self.log.start(path=Path(target))
        else:
            raise OrbiterError(f"parameter 'rerun' must be '', 'spawn', 'connect', 'connect:URL' or a .rrd path; "
                               f"got {target!r}")
        self.log.log_static((), probe_names)
        self.every = every
        self.buf: list[tuple[StateChunk, Any]] = []

    def add(self, st: StateChunk, mon: Any) -> None:
        self.buf.append((st, mon))
        if len(self.buf) >= self.every:
            self.flush()

    def flush(self) -> None:
        if not self.buf:
            return
        from dataclasses import fields

        def cat(items: list[Any]) -> Any:
            first = items[0]
            kw: dict[str, Any] = {}
            for f in fields(first):
                vals = [getattr(x, f.name) for x in items]
                if isinstance(vals[0], np.ndarray):
                    kw[f.name] = np.concatenate(vals)
                elif isinstance(vals[0], list):
                    kw[f.name] = [e for v in vals for e in v]
                else:
                    kw[f.name] = vals[0]
            return type(first)(**kw)

        st = cat([b[0] for b in self.buf])
        mon = cat([b[1] for b in self.buf])
        self.buf = []
        self.log.log_chunk(None, None, st, mon)

    def close(self) -> None:
        self.flush()
        self.log.close()


class Monitor(SampleNode):
    """Turns the model state into wobble, events and model-vs-measured."""

    def __init__(self) -> None:
        super().__init__("monitor")
        self.declare_parameter("use_probes", True, ParameterDescriptor(
            description="pair each sample with /rig/probes and publish the measured wobble (needs >= 3 probes "
            "in the design)", read_only=True))
        self.declare_parameter("rerun", "", ParameterDescriptor(
            description="Rerun logging: '' (off), 'spawn' (start a viewer), 'connect' (default viewer URL), "
            "'connect:URL', or a path ending in .rrd", read_only=True))
        self.declare_parameter("event_threshold_N", 1e-3, ParameterDescriptor(
            description="a family is in contact while its resultant force exceeds this (N)", read_only=True))
        probes = contract.probe_channels(self.design) if self.get_parameter("use_probes").value else ()
        self.stage = MonitorStage(self.design, probes, float(self.get_parameter("event_threshold_N").value))
        self.stage.warm_up()  # load the compiled kernels before the first sample arrives
        self.wobble_names = outputs.wobble_names(self.stage.has_probes)
        self.dec = (JointStateDecoder(), JointStateDecoder(), JointStateDecoder())
        self.pick_state = ChannelPicker(outputs.STATE_CHANNELS, outputs.STATE_TOPIC)
        self.pick_contact = ChannelPicker(FAMILIES, outputs.CONTACT_TOPIC)
        self.pick_probes = ChannelPicker(self.stage.probe_names, contract.PROBES_TOPIC)
        self.enc_wobble = JointStateEncoder(outputs.ORBITER_FRAME, self.wobble_names, velocity=False, effort=False)
        inputs = [(JointState, outputs.STATE_TOPIC, outputs.JOINT_STATE),
                  (JointState, outputs.CONTACT_TOPIC, outputs.JOINT_STATE)]
        if self.stage.has_probes:
            inputs.append((JointState, contract.PROBES_TOPIC, contract.JOINT_STATE))
        self.subscribe_inputs(inputs)
        # outputs after inputs: once an output is visible, this node already listens
        self.pub_wobble = self.create_publisher(JointState, outputs.WOBBLE_TOPIC, self.qos)
        self.pub_events = self.create_publisher(DiagnosticArray, outputs.EVENTS_TOPIC, self.qos)
        self.rerun: LiveRerun | None = None
        target = str(self.get_parameter("rerun").value)
        if target:
            self.rerun = LiveRerun(self.design, target, probes)

    def process_sample(self, ns: int, raws: list[bytes]) -> None:
        s = self.dec[0].decode(raws[0])
        c = self.dec[1].decode(raws[1])
        sv = self.pick_state.position(s)
        vel = self.pick_state.field(s, s.velocity, "velocity")
        acc = self.pick_state.field(s, s.effort, "effort")
        gap = self.pick_contact.position(c)
        act = self.pick_contact.field(c, c.velocity, "velocity")
        force = self.pick_contact.field(c, c.effort, "effort")
        st = StateChunk(np.array([ns], np.int64), np.array([self.clock.t_s(ns)]), sv[3:4], vel[3:4],
                        sv[None, :3], vel[None, :3], acc[None, :3], force[None, :], gap[None, :],
                        act[None, :].astype(np.int64))
        probes = None
        if self.stage.has_probes:
            probes = self.pick_probes.position(self.dec[2].decode(raws[2]))[None, :]
        mon = self.stage.process(st, probes)
        self.emit(self.pub_wobble, self.enc_wobble.encode(ns, outputs.wobble_fields(mon)[0]))
        if mon.events:
            self._publish_events(ns, mon.events)
        if self.rerun is not None:
            self.rerun.add(st, mon)

    def _publish_events(self, ns: int, events: list[ContactEvent]) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = to_time(ns)
        for ev in events:
            name, msg, kv = outputs.event_status(ev)
            arr.status.append(DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message=msg,
                                               hardware_id="orbiter_ros",
                                               values=[KeyValue(key=k, value=v) for k, v in kv]))
            self.health.count(f"events_{ev.family}")
        self.meter.publishes += 1
        self.pub_events.publish(arr)

    def close(self) -> None:
        if self.rerun is not None:
            self.rerun.close()


def main(argv: list[str] | None = None) -> int:
    """Console script ``monitor [--ros-args -p design_file:=FILE -p rerun:=spawn]``."""
    return run_node(Monitor, "monitor", argv)


if __name__ == "__main__":
    sys.exit(main())
