"""A payload and the operating limits a fleet sets below the vehicle's physics.

Both are plain data carried by ``dynamics.Vehicle`` (``payload``, ``operating``), so every
stage that receives the vehicle sees them: the payload changes mass, mass centre and inertia in
eq. (1)/(2); the operating limits bound the planned motion (``planner.profile``), the traction
rows (``dynamics.limits.force_limits``) and the verification (``planner.verify.verdict``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _finite(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number, got {value!r:.60}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


@dataclass(frozen=True)
class Payload:
    """A load carried on the vehicle, a point mass at its centre of mass.

    Attributes:
        mass_kg: its mass (kg), > 0.
        offset_m: horizontal position (dx, dy) of its mass centre from the triangle centroid,
            body frame (m).
        height_m: height of its mass centre above the floor (m), >= 0.
    """

    mass_kg: float
    offset_m: tuple[float, float] = (0.0, 0.0)
    height_m: float = 0.5

    def __post_init__(self) -> None:
        mass = _finite(self.mass_kg, "payload.mass_kg")
        if mass <= 0.0:
            raise ValueError(f"payload.mass_kg must be > 0 kg, got {mass!r}")
        offset = tuple(self.offset_m) if isinstance(self.offset_m, list | tuple) else None
        if offset is None or len(offset) != 2:
            raise ValueError(f"payload.offset_m must be [dx, dy] in metres, got {self.offset_m!r}")
        offset = tuple(_finite(v, "payload.offset_m") for v in offset)
        height = _finite(self.height_m, "payload.height_m")
        if height < 0.0:
            raise ValueError(f"payload.height_m must be >= 0 m, got {height!r}")
        object.__setattr__(self, "mass_kg", mass)
        object.__setattr__(self, "offset_m", offset)
        object.__setattr__(self, "height_m", height)


@dataclass(frozen=True)
class OperatingLimits:
    """What a plan may use, below the physical limits (``None`` = no such limit).

    Attributes:
        max_speed_mps: largest speed of the mass centre (m/s).
        max_accel_mps2: largest path acceleration s̈ (m/s²).
        max_decel_mps2: largest path deceleration −s̈ (m/s²).
        max_yaw_rate_radps: largest |q̇3| (rad/s).
        traction_fraction: the share of μ F_z a planned drive force may use, in (0, 1]: the
            traction rows read |F_f,i| <= fraction · μ F_z,i. The plant still slips at μ F_z.
    """

    max_speed_mps: float | None = None
    max_accel_mps2: float | None = None
    max_decel_mps2: float | None = None
    max_yaw_rate_radps: float | None = None
    traction_fraction: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_accel_mps2", "max_decel_mps2", "max_yaw_rate_radps"):
            value = getattr(self, name)
            if value is None:
                continue
            value = _finite(value, f"limits.{name}")
            if value <= 0.0:
                raise ValueError(f"limits.{name} must be > 0 (or absent), got {value!r}")
            object.__setattr__(self, name, value)
        frac = _finite(self.traction_fraction, "limits.traction_fraction")
        if not 0.0 < frac <= 1.0:
            raise ValueError(f"limits.traction_fraction must lie in (0, 1], got {frac!r}")
        object.__setattr__(self, "traction_fraction", frac)

    @property
    def speed_cap_mps(self) -> float:
        """``max_speed_mps`` or ``inf``."""
        return math.inf if self.max_speed_mps is None else self.max_speed_mps

    @property
    def accel_cap_mps2(self) -> float:
        """``max_accel_mps2`` or ``inf``."""
        return math.inf if self.max_accel_mps2 is None else self.max_accel_mps2

    @property
    def decel_cap_mps2(self) -> float:
        """``max_decel_mps2`` or ``inf``."""
        return math.inf if self.max_decel_mps2 is None else self.max_decel_mps2

    @property
    def yaw_rate_cap_radps(self) -> float:
        """``max_yaw_rate_radps`` or ``inf``."""
        return math.inf if self.max_yaw_rate_radps is None else self.max_yaw_rate_radps
