"""Douglas–Peucker thinning that keeps search points and stays inside the allowed area."""

from __future__ import annotations

import itertools

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import LineString, Point
from shapely.geometry.base import BaseGeometry


def _simplify_piece(piece: NDArray[np.float64], tolerance: float) -> list[int]:
    """Indices into ``piece`` of the vertices Douglas–Peucker keeps (both ends included)."""
    if len(piece) <= 2:
        return list(range(len(piece)))
    kept = np.asarray(LineString(piece).simplify(tolerance, preserve_topology=False).coords)
    # GEOS copies the vertices it keeps bit for bit and in order, so an exact forward
    # match finds each one (a repeated point matches its next occurrence).
    out, j = [], -1
    for c in kept:
        hits = np.flatnonzero(np.all(piece[j + 1 :] == c, axis=1))
        if hits.size:
            j += 1 + int(hits[0])
            out.append(j)
    if not out or out[0] != 0:
        out.insert(0, 0)
    if out[-1] != len(piece) - 1:
        out.append(len(piece) - 1)
    return out


def _segment(a: NDArray[np.float64], b: NDArray[np.float64]) -> BaseGeometry:
    # A path that comes back to where it was gives a zero-length segment, which GEOS
    # treats as an invalid line; the point is what has to lie in the area.
    return Point(a) if np.array_equal(a, b) else LineString([a, b])


def _farthest(points: NDArray[np.float64], i: int, j: int) -> int:
    """The index strictly between ``i`` and ``j`` farthest from the segment i–j."""
    a, b = points[i], points[j]
    inner = points[i + 1 : j]
    ab = b - a
    denom = float(ab @ ab)
    if denom == 0.0:
        dist = np.linalg.norm(inner - a, axis=1)
    else:
        t = np.clip((inner - a) @ ab / denom, 0.0, 1.0)
        dist = np.linalg.norm(inner - (a + t[:, None] * ab), axis=1)
    return i + 1 + int(np.argmax(dist))


def thin_path(
    points: ArrayLike,
    *,
    tolerance: float,
    keep: ArrayLike | None = None,
    allowed: BaseGeometry | None = None,
) -> tuple[NDArray[np.intp], list[int]]:
    """Thin a polyline to the vertices a vehicle needs.

    Douglas–Peucker (shapely) with ``tolerance`` runs between consecutive kept points,
    so the first and last points and every ``keep`` point survive. Then every thinned
    segment is checked against ``allowed``: one that leaves it gets back the dropped
    vertex farthest from it, until every segment lies in ``allowed`` or is an original
    segment of the path.

    Parameters
    ----------
    points : array_like of shape (n_points, 2)
        The path, consecutive duplicates already removed.
    tolerance : float
        Largest distance, in the units of ``points``, of a dropped vertex from the
        thinned path; 0 drops only collinear vertices.
    keep : array_like of bool, shape (n_points,), optional
        Vertices that must stay (search points).
    allowed : shapely geometry, optional
        Where the path may go (the area less its keep-out zones), in the same units.

    Returns
    -------
    index : ndarray of int, shape (n_kept,)
        Increasing indices of the kept vertices.
    outside : list of int
        ``i`` for each original segment ``points[i]``–``points[i + 1]`` that is kept
        but does not lie in ``allowed`` (the recorded path itself leaves it there).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ValueError(f"points must have shape (n_points, 2), n_points >= 1; got {pts.shape}")
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    n = len(pts)
    must = np.zeros(n, dtype=bool) if keep is None else np.asarray(keep, dtype=bool).copy()
    if must.shape != (n,):
        raise ValueError(f"keep must have shape ({n},), got {must.shape}")
    must[[0, -1]] = True
    anchors = np.flatnonzero(must)
    kept: list[int] = [0]
    for a, b in itertools.pairwise(anchors):
        kept.extend(int(a) + k for k in _simplify_piece(pts[a : b + 1], tolerance)[1:])
    if allowed is None or n == 1:
        return np.asarray(kept, dtype=np.intp), []
    shapely.prepare(allowed)
    result: list[int] = [kept[0]]
    outside: list[int] = []
    pending = kept[:0:-1]  # the rest, reversed, so pop() walks forward
    while pending:
        i, j = result[-1], pending[-1]
        if allowed.covers(_segment(pts[i], pts[j])):
            result.append(pending.pop())
        elif j - i > 1:
            pending.append(_farthest(pts, i, j))
        else:
            outside.append(i)
            result.append(pending.pop())
    return np.asarray(result, dtype=np.intp), outside
