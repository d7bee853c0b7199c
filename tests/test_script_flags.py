"""scripts/play.py and scripts/export_policy.py refuse, in one line with exit status 2 and before any work, a flag
that would do nothing with the others given (``--follow`` without ``--video``, ``--opset`` with ``--format
torchscript``, ...)."""

from __future__ import annotations

import pytest

from tests.conftest import ROOT, load_script

CHECKPOINT = ROOT / "checkpoints" / "kivi.pt"  # only its existence is checked before the refusal


@pytest.fixture(scope="module")
def scripts():
    if not CHECKPOINT.is_file():
        pytest.skip(f"{CHECKPOINT} is absent")
    return {name: load_script(name) for name in ("play", "export_policy")}


PLAY = ["--checkpoint", str(CHECKPOINT), "--device", "cpu", "--num-envs", "2"]
EXPORT = ["--checkpoint", str(CHECKPOINT)]


@pytest.mark.parametrize(
    ("script", "argv", "message"),
    [
        ("play", PLAY + ["--follow", "1"], "play.py: error: --follow picks the env of the video: it needs --video"),
        ("play", PLAY + ["--fps", "10"], "play.py: error: --fps is the frame rate of --video / --usd"),
        ("play", PLAY + ["--fps", "0"], "play.py: error: --fps must be in (0, 50], got 0.0"),  # range first
        ("play", PLAY + ["--follow", "2", "--video", "v.mp4"], "play.py: error: --follow must be in [0, 1], got 2"),
        (
            "export_policy",
            EXPORT + ["--format", "onnx", "--torchscript", "p.pt"],
            "export_policy.py: error: --torchscript sets the TorchScript file: it does nothing with --format onnx",
        ),
        (
            "export_policy",
            EXPORT + ["--format", "torchscript", "--opset", "18"],
            "export_policy.py: error: --opset sets the ONNX opset: it does nothing with --format torchscript",
        ),
        (
            "export_policy",
            EXPORT + ["--no-verify", "--tolerance", "1e-3"],
            "export_policy.py: error: --tolerance bounds the closed-loop check: it does nothing with --no-verify",
        ),
    ],
)
def test_a_flag_that_would_do_nothing_is_refused(scripts, script, argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative output names land here (none is written: the refusal comes first)
    capsys.readouterr()
    assert scripts[script].main(argv) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(message), captured.err
    assert captured.out == "" and not any(tmp_path.iterdir())
