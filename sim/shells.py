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

_SPHERE, _ELLIPSOID, _BOX, _CYLINDER, _CAPSULE = (int(kind) for kind in (
    mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_BOX,
    mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE))
"""The primitive types as ints (comparing a geom's type with the enum's members costs a call each)."""

# The helpers below take the rays' common local origin p as one (1, 3) row and broadcast it against
# the (n, 3) directions w; they run under exit_distance's errstate (divisions by zero are expected).
# Entries are found from exits: p + t w enters where the reversed ray p + s (-w) leaves, at t = -s
# (the same values, as rounding commutes with negation; only a zero entry may change sign, which
# no comparison sees).


def _sphere_exit(p: np.ndarray, w: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Larger root of |p + t w|^2 = radius^2 per row (NaN where the ray misses)."""
    p = np.broadcast_to(p, w.shape)
    a = np.einsum("ij,ij->i", w, w)
    b = np.einsum("ij,ij->i", p, w)
    c = np.einsum("ij,ij->i", p, p) - radius**2
    disc = b * b - a * c
    return np.where(disc >= 0, (-b + np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a, _EPS), np.nan)


def _slab_exit(p: np.ndarray, w: np.ndarray, half: float | np.ndarray) -> np.ndarray:
    """Exit t of the slab |p + t w| <= half (where w = 0: inf inside, -inf outside), elementwise
    (a box's three slabs in one call)."""
    high = np.maximum((-half - p) / w, (half - p) / w)
    flat = np.abs(w) < _EPS
    if not flat.any():
        return high
    return np.where(flat, np.where(np.abs(p) <= half, np.inf, -np.inf), high)


def _disc_exit(p: np.ndarray, w: np.ndarray, radius: float) -> np.ndarray:
    """Exit t of the infinite cylinder x^2 + y^2 <= radius^2 (axis z)."""
    a = w[:, 0] ** 2 + w[:, 1] ** 2
    b = p[:, 0] * w[:, 0] + p[:, 1] * w[:, 1]
    c = p[:, 0] ** 2 + p[:, 1] ** 2 - radius**2
    disc = b * b - a * c
    high = np.where(disc >= 0, (-b + np.sqrt(np.maximum(disc, 0.0))) / a, -np.inf)
    parallel = a < _EPS
    if not parallel.any():
        return high
    return np.where(parallel, np.where(c <= 0, np.inf, -np.inf), high)


def _local_exit(geom_type: int, size: np.ndarray, p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exit t and outward local normal of rays p + t w (local frame) through one primitive."""
    count = w.shape[0]
    if geom_type == _SPHERE:
        t = _sphere_exit(p, w, size[0])
        normal = (p + t[:, None] * w) / size[0]
    elif geom_type == _ELLIPSOID:
        scale = size[:3]
        t = _sphere_exit(p / scale, w / scale, 1.0)
        normal = (p + t[:, None] * w) / scale**2
    elif geom_type == _BOX:
        highs = _slab_exit(p, w, size[:3])
        rows = np.arange(count)
        axis = np.argmin(highs, axis=1)
        t = highs[rows, axis]
        normal = np.zeros((count, 3))
        normal[rows, axis] = np.sign(w[rows, axis])
    elif geom_type == _CYLINDER:
        radius, half = size[0], size[1]
        radial = _disc_exit(p, w, radius)
        axial = _slab_exit(p[:, 2], w[:, 2], half)
        t = np.minimum(radial, axial)
        # Through the side wall: the exit point's radial direction; through an end cap: the axis.
        side = radial <= axial
        point = p[:, :2] + np.where(np.isfinite(t), t, 0.0)[:, None] * w[:, :2]
        normal = np.zeros((count, 3))
        np.divide(point, radius, out=normal[:, :2], where=side[:, None])
        np.sign(w[:, 2], out=normal[:, 2], where=~side)
    elif geom_type == _CAPSULE:
        # A capsule is the union of its cylinder and two end spheres; the ray leaves the (convex)
        # union where it leaves the last of the pieces it passes through.
        radius, half = size[0], size[1]
        back = -w
        radial_low, radial_high = -_disc_exit(p, back, radius), _disc_exit(p, w, radius)
        axial_low, axial_high = -_slab_exit(p[:, 2], back[:, 2], half), _slab_exit(p[:, 2], w[:, 2], half)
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
        normal = np.full((count, 3), np.nan)
    return t, normal


def _geom_exit(model: mujoco.MjModel, data: mujoco.MjData, geom: int, origin: np.ndarray,
               directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exit t and outward world normal (not normalised) of the rays from `origin` through `geom`."""
    rotation = data.geom_xmat[geom].reshape(3, 3)
    local_origin = ((origin - data.geom_xpos[geom]) @ rotation)[None]
    t, local_normal = _local_exit(int(model.geom_type[geom]), model.geom_size[geom], local_origin,
                                  directions @ rotation)
    return t, local_normal @ rotation.T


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
    count = geom_id.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        if count and (geom_id == geom_id[0]).all():
            # One geom (most shells are a single primitive): no gathers.
            exit_m, normal = _geom_exit(model, data, int(geom_id[0]), origin, directions)
        else:
            exit_m = np.full(count, np.nan)
            normal = np.full((count, 3), np.nan)
            for geom in np.unique(geom_id):
                rows = np.flatnonzero(geom_id == geom)
                exit_m[rows], normal[rows] = _geom_exit(model, data, int(geom), origin, directions[rows])
        normal /= np.sqrt(np.add.reduce(normal * normal, axis=1, keepdims=True))  # np.linalg.norm's sum
    valid = np.isfinite(exit_m) & (exit_m > entry_m + 1e-6) & np.isfinite(normal).all(axis=1)
    exit_m[~valid] = np.nan
    return exit_m, normal
