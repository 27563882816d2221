"""A built-in collar scene (mask, depth, camera) drawn with numpy, for demos and tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspsel._core import Camera, default_T_base_camera

OUTER, INNER, CLOTH = 1, 2, 3


@dataclass(frozen=True)
class ExampleScene:
    """A labelled collar seen by a Kinect-like camera 0.8 m away."""

    mask: np.ndarray  # (H, W) uint8, classes of docs/method.md §1
    depth: np.ndarray  # (H, W) uint16 millimetres, 0 = missing
    camera: Camera
    T_base_camera: np.ndarray


def collar_example(
    size: tuple[int, int] = (480, 640), *, seed: int = 0, tilt_deg: float = 12.0
) -> ExampleScene:
    """A shirt front hanging 0.8 m from the camera with a U-shaped collar.

    The collar is an elliptic ring open at the bottom: an inner band (the part folded over)
    inside an outer band, drawn over the cloth and tilted, as a garment hung from an
    off-centre point is. Depth bulges towards the camera in the middle and has Kinect-like
    holes along the garment's silhouette.

    Args:
        size: (height, width) in pixels.
        seed: seeds the depth noise and the holes.
        tilt_deg: rotation of the collar in the image, degrees.
    """
    h, w = size
    if h < 16 or w < 16:
        raise ValueError(f"size: must be at least 16x16, got {size}")
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    cu, cv = w / 2.0, h * 0.32
    scale = min(h, w)
    mask = np.zeros((h, w), np.uint8)
    # Shirt body: a trapezoid widening downwards from the shoulders.
    top, half_top, half_bottom = h * 0.08, 0.30 * w, 0.36 * w
    t = np.clip((v - top) / (h - top), 0.0, 1.0)
    mask[(v >= top) & (np.abs(u - cu) <= half_top + (half_bottom - half_top) * t)] = CLOTH
    # Collar ring: elliptic distance from the neck opening, open below the centre line.
    rx, ry = 0.16 * scale, 0.11 * scale
    a = np.deg2rad(tilt_deg)
    du, dv = u - cu, v - cv
    ru, rv = np.cos(a) * du + np.sin(a) * dv, -np.sin(a) * du + np.cos(a) * dv
    e = np.hypot(ru / rx, rv / ry)
    ring = (e - 1.0) * ry
    band_inner, band_outer = 0.045 * scale, 0.03 * scale
    upper = rv <= 0.6 * ry
    mask[upper & (ring >= 0) & (ring < band_inner)] = INNER
    mask[upper & (ring >= band_inner) & (ring < band_inner + band_outer)] = OUTER
    mask[upper & (ring < 0)] = 0  # the neck opening shows the background
    # Depth: background wall at 1.6 m, garment at ~0.8 m bulging 3 cm towards the camera.
    depth_m = np.full((h, w), 1.6)
    garment = mask > 0
    bulge = 0.03 * np.exp(-(((u - cu) / (0.3 * w)) ** 2 + ((v - h * 0.5) / (0.5 * h)) ** 2))
    depth_m[garment] = 0.8 - bulge[garment]
    depth_m += rng.normal(0.0, 0.0015, size=(h, w)) * depth_m**2
    depth_mm = np.round(depth_m * 1000.0).astype(np.uint16)
    # Holes where depth jumps (the sensor's projector shadow) and a few random dropouts.
    edge = np.zeros((h, w), bool)
    edge[:, 1:] |= garment[:, 1:] != garment[:, :-1]
    edge[1:, :] |= garment[1:, :] != garment[:-1, :]
    holes = (edge & (rng.random((h, w)) < 0.7)) | (rng.random((h, w)) < 0.01)
    depth_mm[holes] = 0
    fx = 0.81 * scale * 1.3  # ~520 px at 480 rows, like a Kinect v1
    camera = Camera(fx=fx, fy=fx, cx=(w - 1) / 2.0, cy=(h - 1) / 2.0)
    return ExampleScene(mask, depth_mm, camera, default_T_base_camera())
