"""The test-rig topic contract, as data: the single source of truth for nodes, bag-info and replay.

The rig's data acquisition (DAQ) samples every channel at one fixed **time** rate,
:data:`SAMPLE_RATE_HZ` = 1080 Hz (one sample per 20° of crank at 60 Hz; time-based so a stopped
shaft and a start-up from rest are still sampled). All channels of one sample share the same
``header.stamp`` (the acquisition time). Each signal group of one sample is **one** multi-channel
stamped message, because one message per channel per sample (9+ channels × 1080 Hz) would exceed
the measured DDS ceiling of ~3–4k msgs/s per subscriber (SingleThreadedExecutor); and 1080 Hz, not
more, because every sample costs ~15–20 rclpy message operations across the suite (publish ~17 µs,
take ~27 µs each, measured) plus the stages' work, and the whole suite must replay at >= 2x real
time on 2 cores.

Standard messages only (common_interfaces). A multi-channel stamped sample is a
``sensor_msgs/msg/JointState`` used as a *stamped named-channel array*: ``name[i]`` is the channel,
``position[i]`` its value in SI units (see each topic's ``unit``). ``velocity``/``effort`` are empty
except on ``/rig/crank`` (``velocity[0]`` = shaft speed, rad/s).

This module has no ROS imports: topic types are the rosbag2/ROS 2 type names (``pkg/msg/Type``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from orbiter_ros.model.design import Design

#: DAQ sample rate (Hz): a fixed time rate, 1080 Hz = one sample per 20° of crank at 60 Hz.
SAMPLE_RATE_HZ = 1080.0
#: Sample period (ns) at :data:`SAMPLE_RATE_HZ`; stamps of sample ``k`` are ``t0 + k * SAMPLE_PERIOD_NS``
#: rounded to the nearest ns.
SAMPLE_PERIOD_NS = 1e9 / SAMPLE_RATE_HZ
#: Acquisition time of the first sample of the bundled synthetic bags: 2024-01-01T00:00:00Z (ns).
SYNTHETIC_EPOCH_NS = 1_704_067_200_000_000_000

JOINT_STATE = "sensor_msgs/msg/JointState"
CLOCK = "rosgraph_msgs/msg/Clock"

CRANK_TOPIC = "/rig/crank"
PRESSURES_TOPIC = "/rig/pressures"
CHAMBER_PRESSURES_TOPIC = "/rig/chamber_pressures"
PROBES_TOPIC = "/rig/probes"
CLOCK_TOPIC = "/clock"

#: Channels of ``/rig/pressures`` that follow the design's transducers, in this order.
PLENUM_PRESSURE_CHANNELS = ("backchamber", "suction", "discharge")
CRANK_CHANNEL = "crank"

PRESSURE_MAX_PA = 2.0e7
"""Largest plausible absolute pressure (Pa): above it a sample is rejected as absurd (200 bar)."""
PRESSURE_MIN_PA = 5.0e3
"""Smallest plausible absolute pressure (Pa): below it a sample is rejected (0.05 bar: no refrigerant or air
compressor runs near vacuum; R134a's saturation pressure at -40 °C is 51 kPa). What it catches: a channel recorded
in bar, kPa, psi or MPa, read as Pa (e.g. 10-34 "Pa" for 10-34 bar), which would give a model with almost no gas
load."""
UNIT_HINT = "in bar, kPa, psi or MPa rather than Pa? the rig contract's pressures are Pa absolute"
"""What a pressure out of the plausible range most likely means."""


def implausible_pressures(p_pa: np.ndarray) -> np.ndarray:
    """Where absolute pressures (Pa) are not plausible: outside [:data:`PRESSURE_MIN_PA`, :data:`PRESSURE_MAX_PA`],
    NaN included (:func:`pressure_problem` says why)."""
    return ~((p_pa >= PRESSURE_MIN_PA) & (p_pa <= PRESSURE_MAX_PA))


def pressure_problem(p_pa: float) -> str | None:
    """Why an absolute pressure (Pa) is not plausible (not finite, not positive, or outside [:data:`PRESSURE_MIN_PA`,
    :data:`PRESSURE_MAX_PA`], with :data:`UNIT_HINT`), or None: the one rule of the replay, the nodes and the bag
    reader (``np.isnan`` included: a NaN is "not finite")."""
    if not math.isfinite(p_pa):
        return "not finite"
    if p_pa <= 0:
        return "not positive (absolute pressure)"
    if p_pa < PRESSURE_MIN_PA:
        return f"below {PRESSURE_MIN_PA:g} Pa ({UNIT_HINT})"
    if p_pa > PRESSURE_MAX_PA:
        return f"above {PRESSURE_MAX_PA:g} Pa ({UNIT_HINT})"
    return None
PROBE_MAX_M = 1.0e-3
"""Largest plausible probe reading (m): the orbiter's axial travel is bounded by clearances of tens of µm. Above
it: readings in mm or µm read as m (14 µm as 0.014 or 14 "m"), or a probe not zeroed at the seated reference."""


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the contract.

    ``channels``: the JointState ``name`` entries (empty for non-JointState topics), in the order
    a writer must publish them; a reader must match by name, not position. ``unit`` is the SI unit
    of ``position[i]``; ``velocity_unit`` that of ``velocity[i]`` when velocity is used.
    """

    name: str
    msgtype: str
    frame_id: str
    channels: tuple[str, ...]
    unit: str
    rate_hz: float
    required: bool
    description: str
    velocity_unit: str = ""
    meaning: Mapping[str, str] = field(default_factory=dict)


def transducer_channels(design: Design) -> tuple[str, ...]:
    """The transducer channel names of ``/rig/pressures`` (the design's transducers, in order)."""
    return tuple(t.name for t in design.instrumentation.transducers)


def pressure_channels(design: Design) -> tuple[str, ...]:
    """All channels of ``/rig/pressures``: transducers + backchamber, suction, discharge (Pa abs)."""
    return transducer_channels(design) + PLENUM_PRESSURE_CHANNELS


def probe_channels(design: Design) -> tuple[str, ...]:
    """Channels of ``/rig/probes``: the design's proximity probes, in order (m)."""
    return tuple(p.name for p in design.instrumentation.probes)


def chamber_pressure_channels(chamber_names: Sequence[str]) -> tuple[str, ...]:
    """Channels of ``/rig/chamber_pressures``: the geometry's chamber names + ``backchamber`` (Pa abs)."""
    return (*tuple(chamber_names), "backchamber")


def rig_topics(design: Design, chamber_names: Sequence[str] | None = None) -> tuple[TopicSpec, ...]:
    """The rig topic contract for a design (its instrumentation names the channels).

    ``chamber_names``: the chamber names of ``orbiter_ros.model.geometry`` (s1, s2, c1.1, ...);
    ``None`` leaves the channels of the optional ``/rig/chamber_pressures`` unchecked (empty).
    """
    ch = chamber_pressure_channels(chamber_names) if chamber_names is not None else ()
    return (
        TopicSpec(CRANK_TOPIC, JOINT_STATE, "crank_case", (CRANK_CHANNEL,), "rad", SAMPLE_RATE_HZ, True,
                  "crank angle theta, wrapped to [0, 2*pi), and shaft speed Omega", velocity_unit="rad/s",
                  meaning={"position[0]": "crank angle theta (rad, [0, 2 pi))",
                           "velocity[0]": "shaft speed Omega = dtheta/dt (rad/s)"}),
        TopicSpec(PRESSURES_TOPIC, JOINT_STATE, "fixed_scroll", pressure_channels(design), "Pa", SAMPLE_RATE_HZ,
                  True, "absolute pressures: the fixed-scroll transducers, backchamber, suction and discharge"),
        TopicSpec(PROBES_TOPIC, JOINT_STATE, "crank_case", probe_channels(design), "m", SAMPLE_RATE_HZ, True,
                  "axial displacement of the baseplate bottom surface at each proximity probe "
                  "(+ towards the fixed scroll, zero at the seated reference)"),
        TopicSpec(CHAMBER_PRESSURES_TOPIC, JOINT_STATE, "fixed_scroll", ch, "Pa", SAMPLE_RATE_HZ, False,
                  "optional, for simulation-fed studies: absolute pressure of every chamber + backchamber"),
    )


#: ``/clock`` is published by the replayer (``use_sim_time``); a recorded rig bag need not contain it.
CLOCK_SPEC = TopicSpec(CLOCK_TOPIC, CLOCK, "", (), "s", SAMPLE_RATE_HZ, False,
                       "simulated time for use_sim_time (published by the bag replayer)")


@dataclass(frozen=True)
class Violation:
    """One contract violation: the topic, and a one-line reason (with the sample index/stamp)."""

    topic: str
    reason: str

    def __str__(self) -> str:
        return f"{self.topic}: {self.reason}"


def check_topics(topic_types: Mapping[str, str], topic_channels: Mapping[str, Sequence[str]],
                 specs: Iterable[TopicSpec]) -> list[Violation]:
    """Check a bag's topics, types and channel names against the contract.

    ``topic_types``: topic -> message type in the bag; ``topic_channels``: topic -> the JointState
    ``name`` list seen on it (e.g. of the first message). Returns the violations (empty = OK):
    missing required topics, wrong types, missing or unknown channels. Topics that are not part of
    the contract are allowed (a rig may record more), but not reported as violations.
    """
    out: list[Violation] = []
    for spec in (*tuple(specs), CLOCK_SPEC):
        if spec.name not in topic_types:
            if spec.required:
                out.append(Violation(spec.name, f"missing required topic (type {spec.msgtype})"))
            continue
        got = topic_types[spec.name]
        if got != spec.msgtype:
            out.append(Violation(spec.name, f"wrong type {got!r}, the contract says {spec.msgtype!r}"))
            continue
        if spec.msgtype != JOINT_STATE or spec.name not in topic_channels:
            continue
        names = list(topic_channels[spec.name])
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            out.append(Violation(spec.name, f"duplicate channel {dup[0]!r}"))
        if spec.channels:
            missing = [c for c in spec.channels if c not in names]
            unknown = [c for c in names if c not in spec.channels]
            if missing:
                out.append(Violation(spec.name, f"missing channel(s) {', '.join(missing)}"))
            if unknown:
                out.append(Violation(spec.name, f"unknown channel(s) {', '.join(unknown)} "
                                     f"(expected {', '.join(spec.channels)})"))
    return out


def contract_table_markdown(design: Design, chamber_names: Sequence[str] | None = None) -> str:
    """The README's contract table (topic, type, channels, units, frame, rate), generated from the data."""
    rows = ["| topic | type | channels (`name[i]`) | units | frame | rate | required |",
            "|---|---|---|---|---|---|---|"]
    for s in (*rig_topics(design, chamber_names), CLOCK_SPEC):
        unit = f"position: {s.unit}" + (f"; velocity: {s.velocity_unit}" if s.velocity_unit else "")
        if s.msgtype == CLOCK:
            unit = "s (builtin_interfaces/Time)"
        chans = ", ".join(s.channels) if s.channels else "—"
        rate = f"{s.rate_hz:g} Hz"
        rows.append(f"| `{s.name}` | `{s.msgtype}` | {chans} | {unit} | {s.frame_id or '—'} | {rate} | "
                    f"{'yes' if s.required else 'optional'} |")
    return "\n".join(rows)


def wrap_angle_rad(theta_rad: float) -> float:
    """Wrap an angle to ``[0, 2π)`` as the contract's crank channel requires."""
    w = math.fmod(theta_rad, 2 * math.pi)
    if w < 0:
        w += 2 * math.pi
    return 0.0 if w >= 2 * math.pi else w
