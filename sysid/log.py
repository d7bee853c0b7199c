"""The joint log the identification reads: one ``.npz`` file (docs/SYSID.md, "Log format").

Keys (``T`` samples at 200 Hz, ``J`` joints; float arrays in rad, rad/s, s):

* ``joint_names`` (J,) str: whole legs in the canonical order of ``sim.lite3.JOINT_NAMES`` (e.g. the 3 ``FL_*``
  joints, or all 12).
* ``t`` (T,) s: sample times, uniformly 5 ms apart (the PD rate).
* ``q_target`` (T, J) rad: the commanded position target, held from ``t[k]`` to ``t[k + 1]``.
* ``q`` (T, J) rad and ``qd`` (T, J) rad/s: the measured joint state at ``t[k]``, when the PD reads it.

Optional: ``kp``, ``kd`` (scalars, N m/rad, N m s/rad) when the log was recorded with other gains than the
project's (``RobotCfg``); ``true_armature``, ``true_damping``, ``true_friction``, ``true_strength`` (J,) when the
log is synthetic and its parameters are known (reported beside the fit, never read by it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sysid.hanging import legs_of
from sysid.params import PARAM_NAMES, JointParams

LOG_RATE_HZ = 200.0
REQUIRED_KEYS: tuple[str, ...] = ("joint_names", "t", "q_target", "q", "qd")


class LogError(ValueError):
    """A log that cannot be used; the message is one line naming the file and the problem."""


@dataclass
class JointLog:
    """A validated joint log (see the module docstring for the fields)."""

    joint_names: tuple[str, ...]
    t: np.ndarray
    q_target: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    kp: float | None = None
    kd: float | None = None
    true: JointParams | None = None
    meta: dict[str, str] = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return self.t.shape[0]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def _fail(path: str | Path, msg: str) -> LogError:
    return LogError(f"{path}: {msg}")


def validate(log: JointLog, source: str | Path = "log") -> JointLog:
    """Check names, shapes, finiteness and the 200 Hz rate; return ``log`` with float64 arrays.

    Raises:
        LogError: the first problem found, as one line.
    """
    try:
        legs_of(log.joint_names)
    except ValueError as e:
        raise _fail(source, f"joint_names: {e}") from None
    J = len(log.joint_names)
    t = np.asarray(log.t, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 3:
        raise _fail(source, f"t must be a 1-D array of at least 3 sample times, got shape {t.shape}")
    T = t.shape[0]
    arrays = {}
    for key in ("q_target", "q", "qd"):
        a = np.asarray(getattr(log, key), dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != T:
            raise _fail(source, f"{key} must have shape (T, J) = ({T}, {J}), got {a.shape}")
        if a.shape[1] != J:
            raise _fail(source, f"{key} has {a.shape[1]} joint columns but joint_names lists {J} joints")
        arrays[key] = a
    for key, a in (("t", t), *arrays.items()):
        bad = ~np.isfinite(a)
        if bad.any():
            first = np.argwhere(bad)[0]
            raise _fail(source, f"{key} has {int(bad.sum())} non-finite values (first at index {tuple(first)})")
    dt = np.diff(t)
    expected = 1.0 / LOG_RATE_HZ
    if np.any(np.abs(dt - expected) > 1e-3 * expected):
        rate = 1.0 / float(np.median(dt)) if np.median(dt) > 0 else float("nan")
        raise _fail(
            source,
            f"samples must be uniformly {expected * 1e3:.1f} ms apart ({LOG_RATE_HZ:.0f} Hz, the PD rate); "
            f"got {rate:.1f} Hz (steps {dt.min() * 1e3:.3f}..{dt.max() * 1e3:.3f} ms)",
        )
    for key in ("kp", "kd"):
        v = getattr(log, key)
        if v is not None and (not np.isfinite(v) or v < 0):
            raise _fail(source, f"{key} must be a finite number >= 0, got {v}")
    log.t, log.q_target, log.q, log.qd = t, arrays["q_target"], arrays["q"], arrays["qd"]
    log.joint_names = tuple(str(n) for n in log.joint_names)
    if log.true is not None and log.true.num_joints != J:
        raise _fail(source, f"true parameters have {log.true.num_joints} joints, the log {J}")
    return log


def load_log(path: str | Path) -> JointLog:
    """Read and validate a ``.npz`` joint log.

    Raises:
        LogError: a missing or unreadable file, a missing key, or any problem :func:`validate` finds.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {key: data[key] for key in data.files}
    except (OSError, ValueError) as e:
        raise _fail(path, f"not a readable .npz file ({e})") from None
    missing = [key for key in REQUIRED_KEYS if key not in contents]
    if missing:
        raise _fail(path, f"missing key(s) {missing}; a log needs {list(REQUIRED_KEYS)} (docs/SYSID.md)")
    names = contents["joint_names"]
    if names.ndim != 1 or names.dtype.kind not in "US":
        raise _fail(path, f"joint_names must be a 1-D array of strings, got dtype {names.dtype} shape {names.shape}")
    gains = {}
    for key in ("kp", "kd"):
        if key in contents:
            v = contents[key]
            if v.size != 1 or v.dtype.kind not in "fiu":
                raise _fail(path, f"{key} must be one number, got dtype {v.dtype} shape {v.shape}")
            gains[key] = float(v.reshape(()))
    true = None
    true_keys = [f"true_{name}" for name in PARAM_NAMES]
    if any(key in contents for key in true_keys):
        if not all(key in contents for key in true_keys):
            raise _fail(path, f"true parameters need all of {true_keys}")
        try:
            true = JointParams(*(np.asarray(contents[key], dtype=np.float64) for key in true_keys))
        except ValueError as e:
            raise _fail(path, str(e)) from None
    meta = {}
    if "source" in contents and contents["source"].dtype.kind in "US":
        meta["source"] = str(contents["source"].reshape(()))
    log = JointLog(
        joint_names=tuple(str(n) for n in names),
        t=contents["t"],
        q_target=contents["q_target"],
        q=contents["q"],
        qd=contents["qd"],
        true=true,
        meta=meta,
        **gains,
    )
    return validate(log, path)


def save_log(log: JointLog, path: str | Path) -> Path:
    """Write ``log`` as a ``.npz`` in the documented format (true parameters and gains when set)."""
    path = Path(path)
    out: dict[str, np.ndarray] = {
        "joint_names": np.array(log.joint_names),
        "t": log.t,
        "q_target": log.q_target,
        "q": log.q,
        "qd": log.qd,
    }
    for key in ("kp", "kd"):
        if getattr(log, key) is not None:
            out[key] = np.array(getattr(log, key))
    if log.true is not None:
        for name, value in log.true.as_dict().items():
            out[f"true_{name}"] = value
    if "source" in log.meta:
        out["source"] = np.array(log.meta["source"])
    np.savez(path, **out)
    return path
