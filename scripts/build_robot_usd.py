"""Author robots/lite3.usd from the robot description in sim/lite3.py.

    python scripts/build_robot_usd.py [--out robots/lite3.usd]

The committed robots/lite3.usd is this script's output; tests/test_robot_description.py regenerates it
and checks that the two are identical.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.lite3 import lite3_description  # noqa: E402
from sim.robot_usd import author_robot_usd  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "robots" / "lite3.usd"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .usd/.usda path")
    args = parser.parse_args(argv)
    if not args.out.parent.is_dir():
        parser.error(f"--out: folder {args.out.parent} does not exist")
    path = author_robot_usd(lite3_description(), args.out)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
