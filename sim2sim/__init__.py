"""Sim-to-sim: the exported policy in plain MuJoCo on another robot model (e.g. DeepRobotics' Lite3 MJCF).

Uses ``robot_runtime`` (what a robot computer runs), MuJoCo, numpy and OpenCV; nothing of ``sim`` or
``learning`` and no torch. ``scripts/sim2sim.py`` is the command line; see ``docs/DEPLOYMENT.md``.
"""

from sim2sim.model_map import JointMap, ModelMismatchError, map_model
from sim2sim.report import COMMANDS, format_table, summarise, write_json
from sim2sim.scenes import SCENES, Scene, SceneSpec, build_scene, parse_scenes
from sim2sim.simulation import EpisodeResult, PhysicsOptions, Sim2Sim

__all__ = [
    "COMMANDS",
    "SCENES",
    "EpisodeResult",
    "JointMap",
    "ModelMismatchError",
    "PhysicsOptions",
    "Scene",
    "SceneSpec",
    "Sim2Sim",
    "build_scene",
    "format_table",
    "map_model",
    "parse_scenes",
    "summarise",
    "write_json",
]
