"""Support-polygon geometry (2D): convex hull and the signed distance of a point to it."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["clamp_into", "convex_hull", "signed_distance"]


def convex_hull(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Vertices (k, 2) of the convex hull of ``points`` (n, 2), counter-clockwise (Andrew's monotone chain)."""
    pts = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _vertices(hull: NDArray[np.float64]) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in np.asarray(hull, dtype=float).reshape(-1, 2)]


def signed_distance(point: NDArray[np.float64], hull: NDArray[np.float64]) -> float:
    """Distance (m) from ``point`` to the boundary of the convex polygon ``hull`` (CCW): positive inside,
    negative outside. A degenerate hull (fewer than three vertices) has no inside.

    In Python floats: a hull has a handful of vertices (a foot's 4, both feet's 6-8), where numpy's cost per call
    is most of the time."""
    px, py = float(point[0]), float(point[1])
    verts = _vertices(hull)
    n = len(verts)
    if n == 0:
        return -math.inf
    if n == 1:
        return -math.hypot(px - verts[0][0], py - verts[0][1])
    dist, inside = math.inf, n >= 3
    for i in range(n if n > 2 else 1):
        ax, ay = verts[i]
        bx, by = verts[(i + 1) % n]
        abx, aby, apx, apy = bx - ax, by - ay, px - ax, py - ay
        t = min(max((apx * abx + apy * aby) / max(abx * abx + aby * aby, 1e-18), 0.0), 1.0)
        dist = min(dist, math.hypot(apx - t * abx, apy - t * aby))
        inside = inside and abx * apy - aby * apx >= 0.0
    return dist if inside else -dist


def clamp_into(point: NDArray[np.float64], hull: NDArray[np.float64], margin: float = 0.0) -> NDArray[np.float64]:
    """``point`` if it is at least ``margin`` inside the convex polygon ``hull`` (CCW), else the point on the
    segment from ``point`` to the polygon's centroid that is ``margin`` inside (the centroid itself if that is
    not).

    In closed form: inside a convex polygon, the distance to the boundary is the smallest distance to an edge's
    line, so "``margin`` inside" is ``n_i . (x - a_i) <= -margin`` for every edge ``i`` (``n_i`` its outward unit
    normal, ``a_i`` its first vertex); along ``x = c + s (p - c)`` each edge the segment runs towards bounds
    ``s``, and the point is at the smallest bound."""
    p = np.asarray(point, dtype=float)
    if len(hull) < 3 or signed_distance(p, hull) >= margin:
        return p
    centre = np.asarray(hull, dtype=float).mean(axis=0)
    if signed_distance(centre, hull) < margin:
        return centre
    cx, cy = float(centre[0]), float(centre[1])
    dx, dy = float(p[0]) - cx, float(p[1]) - cy
    verts = _vertices(hull)
    s = 1.0
    for i, (ax, ay) in enumerate(verts):
        bx, by = verts[(i + 1) % len(verts)]
        length = math.hypot(bx - ax, by - ay)
        if length == 0.0:
            continue
        nx, ny = (by - ay) / length, (ax - bx) / length  # outward: the hull is counter-clockwise
        towards = nx * dx + ny * dy
        if towards > 0.0:
            s = min(s, (nx * (ax - cx) + ny * (ay - cy) - margin) / towards)
    return centre + max(s, 0.0) * (p - centre)
