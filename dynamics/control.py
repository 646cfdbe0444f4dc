"""Controllers: the PID kinematic law and the RFPT adaptive deformation, variants (5) and (6).

Per control cycle n (DESIGN §3):

- the kinematic law gives the desired acceleration
  ``r_des,n = ξ̈_N + P (ξ_N − ξ) + D (ξ̇_N − ξ̇) + I ∫(ξ_N − ξ)`` on x, y, q3;
- RFPT deforms it using the acceleration ``r_obs,n−1`` observed in the previous cycle as the answer
  to the previous deformed input ``r_def,n−1`` (first cycle: ``r_def = r_des``):
  variant (5) per component, ``r_def,n = (r_def,n−1 + K)(1 + B tanh(A (r_obs,n−1 − r_des,n))) − K``;
  variant (6) per block (position 2-vector; orientation scalar), ``h = r_obs,n−1 − r_des,n``; if
  ``‖h‖ < ε`` keep r_def, else ``B̃ = B σ(A‖h‖)``, ``σ(z) = z/(1+|z|)``,
  ``r_def,n = (1 + B̃) r_def,n−1 + B̃ K h/‖h‖``;
- the drive forces are eq. (1) of the controller's *approximate* model at r_def,n.

Near the fixed point the response error shrinks per cycle by ≈ ``1 − |K| A B f′`` (f′ the slope of
the plant's response to the deformed input); it converges only for ``0 < |K| A B f′ < 2``.

Anti-windup. Both adaptive laws infer the plant from ``r_obs``; when the motors clip the command or
the wheels slip, ``r_obs`` falls short of r_def for a reason no deformation can cure, and the
iteration (RFPT: multiplicatively, ``(1 + B̃) r_def``) or the PID integral grows without bound. Two
rules keep them physical; a run that never clips or slips and stays inside the box is bit-for-bit
that of the plain laws:

- *Deformation box*: ``‖r_def − r_des‖ ≤ bound`` per block (position 2-vector, yaw). The bound is
  ``DEFORMATION_BOUND_FACTOR`` × the model's worst-direction acceleration capability
  (``acceleration_capability``). Why: at a realisable fixed point the deformation is the model's
  error in predicting the forces for r_des plus the disturbance it rejects; each is at most what
  the vehicle's wheels can produce, so a larger deformation can only be windup.
- *Conditional integration*: while the plant reports saturation (``saturated``: a command was
  clipped by a motor or a wheel slipped within the last ``saturation_hold_s``; the simulation loop
  tells), the PID integral is frozen, and the RFPT step may not move r_def further from r_des than
  the previous r_def was from the previous r_des. Why: a clipped response carries no information
  about the model, so the learned deformation is held (it may shrink, not grow); and the error
  collected then is the lag of an infeasible demand, not an offset the integral exists to remove
  (integrating it only "inward", the sign-clamping rule, still left a 0.17 m s integral and a 2 cm
  residual that decays with the law's slow −0.22 s⁻¹ pole after ×2 seed-turns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numba import njit

from dynamics._kernels import (
    C_A_POS,
    C_A_ROT,
    C_B_POS,
    C_B_ROT,
    C_BOUND_POS,
    C_BOUND_ROT,
    C_D,
    C_EPS_POS,
    C_EPS_ROT,
    C_I,
    C_K_POS,
    C_K_ROT,
    C_KIND,
    C_P,
    C_SAT_HOLD,
    M_INTEGRAL,
    M_RDEF,
    M_STARTED,
    N_CONTROL_PARAMS,
    N_CONTROL_STATE,
    controller_step_tuple,
    store_frames,
    wheel_frames_tuple,
)
from dynamics.jit import KERNEL
from dynamics.limits import force_limits
from dynamics.model import inverse_dynamics_batch
from dynamics.vehicle import Vehicle

# The parameter and memory layouts are the kernels'; they are part of this module's interface.
__all__ = [
    "C_A_POS",
    "C_A_ROT",
    "C_B_POS",
    "C_B_ROT",
    "C_BOUND_POS",
    "C_BOUND_ROT",
    "C_D",
    "C_EPS_POS",
    "C_EPS_ROT",
    "C_I",
    "C_K_POS",
    "C_K_ROT",
    "C_KIND",
    "C_P",
    "C_SAT_HOLD",
    "DEFORMATION_BOUND_FACTOR",
    "KIND_CODES",
    "M_INTEGRAL",
    "M_RDEF",
    "M_STARTED",
    "N_CONTROL_OUT",
    "N_CONTROL_PARAMS",
    "N_CONTROL_STATE",
    "O_DRIVE",
    "O_RDEF",
    "O_RDES",
    "PRESETS",
    "SATURATION_HOLD_S",
    "ControllerKind",
    "ControllerSpec",
    "acceleration_capability",
    "controller_step_kernel",
    "deformation_bounds",
    "new_controller_state",
]

ControllerKind = Literal["feedforward", "pid", "rfpt5", "rfpt6"]

#: Compiled codes of the controller kinds.
KIND_CODES: dict[str, int] = {"feedforward": 0, "pid": 1, "rfpt5": 2, "rfpt6": 3}

#: The presets, in one place. ``seed``: the paper's literal values (Tar et al. 2009, §IV).
#: ``tuned``: the position A re-expressed for accelerations (the seed's 1e-6 only fits a
#: force-like quantity, ≈ 150 kg × S̈); 1.5e-4 is the starting value of the documented sweep
#: (bench/, docs/controllers.md) — change it here, and only here, from that sweep.
PRESETS: dict[str, dict[str, float]] = {
    "seed": {
        "p_gain_s2": 25.0,
        "d_gain_s1": 10.0,
        "i_gain_s3": 5.0,
        "k_pos_mps2": -4000.0,
        "b_pos": 1.0,
        "a_pos_s2pm": 1e-6,
        "eps_pos_mps2": 1e-9,
        "k_rot_rads2": -4000.0,
        "b_rot": 1.0,
        "a_rot_s2prad": 1e-4,
        "eps_rot_rads2": 1e-9,
    },
    "tuned": {
        "p_gain_s2": 25.0,
        "d_gain_s1": 10.0,
        "i_gain_s3": 5.0,
        "k_pos_mps2": -4000.0,
        "b_pos": 1.0,
        "a_pos_s2pm": 4e-4,
        "eps_pos_mps2": 1e-9,
        "k_rot_rads2": -4000.0,
        "b_rot": 1.0,
        "a_rot_s2prad": 1e-4,
        "eps_rot_rads2": 1e-9,
    },
}

#: Deformation box = this × the model's acceleration capability (see the module docstring): one
#: capability for the model's force error on a realisable demand, one for a rejectable disturbance.
DEFORMATION_BOUND_FACTOR = 2.0

#: A clip or slip counts as saturation for this long after it (s). About the time constant of the
#: kinematic law's fast error modes (poles −3.7 and −6.1 s⁻¹ for P, D, I = 25, 10, 5), i.e. the time
#: the lag built while clipped takes to decay; and a slip flag that flickers every few cycles at
#: the traction limit is one saturation, during which the integral must not collect the lag.
SATURATION_HOLD_S = 0.25

# Layout of the controller's per-cycle outputs.
O_DRIVE = 0  # 0..2: drive-force command along f_A..f_C (N)
O_RDES = 3  # 3..5: r_des
O_RDEF = 6  # 6..8: r_def
N_CONTROL_OUT = 9

_GAIN_FIELDS = tuple(PRESETS["tuned"])

# Unit responses smaller than this (N per m/s² or per rad/s²) do not bind a limit.
_UNIT_RESPONSE_FLOOR = 1e-12


def acceleration_capability(vehicle: Vehicle) -> tuple[float, float]:
    """What the vehicle can physically produce from rest: ``(a_pos m/s², a_rot rad/s²)``.

    ``a_pos``: the largest mass-centre acceleration reachable in *every* direction (the
    worst-direction value, as ``dynamics.limits.max_acceleration_any_direction``); ``a_rot``: the
    largest yaw acceleration of either sign. Both are quasi-static (at rest in yaw) and use the
    physical limits only, motor, traction and F_z ≥ 0, not the F_safe margin: the deformation box
    bounds what the wheels can do, and a margin of safety is no capability. ``inf`` where no limit
    binds (no traction limit, no motor limit on that motion).

    Every limit is a row ``m · w <= g`` of the linear form and the forces are linear in the
    acceleration, ``w = w_static + U a``; a row allows ``slack / (m · U a)`` along a unit ``a``.
    Over the directions θ of the floor plane the row's rate is at most ``‖(m·U_x, m·U_y)‖``, so
    the worst direction gives ``min_rows slack / ‖(m·U_x, m·U_y)‖`` in closed form.
    """
    physical = replace(vehicle, f_safe_n=0.0)
    lim = force_limits(physical, traction_fraction=1.0)
    zeros = np.zeros(4)
    accel = np.vstack([np.eye(3), np.zeros((1, 3))])
    drive, vertical = inverse_dynamics_batch(physical, zeros, zeros, accel, gravity=False)
    unit = np.concatenate([drive[:3], vertical[:3]], axis=1) @ lim.matrix.T  # Shape (3, n)
    s_drive, s_vertical = inverse_dynamics_batch(physical, zeros[:1], zeros[:1], accel[3:])
    static = np.concatenate([s_drive[0], s_vertical[0]])
    slack = np.maximum(lim.bound - lim.matrix @ static, 0.0)
    rate_pos = np.hypot(unit[0], unit[1])
    rate_rot = np.abs(unit[2])

    def reach(rate: np.ndarray) -> float:
        binding = rate > _UNIT_RESPONSE_FLOOR
        return float(np.min(slack[binding] / rate[binding])) if np.any(binding) else math.inf

    return reach(rate_pos), reach(rate_rot)


def deformation_bounds(
    model: Vehicle, factor: float = DEFORMATION_BOUND_FACTOR
) -> tuple[float, float]:
    """The deformation box of a controller with this model: ``(m/s², rad/s²)``.

    ``factor`` × ``acceleration_capability(model)``; see the module docstring for the why.
    """
    pos, rot = acceleration_capability(model)
    return factor * pos, factor * rot


@dataclass(frozen=True)
class ControllerSpec:
    """A controller: its kind, preset, approximate model and gains.

    Gains left ``None`` take the value of ``preset``; give any of them to override it. Gains are
    resolved at construction, so ``dataclasses.replace(spec, preset=...)`` keeps the old gains:
    build a new spec (or ``ControllerSpec.from_preset(...)``) to switch presets.

    Attributes:
        kind: ``feedforward`` (eq. (1) of the model at the nominal acceleration, no feedback; for
            testing the loop), ``pid``, ``rfpt5`` or ``rfpt6``.
        preset: ``tuned`` (default) or ``seed``; see ``PRESETS``.
        model: the controller's approximate vehicle (no burden; e.g. ``Vehicle().scaled(0.8)``);
            ``None`` means the nominal ``Vehicle()``.
        p_gain_s2, d_gain_s1, i_gain_s3: PID gains (s⁻², s⁻¹, s⁻³), the same on x, y, q3.
        k_pos_mps2, b_pos, a_pos_s2pm, eps_pos_mps2: RFPT (K, B, A, ε) of the position channels.
        k_rot_rads2, b_rot, a_rot_s2prad, eps_rot_rads2: RFPT (K, B, A, ε) of the orientation.
        deformation_bound_pos_mps2, deformation_bound_rot_rads2: the anti-windup box on
            ‖r_def − r_des‖ of the position block (m/s²) and of the yaw (rad/s²); ``None`` derives
            it from ``model`` (``deformation_bounds``), again on ``replace(spec, model=...)``;
            ``math.inf`` switches it off. The resolved pair is ``spec.deformation_box``.
        saturation_hold_s: how long after a motor clip or a wheel slip the anti-windup stays on
            (s, >= 0; ``SATURATION_HOLD_S`` suits the presets' P, D, I).
    """

    kind: ControllerKind = "rfpt6"
    preset: str = "tuned"
    model: Vehicle | None = None
    p_gain_s2: float | None = None
    d_gain_s1: float | None = None
    i_gain_s3: float | None = None
    k_pos_mps2: float | None = None
    b_pos: float | None = None
    a_pos_s2pm: float | None = None
    eps_pos_mps2: float | None = None
    k_rot_rads2: float | None = None
    b_rot: float | None = None
    a_rot_s2prad: float | None = None
    eps_rot_rads2: float | None = None
    deformation_bound_pos_mps2: float | None = None
    deformation_bound_rot_rads2: float | None = None
    saturation_hold_s: float = SATURATION_HOLD_S
    _params: np.ndarray = field(init=False, repr=False, compare=False)
    _box: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in KIND_CODES:
            raise ValueError(
                f"unknown controller kind {self.kind!r}; choose one of {sorted(KIND_CODES)}"
            )
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of {sorted(PRESETS)}")
        if self.model is None:
            object.__setattr__(self, "model", Vehicle())
        elif not isinstance(self.model, Vehicle):
            raise ValueError(f"model must be a Vehicle or None, got {type(self.model).__name__}")
        base = PRESETS[self.preset]
        for name in _GAIN_FIELDS:
            value = getattr(self, name)
            if value is None:
                value = base[name]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a real number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("a_pos_s2pm", "a_rot_s2prad", "eps_pos_mps2", "eps_rot_rads2"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        # The box stays ``None`` when derived, so that ``replace(spec, model=...)`` re-derives it.
        derived = None
        box = []
        for i, name in enumerate(("deformation_bound_pos_mps2", "deformation_bound_rot_rads2")):
            value = getattr(self, name)
            if value is None:
                derived = derived or deformation_bounds(self.model)
                box.append(derived[i])
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0.0:
                raise ValueError(
                    f"{name} must be a positive number (math.inf for no bound) or None, "
                    f"got {value!r}"
                )
            box.append(float(value))
        object.__setattr__(self, "_box", (box[0], box[1]))
        hold = self.saturation_hold_s
        if (
            isinstance(hold, bool)
            or not isinstance(hold, int | float)
            or not (math.isfinite(hold) and hold >= 0.0)
        ):
            raise ValueError(f"saturation_hold_s must be a finite number >= 0 (s), got {hold!r}")
        p = np.zeros(N_CONTROL_PARAMS)
        p[C_KIND] = KIND_CODES[self.kind]
        p[C_P] = self.p_gain_s2
        p[C_D] = self.d_gain_s1
        p[C_I] = self.i_gain_s3
        p[C_K_POS] = self.k_pos_mps2
        p[C_B_POS] = self.b_pos
        p[C_A_POS] = self.a_pos_s2pm
        p[C_EPS_POS] = self.eps_pos_mps2
        p[C_K_ROT] = self.k_rot_rads2
        p[C_B_ROT] = self.b_rot
        p[C_A_ROT] = self.a_rot_s2prad
        p[C_EPS_ROT] = self.eps_rot_rads2
        p[C_BOUND_POS] = box[0]
        p[C_BOUND_ROT] = box[1]
        p[C_SAT_HOLD] = float(hold)
        p.flags.writeable = False
        object.__setattr__(self, "_params", p)

    @property
    def deformation_box(self) -> tuple[float, float]:
        """Resolved anti-windup box ``(position m/s², yaw rad/s²)`` on ‖r_def − r_des‖."""
        return self._box

    def kernel_params(self) -> np.ndarray:
        """Flat parameter vector, layout ``C_*``. Shape (N_CONTROL_PARAMS,). Read-only."""
        return self._params

    def with_gains(self, **gains: float) -> ControllerSpec:
        """A copy with some gains replaced (names as the attributes)."""
        unknown = set(gains) - set(_GAIN_FIELDS)
        if unknown:
            raise ValueError(f"unknown gain(s) {sorted(unknown)}; known: {list(_GAIN_FIELDS)}")
        return replace(self, **gains)

    @classmethod
    def from_preset(
        cls, kind: ControllerKind, name: str = "tuned", model: Vehicle | None = None
    ) -> ControllerSpec:
        """A controller of ``kind`` with the gains of preset ``name`` (``PRESETS``)."""
        return cls(kind=kind, preset=name, model=model)

    def contraction_factor(self, response_slope: float = 1.0) -> tuple[float, float]:
        """Predicted per-cycle shrink factors ``1 − |K| A B f′`` (position, orientation) of RFPT.

        ``response_slope`` is f′, the slope of the realised response to the deformed input; for a
        plant without burden whose model is mass-scaled it is model mass / exact mass (0.8 for
        ``Vehicle().scaled(0.8)``).
        """
        return (
            1.0 - abs(self.k_pos_mps2) * self.a_pos_s2pm * self.b_pos * response_slope,
            1.0 - abs(self.k_rot_rads2) * self.a_rot_s2prad * self.b_rot * response_slope,
        )


def new_controller_state() -> np.ndarray:
    """Fresh controller memory (integral, previous r_def, started). Shape (N_CONTROL_STATE,)."""
    return np.zeros(N_CONTROL_STATE)


@njit(**KERNEL, error_model="numpy")
def controller_step_kernel(
    cp,
    mp,
    memory,
    dt,
    pose,
    twist,
    ref_pose,
    ref_vel,
    ref_acc,
    r_obs,
    frames,
    r_des,
    r_def,
    forces,
    out,
    saturated=False,
):
    """One control cycle: desired acceleration, RFPT deformation, forces by eq. (1) of the model.

    Args:
        cp: controller parameters (``ControllerSpec.kernel_params()``), Shape (N_CONTROL_PARAMS,).
        mp: the approximate model's vehicle kernel parameters, Shape (N_PARAMS,).
        memory: controller memory, updated in place, Shape (N_CONTROL_STATE,).
        dt: control period (s).
        pose, twist: observed (x, y, q3) and (vx, vy, q3dot), Shape (3,) each.
        ref_pose, ref_vel, ref_acc: nominal pose, twist, acceleration of this cycle, Shape (3,).
        r_obs: acceleration observed over the previous cycle, Shape (3,).
        frames: written with the model's wheel frames at pose[2], Shape (3, 6). r_des, r_def:
            written, Shape (3,) each; forces: written with eq. (1) of the model at r_def,
            Shape (6,).
        out: written with drive command, r_des, r_def (layout ``O_*``), Shape (N_CONTROL_OUT,).
            When ``saturated``, on entry it must hold the previous call's outputs (the simulation
            loop reuses one array): the held deformation is measured against that r_des.
        saturated: a command was clipped by a motor or a wheel slipped within the hold time
            (``ControllerSpec.saturation_hold_s``); turns on conditional integration (module
            docstring). Without it (default) only the deformation box acts.
    """
    f, d, r, mem = controller_step_tuple(
        cp,
        mp,
        memory,
        dt,
        pose,
        twist,
        ref_pose,
        ref_vel,
        ref_acc,
        r_obs,
        (out[O_RDES], out[O_RDES + 1], out[O_RDES + 2]),
        saturated,
    )
    store_frames(wheel_frames_tuple(mp, pose[2]), frames)
    for j in range(N_CONTROL_STATE):
        memory[j] = mem[j]
    for j in range(6):
        forces[j] = f[j]
    for j in range(3):
        r_des[j] = d[j]
        r_def[j] = r[j]
        out[O_DRIVE + j] = f[j]
        out[O_RDES + j] = d[j]
        out[O_RDEF + j] = r[j]
