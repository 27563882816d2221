"""select on real Kinect depth (holes, units) from ../shared/data/real, with a drawn collar mask."""

from __future__ import annotations

import numpy as np
import pytest

import graspsel
from benchmarks.baselines import numpy_select

cv2 = pytest.importorskip("cv2")

# file, metres per unit (SOURCES.md), approximate intrinsics (fx, fy, cx, cy)
FRAMES = {
    "nyu_rcnn/depth_raw.png": (0.001, (518.8579, 519.4696, 285.5824, 208.7362)),
    "kinect2_esanet/depth.png": (0.0001, (365.0, 365.0, 256.0, 212.0)),
    "tum/depth.png": (1 / 5000, (525.0, 525.0, 319.5, 239.5)),
    "nyu_sgacnet/depth.png": (0.001, (518.8579, 519.4696, 325.5824, 253.7362)),
}


def ring_mask(shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    e = np.hypot((u - w / 2) / (0.25 * w), (v - h / 2) / (0.18 * h))
    mask = np.zeros(shape, np.uint8)
    mask[(e >= 1.0) & (e < 1.25)] = 2
    mask[(e >= 1.25) & (e < 1.45)] = 1
    return mask


@pytest.mark.parametrize("name", sorted(FRAMES))
def test_real_depth_units_and_holes(real_data, name):
    scale, (fx, fy, cx, cy) = FRAMES[name]
    depth = cv2.imread(str(real_data / name), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.ndim == 2
    assert (depth == 0).mean() > 0.05, "these raw frames have real holes"
    mask = ring_mask(depth.shape)
    report = graspsel.select_report(mask, depth, depth_scale=scale,
                                    camera=graspsel.Camera(fx, fy, cx, cy))
    want = numpy_select.select_pixels(mask, depth, depth_scale=scale)
    assert [(g.side, *g.pixel) for g in report.grasps] == [(s, u, v) for s, u, v, _ in want]
    z = numpy_select.neighbour_depth(depth.astype(np.float64) * scale)
    for g in report.grasps:
        u, v = g.pixel
        assert g.depth == pytest.approx(z[v, u], abs=1e-12)
        # Indoor Kinect range: metres, not millimetres or tenths of one.
        assert 0.3 < g.depth < 10.0
        assert g.point_camera[2] == pytest.approx(g.depth)
    # Candidates beside holes are skipped and counted, on real data as on synthetic.
    skipped = report.left["skipped_no_depth"] + report.right["skipped_no_depth"]
    flat = graspsel.flatness_map(mask)
    n_candidates = int(np.isfinite(flat).sum())
    assert skipped == int((np.isfinite(flat) & ~np.isfinite(z)).sum())
    assert report.left["candidates"] + report.right["candidates"] + skipped == n_candidates
