"""Edge diffraction (`sim.edges`): echoes where a target's faces meet, nowhere else.

Small scenes from MJCF strings, so each test knows where the edges are. The sensor looks along +x
and 25 degrees down at targets standing 3 m away, turned so several of their faces are seen at once.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from sim.appearance import SimAppearance
from sim.edges import BOX, CYLINDER, MESH, SMOOTH, edge_paths, geom_axes, geom_edge_kinds
from sim.raycast import SonarRayCaster
from sim.scene import SceneLabel, SonarScene
from sonar_render import ARIS_EXPLORER_3000, form_polar_image
from tests.fixtures import PLAIN_ARIS

PLAIN = PLAIN_ARIS
TILT = math.radians(25.0)
ROTATION = np.array([[math.cos(TILT), 0, math.sin(TILT)], [0, 1, 0], [-math.sin(TILT), 0, math.cos(TILT)]])
"""Sensor to world: looking along +x, 25 degrees down."""
ORIGIN = np.array([0.0, 0.0, 0.1 + 3.0 * math.tan(TILT)])
"""Boresight on the targets' mid-height 3 m away."""


def _look(geom: str):
    """The first hits of one look at a scene of a floor and one target geom (id 1), with the
    per-geom tables `edge_paths` takes (edge gain 0.5 on the target, 0 on the floor)."""
    xml = f"""<mujoco><worldbody>
      <geom name="floor" type="plane" size="20 20 0.1" group="4"/>
      <body name="target">{geom}</body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    caster = SonarRayCaster(model, data, PLAIN, geom_group=4, exclude_body_id=-1)
    hits = caster.cast(ORIGIN, ROTATION)
    gain = np.array([0.0, 0.5, 0.0])
    return model, data, caster, hits, edge_paths(PLAIN, hits, gain, geom_edge_kinds(model), geom_axes(data, ROTATION))


def _local(data, caster, paths, geom: int = 1) -> np.ndarray:
    """The edge rays' hit points in the target geom's frame."""
    points = ORIGIN + caster.world_directions[paths.ray_index] * paths.range_m[:, None]
    return (points - data.geom_xpos[geom]) @ data.geom_xmat[geom].reshape(3, 3)


BOX_XML = '<geom type="box" size="0.1 0.1 0.1" pos="3 0 0.1" euler="0 0 40" group="4"/>'
"""A 0.2 m cube on the floor, turned 40 degrees: two side faces, the top and their edges in view."""


def test_box_edge_echoes_lie_on_its_edges_and_its_faces_give_none():
    model, data, caster, hits, paths = _look(BOX_XML)
    on_box = np.flatnonzero(hits.geom_id == 1)
    assert paths is not None and 20 < paths.count < 0.2 * on_box.size
    local = _local(data, caster, paths)
    # On an edge two of the three coordinates sit at the half-size; allow one ray spacing (about
    # 5 mm across azimuth, 15 mm across elevation at 3 m).
    at_face = np.abs(np.abs(local) - 0.1) < 0.02
    assert np.all(at_face.sum(axis=1) >= 2)
    assert np.all(paths.geom_id == 1) and np.allclose(paths.path_gain, 0.5)
    # Monostatic, scattered as by a face meeting the ray square-on.
    assert np.allclose(paths.normal, -PLAIN.ray_directions[paths.ray_index])
    assert np.allclose(paths.range_m, hits.distance_m[paths.ray_index])
    # The upright edge between the two side faces is among them (|x| and |y| at the half-size).
    assert np.count_nonzero(at_face[:, 0] & at_face[:, 1] & (np.abs(local[:, 2]) < 0.08)) >= 5


@pytest.mark.parametrize("geom", [
    '<geom type="sphere" size="0.06" pos="3 0 0.06" group="4"/>',
    '<geom type="ellipsoid" size="0.04 0.07 0.05" pos="3 0 0.05" euler="0 30 15" group="4"/>',
    '<geom type="capsule" size="0.04 0.1" pos="3 0 0.04" euler="90 0 30" group="4"/>',
])
def test_smooth_bodies_have_no_edges_even_where_their_normals_turn_fast(geom):
    model, data, caster, hits, paths = _look(geom)
    on_target = np.flatnonzero(hits.geom_id == 1)
    rows = PLAIN.elevation_rays
    normal = hits.normal.reshape(-1, rows, 3)
    turn = np.einsum("ijk,ijk->ij", normal[:, :-1], normal[:, 1:])
    both = (hits.geom_id.reshape(-1, rows)[:, :-1] == 1) & (hits.geom_id.reshape(-1, rows)[:, 1:] == 1)
    assert on_target.size > 50
    assert np.any(both & (turn < math.cos(math.radians(30.0))))  # an angle test alone would draw edges
    assert paths is None


def test_a_cylinders_edges_are_its_rims():
    # A 4.5 cm can lying across the view, axis along y: its near cap rim is in view beside its side.
    model, data, caster, hits, paths = _look('<geom type="cylinder" size="0.045 0.06" pos="3 0.02 0.045" '
                                             'zaxis="0.574 -0.819 0" group="4"/>')
    assert paths is not None and paths.count >= 5
    local = _local(data, caster, paths)
    radial = np.hypot(local[:, 0], local[:, 1])
    on_rim = (np.abs(np.abs(local[:, 2]) - 0.06) < 0.02) & (np.abs(radial - 0.045) < 0.02)
    assert np.all(on_rim)


def test_the_edge_kinds_follow_the_geom_types():
    model = mujoco.MjModel.from_xml_string("""<mujoco><worldbody>
      <geom type="plane" size="1 1 0.1"/><geom type="box" size="1 1 1"/><geom type="cylinder" size="1 1"/>
      <geom type="sphere" size="1"/><geom type="capsule" size="1 1"/><geom type="ellipsoid" size="1 1 1"/>
    </worldbody></mujoco>""")
    assert geom_edge_kinds(model).tolist() == [SMOOTH, BOX, CYLINDER, SMOOTH, SMOOTH, SMOOTH, SMOOTH]
    assert MESH not in geom_edge_kinds(model)


def test_the_scene_draws_a_boxs_edges_brighter_only_where_they_are():
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, sidelobe_level_db=None,
                                 sidelobe_floor_db=None)
    frames = [SonarScene(config, appearance=SimAppearance(edge_gain=gain)).render(
        "metal-box", 30.0, 2.4, 0.0, np.random.default_rng(0), on_platform=True) for gain in (0.0, 1.0)]
    assert frames[0].meta["echo_paths"]["edge"] == 0 and frames[1].meta["echo_paths"]["edge"] > 10
    extra = frames[1].polar - frames[0].polar
    # The edges are the target's: the added echo lies inside its box (grown by the point-spread
    # function's reach of a few cells).
    box = frames[0].target_box
    inside = np.zeros(extra.shape, dtype=bool)
    inside[box.row_start - 3:box.row_stop + 3, box.col_start - 3:box.col_stop + 3] = True
    assert extra[inside].sum() > 0.99 * extra.sum() > 0
    # The plate and the empty turntable have no diffracting edges.
    empty = SonarScene(config, appearance=SimAppearance(edge_gain=1.0)).render(
        "rotating-platform", 30.0, 2.4, 0.0, np.random.default_rng(0))
    assert empty.meta["echo_paths"]["edge"] == 0


def test_the_edge_echo_reaches_the_image_at_its_range():
    model, data, caster, hits, paths = _look(BOX_XML)
    reflectivity, labels = np.array([0.1, 0.5]), np.array([1, 3], dtype=np.uint8)
    plain = form_polar_image(PLAIN, hits, reflectivity, labels, np.random.default_rng(0)).intensity
    edged = form_polar_image(PLAIN, hits, reflectivity, labels, np.random.default_rng(0), (paths,)).intensity
    extra = edged - plain
    assert np.all(extra >= -1e-12) and extra.sum() > 0
    bins = ((paths.range_m - PLAIN.range_min_m) / PLAIN.range_bin_m).astype(int)
    beams = PLAIN.ray_beam_index[paths.ray_index]
    lit = np.zeros_like(extra, dtype=bool)
    lit[bins, beams] = True
    assert extra[lit].sum() == pytest.approx(extra.sum(), rel=1e-6)
