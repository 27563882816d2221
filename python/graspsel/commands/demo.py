"""`graspsel demo`: the whole job on built-in data, from an RGB-D scene to grasps and a picture."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="segment a built-in synthetic scene, select grasps, write grasps.json and overlay.png",
        description=(
            "Generate a synthetic hanging-garment RGB-D scene (graspsel.synth), segment it with "
            "--checkpoint if given (otherwise use the scene's exact labels and say so), choose "
            "the two grasps and write them as JSON with a picture."
        ),
    )
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument("--checkpoint", help="a trained graspsel checkpoint to segment with")
    p.add_argument("--device", default="cpu", help="torch device for --checkpoint")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from graspsel._core import select_report
    from graspsel.io import write_json
    from graspsel.overlay import write_overlay
    from graspsel.synth import generate_scene

    out = Path(args.out)
    t0 = time.perf_counter()
    scene = generate_scene(args.seed, size=tuple(args.size))
    t_scene = time.perf_counter() - t0
    if args.checkpoint:
        from graspsel.segmenter import Segmenter

        segmenter = Segmenter.from_checkpoint(args.checkpoint, device=args.device)
        t0 = time.perf_counter()
        mask = segmenter.predict(scene.rgb, scene.depth)
        t_seg = time.perf_counter() - t0
        source = f"segmented by {args.checkpoint}"
        accuracy = float((mask == scene.label).mean())
    else:
        mask, t_seg, accuracy = scene.label, 0.0, 1.0
        source = "exact synthetic labels (no --checkpoint given)"
    t0 = time.perf_counter()
    report = select_report(mask, scene.depth, camera=scene.camera,
                           T_base_camera=scene.T_base_camera)
    t_select = time.perf_counter() - t0
    result = {
        "scene": {"generator": "graspsel.synth.generate_scene", "seed": args.seed,
                  "size": list(args.size)},
        "segmentation": source,
        "pixel_accuracy_vs_labels": accuracy,
        "camera": scene.camera.to_dict(),
        "T_base_camera": np.asarray(scene.T_base_camera).tolist(),
        "seconds": {"scene": round(t_scene, 3), "segment": round(t_seg, 3),
                    "select": round(t_select, 5)},
        **report.to_dict(),
    }
    write_json(out / "grasps.json", result)
    write_overlay(out / "overlay.png", mask, report.grasps, background=scene.rgb)
    for g in report.grasps:
        print(g, file=sys.stderr)
    print(f"graspsel demo: {len(report.grasps)} grasp(s) ({source}); wrote "
          f"{out / 'grasps.json'} and {out / 'overlay.png'}", file=sys.stderr)
    return 0
