"""How often the fold-down collar's outer edge is in view, and how often `graspsel.select` on
the exact labels finds two grasps, over held-out synthetic scenes. Prints JSON."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# A scene's outer edge counts as "in view" when at least this share of the front half of the
# outer band (the half a robot facing the garment can reach; the back half lies behind the back
# panel by construction), rendered alone, is visible in the full picture, with visible
# outer-edge pixels on both sides of the collar's centre (a grasp per side needs that). 0.3 is
# the issue's own "less than 30 %".
MIN_VISIBLE = 0.3


def measure(seed: int, size: tuple[int, int], drape_steps: int) -> dict:
    """Collar visibility figures of one scene."""
    import graspsel
    from graspsel.labels import INNER_EDGE, OUTER_EDGE
    from graspsel.synth import render
    from graspsel.synth.garment import COLLAR, FRONT
    from graspsel.synth.scene import generate_scene

    t0 = time.process_time()
    s = generate_scene(seed, size=size, drape_steps=drape_steps)
    seconds = time.process_time() - t0
    g, x = s.state.garment, s.state.x
    R, t = s.T_base_camera[:3, :3], s.T_base_camera[:3, 3]
    cam = (x - t) @ R
    full = render.rasterize(cam, g.triangles, s.intrinsics, size)
    outer = np.nonzero(g.tri_label == OUTER_EDGE)[0]
    # Front half of the collar: its vertices lie in front of the panels at rest.
    front_side = g.rest[g.triangles[outer], 2].max(axis=1) > 0
    alone = render.rasterize(cam, g.triangles[outer], s.intrinsics, size)
    band = alone.face >= 0
    face = full.face
    visible = band & (face >= 0) & (g.tri_label[np.maximum(face, 0)] == OUTER_EDGE)
    fband = band & front_side[np.maximum(alone.face, 0)]
    behind_front = fband & (face >= 0) & (g.tri_part[np.maximum(face, 0)] == FRONT)
    lab = s.label
    collar = np.argwhere((lab == OUTER_EDGE) | (lab == INNER_EDGE))
    sides = False
    if len(collar):
        cu = collar[:, 1].mean()
        ou = np.nonzero(lab == OUTER_EDGE)[1]
        sides = bool((ou < cu).any() and (ou >= cu).any())
    grasps = graspsel.select(lab, s.depth, camera=s.camera, T_base_camera=s.T_base_camera)
    grasps_clean = graspsel.select(
        lab, np.round(s.depth_clean * 1000).astype(np.uint16), camera=s.camera
    )
    vis = float(visible.sum() / max(band.sum(), 1))
    fvis = float((visible & fband).sum() / max(fband.sum(), 1))
    return {
        "seed": seed,
        "seconds": seconds,
        "outer_pixels": int((lab == OUTER_EDGE).sum()),
        "band_pixels": int(band.sum()),
        "visible_fraction": vis,
        "front_visible_fraction": fvis,
        "front_behind_panel": float(behind_front.sum() / max(fband.sum(), 1)),
        "both_sides": sides,
        "in_view": bool(fvis >= MIN_VISIBLE and sides),
        "grasps": len(grasps),
        "grasps_clean_depth": len(grasps_clean),
        "collar_mean_height_above_front": float(
            x[g.vertex_part == COLLAR, 2].mean()
            - x[np.unique(g.triangles[g.tri_part == FRONT]), 2].max()
        ),
    }


def main(argv=None) -> int:
    from graspsel.synth.dataset import scene_seed

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenes", type=int, default=60)
    ap.add_argument("--dataset-seed", type=int, default=0, help="seeds of its test split")
    ap.add_argument("--first", type=int, default=150, help="first scene index (150 = test)")
    ap.add_argument("--size", type=int, nargs=2, default=(480, 640))
    ap.add_argument("--drape-steps", type=int, default=90)
    ap.add_argument("--out", help="JSONL of per-scene rows (kept and resumed)")
    args = ap.parse_args(argv)
    rows = {}
    if args.out and Path(args.out).exists():
        for line in Path(args.out).read_text().splitlines():
            r = json.loads(line)
            rows[r["seed"]] = r
    for i in range(args.scenes):
        seed = scene_seed(args.dataset_seed, args.first + i)
        if seed in rows:
            continue
        r = measure(seed, tuple(args.size), args.drape_steps)
        rows[seed] = r
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(r) + "\n")
        print(json.dumps(r), file=sys.stderr, flush=True)
    rs = list(rows.values())
    out = {
        "scenes": len(rs),
        "in_view_rate": float(np.mean([r["in_view"] for r in rs])),
        "two_grasps_rate": float(np.mean([r["grasps"] == 2 for r in rs])),
        "two_grasps_clean_depth_rate": float(np.mean([r["grasps_clean_depth"] == 2 for r in rs])),
        "visible_fraction_median": float(np.median([r["visible_fraction"] for r in rs])),
        "front_visible_fraction_median": float(
            np.median([r["front_visible_fraction"] for r in rs])
        ),
        "front_visible_under_30pct": int(sum(r["front_visible_fraction"] < 0.3 for r in rs)),
        "visible_under_30pct": int(sum(r["visible_fraction"] < 0.3 for r in rs)),
        "front_half_behind_panel": int(sum(r["front_behind_panel"] > 0.5 for r in rs)),
        "no_two_grasps_seeds": [r["seed"] for r in rs if r["grasps"] != 2],
        "seconds_per_scene_median": float(np.median([r["seconds"] for r in rs])),
    }
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
