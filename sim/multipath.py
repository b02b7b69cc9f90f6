"""Echo paths beyond a ray's first hit: thin shells and the object-support double bounce.

Each function turns the first hits of a look into `sonar_render.EchoPaths` (geometry and path
gains only; the image formation applies the scattering law, the beam pattern and the gain).

Shell terms (`shell_paths`), for rays whose first hit is a geom with transmission t > 0:

    back wall      the ray crosses the wall (t), meets the inner side of the far wall (found
                   analytically, `sim.shells`) and returns through the near wall (t): path gain t^2
                   at the back wall's range, scattered by the back wall's own reflectivity.
    reverberation  the wave that returned from the back wall is partly reflected by the inner side
                   of the near wall and makes another round trip: echo k (k = 1 .. K) lies k wall
                   separations behind the back wall, with path gain t^2 rho^k L (rho: the object's
                   reverberation, the product of the two inner reflections; L = cos(i)^p the
                   specular lobe at the near wall, since only rays meeting the walls square-on keep
                   returning along the beam). This draws the ladder of evenly spaced echoes that
                   real frames show behind standing glass bottles and cans.
    through        what lies behind the object (the plate, the seafloor) seen through both walls,
                   each way: path gain t^4; found by casting the same rays again with the target's
                   body excluded.

Double bounce (`bounce_paths`): sensor -> support -> object -> sensor (and its reciprocal, which has
the same length and adds the same energy). The support's top is a plane, so the bounced ray is the
ray from the sensor's mirror image below the plane along the mirrored direction (image method):
one `mj_multiRay` from the mirror point with the support's body excluded finds where each bounced
ray meets the object. The echo is bistatic (it arrives along the mirrored ray and leaves towards the
sensor), lands in the beam of the object point's bearing and at half the path length, and carries
2 b (b: the support's specular reflection coefficient). At the foot of a face standing on the plate
this is the corner (dihedral) return; higher up it draws the object's ghost behind it.
"""

from __future__ import annotations

import math

import numpy as np

from sim.raycast import SonarRayCaster
from sim.shells import exit_distance
from sonar_render import EchoPaths, RayHits, SonarConfig

_RINGING_THRESHOLD = 1e-3
"""Rays whose specular lobe at the near wall is below this do not reverberate (negligible)."""


def shell_paths(
    caster: SonarRayCaster,
    hits: RayHits,
    rotation: np.ndarray,
    geom_transmission: np.ndarray,
    geom_reverberation: np.ndarray,
    reverberation_echoes: int,
    target_body_id: int,
) -> list[EchoPaths]:
    """Back-wall, reverberation and through echoes of the rays that hit a transmitting geom.

    geom_transmission, geom_reverberation: per geom id, with one extra last entry (0) for id -1.
    rotation: sensor-to-world rotation of the look (normals go back into the sensor frame).
    """
    config: SonarConfig = caster.config
    # Per ray only whether it enters a shell (a byte table), then the transmissions of the few that
    # do. Id -1 reads the last entry, 0; the caster's cutoff is the window's end.
    rays = np.flatnonzero(np.take(geom_transmission > 0, hits.geom_id))
    if rays.size == 0:
        return []
    origin = caster.origin.copy()
    directions = caster.world_directions[rays]
    entry = hits.distance_m[rays]
    geoms = hits.geom_id[rays]
    t = np.take(geom_transmission, geoms)

    exit_m, exit_normal = exit_distance(caster.model, caster.data, geoms, origin, directions, entry)
    parts: list[tuple[np.ndarray, ...]] = []  # (rays, range, normal, geom, gain), concatenated below
    finite = np.isfinite(exit_m)
    if finite.any():
        # The rays with a back wall (most often all of them: then no gathers).
        ok = slice(None) if finite.all() else np.flatnonzero(finite)
        back_rays, back_geoms, back_exit, back_entry = rays[ok], geoms[ok], exit_m[ok], entry[ok]
        inner = -(exit_normal[ok] @ rotation)  # the far wall's inner side faces the sensor
        two_way = t[ok] ** 2
        parts.append((back_rays, back_exit, inner, back_geoms, two_way))
        # Reverberation is a coherent, specular path: only rays that meet the near wall close to
        # square-on (within the specular lobe) stay in the beam round trip after round trip.
        rho = np.take(geom_reverberation, back_geoms)
        square_on = np.clip(-np.einsum("ij,ij->i", hits.normal[back_rays], config.ray_directions[back_rays]), 0.0, 1.0)
        lobe = square_on**config.specular_exponent
        ringing = np.flatnonzero((rho > 0) & (lobe > _RINGING_THRESHOLD))
        echoes = reverberation_echoes
        if ringing.size and echoes > 0:
            # The whole ladder as one block, echo k's rays after echo k - 1's (rho^k as numpy's ** has it).
            ring_rays, ring_geoms, ring_exit = back_rays[ringing], back_geoms[ringing], back_exit[ringing]
            ring_rho = rho[ringing]
            order = np.arange(1, echoes + 1, dtype=np.float64)[:, None]
            separation = ring_exit - back_entry[ringing]
            powers = np.array([ring_rho**k for k in range(1, echoes + 1)])
            gain = (two_way[ringing] * lobe[ringing]) * powers
            parts.append((np.tile(ring_rays, echoes), (ring_exit + order * separation).ravel(),
                          np.tile(inner[ringing], (echoes, 1)), np.tile(ring_geoms, echoes), gain.ravel()))

    distance, geom, normal = caster.cast_subset(rays, origin, directions, target_body_id, config.range_max_m)
    behind = np.flatnonzero((geom >= 0) & (distance > 0))
    if behind.size:
        parts.append((rays[behind], distance[behind], normal[behind] @ rotation, geom[behind], t[behind] ** 4))
    if not parts:
        return []
    return [EchoPaths(*(np.concatenate(column) for column in zip(*parts)))]


def bounce_paths(
    caster: SonarRayCaster,
    hits: RayHits,
    rotation: np.ndarray,
    support_geom_id: int,
    support_body_id: int,
    support_top_m: float,
    bounce: float,
    is_target: np.ndarray,
    target_centre: np.ndarray,
    radius_m: float,
    half_extent_m: float | None = None,
) -> EchoPaths | None:
    """Object-support double-bounce echoes (see the module docstring).

    support_top_m: world height of the support's top plane; support_body_id: excluded from the
    mirrored cast (so the bounced rays pass up through the plate from below); is_target: per geom
    id, with an extra last entry (False) for id -1; only support hits within `radius_m` (horizontal)
    in front of `target_centre` are bounced, in a strip `half_extent_m` to either side of the line
    of sight (None: the radius) from that far behind the centre to `radius_m` in front.
    """
    config: SonarConfig = caster.config
    if bounce <= 0:
        return None
    if half_extent_m is None:
        half_extent_m = radius_m
    distance = hits.distance_m
    origin = caster.origin.copy()
    # Cheap preselection: the beams that can see the disc around the target (rays are beam-major,
    # so a beam interval is one slice), a band of range around it, then the horizontal distance.
    offset = np.asarray(target_centre) - origin
    centre_range = float(np.linalg.norm(offset))
    local = offset @ rotation
    bearing = math.degrees(math.atan2(-local[1], local[0]))
    half_width = math.degrees(math.asin(min(1.0, half_extent_m / max(math.hypot(local[0], local[1]), 1e-9))))
    first_beam = min(max(math.floor((bearing - half_width + 0.5 * config.azimuth_fov_deg) / config.beam_spacing_deg),
                         0), config.num_beams)
    stop_beam = min(max(math.ceil((bearing + half_width + 0.5 * config.azimuth_fov_deg) / config.beam_spacing_deg) + 1,
                        0), config.num_beams)
    per_beam = config.rays_per_beam * config.elevation_rays
    window = slice(first_beam * per_beam, stop_beam * per_beam)
    band = distance[window] - centre_range
    on_support = (hits.geom_id[window] == support_geom_id) & (band >= -radius_m) & (band <= half_extent_m)
    rays = np.flatnonzero(on_support) + first_beam * per_beam
    if rays.size == 0:
        return None
    directions = caster.world_directions[rays]
    points = origin + directions * distance[rays, None]
    dx, dy = points[:, 0] - target_centre[0], points[:, 1] - target_centre[1]
    # The bounced ray rises away from the sensor in the same vertical plane, so only support points
    # in a strip in front of the target (as wide as the target, from its far side to `radius_m`
    # towards the sensor) can send it onto the target.
    towards = -offset[:2] / max(float(np.hypot(offset[0], offset[1])), 1e-9)
    along = dx * towards[0] + dy * towards[1]
    across = dx * towards[1] - dy * towards[0]
    near = (along >= -half_extent_m) & (along <= radius_m) & (np.abs(across) <= half_extent_m)
    rays, directions = rays[near], directions[near]
    if rays.size == 0:
        return None
    mirror = origin.copy()
    mirror[2] = 2.0 * support_top_m - origin[2]
    mirrored = directions * np.array([1.0, 1.0, -1.0])
    cutoff = 2.0 * config.range_max_m
    travelled, geom, normal = caster.cast_subset(rays, mirror, mirrored, support_body_id, cutoff)
    keep = (geom >= 0) & np.take(is_target, geom) & (travelled > distance[rays] + 1e-4)
    if not keep.any():
        return None
    rays, geom, normal, travelled, mirrored = rays[keep], geom[keep], normal[keep], travelled[keep], mirrored[keep]
    point = mirror + mirrored * travelled[:, None]
    back = origin - point
    back_m = np.linalg.norm(back, axis=1)
    scattered = back / back_m[:, None]
    local = (point - origin) @ rotation  # sensor frame: x forward, y port, z up
    azimuth_deg = np.degrees(np.arctan2(-local[:, 1], local[:, 0]))
    elevation_deg = np.degrees(np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1])))
    beam = np.floor((azimuth_deg + 0.5 * config.azimuth_fov_deg) / config.beam_spacing_deg).astype(np.int64)
    seen = (np.abs(elevation_deg) <= 0.5 * config.elevation_fov_deg) & (beam >= 0) & (beam < config.num_beams)
    if not seen.any():
        return None
    incident = mirrored[seen] @ rotation
    surface = normal[seen] @ rotation
    facing = np.sum(surface * incident, axis=1) > 0
    surface[facing] *= -1.0  # the side the bounced wave arrives at
    return EchoPaths(
        ray_index=rays[seen],
        range_m=0.5 * (travelled[seen] + back_m[seen]),
        normal=surface,
        geom_id=geom[seen],
        path_gain=np.full(int(seen.sum()), 2.0 * bounce),
        incident=incident,
        scattered=scattered[seen] @ rotation,
        beam=beam[seen],
    )


def bounce_radius_m(half_extent_m: float, height_m: float, tilt_deg: float) -> float:
    """How far from the target's centre support hits can bounce onto it: its half extent plus the
    run of a ray that rises from the support to the target's top at the look's grazing angle."""
    return half_extent_m + height_m / max(math.tan(math.radians(tilt_deg)), 0.05)


def merge_paths(paths: list[EchoPaths], config: SonarConfig) -> list[EchoPaths]:
    """One `EchoPaths` holding all of `paths` (monostatic ones written as bistatic along their rays,
    which the formation treats identically), so the formation handles them in one pass."""
    paths = [p for p in paths if p is not None and p.count]
    if len(paths) <= 1:
        return paths
    columns: dict[str, list[np.ndarray]] = {name: [] for name in (
        "ray_index", "range_m", "normal", "geom_id", "path_gain", "incident", "scattered", "beam", "extent_m")}
    for path in paths:
        rays = path.ray_index
        columns["ray_index"].append(rays)
        columns["range_m"].append(path.range_m)
        columns["normal"].append(path.normal)
        columns["geom_id"].append(path.geom_id)
        columns["path_gain"].append(path.path_gain)
        direction = config.ray_directions[rays]
        columns["incident"].append(direction if path.incident is None else path.incident)
        columns["scattered"].append(-direction if path.scattered is None else path.scattered)
        columns["beam"].append(config.ray_beam_index[rays] if path.beam is None else path.beam)
        columns["extent_m"].append(np.zeros(path.count) if path.extent_m is None else path.extent_m)
    return [EchoPaths(**{name: np.concatenate(parts) for name, parts in columns.items()})]
