"""Thin rclpy node shells: parameters, topics and QoS; the physics lives in orbiter_ros.model."""
