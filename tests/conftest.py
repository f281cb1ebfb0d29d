"""Shared test fixtures: the protocol vectors shipped with the tests."""

from __future__ import annotations

import pytest

import helpers


@pytest.fixture(scope="session")
def protocol_vectors() -> dict:
    return helpers.protocol_vectors()
