"""``SimCfg.collision``: the env with Newton's CollisionPipeline ("newton") stands like the one with MuJoCo-Warp's
own collisions ("mujoco"): same base height, the four feet carry the robot's weight, no termination."""

import pytest
import torch

from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg, SimCfg

STEPS_PER_S = 50


def _standing(collision: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    env = KiViEnv(EnvCfg(sim=SimCfg(num_envs=4, seed=0, collision=collision), randomization=RandomizationCfg.nominal()))
    assert (env.collision_pipeline is None) == (collision == "mujoco")
    env.reset_all()
    zeros = torch.zeros(env.num_envs, 12)
    for _ in range(2 * STEPS_PER_S):  # settle into the soft stance (Known issues: ~0.235 m)
        _, _, done, _ = env.step(zeros)
        assert not done.any(), f"{collision}: a standing robot must not terminate"
    fz = env.obs_builder.observations(step=True)["est_explicit"][:, 3:].view(-1, 4, 2)[..., 1]
    return env.base_pos[:, 2].clone(), fz.sum(dim=1), torch.norm(env._contact_force, dim=-1)


def test_newton_collisions_stand_like_mujoco_collisions():
    z_mj, weight_mj, force_mj = _standing("mujoco")
    z_nt, weight_nt, force_nt = _standing("newton")
    assert torch.all(z_nt > 0.2), f"the base sank: {z_nt.tolist()} m"
    assert torch.allclose(z_nt, z_mj, atol=0.01), f"base height newton {z_nt.tolist()} vs mujoco {z_mj.tolist()} m"
    assert torch.allclose(weight_nt, torch.ones(4), atol=0.1), f"foot f_z / (m g) with newton: {weight_nt.tolist()}"
    assert torch.allclose(weight_mj, torch.ones(4), atol=0.1)
    # The same bodies carry the same load (in the soft stance the hind shanks touch the ground too).
    assert torch.allclose(force_nt, force_mj, atol=2.0), f"contact force per body (N): newton {force_nt[0].tolist()} " \
                                                          f"vs mujoco {force_mj[0].tolist()}"


def test_unknown_collision_pipeline_is_refused():
    with pytest.raises(ValueError, match="collision"):
        SimCfg(collision="bullet")
