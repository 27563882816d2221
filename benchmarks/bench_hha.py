"""Benchmark of the HHA encoder on the real NYUDv2 frame: time per 480x640 frame (median of
repeats, one thread) against a baseline that solves the per-pixel plane fits with a batched
``np.linalg.solve``, and the per-channel correlation with the published HHA image. Prints JSON."""

from __future__ import annotations

import os

# One thread, as the numbers are stated (set before numpy loads its BLAS).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "nyu_sagate"
NYU_K = (518.8579, 519.4696, 325.5824, 253.7362)


def _numpy_solve(a00, a11, a22, a01, a02, a12, b) -> np.ndarray:
    m = np.stack([np.stack([a00, a01, a02], -1), np.stack([a01, a11, a12], -1),
                  np.stack([a02, a12, a22], -1)], -2)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.abs(np.linalg.det(m)) > 0
        m[~ok] = np.eye(3)  # windows without points: NaN below, as the closed form gives
        n = np.linalg.solve(m, np.stack(b, -1)[..., None])[..., 0]
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[~ok] = np.nan
    return n


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    import cv2

    from graspsel.data import hha as hha_mod

    cv2.setNumThreads(1)
    if not REAL.is_dir():
        print(json.dumps({"error": f"real frame not found at {REAL}"}))
        return 1
    depth = np.load(REAL / "depth_0.npy")
    ref = cv2.imread(str(REAL / "hha_0.jpg"))[..., ::-1].astype(np.float64)
    ours = hha_mod.hha(depth, NYU_K)
    corr = [float(np.corrcoef(ours[..., c].ravel().astype(float), ref[..., c].ravel())[0, 1])
            for c in range(3)]
    mae = [float(np.abs(ours[..., c].astype(float) - ref[..., c]).mean()) for c in range(3)]
    closed = _median_time(lambda: hha_mod.hha(depth, NYU_K), args.repeats)
    original = hha_mod._solve_symmetric
    hha_mod._solve_symmetric = _numpy_solve
    try:
        baseline_out = hha_mod.hha(depth, NYU_K)
        baseline = _median_time(lambda: hha_mod.hha(depth, NYU_K), args.repeats)
    finally:
        hha_mod._solve_symmetric = original
    result = {
        "frame": "nyu_sagate/depth_0.npy (480x640)",
        "correlation": dict(zip(("disparity", "height", "angle"), corr)),
        "mean_abs_diff": dict(zip(("disparity", "height", "angle"), mae)),
        "seconds_per_frame": closed,
        "baseline_numpy_solve_seconds_per_frame": baseline,
        "speedup_vs_numpy_solve": baseline / closed,
        "max_channel_diff_vs_numpy_solve": int(np.abs(baseline_out.astype(int) - ours).max()),
        "gravity": hha_mod.gravity_direction(depth, NYU_K).tolist(),
        "repeats": args.repeats,
        "threads": 1,
    }
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
