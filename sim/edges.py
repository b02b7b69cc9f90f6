"""Edge diffraction: the echo of an object's sharp edges, which a ray's first hit alone misses.

A face seen obliquely sends its specular echo away from the sensor, but where two faces meet (a
box's edges, a can's rims, a bottle's neck on its shoulder) the wedge scatters into every
direction (Keller's geometrical theory of diffraction), so real sonar frames outline a box by its
edges while its faces stay dark.

Edges are found on the ray grid, per pair of neighbouring rays (across elevation within a sub-beam
column, across azimuth within an elevation row) that both hit edge-bearing geoms (the target's:
`geom_edge_gain` > 0) and whose normals jump where the surface has an edge by construction:

    box        the two hits lie on different faces of one box (its normals are its axes, so any
               change of more than `CREASE_DEG` is a change of face);
    cylinder   one hit lies on a cap (normal along the axis) and the other on the side: a rim;
    two geoms  the two hits lie on different geoms whose normals differ by more than `CREASE_DEG`
               (a neck on a shoulder; geoms that meet tangentially, like a bottle's body and its
               rounded shoulder, make no edge);
    mesh       neighbouring normals differ by more than `CREASE_DEG`.

Spheres, ellipsoids and capsules are smooth and never crease: the normals of neighbouring rays on
a small smooth body turn fast near its limb (by 40 degrees or more on a 4.5 cm cylinder at the
ARIS's elevation spacing), so an angle test alone would draw false edges there; the geom's shape
says where its edges are. Silhouettes (an object's last ray before the support behind it) are not
edges either: at the ray spacing a smooth limb cannot be told from a face's end.

The nearer ray of each such pair carries one extra monostatic echo at its own range and beam,
scattered as from a face meeting it square-on (an edge's diffraction has no specular direction),
with path gain ``edge_gain``: the echo of the ray cell the edge crosses, as a share of that cell's
echo from a face of the same material meeting the beam square-on.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sonar_render import EchoPaths, RayHits, SonarConfig

CREASE_DEG = 30.0
"""Normal change between neighbouring rays above which a box's face, two geoms or mesh facets meet at an edge."""
_CREASE_COS = math.cos(math.radians(CREASE_DEG))
_CAP_COS = math.cos(math.radians(2.0))
"""A cylinder hit whose normal lies within 2 degrees of the axis is on a cap (exactly 0 for MuJoCo's)."""

SMOOTH, BOX, CYLINDER, MESH = 0, 1, 2, 3
"""Edge kinds of a geom (`geom_edge_kinds`)."""
_KIND_OF_TYPE = {int(mujoco.mjtGeom.mjGEOM_BOX): BOX, int(mujoco.mjtGeom.mjGEOM_CYLINDER): CYLINDER,
                 int(mujoco.mjtGeom.mjGEOM_MESH): MESH}


def geom_edge_kinds(model: mujoco.MjModel) -> np.ndarray:
    """Per geom id, its edge kind (`SMOOTH`, `BOX`, `CYLINDER`, `MESH`), with one extra last entry
    (`SMOOTH`) for id -1 (no hit)."""
    kinds = [_KIND_OF_TYPE.get(int(t), SMOOTH) for t in model.geom_type]
    return np.array(kinds + [SMOOTH], dtype=np.int8)


def geom_axes(data: mujoco.MjData, rotation: np.ndarray) -> np.ndarray:
    """(num_geoms + 1, 3): each geom's local z axis (a cylinder's) in the sensor frame of a look
    (`rotation`: sensor to world); the extra last row (zeros) serves id -1."""
    return np.vstack([data.geom_xmat[:, [2, 5, 8]] @ rotation, np.zeros((1, 3))])


def _creases(kind: np.ndarray, geom: np.ndarray, normal: np.ndarray, axis: np.ndarray, gain: np.ndarray,
             first: tuple, second: tuple) -> np.ndarray:
    """Whether each neighbouring pair (`first`, `second` index the grid) straddles an edge."""
    both = (gain[first] > 0) & (gain[second] > 0)
    cosine = np.einsum("ijk,ijk->ij", normal[first], normal[second])
    same = geom[first] == geom[second]
    turned = cosine < _CREASE_COS
    on_cap = np.abs(np.einsum("ijk,ijk->ij", normal, axis)) > _CAP_COS
    rim = on_cap[first] != on_cap[second]
    own = kind[first]
    crease = np.where(same, ((own == BOX) | (own == MESH)) & turned | (own == CYLINDER) & rim, turned)
    return both & crease


def edge_paths(config: SonarConfig, hits: RayHits, geom_edge_gain: np.ndarray, geom_kind: np.ndarray,
               geom_axis: np.ndarray) -> EchoPaths | None:
    """The edge echoes of a look (module docstring), or None when it shows no edge.

    Per geom id, each with one extra last entry for id -1: `geom_edge_gain` the path gain of an
    edge echo on that geom (0: no diffracting edges, e.g. the supports, and for id -1),
    `geom_kind` its edge kind (`geom_edge_kinds`), `geom_axis` its local z axis in the sensor frame
    (`geom_axes`).
    """
    rows = config.elevation_rays
    columns = config.num_rays // rows
    gain = np.take(geom_edge_gain, hits.geom_id).reshape(columns, rows)
    if not np.any(gain > 0):
        return None
    geom = hits.geom_id.reshape(columns, rows)
    kind = np.take(geom_kind, hits.geom_id).reshape(columns, rows)
    axis = np.take(geom_axis, hits.geom_id, axis=0).reshape(columns, rows, 3)
    distance = hits.distance_m.reshape(columns, rows)
    normal = hits.normal.reshape(columns, rows, 3)
    edge = np.zeros((columns, rows), dtype=bool)
    along_elevation = ((slice(None), slice(None, -1)), (slice(None), slice(1, None)))
    across_azimuth = ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))
    for first, second in (along_elevation, across_azimuth):
        crease = _creases(kind, geom, normal, axis, gain, first, second)
        nearer_first = distance[first] <= distance[second]
        edge[first] |= crease & nearer_first
        edge[second] |= crease & ~nearer_first
    rays = np.flatnonzero(edge.reshape(-1))
    if rays.size == 0:
        return None
    facing = np.ascontiguousarray(-config.ray_directions[rays])  # as a face meeting the ray square-on
    return EchoPaths(ray_index=rays, range_m=hits.distance_m[rays].astype(np.float64), normal=facing,
                     geom_id=hits.geom_id[rays], path_gain=gain.reshape(-1)[rays].astype(np.float64))
