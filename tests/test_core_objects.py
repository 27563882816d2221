"""The core's objects as values: pickle, deepcopy, equality, hashing, and InputError's .arg."""

from __future__ import annotations

import copy
import multiprocessing
import pickle

import numpy as np
import pytest

import graspsel
from graspsel.examples import collar_example

SCENE = collar_example((120, 160))


def _raise_input_error(_: int) -> None:
    graspsel.select(SCENE.mask, SCENE.depth, depth_scale=-1.0)


def test_input_error_is_graspsels_carries_arg_and_pickles():
    with pytest.raises(graspsel.InputError) as info:
        graspsel.select(SCENE.mask, SCENE.depth, radius=-1)
    err = info.value
    assert type(err).__module__ == "graspsel"
    assert graspsel.InputError.__qualname__ == "InputError"
    assert err.arg == "radius"
    assert str(err).startswith("radius: ")
    for back in (pickle.loads(pickle.dumps(err)), copy.deepcopy(err)):
        assert type(back) is graspsel.InputError
        assert str(back) == str(err) and back.arg == "radius"


@pytest.mark.parametrize(
    ("call", "arg"),
    [
        (lambda: graspsel.Camera(0.0, 1.0, 0.0, 0.0), "fx"),
        (lambda: graspsel.Camera.from_matrix(np.eye(4)), "K"),
        (lambda: graspsel.select(SCENE.mask[None], SCENE.depth), "mask"),
        (lambda: graspsel.select(SCENE.mask, SCENE.depth[:, :-1]), "depth"),
        (lambda: graspsel.select(SCENE.mask, SCENE.depth, outer_label=300), "outer_label"),
        (lambda: graspsel.flatness_map(SCENE.mask, flatness="flat"), "flatness"),
        (lambda: graspsel.grasp_at(SCENE.depth, 500, 0, (1.0, 0.0)), "u"),
    ],
)
def test_every_input_error_names_its_argument_in_arg(call, arg):
    with pytest.raises(graspsel.InputError) as info:
        call()
    assert info.value.arg == arg
    assert str(info.value).startswith(f"{arg}: ")


def test_input_error_raised_in_a_worker_reaches_the_parent_intact():
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool, pytest.raises(graspsel.InputError) as info:
        pool.map(_raise_input_error, [0])
    assert info.value.arg == "depth_scale"
    assert "depth_scale" in str(info.value)


def test_camera_is_a_hashable_value():
    a = graspsel.Camera(500.0, 501.0, 320.0, 240.0)
    b = graspsel.Camera(500.0, 501.0, 320.0, 240.0)
    c = graspsel.Camera(500.0, 501.0, 320.0, 241.0)
    assert a == b and a is not b and a != c
    assert hash(a) == hash(b)
    assert len({a, b, c}) == 2
    assert {a: 1}[b] == 1
    # -0.0 == 0.0, so they must hash alike.
    assert hash(graspsel.Camera(1.0, 1.0, 0.0, -0.0)) == hash(graspsel.Camera(1.0, 1.0, 0.0, 0.0))
    for back in (pickle.loads(pickle.dumps(a)), copy.deepcopy(a), copy.copy(a)):
        assert back == a and hash(back) == hash(a)
    assert a != "not a camera"


def test_grasps_and_selections_round_trip_by_value():
    report = graspsel.select_report(SCENE.mask, SCENE.depth, camera=SCENE.camera)
    assert len(report.grasps) == 2
    for proto in (2, pickle.HIGHEST_PROTOCOL):
        back = pickle.loads(pickle.dumps(report, protocol=proto))
        assert back == report and back is not report
        assert back.to_dict() == report.to_dict()
        assert back.work == report.work
    assert copy.deepcopy(report) == report
    left, right = report.grasps
    assert left == graspsel.select_report(SCENE.mask, SCENE.depth, camera=SCENE.camera).grasps[0]
    assert left != right
    for g in report.grasps:
        for back in (pickle.loads(pickle.dumps(g)), copy.deepcopy(g)):
            assert back == g
            assert back.to_dict() == g.to_dict()
            np.testing.assert_array_equal(back.pose, g.pose)
    # Without a pose, and from grasp_at (NaN flatness equals itself).
    no_pose = graspsel.select(SCENE.mask, SCENE.depth)[0]
    assert pickle.loads(pickle.dumps(no_pose)) == no_pose and no_pose != left
    at = graspsel.grasp_at(SCENE.depth, *left.pixel, left.direction, camera=SCENE.camera)
    assert np.isnan(at.flatness) and pickle.loads(pickle.dumps(at)) == at
    assert at.to_dict()["flatness"] is None
    with pytest.raises(TypeError):
        hash(left)


def test_empty_selection_round_trips():
    report = graspsel.select_report(np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.uint16))
    assert report.centre is None
    assert pickle.loads(pickle.dumps(report)) == report
