"""scripts/play.py: progress print, chase-camera video (frame count, robot visible), animated USD, bad inputs."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import sim  # noqa: E402,F401
from tests.conftest import load_script  # noqa: E402


@pytest.fixture(scope="module")
def play():
    return load_script("play")


def test_video_and_usd(play, kivi_ckpt, tmp_path, capsys):
    import cv2
    from pxr import Usd

    video, usd = tmp_path / "v" / "out.mp4", tmp_path / "out.usda"
    rc = play.main(
        [
            "--checkpoint",
            str(kivi_ckpt),
            "--num-envs",
            "2",
            "--seconds",
            "0.4",
            "--device",
            "cpu",
            "--video",
            str(video),
            "--usd",
            str(usd),
            "--fps",
            "25",
            "--collision",
            "mujoco",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "collision mujoco" in text and "env 1: distance" in text and "terrain level" in text and "falls" in text
    import re

    m = re.search(r"\|v_xy - cmd\| \[([^\]]*)\] m/s, \|w_z - cmd\| \[([^\]]*)\] rad/s", text)
    assert m, "no tracking-error line"
    for group in m.groups():
        errors = [float(v) for v in group.split(",")]
        assert len(errors) == 2 and all(0.0 <= e < 5.0 for e in errors), errors
    expected = 1 + 20 // 2  # initial frame + every 2nd of 20 policy steps
    cap = cv2.VideoCapture(str(video))
    assert cap.isOpened()
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    assert len(frames) == expected
    assert frames[0].shape == (240, 640, 3)
    chase = frames[-1][:, :320].astype(int)  # BGR
    orange = (chase[..., 2] > 180) & (chase[..., 1] > 80) & (chase[..., 1] < 190) & (chase[..., 0] < 90)
    assert orange.sum() > 50, "the robot's base (orange) is not visible in the chase camera"
    stage = Usd.Stage.Open(str(usd))
    assert stage.GetEndTimeCode() >= expected - 1
    sampled = [
        a
        for p in stage.Traverse()
        for a in p.GetAttributes()
        if a.GetName().startswith("xformOp") and a.GetNumTimeSamples() >= expected
    ]
    assert sampled, "no time-sampled transforms in the USD"


def test_chase_camera_robot_differs_from_terrain():
    import warp as wp

    from evaluation.eval_env import make_eval_env
    from evaluation.scenarios import ScenarioCfg, build_scenario
    from sim.render import ChaseCamera

    scn = build_scenario("high_platform", ScenarioCfg(seconds=1.0))
    env = make_eval_env("blind", scn.terrain, 1, 1.0)
    cam = ChaseCamera(env)
    with_robot = cam.render(0).astype(int)
    assert with_robot.std() > 10
    cam._shape_type = wp.array(np.zeros(0, np.int32), dtype=int, device=env.wp_device)  # robot removed
    terrain_only = cam.render(0).astype(int)
    diff = np.abs(with_robot - terrain_only).sum(axis=2) > 30
    assert diff.sum() > 200, "robot pixels do not differ from the terrain"
    h, w = diff.shape
    assert diff[h // 4 :, w // 4 : 3 * w // 4].sum() > 0.8 * diff.sum()  # and the robot is in the middle


def test_bad_inputs(play, kivi_ckpt, tmp_path, capsys):
    base = ["--num-envs", "1", "--seconds", "0.1", "--device", "cpu"]
    assert play.main(["--checkpoint", str(tmp_path / "nope.pt")] + base) == 2
    assert "does not exist" in capsys.readouterr().err
    assert play.main(["--checkpoint", str(kivi_ckpt), "--variant", "zebra"] + base) == 2
    assert "unknown variant 'zebra'" in capsys.readouterr().err
    assert play.main(["--checkpoint", str(kivi_ckpt), "--variant", "blind"] + base) == 2
    assert "variant 'kivi', not 'blind'" in capsys.readouterr().err
    assert play.main(["--checkpoint", str(kivi_ckpt), "--command", "1,2"] + base) == 2
    assert "--command" in capsys.readouterr().err
