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


def test_prior_csv_is_prepended_and_until_cuts(kivi_ckpt, tmp_path):
    # a resumed run whose early event files are gone: the earlier CSV supplies those iterations, the events win
    # where both have one, and --until drops iterations past the checkpoint
    curves = load_script("training_curves")
    first = tmp_path / "first"
    assert curves.main(["--log-dir", str(kivi_ckpt.parent), "--out", str(first)]) == 0
    events = list(csv.DictReader(first.with_suffix(".csv").open()))
    last = max(int(r["iteration"]) for r in events)
    prior = tmp_path / "prior.csv"
    with prior.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["iteration", "Loss/value", "Old/only"])
        w.writerow([-5, 1.5, 2.5])
        w.writerow([last, 123.0, ""])
        w.writerow([last + 10, 7.0, ""])
    out = tmp_path / "merged"
    args = ["--log-dir", str(kivi_ckpt.parent), "--prior-csv", str(prior), "--out", str(out)]
    assert curves.main(args) == 0
    rows = {int(r["iteration"]): r for r in csv.DictReader(out.with_suffix(".csv").open())}
    assert float(rows[-5]["Old/only"]) == 2.5 and float(rows[-5]["Loss/value"]) == 1.5
    assert float(rows[last]["Loss/value"]) != 123.0  # the event file's value
    assert float(rows[last + 10]["Loss/value"]) == 7.0
    assert curves.main([*args, "--until", str(last)]) == 0
    rows = [int(r["iteration"]) for r in csv.DictReader(out.with_suffix(".csv").open())]
    assert max(rows) == last and min(rows) == -5


def test_bad_prior_csv_is_one_line(kivi_ckpt, tmp_path, capsys):
    curves = load_script("training_curves")
    bad = tmp_path / "bad.csv"
    bad.write_text("step,a\n1,2\n")
    for prior in (bad, tmp_path / "missing.csv"):
        code = curves.main(
            ["--log-dir", str(kivi_ckpt.parent), "--prior-csv", str(prior), "--out", str(tmp_path / "x")]
        )
        assert code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(prior) in err
