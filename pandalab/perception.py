r"""Finding the object in the eye-in-hand camera's RGB-D images.

The detector works on the rendered colour and depth, as on a real camera; the
simulator's segmentation mask is ground truth for tests and plots only.

Pinhole model (OpenCV convention, :class:`pandalab.sim.CameraImage`): a point
:math:`p_C = (x, y, z)` in the camera's optical frame lands on the pixel

.. math:: u = f_x \frac{x}{z} + c_x, \qquad v = f_y \frac{y}{z} + c_y,

and back-projection inverts it with the measured depth :math:`z`:

.. math:: p_W = T_{WC} \begin{bmatrix} z (u - c_x)/f_x \\ z (v - c_y)/f_y \\ z \\ 1 \end{bmatrix}.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pandalab._checks import as_vector
from pandalab.sim import CameraImage


@dataclass(frozen=True)
class Detection:
    """A detected object in one image.

    ``(u, v)`` is the centroid of the object's pixels in continuous image
    coordinates (pixel ``(row v, column u)`` has its centre at ``(u + 0.5, v + 0.5)``),
    ``depth`` the median metric depth over them.
    """

    u: float              # [px]
    v: float              # [px]
    depth: float          # [m]
    n_pixels: int
    mask: np.ndarray      # (H, W) bool: the pixels taken as the object

    @property
    def z(self) -> np.ndarray:
        """The measurement ``(u, v, depth)``, shape (3,)."""
        return np.array([self.u, self.v, self.depth])


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    """Colour with the brightness divided out, ``rgb / (r + g + b)``, shape (..., 3).

    Shading by the renderer's light scales all three channels alike, so a
    surface keeps its chromaticity whichever way it faces.
    """
    rgb = np.asarray(rgb, dtype=float)
    total = rgb.sum(axis=-1, keepdims=True)
    return rgb / np.maximum(total, 1e-9)


def colour_mask(rgb: np.ndarray, colour, tolerance: float = 0.08,
                min_brightness: float = 30.0) -> np.ndarray:
    """Pixels whose chromaticity is within ``tolerance`` of ``colour``'s, shape (H, W).

    Parameters
    ----------
    rgb : ndarray, shape (H, W, 3)
        Colour image, 0-255.
    colour : array_like, shape (3,) or (4,)
        The object's colour, RGB(A) in [0, 1].
    tolerance : float
        Largest Euclidean distance in chromaticity.
    min_brightness : float
        Darker pixels (mean of the channels, 0-255) carry no colour and are skipped.
    """
    target = chromaticity(as_vector(np.asarray(colour, dtype=float)[:3], "colour", 3))
    distance = np.linalg.norm(chromaticity(rgb) - target, axis=-1)
    return (distance < tolerance) & (np.asarray(rgb, dtype=float).mean(axis=-1) > min_brightness)


def detect(image: CameraImage, colour, *, tolerance: float = 0.08,
           min_pixels: int = 6, nearest_face: float | None = None) -> Detection | None:
    """Find the largest blob of ``colour`` in an RGB-D image.

    Returns None when no blob of at least ``min_pixels`` pixels is seen: no
    detection is not a measurement, and the filters must skip their update.
    A partly occluded object is still detected from its visible pixels.

    ``nearest_face`` [m] keeps only the blob's pixels within that depth of its
    nearest ones (their 10th percentile), which seen from above is the top
    face: the sides a camera off the object's axis also sees would pull the
    centroid towards them (1.7-3.6 mm for the 4 cm box of the perception chapter).
    """
    if min_pixels < 1:
        raise ValueError(f"min_pixels = {min_pixels} must be >= 1")
    if nearest_face is not None and not (np.isfinite(nearest_face) and nearest_face > 0):
        raise ValueError(f"nearest_face = {nearest_face} must be a positive depth [m]")
    mask = colour_mask(image.rgb, colour, tolerance)
    labels, n = ndimage.label(mask)
    if n == 0:
        return None
    sizes = ndimage.sum_labels(mask, labels, index=np.arange(1, n + 1))
    best = int(np.argmax(sizes)) + 1
    if sizes[best - 1] < min_pixels:
        return None
    blob = labels == best
    if nearest_face is not None:
        depths = np.where(blob, image.depth, np.inf)
        blob &= depths <= np.percentile(image.depth[blob], 10) + nearest_face
    rows, cols = np.nonzero(blob)
    depth = float(np.median(image.depth[rows, cols]))
    return Detection(float(cols.mean() + 0.5), float(rows.mean() + 0.5), depth, int(blob.sum()),
                     blob)


def project(p_world, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """The measurement ``(u, v, depth)`` a world point would give, shape (3,)."""
    p = as_vector(p_world, "p_world", 3)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    x, y, z = R.T @ (p - t)
    if z <= 0:
        raise ValueError(f"p_world is behind the camera (depth {z:.3f} m)")
    return np.array([K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2], z])


def project_jacobian(p_world, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    r"""Jacobian of :func:`project` with respect to the world point, shape (3, 3).

    .. math:: \frac{\partial h}{\partial p_W} =
              \begin{bmatrix} f_x/z & 0 & -f_x x/z^2 \\ 0 & f_y/z & -f_y y/z^2 \\
              0 & 0 & 1 \end{bmatrix} R_{WC}^\top
    """
    p = as_vector(p_world, "p_world", 3)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    x, y, z = R.T @ (p - t)
    fx, fy = K[0, 0], K[1, 1]
    d_cam = np.array([[fx / z, 0.0, -fx * x / z**2],
                      [0.0, fy / z, -fy * y / z**2],
                      [0.0, 0.0, 1.0]])
    return d_cam @ R.T


def back_project(u: float, v: float, depth: float, K: np.ndarray,
                 T_world_camera: np.ndarray) -> np.ndarray:
    """World point seen at pixel ``(u, v)`` with metric ``depth``, shape (3,)."""
    if not np.isfinite(depth) or depth <= 0:
        raise ValueError(f"depth = {depth} must be a positive number of metres")
    p_cam = np.array([depth * (u - K[0, 2]) / K[0, 0], depth * (v - K[1, 2]) / K[1, 1], depth])
    return T_world_camera[:3, :3] @ p_cam + T_world_camera[:3, 3]
