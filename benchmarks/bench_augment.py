"""Added cost of the adversarial augmenter per training step against the model step alone,
printed as JSON.

Default: this machine's CPU, one thread, two cases: "tiny" (a small conv net, 2x3x32x32) and
"240x320" (bifcnet-resnet18, batch 4). Each timed round runs, in turn, a plain model step
(forward, backward, SGD step on the un-augmented batch), the augmented model step
(``aug.model_step`` + backward + SGD step), ``aug.augmenter_step`` and ``teacher.update``, and
for the breakdown a forward without grad and a forward + backward to the input with frozen
parameters; the reported times are medians over rounds, and the ratio is (augmented step +
augmenter step + teacher update) over the plain step, all measured in the same run.

    python benchmarks/bench_augment.py                  # both cases
    python benchmarks/bench_augment.py --cases tiny     # seconds
    python benchmarks/bench_augment.py --cases 120x160 --batch 2 --repeats 3
    python benchmarks/bench_augment.py --device cuda --cases 240x320 --repeats 20

``step_costs`` is importable for other benchmarks (benchmarks/bench_train.py).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import torch
import torch.nn.functional as F
from torch import nn

from graspsel.augment import AdversarialAugmenter, EMATeacher, frozen
from graspsel.labels import IGNORE_INDEX

# Run as a script: the repository root makes `benchmarks` importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.machine import cpu_name

CASES = ("tiny", "240x320")  # any HxW works too, e.g. 120x160




def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _ce(logits: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    return F.cross_entropy(logits, label, ignore_index=IGNORE_INDEX)


def step_costs(
    model: nn.Module,
    rgb: torch.Tensor,
    depth: torch.Tensor,
    label: torch.Tensor,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] = _ce,
    *,
    aug: AdversarialAugmenter | None = None,
    repeats: int = 5,
    warmup: int = 1,
) -> Dict[str, Any]:
    """Times one training step with and without the adversarial augmenter.

    Args:
        model: ``model(rgb, depth) -> logits``, in training mode; its weights change.
        rgb: (N, 3, H, W) batch on the model's device.
        depth: (N, C_d, H, W).
        label: (N, H, W) int64.
        loss_fn: the segmentation loss.
        aug: the augmenter (default: ``AdversarialAugmenter(depth_channels=C_d)`` on rgb's
            device).
        repeats: timed rounds.
        warmup: untimed rounds first.

    Returns:
        Median milliseconds of ``plain_step``, ``model_step`` (augmented), ``augmenter_step``,
        ``teacher_update``, and for the breakdown ``forward`` (no grad) and
        ``forward_input_backward`` (forward, then backward to the input with frozen
        parameters: what each term of the augmenter step costs); ``augmented_total_ms``,
        ``added_ms`` and ``ratio`` (augmented total over plain step); ``repeats``.
    """
    device = rgb.device
    model.train()
    if aug is None:
        aug = AdversarialAugmenter(depth_channels=depth.shape[1], generator=0).to(device)
    teacher = EMATeacher(model)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)

    def plain() -> None:
        opt.zero_grad(set_to_none=True)
        loss_fn(model(rgb, depth), label).backward()
        opt.step()

    def augmented() -> None:
        opt.zero_grad(set_to_none=True)
        aug.model_step(model, rgb, depth, label, loss_fn).backward()
        opt.step()

    def adversary() -> None:
        aug.augmenter_step(model, teacher, rgb, depth, label, loss_fn)

    def ema() -> None:
        teacher.update(model)

    def forward() -> None:
        with torch.no_grad():
            model(rgb, depth)

    def input_backward() -> None:
        # What each of the augmenter step's two terms costs: forward, backward to the input.
        x = rgb.clone().requires_grad_(True)
        with frozen(model):
            torch.autograd.grad(loss_fn(model(x, depth), label), x)

    parts = {"plain_step": plain, "model_step": augmented, "augmenter_step": adversary,
             "teacher_update": ema, "forward": forward, "forward_input_backward": input_backward}
    times: Dict[str, List[float]] = {k: [] for k in parts}
    for r in range(warmup + repeats):
        for name, fn in parts.items():
            _sync(device)
            t0 = time.perf_counter()
            fn()
            _sync(device)
            if r >= warmup:
                times[name].append((time.perf_counter() - t0) * 1e3)
    med = {f"{k}_ms": statistics.median(v) for k, v in times.items()}
    total = med["model_step_ms"] + med["augmenter_step_ms"] + med["teacher_update_ms"]
    return {
        **{k: round(v, 2) for k, v in med.items()},
        "augmented_total_ms": round(total, 2),
        "added_ms": round(total - med["plain_step_ms"], 2),
        "ratio": round(total / med["plain_step_ms"], 3),
        "repeats": repeats,
    }


class TinyNet(nn.Module):
    """The tiny model of tests/test_augment.py's size: two convolutions and a BatchNorm."""

    def __init__(self, depth_channels: int = 1, classes: int = 4) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3 + depth_channels, 16, 3, padding=1)
        self.bn = nn.BatchNorm2d(16)
        self.head = nn.Conv2d(16, classes, 1)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.head(F.relu(self.bn(self.conv(torch.cat([rgb, depth], 1)))))


def _case(name: str, args: argparse.Namespace, device: torch.device) -> Dict[str, Any]:
    g = torch.Generator().manual_seed(0)
    if name == "tiny":
        n, h, w = 2, 32, 32
        model: nn.Module = TinyNet()
        desc = "TinyNet (conv3x3-BN-conv1x1)"
    else:
        from graspsel import models

        try:
            h, w = (int(s) for s in name.split("x"))
        except ValueError:
            raise SystemExit(f"bench_augment: error: --cases: {name!r} is not 'tiny' or HxW") \
                from None
        n = args.batch
        model = models.create(args.model, backbone=args.backbone, num_classes=4,
                              depth_channels=1)
        desc = f"{args.model}-{args.backbone}"
    rgb = torch.rand(n, 3, h, w, generator=g)
    depth = 0.5 + torch.rand(n, 1, h, w, generator=g)
    depth[torch.rand(n, 1, h, w, generator=g) < 0.1] = 0.0
    label = torch.randint(0, 4, (n, h, w), generator=g)
    model = model.to(device)
    rgb, depth, label = rgb.to(device), depth.to(device), label.to(device)
    reps = args.repeats if args.repeats is not None else (10 if name == "tiny" else 3)
    res = step_costs(model, rgb, depth, label, repeats=reps, warmup=args.warmup)
    return {"case": name, "model": desc, "batch": [n, 3, h, w], **res}


def main(argv: List[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cases", nargs="+", default=list(CASES),
                        help="'tiny' and/or HxW sizes for the model (default: tiny 240x320)")
    parser.add_argument("--model", default="bifcnet")
    parser.add_argument("--backbone", default="resnet18")
    parser.add_argument("--batch", type=int, default=4, help="batch of the HxW cases")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed rounds (default 10 tiny, 3 at 240x320)")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    out = {
        "benchmark": "bench_augment",
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name(),
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "python": sys.version.split()[0],
        "results": [_case(c, args, device) for c in args.cases],
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
