"""The results bag (MCAP, ``rosbags``): the node suite's output topics, written offline.

``orbiter replay`` writes the same topics, types, channel names and values as the ROS node suite
publishes (``orbiter_ros.outputs``), so Foxglove/PlotJuggler users see one format either way.
Messages are serialised in blocks from byte templates (the fixed layout of each topic), which
is what lets the offline replay run far faster than real time; the templates are checked
against ``rosbags``' own serialiser in ``test/test_results_bag.py``.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orbiter_ros import outputs
from orbiter_ros.adapters.bag import BagWriter, _js_build, typestore
from orbiter_ros.errors import InputDataError
from orbiter_ros.records import FAMILIES, ContactEvent, LoadChunk, MonitorChunk, StateChunk


def _stamp_bytes(st: NDArray[np.int64]) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    sec = st // 1_000_000_000
    return (sec.astype("<i4").view(np.uint8).reshape(-1, 4),
            (st - sec * 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4))


class _JointStateBlock:
    """JointState template with position, velocity and effort all of the channel count."""

    def __init__(self, frame_id: str, names: tuple[str, ...]) -> None:
        self.template, self.lay = _js_build(frame_id, names, len(names), len(names))

    def serialize(self, st: NDArray[np.int64], pos: NDArray[np.float64], vel: NDArray[np.float64],
                  eff: NDArray[np.float64]) -> NDArray[np.uint8]:
        n, lay = len(st), self.lay
        buf = np.frombuffer(self.template * n, dtype=np.uint8).reshape(n, lay.size).copy()
        buf[:, 4:8], buf[:, 8:12] = _stamp_bytes(st)
        for off, k, a in ((lay.pos_off, lay.n_pos, pos), (lay.vel_off, lay.n_vel, vel), (lay.eff_off, lay.n_eff, eff)):
            arr = np.ascontiguousarray(np.asarray(a, dtype="<f8").reshape(n, k))
            buf[:, off:off + 8 * k] = arr.view(np.uint8).reshape(n, -1)
        return buf


class _WrenchBlock:
    """WrenchStamped template: header, then force xyz and torque xyz (float64, 8-aligned)."""

    def __init__(self, frame_id: str) -> None:
        fid = frame_id.encode() + b"\x00"
        b = bytearray(b"\x00\x01\x00\x00") + b"\x00" * 8 + struct.pack("<I", len(fid)) + fid
        rel = len(b) - 4
        b += b"\x00" * ((-rel) % 8)
        self.off = len(b)
        b += b"\x00" * 48
        self.template = bytes(b)

    def serialize(self, st: NDArray[np.int64], f6: NDArray[np.float64]) -> NDArray[np.uint8]:
        n = len(st)
        buf = np.frombuffer(self.template * n, dtype=np.uint8).reshape(n, len(self.template)).copy()
        buf[:, 4:8], buf[:, 8:12] = _stamp_bytes(st)
        buf[:, self.off:self.off + 48] = np.ascontiguousarray(np.asarray(f6, "<f8").reshape(n, 6)).view(
            np.uint8).reshape(n, -1)
        return buf


class ResultsBag:
    """Writes the output topics of the node suite for chunks of samples (sample-major order)."""

    def __init__(self, path: str | Path, with_measured: bool, custom_data: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.w = BagWriter(self.path, "mcap", custom_data=custom_data or {"producer": "orbiter replay"})
        self.w.__enter__()
        self.with_measured = with_measured
        ty = {t.name: t.msgtype for t in outputs.OUTPUT_TOPICS}
        self.conn = {t: self.w.add_topic(t, ty[t]) for t in (outputs.LOADS_TOPIC, outputs.STATE_TOPIC,
                                                              outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC,
                                                              outputs.EVENTS_TOPIC)}
        self._wrench = _WrenchBlock(outputs.ORBITER_FRAME)
        self._state = _JointStateBlock(outputs.ORBITER_FRAME, outputs.STATE_CHANNELS)
        self._contact = _JointStateBlock(outputs.ORBITER_FRAME, FAMILIES)
        wn = outputs.wobble_names(with_measured)
        self._wobble_tmpl, self._wobble_lay = _js_build(outputs.ORBITER_FRAME, wn, 0, 0)
        self.messages = 0

    def write(self, loads: LoadChunk, state: StateChunk, mon: MonitorChunk) -> None:
        """Write N samples of loads, state, contact and wobble (and their events)."""
        st = state.stamp_ns
        n = len(st)
        if not (len(loads) == n == len(mon)):
            raise InputDataError("results bag: loads, state and monitor chunks differ in length")
        b_l = self._wrench.serialize(st, outputs.wrench_fields(loads))
        b_s = self._state.serialize(st, *outputs.state_fields(state))
        gp, gv, ge = outputs.contact_fields(state)
        b_c = self._contact.serialize(st, gp, gv, ge)
        wob = outputs.wobble_fields(mon)
        lay = self._wobble_lay
        b_w = np.frombuffer(self._wobble_tmpl * n, dtype=np.uint8).reshape(n, lay.size).copy()
        b_w[:, 4:8], b_w[:, 8:12] = _stamp_bytes(st)
        b_w[:, lay.pos_off:lay.pos_off + 8 * lay.n_pos] = np.ascontiguousarray(wob, "<f8").view(np.uint8).reshape(n, -1)
        w = self.w
        cl, cs, cc, cw = (self.conn[t] for t in (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC,
                                                 outputs.WOBBLE_TOPIC))
        for i in range(n):
            t = int(st[i])
            w.write_raw(cl, t, b_l[i].tobytes())
            w.write_raw(cs, t, b_s[i].tobytes())
            w.write_raw(cc, t, b_c[i].tobytes())
            w.write_raw(cw, t, b_w[i].tobytes())
        self.messages += 4 * n
        if mon.events:
            self.write_events(int(st[-1]), mon.events)

    def write_events(self, stamp_ns: int, events: list[ContactEvent]) -> None:
        """One DiagnosticArray with a status per finished contact episode."""
        ts = typestore()
        DA = ts.types["diagnostic_msgs/msg/DiagnosticArray"]
        DS = ts.types["diagnostic_msgs/msg/DiagnosticStatus"]
        KV = ts.types["diagnostic_msgs/msg/KeyValue"]
        Hdr = ts.types["std_msgs/msg/Header"]
        Time = ts.types["builtin_interfaces/msg/Time"]
        stat: list[Any] = []
        for ev in events:
            name, msg, kv = outputs.event_status(ev)
            stat.append(DS(level=0, name=name, message=msg, hardware_id="orbiter_ros",
                           values=[KV(key=k, value=v) for k, v in kv]))
        arr = DA(header=Hdr(stamp=Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                            frame_id=""), status=stat)
        self.w.write_message(self.conn[outputs.EVENTS_TOPIC], stamp_ns, arr)
        self.messages += 1

    def close(self) -> None:
        self.w.__exit__(None, None, None)
