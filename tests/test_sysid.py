"""Differentiable hanging-Lite3 rollout and joint identification (sysid/, scripts/sysid.py, docs/SYSID.md).

One leg (FL), a 1 s synthetic log recorded by the project's own Newton description (so the fitted model class
holds the truth), 2 physics substeps per 5 ms control step: the Tape gradient against central differences, a fit
that recovers a known armature and damping, the log's bad-input errors and the script's outputs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim import lite3
from sysid.fit import FitConfig, cut_segments, fit_log, loss_weights
from sysid.hanging import build_hanging_robot
from sysid.log import JointLog, LogError, load_log, save_log
from sysid.params import PARAM_NAMES, JointParams, initial_guess
from sysid.rollout import SegmentRollout
from sysid.synthetic import REFERENCE_MJCF, excitation_targets, mujoco_log, newton_log, synthetic_truth
from tests.conftest import load_script

LEG = tuple(lite3.JOINT_NAMES[:3])
SUBSTEPS = 2
EPS = 0.05  # rad/s friction smoothing
KP, KD = 30.0, 1.0


@pytest.fixture(scope="module")
def leg_log() -> JointLog:
    true = synthetic_truth(LEG, seed=0)
    t, target = excitation_targets(LEG, 1.0, seed=0)
    return newton_log(LEG, true, t, target, kp=KP, kd=KD, substeps=SUBSTEPS, friction_eps=EPS)


def test_gradient_matches_central_differences(leg_log):
    """Tape gradient of the loss vs 5-point central differences, every parameter of the leg, 1e-3 relative.

    Four 0.25 s segments (200 Hz PD, 2 substeps) run side by side. Each kind is checked at the truth with that
    kind moved +10 % (the loss then has a clear slope in it). Featherstone is float32 only, so the loss carries
    ~1e-6 relative roundoff: the steps are 1 % of the value for armature and strength (the loss is strongly curved
    in them) and 5 % for damping and friction (nearly linear, small slopes), and the 5-point stencil cancels the
    h^2 error of the plain central difference."""
    seg, start = cut_segments(leg_log, 50)
    assert seg.shape == (50, 4, 3)
    w_q, w_qd = loss_weights(leg_log)
    robot = build_hanging_robot(LEG, len(start))
    rollout = SegmentRollout(robot, 50, substeps=SUBSTEPS, kp=KP, kd=KD, friction_eps=EPS, weight_q=w_q, weight_qd=w_qd)
    rollout.set_segments(seg)
    rel_step = {"armature": 0.01, "strength": 0.01, "damping": 0.05, "friction": 0.05}
    worst = {}
    for kind in PARAM_NAMES:
        values = leg_log.true.as_dict()
        values[kind] = values[kind] * 1.1
        point = JointParams.from_dict(values)
        _, grad = rollout.loss_and_grad(point)

        def loss_at(j: int, dh: float, kind=kind, point=point) -> float:
            moved = point.as_dict()
            v = moved[kind].copy()
            v[j] += dh
            moved[kind] = v
            return rollout.loss_value(JointParams.from_dict(moved))

        errors = []
        for j in range(3):
            h = rel_step[kind] * point.as_dict()[kind][j]
            fd = (8 * (loss_at(j, h) - loss_at(j, -h)) - (loss_at(j, 2 * h) - loss_at(j, -2 * h))) / (12 * h)
            assert abs(fd) > 0, f"{kind}[{j}]: zero finite difference"
            errors.append(abs(grad[kind][j] - fd) / abs(fd))
        worst[kind] = max(errors)
    assert all(e < 1e-3 for e in worst.values()), worst


def test_fit_recovers_armature_and_damping(leg_log):
    """From the description's armature (0.01) and damping 0.1 N m s/rad, Adam through the Tape recovers the leg's
    armature and damping within 5 % (friction and strength held at their true values)."""
    true = leg_log.true
    start = initial_guess(3)
    initial = JointParams(start.armature, start.damping, true.friction, true.strength)
    cfg = FitConfig(
        segment_steps=20, substeps=SUBSTEPS, iterations=100, lr=0.1, friction_eps=EPS, fit=("armature", "damping")
    )
    result = fit_log(leg_log, cfg, initial=initial)
    err_a = np.abs(result.params.armature / true.armature - 1)
    err_d = np.abs(result.params.damping / true.damping - 1)
    assert np.all(err_a < 0.05) and np.all(err_d < 0.05), (err_a, err_d)
    assert result.loss_after < 1e-2 * result.loss_before
    np.testing.assert_array_equal(result.params.friction, true.friction)  # not fitted: unchanged


def _bad(log: JointLog, tmp_path, **changes):
    path = tmp_path / "bad.npz"
    contents = {"joint_names": np.array(log.joint_names), "t": log.t, "q_target": log.q_target, "q": log.q}
    contents["qd"] = log.qd
    contents.update(changes)
    np.savez(path, **{k: v for k, v in contents.items() if v is not None})
    return path


@pytest.mark.parametrize(
    "case, expect",
    [
        ("wrong_joint_count", "has 4 joint columns but joint_names lists 3 joints"),
        ("not_whole_leg", "not whole legs"),
        ("wrong_rate", "got 100.0 Hz"),
        ("nan", "non-finite values"),
        ("missing_key", "missing key(s) ['qd']"),
        ("unknown_joint", "unknown joint names"),
    ],
)
def test_bad_log_is_one_line_and_exit_2(leg_log, tmp_path, capsys, case, expect):
    log = leg_log
    if case == "wrong_joint_count":
        path = _bad(log, tmp_path, q=np.concatenate([log.q, log.q[:, :1]], axis=1))
    elif case == "not_whole_leg":
        path = _bad(log, tmp_path, joint_names=np.array(LEG[:2]), q_target=log.q_target[:, :2], q=log.q[:, :2])
    elif case == "wrong_rate":
        path = _bad(log, tmp_path, t=log.t * 2.0)
    elif case == "nan":
        q = log.q.copy()
        q[10, 1] = np.nan
        path = _bad(log, tmp_path, q=q)
    elif case == "missing_key":
        path = _bad(log, tmp_path, qd=None)
    else:
        path = _bad(log, tmp_path, joint_names=np.array(["FL_HipX", "FL_HipY", "FL_Ankle"]))
    with pytest.raises(LogError, match=None):
        load_log(path)
    sysid = load_script("sysid")
    rc = sysid.main([str(path), "--out-json", str(tmp_path / "o.json"), "--out-png", str(tmp_path / "o.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("sysid.py: error: ") and expect in err[0], err
    assert not (tmp_path / "o.json").exists()


def test_log_round_trip(leg_log, tmp_path):
    path = save_log(leg_log, tmp_path / "log.npz")
    back = load_log(path)
    assert back.joint_names == leg_log.joint_names
    np.testing.assert_array_equal(back.q, leg_log.q)
    np.testing.assert_array_equal(back.true.armature, leg_log.true.armature)


def test_hanging_legs_are_the_env_robot():
    """Every body and joint of the per-leg hanging model has the mass, centre of mass, inertia, joint frame and axis
    of robots/lite3.usd loaded whole by the env's importer (base fixed); each leg is its own articulation."""
    import newton

    from sim.newton_env.config import DEFAULT_ROBOT_USD

    rb = newton.ModelBuilder()
    rb.add_usd(str(DEFAULT_ROBOT_USD), floating=False, enable_self_collisions=False, load_visual_shapes=False)
    whole = rb.finalize(device="cpu")
    legs = build_hanging_robot(lite3.JOINT_NAMES, 1, requires_grad=False).model

    def by_name(model, labels):
        return {label.rsplit("/", 1)[-1]: i for i, label in enumerate(labels)}

    for names, field_names in (
        ((model.body_label for model in (legs, whole)), ("body_mass", "body_com", "body_inertia")),
        ((model.joint_label for model in (legs, whole)), ("joint_X_p", "joint_X_c")),
    ):
        idx_legs, idx_whole = (by_name(m, labels) for m, labels in zip((legs, whole), names))
        shared = sorted(set(idx_legs) & set(idx_whole) - {"base", "joint_1"})
        assert len(shared) >= 16, shared
        for field in field_names:
            a = getattr(legs, field).numpy()[[idx_legs[n] for n in shared]]
            b = getattr(whole, field).numpy()[[idx_whole[n] for n in shared]]
            np.testing.assert_allclose(a, b, atol=1e-7, err_msg=field)
    np.testing.assert_allclose(legs.joint_axis.numpy(), whole.joint_axis.numpy())
    assert legs.articulation_count == 4 and whole.articulation_count == 1


def test_synthetic_newton_script_writes_json_and_png(tmp_path):
    sysid = load_script("sysid")
    out = tmp_path / "fit.json"
    argv = ["--synthetic", "--synthetic-source", "newton", "--legs", "HR", "--duration", "0.3", "--iterations", "3"]
    argv += ["--segment-steps", "20", "--substeps", "1", "--out-json", str(out), "--out-png", str(tmp_path / "f.png")]
    assert sysid.main(argv) == 0
    report = json.loads(out.read_text())
    assert report["log"]["joint_names"] == ["HR_HipX", "HR_HipY", "HR_Knee"]
    row = report["parameters"]["HR_Knee.armature"]
    assert {"fitted", "true", "relative_error", "unit"} <= set(row)
    assert report["loss_after"] <= report["loss_before"]
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_mujoco_reference_tracks_the_newton_description():
    """DeepRobotics' MuJoCo model and the project's description, same parameters and targets, stay within a few
    mrad of each other over 1 s: the MuJoCo path records a usable log (the residual is the thigh centre-of-mass
    difference between DeepRobotics' MJCF and URDF, docs/SYSID.md)."""
    if not REFERENCE_MJCF.is_file():
        pytest.skip(f"DeepRobotics' MuJoCo model not found at {REFERENCE_MJCF} (../shared is absent)")
    true = synthetic_truth(LEG, seed=0)
    t, target = excitation_targets(LEG, 1.0, seed=0)
    mj = mujoco_log(LEG, true, t, target, kp=KP, kd=KD)
    nw = newton_log(LEG, true, t, target, kp=KP, kd=KD, substeps=5, friction_eps=EPS)
    rms = np.sqrt(np.mean((mj.q - nw.q) ** 2, axis=0))
    assert np.all(rms < 0.01), rms
    assert np.ptp(mj.q, axis=0).min() > 0.1  # every joint moved
