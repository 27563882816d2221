"""Grasp-and-unfold trials over held-out synthetic scenes for the selection rule and its
baselines: success (the paper's criterion) and unfold quality with 95 % intervals, paired
tests, settling, spread and the 1-px perturbation flip rate. Resumable; prints JSON.

    OMP_NUM_THREADS=1 nohup python benchmarks/trial_eval.py --scenes 100 \\
        --out out/sim/eval > out/sim/eval.log 2>&1 &

``--legacy`` runs the same scenes, grasps and statistics through the trial as it was before
issue 10 (an older checkout's ``graspsel`` first on PYTHONPATH, e.g. a ``git worktree`` of
4132db2~1): its ``success`` is then the paper's criterion read literally on that trial (held at
closing, off the hanger, collar above the hem, front facing the robot; ``success_v1`` keeps its
own 50 %-coverage criterion), and the speed at scoring is measured from its last steps.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

# Run as a script: the repository root makes `benchmarks` importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.baselines.random_grasps import random_grasps

# Held-out scenes: scene i is scene_seed(EVAL_DATASET_SEED, i), a stream no training set of
# this project uses (those use dataset seed 0 and its indices).
EVAL_DATASET_SEED = 10_000
METHODS = (
    "select_paper",
    "select_circular",
    "random_outer_edge",
    "random_outer_edge_with_depth",
    "random_cloth",
    "best_collar_pair",
)


def wilson(k: int, n: int, z: float = 1.96) -> list[float | None]:
    """Wilson score interval of k successes in n trials."""
    if n == 0:
        return [None, None]
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return [max(0.0, centre - half), min(1.0, centre + half)]


def mcnemar(a: list[bool], b: list[bool]) -> dict[str, float | int]:
    """Exact two-sided McNemar test on paired outcomes (binomial on the discordant pairs)."""
    only_a = sum(x and not y for x, y in zip(a, b))
    only_b = sum(y and not x for x, y in zip(a, b))
    n = only_a + only_b
    k = min(only_a, only_b)
    p = min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n) if n else 1.0
    return {"only_first": only_a, "only_second": only_b, "p": p}


def _as_tuples(grasps):
    return [(float(g.pixel[0]), float(g.pixel[1]), *map(float, g.direction)) for g in grasps]


# The rest bound of the current trial (graspsel.sim.trial.REST_SPEED, m/s; the legacy package
# has none), used to call a legacy trial's garment settled.
LEGACY_REST_SPEED = 0.012
LEGACY_WINDOW = 10


def _legacy_trial(s, grasps, reference_coverage=None):
    """The pre-issue-10 trial, its result put in the current result's terms (see the module
    docstring); the RMS speed of its last LEGACY_WINDOW steps is recorded by wrapping
    ``cloth.step``."""
    from graspsel.sim import trial
    from graspsel.synth import cloth

    last: list[np.ndarray] = []
    step = cloth.step

    def recording(model, x, v, **kw):
        out = step(model, x, v, **kw)
        last.append(out[0])
        del last[: -(LEGACY_WINDOW + 1)]
        return out

    cloth.step = recording
    try:
        r = trial(s, grasps)
    finally:
        cloth.step = step
    d = r.to_dict()
    d["success_v1"] = d["success"]
    d["success"] = bool(all(r.held) and r.off_hanger and r.upright > 0 and r.facing > 0)
    d["failure_v1"] = d["failure"]
    if not d["success"]:
        d["failure"] = (
            "grasp missed"
            if not all(r.held)
            else "still on the hanger"
            if not r.off_hanger
            else "not unfolded"
        )
    else:
        d["failure"] = ""
    speeds = np.linalg.norm(last[-1] - last[0], axis=1) / ((len(last) - 1) / 60.0)
    d["speed_rms"] = float(np.sqrt(np.mean(speeds**2)))
    d["speed_max"] = float(speeds.max())
    d["settled"] = d["speed_rms"] < LEGACY_REST_SPEED
    if reference_coverage:
        d["quality"] = d["coverage"] / reference_coverage if d["success"] else 0.0
        d["well_unfolded"] = bool(d["success"] and d["quality"] >= 0.9)
    return d


def _legacy_reference(s, cache: Path) -> dict:
    """The current reference pairs (loaded from this checkout's file, the legacy package has
    none) run through the legacy trial; cached per scene like ``scene_reference``."""
    import importlib.util

    h, w = s.params.size
    path = cache / f"{s.params.seed}_{h}x{w}.json"
    if path.exists():
        return json.loads(path.read_text())
    src = Path(__file__).resolve().parents[1] / "python/graspsel/sim/reference.py"
    spec = importlib.util.spec_from_file_location("_current_reference", src)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    data = {"legacy": True,
            **mod.best_pair(mod.reference_pairs(s), lambda pair: _legacy_trial(s, pair))}
    cache.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return data


def run_scene(index: int, size: tuple[int, int], cache: Path, legacy: bool = False) -> dict:
    """All trials of one held-out scene."""
    import graspsel
    from graspsel.labels import CLOTH, OUTER_EDGE
    from graspsel.synth.dataset import scene_seed
    from graspsel.synth.scene import generate_scene

    if legacy:

        def trial(s, gr, reference_coverage=None):
            return _legacy_trial(s, gr, reference_coverage)

    else:
        from graspsel.sim import trial as _trial

        def trial(s, gr, reference_coverage=None):
            return _trial(s, gr, reference_coverage=reference_coverage).to_dict()

    seed = scene_seed(EVAL_DATASET_SEED, index)
    t0 = time.process_time()
    s = generate_scene(seed, size=size)
    row = {"index": index, "seed": seed, "scene_seconds": time.process_time() - t0}
    if legacy:
        ref = _legacy_reference(s, cache)
    else:
        from graspsel.sim.reference import scene_reference

        ref = scene_reference(s, cache)
    row["reference_coverage"] = ref["coverage"]
    rng = np.random.default_rng(seed)
    grasps = {}
    for flat in ("paper", "circular"):
        g = graspsel.select(
            s.label, s.depth, camera=s.camera, T_base_camera=s.T_base_camera, flatness=flat
        )
        grasps[f"select_{flat}"] = _as_tuples(g) if len(g) == 2 else None
    grasps["random_outer_edge"] = random_grasps(s, rng, (OUTER_EDGE,))
    grasps["random_outer_edge_with_depth"] = random_grasps(s, rng, (OUTER_EDGE,), need_depth=True)
    grasps["random_cloth"] = random_grasps(s, rng, (CLOTH,))
    trials = {}
    for name, gr in grasps.items():
        if gr is None:
            trials[name] = {"success": False, "failure": "no grasps"}
            continue
        t1 = time.process_time()
        r = trial(s, gr, reference_coverage=ref["coverage"])
        r["seconds"] = time.process_time() - t1
        r["grasps"] = [list(g) for g in gr]
        del r["grasp_points"]
        trials[name] = r
    if ref["best"] is not None:
        best = dict(ref["trials"][ref["best"]])
        best["quality"] = 1.0
        best["well_unfolded"] = True
        trials["best_collar_pair"] = best
    else:
        trials["best_collar_pair"] = {
            "success": False,
            "failure": "no reference pair succeeded" if ref["pairs"] else "no grasps",
        }
    # Both selected grasps moved by 1 px (a random one of the 8 neighbours each).
    if grasps["select_paper"] is not None:
        moves = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]
        h, w = s.label.shape
        moved = []
        for u, v, du, dv in grasps["select_paper"]:
            mu, mv = moves[rng.integers(len(moves))]
            moved.append((min(max(u + mu, 0), w - 1), min(max(v + mv, 0), h - 1), du, dv))
        r = trial(s, moved, reference_coverage=ref["coverage"])
        del r["grasp_points"]
        row["perturbed_select_paper"] = r
    row["trials"] = trials
    return row


def _rate(flags: list[bool]) -> dict:
    k, n = int(sum(flags)), len(flags)
    return {"rate": k / n if n else None, "k": k, "n": n, "ci95": wilson(k, n)}


def _well(t: dict, threshold: float, ref: float | None) -> bool:
    if not t.get("success"):
        return False
    if ref is None:
        return True  # no reference pair succeeded: nothing in this scene did better
    return t["coverage"] >= threshold * ref


def summarise(rows: list[dict]) -> dict:
    out: dict = {"scenes": len(rows), "methods": {}}
    for name in METHODS:
        ts = [r["trials"][name] for r in rows]
        run = [t for t in ts if "coverage" in t]
        scored = [t for t in run if all(t["held"]) and "settled" in t]  # outcome needs rest
        both = [t for t in run if t.get("spread_goal") is not None]  # none in legacy rows
        spread_ok = [
            t["spread"] >= 0.9 * t["spread_goal"]
            for t in both
            if t.get("spread_goal") and t.get("spread") is not None
        ]
        fails: dict[str, int] = {}
        for t in ts:
            if not t["success"]:
                fails[t["failure"]] = fails.get(t["failure"], 0) + 1
        jaws: dict[str, int] = {}
        for t in run:
            for j in t.get("jaw", ()):
                jaws[j] = jaws.get(j, 0) + 1
        m = {
            "success": _rate([t["success"] for t in ts]),
            "well_unfolded": {
                str(th): _rate([_well(t, th, r["reference_coverage"]) for t, r in zip(ts, rows)])
                for th in (0.8, 0.9, 0.95)
            },
            "coverage_median_of_successes": float(
                np.median([t["coverage"] for t in ts if t["success"]])
            )
            if any(t["success"] for t in ts)
            else None,
            "quality_median_of_successes": float(
                np.median([t["quality"] for t in ts if t["success"] and t.get("quality")])
            )
            if any(t["success"] and t.get("quality") for t in ts)
            else None,
            "settled_when_both_hold": _rate([bool(t["settled"]) for t in scored]),
            "speed_rms_median_when_both_hold": float(
                np.median([t["speed_rms"] for t in scored])
            )
            if scored
            else None,
            "speed_rms_percentiles_when_both_hold": {
                str(q): float(np.percentile([t["speed_rms"] for t in scored], q))
                for q in (10, 50, 90, 95, 99)
            }
            if scored
            else None,
            "settle_seconds_median_when_both_hold": float(
                np.median([t["settle_seconds"] for t in scored])
            )
            if scored and all("settle_seconds" in t for t in scored)
            else None,
            "spread_at_least_90pct_of_goal": _rate(spread_ok),
            "failures": fails,
            "jaw_outcomes": jaws,
            "seconds_per_trial_median": float(
                np.median([t["seconds"] for t in run if "seconds" in t])
            )
            if any("seconds" in t for t in run)
            else None,
            "seconds_per_trial_median_both_hold": float(
                np.median([t["seconds"] for t in scored if "seconds" in t])
            )
            if any("seconds" in t for t in scored)
            else None,
            "seconds_per_trial_max": float(max(t["seconds"] for t in run if "seconds" in t))
            if any("seconds" in t for t in run)
            else None,
        }
        if any("success_v1" in t for t in ts):
            # Legacy rows: the old trial's own criterion (50 % of the old coverage) beside it.
            m["success_v1"] = _rate([bool(t.get("success_v1")) for t in ts])
        out["methods"][name] = m
    paired = {}
    base = [r["trials"]["select_paper"] for r in rows]
    for name in METHODS[1:]:
        other = [r["trials"][name] for r in rows]
        paired[f"select_paper vs {name}"] = {
            "success": mcnemar([t["success"] for t in base], [t["success"] for t in other]),
            "well_unfolded_0.9": mcnemar(
                [_well(t, 0.9, r["reference_coverage"]) for t, r in zip(base, rows)],
                [_well(t, 0.9, r["reference_coverage"]) for t, r in zip(other, rows)],
            ),
        }
    out["paired"] = paired
    pert = [
        (r["trials"]["select_paper"], r["perturbed_select_paper"])
        for r in rows
        if "perturbed_select_paper" in r
    ]
    out["one_pixel_flip"] = _rate([a["success"] != b["success"] for a, b in pert])
    # Every trial scored with both grippers holding (all methods, perturbed ones included).
    every = [
        t
        for r in rows
        for t in [*r["trials"].values(), r.get("perturbed_select_paper", {})]
        if t.get("held") and all(t["held"]) and "settled" in t
    ]
    out["all_trials_both_hold"] = {
        "settled": _rate([bool(t["settled"]) for t in every]),
        "speed_rms_percentiles": {
            str(q): float(np.percentile([t["speed_rms"] for t in every], q))
            for q in (10, 50, 90, 95, 99)
        }
        if every
        else None,
    }
    out["scenes_without_reference"] = sum(r["reference_coverage"] is None for r in rows)
    out["scene_seconds_median"] = float(np.median([r["scene_seconds"] for r in rows]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 640))
    ap.add_argument("--out", default="out/sim/eval", help="folder: rows.jsonl, reference/")
    ap.add_argument("--first", type=int, default=0, help="first scene index to run")
    ap.add_argument("--summary-only", action="store_true", help="summarise the rows so far")
    ap.add_argument(
        "--legacy",
        action="store_true",
        help="the pre-issue-10 trial of the graspsel first on PYTHONPATH (see the docstring)",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.jsonl"
    rows = {}
    if rows_path.exists():
        for line in rows_path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[r["index"]] = r
    if not args.summary_only:
        from graspsel.io import dumps

        for i in range(args.first, args.scenes):
            if i in rows:
                continue
            r = run_scene(i, tuple(args.size), out / "reference", legacy=args.legacy)
            rows[i] = r
            with open(rows_path, "a") as f:
                f.write(dumps(r, indent=None) + "\n")
            print(f"scene {i} done", file=sys.stderr, flush=True)
    done = [rows[i] for i in sorted(rows) if i < args.scenes or args.summary_only]
    print(json.dumps(summarise(done), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
