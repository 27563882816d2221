"""Synthetic hanging-garment RGB-D scenes with exact four-class labels (`generate_scene`)."""

from graspsel.synth.scene import GENERATOR_VERSION, Scene, SceneParams, generate_scene

__all__ = ["GENERATOR_VERSION", "Scene", "SceneParams", "generate_scene"]
