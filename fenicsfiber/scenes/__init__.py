"""Scenes: short TOML files naming what to build and compute."""

from fenicsfiber.scenes.schema import Scene, load_scene, parse_scene

__all__ = ["Scene", "load_scene", "parse_scene"]
