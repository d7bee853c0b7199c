"""The observation layout is one table (``sim/newton_env/observation_layout.py``): the env's groups hold, in each
term's columns, that term's quantity computed here from the simulator state; the deployment contract's
``observation`` of the committed checkpoint is what it was before the table existed; docs/DEPLOYMENT.md section 4
holds the rendered table; the estimator's velocity diagnostic reads the table's columns; importing it loads no
Warp."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sim import lite3
from sim.newton_env.config import ObservationCfg
from sim.newton_env.observation_layout import (
    CRITIC,
    EXPLICIT,
    GROUPS,
    POLICY,
    ObsGroupLayout,
    ObsTerm,
    contract_layout,
    markdown_table,
    term_scale,
)

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "kivi.pt"

# ``build_contract(...)["observation"]`` of checkpoints/kivi.pt, as json.dumps wrote it before the layout table
# existed (the contract hard-coded this list): the table must reproduce it to the byte.
EXPECTED_CONTRACT_OBSERVATION = (
    '{"dim": 45, "history_length": 10, "layout": [{"name": "ang_vel", "slice": [0, 3], "scale": [0.25, 0.25, 0.25], '
    '"description": "base angular velocity in the base frame (rad/s) * scale (IMU gyro)"}, {"name": '
    '"projected_gravity", "slice": [3, 6], "scale": [1.0, 1.0, 1.0], "description": "unit gravity direction in the '
    'base frame, (0, 0, -1) when level"}, {"name": "command", "slice": [6, 9], "scale": [2.0, 2.0, 0.25], '
    '"description": "velocity command (vx m/s, vy m/s, yaw rate rad/s) in the base frame * scale"}, {"name": '
    '"joint_pos", "slice": [9, 21], "scale": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], '
    '"description": "q - default_joint_pos (rad), joint order \'joints.names\'"}, {"name": "joint_vel", "slice": '
    '[21, 33], "scale": [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05], "description": '
    '"qd (rad/s) * scale"}, {"name": "last_action", "slice": [33, 45], "scale": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, '
    '1.0, 1.0, 1.0, 1.0, 1.0, 1.0], "description": "a_{t-1}: previous \'actions\' output (clipped to '
    '+-action_clip), zeros at episode start"}]}'
)


# --- the table ----------------------------------------------------------------------------------------------------
def test_groups_are_contiguous_and_sized():
    for group in GROUPS.values():
        sizes = {t.name: 7 for t in group.terms if t.size is None}
        slices = group.slices(sizes)
        assert list(slices) == group.names()
        stops = [0] + [s.stop for s in slices.values()]
        assert [s.start for s in slices.values()] == stops[:-1], f"{group.name}: terms leave gaps or overlap"
        assert group.dim(sizes) == stops[-1]
    assert POLICY.dim() == 45 and EXPLICIT.dim() == 11
    assert CRITIC.term("proprio").size == POLICY.dim()
    assert CRITIC.dim() == 3 + 45 + 8 and "height_scan" not in CRITIC.slices()  # sensors off
    assert CRITIC.dim({"height_scan": 187}) == 3 + 45 + 8 + 187
    assert CRITIC.slice("foot_forces") == slice(48, 56) and EXPLICIT.slice("foot_forces") == slice(3, 11)
    assert EXPLICIT.slice("lin_vel") == CRITIC.slice("lin_vel") == slice(0, 3)


def test_bad_sizes_and_scales_are_refused():
    with pytest.raises(ValueError, match="term 'lin_vel' has size 3, got 4"):
        CRITIC.slices({"lin_vel": 4})
    with pytest.raises(KeyError, match="no term 'height'"):
        CRITIC.slices({"height": 5})
    with pytest.raises(ValueError, match="must be an int > 0"):
        CRITIC.slices({"height_scan": 0})
    with pytest.raises(KeyError, match="absent"):
        CRITIC.slice("height_scan")
    with pytest.raises(ValueError, match="term names repeat"):
        ObsGroupLayout("g", (POLICY.terms[0], POLICY.terms[0]), "doc")
    with pytest.raises(ValueError, match=r"ObservationCfg.command_scale must be a float or 3 floats"):
        ObservationCfg(command_scale=(2.0, 2.0))
    with pytest.raises(ValueError, match=r"ObservationCfg.noise_joint_vel must be a float >= 0"):
        ObservationCfg(noise_joint_vel=-0.1)
    with pytest.raises(ValueError, match="no fixed size"):
        term_scale(ObsTerm("x", None, "m", "base", "d"), ObservationCfg())


def test_scales_and_noise_come_from_the_config():
    cfg = ObservationCfg(ang_vel_scale=0.5, command_scale=(1.0, 3.0, 0.5), joint_vel_scale=0.1, noise_ang_vel=0.4)
    scales = POLICY.scales(cfg)
    s = POLICY.slices()
    assert scales[s["ang_vel"]] == [0.5] * 3 and scales[s["command"]] == [1.0, 3.0, 0.5]
    assert scales[s["joint_vel"]] == [0.1] * 12 and scales[s["joint_pos"]] == [1.0] * 12
    noise = POLICY.noise_amplitudes(cfg)
    assert noise[s["ang_vel"]] == [0.4 * 0.5] * 3 and noise[s["command"]] == [0.0] * 3
    assert noise[s["joint_vel"]] == [cfg.noise_joint_vel * 0.1] * 12
    assert POLICY.noise_amplitudes(ObservationCfg(noise=False)) == [0.0] * 45
    layout = contract_layout(cfg)
    assert [e["name"] for e in layout] == POLICY.names()
    assert layout[0]["scale"] == [0.5] * 3 and layout[2]["scale"] == [1.0, 3.0, 0.5]


def test_importing_the_layout_loads_no_warp():
    probe = (
        "import sys; import sim.newton_env.observation_layout, sim.newton_env.config, learning.estimator.losses; "
        "print('warp' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "False", "importing the observation layout imported Warp"


# --- the deployment contract and its doc --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def committed_policy():
    if not CHECKPOINT.is_file():
        pytest.skip(f"{CHECKPOINT} is absent")
    from learning.deploy import load_policy

    return load_policy(str(CHECKPOINT))


def test_contract_observation_of_the_committed_checkpoint_is_unchanged(committed_policy):
    from learning.deploy import PolicyGraph, build_contract

    contract = build_contract(PolicyGraph(committed_policy.actor), committed_policy.variant)
    assert json.dumps(contract["observation"]) == EXPECTED_CONTRACT_OBSERVATION


def test_a_checkpoint_of_another_obs_width_is_refused(tmp_path):
    if not CHECKPOINT.is_file():
        pytest.skip(f"{CHECKPOINT} is absent")
    from learning.checkpoint import CheckpointMismatchError
    from learning.deploy import load_policy

    ckpt = torch.load(CHECKPOINT, map_location="cpu", weights_only=True)
    shapes = ckpt["kivi"]["obs_shapes"]
    shapes["policy"] = [44]
    shapes["proprio_history"] = [shapes["proprio_history"][0], 44]
    path = tmp_path / "narrow.pt"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointMismatchError, match="its o_t has 44 entries, .* 45"):
        load_policy(str(path))


def test_deployment_doc_holds_the_rendered_table():
    text = (ROOT / "docs" / "DEPLOYMENT.md").read_text()
    section = re.search(r"^## 4\. .*?(?=^## 5\. )", text, flags=re.S | re.M)
    assert section, "docs/DEPLOYMENT.md has no section 4 followed by a section 5"
    table = re.search(
        r"<!-- observation-layout: begin[^>]*-->\n(.*?)\n<!-- observation-layout: end -->", section[0], re.S
    )
    assert table, "section 4 of docs/DEPLOYMENT.md lacks the observation-layout markers"
    assert table[1] == markdown_table(), "regenerate it: python -m sim.newton_env.observation_layout"


# --- readers of the layout ----------------------------------------------------------------------------------------
def test_velocity_diagnostic_reads_the_velocity_columns():
    from learning.estimator.config import EstimatorLossCfg
    from learning.estimator.losses import estimator_loss

    g = torch.Generator().manual_seed(0)
    e = torch.randn(2, 3, EXPLICIT.dim(), generator=g)
    out = {
        "z_mu": torch.zeros(2, 3, 4),
        "z_logvar": torch.zeros(2, 3, 4),
        "o_next_hat": torch.zeros(2, 3, 45),
        "e_hat": e.clone(),
    }
    targets = {"explicit": e, "next_obs": torch.zeros(2, 3, 45), "next_valid": torch.ones(2, 3)}
    out["e_hat"][..., EXPLICIT.slice("foot_forces")] += 1.0
    _, terms = estimator_loss(out, targets, EstimatorLossCfg())
    assert terms["velocity_mse"] == 0.0 and terms["explicit"] > 0.0
    out["e_hat"][..., EXPLICIT.slice("lin_vel")] += 2.0
    _, terms = estimator_loss(out, targets, EstimatorLossCfg())
    assert torch.isclose(terms["velocity_mse"], torch.tensor(4.0))


# --- the env's groups against the simulator state ----------------------------------------------------------------
@pytest.fixture(scope="module")
def stepped_env():
    """4 worlds on flat ground with clean sensors and training noise, after 4 steps of random actions; returns the
    env and the last actions."""
    from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg, SimCfg, TerrainSceneCfg
    from sim.newton_env.sensors import SensorsCfg

    cfg = EnvCfg(
        sim=SimCfg(num_envs=4, seed=5),
        randomization=RandomizationCfg.nominal(),
        terrain=TerrainSceneCfg(flat_size=12.0),
        sensors=SensorsCfg.clean(),
    )
    env = KiViEnv(cfg)
    g = torch.Generator().manual_seed(1)
    actions = None
    for _ in range(4):
        actions = (torch.rand(4, 12, generator=g) - 0.5) * 0.8
        env.step(actions)
    return env, actions


def _expected_from_state(env, actions: torch.Tensor) -> dict[str, torch.Tensor]:
    """Each term's quantity, unscaled, computed from the Newton state (not from the env's derived views)."""
    from sim.newton_env.quaternion import quat_rotate_inverse

    n = env.num_envs
    q, qd = env._q, env._qd  # free joint (pos 3, quat xyzw 4) + 12 joints; qd: (lin 3, ang 3) world + 12
    quat = q[:, 3:7]
    default = torch.tensor([lite3.DEFAULT_JOINT_POS[name.split("_")[1]] for name in lite3.JOINT_NAMES])
    force = env._contact_force[:, list(env.layout.foot_bodies)]  # (N, 4, 3) N, world
    weight = lite3.lite3_description().total_mass * 9.81
    clip = env.cfg.observations.foot_force_clip
    per_foot = torch.stack([force[..., :2].norm(dim=-1), force[..., 2]], dim=-1) / weight  # (N, 4, 2)
    lo, hi = env.cfg.observations.height_scan_clip
    points = env.sensors.scanner.num_base_points
    return {
        "ang_vel": quat_rotate_inverse(quat, qd[:, 3:6]),
        "projected_gravity": quat_rotate_inverse(quat, torch.tensor([0.0, 0.0, -1.0]).expand(n, 3)),
        "command": env.commands,
        "joint_pos": q[:, 7:19] - default,
        "joint_vel": qd[:, 6:18],
        "last_action": actions,
        "lin_vel": quat_rotate_inverse(quat, qd[:, 0:3]),
        "foot_forces": per_foot.clamp(-clip, clip).reshape(n, 8),
        # flat ground at z = 0: every scan point reads the terrain (0) minus the base height
        "height_scan": (-q[:, 2:3]).clamp(lo, hi).expand(n, points),
    }


def test_every_term_of_the_env_is_its_quantity(stepped_env):
    env, actions = stepped_env
    cfg = env.cfg.observations
    obs = env.get_observations()
    expected = _expected_from_state(env, actions)
    sizes = {"height_scan": env.sensors.scanner.num_base_points}
    critic, policy = obs["critic"], obs["policy"]
    assert critic.shape == (4, CRITIC.dim(sizes)) and policy.shape == (4, POLICY.dim())
    assert obs["est_explicit"].shape == (4, EXPLICIT.dim())
    clean = critic[:, CRITIC.slice("proprio", sizes)]
    for term in POLICY.terms:
        s = POLICY.slice(term.name)
        scale = torch.tensor(term_scale(term, cfg))
        torch.testing.assert_close(clean[:, s], expected[term.name] * scale, atol=1e-5, rtol=1e-5, msg=term.name)
    for group in (CRITIC, EXPLICIT):
        for name in ("lin_vel", "foot_forces"):
            got = obs[group.name][:, group.slice(name, sizes if group is CRITIC else None)]
            torch.testing.assert_close(got, expected[name], atol=1e-5, rtol=1e-5, msg=f"{group.name}.{name}")
    scan = critic[:, CRITIC.slice("height_scan", sizes)]
    torch.testing.assert_close(scan, expected["height_scan"], atol=1e-4, rtol=0)
    torch.testing.assert_close(scan, obs["est_height_scan"], atol=0, rtol=0)
    assert expected["foot_forces"].abs().sum() > 0 and (expected["command"] != 0).any()  # non-trivial values


def test_the_env_scales_its_own_views_exactly(stepped_env):
    """Bit for bit: o_t's columns are the env's derived views times ``ObservationCfg``'s scales (as before)."""
    env, _ = stepped_env
    cfg = env.cfg.observations
    clean = env.obs_builder.proprio()
    views = {
        "ang_vel": env.base_ang_vel * cfg.ang_vel_scale,
        "projected_gravity": env.projected_gravity,
        "command": env.commands * torch.tensor(cfg.command_scale),
        "joint_pos": env.joint_pos - env.default_joint_pos,
        "joint_vel": env.joint_vel * cfg.joint_vel_scale,
        "last_action": env.actions,
    }
    for name, slc in POLICY.slices().items():
        assert torch.equal(clean[:, slc], views[name]), name


def test_training_noise_is_per_term(stepped_env):
    env, _ = stepped_env
    cfg = env.cfg.observations
    obs = env.get_observations()
    sizes = {"height_scan": env.sensors.scanner.num_base_points}
    diff = (obs["policy"] - obs["critic"][:, CRITIC.slice("proprio", sizes)]).abs()
    assert torch.equal(obs["proprio_history"][:, -1], obs["policy"])
    amplitude = torch.tensor(POLICY.noise_amplitudes(cfg))
    for term in POLICY.terms:
        d, a = diff[:, POLICY.slice(term.name)], amplitude[POLICY.slice(term.name)]
        if term.noise is None:
            assert torch.all(d == 0), term.name
        else:
            assert torch.all(d <= a + 1e-6) and d.max() > 0.3 * a.max(), term.name
