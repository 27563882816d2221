"""An Azure Kinect DK-like time-of-flight depth model (NFOV unbinned), registered to the colour
camera: random error growing with distance and falling with the returned signal, a systematic
offset within the specification, flying pixels at depth edges, multipath in concave places,
low-signal holes and the holes of registration.

Sources (docs/synth.md, "Sensor presets"): Microsoft, Azure Kinect DK hardware specification
(NFOV unbinned 640x576 over 75°x65°, 0.5-3.86 m; systematic error < 11 mm + 0.1 % of the
distance; random error standard deviation ≤ 17 mm; the depth camera tilted 6° from the
colour camera) and Microsoft, "Azure Kinect DK depth camera" (AMCW time of flight; invalidated
pixels: low signal, saturation, ambiguous mixed pixels at edges; multipath in corners);
Tölgyessy et al., "Evaluation of the Azure Kinect and its comparison to Kinect V1 and Kinect
V2", Sensors 21(2):413, 2021 (the specified errors confirmed up to 3.5 m; flying pixels and
multipath observed). Figures marked there as estimates are not measured ones."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspsel.synth.kinect import _dilate, depth_edges, millimetres, occluded
from graspsel.synth.stereo import incidence_cosine, logistic_loss, unit_noise

# NFOV unbinned: 640 px over 75° horizontally (hardware specification).
DEPTH_WIDTH = 640
DEPTH_HFOV_DEG = 75.0
# The specification's bounds.
RANDOM_STD_MAX = 0.017
SYSTEMATIC_BASE = 0.011
SYSTEMATIC_SLOPE = 0.001


@dataclass(frozen=True)
class ToFParams:
    """Parameters of the time-of-flight model.

    Attributes:
        sigma_1m: random error (standard deviation) at 1 m on a 50 % reflector, metres.
        offset: systematic error, a constant over the frame, in units of the specified bound
            (11 mm + 0.1 % of the distance) at each pixel's depth, in [-1, 1].
        depth_offset: the depth camera's position along the colour camera's optical x,
            metres (what the colour camera sees and the depth camera cannot has no depth).
        flying: probability that a pixel at a depth edge mixes the two surfaces' depths.
        edge_invalid: probability that the depth engine invalidates such a pixel instead.
        edge_jump: relative depth jump that counts as an edge.
        multipath: share of the local concavity (how far a pixel lies behind its
            neighbourhood's mean depth, at most ``multipath_cap``) added to its depth.
        multipath_cap: largest concavity counted, metres.
        multipath_window: neighbourhood size, depth pixels.
        low_signal: return (albedo x cos(incidence) / z², z in metres) at which half the
            pixels are invalidated.
        low_softness: width of that transition, in natural-log units of the return.
        min_range: closest depth, metres.
        max_range: farthest depth, metres.
    """

    sigma_1m: float = 0.0015
    offset: float = 0.0
    depth_offset: float = -0.032
    flying: float = 0.5
    edge_invalid: float = 0.3
    edge_jump: float = 0.03
    multipath: float = 0.04
    multipath_cap: float = 0.1
    multipath_window: float = 9.0
    low_signal: float = 0.01
    low_softness: float = 0.35
    min_range: float = 0.5
    max_range: float = 3.86

    @property
    def focal(self) -> float:
        """The depth camera's focal length in its own pixels (from the specified FOV)."""
        return 0.5 * DEPTH_WIDTH / np.tan(np.deg2rad(DEPTH_HFOV_DEG) / 2.0)


def sample_tof_params(rng: np.random.Generator) -> ToFParams:
    """Draw an Azure Kinect unit and its conditions (ranges: docs/synth.md)."""
    return ToFParams(
        sigma_1m=float(rng.uniform(0.001, 0.003)),
        offset=float(rng.uniform(-0.5, 0.5)),
        flying=float(rng.uniform(0.3, 0.7)),
        edge_invalid=float(rng.uniform(0.1, 0.4)),
        multipath=float(rng.uniform(0.02, 0.06)),
        low_signal=float(rng.uniform(0.005, 0.02)),
    )


def random_std(z: np.ndarray | float, albedo: np.ndarray | float,
               params: ToFParams) -> np.ndarray:
    """Random error (metres): shot-noise-like, ∝ z / sqrt(albedo), capped at the spec's 17 mm."""
    ratio = 0.5 / np.clip(np.asarray(albedo), 0.02, None)
    return np.minimum(params.sigma_1m * np.asarray(z) * np.sqrt(ratio), RANDOM_STD_MAX)


def systematic_bound(z: np.ndarray | float) -> np.ndarray:
    """The specified bound on the systematic error at depth z: 11 mm + 0.1 % of z."""
    return SYSTEMATIC_BASE + SYSTEMATIC_SLOPE * np.asarray(z)


def _box_mean(a: np.ndarray, r: int) -> np.ndarray:
    """Mean over a (2r+1)² window (edge-clamped), by summed-area table."""
    if r <= 0:
        return a
    p = np.pad(a.astype(np.float64), r + 1, mode="edge")  # float64: the sums are large
    s = p.cumsum(0).cumsum(1)
    n = 2 * r + 1
    h, w = a.shape
    tot = (s[n:n + h, n:n + w] - s[:h, n:n + w] - s[n:n + h, :w] + s[:h, :w])
    return tot / (n * n)


def simulate(
    depth_clean: np.ndarray,
    normals: np.ndarray,
    albedo: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    params: ToFParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Turn clean depth into what an Azure Kinect (NFOV unbinned) registered to colour reports.

    Args:
        depth_clean: (H, W) optical-axis depth, metres (finite where a surface is).
        normals: (H, W, 3) unit normals in the optical frame, facing the camera.
        albedo: (H, W) reflectance in [0, 1].
        intrinsics: the colour camera's fx, fy, cx, cy.
        params: the model.
        rng: the noise stream.

    Returns:
        uint16 millimetres (0 = no depth) and the boolean masks of each cause of loss (and
        ``flying``: pixels given a mixed depth).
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
    cos_t = incidence_cosine(normals, intrinsics)

    hidden = occluded(zz, fx * params.depth_offset)
    signal = np.clip(albedo, 1e-4, None) * np.clip(cos_t, 1e-3, None) / zz**2
    low = rng.random((h, w), dtype=np.float32) < logistic_loss(signal, params.low_signal,
                                                                params.low_softness)
    out_of_range = (zz < params.min_range) | (zz > params.max_range)

    # Multipath: light bounced off neighbouring surfaces arrives late, so a pixel lying behind
    # its surroundings (a fold's valley, the wall beside the garment) reads farther still.
    r = max(1, round(0.5 * params.multipath_window * px))
    near = np.minimum(zz, 10.0)  # pixels with no surface count as far, not as 1 km
    concave = np.clip(near - _box_mean(near, r), 0.0, params.multipath_cap)
    measured = zz + params.multipath * np.where(valid, concave, 0.0)
    measured = measured + params.offset * systematic_bound(zz)
    # Random error, correlated over about one depth pixel (the colour frame samples finer).
    corr = unit_noise((h, w), max(1.0, px), rng)
    noise = 0.6 * corr + 0.8 * rng.standard_normal((h, w), dtype=np.float32)
    measured = measured + random_std(zz, albedo, params) * noise

    # Flying pixels: a depth pixel straddling an edge integrates both surfaces' returns and
    # reads a depth between them; the depth engine invalidates some of them.
    band = depth_edges(zz, params.edge_jump)
    if round(px) > 1:
        band = _dilate(band, round(px) - 1)
    band &= valid
    roll = rng.random((h, w), dtype=np.float32)
    fly = band & (roll < params.flying)
    edge_lost = band & ~fly & (roll < params.flying + params.edge_invalid)
    iy, ix = np.nonzero(fly)
    if len(iy):
        lo = np.full(len(iy), np.inf)
        hi = np.zeros(len(iy))
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                q = zz[np.clip(iy + dy, 0, h - 1), np.clip(ix + dx, 0, w - 1)]
                q = np.where(q < 1e2, q, zz[iy, ix])  # no sky: nothing behind the room
                lo, hi = np.minimum(lo, q), np.maximum(hi, q)
        mix = rng.random(len(iy))
        measured[iy, ix] = lo + mix * (hi - lo)
    missing = ~valid | hidden | low | edge_lost | out_of_range
    mm = millimetres(measured, missing)
    causes = {
        "occlusion": hidden & valid,
        "low_signal": low & valid,
        "edge": edge_lost & valid,
        "range": out_of_range & valid,
        "flying": fly & ~missing,
    }
    return mm, causes
