"""Simulated grasp-and-unfold trials on synthetic scenes (`trial`) and the per-scene unfold
reference (`scene_reference`)."""

from graspsel.sim.reference import reference_pairs, scene_reference
from graspsel.sim.trial import TrialResult, grasp_pose, trial

__all__ = ["TrialResult", "grasp_pose", "reference_pairs", "scene_reference", "trial"]
