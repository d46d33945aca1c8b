"""Shared pytest fixtures: every test is seeded from one source."""

from __future__ import annotations

import os
import random
import sys
import zlib

import numpy as np
import pytest

os.environ.setdefault("JSBSIM_DEBUG", "0")
os.environ.setdefault("MAVLINK20", "1")

#: Base seed of the test suite; each test derives its own from it and its node id.
BASE_SEED = 20240917


def _seed_for(nodeid: str) -> int:
    return (BASE_SEED + zlib.crc32(nodeid.encode())) % (2**32)


@pytest.fixture(autouse=True)
def _seed_everything(request):
    """Seed python, numpy's legacy global RNG and torch (when loaded) per test."""
    seed = _seed_for(request.node.nodeid)
    random.seed(seed)
    np.random.seed(seed)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed)
    yield


@pytest.fixture
def rng(request) -> np.random.Generator:
    """A numpy Generator with the test's fixed seed (the one seed source of a test)."""
    return np.random.default_rng(_seed_for(request.node.nodeid))
