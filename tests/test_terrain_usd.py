"""USD export round trip (pxr and Newton add_usd) and the export script's CLI."""

import os
import subprocess
import sys

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom, UsdPhysics  # noqa: E402

from terrains import TerrainCfg, export_terrain_usd, generate_terrain  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "export_terrain.py")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    t = generate_terrain(
        TerrainCfg(
            num_rows=2,
            num_cols=3,
            tile_size=2.0,
            horizontal_scale=0.1,
            border_size=0.5,
            types=("stairs", "gaps", "walls"),
            seed=2,
        )
    )
    path = str(tmp_path_factory.mktemp("usd") / "terrain.usda")
    info = export_terrain_usd(t, path)
    return t, path, info


def test_usd_prims_and_triangles(exported):
    t, path, info = exported
    stage = Usd.Stage.Open(path)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/Terrain"
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    names = sorted(p.GetName() for p in meshes)
    tiles = sorted(f"tile_r{r:02d}_c{c:02d}_{t.tile_type_names[c]}_L{r}" for r in range(2) for c in range(3))
    assert names == sorted(tiles + ["border_x0", "border_x1", "border_y0", "border_y1"])
    assert "tile_r01_c00_stairs_L1" in names
    total = 0
    for p in meshes:
        assert p.HasAPI(UsdPhysics.CollisionAPI) and p.HasAPI(UsdPhysics.MeshCollisionAPI)
        assert UsdPhysics.MeshCollisionAPI(p).GetApproximationAttr().Get() == UsdPhysics.Tokens.none
        counts = np.asarray(UsdGeom.Mesh(p).GetFaceVertexCountsAttr().Get())
        assert np.all(counts == 3)
        total += len(counts)
    nx, ny = t.heights.shape
    assert total == info["triangles"] == 2 * (nx - 1) * (ny - 1)  # pieces cover the surface exactly once
    # A tile prim carries its parameters and its vertices are the heightfield samples.
    prim = stage.GetPrimAtPath("/Terrain/tile_r01_c00_stairs_L1")
    assert prim.GetAttribute("kivi:type").Get() == "stairs"
    assert prim.GetAttribute("kivi:level").Get() == 1
    assert prim.GetAttribute("kivi:step_height").Get() == pytest.approx(t.tile_params[1][0]["step_height"])
    pts = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    i0, i1, j0, j1 = t.tile_index_range(1, 0)
    np.testing.assert_allclose(pts[:, 2], t.heights[i0 : i1 + 1, j0 : j1 + 1].ravel(), atol=1e-6)
    np.testing.assert_allclose(pts[:, 2], t.height_at(pts[:, 0], pts[:, 1]), atol=1e-5)
    assert pts[:, 0].min() == pytest.approx(2.0) and pts[:, 0].max() == pytest.approx(4.0)


def test_newton_add_usd_static_collider(exported):
    newton = pytest.importorskip("newton")
    wp = pytest.importorskip("warp")
    _, path, info = exported
    with wp.ScopedDevice("cpu"):
        builder = newton.ModelBuilder()
        builder.add_usd(path)
    assert builder.body_count == 0
    assert builder.shape_count == len(info["prims"]) > 0
    assert set(builder.shape_body) == {-1}
    n_tris = sum(len(src.indices) // 3 for src in builder.shape_source if src is not None)
    assert n_tris == info["triangles"]


def _run(*args):
    return subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_script_writes_and_reports(tmp_path):
    out = tmp_path / "t.usda"
    r = _run(
        "--out",
        str(out),
        "--rows",
        "1",
        "--cols",
        "2",
        "--tile-size",
        "2",
        "--resolution",
        "0.1",
        "--border",
        "0.5",
        "--types",
        "rough,slope",
        "--seed",
        "4",
    )
    assert r.returncode == 0, r.stderr
    assert str(out) in r.stdout and "triangles" in r.stdout
    nx, ny = 1 * 20 + 10 + 1, 2 * 20 + 10 + 1
    assert f"{2 * (nx - 1) * (ny - 1)} triangles" in r.stdout
    assert Usd.Stage.Open(str(out)).GetPrimAtPath("/Terrain/tile_r00_c01_slope_L0").IsValid()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--out", "/nonexistent_dir_kivi/t.usda"], "does not exist"),
        (["--out", "/proc/kivi_t.usda"], "failed"),
        (["--out", "{tmp}/t.usda", "--types", "stairs,lava"], "'lava'"),
        (["--out", "{tmp}/t.usda", "--rows", "0"], "num_rows"),
        (["--out", "{tmp}/t.usda", "--resolution", "0"], "horizontal_scale"),
    ],
)
def test_script_fails_cleanly(tmp_path, args, needle):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = _run("--rows", "1", "--cols", "1", "--tile-size", "2", "--border", "0", *args)  # later flags win
    assert r.returncode != 0
    assert needle in r.stderr
    assert "Traceback" not in r.stderr
