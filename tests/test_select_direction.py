"""select's direction field and Gaussian window (issue 24, item 4) through the bindings: the
paper's rule unchanged by default, the smoothed normal radial on a disc at any grid offset,
grasps that follow a sub-pixel shift and a change of resolution, the Pipeline passing the
options through, and errors naming the argument."""

from __future__ import annotations

import numpy as np
import pytest

import graspsel
from graspsel.examples import collar_example

FIELD = {"direction": "normal", "window": "gaussian", "flatness": "circular"}


def test_defaults_are_the_papers_rule():
    s = collar_example()
    plain = graspsel.select_report(s.mask, s.depth, camera=s.camera)
    explicit = graspsel.select_report(s.mask, s.depth, camera=s.camera, direction="paper",
                                      window="square", normal_sigma=None, normal_sigma_cm=None)
    assert plain == explicit
    f = graspsel.flatness_map(s.mask)
    g = graspsel.flatness_map(s.mask, direction="paper", window="square")
    np.testing.assert_array_equal(f, g)


def annulus(n: int, cy: float, cx: float, a: float, b: float) -> np.ndarray:
    v, u = np.mgrid[0:n, 0:n]
    d = np.hypot(v - cy, u - cx)
    return np.where(d < a, 2, np.where(d < b, 1, 0)).astype(np.uint8)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.5, 0.5), (0.3, 0.8)])
@pytest.mark.parametrize("radius", [30.0, 60.0])
def test_the_normal_of_a_disc_is_radial_at_any_grid_offset(offset, radius):
    """The grasp's direction under `direction="normal"` is the disc's radial direction at the
    grasp within a few degrees, wherever the grid lies; the paper's offsets are quantised."""
    n = int(2 * radius + 24)
    cy, cx = n / 2 + offset[0], n / 2 + offset[1]
    mask = annulus(n, cy, cx, radius, radius + 8)
    depth = np.full(mask.shape, 1000, np.uint16)
    sigma = {30.0: 3.0, 60.0: 4.0}[radius]
    worst = 0.0
    # Every candidate, through the ranked lists, not just the two grasps.
    sel = graspsel.select_report(mask, depth, direction="normal", normal_sigma=sigma,
                                 top_k=10_000)
    for g in sel.left_candidates + sel.right_candidates:
        u, v = g.pixel
        true = np.array([u - cx, v - cy]) / np.hypot(u - cx, v - cy)
        cos = float(np.clip(np.dot(true, g.direction), -1, 1))
        worst = max(worst, np.degrees(np.arccos(cos)))
    assert worst < 3.5, worst
    paper = graspsel.select_report(mask, depth, top_k=10_000)
    worst_paper = 0.0
    for g in paper.left_candidates + paper.right_candidates:
        u, v = g.pixel
        true = np.array([u - cx, v - cy]) / np.hypot(u - cx, v - cy)
        worst_paper = max(worst_paper, np.degrees(np.arccos(np.clip(np.dot(true, g.direction),
                                                                    -1, 1))))
    assert worst_paper > 20


def v_collar(scale: float, dy: float = 0.0, dx: float = 0.0) -> np.ndarray:
    """A V-shaped collar (a hyperbola: rounded bottom, straight arms) in continuous units,
    drawn at `scale` pixels a unit and shifted by (dy, dx) pixels."""
    h, w = int(140 * scale), int(170 * scale)
    r, c = np.mgrid[0:h, 0:w]
    x, y = (c - dx) / scale, (r - dy) / scale
    curve = 10 + 0.8 * np.hypot(x - 80, 20)
    inside = (x >= 10) & (x < 150)
    mask = np.zeros((h, w), np.uint8)
    mask[inside & (y >= curve - 15) & (y < curve)] = 2
    mask[inside & (y >= curve) & (y < curve + 8)] = 1
    return mask


def grasps_cm(mask: np.ndarray, fx: float) -> dict:
    """The field's grasps with sizes in centimetres: a camera at 1 m, so fx/100 px per cm."""
    cam = graspsel.Camera(fx, fx, mask.shape[1] / 2, mask.shape[0] / 2)
    depth = np.full(mask.shape, 1000, np.uint16)
    got = graspsel.select(mask, depth, camera=cam, **FIELD, radius_cm=1.0, normal_sigma_cm=0.15)
    assert len(got) == 2
    return {g.side: np.asarray(g.pixel, float) for g in got}


@pytest.mark.parametrize("shift", [(0.5, 0.0), (0.0, 0.5), (0.3, 0.7)])
def test_grasps_move_with_a_sub_pixel_shift_of_the_band(shift):
    base = grasps_cm(v_collar(1.0), 1000.0)
    moved = grasps_cm(v_collar(1.0, *shift), 1000.0)
    for side in base:
        d = np.hypot(*(moved[side] - [shift[1], shift[0]] - base[side]))
        assert d <= 1.5, (side, base[side], moved[side])


@pytest.mark.parametrize("scale", [1.5, 2.0])
def test_the_same_collar_at_a_finer_resolution_gives_the_same_place(scale):
    """Drawn at `scale` times the pixels (and fx scaled with it, as a sensor's finer mode), the
    grasps lie at the same place in the collar's own units."""
    base = grasps_cm(v_collar(1.0), 1000.0)
    fine = grasps_cm(v_collar(scale), 1000.0 * scale)
    for side in base:
        assert np.hypot(*(fine[side] / scale - base[side])) <= 2.0, (side, base, fine)


@pytest.mark.parametrize("kwargs, arg", [
    ({"direction": "nrmal"}, "direction"),
    ({"window": "box"}, "window"),
    ({"normal_sigma": 0.0}, "normal_sigma"),
    ({"normal_sigma": float("nan")}, "normal_sigma"),
    ({"normal_sigma": 1e6}, "normal_sigma"),
    ({"normal_sigma_cm": -1.0}, "normal_sigma_cm"),
    ({"normal_sigma_cm": 0.2, "normal_sigma": 1.5}, "normal_sigma_cm"),
])
def test_bad_options_name_the_argument(kwargs, arg):
    s = collar_example()
    with pytest.raises(graspsel.InputError) as e:
        graspsel.select(s.mask, s.depth, camera=s.camera, **kwargs)
    assert e.value.arg == arg and str(e.value).startswith(arg)


def test_centimetres_need_a_camera_and_names_are_strings():
    s = collar_example()
    with pytest.raises(graspsel.InputError) as e:
        graspsel.select(s.mask, s.depth, direction="normal", normal_sigma_cm=0.2)
    assert e.value.arg == "camera" and "normal_sigma_cm" in str(e.value)
    with pytest.raises(TypeError, match=r"^direction"):
        graspsel.select(s.mask, s.depth, direction=1)
    with pytest.raises(TypeError, match=r"^window"):
        graspsel.flatness_map(s.mask, window=2)


def test_flatness_map_takes_the_field():
    s = collar_example()
    f = graspsel.flatness_map(s.mask, radius=8, **FIELD)
    assert np.isfinite(f).sum() > 0
    assert np.isnan(f[s.mask != 1]).all()
    assert (f[np.isfinite(f)] >= 0).all() and (f[np.isfinite(f)] <= 1).all()
