"""The training loop behind `graspsel train`: main, train_one_epoch, evaluate (the torchvision
references shape), with exact resume, AMP on CUDA and DistributedDataParallel under torchrun."""

from __future__ import annotations

import csv
import inspect
import io
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor, nn

from graspsel.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from graspsel.io import atomic_write
from graspsel.labels import CLASS_NAMES, IGNORE_INDEX
from graspsel.metrics import ConfusionMatrix
from graspsel.train.config import dump_config
from graspsel.train.losses import SegmentationLoss, class_weights_from_frequencies

LossFn = Callable[[Tensor, Tensor], Tensor]


# ---------------------------------------------------------------------------- processes


class Processes:
    """This process's place in a torchrun job (or a single process): rank, world size, device.

    Under torchrun (``WORLD_SIZE`` > 1 in the environment) the process group is initialised
    with nccl when the processes use CUDA and gloo otherwise.
    """

    def __init__(self, device: str | None) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        if device is None:
            device = f"cuda:{self.local_rank}" if torch.cuda.is_available() else "cpu"
        elif device == "cuda" and self.world > 1:
            device = f"cuda:{self.local_rank}"
        self.device = torch.device(device)
        if self.device.type == "cuda" and self.device.index is not None:
            torch.cuda.set_device(self.device)
        self.owns_group = False
        if self.world > 1 and not dist.is_initialized():
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            dist.init_process_group(backend=backend)
            self.owns_group = True

    @property
    def distributed(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def close(self) -> None:
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()

    def average_buffers(self, model: nn.Module) -> None:
        """Average floating-point buffers (BatchNorm running statistics) over the processes.

        DDP keeps parameters equal but each rank updates its own running statistics; averaged
        they describe all ranks' batches, and every rank holds the same model afterwards.
        """
        if not self.distributed:
            return
        for buf in model.buffers():
            if buf.is_floating_point():
                dist.all_reduce(buf)
                buf /= self.world

    def mean(self, value: float) -> float:
        """The mean of a float over the processes."""
        if not self.distributed:
            return value
        t = torch.tensor([value], dtype=torch.float64,
                         device=self.device if self.device.type == "cuda" else "cpu")
        dist.all_reduce(t)
        return float(t.item()) / self.world


# ---------------------------------------------------------------------------- building


class TensorModel(nn.Module):
    """A NormalizedModel called with tensor-level inputs (rgb in [0, 1], depth in metres or
    HHA in [0, 1]): what the datasets give and the adversarial augmenter calls.

    Args:
        net: a ``graspsel.segmenter.NormalizedModel`` (inputs rgb 0..255, depth metres or
            HHA 0..255).
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        self.depth_unit = 255.0 if getattr(net, "depth_channels", 1) == 3 else 1.0

    def forward(self, rgb: Tensor, depth: Tensor | None) -> Tensor:
        if depth is not None and self.depth_unit != 1.0:
            depth = depth * self.depth_unit
        return self.net(rgb * 255.0, depth)


def build_transform(config: Mapping[str, Any], *, train: bool) -> Any:
    """The paired transforms of a split: resize (``data.resize``), and for training in the
    ``standard`` and ``adversarial`` modes scale, crop, flip, plus colour jitter in
    ``standard`` only (the adversarial augmenter does colour itself)."""
    from graspsel.data import transforms as T

    a, d = config["augment"], config["data"]
    steps: list = []
    if d["resize"] is not None:
        steps.append(T.Resize(d["resize"], depth_mode=a["depth_mode"]))
    if train and a["mode"] != "none":
        if a["scale"] is not None:
            steps.append(T.RandomScale(a["scale"], depth_mode=a["depth_mode"]))
        if a["crop"] is not None:
            steps.append(T.RandomCrop(a["crop"], focus_classes=a["crop_focus_classes"],
                                      focus_prob=a["crop_focus_prob"]))
        if a["flip"] > 0:
            steps.append(T.RandomFlip(a["flip"]))
        if a["mode"] == "standard" and max(a["brightness"], a["contrast"], a["saturation"],
                                           a["hue"]) > 0:
            steps.append(T.ColorJitter(a["brightness"], a["contrast"], a["saturation"],
                                       a["hue"]))
    elif train and a["crop"] is not None:
        # mode none still needs equal sizes to batch frames: a plain crop, no focus.
        steps.append(T.RandomCrop(a["crop"]))
    return T.Compose(steps) if steps else None


def build_dataset(config: Mapping[str, Any], root: str | Path, split: str, *, train: bool,
                  transform: Any = "default") -> Any:
    """The dataset named by ``data.format`` over ``root``.

    Args:
        config: the resolved configuration.
        root: the dataset folder.
        split: the split to read.
        train: build the training transforms (else only ``data.resize``).
        transform: a transform to use instead of the configured one (None for none).
    """
    d = config["data"]
    if transform == "default":
        transform = build_transform(config, train=train)
    seed = config["train"]["seed"]
    if d["format"] == "folder":
        from graspsel.data.folder import FolderDataset

        return FolderDataset(root, split, transform=transform, seed=seed,
                             modality=d["modality"], num_classes=config["model"]["num_classes"],
                             **d["kwargs"])
    if d["format"] == "nyudv2":
        from graspsel.data.nyu import NYUDv2

        depth = "raw" if d["modality"] == "depth" else "hha"
        return NYUDv2(root, split, depth=depth, transform=transform, seed=seed, **d["kwargs"])
    raise ValueError(f"config: data.format: unknown format {d['format']!r}")


def class_names_of(config: Mapping[str, Any], dataset: Any = None) -> list[str]:
    """``data.class_names``, else the dataset's, else the collar classes for 4 classes, else
    the numbers."""
    n = config["model"]["num_classes"]
    names = config["data"]["class_names"]
    if names is None and dataset is not None and hasattr(dataset, "class_names"):
        names = list(dataset.class_names)
    if names is None and n == len(CLASS_NAMES):
        names = list(CLASS_NAMES)
    if names is None or len(names) != n:
        names = [str(i) for i in range(n)]
    return [str(c) for c in names]


def model_kwargs(config: Mapping[str, Any]) -> dict[str, Any]:
    """The builder keywords of ``model`` (depth_channels only where it is not the default 1,
    so the RGB-only builder, which takes none, gets none)."""
    m = config["model"]
    kwargs: dict[str, Any] = {"backbone": m["backbone"], "num_classes": m["num_classes"]}
    if m["depth_channels"] != 1:
        kwargs["depth_channels"] = m["depth_channels"]
    kwargs.update(m["kwargs"])
    if m["weights_path"] is not None:
        kwargs["weights_path"] = m["weights_path"]
    return kwargs


def model_section(name: str, kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The config's ``model`` section that rebuilds ``create(name, **kwargs)``."""
    kw = dict(kwargs)
    kw.pop("weights_path", None)
    section = {"name": name, "backbone": kw.pop("backbone", "resnet18"),
               "num_classes": int(kw.pop("num_classes", 4)),
               "depth_channels": int(kw.pop("depth_channels", 1)), "weights_path": None}
    section["kwargs"] = kw
    return section


def load_matching(model: nn.Module, state_dict: Mapping[str, Tensor], what: str) -> list[str]:
    """Copy ``state_dict`` into ``model`` where a tensor's name and shape match.

    This is how a model grows (a stride-1 decoder started from a stride-2 checkpoint): the
    tensors the checkpoint lacks keep their fresh initialisation and are returned. A checkpoint
    tensor the model has no place for, or of another shape, is refused: that is another
    architecture, and copying the rest of it would hide the mistake.

    Args:
        model: the model to fill.
        state_dict: the checkpoint's tensors.
        what: names the checkpoint in the error message.

    Returns:
        The names of the model's tensors that were not in ``state_dict``.
    """
    own = model.state_dict()
    extra = sorted(k for k in state_dict if k not in own)
    shapes = sorted(k for k in state_dict if k in own and own[k].shape != state_dict[k].shape)
    if extra or shapes:
        raise ValueError(
            f"{what}: not a smaller version of this model (train.init_strict: false copies "
            f"tensors into a model that only adds layers): tensors the model lacks: "
            f"{', '.join(extra[:5]) or '-'}; tensors of another shape: "
            f"{', '.join(shapes[:5]) or '-'}")
    model.load_state_dict(dict(state_dict), strict=False)
    return sorted(k for k in own if k not in state_dict)


def param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """No weight decay on norm layers and biases (graspsel.models.param_groups)."""
    from graspsel.models import param_groups as groups

    return groups(model, weight_decay)


def poly_schedule(total_iters: int, power: float, warmup_iters: int = 0) -> Callable[[int], float]:
    """The learning-rate factor at iteration i: linear warm-up, then (1 - i/total)^power."""
    total = max(1, int(total_iters))

    def factor(i: int) -> float:
        if warmup_iters and i < warmup_iters:
            return (i + 1) / warmup_iters
        return max(0.0, 1.0 - min(i, total) / total) ** power

    return factor


# ---------------------------------------------------------------------------- one epoch


def _autocast(device: torch.device, dtype: torch.dtype | None) -> Any:
    """Autocast to ``dtype`` on ``device``, or nothing for None."""
    if dtype is None:
        return torch.autocast(device_type=device.type, enabled=False)
    return torch.autocast(device_type=device.type, dtype=dtype)


def cpu_has_bf16_units() -> bool:
    """Whether this CPU computes bfloat16 natively (AMX tiles or AVX-512 BF16). Without them
    oneDNN emulates bfloat16 and autocast slows training down instead (2.3x slower than
    float32 for one stacking step on an AVX-512 Xeon without either: docs/training.md)."""
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    # torch.cpu's probes are private; a torch without them is taken to have neither.
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def amp_dtype(train: Mapping[str, Any], device: torch.device) -> torch.dtype | None:
    """The autocast dtype of the training forward pass: ``train.amp_dtype`` on CUDA when
    ``train.amp``; bfloat16 on CPU when ``train.amp_cpu`` is true, or is "auto" and the CPU
    has bfloat16 units (:func:`cpu_has_bf16_units`); else None (float32)."""
    if device.type == "cuda" and train["amp"]:
        return torch.bfloat16 if train.get("amp_dtype") == "bfloat16" else torch.float16
    amp_cpu = train.get("amp_cpu")
    if device.type == "cpu" and (amp_cpu is True or (amp_cpu == "auto" and cpu_has_bf16_units())):
        return torch.bfloat16
    return None


def train_step(
    model: nn.Module,
    loss_fn: LossFn,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    rgb: Tensor,
    depth: Tensor,
    label: Tensor,
    *,
    scaler: Any,
    amp: torch.dtype | None = None,
    augmenter: Any = None,
    teacher: Any = None,
    grad_clip: float | None = None,
) -> tuple[float, dict[str, float]]:
    """One optimiser step on one batch (see :func:`train_one_epoch` for the arguments):
    forward under autocast, loss, backward, SGD and schedule step; with an augmenter the
    model step on augmented samples, then the teacher's EMA update and the augmenter's step.

    Returns:
        The loss and the augmenter's statistics (empty without one). A non-finite loss is
        returned before any step is taken.
    """
    device = rgb.device
    with _autocast(device, amp):
        if augmenter is not None:
            loss = augmenter.model_step(model, rgb, depth, label, loss_fn)
        else:
            loss = loss_fn(model(rgb, depth), label)
    value = float(loss.detach())
    if not math.isfinite(value):
        return value, {}
    optimizer.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    if grad_clip is not None:
        scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    scaler.step(optimizer)
    scaler.update()
    scheduler.step()
    stats: dict[str, float] = {}
    if augmenter is not None:
        teacher.update(model)
        # bfloat16 needs no loss scaling, so the augmenter's step may autocast too (float16
        # would need a scaler of the augmenter's own).
        with _autocast(device, amp if amp == torch.bfloat16 else None):
            stats = augmenter.augmenter_step(model, teacher, rgb, depth, label, loss_fn)
    return value, stats


def train_one_epoch(
    model: nn.Module,
    loss_fn: LossFn,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    loader: Any,
    device: torch.device,
    epoch: int,
    *,
    scaler: Any = None,
    amp: torch.dtype | None = None,
    augmenter: Any = None,
    teacher: Any = None,
    grad_clip: float | None = None,
    progress: bool = True,
    world: int = 1,
    on_first_batch: Callable[[dict, Any], None] | None = None,
) -> dict[str, float]:
    """One pass over ``loader``: forward, loss, backward, SGD step, schedule step; with an
    adversarial augmenter the model step on augmented samples, then the teacher's EMA update
    and the augmenter's max step.

    Args:
        model: the tensor-level model (possibly DDP-wrapped).
        loss_fn: ``loss_fn(logits, label) -> scalar``.
        optimizer: the model's optimiser.
        scheduler: stepped after every optimiser step.
        loader: yields tensor-level batches.
        device: where the model is.
        epoch: the epoch number (0-based), for the progress bar.
        scaler: ``torch.amp.GradScaler`` (enabled for float16 autocast only).
        amp: the autocast dtype of the forward pass, or None.
        augmenter: an ``AdversarialAugmenter`` or None.
        teacher: its ``EMATeacher``.
        grad_clip: clip the gradient norm to this, if given.
        progress: show a tqdm bar.
        world: number of processes (images/s counts all of them).
        on_first_batch: called with the first batch (and the augmenter) to draw a grid.

    Returns:
        Means over the epoch: ``train_loss``, ``images_per_s``, ``seconds`` and the
        augmenter's statistics.
    """
    from tqdm import tqdm

    model.train()
    total_loss, steps, images = 0.0, 0, 0
    aug_sums: dict[str, float] = {}
    aug_counts: dict[str, int] = {}
    start = time.perf_counter()
    bar = tqdm(loader, desc=f"epoch {epoch + 1}", unit="batch", disable=not progress,
               leave=False, dynamic_ncols=True)
    for batch in bar:
        t0 = time.perf_counter()
        rgb = batch["rgb"].to(device, non_blocking=True)
        depth = batch["depth"].to(device, non_blocking=True)
        label = batch["label"].to(device, non_blocking=True)
        loss, stats = train_step(model, loss_fn, optimizer, scheduler, rgb, depth, label,
                                 scaler=scaler, amp=amp, augmenter=augmenter, teacher=teacher,
                                 grad_clip=grad_clip)
        if not math.isfinite(loss):
            raise FloatingPointError(f"the loss is {loss} at epoch {epoch + 1}, step "
                                     f"{steps + 1}; lower train.lr or check the data")
        for k, v in stats.items():
            # A skipped augmenter step reports NaN losses: leave them out of the means.
            if math.isfinite(float(v)):
                aug_sums[k] = aug_sums.get(k, 0.0) + float(v)
                aug_counts[k] = aug_counts.get(k, 0) + 1
        if on_first_batch is not None and steps == 0:
            on_first_batch(batch, augmenter)
        steps += 1
        n = rgb.shape[0] * world
        images += n
        total_loss += loss
        if progress:
            rate = n / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix(loss=f"{total_loss / steps:.4f}", img_s=f"{rate:.2f}")
    bar.close()
    seconds = time.perf_counter() - start
    out = {"train_loss": total_loss / max(steps, 1), "images_per_s": images / max(seconds, 1e-9),
           "seconds": seconds}
    out.update({f"aug_{k}": v / aug_counts[k] for k, v in aug_sums.items()})
    return out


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
) -> tuple[dict[str, Any], ConfusionMatrix, list[str], int]:
    """Score a checkpoint on a dataset split as ``graspsel eval`` does: the checkpoint's model,
    normalisation and recipe sections (dataset format, modality, resize), every frame at full
    size through :func:`evaluate`.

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

    Returns:
        (scores as ``ConfusionMatrix.to_dict``, the confusion matrix, class names, frames).
    """
    from graspsel.models import create
    from graspsel.segmenter import NormalizedModel
    from graspsel.train.config import defaults, merge, recipe_sections

    if not Path(data).is_dir():
        raise FileNotFoundError(f"--data: {data} is not a folder")
    ckpt = load_checkpoint(checkpoint)
    config = defaults()
    if ckpt.get("config"):
        config = merge(config, recipe_sections(ckpt["config"]), f"the config in {checkpoint}")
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
    dataset = build_dataset(config, data, split, train=False)
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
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


def _grasp_counter(dataset: Any, config: Mapping[str, Any]) -> tuple[Callable, Any]:
    """An ``on_frame`` callback for :func:`evaluate` that feeds a GraspTally, and the tally.

    The loader runs in dataset order with batch size 1, so the i-th call is frame i.
    """
    from graspsel.metrics import GraspTally

    if config["data"]["format"] != "folder" or config["data"]["modality"] != "depth":
        raise ValueError("--grasps: needs a folder dataset with depth (grasps need metric depth)")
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


# ---------------------------------------------------------------------------- files


def write_metrics_csv(path: str | Path, history: list[dict[str, Any]]) -> Path:
    """All epochs' rows as CSV (atomically); columns in first-seen order."""
    columns: list[str] = []
    for row in history:
        for k in row:
            if k not in columns:
                columns.append(k)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    with atomic_write(path, "w") as f:
        f.write(buf.getvalue())
    return Path(path)


class _ShardSampler(torch.utils.data.Sampler):
    """Indices rank, rank + world, ...: every frame evaluated exactly once over the ranks."""

    def __init__(self, n: int, rank: int, world: int, max_frames: int | None = None) -> None:
        index = list(range(n))
        if max_frames is not None and max_frames < n:
            index = sorted(set(np.linspace(0, n - 1, max_frames).round().astype(int).tolist()))
        self.indices = index[rank::world]

    def __iter__(self) -> Any:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def _log(text: str) -> None:
    print(f"graspsel train: {text}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- main


def main(config: Mapping[str, Any], data: str | Path, out: str | Path, *,
         resume: str | Path | None = None, val_data: str | Path | None = None,
         init: str | Path | None = None) -> nn.Module:
    """Train as ``config`` says on ``data``, writing into ``out``; returns the trained model.

    Args:
        config: the resolved configuration (``graspsel.train.load_config``).
        data: the dataset folder.
        out: the run folder (config.yaml, metrics.csv, curves.png, last.pt, best.pt, grids/).
        resume: a last.pt to continue from; its epoch, weights, optimiser, schedule, augmenter,
            teacher and random states are restored, so the run ends as an uninterrupted one.
        val_data: the dataset folder of the validation split (default ``data``).
        init: a checkpoint to start from (fine-tuning): its model (the ``model`` section is
            replaced by the checkpoint's), weights and input normalisation, with a fresh
            optimiser and schedule from epoch 0.
    """
    from graspsel.data.folder import seed_worker
    from graspsel.models import create
    from graspsel.segmenter import NormalizedModel

    cfg = {k: dict(v) for k, v in config.items()}
    if resume is not None and init is not None:
        raise ValueError("--init: give --resume (continue a run) or --init (start from a "
                         "checkpoint's weights), not both")
    start = load_checkpoint(init) if init is not None else None
    if start is not None and cfg["train"]["init_strict"]:
        cfg["model"] = model_section(start["model"]["name"], start["model"]["kwargs"])
    t, a, m = cfg["train"], cfg["augment"], cfg["model"]
    out = Path(out)
    procs = Processes(t["device"])
    try:
        device = procs.device
        if t["threads"] is not None:
            torch.set_num_threads(t["threads"])
        if t["deterministic"]:
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.use_deterministic_algorithms(True)
            torch.backends.cudnn.benchmark = False
        elif device.type == "cuda":
            torch.backends.cudnn.benchmark = True
        if t["batch_size"] % procs.world:
            raise ValueError(f"config: train.batch_size: {t['batch_size']} does not split over "
                             f"{procs.world} processes (it is the global batch size)")
        if t["sync_bn"] and procs.distributed and device.type != "cuda":
            raise ValueError("config: train.sync_bn: SyncBatchNorm needs CUDA processes")
        amp = amp_dtype(t, device)
        torch.manual_seed(t["seed"])
        np.random.seed(t["seed"] % 2**32)  # noqa: NPY002 (third-party code draws from it)
        import random

        random.seed(t["seed"])

        ckpt = load_checkpoint(resume) if resume is not None else None
        train_set = build_dataset(cfg, data, cfg["data"]["train_split"], train=True)
        val_set = build_dataset(cfg, val_data or data, cfg["data"]["val_split"], train=False)
        if getattr(train_set, "depth_channels", m["depth_channels"]) != m["depth_channels"] \
                and m["name"] != "deeplabv3plus_rgb":
            raise ValueError(f"config: model.depth_channels is {m['depth_channels']} but the "
                             f"data gives {train_set.depth_channels} depth channels "
                             "(data.modality)")
        class_names = class_names_of(cfg, train_set)
        num_classes = m["num_classes"]

        # Statistics of the untransformed training frames: depth normalisation (new runs)
        # and class frequencies (for class weights).
        weights_kind = cfg["loss"]["class_weights"]
        need_scan = (ckpt is None and start is None) or isinstance(weights_kind, str)
        stats = None
        if need_scan:
            from graspsel.data.stats import normalization_from_stats, scan

            t0 = time.perf_counter()
            stats = scan(train_set, num_classes, max_frames=cfg["data"]["stats_frames"],
                         depth=cfg["data"]["modality"] != "none")
            if procs.is_main:
                _log(f"statistics of {stats['frames']} training frames in "
                     f"{time.perf_counter() - t0:.1f} s: depth mean {stats['depth_mean']}, "
                     f"std {stats['depth_std']}")
        if ckpt is not None or start is not None:
            normalization = (ckpt or start)["normalization"]
        else:
            assert stats is not None
            scale = train_set.depth_scale() if hasattr(train_set, "depth_scale") else None
            if cfg["data"]["modality"] == "hha":
                scale = None
            elif scale is None and hasattr(train_set, "png_depth_scale"):
                scale = float(train_set.png_depth_scale)
            normalization = normalization_from_stats(stats["depth_mean"], stats["depth_std"],
                                                     depth_scale=scale)
        class_weights = None
        if isinstance(weights_kind, list):
            class_weights = weights_kind
        elif isinstance(weights_kind, str):
            assert stats is not None
            counts = stats["class_counts"]
            class_weights = class_weights_from_frequencies(counts / max(counts.sum(), 1),
                                                           weights_kind)
            if procs.is_main:
                _log(f"class weights ({weights_kind}): "
                     + ", ".join(f"{n} {w:.3g}" for n, w in zip(class_names, class_weights)))
        loss_fn = SegmentationLoss(ce=cfg["loss"]["ce"], class_weights=class_weights,
                                   dice=cfg["loss"]["dice"], lovasz=cfg["loss"]["lovasz"])
        loss_fn = loss_fn.to(device)

        kwargs = model_kwargs(cfg)
        model = create(m["name"], **kwargs)
        name = getattr(model, "registry_name", m["name"])
        saved_kwargs = dict(getattr(model, "registry_kwargs", kwargs))
        if cfg["data"]["modality"] == "none" and getattr(model, "uses_depth", True):
            raise ValueError(f"config: data.modality: 'none' gives no depth, but model "
                             f"{name!r} takes depth (use deeplabv3plus_rgb)")
        if start is not None and not t["init_strict"]:
            fresh = load_matching(model, start["state_dict"], f"--init: {init}")
            if procs.is_main:
                _log(f"starting from the weights and normalisation of {init}; "
                     f"{len(fresh)} tensors it lacks start fresh: {', '.join(fresh) or '-'}")
        elif ckpt is not None or start is not None:
            # float16 weights (the shipped model) are cast to the model's float32 on copy.
            model.load_state_dict((ckpt or start)["state_dict"])
            if start is not None and procs.is_main:
                _log(f"starting from the weights and normalisation of {init}")
        if t["sync_bn"] and procs.distributed:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        net = TensorModel(NormalizedModel(model, normalization)).to(device)
        if t["channels_last"]:
            # Only the 4-D weights change layout; every convolution then returns NHWC, the
            # layout oneDNN's and cuDNN's fast kernels work in (docs/training.md measures it).
            net = net.to(memory_format=torch.channels_last)
        train_model: nn.Module = net
        if procs.distributed:
            ids = [device.index] if device.type == "cuda" else None
            train_model = nn.parallel.DistributedDataParallel(net, device_ids=ids)

        optimizer = torch.optim.SGD(param_groups(model, t["weight_decay"]), lr=t["lr"],
                                    momentum=t["momentum"], nesterov=t["nesterov"])
        per_rank = t["batch_size"] // procs.world
        sampler = torch.utils.data.DistributedSampler(
            train_set, num_replicas=procs.world, rank=procs.rank, shuffle=True, seed=t["seed"])
        workers = cfg["data"]["workers"]
        loader = torch.utils.data.DataLoader(
            train_set, batch_size=per_rank, sampler=sampler, num_workers=workers,
            drop_last=True, worker_init_fn=seed_worker, pin_memory=device.type == "cuda")
        if len(loader) == 0:
            raise ValueError(f"data: the {cfg['data']['train_split']} split has "
                             f"{len(train_set)} frames, fewer than one batch of "
                             f"{t['batch_size']}")
        val_loader = torch.utils.data.DataLoader(
            val_set, batch_size=1, sampler=_ShardSampler(len(val_set), procs.rank, procs.world,
                                                cfg["eval"]["max_frames"]),
            num_workers=workers, worker_init_fn=seed_worker)
        total_iters = t["epochs"] * len(loader)
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, poly_schedule(total_iters, t["poly_power"], t["warmup_iters"]))
        scaler = torch.amp.GradScaler(device.type, enabled=amp == torch.float16)

        augmenter = teacher = None
        if a["mode"] == "adversarial":
            from graspsel.augment import AdversarialAugmenter, EMATeacher

            depth_channels = m["depth_channels"] if getattr(model, "uses_depth", True) else 0
            aug_kwargs = dict(a["adversarial"])
            if class_weights is not None and "class_weights" not in aug_kwargs and \
                    "class_weights" in inspect.signature(AdversarialAugmenter).parameters:
                # Without them the background dominates the augmenter's adversarial term as
                # it would dominate the model's loss.
                aug_kwargs["class_weights"] = class_weights
            augmenter = AdversarialAugmenter(depth_channels=depth_channels,
                                             **aug_kwargs).to(device)
            teacher = EMATeacher(net, decay=a["teacher_decay"])

        start_epoch, best, history = 0, -math.inf, []
        if ckpt is not None:
            start_epoch = int(ckpt["epoch"])
            for key in ("optimizer", "scheduler", "rng"):
                if ckpt.get(key) is None:
                    raise ValueError(f"resume: {resume} has no {key!r} state; resume from a "
                                     "last.pt written by graspsel train")
            optimizer.load_state_dict(ckpt["optimizer"])
            scheduler.load_state_dict(ckpt["scheduler"])
            # The optimiser's saved lr belongs to the saved schedule; a resume with a longer
            # --epochs has a new horizon, so set the lr the schedule gives now (for an
            # unchanged schedule this is the same value, so exact resume is unaffected).
            for group, base, factor in zip(optimizer.param_groups, scheduler.base_lrs,
                                           scheduler.lr_lambdas):
                group["lr"] = base * factor(scheduler.last_epoch)
            if ckpt.get("scaler"):
                scaler.load_state_dict(ckpt["scaler"])
            if augmenter is not None:
                if ckpt.get("augmenter") is None or ckpt.get("teacher") is None:
                    raise ValueError(f"resume: {resume} has no augmenter state but "
                                     "augment.mode is adversarial")
                augmenter.load_state_for_checkpoint(ckpt["augmenter"])
                teacher.load_state_dict(ckpt["teacher"])
            best = -math.inf if ckpt.get("best_metric") is None else float(ckpt["best_metric"])
            history = list(ckpt.get("history") or [])
            if procs.is_main:
                _log(f"resumed from {resume} after epoch {start_epoch}")

        if procs.is_main:
            out.mkdir(parents=True, exist_ok=True)
            dump_config(cfg, out / "config.yaml")
        if ckpt is not None:
            # Last: everything above may draw random numbers; the run continues from the
            # generators' states at the end of the checkpoint's epoch.
            set_rng_state(ckpt["rng"])
        stop = t["epochs"]
        if t.get("stop_after_epochs") is not None:
            stop = min(stop, start_epoch + int(t["stop_after_epochs"]))
        if procs.is_main:
            n_params = sum(p.numel() for p in model.parameters())
            _log(f"{name} {saved_kwargs} ({n_params / 1e6:.1f} M parameters) on {device}, "
                 f"{procs.world} process(es), {len(train_set)} training / {len(val_set)} "
                 f"validation frames, epochs {start_epoch + 1}..{stop} of {t['epochs']}, "
                 f"augment {a['mode']}, autocast {amp or 'off'}")

        for epoch in range(start_epoch, stop):
            sampler.set_epoch(epoch)
            if hasattr(train_set, "set_epoch"):
                train_set.set_epoch(epoch)
            grid = None
            if procs.is_main and a["grid_every"] and epoch % a["grid_every"] == 0:
                grid = _grid_writer(out / "grids" / f"epoch_{epoch + 1:03d}.png", train_set,
                                    cfg)
            row: dict[str, Any] = {"epoch": epoch + 1,
                                   "lr": optimizer.param_groups[0]["lr"]}
            stats_epoch = train_one_epoch(
                train_model, loss_fn, optimizer, scheduler, loader, device, epoch,
                scaler=scaler, amp=amp, augmenter=augmenter, teacher=teacher,
                grad_clip=t["grad_clip"], progress=t["progress"] and procs.is_main,
                world=procs.world, on_first_batch=grid)
            stats_epoch["train_loss"] = procs.mean(stats_epoch["train_loss"])
            procs.average_buffers(net)
            row.update(stats_epoch)
            is_last = epoch + 1 == t["epochs"]
            cm = None
            if (epoch + 1) % t["eval_every"] == 0 or is_last:
                cm = evaluate(net, val_loader, device, num_classes,
                              pad_multiple=cfg["eval"]["pad_multiple"],
                              rgb_fill=normalization["rgb_mean"])
                scores = cm.to_dict(class_names)
                row["val_miou"] = scores["miou"]
                row["val_pixel_accuracy"] = scores["pixel_accuracy"]
                for cname, v in scores["iou"].items():
                    row[f"iou_{cname}"] = v
            history.append(row)
            if procs.is_main:
                improved = cm is not None and row["val_miou"] is not None \
                    and row["val_miou"] > best
                if improved:
                    best = float(row["val_miou"])
                common = dict(model_name=name, model_kwargs=saved_kwargs,
                              state_dict=_plain_state(model), normalization=normalization,
                              epoch=epoch + 1, config=cfg,
                              best_metric=None if best == -math.inf else best,
                              history=history)
                save_checkpoint(
                    out / "last.pt", optimizer=optimizer.state_dict(),
                    scheduler=scheduler.state_dict(), scaler=scaler.state_dict(),
                    rng=rng_state(),
                    augmenter=None if augmenter is None else augmenter.state_for_checkpoint(),
                    teacher=None if teacher is None else teacher.state_dict(), **common)
                if improved:
                    save_checkpoint(out / "best.pt", **common)
                if cm is not None:
                    cm.save_png(out / "confusion.png", class_names)
                write_metrics_csv(out / "metrics.csv", history)
                from graspsel.train.plots import plot_curves

                plot_curves(out / "curves.png", history)
                _log(_summary(row, class_names))
        return model
    finally:
        procs.close()


def _plain_state(model: nn.Module) -> dict[str, Tensor]:
    """The state dict as a checkpoint stores it: SyncBatchNorm layers save like BatchNorm,
    so the keys are those of the registry model."""
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def _summary(row: Mapping[str, Any], class_names: list[str]) -> str:
    text = (f"epoch {row['epoch']}: loss {row['train_loss']:.4f}, "
            f"{row['images_per_s']:.2f} images/s, {row['seconds']:.0f} s")
    if row.get("val_miou") is not None:
        ious = ", ".join(f"{n} {100 * row[f'iou_{n}']:.1f}" for n in class_names
                         if row.get(f"iou_{n}") is not None)
        text += (f"; val mIoU {100 * row['val_miou']:.2f} %, PA "
                 f"{100 * row['val_pixel_accuracy']:.2f} % ({ious})")
    return text


def _grid_writer(path: Path, dataset: Any, cfg: Mapping[str, Any]) -> Callable[[dict, Any], None]:
    """A callback that draws the first batch of an epoch: the augmenter's input and output
    (graspsel.augment.save_grid) in adversarial mode, otherwise each frame as stored next to
    the augmented crop the model saw."""

    def write(batch: dict, augmenter: Any) -> None:
        if augmenter is not None and augmenter.last_augmented is not None:
            from graspsel.augment import save_grid

            rgb_a, depth_a, label_a = augmenter.last_augmented
            save_grid(path, batch["rgb"], batch["depth"], batch["label"], rgb_a, depth_a,
                      label_a)
            return
        from graspsel.train.plots import save_sample_grid

        index = {n: i for i, n in enumerate(getattr(dataset, "names", []))}
        samples = []
        for k in range(min(3, batch["rgb"].shape[0])):
            seen = {"rgb": (batch["rgb"][k].permute(1, 2, 0).numpy() * 255).round()
                    .astype(np.uint8), "depth": batch["depth"][k].permute(1, 2, 0).numpy(),
                    "label": batch["label"][k].numpy()}
            if hasattr(dataset, "load") and batch["name"][k] in index:
                samples.append(dataset.load(index[batch["name"][k]]))
            samples.append(seen)
        save_sample_grid(path, samples)

    return write
