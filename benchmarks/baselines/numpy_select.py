"""SPEC §2 in vectorised NumPy/SciPy (k-d tree + box sums): the baseline `select` is timed against.

Written independently of the Rust core from the spec's text, so that agreement between the two
means something. It follows the same documented tie rules: nearest inner pixel by smallest
(squared distance, row, column), flatness compared at ``FLATNESS_RESOLUTION``, then smallest
(row, column).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter
from scipy.spatial import cKDTree

RESOLUTION = 1e-12


def nearest_offsets(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """(du, dv) from each outer (row, col) to its nearest inner pixel, ties by (row, col)."""
    tree = cKDTree(inner)
    k = min(16, len(inner))
    while True:
        dist, idx = tree.query(outer, k=k)
        dist = dist.reshape(len(outer), -1)
        idx = idx.reshape(len(outer), -1)
        d2 = np.rint(dist**2).astype(np.int64)
        # Enough neighbours were asked for when the farthest returned one is strictly farther
        # than the nearest, for every pixel (or all inner pixels were returned).
        if k == len(inner) or (d2[:, -1] > d2[:, 0]).all():
            break
        k = min(4 * k, len(inner))
    cand = inner[idx]  # (n, k, 2) rows and cols
    key = np.where(d2 == d2[:, :1], 0, 1)
    # Lexicographic (tie flag, row, col): among the nearest, the smallest row then column.
    order = np.lexsort((cand[..., 1], cand[..., 0], key), axis=1)
    best = cand[np.arange(len(outer)), order[:, 0]]
    return np.stack([outer[:, 1] - best[:, 1], outer[:, 0] - best[:, 0]], axis=1)


def window_sum(x: np.ndarray, radius: int) -> np.ndarray:
    size = 2 * radius + 1
    return uniform_filter(x, size=size, mode="constant", cval=0.0) * size * size


def flatness_map(mask: np.ndarray, *, radius: int = 3, min_neighbours: int | None = None,
                 flatness: str = "paper", outer_label: int = 1, inner_label: int = 2
                 ) -> np.ndarray:
    if min_neighbours is None:
        min_neighbours = 2 * radius
    out = np.full(mask.shape, np.nan)
    is_outer = mask == outer_label
    outer = np.argwhere(is_outer)
    inner = np.argwhere(mask == inner_label)
    if len(outer) == 0 or len(inner) == 0:
        return out
    off = nearest_offsets(outer, inner).astype(np.float64)
    length = np.hypot(off[:, 0], off[:, 1])
    c = np.zeros(mask.shape)
    s = np.zeros(mask.shape)
    c[outer[:, 0], outer[:, 1]] = off[:, 0] / length
    s[outer[:, 0], outer[:, 1]] = off[:, 1] / length
    m = np.rint(window_sum(is_outer.astype(np.float64), radius))
    with np.errstate(invalid="ignore", divide="ignore"):
        mc = window_sum(c, radius) / m
        ms = window_sum(s, radius) / m
        if flatness == "circular":
            f = np.maximum(1.0 - np.hypot(mc, ms), 0.0)
        else:
            a = s * c
            mu = mc * ms
            f = window_sum(a * a, radius) / m - 2 * mu * window_sum(a, radius) / m + mu * mu
            f = np.maximum(f, 0.0)
    ok = is_outer & (m - 1 >= min_neighbours)
    out[ok] = f[ok]
    return out


def neighbour_depth(depth_m: np.ndarray) -> np.ndarray:
    """Mean valid depth of the 4 neighbours of every pixel (NaN where none)."""
    valid = np.isfinite(depth_m) & (depth_m > 0)
    z = np.where(valid, depth_m, 0.0)
    total = np.zeros_like(z)
    count = np.zeros_like(z)
    total[1:] += z[:-1]
    count[1:] += valid[:-1]
    total[:-1] += z[1:]
    count[:-1] += valid[1:]
    total[:, 1:] += z[:, :-1]
    count[:, 1:] += valid[:, :-1]
    total[:, :-1] += z[:, 1:]
    count[:, :-1] += valid[:, 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def select_pixels(mask: np.ndarray, depth: np.ndarray, *, depth_scale: float | None = None,
                  **kw) -> list[tuple[str, int, int, float]]:
    """[(side, u, v, F)], left first: the pixels `graspsel.select` should choose."""
    f = flatness_map(mask, **kw)
    outer_label = kw.get("outer_label", 1)
    inner_label = kw.get("inner_label", 2)
    pts = np.argwhere((mask == outer_label) | (mask == inner_label))
    if not np.isfinite(f).any() or len(pts) == 0:
        return []
    if depth_scale is None:
        depth_scale = 0.001 if np.issubdtype(depth.dtype, np.integer) else 1.0
    z = neighbour_depth(depth.astype(np.float64) * depth_scale)
    centre_u = pts[:, 1].mean()
    rows, cols = np.nonzero(np.isfinite(f) & np.isfinite(z))
    keys = np.rint(f[rows, cols] / RESOLUTION)
    out = []
    for side, on_side in (("left", cols < centre_u), ("right", cols >= centre_u)):
        if not on_side.any():
            continue
        r, c, k = rows[on_side], cols[on_side], keys[on_side]
        i = np.lexsort((c, r, k))[0]
        out.append((side, int(c[i]), int(r[i]), float(f[r[i], c[i]])))
    return out
