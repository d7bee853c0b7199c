"""Procedural sub-terrain tiles for locomotion: one heightfield is the single source of geometry.

```python
from terrains import TerrainCfg, generate_terrain, Terrain, TerrainCurriculum, TERRAIN_TYPES
terrain = generate_terrain(TerrainCfg(num_rows=10, num_cols=20, tile_size=8.0, horizontal_scale=0.05, seed=0))
```
Newton (``add_terrain_to_builder``) and USD (``export_terrain_usd``) are imported lazily, so the core only
needs numpy (and torch for the curriculum).
"""

from .config import PARAM_TABLE, TERRAIN_TYPES, ParamRange, TerrainCfg, check_type_name, param_table_markdown
from .curriculum import TerrainCurriculum
from .generator import benchmark_generation, generate_terrain
from .heightfield_mesh import (
    heightfield_surface_height,
    heightfield_surface_mesh,
    heightfield_to_mesh,
    heightfield_top_triangles,
)
from .terrain import Terrain


def add_terrain_to_builder(builder, terrain, shape_cfg=None, label: str = "terrain") -> int:
    """See ``terrains.newton_terrain.add_terrain_to_builder``."""
    from .newton_terrain import add_terrain_to_builder as _add

    return _add(builder, terrain, shape_cfg=shape_cfg, label=label)


def export_terrain_usd(terrain, path, watertight: bool = False) -> dict:
    """See ``terrains.usd_export.export_terrain_usd``."""
    from .usd_export import export_terrain_usd as _export

    return _export(terrain, path, watertight=watertight)


__all__ = [
    "PARAM_TABLE",
    "TERRAIN_TYPES",
    "ParamRange",
    "Terrain",
    "TerrainCfg",
    "TerrainCurriculum",
    "add_terrain_to_builder",
    "benchmark_generation",
    "check_type_name",
    "export_terrain_usd",
    "generate_terrain",
    "heightfield_surface_height",
    "heightfield_surface_mesh",
    "heightfield_to_mesh",
    "heightfield_top_triangles",
    "param_table_markdown",
]
