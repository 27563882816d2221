"""HHA encoding of a depth image (Gupta et al., ECCV 2014): horizontal disparity, height above
the lowest point, and the angle of the surface normal with gravity, as three 8-bit channels."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from graspsel._optional import require

# The scaling of the published NYUDv2 HHA images, so that models trained on them see the same
# numbers: disparity channel = DISPARITY_SCALE / depth in metres (depth clamped to >= 1 m first);
# height channel = centimetres above the lowest point; angle channel = degrees + ANGLE_OFFSET.
DISPARITY_SCALE = 310.0
MIN_DEPTH_M = 1.0
HEIGHT_SCALE = 100.0
ANGLE_OFFSET = 38.0

# Window half-widths (pixels) of the local plane fits: a 7x7 window for the per-pixel normals
# of the angle channel, a wider 21x21 one for the smoother normals the gravity estimate uses.
NORMAL_RADIUS = 3
GRAVITY_RADIUS = 10
# The gravity estimate's schedule: (angle threshold in degrees, iterations), coarse then fine.
GRAVITY_SCHEDULE = ((45.0, 5), (15.0, 5))
# Fewest valid depth pixels in a window for its plane fit to count.
MIN_POINTS = 6


def intrinsics(K: Any) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) from a 3x3 matrix, a 4-sequence, a mapping or a :class:`graspsel.Camera`.

    Args:
        K: the intrinsics, in pixels, with (0, 0) the centre of the top-left pixel.
    """
    if all(hasattr(K, a) for a in ("fx", "fy", "cx", "cy")):
        values = [K.fx, K.fy, K.cx, K.cy]
    elif isinstance(K, dict):
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in K]
        if missing:
            raise ValueError(f"K: lacks {', '.join(missing)}")
        values = [K["fx"], K["fy"], K["cx"], K["cy"]]
    else:
        arr = np.asarray(K, dtype=np.float64)
        if arr.shape == (3, 3):
            values = [arr[0, 0], arr[1, 1], arr[0, 2], arr[1, 2]]
        elif arr.shape == (4,):
            values = list(arr)
        else:
            raise ValueError(f"K: expected a 3x3 matrix or (fx, fy, cx, cy), got shape {arr.shape}")
    fx, fy, cx, cy = (float(v) for v in values)
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise ValueError(f"K: focal lengths must be positive and finite, got fx={fx}, fy={fy}")
    return fx, fy, cx, cy


def _check_depth(depth_m: Any) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ValueError(f"depth_m: expected a 2-D image, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise TypeError(f"depth_m: expected float depth in metres, got dtype {depth.dtype}; "
                        "multiply integer depth by its depth_scale first")
    depth = depth.astype(np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    return np.where(valid, depth, 0.0), valid


def point_cloud(depth_m: Any, K: Any) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (H, W, 3) in metres (x right, y down, z forward) and the validity
    mask; holes (0 or NaN depth) are (0, 0, 0) and False.

    Args:
        depth_m: depth in metres along the optical axis.
        K: intrinsics (see :func:`intrinsics`).
    """
    depth, valid = _check_depth(depth_m)
    fx, fy, cx, cy = intrinsics(K)
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float64) - cx) / fx
    v = (np.arange(h, dtype=np.float64) - cy) / fy
    points = np.empty((h, w, 3))
    points[..., 0] = u[None, :] * depth
    points[..., 1] = v[:, None] * depth
    points[..., 2] = depth
    return points, valid


def _solve_symmetric(a00: np.ndarray, a11: np.ndarray, a22: np.ndarray, a01: np.ndarray,
                     a02: np.ndarray, a12: np.ndarray, b: Sequence[np.ndarray]) -> np.ndarray:
    """Unit-length solutions (..., 3) of the symmetric 3x3 systems A n = b, up to sign, as
    adj(A) b normalised (the determinant only scales n), component by component: about twice
    as fast as a batched ``numpy.linalg.solve`` (benchmarks/bench_hha.py). NaN where the
    system is singular."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    n = np.stack([c00 * b[0] + c01 * b[1] + c02 * b[2],
                  c01 * b[0] + c11 * b[1] + c12 * b[2],
                  c02 * b[0] + c12 * b[1] + c22 * b[2]], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.sqrt(np.einsum("...i,...i->...", n, n))[..., None]
    return n


def _window_normals(points: np.ndarray, valid: np.ndarray, radius: int) -> np.ndarray:
    """Normals of the planes n . p = 1 fitted by least squares to the valid points of each
    (2r+1)^2 window (the fit of Gupta et al.; it matched the published HHA images better than
    a principal-axis fit: angle correlation 0.993 against 0.987), oriented towards the camera;
    NaN where a window holds fewer than MIN_POINTS valid points or the fit is singular."""
    cv2 = require("cv2")
    k = (2 * radius + 1, 2 * radius + 1)

    def box(a: np.ndarray) -> np.ndarray:
        # Sums over the window, counting nothing from outside the image.
        return cv2.boxFilter(a, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

    w = valid.astype(np.float64)
    # Holes are (0, 0, 0), so they add nothing to the sums.
    p = [points[..., i] * w for i in range(3)]
    count = box(w)
    sums = [box(x) for x in p]
    prod = {(i, j): box(p[i] * p[j]) for i in range(3) for j in range(i, 3)}
    normals = _solve_symmetric(prod[0, 0], prod[1, 1], prod[2, 2], prod[0, 1], prod[0, 2],
                               prod[1, 2], sums)
    # Towards the camera: the normal and the window's summed points (its centroid's viewing
    # ray) point apart.
    facing = sum(normals[..., i] * sums[i] for i in range(3))
    normals *= np.where(facing > 0, -1.0, 1.0)[..., None]
    normals[count < MIN_POINTS] = np.nan
    return normals


def surface_normals(depth_m: Any, K: Any, radius: int = NORMAL_RADIUS) -> np.ndarray:
    """Unit surface normals (H, W, 3) in the camera frame, oriented towards the camera, from a
    plane fit to the valid points of the (2*radius+1)^2 window around each pixel; NaN where
    the window has too few valid points.

    Args:
        depth_m: depth in metres, 0 or NaN = hole.
        K: intrinsics (see :func:`intrinsics`).
        radius: the window's half-width in pixels, >= 1.
    """
    if int(radius) < 1:
        raise ValueError(f"radius: must be >= 1, got {radius}")
    points, valid = point_cloud(depth_m, K)
    return _window_normals(points, valid, int(radius))


def _gravity_from_normals(normals: np.ndarray) -> np.ndarray:
    nn = normals.reshape(-1, 3)
    nn = nn[np.isfinite(nn).all(axis=1)]
    down = np.array([0.0, 1.0, 0.0])  # start: the camera's y axis (image rows point down)
    if len(nn) == 0:
        return down
    for thresh, iters in GRAVITY_SCHEDULE:
        cos_t, sin_t = np.cos(np.radians(thresh)), np.sin(np.radians(thresh))
        for _ in range(iters):
            s = np.abs(nn @ down)
            parallel = nn[s > cos_t]  # floors, ceilings, table tops: along gravity
            perpendicular = nn[s < sin_t]  # walls: across gravity
            if len(parallel) == 0 and len(perpendicular) == 0:
                break
            # The direction most nearly perpendicular to the walls' normals and along the
            # floors' normals: the eigenvector of the smallest eigenvalue of this matrix.
            a = perpendicular.T @ perpendicular - parallel.T @ parallel
            _, vecs = np.linalg.eigh(a)
            new = vecs[:, 0]
            down = new * (1.0 if new @ down >= 0 else -1.0)
    return down / np.linalg.norm(down)


def _gravity(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    # The wide-window normals only feed 3x3 sums: fitting them on every second row and column
    # with half the window radius covers the same neighbourhoods at a quarter of the work.
    sub = (slice(None, None, 2), slice(None, None, 2))
    return _gravity_from_normals(_window_normals(points[sub], valid[sub], GRAVITY_RADIUS // 2))


def gravity_direction(depth_m: Any, K: Any) -> np.ndarray:
    """The direction of gravity (pointing down) in the camera frame, a unit 3-vector, estimated
    as Gupta et al. 2014 do: start from the camera's y axis; take the normals within 45 degrees
    of it as horizontal surfaces and those within 45 degrees of perpendicular as vertical ones;
    re-estimate the direction that best aligns with the first and is orthogonal to the second;
    iterate, then repeat with 15 degrees.

    Args:
        depth_m: depth in metres, 0 or NaN = hole.
        K: intrinsics (see :func:`intrinsics`).
    """
    points, valid = point_cloud(depth_m, K)
    return _gravity(points, valid)


def hha(depth_m: Any, K: Any, *, gravity: Any = None) -> np.ndarray:
    """The HHA image (H, W, 3) uint8 of a depth image, channels in this order:

    0. horizontal disparity: ``310 / max(depth_m, 1)``, saturating at 255;
    1. height above the lowest valid point of the frame, in centimetres (saturates at 2.55 m);
    2. the angle between the surface normal and the up direction, in degrees, plus 38
       (38 = facing up like a floor, 128 = vertical like a wall, 218 = facing down).

    This is the scaling of the HHA images published for NYUDv2. Holes (0 or NaN depth) are 0 in
    all three channels; pixels whose normal window holds too few valid points have angle 0.

    Args:
        depth_m: depth in metres along the optical axis, (H, W) float.
        K: intrinsics of the depth image (3x3, (fx, fy, cx, cy), a mapping or a Camera).
        gravity: the down direction in the camera frame if known (e.g. from the robot's
            kinematics); estimated from the depth when None.
    """
    points, valid = point_cloud(depth_m, K)
    depth = points[..., 2]
    if gravity is None:
        down = _gravity(points, valid)
    else:
        down = np.asarray(gravity, dtype=np.float64).reshape(-1)
        if down.shape != (3,) or not np.isfinite(down).all() or np.linalg.norm(down) == 0:
            raise ValueError(f"gravity: expected a finite non-zero 3-vector, got {gravity!r}")
        down = down / np.linalg.norm(down)
    normals = _window_normals(points, valid, NORMAL_RADIUS)

    out = np.zeros((*depth.shape, 3), dtype=np.float64)
    out[..., 0] = DISPARITY_SCALE / np.maximum(depth, MIN_DEPTH_M)
    height = -(points @ down)
    if valid.any():
        height -= height[valid].min()
    out[..., 1] = HEIGHT_SCALE * height
    cos_up = np.clip(-(normals @ down), -1.0, 1.0)
    with np.errstate(invalid="ignore"):
        angle = np.degrees(np.arccos(cos_up)) + ANGLE_OFFSET
    out[..., 2] = np.where(np.isfinite(angle), angle, 0.0)
    out[~valid] = 0.0
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
