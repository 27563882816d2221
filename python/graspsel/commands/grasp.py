"""`graspsel grasp`: two grasp poses from RGB-D frames on disk or in a ROS bag."""

from __future__ import annotations

import argparse
import os
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from graspsel.commands import _backend, _gate


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "grasp",
        help="segment RGB-D frames (image files or a ROS bag) and choose the two grasps",
        description=(
            "Segment an RGB-D frame with the shipped model (or --checkpoint) and choose one "
            "grasp per collar side. Either one frame (--rgb, --depth, --camera) or every frame "
            "of a ROS 1 / ROS 2 bag (--bag, --rgb-topic, --depth-topic; one JSON line a frame)."
        ),
    )
    p.add_argument("--rgb", help="colour image (PNG/JPEG), registered with the depth")
    p.add_argument("--depth", help="depth image: 16-bit PNG in sensor units, or .npy (integer "
                   "units or float metres)")
    p.add_argument("--camera", help="camera JSON (fx, fy, cx, cy or K; optional T_base_camera, "
                   "depth_scale); with --bag it replaces --camera-info-topic")
    p.add_argument("--bag", help="a ROS 1 .bag, or a ROS 2 bag folder, .mcap or .db3")
    p.add_argument("--rgb-topic", help="with --bag: sensor_msgs/Image colour topic")
    p.add_argument("--depth-topic", help="with --bag: sensor_msgs/Image depth topic "
                   "(16UC1 mm or 32FC1 m), registered to the colour camera")
    p.add_argument("--camera-info-topic", help="with --bag: the colour camera's CameraInfo")
    p.add_argument("--max-dt", type=float, help="with --bag: largest time between a colour "
                   "and its depth image, seconds (default 0.015)")
    p.add_argument("--out-bag", help="with --bag: write the grasps as geometry_msgs/PoseStamped "
                   "(a .bag path: ROS 1; otherwise a ROS 2 bag folder)")
    p.add_argument("--out-bag-storage", choices=["mcap", "sqlite3"], default="mcap",
                   help="ROS 2 storage of --out-bag")
    p.add_argument("--base-frame", default="base", help="frame_id of the poses in --out-bag")
    p.add_argument("--checkpoint", help="segment with this checkpoint instead of the shipped "
                   "model")
    p.add_argument("--device", default="cpu", help="device for the model: a torch device, or "
                   "for onnxruntime cpu, cuda[:N] or tensorrt[:N] (default cpu)")
    _backend.add_arguments(p)
    p.add_argument("--flip", action="store_true",
                   help="average the masks of each frame and its mirror image (test-time flip "
                   "averaging: twice the segmentation time, a little more accurate collar edges)")
    p.add_argument("--channels-last", action="store_true",
                   help="hold the model in the NHWC memory layout (the same computation, summed in "
                   "another order; on the project's 2-core CPU about 0.8 of the segmentation "
                   "time)")
    p.add_argument("--T-base-camera", dest="T_base_camera",
                   help="JSON: a 4x4 matrix, or an object with 'T_base_camera'")
    p.add_argument("--depth-scale", type=float, help="metres per unit of integer depth "
                   "(default: the camera file's, else 0.001)")
    # The neighbourhood flags default to None: given none, Pipeline's own defaults apply (with a
    # camera the direction field and Gaussian window, docs/select.md); any one given selects
    # with select's defaults (the paper's) for the others.
    p.add_argument("--radius", type=int, default=None,
                   help="flatness window half-width in pixels (the paper's 3 when any "
                        "neighbourhood flag is given)")
    p.add_argument("--min-neighbours", type=int, help="default 2*radius")
    p.add_argument("--flatness", choices=["paper", "circular"], default=None)
    p.add_argument("--direction", choices=["paper", "normal"], default=None,
                   help="the outer-to-inner directions: the paper's eight offsets, or the "
                        "band's normal (default with a camera: normal, Pipeline's)")
    p.add_argument("--window", choices=["square", "gaussian"], default=None,
                   help="the flatness window (default with a camera: gaussian, Pipeline's)")
    p.add_argument("--margin-cm", type=float, default=None,
                   help="rank grasp candidates at least this far (cm) inside the predicted "
                        "collar's outside border first (default 0.6, Pipeline's; 0: the "
                        "paper's rule with --direction paper; docs/select.md)")
    _gate.add_arguments(p)
    p.add_argument("--out", help="write the result here: JSON, or JSON Lines with --bag "
                   "(default: standard output)")
    p.add_argument("--overlay", help="single frame: write a picture of the predicted mask "
                   "with the grasps")
    p.add_argument("--overlay-dir", help="with --bag: write each frame's picture here as "
                   "frame_NNNNNN.png (NNNNNN: the frame's index on --rgb-topic)")
    p.set_defaults(func=run)


def _read_T(path: str) -> Any:
    from graspsel.io import read_transform

    # The strict reader: numbers only, nesting limited, rigid (issue 26).
    return read_transform(path, "--T-base-camera")


def _read_rgb(path: str) -> Any:
    import numpy as np

    from graspsel.io import read_image

    img = read_image(path, "--rgb")
    if img.ndim != 3 or img.dtype != np.uint8:
        raise ValueError(f"--rgb: {path}: a {img.dtype} image of shape {img.shape}; expected "
                         "8-bit colour")
    return np.ascontiguousarray(img[..., 2::-1])  # BGR(A) as stored -> RGB


def _segmenter(args: argparse.Namespace) -> Any:
    """The segmenter, loaded once for every frame; a missing shipped model names the flag."""
    backend, device = _backend.resolve(args)
    runtime = _backend.options(args, backend)
    if args.checkpoint:
        if Path(args.checkpoint).is_dir():
            raise IsADirectoryError(f"--checkpoint: {args.checkpoint}: is a folder; give the "
                                    "checkpoint file (RUN/best.pt)")
        if not Path(args.checkpoint).is_file():
            raise FileNotFoundError(f"--checkpoint: {args.checkpoint}: no such file")
        from graspsel.segmenter import Segmenter

        try:
            return Segmenter.from_checkpoint(args.checkpoint, device=device, flip=args.flip,
                                             channels_last=args.channels_last, **runtime)
        except (ValueError, KeyError, RuntimeError) as exc:
            raise ValueError(f"--checkpoint: {args.checkpoint}: {exc}") from None
    from graspsel.pipeline import _default_segmenter

    try:
        return _default_segmenter(device, flip=args.flip, channels_last=args.channels_last,
                                  **runtime)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"--checkpoint: not given, and {exc}") from None


def _neighbourhood(args: argparse.Namespace) -> dict[str, Any]:
    """The neighbourhood flags the user gave (none: Pipeline's defaults choose)."""
    return {k: v for k, v in (("radius", args.radius), ("min_neighbours", args.min_neighbours),
                              ("flatness", args.flatness), ("direction", args.direction),
                              ("window", args.window)) if v is not None}


def _select_options(args: argparse.Namespace) -> dict[str, Any]:
    """Pipeline's options from the flags (the selection's, and the probability gate's)."""
    margin = {} if args.margin_cm is None else (
        {"margin": 0} if args.margin_cm == 0 else {"margin_cm": args.margin_cm})
    return {**_neighbourhood(args), **margin, **_gate.options(args)}


def _check_numbers(args: argparse.Namespace) -> None:
    """The numeric flags, checked before any file is read or the model is loaded (6 s)."""
    import math

    import numpy as np

    from graspsel._core import Camera, select_report

    if args.depth_scale is not None and not (math.isfinite(args.depth_scale)
                                             and args.depth_scale > 0):
        raise ValueError(f"--depth-scale: must be positive metres per depth unit, got "
                         f"{args.depth_scale:g}")
    if args.max_dt is not None:
        from graspsel.bag import MAX_MAX_DT

        if not (math.isfinite(args.max_dt) and 0 <= args.max_dt <= MAX_MAX_DT):
            raise ValueError(f"--max-dt: must be 0..{MAX_MAX_DT:g} seconds, got "
                             f"{args.max_dt:g}")
    # The selection's own checks (radius, neighbours) on a 1x1 frame.
    if args.margin_cm is not None and not (math.isfinite(args.margin_cm)
                                           and 0 <= args.margin_cm <= 100):
        raise ValueError(f"--margin-cm: must be 0..100 centimetres, got {args.margin_cm:g}")
    select_report(np.zeros((1, 1), np.uint8), np.zeros((1, 1), np.float32),
                  camera=Camera(1.0, 1.0, 0.0, 0.0), **_neighbourhood(args))


def run(args: argparse.Namespace) -> int:
    _select_options(args)  # the flags' own errors first, before any file is read
    _check_numbers(args)
    if args.bag:
        clash = [f for f, v in (("--rgb", args.rgb), ("--depth", args.depth),
                                ("--overlay", args.overlay)) if v]
        if clash:
            raise ValueError(f"{clash[0]}: not with --bag (frames come from the bag's topics)")
        return _run_bag(args)
    for flag, value in (("--rgb", args.rgb), ("--depth", args.depth), ("--camera", args.camera)):
        if not value:
            raise ValueError(f"{flag}: required (or --bag with --rgb-topic and --depth-topic)")
    bag_only = [f for f, v in (("--rgb-topic", args.rgb_topic), ("--depth-topic",
                               args.depth_topic), ("--camera-info-topic",
                               args.camera_info_topic), ("--out-bag", args.out_bag),
                               ("--max-dt", args.max_dt), ("--overlay-dir",
                               args.overlay_dir)) if v is not None]
    if bag_only:
        raise ValueError(f"{bag_only[0]}: only with --bag")
    return _run_files(args)


def _camera_file(args: argparse.Namespace) -> tuple[Any, Any, float | None, Any]:
    from graspsel.io import read_camera_file

    f = read_camera_file(args.camera, "--camera")
    T = _read_T(args.T_base_camera) if args.T_base_camera else f.T_base_camera
    return f.camera, T, f.depth_scale, f.size


def _check_size(size: Any, image: Any, what: str) -> None:
    """A camera file that gives its image size must describe the frames it is used with."""
    if size is not None and tuple(size) != (image.shape[1], image.shape[0]):
        raise ValueError(f"--camera: describes a {size[0]}x{size[1]} image but {what} is "
                         f"{image.shape[1]}x{image.shape[0]}")


def _run_files(args: argparse.Namespace) -> int:
    from graspsel.io import check_output, dumps, read_array, write_json
    from graspsel.pipeline import Pipeline

    if args.out:
        check_output(args.out, "--out")
    if args.overlay:
        from graspsel.overlay import check_overlay_path

        check_output(check_overlay_path(args.overlay, "--overlay"), "--overlay")
    rgb = _read_rgb(args.rgb)
    depth = read_array(args.depth, "--depth")
    camera, T, file_scale, size = _camera_file(args)
    _check_size(size, rgb, "--rgb")
    scale = args.depth_scale if args.depth_scale is not None else file_scale
    gate = _gate.options(args)
    pipe = Pipeline(_segmenter(args), camera=camera, T_base_camera=T,
                    depth_scale=0.001 if scale is None else scale, **_select_options(args))
    result = pipe.grasps(rgb, depth)
    out = {"rgb": str(args.rgb), "depth": str(args.depth), "camera": camera.to_dict(),
           "gate": gate, **result.to_dict()}
    if args.out:
        write_json(args.out, out)
    else:
        sys.stdout.write(dumps(out) + "\n")
    if args.overlay:
        from graspsel.overlay import write_overlay

        write_overlay(args.overlay, result.mask, result.grasps, background=rgb, camera=camera,
                      T_base_camera=T, title="predicted mask")
    n = len(result.grasps)
    print(f"graspsel grasp: {n} grasp(s)" + (f", written to {args.out}" if args.out else ""),
          file=sys.stderr)
    if result.note:
        print(f"graspsel grasp: {result.note}", file=sys.stderr)
    return 0


_BAG_ARGS = {"rgb_topic": "--rgb-topic", "depth_topic": "--depth-topic",
             "camera_info_topic": "--camera-info-topic", "out_bag": "--out-bag",
             "bag:": "--bag:", "max_dt": "--max-dt"}


def _flag_message(exc: Exception) -> str:
    """A bag module message with its argument named as the command's flag."""
    text = str(exc)
    for name, flag in _BAG_ARGS.items():
        if text.startswith(name):
            return flag + text[len(name):]
    return text


def _run_bag(args: argparse.Namespace) -> int:
    from graspsel import bag as bagio
    from graspsel.io import atomic_write, check_output, dumps
    from graspsel.pipeline import Pipeline

    for flag, value in (("--rgb-topic", args.rgb_topic), ("--depth-topic", args.depth_topic)):
        if not value:
            raise ValueError(f"{flag}: required with --bag")
    if not Path(args.bag).exists():
        raise FileNotFoundError(f"--bag: no such file or folder {args.bag}")
    if not args.camera and not args.camera_info_topic:
        raise ValueError("--camera-info-topic: give it or --camera (the colour camera's "
                         "intrinsics)")
    max_dt = bagio.DEFAULT_MAX_DT if args.max_dt is None else args.max_dt
    if args.out:
        check_output(args.out, "--out")
    if args.out_bag and os.path.lexists(args.out_bag):
        # Before the model loads (the bag writer refuses it too, seconds later).
        raise ValueError(f"--out-bag: {args.out_bag} exists; the bag writer never overwrites")
    overlay_dir = None
    if args.overlay_dir:
        overlay_dir = Path(args.overlay_dir)
        if overlay_dir.exists() and not overlay_dir.is_dir():
            raise ValueError(f"--overlay-dir: {overlay_dir}: exists and is not a folder")
        check_output(overlay_dir / "frame_000000.png", "--overlay-dir")
    camera = T = file_scale = size = None
    if args.camera:
        camera, T, file_scale, size = _camera_file(args)
    elif args.T_base_camera:
        T = _read_T(args.T_base_camera)
    segmenter = _segmenter(args)
    options = _select_options(args)
    gate = _gate.options(args)  # once: every frame's line says it
    pipes: dict[Any, Any] = {}

    def pipeline(cam: Any, scale: float | None) -> Any:
        # One Pipeline per (camera, depth scale): CameraInfo rarely changes within a bag.
        key = (None if cam is None else tuple(cam.to_dict().values()), scale)
        if key not in pipes:
            pipes[key] = Pipeline(segmenter, camera=cam, T_base_camera=T,
                                  depth_scale=0.001 if scale is None else scale, **options)
        return pipes[key]

    n_frames = n_two = 0
    try:
        with ExitStack() as stack:
            writer = None
            if args.out_bag:
                writer = stack.enter_context(bagio.PoseBagWriter(
                    args.out_bag, frame_id=args.base_frame, storage=args.out_bag_storage))
            stream = (stack.enter_context(atomic_write(args.out, "w")) if args.out
                      else sys.stdout)
            for frame in bagio.read_frames(args.bag, args.rgb_topic, args.depth_topic,
                                           None if args.camera else args.camera_info_topic,
                                           max_dt=max_dt):
                line: dict[str, Any] = {"frame": frame.index, "stamp": frame.stamp,
                                        "frame_id": frame.frame_id}
                if frame.depth is None:
                    line.update(grasps=[], skipped=frame.note)
                else:
                    cam = camera if camera is not None else frame.camera
                    if camera is not None:
                        _check_size(size, frame.rgb, "--rgb-topic")
                    # The flag's or the camera file's scale for 16-bit depth, else REP 118 mm.
                    scale = next((s for s in (args.depth_scale, file_scale,
                                              frame.depth_scale) if s is not None), None)
                    result = pipeline(cam, scale if frame.depth.dtype.kind == "u" else None
                                      ).grasps(frame.rgb, frame.depth)
                    line.update(depth_stamp=frame.depth_stamp,
                                dt=(frame.depth_stamp - frame.stamp) / 1e9,
                                camera=None if cam is None else cam.to_dict(),
                                gate=gate, **result.to_dict())
                    n_two += len(result.grasps) == 2
                    if overlay_dir is not None:
                        from graspsel.overlay import write_overlay

                        write_overlay(overlay_dir / f"frame_{frame.index:06d}.png",
                                      result.mask, result.grasps, background=frame.rgb,
                                      camera=cam, T_base_camera=T,
                                      title=f"frame {frame.index}: predicted mask")
                    if writer is not None:
                        for g in result.grasps:
                            writer.write(frame.stamp, g)
                stream.write(dumps(line, indent=None) + "\n")
                n_frames += 1
    except (ValueError, TypeError) as exc:
        kind = TypeError if isinstance(exc, TypeError) else ValueError
        raise kind(_flag_message(exc)) from None
    print(f"graspsel grasp: {n_frames} frame(s), {n_two} with two grasps"
          + (f", written to {args.out}" if args.out else "")
          + (f"; poses in {args.out_bag}" if args.out_bag else ""), file=sys.stderr)
    return 0
