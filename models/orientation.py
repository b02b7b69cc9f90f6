"""Dominant target orientation from the Radon transform.

Convention (tested in tests/test_orientation.py): the orientation is the Radon projection angle
theta* (degrees, scikit-image's convention) whose projection has the largest variance, folded to
[0, 180). Projecting along a bar's length piles its mass into one sharp peak, so
theta* = bar direction + 90 degrees, with the bar direction measured counter-clockwise from the
image's +x (column) axis and y pointing up (towards row 0). The angle is axial: theta and
theta + 180 are the same line, hence the fold to [0, 180). Between looks only the change of
this axial angle, folded to [-90, 90) by ``axial_difference_deg``, is meaningful.

Input: the positive part of the preprocessed image (background is 0 after preprocessing),
block-averaged to 32 x 32 (which also averages speckle out), zero outside scikit-image's
reconstruction circle.

Two paths compute the same number:
- ``orientation_reference``: ``skimage.transform.radon`` at 1-degree steps (about 4 ms).
- ``OrientationEstimator`` (fast, about 0.2 ms): scikit-image rotates the image with bilinear
  interpolation and sums columns, which is linear in the image; the estimator precomputes that
  map for all 180 angles as one sparse matrix, so a look costs one sparse mat-vec.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import sparse

ANGLES_DEG = np.arange(180.0)
RADON_SIZE = 32


def radon_input(image: np.ndarray, size: int = RADON_SIZE) -> np.ndarray:
    """Preprocessed image -> the (size, size) float64 image both paths project."""
    image = np.maximum(np.asarray(image, dtype=np.float32), 0.0)
    small = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA).astype(np.float64)
    return np.where(_reconstruction_circle(size), small, 0.0)


def _reconstruction_circle(size: int) -> np.ndarray:
    """scikit-image's circle for ``circle=True``: centre size // 2, radius size // 2."""
    yy, xx = np.mgrid[:size, :size]
    centre = size // 2
    return (yy - centre) ** 2 + (xx - centre) ** 2 <= centre ** 2


def orientation_reference(image: np.ndarray, angles_deg: np.ndarray = ANGLES_DEG) -> float:
    """theta* by scikit-image's Radon transform (slow reference)."""
    from skimage.transform import radon

    sinogram = radon(radon_input(image), theta=angles_deg, circle=True)
    return float(np.mod(angles_deg[np.argmax(sinogram.var(axis=0))], 180.0))


class OrientationEstimator:
    """Fast theta*: scikit-image's rotate-and-sum Radon transform as a precomputed sparse map."""

    def __init__(self, size: int = RADON_SIZE, angles_deg: np.ndarray = ANGLES_DEG):
        self.size = size
        self.angles_deg = np.asarray(angles_deg, dtype=np.float64)
        self._projector = self._build_projector()

    def _build_projector(self) -> sparse.csr_matrix:
        """Row a*size + j = detector bin j at angle a; columns = input pixels (row-major).

        Mirrors ``skimage.transform.radon(circle=True)``: output pixel (x, y) of the image rotated
        about centre c samples the input at R(x, y) bilinearly; bin j sums output column j."""
        n, c = self.size, self.size // 2
        yy, xx = np.mgrid[:n, :n]
        x, y = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
        rows, cols, vals = [], [], []
        for a, angle in enumerate(np.deg2rad(self.angles_deg)):
            cos_a, sin_a = np.cos(angle), np.sin(angle)
            x_in = cos_a * x + sin_a * y - c * (cos_a + sin_a - 1)
            y_in = -sin_a * x + cos_a * y - c * (cos_a - sin_a - 1)
            x0, y0 = np.floor(x_in).astype(int), np.floor(y_in).astype(int)
            fx, fy = x_in - x0, y_in - y0
            for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                                   (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
                xs, ys = x0 + dx, y0 + dy
                keep = (xs >= 0) & (xs < n) & (ys >= 0) & (ys < n) & (weight > 1e-12)
                rows.append(a * n + xx.ravel()[keep])
                cols.append(ys[keep] * n + xs[keep])
                vals.append(weight[keep])
        shape = (self.angles_deg.size * n, n * n)
        matrix = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)
        # Pixels outside the reconstruction circle are zero in the input: drop their columns.
        return (matrix @ sparse.diags(_reconstruction_circle(n).ravel().astype(np.float64))).tocsr().astype(np.float32)

    def projection_variance(self, image: np.ndarray) -> np.ndarray:
        """Variance of the projection at each angle (the sinogram's column variances)."""
        positive = np.maximum(np.asarray(image, dtype=np.float32), 0.0)
        flat = cv2.resize(positive, (self.size, self.size), interpolation=cv2.INTER_AREA).ravel()
        return (self._projector @ flat).reshape(self.angles_deg.size, self.size).var(axis=1)

    def __call__(self, image: np.ndarray) -> float:
        """theta* in degrees, [0, 180)."""
        return float(np.mod(self.angles_deg[np.argmax(self.projection_variance(image))], 180.0))


def axial_difference_deg(theta_now: float, theta_prev: float) -> float:
    """Change between two axial angles, folded to [-90, 90): the smallest rotation between lines."""
    return float(np.mod(theta_now - theta_prev + 90.0, 180.0) - 90.0)
