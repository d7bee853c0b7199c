"""Diverged worlds per collision pipeline: a policy on the default terrain with MuJoCo-Warp's and Newton's collisions.

    python benchmarks/collision_divergence.py [--checkpoint checkpoints/kivi.pt] [--num-envs 64] [--steps 500]
        [--collision mujoco,newton,newton:4,newton:4:0.02] [--device cpu] [--out benchmarks/results/....json]

Each pipeline runs the same policy (mean actions), terrain (``TerrainCfg(seed=0)``, training curriculum tiles) and
seed at a constant command of 0.8 m/s; ``newton:k`` is Newton's pipeline with ``SimCfg.collision_interval = k``
(one collision pass every k substeps), ``newton:k:gap`` the same with ``SimCfg.contact_gap = gap`` (m),
``newton:k:gap:foot_gap`` also with ``SimCfg.foot_contact_gap = foot_gap``, ``newton:k:gap:foot_gap:s`` also with
Newton's speculative contacts (``SimCfg.speculative_gap_max = s``), ``newton:k:gap:foot_gap:s:legs`` also with
``SimCfg.leg_collider = legs`` ("analytic" or "pipeline"); an empty field keeps a default. A diverged
world (non-finite state, a joint speed > 100 rad/s or a base speed > 20 m/s; the env terminates and resets it) is
recorded with its terrain type and level, its episode step and its joint / base speeds before and after the step.

Foot penetration, at the end of every policy step (the most substeps after the last collision pass when k > 1):
``terrain height under the foot centre + foot radius - foot centre height`` (m, vertical), over the feet on smooth
ground (the surface within 3 cm of the foot varies by < 3 cm, so a foot beside a step's riser is not counted),
summarised as quantiles of the positive values and the share of samples deeper than 5 mm; and over all feet, the
share whose centre is below the surface (more than a radius deep, also through a riser). The cost of Newton's
collisions, every 10th policy step: the heightfield triangle-shape pairs of the last pass (per world, by robot link)
and the time of one policy step's collision passes replayed alone (a captured graph, median). One JSON object per
pipeline to stdout, all of them to ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402


def parse_spec(spec: str) -> tuple[str, int, float | None, float | None, float | None, str | None]:
    """``"mujoco"`` / ``"newton"`` / ``"newton:k"`` / ``"newton:k:gap"`` / ``"newton:k:gap:foot_gap"`` /
    ``"newton:k:gap:foot_gap:speculative_max"`` / ``"newton:k:gap:foot_gap:speculative_max:leg_collider"`` ->
    (collision, collision_interval, contact_gap, foot_contact_gap, speculative_gap_max, leg_collider); an empty
    field keeps the default."""
    collision, _, rest = spec.partition(":")
    fields = rest.split(":") if rest else []
    try:
        if len(fields) > 5:
            raise ValueError
        interval, gap, foot_gap, speculative, legs = (fields + [""] * 5)[:5]
        if legs not in ("", "analytic", "pipeline"):
            raise ValueError
        return (
            collision,
            int(interval or 1),
            *(float(v) if v else None for v in (gap, foot_gap, speculative)),
            legs or None,
        )
    except ValueError:
        raise ValueError(
            f"collision spec {spec!r}: expected 'mujoco', 'newton', 'newton:k', 'newton:k:gap', "
            "'newton:k:gap:foot_gap', 'newton:k:gap:foot_gap:speculative_max' or "
            "'newton:k:gap:foot_gap:speculative_max:analytic|pipeline'"
        ) from None


def foot_penetration(
    terrain, feet: np.ndarray, probe: float = 0.03, max_relief: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """Penetration of the feet ``(N, 4, 3)`` (world, sphere centres) into the terrain.

    Returns ``(depth, centre_inside)``: ``depth`` (m, > 0: into the ground) is the vertical penetration of the feet on
    smooth ground (feet where the surface within ``probe`` m varies by ``max_relief`` m or more are left out);
    ``centre_inside`` (bool, every foot) marks foot centres below the surface, i.e. more than a foot radius into the
    terrain, which also catches a foot pushed through a step's riser."""
    from sim import lite3

    x, y, z = (feet[..., i].reshape(-1).astype(np.float64) for i in range(3))
    offsets = ((0.0, 0.0), (probe, 0.0), (-probe, 0.0), (0.0, probe), (0.0, -probe))
    h = np.stack([terrain.height_at(x + dx, y + dy) for dx, dy in offsets])
    smooth = h.max(axis=0) - h.min(axis=0) < max_relief
    return (h[0] + lite3.FOOT_RADIUS - z)[smooth], h[0] > z


def penetration_summary(depth: np.ndarray, centre_inside: np.ndarray | None = None) -> dict:
    """Quantiles (mm) of the positive penetrations, the shares of samples in contact / deeper than 5 mm, and the
    share of all foot samples whose centre is inside the terrain."""
    inside = depth[depth > 0.0]
    q = np.quantile(inside, (0.5, 0.9, 0.99)) * 1e3 if inside.size else np.zeros(3)
    out = dict(
        samples=int(depth.size),
        share_below_surface=round(float(inside.size / max(depth.size, 1)), 4),
        share_deeper_than_5mm=round(float((depth > 0.005).mean()) if depth.size else 0.0, 5),
        p50_mm=round(float(q[0]), 2),
        p90_mm=round(float(q[1]), 2),
        p99_mm=round(float(q[2]), 2),
        max_mm=round(float(inside.max() * 1e3) if inside.size else 0.0, 2),
    )
    if centre_inside is not None:
        out["share_centre_inside_terrain"] = round(float(centre_inside.mean()) if centre_inside.size else 0.0, 6)
    return out


class TrianglePairCounter:
    """Heightfield triangle-shape pairs of Newton's last collision pass (what its contact kernel runs GJK / MPR on,
    the GPU cost of a pass), per world and by the robot link they come from; nothing for MuJoCo's collisions."""

    def __init__(self, env) -> None:
        from sim import lite3
        from sim.newton_env.profiling import triangle_pair_buffer

        self.buffer = triangle_pair_buffer(env)
        names = env.layout.body_names
        shape_body = env.model.shape_body.numpy()[: env.layout.robot_shapes]
        # Link kind of each shape of one robot: "base", "hip", "thigh", "shank" or "foot".
        self.kind = np.array(
            ["base" if names[b] == lite3.BASE_NAME else names[b].rsplit("_", 1)[-1] for b in shape_body]
        )
        self.robot_shapes = env.layout.robot_shapes
        self.num_envs = env.num_envs
        self.total = self.samples = 0
        self.by_kind: collections.Counter = collections.Counter()

    def add(self) -> None:
        if self.buffer is None:
            return
        pair_count, pair_buffer = self.buffer
        count = int(pair_count.numpy()[0])
        pairs = pair_buffer.numpy()[: min(count, pair_buffer.shape[0])]
        self.total += count
        self.samples += self.num_envs
        self.by_kind.update(self.kind[pairs[:, 1] % self.robot_shapes].tolist())

    def summary(self) -> dict:
        if self.buffer is None or not self.samples:
            return {}
        return dict(
            triangle_pairs_per_world=round(self.total / self.samples, 1),
            triangle_pairs_share={k: round(v / max(self.total, 1), 3) for k, v in sorted(self.by_kind.items())},
        )


class CollisionPassTimer:
    """Time of one policy step's Newton collision passes at the env's current state, replayed alone from a captured
    graph (``sim.newton_env.profiling.capture_collision_passes``); nothing for MuJoCo's collisions."""

    def __init__(self, env, repeats: int = 3) -> None:
        from sim.newton_env.profiling import capture_collision_passes

        self.env, self.repeats, self.samples = env, repeats, []
        self.graph = capture_collision_passes(env)

    def sample(self) -> None:
        import warp as wp

        from sim.runtime import seconds_per_call

        if self.graph is None:
            return
        self.samples.append(
            seconds_per_call(lambda: wp.capture_launch(self.graph), self.repeats, str(self.env.wp_device))
        )

    def summary(self) -> dict:
        if not self.samples:
            return {}
        return dict(collision_ms_per_step=round(1e3 * float(np.median(self.samples)), 2))


def run(spec: str, args) -> dict:
    """Roll the policy out with the pipeline ``spec`` ("mujoco", "newton", "newton:k"); return the counts and the
    diverged worlds."""
    from evaluation.eval_env import make_eval_env
    from evaluation.policy_io import load_policy
    from sim.runtime import device_name
    from terrains import TerrainCfg, generate_terrain

    collision, interval, gap, foot_gap, speculative, legs = parse_spec(spec)
    terrain = generate_terrain(TerrainCfg(seed=0))
    env = make_eval_env(
        "kivi",
        terrain,
        num_envs=args.num_envs,
        seconds=args.steps * 0.02 + 1.0,
        command=(0.8, 0.0, 0.0),
        device=args.device,
        seed=args.seed,
        curriculum=True,
        collision=collision,
        collision_interval=interval,
        contact_gap=gap,
        foot_contact_gap=foot_gap,
        speculative_gap_max=speculative,
        leg_collider=legs,
    )
    policy = load_policy(env, "kivi", args.checkpoint, args.device)
    events: list[dict] = []
    refresh = env._refresh_derived
    before: dict[str, torch.Tensor] = {}

    def recording_refresh(check_health: bool = False) -> torch.Tensor:  # the env's own test, recording rejections
        if not check_health:
            return refresh(False)
        after = env._qd.clone()  # the physics' result, before the check zeroes the rejected worlds
        ok = refresh(True)
        for i in (~ok).nonzero().flatten().tolist():
            events.append(
                dict(
                    env=i,
                    episode_step=int(env.episode_length_buf[i]),
                    type=env.curriculum.env_type_name(i),
                    level=int(env.curriculum.levels[i]),
                    joint_speed_before=round(float(before["qd"][i, 6:].abs().max()), 1),
                    joint_speed_after=round(float(after[i, 6:].abs().max()), 1),
                    base_speed_after=round(float(after[i, :3].norm()), 2),
                )
            )
        return ok

    env._refresh_derived = recording_refresh
    env.reset()
    policy.reset(torch.ones(env.num_envs, dtype=torch.bool))
    obs = env.get_observations()
    terminations, vx = 0, 0.0
    depths: list[np.ndarray] = []
    centres: list[np.ndarray] = []
    contacts, overflow = 0, 0
    pair_counter = TrianglePairCounter(env)
    collision_timer = CollisionPassTimer(env)
    timing_s = 0.0
    t0 = time.perf_counter()
    with torch.no_grad():
        for step in range(args.steps):
            before["qd"] = env._qd.clone()
            obs, _, dones, extras = env.step(policy(obs))
            policy.reset(dones)
            terminations += int((dones & ~extras["time_outs"]).sum())
            vx += float(env.base_lin_vel[:, 0].mean())
            contacts += int(env.contacts.rigid_contact_count.numpy()[0])  # the last collision pass's, all worlds
            overflow += int(extras["log"]["Solver/overflow_worlds"])
            if step % 10 == 0:
                pair_counter.add()
                t_timing = time.perf_counter()
                collision_timer.sample()
                timing_s += time.perf_counter() - t_timing
            depth, centre_inside = foot_penetration(terrain, env.foot_pos[~dones].cpu().numpy())
            depths.append(depth)
            centres.append(centre_inside)
    wall = time.perf_counter() - t0 - timing_s
    env_steps = args.steps * env.num_envs
    return dict(
        device=device_name(args.device),
        collision=collision,
        collision_interval=env.cfg.sim.collision_interval,
        num_envs=env.num_envs,
        steps=args.steps,
        checkpoint=str(args.checkpoint),
        env_steps=env_steps,
        diverged=len(events),
        diverged_per_env_step=len(events) / env_steps,
        diverged_per_type=dict(collections.Counter(e["type"] for e in events)),
        terminations=terminations,
        mean_forward_speed=round(vx / args.steps, 3),
        contact_gap=env.cfg.sim.contact_gap,
        foot_contact_gap=env.cfg.sim.foot_contact_gap,
        speculative_gap_max=env.cfg.sim.speculative_gap_max,
        leg_collider=env.cfg.sim.leg_collider,
        contacts_per_world=round(contacts / env_steps, 2),
        overflow_worlds_per_env_step=overflow / env_steps,
        **pair_counter.summary(),
        **collision_timer.summary(),
        foot_penetration=penetration_summary(np.concatenate(depths), np.concatenate(centres)),
        env_steps_per_s=round(env_steps / wall, 1),
        events=events,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, default=ROOT / "checkpoints" / "kivi.pt")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument(
        "--collision",
        default="mujoco,newton",
        help="comma-separated pipelines: SimCfg.collision values, 'newton:k' for collision_interval k, "
        "'newton:k:gap' also with contact_gap gap (m), 'newton:k:gap:foot_gap' also with foot_contact_gap, "
        "'newton:k:gap:foot_gap:s' also with speculative_gap_max s",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if not args.checkpoint.is_file():
        raise SystemExit(f"collision_divergence.py: no checkpoint at {args.checkpoint}")
    if args.num_envs <= 0 or args.steps <= 0:
        p.error("--num-envs and --steps must be > 0")
    try:
        specs = [parse_spec(c.strip()) and c.strip() for c in args.collision.split(",")]
    except ValueError as exc:
        p.error(str(exc))
    results = []
    for collision in specs:
        result = run(collision.strip(), args)
        print(json.dumps({k: v for k, v in result.items() if k != "events"}), flush=True)
        results.append(result)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
