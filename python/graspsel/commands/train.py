"""`graspsel train`: train a segmentation model from a YAML recipe on a dataset folder."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train BiFCNet (or a variant) from a recipe; writes RUN/last.pt, best.pt, metrics",
        description=(
            "Train a segmentation model as a YAML recipe says (training/configs/), on a dataset "
            "folder (docs/training.md), into a run folder: config.yaml, metrics.csv, curves.png, "
            "confusion.png, grids/, last.pt and best.pt. Under `torchrun --nproc-per-node K` "
            "the same command trains with DistributedDataParallel."
        ),
    )
    p.add_argument("--config", help="YAML recipe; optional with --resume, which starts from "
                   "the checkpoint's config (a --config given too is laid over it)")
    p.add_argument("--data", required=True, help="dataset folder (rgb/, depth/, label/, meta/, "
                   "train.txt, test.txt)")
    p.add_argument("--val-data", help="dataset folder of the validation split (default --data)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--epochs", type=int, help="same as train.epochs=N")
    p.add_argument("--augment", choices=["none", "standard", "adversarial"],
                   help="same as augment.mode=MODE (the rows of the paper's Table III)")
    p.add_argument("--resume", help="continue from a RUN/last.pt")
    p.add_argument("--init", help="start from a checkpoint's model, weights and normalisation "
                   "(fine-tuning, e.g. the shipped model), with a fresh optimiser and schedule")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="config overrides, e.g. train.lr=0.02 augment.mode=adversarial")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from graspsel.train.config import load_config

    overrides = list(args.overrides)
    if args.epochs is not None:
        if args.epochs < 1:
            raise ValueError(f"--epochs: must be at least 1, got {args.epochs}")
        overrides.append(f"train.epochs={args.epochs}")
    if args.augment is not None:
        overrides.append(f"augment.mode={args.augment}")
    if not Path(args.data).is_dir():
        raise FileNotFoundError(f"--data: {args.data} is not a folder")
    out = Path(args.out)
    base = None
    if args.resume is not None:
        from graspsel.checkpoint import load_checkpoint

        ckpt = load_checkpoint(args.resume)
        if ckpt.get("config") is None:
            raise ValueError(f"--resume: {args.resume} holds no training config")
        base = dict(ckpt["config"])
        # A resumed run goes on to the end unless told again where to stop.
        base["train"] = {**base["train"], "stop_after_epochs": None}
    elif args.config is None:
        raise ValueError("--config: a recipe is required (or --resume RUN/last.pt)")
    elif (out / "last.pt").exists():
        raise ValueError(f"--out: {out} already holds a run (last.pt); pass --resume "
                         f"{out / 'last.pt'} to continue it or choose another folder")
    config = load_config(args.config, overrides, base=base)
    from graspsel.train.loop import main

    if args.init is not None and args.resume is not None:
        raise ValueError("--init: give --resume (continue a run) or --init (start from a "
                         "checkpoint's weights), not both")
    main(config, args.data, out, resume=args.resume, val_data=args.val_data, init=args.init)
    return 0
