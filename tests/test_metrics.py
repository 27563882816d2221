"""ConfusionMatrix against a hand-computed matrix: IoU, mIoU, pixel accuracy, ignore, torch."""

from __future__ import annotations

import numpy as np
import pytest

from graspsel.labels import IGNORE_INDEX
from graspsel.metrics import ConfusionMatrix, miou_of

TARGET = np.array([[0, 0, 1, 1],
                   [2, 2, 2, IGNORE_INDEX]])
PRED = np.array([[0, 1, 1, 1],
                 [2, 0, 2, 3]])
# rows true, columns predicted (the ignored pixel is not counted)
MATRIX = np.array([[1, 1, 0, 0],
                   [0, 2, 0, 0],
                   [1, 0, 2, 0],
                   [0, 0, 0, 0]])


def test_hand_computed():
    cm = ConfusionMatrix(4).update(PRED, TARGET)
    assert np.array_equal(cm.matrix, MATRIX)
    iou = cm.iou()
    # class 0: tp 1, union 1 + 1 + 1 = 3; class 1: tp 2, union 3; class 2: 2 / 3; class 3: none
    assert iou[:3] == pytest.approx([1 / 3, 2 / 3, 2 / 3])
    assert np.isnan(iou[3])
    assert cm.miou() == pytest.approx((1 / 3 + 2 / 3 + 2 / 3) / 3)
    assert cm.pixel_accuracy() == pytest.approx(5 / 7)
    assert cm.class_accuracy()[:3] == pytest.approx([0.5, 1.0, 2 / 3])
    d = cm.to_dict(["a", "b", "c", "d"])
    assert d == {"miou": pytest.approx(5 / 9), "pixel_accuracy": pytest.approx(5 / 7),
                 "iou": {"a": pytest.approx(1 / 3), "b": pytest.approx(2 / 3),
                         "c": pytest.approx(2 / 3), "d": None}}
    assert miou_of(PRED, TARGET, 4) == pytest.approx(5 / 9)


def test_predicted_but_absent_class_counts():
    # class 3 is predicted but never true: IoU 0, and it pulls the mean down
    cm = ConfusionMatrix(4).update(np.array([3, 0]), np.array([0, 0]))
    assert cm.iou()[3] == 0.0 and cm.iou()[0] == 0.5
    assert cm.miou() == pytest.approx(0.25)


def test_accumulates_and_torch_inputs():
    torch = pytest.importorskip("torch")
    cm = ConfusionMatrix(4)
    cm.update(torch.from_numpy(PRED), torch.from_numpy(TARGET))
    cm.update(PRED, TARGET)
    assert np.array_equal(cm.matrix, 2 * MATRIX)
    other = ConfusionMatrix(4).update(PRED, TARGET)
    other += cm
    assert np.array_equal(other.matrix, 3 * MATRIX)
    cm.reset()
    assert cm.matrix.sum() == 0 and np.isnan(cm.pixel_accuracy()) and np.isnan(cm.miou())
    assert cm.all_reduce() is cm  # no process group: unchanged


def test_bad_input():
    with pytest.raises(ValueError, match="num_classes"):
        ConfusionMatrix(0)
    cm = ConfusionMatrix(3)
    with pytest.raises(ValueError, match="shape"):
        cm.update(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="pred holds class 3"):
        cm.update(np.array([3]), np.array([0]))
    with pytest.raises(ValueError, match="target holds label 7"):
        cm.update(np.array([0]), np.array([7]))
    with pytest.raises(ValueError, match="class_names"):
        cm.to_dict(["a"])


def test_png(tmp_path):
    pytest.importorskip("cv2")
    import cv2

    cm = ConfusionMatrix(4).update(PRED, TARGET)
    path = cm.save_png(tmp_path / "cm.png", ["background", "outer", "inner", "cloth"])
    img = cv2.imread(str(path))
    assert img is not None and img.shape[0] > 300
    # Each cell is filled by its row-normalised share (white 0 .. red 1): rows of MATRIX are
    # [1/2 1/2 0 0], [0 1 0 0], [1/3 0 2/3 0] and an empty row (all white). Sampled in the
    # cell's top-right corner, clear of its text; 130 px margin and 90 px cells (4 classes).
    share = np.array([[1 / 2, 1 / 2, 0, 0], [0, 1, 0, 0], [1 / 3, 0, 2 / 3, 0], [0, 0, 0, 0]])
    for i in range(4):
        for j in range(4):
            b, g, r = (int(c) for c in img[130 + 90 * i + 4, 130 + 90 * j + 85])
            assert r == 255 and b == g, (i, j, (b, g, r))
            assert abs(g - 255 * (1 - share[i, j])) <= 1, (i, j, g)
    big = ConfusionMatrix(40).update(np.arange(40), np.arange(40))
    assert cv2.imread(str(big.save_png(tmp_path / "big.png"))) is not None


# ---------------------------------------------------------------------------- GraspTally


def test_grasp_tally_counts_grasps_and_their_distance_to_the_true_outer_edge():
    from graspsel.examples import collar_example
    from graspsel.metrics import GraspTally

    s = collar_example((240, 320))
    t = GraspTally(radius=3)
    t.update(s.mask, s.mask, s.depth, s.camera, T_base_camera=s.T_base_camera, depth_scale=0.001)
    assert t.to_dict() == {"frames": 1, "two_grasps": 1, "two_grasps_rate": 1.0,
                           "two_grasps_on_labels": 1, "grasps": 2, "near_true_outer_edge": 2,
                           "near_true_outer_edge_rate": 1.0, "radius_px": 3}
    # A prediction without outer edge gives no grasp; the labels still allow two.
    no_outer = np.where(s.mask == 1, 3, s.mask).astype(np.uint8)
    t.update(no_outer, s.mask, s.depth, s.camera, depth_scale=0.001)
    # A prediction shifted 40 px right: two grasps, counted near the labelled outer edge only
    # where a direct look at the labels says so.
    shifted = np.zeros_like(s.mask)
    shifted[:, 40:] = s.mask[:, :-40]
    t.update(shifted, s.mask, s.depth, s.camera, depth_scale=0.001)
    import graspsel

    expect_near = 0
    for g in graspsel.select(shifted, s.depth, camera=s.camera, depth_scale=0.001):
        u, v = g.pixel
        expect_near += bool((s.mask[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4] == 1).any())
    d = t.to_dict()
    assert d["frames"] == 3 and d["two_grasps"] == 2 and d["two_grasps_on_labels"] == 3
    assert d["grasps"] == 4 and d["near_true_outer_edge"] == 2 + expect_near
    assert expect_near < 2  # the shift moved at least one grasp off the true band
    with pytest.raises(ValueError, match="shape"):
        t.update(s.mask[:10], s.mask, s.depth, s.camera, depth_scale=0.001)
    with pytest.raises(ValueError, match="radius"):
        GraspTally(radius=-1)
    assert GraspTally().to_dict()["two_grasps_rate"] is None
