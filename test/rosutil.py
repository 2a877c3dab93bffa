"""Helpers for the tests that start real rclpy nodes over DDS, and read results bags back."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

DOMAIN_IDS = 101
"""Test domains are 1..101: Fast DDS refuses ids above 232 (its ports would pass 65535: the process exits), and
ids up to 101 keep the ports out of Linux's ephemeral range (ROS 2 docs, "The ROS_DOMAIN_ID")."""


def isolated_domain(offset: int = 0) -> int:
    """A ROS domain id of this test process, ``offset`` ids on (so parallel runs do not see each other's topics);
    always a valid id in 1..:data:`DOMAIN_IDS`. Under pytest-xdist each of the N workers has ids of its own (the
    ids congruent to its number modulo N), so that two workers never share one, whatever their pids."""
    n = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    w = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0) % n
    span = DOMAIN_IDS - DOMAIN_IDS % n  # a multiple of n: the modulo keeps each worker's residue
    return 1 + ((os.getpid() + offset) * n + w) % span


def read_topics(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a bag, deserialised with rosbags: topic -> [(log_time_ns, msg)]."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for con, t, raw in r.messages():
            out.setdefault(con.topic, []).append((t, r.deserialize(raw, con.msgtype)))
    return out


def stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def numeric(msg: Any) -> np.ndarray:
    """The numbers of an output message as one float array."""
    if hasattr(msg, "wrench"):
        f, m = msg.wrench.force, msg.wrench.torque
        return np.array([f.x, f.y, f.z, m.x, m.y, m.z])
    if hasattr(msg, "position"):
        return np.concatenate([np.asarray(msg.position, float), np.asarray(msg.velocity, float),
                               np.asarray(msg.effort, float)])
    raise TypeError(type(msg))


def assert_close(a: object, b: object, where: str, rtol: float = 1e-12) -> None:
    """Two JSON trees equal: the same keys, lengths, strings and ints; floats to ``rtol`` (the node suite's numbers
    are the offline replay's to 1e-12)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_close(a[k], b[k], f"{where}/{k}", rtol)
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_close(x, y, f"{where}[{i}]", rtol)
    elif isinstance(a, float) and isinstance(b, float):
        assert abs(a - b) <= rtol * max(abs(a), abs(b)), (where, a, b)
    else:
        assert a == b, (where, a, b)


def copy_bag(src: Path, dst: Path, *, compress: bool = True) -> tuple[Path, dict[int, str]]:
    """``src``'s messages written again with orbiter's :class:`BagWriter` (MCAP chunks of 1 MiB of records, with
    their CRC; zstd unless ``compress=False``): the new .mcap file and its channel ids' topics."""
    from rosbags.highlevel import AnyReader

    from orbiter_ros.adapters.bag import BagWriter

    with AnyReader([src]) as r, BagWriter(dst, compress=compress) as w:
        conns: dict[str, Any] = {}
        for c, t, raw in r.messages():
            if c.topic not in conns:
                conns[c.topic] = w.add_topic(c.topic, c.msgtype)
            w.write_raw(conns[c.topic], t, raw)
        topics = {c.id: c.topic for c in w._w.connections}
    return next(dst.glob("*.mcap")), topics


def mcap_chunk_spans(data: bytes | bytearray) -> list[tuple[int, int]]:
    """``(start, end)`` byte offsets of each Chunk record of an MCAP file's bytes: its records walked from the magic
    up to the Footer (opcode, 8-byte length, content)."""
    import struct

    spans, o = [], 8
    while o < len(data) - 8 and data[o] != 0x02:
        op, ln = data[o], struct.unpack_from("<Q", data, o + 1)[0]
        if op == 0x06:
            spans.append((o, o + 9 + ln))
        o += 9 + ln
    return spans



def run_on_a_terminal(cmd: list[str], env: dict[str, str], timeout_s: float) -> tuple[int, str, str]:
    """Run ``cmd`` with its stderr on a pseudo-terminal (as in a shell, where progress bars show) and its stdout
    captured: (exit code, stdout, what reached the terminal)."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import termios
    import threading

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a terminal has a size
    got: list[bytes] = []

    def read() -> None:  # the terminal's buffer is small: drained while the command runs
        while True:
            try:
                b = os.read(master, 65536)
            except OSError:  # EIO: the command's end of the terminal is closed
                return
            if not b:
                return
            got.append(b)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    try:
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=slave, text=True, timeout=timeout_s, env=env)
    finally:
        os.close(slave)
        t.join(10)
        os.close(master)
    return r.returncode, r.stdout, b"".join(got).decode(errors="replace")
