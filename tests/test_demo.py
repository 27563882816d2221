"""`graspsel demo`: scene -> segmenter -> grasps -> trial, its JSON, overlay and error paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspsel import cli

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")

SIZE = ("96", "128")


def strict_json(path):
    def refuse(name):
        raise AssertionError(f"{path} holds {name}: not strict JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def shipped_model_available() -> bool:
    from graspsel.segmenter import Segmenter

    try:
        Segmenter.default(device="cpu")
    except (AttributeError, FileNotFoundError):
        return False
    return True


@pytest.fixture(scope="module")
def scene():
    from graspsel.synth import generate_scene

    return generate_scene(0, size=(96, 128))


@pytest.fixture
def cached_scene(monkeypatch, scene):
    """generate_scene returns the module's scene (one cloth simulation for every test)."""
    import graspsel.synth

    calls = []

    def fake(seed, size=(750, 750), **kw):
        calls.append((seed, tuple(size)))
        return scene

    monkeypatch.setattr(graspsel.synth, "generate_scene", fake)
    return calls


def tiny_checkpoint(path, num_classes=4):
    from graspsel.checkpoint import default_normalization, save_checkpoint
    from graspsel.models import create

    torch.manual_seed(0)
    model = create("bifcnet", backbone="mobilenet_v3_large", decoder_channels=16,
                   num_classes=num_classes)
    # The default normalisation has no depth scale: the demo must still work with it.
    return save_checkpoint(path, model_name=model.registry_name,
                           model_kwargs=model.registry_kwargs, state_dict=model.state_dict(),
                           normalization=default_normalization())


def assert_same_values(d, img, scene, shipped):
    """The demo's JSON and overlay against the chain run here on the same scene."""
    import graspsel
    from graspsel.commands._gate import DEFAULT_MIN_OUTER_PROB, DEFAULT_TRIM_OUTER_TIPS
    from graspsel.labels import IGNORE_INDEX
    from graspsel.overlay import draw_grasps
    from graspsel.pipeline import Pipeline
    from graspsel.segmenter import Segmenter

    if shipped:  # the demo's default: the probability gate with its fallback
        result = Pipeline(Segmenter.default(device="cpu"), camera=scene.camera,
                          T_base_camera=scene.T_base_camera,
                          min_outer_prob=DEFAULT_MIN_OUTER_PROB,
                          trim_outer_tips=DEFAULT_TRIM_OUTER_TIPS, prob_fallback=True
                          ).grasps(scene.rgb, scene.depth)
        mask, want = result.mask, result.grasps
    else:
        from graspsel.pipeline import DEFAULT_FIELD, DEFAULT_MARGIN_CM

        mask = scene.label  # the Pipeline's default selection on the exact labels
        want = graspsel.select(mask, scene.depth, camera=scene.camera,
                               T_base_camera=scene.T_base_camera, **DEFAULT_FIELD,
                               margin_cm=DEFAULT_MARGIN_CM)
    assert [tuple(g["pixel"]) for g in d["grasps"]] == [g.pixel for g in want]
    for name, label in (("outer_edge", 1), ("inner_edge", 2)):
        assert d["mask"]["pixels"][name] == int((mask == label).sum())
    # mIoU and pixel accuracy by hand.
    keep = scene.label != IGNORE_INDEX
    m = d["mask_vs_labels"]
    assert m["pixel_accuracy"] == pytest.approx(float((mask == scene.label)[keep].mean()))
    ious = {}
    for c, name in enumerate(["background", "outer_edge", "inner_edge", "cloth"]):
        p, t = (mask == c) & keep, (scene.label == c) & keep
        union = int((p | t).sum())
        ious[name] = None if union == 0 else (p & t).sum() / union
        assert (m["iou"][name] is None) == (ious[name] is None), name
        if ious[name] is not None:
            assert m["iou"][name] == pytest.approx(ious[name]), name
    assert m["miou"] == pytest.approx(np.mean([v for v in ious.values() if v is not None]))
    title = f"predicted, mIoU {m['miou']:.3f}" if shipped else "exact labels"
    picture = draw_grasps(mask, want, scene.rgb, camera=scene.camera,
                          T_base_camera=scene.T_base_camera, title=title)
    np.testing.assert_array_equal(img, picture)


def test_demo_runs_the_whole_chain_by_default(tmp_path, capsys, cached_scene, scene):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--size", *SIZE]) == 0
    assert cached_scene == [(0, (96, 128))]
    err = capsys.readouterr().err
    d = strict_json(out / "grasps.json")
    if shipped_model_available():
        assert d["segmentation"]["source"] == "shipped model"
        assert d["segmentation"]["exact_labels"] is False
    else:
        assert d["segmentation"]["exact_labels"] is True
        assert d["segmentation"]["note"].startswith("no shipped model found")
        assert "no shipped model found" in err
        assert d["mask_vs_labels"]["miou"] == 1.0
    m = d["mask_vs_labels"]
    assert set(m["iou"]) == {"background", "outer_edge", "inner_edge", "cloth"}
    assert 0.0 <= m["miou"] <= 1.0 and 0.0 <= m["pixel_accuracy"] <= 1.0
    assert d["mask"]["shape"] == [96, 128]
    from graspsel.commands._gate import DEFAULT_TRIM_OUTER_TIPS

    assert d["gate"] == {"min_outer_prob": 0.9, "trim_outer_tips": DEFAULT_TRIM_OUTER_TIPS,
                         "prob_fallback": True}
    trial = d["trial"]
    if len(d["grasps"]) == 2:
        assert trial["run"] is True and isinstance(trial["success"], bool)
        assert len(trial["held"]) == 2 and 0.0 <= trial["coverage"] <= 1.5
    else:
        assert trial["run"] is False and "grasp(s)" in trial["reason"]
    assert d["seconds"]["trial"] >= 0 and d["seconds"]["total"] >= d["seconds"]["scene"]
    img = cv2.imread(str(out / "overlay.png"))
    assert img.shape == (96, 128, 3)
    # The values too: the same chain run here gives the same mask, scores, grasps and picture.
    assert_same_values(d, img, scene, shipped_model_available())


def test_labels_flag_uses_the_exact_labels_and_says_so(tmp_path, cached_scene, scene):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--size", *SIZE, "--labels", "--no-trial"]) == 0
    d = strict_json(out / "grasps.json")
    assert d["segmentation"] == {"source": "exact labels", "exact_labels": True,
                                 "note": "--labels: the scene's exact labels, no model"}
    assert d["mask_vs_labels"]["miou"] == 1.0
    assert d["trial"] == {"run": False, "reason": "--no-trial"}
    import graspsel
    from graspsel.pipeline import DEFAULT_FIELD, DEFAULT_MARGIN_CM

    # the Pipeline's default selection (with a camera: the field and the margin) on the labels
    want = graspsel.select(scene.label, scene.depth, camera=scene.camera,
                           T_base_camera=scene.T_base_camera, **DEFAULT_FIELD,
                           margin_cm=DEFAULT_MARGIN_CM)
    assert [tuple(g["pixel"]) for g in d["grasps"]] == [g.pixel for g in want]
    assert d["mask"]["pixels"]["outer_edge"] == int((scene.label == 1).sum())


def test_without_a_shipped_model_the_demo_falls_back_with_a_note(tmp_path, monkeypatch,
                                                                   cached_scene, scene, capsys):
    from graspsel.segmenter import Segmenter

    def missing(device=None, flip=False, **_):
        raise FileNotFoundError("weights/bifcnet-synthetic.pt is missing")

    monkeypatch.setattr(Segmenter, "default", staticmethod(missing), raising=False)
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--size", *SIZE, "--no-trial"]) == 0
    d = strict_json(out / "grasps.json")
    assert d["segmentation"]["exact_labels"] is True
    assert "no shipped model found (weights/bifcnet-synthetic.pt is missing)" in (
        d["segmentation"]["note"])
    assert "graspsel demo: no shipped model found" in capsys.readouterr().err
    assert_same_values(d, cv2.imread(str(out / "overlay.png")), scene, shipped=False)


def test_any_saved_checkpoint_segments_and_is_scored(tmp_path, cached_scene, scene):
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--size", *SIZE, "--checkpoint", str(ckpt),
                     "--no-trial"]) == 0
    d = strict_json(out / "grasps.json")
    assert d["segmentation"]["source"] == "checkpoint"
    assert d["segmentation"]["checkpoint"] == str(ckpt)
    # The untrained model's mask, scored against the labels by the shared confusion matrix.
    from graspsel.pipeline import Pipeline
    from graspsel.segmenter import Segmenter

    mask = Pipeline(Segmenter.from_checkpoint(ckpt, device="cpu")).grasps(
        scene.rgb, scene.depth).mask
    pred_acc = float((mask == scene.label).mean())
    assert d["mask_vs_labels"]["pixel_accuracy"] == pytest.approx(pred_acc)
    assert d["mask_vs_labels"]["miou"] < 1.0
    ious = [v for v in d["mask_vs_labels"]["iou"].values() if v is not None]
    assert d["mask_vs_labels"]["miou"] == pytest.approx(np.mean(ious))


@pytest.mark.parametrize("problem", ["corrupt", "missing", "classes"])
def test_a_bad_checkpoint_fails_before_the_scene_is_generated(tmp_path, cached_scene, capsys,
                                                              problem):
    path = tmp_path / "bad.pt"
    if problem == "corrupt":
        path.write_bytes(b"not a checkpoint")
    elif problem == "classes":
        tiny_checkpoint(path, num_classes=2)
    assert cli.main(["demo", "--out", str(tmp_path / "o"), "--checkpoint", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("graspsel demo: error: ") and err.count("\n") == 1, err
    assert err.startswith(f"graspsel demo: error: --checkpoint: {path}"), err
    assert problem != "classes" or "predicts 2 classes" in err, err
    assert cached_scene == []  # no scene was generated
    assert not (tmp_path / "o" / "grasps.json").exists()


def test_mask_metrics_count_absent_classes_as_undefined():
    from graspsel.commands.demo import mask_metrics

    target = np.array([[0, 0, 3, 3], [0, 255, 3, 1]], np.uint8)
    pred = np.array([[0, 3, 3, 3], [0, 2, 3, 1]], np.uint8)
    m = mask_metrics(pred, target)
    assert m["iou"]["background"] == pytest.approx(2 / 3)
    assert m["iou"]["cloth"] == pytest.approx(3 / 4)
    assert m["iou"]["outer_edge"] == 1.0 and m["iou"]["inner_edge"] is None
    assert m["miou"] == pytest.approx(np.mean([2 / 3, 3 / 4, 1.0]))
    assert m["pixel_accuracy"] == pytest.approx(6 / 7)
