import numpy as np
import pytest


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: left out of the quick tier (scripts/test.sh --quick)")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_cloud(rng, n, scale=1.0, offset=0.0):
    return (rng.uniform(-scale, scale, (n, 3)) + offset).astype(np.float32)


def grid_cloud(rng, n, cells=4):
    """Points on a coarse grid, so that many distances tie exactly."""
    return (rng.integers(0, cells, (n, 3)) * 0.25).astype(np.float32)
