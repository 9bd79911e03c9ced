"""Shared test fixtures: where the project's shared data lies."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"../shared is not beside the checkout ({SHARED}); CI lays it there")
    return SHARED
