"""From aligned RGB-D frames to two grasp poses: segmentation, then the selection rule.

One room, over 500 lines: the input checks, the lazy stages and the fallbacks between them
all serve the one ``grasps`` call."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspsel._core import Camera, Grasp, Selection, select_report
from graspsel.labels import CLASS_NAMES

# Plausible range of a depth sensor's median valid depth, metres. Outside it the units are
# almost certainly wrong (millimetres passed as metres, a wrong depth_scale), and a grasp
# computed from such depth would send the arm to a point metres away from the garment.
MIN_MEDIAN_DEPTH_M = 0.02
MAX_MEDIAN_DEPTH_M = 30.0

# The Pipeline's selection margin (docs/select.md, "Selection on predicted masks"): on the
# shipped model's masks of 30 held-out scenes, 87 % of the grasps lay on the true outer edge
# with 0.6 cm against 48 % with the paper's rule and 67 % for a random predicted outer-edge
# pixel; 3 px (85 %) where there is no camera to convert centimetres.
DEFAULT_MARGIN_CM = 0.6
DEFAULT_MARGIN_PX = 3.0
# The Pipeline's direction field and window where a camera gives centimetres (docs/select.md,
# "Direction field and Gaussian window"; default since session 17): on the shipped model's masks
# of 290 held-out 480x640 scenes the trial succeeded as often as with the paper's offsets and
# square window (237 against 238, McNemar p = 1), with 84 against 68 % of the grasps on the true
# outer edge on the 200 newer of them, and the same garment seen at 480x640 and 1280x720 gets
# grasps within 1 cm in 92 % of sides on exact labels against 55 % for the paper's rule.
DEFAULT_FIELD = {"direction": "normal", "window": "gaussian", "flatness": "circular",
                 "radius_cm": 4.0, "normal_sigma_cm": 0.2}
# A user's value for any of these is a choice of the neighbourhood: the field's defaults then
# stay out, and select's own defaults (the paper's) fill the rest.
_NEIGHBOURHOOD_OPTIONS = ("direction", "window", "flatness", "radius", "radius_cm",
                          "normal_sigma", "normal_sigma_cm", "min_neighbours")

_INTEGER_DEPTH = (np.uint16, np.uint32)
_FLOAT_DEPTH = (np.float32, np.float64)


@dataclass
class PipelineResult:
    """One frame's outcome: the grasps, what they were chosen from, and how long it took.

    Attributes:
        grasps: at most one ``graspsel.Grasp`` per collar side, left first.
        selection: the full ``graspsel.Selection`` (collar centre, per-side candidate counts).
        mask: ``uint8 (H, W)`` predicted labels (background, outer edge, inner edge, cloth).
        probabilities: ``float32 (C, H, W)`` class probabilities, or None unless requested.
        timings: seconds spent in ``"prepare"`` (input checks, depth to metres),
            ``"segment"``, ``"select"`` and ``"total"``.
        note: why there are fewer than two grasps ("" when there are two).
        meta: the frame's other keys when it came from :meth:`Pipeline.run` as a dict.
        dropped_outer: outer-edge pixels of ``mask`` that the selection did not see because
            the pipeline's filters relabelled them (``min_outer_prob``, ``trim_outer_tips``;
            0 when both are off, or when the selection fell back to the whole mask).
        fell_back: the filters left fewer than two grasps, so the grasps were chosen on a less
            filtered mask (``prob_fallback``).
        field_fell_back: the default direction field found fewer grasps than the paper's
            offsets with the margin (a collar side shorter than its 4 cm window holds), so
            ``selection`` is theirs.
    """

    grasps: list[Grasp]
    selection: Selection
    mask: np.ndarray
    probabilities: np.ndarray | None
    timings: dict[str, float]
    note: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    dropped_outer: int = 0
    fell_back: bool = False
    field_fell_back: bool = False

    def grasp(self, side: str) -> Grasp | None:
        """The grasp on ``side`` (``"left"`` or ``"right"``), or None."""
        if side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        return next((g for g in self.grasps if g.side == side), None)

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON: the selection's fields, label pixel counts, timings, note."""
        counts = np.bincount(self.mask.ravel(), minlength=len(CLASS_NAMES))
        out = self.selection.to_dict()
        out["mask"] = {
            "shape": [int(s) for s in self.mask.shape],
            "pixels": {name: int(counts[i]) for i, name in enumerate(CLASS_NAMES)},
        }
        out["seconds"] = {k: round(float(v), 6) for k, v in self.timings.items()}
        out["note"] = self.note
        out["dropped_outer"] = int(self.dropped_outer)
        out["fell_back"] = bool(self.fell_back)
        out["field_fell_back"] = bool(self.field_fell_back)
        return out


def _check_probabilities(probabilities: Any, mask: np.ndarray, outer_label: int) -> np.ndarray:
    probs = np.asarray(probabilities)
    if probs.ndim != 3 or probs.shape[1:] != mask.shape or probs.shape[0] <= outer_label:
        raise ValueError(f"probabilities must be (C, H, W) with C > {outer_label} for a "
                         f"{mask.shape} mask, got {probs.shape}")
    return probs


def _relabel(mask: np.ndarray, probs: np.ndarray, where: np.ndarray, outer_label: int
             ) -> tuple[np.ndarray, int]:
    """``mask`` with the outer-edge pixels ``where`` relabelled as their next most probable
    class, and how many there were."""
    n = int(where.sum())
    if n == 0:
        return mask, 0
    rows, cols = np.nonzero(where)
    p = probs[:, rows, cols].copy()
    p[outer_label] = -np.inf
    out = mask.copy()
    out[rows, cols] = p.argmax(axis=0).astype(mask.dtype)
    return out, n


def drop_unsure_outer(mask: np.ndarray, probabilities: np.ndarray, outer_label: int,
                      min_prob: float) -> tuple[np.ndarray, int]:
    """``mask`` with each outer-edge pixel whose outer-edge probability is under ``min_prob``
    relabelled as its next most probable class, and how many were relabelled.

    The pixel then counts as what the model thought second (usually inner edge or cloth), so
    it is neither a candidate nor a neighbour in another candidate's flatness window.

    Args:
        mask: ``uint8 (H, W)`` predicted labels.
        probabilities: ``(C, H, W)`` class probabilities of the same frame.
        outer_label: the outer edge's label.
        min_prob: the threshold, 0..1.
    """
    probs = _check_probabilities(probabilities, mask, outer_label)
    return _relabel(mask, probs, (mask == outer_label) & (probs[outer_label] < min_prob),
                    outer_label)


# drop_outer_tips' disc and share, chosen on the 300 trial scenes of docs/experiments.md
# (session 8, row B-tips) by how many grasps landed within 2 px of the true outer edge.
TIP_RADIUS = 6
TIP_FRACTION = 0.75


def drop_outer_tips(mask: np.ndarray, probabilities: np.ndarray, outer_label: int,
                    radius: int = TIP_RADIUS, fraction: float = TIP_FRACTION
                    ) -> tuple[np.ndarray, int]:
    """``mask`` without the ends of its outer-edge bands: each outer-edge pixel whose disc of
    ``radius`` holds fewer outer-edge pixels than ``fraction`` of the 90th percentile of that
    count over the frame's outer-edge pixels is relabelled as its next most probable class;
    returns the mask and how many were relabelled.

    Mid-band, the disc holds a stretch of band as long as its diameter; at a band's end, or on
    a small stray piece, less. That is where the model's band most often runs on past the true
    collar (a collar point drawn too long, a fold read as collar), and where the paper's
    flatness tends to be lowest: of the gated rule's grasps on the shipped model's masks
    (300 trial scenes), 60 % of those more than 5 px off the true outer edge sit where the
    count is under 0.75 of the typical, against 25 % of those within 2 px of it
    (docs/experiments.md, session 8).

    Args:
        mask: ``uint8 (H, W)`` predicted labels.
        probabilities: ``(C, H, W)`` class probabilities of the same frame.
        outer_label: the outer edge's label.
        radius: the disc's radius, pixels (1 or more).
        fraction: the share of the typical count under which a pixel is an end, 0..1.
    """
    import cv2

    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 1:
        raise ValueError(f"radius must be an integer of at least 1, got {radius!r}")
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must lie in 0..1, got {fraction!r}")
    probs = _check_probabilities(probabilities, mask, outer_label)
    outer = mask == outer_label
    if not outer.any():
        return mask, 0
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    count = cv2.filter2D(outer.astype(np.float32), -1, disc.astype(np.float32),
                         borderType=cv2.BORDER_CONSTANT)
    typical = np.percentile(count[outer], 90)
    return _relabel(mask, probs, outer & (count < fraction * typical), outer_label)


def _why_not_two(selection: Selection, mask: np.ndarray, depth_m: np.ndarray,
                 outer: int, inner: int) -> str:
    """A sentence saying why ``selection`` holds fewer than two grasps."""
    if len(selection.grasps) == 2:
        return ""
    missing = [name for name, n in (("outer-edge", selection.n_outer),
                                    ("inner-edge", selection.n_inner)) if n == 0]
    if missing:
        found = [int(v) for v in np.flatnonzero(np.bincount(mask.ravel()))]
        return (f"the mask has no {' and no '.join(missing)} pixels (labels {outer}/{inner}); "
                f"label values found: {found}")
    sides = []
    for side, stats in (("left", selection.left), ("right", selection.right)):
        if any(g.side == side for g in selection.grasps):
            continue
        if stats["candidates"] == 0 and stats["skipped_no_depth"] > 0:
            valid = depth_m[depth_m > 0]
            seen = (f"{valid.min():.3f}-{valid.max():.3f} m" if valid.size
                    else "no valid depth at all")
            sides.append(f"{side}: all {stats['skipped_no_depth']} candidates lack depth "
                         f"(depth seen: {seen})")
        else:
            sides.append(f"{side}: no candidate outer-edge pixel")
    return "; ".join(sides)


def _labels_as_uint8(mask: np.ndarray) -> np.ndarray:
    """A segmenter's labels as uint8, refusing what a cast would change: 257 cast to uint8 is
    1, the outer edge, and would get grasps."""
    if mask.dtype == np.uint8:
        return mask
    if mask.dtype.kind not in "uib":
        raise TypeError(f"segmenter: returned {mask.dtype} labels; expected integer class "
                        "labels (0..255)")
    if mask.size and (int(mask.min()) < 0 or int(mask.max()) > 255):
        raise ValueError(f"segmenter: returned labels {int(mask.min())}..{int(mask.max())}, "
                         "outside 0..255: they are not class labels")
    return mask.astype(np.uint8)


def _as_camera(camera: Any) -> Camera | None:
    if camera is None or isinstance(camera, Camera):
        return camera
    if isinstance(camera, Mapping):
        if "K" in camera:
            return Camera.from_matrix(np.asarray(camera["K"], dtype=np.float64))
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in camera]
        if missing:
            raise ValueError(f"camera: the dict lacks {', '.join(missing)} (or a 3x3 'K')")
        return Camera(*(float(camera[k]) for k in ("fx", "fy", "cx", "cy")))
    array = np.asarray(camera)
    if array.shape == (3, 3):
        return Camera.from_matrix(array.astype(np.float64))
    raise TypeError(
        "camera must be a graspsel.Camera, a dict with fx, fy, cx, cy (or K), a 3x3 matrix or "
        f"None, got {type(camera).__name__}"
    )


def _default_segmenter(device: Any, flip: bool = False, channels_last: bool = False,
                       backend: str = "auto", threads: int | None = None) -> Any:
    """``Segmenter.default()``, with an error that says what to do when no model ships."""
    from graspsel.inference.backends import resolve_backend

    # Neither torch nor onnxruntime: an error naming the extras, not "No module named torch".
    resolve_backend(backend)
    from graspsel.segmenter import Segmenter

    default = getattr(Segmenter, "default", None)
    try:
        if default is None:
            raise FileNotFoundError("this graspsel has no Segmenter.default()")
        return default(device=device, backend=backend, flip=flip, channels_last=channels_last,
                       threads=threads)
    except FileNotFoundError as exc:
        raise FileNotFoundError(
            f"segmenter: no shipped model found ({exc}); pass segmenter= a graspsel.Segmenter "
            "or a checkpoint path (graspsel.Segmenter.from_checkpoint)"
        ) from exc


class Pipeline:
    """Segments aligned RGB-D frames and chooses the two collar grasps (SPEC §2-3).

    Typical use::

        pipe = graspsel.Pipeline(camera=graspsel.Camera(518.9, 519.5, 325.6, 253.7))
        result = pipe.grasps(rgb, depth_mm)          # rgb uint8 (H, W, 3), depth uint16 mm
        for g in result.grasps:
            print(g.side, g.point_base, g.quaternion)

    Args:
        segmenter: a ``graspsel.Segmenter`` (or any object with its ``predict``), a checkpoint
            path, or None for the shipped model (``Segmenter.default()``; a
            ``FileNotFoundError`` says so when none is installed).
        camera: the intrinsics of the RGB camera that the depth is registered to: a
            ``graspsel.Camera``, a dict (fx, fy, cx, cy or K), a 3x3 matrix, or None for pixel
            grasps without 3-D poses.
        T_base_camera: 4x4 rigid transform from the optical frame to the robot base; None for
            ``graspsel.default_T_base_camera()``.
        depth_scale: metres per unit of integer (uint16/uint32) depth; float depth is metres.
        device: device for a segmenter loaded here (``segmenter`` None or a path): a torch
            device, or for onnxruntime ``"cpu"`` (its default), ``"cuda[:N]"``,
            ``"tensorrt[:N]"``.
        backend: for a segmenter loaded here, ``"torch"``, ``"onnxruntime"`` or ``"auto"``
            (torch where installed, else onnxruntime; a ``.onnx`` path is onnxruntime's).
        threads: for a segmenter loaded here, the network's intra-op threads (None: the
            measured default, ``graspsel.inference.backends.default_threads``).
        min_outer_prob: if given (0..1), outer-edge pixels whose predicted outer-edge
            probability is under it are relabelled as their next most probable class before
            the selection (:func:`drop_unsure_outer`); the result's ``mask`` stays the model's
            own. Needs a segmenter that returns probabilities. None (default): off.
        trim_outer_tips: relabel the ends of the predicted outer-edge bands (and small stray
            pieces) as their next most probable class before the selection
            (:func:`drop_outer_tips`), with ``min_outer_prob``'s gate after it where both are
            given. Needs a segmenter that returns probabilities. False (default): off.
        prob_fallback: with ``min_outer_prob`` or ``trim_outer_tips``, a frame where the
            filtered mask gives fewer than two grasps is selected again on a less filtered one:
            the gate alone (when both filters are on), then the model's whole mask, so the
            filters steer the grasps onto likelier pixels without costing a side
            (docs/experiments.md, rows ``B-prob-0.9-fallback``, ``B-tips``). False (default):
            the filtered selection stands.
        **select_options: passed to ``graspsel.select_report`` (radius, min_neighbours,
            flatness, outer_label, inner_label, margin, margin_cm, direction, window, ...);
            checked here, not at the first frame. Unlike ``select``, whose default is the
            paper's rule, the Pipeline selects with a margin unless told otherwise:
            ``margin_cm=0.6`` with a camera, ``margin=3`` pixels without one
            (:data:`DEFAULT_MARGIN_CM`; on a model's masks the paper's rule picks the band's
            ragged outside border, docs/select.md, "Selection on predicted masks"); and with
            a camera, unless any neighbourhood option (direction, window, flatness, radius,
            radius_cm, normal_sigma, normal_sigma_cm, min_neighbours) is given, with the
            direction field and Gaussian window of :data:`DEFAULT_FIELD`, which give the same
            grasp on the cloth at any resolution. ``direction="paper", margin=0`` gives the
            paper's rule.
    """

    def __init__(
        self,
        segmenter: Any = None,
        camera: Any = None,
        T_base_camera: Any = None,
        depth_scale: float = 0.001,
        *,
        device: Any = None,
        backend: str = "auto",
        threads: int | None = None,
        min_outer_prob: float | None = None,
        trim_outer_tips: bool = False,
        prob_fallback: bool = False,
        **select_options: Any,
    ) -> None:
        if min_outer_prob is not None:
            if isinstance(min_outer_prob, bool) or not isinstance(min_outer_prob, (int, float)):
                raise TypeError(f"min_outer_prob must be a number or None, got "
                                f"{type(min_outer_prob).__name__}")
            if not 0.0 <= min_outer_prob <= 1.0:
                raise ValueError(f"min_outer_prob must lie in 0..1, got {min_outer_prob}")
        self.min_outer_prob = None if min_outer_prob is None else float(min_outer_prob)
        for name, flag in (("trim_outer_tips", trim_outer_tips),
                           ("prob_fallback", prob_fallback)):
            if not isinstance(flag, bool):
                raise TypeError(f"{name} must be True or False, got {type(flag).__name__}")
        if prob_fallback and min_outer_prob is None and not trim_outer_tips:
            raise ValueError("prob_fallback needs min_outer_prob or trim_outer_tips: without a "
                             "filter there is nothing to fall back from")
        self.trim_outer_tips = trim_outer_tips
        self.prob_fallback = prob_fallback
        if isinstance(depth_scale, bool) or not isinstance(depth_scale, (int, float)):
            raise TypeError(f"depth_scale must be a number, got {type(depth_scale).__name__}")
        if not np.isfinite(depth_scale) or depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive and finite, got {depth_scale}")
        self.depth_scale = float(depth_scale)
        self.camera = _as_camera(camera)
        self.T_base_camera = (None if T_base_camera is None
                              else np.asarray(T_base_camera, dtype=np.float64))
        self.select_options = dict(select_options)
        if "margin" not in select_options and "margin_cm" not in select_options:
            if self.camera is not None:
                self.select_options["margin_cm"] = DEFAULT_MARGIN_CM
            else:
                self.select_options["margin"] = DEFAULT_MARGIN_PX
        # Where the defaults chose the field, the paper's offsets with the same margin stand by:
        # a candidate of the field's 4 cm window needs 2r outer pixels in its (2r+1)² square,
        # which a short collar side lacks (on exact labels of 30 held-out garments, 2 lost
        # their left grasp in every preset; docs/select.md).
        self._field_fallback: dict[str, Any] | None = None
        if self.camera is not None and not any(k in select_options
                                               for k in _NEIGHBOURHOOD_OPTIONS):
            self._field_fallback = dict(self.select_options)
            self.select_options.update(DEFAULT_FIELD)
        # One selection on a 1x1 frame checks the camera, the transform and every option now,
        # with the core's own messages, instead of failing on the robot's first frame.
        select_report(np.zeros((1, 1), np.uint8), np.zeros((1, 1), np.float32),
                      camera=self.camera, T_base_camera=self.T_base_camera,
                      **self.select_options)
        self.outer_label = int(self.select_options.get("outer_label", 1))
        self.inner_label = int(self.select_options.get("inner_label", 2))
        if segmenter is None:
            segmenter = _default_segmenter(device, backend=backend, threads=threads)
        elif isinstance(segmenter, (str, os.PathLike)):
            from graspsel.inference.backends import resolve_backend

            resolve_backend(backend)  # neither torch nor onnxruntime: say which extra
            from graspsel.segmenter import Segmenter

            segmenter = Segmenter.from_checkpoint(segmenter, device=device, backend=backend,
                                                  threads=threads)
        if not callable(getattr(segmenter, "predict", None)):
            raise TypeError(
                "segmenter must be a graspsel.Segmenter (an object with predict(rgb, depth)), a "
                f"checkpoint path or None, got {type(segmenter).__name__}"
            )
        n_classes = getattr(segmenter, "num_classes", None)
        if n_classes is not None and int(n_classes) <= max(self.outer_label, self.inner_label):
            raise ValueError(
                f"segmenter: the model predicts {n_classes} classes, so it never outputs the "
                f"outer/inner edge labels {self.outer_label}/{self.inner_label}"
            )
        self.segmenter = segmenter

    @property
    def depth_channels(self) -> int:
        """Depth channels the segmenter takes: 1 (raw depth), 3 (HHA) or 0 (RGB only)."""
        channels = getattr(self.segmenter, "depth_channels", None)
        if isinstance(channels, int):
            return channels
        module = getattr(self.segmenter, "module", None)
        if module is None:
            return 1
        return int(getattr(module, "depth_channels", 1))

    def _check_rgb(self, rgb: Any) -> np.ndarray:
        if not isinstance(rgb, np.ndarray):
            raise TypeError(f"rgb must be a numpy array, got {type(rgb).__name__}")
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
            raise ValueError(f"rgb must have shape (H, W, 3) with H, W > 0, got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise TypeError(f"rgb must be uint8 (0..255, RGB order), got {rgb.dtype}")
        return rgb

    def depth_metres(self, depth: Any, size: tuple[int, int]) -> np.ndarray:
        """Depth as ``float32`` metres with 0 for "no depth", after checking it.

        Args:
            depth: ``uint16``/``uint32`` in sensor units (times ``depth_scale``) or
                ``float32``/``float64`` metres; 0, NaN and inf mean no depth.
            size: the RGB image's (H, W), which the depth must match (registered depth).
        """
        if not isinstance(depth, np.ndarray):
            raise TypeError(f"depth must be a numpy array, got {type(depth).__name__}")
        if depth.ndim != 2:
            raise ValueError(f"depth must have shape (H, W), got {depth.shape}")
        if depth.shape != size:
            raise ValueError(
                f"depth is {depth.shape} but rgb is {size}: the depth must be registered to "
                "the RGB image, pixel for pixel"
            )
        if depth.dtype in _INTEGER_DEPTH:
            metres = depth.astype(np.float32) * np.float32(self.depth_scale)
            units = f"depth_scale: {self.depth_scale} m per unit"
        elif depth.dtype in _FLOAT_DEPTH:
            metres = depth.astype(np.float32)
            metres[~np.isfinite(metres)] = 0.0
            if (metres < 0).any():
                raise ValueError("depth: negative values; 0, NaN and inf are the only holes")
            units = "depth: float depth is read as metres"
        else:
            raise TypeError(
                f"depth must be uint16/uint32 (sensor units) or float32/float64 (metres), got "
                f"{depth.dtype}"
            )
        # Every 7th valid pixel is plenty for a plausibility check, at a fraction of the cost.
        valid = metres.ravel()[::7]
        valid = valid[valid > 0]
        if valid.size:
            median = float(np.median(valid))
            if not MIN_MEDIAN_DEPTH_M <= median <= MAX_MEDIAN_DEPTH_M:
                hint = ("pass the sensor's integer image with depth_scale, or divide float depth "
                        "to metres" if depth.dtype in _FLOAT_DEPTH
                        else "set depth_scale to the sensor's metres per unit (0.001 for mm)")
                raise ValueError(
                    f"{units}, which puts the median valid depth at {median:.4g} m, outside "
                    f"{MIN_MEDIAN_DEPTH_M}-{MAX_MEDIAN_DEPTH_M} m; {hint}"
                )
        return metres

    def _segment(self, rgb: np.ndarray, depth_m: np.ndarray, hha: Any,
                 probs: bool) -> tuple[np.ndarray, np.ndarray | None]:
        channels = self.depth_channels
        if channels == 3:
            if hha is None:
                hha = self._hha(depth_m)
            net_depth = hha
        else:
            net_depth = depth_m
        if getattr(self.segmenter, "view", None) == "metric":
            # The metric view finds the garment in metres: the float depth, and the camera.
            if self.camera is None:
                raise ValueError("camera: the segmenter runs on the metric view, which needs "
                                 "the intrinsics; pass Pipeline(camera=...)")
            out = self.segmenter.predict(rgb, net_depth, return_probs=probs,
                                         camera=self.camera)
        else:
            out = self.segmenter.predict(rgb, net_depth, return_probs=probs)
        if probs and not (isinstance(out, tuple) and len(out) == 2):
            # A segmenter that ignores return_probs: say which option needs them.
            why = ("min_outer_prob needs them" if self.min_outer_prob is not None
                   else "trim_outer_tips needs them" if self.trim_outer_tips
                   else "return_probabilities=True asked for them")
            raise ValueError(f"segmenter: predict(..., return_probs=True) returned no (mask, "
                             f"probabilities) pair; {why}")
        mask, p = (out if probs else (out, None))
        mask = np.asarray(mask)
        if mask.shape != depth_m.shape:
            raise ValueError(f"segmenter: returned a {mask.shape} mask for a {depth_m.shape} frame")
        return _labels_as_uint8(mask), p

    def _hha(self, depth_m: np.ndarray) -> np.ndarray:
        if self.camera is None:
            raise ValueError("camera: an HHA model needs the intrinsics to encode depth as HHA")
        try:
            from graspsel.data.hha import hha
        except ImportError as exc:
            raise ValueError(
                "hha: this model takes HHA depth; pass hha= (uint8 (H, W, 3)) since "
                "graspsel.data.hha is not available"
            ) from exc
        return hha(depth_m, self.camera.matrix())

    def _stages(self, mask: np.ndarray, probs: np.ndarray | None
                ) -> Iterator[tuple[np.ndarray, int]]:
        """The masks the selection may try, most filtered first, each with how many outer-edge
        pixels its filters relabelled: tips trimmed and gated, gated alone, the whole mask.
        Lazy: a fallback stage is only computed when the selection falls back to it."""
        if self.trim_outer_tips:
            trimmed, n = drop_outer_tips(mask, probs, self.outer_label)
            if self.min_outer_prob is not None:
                trimmed, k = drop_unsure_outer(trimmed, probs, self.outer_label,
                                               self.min_outer_prob)
                n += k
            yield trimmed, n
        if self.min_outer_prob is not None:
            yield drop_unsure_outer(mask, probs, self.outer_label, self.min_outer_prob)
        yield mask, 0

    def select(self, mask: np.ndarray, depth_m: np.ndarray) -> Selection:
        """The selection rule alone, on a label mask and metric depth (with the default field,
        the paper's offsets where they give more grasps: :meth:`select_with_fallback`)."""
        return self.select_with_fallback(mask, depth_m)[0]

    def select_with_fallback(self, mask: np.ndarray, depth_m: np.ndarray
                             ) -> tuple[Selection, bool]:
        """The selection, and whether the default field fell back to the paper's offsets
        with the margin because they gave more grasps on this mask."""
        selection = select_report(mask, depth_m, camera=self.camera,
                                  T_base_camera=self.T_base_camera, **self.select_options)
        if len(selection.grasps) < 2 and self._field_fallback is not None:
            other = select_report(mask, depth_m, camera=self.camera,
                                  T_base_camera=self.T_base_camera, **self._field_fallback)
            if len(other.grasps) > len(selection.grasps):
                return other, True
        return selection, False

    def why_not_two(self, selection: Selection, mask: np.ndarray, depth_m: np.ndarray) -> str:
        """:class:`PipelineResult`'s note: why ``selection`` holds fewer than two grasps."""
        return _why_not_two(selection, mask, depth_m, self.outer_label, self.inner_label)

    def grasps(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        return_probabilities: bool = False,
        *,
        hha: np.ndarray | None = None,
    ) -> PipelineResult:
        """Segment one frame and choose its grasps.

        Args:
            rgb: ``uint8 (H, W, 3)``, RGB order.
            depth: ``(H, W)`` registered to ``rgb``: ``uint16``/``uint32`` sensor units (times
                ``depth_scale``) or ``float32``/``float64`` metres; 0/NaN = no depth.
            return_probabilities: also keep the ``float32 (C, H, W)`` class probabilities.
            hha: the frame's HHA image for an HHA model; computed from depth when left out.
        """
        t0 = time.perf_counter()
        rgb = self._check_rgb(rgb)
        depth_m = self.depth_metres(depth, (rgb.shape[0], rgb.shape[1]))
        t1 = time.perf_counter()
        filtering = self.min_outer_prob is not None or self.trim_outer_tips
        mask, probs = self._segment(rgb, depth_m, hha, return_probabilities or filtering)
        t2 = time.perf_counter()
        stages = self._stages(mask, probs)
        seen, dropped = next(stages)
        selection, field_fell_back = self.select_with_fallback(seen, depth_m)
        fell_back = False
        for less, n in stages if self.prob_fallback else ():
            if len(selection.grasps) >= 2 or dropped == 0:
                break
            # The filters cost a side: the next less filtered mask's selection.
            seen, dropped, fell_back = less, n, True
            selection, field_fell_back = self.select_with_fallback(seen, depth_m)
        t3 = time.perf_counter()
        timings = {"prepare": t1 - t0, "segment": t2 - t1, "select": t3 - t2, "total": t3 - t0}
        note = self.why_not_two(selection, seen, depth_m)
        if dropped and len(selection.grasps) < 2:
            why = " or ".join(w for w, on in (
                (f"below min_outer_prob={self.min_outer_prob:g}" if self.min_outer_prob
                 is not None else "", self.min_outer_prob is not None),
                ("band ends (trim_outer_tips)", self.trim_outer_tips)) if on)
            note += f" ({dropped} outer-edge pixels were {why})"
        return PipelineResult(list(selection.grasps), selection, mask,
                              probs if return_probabilities else None, timings, note,
                              dropped_outer=dropped, fell_back=fell_back,
                              field_fell_back=field_fell_back)

    def run(self, frames: Iterable[Any], return_probabilities: bool = False
            ) -> Iterator[PipelineResult]:
        """:meth:`grasps` for each frame, lazily, in order.

        Args:
            frames: ``(rgb, depth)`` pairs, or dicts with ``"rgb"`` and ``"depth"`` (and
                optionally ``"hha"``); a dict's other keys come back as the result's ``meta``.
            return_probabilities: as for :meth:`grasps`.
        """
        for i, frame in enumerate(frames):
            meta: dict[str, Any] = {}
            hha = None
            if isinstance(frame, Mapping):
                missing = [k for k in ("rgb", "depth") if k not in frame]
                if missing:
                    raise ValueError(f"frames[{i}]: the dict lacks {', '.join(missing)}")
                rgb, depth, hha = frame["rgb"], frame["depth"], frame.get("hha")
                meta = {k: v for k, v in frame.items() if k not in ("rgb", "depth", "hha")}
            elif isinstance(frame, (tuple, list)) and len(frame) == 2:
                rgb, depth = frame
            else:
                raise TypeError(f"frames[{i}]: expected (rgb, depth) or a dict, got "
                                f"{type(frame).__name__}")
            try:
                result = self.grasps(rgb, depth, return_probabilities, hha=hha)
            except (ValueError, TypeError) as exc:
                kind = TypeError if isinstance(exc, TypeError) else ValueError
                raise kind(f"frames[{i}]: {exc}") from exc
            result.meta = meta
            yield result
