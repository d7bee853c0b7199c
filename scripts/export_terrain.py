#!/usr/bin/env python
"""Export a generated terrain to USD (one collision mesh per tile plus the border).

python scripts/export_terrain.py --out terrain.usda --rows 4 --cols 6 --seed 0 --types stairs,gaps
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv: list[str] | None = None) -> int:
    from terrains import TERRAIN_TYPES, TerrainCfg, export_terrain_usd, generate_terrain

    defaults = TerrainCfg()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output .usda / .usd / .usdc path")
    p.add_argument("--rows", type=int, default=defaults.num_rows, help="difficulty rows (along x)")
    p.add_argument("--cols", type=int, default=defaults.num_cols, help="type columns (along y)")
    p.add_argument("--seed", type=int, default=defaults.seed)
    p.add_argument("--types", default=",".join(TERRAIN_TYPES), help=f"comma list of {', '.join(TERRAIN_TYPES)}")
    p.add_argument("--tile-size", type=float, default=defaults.tile_size, help="tile side (m)")
    p.add_argument("--resolution", type=float, default=defaults.horizontal_scale, help="horizontal scale (m)")
    p.add_argument("--border", type=float, default=defaults.border_size, help="border width (m)")
    p.add_argument("--no-obstacles", action="store_true", help="disable the obstacle overlay")
    p.add_argument("--watertight", action="store_true", help="also write the closed solid (no collision API)")
    args = p.parse_args(argv)
    try:
        types = tuple(t.strip() for t in args.types.split(",") if t.strip())
        cfg = TerrainCfg(
            num_rows=args.rows,
            num_cols=args.cols,
            seed=args.seed,
            types=types,
            tile_size=args.tile_size,
            horizontal_scale=args.resolution,
            border_size=args.border,
            obstacle_types=() if args.no_obstacles else types,
        )
        t0 = time.perf_counter()
        terrain = generate_terrain(cfg)
        info = export_terrain_usd(terrain, args.out, watertight=args.watertight)
    except (ValueError, OSError) as e:
        print(f"export_terrain: error: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {info['path']}: {len(info['prims'])} collision meshes, {info['triangles']} triangles, "
        f"{terrain.heights.shape[0]}x{terrain.heights.shape[1]} samples ({time.perf_counter() - t0:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
