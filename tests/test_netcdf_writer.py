"""result.nc written without xarray is the file xarray itself writes."""

import dataclasses

import numpy as np
import pytest

import gvsearch as gv
from gvsearch.results._netcdf import write_netcdf

xr = pytest.importorskip("xarray")


def _result(ndim):
    if ndim == 2:
        grid = gv.Grid.square(10.0, 40)
        pos = [[1.0, 1.0], [2.0, 1.5], [1.5, 3.0]]
    else:
        grid = gv.Grid([0, 0, 0], [6, 6, 6], (12, 10, 8))
        pos = [[1.0, 1.0, 1.0], [2.0, 1.5, 3.0]]
    team = [gv.GaussianSensor(0.8, 0.3), gv.GaussianSensor(0.7, 0.2, radius=3.0)]
    team = (team * 2)[: len(pos)]
    return gv.simulate(grid, pos, team, grid.uniform(), strategy="hcds", max_time=4)


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("masked", [False, True], ids=["box", "mask"])
def test_direct_writer_matches_xarray(tmp_path, ndim, masked):
    res = _result(ndim)
    if masked:
        mask = np.random.default_rng(ndim).random(res.grid.shape) < 0.8
        res = dataclasses.replace(res, mask=mask)
    res.save(tmp_path / "direct.nc")
    res.to_dataset().to_netcdf(tmp_path / "xarray.nc", engine="h5netcdf")
    with (
        xr.open_dataset(tmp_path / "direct.nc", engine="h5netcdf") as a,
        xr.open_dataset(tmp_path / "xarray.nc", engine="h5netcdf") as b,
    ):
        xr.testing.assert_identical(a, b)
        for name in b.variables:
            fill_a = a[name].encoding.get("_FillValue")
            fill_b = b[name].encoding.get("_FillValue")
            assert str(fill_a) == str(fill_b), name
            assert a[name].dtype == b[name].dtype, name
    back = gv.SearchResult.load(tmp_path / "direct.nc")
    np.testing.assert_array_equal(back.phi, res.phi)
    np.testing.assert_array_equal(back.labels, res.labels)
    assert back.settings == res.settings and back.summary() == res.summary()
    assert (back.mask is None) == (not masked)


def test_inconsistent_dimension_sizes_are_refused(tmp_path):
    data = {"a": (("t",), np.zeros(3)), "b": (("t",), np.zeros(4))}
    with pytest.raises(ValueError, match="dimension 't' has sizes 3 and 4"):
        write_netcdf(tmp_path / "x.nc", data, {}, {}, {})
