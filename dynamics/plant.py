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

from dynamics.model import _finite_array, realized_motion_frames_kernel, wheel_frames_kernel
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
def _contact_point(p, c, s, wheel, x, y):
    """World position (m) of a wheel's contact point for S at (x, y), c, s = cos, sin of yaw."""
    bx = p[P_WHEEL_X + wheel]
    by = p[P_WHEEL_Y + wheel]
    return x + c * bx - s * by, y + s * bx + c * by


@njit(cache=True, inline="always", error_model="numpy")
def spring_force_kernel(p, bp, state, c, s):
    """Spring force on the burden (world fx, fy in N) and its signed magnitude (N, + = tension).

    ``c, s``: cos and sin of the yaw. The vehicle feels the opposite force at the wheel's contact
    point.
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
        frames: scratch, Shape (3, 6). along_e, drive, friction: scratch, Shape (3,) each;
            out: scratch, Shape (6,). (Separate arrays, not slices of one: slicing inside a
            kernel called four times per step costs reference counting on every call.)
        dstate: written with d(state)/dt, Shape (N_STATE,).
        aux: written with the vertical forces, exerted drive, slip flags and spring force, layout
            ``A_*``, Shape (N_AUX,).
    """
    q3 = state[S_Q3]
    q3dot = state[S_W]
    fmax = p[P_F_MOTOR]
    for i in range(3):
        u = command[i]
        friction[i] = fmax if u > fmax else (-fmax if u < -fmax else u)
        along_e[i] = 0.0
    # The spring acts at the burden's wheel: split it along that wheel's e and f.
    wheel_frames_kernel(p, q3, frames)
    sfx, sfy, tension = spring_force_kernel(p, bp, state, frames[0, 0], frames[0, 1])
    w = int(bp[B_WHEEL])
    ca = frames[w, 0]
    sa = frames[w, 1]
    # The vehicle feels the reaction of the force on the burden.
    ext_e = -(sfx * ca + sfy * sa)
    ext_f = -(-sfx * sa + sfy * ca)
    along_e[w] = ext_e
    mu = p[P_MU]
    traction_limited = math.isfinite(mu)
    for i in range(3):
        aux[A_SLIP + i] = 0.0
    # Without a traction limit one pass; with it, the fixed point of
    # F = clip(u, ±μ max(F_z(F), 0)) (see the module docstring). One call site of eq. (2), so the
    # inlined kernel stays small.
    for _ in range(_SLIP_MAX_ITER):
        for i in range(3):
            drive[i] = friction[i]
        drive[w] += ext_f
        realized_motion_frames_kernel(p, q3dot, drive, along_e, frames, out)
        if not traction_limited:
            break
        change = 0.0
        for i in range(3):
            cap = mu * out[3 + i]
            if cap < 0.0:
                cap = 0.0
            u = command[i]
            u = fmax if u > fmax else (-fmax if u < -fmax else u)
            f_new = cap if u > cap else (-cap if u < -cap else u)
            aux[A_SLIP + i] = 1.0 if abs(u) > cap else 0.0
            change = max(change, abs(f_new - friction[i]))
            friction[i] = f_new
        if change <= _SLIP_TOL_N:
            break
    dstate[S_X] = state[S_VX]
    dstate[S_Y] = state[S_VY]
    dstate[S_Q3] = q3dot
    dstate[S_VX] = out[0]
    dstate[S_VY] = out[1]
    dstate[S_W] = out[2]
    if bp[B_ENABLED] != 0.0:
        mb = bp[B_MASS]
        dstate[S_BX] = state[S_BVX]
        dstate[S_BY] = state[S_BVY]
        dstate[S_BVX] = (sfx - bp[B_DRAG] * state[S_BVX]) / mb
        dstate[S_BVY] = (sfy - bp[B_DRAG] * state[S_BVY]) / mb
    else:
        for k in range(S_BX, N_STATE):
            dstate[k] = 0.0
    for i in range(3):
        aux[A_VERTICAL + i] = out[3 + i]
        aux[A_DRIVE + i] = friction[i]
    aux[A_SPRING] = tension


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
