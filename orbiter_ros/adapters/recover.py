"""Recover the complete part of an MCAP recording cut short (the recorder killed, the rig PC's power lost).

rosbag2 writes an MCAP file's summary, footer and end magic only when the recording is closed; a file cut
short has none of them and ``rosbags`` refuses it. The records before the cut are still whole: this module
reads them in file order with the ``mcap`` library's :class:`~mcap.stream_reader.StreamReader` (which needs
no summary), stops at the first record that is incomplete, out of its chunk's bounds or fails its CRC (the chunks'
records are framed here: ``mcap``'s own ``breakup_chunk`` ends a chunk silently at a damaged record, and the rest
of the file then reads as complete), and writes every message read
(raw CDR bytes, log times, topics and message types as recorded) to a new rosbag2 bag with
:class:`orbiter_ros.adapters.bag.BagWriter`. Nothing ROS-specific is needed: no rclpy, no rosbag2.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orbiter_ros.adapters.bag import BagWriter, header_stamp_ns
from orbiter_ros.contract import CHAMBER_PRESSURES_TOPIC, CRANK_TOPIC, PRESSURES_TOPIC, PROBES_TOPIC
from orbiter_ros.errors import InputDataError


@dataclass
class Recovered:
    """What :func:`recover_mcap` read: messages per topic, first/last log time (ns), where it stopped."""

    source: Path
    bag: Path
    topics: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    bytes_read: int = 0
    bytes_total: int = 0
    stopped: str | None = None  # why the rest could not be read (None: the file was read to its end)
    dropped: int = 0  # rig messages of the last sample(s) whose other rig topics the cut took
    damaged_chunk_at: int | None = None  # the byte of the chunk where it stopped, when the damage is inside one
    damaged_chunk_kept: int = 0  # that chunk's messages read before the damage (copied, less ``dropped``)

    @property
    def messages(self) -> int:
        return sum(self.topics.values())

    def line(self) -> str:
        """One line for the terminal."""
        span = (self.end_ns - self.start_ns) * 1e-9 if self.messages else 0.0
        if self.stopped and self.damaged_chunk_at is not None:
            kept = (f"its {self.damaged_chunk_kept} message(s) before the damage are read" if
                    self.damaged_chunk_kept else "none of its messages is read")
            rest = (f"the chunk at byte {self.damaged_chunk_at} is damaged ({self.stopped}): {kept}, nothing after "
                    f"{'them' if self.damaged_chunk_kept else 'it'} ({self.bytes_total - self.damaged_chunk_at} of "
                    f"{self.bytes_total} bytes from that chunk on)")
        elif self.stopped:
            rest = (f"the rest ({self.bytes_total - self.bytes_read} of {self.bytes_total} bytes, from byte "
                    f"{self.bytes_read}) is cut short or damaged ({self.stopped})")
        else:
            rest = "the file was complete"
        drop = (f"; {self.dropped} message(s) of the last sample(s), which the cut left without all their rig "
                "topics, left out" if self.dropped else "")
        return (f"recovered {self.messages} messages on {len(self.topics)} topic(s), {span:.3f} s of recording, "
                f"from {self.source} into {self.bag}; {rest}{drop}")


def mcap_file(path: Path) -> Path:
    """The one ``.mcap`` file of ``path`` (a bag folder, with or without metadata.yaml, or the file itself)."""
    if not path.exists():
        raise InputDataError(f"{path}: no such bag")
    if path.is_file():
        if path.suffix != ".mcap":
            raise InputDataError(f"{path}: not an MCAP file (recover reads .mcap recordings; a sqlite3 .db3 bag "
                                 "is not cut short the same way: try 'sqlite3 FILE .recover')")
        return path
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        found = ", ".join(f.name for f in files) if files else "none"
        raise InputDataError(f"{path}: recover needs a bag folder with one .mcap file (found: {found}); give the "
                             "file itself")
    return files[0]


PROGRESS_EVERY_B = 4 << 20
"""Bytes between two calls of :func:`recover_mcap`'s ``progress``."""
RIG_TOPICS = (CRANK_TOPIC, PRESSURES_TOPIC, CHAMBER_PRESSURES_TOPIC, PROBES_TOPIC)
"""The rig contract's per-sample topics: a sample is whole when each of them present has its message."""


def recover_mcap(src: str | Path, dst: str | Path, progress: Callable[[int], None] | None = None) -> Recovered:
    """Copy every complete message of the MCAP recording ``src`` (a bag folder or an ``.mcap`` file) into a new
    rosbag2 MCAP bag ``dst`` (a folder that must not exist), less the last sample(s) some of whose rig topics
    the cut took (``Recovered.dropped``), so that the new bag keeps the rig contract. Two passes over the file:
    the first finds where it stops being readable and each rig topic's last header stamp, the second writes.
    ``progress(bytes_done)`` is called every ~4 MB, with the bytes read over both passes (up to twice the
    size). Raises :class:`InputDataError` when not one message is whole (``dst`` is then not created)."""
    from rosbags.typesys import Stores, get_typestore

    f_in = mcap_file(Path(src))
    out = Recovered(source=Path(src), bag=Path(dst), bytes_total=f_in.stat().st_size)
    if out.bag.exists():
        raise InputDataError(f"{out.bag}: exists already; not overwriting (choose another OUT)")
    last: dict[str, bytes] = {}  # each rig topic's last whole message
    n_whole = 0
    for ch, _sc, m in _whole_messages(f_in, out, progress, 0):
        n_whole += 1
        if ch.topic in RIG_TOPICS:
            last[ch.topic] = m.data
    if not n_whole:
        raise InputDataError(f"{f_in}: not one complete message to recover"
                             + (f" (stopped at byte {out.bytes_read}: {out.stopped})" if out.stopped else ""))
    # the last stamp every rig topic reached
    cut_ns = min(header_stamp_ns(raw) for raw in last.values()) if last else None
    conns: dict[int, Any] = {}
    store = get_typestore(Stores.ROS2_JAZZY)  # this recovery's own: the recording's unknown types go in it
    with BagWriter(out.bag, custom_data=_custom_data(Path(src), f_in)) as w:
        for ch, sc, m in _whole_messages(f_in, out, progress, out.bytes_total):  # stops where the first pass did
            if cut_ns is not None and ch.topic in RIG_TOPICS and header_stamp_ns(m.data) > cut_ns:
                out.dropped += 1
                continue
            if ch.id not in conns:
                conns[ch.id] = _connection(w, ch, sc, store)
            try:
                w.write_raw(conns[ch.id], m.log_time, m.data)
            except OSError as e:
                raise InputDataError(f"{out.bag}: cannot write the recovered bag ({e.strerror or e})") from None
            out.topics[ch.topic] = out.topics.get(ch.topic, 0) + 1
            out.start_ns = m.log_time if out.messages == 1 else min(out.start_ns, m.log_time)
            out.end_ns = max(out.end_ns, m.log_time)
    return out


class DamagedChunkError(ValueError):
    """A chunk whose records do not fit it: a length that runs past its end, or stray bytes."""


def _chunk_records(chunk: Any, at: int) -> Iterator[Any]:
    """The Schema, Channel and Message records of an MCAP ``chunk`` (the file's byte ``at``), in order; its CRC
    checked when it has one. Each record must end inside the chunk and be read to its length (else
    :class:`DamagedChunkError`, after the records before it)."""
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import get_chunk_data_stream

    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    while stream.count < n:
        left = n - stream.count
        if left < 9:
            raise DamagedChunkError(f"{left} stray byte(s) at the end of the chunk at byte {at}")
        opcode, length = stream.read1(), stream.read8()
        start = stream.count
        if length > n - start or (opcode == Opcode.MESSAGE and length < 22):
            raise DamagedChunkError(f"a record of {length} bytes at byte {start - 9} of the chunk at byte {at}, "
                                    f"which has {n - start} left")
        rec: Any = None
        if opcode == Opcode.MESSAGE:
            rec = Message.read(stream, length)
        elif opcode == Opcode.CHANNEL:
            rec = Channel.read(stream)
        elif opcode == Opcode.SCHEMA:
            rec = Schema.read(stream)
        used = stream.count - start
        if used > length:
            raise DamagedChunkError(f"a record at byte {start - 9} of the chunk at byte {at} reads past its own "
                                    f"length ({used} of {length} bytes)")
        if used < length:
            stream.read(length - used)
        if rec is not None:
            yield rec


def _records(fh: Any, out: Recovered) -> Iterator[Any]:
    """The records of the MCAP file ``fh`` in file order, each chunk's broken up (:func:`_chunk_records`); sets
    ``out.bytes_read`` to the end of the last whole top-level record (at a damaged chunk: its start)."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    for rec in StreamReader(fh, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
        if isinstance(rec, Chunk):
            kept = 0
            try:
                for r in _chunk_records(rec, out.bytes_read):
                    kept += isinstance(r, Message)
                    yield r
            except Exception:  # its CRC, its zstd bytes, its records' framing: said by the caller
                out.damaged_chunk_at, out.damaged_chunk_kept = out.bytes_read, kept
                raise
        else:
            yield rec
        out.bytes_read = fh.tell()


def _whole_messages(f_in: Path, out: Recovered, progress: Callable[[int], None] | None, done0: int) -> Iterator[
        tuple[Any, Any, Any]]:
    """(channel, schema or None, message) of every whole message of ``f_in``, in file order; sets
    ``out.bytes_read`` and ``out.stopped`` (why the rest could not be read; None when read to the end);
    ``progress(done0 + bytes read)`` every ~4 MB."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    next_report = PROGRESS_EVERY_B
    with f_in.open("rb") as fh:
        out.bytes_read = 8  # the magic
        records = _records(fh, out)
        while True:
            try:
                rec = next(records, None)
            except (McapError, struct.error, EOFError, ValueError, OSError) as e:
                # EndOfFile (an McapError) on a cut, "unpack requires a buffer" in a record head, CRC errors
                name = "struct.error" if isinstance(e, struct.error) else type(e).__name__
                out.stopped = f"{name}: {e}" if str(e) else name
                return
            except Exception as e:  # the zstandard / lz4 decompressors' own error types
                if type(e).__module__.split(".")[0] not in ("zstandard", "lz4", "_lz4"):
                    raise
                out.stopped = f"{type(e).__name__}: {e}"
                return
            if rec is None:
                out.bytes_read = out.bytes_total
                return
            if progress is not None and out.bytes_read >= next_report:
                progress(done0 + out.bytes_read)
                next_report = out.bytes_read + PROGRESS_EVERY_B
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise InputDataError(f"{f_in}: a message on channel {rec.channel_id}, which the recording never "
                                         f"described (byte {out.bytes_read})")
                yield ch, schemas.get(ch.schema_id), rec


def _custom_data(src: Path, f_in: Path) -> dict[str, str]:
    """The new bag's metadata: the recording's own custom_data when its metadata.yaml is there and readable (a
    recording cut short seldom has one: rosbag2 writes it at the close), and where it was recovered from."""
    from orbiter_ros.adapters.bag import bagfile_information

    cd: dict[str, str] = {}
    info = bagfile_information(src / "metadata.yaml" if src.is_dir() else f_in.parent / "metadata.yaml")
    custom = info.get("custom_data") if info is not None else None
    if isinstance(custom, dict):
        cd = {str(k): str(v) for k, v in custom.items()}
    cd["recovered_from"] = f_in.name
    return cd


def _connection(writer: BagWriter, ch: Any, sc: Any, store: Any) -> Any:
    """The new bag's connection for channel ``ch``: its topic and message type. A type the ROS 2 Jazzy typestore
    does not know (a rig's own message) is registered in ``store`` (this recovery's own) from the recording's
    schema ``sc`` (ros2msg text, with its dependencies after ``MSG:`` lines)."""
    from rosbags.typesys import get_types_from_msg

    msgtype = sc.name if sc is not None else ""
    if not msgtype:
        raise InputDataError(f"{ch.topic}: the recording gives no message type (schema {ch.schema_id})")
    if msgtype not in store.fielddefs:
        if sc.encoding != "ros2msg":
            raise InputDataError(f"{ch.topic}: message type {msgtype} is unknown and its schema is "
                                 f"{sc.encoding!r}, not ros2msg")
        try:
            store.register(get_types_from_msg(sc.data.decode(), msgtype))
        except Exception as e:  # rosbags' parser: TypesysError, UnicodeDecodeError, ...
            raise InputDataError(f"{ch.topic}: cannot read the definition of {msgtype} in the recording "
                                 f"({type(e).__name__}: {e})") from None
    return writer.add_topic(ch.topic, msgtype, store=store)
