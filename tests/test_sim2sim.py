"""sim2sim: reference kinematics vs our description, the model mapping and its errors, the depth camera, standing
under the contract's PD with zero actions, a short episode of the committed checkpoint on DeepRobotics' MJCF, and the
command line.

Tests that need DeepRobotics' model read it from ``../shared/reference/lite3/`` and skip when it is absent.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from robot_runtime import OnnxPolicy, load_contract, parse_contract
from sim import lite3
from sim2sim import kinematics
from sim2sim.depth_camera import RayCastDepthCamera
from sim2sim.model_map import ModelMismatchError, map_model
from sim2sim.scenes import SCENES, build_scene, parse_scenes
from sim2sim.simulation import PhysicsOptions, Sim2Sim
from tests.test_robot_runtime import tiny_contract, write_tiny_policy

ROOT = Path(__file__).resolve().parents[1]
REFERENCE_MJCF = ROOT.parent / "shared" / "reference" / "lite3" / "mjcf" / "mjcf" / "Lite3.xml"


@pytest.fixture(scope="module")
def mjcf() -> Path:
    if not REFERENCE_MJCF.is_file():
        pytest.skip(f"DeepRobotics' Lite3 MJCF not found at {REFERENCE_MJCF} (../shared is absent)")
    return REFERENCE_MJCF


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory) -> OnnxPolicy:
    return OnnxPolicy(write_tiny_policy(tmp_path_factory.mktemp("zero"), mode="zero"))


def _description_fk(leg: str, q: dict[str, float]) -> np.ndarray:
    """Foot centre in the base frame from ``sim.lite3``'s joint table (origins and signed axes)."""
    from sim2sim.kinematics import axis_rotation

    desc = lite3.lite3_description()
    rot, pos = np.eye(3), np.zeros(3)
    for kind in ("HipX", "HipY", "Knee"):
        j = next(j for j in desc.joints if j.name == f"{leg}_{kind}")
        pos = pos + rot @ np.array(j.origin)
        rot = rot @ axis_rotation(j.axis, q[kind])
    ankle = next(j for j in desc.joints if j.name == f"{leg}_ankle")
    return pos + rot @ np.array(ankle.origin)


def test_reference_kinematics_is_our_description():
    rng = np.random.default_rng(0)
    for _ in range(20):
        for leg in lite3.LEGS:
            q = {k: float(rng.uniform(*lite3.POSITION_LIMITS[k])) for k in lite3.JOINT_KINDS}
            np.testing.assert_allclose(
                kinematics.reference_foot_position(leg, q["HipX"], q["HipY"], q["Knee"]),
                _description_fk(leg, q),
                atol=1e-9,
            )
    d = lite3.DEFAULT_JOINT_POS
    foot = kinematics.reference_foot_position("FL", d["HipX"], d["HipY"], d["Knee"])
    assert -foot[2] == pytest.approx(lite3.leg_drop(d["HipY"], d["Knee"]), abs=1e-9)


def test_reference_model_maps(mjcf):
    scene = build_scene(mjcf, SCENES["flat"])
    jm = map_model(scene.model, parse_contract(tiny_contract()))
    assert jm.warnings == []
    assert jm.model_order[0] == "FL_HipX_joint" and jm.foot_radius == pytest.approx(0.022)
    np.testing.assert_allclose(jm.mjcf_effort_limit, 30.0)  # the MJCF's ctrlrange, uniform


def _edited(mjcf: Path, edit) -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_file(str(mjcf))
    edit(spec)
    return spec.compile()


def _joint(spec, name):
    return next(j for b in spec.bodies for j in b.joints if j.name == name)


@pytest.mark.parametrize(
    "edit, match",
    [
        (
            lambda s: (
                setattr(_joint(s, "FR_Knee_joint"), "name", "FR_knee_motor"),
                setattr(s.actuator("FR_Knee_joint_ctrl"), "target", "FR_knee_motor"),
            ),
            r"\['FR_Knee'\] have no matching",
        ),
        (lambda s: setattr(_joint(s, "HL_HipX_joint"), "axis", [1.0, 0.0, 0.0]), "HL_HipX.*axis is flipped"),
        (lambda s: setattr(s.body("FL_FOOT"), "pos", [0.0, 0.0, -0.25]), "FL foot at the default pose"),
        (
            lambda s: setattr(s.site("imu_site"), "quat", [math.cos(0.5), 0.0, 0.0, math.sin(0.5)]),
            "gyro on site 'imu_site'.*rotated",
        ),
        (lambda s: setattr(s.option, "gravity", [0.0, 0.0, 9.81]), "gravity"),
        (
            lambda s: (
                setattr(_joint(s, "FL_Knee_joint"), "range", [-2.792, -0.524]),
                setattr(_joint(s, "FL_Knee_joint"), "axis", [0.0, 1.0, 0.0]),
            ),
            "FL_Knee.*mirrored",
        ),
    ],
)
def test_mapping_errors_name_the_mismatch(mjcf, edit, match):
    with pytest.raises(ModelMismatchError, match=match):
        map_model(_edited(mjcf, edit), parse_contract(tiny_contract()))


def test_depth_camera_sees_the_terrain_only(mjcf):
    contract = parse_contract(tiny_contract())
    scene = build_scene(mjcf, SCENES["step_0.20"])
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[2] = 0.3
    d.qpos[3] = 1.0
    d.qpos[7:] = contract.default_pos
    mujoco.mj_forward(m, d)
    cam = RayCastDepthCamera(m, contract.depth, 64, 48, scene.terrain_group)
    depth = cam.render_m(d, 1)
    origin, rot = cam.pose(d, 1)
    np.testing.assert_allclose(origin, [0.29, 0.0, 0.34])
    # pixel-centre rays end on the terrain: the plane before x = 1.5 m, the step's face at x = 1.5 m, its top beyond
    where = {}
    for v, u in ((47, 32), (30, 10), (24, 32), (8, 32), (4, 32), (4, 60)):
        x, _, z = origin + rot @ (cam.dirs_cam[v * 64 + u] * depth[v, u])
        where[v, u] = "face" if abs(x - 1.5) < 1e-6 and -1e-6 <= z <= 0.2 + 1e-6 else "top" if x > 1.5 else "plane"
        assert where[v, u] == "face" or z == pytest.approx(0.2 if x > 1.5 else 0.0, abs=1e-6), (v, u, x, z)
    assert (where[47, 32], where[8, 32], where[4, 32]) == ("plane", "face", "top")
    # bottom-centre ray: 28.5 deg below the axis, 58.5 deg below the horizon, z-depth = slant range x cos(28.5 deg)
    slant = 0.34 / math.sin(math.radians(30 + 28.5))
    assert depth[47, 32] == pytest.approx(slant * math.cos(math.radians(28.5)), rel=0.01)
    mm = cam.render_mm(d, 1)
    assert mm.dtype == np.uint16 and mm[0].min() > 2000  # the top rows look beyond the 2 m clip


def test_zero_actions_stand_under_the_contract_pd(mjcf, zero_policy):
    sim = Sim2Sim(zero_policy, mjcf, SCENES["flat"], PhysicsOptions(timestep=0.001))
    heights, tilt = [], []

    def record(s: Sim2Sim, t: float) -> None:
        heights.append(s.data.qpos[2])
        tilt.append(-s.state().projected_gravity[2])

    res = sim.run_episode((0.0, 0.0, 0.0), False, np.random.default_rng(0), 2.0, on_step=record)
    assert not res.fell and len(heights) == 100
    # the default pose (0.308 m) sags into the weak PD (kp 30) and settles near 0.24 m (torso bottom ~0.18 m up)
    h = np.array(heights[25:])
    assert 0.22 < h.min() and h.max() < 0.30
    assert min(tilt) > 0.97  # upright: within ~14 deg of level
    assert abs(res.progress_x) < 0.15 and res.saturation == 0.0  # the base settles ~0.1 m back over its feet


def test_committed_checkpoint_walks_on_the_reference_model(mjcf, tmp_path):
    from learning.deploy import export_policy

    onnx_path = tmp_path / "policy.onnx"
    export_policy(
        str(ROOT / "checkpoints" / "kivi.pt"),
        onnx_path=str(onnx_path),
        json_path=str(tmp_path / "policy.json"),
        verify=False,
    )
    contract = load_contract(tmp_path / "policy.json")  # the exported contract parses with the robot runtime
    assert contract.uses_vision and contract.depth.update_period_steps == 5
    sim = Sim2Sim(OnnxPolicy(onnx_path), mjcf, SCENES["flat"], PhysicsOptions(armature=0.01))
    res = sim.run_episode((0.5, 0.0, 0.0), False, np.random.default_rng(0), 3.0)
    assert not res.fell and res.progress_x > 0.6 and res.vx_mean > 0.3


def test_scene_and_option_errors(mjcf, zero_policy):
    with pytest.raises(ValueError, match="unknown scene.*stairs"):
        parse_scenes("flat,stairs")
    assert [s.name for s in parse_scenes("all")] == list(SCENES)
    with pytest.raises(ValueError, match="does not divide the PD period"):
        Sim2Sim(zero_policy, mjcf, SCENES["flat"], PhysicsOptions(timestep=0.002))
    with pytest.raises(ValueError, match="armature"):
        PhysicsOptions(armature=-1.0)
    scene = build_scene(mjcf, SCENES["rough"], seed=3)
    assert 0.0 < scene.ground_height(3.0, 0.5) <= 0.08 and scene.ground_height(-1.0, 0.0) == 0.0


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "sim2sim.py"), *args], cwd=ROOT, capture_output=True, text=True
    )


def test_cli_errors(tmp_path, mjcf, capsys):
    from sim2sim.cli import main

    policy = write_tiny_policy(tmp_path / "p", mode="zero")
    cases = [
        ((["--policy", str(tmp_path / "nope.onnx"), "--mjcf", str(mjcf)]), 1, "--policy .* does not exist"),
        ((["--policy", str(policy), "--mjcf", str(tmp_path / "nope.xml")]), 1, "--mjcf .* does not exist"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--scenes", "moon"]), 2, "unknown scene"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--commands", "jump"]), 2, "unknown command"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--vision", "foggy"]), 2, "--vision"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--timestep", "0.003"]), 2, "does not divide"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--pd-hz", "120"]), 2, "not a whole multiple"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--episodes", "0"]), 2, "--episodes"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--armature", "nan"]), 2, "--armature"),
        ((["--policy", str(policy), "--mjcf", str(policy)]), 1, "MJCF .* cannot be loaded"),
        ((["--policy", str(policy), "--contract", str(mjcf), "--mjcf", str(mjcf)]), 1, "not readable JSON"),
        ((["--policy", str(policy), "--mjcf", str(mjcf), "--json", str(tmp_path / "no" / "x.json")]), 1, "folder"),
    ]
    for args, code, pattern in cases:
        try:
            rc = main(args)
        except SystemExit as e:  # argparse
            rc = e.code
        err = capsys.readouterr().err
        assert rc == code, (args, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and re.search(pattern, lines[0]), (args, err)
    out = _cli("--policy", str(tmp_path / "nope.onnx"), "--mjcf", str(mjcf))  # the script: same line, no traceback
    assert out.returncode == 1 and out.stderr.strip().splitlines() == [
        f"sim2sim.py: error: --policy {tmp_path / 'nope.onnx'} does not exist"
    ]


def test_cli_rows_json_and_video(tmp_path, mjcf):
    policy = write_tiny_policy(tmp_path / "p", mode="zero")
    js, video = tmp_path / "rows.json", tmp_path / "ep.mp4"
    out = _cli(
        "--policy", str(policy), "--mjcf", str(mjcf), "--scenes", "flat,step_0.10", "--commands", "fwd_0.5,turn",
        "--episodes", "1", "--seconds", "0.4", "--settle", "0.2", "--json", str(js), "--video", str(video),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    rows = json.loads(js.read_text())
    assert [(r["scene"], r["blocked"], r["command"]) for r in rows] == [
        ("flat", False, "fwd_0.5"),
        ("flat", False, "turn"),
        ("flat", True, "fwd_0.5"),
        ("flat", True, "turn"),
        ("step_0.10", False, "fwd_0.5"),  # a turn never reaches the step: skipped there
        ("step_0.10", True, "fwd_0.5"),
    ]
    for key in ("falls", "episodes", "vel_err", "yaw_drift", "max_torque", "saturation", "passed", "armature"):
        assert key in rows[0]
    assert rows[0]["episodes"] == 1 and rows[0]["falls"] == 0 and rows[0]["vel_err"] > 0.3  # zero actions do not walk
    assert rows[4]["passed"] == 0 and rows[0]["passed"] is None
    assert rows[0]["armature"] == 0.0 and rows[0]["pd_hz"] == 200.0  # what ran: the MJCF's armature, the contract's PD
    assert "| flat | clean | fwd_0.5 | 0/1 |" in out.stdout and "turning commands skipped" in out.stdout
    import cv2

    cap = cv2.VideoCapture(str(video))
    ok, frame = cap.read()
    assert ok and frame.shape == (240, 320, 3) and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 10


def test_sim2sim_imports_no_training_code():
    code = (
        "import sys, sim2sim, sim2sim.cli, sim2sim.video; "
        "print(sorted(m for m in ('torch', 'warp', 'sim', 'learning', 'evaluation') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
