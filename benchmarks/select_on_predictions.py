"""Selection on the shipped model's masks: where the rule's grasps land against the true outer
edge, with and without the margin option, beside a random predicted outer-edge pixel, and
(with --trials) the simulated trial's success for each; prints JSON.

    OMP_NUM_THREADS=1 python benchmarks/select_on_predictions.py --scenes 30 \\
        --cache /tmp/select-work --trials

Scenes are ``generate_scene(seed, size=(480, 640))`` for seeds 90000 + i (held out: no
training set uses them). ``--cache DIR`` keeps each scene's predicted mask as
``wide480_<seed>.npz`` so reruns skip the model (it is keyed by the checkpoint's SHA-256).
``--metric`` instead compares the same garments seen by the d435 preset at 480x640 and
1280x720, on the labels (and with ``--predict``, on the model's masks): the distance on the
cloth between the grasps of the pixel rule and of the sizes in centimetres (docs/select.md).
``--metric --on-view`` adds selection on the metric view (``graspsel.inference.metric``): mask
and depth pushed into the view by nearest neighbour at each ``--view-scales`` px/cm, the rule
(or ``margin_cm=0.6``) run there with the view's own camera, the chosen pixels mapped back to
the frame and deprojected with the frame's depth; and a control, the 1280x720 frame's view
against the same view shifted by half a view pixel. Both modes also run the direction field
and Gaussian window of docs/select.md, "Direction field" (``FIELD``, and in ``--metric`` its
parts alone); ``--first-scene N`` starts at the N-th scene (held-out checks of a choice made
on the first ones).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FIRST_SEED = 90_000
# The variants on the model's masks. "margin" is the fix (docs/select.md, "Selection on
# predicted masks"); the pixel value is the one chosen on these scenes, the centimetre value
# the same length at their median 4.8 px/cm.
# The direction field, Gaussian window and circular F (docs/select.md, "Direction field"),
# with the margin; "window" is the same with the paper's directions.
FIELD = {"direction": "normal", "window": "gaussian", "flatness": "circular", "radius_cm": 4.0,
         "normal_sigma_cm": 0.2, "margin_cm": 0.6}
VARIANTS = {
    "rule": {},
    "margin_px": {"margin": 3},
    "margin_cm": {"margin_cm": 0.6},
    "metric": {"radius_cm": 0.6, "margin_cm": 0.6},
    "field": FIELD,
    "window": FIELD | {"direction": "paper"},
}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def predicted(scene, seed: int, cache: Path | None, segmenter_factory) -> np.ndarray:
    """The shipped model's mask of ``scene``, from ``cache`` when it holds one of this model."""
    from graspsel.segmenter import default_weights_path

    sha = _sha256(default_weights_path())
    h, _w = scene.label.shape
    path = cache / f"wide{h}_{seed}.npz" if cache else None
    if path and path.exists():
        z = np.load(path)
        if str(z.get("sha", "")) in ("", sha):  # files of the scratch run carry no hash
            return z["pred"]
    mask = segmenter_factory().predict(scene.rgb, scene.depth, camera=scene.camera)
    if path:
        cache.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, pred=mask, sha=sha)
    return mask


def _edge_distance(label: np.ndarray) -> np.ndarray:
    import cv2

    from graspsel.labels import OUTER_EDGE

    return cv2.distanceTransform((label != OUTER_EDGE).astype(np.uint8), cv2.DIST_L2,
                                 cv2.DIST_MASK_PRECISE)


def _tuples(grasps):
    return [(float(g.pixel[0]), float(g.pixel[1]), *map(float, g.direction)) for g in grasps]


def _places(dist: np.ndarray, grasps) -> list[float]:
    return [float(dist[round(g[1]), round(g[0])]) for g in grasps]


def _summary(distances: list[float], n_sides: int) -> dict:
    d = np.asarray(distances)
    def share(m):
        return (float(m.mean()) if len(d) else None)
    return {"grasps": len(d), "of_sides": n_sides, "on_edge": share(d == 0),
            "within_2px": share(d <= 2.5), "over_5px": share(d > 5)}


def run_predictions(args) -> dict:
    import graspsel
    from benchmarks.baselines.random_grasps import random_grasps
    from graspsel.synth.scene import generate_scene

    seg = []

    def factory():
        if not seg:
            seg.append(graspsel.Segmenter.default(threads=1))
        return seg[0]

    methods = ["labels", *(f"pred_{k}" for k in VARIANTS), "pred_random"]
    dist_of = {m: [] for m in methods}
    success = {m: [] for m in methods}
    scenes = []
    for i in range(args.first_scene, args.first_scene + args.scenes):
        seed = FIRST_SEED + i
        s = generate_scene(seed, size=(480, 640))
        pred = predicted(s, seed, args.cache, factory)
        dist = _edge_distance(s.label)
        kw = {"camera": s.camera, "T_base_camera": s.T_base_camera}
        grasps = {"labels": _tuples(graspsel.select(s.label, s.depth, **kw))}
        for name, opts in VARIANTS.items():
            grasps[f"pred_{name}"] = _tuples(graspsel.select(pred, s.depth, **kw, **opts))
        pseudo = type("Predicted", (), {"label": pred, "depth": s.depth})
        grasps["pred_random"] = random_grasps(pseudo, np.random.default_rng([seed, 1]), (1,)) or []
        row = {"seed": seed}
        for m, g in grasps.items():
            dist_of[m].extend(_places(dist, g))
            row[m] = {"distances": _places(dist, g)}
        if args.trials:
            from graspsel.sim import trial

            for m, g in grasps.items():
                ok = len(g) == 2 and bool(trial(s, g).success)
                success[m].append(ok)
                row[m]["success"] = ok
        scenes.append(row)
        print(f"seed {seed} done", file=sys.stderr, flush=True)
    out = {"scenes": args.scenes, "first_seed": FIRST_SEED + args.first_scene, "size": [480, 640],
           "variants": VARIANTS, "places": {m: _summary(dist_of[m], 2 * args.scenes)
                                            for m in methods}}
    if args.trials:
        from benchmarks.trial_eval import mcnemar, wilson

        out["success"] = {m: {"k": int(sum(v)), "n": len(v), "ci95": wilson(int(sum(v)), len(v))}
                          for m, v in success.items()}
        out["paired_vs_pred_rule"] = {m: mcnemar(success["pred_rule"], success[m])
                                      for m in methods if m != "pred_rule"}
        out["paired_vs_pred_random"] = {m: mcnemar(success["pred_random"], success[m])
                                        for m in methods if m != "pred_random"}
    out["per_scene"] = scenes
    return out


def view_grasps(mask: np.ndarray, depth_m: np.ndarray, camera, T_base_camera, window,
                **options) -> dict:
    """Select on the metric view ``window`` of a frame; each side's grasp mapped back to the
    frame pixel under the view pixel's centre and rebuilt there with the frame's depth."""
    import graspsel
    from graspsel.inference import metric

    w = window
    vmask = metric.to_view(mask[None, None], w, nearest=True, fill=0)[0, 0]
    vdepth = metric.to_view(depth_m[None, None], w, nearest=True, fill=0.0)[0, 0]
    # The view is a pinhole camera too (data/transforms.py MetricView): its centre-to-centre
    # map is exact, so its rays are the frame's at the mapped positions.
    vcam = graspsel.Camera(camera.fx * w.sx, camera.fy * w.sy,
                           (camera.cx + 0.5 - w.x0) * w.sx - 0.5,
                           (camera.cy + 0.5 - w.y0) * w.sy - 0.5)
    out = {}
    for g in graspsel.select(vmask, vdepth, camera=vcam, T_base_camera=T_base_camera, **options):
        u, v = g.pixel
        x = round(w.x0 + (u + 0.5) / w.sx - 0.5)
        y = round(w.y0 + (v + 0.5) / w.sy - 0.5)
        # Rounding can land a border pixel on a hole the view's nearest sample missed.
        fg = graspsel.grasp_at(depth_m, x, y, (g.direction[0] / w.sx, g.direction[1] / w.sy),
                               camera=camera, T_base_camera=T_base_camera, side=g.side,
                               search_radius=3)
        if fg is not None:
            out[g.side] = np.asarray(fg.point_base)
    return out


def _gap(a: dict, b: dict) -> list[float]:
    # Matched by side; a side one of the two frames lacks counts as no match.
    return [float(np.linalg.norm(a[k] - b[k])) if k in a and k in b else float("inf")
            for k in ("left", "right")]


def run_metric(args) -> dict:
    """The same garments by d435 at 480x640 and 1280x720: grasp points compared on the cloth."""
    import graspsel
    from graspsel.inference import metric
    from graspsel.synth.scene import generate_scene

    seg = graspsel.Segmenter.default(threads=1) if args.predict else None
    options = {"pixels": {}, "metric": {"radius_cm": 0.6},
               "metric_margin": {"radius_cm": 0.6, "margin_cm": 0.6},
               # The direction field's parts alone, then together (FIELD).
               "normal_only": {"direction": "normal", "normal_sigma_cm": 0.2, "margin_cm": 0.6},
               "window": VARIANTS["window"],
               "field_paper_F": FIELD | {"flatness": "paper"},
               "field": FIELD}
    # On the view: the paper's rule, and the margin Pipeline uses on frames.
    view_options = {"rule": {}, "margin": {"margin_cm": 0.6}}
    if args.on_view:
        options["margin"] = {"margin_cm": 0.6}
    views = [f"view{p:g}_{k}" for p in args.view_scales for k in view_options] if args.on_view \
        else []
    gaps = {f"{src}_{k}": [] for src in (("labels", "pred") if seg else ("labels",))
            for k in [*options, *views]}
    if args.on_view:
        gaps.update({f"shift{args.view_scales[0]:g}_{k}": [] for k in view_options})
    rows = []
    for i in range(args.first_scene, args.first_scene + args.scenes):
        seed = FIRST_SEED + 500 + i
        small = generate_scene(seed, sensor="d435", size=(480, 640))
        large = generate_scene(seed, sensor="d435", size=(720, 1280), state=small.state)
        row = {"seed": seed}
        masks = {"labels": (small.label, large.label)}
        if seg:
            masks["pred"] = tuple(seg.predict(s.rgb, s.depth, camera=s.camera)
                                  for s in (small, large))
        # The two presets share the pose up to the mode's nominal fy (1e-5 to 1e-4 here).
        row["pose_diff"] = float(np.abs(small.T_base_camera - large.T_base_camera).max())
        metres = [s.depth.astype(np.float32) * np.float32(0.001) for s in (small, large)]
        windows = {p: [metric.view_window(d, s.camera, p) for s, d in zip((small, large), metres)]
                   for p in (args.view_scales if args.on_view else ())}
        for src, (ms, ml) in masks.items():
            for name, opts in options.items():
                got = []
                for s, m in ((small, ms), (large, ml)):
                    g = graspsel.select(m, s.depth, camera=s.camera,
                                        T_base_camera=s.T_base_camera, **opts)
                    got.append({x.side: np.asarray(x.point_base) for x in g})
                d = _gap(*got)
                gaps[f"{src}_{name}"].extend(d)
                row[f"{src}_{name}"] = d
            for p, ws in windows.items():
                for name, opts in view_options.items():
                    got = [view_grasps(m, d, s.camera, s.T_base_camera, w, **opts)
                           for s, m, d, w in zip((small, large), (ms, ml), metres, ws)]
                    d = _gap(*got)
                    gaps[f"{src}_view{p:g}_{name}"].extend(d)
                    row[f"{src}_view{p:g}_{name}"] = d
            if src == "labels" and windows:
                # The control: how far half a view pixel of grid shift moves the grasp.
                p = args.view_scales[0]
                w = windows[p][1]
                moved = dataclasses.replace(w, x0=w.x0 + 0.5 / w.sx, y0=w.y0 + 0.5 / w.sy)
                for name, opts in view_options.items():
                    got = [view_grasps(ml, metres[1], large.camera, large.T_base_camera, x,
                                       **opts) for x in (w, moved)]
                    d = _gap(*got)
                    gaps[f"shift{p:g}_{name}"].extend(d)
                    row[f"shift{p:g}_{name}"] = d
        rows.append(row)
        print(f"seed {seed} done", file=sys.stderr, flush=True)

    def stats(d):
        d = np.asarray(d)
        fin = d[np.isfinite(d)]
        return {"grasps": len(d), "matched": len(fin),
                "median_mm": float(np.median(fin) * 1000) if len(fin) else None,
                "within_5mm": float((d <= 0.005).mean()), "within_10mm": float((d <= 0.01).mean())}

    return {"scenes": args.scenes, "first_seed": FIRST_SEED + 500 + args.first_scene,
            "sensor": "d435",
            "sizes": [[480, 640], [720, 1280]], "options": options,
            "view_scales": args.view_scales if args.on_view else [],
            "view_options": view_options if args.on_view else {},
            "gaps": {k: stats(v) for k, v in gaps.items()}, "per_scene": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=30)
    ap.add_argument("--first-scene", type=int, default=0,
                    help="start at this scene (seed 90000 + N, with --metric 90500 + N)")
    ap.add_argument("--cache", type=Path, default=None, help="folder of cached predicted masks")
    ap.add_argument("--trials", action="store_true", help="also run the simulated trial")
    ap.add_argument("--metric", action="store_true",
                    help="compare d435 480x640 against 1280x720 instead (part 2)")
    ap.add_argument("--predict", action="store_true", help="with --metric: the model's masks too")
    ap.add_argument("--on-view", action="store_true",
                    help="with --metric: also select on the metric view (docs/select.md)")
    ap.add_argument("--view-scales", type=float, nargs="+", default=[7.0],
                    help="with --on-view: the views' px/cm (the first also for the control)")
    args = ap.parse_args(argv)
    if args.on_view and not args.metric:
        ap.error("--on-view: needs --metric")
    if any(not 0 < p <= 100 for p in args.view_scales):
        ap.error(f"--view-scales: each must be in (0, 100], got {args.view_scales}")
    t0 = time.time()
    out = run_metric(args) if args.metric else run_predictions(args)
    out["seconds"] = time.time() - t0
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
