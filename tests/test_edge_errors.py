"""benchmarks/edge_errors.py: the thin-band error counts, on hand-made masks."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")

from benchmarks.edge_errors import EdgeErrors


def _band(shift: int = 0) -> np.ndarray:
    m = np.full((20, 30), 3, np.uint8)  # cloth
    m[:4] = 0  # background above
    m[8 + shift:11 + shift, 5:25] = 1  # a 3-px band of the class
    return m


def test_a_one_pixel_shift_costs_iou_but_nothing_within_one_pixel():
    e = EdgeErrors(1, 4)
    e.update(_band(1), _band())
    r = e.result()
    assert r["iou"] == pytest.approx(40 / 80)  # 2 of 3 rows overlap: 40 px of 80 in the union
    assert r["within_1px"] == {"precision": 1.0, "recall": 1.0, "f1": 1.0}
    # The true band's top row went to cloth; the predicted band's bottom row is cloth truly.
    assert r["true_predicted_as"]["1"] == pytest.approx(2 / 3)
    assert r["true_predicted_as"]["3"] == pytest.approx(1 / 3)
    assert r["predicted_truly"]["3"] == pytest.approx(1 / 3)


def test_pieces_further_than_the_tolerance_count_as_missed_and_invented():
    e = EdgeErrors(1, 4, tolerances=(1, 3))
    pred = _band(3)  # shifted by 3: touching within 3 px, apart at 1 px
    e.update(pred, _band())
    r = e.result()
    assert r["iou"] == 0.0
    assert r["within_3px"]["f1"] == 1.0
    # At 1 px: only the rows 1 px apart count (the predicted top row against the true bottom).
    assert r["within_1px"]["precision"] == pytest.approx(1 / 3)
    assert r["within_1px"]["recall"] == pytest.approx(1 / 3)


def test_empty_predictions_and_ignored_pixels():
    e = EdgeErrors(1, 4)
    label = _band()
    label[:, :5] = 255  # ignored: a predicted band there counts for nothing
    pred = np.full_like(label, 3)
    pred[0:3, 0:5] = 1
    e.update(pred, label)
    r = e.result(["bg", "outer", "inner", "cloth"])
    assert r["iou"] == 0.0
    assert r["within_1px"]["precision"] is None and r["within_1px"]["recall"] == 0.0
    assert r["within_1px"]["f1"] is None
    assert r["true_predicted_as"]["cloth"] == 1.0


def test_invented_pixels_are_counted_by_probability_and_piece_size():
    e = EdgeErrors(1, 4)
    label = _band()
    pred = label.copy()
    pred[15:17, 2:4] = 1  # a 4-px island 5-6 rows below the band: invented
    prob = np.where(pred == 1, 0.95, 0.1).astype(np.float32)
    prob[15:17, 2:4] = 0.55
    prob[9, 5] = 1.0  # exactly 1: the last bin holds it
    e.update(pred, label, prob)
    r = e.result()["invented_beyond_3px"]
    assert r["pixels"] == 4 and r["of_predicted"] == 64
    area = {(b["from"], b["to"]): (b["predicted"], b["invented"]) for b in r["by_component_area"]}
    assert area[(0, 20)] == (4, 4) and area[(50, 100)] == (60, 0)
    prob_bins = {b["from"]: (b["predicted"], b["invented"]) for b in r["by_probability"]}
    assert prob_bins[0.5] == (4, 4) and prob_bins[0.9] == (60, 0)
    assert sum(v[0] for v in prob_bins.values()) == 64
    # Without probabilities: no probability breakdown, the rest the same.
    e2 = EdgeErrors(1, 4)
    e2.update(pred, label)
    assert e2.result()["invented_beyond_3px"]["by_probability"] is None
