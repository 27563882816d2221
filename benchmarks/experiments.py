"""The paper's ablation Tables III, IV and V (and rows beyond the paper) reproduced with the
simulated grasp-and-unfold trial on held-out synthetic scenes: trains each row's model with
`graspsel train`, scores its masks (mIoU, PA), runs the trials, and writes the table. Every
step is resumable from its outputs (models, segmentation metrics, one JSON line per trial).

    # the rows that need no training (the shipped model, random points, the regression
    # baseline, the options beyond the paper), 100 trials each, 2 processes:
    OMP_NUM_THREADS=1 nohup python benchmarks/experiments.py --rows V beyond --trials 100 \\
        --workers 2 > out/experiments/run.log 2>&1 &
    # Tables III and IV (trains five models first; hours on a 2-core CPU):
    python benchmarks/experiments.py --rows III IV --train --trials 100
    # the table and plot from what has been run so far:
    python benchmarks/experiments.py --summary-only --write-docs

See docs/experiments.md for the rows, the sizes chosen and the results.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import hashlib
import json
import pickle
import subprocess
import sys
import time
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# Run as a script: the repository root makes `benchmarks` importable.
sys.path.insert(0, str(ROOT))

from benchmarks.baselines.random_grasps import random_grasps  # noqa: E402
from benchmarks.trial_eval import EVAL_DATASET_SEED, _well, mcnemar, wilson  # noqa: E402

# The lead's dataset (docs/model-card.md): seed 2, scenes 0-249 train, 250-299 test.
BASE_DATA = ROOT / "out" / "data" / "synth480v2"
# Table III's 450-image row needs 200 scenes more than BASE_DATA trains on; they come from
# this dataset seed (its own stream: no other dataset of the project uses it).
EXTRA_SEED = 3
EXTRA_COUNT = 200
BASE_SEED = 2  # BASE_DATA's dataset seed
# Where the trial evaluation (benchmarks/trial_eval.py --scenes 100 --out out/sim/eval100v5,
# the kernel trial with momentum-conserving contacts: reference version 5) caches each scene's
# best-pair reference; the experiments read it (and add to it) rather than run the reference
# pairs again.
REFERENCE_CACHE = ROOT / "out" / "sim" / "eval100v5" / "reference"
# The committed record of the rows in docs/experiments.md (write_record).
RECORD = ROOT / "benchmarks" / "results" / "experiments"
RECIPE = "training/configs/experiments-bifcnet.yaml"
THRESHOLDS = (0.8, 0.9, 0.95)
# Sources whose change changes a trial's outcome: the scene generator and the trial.
SCENE_SOURCES = ("synth/scene.py", "synth/cloth.py", "synth/garment.py", "synth/render.py",
                 "synth/kinect.py")
TRIAL_SOURCES = ("sim/trial.py", "sim/reference.py")


@dataclass(frozen=True)
class Recipe:
    """How a row's segmentation model is trained: the recipe, the split and overrides."""

    split: str
    augment: str
    overrides: tuple[str, ...] = ()
    config: str = RECIPE


# One trained model may serve several rows (the paper's main model is the first row of
# Table III, the last of Table IV and the first of Table V).
RECIPES = {
    "bifcnet-150-adversarial": Recipe("train150", "adversarial"),
    "bifcnet-150-none": Recipe("train150", "none"),
    # The paper trains 450 images for a third of the epochs "for a fair comparison".
    "bifcnet-450-none": Recipe("train450", "none", ("train.epochs=20",)),
    "rgb-150-adversarial": Recipe("train150", "adversarial",
                                  ("model.name=deeplabv3plus_rgb", "data.modality=none")),
    "stacking-150-adversarial": Recipe("train150", "adversarial", ("model.name=stacking",)),
    # The same recipe from another training seed: how far two runs of one recipe lie apart,
    # the yardstick for the differences between Table IV's rows (one run each).
    "stacking-150-adversarial-seed1": Recipe("train150", "adversarial",
                                             ("model.name=stacking", "train.seed=1")),
}


@dataclass(frozen=True)
class Row:
    """One row of a table: where its grasps come from, and the paper's figures beside it.

    Attributes:
        name: the row's key (folder name under out/experiments/rows/).
        table: "III", "IV", "V", "beyond" or "reference".
        label: what the Markdown table shows.
        grasps: "pipeline" (graspsel.Pipeline on the model's masks), "random" (a random
            outer-edge pixel per side of the model's mask), "regression" (the regression
            baseline) or "labels" (select on the scene's exact labels).
        model: a key of RECIPES, "shipped" (Segmenter.default() or --checkpoint) or None.
        select: options of graspsel.select (through Pipeline).
        pipeline: options of graspsel.Pipeline itself (min_outer_prob).
        needs: select options that must exist for the row to run (others' work in progress).
        pick: rank of the grasp used per side when the selection returns ranked candidates
            (top_k rows: 1 is the second best, as if the robot's IK rejected the first).
        flip: the masks are the mean of each frame's and its mirror image's class
            probabilities (``Segmenter(flip=True)``); mIoU and PA are scored the same way.
        paper: the paper's (mIoU %, PA %, success %) or None.
        same_as: a row whose model and trials this row shares (the paper repeats its main
            model in several tables).
    """

    name: str
    table: str
    label: str
    grasps: str
    model: str | None
    select: Mapping[str, Any] = field(default_factory=dict)
    pipeline: Mapping[str, Any] = field(default_factory=dict)
    needs: tuple[str, ...] = ()
    pick: int = 0
    flip: bool = False
    paper: tuple[float | None, float | None, float] | None = None
    same_as: str | None = None


PAPER_MAIN = (85.13, 97.95, 84.0)
PAPER_STACKING = (81.21, 97.35, 79.0)
ROWS = [
    Row("III-150-adversarial", "III", "150 images, adversarial augmentation", "pipeline",
        "bifcnet-150-adversarial", paper=PAPER_MAIN),
    Row("III-150-none", "III", "150 images, no augmentation", "pipeline", "bifcnet-150-none",
        paper=(65.25, 79.68, 57.0)),
    Row("III-450-none", "III", "450 images, no augmentation", "pipeline", "bifcnet-450-none",
        paper=(76.18, 95.67, 74.0)),
    Row("IV-rgb", "IV", "RGB only (DeepLab V3+)", "pipeline", "rgb-150-adversarial",
        paper=(76.98, 96.8, 73.0)),
    Row("IV-stacking", "IV", "RGB-D, stacking", "pipeline", "stacking-150-adversarial",
        paper=PAPER_STACKING),
    Row("IV-stacking-seed1", "IV", "RGB-D, stacking, a second training seed", "pipeline",
        "stacking-150-adversarial-seed1", paper=PAPER_STACKING),
    Row("IV-fcf", "IV", "RGB-D, FCF (BiFCNet)", "pipeline", "bifcnet-150-adversarial",
        paper=PAPER_MAIN, same_as="III-150-adversarial"),
    Row("V-select", "V", "shipped BiFCNet + selection rule (the target row)", "pipeline",
        "shipped", paper=PAPER_MAIN),
    Row("V-random", "V", "shipped BiFCNet + random outer-edge point per side", "random",
        "shipped", paper=(85.13, 97.95, 57.0)),
    Row("V-regression", "V", "ResNet-18 regressing the two grasps from RGB-D", "regression",
        None, paper=(None, None, 61.0)),
    Row("B-circular", "beyond", "shipped BiFCNet + selection, circular F", "pipeline",
        "shipped", select={"flatness": "circular"}),
    Row("B-prob-0.5", "beyond", "shipped BiFCNet + selection, outer-edge prob >= 0.5",
        "pipeline", "shipped", pipeline={"min_outer_prob": 0.5}),
    Row("B-prob-0.8", "beyond", "shipped BiFCNet + selection, outer-edge prob >= 0.8",
        "pipeline", "shipped", pipeline={"min_outer_prob": 0.8}),
    # Session 7: on the 50 test frames (scenes 250-299 of the dataset, not the trials' scenes)
    # this gate, falling back to the ungated selection where it leaves a side without a grasp,
    # put 99 of 100 grasps within 3 px of the true outer edge (ungated 89); the two rows below
    # checked it in the trials (docs/experiments.md, session 7).
    Row("B-prob-0.9", "beyond", "shipped BiFCNet + selection, outer-edge prob >= 0.9",
        "pipeline", "shipped", pipeline={"min_outer_prob": 0.9}),
    Row("B-prob-0.9-fallback", "beyond", "shipped BiFCNet + selection, outer-edge prob >= 0.9, "
        "the whole mask where that leaves a side without a grasp (prob_fallback)", "pipeline",
        "shipped", pipeline={"min_outer_prob": 0.9, "prob_fallback": True}),
    # Session 8: on scenes 0-299 (cached masks, no trial) trimming the predicted bands' ends
    # before the gate put 239 of 295 pairs within 2 px of the true outer edge, against 227
    # for the gate alone; this row checks it in the trials.
    Row("B-tips", "beyond", "shipped BiFCNet + selection, band ends trimmed and outer-edge prob "
        ">= 0.9, falling back to the gate alone, then the whole mask (trim_outer_tips)",
        "pipeline", "shipped", pipeline={"min_outer_prob": 0.9, "trim_outer_tips": True,
                                         "prob_fallback": True}),
    Row("B-flip", "beyond", "shipped BiFCNet (masks averaged with the mirror image's) + selection",
        "pipeline", "shipped", flip=True),
    # Session 9: the two changes that each beat V-select on scenes 0-99 (B-flip 82 %, B-tips
    # 84 %, against 76 %), together.
    Row("B-flip-tips", "beyond", "shipped BiFCNet (masks averaged with the mirror image's) + "
        "selection, band ends trimmed and outer-edge prob >= 0.9 with the fallbacks", "pipeline",
        "shipped", pipeline={"min_outer_prob": 0.9, "trim_outer_tips": True,
                             "prob_fallback": True}, flip=True),
    Row("L-labels", "reference", "selection rule on the exact labels (no model)", "labels",
        None),
]
# Rows that switch on once graspsel.select has their option (the geometry core adds them this
# session; the keyword names follow its announced signature).
# min_separation: 70 px is the 25th percentile of the spacing of the rule's two grasps on the
# exact labels of the 245 training scenes with two grasps (5th 51, median 84 px), so it moves
# the closest quarter of pairs apart and leaves the rest.
MIN_SEPARATION_PX = 70
OPTION_ROWS: list[Row] = [
    Row("B-minsep-70", "beyond", f"shipped BiFCNet + selection, grasps >= {MIN_SEPARATION_PX} px "
        "apart (min_separation)", "pipeline", "shipped",
        select={"min_separation": MIN_SEPARATION_PX}, needs=("min_separation",)),
    Row("B-topk-second", "beyond", "shipped BiFCNet + selection, second-ranked grasp per side "
        "(top_k=2: the robot's IK rejected the first)", "pipeline", "shipped",
        select={"top_k": 2}, needs=("top_k",), pick=1),
]


def rows_by_name() -> dict[str, Row]:
    return {r.name: r for r in [*ROWS, *OPTION_ROWS]}


def select_has(option: str) -> bool:
    """Whether graspsel.select accepts the keyword ``option`` at all."""
    import graspsel

    try:
        graspsel.select(np.zeros((1, 1), np.uint8), np.zeros((1, 1), np.float32),
                        **{option: None})
    except TypeError as exc:
        return "unexpected keyword" not in str(exc)
    except ValueError:
        return True  # known; only the probe value was refused
    return True


# --- keys: what a result depends on ----------------------------------------------------------

def _sha(paths: Iterable[Path], n: int = 12) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:n]


def scene_key() -> str:
    """The scene generator's version: cached scenes are valid while it holds (the generator
    promises bit-identical scenes for one version)."""
    from graspsel.synth.scene import GENERATOR_VERSION

    return f"gen{GENERATOR_VERSION}"


def trial_key() -> str:
    """The physics a trial was scored under: the generator's version and the trial's
    reference version, which the simulator bumps whenever the trial or its reference pairs
    change. Lines scored under another key are stale (such rows must be rerun)."""
    from graspsel.sim.reference import REFERENCE_VERSION

    return f"{scene_key()}-ref{REFERENCE_VERSION}"


def source_hash() -> str:
    """A hash of the generator's and the trial's source files, kept in every line so that a
    change made without a version bump can still be found afterwards."""
    pkg = ROOT / "python" / "graspsel"
    return _sha(pkg / s for s in (*SCENE_SOURCES, *TRIAL_SOURCES))


def file_sha(path: Path) -> str:
    return _sha([path]) if path.is_file() else "missing"


# --- data ------------------------------------------------------------------------------------

def _link(src: Path, dst: Path) -> None:
    # lexists: a link whose scene is not generated yet (a dataset filled in later) is kept.
    if not os.path.lexists(dst):
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(os.path.relpath(src, dst.parent), dst)


def _extra_scenes(out: Path, seed: int, count: int, size: Sequence[int], workers: int,
                  log: Any) -> list[str]:
    """``count`` scenes of dataset ``seed`` in out/data/extra_seedSEED (generated when missing,
    resumable); their names."""
    src = out / "data" / f"extra_seed{seed}"
    names = [f"{i:06d}" for i in range(count)]
    if not all((src / "meta" / f"{n}.json").exists() for n in names):
        log(f"generating {count} scenes of seed {seed} into {src}")
        subprocess.run([sys.executable, "-m", "graspsel.cli", "synth", "--out", str(src),
                        "--count", str(count), "--seed", str(seed), "--size", str(size[0]),
                        str(size[1]), "--train-fraction", "1", "--workers", str(workers),
                        "--no-progress"], check=True)
    return names


def prepare_data(out: Path, base: Path = BASE_DATA, *, extra: bool = False,
                 more: Sequence[tuple[int, int]] = (), size: Sequence[int] = (480, 640),
                 workers: int = 1, log: Any = print) -> Path:
    """The experiments' dataset folder: links to ``base``'s frames with split files
    train150.txt (the first 150 training scenes), train.txt (all of base's), test.txt (base's),
    and with ``extra`` also EXTRA_COUNT scenes of dataset seed EXTRA_SEED (generated here,
    resumable) and train450.txt (base's 250 + those). Nothing is written into ``base``.

    Args:
        out: the experiments folder (data goes to out/data/).
        base: the lead's dataset.
        extra: also make the 450-image split.
        more: further (dataset seed, count) sets, generated and linked the same way, with a
            split trainN.txt of train450's scenes and theirs (the shipped model's stage 4:
            ``((5, 50),)``, train500.txt); implies ``extra``.
        size: image size of the extra scenes (base's).
        workers: processes generating extra scenes.
        log: progress lines.
    """
    from graspsel.io import atomic_write

    root = out / "data" / "experiments"
    train = (base / "train.txt").read_text().split()
    test = (base / "test.txt").read_text().split()
    for name in [*train, *test]:
        for sub, ext in (("rgb", "png"), ("depth", "png"), ("label", "png"), ("meta", "json")):
            _link(base / sub / f"{name}.{ext}", root / sub / f"{name}.{ext}")
    splits = {"train150": train[:150], "train": train, "test": test}
    names = list(train)
    for k, (seed, count) in enumerate(((EXTRA_SEED, EXTRA_COUNT), *more)
                                      if extra or more else ()):
        if seed == BASE_SEED or (k and seed == EXTRA_SEED):
            raise ValueError(f"more: dataset seed {seed} is already in the folder")
        src = out / "data" / f"extra_seed{seed}"
        for n in _extra_scenes(out, seed, count, size, workers, log):
            for sub, ext in (("rgb", "png"), ("depth", "png"), ("label", "png"),
                             ("meta", "json")):
                _link(src / sub / f"{n}.{ext}", root / sub / f"s{seed}_{n}.{ext}")
            names.append(f"s{seed}_{n}")
        splits[f"train{len(names)}"] = list(names)
    for split, split_names in splits.items():
        with atomic_write(root / f"{split}.txt", "w") as f:
            f.write("".join(f"{n}\n" for n in split_names))
    return root


# --- models ----------------------------------------------------------------------------------

def recipe_finished(key: str, out: Path) -> bool:
    """Whether RECIPES[key]'s run in out/models/KEY reached its schedule's last epoch."""
    import torch

    run = out / "models" / key
    last = run / "last.pt"
    if not last.exists() or not (run / "best.pt").exists():
        return False
    ck = torch.load(last, map_location="cpu", weights_only=True)
    return int(ck["epoch"]) >= int(ck["config"]["train"]["epochs"])


def train_recipe(key: str, out: Path, data: Path, log: Any = print) -> Path:
    """Train (or resume) RECIPES[key] with `graspsel train` into out/models/KEY; returns its
    best.pt. A finished run (last.pt at the schedule's end) is not touched."""
    recipe = RECIPES[key]
    run = out / "models" / key
    last, best = run / "last.pt", run / "best.pt"
    cmd = [sys.executable, "-m", "graspsel.cli", "train", "--config", str(ROOT / recipe.config),
           "--data", str(data), "--out", str(run), "--augment", recipe.augment,
           f"data.train_split={recipe.split}", "data.val_split=test", *recipe.overrides]
    if recipe_finished(key, out):
        return best
    if last.exists():
        cmd += ["--resume", str(last)]
    log(" ".join(cmd))
    subprocess.run(cmd, check=True)
    return best


def model_path(row: Row, out: Path, shipped: Path | None) -> Path | None:
    """The checkpoint a row's grasps come from (None for the exact labels)."""
    if row.grasps == "labels":
        return None
    if row.grasps == "regression":
        return out / "models" / "regression" / "last.pt"
    if row.model == "shipped":
        from graspsel.segmenter import default_weights_path

        return Path(shipped) if shipped else default_weights_path()
    return out / "models" / str(row.model) / "best.pt"


# The regression baseline's recipe (docs/experiments.md says why these sizes).
# (shift=0.15, 30 epochs was tried second; under this session's load an epoch took 6 minutes
# instead of 20-40 s, so it was stopped after one: docs/experiments.md.)
REGRESSION = {"epochs": 20, "batch_size": 8, "lr": 1e-3, "input_size": (120, 160),
              "shift": 0.0, "seed": 0}


def train_regression(out: Path, base: Path = BASE_DATA, log: Any = print) -> Path:
    """Train (or resume) the regression baseline on base's training scenes."""
    from benchmarks.baselines.grasp_regression import train_regressor

    train = (base / "train.txt").read_text().split()
    test = (base / "test.txt").read_text().split()
    return train_regressor(base, out / "models" / "regression", train_names=train,
                           val_names=test, threads=1, log=log, **REGRESSION)


def _metrics_cache(ckpt: Path, out: Path, flip: bool) -> Path:
    return out / "segmentation" / f"{file_sha(ckpt)}{'-flip' if flip else ''}.json"


def segmentation_metrics(ckpt: Path, data: Path, out: Path, flip: bool = False
                         ) -> dict[str, Any]:
    """mIoU, PA and per-class IoU of a checkpoint on data's test split, as `graspsel eval
    [--flip]` scores it (``graspsel.train.loop.evaluate_checkpoint``), cached per checkpoint
    hash."""
    from graspsel.io import write_json

    cache = _metrics_cache(ckpt, out, flip)
    if cache.exists():
        return json.loads(cache.read_text())
    from graspsel.train.loop import evaluate_checkpoint

    metrics, _, _, frames = evaluate_checkpoint(ckpt, data, "test", device="cpu", flip=flip)
    metrics.update(frames=frames, checkpoint=str(ckpt), data=str(data))
    write_json(cache, metrics)
    return metrics


# --- scenes, segmentations, trials -----------------------------------------------------------

def load_scene(index: int, size: Sequence[int], cache: Path | None, drape_steps: int = 90):
    """Held-out trial scene ``index`` (trial_eval's stream), from the cache when there."""
    from graspsel.io import atomic_write
    from graspsel.synth.dataset import scene_seed
    from graspsel.synth.scene import generate_scene

    seed = scene_seed(EVAL_DATASET_SEED, index)
    path = None
    if cache is not None:
        path = cache / scene_key() / f"{seed}_{size[0]}x{size[1]}_{drape_steps}.pkl.z"
        if path.exists():
            # Our own cache of our own scenes (a local speed-up, never shipped or shared).
            return pickle.loads(zlib.decompress(path.read_bytes()))
    scene = generate_scene(seed, size=(int(size[0]), int(size[1])), drape_steps=drape_steps)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "wb") as f:
            f.write(zlib.compress(pickle.dumps(scene, protocol=5), 1))
    return scene


class CachedSegmenter:
    """A segmenter whose masks and probabilities are kept on disk per scene, so that every row
    on the same model segments each scene once. ``Pipeline`` calls it like a Segmenter."""

    def __init__(self, segmenter: Any, folder: Path) -> None:
        self.segmenter = segmenter
        self.folder = folder
        self.num_classes = getattr(segmenter, "num_classes", None)
        self.module = getattr(segmenter, "module", None)
        self.scene = ""
        self.seconds = None

    def predict(self, rgb, depth, *, return_probs=False):
        path = self.folder / f"{self.scene}.npz"
        if path.exists():
            with np.load(path) as z:
                mask, probs = z["mask"], z["probs"].astype(np.float32)
            self.seconds = None
        else:
            t = time.perf_counter()
            mask, probs = self.segmenter.predict(rgb, depth, return_probs=True)
            self.seconds = time.perf_counter() - t
            from graspsel.io import atomic_write

            path.parent.mkdir(parents=True, exist_ok=True)
            # The row that segments a scene first gets what the file gives the rows after it:
            # a gate such as min_outer_prob=0.9 would otherwise decide the pixels near 0.9 by
            # which row ran first.
            stored = probs.astype(np.float16)
            with atomic_write(path, "wb") as f:
                np.savez_compressed(f, mask=mask, probs=stored)
            probs = stored.astype(np.float32)
        return (mask, probs) if return_probs else mask


_WORKER: dict[str, Any] = {}


def _segmenter(ckpt: Path, out: Path, flip: bool = False) -> CachedSegmenter:
    key = f"seg:{ckpt}:{flip}"
    if key not in _WORKER:
        from graspsel.segmenter import Segmenter

        seg = Segmenter.from_checkpoint(ckpt, device="cpu", flip=flip)
        folder = out / "masks" / (file_sha(ckpt) + ("-flip" if flip else ""))
        _WORKER[key] = CachedSegmenter(seg, folder)
    return _WORKER[key]


def _regressor(ckpt: Path) -> Any:
    key = f"reg:{ckpt}"
    if key not in _WORKER:
        from benchmarks.baselines.grasp_regression import load_regressor

        _WORKER[key] = load_regressor(ckpt)
    return _WORKER[key]


def _tuples(grasps: Sequence[Any]) -> list[list[float]]:
    return [[float(g.pixel[0]), float(g.pixel[1]), *map(float, g.direction)] for g in grasps]


def _ranked(selection: Any, pick: int) -> list[Any]:
    """The selection's grasps, or with ``pick`` > 0 per side the candidate of that rank
    (``Selection.candidates(side)``, top_k ranked; a side with fewer gives no grasp)."""
    if pick == 0:
        return list(selection.grasps)
    out = []
    for side in ("left", "right"):
        ranked = list(selection.candidates(side))
        if len(ranked) > pick:
            out.append(ranked[pick])
    return out


def row_grasps(row: Row, scene: Any, ckpt: Path | None, out: Path) -> tuple[list[Any], dict]:
    """A row's grasps on one scene (Grasp objects or (u, v, du, dv) tuples) and notes."""
    import graspsel

    info: dict[str, Any] = {}
    seed = int(scene.params.seed)
    if row.grasps == "labels":
        sel = graspsel.select_report(scene.label, scene.depth, camera=scene.camera,
                                     T_base_camera=scene.T_base_camera, **row.select)
        return _ranked(sel, row.pick), info
    if row.grasps == "regression":
        from graspsel.models.regressor import regressed_grasps

        depth_m = scene.depth.astype(np.float32) * np.float32(0.001)
        return regressed_grasps(_regressor(ckpt), scene.rgb, depth_m, camera=scene.camera,
                                T_base_camera=scene.T_base_camera), info
    seg = _segmenter(ckpt, out, row.flip)
    seg.scene = f"{seed}_{scene.label.shape[0]}x{scene.label.shape[1]}"
    if row.grasps == "random":
        mask = seg.predict(scene.rgb, scene.depth.astype(np.float32) * np.float32(0.001))
        from graspsel.labels import OUTER_EDGE

        rng = np.random.default_rng([seed, 1])
        g = random_grasps(SimpleNamespace(label=mask, depth=scene.depth), rng, (OUTER_EDGE,))
        info["segment_seconds"] = seg.seconds
        return g or [], info
    pipe = graspsel.Pipeline(seg, camera=scene.camera, T_base_camera=scene.T_base_camera,
                             **row.pipeline, **row.select)
    result = pipe.grasps(scene.rgb, scene.depth)
    info.update(note=result.note, dropped_outer=result.dropped_outer,
                fell_back=result.fell_back,
                select_seconds=result.timings["select"], segment_seconds=seg.seconds)
    return (result.grasps if row.pick == 0 else _ranked(result.selection, row.pick)), info


def cached_reference(seed: int, size: Sequence[int], cache: Path | None,
                     trial_kwargs: Mapping[str, Any] | None = None) -> tuple[bool, Any]:
    """(found, reference coverage) of a scene from the reference cache, without computing:
    found is False where the cache has no entry of the current reference version."""
    from graspsel.sim.reference import REFERENCE_VERSION

    if cache is None:
        return False, None
    path = Path(cache) / f"{seed}_{size[0]}x{size[1]}.json"
    if not path.exists():
        return False, None
    key = json.loads(path.read_text()).get("key", {})
    kw = dict(trial_kwargs or {})
    if key.get("version") != REFERENCE_VERSION or key.get("trial_kwargs") != \
            {k: kw[k] for k in sorted(kw)}:
        return False, None
    return True, json.loads(path.read_text())["coverage"]


def run_trials(rows: Sequence[Row], index: int, *, size: Sequence[int], out: Path,
               ckpts: Mapping[str, Path | None], reference_cache: Path | None,
               drape_steps: int = 90, trial_kwargs: Mapping[str, Any] | None = None,
               compute_references: bool = True) -> dict[str, dict]:
    """Every given row's trial on held-out scene ``index``: {row name: JSON line}.

    Without ``compute_references`` a scene the reference cache lacks is scored without its
    reference (``reference_pending``); the summary looks it up again later (the coverage is
    in the line), so the trial evaluation that fills the cache need not be waited for.
    """
    from graspsel.sim import trial
    from graspsel.sim.reference import scene_reference

    kw = dict(trial_kwargs or {})
    t0 = time.perf_counter()
    scene = load_scene(index, size, out / "scenes", drape_steps)
    seed = int(scene.params.seed)
    found, coverage = cached_reference(seed, size, reference_cache, kw)
    pending = False
    if not found:
        if compute_references:
            coverage = scene_reference(scene, reference_cache, **kw)["coverage"]
        else:
            pending = True
    ref = {"coverage": coverage}
    common = {"index": index, "seed": seed, "sources": source_hash(),
              "reference_coverage": ref["coverage"], "reference_pending": pending,
              "scene_seconds": time.perf_counter() - t0}
    lines = {}
    for row in rows:
        t1 = time.perf_counter()
        grasps, info = row_grasps(row, scene, ckpts[row.name], out)
        line = {**common, **info}
        if len(grasps) != 2:
            line["trial"] = {"success": False, "failure": "no grasps",
                             "grasps_found": len(grasps)}
        else:
            r = trial(scene, grasps, reference_coverage=ref["coverage"], **kw).to_dict()
            r.pop("grasp_points", None)
            line["trial"] = r
            line["grasps"] = grasps if isinstance(grasps[0], (tuple, list)) else _tuples(grasps)
            line["grasps"] = [list(map(float, g)) for g in line["grasps"]]
        line["seconds"] = time.perf_counter() - t1
        lines[row.name] = line
    return lines


def row_identity(row: Row, ckpt: Path | None, trials: str, size: Sequence[int],
                 trial_kwargs: Mapping[str, Any] | None) -> str:
    """What a row's trial lines depend on: its spec, its model's bytes, the physics, the size;
    a line with another identity is stale and is scored again."""
    return _identity(row, file_sha(ckpt) if ckpt else None, trials, size, trial_kwargs)


def _identity(row: Row, model_sha: str | None, trials: str, size: Sequence[int],
              trial_kwargs: Mapping[str, Any] | None) -> str:
    spec = {"grasps": row.grasps, "select": dict(row.select), "pipeline": dict(row.pipeline),
            "pick": row.pick, "model": model_sha, "physics": trials,
            "size": list(size), "trial_kwargs": dict(trial_kwargs or {})}
    if row.flip:  # only then, so that the other rows' lines keep their identities
        spec["flip"] = True
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]


def read_lines(path: Path, identity: str) -> dict[int, dict]:
    """A row's current trial lines by scene index (stale and torn lines ignored)."""
    found: dict[int, dict] = {}
    if not path.exists():
        return found
    for text in path.read_text().splitlines():
        try:
            line = json.loads(text)
        except json.JSONDecodeError:
            continue  # a line cut by a kill mid-write; that scene is run again
        if line.get("identity") == identity:
            found[int(line["index"])] = line
    return found


# --- the record: what the docs' table was made from, committed --------------------------------

# Per trial, what the summaries and the pairings read (the rest of a line stays in out/).
_RECORD_LINE = ("index", "seed", "identity", "sources", "reference_coverage",
                "reference_pending", "segment_seconds", "select_seconds", "note", "grasps")
_RECORD_TRIAL = ("success", "failure", "coverage", "quality", "held", "off_hanger", "unfolded",
                 "settled", "jaw", "slipped", "stuck")


def write_record(row: Row, lines: Mapping[int, dict], *, model_sha: str | None, physics: str,
                 size: Sequence[int], trial_kwargs: Mapping[str, Any] | None,
                 segmentation: Mapping[str, Any] | None, folder: Path) -> Path:
    """Keep a row's current trial lines (compacted) in ``folder``/ROW.jsonl, beside the docs:
    a header line (the row, its model's hash, physics, size, identity, date, segmentation
    scores), then one line per trial.

    out/ is a machine's scratch space and is lost with it; the record is small and committed,
    so that the table in docs/experiments.md can be rebuilt, and new rows paired with old ones,
    in a checkout that has neither the old trained models nor their trials. Written with the
    table (``--write-docs``).
    """
    from graspsel.io import atomic_write, dumps

    header = {"row": row.name, "model_sha": model_sha, "physics": physics, "size": list(size),
              "identity": _identity(row, model_sha, physics, size, trial_kwargs),
              "recorded": time.strftime("%Y-%m-%d", time.gmtime()),
              "segmentation": segmentation}
    text = [dumps(header, indent=None)]
    for i in sorted(lines):
        ln = lines[i]
        c = {k: ln[k] for k in _RECORD_LINE if k in ln}
        c["trial"] = {k: ln["trial"][k] for k in _RECORD_TRIAL if k in ln["trial"]}
        text.append(dumps(c, indent=None))
    path = folder / f"{row.name}.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        f.write("\n".join(text) + "\n")
    return path


def read_record(row: Row, ckpt: Path | None, physics: str, size: Sequence[int],
                trial_kwargs: Mapping[str, Any] | None, folder: Path | None
                ) -> tuple[dict[int, dict], dict | None]:
    """A row's recorded lines by scene index and the record's header, or ({}, None) where
    there is none or it is stale: another physics, size, trial options or row spec, or, where
    this checkout has the row's model, other model bytes. A model this checkout lacks (a
    trained row's, out/ being gone) is taken to be the recorded one: its hash is in the
    record."""
    path = None if folder is None else Path(folder) / f"{row.name}.jsonl"
    if path is None or not path.exists():
        return {}, None
    header, *rest = (json.loads(t) for t in path.read_text().splitlines() if t.strip())
    if ckpt is not None and ckpt.exists() and file_sha(ckpt) != header["model_sha"]:
        return {}, None
    ident = _identity(row, header["model_sha"], physics, size, trial_kwargs)
    if header.get("identity") != ident:
        return {}, None
    return {int(ln["index"]): ln for ln in rest if ln.get("identity") == ident}, header


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def _task(args: tuple) -> tuple[int, dict[str, dict]]:
    rows, index, kwargs = args
    return index, run_trials(rows, index, **kwargs)


def run_rows(rows: Sequence[Row], *, trials: int, size: Sequence[int], out: Path,
             ckpts: Mapping[str, Path | None], reference_cache: Path | None, workers: int = 1,
             drape_steps: int = 90, trial_kwargs: Mapping[str, Any] | None = None,
             compute_references: bool = True, log: Any = print) -> None:
    """Run the missing trials of ``rows`` on scenes 0..trials-1, appending one JSON line per
    trial to out/rows/ROW/trials.jsonl as each scene finishes (a killed run resumes)."""
    from graspsel.io import dumps

    physics = trial_key()
    ids = {r.name: row_identity(r, ckpts[r.name], physics, size, trial_kwargs) for r in rows}
    done = {r.name: read_lines(out / "rows" / r.name / "trials.jsonl", ids[r.name])
            for r in rows}
    todo = []
    for i in range(trials):
        missing = tuple(r for r in rows if i not in done[r.name])
        if missing:
            todo.append((missing, i, dict(size=tuple(size), out=out, ckpts=dict(ckpts),
                                          reference_cache=reference_cache,
                                          drape_steps=drape_steps,
                                          trial_kwargs=trial_kwargs,
                                          compute_references=compute_references)))
    log(f"{len(todo)} scenes to run for {', '.join(r.name for r in rows)}")
    if not todo:
        return
    if workers > 1:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(workers, _init_worker, (1,))
        results = pool.imap_unordered(_task, todo)
    else:
        pool, results = None, map(_task, todo)
    try:
        for index, lines in results:
            for name, line in lines.items():
                line["identity"] = ids[name]
                path = out / "rows" / name / "trials.jsonl"
                path.parent.mkdir(parents=True, exist_ok=True)
                with open(path, "a") as f:
                    f.write(dumps(line, indent=None) + "\n")
            log(f"scene {index}: " + ", ".join(
                f"{n} {'ok' if ln['trial']['success'] else ln['trial']['failure']}"
                for n, ln in lines.items()))
    finally:
        if pool is not None:
            pool.terminate()


# --- summaries, table, plot ------------------------------------------------------------------

def _rate(flags: Sequence[bool]) -> dict[str, Any]:
    k, n = int(sum(flags)), len(flags)
    return {"rate": k / n if n else None, "k": k, "n": n, "ci95": wilson(k, n)}


def summarise_row(lines: Mapping[int, dict], trials: int,
                  references: Mapping[int, tuple[bool, Any]] | None = None,
                  first: int = 0) -> dict[str, Any]:
    """Success and well-unfolded rates (Wilson 95 % intervals) over scenes first..trials-1.

    Args:
        lines: the row's trial lines by scene index.
        trials: scenes counted (first..trials-1).
        references: (found, coverage) per scene index for lines scored while their reference
            was pending; a scene still without one is left out of the well-unfolded rates.
    """
    got = [lines[i] for i in sorted(lines) if first <= i < trials]
    ts = [ln["trial"] for ln in got]
    known = []
    for ln in got:
        if ln.get("reference_pending"):
            known.append((references or {}).get(int(ln["index"]), (False, None)))
        else:
            known.append((True, ln["reference_coverage"]))
    wu = [(t, ref) for t, (ok, ref) in zip(ts, known) if ok]
    fails: dict[str, int] = {}
    for t in ts:
        if not t["success"]:
            fails[t["failure"]] = fails.get(t["failure"], 0) + 1
    seg = [ln["segment_seconds"] for ln in got if ln.get("segment_seconds")]
    sel = [ln["select_seconds"] for ln in got if ln.get("select_seconds") is not None]
    return {
        "n": len(got),
        "success": _rate([t["success"] for t in ts]),
        "well_unfolded": {str(th): _rate([_well(t, th, r) for t, r in wu])
                          for th in THRESHOLDS},
        "two_grasps": _rate([t.get("failure") != "no grasps" for t in ts]),
        "coverage_median_of_successes": float(np.median(
            [t["coverage"] for t in ts if t["success"]])) if any(t["success"] for t in ts)
        else None,
        "failures": fails,
        "segment_seconds_median": float(np.median(seg)) if seg else None,
        "select_seconds_median": float(np.median(sel)) if sel else None,
        # Lines scored by other sources of the same versions (see source_hash).
        "lines_from_other_sources": sum(ln.get("sources") != source_hash() for ln in got),
    }


def shared_references(lines: Iterable[Mapping[str, Any]], out: Path, record: Path | None,
                      size: Sequence[int], ckpts: Mapping[str, Path | None],
                      trial_kwargs: Mapping[str, Any] | None = None) -> dict[int, Any]:
    """Reference coverage by scene seed, from every current trial line that has one: ``lines``
    and every row's lines in out/ or the record. A scene's reference is the best coverage of
    a fixed set of collar pairs in that scene (graspsel.sim.reference): it depends on the
    scene, the physics and the trial options, never on the row, and a line is only current
    (row_lines) when those three are this checkout's. So a row scored while the reference
    cache was away (a new machine) takes the references another row's lines recorded."""
    seen: list[Mapping[str, Any]] = list(lines)
    for row in rows_by_name().values():
        got, _ = row_lines(row, ckpts.get(row.name), out, record, size, trial_kwargs)
        seen.extend(got.values())
    return {int(ln["seed"]): ln["reference_coverage"] for ln in seen
            if not ln.get("reference_pending")}


def fill_references(lines: dict[int, dict], size: Sequence[int], cache: Path | None,
                    trial_kwargs: Mapping[str, Any] | None = None,
                    shared: Mapping[int, Any] | None = None
                    ) -> dict[int, tuple[bool, Any]]:
    """Look up the references of ``lines`` scored while theirs was pending: a line whose
    reference has been cached since, or that ``shared`` (seed -> coverage, shared_references)
    has, gets it (in place); returns (found, coverage) per such scene index."""
    shared = shared or {}
    refs = {i: ((True, shared[int(ln["seed"])]) if int(ln["seed"]) in shared
                else cached_reference(ln["seed"], size, cache, trial_kwargs))
            for i, ln in lines.items() if ln.get("reference_pending")}
    for i, (ok, cov) in refs.items():
        if ok:  # filled in since: the line's own figures use it from now on
            lines[i] = {**lines[i], "reference_pending": False, "reference_coverage": cov}
    return refs


def row_lines(row: Row, ckpt: Path | None, out: Path, record: Path | None,
              size: Sequence[int], trial_kwargs: Mapping[str, Any] | None = None
              ) -> tuple[dict[int, dict], dict | None]:
    """A row's current trial lines by scene index: out/'s when it has any, else the
    committed record's (with the record's header; None for out/'s lines)."""
    physics = trial_key()
    ident = row_identity(row, ckpt, physics, size, trial_kwargs)
    lines = read_lines(out / "rows" / row.name / "trials.jsonl", ident)
    if lines:
        return lines, None
    return read_record(row, ckpt, physics, size, trial_kwargs, record)


def summarise(rows: Sequence[Row], *, trials: int, size: Sequence[int], out: Path,
              ckpts: Mapping[str, Path | None], seg: Mapping[str, dict | None],
              trial_kwargs: Mapping[str, Any] | None = None,
              reference_cache: Path | None = None,
              record: Path | None = None, first: int = 0) -> dict[str, Any]:
    """Every row's figures over scenes first..trials-1 (rows without current trials: n = 0,
    "not run").

    A row's lines come from out/ (``out``/rows/ROW/trials.jsonl); a row with none there is
    taken from the committed ``record`` (see write_record) when it has current ones, and its
    summary says when they were recorded (``recorded``; None for lines of out/).
    """
    physics = trial_key()
    by_name = rows_by_name()
    lines: dict[str, dict[int, dict]] = {}
    result: dict[str, Any] = {"trials": trials, "first_scene": first, "size": list(size),
                              "physics": physics,
                              "eval_dataset_seed": EVAL_DATASET_SEED, "rows": {}}
    loaded = {}
    for row in rows:
        src = by_name[row.same_as] if row.same_as else row
        loaded[row.name] = row_lines(src, ckpts.get(src.name), out, record, size, trial_kwargs)
    shared = shared_references([ln for got, _ in loaded.values() for ln in got.values()],
                               out, record, size, ckpts, trial_kwargs)
    for row in rows:
        src = by_name[row.same_as] if row.same_as else row
        lines[row.name], rec = loaded[row.name]
        recorded = rec["recorded"] if rec and lines[row.name] else None
        refs = fill_references(lines[row.name], size, reference_cache, trial_kwargs, shared)
        s = summarise_row(lines[row.name], trials, refs, first)
        segm = seg.get(row.name) or (rec["segmentation"] if recorded else None)
        s.update(table=row.table, label=row.label, paper=row.paper, model=row.model,
                 checkpoint=str(ckpts.get(src.name)) if ckpts.get(src.name) else None,
                 segmentation=segm, same_as=row.same_as, recorded=recorded,
                 available=all(select_has(o) for o in row.needs))
        result["rows"][row.name] = s
    paired = {}
    for base in ("V-select", "III-150-adversarial"):
        if base not in lines:
            continue
        for name in lines:
            if name == base or not lines[name] or not lines[base]:
                continue
            common = sorted(set(lines[base]) & set(lines[name]))
            common = [i for i in common if first <= i < trials]
            if not common:
                continue
            a = [lines[base][i] for i in common]
            b = [lines[name][i] for i in common]
            paired[f"{base} vs {name}"] = {
                "n": len(common),
                "success": mcnemar([x["trial"]["success"] for x in a],
                                   [x["trial"]["success"] for x in b]),
                "well_unfolded_0.9": mcnemar(
                    [_well(x["trial"], 0.9, x["reference_coverage"]) for x, y in zip(a, b)
                     if not (x.get("reference_pending") or y.get("reference_pending"))],
                    [_well(y["trial"], 0.9, y["reference_coverage"]) for x, y in zip(a, b)
                     if not (x.get("reference_pending") or y.get("reference_pending"))]),
            }
    result["paired"] = paired
    return result


def _pct(rate: Mapping[str, Any]) -> str:
    if not rate["n"]:
        return "not run"
    lo, hi = rate["ci95"]
    return f"{100 * rate['rate']:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]"


def markdown_table(summary: Mapping[str, Any]) -> str:
    """The rows as one Markdown table, the paper's figures beside ours."""
    head = ("| table | row | mIoU (paper) | PA (paper) | success, 95 % interval (paper) | "
            "well unfolded 0.8 / 0.9 / 0.95 | n |\n"
            "| --- | --- | --- | --- | --- | --- | --- |\n")
    out = []
    for s in summary["rows"].values():
        paper = s["paper"] or (None, None, None)
        segm = s["segmentation"]

        def fig(ours: float | None, theirs: float | None) -> str:
            a = "/" if ours is None else f"{100 * ours:.1f} %"
            b = "" if theirs is None else f" ({theirs:g} %)"
            return a + b

        miou = fig(segm["miou"] if segm else None, paper[0])
        pa = fig(segm["pixel_accuracy"] if segm else None, paper[1])
        if s["n"] == 0:
            why = "not run" if s["available"] else "not run (option not in select yet)"
            success = why + ("" if paper[2] is None else f" ({paper[2]:g} %)")
            well = "not run"
        else:
            success = _pct(s["success"]) + ("" if paper[2] is None else f" ({paper[2]:g} %)")
            well = " / ".join(_pct(s["well_unfolded"][str(t)]).split(" [")[0]
                              for t in THRESHOLDS)
            well += f" ({_pct(s['well_unfolded']['0.9'])} at 0.9"
            wn = s["well_unfolded"]["0.9"]["n"]
            well += ")" if wn == s["n"] else f"; n={wn} with a reference so far)"
        if segm is None and s["model"] not in (None,) and s["n"] == 0:
            miou = "not run" + ("" if paper[0] is None else f" ({paper[0]:g} %)")
            pa = "not run" + ("" if paper[1] is None else f" ({paper[1]:g} %)")
        n = f"{s['n']}" + (f" (recorded {s['recorded']})" if s.get("recorded") else "")
        out.append(f"| {s['table']} | {s['label']} | {miou} | {pa} | {success} | {well} | "
                   f"{n} |")
    return head + "\n".join(out) + "\n"


EARLIER = "earlier table; neither its model nor its trials are in this checkout"


def keep_earlier_rows(table: str, old: str) -> str:
    """``table`` with each row that has no trials (n = 0) replaced by the same row of the
    ``old`` table where that one had trials, marked as such in its n column: a checkout that
    lost out/ (a new machine) and has no record of a row keeps the figures the docs showed
    rather than printing "not run" over them. The row's words stay in the docs' text."""
    def cells(line: str) -> list[str]:
        return [c.strip() for c in line.strip().strip("|").split("|")]

    earlier = {}
    for line in old.splitlines():
        c = cells(line)
        if line.startswith("| ") and len(c) == 7 and c[6][:1].isdigit() and c[6][0] != "0":
            earlier[(c[0], c[1])] = c
    out = []
    for line in table.splitlines():
        c = cells(line)
        if line.startswith("| ") and len(c) == 7 and c[6] == "0" and (c[0], c[1]) in earlier:
            e = earlier[(c[0], c[1])]
            n = e[6].split(" ")[0]
            line = "| " + " | ".join([*e[:6], f"{n} ({EARLIER})"]) + " |"
        out.append(line)
    return "\n".join(out) + "\n"


def plot(summary: Mapping[str, Any], path: Path) -> Path | None:
    """Success and well-unfolded (0.9) per row that ran, with 95 % intervals, and the paper's
    success as a cross (OpenCV only, as graspsel's training plots); None when no row ran."""
    import cv2

    from graspsel.io import atomic_write

    rows = [(n, s) for n, s in summary["rows"].items() if s["n"]]
    if not rows:
        return None
    left, right, top, row_h = 330, 30, 50, 34
    width, height = 1000, top + row_h * len(rows) + 60
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1 = left, width - right

    def x(pct: float) -> int:
        return round(x0 + (x1 - x0) * pct / 100)

    font = cv2.FONT_HERSHEY_SIMPLEX
    for pct in range(0, 101, 10):
        cv2.line(img, (x(pct), top - 10), (x(pct), height - 45), (225, 225, 225), 1)
        cv2.putText(img, f"{pct}", (x(pct) - 10, height - 28), font, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    cv2.putText(img, "% of trials (95 % Wilson interval)", (x0 + 180, height - 8), font, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)
    legend = (("success", (200, 90, 20)), ("well unfolded (0.9)", (40, 150, 40)),
              ("paper's success (robot)", (0, 0, 0)))
    for k, (text, colour) in enumerate(legend):
        cx = x0 + 20 + 220 * k
        cv2.circle(img, (cx, 20), 5, colour, -1, cv2.LINE_AA)
        cv2.putText(img, text, (cx + 12, 25), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (name, s) in enumerate(rows):
        y = top + row_h * i + row_h // 2
        cv2.putText(img, f"{s['table']}: {name} (n={s['n']})", (10, y + 5), font, 0.5,
                    (0, 0, 0), 1, cv2.LINE_AA)
        for dy, rate, colour in ((-6, s["success"], (200, 90, 20)),
                                 (6, s["well_unfolded"]["0.9"], (40, 150, 40))):
            if not rate["n"]:
                continue  # e.g. well unfolded without the scenes' references: nothing to draw
            lo, hi = rate["ci95"]
            cv2.line(img, (x(100 * lo), y + dy), (x(100 * hi), y + dy), colour, 2, cv2.LINE_AA)
            cv2.circle(img, (x(100 * rate["rate"]), y + dy), 5, colour, -1, cv2.LINE_AA)
        if s["paper"]:
            px = x(s["paper"][2])
            cv2.line(img, (px - 5, y - 11), (px + 5, y - 1), (0, 0, 0), 2, cv2.LINE_AA)
            cv2.line(img, (px - 5, y - 1), (px + 5, y - 11), (0, 0, 0), 2, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    with atomic_write(path) as f:
        f.write(buf.tobytes())
    return path


def write_docs(summary: Mapping[str, Any], doc: Path, img: Path, command: str) -> None:
    """Put the table (and the command that made it) between the markers of ``doc``."""
    from graspsel.io import atomic_write

    start, end = "<!-- experiments:table -->", "<!-- /experiments:table -->"
    text = doc.read_text()
    if start not in text or end not in text:
        raise ValueError(f"{doc}: lacks the {start} ... {end} markers")
    body = (f"{start}\n\nMade by `{command}` on "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} (physics {summary['physics']},"
            f" scenes {summary['size'][0]}x{summary['size'][1]}, held-out stream "
            f"{summary['eval_dataset_seed']}, up to {summary['trials']} trials a row).\n\n"
            + keep_earlier_rows(markdown_table(summary), text[text.index(start):text.index(end)])
            + "\n" + f"![rows]({os.path.relpath(img, doc.parent)})\n\n"
            + end)
    new = text[:text.index(start)] + body + text[text.index(end) + len(end):]
    with atomic_write(doc, "w") as f:
        f.write(new)


# --- command line ----------------------------------------------------------------------------

def pick_rows(names: Sequence[str]) -> list[Row]:
    """Rows by name, or by table ("III", "IV", "V", "beyond", "reference", "all")."""
    every = [*ROWS, *OPTION_ROWS]
    chosen: list[Row] = []
    for n in names:
        match = [r for r in every if n in (r.name, r.table, "all")]
        if not match:
            raise SystemExit(f"experiments: error: --rows: no row or table {n!r}; rows: "
                             + ", ".join(r.name for r in every))
        chosen += [r for r in match if r not in chosen]
    return chosen


def _seed_count(text: str) -> tuple[int, int]:
    try:
        seed, count = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SEED:COUNT, got {text!r}") from None
    if count < 1:
        raise argparse.ArgumentTypeError(f"COUNT must be at least 1, got {count}")
    return seed, count


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=["V", "beyond", "reference"],
                    help="row names or tables (III, IV, V, beyond, reference, all)")
    ap.add_argument("--trials", type=int, default=100, help="held-out scenes per row")
    ap.add_argument("--first-scene", type=int, default=0,
                    help="summarise scenes FIRST..trials-1 only (e.g. a confirmation on scenes "
                    "no earlier decision saw); the runs still fill 0..trials-1")
    ap.add_argument("--size", type=int, nargs=2, default=(480, 640))
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "experiments")
    ap.add_argument("--checkpoint", type=Path, help="the shipped model's rows use this "
                    "checkpoint instead of Segmenter.default()")
    ap.add_argument("--reference-cache", type=Path, default=REFERENCE_CACHE)
    ap.add_argument("--compute-references", action="store_true",
                    help="run a scene's reference pairs when the cache lacks them (default: "
                    "score without and look the reference up again at summary time)")
    ap.add_argument("--workers", type=int, default=1, help="processes for the trials")
    ap.add_argument("--train", action="store_true",
                    help="train the recipes' models that are missing (Tables III, IV: hours)")
    ap.add_argument("--no-regression-training", action="store_true",
                    help="do not train the regression baseline when its model is missing")
    ap.add_argument("--summary-only", action="store_true", help="run nothing, summarise")
    ap.add_argument("--scenes-only", action="store_true",
                    help="only generate and cache the held-out scenes 0..trials-1")
    ap.add_argument("--data-only", action="store_true",
                    help="only link the experiments' dataset folder (generating the 200 extra "
                    "scenes of the 450-image split) and print its path")
    ap.add_argument("--extra-seed", type=_seed_count, action="append", default=[],
                    metavar="SEED:COUNT", help="with --data-only: also COUNT scenes of dataset "
                    "SEED and the split of the 450 and those (5:50: the shipped model's "
                    "stage 4, train500.txt)")
    ap.add_argument("--write-docs", action="store_true",
                    help="write the table into docs/experiments.md, the plot to docs/img/ and "
                    "each row's trial lines from out/ into the record (--record)")
    ap.add_argument("--record", type=Path, default=RECORD,
                    help="the committed record of the table's trials, read for rows that "
                    "out/ lacks (default %(default)s)")
    args = ap.parse_args(argv)
    if not 0 <= args.first_scene < args.trials:
        ap.error(f"--first-scene must be in 0..{args.trials - 1} (--trials), got "
                 f"{args.first_scene}")
    if args.first_scene and args.write_docs:
        ap.error("--first-scene: the docs' table counts every scene from 0; summarise a "
                 "range without --write-docs")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rows = pick_rows(args.rows)

    def log(line: str) -> None:
        print(f"{time.strftime('%H:%M:%S')} {line}", file=sys.stderr, flush=True)

    if args.data_only:
        print(prepare_data(out, extra=True, more=args.extra_seed, size=args.size,
                           workers=args.workers, log=log))
        return 0
    if args.scenes_only:
        for i in range(args.trials):
            load_scene(i, args.size, out / "scenes")
            log(f"scene {i} cached")
        return 0

    data = None
    # A summary reads lines, records and cached scores only: it needs no dataset (out/ may
    # lack one, as on a new machine).
    if any(r.model in RECIPES for r in rows) and not args.summary_only:
        need_extra = args.train and any(RECIPES[r.model].split == "train450" for r in rows
                                        if r.model in RECIPES)
        data = prepare_data(out, extra=need_extra, size=args.size, workers=args.workers,
                            log=log)
    ckpts: dict[str, Path | None] = {r.name: model_path(r, out, args.checkpoint)
                                     for r in [*ROWS, *OPTION_ROWS]}
    runnable, seg = [], {}
    for row in rows:
        ckpt = ckpts[row.name]
        if not args.summary_only and row.same_as is None:
            # Not `ckpt.exists()`: best.pt is written from the first evaluation on, so a run
            # stopped half-way has one; train_recipe resumes it (and returns at once when the
            # schedule is finished).
            if row.model in RECIPES and args.train:
                train_recipe(row.model, out, data, log)
            if row.grasps == "regression" and not ckpt.exists() and \
                    not args.no_regression_training:
                train_regression(out, log=log)
        # A half-trained model's masks would be scored as the row's: wait for it.
        trained = row.model not in RECIPES or recipe_finished(row.model, out)
        if ckpt is not None and row.grasps != "regression" and ckpt.exists() and trained:
            eval_data = data if row.model in RECIPES else BASE_DATA
            seg[row.name] = (segmentation_metrics(ckpt, eval_data, out, row.flip)
                             if not args.summary_only
                             else _cached_metrics(ckpt, out, row.flip))
        ok = ckpt is None or (ckpt.exists() and trained)
        if row.same_as is None and ok and all(select_has(o) for o in row.needs):
            runnable.append(row)
        elif row.same_as is None:
            why = f"no trained model {ckpt}" if not ok else "option missing"
            log(f"{row.name}: not run ({why})")
    if not args.summary_only and runnable:
        run_rows(runnable, trials=args.trials, size=args.size, out=out, ckpts=ckpts,
                 reference_cache=args.reference_cache, workers=args.workers,
                 compute_references=args.compute_references, log=log)
    summary = summarise(rows, trials=args.trials, size=args.size, out=out, ckpts=ckpts,
                        seg=seg, reference_cache=args.reference_cache, record=args.record,
                        first=args.first_scene)
    if args.write_docs:
        for row in rows:
            s = summary["rows"][row.name]
            if row.same_as or not s["n"] or s["recorded"]:
                continue  # nothing of out/ to keep (or it is the record's own)
            ckpt = ckpts[row.name]
            lines, _ = row_lines(row, ckpt, out, None, args.size)  # out/'s: not recorded
            fill_references(lines, args.size, args.reference_cache)
            write_record(row, lines, model_sha=file_sha(ckpt) if ckpt else None,
                         physics=summary["physics"], size=args.size, trial_kwargs=None,
                         segmentation=s["segmentation"], folder=args.record)
    from graspsel.io import write_json

    write_json(out / "summary.json", summary)
    (out / "table.md").write_text(markdown_table(summary))
    if args.write_docs:
        img = plot(summary, ROOT / "docs" / "img" / "experiments.png")
        cmd = "python benchmarks/experiments.py " + " ".join(
            a for a in (argv if argv is not None else sys.argv[1:]))
        write_docs(summary, ROOT / "docs" / "experiments.md",
                   img or ROOT / "docs" / "img" / "experiments.png", cmd)
    print(json.dumps(summary, indent=2))
    return 0


def _cached_metrics(ckpt: Path, out: Path, flip: bool = False) -> dict | None:
    cache = _metrics_cache(ckpt, out, flip)
    return json.loads(cache.read_text()) if cache.exists() else None


if __name__ == "__main__":
    sys.exit(main())
