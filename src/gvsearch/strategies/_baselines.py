"""The standard search patterns every plan is judged against, as strategy objects.

* :class:`Lawnmower`: parallel-track search, one strip per agent;
* :class:`ExpandingSquare`: the IAMSAR expanding square from a datum point;
* :class:`RandomWalk`: a seeded, correlated random walk;
* :class:`Greedy`: each step, the reachable point of largest immediate removal.

All of them search at every time step, like HCDS, and move at a fixed speed per
agent (:func:`agent_speeds`): the control law's speed limit (``Saturated``'s
``max_speed``, ``ConstantSpeed``'s ``speed``), or the strategy's own ``speed``
parameter, the smaller of the two when both are given. The track spacing of the
patterns is each agent's effective sweep width (:func:`sweep_width`), the integral of
the lateral-range curve of its sensor as it moves and glimpses once per time step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from .._validate import check_number
from ..core._moves import MoveScorer, can_score_moves
from ..core._partition import evaluate, sight
from ..core._sensors import Sensor
from ..space._domain import Domain
from ._control import _broadcast, _per_agent
from ._strategy import STRATEGIES, State, Strategy

if TYPE_CHECKING:
    from ._simulation import Simulation

__all__ = [
    "ExpandingSquare",
    "Greedy",
    "Lawnmower",
    "RandomWalk",
    "agent_speeds",
    "lawnmower_routes",
    "sweep_width",
]

Speed = float | tuple[float, ...] | None
#: Node function value below which a sensor is taken to see nothing.
_NEGLIGIBLE = 1e-9


def _check_speed(value: Speed) -> Speed:
    return None if value is None else _per_agent("speed", value)


def agent_speeds(name: str, speed: Speed, sim: Simulation) -> NDArray[np.float64]:
    """The speed of each agent under baseline ``name``, shape (n_agents,).

    Raises
    ------
    ValueError
        If neither the strategy nor the control law gives a speed.
    """
    n = sim.positions.shape[0]
    limit = sim.control.speed_limit(n)
    own = None if speed is None else _broadcast("strategy.speed", speed, n)
    if own is None and limit is None:
        raise ValueError(
            f"strategy {name!r} needs a speed: give strategy.speed, or a control law with "
            "a speed limit (saturated with max_speed, or constant_speed with speed)"
        )
    if own is None:
        assert limit is not None
        return limit
    return own if limit is None else np.minimum(own, limit)


def _reach(sensor: Sensor) -> float:
    """Distance beyond which the sensor's node function is negligible."""
    if sensor.radius is not None:
        return float(sensor.radius)
    r = 1.0
    for _ in range(80):
        if float(sensor.effectiveness(np.array([r]))[0]) < _NEGLIGIBLE:
            return r
        r *= 2.0
    raise ValueError(f"sensor {sensor.describe()} never falls below {_NEGLIGIBLE:g}")


def sweep_width(sensor: Sensor, speed: float, dt: float) -> float:
    """Effective sweep width W of a sensor glimpsing every ``dt`` while moving at ``speed``.

    ``W = integral of LR(x) dx`` over the lateral range x, where the lateral-range
    curve ``LR(x) = 1 - prod_j (1 - f(sqrt(x^2 + y_j^2)))`` is the probability that a
    straight track passing at distance x detects a target, with glimpses at
    ``y_j = (j + u) speed dt`` (averaged over the phase u). For one glimpse and a
    Gaussian sensor this is ``k sqrt(pi / alpha)``; glimpses closer together than the
    footprint widen it.

    Parameters
    ----------
    sensor : Sensor
    speed, dt : float
        Positive.

    Returns
    -------
    float
    """
    step = check_number("speed", speed, sign="positive") * check_number("dt", dt, sign="positive")
    reach = _reach(sensor)
    x = np.linspace(0.0, reach, 401)
    n_j = math.ceil(reach / step) + 1
    total = np.zeros_like(x)
    # Phases dense enough that a sparse glimpse train still samples the footprint.
    n_phase = min(4096, max(8, math.ceil(50 * step / reach)))
    phases = (np.arange(n_phase) + 0.5) / n_phase
    for u in phases:
        y = (np.arange(-n_j, n_j + 1) + u) * step
        r = np.sqrt(x[:, None] ** 2 + y[None, :] ** 2)
        f = np.clip(sensor.effectiveness(r.ravel()).reshape(r.shape), 0.0, 1.0)
        total += 1.0 - np.exp(np.sum(np.log1p(-np.minimum(f, 1.0 - 1e-15)), axis=1))
    lr = total / phases.size
    return float(2.0 * np.sum((lr[1:] + lr[:-1]) * np.diff(x)) / 2.0)


# ---------------------------------------------------------------------- waypoint routes


def _pad_routes(routes: Sequence[NDArray[np.float64]]) -> tuple[NDArray, NDArray]:
    m = max(len(r) for r in routes)
    d = routes[0].shape[1]
    out = np.zeros((len(routes), m, d))
    for i, r in enumerate(routes):
        out[i, : len(r)] = r
        out[i, len(r) :] = r[-1]
    return out, np.array([len(r) for r in routes], dtype=np.int64)


def _cycle(route: NDArray[np.float64]) -> NDArray[np.float64]:
    # Once done, fly the route back, then again: a closed tour of waypoints.
    return route if len(route) < 3 else np.concatenate([route, route[-2:0:-1]])


def _dedupe(points: NDArray[np.float64]) -> NDArray[np.float64]:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(points, axis=0)) > 1e-12, axis=1)
    return points[keep]


def _route_state(sim: Simulation, routes: list[NDArray[np.float64]], speeds) -> State:
    padded, length = _pad_routes([_cycle(_dedupe(r)) for r in routes])
    return {
        "route": padded,
        "length": length,
        "index": np.zeros(len(routes), dtype=np.int64),
        "speed": np.asarray(speeds, dtype=np.float64),
        "last": sim.positions.copy(),
    }


def _follow(sim: Simulation, state: State) -> NDArray[np.float64]:
    """Velocities toward each agent's current waypoint at its speed; advances waypoints."""
    p = sim.positions
    dt = sim.options.dt
    route, length, index, speed = state["route"], state["length"], state["index"], state["speed"]
    tol = 1e-9 * float(np.max(sim.grid.upper - sim.grid.lower))
    # An agent that did not move last step while heading somewhere is blocked: next one.
    stuck = np.all(np.abs(p - state["last"]) <= tol, axis=1) & (sim.steps > 0)
    u = np.zeros_like(p)
    for i in range(p.shape[0]):
        for _ in range(int(length[i])):
            gap = route[i, index[i]] - p[i]
            dist = float(np.linalg.norm(gap))
            if dist > tol and not stuck[i]:
                break
            stuck[i] = False
            index[i] = (index[i] + 1) % length[i]
        else:
            continue
        u[i] = gap / dist * min(float(speed[i]), dist / dt)
    state["last"][...] = p
    return u


def _route_waypoints(state: State) -> NDArray[np.float64]:
    """Each agent's current waypoint, shape (n_agents, n_dims)."""
    return state["route"][np.arange(len(state["index"])), state["index"]]


def _axis_order(domain: Domain) -> tuple[int, int]:
    """(strip axis, lane axis): lanes run along the longer of the first two axes."""
    ext = domain.grid.upper - domain.grid.lower
    return (1, 0) if ext[0] >= ext[1] else (0, 1)


def _free_points(domain: Domain) -> NDArray[np.float64]:
    pts = domain.grid.points()
    mask = domain.mask
    return pts if mask is None else pts[mask.ravel()]


def _strips(domain: Domain, weights: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """Strip edges along ``axis``, shape (n + 1,): free area of strip i ~ weights[i]."""
    grid = domain.grid
    h = grid.spacing[axis]
    coord = np.sort(_free_points(domain)[:, axis])
    share = np.cumsum(weights) / np.sum(weights)
    edges = [float(grid.lower[axis])]
    for s in share[:-1]:
        k = min(max(round(s * coord.size), 1), coord.size - 1)
        edges.append(max(edges[-1], float(coord[k - 1]) + h / 2))
    edges.append(float(grid.upper[axis]))
    return np.array(edges)


def _lane_segments(
    domain: Domain, cross: dict[int, float], lane_axis: int, forward: bool
) -> list[NDArray[np.float64]]:
    """Free runs of one lane (cell centres along ``lane_axis``), in travel order."""
    grid = domain.grid
    along = grid.axes[lane_axis] if forward else grid.axes[lane_axis][::-1]
    pts = np.empty((along.size, grid.ndim))
    pts[:, lane_axis] = along
    for ax, c in cross.items():
        pts[:, ax] = c
    free = domain.contains(pts)
    out = []
    start = None
    for j, ok in enumerate(np.append(free, False)):
        if ok and start is None:
            start = j
        elif not ok and start is not None:
            out.append(pts[[start, j - 1]])
            start = None
    return out


def _evenly(lo: float, hi: float, spacing: float) -> NDArray[np.float64]:
    n = max(1, math.ceil((hi - lo) / spacing - 1e-9))
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n


def lawnmower_routes(
    domain: Domain,
    positions: NDArray[np.float64],
    widths: NDArray[np.float64],
    speeds: NDArray[np.float64],
) -> list[NDArray[np.float64]]:
    """Each agent's parallel-track waypoints, one array of shape (n_waypoints, n_dims).

    The space is cut across the lanes into one strip per agent, the free area of each
    in proportion to ``speeds * widths``; strips go to agents in the order of their
    starting positions. In its strip an agent flies lanes at most ``widths[i]`` apart
    (evenly spaced, half a spacing from the strip's edges), boustrophedon, each lane
    cut into the free runs the domain's ``contains`` leaves (around holes). In 3-D the
    strip is also cut into layers ``widths[i]`` apart. The agent starts at the end of
    its pattern nearest to it.
    """
    grid = domain.grid
    strip_axis, lane_axis = _axis_order(domain)
    n = positions.shape[0]
    edges = _strips(domain, speeds * widths, strip_axis)
    order = np.argsort(positions[:, strip_axis], kind="stable")
    routes: list[NDArray[np.float64]] = [np.empty((0, grid.ndim))] * n
    for s, i in enumerate(order):
        lo, hi = edges[s], edges[s + 1]
        lanes = _evenly(lo, hi, widths[i]) if hi > lo else np.array([lo])
        layers = [None]
        if grid.ndim == 3:
            layers = list(_evenly(float(grid.lower[2]), float(grid.upper[2]), widths[i]))
        best = None
        for flip_lanes in (False, True):
            for flip_dir in (False, True):
                pts = []
                k = 0
                for li, z in enumerate(layers):
                    across = lanes[::-1] if (li % 2 == 1) != flip_lanes else lanes
                    for c in across:
                        cross = {strip_axis: float(c)}
                        if z is not None:
                            cross[2] = float(z)
                        fwd = (k % 2 == 0) != flip_dir
                        for seg in _lane_segments(domain, cross, lane_axis, fwd):
                            pts.append(seg)
                        k += 1
                if not pts:
                    continue
                route = np.concatenate(pts)
                d0 = float(np.linalg.norm(route[0] - positions[i]))
                if best is None or d0 < best[0]:
                    best = (d0, route)
        routes[i] = positions[i][None] if best is None else best[1]
    return routes


def route_time(
    positions: NDArray[np.float64],
    routes: Sequence[NDArray[np.float64]],
    speeds: NDArray[np.float64],
    dt: float,
) -> float:
    """Time for every agent to fly from its start through its route once.

    Each waypoint may cost one partial step, hence ``dt`` per waypoint on top.
    """
    times = []
    for p, r, v in zip(positions, routes, speeds):
        legs = np.concatenate([p[None], r])
        length = float(np.sum(np.linalg.norm(np.diff(legs, axis=0), axis=1)))
        times.append(length / v + dt * len(r))
    return max(times)


# ---------------------------------------------------------------------- strategies


class _OwnHeading(Strategy):
    """A baseline that steers by its own velocities, not toward the centroids."""

    def waypoints(self, sim: Simulation, state: State) -> NDArray[np.float64] | None:
        # Straight ahead (not the centroids, the default): in a non-convex area each
        # agent heads for the free point nearest where its velocity takes it.
        return None


class _RouteFollowing(Strategy):
    """A baseline that flies the waypoint routes of its state (:func:`_route_state`)."""

    def velocities(self, sim: Simulation, state: State) -> NDArray[np.float64]:
        return _follow(sim, state)

    def waypoints(self, sim: Simulation, state: State) -> NDArray[np.float64] | None:
        # In a non-convex area the agents route to their pattern's waypoints.
        return _route_waypoints(state)


@dataclass(frozen=True)
class Lawnmower(_RouteFollowing):
    """Parallel-track search (lawnmower): one strip per agent, lanes a sweep width apart.

    Parameters
    ----------
    speed : float or sequence of float, optional
        Speed of every agent (or of each); see :func:`agent_speeds`.

    Notes
    -----
    See :func:`lawnmower_routes` for the pattern. An agent that has flown its pattern
    flies it back, and so on, searching at every step.
    """

    name: ClassVar[str] = "lawnmower"
    speed: Speed = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", _check_speed(self.speed))

    def plan(self, sim: Simulation) -> tuple[list[NDArray[np.float64]], NDArray[np.float64]]:
        """The routes of :func:`lawnmower_routes` for this simulation, and the speeds."""
        v = agent_speeds(self.name, self.speed, sim)
        dt = sim.options.dt
        widths = np.array([sweep_width(s, vi, dt) for s, vi in zip(sim.team.sensors, v)])
        return lawnmower_routes(sim.domain, sim.positions, widths, v), v

    def expected_time(self, sim: Simulation) -> float:
        """Time for the whole team to fly its pattern once (:func:`route_time`)."""
        routes, v = self.plan(sim)
        return route_time(sim.positions, routes, v, sim.options.dt)

    def start(self, sim: Simulation) -> State:
        routes, v = self.plan(sim)
        return _route_state(sim, routes, v)


@dataclass(frozen=True)
class ExpandingSquare(_RouteFollowing):
    """The IAMSAR expanding square: legs of 1, 1, 2, 2, 3, 3, ... track spacings.

    Parameters
    ----------
    speed : float or sequence of float, optional
    datum : sequence of float, optional
        A shared datum point. Without it: the mean of the prior when ``shared``,
        otherwise each agent's generalized centroid of the prior (its own datum).
    shared : bool, default False
        All agents fly from one datum, agent i's square turned by ``90 i / n``
        degrees so that the squares interleave.

    Notes
    -----
    The track spacing of agent i is its sweep width; the square grows until it covers
    the bounding box of the space, waypoints projected onto the space, then is flown
    back.
    """

    name: ClassVar[str] = "expanding_square"
    speed: Speed = None
    datum: tuple[float, ...] | None = None
    shared: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", _check_speed(self.speed))
        if self.datum is not None:
            d = tuple(float(x) for x in np.ravel(self.datum))
            if not all(math.isfinite(x) for x in d):
                raise ValueError(f"datum must be finite coordinates, got {self.datum!r}")
            object.__setattr__(self, "datum", d)
        if not isinstance(self.shared, bool):
            raise ValueError(f"shared must be true or false, got {self.shared!r}")

    def _datums(self, sim: Simulation) -> NDArray[np.float64]:
        n, d = sim.positions.shape
        if self.datum is not None:
            if len(self.datum) != d:
                raise ValueError(f"datum has {len(self.datum)} coordinates; the space has {d}")
            return sim.domain.project(np.tile(np.asarray(self.datum), (n, 1)))
        if self.shared:
            pts = sim.grid.points()
            w = sim.phi.ravel()
            mean = pts.mean(axis=0) if w.sum() <= 0 else (w @ pts) / w.sum()
            return sim.domain.project(np.tile(mean, (n, 1)))
        return sim.domain.project(sim.current.centroids)

    def start(self, sim: Simulation) -> State:
        v = agent_speeds(self.name, self.speed, sim)
        dt = sim.options.dt
        n = sim.positions.shape[0]
        datums = self._datums(sim)
        diag = float(np.linalg.norm(sim.grid.upper - sim.grid.lower))
        routes = []
        for i, sensor in enumerate(sim.team.sensors):
            spacing = min(sweep_width(sensor, float(v[i]), dt), diag)
            turn = (math.pi / 2) * i / n if (self.shared or self.datum is not None) else 0.0
            pts = [datums[i].copy()]
            leg = 0
            while leg * spacing / 2 <= diag:
                ang = turn + (math.pi / 2) * leg
                step = np.zeros(sim.grid.ndim)
                step[:2] = (leg // 2 + 1) * spacing * np.array([math.cos(ang), math.sin(ang)])
                pts.append(pts[-1] + step)
                leg += 1
            routes.append(sim.domain.project(np.array(pts)))
        return _route_state(sim, routes, v)


@dataclass(frozen=True)
class RandomWalk(_OwnHeading):
    """A correlated random walk at each agent's speed, reproducible from ``seed``.

    Parameters
    ----------
    speed : float or sequence of float, optional
    seed : int, default 0
    turn : float, default 0.5
        Standard deviation of the change of heading per step (of the unit direction
        vector's perturbation); 0 flies straight until a boundary.

    Notes
    -----
    A step that would leave the space is replaced by a fresh uniformly random
    heading (up to 32 tries, else toward the current position's projection). The
    draws of step ``k`` come from ``(seed, k)``, so a resumed run draws the same.
    """

    name: ClassVar[str] = "random"
    #: Results vary with ``seed``: comparisons run replicates.
    randomized: ClassVar[bool] = True
    speed: Speed = None
    seed: int = 0
    turn: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", _check_speed(self.speed))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        object.__setattr__(self, "turn", check_number("turn", self.turn, sign="non-negative"))

    def start(self, sim: Simulation) -> State:
        rng = np.random.default_rng([self.seed, 0])
        return {
            "direction": _unit(rng.normal(size=sim.positions.shape)),
            "speed": agent_speeds(self.name, self.speed, sim),
        }

    def velocities(self, sim: Simulation, state: State) -> NDArray[np.float64]:
        rng = np.random.default_rng([self.seed, sim.steps + 1])
        p = sim.positions
        step = (state["speed"] * sim.options.dt)[:, None]
        direction = _unit(state["direction"] + self.turn * rng.normal(size=p.shape))
        for _ in range(32):
            out = ~sim.domain.contains(p + step * direction)
            if not out.any():
                break
            direction[out] = _unit(rng.normal(size=(int(out.sum()), p.shape[1])))
        state["direction"][...] = direction
        return state["speed"][:, None] * direction


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(norm > 0, norm, 1.0)


def _directions(ndim: int, count: int) -> NDArray[np.float64]:
    """``count`` unit vectors spread evenly: a circle in 2-D, a Fibonacci sphere in 3-D."""
    if ndim == 2:
        turn = 2 * np.pi * np.arange(count) / count
        return np.stack([np.cos(turn), np.sin(turn)], axis=1)
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    r = np.sqrt(1 - z * z)
    a = np.pi * (1 + 5**0.5) * i
    return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)


@dataclass(frozen=True)
class Greedy(_OwnHeading):
    """Each step, move to the point within reach where a search removes the most, of
    those it tries: staying put, a full step along each heading, then a compass search
    around the best of these (a local search: a step it does not try may remove more).

    Parameters
    ----------
    speed : float or sequence of float, optional
    directions : int, default 12
        Headings tried at a full step (besides staying put).
    refine : int, default 4
        Rounds of a shrinking compass search around the best candidate.

    Notes
    -----
    The removal of a team position is the objective ``H`` (the owner rule's
    uncertainty removed by a search there). Agents choose one after the other
    (coordinate ascent: agent i sees the choices of agents 0..i-1), each among the
    points within one step ``speed * dt`` of it, as the domain's ``move`` reaches
    them. With the numba backend, Gaussian sensors and no occlusion, one pass of the
    other agents and one sweep per batch of candidates score them all (equal to a pass
    per candidate to about 1e-13 relative); scores that close to the one they are
    ranked against, the ties of a symmetric scene, are taken again from a pass each, so
    the moves are those of a pass per candidate. Otherwise each candidate costs one pass
    over the grid.
    """

    name: ClassVar[str] = "greedy"
    speed: Speed = None
    directions: int = 12
    refine: int = 4

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", _check_speed(self.speed))
        for key in ("directions", "refine"):
            v = getattr(self, key)
            low = 1 if key == "directions" else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{key} must be an integer >= {low}, got {v!r}")

    def start(self, sim: Simulation) -> State:
        return {"speed": agent_speeds(self.name, self.speed, sim)}

    def velocities(self, sim: Simulation, state: State) -> NDArray[np.float64]:
        p0 = sim.positions
        dt = sim.options.dt
        team = sim.positions.copy()
        units = _directions(p0.shape[1], self.directions)
        seen = sim.visibility()

        def sight_of(i: int, point: NDArray[np.float64]) -> NDArray[np.bool_] | None:
            # Only agent i moves: the others keep the rows of the team's visibility.
            if seen is None:
                return None
            row = sight(sim.domain, point[None], [sim.team[i]])
            assert row is not None  # the domain hides cells: it did for the whole team
            out = seen.copy()
            out[i] = row[0]
            return out

        def removal(i: int, point: NDArray[np.float64]) -> float:
            trial = team.copy()
            trial[i] = point
            return evaluate(
                sim.domain,
                trial,
                sim.team,
                sim.phi,
                search=False,
                backend=sim.options.backend,
                visible=sight_of(i, point),
            ).objective

        batched = can_score_moves(sim.team, backend=sim.options.backend, occluded=seen is not None)
        scorer = MoveScorer(sim.domain, sim.team, sim.phi) if batched else None
        for i in range(p0.shape[0]):
            reach = float(state["speed"][i]) * dt
            raw = np.concatenate([p0[i][None], p0[i] + reach * units])
            cands = sim.domain.move(np.repeat(p0[i][None], len(raw), axis=0), raw)
            # Whether ``score`` below is a pass's own objective, not the scorer's.
            exact = scorer is None
            if scorer is not None:
                # One pass of the others, then one sweep per batch of candidates.
                scorer.prepare(team, i)
                scores = list(scorer(cands))
                top = max(scores)
                near = [k for k, s in enumerate(scores) if _near(s, top)]
                # Candidates the domain moved onto one point tie in both ways alike.
                points = {tuple(cands[k]) for k in near}
                if len(points) > 1:
                    # A tie to rounding (a symmetric scene): a pass decides it, as it
                    # does without the scorer (the others are below all of these).
                    exact_at = {q: removal(i, np.array(q)) for q in points}
                    for k in near:
                        scores[k] = exact_at[tuple(cands[k])]
                    exact = True
            else:
                scores = [removal(i, c) for c in cands]
            k = int(np.argmax(scores))
            best, score = cands[k], scores[k]
            delta = reach * math.sin(math.pi / self.directions) if self.directions > 1 else reach
            for _ in range(self.refine):
                improved = False
                for axis in range(p0.shape[1]):
                    for sign in (1.0, -1.0):
                        trial = best.copy()
                        trial[axis] += sign * delta
                        gap = trial - p0[i]
                        # np.linalg.norm's own expression, without its Python layer.
                        norm = math.sqrt(gap.dot(gap))
                        if norm > reach:
                            trial = p0[i] + gap * (reach / norm)
                        trial = sim.domain.move(p0[i][None], trial[None])[0]
                        if scorer is None:
                            s, s_exact = removal(i, trial), True
                        elif (trial == best).all():
                            continue  # the domain moved it back: the same score, no move
                        else:
                            s, s_exact = float(scorer(trial[None])[0]), False
                            if _near(s, score):
                                # As above: a pass's objectives decide a near-tie.
                                if not exact:
                                    score, exact = removal(i, best), True
                                s, s_exact = removal(i, trial), True
                        if s > score:
                            best, score, exact, improved = trial, s, s_exact, True
                if not improved:
                    delta /= 2
            team[i] = best
            seen = sight_of(i, best)
        return (team - p0) / dt


# How close (relative) two of MoveScorer's scores must be for a pass to rank them: far
# above its differences from a pass's objectives (about 1e-13), far below any
# difference a scene without symmetry has.
_NEAR_TIE = 1e-9


def _near(a: float, b: float) -> bool:
    return abs(a - b) <= _NEAR_TIE * max(abs(a), abs(b))


STRATEGIES.update(
    {
        Lawnmower.name: Lawnmower,
        ExpandingSquare.name: ExpandingSquare,
        RandomWalk.name: RandomWalk,
        Greedy.name: Greedy,
    }
)
