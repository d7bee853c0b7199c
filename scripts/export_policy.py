"""Export a trained KiVi checkpoint to the deployable policy graph (ONNX and/or TorchScript) + JSON contract.

Usage::

    python scripts/export_policy.py --checkpoint logs/kivi/model_1500.pt --out deploy/policy.onnx
        # -> deploy/policy.onnx, deploy/policy.pt (TorchScript), deploy/policy.json (contract)
    python scripts/export_policy.py --checkpoint ckpt.pt --out deploy/policy.onnx --format onnx
    python scripts/export_policy.py --checkpoint ckpt.pt --torchscript deploy/policy.pt --format torchscript

The checkpoint is loaded without the physics env (the actor is rebuilt from ``checkpoint["kivi"]``). After the
export both files are run for 5 closed-loop steps against torch (``--no-verify`` skips it). The checkpoint is read
with ``torch.load(weights_only=True)`` (``--trust-checkpoint``: full pickle, runs code in the file). A checkpoint
that is missing, unreadable, refused by the safe loader, without KiVi metadata or of an unknown variant exits with
status 1, bad arguments and outputs that cannot be written with status 2, each with one line on stderr
(docs/ERRORS.md); so does a flag that would do nothing with the others given (``--torchscript`` with ``--format
onnx``, ``--opset`` with ``--format torchscript``, ``--tolerance`` with ``--no-verify``). See docs/DEPLOYMENT.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401  (sets OMP_WAIT_POLICY=PASSIVE before torch is imported)


def parse_args(argv=None) -> argparse.Namespace:
    from learning.safe_load import TRUST_CHECKPOINT_HELP, OneLineArgumentParser

    p = OneLineArgumentParser(prog="export_policy.py", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="KiViRunner checkpoint (model_*.pt)")
    p.add_argument("--trust-checkpoint", action="store_true", help=TRUST_CHECKPOINT_HELP)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="ONNX path (default: policy.onnx next to the checkpoint); TorchScript and JSON go next to it "
        "with the suffixes .pt and .json",
    )
    p.add_argument("--torchscript", type=Path, default=None, help="TorchScript path (default: --out with .pt)")
    p.add_argument("--json", type=Path, default=None, help="contract path (default: --out with .json)")
    p.add_argument("--format", choices=("both", "onnx", "torchscript"), default="both")
    p.add_argument(
        "--opset", type=int, default=None, help=f"ONNX opset (not with --format torchscript; default {OPSET})"
    )
    p.add_argument("--no-verify", action="store_true", help="skip the closed-loop check against torch")
    p.add_argument(
        "--tolerance",
        type=float,
        default=None,
        help=f"max abs error accepted by the check (not with --no-verify; default {TOLERANCE:g})",
    )
    return p.parse_args(argv)


OPSET = 18
"""``--opset`` when not given: the one the dynamo exporter writes natively."""
TOLERANCE = 1e-4
"""``--tolerance`` when not given."""


def flag_combination_problem(args: argparse.Namespace) -> str | None:
    """A flag that would do nothing with the others given, as one line (``None``: every flag given acts)."""
    if args.torchscript is not None and args.format == "onnx":
        return "--torchscript sets the TorchScript file: it does nothing with --format onnx"
    if args.opset is not None and args.format == "torchscript":
        return "--opset sets the ONNX opset: it does nothing with --format torchscript"
    if args.tolerance is not None and args.no_verify:
        return "--tolerance bounds the closed-loop check: it does nothing with --no-verify"
    return None


OPSETS = (18, 25)
"""The ``--opset`` range accepted: the dynamo exporter writes 18 natively and silently falls back to 18 for an opset
it does not know (e.g. 30); 18-25 export and load in onnxruntime (checked with torch 2.13, onnxruntime 1.32)."""


def resolve_paths(args: argparse.Namespace) -> tuple[Path | None, Path | None, Path]:
    base = args.out
    if base is None:
        base = (
            args.torchscript.with_suffix(".onnx")
            if args.torchscript is not None
            else args.checkpoint.parent / "policy.onnx"
        )
    onnx = base if args.format in ("both", "onnx") else None
    ts = None
    if args.format in ("both", "torchscript"):
        ts = args.torchscript if args.torchscript is not None else base.with_suffix(".pt")
    js = args.json if args.json is not None else base.with_suffix(".json")
    for path in (onnx, ts, js):
        if path is not None and path.resolve() == args.checkpoint.resolve():
            raise SystemExit(f"export_policy.py: output {path} would overwrite the checkpoint")
    return onnx, ts, js


def _shape(shape: tuple[int, ...]) -> str:
    dims = ["B", *map(str, shape)]
    return "(" + ",".join(dims) + ("," if len(dims) == 1 else "") + ")"


def _fail(msg: str, code: int) -> int:
    print(f"export_policy.py: error: {msg}", file=sys.stderr)
    return code


def main(argv=None) -> int:
    args = parse_args(argv)
    problem = flag_combination_problem(args)
    if problem:
        return _fail(problem, 2)
    args.opset = OPSET if args.opset is None else args.opset
    args.tolerance = TOLERANCE if args.tolerance is None else args.tolerance
    onnx, ts, js = resolve_paths(args)
    import torch

    torch.set_num_threads(min(4, torch.get_num_threads()))
    from learning.checkpoint import CheckpointError, trusted_checkpoints
    from learning.deploy import export_policy
    from learning.safe_load import output_file_problem

    if not args.tolerance >= 0:
        return _fail(f"--tolerance must be >= 0, got {args.tolerance}", 2)
    if not OPSETS[0] <= args.opset <= OPSETS[1]:
        return _fail(f"--opset must be in [{OPSETS[0]}, {OPSETS[1]}] (the dynamo ONNX exporter), got {args.opset}", 2)
    if args.checkpoint.is_dir():
        return _fail(f"--checkpoint {args.checkpoint} is a folder; give a checkpoint file (model_<iter>.pt)", 1)
    for flag, path in (("--out", onnx), ("--torchscript", ts), ("--json", js)):
        problem = output_file_problem(path, flag) if path is not None else None
        if problem:
            return _fail(problem, 2)
    try:
        with trusted_checkpoints(args.trust_checkpoint):
            res = export_policy(
                str(args.checkpoint),
                onnx_path=str(onnx) if onnx else None,
                torchscript_path=str(ts) if ts else None,
                json_path=str(js),
                verify=not args.no_verify,
                opset=args.opset,
            )
    except (FileNotFoundError, CheckpointError) as e:
        return _fail(str(e), 1)
    g = res.graph
    print(f"[export] variant={res.contract['variant']} iteration={res.contract['iteration']}")
    print("[export] inputs : " + ", ".join(f"{n} {_shape(g.input_shapes[n])}" for n in g.input_names))
    print("[export] outputs: " + ", ".join(f"{n} {_shape(g.output_shapes[n])}" for n in g.output_names))
    for kind, path in res.paths.items():
        print(f"[export] wrote {kind}: {path}")
    bad = {k: v for k, v in res.max_abs_error.items() if not v <= args.tolerance}
    for k, v in res.max_abs_error.items():
        print(f"[export] {k} vs torch, 5 closed-loop steps: max abs error {v:.2e}")
    if bad:
        print(
            f"export_policy.py: error: exported graph differs from torch beyond {args.tolerance}: {bad}",
            file=sys.stderr,
        )
        return 2
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("export_policy.py: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
