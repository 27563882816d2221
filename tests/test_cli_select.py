"""The `graspsel select` and `graspsel demo` commands, run as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import graspsel
from graspsel.cli import main
from graspsel.examples import collar_example

cv2 = pytest.importorskip("cv2")


def write_scene(tmp_path, scene):
    mask_png, depth_png = tmp_path / "mask.png", tmp_path / "depth.png"
    assert cv2.imwrite(str(mask_png), scene.mask)
    assert cv2.imwrite(str(depth_png), scene.depth)
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({**scene.camera.to_dict(),
                               "T_base_camera": scene.T_base_camera.tolist()}))
    return mask_png, depth_png, cam


def test_select_writes_the_same_grasps_as_the_api_and_an_overlay(tmp_path):
    scene = collar_example((240, 320))
    mask_png, depth_png, cam = write_scene(tmp_path, scene)
    out, overlay = tmp_path / "grasps.json", tmp_path / "overlay.png"
    rc = main(["select", "--mask", str(mask_png), "--depth", str(depth_png), "--camera",
               str(cam), "--out", str(out), "--overlay", str(overlay)])
    assert rc == 0
    result = json.loads(out.read_text())
    want = graspsel.select(scene.mask, scene.depth, camera=scene.camera)
    assert [g["pixel"] for g in result["grasps"]] == [list(g.pixel) for g in want]
    assert result["grasps"][0]["pose"] == want[0].pose.tolist()
    picture = cv2.imread(str(overlay))
    assert picture.shape == (240, 320, 3)
    # The grasp point is drawn in red (BGR 0, 0, 255) on top of the mask colours.
    u, v = want[0].pixel
    assert tuple(picture[v, u]) == (0, 0, 255)


def test_select_reads_npy_and_depth_scale(tmp_path, capsys):
    scene = collar_example((120, 160))
    np.save(tmp_path / "m.npy", scene.mask)
    np.save(tmp_path / "d.npy", scene.depth.astype(np.uint32) * 10)
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy"),
               "--depth-scale", "0.0001"])
    assert rc == 0
    result = json.loads(capsys.readouterr().out)
    assert [g["depth"] for g in result["grasps"]] == pytest.approx(
        [g.depth for g in graspsel.select(scene.mask, scene.depth)])


def test_select_reports_bad_files_clearly(tmp_path, capsys):
    rc = main(["select", "--mask", str(tmp_path / "none.png"), "--depth", "x.png"])
    assert rc == 2
    assert "mask: no such file" in capsys.readouterr().err
    scene = collar_example((60, 80))
    np.save(tmp_path / "m.npy", scene.mask)
    np.save(tmp_path / "d.npy", scene.depth[:-1])
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy")])
    assert rc == 2
    assert "depth: shape" in capsys.readouterr().err
    bad_cam = tmp_path / "cam.json"
    bad_cam.write_text('{"fx": 0, "fy": 1, "cx": 0, "cy": 0}')
    np.save(tmp_path / "d.npy", scene.depth)
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy"),
               "--camera", str(bad_cam)])
    assert rc == 2
    assert "fx" in capsys.readouterr().err


def test_demo_command_runs_as_a_subprocess(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "graspsel.cli", "demo", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "grasps.json").read_text())
    assert len(result["grasps"]) == 2
    assert all(len(g["pose"]) == 4 for g in result["grasps"])
    assert cv2.imread(str(out / "overlay.png")) is not None
