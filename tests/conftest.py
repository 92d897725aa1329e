"""Shared fixtures: the reference plant and small, fast specs."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.model.plant import ReferencePlant


@pytest.fixture(scope="session")
def plant() -> ReferencePlant:
    return ReferencePlant()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
