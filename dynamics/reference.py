"""A nominal motion to be tracked, sampled at the control period."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    """Nominal pose, twist and acceleration of the mass centre and yaw, one row per control cycle.

    Row n is the nominal state at time ``n * dt_s``. Angles are unwrapped (continuous).

    Attributes:
        dt_s: control period (s).
        pose: (x m, y m, q3 rad), Shape (N, 3).
        velocity: (vx m/s, vy m/s, q3dot rad/s), Shape (N, 3).
        accel: (ax m/s², ay m/s², q3ddot rad/s²), Shape (N, 3).
    """

    dt_s: float
    pose: np.ndarray
    velocity: np.ndarray
    accel: np.ndarray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise ValueError(f"dt_s must be a finite positive number, got {self.dt_s!r}")
        arrays = {"pose": self.pose, "velocity": self.velocity, "accel": self.accel}
        n = None
        for name, value in arrays.items():
            arr = np.ascontiguousarray(value, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite")
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise ValueError("pose, velocity and accel must have the same number of rows")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if n is None or n < 2:
            raise ValueError("a reference needs at least two samples")

    @property
    def n_steps(self) -> int:
        """Number of control cycles covered (rows − 1)."""
        return self.pose.shape[0] - 1

    @property
    def duration_s(self) -> float:
        """Time span of the reference (s)."""
        return self.n_steps * self.dt_s

    @property
    def t(self) -> np.ndarray:
        """Sample times (s), Shape (N,)."""
        return np.arange(self.pose.shape[0]) * self.dt_s
