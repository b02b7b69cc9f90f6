"""Physical truths of the simulator's model terms beyond the first hit: thin shells, the double
bounce, elevation jitter, the turntable plate, and the appearance parameters that drive them.

Small scenes are built here from MJCF strings, so each test knows its geometry exactly.
"""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest

from sim.appearance import PARAMETER_BOUNDS, SimAppearance
from sim.catalogue import DEBRIS_NAMES, PLATFORM_NAME
from sim.multipath import bounce_paths, shell_paths
from sim.raycast import SonarRayCaster
from sim.scene import SceneLabel, SonarScene
from sim.shells import exit_distance
from sonar_render import ARIS_EXPLORER_3000, SonarConfig, form_polar_image
from tests.fixtures import PLAIN_ARIS

PLAIN = PLAIN_ARIS


def _model(body: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    xml = f"""<mujoco><worldbody>
      <geom name="floor" type="plane" size="20 20 0.1" group="4"/>
      <body name="target" pos="0 0 0">{body}</body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _caster(model, data, config: SonarConfig = PLAIN) -> SonarRayCaster:
    return SonarRayCaster(model, data, config, geom_group=4, exclude_body_id=-1)


def _level_rotation() -> np.ndarray:
    """Sensor looking along world +x, level (sensor axes = world axes)."""
    return np.eye(3)


# ----- shells ----------------------------------------------------------------------------------

PRIMITIVES = {
    "box": '<geom type="box" size="0.05 0.08 0.03" pos="3 0.01 0.02" euler="10 20 30" group="4"/>',
    "sphere": '<geom type="sphere" size="0.06" pos="3 0.01 0.02" group="4"/>',
    "ellipsoid": '<geom type="ellipsoid" size="0.04 0.07 0.05" pos="3 0 0.01" euler="0 30 15" group="4"/>',
    "cylinder": '<geom type="cylinder" size="0.05 0.06" pos="3 0.01 0" euler="70 10 0" group="4"/>',
    "capsule": '<geom type="capsule" size="0.04 0.06" pos="3 0 0.01" euler="60 0 30" group="4"/>',
}


@pytest.mark.parametrize("kind", sorted(PRIMITIVES))
def test_exit_distance_is_where_the_reversed_ray_enters(kind):
    # For a convex geom, where a ray leaves it is where the same ray cast backwards from far beyond
    # first meets it: an independent check of the analytic back walls by MuJoCo's own ray test.
    model, data = _model(PRIMITIVES[kind])
    origin = np.array([0.0, 0.0, 0.3])
    rng = np.random.default_rng(0)
    target = data.geom_xpos[1] + rng.normal(0.0, 0.02, size=(200, 3))
    directions = target - origin
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    geom_id = np.empty(1, dtype=np.int32)
    groups = np.zeros(6, dtype=np.uint8)
    groups[4] = 1
    far = 10.0
    checked = 0
    for direction in directions:
        entry = mujoco.mj_ray(model, data, origin, direction, groups, 1, -1, geom_id)
        if entry < 0 or geom_id[0] != 1:
            continue
        exit_m, normal = exit_distance(model, data, np.array([1]), origin, direction[None], np.array([entry]))
        back = mujoco.mj_ray(model, data, origin + far * direction, -direction, groups, 1, 0, geom_id)
        assert geom_id[0] == 1
        assert exit_m[0] == pytest.approx(far - back, abs=1e-6)
        assert np.dot(normal[0], direction) > 0  # outward at the exit: pointing away from the sensor
        checked += 1
    assert checked > 50


def test_a_shells_back_wall_returns_at_its_range_weaker_by_transmission_squared():
    # A hollow box 0.2 m deep, square-on at 3 m: front wall at 2.9 m, back wall at 3.1 m.
    model, data = _model('<geom type="box" size="0.1 0.6 0.4" pos="3 0 0" group="4"/>')
    caster = _caster(model, data)
    rotation = _level_rotation()
    hits = caster.cast(np.zeros(3), rotation)
    transmission = np.array([0.0, 0.5, 0.0])  # floor, box, id -1
    paths = shell_paths(caster, hits, rotation, transmission, np.zeros(3), 0, target_body_id=1)
    assert len(paths) == 1
    echo = paths[0]
    back = echo.geom_id == 1
    direction = PLAIN.ray_directions[echo.ray_index[back]]
    at_back_face = 3.1 / direction[:, 0]
    # Rays that still lie inside the box's cross-section at x = 3.1 leave through its back face.
    through_back = (np.abs(direction[:, 1] * at_back_face) < 0.6) & (np.abs(direction[:, 2] * at_back_face) < 0.4)
    assert through_back.sum() > 1000
    assert np.allclose(echo.range_m[back][through_back], at_back_face[through_back], atol=1e-9)
    assert np.all(echo.range_m[back][~through_back] < at_back_face[~through_back])  # out through a side
    assert np.allclose(echo.path_gain[back], 0.25)
    # In the image: the back wall's highlight lands in its range bin, t^2 below the front wall's.
    reflectivity, labels = np.array([0.0, 0.5]), np.array([0, 1], dtype=np.uint8)
    image = form_polar_image(PLAIN, hits, reflectivity, labels, np.random.default_rng(0), paths).intensity
    column = image[:, 64]
    front_bin = int((2.9 - PLAIN.range_min_m) / PLAIN.range_bin_m)
    back_bin = int((3.1 - PLAIN.range_min_m) / PLAIN.range_bin_m)
    assert abs(int(np.argmax(column)) - front_bin) <= 1
    behind = np.arange(front_bin + 5, PLAIN.num_range_bins)
    assert abs(int(behind[np.argmax(column[behind])]) - back_bin) <= 1
    # A beam's rays span 14 deg of elevation, so each wall fills a few bins beyond its axial range.
    ratio = column[back_bin - 1 : back_bin + 6].sum() / column[front_bin - 1 : front_bin + 6].sum()
    assert ratio == pytest.approx(0.25, rel=0.02)


def test_reverberation_draws_a_ladder_and_the_floor_shows_through_at_t_to_the_fourth():
    model, data = _model('<geom type="box" size="0.1 0.3 0.2" pos="3 0 0.5" group="4"/>')
    caster = _caster(model, data)
    rotation = _level_rotation()
    # Look down a little, so rays that pass the box reach the floor behind it.
    pitch = math.radians(8.0)
    rotation = np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0], [-math.sin(pitch), 0, math.cos(pitch)]])
    origin = np.array([0.0, 0.0, 0.9])
    hits = caster.cast(origin, rotation)
    t = 0.6
    paths = shell_paths(caster, hits, rotation, np.array([0.0, t, 0.0]), np.array([0.0, 0.3, 0.0]), 2, 1)
    echo = paths[0]
    box = echo.geom_id == 1
    rays, counts = np.unique(echo.ray_index[box], return_counts=True)
    square_on = -np.einsum("ij,ij->i", hits.normal[rays], PLAIN.ray_directions[rays])
    lobe = np.clip(square_on, 0, 1) ** PLAIN.specular_exponent
    ringing = lobe > 1e-3
    # Rays meeting the face near square-on ring: the back wall and two more round trips; the rest
    # (the box's top, seen at grazing incidence) return from the back wall only.
    assert ringing.sum() > 500 and np.all(counts[ringing] == 3) and np.all(counts[~ringing] == 1)
    for ray, l in zip(rays[ringing][::101], lobe[ringing][::101]):
        gains = np.sort(echo.path_gain[box & (echo.ray_index == ray)])[::-1]
        assert np.allclose(gains, [t**2, t**2 * 0.3 * l, t**2 * 0.09 * l])
        ranges = np.sort(echo.range_m[box & (echo.ray_index == ray)])
        separation = ranges[0] - hits.distance_m[ray]  # successive echoes one wall separation apart
        assert separation > 0 and np.allclose(np.diff(ranges), separation, rtol=1e-6)
    centre = int(np.flatnonzero((PLAIN.ray_beam_index == 64) & (hits.geom_id == 1))[PLAIN.elevation_rays // 4])
    assert np.sort(echo.range_m[(echo.ray_index == centre) & box])[0] - hits.distance_m[centre] == \
        pytest.approx(0.2 / caster.world_directions[centre, 0], rel=1e-6)  # through the back face
    floor = echo.geom_id == 0
    assert floor.any() and np.allclose(echo.path_gain[floor], t**4)
    opaque = shell_paths(caster, hits, rotation, np.zeros(3), np.zeros(3), 2, 1)
    assert opaque == []  # nothing transmits: the first hits are all there is


# ----- the double bounce -------------------------------------------------------------------------


def test_double_bounce_puts_a_corner_echo_at_the_foot_of_a_face():
    # A wall 0.3 m tall standing on a plate at 3 m, its face square to the sensor, which looks down
    # 20 deg: support -> face -> sensor. The bounce meets the face at a height z, and the path is
    # longer than the direct one by a share growing with z; at the foot (z = 0) the two coincide.
    xml = """<mujoco><worldbody>
      <geom name="floor" type="plane" size="20 20 0.1" group="4"/>
      <body name="plate"><geom type="box" size="1 1 0.01" pos="3 0 0.02" group="4"/></body>
      <body name="target"><geom type="box" size="0.05 0.4 0.15" pos="3.05 0 0.18" group="4"/></body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    caster = _caster(model, data)
    tilt = math.radians(20.0)
    rotation = np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]])
    origin = np.array([0.0, 0.0, 0.03 + 3.0 * math.tan(tilt)])
    hits = caster.cast(origin, rotation)
    is_target = np.array([False, False, True, False])
    echo = bounce_paths(caster, hits, rotation, support_geom_id=1, support_body_id=1, support_top_m=0.03, bounce=0.4,
                        is_target=is_target, target_centre=np.array([3.05, 0.0, 0.18]), radius_m=1.0)
    assert echo is not None and echo.count > 100
    assert np.all(echo.geom_id == 2) and np.allclose(echo.path_gain, 0.8)
    # Every bounce point is on the face (x = 3.0) and its echo arrives no earlier than the direct
    # echo of that point; at the foot the extra path vanishes.
    foot_range = math.hypot(3.0, origin[2] - 0.03)
    assert echo.range_m.min() == pytest.approx(foot_range, abs=0.01)
    direct_top = math.hypot(3.0, origin[2] - 0.33)
    assert np.all(echo.range_m >= direct_top - 1e-6)
    face_normal = rotation.T @ np.array([-1.0, 0.0, 0.0])  # the face's normal (-x) in the sensor frame
    assert np.allclose(echo.normal, face_normal, atol=1e-6)
    reflectivity, labels = np.array([0.1, 0.2, 0.8]), np.array([1, 2, 3], dtype=np.uint8)
    plain = form_polar_image(PLAIN, hits, reflectivity, labels, np.random.default_rng(0)).intensity
    both = form_polar_image(PLAIN, hits, reflectivity, labels, np.random.default_rng(0), (echo,)).intensity
    extra = (both - plain)[:, 64]
    foot_bin = int((foot_range - PLAIN.range_min_m) / PLAIN.range_bin_m)
    assert abs(int(np.argmax(extra)) - foot_bin) <= 2  # the dihedral: strongest at the foot
    assert extra.sum() > 0.05 * plain[:, 64].sum()


# ----- elevation jitter --------------------------------------------------------------------------


def _bar_energy(offset_fraction: float, jitter: bool, frames: int) -> np.ndarray:
    """Echo energy of a horizontal bar thinner than the elevation ray spacing, per frame."""
    config = dataclasses.replace(PLAIN, elevation_jitter=jitter)
    spacing = math.radians(config.elevation_spacing_deg)
    distance = 3.0
    row = config.elevation_rays // 2
    elevation = math.radians(config.elevation_angles_deg[row]) + (offset_fraction - 0.5) * spacing
    thickness = 0.25 * spacing * distance  # a quarter of the ray spacing
    body = (f'<geom type="box" size="0.02 1.0 {0.5 * thickness:.6f}" '
            f'pos="{distance:.4f} 0 {1.0 + distance * math.tan(elevation):.6f}" group="4"/>')
    model, data = _model(body)
    caster = _caster(model, data, config)
    rng = np.random.default_rng(11)
    reflectivity, labels = np.array([0.0, 0.5]), np.array([0, 1], dtype=np.uint8)
    energy = []
    for _ in range(frames):
        hits = caster.cast(np.array([0.0, 0.0, 1.0]), _level_rotation(), rng)  # 1 m above the floor
        image = form_polar_image(config, hits, reflectivity, labels, rng).intensity
        energy.append(float(image.sum(dtype=np.float64)))
    return np.array(energy)


def test_a_thin_bar_is_seen_at_every_elevation_offset_with_jitter():
    offsets = np.linspace(0.0, 1.0, 9)[:-1]
    fixed = np.array([_bar_energy(o, jitter=False, frames=1)[0] for o in offsets])
    jittered = [_bar_energy(o, jitter=True, frames=12) for o in offsets]
    # Fixed rays: the bar is missed entirely at most offsets (it falls between two rows).
    assert np.sum(fixed == 0) >= len(offsets) // 2
    # Jittered rays: visible in every frame at every offset, and the same energy on average.
    assert all(np.all(e > 0) for e in jittered)
    means = np.array([e.mean() for e in jittered])
    assert means.max() / means.min() < 1.35
    # The jitter's expected energy is the bar's share of the slice, like the fixed rays' average.
    assert means.mean() == pytest.approx(fixed.mean(), rel=0.35)


# ----- the plate and the appearance --------------------------------------------------------------


def test_the_turntable_plate_has_its_fitted_size_and_level():
    appearance = SimAppearance()
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, range_min_m=1.6, range_max_m=3.2)
    tilt = 40.0
    scene = SonarScene(config, appearance=appearance, sonar_tilt_deg=tilt)
    distance = 2.4 * math.cos(math.radians(tilt))
    frame = scene.render(PLATFORM_NAME, 0.0, distance, 0.0, np.random.default_rng(0))
    plate = frame.labels == SceneLabel.TARGET
    box = frame.target_box
    range_m = frame.meta["target_centre_range_m"]
    # Square-on to the sensor: the plate spans its side in beam widths (47 at 2.4 m; a few more at
    # its near edge, a few fewer at its far edge) ...
    near_m, far_m = config.range_bin_centres_m[box.row_start], config.range_bin_centres_m[box.row_stop - 1]
    width_beams = box.col_stop - box.col_start
    beam_rad = math.radians(config.beam_spacing_deg)
    side = appearance.plate_side_m
    assert side / (far_m * beam_rad) - 1 <= width_beams <= side / (near_m * beam_rad) + 1
    assert appearance.plate_side_m / (range_m * beam_rad) == pytest.approx(47, abs=1.5)
    # ... and its range extent is foreshortened by the cosine of the grazing angle.
    range_extent = (box.row_stop - box.row_start) * config.range_bin_m
    assert range_extent == pytest.approx(appearance.plate_side_m * math.cos(math.radians(tilt)), rel=0.15)
    floor = frame.labels == SceneLabel.SEAFLOOR
    ratio_db = 10 * math.log10(frame.polar[plate].mean() / frame.polar[floor].mean())
    expected_db = 10 * math.log10(appearance.plate_reflectivity / appearance.seafloor_reflectivity)
    assert ratio_db == pytest.approx(expected_db, abs=2.0)


def test_appearance_round_trips_and_names_every_parameter_with_bounds():
    appearance = SimAppearance()
    flat = appearance.to_flat()
    assert set(flat) == set(SimAppearance.bounds())
    for name in DEBRIS_NAMES:
        assert f"objects.{name}.crop_width_beams" in flat
    assert "objects.rotating-platform.reflectivity" not in flat  # the plate_* fields are the platform's
    assert all(low <= flat[name] <= high for name, (low, high) in SimAppearance.bounds().items())
    again = SimAppearance.from_json(json.loads(json.dumps(appearance.to_json())))
    assert again == appearance
    changed = appearance.replace_flat({"plate_side_m": 0.5, "objects.can.transmission": 0.1})
    assert changed.plate_side_m == 0.5 and changed.object("can").transmission == 0.1
    assert changed.object("glass-jar") == appearance.object("glass-jar")
    with pytest.raises(ValueError, match="objects.can.reflectivity"):
        appearance.replace_flat({"objects.can.reflectivity": 1.5})
    with pytest.raises(ValueError, match="plate_side_m"):
        dataclasses.replace(appearance, plate_side_m=5.0)
    with pytest.raises(ValueError, match="unknown"):
        appearance.replace_flat({"plate_colour": 1.0})
    assert set(PARAMETER_BOUNDS) < set(flat)


def test_the_scene_renders_with_its_appearance():
    config = dataclasses.replace(PLAIN, elevation_jitter=True)
    # On the darkest floor, so the plate's cells hold the plate's own echo.
    dim = SonarScene(config, appearance=SimAppearance(plate_reflectivity=0.1, seafloor_reflectivity=0.005))
    bright = SonarScene(config, appearance=SimAppearance(plate_reflectivity=0.4, seafloor_reflectivity=0.005))
    levels = []
    for scene in (dim, bright):
        frame = scene.render("can", 0.0, 2.0, 0.0, np.random.default_rng(0), on_platform=True)
        levels.append(frame.polar[frame.labels == SceneLabel.PLATFORM].mean())
    assert levels[1] / levels[0] == pytest.approx(4.0, rel=0.05)
    # The formation and display parameters go through sonar_config.
    look = SimAppearance(psf_beams=1.1, gain_db=3.0, display_power=0.4)
    sonar = look.sonar_config(ARIS_EXPLORER_3000)
    assert sonar.psf_beams == 1.1 and sonar.display_power == 0.4
    assert sonar.display_floor_db == pytest.approx(look.display_floor_db - 3.0)


def test_transmission_lets_the_plate_show_through_a_plastic_object():
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False)
    opaque = SonarScene(config, appearance=SimAppearance(transmission_gain=0.0, plate_bounce=0.0))
    clear = SonarScene(config, appearance=SimAppearance(plate_bounce=0.0))
    frames = [scene.render("plastic-bottle", 0.0, 2.0, 0.0, np.random.default_rng(0), pose="sideways",
                           on_platform=True) for scene in (opaque, clear)]
    assert frames[1].meta["echo_paths"]["shell"] > 0 and frames[0].meta["echo_paths"]["shell"] == 0
    # Behind the bottle the plate returns through both walls: more plate echo than in the shadow.
    plate_energy = [f.polar[f.labels == SceneLabel.PLATFORM].sum() for f in frames]
    assert plate_energy[1] > plate_energy[0]
    # The target's own echo gains its back walls.
    target_rows = [np.flatnonzero((f.labels == SceneLabel.TARGET).any(axis=1)) for f in frames]
    assert target_rows[1].max() > target_rows[0].max()


def test_merged_echo_paths_form_the_same_image():
    # The scene hands the formation one bistatic set; written that way, monostatic echoes are the same.
    from sim.multipath import merge_paths

    scene = SonarScene(dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False))
    scene.render("glass-jar", 0.0, 2.0, 30.0, np.random.default_rng(0), on_platform=True)
    target = scene.target_model("glass-jar", True)
    rotation = target.physics.sonar_rotation
    hits = target.caster.cast(target.physics.sonar_position, rotation, np.random.default_rng(1))
    by_kind = scene.echo_paths(target, "glass-jar", hits, rotation)
    assert [len(found) for found in by_kind.values()] == [1, 1, 0]  # shell, bounce; edges off by default
    paths = by_kind["shell"] + by_kind["bounce"]
    assert paths[0].incident is None and paths[1].incident is not None
    merged = merge_paths(paths, scene.config)
    assert len(merged) == 1 and merged[0].count == sum(p.count for p in paths)
    images = [form_polar_image(scene.config, hits, target.geom_reflectivity, target.geom_labels,
                               np.random.default_rng(2), p, target.geom_specular).intensity for p in (paths, merged)]
    assert np.allclose(images[0], images[1], rtol=1e-4, atol=1e-9)
