import numpy as np
import pytest

import gvsearch as gv


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": 1.2, "alpha": 0.1}, r"k must lie in \(0, 1\), got 1.2"),
        ({"k": 0.0, "alpha": 0.1}, "k must lie"),
        ({"k": 0.5, "alpha": 0.0}, "alpha must be positive, got 0.0"),
        ({"k": 0.5, "alpha": -1}, "alpha must be positive"),
        ({"k": float("nan"), "alpha": 0.1}, "k must be finite"),
        ({"k": 0.5, "alpha": float("inf")}, "alpha must be finite"),
        ({"k": 0.5, "alpha": 0.1, "radius": 0.0}, "radius must be positive"),
        ({"k": 0.5, "alpha": 0.1, "radius": float("nan")}, "radius must be finite"),
        ({"k": "x", "alpha": 0.1}, "k must be a number"),
    ],
)
def test_gaussian_parameters_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gv.GaussianSensor(**kwargs)


def test_gaussian_node_function_and_derivative():
    s = gv.GaussianSensor(0.8, 0.3)
    r2 = np.linspace(0, 20, 41)
    np.testing.assert_allclose(s.node(r2), 0.8 * np.exp(-0.3 * r2))
    eps = 1e-6
    fd = (s.node(r2 + eps) - s.node(r2 - eps)) / (2 * eps)
    np.testing.assert_allclose(s.dnode_dr2(r2), fd, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.exp(s.log_node(r2)), s.node(r2))


def test_radius_cuts_effectiveness():
    s = gv.GaussianSensor(0.8, 0.3, radius=2.0)
    f = s.effectiveness([0.0, 1.9, 2.0, 2.1])
    assert f[0] == pytest.approx(0.8)
    assert f[2] > 0 and f[3] == 0.0


def test_quadratic_cannot_search_and_custom_is_checked():
    assert not gv.QuadraticSensor().can_search
    s = gv.CustomSensor(lambda r2: 0.9 / (1 + r2), lambda r2: -0.9 / (1 + r2) ** 2)
    assert s.can_search and s.log_node(np.zeros(1)) is None
    with pytest.raises(ValueError, match="monotonically decreasing"):
        gv.CustomSensor(lambda r2: 0.1 + 0.0 * r2 + r2 / 200, lambda r2: 0.0 * r2 + 1 / 200)
    with pytest.raises(ValueError, match=r"values in \[0, 1\]"):
        gv.CustomSensor(lambda r2: 2.0 - r2 / 100, lambda r2: 0.0 * r2 - 0.01)
