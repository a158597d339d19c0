import numpy as np
import pytest

import gvsearch as gv
from gvsearch.core import _backends


@pytest.fixture(autouse=True)
def _fresh_backend_warnings():
    # A fallback to the numpy reference warns once per process: without this, whether a
    # test sees its BackendWarning would depend on which tests ran before it.
    _backends._warned.clear()


def random_team(rng, n, *, radius=False, quadratic=False):
    """n random Gaussian sensors (some range-limited or quadratic on request)."""
    team = []
    for i in range(n):
        if quadratic and i % 3 == 0:
            team.append(gv.QuadraticSensor(radius=rng.uniform(2, 6) if radius else None))
        else:
            r = rng.uniform(1.0, 5.0) if radius and rng.random() < 0.7 else None
            team.append(gv.GaussianSensor(rng.uniform(0.3, 0.95), rng.uniform(0.02, 1.0), r))
    return team


def random_positions(rng, grid, n):
    return grid.lower + rng.random((n, grid.ndim)) * (grid.upper - grid.lower)


def resumed(fresh, steps, path):
    """The result of a simulation ``fresh()`` stopped after ``steps`` steps, checkpointed
    to ``path`` and finished by another ``fresh()`` restored from it."""
    sim = fresh()
    for _ in range(steps):
        sim.step()
    sim.save_checkpoint(path)
    again = fresh()
    again.restore(path)
    return again.run()


def bump(grid, center, width=2.0):
    """A smooth density in (0, 1]: a Gaussian bump on a floor."""
    c = grid.centers()
    r2 = sum((ck - x) ** 2 for ck, x in zip(c, center))
    return 0.2 + 0.8 * np.exp(-r2 / (2 * width**2))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(params=["numba", "numpy"])
def backend(request):
    """Every backend of the pass: theorem and strategy tests run on each."""
    return request.param
