"""The seed's equations of motion: eq. (1) inverse dynamics and eq. (2) realised motion.

Both are linear systems that split into two 3×3 blocks because the wheels touch the floor at z = 0:
the horizontal force balance and the yaw moment involve only the horizontal wheel forces, while the
vertical force balance and the roll/pitch moments then give the three vertical floor forces.

The compiled kernels below (``*_kernel``) take the flat parameter vector of
``Vehicle.kernel_params()``, plain scalars and output arrays; the public functions validate input
and wrap them. Both wrap the by-value forms in ``dynamics._kernels``, which the simulation loop
inlines. ``dynamics.jit.python_twin(kernel)`` is the pure-Python twin used in tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dynamics._kernels import (
    inverse_dynamics_tuple,
    realized_motion_tuple,
    store_frames,
    vehicle_tuple,
    wheel_frames_tuple,
)
from dynamics.jit import KERNEL
from dynamics.vehicle import WHEEL_ANGLES_RAD, Vehicle


@njit(**KERNEL, error_model="numpy")
def inverse_dynamics_kernel(p, q3, q3dot, ax, ay, q3ddot, gravity, frames, out):
    """Eq. (1): drive forces along f_i and vertical floor forces for a commanded motion.

    Args:
        p: vehicle kernel parameters, Shape (N_PARAMS,).
        q3, q3dot: yaw (rad) and yaw rate (rad/s).
        ax, ay: mass-centre acceleration, world frame (m/s²); q3ddot: yaw acceleration (rad/s²).
        gravity: multiplier of g (1.0 normally; 0.0 gives the motion-only part, used to build the
            linear (u, x) form of the speed-profile constraints).
        frames: written with the wheel frames at q3, Shape (3, 6): per wheel i the columns are
            e_x, e_y, f_x, f_y, X, Y where (X, Y) is the horizontal part of x_i = c − p_i (wheel
            contact → mass centre), in m.
        out: written with (F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C) in N, Shape (6,).
    """
    fr = wheel_frames_tuple(p, q3)
    store_frames(fr, frames)
    res = inverse_dynamics_tuple(p, fr, q3dot, ax, ay, q3ddot, gravity)
    for j in range(6):
        out[j] = res[j]


@njit(**KERNEL, error_model="numpy")
def realized_motion_kernel(p, q3, q3dot, drive, along_e, frames, out):
    """Eq. (2): the motion the exerted wheel forces produce, and the vertical floor forces.

    Args:
        p: vehicle kernel parameters, Shape (N_PARAMS,).
        q3, q3dot: yaw (rad), yaw rate (rad/s).
        drive: horizontal force components along f_A, f_B, f_C at the contacts (N), Shape (3,).
        along_e: horizontal force components along e_A, e_B, e_C at the contacts (N), Shape (3,);
            zero for ideal omni wheels, non-zero when an external force acts at a wheel.
        frames: written with the wheel frames at q3 (``inverse_dynamics_kernel`` layout),
            Shape (3, 6).
        out: written with (ax, ay, q3ddot, F_z,A, F_z,B, F_z,C), Shape (6,).
    """
    fr = wheel_frames_tuple(p, q3)
    store_frames(fr, frames)
    res = realized_motion_tuple(
        p, fr, q3dot, drive[0], drive[1], drive[2], along_e[0], along_e[1], along_e[2]
    )
    for j in range(6):
        out[j] = res[j]


@njit(**KERNEL, error_model="numpy")
def inverse_dynamics_batch_kernel(p, q3, q3dot, accel, gravity, out):
    """Eq. (1) for N states. q3, q3dot: Shape (N,); accel: Shape (N, 3); out: Shape (N, 6)."""
    pt = vehicle_tuple(p)
    for k in range(q3.shape[0]):
        res = inverse_dynamics_tuple(
            pt,
            wheel_frames_tuple(pt, q3[k]),
            q3dot[k],
            accel[k, 0],
            accel[k, 1],
            accel[k, 2],
            gravity,
        )
        # Entry by entry: a slice assignment compiles numba's shape-mismatch error path, string
        # formatting included, which cost seconds of the first run.
        for j in range(6):
            out[k, j] = res[j]


@dataclass(frozen=True)
class InverseDynamics:
    """Result of eq. (1).

    Attributes:
        drive: drive forces along f_A, f_B, f_C (N), Shape (3,).
        vertical: vertical floor forces at A, B, C (N), Shape (3,). With ``seed_literal`` these are
            the chassis-on-wheel loads.
    """

    drive: np.ndarray
    vertical: np.ndarray


@dataclass(frozen=True)
class RealizedMotion:
    """Result of eq. (2).

    Attributes:
        accel: realised (ax, ay, q3ddot) in m/s², m/s², rad/s², Shape (3,).
        vertical: vertical floor forces at A, B, C (N), Shape (3,).
    """

    accel: np.ndarray
    vertical: np.ndarray


def _finite_scalar(name: str, value: float) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def _finite_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric with shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def inverse_dynamics(
    vehicle: Vehicle, q3: float, q3dot: float, accel: np.ndarray | tuple[float, float, float]
) -> InverseDynamics:
    """Eq. (1): the drive forces that produce ``accel`` and the vertical forces that result.

    Args:
        vehicle: the (approximate or exact) vehicle model.
        q3: yaw (rad); q3dot: yaw rate (rad/s).
        accel: (ax, ay, q3ddot) of the mass centre in the world frame (m/s², rad/s²), Shape (3,).
    """
    q3 = _finite_scalar("q3", q3)
    q3dot = _finite_scalar("q3dot", q3dot)
    a = _finite_array("accel", accel, (3,))
    out = np.empty(6)
    inverse_dynamics_kernel(
        vehicle.kernel_params(), q3, q3dot, a[0], a[1], a[2], 1.0, np.empty((3, 6)), out
    )
    return InverseDynamics(drive=out[:3].copy(), vertical=out[3:].copy())


def inverse_dynamics_batch(
    vehicle: Vehicle,
    q3: np.ndarray,
    q3dot: np.ndarray,
    accel: np.ndarray,
    gravity: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) for N states at once.

    Args:
        q3, q3dot: yaw (rad) and yaw rate (rad/s), Shape (N,).
        accel: (ax, ay, q3ddot) per state, Shape (N, 3).
        gravity: include g (set False to get the motion-only, linear part).

    Returns:
        drive (N, 3) in N along f_A, f_B, f_C and vertical (N, 3) in N: the column blocks of
        ``inverse_dynamics_rows``.
    """
    out = inverse_dynamics_rows(vehicle, q3, q3dot, accel, gravity)
    return out[:, :3], out[:, 3:]


def inverse_dynamics_rows(
    vehicle: Vehicle,
    q3: np.ndarray,
    q3dot: np.ndarray,
    accel: np.ndarray,
    gravity: bool = True,
) -> np.ndarray:
    """``inverse_dynamics_batch``'s forces as one array: (F_f,A, F_f,B, F_f,C, F_z,A, F_z,B,
    F_z,C) in N per state, Shape (N, 6), a fresh C array (arguments as there)."""
    q3 = np.asarray(q3, dtype=float).reshape(-1)
    n = q3.shape[0]
    q3dot = _finite_array("q3dot", np.broadcast_to(np.asarray(q3dot, dtype=float), (n,)), (n,))
    a = _finite_array("accel", np.asarray(accel, dtype=float).reshape(-1, 3), (n, 3))
    if not np.all(np.isfinite(q3)):
        raise ValueError("q3 must be finite")
    out = np.empty((n, 6))
    # Fresh writable C arrays, so the kernel is compiled for one signature only (a read-only or
    # broadcast input would be a second specialisation, seconds of compile time on a first run).
    inverse_dynamics_batch_kernel(
        np.array(vehicle.kernel_params(), dtype=float),
        np.array(q3, dtype=float),
        np.array(q3dot, dtype=float),
        np.array(a, dtype=float, order="C"),
        1.0 if gravity else 0.0,
        out,
    )
    return out


def realized_motion(
    vehicle: Vehicle,
    q3: float,
    q3dot: float,
    drive: np.ndarray | tuple[float, float, float],
    external_force: tuple[float, float] = (0.0, 0.0),
    external_wheel: int = 0,
) -> RealizedMotion:
    """Eq. (2): the motion produced by drive forces and an external horizontal force at a wheel.

    Args:
        vehicle: the exact vehicle.
        q3: yaw (rad); q3dot: yaw rate (rad/s).
        drive: drive forces along f_A, f_B, f_C (N), Shape (3,).
        external_force: horizontal (fx, fy) force in the world frame (N) acting at the contact
            point of ``external_wheel``; it enters through its e and f components.
        external_wheel: 0, 1, 2 for A, B, C.
    """
    q3 = _finite_scalar("q3", q3)
    q3dot = _finite_scalar("q3dot", q3dot)
    f = _finite_array("drive", drive, (3,)).copy()
    ext = _finite_array("external_force", external_force, (2,))
    if external_wheel not in (0, 1, 2):
        raise ValueError(f"external_wheel must be 0, 1 or 2 (A, B, C), got {external_wheel!r}")
    along_e = np.zeros(3)
    ang = q3 + WHEEL_ANGLES_RAD[external_wheel]
    along_e[external_wheel] = ext[0] * math.cos(ang) + ext[1] * math.sin(ang)
    f[external_wheel] += -ext[0] * math.sin(ang) + ext[1] * math.cos(ang)
    out = np.empty(6)
    realized_motion_kernel(vehicle.kernel_params(), q3, q3dot, f, along_e, np.empty((3, 6)), out)
    return RealizedMotion(accel=out[:3].copy(), vertical=out[3:].copy())
