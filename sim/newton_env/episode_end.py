"""Which episodes end this step, and the step's termination counts, in one Warp launch (instead of ~30 torch ops).

One thread per env: bodies in contact, termination (diverged, base or thigh contact, roll / pitch beyond the
limits), time-out and reset flags, and the logged counts of the step (atomic adds into one small array).
"""

from __future__ import annotations

import torch
import warp as wp

from sim.raycast_depth.depth_camera import warp_stream

COUNT_NAMES = (
    "Episode_Termination/diverged",
    "Episode_Termination/base_contact",
    "Episode_Termination/time_out",
    "Episode_Termination/terminated",
    "Solver/overflow_worlds",
    "Solver/iteration_limit_worlds",
)
"""Log keys of :attr:`EpisodeEnd.counts`, in order (worlds per step)."""


@wp.kernel
def episode_end_kernel(
    healthy: wp.array(dtype=wp.bool),
    contact_force: wp.array2d(dtype=wp.vec3),
    contact_threshold: float,
    base_body: int,
    terminate_on_base: int,
    thighs: wp.array(dtype=wp.int32),
    rpy: wp.array(dtype=wp.vec3),
    max_roll: float,
    max_pitch: float,
    episode_length: wp.array(dtype=wp.int64),
    max_episode_length: wp.int64,
    overflow: wp.array(dtype=wp.int32),
    iteration_bits: int,
    in_contact: wp.array2d(dtype=wp.bool),
    terminated: wp.array(dtype=wp.bool),
    time_out: wp.array(dtype=wp.bool),
    reset: wp.array(dtype=wp.bool),
    counts: wp.array(dtype=float),
):
    """Env ``i``: ``in_contact[i, b] = |force[i, b]| > contact_threshold`` (N); ``terminated`` = not healthy, or
    base contact (``terminate_on_base``), or any of ``thighs`` in contact, or ``|roll| > max_roll`` or
    ``|pitch| > max_pitch`` (rad); ``time_out`` = ``episode_length >= max_episode_length``; ``reset`` = either.
    ``counts`` (zeroed by the caller) gains one per env for each of :data:`COUNT_NAMES` that holds."""
    i = wp.tid()
    for b in range(contact_force.shape[1]):
        in_contact[i, b] = wp.length(contact_force[i, b]) > contact_threshold
    diverged = not healthy[i]
    base = in_contact[i, base_body]
    done = diverged or (terminate_on_base != 0 and base)
    for k in range(thighs.shape[0]):
        done = done or in_contact[i, thighs[k]]
    r = rpy[i]
    done = done or wp.abs(r[0]) > max_roll or wp.abs(r[1]) > max_pitch
    out = episode_length[i] >= max_episode_length
    terminated[i] = done
    time_out[i] = out
    reset[i] = done or out
    o = overflow[i]
    if diverged:
        wp.atomic_add(counts, 0, 1.0)
    if base:
        wp.atomic_add(counts, 1, 1.0)
    if out:
        wp.atomic_add(counts, 2, 1.0)
    if done:
        wp.atomic_add(counts, 3, 1.0)
    if (o & ~iteration_bits) != 0:
        wp.atomic_add(counts, 4, 1.0)
    if (o & iteration_bits) != 0:
        wp.atomic_add(counts, 5, 1.0)


class EpisodeEnd:
    """Launches :func:`episode_end_kernel` on torch's current stream over the env's persistent buffers.

    Args:
        healthy: ``(N,) bool`` (the health check of this step); contact_force: Newton's flat ``(N * B)`` vec3
            contact forces (N); rpy ``(N, 3)`` rad; episode_length ``(N,) int64``; overflow ``(N,) int32``
            (MuJoCo-Warp's per-world bitmask; ``iteration_bits`` are its iteration caps, the rest capacity
            overflows).
        in_contact ``(N, B) bool``, terminated / time_out / reset ``(N,) bool``: written.
        thighs: local body indices that terminate on contact (empty: none).
    """

    def __init__(
        self,
        *,
        healthy: torch.Tensor,
        contact_force: wp.array,
        rpy: torch.Tensor,
        episode_length: torch.Tensor,
        overflow: torch.Tensor,
        in_contact: torch.Tensor,
        terminated: torch.Tensor,
        time_out: torch.Tensor,
        reset: torch.Tensor,
        contact_threshold: float,
        base_body: int,
        terminate_on_base: bool,
        thighs: tuple[int, ...],
        max_roll: float,
        max_pitch: float,
        max_episode_length: int,
        iteration_bits: int,
    ) -> None:
        n, b = in_contact.shape
        self.device, self.num_envs = in_contact.device, n
        if contact_force.shape[0] != n * b:
            raise ValueError(f"EpisodeEnd: {contact_force.shape[0]} contact forces for {n} envs x {b} bodies")
        wpdev = contact_force.device
        self.inputs = [
            wp.from_torch(healthy, dtype=wp.bool),
            contact_force.reshape((n, b)),
            float(contact_threshold),
            int(base_body),
            int(terminate_on_base),
            wp.array(list(thighs), dtype=wp.int32, device=wpdev),
            wp.from_torch(rpy, dtype=wp.vec3),
            float(max_roll),
            float(max_pitch),
            wp.from_torch(episode_length, dtype=wp.int64),
            wp.int64(max_episode_length),
            wp.from_torch(overflow, dtype=wp.int32),
            int(iteration_bits),
        ]
        self.outputs = [wp.from_torch(t, dtype=wp.bool) for t in (in_contact, terminated, time_out, reset)]

    def update(self) -> torch.Tensor:
        """Write the flags; returns this step's counts ``(len(COUNT_NAMES),)`` float32, a new tensor (logged
        values of different steps never alias)."""
        counts = torch.zeros(len(COUNT_NAMES), device=self.device)
        wp.launch(
            episode_end_kernel,
            dim=self.num_envs,
            inputs=[*self.inputs, *self.outputs, wp.from_torch(counts)],
            device=self.inputs[1].device,
            stream=warp_stream(self.device),
        )
        return counts
