"""The exported policy graph in onnxruntime, checked against its contract before the first call."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot_runtime.contract import Contract, ContractError, load_contract


def _dims(shape) -> tuple:
    """ONNX shape without the batch; symbolic dimensions stay strings."""
    return tuple(d if isinstance(d, int) else str(d) for d in shape[1:])


def check_graph_io(contract: Contract, graph_inputs: dict[str, tuple], graph_outputs: dict[str, tuple]) -> None:
    """Raise ``ContractError`` naming the first disagreement between the contract's and the graph's I/O.

    Args:
        graph_inputs, graph_outputs: name -> shape without the batch dimension, as the ONNX file declares them.
    """
    for kind, want, have in (("input", contract.inputs, graph_inputs), ("output", contract.outputs, graph_outputs)):
        missing = [n for n in want if n not in have]
        extra = [n for n in have if n not in want]
        if missing or extra:
            raise ContractError(
                f"policy graph {kind}s {sorted(have)} differ from the contract's {sorted(want)}"
                + (f": missing {missing}" if missing else "")
                + (f", not in the contract {extra}" if extra else "")
            )
        for name, shape in want.items():
            if tuple(have[name]) != tuple(shape):
                raise ContractError(
                    f"policy graph {kind} '{name}' has shape (B, {', '.join(map(str, have[name]))}) but the contract "
                    f"says (B, {', '.join(map(str, shape))})"
                )


class OnnxPolicy:
    """``policy.onnx`` in an onnxruntime CPU session, with its contract.

    Args:
        onnx_path: the exported graph.
        contract: a parsed contract, or the path of ``policy.json`` (default: the ``.json`` next to ``onnx_path``).
        threads: intra-op threads of the session (1 on a robot computer that runs other loops).

    Raises:
        ContractError: missing / unreadable files, or graph I/O that disagrees with the contract.
    """

    def __init__(self, onnx_path: Path | str, contract: Contract | Path | str | None = None, threads: int = 1):
        import onnxruntime as ort

        path = Path(onnx_path)
        if not path.is_file():
            raise ContractError(f"policy file {path} does not exist")
        if not isinstance(contract, Contract):
            contract = load_contract(path.with_suffix(".json") if contract is None else contract)
        self.contract = contract
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for malformed files
            raise ContractError(f"policy file {path} is not a loadable ONNX graph: {str(e).splitlines()[0]}") from None
        ins = {i.name: _dims(i.shape) for i in self.session.get_inputs()}
        outs = {o.name: _dims(o.shape) for o in self.session.get_outputs()}
        check_graph_io(contract, ins, outs)
        self.output_names = [o.name for o in self.session.get_outputs()]

    def __call__(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One graph call: ``feeds`` name -> float32 array with batch; returns name -> array."""
        return dict(zip(self.output_names, self.session.run(self.output_names, feeds)))
