"""The rendered view: a debris object seen from a viewpoint on a circle, as a sonar frame.

Geometry of a look. The target's nominal position is the world origin (the turntable centre).
The sonar head sits on a horizontal circle of radius ``distance_m`` around it, at azimuth
``viewpoint_deg`` (viewpoint k of n is at 360 k / n degrees), and the UUV's nose points at the
circle's centre. The sonar is pitched down by the scene's tilt; unless told otherwise its
altitude puts the target's mid-height on the boresight. The object itself is turned by
``yaw_deg`` and may lie off the centre by ``target_offset_m`` (per-episode jitter), so the aspect
the sonar sees is ``viewpoint_deg - yaw_deg``.

`SonarScene.sample_layout` draws the per-episode yaw, jitter and altitude change from a
generator; `SonarScene.render` returns a `SonarFrame` (polar image, 8-bit image, labels, fan,
metadata and the target's box in polar pixels). Each (target, on platform or not) gets its own
compiled model, built on first use and kept.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from sim.catalogue import PLATFORM_NAME, SAND_REFLECTIVITY, STANDING, debris_spec
from sim.physics import SONAR_GEOM_GROUP, FlsPhysics
from sim.raycast import SonarRayCaster
from sonar_render import (
    FanConverter,
    ImageBox,
    SonarConfig,
    fan_converter,
    form_polar_image,
    intensity_to_uint8,
    label_box,
)

DEFAULT_SONAR_TILT_DEG = 20.0
"""Downward pitch of the sonar head below the UUV's body axis."""
DEFAULT_STANDOFF_M = 3.0
"""Horizontal distance from the sonar to the turntable centre, as in the real recordings."""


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
    is_target: np.ndarray
    """(num_geoms + 1,) bool: geom id is the target's; the extra last entry (False) serves id -1."""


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
        config: the sonar.
        sonar_tilt_deg: downward pitch of the sonar head.
        seafloor_reflectivity: backscatter of the sediment (0..1).
        altitude_jitter_m: half-width of the uniform per-episode altitude change.
        position_jitter_m: standard deviation of the per-episode target offset, per axis.
        object_scale: uniform size factor of the target objects (the platform keeps its size).
    """

    def __init__(
        self,
        config: SonarConfig,
        *,
        sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG,
        seafloor_reflectivity: float = SAND_REFLECTIVITY,
        altitude_jitter_m: float = 0.1,
        position_jitter_m: float = 0.05,
        object_scale: float = 1.0,
    ) -> None:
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
        self.fan = fan_converter(config)
        self._config_meta = dataclasses.asdict(config)
        self._models: dict[tuple[str, bool], _TargetModel] = {}

    def target_model(self, object_name: str, on_platform: bool) -> _TargetModel:
        """The compiled scene for `object_name` (on the turntable or on the seafloor), cached."""
        with_platform = on_platform and object_name != PLATFORM_NAME
        key = (object_name, with_platform)
        if key not in self._models:
            names = [object_name, PLATFORM_NAME] if with_platform else [object_name]
            physics = FlsPhysics(sonar_tilt_deg=self.sonar_tilt_deg, debris_names=names,
                                 debris_scale={object_name: self.object_scale})
            reflectivity = np.zeros(physics.model.ngeom)
            labels = np.zeros(physics.model.ngeom, dtype=np.uint8)
            reflectivity[physics.seafloor_geom_id] = self.seafloor_reflectivity
            labels[physics.seafloor_geom_id] = SceneLabel.SEAFLOOR
            for name in names:
                geoms = physics.debris_geom_ids(name)
                reflectivity[geoms] = debris_spec(name).reflectivity
                labels[geoms] = SceneLabel.TARGET if name == object_name else SceneLabel.PLATFORM
            caster = SonarRayCaster(
                physics.model,
                physics.data,
                self.config,
                geom_group=SONAR_GEOM_GROUP,
                exclude_body_id=physics.uuv_body_id,
            )
            is_target = np.append(labels == SceneLabel.TARGET, False)
            self._models[key] = _TargetModel(physics, caster, reflectivity, labels, is_target)
        return self._models[key]

    def sample_layout(self, rng: np.random.Generator) -> TargetLayout:
        """Draw one episode's target yaw (uniform), offset (normal) and altitude change (uniform)."""
        yaw_deg = float(rng.uniform(0.0, 360.0))
        offset = rng.normal(0.0, self.position_jitter_m, size=2) if self.position_jitter_m > 0 else np.zeros(2)
        altitude_change = float(rng.uniform(-self.altitude_jitter_m, self.altitude_jitter_m))
        return TargetLayout(yaw_deg, (float(offset[0]), float(offset[1])), altitude_change)

    def aim_height_m(self, object_name: str, pose: str, on_platform: bool) -> float:
        """Height above the seafloor of the target's mid-height (on the platform if it is on one)."""
        physics = self.target_model(object_name, on_platform).physics
        return self._support_height_m(physics, object_name, on_platform) + 0.5 * physics.debris_height_m(
            object_name, pose
        )

    def boresight_altitude_m(self, object_name: str, distance_m: float, pose: str, on_platform: bool) -> float:
        """Sonar altitude that puts the target's mid-height on the boresight from `distance_m`."""
        aim_height = self.aim_height_m(object_name, pose, on_platform)
        return aim_height + distance_m * math.tan(math.radians(self.sonar_tilt_deg))

    @staticmethod
    def _support_height_m(physics: FlsPhysics, object_name: str, on_platform: bool) -> float:
        if not on_platform or object_name == PLATFORM_NAME:
            return 0.0
        return physics.debris_height_m(PLATFORM_NAME, STANDING)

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
        physics.place_sonar(sonar_position, heading_deg=viewpoint_deg + 180.0)
        physics.forward()
        aim = np.array([offset[0], offset[1], self.aim_height_m(object_name, pose, on_platform)])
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
        }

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
        hits = target.caster.cast(target.physics.sonar_position, target.physics.sonar_rotation)
        geom_labels = target.geom_labels
        polar = form_polar_image(self.config, hits, target.geom_reflectivity, geom_labels, rng)
        polar_u8 = intensity_to_uint8(self.config, polar.intensity)

        # Geom ids are >= -1; index -1 reads the table's last entry, a "not the target" slot.
        on_target = np.take(target.is_target, hits.geom_id)
        target_ranges = hits.distance_m[on_target]
        target_box = label_box(polar.labels, SceneLabel.TARGET)
        meta.update(
            target_range_m=[float(target_ranges.min()), float(target_ranges.max())] if target_ranges.size else None,
            target_box_polar=dataclasses.asdict(target_box) if target_box else None,
            label_names=dict(_LABEL_NAMES),
            config=dict(self._config_meta),
        )
        return SonarFrame(
            polar=polar.intensity,
            polar_u8=polar_u8,
            labels=polar.labels,
            fan=self.fan.image(polar_u8),
            target_box=target_box,
            meta=meta,
            fan_converter=self.fan,
        )
