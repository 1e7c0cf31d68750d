"""Shared fixtures of the service tests: the demo route and the default 40 t truck."""

from __future__ import annotations

import pytest

from replay.truck.params import TruckParams
from replay.truck.scenarios import demo_route


@pytest.fixture(scope="module")
def road():
    return demo_route()


@pytest.fixture(scope="module")
def params():
    return TruckParams.default(40_000.0)
