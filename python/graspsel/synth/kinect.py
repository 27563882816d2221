"""A Kinect-like (structured light, v1) depth sensor model: disparity quantisation, noise that
grows with distance and incidence angle, holes at depth edges and steep angles, projector and
camera shadows, and dropouts."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from graspsel.synth.render import value_noise

# Kinect v1 geometry behind its disparity quantisation: IR focal length at 640x480 and the
# projector-camera baseline (Khoshelham and Elberink 2012).
KINECT_FOCAL = 580.0
KINECT_BASELINE = 0.075
# The sensor reports disparity in 1/8 pixel.
SUBPIXEL = 8.0


@dataclass(frozen=True)
class KinectParams:
    """Parameters of the depth sensor model.

    Attributes:
        projector_offset: projector position along the optical x axis relative to the
            camera the depth is registered to (metres); light falls from that side.
        camera_offset: IR camera position along optical x (metres); points it cannot see
            have no depth either.
        min_range: closest measurable depth, metres.
        max_range: farthest measurable depth, metres.
        angle_limit: incidence angle (degrees) at which half the pixels are lost.
        angle_softness: width of that transition, degrees.
        edge_radius: half width, in pixels of a 640-wide image, of the band of lost pixels
            along depth discontinuities.
        edge_loss: probability that a pixel in that band is lost.
        edge_jump: relative depth jump between neighbours that counts as a discontinuity.
        dropout: fraction of pixels lost in small blobs (weak or saturated speckle).
        dropout_scale: blob size in pixels of a 640-wide image.
        noise_scale: multiplier on the axial noise of Nguyen et al. (2012).
    """

    projector_offset: float = 0.05
    camera_offset: float = -0.025
    min_range: float = 0.5
    max_range: float = 8.0
    angle_limit: float = 76.0
    angle_softness: float = 3.0
    edge_radius: float = 2.0
    edge_loss: float = 0.7
    edge_jump: float = 0.03
    dropout: float = 0.03
    dropout_scale: float = 4.0
    noise_scale: float = 1.0


def sample_kinect_params(rng: np.random.Generator) -> KinectParams:
    """Draw sensor parameters spanning the behaviour of real Kinect v1 frames.

    Args:
        rng: the random generator.
    """
    return KinectParams(
        angle_limit=rng.uniform(72.0, 80.0),
        edge_radius=rng.uniform(1.5, 4.0),
        edge_loss=rng.uniform(0.5, 0.9),
        dropout=rng.uniform(0.02, 0.10),
        dropout_scale=rng.uniform(3.0, 10.0),
        noise_scale=rng.uniform(0.8, 1.3),
    )


def axial_sigma(z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Standard deviation of Kinect v1 depth (metres) at depth z and incidence angle theta
    (radians), after Nguyen, Izadi and Lovell (2012)."""
    theta = np.minimum(theta, np.deg2rad(85.0))
    angular = 0.0001 / np.sqrt(np.maximum(z, 1e-3)) * theta**2 / (np.pi / 2 - theta) ** 2
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + angular


def occluded(depth: np.ndarray, shift: float) -> np.ndarray:
    """Pixels that a viewpoint displaced by ``shift`` pixel-metres along optical x cannot see.

    A point at column u and depth z appears at u - shift / z from the displaced viewpoint; it is
    hidden there when a point of the same row lands at or beyond that column from the side of
    the displacement (a closer surface in the way).

    Args:
        depth: (H, W) depth in metres, finite and positive.
        shift: focal length (pixels) times the displacement (metres); positive = to the right.
    """
    h, w = depth.shape
    col = np.arange(w, dtype=np.float64)[None, :]
    moved = col - shift / depth
    if shift > 0:
        # Occluders lie to the right: the smallest landing column of everything to the right.
        rest = np.minimum.accumulate(moved[:, ::-1], axis=1)[:, ::-1]
        ahead = np.concatenate([rest[:, 1:], np.full((h, 1), np.inf)], axis=1)
        return moved > ahead + 0.5
    rest = np.maximum.accumulate(moved, axis=1)
    behind = np.concatenate([np.full((h, 1), -np.inf), rest[:, :-1]], axis=1)
    return moved < behind - 0.5


def millimetres(measured: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """A depth model's output: ``measured`` metres as uint16 millimetres (the sensors' unit),
    rounded and clipped to the type, 0 where ``missing``."""
    return np.where(missing, 0, np.clip(np.round(measured * 1000.0), 0, 65535)).astype(np.uint16)


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """Binary dilation with a square of half width ``radius`` (separable max filter)."""
    if radius <= 0:
        return mask
    out = mask.copy()
    for axis in (0, 1):
        acc = out.copy()
        n = out.shape[axis]
        for s in range(1, min(radius, n - 1) + 1):
            # Shifts without wrap-around: an edge must not leak to the opposite border.
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[axis], hi[axis] = slice(0, n - s), slice(s, n)
            acc[tuple(hi)] |= out[tuple(lo)]
            acc[tuple(lo)] |= out[tuple(hi)]
        out = acc
    return out


def depth_edges(depth: np.ndarray, jump: float) -> np.ndarray:
    """Pixels next to a relative depth jump larger than ``jump``."""
    edge = np.zeros(depth.shape, dtype=bool)
    # Neighbours as slices (views), not gathers: the same numbers at a fraction of the cost.
    for a, b, ea, eb in (
        (depth[:-1], depth[1:], edge[:-1], edge[1:]),
        (depth[:, :-1], depth[:, 1:], edge[:, :-1], edge[:, 1:]),
    ):
        big = np.abs(b - a) > jump * np.minimum(a, b)
        ea |= big
        eb |= big
    return edge


def simulate(
    depth_clean: np.ndarray,
    normals: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    params: KinectParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Turn clean depth into what a Kinect v1 would report.

    Args:
        depth_clean: (H, W) optical-axis depth in metres (finite where a surface is).
        normals: (H, W, 3) unit surface normals in the optical frame.
        intrinsics: fx, fy, cx, cy in pixels.
        params: the sensor model.
        rng: random generator for the noise.

    Returns:
        depth in millimetres as uint16 with 0 where missing, and the boolean masks of each
        cause of missing pixels (for the benchmark).
    """
    fx, fy, cx, cy = intrinsics
    h, w = depth_clean.shape
    scale = w / 640.0  # the sensor's artefacts have a size in its own 640-wide pixels
    z = np.where(np.isfinite(depth_clean) & (depth_clean > 0), depth_clean, 0.0)
    valid = z > 0
    zz = np.where(valid, z, 1e3)
    # Incidence angle between the viewing ray and the surface normal.
    u = (np.arange(w) - cx) / fx
    v = (np.arange(h) - cy) / fy
    ray = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((h, w))), axis=-1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    cos_t = np.abs((ray * normals).sum(axis=-1))
    theta = np.arccos(np.clip(cos_t, 0.0, 1.0))

    shadow = occluded(zz, fx * params.projector_offset) | occluded(zz, fx * params.camera_offset)
    p_angle = 1.0 / (
        1.0 + np.exp(-(np.rad2deg(theta) - params.angle_limit) / params.angle_softness)
    )
    steep = rng.random((h, w)) < p_angle
    band = _dilate(depth_edges(zz, params.edge_jump), round(params.edge_radius * scale))
    edge = band & (rng.random((h, w)) < params.edge_loss)
    blob = value_noise((h, w), max(1.0, params.dropout_scale * scale), rng)
    # The noise field is not uniform; threshold at its empirical quantile.
    dropout = blob > np.quantile(blob, 1.0 - params.dropout)
    out_of_range = (zz < params.min_range) | (zz > params.max_range)

    # Axial noise, partly correlated over the sensor's correlation window, then quantised.
    sigma = axial_sigma(zz, theta) * params.noise_scale
    corr = value_noise((h, w), max(1.0, 3.0 * scale), rng)
    corr = (corr - corr.mean()) / max(float(corr.std()), 1e-9)
    noisy = zz + sigma * (0.8 * corr + 0.6 * rng.standard_normal((h, w)))
    # Disparity in the sensor's own pixels, quantised to 1/8 pixel.
    fb = KINECT_FOCAL * KINECT_BASELINE
    disparity = np.round(fb / np.maximum(noisy, 1e-3) * SUBPIXEL) / SUBPIXEL
    measured = fb / np.maximum(disparity, 1.0 / SUBPIXEL)
    missing = ~valid | shadow | steep | edge | dropout | out_of_range
    mm = millimetres(measured, missing)
    causes = {
        "shadow": shadow & valid,
        "steep": steep & valid,
        "edge": edge & valid,
        "dropout": dropout & valid,
        "range": out_of_range & valid,
    }
    return mm, causes


def params_dict(params: KinectParams) -> dict[str, float]:
    """The sensor parameters as a JSON-ready dict."""
    return {k: float(v) for k, v in asdict(params).items()}
