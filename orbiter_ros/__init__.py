"""orbiter_ros: axial dynamics of an orbiting scroll with axial compliance, for ROS 2.

Layers (see docs/architecture.md):

- ``orbiter_ros.model``: the functional core (geometry, loads, equations of motion,
  constraints, solver, wobble/contact analysis). numpy/numba only, no ROS imports.
- ``orbiter_ros.adapters``: rosbag2 (``rosbags``) and Rerun adapters.
- ``orbiter_ros.pipeline``: the one pipeline object shared by the nodes and the offline CLI.
- ``orbiter_ros.nodes``: thin rclpy node shells.
- ``orbiter_ros.cli``: the ``orbiter`` command.
"""

__version__ = "0.1.0"
