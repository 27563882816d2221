"""Training the Table V regression baseline (graspsel.models.regressor) on a folder dataset:
targets are `graspsel.select` on the frames' exact labels, so the network learns to reproduce
the selection rule's grasps from RGB-D alone. Resumable, CPU-sized."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def regression_targets(root: str | Path, names: Sequence[str]) -> dict[str, Any]:
    """Per frame, the grasps `graspsel.select` (paper F, default options) picks on the exact
    labels, as ``(2, 4)`` targets ``(u / W, v / H, k_cos, k_sin)`` left then right.

    Frames where the rule finds fewer than two grasps are left out (and listed).

    Args:
        root: a folder dataset (docs/data.md).
        names: frame names.

    Returns:
        {"names": kept names, "targets": float32 (N, 2, 4), "skipped": names left out,
        "frames": [(rgb uint8, depth float32 metres), ...] at full size}.
    """
    import graspsel
    from graspsel.data.folder import read_frame

    kept, targets, skipped, frames = [], [], [], []
    for name in names:
        sample, _ = read_frame(root, name)
        depth = sample["depth"]
        grasps = graspsel.select(sample["label"], depth)
        if len(grasps) != 2:
            skipped.append(name)
            continue
        h, w = depth.shape
        targets.append([[g.pixel[0] / w, g.pixel[1] / h, *g.direction] for g in grasps])
        kept.append(name)
        frames.append((sample["rgb"], depth))
    return {"names": kept, "targets": np.asarray(targets, np.float32).reshape(-1, 2, 4),
            "skipped": skipped, "frames": frames}


def _tensors(frames: Sequence[tuple[np.ndarray, np.ndarray]], input_size: Sequence[int]):
    import torch

    from graspsel.models.regressor import frame_tensors

    pairs = [frame_tensors(rgb, d, input_size) for rgb, d in frames]
    return torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs])


def _flip(rgb, depth, target):
    """Mirror the frames left-right: the left grasp becomes the right one."""
    import torch

    t = target.flip(1).clone()
    t[..., 0] = 1.0 - t[..., 0]
    t[..., 2] = -t[..., 2]
    return torch.flip(rgb, dims=[3]), torch.flip(depth, dims=[3]), t


def _shift(rgb, depth, target, dx: int, dy: int):
    """Translate one frame by (dx, dy) input pixels (uncovered pixels: black, no depth) and its
    grasps with it, so that the network has to find the collar rather than learn where
    collars usually are."""
    import torch

    h, w = rgb.shape[-2:]
    r, d = torch.zeros_like(rgb), torch.zeros_like(depth)
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    r[:, yd, xd] = rgb[:, ys, xs]
    d[:, yd, xd] = depth[:, ys, xs]
    t = target.clone()
    t[:, 0] += dx / w
    t[:, 1] += dy / h
    return r, d, t


def _random_shift(rng, target, h: int, w: int, limit: float) -> tuple[int, int]:
    """A shift (input pixels) of at most ``limit`` of the frame that keeps both grasps 2 %
    inside it (none along an axis where they already lie closer to the border)."""
    out = []
    for axis, size in ((0, w), (1, h)):
        lo = max(-limit, 0.02 - float(target[:, axis].min()))
        hi = min(limit, 0.98 - float(target[:, axis].max()))
        out.append(round(float(rng.uniform(lo, hi)) * size) if hi > lo else 0)
    return out[0], out[1]


def regression_loss(pred, target, position_weight: float = 10.0):
    """Smooth-L1 on the pixel shares (times ``position_weight``) plus 1 - cos of the angle
    between predicted and target directions, averaged over the batch and both sides."""
    import torch

    pos = torch.nn.functional.smooth_l1_loss(pred[..., :2], target[..., :2], beta=0.02)
    cos = (pred[..., 2:] * target[..., 2:]).sum(-1)
    return position_weight * pos + (1.0 - cos).mean()


def pixel_errors(model: Any, rgb, depth, target, size: Sequence[int]) -> dict[str, float]:
    """Median distance (full-frame pixels) and angle (degrees) between the model's grasps and
    the targets over a set of frames."""
    import torch

    model.eval()
    with torch.inference_mode():
        pred = torch.cat([model(rgb[i:i + 16], depth[i:i + 16]) for i in range(0, len(rgb), 16)])
    h, w = size
    d = (pred[..., :2] - target[..., :2]) * torch.tensor([w, h], dtype=pred.dtype)
    dist = d.norm(dim=-1)
    cos = (pred[..., 2:] * target[..., 2:]).sum(-1).clamp(-1, 1)
    return {"median_px": float(dist.median()), "median_deg": float(torch.rad2deg(
        torch.acos(cos)).median()), "within_10px": float((dist <= 10).float().mean())}


def train_regressor(
    data: str | Path,
    out: str | Path,
    *,
    train_names: Sequence[str],
    val_names: Sequence[str] = (),
    epochs: int = 20,
    batch_size: int = 8,
    lr: float = 1e-3,
    input_size: Sequence[int] = (120, 160),
    shift: float = 0.0,
    backbone: str = "resnet18",
    seed: int = 0,
    threads: int = 1,
    stop_after: int | None = None,
    log: Any = None,
) -> Path:
    """Train :class:`graspsel.models.regressor.GraspRegressor`; returns ``out/last.pt``.

    Adam with a cosine schedule, random left-right flips (which swap the two grasps), the whole
    resized training set held in memory. After every epoch ``out/last.pt`` (optimiser, epoch,
    history) is written, so a killed run continues from it; a finished run returns at once.

    Args:
        data: a folder dataset.
        out: run folder (``last.pt``, ``targets.json``).
        train_names: training frame names.
        val_names: frames scored after each epoch (median pixel error).
        epochs: passes over the training frames.
        batch_size: frames per step.
        lr: Adam's learning rate.
        input_size: network input (h, w).
        shift: largest random translation of a training frame, as a share of its size (0:
            none); both grasps stay inside the frame.
        backbone: torchvision ResNet name.
        seed: seeds the initialisation, the flips and the order.
        threads: torch threads.
        stop_after: end this call after so many epochs (the schedule still spans
            ``epochs``; call again to continue).
        log: a callable taking one line of progress (default: none).
    """
    import torch

    from graspsel.checkpoint import load_checkpoint, save_checkpoint
    from graspsel.io import write_json
    from graspsel.models import create
    from graspsel.models.regressor import IMAGENET_MEAN, IMAGENET_STD  # registers the model

    say = log or (lambda _line: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    last = out / "last.pt"
    ckpt = load_checkpoint(last) if last.exists() else None
    if ckpt is not None and int(ckpt["epoch"]) >= epochs:
        return last
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    tr = regression_targets(data, train_names)
    if len(tr["names"]) < batch_size:
        raise ValueError(f"train_names: only {len(tr['names'])} frames have two grasps on "
                         f"their labels, fewer than one batch of {batch_size}")
    full_size = tr["frames"][0][1].shape
    rgb, depth = _tensors(tr["frames"], input_size)
    target = torch.from_numpy(tr["targets"])
    va = regression_targets(data, val_names) if val_names else None
    val = (*_tensors(va["frames"], input_size), torch.from_numpy(va["targets"])) \
        if va and va["names"] else None
    valid = depth[depth > 0]
    depth_mean, depth_std = float(valid.mean()), float(valid.std())
    write_json(out / "targets.json", {
        "train_frames": len(tr["names"]), "train_skipped": tr["skipped"],
        "val_frames": len(va["names"]) if va else 0, "val_skipped": va["skipped"] if va else [],
        "depth_mean": depth_mean, "depth_std": depth_std,
        "seconds": time.perf_counter() - t0})
    say(f"targets: {len(tr['names'])} training frames ({len(tr['skipped'])} without two "
        f"grasps), {time.perf_counter() - t0:.0f} s")
    model = create("grasp_regressor", backbone=backbone, input_size=tuple(input_size),
                   depth_mean=depth_mean, depth_std=depth_std)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    steps_per_epoch = len(rgb) // batch_size
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i / (epochs * steps_per_epoch), 1))))
    start, history = 0, []
    if ckpt is not None:
        model.load_state_dict(ckpt["state_dict"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        start, history = int(ckpt["epoch"]), list(ckpt.get("history") or [])
        say(f"resumed after epoch {start}")
    normalization = {"rgb_mean": list(IMAGENET_MEAN), "rgb_std": list(IMAGENET_STD),
                     "depth_mean": [depth_mean], "depth_std": [depth_std], "depth_scale": None}
    stop = epochs if stop_after is None else min(epochs, start + int(stop_after))
    for epoch in range(start, stop):
        g = torch.Generator().manual_seed(seed * 1000 + epoch)
        order = torch.randperm(len(rgb), generator=g)
        flips = torch.rand(len(rgb), generator=g) < 0.5
        shift_rng = np.random.default_rng([seed, epoch])
        model.train()
        t1, total = time.perf_counter(), 0.0
        for s in range(steps_per_epoch):
            idx = order[s * batch_size:(s + 1) * batch_size]
            r, d, t = rgb[idx], depth[idx], target[idx]
            f = flips[idx]
            if f.any():
                fr, fd, ft = _flip(r[f], d[f], t[f])
                r, d, t = r.clone(), d.clone(), t.clone()
                r[f], d[f], t[f] = fr, fd, ft
            if shift > 0:
                moved = [_shift(r[k], d[k], t[k], *_random_shift(
                    shift_rng, t[k].numpy(), r.shape[-2], r.shape[-1], shift))
                    for k in range(len(idx))]
                r = torch.stack([m[0] for m in moved])
                d = torch.stack([m[1] for m in moved])
                t = torch.stack([m[2] for m in moved])
            loss = regression_loss(model(r, d), t)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        row = {"epoch": epoch + 1, "train_loss": total / steps_per_epoch,
               "seconds": time.perf_counter() - t1}
        if val is not None:
            row.update({f"val_{k}": v for k, v in
                        pixel_errors(model, *val, full_size).items()})
        history.append(row)
        save_checkpoint(last, model_name="grasp_regressor",
                        model_kwargs=model.registry_kwargs, state_dict=model.state_dict(),
                        normalization=normalization, epoch=epoch + 1,
                        optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                        history=history)
        say(json.dumps(row))
    return last


def load_regressor(path: str | Path) -> Any:
    """The :class:`GraspRegressor` of a checkpoint ``train_regressor`` wrote, in eval mode."""
    import graspsel.models.regressor  # noqa: F401 (registers grasp_regressor)
    from graspsel.checkpoint import load_checkpoint
    from graspsel.models import create

    data = load_checkpoint(path)
    if data["model"]["name"] != "grasp_regressor":
        raise ValueError(f"{path}: holds a {data['model']['name']!r}, not a grasp_regressor")
    model = create("grasp_regressor", **data["model"]["kwargs"])
    model.load_state_dict(data["state_dict"])
    return model.eval()
