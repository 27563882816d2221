"""Tests of the simulated grasp-and-unfold trial and the `graspsel trial` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

import graspsel
from graspsel.sim import trial
from graspsel.sim.trial import MIN_PINCH_AREA, front_coverage, grasp_pose, pinch
from graspsel.synth import garment
from graspsel.synth.dataset import write_dataset
from graspsel.synth.scene import generate_scene

FAST = {"settle_steps": 3, "move_steps": 8, "final_steps": 5}


@pytest.fixture(scope="module")
def scene():
    return generate_scene(0, size=(160, 160), drape_steps=30)


@pytest.fixture(scope="module")
def grasps(scene):
    g = graspsel.select(
        scene.label, scene.depth, camera=scene.camera, T_base_camera=scene.T_base_camera
    )
    assert len(g) == 2
    return g


def test_grasp_pose_matches_select(scene, grasps):
    for g in grasps:
        pose = grasp_pose(*g.pixel, *g.direction, g.depth, scene.intrinsics, scene.T_base_camera)
        assert np.allclose(pose, np.asarray(g.pose), atol=1e-9)
        # SPEC §3: the approach is at 45° to base +x.
        assert np.isclose(pose[0, 2], np.sqrt(0.5))


def test_grasp_objects_and_tuples_agree(scene, grasps):
    a = trial(scene, grasps, **FAST)
    b = trial(scene, [(*g.pixel, *g.direction) for g in grasps], **FAST)
    # The poses differ in the last bit (Rust and numpy round differently), nothing more.
    assert np.allclose(a.grasp_points, b.grasp_points, atol=1e-12)
    assert (a.success, a.held, a.off_hanger, a.failure) == (
        b.success,
        b.held,
        b.off_hanger,
        b.failure,
    )
    assert a.coverage == pytest.approx(b.coverage, abs=1e-3)
    assert a.spread == pytest.approx(b.spread, abs=1e-4)
    # Deterministic: the same trial twice gives the same numbers.
    assert trial(scene, grasps, **FAST).to_dict() == a.to_dict()


def test_select_grasps_hold_the_collar(scene, grasps):
    r = trial(scene, grasps, **FAST)
    assert r.held == (True, True)
    assert min(r.pinch_area) >= MIN_PINCH_AREA
    assert np.isfinite(r.grasp_points).all()


def test_grasps_on_the_background_miss(scene):
    bg = np.argwhere((scene.label == 0) & (scene.depth > 0))
    far = bg[np.argsort(np.abs(bg[:, 1] - 80))[-2:]]  # background near the image sides
    r = trial(scene, [(float(c), float(rr), 1.0, 0.0) for rr, c in far], **FAST)
    assert r.held == (False, False)
    assert not r.success and r.failure == "grasp missed"


def _flat_sheet_pose(offset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # A sheet in the plane x = 1 (facing the robot), grasped at its centre from 45°.
    s = np.linspace(-0.1, 0.1, 9)
    yy, zz = np.meshgrid(s, s)
    x = np.stack([np.ones(yy.size), yy.ravel(), zz.ravel()], axis=1)
    idx = np.arange(81).reshape(9, 9)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    tri = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pose = grasp_pose(0.0, 0.0, 0.0, 1.0, 1.0, (1.0, 1.0, 0.0, 0.0), T)
    pose[:3, 3] -= offset * pose[:3, 2]
    return x, tri, pose


def test_pinch_needs_cloth_within_reach():
    x, tri, pose = _flat_sheet_pose(0.0)
    caught, area = pinch(x, tri, pose)
    assert area >= MIN_PINCH_AREA and len(caught) > 0
    x, tri, pose = _flat_sheet_pose(0.10)  # stopped 10 cm short along the approach
    caught, area = pinch(x, tri, pose)
    assert area == 0.0 and len(caught) == 0


def test_front_coverage_flat_and_folded():
    g = garment.build_garment(garment.GarmentParams())
    flat = np.stack([-g.rest[:, 2], -g.rest[:, 0], g.rest[:, 1]], axis=1)
    assert front_coverage(flat, g) == pytest.approx(1.0, abs=0.03)
    folded = flat.copy()
    right = folded[:, 1] < 0
    folded[right, 1] *= -1  # fold the right half over the left
    assert front_coverage(folded, g) == pytest.approx(0.5, abs=0.05)


def test_trial_rejects_bad_grasps(scene, grasps):
    with pytest.raises(ValueError, match="two grasps"):
        trial(scene, grasps[:1])
    with pytest.raises(ValueError, match="grasps"):
        trial(scene, [(1.0, 2.0), (3.0, 4.0)])
    with pytest.raises(ValueError, match="outside"):
        trial(scene, [(1e4, 0.0, 1.0, 0.0), (0.0, 0.0, 1.0, 0.0)])


def test_trial_command(tmp_path):
    from graspsel.cli import main

    data = tmp_path / "d"
    write_dataset(data, 1, 4, size=(120, 120), drape_steps=10, progress=False)
    grasps = tmp_path / "g.json"
    grasps.write_text(json.dumps({"000000": [[10, 10, 1.0, 0.0], [110, 10, -1.0, 0.0]]}))
    out = tmp_path / "r.json"
    assert main(["trial", "--data", str(data), "--grasps", str(grasps), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["trials"] == 1 and set(res["results"]["000000"]) >= {"success", "coverage"}
    grasps.write_text("[1, 2]")
    assert main(["trial", "--data", str(data), "--grasps", str(grasps)]) == 2
