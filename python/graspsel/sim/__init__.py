"""Simulated grasp-and-unfold trials on synthetic scenes (`trial`)."""

from graspsel.sim.trial import TrialResult, grasp_pose, trial

__all__ = ["TrialResult", "grasp_pose", "trial"]
