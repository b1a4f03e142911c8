"""Shared fixtures for the usd_export tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

import tm_core
from usd_export.network import GSLobe
from usd_export.testing import synthetic_lobes

#: Three lobes: a coloured rough mirror lobe, a sharp clear-coat-like one, a retroreflective one.
LOBES = (
    GSLobe((0.8, 0.6, 0.4), (0.9, 0.8, 0.7), 3.5, 0.35, False),
    GSLobe((0.04, 0.04, 0.04), (1.0, 1.0, 1.0), 5.0, 0.05, False),
    GSLobe((0.1, 0.12, 0.14), (0.1, 0.12, 0.14), 5.0, 0.5, True),
)


@pytest.fixture
def lobes() -> tuple[GSLobe, ...]:
    return LOBES


@pytest.fixture
def synthetic_model() -> Iterator[str]:
    """The synthetic 4-lobe model (usd_export.testing), known as model "synthetic" in a test."""
    with tm_core.api.MODELS.registered("synthetic", synthetic_lobes) as name:
        yield name
