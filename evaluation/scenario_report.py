"""The scenario table (paper Table III in simulation) as Markdown, CSV and JSON.

- ``scenarios.md``: the table (rows = tests, columns = variants, cells = ``successes/trials (low-high %)`` with the
  95 % Wilson score interval, ``evaluation.stats``), then the success criteria, the checkpoints and the provenance
  line; the table is plain GitHub Markdown, for ``docs/RESULTS.md`` to embed.
- ``scenarios.csv``: one row per (test, variant): counts, rate, interval, falls, collisions, distance, checkpoint.
- ``scenarios.json``: ``meta`` (argv, commit, device, date and the settings), ``criteria``, ``interval`` (the
  method), ``table`` (the Markdown table) and ``results`` (every cell, with its per-trial outcomes).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from evaluation.cells import json_safe
from evaluation.scenarios import TITLES
from evaluation.stats import Z_95

INTERVAL_METHOD = f"Wilson score interval, 95 % (z = {Z_95:.6f}), without continuity correction"

CSV_FIELDS = (
    "test",
    "title",
    "variant",
    "status",
    "successes",
    "trials",
    "completed",
    "fell_after_goal",
    "rate",
    "ci95_low",
    "ci95_high",
    "falls",
    "collisions",
    "mean_distance_m",
    "off_course",
    "mean_yaw_rate_deg_s",
    "checkpoint",
    "iteration",
)


def cell_text(result: dict | None) -> str:
    """``"146/200 (66-79 %)"`` (interval in whole percent), or ``"not trained"``."""
    if result is None or result.get("status") != "ok":
        return "not trained"
    low, high = 100 * result["ci95_low"], 100 * result["ci95_high"]
    return f"{result['successes']}/{result['trials']} ({low:.0f}-{high:.0f} %)"


def completed_text(result: dict | None) -> str:
    """``"86/200"``: trials at the goal at the end of T with no fall at all (``completed``), or ``"-"``."""
    if result is None or result.get("status") != "ok" or result.get("completed") is None:
        return "-"
    return f"{result['completed']}/{result['trials']}"


def markdown_table(results: list[dict], variants: list[str], scenarios: list[str], cell=cell_text) -> str:
    """Rows = tests, columns = variants, cells = ``cell(result)`` (default :func:`cell_text`)."""
    by = {(r["scenario"], r["variant"]): r for r in results}
    lines = ["| Test | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for s in scenarios:
        lines.append(f"| {TITLES[s]} | " + " | ".join(cell(by.get((s, v))) for v in variants) + " |")
    return "\n".join(lines) + "\n"


def provenance_line(meta: dict) -> str:
    return (
        f"{meta.get('date')}, commit {meta.get('commit')}, {meta.get('device_name')} ({meta.get('device')}); "
        f"`{' '.join(meta.get('argv', []))}`"
    )


def write_scenario_outputs(
    results: list[dict], variants: list[str], scenarios: list[str], criteria: dict, out_dir: Path, meta: dict
) -> dict[str, Path]:
    """Write ``scenarios.md``, ``scenarios.csv`` and ``scenarios.json`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = dict(md=out_dir / "scenarios.md", csv=out_dir / "scenarios.csv", json=out_dir / "scenarios.json")
    table = markdown_table(results, variants, scenarios)
    crit = "\n".join(f"- **{TITLES[s]}**: {criteria[s]}" for s in scenarios)
    ckpts = {r["variant"]: (r["checkpoint"], r["iteration"]) for r in results if r.get("status") == "ok"}
    used = "\n".join(f"- {v}: `{c}` (iteration {it})" for v, (c, it) in ckpts.items()) or "- none (no trained variant)"
    completed = markdown_table(results, variants, scenarios, cell=completed_text)
    paths["md"].write_text(
        f"{table}\nCells: successes/trials ({INTERVAL_METHOD} of the success rate, in whole percent): the goal "
        f"reached before any fall. Trials are parallel envs, {meta.get('seconds')} s each at vx = "
        f"{meta.get('vx')} m/s.\n\nCompleted: at the goal at the end with no fall in all {meta.get('seconds')} s "
        f"(the stricter former criterion):\n\n{completed}\n"
        f"\nGoals (success criteria):\n\n{crit}\n\nCheckpoints:\n\n{used}\n\n{provenance_line(meta)}\n"
    )
    by = {(r["scenario"], r["variant"]): r for r in results}
    with open(paths["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for s in scenarios:
            for v in variants:
                r = by.get((s, v), dict(status="not trained"))
                row = {k: r.get(k) for k in CSV_FIELDS}
                row.update(test=s, title=TITLES[s], variant=v)
                w.writerow({k: "" if x is None else x for k, x in row.items()})
    with open(paths["json"], "w") as f:
        json.dump(
            json_safe(dict(meta=meta, criteria=criteria, interval=INTERVAL_METHOD, table=table, results=results)),
            f,
            indent=1,
            allow_nan=False,
        )
    return paths
