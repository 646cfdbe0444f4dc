"""Shared test fixtures: where the third-party data in ../shared lives; hypothesis profiles."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI (``CI=true``, as ``.ci/run`` runs) draws the same examples every run, so a red CI is a
# regression of the commit, not the luck of the draw; local runs keep drawing new examples (and
# replay failures from ``.hypothesis``), which is where property tests find new bugs. A failure
# prints the reproduce blob either way.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE")
    or ("ci" if os.environ.get("CI", "").lower() in {"1", "true", "yes"} else "dev")
)

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` relative to the repo root; tests needing it skip when it is absent."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present beside the repository")
    return SHARED
