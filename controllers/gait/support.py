"""Support-polygon geometry (2D): convex hull and the signed distance of a point to it."""

from __future__ import annotations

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


def _segment_distance(p, a, b) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-18), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def signed_distance(point: NDArray[np.float64], hull: NDArray[np.float64]) -> float:
    """Distance (m) from ``point`` to the boundary of the convex polygon ``hull`` (CCW): positive inside,
    negative outside. A degenerate hull (fewer than three vertices) has no inside."""
    p = np.asarray(point, dtype=float)
    n = len(hull)
    if n == 0:
        return -np.inf
    if n == 1:
        return -float(np.linalg.norm(p - hull[0]))
    edges = [(hull[i], hull[(i + 1) % n]) for i in range(n if n > 2 else 1)]
    dist = min(_segment_distance(p, a, b) for a, b in edges)
    if n < 3:
        return -dist
    inside = all((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0 for a, b in edges)
    return dist if inside else -dist


def clamp_into(point: NDArray[np.float64], hull: NDArray[np.float64], margin: float = 0.0) -> NDArray[np.float64]:
    """``point`` if it is at least ``margin`` inside the convex polygon ``hull`` (CCW), else the point on the
    segment from ``point`` to the polygon's centroid that is ``margin`` inside (found by bisection)."""
    p = np.asarray(point, dtype=float)
    if len(hull) < 3 or signed_distance(p, hull) >= margin:
        return p
    centre = hull.mean(axis=0)
    if signed_distance(centre, hull) < margin:
        return centre
    lo, hi = 0.0, 1.0  # fraction of the way from the centre to the point
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if signed_distance(centre + mid * (p - centre), hull) >= margin:
            lo = mid
        else:
            hi = mid
    return centre + lo * (p - centre)
