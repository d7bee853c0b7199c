"""Where an env step's time goes: named sections timed with device synchronisation (off by default).

``env.profiler = StepProfiler(device)`` turns it on; every ``env.step`` then synchronises the device at the
section boundaries (which slows the step: use it to find the expensive parts, not to measure throughput).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

from sim.runtime import seconds_per_call, synchronize


class StepProfiler:
    """Accumulates wall time per named section, in milliseconds per step."""

    def __init__(self, device: str):
        self.device = str(device)
        self.totals: dict[str, float] = {}
        self.steps = 0

    def _sync(self) -> None:
        synchronize(self.device)

    @contextmanager
    def section(self, name: str):
        self._sync()
        t0 = time.perf_counter()
        yield
        self._sync()
        self.totals[name] = self.totals.get(name, 0.0) + (time.perf_counter() - t0)

    def table(self) -> dict[str, float]:
        """Mean ms per step of each section (in step order) and the sum of the top-level ones.

        Names with a ``/`` are sub-sections of the part before the slash (already inside its time).
        """
        n = max(self.steps, 1)
        out = {name: round(1e3 * t / n, 4) for name, t in self.totals.items()}
        out["total"] = round(sum(v for k, v in out.items() if "/" not in k), 4)
        return out

    def markdown(self) -> str:
        rows = self.table()
        total = rows["total"] or 1.0
        lines = ["| part of the step | ms / step | share |", "|---|---|---|"]
        lines += [
            f"| {'&nbsp;&nbsp;' if '/' in k else ''}{k} | {v:.3f} | {100 * v / total:.0f} % |"
            for k, v in rows.items()
            if k != "total"
        ]
        lines.append(f"| total | {rows['total']:.3f} | 100 % |")
        return "\n".join(lines)


def capture_collision_passes(env, collide=None):
    """A Warp graph of one policy step's Newton collision passes (``decimation / collision_interval`` of them) at
    whatever state it is launched on; None with MuJoCo-Warp's own collisions. ``collide``: what one pass runs
    (default ``env.collide``). Launching it rewrites the contacts of the last pass, which the next step's first
    substep replaces."""
    import warp as wp

    if env.collision_pipeline is None:
        return None
    with wp.ScopedDevice(env.wp_device), wp.ScopedCapture(device=env.wp_device) as capture:
        for _ in range(env.cfg.sim.decimation // env.cfg.sim.collision_interval):
            (collide or env.collide)()
    return capture.graph


def triangle_pair_buffer(env):
    """Newton's heightfield triangle-shape pair buffer of the last collision pass, ``(count (1,) int, pairs (capacity,)
    vec3i: heightfield shape, robot shape, triangle)``; None with MuJoCo-Warp's own collisions or no heightfield."""
    narrow = getattr(env.collision_pipeline, "narrow_phase", None)
    if getattr(narrow, "triangle_pairs_count", None) is None:
        return None
    return narrow.triangle_pairs_count, narrow.triangle_pairs


def physics_breakdown(env, steps: int, top: int = 25, repeats: int = 3) -> dict:
    """Where the captured physics step's time goes at the env's current state: Newton's collision passes apart from
    the rest, and on CUDA the heaviest kernels. ``env`` is a ``KiViEnv``; the timed replays hold the last actions, so
    its state is saved first and restored before each part and at the end (the collision passes alone do not move
    it: their time and triangle pairs are the state's). Each time is the best of ``repeats`` runs of ``steps`` replays
    (each physics run from the saved state), so that a run the OS preempts (another process on the cores, as with
    parallel tests on a small CPU) does not make a part look longer than the whole.

    Returns ``physics_ms`` (the env's physics graph: collision passes, PD law, solver substeps, contact sensor;
    ms per policy step), ``collision_ms`` (the collision passes of one policy step, captured alone; 0 with
    MuJoCo-Warp's own collisions, which run inside the solver), ``leg_contacts_ms`` (of those, the closed-form leg
    contacts' launches alone, with ``SimCfg.leg_collider = "analytic"``), ``collision_share``, with Newton's collisions
    ``triangle_pairs_per_world`` / ``triangle_pairs_max`` (heightfield triangle-shape pairs of a collision pass at
    the state, mean per world / in all worlds), ``triangle_pair_capacity`` and ``triangle_pairs_overflow`` (pairs
    beyond the capacity are dropped), and on CUDA ``kernels``: ``[{"name", "ms_per_step", "launches_per_step"}]`` of
    the ``top`` kernels by GPU time of an uncaptured ``_simulate`` (Warp's CUDA activity timer; uncaptured launches
    run the same kernels as the graph).
    """
    import warp as wp

    device = str(env.device)
    if steps < 1 or repeats < 1:
        raise ValueError(f"physics_breakdown needs steps and repeats >= 1 (got steps={steps}, repeats={repeats})")
    if env.graph is None:
        raise ValueError("physics_breakdown needs the captured physics graph (SimCfg.use_graph = True)")
    state = env.state
    saved = [(a, wp.clone(a)) for a in (state.joint_q, state.joint_qd, state.body_q, state.body_qd)]

    def restore() -> None:
        for live, copy in saved:
            wp.copy(live, copy)

    with wp.ScopedDevice(env.wp_device):

        def timed(launch, before=None) -> float:
            return 1e3 * seconds_per_call(launch, steps, device, repeats, before)

        out = {"physics_ms": 0.0, "collision_ms": 0.0}
        collision_graph = capture_collision_passes(env)
        if collision_graph is not None:
            out["collision_ms"] = round(timed(lambda: wp.capture_launch(collision_graph)), 4)
        if env.leg_contacts is not None:  # the closed-form leg contacts' share of those passes

            def leg_pass() -> None:  # from an empty buffer, as after the pipeline's pass (no append past capacity)
                env.contacts.rigid_contact_count.zero_()
                env.leg_contacts.launch(env.state, env.contacts)

            leg_graph = capture_collision_passes(env, leg_pass)
            out["leg_contacts_ms"] = round(timed(lambda: wp.capture_launch(leg_graph)), 4)
        pair_buffer = triangle_pair_buffer(env)
        if pair_buffer is not None:
            # Heightfield triangle-shape pairs of a pass at this state (what the contact kernel works through)
            # against the buffer Newton allocated: pairs beyond it are dropped, with their contacts.
            pair_count, pairs = pair_buffer
            env.collide()
            count = int(pair_count.numpy()[0])
            capacity = int(pairs.shape[0])
            out.update(
                triangle_pairs_per_world=round(count / env.num_envs, 1),
                triangle_pairs_max=count,
                triangle_pair_capacity=capacity,
                triangle_pairs_overflow=count > capacity,
            )
        out["physics_ms"] = round(timed(lambda: wp.capture_launch(env.graph), before=restore), 4)
        out["collision_share"] = round(out["collision_ms"] / out["physics_ms"], 4)
        restore()
        if device.startswith("cuda"):
            wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
            for _ in range(steps):
                env._simulate()
            results = wp.timing_end()
            per_kernel: dict[str, list[float]] = {}
            for r in results:
                acc = per_kernel.setdefault(r.name, [0.0, 0])
                acc[0] += r.elapsed
                acc[1] += 1
            ranked = sorted(per_kernel.items(), key=lambda kv: -kv[1][0])
            out["kernels_total_ms"] = round(sum(v[0] for v in per_kernel.values()) / steps, 4)
            out["kernels"] = [
                {"name": name, "ms_per_step": round(ms / steps, 4), "launches_per_step": n / steps}
                for name, (ms, n) in ranked[:top]
            ]
            restore()
    return out
