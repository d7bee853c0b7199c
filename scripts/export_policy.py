"""Export a trained KiVi checkpoint to the deployable policy graph (ONNX and/or TorchScript) + JSON contract.

Usage::

    python scripts/export_policy.py --checkpoint logs/kivi/model_1500.pt --out deploy/policy.onnx
        # -> deploy/policy.onnx, deploy/policy.pt (TorchScript), deploy/policy.json (contract)
    python scripts/export_policy.py --checkpoint ckpt.pt --out deploy/policy.onnx --format onnx
    python scripts/export_policy.py --checkpoint ckpt.pt --torchscript deploy/policy.pt --format torchscript

The checkpoint is loaded without the physics env (the actor is rebuilt from ``checkpoint["kivi"]``). After the
export both files are run for 5 closed-loop steps against torch (``--no-verify`` skips it). A checkpoint without
KiVi metadata or of an unknown variant exits with status 1. See docs/DEPLOYMENT.md.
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
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="KiViRunner checkpoint (model_*.pt)")
    p.add_argument("--out", type=Path, default=None,
                   help="ONNX path (default: policy.onnx next to the checkpoint); TorchScript and JSON go next to it "
                        "with the suffixes .pt and .json")
    p.add_argument("--torchscript", type=Path, default=None, help="TorchScript path (default: --out with .pt)")
    p.add_argument("--json", type=Path, default=None, help="contract path (default: --out with .json)")
    p.add_argument("--format", choices=("both", "onnx", "torchscript"), default="both")
    p.add_argument("--opset", type=int, default=18)
    p.add_argument("--no-verify", action="store_true", help="skip the closed-loop check against torch")
    p.add_argument("--tolerance", type=float, default=1e-4, help="max abs error accepted by the check")
    return p.parse_args(argv)


def resolve_paths(args: argparse.Namespace) -> tuple[Path | None, Path | None, Path]:
    base = args.out
    if base is None:
        base = args.torchscript.with_suffix(".onnx") if args.torchscript is not None else \
            args.checkpoint.parent / "policy.onnx"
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


def main(argv=None) -> int:
    args = parse_args(argv)
    onnx, ts, js = resolve_paths(args)
    import torch

    torch.set_num_threads(min(4, torch.get_num_threads()))
    from learning.checkpoint import CheckpointMismatchError
    from learning.deploy import export_policy

    try:
        res = export_policy(str(args.checkpoint), onnx_path=str(onnx) if onnx else None,
                            torchscript_path=str(ts) if ts else None, json_path=str(js),
                            verify=not args.no_verify, opset=args.opset)
    except (FileNotFoundError, CheckpointMismatchError) as e:
        print(f"export_policy.py: error: {e}", file=sys.stderr)
        return 1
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
        print(f"export_policy.py: error: exported graph differs from torch beyond {args.tolerance}: {bad}",
              file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
