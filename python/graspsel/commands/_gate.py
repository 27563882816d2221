"""The probability gate's flags, shared by `graspsel grasp` and `graspsel demo`."""

from __future__ import annotations

import argparse
from typing import Any

# The gate these commands use unless told otherwise: with its fallback it beat the paper's rule
# in 500 simulated trials (418 against 391 successes; docs/experiments.md, row
# B-prob-0.9-fallback). Pipeline's own default stays the paper's rule, so a segmenter that
# returns no probabilities works there unchanged.
DEFAULT_MIN_OUTER_PROB = 0.9
DEFAULT_TRIM_OUTER_TIPS = False


def _prob_or_off(text: str) -> float | None:
    """--min-outer-prob's value: a probability, or ``off`` for no gate (checked with the other
    flags, so that a bad value ends in the commands' one-line error form)."""
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--min-outer-prob: expected a probability or 'off', got {text!r}"
                         ) from None
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"--min-outer-prob: must lie in 0..1, got {value:g}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--min-outer-prob", default=str(DEFAULT_MIN_OUTER_PROB),
                   metavar="P|off",
                   help="choose grasps only among predicted outer-edge pixels of outer-edge "
                   f"probability P or more (Pipeline(min_outer_prob=P)); default "
                   f"{DEFAULT_MIN_OUTER_PROB:g}, the best measured in the simulated trials "
                   "(docs/experiments.md); 'off': the paper's rule on the whole mask")
    p.add_argument("--trim-outer-tips", action=argparse.BooleanOptionalAction,
                   default=DEFAULT_TRIM_OUTER_TIPS,
                   help="relabel the ends of the predicted outer-edge bands before choosing "
                   "(Pipeline(trim_outer_tips=True); default "
                   f"{'on' if DEFAULT_TRIM_OUTER_TIPS else 'off'})")
    p.add_argument("--prob-fallback", action=argparse.BooleanOptionalAction, default=None,
                   help="where the filters (--min-outer-prob, --trim-outer-tips) leave fewer "
                   "than two grasps, choose on a less filtered mask, down to the whole mask "
                   "(Pipeline(prob_fallback=True)); on by default while a filter is on")


def options(args: argparse.Namespace) -> dict[str, Any]:
    """Pipeline's ``min_outer_prob``, ``trim_outer_tips`` and ``prob_fallback`` from the flags,
    checked."""
    gate, tips = _prob_or_off(str(args.min_outer_prob)), bool(args.trim_outer_tips)
    if args.prob_fallback and gate is None and not tips:
        raise ValueError("--prob-fallback: needs a filter to fall back from (--min-outer-prob "
                         "is off and --trim-outer-tips is not given)")
    # Unset, the fallback follows the filters: on with one, off without.
    fallback = (gate is not None or tips) if args.prob_fallback is None else args.prob_fallback
    return {"min_outer_prob": gate, "trim_outer_tips": tips, "prob_fallback": fallback}
