"""The three processing nodes (pressure_ingest, dynamics, monitor) composed in one process.

ROS 2's component-container pattern for rclpy: one process, one EventsExecutor, three nodes. The
nodes and their topics are exactly those of the separate processes (messages still go through
DDS), but one process instead of three saves the context switches between them on a small
machine. ``orbiter suite --composed`` uses it.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.experimental import EventsExecutor

from orbiter_ros.nodes._base import STARTUP_ERRORS, init_ros, refuse_to_start, warn_misspelt_parameters
from orbiter_ros.nodes._ros import spin_until_shutdown


def main(argv: list[str] | None = None) -> int:
    """Console script ``orbiter_nodes [--ros-args ...]``: pressure_ingest + dynamics + monitor in one process."""
    from orbiter_ros.nodes.dynamics import Dynamics
    from orbiter_ros.nodes.monitor import Monitor
    from orbiter_ros.nodes.pressure_ingest import PressureIngest

    def preload() -> None:
        for cls in (PressureIngest, Dynamics, Monitor):
            cls.preload()

    if (rc := init_ros("orbiter_nodes", argv, preload)) is not None:
        return rc
    try:
        nodes = [PressureIngest(), Dynamics(), Monitor()]
    except STARTUP_ERRORS as e:
        return refuse_to_start("orbiter_nodes", e)
    declared = {name for n in nodes for name in n.list_parameters([], 0).names}
    for n in nodes:  # a -p NAME:=VALUE reaches all three: what goes unused is what none of them declares
        warn_misspelt_parameters(n, declared)
    ex = EventsExecutor()
    for n in nodes:
        ex.add_node(n)
    nodes[-1].get_logger().info("orbiter_nodes ready (pressure_ingest, dynamics, monitor)")
    try:
        spin_until_shutdown(ex)
    finally:
        ex.shutdown()
        for n in nodes:
            n.close()
            n.print_stats()
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
