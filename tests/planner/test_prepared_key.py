"""The one prepared-map key: what prepare_map depends on, and nothing else."""

from __future__ import annotations

from dataclasses import replace

from dynamics import Vehicle
from planner.maps import LocalisationSettings, load_example, map_content_hash, map_to_json
from planner.prepared_key import cache_token, prepared_key


def test_the_key_follows_map_vehicle_and_settings() -> None:
    h = map_content_hash(load_example())
    base = prepared_key(h)
    assert base == prepared_key(h, Vehicle(), LocalisationSettings())  # None = the defaults
    assert prepared_key("0" * 64) != base
    assert prepared_key(h, replace(Vehicle(), f_safe_n=Vehicle().f_safe + 1.0)) != base
    assert prepared_key(h, None, LocalisationSettings(grid_resolution_m=0.25)) != base


def test_cli_and_service_key_a_map_alike() -> None:
    from api.preparation import stored_key
    from api.store import MapRow

    m = replace(load_example(), localisation=LocalisationSettings(required_precision_m=0.3))
    row = MapRow(id="x", name=m.name, content_hash=map_content_hash(m), map_json=map_to_json(m))
    # The CLI keys with the map's own settings (or the defaults); the service from its row.
    assert stored_key(row) == prepared_key(map_content_hash(m), Vehicle(), m.localisation)


def test_a_qualified_graph_has_its_own_token() -> None:
    assert cache_token("k", None) == "k"
    assert cache_token("k", "2-b1") == "k:q2-b1" != cache_token("k", "2-b2")
