"""Scoring a model: ``evaluate`` counts a confusion matrix over a loader at full frame size
(as inference does), ``evaluate_checkpoint`` scores a checkpoint as ``graspsel eval`` does: on
the frames as ``Segmenter.predict`` segments them (``at="frame"``) or, for a metric-view
checkpoint, on its views as training's validation does (``at="view"``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor, nn

from graspsel.checkpoint import load_checkpoint
from graspsel.labels import IGNORE_INDEX
from graspsel.metrics import ConfusionMatrix
from graspsel.train.building import TensorModel, build_dataset, class_names_of

# Where ``evaluate_checkpoint`` scores a metric-view checkpoint (``graspsel eval --at``).
AT = ("frame", "view")


@torch.no_grad()
def evaluate(
    model: Callable[[Tensor, Tensor], Tensor],
    loader: Any,
    device: torch.device,
    num_classes: int,
    *,
    pad_multiple: int = 16,
    rgb_fill: Any = (0.485, 0.456, 0.406),
    on_frame: Callable[[dict[str, Any], Tensor], None] | None = None,
    flip: bool = False,
    scales: Sequence[float] = (1.0,),
) -> ConfusionMatrix:
    """Segment every frame of ``loader`` at its full size and count a confusion matrix (summed
    over processes under torch.distributed).

    Frames are padded on the bottom and right to a multiple of ``pad_multiple`` with the mean
    colour and "no depth", as ``graspsel.Segmenter`` does at inference, so training-time
    scores are the scores of the model a user loads; for the same reason it runs in float32
    whatever the training autocast.

    Args:
        model: the tensor-level model (``model(rgb01, depth) -> logits``), not DDP-wrapped.
        loader: tensor-level batches.
        device: where the model is.
        num_classes: number of classes.
        pad_multiple: the encoder's output stride.
        rgb_fill: the padding colour in [0, 1].
        on_frame: called with each batch and its predicted class indices (N, H, W), e.g. to
            score the grasps the predictions give (``graspsel eval --grasps``).
        flip: average each frame's class probabilities with its mirror image's, as
            ``Segmenter(flip=True)`` does (``graspsel.segmenter.class_probabilities``).
        scales: average the class probabilities over the frame resized by these factors, as
            ``Segmenter(scales=...)`` does.
    """
    from graspsel.segmenter import class_probabilities

    tta = flip or tuple(float(s) for s in scales) != (1.0,)

    was_training = model.training if isinstance(model, nn.Module) else False
    if isinstance(model, nn.Module):
        model.eval()
    cm = ConfusionMatrix(num_classes, IGNORE_INDEX)
    fill = torch.tensor(list(rgb_fill), dtype=torch.float32, device=device).view(1, 3, 1, 1)

    def padded(rgb: Tensor, depth: Tensor) -> Tensor:
        h, w = rgb.shape[-2:]
        ph, pw = -h % pad_multiple, -w % pad_multiple
        if ph or pw:
            rgb = nn.functional.pad(rgb - fill, (0, pw, 0, ph)) + fill
            depth = nn.functional.pad(depth, (0, pw, 0, ph))
        return model(rgb, depth)[..., :h, :w]

    for batch in loader:
        rgb = batch["rgb"].to(device)
        depth = batch["depth"].to(device)
        label = batch["label"].to(device)
        if tta:
            pred = class_probabilities(padded, rgb, depth, flip=flip, scales=scales).argmax(1)
        else:
            pred = padded(rgb, depth).argmax(1)
        cm.update(pred, label)
        if on_frame is not None:
            on_frame(batch, pred)
    if was_training and isinstance(model, nn.Module):
        model.train()
    return cm.all_reduce()


def evaluate_checkpoint(
    checkpoint: str | Path,
    data: str | Path,
    split: str = "test",
    *,
    data_format: str | None = None,
    device: str | None = None,
    grasps: bool = False,
    flip: bool = False,
    scales: Sequence[float] = (1.0,),
    at: str = "frame",
) -> tuple[dict[str, Any], ConfusionMatrix, list[str], int]:
    """Score a checkpoint on a dataset split as ``graspsel eval`` does: the checkpoint's model,
    normalisation and recipe sections (dataset format, modality, resize), every frame at full
    size through :func:`evaluate`.

    A checkpoint trained on metric views (its config's ``data.view``) is scored by default at
    the frame's own pixels: each frame goes through ``Segmenter.predict`` with the frame's
    camera (the view found in its depth, the probabilities mapped back to the frame), as a
    user's frames are segmented. A frame whose depth shows no garment (``metric.
    NoGarmentError``) is scored as all background, what a user gets from it (no mask, no
    grasps), and counted under ``scores["no_garment"]``.

    Args:
        checkpoint: any checkpoint ``save_checkpoint`` writes (training or shipping).
        data: the dataset folder.
        split: the split list to score.
        data_format: overrides the checkpoint's ``data.format``.
        device: torch device (default CUDA if available).
        grasps: also count the grasps ``graspsel.select`` finds on each predicted mask and on
            the labels (:class:`graspsel.metrics.GraspTally`, under ``scores["grasps"]``).
        flip: test-time flip averaging (:func:`evaluate`).
        scales: test-time multi-scale averaging (:func:`evaluate`).
        at: ``"frame"`` scores the frames as given; ``"view"`` (metric-view checkpoints only,
            else a ValueError naming ``--at``) scores the metric views training validates on.
            For a frame-mode checkpoint ``"frame"`` is the one scoring there is.

    Returns:
        (scores as ``ConfusionMatrix.to_dict``, plus ``no_garment`` for a metric-view
        checkpoint at ``"frame"``; the confusion matrix, class names, frames).
    """
    from graspsel.models import create
    from graspsel.segmenter import NormalizedModel
    from graspsel.train.config import defaults, merge, recipe_sections

    if at not in AT:
        raise ValueError(f"--at: must be one of {', '.join(AT)}, got {at!r}")
    if not Path(data).is_dir():
        raise FileNotFoundError(f"--data: {data} is not a folder")
    ckpt = load_checkpoint(checkpoint)
    config = defaults()
    if ckpt.get("config"):
        config = merge(config, recipe_sections(ckpt["config"]), f"the config in {checkpoint}")
    if at == "view" and config["data"]["view"] is None:
        raise ValueError(f"--at view: {checkpoint} records no metric view (data.view is null: it "
                         "was trained on frames as they come, so its views are the frames); "
                         "use --at frame")
    model = create(ckpt["model"]["name"], **ckpt["model"]["kwargs"])
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise ValueError(f"--checkpoint: the state dict does not fit model "
                         f"{ckpt['model']['name']!r}: {exc}") from None
    num_classes = int(model.num_classes)
    config["model"]["num_classes"] = num_classes
    if data_format:
        config["data"]["format"] = data_format
    if getattr(model, "depth_channels", 1) == 3:
        config["data"]["modality"] = "hha"
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if at == "frame" and config["data"]["view"] is not None:
        # The frames untransformed: the metric view is Segmenter's to take, as for a user.
        dataset = build_dataset(config, data, split, train=False, transform=None)
        cm, no_garment, tally = _score_frames(checkpoint, dataset, config, dev, num_classes,
                                              grasps=grasps, flip=flip, scales=scales)
        names = class_names_of(config, dataset)
        scores = cm.to_dict(names)
        scores["no_garment"] = no_garment
        if tally is not None:
            scores["grasps"] = tally.to_dict()
        return scores, cm, names, len(dataset)
    dataset = build_dataset(config, data, split, train=False)
    net = TensorModel(NormalizedModel(model, ckpt["normalization"])).to(dev)
    loader = torch.utils.data.DataLoader(dataset, batch_size=1,
                                         num_workers=config["data"]["workers"])
    on_frame, tally = _grasp_counter(dataset, config) if grasps else (None, None)
    cm = evaluate(net, loader, dev, num_classes, pad_multiple=config["eval"]["pad_multiple"],
                  rgb_fill=ckpt["normalization"]["rgb_mean"], on_frame=on_frame, flip=flip,
                  scales=scales)
    names = class_names_of(config, dataset)
    scores = cm.to_dict(names)
    if tally is not None:
        scores["grasps"] = tally.to_dict()
    return scores, cm, names, len(dataset)


def _score_frames(checkpoint: str | Path, dataset: Any, config: Mapping[str, Any],
                  device: torch.device, num_classes: int, *, grasps: bool, flip: bool,
                  scales: Sequence[float]) -> tuple[ConfusionMatrix, dict[str, Any], Any]:
    """A metric-view checkpoint's confusion matrix at the frames' own pixels, each frame
    segmented by ``Segmenter.predict`` (the one metric-view inference there is), with its
    no-garment count and, with ``grasps``, the grasp tally on the frame-level masks.

    ``dataset`` gives untransformed frames (``load(i)``: rgb uint8, depth metres, label,
    camera).
    """
    from graspsel.inference import metric
    from graspsel.metrics import GraspTally
    from graspsel.segmenter import Segmenter

    if grasps:
        _check_grasp_data(config)
    # torch's thread count is the caller's choice here as in `evaluate` (Segmenter's own
    # default, half the CPUs, is an inference default).
    seg = Segmenter.from_checkpoint(checkpoint, device=device, backend="torch",
                                    pad_multiple=config["eval"]["pad_multiple"], flip=flip,
                                    scales=scales, threads=torch.get_num_threads(),
                                    view="metric")
    cm = ConfusionMatrix(num_classes, IGNORE_INDEX)
    tally = GraspTally() if grasps else None
    missed: list[str] = []
    for i in range(len(dataset)):
        sample = dataset.load(i)
        name = sample.get("name", str(i))
        camera = sample.get("camera")
        if camera is None:
            raise ValueError(f"--data: frame {name!r} has no camera (fx, fy, cx, cy): the "
                             "checkpoint's metric view needs the intrinsics of every frame")
        try:
            pred = seg.predict(sample["rgb"], sample["depth"], camera=camera)
        except metric.NoGarmentError:
            # What a user gets from such a frame is no mask: all background, so a frame whose
            # garment the depth rule misses costs its labelled pixels instead of vanishing.
            pred = np.zeros(sample["label"].shape, np.uint8)
            missed.append(str(name))
        cm.update(pred, sample["label"])
        if tally is not None:
            meta = dataset.meta(i)
            tally.update(pred, sample["label"], sample["depth"], dataset.camera(i),
                         T_base_camera=meta.get("T_base_camera"))
    return cm, {"frames": len(missed), "names": missed}, tally


def _check_grasp_data(config: Mapping[str, Any]) -> None:
    """``--grasps`` needs metric depth and the frames' own cameras."""
    if config["data"]["format"] != "folder" or config["data"]["modality"] != "depth":
        raise ValueError("--grasps: needs a folder dataset with depth (grasps need metric depth)")


def _grasp_counter(dataset: Any, config: Mapping[str, Any]) -> tuple[Callable, Any]:
    """An ``on_frame`` callback for :func:`evaluate` that feeds a GraspTally, and the tally.

    The loader runs in dataset order with batch size 1, so the i-th call is frame i.
    """
    from graspsel.metrics import GraspTally

    _check_grasp_data(config)
    if config["data"]["resize"] is not None:
        raise ValueError("--grasps: the checkpoint's config resizes frames (data.resize), so "
                         "the frames' cameras no longer fit them")
    tally = GraspTally()
    counter = iter(range(len(dataset)))

    def on_frame(batch: dict[str, Any], pred: Tensor) -> None:
        i = next(counter)
        meta = dataset.meta(i)
        depth = batch["depth"][0, 0].cpu().numpy()  # metres, 0 = hole
        tally.update(pred[0].cpu().numpy(), batch["label"][0].cpu().numpy(), depth,
                     dataset.camera(i), T_base_camera=meta.get("T_base_camera"))

    return on_frame, tally
