"""FolderDataset: fast reads of the folder layout, depth units from the meta JSON, palette and
JPG inputs, clear errors, DataLoader workers giving the same samples as the main process."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")

from graspsel.data.folder import FolderDataset, read_frame  # noqa: E402
from graspsel.data.stats import (  # noqa: E402
    class_frequencies,
    depth_statistics,
    normalization_from_data,
)
from graspsel.data.transforms import Compose, RandomCrop, RandomFlip, RandomScale  # noqa: E402
from tiny_dataset import tiny_frame, write_tiny_dataset  # noqa: E402


@pytest.fixture
def data(tmp_path):
    return write_tiny_dataset(tmp_path / "d", n_train=4, n_test=2)


def test_reads_what_was_written(data):
    ds = FolderDataset(data, "train")
    assert len(ds) == 4 and ds.names[0] == "0000"
    frame = tiny_frame(0)
    s = ds.load(0)
    assert np.array_equal(s["rgb"], frame["rgb"])  # RGB order, not OpenCV's BGR
    assert np.array_equal(s["label"], frame["label"])
    assert s["depth"].dtype == np.float32
    assert np.array_equal(s["depth"], frame["depth"].astype(np.float32) * np.float32(0.001))
    t = ds[0]
    assert t["rgb"].shape == (3, 32, 48) and t["rgb"].dtype == torch.float32
    assert t["depth"].shape == (1, 32, 48) and t["label"].dtype == torch.int64
    assert ds.camera(0).fx == 40.0 and ds.depth_scale() == 0.001
    assert len(FolderDataset(data, "test")) == 2


def test_depth_scale_from_meta_never_guessed(data):
    meta = data / "meta" / "0001.json"
    m = json.loads(meta.read_text())
    m["depth_scale"] = 0.0001
    meta.write_text(json.dumps(m))
    raw = cv2.imread(str(data / "depth" / "0001.png"), cv2.IMREAD_UNCHANGED)
    s, _ = read_frame(data, "0001")
    assert np.allclose(s["depth"], raw * 0.0001)
    assert FolderDataset(data).depth_scale() is None  # frames differ now
    del m["depth_scale"]
    meta.write_text(json.dumps(m))
    with pytest.raises(ValueError, match=r"0001\.json has no depth_scale"):
        FolderDataset(data).load(1)


def test_palette_label_and_jpg(data):
    PIL = pytest.importorskip("PIL.Image")  # only to write the palette PNG

    label = tiny_frame(2)["label"]
    im = PIL.fromarray(label, mode="P")
    im.putpalette([0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255] + [9] * (252 * 3))
    im.save(data / "label" / "0002.png")
    assert cv2.imread(str(data / "label" / "0002.png"), cv2.IMREAD_UNCHANGED).ndim == 3
    rgb = cv2.imread(str(data / "rgb" / "0002.png"))
    (data / "rgb" / "0002.png").unlink()
    cv2.imwrite(str(data / "rgb" / "0002.jpg"), rgb, [cv2.IMWRITE_JPEG_QUALITY, 95])
    s = FolderDataset(data).load(2)
    assert np.array_equal(s["label"], label)
    assert s["rgb"].shape == (32, 48, 3)
    # JPEG is lossy (the frame is noise-textured): compare channel means, which a BGR/RGB
    # swap would change by ~100.
    means = s["rgb"].reshape(-1, 3).mean(0)
    assert means == pytest.approx(rgb[..., ::-1].reshape(-1, 3).mean(0), abs=4)


def test_errors_name_the_file(data, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nosplit\.txt"):
        FolderDataset(data, "nosplit")
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        FolderDataset(tmp_path / "nothing")
    cv2.imwrite(str(data / "label" / "0003.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match=r"0003.*same size"):
        FolderDataset(data).load(3)
    bad = tiny_frame(0)["label"].copy()
    bad[0, 0] = 9
    cv2.imwrite(str(data / "label" / "0000.png"), bad)
    with pytest.raises(ValueError, match=r"label/0000\.png holds \[9\]"):
        FolderDataset(data, num_classes=4).load(0)
    (data / "depth" / "0001.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"0001\.png"):
        FolderDataset(data).load(1)
    with pytest.raises(IndexError):
        FolderDataset(data).load(4)


def test_workers_give_the_same_samples(data):
    t = Compose([RandomScale((0.7, 1.4)), RandomCrop((24, 24), focus_classes=(1,),
                                                     focus_prob=0.5), RandomFlip()])
    ds = FolderDataset(data, "train", transform=t, seed=3)
    ds.set_epoch(2)
    main = [ds[i] for i in range(len(ds))]
    from graspsel.data.folder import seed_worker

    loader = torch.utils.data.DataLoader(ds, batch_size=1, num_workers=2,
                                         worker_init_fn=seed_worker)
    got = list(loader)
    for a, b in zip(main, got):
        assert torch.equal(a["rgb"], b["rgb"][0]) and torch.equal(a["label"], b["label"][0])
        assert torch.equal(a["depth"], b["depth"][0])
    ds.set_epoch(3)
    assert any(not torch.equal(ds[i]["label"], main[i]["label"]) for i in range(len(ds)))


def test_statistics_exclude_holes(data):
    ds = FolderDataset(data, "train")
    mean, std = depth_statistics(ds)
    depths = np.concatenate([ds.load(i)["depth"].ravel() for i in range(len(ds))])
    valid = depths[depths > 0]
    assert valid.size < depths.size  # the frames do have holes
    assert mean == pytest.approx([valid.astype(np.float64).mean()], rel=1e-9)
    assert std == pytest.approx([valid.astype(np.float64).std()], rel=1e-6)
    freq = class_frequencies(ds, 4)
    labels = np.concatenate([ds.load(i)["label"].ravel() for i in range(len(ds))])
    assert freq == pytest.approx(np.bincount(labels, minlength=4) / labels.size)
    norm = normalization_from_data(ds, depth_scale=ds.depth_scale())
    assert norm["depth_mean"] == pytest.approx(mean) and norm["depth_scale"] == 0.001
