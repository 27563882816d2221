"""Tests of the metric view (graspsel.inference.metric) by contract: labels pushed through the
view and back return themselves, the garment is found through holes, the scale is px_per_cm,
and Segmenter's view plumbing and its errors (old checkpoints stay in frame mode)."""

from __future__ import annotations

import numpy as np
import pytest

from graspsel.inference import metric

FX, FY = 600.0, 602.0
CAMERA = (FX, FY, 320.0, 240.0)


def _scene(z: float = 1.0, height: int = 480, width: int = 640, seed: int = 0,
           wall: float = 2.5):
    """A flat garment (a 30 x 45 cm rectangle at ``z``) in front of a wall, with random label
    blobs on it and 20 % of its depth missing."""
    rng = np.random.default_rng(seed)
    depth = np.full((height, width), wall, np.float32)
    half_w, half_h = 0.15 * FX / z, 0.225 * FY / z
    top, left = int(height / 2 - half_h), int(width / 2 - half_w)
    bottom, right = int(height / 2 + half_h), int(width / 2 + half_w)
    depth[top:bottom, left:right] = z + rng.normal(0, 0.003, (bottom - top, right - left))
    label = np.zeros((height, width), np.uint8)
    label[top:bottom, left:right] = 3
    for _ in range(12):
        y, x = rng.integers(top, bottom), rng.integers(left, right)
        r = rng.integers(2, 12)
        label[max(top, y - r):y + r, max(left, x - 2 * r):x + 2 * r] = rng.integers(1, 3)
    holes = rng.random((height, width)) < 0.2
    depth[holes & (label > 0)] = 0.0
    return depth, label, (top, left, bottom, right)


def _roundtrip(label: np.ndarray, window: metric.ViewWindow) -> np.ndarray:
    view = metric.to_view(label[None, None], window, nearest=True, fill=255)
    return metric.from_view(view, window, nearest=True, fill=254)[0, 0]


def _inside(window: metric.ViewWindow, shape, border: int) -> np.ndarray:
    """Frame pixels whose centres lie at least ``border`` frame pixels inside the window."""
    rows, cols = np.arange(shape[0]) + 0.5, np.arange(shape[1]) + 0.5
    x1 = window.x0 + window.size[1] / window.sx
    y1 = window.y0 + window.size[0] / window.sy
    r = (rows >= window.y0 + border) & (rows < y1 - border)
    c = (cols >= window.x0 + border) & (cols < x1 - border)
    return r[:, None] & c[None, :]


@pytest.mark.parametrize("px_per_cm", [6.5, 9.0, 13.0])
def test_labels_through_an_upsampling_view_and_back_are_exact(px_per_cm):
    """At a view scale >= 1 (view pixels per frame pixel) every frame pixel inside the window
    gets its own label back (nearest both ways)."""
    depth, label, _ = _scene()
    window = metric.view_window(depth, CAMERA, px_per_cm)
    assert min(window.sx, window.sy) > 1.0
    back = _roundtrip(label, window)
    inside = _inside(window, label.shape, 0)
    assert inside.sum() > 0.2 * label.size
    np.testing.assert_array_equal(back[inside], label[inside])
    assert (back[~inside] == 254).all()


@pytest.mark.parametrize("px_per_cm", [2.0, 4.0])
def test_labels_through_a_downsampling_view_return_away_from_borders(px_per_cm):
    """At a view scale < 1 a label comes back wherever its frame neighbourhood of 1/scale
    pixels is uniform (what a coarser grid can hold), away from the window's border."""
    import cv2

    depth, label, _ = _scene(seed=3)
    window = metric.view_window(depth, CAMERA, px_per_cm)
    assert window.sx < 1.0
    back = _roundtrip(label, window)
    k = 2 * int(np.ceil(1 / window.sx)) + 1
    kernel = np.ones((k, k), np.uint8)
    uniform = cv2.erode(label, kernel) == cv2.dilate(label, kernel)
    keep = uniform & _inside(window, label.shape, k)
    assert keep.sum() > 0.1 * label.size
    np.testing.assert_array_equal(back[keep], label[keep])
    # and the collar-like blobs do change somewhere near their borders: the test can fail
    assert (back[_inside(window, label.shape, k)] != label[_inside(window, label.shape, k)]
            ).any()


def test_probabilities_through_the_view_and_back_are_smooth_functions_of_themselves():
    """A smooth field pushed through the view and back bilinearly differs from itself by
    far less than its range (the inverse warp is the inverse)."""
    depth, _, _ = _scene()
    window = metric.view_window(depth, CAMERA, 5.0)
    yy, xx = np.mgrid[0:480, 0:640].astype(np.float32)
    field = np.sin(xx / 37.0) * np.cos(yy / 23.0)
    view = metric.to_view(field[None, None], window)
    back = metric.from_view(view, window, fill=np.nan)[0, 0]
    inside = _inside(window, field.shape, 2)
    assert np.abs(back[inside] - field[inside]).max() < 0.02
    assert np.isnan(back[~_inside(window, field.shape, -1)]).all()


@pytest.mark.parametrize("nearest", [False, True])
@pytest.mark.parametrize("px_per_cm", [3.0, 7.0, 13.0])
def test_the_footprint_is_the_smallest_block_holding_every_value_from_the_view(nearest,
                                                                              px_per_cm):
    """from_view writes the fill outside view_footprint's block and a view value in every row
    and column of it (a NaN fill tells the two apart): the block is neither too small (a
    value outside) nor too large (a border row or column of fill only)."""
    depth, _, _ = _scene(z=0.8, height=720, width=1280)
    window = metric.view_window(depth, CAMERA, px_per_cm)
    view = np.random.default_rng(1).random((1, 2, *window.size), dtype=np.float32)
    back = metric.from_view(view, window, nearest=nearest, fill=np.nan)[0, 0]
    rows, cols = metric.view_footprint(window, nearest=nearest)
    assert 0 < rows.stop - rows.start < 720 and 0 < cols.stop - cols.start < 1280
    outside = np.ones(back.shape, bool)
    outside[rows, cols] = False
    assert np.isnan(back[outside]).all()
    block = back[rows, cols]
    assert not np.isnan(block).any()


@pytest.mark.parametrize("z", [0.6, 1.0, 1.4])
def test_the_garment_is_found_through_holes_and_the_view_has_px_per_cm(z):
    """The near layer's distance and box come back despite 20 % holes; its 30 cm width is
    30 * px_per_cm view pixels (plus the margins), whatever the distance."""
    depth, _, (top, left, bottom, right) = _scene(z=z)
    found_z, box = metric.find_garment(depth, FX, FY)
    assert abs(found_z - z) < 0.01
    assert abs(box[1] - left) <= 2 and abs(box[3] - right) <= 2
    assert abs(box[0] - top) <= 2 and abs(box[2] - bottom) <= 2
    window = metric.view_window(depth, CAMERA, 5.0)
    assert window.sx == pytest.approx(5.0 * 100 * found_z / FX)
    want = (30 + 2 * metric.MARGIN_CM) * 5.0
    assert abs(window.size[1] - want) <= 0.03 * want + 2


def test_the_view_window_refuses_frames_without_depth_or_intrinsics():
    """No depth, no large layer, or missing and bad intrinsics: a ValueError naming the
    argument."""
    depth, _, _ = _scene()
    with pytest.raises(ValueError, match=r"^depth: only"):
        metric.view_window(np.zeros_like(depth), CAMERA, 5.0)
    speckle = np.zeros_like(depth)
    speckle[::40, ::40] = 1.0  # isolated pixels: nothing a garment could be
    speckle[::41, ::37] = 2.0
    with pytest.raises(ValueError, match=r"^depth"):
        metric.view_window(speckle, CAMERA, 5.0)
    with pytest.raises(ValueError, match=r"^camera"):
        metric.view_window(depth, None, 5.0)
    with pytest.raises(ValueError, match=r"^camera"):
        metric.view_window(depth, (0.0, 600.0, 320.0, 240.0), 5.0)
    with pytest.raises(ValueError, match=r"^px_per_cm"):
        metric.view_window(depth, CAMERA, 0.0)


def test_view_specs_are_checked():
    """A recorded view is null or {kind: metric, px_per_cm}; anything else names the record."""
    assert metric.check_view_spec(None, "v") is None
    assert metric.check_view_spec({"kind": "metric", "px_per_cm": 5}, "v") == {
        "kind": "metric", "px_per_cm": 5.0, "margin_cm": metric.MARGIN_CM}
    for bad in ({"kind": "frame"}, {"kind": "metric"}, {"kind": "metric", "px_per_cm": -1},
                {"kind": "metric", "px_per_cm": 5, "zoom": 2}, [5]):
        with pytest.raises(ValueError, match=r"^v"):
            metric.check_view_spec(bad, "v")


# ------------------------------------------------------------------------ Segmenter plumbing

torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A frame-mode checkpoint (no view recorded, as every checkpoint before issue 24) and the
    same weights recorded at 5 px/cm."""
    from conftest import randomised
    from graspsel import models
    from graspsel.checkpoint import default_normalization, save_checkpoint

    torch.manual_seed(0)
    kwargs = {"backbone": "resnet18_slim", "num_classes": 4, "decoder_channels": 32}
    model = randomised(models.bifcnet(**kwargs))
    root = tmp_path_factory.mktemp("metric")
    out = {}
    for name, view in (("frame", None), ("metric", {"kind": "metric", "px_per_cm": 5.0})):
        out[name] = save_checkpoint(
            root / f"{name}.pt", model_name="bifcnet", model_kwargs=kwargs,
            state_dict=model.state_dict(), normalization=default_normalization(),
            config={"data": {"view": view}} if view else {"lr": 0.01})
    return out


def test_old_checkpoints_load_in_frame_mode_and_refuse_metric(checkpoints):
    """A checkpoint without a recorded view runs in frame mode; view='metric' on it is an
    error that says it records no scale."""
    from graspsel.segmenter import Segmenter

    seg = Segmenter.from_checkpoint(checkpoints["frame"], threads=1)
    assert seg.view == "frame" and seg.px_per_cm is None
    with pytest.raises(ValueError, match=r"view='metric'.*records no metric scale"):
        Segmenter.from_checkpoint(checkpoints["frame"], threads=1, view="metric")
    with pytest.raises(ValueError, match=r"^view must be"):
        Segmenter.from_checkpoint(checkpoints["frame"], threads=1, view="metres")


def test_metric_checkpoints_predict_frame_sized_masks_and_need_camera_and_depth(checkpoints):
    """A checkpoint recording its scale loads in metric mode; predict returns the frame's own
    size; no camera or no depth is a ValueError naming it; view='frame' overrides."""
    from graspsel.segmenter import Segmenter

    seg = Segmenter.from_checkpoint(checkpoints["metric"], threads=1)
    assert seg.view == "metric" and seg.px_per_cm == 5.0
    depth, _, _ = _scene(height=120, width=160, z=3.0, wall=6.0)
    rgb = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    mask, probs = seg.predict(rgb, depth, camera=CAMERA, return_probs=True)
    assert mask.shape == (120, 160) and probs.shape == (4, 120, 160)
    np.testing.assert_allclose(probs.sum(axis=0), 1.0, atol=1e-4)
    window = metric.view_window(depth, CAMERA, 5.0)
    outside = ~_inside(window, depth.shape, -1)
    assert outside.any() and (mask[outside] == 0).all() and (probs[0][outside] == 1).all()
    with pytest.raises(ValueError, match=r"^camera"):
        seg.predict(rgb, depth)
    with pytest.raises(ValueError, match=r"^depth"):
        seg.predict(rgb, np.zeros_like(depth), camera=CAMERA)
    with pytest.raises(ValueError, match=r"^depth is required"):
        seg.predict(rgb, None, camera=CAMERA)
    frame = Segmenter.from_checkpoint(checkpoints["metric"], threads=1, view="frame")
    assert frame.view == "frame"
    assert frame.predict(rgb, depth).shape == (120, 160)


def test_pipeline_passes_its_camera_to_a_metric_segmenter(checkpoints):
    """Pipeline.grasps on a metric segmenter segments at the frame's size with its camera, and
    without a camera says the metric view needs one."""
    import graspsel
    from graspsel.segmenter import Segmenter

    seg = Segmenter.from_checkpoint(checkpoints["metric"], threads=1)
    depth, _, _ = _scene(height=120, width=160, z=3.0, wall=6.0)
    rgb = np.full((120, 160, 3), 90, np.uint8)
    pipe = graspsel.Pipeline(segmenter=seg, camera=graspsel.Camera(*CAMERA))
    result = pipe.grasps(rgb, depth)
    assert result.mask.shape == (120, 160)
    bare = graspsel.Pipeline(segmenter=seg)
    with pytest.raises(ValueError, match=r"^camera: the segmenter runs on the metric view"):
        bare.grasps(rgb, depth)
