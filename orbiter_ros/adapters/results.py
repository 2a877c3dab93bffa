"""The results bag (MCAP, ``rosbags``): the node suite's output topics, written offline.

``orbiter replay`` writes the same topics, types, channel names and values as the ROS node suite
publishes (``orbiter_ros.outputs``), so Foxglove/PlotJuggler users see one format either way.
Messages are serialised in blocks from byte templates (the fixed layout of each topic), which
is what lets the offline replay run far faster than real time; ``test/test_replay.py`` reads the
bag back with ``rosbags``' own deserialiser and compares every value with the pipeline's.

The per-sample messages of a chunk are also *written* as one block (:class:`_McapBlockWriter`):
``rosbags``' MCAP writer has no batched path and spends ~4 µs per message building the MCAP
Message record in Python; the block writer builds the same records with numpy and hands them to
the writer's open chunk in one ``write``, keeping its chunk index, statistics and chunk roll-over
exactly as the per-message path would (the files are byte-identical: checked in
``test/test_replay.py``). It falls back to the per-message path for any other storage.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orbiter_ros import outputs
from orbiter_ros.adapters.bag import BagWriter, _js_build, mcap_chunks_supported, mcap_close_chunk
from orbiter_ros.errors import InputDataError
from orbiter_ros.records import FAMILIES, ContactEvent, LoadChunk, MonitorChunk, StateChunk


def _stamp_bytes(st: NDArray[np.int64]) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    sec = st // 1_000_000_000
    return (sec.astype("<i4").view(np.uint8).reshape(-1, 4),
            (st - sec * 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4))


def diagnostic_array_cdr(stamp_ns: int, frame_id: str,
                         statuses: Sequence[tuple[int, str, str, str, Sequence[tuple[str, str]]]]) -> bytes:
    """CDR (little endian) of a ``diagnostic_msgs/DiagnosticArray``: header, then per status ``(level,
    name, message, hardware_id, key-values)``; the bytes of rosbags' ``serialize_cdr`` (checked in
    ``test/test_replay.py``), without building message objects."""
    strings: list[str] = []
    for _, name, message, hw, kv in statuses:
        strings += (name, message, hw)
        for k, v in kv:
            strings += (k, v)
    return statuses_cdr(stamp_ns, frame_id, [st[0] for st in statuses], [len(st[4]) for st in statuses], strings)


def statuses_cdr(stamp_ns: int, frame_id: str, levels: Sequence[int], n_values: Sequence[int],
                 strings: Sequence[str]) -> bytes:
    """:func:`diagnostic_array_cdr` from flat lists: status ``i`` has level ``levels[i]`` and ``n_values[i]``
    key-values; ``strings`` holds, status after status, name, message, hardware id, then key, value, ...

    All strings joined and encoded at once, their bytes placed by a compiled loop (:mod:`._cdr`; 0.36 ms for the
    519 episodes of a bundled 2 s bag, ~9,000 strings, against 1.7 ms with numpy's fancy indexing and ~0.6 µs a
    string piece by piece in Python). CDR, counted after the 4-byte encapsulation header: a string is a uint32 length
    (aligned to 4; length includes the NUL), its UTF-8 bytes and a NUL; a status starts with its level byte
    (no alignment), its key-value count is a uint32; nothing pads the end of the message.
    """
    pk = struct.pack
    head = bytearray(b"\x00\x01\x00\x00")
    sec = stamp_ns // 1_000_000_000
    head += pk("<iI", sec, stamp_ns - sec * 1_000_000_000)
    e = frame_id.encode()
    head += pk("<I", len(e) + 1) + e + b"\x00"
    head += bytes(-(len(head) - 4) % 4)
    head += pk("<I", len(levels))
    ns = len(levels)
    if ns == 0:
        return bytes(head)
    nkv = np.asarray(n_values, dtype=np.int64)
    per = 4 + 2 * nkv  # pieces per status: name, message, hardware id, the count, the key-value strings
    if len(strings) != int(per.sum()) - ns:
        raise ValueError(f"statuses_cdr: {len(strings)} strings for {ns} statuses with {int(nkv.sum())} key-values")
    blob = np.frombuffer(("\x00".join(strings) + "\x00").encode(), dtype=np.uint8)
    ends = np.flatnonzero(blob == 0)
    if len(ends) != len(strings):
        raise ValueError("statuses_cdr: a string holds a NUL character")
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    from orbiter_ros.adapters._cdr import status_bytes

    out = np.zeros(len(head) + len(blob) + 8 * len(strings) + 8 * ns, dtype=np.uint8)  # >= the message
    n = status_bytes(np.frombuffer(bytes(head), dtype=np.uint8), blob, starts.astype(np.int64),
                     (ends - starts).astype(np.int64), np.asarray(levels, dtype=np.int64), nkv, out)
    return out[:n].tobytes()


def warm_up_cdr() -> None:
    """Load :func:`statuses_cdr`'s compiled assembly now (5 ms from numba's cache), with the array types it passes:
    in a set-up, not at the first contact episode."""
    statuses_cdr(0, "", [0], [0], ("", "", ""))


def contact_events_cdr(stamp_ns: int, events: Sequence[ContactEvent]) -> bytes:
    """The ``/orbiter/events`` DiagnosticArray (one OK status per episode, :func:`outputs.event_strings`; no frame)."""
    strings: list[str] = []
    add = strings.extend
    for ev in events:
        add(outputs.event_strings(ev))
    n = len(events)
    return statuses_cdr(stamp_ns, "", [0] * n, [len(outputs.EVENT_KEYS)] * n, strings)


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


_MCAP_CHUNK_BYTES = 2**20
"""rosbags' ``McapWriter.write`` closes its open chunk after the message that takes it past this size."""
_MCAP_MESSAGE_OP = 0x05
_MCAP_MSG_HEAD = 1 + 8 + 2 + 4 + 8 + 8
"""MCAP Message record head: opcode, record length, channel id, sequence, log time, publish time."""


class _McapBlockWriter:
    """Blocks of serialised messages, sample-major, into rosbags' MCAP storage (same bytes as ``write``).

    ``writer``: an open ``rosbags.rosbag2.Writer``. Use :meth:`supported` first: it requires the MCAP
    storage plugin with chunk (not per-message) compression, the layout of rosbags 0.11.
    """

    def __init__(self, writer: Any) -> None:
        self.w = writer
        self.storage = writer.storage
        st = self.storage
        st.close_chunk = lambda: mcap_close_chunk(st)  # (as BagWriter's) its message index takes the blocks

    @staticmethod
    def supported(writer: Any) -> bool:
        st = getattr(writer, "storage", None)
        return (mcap_chunks_supported(writer) and all(hasattr(st, a) for a in ("channel_stats", "message_start_time"))
                and all(hasattr(writer, a) for a in ("counts", "min_timestamp", "max_timestamp", "connections")))

    def write(self, conns: Sequence[Any], stamp_ns: NDArray[np.int64], bufs: Sequence[NDArray[np.uint8]]) -> None:
        """Write ``len(stamp_ns)`` samples; sample ``i`` is ``bufs[k][i]`` on ``conns[k]`` for each ``k``, in order."""
        for c in conns:
            if c not in self.w.connections:
                raise InputDataError(f"results bag: unknown connection {c.topic}")
        n, nk = len(stamp_ns), len(conns)
        if n == 0:
            return
        rec = [_MCAP_MSG_HEAD + b.shape[1] for b in bufs]
        ts8 = np.ascontiguousarray(stamp_ns, dtype="<u8").view(np.uint8).reshape(n, 8)
        R = np.empty((n, sum(rec)), dtype=np.uint8)
        off = 0
        for c, b, r in zip(conns, bufs, rec, strict=True):
            R[:, off] = _MCAP_MESSAGE_OP
            R[:, off + 1:off + 9] = np.frombuffer(struct.pack("<Q", r - 9), dtype=np.uint8)
            R[:, off + 9:off + 11] = np.frombuffer(struct.pack("<H", c.id), dtype=np.uint8)
            R[:, off + 11:off + 15] = 0
            R[:, off + 15:off + 23] = ts8
            R[:, off + 23:off + 31] = ts8
            R[:, off + 31:off + r] = b
            off += r
        flat = R.reshape(-1).data
        size = np.tile(np.asarray(rec, dtype=np.int64), n)
        ends = np.cumsum(size)
        starts = ends - size
        msg_ts = np.repeat(np.asarray(stamp_ns, dtype=np.int64), nk)
        m = n * nk
        j = 0
        while j < m:
            tell = self.storage.chunk.bio.tell()
            # the per-message writer closes the chunk after the first message ending past the limit
            i = int(np.searchsorted(ends, _MCAP_CHUNK_BYTES - tell + starts[j], side="right"))
            k = min(i + 1, m)
            self._span(conns, flat, starts, ends, msg_ts, j, k, tell)
            if i < m:
                self.storage.close_chunk()
            j = k

    def _span(self, conns: Sequence[Any], flat: memoryview, starts: NDArray[np.int64], ends: NDArray[np.int64],
              msg_ts: NDArray[np.int64], j: int, k: int, tell: int) -> None:
        st, w, nk = self.storage, self.w, len(conns)
        ch = st.chunk
        ch.bio.write(flat[int(starts[j]):int(ends[k - 1])])
        offs = starts[j:k] - starts[j] + tell
        ts = msg_ts[j:k]
        lo, hi = int(ts.min()), int(ts.max())
        ch.message_start_time = min(lo, ch.message_start_time)
        ch.message_end_time = max(hi, ch.message_end_time)
        st.message_start_time = min(lo, st.message_start_time)
        st.message_end_time = max(hi, st.message_end_time)
        w.min_timestamp = min(lo, w.min_timestamp)
        w.max_timestamp = max(hi, w.max_timestamp)
        first = j % nk
        for s0 in range(nk):  # in the order of first appearance in the chunk, as the chunk index lists them
            c = conns[(first + s0) % nk]
            tq, oq = ts[s0::nk], offs[s0::nk]
            if tq.size:  # (log time, offset) rows, as rosbags' per-message (ts, offset) tuples
                ch.msgs[c.id].append(np.column_stack([tq, oq]).astype("<u8"))
                st.channel_stats[c.id] += int(tq.size)
                w.counts[c.id] += int(tq.size)


RESULTS_ZSTD_LEVEL = 1
"""zstd level of the results bag's MCAP chunks (rosbags' default is 3): 1.3 ms/MB instead of 2.2 on the
replay's messages, compression ratio 3.7 instead of 3.9."""


class ResultsBag:
    """Writes the output topics of the node suite for chunks of samples (sample-major order)."""

    def __init__(self, path: str | Path, with_measured: bool, custom_data: dict[str, str] | None = None,
                 *, batched: bool = True) -> None:
        self.path = Path(path)
        self.w = BagWriter(self.path, "mcap", custom_data=custom_data or {"producer": "orbiter replay"})
        self.w.__enter__()
        st: Any = getattr(self.w._w, "storage", None)
        if st is not None and getattr(st, "compression", "") == "zstd":  # 1.3 ms/MB at level 1, 2.2 at 3
            st.compressor = functools.partial(st.compressor, level=RESULTS_ZSTD_LEVEL)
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
        self._block = _McapBlockWriter(self.w._w) if batched and _McapBlockWriter.supported(self.w._w) else None
        warm_up_cdr()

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
        cl, cs, cc, cw = (self.conn[t] for t in (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC,
                                                 outputs.WOBBLE_TOPIC))
        if self._block is not None:
            self._block.write((cl, cs, cc, cw), st, (b_l, b_s, b_c, b_w))
        else:
            self._write_each(st, (cl, cs, cc, cw), (b_l, b_s, b_c, b_w))
        self.messages += 4 * n
        if mon.events:
            self.write_events(int(st[-1]), mon.events)

    def _write_each(self, st: NDArray[np.int64], conns: tuple[Any, ...], bufs: tuple[NDArray[np.uint8], ...]) -> None:
        """The per-message path (rosbags' ``Writer.write`` per message)."""
        w = self.w
        cl, cs, cc, cw = conns
        b_l, b_s, b_c, b_w = bufs
        for i in range(len(st)):
            t = int(st[i])
            w.write_raw(cl, t, b_l[i].tobytes())
            w.write_raw(cs, t, b_s[i].tobytes())
            w.write_raw(cc, t, b_c[i].tobytes())
            w.write_raw(cw, t, b_w[i].tobytes())

    def write_events(self, stamp_ns: int, events: list[ContactEvent]) -> None:
        """One DiagnosticArray with a status per finished contact episode (:func:`contact_events_cdr`)."""
        self.w.write_raw(self.conn[outputs.EVENTS_TOPIC], stamp_ns, contact_events_cdr(stamp_ns, events))
        self.messages += 1

    def close(self) -> None:
        self.w.__exit__(None, None, None)


# --------------------------------------------------------------------------------------------
# Reading a results bag back (``orbiter suite``'s report; any results bag of this contract)
# --------------------------------------------------------------------------------------------
RESULTS_TOPICS = (outputs.LOADS_TOPIC, outputs.STATE_TOPIC, outputs.CONTACT_TOPIC, outputs.WOBBLE_TOPIC)
"""The per-sample topics of a results bag, one message per rig sample each."""


def _decode_joint_states(raws: Sequence[bytes], where: str) -> tuple[NDArray[np.int64], tuple[str, ...],
                                                                    NDArray[np.float64], NDArray[np.float64],
                                                                    NDArray[np.float64]]:
    """Stamps (ns), names, positions, velocities and efforts of serialised JointStates of one topic (one layout:
    numpy views; otherwise ``rosbags``' deserialiser, message by message)."""
    from orbiter_ros.adapters.bag import _js_parse_layout, block_f8, block_stamps_ns, typestore

    n = len(raws)
    lay = _js_parse_layout(raws[0]) if n else None
    if lay is not None and all(len(r) == lay.size and r[12:lay.prefix_end] == raws[0][12:lay.prefix_end]
                               for r in raws):
        a = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, lay.size)
        return (block_stamps_ns(a), lay.names, block_f8(a, lay.pos_off, lay.n_pos), block_f8(a, lay.vel_off, lay.n_vel),
                block_f8(a, lay.eff_off, lay.n_eff))
    ts = typestore()
    msgs = []
    for i, raw in enumerate(raws):
        try:
            msgs.append(ts.deserialize_cdr(raw, outputs.JOINT_STATE))
        except Exception as e:
            raise InputDataError(f"{where}: message {i}: cannot decode JointState ({type(e).__name__})") from None
    names = tuple(msgs[0].name) if msgs else ()
    if any(tuple(m.name) != names for m in msgs):
        raise InputDataError(f"{where}: the channel names change between messages")

    def col(field_: str) -> NDArray[np.float64]:
        rows = [np.asarray(getattr(m, field_), dtype=np.float64) for m in msgs]
        k = {len(r) for r in rows}
        if len(k) > 1:
            raise InputDataError(f"{where}: {field_} has {sorted(k)} entries in different messages")
        return np.array(rows).reshape(n, k.pop() if k else 0)

    st = np.array([int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec) for m in msgs],
                  dtype=np.int64)
    return st, names, col("position"), col("velocity"), col("effort")


def _decode_wrenches(raws: Sequence[bytes], where: str) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Stamps (ns) and ``(force x, y, z, torque x, y, z)`` of serialised WrenchStamped messages."""
    from orbiter_ros.adapters.bag import _align, block_f8, block_stamps_ns, typestore

    n = len(raws)
    if n and len(raws[0]) >= 16:
        (flen,) = struct.unpack_from("<I", raws[0], 12)
        off = _align(16 + flen, 8)
        if all(len(r) == off + 48 and r[12:16 + flen] == raws[0][12:16 + flen] for r in raws):
            a = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, off + 48)
            return block_stamps_ns(a), block_f8(a, off, 6)
    ts = typestore()
    st = np.empty(n, dtype=np.int64)
    f6 = np.empty((n, 6))
    for i, raw in enumerate(raws):
        try:
            m = ts.deserialize_cdr(raw, outputs.WRENCH)
        except Exception as e:
            raise InputDataError(f"{where}: message {i}: cannot decode WrenchStamped ({type(e).__name__})") from None
        st[i] = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
        w = m.wrench
        f6[i] = (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
    return st, f6


def events_of(raw: bytes, where: str) -> list[ContactEvent]:
    """The contact episodes of one ``/orbiter/events`` DiagnosticArray (its statuses' key-values, SI units)."""
    from orbiter_ros.adapters.bag import typestore

    try:
        m = typestore().deserialize_cdr(raw, outputs.DIAGNOSTIC_ARRAY)
        out = []
        for st in m.status:
            kv = {v.key: v.value for v in st.values}
            out.append(ContactEvent(kv["family"], float(kv["onset_t_s"]), float(kv["onset_crank_rad"]),
                                    float(kv["release_t_s"]), float(kv["release_crank_rad"]),
                                    float(kv["peak_force_N"])))
    except (KeyError, ValueError) as e:
        raise InputDataError(f"{where}: a contact episode without its {e} value") from None
    except Exception as e:
        raise InputDataError(f"{where}: cannot decode DiagnosticArray ({type(e).__name__})") from None
    return out


def iter_results(path: str | Path, t0_ns: int, phi_ie_rad: float, chunk_samples: int = 4096) -> Iterator[
        tuple[LoadChunk, StateChunk, MonitorChunk]]:
    """A results bag read back as the pipeline's chunks, ``chunk_samples`` samples at a time (memory bounded by
    that): loads, state and monitor, each contact episode in a monitor chunk at or after its message's stamp.
    ``t0_ns``: the stamp of the run's first sample (``t_s`` counts from it, as in the replay); ``phi_ie_rad``: the
    design's wrap end angle (the loads' radial and tangential parts, :func:`outputs.loads_from_wrench`).

    The four per-sample topics must hold the same stamps in the same order (InputDataError naming the topic and
    sample otherwise: e.g. a recording that lost samples).
    """
    from orbiter_ros.adapters.bag import header_stamp_ns, iter_raw

    p = Path(path)
    pend: dict[str, list[bytes]] = {t: [] for t in RESULTS_TOPICS}
    events: list[tuple[int, list[ContactEvent]]] = []
    done = 0

    def chunk(n: int) -> tuple[LoadChunk, StateChunk, MonitorChunk]:
        nonlocal done
        raws = {t: pend[t][:n] for t in RESULTS_TOPICS}
        for t in RESULTS_TOPICS:
            del pend[t][:n]
        st, s_names, pos, vel, eff = _decode_joint_states(raws[outputs.STATE_TOPIC], f"{p}: {outputs.STATE_TOPIC}")
        if s_names != outputs.STATE_CHANNELS:
            raise InputDataError(f"{p}: {outputs.STATE_TOPIC}: channels {list(s_names)}, expected "
                                 f"{list(outputs.STATE_CHANNELS)}")
        cst, c_names, gap, npts, force = _decode_joint_states(raws[outputs.CONTACT_TOPIC],
                                                               f"{p}: {outputs.CONTACT_TOPIC}")
        wst, w_names, wob, _, _ = _decode_joint_states(raws[outputs.WOBBLE_TOPIC], f"{p}: {outputs.WOBBLE_TOPIC}")
        lst, f6 = _decode_wrenches(raws[outputs.LOADS_TOPIC], f"{p}: {outputs.LOADS_TOPIC}")
        for topic, other in ((outputs.CONTACT_TOPIC, cst), (outputs.WOBBLE_TOPIC, wst), (outputs.LOADS_TOPIC, lst)):
            if not np.array_equal(other, st):
                i = int(np.flatnonzero(other != st)[0])
                raise InputDataError(f"{p}: {topic}: sample {done + i} has stamp {int(other[i])} ns where "
                                     f"{outputs.STATE_TOPIC} has {int(st[i])} ns (a recording that lost samples?)")
        if c_names != tuple(FAMILIES):
            raise InputDataError(f"{p}: {outputs.CONTACT_TOPIC}: families {list(c_names)}, expected {list(FAMILIES)}")
        t_s = (st - t0_ns).astype(np.float64) * 1e-9
        crank, omega = pos[:, 3], vel[:, 3]
        loads = outputs.loads_from_wrench(st, t_s, crank, omega, f6, phi_ie_rad)
        state = StateChunk(st, t_s, crank, omega, pos[:, :3], vel[:, :3], eff[:, :3], force, gap,
                           np.rint(npts).astype(np.int64))
        col = {nm: wob[:, j] for j, nm in enumerate(w_names)}
        missing = [c for c in outputs.WOBBLE_CHANNELS if c not in col]
        if missing:
            raise InputDataError(f"{p}: {outputs.WOBBLE_TOPIC}: no channel(s) {', '.join(missing)}")
        has_m = all(c in col for c in outputs.MEASURED_CHANNELS)
        mq = np.column_stack([col[c] for c in outputs.MEASURED_CHANNELS[:3]]) if has_m else None
        eq = np.column_stack([col[c] for c in outputs.MEASURED_CHANNELS[3:]]) if has_m else None
        last = int(st[-1])
        evs = [e for s_ns, es in events if s_ns <= last for e in es]
        events[:] = [(s_ns, es) for s_ns, es in events if s_ns > last]
        mon = MonitorChunk(st, t_s, crank, col["tilt_rad"], col["tilt_direction_rad"], col["z_o_m"], mq, eq, evs)
        done += n
        return loads, state, mon

    for topic, _log, raw in iter_raw(p, (*RESULTS_TOPICS, outputs.EVENTS_TOPIC)):
        if topic == outputs.EVENTS_TOPIC:
            events.append((header_stamp_ns(raw), events_of(raw, f"{p}: {outputs.EVENTS_TOPIC}")))
            continue
        pend[topic].append(raw)
        if min(len(v) for v in pend.values()) >= chunk_samples:
            yield chunk(chunk_samples)
    left = {t: len(v) for t, v in pend.items()}
    if len(set(left.values())) > 1:
        raise InputDataError(f"{p}: the per-sample topics have different message counts at the end: "
                             + ", ".join(f"{t} {done + k}" for t, k in left.items()))
    if left[outputs.STATE_TOPIC]:
        yield chunk(left[outputs.STATE_TOPIC])
    if events:  # episodes stamped after the last sample (the end of the stream's): with it
        raise InputDataError(f"{p}: {outputs.EVENTS_TOPIC}: episodes stamped after the last sample")
