"""One agent's mission: the thinned waypoints and the numbers every format states."""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._source import ExportError, Run
from ._thin import thin_path


class ExportWarning(UserWarning):
    """A mission that was written but deserves a look (too long, leaves the area)."""


@dataclass(frozen=True)
class Mission:
    """One agent's waypoints, in local metres and (when georeferenced) lon/lat.

    Attributes
    ----------
    agent : int
    xy : ndarray of shape (n_waypoints, 2)
        Local x east, y north, metres.
    lonlat : ndarray of shape (n_waypoints, 2) or None
    time : ndarray of shape (n_waypoints,)
        Run time at which the agent was at each waypoint.
    searched : ndarray of bool, shape (n_waypoints,)
    search_xy, search_lonlat, search_time
        Every search the agent made (one per search instant), shapes (n_searches, 2)
        and (n_searches,).
    altitude : float or None
        Metres above the take-off point.
    speed : float
        Metres per second (run time units are taken as seconds).
    speed_source : {"scenario", "run"}
        ``scenario``: the agent's (or the control law's) speed or max_speed;
        ``run``: its recorded path length over the run time.
    distance, duration : float
        Length of the waypoint path (metres) and the time to fly it at ``speed``.
    sensor : dict
    """

    agent: int
    xy: NDArray[np.float64]
    lonlat: NDArray[np.float64] | None
    time: NDArray[np.float64]
    searched: NDArray[np.bool_]
    search_xy: NDArray[np.float64]
    search_lonlat: NDArray[np.float64] | None
    search_time: NDArray[np.float64]
    altitude: float | None
    speed: float
    speed_source: str
    distance: float
    duration: float
    sensor: dict[str, Any]

    @property
    def n_waypoints(self) -> int:
        return len(self.xy)

    def stats(self) -> dict[str, Any]:
        """The numbers each file states, JSON-ready."""
        return {
            "agent": self.agent,
            "waypoints": self.n_waypoints,
            "distance_m": self.distance,
            "duration_s": self.duration,
            "speed_mps": self.speed,
            "speed_source": self.speed_source,
            "altitude_m": self.altitude,
            "searches": len(self.search_time),
        }

    def describe(self) -> str:
        return (
            f"agent {self.agent}: {self.n_waypoints} waypoints, {self.distance:.1f} m, "
            f"{self.duration:.1f} s at {self.speed:.3g} m/s"
        )


def _sensor(sensor: Any) -> dict[str, Any]:
    info: dict[str, Any] = {"type": type(sensor).__name__, "label": sensor.describe()}
    if dataclasses.is_dataclass(sensor):
        for f in dataclasses.fields(sensor):
            value = getattr(sensor, f.name)
            if value is None or isinstance(value, int | float | str):
                info[f.name] = value
    return info


def _speed(run: Run, agent: int) -> tuple[float, str]:
    own = run.agents[agent]
    for value in (
        own.get("speed"),
        own.get("max_speed"),
        run.control.get("speed"),
        run.control.get("max_speed"),
    ):
        if isinstance(value, int | float) and value > 0:
            return float(value), "scenario"
    res = run.result
    span = float(res.time[-1] - res.time[0])
    length = float(res.path_length[agent])
    return (length / span if span > 0 else 0.0), "run"


def _altitude(run: Run, agent: int, default: float | None) -> float | None:
    own = run.agents[agent]
    value = own.get("altitude", default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < math.inf:
        where = f"scenario.toml agents[{agent}].altitude" if "altitude" in own else "--altitude"
        raise ExportError(f"{where}: must be a number of metres >= 0, got {value!r}")
    return float(value)


def _collapse(xy: NDArray[np.float64], time: NDArray[np.float64], searched: NDArray[np.bool_]):
    """Merge runs of equal consecutive positions: the time of the first search there,
    else of the first arrival."""
    new = np.ones(len(xy), dtype=bool)
    new[1:] = np.any(xy[1:] != xy[:-1], axis=1)
    group = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    any_search = np.zeros(len(starts), dtype=bool)
    np.logical_or.at(any_search, group, searched)
    first_search = np.full(len(starts), len(xy))
    np.minimum.at(first_search, group[searched], np.flatnonzero(searched))
    at = np.where(any_search, first_search, starts)
    return xy[starts], time[at], any_search


def build_missions(
    run: Run,
    *,
    tolerance: float,
    altitude: float | None,
    endurance: float | None,
) -> list[Mission]:
    """Thin every agent's recorded path into a :class:`Mission`.

    Warns (:class:`ExportWarning`) for a recorded path that itself leaves the area or
    crosses a keep-out zone, and for a mission longer than ``endurance`` seconds.
    """
    res = run.result
    missions = []
    for a in range(res.n_agents):
        xy, time, searched = _collapse(res.positions[:, a, :2], res.time, res.searched)
        index, outside = thin_path(
            xy, tolerance=tolerance, keep=searched, allowed=run.area.allowed
        )
        if outside:
            spans = ", ".join(f"t = {time[i]:g}–{time[i + 1]:g}" for i in outside[:5])
            more = f" and {len(outside) - 5} more" if len(outside) > 5 else ""
            warnings.warn(
                f"agent {a}: the recorded path itself leaves the area or enters a keep-out "
                f"zone ({spans}{more}); those segments are exported as recorded",
                ExportWarning,
                stacklevel=3,
            )
        wp = xy[index]
        distance = float(np.linalg.norm(np.diff(wp, axis=0), axis=1).sum())
        speed, source = _speed(run, a)
        duration = distance / speed if speed > 0 else 0.0
        search_xy = res.positions[res.searched, a, :2]
        geo = run.georef
        mission = Mission(
            agent=a,
            xy=wp,
            lonlat=None if geo is None else geo.to_lonlat(wp),
            time=time[index],
            searched=searched[index],
            search_xy=search_xy,
            search_lonlat=None if geo is None else geo.to_lonlat(search_xy),
            search_time=res.time[res.searched],
            altitude=_altitude(run, a, altitude),
            speed=speed,
            speed_source=source,
            distance=distance,
            duration=duration,
            sensor=_sensor(res.sensors[a]),
        )
        if endurance is not None and duration > endurance:
            warnings.warn(
                f"{mission.describe()}: longer than the endurance of {endurance:g} s",
                ExportWarning,
                stacklevel=3,
            )
        missions.append(mission)
    return missions
