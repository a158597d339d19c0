"""The record of one simulated search: labelled arrays, metrics, files."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._io import atomic_write
from ..core._partition import count_cells
from ..core._sensors import Sensor, sensor_from_dict, sensor_to_dict
from ..space._grid import Grid

if TYPE_CHECKING:
    from ..figures._plot import PlotResult

__all__ = ["SearchResult"]

_AXES = ("x", "y", "z")


@dataclass(frozen=True, eq=False)
class SearchResult:
    """What :func:`gvsearch.simulate` recorded, one entry per time instant.

    Time instant 0 is the initial state; instant t follows ``t`` deploy or move steps.
    Arrays indexed by time have ``n_times = T + 1`` entries.

    Attributes
    ----------
    grid : Grid
    sensors : tuple of Sensor
    strategy : {"hsds", "hcds"}
    time : ndarray of shape (n_times,)
    positions : ndarray of shape (n_times, n_agents, n_dims)
    centroids : ndarray of shape (n_times, n_agents, n_dims)
        The generalized centroids the agents steered toward from each instant.
    mass : ndarray of shape (n_times, n_agents)
        Generalized masses at each instant.
    mean_uncertainty : ndarray of shape (n_times,)
        Mean of phi over Q at each instant, after that instant's search if any.
    searched : ndarray of bool, shape (n_times,)
        Whether the agents searched at that instant.
    objective : ndarray of shape (n_times,)
        H at each instant's positions with the density before its search: the
        uncertainty a search there removes.
    phi : ndarray of shape ``grid.shape``
        Final uncertainty density.
    labels : ndarray of shape ``grid.shape``
        Final partition.
    snapshot_time : ndarray of shape (n_snapshots,)
    phi_snapshots : ndarray of float32, shape (n_snapshots, *grid.shape)
        Saved densities (the initial one, then per ``save_phi``).
    settings : dict
        The simulation's options as :meth:`SimulationOptions.to_dict` writes them
        (strategy, control law, dt, tolerance, target, max_time, ...);
        ``SimulationOptions.from_dict(result.settings)`` gives the options object back.
    mask : ndarray of bool of shape ``grid.shape``, optional
        Cells of the search space when it is not the whole box (None: all cells).
    geo : dict, optional
        ``{"crs": str, "origin": [E0, N0]}`` for a geographic area: positions are
        projected metres minus the origin (None: local coordinates).
    """

    grid: Grid
    sensors: tuple[Sensor, ...]
    strategy: str
    time: NDArray[np.float64]
    positions: NDArray[np.float64]
    centroids: NDArray[np.float64]
    mass: NDArray[np.float64]
    mean_uncertainty: NDArray[np.float64]
    searched: NDArray[np.bool_]
    objective: NDArray[np.float64]
    phi: NDArray[np.float64]
    labels: NDArray[np.int32]
    snapshot_time: NDArray[np.float64]
    phi_snapshots: NDArray[np.float32]
    settings: dict[str, Any] = field(default_factory=dict)
    mask: NDArray[np.bool_] | None = None
    geo: dict[str, Any] | None = None

    def __repr__(self) -> str:
        grid = "x".join(map(str, self.grid.shape))
        return (
            f"<SearchResult {self.strategy.upper()}: {self.n_agents} agents on a {grid} grid, "
            f"{self.n_steps} steps, {self.n_searches} searches, mean uncertainty "
            f"{self.mean_uncertainty[0]:.4g} -> {self.mean_uncertainty[-1]:.4g}>"
        )

    # ------------------------------------------------------------------ metrics

    @property
    def n_agents(self) -> int:
        return self.positions.shape[1]

    @property
    def n_steps(self) -> int:
        """Number of deploy/move time steps taken (``n_times - 1``)."""
        return self.time.size - 1

    @property
    def n_searches(self) -> int:
        return int(np.count_nonzero(self.searched))

    @cached_property
    def search_count(self) -> NDArray[np.int64]:
        """Searches performed up to and including each instant, shape (n_times,)."""
        return np.cumsum(self.searched, dtype=np.int64)

    @cached_property
    def path_length(self) -> NDArray[np.float64]:
        """Distance travelled by each agent, shape (n_agents,)."""
        steps = np.diff(self.positions, axis=0)
        return np.linalg.norm(steps, axis=2).sum(axis=0)

    @property
    def target(self) -> float | None:
        return self.settings.get("target")

    @cached_property
    def _target_index(self) -> int | None:
        if self.target is None:
            return None
        hit = np.flatnonzero(self.mean_uncertainty <= self.target)
        return int(hit[0]) if hit.size else None

    @property
    def time_to_target(self) -> float | None:
        """First time the mean uncertainty was at or below the target, or None."""
        i = self._target_index
        return None if i is None else float(self.time[i])

    @property
    def searches_to_target(self) -> int | None:
        """Searches performed when the target was first reached, or None."""
        i = self._target_index
        return None if i is None else int(self.search_count[i])

    @cached_property
    def cell_sizes(self) -> NDArray[np.int64]:
        """Grid cells owned by each agent in the final partition, shape (n_agents,)."""
        return count_cells(self.labels, self.n_agents)

    @property
    def n_inactive(self) -> int:
        """Agents whose final cell is empty (they do no search)."""
        return int(np.count_nonzero(self.cell_sizes == 0))

    def summary(self) -> dict[str, Any]:
        """The headline numbers, JSON-ready."""
        return {
            "strategy": self.strategy,
            "n_agents": self.n_agents,
            "time_steps": self.n_steps,
            "final_time": float(self.time[-1]),
            "n_searches": self.n_searches,
            "initial_mean_uncertainty": float(self.mean_uncertainty[0]),
            "final_mean_uncertainty": float(self.mean_uncertainty[-1]),
            "target": self.target,
            "reached_target": self._target_index is not None,
            "time_to_target": self.time_to_target,
            "searches_to_target": self.searches_to_target,
            "path_length": [float(x) for x in self.path_length],
            "n_inactive": self.n_inactive,
            **({} if self.geo is None else {"geo": self.geo}),
        }

    # ------------------------------------------------------------------ figures

    def plot_trajectories(self, **kwargs: Any) -> PlotResult:
        """:func:`gvsearch.figures.plot_trajectories` of this result."""
        from ..figures._plot import plot_trajectories

        return plot_trajectories(self, **kwargs)

    def plot_uncertainty(self, **kwargs: Any) -> PlotResult:
        """:func:`gvsearch.figures.plot_uncertainty` of this result."""
        from ..figures._plot import plot_uncertainty

        return plot_uncertainty(self, **kwargs)

    def plot_phi(self, **kwargs: Any) -> PlotResult:
        """:func:`gvsearch.figures.plot_phi` of this result."""
        from ..figures._plot import plot_phi

        return plot_phi(self, **kwargs)

    # ------------------------------------------------------------------ tables

    def trajectory_table(self) -> dict[str, NDArray[Any]]:
        """Columns ``time, agent, x, y[, z], searched[, lon, lat]``, one row per agent and instant.

        ``lon, lat`` (degrees, WGS 84) only for a geographic area (:attr:`geo`).
        """
        n_t, n_a, d = self.positions.shape
        cols: dict[str, NDArray[Any]] = {
            "time": np.repeat(self.time, n_a),
            "agent": np.tile(np.arange(n_a), n_t),
        }
        for k in range(d):
            cols[_AXES[k]] = self.positions[:, :, k].ravel()
        cols["searched"] = np.repeat(self.searched.astype(np.int8), n_a)
        if self.geo is not None:
            from ..space._area import local_to_lonlat

            lonlat = local_to_lonlat(self.geo, self.positions[:, :, :2].reshape(-1, 2))
            cols["lon"], cols["lat"] = lonlat[:, 0], lonlat[:, 1]
        return cols

    def uncertainty_table(self) -> dict[str, NDArray[Any]]:
        """Columns ``time, mean_uncertainty, searched``, one row per instant."""
        return {
            "time": self.time,
            "mean_uncertainty": self.mean_uncertainty,
            "searched": self.searched.astype(np.int8),
        }

    # ------------------------------------------------------------------ xarray

    def to_dataset(self):
        """The full record as an :class:`xarray.Dataset`.

        Dimensions ``time``, ``agent``, ``dim``, the grid axes ``x, y[, z]`` and
        ``snapshot``; sensor parameters are per-agent variables.
        """
        import xarray as xr

        axes = _AXES[: self.grid.ndim]
        sens = [sensor_to_dict(s) for s in self.sensors]

        def param(name: str) -> NDArray[np.float64]:
            return np.array([np.nan if s.get(name) is None else s[name] for s in sens], float)

        data = {
            "positions": (("time", "agent", "dim"), self.positions),
            "centroids": (("time", "agent", "dim"), self.centroids),
            "mass": (("time", "agent"), self.mass),
            "mean_uncertainty": (("time",), self.mean_uncertainty),
            "searched": (("time",), self.searched.astype(np.int8)),
            "search_count": (("time",), self.search_count),
            "objective": (("time",), self.objective),
            "phi": (axes, self.phi),
            "labels": (axes, self.labels),
            "phi_snapshots": (("snapshot", *axes), self.phi_snapshots),
            "snapshot_time": (("snapshot",), self.snapshot_time),
            "k": (("agent",), param("k")),
            "alpha": (("agent",), param("alpha")),
            "radius": (("agent",), param("radius")),
            "path_length": (("agent",), self.path_length),
        }
        if self.mask is not None:
            data["mask"] = (axes, self.mask.astype(np.int8))
        coords = {
            "time": self.time,
            "agent": np.arange(self.n_agents),
            "dim": list(axes),
            **{a: self.grid.axes[i] for i, a in enumerate(axes)},
        }
        attrs = {
            "title": "gvsearch search simulation",
            "strategy": self.strategy,
            "grid_lower": self.grid.lower.tolist(),
            "grid_upper": self.grid.upper.tolist(),
            "grid_shape": list(self.grid.shape),
            "sensors": json.dumps(sens),
            "settings": json.dumps(self.settings),
            "summary": json.dumps(self.summary()),
        }
        if self.geo is not None:
            from pyproj import CRS

            attrs["geo"] = json.dumps(self.geo)
            # CF grid mapping: x, y are projected metres minus the origin.
            data["spatial_ref"] = (
                (),
                np.int8(0),
                {
                    "crs_wkt": CRS(self.geo["crs"]).to_wkt(),
                    "false_easting_origin": self.geo["origin"][0],
                    "false_northing_origin": self.geo["origin"][1],
                },
            )
        ds = xr.Dataset(data, coords=coords, attrs=attrs)
        ds["mean_uncertainty"].attrs["long_name"] = "mean uncertainty density over Q"
        ds["searched"].attrs["long_name"] = "1 where the agents searched at this instant"
        return ds

    @classmethod
    def from_dataset(cls, ds, *, sensors: list[Sensor] | None = None) -> SearchResult:
        """Rebuild a result from :meth:`to_dataset` output."""
        grid = Grid(ds.attrs["grid_lower"], ds.attrs["grid_upper"], ds.attrs["grid_shape"])
        if sensors is None:
            sensors = [sensor_from_dict(d) for d in json.loads(ds.attrs["sensors"])]
        return cls(
            grid=grid,
            sensors=tuple(sensors),
            strategy=str(ds.attrs["strategy"]),
            time=ds["time"].values.astype(np.float64),
            positions=ds["positions"].values,
            centroids=ds["centroids"].values,
            mass=ds["mass"].values,
            mean_uncertainty=ds["mean_uncertainty"].values,
            searched=ds["searched"].values.astype(bool),
            objective=ds["objective"].values,
            phi=ds["phi"].values,
            labels=ds["labels"].values.astype(np.int32),
            snapshot_time=ds["snapshot_time"].values,
            phi_snapshots=ds["phi_snapshots"].values.astype(np.float32),
            settings=json.loads(ds.attrs["settings"]),
            mask=ds["mask"].values.astype(bool) if "mask" in ds else None,
            geo=json.loads(ds.attrs["geo"]) if "geo" in ds.attrs else None,
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the record to a netCDF file (atomically: temporary file, then rename)."""

        def write(tmp: Path) -> None:
            self.to_dataset().to_netcdf(tmp, engine="h5netcdf")

        return atomic_write(path, write)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], *, sensors: list[Sensor] | None = None
    ) -> SearchResult:
        """Read a record written by :meth:`save`."""
        import xarray as xr

        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return cls.from_dataset(ds.load(), sensors=sensors)
