"""Terrain configuration and the one parameter table of every sub-terrain type.

Each tile parameter is a linear function of the tile difficulty ``d in [0, 1]``:
``value(d) = easy + d * (hard - easy)``. The ranges suit a ~12 kg quadruped with a 0.20 m thigh and a
0.21 m shank (DeepRobotics Lite3: nominal base height ~0.30 m, comfortable step-up ~0.15 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

TERRAIN_TYPES: tuple[str, ...] = ("stairs", "platforms", "rough", "slope", "gaps", "walls")
"""Sub-terrain type names; ``Terrain.tile_type_ids`` index into this tuple."""

DIRECTIONAL_TYPES: tuple[str, ...] = ("gaps", "walls")
"""Types whose tile is laid out along +x (trenches across it, a corridor along it): the robot walks along x from
the centre, so their obstacles lie in a band along the centre line, ahead and behind (the other types: in a ring
around the spawn point, any direction). Matches the env's ``TerrainSceneCfg.directional_types`` default."""


@dataclass(frozen=True)
class ParamRange:
    """One tile parameter: value ``easy`` at d = 0, ``hard`` at d = 1, linear in between."""

    easy: float
    hard: float
    unit: str
    doc: str

    def at(self, d: float) -> float:
        """Value at difficulty ``d`` (clipped to [0, 1])."""
        d = min(max(float(d), 0.0), 1.0)
        return self.easy + d * (self.hard - self.easy)


# The single parameter table. ``obstacles`` is an overlay applied on top of every tile type
# (see TerrainCfg.obstacle_types and terrains.tiles.add_obstacles for the placement rule); ``spawn`` holds the
# clear area shared by all types.
PARAM_TABLE: dict[str, dict[str, ParamRange]] = {
    "stairs": {
        "step_height": ParamRange(0.04, 0.16, "m", "riser height (pyramid, up or down from the centre)"),
        "step_width": ParamRange(0.35, 0.25, "m", "tread depth"),
        "platform_size": ParamRange(1.5, 1.5, "m", "side of the flat centre platform (spawn)"),
    },
    "platforms": {
        "platform_height": ParamRange(0.05, 0.30, "m", "height of every raised block above the ground"),
        "num_blocks": ParamRange(6, 10, "count", "raised blocks per tile (rounded)"),
        "block_size_min": ParamRange(1.0, 0.8, "m", "smallest block side"),
        "block_size_max": ParamRange(2.0, 1.6, "m", "largest block side"),
    },
    "rough": {
        "amplitude": ParamRange(0.01, 0.08, "m", "uniform noise in [-amplitude, +amplitude]"),
        "noise_cell": ParamRange(0.20, 0.20, "m", "spacing of the coarse noise grid (bilinear in between)"),
        "blend": ParamRange(0.50, 0.50, "m", "ramp from the flat spawn pad / tile edge to full noise"),
    },
    "slope": {
        "slope_deg": ParamRange(0.0, 25.0, "deg", "pyramid slope angle (up or down from the centre)"),
        "platform_size": ParamRange(1.5, 1.5, "m", "side of the flat centre platform (spawn)"),
    },
    "gaps": {
        "gap_width": ParamRange(0.05, 0.40, "m", "trench width along x (walking direction), at half depth"),
        "land_width": ParamRange(1.00, 1.00, "m", "flat ground between two trenches"),
        "gap_depth": ParamRange(1.00, 1.00, "m", "trench depth below the ground"),
        "platform_size": ParamRange(2.0, 2.0, "m", "side of the flat centre platform (spawn)"),
    },
    "walls": {
        "wall_height": ParamRange(0.10, 0.35, "m", "height of the cross walls to climb in the corridor"),
        "wall_thickness": ParamRange(0.40, 0.30, "m", "cross wall extent along x"),
        "wall_spacing": ParamRange(1.60, 1.40, "m", "centre-to-centre distance of cross walls along x"),
        "corridor_width": ParamRange(2.00, 0.60, "m", "clear width between the side walls"),
        "side_wall_height": ParamRange(1.00, 1.00, "m", "height of the corridor side walls (blocking)"),
        "side_wall_thickness": ParamRange(0.20, 0.20, "m", "side wall extent along y"),
    },
    "obstacles": {
        "count": ParamRange(0, 5, "count", "boxes/cylinders per tile (rounded; fewer where no free spot is left)"),
        "low_share": ParamRange(0.5, 0.4, "share", "chance an obstacle is low (stepped on), else tall (walked around)"),
        "size_min": ParamRange(0.2, 0.2, "m", "smallest box side / cylinder diameter"),
        "size_max": ParamRange(0.6, 0.6, "m", "largest box side / cylinder diameter"),
        "tall_height_min": ParamRange(0.5, 0.5, "m", "lowest tall obstacle top above its footprint's highest ground"),
        "tall_height_max": ParamRange(1.0, 1.0, "m", "highest tall obstacle top above its footprint's highest ground"),
        "low_height_min": ParamRange(0.05, 0.10, "m", "thinnest low obstacle (a slab following the ground)"),
        "low_height_max": ParamRange(0.10, 0.20, "m", "thickest low obstacle (a slab following the ground)"),
        "low_edge_step": ParamRange(0.10, 0.25, "m", "largest rise from the ground beside a low obstacle to its top"),
        "inner_radius": ParamRange(1.0, 1.0, "m", "nearest obstacle centre to the spawn point (directional: along x)"),
        "outer_radius": ParamRange(3.5, 3.5, "m", "farthest obstacle centre from the spawn point (ditto)"),
        "lane_width": ParamRange(1.5, 1.5, "m", "gaps: obstacle centres within lane_width / 2 of the centre line"),
        "min_gap": ParamRange(0.6, 0.6, "m", "smallest clear distance between two obstacle footprints"),
        "passage_width": ParamRange(0.6, 0.6, "m", "walls: free corridor width kept beside a tall obstacle"),
        "margin": ParamRange(0.1, 0.1, "m", "clearance of a footprint from the spawn square, tile edge, trenches"),
    },
    "spawn": {
        "clear_size": ParamRange(1.0, 1.0, "m", "side of the flat square kept clear around the spawn point"),
    },
}


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"TerrainCfg.{name} must be a finite number > 0, got {value!r}")


@dataclass
class TerrainCfg:
    """Terrain layout: ``num_rows`` difficulty rows (along x) times ``num_cols`` type columns (along y).

    Row ``r`` has difficulty ``r / (num_rows - 1)`` (0 for a single row). Columns are grouped by type,
    ``type_proportions[k]`` the share of columns of ``types[k]`` (largest remainder, every type with a share
    > 0 gets at least one column when there are enough columns).

    Attributes:
        num_rows, num_cols: tile grid.
        tile_size: tile side in metres (must be a multiple of ``horizontal_scale``).
        horizontal_scale: heightfield sample spacing in metres.
        vertical_scale: height quantum in metres; every height is a multiple of it.
        border_size: flat border around the tile grid in metres (rounded to whole cells).
        types: sub-terrain types, a subset of ``TERRAIN_TYPES`` (order = column order).
        type_proportions: column share per entry of ``types`` (None: equal shares).
        obstacle_types: types that get the obstacle overlay (count grows with d; 0 at d = 0).
        params: per type, per parameter overrides ``{"stairs": {"step_height": (easy, hard)}}``.
        seed: seed of the numpy Generator (same seed -> identical terrain).
    """

    num_rows: int = 10
    num_cols: int = 20
    tile_size: float = 8.0
    horizontal_scale: float = 0.05
    vertical_scale: float = 0.005
    border_size: float = 5.0
    types: tuple[str, ...] = TERRAIN_TYPES
    type_proportions: tuple[float, ...] | None = None
    obstacle_types: tuple[str, ...] = TERRAIN_TYPES
    params: dict[str, dict[str, tuple[float, float]]] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("num_rows", "num_cols"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"TerrainCfg.{name} must be an int > 0, got {v!r}")
        for name in ("tile_size", "horizontal_scale", "vertical_scale"):
            _check_positive(name, getattr(self, name))
        if not (math.isfinite(self.border_size) and self.border_size >= 0):
            raise ValueError(f"TerrainCfg.border_size must be >= 0, got {self.border_size!r}")
        cells = self.tile_size / self.horizontal_scale
        if abs(cells - round(cells)) > 1e-6 or round(cells) < 8:
            raise ValueError(
                f"TerrainCfg.tile_size={self.tile_size} must be a multiple (>= 8x) of "
                f"horizontal_scale={self.horizontal_scale}"
            )
        if self.vertical_scale > 0.05:
            raise ValueError(f"TerrainCfg.vertical_scale must be <= 0.05 m, got {self.vertical_scale}")
        self.types = tuple(self.types)
        self.obstacle_types = tuple(self.obstacle_types)
        if len(self.types) == 0:
            raise ValueError("TerrainCfg.types must name at least one terrain type")
        for field_name in ("types", "obstacle_types"):
            for t in getattr(self, field_name):
                check_type_name(t, field=f"TerrainCfg.{field_name}")
        if len(set(self.types)) != len(self.types):
            raise ValueError(f"TerrainCfg.types has duplicates: {self.types}")
        if self.type_proportions is not None:
            p = tuple(float(x) for x in self.type_proportions)
            if len(p) != len(self.types):
                raise ValueError(f"TerrainCfg.type_proportions has {len(p)} entries, types has {len(self.types)}")
            if any(not math.isfinite(x) or x < 0 for x in p) or sum(p) <= 0:
                raise ValueError(f"TerrainCfg.type_proportions must be >= 0 with a positive sum, got {p}")
            self.type_proportions = p
        for t, overrides in self.params.items():
            if t not in PARAM_TABLE:
                raise ValueError(f"TerrainCfg.params: unknown table entry {t!r}; valid: {tuple(PARAM_TABLE)}")
            for k, v in overrides.items():
                if k not in PARAM_TABLE[t]:
                    raise ValueError(
                        f"TerrainCfg.params[{t!r}]: unknown parameter {k!r}; valid: {tuple(PARAM_TABLE[t])}"
                    )
                if len(tuple(v)) != 2 or not all(math.isfinite(float(x)) for x in v):
                    raise ValueError(f"TerrainCfg.params[{t!r}][{k!r}] must be (easy, hard), got {v!r}")

    @property
    def tile_cells(self) -> int:
        """Samples per tile side (the tile's far edge is the next tile's first sample)."""
        return int(round(self.tile_size / self.horizontal_scale))

    @property
    def border_cells(self) -> int:
        return int(round(self.border_size / self.horizontal_scale))

    def param(self, table: str, name: str, d: float) -> float:
        """Parameter ``name`` of table entry ``table`` at difficulty ``d`` (overrides applied)."""
        base = PARAM_TABLE[table][name]
        if name in self.params.get(table, {}):
            easy, hard = self.params[table][name]
            base = ParamRange(float(easy), float(hard), base.unit, base.doc)
        return base.at(d)

    def column_types(self) -> list[str]:
        """Type name of every column, grouped by type in the order of ``types``."""
        n, k = self.num_cols, len(self.types)
        p = [1.0] * k if self.type_proportions is None else list(self.type_proportions)
        total = sum(p)
        exact = [n * x / total for x in p]
        counts = [int(math.floor(e)) for e in exact]
        order = sorted(range(k), key=lambda q: (-(exact[q] - counts[q]), q))  # largest remainder first
        for q in order[: n - sum(counts)]:
            counts[q] += 1
        # Every type with a share gets a column when there are enough, taken from the largest holders.
        for t in range(k):
            if p[t] > 0 and counts[t] == 0:
                donor = max(range(k), key=lambda q: (counts[q], -q))
                if counts[donor] > 1:
                    counts[donor] -= 1
                    counts[t] = 1
        out: list[str] = []
        for t, c in zip(self.types, counts):
            out += [t] * c
        return out


def check_type_name(name: str, field: str = "type") -> str:
    """Return ``name`` if it is in ``TERRAIN_TYPES``, else raise ``ValueError`` naming it and the valid ones."""
    if name not in TERRAIN_TYPES:
        raise ValueError(f"{field}: unknown terrain type {name!r}; valid types: {', '.join(TERRAIN_TYPES)}")
    return name


def param_table_markdown() -> str:
    """The parameter table as Markdown (for the README)."""
    lines = ["| type | parameter | d = 0 | d = 1 | unit | meaning |", "|---|---|---|---|---|---|"]
    for t, params in PARAM_TABLE.items():
        for k, p in params.items():
            lines.append(f"| {t} | `{k}` | {p.easy:g} | {p.hard:g} | {p.unit} | {p.doc} |")
    return "\n".join(lines)
