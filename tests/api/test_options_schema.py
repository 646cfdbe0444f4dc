"""Plan options at the HTTP boundary: the request model generated from ``PlanOptions`` documents
every option in OpenAPI (type, range, choices, description), refuses what the core refuses with a
422 naming the option, and accepts what the core accepts.

The expected ranges are the contract table of tests/planner/test_options.py (written apart from
the annotations).
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from api.schemas import PlanOptionsIn, set_options
from planner.constraints import json_fields
from planner.pipeline import SCENARIO_SETS, PlanOptions
from tests.api.conftest import make_client, square_map
from tests.api.test_hardening import assert_clean_problem
from tests.planner.test_options import (
    CHOICES,
    FLAGS,
    INTEGER_OPTIONS,
    NUMERIC_RANGES,
    _in_range,
    _out_of_range,
)

HTTP = settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
QUERY = {"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}}


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with make_client(tmp_path_factory.mktemp("options")) as c:
        yield c, c.post("/v1/maps", json=square_map()).json()["id"]


@pytest.fixture(scope="module")
def openapi(api) -> dict:
    return api[0].get("/openapi.json").json()


def _options_schema(openapi: dict) -> dict:
    return openapi["components"]["schemas"]["PlanOptions"]


def _variants(prop: dict) -> list[dict]:
    """The non-null alternatives of a property (``X | None`` is an ``anyOf`` with null)."""
    alts = prop.get("anyOf", [prop])
    return [a for a in alts if a.get("type") != "null"]


@pytest.mark.parametrize("route", ["PlanRequest", "BatchRequest"])
def test_request_options_are_the_plan_options_model(openapi: dict, route: str) -> None:
    prop = openapi["components"]["schemas"][route]["properties"]["options"]
    assert prop["$ref"] == "#/components/schemas/PlanOptions"


def test_openapi_documents_every_option_with_a_description(openapi: dict) -> None:
    schema = _options_schema(openapi)
    assert schema["additionalProperties"] is False
    assert set(schema["properties"]) == set(json_fields(PlanOptions))
    for name, prop in schema["properties"].items():
        assert len(prop.get("description", "")) > 10, name
        default = getattr(PlanOptions(), name)
        # FastAPI leaves out a null default; every other default is stated.
        assert prop.get("default") == default or (default is None and "default" not in prop), name


@pytest.mark.parametrize("name", sorted(NUMERIC_RANGES))
def test_openapi_states_each_numeric_range(openapi: dict, name: str) -> None:
    lo, lo_ok, hi = NUMERIC_RANGES[name]
    (prop,) = _variants(_options_schema(openapi)["properties"][name])
    assert prop["type"] == ("integer" if name in INTEGER_OPTIONS else "number")
    assert prop["minimum" if lo_ok else "exclusiveMinimum"] == lo
    assert ("exclusiveMinimum" if lo_ok else "minimum") not in prop
    assert prop.get("maximum") == hi and "exclusiveMaximum" not in prop


@pytest.mark.parametrize("name", sorted(CHOICES))
def test_openapi_lists_each_choice(openapi: dict, name: str) -> None:
    prop = _options_schema(openapi)["properties"][name]
    assert set(prop["enum"]) == CHOICES[name]


def test_openapi_states_flags_and_robust(openapi: dict) -> None:
    props = _options_schema(openapi)["properties"]
    assert all(props[name]["type"] == "boolean" for name in FLAGS)
    names, scenarios = _variants(props["robust"])
    assert set(names["enum"]) == set(SCENARIO_SETS)
    assert (scenarios["type"], scenarios["minItems"], scenarios["maxItems"]) == ("array", 1, 16)
    scenario = openapi["components"]["schemas"]["Scenario"]
    assert set(scenario["properties"]) == {"name", "burden", "burden_wheel", "model_mass_scale"}
    for name in ("burden_wheel", "model_mass_scale"):  # the nominal options' documented ranges
        lo, _, hi = NUMERIC_RANGES[name]
        prop = scenario["properties"][name]
        assert (prop["minimum"], prop["maximum"]) == (lo, hi), name


@pytest.mark.parametrize("name", sorted(NUMERIC_RANGES))
@HTTP
@given(data=st.data())
def test_out_of_range_options_are_422_naming_the_option(api, name: str, data) -> None:
    c, hall = api
    value = data.draw(_out_of_range(name))
    for path, body in (
        (f"/v1/maps/{hall}/plans", {**QUERY, "options": {name: value}}),
        ("/v1/batches", {"maps": [hall], "queries": [QUERY], "options": {name: value}}),
    ):
        problem = assert_clean_problem(c.post(path, json=body), 422)
        assert problem["type"].endswith("/invalid-options")
        assert problem["detail"].startswith(f"{name}: ")
        assert problem["errors"][0]["loc"][:3] == ["body", "options", name]


@pytest.mark.parametrize("name", sorted(NUMERIC_RANGES))
@HTTP
@given(data=st.data())
def test_in_range_options_are_accepted(api, name: str, data) -> None:
    c, _ = api
    value = data.draw(_in_range(name))
    # A batch over a map that does not exist: the options pass validation, then the map is the
    # 404 (nothing is planned).
    body = {"maps": ["0" * 32], "queries": [QUERY], "options": {name: value}}
    assert assert_clean_problem(c.post("/v1/batches", json=body), 404)["detail"]
    assert PlanOptionsIn.model_validate({name: value}).model_dump()[name] == value


@pytest.mark.parametrize(
    ("options", "starts"),
    [
        ({"warp": 9}, "unknown plan option(s) warp; accepted: burden, burden_wheel"),
        ({"vehicle": {"mass": 1}}, "unknown plan option(s) vehicle"),
        ({"k": 2.0}, "k: "),
        ({"robust": [{"name": "x", "warp": 1}]}, "robust: "),
        ({"controller": "mpc"}, "controller: Input should be 'pid', 'rfpt5', 'rfpt6' or"),
    ],
)
def test_other_refused_options_name_what_is_wrong(api, options: dict, starts: str) -> None:
    c, hall = api
    r = c.post(f"/v1/maps/{hall}/plans", json={**QUERY, "options": options})
    problem = assert_clean_problem(r, 422)
    assert problem["type"].endswith("/invalid-options") and problem["detail"].startswith(starts)


def test_a_bad_robust_item_is_named_by_its_index_and_field(api) -> None:
    c, hall = api
    options = {"robust": [{"name": "x", "warp": 1}]}
    r = c.post(f"/v1/maps/{hall}/plans", json={**QUERY, "options": options})
    detail = assert_clean_problem(r, 422)["detail"]
    assert "robust.0.warp: " in detail
    assert "literal[" not in detail and "tuple[" not in detail  # pydantic's labels, not ours


@pytest.mark.parametrize("token", [b"NaN", b"Infinity", b"-Infinity"])
@pytest.mark.parametrize("name", ["f_safe_n", "time_budget_s", "clearance_weight"])
def test_non_finite_option_tokens_are_422(api, token: bytes, name: str) -> None:
    c, hall = api
    body = b'{"start": {"x": 3, "y": 3}, "goal": {"x": 17, "y": 17}, "options": {"%s": %s}}' % (
        name.encode(),
        token,
    )
    r = c.post(f"/v1/maps/{hall}/plans", content=body, headers={"content-type": "application/json"})
    assert assert_clean_problem(r, 422)["detail"].startswith(f"{name}: ")


JSONISH = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.integers(min_value=-(10**30), max_value=10**30),  # beyond 2**53: neither takes them
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.sampled_from(sorted(set().union(*CHOICES.values()) | set(SCENARIO_SETS))),
    st.text(max_size=5),
    st.lists(
        st.fixed_dictionaries(
            {"name": st.text(max_size=3)},
            optional={"burden_wheel": st.integers(-1, 3), "model_mass_scale": st.floats(0, 6)},
        ),
        max_size=3,
    ),
)


def _core_accepts(options: dict) -> bool:
    try:
        PlanOptions.from_mapping(options)
    except ValueError:
        return False
    return True


@pytest.mark.parametrize("name", sorted(json_fields(PlanOptions)))
@settings(max_examples=40, deadline=None)
@given(value=JSONISH)
def test_the_request_model_and_the_core_accept_the_same_values(name: str, value) -> None:
    try:
        model = PlanOptionsIn.model_validate({name: value})
    except ValidationError as exc:
        assert not _core_accepts({name: value})
        assert all(e["loc"][0] == name for e in exc.errors())
        return
    assert _core_accepts({name: value})
    # What the boundary passes on is what the client sent, and the core reads it the same.
    assert PlanOptions.from_mapping(set_options(model)) == PlanOptions.from_mapping({name: value})


def test_defaults_are_the_cores() -> None:
    model = PlanOptionsIn()
    assert set_options(model) == {}
    for name in json_fields(PlanOptions):
        default = getattr(PlanOptions(), name)
        got = getattr(model, name)
        assert got == default, name


@pytest.mark.parametrize("name", sorted(set(NUMERIC_RANGES) - INTEGER_OPTIONS))
@pytest.mark.parametrize("value", [2**53 + 1, 10**20, -(10**300)])
def test_integers_beyond_float64_are_422_not_rounded(api, name: str, value: int) -> None:
    # pydantic alone would take 10**20 as 1e20 (f_safe_n=1e20 planned "no_safe_speed").
    c, hall = api
    r = c.post(f"/v1/maps/{hall}/plans", json={**QUERY, "options": {name: value}})
    assert assert_clean_problem(r, 422)["detail"].startswith(f"{name}: ")
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        PlanOptions(**{name: value})
