"""Speed of graspsel.select on 750x750 collar masks against the vectorised NumPy/SciPy baseline.

Prints one JSON object: per mask, the median time of `graspsel.select` (single-threaded: the
core runs no threads) and of `baselines.numpy_select.select_pixels`, both measured in this
process in the same run, their ratio, whether both chose the same pixels, and the core's
operation count (`Selection.work`).

With ``--predictions FILE`` it also times the shipped model's own predicted masks of held-out
scenes, read from a cache that ``--predict`` writes once (segmenting takes ~1 s a frame, so it
is not redone on every run; the cache records which checkpoint predicted it):

    .venv/bin/python benchmarks/bench_select.py [--repeats 200] [--size 750]
        [--predictions out/rust/predicted_synth480v2.npz [--predict --dataset DIR
         --scenes 250-259 --checkpoint CKPT]] [--only large_ring,large_ring_2000_strays]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.baselines import numpy_select


def add_strays(mask: np.ndarray, count: int, seed: int) -> np.ndarray:
    """`mask` with exactly `count` stray label pixels (outer or inner) in blobs of 1-4 x 1-4
    pixels all over the image, painted over background and cloth only, as a trained
    network's segmentation has them."""
    rng = np.random.default_rng(seed)
    out = mask.copy()
    h, w = mask.shape
    left = count
    while left > 0:
        r, c = rng.integers(0, h - 4), rng.integers(0, w - 4)
        bh, bw = rng.integers(1, 5, size=2)
        label = rng.integers(1, 3)
        block = out[r:r + bh, c:c + bw]
        free = np.argwhere((block != 1) & (block != 2))[:left]
        block[free[:, 0], free[:, 1]] = label
        left -= len(free)
    return out


def shapes(size: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Collar masks of different character at size x size, with Kinect-like depth.

    Three synthetic hanging garments (exact labels of `graspsel.synth` scenes), the same first
    scene with segmentation-like errors (ragged edges, spurious blobs all over the image), and
    a large drawn ring (a collar filling a third of the image) clean and with 200 and 2000
    stray label pixels, which stretch the collar's bounding box to the whole image.
    """
    from graspsel.examples import collar_example
    from graspsel.synth import generate_scene

    out = {}
    for seed in (0, 1, 2):
        scene = generate_scene(seed, size=(size, size))
        out[f"synth_seed{seed}"] = (scene.label, scene.depth)
    rng = np.random.default_rng(7)
    mask, depth = out["synth_seed0"]
    mask = mask.copy()
    collar = (mask == 1) | (mask == 2)
    ragged = collar & (rng.random(mask.shape) < 0.08)
    mask[ragged] = np.where(mask[ragged] == 1, 2, 1)
    for _ in range(40):
        r, c = rng.integers(0, size - 8, 2)
        mask[r:r + rng.integers(1, 6), c:c + rng.integers(1, 6)] = rng.integers(1, 3)
    out["synth_seed0_noisy"] = (mask, depth)
    ring = collar_example((size, size), tilt_deg=12.0)
    out["large_ring"] = (ring.mask, ring.depth)
    for strays in (200, 2000):
        out[f"large_ring_{strays}_strays"] = (add_strays(ring.mask, strays, seed=strays),
                                              ring.depth)
    return out


def scene_range(text: str) -> list[int]:
    """ "250-259" or "250,252" as a list of scene indices."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def predict_masks(path: Path, dataset: Path, scenes: list[int], checkpoint: str | None) -> None:
    """Segments the scenes of a `graspsel synth` folder with a checkpoint (default the shipped
    model) on one CPU thread and writes their predicted masks, depths and true labels to
    ``path`` (.npz), with the checkpoint's path and SHA-256."""
    import io

    import torch

    from graspsel import io as gio
    from graspsel.segmenter import Segmenter, default_weights_path

    torch.set_num_threads(1)
    ckpt = Path(checkpoint) if checkpoint else default_weights_path()
    seg = Segmenter.from_checkpoint(ckpt, device="cpu")
    arrays: dict[str, np.ndarray] = {}
    for i in scenes:
        name = f"{i:06d}"
        bgr = gio.read_image(dataset / "rgb" / f"{name}.png", "rgb")
        depth = gio.read_image(dataset / "depth" / f"{name}.png", "depth")
        meta = json.loads((dataset / "meta" / f"{name}.json").read_text())
        arrays[f"mask_{name}"] = seg.predict(np.ascontiguousarray(bgr[..., ::-1]), depth,
                                             depth_scale=meta["depth_scale"])
        arrays[f"depth_{name}"] = depth
        arrays[f"label_{name}"] = gio.read_image(dataset / "label" / f"{name}.png", "label")
    arrays["checkpoint"] = np.array(str(ckpt))
    arrays["checkpoint_sha256"] = np.array(hashlib.sha256(ckpt.read_bytes()).hexdigest())
    arrays["dataset"] = np.array(str(dataset))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with gio.atomic_write(path) as f:
        f.write(buf.getvalue())


def predicted(path: Path) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict[str, str]]:
    """The cached predicted masks with their scenes' depths, and what predicted them."""
    with np.load(path) as z:
        masks = {f"predicted_{k[5:]}": (z[k], z[f"depth_{k[5:]}"])
                 for k in sorted(z.files) if k.startswith("mask_")}
        about = {k: str(z[k]) for k in ("checkpoint", "checkpoint_sha256", "dataset")}
    return masks, about


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up: first-touch page faults and lazy imports are not the steady state
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def thread_scaling(mask: np.ndarray, depth: np.ndarray, calls: int) -> dict[str, float]:
    """Wall time of `calls` selects run one after another and split over one Python thread per
    core: with the GIL released while the core runs, the threads overlap."""
    from concurrent.futures import ThreadPoolExecutor

    import graspsel

    one = lambda _=None: graspsel.select(mask, depth)  # noqa: E731
    one()
    t0 = time.perf_counter()
    for _ in range(calls):
        one()
    serial = time.perf_counter() - t0
    workers = os.cpu_count() or 1
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(one, range(workers)))
        t0 = time.perf_counter()
        list(pool.map(one, range(calls)))
        threaded = time.perf_counter() - t0
    return {"python_threads": workers, "serial_s": round(serial, 4),
            "threaded_s": round(threaded, 4), "speedup": round(serial / threaded, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--baseline-repeats", type=int, default=10)
    ap.add_argument("--size", type=int, default=750)
    ap.add_argument("--predictions", type=Path, default=None,
                    help="also time the predicted masks cached in this .npz")
    ap.add_argument("--predict", action="store_true",
                    help="(re)write the --predictions cache first (needs torch)")
    ap.add_argument("--dataset", type=Path, default=Path("out/data/synth480v2"))
    ap.add_argument("--scenes", default="250-259", help="held-out scenes to predict")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped model")
    ap.add_argument("--only", default=None,
                    help="comma-separated mask names to time (default: all)")
    args = ap.parse_args()

    import graspsel

    results = {}
    masks = shapes(args.size)
    about_predictions = None
    if args.predictions is not None:
        if args.predict:
            predict_masks(args.predictions, args.dataset, scene_range(args.scenes),
                          args.checkpoint)
        extra, about_predictions = predicted(args.predictions)
        masks.update(extra)
    if args.only:
        keep = args.only.split(",")
        unknown = sorted(set(keep) - set(masks))
        if unknown:
            ap.error(f"--only: unknown masks {unknown}; known: {sorted(masks)}")
        masks = {k: masks[k] for k in keep} | {"synth_seed0": masks["synth_seed0"]}
    for name, (mask, depth) in masks.items():
        ours_s = median_seconds(lambda m=mask, d=depth: graspsel.select(m, d), args.repeats)
        base = median_seconds(lambda m=mask, d=depth: numpy_select.select_pixels(m, d),
                              args.baseline_repeats)
        report = graspsel.select_report(mask, depth)
        ours = [(g.side, *g.pixel) for g in report.grasps]
        theirs = [(s, u, v) for s, u, v, _ in numpy_select.select_pixels(mask, depth)]
        results[name] = {
            "outer_pixels": int((mask == 1).sum()),
            "inner_pixels": int((mask == 2).sum()),
            "graspsel_ms": round(ours_s * 1e3, 4),
            "numpy_scipy_ms": round(base * 1e3, 3),
            "speedup": round(base / ours_s, 1),
            "same_pixels": ours == theirs,
            "work_per_collar_pixel": round(
                report.work["total"] / max(1, report.n_outer + report.n_inner), 2),
        }
    mask, depth = masks["synth_seed0"]
    print(json.dumps({
        "benchmark": "select",
        "gil_released": thread_scaling(mask, depth, calls=4 * args.repeats),
        "size": [args.size, args.size],
        "repeats": args.repeats,
        "baseline_repeats": args.baseline_repeats,
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "machine": platform.processor() or platform.machine(),
        "numpy": np.__version__,
        "predictions": about_predictions,
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
