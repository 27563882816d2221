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
    p.add_argument("--out", help="folder for confusion.png and metrics.json")
    p.add_argument("--device", help="torch device (default: CUDA if available)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from graspsel.checkpoint import load_checkpoint
    from graspsel.io import dumps, write_json
    from graspsel.models import create
    from graspsel.segmenter import NormalizedModel
    from graspsel.train.config import defaults, merge, recipe_sections
    from graspsel.train.loop import TensorModel, build_dataset, class_names_of, evaluate

    if not Path(args.data).is_dir():
        raise FileNotFoundError(f"--data: {args.data} is not a folder")
    ckpt = load_checkpoint(args.checkpoint)
    config = defaults()
    if ckpt.get("config"):
        config = merge(config, recipe_sections(ckpt["config"]),
                       f"the config in {args.checkpoint}")
    model = create(ckpt["model"]["name"], **ckpt["model"]["kwargs"])
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise ValueError(f"--checkpoint: the state dict does not fit model "
                         f"{ckpt['model']['name']!r}: {exc}") from None
    num_classes = int(model.num_classes)
    config["model"]["num_classes"] = num_classes
    if args.format:
        config["data"]["format"] = args.format
    if getattr(model, "depth_channels", 1) == 3:
        config["data"]["modality"] = "hha"
    dataset = build_dataset(config, args.data, args.split, train=False)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    net = TensorModel(NormalizedModel(model, ckpt["normalization"])).to(device)
    loader = torch.utils.data.DataLoader(dataset, batch_size=1,
                                         num_workers=config["data"]["workers"])
    on_frame, tally = None, None
    if args.grasps:
        on_frame, tally = _grasp_counter(dataset, config)
    cm = evaluate(net, loader, device, num_classes, pad_multiple=config["eval"]["pad_multiple"],
                  rgb_fill=ckpt["normalization"]["rgb_mean"], on_frame=on_frame)
    names = class_names_of(config, dataset)
    scores = cm.to_dict(names)
    if tally is not None:
        scores["grasps"] = tally.to_dict()
    if args.out:
        out = Path(args.out)
        cm.save_png(out / "confusion.png", names)
        write_json(out / "metrics.json", {**scores, "checkpoint": str(args.checkpoint),
                                          "data": str(args.data), "split": args.split,
                                          "frames": len(dataset),
                                          "confusion_matrix": cm.matrix.tolist()})
    if args.json:
        # Classes absent from both prediction and labels have IoU None, so strict JSON holds.
        sys.stdout.write(dumps(scores) + "\n")
    else:
        def pct(v: float | None) -> str:
            return "  n/a" if v is None else f"{100 * v:6.2f}"

        print(f"{args.checkpoint} on {args.data} ({args.split}, {len(dataset)} frames)")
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


def _grasp_counter(dataset, config):
    """An ``on_frame`` callback for :func:`evaluate` that feeds a GraspTally, and the tally.

    The loader runs in dataset order with batch size 1, so the i-th call is frame i.
    """
    from graspsel.metrics import GraspTally

    if config["data"]["format"] != "folder" or config["data"]["modality"] != "depth":
        raise ValueError("--grasps: needs a folder dataset with depth (grasps need metric depth)")
    if config["data"]["resize"] is not None:
        raise ValueError("--grasps: the checkpoint's config resizes frames (data.resize), so "
                         "the frames' cameras no longer fit them")
    tally = GraspTally()
    counter = iter(range(len(dataset)))

    def on_frame(batch, pred):
        i = next(counter)
        meta = dataset.meta(i)
        depth = batch["depth"][0, 0].cpu().numpy()  # metres, 0 = hole
        tally.update(pred[0].cpu().numpy(), batch["label"][0].cpu().numpy(), depth,
                     dataset.camera(i), T_base_camera=meta.get("T_base_camera"))

    return on_frame, tally
