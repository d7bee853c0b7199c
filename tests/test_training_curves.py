"""scripts/training_curves.py turns a run's TensorBoard logs into a CSV and a PNG."""

import csv

from tests.conftest import load_script


def test_curves_from_a_training_run(kivi_ckpt, tmp_path):
    curves = load_script("training_curves")
    out = tmp_path / "curves" / "kivi"
    assert curves.main(["--log-dir", str(kivi_ckpt.parent), "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.with_suffix(".csv").open()))
    assert rows and "Loss/value" in rows[0] and "Curriculum/terrain_level_stairs" in rows[0]
    assert "Loss/estimator_height_scan" in rows[0]
    png = out.with_suffix(".png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_missing_logs_are_reported(tmp_path, capsys):
    curves = load_script("training_curves")
    assert curves.main(["--log-dir", str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 2
    assert "no TensorBoard event files" in capsys.readouterr().err
