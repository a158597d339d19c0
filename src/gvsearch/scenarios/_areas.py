"""Scenario keys for real search areas: the ``[area]`` table and priors from maps.

``[area]`` (``file``, ``crs``, ``cell``) replaces ``[domain]`` with a GeoJSON polygon
(:meth:`gvsearch.Area.from_geojson`); agents may then give ``lonlat = [lon, lat]``;
``[density]`` gains the kinds ``regions`` (GeoJSON polygons with a ``probability``),
``rings`` (distance rings around a planning point) and ``raster`` (a GeoTIFF, with the
optional ``geo`` extra). Map priors are probabilities of area spread over the cells of
each region or ring, then scaled so that the most likely cell has uncertainty 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, PositiveInt, model_validator

from ..space._area import Area, AreaError
from ..space._domain import Domain

if TYPE_CHECKING:
    from ._scenario import AgentSpec, Scenario

__all__ = [
    "AreaSpec",
    "RasterDensity",
    "RegionsDensity",
    "RingsDensity",
    "SpecError",
    "check_area_agents",
    "density_field",
    "local_agents",
]

Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
# Metres: finite (pydantic's PositiveFloat lets inf through, a ring without an end).
Metres = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Pair = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class SpecError(ValueError):
    """A problem found while building part of a scenario, with the key it belongs to."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _resolve(base_dir: Path, path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else base_dir / p


class AreaSpec(_Model):
    """``[area]``: a GeoJSON ``file`` (relative to the scenario), the ``crs`` to plan in
    (``"auto"``: the UTM zone of the area's centre) and the ``cell`` side in metres."""

    file: str
    crs: str = "auto"
    cell: Metres = 10.0

    def build(self, base_dir: Path) -> Area:
        try:
            return Area.from_geojson(_resolve(base_dir, self.file), crs=self.crs, cell=self.cell)
        except AreaError as exc:
            raise SpecError(f"area.{exc.key}", exc.message) from None


def _area(space: Domain, kind: str) -> Area:
    if not isinstance(space, Area) or space.geo is None:
        raise SpecError("density.kind", f"{kind!r} needs an [area] from a GeoJSON file")
    return space


class RegionsDensity(_Model):
    """Polygons of a GeoJSON ``file`` with a ``probability`` property each: the chance
    that the subject is in that region, spread evenly over its cells in the area;
    ``rest`` is spread over the cells in no region. Overlapping regions add up."""

    kind: Literal["regions"]
    file: str
    rest: Unit = 0.0

    def weights(self, area: Area, base_dir: Path) -> NDArray[np.float64]:
        try:
            feats = area.read_features(_resolve(base_dir, self.file))
        except AreaError as exc:
            raise SpecError("density.file", exc.message) from None
        w = np.zeros(area.grid.shape)
        covered = np.zeros(area.grid.shape, dtype=bool)
        for i, (props, geom) in enumerate(feats):
            p = props.get("probability")
            name = props.get("name", f"feature {i}")
            if isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p <= 1:
                raise SpecError(
                    "density.file",
                    f"feature {i} ({name}): probability must be a number in [0, 1], got {p!r}",
                )
            cells = area.cells_in(geom)
            if not cells.any():
                raise SpecError("density.file", f"feature {i} ({name}) covers no cell of the area")
            w[cells] += p / np.count_nonzero(cells)
            covered |= cells
        rest = area.mask & ~covered
        if self.rest > 0 and rest.any():
            w[rest] += self.rest / np.count_nonzero(rest)
        return w


class RingsDensity(_Model):
    """The lost-person distance-ring model: ``probabilities[k]`` is the chance that the
    subject is between ``radii[k-1]`` and ``radii[k]`` metres (straight line) from the
    planning point (``center`` in local metres or ``center_lonlat``); what is left,
    ``1 - sum(probabilities)``, lies beyond the last ring."""

    kind: Literal["rings"]
    center: Pair | None = None
    center_lonlat: Pair | None = None
    radii: list[Metres] = Field(min_length=1)
    probabilities: list[Unit] = Field(min_length=1)

    @model_validator(mode="after")
    def _shape(self) -> RingsDensity:
        if (self.center is None) == (self.center_lonlat is None):
            raise ValueError("give exactly one of center and center_lonlat")
        if len(self.radii) != len(self.probabilities):
            raise ValueError(
                f"radii has {len(self.radii)} entries and probabilities "
                f"{len(self.probabilities)}; give one probability per ring"
            )
        if any(b <= a for a, b in zip(self.radii, self.radii[1:])):
            raise ValueError(f"radii must increase, got {self.radii}")
        if sum(self.probabilities) > 1 + 1e-9:
            raise ValueError(f"probabilities add up to {sum(self.probabilities):g}, more than 1")
        return self

    def weights(self, area: Area, base_dir: Path) -> NDArray[np.float64]:
        if self.center_lonlat is not None:
            _check_lonlat("density.center_lonlat", self.center_lonlat)
            c = area.from_lonlat([self.center_lonlat])[0]
        else:
            c = np.asarray(self.center, dtype=float)
        cx, cy = area.grid.centers()
        d = np.hypot(cx - c[0], cy - c[1])
        edges = np.r_[0.0, self.radii, np.inf]
        probs = [*self.probabilities, max(0.0, 1.0 - sum(self.probabilities))]
        w = np.zeros(area.grid.shape)
        for lo, hi, p in zip(edges[:-1], edges[1:], probs):
            ring = area.mask & (d > lo) & (d <= hi) if lo > 0 else area.mask & (d <= hi)
            if p > 0 and ring.any():
                w[ring] += p / np.count_nonzero(ring)
        return w


class RasterDensity(_Model):
    """A GeoTIFF (``path``, ``band``) of relative likelihood per unit area, sampled at
    each cell centre (nearest pixel); nodata, NaN and pixels off the raster count 0.
    Needs rasterio (``pip install "gvsearch[geo]"``)."""

    kind: Literal["raster"]
    path: str
    band: PositiveInt = 1

    def weights(self, area: Area, base_dir: Path) -> NDArray[np.float64]:
        try:
            import rasterio
        except ImportError:
            raise SpecError(
                "density.kind", 'raster priors need rasterio: pip install "gvsearch[geo]"'
            ) from None
        from pyproj import CRS, Transformer

        path = _resolve(base_dir, self.path)
        if not path.is_file():
            raise SpecError("density.path", f"file not found: {path}")
        try:
            with rasterio.open(path) as ds:
                if not 1 <= self.band <= ds.count:
                    raise SpecError(
                        "density.band", f"{path} has {ds.count} band(s), got band {self.band}"
                    )
                if ds.crs is None:
                    raise SpecError("density.path", f"{path} has no coordinate reference system")
                values = ds.read(self.band, masked=True).astype(np.float64).filled(np.nan)
                affine, crs = ds.transform, CRS(ds.crs.to_wkt())
        except rasterio.errors.RasterioError as exc:
            raise SpecError("density.path", f"cannot read {path} as a raster: {exc}") from None
        geo = area.geo
        assert geo is not None
        pts = area.grid.points() + np.asarray(geo["origin"])
        to_raster = Transformer.from_crs(geo["crs"], crs, always_xy=True)
        x, y = to_raster.transform(pts[:, 0], pts[:, 1])
        inv = ~affine
        x, y = np.asarray(x), np.asarray(y)
        col = np.floor(inv.a * x + inv.b * y + inv.c).astype(np.int64)
        row = np.floor(inv.d * x + inv.e * y + inv.f).astype(np.int64)
        on = (row >= 0) & (row < values.shape[0]) & (col >= 0) & (col < values.shape[1])
        on &= area.mask.ravel()
        if not on.any():
            raise SpecError("density.path", f"the raster {path} does not overlap the area")
        sample = np.zeros(pts.shape[0])
        sample[on] = values[row[on], col[on]]
        sample = np.nan_to_num(sample, nan=0.0)
        if np.any(sample < 0):
            raise SpecError(
                "density.path", f"{path} holds negative values ({sample.min():g}) inside the area"
            )
        return sample.reshape(area.grid.shape)


MAP_DENSITIES = (RegionsDensity, RingsDensity, RasterDensity)


def density_field(density: Any, space: Domain, base_dir: Path) -> NDArray[np.float64]:
    """The initial density of a scenario on its space; raises SpecError naming the key.

    Map priors are scaled to a peak of 1; every prior must have mass inside an area.
    """
    if isinstance(density, MAP_DENSITIES):
        area = _area(space, density.kind)
        w = density.weights(area, base_dir)
        w[~area.mask] = 0.0
        peak = float(w.max())
        if peak <= 0:
            raise SpecError("density", "the prior has no mass inside the area")
        return w / peak
    field = density.field(space.grid, base_dir)
    mask = space.mask
    if mask is not None and not np.any(field[mask] > 0):
        raise SpecError("density", "the prior has no mass inside the area")
    return field


def _check_lonlat(key: str, lonlat: list[float]) -> None:
    lon, lat = lonlat
    if abs(lat) > 90:
        hint = " (latitude and longitude swapped? give [lon, lat])" if abs(lon) <= 90 else ""
        raise SpecError(key, f"latitude {lat} is beyond ±90 in {lonlat}{hint}")
    if abs(lon) > 180:
        raise SpecError(key, f"longitude {lon} is beyond ±180 in {lonlat}")


def local_agents(space: Domain, agents: list[AgentSpec]) -> list[AgentSpec]:
    """The agents with ``lonlat`` turned into local ``position`` metres of ``space``."""
    out = []
    for i, a in enumerate(agents):
        if a.lonlat is not None:
            key = f"agents[{i}].lonlat"
            if not isinstance(space, Area) or space.geo is None:
                raise SpecError(key, "lonlat needs an [area] from a GeoJSON file")
            _check_lonlat(key, a.lonlat)
            xy = space.from_lonlat([a.lonlat])[0]
            a = a.model_copy(update={"position": [float(v) for v in xy], "lonlat": None})
        out.append(a)
    return out


def check_area_agents(scenario: Scenario, agents: list[AgentSpec]) -> None:
    """Every agent starts at a free point of the scenario's area (SpecError otherwise)."""
    space = scenario.space()
    if not isinstance(space, Area):
        return
    given = scenario.agents if isinstance(scenario.agents, list) else None
    for i, a in enumerate(agents):
        p = np.asarray(a.position, dtype=float)
        if p.shape != (2,) or space.contains(p[None])[0]:
            continue
        if given is None:
            # Random positions are drawn among free points: these were listed.
            raise SpecError(f"agents.positions[{i}]", f"{a.position} is {space.where(p)}")
        key, value = (
            ("lonlat", given[i].lonlat)
            if given[i].lonlat is not None
            else (
                "position",
                a.position,
            )
        )
        raise SpecError(f"agents[{i}].{key}", f"{value} is {space.where(p)}")


def area_space(scenario: Scenario) -> Domain:
    """The scenario's space: the Box of ``[domain]`` or the Area of ``[area]``."""
    from ..space._domain import Box

    if (scenario.domain is None) == (scenario.area is None):
        raise SpecError("domain", "give exactly one of a [domain] box and an [area]")
    if scenario.area is not None:
        return scenario.area.build(scenario._base_dir)
    assert scenario.domain is not None
    return Box(scenario.domain.grid())


def absolute_paths(data: dict[str, Any], base_dir: Path) -> None:
    """Make the area and map-prior file paths of a dumped scenario absolute, in place."""
    if data.get("area"):
        data["area"]["file"] = str(_resolve(base_dir, data["area"]["file"]))
    dens = data.get("density") or {}
    key = {"regions": "file", "raster": "path"}.get(str(dens.get("kind")))
    if key is not None:
        dens[key] = str(_resolve(base_dir, dens[key]))
