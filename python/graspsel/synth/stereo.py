"""An Intel RealSense D435-like active-stereo depth model, registered to the colour camera:
disparity noise (depth RMS error growing with z²), the left imager's invalid band and
stereo occlusion, lost matches at depth edges, and holes on dark and glossy cloth.

Sources (docs/synth.md, "Sensor presets"): Intel RealSense D400 Series datasheet (50 mm
baseline, depth FOV 87° ± 3°, the invalid depth band on the left of the left imager's frame,
Z-error ∝ z²) and Grunnet-Jepsen, Sweetser and Woodfill, "Tuning depth cameras for best
performance" (Intel white paper, rev. 2.0: depth RMS error = z² x subpixel / (focal x
baseline) with a subpixel RMS of about 0.08 px on textured surfaces; the D435's best depth
resolution is 848x480). Figures marked there as estimates (dark and glossy cloth, edge losses,
the noise's correlation length) are not measured ones."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspsel.synth.kinect import _dilate, depth_edges, millimetres, occluded
from graspsel.synth.render import value_noise

# D435 stereo baseline (datasheet) and the width of the depth mode the model assumes: 848x480,
# the white paper's best-resolution mode, whatever the colour mode.
BASELINE = 0.050
DEPTH_WIDTH = 848
# Depth horizontal FOV: 87° ± 3° (datasheet); the focal length in 848-wide depth pixels follows.
DEPTH_HFOV_DEG = (84.0, 90.0)


def depth_focal(hfov_deg: float, width: int = DEPTH_WIDTH) -> float:
    """Focal length, in pixels of a ``width``-wide depth frame, of a ``hfov_deg`` lens."""
    return 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2.0)


@dataclass(frozen=True)
class StereoParams:
    """Parameters of the active-stereo model.

    Attributes:
        baseline: left-right imager distance, metres.
        depth_hfov: the imagers' horizontal FOV, degrees.
        left_offset: the left imager's position along the colour camera's optical x, metres
            (depth is computed in its frame and registered to the colour camera).
        subpixel: RMS disparity error, depth pixels.
        correlation: correlation length of that error, depth pixels (matching window).
        edge_radius: half width of the band of lost matches at depth edges, depth pixels.
        edge_loss: probability that a pixel of that band is lost.
        edge_jump: relative depth jump that counts as an edge.
        dark_level: IR return (albedo x cos(incidence) / z², z in metres) at which half the
            pixels are lost: the projected dots drown on dark cloth.
        dark_softness: width of that transition, in natural-log units of the return.
        gloss: probability of a hole where the surface mirrors the projector into the imager.
        gloss_angle: angular radius of that mirror zone, degrees.
        dropout: fraction of pixels lost in small blobs.
        min_range: closest depth, metres.
        max_range: farthest depth, metres.
    """

    baseline: float = BASELINE
    depth_hfov: float = 87.0
    left_offset: float = 0.015
    subpixel: float = 0.08
    correlation: float = 3.0
    edge_radius: float = 1.5
    edge_loss: float = 0.6
    edge_jump: float = 0.03
    dark_level: float = 0.02
    dark_softness: float = 0.35
    gloss: float = 0.0
    gloss_angle: float = 6.0
    dropout: float = 0.01
    min_range: float = 0.2
    max_range: float = 10.0

    @property
    def focal(self) -> float:
        """The imagers' focal length in 848-wide depth pixels."""
        return depth_focal(self.depth_hfov)


def sample_stereo_params(rng: np.random.Generator) -> StereoParams:
    """Draw a D435 unit and its conditions (ranges: docs/synth.md)."""
    glossy = rng.random() < 0.3
    return StereoParams(
        depth_hfov=float(rng.uniform(*DEPTH_HFOV_DEG)),
        subpixel=float(rng.uniform(0.05, 0.12)),
        correlation=float(rng.uniform(2.0, 4.0)),
        edge_radius=float(rng.uniform(1.0, 2.5)),
        edge_loss=float(rng.uniform(0.4, 0.8)),
        dark_level=float(rng.uniform(0.005, 0.02)),
        gloss=float(rng.uniform(0.3, 0.8)) if glossy else 0.0,
        dropout=float(rng.uniform(0.005, 0.03)),
    )


def rms_error(z: np.ndarray | float, params: StereoParams) -> np.ndarray:
    """The white paper's depth RMS error (metres) at depth z: z² x subpixel / (focal x B)."""
    return np.asarray(z) ** 2 * params.subpixel / (params.focal * params.baseline)


def invalid_band(depth: np.ndarray, intrinsics: tuple[float, float, float, float],
                 params: StereoParams) -> np.ndarray:
    """Pixels whose point lies outside the right imager's field of view (the datasheet's left
    invalid band), in the colour camera's frame.

    Where the colour frame is the left imager's own (``left_offset`` 0, the same FOV) the band
    is the ``focal x baseline / z`` leftmost columns. With the D435's wider depth FOV it lies
    outside the colour frame beyond a few decimetres.
    """
    fx, _, cx, _ = intrinsics
    w = depth.shape[1]
    t = np.tan(np.deg2rad(params.depth_hfov) / 2.0)
    reach = params.left_offset + params.baseline
    # The frame's leftmost ray x/z = -cx/fx is outside the right imager's view only where
    # z < reach / (t - cx/fx): nothing to test when every depth is beyond that.
    slack = t - cx / fx
    if slack > 0 and float(depth.min()) >= reach / slack:
        return np.zeros(depth.shape, dtype=bool)
    x = (np.arange(w, dtype=np.float64)[None, :] - cx) / fx * depth  # optical x, colour frame
    # The right imager sits baseline beyond the left one (along +x): its left edge.
    return x < reach - t * depth


def logistic_loss(signal: np.ndarray, level: float, softness: float) -> np.ndarray:
    """Probability (float32) that a pixel of return ``signal`` is lost: 1/2 at ``level``,
    a logistic in log(signal) of width ``softness``; computed only where it exceeds 1e-3."""
    p = np.zeros(signal.shape, dtype=np.float32)
    cand = signal < level * np.exp(7.0 * softness)
    x = (np.log(signal[cand]) - np.log(level)) / softness
    p[cand] = 1.0 / (1.0 + np.exp(x))
    return p


def incidence_cosine(normals: np.ndarray,
                     intrinsics: tuple[float, float, float, float]) -> np.ndarray:
    """|cos| of the angle between each pixel's ray and its surface normal, float32 (H, W):
    the emitter of an active sensor (stereo projector, ToF illuminator) sits within
    centimetres of the colour camera, so its rays are the colour camera's."""
    fx, fy, cx, cy = intrinsics
    h, w = normals.shape[:2]
    u = ((np.arange(w) - cx) / fx).astype(np.float32)
    v = ((np.arange(h) - cy) / fy).astype(np.float32)
    inv_norm = 1.0 / np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + np.float32(1.0))
    return np.abs(normals[..., 0] * u[None, :] + normals[..., 1] * v[:, None]
                  + normals[..., 2]) * inv_norm


def unit_noise(shape: tuple[int, int], scale: float, rng: np.random.Generator) -> np.ndarray:
    """Value noise correlated over ``scale`` pixels, shifted and scaled to zero mean and unit
    spread, float32: the correlated part of a sensor's depth error."""
    corr = value_noise(shape, scale, rng)
    return ((corr - corr.mean()) / max(float(corr.std()), 1e-9)).astype(np.float32)


def disparity_depth(z: np.ndarray, fb: float, subpixel: float, correlation: float,
                    rng: np.random.Generator) -> np.ndarray:
    """What a stereo matcher measures at true depth ``z`` (metres, float32): a disparity
    error of RMS ``subpixel`` pixels, 0.8 of it correlated over ``correlation`` pixels (the
    matching window) and 0.6 independent (unit RMS together), turned back into depth by
    ``fb`` = focal (px) x baseline (m), so the depth error grows as z²."""
    shape = z.shape
    corr = unit_noise(shape, correlation, rng)
    err = subpixel * (0.8 * corr + 0.6 * rng.standard_normal(shape, dtype=np.float32))
    return fb / np.maximum(fb / z + err, 1e-6)


def independent_losses(probs: list[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
    """Masks of independent losses of per-pixel probabilities ``probs``, from one uniform draw
    per pixel: each cause takes its share of what the earlier ones left, so a pixel is lost
    with probability 1 - prod(1 - p) and is attributed to the first cause that took it."""
    roll = rng.random(probs[0].shape, dtype=np.float32)
    masks = []
    lo = np.zeros_like(roll)
    left = np.ones_like(roll)
    for p in probs:
        hi = lo + left * p
        masks.append((roll >= lo) & (roll < hi))
        lo, left = hi, left * (1 - p)
    return masks


def simulate(
    depth_clean: np.ndarray,
    normals: np.ndarray,
    albedo: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    params: StereoParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Turn clean depth into what a D435 registered to its colour camera reports.

    Args:
        depth_clean: (H, W) optical-axis depth, metres (finite where a surface is).
        normals: (H, W, 3) unit normals in the optical frame, facing the camera.
        albedo: (H, W) reflectance in [0, 1].
        intrinsics: the colour camera's fx, fy, cx, cy.
        params: the model.
        rng: the noise stream.

    Returns:
        uint16 millimetres (0 = no depth) and the boolean masks of each cause of loss.
    """
    fx = intrinsics[0]
    h, w = depth_clean.shape
    # float32 throughout: a tenth of a micrometre at 1 m, half the memory traffic of float64.
    depth_clean = np.asarray(depth_clean, dtype=np.float32)
    normals = np.asarray(normals, dtype=np.float32)
    albedo = np.asarray(albedo, dtype=np.float32)
    valid = np.isfinite(depth_clean) & (depth_clean > 0)
    zz = np.where(valid, depth_clean, np.float32(1e3))
    px = fx / params.focal  # colour pixels per depth pixel
    # cos(incidence): the projector and imagers sit within centimetres of the colour camera.
    cos_t = incidence_cosine(normals, intrinsics)

    band = invalid_band(zz, intrinsics, params)
    # Seen by the left imager but hidden from the right one, and seen by the colour camera but
    # hidden from the left imager: no match, no depth.
    hidden = occluded(zz, fx * (params.left_offset + params.baseline))
    hidden |= occluded(zz, fx * params.left_offset)
    band_edge = _dilate(depth_edges(zz, params.edge_jump), round(params.edge_radius * px))
    p_edge = np.where(band_edge, np.float32(params.edge_loss), np.float32(0.0))
    signal = np.clip(albedo, 1e-4, None) * np.clip(cos_t, 1e-3, None) / zz**2
    p_dark = logistic_loss(signal, params.dark_level, params.dark_softness)
    p_gloss = np.zeros((h, w), dtype=np.float32)
    if params.gloss > 0:
        # Near-normal incidence only: the projector sits next to the imagers.
        near = cos_t > np.cos(np.deg2rad(3.0 * params.gloss_angle))
        angle = np.rad2deg(np.arccos(np.clip(cos_t[near], 0.0, 1.0)))
        p_gloss[near] = params.gloss * np.exp(-((angle / params.gloss_angle) ** 2))
    edge, dark, glossy = independent_losses([p_edge, p_dark, p_gloss], rng)
    blob = value_noise((h, w), max(1.0, 2.0 * px), rng)
    k = round(params.dropout * h * w)
    thresh = np.partition(blob.ravel(), h * w - k - 1)[h * w - k - 1] if k > 0 else np.inf
    dropout = blob > thresh
    out_of_range = (zz < params.min_range) | (zz > params.max_range)

    # Disparity error in depth pixels, partly correlated over the matching window.
    measured = disparity_depth(zz, params.focal * params.baseline, params.subpixel,
                               max(1.0, params.correlation * px), rng)
    missing = ~valid | band | hidden | edge | dark | glossy | dropout | out_of_range
    mm = millimetres(measured, missing)
    causes = {
        "band": band & valid,
        "occlusion": hidden & valid,
        "edge": edge & valid,
        "dark": dark & valid,
        "gloss": glossy & valid,
        "dropout": dropout & valid,
        "range": out_of_range & valid,
    }
    return mm, causes
