"""graspsel train / eval on a tiny dataset: exact resume, the run folder, eval --json against
Segmenter predictions, the config schema's errors, the losses (DDP: test_train_distributed.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("cv2")
pytest.importorskip("yaml")

from graspsel.checkpoint import load_checkpoint  # noqa: E402
from graspsel.cli import main as cli  # noqa: E402
from graspsel.labels import IGNORE_INDEX  # noqa: E402
from graspsel.train import config as C  # noqa: E402
from graspsel.train.losses import (  # noqa: E402
    SegmentationLoss,
    class_weights_from_frequencies,
    dice_loss,
    lovasz_softmax,
)
from tiny_dataset import (  # noqa: E402
    ROOT,
    TINY,
    check_resume_is_exact,
    one_torch_thread,  # noqa: F401 (an autouse fixture: one torch thread per test)
    same_state,
    segmenter_confusion,
    train_tiny,
    write_tiny_dataset,
)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny"), n_train=4, n_test=2)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory) -> Path:
    """A run folder after one epoch of the tiny recipe."""
    run = tmp_path_factory.mktemp("run")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    train_tiny(data, run, "train.epochs=1", "augment.grid_every=0")
    torch.set_num_threads(before)
    torch.use_deterministic_algorithms(False)
    return run


def test_resume_is_exact(data, tmp_path):
    check_resume_is_exact(data, tmp_path, "standard")


def test_run_folder_and_checkpoint(data, tmp_path):
    out = tmp_path / "run"
    code = cli(["train", "--config", str(TINY), "--data", str(data), "--out", str(out),
                "--epochs", "1", "--augment", "none", "loss.lovasz=0.5", "loss.dice=0.5"])
    assert code == 0
    for name in ("config.yaml", "metrics.csv", "curves.png", "confusion.png", "last.pt",
                 "best.pt", "grids/epoch_001.png"):
        assert (out / name).is_file(), name
    # config.yaml is a valid recipe again, and holds the overrides.
    again = C.load_config(out / "config.yaml")
    assert again["loss"]["lovasz"] == 0.5 and again["train"]["epochs"] == 1
    assert again["augment"]["mode"] == "none"
    ckpt = load_checkpoint(out / "best.pt")  # weights_only loading
    from graspsel.data.folder import FolderDataset
    from graspsel.data.stats import depth_statistics

    mean, std = depth_statistics(FolderDataset(data, "train"))
    assert ckpt["normalization"]["depth_mean"] == pytest.approx(mean)
    assert ckpt["normalization"]["depth_std"] == pytest.approx(std)
    assert ckpt["normalization"]["depth_scale"] == 0.001
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,lr,train_loss") and "iou_outer_edge" in rows[0]
    assert len(rows) == 2
    # A second run into the same folder must not overwrite it.
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out", str(out)]) == 2


def test_eval_json_matches_segmenter(data, trained, tmp_path, capsys):
    run = trained
    capsys.readouterr()
    assert cli(["eval", "--checkpoint", str(run / "best.pt"), "--data", str(data), "--json",
                "--out", str(tmp_path / "eval")]) == 0
    scores = json.loads(capsys.readouterr().out)
    # A frame-mode checkpoint: "at" is always frame (test_eval_at.py scores metric views).
    assert set(scores) == {"miou", "pixel_accuracy", "iou", "at"} and scores["at"] == "frame"
    assert list(scores["iou"]) == ["background", "outer_edge", "inner_edge", "cloth"]
    # The same numbers from the inference path a user takes: Segmenter on the raw PNGs.
    cm = segmenter_confusion(run / "best.pt", data)
    expect = cm.to_dict(["background", "outer_edge", "inner_edge", "cloth"])
    assert scores["pixel_accuracy"] == pytest.approx(expect["pixel_accuracy"], abs=1e-12)
    for k, v in expect["iou"].items():
        assert (scores["iou"][k] is None) == (v is None)
        if v is not None:
            assert scores["iou"][k] == pytest.approx(v, abs=1e-12)
    assert (tmp_path / "eval" / "confusion.png").is_file()
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert np.array_equal(np.array(saved["confusion_matrix"]), cm.matrix)


def test_eval_flip_matches_the_flipping_segmenter(data, trained, capsys):
    capsys.readouterr()
    assert cli(["eval", "--checkpoint", str(trained / "best.pt"), "--data", str(data),
                "--json", "--flip"]) == 0
    scores = json.loads(capsys.readouterr().out)
    cm = segmenter_confusion(trained / "best.pt", data, flip=True)
    assert scores["pixel_accuracy"] == pytest.approx(cm.pixel_accuracy(), abs=1e-12)
    assert scores["miou"] == pytest.approx(cm.miou(), abs=1e-12)


def test_eval_scales_match_the_multiscale_segmenter(data, trained, capsys, tmp_path):
    # (test_segmenter.py checks the multi-scale average itself on a model whose output varies)
    capsys.readouterr()
    assert cli(["eval", "--checkpoint", str(trained / "best.pt"), "--data", str(data),
                "--json", "--flip", "--scales", "1", "1.5", "--out", str(tmp_path)]) == 0
    scores = json.loads(capsys.readouterr().out)
    cm = segmenter_confusion(trained / "best.pt", data, flip=True, scales=(1.0, 1.5))
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["scales"] == [1.0, 1.5] and saved["flip"] is True
    assert np.array_equal(np.array(saved["confusion_matrix"]), cm.matrix)
    assert scores["pixel_accuracy"] == pytest.approx(cm.pixel_accuracy(), abs=1e-12)
    assert scores["miou"] == pytest.approx(cm.miou(), abs=1e-12)


def test_evaluate_flip_averages_each_frame_with_its_mirror():
    from graspsel.train.loop import evaluate

    # A model that is not mirror-symmetric (a pointwise one would give its own mirror back):
    # class 1 where red plus a tilt along the column index exceeds 0.5. The frame's 20 columns
    # are padded to 32: a mirror of the padded frame would put the pixels in other columns.
    h, w = 3, 20
    red = (torch.arange(w, dtype=torch.float32) / (w - 1)) ** 2
    rgb = torch.zeros(1, 3, h, w)
    rgb[:, 0] = red
    label = torch.ones(1, h, w, dtype=torch.long)

    def model(x, depth):
        tilt = 0.05 * (torch.arange(x.shape[-1], dtype=torch.float32) - 10)
        return torch.stack([torch.zeros_like(x[:, 0]), x[:, 0] - 0.5 + tilt], dim=1)

    batch = [{"rgb": rgb, "depth": torch.ones(1, 1, h, w), "label": label}]
    plain = evaluate(model, batch, torch.device("cpu"), 2, rgb_fill=(0, 0, 0))
    flipped = evaluate(model, batch, torch.device("cpu"), 2, rgb_fill=(0, 0, 0), flip=True)
    x = np.arange(w)
    r = red.numpy()
    p_plain = 1 / (1 + np.exp(-(r - 0.5 + 0.05 * (x - 10))))
    p_mirror = 1 / (1 + np.exp(-(r - 0.5 + 0.05 * (w - 1 - x - 10))))
    expect_plain = int((p_plain > 0.5).sum()) * h
    expect_flip = int(((p_plain + p_mirror) / 2 > 0.5).sum()) * h
    assert expect_plain != expect_flip
    assert plain.matrix[1, 1] == expect_plain and flipped.matrix[1, 1] == expect_flip


def test_eval_grasps_match_select_on_segmenter_predictions(data, trained, capsys):
    import cv2

    from graspsel.data.folder import FolderDataset, read_frame, read_split
    from graspsel.metrics import GraspTally
    from graspsel.segmenter import Segmenter

    capsys.readouterr()
    assert cli(["eval", "--checkpoint", str(trained / "best.pt"), "--data", str(data), "--json",
                "--grasps"]) == 0
    got = json.loads(capsys.readouterr().out)["grasps"]
    # The same counts from the path a user takes: Segmenter and select on the raw PNGs.
    seg = Segmenter.from_checkpoint(trained / "best.pt", device="cpu")
    ds = FolderDataset(data, "test")
    tally = GraspTally()
    for i, name in enumerate(read_split(data, "test")):
        sample, meta = read_frame(data, name)
        raw = cv2.imread(str(data / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        pred = seg.predict(sample["rgb"], raw, depth_scale=meta["depth_scale"])
        tally.update(pred, sample["label"], raw, ds.camera(i), depth_scale=meta["depth_scale"])
    assert got == tally.to_dict()
    assert got["frames"] == 2
    assert cli(["eval", "--checkpoint", str(trained / "best.pt"), "--data", str(data),
                "--grasps"]) == 0
    assert "predicted masks" in capsys.readouterr().out


def test_eval_reads_a_shipping_checkpoint(data, trained, tmp_path, capsys):
    from graspsel.models import write_shipping_checkpoint

    ship = write_shipping_checkpoint(trained / "last.pt", tmp_path / "ship.pt",
                                     extra_config={"provenance": "tiny test run"})
    capsys.readouterr()
    assert cli(["eval", "--checkpoint", str(ship), "--data", str(data), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pixel_accuracy"] > 0


# ---------------------------------------------------------------------------- config


def test_amp_cpu_auto_autocasts_only_where_the_cpu_has_bfloat16_units(monkeypatch):
    from graspsel.train import loop as L

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert C.load_config(TINY, ["train.amp_cpu=auto"])["train"]["amp_cpu"] == "auto"
    base = {"amp": True, "amp_dtype": "float16"}
    for units in (True, False):
        monkeypatch.setattr(L, "cpu_has_bf16_units", lambda u=units: u)
        assert L.amp_dtype({**base, "amp_cpu": "auto"}, cpu) == (torch.bfloat16 if units
                                                                 else None)
        # true and false mean what they say on any CPU; CUDA is train.amp's.
        assert L.amp_dtype({**base, "amp_cpu": True}, cpu) == torch.bfloat16
        assert L.amp_dtype({**base, "amp_cpu": False}, cpu) is None
        assert L.amp_dtype({**base, "amp_cpu": "auto"}, cuda) == torch.float16
    # The probe agrees with what the kernel says the CPU has (Linux only).
    monkeypatch.undo()
    info = Path("/proc/cpuinfo")
    if info.exists():
        flags = set(info.read_text().split())
        assert L.cpu_has_bf16_units() == bool({"amx_tile", "avx512_bf16"} & flags)


def test_config_overrides_and_errors(tmp_path):
    c = C.load_config(TINY, ["train.lr=1e-3", "augment.crop=[16, 24]",
                             "augment.adversarial.path_probs=[0.5, 0.5, 0.0]",
                             "loss.class_weights=[1, 2, 3, 4]"])
    assert c["train"]["lr"] == 0.001 and isinstance(c["train"]["lr"], float)
    assert c["augment"]["crop"] == [16, 24]
    assert c["augment"]["adversarial"]["path_probs"] == [0.5, 0.5, 0.0]
    assert c["loss"]["class_weights"] == [1.0, 2.0, 3.0, 4.0]
    cases = {
        "train.lrr=1": "train.lrr",
        "train.lr=fast": "train.lr",
        "train.epochs=2.5": "train.epochs",
        "train.amp=1": "train.amp",
        "augment.mode=heavy": "augment.mode",
        "nosuch.key=1": "nosuch",
        "train.epochs": "section.key=value",
        "augment.crop=[16]": "augment.crop",
        "loss.class_weights=[1, 2]": "loss.class_weights",
        "loss.class_weights=inverse_cube": "loss.class_weights",
        "train.batch_size=0": "train.batch_size",
        "train.amp_cpu=sometimes": "train.amp_cpu",
        "train.amp_cpu=1": "train.amp_cpu",
    }
    for override, named in cases.items():
        with pytest.raises(ValueError, match=named.replace(".", r"\.")):
            C.load_config(TINY, [override])
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  learning_rate: 0.1\n")
    with pytest.raises(ValueError, match=r"train\.learning_rate"):
        C.load_config(bad)
    with pytest.raises(FileNotFoundError, match="no such file"):
        C.load_config(tmp_path / "missing.yaml")


def test_paper_recipes():
    c = C.load_config(ROOT / "training" / "configs" / "paper-clothing.yaml")
    assert (c["model"]["name"], c["model"]["backbone"]) == ("bifcnet", "resnet101")
    assert c["augment"]["crop"] == [750, 750] and c["train"]["epochs"] == 60
    assert c["augment"]["mode"] == "adversarial"
    n = C.load_config(ROOT / "training" / "configs" / "paper-nyudv2.yaml")
    assert (n["model"]["num_classes"], n["model"]["depth_channels"]) == (40, 3)
    assert (n["data"]["format"], n["data"]["modality"], n["train"]["epochs"]) == (
        "nyudv2", "hha", 300)


def test_every_recipe_loads_and_the_shipped_stages_build_one_model():
    configs = sorted((ROOT / "training" / "configs").glob("*.yaml"))
    loaded = {p.stem: C.load_config(p) for p in configs}  # each passes the schema
    stages = [loaded[n]["model"] for n in ("cpu-synthetic", "cpu-synthetic-stage2",
                                           "cpu-synthetic-stage3")]
    assert stages[0] == stages[1] == stages[2]


def test_cli_errors_are_one_line(data, tmp_path, capsys):
    assert cli(["train", "--config", str(TINY), "--data", str(tmp_path / "none"),
                "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("graspsel train: error: --data")
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out",
                str(tmp_path / "r"), "train.lr=-1"]) == 2
    assert "train.lr" in capsys.readouterr().err
    assert cli(["eval", "--checkpoint", str(tmp_path / "no.pt"), "--data", str(data)]) == 2
    assert "no.pt" in capsys.readouterr().err


# ---------------------------------------------------------------------------- losses


def test_class_weights_inverse_sqrt():
    f = [0.9, 0.01, 0.04, 0.05]
    w = class_weights_from_frequencies(f, "inverse_sqrt_frequency")
    assert sum(fi * wi for fi, wi in zip(f, w)) == pytest.approx(1.0)
    assert w[1] / w[2] == pytest.approx(np.sqrt(0.04 / 0.01))
    w = class_weights_from_frequencies([0.5, 0.0, 0.25, 0.25], "inverse_frequency")
    assert w[2] / w[0] == pytest.approx(2.0) and w[1] == max(w)
    with pytest.raises(ValueError, match="kind"):
        class_weights_from_frequencies(f, "uniform")


def test_losses_ignore_and_perfect_prediction():
    gen = torch.Generator().manual_seed(0)
    target = torch.randint(0, 4, (2, 6, 7), generator=gen)
    target[0, :2] = IGNORE_INDEX
    perfect = torch.nn.functional.one_hot(torch.where(target == IGNORE_INDEX, 0, target), 4)
    perfect = perfect.permute(0, 3, 1, 2).float() * 40.0
    assert float(lovasz_softmax(perfect, target)) == pytest.approx(0.0, abs=1e-6)
    assert float(dice_loss(perfect, target, smooth=0.0)) == pytest.approx(0.0, abs=1e-6)
    logits = torch.randn(2, 4, 6, 7, generator=gen, requires_grad=True)
    changed = logits.detach().clone()
    changed[0, :, :2] += 100.0  # only ignored pixels change
    for kw in ({"ce": 1.0}, {"ce": 0.0, "dice": 1.0}, {"ce": 0.0, "lovasz": 1.0},
               {"ce": 1.0, "class_weights": [1, 2, 3, 4], "dice": 0.5, "lovasz": 0.5}):
        fn = SegmentationLoss(**kw)
        loss = fn(logits, target)
        assert float(loss.detach()) == pytest.approx(float(fn(changed, target)), rel=1e-5)
        loss.backward()
        assert torch.isfinite(logits.grad).all()
        assert logits.grad[0, :, :2].abs().max() == 0
        logits.grad = None
    # Lovász-softmax is 1 - IoU for a hard prediction of one class (its Lovász extension is
    # exact at the vertices): predict class 1 everywhere.
    t = torch.tensor([[[1, 1, 0, 0]]])
    hard = torch.nn.functional.one_hot(torch.ones_like(t), 2).permute(0, 3, 1, 2).float() * 60
    # class 1: IoU 2/4; class 0: IoU 0/2 -> mean of (1 - 0.5) and (1 - 0) = 0.75
    assert float(lovasz_softmax(hard, t)) == pytest.approx(0.75, abs=1e-5)
    all_ignored = torch.full((1, 3, 3), IGNORE_INDEX)
    assert float(SegmentationLoss(dice=1, lovasz=1)(torch.randn(1, 4, 3, 3), all_ignored)) == 0


def test_nyudv2_recipe_dispatches_to_the_nyu_reader(tmp_path):
    # The paper's NYUDv2 recipe, shrunk: data.format nyudv2 reads RGB/, HHA/, Label/ with
    # graspsel.data.nyu; 40 classes, void (0) ignored, 3-channel HHA depth.
    import cv2

    root = tmp_path / "nyu"
    for sub in ("RGB", "HHA", "Label"):
        (root / sub).mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(3):
        cv2.imwrite(str(root / "RGB" / f"{i}.png"), rng.integers(0, 255, (32, 48, 3), np.uint8))
        cv2.imwrite(str(root / "HHA" / f"{i}.png"), rng.integers(0, 255, (32, 48, 3), np.uint8))
        cv2.imwrite(str(root / "Label" / f"{i}.png"), rng.integers(0, 41, (32, 48), np.uint8))
    (root / "train.txt").write_text("0\n1\n")
    (root / "test.txt").write_text("2\n")
    from graspsel.train import load_config, main

    config = load_config(ROOT / "training" / "configs" / "paper-nyudv2.yaml", [
        "model.backbone=resnet18_slim", "model.kwargs={decoder_channels: 32}", "train.epochs=1",
        "train.batch_size=2", "augment.mode=standard", "augment.crop=[32, 32]",
        "data.workers=0", "train.progress=false", "augment.grid_every=0"])
    model = main(config, root, tmp_path / "run")
    assert model.num_classes == 40 and model.depth_channels == 3
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert len(ckpt["normalization"]["depth_mean"]) == 3
    assert ckpt["normalization"]["depth_scale"] is None
    names = [k[4:] for k in ckpt["history"][0] if k.startswith("iou_")]
    assert len(names) == 40 and names[0] == "wall"


def test_init_fine_tunes_from_a_float16_checkpoint(data, trained, tmp_path):
    from graspsel.checkpoint import save_checkpoint

    src = load_checkpoint(trained / "best.pt")
    half = {k: v.half() if v.is_floating_point() else v for k, v in src["state_dict"].items()}
    norm = dict(src["normalization"], depth_mean=[2.0])  # to see it is the one used
    save_checkpoint(tmp_path / "ship.pt", model_name=src["model"]["name"],
                    model_kwargs=src["model"]["kwargs"], state_dict=half, normalization=norm)
    out = tmp_path / "b"
    # The recipe names another backbone: the checkpoint's model section wins.
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out", str(out),
                "--init", str(tmp_path / "ship.pt"), "--epochs", "1", "train.lr=1e-12",
                "model.backbone=resnet18", "augment.grid_every=0"]) == 0
    got = load_checkpoint(out / "last.pt")
    assert got["model"] == src["model"] and got["epoch"] == 1
    assert got["normalization"]["depth_mean"] == [2.0]
    assert got["config"]["model"]["backbone"] == "resnet18_slim"
    k = next(k for k in got["state_dict"] if k.endswith("conv1.weight"))
    assert got["state_dict"][k].dtype == torch.float32
    assert torch.allclose(got["state_dict"][k], half[k].float(), atol=1e-6)
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out",
                str(tmp_path / "c"), "--init", str(tmp_path / "ship.pt"), "--resume",
                str(out / "last.pt")]) == 2


def test_init_not_strict_grows_a_checkpoint_into_the_recipes_model(data, trained, tmp_path):
    coarse = tmp_path / "stride2"
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out", str(coarse),
                "--epochs", "1", "model.kwargs.decoder_stride=2", "augment.grid_every=0"]) == 0
    src = load_checkpoint(coarse / "last.pt")
    out = tmp_path / "grown"
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out", str(out),
                "--init", str(coarse / "last.pt"), "--epochs", "1", "train.lr=1e-12",
                "train.init_strict=false", "model.kwargs.decoder_stride=1",
                "augment.grid_every=0"]) == 0
    got = load_checkpoint(out / "last.pt")
    assert got["model"]["kwargs"]["decoder_stride"] == 1
    assert got["normalization"] == src["normalization"]
    new = [k for k in got["state_dict"] if k not in src["state_dict"]]
    assert new and all(k.startswith("decoder.full_") for k in new)
    k = next(k for k in src["state_dict"] if k.endswith("conv1.weight"))
    assert torch.allclose(got["state_dict"][k], src["state_dict"][k], atol=1e-6)
    # a model that is not a grown version of the checkpoint is refused: the stride-4 run's
    # classifier reads 32 channels, the stride-1 decoder's reads the stride-2 step's 64
    assert cli(["train", "--config", str(TINY), "--data", str(data), "--out",
                str(tmp_path / "bad"), "--init", str(trained / "best.pt"), "--epochs", "1",
                "train.init_strict=false", "model.kwargs.decoder_stride=1",
                "augment.grid_every=0"]) == 2
    assert not (tmp_path / "bad" / "last.pt").exists()


def test_rgb_only_model_trains_without_depth_folder(tmp_path):
    import shutil

    data = write_tiny_dataset(tmp_path / "d", n_train=2, n_test=1)
    shutil.rmtree(data / "depth")
    model = train_tiny(data, tmp_path / "run", "model.name=deeplabv3plus_rgb",
                       "data.modality=none", "train.epochs=1", "loss.class_weights=null",
                       "augment.grid_every=0")
    assert not model.uses_depth
    assert load_checkpoint(tmp_path / "run" / "best.pt")["normalization"]["depth_mean"] == [0.0]
    with pytest.raises(ValueError, match=r"data\.modality"):
        train_tiny(data, tmp_path / "run2", "data.modality=none", "train.epochs=1")


def test_resume_with_a_longer_schedule_trains_at_the_new_rate(data, tmp_path):
    # A finished 1-epoch run ends with lr 0; resumed with 2 epochs, its second epoch must start
    # at the rate the 2-epoch schedule gives there, not at the finished schedule's 0.
    from graspsel.checkpoint import load_checkpoint
    from graspsel.train import load_config, main

    train_tiny(data, tmp_path / "run", "train.epochs=1", "train.warmup_iters=0")
    first = load_checkpoint(tmp_path / "run" / "last.pt")
    assert first["optimizer"]["param_groups"][0]["lr"] == 0.0
    config = load_config(None, ["train.epochs=2"], base=first["config"])
    main(config, data, tmp_path / "run", resume=tmp_path / "run" / "last.pt")
    rows = load_checkpoint(tmp_path / "run" / "last.pt")["history"]
    lr0 = first["config"]["train"]["lr"]
    # Poly decay halfway through a 2-epoch schedule: lr0 * 0.5 ** power.
    expected = lr0 * 0.5 ** first["config"]["train"]["poly_power"]
    assert rows[1]["lr"] == pytest.approx(expected, rel=1e-9)


def test_channels_last_changes_the_layout_only_and_resumes_exactly(data, tmp_path):
    # train.channels_last keeps the weights NHWC while training; the checkpoint is an ordinary
    # one (an NCHW model loads it and computes what the NHWC one does), and an interrupted run
    # resumes bit for bit. Training itself draws its dropout masks in memory order, so an NHWC
    # run is an equally valid but not an identical run to an NCHW one: not compared here.
    from graspsel.checkpoint import load_checkpoint
    from graspsel.models import create

    full = train_tiny(data, tmp_path / "full", "augment.grid_every=0", "train.channels_last=true")
    conv = [v for v in full.state_dict().values() if v.dim() == 4]
    assert conv and all(v.is_contiguous(memory_format=torch.channels_last) for v in conv)
    ckpt = load_checkpoint(tmp_path / "full" / "last.pt")
    plain = create(ckpt["model"]["name"], **ckpt["model"]["kwargs"]).eval()
    plain.load_state_dict(ckpt["state_dict"])
    nhwc = full.eval()
    g = torch.Generator().manual_seed(0)
    rgb, depth = torch.randn(2, 3, 32, 48, generator=g), torch.rand(2, 1, 32, 48, generator=g)
    with torch.no_grad():
        torch.testing.assert_close(nhwc(rgb, depth), plain(rgb, depth), rtol=1e-4, atol=1e-5)
    train_tiny(data, tmp_path / "part", "augment.grid_every=0", "train.channels_last=true",
               "train.stop_after_epochs=1")
    resumed = train_tiny(data, tmp_path / "part", resume=tmp_path / "part" / "last.pt")
    assert same_state(full.state_dict(), resumed.state_dict())
