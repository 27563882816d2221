"""The depth-normalised ("metric") view: the garment found in the depth and resampled so that one
centimetre on it is a fixed number of pixels, and class probabilities mapped back to the frame.

numpy and OpenCV only, so that both backends (and the training transforms) share it.

The garment rule (``find_garment``): depth is split into smooth layers by removing every valid
pixel whose depth differs from a 4-neighbour's by more than ``2 cm + 3 % of its depth`` (the
silhouette against the background, and holes, separate layers); the connected pieces that cover
at least 0.01 m² on their surface are the candidate layers; the garment is the union of those
whose mean depth lies within 0.35 m of the nearest one (a hanging garment's folds and a collar
in front of the body may split it into several pieces), and its distance z is the median depth
of their pixels. The window is the garment's bounding box with a 4 cm margin, clipped to the
frame, and its scale ``px_per_cm * 100 * z / f`` (per axis: fx for columns, fy for rows).

The mapping between frame and view works on pixel centres: view column u sees frame column
``x = x0 + (u + 0.5) / sx - 0.5``, frame column x lies at view column ``(x + 0.5 - x0) * sx -
0.5``; both resamplers are separable (bilinear, or nearest for labels and depth), and what
falls outside the source is a fill value (the mean colour, no depth, ignore, background).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_PX_PER_CM",
    "LAYER_SPAN_M",
    "MARGIN_CM",
    "MAX_VIEW_PIXELS",
    "MIN_LAYER_AREA_M2",
    "NoGarmentError",
    "ViewWindow",
    "camera_tuple",
    "check_view_spec",
    "find_garment",
    "from_view",
    "to_view",
    "view_footprint",
    "view_window",
]

# The scale chosen by measurement for the recipe (docs/models.md, "The metric view": the
# synthetic outer-edge band about 8 px wide, a garment at 0.6-1.4 m about half the pixels of a
# 640x480 frame). A model's own scale is the one its checkpoint records.
DEFAULT_PX_PER_CM = 7.0
# The garment-finding rule's constants (module docstring).
MIN_LAYER_AREA_M2 = 0.01
LAYER_SPAN_M = 0.35
MARGIN_CM = 4.0
_JUMP_M, _JUMP_REL = 0.02, 0.03
# Larger than any garment at any px_per_cm graspsel uses: a near layer that big is a wall.
MAX_VIEW_PIXELS = 4_000_000
# The layer search runs on a frame subsampled to at most this many columns (speed).
_SEARCH_WIDTH = 320


class NoGarmentError(ValueError):
    """The garment rule found no garment in a frame's depth (too little depth, no surface large
    enough, or a near surface too large to be one); the message starts with ``depth:``.

    Its own class so that a caller scoring many frames (``graspsel eval --at frame``) can tell
    a frame the metric view cannot segment from an argument that is wrong.
    """


@dataclass(frozen=True)
class ViewWindow:
    """Where the metric view lies in a frame.

    Attributes:
        x0: the frame column (pixel-edge coordinates, 0 = the frame's left edge) of the view's
            left edge.
        y0: the same for rows.
        sx: view pixels per frame pixel along columns.
        sy: the same along rows.
        size: the view's (height, width).
        frame_size: the frame's (height, width).
        distance: the garment's distance z, metres.
        px_per_cm: the view's pixels per centimetre on the garment.
    """

    x0: float
    y0: float
    sx: float
    sy: float
    size: tuple[int, int]
    frame_size: tuple[int, int]
    distance: float
    px_per_cm: float


def camera_tuple(camera: Any) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` of a ``graspsel.Camera`` or a 4-sequence, checked; a ValueError
    naming ``camera`` otherwise."""
    if camera is None:
        raise ValueError("camera: the metric view needs the intrinsics (a graspsel.Camera or "
                         "(fx, fy, cx, cy)); got None")
    if all(hasattr(camera, k) for k in ("fx", "fy", "cx", "cy")):
        values = [camera.fx, camera.fy, camera.cx, camera.cy]
    else:
        try:
            values = list(camera)
        except TypeError:
            raise ValueError(f"camera must be a graspsel.Camera or (fx, fy, cx, cy), got "
                             f"{type(camera).__name__}") from None
    if len(values) != 4:
        raise ValueError(f"camera must hold 4 numbers (fx, fy, cx, cy), got {len(values)}")
    try:
        fx, fy, cx, cy = (float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"camera must hold numbers (fx, fy, cx, cy), got {values!r}") from None
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise ValueError(f"camera: fx and fy must be positive and all four finite, got "
                         f"{(fx, fy, cx, cy)}")
    return fx, fy, cx, cy


def find_garment(depth: np.ndarray, fx: float, fy: float
                 ) -> tuple[float, tuple[int, int, int, int]]:
    """The garment's distance and bounding box by the rule of the module docstring.

    Args:
        depth: ``(H, W)`` metres, 0 (or non-finite) = no depth.
        fx: focal length along columns, pixels.
        fy: focal length along rows, pixels.

    Returns:
        ``(z, (top, left, bottom, right))``: metres, and the box in frame pixels (bottom and
        right exclusive).

    Raises:
        NoGarmentError: no usable depth, or no layer large enough to be a garment (a
            ValueError naming depth).
    """
    import cv2

    depth = np.asarray(depth, np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must have shape (H, W), got {depth.shape}")
    height, width = depth.shape
    k = max(1, -(-width // _SEARCH_WIDTH))
    d = depth[::k, ::k].copy()
    d[~np.isfinite(d)] = 0.0
    valid = d > 0
    if valid.sum() < max(50, 0.01 * valid.size):
        raise NoGarmentError(f"depth: only {100 * valid.mean():.2f} % of the pixels have depth; "
                             "the metric view finds the garment in the depth and needs it")
    jump = _JUMP_M + _JUMP_REL * d
    smooth = valid.copy()
    for axis in (0, 1):
        diff = np.abs(np.diff(d, axis=axis))
        both = valid.take(range(d.shape[axis] - 1), axis) & valid.take(
            range(1, d.shape[axis]), axis)
        # A neighbour that is a hole is no jump: holes inside the garment must not cut it.
        big = both & (diff > np.minimum(jump.take(range(d.shape[axis] - 1), axis),
                                        jump.take(range(1, d.shape[axis]), axis)))
        lead = [slice(None)] * 2
        lead[axis] = slice(0, -1)
        smooth[tuple(lead)] &= ~big
        lead[axis] = slice(1, None)
        smooth[tuple(lead)] &= ~big
    count, comp = cv2.connectedComponents(smooth.astype(np.uint8), connectivity=4)
    comp = comp.ravel()
    flat = d.ravel()
    area = np.bincount(comp, weights=(flat * k) ** 2 / (fx * fy), minlength=count)
    pixels = np.bincount(comp, minlength=count)
    mean = np.bincount(comp, weights=flat, minlength=count) / np.maximum(pixels, 1)
    big_layers = [i for i in range(1, count) if area[i] >= MIN_LAYER_AREA_M2]
    if not big_layers:
        raise NoGarmentError(f"depth: no smooth surface of at least {MIN_LAYER_AREA_M2} m² "
                             "(no garment in front of a background); the metric view needs one")
    near = min(mean[i] for i in big_layers)
    chosen = [i for i in big_layers if mean[i] <= near + LAYER_SPAN_M]
    member = np.isin(comp, chosen).reshape(d.shape)
    z = float(np.median(d[member]))
    rows = np.flatnonzero(member.any(axis=1))
    cols = np.flatnonzero(member.any(axis=0))
    # One search pixel more on each side: the jump's own pixels on the garment's side were
    # removed with the background's.
    box = (max(0, (int(rows[0]) - 1) * k), max(0, (int(cols[0]) - 1) * k),
           min(height, (int(rows[-1]) + 2) * k), min(width, (int(cols[-1]) + 2) * k))
    return z, box


def view_window(depth: np.ndarray, camera: Any, px_per_cm: float, *,
                margin_cm: float = MARGIN_CM) -> ViewWindow:
    """The metric view's window on a frame: the garment's box plus ``margin_cm``, at
    ``px_per_cm`` pixels per centimetre at the garment's distance.

    Args:
        depth: ``(H, W)`` metres, 0 = no depth.
        camera: a ``graspsel.Camera`` or ``(fx, fy, cx, cy)``.
        px_per_cm: view pixels per centimetre on the garment.
        margin_cm: context around the garment's box, centimetres.
    """
    fx, fy, _, _ = camera_tuple(camera)
    if not (isinstance(px_per_cm, (int, float)) and math.isfinite(px_per_cm)
            and 0 < px_per_cm <= 100):
        raise ValueError(f"px_per_cm must be in (0, 100], got {px_per_cm!r}")
    z, (top, left, bottom, right) = find_garment(depth, fx, fy)
    height, width = depth.shape
    mx = margin_cm / 100.0 * fx / z
    my = margin_cm / 100.0 * fy / z
    x0, x1 = max(0.0, left - mx), min(float(width), right + mx)
    y0, y1 = max(0.0, top - my), min(float(height), bottom + my)
    # Whole frame pixels: at px_per_cm of the frame's own scale the view is then the frame.
    x0, y0, x1, y1 = math.floor(x0), math.floor(y0), math.ceil(x1), math.ceil(y1)
    sx = px_per_cm * 100.0 * z / fx
    sy = px_per_cm * 100.0 * z / fy
    size = (max(1, math.ceil((y1 - y0) * sy)), max(1, math.ceil((x1 - x0) * sx)))
    if size[0] * size[1] > MAX_VIEW_PIXELS:
        raise NoGarmentError(f"depth: the near surface at {z:.2f} m spans "
                             f"{(x1 - x0) / fx * z:.2f} x {(y1 - y0) / fy * z:.2f} m, a "
                             f"{size[1]}x{size[0]} view at {px_per_cm} px/cm (more than "
                             f"{MAX_VIEW_PIXELS} pixels); no garment in front of a background?")
    return ViewWindow(float(x0), float(y0), float(sx), float(sy), size, (height, width), z,
                      float(px_per_cm))


def _on_source(pos: np.ndarray, n_in: int, nearest: bool) -> np.ndarray:
    """Which resampling positions ``pos`` (pixel-centre coordinates) take a source value rather
    than the fill: nearest, the rounded index lies on the source; bilinear, the position lies
    within the source's outer pixel edges."""
    if nearest:
        idx = np.floor(pos + 0.5)
        return (idx >= 0) & (idx < n_in)
    return (pos >= -0.5) & (pos <= n_in - 0.5)


def _taps(pos: np.ndarray, n_in: int, nearest: bool
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """1-D resampling at source positions ``pos`` (pixel-centre coordinates): low and high
    indices, the weight of high, and which positions lie on the source."""
    inside = _on_source(pos, n_in, nearest)
    if nearest:
        idx = np.clip(np.floor(pos + 0.5).astype(np.intp), 0, n_in - 1)
        return idx, idx, np.zeros(pos.shape, np.float32), inside
    low = np.floor(pos).astype(np.intp)
    frac = (pos - low).astype(np.float32)
    high = np.clip(low + 1, 0, n_in - 1)
    low = np.clip(low, 0, n_in - 1)
    return low, high, frac, inside


def _resample(x: np.ndarray, rows: np.ndarray, cols: np.ndarray, nearest: bool,
              fill: Any) -> np.ndarray:
    """``x (N, C, H, W)`` sampled at source rows ``rows`` and columns ``cols`` (pixel-centre
    coordinates), ``fill`` (a scalar or one value per channel) off the source."""
    lo, hi, f, in_r = _taps(rows, x.shape[-2], nearest)
    if nearest:
        out = x[..., lo, :]
    else:
        out = x[..., lo, :] * (1 - f[:, None]) + x[..., hi, :] * f[:, None]
    lo, hi, f, in_c = _taps(cols, x.shape[-1], nearest)
    out = out[..., lo] if nearest else out[..., lo] * (1 - f) + out[..., hi] * f
    out = np.ascontiguousarray(out, dtype=x.dtype if nearest else np.float32)
    fill_a = np.broadcast_to(np.asarray(fill, out.dtype).reshape(-1, 1, 1), out.shape[1:])
    off = ~(in_r[:, None] & in_c[None, :])
    if off.any():
        out[:, :, off] = fill_a[:, off]
    return out


def to_view(x: np.ndarray, window: ViewWindow, *, nearest: bool = False,
            fill: Any = 0.0) -> np.ndarray:
    """Frame ``(N, C, H, W)`` resampled into the view ``(N, C, h, w)``.

    Args:
        x: the frame's arrays.
        window: from :func:`view_window`.
        nearest: nearest neighbour (labels, depth: holes stay holes), else bilinear.
        fill: the value of view pixels off the frame (a scalar or one per channel).
    """
    h, w = window.size
    rows = window.y0 + (np.arange(h, dtype=np.float64) + 0.5) / window.sy - 0.5
    cols = window.x0 + (np.arange(w, dtype=np.float64) + 0.5) / window.sx - 0.5
    return _resample(x, rows, cols, nearest, fill)


def _frame_positions(window: ViewWindow) -> tuple[np.ndarray, np.ndarray]:
    """The view positions (pixel-centre coordinates) of the frame's rows and columns."""
    height, width = window.frame_size
    rows = (np.arange(height, dtype=np.float64) + 0.5 - window.y0) * window.sy - 0.5
    cols = (np.arange(width, dtype=np.float64) + 0.5 - window.x0) * window.sx - 0.5
    return rows, cols


def _span(inside: np.ndarray) -> slice:
    """The run of True in a monotonic mapping's ``inside`` (one run, or none) as a slice."""
    hits = np.flatnonzero(inside)
    return slice(int(hits[0]), int(hits[-1]) + 1) if hits.size else slice(0, 0)


def view_footprint(window: ViewWindow, *, nearest: bool = False) -> tuple[slice, slice]:
    """The block of frame rows and columns that :func:`from_view` takes from the view; every
    frame pixel outside it gets the fill. One block, because the mapping is monotonic along
    each axis.

    Args:
        window: from :func:`view_window`.
        nearest: as for :func:`from_view` (bilinear reaches half a view pixel further).
    """
    return _footprint(window, *_frame_positions(window), nearest)


def _footprint(window: ViewWindow, rows: np.ndarray, cols: np.ndarray, nearest: bool
               ) -> tuple[slice, slice]:
    """:func:`view_footprint` from the frame's view positions already computed."""
    h, w = window.size
    return _span(_on_source(rows, h, nearest)), _span(_on_source(cols, w, nearest))


def from_view(x: np.ndarray, window: ViewWindow, *, nearest: bool = False,
              fill: Any = 0.0) -> np.ndarray:
    """View ``(N, C, h, w)`` mapped back to the frame ``(N, C, H, W)`` (the inverse of
    :func:`to_view`).

    Only the frame block the view covers (:func:`view_footprint`) is resampled, the rest is
    written with ``fill`` directly: a garment fills a sixth of a 1280x720 frame, and the
    frame-sized gather was a fifth of a metric ``predict`` there (docs/pipeline.md).

    Args:
        x: the view's arrays (e.g. class probabilities).
        window: from :func:`view_window`.
        nearest: nearest neighbour (labels), else bilinear (probabilities).
        fill: the value of frame pixels outside the view (e.g. background's one-hot).
    """
    rows, cols = _frame_positions(window)
    r, c = _footprint(window, rows, cols, nearest)
    dtype = x.dtype if nearest else np.float32
    out = np.empty((*x.shape[:2], *window.frame_size), dtype)
    out[...] = np.asarray(fill, dtype).reshape(-1, 1, 1)
    if r.stop > r.start and c.stop > c.start:
        out[:, :, r, c] = _resample(x, rows[r], cols[c], nearest, fill)
    return out


def check_view_spec(value: Any, where: str) -> dict[str, Any] | None:
    """A model's recorded view, checked: None (trained on frames as they come) or
    ``{"kind": "metric", "px_per_cm": p}``; a ValueError naming ``where`` otherwise.

    Args:
        value: the record (a checkpoint's ``config["data"]["view"]``, an ONNX file's
            ``graspsel.view`` metadata, a recipe's ``data.view``).
        where: names the record in the message.
    """
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be null or an object {{kind: metric, px_per_cm: P}}, "
                         f"got {type(value).__name__}")
    if value.get("kind") != "metric":
        raise ValueError(f"{where}: kind must be 'metric', got {value.get('kind')!r}")
    unknown = sorted(set(value) - {"kind", "px_per_cm", "margin_cm"})
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (kind, px_per_cm, margin_cm)")
    out: dict[str, Any] = {"kind": "metric"}
    for key, default, top in (("px_per_cm", None, 100.0), ("margin_cm", MARGIN_CM, 100.0)):
        v = value.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and 0 < v <= top):
            raise ValueError(f"{where}: {key} must be a number in (0, {top:g}], got {v!r}")
        out[key] = float(v)
    return out
