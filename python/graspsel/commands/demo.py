"""`graspsel demo`: the whole job on built-in data, from a scene to grasp poses and a picture."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the pipeline on a built-in scene and write grasps.json and overlay.png",
    )
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from graspsel._core import select_report
    from graspsel.examples import collar_example
    from graspsel.io import write_json
    from graspsel.overlay import write_overlay

    out = Path(args.out)
    scene = collar_example(seed=args.seed)
    report = select_report(scene.mask, scene.depth, camera=scene.camera,
                           T_base_camera=scene.T_base_camera)
    result = {
        "scene": "graspsel.examples.collar_example",
        "seed": args.seed,
        "camera": scene.camera.to_dict(),
        "T_base_camera": np.asarray(scene.T_base_camera).tolist(),
        **report.to_dict(),
    }
    write_json(out / "grasps.json", result)
    write_overlay(out / "overlay.png", scene.mask, report.grasps)
    for g in report.grasps:
        print(g, file=sys.stderr)
    print(f"graspsel demo: wrote {out / 'grasps.json'} and {out / 'overlay.png'}", file=sys.stderr)
    return 0
