"""Speed of graspsel.select on 750x750 collar masks against the vectorised NumPy/SciPy baseline.

Prints one JSON object: per shape, the median time of `graspsel.select` (single-threaded and
with all cores, each in its own process since rayon's pool is fixed at start-up), the median
of `baselines.numpy_select.select_pixels` measured in the same process, their ratio, and
whether both chose the same pixels.

    .venv/bin/python benchmarks/bench_select.py [--repeats 50] [--size 750]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.baselines import numpy_select


def shapes(size: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Collar masks of different character at size x size, with Kinect-like depth.

    Three synthetic hanging garments (exact labels of `graspsel.synth` scenes), the same first
    scene with segmentation-like errors (ragged edges, spurious blobs all over the image, which
    stretch the collar's box to the whole image), and a large drawn ring (a collar filling a
    third of the image, the box-heavy case).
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
    return out


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up: first-touch page faults and lazy imports are not the steady state
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def time_graspsel(size: int, repeats: int) -> dict[str, float]:
    import graspsel

    return {name: median_seconds(lambda m=m, d=d: graspsel.select(m, d), repeats)
            for name, (m, d) in shapes(size).items()}


def thread_scaling(mask: np.ndarray, depth: np.ndarray, calls: int) -> dict[str, float]:
    """Wall time of `calls` selects run one after another and split over one Python thread per
    core: with the GIL released while the core runs, the threads overlap. Use a collar below
    the size at which the core itself goes parallel, so only the Python threads overlap."""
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


def graspsel_in_subprocess(size: int, repeats: int, threads: int | None) -> dict[str, float]:
    env = dict(os.environ)
    if threads is not None:
        env["RAYON_NUM_THREADS"] = str(threads)
    code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import bench_select as b; print(json.dumps(b.time_graspsel({size}, {repeats})))")
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--baseline-repeats", type=int, default=10)
    ap.add_argument("--size", type=int, default=750)
    args = ap.parse_args()

    import graspsel

    single = graspsel_in_subprocess(args.size, args.repeats, threads=1)
    multi = graspsel_in_subprocess(args.size, args.repeats, threads=None)
    results = {}
    # Scenes are generated once per process; this one also times the baseline.
    masks = shapes(args.size)
    for name, (mask, depth) in masks.items():
        base = median_seconds(lambda m=mask, d=depth: numpy_select.select_pixels(m, d),
                              args.baseline_repeats)
        ours = [(g.side, *g.pixel) for g in graspsel.select(mask, depth)]
        theirs = [(s, u, v) for s, u, v, _ in numpy_select.select_pixels(mask, depth)]
        results[name] = {
            "outer_pixels": int((mask == 1).sum()),
            "inner_pixels": int((mask == 2).sum()),
            "graspsel_ms_1_thread": round(single[name] * 1e3, 4),
            "graspsel_ms_all_cores": round(multi[name] * 1e3, 4),
            "numpy_scipy_ms": round(base * 1e3, 3),
            "speedup_1_thread": round(base / single[name], 1),
            "speedup_all_cores": round(base / multi[name], 1),
            "same_pixels": ours == theirs,
        }
    mask, depth = masks["synth_seed0"]
    print(json.dumps({
        "benchmark": "select",
        "gil_released": thread_scaling(mask, depth, calls=4 * args.repeats),
        "size": [args.size, args.size],
        "repeats": args.repeats,
        "baseline_repeats": args.baseline_repeats,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "numpy": np.__version__,
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
