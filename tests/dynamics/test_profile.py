"""Vehicle profiles: payload closed forms, validation naming the field, and monotone physics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics import Vehicle, inverse_dynamics
from dynamics.limits import force_limits
from dynamics.payload import OperatingLimits, Payload
from dynamics.profile import (
    ProfileError,
    derived_figures,
    friction_acceleration,
    parse_profile,
    profile_from_mapping,
    tip_over_acceleration,
)

G = 9.81

SMALL = """
name: small-agv
vehicle: {side_m: 0.6, body_mass_kg: 40, wheel_mass_kg: 5, body_height_m: 0.25}
payload: {mass_kg: 20, offset_m: [0.05, 0.0], height_m: 0.5}
limits: {max_speed_mps: 1.5, max_accel_mps2: 1.0, max_decel_mps2: 1.5,
         max_yaw_rate_radps: 1.0, traction_fraction: 0.8}
"""


def _ray_to_triangle_edge(c: np.ndarray, d: np.ndarray, corners: np.ndarray) -> float:
    """Distance from c along unit d to the boundary of the triangle (by hand: ray vs 3 edges)."""
    best = math.inf
    for i in range(3):
        p, q = corners[i], corners[(i + 1) % 3]
        e = q - p
        # c + t d = p + w e  →  [d, −e] [t, w]ᵀ = p − c
        mat = np.column_stack([d, -e])
        if abs(np.linalg.det(mat)) < 1e-12:
            continue
        t, w = np.linalg.solve(mat, p - c)
        if t > 0 and -1e-12 <= w <= 1 + 1e-12:
            best = min(best, t)
    return best


@settings(max_examples=40, deadline=None)
@given(
    mass=st.floats(1.0, 150.0),
    r=st.floats(0.0, 0.25),
    phi=st.floats(0.0, 2 * math.pi),
    height=st.floats(0.0, 1.5),
    direction=st.floats(0.0, 2 * math.pi),
)
def test_tip_over_acceleration_is_g_r_over_h(mass, r, phi, height, direction) -> None:
    load = Payload(mass_kg=mass, offset_m=(r * math.cos(phi), r * math.sin(phi)), height_m=height)
    v = Vehicle(payload=load)
    # Combined mass centre by hand: wheels at the vertices on the floor, body at (0, 0, hD).
    m = 3 * v.wheel_mass_kg + v.body_mass_kg + mass
    c = np.array(load.offset_m) * mass / m
    h = (v.body_mass_kg * v.body_height_m + mass * height) / m
    corners = v.wheel_positions_body
    # Accelerating along u, the floor's resultant leaves c towards −u: it tips on that edge.
    u = np.array([math.cos(direction), math.sin(direction)])
    expected = G * _ray_to_triangle_edge(c, -u, corners) / h
    assert tip_over_acceleration(v, direction) == pytest.approx(expected, rel=1e-9)


def test_seed_tip_over_figures_of_design() -> None:
    v = Vehicle()
    assert tip_over_acceleration(v, 0.0) == pytest.approx(18.12, abs=0.01)
    assert tip_over_acceleration(v, math.pi) == pytest.approx(36.25, abs=0.01)


@pytest.mark.parametrize(("mass", "dx", "dy", "height"), [(60, 0.2, 0, 1.0), (40, -0.1, 0.15, 0.3)])
def test_static_loads_with_an_offset_payload_balance_by_hand(mass, dx, dy, height) -> None:
    v = Vehicle(payload=Payload(mass_kg=mass, offset_m=(dx, dy), height_m=height))
    m = 240.0 + mass
    R = 2.0 / math.sqrt(3.0)
    xc, yc = mass * dx / m, mass * dy / m
    # Wheels A (R, 0), B (−R/2, R√3/2), C (−R/2, −R√3/2). Moments about the x and y axes:
    # F_B − F_C = m g yc / (R √3/2) / ... solved by hand:
    fb_minus_fc = m * G * yc / (R * math.sqrt(3.0) / 2.0)
    fa = (m * G + 2.0 * m * G * xc / R) / 3.0
    fb = (m * G - fa + fb_minus_fc) / 2.0
    fc = (m * G - fa - fb_minus_fc) / 2.0
    expected = np.array([fa, fb, fc])
    np.testing.assert_allclose(v.static_wheel_loads_n, expected, rtol=1e-12)
    # Eq. (1) at rest with the payload agrees: the model sees the payload.
    w = inverse_dynamics(v, 0.0, 0.0, np.zeros(3))
    np.testing.assert_allclose(w.vertical, expected, rtol=1e-9)


def test_centred_payload_follows_the_symmetric_closed_form() -> None:
    load = Payload(mass_kg=80.0, offset_m=(0.0, 0.0), height_m=0.9)
    v = Vehicle(payload=load)
    m = 320.0
    h = (150 * 0.5 + 80 * 0.9) / m
    R = v.circumradius_m
    acc = np.array([5.0, 0.0])
    w = inverse_dynamics(v, 0.0, 0.0, np.array([*acc, 0.0]))
    e = v.wheel_directions_body
    expected = m / 3 * (G - 2 * h / R * (e @ acc))
    np.testing.assert_allclose(w.vertical, expected, rtol=1e-9)
    # On the axis the payload leaves Θ33 as it was; Θ11 about the new mass centre by hand.
    assert v.inertia_body[2, 2] == pytest.approx(Vehicle().inertia_body[2, 2], rel=1e-12)
    wheel_y2 = 30.0 * 2 * (R * math.sqrt(3) / 2) ** 2
    theta11 = wheel_y2 + 90.0 * h**2 + 150.0 * (0.5 - h) ** 2 + 80.0 * (0.9 - h) ** 2
    assert v.inertia_body[0, 0] == pytest.approx(theta11, rel=1e-12)


def test_payload_moves_the_limits_as_physics_says() -> None:
    bare = Vehicle()
    high = Vehicle(payload=Payload(mass_kg=100.0, height_m=1.5))
    assert tip_over_acceleration(high, 0.0) < tip_over_acceleration(bare, 0.0)
    # At the bare mass-centre height h stays 0.3125 m, so only r moves.
    forward = Vehicle(payload=Payload(mass_kg=100.0, offset_m=(0.3, 0.0), height_m=0.3125))
    # The load towards A: accelerating towards A tips later, away from A sooner.
    assert tip_over_acceleration(forward, 0.0) > tip_over_acceleration(bare, 0.0)
    assert tip_over_acceleration(forward, math.pi) < tip_over_acceleration(bare, math.pi)


def test_traction_fraction_scales_the_traction_rows_only() -> None:
    v = Vehicle(operating=OperatingLimits(traction_fraction=0.5))
    lim = force_limits(v)
    row = lim.names.index("traction+:A")
    assert lim.matrix[row, 3] == pytest.approx(-0.8 * 0.5)
    assert force_limits(v, traction_fraction=1.0).matrix[row, 3] == pytest.approx(-0.8)
    assert friction_acceleration(v, 0.0) < friction_acceleration(Vehicle(), 0.0)
    assert tip_over_acceleration(v, 0.0) == tip_over_acceleration(Vehicle(), 0.0)


def test_the_issue_profile_loads_and_hashes_its_content() -> None:
    p = parse_profile(SMALL)
    assert p.name == "small-agv"
    v = p.vehicle
    assert v.side_m == 0.6 and v.payload == Payload(20.0, (0.05, 0.0), 0.5)
    assert v.operating.traction_fraction == 0.8 and v.operating.max_speed_mps == 1.5
    assert v.total_mass_kg == pytest.approx(75.0)
    again = profile_from_mapping(p.to_mapping())
    assert again == p and again.content_hash == p.content_hash
    other = parse_profile(SMALL.replace("mass_kg: 20", "mass_kg: 21"))
    assert other.content_hash != p.content_hash
    figures = derived_figures(v)
    assert sum(figures["static_wheel_loads_n"]) == pytest.approx(75.0 * G)
    assert figures["circumradius_m"] == pytest.approx(0.6 / math.sqrt(3))


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("vehicle: {side: 1}", "vehicle.side", "accepted"),
        ("colour: red", "colour", "accepted"),
        ("payload: {mass_kg: 1, colour: 2}", "payload.colour", "accepted"),
        ("vehicle: {body_mass_kg: 0}", "vehicle.body_mass_kg", "positive"),
        ("vehicle: {wheel_mass_kg: -3}", "vehicle.wheel_mass_kg", "positive"),
        ("vehicle: {mu: 0}", "vehicle.mu", "positive"),
        ("vehicle: {mu: -0.2}", "vehicle.mu", "positive"),
        ("payload: {mass_kg: 0}", "payload.mass_kg", "> 0"),
        ("payload: {height_m: 1}", "payload.mass_kg", "mass"),
        ("payload: {mass_kg: 2000, offset_m: [0.7, 0], height_m: 1}", "payload", "tip"),
        ("limits: {f_safe_n: 900}", "limits.f_safe_n", "static wheel load"),
        ("limits: {traction_fraction: 0}", "limits.traction_fraction", "(0, 1]"),
        ("limits: {max_speed_mps: -1}", "limits.max_speed_mps", "> 0"),
        ("limits: {max_speed_mps: .nan}", "limits.max_speed_mps", "finite"),
        ("vehicle: {side_m: fast}", "vehicle.side_m", "number"),
        ("version: 2", "version", "version 1"),
        ("[1, 2]", "", "mapping"),
    ],
)
def test_bad_profiles_name_the_field(text, field, words) -> None:
    with pytest.raises(ProfileError) as info:
        parse_profile(text)
    assert info.value.field == field
    assert words in str(info.value)


_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-10, 1000),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
)
_KEYS = st.sampled_from(
    ["name", "version", "vehicle", "payload", "limits", "side_m", "mass_kg", "offset_m",
     "height_m", "mu", "f_safe_n", "traction_fraction", "max_speed_mps", "body_mass_kg", "x"]
)  # fmt: skip
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_KEYS, inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(obj=st.dictionaries(_KEYS, _VALUES, max_size=5))
def test_any_mapping_is_a_profile_or_a_profile_error(obj) -> None:
    try:
        profile = profile_from_mapping(obj)
    except ProfileError as exc:
        assert str(exc)
        return
    # A profile that loads is physical and survives its own round trip.
    v = profile.vehicle
    assert np.all(v.static_wheel_loads_n >= v.f_safe)
    assert profile_from_mapping(profile.to_mapping()) == profile


_LEAVES = [
    ("vehicle", "side_m"), ("vehicle", "body_mass_kg"), ("vehicle", "wheel_mass_kg"),
    ("vehicle", "body_height_m"), ("payload", "mass_kg"), ("payload", "offset_m"),
    ("payload", "height_m"), ("limits", "max_speed_mps"), ("limits", "traction_fraction"),
    ("limits", "max_yaw_rate_radps"),
]  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(leaf=st.sampled_from(_LEAVES), value=_VALUES)
def test_one_bad_field_is_named(leaf, value) -> None:
    import yaml

    obj = yaml.safe_load(SMALL)
    obj[leaf[0]][leaf[1]] = value
    try:
        profile_from_mapping(obj)
    except ProfileError as exc:
        # The error names the field that was changed, or the physics it broke.
        assert exc.field in (f"{leaf[0]}.{leaf[1]}", leaf[0], "limits.f_safe_n"), (exc.field, leaf)
