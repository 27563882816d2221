"""Where a row's grasps land against the trial scene's true collar, and how often each kind
holds: every grasp of the experiments' trial lines (this checkout's out/experiments/rows
where it has the row's, else the record in benchmarks/results/experiments), by the scene's
true class at the grasp pixel and its distance to the nearest true outer-edge pixel, with the
share that the trial's gripper held.

    OMP_NUM_THREADS=1 python benchmarks/grasp_offsets.py V-select L-labels B-prob-0.9-fallback

Prints JSON. Scenes come from the experiments' scene cache (out/experiments/scenes), and are
generated there when missing (seconds each). The segmentation scores say how many pixels are
wrong; this says which wrong pixels the selection rule picks, and what that costs in the
trial (docs/experiments.md, session 7).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspsel.labels import CLASS_NAMES, OUTER_EDGE

sys.path.insert(0, str(Path(__file__).resolve().parent))

# Distance bins (pixels, Euclidean, to the nearest true outer-edge pixel): on the band, a
# pixel or two off (about the band's half-width: 3.6 px wide on average), a few, and far.
DISTANCE_BINS = (("on the edge", 0.0), ("1-2 px", 2.5), ("3-5 px", 5.5), ("over 5 px", np.inf))


def distance_bin(d: float) -> str:
    """The name of the bin a distance to the true outer edge falls in."""
    for name, upper in DISTANCE_BINS:
        if d <= upper:
            return name
    raise ValueError(f"distance must be a non-negative number, got {d}")


def grasp_places(label: np.ndarray, grasps: Iterable[Sequence[float]],
                 outer: int = OUTER_EDGE) -> list[tuple[str, str]]:
    """(true class name, distance bin) of each grasp pixel ``(u, v, ...)`` on ``label``."""
    import cv2

    label = np.asarray(label)
    dist = cv2.distanceTransform((label != outer).astype(np.uint8), cv2.DIST_L2,
                                 cv2.DIST_MASK_PRECISE)
    h, w = label.shape
    places = []
    for g in grasps:
        u, v = round(float(g[0])), round(float(g[1]))
        if not (0 <= u < w and 0 <= v < h):
            raise ValueError(f"grasp pixel ({u}, {v}) lies outside the {w}x{h} label")
        c = int(label[v, u])
        places.append((CLASS_NAMES[c] if c < len(CLASS_NAMES) else str(c),
                       distance_bin(float(dist[v, u]))))
    return places


def tabulate(lines: Mapping[int, Mapping[str, Any]],
             label_of: Callable[[int], np.ndarray]) -> dict[str, Any]:
    """Counts over a row's trial lines that have two grasps and a trial.

    Returns:
        ``{"trials", "success", "both_on_edge": {"n", "success"}, "places": {"class, bin":
        {"grasps", "held"}}}``; a grasp is "on the edge" when its pixel is a true outer-edge
        pixel.
    """
    places: dict[str, dict[str, int]] = {}
    trials = success = both = both_ok = 0
    for index in sorted(lines):
        line = lines[index]
        grasps, trial = line.get("grasps") or [], line.get("trial")
        if len(grasps) != 2 or not trial:
            continue
        where = grasp_places(label_of(index), grasps)
        trials += 1
        success += bool(trial["success"])
        if all(b == DISTANCE_BINS[0][0] for _, b in where):
            both += 1
            both_ok += bool(trial["success"])
        for (cls, b), held in zip(where, trial["held"]):
            t = places.setdefault(f"{cls}, {b}", {"grasps": 0, "held": 0})
            t["grasps"] += 1
            t["held"] += bool(held)
    order = {f"{c}, {b}": (i, j) for i, c in enumerate(CLASS_NAMES)
             for j, (b, _) in enumerate(DISTANCE_BINS)}
    return {"trials": trials, "success": success,
            "both_on_edge": {"n": both, "success": both_ok},
            "places": dict(sorted(places.items(), key=lambda kv: order.get(kv[0], (9, 9))))}


def main(argv: Sequence[str] | None = None) -> int:
    import experiments as ex

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows", nargs="+", help="experiment rows (V-select, L-labels, ...)")
    ap.add_argument("--out", type=Path, default=ex.ROOT / "out" / "experiments",
                    help="the experiments' folder (trial lines and the scene cache)")
    ap.add_argument("--record", type=Path, default=ex.RECORD)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 640))
    ap.add_argument("--trials", type=int, help="count scenes 0..N-1 only (default: every "
                    "scene a row has), so a figure can be read again after more scenes ran")
    args = ap.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        ap.error(f"--trials must be at least 1, got {args.trials}")
    known = ex.rows_by_name()
    unknown = [r for r in args.rows if r not in known]
    if unknown:
        ap.error(f"unknown rows {unknown}; known: {sorted(known)}")
    cache = args.out / "scenes"
    labels: dict[int, np.ndarray] = {}

    def label_of(index: int) -> np.ndarray:
        if index not in labels:
            labels[index] = ex.load_scene(index, args.size, cache).label
        return labels[index]

    result = {}
    for name in args.rows:
        row = known[name]
        lines, _ = ex.row_lines(row, ex.model_path(row, args.out, None), args.out, args.record,
                                args.size)
        if args.trials is not None:
            lines = {i: ln for i, ln in lines.items() if i < args.trials}
        result[name] = tabulate(lines, label_of)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
