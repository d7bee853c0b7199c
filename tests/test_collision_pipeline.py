"""``SimCfg.collision``: on the generated heightfield the env with Newton's CollisionPipeline ("newton") stands like
the one with MuJoCo-Warp's own collisions ("mujoco"): same base height, the same bodies carry the same load, no
termination, and Newton's per-triangle contacts fit the MuJoCo contact capacity of that mode; also with one
collision pass per policy step (``SimCfg.collision_interval = 4``), whose substeps in between reuse the contacts,
without Newton's per-pair contact reduction (``SimCfg.contact_reduction = False``), and with the feet through Newton's
pipeline instead of the closed-form foot kernel (``SimCfg.leg_collider = "pipeline"``)."""

import pytest
import torch

from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg, SimCfg, TerrainSceneCfg
from terrains import TerrainCfg

STEPS_PER_S = 50


def _standing(
    collision: str, interval: int = 1, reduction: bool = True, feet: str = "analytic"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, tuple[str, ...]]:
    terrain = TerrainSceneCfg(
        kind="generated",
        curriculum=False,
        generator=TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0, border_size=1.0, seed=0),
    )
    env = KiViEnv(
        EnvCfg(
            sim=SimCfg(
                num_envs=4,
                seed=0,
                collision=collision,
                collision_interval=interval,
                contact_reduction=reduction,
                leg_collider=feet,
            ),
            terrain=terrain,
            randomization=RandomizationCfg.nominal(),
        )
    )
    assert (env.collision_pipeline is None) == (collision == "mujoco")
    assert (env.leg_contacts is not None) == (collision == "newton" and feet == "analytic")
    gaps, sim = env.model.shape_gap.numpy(), env.cfg.sim  # per shape: the feet's, and everything else's
    assert sorted(set(gaps.round(6).tolist())) == pytest.approx(sorted({sim.contact_gap, sim.foot_contact_gap}))
    env.reset_all()
    zeros = torch.zeros(env.num_envs, 12)
    for _ in range(2 * STEPS_PER_S):  # settle into the soft stance (README, Known limitations: ~0.235 m)
        _, _, done, _ = env.step(zeros)
        assert not done.any(), f"{collision}: a standing robot must not terminate"
    if env.collision_pipeline is not None:
        assert env.collision_pipeline.reduce_contacts == reduction
        count = int(env.contacts.rigid_contact_count.numpy()[0])
        # Per-triangle heightfield contacts: ~46 per world here (hind shanks down), more at interval 4 (its feet's
        # default gap is 7x wider). The default capacity leaves room for twice that (a robot on its side touches
        # with more bodies); nconmax = 48 would be full.
        capacity = env.cfg.sim.nconmax * env.num_envs
        assert 0 < count <= capacity // 2, f"{count} Newton contacts for MuJoCo's capacity of {capacity}"
        # One collision pass per `interval` substeps (run one step outside the captured graph to count them).
        passes, collide = [], env.collision_pipeline.collide
        env.collision_pipeline.collide = lambda *a, **k: (passes.append(1), collide(*a, **k))
        graph, env.graph = env.graph, None
        env.step(zeros)
        env.graph = graph
        assert len(passes) == env.cfg.sim.decimation // interval
    fz = env.obs_builder.observations(step=True)["est_explicit"][:, 3:].view(-1, 4, 2)[..., 1]
    return env.base_pos[:, 2].clone(), fz.sum(dim=1), torch.norm(env._contact_force, dim=-1), env.layout.body_names


@pytest.fixture(scope="module")
def mujoco_standing():
    return _standing("mujoco")


@pytest.mark.parametrize(
    "interval,reduction,feet",
    [(1, True, "analytic"), (4, True, "analytic"), (1, False, "analytic"), (1, True, "pipeline")],
)
def test_newton_collisions_stand_like_mujoco_collisions(interval, reduction, feet, mujoco_standing):
    z_mj, weight_mj, force_mj, names = mujoco_standing
    z_nt, weight_nt, force_nt, _ = _standing("newton", interval, reduction, feet)
    assert torch.allclose(z_nt, z_mj, atol=0.01), f"base height newton {z_nt.tolist()} vs mujoco {z_mj.tolist()} m"
    assert torch.allclose(weight_nt, torch.ones(4), atol=0.1), f"foot f_z / (m g) with newton: {weight_nt.tolist()}"
    assert torch.allclose(weight_mj, torch.ones(4), atol=0.1)
    # The same legs carry the same load (how a hind leg shares it between shank and foot in the soft stance is
    # statically indeterminate: ~1-2 N apart), and nothing else touches the ground.
    legs = [[i for i, n in enumerate(names) if n.startswith(leg)] for leg in ("FL_", "FR_", "HL_", "HR_")]
    legs_nt = torch.stack([force_nt[:, b].sum(-1) for b in legs], dim=1)
    legs_mj = torch.stack([force_mj[:, b].sum(-1) for b in legs], dim=1)
    assert torch.allclose(legs_nt, legs_mj, atol=3.0), (
        f"load per leg (N): newton {legs_nt.tolist()} vs mujoco {legs_mj.tolist()}"
    )
    upper = [i for i, n in enumerate(names) if not n.endswith(("_shank", "_foot"))]  # base, hips, thighs
    assert len(upper) == 9 and all(len(b) == 4 for b in legs), names
    assert float(force_nt[:, upper].max()) < 1.0 and float(force_mj[:, upper].max()) < 1.0


def test_foot_contact_gap_reaches_the_foot_shapes_only():
    """``SimCfg.foot_contact_gap``: the foot spheres' gap in the built model; every other shape keeps contact_gap."""
    from sim.newton_env.scene import build_model

    model, layout = build_model(
        EnvCfg(sim=SimCfg(num_envs=2, contact_gap=0.004, foot_contact_gap=0.03), terrain=TerrainSceneCfg(kind="flat"))
    )
    gaps = model.shape_gap.numpy()
    robot = layout.robot_shapes
    feet = [w * robot + s for w in range(2) for s in layout.foot_shapes]
    assert len(feet) == 8 and gaps[feet] == pytest.approx(0.03)
    others = [i for i in range(len(gaps)) if i not in feet]  # the other robot shapes and the ground
    assert len(others) == 2 * robot - 8 + 1 and gaps[others] == pytest.approx(0.004)


def test_capacity_and_gap_defaults_follow_the_pipeline_and_bad_values_are_refused():
    assert SimCfg().collision == "newton"
    assert (SimCfg(collision="mujoco").nconmax, SimCfg(collision="mujoco").contact_gap) == (48, 0.01)
    assert (SimCfg().nconmax, SimCfg().contact_gap) == (128, 0.005)
    assert SimCfg().foot_contact_gap == 0.005 and SimCfg(collision="mujoco").foot_contact_gap == 0.01
    # One pass every k substeps: the feet's gap grows by 10 mm per substep without a pass, the other shapes keep
    # contact_gap; explicit gaps are kept.
    k4 = SimCfg(collision_interval=4)
    # The capacity follows the widest gap of a shape with per-triangle contacts: the feet's only through the pipeline.
    assert (k4.contact_gap, k4.foot_contact_gap, k4.nconmax) == (0.005, pytest.approx(0.035), 128)
    assert SimCfg(collision_interval=4, leg_collider="pipeline").nconmax == 256
    assert SimCfg(collision_interval=2, contact_gap=0.004).contact_gap == 0.004
    assert SimCfg(collision_interval=2, contact_gap=0.004).foot_contact_gap == pytest.approx(0.014)
    assert SimCfg(collision_interval=4, foot_contact_gap=0.01).foot_contact_gap == 0.01
    assert (SimCfg(nconmax=64, contact_gap=0.01).nconmax, SimCfg(contact_gap=0.0).contact_gap) == (64, 0.0)
    with pytest.raises(ValueError, match="collision"):
        SimCfg(collision="bullet")
    assert SimCfg().leg_collider == "analytic"
    with pytest.raises(ValueError, match="leg_collider must be 'analytic' or 'pipeline'"):
        SimCfg(leg_collider="gjk")
    with pytest.raises(ValueError, match="contact_gap"):
        SimCfg(contact_gap=-0.001)
    assert SimCfg(contact_gap=0.004).foot_contact_gap == 0.004  # None: the feet keep contact_gap
    with pytest.raises(ValueError, match="foot_contact_gap"):
        SimCfg(foot_contact_gap=-0.01)
    for bad in (dict(speculative_gap_max=-0.01), dict(collision="mujoco", speculative_gap_max=0.03)):
        with pytest.raises(ValueError, match="speculative_gap_max"):
            SimCfg(**bad)
    assert SimCfg(collision_interval=2).collision_interval == 2
    with pytest.raises(ValueError, match="collision_interval must be an int >= 1 that divides decimation"):
        SimCfg(collision_interval=3)
    with pytest.raises(ValueError, match="collision_interval must be an int >= 1"):
        SimCfg(collision_interval=0)
    with pytest.raises(ValueError, match="collision='newton' only"):
        SimCfg(collision="mujoco", collision_interval=2)
    with pytest.raises(ValueError, match="contact_reduction can be turned off for collision='newton' only"):
        SimCfg(collision="mujoco", contact_reduction=False)


@pytest.mark.parametrize("separation, contacts", [(0.008, 1), (0.015, 1), (0.025, 0)])
def test_newton_detects_a_pair_within_the_sum_of_its_shapes_gaps(separation, contacts):
    """What ``SimCfg.contact_gap``'s docstring relies on: with both shapes at a 0.01 m gap Newton's pipeline finds a
    sphere 15 mm above a plane (the sum, 0.02 m) but not one 25 mm above it."""
    import newton
    import warp as wp

    builder = newton.ModelBuilder()
    builder.rigid_gap = 0.01
    body = builder.add_body(xform=wp.transform((0.0, 0.0, 0.1 + separation), wp.quat_identity()))
    builder.add_shape_sphere(body, radius=0.1)
    builder.add_ground_plane()
    model = builder.finalize(device="cpu")
    pipeline = newton.CollisionPipeline(model)
    found = pipeline.contacts()
    pipeline.collide(model.state(), found)
    assert int(found.rigid_contact_count.numpy()[0]) == contacts


def test_physics_breakdown_measures_the_state_it_is_given():
    """``profiling.physics_breakdown`` replays the physics with the last actions held; it restores the state after,
    and its triangle pairs are those of one pass at the state (the legs through Newton's pipeline here, so standing
    feet give some). Times are checked for what each one measured (present, finite, > 0), never against each other:
    on a 2-core CI machine shared by test workers a preempted part can take longer than the whole."""
    import numpy as np

    from sim.newton_env.profiling import physics_breakdown

    terrain = TerrainSceneCfg(
        kind="generated",
        curriculum=False,
        generator=TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0, border_size=1.0, seed=0),
    )
    env = KiViEnv(
        EnvCfg(
            sim=SimCfg(num_envs=4, seed=0, leg_collider="pipeline"),
            terrain=terrain,
            randomization=RandomizationCfg.nominal(),
        )
    )
    env.reset_all()
    actions = 0.5 * torch.randn(env.num_envs, 12, generator=torch.Generator().manual_seed(0))  # the replays move them
    for _ in range(5):
        env.step(actions)
    before = [a.numpy().copy() for a in (env.state.joint_q, env.state.joint_qd, env.state.body_q)]
    out = physics_breakdown(env, steps=10)
    after = [a.numpy() for a in (env.state.joint_q, env.state.joint_qd, env.state.body_q)]
    assert all(np.array_equal(b, a) for b, a in zip(before, after))
    assert all(np.isfinite(out[k]) and out[k] > 0 for k in ("physics_ms", "collision_ms"))
    assert out["collision_share"] == pytest.approx(out["collision_ms"] / out["physics_ms"], abs=1e-3)
    assert out["triangle_pairs_per_world"] > 0 and out["triangle_pairs_max"] <= out["triangle_pair_capacity"]
    assert "leg_contacts_ms" not in out  # the legs went through the pipeline
    analytic = KiViEnv(
        EnvCfg(sim=SimCfg(num_envs=4, seed=0), terrain=terrain, randomization=RandomizationCfg.nominal())
    )
    analytic.reset_all()
    analytic.step(actions)
    split = physics_breakdown(analytic, steps=5)
    assert all(np.isfinite(split[k]) and split[k] > 0 for k in ("physics_ms", "collision_ms", "leg_contacts_ms"))
    assert "triangle_pairs_max" in split  # the terrain's other shapes still go through the pipeline
    with pytest.raises(ValueError, match="repeats=0"):
        physics_breakdown(analytic, steps=5, repeats=0)
