"""Sim-to-sim check: run an exported policy (ONNX + contract) in plain MuJoCo on a robot MJCF.

Usage::

    python scripts/sim2sim.py --policy deploy/policy.onnx --mjcf ../shared/reference/lite3/mjcf/mjcf/Lite3.xml
    python scripts/sim2sim.py --policy deploy/policy.onnx --mjcf Lite3.xml --scenes flat,step_0.15 \\
        --commands fwd_0.5 --episodes 2 --json out.json --video out.mp4

Only what a robot deployment has is used (``robot_runtime``: onnxruntime, numpy, OpenCV) plus MuJoCo; nothing of
the training code. See ``docs/DEPLOYMENT.md`` ("Sim-to-sim in MuJoCo") and ``sim2sim/cli.py`` for the options and
exit codes.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sim2sim.cli import main  # noqa: E402

if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("sim2sim.py: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
