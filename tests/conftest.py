"""Shared fixtures: the real data in ../shared/data, skipped with a reason where absent."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def shared_file(*parts: str) -> Path:
    """Path to a file under ../shared/data; skips the calling test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {path} (the project's shared real-data folder, absent on this machine)")
    return path


@pytest.fixture
def dem_dir() -> Path:
    return shared_file("dem")


@pytest.fixture
def missions_dir() -> Path:
    return shared_file("missions")
