"""The "exact" world: the vehicle, a coupled burden and traction saturation (DESIGN §2).

State of one plant, Shape (N_STATE,) = (10,), layout ``S_*`` (defined in ``dynamics._kernels``):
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

from dynamics._kernels import (
    A_DRIVE,
    A_SLIP,
    A_SPRING,
    A_VERTICAL,
    B_DRAG,
    B_ENABLED,
    B_MASS,
    B_REST,
    B_STIFFNESS,
    B_WHEEL,
    N_AUX,
    N_BURDEN_PARAMS,
    N_STATE,
    S_BVX,
    S_BVY,
    S_BX,
    S_BY,
    S_Q3,
    S_VX,
    S_VY,
    S_W,
    S_X,
    S_Y,
    contact_point,
    plant_derivative_tuple,
    spring_force,
    store_frames,
)
from dynamics.jit import KERNEL, python_twin
from dynamics.model import _finite_array
from dynamics.vehicle import P_MASS, P_THETA33, Vehicle

# The state, burden and output layouts are the kernels'; they are part of this module's interface.
__all__ = [
    "A_DRIVE",
    "A_SLIP",
    "A_SPRING",
    "A_VERTICAL",
    "B_DRAG",
    "B_ENABLED",
    "B_MASS",
    "B_REST",
    "B_STIFFNESS",
    "B_WHEEL",
    "N_AUX",
    "N_BURDEN_PARAMS",
    "N_STATE",
    "S_BVX",
    "S_BVY",
    "S_BX",
    "S_BY",
    "S_Q3",
    "S_VX",
    "S_VY",
    "S_W",
    "S_X",
    "S_Y",
    "Burden",
    "Plant",
    "PlantDerivative",
    "plant_derivative_kernel",
]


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


@njit(**KERNEL, error_model="numpy")
def plant_derivative_kernel(p, bp, state, command, frames, dstate, aux):
    """State derivative of the exact world under held drive-force commands.

    Args:
        p: exact vehicle kernel parameters (``Vehicle.kernel_params()``), Shape (N_PARAMS,).
        bp: burden parameters (``Burden.kernel_params()``), Shape (N_BURDEN_PARAMS,).
        state: Shape (N_STATE,), layout ``S_*``.
        command: commanded drive forces along f_A, f_B, f_C (N), Shape (3,); clipped to the motor
            limit here, then saturated by traction.
        frames: written with the wheel frames at the state's yaw
            (``model.inverse_dynamics_kernel`` layout), Shape (3, 6).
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
            cx, cy = python_twin(contact_point)(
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
            self.vehicle.kernel_params(), self.burden_params(), s, u, np.empty((3, 6)), dstate, aux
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
            _, _, tension = python_twin(spring_force)(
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
