"""USD export of a terrain: one collision ``UsdGeom.Mesh`` per tile plus the border strips.

Layout (metres, Z up, ``metersPerUnit = 1``)::

    /Terrain                                   Xform (default prim), kivi:* metadata of the grid
    /Terrain/tile_r03_c05_stairs_L3            Mesh, open top surface of that tile, kivi:* tile parameters
    /Terrain/border_x0 .. border_y1            Mesh, the flat border around the grid (4 strips)
    /Terrain/watertight                        Mesh, optional: the closed whole-field solid, *no* collision API

Tile and border meshes share their boundary vertices' positions and together cover exactly the heightfield
surface (``2 (nx-1) (ny-1)`` triangles). Every collision mesh has ``UsdPhysics.CollisionAPI`` and
``UsdPhysics.MeshCollisionAPI`` with approximation ``"none"`` (triangle mesh) and no rigid body (static).
The watertight solid is omitted by default; when requested it carries no collision API so that it does not
duplicate contacts (use it for rendering or ray casting).
"""

from __future__ import annotations

import json
import os

import numpy as np

from .terrain import Terrain


def _scalar_attrs(params: dict) -> dict:
    return {k: v for k, v in params.items() if isinstance(v, (bool, int, float, str, np.floating, np.integer))}


def _define_mesh(stage, path: str, vertices: np.ndarray, triangles: np.ndarray, collision: bool):
    from pxr import Gf, UsdGeom, UsdPhysics, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(vertices, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(triangles), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(triangles, np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    mesh.CreateExtentAttr([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])
    if collision:
        prim = mesh.GetPrim()
        UsdPhysics.CollisionAPI.Apply(prim)
        UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr(UsdPhysics.Tokens.none)
    return mesh


def _set_custom(prim, name: str, value) -> None:
    from pxr import Sdf

    if isinstance(value, (bool, np.bool_)):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.Bool, custom=True).Set(bool(value))
    elif isinstance(value, (int, np.integer)):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.Int, custom=True).Set(int(value))
    elif isinstance(value, (float, np.floating)):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.Double, custom=True).Set(float(value))
    else:
        prim.CreateAttribute(name, Sdf.ValueTypeNames.String, custom=True).Set(str(value))


def export_terrain_usd(terrain: Terrain, path: str | os.PathLike, watertight: bool = False) -> dict:
    """Write ``terrain`` to ``path`` (``.usda`` text, ``.usd``/``.usdc`` binary).

    Returns:
        ``dict(path, triangles, prims)``: absolute path, collision triangles written (all tile + border
        meshes), collision mesh prim paths.

    Raises:
        ValueError: bad extension. FileNotFoundError / PermissionError: the directory is missing / unwritable.
    """
    from pxr import Tf, Usd, UsdGeom

    path = os.path.abspath(os.fspath(path))
    if os.path.splitext(path)[1].lower() not in (".usda", ".usd", ".usdc"):
        raise ValueError(f"path {path!r} must end in .usda, .usd or .usdc")
    parent = os.path.dirname(path)
    if not os.path.isdir(parent):
        raise FileNotFoundError(f"output directory {parent!r} does not exist")
    if not os.access(parent, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise PermissionError(f"cannot write {path!r}: permission denied")

    try:
        stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        root = UsdGeom.Xform.Define(stage, "/Terrain").GetPrim()
        stage.SetDefaultPrim(root)
        meta = dict(
            num_rows=terrain.num_rows,
            num_cols=terrain.num_cols,
            tile_size=terrain.tile_size,
            horizontal_scale=terrain.horizontal_scale,
            vertical_scale=terrain.vertical_scale,
            origin_x=terrain.origin[0],
            origin_y=terrain.origin[1],
            seed=terrain.cfg.seed,
            column_types=",".join(terrain.tile_type_names),
        )
        for k, v in meta.items():
            _set_custom(root, f"kivi:{k}", v)

        prims, n_tris = [], 0
        tile_of = {terrain.tile_name(r, c): (r, c) for r in range(terrain.num_rows) for c in range(terrain.num_cols)}
        for name, rng in terrain.surface_pieces():
            vertices, triangles = terrain.piece_mesh(rng)
            prim_path = f"/Terrain/{name}"
            prim = _define_mesh(stage, prim_path, vertices, triangles, collision=True).GetPrim()
            _set_custom(prim, "kivi:index_range", json.dumps(list(rng)))
            if name in tile_of:
                r, c = tile_of[name]
                params = terrain.tile_params[r][c]
                _set_custom(prim, "kivi:row", r)
                _set_custom(prim, "kivi:col", c)
                for k, v in _scalar_attrs(params).items():
                    _set_custom(prim, f"kivi:{k}", v)
                _set_custom(prim, "kivi:params_json", json.dumps(params))
                _set_custom(prim, "kivi:spawn", json.dumps([float(v) for v in terrain.tile_origins[r, c]]))
            prims.append(prim_path)
            n_tris += len(triangles)
        if watertight:
            v, t = terrain.triangle_mesh()
            _define_mesh(stage, "/Terrain/watertight", v, t, collision=False)
        stage.GetRootLayer().Export(path)
    except Tf.ErrorException as e:  # pxr reports I/O failures this way
        raise OSError(f"USD export to {path!r} failed: {e}") from None
    if not os.path.isfile(path):
        raise OSError(f"USD export to {path!r} failed: no file written")
    return dict(path=path, triangles=n_tris, prims=prims)
