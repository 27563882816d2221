"""graspsel eval --at frame | view: a metric-view checkpoint scored at the frames' own pixels
(each frame through Segmenter.predict with its camera, the default) or on its metric views
(what training validates on); frame-mode checkpoints unchanged; garment-less frames counted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")
pytest.importorskip("yaml")

from graspsel.cli import main as cli  # noqa: E402
from graspsel.metrics import ConfusionMatrix, GraspTally  # noqa: E402
from tiny_dataset import (  # noqa: E402
    one_torch_thread,  # noqa: F401 (an autouse fixture: one torch thread per test)
    segmenter_confusion,
    train_tiny,
    write_tiny_dataset,
)

VIEW = "data.view={kind: metric, px_per_cm: 1.0}"


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny"), n_train=4, n_test=3)


def _train(data: Path, run: Path, *overrides: str) -> Path:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    train_tiny(data, run, "train.epochs=2", "augment.grid_every=0", *overrides)
    torch.set_num_threads(before)
    torch.use_deterministic_algorithms(False)
    return run / "last.pt"


@pytest.fixture(scope="module")
def metric_ckpt(data, tmp_path_factory) -> Path:
    """Two epochs of the tiny recipe on metric views (1 px/cm, 48x48 crops)."""
    return _train(data, tmp_path_factory.mktemp("metric"), "augment.crop=[48, 48]", VIEW)


@pytest.fixture(scope="module")
def frame_ckpt(data, tmp_path_factory) -> Path:
    return _train(data, tmp_path_factory.mktemp("frame"))


def _eval(capsys, *args: str) -> tuple[int, dict | None, str]:
    capsys.readouterr()
    code = cli(["eval", *args, "--json"])
    out = capsys.readouterr()
    return code, (json.loads(out.out) if code == 0 else None), out.err


def _frames(data: Path, split: str = "test"):
    """(name, raw uint16 depth, sample, meta) of every frame of the split, as a user holds it."""
    from graspsel.data.folder import read_frame, read_split

    for name in read_split(data, split):
        sample, meta = read_frame(data, name)
        raw = cv2.imread(str(data / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        yield name, raw, sample, meta


def _camera(meta: dict) -> tuple:
    return tuple(meta["camera"][k] for k in ("fx", "fy", "cx", "cy"))


def _frame_confusion(ckpt: Path, data: Path) -> tuple[ConfusionMatrix, list[str]]:
    """The confusion matrix of Segmenter.predict over the split's raw PNGs with each frame's
    camera, frames whose depth shows no garment counted as all background; and their names."""
    from graspsel.inference.metric import NoGarmentError
    from graspsel.segmenter import Segmenter

    seg = Segmenter.from_checkpoint(ckpt, device="cpu", threads=1)
    assert seg.view == "metric"
    cm, missed = ConfusionMatrix(4), []
    for name, raw, sample, meta in _frames(data):
        try:
            pred = seg.predict(sample["rgb"], raw, depth_scale=meta["depth_scale"],
                               camera=_camera(meta))
        except NoGarmentError:
            pred = np.zeros_like(sample["label"])
            missed.append(name)
        assert pred.shape == sample["label"].shape
        cm.update(pred, sample["label"])
    return cm, missed


def _view_confusion(ckpt: Path, data: Path) -> ConfusionMatrix:
    """Today's scores: each frame resampled to the checkpoint's metric view (the transform
    training validates through), segmented there as a frame, counted against the view's
    labels."""
    from graspsel.checkpoint import load_checkpoint
    from graspsel.data.transforms import MetricView
    from graspsel.segmenter import Segmenter

    spec = load_checkpoint(ckpt)["config"]["data"]["view"]
    to_view = MetricView(spec["px_per_cm"], margin_cm=spec["margin_cm"])
    seg = Segmenter.from_checkpoint(ckpt, device="cpu", threads=1, view="frame")
    cm = ConfusionMatrix(4)
    for _, _, sample, meta in _frames(data):
        v = to_view({**sample, "camera": _camera(meta)}, np.random.default_rng(0))
        cm.update(seg.predict(v["rgb"], v["depth"]), v["label"])
    return cm


def test_metric_checkpoint_at_frame_is_segmenter_predict_on_the_frames(data, metric_ckpt,
                                                                      capsys, tmp_path):
    """The default scores the frames as Segmenter.predict segments them (the view found in
    each frame's depth, mapped back), one confusion matrix at the frames' own pixels."""
    code, scores, _ = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(data),
                            "--out", str(tmp_path / "eval"))
    assert code == 0
    cm, missed = _frame_confusion(metric_ckpt, data)
    assert missed == []
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert np.array_equal(np.array(saved["confusion_matrix"]), cm.matrix)
    # At the frames' pixels: every labelled pixel of the 3 frames counted once.
    assert cm.matrix.sum() == 3 * 32 * 48
    assert scores["at"] == saved["at"] == "frame"
    assert scores["no_garment"] == {"frames": 0, "names": []}
    assert scores["miou"] == pytest.approx(cm.miou(), abs=1e-12)
    assert scores["pixel_accuracy"] == pytest.approx(cm.pixel_accuracy(), abs=1e-12)
    code, again, _ = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(data),
                           "--at", "frame")
    assert again == scores


def test_metric_checkpoint_at_view_keeps_todays_view_scores(data, metric_ckpt, capsys,
                                                            tmp_path):
    code, scores, _ = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(data),
                            "--at", "view", "--out", str(tmp_path / "eval"))
    assert code == 0
    cm = _view_confusion(metric_ckpt, data)
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert np.array_equal(np.array(saved["confusion_matrix"]), cm.matrix)
    assert scores["at"] == "view" and "no_garment" not in scores
    # The views are sized by the garment, not the frame: another pixel count than at frame.
    assert cm.matrix.sum() != 3 * 32 * 48


def test_metric_checkpoint_at_frame_with_flip_and_grasps(data, metric_ckpt, capsys):
    """--flip reaches Segmenter's own flip; --grasps counts the grasps on the frame-level
    masks, with the frames' depth and cameras."""
    from graspsel.data.folder import FolderDataset
    from graspsel.segmenter import Segmenter

    code, scores, _ = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(data),
                            "--flip", "--grasps")
    assert code == 0
    seg = Segmenter.from_checkpoint(metric_ckpt, device="cpu", threads=1, flip=True)
    ds = FolderDataset(data, "test")
    cm, tally = ConfusionMatrix(4), GraspTally()
    for i, (_, raw, sample, meta) in enumerate(_frames(data)):
        pred = seg.predict(sample["rgb"], raw, depth_scale=meta["depth_scale"],
                           camera=_camera(meta))
        cm.update(pred, sample["label"])
        tally.update(pred, sample["label"], raw, ds.camera(i), depth_scale=meta["depth_scale"])
    assert scores["miou"] == pytest.approx(cm.miou(), abs=1e-12)
    assert scores["grasps"] == tally.to_dict() and scores["grasps"]["frames"] == 3


def test_a_frame_without_a_garment_is_scored_as_background_and_counted(data, metric_ckpt,
                                                                       capsys, tmp_path):
    """A frame whose depth has no garment (all holes): at frame it counts as all background
    and is named under no_garment and on stderr; at view it is an error naming the frame
    (the view cannot be made)."""
    import shutil

    bad = tmp_path / "data"
    shutil.copytree(data, bad)
    name = (bad / "test.txt").read_text().split()[0]
    cv2.imwrite(str(bad / "depth" / f"{name}.png"), np.zeros((32, 48), np.uint16))
    code, scores, err = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(bad),
                              "--out", str(tmp_path / "eval"))
    assert code == 0
    cm, missed = _frame_confusion(metric_ckpt, bad)
    assert missed == [name]
    assert scores["no_garment"] == {"frames": 1, "names": [name]}
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert np.array_equal(np.array(saved["confusion_matrix"]), cm.matrix)
    assert "1 of 3 frames show no garment" in err and name in err
    code, _, err = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(bad), "--at",
                         "view")
    assert code == 2 and f"frame {name!r}: depth:" in err


def test_frame_mode_checkpoint_default_is_todays_scores_and_has_no_view(data, frame_ckpt,
                                                                        capsys, tmp_path):
    code, scores, _ = _eval(capsys, "--checkpoint", str(frame_ckpt), "--data", str(data),
                            "--out", str(tmp_path / "eval"))
    assert code == 0
    assert set(scores) == {"miou", "pixel_accuracy", "iou", "at"} and scores["at"] == "frame"
    cm = segmenter_confusion(frame_ckpt, data)
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert np.array_equal(np.array(saved["confusion_matrix"]), cm.matrix)
    code, again, _ = _eval(capsys, "--checkpoint", str(frame_ckpt), "--data", str(data),
                           "--at", "frame")
    assert again == scores
    code, _, err = _eval(capsys, "--checkpoint", str(frame_ckpt), "--data", str(data), "--at",
                         "view")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith("graspsel eval: error: --at view:") and "data.view" in lines[0]


def test_at_is_checked(data, frame_ckpt, capsys):
    from graspsel.train.loop import evaluate_checkpoint

    with pytest.raises(ValueError, match=r"^--at: must be one of frame, view"):
        evaluate_checkpoint(frame_ckpt, data, at="views")
    with pytest.raises(SystemExit):
        cli(["eval", "--checkpoint", str(frame_ckpt), "--data", str(data), "--at", "views"])
    assert "--at" in capsys.readouterr().err


def test_a_frame_without_a_camera_is_an_error_naming_it(data, metric_ckpt, capsys, tmp_path):
    import shutil

    bad = tmp_path / "data"
    shutil.copytree(data, bad)
    name = (bad / "test.txt").read_text().split()[-1]
    meta = bad / "meta" / f"{name}.json"
    meta.write_text(json.dumps({k: v for k, v in json.loads(meta.read_text()).items()
                                if k != "camera"}))
    code, _, err = _eval(capsys, "--checkpoint", str(metric_ckpt), "--data", str(bad))
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith("graspsel eval: error: data:") and f"{name}.json" in lines[0]
    assert "'camera'" in lines[0]
