"""Property-based tests over the whole OpenAPI schema (schemathesis): no 5xx, responses conform.

Bounded to a few examples per operation so the module runs in well under a minute; a stored map
makes the map-scoped operations reachable with a real id some of the time.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import hypothesis
import pytest
import schemathesis
from fastapi.testclient import TestClient
from schemathesis.specs.openapi.checks import positive_data_acceptance

from api.app import create_app
from api.settings import Settings
from tests.api.conftest import square_map


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    data_dir: Path = tmp_path_factory.mktemp("schemathesis")
    app = create_app(Settings(data_dir=data_dir, workers=0, plan_deadline_s=20.0))
    # Entering the client runs the lifespan (store, pools); schemathesis then calls the same app.
    with TestClient(app) as client:
        r = client.post("/v1/maps", json=square_map())
        assert r.status_code == 201
        app.state.schemathesis_map_id = r.json()["id"]
        yield schemathesis.openapi.from_asgi("/openapi.json", app)


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@hypothesis.settings(
    max_examples=8,
    deadline=None,
    suppress_health_check=list(hypothesis.HealthCheck),
    phases=[hypothesis.Phase.explicit, hypothesis.Phase.generate],
)
def test_api_conforms(case) -> None:
    # Reads and plans on the stored map reach the planner (random ids only reach the 404 path,
    # which other tests cover); deletes keep their random id so the map survives the module.
    if "map_id" in (case.path_parameters or {}) and case.method.upper() != "DELETE":
        case.path_parameters["map_id"] = case.operation.schema.app.state.schemathesis_map_id
    response = case.call()
    assert response.status_code < 500, (case.method, case.path, response.text[:500])
    # Semantic refusals of schema-valid input (a start outside the territory, an export version
    # switched off) are correct 4xx answers, so "positive data acceptance" is not checked.
    case.validate_response(response, excluded_checks=[positive_data_acceptance])
