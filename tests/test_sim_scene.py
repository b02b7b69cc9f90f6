"""Physical truths of the MuJoCo scene and the rendered frames, and the render command."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from agents.commands import render as render_command
from sim.catalogue import CATALOGUE, DEBRIS_NAMES, SIDEWAYS
from sim.physics import SCENE_PATH, SONAR_GEOM_GROUP
from models.protocol import NUM_VIEWPOINTS, viewpoint_angle_deg
from sim.appearance import SimAppearance
from sim.scene import SceneLabel, SonarScene
from sonar_render import ARIS_EXPLORER_3000

DATASET_NAMES = (
    "brown-glass-bottle can drink-carton drink-sachet glass-bottle glass-jar large-tire metal-bottle metal-box "
    "plastic-bidon plastic-bottle plastic-pipe plastic-propeller potion-glass-bottle rotating-platform small-tire "
    "valve wrench"
).split()
MEAN_CONFIG = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False)
FIRST_HITS = SimAppearance(transmission_gain=0.0, plate_bounce=0.0, seafloor_bounce=0.0, seafloor_reflectivity=0.2)
"""Only the first surface returns: no shells, no double bounce (the geometry of the first hits), on a
sandy seafloor well above the noise floor."""


@pytest.fixture(scope="module")
def scene() -> SonarScene:
    return SonarScene(ARIS_EXPLORER_3000)


@pytest.fixture(scope="module")
def mean_scene() -> SonarScene:
    """The same scene with speckle off: the expected image, for comparisons without noise."""
    return SonarScene(MEAN_CONFIG)


@pytest.fixture(scope="module")
def first_hit_scene() -> SonarScene:
    """Speckle off and only first hits returning."""
    return SonarScene(MEAN_CONFIG, appearance=FIRST_HITS)


def test_catalogue_covers_the_dataset_and_matches_the_mjcf():
    assert sorted(DEBRIS_NAMES) == sorted(DATASET_NAMES)
    model = mujoco.MjModel.from_xml_path(str(SCENE_PATH))
    body_names = {model.body(i).name for i in range(model.nbody)}
    assert {spec.body_name for spec in CATALOGUE} == {name for name in body_names if name.startswith("debris/")}
    debris_bodies = [model.body(spec.body_name).id for spec in CATALOGUE]
    debris_geoms = np.isin(model.geom_bodyid, debris_bodies)
    assert np.all(model.geom_group[debris_geoms] == SONAR_GEOM_GROUP)
    assert model.geom_group[model.geom("seafloor").id] == SONAR_GEOM_GROUP
    uuv_geoms = model.geom_bodyid == model.body("uuv").id
    assert not np.any(model.geom_group[uuv_geoms] == SONAR_GEOM_GROUP)
    assert all(0 < spec.reflectivity <= 1 for spec in CATALOGUE)


def test_viewpoints_are_45_degrees_apart():
    assert [viewpoint_angle_deg(k) for k in range(NUM_VIEWPOINTS)] == [45.0 * k for k in range(8)]
    with pytest.raises(ValueError):
        viewpoint_angle_deg(8)


@pytest.mark.parametrize("viewpoint", range(NUM_VIEWPOINTS))
def test_sonar_sits_on_the_circle_facing_the_target(scene, viewpoint):
    meta = scene.place("can", viewpoint_angle_deg(viewpoint), 2.5, 0.0)
    physics = scene.target_model("can", False).physics
    position, rotation = physics.sonar_position, physics.sonar_rotation
    assert math.hypot(position[0], position[1]) == pytest.approx(2.5, abs=1e-9)
    forward = rotation[:, 0]
    assert math.degrees(math.asin(-forward[2])) == pytest.approx(scene.sonar_tilt_deg, abs=1e-6)
    to_target = -position[:2] / np.linalg.norm(position[:2])
    turn = math.radians(scene.appearance.heading_offset_deg)  # the nose that far to port (anticlockwise)
    nose = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]]) @ to_target
    assert forward[:2] / np.linalg.norm(forward[:2]) == pytest.approx(nose, abs=1e-9)
    assert meta["sonar_altitude_m"] > 0


def test_every_object_is_visible_from_every_viewpoint(mean_scene):
    for spec in CATALOGUE:
        for pose in spec.real_poses:
            for viewpoint in range(NUM_VIEWPOINTS):
                frame = mean_scene.render(spec.name, viewpoint_angle_deg(viewpoint), 3.0, 0.0,
                                          np.random.default_rng(0), pose=pose)
                on_target = frame.labels == SceneLabel.TARGET
                assert on_target.sum() >= 5, (spec.name, pose, viewpoint)
                assert frame.polar[on_target].max() > 10 * MEAN_CONFIG.noise_intensity, (spec.name, pose, viewpoint)
                assert frame.target_box is not None


def test_box_face_highlight_lands_in_its_range_bin():
    # metal-box from viewpoint 0 with yaw 0, the sonar looking 5 deg down: its +x face (0.1 m out,
    # 8 cm tall, so within one range bin) meets the beam nearly square-on and glints.
    scene = SonarScene(MEAN_CONFIG, appearance=dataclasses.replace(FIRST_HITS, heading_offset_deg=0.0),
                       sonar_tilt_deg=5.0)
    frame = scene.render("metal-box", 0.0, 3.0, 0.0, np.random.default_rng(0))
    sonar = scene.target_model("metal-box", False).physics.sonar_position
    face_range = math.hypot(sonar[0] - 0.101, sonar[2] - 0.04)
    centre_beam = MEAN_CONFIG.num_beams // 2
    column = np.where(frame.labels[:, centre_beam] == SceneLabel.TARGET, frame.polar[:, centre_beam], 0)
    expected_bin = int((face_range - MEAN_CONFIG.range_min_m) / MEAN_CONFIG.range_bin_m)
    assert abs(int(np.argmax(column)) - expected_bin) <= 1


def test_object_casts_an_acoustic_shadow(first_hit_scene):
    frame = first_hit_scene.render("plastic-bidon", 0.0, 3.0, 0.0, np.random.default_rng(0), pose=SIDEWAYS)
    box = frame.target_box
    config = MEAN_CONFIG
    far_bin = int((frame.meta["target_range_m"][1] - config.range_min_m) / config.range_bin_m)
    behind = slice(far_bin + 3, far_bin + 30)
    object_beams = slice(box.col_start + 1, box.col_stop - 1)
    open_beams = np.r_[0 : max(box.col_start - 10, 1), min(box.col_stop + 10, config.num_beams - 1) : config.num_beams]
    shadow = frame.polar[behind, object_beams].mean()
    open_floor = frame.polar[behind][:, open_beams].mean()
    assert shadow < 0.5 * open_floor
    assert np.mean(frame.labels[behind, object_beams] == SceneLabel.NO_ECHO) > 0.5


def test_rotating_an_object_changes_the_image(mean_scene):
    first = mean_scene.render("plastic-bidon", 0.0, 3.0, 0.0, np.random.default_rng(0), pose=SIDEWAYS)
    turned = mean_scene.render("plastic-bidon", 0.0, 3.0, 40.0, np.random.default_rng(0), pose=SIDEWAYS)
    changed = np.abs(first.polar - turned.polar) > 0.1 * first.polar.max()
    assert changed.sum() > 20
    assert first.meta["aspect_deg"] != turned.meta["aspect_deg"]


def test_same_seed_same_frame(scene):
    first = scene.render("valve", 90.0, 3.0, 10.0, np.random.default_rng(3))
    again = scene.render("valve", 90.0, 3.0, 10.0, np.random.default_rng(3))
    other = scene.render("valve", 90.0, 3.0, 10.0, np.random.default_rng(4))
    assert np.array_equal(first.polar, again.polar) and np.array_equal(first.fan, again.fan)
    assert not np.array_equal(first.polar, other.polar)


def test_layout_sampling_is_seeded(scene):
    first = scene.sample_layout(np.random.default_rng(11))
    again = scene.sample_layout(np.random.default_rng(11))
    assert first == again
    assert 0 <= first.yaw_deg < 360 and abs(first.altitude_change_m) <= scene.altitude_jitter_m


def test_object_on_the_platform_sits_on_its_plate(mean_scene):
    frame = mean_scene.render("can", 0.0, 3.0, 0.0, np.random.default_rng(0), on_platform=True)
    assert (frame.labels == SceneLabel.PLATFORM).sum() > 20
    assert (frame.labels == SceneLabel.TARGET).sum() >= 5
    physics = mean_scene.target_model("can", True).physics
    assert physics.platform_top_m == pytest.approx(mean_scene.appearance.plate_top_m)
    assert physics.debris_position("can")[2] == pytest.approx(physics.platform_top_m)


@pytest.mark.parametrize("offset", [-3.0, 0.0, 4.5])
def test_boresight_offset_puts_the_aim_point_below_the_beam_axis(offset):
    scene = SonarScene(ARIS_EXPLORER_3000, appearance=SimAppearance(boresight_offset_deg=offset, heading_offset_deg=0.0))
    scene.place("can", 90.0, 2.0, 0.0, on_platform=True)
    physics = scene.target_model("can", True).physics
    to_aim = np.array([0.0, 0.0, scene.aim_height_m("can", "standing", True)]) - physics.sonar_position
    assert math.hypot(*to_aim[:2]) == pytest.approx(2.0)
    assert math.degrees(math.atan2(-to_aim[2], math.hypot(*to_aim[:2]))) == pytest.approx(scene.sonar_tilt_deg + offset)
    axis = physics.sonar_rotation[:, 0]
    assert math.degrees(math.acos(axis @ to_aim / np.linalg.norm(to_aim))) == pytest.approx(abs(offset), abs=1e-6)


def test_an_aim_point_below_the_axis_lights_the_far_side_of_the_plate():
    """The two-way elevation pattern: the plate's far half lies nearer the beam's axis than its
    near half once the aim point sits below the axis, and returns more than it does when the aim
    point sits on the axis or above it (where grazing incidence leaves the far half darker)."""
    far_over_near = {}
    for offset in (-4.0, 0.0, 4.0):
        scene = SonarScene(MEAN_CONFIG, appearance=SimAppearance(boresight_offset_deg=offset))
        frame = scene.render("rotating-platform", 0.0, 1.8, 0.0, np.random.default_rng(0), on_platform=True)
        rows = np.flatnonzero((frame.labels == SceneLabel.TARGET).any(axis=1))  # the plate is the target here
        middle = (rows[0] + rows[-1]) // 2
        plate = np.where(frame.labels == SceneLabel.TARGET, frame.polar, np.nan)
        far_over_near[offset] = np.nanmean(plate[middle:]) / np.nanmean(plate[: middle])
    assert far_over_near[-4.0] < far_over_near[0.0] < 1.0 < far_over_near[4.0], far_over_near


@pytest.mark.parametrize("turn", [-5.0, 0.0, 6.5])
def test_heading_offset_puts_the_aim_point_off_the_fan_centre(turn):
    """The heading turns, the sonar stays where it was. The aim point, on the boresight before the
    turn, then lies at azimuth atan2(cos t sin h, cos^2 t cos h + sin^2 t) for a sonar pitched down
    by t (the aim point's direction in the turned vehicle's frame, seen from the pitched head):
    the turn itself for a level sonar, less for one looking down, to starboard for a turn to port."""
    centred = SonarScene(ARIS_EXPLORER_3000).place("can", 90.0, 2.0, 0.0, on_platform=True)
    turned = SonarScene(ARIS_EXPLORER_3000, appearance=SimAppearance(heading_offset_deg=turn))
    meta = turned.place("can", 90.0, 2.0, 0.0, on_platform=True)
    assert meta["sonar_position_m"] == pytest.approx(centred["sonar_position_m"])
    assert meta["target_centre_range_m"] == pytest.approx(centred["target_centre_range_m"])
    physics = turned.target_model("can", True).physics
    aim = physics.sonar_rotation.T @ (np.array([0.0, 0.0, turned.aim_height_m("can", "standing", True)])
                                      - physics.sonar_position)
    t, h = math.radians(turned.sonar_tilt_deg), math.radians(turn)
    expected = math.degrees(math.atan2(math.cos(t) * math.sin(h), math.cos(t) ** 2 * math.cos(h) + math.sin(t) ** 2))
    assert math.degrees(math.atan2(-aim[1], aim[0])) == pytest.approx(expected, abs=1e-6)
    assert abs(meta["target_centre_azimuth_deg"] - expected) < 0.05  # the object's centre lies just above the aim


def test_an_off_centre_target_is_lit_brighter_on_the_side_towards_the_fan_centre():
    """With an across-fan beam pattern, the plate seen to starboard of the fan's centre returns
    more from its port half than from its starboard half, the mirror image to port, and evenly
    when centred."""
    port_over_starboard = {}
    for turn in (-5.0, 0.0, 5.0):
        appearance = SimAppearance(heading_offset_deg=turn)
        scene = SonarScene(dataclasses.replace(MEAN_CONFIG, azimuth_edge_gain_db=-12.0), appearance=appearance)
        frame = scene.render("rotating-platform", 0.0, 1.8, 0.0, np.random.default_rng(0), on_platform=True)
        plate = np.where(frame.labels == SceneLabel.TARGET, frame.polar, np.nan)
        columns = np.flatnonzero((frame.labels == SceneLabel.TARGET).any(axis=0))
        middle = (columns[0] + columns[-1] + 1) // 2
        port_over_starboard[turn] = np.nanmean(plate[:, :middle]) / np.nanmean(plate[:, middle:])
    assert port_over_starboard[-5.0] < 0.9 and port_over_starboard[5.0] > 1.1, port_over_starboard
    assert port_over_starboard[0.0] == pytest.approx(1.0, abs=0.03), port_over_starboard


def test_render_command_writes_its_files(tmp_path: Path):
    parser = argparse.ArgumentParser()
    render_command.register(parser.add_subparsers())
    out = tmp_path / "look"
    args = parser.parse_args(
        ["render", "--object", "can", "--viewpoint", "3", "--distance-m", "3", "--yaw-deg", "0", "--seed", "0",
         "--out", str(out)]
    )
    assert args.func(args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["fan.png", "labels.npy", "meta.json", "polar.npy", "polar.png"]
    polar = np.load(out / "polar.npy")
    assert polar.dtype == np.float32 and polar.shape == (512, 128)
    assert np.load(out / "labels.npy").shape == polar.shape
    meta = json.loads((out / "meta.json").read_text())
    assert meta["object"] == "can" and meta["viewpoint_deg"] == 135.0 and meta["config"]["num_beams"] == 128
    low, high = meta["target_range_m"]
    assert 2.5 < low <= high < 3.5
