"""monitor: wobble, contact events and model-vs-measured, published and logged to Rerun.

Subscribes ``/orbiter/state`` and ``/orbiter/contact`` (``inputs: topics``; in the suite, ``inputs: block``:
the same messages in blocks of samples from the dynamics node) and (``use_probes: true``) ``/rig/probes``,
pairs them by stamp and publishes ``/orbiter/wobble`` (tilt magnitude and direction, ``z_o``,
and the motion reconstructed from the proximity probes with the model-minus-measured error) and
``/orbiter/events`` (diagnostic_msgs: one status per finished contact episode). With ``rerun``
set (``spawn``, ``connect`` or a ``.rrd`` path) it logs the same recording layout as
``orbiter replay``: then it also subscribes the rig's pressures (``rerun_pressures_topic``, default
``/rig/pressures``; ``''``: none) for the pressure view, and the forcing functions come with the
dynamics blocks (``inputs: topics``: it subscribes ``/orbiter/loads``). The service
``/monitor/end_of_stream`` (std_srvs/Trigger; ``bag_replay`` calls it when its bag ends) closes the contact
episodes still open at the last sample and publishes them, as the offline replay does at the end of a bag. The
analysis is ``orbiter_ros.pipeline.MonitorStage``.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt8MultiArray
from std_srvs.srv import Trigger

from orbiter_ros import contract, outputs
from orbiter_ros.errors import OrbiterError
from orbiter_ros.nodes._base import SampleNode, run_node
from orbiter_ros.nodes._codec import (
    BLOCK_MSGTYPE,
    CONTACT,
    DYNAMICS_BLOCK_TOPIC,
    EVENTS,
    LOADS,
    RECORD_BLOCK_TOPIC,
    STATE,
    TIMING,
    TIMING_REC,
    WOBBLE,
    ChannelPicker,
    JointStateDecoder,
    JointStateEncoder,
    WrenchCodec,
)
from orbiter_ros.pipeline import MonitorStage
from orbiter_ros.records import FAMILIES, ContactEvent, LoadChunk, RigChunk, StateChunk


class LiveRerun:
    """A node's samples to Rerun, gathered ``every`` samples per logging call (Rerun's cost is per call)."""

    def __init__(self, design: Any, target: str, probe_names: tuple[str, ...], every: int = 54,
                 decimate: int = 1) -> None:
        from pathlib import Path

        from orbiter_ros.adapters.rerun_log import RerunLogger

        self.log = RerunLogger(design, application_id="orbiter_ros_monitor", batch_samples=every, decimate=decimate)
        if target.startswith("connect:"):  # (the monitor resolves 'spawn' and 'connect' to a URL that answers)
            self.log.start(connect_url=target[len("connect:"):])
        elif target.endswith(".rrd"):
            self.log.start(path=Path(target))
        else:
            raise OrbiterError(f"parameter 'rerun' must be '', 'spawn', 'connect', 'connect:URL' or a .rrd path; "
                               f"got {target!r}")
        self.log.log_static((), probe_names)

    def add(self, st: StateChunk, mon: Any, rig: Any = None, loads: Any = None) -> None:
        self.log.log_chunk(rig, loads, st, mon)

    CLOSE_TIMEOUT_S = 3.0
    """How long the close waits for a viewer to take what is pending: a live viewer has had the stream all along,
    so only the last batch is left; a viewer that cannot take it in this time is not there (and the suite stops its
    nodes within 10 s)."""

    def close(self) -> str | None:
        """Close the recording; a warning if a viewer could not take everything (:meth:`RerunLogger.close`)."""
        return self.log.close(self.CLOSE_TIMEOUT_S)


class Monitor(SampleNode):
    """Turns the model state into wobble, events and model-vs-measured."""

    @classmethod
    def preload(cls) -> None:
        """The monitor stage's kernels (probe reconstruction included) and the events' CDR assembly, with the
        bundled design (:meth:`SampleNode.preload`)."""
        from orbiter_ros.adapters.results import warm_up_cdr
        from orbiter_ros.model.design import load_design

        d = load_design(None)
        MonitorStage(d, contract.probe_channels(d)).warm_up()
        warm_up_cdr()

    def __init__(self) -> None:
        super().__init__("monitor")
        self.declare_parameter("use_probes", True, ParameterDescriptor(
            description="pair each sample with /rig/probes and publish the measured wobble (needs >= 3 probes "
            "in the design)", read_only=True))
        self.declare_parameter("rerun", "", ParameterDescriptor(
            description="Rerun logging: '' (off), 'spawn' (start a viewer), 'connect' (default viewer URL), "
            "'connect:URL', or a path ending in .rrd", read_only=True))
        self.declare_parameter("rerun_pressures_topic", contract.PRESSURES_TOPIC, ParameterDescriptor(
            description="with rerun: the rig's pressure topic for the recording's pressure view (JointState, Pa; "
            "e.g. /rig/chamber_pressures), '' for none", read_only=True))
        self.declare_parameter("rerun_every_n", 1, ParameterDescriptor(
            description="Rerun: every N-th sample of the per-sample signals (contact changes and events exact; the "
            "published topics keep every sample)", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=1000)]))
        self.declare_parameter("inputs", "block", ParameterDescriptor(
            description="'block': the dynamics node's samples in blocks on /orbiter/_dynamics_block (the suite: "
            "fewer messages), and the outputs of each sample in blocks on /orbiter/_record for bag_replay's results "
            "bag; 'topics': /orbiter/state and /orbiter/contact (any publisher of them)", read_only=True))
        self.declare_parameter("event_threshold_N", 1e-3, ParameterDescriptor(
            description="a family is in contact while its resultant force exceeds this (N, >= 0)", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e9)]))
        probes = contract.probe_channels(self.design) if self.get_parameter("use_probes").value else ()
        self.stage = MonitorStage(self.design, probes, float(self.get_parameter("event_threshold_N").value))
        from orbiter_ros.adapters.results import warm_up_cdr

        self.warm_up(self.stage.warm_up, warm_up_cdr)  # and the events' compiled CDR assembly
        self.wobble_names = outputs.wobble_names(self.stage.has_probes)
        self.dec = (JointStateDecoder(), JointStateDecoder(), JointStateDecoder())
        self.pick_state = ChannelPicker(outputs.STATE_CHANNELS, outputs.STATE_TOPIC)
        self.pick_contact = ChannelPicker(FAMILIES, outputs.CONTACT_TOPIC)
        self.pick_probes = ChannelPicker(self.stage.probe_names, contract.PROBES_TOPIC)
        self.enc_wobble = JointStateEncoder(outputs.ORBITER_FRAME, self.wobble_names, velocity=False, effort=False)
        mode = str(self.get_parameter("inputs").value)
        if mode not in ("block", "topics"):
            raise OrbiterError(f"parameter 'inputs' must be 'block' or 'topics', got {mode!r}")
        self.blocks = mode == "block"
        inputs: list[tuple[Any, ...]] = [(UInt8MultiArray, DYNAMICS_BLOCK_TOPIC, BLOCK_MSGTYPE, self._on_block)] \
            if self.blocks else [(JointState, outputs.STATE_TOPIC, outputs.JOINT_STATE),
                                 (JointState, outputs.CONTACT_TOPIC, outputs.JOINT_STATE)]
        self._i_probes = len(inputs)
        if self.stage.has_probes:
            inputs.append((JointState, contract.PROBES_TOPIC, contract.JOINT_STATE))
        # with a Rerun log: the recording's pressure and forcing views too (paired by stamp like the rest)
        target = str(self.get_parameter("rerun").value)
        if target in ("spawn", "connect") or target.startswith("connect:"):
            # a viewer that does not answer: without it (Rerun's sink would hold every logging call back, and
            # against a mute port block for good)
            from orbiter_ros.adapters.rerun_log import DEFAULT_VIEWER_URL, live_viewer

            asked = {"spawn": None, "connect": DEFAULT_VIEWER_URL}.get(target, target[len("connect:"):])
            url, why = live_viewer(target == "spawn", asked)
            if why is not None:
                self.get_logger().warning(f"{why}; running without a Rerun log (start the viewer, then this node)")
            target = f"connect:{url}" if url is not None else ""
        p_topic = str(self.get_parameter("rerun_pressures_topic").value) if target else ""
        self._i_press = len(inputs) if p_topic else -1
        if p_topic:
            inputs.append((JointState, p_topic, contract.JOINT_STATE))
        self._i_loads = -1
        if target and not self.blocks:
            self._i_loads = len(inputs)
            inputs.append((WrenchStamped, outputs.LOADS_TOPIC, outputs.WRENCH))
        self.dec_press = JointStateDecoder()
        self.subscribe_inputs(inputs)
        self.rerun: LiveRerun | None = None
        if target:  # (slow: before the outputs, so the suite does not start while this node is still busy)
            self.rerun = LiveRerun(self.design, target, probes, decimate=int(self.get_parameter("rerun_every_n").value))
        # outputs last: once an output is visible, this node listens and its set-up is done (bag_replay starts
        # when it sees them; a slow set-up after them had let its first samples pass before the subscriptions
        # above were matched: 200 samples lost in CI)
        self.pub_wobble = self.create_publisher(JointState, outputs.WOBBLE_TOPIC, self.qos)
        self.pub_events = self.create_publisher(DiagnosticArray, outputs.EVENTS_TOPIC, self.qos)
        if self.blocks:
            self.enable_blocks(RECORD_BLOCK_TOPIC)
        self._last_ns: int | None = None  # the last sample processed (the stamp of the episodes closed at the end)
        self.create_service(Trigger, outputs.END_OF_STREAM_SERVICE, self._on_end_of_stream)

    def _on_block(self, raw: bytes) -> None:
        """A block from dynamics: each sample's (loads, state, contact, timing) is this sample's input 0."""
        self.take_block(raw, DYNAMICS_BLOCK_TOPIC, TIMING, (STATE, CONTACT), lambda rec: int(TIMING_REC.unpack(rec)[0]))

    def process_batch(self, samples: list[tuple[int, list[Any]]]) -> None:
        """Wobble, events and model-vs-measured of the samples (one stage call), then each sample's outputs."""
        n = len(samples)
        nf = len(FAMILIES)
        stamps, t_s, crank, omega = np.empty(n, np.int64), np.empty(n), np.empty(n), np.empty(n)
        q, qd, qdd = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        force, gap, act = np.empty((n, nf)), np.empty((n, nf)), np.empty((n, nf))
        probes = np.empty((n, len(self.stage.probe_names))) if self.stage.has_probes else None
        recs: list[dict[int, bytes]] = []
        for i, (ns, raws) in enumerate(samples):
            rec: dict[int, bytes] = raws[0] if self.blocks else {STATE: raws[0], CONTACT: raws[1]}
            s = self.dec[0].decode(rec[STATE])
            c = self.dec[1].decode(rec[CONTACT])
            sv = self.pick_state.position(s)
            vel = self.pick_state.field(s, s.velocity, "velocity")
            q[i], qd[i], qdd[i] = sv[:3], vel[:3], self.pick_state.field(s, s.effort, "effort")[:3]
            crank[i], omega[i] = sv[3], vel[3]
            gap[i] = self.pick_contact.position(c)
            act[i] = self.pick_contact.field(c, c.velocity, "velocity")
            force[i] = self.pick_contact.field(c, c.effort, "effort")
            stamps[i], t_s[i] = ns, self.clock.t_s(ns)
            if probes is not None:
                probes[i] = self.pick_probes.position(self.dec[2].decode(raws[self._i_probes]))
            recs.append(rec)
        st = StateChunk(stamps, t_s, crank, omega, q, qd, qdd, force, gap, act.astype(np.int64))
        mon = self.stage.process(st, probes)
        self._last_ns = int(stamps[-1])
        wob = outputs.wobble_fields(mon)
        ended: dict[int, list[ContactEvent]] = {}
        if mon.events:
            at = {float(v): k for k, v in enumerate(t_s)}
            for ev in mon.events:  # an episode is released at a sample of this batch
                ended.setdefault(at.get(ev.release_t_s, n - 1), []).append(ev)
        b = self.block
        for i in range(n):
            ns = int(stamps[i])
            wobble = self.enc_wobble.encode(ns, wob[i])
            self.emit(self.pub_wobble, wobble)
            events = self._publish_events(ns, ended[i]) if i in ended else None
            if b is not None:
                rec = recs[i]
                for kind in (LOADS, STATE, CONTACT, TIMING):
                    if kind in rec:
                        b.add(kind, rec[kind])
                b.add(WOBBLE, wobble)
                if events is not None:
                    b.add(EVENTS, events)
                self.sample_done()
        if self.rerun is not None:
            self.rerun.add(st, mon, *self._rerun_inputs(samples, recs, st))

    def _rerun_inputs(self, samples: list[tuple[int, list[Any]]], recs: list[dict[int, bytes]],
                      st: StateChunk) -> tuple[RigChunk | None, LoadChunk | None]:
        """The rig pressures and the loads of the samples, for the Rerun log (``None`` where not subscribed)."""
        rig = loads = None
        if self._i_press >= 0:
            js = [self.dec_press.decode(raws[self._i_press]) for _, raws in samples]
            rig = RigChunk(st.stamp_ns, st.t_s, st.crank_rad, st.omega_rad_s, js[0].names,
                           np.array([j.position for j in js], dtype=np.float64))
        raw_loads = [raws[self._i_loads] for _, raws in samples] if self._i_loads >= 0 else \
            [rec[LOADS] for rec in recs] if self.blocks and all(LOADS in rec for rec in recs) else None
        if raw_loads:
            loads = outputs.loads_from_wrench(st.stamp_ns, st.t_s, st.crank_rad, st.omega_rad_s,
                                              np.array([WrenchCodec.decode(r)[1] for r in raw_loads]),
                                              self.design.wrap.phi_ie_rad)
        return rig, loads

    def _publish_events(self, ns: int, events: list[ContactEvent]) -> bytes:
        """Publish the episodes that ended at this sample (one DiagnosticArray); returns its bytes."""
        from orbiter_ros.adapters.results import contact_events_cdr

        for ev in events:
            self.health.count(f"events_{ev.family}")
        raw = contact_events_cdr(ns, events)  # level OK (0) per episode
        self.emit(self.pub_events, raw)
        return raw

    def _on_end_of_stream(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``/monitor/end_of_stream``: the contact episodes still open are closed at the last sample and published
        (``/orbiter/events``, the record block, the Rerun log), as the offline replay closes them at the end of a
        bag (``MonitorStage.finish``); the detector starts afresh for a next stream."""
        self.flush_pending()
        ns = self._last_ns
        n = self._close_episodes()
        response.success = True
        response.message = outputs.end_of_stream_reply(n, ns)
        return response

    def _close_episodes(self) -> int:
        """Close the contact episodes still open at the last sample processed and publish them (the events topic,
        the record block, the Rerun log); the detector starts afresh. Returns how many."""
        events = self.stage.finish()  # none without a sample processed (then no stamp either)
        ns = self._last_ns
        if events and ns is not None:
            raw = self._publish_events(ns, events)
            if self.block is not None:  # after the samples' records still held, in one block
                self.block.add(EVENTS, raw)
                self.emit(self.block_pub, self.block.take())
            if self.rerun is not None:
                self.rerun.log.log_events(events)
        return len(events)

    restart_note = "the contact episodes still open are closed at the last sample, and detection starts over"

    def reset_stream(self) -> None:
        self._close_episodes()
        self._last_ns = None

    def close(self) -> None:
        if self.rerun is not None and (warning := self.rerun.close()) is not None:
            # after a signal the context is shut down: a logger without the node's rosout publisher (whose
            # publish would fail, and rcl say so)
            log = self.get_logger() if rclpy.ok() else rclpy.logging.get_logger(f"{self.get_name()}.rerun")
            log.warning(warning)


def main(argv: list[str] | None = None) -> int:
    """Console script ``monitor [--ros-args -p design_file:=FILE -p rerun:=spawn]``."""
    return run_node(Monitor, "monitor", argv)


if __name__ == "__main__":
    sys.exit(main())
