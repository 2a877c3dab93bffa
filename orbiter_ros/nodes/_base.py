"""The parameters every orbiter node declares, and the design they load."""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from orbiter_ros.model.design import Design, load_design


def declare_design(node: Node) -> Design:
    """Declare ``design_file`` (YAML; empty = the bundled reference design) and load it."""
    node.declare_parameter("design_file", "", ParameterDescriptor(
        description="compressor design YAML (SI units); empty = bundled config/reference_compressor.yaml",
        read_only=True))
    path = str(node.get_parameter("design_file").value)
    return load_design(path or None)


class RunClock:
    """Run time (s) since the first sample this node has seen (the physics' time origin)."""

    def __init__(self) -> None:
        self.t0_ns: int | None = None

    def t_s(self, ns: int) -> float:
        if self.t0_ns is None:
            self.t0_ns = ns
        return float(ns - self.t0_ns) * 1e-9

    def reset(self) -> None:
        self.t0_ns = None
