"""`graspsel labelme`: LabelMe JSON annotations to a graspsel folder dataset."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "labelme",
        help="convert LabelMe polygon annotations into a training dataset folder",
        description="Rasterise the polygon, rectangle and circle shapes of every LabelMe JSON "
        "under --in (in file order: later shapes cover earlier ones) into label/NAME.png, copy "
        "or link the images (and depth) into rgb/ (depth/), write meta/NAME.json with the "
        "camera and depth scale, and train.txt/test.txt. A file that cannot be converted gets "
        "one error line and the rest still converts (exit status 2 if any failed). See "
        "docs/data.md.",
    )
    p.add_argument("--in", dest="in_dir", required=True, metavar="DIR",
                   help="folder searched recursively for LabelMe *.json; imagePath must lie "
                   "inside it")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset folder to write")
    p.add_argument("--labels", default="outer_edge=1,inner_edge=2,cloth=3",
                   help="LabelMe label to class value, NAME=VALUE[,...] (default "
                   "outer_edge=1,inner_edge=2,cloth=3; 255 = ignore)")
    p.add_argument("--camera", required=True, metavar="JSON",
                   help="camera file: fx, fy, cx, cy (or a 3x3 K), optional width, height, "
                   "T_base_camera, depth_scale")
    p.add_argument("--depth-dir", metavar="DIR",
                   help="depth images, DIR/<annotation path without .json>.png (16-bit) or "
                   ".npy (integer); without it no depth/ is written")
    p.add_argument("--depth-scale", type=float,
                   help="metres per depth unit (0.001 for millimetres); required here or as "
                   "depth_scale in --camera: it is never guessed")
    p.add_argument("--link", action="store_true",
                   help="hard-link images and depth (symlink across file systems) instead of "
                   "copying; images that need re-encoding are still written")
    p.add_argument("--hha", action="store_true",
                   help="also write hha/NAME.png, the HHA encoding of the depth with the camera "
                   "(about 0.4 s per 480x640 frame), for training on HHA")
    p.add_argument("--test-fraction", type=float, default=0.0,
                   help="fraction of frames for test.txt, drawn with --seed (default 0: all "
                   "frames in train.txt, test.txt empty)")
    p.add_argument("--seed", type=int, default=0, help="seed of the train/test split")
    p.add_argument("--unlabelled", type=int, default=0,
                   help="class value of pixels no shape covers (default 0 background; 255 "
                   "makes them ignored in training)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from graspsel.data.labelme import convert, read_camera_file

    camera, transform, file_scale = read_camera_file(args.camera)
    scale = args.depth_scale if args.depth_scale is not None else file_scale
    if scale is None:
        raise ValueError("--depth-scale: required (metres per depth unit, e.g. 0.001 for "
                         "millimetres), or depth_scale in the --camera file; graspsel never "
                         "guesses depth units")
    report = convert(
        args.in_dir, args.out, args.labels, camera=camera, depth_scale=scale,
        depth_dir=args.depth_dir, T_base_camera=transform, link=args.link,
        test_fraction=args.test_fraction, seed=args.seed, unlabelled=args.unlabelled,
        skip=[args.camera], hha=args.hha,
    )
    for file, problem in report.errors:
        print(f"graspsel labelme: error: {file}: {problem}", file=sys.stderr)
    total = len(report.converted) + len(report.errors)
    links = ", ".join(f"{n} {k} link(s)" for k, n in sorted(report.links.items()))
    print(f"graspsel labelme: converted {len(report.converted)} of {total} annotation file(s) "
          f"into {args.out} ({len(report.train)} train, {len(report.test)} test"
          f"{', ' + links if links else ''}); {len(report.errors)} failed",
          file=sys.stderr)
    return 2 if report.errors else 0
