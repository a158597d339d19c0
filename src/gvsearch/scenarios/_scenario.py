"""Scenario files: a whole search experiment in one validated TOML document.

A scenario names the domain, the initial uncertainty density, the agents and their
sensors, the strategy and the control law (see ``docs/scenarios.md`` and
``examples/``). :func:`load_scenario` validates a file into a frozen :class:`Scenario`;
every problem is reported as a :class:`ScenarioError` naming the key path and value.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import reprlib
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PositiveInt,
    PrivateAttr,
    StrictBool,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from ..core._backends import Backend
from ..core._sensors import MAX_ALPHA, MAX_RADIUS, GaussianSensor, QuadraticSensor, Sensor
from ..space._domain import Domain
from ..space._grid import Grid
from ..strategies._control import ConstantSpeed, ControlLaw, Proportional, Saturated
from ..strategies._options import SavePhi, SimulationOptions
from ..strategies._simulation import Simulation
from ..strategies._strategy import STRATEGIES, Strategy
from ._areas import (
    AreaSpec,
    RasterDensity,
    RegionsDensity,
    RingsDensity,
    SpecError,
    absolute_paths,
    area_space,
    check_area_agents,
    density_field,
    local_agents,
)

__all__ = ["Scenario", "ScenarioError", "from_dict", "load_scenario"]


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names each offending key and value."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
# Finite everywhere: an infinite time, speed or spread is refused here, by the key, not
# later by the simulation.
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


def _radius(v: float) -> float:
    if v > MAX_RADIUS:
        raise ValueError(
            f"radius must be at most {MAX_RADIUS:g}, got {v:g}; leave it out for a sensor "
            "of unlimited range"
        )
    return v


Radius = Annotated[Positive, AfterValidator(_radius)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Range = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class DomainSpec(_Model):
    """The box Q and its grid: ``lower``, ``upper`` corners and ``cells`` per axis."""

    lower: list[Finite]
    upper: list[Finite]
    cells: list[PositiveInt]

    @model_validator(mode="after")
    def _grid_is_valid(self) -> DomainSpec:
        self.grid()
        return self

    def grid(self) -> Grid:
        return Grid(self.lower, self.upper, self.cells)


class UniformDensity(_Model):
    """The same uncertainty ``value`` everywhere."""

    kind: Literal["uniform"] = "uniform"
    value: Unit = 1.0

    def field(self, grid: Grid, base_dir: Path) -> NDArray[np.float64]:
        return grid.uniform(self.value)


def quadratic_form(diff: NDArray[np.float64], inv: NDArray[np.float64]) -> NDArray[np.float64]:
    """``diff[n] @ inv @ diff[n]`` for each row, shape (n,).

    The same numbers as ``np.einsum("ni,ij,nj->n", diff, inv, diff)`` (its reference in
    the tests), bit for bit: for 3 rows or more einsum adds the terms in this loop's
    order, a few whole-array operations per term, 2.5-5x faster in 2-D (einsum's
    three-operand loop took 0.38 ms per bump on 10^4 cells, two thirds of a learning
    environment's reset); for fewer it orders them otherwise, and is called itself.
    Silent on overflow, as einsum is: an infinite form is a bump that vanishes there.
    """
    if diff.shape[0] < 3:
        return np.einsum("ni,ij,nj->n", diff, inv, diff)
    out = np.zeros(diff.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(inv.shape[0]):
            for j in range(inv.shape[1]):
                out += (diff[:, i] * inv[i, j]) * diff[:, j]
    return out


class MixtureComponent(_Model):
    """One bump ``weight * exp(-0.5 (q - mean)' S^-1 (q - mean))``; S = sigma^2 I or given."""

    mean: list[Finite]
    sigma: Positive | None = None
    covariance: list[list[Finite]] | None = None
    weight: Unit = 1.0

    @model_validator(mode="after")
    def _one_spread(self) -> MixtureComponent:
        if (self.sigma is None) == (self.covariance is None):
            raise ValueError("give exactly one of sigma and covariance")
        if self.covariance is not None:
            cov = np.asarray(self.covariance, dtype=float)
            d = len(self.mean)
            if cov.shape != (d, d):
                raise ValueError(f"covariance must be {d} x {d}, got shape {cov.shape}")
            if not np.allclose(cov, cov.T) or np.any(np.linalg.eigvalsh(cov) <= 0):
                raise ValueError("covariance must be symmetric positive definite")
        return self

    def inverse_covariance(self, ndim: int) -> NDArray[np.float64]:
        if self.covariance is not None:
            return np.linalg.inv(np.asarray(self.covariance, dtype=float))
        return np.eye(ndim) / self.sigma**2  # type: ignore[operator]


class MixtureDensity(_Model):
    """``floor`` plus a sum of Gaussian bumps, clipped into [0, 1]."""

    kind: Literal["gaussian_mixture"]
    components: list[MixtureComponent] = Field(min_length=1)
    floor: Unit = 0.0

    def field(self, grid: Grid, base_dir: Path) -> NDArray[np.float64]:
        pts = grid.points()
        total = np.full(grid.n_cells, self.floor)
        for comp in self.components:
            if len(comp.mean) != grid.ndim:
                raise ValueError(
                    f"a component mean has {len(comp.mean)} coordinates; the domain has "
                    f"{grid.ndim} dimensions"
                )
            diff = pts - np.asarray(comp.mean)
            quad = quadratic_form(diff, comp.inverse_covariance(grid.ndim))
            total += comp.weight * np.exp(-0.5 * quad)
        return np.clip(total, 0.0, 1.0).reshape(grid.shape)


class FileDensity(_Model):
    """A ``.npy`` array of the grid's shape, values in [0, 1]; ``path`` is relative to
    the scenario file."""

    kind: Literal["file"]
    path: str

    def field(self, grid: Grid, base_dir: Path) -> NDArray[np.float64]:
        path = Path(self.path)
        path = path if path.is_absolute() else base_dir / path
        if not path.is_file():
            raise ValueError(f"file not found: {path}")
        shape, dtype = _npy_header(path)
        # Checked from the header, before reading: a crafted shape must not allocate.
        if shape != grid.shape:
            raise ValueError(
                f"{path} holds an array of shape {shape}; domain.cells is {grid.shape}"
            )
        if dtype.kind not in "biuf":
            raise ValueError(
                f"{path} holds {dtype} values; give real numbers (bool, integer or float)"
            )
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise ValueError(f"cannot read {path} as a .npy array: {exc}") from None
        arr = np.asarray(arr, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{path} holds NaN or infinite values")
        if arr.min() < 0 or arr.max() > 1:
            raise ValueError(
                f"{path} holds values in [{arr.min():g}, {arr.max():g}]; uncertainty must "
                "lie in [0, 1]"
            )
        return arr


def _npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """Shape and dtype a ``.npy`` file declares, read without loading the array."""
    fmt = np.lib.format
    try:
        with path.open("rb") as fh:
            version = fmt.read_magic(fh)
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(fh)
    except (OSError, ValueError, EOFError) as exc:
        with path.open("rb") as fh:
            what = "a .npz archive" if fh.read(2) == b"PK" else "not a .npy file"
        raise ValueError(
            f"cannot read {path} as a .npy array ({what}: {exc}); save one array with numpy.save"
        ) from None
    return tuple(shape), dtype


class RandomMixtureDensity(_Model):
    """``components`` Gaussian bumps with random means, spreads and heights, drawn from
    ``seed`` (sweeps give every replicate its own seed), on ``floor``, clipped to [0, 1]."""

    kind: Literal["random_mixture"]
    components: PositiveInt = 3
    sigma: Range = [0.5, 2.0]
    weight: Annotated[list[Unit], Field(min_length=2, max_length=2)] = [0.3, 1.0]
    floor: Unit = 0.1
    seed: int = 0

    @field_validator("sigma", "weight")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if v[0] > v[1] or v[0] < 0:
            raise ValueError(f"a range must be [low, high] with low >= 0, got {v}")
        return v

    def mixture(self, grid: Grid) -> MixtureDensity:
        """The concrete mixture this seed draws."""
        rng = np.random.default_rng(self.seed)
        comps = [
            MixtureComponent(
                mean=(grid.lower + rng.random(grid.ndim) * (grid.upper - grid.lower)).tolist(),
                sigma=max(float(rng.uniform(self.sigma[0], self.sigma[1])), 1e-6),
                weight=float(rng.uniform(self.weight[0], self.weight[1])),
            )
            for _ in range(self.components)
        ]
        return MixtureDensity(kind="gaussian_mixture", components=comps, floor=self.floor)

    def field(self, grid: Grid, base_dir: Path) -> NDArray[np.float64]:
        return self.mixture(grid).field(grid, base_dir)


Density = Annotated[
    UniformDensity
    | MixtureDensity
    | FileDensity
    | RandomMixtureDensity
    | RegionsDensity
    | RingsDensity
    | RasterDensity,
    Field(discriminator="kind"),
]


class GaussianSpec(_Model):
    """``beta = 1 - k exp(-alpha r^2)``, optional range ``radius``; ``half_range`` (the
    distance where detection falls to k/2) instead of ``alpha``."""

    kind: Literal["gaussian"]
    k: Annotated[float, Field(gt=0.0, lt=1.0, allow_inf_nan=False)]
    alpha: Annotated[float, Field(gt=0.0, le=MAX_ALPHA, allow_inf_nan=False)] | None = None
    radius: Radius | None = None
    shifted: bool = False
    half_range: Positive | None = None

    @model_validator(mode="after")
    def _shift_needs_radius(self) -> GaussianSpec:
        if self.shifted and self.radius is None:
            raise ValueError("shifted = true needs a radius")
        return self

    @model_validator(mode="after")
    def _one_reach(self) -> GaussianSpec:
        if (self.alpha is None) == (self.half_range is None):
            raise ValueError("give exactly one of alpha and half_range")
        return self

    def build(self) -> Sensor:
        if self.half_range is not None:
            h, r = self.half_range, self.radius
            return GaussianSensor.from_range(
                k=self.k, half_range=h, radius=r, shifted=self.shifted
            )
        return GaussianSensor(self.k, self.alpha, self.radius, self.shifted)  # type: ignore[arg-type]


class QuadraticSpec(_Model):
    """``f = -r^2`` (deploy only: Lloyd's algorithm)."""

    kind: Literal["quadratic"]
    radius: Radius | None = None

    def build(self) -> Sensor:
        return QuadraticSensor(self.radius)


SensorSpec = Annotated[GaussianSpec | QuadraticSpec, Field(discriminator="kind")]


class AgentSpec(_Model):
    """One agent: where it starts (``position``, or ``lonlat`` in an area), its sensor,
    its own speed limits, and the altitude it flies at (for mission export)."""

    position: list[Finite] | None = None
    lonlat: Range | None = None
    sensor: SensorSpec
    max_speed: Positive | None = None
    speed: Positive | None = None
    altitude: NonNegative | None = None

    @model_validator(mode="after")
    def _one_place(self) -> AgentSpec:
        if (self.position is None) == (self.lonlat is None):
            raise ValueError("give exactly one of position and lonlat")
        return self


class AgentGenerator(_Model):
    """``count`` agents drawn from ``seed``: k and alpha fixed or uniform in a range,
    positions random in the domain (or a sub-box) or given."""

    count: PositiveInt
    seed: int = 0
    k: Finite | Range = 0.8
    alpha: Finite | Range = 0.1
    radius: Radius | None = None
    positions: Literal["random"] | list[list[Finite]] = "random"
    region_lower: list[Finite] | None = None
    region_upper: list[Finite] | None = None
    max_speed: Positive | None = None
    speed: Positive | None = None

    @field_validator("k", "alpha")
    @classmethod
    def _ordered(cls, v: float | list[float]) -> float | list[float]:
        if isinstance(v, list) and v[0] > v[1]:
            raise ValueError(f"a range must be [low, high], got {v}")
        return v

    def expand(self, space: Domain) -> list[AgentSpec]:
        """The agents, drawn from :attr:`seed`; random positions are uniform over the free
        points of ``space`` in the region (rejection sampling: a box keeps every draw)."""
        grid = space.grid
        rng = np.random.default_rng(self.seed)

        def draw(v: float | list[float]) -> NDArray[np.float64]:
            if isinstance(v, list):
                return rng.uniform(v[0], v[1], self.count)
            return np.full(self.count, float(v))

        ks, alphas = draw(self.k), draw(self.alpha)
        if self.positions == "random":
            lo = grid.lower if self.region_lower is None else np.asarray(self.region_lower)
            hi = grid.upper if self.region_upper is None else np.asarray(self.region_upper)
            pos = _free_points(space, rng, lo, hi, self.count)
        else:
            pos = np.asarray(self.positions, dtype=float)
            if pos.shape[0] != self.count:
                raise ValueError(f"positions lists {pos.shape[0]} points for count {self.count}")
        sensor = {"kind": "gaussian", "radius": self.radius}
        return [
            AgentSpec(
                position=[float(x) for x in p],
                sensor={**sensor, "k": float(k), "alpha": float(a)},  # type: ignore[arg-type]
                max_speed=self.max_speed,
                speed=self.speed,
            )
            for p, k, a in zip(pos, ks, alphas)
        ]


#: Batches of candidate points :func:`_free_points` draws before giving up.
FREE_POINT_ROUNDS = 100


def _free_points(
    space: Domain,
    rng: np.random.Generator,
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    count: int,
) -> NDArray[np.float64]:
    """``count`` points uniform over the free points of ``space`` in the box [lo, hi].

    Candidates are drawn uniformly in the box, ``count`` at a time, and those that are
    not free points are dropped; the first batch is the whole answer in a box domain.

    Raises
    ------
    SpecError
        Naming ``agents.region_lower`` when a hundred batches found too few free points.
    """
    found: list[NDArray[np.float64]] = []
    n = 0
    for _ in range(FREE_POINT_ROUNDS):
        batch = lo + rng.random((count, lo.size)) * (hi - lo)
        batch = batch[space.contains(batch)]
        found.append(batch)
        n += batch.shape[0]
        if n >= count:
            return np.concatenate(found)[:count]
    raise SpecError(
        "agents.region_lower",
        f"only {n} of {FREE_POINT_ROUNDS * count} points drawn in [{lo.tolist()}, "
        f"{hi.tolist()}] are free points of {space.describe()}; {count} agents need more "
        "of the region inside the search space",
    )


Agents = Annotated[
    Annotated[list[AgentSpec], Tag("list")] | Annotated[AgentGenerator, Tag("generate")],
    Discriminator(lambda v: "generate" if isinstance(v, dict | AgentGenerator) else "list"),
]


class StrategySpec(_Model):
    """Which strategy, its own parameters, and when it searches and stops.

    Keys that are fields of the named strategy class (a baseline's ``speed``,
    ``seed``, ...) are its parameters; files carry them flat in ``[strategy]``.
    """

    name: str
    tolerance: NonNegative = 0.01
    target: NonNegative = 0.05
    max_time: NonNegative = 500.0
    dt: Positive = 1.0
    max_deploy_steps: PositiveInt | None = None
    detection: Literal["owner", "independent"] = "owner"
    occlusion: StrictBool = False
    params: dict[str, Any] = {}

    @model_validator(mode="before")
    @classmethod
    def _split_params(cls, data: Any) -> Any:
        # Anything else is left to the field validators, which name the key and value.
        if not isinstance(data, dict):
            return data
        name, params = data.get("name"), data.get("params", {})
        if not isinstance(name, str) or name not in STRATEGIES or not isinstance(params, dict):
            return data
        own = {f.name for f in dataclasses.fields(STRATEGIES[name])}  # type: ignore[arg-type]
        data = {k: v for k, v in data.items() if k != "params"}
        moved = {k: data.pop(k) for k in list(data) if k in own}
        return {**data, "params": {**params, **moved}}

    @field_validator("name")
    @classmethod
    def _registered(cls, v: str) -> str:
        if v not in STRATEGIES:
            names = ", ".join(repr(n) for n in STRATEGIES)
            raise ValueError(f"must be one of {names}, got {v!r}")
        return v

    @model_validator(mode="after")
    def _buildable(self) -> StrategySpec:
        self.build()
        return self

    @model_serializer(mode="wrap")
    def _flat(self, handler: Any) -> dict[str, Any]:
        data = handler(self)
        return {**data, **data.pop("params", {})}

    def build(self) -> Strategy:
        """The strategy object (raises ValueError naming a bad parameter)."""
        try:
            return STRATEGIES[self.name](**self.params)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.name} parameters: {exc}") from None


class ControlSpec(_Model):
    """The control law and its parameters."""

    law: Literal["proportional", "saturated", "constant_speed"] = "proportional"
    gain: Positive = 0.5
    max_speed: Positive | None = None
    speed: Positive | None = None
    slow_radius: Positive = 1.0


class OutputSpec(_Model):
    """What ``gvsearch run`` keeps."""

    save_phi: SavePhi = "searches"
    figures: bool = True


class Scenario(_Model):
    """A validated, frozen scenario. Build one with :func:`load_scenario`."""

    name: str | None = None
    description: str | None = None
    domain: DomainSpec | None = None
    area: AreaSpec | None = None
    density: Density = UniformDensity()
    agents: Agents
    strategy: StrategySpec
    control: ControlSpec = ControlSpec()
    output: OutputSpec = OutputSpec()
    backend: Backend = "numba"
    _base_dir: Path = PrivateAttr(default_factory=Path.cwd)
    # load_scenario builds the density to validate it; keep it for the run.
    _density: NDArray[np.float64] | None = PrivateAttr(default=None)
    # The Box of [domain] or the Area of [area], built once (an area reads its file).
    _space: Domain | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo) -> Scenario:
        if info.context and "base_dir" in info.context:
            self._base_dir = info.context["base_dir"]
        grid = self.grid()
        agents = self.agent_list()
        if not agents:
            raise ValueError("agents: at least one agent is needed")
        check_area_agents(self, agents)
        for i, a in enumerate(agents):
            assert a.position is not None  # agent_list places lonlat agents
            if len(a.position) != grid.ndim:
                raise ValueError(
                    f"agents[{i}].position: {a.position} has {len(a.position)} coordinates; "
                    f"the domain has {grid.ndim}"
                )
            p = np.asarray(a.position)
            if not grid.contains(p[None])[0]:
                raise ValueError(
                    f"agents[{i}].position: {a.position} lies outside the domain "
                    f"[{grid.lower.tolist()}, {grid.upper.tolist()}]"
                )
        seen: dict[tuple[float, ...], int] = {}
        for i, a in enumerate(agents):
            assert a.position is not None
            key = tuple(a.position)
            if key in seen:
                raise ValueError(f"agents[{i}].position: {a.position} repeats agents[{seen[key]}]")
            seen[key] = i
        for i, a in enumerate(agents):
            if not a.sensor.build().can_search:
                raise ValueError(f"agents[{i}].sensor: a {a.sensor.kind} sensor cannot search")
        law = self.control.law
        for attr, needed in (("max_speed", "saturated"), ("speed", "constant_speed")):
            if law == needed and getattr(self.control, attr) is None:
                missing = [i for i, a in enumerate(agents) if getattr(a, attr) is None]
                if missing:
                    raise ValueError(
                        f"control.{attr}: the {needed} law needs {attr}, in [control] or on "
                        f"every agent (missing for agents {missing})"
                    )
        # What the run checks of its options, validate checks too.
        try:
            self.options()
        except ValueError as exc:
            raise ValueError(f"strategy: {exc}") from None
        return self

    # ------------------------------------------------------------------ builders

    def agent_list(self) -> list[AgentSpec]:
        """The agents, generated ones drawn from their seed."""
        if isinstance(self.agents, AgentGenerator):
            return self.agents.expand(self.space())
        return local_agents(self.space(), list(self.agents))

    def space(self) -> Domain:
        """The search space: the Box of ``[domain]`` or the Area of ``[area]``."""
        if self._space is None:
            self._space = area_space(self)
        return self._space

    def grid(self) -> Grid:
        return self.space().grid

    def sensors(self) -> list[Sensor]:
        return [a.sensor.build() for a in self.agent_list()]

    def positions(self) -> NDArray[np.float64]:
        return np.array([a.position for a in self.agent_list()], dtype=np.float64)

    def initial_density(self) -> NDArray[np.float64]:
        """The initial uncertainty field (read-only; computed or read once).

        Raises
        ------
        ScenarioError
            Naming ``density`` (or ``density.path``) if it cannot be built.
        """
        if self._density is None:
            try:
                field = density_field(self.density, self.space(), self._base_dir)
            except ValueError as exc:
                key = "density.path" if isinstance(self.density, FileDensity) else "density"
                key, exc = getattr(exc, "key", key), getattr(exc, "message", exc)
                raise ScenarioError(f"{key}: {exc}") from None
            field.flags.writeable = False
            self._density = field
        return self._density

    def control_law(self) -> ControlLaw:
        c = self.control
        agents = self.agent_list()

        def per_agent(attr: str) -> float | list[float]:
            own = [getattr(a, attr) for a in agents]
            if all(v is None for v in own):
                return getattr(c, attr)
            default = getattr(c, attr)
            return [default if v is None else v for v in own]

        if c.law == "saturated":
            return Saturated(c.gain, per_agent("max_speed"))  # type: ignore[arg-type]
        if c.law == "constant_speed":
            return ConstantSpeed(per_agent("speed"), c.slow_radius)  # type: ignore[arg-type]
        return Proportional(c.gain)

    def options(self, **overrides: Any) -> SimulationOptions:
        """The scenario's :class:`~gvsearch.SimulationOptions`; ``overrides`` replace fields."""
        s = self.strategy
        opts = SimulationOptions(
            strategy=s.build(),
            control=self.control_law(),
            dt=s.dt,
            tolerance=s.tolerance,
            target=s.target,
            max_time=s.max_time,
            max_deploy_steps=s.max_deploy_steps,
            save_phi=self.output.save_phi,
            backend=self.backend,
            detection=s.detection,
            occlusion=s.occlusion,
        )
        return opts.replace(**overrides) if overrides else opts

    def simulation(self, **overrides: Any) -> Simulation:
        """A :class:`~gvsearch.Simulation` of this scenario (``overrides``: option fields)."""
        return Simulation(
            self.space(),
            self.positions(),
            self.sensors(),
            self.initial_density(),
            options=self.options(**overrides),
        )

    def resolved(self) -> Scenario:
        """The same scenario with generated agents written out and defaults filled in."""
        data = self.model_dump(mode="json")
        data["agents"] = [a.model_dump(mode="json") for a in self.agent_list()]
        if isinstance(self.density, FileDensity):
            p = Path(self.density.path)
            data["density"]["path"] = str(p if p.is_absolute() else (self._base_dir / p))
        absolute_paths(data, self._base_dir)
        return from_dict(data, base_dir=self._base_dir)

    def to_toml(self) -> str:
        """TOML text of :meth:`resolved` that :func:`load_scenario` reads back."""
        return dump_toml(_drop_none(self.resolved().model_dump(mode="json")))


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _toml_string(k)


def _toml_string(text: str) -> str:
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def dump_toml(data: dict[str, Any]) -> str:
    """TOML text laid out like the hand-written examples: scalars first, one ``[table]``
    per sub-table, ``[[name]]`` for lists of tables, inline arrays and inline tables
    below that."""
    head, tables = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            body = "\n".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
            tables.append(f"[{_toml_key(key)}]\n{body}\n")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                body = "\n".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in item.items())
                tables.append(f"[[{_toml_key(key)}]]\n{body}\n")
        else:
            head.append(f"{_toml_key(key)} = {_toml_value(value)}")
    return "\n".join(["\n".join(head) + "\n" if head else "", *tables]).lstrip("\n")


def _drop_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


_TAGS = {
    "list",
    "generate",
    "gaussian",
    "quadratic",
    "uniform",
    "gaussian_mixture",
    "file",
    "random_mixture",
    "regions",
    "rings",
    "raster",
}


def _key_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _TAGS or str(part).startswith(("function-", "list[", "union[")):
            continue
        else:
            out += f".{part}" if out else str(part)
    return out


# Values in messages: short, so a bad table is quoted by its start, not in full.
_SHORT = reprlib.Repr()
_SHORT.maxstring, _SHORT.maxother, _SHORT.maxlevel, _SHORT.maxdict, _SHORT.maxlist = (
    40,
    40,
    2,
    3,
    4,
)


def _known_keys() -> set[str]:
    """Every key any scenario table accepts (for 'did you mean' hints)."""
    keys: set[str] = set()
    for obj in globals().values():
        if isinstance(obj, type) and issubclass(obj, BaseModel) and obj is not BaseModel:
            keys.update(obj.model_fields)
    return keys


def format_validation_error(exc: ValidationError) -> str:
    """One line per problem: ``key.path: what is wrong (got value)``."""
    lines = []
    for err in exc.errors():
        key = _key_path(tuple(err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
            name = str(err["loc"][-1]) if err["loc"] else ""
            close = difflib.get_close_matches(name, sorted(_known_keys()), n=1, cutoff=0.7)
            if close:
                msg += f" (did you mean `{close[0]}`?)"
        elif err["type"] == "missing":
            msg = "required key is missing"
        text = f"{key}: {msg}" if key else msg
        if err["type"] not in ("value_error", "missing", "assertion_error") and "input" in err:
            text += f" (got {_SHORT.repr(err['input'])})"
        lines.append(text)
    return "\n".join(dict.fromkeys(lines))


def from_dict(data: dict[str, Any], *, base_dir: str | os.PathLike[str] | None = None) -> Scenario:
    """Validate a scenario given as a dictionary (the parsed TOML)."""
    base = Path.cwd() if base_dir is None else Path(base_dir).resolve()
    try:
        scenario = Scenario.model_validate(data, context={"base_dir": base})
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(exc)) from None
    scenario._base_dir = base
    return scenario


def read_toml(path: Path, what: str, error: type[ValueError]) -> dict[str, Any]:
    """Parse a TOML file, raising ``error`` with a readable message if it cannot."""
    if not path.is_file():
        raise error(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{path} nests arrays or tables too deeply to read") from None
    except UnicodeDecodeError:
        raise error(f"{path} is not a UTF-8 text file") from None


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        If the file is missing, is not TOML, or any key is wrong; the message names
        the key path and the value.
    """
    p = Path(path)
    data = read_toml(p, "scenario", ScenarioError)
    scenario = from_dict(data, base_dir=p.parent)
    scenario.initial_density()  # a missing or malformed density file is a scenario error
    return scenario
