"""Build the Newton model: the Lite3 replicated into ``num_envs`` worlds over one shared static ground."""

from __future__ import annotations

from dataclasses import dataclass

import newton
import numpy as np
import warp as wp

from sim import lite3
from sim.newton_env.config import EnvCfg


@dataclass
class SceneLayout:
    """Index facts of the replicated model (per world; every world is identical)."""

    bodies_per_world: int
    shapes_per_world: int
    coords_per_world: int  # 7 (free joint) + 12
    dofs_per_world: int  # 6 + 12
    base_body: int  # local body index of the base
    foot_bodies: tuple[int, ...]  # local body indices, FL FR HL HR
    thigh_bodies: tuple[int, ...]
    non_foot_bodies: tuple[int, ...]  # base, hips, thighs, shanks
    foot_shapes: tuple[int, ...]  # local shape indices of the foot spheres
    shank_shapes: tuple[int, ...]  # local shape indices of the shanks' capsules
    robot_shapes: int  # shapes of one robot
    body_names: tuple[str, ...]
    joint_names: tuple[str, ...]


def _robot_builder(cfg: EnvCfg) -> newton.ModelBuilder:
    rb = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(rb)
    rb.default_shape_cfg.mu = cfg.robot.friction
    rb.rigid_gap = cfg.sim.contact_gap
    rb.add_usd(str(cfg.robot.usd_path), floating=True, enable_self_collisions=False)
    foot_bodies = {b for b, label in enumerate(rb.body_label) if label.rsplit("/", 1)[-1] in lite3.FOOT_NAMES}
    for s, body in enumerate(rb.shape_body):
        if body in foot_bodies:
            rb.shape_gap[s] = cfg.sim.foot_contact_gap
    names = tuple(label.rsplit("/", 1)[-1] for label in rb.joint_label)
    revolute = [n for n, t in zip(names, rb.joint_type) if t == newton.JointType.REVOLUTE]
    if tuple(revolute) != lite3.JOINT_NAMES:
        raise ValueError(
            f"{cfg.robot.usd_path}: revolute joints {revolute} are not in the canonical order {lite3.JOINT_NAMES}"
        )
    # The PD law is explicit (sim.newton_env.pd_control): switch off the implicit drives of the asset.
    for i in range(len(rb.joint_target_ke)):
        rb.joint_target_ke[i] = 0.0
        rb.joint_target_kd[i] = 0.0
    # Default standing pose, base on the ground.
    rb.joint_q[2] = lite3.standing_base_height() + cfg.robot.spawn_height_margin
    rb.joint_q[7:19] = list(lite3.lite3_description().default_joint_pos)
    return rb


def build_model(cfg: EnvCfg, terrain=None) -> tuple[newton.Model, SceneLayout]:
    """Build and finalize the model on ``cfg.sim.device``.

    Args:
        terrain: a ``terrains.Terrain`` for ``cfg.terrain.kind == "generated"``; ignored for flat ground.
    """
    rb = _robot_builder(cfg)
    body_names = tuple(label.rsplit("/", 1)[-1] for label in rb.body_label)
    joint_names = tuple(label.rsplit("/", 1)[-1] for label in rb.joint_label)

    def idx(name: str) -> int:
        return body_names.index(name)

    feet = tuple(idx(n) for n in lite3.FOOT_NAMES)
    thighs = tuple(idx(f"{leg}_thigh") for leg in lite3.LEGS)
    non_feet = tuple(i for i in range(len(body_names)) if i not in feet)
    foot_shapes = tuple(s for s, b in enumerate(rb.shape_body) if b in feet)
    shanks = tuple(idx(f"{leg}_shank") for leg in lite3.LEGS)
    shank_shapes = tuple(s for s, b in enumerate(rb.shape_body) if b in shanks)
    layout = SceneLayout(
        bodies_per_world=rb.body_count,
        shapes_per_world=rb.shape_count,
        coords_per_world=rb.joint_coord_count,
        dofs_per_world=rb.joint_dof_count,
        base_body=idx(lite3.BASE_NAME),
        foot_bodies=feet,
        thigh_bodies=thighs,
        non_foot_bodies=non_feet,
        foot_shapes=foot_shapes,
        shank_shapes=shank_shapes,
        robot_shapes=rb.shape_count,
        body_names=body_names,
        joint_names=joint_names,
    )

    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.rigid_gap = cfg.sim.contact_gap
    builder.replicate(rb, cfg.sim.num_envs)
    ground_cfg = newton.ModelBuilder.ShapeConfig(mu=cfg.terrain.friction)
    if cfg.terrain.kind == "flat":
        builder.add_ground_plane(cfg=ground_cfg)
    else:
        if terrain is None:
            raise ValueError("EnvCfg.terrain.kind is 'generated' but no terrain was given to build_model")
        from terrains.newton_terrain import add_terrain_to_builder

        add_terrain_to_builder(builder, terrain, shape_cfg=ground_cfg)
    model = builder.finalize(device=cfg.sim.device)
    return model, layout


def world_body_index(layout: SceneLayout, num_envs: int, local: tuple[int, ...]) -> np.ndarray:
    """Global body indices ``(num_envs, len(local))`` of local body indices in every world."""
    return np.arange(num_envs)[:, None] * layout.bodies_per_world + np.asarray(local)[None, :]


def world_shape_index(layout: SceneLayout, num_envs: int, local: tuple[int, ...]) -> np.ndarray:
    """Global shape indices ``(num_envs, len(local))`` of local shape indices in every world (``replicate()`` lays
    the robots' shapes out world after world; the terrain comes after them)."""
    return np.arange(num_envs)[:, None] * layout.shapes_per_world + np.asarray(local)[None, :]


def wp_device(cfg: EnvCfg) -> wp.context.Device:
    return wp.get_device(cfg.sim.device)
