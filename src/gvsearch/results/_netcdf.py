"""Writing a record's variables to a netCDF-4 file with h5netcdf alone.

The file is the one ``xarray.Dataset.to_netcdf(engine="h5netcdf")`` writes for the same
variables (dimension coordinates, ``_FillValue = NaN`` on floating-point variables,
no compression), read back by ``xarray.open_dataset``. Writing it directly skips
importing xarray, pandas and, where installed, dask, which cost more than a whole
small run.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import IO, Any

import numpy as np

__all__ = ["write_netcdf"]

#: name -> (dimension names, values): the data and coordinate variables of a record.
Variables = Mapping[str, tuple[tuple[str, ...], Any]]


def write_netcdf(
    path: str | os.PathLike[str] | IO[bytes],
    data: Variables,
    coords: Variables,
    attrs: Mapping[str, Any],
    var_attrs: Mapping[str, Mapping[str, Any]],
) -> None:
    """Write coordinate variables, data variables and attributes to ``path``.

    Parameters
    ----------
    path : path or binary file object
        The file to create (overwritten), or a buffer to write it into.
    data, coords : mapping name -> (dims, array_like)
        Every dimension must have a size given by some variable; a coordinate's dims
        are ``(name,)``.
    attrs : mapping
        Global attributes (str, numbers, lists of numbers).
    var_attrs : mapping name -> mapping
        Extra attributes of some variables.
    """
    import h5netcdf
    import h5py

    arrays = {name: (dims, _array(values)) for name, (dims, values) in {**coords, **data}.items()}
    sizes: dict[str, int] = {}
    for name, (dims, values) in arrays.items():
        if values.ndim != len(dims):
            raise ValueError(f"{name}: {values.ndim}-D values for dimensions {dims}")
        for dim, n in zip(dims, values.shape):
            if sizes.setdefault(dim, n) != n:
                raise ValueError(f"dimension {dim!r} has sizes {sizes[dim]} and {n}")
    with h5netcdf.File(path, "w") as f:
        f.dimensions = sizes
        for name, (dims, values) in arrays.items():
            kw: dict[str, Any] = {}
            if values.dtype.kind == "f":
                kw["fillvalue"] = values.dtype.type(np.nan)
            if values.dtype.kind == "U":
                values = values.astype(object)
                kw["dtype"] = h5py.string_dtype()
            var = f.create_variable(name, dims, data=values, **kw)
            for key, value in var_attrs.get(name, {}).items():
                var.attrs[key] = value
        for key, value in attrs.items():
            f.attrs[key] = value


def _array(values: Any) -> np.ndarray:
    a = np.asarray(values)
    if a.dtype.kind == "U" or a.ndim == 0:
        return a  # ascontiguousarray would turn a scalar (a CF grid mapping) into 1-D
    return np.ascontiguousarray(a)
