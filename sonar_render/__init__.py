"""Sonar geometry and image formation (numpy/OpenCV only; never imports mujoco or torch).

config     `SonarConfig` (the sensor, one definition of its geometry) and presets
hits       `RayHits`, the first hit of every ray, and `EchoPaths`, echoes along other paths (through
           thin shells, bounces): the boundary with whatever casts the rays
formation  `form_polar_image` (echo, loss and gain, footprint, shadow, noise, coherent speckle with
           the beam and pulse point-spread function, glints, side lobes, labels),
           `intensity_to_uint8` (log or power display law), `label_box`
fan        `fan_converter(config)`: cached polar-to-fan remap for images and labels
"""

from sonar_render.config import ARIS_EXPLORER_3000, DAVE_HEAVY, PRESETS, WIDE_OCULUS_LIKE, SonarConfig
from sonar_render.fan import FanConverter, fan_converter
from sonar_render.formation import (
    NO_ECHO_LABEL,
    ImageBox,
    PolarImage,
    form_polar_image,
    intensity_to_uint8,
    label_box,
)
from sonar_render.hits import EchoPaths, RayHits

__all__ = [
    "ARIS_EXPLORER_3000",
    "DAVE_HEAVY",
    "EchoPaths",
    "NO_ECHO_LABEL",
    "PRESETS",
    "WIDE_OCULUS_LIKE",
    "FanConverter",
    "ImageBox",
    "PolarImage",
    "RayHits",
    "SonarConfig",
    "fan_converter",
    "form_polar_image",
    "intensity_to_uint8",
    "label_box",
]
