"""Forward latency of BiFCNet, stacking and RGB-only DeepLab V3+, printed as JSON.

Default: this machine's CPU at 480x640, ResNet-18 and ResNet-50, all three variants.
GPU frame rate of the paper's model:

    python benchmarks/bench_model.py --device cuda --half --size 750 750 --backbone resnet101

Models are timed in interleaved rounds (one forward of each model per round) so that load
from other processes on the machine hits every model alike; the reported latency is the
median over rounds. The FCF overhead is reported twice: as the difference of whole-model
latencies (BiFCNet minus stacking, over BiFCNet), and from the fusion modules alone, run on
the real stage feature shapes, which is far less noisy on a shared CPU.

``--decoder-channels`` / ``--decoder-stride`` build every model with those decoder options.
``--shipped`` times the model that ships (``Segmenter.default()``, end to end from uint8 RGB
and uint16 depth to the mask) against BiFCNet-ResNet-18 with the default decoder, interleaved
in the same rounds, and reports its file size and the latency ratio.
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
from torch import nn

from graspsel import models

# Run as a script: the repository root makes `benchmarks` importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.machine import cpu_name

VARIANTS = ("deeplabv3plus_rgb", "stacking", "bifcnet")
TARGET_OVERHEAD_PCT = 15.0
TARGET_GPU_FPS = 30.0  # BiFCNet-ResNet-101, 750x750, float16 (issue 4)




def parse_args(argv: List[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    parser.add_argument("--half", action="store_true", help="float16 weights and inputs")
    parser.add_argument("--size", type=int, nargs=2, default=[480, 640], metavar=("H", "W"))
    parser.add_argument(
        "--backbone",
        nargs="+",
        default=["resnet18", "resnet50"],
        choices=list(models.BACKBONES),
    )
    parser.add_argument("--models", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument(
        "--repeats", type=int, default=None, help="timed rounds (default 5 on CPU, 50 on GPU)"
    )
    parser.add_argument(
        "--warmup",
        type=int,
        default=None,
        help="untimed rounds first (default 1 on CPU, 10 on GPU, where cuDNN autotunes)",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--decoder-channels", type=int, default=256)
    parser.add_argument("--decoder-stride", type=int, default=4, choices=[4, 2, 1])
    parser.add_argument(
        "--shipped",
        action="store_true",
        help="time Segmenter.default() against BiFCNet-ResNet-18 instead of the variants",
    )
    parser.add_argument(
        "--channels-last",
        action="store_true",
        help="NHWC memory format (faster convolutions on tensor-core GPUs)",
    )
    return parser.parse_args(argv)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], Any], device: torch.device) -> float:
    """Seconds one call of ``fn`` takes, with the GPU drained before and after."""
    sync(device)
    start = time.perf_counter()
    fn()
    sync(device)
    return time.perf_counter() - start


def interleaved(
    calls: Dict[str, Callable[[], Any]], device: torch.device, repeats: int, warmup: int
) -> Dict[str, List[float]]:
    """Time every call once per round, ``repeats`` rounds after ``warmup`` rounds."""
    times: Dict[str, List[float]] = {name: [] for name in calls}
    for round_ in range(warmup + repeats):
        for name, fn in calls.items():
            t = timed(fn, device)
            if round_ >= warmup:
                times[name].append(t)
    return times


def stage_features(model: nn.Module, rgb: torch.Tensor, depth: torch.Tensor) -> List[Any]:
    """The (R, D) pairs each fusion module of ``model`` receives in a forward pass."""
    pairs: List[Any] = []
    hooks = [
        f.register_forward_hook(lambda m, args, out: pairs.append((args[0], args[1])))
        for f in model.fusions
    ]
    try:
        model(rgb, depth)
    finally:
        for h in hooks:
            h.remove()
    return pairs


def bench_backbone(args: argparse.Namespace, backbone: str, device: torch.device) -> Dict:
    dtype = torch.float16 if args.half else torch.float32
    h, w = args.size
    gen = torch.Generator().manual_seed(0)
    fmt = torch.channels_last if args.channels_last else torch.contiguous_format
    rgb = torch.randn(1, 3, h, w, generator=gen).to(device, dtype, memory_format=fmt)
    depth = torch.randn(1, 1, h, w, generator=gen).to(device, dtype, memory_format=fmt)
    built: Dict[str, nn.Module] = {}
    for name in args.models:
        torch.manual_seed(0)
        model = models.create(
            name,
            backbone=backbone,
            decoder_channels=args.decoder_channels,
            decoder_stride=args.decoder_stride,
        ).to(device, dtype, memory_format=fmt)
        built[name] = model.eval()
    params = {name: sum(p.numel() for p in m.parameters()) for name, m in built.items()}
    with torch.inference_mode():
        calls = {name: (lambda m=m: m(rgb, depth)) for name, m in built.items()}
        times = interleaved(calls, device, args.repeats, args.warmup)
        report: Dict[str, Any] = {"backbone": backbone, "models": {}}
        for name in built:
            median = statistics.median(times[name])
            report["models"][name] = {
                "params": params[name],
                "latency_ms_median": round(1e3 * median, 2),
                "latency_ms_min": round(1e3 * min(times[name]), 2),
                "latency_ms_all": [round(1e3 * t, 2) for t in times[name]],
                "fps": round(1.0 / median, 2),
            }
        if "bifcnet" in built and "stacking" in built:
            bif = statistics.median(times["bifcnet"])
            stk = statistics.median(times["stacking"])
            # The fusion modules alone, on the features they really see.
            fcf_pairs = stage_features(built["bifcnet"], rgb, depth)
            stk_pairs = stage_features(built["stacking"], rgb, depth)
            fusion_calls = {
                "fcf": lambda: [f(r, d) for f, (r, d) in zip(built["bifcnet"].fusions, fcf_pairs)],
                "stacking": lambda: [
                    f(r, d) for f, (r, d) in zip(built["stacking"].fusions, stk_pairs)
                ],
            }
            fusion = interleaved(fusion_calls, device, max(args.repeats, 5), args.warmup)
            fcf_t = statistics.median(fusion["fcf"])
            stk_fuse_t = statistics.median(fusion["stacking"])
            bif_min, stk_min = min(times["bifcnet"]), min(times["stacking"])
            report["bifcnet_vs_stacking"] = {
                "latency_ratio": round(bif / stk, 4),
                "overhead_pct_of_forward_whole_model": round(100.0 * (bif - stk) / bif, 2),
                # The fastest round is the least disturbed one on a shared machine.
                "overhead_pct_of_forward_whole_model_min": round(
                    100.0 * (bif_min - stk_min) / bif_min, 2
                ),
                "fusion_modules_ms": {
                    "fcf": round(1e3 * fcf_t, 2),
                    "stacking": round(1e3 * stk_fuse_t, 2),
                    "fcf_min": round(1e3 * min(fusion["fcf"]), 2),
                    "stacking_min": round(1e3 * min(fusion["stacking"]), 2),
                },
                "overhead_pct_of_forward_fusion_modules": round(
                    100.0 * (fcf_t - stk_fuse_t) / bif, 2
                ),
            }
    return report


def bench_shipped(args: argparse.Namespace, device: torch.device) -> Dict:
    """The shipped model end to end (``Segmenter.predict``) against BiFCNet-ResNet-18."""
    import numpy as np

    from graspsel.segmenter import Segmenter, default_weights_path

    h, w = args.size
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    depth = rng.integers(500, 2500, size=(h, w)).astype(np.uint16)
    shipped = Segmenter.default(device=device)
    torch.manual_seed(0)
    baseline = models.create("bifcnet", backbone="resnet18").to(device).eval()
    rgb_t = torch.randn(1, 3, h, w, device=device)
    depth_t = torch.randn(1, 1, h, w, device=device)

    def run_baseline() -> None:
        with torch.inference_mode():
            baseline(rgb_t, depth_t)

    calls = {
        "shipped_predict": lambda: shipped.predict(rgb, depth, depth_scale=0.001),
        "bifcnet_resnet18_forward": run_baseline,
    }
    times = interleaved(calls, device, args.repeats, args.warmup)
    med = {k: statistics.median(v) for k, v in times.items()}
    net = shipped.module.model
    path = default_weights_path()
    return {
        "checkpoint": path.name,
        "file_bytes": path.stat().st_size,
        "model": getattr(net, "registry_name", type(net).__name__),
        "kwargs": getattr(net, "registry_kwargs", None),
        "params": sum(p.numel() for p in net.parameters()),
        "baseline_params": sum(p.numel() for p in baseline.parameters()),
        "latency_ms_median": {k: round(1e3 * v, 2) for k, v in med.items()},
        "latency_ms_min": {k: round(1e3 * min(v), 2) for k, v in times.items()},
        "ratio_shipped_over_baseline": round(
            med["shipped_predict"] / med["bifcnet_resnet18_forward"], 4
        ),
    }


def main(argv: List[str] | None = None) -> int:
    args = parse_args(argv)
    device = torch.device(args.device)
    gpu = device.type == "cuda"
    if args.repeats is None:
        args.repeats = 50 if gpu else 5
    if args.warmup is None:
        args.warmup = 10 if gpu else 1
    if device.type == "cuda":
        if not torch.cuda.is_available():
            print(json.dumps({"error": "CUDA requested but not available"}))
            return 2
        torch.backends.cudnn.benchmark = True
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    # Other processes on the machine inflate CPU timings; record how busy it was.
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    machine = {
        "load_average_1min_before": load_before,
        "device": str(device),
        "device_name": (
            torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name()
        ),
        "cpu_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    if args.shipped:
        out_shipped = {
            "benchmark": "bench_model --shipped",
            **machine,
            "size_hw": list(args.size),
            "repeats": args.repeats,
            "result": bench_shipped(args, device),
        }
        print(json.dumps(out_shipped, indent=2))
        return 0
    results = [bench_backbone(args, b, device) for b in args.backbone]
    overheads = [
        r["bifcnet_vs_stacking"]["overhead_pct_of_forward_fusion_modules"]
        for r in results
        if "bifcnet_vs_stacking" in r
    ]
    out = {
        "benchmark": "bench_model",
        **machine,
        "dtype": "float16" if args.half else "float32",
        "size_hw": list(args.size),
        "batch": 1,
        "repeats": args.repeats,
        "mode": "eval + torch.inference_mode",
        "results": results,
        "target_overhead_pct": TARGET_OVERHEAD_PCT,
        "meets_overhead_target": bool(overheads) and max(overheads) <= TARGET_OVERHEAD_PCT,
    }
    if device.type == "cuda":
        fps = [r["models"]["bifcnet"]["fps"] for r in results if "bifcnet" in r["models"]]
        out["channels_last"] = args.channels_last
        out["target_gpu_fps_bifcnet"] = TARGET_GPU_FPS
        out["meets_gpu_fps_target"] = bool(fps) and min(fps) >= TARGET_GPU_FPS
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
