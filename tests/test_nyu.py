"""NYUDv2 reader: label mapping (1..40 -> 0..39, void -> 255), raw depth (.npy metres, PNG mm),
HHA (stored or computed), the transform hook, worker processes, and the real frame."""

from __future__ import annotations

import os

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
torch = pytest.importorskip("torch")

from graspsel.data.hha import hha  # noqa: E402
from graspsel.data.nyu import CAMERA, NUM_CLASSES, NYUDv2, load_frame, map_labels  # noqa: E402
from graspsel.labels import IGNORE_INDEX  # noqa: E402

# Crops of the real frame (row, col): the label holds void, low and high classes there.
CROPS = {"a": (300, 40), "b": (200, 300), "c": (380, 500)}
H, W = 48, 64


def _expected(raw: np.ndarray) -> np.ndarray:
    return np.where(raw == 0, IGNORE_INDEX, raw.astype(np.int64) - 1)


@pytest.fixture
def real_frame(real_data):
    folder = real_data / "nyu_sagate"
    return {
        "rgb": cv2.imread(str(folder / "rgb_0.jpg"))[..., ::-1],
        "depth": np.load(folder / "depth_0.npy"),
        "label": cv2.imread(str(folder / "label_0.png"), cv2.IMREAD_UNCHANGED)[..., 0],
        "hha": cv2.imread(str(folder / "hha_0.jpg"))[..., ::-1],
    }


@pytest.fixture
def tiny(tmp_path, real_frame):
    """A three-frame layout cut from the real frame: a and b with .npy depth and HHA/, c with
    16-bit PNG depth in millimetres and no HHA/ image (so HHA is computed)."""
    root = tmp_path / "nyu"
    for sub in ("RGB", "Depth", "HHA", "Label"):
        (root / sub).mkdir(parents=True)
    crops = {}
    for name, (r, c) in CROPS.items():
        crop = {k: np.ascontiguousarray(v[r:r + H, c:c + W]) for k, v in real_frame.items()}
        crops[name] = crop
        cv2.imwrite(str(root / "RGB" / f"{name}.png"), crop["rgb"][..., ::-1])
        cv2.imwrite(str(root / "Label" / f"{name}.png"), crop["label"])
        if name == "c":
            mm = np.rint(crop["depth"] * 1000).astype(np.uint16)
            cv2.imwrite(str(root / "Depth" / f"{name}.png"), mm)
        else:
            np.save(root / "Depth" / f"{name}.npy", crop["depth"])
            cv2.imwrite(str(root / "HHA" / f"{name}.png"), crop["hha"][..., ::-1])
    (root / "train.txt").write_text("RGB/a.jpg\tLabel/a.png\nRGB/b.jpg\tLabel/b.png\n\n")
    (root / "test.txt").write_text("c\n")
    return root, crops


def test_label_mapping():
    raw = np.array([[0, 1, 2], [39, 40, 0]], np.uint8)
    np.testing.assert_array_equal(map_labels(raw), [[255, 0, 1], [38, 39, 255]])
    with pytest.raises(ValueError, match="41"):
        map_labels(np.array([[41]], np.uint8))


def test_raw_depth_and_labels(tiny):
    root, crops = tiny
    ds = NYUDv2(root, "train")
    assert ds.names == ["a", "b"] and len(ds) == 2 and ds.depth_channels == 1
    for i, name in enumerate(ds.names):
        s = ds.load(i)
        np.testing.assert_array_equal(s["rgb"], crops[name]["rgb"])
        np.testing.assert_array_equal(s["depth"], crops[name]["depth"])
        np.testing.assert_array_equal(s["label"], _expected(crops[name]["label"]))
        t = ds[i]
        assert t["rgb"].dtype == torch.float32 and t["rgb"].shape == (3, H, W)
        assert t["depth"].shape == (1, H, W)
        np.testing.assert_allclose(t["depth"][0].numpy(), crops[name]["depth"])
        assert t["label"].dtype == torch.int64
        np.testing.assert_array_equal(t["label"].numpy(), _expected(crops[name]["label"]))
        np.testing.assert_allclose(t["rgb"].numpy(), crops[name]["rgb"].transpose(2, 0, 1) / 255,
                                   atol=1e-6)
    labels = np.concatenate([ds.load(i)["label"].ravel() for i in range(2)])
    assert IGNORE_INDEX in labels and labels[labels != IGNORE_INDEX].max() < NUM_CLASSES


def test_png_depth_is_millimetres(tiny):
    root, crops = tiny
    s = NYUDv2(root, "test").load(0)
    assert s["name"] == "c" and s["depth"].dtype == np.float32
    np.testing.assert_allclose(s["depth"], crops["c"]["depth"], atol=0.0006)


def test_hha_stored_and_computed(tiny):
    root, crops = tiny
    train = NYUDv2(root, "train", depth="hha")
    assert train.depth_channels == 3
    s = train.load(0)
    assert s["depth"].shape == (H, W, 3) and s["depth"].dtype == np.float32
    np.testing.assert_array_equal(s["depth"], crops["a"]["hha"] / np.float32(255))
    # Channel 0 is disparity (RGB order kept): larger where nearer.
    assert np.corrcoef(s["depth"][..., 0].ravel(), 1 / crops["a"]["depth"].ravel())[0, 1] > 0.9
    assert train[0]["depth"].shape == (3, H, W)
    # Frame c has no HHA/ image: computed from its depth with the crop's intrinsics.
    r, c = CROPS["c"]
    cam = dict(CAMERA, cx=CAMERA["cx"] - c, cy=CAMERA["cy"] - r)
    test = NYUDv2(root, "test", depth="hha", camera=cam)
    got = test.load(0)["depth"]
    depth_c = NYUDv2(root, "test").load(0)["depth"]
    np.testing.assert_array_equal(got, hha(depth_c, cam) / np.float32(255))


def _flip_some(sample, rng):
    if rng.random() < 0.5:
        sample = {k: (np.ascontiguousarray(v[:, ::-1]) if isinstance(v, np.ndarray) else v)
                  for k, v in sample.items()}
    sample["label"] = sample["label"].copy()
    sample["label"][0, 0] = int(rng.integers(0, NUM_CLASSES))
    return sample


def test_transform_hook_is_seeded_per_sample_and_epoch(tiny):
    root, _ = tiny
    seen = []

    def spy(sample, rng):
        assert isinstance(rng, np.random.Generator) and sample["rgb"].dtype == np.uint8
        seen.append(sample["name"])
        return _flip_some(sample, rng)

    ds = NYUDv2(root, "train", transform=spy, seed=3)
    first = ds[1]
    assert seen == ["b"]
    again = ds[1]
    np.testing.assert_array_equal(first["label"].numpy(), again["label"].numpy())
    corners = set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        corners.add(int(ds[1]["label"][0, 0]))
    assert len(corners) > 1  # a fresh generator each epoch


def test_dataloader_workers_match_single_process(tiny):
    root, _ = tiny
    ds = NYUDv2(root, "train", transform=_flip_some, seed=1)
    batches = {}
    for workers in (0, 2):
        loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=workers)
        (batch,) = list(loader)
        batches[workers] = batch
    assert batches[0]["name"] == ["a", "b"] == batches[2]["name"]
    for key in ("rgb", "depth", "label"):
        assert torch.equal(batches[0][key], batches[2][key])
    assert batches[0]["label"].shape == (2, H, W)


def test_errors(tiny, tmp_path):
    root, _ = tiny
    with pytest.raises(ValueError, match="depth"):
        NYUDv2(root, depth="disparity")
    with pytest.raises(FileNotFoundError, match=r"val\.txt"):
        NYUDv2(root, "val")
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        NYUDv2(tmp_path / "nowhere")
    with pytest.raises(TypeError, match="transform"):
        NYUDv2(root, transform=3)
    bad = np.full((H, W), 41, np.uint8)
    cv2.imwrite(str(root / "Label" / "b.png"), bad)
    ds = NYUDv2(root)
    with pytest.raises(ValueError, match=r"Label.b\.png.*41"):
        ds.load(1)
    os.remove(root / "RGB" / "a.png")
    with pytest.raises(FileNotFoundError, match="RGB/a"):
        ds.load(0)
    with pytest.raises(IndexError):
        ds.load(2)
    (root / "Depth" / "c.png").unlink()
    with pytest.raises(FileNotFoundError, match="neither HHA"):
        NYUDv2(root, "test", depth="hha").load(0)


def test_real_frame_layout(tmp_path, real_data, real_frame):
    # The repository layout (RGB/0.jpg, Depth/0.npy, HHA/0.jpg, Label/0.png) over the real
    # files, linked, not copied.
    src = real_data / "nyu_sagate"
    root = tmp_path / "NYUDepthv2"
    for sub, file, dst in (("RGB", "rgb_0.jpg", "0.jpg"), ("Depth", "depth_0.npy", "0.npy"),
                           ("HHA", "hha_0.jpg", "0.jpg"), ("Label", "label_0.png", "0.png")):
        (root / sub).mkdir(parents=True)
        (root / sub / dst).symlink_to(src / file)
    (root / "test.txt").write_text("RGB/0.jpg\tLabel/0.png\n")
    raw = NYUDv2(root, "test")[0]
    assert raw["rgb"].shape == (3, 480, 640) and raw["depth"].shape == (1, 480, 640)
    np.testing.assert_array_equal(raw["depth"][0].numpy(), real_frame["depth"])
    label = raw["label"].numpy()
    np.testing.assert_array_equal(label, _expected(real_frame["label"]))
    assert set(np.unique(label)) == {255, 0, 1, 2, 4, 6, 11, 21, 23, 25, 37, 38, 39}
    hha_t = NYUDv2(root, "test", depth="hha")[0]["depth"]
    np.testing.assert_allclose(hha_t.numpy(), real_frame["hha"].transpose(2, 0, 1) / 255.0,
                               atol=1e-6)
    s = load_frame(root, "0")
    assert s["rgb"].dtype == np.uint8 and s["label"].dtype == np.uint8


def test_with_the_paired_transforms(tiny):
    from graspsel.data.transforms import Compose, RandomCrop, RandomFlip, RandomScale

    root, crops = tiny
    t = Compose([RandomScale((0.8, 1.25)), RandomCrop((32, 40)), RandomFlip()])
    for depth in ("raw", "hha"):
        ds = NYUDv2(root, "train", depth=depth, transform=t, seed=2)
        s = ds[0]
        assert s["rgb"].shape == (3, 32, 40) and s["depth"].shape == (ds.depth_channels, 32, 40)
        values = set(np.unique(s["label"].numpy()).tolist())
        allowed = set(np.unique(_expected(crops["a"]["label"])).tolist()) | {IGNORE_INDEX}
        assert values <= allowed  # nearest sampling: no new class values appear
