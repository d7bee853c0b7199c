"""benchmarks/collision_divergence.py: pipeline specs, the foot-penetration measure, and one short run."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import collision_divergence as cd  # noqa: E402

from sim import lite3  # noqa: E402


class StepTerrain:
    """Flat ground at z = 0 for x < 0, a 0.1 m step for x >= 0."""

    @staticmethod
    def height_at(x, y):
        return np.where(np.asarray(x) >= 0.0, 0.1, 0.0) + 0.0 * np.asarray(y)


def test_parse_spec():
    assert cd.parse_spec("mujoco") == ("mujoco", 1, None, None, None, None)
    assert cd.parse_spec("newton:4") == ("newton", 4, None, None, None, None)
    assert cd.parse_spec("newton:4:0.02") == ("newton", 4, 0.02, None, None, None)
    assert cd.parse_spec("newton:4::0.03") == ("newton", 4, None, 0.03, None, None)
    assert cd.parse_spec("newton:4:::0.03") == ("newton", 4, None, None, 0.03, None)
    assert cd.parse_spec("newton:1::::pipeline") == ("newton", 1, None, None, None, "pipeline")
    for bad in ("newton:four", "newton:4:0.01:0.02:1:2"):
        with pytest.raises(ValueError, match="newton:k:gap"):
            cd.parse_spec(bad)


def test_foot_penetration_counts_smooth_ground_only():
    r = lite3.FOOT_RADIUS
    feet = np.array(
        [
            [
                [-0.5, 0.0, r - 0.004],  # 4 mm into the lower floor
                [0.5, 0.0, 0.1 + r + 0.01],  # 1 cm above the step's top
                [0.01, 0.0, r - 0.05],  # beside the riser: left out
                [-0.5, 1.0, r - 0.012],
            ]
        ]
    )  # 12 mm deep
    depth, centre_inside = cd.foot_penetration(StepTerrain(), feet)
    assert np.allclose(np.sort(depth), [-0.01, 0.004, 0.012])
    assert centre_inside.tolist() == [False, False, True, False]  # only the foot pushed into the riser
    summary = cd.penetration_summary(depth, centre_inside)
    assert summary["samples"] == 3 and summary["share_below_surface"] == pytest.approx(2 / 3, abs=1e-4)
    assert summary["share_deeper_than_5mm"] == pytest.approx(1 / 3, abs=1e-4) and summary["max_mm"] == 12.0
    assert 4.0 < summary["p50_mm"] < 12.0 and summary["share_centre_inside_terrain"] == 0.25


def test_short_run_writes_penetration_and_gap(tmp_path):
    checkpoint = ROOT / "checkpoints" / "kivi.pt"
    if not checkpoint.is_file():
        pytest.skip("checkpoints/kivi.pt is not in this checkout")
    out = tmp_path / "collision.json"
    # Interval 2 with Newton's speculative contacts (the step's graph passes the 10 ms horizon to every pass), the
    # legs through Newton's pipeline; then the default closed-form leg contacts.
    assert (
        cd.main(
            [
                "--num-envs",
                "4",
                "--steps",
                "12",
                "--collision",
                "newton:2:0.012:0.02:0.03:pipeline,newton",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    result, analytic = json.loads(out.read_text())
    assert (result["leg_collider"], analytic["leg_collider"]) == ("pipeline", "analytic")
    # No foot or shank triangle pairs left in Newton's pass; their contacts still reach the solver.
    assert not {"foot", "shank"} & set(analytic.get("triangle_pairs_share", {}))
    assert analytic["contacts_per_world"] > 0 and analytic["diverged"] == 0
    assert result["collision_interval"] == 2 and result["contact_gap"] == 0.012 and result["foot_contact_gap"] == 0.02
    assert result["speculative_gap_max"] == 0.03
    assert result["collision_ms_per_step"] > 0  # two passes per policy step, replayed at steps 0 and 10
    pen = result["foot_penetration"]
    assert pen["samples"] > 0 and 0.0 <= pen["share_below_surface"] <= 1.0 and pen["max_mm"] >= pen["p50_mm"] >= 0.0
    assert 0.0 <= pen["share_centre_inside_terrain"] <= 1.0
    assert result["contacts_per_world"] > 0 and result["overflow_worlds_per_env_step"] == 0.0
    assert result["env_steps"] == 48 and result["diverged"] == 0
    # Triangle pairs of the last pass, per world, by link: the feet stand on the terrain, so they have some.
    assert result["triangle_pairs_per_world"] > 0 and result["triangle_pairs_share"]["foot"] > 0
    assert set(result["triangle_pairs_share"]) <= {"base", "hip", "thigh", "shank", "foot"}
    assert sum(result["triangle_pairs_share"].values()) == pytest.approx(1.0, abs=0.01)
