"""The sonar's configuration and the geometry derived from it.

`SonarConfig` is the one description of the sensor: aperture, range window, resolution, how many
rays sample each beam, the acoustic loss and gain laws, noise and display mapping. Every derived
quantity (range-bin edges, beam angles, ray directions, per-ray weights, the range gain law) is a
property here, so the ray caster, the image formation, the fan conversion and the logger all use
one definition.

Sensor frame: x forward along the boresight, y to port (left), z up. Azimuth is measured positive
to starboard (right), so beam 0 is the leftmost beam and a polar image reads left to right like
the fan seen from above. Elevation is positive up.

Presets (module constants, derive variants with `dataclasses.replace`):
    ARIS_EXPLORER_3000   128 beams over 28.8 deg, 14 deg elevation, 0.7-5 m, 512 bins
    WIDE_OCULUS_LIKE     512 beams over 130 deg, 20 deg elevation, 0.3-10 m, 512 bins
    DAVE_HEAVY           512 beams x 114 elevation rays over 10 m (the size DAVE benchmarks)
"""

from __future__ import annotations

import dataclasses
import math
from functools import cached_property

import numpy as np

SPECKLE_MODELS = ("coherent", "incoherent")
"""`SonarConfig.speckle_model` values."""


@dataclasses.dataclass(frozen=True)
class SonarConfig:
    """A forward-looking imaging sonar and the way its images are formed.

    Intensities are relative: 1.0 is the echo of a unit-reflectivity surface facing the sensor
    and filling a whole beam, after time-varied gain.
    """

    num_beams: int = 128
    """Azimuth beams, i.e. columns of the polar image."""
    azimuth_fov_deg: float = 28.8
    """Full azimuth aperture covered by the beams."""
    elevation_fov_deg: float = 14.0
    """Full elevation aperture of every beam."""
    range_min_m: float = 0.7
    """Start of the range window (the first bin's near edge)."""
    range_max_m: float = 5.0
    """End of the range window (the last bin's far edge)."""
    num_range_bins: int = 512
    """Range samples, i.e. rows of the polar image (row 0 is nearest)."""
    elevation_rays: int = 48
    """Rays sampling each beam across its elevation aperture."""
    rays_per_beam: int = 2
    """Sub-beam rays sampling each beam across its azimuth width."""
    elevation_edge_gain_db: float = -6.0
    """Two-way elevation beam pattern at the aperture edge, relative to boresight (Gaussian in angle)."""
    azimuth_edge_gain_db: float = -12.0
    """Two-way sensitivity of the outermost beams relative to the centre beam (Gaussian in angle
    across the fan; 0: every beam equally sensitive). A lens-array sonar's element directivity
    dims echoes towards the fan's edges; the receiver noise, added after, is not dimmed. Fitted
    with `sim.appearance.SimAppearance.heading_offset_deg` to the real empty plate's training-sector
    crops, which are brighter on their port side (docs/sim2real.md)."""
    specular_fraction: float = 0.3
    """Share of a surface's reflectivity returned as a specular lobe (the rest is Lambertian)."""
    specular_exponent: float = 40.0
    """Sharpness of the specular lobe: cos(incidence) ** exponent."""
    max_footprint_bins: int = 48
    """Cap on how many range bins one ray's surface footprint spreads over (grazing hits)."""
    spreading_exponent: float = 2.0
    """One-way geometric spreading: intensity falls as range ** -exponent each way (2 = spherical)."""
    absorption_db_per_m: float = 0.9
    """One-way absorption in water at the sonar's frequency."""
    tvg_range_exponent: float = 2.0
    """Time-varied gain on intensity grows as range ** exponent (2 is the '20 log r' law)."""
    tvg_absorption_db_per_m: float = 0.9
    """Absorption the time-varied gain compensates (one-way, applied two-way)."""
    sidelobe_level_db: float | None = -18.0
    """Azimuth side lobes (intensity re the echo, dB, < 0); None turns them off. Coherent model: the
    side lobe k beams out (k = 2 .. extent + 1) leaks level * 2 / k of each cell's echo, the main
    lobe keeping the rest: ARIS's lens array has high, slowly falling side lobes (real frames: a
    saturated glint lifts its row by 14 levels 5 to 7 beams out, 6 levels 11 beams out). Incoherent
    model: an intensity blur, level / k^2 at k = 1 .. extent beams."""
    sidelobe_extent_beams: int = 12
    """How many beams on each side receive side-lobe leakage."""
    sidelobe_floor_db: float | None = -40.0
    """Far side-lobe pedestal (coherent model): every beam also receives this share (intensity, dB)
    of the summed echo of its range row over all beams, so a strong glint draws a faint line across
    the whole fan, as ARIS images show. None turns it off."""
    noise_intensity: float = 7.943e-5
    """Mean intensity of the additive noise floor (after gain), in the relative intensity unit (1 dB
    below 1e-4, with `display_floor_db` 1 dB lower: the frames of echoes 1 dB stronger, which make up
    for the across-fan pattern's loss at the target's bearing)."""
    speckle_model: str = "coherent"
    """``coherent``: every cell's echo is a complex amplitude with a random phase (diffuse part) and a
    steady part (glints), convolved with the beam and pulse point-spread function, then detected
    (|.|^2): speckle correlated across beams and range like the real sonar's, Rician where glints
    dominate. ``incoherent``: the mean intensity times an independent Gamma(looks) draw per cell."""
    psf_range_bins: float = 0.3
    """Coherent model: standard deviation of the Gaussian pulse response along range (complex
    amplitude, in range bins); 0 leaves range samples uncorrelated. The real empty plate's speckle
    (`sim.crop_statistics.speckle_autocorrelation` of its training-sector crops,
    `tests/test_sim_texture.py`) is longer along range than this and `detection_range_bins` give
    (summed over lags 1-2 px: 0.52 real, 0.40 here) and is matched by 0.4 and 0.7 bins (0.53), which
    also bring the object crops' range correlation (`realism`) nearer the real one; but the sim-only
    CNN trained with them scored lower on the real training sectors at both seeds tried (0.384 and
    0.361 against 0.408 and 0.397), so the defaults stay (the shipped calibration fits its own)."""
    psf_beams: float = 0.6
    """Coherent model: standard deviation of the Gaussian main lobe across beams (complex amplitude,
    in beams); 0 leaves beams uncorrelated (side lobes aside). The real plate correlates further
    across beams than this gives (0.29 against 0.17 at 3 px), but it also correlates at 6 px, where
    no beam's response reaches: the plate's own slowly varying texture, which the rendered plate
    lacks. 0.7 matched the plate and overshot the object crops' correlation across beams
    (`realism`)."""
    detection_range_bins: float = 0.6
    """Coherent model: standard deviation (range bins) of a Gaussian smoothing of the detected
    intensity along range (the receiver's video bandwidth, the averaging of raw samples into range
    bins); it lowers the speckle contrast like averaging looks. 0 turns it off."""
    glint_steady_fraction: float = 0.0
    """Coherent model: share of the specular-lobe echo that is a steady (deterministic-amplitude)
    component, giving Rician statistics on glints; the rest is diffuse (Rayleigh). 0 by default:
    fully steady glints (1) made the sim-only CNN worse on the real training sectors (0.318 against
    0.362, 2 seeds, each worse); real ARIS glints bloom and flicker from look to look."""
    speckle_looks: float = 2.0
    """Incoherent model: intensity per cell is mean * Gamma(looks, 1/looks); 1 gives Rayleigh amplitude.
    Coherent model: a whole number of independent looks (coherent fields with fresh phases, e.g. the
    raw range samples averaged into one range bin) whose detected intensities are averaged."""
    speckle_enabled: bool = True
    """False gives the expected (mean) image: signal plus noise floor, no speckle."""
    elevation_jitter: bool = True
    """Each frame, every ray is moved to a random elevation inside its own elevation slice (drawn
    from the frame's generator): stratified sampling of the beam, so an object thinner than the
    ray spacing is hit in proportion to the share of the slice it covers instead of all or never."""
    display_floor_db: float = -48.5
    """Intensity (dB re the relative unit) shown as 0 in the 8-bit image. The ARIS defaults of the
    display and speckle (floor, span, power, looks, point-spread widths) are fitted to the real
    empty-plate frames of the training sectors, rendered at 2.4 m and 40 deg with the default
    appearance (tests/test_sim_texture.py checks them): plate level median / std / skew
    130 / 27 / -0.08 real, 126 / 32 / 0.11 sim; tank floor 64 / 22 / 0.23 real, 60 / 23 / 0.32 sim
    (with every beam equally sensitive and the floor and noise 1 dB higher, before the across-fan
    pattern: 128 / 30 / 0.07 and 62 / 22 / 0.1);
    intensity autocorrelation across pixels 0.71 0.43 0.17 0.12 0.09 real, 0.69 0.39 0.13 0.07 0.02
    sim; along range 0.38 0.09 real, 0.33 0.03 sim (with each row of a beam block one value,
    `sonar_render.fan`)."""
    display_range_db: float = 24.8
    """Span in dB from black to white in the 8-bit image."""
    display_power: float = 0.2
    """Display law between floor and floor + span: 0 is logarithmic (level linear in dB); p > 0
    maps level linearly in intensity**p (Box-Cox), so p = 0.5 is linear in amplitude. Real ARIS
    frames' plate speckle has a positive skew, which a log law cannot give (docs/sim2real.md)."""
    beam_blocks: bool = True
    """The fan draws each beam as a block of constant value across its azimuth width (as ARIS
    images do), interpolating along range only; False interpolates across beams too."""
    fan_width_px: int = 256
    """Width of the Cartesian fan image; its height follows from the geometry at square pixels."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.type == "float | None" and value is None:
                continue
            if field.type == "str":
                if not isinstance(value, str):
                    raise ValueError(f"SonarConfig.{field.name} must be a string, got {value!r}")
                continue
            if field.type == "bool":
                if not isinstance(value, (bool, np.bool_)):
                    raise ValueError(f"SonarConfig.{field.name} must be a bool, got {value!r}")
            elif field.type == "int":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"SonarConfig.{field.name} must be an integer, got {value!r}")
                if value < 1:
                    raise ValueError(f"SonarConfig.{field.name} must be >= 1, got {value!r}")
            elif isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f"SonarConfig.{field.name} must be a number, got {value!r}")
            elif not math.isfinite(value):
                raise ValueError(f"SonarConfig.{field.name} must be finite, got {value!r}")
        self._require("range_min_m", self.range_min_m >= 0, "must be >= 0")
        self._require("range_max_m", self.range_max_m > self.range_min_m, f"must exceed range_min_m={self.range_min_m}")
        self._require("azimuth_fov_deg", 0 < self.azimuth_fov_deg < 180, "must lie in (0, 180)")
        self._require("elevation_fov_deg", 0 < self.elevation_fov_deg < 90, "must lie in (0, 90)")
        self._require("elevation_edge_gain_db", self.elevation_edge_gain_db <= 0, "must be <= 0")
        self._require("azimuth_edge_gain_db", self.azimuth_edge_gain_db <= 0, "must be <= 0")
        self._require("specular_fraction", 0 <= self.specular_fraction <= 1, "must lie in [0, 1]")
        self._require("specular_exponent", self.specular_exponent >= 1, "must be >= 1")
        for name in ("sidelobe_level_db", "sidelobe_floor_db"):
            if getattr(self, name) is not None:
                self._require(name, getattr(self, name) < 0, "must be < 0 (or None for off)")
        self._require("speckle_model", self.speckle_model in SPECKLE_MODELS, f"must be one of {SPECKLE_MODELS}")
        for name in ("psf_range_bins", "psf_beams", "display_power", "detection_range_bins"):
            self._require(name, getattr(self, name) >= 0, "must be >= 0")
        self._require("psf_range_bins", self.psf_range_bins <= 8, "must be <= 8 (bins)")
        self._require("psf_beams", self.psf_beams <= 8, "must be <= 8 (beams)")
        self._require("detection_range_bins", self.detection_range_bins <= 8, "must be <= 8 (bins)")
        self._require("display_power", self.display_power <= 2, "must be <= 2")
        self._require("glint_steady_fraction", 0 <= self.glint_steady_fraction <= 1, "must lie in [0, 1]")
        if self.speckle_model == "coherent":
            self._require("speckle_looks", float(self.speckle_looks).is_integer() and self.speckle_looks <= 16,
                          "must be a whole number <= 16 with speckle_model='coherent'")
        for name in ("spreading_exponent", "absorption_db_per_m", "tvg_range_exponent",
                     "tvg_absorption_db_per_m", "noise_intensity"):
            self._require(name, getattr(self, name) >= 0, "must be >= 0")
        self._require("speckle_looks", self.speckle_looks > 0, "must be > 0")
        self._require("display_range_db", self.display_range_db > 0, "must be > 0")

    def _require(self, name: str, condition: bool, rule: str) -> None:
        if not condition:
            raise ValueError(f"SonarConfig.{name} {rule}, got {getattr(self, name)!r}")

    # ----- range and azimuth axes ------------------------------------------------------------

    @property
    def range_bin_m(self) -> float:
        """Size of one range bin."""
        return (self.range_max_m - self.range_min_m) / self.num_range_bins

    @cached_property
    def range_bin_edges_m(self) -> np.ndarray:
        """num_range_bins + 1 bin edges from range_min_m to range_max_m."""
        return np.linspace(self.range_min_m, self.range_max_m, self.num_range_bins + 1)

    @cached_property
    def range_bin_centres_m(self) -> np.ndarray:
        edges = self.range_bin_edges_m
        return 0.5 * (edges[:-1] + edges[1:])

    @property
    def beam_spacing_deg(self) -> float:
        return self.azimuth_fov_deg / self.num_beams

    @cached_property
    def beam_angles_deg(self) -> np.ndarray:
        """Azimuth of each beam's centre, ascending (positive to starboard)."""
        half = 0.5 * self.azimuth_fov_deg
        return np.linspace(-half, half, self.num_beams, endpoint=False) + 0.5 * self.beam_spacing_deg

    @property
    def elevation_spacing_deg(self) -> float:
        return self.elevation_fov_deg / self.elevation_rays

    @cached_property
    def elevation_angles_deg(self) -> np.ndarray:
        """Elevation of each ray row, centred in equal slices of the aperture, ascending."""
        half = 0.5 * self.elevation_fov_deg
        return np.linspace(-half, half, self.elevation_rays, endpoint=False) + 0.5 * self.elevation_spacing_deg

    # ----- rays ------------------------------------------------------------------------------
    # Rays are ordered beam-major: ray = (beam * rays_per_beam + sub_beam) * elevation_rays + row.

    @property
    def num_rays(self) -> int:
        return self.num_beams * self.rays_per_beam * self.elevation_rays

    @cached_property
    def ray_azimuths_deg(self) -> np.ndarray:
        """Azimuth of every ray: sub-beam rays centred in equal slices of their beam."""
        offsets = (np.arange(self.rays_per_beam) + 0.5) * self.sub_beam_spacing_deg - 0.5 * self.beam_spacing_deg
        per_sub_beam = (self.beam_angles_deg[:, None] + offsets[None, :]).ravel()
        return np.repeat(per_sub_beam, self.elevation_rays)

    @cached_property
    def ray_elevations_deg(self) -> np.ndarray:
        return np.tile(self.elevation_angles_deg, self.num_beams * self.rays_per_beam)

    @cached_property
    def ray_beam_index(self) -> np.ndarray:
        """Which beam (image column) each ray belongs to."""
        return np.repeat(np.arange(self.num_beams), self.rays_per_beam * self.elevation_rays)

    @cached_property
    def ray_directions(self) -> np.ndarray:
        """Unit direction of every ray in the sensor frame, shape (num_rays, 3), C-contiguous."""
        azimuth = np.radians(self.ray_azimuths_deg)
        elevation = np.radians(self.ray_elevations_deg)
        directions = np.stack(
            [np.cos(elevation) * np.cos(azimuth), -np.cos(elevation) * np.sin(azimuth), np.sin(elevation)],
            axis=1,
        )
        return np.ascontiguousarray(directions)

    @property
    def sub_beam_spacing_deg(self) -> float:
        """Azimuth width each sub-beam ray stands for."""
        return self.beam_spacing_deg / self.rays_per_beam

    @cached_property
    def ray_elevation_tangents(self) -> np.ndarray:
        """Unit vector along which each ray direction moves as elevation grows, (num_rays, 3)."""
        azimuth = np.radians(self.ray_azimuths_deg)
        elevation = np.radians(self.ray_elevations_deg)
        tangents = np.stack(
            [-np.sin(elevation) * np.cos(azimuth), np.sin(elevation) * np.sin(azimuth), np.cos(elevation)],
            axis=1,
        )
        return np.ascontiguousarray(tangents)

    @cached_property
    def ray_azimuth_tangents(self) -> np.ndarray:
        """Unit vector along which each ray direction moves as azimuth grows, (num_rays, 3)."""
        azimuth = np.radians(self.ray_azimuths_deg)
        tangents = np.stack([-np.sin(azimuth), -np.cos(azimuth), np.zeros_like(azimuth)], axis=1)
        return np.ascontiguousarray(tangents)

    @cached_property
    def ray_weights(self) -> np.ndarray:
        """Share of its beam's energy each ray carries: the elevation beam pattern, summing per beam
        to that beam's across-fan sensitivity (1 at the fan's centre, see `azimuth_edge_gain_db`)."""
        half = 0.5 * self.elevation_fov_deg
        pattern_db = self.elevation_edge_gain_db * (self.elevation_angles_deg / half) ** 2
        pattern = 10.0 ** (pattern_db / 10.0)
        pattern /= pattern.sum() * self.rays_per_beam
        across_db = self.azimuth_edge_gain_db * (self.ray_azimuths_deg / (0.5 * self.azimuth_fov_deg)) ** 2
        return np.tile(pattern, self.num_beams * self.rays_per_beam) * 10.0 ** (across_db / 10.0)

    # ----- loss and gain ---------------------------------------------------------------------

    @cached_property
    def range_gain(self) -> np.ndarray:
        """Net intensity factor per range bin for a surface hit: spreading, absorption and TVG.

        Two-way spreading r^(-2n) times the ensonified area's r^2 growth times the gain r^tvg,
        with absorption two-way both in the water and in the TVG's compensation (range in metres,
        so 1 m is the reference).
        """
        r = self.range_bin_centres_m
        exponent = self.tvg_range_exponent - 2.0 * self.spreading_exponent + 2.0
        net_absorption_db = 2.0 * (self.tvg_absorption_db_per_m - self.absorption_db_per_m) * r
        return r**exponent * 10.0 ** (net_absorption_db / 10.0)


ARIS_EXPLORER_3000 = SonarConfig()
"""ARIS Explorer 3000 at 3 MHz in its high-frequency mode (the real dataset's sensor)."""

WIDE_OCULUS_LIKE = SonarConfig(
    num_beams=512,
    azimuth_fov_deg=130.0,
    elevation_fov_deg=20.0,
    range_min_m=0.3,
    range_max_m=10.0,
    num_range_bins=512,
    elevation_rays=24,
    rays_per_beam=1,
    absorption_db_per_m=0.3,
    tvg_absorption_db_per_m=0.3,
    fan_width_px=512,
)
"""A wide-aperture 1.2 MHz multibeam like the Oculus sensors in HoloOcean's defaults."""

DAVE_HEAVY = SonarConfig(
    num_beams=512,
    azimuth_fov_deg=90.0,
    elevation_fov_deg=20.0,
    range_min_m=0.3,
    range_max_m=10.0,
    num_range_bins=512,
    elevation_rays=114,
    rays_per_beam=1,
    absorption_db_per_m=0.3,
    tvg_absorption_db_per_m=0.3,
    fan_width_px=512,
)
"""The ray budget DAVE's multibeam plugin benchmarks (512 beams x 114 elevation rays, 10 m)."""

PRESETS = {"aris": ARIS_EXPLORER_3000, "wide": WIDE_OCULUS_LIKE, "heavy": DAVE_HEAVY}
"""Presets by the short name the CLI uses."""
