"""Training throughput (images/s) of BiFCNet, stacking and RGB-only DeepLab V3+, and the added
cost of the adversarial augmenter per step, printed as JSON.

Default: this machine's CPU, 1 torch thread, ResNet-18 encoders, batch 4 of 240x320 (the size
of the measurements in issue 7), float32. Each configuration runs one training step of
graspsel.train.loop.train_step (the loop's own step: forward, loss, backward, SGD, poly
schedule; with ``adversarial`` also the EMA teacher update and the augmenter's max step) per
round, in interleaved rounds, so load from other processes hits every configuration alike; the
reported figure is the median over rounds. The adversarial overhead is the ratio of BiFCNet's
step time with the augmenter to BiFCNet's step time without it, in the same rounds.

Reading and augmenting frames (FolderDataset + the standard paired transforms) is timed
separately per frame: with DataLoader workers it overlaps the steps.

    python benchmarks/bench_train.py                       # CPU defaults
    python benchmarks/bench_train.py --amp-cpu             # bfloat16 autocast on CPU
    python benchmarks/bench_train.py --channels-last       # also each variant in NHWC
    python benchmarks/bench_train.py --device cuda --size 750 750 --backbone resnet101 --batch 8
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import torch

# Run as a script: the repository root makes `benchmarks` importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.machine import cpu_name
from graspsel.train.loop import cpu_has_bf16_units

VARIANTS = ("bifcnet", "stacking", "deeplabv3plus_rgb")




def parse_args(argv: List[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--size", type=int, nargs=2, default=[240, 320], metavar=("H", "W"))
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--backbone", default="resnet18")
    p.add_argument("--models", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--no-adversarial", action="store_true",
                   help="skip the augmenter configuration")
    p.add_argument("--repeats", type=int, default=5, help="timed rounds")
    p.add_argument("--warmup", type=int, default=1, help="untimed rounds first")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--amp-cpu", action="store_true", help="bfloat16 autocast on CPU")
    p.add_argument("--amp", action="store_true", help="float16 autocast on CUDA")
    p.add_argument("--channels-last", action="store_true",
                   help="also time each variant with NHWC weights (train.channels_last), in "
                        "the same interleaved rounds")
    return p.parse_args(argv)


def make_batch(n: int, size: tuple[int, int], device: torch.device, seed: int = 0) -> tuple:
    """A batch in the dataset's tensor units: a garment-like block with a thin collar band."""
    g = torch.Generator().manual_seed(seed)
    h, w = size
    label = torch.zeros(n, h, w, dtype=torch.int64)
    label[:, h // 4:3 * h // 4, w // 4:3 * w // 4] = 3
    label[:, h // 4:h // 4 + max(2, h // 40), w // 4:3 * w // 4] = 2
    label[:, h // 4:h // 4 + 1, w // 4:3 * w // 4] = 1
    rgb = torch.rand(n, 3, h, w, generator=g)
    depth = 0.8 + 0.8 * torch.rand(n, 1, h, w, generator=g)
    depth[torch.rand(n, 1, h, w, generator=g) < 0.05] = 0.0
    return rgb.to(device), depth.to(device), label.to(device)


class Config:
    """One timed configuration: a model with its optimiser, schedule and maybe an augmenter."""

    def __init__(self, variant: str, adversarial: bool, args: argparse.Namespace,
                 device: torch.device, channels_last: bool = False) -> None:
        from graspsel.checkpoint import default_normalization
        from graspsel.models import create, param_groups
        from graspsel.segmenter import NormalizedModel
        from graspsel.train.loop import TensorModel, amp_dtype, poly_schedule
        from graspsel.train.losses import SegmentationLoss

        torch.manual_seed(0)
        self.name = variant + ("+adversarial" if adversarial else "") + (
            "+channels_last" if channels_last else "")
        self.model = create(variant, backbone=args.backbone, num_classes=4)
        norm = default_normalization()
        norm.update(depth_mean=[1.2], depth_std=[0.3])
        self.net = TensorModel(NormalizedModel(self.model, norm)).to(device).train()
        if channels_last:  # as graspsel.train.loop does for train.channels_last
            self.net = self.net.to(memory_format=torch.channels_last)
        self.opt = torch.optim.SGD(param_groups(self.model, 1e-4), lr=0.01, momentum=0.9)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, poly_schedule(10_000, 0.9))
        train = {"amp": args.amp, "amp_dtype": "float16", "amp_cpu": args.amp_cpu}
        self.amp = amp_dtype(train, device)
        self.scaler = torch.amp.GradScaler(device.type, enabled=self.amp == torch.float16)
        self.loss = SegmentationLoss(class_weights=[0.7, 4.3, 2.5, 1.2]).to(device)
        self.augmenter = self.teacher = None
        if adversarial:
            from graspsel.augment import AdversarialAugmenter, EMATeacher

            self.augmenter = AdversarialAugmenter(depth_channels=1).to(device)
            self.teacher = EMATeacher(self.net)
        self.params = sum(p.numel() for p in self.model.parameters())

    def step(self, batch: tuple) -> float:
        from graspsel.train.loop import train_step

        rgb, depth, label = batch
        if rgb.device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        train_step(self.net, self.loss, self.opt, self.sched, rgb, depth, label,
                   scaler=self.scaler, amp=self.amp, augmenter=self.augmenter,
                   teacher=self.teacher)
        if rgb.device.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - t0


def time_data(size: tuple[int, int], repeats: int) -> Dict[str, Any]:
    """Milliseconds to read one frame from PNGs and apply the standard paired transforms."""
    import cv2

    from graspsel.data.folder import FolderDataset
    from graspsel.train.config import load_config
    from graspsel.train.loop import build_transform

    h, w = size
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for sub in ("rgb", "depth", "label", "meta"):
            (root / sub).mkdir()
        names = [f"{i}" for i in range(4)]
        for n in names:
            cv2.imwrite(str(root / "rgb" / f"{n}.png"), rng.integers(0, 255, (h, w, 3), np.uint8))
            cv2.imwrite(str(root / "depth" / f"{n}.png"),
                        rng.integers(500, 3000, (h, w), np.uint16))
            cv2.imwrite(str(root / "label" / f"{n}.png"), rng.integers(0, 4, (h, w), np.uint8))
            (root / "meta" / f"{n}.json").write_text(json.dumps(
                {"camera": {"fx": 500, "fy": 500, "cx": w / 2, "cy": h / 2}, "depth_scale": 0.001}))
        config = load_config(None, [f"augment.crop=[{h}, {w}]"])
        ds = FolderDataset(root, names=names, transform=build_transform(config, train=True))
        times = []
        for r in range(repeats):
            for i in range(len(ds)):
                t0 = time.perf_counter()
                ds[i]
                times.append(time.perf_counter() - t0)
                ds.set_epoch(r + 1)
    return {"ms_per_frame": round(1000 * statistics.median(times), 2),
            "transforms": "scale 0.5-2, crop (focus 0.5), flip, colour jitter"}


def main(argv: List[str] | None = None) -> Dict[str, Any]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    size = (args.size[0], args.size[1])
    configs = [Config(v, False, args, device) for v in args.models]
    if not args.no_adversarial and "bifcnet" in args.models:
        configs.append(Config("bifcnet", True, args, device))
    if args.channels_last:
        configs += [Config(v, False, args, device, channels_last=True) for v in args.models]
    batch = make_batch(args.batch, size, device)
    times: Dict[str, List[float]] = {c.name: [] for c in configs}
    for r in range(args.warmup + args.repeats):
        for c in configs:
            dt = c.step(batch)
            if r >= args.warmup:
                times[c.name].append(dt)
        print(f"round {r + 1}/{args.warmup + args.repeats}: "
              + ", ".join(f"{c.name} {times[c.name][-1]:.2f} s" for c in configs
                          if times[c.name]), file=sys.stderr)
    results = {}
    for c in configs:
        med = statistics.median(times[c.name])
        results[c.name] = {
            "images_per_s": round(args.batch / med, 3),
            "step_s_median": round(med, 4),
            "step_s_all": [round(t, 4) for t in times[c.name]],
            "params_m": round(c.params / 1e6, 2),
        }
    out: Dict[str, Any] = {
        "benchmark": "bench_train",
        "device": str(device) if device.type != "cuda" else torch.cuda.get_device_name(device),
        "cpu": cpu_name(),
        "cores_visible": os.cpu_count(),
        "threads": args.threads,
        "backbone": args.backbone,
        "size": list(size),
        "batch": args.batch,
        "autocast": str(configs[0].amp) if configs[0].amp else "off",
        # Whether bfloat16 autocast has hardware here (what train.amp_cpu: auto decides by).
        "cpu_bf16_units": cpu_has_bf16_units(),
        "warmup": args.warmup,
        "repeats": args.repeats,
        "torch": torch.__version__,
        "results": results,
    }
    if "bifcnet+adversarial" in results:
        out["adversarial_step_ratio"] = round(
            results["bifcnet+adversarial"]["step_s_median"] / results["bifcnet"]["step_s_median"],
            3)
    if args.channels_last:
        # NHWC step time over NCHW step time, per variant, in the same rounds.
        out["channels_last_step_ratio"] = {
            v: round(results[f"{v}+channels_last"]["step_s_median"]
                     / results[v]["step_s_median"], 3) for v in args.models}
    out["data"] = time_data(size, repeats=2)
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
