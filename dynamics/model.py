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
    N_PARAMS,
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

#: cos and sin of the wheel body angles, for the angle-addition in ``wheel_frames_tuple``.
_WHEEL_COS = np.array([math.cos(a) for a in WHEEL_ANGLES_RAD])
_WHEEL_SIN = np.array([math.sin(a) for a in WHEEL_ANGLES_RAD])

# Layout of a wheel-frames tuple (``wheel_frames_tuple``): per wheel i, at 4 i + F_*, the world
# e_i = (cos, sin) and the horizontal part (X, Y) of x_i = c − p_i (m); f_i = (−e_y, e_x).
F_CA = 0
F_SA = 1
F_X = 2
F_Y = 3
N_FRAME = 12

if N_PARAMS != 17:  # vehicle_tuple spells the layout out entry by entry
    raise ImportError(f"dynamics.model.vehicle_tuple expects 17 kernel parameters, not {N_PARAMS}")


@njit(cache=True, inline="always", error_model="numpy")
def vehicle_tuple(p):
    """``Vehicle.kernel_params()`` as a tuple of 17 floats, same ``P_*`` layout.

    The ``*_tuple`` kernels take parameters, state and frames by value: an array handed to a kernel
    inlined inside a loop costs two atomic reference-count updates per call, which were more than
    half of the simulation loop's time.
    """
    return (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8],
        p[9], p[10], p[11], p[12], p[13], p[14], p[15], p[16],
    )  # fmt: skip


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
def wheel_frames_tuple(p, q3):
    """World-frame wheel geometry at yaw q3, layout ``F_*`` (Shape (N_FRAME,) tuple).

    ``p``: vehicle kernel parameters, array or ``vehicle_tuple``.
    """
    c = math.cos(q3)
    s = math.sin(q3)
    # Angle addition instead of two more trig calls per wheel: this runs 4× per RK4 step.
    ca0 = c * _WHEEL_COS[0] - s * _WHEEL_SIN[0]
    sa0 = s * _WHEEL_COS[0] + c * _WHEEL_SIN[0]
    ca1 = c * _WHEEL_COS[1] - s * _WHEEL_SIN[1]
    sa1 = s * _WHEEL_COS[1] + c * _WHEEL_SIN[1]
    ca2 = c * _WHEEL_COS[2] - s * _WHEEL_SIN[2]
    sa2 = s * _WHEEL_COS[2] + c * _WHEEL_SIN[2]
    bx0, by0 = p[P_WHEEL_X], p[P_WHEEL_Y]
    bx1, by1 = p[P_WHEEL_X + 1], p[P_WHEEL_Y + 1]
    bx2, by2 = p[P_WHEEL_X + 2], p[P_WHEEL_Y + 2]
    return (
        ca0, sa0, -(c * bx0 - s * by0), -(s * bx0 + c * by0),
        ca1, sa1, -(c * bx1 - s * by1), -(s * bx1 + c * by1),
        ca2, sa2, -(c * bx2 - s * by2), -(s * bx2 + c * by2),
    )  # fmt: skip


@njit(cache=True, inline="always", error_model="numpy")
def frames_from_array(frames):
    """The ``F_*`` tuple of a frames array as written by ``wheel_frames_kernel`` (Shape (3, 6))."""
    return (
        frames[0, 0], frames[0, 1], frames[0, 4], frames[0, 5],
        frames[1, 0], frames[1, 1], frames[1, 4], frames[1, 5],
        frames[2, 0], frames[2, 1], frames[2, 4], frames[2, 5],
    )  # fmt: skip


@njit(cache=True, inline="always", error_model="numpy")
def store_frames(fr, out):
    """Write an ``F_*`` tuple in the ``wheel_frames_kernel`` layout, ``out`` Shape (3, 6)."""
    for i in range(3):
        ca = fr[4 * i + F_CA]
        sa = fr[4 * i + F_SA]
        out[i, 0] = ca
        out[i, 1] = sa
        out[i, 2] = -sa
        out[i, 3] = ca
        out[i, 4] = fr[4 * i + F_X]
        out[i, 5] = fr[4 * i + F_Y]


@njit(cache=True, inline="always", error_model="numpy")
def wheel_frames_kernel(p, q3, out):
    """World-frame wheel geometry at yaw q3.

    Writes ``out`` (Shape (3, 6)): per wheel i the columns are e_x, e_y, f_x, f_y, X, Y where
    (X, Y) is the horizontal part of x_i = c − p_i (wheel contact → mass centre), in m.
    """
    store_frames(wheel_frames_tuple(p, q3), out)


@njit(cache=True, inline="always", error_model="numpy")
def inverse_dynamics_tuple(p, fr, q3dot, ax, ay, q3ddot, gravity):
    """Eq. (1) by value: ``(F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C)`` in N.

    ``p``: vehicle kernel parameters (array or ``vehicle_tuple``); ``fr``: ``wheel_frames_tuple``
    at the yaw; the rest as ``inverse_dynamics_kernel``.
    """
    m = p[P_MASS]
    h = p[P_COM_HEIGHT]
    c = fr[F_CA]  # e_A = (cos q3, sin q3)
    s = fr[F_SA]
    t13 = c * p[P_THETA13] - s * p[P_THETA23]
    t23 = s * p[P_THETA13] + c * p[P_THETA23]
    w2 = q3dot * q3dot
    ldot_x = t13 * q3ddot - t23 * w2
    ldot_y = t23 * q3ddot + t13 * w2
    ldot_z = p[P_THETA33] * q3ddot
    # f_i = (−sin, cos) of wheel i's e_i.
    fx0, fy0 = -fr[F_SA], fr[F_CA]
    fx1, fy1 = -fr[4 + F_SA], fr[4 + F_CA]
    fx2, fy2 = -fr[8 + F_SA], fr[8 + F_CA]
    x0, y0 = fr[F_X], fr[F_Y]
    x1, y1 = fr[4 + F_X], fr[4 + F_Y]
    x2, y2 = fr[8 + F_X], fr[8 + F_Y]
    # Drive block: horizontal force balance and the yaw moment (F_e,i = 0 for omni wheels).
    f0, f1, f2 = _solve3(
        fx0,
        fx1,
        fx2,
        fy0,
        fy1,
        fy2,
        fx0 * y0 - fy0 * x0,
        fx1 * y1 - fy1 * x1,
        fx2 * y2 - fy2 * x2,
        m * ax,
        m * ay,
        ldot_z,
    )
    sum_fx = fx0 * f0 + fx1 * f1 + fx2 * f2
    sum_fy = fy0 * f0 + fy1 * f1 + fy2 * f2
    # Vertical block: vertical balance and the roll/pitch moments about the mass centre.
    z0, z1, z2 = _solve3(
        1.0,
        1.0,
        1.0,
        -y0,
        -y1,
        -y2,
        x0,
        x1,
        x2,
        m * p[P_GRAVITY] * gravity,
        ldot_x - h * sum_fy,
        ldot_y + h * sum_fx,
    )
    return f0, f1, f2, z0, z1, z2


@njit(cache=True, inline="always", error_model="numpy")
def inverse_dynamics_kernel(p, q3, q3dot, ax, ay, q3ddot, gravity, frames, out):
    """Eq. (1): drive forces along f_i and vertical floor forces for a commanded motion.

    Args:
        p: vehicle kernel parameters, Shape (N_PARAMS,).
        q3, q3dot: yaw (rad) and yaw rate (rad/s).
        ax, ay: mass-centre acceleration, world frame (m/s²); q3ddot: yaw acceleration (rad/s²).
        gravity: multiplier of g (1.0 normally; 0.0 gives the motion-only part, used to build the
            linear (u, x) form of the speed-profile constraints).
        frames: written with the wheel frames at q3 (``wheel_frames_kernel`` layout), Shape (3, 6).
        out: written with (F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C) in N, Shape (6,).
    """
    fr = wheel_frames_tuple(p, q3)
    store_frames(fr, frames)
    res = inverse_dynamics_tuple(p, fr, q3dot, ax, ay, q3ddot, gravity)
    for j in range(6):
        out[j] = res[j]


@njit(cache=True, error_model="numpy")
def realized_motion_kernel(p, q3, q3dot, drive, along_e, frames, out):
    """Eq. (2): the motion the exerted wheel forces produce, and the vertical floor forces.

    Args:
        p: vehicle kernel parameters, Shape (N_PARAMS,).
        q3, q3dot: yaw (rad), yaw rate (rad/s).
        drive: horizontal force components along f_A, f_B, f_C at the contacts (N), Shape (3,).
        along_e: horizontal force components along e_A, e_B, e_C at the contacts (N), Shape (3,);
            zero for ideal omni wheels, non-zero when an external force acts at a wheel.
        frames: written with the wheel frames at q3 (``wheel_frames_kernel`` layout), Shape (3, 6).
        out: written with (ax, ay, q3ddot, F_z,A, F_z,B, F_z,C), Shape (6,).
    """
    wheel_frames_kernel(p, q3, frames)
    realized_motion_frames_kernel(p, q3dot, drive, along_e, frames, out)


@njit(cache=True, inline="always", error_model="numpy")
def realized_motion_tuple(p, fr, q3dot, d0, d1, d2, a0, a1, a2):
    """Eq. (2) by value: ``(ax, ay, q3ddot, F_z,A, F_z,B, F_z,C)``.

    ``p``: vehicle kernel parameters (array or ``vehicle_tuple``); ``fr``: ``wheel_frames_tuple``
    at the yaw; d0..d2 the forces along f_A..f_C and a0..a2 along e_A..e_C at the contacts (N).
    """
    m = p[P_MASS]
    h = p[P_COM_HEIGHT]
    c = fr[F_CA]  # e_A = (cos q3, sin q3)
    s = fr[F_SA]
    t13 = c * p[P_THETA13] - s * p[P_THETA23]
    t23 = s * p[P_THETA13] + c * p[P_THETA23]
    w2 = q3dot * q3dot
    ca0, sa0, x0, y0 = fr[0], fr[1], fr[2], fr[3]
    ca1, sa1, x1, y1 = fr[4], fr[5], fr[6], fr[7]
    ca2, sa2, x2, y2 = fr[8], fr[9], fr[10], fr[11]
    # Horizontal force at each contact, e_i a + f_i d with f_i = (−sin, cos).
    fx0 = a0 * ca0 + d0 * -sa0
    fy0 = a0 * sa0 + d0 * ca0
    fx1 = a1 * ca1 + d1 * -sa1
    fy1 = a1 * sa1 + d1 * ca1
    fx2 = a2 * ca2 + d2 * -sa2
    fy2 = a2 * sa2 + d2 * ca2
    # Sums from 0.0 in wheel order, as the loop form had them (the same rounding, signed zeros).
    fx_sum = ((0.0 + fx0) + fx1) + fx2
    fy_sum = ((0.0 + fy0) + fy1) + fy2
    # F_ABCef: moment about the mass centre of a horizontal force at the contact, F × x_i.
    mom_x = ((0.0 + fy0 * h) + fy1 * h) + fy2 * h
    mom_y = ((0.0 - fx0 * h) - fx1 * h) - fx2 * h
    mom_z = ((0.0 + (fx0 * y0 - fy0 * x0)) + (fx1 * y1 - fy1 * x1)) + (fx2 * y2 - fy2 * x2)
    q3ddot = mom_z / p[P_THETA33]
    z0, z1, z2 = _solve3(
        1.0,
        1.0,
        1.0,
        -y0,
        -y1,
        -y2,
        x0,
        x1,
        x2,
        m * p[P_GRAVITY],
        t13 * q3ddot - t23 * w2 - mom_x,
        t23 * q3ddot + t13 * w2 - mom_y,
    )
    return fx_sum / m, fy_sum / m, q3ddot, z0, z1, z2


@njit(cache=True, inline="always", error_model="numpy")
def realized_motion_frames_kernel(p, q3dot, drive, along_e, frames, out):
    """Eq. (2) with the wheel frames of the current yaw already in ``frames`` (Shape (3, 6), as
    written by ``wheel_frames_kernel``); the plant's inner loops reuse one set of frames."""
    res = realized_motion_tuple(
        p,
        frames_from_array(frames),
        q3dot,
        drive[0],
        drive[1],
        drive[2],
        along_e[0],
        along_e[1],
        along_e[2],
    )
    for j in range(6):
        out[j] = res[j]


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
