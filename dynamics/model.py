"""The seed's equations of motion: eq. (1) inverse dynamics and eq. (2) realised motion.

Both are linear systems that split into two 3×3 blocks because the wheels touch the floor at z = 0:
the horizontal force balance and the yaw moment involve only the horizontal wheel forces, while the
vertical force balance and the roll/pitch moments then give the three vertical floor forces.

The compiled kernels below (``*_kernel``) take the flat parameter vector of
``Vehicle.kernel_params()`` and plain scalars, so the simulation loop can call them; the public
functions validate input and wrap them. ``kernel.py_func`` is the pure-Python twin used in tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dynamics.vehicle import (
    P_COM_HEIGHT,
    P_GRAVITY,
    P_MASS,
    P_THETA13,
    P_THETA23,
    P_THETA33,
    P_WHEEL_X,
    P_WHEEL_Y,
    WHEEL_ANGLES_RAD,
    Vehicle,
)

#: cos and sin of the wheel body angles, for the angle-addition in ``wheel_frames_kernel``.
_WHEEL_COS = np.array([math.cos(a) for a in WHEEL_ANGLES_RAD])
_WHEEL_SIN = np.array([math.sin(a) for a in WHEEL_ANGLES_RAD])


@njit(cache=True, inline="always", error_model="numpy")
def _solve3(a00, a01, a02, a10, a11, a12, a20, a21, a22, b0, b1, b2):
    """Cramer's rule for a 3×3 system (the blocks here are well conditioned by construction)."""
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    # One division, not three: the simulation calls this several times per step.
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    x0 = (b0 * c00 + b1 * (a02 * a21 - a01 * a22) + b2 * (a01 * a12 - a02 * a11)) * inv_det
    x1 = (b0 * c01 + b1 * (a00 * a22 - a02 * a20) + b2 * (a02 * a10 - a00 * a12)) * inv_det
    x2 = (b0 * c02 + b1 * (a01 * a20 - a00 * a21) + b2 * (a00 * a11 - a01 * a10)) * inv_det
    return x0, x1, x2


@njit(cache=True, inline="always", error_model="numpy")
def wheel_frames_kernel(p, q3, out):
    """World-frame wheel geometry at yaw q3.

    Writes ``out`` (Shape (3, 6)): per wheel i the columns are e_x, e_y, f_x, f_y, X, Y where
    (X, Y) is the horizontal part of x_i = c − p_i (wheel contact → mass centre), in m.
    """
    c = math.cos(q3)
    s = math.sin(q3)
    for i in range(3):
        # Angle addition instead of two more trig calls per wheel: this runs 4× per RK4 step.
        ca = c * _WHEEL_COS[i] - s * _WHEEL_SIN[i]
        sa = s * _WHEEL_COS[i] + c * _WHEEL_SIN[i]
        bx = p[P_WHEEL_X + i]
        by = p[P_WHEEL_Y + i]
        out[i, 0] = ca
        out[i, 1] = sa
        out[i, 2] = -sa
        out[i, 3] = ca
        out[i, 4] = -(c * bx - s * by)
        out[i, 5] = -(s * bx + c * by)


@njit(cache=True, inline="always", error_model="numpy")
def inverse_dynamics_kernel(p, q3, q3dot, ax, ay, q3ddot, gravity, frames, out):
    """Eq. (1): drive forces along f_i and vertical floor forces for a commanded motion.

    Args:
        p: vehicle kernel parameters, Shape (N_PARAMS,).
        q3, q3dot: yaw (rad) and yaw rate (rad/s).
        ax, ay: mass-centre acceleration, world frame (m/s²); q3ddot: yaw acceleration (rad/s²).
        gravity: multiplier of g (1.0 normally; 0.0 gives the motion-only part, used to build the
            linear (u, x) form of the speed-profile constraints).
        frames: scratch, Shape (3, 6).
        out: written with (F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C) in N, Shape (6,).
    """
    wheel_frames_kernel(p, q3, frames)
    m = p[P_MASS]
    h = p[P_COM_HEIGHT]
    c = frames[0, 0]  # e_A = (cos q3, sin q3)
    s = frames[0, 1]
    t13 = c * p[P_THETA13] - s * p[P_THETA23]
    t23 = s * p[P_THETA13] + c * p[P_THETA23]
    w2 = q3dot * q3dot
    ldot_x = t13 * q3ddot - t23 * w2
    ldot_y = t23 * q3ddot + t13 * w2
    ldot_z = p[P_THETA33] * q3ddot
    # Drive block: horizontal force balance and the yaw moment (F_e,i = 0 for omni wheels).
    f0, f1, f2 = _solve3(
        frames[0, 2],
        frames[1, 2],
        frames[2, 2],
        frames[0, 3],
        frames[1, 3],
        frames[2, 3],
        frames[0, 2] * frames[0, 5] - frames[0, 3] * frames[0, 4],
        frames[1, 2] * frames[1, 5] - frames[1, 3] * frames[1, 4],
        frames[2, 2] * frames[2, 5] - frames[2, 3] * frames[2, 4],
        m * ax,
        m * ay,
        ldot_z,
    )
    sum_fx = frames[0, 2] * f0 + frames[1, 2] * f1 + frames[2, 2] * f2
    sum_fy = frames[0, 3] * f0 + frames[1, 3] * f1 + frames[2, 3] * f2
    # Vertical block: vertical balance and the roll/pitch moments about the mass centre.
    z0, z1, z2 = _solve3(
        1.0,
        1.0,
        1.0,
        -frames[0, 5],
        -frames[1, 5],
        -frames[2, 5],
        frames[0, 4],
        frames[1, 4],
        frames[2, 4],
        m * p[P_GRAVITY] * gravity,
        ldot_x - h * sum_fy,
        ldot_y + h * sum_fx,
    )
    out[0] = f0
    out[1] = f1
    out[2] = f2
    out[3] = z0
    out[4] = z1
    out[5] = z2


@njit(cache=True, error_model="numpy")
def realized_motion_kernel(p, q3, q3dot, drive, along_e, frames, out):
    """Eq. (2): the motion the exerted wheel forces produce, and the vertical floor forces.

    Args:
        p: vehicle kernel parameters, Shape (N_PARAMS,).
        q3, q3dot: yaw (rad), yaw rate (rad/s).
        drive: horizontal force components along f_A, f_B, f_C at the contacts (N), Shape (3,).
        along_e: horizontal force components along e_A, e_B, e_C at the contacts (N), Shape (3,);
            zero for ideal omni wheels, non-zero when an external force acts at a wheel.
        frames: scratch, Shape (3, 6).
        out: written with (ax, ay, q3ddot, F_z,A, F_z,B, F_z,C), Shape (6,).
    """
    wheel_frames_kernel(p, q3, frames)
    realized_motion_frames_kernel(p, q3dot, drive, along_e, frames, out)


@njit(cache=True, inline="always", error_model="numpy")
def realized_motion_frames_kernel(p, q3dot, drive, along_e, frames, out):
    """Eq. (2) with the wheel frames of the current yaw already in ``frames`` (Shape (3, 6), as
    written by ``wheel_frames_kernel``); the plant's inner loops reuse one set of frames."""
    m = p[P_MASS]
    h = p[P_COM_HEIGHT]
    c = frames[0, 0]  # e_A = (cos q3, sin q3)
    s = frames[0, 1]
    t13 = c * p[P_THETA13] - s * p[P_THETA23]
    t23 = s * p[P_THETA13] + c * p[P_THETA23]
    w2 = q3dot * q3dot
    fx_sum = 0.0
    fy_sum = 0.0
    mom_x = 0.0
    mom_y = 0.0
    mom_z = 0.0
    for i in range(3):
        fx = along_e[i] * frames[i, 0] + drive[i] * frames[i, 2]
        fy = along_e[i] * frames[i, 1] + drive[i] * frames[i, 3]
        fx_sum += fx
        fy_sum += fy
        # F_ABCef: moment about the mass centre of a horizontal force at the contact, F × x_i.
        mom_x += fy * h
        mom_y -= fx * h
        mom_z += fx * frames[i, 5] - fy * frames[i, 4]
    q3ddot = mom_z / p[P_THETA33]
    z0, z1, z2 = _solve3(
        1.0,
        1.0,
        1.0,
        -frames[0, 5],
        -frames[1, 5],
        -frames[2, 5],
        frames[0, 4],
        frames[1, 4],
        frames[2, 4],
        m * p[P_GRAVITY],
        t13 * q3ddot - t23 * w2 - mom_x,
        t23 * q3ddot + t13 * w2 - mom_y,
    )
    out[0] = fx_sum / m
    out[1] = fy_sum / m
    out[2] = q3ddot
    out[3] = z0
    out[4] = z1
    out[5] = z2


@njit(cache=True, error_model="numpy")
def inverse_dynamics_batch_kernel(p, q3, q3dot, accel, gravity, out):
    """Eq. (1) for N states. q3, q3dot: Shape (N,); accel: Shape (N, 3); out: Shape (N, 6)."""
    frames = np.empty((3, 6))
    res = np.empty(6)
    for k in range(q3.shape[0]):
        inverse_dynamics_kernel(
            p, q3[k], q3dot[k], accel[k, 0], accel[k, 1], accel[k, 2], gravity, frames, res
        )
        out[k, :] = res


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
        drive (N, 3) in N along f_A, f_B, f_C and vertical (N, 3) in N.
    """
    q3 = np.asarray(q3, dtype=float).reshape(-1)
    n = q3.shape[0]
    q3dot = _finite_array("q3dot", np.broadcast_to(np.asarray(q3dot, dtype=float), (n,)), (n,))
    a = _finite_array("accel", np.asarray(accel, dtype=float).reshape(-1, 3), (n, 3))
    if not np.all(np.isfinite(q3)):
        raise ValueError("q3 must be finite")
    out = np.empty((n, 6))
    inverse_dynamics_batch_kernel(
        vehicle.kernel_params(),
        np.ascontiguousarray(q3),
        np.ascontiguousarray(q3dot),
        np.ascontiguousarray(a),
        1.0 if gravity else 0.0,
        out,
    )
    return out[:, :3], out[:, 3:]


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
