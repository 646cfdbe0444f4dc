"""The by-value compiled forms the simulation loop is built from (private to ``dynamics``).

Every equation has one public compiled form on arrays (``model.inverse_dynamics_kernel``,
``model.realized_motion_kernel``, ``plant.plant_derivative_kernel``,
``control.controller_step_kernel``, ``simulate.rk4_step_kernel``); they wrap the forms here,
which take parameters, state and frames as tuples and return tuples. Why by value: an array
handed to a kernel inlined inside a loop costs two atomic reference-count updates per call, which
were more than half of the simulation loop's time.

Every helper here but ``store_frames`` is ``INLINED`` (``dynamics.jit``): compiled as a function
of its own, which LLVM always inlines into its callers. None has a CPython wrapper (Python runs
their ``python_twin``): the wrappers, tuples in and out, were 30 % of the simulation lane's
compile time. Left to LLVM's cost model as ordinary calls the helpers cost 30 % of the loop's
throughput; inlined by numba instead (``inline="always"``, on its IR, before typing)
they ran at the same speed but made a fresh install compile the simulation loop for twice as
long (≈ 11 s vs 6 s CPU), all of it re-inlining and re-typing the same helpers at every call
site (measured with ``bench/sim_throughput.py`` and the first call of ``simulate``). Each is
written once, per wheel where the equations are per wheel, and the big forms have one call site
each, so the inlined loop stays as small as it can. A fresh install's compile time grows with
the numba IR statements compiled (about 1 ms each, typing and lowering) and by some 20-40 ms per
compiled function (``bench/lane_compile.py``): a formula of a line or two, or one used at a single
call site, is written into its caller instead of being a helper of its own.

The flat layouts (``S_*`` state, ``B_*`` burden, ``A_*`` plant outputs, ``C_*`` controller
parameters, ``M_*`` controller memory, ``F_*`` wheel frames) are defined here, beside the code
that reads them, and re-exported by ``plant`` and ``control``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynamics.jit import INLINED, INNER
from dynamics.vehicle import (
    N_PARAMS,
    P_COM_HEIGHT,
    P_F_MOTOR,
    P_GRAVITY,
    P_MASS,
    P_MU,
    P_THETA13,
    P_THETA23,
    P_THETA33,
    P_WHEEL_X,
    P_WHEEL_Y,
    WHEEL_ANGLES_RAD,
)

#: cos and sin of the wheel body angles (angle addition saves trig calls in the hot loop).
WHEEL_COS = tuple(math.cos(a) for a in WHEEL_ANGLES_RAD)
WHEEL_SIN = tuple(math.sin(a) for a in WHEEL_ANGLES_RAD)

# Wheel frames (``wheel_frames_tuple``): per wheel i, at 4 i + F_*, the world e_i = (cos, sin)
# and the horizontal part (X, Y) of x_i = c − p_i (m); f_i = (−e_y, e_x).
F_CA = 0
F_SA = 1
F_X = 2
F_Y = 3
N_FRAME = 12

# Plant state: pose and twist of the mass-centre projection S and yaw, then the burden.
S_X, S_Y, S_Q3, S_VX, S_VY, S_W, S_BX, S_BY, S_BVX, S_BVY = range(10)
N_STATE = 10

# Burden parameters (``plant.Burden.kernel_params``).
B_ENABLED = 0  # 1.0 with a burden, 0.0 without
B_WHEEL = 1  # 0, 1, 2 for A, B, C
B_MASS = 2  # kg
B_STIFFNESS = 3  # N/m
B_REST = 4  # m
B_DRAG = 5  # N s/m
N_BURDEN_PARAMS = 6

# Auxiliary outputs of the plant derivative.
A_VERTICAL = 0  # 0..2: vertical floor forces F_z,A..C (N)
A_DRIVE = 3  # 3..5: friction forces actually exerted along f_A..f_C (N)
A_SLIP = 6  # 6..8: 1.0 where the wheel slips (its command exceeds μ F_z), else 0.0
A_SPRING = 9  # spring force (N), positive in tension
N_AUX = 10

# Controller parameters (``control.ControllerSpec.kernel_params``).
C_KIND = 0
C_P = 1  # s⁻²
C_D = 2  # s⁻¹
C_I = 3  # s⁻³
C_K_POS = 4  # m/s²
C_B_POS = 5
C_A_POS = 6  # s²/m
C_EPS_POS = 7  # m/s²
C_K_ROT = 8  # rad/s²
C_B_ROT = 9
C_A_ROT = 10  # s²/rad
C_EPS_ROT = 11  # rad/s²
C_BOUND_POS = 12  # m/s², bound on ‖r_def − r_des‖ of the position block (inf = none)
C_BOUND_ROT = 13  # rad/s², bound on |r_def − r_des| of the yaw
C_SAT_HOLD = 14  # s, how long a clip or slip counts as saturation (read by simulate)
N_CONTROL_PARAMS = 15

# Controller memory (``control.new_controller_state``).
M_INTEGRAL = 0  # 0..2: ∫(ξ_N − ξ) dt on x, y, q3 (m s, m s, rad s)
M_RDEF = 3  # 3..5: r_def of the previous cycle
M_STARTED = 6  # 0.0 before the first cycle
N_CONTROL_STATE = 7

_SLIP_TOL_N = 1e-9
_SLIP_MAX_ITER = 100

# The tuple converters spell the layouts out entry by entry.
if (N_PARAMS, N_BURDEN_PARAMS, N_CONTROL_PARAMS) != (17, 6, 15):
    raise ImportError(
        "dynamics._kernels: vehicle_tuple / burden_tuple / control_tuple expect 17, 6 and 15 "
        f"parameters, not {N_PARAMS}, {N_BURDEN_PARAMS}, {N_CONTROL_PARAMS}"
    )


@njit(**INLINED, error_model="numpy")
def vehicle_tuple(p):
    """``Vehicle.kernel_params()`` as a tuple of 17 floats, same ``P_*`` layout."""
    return (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8],
        p[9], p[10], p[11], p[12], p[13], p[14], p[15], p[16],
    )  # fmt: skip


@njit(**INLINED, error_model="numpy")
def burden_tuple(bp):
    """``Burden.kernel_params()`` as a tuple, same ``B_*`` layout."""
    return (bp[0], bp[1], bp[2], bp[3], bp[4], bp[5])


@njit(**INLINED, error_model="numpy")
def control_tuple(cp):
    """``ControllerSpec.kernel_params()`` as a tuple, same ``C_*`` layout."""
    return (
        cp[0], cp[1], cp[2], cp[3], cp[4], cp[5], cp[6], cp[7],
        cp[8], cp[9], cp[10], cp[11], cp[12], cp[13], cp[14],
    )  # fmt: skip


@njit(**INLINED, error_model="numpy")
def state_tuple(state):
    """A plant state array (Shape (N_STATE,)) as a tuple, same ``S_*`` layout."""
    return (
        state[0], state[1], state[2], state[3], state[4],
        state[5], state[6], state[7], state[8], state[9],
    )  # fmt: skip


@njit(**INLINED, error_model="numpy")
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


@njit(**INLINED, error_model="numpy")
def _vertical_forces(fr, weight, mom_x, mom_y):
    """Vertical floor forces (N) from the vertical balance and the roll/pitch moments about the
    mass centre: Σ F_z = ``weight``, Σ −Y_i F_z,i = ``mom_x``, Σ X_i F_z,i = ``mom_y``."""
    return _solve3(
        1.0,
        1.0,
        1.0,
        -fr[F_Y],
        -fr[4 + F_Y],
        -fr[8 + F_Y],
        fr[F_X],
        fr[4 + F_X],
        fr[8 + F_X],
        weight,
        mom_x,
        mom_y,
    )


@njit(**INLINED, error_model="numpy")
def wheel_frames_tuple(p, q3):
    """World-frame wheel geometry at yaw q3, layout ``F_*`` (tuple of N_FRAME floats).

    ``p``: vehicle kernel parameters, array or ``vehicle_tuple``.
    """
    c = math.cos(q3)
    s = math.sin(q3)
    # Angle addition instead of two more trig calls per wheel: this runs 4× per RK4 step. Per
    # wheel i with body angle (cw, sw) and body-frame contact (bx, by): e_i = (c cw − s sw,
    # s cw + c sw), then (X, Y) = −R(q3) (bx, by).
    cw0, cw1, cw2 = WHEEL_COS
    sw0, sw1, sw2 = WHEEL_SIN
    bx0, bx1, bx2 = p[P_WHEEL_X], p[P_WHEEL_X + 1], p[P_WHEEL_X + 2]
    by0, by1, by2 = p[P_WHEEL_Y], p[P_WHEEL_Y + 1], p[P_WHEEL_Y + 2]
    return (
        c * cw0 - s * sw0, s * cw0 + c * sw0, -(c * bx0 - s * by0), -(s * bx0 + c * by0),
        c * cw1 - s * sw1, s * cw1 + c * sw1, -(c * bx1 - s * by1), -(s * bx1 + c * by1),
        c * cw2 - s * sw2, s * cw2 + c * sw2, -(c * bx2 - s * by2), -(s * bx2 + c * by2),
    )  # fmt: skip


@njit(**INNER, error_model="numpy")
def store_frames(fr, out):
    """Write an ``F_*`` tuple as the public frames array ``out`` (Shape (3, 6)): per wheel i the
    columns e_x, e_y, f_x, f_y, X, Y."""
    for i in range(3):
        ca = fr[4 * i + F_CA]
        sa = fr[4 * i + F_SA]
        out[i, 0] = ca
        out[i, 1] = sa
        out[i, 2] = -sa
        out[i, 3] = ca
        out[i, 4] = fr[4 * i + F_X]
        out[i, 5] = fr[4 * i + F_Y]


@njit(**INLINED, error_model="numpy")
def _ldot(p, fr, q3dot, q3ddot):
    """Horizontal parts of the angular momentum rate from the products of inertia."""
    c = fr[F_CA]  # e_A = (cos q3, sin q3)
    s = fr[F_SA]
    t13 = c * p[P_THETA13] - s * p[P_THETA23]
    t23 = s * p[P_THETA13] + c * p[P_THETA23]
    w2 = q3dot * q3dot
    return t13 * q3ddot - t23 * w2, t23 * q3ddot + t13 * w2


@njit(**INLINED, error_model="numpy")
def inverse_dynamics_tuple(p, fr, q3dot, ax, ay, q3ddot, gravity):
    """Eq. (1) by value: ``(F_f,A, F_f,B, F_f,C, F_z,A, F_z,B, F_z,C)`` in N.

    ``p``: vehicle kernel parameters (array or ``vehicle_tuple``); ``fr``: ``wheel_frames_tuple``
    at the yaw; the rest as ``model.inverse_dynamics_kernel``.
    """
    m = p[P_MASS]
    h = p[P_COM_HEIGHT]
    ldot_x, ldot_y = _ldot(p, fr, q3dot, q3ddot)
    # f_i = (−sin, cos) of wheel i's e_i.
    fx0, fy0 = -fr[F_SA], fr[F_CA]
    fx1, fy1 = -fr[4 + F_SA], fr[4 + F_CA]
    fx2, fy2 = -fr[8 + F_SA], fr[8 + F_CA]
    # Drive block: horizontal force balance and the yaw moment (F_e,i = 0 for omni wheels); the
    # z moment about the mass centre of a horizontal force (fx, fy) at a contact is F × x_i.
    f0, f1, f2 = _solve3(
        fx0,
        fx1,
        fx2,
        fy0,
        fy1,
        fy2,
        fx0 * fr[F_Y] - fy0 * fr[F_X],
        fx1 * fr[4 + F_Y] - fy1 * fr[4 + F_X],
        fx2 * fr[8 + F_Y] - fy2 * fr[8 + F_X],
        m * ax,
        m * ay,
        p[P_THETA33] * q3ddot,
    )
    sum_fx = fx0 * f0 + fx1 * f1 + fx2 * f2
    sum_fy = fy0 * f0 + fy1 * f1 + fy2 * f2
    z0, z1, z2 = _vertical_forces(
        fr, m * p[P_GRAVITY] * gravity, ldot_x - h * sum_fy, ldot_y + h * sum_fx
    )
    return f0, f1, f2, z0, z1, z2


@njit(**INLINED, error_model="numpy")
def realized_motion_tuple(p, fr, q3dot, d0, d1, d2, a0, a1, a2):
    """Eq. (2) by value: ``(ax, ay, q3ddot, F_z,A, F_z,B, F_z,C)``.

    ``p``: vehicle kernel parameters (array or ``vehicle_tuple``); ``fr``: ``wheel_frames_tuple``
    at the yaw; d0..d2 the forces along f_A..f_C and a0..a2 along e_A..e_C at the contacts (N).
    """
    m = p[P_MASS]
    h = p[P_COM_HEIGHT]
    # The horizontal force at each contact from its components along e_i (a) and f_i (d).
    fx0, fy0 = a0 * fr[F_CA] + d0 * -fr[F_SA], a0 * fr[F_SA] + d0 * fr[F_CA]
    fx1, fy1 = a1 * fr[4 + F_CA] + d1 * -fr[4 + F_SA], a1 * fr[4 + F_SA] + d1 * fr[4 + F_CA]
    fx2, fy2 = a2 * fr[8 + F_CA] + d2 * -fr[8 + F_SA], a2 * fr[8 + F_SA] + d2 * fr[8 + F_CA]
    # Sums from 0.0 in wheel order, as the loop form had them (the same rounding, signed zeros).
    fx_sum = ((0.0 + fx0) + fx1) + fx2
    fy_sum = ((0.0 + fy0) + fy1) + fy2
    # F_ABCef: moment about the mass centre of a horizontal force at the contact, F × x_i.
    mom_x = ((0.0 + fy0 * h) + fy1 * h) + fy2 * h
    mom_y = ((0.0 - fx0 * h) - fx1 * h) - fx2 * h
    mz0 = fx0 * fr[F_Y] - fy0 * fr[F_X]
    mz1 = fx1 * fr[4 + F_Y] - fy1 * fr[4 + F_X]
    mz2 = fx2 * fr[8 + F_Y] - fy2 * fr[8 + F_X]
    mom_z = ((0.0 + mz0) + mz1) + mz2
    q3ddot = mom_z / p[P_THETA33]
    ldot_x, ldot_y = _ldot(p, fr, q3dot, q3ddot)
    z0, z1, z2 = _vertical_forces(fr, m * p[P_GRAVITY], ldot_x - mom_x, ldot_y - mom_y)
    return fx_sum / m, fy_sum / m, q3ddot, z0, z1, z2


@njit(**INLINED, error_model="numpy")
def contact_point(p, c, s, wheel, x, y):
    """World position (m) of a wheel's contact point for S at (x, y), c, s = cos, sin of yaw."""
    bx = p[P_WHEEL_X + wheel]
    by = p[P_WHEEL_Y + wheel]
    return x + c * bx - s * by, y + s * bx + c * by


@njit(**INLINED, error_model="numpy")
def spring_force(p, bp, state, c, s):
    """Spring force on the burden (world fx, fy in N) and its signed magnitude (N, + = tension).

    ``c, s``: cos and sin of the yaw. The vehicle feels the opposite force at the wheel's contact
    point. ``p``, ``bp``, ``state`` may be arrays or tuples of the same layout.
    """
    if bp[B_ENABLED] == 0.0:
        return 0.0, 0.0, 0.0
    w = np.int64(bp[B_WHEEL])
    cx, cy = contact_point(p, c, s, w, state[S_X], state[S_Y])
    dx = state[S_BX] - cx
    dy = state[S_BY] - cy
    length = math.sqrt(dx * dx + dy * dy)
    tension = bp[B_STIFFNESS] * (length - bp[B_REST])
    if length > 0.0:
        return -tension * dx / length, -tension * dy / length, tension
    # Burden exactly on the contact point: the spring's direction is undefined; push along e_w.
    ca = c * WHEEL_COS[w] - s * WHEEL_SIN[w]
    sa = s * WHEEL_COS[w] + c * WHEEL_SIN[w]
    return -tension * ca, -tension * sa, tension


@njit(**INLINED, error_model="numpy")
def _clip(u, bound):
    return bound if u > bound else (-bound if u < -bound else u)


@njit(**INLINED, error_model="numpy")
def _traction(u_cmd, fmax, mu, fz, f_old):
    """One wheel's step of the traction fixed point: the command clipped to the motor limit, then
    to ``μ max(F_z, 0)``. Returns (friction force N, 1.0 if it slips, change from ``f_old``)."""
    cap = mu * fz
    if cap < 0.0:
        cap = 0.0
    u = _clip(u_cmd, fmax)
    f_new = _clip(u, cap)
    return f_new, 1.0 if abs(u) > cap else 0.0, abs(f_new - f_old)


@njit(**INLINED, error_model="numpy")
def plant_derivative_tuple(p, bp, state, u0, u1, u2):
    """The plant derivative by value: ``(state_dot, aux, frames)``.

    Args:
        p, bp: vehicle and burden kernel parameters (``vehicle_tuple``, ``burden_tuple`` or the
            arrays).
        state: N_STATE entries, array or tuple, layout ``S_*``.
        u0, u1, u2: commanded drive forces along f_A, f_B, f_C (N).

    Returns:
        d(state)/dt (tuple of N_STATE), the auxiliary outputs (tuple of N_AUX, layout ``A_*``) and
        the wheel frames at the state's yaw (``wheel_frames_tuple``).
    """
    q3dot = state[S_W]
    fmax = p[P_F_MOTOR]
    fr0 = _clip(u0, fmax)
    fr1 = _clip(u1, fmax)
    fr2 = _clip(u2, fmax)
    # The spring acts at the burden's wheel: split it along that wheel's e and f.
    frames = wheel_frames_tuple(p, state[S_Q3])
    sfx, sfy, tension = spring_force(p, bp, state, frames[F_CA], frames[F_SA])
    w = np.int64(bp[B_WHEEL])
    ca = frames[4 * w + F_CA]
    sa = frames[4 * w + F_SA]
    # The vehicle feels the reaction of the force on the burden.
    ext_e = -(sfx * ca + sfy * sa)
    ext_f = -(-sfx * sa + sfy * ca)
    mu = p[P_MU]
    traction_limited = math.isfinite(mu)
    slip0 = 0.0
    slip1 = 0.0
    slip2 = 0.0
    # Without a traction limit one pass; with it, the fixed point of
    # F = clip(u, ±μ max(F_z(F), 0)) (see the plant module). One call site of eq. (2), so the
    # inlined kernel stays small.
    acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(_SLIP_MAX_ITER):
        acc = realized_motion_tuple(
            p,
            frames,
            q3dot,
            fr0 + ext_f if w == 0 else fr0,
            fr1 + ext_f if w == 1 else fr1,
            fr2 + ext_f if w == 2 else fr2,
            ext_e if w == 0 else 0.0,
            ext_e if w == 1 else 0.0,
            ext_e if w == 2 else 0.0,
        )
        if not traction_limited:
            break
        fr0, slip0, change0 = _traction(u0, fmax, mu, acc[3], fr0)
        fr1, slip1, change1 = _traction(u1, fmax, mu, acc[4], fr1)
        fr2, slip2, change2 = _traction(u2, fmax, mu, acc[5], fr2)
        if not (change0 > _SLIP_TOL_N or change1 > _SLIP_TOL_N or change2 > _SLIP_TOL_N):
            break
    if bp[B_ENABLED] != 0.0:
        mb = bp[B_MASS]
        burden_dot = (
            state[S_BVX],
            state[S_BVY],
            (sfx - bp[B_DRAG] * state[S_BVX]) / mb,
            (sfy - bp[B_DRAG] * state[S_BVY]) / mb,
        )
    else:
        burden_dot = (0.0, 0.0, 0.0, 0.0)
    dstate = (state[S_VX], state[S_VY], q3dot, acc[0], acc[1], acc[2]) + burden_dot
    aux = (acc[3], acc[4], acc[5], fr0, fr1, fr2, slip0, slip1, slip2, tension)
    return dstate, aux, frames


@njit(**INLINED, error_model="numpy")
def _axpy(x, h, y):
    """x + h y entrywise, N_STATE-tuples."""
    return (
        x[0] + h * y[0], x[1] + h * y[1], x[2] + h * y[2], x[3] + h * y[3], x[4] + h * y[4],
        x[5] + h * y[5], x[6] + h * y[6], x[7] + h * y[7], x[8] + h * y[8], x[9] + h * y[9],
    )  # fmt: skip


@njit(**INLINED, error_model="numpy")
def rk4_step_tuple(p, bp, state, u0, u1, u2, dt):
    """One classical RK4 step of the plant, drive commands held, by value.

    Args:
        p, bp: vehicle and burden kernel parameters (``vehicle_tuple``, ``burden_tuple``, or the
            arrays).
        state: N_STATE-tuple; u0, u1, u2: the held drive commands (N); dt: step (s).

    Returns:
        The state after dt (N_STATE-tuple), the auxiliary outputs (``A_*``, N_AUX-tuple) and the
        wheel frames (``wheel_frames_tuple``) of the first stage, at ``state``.
    """
    tmp = state
    # k0 + 2 k1 + 2 k2 + k3, summed in that order as stages finish.
    k_sum = state
    aux = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    frames = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # The four stages through one call site: the derivative is inlined once, not four times.
    for stage in range(4):
        dk, aux_stage, frames_stage = plant_derivative_tuple(p, bp, tmp, u0, u1, u2)
        if stage == 0:
            aux = aux_stage
            frames = frames_stage
            k_sum = dk
        else:
            k_sum = _axpy(k_sum, 1.0 if stage == 3 else 2.0, dk)
        if stage < 3:
            tmp = _axpy(state, dt if stage == 2 else 0.5 * dt, dk)
    return _axpy(state, dt / 6.0, k_sum), aux, frames


@njit(**INLINED, error_model="numpy")
def _rfpt5(r, d, o, k, b, a):
    """Variant (5) on one component: r_def r, r_des d, r_obs o."""
    return (r + k) * (1.0 + b * math.tanh(a * (o - d))) - k


@njit(**INLINED, error_model="numpy")
def _limit_pair(r0, r1, d0, d1, radius):
    """Scale (r0, r1) − (d0, d1) to length ``radius`` if longer."""
    e0 = r0 - d0
    e1 = r1 - d1
    norm = math.sqrt((0.0 + e0 * e0) + e1 * e1)
    if norm > radius:
        scale = radius / norm
        return d0 + scale * (r0 - d0), d1 + scale * (r1 - d1)
    return r0, r1


@njit(**INLINED, error_model="numpy")
def _limit_single(r, d, radius):
    """Scale r − d to length ``radius`` if longer."""
    e = r - d
    norm = math.sqrt(0.0 + e * e)
    if norm > radius:
        return d + radius / norm * (r - d)
    return r


@njit(**INLINED, error_model="numpy")
def controller_step_tuple(
    cp, mp, memory, dt, pose, twist, ref_pose, ref_vel, ref_acc, r_obs, prev_rdes, saturated
):
    """One control cycle by value: ``(forces, r_des, r_def, memory)``.

    Args:
        cp, mp: controller and model parameters (``control_tuple`` and ``vehicle_tuple``, or the
            arrays).
        memory: the controller memory on entry, N_CONTROL_STATE entries, array or tuple.
        dt: control period (s).
        pose, twist, ref_pose, ref_vel, ref_acc, r_obs: as ``control.controller_step_kernel``,
            3 each.
        prev_rdes: r_des of the previous cycle (read only when ``saturated``), 3 entries.
        saturated: see ``control.controller_step_kernel``.

    Returns:
        forces (F_f,A..C, F_z,A..C by eq. (1) of the model at r_def, N), r_des, r_def (3 each) and
        the new memory (tuple of N_CONTROL_STATE).
    """
    kind = cp[C_KIND]  # the float code, compared as it is (int() compiles a function of its own)
    i0 = memory[M_INTEGRAL]
    i1 = memory[M_INTEGRAL + 1]
    i2 = memory[M_INTEGRAL + 2]
    if kind == 0:
        d0, d1, d2 = ref_acc[0], ref_acc[1], ref_acc[2]
    else:
        e0 = ref_pose[0] - pose[0]
        e1 = ref_pose[1] - pose[1]
        e2 = ref_pose[2] - pose[2]
        # Conditional integration: the lag of a clipped command is not integrated.
        if not saturated:
            i0 += e0 * dt
            i1 += e1 * dt
            i2 += e2 * dt
        kp, kd, ki = cp[C_P], cp[C_D], cp[C_I]
        d0 = ref_acc[0] + kp * e0 + kd * (ref_vel[0] - twist[0]) + ki * i0
        d1 = ref_acc[1] + kp * e1 + kd * (ref_vel[1] - twist[1]) + ki * i1
        d2 = ref_acc[2] + kp * e2 + kd * (ref_vel[2] - twist[2]) + ki * i2
    started = memory[M_STARTED] != 0.0
    p0 = memory[M_RDEF]
    p1 = memory[M_RDEF + 1]
    p2 = memory[M_RDEF + 2]
    if kind <= 1 or not started:
        r0, r1, r2 = d0, d1, d2
    elif kind == 2:
        # Variant (5), per component.
        r0 = _rfpt5(p0, d0, r_obs[0], cp[C_K_POS], cp[C_B_POS], cp[C_A_POS])
        r1 = _rfpt5(p1, d1, r_obs[1], cp[C_K_POS], cp[C_B_POS], cp[C_A_POS])
        r2 = _rfpt5(p2, d2, r_obs[2], cp[C_K_ROT], cp[C_B_ROT], cp[C_A_ROT])
    else:
        # Variant (6), per block: position (x, y) and orientation (a 1-vector, so ‖h‖ = |h|);
        # r_def stays where it was while ‖r_obs − r_des‖ is below the block's eps. Written out
        # here, its one call site, not as two compiled helpers.
        r0, r1, r2 = p0, p1, p2
        h0 = r_obs[0] - d0
        h1 = r_obs[1] - d1
        norm = math.sqrt((0.0 + h0 * h0) + h1 * h1)
        if not (norm < cp[C_EPS_POS] or norm == 0.0):
            z = cp[C_A_POS] * norm
            bt = cp[C_B_POS] * (z / (1.0 + abs(z)))
            r0 = (1.0 + bt) * p0 + bt * cp[C_K_POS] * h0 / norm
            r1 = (1.0 + bt) * p1 + bt * cp[C_K_POS] * h1 / norm
        h2 = r_obs[2] - d2
        norm = math.sqrt(0.0 + h2 * h2)
        if not (norm < cp[C_EPS_ROT] or norm == 0.0):
            z = cp[C_A_ROT] * norm
            bt = cp[C_B_ROT] * (z / (1.0 + abs(z)))
            r2 = (1.0 + bt) * p2 + bt * cp[C_K_ROT] * h2 / norm
    if kind >= 2 and started:
        if saturated:
            # The response was clipped: the deformation r_def − r_des may shrink, not grow. Its
            # previous size is measured against the previous r_des, not the current one, or a
            # moving r_des would ratchet it outward.
            q0 = p0 - prev_rdes[0]
            q1 = p1 - prev_rdes[1]
            q2 = p2 - prev_rdes[2]
            r0, r1 = _limit_pair(r0, r1, d0, d1, math.sqrt((0.0 + q0 * q0) + q1 * q1))
            r2 = _limit_single(r2, d2, math.sqrt(0.0 + q2 * q2))
        r0, r1 = _limit_pair(r0, r1, d0, d1, cp[C_BOUND_POS])
        r2 = _limit_single(r2, d2, cp[C_BOUND_ROT])
    # Eq. (1) of the approximate model at the deformed acceleration.
    forces = inverse_dynamics_tuple(mp, wheel_frames_tuple(mp, pose[2]), twist[2], r0, r1, r2, 1.0)
    return forces, (d0, d1, d2), (r0, r1, r2), (i0, i1, i2, r0, r1, r2, 1.0)
