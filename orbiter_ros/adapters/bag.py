"""rosbag2 I/O with ``rosbags`` (0.11): a deterministic rig-bag writer and a fast streaming reader.

Writer — :class:`BagWriter`::

    with BagWriter(path, storage="mcap", custom_data={"synthetic": "true"}) as w:
        h = w.add_joint_state_topic("/rig/pressures", "fixed_scroll", ("t1", "t2", ...))
        w.write_joint_states(h, stamp_ns, position, velocity=None)   # arrays, one row per sample

MCAP (default, zstd chunk compression) or sqlite3 (``storage="sqlite3"``), rosbag2 format version
9 with metadata.yaml written by rosbags; each MCAP chunk carries the CRC-32 of its records (:func:`mcap_close_chunk`:
rosbags writes 0, "none"), so a reader finds a damaged chunk instead of decoding changed bytes. Messages are
CDR-serialised through a per-topic byte
template (identical bytes to ``typestore.serialize_cdr``; checked in ``test/test_contract_bags.py``).
Nothing in the output depends on the wall clock or a random id: the same inputs give the same bytes.

Reader — :func:`iter_samples` (the replay's fast path; memory bounded by ``chunk_samples``)::

    for chunk in iter_samples(path, topics=("/rig/crank", "/rig/pressures", "/rig/probes")):
        chunk.stamp_ns                      # int64 (n,)  acquisition time (header.stamp, ns)
        chunk.position["/rig/pressures"]    # float64 (n, k), columns = chunk.names["/rig/pressures"]
        chunk.velocity["/rig/crank"]        # float64 (n, k) (empty (n, 0) when the topic has none)
        chunk.column("/rig/pressures", "t1")  # one channel (n,)
        chunk.index0                        # sample index (in the bag) of row 0

Messages of the requested topics are grouped by ``header.stamp``: one row per stamp of the first
topic (the driver, normally ``/rig/crank``); every other requested topic must carry a message with
the same stamp (``missing="error"``, the contract) or its last value is held (``missing="hold"``).
Stamps must increase strictly on every topic. JointState payloads are decoded in bulk with numpy
from the byte layout of the topic's first message (falling back to ``typestore.deserialize_cdr``
for any message whose layout differs), ~10x faster than deserialising message by message.
``channels`` reorders/selects columns by name (a missing name is an error naming the topic).

Errors (unreadable/truncated bag, missing topic, out-of-order or repeated stamps, non-finite
values with ``validate=True``) raise :class:`orbiter_ros.errors.InputDataError` naming the bag,
topic and sample.
"""

from __future__ import annotations

import itertools
import struct
import zlib
from collections import defaultdict, deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.contract import (
    CHAMBER_PRESSURES_TOPIC,
    CRANK_TOPIC,
    JOINT_STATE,
    PRESSURES_TOPIC,
    PROBES_TOPIC,
    implausible_pressures,
    pressure_problem,
)
from orbiter_ros.errors import InputDataError
from orbiter_ros.paths import check_folder
from orbiter_ros.records import RigChunk

STORAGE_FORMATS = ("mcap", "sqlite3")

_typestore: Any = None


def typestore() -> Any:
    """The ROS 2 Jazzy typestore of ``rosbags`` (cached)."""
    global _typestore
    if _typestore is None:
        from rosbags.typesys import Stores, get_typestore

        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


# --------------------------------------------------------------------------------------------
# JointState CDR layout (little-endian CDR: 4-byte encapsulation header, alignment relative to byte 4)
# --------------------------------------------------------------------------------------------
def header_stamp_ns(raw: bytes | memoryview) -> int:
    """``header.stamp`` (ns) of a serialised (CDR little-endian) stamped message: the header is its first field."""
    sec, nsec = struct.unpack_from("<iI", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def block_stamps_ns(arr: NDArray[np.uint8]) -> NDArray[np.int64]:
    """:func:`header_stamp_ns` of each row of an ``(n, size)`` block of serialised stamped messages."""
    n = arr.shape[0]
    sec = np.ascontiguousarray(arr[:, 4:8]).view("<i4").reshape(n).astype(np.int64)
    nsec = np.ascontiguousarray(arr[:, 8:12]).view("<u4").reshape(n).astype(np.int64)
    return sec * 1_000_000_000 + nsec


def block_f8(arr: NDArray[np.uint8], off: int, k: int) -> NDArray[np.float64]:
    """The ``k`` little-endian doubles at byte ``off`` of each row of a block of serialised messages, ``(n, k)``."""
    n = arr.shape[0]
    return np.ascontiguousarray(arr[:, off:off + 8 * k]).view("<f8").reshape(n, k).astype(np.float64)


def _align(off: int, n: int) -> int:
    rel = off - 4
    return 4 + ((rel + n - 1) // n) * n


@dataclass(frozen=True)
class _JsLayout:
    """Byte layout of one serialised JointState: fixed frame_id/names, n positions/velocities."""

    size: int
    prefix_end: int  # bytes [12, prefix_end) hold frame_id, names and the position count
    frame_id: str
    names: tuple[str, ...]
    pos_off: int
    n_pos: int
    vel_off: int
    n_vel: int
    eff_off: int
    n_eff: int


def _js_build(frame_id: str, names: Sequence[str], n_vel: int, n_eff: int = 0) -> tuple[bytes, _JsLayout]:
    """A zero-stamp, zero-valued JointState CDR template and its layout."""
    b = bytearray(b"\x00\x01\x00\x00")  # CDR_LE encapsulation
    b += b"\x00" * 8  # stamp sec, nanosec
    fid = frame_id.encode() + b"\x00"
    b += struct.pack("<I", len(fid)) + fid

    def pad(n: int) -> None:
        b.extend(b"\x00" * (_align(len(b), n) - len(b)))

    pad(4)
    b += struct.pack("<I", len(names))
    for nm in names:
        pad(4)
        e = nm.encode() + b"\x00"
        b += struct.pack("<I", len(e)) + e
    n_pos = len(names)
    offs = []
    for n in (n_pos, n_vel, n_eff):
        pad(4)
        b += struct.pack("<I", n)
        if n:
            pad(8)
        offs.append(len(b))
        b += b"\x00" * (8 * n)
    prefix_end = offs[0]
    lay = _JsLayout(len(b), prefix_end, frame_id, tuple(names), offs[0], n_pos, offs[1], n_vel, offs[2], n_eff)
    return bytes(b), lay


def _js_parse_layout(raw: bytes | memoryview) -> _JsLayout | None:
    """The layout of a serialised little-endian JointState, or None if it is not plain CDR_LE."""
    mv = memoryview(raw)
    if len(mv) < 16 or mv[1] != 1:
        return None
    try:
        (flen,) = struct.unpack_from("<I", mv, 12)
        frame_id = bytes(mv[16:16 + flen - 1]).decode()
        off = _align(16 + flen, 4)
        (nn,) = struct.unpack_from("<I", mv, off)
        off += 4
        names = []
        for _ in range(nn):
            off = _align(off, 4)
            (ln,) = struct.unpack_from("<I", mv, off)
            names.append(bytes(mv[off + 4:off + 4 + ln - 1]).decode())
            off += 4 + ln
        counts, offs = [], []
        for _ in range(3):
            off = _align(off, 4)
            (n,) = struct.unpack_from("<I", mv, off)
            off += 4
            if n:
                off = _align(off, 8)
            counts.append(n)
            offs.append(off)
            off += 8 * n
        if off > len(mv):
            return None
    except (struct.error, UnicodeDecodeError):
        return None
    tmpl, lay = _js_build(frame_id, names, counts[1], counts[2])
    if counts[0] != len(names) or lay.size != len(mv) or tmpl[12:lay.prefix_end] != bytes(mv[12:lay.prefix_end]):
        return None  # e.g. position count != name count: take the slow, generic path
    return lay


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------
@dataclass
class TopicHandle:
    """A JointState topic added to a :class:`BagWriter` (its connection and byte template)."""

    topic: str
    connection: Any
    template: bytes
    layout: _JsLayout


class BagWriter:
    """Write a rosbag2 bag (MCAP default, or sqlite3) deterministically; use as a context manager.

    ``custom_data``: string key/values stored in metadata.yaml (e.g. scenario, seed, synthetic).
    ``compress``: zstd chunk compression (MCAP only; ignored for sqlite3). Raises InputDataError
    if the target exists or the storage format is unknown.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", *, compress: bool = True,
                 custom_data: Mapping[str, str] | None = None) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        if storage not in STORAGE_FORMATS:
            raise InputDataError(f"unknown bag storage format {storage!r}; choose one of {', '.join(STORAGE_FORMATS)}")
        self.path = Path(path)
        if self.path.exists():
            raise InputDataError(f"{self.path}: exists already; not overwriting (remove it, or write elsewhere: "
                                 "orbiter's --out, bag_replay's -p record:=)")
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._w = Writer(self.path, version=9, storage_plugin=plugin)
        if compress and storage == "mcap":
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for k, v in sorted((custom_data or {}).items()):
            self._w.set_custom_data(str(k), str(v))
        self._open = False

    def __enter__(self) -> BagWriter:
        check_folder(self.path.parent, f"{self.path}: the bag")
        try:
            self._w.open()
        except OSError as e:  # a full disk, a race with another writer
            raise InputDataError(f"{self.path}: cannot create the bag ({e.strerror or e})") from None
        if mcap_chunks_supported(self._w):
            st: Any = self._w.storage
            st.close_chunk = lambda: mcap_close_chunk(st)  # the chunks with their CRC
        self._open = True
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self._w.__exit__(et, ev, tb)
        self._open = False

    def set_custom_data(self, key: str, value: str) -> None:
        """One more key/value of ``metadata.yaml``'s custom_data (written at the close)."""
        self._w.set_custom_data(str(key), str(value))

    def add_joint_state_topic(self, topic: str, frame_id: str, names: Sequence[str], *,
                              with_velocity: bool = False) -> TopicHandle:
        """Register a JointState topic with fixed channel ``names`` (and velocity if asked)."""
        conn = self._w.add_connection(topic, JOINT_STATE, typestore=typestore())
        tmpl, lay = _js_build(frame_id, names, len(names) if with_velocity else 0)
        return TopicHandle(topic, conn, tmpl, lay)

    def add_topic(self, topic: str, msgtype: str, store: Any = None) -> Any:
        """Register a topic of any type of the typestore (``store``, default the ROS 2 Jazzy one); write with
        :meth:`write_message` or :meth:`write_raw`."""
        return self._w.add_connection(topic, msgtype, typestore=store if store is not None else typestore())

    def write_message(self, connection: Any, stamp_ns: int, msg: Any) -> None:
        """Serialise one message object with the typestore and write it at log time ``stamp_ns``."""
        self._w.write(connection, int(stamp_ns), typestore().serialize_cdr(msg, connection.msgtype))

    def write_raw(self, connection: Any, stamp_ns: int, raw: bytes) -> None:
        """Write one already-serialised (CDR) message at log time ``stamp_ns``."""
        self._w.write(connection, int(stamp_ns), raw)

    def write_joint_states(self, h: TopicHandle, stamp_ns: ArrayLike, position: ArrayLike,
                           velocity: ArrayLike | None = None) -> None:
        """Write ``n`` JointState samples: stamps (ns, int), ``position`` (n, k) and optional velocity.

        ``header.stamp`` and the bag's log time are both ``stamp_ns`` (acquisition time).
        """
        st = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
        buf = _serialize_block(h, st, position, velocity)
        w, conn = self._w, h.connection
        for i in range(len(st)):
            w.write(conn, int(st[i]), buf[i].tobytes())

    def write_interleaved(self, handles: Sequence[TopicHandle], stamp_ns: ArrayLike,
                          positions: Sequence[ArrayLike], velocities: Sequence[ArrayLike | None],
                          block: int = 4096, log_time_ns: ArrayLike | None = None) -> None:
        """Write several JointState topics sample by sample (sample-major order in the file).

        ``log_time_ns``: the bag's receive (log) times; default the header stamps (acquisition times).
        """
        st = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
        lt = st if log_time_ns is None else np.asarray(log_time_ns, dtype=np.int64).reshape(-1)
        w = self._w
        for a in range(0, len(st), block):
            b = min(a + block, len(st))
            bufs = [_serialize_block(h, st[a:b], np.asarray(p)[a:b], None if v is None else np.asarray(v)[a:b])
                    for h, p, v in zip(handles, positions, velocities, strict=True)]
            conns = [h.connection for h in handles]
            for i in range(b - a):
                t = int(lt[a + i])
                for c, buf in zip(conns, bufs, strict=True):
                    w.write(c, t, buf[i].tobytes())


def mcap_chunks_supported(writer: Any) -> bool:
    """Whether ``writer`` (an open ``rosbags.rosbag2.Writer``) has the MCAP storage of rosbags 0.11 that
    :func:`mcap_close_chunk` replaces the chunk writing of: chunk (not per-message) compression."""
    from rosbags.rosbag2.enums import CompressionMode
    from rosbags.rosbag2.storage_mcap import McapWriter

    st = getattr(writer, "storage", None)
    return (type(st) is McapWriter and getattr(writer, "compression_mode", None) != CompressionMode.MESSAGE
            and all(hasattr(st, a) for a in ("chunk", "chunks", "bio", "compressor", "compression", "close_chunk")))


def mcap_close_chunk(st: Any) -> None:
    """``McapWriter.close_chunk`` of rosbags 0.11 (storage ``st``), with the chunk's CRC-32.

    The same records as rosbags writes but for the Chunk record's ``uncompressed_crc``: the CRC-32 of the chunk's
    records, where rosbags writes 0 ("no CRC": a bit changed in the compressed bytes then decodes, about half the
    time, into changed messages that no reader can tell). Then per channel (in order of first appearance) its
    MessageIndex of ``(log time, offset)`` pairs (numpy: the ``ch.msgs`` lists hold rosbags' per-message tuples
    and :mod:`orbiter_ros.adapters.results`' ``(n, 2)`` blocks), and the ChunkIndex kept for the summary. The
    CRC costs ~0.3 ms per MB of records (zlib, without the GIL).
    """
    from rosbags.rosbag2.storage_mcap import PendingChunk

    ch = st.chunk
    size = ch.bio.tell()
    data = ch.bio.getvalue()
    compressed = st.compressor(data)
    comp = st.compression.encode()
    rec = (struct.pack("<QQQI", ch.message_start_time, ch.message_end_time, size, zlib.crc32(data))
           + struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(compressed)) + compressed)
    bio = st.bio
    chunk_start = bio.tell()
    bio.write(struct.pack("<BQ", 0x06, len(rec)))
    bio.write(rec)
    chunk_end = bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in ch.msgs.items():
        offsets.append((cid, bio.tell()))
        parts = [m if isinstance(m, np.ndarray) else np.array([m], dtype="<u8") for m in msgs]
        idx = np.concatenate(parts).astype("<u8").tobytes() if parts else b""
        bio.write(struct.pack("<BQHI", 0x07, 6 + len(idx), cid, len(idx)))
        bio.write(idx)
    ci = BytesIO()
    ci.write(struct.pack("<QQQQI", ch.message_start_time, ch.message_end_time, chunk_start,
                         chunk_end - chunk_start, len(offsets) * 10))
    for cid, off in offsets:
        ci.write(struct.pack("<HQ", cid, off))
    ci.write(struct.pack("<Q", bio.tell() - chunk_end) + struct.pack("<I", len(comp)) + comp
             + struct.pack("<QQ", len(compressed), size))
    st.chunks.append(ci)
    st.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


def _serialize_block(h: TopicHandle, st: NDArray[np.int64], position: ArrayLike,
                     velocity: ArrayLike | None) -> NDArray[np.uint8]:
    """CDR bytes (n, size) of n JointState samples of topic ``h`` (template + stamps + values)."""
    lay = h.layout
    n = len(st)
    pos = np.asarray(position, dtype="<f8").reshape(n, -1)
    if pos.shape[1] != lay.n_pos:
        raise InputDataError(f"{h.topic}: {pos.shape[1]} position columns for {lay.n_pos} channels")
    if n and (st.min() < 0 or st.max() >= 2**31 * 1_000_000_000):
        raise InputDataError(f"{h.topic}: stamps must lie in [0, 2^31) s")
    buf = np.frombuffer(h.template * n, dtype=np.uint8).reshape(n, lay.size).copy()
    sec = st // 1_000_000_000
    buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(-1, 4)
    buf[:, 8:12] = (st - sec * 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4)
    buf[:, lay.pos_off:lay.pos_off + 8 * lay.n_pos] = np.ascontiguousarray(pos).view(np.uint8).reshape(n, -1)
    if lay.n_vel:
        if velocity is None:
            raise InputDataError(f"{h.topic}: the topic was registered with velocity; give velocity")
        vel = np.ascontiguousarray(np.asarray(velocity, dtype="<f8").reshape(n, lay.n_vel))
        buf[:, lay.vel_off:lay.vel_off + 8 * lay.n_vel] = vel.view(np.uint8).reshape(n, -1)
    return buf


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicSummary:
    """A topic in a bag: type and message count from the bag's index."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagSummary:
    """A bag's storage, topics, start/end (ns) and custom metadata."""

    path: Path
    storage: str
    topics: dict[str, TopicSummary]
    start_ns: int
    end_ns: int
    message_count: int
    custom_data: dict[str, str]

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message (s)."""
        return max(0, self.end_ns - self.start_ns) / 1e9


DAMAGE_WORDS = ("truncated record", "truncated chunk", "record length", "data corruption", "checksum mismatch",
                "size mismatch", "exceeds limit", "unpack requires", "record boundary", "unexpected record",
                "invalid mcap footer", "invalid mcap summary offset", "can't decode",
                "database disk image is malformed", "file is not a database")
"""Words (lower case) of the readers' errors on a file whose bytes were lost, inserted or changed (rosbags, zstd,
sqlite, this module's chunk scan); a ``MemoryError`` is one too (a record's length read from the wrong bytes)."""


def _bag_error(path: Path, e: BaseException) -> InputDataError:
    """The one-line error for a bag the readers refuse: a cut-short MCAP and a damaged file say what to do."""
    msg = str(e).strip() or type(e).__name__
    what = f"{path}: cannot read bag ({type(e).__name__}: {msg.splitlines()[0]})"
    low = msg.lower()
    sqlite = path.suffix == ".db3" or (path.is_dir() and any(path.glob("*.db3")))
    if "end magic" in low:  # rosbags' word for an MCAP file without its footer
        return InputDataError(f"{what}: the MCAP file is cut short, as when a recording is killed or loses power "
                              f"before its close; 'orbiter recover {path} OUT' copies its complete messages into a "
                              "new bag")
    if isinstance(e, MemoryError) or any(w in low for w in DAMAGE_WORDS):
        fix = ("'sqlite3 FILE .recover' may rescue its rows" if sqlite else
               f"'orbiter recover {path} OUT' copies the messages before the damage into a new bag")
        return InputDataError(f"{what}: the file is damaged (bytes lost, inserted or changed, e.g. by a faulty "
                              f"disk or an interrupted copy); {fix}")
    return InputDataError(f"{what}; is it a complete rosbag2 directory (metadata.yaml + .mcap/.db3) or an .mcap "
                          "file?")


def not_a_bag(path: str | Path) -> str | None:
    """Why ``path`` cannot be a bag, from its name and listing alone (nothing is read), or None if it may be one:
    a file that is not ``.mcap``/``.db3``, or a folder with neither ``metadata.yaml`` nor such a file (a folder of
    bags included). A bag that passes can still fail to read (a damaged file)."""
    p = Path(path)
    if not p.exists():
        return "no such bag"
    if p.is_file():
        return None if p.suffix in (".mcap", ".db3") else f"a {p.suffix or 'plain'} file, not an .mcap/.db3 bag file"
    if (p / "metadata.yaml").is_file() or any(p.glob("*.mcap")) or any(p.glob("*.db3")):
        return None
    if any((d / "metadata.yaml").is_file() for d in p.iterdir()):
        return "a folder of bags, not a bag"
    return "a folder with no metadata.yaml and no .mcap/.db3 file"


def bagfile_information(metadata_yaml: Path) -> dict[str, Any] | None:
    """The ``rosbag2_bagfile_information`` mapping of a rosbag2 ``metadata.yaml``, or None if it is missing or
    unreadable (for the rare reads outside rosbags' reader: a file given alone, a recovery)."""
    import yaml

    try:
        info = yaml.safe_load(metadata_yaml.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
        return None
    return info if isinstance(info, dict) else None


def _its_bag_folder(mcap: Path) -> Path | None:
    """The rosbag2 folder an ``.mcap`` file given alone belongs to: its folder, when that folder's metadata.yaml
    lists this file as the bag's only one (so that the bag's ``custom_data``, e.g. the rig-sim's ``synthetic``
    tag, is read too; the MCAP file alone does not hold it); else None."""
    if mcap.suffix != ".mcap" or (info := bagfile_information(mcap.parent / "metadata.yaml")) is None:
        return None
    files = [str(f) for f in info.get("relative_file_paths") or []]
    return mcap.parent if files == [mcap.name] else None


def _open_reader(path: str | Path) -> Any:
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not p.exists():
        raise InputDataError(f"{p}: no such bag")
    if p.is_file() and (folder := _its_bag_folder(p)) is not None:
        p = folder
    if p.is_dir() and not (p / "metadata.yaml").exists() and len(mcaps := sorted(p.glob("*.mcap"))) == 1:
        p = mcaps[0]  # a recording stopped before rosbag2 wrote its metadata.yaml: the MCAP file describes itself
    if p.is_dir() and not (p / "metadata.yaml").exists() and \
            (inner := sorted(d.name for d in p.iterdir() if (d / "metadata.yaml").is_file())):
        more = f", … ({len(inner)} in all)" if len(inner) > 5 else ""
        raise InputDataError(f"{p}: a folder of bags ({', '.join(inner[:5])}{more}), not a bag: give one of them, "
                             f"e.g. {p / inner[0]} (orbiter replay takes several: {p}/*/)")
    if p.is_dir() and (why := not_a_bag(p)) is not None:  # rosbags: "Expected metadata file 'DIR' does not exist."
        raise InputDataError(f"{p}: not a bag: {why} (a rosbag2 directory holds metadata.yaml and its .mcap or .db3 "
                             "files)")
    try:
        r = Reader(p)
        r.open()
    except Exception as e:
        raise _bag_error(p, e) from None
    return r


def bag_summary(path: str | Path) -> BagSummary:
    """Topics, types, counts, start/end and custom_data of a bag (from its metadata/index)."""
    p = Path(path)
    r = _open_reader(p)
    try:
        return _summary_of(r, p)
    finally:
        r.close()


def _summary_of(r: Any, p: Path) -> BagSummary:
    """:func:`bag_summary` of an open ``rosbags`` reader ``r`` of bag ``p``."""
    try:
        topics = {name: TopicSummary(name, ti.msgtype or "?", int(ti.msgcount)) for name, ti in r.topics.items()}
        custom: dict[str, str] = {}
        md = getattr(r.storage, "metadata", None)
        cd = getattr(md, "custom", None) if md is not None else None
        if isinstance(cd, Mapping):
            custom = {str(k): str(v) for k, v in cd.items()}
        storage = "mcap" if any(x.suffix == ".mcap" for x in (p.iterdir() if p.is_dir() else [p])) else "sqlite3"
        n = int(r.message_count)
        start = int(r.start_time) if n else 0
        end = int(r.end_time) - 1 if n else 0  # rosbags: end_time is one ns after the last message
        return BagSummary(p, storage, topics, start, end, n, custom)
    except Exception as e:
        raise _bag_error(p, e) from None


@dataclass
class SampleChunk:
    """A block of consecutive samples, one row per stamp (see the module docstring)."""

    stamp_ns: NDArray[np.int64]
    names: dict[str, tuple[str, ...]]
    position: dict[str, NDArray[np.float64]]
    velocity: dict[str, NDArray[np.float64]]
    index0: int

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def column(self, topic: str, channel: str) -> NDArray[np.float64]:
        """``position`` of one channel of one topic (n,), SI units."""
        try:
            j = self.names[topic].index(channel)
        except (KeyError, ValueError):
            raise InputDataError(f"{topic}: no channel {channel!r} (has {', '.join(self.names.get(topic, ()))})") \
                from None
        return self.position[topic][:, j]

    @property
    def crank_rad(self) -> NDArray[np.float64]:
        """Crank angle θ (rad, [0, 2π)) of ``/rig/crank``."""
        return self.position[CRANK_TOPIC][:, 0]

    @property
    def omega_rad_s(self) -> NDArray[np.float64]:
        """Shaft speed Ω (rad/s) of ``/rig/crank``."""
        return self.velocity[CRANK_TOPIC][:, 0]


class _TopicDecoder:
    """Bulk decoder of one JointState topic's raw messages (fast path + generic fallback)."""

    def __init__(self, bag: Path, topic: str, want: Sequence[str] | None) -> None:
        self.bag, self.topic, self.want = bag, topic, want
        self.layout: _JsLayout | None = None
        self.names: tuple[str, ...] | None = None
        self.cols: list[int] | None = None
        self.n_vel = 0
        self._prefix_bytes: bytes | None = None

    def _set_names(self, names: tuple[str, ...], n_vel: int, idx: int) -> None:
        if self.names is None:
            self.names = names
            self.n_vel = n_vel
            if self.want is not None:
                miss = [c for c in self.want if c not in names]
                if miss:
                    raise InputDataError(f"{self.bag}: {self.topic}: missing channel(s) {', '.join(miss)} "
                                         f"(has {', '.join(names)})")
                self.cols = [names.index(c) for c in self.want]
        elif names != self.names:
            raise InputDataError(f"{self.bag}: {self.topic}: sample {idx}: channel names changed from "
                                 f"{list(self.names)} to {list(names)}")

    def decode(self, raws: Sequence[bytes] | NDArray[np.uint8], idx0: int) -> tuple[
            NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Stamps (ns), positions (n, k) and velocities (n, kv) of ``raws``: serialised messages, or an
        ``(n, size)`` uint8 block of ``n`` messages of one size (:func:`_mcap_blocks`)."""
        n = len(raws)
        arr: NDArray[np.uint8] | None = None
        if isinstance(raws, np.ndarray):
            arr = raws
        elif n and all(len(r) == len(raws[0]) for r in raws):
            arr = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, len(raws[0]))
        if self.layout is None and n:
            self.layout = _js_parse_layout(raws[0] if arr is None else arr[0].tobytes())
            if self.layout is not None:
                self._set_names(self.layout.names, self.layout.n_vel, idx0)
        lay = self.layout
        fast = lay is not None and arr is not None and arr.shape[1] == lay.size
        if fast and lay is not None and arr is not None and n:
            pre = arr[:, 12:lay.prefix_end]
            fast = bool((pre == pre[0]).all()) and pre[0].tobytes() == self._prefix(lay)
        if fast and lay is not None and arr is not None:
            pos, vel = block_f8(arr, lay.pos_off, lay.n_pos), block_f8(arr, lay.vel_off, lay.n_vel)
            stamps = block_stamps_ns(arr)
        else:
            rows = [r.tobytes() for r in raws] if isinstance(raws, np.ndarray) else raws
            stamps, pos, vel = self._slow(rows, idx0)
        if self.cols is not None:
            pos = pos[:, self.cols]
            vel = vel[:, self.cols] if vel.shape[1] == len(self.names or ()) else vel
        return stamps, pos, vel

    def _prefix(self, lay: _JsLayout) -> bytes:
        """Bytes ``[12, prefix_end)`` of the topic's layout (frame id, names, position count)."""
        if self._prefix_bytes is None:
            tmpl, _ = _js_build(lay.frame_id, lay.names, lay.n_vel, lay.n_eff)
            self._prefix_bytes = tmpl[12:lay.prefix_end]
        return self._prefix_bytes

    def _slow(self, raws: Sequence[bytes], idx0: int) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                                               NDArray[np.float64]]:
        ts = typestore()
        n = len(raws)
        stamps = np.empty(n, dtype=np.int64)
        rows_p: list[NDArray[np.float64]] = []
        rows_v: list[NDArray[np.float64]] = []
        for i, raw in enumerate(raws):
            try:
                m = ts.deserialize_cdr(raw, JOINT_STATE)
            except Exception as e:
                raise InputDataError(f"{self.bag}: {self.topic}: sample {idx0 + i}: cannot decode JointState "
                                     f"({type(e).__name__})") from None
            names = tuple(m.name)
            if len(m.position) != len(names):
                raise InputDataError(f"{self.bag}: {self.topic}: sample {idx0 + i}: {len(m.position)} positions for "
                                     f"{len(names)} channel names")
            self._set_names(names, len(m.velocity), idx0 + i)
            if len(m.velocity) != self.n_vel:
                raise InputDataError(f"{self.bag}: {self.topic}: sample {idx0 + i}: velocity has {len(m.velocity)} "
                                     f"entries, expected {self.n_vel}")
            stamps[i] = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
            rows_p.append(np.asarray(m.position, dtype=np.float64))
            rows_v.append(np.asarray(m.velocity, dtype=np.float64))
        k = len(self.names or ())
        pos = np.array(rows_p).reshape(n, k) if n else np.zeros((0, k))
        vel = np.array(rows_v).reshape(n, self.n_vel) if n else np.zeros((0, self.n_vel))
        return stamps, pos, vel


def iter_raw(path: str | Path, topics: Sequence[str]) -> Iterator[tuple[str, int, bytes]]:
    """Raw messages ``(topic, log_time_ns, cdr_bytes)`` of ``topics`` in log-time order (streaming)."""
    p = Path(path)
    r = _open_reader(p)
    try:
        yield from _raw_messages(r, p, topics)
    finally:
        r.close()


def _raw_messages(r: Any, p: Path, topics: Sequence[str]) -> Iterator[tuple[str, int, bytes]]:
    """:func:`iter_raw` over an open reader (``rosbags``' per-message iteration).

    Read to its end, each topic must have given as many messages as the bag's index counts: ``rosbags`` ends a
    chunk silently at a damaged record whose opcode is not a Message's (it skips by the record's length, past
    the chunk's end), and a replay would then stop early and call itself complete."""
    conns = [c for c in r.connections if c.topic in topics]
    it = r.messages(connections=conns) if conns else iter(())
    seen: dict[str, int] = {}
    while True:
        try:
            con, t, raw = next(it)
        except StopIteration:
            break
        except InputDataError:
            raise
        except Exception as e:
            raise _bag_error(p, e) from None
        seen[con.topic] = seen.get(con.topic, 0) + 1
        yield con.topic, t, raw
    counted = {c.topic: 0 for c in conns}
    for c in conns:
        counted[c.topic] += int(getattr(c, "msgcount", 0) or 0)
    _check_counts(p, seen, counted)


def _check_counts(p: Path, seen: Mapping[str, int], counted: Mapping[str, int]) -> None:
    """A bag read to its end must have given each topic the messages its index counts (else the damaged-bag error
    naming the first topic short of them): the readers' last check, as a damaged record can end a chunk early
    without an error of its own."""
    for tp, n in counted.items():
        if seen.get(tp, 0) < n:
            raise _bag_error(p, ValueError(f"truncated record: {tp} ended after {seen.get(tp, 0)} of the {n} "
                                           "messages its index counts"))


def _rows(a: NDArray[np.uint8], start: NDArray[np.int64], k: int) -> NDArray[np.uint8]:
    """The ``k`` bytes of ``a`` at each offset ``start``, as rows (a copy): a strided copy when the offsets are
    evenly spaced (a topic's messages in a chunk of equal-size records: ~8x faster than the fancy index)."""
    if len(start) > 1:
        d = np.diff(start)
        if d[0] > 0 and (d == d[0]).all():
            return np.lib.stride_tricks.as_strided(a[int(start[0]):], shape=(len(start), k),
                                                   strides=(int(d[0]), 1), writeable=False).copy()
    return a[start[:, None] + np.arange(k)]




def _mcap_chunks_in_order(r: Any, topics: Sequence[str]) -> tuple[list[Any], dict[int, str], Any] | None:
    """The MCAP chunks holding ``topics`` in file order, channel id -> topic and the MCAP storage, when the
    file order of their messages is ``rosbags``' log-time order (indexed MCAP, one channel per topic, chunks
    not overlapping in time); else None (take the per-message path)."""
    from rosbags.rosbag2.storage_mcap import McapReader

    st: Any = getattr(r, "storage", None)
    if hasattr(st, "storages"):  # a bag directory: one .mcap file, chunk (not message) compression
        md = getattr(st, "metadata", None)
        if len(st.storages) != 1 or getattr(md, "compression_mode", "") == "message":
            return None
        st = st.storages[0]
    if type(st) is not McapReader or not getattr(st, "chunks", None) or getattr(st, "bio", None) is None:
        return None
    cid: dict[int, str] = {}
    for c in st.connections:
        if c.topic in topics:
            if c.topic in cid.values():
                return None
            cid[c.id] = c.topic
    chunks = sorted((x for x in st.chunks if any(x.channel_count.get(k, 0) for k in cid)),
                    key=lambda x: x.chunk_start_offset)
    for a, b in itertools.pairwise(chunks):
        if a.message_end_time > b.message_start_time:
            return None
    return chunks, cid, st


def _mcap_blocks(bio: Any, p: Path, chunks: list[Any], cid: dict[int, str], first_messages: int = 0) -> Iterator[
        dict[str, list[bytes] | NDArray[np.uint8]]]:
    """Per MCAP chunk: each topic's messages (log-time order) as an ``(n, size)`` uint8 block when they are
    all of one size (the fixed-layout rig topics), else a list of bytes.

    The Message records of a decompressed chunk are located with one pass over the record heads; the
    payloads are then gathered with numpy (``rosbags`` builds a ``BytesIO`` and a tuple per message).
    Same messages in the same order as :func:`iter_raw`; ``rosbags``' checks (chunk size, CRC) apply.
    ``first_messages`` > 0: the first chunk, when its messages are in log-time order, comes in parts of
    ``first_messages``, as many again, twice that, ... messages (its first samples are ready sooner).
    """
    from rosbags.rosbag2.storage_mcap import decompress

    from orbiter_ros.adapters._mcap_scan import message_records

    for ch in chunks:
        try:
            bio.seek(ch.chunk_start_offset + 9 + 24)
            (crc,) = struct.unpack("<I", bio.read(4))
            bio.seek(ch.chunk_start_offset + 9 + 40 + len(ch.compression))
            comp = bio.read(ch.compressed_size)
            if len(comp) != ch.compressed_size:
                raise ValueError(f"truncated chunk at offset {ch.chunk_start_offset}")
            raw = decompress(comp, ch.compression, ch.uncompressed_size, crc)
            a = np.frombuffer(raw, dtype=np.uint8)
            recs = message_records(a)
            if recs is None:
                raise ValueError(f"truncated record in the chunk at offset {ch.chunk_start_offset}")
            o, ln, chan, logt = recs
            nm = len(o)
        except InputDataError:
            raise
        except Exception as e:
            raise _bag_error(p, e) from None
        if (ln < 22).any():
            raise _bag_error(p, ValueError(f"invalid message record length {int(ln.min())}"))
        bounds = [0, nm]
        if first_messages > 0 and ch is chunks[0] and nm > first_messages \
                and not (np.diff(logt.astype(np.int64)) < 0).any():
            bounds, c = [0, first_messages], first_messages
            while 2 * c < nm:
                c *= 2
                bounds.append(c)
            bounds.append(nm)
        for lo, hi in itertools.pairwise(bounds):
            out: dict[str, list[bytes] | NDArray[np.uint8]] = {}
            for k, topic in cid.items():
                sel = lo + np.flatnonzero(chan[lo:hi] == k)
                if not sel.size:
                    continue
                lt = logt[sel]
                if (np.diff(lt.astype(np.int64)) < 0).any():  # rosbags sorts a chunk's messages by log time (stable)
                    sel = sel[np.argsort(lt, kind="stable")]
                start, size = o[sel] + 31, ln[sel] - 22
                if (size == size[0]).all():
                    out[topic] = _rows(a, start, int(size[0]))
                else:
                    out[topic] = [raw[int(s):int(s + z)] for s, z in zip(start, size, strict=True)]
            yield out


def iter_samples(path: str | Path, topics: Sequence[str] | None = None, *, chunk_samples: int = 4096,
                 missing: str = "error", channels: Mapping[str, Sequence[str]] | None = None,
                 validate: bool = True, first_samples: int = 0) -> Iterator[SampleChunk]:
    """Stream a rig bag as :class:`SampleChunk` s of at most ``chunk_samples`` rows (module docstring).

    ``first_samples`` > 0: the first chunks hold ``first_samples``, twice that, ... rows up to
    ``chunk_samples`` (:func:`chunk_sizes`), and the first ones are emitted before the rest of the first
    storage chunk is decoded (a replay's pipeline starts sooner). The rows do not depend on it.

    ``topics``: JointState topics to read, the first one drives the rows (default: ``/rig/crank``
    plus every other ``/rig/*`` JointState topic in the bag). ``missing``: ``"error"`` or ``"hold"``.
    ``channels``: per topic, the channel names wanted and their column order. ``validate``: raise
    on non-finite values and on non-increasing stamps (naming the topic, channel and sample).
    """
    p = Path(path)
    if missing not in ("error", "hold"):
        raise InputDataError(f"missing must be 'error' or 'hold', got {missing!r}")
    r = _open_reader(p)  # once: the summary and the messages (metadata.yaml parsing is ~5 ms)
    try:
        yield from _iter_samples(r, p, _summary_of(r, p), topics, chunk_samples, missing, channels, validate,
                                 first_samples)
    finally:
        r.close()


def chunk_sizes(chunk_samples: int, first_samples: int = 0) -> Iterator[int]:
    """Rows of the successive chunks: ``first_samples``, twice that, ... (while below ``chunk_samples``), then
    ``chunk_samples`` for ever (``first_samples`` <= 0: ``chunk_samples`` from the start)."""
    k = first_samples if 0 < first_samples < chunk_samples else chunk_samples
    while k < chunk_samples:
        yield k
        k *= 2
    while True:
        yield chunk_samples


def results_bag_hint(topics: Iterable[str]) -> str:
    """What to do with a bag whose ``topics`` are a results bag's (the model's ``/orbiter/...`` outputs, no
    ``/rig/...`` topic), for the end of an error about its missing rig topics; else ''."""
    from orbiter_ros.outputs import STATE_TOPIC

    ts = set(topics)
    if STATE_TOPIC not in ts or any(t.startswith("/rig/") for t in ts):
        return ""
    return ("; it is a results bag (the model's outputs, /orbiter/...), not a rig bag: replay the rig bag it came "
            "from, or make its report with 'orbiter report RESULTS RIG_BAG'")


def check_rig_topics(summ: BagSummary, p: Path, topics: Sequence[str]) -> None:
    """Raise InputDataError for a topic of ``topics`` that the bag ``p`` lacks, or that is not a JointState (the
    offline reader's check, and the node suite's replayer's before it publishes)."""
    for t in topics:
        if t not in summ.topics:
            raise InputDataError(f"{p}: missing topic {t} (the bag has {', '.join(sorted(summ.topics)) or 'none'})"
                                 + results_bag_hint(summ.topics))
        if summ.topics[t].msgtype != JOINT_STATE:
            raise InputDataError(f"{p}: {t}: type {summ.topics[t].msgtype}, expected {JOINT_STATE}")


def pressure_source(summ: BagSummary, p: Path) -> str:
    """The pressures a replay of bag ``p`` takes: ``"transducers"`` (``/rig/pressures``) if the bag has them, else
    ``"chambers"`` (``/rig/chamber_pressures``); InputDataError if it has neither."""
    if PRESSURES_TOPIC in summ.topics:
        return "transducers"
    if CHAMBER_PRESSURES_TOPIC in summ.topics:
        return "chambers"
    raise InputDataError(f"{p}: neither {PRESSURES_TOPIC} nor {CHAMBER_PRESSURES_TOPIC} is in the bag (it has "
                         f"{', '.join(sorted(summ.topics)) or 'none'})" + results_bag_hint(summ.topics))


def replay_topics(summ: BagSummary, p: Path) -> list[str]:
    """The rig topics a replay of bag ``p`` plays: the crank, the pressures it has (:func:`pressure_source`; both
    kinds if it has both), the probes if it has them; each checked (:func:`check_rig_topics`)."""
    pressure_source(summ, p)
    topics = [t for t in (CRANK_TOPIC, PRESSURES_TOPIC, CHAMBER_PRESSURES_TOPIC, PROBES_TOPIC)
              if t in summ.topics or t == CRANK_TOPIC]
    check_rig_topics(summ, p, topics)
    return topics


def _iter_samples(r: Any, p: Path, summ: BagSummary, topics: Sequence[str] | None, chunk_samples: int,
                  missing: str, channels: Mapping[str, Sequence[str]] | None,
                  validate: bool, first_samples: int = 0) -> Iterator[SampleChunk]:
    """:func:`iter_samples` over an open reader ``r`` of bag ``p``."""
    if topics is None:
        rig = sorted(t for t, s in summ.topics.items() if s.msgtype == JOINT_STATE and t.startswith("/rig/")
                     and t != CRANK_TOPIC)
        topics = [CRANK_TOPIC, *rig]
    topics = list(topics)
    check_rig_topics(summ, p, topics)
    chans = channels or {}
    dec = {t: _TopicDecoder(p, t, chans.get(t)) for t in topics}
    pend: dict[str, list[list[bytes] | NDArray[np.uint8]]] = {t: [] for t in topics}  # batches of messages
    # decoded but not yet emitted: per topic, deque of (stamps, pos, vel) blocks
    queues: dict[str, deque[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]] = \
        {t: deque() for t in topics}
    count = dict.fromkeys(topics, 0)
    last_stamp = dict.fromkeys(topics, -(2**62))
    hold: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]] | None] = dict.fromkeys(topics)
    driver = topics[0]
    emitted = 0
    block = max(64, chunk_samples)
    sizes = chunk_sizes(chunk_samples, first_samples)
    size = next(sizes)  # rows of the next chunk to emit

    def flush_topic(t: str) -> None:
        for raws in pend[t]:
            decode_batch(t, raws)
        pend[t] = []

    def decode_batch(t: str, raws: list[bytes] | NDArray[np.uint8]) -> None:
        if not len(raws):
            return
        st, po, ve = dec[t].decode(raws, count[t])
        d = np.diff(np.concatenate([[last_stamp[t]], st]))  # stamp order: always (rows are paired by stamp)
        bad = np.flatnonzero(d <= 0)
        if bad.size:
            i = int(bad[0])
            kind = "repeated" if d[i] == 0 else "out-of-order (decreasing)"
            raise InputDataError(f"{p}: {t}: sample {count[t] + i}: {kind} header stamp {int(st[i])} ns")
        if validate:
            fin = np.isfinite(po)
            if not fin.all():
                i, j = np.argwhere(~fin)[0]
                nm = (chans.get(t) or dec[t].names or ())[j]
                raise InputDataError(f"{p}: {t}: sample {count[t] + int(i)}: non-finite value {po[i, j]} "
                                     f"in channel {nm!r}")
            if ve.size and not np.isfinite(ve).all():
                i = int(np.argwhere(~np.isfinite(ve))[0][0])
                raise InputDataError(f"{p}: {t}: sample {count[t] + i}: non-finite velocity")
        if len(st):
            last_stamp[t] = int(st[-1])
        count[t] += len(raws)
        queues[t].append((st, po, ve))

    def take(t: str, upto: int | None) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Pop everything of topic t with stamp <= upto (all if None) from its queue."""
        q = queues[t]
        parts = []
        while q:
            st, po, ve = q[0]
            if upto is None or st[-1] <= upto:
                parts.append(q.popleft())
                continue
            k = int(np.searchsorted(st, upto, side="right"))
            if k:
                parts.append((st[:k], po[:k], ve[:k]))
                q[0] = (st[k:], po[k:], ve[k:])
            break
        if not parts:
            cols = dec[t].cols
            kp = len(cols) if cols is not None else len(dec[t].names or ())
            return np.zeros(0, np.int64), np.zeros((0, kp)), np.zeros((0, dec[t].n_vel))
        return (np.concatenate([x[0] for x in parts]), np.concatenate([x[1] for x in parts]),
                np.concatenate([x[2] for x in parts]))

    def emit(final: bool) -> Iterator[SampleChunk]:
        nonlocal emitted, size
        for t in topics:
            flush_topic(t)
        # rows are complete up to the smallest "latest stamp" over all topics; emitted in whole chunks of the
        # sizes' rows (the last one excepted), whatever the storage's own blocks
        upto = None if final else min(last_stamp.values())
        if upto is not None:
            ds = [blk[0] for blk in queues[driver]]
            avail = sum(int(np.searchsorted(s, upto, side="right")) for s in ds)
            m = 0
            cuts: list[int] = []  # the whole chunks these rows make
            while m + size <= avail:
                m += size
                cuts.append(size)
                size = next(sizes)
            if m == 0:
                return
            upto = int(np.concatenate(ds)[m - 1])
        st, po, ve = take(driver, upto)
        if not len(st):
            return
        pos = {driver: po}
        vel = {driver: ve}
        for t in topics[1:]:
            s2, p2, v2 = take(t, int(st[-1]))
            idx = np.searchsorted(s2, st)
            idxc = np.minimum(idx, max(len(s2) - 1, 0))
            ok = (idx < len(s2)) & (s2[idxc] == st) if len(s2) else np.zeros(len(st), bool)
            extra = np.setdiff1d(s2, st, assume_unique=True)
            if missing == "error" and (not ok.all() or extra.size):
                if not ok.all():
                    i = int(np.flatnonzero(~ok)[0])
                    near = ""
                    if len(s2):  # the nearest message of t: a topic stamped apart (another clock or read time)?
                        j_near = min((int(x) for x in (idx[i] - 1, idx[i]) if 0 <= x < len(s2)),
                                     key=lambda x: abs(int(s2[x]) - int(st[i])))
                        off_us = (int(s2[j_near]) - int(st[i])) * 1e-3
                        near = f"; its nearest message is stamped {off_us:+.1f} us from it"
                    raise InputDataError(f"{p}: {t}: no message with the stamp of {driver} sample "
                                         f"{emitted + i} ({int(st[i])} ns){near}: every topic of a sample must "
                                         "carry the same header stamp, the sample's acquisition time (the rig "
                                         "contract)")
                raise InputDataError(f"{p}: {t}: message with stamp {int(extra[0])} ns has no {driver} sample")
            if missing == "error":
                pos[t], vel[t] = p2[idxc], v2[idxc]
                continue
            # hold: last value at or before each driver stamp
            k = np.searchsorted(s2, st, side="right") - 1
            prev = hold[t]
            cols = p2.shape[1]
            pp = np.empty((len(st), cols))
            vv = np.empty((len(st), v2.shape[1]))
            have = k >= 0
            if have.any():
                pp[have], vv[have] = p2[k[have]], v2[k[have]]
            if (~have).any():
                if prev is None:
                    i = int(np.flatnonzero(~have)[0])
                    raise InputDataError(f"{p}: {t}: no message at or before {driver} sample {emitted + i} "
                                         f"({int(st[i])} ns) to hold")
                pp[~have], vv[~have] = prev
            if len(s2):
                hold[t] = (p2[-1], v2[-1])
            elif prev is not None:
                hold[t] = prev
            pos[t], vel[t] = pp, vv
        names = {t: tuple(chans[t]) if t in chans else (dec[t].names or ()) for t in topics}
        if final:  # the rest, in chunks of the next sizes (the last one shorter)
            cuts = []
            while sum(cuts) < len(st):
                cuts.append(size)
                size = next(sizes)
        lo = 0
        for piece in cuts:
            hi = min(lo + piece, len(st))
            yield SampleChunk(st[lo:hi], names, {t: v[lo:hi] for t, v in pos.items()},
                              {t: v[lo:hi] for t, v in vel.items()}, emitted + lo)
            lo = hi
        emitted += len(st)

    fast = _mcap_chunks_in_order(r, topics)
    if fast is not None:  # indexed MCAP: whole chunks, payloads gathered with numpy
        chunks, cid, mcap = fast
        seen = dict.fromkeys(topics, 0)
        for blocks in _mcap_blocks(mcap.bio, p, chunks, cid, first_samples * len(topics)):
            for topic, b in blocks.items():
                pend[topic].append(b)
                seen[topic] += len(b)
            yield from emit(final=False)
        _check_counts(p, seen, {t: summ.topics[t].count for t in topics})  # e.g. a chunk the index left out
    else:
        n_since = 0
        raws: dict[str, list[bytes]] = {t: [] for t in topics}
        for topic, _t, raw in _raw_messages(r, p, topics):
            raws[topic].append(raw)
            n_since += 1
            if n_since >= block * len(topics):
                n_since = 0
                for t in topics:
                    pend[t].append(raws[t])
                    raws[t] = []
                yield from emit(final=False)
        for t in topics:
            pend[t].append(raws[t])
    yield from emit(final=True)
    for t in topics[1:]:
        if queues[t] and missing == "error":
            st = queues[t][0][0]
            if len(st):
                raise InputDataError(f"{p}: {t}: message with stamp {int(st[0])} ns after the last {driver} sample")


def read_all(path: str | Path, topics: Sequence[str] | None = None, **kw: Any) -> SampleChunk:
    """Read a whole (small) bag into one :class:`SampleChunk` (tests, reports; not the replay path)."""
    chunks = list(iter_samples(path, topics, **kw))
    if not chunks:
        raise InputDataError(f"{path}: no samples")
    c0 = chunks[0]
    return SampleChunk(np.concatenate([c.stamp_ns for c in chunks]), c0.names,
                       {t: np.concatenate([c.position[t] for c in chunks]) for t in c0.position},
                       {t: np.concatenate([c.velocity[t] for c in chunks]) for t in c0.velocity}, 0)


class RigBagStream:
    """The replay's view of a rig bag: an iterable of :class:`orbiter_ros.records.RigChunk`.

    ``RigChunk.stamp_ns`` is each sample's header stamp (ns); ``RigChunk.t_s`` the time (s) since
    :attr:`t0_ns`, the stamp of the bag's first sample (float64 seconds of an epoch stamp would lose
    sub-µs resolution). Pressures come from
    ``/rig/pressures`` (``source="transducers"``: transducers + backchamber, suction, discharge, in the
    contract's order) or ``/rig/chamber_pressures`` (``source="chambers"``; ``source="auto"``: the first of
    the two in the bag, :attr:`source` says which); probes from
    ``/rig/probes`` when the bag has them (``probes=False`` skips them). ``chunk_samples`` bounds memory;
    ``first_samples``: the first chunks grow from it (:func:`iter_samples`).
    Validation as :func:`iter_samples` (plus: pressures must be > 0 Pa, shaft speed finite and >= 0);
    ``validate=False`` leaves the values to the consumer (stamp order and pairing are always checked):
    the replay does that so its pipeline can keep the good samples before a bad one.
    """

    def __init__(self, path: str | Path, *, source: str = "transducers", probes: bool = True,
                 chunk_samples: int = 4096, missing: str = "error", validate: bool = True,
                 pressure_channels: Sequence[str] | None = None,
                 probe_channels: Sequence[str] | None = None, first_samples: int = 0) -> None:
        if source not in ("transducers", "chambers", "auto"):
            raise InputDataError(f"pressure source must be 'transducers', 'chambers' or 'auto', got {source!r}")
        self.path = Path(path)
        self._reader: Any = _open_reader(self.path)
        try:
            self.summary = _summary_of(self._reader, self.path)
        except BaseException:
            self.close()
            raise
        if source == "auto":  # /rig/pressures (transducers) if the bag has it, else /rig/chamber_pressures
            try:
                source = pressure_source(self.summary, self.path)
            except InputDataError:
                self.close()
                raise
        self.source = source
        self.pressure_topic = PRESSURES_TOPIC if source == "transducers" else CHAMBER_PRESSURES_TOPIC
        self.probe_topic = PROBES_TOPIC if probes and PROBES_TOPIC in self.summary.topics else None
        self.topics = [CRANK_TOPIC, self.pressure_topic] + ([self.probe_topic] if self.probe_topic else [])
        self.channels: dict[str, Sequence[str]] = {}
        if pressure_channels is not None:
            self.channels[self.pressure_topic] = pressure_channels
        if probe_channels is not None and self.probe_topic:
            self.channels[self.probe_topic] = probe_channels
        self.chunk_samples, self.missing, self.validate = chunk_samples, missing, validate
        self.first_samples = first_samples
        self.t0_ns: int | None = None

    def warm_up(self) -> None:
        """Load the compiled MCAP record scan now, not in the first chunk's read."""
        from orbiter_ros.adapters._mcap_scan import warm_up

        warm_up()

    def __iter__(self) -> Iterator[RigChunk]:
        r, self._reader = self._reader, None  # the reader opened for the summary serves the first pass
        if r is None:
            r = _open_reader(self.path)
        try:
            for c in _iter_samples(r, self.path, self.summary, self.topics, self.chunk_samples, self.missing,
                                   self.channels, self.validate, self.first_samples):
                yield self._rig(c)
        finally:
            r.close()

    def close(self) -> None:
        """Close the bag if it was opened and never iterated (iteration closes it at its end)."""
        r, self._reader = self._reader, None
        if r is not None:
            r.close()

    def _rig(self, c: SampleChunk) -> RigChunk:
        """The RigChunk of a SampleChunk (with the checks of ``validate=True``)."""
        if self.t0_ns is None:
            self.t0_ns = int(c.stamp_ns[0])
        pr = c.position[self.pressure_topic]
        bad = implausible_pressures(pr)
        if self.validate and bad.any():
            i, j = np.argwhere(bad)[0]
            raise InputDataError(f"{self.path}: {self.pressure_topic}: sample {c.index0 + int(i)}: pressure "
                                 f"{pr[i, j]:g} Pa in channel {c.names[self.pressure_topic][j]!r} is "
                                 f"{pressure_problem(float(pr[i, j]))}")
        if c.velocity[CRANK_TOPIC].shape[1] < 1:
            raise InputDataError(f"{self.path}: {CRANK_TOPIC}: no velocity (shaft speed, rad/s) in the crank "
                                 "messages")
        om = c.velocity[CRANK_TOPIC][:, 0]
        if self.validate and (om < 0).any():
            i = int(np.flatnonzero(om < 0)[0])
            raise InputDataError(f"{self.path}: {CRANK_TOPIC}: sample {c.index0 + i}: shaft speed velocity[0] = "
                                 f"{om[i]:g} rad/s is negative (reverse rotation is outside the model)")
        t_s = (c.stamp_ns - self.t0_ns).astype(np.float64) * 1e-9
        return RigChunk(c.stamp_ns.copy(), t_s, c.crank_rad.copy(), c.omega_rad_s.copy(),
                        c.names[self.pressure_topic], pr,
                        c.names[self.probe_topic] if self.probe_topic else (),
                        c.position[self.probe_topic] if self.probe_topic else None)


@dataclass
class TopicBlock:
    """Consecutive messages of one JointState topic, decoded: header stamps (ns), positions, velocities."""

    topic: str
    index0: int
    names: tuple[str, ...]
    stamp_ns: NDArray[np.int64]
    log_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]


def iter_topic_blocks(path: str | Path, topics: Sequence[str], block: int = 4096) -> Iterator[TopicBlock]:
    """Decode each JointState topic of ``topics`` in blocks of ``block`` messages, without validation
    (for ``bag-info``, which reports every violation instead of stopping at the first)."""
    p = Path(path)
    dec = {t: _TopicDecoder(p, t, None) for t in topics}
    pend: dict[str, list[bytes]] = {t: [] for t in topics}
    logs: dict[str, list[int]] = {t: [] for t in topics}
    count = dict.fromkeys(topics, 0)

    def flush(t: str) -> TopicBlock:
        st, po, ve = dec[t].decode(pend[t], count[t])
        b = TopicBlock(t, count[t], dec[t].names or (), st, np.asarray(logs[t], dtype=np.int64), po, ve)
        count[t] += len(pend[t])
        pend[t], logs[t] = [], []
        return b

    for topic, log_ns, raw in iter_raw(p, topics):
        pend[topic].append(raw)
        logs[topic].append(log_ns)
        if len(pend[topic]) >= block:
            yield flush(topic)
    for tp in topics:
        if pend[tp]:
            yield flush(tp)
