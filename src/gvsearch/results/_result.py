"""The record of one simulated search: labelled arrays, metrics, files."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._io import atomic_write
from ..core._partition import count_cells, evaluate, sensor_reach
from ..core._sensors import Sensor, sensor_from_dict, sensor_to_dict
from ..core._team import OUTSIDE, Team
from ..space._domain import Box
from ..space._grid import Grid

if TYPE_CHECKING:
    from ..figures._plot import PlotResult
    from ..space._visibility import Sight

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
    removed : ndarray of shape (n_times, n_agents), optional
        Uncertainty (phi times volume) each agent's search removed at each instant,
        credited to the agent owning each cell; zero where no search (None: not
        recorded, as in files of gvsearch 0.2).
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

    removed: NDArray[np.float64] | None = None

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

    def labels_at(self, positions: NDArray[np.float64]) -> NDArray[np.int32]:
        """The partition's labels with the team at ``positions``, as the run saw it.

        Parameters
        ----------
        positions : ndarray of shape (n_agents, n_dims)

        Returns
        -------
        ndarray of int32 of shape ``grid.shape``
            ``-2`` outside the search space; under occlusion
            (``settings["occlusion"]``) each agent ranks only the cells it sees, by the
            line of sight of :attr:`mask`.
        """
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        key = (pos.shape, pos.tobytes())
        memo = self.__dict__.get("_labels_memo")
        if memo is not None and memo[0] == key:
            return memo[1].copy()
        seen = None
        if self.settings.get("occlusion") and self._sight is not None:
            seen = self._sight.visible(pos, sensor_reach(self.sensors))
        res = evaluate(
            Box(self.grid),
            pos,
            Team(self.sensors),
            None,
            search=False,
            backend=self.settings.get("backend", "numba"),
            visible=seen,
        )
        labels = res.partition.labels
        if self.mask is not None:
            labels = np.where(self.mask, labels, OUTSIDE).astype(np.int32)
        # The last partition is kept (and pickled with the result): figures ask again
        # for the same positions, and a figure process gets it computed.
        object.__setattr__(self, "_labels_memo", (key, labels))
        return labels.copy()

    def snapshot_positions(self, snapshot: int = -1) -> NDArray[np.float64]:
        """The agents' positions when a saved density was taken.

        Parameters
        ----------
        snapshot : int, default -1
            Index into :attr:`snapshot_time`.

        Returns
        -------
        ndarray of shape (n_agents, n_dims)
            The last positions recorded at that density's time.
        """
        n = self.snapshot_time.size
        if not -n <= snapshot < n:
            raise ValueError(f"snapshot {snapshot} out of range: {n} densities were saved")
        i = int(np.flatnonzero(self.time == self.snapshot_time[snapshot])[-1])
        return self.positions[i]

    @cached_property
    def _sight(self) -> Sight | None:
        # Imported here: numba's import is not needed to read or draw a result.
        from ..space._visibility import Sight

        return None if self.mask is None else Sight(self.grid, self.mask)

    def __getstate__(self) -> dict[str, Any]:
        # Pickled without its line of sight, rebuilt from the mask where needed: the
        # Sight is a cache, and unpickling one imports numba and scipy (a second of
        # `gvsearch run`'s figure process, which needs neither).
        state = dict(self.__dict__)
        state.pop("_sight", None)
        return state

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
            "pos_final": self.pos_final,
            "t50": self.t50,
            "t90": self.t90,
            "expected_time_to_find": self.expected_time_to_find,
            "pos_share": None if self.pos_share is None else [float(x) for x in self.pos_share],
        }

    # ------------------------------------------------------------------ search theory

    @cached_property
    def pos(self) -> NDArray[np.float64]:
        """Probability of success ``POS(t) = 1 - sum(phi_t) / sum(phi_0)``, shape (n_times,).

        With the prior normalized to 1 over the search space, the probability that a
        target drawn from it has been detected by each instant (0 everywhere when the
        prior is zero).
        """
        m0 = float(self.mean_uncertainty[0])
        if m0 <= 0.0:
            return np.zeros_like(self.mean_uncertainty)
        return 1.0 - self.mean_uncertainty / m0

    @property
    def pos_final(self) -> float:
        """POS at the last instant (the horizon)."""
        return float(self.pos[-1])

    def time_to_pos(self, level: float) -> float | None:
        """First time POS reached ``level`` (in (0, 1]), or None if it never did."""
        if not 0.0 < level <= 1.0:
            raise ValueError(f"level must lie in (0, 1], got {level!r}")
        # A hair of slack: POS = 1 - m_t/m_0 rounds, and a level reached exactly counts.
        hit = np.flatnonzero(self.pos >= level - 1e-12)
        return float(self.time[hit[0]]) if hit.size else None

    @property
    def t50(self) -> float | None:
        """First time POS reached 0.5, or None."""
        return self.time_to_pos(0.5)

    @property
    def t90(self) -> float | None:
        """First time POS reached 0.9, or None."""
        return self.time_to_pos(0.9)

    @property
    def expected_time_to_find(self) -> float:
        """Expected time to find the target, restricted to the horizon: ``E[min(T, t_end)]``.

        A target is found at the first instant whose search detects it, so
        ``P(T <= t) = POS(t)`` and ``E[min(T, t_end)] = sum_k (t_k - t_{k-1}) (1 - POS(t_{k-1}))``.
        Read it with :attr:`pos_final`: a target not found by the horizon counts as
        found at the horizon, never dropped.
        """
        return float(np.sum(np.diff(self.time) * (1.0 - self.pos[:-1])))

    @cached_property
    def pod_map(self) -> NDArray[np.float64]:
        """Cumulative probability of detection of each cell, ``1 - phi_t / phi_0``.

        Shape ``grid.shape``; 0 where the prior is zero (outside the space, or no prior).
        """
        phi0 = self.phi_snapshots[0].astype(np.float64)
        safe = np.where(phi0 > 0, phi0, 1.0)
        return np.where(phi0 > 0, np.clip(1.0 - self.phi / safe, 0.0, 1.0), 0.0)

    @cached_property
    def pos_share(self) -> NDArray[np.float64] | None:
        """Each agent's part of :attr:`pos_final`, shape (n_agents,); sums to it.

        None for results without per-agent records.
        """
        if self.removed is None:
            return None
        n_cells = self.grid.n_cells if self.mask is None else int(np.count_nonzero(self.mask))
        prior = float(self.mean_uncertainty[0]) * n_cells * self.grid.cell_volume
        if prior <= 0.0:
            return np.zeros(self.n_agents)
        return self.removed.sum(axis=0) / prior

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
            "pos": self.pos,
        }

    # ------------------------------------------------------------------ xarray

    def _record(self) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], dict[str, Any]]:
        """Data variables, coordinates, global and per-variable attributes of the record."""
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
        if self.removed is not None:
            data["removed"] = (("time", "agent"), self.removed)
        coords = {
            "time": (("time",), self.time),
            "agent": (("agent",), np.arange(self.n_agents)),
            "dim": (("dim",), np.array(axes)),
            **{a: ((a,), self.grid.axes[i]) for i, a in enumerate(axes)},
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
        var_attrs: dict[str, dict[str, Any]] = {
            "mean_uncertainty": {"long_name": "mean uncertainty density over Q"},
            "searched": {"long_name": "1 where the agents searched at this instant"},
        }
        if self.geo is not None:
            from pyproj import CRS

            attrs["geo"] = json.dumps(self.geo)
            # CF grid mapping: x, y are projected metres minus the origin.
            data["spatial_ref"] = ((), np.int8(0))
            var_attrs["spatial_ref"] = {
                "crs_wkt": CRS(self.geo["crs"]).to_wkt(),
                "false_easting_origin": self.geo["origin"][0],
                "false_northing_origin": self.geo["origin"][1],
            }
        return data, coords, attrs, var_attrs

    def to_dataset(self):
        """The full record as an :class:`xarray.Dataset`.

        Dimensions ``time``, ``agent``, ``dim``, the grid axes ``x, y[, z]`` and
        ``snapshot``; sensor parameters are per-agent variables.
        """
        import xarray as xr

        data, coords, attrs, var_attrs = self._record()
        ds = xr.Dataset(data, coords=coords, attrs=attrs)
        for name, extra in var_attrs.items():
            ds[name].attrs.update(extra)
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
            removed=ds["removed"].values.astype(np.float64) if "removed" in ds else None,
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the record to a netCDF file (atomically: temporary file, then rename)."""

        from ._netcdf import write_netcdf

        def write(tmp: Path) -> None:
            # HDF5 crashes the interpreter (in a later flush) when a write to disk fails
            # (disk full, file-size limit): build the file in memory and write it with
            # Python, whose failure is a plain OSError.
            buf = io.BytesIO()
            write_netcdf(buf, *self._record())
            with open(tmp, "wb") as fh:
                fh.write(buf.getbuffer())

        return atomic_write(path, write)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], *, sensors: list[Sensor] | None = None
    ) -> SearchResult:
        """Read a record written by :meth:`save`.

        Raises
        ------
        ValueError
            If ``path`` is not a readable gvsearch record (truncated, crafted, another
            netCDF file, arrays whose shapes do not fit together, custom sensors
            without ``sensors``), naming the file and what is wrong.
        """
        import xarray as xr

        try:
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                result = cls.from_dataset(ds.load(), sensors=sensors)
        except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
            detail = f"it has no {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"cannot read {path} as a gvsearch result: {detail}") from None
        problem = result._inconsistency()
        if problem:
            raise ValueError(f"cannot read {path} as a gvsearch result: {problem}")
        return result

    def _inconsistency(self) -> str | None:
        """What makes the arrays disagree with each other, or None."""
        t, n, d = len(self.time), len(self.sensors), self.grid.ndim
        shapes = {
            "time": (self.time, (t,)),
            "positions": (self.positions, (t, n, d)),
            "centroids": (self.centroids, (t, n, d)),
            "mass": (self.mass, (t, n)),
            "mean_uncertainty": (self.mean_uncertainty, (t,)),
            "searched": (self.searched, (t,)),
            "objective": (self.objective, (t,)),
            "phi": (self.phi, self.grid.shape),
            "labels": (self.labels, self.grid.shape),
            "phi_snapshots": (self.phi_snapshots, (len(self.snapshot_time), *self.grid.shape)),
        }
        if self.mask is not None:
            shapes["mask"] = (self.mask, self.grid.shape)
        for name, (arr, shape) in shapes.items():
            if arr.shape != shape:
                return f"{name} has shape {arr.shape}, expected {shape}"
        if t == 0:
            return "no time instants"
        if self.labels.size and (self.labels.min() < -2 or self.labels.max() >= n):
            return f"labels outside [-2, {n}) for {n} agents"
        return None
