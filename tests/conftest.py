"""Shared fixtures: a seeded generator and dtype-derived tolerances."""
import numpy as np
import pytest

import grainlab


@pytest.fixture
def rng():
    """Fresh, seeded generator for each test: same seed -> same test data."""
    return np.random.default_rng(20261213)


@pytest.fixture(params=[np.float32, np.float64], ids=["float32", "float64"])
def dtype(request):
    return np.dtype(request.param)


def eps(dtype) -> float:
    return float(np.finfo(dtype).eps)


@pytest.fixture
def threads():
    """Restore the thread count after a test that changes it."""
    before = grainlab.get_num_threads()
    yield
    grainlab.set_num_threads(before)
