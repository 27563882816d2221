"""The `graspsel select` command, run as a user runs it (tests/test_demo.py runs the demo)."""

from __future__ import annotations

import json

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


def strict_json(text):
    """Parse as a strict JSON reader would: NaN and Infinity tokens fail."""
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON {c}"))


def assert_same_grasps(written, want):
    assert len(written) == len(want) > 0
    for d, g in zip(written, want):
        assert d["side"] == g.side
        assert tuple(d["pixel"]) == g.pixel
        assert d["flatness"] == pytest.approx(g.flatness)
        assert d["direction"] == pytest.approx(list(g.direction))
        assert d["depth"] == pytest.approx(g.depth)
        if g.pose is None:
            assert d.get("pose") is None
        else:
            np.testing.assert_allclose(d["pose"], g.pose)
            assert d["quaternion"] == pytest.approx(list(g.quaternion))
            assert d["point_base"] == pytest.approx(list(g.point_base))


def test_select_writes_the_same_grasps_as_the_api_and_an_overlay(tmp_path):
    from graspsel.overlay import colorize, draw_grasps

    scene = collar_example((240, 320))
    mask_png, depth_png, cam = write_scene(tmp_path, scene)
    out, overlay = tmp_path / "grasps.json", tmp_path / "overlay.png"
    rc = main(["select", "--mask", str(mask_png), "--depth", str(depth_png), "--camera",
               str(cam), "--out", str(out), "--overlay", str(overlay)])
    assert rc == 0
    result = strict_json(out.read_text())
    report = graspsel.select_report(scene.mask, scene.depth, camera=scene.camera,
                                    T_base_camera=scene.T_base_camera)
    assert_same_grasps(result["grasps"], report.grasps)
    assert [g["side"] for g in result["grasps"]] == ["left", "right"]
    assert result["n_outer"] == report.n_outer == int((scene.mask == 1).sum())
    assert result["n_inner"] == report.n_inner == int((scene.mask == 2).sum())
    assert result["centre"] == pytest.approx(list(report.centre))
    # The picture is exactly what the API draws for these grasps, and marks each grasp pixel.
    picture = cv2.imread(str(overlay))
    want = draw_grasps(scene.mask, report.grasps, camera=scene.camera,
                       T_base_camera=scene.T_base_camera)
    np.testing.assert_array_equal(picture, want)
    plain = colorize(scene.mask)
    for g in report.grasps:
        u, v = g.pixel
        assert tuple(picture[v, u]) != tuple(plain[v, u])


def test_select_reads_npy_and_depth_scale_and_prints_strict_json(tmp_path, capsys):
    scene = collar_example((120, 160))
    np.save(tmp_path / "m.npy", scene.mask)
    np.save(tmp_path / "d.npy", scene.depth.astype(np.uint32) * 10)
    (tmp_path / "c.json").write_text(json.dumps({**scene.camera.to_dict(), "depth_scale": 1.0}))
    # --depth-scale wins over the camera file's.
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy"),
               "--camera", str(tmp_path / "c.json"), "--depth-scale", "0.0001"])
    assert rc == 0
    captured = capsys.readouterr()
    result = strict_json(captured.out)
    assert_same_grasps(result["grasps"], graspsel.select(scene.mask, scene.depth,
                                                         camera=scene.camera))
    assert captured.err.splitlines() == ["graspsel select: 2 grasp(s)"]


def test_select_reads_a_palette_png_mask_as_its_indices(tmp_path, capsys):
    from test_io import VOC, encode_png

    scene = collar_example((60, 80))
    (tmp_path / "voc.png").write_bytes(encode_png(scene.mask, 3, 8, palette=VOC))
    np.save(tmp_path / "d.npy", scene.depth)
    rc = main(["select", "--mask", str(tmp_path / "voc.png"), "--depth", str(tmp_path / "d.npy")])
    assert rc == 0
    got = strict_json(capsys.readouterr().out)["grasps"]
    assert_same_grasps(got, graspsel.select(scene.mask, scene.depth))


def test_select_takes_the_meta_json_synth_writes(tmp_path, capsys):
    pytest.importorskip("scipy")
    data = tmp_path / "data"
    assert main(["synth", "--out", str(data), "--count", "1", "--size", "96", "128",
                 "--drape-steps", "3", "--no-progress"]) == 0
    meta = json.loads((data / "meta" / "000000.json").read_text())
    rc = main(["select", "--mask", str(data / "label" / "000000.png"), "--depth",
               str(data / "depth" / "000000.png"), "--camera", str(data / "meta" / "000000.json"),
               "--out", str(tmp_path / "g.json")])
    assert rc == 0, capsys.readouterr().err
    result = strict_json((tmp_path / "g.json").read_text())
    label = cv2.imread(str(data / "label" / "000000.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(data / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    c = meta["camera"]
    want = graspsel.select(label, depth, camera=graspsel.Camera(c["fx"], c["fy"], c["cx"],
                                                                 c["cy"]),
                           T_base_camera=np.array(meta["T_base_camera"]),
                           depth_scale=meta["depth_scale"])
    if not want:
        pytest.skip("this tiny scene has no grasp to compare")
    assert_same_grasps(result["grasps"], want)


def test_an_empty_result_says_why(tmp_path, capsys):
    scene = collar_example((60, 80))
    np.save(tmp_path / "d.npy", scene.depth)
    no_inner = np.where(scene.mask == 2, 3, scene.mask).astype(np.uint8)
    np.save(tmp_path / "m.npy", no_inner)
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy")])
    assert rc == 0
    captured = capsys.readouterr()
    assert strict_json(captured.out)["grasps"] == []
    want_values = ", ".join(str(v) for v in np.unique(no_inner))
    assert (f"no grasp: the mask has no inner-edge pixels (label 2); label values found: "
            f"{want_values}") in captured.err
    # With labels 7/8 for outer/inner, both are missing.
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy"),
               "--outer-label", "7", "--inner-label", "8"])
    assert "no outer-edge pixels (label 7) and no inner-edge pixels (label 8)" in \
        capsys.readouterr().err
    # Outer edge on the left only: the right side has none.
    one_side = scene.mask.copy()
    u = np.arange(scene.mask.shape[1])[None, :]
    outer_u = np.nonzero(scene.mask == 1)[1]
    one_side[(scene.mask == 1) & (u > np.percentile(outer_u, 30))] = 3
    np.save(tmp_path / "m.npy", one_side)
    np.save(tmp_path / "d.npy", scene.depth)
    assert main(["select", "--mask", str(tmp_path / "m.npy"), "--depth",
                 str(tmp_path / "d.npy")]) == 0
    captured = capsys.readouterr()
    assert [g["side"] for g in strict_json(captured.out)["grasps"]] == ["left"]
    assert "no grasp: right side: no outer-edge pixels on that side of the collar's centre" in \
        captured.err
    # Every candidate without depth: say so, with the depth range that was seen.
    np.save(tmp_path / "m.npy", scene.mask)
    holes = scene.depth.copy()
    holes[scene.mask == 1] = 0
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        holes[np.roll(scene.mask == 1, (dy, dx), axis=(0, 1))] = 0
    np.save(tmp_path / "d.npy", holes)
    rc = main(["select", "--mask", str(tmp_path / "m.npy"), "--depth", str(tmp_path / "d.npy")])
    assert rc == 0
    err = capsys.readouterr().err
    valid = holes[holes > 0]
    for side in ("left", "right"):
        assert f"{side} side: every one of its" in err
    assert f"valid depth values seen: {valid.min()}..{valid.max()} over {valid.size} of " \
        f"{holes.size} pixels" in err
