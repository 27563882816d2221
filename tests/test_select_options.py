"""select's options beyond the paper through the bindings: top_k ranked candidates per side and
a minimum separation between the two grasps, checked against a literal reading in NumPy."""

from __future__ import annotations

import copy
import json
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graspsel
from graspsel.examples import collar_example


def ranked(mask: np.ndarray, depth: np.ndarray, **kw) -> dict[str, list[tuple[int, int, int]]]:
    """Per side, (quantised F, row, column) of every candidate with a valid 4-neighbour depth,
    ranked, from flatness_map and the depth image alone."""
    f = graspsel.flatness_map(mask, **kw)
    collar = np.argwhere((mask == 1) | (mask == 2))
    centre_u = collar[:, 1].mean()
    h, w = mask.shape
    valid = np.zeros((h + 2, w + 2), bool)
    valid[1:-1, 1:-1] = depth > 0
    has = valid[:-2, 1:-1] | valid[2:, 1:-1] | valid[1:-1, :-2] | valid[1:-1, 2:]
    out: dict[str, list[tuple[int, int, int]]] = {"left": [], "right": []}
    for r, c in np.argwhere(~np.isnan(f) & has):
        side = "left" if c < centre_u else "right"
        out[side].append((round(f[r, c] / graspsel.FLATNESS_RESOLUTION), int(r), int(c)))
    for v in out.values():
        v.sort()
    return out


def pixels(grasps: list[graspsel.Grasp]) -> list[tuple[int, int]]:
    return [(g.pixel[1], g.pixel[0]) for g in grasps]


@pytest.fixture(scope="module")
def scene():
    ex = collar_example((120, 160), seed=3)
    return ex.mask, ex.depth


def test_defaults_are_unchanged_and_top_k_does_not_change_the_grasps(scene):
    mask, depth = scene
    plain = graspsel.select_report(mask, depth)
    same = graspsel.select_report(mask, depth, top_k=1, min_separation=0)
    assert plain == same
    assert (plain.top_k, plain.min_separation) == (1, 0)
    assert plain.left_candidates == plain.grasps[:1]
    assert plain.right_candidates == plain.grasps[1:]
    assert "left_candidates" not in plain.to_dict()
    assert graspsel.select(mask, depth, top_k=7) == plain.grasps


def test_top_k_ranks_each_sides_candidates_as_a_literal_reading_does(scene):
    mask, depth = scene
    rep = graspsel.select_report(mask, depth, top_k=5)
    want = ranked(mask, depth)
    for side in ("left", "right"):
        got = rep.candidates(side)
        assert len(got) == 5
        assert pixels(got) == [(r, c) for _, r, c in want[side][:5]]
        assert all(g.side == side for g in got)
        assert got[0] in rep.grasps
        keys = [round(g.flatness / graspsel.FLATNESS_RESOLUTION) for g in got]
        assert keys == sorted(keys)
    assert rep.left_candidates == rep.candidates("left")
    d = rep.to_dict()
    assert [c["pixel"] for c in d["right_candidates"]] == [g.pixel for g in rep.right_candidates]
    json.dumps(d, allow_nan=False)


def test_top_k_larger_than_the_candidates_lists_them_all():
    mask = np.zeros((20, 30), np.uint8)
    mask[5, 3:9] = 1
    mask[6, 3:9] = 2
    mask[5, 20:26] = 1
    mask[6, 20:26] = 2
    depth = np.full(mask.shape, 800, np.uint16)
    rep = graspsel.select_report(mask, depth, radius=1, top_k=1000)
    want = ranked(mask, depth, radius=1)
    assert pixels(rep.left_candidates) == [(r, c) for _, r, c in want["left"]]
    assert pixels(rep.right_candidates) == [(r, c) for _, r, c in want["right"]]
    assert rep.left["candidates"] == len(rep.left_candidates)


def literal_pair(want, sep):
    """The allowed left/right pair with the smallest (sum of quantised F, left, right)."""
    best = None
    for a in want["left"]:
        for b in want["right"]:
            if (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2 >= sep * sep:
                key = (a[0] + b[0], a, b)
                best = key if best is None or key < best else best
    return best


@pytest.mark.parametrize("sep", [1, 20, 45, 62])
def test_min_separation_gives_the_literal_best_pair_and_filters_the_lists(scene, sep):
    mask, depth = scene
    rep = graspsel.select_report(mask, depth, min_separation=sep, top_k=4)
    want = ranked(mask, depth)
    best = literal_pair(want, sep)
    assert best is not None
    _, a, b = best
    assert pixels(rep.grasps) == [(a[1], a[2]), (b[1], b[2])]
    (lu, lv), (ru, rv) = (g.pixel for g in rep.grasps)
    assert (lu - ru) ** 2 + (lv - rv) ** 2 >= sep * sep
    for side, other in (("left", rep.grasps[1]), ("right", rep.grasps[0])):
        ou, ov = other.pixel
        expect = [(r, c) for _, r, c in want[side]
                  if (c - ou) ** 2 + (r - ov) ** 2 >= sep * sep][:4]
        assert pixels(rep.candidates(side)) == expect
    assert rep.min_separation == sep and rep.to_dict()["min_separation"] == sep
    assert rep.work["pair_checks"] > 0


def test_min_separation_that_no_pair_reaches_gives_the_flatter_sides_grasp_alone(scene):
    mask, depth = scene
    rep = graspsel.select_report(mask, depth, min_separation=10_000, top_k=2)
    want = ranked(mask, depth)
    side = "left" if want["left"][0][0] <= want["right"][0][0] else "right"
    assert [g.side for g in rep.grasps] == [side]
    assert pixels(rep.candidates(side)) == [(r, c) for _, r, c in want[side][:2]]
    other = "right" if side == "left" else "left"
    assert rep.candidates(other) == []


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), sep=st.integers(1, 40), top_k=st.integers(1, 4))
def test_min_separation_on_random_small_collars(seed, sep, top_k):
    rng = np.random.default_rng(seed)
    mask = np.zeros((18, 26), np.uint8)
    for _ in range(int(rng.integers(2, 7))):
        r, c = rng.integers(0, 16), rng.integers(0, 24)
        mask[r:r + int(rng.integers(1, 5)), c:c + int(rng.integers(1, 8))] = rng.integers(1, 3)
    depth = np.where(rng.random(mask.shape) < 0.2, 0, 800).astype(np.uint16)
    rep = graspsel.select_report(mask, depth, radius=1, min_separation=sep, top_k=top_k)
    if not ((mask == 1).any() and (mask == 2).any()):
        assert rep.grasps == []
        return
    want = ranked(mask, depth, radius=1)
    best = literal_pair(want, sep)
    if best is not None:
        assert pixels(rep.grasps) == [best[1][1:], best[2][1:]]
    elif want["left"] and want["right"]:
        side = "left" if want["left"][0][0] <= want["right"][0][0] else "right"
        assert [(g.side, g.pixel[1], g.pixel[0]) for g in rep.grasps] == [
            (side, *want[side][0][1:])]
    else:
        expect = [(s, *want[s][0][1:]) for s in ("left", "right") if want[s]]
        assert [(g.side, g.pixel[1], g.pixel[0]) for g in rep.grasps] == expect


def test_selections_with_candidates_pickle_copy_and_compare_by_value(scene):
    mask, depth = scene
    cam = graspsel.Camera(525.0, 525.0, 80.0, 60.0)
    rep = graspsel.select_report(mask, depth, camera=cam, top_k=3, min_separation=30)
    for back in (pickle.loads(pickle.dumps(rep)), copy.deepcopy(rep)):
        assert back == rep
        assert back.left_candidates == rep.left_candidates
        assert (back.top_k, back.min_separation) == (3, 30)
        assert back.right_candidates[1].pose is not None
    assert rep != graspsel.select_report(mask, depth, camera=cam, top_k=2, min_separation=30)
    assert rep != graspsel.select_report(mask, depth, camera=cam, top_k=3)


@pytest.mark.parametrize(
    "kwargs, arg",
    [({"top_k": 0}, "top_k"), ({"top_k": -2}, "top_k"),
     ({"min_separation": -1}, "min_separation"),
     ({"min_separation": 1 << 30}, "min_separation"),
     ({"top_k": 1 << 70}, "top_k")],
)
def test_bad_values_raise_input_error_naming_the_argument(scene, kwargs, arg):
    mask, depth = scene
    for fn in (graspsel.select, graspsel.select_report):
        with pytest.raises(graspsel.InputError, match=rf"^{arg}: ") as e:
            fn(mask, depth, **kwargs)
        assert e.value.arg == arg


def test_bad_types_and_sides_raise(scene):
    mask, depth = scene
    with pytest.raises(TypeError, match=r"^top_k: expected an integer"):
        graspsel.select(mask, depth, top_k=2.5)
    with pytest.raises(TypeError, match=r"^min_separation: expected an integer"):
        graspsel.select(mask, depth, min_separation="10")
    rep = graspsel.select_report(mask, depth)
    with pytest.raises(graspsel.InputError, match=r"^side: ") as e:
        rep.candidates("up")
    assert e.value.arg == "side"
