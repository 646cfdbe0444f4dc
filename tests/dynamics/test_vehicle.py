"""Vehicle parameters: the DESIGN §5 keyword spellings and the payload-offset inertia products."""

from __future__ import annotations

from dataclasses import replace

import pytest

from dynamics import Vehicle


def test_design_keywords_build_the_same_vehicle() -> None:
    by_design = Vehicle(payload_offset=(0.1, -0.05), f_safe=120.0, mu=0.5, seed_literal=False)
    by_field = Vehicle(payload_offset_m=(0.1, -0.05), f_safe_n=120.0, mu=0.5)
    assert by_design == by_field
    assert by_design.payload_offset == (0.1, -0.05)
    assert by_design.f_safe == 120.0
    assert replace(by_design, mu=0.8).f_safe == 120.0


def test_both_spellings_at_once_is_refused() -> None:
    with pytest.raises(TypeError, match="either"):
        Vehicle(f_safe=1.0, f_safe_n=2.0)


@pytest.mark.parametrize("offset", [(0.1, 0.0), (0.0, 0.2), (-0.15, 0.1)])
def test_payload_offset_inertia_products_match_the_two_body_closed_form(offset) -> None:
    # Wheels (3M) on the floor, body (5M) at height hD shifted by d: about the common mass centre
    # Θ_i3 = −(m_body · m_wheels / m) · d_i · hD, independent of the wheel layout.
    v = Vehicle(payload_offset=offset)
    m_w, m_b, hd = 3 * v.wheel_mass_kg, v.body_mass_kg, v.body_height_m
    reduced = m_b * m_w / (m_b + m_w)
    assert v.inertia_body[0, 2] == pytest.approx(-reduced * offset[0] * hd, abs=1e-12)
    assert v.inertia_body[1, 2] == pytest.approx(-reduced * offset[1] * hd, abs=1e-12)


def test_offset_outside_the_support_is_refused() -> None:
    with pytest.raises(ValueError, match="support triangle"):
        Vehicle(payload_offset=(0.6, 0.0))
