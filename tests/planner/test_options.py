"""PlanOptions: what each option accepts, declared once on its field and checked by the core
(``planner.constraints``; the HTTP boundary's reader is tested in tests/api/test_options_schema.py).

The expected ranges below are the documented contract (DESIGN §2–§4, docs/operations.md), written
here independently of the annotations they test.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated

import pytest
from annotated_types import Interval
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.constraints import check_fields, json_fields
from planner.pipeline import SCENARIO_SETS, PlanOptions, ScenarioSetName
from planner.verify.verdict import Scenario

#: Every numeric option: (lowest, whether the lowest itself is allowed, highest or None).
NUMERIC_RANGES = {
    "max_speed_mps": (0.0, False, None),
    "burden_wheel": (0, True, 2),
    "model_mass_scale": (0.2, True, 5.0),
    "k": (1, True, 50),
    "f_safe_n": (0.0, True, None),
    "mu": (0.0, False, None),
    "clearance_weight": (0.0, True, 1e6),
    "slip_tolerance_s": (0.0, True, 60.0),
    "spline_margin_m": (0.0, True, 10.0),
    "ds_m": (0.01, True, None),
    "heading_ds_m": (0.05, True, None),
    "sample_dt_s": (1e-3, True, 0.1),
    "sample_ds_m": (1e-3, True, 0.1),
    "time_budget_s": (0.0, False, None),
}
INTEGER_OPTIONS = {"burden_wheel", "k"}
CHOICES = {
    "controller": {"pid", "rfpt5", "rfpt6", "feedforward"},
    "preset": {"tuned", "seed"},
    "heading": {"auto", "tangent", "fixed"},
    "tightening": {"local", "uniform"},
    "geometry": {"time", "clearance"},
}
FLAGS = {"burden", "traction_limit", "exhaustive"}


def test_every_json_option_is_covered_by_this_contract() -> None:
    covered = set(NUMERIC_RANGES) | set(CHOICES) | FLAGS | {"robust"}
    assert set(json_fields(PlanOptions)) == covered
    assert {f.name for f in dataclasses.fields(PlanOptions)} - covered == {"vehicle", "deadline"}


def test_scenario_set_names_are_the_sets() -> None:
    assert set(ScenarioSetName.__args__) == set(SCENARIO_SETS)


def _out_of_range(name: str) -> st.SearchStrategy:
    lo, lo_ok, hi = NUMERIC_RANGES[name]
    if name in INTEGER_OPTIONS:
        below = st.integers(max_value=lo - 1, min_value=-(10**6))
        above = st.integers(min_value=hi + 1, max_value=10**9)
        return st.one_of(below, above)
    below = st.floats(max_value=lo, exclude_max=lo_ok, allow_nan=False, min_value=-1e300)
    if hi is None:
        return below
    return st.one_of(below, st.floats(min_value=hi, exclude_min=True, max_value=1e300))


def _in_range(name: str) -> st.SearchStrategy:
    lo, lo_ok, hi = NUMERIC_RANGES[name]
    if name in INTEGER_OPTIONS:
        return st.integers(min_value=lo, max_value=hi)
    top = 1e6 if hi is None else hi
    return st.floats(min_value=lo, max_value=top, exclude_min=not lo_ok)


@pytest.mark.parametrize("name", sorted(NUMERIC_RANGES))
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_numeric_options_out_of_range_are_refused_naming_the_field(name: str, data) -> None:
    value = data.draw(_out_of_range(name))
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        PlanOptions(**{name: value})


@pytest.mark.parametrize("name", sorted(NUMERIC_RANGES))
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_numeric_options_in_range_are_accepted(name: str, data) -> None:
    value = data.draw(_in_range(name))
    assert getattr(PlanOptions(**{name: value}), name) == value


@pytest.mark.parametrize("name", sorted(NUMERIC_RANGES))
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, True, False, "1", [1], 2**60])
def test_numeric_options_refuse_non_numbers(name: str, value) -> None:
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        PlanOptions(**{name: value})


@pytest.mark.parametrize("name", sorted(INTEGER_OPTIONS))
def test_integer_options_refuse_floats(name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name} must be an integer"):
        PlanOptions(**{name: 1.0})


@pytest.mark.parametrize("name", sorted(CHOICES))
def test_choices_are_exactly_the_documented_ones(name: str) -> None:
    for choice in CHOICES[name]:
        assert getattr(PlanOptions(**{name: choice}), name) == choice
    with pytest.raises(ValueError, match=rf"^{name} must be one of") as exc:
        PlanOptions(**{name: "nonsense"})
    assert all(repr(c) in str(exc.value) for c in CHOICES[name])


@pytest.mark.parametrize("name", sorted(FLAGS))
@pytest.mark.parametrize("value", [0, 1, "no", "true", None])
def test_flags_take_only_booleans(name: str, value) -> None:
    with pytest.raises(ValueError, match=rf"^{name} must be true or false"):
        PlanOptions(**{name: value})


def test_robust_accepts_a_set_name_or_scenarios_and_stores_scenarios() -> None:
    assert PlanOptions(robust="standard").scenarios() == SCENARIO_SETS["standard"]
    given_ = [{"name": "a", "burden_wheel": 2}, Scenario("b", False)]
    opts = PlanOptions(robust=given_)
    assert opts.robust == (Scenario("a", True, 2), Scenario("b", False))
    assert given_[0] == {"name": "a", "burden_wheel": 2}  # the caller's list is not touched


@pytest.mark.parametrize(
    ("robust", "match"),
    [
        ("nonsense", r"^robust must be one of 'burden-wheels'"),
        ([], r"^robust must be at least 1 and at most 16 items long, got 0"),
        ([{"name": "x", "warp": 1}], r"^robust\[0\] must be a Scenario \(unknown field\(s\) warp"),
        (
            [{"burden_wheel": 7}],
            r"^robust\[0\]\.burden_wheel must be at least 0 and at most 2, got 7",
        ),
        ([{"name": "x"}, {"burden": "yes"}], r"^robust\[1\]\.burden must be true or false"),
        (42, r"^robust must be"),
    ],
)
def test_robust_errors_name_the_item_and_its_field(robust, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PlanOptions(robust=robust)


SCENARIO_FIELDS = ("burden_wheel", "model_mass_scale")


@pytest.mark.parametrize("name", SCENARIO_FIELDS)
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_scenario_fields_have_the_ranges_of_the_nominal_options(name: str, data) -> None:
    # The same contract as the options that give the nominal scenario, checked by Scenario itself.
    value = data.draw(_out_of_range(name))
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        Scenario(**{name: value})
    ok = data.draw(_in_range(name))
    assert getattr(Scenario(**{name: ok}), name) == ok


@pytest.mark.parametrize(
    ("name", "value"),
    [("burden_wheel", True), ("burden_wheel", 1.0), ("model_mass_scale", math.nan), ("burden", 1)],
)
def test_scenario_refuses_wrong_types_naming_the_field(name: str, value) -> None:
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        Scenario(**{name: value})


def test_python_only_fields_are_checked_and_not_json() -> None:
    with pytest.raises(ValueError, match=r"^vehicle must be a Vehicle, a VehicleProfile or null"):
        PlanOptions(vehicle={"mass": 1})
    with pytest.raises(ValueError, match=r"^deadline must be a callable or null"):
        PlanOptions(deadline=1)
    for name in ("vehicle", "deadline", "warp"):
        unknown = rf"^unknown plan option\(s\) {name}; accepted: burden"
        with pytest.raises(ValueError, match=unknown):
            PlanOptions.from_mapping({name: None})
    assert PlanOptions.from_mapping({"k": 2, "robust": [{"name": "x"}]}).k == 2


def test_replace_revalidates() -> None:
    with pytest.raises(ValueError, match="^k must be"):
        dataclasses.replace(PlanOptions(), k=0)


def test_check_fields_reads_any_annotated_dataclass() -> None:
    @dataclasses.dataclass(frozen=True)
    class Box:
        side_m: Annotated[float, Interval(gt=0, lt=3)] | None = None
        count: int = 1

        def __post_init__(self) -> None:
            check_fields(self)

    assert Box(2.5).side_m == 2.5
    with pytest.raises(ValueError, match=r"^side_m must be greater than 0 and less than 3, got 3"):
        Box(3)
    with pytest.raises(ValueError, match=r"^count must be an integer, got True"):
        Box(count=True)
