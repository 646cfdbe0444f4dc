"""Vehicle profiles as data: a vehicle, its payload and its operating limits, from YAML or JSON.

A profile file (version 1; ``docs/vehicles-and-sites.md``)::

    name: small-agv
    version: 1                      # optional
    vehicle: {side_m: 0.6, body_mass_kg: 40, wheel_mass_kg: 5, body_height_m: 0.25}
    payload: {mass_kg: 20, offset_m: [0.05, 0.0], height_m: 0.5}          # optional
    limits: {max_speed_mps: 1.5, max_accel_mps2: 1.0, max_decel_mps2: 1.5,
             max_yaw_rate_radps: 1.0, traction_fraction: 0.8, f_safe_n: 30}  # optional

``vehicle`` takes any physical field of ``dynamics.Vehicle`` by name. Every error is a
``ProfileError`` naming the field (``vehicle.mu``, ``payload.offset_m``, ...).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from functools import cached_property
from typing import Any

import numpy as np
import yaml

from dynamics.limits import force_limits, max_acceleration
from dynamics.payload import OperatingLimits, Payload
from dynamics.vehicle import WHEEL_ANGLES_RAD, Vehicle

PROFILE_VERSION = 1
#: Top-level keys of a profile.
PROFILE_KEYS = ("name", "version", "vehicle", "payload", "limits")
#: ``Vehicle`` fields a profile's ``vehicle`` section may set (payload and limits have their own).
VEHICLE_KEYS = tuple(
    f.name for f in fields(Vehicle) if f.name not in ("payload", "operating", "f_safe_n")
) + ("f_safe_n",)
PAYLOAD_KEYS = tuple(f.name for f in fields(Payload))
LIMIT_KEYS = tuple(f.name for f in fields(OperatingLimits)) + ("f_safe_n",)
#: Keys whose null means "none" (unlimited traction, default F_safe, no such limit).
_NULLABLE = frozenset(
    {"mu", "f_safe_n", "payload", "max_speed_mps", "max_accel_mps2", "max_decel_mps2"}
    | {"max_yaw_rate_radps"}
)
#: Longest profile name accepted.
MAX_NAME_CHARS = 120


class ProfileError(ValueError):
    """A vehicle profile that cannot be used; ``field`` names the offending key (dotted)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field


def _section(obj: Any, what: str, accepted: tuple[str, ...]) -> dict[str, Any]:
    if obj is None:
        return {}
    if not isinstance(obj, Mapping):
        raise ProfileError(what, "must be a mapping of keys to values")
    unknown = sorted(str(k) for k in obj if k not in accepted)
    if unknown:
        raise ProfileError(
            f"{what}.{unknown[0]}" if what else unknown[0],
            f"unknown key(s) {unknown}; accepted: {sorted(accepted)}",
        )
    return dict(obj)


def _field_of(message: str, section: str, keys: dict[str, Any]) -> str:
    """The dotted field a validation message is about (the first key it names)."""
    head = message.split(" ", 1)[0].rstrip(":")
    if head.startswith(("payload", "limits")):
        return head
    for key in sorted(keys, key=len, reverse=True):
        if key in message:
            return f"{section}.{key}"
    return section


def _build(cls: type, section: str, kwargs: dict[str, Any]) -> Any:
    for key, value in kwargs.items():
        if value is None and key not in _NULLABLE:
            raise ProfileError(f"{section}.{key}", "must be given a value, not null")
        if isinstance(value, str):
            raise ProfileError(f"{section}.{key}", f"must be a number, got {value!r:.40}")
        if isinstance(value, list):
            kwargs[key] = tuple(value)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ProfileError(_field_of(str(exc), section, kwargs), str(exc)) from None


@dataclass(frozen=True)
class VehicleProfile:
    """A named vehicle with its payload and operating limits (``vehicle`` carries all three).

    Attributes:
        name: a label for reports.
        vehicle: the ``dynamics.Vehicle`` to plan for (payload and limits inside).
        version: the profile format version (1).
    """

    name: str
    vehicle: Vehicle
    version: int = PROFILE_VERSION

    def to_mapping(self) -> dict[str, Any]:
        """The profile as plain data with every value resolved (defaults written out)."""
        v = self.vehicle
        phys = {k: getattr(v, k) for k in VEHICLE_KEYS if k != "f_safe_n"}
        phys["payload_offset_m"] = list(v.payload_offset_m)
        op = v.operating
        out: dict[str, Any] = {
            "name": self.name,
            "version": self.version,
            "vehicle": phys,
            "limits": {
                "max_speed_mps": op.max_speed_mps,
                "max_accel_mps2": op.max_accel_mps2,
                "max_decel_mps2": op.max_decel_mps2,
                "max_yaw_rate_radps": op.max_yaw_rate_radps,
                "traction_fraction": op.traction_fraction,
                "f_safe_n": v.f_safe_n,
            },
        }
        if v.payload is not None:
            p = v.payload
            out["payload"] = {
                "mass_kg": p.mass_kg,
                "offset_m": list(p.offset_m),
                "height_m": p.height_m,
            }
        return out

    @cached_property
    def content_hash(self) -> str:
        """sha256 of the resolved profile's canonical JSON (name included), hex."""
        text = json.dumps(self.to_mapping(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def profile_from_mapping(obj: Any) -> VehicleProfile:
    """Validate a profile given as a mapping (parsed YAML or JSON).

    Raises:
        ProfileError: naming the field: unknown keys (with the accepted ones), non-numbers,
            masses or μ <= 0, a payload that tips the vehicle at rest, F_safe above the static
            wheel load, limits out of range.
    """
    top = _section(obj, "", PROFILE_KEYS)
    name = top.get("name", "vehicle")
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_NAME_CHARS:
        raise ProfileError("name", f"must be a non-empty string of at most {MAX_NAME_CHARS} chars")
    version = top.get("version", PROFILE_VERSION)
    if version != PROFILE_VERSION or isinstance(version, bool):
        raise ProfileError("version", f"only version {PROFILE_VERSION} exists, got {version!r}")
    phys = _section(top.get("vehicle"), "vehicle", VEHICLE_KEYS)
    load = _section(top.get("payload"), "payload", PAYLOAD_KEYS) if top.get("payload") else None
    lims = _section(top.get("limits"), "limits", LIMIT_KEYS)
    if "f_safe_n" in lims:
        if "f_safe_n" in phys:
            raise ProfileError("limits.f_safe_n", "given twice (also vehicle.f_safe_n); keep one")
        phys["f_safe_n"] = lims.pop("f_safe_n")
    if load is not None and "mass_kg" not in load:
        raise ProfileError("payload.mass_kg", "a payload needs its mass in kg")
    payload = _build(Payload, "payload", load) if load is not None else None
    operating = _build(OperatingLimits, "limits", lims)
    if isinstance(phys.get("seed_literal"), int | float) and not isinstance(
        phys.get("seed_literal"), bool
    ):
        raise ProfileError("vehicle.seed_literal", "must be true or false")
    vehicle = _build(Vehicle, "vehicle", {**phys, "payload": payload, "operating": operating})
    low = float(np.min(vehicle.static_wheel_loads_n))
    if vehicle.f_safe > low:
        field = "limits.f_safe_n" if "f_safe_n" in phys else "payload"
        raise ProfileError(
            field,
            f"F_safe {vehicle.f_safe:.1f} N is above the smallest static wheel load {low:.1f} N: "
            "the vehicle would be unsafe standing still",
        )
    return VehicleProfile(name=name, vehicle=vehicle, version=version)


def parse_profile(text: str) -> VehicleProfile:
    """A profile from YAML or JSON text (JSON is YAML)."""
    try:
        obj = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ProfileError("", f"not valid YAML or JSON: {exc}") from None
    return profile_from_mapping(obj)


def load_profile(path: str) -> VehicleProfile:
    """A profile from a YAML or JSON file."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read(1_000_001)
    except OSError as exc:
        raise ProfileError("", f"cannot read vehicle profile {path!r}: {exc.strerror}") from None
    if len(text) > 1_000_000:
        raise ProfileError("", f"vehicle profile {path!r} is over 1 MB")
    return parse_profile(text)


def seed_profile() -> VehicleProfile:
    """The seed vehicle as a profile (no payload, no operating limits)."""
    return VehicleProfile(name="seed", vehicle=Vehicle())


#: Directions (body frame) of the derived accelerations: towards each wheel and each edge.
_DIRECTIONS = {
    "towards A": WHEEL_ANGLES_RAD[0],
    "towards edge AB": WHEEL_ANGLES_RAD[0] + math.pi / 3.0,
    "towards B": WHEEL_ANGLES_RAD[1],
    "towards edge BC": math.pi,
    "towards C": WHEEL_ANGLES_RAD[2],
    "towards edge CA": WHEEL_ANGLES_RAD[2] + math.pi / 3.0,
}


def tip_over_acceleration(vehicle: Vehicle, direction_body_rad: float) -> float:
    """Quasi-static acceleration (m/s²) at which a wheel's floor force reaches zero."""
    bare = replace(vehicle, f_safe_n=0.0)
    lim = force_limits(bare, traction=False, motor=False)
    return max_acceleration(bare, direction_body_rad, lim)


def friction_acceleration(vehicle: Vehicle, direction_body_rad: float) -> float:
    """Quasi-static acceleration (m/s²) at which a wheel reaches its traction limit
    (``traction_fraction`` μ F_z); ``inf`` with unlimited traction."""
    lim = force_limits(vehicle, rollover=False, motor=False)
    if lim.matrix.shape[0] == 0:
        return math.inf
    return max_acceleration(vehicle, direction_body_rad, lim)


def derived_figures(vehicle: Vehicle) -> dict[str, Any]:
    """What a profile implies, for people: geometry, loads and accelerations by direction."""
    com = vehicle.center_of_mass_body
    return {
        "circumradius_m": vehicle.circumradius_m,
        "swept_radius_m": vehicle.swept_radius_m,
        "total_mass_kg": vehicle.total_mass_kg,
        "center_of_mass_m": [float(com[0]), float(com[1]), float(com[2])],
        "static_wheel_loads_n": [float(f) for f in vehicle.static_wheel_loads_n],
        "f_safe_n": vehicle.f_safe,
        "tip_over_accel_mps2": {
            k: tip_over_acceleration(vehicle, a) for k, a in _DIRECTIONS.items()
        },
        "friction_accel_mps2": {
            k: friction_acceleration(vehicle, a) for k, a in _DIRECTIONS.items()
        },
    }
