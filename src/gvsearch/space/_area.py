"""Search areas from maps: polygons with keep-out holes, in metres, from GeoJSON or by hand.

An :class:`Area` is a :class:`~gvsearch.space.Domain` whose free points are the interior
of a polygon (or multipolygon) with holes. Its grid is the polygon's bounding box cut
into square cells of ``cell`` metres; a cell belongs to the search space when its centre
is free (``shapely.contains_xy``). Geographic areas keep their projection: local
coordinates are projected metres minus an origin, ``x = E - E0``, ``y = N - N0``, and
:attr:`Area.geo` says which CRS and origin (``summary.json`` records it as ``"geo"``).

Motion leaves the paper's convex ``Q`` behind: an agent heading for a point it cannot
see in a straight line follows the shortest free path on the 8-connected graph of free
cell centres (only edges whose segment stays inside the polygon), and every recorded
position is visible from the one before, so no straight segment between consecutive
positions enters a hole or leaves the area (``docs/areas.md``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._domain import Domain
from ._grid import Grid

__all__ = ["Area", "AreaError", "local_to_lonlat", "lonlat_to_local"]

#: How far inside the polygon :meth:`Area.project` puts points, as a fraction of a cell:
#: far enough that rounding never lands them on the boundary, too small to matter.
PROJECT_MARGIN = 1e-3
#: Half-width, in cells, of the window searched for graph nodes visible from a point.
NODE_WINDOW = 2
# The eight neighbours of a cell, each pair of cells listed once.
_OFFSETS = ((1, 0), (0, 1), (1, 1), (1, -1))


class AreaError(ValueError):
    """An area that cannot be built; ``key`` names the argument at fault.

    Attributes
    ----------
    key : str
        ``"file"``, ``"crs"`` or ``"cell"`` (the scenario file reports ``area.<key>``).
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


@dataclass(frozen=True)
class KeepOut:
    """A named place agents may neither enter nor search, in local metres."""

    name: str
    geometry: Any


def _shapely() -> Any:
    import shapely

    return shapely


def explain_validity(geom: Any) -> str:
    """shapely's reason why a geometry is not valid, with the offending point."""
    from shapely.validation import explain_validity as explain

    return str(explain(geom))


class Area(Domain):
    """A polygon search area with keep-out holes, gridded in square cells.

    Parameters
    ----------
    geometry : shapely Polygon or MultiPolygon
        The free region in local metres (holes are keep-out zones).
    cell : float
        Cell side in metres.
    geo : dict, optional
        ``{"crs": str, "origin": [E0, N0]}`` when the local coordinates are projected
        metres minus ``origin`` in ``crs``; None for an area drawn in local metres.
    keep_out : sequence of KeepOut, optional
        The named keep-out zones, for messages and ``area.geojson``.

    Notes
    -----
    Build areas with :meth:`from_polygon` or :meth:`from_geojson`.

    Examples
    --------
    >>> import gvsearch as gv
    >>> area = gv.Area.from_polygon([(0, 0), (100, 0), (100, 60), (0, 60)],
    ...                             holes=[[(40, 20), (60, 20), (60, 40), (40, 40)]], cell=5.0)
    >>> area.grid.shape, area.n_cells
    ((20, 12), 224)
    >>> area.contains([[50.0, 30.0], [10.0, 10.0]]).tolist()
    [False, True]
    """

    def __init__(
        self,
        geometry: Any,
        *,
        cell: float,
        geo: dict[str, Any] | None = None,
        keep_out: Sequence[KeepOut] = (),
    ) -> None:
        shapely = _shapely()
        cell = _check_cell(cell)
        if geometry is None or shapely.is_empty(geometry) or geometry.area <= 0:
            raise AreaError("file", "the area is empty (no polygon with a positive area)")
        if geometry.geom_type not in ("Polygon", "MultiPolygon"):
            raise AreaError("file", f"the area must be polygons, got a {geometry.geom_type}")
        if not shapely.is_valid(geometry):
            raise AreaError("file", f"the area polygon is not valid: {explain_validity(geometry)}")
        x0, y0, x1, y1 = geometry.bounds
        if cell * cell > geometry.area or cell > min(x1 - x0, y1 - y0):
            raise AreaError(
                "cell",
                f"a cell of {cell:g} m is larger than the area ({x1 - x0:.4g} m x "
                f"{y1 - y0:.4g} m, {geometry.area:.4g} m²)",
            )
        shape = (max(1, math.ceil((x1 - x0) / cell)), max(1, math.ceil((y1 - y0) / cell)))
        lower = np.array([x0, y0])
        self.grid = Grid(lower, lower + cell * np.asarray(shape), shape)
        self.cell = cell
        self.geometry = geometry
        self.keep_out = tuple(keep_out)
        self._geo = None
        if geo is not None:
            self._geo = {"crs": str(geo["crs"]), "origin": [float(v) for v in geo["origin"]]}
        shapely.prepare(geometry)
        cx, cy = self.grid.centers()
        mask = shapely.contains_xy(geometry, *np.broadcast_arrays(cx, cy))
        if not mask.any():
            raise AreaError(
                "cell",
                f"no cell centre of {cell:g} m cells falls inside the area; use smaller cells",
            )
        mask.flags.writeable = False
        self._mask = mask

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_polygon(
        cls,
        exterior: ArrayLike,
        holes: Sequence[ArrayLike] = (),
        *,
        cell: float,
    ) -> Area:
        """An area in local metres: one exterior ring and keep-out holes.

        Parameters
        ----------
        exterior : array_like of shape (n, 2)
            Vertices of the outline (closing the ring is optional).
        holes : sequence of array_like of shape (m, 2)
            Keep-out rings inside the outline.
        cell : float
            Cell side, in the same units (metres).
        """
        shapely = _shapely()
        ring = _ring("exterior", exterior)
        rings = [_ring(f"holes[{i}]", h) for i, h in enumerate(holes)]
        outline = shapely.Polygon(ring)
        _check_valid("exterior", outline)
        keep = []
        for i, h in enumerate(rings):
            poly = shapely.Polygon(h)
            _check_valid(f"holes[{i}]", poly)
            keep.append(KeepOut(f"hole {i}", poly))
        region = outline
        if keep:
            region = shapely.difference(outline, shapely.union_all([k.geometry for k in keep]))
        return cls(region, cell=cell, keep_out=keep)

    @classmethod
    def from_geojson(
        cls, path: str | os.PathLike[str], *, crs: str = "auto", cell: float = 10.0
    ) -> Area:
        """An area from a GeoJSON file, projected to metres.

        Parameters
        ----------
        path : path
            A Polygon or MultiPolygon (holes are keep-out zones), a Feature, or a
            FeatureCollection whose features carry ``"role": "area"`` or
            ``"role": "keep_out"`` (and optionally a ``"name"``). Coordinates are
            lon/lat (WGS 84, RFC 7946) unless the file has a legacy ``"crs"`` member.
        crs : str, default "auto"
            The projected CRS to plan in (anything ``pyproj.CRS`` accepts, in metres);
            ``"auto"``: the UTM zone of the area's centre (or the file's own CRS when
            that is projected).
        cell : float, default 10.0
            Cell side in metres.

        Raises
        ------
        AreaError
            Naming ``file``, ``crs`` or ``cell``: an unreadable file, invalid or empty
            polygons (with shapely's reason), latitude and longitude swapped, a CRS that
            is not projected, cells larger than the area.
        """
        import pyproj
        import shapely

        cell = _check_cell(cell)
        doc = _read_json(Path(path))
        src = _source_crs(doc)
        parts = _features(doc)
        geographic = src.is_geographic
        areas: list[tuple[str, Any]] = []
        keep: list[tuple[str, Any]] = []
        for role, name, geom in parts:
            if geographic:
                _check_lonlat(name, geom)
            _check_valid(name, geom)
            (areas if role == "area" else keep).append((name, geom))
        if not areas:
            raise AreaError("file", 'no feature has "role": "area"')
        dst = _target_crs(crs, src, shapely.union_all([g for _, g in areas]))
        fwd = pyproj.Transformer.from_crs(src, dst, always_xy=True)
        outline = shapely.union_all([_transform(fwd, g) for _, g in areas])
        x0, y0 = outline.bounds[:2]
        origin = [float(math.floor(x0)), float(math.floor(y0))]

        def local(g: Any) -> Any:
            return shapely.transform(_transform(fwd, g), lambda xy: xy - np.asarray(origin))

        region = shapely.union_all([local(g) for _, g in areas])
        keep_out = [KeepOut(name, local(g)) for name, g in keep]
        if keep_out:
            region = shapely.difference(region, shapely.union_all([k.geometry for k in keep_out]))
        if shapely.is_empty(region) or region.area <= 0:
            raise AreaError("file", "nothing is left of the area once the keep-out zones are cut")
        if region.geom_type == "GeometryCollection":
            region = shapely.MultiPolygon(
                [p for p in shapely.get_parts(region) if p.geom_type == "Polygon"]
            )
        geo = {"crs": dst.to_string(), "origin": origin}
        return cls(region, cell=cell, geo=geo, keep_out=keep_out)

    # ------------------------------------------------------------------ Domain

    @property
    def mask(self) -> NDArray[np.bool_]:
        """Cells whose centre is a free point, shape ``grid.shape`` (read-only)."""
        return self._mask

    @property
    def geo(self) -> dict[str, Any] | None:
        """``{"crs": str, "origin": [E0, N0]}`` for a geographic area, else None."""
        return None if self._geo is None else dict(self._geo)

    def __repr__(self) -> str:
        where = "" if self._geo is None else f", crs={self._geo['crs']!r}"
        return f"Area({self.n_cells} cells of {self.cell:g} m{where})"

    def describe(self) -> str:
        return "the area"

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        p = _points(points)
        return np.asarray(_shapely().contains_xy(self.geometry, p[:, 0], p[:, 1]), dtype=bool)

    def where(self, point: ArrayLike) -> str:
        """Why a point is not free: ``"inside keep-out zone 'NAME'"`` or ``"outside the area"``."""
        shapely = _shapely()
        pt = shapely.Point(*np.asarray(point, dtype=float)[:2])
        for k in self.keep_out:
            if shapely.covers(k.geometry, pt):
                return f"inside keep-out zone {k.name!r}"
        if shapely.contains(self.geometry, pt):
            return "inside the area"
        return "outside the area (or on its edge)"

    @cached_property
    def _inner(self) -> Any:
        # The area shrunk by a hair: its nearest point to anything is strictly inside.
        shapely = _shapely()
        inner = shapely.buffer(self.geometry, -PROJECT_MARGIN * self.cell)
        shapely.prepare(inner)
        return inner

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Each point moved to the nearest free point (a hair inside the boundary)."""
        shapely = _shapely()
        p = _points(points).copy()
        out = ~self.contains(p)
        if out.any():
            lines = shapely.shortest_line(self._inner, shapely.points(p[out]))
            near = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 0]
            missed = ~self.contains(near)
            if missed.any():  # a sliver the shrinking removed: the nearest free cell centre
                idx = self._nodes.tree.query(p[out][missed])[1]
                near[missed] = self._nodes.xy[idx]
            p[out] = near
        return p

    def targets(self, centroids: ArrayLike, labels: NDArray[np.integer]) -> NDArray[np.float64]:
        """Where agents head: their centroid, or, where it is not free, the free point of
        the agent's own cell nearest to it (cell centres stand for the cell's points).

        An agent that owns no cell keeps the projection of its centroid.
        """
        c = _points(centroids).copy()
        bad = np.flatnonzero(~self.contains(c))
        if bad.size:
            pts = self._nodes.xy
            own = labels[self._nodes.index]
            for i in bad:
                mine = pts[own == i]
                if mine.size:
                    c[i] = mine[np.argmin(np.sum((mine - c[i]) ** 2, axis=1))]
                else:
                    c[i] = self.project(c[i : i + 1])[0]
        return c

    def move(
        self, start: ArrayLike, end: ArrayLike, *, toward: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Where agents arrive that travel ``|end - start|`` along the shortest free path
        to ``toward`` (default ``end``; a goal that is not free is projected first).

        The arrival point is visible from ``start``: the straight segment between them
        lies in the area's interior. An agent whose goal is out of its reach (another
        piece of a split area) heads for the reachable cell nearest to the goal.
        """
        s = _points(start)
        e = _points(end)
        budget = np.linalg.norm(e - s, axis=1)
        goal = self.project(e if toward is None else _points(toward))
        out = s.copy()
        gap = np.linalg.norm(goal - s, axis=1)
        live = np.flatnonzero((budget > 0) & (gap > 0))
        if live.size == 0:
            return out
        seen = self._visible(s[live], goal[live])
        for i in live[seen]:
            out[i] = s[i] + (goal[i] - s[i]) * min(1.0, budget[i] / gap[i])
        routed = live[~seen]
        if routed.size:
            out[routed] = self._route(s[routed], goal[routed], budget[routed])
        return out

    # ------------------------------------------------------------------ geometry

    def _visible(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether each segment a[k]-b[k] lies in the area's interior."""
        shapely = _shapely()
        same = np.all(a == b, axis=1)
        ok = np.zeros(a.shape[0], dtype=bool)
        if same.any():
            ok[same] = shapely.contains_xy(self.geometry, a[same, 0], a[same, 1])
        if (~same).any():
            lines = shapely.linestrings(np.stack([a[~same], b[~same]], axis=1))
            ok[~same] = shapely.contains_properly(self.geometry, lines)
        return ok

    @cached_property
    def _nodes(self) -> _Nodes:
        return _Nodes(self)

    def _near_nodes(self, p: NDArray[np.float64]) -> NDArray[np.int64]:
        """Graph nodes within :data:`NODE_WINDOW` cells of ``p`` that ``p`` can see."""
        nodes = self._nodes
        ij = np.floor((p - self.grid.lower) / self.cell).astype(np.int64)
        r = np.arange(-NODE_WINDOW, NODE_WINDOW + 1)
        ii = np.clip(ij[0] + r, 0, self.grid.shape[0] - 1)
        jj = np.clip(ij[1] + r, 0, self.grid.shape[1] - 1)
        cand = np.unique(nodes.id_of[np.ix_(ii, jj)].ravel())
        cand = cand[cand >= 0]
        if cand.size == 0:
            return cand
        ok = self._visible(np.repeat(p[None], cand.size, axis=0), nodes.xy[cand])
        return cand[ok]

    def _route(
        self, s: NDArray[np.float64], goal: NDArray[np.float64], budget: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        from scipy.sparse.csgraph import dijkstra

        nodes = self._nodes
        roots = np.full(s.shape[0], -1, dtype=np.int64)
        for k in range(s.shape[0]):
            near = self._near_nodes(goal[k])
            if near.size:
                roots[k] = near[np.argmin(np.sum((nodes.xy[near] - goal[k]) ** 2, axis=1))]
        out = s.copy()
        uniq = np.unique(roots[roots >= 0])
        dist, pred = (
            dijkstra(nodes.graph, directed=False, indices=uniq, return_predecessors=True)
            if uniq.size
            else (np.empty((0, nodes.n)), np.empty((0, nodes.n), dtype=np.int32))
        )
        for k in range(s.shape[0]):
            starts = self._near_nodes(s[k])
            if starts.size == 0:
                continue  # nothing visible within reach: stay (cannot happen on free cells)
            if roots[k] >= 0:
                row = int(np.searchsorted(uniq, roots[k]))
                d, tree, g = dist[row], pred[row], goal[k]
                total = np.linalg.norm(nodes.xy[starts] - s[k], axis=1) + d[starts]
                if np.isfinite(total).any():
                    first = int(starts[np.argmin(total)])
                    out[k] = self._walk(s[k], first, tree, g, budget[k])
                    continue
            # The goal is out of reach: head for the reachable node nearest to it.
            d0, p0 = dijkstra(
                nodes.graph,
                directed=False,
                indices=starts,
                min_only=True,
                return_predecessors=True,
            )
            reach = np.flatnonzero(np.isfinite(d0))
            near = reach[np.argmin(np.sum((nodes.xy[reach] - goal[k]) ** 2, axis=1))]
            path = [int(near)]
            while p0[path[-1]] >= 0:
                path.append(int(p0[path[-1]]))
            tree = np.full(nodes.n, -9999, dtype=np.int64)
            for a, b in zip(path[1:], path[:-1]):
                tree[a] = b
            out[k] = self._walk(s[k], path[-1], tree, nodes.xy[near], budget[k])
        return out

    def _walk(
        self,
        s: NDArray[np.float64],
        first: int,
        tree: NDArray[np.integer],
        goal: NDArray[np.float64],
        budget: float,
    ) -> NDArray[np.float64]:
        """Travel ``budget`` from ``s`` along ``s -> first -> tree[first] -> ... -> goal``;
        the furthest point reached that ``s`` can still see."""
        xy = self._nodes.xy
        pts = [s, xy[first]]
        length = float(np.linalg.norm(xy[first] - s))
        node = first
        while length < budget and tree[node] >= 0:
            node = int(tree[node])
            length += float(np.linalg.norm(xy[node] - pts[-1]))
            pts.append(xy[node])
        if length < budget:
            length += float(np.linalg.norm(goal - pts[-1]))
            pts.append(goal)
        path = np.asarray(pts)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.r_[0.0, np.cumsum(seg)]
        j = int(np.searchsorted(cum, budget, side="right")) - 1
        if j >= len(seg):
            stop = path[-1]
        else:
            t = (budget - cum[j]) / seg[j] if seg[j] > 0 else 0.0
            stop = path[j] + t * (path[j + 1] - path[j])
        if self._visible(s[None], stop[None])[0]:
            return stop
        # Cut the corner no further than the last path vertex still in sight.
        upto = min(j, len(path) - 1)
        seen = self._visible(np.repeat(s[None], upto, axis=0), path[1 : upto + 1])
        hits = np.flatnonzero(seen)
        return path[1 + hits[-1]] if hits.size else s

    # ------------------------------------------------------------------ geography

    @property
    def geodesic_area(self) -> float | None:
        """The free region's area on the WGS 84 ellipsoid in m² (None: local area)."""
        if self._geo is None:
            return None
        from pyproj import Geod

        lonlat = _shapely().transform(self.geometry, lambda xy: local_to_lonlat(self._geo, xy))
        area, _ = Geod(ellps="WGS84").geometry_area_perimeter(lonlat)
        return abs(float(area))

    def to_lonlat(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Local metres to (lon, lat) degrees, shape (n, 2); needs a geographic area."""
        if self._geo is None:
            raise ValueError("this area is in local metres: it has no longitude and latitude")
        return local_to_lonlat(self._geo, xy)

    def from_lonlat(self, lonlat: ArrayLike) -> NDArray[np.float64]:
        """(lon, lat) degrees to local metres, shape (n, 2); needs a geographic area."""
        if self._geo is None:
            raise ValueError("this area is in local metres: it has no longitude and latitude")
        return lonlat_to_local(self._geo, lonlat)

    def read_features(self, path: str | os.PathLike[str]) -> list[tuple[dict[str, Any], Any]]:
        """The polygon features of a GeoJSON file in this area's local metres.

        Returns
        -------
        list of (properties, shapely geometry)
            One entry per Polygon or MultiPolygon feature, in file order.

        Raises
        ------
        AreaError
            With ``key="file"``: unreadable file, invalid polygons, swapped lon/lat,
            or a geographic file for an area in local metres.
        """
        shapely = _shapely()
        doc = _read_json(Path(path))
        src = _source_crs(doc)
        if self._geo is None:
            raise AreaError(
                "file", "this area is in local metres; map features need a geographic area"
            )
        feats = doc.get("features") if doc.get("type") == "FeatureCollection" else [doc]
        if not isinstance(feats, list) or not feats:
            raise AreaError("file", f"{path} has no features")
        fwd = _transformer_from(src, self._geo["crs"])
        origin = np.asarray(self._geo["origin"])
        out = []
        for i, f in enumerate(feats):
            if not isinstance(f, dict):
                raise AreaError("file", f"feature {i} is not a GeoJSON object")
            props = f.get("properties") or {}
            name = str(props.get("name", f"feature {i}"))
            geom = _geometry(name, f.get("geometry") if f.get("type") == "Feature" else f)
            if src.is_geographic:
                _check_lonlat(name, geom)
            _check_valid(name, geom)
            local = shapely.transform(_transform(fwd, geom), lambda xy: xy - origin)
            out.append((dict(props), local))
        return out

    def cells_in(self, geometry: Any) -> NDArray[np.bool_]:
        """Cells of the search space whose centre lies in ``geometry`` (local metres)."""
        shapely = _shapely()
        shapely.prepare(geometry)
        cx, cy = self.grid.centers()
        return shapely.contains_xy(geometry, *np.broadcast_arrays(cx, cy)) & self._mask

    def to_geojson(self) -> dict[str, Any]:
        """The area as an RFC 7946 FeatureCollection in lon/lat.

        One feature with ``"role": "area"`` (the free region, holes included) and one
        ``"role": "keep_out"`` feature per keep-out zone; reading it back with
        :meth:`from_geojson` gives the same region.
        """
        shapely = _shapely()
        from shapely.geometry import mapping
        from shapely.geometry.polygon import orient

        def lonlat(g: Any) -> dict[str, Any]:
            g = shapely.transform(g, self.to_lonlat)
            polys = [orient(p, 1.0) for p in shapely.get_parts(g) if p.geom_type == "Polygon"]
            one = polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)
            return mapping(one)

        feats = [
            {"type": "Feature", "properties": {"role": "area"}, "geometry": lonlat(self.geometry)}
        ]
        for k in self.keep_out:
            feats.append(
                {
                    "type": "Feature",
                    "properties": {"role": "keep_out", "name": k.name},
                    "geometry": lonlat(k.geometry),
                }
            )
        return {"type": "FeatureCollection", "features": feats}


class _Nodes:
    """The graph of free cell centres: 8-neighbours joined where the segment is free."""

    def __init__(self, area: Area) -> None:
        import shapely
        from scipy.sparse import coo_matrix
        from scipy.spatial import cKDTree

        mask = area.mask
        self.index = np.nonzero(mask)
        self.n = int(self.index[0].size)
        self.id_of = np.full(mask.shape, -1, dtype=np.int64)
        self.id_of[self.index] = np.arange(self.n)
        ax = area.grid.axes
        self.xy = np.column_stack([ax[0][self.index[0]], ax[1][self.index[1]]])
        self.tree = cKDTree(self.xy)
        rows, cols, w = [], [], []
        nx, ny = mask.shape
        for dx, dy in _OFFSETS:
            # a: cells (i, j) with a neighbour (i + dx, j + dy) on the grid; b: those neighbours.
            a = self.id_of[max(0, -dx) : nx - max(0, dx), max(0, -dy) : ny - max(0, dy)]
            b = self.id_of[max(0, dx) : nx + min(0, dx), max(0, dy) : ny + min(0, dy)]
            keep = (a >= 0) & (b >= 0)
            a, b = a[keep], b[keep]
            lines = shapely.linestrings(np.stack([self.xy[a], self.xy[b]], axis=1))
            free = shapely.contains_properly(area.geometry, lines)
            rows.append(a[free])
            cols.append(b[free])
            w.append(np.full(int(free.sum()), area.cell * math.hypot(dx, dy)))
        r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        self.graph = coo_matrix((v, (r, c)), shape=(self.n, self.n)).tocsr()


# ---------------------------------------------------------------------- helpers


def _check_cell(cell: object) -> float:
    try:
        c = float(cell)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise AreaError("cell", f"must be a number of metres, got {cell!r}") from None
    if not math.isfinite(c) or c <= 0:
        raise AreaError("cell", f"must be a positive number of metres, got {cell!r}")
    return c


def _points(points: ArrayLike) -> NDArray[np.float64]:
    p = np.array(points, dtype=np.float64, ndmin=2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (n, 2), got {np.shape(points)}")
    return p


def _ring(name: str, coords: ArrayLike) -> NDArray[np.float64]:
    try:
        r = np.array(coords, dtype=np.float64)
    except (TypeError, ValueError):
        msg = f"{name} must be a list of [x, y] points, got {coords!r}"
        raise AreaError("file", msg) from None
    if r.ndim != 2 or r.shape[1] != 2 or not np.all(np.isfinite(r)):
        raise AreaError("file", f"{name} must be a list of finite [x, y] points")
    if len(np.unique(r, axis=0)) < 3:
        raise AreaError("file", f"{name} is empty: a ring needs 3 distinct points")
    return r


def _check_valid(name: str, geom: Any) -> None:
    shapely = _shapely()
    if not shapely.is_empty(geom) and not shapely.is_valid(geom):
        raise AreaError("file", f"{name} is not a valid polygon: {explain_validity(geom)}")
    if shapely.is_empty(geom) or geom.area <= 0:
        raise AreaError("file", f"{name} is an empty polygon (no area)")


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise AreaError("file", f"file not found: {path}")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AreaError("file", f"{path} is not GeoJSON: {exc}") from None
    if not isinstance(doc, dict) or "type" not in doc:
        raise AreaError("file", f"{path} is not GeoJSON: no object with a 'type'")
    return doc


def _source_crs(doc: dict[str, Any]) -> Any:
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    legacy = doc.get("crs")
    if legacy is None:
        return CRS("OGC:CRS84")
    try:
        return CRS(legacy["properties"]["name"])
    except (CRSError, KeyError, TypeError):
        raise AreaError("file", f"the file's crs member is not a CRS: {legacy!r}") from None


def _target_crs(crs: str, src: Any, lonlat_or_src: Any) -> Any:
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    if crs == "auto":
        if src.is_projected:
            return src
        lon, lat = np.asarray(lonlat_or_src.centroid.coords[0])
        zone = int((lon + 180.0) // 6.0) % 60 + 1
        return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)
    try:
        dst = CRS(crs)
    except CRSError:
        raise AreaError("crs", f"not a CRS pyproj knows: {crs!r}") from None
    unit = dst.axis_info[0].unit_name if dst.axis_info else ""
    if not dst.is_projected or unit not in ("metre", "meter"):
        raise AreaError("crs", f"must be a projected CRS in metres, got {crs!r} ({dst.name})")
    return dst


def _features(doc: dict[str, Any]) -> list[tuple[str, str, Any]]:
    """(role, name, shapely geometry in file coordinates) for each polygon feature."""
    kind = doc.get("type")
    if kind == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list) or not feats:
            raise AreaError("file", "the FeatureCollection has no features")
    elif kind == "Feature":
        feats = [doc]
    elif kind in ("Polygon", "MultiPolygon"):
        feats = [{"type": "Feature", "geometry": doc, "properties": {"role": "area"}}]
    else:
        raise AreaError("file", f"expected a Polygon, MultiPolygon or features, got type {kind!r}")
    out = []
    for i, f in enumerate(feats):
        props = (f.get("properties") if isinstance(f, dict) else None) or {}
        role = props.get("role", "area")
        name = str(props.get("name", f"feature {i}"))
        if role not in ("area", "keep_out"):
            raise AreaError(
                "file", f"feature {i} ({name}): role must be 'area' or 'keep_out', got {role!r}"
            )
        geom = _geometry(name, f.get("geometry") if isinstance(f, dict) else None)
        out.append((role, name, geom))
    return out


def _geometry(name: str, g: Any) -> Any:
    from shapely.geometry import shape

    if not isinstance(g, dict) or g.get("type") not in ("Polygon", "MultiPolygon"):
        got = g.get("type") if isinstance(g, dict) else g
        raise AreaError("file", f"{name}: geometry must be a Polygon or MultiPolygon, got {got!r}")
    coords = g.get("coordinates")
    if not coords:
        raise AreaError("file", f"{name} is an empty polygon (no coordinates)")
    try:
        geom = shape(g)
    except (ValueError, TypeError, IndexError, AttributeError) as exc:
        raise AreaError("file", f"{name}: cannot read its coordinates: {exc}") from None
    return geom


def _check_lonlat(name: str, geom: Any) -> None:
    xy = _shapely().get_coordinates(geom)
    lon, lat = xy[:, 0], xy[:, 1]
    if np.any(np.abs(lat) > 90):
        k = int(np.argmax(np.abs(lat)))
        hint = " (latitude and longitude swapped? GeoJSON is [lon, lat])"
        where = f"[{float(lon[k])}, {float(lat[k])}]"
        raise AreaError(
            "file",
            f"{name}: latitude {float(lat[k])} is beyond ±90 at {where}"
            + (hint if abs(lon[k]) <= 90 else ""),
        )
    if np.any(np.abs(lon) > 180):
        k = int(np.argmax(np.abs(lon)))
        raise AreaError("file", f"{name}: longitude {float(lon[k])} is beyond ±180")


def _transform(transformer: Any, geom: Any) -> Any:
    def fn(xy: NDArray[np.float64]) -> NDArray[np.float64]:
        x, y = transformer.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return _shapely().transform(geom, fn)


def _transformer_from(src: Any, dst: Any) -> Any:
    from pyproj import Transformer

    return Transformer.from_crs(src, dst, always_xy=True)


def _transformer(crs: str, *, inverse: bool) -> Any:
    from pyproj import Transformer

    a, b = (crs, "OGC:CRS84") if inverse else ("OGC:CRS84", crs)
    return Transformer.from_crs(a, b, always_xy=True)


def local_to_lonlat(geo: dict[str, Any], xy: ArrayLike) -> NDArray[np.float64]:
    """Local metres (projected minus ``geo["origin"]``) to (lon, lat), shape (n, 2)."""
    p = np.array(xy, dtype=np.float64, ndmin=2)
    e0, n0 = geo["origin"]
    lon, lat = _transformer(geo["crs"], inverse=True).transform(p[:, 0] + e0, p[:, 1] + n0)
    return np.column_stack([lon, lat])


def lonlat_to_local(geo: dict[str, Any], lonlat: ArrayLike) -> NDArray[np.float64]:
    """(lon, lat) to local metres of ``geo`` (``{"crs", "origin"}``), shape (n, 2)."""
    p = np.array(lonlat, dtype=np.float64, ndmin=2)
    x, y = _transformer(geo["crs"], inverse=False).transform(p[:, 0], p[:, 1])
    e0, n0 = geo["origin"]
    return np.column_stack([x - e0, y - n0])
