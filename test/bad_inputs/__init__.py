"""The bad-input corpus, built by code (deterministic) into a directory: rig bags with one defect each.

Every case starts from the first samples of a bundled bag (``steady-high-load-a``, 1080 Hz) and
changes one thing. :data:`BAG_CASES` lists them with the expected outcome of ``orbiter replay``
and ``orbiter bag-info``: ``"error"`` (exit 2, one line naming the topic/channel and the sample)
or ``"continue"`` (exit 0 and a note naming the sample). :func:`tiled_rig` repeats the bundled
samples with shifted stamps, for long bags (interruption tests) and ``bench/longrun.py``.

No file of the corpus is committed: a truncated MCAP is a complete bag cut at a byte offset.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from orbiter_ros import contract
from orbiter_ros.adapters.bag import BagWriter, read_all, typestore
from orbiter_ros.cli._common import bundled_bags_dir
from orbiter_ros.records import RigChunk

SOURCE_BAG = "steady-high-load-a"
PERIOD_SAMPLES = 2160
"""Samples of the bundled steady bag that span exactly 2 s (120 revolutions at 60 Hz): it tiles seamlessly."""


@dataclass
class RigData:
    """Rig samples as arrays (one row per sample), the contents of a rig bag."""

    stamp_ns: NDArray[np.int64]
    crank_rad: NDArray[np.float64]
    omega_rad_s: NDArray[np.float64]
    pressure_names: tuple[str, ...]
    pressures_pa: NDArray[np.float64]
    probe_names: tuple[str, ...]
    probes_m: NDArray[np.float64]
    log_ns: NDArray[np.int64] | None = None
    """Bag log (receive) times; default the header stamps."""

    def copy(self) -> RigData:
        return replace(self, stamp_ns=self.stamp_ns.copy(), crank_rad=self.crank_rad.copy(),
                       omega_rad_s=self.omega_rad_s.copy(), pressures_pa=self.pressures_pa.copy(),
                       probes_m=self.probes_m.copy(), log_ns=None if self.log_ns is None else self.log_ns.copy())

    def take(self, keep: NDArray[np.bool_]) -> RigData:
        return replace(self, stamp_ns=self.stamp_ns[keep], crank_rad=self.crank_rad[keep],
                       omega_rad_s=self.omega_rad_s[keep], pressures_pa=self.pressures_pa[keep],
                       probes_m=self.probes_m[keep], log_ns=None if self.log_ns is None else self.log_ns[keep])

    def __len__(self) -> int:
        return len(self.stamp_ns)


_BASE: RigData | None = None


def base_rig() -> RigData:
    """All samples of the bundled steady bag (cached; callers get a copy)."""
    global _BASE
    if _BASE is None:
        c = read_all(bundled_bags_dir() / SOURCE_BAG)
        _BASE = RigData(c.stamp_ns, c.crank_rad, c.omega_rad_s, c.names[contract.PRESSURES_TOPIC],
                        c.position[contract.PRESSURES_TOPIC], c.names[contract.PROBES_TOPIC],
                        c.position[contract.PROBES_TOPIC])
    return _BASE.copy()


def tiled_rig(n_samples: int, start: int = 0) -> RigData:
    """Samples ``start .. start + n_samples`` of the bundled steady bag repeated every 2 s (stamps shifted)."""
    b = base_rig()
    k = np.arange(start, start + n_samples)
    rep, i = np.divmod(k, PERIOD_SAMPLES)
    st = b.stamp_ns[0] + rep * 2_000_000_000 + (b.stamp_ns[i] - b.stamp_ns[0])
    return RigData(st.astype(np.int64), b.crank_rad[i], b.omega_rad_s[i], b.pressure_names, b.pressures_pa[i],
                   b.probe_names, b.probes_m[i])


def tiled_chunks(n_samples: int, chunk: int = 4096) -> Iterator[RigChunk]:
    """:func:`tiled_rig` as a stream of RigChunks (``t_s`` from the first stamp), generated chunk by chunk."""
    t0 = None
    for a in range(0, n_samples, chunk):
        d = tiled_rig(min(chunk, n_samples - a), a)
        if t0 is None:
            t0 = int(d.stamp_ns[0])
        yield RigChunk(d.stamp_ns, (d.stamp_ns - t0).astype(np.float64) * 1e-9, d.crank_rad, d.omega_rad_s,
                       d.pressure_names, d.pressures_pa, d.probe_names, d.probes_m)


def write_rig_bag(path: Path, d: RigData, *, omit: tuple[str, ...] = (), float_array: tuple[str, ...] = (),
                  pressure_names: tuple[str, ...] | None = None) -> Path:
    """Write ``d`` as a contract rig bag (MCAP). ``omit``: topics left out; ``float_array``: topics
    written as ``std_msgs/msg/Float64MultiArray`` (the wrong type); ``pressure_names``: channel names."""
    pn = pressure_names or d.pressure_names
    with BagWriter(path, custom_data={"synthetic": "true", "corpus": "bad_inputs"}) as w:
        hs, pos, vel = [], [], []
        for topic, frame, names, p, v in (
                (contract.CRANK_TOPIC, "crank_case", ("crank",), d.crank_rad[:, None], d.omega_rad_s[:, None]),
                (contract.PRESSURES_TOPIC, "fixed_scroll", pn, d.pressures_pa, None),
                (contract.PROBES_TOPIC, "crank_case", d.probe_names, d.probes_m, None)):
            if topic in omit or topic in float_array:
                continue
            hs.append(w.add_joint_state_topic(topic, frame, names, with_velocity=v is not None))
            pos.append(p)
            vel.append(v)
        w.write_interleaved(hs, d.stamp_ns, pos, vel, log_time_ns=d.log_ns)
        for topic in float_array:
            conn = w.add_topic(topic, "std_msgs/msg/Float64MultiArray")
            ts = typestore()
            F64A = ts.types["std_msgs/msg/Float64MultiArray"]
            Lay = ts.types["std_msgs/msg/MultiArrayLayout"]
            arr = d.pressures_pa if topic == contract.PRESSURES_TOPIC else d.probes_m
            for k in range(len(d)):
                w.write_message(conn, int(d.stamp_ns[k]), F64A(layout=Lay(dim=[], data_offset=0), data=arr[k].copy()))
    return path


def truncate_mcap(bag: Path, fraction: float) -> Path:
    """Cut the bag's .mcap file to ``fraction`` of its bytes (a copy that was still being written)."""
    f = next(bag.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * fraction)])
    return bag


# --------------------------------------------------------------------------------------------
# the cases
# --------------------------------------------------------------------------------------------
N_SAMPLES = 400
"""Samples per corpus bag (0.37 s at 1080 Hz)."""
BAD = 250
"""The sample index where the defect starts."""


@dataclass(frozen=True)
class BagCase:
    """One defect: how to build the bag, and what ``orbiter replay`` / ``orbiter bag-info`` must do.

    ``replay`` / ``bag_info``: ``"error"`` (exit 2) or ``"continue"`` (exit 0); ``words``: every
    string must appear in the message (stderr for an error, the summary notes / bag-info output
    for a continue) — the topic or channel, and the sample (index or stamp).
    """

    name: str
    build: Callable[[Path], Path]
    replay: str
    bag_info: str
    replay_words: tuple[str, ...]
    bag_info_words: tuple[str, ...]
    why: str = ""
    extra: dict[str, str] = field(default_factory=dict)


def _stamp_s(k: int) -> str:
    """The pipeline's way of naming a sample: ``stamp <seconds> s`` of the base bag's sample ``k``."""
    return f"stamp {int(base_rig().stamp_ns[k]) * 1e-9:.6f} s"


def _bag(mutate: Callable[[RigData], RigData], **kw: tuple[str, ...]) -> Callable[[Path], Path]:
    def build(path: Path) -> Path:
        d = base_rig().take(np.arange(len(base_rig())) < N_SAMPLES)
        return write_rig_bag(path, mutate(d), **kw)  # type: ignore[arg-type]
    return build


def _set_pressure(value: float, ch: int = 1) -> Callable[[RigData], RigData]:
    def m(d: RigData) -> RigData:
        d.pressures_pa[BAD, ch] = value
        return d
    return m


def _backchamber_in_bar(d: RigData) -> RigData:
    """The backchamber transducer's channel recorded in bar (~21 "Pa"), the others in Pa."""
    d.pressures_pa[:, list(d.pressure_names).index("backchamber")] *= 1e-5
    return d


def _speed_unit(factor: float) -> Callable[[RigData], RigData]:
    """The shaft speed recorded in another unit: ``factor`` times its value in rad/s."""
    def m(d: RigData) -> RigData:
        d.omega_rad_s = d.omega_rad_s * factor
        return d
    return m


def _crank_in_revolutions(d: RigData) -> RigData:
    """The crank angle recorded in revolutions (0 to 1) instead of rad (the speed still in rad/s)."""
    d.crank_rad = d.crank_rad / (2 * math.pi)
    return d


def _crank_backwards(d: RigData) -> RigData:
    """An encoder counting the other way: the crank angle falls while the shaft speed is positive."""
    d.crank_rad = np.mod(-d.crank_rad, 2 * math.pi)
    return d


def _probes_in_mm(d: RigData) -> RigData:
    """The probe readings in mm (14 um as 0.014)."""
    d.probes_m = d.probes_m * 1e3
    return d


def _nan_probe(d: RigData) -> RigData:
    d.probes_m[BAD, 1] = float("nan")
    return d


def _repeat_stamp(d: RigData) -> RigData:
    d.log_ns = d.stamp_ns.copy()
    d.stamp_ns[BAD] = d.stamp_ns[BAD - 1]
    return d


def _swap_stamps(d: RigData) -> RigData:
    d.log_ns = d.stamp_ns.copy()  # received in order, stamped out of order
    d.stamp_ns[[BAD, BAD + 1]] = d.stamp_ns[[BAD + 1, BAD]]
    return d


def _crank_jump(d: RigData) -> RigData:
    d.crank_rad[BAD:] = np.mod(d.crank_rad[BAD:] + 1.5, 2 * math.pi)
    return d


def _stop_shaft(d: RigData) -> RigData:
    """The shaft stops for 60 samples (crank held, speed 0) and then carries on where it stopped."""
    a, b = BAD, BAD + 60
    adv = d.crank_rad[b] - d.crank_rad[a]
    d.crank_rad[a:b] = d.crank_rad[a]
    d.omega_rad_s[a:b] = 0.0
    d.crank_rad[b:] = np.mod(d.crank_rad[b:] - adv, 2 * math.pi)
    return d


def _negative_speed(d: RigData) -> RigData:
    d.omega_rad_s[BAD] = -d.omega_rad_s[BAD]
    return d


def _dropout(d: RigData) -> RigData:
    keep = np.ones(len(d), bool)
    keep[BAD:BAD + 50] = False
    return d.take(keep)


def _truncated(path: Path) -> Path:
    d = tiled_rig(3000)
    return truncate_mcap(write_rig_bag(path, d), 0.6)


def _ident(d: RigData) -> RigData:
    return d


def _damaged(path: Path) -> Path:
    """Seven bytes lost a third of the way into the .mcap (a faulty copy): every offset after them is wrong."""
    bag = _bag(_ident)(path)
    f = next(bag.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[:len(data) // 3] + data[len(data) // 3 + 7:])
    return bag


def _stamped_apart(path: Path) -> Path:
    """The pressures stamped 10 us after the crank (a rig whose DAQ stamps each topic at its own read): every
    message rewritten with rosbags, the pressures' header stamps shifted."""
    from rosbags.highlevel import AnyReader

    src = _bag(_ident)(path.with_name(path.name + "-src"))
    ts = typestore()
    with AnyReader([src], default_typestore=ts) as r, BagWriter(path) as w:
        conns = {c.topic: w.add_topic(c.topic, c.msgtype) for c in r.connections}
        for con, t, raw in r.messages():
            m = r.deserialize(raw, con.msgtype)
            if con.topic == contract.PRESSURES_TOPIC:
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(
                    m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec + STAMPED_APART_NS, 1_000_000_000)
            w.write_message(conns[con.topic], t, m)
    return path


def late_logged(path: Path, topic: str = contract.PRESSURES_TOPIC, delay_ns: int = 1_500_000) -> Path:
    """A valid corpus bag whose ``topic`` was logged ``delay_ns`` late, as ``ros2 bag record`` logs receive times: in
    the bag's (log-time) order that topic's message of a sample comes after the next sample's crank."""
    from rosbags.highlevel import AnyReader

    src = _bag(_ident)(path.with_name(path.name + "-src"))
    with AnyReader([src], default_typestore=typestore()) as r, BagWriter(path) as w:
        conns = {c.topic: w.add_topic(c.topic, c.msgtype) for c in r.connections}
        msgs = sorted((t + (delay_ns if con.topic == topic else 0), con.topic, bytes(raw))
                      for con, t, raw in r.messages())
        for t, tp, raw in msgs:
            w.write_raw(conns[tp], t, raw)
    return path


STAMPED_APART_NS = 10_000
"""How far the ``topics-stamped-apart`` case stamps its pressures after the crank (ns)."""
P, C = contract.PRESSURES_TOPIC, contract.CRANK_TOPIC
BAG_CASES: list[BagCase] = [
    BagCase("truncated-mcap", _truncated, "error", "error", ("cannot read bag", "cut short", "orbiter recover"),
            ("cannot read bag", "cut short", "orbiter recover"),
            "a bag still being written or cut by a full disk"),
    BagCase("damaged-mcap", _damaged, "error", "error", ("cannot read bag", "damaged", "orbiter recover"),
            ("cannot read bag", "damaged", "orbiter recover"), "bytes lost in a copy or by a faulty disk"),
    BagCase("wrong-type-pressures", _bag(_ident, float_array=(P,)), "error", "error",
            (P, "Float64MultiArray"), (P, "wrong type", "Float64MultiArray")),
    BagCase("missing-pressures", _bag(_ident, omit=(P,)), "error", "error", (P,), (P, "missing required topic")),
    BagCase("missing-crank", _bag(_ident, omit=(C,)), "error", "error", (C,), (C, "missing required topic")),
    BagCase("missing-channel", _bag(_ident, pressure_names=("t1", "t2", "tX", "t4", "t5", "backchamber",
                                                            "suction", "discharge")),
            "error", "error", (P, "t3"), (P, "t3")),
    BagCase("nan-pressure", _bag(_set_pressure(float("nan"))), "error", "error",
            (P, "'t2'", f"sample {BAD}"), (P, "'t2'", f"sample {BAD}")),
    BagCase("negative-pressure", _bag(_set_pressure(-2.0e5)), "error", "error",
            (P, "'t2'", f"sample {BAD}"), (P, "'t2'", f"sample {BAD}")),
    BagCase("absurd-pressure", _bag(_set_pressure(5.0e9)), "error", "error",
            (P, "'t2'", f"sample {BAD}"), (P, "'t2'", f"sample {BAD}")),
    BagCase("pressure-channel-in-bar", _bag(_backchamber_in_bar), "error", "error",
            (P, "'backchamber'", "below 5000 Pa", "in bar", "sample 0"),
            (P, "below 5000 Pa", "'backchamber'", "sample 0", "in bar"),
            "a transducer channel configured in bar: a model with almost no backchamber force"),
    BagCase("shaft-speed-in-hz", _bag(_speed_unit(1 / (2 * math.pi))), "error", "error",
            (C, "velocity[0] = 60 rad/s", "in Hz", "6.283 times"), (C, "velocity[0] = 60 rad/s", "in Hz"),
            "the model's orbiting inertia 40x too small, without a word"),
    BagCase("shaft-speed-in-rpm", _bag(_speed_unit(60 / (2 * math.pi))), "error", "error",
            (C, "velocity[0] = 3600 rad/s", "in rpm"), (C, "velocity[0] = 3600 rad/s", "in rpm"),
            "a crank-angle jump note at every sample, and a model seated on its thrust surface"),
    BagCase("crank-angle-in-revolutions", _bag(_crank_in_revolutions), "error", "error",
            (C, "velocity[0] = 376.991 rad/s", "0.1592 times", "in revolutions (0 to 1) rather than rad"),
            (C, "in revolutions (0 to 1) rather than rad"),
            "before: replayed, 0 complete revolutions, tilt error 4x the bundled bag's, no note"),
    BagCase("crank-angle-backwards", _bag(_crank_backwards), "error", "error",
            (C, "velocity[0] = 376.991 rad/s", "-1 times", "runs backwards against the shaft speed"),
            (C, "runs backwards against the shaft speed"),
            "before: replayed with the loads' phase mirrored, z_o error 3x the bundled bag's, no note"),
    BagCase("probes-in-mm", _bag(_probes_in_mm), "error", "error",
            ("/rig/probes", "in mm or um rather than m", "more than 1 mm"),
            ("/rig/probes", "beyond 1 mm", "sample 0", "in mm or um rather than m")),
    BagCase("nan-probe", _bag(_nan_probe), "error", "error", ("/rig/probes", "'p2'", f"sample {BAD}"),
            ("/rig/probes", "'p2'", f"sample {BAD}")),
    BagCase("topics-stamped-apart", _stamped_apart, "error", "error",
            (P, "no message with the stamp of /rig/crank sample 0", "+10.0 us", "same header stamp"),
            (P, "matches no /rig/crank sample"), "before: 'or replay with missing=hold', an option of the Python API"),
    BagCase("repeated-stamp", _bag(_repeat_stamp), "error", "error", ("repeated", f"sample {BAD}"),
            ("repeated", f"sample {BAD}")),
    BagCase("out-of-order-stamp", _bag(_swap_stamps), "error", "error", ("out-of-order", f"sample {BAD + 1}"),
            ("out-of-order", f"sample {BAD + 1}")),
    BagCase("negative-shaft-speed", _bag(_negative_speed), "error", "error", (C, "shaft speed", f"sample {BAD}"),
            (C, "shaft speed", f"sample {BAD}")),
    BagCase("crank-angle-jump", _bag(_crank_jump), "continue", "continue", ("crank-angle jump", _stamp_s(BAD)),
            ("crank-angle jump", f"sample {BAD}")),
    BagCase("zero-shaft-speed", _bag(_stop_shaft), "continue", "continue", ("shaft stopped", _stamp_s(BAD)),
            ("shaft stopped", f"sample {BAD}")),
    BagCase("short-dropout", _bag(_dropout), "continue", "continue", ("gap", _stamp_s(BAD + 50)),
            ("gap", f"sample {BAD}")),
]
CASES_BY_NAME = {c.name: c for c in BAG_CASES}
