"""How a look is cut out of the fan around the target (:class:`CropSpec`), apart from the renderer
so that settings can be read without MuJoCo."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class CropSpec:
    """How a look is cut out of the fan around the target."""

    fixed: bool = True
    """Crop at the object's real crop size (beam widths at its range, from the scene's appearance),
    centred on the target's centre; False: grow the target's echo box by ``margin_fraction``."""
    margin_fraction: float = 0.15
    """Margin on each side, as a fraction of the target box's size on that axis."""
    min_crop_px: int = 24
    """Smallest crop side in fan pixels."""
    jitter_fraction: float = 0.10
    """Uniform jitter of the crop's centre and of each side's length, as a fraction of the side."""

    def __post_init__(self) -> None:
        if self.margin_fraction < 0 or not 0 <= self.jitter_fraction < 0.5:
            raise ValueError(f"margin_fraction must be >= 0 and jitter_fraction in [0, 0.5), got {self}")
        if self.min_crop_px < 2:
            raise ValueError(f"min_crop_px must be >= 2, got {self.min_crop_px}")
