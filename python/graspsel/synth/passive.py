"""A Stereolabs ZED 2-like passive-stereo depth model, computed in the left camera (which is the
colour camera): disparity noise growing with z², the invalid band on the left of the frame
and stereo occlusion, lost matches where the image has no texture or no light, and foreground
depth bleeding over the background at depth edges (the matching window straddles the edge).

Passive stereo is the one depth principle the shipped model never trained on (`mixed` draws
structured light, active stereo and time of flight), so `benchmarks/finetune_curve.py` uses
this preset as its held-out domain. Its holes follow the *image*, not the surface's infrared
return: a plain garment loses depth where a printed one keeps it.

Sources (docs/synth.md, "Sensor presets"): Stereolabs, ZED 2 datasheet (120 mm baseline; depth
range 0.3-20 m; 110° horizontal FOV at most; depth accuracy < 1 % up to 3 m) and the factory
calibration files of ZED 2 / 2i units (2.1 mm lens) quoted in public repositories: HD720 left
camera fx 525-533 px. The matching window, the texture threshold, the bleeding and the
disparity noise's spread are estimates, not measurements (docs/synth.md says which)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspsel.synth.kinect import millimetres, occluded
from graspsel.synth.stereo import disparity_depth, independent_losses, logistic_loss

BASELINE = 0.120


@dataclass(frozen=True)
class PassiveParams:
    """Parameters of the passive-stereo model.

    Attributes:
        baseline: left-right camera distance, metres.
        subpixel: RMS disparity error on textured surfaces, pixels of the colour frame.
        window: half width of the matching window, pixels of the colour frame.
        texture_level: local contrast (standard deviation over mean of the image's linear
            luminance, over the window) at which half the matches are lost.
        texture_softness: width of that transition, in natural-log units of the contrast.
        dark_level: linear luminance at which half the matches are lost (sensor noise
            swamps the texture).
        bleed: probability that a background pixel within ``window`` of a nearer surface
            takes that surface's depth.
        edge_jump: relative depth jump that counts as an edge.
        min_range: closest depth, metres.
        max_range: farthest depth, metres.
    """

    baseline: float = BASELINE
    subpixel: float = 0.15
    window: int = 4
    texture_level: float = 0.012
    texture_softness: float = 0.4
    dark_level: float = 0.01
    bleed: float = 0.6
    edge_jump: float = 0.03
    min_range: float = 0.3
    max_range: float = 20.0


def sample_passive_params(rng: np.random.Generator) -> PassiveParams:
    """Draw a ZED 2 unit and its conditions (ranges: docs/synth.md)."""
    return PassiveParams(
        subpixel=float(rng.uniform(0.1, 0.25)),
        window=int(rng.integers(3, 6)),
        texture_level=float(rng.uniform(0.008, 0.02)),
        dark_level=float(rng.uniform(0.005, 0.02)),
        bleed=float(rng.uniform(0.4, 0.8)),
    )


def rms_error(z: np.ndarray | float, fx: float, params: PassiveParams) -> np.ndarray:
    """Depth RMS error (metres) at depth z: z² x subpixel / (fx x baseline)."""
    return np.asarray(z) ** 2 * params.subpixel / (fx * params.baseline)


def local_contrast(luminance: np.ndarray, radius: int) -> np.ndarray:
    """Standard deviation over mean of ``luminance`` in a (2 radius + 1)² box, float32: what a
    block matcher has to match on."""
    import cv2

    lum = np.asarray(luminance, dtype=np.float32)
    k = (2 * radius + 1, 2 * radius + 1)
    mean = cv2.blur(lum, k, borderType=cv2.BORDER_REFLECT)
    sq = cv2.blur(lum * lum, k, borderType=cv2.BORDER_REFLECT)
    std = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    return std / np.maximum(mean, np.float32(1e-4))


def invalid_band(depth: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """Pixels whose point falls left of the right camera's frame: a point at column u and
    depth z appears there at u - fx B / z, which is negative in the leftmost fx B / z columns
    (the two cameras have the same intrinsics after rectification)."""
    col = np.arange(depth.shape[1], dtype=np.float32)[None, :]
    return col < fx * baseline / depth


def simulate(
    depth_clean: np.ndarray,
    luminance: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    params: PassiveParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Turn clean depth into what a ZED 2 reports in its left (colour) camera.

    Args:
        depth_clean: (H, W) optical-axis depth, metres (finite where a surface is).
        luminance: (H, W) the linear luminance of the rendered image (the surfaces' albedo
            times their shading): what the two cameras match on.
        intrinsics: the colour camera's fx, fy, cx, cy.
        params: the model.
        rng: the noise stream.

    Returns:
        uint16 millimetres (0 = no depth) and the boolean masks of each cause of loss.
    """
    import cv2

    fx = intrinsics[0]
    h, w = depth_clean.shape
    depth_clean = np.asarray(depth_clean, dtype=np.float32)
    valid = np.isfinite(depth_clean) & (depth_clean > 0)
    zz = np.where(valid, depth_clean, np.float32(1e3))

    band = invalid_band(zz, fx, params.baseline)
    hidden = occluded(zz, fx * params.baseline)
    contrast = local_contrast(luminance, params.window)
    p_flat = logistic_loss(np.clip(contrast, 1e-6, None), params.texture_level,
                           params.texture_softness)
    mean_lum = cv2.blur(np.asarray(luminance, dtype=np.float32),
                        (2 * params.window + 1,) * 2, borderType=cv2.BORDER_REFLECT)
    p_dark = logistic_loss(np.clip(mean_lum, 1e-6, None), params.dark_level, 0.35)
    flat, dark = independent_losses([p_flat, p_dark], rng)

    # Bleeding: the window's nearest surface wins the match on the far side of an edge.
    k = np.ones((2 * params.window + 1, 2 * params.window + 1), np.uint8)
    nearest = cv2.erode(zz, k, borderType=cv2.BORDER_REPLICATE)
    behind = zz - nearest > params.edge_jump * zz
    bled = behind & (rng.random((h, w), dtype=np.float32) < params.bleed)
    z_seen = np.where(bled, nearest, zz)

    measured = disparity_depth(z_seen, fx * params.baseline, params.subpixel,
                               max(1.0, 2.0 * params.window), rng)
    out_of_range = (z_seen < params.min_range) | (z_seen > params.max_range)
    missing = ~valid | band | hidden | flat | dark | out_of_range
    mm = millimetres(measured, missing)
    causes = {
        "band": band & valid,
        "occlusion": hidden & valid,
        "texture": flat & valid,
        "dark": dark & valid,
        "range": out_of_range & valid,
        "bleed": bled & valid & ~missing,
    }
    return mm, causes
