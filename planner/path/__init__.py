"""Smooth drivable paths along a route: splines, analytic paths and the yaw law."""
