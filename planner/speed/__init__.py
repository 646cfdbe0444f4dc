"""The time-optimal speed profile along a path under rollover, traction and motor limits."""
