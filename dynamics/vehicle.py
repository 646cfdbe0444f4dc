"""The seed vehicle: a triangle with three omni-wheel units and a raised central mass.

Conventions (DESIGN §2): world x, y on the floor, z up; yaw q3 about z. Wheel A sits at body angle
0, B at 120°, C at 240°. ``e_i`` is the unit vector from the centroid to vertex i;
``f_i = e_z × e_i`` is the only horizontal direction in which omni wheel i can push (its rollers are
free along e_i).

The vehicle's pose is that of the *mass centre's horizontal projection* S and the yaw q3. For the
symmetric vehicle S is the triangle centroid; with a payload offset the contact points sit at
``p_i = S + Rot(q3) (R e_i − ρ)`` where ρ is the horizontal offset of the mass centre from the
centroid (body frame).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from dynamics.payload import OperatingLimits, Payload

GRAVITY_MPS2 = 9.81

#: Wheel body angles (rad) of A, B, C.
WHEEL_ANGLES_RAD = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)

# Layout of the flat parameter vector handed to compiled kernels (see ``Vehicle.kernel_params``).
P_MASS = 0  # kg, translational mass of the model
P_COM_HEIGHT = 1  # m, height of the mass centre above the floor
P_THETA13 = 2  # kg m², body-frame inertia products about the mass centre
P_THETA23 = 3
P_THETA33 = 4
P_GRAVITY = 5  # m/s²
P_WHEEL_X = 6  # 6..8: wheel contact x relative to S, body frame (m)
P_WHEEL_Y = 9  # 9..11: wheel contact y relative to S, body frame (m)
P_MU = 12  # traction coefficient (inf = unlimited)
P_F_SAFE = 13  # N, minimum admissible vertical force per wheel (as reported)
P_F_MOTOR = 14  # N, max |drive force| per wheel
P_V_WHEEL = 15  # m/s, max |wheel rim speed|
P_CIRCUMRADIUS = 16  # m
N_PARAMS = 17


@dataclass(frozen=True)
class Vehicle:
    """Parameters of the triangular omni-wheel vehicle (the seed's, physical reading, by default).

    Attributes:
        side_m: triangle side length L (m).
        wheel_mass_kg: mass M of each wheel unit, a point mass at its vertex at floor height (kg).
        body_mass_kg: the central mass (the seed's 5M), a point mass (kg).
        body_height_m: height hD of the central mass above the floor (m).
        payload_offset_m: horizontal offset (dx, dy) of the central mass from the centroid, body
            frame (m). Non-zero gives Θ13, Θ23 ≠ 0.
        seed_literal: reproduce the seed's text literally: translational mass 5M, mass centre at
            the 5M point, vertical force read as chassis-on-wheel load (floor force − M g); the
            inertia stays that of all masses about the 5M point (a point mass alone has Θ33 = 0).
        mu: traction coefficient of the wheels on the floor; ``None`` means unlimited.
        f_safe_n: minimum vertical force per wheel that counts as safe (N). ``None`` gives 10 % of
            the static per-wheel load.
        motor_force_max_n: largest drive force a wheel's motor can exert along f_i (N).
        wheel_speed_max_mps: largest rim speed of a wheel along f_i (m/s).
        gravity_mps2: gravitational acceleration (m/s²).
        payload: a carried load (``dynamics.payload.Payload``), a point mass that joins the
            mass, mass centre and inertia; ``None`` = unloaded. Needs the physical reading.
        operating: the operating limits a plan keeps (``dynamics.payload.OperatingLimits``).
    """

    side_m: float = 2.0
    wheel_mass_kg: float = 30.0
    body_mass_kg: float = 150.0
    body_height_m: float = 0.5
    payload_offset_m: tuple[float, float] = (0.0, 0.0)
    seed_literal: bool = False
    mu: float | None = 0.8
    f_safe_n: float | None = None
    motor_force_max_n: float = 1200.0
    wheel_speed_max_mps: float = 3.0
    gravity_mps2: float = GRAVITY_MPS2
    payload: Payload | None = None
    operating: OperatingLimits = OperatingLimits()

    def __post_init__(self) -> None:
        offset = tuple(float(v) for v in self.payload_offset_m)
        if len(offset) != 2:
            raise ValueError(
                f"payload_offset_m must be (dx, dy) in metres, got {self.payload_offset_m!r}"
            )
        object.__setattr__(self, "payload_offset_m", offset)
        positive = {
            "side_m": self.side_m,
            "wheel_mass_kg": self.wheel_mass_kg,
            "body_mass_kg": self.body_mass_kg,
            "motor_force_max_n": self.motor_force_max_n,
            "wheel_speed_max_mps": self.wheel_speed_max_mps,
            "gravity_mps2": self.gravity_mps2,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
        if not (math.isfinite(self.body_height_m) and self.body_height_m >= 0.0):
            raise ValueError(f"body_height_m must be finite and >= 0, got {self.body_height_m!r}")
        if not all(math.isfinite(v) for v in offset):
            raise ValueError(f"payload_offset_m must be finite, got {offset!r}")
        if math.hypot(*offset) >= self.inradius_m:
            raise ValueError(
                f"payload offset {math.hypot(*offset):.3f} m puts the central mass outside the "
                f"support triangle's inscribed circle (r = {self.inradius_m:.3f} m): the vehicle "
                "would not stand"
            )
        if self.mu is not None and not (math.isfinite(self.mu) and self.mu > 0.0):
            raise ValueError(f"mu must be a finite positive number or None, got {self.mu!r}")
        if self.f_safe_n is not None and not math.isfinite(self.f_safe_n):
            raise ValueError(f"f_safe_n must be finite or None, got {self.f_safe_n!r}")
        self._check_payload()

    def _check_payload(self) -> None:
        if self.payload is None:
            return
        if not isinstance(self.payload, Payload):
            raise ValueError(f"payload must be a Payload, got {type(self.payload).__name__}")
        if self.seed_literal:
            raise ValueError("a payload needs the physical reading (seed_literal=False)")
        if not isinstance(self.operating, OperatingLimits):
            raise ValueError(f"operating must be OperatingLimits, got {self.operating!r}")
        com = self.center_of_mass_body
        # The inscribed circle, as for the body's own offset: a margin inside the triangle so
        # that the vehicle stands at every yaw with room to accelerate.
        if math.hypot(com[0], com[1]) >= self.inradius_m:
            raise ValueError(
                f"payload: the loaded mass centre sits {math.hypot(com[0], com[1]):.3f} m from "
                f"the centroid, outside the support triangle's inscribed circle "
                f"(r = {self.inradius_m:.3f} m): the vehicle would tip at rest; move "
                "payload.offset_m towards the centroid or lighten it"
            )

    # -- geometry -----------------------------------------------------------------------------
    @property
    def circumradius_m(self) -> float:
        """R = L/√3: centroid-to-wheel distance, also the heading-free swept radius (m)."""
        return self.side_m / math.sqrt(3.0)

    @property
    def payload_offset(self) -> tuple[float, float]:
        """Alias of ``payload_offset_m`` (DESIGN §5 name): (dx, dy) body frame, m."""
        return self.payload_offset_m

    @property
    def swept_radius_m(self) -> float:
        """Radius about S of the circle the wheels sweep at any yaw: R + |ρ| (m)."""
        com = self.center_of_mass_body
        return self.circumradius_m + math.hypot(float(com[0]), float(com[1]))

    @property
    def inradius_m(self) -> float:
        """r = L/(2√3): centroid-to-edge distance (m)."""
        return self.side_m / (2.0 * math.sqrt(3.0))

    @cached_property
    def wheel_directions_body(self) -> np.ndarray:
        """e_A, e_B, e_C in the body frame. Shape (3, 2)."""
        a = np.array(WHEEL_ANGLES_RAD)
        return np.column_stack([np.cos(a), np.sin(a)])

    @cached_property
    def drive_directions_body(self) -> np.ndarray:
        """f_i = e_z × e_i in the body frame. Shape (3, 2)."""
        e = self.wheel_directions_body
        return np.column_stack([-e[:, 1], e[:, 0]])

    @cached_property
    def wheel_positions_body(self) -> np.ndarray:
        """Wheel contact points relative to the centroid, body frame (m). Shape (3, 2)."""
        return self.circumradius_m * self.wheel_directions_body

    # -- mass properties ----------------------------------------------------------------------
    @property
    def total_mass_kg(self) -> float:
        """Mass of the whole vehicle, 3M + 5M in the seed, with the payload (kg)."""
        load = 0.0 if self.payload is None else self.payload.mass_kg
        return 3.0 * self.wheel_mass_kg + self.body_mass_kg + load

    @property
    def model_mass_kg(self) -> float:
        """Translational mass used by the equations: total, or 5M when seed_literal (kg)."""
        return self.body_mass_kg if self.seed_literal else self.total_mass_kg

    @cached_property
    def _point_masses(self) -> tuple[np.ndarray, np.ndarray]:
        """Masses (K,) kg and positions (K, 3) m relative to the centroid on the floor: the
        three wheels, the body and (K = 5) the payload."""
        load = [] if self.payload is None else [self.payload]
        masses = np.array(
            [self.wheel_mass_kg] * 3 + [self.body_mass_kg] + [p.mass_kg for p in load]
        )
        pos = np.zeros((masses.size, 3))
        pos[:3, :2] = self.wheel_positions_body
        pos[3] = (*self.payload_offset_m, self.body_height_m)
        for p in load:
            pos[4] = (*p.offset_m, p.height_m)
        return masses, pos

    @cached_property
    def center_of_mass_body(self) -> np.ndarray:
        """Mass centre relative to the centroid on the floor, body frame (m). Shape (3,).

        With ``seed_literal`` it is the 5M point, as the seed's text reads.
        """
        masses, pos = self._point_masses
        if self.seed_literal:
            return pos[3].copy()
        return masses @ pos / masses.sum()

    @property
    def com_height_m(self) -> float:
        """Height h of the model's mass centre above the floor (m)."""
        return float(self.center_of_mass_body[2])

    @cached_property
    def inertia_body(self) -> np.ndarray:
        """Inertia tensor Θ of all point masses about the model's mass centre, body frame (kg m²).

        Shape (3, 3). The seed vehicle: diag(74.06, 74.06, 120.0).
        """
        masses, pos = self._point_masses
        d = pos - self.center_of_mass_body
        theta = np.zeros((3, 3))
        for mk, dk in zip(masses, d, strict=True):
            theta += mk * (dk @ dk * np.eye(3) - np.outer(dk, dk))
        return theta

    @cached_property
    def contact_points_body(self) -> np.ndarray:
        """Wheel contact points relative to the mass-centre projection S, body frame (m).

        Shape (3, 2).
        """
        return self.wheel_positions_body - self.center_of_mass_body[:2]

    # -- loads and limits ---------------------------------------------------------------------
    @property
    def static_wheel_load_n(self) -> float:
        """Per-wheel vertical force of the vehicle at rest with no payload offset (N).

        Physical reading: m g / 3 = 784.8 N; seed-literal: 5M g / 3 = 490.5 N.
        """
        return self.model_mass_kg * self.gravity_mps2 / 3.0

    @cached_property
    def static_wheel_loads_n(self) -> np.ndarray:
        """Vertical floor force at each wheel A, B, C of the vehicle at rest (N). Shape (3,).

        Force and moment balance about the mass centre: the loads are m g times the barycentric
        coordinates of the mass-centre projection in the support triangle.
        """
        p = self.wheel_positions_body
        system = np.vstack([np.ones(3), p[:, 0], p[:, 1]])
        c = self.center_of_mass_body
        loads = np.linalg.solve(system, np.array([1.0, c[0], c[1]])) * self.model_mass_kg
        loads *= self.gravity_mps2
        loads.flags.writeable = False
        return loads

    @property
    def f_safe(self) -> float:
        """Effective minimum admissible vertical force per wheel (N)."""
        if self.f_safe_n is not None:
            return float(self.f_safe_n)
        return 0.1 * self.static_wheel_load_n

    @property
    def mu_effective(self) -> float:
        """Traction coefficient, ``inf`` when unlimited."""
        return math.inf if self.mu is None else float(self.mu)

    def kernel_params(self) -> np.ndarray:
        """Flat float64 parameter vector for compiled kernels (layout ``P_*``), Shape (N_PARAMS,).

        The returned array is read-only and shared between calls.
        """
        return self._kernel_params

    @cached_property
    def _kernel_params(self) -> np.ndarray:
        p = np.zeros(N_PARAMS)
        theta = self.inertia_body
        p[P_MASS] = self.model_mass_kg
        p[P_COM_HEIGHT] = self.com_height_m
        p[P_THETA13] = theta[0, 2]
        p[P_THETA23] = theta[1, 2]
        p[P_THETA33] = theta[2, 2]
        p[P_GRAVITY] = self.gravity_mps2
        p[P_WHEEL_X : P_WHEEL_X + 3] = self.contact_points_body[:, 0]
        p[P_WHEEL_Y : P_WHEEL_Y + 3] = self.contact_points_body[:, 1]
        p[P_MU] = self.mu_effective
        p[P_F_SAFE] = self.f_safe
        p[P_F_MOTOR] = self.motor_force_max_n
        p[P_V_WHEEL] = self.wheel_speed_max_mps
        p[P_CIRCUMRADIUS] = self.circumradius_m
        p.flags.writeable = False
        return p

    def scaled(self, mass_scale: float = 1.0, inertia_scale: float | None = None) -> Vehicle:
        """A copy with masses scaled (identification error of an approximate model).

        Scaling every point mass by ``mass_scale`` scales mass and inertia alike; ``inertia_scale``
        is accepted for symmetry but must equal ``mass_scale`` for a point-mass model.
        """
        if inertia_scale is not None and not math.isclose(inertia_scale, mass_scale):
            raise ValueError("a point-mass vehicle scales mass and inertia together")
        if not (math.isfinite(mass_scale) and mass_scale > 0.0):
            raise ValueError(f"mass_scale must be a finite positive number, got {mass_scale!r}")
        load = self.payload
        if load is not None:
            load = replace(load, mass_kg=load.mass_kg * mass_scale)
        return replace(
            self,
            wheel_mass_kg=self.wheel_mass_kg * mass_scale,
            body_mass_kg=self.body_mass_kg * mass_scale,
            payload=load,
        )


_DATACLASS_INIT = Vehicle.__init__
# DESIGN §5 spells two keywords without their unit suffix; both spellings construct the same value.
_KEYWORD_ALIASES = {"payload_offset": "payload_offset_m", "f_safe": "f_safe_n"}


def _init_with_aliases(self: Vehicle, *args: object, **kwargs: object) -> None:
    for alias, name in _KEYWORD_ALIASES.items():
        if alias in kwargs:
            if name in kwargs:
                raise TypeError(f"give either {alias}= or {name}=, not both")
            kwargs[name] = kwargs.pop(alias)
    _DATACLASS_INIT(self, *args, **kwargs)


_init_with_aliases.__doc__ = _DATACLASS_INIT.__doc__
_init_with_aliases.__signature__ = inspect.signature(_DATACLASS_INIT)
Vehicle.__init__ = _init_with_aliases  # type: ignore[method-assign]
