"""Summary rows (one per scene x vision x command) from episode results, as a text table and JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sim2sim.simulation import EpisodeResult

COMMANDS: dict[str, tuple[float, float, float]] = {
    "fwd_0.5": (0.5, 0.0, 0.0),
    "fwd_1.0": (1.0, 0.0, 0.0),
    "turn": (0.5, 0.0, 0.5),
}
"""Named commands (vx m/s, vy m/s, yaw rate rad/s): forward at 0.5 and 1.0 m/s, and a 1 m-radius left turn."""


def parse_commands(text: str) -> list[str]:
    """``"fwd_0.5,turn"`` -> names; ``"all"`` -> every command. ``ValueError`` names an unknown one."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(COMMANDS)
    unknown = [n for n in names if n not in COMMANDS]
    if unknown or not names:
        raise ValueError(f"unknown command(s) {unknown or [text]}; known: {', '.join(COMMANDS)} (or 'all')")
    return names


def _mean(values) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def summarise(scene: str, blocked: bool, command: str, results: list[EpisodeResult], options: dict) -> dict:
    """One JSON row. Means are over episodes (each episode's value is its mean after the settle time)."""
    passed = [r.passed for r in results if r.passed is not None]
    collided = [r.collided for r in results if r.collided is not None]
    return {
        "scene": scene,
        "blocked": blocked,
        "command": command,
        "command_value": list(COMMANDS[command]),
        "episodes": len(results),
        "falls": sum(r.fell for r in results),
        "passed": sum(passed) if passed else None,
        "collisions": sum(collided) if collided else None,
        "vel_err": _mean(r.vel_err for r in results),
        "vx_mean": _mean(r.vx_mean for r in results),
        "yaw_rate_err": _mean(r.yaw_rate_err for r in results),
        "yaw_drift": _mean(r.yaw_drift for r in results),
        "yaw_drift_abs": _mean(abs(r.yaw_drift) for r in results),
        "max_torque": float(max(r.max_torque for r in results)),
        "saturation": _mean(r.saturation for r in results),
        "progress_x": _mean(r.progress_x for r in results),
        "fall_times_s": [r.fall_time_s for r in results if r.fell],
        **options,
    }


def _f(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def format_table(rows: list[dict]) -> str:
    """Markdown table: falls, passed, |v - cmd|, vx, yaw drift, yaw-rate error, max torque, saturation."""
    head = (
        "| scene | vision | command | falls | passed | \\|v - cmd\\| m/s | vx m/s | yaw drift rad | "
        "\\|yaw rate err\\| rad/s | max \\|tau\\| N m | saturated |"
    )
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        n = r["episodes"]
        passed = "-" if r["passed"] is None else f"{r['passed']}/{n}"
        if r.get("collisions"):
            passed += f" ({r['collisions']} hit box)"
        lines.append(
            f"| {r['scene']} | {'blocked' if r['blocked'] else 'clean'} | {r['command']} | {r['falls']}/{n} | "
            f"{passed} | {_f(r['vel_err'], '.3f')} | {_f(r['vx_mean'], '.2f')} | {_f(r['yaw_drift'], '+.2f')} | "
            f"{_f(r['yaw_rate_err'], '.3f')} | {r['max_torque']:.1f} | {_f(r['saturation'] * 100, '.2f')} % |"
        )
    return "\n".join(lines)


def write_json(rows: list[dict], path: Path | str) -> None:
    """Write the rows as a JSON list (NaN -> null)."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        if isinstance(v, np.generic):
            return clean(v.item())
        return v

    Path(path).write_text(json.dumps(clean(rows), indent=1) + "\n")
