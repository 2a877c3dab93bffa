"""``orbiter bag-info BAG``: topics, types, counts, rates, duration, and a check against the rig contract."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orbiter_ros import contract
from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, design_of
from orbiter_ros.errors import InputDataError

EPILOG = """\
examples:
  orbiter bag-info bags/steady-high-load-a
  orbiter bag-info my_rig_run/ --config my_design.yaml      # channels named by your design's instrumentation
  orbiter bag-info bags/startup --json | jq .violations

Checks (exit 2 and one line per violation if any fails): required topics present (/rig/crank,
/rig/pressures, /rig/probes), types sensor_msgs/msg/JointState, channel names as the design's
instrumentation (unknown / missing channels), header stamps strictly increasing on every topic (no
repeated or out-of-order stamps), every value finite, pressures > 0 Pa, crank angle in [0, 2 pi),
and every /rig/* sample sharing its stamp with a /rig/crank sample. A truncated or corrupt bag is
reported as one line, never a traceback.
"""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "bag-info", aliases=["bag_info"], help=command_help("bag_info"),
        description="Print a rosbag2 bag's topics, types, message counts, rates and duration, and check it "
        "against the rig topic contract (README 'Rig topic contract').",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("bag", metavar="BAG", help="bag directory (metadata.yaml + .mcap/.db3) or storage file")
    add_config_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=run)


@dataclass
class TopicStats:
    """Per-topic statistics gathered while scanning the bag."""

    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    names: tuple[str, ...] = ()
    repeated: int = 0
    decreasing: int = 0
    first_bad_stamp: str = ""
    nonfinite: int = 0
    first_nonfinite: str = ""
    nonpositive: int = 0
    first_nonpositive: str = ""
    crank_range: int = 0
    first_crank_range: str = ""
    absurd: int = 0
    first_absurd: str = ""
    low: int = 0
    first_low: str = ""
    far: int = 0  # /rig/probes: readings beyond contract.PROBE_MAX_M
    first_far: str = ""
    negative_speed: int = 0
    first_negative_speed: str = ""
    notes: list[str] = field(default_factory=list)
    last_crank: tuple[float, float] | None = None
    stamps: list[np.ndarray] = field(default_factory=list)
    lo: np.ndarray | None = None  # per channel, the smallest and largest finite position value
    hi: np.ndarray | None = None
    speed_first: float | None = None  # /rig/crank: shaft speed (rad/s), first, largest, last
    speed_max: float = -math.inf
    speed_last: float | None = None
    speeds: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (stamps, speeds) of /rig/crank
    speed_unit: Any = None  # /rig/crank: orbiter_ros.pipeline.SpeedUnitCheck


def scan(bag: Path, topics: Sequence[str]) -> dict[str, TopicStats]:
    """Decode every message of the JointState ``topics`` and collect the statistics the checks need."""
    from orbiter_ros.adapters.bag import iter_topic_blocks

    stats = {t: TopicStats() for t in topics}
    for b in iter_topic_blocks(bag, topics):
        s = stats[b.topic]
        n = len(b.stamp_ns)
        if not n:
            continue
        s.names = b.names
        prev = s.last_ns if s.last_ns is not None else None
        st = b.stamp_ns
        d = np.diff(st) if prev is None else np.diff(np.concatenate([[prev], st]))
        off = 1 if prev is None else 0
        rep = np.flatnonzero(d == 0)
        dec = np.flatnonzero(d < 0)
        s.repeated += rep.size
        s.decreasing += dec.size
        if (rep.size or dec.size) and not s.first_bad_stamp:
            i = int(min(rep[0] if rep.size else 1 << 62, dec[0] if dec.size else 1 << 62)) + off
            kind = "repeated" if d[i - off] == 0 else "decreasing"
            s.first_bad_stamp = f"sample {b.index0 + i} ({kind} stamp {int(st[i])} ns)"
        vals = np.concatenate([b.position, b.velocity], axis=1)
        bad = ~np.isfinite(vals)
        if bad.any():
            s.nonfinite += int(bad.any(axis=1).sum())
            if not s.first_nonfinite:
                i, j = np.argwhere(bad)[0]
                ch = (list(b.names) + [f"velocity[{k}]" for k in range(b.velocity.shape[1])])[j] \
                    if j < len(b.names) + b.velocity.shape[1] else f"[{j}]"
                s.first_nonfinite = f"sample {b.index0 + int(i)}, channel {ch!r}"
        if b.topic in (contract.PRESSURES_TOPIC, contract.CHAMBER_PRESSURES_TOPIC) and b.position.size:
            ok = np.isfinite(b.position)
            k, first = _flagged(ok & (b.position <= 0), b, "Pa")
            s.nonpositive, s.first_nonpositive = s.nonpositive + k, s.first_nonpositive or first
            k, first = _flagged(ok & (b.position > contract.PRESSURE_MAX_PA), b, "Pa")
            s.absurd, s.first_absurd = s.absurd + k, s.first_absurd or first
            k, first = _flagged(ok & (b.position > 0) & (b.position < contract.PRESSURE_MIN_PA), b, "Pa")
            s.low, s.first_low = s.low + k, s.first_low or first
        if b.topic == contract.PROBES_TOPIC and b.position.size:
            k, first = _flagged(np.isfinite(b.position) & (np.abs(b.position) > contract.PROBE_MAX_M), b, "m")
            s.far, s.first_far = s.far + k, s.first_far or first
        if b.topic == contract.CRANK_TOPIC and b.velocity.size:
            neg = b.velocity[:, 0] < 0
            if neg.any():
                s.negative_speed += int(neg.sum())
                if not s.first_negative_speed:
                    i = int(np.flatnonzero(neg)[0])
                    s.first_negative_speed = f"sample {b.index0 + i} ({b.velocity[i, 0]:g} rad/s)"
            _crank_notes(s, b.index0, st, b.position[:, 0], b.velocity[:, 0])
        if b.topic == contract.CRANK_TOPIC and b.position.size:
            th = b.position[:, 0]
            out = np.isfinite(th) & ((th < 0) | (th >= 2 * math.pi))
            if out.any():
                s.crank_range += int(out.sum())
                if not s.first_crank_range:
                    i = int(np.flatnonzero(out)[0])
                    s.first_crank_range = f"sample {b.index0 + i} ({th[i]:g} rad)"
        if b.position.size:
            fin = np.isfinite(b.position)
            lo = np.where(fin, b.position, np.inf).min(axis=0)
            hi = np.where(fin, b.position, -np.inf).max(axis=0)
            if s.lo is None or s.hi is None or s.lo.shape != lo.shape:
                s.lo, s.hi = lo, hi
            else:
                s.lo, s.hi = np.minimum(s.lo, lo), np.maximum(s.hi, hi)
        if b.topic == contract.CRANK_TOPIC and b.velocity.size:
            om = b.velocity[:, 0]
            if s.speed_first is None:
                s.speed_first = float(om[0])
            fin = om[np.isfinite(om)]
            s.speed_max = max(s.speed_max, float(fin.max()) if fin.size else -math.inf)
            s.speed_last = float(om[-1])
            s.speeds.append((st.copy(), om.copy()))
        s.count += n
        s.first_ns = int(st[0]) if s.first_ns is None else s.first_ns
        s.last_ns = int(st[-1])
        if b.topic.startswith("/rig/"):
            s.stamps.append(st.copy())
    return stats


def _flagged(mask: np.ndarray, b: Any, unit: str) -> tuple[int, str]:
    """How many samples of block ``b`` have a value flagged in ``mask`` (its positions' shape), and the first one
    ("sample k, channel 'x' = v unit"; "" when none)."""
    if not mask.any():
        return 0, ""
    i, j = np.argwhere(mask)[0]
    first = f"sample {b.index0 + int(i)}, channel {b.names[j]!r} = {b.position[i, j]:g} {unit}"
    return int(mask.any(axis=1).sum()), first


def _crank_notes(s: TopicStats, index0: int, st: np.ndarray, th: np.ndarray, om: np.ndarray) -> None:
    """Notes (not violations: the replay carries on) for gaps, crank-angle jumps and a stopped shaft,
    with the thresholds of ``orbiter_ros.pipeline.DynamicsStage``."""
    from orbiter_ros.pipeline import DynamicsStage

    period = 1.0 / contract.SAMPLE_RATE_HZ
    has = np.ones(len(st), bool)
    st_p, th_p, om_p = np.empty(len(st), np.int64), np.empty(len(st)), np.empty(len(st))
    st_p[1:], th_p[1:], om_p[1:] = st[:-1], th[:-1], om[:-1]
    if s.last_ns is None or s.last_crank is None:
        has[0] = False
        st_p[0], th_p[0], om_p[0] = st[0], th[0], om[0]
    else:
        st_p[0], (th_p[0], om_p[0]) = s.last_ns, s.last_crank
    s.last_crank = (float(th[-1]), float(om[-1]))
    dt = (st - st_p).astype(np.float64) * 1e-9
    r = th - (th_p + 0.5 * (om + om_p) * dt)
    r = r - 2 * np.pi * np.floor((r + np.pi) / (2 * np.pi))
    gap = has & (dt > DynamicsStage.GAP_SAMPLES * period)
    if s.speed_unit is None:
        from orbiter_ros.pipeline import SpeedUnitCheck

        s.speed_unit = SpeedUnitCheck()
    s.speed_unit.update(st, th, th_p, om, om_p, dt, has & ~gap)
    jump = has & ~gap & (dt > 0) & (np.abs(r) > DynamicsStage.CRANK_JUMP_RAD)
    stop = (om == 0) & (~has | (om_p != 0))
    for i in (int(k) for k in np.flatnonzero(gap | jump | stop)):
        if len(s.notes) >= 20:
            break
        if gap[i]:
            s.notes.append(f"gap of {dt[i] * 1e3:.1f} ms ({dt[i] / period - 1:.0f} samples missing) before sample "
                           f"{index0 + i} ({int(st[i])} ns): the replay bridges it")
        if jump[i]:
            s.notes.append(f"crank-angle jump of {np.degrees(r[i]):+.1f} deg at sample {index0 + i} "
                           f"({int(st[i])} ns): the replay carries on")
        if stop[i]:
            s.notes.append(f"shaft stopped (speed 0 rad/s) at sample {index0 + i} ({int(st[i])} ns): the replay "
                           "carries on")


def check_bag(bag: str | Path, design: Any) -> dict[str, Any]:
    """Summary and contract violations of a bag (the report of ``bag-info --json``)."""
    from orbiter_ros.adapters.bag import bag_summary

    p = Path(bag)
    summ = bag_summary(p)
    types = {t: s.msgtype for t, s in summ.topics.items()}
    js = [t for t, ty in types.items() if ty == contract.JOINT_STATE]
    stats = scan(p, js)
    chans = {t: stats[t].names for t in js if stats[t].count}
    from orbiter_ros.model.geometry import geometry_of

    specs = contract.rig_topics(design, geometry_of(design).names)
    viol = [str(v) for v in contract.check_topics(types, chans, specs)]
    for t in js:
        s = stats[t]
        if s.first_bad_stamp:
            viol.append(f"{t}: {s.repeated} repeated and {s.decreasing} out-of-order header stamp(s); first at "
                        f"{s.first_bad_stamp}")
        if s.nonfinite:
            viol.append(f"{t}: {s.nonfinite} sample(s) with non-finite values; first at {s.first_nonfinite}")
        if s.nonpositive:
            viol.append(f"{t}: {s.nonpositive} sample(s) with pressure <= 0 Pa; first at {s.first_nonpositive}")
        if s.crank_range:
            viol.append(f"{t}: {s.crank_range} crank angle(s) outside [0, 2 pi); first at {s.first_crank_range}")
        if s.absurd:
            viol.append(f"{t}: {s.absurd} sample(s) with pressure above {contract.PRESSURE_MAX_PA:g} Pa; first at "
                        f"{s.first_absurd} ({contract.UNIT_HINT})")
        if s.low:
            viol.append(f"{t}: {s.low} sample(s) with pressure below {contract.PRESSURE_MIN_PA:g} Pa; first at "
                        f"{s.first_low} ({contract.UNIT_HINT})")
        if s.far:
            viol.append(f"{t}: {s.far} sample(s) with a reading beyond {contract.PROBE_MAX_M * 1e3:g} mm of axial "
                        f"travel; first at {s.first_far} (in mm or um rather than m, or not zeroed at the seated "
                        "reference?)")
        if s.speed_unit is not None and s.speed_unit.error:
            viol.append(s.speed_unit.error)
        if s.negative_speed:
            viol.append(f"{t}: {s.negative_speed} sample(s) with negative shaft speed velocity[0] (reverse rotation); "
                        f"first at {s.first_negative_speed}")
    # every /rig/* sample shares its stamp with a crank sample
    if contract.CRANK_TOPIC in stats and stats[contract.CRANK_TOPIC].stamps:
        crank = np.concatenate(stats[contract.CRANK_TOPIC].stamps)
        for t in js:
            if t == contract.CRANK_TOPIC or not t.startswith("/rig/") or not stats[t].stamps:
                continue
            st = np.concatenate(stats[t].stamps)
            orphan = np.setdiff1d(st, crank)
            missing = np.setdiff1d(crank, st)
            if orphan.size:
                viol.append(f"{t}: {orphan.size} message(s) whose header stamp matches no {contract.CRANK_TOPIC} "
                            f"sample; first {int(orphan[0])} ns")
            if missing.size and t != contract.CHAMBER_PRESSURES_TOPIC:
                viol.append(f"{t}: no message for {missing.size} {contract.CRANK_TOPIC} sample(s); first at "
                            f"{int(missing[0])} ns")
    ranges: dict[str, dict[str, list[float]]] = {}  # per topic and channel: [min, max] of the finite values (SI)
    for t in js:
        lo, hi = stats[t].lo, stats[t].hi
        if lo is not None and hi is not None:
            ranges[t] = {c: [float(lo[j]), float(hi[j])] for j, c in enumerate(stats[t].names)
                         if j < len(lo) and np.isfinite(lo[j])}
    topics_out = {}
    for t, ts in summ.topics.items():
        st_ = stats.get(t)
        dur = ((st_.last_ns or 0) - (st_.first_ns or 0)) / 1e9 if st_ and st_.count else 0.0
        rate = (st_.count - 1) / dur if st_ and st_.count > 1 and dur > 0 else None
        topics_out[t] = {"type": ts.msgtype, "count": ts.count, "rate_hz": rate, "duration_s": dur,
                         "channels": list(st_.names) if st_ else []}
    return {"bag": str(p), "storage": summ.storage, "messages": summ.message_count,
            "start_ns": summ.start_ns, "duration_s": summ.duration_s, "custom_data": summ.custom_data,
            "synthetic": summ.custom_data.get("synthetic") == "true", "topics": topics_out, "violations": viol,
            "notes": [f"{t}: {n}" for t in js for n in stats[t].notes], "ranges": ranges,
            "shaft_speed": _shaft_speed(stats.get(contract.CRANK_TOPIC), summ.start_ns)}


def _shaft_speed(s: TopicStats | None, start_ns: int) -> dict[str, Any] | None:
    """The shaft speed (Hz) at the first and last crank sample, its largest value, and when it first reaches 95 %
    of that (s from the bag's start); ``startup``: the first speed is below half of the largest."""
    from orbiter_ros.report import is_startup_speed

    if s is None or s.speed_first is None or not math.isfinite(s.speed_max) or s.speed_max <= 0:
        return None
    st = np.concatenate([a for a, _ in s.speeds])
    om = np.concatenate([b for _, b in s.speeds])
    i = int(np.argmax(om >= 0.95 * s.speed_max))
    return {"first_hz": s.speed_first / (2 * math.pi), "max_hz": s.speed_max / (2 * math.pi),
            "last_hz": (s.speed_last or 0.0) / (2 * math.pi), "t_95_s": (int(st[i]) - start_ns) / 1e9,
            "startup": is_startup_speed(s.speed_first, s.speed_max)}


RANGE_UNITS = {contract.PRESSURES_TOPIC: ("bar abs", 1e-5), contract.CHAMBER_PRESSURES_TOPIC: ("bar abs", 1e-5),
               contract.PROBES_TOPIC: ("um", 1e6)}
"""How ``bag-info`` prints the channels' ranges: unit and scale from SI, per topic (others: SI)."""


def run(args: argparse.Namespace) -> int:

    design = design_of(args)
    rep = check_bag(args.bag, design)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        syn = "  [SYNTHETIC: simulated rig data]" if rep["synthetic"] else ""
        print(f"bag: {rep['bag']}  ({rep['storage']}, {rep['messages']} messages, {rep['duration_s']:.3f} s){syn}")
        if rep["custom_data"]:
            print("metadata: " + ", ".join(f"{k}={v}" for k, v in sorted(rep["custom_data"].items())))
        print(f"{'topic':<26} {'type':<30} {'count':>8} {'rate [Hz]':>10}  channels")
        for t, d in sorted(rep["topics"].items()):
            rate = f"{d['rate_hz']:.2f}" if d["rate_hz"] else "-"
            print(f"{t:<26} {d['type']:<30} {d['count']:>8} {rate:>10}  {', '.join(d['channels'])}")
        sp = rep["shaft_speed"]
        if sp is not None:
            what = " (a start-up)" if sp["startup"] else ""
            print(f"shaft speed: {sp['first_hz']:.2f} Hz at the start, {sp['last_hz']:.2f} at the end, "
                  f"{sp['max_hz']:.2f} at most; 95 % of that from t = {sp['t_95_s']:.3f} s{what}")
        for t, ch in sorted(rep["ranges"].items()):
            if t == contract.CRANK_TOPIC or not ch:
                continue
            unit, k = RANGE_UNITS.get(t, ("SI", 1.0))
            print(f"{t} range [{unit}]: " + ", ".join(f"{c} {lo * k:.3g} to {hi * k:.3g}"
                                                       for c, (lo, hi) in ch.items()))
        for n in rep["notes"]:
            print(f"note: {n}")
        if not rep["violations"]:
            print(f"contract: OK (design {design.name}; {contract.SAMPLE_RATE_HZ:g} Hz nominal)")
    if rep["violations"]:
        from orbiter_ros.adapters.bag import results_bag_hint

        if not args.json:
            for v in rep["violations"]:
                print(f"violation: {v}")
        raise InputDataError(f"{args.bag}: {len(rep['violations'])} contract violation(s): {rep['violations'][0]}"
                             + results_bag_hint(rep["topics"]))
    return 0
