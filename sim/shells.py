"""Where a ray that entered a convex primitive leaves it again: the back wall of a thin shell.

`mj_multiRay` casts every ray from one origin and reports only the first surface, so the far side
of a hollow object (a bottle's back wall) is found here analytically instead: for a ray that hit
geom g at distance t0, `exit_distance` solves for the largest t at which the ray is still inside
g, in g's own frame, vectorised over the rays. Boxes, spheres, ellipsoids, cylinders and capsules
(MuJoCo's convex primitives) are handled; any other geom type reports no exit.

The normal returned is the outward normal at the exit point (pointing away from the sensor for a
back wall); the inner side of the wall, which faces the arriving wave, is its negative.
"""

from __future__ import annotations

import mujoco
import numpy as np

_EPS = 1e-12


def _sphere_exit(p: np.ndarray, w: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Larger root of |p + t w|^2 = radius^2 per row (NaN where the ray misses)."""
    a = np.einsum("ij,ij->i", w, w)
    b = np.einsum("ij,ij->i", p, w)
    c = np.einsum("ij,ij->i", p, p) - radius**2
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (-b + np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a, _EPS), np.nan)


def _slab(p: np.ndarray, w: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit t of the slab |p + t w| <= half (infinite where w = 0 and inside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - p) / w
        t2 = (half - p) / w
    low, high = np.minimum(t1, t2), np.maximum(t1, t2)
    flat = np.abs(w) < _EPS
    inside = np.abs(p) <= half
    low = np.where(flat, np.where(inside, -np.inf, np.inf), low)
    high = np.where(flat, np.where(inside, np.inf, -np.inf), high)
    return low, high


def _disc_interval(p: np.ndarray, w: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit t of the infinite cylinder x^2 + y^2 <= radius^2 (axis z)."""
    a = w[:, 0] ** 2 + w[:, 1] ** 2
    b = p[:, 0] * w[:, 0] + p[:, 1] * w[:, 1]
    c = p[:, 0] ** 2 + p[:, 1] ** 2 - radius**2
    disc = b * b - a * c
    parallel = a < _EPS
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        low = np.where(disc >= 0, (-b - root) / a, np.inf)
        high = np.where(disc >= 0, (-b + root) / a, -np.inf)
    low = np.where(parallel, np.where(c <= 0, -np.inf, np.inf), low)
    high = np.where(parallel, np.where(c <= 0, np.inf, -np.inf), high)
    return low, high


def _local_exit(geom_type: int, size: np.ndarray, p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exit t and outward local normal of rays p + t w (local frame) through one primitive."""
    count = p.shape[0]
    normal = np.full((count, 3), np.nan)
    if geom_type == mujoco.mjtGeom.mjGEOM_SPHERE:
        t = _sphere_exit(p, w, size[0])
        normal = (p + t[:, None] * w) / size[0]
    elif geom_type == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        scale = size[:3]
        t = _sphere_exit(p / scale, w / scale, 1.0)
        normal = (p + t[:, None] * w) / scale**2
    elif geom_type == mujoco.mjtGeom.mjGEOM_BOX:
        highs = np.stack([_slab(p[:, k], w[:, k], size[k])[1] for k in range(3)], axis=1)
        axis = np.argmin(highs, axis=1)
        t = highs[np.arange(count), axis]
        normal = np.zeros((count, 3))
        normal[np.arange(count), axis] = np.sign(w[np.arange(count), axis])
    elif geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER:
        radius, half = size[0], size[1]
        _, radial = _disc_interval(p, w, radius)
        _, axial = _slab(p[:, 2], w[:, 2], half)
        t = np.minimum(radial, axial)
        point = p + np.where(np.isfinite(t), t, 0.0)[:, None] * w
        normal = np.where((radial <= axial)[:, None],
                          np.stack([point[:, 0], point[:, 1], np.zeros(count)], axis=1) / radius,
                          np.stack([np.zeros(count), np.zeros(count), np.sign(w[:, 2])], axis=1))
    elif geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE:
        # A capsule is the union of its cylinder and two end spheres; the ray leaves the (convex)
        # union where it leaves the last of the pieces it passes through.
        radius, half = size[0], size[1]
        radial_low, radial_high = _disc_interval(p, w, radius)
        axial_low, axial_high = _slab(p[:, 2], w[:, 2], half)
        body_low, body_high = np.maximum(radial_low, axial_low), np.minimum(radial_high, axial_high)
        body = np.where(body_high >= body_low, body_high, -np.inf)
        candidates = [body]
        for sign in (1.0, -1.0):
            centre = np.array([0.0, 0.0, sign * half])
            candidates.append(np.nan_to_num(_sphere_exit(p - centre, w, radius), nan=-np.inf))
        stacked = np.stack(candidates, axis=1)
        piece = np.argmax(stacked, axis=1)
        t = stacked[np.arange(count), piece]
        point = p + np.where(np.isfinite(t), t, 0.0)[:, None] * w
        axis_point = np.zeros((count, 3))
        axis_point[:, 2] = np.where(piece == 0, point[:, 2], np.where(piece == 1, half, -half))
        normal = (point - axis_point) / radius
        t = np.where(np.isfinite(t), t, np.nan)
    else:
        t = np.full(count, np.nan)
    return t, normal


def exit_distance(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom_id: np.ndarray,
    origin: np.ndarray,
    directions: np.ndarray,
    entry_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Exit distance along each ray and the outward world normal there.

    geom_id:    (n,) the geom each ray entered (its first hit).
    origin:     (3,) the rays' common origin (the sensor), world frame.
    directions: (n, 3) unit ray directions, world frame.
    entry_m:    (n,) distance of the entry (the first hit).

    Returns (exit distance (n,), world normal (n, 3)); the distance is NaN where the geom type has
    no analytic exit or the solution does not lie beyond the entry.
    """
    geom_id = np.asarray(geom_id)
    exit_m = np.full(geom_id.shape, np.nan)
    normal = np.full((geom_id.shape[0], 3), np.nan)
    for geom in np.unique(geom_id):
        rows = np.flatnonzero(geom_id == geom)
        rotation = data.geom_xmat[geom].reshape(3, 3)
        local_origin = (origin - data.geom_xpos[geom]) @ rotation
        local_directions = directions[rows] @ rotation
        p = np.broadcast_to(local_origin, local_directions.shape)
        t, local_normal = _local_exit(int(model.geom_type[geom]), model.geom_size[geom], p, local_directions)
        exit_m[rows] = t
        normal[rows] = local_normal @ rotation.T
    lengths = np.linalg.norm(normal, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = normal / lengths
    valid = np.isfinite(exit_m) & (exit_m > entry_m + 1e-6) & np.all(np.isfinite(normal), axis=1)
    exit_m[~valid] = np.nan
    return exit_m, normal
