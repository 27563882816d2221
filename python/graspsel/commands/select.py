"""`graspsel select`: grasps from a label mask and a depth image on disk."""

from __future__ import annotations

import argparse
import json
import sys

from graspsel._core import select_report


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "select",
        help="choose two grasps from a label mask and a depth image",
        description="Choose one grasp per collar side (SPEC §2-3) and write them as JSON.",
    )
    p.add_argument("--mask", required=True, help="label image (PNG or .npy), SPEC classes")
    p.add_argument("--depth", required=True, help="depth image aligned with the mask")
    p.add_argument("--camera", help="camera JSON: fx, fy, cx, cy (or K), optional "
                   "T_base_camera and depth_scale; without it no 3-D poses are computed")
    p.add_argument("--depth-scale", type=float,
                   help="metres per depth unit (default 0.001 for integer depth, 1 for float)")
    p.add_argument("--radius", type=int, default=3, help="flatness window half-width")
    p.add_argument("--min-neighbours", type=int, help="default 2*radius")
    p.add_argument("--flatness", choices=["paper", "circular"], default="paper")
    p.add_argument("--outer-label", type=int, default=1)
    p.add_argument("--inner-label", type=int, default=2)
    p.add_argument("--out", help="write the grasps here (default: standard output)")
    p.add_argument("--overlay", help="write a picture of the mask with the grasps drawn")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from graspsel.io import read_array, read_camera, write_json

    mask = read_array(args.mask, "mask")
    depth = read_array(args.depth, "depth")
    camera = transform = None
    scale = args.depth_scale
    if args.camera:
        camera, transform, file_scale = read_camera(args.camera)
        scale = scale if scale is not None else file_scale
    report = select_report(
        mask, depth, camera=camera, T_base_camera=transform, depth_scale=scale,
        outer_label=args.outer_label, inner_label=args.inner_label, radius=args.radius,
        min_neighbours=args.min_neighbours, flatness=args.flatness,
    )
    result = report.to_dict()
    if args.out:
        write_json(args.out, result)
    else:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    if args.overlay:
        from graspsel.overlay import write_overlay

        write_overlay(args.overlay, mask, report.grasps)
    n = len(report.grasps)
    print(f"graspsel select: {n} grasp(s)" + (f", written to {args.out}" if args.out else ""),
          file=sys.stderr)
    return 0
