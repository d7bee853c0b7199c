"""Bad input to the scripts ends in one line on stderr and a non-zero exit, never a traceback, and before the env is
built; a checkpoint is loaded without running code stored in it; Ctrl-C saves a final checkpoint; a killed save
leaves the previous checkpoint loadable and nothing that a resume would pick (docs/ERRORS.md).

The table runs every case in this process with the env constructors replaced by a function that fails the test
(so each case must be refused before any env exists); a few cases per script also run as real processes, to see
the exit code and stderr exactly as a user does.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import sim  # noqa: E402,F401,I001  (thread policy before torch)

import pytest  # noqa: E402
import torch  # noqa: E402
from synthetic_vec_env import SyntheticVecEnv  # noqa: E402

from learning import make_runner  # noqa: E402
from learning.checkpoint import (  # noqa: E402
    CheckpointError,
    UnsafeCheckpointError,
    latest_checkpoint,
    load_checkpoint,
    save_atomic,
    trusted_checkpoints,
)
from tests.conftest import load_script  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(2)
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")


# --- files ------------------------------------------------------------------------------------------------------
class OpenMarker:
    """Unpickling this creates ``path`` (``open(path, "w")``): what a malicious checkpoint could do."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return open, (self.path, "w")


class SystemMarker(OpenMarker):
    def __reduce__(self):
        return os.system, (f"touch {self.path}",)


def _runner_checkpoint(path: Path, variant: str = "kivi", depth_hw=(48, 64)) -> Path:
    """A real KiViRunner checkpoint of a small untrained runner (synthetic env; depth (2,48,64) as train.py's)."""
    torch.manual_seed(0)
    runner = make_runner(SyntheticVecEnv(num_envs=4, depth_hw=depth_hw, seed=1), variant, log_dir=None)
    runner.save(str(path))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("files")
    f = {"dir": d, "marker": d / "MARKER", "marker2": d / "MARKER2"}
    f["kivi"] = _runner_checkpoint(d / "kivi.pt")
    f["small_depth"] = _runner_checkpoint(d / "small_depth.pt", depth_hw=(24, 32))
    good = torch.load(f["kivi"], weights_only=True)
    raw = f["kivi"].read_bytes()
    for name, content in (
        ("empty", b""),
        ("truncated", raw[: len(raw) // 2]),
        ("garbage", b"these are not the weights you are looking for\n" * 20),
    ):
        f[name] = d / f"{name}.pt"
        f[name].write_bytes(content)
    torch.save([1, 2, 3], f.setdefault("list", d / "list.pt"))
    # A checkpoint whose curriculum was saved on the default 10 x 20 terrain (resumed on the CPU's small one).
    curriculum = {"levels": torch.zeros(4, dtype=torch.long), "cols": torch.zeros(4, dtype=torch.long)}
    env_state = {"common_step_counter": 0, "curriculum": dict(curriculum, num_rows=10, num_cols=20)}
    torch.save(dict(good, env_state=env_state), f.setdefault("big_terrain", d / "big_terrain.pt"))
    torch.save({"actor_state_dict": {}}, f.setdefault("no_meta", d / "no_meta.pt"))
    unknown = dict(good, kivi=dict(good["kivi"], variant="warp_drive"))
    torch.save(unknown, f.setdefault("unknown_variant", d / "unknown_variant.pt"))
    torch.save(
        {k: v for k, v in good.items() if k != "optimizer_state_dict"},
        f.setdefault("weights_only", d / "weights_only.pt"),
    )
    # Looks like a KiVi checkpoint; full pickle would create the marker while reading actor_state_dict.
    torch.save(dict(good, actor_state_dict=OpenMarker(str(f["marker"]))), f.setdefault("evil", d / "evil.pt"))
    torch.save(
        {"kivi": good["kivi"], "x": SystemMarker(str(f["marker2"]))}, f.setdefault("evil_system", d / "evil_system.pt")
    )
    f["evil_dir"] = d / "evil_run" / "kivi"
    f["evil_dir"].mkdir(parents=True)
    (f["evil_dir"] / "model_5.pt").write_bytes(f["evil"].read_bytes())
    f["empty_dir"] = d / "empty_run"
    f["empty_dir"].mkdir()
    f["a_file"] = d / "a_file"
    f["a_file"].write_text("not a folder")
    return f


@pytest.fixture
def no_marker(files):
    for m in (files["marker"], files["marker2"]):
        m.unlink(missing_ok=True)
    yield
    assert not files["marker"].exists(), "loading the checkpoint ran code stored in it (the marker file exists)"
    assert not files["marker2"].exists(), "loading the checkpoint ran code stored in it (the marker file exists)"


@pytest.fixture(scope="module")
def scripts() -> dict:
    return {name: load_script(name) for name in ("train", "play", "evaluate", "export_policy")}


def _built(*args, **kwargs):
    raise AssertionError("the env (or an export) was built: the bad input was not refused first")


@pytest.fixture
def nothing_expensive(scripts, monkeypatch):
    """Every env / rollout / export constructor the scripts reach fails the test."""
    import evaluation.eval_env
    import evaluation.power
    import evaluation.scenarios
    import learning.deploy

    monkeypatch.setattr(scripts["train"], "make_env", _built)
    monkeypatch.setattr(scripts["play"], "make_terrain", _built)
    monkeypatch.setattr(evaluation.eval_env, "make_eval_env", _built)
    for name in ("evaluate_power_variant", "power_terrain"):
        monkeypatch.setattr(evaluation.power, name, _built)
    for name in ("build_scenario", "run_scenario"):
        monkeypatch.setattr(evaluation.scenarios, name, _built)
    for name in ("export_onnx", "export_torchscript"):
        monkeypatch.setattr(learning.deploy, name, _built)


def _main(module, argv: list[str], capsys) -> tuple[int, str]:
    """``module.main(argv)`` as the interpreter runs a script: the exit code, and stderr (a SystemExit message
    included, as Python prints it)."""
    capsys.readouterr()
    try:
        rc = module.main(argv)
    except SystemExit as e:
        if isinstance(e.code, str):
            print(e.code, file=sys.stderr)
            rc = 1
        else:
            rc = e.code
    return rc, capsys.readouterr().err


def _train_args(t: Path) -> list[str]:
    return [
        "--device",
        "cpu",
        "--num-envs",
        "2",
        "--max-iterations",
        "1",
        "--terrain",
        "flat",
        "--log-dir",
        str(t / "logs"),
    ]


PLAY = ["--num-envs", "1", "--seconds", "0.1", "--device", "cpu"]


def _eval(t: Path) -> list[str]:
    return ["--num-envs", "1", "--seconds", "0.1", "--device", "cpu", "--out", str(t / "eval")]


# (script, argv(files, tmp) -> list, fragment of the one stderr line)
CASES = [
    # train.py: the resume checkpoint is read and checked before the env
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["truncated"])], "is truncated or corrupted"),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["empty"])], "is empty (0 bytes)"),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["garbage"])], "is not a torch checkpoint"),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["list"])], "holds a list, not a checkpoint dict"),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["no_meta"])], "has no 'kivi' metadata"),
    (
        "train",
        lambda f, t: _train_args(t) + ["--resume", str(f["kivi"]), "--variant", "gru"],
        "checkpoint variant 'kivi' != requested 'gru'",
    ),
    (
        "train",
        lambda f, t: _train_args(t) + ["--resume", str(f["unknown_variant"])],
        "checkpoint variant 'warp_drive' != requested 'kivi'",
    ),
    (
        "train",
        lambda f, t: _train_args(t) + ["--resume", str(f["small_depth"])],
        "obs group 'depth' shape (2,24,32) != (2,48,64)",
    ),
    (
        "train",
        lambda f, t: _train_args(t) + ["--resume", str(f["weights_only"])],
        "has no 'optimizer_state_dict' (not a training checkpoint)",
    ),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["evil"])], "refused by the safe loader"),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(t / "missing.pt")], "does not exist"),
    (
        "train",
        lambda f, t: _train_args(t) + ["--resume", str(f["big_terrain"]), "--terrain", "small"],
        "its curriculum is for a 10 x 20 terrain, --terrain small is 2 x 6",
    ),
    ("train", lambda f, t: _train_args(t) + ["--resume", str(f["empty_dir"])], "no model_<N>.pt checkpoint"),
    # train.py: outputs and numbers
    ("train", lambda f, t: _train_args(t) + ["--log-dir", str(f["a_file"] / "logs")], "cannot create folder"),
    ("train", lambda f, t: _train_args(t) + ["--sync-report", str(f["a_file"] / "r")], "cannot create folder"),
    ("train", lambda f, t: _train_args(t) + ["--num-envs", "0"], "--num-envs must be > 0, got 0"),
    ("train", lambda f, t: _train_args(t) + ["--num-envs", "-4"], "--num-envs must be > 0, got -4"),
    ("train", lambda f, t: _train_args(t) + ["--num-envs", "four"], "argument --num-envs: invalid int value"),
    ("train", lambda f, t: _train_args(t) + ["--max-iterations", "0"], "--max-iterations must be > 0"),
    ("train", lambda f, t: _train_args(t) + ["--max-iterations", "-1"], "--max-iterations must be > 0"),
    ("train", lambda f, t: _train_args(t) + ["--max-iterations", "1.5"], "argument --max-iterations: invalid int"),
    ("train", lambda f, t: _train_args(t) + ["--save-interval", "0"], "--save-interval must be > 0"),
    ("train", lambda f, t: _train_args(t) + ["--max-minutes", "nan"], "--max-minutes must be > 0"),
    ("train", lambda f, t: _train_args(t) + ["--armature-factor", "0", "2"], "--armature-factor must be 0 < LOW"),
    ("train", lambda f, t: _train_args(t) + ["--armature-factor", "3", "2"], "--armature-factor must be 0 < LOW"),
    ("train", lambda f, t: _train_args(t) + ["--seed", "-1"], "--seed must be >= 0"),
    ("train", lambda f, t: _train_args(t) + ["--variant", "zebra"], "argument --variant: invalid choice: 'zebra'"),
    ("train", lambda f, t: _train_args(t) + ["--terrain", "moon"], "argument --terrain: invalid choice: 'moon'"),
    pytest.param(
        "train", lambda f, t: _train_args(t) + ["--device", "cuda"], "torch sees no CUDA device", marks=NO_CUDA
    ),
    ("train", lambda f, t: _train_args(t) + ["--device", "tpu"], "--device 'tpu' is not a device"),
    ("train", lambda f, t: _train_args(t) + ["--collision-interval", "0"], "--collision-interval must be > 0"),
    # play.py
    ("play", lambda f, t: ["--checkpoint", str(f["truncated"])] + PLAY, "is truncated or corrupted"),
    ("play", lambda f, t: ["--checkpoint", str(f["empty"])] + PLAY, "is empty (0 bytes)"),
    ("play", lambda f, t: ["--checkpoint", str(f["garbage"])] + PLAY, "is not a torch checkpoint"),
    ("play", lambda f, t: ["--checkpoint", str(f["list"])] + PLAY, "holds a list, not a checkpoint dict"),
    ("play", lambda f, t: ["--checkpoint", str(f["no_meta"])] + PLAY, "has no 'kivi' metadata"),
    ("play", lambda f, t: ["--checkpoint", str(f["unknown_variant"])] + PLAY, "unknown variant 'warp_drive'"),
    ("play", lambda f, t: ["--checkpoint", str(f["evil"])] + PLAY, "refused by the safe loader"),
    ("play", lambda f, t: ["--checkpoint", str(f["dir"])] + PLAY, "is a folder; give a checkpoint file"),
    ("play", lambda f, t: ["--checkpoint", str(t / "missing.pt")] + PLAY, "does not exist"),
    (
        "play",
        lambda f, t: ["--checkpoint", str(f["kivi"]), "--variant", "gru"] + PLAY,
        "is a checkpoint of variant 'kivi', not 'gru'",
    ),
    ("play", lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--num-envs", "0"], "must be > 0"),
    ("play", lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--num-envs", "x"], "invalid int value: 'x'"),
    ("play", lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--terrain", "moon"], "unknown terrain 'moon'"),
    pytest.param(
        "play",
        lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--device", "cuda"],
        "torch sees no CUDA device",
        marks=NO_CUDA,
    ),
    (
        "play",
        lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--video", str(f["a_file"] / "v.mp4")],
        "exists and is not a folder",
    ),
    (
        "play",
        lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--usd", str(t / "out.txt")],
        "must end in .usd, .usda or .usdc",
    ),
    ("play", lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--fps", "0"], "--fps must be in (0, 50]"),
    (
        "play",
        lambda f, t: ["--checkpoint", str(f["kivi"])] + PLAY + ["--collision-interval", "0"],
        "--collision-interval must be > 0",
    ),
    # evaluate.py
    ("evaluate", lambda f, t: ["power", "--checkpoint", str(f["truncated"])] + _eval(t), "is truncated or corrupted"),
    ("evaluate", lambda f, t: ["power", "--checkpoint", str(f["list"])] + _eval(t), "holds a list"),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["evil_dir"].parent)] + _eval(t),
        "refused by the safe loader",
    ),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", f"kivi={f['garbage']}"] + _eval(t),
        "is not a torch checkpoint",
    ),
    ("evaluate", lambda f, t: ["power", "--checkpoint", str(t / "missing.pt")] + _eval(t), "does not exist"),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["kivi"]), "--variants", "kivi,zebra"] + _eval(t),
        "unknown variant 'zebra'",
    ),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["kivi"])] + _eval(t) + ["--num-envs", "0"],
        "--num-envs must be > 0",
    ),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["kivi"])] + _eval(t) + ["--seconds", "-1"],
        "--seconds must be > 0",
    ),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["kivi"])] + _eval(t) + ["--warmup", "-1"],
        "--warmup must be >= 0",
    ),
    (
        "evaluate",
        lambda f, t: ["scenarios", "--checkpoint", str(f["kivi"]), "--scenarios", "moon"] + _eval(t),
        "unknown scenario 'moon'",
    ),
    (
        "evaluate",
        lambda f, t: ["scenarios", "--checkpoint", str(f["kivi"]), "--platform-height", "0"] + _eval(t),
        "--platform-height must be > 0",
    ),
    (
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["kivi"])] + _eval(t) + ["--out", str(f["a_file"] / "eval")],
        "exists and is not a folder",
    ),
    pytest.param(
        "evaluate",
        lambda f, t: ["power", "--checkpoint", str(f["kivi"])] + _eval(t) + ["--device", "cuda"],
        "torch sees no CUDA device",
        marks=NO_CUDA,
    ),
    ("evaluate", lambda f, t: [], "the following arguments are required: command"),
    ("evaluate", lambda f, t: ["power", "--num-envs", "many"], "argument --num-envs: invalid int value"),
    # export_policy.py
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["truncated"]), "--out", str(t / "p.onnx")],
        "is truncated or corrupted",
    ),
    ("export_policy", lambda f, t: ["--checkpoint", str(f["empty"]), "--out", str(t / "p.onnx")], "is empty"),
    ("export_policy", lambda f, t: ["--checkpoint", str(f["list"]), "--out", str(t / "p.onnx")], "holds a list"),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["no_meta"]), "--out", str(t / "p.onnx")],
        "no 'kivi' metadata",
    ),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["unknown_variant"]), "--out", str(t / "p.onnx")],
        "unknown variant 'warp_drive'",
    ),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["evil"]), "--out", str(t / "p.onnx")],
        "refused by the safe loader",
    ),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(t / "missing.pt"), "--out", str(t / "p.onnx")],
        "does not exist",
    ),
    ("export_policy", lambda f, t: ["--checkpoint", str(f["dir"]), "--out", str(t / "p.onnx")], "is a folder"),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["kivi"]), "--out", str(f["a_file"] / "p.onnx")],
        "exists and is not a folder",
    ),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["kivi"]), "--out", str(t / "p.onnx"), "--opset", "7"],
        "--opset must be in [18, 25]",
    ),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["kivi"]), "--out", str(t / "p.onnx"), "--tolerance", "-1"],
        "--tolerance must be >= 0",
    ),
    (
        "export_policy",
        lambda f, t: ["--checkpoint", str(f["kivi"]), "--format", "zip"],
        "argument --format: invalid choice: 'zip'",
    ),
]


def _case_id(case) -> str:
    script, argv, fragment = case.values if hasattr(case, "values") else case
    return f"{script}:{fragment[:40]}"


@pytest.mark.parametrize("script,argv,fragment", CASES, ids=[_case_id(c) for c in CASES])
def test_bad_input_is_one_line(script, argv, fragment, scripts, files, tmp_path, capsys, nothing_expensive, no_marker):
    rc, err = _main(scripts[script], argv(files, tmp_path), capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc not in (0, None), f"exit code {rc}; stderr: {err}"
    assert "Traceback" not in err
    assert len(lines) == 1 and fragment in lines[0], lines
    assert lines[0].startswith(f"{script}.py"), lines[0]
    assert not (tmp_path / "eval").exists() and not list(tmp_path.glob("*.onnx")), "no output for a refused input"


def test_as_processes_exit_code_and_stderr(files, tmp_path):
    """Refusals from real processes (run at once): the exit code and stderr exactly as a user sees them."""
    runs = {  # (play.py: the same _fail path as evaluate.py, covered by the table)
        "train": (
            ["scripts/train.py"] + _train_args(tmp_path) + ["--resume", str(files["evil"])],
            1,
            "refused by the safe loader",
        ),
        "evaluate": (
            ["scripts/evaluate.py", "power", "--checkpoint", str(files["truncated"])] + _eval(tmp_path),
            2,
            "is truncated or corrupted",
        ),
        "export_policy": (
            ["scripts/export_policy.py", "--checkpoint", str(files["list"]), "--out", str(tmp_path / "p.onnx")],
            1,
            "holds a list",
        ),
    }
    procs = {
        k: subprocess.Popen(
            [sys.executable, *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for k, (argv, _, _) in runs.items()
    }
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=240)
        _, code, fragment = runs[name]
        lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("Warp CUDA warning")]
        assert proc.returncode == code, (name, proc.returncode, err)
        assert "Traceback" not in err and len(lines) == 1 and fragment in lines[0], (name, err)
    assert not files["marker"].exists()


# --- malicious pickle -------------------------------------------------------------------------------------------
def _refused(fn) -> str:
    """Run ``fn``; the message of its refusal (SystemExit text, stderr line, or the exception)."""
    try:
        out = fn()
    except SystemExit as e:
        return str(e.code)
    except CheckpointError as e:
        return str(e)
    except Exception as e:  # noqa: BLE001 - EvalInputError and friends
        return f"{type(e).__name__}: {e}"
    return f"returned {out!r}"


def _evil_entry_points(s, f, t, capsys):
    from evaluation import policy_io
    from learning.deploy import export_policy as lib_export
    from learning.deploy import load_policy as deploy_load

    def cli(name, argv):
        def run():
            rc, err = _main(s[name], argv, capsys)
            return err if rc not in (0, None) else f"exit {rc}"

        return run

    evil = str(f["evil"])
    return {
        "train.py --resume file": cli("train", _train_args(t) + ["--resume", evil]),
        "train.py --resume folder": cli("train", _train_args(t) + ["--resume", str(f["evil_dir"])]),
        "play.py": cli("play", ["--checkpoint", evil] + PLAY),
        "evaluate.py power (file)": cli("evaluate", ["power", "--checkpoint", evil] + _eval(t)),
        "evaluate.py scenarios (folder search)": cli(
            "evaluate", ["scenarios", "--checkpoint", str(f["evil_dir"].parent)] + _eval(t)
        ),
        "export_policy.py": cli("export_policy", ["--checkpoint", evil, "--out", str(t / "p.onnx")]),
        "learning.checkpoint.load_checkpoint": lambda: load_checkpoint(evil),
        "KiViRunner.load (make_runner resume=)": lambda: make_runner(
            SyntheticVecEnv(num_envs=2, seed=0), "kivi", log_dir=None, resume=evil
        ),
        "learning.deploy.load_policy": lambda: deploy_load(evil),
        "learning.deploy.export_policy": lambda: lib_export(evil, onnx_path=str(t / "p.onnx"), verify=False),
        "policy_io.read_meta": lambda: policy_io.read_meta(Path(evil)),
        "policy_io.resolve_checkpoints": lambda: policy_io.resolve_checkpoints([str(f["evil_dir"].parent)], ["kivi"]),
        "policy_io.load_policy": lambda: policy_io.load_policy(None, "kivi", Path(evil), "cpu"),
    }


ENTRY_POINTS = [
    "train.py --resume file",
    "train.py --resume folder",
    "play.py",
    "evaluate.py power (file)",
    "evaluate.py scenarios (folder search)",
    "export_policy.py",
    "learning.checkpoint.load_checkpoint",
    "KiViRunner.load (make_runner resume=)",
    "learning.deploy.load_policy",
    "learning.deploy.export_policy",
    "policy_io.read_meta",
    "policy_io.resolve_checkpoints",
    "policy_io.load_policy",
]


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_malicious_checkpoint_is_refused_and_runs_nothing(
    entry, scripts, files, tmp_path, capsys, nothing_expensive, no_marker
):
    message = _refused(_evil_entry_points(scripts, files, tmp_path, capsys)[entry])
    assert "refused by the safe loader" in message and "GLOBAL io.open" in message, message
    assert "--trust-checkpoint" in message and ("evil.pt" in message or "model_5.pt" in message), message


def test_other_payloads_are_refused_naming_the_global(files, no_marker):
    with pytest.raises(UnsafeCheckpointError, match=r"GLOBAL posix\.system"):
        load_checkpoint(files["evil_system"])


def test_the_file_is_malicious_and_trust_loads_it(files, scripts, tmp_path, capsys):
    """Control: full pickle really runs the payload, and only where it is asked for (--trust-checkpoint, trust=True,
    trusted_checkpoints())."""
    marker = files["marker"]
    marker.unlink(missing_ok=True)
    load_checkpoint(files["evil"], trust=True)
    assert marker.exists()
    marker.unlink()
    with trusted_checkpoints():
        load_checkpoint(files["evil"])
    assert marker.exists()
    marker.unlink()
    load_checkpoint(files["kivi"])  # the safe default is back after the block
    with pytest.raises(UnsafeCheckpointError):
        load_checkpoint(files["evil"])
    rc, err = _main(
        scripts["export_policy"],
        ["--checkpoint", str(files["evil"]), "--trust-checkpoint", "--out", str(tmp_path / "p.onnx")],
        capsys,
    )
    assert marker.exists(), "--trust-checkpoint loads with full pickle"
    assert rc == 1 and "Traceback" not in err  # the payload replaced actor_state_dict: refused as a bad checkpoint
    marker.unlink()


def test_committed_and_fresh_checkpoints_load_safely(files):
    committed = ROOT / "checkpoints" / "kivi.pt"
    if committed.is_file():
        assert load_checkpoint(committed)["kivi"]["variant"] == "kivi"
    assert load_checkpoint(files["kivi"])["iter"] == 0


# --- a killed save, resume picking --------------------------------------------------------------------------------
_KILLED_SAVE = r"""
import importlib.util, io, os, signal, sys
import torch
spec = importlib.util.spec_from_file_location("ckpt", sys.argv[2])  # learning/checkpoint.py alone (quick import)
checkpoint = importlib.util.module_from_spec(spec)
spec.loader.exec_module(checkpoint)
path = sys.argv[1]
folder = os.path.dirname(path)
checkpoint.save_atomic({"iter": 1, "kivi": {"variant": "kivi"}}, os.path.join(folder, "model_1.pt"))
real_save = torch.save
def dying_save(obj, f):
    buf = io.BytesIO()
    real_save(obj, buf)
    f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
    f.flush()
    os.kill(os.getpid(), signal.SIGKILL)
checkpoint.torch.save = dying_save
checkpoint.save_atomic({"iter": 2, "kivi": {"variant": "kivi"}, "w": torch.zeros(1000)}, path)
"""


@pytest.mark.parametrize("overwrite", [False, True], ids=["next-file", "same-file"])
def test_sigkill_mid_save_leaves_the_previous_checkpoint(tmp_path, overwrite):
    target = tmp_path / ("model_1.pt" if overwrite else "model_2.pt")
    proc = subprocess.run(
        [sys.executable, "-c", _KILLED_SAVE, str(target), str(ROOT / "learning" / "checkpoint.py")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    tmp = list(tmp_path.glob("*.tmp.*"))
    assert len(tmp) == 1, "the killed save leaves its temporary file"
    assert load_checkpoint(tmp_path / "model_1.pt")["iter"] == 1, "the previous checkpoint is intact"
    assert not (tmp_path / "model_2.pt").exists()
    assert latest_checkpoint(tmp_path) == tmp_path / "model_1.pt", "resume never picks the .tmp.<pid> file"
    from evaluation.policy_io import discover

    assert discover(tmp_path) == {"kivi": tmp_path / "model_1.pt"}


def test_latest_checkpoint_by_iteration_not_name_order(tmp_path):
    for n in (9, 10, 2):
        save_atomic({"iter": n + 1}, str(tmp_path / f"model_{n}.pt"))
    (tmp_path / "model_11.pt.tmp.4242").write_bytes(b"partial")
    (tmp_path / "model_12.pt.bak").write_bytes(b"x")
    assert latest_checkpoint(tmp_path) == tmp_path / "model_10.pt"


# --- Ctrl-C -------------------------------------------------------------------------------------------------------
def test_sigint_saves_a_final_checkpoint_and_resume_continues(scripts, tmp_path, capsys):
    """Ctrl-C after the first iteration: the run ends the iteration it is in, saves model_<it>.pt and exits 130
    with one line naming it; a resume from the folder continues the iteration count and the Adam state."""
    log = tmp_path / "run"
    argv = [
        "scripts/train.py",
        "--device",
        "cpu",
        "--num-envs",
        "2",
        "--terrain",
        "flat",
        "--variant",
        "blind",
        "--max-iterations",
        "500",
        "--save-interval",
        "1000",
        "--log-dir",
        str(log),
    ]
    proc = subprocess.Popen(
        [sys.executable, "-u", *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 300
        for line in proc.stdout:
            if "Learning iteration" in line or time.monotonic() > deadline:
                break
        assert proc.poll() is None, "training ended before the first iteration"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    m = re.search(r"train\.py: interrupted; (\d+) iterations? completed, saved (\S+) \(continue with --resume", err)
    assert m, err
    done, saved_path = int(m.group(1)), Path(m.group(2))
    assert 1 <= done < 500 and saved_path.parent == log / "blind"
    assert not list(saved_path.parent.glob("*.tmp.*"))
    saved = load_checkpoint(saved_path)
    assert saved["iter"] == done and saved_path.name == f"model_{done - 1}.pt"
    assert latest_checkpoint(saved_path.parent) == saved_path

    rc = scripts["train"].main(
        [
            "--device",
            "cpu",
            "--num-envs",
            "2",
            "--terrain",
            "flat",
            "--variant",
            "blind",
            "--max-iterations",
            "1",
            "--resume",
            str(saved_path.parent),
            "--log-dir",
            str(tmp_path / "resumed"),
        ]
    )
    assert rc == 0
    assert f"resumed {saved_path} at iteration {done}" in capsys.readouterr().out
    resumed = load_checkpoint(latest_checkpoint(tmp_path / "resumed" / "blind"))
    assert resumed["iter"] == done + 1
    step = lambda ckpt: float(ckpt["optimizer_state_dict"]["state"][0]["step"])  # noqa: E731
    per_iteration = step(saved) / done
    assert per_iteration >= 1 and step(resumed) == pytest.approx(step(saved) + per_iteration), (
        "Adam continued from the saved state"
    )


def test_an_env_state_that_does_not_fit_is_a_checkpoint_error():
    from learning.checkpoint import CheckpointError, load_env_state

    class Env:
        def load_state_dict(self, state):
            raise ValueError("state is for a 10 x 20 terrain, this one is 2 x 6")

    with pytest.raises(CheckpointError, match="env state does not fit this env: state is for a 10 x 20 terrain"):
        load_env_state(Env(), {"curriculum": {}})
