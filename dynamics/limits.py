"""The vehicle's safety limits as one linear form over the wheel forces.

Every force limit is a row of ``F @ w <= g`` with ``w = (F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C)``
(drive forces along f_i, vertical floor forces; N). The speed-profile stage consumes only this form
(as toppra's solver consumes only ``a u + b x + c = v, F v <= g``), so a new limit is a new row here
and nothing else changes. The wheel rim-speed limit is a velocity limit, not a force limit, and is
given separately as coefficients of the rim speed per unit path speed.

The seed's safety words made concrete (DESIGN §2):
- rollover: F_z,i >= F_safe;
- traction: |F_f,i| <= μ F_z,i ("horizontal driving forces cannot be exerted in the lack of
  appropriate vertical pressing forces");
- motor: |F_f,i| <= F_motor;
- wheel speed: |v · f_i + q3dot (e_z × d_i) · f_i| <= v_wheel_max, d_i the contact offset from S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from dynamics.model import inverse_dynamics_batch
from dynamics.vehicle import Vehicle

N_FORCES = 6


@dataclass(frozen=True)
class ForceLimits:
    """Linear limits ``matrix @ w <= bound`` on the wheel-force vector w (N).

    Attributes:
        matrix: Shape (n, 6).
        bound: Shape (n,), N.
        names: a label per row, e.g. ``"rollover:A"``, ``"traction+:B"``, ``"motor-:C"``.
    """

    matrix: np.ndarray
    bound: np.ndarray
    names: tuple[str, ...]

    def margins(self, drive: np.ndarray, vertical: np.ndarray) -> np.ndarray:
        """Slack ``bound − matrix @ w`` per row (N); negative means violated.

        Args:
            drive, vertical: Shape (..., 3) each.

        Returns:
            Shape (..., n).
        """
        w = np.concatenate([np.asarray(drive, float), np.asarray(vertical, float)], axis=-1)
        return self.bound - w @ self.matrix.T


def force_limits(
    vehicle: Vehicle,
    *,
    rollover: bool = True,
    traction: bool = True,
    motor: bool = True,
    traction_fraction: float | None = None,
) -> ForceLimits:
    """The vehicle's force limits in the common linear form.

    Traction rows are left out when ``vehicle.mu`` is None (unlimited); ``rollover`` uses
    ``vehicle.f_safe``. The traction rows allow ``traction_fraction`` of μ F_z, by default the
    vehicle's operating limit (``vehicle.operating.traction_fraction``); 1 gives the physics.
    """
    fraction = (
        vehicle.operating.traction_fraction if traction_fraction is None else traction_fraction
    )
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"traction_fraction must lie in (0, 1], got {fraction!r}")
    rows: list[np.ndarray] = []
    bounds: list[float] = []
    names: list[str] = []
    wheels = "ABC"
    for i, wheel in enumerate(wheels):
        if rollover:
            r = np.zeros(N_FORCES)
            r[3 + i] = -1.0
            rows.append(r)
            bounds.append(-vehicle.f_safe)
            names.append(f"rollover:{wheel}")
        if traction and vehicle.mu is not None:
            for sign, tag in ((1.0, "+"), (-1.0, "-")):
                r = np.zeros(N_FORCES)
                r[i] = sign
                r[3 + i] = -vehicle.mu * fraction
                rows.append(r)
                bounds.append(0.0)
                names.append(f"traction{tag}:{wheel}")
        if motor:
            for sign, tag in ((1.0, "+"), (-1.0, "-")):
                r = np.zeros(N_FORCES)
                r[i] = sign
                rows.append(r)
                bounds.append(vehicle.motor_force_max_n)
                names.append(f"motor{tag}:{wheel}")
    matrix = np.array(rows).reshape(-1, N_FORCES)
    return ForceLimits(matrix=matrix, bound=np.array(bounds, dtype=float), names=tuple(names))


def wheel_rim_speed_coefficients(
    vehicle: Vehicle, q3: np.ndarray, velocity: np.ndarray, q3dot: np.ndarray
) -> np.ndarray:
    """Rim speed of each wheel along its drive direction f_i (m/s).

    Linear in the twist, so with ``velocity = dS/ds`` and ``q3dot = dq3/ds`` it returns the rim
    speed per unit path speed ṡ, and the limit reads ``|coef| ṡ <= v_wheel_max``.

    Args:
        q3: yaw (rad), Shape (N,).
        velocity: mass-centre velocity, world frame, Shape (N, 2).
        q3dot: yaw rate, Shape (N,).

    Returns:
        Shape (N, 3).
    """
    q3 = np.asarray(q3, float).reshape(-1)
    velocity = np.asarray(velocity, float).reshape(-1, 2)
    q3dot = np.asarray(q3dot, float).reshape(-1)
    ang = q3[:, None] + np.array([0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0])[None, :]
    fx, fy = -np.sin(ang), np.cos(ang)
    c, s = np.cos(q3)[:, None], np.sin(q3)[:, None]
    d = vehicle.contact_points_body
    dx = c * d[None, :, 0] - s * d[None, :, 1]
    dy = s * d[None, :, 0] + c * d[None, :, 1]
    # velocity of the contact point: Ṡ + q3dot e_z × d_i
    vx = velocity[:, 0:1] - q3dot[:, None] * dy
    vy = velocity[:, 1:2] + q3dot[:, None] * dx
    return vx * fx + vy * fy


def _unit_response(vehicle: Vehicle, direction_world_rad: float, q3: float) -> np.ndarray:
    """Wheel forces per m/s² of mass-centre acceleration in a direction, gravity off. Shape (6,)."""
    acc = np.array([[math.cos(direction_world_rad), math.sin(direction_world_rad), 0.0]])
    drive, vertical = inverse_dynamics_batch(vehicle, [q3], [0.0], acc, gravity=False)
    return np.concatenate([drive[0], vertical[0]])


def _static_forces(vehicle: Vehicle, q3: float = 0.0) -> np.ndarray:
    drive, vertical = inverse_dynamics_batch(vehicle, [q3], [0.0], np.zeros((1, 3)), gravity=True)
    return np.concatenate([drive[0], vertical[0]])


def max_acceleration(
    vehicle: Vehicle, direction_body_rad: float, limits: ForceLimits | None = None
) -> float:
    """Largest quasi-static mass-centre acceleration (m/s²) in a body-frame direction.

    The vehicle is at rest in yaw (q3dot = q3ddot = 0); the acceleration grows from zero along
    ``direction_body_rad`` until the first limit row is reached. 0 if the vehicle already violates
    a limit standing still (e.g. F_safe above the static load).
    """
    lim = limits if limits is not None else force_limits(vehicle)
    unit = lim.matrix @ _unit_response(vehicle, direction_body_rad, 0.0)
    slack = lim.bound - lim.matrix @ _static_forces(vehicle)
    if np.any(slack < 0.0):
        return 0.0
    growing = unit > 1e-12
    if not np.any(growing):
        return math.inf
    return float(np.min(slack[growing] / unit[growing]))


def _max_acceleration_sweep(
    vehicle: Vehicle, directions_body_rad: np.ndarray, lim: ForceLimits
) -> np.ndarray:
    """:func:`max_acceleration` at each direction, value for value, the model run once for all.

    The row-wise kernel gives each row the same forces as a single call, and each row's limit
    rows are a matrix-vector product as there (a matrix-matrix product rounds differently).
    Shape (N,) for Shape (N,).
    """
    n = len(directions_body_rad)
    acc = np.array([[math.cos(a), math.sin(a), 0.0] for a in directions_body_rad]).reshape(n, 3)
    drive, vertical = inverse_dynamics_batch(vehicle, np.zeros(n), np.zeros(n), acc, gravity=False)
    units = np.concatenate([drive, vertical], axis=1)
    slack = lim.bound - lim.matrix @ _static_forces(vehicle)
    if np.any(slack < 0.0):
        return np.zeros(n)
    unit = np.array([lim.matrix @ u for u in units]).reshape(n, len(slack))
    growing = unit > 1e-12
    ratio = np.divide(slack, unit, out=np.full(unit.shape, math.inf), where=growing)
    return ratio.min(axis=1, initial=math.inf)


def max_acceleration_any_direction(
    vehicle: Vehicle, limits: ForceLimits | None = None
) -> tuple[float, float]:
    """Worst-direction quasi-static acceleration limit: ``(a_max m/s², direction_body_rad)``.

    The heading-free bound: whatever the body's heading relative to the path, the vehicle can
    accelerate at least this much in any direction.
    """
    lim = limits if limits is not None else force_limits(vehicle)
    angles = np.linspace(0.0, 2.0 * math.pi, 361)
    values = _max_acceleration_sweep(vehicle, angles, lim)
    k = int(np.argmin(values))
    if not math.isfinite(values[k]) or values[k] == 0.0:
        return float(values[k]), float(angles[k])
    res = minimize_scalar(
        lambda a: max_acceleration(vehicle, a, lim),
        bounds=(angles[max(k - 1, 0)], angles[min(k + 1, len(angles) - 1)]),
        method="bounded",
        options={"xatol": 1e-10},
    )
    if res.fun < values[k]:
        return float(res.fun), float(res.x) % (2.0 * math.pi)
    return float(values[k]), float(angles[k])


def max_translation_speed(vehicle: Vehicle, direction_body_rad: float | None = None) -> float:
    """Largest speed (m/s) of pure translation allowed by the wheel rim-speed limit.

    ``None`` gives the heading-free (worst-direction) value, which is v_wheel_max itself: some
    wheel's drive direction can be aligned with the motion.
    """
    if direction_body_rad is None:
        return vehicle.wheel_speed_max_mps
    f = vehicle.drive_directions_body
    u = np.array([math.cos(direction_body_rad), math.sin(direction_body_rad)])
    return vehicle.wheel_speed_max_mps / float(np.max(np.abs(f @ u)))


def max_speed_on_curvature(
    vehicle: Vehicle, curvature_1pm: float | np.ndarray, limits: ForceLimits | None = None
) -> np.ndarray:
    """Heading-free quasi-static speed limit on a path of given curvature (m/s).

    Steady motion at speed v on curvature κ needs a centripetal acceleration v² κ; bounding it by
    the worst-direction acceleration limit gives v <= sqrt(a_max / κ), capped by the rim-speed
    limit of pure translation. Returns an array of the shape of ``curvature_1pm``.
    """
    a_max, _ = max_acceleration_any_direction(vehicle, limits)
    kappa = np.abs(np.asarray(curvature_1pm, dtype=float))
    if np.any(~np.isfinite(kappa)):
        raise ValueError("curvature must be finite")
    v_cap = max_translation_speed(vehicle)
    with np.errstate(divide="ignore"):
        v = np.where(kappa > 0.0, np.sqrt(a_max / np.where(kappa > 0, kappa, 1.0)), np.inf)
    return np.minimum(v, v_cap)
