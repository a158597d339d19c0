import numpy as np
import pytest

import gvsearch as gv


def test_square_grid_geometry():
    g = gv.Grid.square(10.0, 200)
    assert g.shape == (200, 200)
    assert g.cell_volume == pytest.approx(0.0025)
    assert g.volume == pytest.approx(100.0)
    assert g.axes[0][0] == pytest.approx(0.025)
    assert g.axes[1][-1] == pytest.approx(9.975)
    assert g.diameter == pytest.approx(np.sqrt(200.0))


def test_centres_follow_the_convention_in_3d():
    g = gv.Grid([-1.0, 0.0, 2.0], [1.0, 3.0, 4.0], (4, 3, 2))
    pts = g.points().reshape(g.shape + (3,))
    idx = np.array([3, 1, 0])
    expected = g.lower + (idx + 0.5) * g.spacing
    np.testing.assert_allclose(pts[3, 1, 0], expected)
    cx, _, cz = g.centers()
    assert cx.shape == (4, 1, 1) and cz.shape == (1, 1, 2)
    assert g.integrate(np.ones(g.shape)) == pytest.approx(g.volume)
    assert g.mean(np.full(g.shape, 0.3)) == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0, 0], [1, 1], (0, 3)), "positive"),
        (([0, 0], [0, 1], (3, 3)), "upper must exceed lower"),
        (([0, 0, 0, 0], [1, 1, 1, 1], (2, 2, 2, 2)), "2 or 3 dimensions"),
        (([0, 0], [1, 1], (3,)), "same length"),
        (([0, np.nan], [1, 1], (3, 3)), "finite"),
        (([0, 0], [1, 1], (2.5, 3)), "integers"),
        (([0, 0, 0], [1, 1, 1], (4096, 4096, 4096)), "GiB"),
        (([0, 0], [8e103, 8e103], (4, 4)), r"diagonal 1.13e\+104 is over 1e\+104"),
    ],
)
def test_bad_grids_are_refused(args, match):
    with pytest.raises(ValueError, match=match):
        gv.Grid(*args)


def test_check_field_names_the_problem():
    g = gv.Grid.square(1.0, 4)
    with pytest.raises(ValueError, match=r"phi must have the grid's shape \(4, 4\)"):
        g.check_field("phi", np.ones((3, 4)))
    bad = np.ones((4, 4))
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="phi holds 1 NaN"):
        g.check_field("phi", bad)


def test_memory_checks_respect_the_address_space_limit():
    import subprocess
    import sys
    import textwrap

    # A grid of 16 M cells needs about 0.8 GiB: refused under a limit that leaves less,
    # with the clear message, not a MemoryError from deep inside numpy.
    code = textwrap.dedent(
        """
        import resource
        import gvsearch as gv
        from gvsearch.space._grid import available_memory
        with open("/proc/self/status") as fh:
            used = next(int(l.split()[1]) * 1024 for l in fh if l.startswith("VmSize:"))
        limit = used + 300 * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
        assert available_memory() <= 300 * 2**20, available_memory()
        try:
            gv.Grid([0.0, 0.0], [1.0, 1.0], (4000, 4000))
        except ValueError as exc:
            print(exc)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "GiB of memory is available" in proc.stdout


def test_no_sensor_exponent_overflows_across_the_largest_grid():
    """alpha * r^2 stays finite for the largest alpha and any two points of the largest
    grid: where it overflowed (a box 1e105 wide), the kernel gave cells to agents whose
    score was -inf and the numpy reference left them unreached. At the limit both
    backends agree."""
    from gvsearch.core._sensors import MAX_ALPHA
    from gvsearch.space._grid import MAX_DIAGONAL

    assert np.isfinite(MAX_ALPHA * MAX_DIAGONAL**2)
    side = MAX_DIAGONAL / 2**0.5 * (1 - 1e-12)
    g = gv.Grid.square(side, 64)
    team = [gv.GaussianSensor(0.8, MAX_ALPHA), gv.GaussianSensor(0.5, MAX_ALPHA / 10)]
    pos = np.array([[side / 1e4, side / 1e4], [0.9 * side, 0.9 * side]])
    a = gv.partition(g, pos, team, backend="numba")
    b = gv.partition(g, pos, team, backend="numpy")
    assert np.array_equal(a.labels, b.labels)
