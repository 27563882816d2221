"""Bad input to the grasp API raises a clear error naming the argument, never a crash."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import graspsel
from graspsel.examples import collar_example

SCENE = collar_example((60, 80))
CAM = graspsel.Camera(500.0, 500.0, 40.0, 30.0)


def call(**overrides):
    kw = dict(mask=SCENE.mask, depth=SCENE.depth)
    kw.update(overrides)
    return graspsel.select(kw.pop("mask"), kw.pop("depth"), **kw)


@pytest.mark.parametrize(
    ("overrides", "exc", "arg"),
    [
        ({"mask": SCENE.mask[None]}, graspsel.InputError, "mask"),
        ({"mask": SCENE.mask[0]}, graspsel.InputError, "mask"),
        ({"depth": SCENE.depth[:, :-1]}, graspsel.InputError, "depth"),
        ({"depth": np.dstack([SCENE.depth] * 3)}, graspsel.InputError, "depth"),
        ({"mask": SCENE.mask.astype(np.float32)}, TypeError, "mask"),
        ({"mask": SCENE.mask.astype(bool)}, TypeError, "mask"),
        ({"depth": SCENE.depth.astype(np.int32)}, TypeError, "depth"),
        ({"depth": SCENE.depth.astype(">u2")}, TypeError, "depth"),
        ({"mask": SCENE.mask.tolist()}, TypeError, "mask"),
        ({"radius": -1}, graspsel.InputError, "radius"),
        ({"min_neighbours": -3}, graspsel.InputError, "min_neighbours"),
        ({"flatness": "flat"}, graspsel.InputError, "flatness"),
        ({"depth_scale": 0.0}, graspsel.InputError, "depth_scale"),
        ({"depth_scale": float("nan")}, graspsel.InputError, "depth_scale"),
        ({"outer_label": 300}, graspsel.InputError, "outer_label"),
        ({"inner_label": 1}, graspsel.InputError, "inner_label"),
        ({"T_base_camera": np.eye(4)}, graspsel.InputError, "camera"),
        ({"camera": CAM, "T_base_camera": np.eye(3)}, graspsel.InputError, "T_base_camera"),
        ({"camera": CAM, "T_base_camera": np.diag([2.0, 1, 1, 1])}, graspsel.InputError,
         "T_base_camera"),
        ({"camera": CAM, "T_base_camera": np.diag([1.0, 1, -1, 1])}, graspsel.InputError,
         "T_base_camera"),
        ({"camera": CAM, "T_base_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                           [0.1, 0, 0, 1]]}, graspsel.InputError,
         "T_base_camera"),
        ({"camera": CAM, "T_base_camera": "eye"}, graspsel.InputError, "T_base_camera"),
        ({"camera": "not a camera"}, TypeError, "camera"),
        ({"radius": 3.5}, TypeError, "radius"),
        ({"depth_scale": "1mm"}, TypeError, "depth_scale"),
        ({"flatness": 3}, TypeError, "flatness"),
        ({"outer_label": 2**70}, graspsel.InputError, "outer_label"),
    ],
)
def test_bad_select_arguments_name_the_argument(overrides, exc, arg):
    with pytest.raises(exc) as info:
        call(**overrides)
    assert arg in str(info.value)
    if exc is graspsel.InputError:
        assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("kwargs", "arg"),
    [
        ({"fx": 0.0, "fy": 1.0, "cx": 0.0, "cy": 0.0}, "fx"),
        ({"fx": 1.0, "fy": -1.0, "cx": 0.0, "cy": 0.0}, "fy"),
        ({"fx": float("nan"), "fy": 1.0, "cx": 0.0, "cy": 0.0}, "fx"),
        ({"fx": 1.0, "fy": 1.0, "cx": float("inf"), "cy": 0.0}, "cx"),
    ],
)
def test_bad_camera_names_the_intrinsic(kwargs, arg):
    with pytest.raises(graspsel.InputError, match=arg):
        graspsel.Camera(**kwargs)


def test_bad_intrinsic_matrix():
    with pytest.raises(graspsel.InputError, match="K"):
        graspsel.Camera.from_matrix(np.eye(4))
    with pytest.raises(graspsel.InputError, match="K"):
        graspsel.Camera.from_matrix([[500, 1, 320], [0, 500, 240], [0, 0, 1]])


def test_flatness_map_errors():
    with pytest.raises(graspsel.InputError, match="radius"):
        graspsel.flatness_map(SCENE.mask, radius=-2)
    with pytest.raises(TypeError, match="mask"):
        graspsel.flatness_map(SCENE.mask.astype(np.float64))


def test_odd_but_valid_inputs_do_not_fail():
    # Enormous radius: summed-area tables keep it O(pixels).
    assert len(call(radius=10**6, min_neighbours=0)) == 2
    # All-NaN depth: nothing has depth, so no grasp; not an error.
    assert call(depth=np.full(SCENE.mask.shape, np.nan)) == []
    # Negative and infinite depths count as missing.
    assert call(depth=np.full(SCENE.mask.shape, -1.0)) == []
    assert call(depth=np.full(SCENE.mask.shape, np.inf, np.float32)) == []
    assert call(mask=np.zeros((0, 0), np.uint8), depth=np.zeros((0, 0), np.uint16)) == []


DTYPES_MASK = st.sampled_from([np.uint8, np.int16, np.uint32, np.int64, np.float32, bool])
DTYPES_DEPTH = st.sampled_from([np.uint16, np.uint32, np.float32, np.float64, np.int32])


@settings(max_examples=300, deadline=None)
@given(
    mask=st.one_of(
        hnp.arrays(DTYPES_MASK, hnp.array_shapes(min_dims=1, max_dims=3, max_side=20)),
        hnp.arrays(np.uint8, hnp.array_shapes(min_dims=2, max_dims=2, max_side=40),
                   elements=st.integers(0, 3)),
    ),
    depth=hnp.arrays(DTYPES_DEPTH, hnp.array_shapes(min_dims=1, max_dims=3, max_side=40)),
    radius=st.integers(-2, 50),
    depth_scale=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
    use_camera=st.booleans(),
)
def test_fuzz_select_returns_grasps_or_raises_value_or_type_error(mask, depth, radius,
                                                                  depth_scale, use_camera):
    if mask.ndim == 2 and depth.ndim == 2 and mask.shape != depth.shape:
        # Make matching shapes common enough to exercise the core, not only the checks.
        depth = np.resize(depth, mask.shape)
    try:
        grasps = graspsel.select(mask, depth, radius=radius, depth_scale=depth_scale,
                                 camera=CAM if use_camera else None)
    except (ValueError, TypeError):
        return
    assert len(grasps) <= 2
    for g in grasps:
        u, v = g.pixel
        assert mask[v, u] == 1
        assert np.isfinite(g.depth) and g.depth > 0
        if use_camera:
            assert np.isfinite(g.pose).all()


def test_pathological_masks_finish():
    # A lone inner pixel under a sea of outer pixels, and a checkerboard of the two: both are
    # linear-time for the distance transform, where a search around each pixel is quadratic.
    lone = np.ones((1500, 1500), np.uint8)
    lone[-1, 0] = 2
    depth = np.full(lone.shape, 1000, np.uint16)
    grasps = graspsel.select(lone, depth, radius=2)
    assert [g.side for g in grasps] == ["left", "right"]
    checker = (np.indices((800, 800)).sum(axis=0) % 2 + 1).astype(np.uint8)
    assert len(graspsel.select(checker, depth[:800, :800])) == 2
