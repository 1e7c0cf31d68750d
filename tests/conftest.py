"""Shared test fixtures: where the reference data lives, and a clear skip when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (ROOT / ".." / "shared" / "data").resolve()
J1939_LOGS = SHARED_DATA / "j1939-logs"
VECTO_DIR = SHARED_DATA / "vecto"


def shared_path(*parts: str) -> Path:
    """Path under ../shared/data, or skip the test with the reason it is missing."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"reference data not present: {path} (a fresh clone has no ../shared)")
    return path


@pytest.fixture
def normal_log() -> Path:
    return shared_path("j1939-logs", "normal.log")


@pytest.fixture
def vecto_dir() -> Path:
    return shared_path("vecto")
