"""graspsel.select and flatness_map through the bindings: exactness, dtypes, views, poses."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graspsel
from benchmarks.baselines import numpy_select
from graspsel.examples import collar_example


def brute_flatness(mask: np.ndarray, radius: int, min_n: int, circular: bool) -> np.ndarray:
    """SPEC §2.2-2.4 read literally, pixel by pixel."""
    h, w = mask.shape
    inner = [(r, c) for r in range(h) for c in range(w) if mask[r, c] == 2]
    out = np.full((h, w), np.nan)
    if not inner:
        return out

    def direction(r: int, c: int) -> tuple[float, float]:
        _, qr, qc = min(((r - a) ** 2 + (c - b) ** 2, a, b) for a, b in inner)
        du, dv = c - qc, r - qr
        length = np.hypot(du, dv)
        return du / length, dv / length

    for r in range(h):
        for c in range(w):
            if mask[r, c] != 1:
                continue
            dirs = [direction(rr, cc)
                    for rr in range(max(0, r - radius), min(h, r + radius + 1))
                    for cc in range(max(0, c - radius), min(w, c + radius + 1))
                    if mask[rr, cc] == 1]
            if len(dirs) - 1 < min_n:
                continue
            cs = np.array(dirs)
            mc, ms = cs[:, 0].mean(), cs[:, 1].mean()
            if circular:
                out[r, c] = max(1.0 - np.hypot(mc, ms), 0.0)
            else:
                out[r, c] = np.mean((cs[:, 0] * cs[:, 1] - ms * mc) ** 2)
    return out


@st.composite
def blob_masks(draw, max_side: int = 18):
    h = draw(st.integers(3, max_side))
    w = draw(st.integers(3, max_side))
    mask = np.zeros((h, w), np.uint8)
    for _ in range(draw(st.integers(1, 10))):
        r, c = draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))
        size = draw(st.integers(1, 4))
        mask[max(0, r - size):r + size, max(0, c - size):c + size] = draw(st.integers(0, 3))
    return mask


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mask=blob_masks(), radius=st.integers(0, 4), circular=st.booleans())
def test_flatness_map_equals_brute_force(mask, radius, circular):
    name = "circular" if circular else "paper"
    got = graspsel.flatness_map(mask, radius=radius, flatness=name)
    want = brute_flatness(mask, radius, 2 * radius, circular)
    np.testing.assert_allclose(got, want, atol=1e-9, rtol=0, equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(mask=blob_masks(), radius=st.integers(1, 3))
def test_select_agrees_with_the_independent_numpy_baseline(mask, radius):
    depth = np.full(mask.shape, 900, np.uint16)
    got = [(g.side, *g.pixel) for g in graspsel.select(mask, depth, radius=radius)]
    want = [(s, u, v) for s, u, v, _ in numpy_select.select_pixels(mask, depth, radius=radius)]
    assert got == want


@pytest.mark.parametrize("flatness", ["paper", "circular"])
def test_example_scene_matches_baseline_at_full_size(flatness):
    scene = collar_example((480, 640))
    got = graspsel.select(scene.mask, scene.depth, flatness=flatness)
    want = numpy_select.select_pixels(scene.mask, scene.depth, flatness=flatness)
    assert [(g.side, *g.pixel) for g in got] == [(s, u, v) for s, u, v, _ in want]
    fm = graspsel.flatness_map(scene.mask, flatness=flatness)
    np.testing.assert_allclose(fm, numpy_select.flatness_map(scene.mask, flatness=flatness),
                               atol=1e-9, equal_nan=True)


def test_grasps_lie_on_outer_edge_left_first_with_unit_directions():
    scene = collar_example()
    grasps = graspsel.select(scene.mask, scene.depth, camera=scene.camera)
    assert [g.side for g in grasps] == ["left", "right"]
    report = graspsel.select_report(scene.mask, scene.depth)
    centre_u = report.centre[0]
    for g in grasps:
        u, v = g.pixel
        assert scene.mask[v, u] == 1
        assert (u < centre_u) == (g.side == "left")
        assert np.hypot(*g.direction) == pytest.approx(1.0, abs=1e-12)
        assert 0.7 < g.depth < 0.9


def test_pose_follows_spec_section_3():
    scene = collar_example()
    cam = scene.camera
    yaw = np.deg2rad(30)
    t = np.eye(4)
    t[:3, :3] = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0],
                          [0, 0, 1]]) @ graspsel.default_T_base_camera()[:3, :3]
    t[:3, 3] = [0.1, -0.2, 0.9]
    for g in graspsel.select(scene.mask, scene.depth, camera=cam, T_base_camera=t):
        u, v = g.pixel
        z = g.depth
        p_cam = np.array([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z])
        np.testing.assert_allclose(g.point_camera, p_cam, atol=1e-12)
        np.testing.assert_allclose(g.point_base, t[:3, :3] @ p_cam + t[:3, 3], atol=1e-12)
        gb = t[:3, :3] @ np.array([*g.direction, 0.0])
        gb[0] = 0.0
        d = np.array([1.0, 0, 0]) * np.sqrt(0.5) + gb / np.linalg.norm(gb) * np.sqrt(0.5)
        np.testing.assert_allclose(g.approach, d, atol=1e-12)
        pose = g.pose
        r = pose[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(r[:, 2], d, atol=1e-12)
        np.testing.assert_allclose(pose[:3, 3], g.point_base, atol=1e-12)
        np.testing.assert_allclose(pose[3], [0, 0, 0, 1])
        x, y, zq, w = g.quaternion
        # Rotation matrix of the quaternion equals the pose's rotation.
        q = np.array([[1 - 2 * (y * y + zq * zq), 2 * (x * y - zq * w), 2 * (x * zq + y * w)],
                      [2 * (x * y + zq * w), 1 - 2 * (x * x + zq * zq), 2 * (y * zq - x * w)],
                      [2 * (x * zq - y * w), 2 * (y * zq + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(q, r, atol=1e-12)


@pytest.mark.parametrize("mask_dtype", [np.uint8, np.int8, np.uint16, np.int16, np.uint32,
                                        np.int32, np.uint64, np.int64])
@pytest.mark.parametrize("depth_kind", ["uint16", "uint32", "float32", "float64"])
def test_every_supported_dtype_gives_the_same_grasps(mask_dtype, depth_kind):
    scene = collar_example((120, 160))
    want = [(g.side, g.pixel) for g in graspsel.select(scene.mask, scene.depth)]
    depth = scene.depth.astype(depth_kind)
    if depth_kind.startswith("float"):
        depth = depth * np.asarray(0.001, dtype=depth_kind)
    grasps = graspsel.select(scene.mask.astype(mask_dtype), depth)
    assert [(g.side, g.pixel) for g in grasps] == want
    assert all(abs(g.depth - 0.8) < 0.05 for g in grasps)


def test_strided_and_flipped_views_equal_their_copies():
    scene = collar_example((240, 320))
    big_mask = np.zeros((480, 640), np.uint8)
    big_mask[::2, ::2] = scene.mask
    big_depth = np.zeros((480, 640), np.uint16)
    big_depth[::2, ::2] = scene.depth
    view = graspsel.select(big_mask[::2, ::2], big_depth[::2, ::2])
    copy = graspsel.select(scene.mask.copy(), scene.depth.copy())
    assert [g.to_dict() for g in view] == [g.to_dict() for g in copy]
    flipped = graspsel.select(scene.mask[:, ::-1], scene.depth[:, ::-1])
    flipped_copy = graspsel.select(np.ascontiguousarray(scene.mask[:, ::-1]),
                                   np.ascontiguousarray(scene.depth[:, ::-1]))
    assert [g.to_dict() for g in flipped] == [g.to_dict() for g in flipped_copy]
    fortran = graspsel.select(np.asfortranarray(scene.mask), np.asfortranarray(scene.depth))
    assert [g.to_dict() for g in fortran] == [g.to_dict() for g in copy]


def test_labels_and_depth_scale_are_honoured():
    scene = collar_example((120, 160))
    relabelled = np.choose(scene.mask, [0, 7, 9, 3]).astype(np.int32)
    a = graspsel.select(scene.mask, scene.depth)
    b = graspsel.select(relabelled, scene.depth, outer_label=7, inner_label=9)
    assert [g.pixel for g in a] == [g.pixel for g in b]
    tenth_mm = scene.depth.astype(np.uint32) * 10
    c = graspsel.select(scene.mask, tenth_mm, depth_scale=0.0001)
    assert [g.depth for g in c] == pytest.approx([g.depth for g in a])


def test_missing_depth_is_reported_per_side():
    scene = collar_example((120, 160))
    depth = scene.depth.copy()
    report = graspsel.select_report(scene.mask, depth)
    centre_u = int(np.floor(report.centre[0]))
    depth[:, : centre_u + 2] = 0
    report = graspsel.select_report(scene.mask, depth)
    assert report.left["candidates"] == 0
    assert report.left["skipped_no_depth"] > 0
    assert [g.side for g in report.grasps] == ["right"]


def test_empty_collar_gives_no_grasps():
    depth = np.full((10, 10), 800, np.uint16)
    for mask in (np.zeros((10, 10), np.uint8), np.full((10, 10), 1, np.uint8),
                 np.full((10, 10), 2, np.uint8), np.full((10, 10), 3, np.uint8)):
        assert graspsel.select(mask, depth) == []
    assert graspsel.select(np.ones((1, 1), np.uint8), np.zeros((1, 1), np.float32)) == []


def test_grasp_is_immutable_readable_and_serialisable():
    scene = collar_example((120, 160))
    g = graspsel.select(scene.mask, scene.depth, camera=scene.camera)[0]
    with pytest.raises(AttributeError):
        g.side = "right"  # type: ignore[misc]
    assert repr(g).startswith("Grasp(side='left', pixel=(")
    d = json.loads(json.dumps(g.to_dict()))
    assert d["side"] == "left" and len(d["pose"]) == 4 and len(d["quaternion"]) == 4
    no_cam = graspsel.select(scene.mask, scene.depth)[0]
    assert no_cam.pose is None and no_cam.point_base is None
    assert "pose" not in no_cam.to_dict()


def test_camera_constructors_agree_and_pickle():
    import pickle

    a = graspsel.Camera(fx=500.0, fy=501.0, cx=320.0, cy=240.0)
    b = graspsel.Camera.from_matrix([[500.0, 0, 320.0], [0, 501.0, 240.0], [0, 0, 1]])
    assert a == b
    assert pickle.loads(pickle.dumps(a)) == a
    np.testing.assert_array_equal(a.matrix(), [[500, 0, 320], [0, 501, 240], [0, 0, 1]])
    assert repr(a) == "Camera(fx=500.0, fy=501.0, cx=320.0, cy=240.0)"


def test_large_radius_uses_tables_and_still_matches_baseline():
    scene = collar_example((120, 160))
    for radius in (8, 12):
        got = graspsel.flatness_map(scene.mask, radius=radius)
        want = numpy_select.flatness_map(scene.mask, radius=radius)
        np.testing.assert_allclose(got, want, atol=1e-9, equal_nan=True)


def with_strays(mask: np.ndarray, count: int, seed: int) -> np.ndarray:
    """`mask` with stray blobs of both classes all over the image."""
    rng = np.random.default_rng(seed)
    out = mask.copy()
    h, w = mask.shape
    for _ in range(count):
        r, c = rng.integers(0, h - 3), rng.integers(0, w - 3)
        out[r:r + rng.integers(1, 4), c:c + rng.integers(1, 4)] = rng.integers(1, 3)
    return out


@pytest.mark.parametrize("strays", [0, 30, 300])
def test_masks_with_stray_blobs_match_the_baseline(strays):
    # Strays far from every inner pixel take the nearest-pixel step's second try and its
    # coarse grid; the answers must stay exact.
    scene = collar_example((240, 320))
    mask = with_strays(scene.mask, strays, seed=strays)
    got = graspsel.select(mask, scene.depth)
    want = numpy_select.select_pixels(mask, scene.depth)
    assert [(g.side, *g.pixel) for g in got] == [(s, u, v) for s, u, v, _ in want]
    for flatness in ("paper", "circular"):
        np.testing.assert_allclose(graspsel.flatness_map(mask, flatness=flatness),
                                   numpy_select.flatness_map(mask, flatness=flatness),
                                   atol=1e-9, equal_nan=True)


def test_grasp_at_rebuilds_selects_grasps():
    scene = collar_example((120, 160))
    t = graspsel.default_T_base_camera()
    for g in graspsel.select(scene.mask, scene.depth, camera=scene.camera, T_base_camera=t):
        at = graspsel.grasp_at(scene.depth, *g.pixel, np.array(g.direction) * 2.5,
                               camera=scene.camera, T_base_camera=t, side=g.side)
        assert at.to_dict()["flatness"] is None and np.isnan(at.flatness)
        assert (at.side, at.pixel, at.depth) == (g.side, g.pixel, g.depth)
        for key in ("direction", "point_camera", "point_base", "approach", "pose",
                    "quaternion"):
            np.testing.assert_allclose(getattr(at, key), getattr(g, key), atol=1e-12,
                                       err_msg=key)
    # Without a camera: no pose; millimetres by default, metres for float depth.
    u, v = 80, 40
    mm = np.full((120, 160), 750, np.uint16)
    assert graspsel.grasp_at(mm, u, v, (0.0, -1.0)).depth == pytest.approx(0.75)
    assert graspsel.grasp_at(mm, u, v, (0.0, -1.0), depth_scale=0.0001).depth == pytest.approx(
        0.075)
    metres = mm.astype(np.float32) / 1000
    g = graspsel.grasp_at(metres, u, v, (0.0, -1.0), side="right")
    assert g.depth == pytest.approx(0.75) and g.pose is None and g.side == "right"
    assert g.direction == (0.0, -1.0)


def test_grasp_at_searches_for_depth_only_within_its_radius():
    depth = np.full((50, 60), 800, np.uint16)
    depth[20:31, 25:36] = 0  # an 11x11 hole centred on (30, 25)
    assert graspsel.grasp_at(depth, 30, 25, (1.0, 0.0)) is None
    assert graspsel.grasp_at(depth, 30, 25, (1.0, 0.0), search_radius=5) is None
    depth[19, 30] = 600  # 6 above
    depth[25, 24] = 900  # 6 left: same distance, larger row, so the one above wins
    g = graspsel.grasp_at(depth, 30, 25, (1.0, 0.0), search_radius=6)
    assert g.depth == pytest.approx(0.6) and g.pixel == (30, 25)
    depth[19, 30] = 0
    assert graspsel.grasp_at(depth, 30, 25, (1.0, 0.0), search_radius=6).depth == pytest.approx(
        0.9)


@pytest.mark.parametrize(
    ("kwargs", "exc", "arg"),
    [
        ({"u": 60}, graspsel.InputError, "u"),
        ({"v": -1}, graspsel.InputError, "v"),
        ({"u": 1.5}, TypeError, "u"),
        ({"direction": (0.0, 0.0)}, graspsel.InputError, "direction"),
        ({"direction": (1.0, 0.0, 0.0)}, graspsel.InputError, "direction"),
        ({"direction": "up"}, TypeError, "direction"),
        ({"side": "middle"}, graspsel.InputError, "side"),
        ({"search_radius": -1}, graspsel.InputError, "search_radius"),
        ({"depth_scale": 0.0}, graspsel.InputError, "depth_scale"),
        ({"T_base_camera": np.eye(4)}, graspsel.InputError, "camera"),
        ({"radius": 3}, TypeError, "radius"),
    ],
)
def test_grasp_at_names_bad_arguments(kwargs, exc, arg):
    call = {"depth": np.full((50, 60), 800, np.uint16), "u": 10, "v": 10,
            "direction": (1.0, 0.0)}
    call.update(kwargs)
    with pytest.raises(exc, match=arg):
        graspsel.grasp_at(call.pop("depth"), call.pop("u"), call.pop("v"), call.pop("direction"),
                          **call)
