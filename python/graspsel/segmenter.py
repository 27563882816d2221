"""Inference: a trained model and its input normalisation, from images to a label mask, on
torch or onnxruntime (one preprocessing for both, ``graspsel.inference.frames``).

One room, just over 500 lines: the constructors and the argument checks of one public class;
the preprocessing, backends and the metric view already live in ``graspsel.inference``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, Mapping, Sequence, Tuple, Union

import numpy as np

from graspsel._files import sha256_of
from graspsel._optional import MissingDependencyError
from graspsel.inference import backends, frames, metric
from graspsel.inference.frames import check_scales, depth_array, rgb_array
from graspsel.labels import CLASS_NAMES

if not (backends.installed("torch") or backends.installed("onnxruntime")):
    # `graspsel.Segmenter` on a numpy-only install: say what brings a backend.
    raise MissingDependencyError(
        "graspsel.Segmenter needs torch (`pip install 'graspsel[full]'`) or onnxruntime "
        "(`pip install 'graspsel[onnx]'`)")

__all__ = [
    "DEFAULT_ONNX",
    "DEFAULT_WEIGHTS",
    "NormalizedModel",  # noqa: F822 (module __getattr__: torch on first use)
    "Segmenter",
    "class_probabilities",  # noqa: F822
    "default_onnx_path",
    "default_weights_path",
]

PathLike = Union[str, "os.PathLike[str]"]

# The model that ships in the wheel (docs/model-card.md), next to this file's package, and
# its ONNX graph, whose weights are the checkpoint's own bytes (docs/models.md, "Backends").
DEFAULT_WEIGHTS = "bifcnet-synthetic.pt"
DEFAULT_ONNX = "bifcnet-synthetic.onnx"


def default_weights_path() -> Path:
    """Where the shipped model lives: ``graspsel/weights/bifcnet-synthetic.pt``."""
    return Path(__file__).resolve().parent / "weights" / DEFAULT_WEIGHTS


def default_onnx_path() -> Path:
    """Where the shipped model's ONNX graph lives: ``graspsel/weights/bifcnet-synthetic.onnx``
    (it reads its weights from the ``.pt`` beside it)."""
    return Path(__file__).resolve().parent / "weights" / DEFAULT_ONNX


def __getattr__(name: str) -> Any:
    # The torch-only pieces that used to live here (training imports them from this module),
    # imported on first use so that the onnxruntime backend runs without torch.
    # (class_probabilities here is the torch form on tensors; Segmenter uses the numpy one.)
    if name in ("NormalizedModel", "class_probabilities"):
        from graspsel.inference import torch_model

        return getattr(torch_model, name)
    raise AttributeError(f"module 'graspsel.segmenter' has no attribute {name!r}")


def _metadata_normalization(value: Any, path: PathLike) -> Dict[str, Any] | None:
    """The normalisation an ONNX file's metadata holds, checked for what inference reads of
    it (the mean colour padding adds, the depth scale); the rest is inside the graph.
    (``graspsel.checkpoint.validate_normalization`` checked it all at export, and needs torch.)
    """
    if value is None:
        return None
    where = f"{os.fspath(path)!r}: metadata normalization"
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be an object, got {type(value).__name__}")
    mean = value.get("rgb_mean")
    if not (isinstance(mean, list) and len(mean) == 3
            and all(isinstance(v, (int, float)) and np.isfinite(v) for v in mean)):
        raise ValueError(f"{where}: rgb_mean must be 3 finite numbers, got {mean!r}")
    scale = value.get("depth_scale")
    if scale is not None and not (isinstance(scale, (int, float)) and np.isfinite(scale)
                                  and scale > 0):
        raise ValueError(f"{where}: depth_scale must be positive or null, got {scale!r}")
    return dict(value)


class Segmenter:
    """Segments aligned RGB-D frames into background, outer edge, inner edge and cloth.

    Typical use::

        seg = Segmenter.default()                          # the shipped model
        seg = Segmenter.from_checkpoint("bifcnet.pt")      # or .onnx: the onnxruntime backend
        labels = seg.predict(rgb, depth_mm, depth_scale=0.001)

    Both backends share every step but the network call (``graspsel.inference.frames``):
    padding, flip and multi-scale averaging and the softmax run in numpy; the normalisation
    is part of the network (the torch ``NormalizedModel``, and the ONNX graph exported from
    it).

    Args:
        model: a graspsel model (``graspsel.models.create(...)``) with trained weights; this
            constructor builds the torch backend (``from_checkpoint`` / ``from_onnx`` /
            ``default`` give either).
        normalization: the input normalisation it was trained with.
        device: ``"cpu"``, ``"cuda"``, ``"cuda:1"``...; None picks CUDA when available.
        pad_multiple: inputs are padded on the bottom and right to a multiple of this (the
            encoder's output stride), with the mean colour and "no depth", so that the feature
            grid lines up with the image as in training; 1 turns padding off.
        flip: average the class probabilities of each frame and its mirror image (twice the
            time; a little more accurate on thin collar bands, ``docs/model-card.md``).
        scales: average the class probabilities over the frame resized by each of these
            factors (test-time multi-scale averaging; default ``(1.0,)``, the frame as is; a
            pass at scale s costs about s² of one at full size).
        channels_last: hold the weights in the channels-last (NHWC) memory layout, so the
            convolutions run oneDNN's NHWC kernels (on this project's 2-core CPU a 480x640
            frame took 0.77 of the NCHW time with the same labels, ``docs/model-card.md``;
            off by default, since the gain depends on the CPU and is unmeasured on GPUs).
        threads: intra-op threads of the network call (torch's process-wide setting is
            changed for the call and put back); None: half the CPUs, at least one, the count
            measured best on a loaded machine (``graspsel.inference.backends.default_threads``).
        view: ``"frame"`` runs the model on the frame as it comes; ``"metric"`` on the
            depth-normalised view (``graspsel.inference.metric``: the garment found in the
            depth, resampled to ``px_per_cm`` pixels per centimetre, the probabilities mapped
            back to the frame), which needs ``camera=`` and depth in :meth:`predict`; None
            (the loaders' default): the view the checkpoint records, else ``"frame"``.
        px_per_cm: the metric view's scale; required with ``view="metric"`` here (the
            loaders take the checkpoint's).
    """

    def __init__(
        self,
        model: Any,
        normalization: Mapping[str, Any],
        *,
        device: Any = None,
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        channels_last: bool = False,
        threads: int | None = None,
        view: str | None = None,
        px_per_cm: float | None = None,
    ) -> None:
        from graspsel.checkpoint import validate_normalization

        net = backends.TorchNet(model, normalization, device=device,
                                channels_last=bool(channels_last),
                                threads=backends.check_threads(threads))
        spec = None if px_per_cm is None else metric.check_view_spec(
            {"kind": "metric", "px_per_cm": px_per_cm}, "px_per_cm")
        self._setup(net, validate_normalization(normalization), pad_multiple=pad_multiple,
                    flip=flip, scales=scales, info={"view": spec}, view=view)

    def _setup(self, net: Any, normalization: Dict[str, Any] | None, *, pad_multiple: int,
               flip: bool, scales: Sequence[float], info: Dict[str, Any],
               view: str | None = None) -> None:
        if isinstance(pad_multiple, bool) or not isinstance(pad_multiple, (int, np.integer)):
            raise TypeError(f"pad_multiple must be an integer, got {type(pad_multiple).__name__}")
        if pad_multiple < 1:
            raise ValueError(f"pad_multiple must be at least 1, got {pad_multiple}")
        if net.num_classes > 256:
            raise ValueError("a uint8 label mask holds at most 256 classes")
        self.net = net
        self.normalization = normalization
        self.pad_multiple = int(pad_multiple)
        self.flip = bool(flip)
        self.scales = check_scales(scales)
        self.info = info
        # The colour that normalises to 0, which padding adds: the training's neutral input.
        mean = normalization["rgb_mean"] if normalization else [0.0, 0.0, 0.0]
        self._rgb_fill = np.asarray(mean, np.float32) * np.float32(255.0)
        self._set_view(view)

    def _set_view(self, view: str | None) -> None:
        """Check ``view`` against the model's recorded view (``info["view"]``)."""
        spec = self.info.get("view")
        if view is None:
            view = "frame" if spec is None else "metric"
        if view not in ("frame", "metric"):
            raise ValueError(f"view must be 'frame' or 'metric', got {view!r}")
        if view == "metric":
            if spec is None:
                where = self.info.get("checkpoint_file")
                raise ValueError(
                    "view='metric': " + (f"the checkpoint {where!r}" if where else "this model")
                    + " records no metric scale (it was trained on frames as they come, the "
                    "view it runs in is 'frame'); train one with data.view, or pass px_per_cm "
                    "to Segmenter(...)")
            if self.depth_channels != 1:
                raise ValueError(f"view='metric' needs a raw-depth model (the garment is found "
                                 f"in metres); this one takes {self.depth_channels} depth "
                                 "channels")
        self.view = view
        self.px_per_cm = None if spec is None else float(spec["px_per_cm"])
        self.margin_cm = metric.MARGIN_CM if spec is None else float(spec["margin_cm"])

    @classmethod
    def _with_net(cls, net: Any, normalization: Dict[str, Any] | None, info: Dict[str, Any],
                  **options: Any) -> Segmenter:
        self = cls.__new__(cls)
        self._setup(net, normalization, info=info, **options)
        return self

    @classmethod
    def from_checkpoint(
        cls,
        path: PathLike,
        device: Any = None,
        *,
        backend: str = "auto",
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        channels_last: bool = False,
        threads: int | None = None,
        view: str | None = None,
    ) -> Segmenter:
        """Load a model file: a graspsel checkpoint (``.pt``) or an ONNX file that
        ``graspsel export`` wrote (``.onnx``, the onnxruntime backend).

        Args:
            path: a file written by ``graspsel.checkpoint.save_checkpoint``, or a ``.onnx``.
            device: as for :class:`Segmenter`; for onnxruntime None or ``"cpu"`` (the
                default), ``"cuda[:N]"`` or ``"tensorrt[:N]"``.
            backend: ``"torch"``, ``"onnxruntime"`` or ``"auto"`` (onnxruntime for a
                ``.onnx``; for a ``.pt`` torch where installed, else onnxruntime on the
                ``.onnx`` of the same name beside it, which must have been exported from
                this very file).
            pad_multiple: as for :class:`Segmenter`.
            flip: as for :class:`Segmenter`.
            scales: as for :class:`Segmenter`.
            channels_last: as for :class:`Segmenter` (torch only).
            threads: as for :class:`Segmenter`.
            view: ``"frame"``, ``"metric"`` (the checkpoint must record its scale: a
                ValueError otherwise) or None: the checkpoint's own view.
        """
        path = Path(path)
        options = {"pad_multiple": pad_multiple, "flip": flip, "scales": scales, "view": view}
        if backend not in backends.BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(backends.BACKENDS)}, got "
                             f"{backend!r}")
        if path.suffix.lower() == ".onnx":
            if backend == "torch":
                raise ValueError(f"backend 'torch' cannot run the ONNX file {str(path)!r}; "
                                 "pass the checkpoint (.pt) or backend='onnxruntime'")
            return cls.from_onnx(path, device, threads=threads, **options)
        if backend == "auto" and not backends.installed("torch"):
            backend = "onnxruntime"
        if backend == "onnxruntime":
            if channels_last:
                raise ValueError("channels_last applies to the torch backend only")
            return cls._onnx_beside(path, device, threads, options)
        backends.resolve_backend("torch")
        return cls._from_torch_checkpoint(path, device, channels_last=channels_last,
                                          threads=threads, **options)

    @classmethod
    def _from_torch_checkpoint(cls, path: Path, device: Any, *, channels_last: bool,
                               threads: int | None, view: str | None = None,
                               **options: Any) -> Segmenter:
        from graspsel.checkpoint import load_checkpoint
        from graspsel.models import create

        data = load_checkpoint(path, map_location="cpu")
        model = create(data["model"]["name"], **data["model"]["kwargs"])
        try:
            model.load_state_dict(data["state_dict"], strict=True)
        except RuntimeError as exc:
            raise ValueError(
                f"{os.fspath(path)!r}: the state dict does not fit model "
                f"{data['model']['name']!r} with {data['model']['kwargs']}: {exc}"
            ) from None
        seg = cls(model, data["normalization"], device=device, channels_last=channels_last,
                  threads=threads, **options)
        config = data.get("config") or {}
        spec = metric.check_view_spec((config.get("data") or {}).get("view"),
                                      f"{os.fspath(path)!r}: config data.view")
        names = (config.get("data") or {}).get("class_names")
        if names is None and seg.num_classes == len(CLASS_NAMES):
            names = list(CLASS_NAMES)  # a recipe that names none trains the method's classes
        seg.info = {
            "model": dict(data["model"]),
            "class_names": list(names) if isinstance(names, list) else None,
            "provenance": config.get("provenance"),
            "checkpoint_file": path.name,
            "checkpoint_sha256": sha256_of(path),
            "view": spec,
        }
        seg._set_view(view)
        return seg

    @classmethod
    def _onnx_beside(cls, path: Path, device: Any, threads: int | None,
                     options: Dict[str, Any]) -> Segmenter:
        """The onnxruntime backend for checkpoint ``path``: the ``.onnx`` beside it, checked
        to have been exported from this checkpoint."""
        onnx_path = path.with_suffix(".onnx")
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint {os.fspath(path)!r} is not a file")
        if not onnx_path.is_file():
            raise ValueError(
                f"{os.fspath(path)!r}: the onnxruntime backend needs the model as ONNX, and "
                f"there is no {onnx_path.name} beside it; write one with `graspsel export "
                f"--checkpoint {path} --onnx {onnx_path}` (that needs torch) or pass the .onnx")
        seg = cls.from_onnx(onnx_path, device, threads=threads, **options)
        want = seg.info.get("checkpoint_sha256")
        if want != sha256_of(path):
            raise ValueError(f"{os.fspath(onnx_path)!r} was not exported from "
                             f"{os.fspath(path)!r} (its checkpoint_sha256 differs); export "
                             "it again")
        return seg

    @classmethod
    def from_onnx(
        cls,
        path: PathLike,
        device: Any = None,
        *,
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        threads: int | None = None,
        view: str | None = None,
    ) -> Segmenter:
        """The onnxruntime backend on an ONNX file ``graspsel export`` wrote (normalisation in
        the graph, the checkpoint's normalisation, classes and provenance in its metadata;
        a file without the metadata works too, with no stored depth scale).

        Args:
            path: the ``.onnx`` file.
            device: None or ``"cpu"`` (the default), ``"cuda[:N]"``, ``"tensorrt[:N]"``.
            pad_multiple: as for :class:`Segmenter`.
            flip: as for :class:`Segmenter`.
            scales: as for :class:`Segmenter`.
            threads: as for :class:`Segmenter`.
            view: as for :meth:`from_checkpoint` (the scale from the ``graspsel.view``
                metadata).
        """
        backends.resolve_backend("onnxruntime")
        net = backends.OnnxNet(path, device=device, threads=backends.check_threads(threads))
        meta = dict(net.metadata)
        normalization = _metadata_normalization(meta.pop("normalization", None), path)
        meta["view"] = metric.check_view_spec(meta.get("view"),
                                              f"{os.fspath(path)!r}: metadata view")
        return cls._with_net(net, normalization, meta, pad_multiple=pad_multiple, flip=flip,
                             scales=scales, view=view)

    @classmethod
    def default(
        cls,
        device: Any = None,
        *,
        backend: str = "auto",
        pad_multiple: int = 16,
        flip: bool = False,
        scales: Sequence[float] = (1.0,),
        channels_last: bool = False,
        threads: int | None = None,
        view: str | None = None,
    ) -> Segmenter:
        """The model shipped with graspsel (trained on synthetic scenes only, see
        ``docs/model-card.md``), on torch or onnxruntime.

        Args:
            device: as for :meth:`from_checkpoint`.
            backend: ``"torch"``, ``"onnxruntime"``, or ``"auto"``: torch where installed,
                else onnxruntime.
            pad_multiple: as for :class:`Segmenter`.
            flip: as for :class:`Segmenter`.
            scales: as for :class:`Segmenter`.
            channels_last: as for :class:`Segmenter` (torch only).
            threads: as for :class:`Segmenter`.
            view: as for :meth:`from_checkpoint`.

        Raises:
            FileNotFoundError: the installation carries no shipped model file.
        """
        path = default_weights_path()
        if not path.is_file():
            raise FileNotFoundError(
                f"the shipped model {str(path)!r} is missing from this graspsel installation; "
                "use Segmenter.from_checkpoint(PATH) with a checkpoint of your own"
            )
        if backend == "onnxruntime" or (backend == "auto" and not backends.installed("torch")):
            onnx_path = default_onnx_path()
            if not onnx_path.is_file():
                raise FileNotFoundError(
                    f"the shipped model's ONNX graph {str(onnx_path)!r} is missing from this "
                    "graspsel installation; use Segmenter.from_checkpoint(PATH.onnx)")
        return cls.from_checkpoint(path, device=device, backend=backend,
                                   pad_multiple=pad_multiple, flip=flip, scales=scales,
                                   channels_last=channels_last, threads=threads, view=view)

    @property
    def backend(self) -> str:
        """``"torch"`` or ``"onnxruntime"``."""
        return str(self.net.name)

    @property
    def device(self) -> Any:
        """The torch device, or the onnxruntime device string (``"cpu"``, ``"cuda:0"``...)."""
        return self.net.device

    @property
    def threads(self) -> int:
        """Intra-op threads of the network call."""
        return int(self.net.threads)

    @property
    def module(self) -> Any:
        """The torch ``NormalizedModel`` (the torch backend only; export writes it out)."""
        module = getattr(self.net, "module", None)
        if module is None:
            raise AttributeError("Segmenter.module: the onnxruntime backend holds no torch "
                                 "module")
        return module

    @property
    def channels_last(self) -> bool:
        """Whether the torch weights are held in the NHWC layout (False for onnxruntime)."""
        return bool(getattr(self.net, "channels_last", False))

    @property
    def num_classes(self) -> int:
        """Number of classes the model predicts."""
        return int(self.net.num_classes)

    @property
    def depth_channels(self) -> int:
        """Depth channels the model takes: 1 (metres), 3 (HHA) or 0 (RGB only)."""
        return int(self.net.depth_channels)

    def predict(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None = None,
        *,
        depth_scale: float | None = None,
        return_probs: bool = False,
        camera: Any = None,
    ) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
        """Segment one aligned RGB-D frame.

        Args:
            rgb: ``uint8 (H, W, 3)``, RGB channel order.
            depth: ``uint16 (H, W)`` in sensor units or ``float32/64 (H, W)`` in metres (0 and
                NaN mean no depth); ``uint8 (H, W, 3)`` for an HHA model; the RGB-only model
                ignores it (None is fine).
            depth_scale: metres per unit of uint16 depth; defaults to the checkpoint's.
            return_probs: also return the class probabilities.
            camera: the intrinsics of the RGB camera the depth is registered to, a
                ``graspsel.Camera`` or ``(fx, fy, cx, cy)``; the metric view needs them (a
                ValueError naming ``camera`` without), the frame view ignores them.

        Returns:
            The ``uint8 (H, W)`` label mask, and with ``return_probs`` also the ``float32
            (C, H, W)`` softmax probabilities.
        """
        rgb_a = rgb_array(rgb)
        size = (rgb.shape[0], rgb.shape[1])
        if not self.depth_channels:
            # The RGB-only baseline ignores depth, so pipelines may pass it unconditionally.
            depth_a = None
        elif depth is None:
            raise ValueError("depth is required by this RGB-D model")
        else:
            default_scale = (self.normalization or {}).get("depth_scale")
            depth_a = depth_array(depth, size, depth_channels=self.depth_channels,
                                  depth_scale=depth_scale, default_scale=default_scale)
        if self.view == "metric":
            probs, (rows, cols) = self._metric_probabilities(rgb_a, depth_a, camera)
            # Outside the view's footprint the probabilities are background's one-hot, whose
            # argmax is 0: the argmax of the block alone gives the same mask, faster.
            mask = np.zeros(size, np.uint8)
            mask[rows, cols] = probs[:, rows, cols].argmax(axis=0)
        else:
            probs = frames.class_probabilities(self.net, rgb_a, depth_a, flip=self.flip,
                                               scales=self.scales,
                                               pad_multiple=self.pad_multiple,
                                               rgb_fill=self._rgb_fill)[0]
            mask = probs.argmax(axis=0).astype(np.uint8)
        if return_probs:
            return mask, probs
        return mask

    def _metric_probabilities(self, rgb: np.ndarray, depth: np.ndarray | None, camera: Any
                              ) -> tuple[np.ndarray, tuple[slice, slice]]:
        """``(C, H, W)`` probabilities of the frame, computed on its metric view, and the frame
        block the view covers (background's one-hot lies outside it)."""
        if depth is None:
            raise ValueError("depth is required by the metric view")
        assert self.px_per_cm is not None
        window = metric.view_window(depth[0, 0], camera, self.px_per_cm,
                                    margin_cm=self.margin_cm)
        rgb_v = metric.to_view(rgb, window, fill=self._rgb_fill)
        depth_v = metric.to_view(depth, window, nearest=True, fill=0.0)
        probs_v = frames.class_probabilities(self.net, rgb_v, depth_v, flip=self.flip,
                                             scales=self.scales, pad_multiple=self.pad_multiple,
                                             rgb_fill=self._rgb_fill)
        # Off the view lies the background the garment rule left out: class 0, certain.
        background = np.zeros(self.num_classes, np.float32)
        background[0] = 1.0
        return (metric.from_view(probs_v, window, fill=background)[0],
                metric.view_footprint(window))

    def __repr__(self) -> str:
        view = "frame" if self.view == "frame" else f"metric {self.px_per_cm:g} px/cm"
        return (f"Segmenter(backend={self.backend!r}, device={str(self.device)!r}, "
                f"threads={self.threads}, classes={self.num_classes}, flip={self.flip}, "
                f"scales={self.scales}, view={view!r})")
