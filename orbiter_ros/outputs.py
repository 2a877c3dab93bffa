"""The output topic contract of the node suite, and the message field values of each sample.

One table (:data:`OUTPUT_TOPICS`) and one function per topic that turns a pipeline chunk into the
per-sample field arrays. The rclpy nodes (``orbiter_ros.nodes``) and the offline results-bag
writer (``orbiter_ros.adapters.bag``/``orbiter_ros.pipeline``) both fill their messages from these,
so the ROS replay and the offline replay publish the same numbers. No ROS imports.

Topics (the README has the full table with units and frames):

- ``/orbiter/loads`` (geometry_msgs/WrenchStamped, frame ``orbiter``): force ``(F_x, F_y, F_z)`` N and
  torque ``(M_x, M_y, M_z)`` N m about ``O_o``, fixed-frame axes (the paper's Fig. 6 forcing).
- ``/orbiter/state`` (sensor_msgs/JointState): names ``z_o, theta_x, theta_y, crank``; position ``q``
  (m, rad, rad) and θ (rad); velocity ``q'`` and Ω (rad/s); effort ``q''`` (m/s², rad/s²) and 0.
- ``/orbiter/contact`` (JointState): names = contact families; effort = resultant normal force (N, >= 0);
  position = smallest gap (m); velocity = number of points in contact.
- ``/orbiter/wobble`` (JointState): :data:`WOBBLE_CHANNELS` (+ :data:`MEASURED_CHANNELS` with probes).
- ``/orbiter/events`` (diagnostic_msgs/DiagnosticArray): one status per finished contact episode.
- ``/diagnostics`` (DiagnosticArray): node health (samples in/out, lost, late, rejected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.records import FAMILIES, LOAD_COLUMNS, ContactEvent, LoadChunk, MonitorChunk, StateChunk

LOADS_TOPIC = "/orbiter/loads"
STATE_TOPIC = "/orbiter/state"
CONTACT_TOPIC = "/orbiter/contact"
WOBBLE_TOPIC = "/orbiter/wobble"
EVENTS_TOPIC = "/orbiter/events"
DIAGNOSTICS_TOPIC = "/diagnostics"

WRENCH = "geometry_msgs/msg/WrenchStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

ORBITER_FRAME = "orbiter"
STATE_CHANNELS = ("z_o", "theta_x", "theta_y", "crank")
"""``/orbiter/state`` names: the three coordinates, then the crank (angle rad, speed rad/s) of the sample."""
WOBBLE_CHANNELS = ("tilt_rad", "tilt_direction_rad", "z_o_m")
MEASURED_CHANNELS = ("measured_z_o_m", "measured_theta_x_rad", "measured_theta_y_rad",
                     "error_z_o_m", "error_theta_x_rad", "error_theta_y_rad")


@dataclass(frozen=True)
class OutputTopic:
    """One output topic: name, ROS type, frame and a one-line description with units."""

    name: str
    msgtype: str
    frame_id: str
    description: str


OUTPUT_TOPICS = (
    OutputTopic(LOADS_TOPIC, WRENCH, ORBITER_FRAME,
                "gas + backchamber + drive loads about O_o: force N, torque N m (paper Fig. 6)"),
    OutputTopic(STATE_TOPIC, JOINT_STATE, ORBITER_FRAME,
                "orbiter state z_o [m], theta_x, theta_y [rad]; velocity; effort = acceleration"),
    OutputTopic(CONTACT_TOPIC, JOINT_STATE, ORBITER_FRAME,
                "per contact family: effort = resultant force [N], position = min gap [m], velocity = active points"),
    OutputTopic(WOBBLE_TOPIC, JOINT_STATE, ORBITER_FRAME,
                "tilt magnitude [rad], tilt direction [rad], z_o [m]; measured (probes) and model-minus-measured"),
    OutputTopic(EVENTS_TOPIC, DIAGNOSTIC_ARRAY, "", "contact episodes: family, onset/release crank angle, peak force"),
    OutputTopic(DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY, "", "node health: samples in/out, lost, late, rejected"),
)


def wrench_fields(loads: LoadChunk) -> NDArray[np.float64]:
    """``(N, 6)``: force x, y, z then torque x, y, z for ``/orbiter/loads``."""
    c = loads.column
    return np.column_stack([c("Fx_N"), c("Fy_N"), c("Fz_N"), c("Mx_Nm"), c("My_Nm"), c("Mz_Nm")])


def loads_from_wrench(stamp_ns: NDArray[np.int64], t_s: NDArray[np.float64], crank_rad: NDArray[np.float64],
                      omega_rad_s: NDArray[np.float64], wrench: NDArray[np.float64], phi_ie_rad: float) -> LoadChunk:
    """The :class:`LoadChunk` of ``/orbiter/loads`` messages (the inverse of :func:`wrench_fields`): ``wrench``
    ``(N, 6)`` force x, y, z (N), torque x, y, z (N m); ``F_r``, ``F_t`` are ``F_x, F_y`` projected on
    ``e_r = (cos ψ, sin ψ)``, ``e_t = (sin ψ, −cos ψ)``, ``ψ = φ_ie − π/2 − θ`` (``orbiter_ros.model.loads``)."""
    w = np.asarray(wrench, dtype=np.float64)
    psi = phi_ie_rad - 0.5 * np.pi - np.asarray(crank_rad, dtype=np.float64)
    cs, sn = np.cos(psi), np.sin(psi)
    cols = {"Fz_N": w[:, 2], "Mx_Nm": w[:, 3], "My_Nm": w[:, 4], "Fx_N": w[:, 0], "Fy_N": w[:, 1],
            "Mz_Nm": w[:, 5], "Fr_N": w[:, 0] * cs + w[:, 1] * sn, "Ft_N": w[:, 0] * sn - w[:, 1] * cs}
    return LoadChunk(stamp_ns, t_s, crank_rad, omega_rad_s, np.column_stack([cols[c] for c in LOAD_COLUMNS]))


def state_fields(state: StateChunk) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """position, velocity, effort arrays ``(N, 4)`` of ``/orbiter/state`` (see :data:`STATE_CHANNELS`)."""
    return (np.column_stack([state.q, state.crank_rad]), np.column_stack([state.qd, state.omega_rad_s]),
            np.column_stack([state.qdd, np.zeros(len(state))]))


def contact_fields(state: StateChunk) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """position (min gap m), velocity (active points), effort (force N), each ``(N, families)``."""
    return state.min_gap_m, state.active_points.astype(np.float64), state.contact_force_N


def wobble_names(with_measured: bool) -> tuple[str, ...]:
    """Channel names of ``/orbiter/wobble``."""
    return WOBBLE_CHANNELS + (MEASURED_CHANNELS if with_measured else ())


def wobble_fields(mon: MonitorChunk) -> NDArray[np.float64]:
    """``(N, channels)`` values of ``/orbiter/wobble`` in the order of :func:`wobble_names`."""
    cols = [mon.tilt_rad, mon.tilt_direction_rad, mon.z_o_m]
    if mon.measured_q is not None and mon.error_q is not None:
        cols += [mon.measured_q[:, 0], mon.measured_q[:, 1], mon.measured_q[:, 2],
                 mon.error_q[:, 0], mon.error_q[:, 1], mon.error_q[:, 2]]
    return np.column_stack(cols)


END_OF_STREAM_SERVICE = "/monitor/end_of_stream"
"""The monitor's ``std_srvs/srv/Trigger``: the stream has ended, close the contact episodes still open (at the last
sample, as the offline replay does at the end of a bag) and publish them. ``bag_replay`` calls it when its bag ends;
after a live run, call it by hand."""
_END_OF_STREAM_CLOSED = " open contact episode(s) closed"


def end_of_stream_reply(n: int, stamp_ns: int | None) -> str:
    """The :data:`END_OF_STREAM_SERVICE` reply's message: how many episodes were closed, and at which stamp."""
    return f"{n}{_END_OF_STREAM_CLOSED} at the last sample (stamp {stamp_ns if stamp_ns is not None else 'none'} ns)"


def end_of_stream_count(message: str) -> int:
    """The episode count of an :func:`end_of_stream_reply` message (ValueError if it is not one)."""
    head = message.split(" ", 1)[0]
    if not head.isdigit() or not message.startswith(head + _END_OF_STREAM_CLOSED):
        raise ValueError(f"not an end-of-stream reply: {message!r}")
    return int(head)


EVENT_HARDWARE_ID = "orbiter_ros"
"""``hardware_id`` of the contact-episode DiagnosticStatus."""
EVENT_KEYS = ("family", "onset_t_s", "onset_crank_rad", "release_t_s", "release_crank_rad", "duration_s",
              "peak_force_N")
"""Keys of the contact-episode DiagnosticStatus (values: the family, then ``repr`` of the float, SI units)."""


def event_strings(ev: ContactEvent) -> tuple[str, ...]:
    """The strings of the DiagnosticStatus for one contact episode, flat: name, message, hardware id, then key,
    value for each of :data:`EVENT_KEYS` (the layout :func:`orbiter_ros.adapters.results.diagnostic_array_cdr`
    takes, without building key-value objects)."""
    on, off = math.degrees(ev.onset_crank_rad), math.degrees(ev.release_crank_rad)
    dur = ev.release_t_s - ev.onset_t_s
    return (f"orbiter/contact/{ev.family}",
            f"contact {ev.family}: onset {on:.1f} deg, release {off:.1f} deg, duration {dur * 1e3:.3f} ms, "
            f"peak {ev.peak_force_N:.1f} N", EVENT_HARDWARE_ID,
            "family", ev.family, "onset_t_s", repr(ev.onset_t_s), "onset_crank_rad", repr(ev.onset_crank_rad),
            "release_t_s", repr(ev.release_t_s), "release_crank_rad", repr(ev.release_crank_rad),
            "duration_s", repr(dur), "peak_force_N", repr(ev.peak_force_N))


def event_status(ev: ContactEvent) -> tuple[str, str, list[tuple[str, str]]]:
    """``(name, message, key-values)`` of the DiagnosticStatus for one contact episode."""
    s = event_strings(ev)
    return s[0], s[1], list(zip(s[3::2], s[4::2], strict=True))


CONTACT_CHANNELS = FAMILIES
