"""The "exact" world: the vehicle, a coupled burden and traction saturation (DESIGN §2).

State of one plant, Shape (N_STATE,) = (10,), layout ``S_*`` below:
``(x m, y m, q3 rad, vx m/s, vy m/s, q3dot rad/s, bx m, by m, bvx m/s, bvy m/s)`` — the pose and
twist of the vehicle's mass-centre projection S and yaw, then the burden's position and velocity on
the floor (world frame). Without a burden the last four entries stay constant.

The burden (the seed's unknown perturbation) is a point mass on the floor tied to one wheel's
contact point by a linear spring that acts in tension and compression, with viscous drag to the
floor. The spring force acts on the vehicle at that contact point and so enters eq. (2) through its
e and f components.

Traction: each wheel's floor friction along f_i is the motor's command clipped to the motor limit,
then saturated at ``μ F_z,i`` (the wheel slips). F_z itself depends on the horizontal forces, so the
saturated forces are the fixed point of ``F = clip(u, ±μ max(F_z(F), 0))``. That map is a
contraction (a unit horizontal force moves a vertical force by about 2h/(3R) ≈ 0.18 for the seed
vehicle, so the factor is below ~0.5 for μ ≤ 1), and it is solved by fixed-point iteration to
1e-9 N; the common case without slip costs one evaluation of eq. (2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from dynamics.model import (
    F_CA,
    F_SA,
    _finite_array,
    realized_motion_tuple,
    store_frames,
    wheel_frames_tuple,
)
from dynamics.vehicle import (
    P_F_MOTOR,
    P_MASS,
    P_MU,
    P_THETA33,
    P_WHEEL_X,
    P_WHEEL_Y,
    WHEEL_ANGLES_RAD,
    Vehicle,
)

# State layout.
S_X, S_Y, S_Q3, S_VX, S_VY, S_W, S_BX, S_BY, S_BVX, S_BVY = range(10)
N_STATE = 10

# Layout of the burden parameter vector (``Burden.kernel_params``).
B_ENABLED = 0  # 1.0 with a burden, 0.0 without
B_WHEEL = 1  # 0, 1, 2 for A, B, C
B_MASS = 2  # kg
B_STIFFNESS = 3  # N/m
B_REST = 4  # m
B_DRAG = 5  # N s/m
N_BURDEN_PARAMS = 6

# Layout of the auxiliary outputs of ``plant_derivative_kernel``.
A_VERTICAL = 0  # 0..2: vertical floor forces F_z,A..C (N)
A_DRIVE = 3  # 3..5: friction forces actually exerted along f_A..f_C (N)
A_SLIP = 6  # 6..8: 1.0 where the wheel slips (its command exceeds μ F_z), else 0.0
A_SPRING = 9  # spring force (N), positive in tension
N_AUX = 10

_SLIP_TOL_N = 1e-9
_SLIP_MAX_ITER = 100


@dataclass(frozen=True)
class Burden:
    """A point mass coupled to a wheel's contact point by a spring (the seed's connected system).

    Attributes:
        wheel: the wheel it is tied to, 0, 1, 2 for A, B, C.
        mass_kg: its mass (kg).
        stiffness_npm: spring constant k (N/m); the spring pushes as well as pulls.
        rest_length_m: spring rest length (m); the burden starts at rest this far outside the wheel
            along e_wheel.
        drag_nspm: viscous drag coefficient of the burden on the floor (N s/m).
    """

    wheel: int = 0
    mass_kg: float = 15.0
    stiffness_npm: float = 1000.0
    rest_length_m: float = 1.0
    drag_nspm: float = 5.0

    def __post_init__(self) -> None:
        if self.wheel not in (0, 1, 2) or isinstance(self.wheel, bool):
            raise ValueError(f"burden wheel must be 0, 1 or 2 (A, B, C), got {self.wheel!r}")
        for name in ("mass_kg", "stiffness_npm", "rest_length_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"burden {name} must be a finite positive number, got {value!r}")
        if not (
            isinstance(self.drag_nspm, int | float)
            and math.isfinite(self.drag_nspm)
            and self.drag_nspm >= 0.0
        ):
            raise ValueError(f"burden drag_nspm must be finite and >= 0, got {self.drag_nspm!r}")

    def kernel_params(self) -> np.ndarray:
        """Flat parameter vector, layout ``B_*``. Shape (N_BURDEN_PARAMS,)."""
        p = np.zeros(N_BURDEN_PARAMS)
        p[B_ENABLED] = 1.0
        p[B_WHEEL] = float(self.wheel)
        p[B_MASS] = self.mass_kg
        p[B_STIFFNESS] = self.stiffness_npm
        p[B_REST] = self.rest_length_m
        p[B_DRAG] = self.drag_nspm
        return p


def _no_burden_params() -> np.ndarray:
    p = np.zeros(N_BURDEN_PARAMS)
    p[B_MASS] = 1.0
    return p


#: cos and sin of the wheel body angles (angle addition saves trig calls in the hot loop).
WHEEL_COS = np.array([math.cos(a) for a in WHEEL_ANGLES_RAD])
WHEEL_SIN = np.array([math.sin(a) for a in WHEEL_ANGLES_RAD])


@njit(cache=True, inline="always", error_model="numpy")
def burden_tuple(bp):
    """``Burden.kernel_params()`` as a tuple, same ``B_*`` layout (see ``model.vehicle_tuple``)."""
    return (bp[0], bp[1], bp[2], bp[3], bp[4], bp[5])


@njit(cache=True, inline="always", error_model="numpy")
def _contact_point(p, c, s, wheel, x, y):
    """World position (m) of a wheel's contact point for S at (x, y), c, s = cos, sin of yaw."""
    bx = p[P_WHEEL_X + wheel]
    by = p[P_WHEEL_Y + wheel]
    return x + c * bx - s * by, y + s * bx + c * by


@njit(cache=True, inline="always", error_model="numpy")
def spring_force_kernel(p, bp, state, c, s):
    """Spring force on the burden (world fx, fy in N) and its signed magnitude (N, + = tension).

    ``c, s``: cos and sin of the yaw. The vehicle feels the opposite force at the wheel's contact
    point. ``p``, ``bp``, ``state`` may be arrays or tuples of the same layout.
    """
    if bp[B_ENABLED] == 0.0:
        return 0.0, 0.0, 0.0
    w = int(bp[B_WHEEL])
    cx, cy = _contact_point(p, c, s, w, state[S_X], state[S_Y])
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


@njit(cache=True, inline="always", error_model="numpy")
def _clip(u, bound):
    return bound if u > bound else (-bound if u < -bound else u)


@njit(cache=True, inline="always", error_model="numpy")
def plant_derivative_tuple(p, bp, state, u0, u1, u2):
    """``plant_derivative_kernel`` by value: ``(state_dot, aux, frames)``.

    Args:
        p, bp: vehicle and burden kernel parameters (arrays, or ``model.vehicle_tuple`` and
            ``burden_tuple`` in hot loops).
        state: Shape (N_STATE,), array or tuple, layout ``S_*``.
        u0, u1, u2: commanded drive forces along f_A, f_B, f_C (N).

    Returns:
        d(state)/dt (tuple of N_STATE), the auxiliary outputs (tuple of N_AUX, layout ``A_*``) and
        the wheel frames at the state's yaw (``model.wheel_frames_tuple``).
    """
    q3 = state[S_Q3]
    q3dot = state[S_W]
    fmax = p[P_F_MOTOR]
    fr0 = _clip(u0, fmax)
    fr1 = _clip(u1, fmax)
    fr2 = _clip(u2, fmax)
    # The spring acts at the burden's wheel: split it along that wheel's e and f.
    frames = wheel_frames_tuple(p, q3)
    sfx, sfy, tension = spring_force_kernel(p, bp, state, frames[F_CA], frames[F_SA])
    w = int(bp[B_WHEEL])
    ca = frames[4 * w + F_CA]
    sa = frames[4 * w + F_SA]
    # The vehicle feels the reaction of the force on the burden.
    ext_e = -(sfx * ca + sfy * sa)
    ext_f = -(-sfx * sa + sfy * ca)
    ae0 = ext_e if w == 0 else 0.0
    ae1 = ext_e if w == 1 else 0.0
    ae2 = ext_e if w == 2 else 0.0
    mu = p[P_MU]
    traction_limited = math.isfinite(mu)
    slip0 = 0.0
    slip1 = 0.0
    slip2 = 0.0
    # Without a traction limit one pass; with it, the fixed point of
    # F = clip(u, ±μ max(F_z(F), 0)) (see the module docstring). One call site of eq. (2), so the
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
            ae0,
            ae1,
            ae2,
        )
        if not traction_limited:
            break
        cap = mu * acc[3]
        if cap < 0.0:
            cap = 0.0
        u = _clip(u0, fmax)
        f_new = _clip(u, cap)
        slip0 = 1.0 if abs(u) > cap else 0.0
        change = max(0.0, abs(f_new - fr0))
        fr0 = f_new
        cap = mu * acc[4]
        if cap < 0.0:
            cap = 0.0
        u = _clip(u1, fmax)
        f_new = _clip(u, cap)
        slip1 = 1.0 if abs(u) > cap else 0.0
        change = max(change, abs(f_new - fr1))
        fr1 = f_new
        cap = mu * acc[5]
        if cap < 0.0:
            cap = 0.0
        u = _clip(u2, fmax)
        f_new = _clip(u, cap)
        slip2 = 1.0 if abs(u) > cap else 0.0
        change = max(change, abs(f_new - fr2))
        fr2 = f_new
        if change <= _SLIP_TOL_N:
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
    dstate = (
        state[S_VX],
        state[S_VY],
        q3dot,
        acc[0],
        acc[1],
        acc[2],
        burden_dot[0],
        burden_dot[1],
        burden_dot[2],
        burden_dot[3],
    )
    aux = (acc[3], acc[4], acc[5], fr0, fr1, fr2, slip0, slip1, slip2, tension)
    return dstate, aux, frames


@njit(cache=True, inline="always", error_model="numpy")
def plant_derivative_kernel(
    p, bp, state, command, frames, along_e, drive, friction, out, dstate, aux
):
    """State derivative of the exact world under held drive-force commands.

    Args:
        p: exact vehicle kernel parameters (``Vehicle.kernel_params()``), Shape (N_PARAMS,).
        bp: burden parameters (``Burden.kernel_params()``), Shape (N_BURDEN_PARAMS,).
        state: Shape (N_STATE,), layout ``S_*``.
        command: commanded drive forces along f_A, f_B, f_C (N), Shape (3,); clipped to the motor
            limit here, then saturated by traction.
        frames: written with the wheel frames at the state's yaw (``wheel_frames_kernel``
            layout), Shape (3, 6). along_e, drive, friction: scratch, Shape (3,) each; out:
            scratch, Shape (6,) (kept for the signature; ``plant_derivative_tuple`` needs none).
        dstate: written with d(state)/dt, Shape (N_STATE,).
        aux: written with the vertical forces, exerted drive, slip flags and spring force, layout
            ``A_*``, Shape (N_AUX,).
    """
    ds, ax, fr = plant_derivative_tuple(p, bp, state, command[0], command[1], command[2])
    store_frames(fr, frames)
    for j in range(N_STATE):
        dstate[j] = ds[j]
    for j in range(N_AUX):
        aux[j] = ax[j]


@dataclass(frozen=True)
class PlantDerivative:
    """One evaluation of the exact world.

    Attributes:
        state_dot: d(state)/dt, Shape (N_STATE,).
        vertical: vertical floor forces at A, B, C (N), Shape (3,).
        drive: friction forces actually exerted along f_A, f_B, f_C (N), Shape (3,).
        slipping: which wheels slip, Shape (3,) bool.
        spring_force_n: spring force (N), positive in tension; 0 without a burden.
    """

    state_dot: np.ndarray
    vertical: np.ndarray
    drive: np.ndarray
    slipping: np.ndarray
    spring_force_n: float


@dataclass(frozen=True)
class Plant:
    """The exact world a controller drives: the exact vehicle plus an optional burden.

    Attributes:
        vehicle: the exact vehicle (its μ sets traction saturation; ``mu=None`` disables it).
        burden: the coupled burden, or ``None`` for none.
    """

    vehicle: Vehicle = field(default_factory=Vehicle)
    burden: Burden | None = field(default_factory=Burden)

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, Vehicle):
            raise ValueError(f"plant vehicle must be a Vehicle, got {type(self.vehicle).__name__}")
        if self.burden is not None and not isinstance(self.burden, Burden):
            raise ValueError(f"plant burden must be a Burden or None, got {self.burden!r}")

    def burden_params(self) -> np.ndarray:
        """Burden kernel parameters (disabled vector without a burden). Shape (N_BURDEN_PARAMS,)."""
        return self.burden.kernel_params() if self.burden is not None else _no_burden_params()

    def initial_state(
        self,
        pose: np.ndarray | tuple[float, float, float],
        velocity: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> np.ndarray:
        """State with the vehicle at ``pose`` (x m, y m, q3 rad) moving with ``velocity``
        (vx, vy m/s, q3dot rad/s), and the burden at rest ``rest_length_m`` outside its wheel
        along e_wheel. Shape (N_STATE,).
        """
        pose_a = _finite_array("pose", pose, (3,))
        vel_a = _finite_array("velocity", velocity, (3,))
        state = np.zeros(N_STATE)
        state[S_X : S_Q3 + 1] = pose_a
        state[S_VX : S_W + 1] = vel_a
        if self.burden is not None:
            w = self.burden.wheel
            cx, cy = _contact_point.py_func(
                self.vehicle.kernel_params(),
                math.cos(pose_a[2]),
                math.sin(pose_a[2]),
                w,
                pose_a[0],
                pose_a[1],
            )
            ang = pose_a[2] + 2.0 * math.pi / 3.0 * w
            state[S_BX] = cx + self.burden.rest_length_m * math.cos(ang)
            state[S_BY] = cy + self.burden.rest_length_m * math.sin(ang)
        return state

    def derivative(
        self, state: np.ndarray, command: np.ndarray | tuple[float, float, float]
    ) -> PlantDerivative:
        """Evaluate the exact world at ``state`` (Shape (N_STATE,)) under drive commands.

        ``command``: drive forces along f_A, f_B, f_C (N), Shape (3,).
        """
        # Contiguous, so the compiled kernel sees the one array type it was compiled for.
        s = np.ascontiguousarray(_finite_array("state", state, (N_STATE,)))
        u = np.ascontiguousarray(_finite_array("command", command, (3,)))
        dstate = np.empty(N_STATE)
        aux = np.empty(N_AUX)
        plant_derivative_kernel(
            self.vehicle.kernel_params(),
            self.burden_params(),
            s,
            u,
            np.empty((3, 6)),
            np.empty(3),
            np.empty(3),
            np.empty(3),
            np.empty(6),
            dstate,
            aux,
        )
        return PlantDerivative(
            state_dot=dstate,
            vertical=aux[A_VERTICAL : A_VERTICAL + 3].copy(),
            drive=aux[A_DRIVE : A_DRIVE + 3].copy(),
            slipping=aux[A_SLIP : A_SLIP + 3] > 0.5,
            spring_force_n=float(aux[A_SPRING]),
        )

    def energy_j(self, state: np.ndarray) -> float:
        """Mechanical energy (J): vehicle and burden kinetic energy plus spring potential.

        The vehicle stays level and turns about z only, so its rotational energy is ½ Θ33 q̇3².
        """
        s = _finite_array("state", state, (N_STATE,))
        p = self.vehicle.kernel_params()
        e = 0.5 * p[P_MASS] * (s[S_VX] ** 2 + s[S_VY] ** 2) + 0.5 * p[P_THETA33] * s[S_W] ** 2
        if self.burden is not None:
            b = self.burden
            _, _, tension = spring_force_kernel.py_func(
                p, self.burden_params(), s, math.cos(s[S_Q3]), math.sin(s[S_Q3])
            )
            e += 0.5 * b.mass_kg * (s[S_BVX] ** 2 + s[S_BVY] ** 2)
            e += 0.5 * tension**2 / b.stiffness_npm
        return float(e)

    def momentum(self, state: np.ndarray) -> np.ndarray:
        """Total horizontal linear momentum (kg m/s) and angular momentum about the world z axis
        through the origin (kg m²/s) of vehicle and burden. Shape (3,).
        """
        s = _finite_array("state", state, (N_STATE,))
        p = self.vehicle.kernel_params()
        m = p[P_MASS]
        px = m * s[S_VX]
        py = m * s[S_VY]
        lz = m * (s[S_X] * s[S_VY] - s[S_Y] * s[S_VX]) + p[P_THETA33] * s[S_W]
        if self.burden is not None:
            mb = self.burden.mass_kg
            px += mb * s[S_BVX]
            py += mb * s[S_BVY]
            lz += mb * (s[S_BX] * s[S_BVY] - s[S_BY] * s[S_BVX])
        return np.array([px, py, lz])
