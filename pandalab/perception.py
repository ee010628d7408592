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

from pandalab._checks import as_count, as_positive, as_vector, check_finite_result
from pandalab.kinematics import check_pose
from pandalab.sim import CameraImage


@dataclass(frozen=True)
class Detection:
    """A detected object in one image.

    ``(u, v)`` is the centroid of the object's pixels in continuous image
    coordinates (pixel ``(row v, column u)`` has its centre at ``(u + 0.5, v + 0.5)``),
    ``depth`` the median metric depth over them.
    """

    #: Column of the centroid [px].
    u: float
    #: Row of the centroid [px].
    v: float
    #: Median depth over the object's pixels [m].
    depth: float
    #: Number of the object's pixels.
    n_pixels: int
    #: The pixels taken as the object, a bool array of shape (H, W).
    mask: np.ndarray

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
    colour = np.asarray(colour, dtype=float)
    if colour.shape not in ((3,), (4,)):
        raise ValueError(f"colour must have shape (3,) or (4,), got {colour.shape}")
    colour = as_vector(colour[:3], "colour", 3)
    if np.any((colour < 0) | (colour > 1)) or colour.sum() == 0:
        raise ValueError(f"colour must be RGB(A) in [0, 1] and not black, got {colour}")
    rgb = _as_image(rgb, "rgb", 3)
    tolerance = as_positive(tolerance, "tolerance", 2.0)
    min_brightness = as_positive(min_brightness, "min_brightness", 255.0, allow_zero=True)
    target = chromaticity(colour)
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
    if not isinstance(image, CameraImage):
        raise ValueError(f"image must be a CameraImage, got {type(image).__name__}")
    min_pixels = as_count(min_pixels, "min_pixels", 1)
    if nearest_face is not None:
        nearest_face = as_positive(nearest_face, "nearest_face", 10.0)
    mask = colour_mask(image.rgb, colour, tolerance)
    if np.shape(image.depth) != mask.shape:
        raise ValueError(f"image.depth must have shape {mask.shape} (that of image.rgb), "
                         f"got {np.shape(image.depth)}")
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
    if not (np.isfinite(depth) and depth > 0):    # a blob on invalid depth pixels
        return None
    return Detection(float(cols.mean() + 0.5), float(rows.mean() + 0.5), depth, int(blob.sum()),
                     blob)


def _as_image(x, name: str, channels: int | None) -> np.ndarray:
    """An (H, W) or (H, W, channels) finite image with H, W >= 1, or ValueError."""
    arr = np.asarray(x, dtype=float)
    shape = "(H, W)" if channels is None else f"(H, W, {channels})"
    ndim = 2 if channels is None else 3
    if arr.ndim != ndim or 0 in arr.shape or (channels is not None and arr.shape[2] != channels):
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has entries that are not finite")
    return arr


def _as_intrinsics(K) -> np.ndarray:
    """A pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, or ValueError."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    if not np.isfinite(K).all():
        raise ValueError(f"K has entries that are not finite: {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0) or np.any(K[2] != (0.0, 0.0, 1.0)):
        raise ValueError(f"K must have fx = K[0, 0] > 0, fy = K[1, 1] > 0 and the last row "
                         f"[0, 0, 1], got {K.tolist()}")
    return K


def _camera_point(p_world, K, T_world_camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated K and camera pose, and the point in the camera frame (in front of it)."""
    p = as_vector(p_world, "p_world", 3)
    K = _as_intrinsics(K)
    T = check_pose(T_world_camera, "T_world_camera")
    p_cam = T[:3, :3].T @ (p - T[:3, 3])
    # z > 0, and not so small that u = fx x / z overflows.
    if not p_cam[2] > 1e-9 * max(1.0, abs(p_cam[0]), abs(p_cam[1])):
        raise ValueError(f"p_world is behind the camera (depth {p_cam[2]:.3g} m)")
    return K, T, p_cam


def project(p_world, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """The measurement ``(u, v, depth)`` a world point would give, shape (3,).

    Raises ValueError for a point behind the camera, and for a ``K`` or
    ``T_world_camera`` that is not an intrinsics matrix or a rigid pose.
    """
    K, _, (x, y, z) = _camera_point(p_world, K, T_world_camera)
    # x / z first: f x overflows for a point at 1e306 m whose ray is perfectly finite.
    z_meas = np.array([K[0, 0] * (x / z) + K[0, 2], K[1, 1] * (y / z) + K[1, 2], z])
    return check_finite_result(z_meas, "the projection", "p_world")


def project_jacobian(p_world, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    r"""Jacobian of :func:`project` with respect to the world point, shape (3, 3).

    .. math:: \frac{\partial h}{\partial p_W} =
              \begin{bmatrix} f_x/z & 0 & -f_x x/z^2 \\ 0 & f_y/z & -f_y y/z^2 \\
              0 & 0 & 1 \end{bmatrix} R_{WC}^\top
    """
    K, T, (x, y, z) = _camera_point(p_world, K, T_world_camera)
    R = T[:3, :3]
    fx, fy = K[0, 0], K[1, 1]
    d_cam = np.array([[fx / z, 0.0, -fx * (x / z) / z],
                      [0.0, fy / z, -fy * (y / z) / z],
                      [0.0, 0.0, 1.0]])
    return check_finite_result(d_cam @ R.T, "the projection's Jacobian", "p_world")


def back_project(u: float, v: float, depth: float, K: np.ndarray,
                 T_world_camera: np.ndarray) -> np.ndarray:
    """World point seen at pixel ``(u, v)`` with metric ``depth``, shape (3,)."""
    u, v = as_vector([u, v], "(u, v)", 2)
    depth = as_positive(depth, "depth", 1e3)
    K = _as_intrinsics(K)
    T_world_camera = check_pose(T_world_camera, "T_world_camera")
    p_cam = np.array([depth * (u - K[0, 2]) / K[0, 0], depth * (v - K[1, 2]) / K[1, 1], depth])
    return T_world_camera[:3, :3] @ p_cam + T_world_camera[:3, 3]
