"""The terrain as one static Newton heightfield shape.

Orientation: ``newton.Heightfield`` stores ``data[row, col]`` with **columns along x and rows along y**
(the MuJoCo hfield convention; ``row 0`` at ``y = -hy``, ``col 0`` at ``x = -hx``, spacing ``2 hx / (ncol - 1)``;
see ``newton/_src/utils/heightfield.py::get_triangle_shape_from_heightfield``), centred on the shape frame.
Our grid is ``heights[i, j]`` with ``i -> x``, ``j -> y``, so Newton gets ``heights.T`` with
``nrow = ny``, ``ncol = nx``, ``hx = Lx / 2``, ``hy = Ly / 2`` and the shape placed at the grid centre.
Newton splits each cell along ``p00 -> p11``, the same diagonal as ``heightfield_mesh``.
"""

from __future__ import annotations

import numpy as np

from .terrain import Terrain


def terrain_to_heightfield(terrain: Terrain):
    """``(newton.Heightfield, centre (x, y, 0))`` of ``terrain`` (data = ``heights.T``, explicit z range)."""
    import newton

    h = np.ascontiguousarray(terrain.heights.T, dtype=np.float32)  # (ny, nx): rows along y
    ny, nx = h.shape
    lx, ly = terrain.size
    zmin, zmax = float(h.min()), float(h.max())
    if zmax <= zmin:  # a flat field: keep a non-empty range so the surface sits at zmin
        zmax = zmin + terrain.vertical_scale
    hf = newton.Heightfield(data=h, nrow=ny, ncol=nx, hx=lx / 2.0, hy=ly / 2.0, min_z=zmin, max_z=zmax)
    centre = (terrain.origin[0] + lx / 2.0, terrain.origin[1] + ly / 2.0, 0.0)
    return hf, centre


def add_terrain_to_builder(builder, terrain: Terrain, shape_cfg=None, label: str = "terrain") -> int:
    """Add ``terrain`` to ``builder`` as ONE static heightfield shape (body -1, world -1, collides with all worlds).

    Args:
        builder: ``newton.ModelBuilder``, outside any ``begin_world`` context.
        terrain: the generated terrain.
        shape_cfg: ``newton.ModelBuilder.ShapeConfig`` (friction, contact params); default: the builder's.

    Returns:
        The new shape id.
    """
    import warp as wp

    if not isinstance(terrain, Terrain):
        raise ValueError(f"terrain must be a terrains.Terrain, got {type(terrain).__name__}")
    if builder.current_world != -1:
        raise ValueError(
            f"add_terrain_to_builder: builder.current_world={builder.current_world}; add the terrain outside "
            "begin_world()/end_world() so it is global (world -1)"
        )
    hf, centre = terrain_to_heightfield(terrain)
    return builder.add_shape_heightfield(
        xform=wp.transform(wp.vec3(*centre), wp.quat_identity()), heightfield=hf, cfg=shape_cfg, label=label
    )
