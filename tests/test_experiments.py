"""The experiments runner (benchmarks/experiments.py) and its regression baseline
(graspsel.models.regressor, benchmarks/baselines/grasp_regression.py), on tiny inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")
pytest.importorskip("cv2")

import graspsel  # noqa: E402
from benchmarks.baselines import grasp_regression as gr  # noqa: E402
from graspsel.models import create  # noqa: E402
from graspsel.models import regressor as reg  # noqa: E402
from tiny_dataset import write_tiny_dataset  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("reg"), n_train=4, n_test=2,
                              size=(48, 64))


# --- the model -------------------------------------------------------------------------------

def test_regressor_outputs_two_grasps_in_the_frame_with_unit_directions():
    torch.manual_seed(0)
    model = create("grasp_regressor", input_size=(64, 64))
    rgb, depth = torch.rand(3, 3, 64, 64), torch.rand(3, 1, 64, 64) * 2
    depth[:, :, :8] = 0  # holes
    out = model(rgb, depth)
    assert out.shape == (3, 2, 4)
    assert torch.isfinite(out).all()
    assert ((out[..., :2] > 0) & (out[..., :2] < 1)).all()
    assert torch.allclose(out[..., 2:].norm(dim=-1), torch.ones(3, 2), atol=1e-5)
    out.sum().backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert model.registry_name == "grasp_regressor"
    assert model.registry_kwargs["input_size"] == (64, 64)


def test_regressor_starts_pointing_outwards_on_each_side():
    model = create("grasp_regressor", input_size=(32, 32)).eval()
    out = model(torch.rand(1, 3, 32, 32), torch.rand(1, 1, 32, 32))[0]
    assert out[0, 2] < -0.9 and out[1, 2] > 0.9  # left grasp points left, right one right


@pytest.mark.parametrize("kwargs, match", [
    ({"backbone": "vgg16"}, "backbone"),
    ({"input_size": (16, 64)}, "input_size"),
    ({"depth_std": 0.0}, "depth_std"),
])
def test_regressor_bad_construction_names_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        create("grasp_regressor", **kwargs)


def test_regressor_bad_inputs_name_the_argument():
    model = create("grasp_regressor", input_size=(32, 32))
    with pytest.raises(ValueError, match="rgb"):
        model(torch.rand(1, 4, 32, 32), torch.rand(1, 1, 32, 32))
    with pytest.raises(ValueError, match="depth"):
        model(torch.rand(1, 3, 32, 32), torch.rand(1, 1, 32, 31))
    with pytest.raises(ValueError, match="depth"):
        reg.frame_tensors(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9), np.float32), (32, 32))


def test_regressed_grasps_are_grasp_at_on_the_predicted_pixels():
    torch.manual_seed(1)
    model = create("grasp_regressor", input_size=(32, 48))
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    depth = np.full((60, 80), 0.9, np.float32)
    cam = graspsel.Camera(60.0, 60.0, 40.0, 30.0)
    tuples = reg.predict_tuples(model, rgb, depth)
    grasps = reg.regressed_grasps(model, rgb, depth, camera=cam)
    assert [g.side for g in grasps] == ["left", "right"]
    for g, (u, v, dc, ds) in zip(grasps, tuples):
        assert 0 <= u <= 79 and 0 <= v <= 59
        want = graspsel.grasp_at(depth, round(u), round(v), (dc, ds), camera=cam,
                                 side=g.side)
        assert g.pixel == want.pixel and np.allclose(g.point_base, want.point_base)
    # No depth near a predicted pixel: that side gives no grasp rather than a made-up one.
    assert reg.regressed_grasps(model, rgb, np.zeros_like(depth), camera=cam) == []


# --- its training ----------------------------------------------------------------------------

def test_targets_are_select_on_the_exact_labels(tiny_data):
    from graspsel.data.folder import read_frame

    t = gr.regression_targets(tiny_data, ["0000", "0001"])
    assert t["targets"].shape == (len(t["names"]), 2, 4)
    assert t["names"], "the tiny frames have a collar with two grasps"
    sample, _ = read_frame(tiny_data, t["names"][0])
    want = graspsel.select(sample["label"], sample["depth"])
    h, w = sample["label"].shape
    got = t["targets"][0]
    for g, row in zip(want, got):
        assert np.allclose(row, [g.pixel[0] / w, g.pixel[1] / h, *g.direction], atol=1e-6)


def test_flip_swaps_the_sides_and_mirrors_them():
    target = torch.tensor([[[0.2, 0.5, -0.6, -0.8], [0.7, 0.4, 0.8, -0.6]]])
    rgb, depth = torch.rand(1, 3, 8, 10), torch.rand(1, 1, 8, 10)
    fr, fd, ft = gr._flip(rgb, depth, target)
    assert torch.allclose(ft, torch.tensor([[[0.3, 0.4, -0.8, -0.6], [0.8, 0.5, 0.6, -0.8]]]))
    assert torch.equal(fr[..., 0], rgb[..., -1]) and torch.equal(fd[..., 0], depth[..., -1])


def test_training_runs_resumes_exactly_and_loads(tiny_data, tmp_path):
    names = ["0000", "0001", "0002", "0003"]
    kw = dict(train_names=names, val_names=["0004"], batch_size=2, input_size=(32, 48),
              lr=1e-3, seed=0)
    straight = gr.train_regressor(tiny_data, tmp_path / "a", epochs=2, **kw)
    gr.train_regressor(tiny_data, tmp_path / "b", epochs=2, stop_after=1, **kw)
    assert torch.load(tmp_path / "b" / "last.pt", weights_only=True)["epoch"] == 1
    resumed = gr.train_regressor(tiny_data, tmp_path / "b", epochs=2, **kw)
    a, b = gr.load_regressor(straight), gr.load_regressor(resumed)
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.allclose(pa.float(), pb.float(), atol=1e-6), name
    info = json.loads((tmp_path / "a" / "targets.json").read_text())
    assert info["train_frames"] + len(info["train_skipped"]) == 4
    hist = torch.load(straight, weights_only=True)["history"]
    assert [h["epoch"] for h in hist] == [1, 2]
    assert all(np.isfinite(h["train_loss"]) and "val_median_px" in h for h in hist)
    # A finished run returns at once without touching its checkpoint.
    mtime = straight.stat().st_mtime_ns
    assert gr.train_regressor(tiny_data, tmp_path / "a", epochs=2, **kw) == straight
    assert straight.stat().st_mtime_ns == mtime


def test_load_regressor_refuses_a_segmentation_checkpoint(tmp_path):
    from graspsel.checkpoint import default_normalization, save_checkpoint

    model = create("bifcnet", backbone="resnet18_slim", decoder_channels=16)
    path = save_checkpoint(tmp_path / "seg.pt", model_name="bifcnet",
                           model_kwargs=model.registry_kwargs, state_dict=model.state_dict(),
                           normalization=default_normalization())
    with pytest.raises(ValueError, match="not a grasp_regressor"):
        gr.load_regressor(path)
