"""The one key of a prepared map: what ``prepare_map`` depends on, hashed.

A prepared map (territory + weighted skeleton) is a function of the map's content, the vehicle
footprint and limits, and the localisation settings. The CLI's disk cache, the service's workers
and its store all key their copies with ``prepared_key``, so a change to any of the three (or
to the defaults a map without its own localisation falls back on) is a different key, never a
stale hit. ``cache_token`` extends a key with the identity of a graph qualification.
"""

from __future__ import annotations

import hashlib
from typing import Any


def prepared_key(map_hash: str, vehicle: Any = None, settings: Any = None) -> str:
    """SHA-256 (hex) of map content hash + vehicle + localisation settings.

    Args:
        map_hash: ``planner.maps.map_content_hash`` of the map.
        vehicle: the ``dynamics.Vehicle``; ``None`` = the seed vehicle ``Vehicle()``.
        settings: the ``LocalisationSettings`` in force; ``None`` = the defaults (what
            ``prepare_map`` uses for a map without its own).
    """
    from dynamics import Vehicle
    from planner.maps import LocalisationSettings

    vehicle = Vehicle() if vehicle is None else vehicle
    settings = LocalisationSettings() if settings is None else settings
    text = f"{map_hash}|{vehicle!r}|{settings!r}"
    return hashlib.sha256(text.encode()).hexdigest()


def cache_token(key: str, qualification: str | None) -> str:
    """The key of one version of a prepared payload: ``key`` until its graph is qualified, then
    ``key:q<qualification>``, so workers holding the quasi-static graph (or another
    qualification's) do not serve it for this one. ``qualification`` must name one
    qualification for good (``api.store.cache_token``: its version and batch id), not a
    counter that could start again."""
    return key if qualification is None else f"{key}:q{qualification}"
