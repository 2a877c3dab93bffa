"""Raw CDR encode/decode of the suite's fixed-layout messages (JointState, WrenchStamped).

Every sample crosses the suite as several small messages; building and parsing rclpy message
objects costs more CPU than the DDS transfer itself. The nodes therefore subscribe with
``raw=True`` and publish serialised bytes: a JointState whose frame and channel names do not
change from sample to sample has a fixed byte layout (``orbiter_ros.adapters.bag``'s template),
so decoding is one layout check plus ``numpy.frombuffer`` and encoding is a template copy. A
message whose layout differs (other names, other counts) falls back to rclpy's deserialiser, so
anything a standard publisher sends is still understood.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.adapters.bag import _js_build, _js_parse_layout, _JsLayout, header_stamp_ns

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Joint:
    """A decoded JointState: stamp (ns), names, position/velocity/effort (float64 arrays)."""

    stamp_ns: int
    names: tuple[str, ...]
    position: F64
    velocity: F64
    effort: F64


class JointStateDecoder:
    """Decodes raw JointState messages of one topic, caching the byte layout of the last one."""

    def __init__(self) -> None:
        self._lay: _JsLayout | None = None
        self._prefix = b""

    def decode(self, raw: bytes) -> Joint:
        lay = self._lay
        if lay is None or len(raw) != lay.size or raw[12:lay.prefix_end] != self._prefix:
            lay = _js_parse_layout(raw)
            if lay is None:
                return _slow(raw)
            self._lay, self._prefix = lay, bytes(raw[12:lay.prefix_end])
        buf = memoryview(raw)

        def arr(off: int, n: int) -> F64:
            return np.frombuffer(buf, dtype="<f8", count=n, offset=off).astype(np.float64)

        return Joint(header_stamp_ns(raw), lay.names, arr(lay.pos_off, lay.n_pos), arr(lay.vel_off, lay.n_vel),
                     arr(lay.eff_off, lay.n_eff))


def _slow(raw: bytes) -> Joint:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    m = deserialize_message(raw, JointState)
    return Joint(int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec), tuple(m.name),
                 np.asarray(m.position, float), np.asarray(m.velocity, float), np.asarray(m.effort, float))


class JointStateEncoder:
    """Serialises JointState samples with fixed frame and names (position, velocity, effort of equal length)."""

    def __init__(self, frame_id: str, names: Sequence[str], velocity: bool = True, effort: bool = True) -> None:
        n = len(names)
        self.template, self.lay = _js_build(frame_id, names, n if velocity else 0, n if effort else 0)

    def encode(self, ns: int, position: F64, velocity: F64 | None = None, effort: F64 | None = None) -> bytes:
        b = bytearray(self.template)
        lay = self.lay
        struct.pack_into("<iI", b, 4, ns // 1_000_000_000, ns % 1_000_000_000)
        for off, k, a in ((lay.pos_off, lay.n_pos, position), (lay.vel_off, lay.n_vel, velocity),
                          (lay.eff_off, lay.n_eff, effort)):
            if k:
                b[off:off + 8 * k] = np.ascontiguousarray(a, dtype="<f8").tobytes()
        return bytes(b)


class WrenchCodec:
    """WrenchStamped with a fixed frame: header, then force xyz and torque xyz (float64)."""

    def __init__(self, frame_id: str = "") -> None:
        fid = frame_id.encode() + b"\x00"
        b = bytearray(b"\x00\x01\x00\x00") + b"\x00" * 8 + struct.pack("<I", len(fid)) + fid
        b += b"\x00" * ((-(len(b) - 4)) % 8)
        self.off = len(b)
        self.template = bytes(b + b"\x00" * 48)

    def encode(self, ns: int, f6: F64) -> bytes:
        b = bytearray(self.template)
        struct.pack_into("<iI", b, 4, ns // 1_000_000_000, ns % 1_000_000_000)
        b[self.off:self.off + 48] = np.ascontiguousarray(f6, dtype="<f8").tobytes()
        return bytes(b)

    @staticmethod
    def decode(raw: bytes) -> tuple[int, F64]:
        """Stamp (ns) and ``(Fx, Fy, Fz, Mx, My, Mz)`` of any serialised WrenchStamped."""
        (flen,) = struct.unpack_from("<I", raw, 12)
        off = 16 + flen
        off += (-(off - 4)) % 8
        if len(raw) < off + 48:
            raise ValueError("WrenchStamped too short")
        return header_stamp_ns(raw), np.frombuffer(raw, dtype="<f8", count=6, offset=off).astype(np.float64)


class ChannelPicker:
    """Picks named channels out of decoded JointStates (index arrays cached per name layout)."""

    def __init__(self, want: Sequence[str], topic: str) -> None:
        self.want = tuple(want)
        self.topic = topic
        self._cache: dict[tuple[str, ...], NDArray[np.intp]] = {}

    def index(self, names: tuple[str, ...]) -> NDArray[np.intp]:
        ix = self._cache.get(names)
        if ix is None:
            pos = {n: i for i, n in enumerate(names)}
            missing = [n for n in self.want if n not in pos]
            if missing:
                raise ValueError(f"{self.topic}: missing channel(s) {', '.join(missing)}")
            ix = self._cache[names] = np.array([pos[n] for n in self.want], dtype=np.intp)
        return ix

    def position(self, j: Joint) -> F64:
        if j.position.size != len(j.names):
            raise ValueError(f"{self.topic}: {len(j.names)} names but {j.position.size} positions")
        return j.position[self.index(j.names)]

    def field(self, j: Joint, values: F64, what: str) -> F64:
        if values.size != len(j.names):
            raise ValueError(f"{self.topic}: {len(j.names)} names but {values.size} {what} values")
        return values[self.index(j.names)]


# ------------------------------------------------------------------------------------------------
# Blocks: several samples' serialised messages in one internal message
#
# Every message that crosses a process costs a thread wake-up on both sides (~40-90 us of CPU on a
# small VM, measured), far more than its bytes. The suite's internal hops that carry every output
# of a sample (ingest -> dynamics -> monitor -> the results recorder in bag_replay) therefore go as
# blocks of samples on hidden topics, as a valid ``std_msgs/msg/UInt8MultiArray`` whose data is a
# sequence of records ``(kind: u8, length: u32 LE, bytes)``; each record is one per-sample message
# exactly as it is published on its documented topic (the results bag gets those very bytes).

BLOCK_MSGTYPE = "std_msgs/msg/UInt8MultiArray"
INGEST_BLOCK_TOPIC = "/orbiter/_ingest_block"
"""pressure_ingest -> dynamics: per sample its crank and loads records."""
DYNAMICS_BLOCK_TOPIC = "/orbiter/_dynamics_block"
"""dynamics -> monitor: per sample its loads, state, contact and timing records."""
RECORD_BLOCK_TOPIC = "/orbiter/_record"
"""monitor -> bag_replay: per sample loads, state, contact, timing, wobble (and events) records."""

LOADS, STATE, CONTACT, WOBBLE, EVENTS, TIMING, CRANK = 1, 2, 3, 4, 5, 6, 7
"""Record kinds. TIMING: ``<qq`` the sample's stamp (ns) and ``time.monotonic_ns()`` when dynamics
published its state (the end of the crank sample -> state latency)."""

_REC = struct.Struct("<BI")
_BLOCK_HEAD = struct.Struct("<4sIII")  # encapsulation, layout.dim (empty), layout.data_offset, len(data)
TIMING_REC = struct.Struct("<qq")


class BlockWriter:
    """Collects records of several samples; :meth:`take` returns them as one serialised block."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.samples = 0

    def add(self, kind: int, raw: bytes) -> None:
        self.parts.append(_REC.pack(kind, len(raw)))
        self.parts.append(raw)

    def take(self) -> bytes:
        payload = b"".join(self.parts)
        self.parts = []
        self.samples = 0
        return _BLOCK_HEAD.pack(b"\x00\x01\x00\x00", 0, 0, len(payload)) + payload


def block_records(raw: bytes) -> list[tuple[int, bytes]]:
    """The ``(kind, bytes)`` records of a serialised block (raises ValueError when it is not one)."""
    if len(raw) < _BLOCK_HEAD.size:
        raise ValueError("block message too short")
    _, ndim, _, n = _BLOCK_HEAD.unpack_from(raw, 0)
    if ndim != 0 or _BLOCK_HEAD.size + n > len(raw):
        raise ValueError("not an orbiter block (UInt8MultiArray with dimensions, or truncated)")
    out = []
    off, end = _BLOCK_HEAD.size, _BLOCK_HEAD.size + n
    while off < end:
        kind, k = _REC.unpack_from(raw, off)
        off += _REC.size
        if off + k > end:
            raise ValueError("truncated record in block")
        out.append((kind, raw[off:off + k]))
        off += k
    return out


def split_block(raw: bytes, last: int, needs: tuple[int, ...],
                  stamp: Callable[[bytes], int]) -> list[tuple[int, dict[int, bytes]]]:
    """The samples of a serialised block: the records up to each record of kind ``last`` are one sample's
    ``{kind: bytes}``, kept when it has every kind in ``needs``, keyed by ``stamp(that last record)`` (ns).
    Raises ValueError when the message is not a block."""
    parts: list[tuple[int, dict[int, bytes]]] = []
    part: dict[int, bytes] = {}
    for kind, rec in block_records(raw):
        part[kind] = rec
        if kind == last:
            if all(k in part for k in needs):
                parts.append((stamp(rec), part))
            part = {}
    return parts
