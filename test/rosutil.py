"""Helpers for the tests that start real rclpy nodes over DDS, and read results bags back."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np


def isolated_domain() -> int:
    """A ROS domain id of this test process (so parallel runs do not see each other's topics)."""
    return 10 + os.getpid() % 200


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
