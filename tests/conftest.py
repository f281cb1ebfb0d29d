"""Shared test fixtures: the protocol vectors shipped with the tests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def protocol_vectors() -> dict:
    return json.loads((DATA / "protocol_vectors.json").read_text())
