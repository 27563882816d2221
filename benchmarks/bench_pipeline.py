"""Time per frame of graspsel.Pipeline on this CPU: segmentation, selection, and selection's share.

Prints one JSON object: for synthetic 480x640 scenes, the median over repeats of the
pipeline's own timings (input checks, segmentation, selection, total) and selection's share
of segmentation + selection (the target is under 1 %), with selection timed both on the
model's predicted mask and on the scene's exact labels (what a well-trained model's mask
looks like; an untrained model's mask can be empty or all noise).

The model is the shipped one (``Segmenter.default()``) or ``--checkpoint``; without either it
is an untrained, seeded BiFCNet of the default recipe's architecture (ResNet-18), which costs
the same to run as a trained one.

The real Kinect frames of ../shared/data/real, where present, are timed too (and with
``--overlays DIR`` drawn there, as in docs/img/).

    .venv/bin/python benchmarks/bench_pipeline.py [--repeats 5] [--size 480 640] [--threads 1]
        [--checkpoint C] [--overlays docs/img] [--channels-last]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load_model(checkpoint: str | None, seed: int) -> tuple[object, dict]:
    import torch

    from graspsel.segmenter import Segmenter

    if checkpoint:
        return Segmenter.from_checkpoint(checkpoint, device="cpu"), {"checkpoint": checkpoint}
    try:
        import hashlib

        from graspsel.segmenter import default_weights_path

        seg = Segmenter.default(device="cpu")
        path = default_weights_path()
        return seg, {"shipped_model": str(path), "bytes": path.stat().st_size,
                     "sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
                     "architecture": {"name": seg.module.model.registry_name,
                                      **seg.module.model.registry_kwargs}}
    except (AttributeError, FileNotFoundError) as exc:
        from graspsel.checkpoint import default_normalization
        from graspsel.models import create

        torch.manual_seed(seed)
        model = create("bifcnet", backbone="resnet18")
        return Segmenter(model, default_normalization(), device="cpu"), {
            "untrained": "bifcnet resnet18, seeded", "why": f"no shipped model ({exc})"}


# The real Kinect frames of ../shared/data/real (SOURCES.md there): folder, rgb, depth, metres
# per unit (None: float metres), fx, fy, cx, cy.
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
REAL_FRAMES = [
    ("nyu_sgacnet", "rgb.png", "depth.png", 0.001, 518.8579, 519.4696, 325.5824, 253.7362),
    ("nyu_rcnn", "rgb.png", "depth_raw.png", 0.001, 518.8579, 519.4696, 285.5824, 208.7362),
    ("kinect2_esanet", "rgb.png", "depth.png", 0.0001, 365.0, 365.0, 256.0, 212.0),
    ("tum", "rgb.png", "depth.png", 0.0002, 525.0, 525.0, 319.5, 239.5),
    ("nyu_sagate", "rgb_0.jpg", "depth_0.npy", None, 518.8579, 519.4696, 325.5824, 253.7362),
]


def real_frames(segmenter: object, repeats: int, overlays: Path | None) -> list[dict]:
    """Time the pipeline on each real frame; with ``overlays``, write its picture there as
    real_NAME.png, scaled down (from 3/4) until the PNG is under 145 kB."""
    import statistics

    import cv2
    import numpy as np

    import graspsel
    from graspsel.io import atomic_write
    from graspsel.overlay import draw_grasps
    from graspsel.pipeline import Pipeline

    rows = []
    for name, rgb_name, depth_name, scale, *K in REAL_FRAMES:
        folder = REAL / name
        if not (folder / rgb_name).is_file():
            continue
        rgb = cv2.imread(str(folder / rgb_name), cv2.IMREAD_COLOR)[..., ::-1].copy()
        path = folder / depth_name
        depth = (np.load(path) if path.suffix == ".npy"
                 else cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
        camera = graspsel.Camera(*K)
        pipe = Pipeline(segmenter, camera=camera, depth_scale=scale or 0.001)
        runs = [pipe.grasps(rgb, depth) for _ in range(repeats + 1)][1:]
        r = runs[0]
        row = {"frame": name, "size": list(depth.shape),
               "segment_s": round(statistics.median(x.timings["segment"] for x in runs), 6),
               "select_s": round(statistics.median(x.timings["select"] for x in runs), 6),
               "grasps": len(r.grasps), "note": r.note,
               "holes": round(float((pipe.depth_metres(depth, depth.shape) == 0).mean()), 4)}
        if overlays is not None:
            img = draw_grasps(r.mask, r.grasps, rgb, camera=camera,
                              title=f"{name}: predicted mask")
            f = 0.75
            while True:
                small = cv2.resize(img, (round(img.shape[1] * f), round(img.shape[0] * f)),
                                   interpolation=cv2.INTER_AREA)
                data = cv2.imencode(".png", small, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1]
                if len(data) <= 145_000:
                    break
                f *= 0.9
            with atomic_write(overlays / f"real_{name}.png") as fh:
                fh.write(data.tobytes())
            row["overlay"] = str(overlays / f"real_{name}.png")
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    ap.add_argument("--scenes", type=int, default=2, help="synthetic scenes (seeds 0..N-1)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    ap.add_argument("--checkpoint")
    ap.add_argument("--overlays", type=Path, help="write the real frames' overlays here "
                    "(real_NAME.png)")
    ap.add_argument("--channels-last", action="store_true",
                    help="also time Segmenter(channels_last=True), its runs interleaved with "
                    "the NCHW ones, and print its segmentation time's ratio to theirs")
    args = ap.parse_args()

    import numpy as np
    import torch

    import graspsel
    from graspsel.pipeline import Pipeline
    from graspsel.segmenter import Segmenter
    from graspsel.synth import generate_scene

    if args.threads:
        torch.set_num_threads(args.threads)
    segmenter, model_info = load_model(args.checkpoint, seed=0)
    # The same weights in the NHWC layout: a copy, since the layout change is made in place.
    nhwc = (Segmenter(copy.deepcopy(segmenter.module.model), segmenter.normalization,
                      device="cpu", channels_last=True) if args.channels_last else None)
    per_scene = []
    for seed in range(args.scenes):
        scene = generate_scene(seed, size=tuple(args.size))
        pipe = Pipeline(segmenter, camera=scene.camera, T_base_camera=scene.T_base_camera)
        pipe.grasps(scene.rgb, scene.depth)  # warm-up: first-call allocations
        runs, runs_cl = [], []
        pipe_cl = (None if nhwc is None else
                   Pipeline(nhwc, camera=scene.camera, T_base_camera=scene.T_base_camera))
        if pipe_cl is not None:
            pipe_cl.grasps(scene.rgb, scene.depth)
        for _ in range(args.repeats):
            # Interleaved, so that a change in the machine's load falls on both layouts.
            runs.append(pipe.grasps(scene.rgb, scene.depth))
            if pipe_cl is not None:
                runs_cl.append(pipe_cl.grasps(scene.rgb, scene.depth))
        timings = {k: statistics.median(r.timings[k] for r in runs)
                   for k in ("prepare", "segment", "select", "total")}
        depth_m = pipe.depth_metres(scene.depth, scene.depth.shape)
        on_labels = []
        for _ in range(max(args.repeats, 20)):
            t0 = time.perf_counter()
            pipe.select(scene.label, depth_m)
            on_labels.append(time.perf_counter() - t0)
        select_labels = statistics.median(on_labels)
        seg = timings["segment"]
        layout = {}
        if runs_cl:
            seg_cl = statistics.median(r.timings["segment"] for r in runs_cl)
            layout = {"channels_last": {
                "segment_s": round(seg_cl, 6),
                "segment_ratio": round(seg_cl / seg, 4),
                "labels_differ_px": int((runs_cl[0].mask != runs[0].mask).sum())}}
        per_scene.append({
            "seed": seed,
            "seconds": {k: round(v, 6) for k, v in timings.items()},
            "select_on_labels_s": round(select_labels, 6),
            "select_share": round(timings["select"] / (seg + timings["select"]), 6),
            "select_share_on_labels": round(select_labels / (seg + select_labels), 6),
            "grasps_on_prediction": len(runs[0].grasps),
            "grasps_on_labels": len(pipe.select(scene.label, depth_m).grasps),
            **layout,
        })
    real = real_frames(segmenter, max(1, args.repeats // 2), args.overlays)
    seg = statistics.median(s["seconds"]["segment"] for s in per_scene)
    sel = statistics.median(s["seconds"]["select"] for s in per_scene)
    sel_l = statistics.median(s["select_on_labels_s"] for s in per_scene)
    worst = max(max(s["select_share"], s["select_share_on_labels"]) for s in per_scene)
    print(json.dumps({
        "benchmark": "pipeline",
        "machine": {"cpu": platform.processor() or platform.machine(),
                    "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "torch": torch.__version__, "graspsel": graspsel.__version__,
                    "numpy": np.__version__,
                    "load_average_1min": round(os.getloadavg()[0], 2)},
        "model": model_info,
        "size": list(args.size),
        "repeats": args.repeats,
        "median": {"segment_s": round(seg, 6), "select_s": round(sel, 6),
                   "select_on_labels_s": round(sel_l, 6),
                   "select_share": round(sel / (seg + sel), 6),
                   "select_share_on_labels": round(sel_l / (seg + sel_l), 6)},
        **({"channels_last": {
            "segment_s": round(statistics.median(
                s["channels_last"]["segment_s"] for s in per_scene), 6),
            "segment_ratio_median": round(statistics.median(
                s["channels_last"]["segment_ratio"] for s in per_scene), 4)}}
           if args.channels_last else {}),
        "target": "selection under 1 % of segmentation + selection",
        "meets_target": worst < 0.01,
        "per_scene": per_scene,
        "real_frames": real,
    }, indent=2))


if __name__ == "__main__":
    main()
