"""The random-pixel baselines of the trial benchmarks: one random labelled pixel per side of
the collar, as the paper's "random points" comparison (Table V) picks them."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from graspsel.labels import INNER_EDGE, OUTER_EDGE


def random_grasps(
    scene: Any, rng: np.random.Generator, classes: Sequence[int], *, need_depth: bool = False
) -> list[tuple[float, float, float, float]] | None:
    """One random pixel of ``classes`` per side of the collar's centre column, as
    ``(u, v, du, dv)`` trial tuples, left first; None when the collar or a side is empty.

    The direction is the one `select` would give an outer-edge pixel (away from its nearest
    inner-edge pixel) for outer-edge-only draws, and away from the collar's centre otherwise.

    Args:
        scene: a `graspsel.synth` scene (its ``label`` and ``depth`` are read).
        rng: the generator that draws the pixels.
        classes: label values to draw from.
        need_depth: draw only pixels whose own depth is valid.
    """
    lab = scene.label
    collar = np.argwhere((lab == OUTER_EDGE) | (lab == INNER_EDGE))
    inner = np.argwhere(lab == INNER_EDGE)
    if len(collar) == 0:
        return None
    cv, cu = collar.mean(axis=0)
    cand_all = np.argwhere(np.isin(lab, classes) & ((scene.depth > 0) if need_depth else True))
    out = []
    for left in (True, False):
        cand = cand_all[cand_all[:, 1] < cu] if left else cand_all[cand_all[:, 1] >= cu]
        if len(cand) == 0:
            return None
        r, c = cand[rng.integers(len(cand))]
        if tuple(classes) == (OUTER_EDGE,) and len(inner):
            q = inner[np.argmin(((inner - [r, c]) ** 2).sum(axis=1))]
            du, dv = c - q[1], r - q[0]
        else:
            du, dv = c - cu, r - cv
        n = float(np.hypot(du, dv)) or 1.0
        out.append((float(c), float(r), float(du) / n, float(dv) / n))
    return out
