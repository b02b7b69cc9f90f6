"""The rendered view: a debris object seen from a viewpoint on a circle, as a sonar frame.

Geometry of a look. The target's nominal position is the world origin (the turntable centre).
The sonar head sits on a horizontal circle of radius ``distance_m`` around it, at azimuth
``viewpoint_deg`` (viewpoint k of n is at 360 k / n degrees), and the UUV's nose points at the
circle's centre, or `SimAppearance.heading_offset_deg` to port of it. The sonar is pitched down
by the scene's tilt; unless told otherwise its altitude puts a point just above the target's
support (`SimAppearance.aim_height_fraction` of the target's height)
`SimAppearance.boresight_offset_deg` below the boresight (on it by default).
The object itself is turned by ``yaw_deg`` and may lie off the centre by ``target_offset_m``
(per-episode jitter), so the aspect the sonar sees is ``viewpoint_deg - yaw_deg``.

`SonarScene.sample_layout` draws the per-episode yaw, jitter and altitude change from a
generator; `SonarScene.render` returns a `SonarFrame` (polar image, 8-bit image, labels, fan,
metadata and the target's box in polar pixels). Each (target, on platform or not) gets its own
compiled model, built on first use and kept.

What returns (the model terms; `sim.appearance.SimAppearance` holds their parameters):

- first hits of every ray (jittered in elevation each frame from the frame's generator), with the
  Lambertian-plus-specular law of `sonar_render.formation`: objects with their own specular share
  (smoothness), the plate and the seafloor purely diffuse (rough), so they keep returning at the
  grazing incidence they are seen at;
- thin shells: the back wall, the reverberation ladder inside and the support seen through the
  object (`sim.multipath.shell_paths`), for objects with a transmission;
- the object-support double bounce (`sim.multipath.bounce_paths`) off the plate or the seafloor;
- the turntable: a square plate (`plate_side_m`, `plate_top_m`, `plate_reflectivity`) fitted to
  the real ``rotating-platform`` frames, objects resting on its top.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from pathlib import Path

from sim.appearance import SimAppearance
from sim.mount import DEFAULT_SONAR_TILT_DEG
from sim.catalogue import PLATFORM_NAME, STANDING, debris_spec
from sim.edges import edge_paths, geom_axes, geom_edge_kinds
from sim.multipath import bounce_paths, bounce_radius_m, merge_paths, shell_paths
from sim.physics import SCENE_PATH, SONAR_GEOM_GROUP, FlsPhysics
from sim.raycast import SonarRayCaster
from sim.surface_texture import plate_texture, texture_at
from sonar_render import (
    FanConverter,
    ImageBox,
    RayHits,
    SonarConfig,
    fan_converter,
    form_polar_image,
    intensity_to_uint8,
    label_box,
)



class SceneLabel(enum.IntEnum):
    """What each cell of a frame's label image shows (0: no echo)."""

    NO_ECHO = 0
    SEAFLOOR = 1
    PLATFORM = 2
    TARGET = 3


_LABEL_NAMES = {str(label.value): label.name.lower() for label in SceneLabel}
"""Label value (as a JSON key) to name, for the frame metadata."""


@dataclasses.dataclass(frozen=True)
class TargetLayout:
    """Per-episode randomisation of a scene (drawn by `SonarScene.sample_layout`)."""

    yaw_deg: float
    target_offset_m: tuple[float, float]
    altitude_change_m: float
    """Added to the boresight altitude of every look in the episode."""


@dataclasses.dataclass(frozen=True)
class _TargetModel:
    """One compiled scene holding a target (and maybe the platform), its caster and geom tables."""

    physics: FlsPhysics
    caster: SonarRayCaster
    geom_reflectivity: np.ndarray
    geom_labels: np.ndarray
    geom_specular: np.ndarray
    """(num_geoms,) specular share per geom (the supports 0: rough, purely diffuse)."""
    is_target: np.ndarray
    """(num_geoms + 1,) bool: geom id is the target's; the extra last entry (False) serves id -1."""
    geom_transmission: np.ndarray
    """(num_geoms + 1,) one-way wall transmission per geom (the target's only; last entry 0)."""
    geom_reverberation: np.ndarray
    """(num_geoms + 1,) reverberation per geom (the target's only; last entry 0)."""
    support_geom_id: int
    """The geom the target rests on: the plate, or the seafloor."""
    support_body_id: int
    """Its body (the platform's, or the world's for the seafloor)."""
    bounce: float
    """The support's specular reflection coefficient (double bounce)."""
    target_radius_m: float
    """Half the diagonal of the target's horizontal bounding box (either pose)."""
    plate_texture: np.ndarray | None
    """The plate's reflectivity texture (`sim.surface_texture.plate_texture`), or None (off, or no plate)."""
    geom_edge_gain: np.ndarray
    """(num_geoms + 1,) path gain of an edge echo per geom (`sim.edges`; the target's only, and not
    the empty turntable's; last entry 0)."""
    geom_edge_kind: np.ndarray
    """(num_geoms + 1,) edge kind per geom (`sim.edges.geom_edge_kinds`)."""


class _OnDemandFanLabels:
    """Descriptor behind `SonarFrame.fan_labels`: converted from the polar labels on first read.

    Most callers never look at the fan labels, and the nearest-cell remap costs about a tenth of
    a frame, so `SonarScene.render` leaves them to the first read (the frame's converter does it,
    once). A value passed to the constructor is kept as given.
    """

    def __set_name__(self, owner: type, name: str) -> None:
        self._key = f"_{name}_value"

    def __get__(self, frame: SonarFrame | None, owner: type | None = None) -> np.ndarray | None:
        if frame is None:
            return None  # the dataclass default: convert on demand
        value = frame.__dict__.get(self._key)
        if value is None and frame.fan_converter is not None:
            value = frame.fan_converter.labels(frame.labels)
            frame.__dict__[self._key] = value
        return value

    def __set__(self, frame: SonarFrame, value: np.ndarray | None) -> None:
        frame.__dict__[self._key] = value


@dataclasses.dataclass(frozen=True)
class SonarFrame:
    """One rendered look.

    polar:       (range bins, beams) float32 relative intensity (row 0 nearest, column 0 port).
    polar_u8:    the same, log-compressed to 8 bits by the config's display mapping.
    labels:      (range bins, beams) uint8 `SceneLabel` per cell.
    fan, fan_labels: the 8-bit image and the labels in Cartesian fan form (fan_labels is
                 converted on first read when the frame was made without it).
    target_box:  the target's cells in polar pixels (None if the target returned no echo).
    meta:        JSON-ready description: object, pose, geometry, target range, config.
    fan_converter: the polar-to-fan converter that makes fan_labels on demand.
    """

    polar: np.ndarray
    polar_u8: np.ndarray
    labels: np.ndarray
    fan: np.ndarray
    fan_labels: np.ndarray = _OnDemandFanLabels()
    target_box: ImageBox | None = None
    meta: dict = dataclasses.field(default_factory=dict)
    fan_converter: FanConverter | None = dataclasses.field(default=None, repr=False, compare=False)


class SonarScene:
    """Renders sonar frames of the debris catalogue.

    Args:
        config: the sonar (apply an appearance's formation and display parameters to it first with
            `SimAppearance.sonar_config` where wanted: the scene takes the config as given).
        appearance: acoustics, plate and multipath parameters (None: the physics defaults).
        sonar_tilt_deg: downward pitch of the sonar head.
        seafloor_reflectivity: backscatter of the sediment (0..1; None: the appearance's).
        altitude_jitter_m: half-width of the uniform per-episode altitude change.
        position_jitter_m: standard deviation of the per-episode target offset, per axis.
        object_scale: uniform size factor of the target objects (the platform keeps its size).
        scene_path: the MJCF (the packaged scene by default).
    """

    def __init__(
        self,
        config: SonarConfig,
        *,
        appearance: SimAppearance | None = None,
        sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG,
        seafloor_reflectivity: float | None = None,
        altitude_jitter_m: float = 0.1,
        position_jitter_m: float = 0.05,
        object_scale: float = 1.0,
        scene_path: Path = SCENE_PATH,
    ) -> None:
        self.appearance = appearance if appearance is not None else SimAppearance()
        if seafloor_reflectivity is None:
            seafloor_reflectivity = self.appearance.seafloor_reflectivity
        if not 0.0 <= seafloor_reflectivity <= 1.0:
            raise ValueError(f"seafloor_reflectivity must lie in [0, 1], got {seafloor_reflectivity}")
        if not 0.0 < sonar_tilt_deg < 90.0:
            raise ValueError(f"sonar_tilt_deg must lie in (0, 90), got {sonar_tilt_deg}")
        if not object_scale > 0:
            raise ValueError(f"object_scale must be > 0, got {object_scale}")
        self.config = config
        self.sonar_tilt_deg = float(sonar_tilt_deg)
        self.seafloor_reflectivity = float(seafloor_reflectivity)
        self.altitude_jitter_m = float(altitude_jitter_m)
        self.position_jitter_m = float(position_jitter_m)
        self.object_scale = float(object_scale)
        self.scene_path = Path(scene_path)
        self.fan = fan_converter(config)
        self._config_meta = dataclasses.asdict(config)
        self._models: dict[tuple[str, bool], _TargetModel] = {}

    def target_model(self, object_name: str, on_platform: bool) -> _TargetModel:
        """The compiled scene for `object_name` (on the turntable or on the seafloor), cached."""
        with_platform = on_platform and object_name != PLATFORM_NAME
        key = (object_name, with_platform)
        if key not in self._models:
            look = self.appearance
            names = [object_name, PLATFORM_NAME] if with_platform else [object_name]
            physics = FlsPhysics(sonar_tilt_deg=self.sonar_tilt_deg, debris_names=names, scene_path=self.scene_path,
                                 debris_scale={object_name: self.object_scale},
                                 plate=(look.plate_side_m, look.plate_top_m))
            ngeom = physics.model.ngeom
            reflectivity = np.zeros(ngeom)
            specular = np.zeros(ngeom)
            labels = np.zeros(ngeom, dtype=np.uint8)
            transmission = np.zeros(ngeom + 1)
            reverberation = np.zeros(ngeom + 1)
            edge_gain = np.zeros(ngeom + 1)
            reflectivity[physics.seafloor_geom_id] = self.seafloor_reflectivity
            labels[physics.seafloor_geom_id] = SceneLabel.SEAFLOOR
            for name in names:
                geoms = physics.debris_geom_ids(name)
                is_the_target = name == object_name
                if name == PLATFORM_NAME:
                    reflectivity[geoms] = look.plate_reflectivity
                else:
                    object_look = look.object(name)
                    reflectivity[geoms] = object_look.reflectivity
                    specular[geoms] = object_look.specular
                    transmission[geoms] = min(object_look.transmission * look.transmission_gain, 1.0)
                    reverberation[geoms] = min(object_look.reverberation * look.reverberation_gain, 1.0)
                    if is_the_target:
                        edge_gain[geoms] = look.edge_gain
                labels[geoms] = SceneLabel.TARGET if is_the_target else SceneLabel.PLATFORM
            caster = SonarRayCaster(
                physics.model,
                physics.data,
                self.config,
                geom_group=SONAR_GEOM_GROUP,
                exclude_body_id=physics.uuv_body_id,
            )
            is_target = np.append(labels == SceneLabel.TARGET, False)
            if with_platform:
                support_geom, support_body, bounce = (physics.plate_geom_id, physics.debris_body_id(PLATFORM_NAME),
                                                      look.plate_bounce)
            else:
                support_geom, support_body, bounce = physics.seafloor_geom_id, 0, look.seafloor_bounce
            radius = 0.0
            for pose in debris_spec(object_name).real_poses + (STANDING,):
                low, high = physics.debris_world_bounds(object_name, physics.debris_orientation(object_name, 0.0, pose))
                radius = max(radius, 0.5 * float(np.hypot(high[0] - low[0], high[1] - low[1])))
            has_plate = PLATFORM_NAME in names
            texture = (plate_texture(look.plate_side_m, look.plate_texture_length_m, look.plate_texture_db)
                       if has_plate and look.plate_texture_db > 0 else None)
            self._models[key] = _TargetModel(physics, caster, reflectivity, labels, specular, is_target, transmission,
                                             reverberation, int(support_geom), int(support_body), float(bounce),
                                             radius, texture, edge_gain, geom_edge_kinds(physics.model))
        return self._models[key]

    def sample_layout(self, rng: np.random.Generator) -> TargetLayout:
        """Draw one episode's target yaw (uniform), offset (normal) and altitude change (uniform)."""
        yaw_deg = float(rng.uniform(0.0, 360.0))
        offset = rng.normal(0.0, self.position_jitter_m, size=2) if self.position_jitter_m > 0 else np.zeros(2)
        altitude_change = float(rng.uniform(-self.altitude_jitter_m, self.altitude_jitter_m))
        return TargetLayout(yaw_deg, (float(offset[0]), float(offset[1])), altitude_change)

    def aim_height_m(self, object_name: str, pose: str, on_platform: bool) -> float:
        """Height above the seafloor the boresight points at: the target's support plus the
        appearance's `aim_height_fraction` of the target's height (on the platform if it is on one)."""
        physics = self.target_model(object_name, on_platform).physics
        return self._support_height_m(physics, object_name, on_platform) + (
            self.appearance.aim_height_fraction * physics.debris_height_m(object_name, pose))

    def target_centre_height_m(self, object_name: str, pose: str, on_platform: bool) -> float:
        """Height above the seafloor of the target's mid-height."""
        physics = self.target_model(object_name, on_platform).physics
        return self._support_height_m(physics, object_name, on_platform) + 0.5 * physics.debris_height_m(
            object_name, pose)

    def boresight_altitude_m(self, object_name: str, distance_m: float, pose: str, on_platform: bool) -> float:
        """Sonar altitude from which the aim point (`aim_height_m`) at `distance_m` lies
        `SimAppearance.boresight_offset_deg` below the boresight (on it at 0)."""
        aim_height = self.aim_height_m(object_name, pose, on_platform)
        return aim_height + distance_m * math.tan(math.radians(self.aim_depression_deg))

    @property
    def aim_depression_deg(self) -> float:
        """`SimAppearance.aim_depression_deg` at this scene's tilt."""
        return self.appearance.aim_depression_deg(self.sonar_tilt_deg)

    @staticmethod
    def _support_height_m(physics: FlsPhysics, object_name: str, on_platform: bool) -> float:
        """Height of what the target rests on: the plate's top, or the seafloor."""
        if not on_platform or object_name == PLATFORM_NAME:
            return 0.0
        return physics.platform_top_m

    def place(
        self,
        object_name: str,
        viewpoint_deg: float,
        distance_m: float,
        yaw_deg: float,
        *,
        pose: str = STANDING,
        on_platform: bool = False,
        target_offset_m: tuple[float, float] = (0.0, 0.0),
        sonar_altitude_m: float | None = None,
        burial_m: float = 0.0,
    ) -> dict:
        """Set up the scene for one look; return its geometry as a JSON-ready dict.

        ``burial_m`` sinks the target that far below its support (into the seafloor or platform).
        """
        debris_spec(object_name)
        if not distance_m > 0:
            raise ValueError(f"distance_m must be > 0, got {distance_m}")
        physics = self.target_model(object_name, on_platform).physics
        offset = np.asarray(target_offset_m, dtype=float)
        if on_platform and object_name != PLATFORM_NAME:
            physics.place_debris(PLATFORM_NAME, offset, yaw_deg, STANDING, 0.0)
        if burial_m < 0:
            raise ValueError(f"burial_m must be >= 0, got {burial_m}")
        support = self._support_height_m(physics, object_name, on_platform)
        physics.place_debris(object_name, offset, yaw_deg, pose, support - burial_m)
        if sonar_altitude_m is None:
            sonar_altitude_m = self.boresight_altitude_m(object_name, distance_m, pose, on_platform)
        if not sonar_altitude_m > 0:
            raise ValueError(f"sonar_altitude_m must be > 0, got {sonar_altitude_m}")
        angle = math.radians(viewpoint_deg)
        sonar_position = np.array([distance_m * math.cos(angle), distance_m * math.sin(angle), sonar_altitude_m])
        # Turning the nose to port (heading up) puts the aim point to starboard in the fan.
        physics.place_sonar(sonar_position, heading_deg=viewpoint_deg + 180.0 + self.appearance.heading_offset_deg)
        physics.forward()
        aim = np.array([offset[0], offset[1], self.target_centre_height_m(object_name, pose, on_platform)])
        return {
            "object": object_name,
            "pose": pose,
            "on_platform": bool(on_platform),
            "viewpoint_deg": float(viewpoint_deg),
            "distance_m": float(distance_m),
            "yaw_deg": float(yaw_deg),
            "aspect_deg": float((viewpoint_deg - yaw_deg) % 360.0),
            "target_offset_m": [float(v) for v in offset],
            "burial_m": float(burial_m),
            "object_scale": self.object_scale,
            "sonar_altitude_m": float(sonar_altitude_m),
            "sonar_tilt_deg": self.sonar_tilt_deg,
            "sonar_position_m": physics.sonar_position.tolist(),
            "target_centre_range_m": float(np.linalg.norm(aim - physics.sonar_position)),
            "target_centre_azimuth_deg": float(self._azimuth_deg(physics, aim)),
        }

    @staticmethod
    def _azimuth_deg(physics: FlsPhysics, point: np.ndarray) -> float:
        """Bearing of a world point from the sonar (positive to starboard, as the beams)."""
        local = physics.sonar_rotation.T @ (np.asarray(point) - physics.sonar_position)
        return math.degrees(math.atan2(-local[1], local[0]))

    def render(
        self,
        object_name: str,
        viewpoint_deg: float,
        distance_m: float,
        yaw_deg: float,
        rng: np.random.Generator,
        *,
        pose: str = STANDING,
        on_platform: bool = False,
        target_offset_m: tuple[float, float] = (0.0, 0.0),
        sonar_altitude_m: float | None = None,
        burial_m: float = 0.0,
    ) -> SonarFrame:
        """Render one look (see the module docstring for the geometry); `rng` drives the speckle."""
        meta = self.place(
            object_name,
            viewpoint_deg,
            distance_m,
            yaw_deg,
            pose=pose,
            on_platform=on_platform,
            target_offset_m=target_offset_m,
            sonar_altitude_m=sonar_altitude_m,
            burial_m=burial_m,
        )
        target = self.target_model(object_name, on_platform)
        rotation = target.physics.sonar_rotation
        hits = target.caster.cast(target.physics.sonar_position, rotation, rng)
        if target.plate_texture is not None:
            hits = self._textured(target, hits)
        geom_labels = target.geom_labels
        paths = self.echo_paths(target, object_name, hits, rotation)
        polar = form_polar_image(self.config, hits, target.geom_reflectivity, geom_labels, rng,
                                 merge_paths([p for kind in paths.values() for p in kind], self.config),
                                 target.geom_specular)
        polar_u8 = intensity_to_uint8(self.config, polar.intensity)

        # Geom ids are >= -1; index -1 reads the table's last entry, a "not the target" slot.
        on_target = np.take(target.is_target, hits.geom_id)
        target_ranges = hits.distance_m[on_target]
        target_box = label_box(polar.labels, SceneLabel.TARGET)
        meta.update(
            target_range_m=[float(target_ranges.min()), float(target_ranges.max())] if target_ranges.size else None,
            target_box_polar=dict(vars(target_box)) if target_box else None,  # not asdict's deep copy
            label_names=dict(_LABEL_NAMES),
            config=dict(self._config_meta),
        )
        meta.update(echo_paths={kind: int(sum(p.count for p in found)) for kind, found in paths.items()})
        return SonarFrame(
            polar=polar.intensity,
            polar_u8=polar_u8,
            labels=polar.labels,
            fan=self.fan.image(polar_u8),
            target_box=target_box,
            meta=meta,
            fan_converter=self.fan,
        )

    def _textured(self, target: _TargetModel, hits: RayHits) -> RayHits:
        """`hits` with the plate texture's factor on every ray that hit the plate."""
        physics = target.physics
        geom = physics.plate_geom_id
        on_plate = np.flatnonzero(hits.geom_id == geom)
        factor = np.ones(hits.num_rays, dtype=np.float32)
        if on_plate.size:
            points = target.caster.origin + target.caster.world_directions[on_plate] * hits.distance_m[on_plate, None]
            # World to the plate geom's frame: R^T (p - x), with R = xmat (its columns are the geom's axes).
            local = (points - physics.data.geom_xpos[geom]) @ physics.data.geom_xmat[geom].reshape(3, 3)
            factor[on_plate] = texture_at(target.plate_texture, self.appearance.plate_side_m, local[:, :2])
        return dataclasses.replace(hits, reflectivity_factor=factor)

    def echo_paths(self, target: _TargetModel, object_name: str, hits, rotation: np.ndarray) -> dict[str, list]:
        """The secondary echoes of a look from its first hits, by kind: ``shell`` (thin shells),
        ``bounce`` (the double bounce), ``edge`` (edge diffraction)."""
        physics = target.physics
        look = self.appearance
        paths: dict[str, list] = {"shell": [], "bounce": [], "edge": []}
        if look.transmission_gain > 0 and np.any(target.geom_transmission > 0):
            paths["shell"] += shell_paths(target.caster, hits, rotation, target.geom_transmission,
                                          target.geom_reverberation, look.reverberation_echoes,
                                          physics.debris_body_id(object_name))
        if target.bounce > 0 and object_name != PLATFORM_NAME:
            geom = target.support_geom_id
            if geom == physics.seafloor_geom_id:
                top = 0.0
            else:
                top = float(physics.data.geom_xpos[geom][2] + physics.model.geom_size[geom][2])
            height = float(physics.debris_height_m(object_name, STANDING))
            radius = bounce_radius_m(target.target_radius_m, height, self.aim_depression_deg)
            centre = physics.data.geom_xpos[physics.debris_geom_ids(object_name)].mean(axis=0)
            bounced = bounce_paths(target.caster, hits, rotation, geom, target.support_body_id, top, target.bounce,
                                   target.is_target, centre, radius, target.target_radius_m)
            if bounced is not None:
                paths["bounce"].append(bounced)
        if look.edge_gain > 0:
            edges = edge_paths(self.config, hits, target.geom_edge_gain, target.geom_edge_kind,
                               geom_axes(physics.data, rotation))
            if edges is not None:
                paths["edge"].append(edges)
        return paths
