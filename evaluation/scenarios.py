"""Scenario tests in simulation (the paper's Table III): successes / trials per test and variant.

Every test: trials = parallel envs (default 20) on a small custom heightfield (``scenario_terrain``), each
with its own draw of the training domain randomization, spawn offset (+-0.1 m) and heading (+-5 deg about +x),
a constant forward command (vx, default 0.6 m/s; vy = yaw rate = 0), for T seconds (default 20 s). A *fall*
is an env termination (base contact, |roll| or |pitch| > 1 rad, non-finite state). A trial *succeeds* when its
base first reaches the test's goal (``at_goal``) before any fall, as a trial on the robot ends once it is past the
feature; what it does in the rest of the T seconds does not count. ``completed`` counts the stricter former
criterion as well: at the goal at the end of T with no fall at all, which at 1.0 m/s and 20 s asks for 20 m of
open-loop straight walking on a 6 m wide field (``fell_after_goal``: successes that fell later, mostly off its
side after a heading drift). Goals:

- ``high_platform``: flat ground, then from x = 1.5 m a platform of height h (default 0.28 m, near the Lite3's
  limit). Goal: the base past the edge (x >= 2.0 m) and on top (base z >= h + 0.18 m).
- ``obstacle``: flat ground, a 0.4 x 0.6 m (x by y) box, 0.6 m tall, centred at (2.2, 0) in the path.
  Goal: the base past the box (x >= 2.4 + 0.3 m) with no collision so far (no body origin, foot centre or base-box
  corner within 0.03 m of the box footprint below its top).
- ``tall_grass``: rough ground (amplitude 0.06 m) over x in [0.5, 5.0] m covered by tall grass (the structured
  grass occluder on every depth render while the base is over the stretch: 24 blades, 0.1-0.5 m depth, up to
  60 % of the image height), then a 0.15 m platform from x = 5.5 m. Goal: the base on the platform (x >= 6.0 m,
  z >= 0.15 + 0.18 m).
- ``blocked_camera``: rough ground (amplitude 0.04 m), depth fully occluded on every frame (all pixels at the
  near value). Goal: forward progress (base x minus spawn x) >= ``BLOCKED_MIN_PROGRESS`` (25 %) of the commanded
  distance vx * T (a robot standing still does not pass).

Blind variants see the same terrains (they have no camera, so grass / blocking do not affect them). Every test
builds one env for the variants with a camera and one for those without; each variant runs on it re-seeded, so
all variants meet the same robots (randomization draws), spawns and depth draws. Each cell carries its 95 % Wilson
score interval (``evaluation.stats``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from evaluation.eval_env import make_eval_env, region_tall_grass_hook
from evaluation.policy_io import load_policy, uses_vision
from evaluation.rollout import run_policy
from evaluation.scenario_terrain import FieldBuilder
from evaluation.stats import wilson_interval
from sim.raycast_depth import DepthDisturbanceCfg
from sim.raycast_depth.disturbances import FullBlockCfg

SCENARIOS = ("high_platform", "obstacle", "tall_grass", "blocked_camera")
TITLES = {
    "high_platform": "High platform",
    "obstacle": "Obstacle avoidance",
    "tall_grass": "Tall grass",
    "blocked_camera": "Blocked camera",
}
STANDING_CLEARANCE = 0.18  # m, base height above a surface that counts as "standing on it"
COLLISION_MARGIN = 0.03  # m
BLOCKED_MIN_PROGRESS = 0.25  # blocked camera: fraction of the commanded distance vx * T that counts as walking


@dataclass
class ScenarioCfg:
    num_trials: int = 20
    seconds: float = 20.0
    vx: float = 0.6
    platform_height: float = 0.28
    seed: int = 0
    device: str = "cpu"


@dataclass
class Scenario:
    name: str
    criterion: str
    terrain: object
    disturbances: DepthDisturbanceCfg = field(default_factory=DepthDisturbanceCfg.none)
    depth_hook: object = None
    info: dict = field(default_factory=dict)


def _length(cfg: ScenarioCfg, minimum: float) -> float:
    return float(max(minimum, math.ceil(abs(cfg.vx) * cfg.seconds * 1.3 + 3.0)))


# Every test field is 2 * FIELD_HALF_WIDTH m wide; a trial that falls with its base within OFF_COURSE_MARGIN m of a
# side edge walked off the course (a heading drift under the constant command, not the test's feature): counted as a
# fall, and reported apart as ``off_course``.
FIELD_HALF_WIDTH = 3.0
OFF_COURSE_MARGIN = 0.5


def build_scenario(name: str, cfg: ScenarioCfg) -> Scenario:
    rng = np.random.default_rng(cfg.seed)
    if name == "high_platform":
        f = FieldBuilder(_length(cfg, 8.0), half_width=FIELD_HALF_WIDTH)
        edge, h = 1.5, cfg.platform_height
        f.platform(edge, h)
        return Scenario(
            name,
            f"reaches base x >= {edge + 0.5:.1f} m and base z >= {h:.2f} + {STANDING_CLEARANCE} m "
            f"(on the {h:.2f} m platform) before any fall",
            f.finish("platforms"),
            info=dict(edge_x=edge, height=h, goal_x=edge + 0.5, goal_z=h + STANDING_CLEARANCE),
        )
    if name == "obstacle":
        f = FieldBuilder(_length(cfg, 8.0), half_width=FIELD_HALF_WIDTH)
        box = f.box((2.2, 0.0), (0.4, 0.6), 0.6)
        far = box["x_range"][1]
        return Scenario(
            name,
            f"reaches base x >= {far + 0.3:.1f} m (past the 0.4x0.6x0.6 m box at x=2.2 m) before any fall and "
            f"with no collision with the box (margin {COLLISION_MARGIN} m)",
            f.finish("walls"),
            info=dict(box=box, goal_x=far + 0.3),
        )
    if name == "tall_grass":
        f = FieldBuilder(_length(cfg, 10.0), half_width=FIELD_HALF_WIDTH)
        grass, edge, h = (0.5, 5.0), 5.5, 0.15
        f.rough(grass, 0.06, rng)
        f.platform(edge, h)
        f.flatten_pad()
        hook = region_tall_grass_hook(grass, seed=cfg.seed)
        return Scenario(
            name,
            f"tall grass over rough x in [{grass[0]}, {grass[1]}] m; reaches base x >= {edge + 0.5} m "
            f"and z >= {h} + {STANDING_CLEARANCE} m (on the {h} m platform) before any fall",
            f.finish("rough"),
            depth_hook=hook,
            info=dict(grass_x=list(grass), edge_x=edge, height=h, goal_x=edge + 0.5, goal_z=h + STANDING_CLEARANCE),
        )
    if name == "blocked_camera":
        f = FieldBuilder(_length(cfg, 10.0), half_width=FIELD_HALF_WIDTH)
        f.rough((0.5, f.x[-1] + 1.0), 0.04, rng)
        f.flatten_pad()
        dist = DepthDisturbanceCfg(full_block=FullBlockCfg(prob=1.0, value="near"))
        min_progress = BLOCKED_MIN_PROGRESS * abs(cfg.vx) * cfg.seconds
        return Scenario(
            name,
            f"depth image fully occluded; forward progress >= {min_progress:.1f} m ({BLOCKED_MIN_PROGRESS:.0%} "
            f"of vx * T) before any fall",
            f.finish("rough"),
            disturbances=dist,
            info=dict(min_progress=min_progress),
        )
    raise ValueError(f"unknown scenario '{name}'; known: {', '.join(SCENARIOS)}")


def at_goal(scn: Scenario, pos: torch.Tensor, start_pos: torch.Tensor, collided: torch.Tensor) -> torch.Tensor:
    """``(N,) bool``: base positions ``pos (N, 3)`` (m, world) at test ``scn``'s goal: on the platform past its edge
    (high platform, tall grass), past the box with no collision so far (obstacle), ``min_progress`` m along x from
    ``start_pos`` (blocked camera)."""
    info = scn.info
    if scn.name in ("high_platform", "tall_grass"):
        return (pos[:, 0] >= info["goal_x"]) & (pos[:, 2] >= info["goal_z"])
    if scn.name == "obstacle":
        return ~collided & (pos[:, 0] >= info["goal_x"])
    if scn.name == "blocked_camera":
        return (pos[:, 0] - start_pos[:, 0]) >= info["min_progress"]
    raise ValueError(f"at_goal: unknown scenario '{scn.name}'")


def _base_box_corners(env) -> torch.Tensor:
    """``(C, 3)`` corners of the base's box colliders in the base frame (cached on the env)."""
    cached = getattr(env, "_eval_base_corners", None)
    if cached is not None:
        return cached
    L = env.layout
    spw = L.shapes_per_world
    shape_body = env.model.shape_body.numpy()[:spw]
    shape_type = env.model.shape_type.numpy()[:spw]
    scale = env.model.shape_scale.numpy()[:spw]
    xf = env.model.shape_transform.numpy()[:spw]
    local = [np.zeros((0, 3))]
    for s in range(spw):
        if shape_body[s] != L.base_body or int(shape_type[s]) != 7:  # GeoType.BOX
            continue
        hx, hy, hz = scale[s]
        corners = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local.append(corners @ _quat_to_mat(xf[s][3:7]).T + xf[s][:3])
    env._eval_base_corners = torch.as_tensor(np.concatenate(local), dtype=torch.float32, device=env.device)
    return env._eval_base_corners


def _collision_points(env) -> torch.Tensor:
    """``(N, P, 3)`` world points checked against obstacles: body origins, foot centres, base-box corners."""
    from sim.newton_env.quaternion import quat_rotate

    corners = _base_box_corners(env)
    n, c = env.num_envs, corners.shape[0]
    base = env.body_pose[:, env.layout.base_body]
    q = base[:, None, 3:7].expand(n, c, 4).reshape(-1, 4)
    w = quat_rotate(q, corners[None].expand(n, c, 3).reshape(-1, 3)).view(n, c, 3) + base[:, None, 0:3]
    return torch.cat([env.body_pos, env.foot_pos, w], dim=1)


def _quat_to_mat(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def scenario_env(scn: Scenario, cfg: ScenarioCfg, vision: bool):
    """The env of test ``scn`` for the variants with a camera (``vision``) or without one (``blind``)."""
    return make_eval_env(
        "kivi" if vision else "blind",
        scn.terrain,
        cfg.num_trials,
        cfg.seconds,
        command=(cfg.vx, 0.0, 0.0),
        disturbances=scn.disturbances,
        device=cfg.device,
        seed=cfg.seed,
        spawn_spread=0.1,
        depth_hook=scn.depth_hook if vision else None,
    )


def run_scenario(scn: Scenario, variant: str, path, cfg: ScenarioCfg, env=None, progress=None) -> dict:
    """Run the trials of one scenario for one variant; returns counts and per-trial details.

    ``env``: an env of :func:`scenario_env` to reuse (re-seeded first, so every variant run on it sees the same
    trials); None builds one. ``progress()``: called after every policy step.
    """
    vision = uses_vision(variant)
    if env is None:
        env = scenario_env(scn, cfg, vision)
    elif (env.sensors is not None) != vision:
        camera = "has a camera" if vision else "has no camera"
        raise ValueError(f"run_scenario: variant {variant} {camera} and the env does not match")
    env.reseed(cfg.seed)
    policy = load_policy(env, variant, path, cfg.device)
    steps = max(1, int(round(cfg.seconds / env.dt)))
    collided = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
    box = scn.info.get("box")

    def on_step(k, tracker, alive):
        if box is not None:
            p = _collision_points(env)
            m = COLLISION_MARGIN
            inside = (
                (p[..., 0] > box["x_range"][0] - m)
                & (p[..., 0] < box["x_range"][1] + m)
                & (p[..., 1] > box["y_range"][0] - m)
                & (p[..., 1] < box["y_range"][1] + m)
                & (p[..., 2] < box["top"] + m)
            ).any(dim=1)
            collided.logical_or_(inside & (alive | (tracker.fell_step == k)))
        tracker.mark_goal(at_goal(scn, env.base_pos, tracker.start_pos, collided))

    tracker = run_policy(env, policy, steps, on_step, progress)
    pos = tracker.last_pos
    fell = tracker.fallen
    ok = tracker.reached_goal
    # The former criterion: at the goal at the end of the T seconds, with no fall at all (20 m of open-loop
    # walking at 1 m/s on a 6 m wide field: mostly a test of heading drift after the feature).
    completed = ~fell & at_goal(scn, pos, tracker.start_pos, collided)
    dist = tracker.distance()
    off_course = fell & (pos[:, 1].abs() >= FIELD_HALF_WIDTH - OFF_COURSE_MARGIN)
    yaw_rate = torch.rad2deg(tracker.yaw_change) / tracker.seconds_alive(env.dt).clamp_min(env.dt)
    successes, trials = int(ok.sum()), int(env.num_envs)
    low, high = wilson_interval(successes, trials)
    return dict(
        scenario=scn.name,
        variant=variant,
        status="ok",
        checkpoint=str(path),
        iteration=policy.iteration,
        successes=successes,
        trials=trials,
        completed=int(completed.sum()),
        fell_after_goal=int((ok & fell).sum()),
        rate=successes / trials,
        ci95_low=low,
        ci95_high=high,
        falls=int(fell.sum()),
        collisions=int(collided.sum()) if box is not None else None,
        mean_distance_m=float(dist.mean()),
        off_course=int(off_course.sum()),
        mean_yaw_rate_deg_s=float(yaw_rate.mean()),
        mean_abs_yaw_rate_deg_s=float(yaw_rate.abs().mean()),
        seconds=steps * env.dt,
        criterion=scn.criterion,
        per_trial=dict(
            success=ok.cpu().tolist(),
            completed=completed.cpu().tolist(),
            goal_step=tracker.goal_step.cpu().tolist(),
            fell=fell.cpu().tolist(),
            final_x=[round(float(v), 3) for v in pos[:, 0].cpu()],
            final_z=[round(float(v), 3) for v in pos[:, 2].cpu()],
            final_y=[round(float(v), 3) for v in pos[:, 1].cpu()],
            max_abs_dy=[round(float(v), 3) for v in tracker.max_abs_dy.cpu()],
            yaw_rate_deg_s=[round(float(v), 2) for v in yaw_rate.cpu()],
            fell_step=tracker.fell_step.cpu().tolist(),
        ),
    )


def run_scenario_evaluation(
    selections: dict,
    names: list[str],
    cfg: ScenarioCfg,
    store,
    bar=None,
    key_base: dict | None = None,
    log=print,
) -> tuple[list[dict], dict[str, str]]:
    """Every (test, variant) cell of the scenario table, and each test's success criterion.

    Per test, the variants with a camera share one env and the blind ones another (re-seeded before each variant:
    every variant meets the same robots, spawns and draws).

    Args:
        selections: ``{variant: evaluation.policy_io.Selection or None}`` (None: not trained), in table order.
        names: tests of :data:`SCENARIOS`.
        store: an :class:`evaluation.cells.CellStore` (finished jobs; reused with ``--resume``).
        bar: an :class:`evaluation.progress.ProgressBar` over the jobs (or None).
        key_base: what every job's cell key holds besides the job (settings, commit, device).
        log: where the one-line job summaries go without a bar.
    """
    from evaluation.cells import file_digest
    from evaluation.power import free_device_memory

    digests = {v: file_digest(s.path) for v, s in selections.items() if s is not None}
    results, criteria = [], {}
    for name in names:
        scn = build_scenario(name, cfg)
        criteria[name] = scn.criterion
        envs: dict[bool, object] = {}
        for v, sel in selections.items():
            if sel is None:
                results.append(dict(scenario=name, variant=v, status="not trained", checkpoint=None))
                continue
            job = f"scenarios__{name}__{v}"
            key = dict(
                key_base or {},
                job=job,
                scenario=name,
                variant=v,
                checkpoint=str(sel.path),
                checkpoint_sha256=digests[v],
                criterion=scn.criterion,
                **vars(cfg),
            )
            label = f"{name} x {v}"
            cached = store.load(job, key)
            if cached is not None:
                results.append(cached)
                if bar is not None:
                    bar.skip_job(label, "from an earlier run (--resume)")
                continue
            vision = uses_vision(v)
            if vision not in envs:
                envs[vision] = scenario_env(scn, cfg, vision)
            if bar is not None:
                bar.start_job(label)
            r = run_scenario(scn, v, sel.path, cfg, env=envs[vision], progress=bar.step if bar else None)
            store.save(job, key, r)
            results.append(r)
            note = (
                f"{r['successes']}/{r['trials']} (95 % CI {100 * r['ci95_low']:.0f}-{100 * r['ci95_high']:.0f} %), "
                f"completed to the end {r['completed']}, falls {r['falls']} ({r['fell_after_goal']} after the goal, "
                f"{r['off_course']} off the course's side), mean distance "
                f"{r['mean_distance_m']:.2f} m, mean yaw rate {r['mean_yaw_rate_deg_s']:+.1f} deg/s"
            )
            if bar is not None:
                bar.end_job(note)
            else:
                log(f"[scenarios] {label}: {note}")
        if envs:
            envs.clear()
            free_device_memory()
    return results, criteria
