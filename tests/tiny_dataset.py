"""A tiny folder dataset written with OpenCV (no scene simulation) and the training helpers
the training tests share."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graspsel.labels import BACKGROUND, CLOTH, INNER_EDGE, OUTER_EDGE

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "training" / "configs" / "tiny.yaml"


def tiny_frame(seed: int, size: tuple[int, int] = (32, 48)) -> dict[str, np.ndarray]:
    """A frame with a cloth block, a collar (inner band, outer rim), textured RGB whose colour
    depends on the class, depth in millimetres with holes, and its labels."""
    rng = np.random.default_rng(seed)
    h, w = size
    label = np.full((h, w), BACKGROUND, np.uint8)
    top, left = int(rng.integers(4, h // 3)), int(rng.integers(4, w // 3))
    bottom, right = int(rng.integers(2 * h // 3, h - 3)), int(rng.integers(2 * w // 3, w - 3))
    label[top:bottom, left:right] = CLOTH
    label[top:top + 4, left:right] = INNER_EDGE
    label[top:top + 1, left:right] = OUTER_EDGE
    palette = np.array([[40, 60, 200], [250, 40, 40], [240, 220, 40], [30, 200, 80]], np.int32)
    rgb = palette[label] + rng.integers(-20, 21, size=(h, w, 3))
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    depth = np.full((h, w), 1500, np.uint16)
    depth[label != BACKGROUND] = 900 + rng.integers(0, 30, size=int((label != BACKGROUND).sum()))
    holes = rng.random((h, w)) < 0.05
    depth[holes] = 0
    return {"rgb": rgb, "depth": depth, "label": label}


def write_tiny_dataset(root: str | Path, n_train: int = 4, n_test: int = 2,
                       size: tuple[int, int] = (32, 48), seed: int = 0) -> Path:
    """Write ``n_train + n_test`` frames in the folder layout; returns ``root``."""
    import cv2

    root = Path(root)
    for sub in ("rgb", "depth", "label", "meta"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    names = [f"{i:04d}" for i in range(n_train + n_test)]
    for i, name in enumerate(names):
        f = tiny_frame(seed * 1000 + i, size)
        cv2.imwrite(str(root / "rgb" / f"{name}.png"), f["rgb"][..., ::-1])
        cv2.imwrite(str(root / "depth" / f"{name}.png"), f["depth"])
        cv2.imwrite(str(root / "label" / f"{name}.png"), f["label"])
        h, w = size
        meta = {"camera": {"fx": 40.0, "fy": 40.0, "cx": w / 2, "cy": h / 2, "width": w,
                           "height": h}, "depth_scale": 0.001}
        (root / "meta" / f"{name}.json").write_text(json.dumps(meta))
    (root / "train.txt").write_text("".join(f"{n}\n" for n in names[:n_train]))
    (root / "test.txt").write_text("".join(f"{n}\n" for n in names[n_train:]))
    return root


def train_tiny(data: Path, out: Path, *overrides: str, resume: Path | None = None):
    """graspsel.train.main with the tiny recipe and overrides (or a checkpoint's config when
    resuming); returns the trained model."""
    from graspsel.checkpoint import load_checkpoint
    from graspsel.train import load_config, main

    base = None
    if resume is not None:
        base = load_checkpoint(resume)["config"]
        base["train"]["stop_after_epochs"] = None
    config = load_config(None if resume else TINY, list(overrides), base=base)
    return main(config, data, out, resume=resume)


def segmenter_confusion(checkpoint: Path, data: Path, split: str = "test", flip: bool = False,
                        scales: tuple = (1.0,)):
    """The confusion matrix of a checkpoint's ``Segmenter`` (``flip``, ``scales``) on a split's raw
    PNGs: the inference path a user takes, to check what training and the runners report."""
    import cv2

    from graspsel.data.folder import read_frame, read_split
    from graspsel.metrics import ConfusionMatrix
    from graspsel.segmenter import Segmenter

    seg = Segmenter.from_checkpoint(checkpoint, device="cpu", flip=flip, scales=scales)
    cm = ConfusionMatrix(4)
    for name in read_split(data, split):
        sample, meta = read_frame(data, name)
        raw = cv2.imread(str(data / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        cm.update(seg.predict(sample["rgb"], raw, depth_scale=meta["depth_scale"]),
                  sample["label"])
    return cm


def same_state(a: dict, b: dict) -> bool:
    """Two state dicts hold the same tensors, bit for bit."""
    import torch

    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def check_resume_is_exact(data: Path, tmp_path: Path, mode: str) -> None:
    """One run of 2 epochs against one stopped after epoch 1 and resumed."""
    import torch

    from graspsel.checkpoint import load_checkpoint

    # One run of 2 epochs against one stopped after epoch 1 and resumed: same weights, bit
    # for bit, and the same optimiser state and history.
    extra = [f"augment.mode={mode}", "augment.adversarial.lr=0.01"]
    full = train_tiny(data, tmp_path / "full", *extra)
    train_tiny(data, tmp_path / "part", *extra, "train.stop_after_epochs=1")
    first = load_checkpoint(tmp_path / "part" / "last.pt")
    assert first["epoch"] == 1
    resumed = train_tiny(data, tmp_path / "part", resume=tmp_path / "part" / "last.pt")
    assert same_state(full.state_dict(), resumed.state_dict())
    a = load_checkpoint(tmp_path / "full" / "last.pt")
    b = load_checkpoint(tmp_path / "part" / "last.pt")
    assert a["epoch"] == b["epoch"] == 2
    assert [r["train_loss"] for r in a["history"]] == [r["train_loss"] for r in b["history"]]
    if mode == "adversarial":
        pa, pb = a["augmenter"]["params"], b["augmenter"]["params"]
        assert all(torch.equal(pa[k], pb[k]) for k in pa)
        assert (tmp_path / "full" / "grids" / "epoch_002.png").is_file()
    # And the second epoch did train.
    assert not same_state(first["state_dict"], b["state_dict"])


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread and deterministic mode reset afterwards: training tests compare
    weights bit for bit, and 2 cores are shared with the rest of the suite."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
    torch.use_deterministic_algorithms(False)
