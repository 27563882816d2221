"""The fine-tuning learning curve (issue 27): how many labelled frames of a domain the shipped
model never saw it needs, measured through the whole user path, and against training from
scratch with the same recipe and the same images seen.

The domain is the `zed2` sensor preset at 1280x720 (docs/synth.md): the shipped model trained
on `wide` scenes and then on `mixed` ones (Kinect v1 structured light, D435 active stereo, Azure
time of flight; docs/model-card.md), never on passive stereo, so here the depth is what a ZED 2
gives: holes where the image has no texture (plain walls and floor, part of plain cloth), the
near surface's depth bled over the far side of edges, a left band fx B / z wide, 120 mm
baseline noise; f = 520-540 px at 1280x720, the camera 0.6-1.4 m away. Synth has no held-out
garment, print or room range, so those stay as the shipped model saw them. The recipe fine-tunes
in the shipped model's metric view (7 px/cm), so every row, N = 0 included, is scored there by
`graspsel eval`; the trials run the Pipeline on the frames.

Per frame the exact label image is written as LabelMe polygons (cv2.findContours, composed in
the painter's order the reader uses: a later shape covers an earlier one, so a hole is a later
polygon of what shows through it; the round trip through graspsel.data.labelme.rasterise is
checked pixel for pixel), beside its RGB PNG, a 16-bit depth PNG and one camera file. Then, for
every N and init:

    graspsel labelme --in captures_N/ ... --camera camera.json --depth-dir captures_N_depth/
    graspsel train --config training/configs/finetune.yaml --data data_N [--init shipped.pt]
    graspsel eval --checkpoint RUN/last.pt --data heldout --split test --json --at frame
        (and --at view for a metric-view model: the scores training watches)
    graspsel.Pipeline(RUN/last.pt, gate 0.9 with fallback, as `graspsel grasp`) -> grasps
    graspsel.sim.trial on each held-out scene -> success, Wilson 95 % interval

Rows go to a JSONL file as they finish; a re-run skips finished rows (rescoring at the frames'
pixels those that hold view scores only), resumes an interrupted fine-tune from its last.pt,
and reuses the frames already written. ``--report`` writes the
table and an SVG plot into docs/finetune.md and docs/img/finetune_curve.svg.

    OMP_NUM_THREADS=1 nohup python benchmarks/finetune_curve.py --out out/finetune \\
        > out/finetune.log 2>&1 &
    python benchmarks/finetune_curve.py --out out/finetune --report

One room: the frames, the runs and the report follow one row through the user's path.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import contextlib
import csv
import json
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# Run as a script: the repository root makes `benchmarks` importable.
sys.path.insert(0, str(ROOT))

from benchmarks.machine import cpu_name  # noqa: E402
from benchmarks.trial_eval import wilson  # noqa: E402

# Dataset seeds of this benchmark (scene i is scene_seed(SEED, i)): streams no training set of
# the project uses (those use 0-8, the trials 10_000), so no frame here was ever trained on.
TRAIN_SEED = 27_001
TEST_SEED = 27_002
N_LIST = (0, 10, 25, 50, 150)
RECIPE = ROOT / "training" / "configs" / "finetune.yaml"
# LabelMe names of the classes; "background" is drawn where background shows through a hole of
# a garment polygon (the reader draws shapes in file order, later over earlier).
LABELME_NAMES = {0: "background", 1: "outer_edge", 2: "inner_edge", 3: "cloth"}
LABELS_FLAG = "outer_edge=1,inner_edge=2,cloth=3,background=0"
CLASSES = ("background", "outer_edge", "inner_edge", "cloth")
# Throughput is measured on this many training steps before the curve when --images is not
# given; the budget keeps 10 % back for what an epoch costs besides its steps (last.pt, data).
CALIBRATION_STEPS = 12
BUDGET_MARGIN = 0.9
REPORT_BEGIN = "<!-- finetune_curve.py --report: begin -->"
REPORT_END = "<!-- finetune_curve.py --report: end -->"


# ----------------------------------------------------------------------------- LabelMe frames


def _fill(cv2: Any, contour: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The pixels a polygon covers, rasterised exactly as graspsel.data.labelme does."""
    out = np.zeros(shape, np.uint8)
    cv2.fillPoly(out, [np.rint(contour * 256).astype(np.int32)], 1, lineType=cv2.LINE_8,
                 shift=8)
    return out.astype(bool)


def label_shapes(label: np.ndarray, names: dict[int, str] = LABELME_NAMES) -> list[dict]:
    """LabelMe polygon shapes (painter's order) whose rasterisation is ``label`` exactly.

    Each connected region that differs from what lies under it becomes the polygon of its
    outer contour, filled with its most common class; whatever differs inside that polygon
    (holes, bands drawn over it) is drawn after it, recursively, so a hole is a later polygon of
    the class that shows through it, the way the reader composes overlapping shapes.

    Args:
        label: (H, W) class image; every value must have a name.
        names: class value -> LabelMe label.
    """
    import cv2

    label = np.asarray(label)
    missing = sorted(set(np.unique(label).tolist()) - set(names))
    if missing:
        raise ValueError(f"label: values {missing} have no LabelMe name")
    shapes: list[dict] = []

    def emit(region: np.ndarray, base: int) -> None:
        # The canvas shows `base` on all of `region` (a set without holes).
        diff = (region & (label != base)).astype(np.uint8)
        n, comp = cv2.connectedComponents(diff, connectivity=8)
        parts = [comp == i for i in range(1, n)]
        done = np.zeros(label.shape, bool)
        for part in sorted(parts, key=lambda m: -int(m.sum())):
            if (part & done).any():
                continue  # inside an earlier part's polygon, drawn by its recursion
            contours, _ = cv2.findContours(part.astype(np.uint8), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_SIMPLE)
            contour = max(contours, key=len).reshape(-1, 2).astype(np.float64)
            while len(contour) < 3:  # a one- or two-pixel part: a degenerate triangle
                contour = np.vstack([contour, contour[-1:]])
            # The part's own most common class: never `base`, so every recursion shrinks.
            value = int(np.bincount(label[part]).argmax())
            shapes.append({"label": names[value], "points": contour.tolist(),
                           "group_id": None, "description": "", "shape_type": "polygon",
                           "flags": {}})
            covered = _fill(cv2, contour, label.shape)
            done |= covered
            emit(covered, value)

    emit(np.ones(label.shape, bool), 0)
    return shapes


def check_round_trip(shapes: list[dict], label: np.ndarray) -> int:
    """Pixels where the reader's rasterisation of ``shapes`` differs from ``label``."""
    from graspsel.data.labelme import Shape, parse_labels, rasterise

    parsed = [Shape(s["label"], "polygon", np.asarray(s["points"], np.float64)) for s in shapes]
    back = rasterise(parsed, *label.shape, parse_labels(LABELS_FLAG))
    return int((back != label).sum())


def write_frame(scene: Any, name: str, captures: Path, depth_dir: Path) -> dict:
    """One scene as a LabelMe capture: NAME.png, NAME.json, depth/NAME.png (uint16 mm)."""
    import cv2

    from graspsel.io import write_json

    shapes = label_shapes(scene.label)
    bad = check_round_trip(shapes, scene.label)
    if bad:
        raise RuntimeError(f"frame {name}: the LabelMe polygons rasterise {bad} pixel(s) "
                           "differently from the label image")
    h, w = scene.label.shape
    captures.mkdir(parents=True, exist_ok=True)
    depth_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(depth_dir / f"{name}.png"), scene.depth.astype(np.uint16))
    cv2.imwrite(str(captures / f"{name}.png"), cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2BGR))
    # The JSON last: a frame whose JSON exists is complete (a re-run skips it).
    write_json(captures / f"{name}.json", {
        "version": "5.2.1", "flags": {}, "shapes": shapes, "imagePath": f"{name}.png",
        "imageData": None, "imageHeight": h, "imageWidth": w})
    return {"name": name, "shapes": len(shapes),
            "vertices": sum(len(s["points"]) for s in shapes)}


def scene_for(seed: int, index: int, domain: dict) -> Any:
    from graspsel.synth.dataset import scene_seed
    from graspsel.synth.scene import generate_scene

    return generate_scene(scene_seed(seed, index), sensor=domain["sensor"],
                          size=tuple(domain["size"]), drape_steps=domain["drape_steps"])


def make_frames(root: Path, seed: int, count: int, domain: dict) -> list[str]:
    """``count`` frames of dataset seed ``seed`` under root/captures and root/depth."""
    names = [f"{i:04d}" for i in range(count)]
    for i, name in enumerate(names):
        if (root / "captures" / f"{name}.json").exists():
            continue
        write_frame(scene_for(seed, i, domain), name, root / "captures", root / "depth")
        print(f"finetune_curve: frame {root.name}/{name} written", file=sys.stderr, flush=True)
    return names


def write_camera(path: Path, seed: int, domain: dict) -> None:
    """The user's one camera file: frame 0's intrinsics. Synth draws each frame's within the
    preset's unit-to-unit spread; the frame-view model never reads them, and the Pipeline step
    is given each scene's own camera, as a calibrated robot has."""
    from graspsel.io import write_json

    if path.exists():
        return
    s = scene_for(seed, 0, dict(domain, drape_steps=1))
    fx, fy, cx, cy = s.intrinsics
    h, w = s.label.shape
    write_json(path, {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": w, "height": h,
                      "depth_scale": 0.001})


def subset(root: Path, names: Sequence[str], into: Path) -> None:
    """The first N captures as their own LabelMe folder (hard links, else copies)."""
    for sub, exts in (("captures", (".json", ".png")), ("depth", (".png",))):
        (into / sub).mkdir(parents=True, exist_ok=True)
        for name in names:
            for ext in exts:
                src, dst = root / sub / f"{name}{ext}", into / sub / f"{name}{ext}"
                if dst.exists():
                    continue
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copyfile(src, dst)


# ----------------------------------------------------------------------------- the user path


def cli(argv: list[str]) -> None:
    """One `graspsel` command, in this process (the same code path, no torch import per
    command); a nonzero status is an error naming the command."""
    from graspsel.cli import main

    print("finetune_curve: graspsel " + " ".join(argv), file=sys.stderr, flush=True)
    # What a command prints (eval's --json) goes to stderr: stdout is this benchmark's JSON.
    with contextlib.redirect_stdout(sys.stderr):
        status = main(argv)
    if status:
        raise RuntimeError(f"graspsel {argv[0]} exited with status {status}")


def labelme(src: Path, out: Path, camera: Path, test_fraction: float) -> None:
    if (out / "train.txt").exists():
        return
    cli(["labelme", "--in", str(src / "captures"), "--out", str(out), "--labels", LABELS_FLAG,
         "--camera", str(camera), "--depth-scale", "0.001", "--depth-dir", str(src / "depth"),
         "--test-fraction", str(test_fraction), "--seed", "0"])


def schedule(n: int, images: int, batch: int) -> dict:
    """Epochs of n frames that see about ``images`` images (the loader drops the last
    incomplete batch, so an epoch sees floor(n / batch) batches)."""
    batch = min(batch, n)
    per_epoch = (n // batch) * batch
    return {"batch_size": batch, "epochs": max(1, round(images / per_epoch)),
            "images_per_epoch": per_epoch}


def train(data: Path, heldout: Path, run: Path, recipe: Path, sched: dict, init: Path | None,
          threads: int, extra: Sequence[str]) -> float:
    """`graspsel train`, resumed from last.pt when an earlier invocation was cut off; returns
    the run's wall seconds over all its invocations (kept beside the run folder, not in it:
    the run folder holds what graspsel train writes)."""
    import torch

    from graspsel.io import write_json

    last = run / "last.pt"
    clock = run.parent / f"{run.name}.seconds.json"
    spent = json.loads(clock.read_text())["seconds"] if clock.exists() and last.exists() else 0.0
    if last.exists():
        from graspsel.checkpoint import load_checkpoint

        if int(load_checkpoint(last)["epoch"]) >= sched["epochs"]:
            return spent
        argv = ["train", "--resume", str(last), "--out", str(run), "--val-data", str(heldout)]
    else:
        if run.exists():
            shutil.rmtree(run)  # cut off before its first epoch: nothing to resume
        argv = ["train", "--config", str(recipe), "--data", str(data), "--out", str(run),
                "--val-data", str(heldout)]
        if init is not None:
            argv += ["--init", str(init)]
        # Evaluate only after the last epoch (on eval.max_frames held-out frames, watched
        # only: last.pt is scored), no sample grids: they cost time and change nothing.
        argv += [f"train.epochs={sched['epochs']}", f"train.batch_size={sched['batch_size']}",
                 f"train.eval_every={sched['epochs']}", f"train.threads={threads}",
                 "augment.grid_every=0", "train.progress=false", *extra]
    run.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        cli(argv)
    finally:
        # An interrupted invocation's time counts too: the resumed run continues its schedule.
        spent += time.perf_counter() - t0
        write_json(clock, {"seconds": spent})
    torch.set_num_threads(threads)
    return spent


def evaluate(checkpoint: Path, heldout: Path, out: Path, at: str = "frame") -> dict:
    """`graspsel eval --at AT` of ``checkpoint`` on the held-out split, cached in ``out``."""
    if not (out / "metrics.json").exists():
        cli(["eval", "--checkpoint", str(checkpoint), "--data", str(heldout), "--split", "test",
             "--json", "--at", at, "--out", str(out)])
    return json.loads((out / "metrics.json").read_text())


def records_view(checkpoint: Path) -> bool:
    """Whether ``checkpoint`` was trained on metric views (its config's data.view)."""
    from graspsel.checkpoint import load_checkpoint

    config = load_checkpoint(checkpoint).get("config") or {}
    return bool((config.get("data") or {}).get("view"))


def scores(checkpoint: Path, heldout: Path, eval_dir: Path, key: str) -> dict:
    """A row's segmentation scores: on the held-out frames at their own pixels (what a user
    gets; ``miou``, ``iou``), and for a metric-view model on its views too (``view``: what
    training watches; the rows before session 16's `graspsel eval --at` held only these).
    The view scores live in EVAL/KEY (where they always were), the frame ones in KEY-frame."""
    frame = evaluate(checkpoint, heldout, eval_dir / f"{key}-frame", "frame")
    view = (evaluate(checkpoint, heldout, eval_dir / key, "view")
            if records_view(checkpoint) else None)
    return {"scored_at": "frame", "miou": frame["miou"],
            "pixel_accuracy": frame["pixel_accuracy"], "iou": frame["iou"],
            "no_garment": (frame.get("no_garment") or {}).get("frames", 0),
            "view": None if view is None else {k: view[k] for k in
                                               ("miou", "pixel_accuracy", "iou")}}


def upgrade_rows(rows_path: Path, heldout: Path, eval_dir: Path) -> int:
    """Rescore the finished rows that hold view scores only (written before `graspsel eval`
    scored frames) at the frames' own pixels, in place (the file is rewritten atomically);
    returns how many rows changed. Nothing is retrained."""
    from graspsel.io import atomic_write, dumps

    lines = read_rows(rows_path)
    changed = 0
    for row in lines:
        if "N" not in row or row.get("scored_at") == "frame":
            continue
        row.update(scores(Path(row["checkpoint"]), heldout, eval_dir,
                          f"{row['init']}{row['N']}"))
        changed += 1
    if changed:
        with atomic_write(rows_path) as f:
            f.write("".join(dumps(r, indent=None) + "\n" for r in lines).encode())
    return changed


# Held-out scenes, simulated state included, generated once per process for the trials.
_SCENES: dict[tuple, Any] = {}


def grasp_trials(checkpoint: Path, heldout: Path, names: Sequence[str], domain: dict,
                 threads: int) -> dict:
    """The Pipeline's grasps on every held-out frame (read from the converted dataset, as a
    user's frames are), each run in the simulated trial of its scene."""
    import cv2

    from graspsel.commands._gate import DEFAULT_MIN_OUTER_PROB
    from graspsel.pipeline import Pipeline
    from graspsel.segmenter import Segmenter
    from graspsel.sim import trial

    seg = Segmenter.from_checkpoint(checkpoint, device="cpu", threads=threads)
    two, success, failures = [], [], {}
    for i, name in enumerate(names):
        key = (TEST_SEED, i, json.dumps(domain, sort_keys=True))
        if key not in _SCENES:
            _SCENES[key] = scene_for(TEST_SEED, i, domain)
        s = _SCENES[key]
        rgb = cv2.cvtColor(cv2.imread(str(heldout / "rgb" / f"{name}.png")), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(heldout / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        pipe = Pipeline(seg, camera=s.camera, T_base_camera=s.T_base_camera,
                        min_outer_prob=DEFAULT_MIN_OUTER_PROB, prob_fallback=True)
        grasps = pipe.grasps(rgb, depth).grasps
        two.append(len(grasps) == 2)
        if len(grasps) == 2:
            # Pixel and direction, as benchmarks/trial_eval.py hands the rule's grasps over.
            tuples = [(float(g.pixel[0]), float(g.pixel[1]), *map(float, g.direction))
                      for g in grasps]
            r = trial(s, tuples)
            ok, why = bool(r.success), r.failure
        else:
            ok, why = False, "no grasps"
        success.append(ok)
        if not ok:
            failures[why] = failures.get(why, 0) + 1
    return {"two_grasps": _rate(two), "trial_success": _rate(success), "failures": failures}


def _rate(flags: list[bool]) -> dict:
    k, n = int(sum(flags)), len(flags)
    return {"rate": k / n if n else None, "k": k, "n": n, "ci95": wilson(k, n)}


def calibrate(work: Path, data: Path, heldout: Path, recipe: Path, n: int, threads: int,
              extra: Sequence[str], batch: int) -> dict:
    """Images per second of the recipe's steps on this machine: a from-scratch run of
    CALIBRATION_STEPS steps on n frames (the median of its epochs after the first)."""
    sched = schedule(n, CALIBRATION_STEPS * batch, batch)
    run = work / "calibration"
    seconds = train(data, heldout, run, recipe, sched, None, threads, extra)
    with open(run / "metrics.csv") as f:
        rates = [float(r["images_per_s"]) for r in csv.DictReader(f)]
    return {"images_per_s": float(np.median(rates[1:] if len(rates) > 1 else rates)),
            "epochs": len(rates), "seconds": seconds, "frames": n}


# ----------------------------------------------------------------------------- the curve


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def append_row(path: Path, row: dict) -> None:
    from graspsel.io import dumps

    with open(path, "a") as f:
        f.write(dumps(row, indent=None) + "\n")


def parse_n_list(text: str, train_frames: int) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--n: expected comma-separated integers, got {text!r}") from None
    if not values or any(v < 0 for v in values):
        raise ValueError(f"--n: expected non-negative frame counts, got {text!r}")
    if max(values) > train_frames:
        raise ValueError(f"--n: {max(values)} frames asked for but --train-frames is "
                         f"{train_frames}")
    return sorted(set(values))


def machine(threads: int) -> dict:
    import torch

    return {"cpu": cpu_name(), "cores": os.cpu_count(), "threads": threads,
            "torch": torch.__version__, "load_average": list(os.getloadavg())}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/finetune", help="work folder (frames, runs, rows)")
    ap.add_argument("--rows", help="JSONL of finished rows (default OUT/rows.jsonl)")
    ap.add_argument("--n", default=",".join(map(str, N_LIST)),
                    help="labelled-frame counts, comma-separated (default 0,10,25,50,150; "
                    "0 scores the shipped model as it is)")
    ap.add_argument("--inits", default="shipped,scratch",
                    help="which starts to train: shipped, scratch or both (default both)")
    ap.add_argument("--train-frames", type=int, default=150, help="labelled frames written")
    ap.add_argument("--test-frames", type=int, default=50, help="held-out frames scored")
    ap.add_argument("--sensor", default="zed2",
                    help="synth sensor preset of the domain (default zed2: passive stereo, "
                    "which the shipped model never trained on)")
    ap.add_argument("--size", type=int, nargs=2, default=(720, 1280), metavar=("H", "W"))
    ap.add_argument("--drape-steps", type=int, default=90, help="cloth steps per scene")
    ap.add_argument("--recipe", default=str(RECIPE), help="training recipe (YAML)")
    ap.add_argument("--minutes", type=float, default=10.0,
                    help="time budget per fine-tune, turned into images seen by a measured "
                    "throughput (the same images for every N and both inits)")
    ap.add_argument("--images", type=int,
                    help="images seen per fine-tune, instead of --minutes' measurement")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--init-checkpoint", help="the weights to fine-tune (default: shipped)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="further recipe overrides for every training run")
    ap.add_argument("--report", action="store_true",
                    help="write the table and plot into docs/ from the rows; train nothing")
    ap.add_argument("--docs", default=str(ROOT / "docs" / "finetune.md"),
                    help="page --report writes its section into")
    args = ap.parse_args(argv)
    out = Path(args.out)
    rows_path = Path(args.rows) if args.rows else out / "rows.jsonl"
    if args.report:
        rows = [r for r in read_rows(rows_path) if "N" in r]
        if not rows:
            raise ValueError(f"--rows: {rows_path} holds no finished rows")
        write_report(rows, Path(args.docs), rows_path)
        return 0
    for flag, value in (("--train-frames", args.train_frames), ("--test-frames", args.test_frames),
                        ("--threads", args.threads), ("--drape-steps", args.drape_steps)):
        if value < 1:
            raise ValueError(f"{flag}: must be at least 1, got {value}")
    if args.minutes <= 0:
        raise ValueError(f"--minutes: must be positive, got {args.minutes}")
    if args.images is not None and args.images < 1:
        raise ValueError(f"--images: must be at least 1, got {args.images}")
    ns = parse_n_list(args.n, args.train_frames)
    inits = [v.strip() for v in args.inits.split(",") if v.strip()]
    if not inits or set(inits) - {"shipped", "scratch"}:
        raise ValueError(f"--inits: expected shipped and/or scratch, got {args.inits!r}")
    recipe = Path(args.recipe)
    if not recipe.is_file():
        raise FileNotFoundError(f"--recipe: {recipe}: no such file")
    from graspsel.segmenter import default_weights_path
    from graspsel.train.config import load_config

    shipped = Path(args.init_checkpoint) if args.init_checkpoint else default_weights_path()
    if not shipped.is_file():
        raise FileNotFoundError(f"--init-checkpoint: {shipped}: no such file")
    batch = int(load_config(str(recipe), list(args.set))["train"]["batch_size"])
    domain = {"sensor": args.sensor, "size": list(args.size), "drape_steps": args.drape_steps}

    import torch

    torch.set_num_threads(args.threads)
    out.mkdir(parents=True, exist_ok=True)
    camera = out / "camera.json"
    write_camera(camera, TRAIN_SEED, domain)
    test_names = make_frames(out / "heldout_frames", TEST_SEED, args.test_frames, domain)
    heldout = out / "data" / "heldout"
    labelme(out / "heldout_frames", heldout, camera, 1.0)
    pool = make_frames(out / "train_frames", TRAIN_SEED, args.train_frames, domain)

    if upgrade_rows(rows_path, heldout, out / "eval"):
        print("finetune_curve: finished rows rescored at the frames' own pixels",
              file=sys.stderr, flush=True)
    done = {(r["N"], r["init"]): r for r in read_rows(rows_path) if "N" in r}
    budget = next((r for r in read_rows(rows_path) if "calibration" in r), None)
    if budget is None:
        if args.images is not None:
            budget = {"calibration": None, "images": args.images}
        else:
            first = min([n for n in ns if n > 0] or [args.train_frames])
            data = out / "data" / f"train{first}"
            subset(out / "train_frames", pool[:first], out / "frames" / f"train{first}")
            labelme(out / "frames" / f"train{first}", data, camera, 0.0)
            cal = calibrate(out / "runs", data, heldout, recipe, first, args.threads,
                            args.set, batch)
            budget = {"calibration": cal,
                      "images": int(args.minutes * 60 * cal["images_per_s"] * BUDGET_MARGIN)}
        budget.update(minutes=args.minutes, machine=machine(args.threads))
        append_row(rows_path, budget)
    ran, skipped = [], []
    for n in ns:
        for init in (["shipped"] if n == 0 else inits):
            if (n, init) in done:
                skipped.append([n, init])
                print(f"finetune_curve: N={n} {init}: done, skipped", file=sys.stderr)
                continue
            row: dict[str, Any] = {"N": n, "init": init, "sensor": args.sensor,
                                   "size": list(args.size), "test_frames": len(test_names)}
            run = out / "runs" / f"{init}{n}"
            if n == 0:
                checkpoint, seconds = shipped, 0.0
                row.update(images=0, epochs=0)
            else:
                data = out / "data" / f"train{n}"
                subset(out / "train_frames", pool[:n], out / "frames" / f"train{n}")
                labelme(out / "frames" / f"train{n}", data, camera, 0.0)
                sched = schedule(n, budget["images"], batch)
                seconds = train(data, heldout, run, recipe, sched,
                                shipped if init == "shipped" else None, args.threads, args.set)
                checkpoint = run / "last.pt"
                from graspsel.checkpoint import load_checkpoint

                # What was trained (train.stop_after_epochs in --set may end a run early).
                epochs = int(load_checkpoint(checkpoint)["epoch"])
                row.update(images=epochs * sched["images_per_epoch"], epochs=epochs,
                           scheduled_epochs=sched["epochs"], batch_size=sched["batch_size"])
            row.update(scores(checkpoint, heldout, out / "eval", f"{init}{n}"))
            row.update(grasp_trials(checkpoint, heldout, test_names, domain, args.threads))
            row.update(finetune_seconds=seconds, recipe=str(recipe), overrides=list(args.set),
                       checkpoint=str(checkpoint), machine=machine(args.threads))
            append_row(rows_path, row)
            done[(n, init)] = row
            ran.append([n, init])
            print(f"finetune_curve: N={n} {init}: mIoU {row['miou']:.4f}, trial success "
                  f"{row['trial_success']['k']}/{row['trial_success']['n']}", file=sys.stderr,
                  flush=True)
    summary = summarise(list(done.values()))
    summary.update(ran=ran, skipped=skipped, budget=budget, rows=str(rows_path))
    print(json.dumps(summary, indent=2))
    return 0


def summarise(rows: list[dict]) -> dict:
    """Each row's mIoU as a share of the same start's largest-N row (the issue's targets:
    25 shipped frames >= 0.9 of 150, and beat scratch at 150)."""
    out: dict[str, Any] = {"rows": []}
    top = {}
    for r in rows:
        if r["N"] > top.get(r["init"], {"N": -1})["N"]:
            top[r["init"]] = r
    for r in sorted(rows, key=lambda r: (r["N"], r["init"])):
        ref = top.get(r["init"])
        out["rows"].append({
            "N": r["N"], "init": r["init"], "miou": r["miou"],
            "miou_ratio_to_largest_n": r["miou"] / ref["miou"] if ref and ref["miou"] else None,
            "largest_n": ref["N"] if ref else None,
            "trial_success": r["trial_success"]["rate"], "finetune_seconds":
                r["finetune_seconds"]})
    return out


# ----------------------------------------------------------------------------- the report


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def table(rows: list[dict]) -> str:
    head = ("| N | start | mIoU | " + " | ".join(c.replace("_", " ") for c in CLASSES)
            + " | mIoU on the views | two grasps | trial success (95 % interval) | fine-tune"
            " | images seen |")
    lines = [head, "| ---: | --- | ---: |" + " ---: |" * (len(CLASSES) + 5)]
    for r in sorted(rows, key=lambda r: (r["N"], r["init"] != "shipped")):
        t = r["trial_success"]
        lo, hi = t["ci95"]
        iou = [_pct(r["iou"].get(c)) for c in CLASSES]
        lines.append(
            f"| {r['N']} | {r['init']} | {_pct(r['miou'])} | " + " | ".join(iou)
            + f" | {_pct((r.get('view') or {}).get('miou'))}"
            + f" | {r['two_grasps']['k']} / {r['two_grasps']['n']}"
            f" | {t['k']} / {t['n']} ({_pct(lo)}-{_pct(hi)} %)"
            f" | {r['finetune_seconds'] / 60:.1f} min | {r['images']} |")
    return "\n".join(lines)


def svg_plot(rows: list[dict]) -> str:
    """mIoU and trial success against N, one line per start (hand-written SVG: matplotlib is
    not a dependency of the project)."""
    ns = sorted({r["N"] for r in rows})
    w, h, left, top, pw, ph = 640, 300, 60, 20, 540, 230
    xs = {n: left + (pw * i / max(len(ns) - 1, 1)) for i, n in enumerate(ns)}

    def y(v: float) -> float:
        return top + ph * (1 - v)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
             'font-family="sans-serif" font-size="12">',
             f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" '
             'stroke="#888"/>']
    for v in (0.0, 0.25, 0.5, 0.75, 1.0):
        parts.append(f'<text x="{left - 8}" y="{y(v) + 4:.1f}" text-anchor="end">'
                     f'{int(v * 100)} %</text>')
    for n, x in xs.items():
        parts.append(f'<text x="{x:.1f}" y="{top + ph + 16}" text-anchor="middle">{n}</text>')
    parts.append(f'<text x="{left + pw / 2}" y="{h - 4}" text-anchor="middle">labelled '
                 'frames N</text>')
    styles = {("shipped", "miou"): ("#1f77b4", ""), ("scratch", "miou"): ("#d62728", ""),
              ("shipped", "trial"): ("#1f77b4", ' stroke-dasharray="5,4"'),
              ("scratch", "trial"): ("#d62728", ' stroke-dasharray="5,4"')}
    legend_y = top + 14
    for (init, what), (colour, dash) in styles.items():
        pts = []
        for r in sorted(rows, key=lambda r: r["N"]):
            if r["init"] != init:
                continue
            v = r["miou"] if what == "miou" else r["trial_success"]["rate"]
            if v is not None:
                pts.append((xs[r["N"]], y(v)))
        if not pts:
            continue
        path = " ".join(f"{x:.1f},{yy:.1f}" for x, yy in pts)
        parts.append(f'<polyline points="{path}" fill="none" stroke="{colour}" '
                     f'stroke-width="2"{dash}/>')
        for x, yy in pts:
            parts.append(f'<circle cx="{x:.1f}" cy="{yy:.1f}" r="3" fill="{colour}"/>')
        name = f"{init}: {'mIoU' if what == 'miou' else 'trial success'}"
        parts.append(f'<line x1="{left + 10}" y1="{legend_y - 4}" x2="{left + 34}" '
                     f'y2="{legend_y - 4}" stroke="{colour}" stroke-width="2"{dash}/>')
        parts.append(f'<text x="{left + 40}" y="{legend_y}">{name}</text>')
        legend_y += 16
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def write_report(rows: list[dict], docs: Path, rows_path: Path) -> None:
    """The table and plot between the report markers of ``docs`` (appended when absent)."""
    from graspsel.io import atomic_write

    img = docs.parent / "img" / "finetune_curve.svg"
    img.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(img) as f:
        f.write(svg_plot(rows).encode())
    m = rows[-1]["machine"]
    section = "\n".join([
        REPORT_BEGIN,
        f"Measured by `python benchmarks/finetune_curve.py` ({len(rows)} rows of "
        f"`{rows_path}`; {rows[0]['sensor']} {rows[0]['size'][0]}x{rows[0]['size'][1]}, "
        f"{rows[0]['test_frames']} held-out frames; {m['cpu']}, {m['threads']} thread(s)):",
        "", table(rows), "",
        f"![mIoU and trial success against N]({os.path.relpath(img, docs.parent)})",
        REPORT_END])
    text = docs.read_text() if docs.exists() else ""
    if REPORT_BEGIN in text and REPORT_END in text:
        before, rest = text.split(REPORT_BEGIN, 1)
        text = before + section + rest.split(REPORT_END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n## Results\n\n" + section + "\n"
    with atomic_write(docs) as f:
        f.write(text.encode())
    print(f"finetune_curve: wrote {docs} and {img}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
