"""Scenes: objects as particle sets, builders, edit operators, descriptions."""

from jaxvl.scene.core import PALETTE, Scene, SceneError, SceneObject

__all__ = ["PALETTE", "Scene", "SceneError", "SceneObject"]
