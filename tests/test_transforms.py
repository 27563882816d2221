"""Paired transforms: a label pixel moves with its image pixel, holes never blend, focused
crops, flips, colour jitter leaves depth and labels alone."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")

from graspsel.data import transforms as T
from graspsel.labels import IGNORE_INDEX


def _sample(h: int = 40, w: int = 56, seed: int = 0) -> dict:
    """Blocks of 8x8 pixels with a random class each; RGB and depth encode the class, so
    every output pixel can be checked against its label."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 4, size=(h // 8, w // 8)).astype(np.uint8)
    label = np.kron(blocks, np.ones((8, 8), np.uint8))
    rgb = np.stack([label * 60, 255 - label * 60, np.full_like(label, 7)], -1).astype(np.uint8)
    depth = (1.0 + 0.25 * label).astype(np.float32)
    depth[label == 0] = 0.0  # class 0 has no depth: holes
    return {"rgb": rgb, "depth": depth, "label": label, "name": "x"}


def _interior(label: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood has one label (bilinear RGB is exact there); the border
    is left out, its neighbours were cropped away."""
    pad = np.pad(label.astype(np.int32), 1, constant_values=-1)
    same = np.ones(label.shape, bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            same &= pad[dy:dy + label.shape[0], dx:dx + label.shape[1]] == label
    return same


@pytest.mark.parametrize("seed", range(6))
def test_label_moves_with_image(seed):
    t = T.Compose([T.RandomScale((0.6, 1.7)), T.RandomCrop((24, 32), focus_classes=(1, 2),
                                                           focus_prob=0.5), T.RandomFlip(0.5)])
    out = t(_sample(seed=seed), np.random.default_rng(seed))
    label, rgb, depth = out["label"], out["rgb"].astype(int), out["depth"]
    assert label.shape == (24, 32) == rgb.shape[:2] == depth.shape
    labelled = label != IGNORE_INDEX
    inner = _interior(label) & labelled
    assert inner.sum() > 50
    # Where the neighbourhood is uniform the colour is exactly that class's colour.
    assert np.array_equal(rgb[..., 0][inner], label[inner].astype(int) * 60)
    # Depth (nearest) agrees with the label at every labelled pixel, not only inside.
    expect = np.where(label == 0, 0.0, 1.0 + 0.25 * label).astype(np.float32)
    assert np.array_equal(depth[labelled], expect[labelled])
    # And across all labelled pixels the colour agrees almost everywhere (edges blend).
    assert (np.abs(rgb[..., 0][labelled] - label[labelled] * 60) <= 30).mean() > 0.9


@pytest.mark.parametrize("mode", ["nearest", "valid_linear"])
@pytest.mark.parametrize("size", [(17, 23), (40, 56), (97, 131)])
def test_holes_never_blend(mode, size):
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 3.0, size=(40, 56)).astype(np.float32)
    depth[rng.random((40, 56)) < 0.3] = 0.0
    depth[5:9, 10:30] = np.nan  # non-finite counts as a hole too
    out = T.resize_depth(depth, size, mode)
    assert out.shape == size and np.isfinite(out).all()
    valid = out[out != 0]
    assert valid.min() >= 0.5 - 1e-6  # never pulled towards 0 by a hole
    if mode == "nearest":
        assert np.isin(valid, depth[depth > 0]).all()  # every value is a measured value
    # A hole where (and only where) the nearest input pixel is a hole.
    import cv2

    src_hole = (~np.isfinite(depth) | (depth == 0)).astype(np.uint8)
    hole = cv2.resize(src_hole, size[::-1], interpolation=cv2.INTER_NEAREST_EXACT) == 1
    assert np.array_equal(out == 0, hole)


def test_valid_linear_averages_only_valid_neighbours():
    depth = np.array([[1.0, 0.0], [3.0, 0.0]], np.float32)
    out = T.resize_depth(depth, (4, 4), "valid_linear")
    assert set(np.unique(out[:, 2:])) == {0.0}
    left = out[:, :2]
    assert left.min() >= 1.0 and left.max() <= 3.0  # between the valid values, never 0.x


def test_crop_focus_and_padding():
    s = _sample(h=64, w=64, seed=3)
    s["label"][...] = 3
    s["label"][60:62, 2:4] = 1  # a tiny collar in a corner
    hits = 0
    for seed in range(20):
        out = T.RandomCrop((16, 16), focus_classes=(1,), focus_prob=1.0)(
            s, np.random.default_rng(seed))
        hits += int((out["label"] == 1).any())
    assert hits == 20
    small = _sample(h=8, w=8)
    out = T.RandomCrop((12, 16))(small, np.random.default_rng(0))
    assert out["label"].shape == (12, 16)
    pad = out["label"] == IGNORE_INDEX
    assert pad.sum() == 12 * 16 - 64
    assert (out["depth"][pad] == 0).all()
    assert (out["rgb"][pad] == np.array(T.MEAN_RGB, np.uint8)).all()


def test_flip_and_jitter():
    s = _sample()
    out = T.RandomFlip(1.0)(s, np.random.default_rng(0))
    for k in ("rgb", "depth", "label"):
        assert np.array_equal(out[k], s[k][:, ::-1])
    assert T.RandomFlip(0.0)(s, np.random.default_rng(0)) is s
    j = T.ColorJitter(0.4, 0.4, 0.4, 0.1)(s, np.random.default_rng(0))
    assert j["rgb"].dtype == np.uint8 and not np.array_equal(j["rgb"], s["rgb"])
    assert j["depth"] is s["depth"] and j["label"] is s["label"]


def test_hha_depth_and_to_tensor():
    torch = pytest.importorskip("torch")
    s = _sample()
    s["depth"] = np.repeat(s["depth"][..., None], 3, axis=2)
    out = T.Compose([T.RandomScale((1.5, 1.5)), T.RandomFlip(1.0)])(s, np.random.default_rng(0))
    assert out["depth"].shape == (60, 84, 3)
    t = T.to_tensor(out)
    assert t["rgb"].shape == (3, 60, 84) and t["rgb"].dtype == torch.float32
    assert float(t["rgb"].max()) <= 1.0
    assert t["depth"].shape == (3, 60, 84) and t["label"].dtype == torch.int64


def test_bad_arguments():
    with pytest.raises(ValueError, match="scale_range"):
        T.RandomScale((2.0, 1.0))
    with pytest.raises(ValueError, match="focus_prob"):
        T.RandomCrop((8, 8), focus_prob=2.0)
    with pytest.raises(ValueError, match="depth mode"):
        T.resize_depth(np.zeros((4, 4), np.float32), (2, 2), "cubic")
    with pytest.raises(ValueError, match="differ in size"):
        T.RandomFlip(1.0)({"rgb": np.zeros((4, 4, 3), np.uint8), "depth": np.zeros((4, 5)),
                           "label": np.zeros((4, 4), np.uint8)}, np.random.default_rng(0))
