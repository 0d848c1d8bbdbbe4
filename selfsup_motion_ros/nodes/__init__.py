"""Thin rclpy nodes: subscribe, convert with the adapters, hand to the core, publish. One node per module."""
