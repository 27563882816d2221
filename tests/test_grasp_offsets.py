"""benchmarks/grasp_offsets.py: where grasps land against the true collar, on hand-made
labels and trial lines."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")

from benchmarks.grasp_offsets import distance_bin, grasp_places, tabulate


def _label() -> np.ndarray:
    m = np.full((20, 40), 3, np.uint8)  # cloth
    m[:5] = 0  # background above
    m[5:8, :] = 1  # a 3-px outer-edge band, rows 5-7
    m[8:11, :] = 2  # the inner edge under it
    return m


def test_grasp_places_name_the_true_class_and_the_distance_to_the_outer_edge():
    label = _label()
    # (u, v, du, dv) as the trial lines hold them; u is the column.
    grasps = [(10, 6, 0, 1), (10, 9, 0, 1), (10, 4, 0, 1), (10, 12, 0, 1), (10, 15, 0, 1)]
    assert grasp_places(label, grasps) == [
        ("outer_edge", "on the edge"), ("inner_edge", "1-2 px"), ("background", "1-2 px"),
        ("cloth", "3-5 px"), ("cloth", "over 5 px")]
    with pytest.raises(ValueError, match="outside the 40x20 label"):
        grasp_places(label, [(40, 3)])


def test_distance_bins_are_closed_above():
    assert [distance_bin(d) for d in (0, 1, 2.5, 2.6, 5.5, 5.6, 100)] == [
        "on the edge", "1-2 px", "1-2 px", "3-5 px", "3-5 px", "over 5 px", "over 5 px"]
    with pytest.raises(ValueError, match="non-negative"):
        distance_bin(float("nan"))


def test_tabulate_counts_held_grasps_per_place_and_trials_with_both_on_the_edge():
    label = _label()

    def trial(success, held):
        return {"success": success, "held": held}

    lines = {
        0: {"grasps": [(5, 6), (30, 6)], "trial": trial(True, [True, True])},
        1: {"grasps": [(5, 6), (30, 15)], "trial": trial(False, [True, False])},
        2: {"grasps": [(5, 6)], "trial": trial(False, [False, False])},  # one grasp: not counted
        3: {"grasps": [], "trial": None},
        4: {"grasps": [(6, 7), (31, 5)], "trial": trial(False, [True, False])},
    }
    t = tabulate(lines, lambda i: label)
    assert t["trials"] == 3 and t["success"] == 1
    assert t["both_on_edge"] == {"n": 2, "success": 1}
    assert t["places"] == {"outer_edge, on the edge": {"grasps": 5, "held": 4},
                           "cloth, over 5 px": {"grasps": 1, "held": 0}}
    assert list(t["places"]) == ["outer_edge, on the edge", "cloth, over 5 px"]  # class order


def test_trials_counts_only_the_first_scenes(tmp_path, monkeypatch, capsys):
    import json

    import benchmarks.grasp_offsets as go

    pytest.importorskip("torch")  # the runner module imports the model stack
    import experiments as ex

    label = _label()
    lines = {0: {"grasps": [(5, 6), (30, 6)], "trial": {"success": True, "held": [True, True]}},
             1: {"grasps": [(5, 6), (30, 15)], "trial": {"success": False,
                                                         "held": [True, False]}}}
    monkeypatch.setattr(ex, "row_lines", lambda *a, **k: (dict(lines), None))
    monkeypatch.setattr(ex, "load_scene", lambda i, size, cache: type("S", (), {"label": label}))
    assert go.main(["V-select", "--out", str(tmp_path), "--trials", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["V-select"]["trials"] == 1
    assert go.main(["V-select", "--out", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out)["V-select"]["trials"] == 2
    with pytest.raises(SystemExit):
        go.main(["V-select", "--trials", "0"])
