"""graspsel.Pipeline: segmentation then selection, input checks, sequences, real Kinect frames.

One module, over 500 lines, so that its module fixtures (the shipped model, scenes) load once
under pytest-xdist's one-module-per-process split."""

from __future__ import annotations

import numpy as np
import pytest

import graspsel
from graspsel.examples import collar_example
from graspsel.pipeline import DEFAULT_FIELD, DEFAULT_MARGIN_CM, Pipeline, PipelineResult

# Pipeline's default selection with a camera (docs/select.md): the field and the margin.
DEFAULTS = {**DEFAULT_FIELD, "margin_cm": DEFAULT_MARGIN_CM}

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")


class FixedMask:
    """A segmenter that returns one given mask, to test what the pipeline does around it."""

    num_classes = 4

    def __init__(self, mask: np.ndarray) -> None:
        self.mask = mask
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def predict(self, rgb, depth, *, return_probs=False):
        self.calls.append((rgb, depth))
        if return_probs:
            return self.mask, np.eye(4, dtype=np.float32)[self.mask].transpose(2, 0, 1)
        return self.mask


def tiny_segmenter(seed: int = 0):
    from graspsel.checkpoint import default_normalization
    from graspsel.models import create
    from graspsel.segmenter import Segmenter

    torch.manual_seed(seed)
    model = create("bifcnet", backbone="mobilenet_v3_large", decoder_channels=16)
    return Segmenter(model, default_normalization(), device="cpu")


@pytest.fixture(scope="module")
def tiny():
    return tiny_segmenter(seed=3)


@pytest.fixture(scope="module")
def scene():
    return collar_example((96, 128))


def test_grasps_are_select_on_the_segmenters_mask(scene):
    seg = FixedMask(scene.mask)
    T = graspsel.default_T_base_camera()
    pipe = Pipeline(seg, camera=scene.camera, T_base_camera=T, radius=2)
    result = pipe.grasps(np.zeros((*scene.mask.shape, 3), np.uint8), scene.depth)
    want = graspsel.select_report(scene.mask, scene.depth, camera=scene.camera,
                                  T_base_camera=T, radius=2)
    assert isinstance(result, PipelineResult)
    assert len(want.grasps) == 2
    assert [(g.side, g.pixel, g.direction) for g in result.grasps] == [
        (g.side, g.pixel, g.direction) for g in want.grasps]
    for got, ref in zip(result.grasps, want.grasps):
        np.testing.assert_allclose(got.pose, ref.pose, atol=1e-6)
        assert got.depth == pytest.approx(ref.depth, abs=1e-6)
    assert result.selection.left == want.left and result.note == ""
    # The segmenter saw metres, holes kept as 0.
    _, depth_seen = seg.calls[0]
    assert depth_seen.dtype == np.float32
    np.testing.assert_allclose(depth_seen, scene.depth * 0.001, rtol=1e-6)
    assert result.grasp("left") is result.grasps[0] and result.grasp("right") is result.grasps[1]
    assert set(result.timings) == {"prepare", "segment", "select", "total"}
    assert result.timings["total"] >= result.timings["segment"] >= 0
    d = result.to_dict()
    assert d["mask"]["pixels"]["outer_edge"] == int((scene.mask == 1).sum())
    assert list(d["grasps"][0]["pixel"]) == list(result.grasps[0].pixel)


def test_float_metres_and_scaled_integer_depth_give_the_same_grasps(scene):
    pipe_mm = Pipeline(FixedMask(scene.mask), camera=scene.camera)
    tenth_mm = (scene.depth.astype(np.uint32) * 10).astype(np.uint16)
    pipe_01 = Pipeline(FixedMask(scene.mask), camera=scene.camera, depth_scale=0.0001)
    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    metres = scene.depth.astype(np.float64) / 1000.0
    metres[scene.depth == 0] = np.nan
    a = pipe_mm.grasps(rgb, scene.depth).grasps
    b = pipe_01.grasps(rgb, tenth_mm).grasps
    c = pipe_mm.grasps(rgb, metres).grasps
    assert [g.pixel for g in a] == [g.pixel for g in b] == [g.pixel for g in c]
    np.testing.assert_allclose([g.point_base for g in a], [g.point_base for g in c], atol=1e-6)


def test_real_segmenter_probabilities_and_mask_agree(tiny):
    pipe = Pipeline(tiny, camera=graspsel.Camera(100.0, 100.0, 31.5, 23.5))
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(600, 900, (48, 64)).astype(np.uint16)
    r = pipe.grasps(rgb, depth, return_probabilities=True)
    assert r.mask.shape == (48, 64) and r.mask.dtype == np.uint8
    assert r.probabilities.shape == (4, 48, 64)
    np.testing.assert_allclose(r.probabilities.sum(0), 1.0, atol=1e-5)
    np.testing.assert_array_equal(r.probabilities.argmax(0), r.mask)
    assert pipe.grasps(rgb, depth).probabilities is None
    np.testing.assert_array_equal(pipe.grasps(rgb, depth).mask, r.mask)


def test_an_hha_model_gets_hha_computed_from_the_depth(scene):
    from graspsel.checkpoint import default_normalization
    from graspsel.data.hha import hha
    from graspsel.models import create
    from graspsel.segmenter import Segmenter

    torch.manual_seed(0)
    model = create("bifcnet", backbone="mobilenet_v3_large", decoder_channels=16,
                   depth_channels=3)
    seg = Segmenter(model, default_normalization(depth_channels=3), device="cpu")
    rgb = np.full((*scene.mask.shape, 3), 100, np.uint8)
    got = Pipeline(seg, camera=scene.camera).grasps(rgb, scene.depth)
    want = seg.predict(rgb, hha(scene.depth * 0.001, scene.camera.matrix()))
    np.testing.assert_array_equal(got.mask, want)
    with pytest.raises(ValueError, match=r"^camera: an HHA model needs"):
        Pipeline(seg).grasps(rgb, scene.depth)


def test_a_checkpoint_path_is_loaded(tmp_path, tiny):
    from graspsel.checkpoint import default_normalization, save_checkpoint

    seg = tiny
    model = seg.module.model
    path = save_checkpoint(tmp_path / "m.pt", model_name=model.registry_name,
                           model_kwargs=model.registry_kwargs, state_dict=model.state_dict(),
                           normalization=default_normalization())
    rgb = np.full((32, 48, 3), 90, np.uint8)
    depth = np.full((32, 48), 0.8, np.float32)
    np.testing.assert_array_equal(Pipeline(str(path)).grasps(rgb, depth).mask,
                                  Pipeline(seg).grasps(rgb, depth).mask)


def test_without_a_shipped_model_the_error_says_so(monkeypatch):
    from graspsel.segmenter import Segmenter

    def missing(device=None, flip=False, channels_last=False, **_):
        raise FileNotFoundError("python/graspsel/weights/bifcnet-synthetic.pt")

    monkeypatch.setattr(Segmenter, "default", staticmethod(missing), raising=False)
    with pytest.raises(FileNotFoundError, match=r"segmenter: no shipped model.*bifcnet-synthetic"):
        Pipeline()


def test_the_shipped_model_is_the_default():
    from graspsel.segmenter import Segmenter

    try:
        Segmenter.default(device="cpu")
    except (AttributeError, FileNotFoundError) as exc:
        pytest.skip(f"no shipped model yet: {exc}")
    # The shipped model runs on the metric view: without a camera the Pipeline says so.
    with pytest.raises(ValueError, match=r"^camera: "):
        Pipeline().grasps(np.zeros((40, 56, 3), np.uint8), np.full((40, 56), 800, np.uint16))
    pipe = Pipeline(camera=graspsel.Camera(40.0, 40.0, 27.5, 19.5))
    r = pipe.grasps(np.zeros((40, 56, 3), np.uint8), np.full((40, 56), 800, np.uint16))
    assert r.mask.shape == (40, 56) and r.mask.max() < 4


Z3 = np.zeros((8, 8, 3), np.uint8)


@pytest.mark.parametrize(
    ("rgb", "depth", "kind", "match"),
    [
        ([[1]], np.zeros((8, 8), np.uint16), TypeError, "^rgb must be a numpy array"),
        (Z3.astype(np.float32), np.zeros((8, 8), np.uint16), TypeError, "^rgb must be uint8"),
        (Z3[..., 0], np.zeros((8, 8), np.uint16), ValueError, r"^rgb must have shape"),
        (Z3, np.zeros((8, 9), np.uint16), ValueError, r"^depth is .*registered"),
        (Z3, np.zeros((8, 8, 1), np.uint16), ValueError, r"^depth must have shape"),
        (Z3, np.zeros((8, 8), np.int16), TypeError, "^depth must be uint16"),
        (Z3, np.full((8, 8), 800.0, np.float32), ValueError,
         r"^depth: float depth is read as metres.*800"),
        (Z3, np.full((8, 8), -1.0), ValueError, "^depth: negative"),
    ],
)
def test_bad_frames_are_refused_naming_the_argument(scene, rgb, depth, kind, match):
    pipe = Pipeline(FixedMask(np.zeros((8, 8), np.uint8)))
    with pytest.raises(kind, match=match):
        pipe.grasps(rgb, depth)


def test_a_depth_scale_that_misplaces_the_garment_is_refused(scene):
    pipe = Pipeline(FixedMask(scene.mask), depth_scale=1.0)  # millimetres read as metres
    with pytest.raises(ValueError, match=r"^depth_scale: 1.0 .*median valid depth at 79\d m"):
        pipe.grasps(np.zeros((*scene.mask.shape, 3), np.uint8), scene.depth)


@pytest.mark.parametrize(
    ("kwargs", "kind", "match"),
    [
        ({"depth_scale": 0.0}, ValueError, "^depth_scale must be positive"),
        ({"depth_scale": "mm"}, TypeError, "^depth_scale must be a number"),
        ({"camera": "kinect"}, TypeError, "^camera must be"),
        ({"camera": {"fx": 1.0}}, ValueError, "^camera: the dict lacks fy, cx, cy"),
        ({"T_base_camera": np.eye(4) * 2}, ValueError, "^T_base_camera"),
        ({"radius": -1}, ValueError, "^radius"),
        ({"no_such_option": 1}, TypeError, "no_such_option"),
        ({"segmenter": 3}, TypeError, "^segmenter must be"),
    ],
)
def test_bad_construction_is_refused_at_once(kwargs, kind, match):
    kwargs = {"segmenter": FixedMask(np.zeros((4, 4), np.uint8)), **kwargs}
    with pytest.raises(kind, match=match):
        Pipeline(**kwargs)


def test_a_model_without_the_edge_classes_is_refused():
    seg = FixedMask(np.zeros((4, 4), np.uint8))
    seg.num_classes = 2
    with pytest.raises(ValueError, match=r"^segmenter: the model predicts 2 classes"):
        Pipeline(seg)


def test_camera_forms_agree(scene):
    cam = scene.camera
    forms = [cam, cam.to_dict(), cam.matrix(), {"K": cam.matrix().tolist()}]
    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    poses = [Pipeline(FixedMask(scene.mask), camera=c).grasps(rgb, scene.depth).grasps[0].pose
             for c in forms]
    for p in poses[1:]:
        np.testing.assert_array_equal(p, poses[0])
    assert Pipeline(FixedMask(scene.mask)).grasps(rgb, scene.depth).grasps[0].pose is None


def test_notes_say_why_a_frame_has_no_grasps(scene):
    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    no_inner = np.where(scene.mask == 2, 3, scene.mask).astype(np.uint8)
    r = Pipeline(FixedMask(no_inner)).grasps(rgb, scene.depth)
    assert r.grasps == [] and "no inner-edge pixels" in r.note and "[0, 1, 3]" in r.note
    r = Pipeline(FixedMask(scene.mask)).grasps(rgb, np.zeros_like(scene.depth))
    assert r.grasps == [] and "lack depth" in r.note and "no valid depth" in r.note



class UnsureLeft(FixedMask):
    """FixedMask whose outer-edge probability is 0.3 left of ``column`` (inner edge second)."""

    def __init__(self, mask: np.ndarray, column: int) -> None:
        super().__init__(mask)
        self.column = column

    def predict(self, rgb, depth, *, return_probs=False):
        mask, probs = super().predict(rgb, depth, return_probs=True)
        probs = probs.copy()
        unsure = (mask == 1) & (np.arange(mask.shape[1])[None, :] < self.column)
        probs[:, unsure] = np.array([0.05, 0.3, 0.45, 0.2], np.float32)[:, None]
        return (mask, probs) if return_probs else mask


def test_min_outer_prob_drops_unsure_outer_pixels_before_selection(scene):
    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    T = graspsel.default_T_base_camera()
    # Sure everywhere (one-hot probabilities): the option changes nothing.
    plain = Pipeline(FixedMask(scene.mask), camera=scene.camera, T_base_camera=T)
    sure = Pipeline(FixedMask(scene.mask), camera=scene.camera, T_base_camera=T,
                    min_outer_prob=0.5)
    a, b = plain.grasps(rgb, scene.depth), sure.grasps(rgb, scene.depth)
    assert [g.pixel for g in a.grasps] == [g.pixel for g in b.grasps] and len(a.grasps) == 2
    assert b.dropped_outer == 0 and b.probabilities is None
    # Unsure on the left half: those pixels become inner edge (their second class), so the
    # selection is select_report on that relabelled mask, and the left grasp moves or goes.
    column = int(np.mean(np.nonzero(scene.mask == 1)[1]))
    seg = UnsureLeft(scene.mask, column)
    r = Pipeline(seg, camera=scene.camera, T_base_camera=T,
                 min_outer_prob=0.5).grasps(rgb, scene.depth, return_probabilities=True)
    unsure = (scene.mask == 1) & (np.arange(scene.mask.shape[1])[None, :] < column)
    relabelled = np.where(unsure, 2, scene.mask).astype(np.uint8)
    want = graspsel.select_report(relabelled, scene.depth, camera=scene.camera,
                                  T_base_camera=T, **DEFAULTS)
    assert [g.pixel for g in r.grasps] == [g.pixel for g in want.grasps]
    assert r.dropped_outer == int(unsure.sum()) > 0
    assert r.to_dict()["dropped_outer"] == r.dropped_outer
    np.testing.assert_array_equal(r.mask, scene.mask)  # the model's own mask comes back
    assert r.probabilities is not None
    # ... and they are the segmenter's own probabilities, unchanged by the relabelling.
    _, probs = seg.predict(rgb, scene.depth, return_probs=True)
    assert r.probabilities.dtype == np.float32
    np.testing.assert_array_equal(r.probabilities, probs)
    assert all(g.pixel[0] >= column for g in r.grasps)
    # Under the threshold's other side nothing is dropped.
    low = Pipeline(seg, camera=scene.camera, min_outer_prob=0.25).grasps(rgb, scene.depth)
    assert low.dropped_outer == 0


def test_prob_fallback_selects_on_the_whole_mask_when_the_gate_costs_a_side(scene):
    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    T = graspsel.default_T_base_camera()
    plain = Pipeline(FixedMask(scene.mask), camera=scene.camera, T_base_camera=T)
    want = plain.grasps(rgb, scene.depth)
    assert len(want.grasps) == 2
    # Every outer-edge pixel unsure: the gate alone leaves nothing to choose from ...
    seg = UnsureLeft(scene.mask, scene.mask.shape[1])
    gated = Pipeline(seg, camera=scene.camera, T_base_camera=T, min_outer_prob=0.5)
    r = gated.grasps(rgb, scene.depth)
    assert r.grasps == [] and not r.fell_back and r.dropped_outer > 0
    # ... and with the fallback the grasps are the whole mask's, said so in the result.
    both = Pipeline(seg, camera=scene.camera, T_base_camera=T, min_outer_prob=0.5,
                    prob_fallback=True)
    f = both.grasps(rgb, scene.depth)
    assert [g.pixel for g in f.grasps] == [g.pixel for g in want.grasps]
    assert [g.point_base for g in f.grasps] == [g.point_base for g in want.grasps]
    assert f.fell_back and f.dropped_outer == 0 and f.note == ""
    assert f.to_dict()["fell_back"] is True
    # Where the gate keeps both sides, the fallback changes nothing.
    column = int(np.mean(np.nonzero(scene.mask == 1)[1]))
    half = UnsureLeft(scene.mask, column)
    a = Pipeline(half, camera=scene.camera, T_base_camera=T, min_outer_prob=0.5)
    b = Pipeline(half, camera=scene.camera, T_base_camera=T, min_outer_prob=0.5,
                 prob_fallback=True)
    ra, rb = a.grasps(rgb, scene.depth), b.grasps(rgb, scene.depth)
    if len(ra.grasps) == 2:
        assert not rb.fell_back and [g.pixel for g in rb.grasps] == [g.pixel for g in ra.grasps]
    else:
        assert rb.fell_back and [g.pixel for g in rb.grasps] == [g.pixel for g in want.grasps]


def _one_hot(mask, second=None):
    """Class probabilities that are sure of ``mask`` (0.8) with ``second`` as the runner-up."""
    probs = np.eye(4, dtype=np.float32)[mask].transpose(2, 0, 1) * 0.7
    probs += 0.1  # each other class 0.1: the runner-up is the lowest class index ...
    if second is not None:  # ... unless given
        probs[second] += 0.05
    return probs


def test_drop_outer_tips_relabels_band_ends_and_stray_pieces_only():
    from graspsel.pipeline import TIP_RADIUS, drop_outer_tips

    mask = np.full((40, 120), 3, np.uint8)
    mask[10:14, 10:110] = 1          # a band 4 px wide and 100 long
    mask[30:33, 50:53] = 1           # a 3x3 stray piece
    probs = _one_hot(mask, second=2)
    out, n = drop_outer_tips(mask, probs, 1)
    changed = out != mask
    assert n == int(changed.sum()) > 0
    assert set(np.unique(out[changed])) == {2}          # the runner-up class, inner edge
    assert not (out[30:33, 50:53] == 1).any()           # the stray piece is gone
    # Mid-band stays; each end loses at most the disc's radius of its length.
    assert (out[10:14, 10 + TIP_RADIUS:110 - TIP_RADIUS] == 1).all()
    assert changed[10:14, 10:12].all() and changed[10:14, 108:110].all()
    assert not changed[:20, 12 + TIP_RADIUS:108 - TIP_RADIUS].any()
    # The input mask is left as it was; no outer edge at all is no change.
    assert (mask[10:14, 10:110] == 1).all()
    blank = np.full((8, 8), 3, np.uint8)
    assert drop_outer_tips(blank, _one_hot(blank), 1) == (blank, 0)


@pytest.mark.parametrize("kwargs, match", [({"radius": 0}, r"^radius"),
                                           ({"radius": 2.5}, r"^radius"),
                                           ({"fraction": 1.5}, r"^fraction")])
def test_drop_outer_tips_checks_its_arguments(kwargs, match):
    from graspsel.pipeline import drop_outer_tips

    mask = np.ones((8, 8), np.uint8)
    with pytest.raises(ValueError, match=match):
        drop_outer_tips(mask, _one_hot(mask), 1, **kwargs)
    with pytest.raises(ValueError, match=r"^probabilities must be"):
        drop_outer_tips(mask, np.zeros((4, 7, 8), np.float32), 1)


class SureTips(FixedMask):
    """FixedMask with one-hot-like probabilities, cloth as every pixel's runner-up."""

    def predict(self, rgb, depth, *, return_probs=False):
        return (self.mask, _one_hot(self.mask, second=3)) if return_probs else self.mask


def test_trim_outer_tips_selects_on_the_trimmed_mask_and_falls_back_in_order(scene):
    from graspsel.pipeline import drop_outer_tips, drop_unsure_outer

    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    T = graspsel.default_T_base_camera()
    seg = SureTips(scene.mask)
    r = Pipeline(seg, camera=scene.camera, T_base_camera=T,
                 trim_outer_tips=True).grasps(rgb, scene.depth)
    probs = _one_hot(scene.mask, second=3)
    trimmed, n = drop_outer_tips(scene.mask, probs, 1)
    want = graspsel.select_report(trimmed, scene.depth, camera=scene.camera, T_base_camera=T,
                                  **DEFAULTS)
    assert [g.pixel for g in r.grasps] == [g.pixel for g in want.grasps]
    assert r.dropped_outer == n > 0 and not r.fell_back
    # With the gate too: trimmed, then gated (the 0.8 sure pixels pass a 0.5 gate) ...
    both = Pipeline(seg, camera=scene.camera, T_base_camera=T, trim_outer_tips=True,
                    min_outer_prob=0.5).grasps(rgb, scene.depth)
    assert [g.pixel for g in both.grasps] == [g.pixel for g in want.grasps]
    # ... and a gate nothing passes, with the fallback, goes to the whole mask (the gate alone
    # drops everything too), saying so.
    plain = graspsel.select_report(scene.mask, scene.depth, camera=scene.camera,
                                   T_base_camera=T, **DEFAULTS)
    f = Pipeline(seg, camera=scene.camera, T_base_camera=T, trim_outer_tips=True,
                 min_outer_prob=0.9, prob_fallback=True).grasps(rgb, scene.depth)
    assert [g.pixel for g in f.grasps] == [g.pixel for g in plain.grasps]
    assert f.fell_back and f.dropped_outer == 0
    _, k = drop_unsure_outer(scene.mask, probs, 1, 0.9)
    assert k == int((scene.mask == 1).sum())
    # Without the fallback the trimmed, gated mask's empty selection stands, with the reason.
    g = Pipeline(seg, camera=scene.camera, T_base_camera=T, trim_outer_tips=True,
                 min_outer_prob=0.9).grasps(rgb, scene.depth)
    assert g.grasps == [] and "band ends (trim_outer_tips)" in g.note
    assert "below min_outer_prob=0.9" in g.note
    with pytest.raises(TypeError, match=r"^trim_outer_tips must be True or False"):
        Pipeline(seg, trim_outer_tips=1)


@pytest.mark.parametrize("kwargs, kind, match", [
    ({"prob_fallback": True}, ValueError, "needs min_outer_prob or trim_outer_tips"),
    ({"prob_fallback": 1, "min_outer_prob": 0.5}, TypeError, "True or False"),
])
def test_prob_fallback_is_checked(kwargs, kind, match):
    with pytest.raises(kind, match=rf"^prob_fallback {match}|^prob_fallback.*{match}"):
        Pipeline(FixedMask(np.zeros((4, 4), np.uint8)), **kwargs)


@pytest.mark.parametrize("value, kind", [(-0.1, ValueError), (1.5, ValueError),
                                         ("0.5", TypeError), (True, TypeError)])
def test_min_outer_prob_must_be_a_probability(value, kind):
    with pytest.raises(kind, match=r"^min_outer_prob"):
        Pipeline(FixedMask(np.zeros((4, 4), np.uint8)), min_outer_prob=value)


def test_a_segmenter_without_probabilities_is_named_when_the_gate_needs_them(scene):
    class MaskOnly:
        num_classes = 4

        def predict(self, rgb, depth, *, return_probs=False):
            return scene.mask

    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    assert len(Pipeline(MaskOnly()).grasps(rgb, scene.depth).grasps) == 2
    with pytest.raises(ValueError, match=r"^segmenter: .*no \(mask, probabilities\) pair; "
                       r"min_outer_prob needs them"):
        Pipeline(MaskOnly(), min_outer_prob=0.9).grasps(rgb, scene.depth)
    with pytest.raises(ValueError, match=r"return_probabilities=True asked for them"):
        Pipeline(MaskOnly()).grasps(rgb, scene.depth, return_probabilities=True)


def test_drop_unsure_outer_checks_the_probabilities_shape():
    from graspsel.pipeline import drop_unsure_outer

    with pytest.raises(ValueError, match=r"^probabilities"):
        drop_unsure_outer(np.ones((4, 4), np.uint8), np.ones((4, 4, 3), np.float32), 1, 0.5)

def test_run_yields_in_order_with_meta_and_names_the_bad_frame(scene):
    pipe = Pipeline(FixedMask(scene.mask), camera=scene.camera)
    rgb = np.zeros((*scene.mask.shape, 3), np.uint8)
    empty = np.zeros_like(scene.depth)
    frames = [(rgb, scene.depth), {"rgb": rgb, "depth": empty, "stamp": 7}]
    results = list(pipe.run(frames))
    assert [len(r.grasps) for r in results] == [2, 0]
    assert results[0].meta == {} and results[1].meta == {"stamp": 7}
    it = pipe.run(iter([(rgb, scene.depth), (rgb, scene.depth[:-1])]))
    assert len(next(it).grasps) == 2  # lazy: the first frame comes before the bad one is read
    with pytest.raises(ValueError, match=r"^frames\[1\]: depth is"):
        next(it)
    with pytest.raises(ValueError, match=r"^frames\[0\]: the dict lacks depth"):
        list(pipe.run([{"rgb": rgb}]))
    with pytest.raises(TypeError, match=r"^frames\[0\]: expected"):
        list(pipe.run([rgb]))


def test_pipeline_is_exported_lazily():
    assert graspsel.Pipeline is Pipeline
    assert "Pipeline" in graspsel.__all__


# Real Kinect frames: (folder, rgb, depth, metres per unit or None for float, fx, fy, cx, cy).
REAL_FRAMES = [
    ("nyu_sagate", "rgb_0.jpg", "depth_0.npy", None, 518.8579, 519.4696, 325.5824, 253.7362),
    ("nyu_rcnn", "rgb.png", "depth_raw.png", 0.001, 518.8579, 519.4696, 285.5824, 208.7362),
    ("kinect2_esanet", "rgb.png", "depth.png", 0.0001, 365.0, 365.0, 256.0, 212.0),
    ("nyu_sgacnet", "rgb.png", "depth.png", 0.001, 518.8579, 519.4696, 325.5824, 253.7362),
    ("tum", "rgb.png", "depth.png", 0.0002, 525.0, 525.0, 319.5, 239.5),
]


def read_real(folder, rgb_name, depth_name):
    rgb = cv2.imread(str(folder / rgb_name), cv2.IMREAD_COLOR)[..., ::-1].copy()
    path = folder / depth_name
    depth = (np.load(path) if path.suffix == ".npy"
             else cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
    return rgb, depth


def test_real_kinect_frames_run_through_the_pipeline(real_data, tiny):
    seg = tiny
    for name, rgb_name, depth_name, scale, *K in REAL_FRAMES:
        folder = real_data / name
        if not (folder / rgb_name).is_file():
            pytest.skip(f"{folder / rgb_name} is missing")
        rgb, depth = read_real(folder, rgb_name, depth_name)
        camera = graspsel.Camera(*K)
        pipe = Pipeline(seg, camera=camera, depth_scale=scale or 0.001)
        r = pipe.grasps(rgb, depth, return_probabilities=True)
        assert r.mask.shape == depth.shape and r.mask.dtype == np.uint8, name
        assert r.mask.max() < 4 and np.isfinite(r.probabilities).all(), name
        for g in r.grasps:
            assert np.isfinite(g.pose).all() and 0.2 < g.depth < 10.0, name
        # The selection on real depth with its holes: a collar drawn over the frame gets
        # grasps whose depth comes only from valid pixels, or a note saying why not.
        h, w = depth.shape
        collar = collar_example((h, w)).mask
        r2 = Pipeline(FixedMask(collar), camera=camera,
                      depth_scale=scale or 0.001).grasps(rgb, depth)
        metres = depth * scale if scale else np.nan_to_num(depth)
        for g in r2.grasps:
            u, v = g.pixel
            near = [metres[v + dv, u + du] for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1))
                    if 0 <= u + du < w and 0 <= v + dv < h and metres[v + dv, u + du] > 0]
            assert g.depth == pytest.approx(np.mean(near), abs=1e-5), name
            assert np.isfinite(g.pose).all()
        assert len(r2.grasps) == 2 or r2.note, name


# `graspsel grasp` on image files.


class CollarSegmenter:
    num_classes = 4

    def predict(self, rgb, depth, *, return_probs=False):
        mask = collar_example(rgb.shape[:2]).mask
        if return_probs:  # certain of every pixel, as the commands' probability gate reads it
            return mask, np.eye(4, dtype=np.float32)[mask].transpose(2, 0, 1)
        return mask


def write_frame(tmp_path, scene, T=None):
    import json

    rgb = np.random.default_rng(1).integers(0, 256, (*scene.mask.shape, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb[..., ::-1])
    cv2.imwrite(str(tmp_path / "depth.png"), scene.depth)
    cam = {**scene.camera.to_dict(), "depth_scale": 0.001}
    if T is not None:
        cam["T_base_camera"] = np.asarray(T).tolist()
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    return rgb, ["--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / "depth.png"),
                 "--camera", str(tmp_path / "camera.json")]


def test_grasp_command_on_files_matches_select(tmp_path, monkeypatch, scene):
    import json

    from graspsel import cli
    from graspsel.commands import grasp as grasp_cmd

    T = graspsel.default_T_base_camera()
    T[:3, 3] = [0.1, -0.2, 0.9]
    _, files = write_frame(tmp_path, scene, T)
    monkeypatch.setattr(grasp_cmd, "_segmenter", lambda args: CollarSegmenter())
    out, png = tmp_path / "g.json", tmp_path / "o.png"
    assert cli.main(["grasp", *files, "--out", str(out), "--overlay", str(png)]) == 0
    d = json.loads(out.read_text())
    want = graspsel.select(scene.mask, scene.depth, camera=scene.camera, T_base_camera=T,
                           **DEFAULTS)
    assert [tuple(g["pixel"]) for g in d["grasps"]] == [g.pixel for g in want]
    np.testing.assert_allclose([g["point_base"] for g in d["grasps"]],
                               [g.point_base for g in want], atol=1e-6)
    assert d["camera"] == scene.camera.to_dict() and d["note"] == ""
    # --direction paper --margin-cm 0: the paper's rule, which picks otherwise on this collar
    assert cli.main(["grasp", *files, "--out", str(out), "--direction", "paper",
                     "--margin-cm", "0"]) == 0
    paper = graspsel.select(scene.mask, scene.depth, camera=scene.camera, T_base_camera=T)
    got = [tuple(g["pixel"]) for g in json.loads(out.read_text())["grasps"]]
    assert got == [g.pixel for g in paper] != [g.pixel for g in want]
    assert cv2.imread(str(png)).shape == (*scene.mask.shape, 3)
    # --T-base-camera overrides the camera file's transform.
    (tmp_path / "T.json").write_text(json.dumps({"T_base_camera": np.eye(4).tolist()}))
    assert cli.main(["grasp", *files, "--T-base-camera", str(tmp_path / "T.json"),
                     "--out", str(out)]) == 0
    d2 = json.loads(out.read_text())
    np.testing.assert_allclose(d2["grasps"][0]["point_base"], d2["grasps"][0]["point_camera"])


def test_grasp_command_with_a_checkpoint(tmp_path, scene, tiny, capsys):
    import json

    from graspsel import cli
    from graspsel.checkpoint import default_normalization, save_checkpoint
    from graspsel.segmenter import Segmenter

    model = tiny.module.model
    ckpt = save_checkpoint(tmp_path / "m.pt", model_name=model.registry_name,
                           model_kwargs=model.registry_kwargs, state_dict=model.state_dict(),
                           normalization=default_normalization())
    rgb, files = write_frame(tmp_path, scene)
    assert cli.main(["grasp", *files, "--checkpoint", str(ckpt)]) == 0
    d = json.loads(capsys.readouterr().out)
    want = Pipeline(tiny, min_outer_prob=0.9, prob_fallback=True).grasps(rgb, scene.depth)
    assert d["mask"]["pixels"] == want.to_dict()["mask"]["pixels"]
    assert d["grasps"] == want.to_dict()["grasps"]
    # --flip segments with the flip-averaging Segmenter of the same checkpoint.
    assert cli.main(["grasp", *files, "--checkpoint", str(ckpt), "--flip"]) == 0
    d = json.loads(capsys.readouterr().out)
    flipped = Segmenter.from_checkpoint(ckpt, device="cpu", flip=True)
    want = Pipeline(flipped).grasps(rgb, scene.depth)
    assert d["mask"]["pixels"] == want.to_dict()["mask"]["pixels"]
    # --channels-last segments with the NHWC Segmenter of the same checkpoint.
    assert cli.main(["grasp", *files, "--checkpoint", str(ckpt), "--channels-last"]) == 0
    d = json.loads(capsys.readouterr().out)
    nhwc = Segmenter.from_checkpoint(ckpt, device="cpu", channels_last=True)
    assert nhwc.channels_last
    want = Pipeline(nhwc).grasps(rgb, scene.depth)
    assert d["mask"]["pixels"] == want.to_dict()["mask"]["pixels"]


def test_grasp_command_gates_on_the_outer_edge_probability(tmp_path, monkeypatch, scene,
                                                          capsys):
    import json

    from graspsel import cli
    from graspsel.commands import _gate
    from graspsel.commands import grasp as grasp_cmd

    _, files = write_frame(tmp_path, scene)
    # Every outer-edge pixel at probability 0.3: a 0.5 gate without its fallback leaves nothing
    monkeypatch.setattr(grasp_cmd, "_segmenter",
                        lambda args: UnsureLeft(scene.mask, scene.mask.shape[1]))
    off = ["--no-trim-outer-tips"]  # the gate alone, whatever the trimming's default
    assert cli.main(["grasp", *files, "--min-outer-prob", "0.5", "--no-prob-fallback",
                     *off]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["grasps"] == [] and d["dropped_outer"] > 0 and not d["fell_back"]
    assert d["gate"] == {"min_outer_prob": 0.5, "trim_outer_tips": False, "prob_fallback": False}
    # ... by default the gate is on at 0.9 with its fallback, which chooses on the whole mask
    # (the trimming, where on by default, is gated away with every other outer-edge pixel)
    want = graspsel.select(scene.mask, scene.depth, camera=scene.camera,
                           T_base_camera=graspsel.default_T_base_camera(), **DEFAULTS)
    assert cli.main(["grasp", *files]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["gate"] == {"min_outer_prob": _gate.DEFAULT_MIN_OUTER_PROB,
                         "trim_outer_tips": _gate.DEFAULT_TRIM_OUTER_TIPS, "prob_fallback": True}
    assert [tuple(g["pixel"]) for g in d["grasps"]] == [g.pixel for g in want]
    assert d["fell_back"] and d["dropped_outer"] == 0
    # ... and a gate under 0.3, or none, drops nothing.
    for gate in ("0.25", "off"):
        assert cli.main(["grasp", *files, "--min-outer-prob", gate, *off]) == 0
        d = json.loads(capsys.readouterr().out)
        assert d["dropped_outer"] == 0 and not d["fell_back"]
        assert [tuple(g["pixel"]) for g in d["grasps"]] == [g.pixel for g in want]
    assert d["gate"] == {"min_outer_prob": None, "trim_outer_tips": False, "prob_fallback": False}
    for argv, message in ((["--min-outer-prob", "off", "--prob-fallback", *off],
                           "--prob-fallback: needs a filter to fall back from"),
                          (["--min-outer-prob", "1.5"], "--min-outer-prob: must lie in 0..1")):
        assert cli.main(["grasp", *files, *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"graspsel grasp: error: {message}") and err.count("\n") == 1
    assert cli.main(["grasp", *files, "--min-outer-prob", "high"]) == 2
    assert capsys.readouterr().err == ("graspsel grasp: error: --min-outer-prob: expected a "
                                       "probability or 'off', got 'high'\n")


def test_grasp_command_errors_are_one_line_and_write_nothing(tmp_path, monkeypatch, scene,
                                                             capsys):
    import json

    from graspsel import cli
    from graspsel.segmenter import Segmenter

    def missing(device=None, flip=False, channels_last=False, **_):
        raise FileNotFoundError("no weights here")

    monkeypatch.setattr(Segmenter, "default", staticmethod(missing), raising=False)
    _, files = write_frame(tmp_path, scene)
    wrong_size = tmp_path / "meta.json"  # the layout graspsel synth writes, for 640x480
    wrong_size.write_text(json.dumps({"camera": {**scene.camera.to_dict(), "width": 640,
                                                 "height": 480}, "depth_scale": 0.001}))
    out = tmp_path / "g.json"
    cases = [
        (files[:4], "--camera: required"),
        ([*files, "--overlay", str(tmp_path / "o.xyz")], "--overlay: "),
        ([*files, "--checkpoint", str(tmp_path / "none.pt")],
         f"--checkpoint: {tmp_path / 'none.pt'}: no such file"),
        ([*files[:4], "--camera", str(wrong_size)], "--camera: describes a 640x480 image but "
         "--rgb is 128x96"),
        ([*files, "--device", "gpu0"], "--device: 'gpu0' is not a torch device"),
        (files, "--checkpoint: not given, and segmenter: no shipped model found (no weights"),
        ([*files, "--rgb-topic", "/x"], "--rgb-topic: only with --bag"),
    ]
    for argv, message in cases:
        assert cli.main(["grasp", *argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(f"graspsel grasp: error: {message}") and err.count("\n") == 1, err
        assert not out.exists()
