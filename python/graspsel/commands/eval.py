"""`graspsel eval`: per-class IoU, mIoU and pixel accuracy of a checkpoint on a dataset split."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="score a checkpoint on a dataset split: per-class IoU, mIoU, pixel accuracy",
        description=(
            "Segment every frame of a split at its full size with a trained checkpoint and "
            "score it from one confusion matrix (the one training uses)."
        ),
    )
    p.add_argument("--checkpoint", required=True, help="a graspsel checkpoint (RUN/best.pt)")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--split", default="test", help="split list to score (default test)")
    p.add_argument("--format", choices=["folder", "nyudv2"],
                   help="dataset format (default: the checkpoint's config, else folder)")
    p.add_argument("--json", action="store_true",
                   help='print {"miou", "pixel_accuracy", "iou": {class: value}} as JSON')
    p.add_argument("--grasps", action="store_true",
                   help="also run graspsel.select on every predicted mask and on the labels: "
                   "frames with two grasps, and grasps within 3 px of a labelled outer edge "
                   "(folder datasets with depth)")
    p.add_argument("--flip", action="store_true",
                   help="average each frame's class probabilities with its mirror image's "
                   "(test-time flip averaging, as Segmenter(flip=True); twice the time)")
    p.add_argument("--scales", type=float, nargs="+", default=[1.0], metavar="S",
                   help="average the class probabilities over the frame resized by each factor "
                   "(test-time multi-scale averaging, as Segmenter(scales=...); default 1.0; a "
                   "pass at scale s costs about s^2 of one at full size)")
    p.add_argument("--at", choices=["frame", "view"], default="frame",
                   help="for a checkpoint trained on metric views (data.view): score at the "
                   "frame's own pixels, each frame through Segmenter.predict with its camera "
                   "(frame, the default: what a user gets), or on the metric views themselves "
                   "(view: what training validates on); a frame-mode checkpoint has frame only")
    p.add_argument("--out", help="folder for confusion.png and metrics.json")
    p.add_argument("--device", help="torch device (default: CUDA if available)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from graspsel.io import dumps, write_json
    from graspsel.runs import claim, dataset_maker
    from graspsel.train.loop import evaluate_checkpoint

    options = {"checkpoint": str(args.checkpoint), "data": str(args.data), "split": args.split,
               "at": args.at}
    if args.out:
        # Before the (long) evaluation: a dataset or a run folder is not eval's to write in.
        claim(args.out, "eval", options, legacy=dataset_maker, write=False,
              entries=("last.pt", "best.pt", "config.yaml", "rgb", "meta", "label"))
    scores, cm, names, frames = evaluate_checkpoint(
        args.checkpoint, args.data, args.split, data_format=args.format, device=args.device,
        grasps=args.grasps, flip=args.flip, scales=args.scales, at=args.at)
    # Which pixels the numbers count (frame or metric view), in every output.
    scores["at"] = args.at
    tally = scores.get("grasps")
    missed = scores.get("no_garment")
    if missed and missed["frames"]:
        shown = ", ".join(missed["names"][:5]) + (", ..." if missed["frames"] > 5 else "")
        print(f"graspsel eval: {missed['frames']} of {frames} frames show no garment in their "
              f"depth (the metric view found none: {shown}); they are scored as all "
              "background", file=sys.stderr)
    if args.out:
        out = Path(args.out)
        # The marker first: from then on a symlink planted in the folder is replaced, not
        # written through.
        claim(out, "eval", options, legacy=dataset_maker,
              entries=("last.pt", "best.pt", "config.yaml", "rgb", "meta", "label"))
        cm.save_png(out / "confusion.png", names)
        write_json(out / "metrics.json", {**scores, "checkpoint": str(args.checkpoint),
                                          "data": str(args.data), "split": args.split,
                                          "frames": frames, "flip": args.flip,
                                          "scales": args.scales,
                                          "confusion_matrix": cm.matrix.tolist()})
    if args.json:
        # Classes absent from both prediction and labels have IoU None, so strict JSON holds.
        sys.stdout.write(dumps(scores) + "\n")
    else:
        def pct(v: float | None) -> str:
            return "  n/a" if v is None else f"{100 * v:6.2f}"

        print(f"{args.checkpoint} on {args.data} ({args.split}, {frames} frames, at "
              f"{args.at})")
        for name, v in scores["iou"].items():
            print(f"  IoU {name:<14} {pct(v)} %")
        print(f"  mIoU {'':<13} {pct(scores['miou'])} %")
        print(f"  PA   {'':<13} {pct(scores['pixel_accuracy'])} %")
        if tally is not None:
            g = scores["grasps"]
            print(f"  two grasps on {g['two_grasps']} of {g['frames']} predicted masks "
                  f"({g['two_grasps_on_labels']} on the labels); {g['near_true_outer_edge']} of "
                  f"{g['grasps']} grasps within {g['radius_px']} px of a labelled outer edge")
    return 0

