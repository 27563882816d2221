"""HHA encoder: geometry on a synthetic room with known gravity, holes, bad input, and the
correlation with the published HHA image of the real NYUDv2 frame."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from graspsel.data import hha as hha_mod  # noqa: E402
from graspsel.data.hha import gravity_direction, hha, surface_normals  # noqa: E402

NYU_K = (518.8579, 519.4696, 325.5824, 253.7362)


def _room(h=120, w=160, pitch_deg=25.0, roll_deg=6.0, cam_height=1.4, wall=3.0):
    """Depth (metres) of a floor and a wall seen by a camera pitched down and rolled, with the
    true down direction in the camera frame and the per-pixel surface ids (0 floor, 1 wall)."""
    fx = fy = 130.0
    cx, cy = (w - 1) / 2, (h - 1) / 2
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    down = np.array([0.0, np.cos(p), np.sin(p)])  # pitched: the optical axis leans to the floor
    rot = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    down = rot @ down
    fwd = np.array([0.0, 0.0, 1.0]) - down[2] * down
    fwd /= np.linalg.norm(fwd)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones((h, w))], -1)
    with np.errstate(divide="ignore"):
        t_floor = cam_height / (rays @ down)
        t_wall = wall / (rays @ fwd)
    t_floor[t_floor <= 0] = np.inf
    t_wall[t_wall <= 0] = np.inf
    depth = np.minimum(t_floor, t_wall)
    surface = (t_wall < t_floor).astype(int)
    return depth, (fx, fy, cx, cy), down, surface, rays


def _interior(surface, which, margin=5):
    m = (surface == which).astype(np.uint8)
    return cv2.erode(m, np.ones((2 * margin + 1,) * 2, np.uint8)).astype(bool)


def test_room_geometry_matches_the_encoding():
    depth, K, down, surface, rays = _room()
    est = gravity_direction(depth, K)
    angle_err = np.degrees(np.arccos(np.clip(est @ down, -1, 1)))
    assert angle_err < 0.5, (est, down)

    out = hha(depth, K)
    assert out.shape == (*depth.shape, 3) and out.dtype == np.uint8
    floor, wall = _interior(surface, 0), _interior(surface, 1)
    assert floor.sum() > 500 and wall.sum() > 500
    # Channel 0: 310 / max(z, 1), rounded.
    np.testing.assert_array_equal(out[..., 0], np.clip(np.rint(310 / np.maximum(depth, 1)), 0,
                                                       255).astype(np.uint8))
    # Channel 1: centimetres above the lowest point (the floor): 0 on the floor, and on the
    # wall the height of the point above the floor plane.
    assert np.abs(out[..., 1][floor].astype(int)).max() <= 1
    pts = rays * depth[..., None]
    wall_cm = np.clip(np.rint(100 * (1.4 - pts @ down)), 0, 255)
    assert np.abs(out[..., 1][wall].astype(int) - wall_cm[wall]).max() <= 1
    # Channel 2: angle with the up direction + 38: 38 for the floor, 128 for the wall.
    assert np.abs(out[..., 2][floor].astype(int) - 38).max() <= 1
    assert np.abs(out[..., 2][wall].astype(int) - 128).max() <= 1


def test_given_gravity_is_used():
    depth, K, down, surface, _ = _room()
    out = hha(depth, K, gravity=-down)  # told "down" is up: floors now face down (218)
    assert np.abs(out[..., 2][_interior(surface, 0)].astype(int) - 218).max() <= 1


def test_normals_face_the_camera():
    depth, K, _, surface, rays = _room()
    n = surface_normals(depth, K)
    floor = _interior(surface, 0)
    assert np.allclose(np.linalg.norm(n[floor], axis=-1), 1.0)
    assert ((n * rays).sum(-1)[floor] < 0).all()


def test_holes_are_zero_and_do_not_disturb_their_neighbours():
    depth, K, down, surface, _ = _room()
    full = hha(depth, K)
    holed = depth.copy()
    holed[40:60, 30:70] = 0.0
    holed[80:85, 100:140] = np.nan
    out = hha(holed, K, gravity=down)
    hole = (holed == 0) | np.isnan(holed)
    assert (out[hole] == 0).all()
    # Away from the holes' rims (and from the floor/wall crease) nothing changes.
    far = ~cv2.dilate(hole.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    far &= _interior(surface, 0) | _interior(surface, 1)
    assert np.abs(out[far].astype(int) - full[far].astype(int)).max() <= 1
    # At a hole's rim the normal comes from the valid side of the window: still the floor's.
    rim = cv2.dilate(hole.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~hole
    rim &= _interior(surface, 0)
    assert rim.sum() > 20
    assert np.abs(out[..., 2][rim].astype(int) - 38).max() <= 1


def test_all_holes():
    out = hha(np.zeros((20, 30), np.float32), NYU_K)
    assert out.shape == (20, 30, 3) and not out.any()


def test_closed_form_solve_matches_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(500, 3, 3))
    m = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3)
    b = rng.normal(size=(500, 3))
    n = hha_mod._solve_symmetric(m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], m[:, 0, 1], m[:, 0, 2],
                                 m[:, 1, 2], [b[:, 0], b[:, 1], b[:, 2]])
    ref = np.linalg.solve(m, b[..., None])[..., 0]
    ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.abs((n * ref).sum(-1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)


@pytest.mark.parametrize(
    ("depth", "K", "exc", "words"),
    [
        (np.ones((4, 4), np.uint16), NYU_K, TypeError, "depth_m"),
        (np.ones((4, 4, 1)), NYU_K, ValueError, "depth_m"),
        (np.ones((4, 4)), np.eye(2), ValueError, "K"),
        (np.ones((4, 4)), (0.0, 1.0, 2.0, 2.0), ValueError, "K"),
        (np.ones((4, 4)), {"fx": 1.0}, ValueError, "K"),
    ],
)
def test_bad_input(depth, K, exc, words):
    with pytest.raises(exc, match=words):
        hha(depth, K)


def test_bad_gravity():
    with pytest.raises(ValueError, match="gravity"):
        hha(np.ones((8, 8)), NYU_K, gravity=(0, 0, 0))


def test_real_nyu_frame_correlates_with_published_hha(real_data):
    folder = real_data / "nyu_sagate"
    depth = np.load(folder / "depth_0.npy")
    ref = cv2.imread(str(folder / "hha_0.jpg"))[..., ::-1]  # stored RGB order: H, H, A
    ours = hha(depth, NYU_K)
    corr = [np.corrcoef(ours[..., c].ravel().astype(float), ref[..., c].ravel().astype(float))
            [0, 1] for c in range(3)]
    # Measured: 0.9978, 0.9999, 0.9927 (the reference is a JPEG).
    assert min(corr) >= 0.95, corr
    assert np.abs(ours[..., 0].astype(int) - ref[..., 0]).mean() < 2.0
    assert np.abs(ours[..., 1].astype(int) - ref[..., 1]).mean() < 2.0


def test_real_raw_depth_with_holes_matches_filled(real_data):
    # Same NYUDv2 scene, raw (16.7 % holes) and hole-filled, 425x560 crop (SOURCES.md).
    folder = real_data / "nyu_rcnn"
    raw = cv2.imread(str(folder / "depth_raw.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    filled = cv2.imread(str(folder / "depth_filled.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    K = (518.8579, 519.4696, 285.5824, 208.7362)
    g_raw, g_filled = gravity_direction(raw, K), gravity_direction(filled, K)
    assert np.degrees(np.arccos(np.clip(g_raw @ g_filled, -1, 1))) < 1.0
    a, b = hha(raw, K), hha(filled, K)
    assert (a[raw == 0] == 0).all()
    ok = raw > 0
    for c in range(3):
        assert np.corrcoef(a[..., c][ok].astype(float), b[..., c][ok].astype(float))[0, 1] > 0.95
