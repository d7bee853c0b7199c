"""The observation layout, defined once: per flat observation group, its ordered terms and where their scales come
from. The env's assembly (``sim/newton_env/observations.py``), the deployment contract (``learning/deploy/
contract.py``, ``observation.layout``), every reader that slices an observation and the table of
docs/DEPLOYMENT.md section 4 (:func:`markdown_table`) are derived from here.

```python
from sim.newton_env.observation_layout import POLICY

POLICY.dim()                  # 45
POLICY.slice("joint_pos")     # slice(9, 21)
scales = POLICY.scales(ObservationCfg())  # 45 floats, from ObservationCfg.ang_vel_scale, .command_scale, ...
```

A term's ``scale`` / ``noise`` / ``clip`` name a field of :class:`sim.newton_env.config.ObservationCfg` (``None``: a
scale of 1, no noise, no clip). A term of ``size=None`` has a size set by the env's configuration (the height scan's
points): pass it in ``sizes``; without it the term is absent (sensors off).

Pure Python (the standard library only): importing it, with its package's config modules, loads no Warp and
compiles nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class ObsTerm:
    """One quantity of an observation vector.

    ``size`` entries (``None``: set by the env config, see :meth:`ObsGroupLayout.resolved`); ``unit`` and
    ``frame`` of the raw quantity, before the scale; ``description`` is the text of the deployment contract.
    """

    name: str
    size: int | None
    unit: str
    frame: str
    description: str
    scale: str | None = None
    """``ObservationCfg`` field of its scale (a float, or one per entry); ``None``: 1."""
    noise: str | None = None
    """``ObservationCfg`` field of its training noise: uniform in +-value, in ``unit``, scaled with the term."""
    clip: str | None = None
    """``ObservationCfg`` field of its clip range: a bound ``c`` (to [-c, c]) or a ``(low, high)`` pair."""


@dataclass(frozen=True)
class ObsGroupLayout:
    """The ordered terms of the flat observation group ``name`` (a key of the env's TensorDict), ``(N, dim)``."""

    name: str
    terms: tuple[ObsTerm, ...]
    doc: str

    def __post_init__(self) -> None:
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"observation group {self.name!r}: term names repeat: {names}")

    def term(self, name: str) -> ObsTerm:
        for t in self.terms:
            if t.name == name:
                return t
        raise KeyError(f"observation group {self.name!r} has no term {name!r}; its terms: {self.names()}")

    def names(self) -> list[str]:
        return [t.name for t in self.terms]

    def resolved(self, sizes: Mapping[str, int] | None = None) -> list[tuple[ObsTerm, int]]:
        """The present terms with their sizes: fixed sizes from the table, the others from ``sizes`` (a term of
        ``size=None`` missing from ``sizes`` is absent). Raises ``ValueError`` on a size that contradicts the
        table or names no variable-size term, ``KeyError`` on an unknown name."""
        sizes = dict(sizes or {})
        for name, n in sizes.items():
            t = self.term(name)
            if t.size is not None and t.size != n:
                raise ValueError(f"observation group {self.name!r}: term {name!r} has size {t.size}, got {n}")
            if not (isinstance(n, int) and n > 0):
                raise ValueError(f"observation group {self.name!r}: size of {name!r} must be an int > 0, got {n!r}")
        out = []
        for t in self.terms:
            if t.size is not None:
                out.append((t, t.size))
            elif t.name in sizes:
                out.append((t, sizes[t.name]))
        return out

    def slices(self, sizes: Mapping[str, int] | None = None) -> dict[str, slice]:
        """``{term name: slice}`` of the present terms, in order (see :meth:`resolved`)."""
        out, start = {}, 0
        for t, n in self.resolved(sizes):
            out[t.name] = slice(start, start + n)
            start += n
        return out

    def slice(self, name: str, sizes: Mapping[str, int] | None = None) -> slice:
        """The columns of term ``name`` (``KeyError`` if it is not in the group or absent)."""
        slices = self.slices(sizes)
        if name not in slices:
            raise KeyError(f"observation group {self.name!r}: term {name!r} is absent without its size in 'sizes'")
        return slices[name]

    def dim(self, sizes: Mapping[str, int] | None = None) -> int:
        """Width of the group: the sum of the present terms' sizes."""
        return sum(n for _, n in self.resolved(sizes))

    def scales(self, cfg, sizes: Mapping[str, int] | None = None) -> list[float]:
        """Per entry the scale of its term from ``cfg`` (an ``ObservationCfg``), ``dim`` floats."""
        return [s for t, n in self.resolved(sizes) for s in term_scale(t, cfg, n)]

    def noise_amplitudes(self, cfg, sizes: Mapping[str, int] | None = None) -> list[float]:
        """Per entry the amplitude of its uniform training noise in the scaled observation (``noise * scale``),
        ``dim`` floats; all zero when ``cfg.noise`` is off."""
        out: list[float] = []
        for t, n in self.resolved(sizes):
            if cfg.noise and t.noise is not None:
                amp = float(getattr(cfg, t.noise))
                out.extend(amp * s for s in term_scale(t, cfg, n))
            else:
                out.extend([0.0] * n)
        return out


def term_scale(term: ObsTerm, cfg, size: int | None = None) -> tuple[float, ...]:
    """The ``size`` per-entry scales of ``term`` from ``cfg`` (an ``ObservationCfg``); ``size`` defaults to the
    term's. A field holding one float applies to every entry; a sequence must have one value per entry
    (``ValueError`` naming the field otherwise)."""
    n = term.size if size is None else size
    if n is None:
        raise ValueError(f"term {term.name!r} has no fixed size: pass 'size'")
    if term.scale is None:
        return (1.0,) * n
    value = getattr(cfg, term.scale)
    if isinstance(value, int | float):
        return (float(value),) * n
    values = tuple(float(v) for v in value)
    if len(values) != n:
        raise ValueError(
            f"{type(cfg).__name__}.{term.scale} must be a float or {n} floats (term {term.name!r}), got {value!r}"
        )
    return values


def check_config(cfg) -> None:
    """Every scale / noise / clip field the table names exists on ``cfg`` (an ``ObservationCfg``), every scale
    fits its term and every noise amplitude is >= 0 (``ValueError`` naming the field otherwise)."""
    cls = type(cfg).__name__
    for group in GROUPS.values():
        for t in group.terms:
            for field in (t.scale, t.noise, t.clip):
                if field is not None and not hasattr(cfg, field):
                    raise ValueError(f"{cls} has no field {field!r} (term {group.name}.{t.name})")
            if t.size is not None:
                term_scale(t, cfg)
            if t.noise is not None:
                amp = getattr(cfg, t.noise)
                if not (isinstance(amp, int | float) and amp >= 0):
                    raise ValueError(f"{cls}.{t.noise} must be a float >= 0 (term {t.name!r}), got {amp!r}")


# --- the table --------------------------------------------------------------------------------------------------
_JOINT_FRAME = "joint"

POLICY = ObsGroupLayout(
    "policy",
    (
        ObsTerm(
            "ang_vel",
            3,
            "rad/s",
            "base",
            "base angular velocity in the base frame (rad/s) * scale (IMU gyro)",
            scale="ang_vel_scale",
            noise="noise_ang_vel",
        ),
        ObsTerm(
            "projected_gravity",
            3,
            "1",
            "base",
            "unit gravity direction in the base frame, (0, 0, -1) when level",
            noise="noise_gravity",
        ),
        ObsTerm(
            "command",
            3,
            "m/s, m/s, rad/s",
            "base",
            "velocity command (vx m/s, vy m/s, yaw rate rad/s) in the base frame * scale",
            scale="command_scale",
        ),
        ObsTerm(
            "joint_pos",
            12,
            "rad",
            _JOINT_FRAME,
            "q - default_joint_pos (rad), joint order 'joints.names'",
            noise="noise_joint_pos",
        ),
        ObsTerm(
            "joint_vel",
            12,
            "rad/s",
            _JOINT_FRAME,
            "qd (rad/s) * scale",
            scale="joint_vel_scale",
            noise="noise_joint_vel",
        ),
        ObsTerm(
            "last_action",
            12,
            "1",
            _JOINT_FRAME,
            "a_{t-1}: previous 'actions' output (clipped to +-action_clip), zeros at episode start",
        ),
    ),
    "o_t, the actor's and the deployed graph's input (with noise in training); 'proprio_history' stacks the last "
    "history_length o_t, oldest first",
)

_LIN_VEL = ObsTerm("lin_vel", 3, "m/s", "base", "base linear velocity in the base frame (m/s)")
_FOOT_FORCES = ObsTerm(
    "foot_forces",
    8,
    "m g (robot weight)",
    "world",
    "per foot FL, FR, HL, HR: (|f_xy|, f_z) of its contact force / (m g), clipped to +-foot_force_clip",
    clip="foot_force_clip",
)

EXPLICIT = ObsGroupLayout(
    "est_explicit",
    (_LIN_VEL, _FOOT_FORCES),
    "e_t, the target of the kinesthetic module's explicit estimate e_hat (its first EstimatorCfg.explicit_dim)",
)

CRITIC = ObsGroupLayout(
    "critic",
    (
        _LIN_VEL,
        ObsTerm("proprio", POLICY.dim(), "as 'policy'", "as 'policy'", "o_t without noise, the layout of 'policy'"),
        _FOOT_FORCES,
        ObsTerm(
            "height_scan",
            None,
            "m",
            "base yaw-aligned grid",
            "terrain height minus base height at the scan points (sensors on; HeightScanCfg sets the count)",
            clip="height_scan_clip",
        ),
    ),
    "the critic's privileged input",
)

GROUPS: dict[str, ObsGroupLayout] = {g.name: g for g in (POLICY, EXPLICIT, CRITIC)}
"""The flat observation groups with a per-entry layout, by their TensorDict key."""


# --- derived views ----------------------------------------------------------------------------------------------
def contract_layout(cfg) -> list[dict]:
    """``observation.layout`` of the deployment contract: per term of :data:`POLICY` its ``name``, ``slice``
    ``[start, stop]``, per-entry ``scale`` (from ``cfg``, an ``ObservationCfg``) and ``description``."""
    slices = POLICY.slices()
    return [
        {
            "name": t.name,
            "slice": [slices[t.name].start, slices[t.name].stop],
            "scale": list(term_scale(t, cfg)),
            "description": t.description,
        }
        for t in POLICY.terms
    ]


def _format_values(values: tuple[float, ...]) -> str:
    if len(set(values)) == 1:
        return f"{values[0]:g}"
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"


def markdown_table(group: ObsGroupLayout = POLICY, cfg=None, sizes: Mapping[str, int] | None = None) -> str:
    """``group``'s layout as a Markdown table (slice, term, content, unit, frame, scale, training noise), the values
    from ``cfg`` (default: ``ObservationCfg()``). docs/DEPLOYMENT.md section 4 holds :data:`POLICY`'s."""
    if cfg is None:
        from sim.newton_env.config import ObservationCfg

        cfg = ObservationCfg()
    slices = group.slices(sizes)
    lines = [
        "| slice | term | content | unit | frame | scale | training noise |",
        "|---|---|---|---|---|---|---|",
    ]
    for t, n in group.resolved(sizes):
        s = slices[t.name]
        scale = "1" if t.scale is None else f"x {_format_values(term_scale(t, cfg, n))} (`{t.scale}`)"
        unit = "" if t.unit == "1" else f" {t.unit}"
        noise = "-" if t.noise is None else f"+-{float(getattr(cfg, t.noise)):g}{unit} (`{t.noise}`)"
        cells = (f"{s.start}:{s.stop}", f"`{t.name}`", t.description, t.unit, t.frame, scale, noise)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m sim.newton_env.observation_layout: the table of docs/DEPLOYMENT.md section 4
    print(markdown_table())
